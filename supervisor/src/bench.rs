//! `supervisor bench`: real-time runs over rates, topologies and wait strategies, lockstep
//! throughput, and two baselines measured in the same run: the in-process loop (lockstep
//! without IPC) and a bare timer loop with the plant's period and deadline (the misses the
//! machine itself causes). The stack is reported against both as ratios.

use crate::inprocess::{run_in_process, run_in_process_realtime, InProcessRealtime};
use crate::report::us;
use crate::run::{io_err, run_session, RunError, TimerBaselineError};
use crate::stats::{mean, median};
use crate::table::{Column, Table};
use serde::{Deserialize, Serialize};
use shared_types::config::{
    spelling, CorePlacement, Handoff, Mode, PacingStrategy, Topology, WaitStrategy,
};
use shared_types::latency::LatencySummary;
use shared_types::run_dir::{self, TimerBaseline};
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
    /// Core placements to measure.
    pub cores: Vec<CorePlacement>,
    /// Rounds of the real-time matrix (at least 1): each session bracketed by its own bare
    /// timer, and each round with its own loaded timer.
    pub rounds: usize,
    /// Nice value of every process measured.
    pub nice: i32,
    /// Busy loops beside every measurement (other work on the machine), one per allowed core
    /// in turn; 0 for none.
    pub load: usize,
    /// Where the runs go.
    pub dir: PathBuf,
}

/// Busy processes (`sh` spinning at nice 0), each pinned to one core: other work on the
/// machine, beside which the bench measures. They die with the supervisor however it ends,
/// and when the value is dropped.
pub struct BusyLoad {
    children: Vec<std::process::Child>,
    cores: Vec<usize>,
}

impl BusyLoad {
    /// `n` loops on `cores` in turn.
    pub fn start(n: usize, cores: &[usize]) -> Result<Self, RunError> {
        use std::os::unix::process::CommandExt;
        let mut load = Self {
            children: Vec::with_capacity(n),
            cores: cores.iter().copied().cycle().take(n).collect(),
        };
        for core in load.cores.clone() {
            let mut cmd = std::process::Command::new("sh");
            cmd.args(["-c", "while :; do :; done"])
                .stdin(std::process::Stdio::null())
                .stdout(std::process::Stdio::null())
                .stderr(std::process::Stdio::null());
            // SAFETY: only async-signal-safe calls between fork and exec.
            unsafe {
                cmd.pre_exec(move || {
                    libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                    if libc::getppid() == 1 {
                        libc::_exit(1);
                    }
                    let mut set: libc::cpu_set_t = std::mem::zeroed();
                    libc::CPU_SET(core, &mut set);
                    libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
                    Ok(())
                });
            }
            let child = cmd.spawn().map_err(io_err(Path::new("sh")))?;
            load.children.push(child);
        }
        Ok(load)
    }

    /// The core of each loop.
    pub fn cores(&self) -> &[usize] {
        &self.cores
    }
}

