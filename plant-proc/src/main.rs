//! plant-proc: the simulated arm as a process of a control session, and a model checker.

use clap::{Parser, Subcommand};
use plant_proc::output::{plant_result, trace_ring_rows, write_run, TraceWriter};
use plant_proc::run_loop::{handshake, run, Pacing, PlantPorts, Responder};
use plant_proc::session::PlantSession;
use shared_types::config::{CorePlacement, Mode};
use shared_types::console::print_then;
use shared_types::files::WriteError;
use shared_types::os::{setup_realtime, CoreKeeper};
use shared_types::run_dir::TimerBaseline;
use shared_types::SessionConfig;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

/// Counts allocations, so plant.json can say how many the loop made.
#[global_allocator]
static ALLOCATOR: shared_types::alloc_count::CountingAllocator =
    shared_types::alloc_count::CountingAllocator;

#[derive(Parser)]
#[command(
    name = "plant-proc",
    version,
    about = "Simulated 3-DOF electrically driven arm"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the plant of a session (started by the supervisor).
    Run {
        /// Session id; every iceoryx2 service name carries it.
        #[arg(long)]
        session: String,
        /// Session file (TOML, SPEC §6).
        #[arg(long)]
        config: PathBuf,
        /// Run directory to write the trace and results into.
        #[arg(long)]
        out: PathBuf,
        /// Seconds to wait for every controller to connect.
        #[arg(long, default_value_t = 30.0, value_parser = shared_types::config::parse_wait_s)]
        handshake_timeout_s: f64,
        /// Lockstep: seconds to wait for a command before failing.
        #[arg(long, default_value_t = 10.0, value_parser = shared_types::config::parse_wait_s)]
        command_timeout_s: f64,
        /// Start the cycles only once the supervisor subscribes to the samples: it times the
        /// session's kill faults by them.
        #[arg(long)]
        await_supervisor: bool,
        /// A lockstep replay: the recorded run's timing.csv, imposed cycle by cycle.
        #[arg(long)]
        replay_timing: Option<PathBuf>,
        /// A controllers-only replay: publish this recorded trace's states instead of
        /// simulating the arm.
        #[arg(long)]
        playback_trace: Option<PathBuf>,
    },
    /// Measure the machine's own deadline misses: the plant's pacing with no work, no IPC.
    TimerBaseline {
        /// Session file (TOML); its rate, duration, deadline, pacing, cores and RT apply.
        #[arg(long)]
        config: PathBuf,
        /// Busy-looping threads to run meanwhile, standing in for spinning controllers or other
        /// work: on a VM, two busy vCPUs are what makes the host preempt them.
        #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u16).range(0..=64))]
        busy_threads: u16,
    },
    /// Evaluate the arm's dynamics at the states of a JSON file and print them as JSON.
    Dynamics {
        /// JSON with a `states` list of objects holding `q`, `qd`, `qdd` (rad, rad/s, rad/s^2).
        #[arg(long)]
        states: PathBuf,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Dynamics { states } => {
            let text = match shared_types::input::read_text(
                &states,
                plant_proc::dynamics_cli::STATES_FILE,
            ) {
                Ok(t) => t,
                Err(e) => {
                    shared_types::errln!("plant-proc: {e}");
                    return ExitCode::from(2);
                }
            };
            match plant_proc::dynamics_cli::evaluate_states_json(&text) {
                Ok(json) => print_then("plant-proc", &format!("{json}\n"), ExitCode::SUCCESS),
                Err(e) => {
                    shared_types::errln!("plant-proc: {}: {e}", states.display());
                    ExitCode::from(2)
                }
            }
        }
        Command::TimerBaseline {
            config,
            busy_threads,
        } => {
            let cfg = match load_config(&config) {
                Ok(c) => c,
                Err(code) => return code,
            };
            let stop = match shared_types::os::stop_flag() {
                Ok(s) => s,
                Err(e) => {
                    shared_types::errln!("plant-proc: {e}");
                    return ExitCode::FAILURE;
                }
            };
            // Run on its own, the baseline resolves a shared core as the supervisor does.
            let mut rt = cfg.realtime.clone();
            if rt.cores == CorePlacement::Shared && rt.shared_core.is_none() {
                rt.shared_core = Some(shared_types::os::highest_allowed_core());
            }
            let core = rt.core(false);
            let busy: Vec<_> = (0..busy_threads)
                .map(|_| {
                    let stop = Arc::clone(&stop);
                    std::thread::spawn(move || {
                        // Beside a pinned timer the load goes to the other cores.
                        let _off = core.map(shared_types::os::OffCore::new);
                        while !stop.load(Ordering::Relaxed) {
                            std::hint::spin_loop();
                        }
                    })
                })
                .collect();
            let mut grants = setup_realtime(core, &cfg.realtime);
            // As beside the plant: the timer waits as the plant does.
            let keeper = CoreKeeper::beside(&mut grants, cfg.realtime.pacing());
            let pacing = Pacing::from_config(&cfg, Duration::from_secs(10));
            let count = plant_proc::run_loop::timer_baseline(
                &pacing,
                cfg.cycles(),
                cfg.plant.watchdog_periods,
                &stop,
            );
            stop.store(true, Ordering::Relaxed);
            drop(keeper);
            let busy_threads = busy.len();
            for b in busy {
                let _ = b.join();
            }
            let out = TimerBaseline {
                cycles: cfg.cycles(),
                busy_threads,
                deadline_misses: count.misses,
                slipped_periods: count.slipped_periods,
                wake_jitter: shared_types::latency::LatencySummary::of(&count.lateness),
                cpu_s: shared_types::os::cpu_time_s(),
                grants,
            };
            match serde_json::to_string(&out) {
                Ok(json) => print_then("plant-proc", &format!("{json}\n"), ExitCode::SUCCESS),
                Err(e) => {
                    shared_types::errln!("plant-proc: timer baseline: {e}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Run {
            session,
            config,
            out,
            handshake_timeout_s,
            command_timeout_s,
            await_supervisor,
            replay_timing,
            playback_trace,
        } => {
            let cfg = match load_config(&config) {
                Ok(c) => c,
                Err(code) => return code,
            };
            // A session file that names no domain (one not written by the supervisor) runs
            // in the one NAFC_DOMAIN names, as the supervisor's sessions do.
            let domain = match shared_types::config::domain_or_environment(cfg.domain.as_deref()) {
                Ok(d) => d,
                Err(e) => {
                    shared_types::errln!("plant-proc: {e}");
                    return ExitCode::from(2);
                }
            };
            if let Err(e) = shared_types::services::select_domain(domain.as_deref()) {
                shared_types::errln!("plant-proc: {e}");
                return ExitCode::FAILURE;
            }
            let replay = match replay_timing.map(|p| load_timing(&p, &cfg)).transpose() {
                Ok(r) => r,
                Err(code) => return code,
            };
            let playback = match playback_trace.map(|p| load_states(&p)).transpose() {
                Ok(p) => p,
                Err(code) => return code,
            };
            run_plant(
                &cfg,
                &session,
                &out,
                Waits {
                    handshake_s: handshake_timeout_s,
                    command_s: command_timeout_s,
                    await_supervisor,
                },
                replay.as_ref(),
                playback,
            )
        }
    }
}

/// The session file, or the exit code of a refusal (2), said once on stderr.
fn load_config(path: &std::path::Path) -> Result<SessionConfig, ExitCode> {
    SessionConfig::from_file(path).map_err(|e| {
        shared_types::errln!("plant-proc: {e}");
        ExitCode::from(2)
    })
}

/// A recorded run's timing to replay, for a lockstep session of the same cycles.
fn load_timing(
    path: &std::path::Path,
    cfg: &SessionConfig,
) -> Result<shared_types::timing::Timing, ExitCode> {
    if cfg.mode != shared_types::config::Mode::Lockstep {
        shared_types::errln!("plant-proc: --replay-timing replays in lockstep only");
        return Err(ExitCode::from(2));
    }
    shared_types::timing::read_timing_faults(path, cfg.cycles()).map_err(|e| {
        shared_types::errln!("plant-proc: {e}");
        ExitCode::from(2)
    })
}

/// The states of a recorded trace, one per sample.
fn load_states(path: &std::path::Path) -> Result<Vec<plant_proc::plant::State>, ExitCode> {
    let text =
        shared_types::input::read_text(path, shared_types::run_dir::RUN_FILE).map_err(|e| {
            shared_types::errln!("plant-proc: {e}");
            ExitCode::from(2)
        })?;
    shared_types::trace::records(text.as_bytes())
        .map(|r| {
            r.map(|r| {
                let part = |f: fn(&shared_types::trace::TraceJoint) -> f64| {
                    nalgebra::Vector3::from_fn(|j, _| f(&r.joints[j]))
                };
                plant_proc::plant::join(
                    &part(|j| j.q_rad),
                    &part(|j| j.qd_rad_s),
                    &part(|j| j.ia_a),
                )
            })
        })
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| {
            shared_types::errln!("plant-proc: {}: {e}", path.display());
            ExitCode::from(2)
        })
}

/// What the plant waits for: its controllers (and the supervisor, when it follows), then each
/// lockstep command.
struct Waits {
    /// Seconds for every controller to connect.
    handshake_s: f64,
    /// Lockstep: seconds for a command.
    command_s: f64,
    /// Whether the supervisor's subscription to the samples must exist before the cycles.
    await_supervisor: bool,
}

fn run_plant(
    cfg: &SessionConfig,
    session_id: &str,
    out: &std::path::Path,
    waits: Waits,
    replay: Option<&shared_types::timing::Timing>,
    playback: Option<Vec<plant_proc::plant::State>>,
) -> ExitCode {
    let stop = match shared_types::os::stop_flag() {
        Ok(s) => s,
        Err(e) => {
            shared_types::errln!("plant-proc: {e}");
            return ExitCode::FAILURE;
        }
    };
    let mut grants = setup_realtime(cfg.realtime.core(false), &cfg.realtime);
    // Only real time sleeps between periods; the keeper lives until the session ends.
    let _keeper = (cfg.mode == Mode::Realtime)
        .then(|| CoreKeeper::beside(&mut grants, cfg.realtime.pacing()))
        .flatten();
    let mut session = PlantSession::with_trace_ring(cfg, trace_ring_rows(cfg.rate_hz));
    if let Some(states) = playback {
        if let Err(n) = session.play_back(states) {
            shared_types::errln!(
                "plant-proc: --playback-trace has {n} samples; the session has {}",
                cfg.cycles() + 1
            );
            return ExitCode::from(2);
        }
    }
    if let Some(path) = cfg.trajectory.reference_file.as_deref() {
        match shared_types::reference::read_references(path) {
            Ok(points) => session.load_reference(points),
            Err(e) => {
                shared_types::errln!("plant-proc: {e}");
                return ExitCode::from(2);
            }
        }
    }
    let from_service = cfg.trajectory.reference == shared_types::config::ReferenceSource::Service;
    let ports = match PlantPorts::create(session_id, cfg.rate_hz, from_service) {
        Ok(p) => p,
        Err(e) => {
            shared_types::errln!("plant-proc: {e}");
            return ExitCode::FAILURE;
        }
    };
    let pacing = Pacing::from_config(cfg, Duration::from_secs_f64(waits.command_s));
    let trace = std::fs::create_dir_all(out)
        .map_err(WriteError::at(out))
        .and_then(|_| {
            let yields = !cfg.link.remote_joints.is_empty();
            TraceWriter::start(&session, &cfg.trace, out, cfg.realtime.core(false), yields)
        });
    let trace = match trace {
        Ok(t) => t,
        Err(e) => {
            shared_types::errln!("plant-proc: {e}");
            return ExitCode::FAILURE;
        }
    };
    let mut responder = Responder::new(cfg.link.remote_mask());
    let mut refused = 0;
    let hs = Duration::from_secs_f64(waits.handshake_s);
    let (report, error) = match handshake(
        &ports,
        &mut responder,
        hs,
        waits.await_supervisor,
        &stop,
        &mut refused,
    ) {
        Ok(_) => {
            let (report, outcome) = run(
                &mut session,
                &ports,
                &mut responder,
                &pacing,
                &stop,
                refused,
                replay,
            );
            (Some(report), outcome.err().map(|e| e.to_string()))
        }
        Err(e) => (None, Some(e.to_string())),
    };
    drop(ports);
    let written = trace.finish().and_then(|w| {
        let mut result = plant_result(&session, report.as_ref(), error.clone(), grants);
        result.trace_writer_cpu_s = w.cpu_s;
        write_run(out, report.as_ref(), &result)
    });
    if let Err(e) = written {
        shared_types::errln!("plant-proc: {e}");
        return ExitCode::FAILURE;
    }
    match error {
        Some(e) => {
            shared_types::errln!("plant-proc: {e}");
            ExitCode::FAILURE
        }
        None => ExitCode::SUCCESS,
    }
}
