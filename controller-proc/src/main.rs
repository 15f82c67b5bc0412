//! controller-proc: one or more joints' voltage controllers as a process of a control session.

use clap::Parser;
use controller_proc::run_loop::{run, ControllerPorts, LoopOptions};
use controller_proc::JointController;
use shared_types::config::FaultConfig;
use shared_types::files::{self, WriteError};
use shared_types::latency;
use shared_types::os::{set_batch_policy, setup_realtime};
use shared_types::run_dir::{joints_label, ControllerFiles, ControllerResult, Ending};
use shared_types::{SessionConfig, JOINTS};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

/// Counts allocations, so the result can say how many the loop made.
#[global_allocator]
static ALLOCATOR: shared_types::alloc_count::CountingAllocator =
    shared_types::alloc_count::CountingAllocator;

#[derive(Parser)]
#[command(
    name = "controller-proc",
    version,
    about = "Decentralised NAFC / RNC joint controller"
)]
struct Cli {
    /// Session id; every iceoryx2 service name carries it.
    #[arg(long)]
    session: String,
    /// Session file (TOML, SPEC §6).
    #[arg(long)]
    config: PathBuf,
    /// Joint to control, 1-based; repeat or comma-separate to host several (`single` topology).
    #[arg(long, value_delimiter = ',', required = true)]
    joint: Vec<usize>,
    /// Run directory to write this controller's compute-time histogram into.
    #[arg(long)]
    out: PathBuf,
    /// A restart: resume from the plant's record of each joint's last accepted command.
    #[arg(long)]
    resume: bool,
    /// Seconds to wait for the plant's services.
    #[arg(long, default_value_t = 30.0, value_parser = shared_types::config::parse_wait_s)]
    open_timeout_s: f64,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let cfg = match SessionConfig::from_file(&cli.config) {
        Ok(c) => c,
        Err(e) => {
            shared_types::errln!("controller-proc: {e}");
            return ExitCode::from(2);
        }
    };
    // As the plant: no domain in the file is the one NAFC_DOMAIN names.
    let domain = match shared_types::config::domain_or_environment(cfg.domain.as_deref()) {
        Ok(d) => d,
        Err(e) => {
            shared_types::errln!("controller-proc: {e}");
            return ExitCode::from(2);
        }
    };
    if let Err(e) = shared_types::services::select_domain(domain.as_deref()) {
        shared_types::errln!("controller-proc: {e}");
        return ExitCode::FAILURE;
    }
    let mut joints = cli.joint.clone();
    joints.sort_unstable();
    joints.dedup();
    if let Some(bad) = joints.iter().find(|j| !(1..=JOINTS).contains(*j)) {
        shared_types::errln!(
            "controller-proc: invalid --joint = {bad}: must be a joint from 1 to {JOINTS}"
        );
        return ExitCode::from(2);
    }
    let stop = match shared_types::os::stop_flag() {
        Ok(s) => s,
        Err(e) => {
            shared_types::errln!("controller-proc: {e}");
            return ExitCode::FAILURE;
        }
    };
    let core = cfg.realtime.core(true);
    let mut grants = setup_realtime(core, &cfg.realtime);
    if cfg.handoff().controllers_batched(grants.sched_fifo) {
        set_batch_policy(&mut grants);
    }
    let mut controllers: Vec<JointController> = joints
        .iter()
        .map(|j| JointController::from_config(&cfg, j - 1))
        .collect();
    let node_name = format!("controller-{}-joint{}", cli.session, joints_label(&joints));
    let ports = match ControllerPorts::open(
        &cli.session,
        &node_name,
        Duration::from_secs_f64(cli.open_timeout_s),
    ) {
        Ok(p) => p,
        Err(e) => {
            shared_types::errln!("controller-proc: {e}");
            return ExitCode::FAILURE;
        }
    };
    // Fault injection: every stall configured for a hosted joint, in order of time.
    let mut stalls: Vec<(f64, Duration)> = cfg
        .faults
        .iter()
        .filter_map(|f| match f {
            FaultConfig::ControllerStall {
                joint,
                at_s,
                duration_s,
            } if joints.iter().any(|j| joint.selects(j - 1)) => {
                Some((*at_s, Duration::from_secs_f64(*duration_s)))
            }
            _ => None,
        })
        .collect();
    stalls.sort_by(|a, b| a.0.total_cmp(&b.0));
    let opts = LoopOptions {
        mode: cfg.mode,
        wait: cfg.realtime.wait,
        handoff: cfg.handoff(),
        spin_budget_ns: cfg.realtime.spin_budget_ns(),
        period_ns: cfg.period_ns(),
        resume: cli.resume,
        stalls,
        outage_cycles: u64::from(cfg.plant.watchdog_periods),
        reentry_s: cfg.controller.reentry_s,
    };
    let outcome = run(&mut controllers, &ports, &opts, &stop);
    drop(ports);
    let report = match outcome {
        Ok(r) => r,
        Err(e) => {
            shared_types::errln!("controller-proc: {e}");
            return ExitCode::FAILURE;
        }
    };
    let result = ControllerResult {
        joints: joints.clone(),
        pid: std::process::id(),
        ending: report.ending,
        updates: report.updates,
        skipped_samples: report.skipped_samples,
        resumed_joints: report.resumed_joints.clone(),
        stalled: report.stalled,
        stalls: report.stalls,
        reentries: report.reentries,
        limit_cycle_reentries: controllers
            .iter()
            .filter_map(|c| c.limit_cycle.map(|b| b.reentries))
            .sum(),
        shape_projections: controllers
            .iter()
            .filter_map(|c| c.shape_guard.map(|g| g.projections))
            .sum(),
        cpu_s: shared_types::os::cpu_time_s(),
        loop_allocations: report.loop_allocations,
        iceoryx2_loans: report.iceoryx2_loans,
        grants,
    };
    let out = ControllerFiles::new(&cli.out, &joints, result.pid);
    let written = std::fs::create_dir_all(&cli.out)
        .map_err(WriteError::at(&cli.out))
        .and_then(|_| files::write(&out.hist, latency::serialize(&report.compute)))
        .and_then(|_| files::write_json(&out.result, &result));
    if let Err(e) = written {
        shared_types::errln!("controller-proc: {e}");
        return ExitCode::FAILURE;
    }
    if report.ending == Ending::Stopped {
        // Asked to stop before the plant ended the session: the supervisor must know this
        // from a normal end, to restart the joint unless it stopped the session itself.
        shared_types::errln!("controller-proc: stopped by a signal before the session ended");
        return ExitCode::from(shared_types::STOPPED_BEFORE_END);
    }
    ExitCode::SUCCESS
}