impl Drop for BusyLoad {
    fn drop(&mut self) {
        for c in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// One real-time combination in one round.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RealtimeRow {
    /// Round of the matrix (0-based).
    pub round: usize,
    /// Rate (Hz).
    pub rate_hz: f64,
    /// Topology.
    pub topology: Topology,
    /// Wait strategy.
    pub wait: WaitStrategy,
    /// Core placement.
    pub cores: CorePlacement,
    /// The plant's pacing.
    pub pacing: PacingStrategy,
    /// Whether the processes asked for SCHED_FIFO (`--rt`, or auto's choice).
    #[serde(default)]
    pub sched_fifo: bool,
    /// Why it was not run, if it was not.
    pub skipped: Option<String>,
    /// Cycles run.
    pub cycles: u64,
    /// Cycles with a missed command / cycles.
    pub miss_rate: f64,
    /// The part of `miss_rate` in which the plant itself began the cycle late (stalled),
    /// before any IPC: what the machine cost, where the rest is what the stack did.
    #[serde(default)]
    pub plant_late_rate: f64,
    /// Wall time over the simulated time of the cycles run (1 when the session kept its
    /// rate; `Summary::pace`).
    #[serde(default)]
    pub stretch: f64,
    /// The bare timer loop's miss rate at the same rate, pacing and core, run for half the
    /// session's duration just before it and half just after, pooled.
    pub timer_miss_rate: f64,
    /// The same with one busy thread beside it, the CPU demand of a spinning controller.
    pub loaded_timer_miss_rate: f64,
    /// miss_rate / timer_miss_rate (infinite when the timer missed nothing and the stack did,
    /// which JSON writes as null).
    #[serde(deserialize_with = "null_as_infinity")]
    pub miss_ratio_to_timer: f64,
    /// miss_rate / loaded_timer_miss_rate.
    #[serde(deserialize_with = "null_as_infinity")]
    pub miss_ratio_to_loaded_timer: f64,
    /// The closed loop in one process in real time, with the timer's pacing, core and
    /// schedule (once per round and rate): the misses of the work itself, without IPC.
    #[serde(default)]
    pub in_process_miss_rate: f64,
    /// miss_rate / in_process_miss_rate.
    #[serde(default, deserialize_with = "null_as_infinity")]
    pub miss_ratio_to_in_process: f64,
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
    /// Core placement.
    pub cores: CorePlacement,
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

/// The closed loop in one process in real time, at one rate, pacing and placement.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InProcessRealtimeRow {
    /// Rate (Hz).
    pub rate_hz: f64,
    /// How it waited for each period (the bare timer's).
    pub pacing: PacingStrategy,
    /// Where it ran.
    pub cores: CorePlacement,
    /// Whether it asked for SCHED_FIFO.
    pub sched_fifo: bool,
    /// Round of the matrix (0-based).
    pub round: usize,
    /// What it measured.
    pub measured: InProcessRealtime,
}

/// The bare timer loop at one rate and wait strategy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TimerRow {
    /// Rate (Hz).
    pub rate_hz: f64,
    /// How it waited for each period.
    pub pacing: PacingStrategy,
    /// Where it ran: pinned to the plant's core, or not.
    pub cores: CorePlacement,
    /// Whether it asked for SCHED_FIFO, as the plant of its session does.
    #[serde(default)]
    pub sched_fifo: bool,
    /// Round of the matrix (0-based).
    pub round: usize,
    /// Busy threads beside it (off its core when it is pinned).
    pub busy_threads: usize,
    /// Periods whose wake-up came after the deadline / periods.
    pub miss_rate: f64,
    /// Periods its schedule slipped by after stalls, as a plant's does (not misses).
    #[serde(default)]
    pub slipped_periods: u64,
    /// Wake-up lateness (ns).
    pub wake_jitter: LatencySummary,
    /// Periods timed.
    #[serde(default)]
    pub cycles: u64,
    /// Periods whose wake-up came after the deadline.
    #[serde(default)]
    pub deadline_misses: u64,
    /// The session this timer brackets, and on which side; none for a round's loaded timer.
    #[serde(default)]
    pub brackets: Option<Bracket>,
}

/// Where a bare timer ran beside the session it is the floor of: the machine's episodes of
/// late wake-ups last from a second to minutes here, so a timer measured 10-30 s away can
/// miss the session's episode, or catch one the session did not have.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Bracket {
    /// The session's run, by its name in the bench directory.
    pub session: String,
    /// Before or after it.
    pub side: Side,
}

/// One side of a session.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    /// Just before the session starts.
    Before,
    /// Just after it ends.
    After,
}

/// Why a combination is not run, if it is not: validation refuses it, or it cannot work here.
fn skip_reason(cfg: &SessionConfig) -> Option<String> {
    if let Err(e) = cfg.validate() {
        return Some(format!("refused by validation: {e}"));
    }
    if cfg.realtime.cores == CorePlacement::Auto && cfg.realtime.wait != WaitStrategy::Event {
        return Some(format!(
            "with wait = \"{}\" auto chooses any: see the rows of any",
            cfg.realtime.wait.name()
        ));
    }
    match (cfg.topology, cfg.realtime.wait) {
        (Topology::PerJoint, WaitStrategy::Spin) => Some(
            "four busy-polling processes on two cores time-share them in scheduler slices of \
             milliseconds (measured here: 220 cycles/s in lockstep, 99.4 % misses at 1 kHz)"
                .into(),
        ),
        _ => None,
    }
}

/// The whole benchmark.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BenchReport {
    /// The machine, as Linux describes it.
    pub machine: String,
    /// Whether SCHED_FIFO was asked for every session (`--rt`); otherwise each placement
    /// decides, and each row says what it got.
    pub rt: bool,
    /// Nice value asked for.
    #[serde(default)]
    pub nice: i32,
    /// Busy loops that ran beside every measurement, and their cores.
    #[serde(default)]
    pub load_cores: Vec<usize>,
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
    /// The in-process loop in real time.
    #[serde(default)]
    pub in_process_realtime: Vec<InProcessRealtimeRow>,
}

const TOPOLOGIES: [Topology; 2] = [Topology::PerJoint, Topology::Single];
const WAITS: [WaitStrategy; 3] = [
    WaitStrategy::Event,
    WaitStrategy::Hybrid,
    WaitStrategy::Spin,
];

