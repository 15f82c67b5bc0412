//! `supervisor bench`: real-time runs over rates, topologies and wait strategies, lockstep
//! throughput, and two baselines measured in the same run: the in-process loop (lockstep
//! without IPC) and a bare timer loop with the plant's period and deadline (the misses the
//! machine itself causes). The stack is reported against both as ratios.

use crate::inprocess::run_in_process;
use crate::run::{run_session, RunError};
use serde::{Deserialize, Serialize};
use shared_types::config::{Mode, Topology, WaitStrategy};
use shared_types::latency::LatencySummary;
use shared_types::SessionConfig;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

/// What to measure.
#[derive(Debug, Clone)]
pub struct BenchPlan {
    /// Real-time rates (Hz).
    pub rates_hz: Vec<f64>,
    /// Simulated (= wall) seconds of each real-time run.
    pub duration_s: f64,
    /// Ask for SCHED_FIFO and mlockall.
    pub rt: bool,
    /// Pin processes to cores.
    pub pin: bool,
    /// Where the runs go.
    pub dir: PathBuf,
}

/// One real-time combination.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RealtimeRow {
    /// Rate (Hz).
    pub rate_hz: f64,
    /// Topology.
    pub topology: Topology,
    /// Wait strategy.
    pub wait: WaitStrategy,
    /// Why it was not run, if it was not.
    pub skipped: Option<String>,
    /// Cycles run.
    pub cycles: u64,
    /// Cycles with a missed command / cycles.
    pub miss_rate: f64,
    /// The bare timer loop's miss rate at the same rate and wait strategy.
    pub timer_miss_rate: f64,
    /// The same with one busy thread beside it, the CPU demand of a spinning controller.
    pub loaded_timer_miss_rate: f64,
    /// miss_rate / timer_miss_rate (infinite when the timer missed nothing and the stack did).
    pub miss_ratio_to_timer: f64,
    /// Round trip (ns).
    pub round_trip: LatencySummary,
    /// Plant wake-up lateness (ns).
    pub wake_jitter: LatencySummary,
    /// Controller compute (ns).
    pub compute: LatencySummary,
    /// CPU of the plant, share of one core over the run.
    pub plant_cpu_share: f64,
    /// CPU of all controller processes together, share of one core.
    pub controllers_cpu_share: f64,
    /// Run directory.
    pub run: String,
}

/// One lockstep throughput run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LockstepRow {
    /// Topology.
    pub topology: Topology,
    /// Wait strategy.
    pub wait: WaitStrategy,
    /// Cycles.
    pub cycles: u64,
    /// Wall time of the loop (s).
    pub wall_s: f64,
    /// Cycles per second.
    pub cycles_per_s: f64,
    /// cycles_per_s / the in-process loop's.
    pub ratio_to_in_process: f64,
    /// Round trip (ns).
    pub round_trip: LatencySummary,
}

/// The bare timer loop at one rate and wait strategy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TimerRow {
    /// Rate (Hz).
    pub rate_hz: f64,
    /// How it waited.
    pub wait: WaitStrategy,
    /// Busy threads beside it.
    pub busy_threads: usize,
    /// Periods whose wake-up came after the deadline / periods.
    pub miss_rate: f64,
    /// Wake-up lateness (ns).
    pub wake_jitter: LatencySummary,
}

/// Why a combination is not run, if it is not.
fn skip_reason(topology: Topology, wait: WaitStrategy, rt: bool) -> Option<String> {
    match (topology, wait) {
        (Topology::PerJoint, WaitStrategy::Spin) => Some(
            "four busy-polling processes on two cores time-share them in scheduler slices of \
             milliseconds (measured here: 220 cycles/s in lockstep, 99.4 % misses at 1 kHz)"
                .into(),
        ),
        (_, WaitStrategy::Spin) if rt => Some(
            "busy-polling under SCHED_FIFO hits RT throttling (50 ms stalls every second)".into(),
        ),
        _ => None,
    }
}