pub(crate) fn machine() -> String {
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
    round: usize,
    busy_threads: usize,
    brackets: Option<Bracket>,
) -> Result<TimerRow, RunError> {
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let path = dir.join(shared_types::run_dir::TIMER_SESSION_FILE);
    std::fs::write(&path, cfg.to_toml_string()).map_err(io_err(&path))?;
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
        .map_err(TimerBaselineError::Spawn)?;
    if !out.status.success() {
        return Err(TimerBaselineError::Failed(
            String::from_utf8_lossy(&out.stderr).trim().to_string(),
        )
        .into());
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    let baseline: TimerBaseline =
        shared_types::run_dir::parse_result(Path::new("plant-proc timer-baseline"), &stdout)
            .map_err(TimerBaselineError::Output)?;
    Ok(TimerRow {
        rate_hz: cfg.rate_hz,
        pacing: cfg.realtime.pacing(),
        cores: cfg.realtime.cores,
        sched_fifo: cfg.realtime.sched_fifo(),
        round,
        busy_threads,
        miss_rate: baseline.miss_rate(),
        slipped_periods: baseline.slipped_periods,
        wake_jitter: baseline.wake_jitter,
        cycles: baseline.cycles,
        deadline_misses: baseline.deadline_misses,
        brackets,
    })
}

/// Runs the plan.
pub fn run_bench(plan: &BenchPlan, stop: &AtomicBool) -> Result<BenchReport, RunError> {
    crate::run::check_run_dir(&plan.dir)?;
    // Every rate is validated before any process starts.
    for &rate in &plan.rates_hz {
        realtime_config(rate, plan)
            .validate()
            .map_err(|e| RunError::BadInput(e.to_string()))?;
    }
    std::fs::create_dir_all(&plan.dir).map_err(io_err(&plan.dir))?;
    let load = BusyLoad::start(plan.load, &shared_types::os::allowed_cores())?;
    let load_cores = load.cores().to_vec();
    if plan.load > 0 {
        shared_types::errln!(
            "bench: beside {} busy loops (nice 0) on cores {load_cores:?}",
            plan.load
        );
        // Long enough for auto's look at the cores (50 ms) to see them.
        std::thread::sleep(std::time::Duration::from_millis(300));
    }
    // Baseline 1: the in-process loop, 5 s at 10 kHz.
    let mut lock_cfg = SessionConfig {
        rate_hz: 10_000.0,
        duration_s: 5.0,
        ..Default::default()
    };
    lock_cfg.realtime.nice = plan.nice;
    shared_types::errln!("bench: in-process lockstep baseline ...");
    let t0 = std::time::Instant::now();
    run_in_process(&lock_cfg)?;
    let in_wall = t0.elapsed().as_secs_f64();
    let in_cps = lock_cfg.cycles() as f64 / in_wall;
    let mut lockstep = Vec::new();
    for cfg in combinations(&lock_cfg, &plan.cores) {
        if skip_reason(&cfg).is_some() {
            continue;
        }
        let name = format!("lockstep_{}", label(&cfg));
        shared_types::errln!("bench: {name} ...");
        let o = run_session(&cfg, Some(plan.dir.join(&name)), false, stop)?;
        lockstep.push(LockstepRow {
            topology: cfg.topology,
            wait: cfg.realtime.wait,
            cores: cfg.realtime.cores,
            cycles: o.summary.cycles_run,
            wall_s: o.summary.wall_s,
            cycles_per_s: o.summary.cycles_per_s,
            ratio_to_in_process: o.summary.cycles_per_s / in_cps,
            round_trip: o.summary.latency_ns.round_trip,
        });
    }
    let mut timer: Vec<TimerRow> = Vec::new();
    let mut in_process = Vec::new();
    let mut realtime = Vec::new();
    for round in 0..plan.rounds.max(1) {
        for &rate in &plan.rates_hz {
            let base = realtime_config(rate, plan);
            for cfg in combinations(&base, &plan.cores) {
                let skipped = skip_reason(&cfg);
                // What the session will get here; its baselines run so.
                let chosen = placed(&cfg);
                // The bare timer loop beside a busy thread, once per round, rate, pacing and
                // placement.
                let (loaded, work) = match skipped {
                    Some(_) => (None, None),
                    None => (
                        Some(loaded_timer_for(&mut timer, &chosen, &plan.dir, round)?),
                        Some(in_process_for(&mut in_process, &chosen, round, stop)?),
                    ),
                };
                let mut row = RealtimeRow {
                    round,
                    rate_hz: rate,
                    topology: cfg.topology,
                    wait: cfg.realtime.wait,
                    cores: cfg.realtime.cores,
                    pacing: chosen.realtime.pacing(),
                    sched_fifo: chosen.realtime.sched_fifo(),
                    skipped,
                    cycles: 0,
                    miss_rate: 0.0,
                    plant_late_rate: 0.0,
                    stretch: 0.0,
                    timer_miss_rate: 0.0,
                    loaded_timer_miss_rate: loaded.unwrap_or(0.0),
                    miss_ratio_to_timer: 0.0,
                    miss_ratio_to_loaded_timer: 0.0,
                    in_process_miss_rate: work.unwrap_or(0.0),
                    miss_ratio_to_in_process: 0.0,
                    round_trip: Default::default(),
                    wake_jitter: Default::default(),
                    compute: Default::default(),
                    plant_cpu_share: 0.0,
                    controllers_cpu_share: 0.0,
                    run: String::new(),
                };
                if row.skipped.is_none() {
                    let name = format!("rt_{}hz_{}_round{round}", rate as u64, label(&cfg));
                    // Baseline 2: the bare timer loop just before and just after the session.
                    let mut bracket =
                        |side| bracketing_timer(&mut timer, &chosen, &plan.dir, round, &name, side);
                    let before = bracket(Side::Before)?;
                    shared_types::errln!("bench: {name} ...");
                    let o = run_session(&cfg, Some(plan.dir.join(&name)), false, stop)?;
                    let after = bracket(Side::After)?;
                    row.timer_miss_rate = (before.deadline_misses + after.deadline_misses) as f64
                        / (before.cycles + after.cycles).max(1) as f64;
                    let s = &o.summary;
                    // What the session got, which its own look at the cores chose.
                    if let Some(p) = &s.placement {
                        row.pacing = p.pacing;
                        row.sched_fifo = p.sched_fifo;
                    }
                    let wall = s.wall_s.max(1e-9);
                    row.cycles = s.cycles_run;
                    row.miss_rate = s.deadline_misses as f64 / s.cycles_run.max(1) as f64;
                    row.plant_late_rate = s.plant_late_cycles as f64 / s.cycles_run.max(1) as f64;
                    row.stretch = s.pace.map_or(0.0, |p| p.stretch);
                    row.miss_ratio_to_timer = ratio(row.miss_rate, row.timer_miss_rate);
                    row.miss_ratio_to_loaded_timer =
                        ratio(row.miss_rate, row.loaded_timer_miss_rate);
                    row.miss_ratio_to_in_process = ratio(row.miss_rate, row.in_process_miss_rate);
                    row.round_trip = s.latency_ns.round_trip;
                    row.wake_jitter = s.latency_ns.wake_jitter;
                    row.compute = s.latency_ns.controller_compute;
                    row.plant_cpu_share = s.plant_cpu_s / wall;
                    row.controllers_cpu_share =
                        s.grants.controllers.iter().map(|c| c.cpu_s).sum::<f64>() / wall;
                    row.run = o.run_dir.display().to_string();
                }
                realtime.push(row);
            }
        }
    }
    let report = BenchReport {
        machine: machine(),
        rt: plan.rt,
        nice: plan.nice,
        load_cores,
        duration_s: plan.duration_s,
        in_process_cycles_per_s: in_cps,
        in_process_wall_s: in_wall,
        lockstep,
        timer,
        realtime,
        in_process_realtime: in_process,
    };
    shared_types::files::write_json(&plan.dir.join(run_dir::BENCH_FILE), &report)?;
    let md_path = plan.dir.join(run_dir::BENCH_REPORT_FILE);
    std::fs::write(&md_path, render_markdown(&report)).map_err(io_err(&md_path))?;
    Ok(report)
}

/// The miss rate of the bare timer loop beside one busy thread, for `cfg`'s rate, pacing and
/// placement, measured the first time a round asks for it.
fn loaded_timer_for(
    timer: &mut Vec<TimerRow>,
    cfg: &SessionConfig,
    dir: &Path,
    round: usize,
) -> Result<f64, RunError> {
    // The default's timer is that of what auto chooses here.
    let cfg = &timer_config(cfg);
    let pacing = cfg.realtime.pacing();
    let cores = cfg.realtime.cores;
    let fifo = cfg.realtime.sched_fifo();
    if let Some(t) = timer.iter().find(|t| {
        t.rate_hz == cfg.rate_hz
            && t.pacing == pacing
            && t.cores == cores
            && t.sched_fifo == fifo
            && t.round == round
            && t.brackets.is_none()
    }) {
        return Ok(t.miss_rate);
    }
    let name = format!(
        "timer_{}hz_{pacing:?}{}_{cores:?}_busy1_round{round}",
        cfg.rate_hz as u64,
        if fifo { "_fifo" } else { "" }
    )
    .to_lowercase();
    shared_types::errln!("bench: {name} ...");
    let row = timer_baseline(cfg, &dir.join(name), round, 1, None)?;
    let rate = row.miss_rate;
    timer.push(row);
    Ok(rate)
}

/// The miss rate of the closed loop in one process in real time for half of `cfg`'s duration,
/// with the bare timer's rate, pacing and placement, measured the first time a round asks for
/// it; on a thread of its own, which it pins and schedules as the plant's.
fn in_process_for(
    rows: &mut Vec<InProcessRealtimeRow>,
    cfg: &SessionConfig,
    round: usize,
    stop: &AtomicBool,
) -> Result<f64, RunError> {
    let cfg = SessionConfig {
        duration_s: cfg.duration_s / 2.0,
        ..timer_config(cfg)
    };
    let (pacing, cores, fifo) = (
        cfg.realtime.pacing(),
        cfg.realtime.cores,
        cfg.realtime.sched_fifo(),
    );
    if let Some(row) = rows.iter().find(|x| {
        x.rate_hz == cfg.rate_hz
            && x.pacing == pacing
            && x.cores == cores
            && x.sched_fifo == fifo
            && x.round == round
    }) {
        return Ok(row.measured.miss_rate());
    }
    shared_types::errln!(
        "bench: in-process real time at {} Hz ({}) ...",
        cfg.rate_hz,
        pacing_cell(pacing, fifo)
    );
    let measured = std::thread::scope(|s| {
        s.spawn(|| run_in_process_realtime(&cfg, stop))
            .join()
            .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
    })?;
    let rate = measured.miss_rate();
    rows.push(InProcessRealtimeRow {
        rate_hz: cfg.rate_hz,
        pacing,
        cores,
        sched_fifo: fifo,
        round,
        measured,
    });
    Ok(rate)
}

/// The bare timer loop for half of session `session`'s duration, on one `side` of it.
fn bracketing_timer(
    timer: &mut Vec<TimerRow>,
    cfg: &SessionConfig,
    dir: &Path,
    round: usize,
    session: &str,
    side: Side,
) -> Result<TimerRow, RunError> {
    let cfg = SessionConfig {
        duration_s: cfg.duration_s / 2.0,
        ..timer_config(cfg)
    };
    let name = format!("timer_{session}_{side:?}").to_lowercase();
    shared_types::errln!("bench: {name} ...");
    let brackets = Bracket {
        session: session.to_string(),
        side,
    };
    let row = timer_baseline(&cfg, &dir.join(name), round, 0, Some(brackets))?;
    timer.push(row.clone());
    Ok(row)
}

/// The bare timer's session for `cfg`: resolved as the supervisor resolves it, and pacing by
/// spin where the session's processes poll and yield. Their core never idles, while a
/// hybrid timer alone on its core sleeps, and an idle vCPU wakes late here (0.115-0.168 % at
/// 10 kHz against 0-0.023 % for the spinning timer in the same rounds,
/// `docs/bench/yield-ab.md`): the spinning timer is the floor such a session is held to.
fn timer_config(cfg: &SessionConfig) -> SessionConfig {
    let mut cfg = resolved(cfg);
    if cfg.mode == Mode::Realtime && cfg.handoff() == Handoff::Yielded {
        cfg.realtime.pacing = Some(PacingStrategy::Spin);
    }
    cfg
}

/// `cfg` with its placement resolved as the supervisor resolves it on this machine when it is
/// quiet (`auto` chosen, `shared` given its core); the session itself is run unresolved, so
/// its report says what it chose. A resolved session resolves to itself.
fn resolved(cfg: &SessionConfig) -> SessionConfig {
    resolved_with(cfg, None)
}

/// `cfg` resolved as a session started now would be, with the same look at the cores
/// (`placement::busy_share`): beside other work its baselines then run as its session will.
fn placed(cfg: &SessionConfig) -> SessionConfig {
    let allowed = shared_types::os::allowed_cores();
    resolved_with(cfg, crate::placement::busy_share(cfg, &allowed))
}

fn resolved_with(cfg: &SessionConfig, busy: Option<f64>) -> SessionConfig {
    let mut cfg = cfg.clone();
    let p = crate::placement::resolve_unclaimed(&cfg, busy);
    crate::placement::apply(&p, &mut cfg);
    cfg
}

/// The default session in real time at `rate_hz`, with the plan's OS settings.
fn realtime_config(rate_hz: f64, plan: &BenchPlan) -> SessionConfig {
    let mut cfg = SessionConfig {
        mode: Mode::Realtime,
        rate_hz,
        duration_s: plan.duration_s,
        ..Default::default()
    };
    // Without --rt each placement decides (auto asks for SCHED_FIFO where it helps).
    cfg.realtime.rt = plan.rt.then_some(true);
    cfg.realtime.nice = plan.nice;
    cfg
}

/// `base` for every placement, topology and wait strategy, in that order.
fn combinations(base: &SessionConfig, cores: &[CorePlacement]) -> Vec<SessionConfig> {
    let mut out = Vec::new();
    for &placement in cores {
        for topology in TOPOLOGIES {
            for wait in WAITS {
                let mut cfg = base.clone();
                cfg.topology = topology;
                cfg.realtime.wait = wait;
                cfg.realtime.cores = placement;
                out.push(cfg);
            }
        }
    }
    out
}

fn label(cfg: &SessionConfig) -> String {
    format!(
        "{:?}_{:?}_{:?}",
        cfg.topology, cfg.realtime.wait, cfg.realtime.cores
    )
    .to_lowercase()
}

/// A ratio read back from `bench.json`: serde_json writes an infinite one as null.
fn null_as_infinity<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::INFINITY))
}

/// stack / baseline; infinite when the baseline missed nothing and the stack did.
fn ratio(stack: f64, baseline: f64) -> f64 {
    if baseline > 0.0 {
        stack / baseline
    } else if stack > 0.0 {
        f64::INFINITY
    } else {
        1.0
    }
}

/// A session's timer: the pooled rate, and the misses before and after it.
fn timer_cell(r: &BenchReport, x: &RealtimeRow) -> String {
    let session = Path::new(&x.run).file_name().map(|n| n.to_string_lossy());
    let misses = |side| {
        r.timer
            .iter()
            .find(|t| {
                t.brackets.as_ref().is_some_and(|b| {
                    b.side == side && Some(b.session.as_str()) == session.as_deref()
                })
            })
            .map(|t| t.deadline_misses)
    };
    match (misses(Side::Before), misses(Side::After)) {
        (Some(before), Some(after)) => {
            format!("{} ({before} / {after})", pct(x.timer_miss_rate))
        }
        // A bench of an earlier build measured one timer per round.
        _ => pct(x.timer_miss_rate),
    }
}

/// How a loop waited, and whether at SCHED_FIFO.
fn pacing_cell(pacing: PacingStrategy, sched_fifo: bool) -> String {
    format!(
        "{}{}",
        spelling(&pacing),
        if sched_fifo { ", FIFO" } else { "" }
    )
}