/// The whole benchmark.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BenchReport {
    /// The machine, as Linux describes it.
    pub machine: String,
    /// Whether SCHED_FIFO was asked for.
    pub rt: bool,
    /// Whether processes were pinned.
    pub pin: bool,
    /// Seconds per real-time run.
    pub duration_s: f64,
    /// In-process lockstep baseline: 5 s at 10 kHz, cycles per second.
    pub in_process_cycles_per_s: f64,
    /// In-process wall time (s).
    pub in_process_wall_s: f64,
    /// Lockstep throughput of the stack.
    pub lockstep: Vec<LockstepRow>,
    /// Bare timer loops.
    pub timer: Vec<TimerRow>,
    /// Real-time matrix.
    pub realtime: Vec<RealtimeRow>,
}

const TOPOLOGIES: [Topology; 2] = [Topology::PerJoint, Topology::Single];
const WAITS: [WaitStrategy; 3] = [
    WaitStrategy::Event,
    WaitStrategy::Hybrid,
    WaitStrategy::Spin,
];

fn machine() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let kernel = std::fs::read_to_string("/proc/sys/kernel/osrelease").unwrap_or_default();
    format!(
        "{} x {cpu}, Linux {}",
        shared_types::os::online_cores(),
        kernel.trim()
    )
}

fn timer_baseline(
    cfg: &SessionConfig,
    dir: &Path,
    busy_threads: usize,
) -> Result<TimerRow, RunError> {
    std::fs::create_dir_all(dir).map_err(|e| RunError::Failed(e.to_string()))?;
    let path = dir.join("timer.toml");
    std::fs::write(&path, cfg.to_toml_string()).map_err(|e| RunError::Failed(e.to_string()))?;
    let exe = crate::launch::executable("plant-proc")?;
    let out = std::process::Command::new(exe)
        .args([
            "timer-baseline",
            "--config",
            &path.display().to_string(),
            "--busy-threads",
            &busy_threads.to_string(),
        ])
        .output()
        .map_err(|e| RunError::Failed(format!("timer baseline: {e}")))?;
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).map_err(|e| {
        RunError::Failed(format!(
            "timer baseline output: {e}: {}",
            String::from_utf8_lossy(&out.stderr)
        ))
    })?;
    let cycles = v["cycles"].as_u64().unwrap_or(1).max(1);
    Ok(TimerRow {
        rate_hz: cfg.rate_hz,
        wait: cfg.realtime.wait,
        busy_threads,
        miss_rate: v["deadline_misses"].as_u64().unwrap_or(0) as f64 / cycles as f64,
        wake_jitter: serde_json::from_value(v["wake_jitter"].clone()).unwrap_or_default(),
    })
}