fn pct(x: f64) -> String {
    format!("{:.3} %", x * 100.0)
}

/// The in-process real-time runs: how often the work itself missed, and how long it took.
fn render_in_process(o: &mut String, r: &BenchReport) {
    if r.in_process_realtime.is_empty() {
        return;
    }
    let mut t = Table::new(
        [
            "round",
            "rate (Hz)",
            "cores",
            "pacing",
            "cycles",
            "misses",
            "late starts",
            "slipped",
            "wake p99 (us)",
            "commands p50",
            "p99 (us)",
            "period work p50",
            "p99",
            "p99.9",
            "max (us)",
        ]
        .map(Column::markdown)
        .into(),
    );
    for x in &r.in_process_realtime {
        let m = &x.measured;
        t.row([
            (x.round + 1).to_string(),
            x.rate_hz.to_string(),
            spelling(&x.cores),
            pacing_cell(x.pacing, x.sched_fifo),
            m.cycles.to_string(),
            format!("{} ({})", m.deadline_misses, pct(m.miss_rate())),
            m.late_starts.to_string(),
            m.slipped_periods.to_string(),
            us(m.wake_jitter.p99),
            us(m.to_commands.p50),
            us(m.to_commands.p99),
            us(m.period_work.p50),
            us(m.period_work.p99),
            us(m.period_work.p99_9),
            us(m.period_work.max),
        ]);
    }
    let _ = write!(
        o,
        "\n## In-process real time\n\nThe closed loop in one thread (no IPC), as the in-process column above. Misses: commands ready at or after the deadline; late starts: the part of them whose period began late (what the bare timer counts); period work: from the period's start to the next state integrated.\n\n{}",
        t.markdown()
    );
}

/// With more than one round: each combination's miss rates over the rounds, their median, and
/// the median of the same rounds' timer baselines.
fn render_rounds(o: &mut String, r: &BenchReport) {
    let run: Vec<&RealtimeRow> = r.realtime.iter().filter(|x| x.skipped.is_none()).collect();
    if !run.iter().any(|x| x.round > 0) {
        return;
    }
    let mut t = Table::new(
        [
            "rate (Hz)",
            "topology",
            "wait",
            "cores",
            "miss rate per round",
            "median",
            "timer median",
            "ratio",
            "mean",
            "timer mean",
            "ratio of means",
            "loaded timer median",
            "ratio",
            "in-process mean",
            "ratio of means",
        ]
        .map(Column::markdown)
        .into(),
    );
    let mut seen: Vec<(u64, Topology, WaitStrategy, CorePlacement)> = Vec::new();
    for x in &run {
        let key = (x.rate_hz as u64, x.topology, x.wait, x.cores);
        if seen.contains(&key) {
            continue;
        }
        seen.push(key);
        let same: Vec<&&RealtimeRow> = run
            .iter()
            .filter(|y| (y.rate_hz as u64, y.topology, y.wait, y.cores) == key)
            .collect();
        let column = |f: fn(&RealtimeRow) -> f64| same.iter().map(|y| f(y)).collect::<Vec<_>>();
        let (misses, timers) = (column(|y| y.miss_rate), column(|y| y.timer_miss_rate));
        let per_round: Vec<String> = misses.iter().map(|m| pct(*m)).collect();
        let (miss, timer) = (median(&misses), median(&timers));
        // The rounds are of equal length, so the means are the pooled rates.
        let (miss_mean, timer_mean) = (mean(&misses), mean(&timers));
        let loaded = median(&column(|y| y.loaded_timer_miss_rate));
        let work_mean = mean(&column(|y| y.in_process_miss_rate));
        t.row([
            x.rate_hz.to_string(),
            spelling(&x.topology),
            spelling(&x.wait),
            spelling(&x.cores),
            per_round.join(", "),
            pct(miss),
            pct(timer),
            format!("{:.2}", ratio(miss, timer)),
            pct(miss_mean),
            pct(timer_mean),
            format!("{:.2}", ratio(miss_mean, timer_mean)),
            pct(loaded),
            format!("{:.2}", ratio(miss, loaded)),
            pct(work_mean),
            format!("{:.2}", ratio(miss_mean, work_mean)),
        ]);
    }
    let _ = write!(
        o,
        "\n## Over the rounds\n\nMean: every round's cycles pooled. Where a round misses a few cycles, the ratio of means is the steadier one: a round in which the timer missed 0 or 1 decides the ratio of medians.\n\n{}",
        t.markdown()
    );
}