/// Runs the plan.
pub fn run_bench(plan: &BenchPlan, stop: &AtomicBool) -> Result<BenchReport, RunError> {
    crate::run::check_run_dir(&plan.dir)?;
    // Every combination is validated before any process starts.
    for &rate in &plan.rates_hz {
        let cfg = SessionConfig {
            mode: Mode::Realtime,
            rate_hz: rate,
            duration_s: plan.duration_s,
            ..Default::default()
        };
        cfg.validate()
            .map_err(|e| RunError::BadInput(e.to_string()))?;
    }
    std::fs::create_dir_all(&plan.dir).map_err(|e| RunError::Failed(e.to_string()))?;
    // Baseline 1: the in-process loop, 5 s at 10 kHz.
    let lock_cfg = SessionConfig {
        rate_hz: 10_000.0,
        duration_s: 5.0,
        ..Default::default()
    };
    eprintln!("bench: in-process lockstep baseline ...");
    let t0 = std::time::Instant::now();
    run_in_process(&lock_cfg).map_err(|e| RunError::Failed(e.to_string()))?;
    let in_wall = t0.elapsed().as_secs_f64();
    let in_cps = lock_cfg.cycles() as f64 / in_wall;
    let mut lockstep = Vec::new();
    for topology in TOPOLOGIES {
        for wait in WAITS {
            if skip_reason(topology, wait, false).is_some() {
                continue;
            }
            let mut cfg = lock_cfg.clone();
            cfg.realtime.pin = plan.pin;
            cfg.topology = topology;
            cfg.realtime.wait = wait;
            let name = format!("lockstep_{topology:?}_{wait:?}").to_lowercase();
            eprintln!("bench: {name} ...");
            let o = run_session(&cfg, Some(plan.dir.join(&name)), false, stop)?;
            lockstep.push(LockstepRow {
                topology,
                wait,
                cycles: o.summary.cycles_run,
                wall_s: o.summary.wall_s,
                cycles_per_s: o.summary.cycles_per_s,
                ratio_to_in_process: o.summary.cycles_per_s / in_cps,
                round_trip: o.summary.latency_ns.round_trip,
            });
        }
    }
    let mut timer = Vec::new();
    let mut realtime = Vec::new();
    for &rate in &plan.rates_hz {
        for wait in WAITS {
            let mut base = SessionConfig {
                mode: Mode::Realtime,
                rate_hz: rate,
                duration_s: plan.duration_s,
                ..Default::default()
            };
            base.realtime.wait = wait;
            base.realtime.rt = plan.rt;
            base.realtime.pin = plan.pin;
            base.validate()
                .map_err(|e| RunError::BadInput(e.to_string()))?;
            let label = format!("{}hz_{wait:?}", rate as u64).to_lowercase();
            eprintln!("bench: timer baseline {label} ...");
            let t = timer_baseline(&base, &plan.dir.join(format!("timer_{label}")), 0)?;
            let loaded = timer_baseline(&base, &plan.dir.join(format!("timer_{label}_loaded")), 1)?;
            for topology in TOPOLOGIES {
                let mut cfg = base.clone();
                cfg.topology = topology;
                let name = format!("rt_{label}_{topology:?}").to_lowercase();
                if let Some(reason) = skip_reason(topology, wait, plan.rt) {
                    realtime.push(RealtimeRow {
                        rate_hz: rate,
                        topology,
                        wait,
                        skipped: Some(reason),
                        cycles: 0,
                        miss_rate: 0.0,
                        timer_miss_rate: t.miss_rate,
                        loaded_timer_miss_rate: loaded.miss_rate,
                        miss_ratio_to_timer: 0.0,
                        round_trip: Default::default(),
                        wake_jitter: Default::default(),
                        compute: Default::default(),
                        plant_cpu_share: 0.0,
                        controllers_cpu_share: 0.0,
                        run: String::new(),
                    });
                    continue;
                }
                eprintln!("bench: {name} ...");
                let o = run_session(&cfg, Some(plan.dir.join(&name)), false, stop)?;
                let s = &o.summary;
                let miss_rate = s.deadline_misses as f64 / s.cycles_run.max(1) as f64;
                let wall = s.wall_s.max(1e-9);
                realtime.push(RealtimeRow {
                    rate_hz: rate,
                    topology,
                    wait,
                    skipped: None,
                    cycles: s.cycles_run,
                    miss_rate,
                    timer_miss_rate: t.miss_rate,
                    loaded_timer_miss_rate: loaded.miss_rate,
                    miss_ratio_to_timer: if t.miss_rate > 0.0 {
                        miss_rate / t.miss_rate
                    } else if miss_rate > 0.0 {
                        f64::INFINITY
                    } else {
                        1.0
                    },
                    round_trip: s.latency_ns.round_trip,
                    wake_jitter: s.latency_ns.wake_jitter,
                    compute: s.latency_ns.controller_compute,
                    plant_cpu_share: s.plant_cpu_s / wall,
                    controllers_cpu_share: s
                        .grants
                        .controllers
                        .iter()
                        .map(|c| c.cpu_s)
                        .sum::<f64>()
                        / wall,
                    run: o.run_dir.display().to_string(),
                });
            }
            timer.push(t);
            timer.push(loaded);
        }
    }
    let report = BenchReport {
        machine: machine(),
        rt: plan.rt,
        pin: plan.pin,
        duration_s: plan.duration_s,
        in_process_cycles_per_s: in_cps,
        in_process_wall_s: in_wall,
        lockstep,
        timer,
        realtime,
    };
    let json =
        serde_json::to_string_pretty(&report).map_err(|e| RunError::Failed(e.to_string()))?;
    std::fs::write(plan.dir.join("bench.json"), json)
        .map_err(|e| RunError::Failed(e.to_string()))?;
    std::fs::write(plan.dir.join("bench.md"), render_markdown(&report))
        .map_err(|e| RunError::Failed(e.to_string()))?;
    Ok(report)
}