/// A finished bench's tables again, rendered by this build from the bench's `bench.json`
/// (so a bench of an earlier build shows the columns it measured in today's layout).
pub fn report_again(dir: &Path) -> Result<String, run_dir::ResultError> {
    let report: BenchReport = run_dir::read_result(&dir.join(run_dir::BENCH_FILE))?;
    Ok(render_markdown(&report))
}

/// The tables as markdown (also what the terminal shows).
pub fn render_markdown(r: &BenchReport) -> String {
    let mut o = String::new();
    let fifo = if r.rt {
        "asked of every session"
    } else {
        "where the placement asks for it (pacing \"FIFO\")"
    };
    let load = match r.load_cores.len() {
        0 => "nothing beside it".to_string(),
        n => format!(
            "beside {n} busy loops (nice 0) on cores {:?}, every baseline too",
            r.load_cores
        ),
    };
    let _ = writeln!(o, "# supervisor bench\n\nMachine: {}. SCHED_FIFO: {fifo}; nice {}. Real-time runs of {} s each; NAFC, default session otherwise; {load}.\n", r.machine, r.nice, r.duration_s);
    let _ = writeln!(
        o,
        "## Lockstep throughput (5 s at 10 kHz, 50,000 cycles)\n\nIn-process loop, no IPC (baseline): {:.3} s wall, {:.0} cycles/s.\n",
        r.in_process_wall_s, r.in_process_cycles_per_s
    );
    let mut t = Table::new(
        [
            "topology",
            "wait",
            "cores",
            "wall (s)",
            "cycles/s",
            "ratio to in-process",
            "round trip p50 (us)",
            "p99 (us)",
        ]
        .map(Column::markdown)
        .into(),
    );
    for l in &r.lockstep {
        t.row([
            spelling(&l.topology),
            spelling(&l.wait),
            spelling(&l.cores),
            format!("{:.3}", l.wall_s),
            format!("{:.0}", l.cycles_per_s),
            format!("{:.3}", l.ratio_to_in_process),
            us(l.round_trip.p50),
            us(l.round_trip.p99),
        ]);
    }
    let _ = write!(o, "{}", t.markdown());
    let _ = writeln!(o, "\n## Real time\n\nMiss rate: cycles in which a command missed its deadline (90 % of the period). Plant late: the part of them the plant itself began late, stalled before it sent the sample (the machine's share; the rest is the stack's). Stretch: the session's wall time over the simulated time of its cycles (1.000 when it kept its rate). Timer: a bare loop with the plant's period, deadline, pacing, core and schedule (after a stall of the watchdog's periods it slips, as the plant's does, instead of counting each lost period), no work, no IPC, run just before the session and just after it, for half its duration each, and pooled (the machine's episodes of late wake-ups come and go within seconds here, so a timer measured further away can miss the session's, or catch one of its own); where the processes poll and yield (handoff yielded), whose core never idles, the timer spins instead of pacing by hybrid on an idle core; ratio = stack / timer. Loaded timer: the same for the whole duration, once per round, with one busy thread beside it, off the timer's core when that is pinned (the CPU demand of a spinning controller, or of other work on the machine; with both vCPUs busy the host preempts them). In-process: the closed loop in one thread, paced, pinned and scheduled as the timer is, for half the duration, once per round: the plant's sample, every joint's update and the integration in each period, with no IPC; ratio = stack / in-process. Where the in-process loop misses as often as the stack, the period's work (not the separate processes) is what exposes the loop to the machine's stalls.\n");
    let mut t = Table::new(
        [
            "round",
            "rate (Hz)",
            "topology",
            "wait",
            "cores",
            "pacing",
            "miss rate",
            "plant late",
            "stretch",
            "timer (misses before / after)",
            "ratio",
            "loaded timer",
            "ratio",
            "in-process",
            "ratio",
            "RTT p50",
            "p99",
            "p99.9",
            "max (us)",
            "wake p99 (us)",
            "compute p50",
            "p99 (ns)",
            "CPU plant",
            "CPU controllers",
        ]
        .map(Column::markdown)
        .into(),
    );
    for x in r.realtime.iter().filter(|x| x.skipped.is_none()) {
        t.row([
            (x.round + 1).to_string(),
            x.rate_hz.to_string(),
            spelling(&x.topology),
            spelling(&x.wait),
            spelling(&x.cores),
            pacing_cell(x.pacing, x.sched_fifo),
            pct(x.miss_rate),
            pct(x.plant_late_rate),
            format!("{:.3}", x.stretch),
            timer_cell(r, x),
            format!("{:.2}", x.miss_ratio_to_timer),
            pct(x.loaded_timer_miss_rate),
            format!("{:.2}", x.miss_ratio_to_loaded_timer),
            pct(x.in_process_miss_rate),
            format!("{:.2}", x.miss_ratio_to_in_process),
            us(x.round_trip.p50),
            us(x.round_trip.p99),
            us(x.round_trip.p99_9),
            us(x.round_trip.max),
            us(x.wake_jitter.p99),
            x.compute.p50.to_string(),
            x.compute.p99.to_string(),
            format!("{:.0} %", x.plant_cpu_share * 100.0),
            format!("{:.0} %", x.controllers_cpu_share * 100.0),
        ]);
    }
    let _ = write!(o, "{}", t.markdown());
    render_in_process(&mut o, r);
    render_rounds(&mut o, r);
    let mut skipped: Vec<String> = Vec::new();
    for x in &r.realtime {
        if let Some(reason) = &x.skipped {
            let line = format!(
                "- {} / {} / {}: {reason}",
                spelling(&x.topology),
                spelling(&x.wait),
                spelling(&x.cores)
            );
            if !skipped.contains(&line) {
                skipped.push(line);
            }
        }
    }
    if !skipped.is_empty() {
        let _ = writeln!(o, "\nNot run in real time, at any rate:\n");
        for line in skipped {
            let _ = writeln!(o, "{line}");
        }
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    fn session(text: &str) -> SessionConfig {
        SessionConfig::from_toml_str(text, "test").expect("valid")
    }

    /// A round whose timer missed nothing reads back from `bench.json` as it was written:
    /// serde_json writes the infinite ratio as null.
    #[test]
    fn an_infinite_ratio_reads_back() {
        #[derive(Deserialize)]
        struct Ratio {
            #[serde(deserialize_with = "null_as_infinity")]
            r: f64,
        }
        let written = serde_json::json!({ "r": ratio(1e-4, 0.0) }).to_string();
        assert_eq!(written, r#"{"r":null}"#);
        let back: Ratio = serde_json::from_str(&written).expect("reads back");
        assert_eq!(back.r, f64::INFINITY);
        let finite: Ratio = serde_json::from_str(r#"{"r":2.5}"#).expect("reads back");
        assert_eq!(finite.r, 2.5);
    }

    #[test]
    fn a_session_that_polls_and_yields_is_held_to_a_spinning_timer() {
        let rt = "mode = \"realtime\"\nrate_hz = 10000.0\n";
        let shared = shared_types::os::allowed_cores().len() >= 2;
        // Per joint at 10 kHz auto paces by hybrid and the processes poll and yield.
        let per_joint = session(rt);
        assert_eq!(
            resolved(&per_joint).handoff() == Handoff::Yielded,
            shared,
            "{:?}",
            resolved(&per_joint).realtime
        );
        if shared {
            assert_eq!(
                timer_config(&per_joint).realtime.pacing(),
                PacingStrategy::Spin
            );
        }
        // Everywhere else the timer paces as the plant does.
        for text in [
            format!("{rt}topology = \"single\""),
            format!("{rt}[realtime]\ncores = \"any\"\npacing = \"sleep\""),
            "mode = \"realtime\"\nrate_hz = 1000.0\n[realtime]\ncores = \"shared\"\npacing = \"hybrid\"\nrt = true".to_string(),
        ] {
            let cfg = session(&text);
            assert_eq!(
                timer_config(&cfg).realtime.pacing(),
                resolved(&cfg).realtime.pacing(),
                "{text}"
            );
        }
    }

    /// The in-process baseline runs every period of its half of the session in real time,
    /// once per round and placement, and the bench's tables show it.
    #[test]
    fn the_in_process_baseline_runs_every_period_once_per_round() {
        let cfg = session("mode = \"realtime\"\nrate_hz = 1000.0\nduration_s = 0.4\n");
        let stop = AtomicBool::new(false);
        let mut rows = Vec::new();
        let rate = in_process_for(&mut rows, &cfg, 0, &stop).expect("runs");
        assert_eq!(rows.len(), 1);
        let m = &rows[0].measured;
        assert_eq!(m.cycles, 200, "half of 0.4 s at 1 kHz");
        assert_eq!(rate, m.miss_rate());
        assert!(m.late_starts <= m.deadline_misses);
        assert!(m.to_commands.p50 > 0 && m.to_commands.p50 <= m.period_work.p50);
        // The same round asks again: measured once.
        assert_eq!(
            in_process_for(&mut rows, &cfg, 0, &stop).expect("cached"),
            rate
        );
        assert_eq!(rows.len(), 1);
        let report = BenchReport {
            machine: "test".into(),
            rt: false,
            nice: 0,
            load_cores: Vec::new(),
            duration_s: 0.4,
            in_process_cycles_per_s: 0.0,
            in_process_wall_s: 0.0,
            lockstep: Vec::new(),
            timer: Vec::new(),
            realtime: Vec::new(),
            in_process_realtime: rows,
        };
        let md = render_markdown(&report);
        assert!(md.contains("## In-process real time"), "{md}");
        assert!(md.contains("| 200 |"), "{md}");
    }
}