fn us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1e3)
}

fn pct(x: f64) -> String {
    format!("{:.3} %", x * 100.0)
}

/// The tables as markdown (also what the terminal shows).
pub fn render_markdown(r: &BenchReport) -> String {
    let mut o = String::new();
    let _ = writeln!(o, "# supervisor bench\n\nMachine: {}. SCHED_FIFO asked: {}; pinned: {}. Real-time runs of {} s each; NAFC, default session otherwise.\n", r.machine, r.rt, r.pin, r.duration_s);
    let _ = writeln!(
        o,
        "## Lockstep throughput (5 s at 10 kHz, 50,000 cycles)\n\nIn-process loop, no IPC (baseline): {:.3} s wall, {:.0} cycles/s.\n",
        r.in_process_wall_s, r.in_process_cycles_per_s
    );
    let _ = writeln!(o, "| topology | wait | wall (s) | cycles/s | ratio to in-process | round trip p50 (us) | p99 (us) |\n|---|---|---|---|---|---|---|");
    if let Some(reason) = skip_reason(Topology::PerJoint, WaitStrategy::Spin, false) {
        let _ = writeln!(o, "| PerJoint | Spin | skipped: {reason} | | | | |");
    }
    for l in &r.lockstep {
        let _ = writeln!(
            o,
            "| {:?} | {:?} | {:.3} | {:.0} | {:.3} | {} | {} |",
            l.topology,
            l.wait,
            l.wall_s,
            l.cycles_per_s,
            l.ratio_to_in_process,
            us(l.round_trip.p50),
            us(l.round_trip.p99)
        );
    }
    let _ = writeln!(o, "\n## Real time\n\nMiss rate: cycles in which a command missed its deadline (90 % of the period). Timer: a bare loop with the plant's period, deadline and wait strategy, no work, no IPC, run just before; ratio = stack / timer. Loaded timer: the same with one busy thread beside it (a spinning controller's CPU demand; with both vCPUs busy the host preempts them).\n");
    let _ = writeln!(
        o,
        "| rate (Hz) | topology | wait | miss rate | timer miss rate | ratio | loaded timer | RTT p50 | p99 | p99.9 | max (us) | wake p99 (us) | compute p50 | p99 (ns) | CPU plant | CPU controllers |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    for x in &r.realtime {
        if let Some(reason) = &x.skipped {
            let _ = writeln!(
                o,
                "| {} | {:?} | {:?} | skipped: {reason} | | | | | | | | | | | |",
                x.rate_hz, x.topology, x.wait
            );
            continue;
        }
        let _ = writeln!(
            o,
            "| {} | {:?} | {:?} | {} | {} | {:.2} | {} | {} | {} | {} | {} | {} | {} | {} | {:.0} % | {:.0} % |",
            x.rate_hz,
            x.topology,
            x.wait,
            pct(x.miss_rate),
            pct(x.timer_miss_rate),
            x.miss_ratio_to_timer,
            pct(x.loaded_timer_miss_rate),
            us(x.round_trip.p50),
            us(x.round_trip.p99),
            us(x.round_trip.p99_9),
            us(x.round_trip.max),
            us(x.wake_jitter.p99),
            x.compute.p50,
            x.compute.p99,
            x.plant_cpu_share * 100.0,
            x.controllers_cpu_share * 100.0
        );
    }
    o
}
