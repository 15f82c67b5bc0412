//! One control session from start to end: run directory, processes, progress, shutdown,
//! clean-up and the summary.

use crate::launch::{self, controller_args, controller_groups, describe, Process};
use crate::placement;
use crate::recovery::Tracking;
use crate::report::FaultReport;
use crate::report::{Latencies, ProcessGrants, Refused, Summary, RUN_FILE, SUMMARY_FILE};
use crate::trace::Trace;
use controller_proc::run_loop::ControllerResult;
use plant_proc::output::{PlantResult, PLANT_RESULT_FILE, ROUND_TRIP_HIST, WAKE_JITTER_HIST};
use plant_proc::run_loop::PlantEventKind;
use shared_types::config::{CorePlacement, FaultConfig, Mode};
use shared_types::latency::{self, LatencySummary};
use shared_types::os::{monotonic_ns, OffCore};
use shared_types::services::{self, Role, ServiceNames};
use shared_types::{SessionConfig, JOINTS};
use std::io::{IsTerminal, Write};
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Why a session could not run to its end.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// A process could not be started.
    #[error(transparent)]
    Launch(#[from] launch::LaunchError),
    /// The run directory could not be written.
    #[error("run directory {path}: {source}")]
    Io {
        /// The path.
        path: String,
        /// What the OS said.
        source: std::io::Error,
    },
    /// A process failed; the summary, if any, says what ran.
    #[error("{0}")]
    Failed(String),
    /// The user asked for something that cannot be done; nothing was started.
    #[error("{0}")]
    BadInput(String),
    /// Stopped by Ctrl-C or SIGTERM before anything ran.
    #[error("{0}")]
    Interrupted(String),
}

impl RunError {
    /// The exit code of the supervisor for this error: 2 for bad input, 130 for an
    /// interruption, else 1.
    pub fn exit_code(&self) -> u8 {
        match self {
            RunError::BadInput(_) => 2,
            RunError::Interrupted(_) => 130,
            _ => 1,
        }
    }
}

/// Refuses a run directory that already holds files (a run never mixes with an older one), or
/// that names, or lies under, something other than a directory.
pub fn check_run_dir(dir: &Path) -> Result<(), RunError> {
    // The nearest part of the path that exists must be a directory.
    if let Some((existing, meta)) = dir
        .ancestors()
        .filter(|a| !a.as_os_str().is_empty())
        .find_map(|a| std::fs::metadata(a).ok().map(|m| (a, m)))
    {
        if !meta.is_dir() {
            let what = if existing == dir {
                "it names an existing file, not a directory".to_string()
            } else {
                format!(
                    "{} is a file, not a directory",
                    shared_types::input::elide(&existing.display().to_string())
                )
            };
            return Err(RunError::BadInput(format!(
                "invalid --out = {}: {what}; give a new or empty directory",
                shared_types::input::elide(&dir.display().to_string())
            )));
        }
    }
    let has_files = std::fs::read_dir(dir).is_ok_and(|mut entries| entries.next().is_some());
    if has_files {
        return Err(RunError::BadInput(format!(
            "invalid --out = {}: the run directory must be new or empty, so runs never mix",
            dir.display()
        )));
    }
    Ok(())
}

/// The error of reading or writing `path`, as a `map_err` closure.
pub(crate) fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> RunError + '_ {
    move |source| RunError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// A session id unique on this machine: time and pid, in hex.
pub fn new_session_id() -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0);
    format!(
        "{:012x}",
        (nanos ^ ((std::process::id() as u64) << 40)) & 0xffff_ffff_ffff
    )
}

/// What a run left behind.
pub struct RunOutcome {
    /// The summary, as also written to summary.json.
    pub summary: Summary,
    /// The run directory.
    pub run_dir: PathBuf,
}

/// How often the supervisor looks at its children and the session's progress.
const WATCH_PERIOD: Duration = Duration::from_millis(10);

/// One controller process slot: the joints it hosts, its current process, its restarts.
struct ControllerSlot {
    joints: Vec<usize>,
    process: Process,
    restarts: u32,
}

/// A controller the supervisor killed (fault injection) or found dead, and its replacement.
#[derive(Debug, Clone)]
pub struct RestartRecord {
    /// Joints the process hosted (1-based).
    pub joints: Vec<usize>,
    /// Whether the supervisor killed it on purpose (`kill_controller`).
    pub injected: bool,
    /// Simulated time when it was killed or found dead (s).
    pub at_s: f64,
    /// CLOCK_MONOTONIC of the kill, or of noticing the death (ns).
    pub down_ns: u64,
    /// How it ended.
    pub ended: String,
    /// The dead process.
    pub old_pid: u32,
    /// Its replacement, if one was started.
    pub new_pid: Option<u32>,
}

/// Runs `cfg` to its end (or until `stop`), returning the summary of what ran.
pub fn run_session(
    cfg: &SessionConfig,
    out: Option<PathBuf>,
    progress: bool,
    stop: &AtomicBool,
) -> Result<RunOutcome, RunError> {
    // What dead sessions (a SIGKILLed supervisor, say) left in shared memory goes first.
    services::cleanup_dead_nodes();
    // The placement is chosen here, from the supervisor's own mask and the cores other
    // sessions hold, and written down: the children read it from the session file, and
    // inherit the supervisor's mask without the shared core.
    let mut cfg = cfg.clone();
    let allowed = shared_types::os::allowed_cores();
    if let Some(core) = cfg.realtime.shared_core {
        if !allowed.contains(&core) {
            return Err(RunError::BadInput(format!(
                "invalid realtime.shared_core = {core}: not a core this supervisor may use on this machine (allowed: {allowed:?})"
            )));
        }
    }
    let (placement, _claim) = placement::choose(&cfg.realtime, &allowed, placement::claim);
    cfg.realtime.cores = placement.cores;
    cfg.realtime.shared_core = placement.shared_core;
    cfg.realtime.pacing = Some(placement.pacing);
    let cfg = &cfg;
    let session = new_session_id();
    let run_dir = out.unwrap_or_else(|| {
        let secs = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        PathBuf::from("runs").join(format!("{secs}-{session}"))
    });
    check_run_dir(&run_dir)?;
    std::fs::create_dir_all(&run_dir).map_err(io_err(&run_dir))?;
    let config_path = run_dir.join("session.toml");
    std::fs::write(&config_path, cfg.to_toml_string()).map_err(io_err(&config_path))?;
    let launcher = Launcher {
        plant_exe: launch::executable("plant-proc")?,
        controller_exe: launch::executable("controller-proc")?,
        session: session.clone(),
        config_path,
        run_dir: run_dir.clone(),
    };

    // The supervisor's own wake-ups stay off the core the session shares.
    let _off_core = match cfg.realtime.cores {
        CorePlacement::Shared => cfg.realtime.core(false).map(OffCore::new),
        _ => None,
    };
    // Children first: the supervisor's own iceoryx2 node comes after, so nothing leaks into them.
    let mut plant = launcher.plant()?;
    let mut slots: Vec<ControllerSlot> = Vec::new();
    for group in controller_groups(cfg) {
        match launcher.controller(&group, 0) {
            Ok(process) => slots.push(ControllerSlot {
                joints: group,
                process,
                restarts: 0,
            }),
            Err(e) => {
                plant.kill();
                slots.iter_mut().for_each(|s| s.process.kill());
                return Err(e.into());
            }
        }
    }

    shared_types::errln!(
        "session {session}: watch it live with `target/py-venv/bin/nafc-monitor attach {session}` (python/README.md)"
    );
    let mut restarts = Vec::new();
    let failure = watch(
        cfg,
        &launcher,
        &mut plant,
        &mut slots,
        &mut restarts,
        progress,
        stop,
    );
    // Controllers end by themselves on the plant's last sample; one still waiting for the
    // plant's services (a run stopped during start-up) is asked, then made, to stop.
    let grace = Instant::now() + Duration::from_secs(2);
    while Instant::now() < grace && slots.iter_mut().any(|s| s.process.poll().is_none()) {
        std::thread::sleep(Duration::from_millis(5));
    }
    for s in slots.iter_mut() {
        s.process.terminate();
    }
    for s in slots.iter_mut() {
        s.process.wait_or_kill(Duration::from_secs(1));
    }
    plant.wait_or_kill(Duration::from_secs(5));
    // Whatever a killed process left in shared memory goes now, not at the next run.
    services::cleanup_dead_nodes();

    let summary = summarise(
        cfg,
        &session,
        &run_dir,
        &plant,
        &restarts,
        failure.clone(),
        stop.load(Ordering::Relaxed),
    );
    match summary {
        Ok(mut summary) => {
            summary.placement = Some(placement);
            let path = run_dir.join(SUMMARY_FILE);
            let json = serde_json::to_string_pretty(&summary)
                .map_err(|e| RunError::Failed(e.to_string()))?;
            std::fs::write(&path, json).map_err(io_err(&path))?;
            write_report(&run_dir, &summary)?;
            if let Some(f) = failure {
                return Err(RunError::Failed(format!(
                    "{f} (what ran is in {})",
                    run_dir.display()
                )));
            }
            Ok(RunOutcome { summary, run_dir })
        }
        Err(_) if failure.is_none() && stop.load(Ordering::Relaxed) => {
            Err(RunError::Interrupted(format!(
                "interrupted before the session started; nothing ran (logs in {})",
                run_dir.display()
            )))
        }
        Err(e) => Err(RunError::Failed(match failure {
            Some(f) => format!("{f}; {e}"),
            None => e,
        })),
    }
}

/// Draws the run's plots and writes `report.md`; a plot that cannot be drawn is said in the
/// report, it does not fail the run.
fn write_report(run_dir: &Path, summary: &Summary) -> Result<(), RunError> {
    let (plots, note) = match crate::plots::write_run_plots(run_dir) {
        Ok(paths) => (
            paths
                .iter()
                .filter_map(|p| p.file_name().map(|n| n.to_string_lossy().to_string()))
                .collect::<Vec<_>>(),
            None,
        ),
        Err(e) => (Vec::new(), Some(format!("plots could not be drawn: {e}"))),
    };
    let toml = shared_types::input::read_text(
        &run_dir.join("session.toml"),
        shared_types::input::SESSION_FILE,
    )
    .unwrap_or_default();
    let mut md = crate::report::render_markdown(summary, &toml, &plots);
    if let Some(n) = note {
        md.push_str(&format!("\n{n}\n"));
    }
    let path = run_dir.join(crate::report::REPORT_FILE);
    std::fs::write(&path, md).map_err(io_err(&path))
}

/// Starts the session's processes.
struct Launcher {
    plant_exe: PathBuf,
    controller_exe: PathBuf,
    session: String,
    config_path: PathBuf,
    run_dir: PathBuf,
}

impl Launcher {
    fn plant(&self) -> Result<Process, launch::LaunchError> {
        let args: Vec<String> = vec![
            "run".into(),
            "--session".into(),
            self.session.clone(),
            "--config".into(),
            self.config_path.display().to_string(),
            "--out".into(),
            self.run_dir.display().to_string(),
        ];
        launch::spawn(
            "plant",
            &self.plant_exe,
            &args,
            &self.run_dir.join("plant.log"),
        )
    }

    /// A controller for `joints`; `restart` > 0 makes it resume from the plant's record.
    fn controller(&self, joints: &[usize], restart: u32) -> Result<Process, launch::LaunchError> {
        let ids = joints
            .iter()
            .map(|j| j.to_string())
            .collect::<Vec<_>>()
            .join("_");
        let label = format!(
            "controller of joint{} {ids}",
            if joints.len() > 1 { "s" } else { "" }
        );
        let log = if restart == 0 {
            self.run_dir.join(format!("controller-{ids}.log"))
        } else {
            self.run_dir
                .join(format!("controller-{ids}.restart{restart}.log"))
        };
        let mut args = controller_args(&self.session, &self.config_path, &self.run_dir, joints);
        if restart > 0 {
            args.push("--resume".into());
        }
        launch::spawn(&label, &self.controller_exe, &args, &log)
    }
}

/// Watches the children until the plant ends: injects process faults, restarts dead
/// controllers (a bounded number of times); returns what went wrong, if anything.
fn watch(
    cfg: &SessionConfig,
    launcher: &Launcher,
    plant: &mut Process,
    slots: &mut [ControllerSlot],
    restarts: &mut Vec<RestartRecord>,
    progress: bool,
    stop: &AtomicBool,
) -> Option<String> {
    let needs_time = cfg
        .faults
        .iter()
        .any(|f| matches!(f, FaultConfig::KillController { .. }));
    let mut view = ProgressView::new(&launcher.session, cfg, progress, progress || needs_time);
    let mut kills: Vec<(usize, f64)> = cfg
        .faults
        .iter()
        .filter_map(|f| match f {
            FaultConfig::KillController { joint, at_s } => (1..=JOINTS)
                .find(|j| joint.selects(j - 1))
                .map(|j| (j, *at_s)),
            _ => None,
        })
        .collect();
    let mut failure = None;
    let mut terminated = false;
    let mut terminate_at: Option<Instant> = None;
    loop {
        if let Some(status) = plant.poll() {
            view.finish();
            // Stopped before it could install its handler: an interruption, not a failure.
            let stopped_early = terminated && status.signal() == Some(libc::SIGTERM);
            if !status.success() && failure.is_none() && !stopped_early {
                let tail = plant.log_tail(3);
                failure = Some(format!(
                    "plant-proc ended with {}: {}",
                    describe(status),
                    tail
                ));
            }
            return failure;
        }
        if stop.load(Ordering::Relaxed) && !terminated {
            plant.terminate();
            terminated = true;
            terminate_at = Some(Instant::now());
        }
        let seen_t = view.update();
        let now_t = seen_t.unwrap_or(0.0);
        // Fault injection: kill a joint's controller once the session reaches the time. Not
        // before the first sample: simulated time starts there, and a process killed while
        // it is still creating its iceoryx2 node leaves a half-made node behind that iceoryx2
        // cannot identify as dead, so no cleanup removes it.
        let mut i = 0;
        while i < kills.len() {
            let (joint, at_s) = kills[i];
            if seen_t.is_none_or(|t| t < at_s) || terminated {
                i += 1;
                continue;
            }
            kills.swap_remove(i);
            if let Some(slot) = slots.iter_mut().find(|s| s.joints.contains(&joint)) {
                let down_ns = monotonic_ns();
                let old_pid = slot.process.pid();
                slot.process.kill();
                restarts.push(RestartRecord {
                    joints: slot.joints.clone(),
                    injected: true,
                    at_s: now_t,
                    down_ns,
                    ended: "killed by signal 9 (kill_controller)".into(),
                    old_pid,
                    new_pid: None,
                });
            }
        }
        for slot in slots.iter_mut() {
            let Some(status) = slot.process.poll() else {
                continue;
            };
            // A controller exits cleanly only after the plant's last sample or a stop.
            if terminated || status.success() {
                continue;
            }
            let old_pid = slot.process.pid();
            let record = match restarts
                .iter_mut()
                .rev()
                .find(|r| r.old_pid == old_pid && r.new_pid.is_none())
            {
                Some(r) => r,
                None => {
                    restarts.push(RestartRecord {
                        joints: slot.joints.clone(),
                        injected: false,
                        at_s: now_t,
                        down_ns: monotonic_ns(),
                        ended: describe(status),
                        old_pid,
                        new_pid: None,
                    });
                    restarts.last_mut().expect("just pushed")
                }
            };
            if record.new_pid.is_some() {
                continue;
            }
            if slot.restarts >= cfg.supervisor.max_restarts {
                if failure.is_none() {
                    failure = Some(format!(
                        "{} (pid {old_pid}) ended with {} before the session ended, and {} restarts are used up: {}",
                        slot.process.label,
                        describe(status),
                        cfg.supervisor.max_restarts,
                        slot.process.log_tail(2)
                    ));
                }
                record.new_pid = Some(0);
                plant.terminate();
                terminated = true;
                terminate_at = Some(Instant::now());
                continue;
            }
            slot.restarts += 1;
            match launcher.controller(&slot.joints, slot.restarts) {
                Ok(p) => {
                    record.new_pid = Some(p.pid());
                    slot.process = p;
                }
                Err(e) => {
                    failure.get_or_insert(format!("cannot restart {}: {e}", slot.process.label));
                    record.new_pid = Some(0);
                    plant.terminate();
                    terminated = true;
                    terminate_at = Some(Instant::now());
                }
            }
        }
        if terminate_at.is_some_and(|t| t.elapsed() > Duration::from_secs(10)) {
            plant.kill();
        }
        // Every wake-up of the supervisor can preempt a spinning plant or controller on this
        // 2-core machine; 10 ms bounds the kill-fault timing error and costs them little.
        std::thread::sleep(WATCH_PERIOD);
    }
}

/// The supervisor's subscription to the samples, with what keeps it alive (drop order).
type ProgressPorts = (
    iceoryx2::port::subscriber::Subscriber<
        iceoryx2::prelude::ipc::Service,
        shared_types::messages::PlantSample,
        (),
    >,
    services::StateService,
    iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
);

/// The supervisor's subscription to the samples: simulated time for fault injection, and a
/// progress bar when stderr is a terminal.
struct ProgressView {
    subscribe: bool,
    ports: Option<ProgressPorts>,
    session: String,
    duration_s: f64,
    rate_hz: f64,
    draw: bool,
    last_t: Option<f64>,
    started: Instant,
    last_draw: Instant,
    tried_until: Instant,
}

impl ProgressView {
    /// `subscribe`: whether to follow the samples at all (each subscriber costs the plant a
    /// delivery per cycle).
    fn new(session: &str, cfg: &SessionConfig, draw: bool, subscribe: bool) -> Self {
        Self {
            subscribe,
            ports: None,
            session: session.to_string(),
            duration_s: cfg.duration_s,
            rate_hz: cfg.rate_hz,
            draw,
            last_t: None,
            started: Instant::now(),
            last_draw: Instant::now(),
            tried_until: Instant::now() + Duration::from_secs(30),
        }
    }

    fn connect(&mut self) {
        if !self.subscribe || self.ports.is_some() || Instant::now() > self.tried_until {
            return;
        }
        let names = ServiceNames::new(&self.session);
        let Ok(node) = services::create_node(&format!("supervisor-{}", self.session)) else {
            return;
        };
        let Ok(svc) = services::state_service(&node, &names, Role::Open(Duration::ZERO)) else {
            return;
        };
        if let Ok(sub) = services::subscriber_with_buffer(&svc, services::STATE_BUFFER) {
            self.ports = Some((sub, svc, node));
            self.started = Instant::now();
        }
    }

    /// Drains the samples; returns the newest simulated time (s), once there is one.
    fn update(&mut self) -> Option<f64> {
        self.connect();
        if let Some((sub, _, _)) = &self.ports {
            while let Ok(Some(s)) = sub.receive() {
                self.last_t = Some(s.t_s);
            }
        }
        if !self.draw || self.last_draw.elapsed() < Duration::from_millis(100) {
            return self.last_t;
        }
        self.last_draw = Instant::now();
        let t = self.last_t.unwrap_or(0.0);
        let frac = (t / self.duration_s).clamp(0.0, 1.0);
        let width = 30;
        let filled = (frac * width as f64).round() as usize;
        let cps = t * self.rate_hz / self.started.elapsed().as_secs_f64().max(1e-9);
        shared_types::err!(
            "\r[{}{}] t = {:.3} / {:.3} s  {:>8.0} cycles/s ",
            "#".repeat(filled),
            " ".repeat(width - filled),
            t,
            self.duration_s,
            cps
        );
        let _ = std::io::stderr().flush();
        self.last_t
    }

    fn finish(&mut self) {
        if self.ports.is_some() && self.draw {
            shared_types::err!("\n");
        }
        self.ports = None;
    }
}

/// Whether progress should be drawn: only on a terminal.
pub fn stderr_is_terminal() -> bool {
    std::io::stderr().is_terminal()
}

fn summarise(
    cfg: &SessionConfig,
    session: &str,
    run_dir: &Path,
    plant: &Process,
    restarts: &[RestartRecord],
    failure: Option<String>,
    interrupted_by_user: bool,
) -> Result<Summary, String> {
    let plant_path = run_dir.join(PLANT_RESULT_FILE);
    let text = shared_types::input::read_text(&plant_path, RUN_FILE).map_err(|e| {
        format!(
            "the plant left no result ({e}); its log: {}",
            plant.log_tail(3)
        )
    })?;
    let p: PlantResult =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", plant_path.display()))?;
    let read_hist = |name: &str| -> LatencySummary {
        shared_types::input::read_bytes(&run_dir.join(name), RUN_FILE)
            .ok()
            .and_then(|b| latency::deserialize(&b).ok())
            .map(|h| {
                let _ = std::fs::write(
                    run_dir.join(name).with_extension("hgrm"),
                    latency::to_hgrm(&h),
                );
                LatencySummary::of(&h)
            })
            .unwrap_or_default()
    };
    let round_trip = read_hist(ROUND_TRIP_HIST);
    let wake_jitter = read_hist(WAKE_JITTER_HIST);
    // Merge every controller process's compute histogram (restarted ones included).
    let mut compute = latency::new_histogram();
    let mut results: Vec<ControllerResult> = Vec::new();
    let entries = std::fs::read_dir(run_dir).map_err(|e| format!("{}: {e}", run_dir.display()))?;
    for entry in entries.flatten() {
        let path = entry.path();
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        if !name.starts_with("compute-joint") {
            continue;
        }
        if name.ends_with(".hist") {
            if let Some(h) = shared_types::input::read_bytes(&path, RUN_FILE)
                .ok()
                .and_then(|b| latency::deserialize(&b).ok())
            {
                let _ = compute.add(&h);
            }
        } else if name.ends_with(".json") {
            if let Some(r) = shared_types::input::read_text(&path, RUN_FILE)
                .ok()
                .and_then(|t| serde_json::from_str(&t).ok())
            {
                results.push(r);
            }
        }
    }
    results.sort_by(|a: &ControllerResult, b| a.joints.cmp(&b.joints).then(a.pid.cmp(&b.pid)));
    let _ = std::fs::write(
        run_dir.join("controller_compute.hgrm"),
        latency::to_hgrm(&compute),
    );
    let faults = fault_reports(cfg, run_dir, &p, restarts, &results);
    let error = p.error.clone().or(failure);
    Ok(Summary {
        session_id: session.to_string(),
        mode: cfg.mode,
        rate_hz: cfg.rate_hz,
        cycles: p.cycles,
        cycles_run: p.cycles_run,
        deadline_misses: p.deadline_misses,
        wall_s: p.wall_s,
        cycles_per_s: if p.wall_s > 0.0 {
            p.cycles_run as f64 / p.wall_s
        } else {
            0.0
        },
        interrupted: p.interrupted || interrupted_by_user,
        error,
        controller: cfg.controller.kind,
        topology: cfg.topology,
        wait: cfg.realtime.wait,
        rejected_commands: p.rejected_commands,
        late_commands: p.late_commands,
        clamped_commands: p.clamped_commands,
        refused: Refused {
            commands: p.refused_commands,
            handshakes: p.refused_handshakes,
            spurious_wakeups: p.spurious_wakeups,
            events_dropped: p.events_dropped,
        },
        joints: p.joints,
        latency_ns: Latencies {
            controller_compute: LatencySummary::of(&compute),
            round_trip,
            wake_jitter,
        },
        grants: ProcessGrants {
            plant: p.grants,
            controllers: results,
        },
        faults,
        plant_cpu_s: p.cpu_s,
        placement: None,
    })
}

/// What the faults did: the configured ones, each controller restart with its recovery time
/// (down to first accepted command of the new process) and the peak error around it, and
/// each watchdog trip.
fn fault_reports(
    cfg: &SessionConfig,
    run_dir: &Path,
    p: &PlantResult,
    restarts: &[RestartRecord],
    controllers: &[ControllerResult],
) -> Vec<FaultReport> {
    let mut out: Vec<FaultReport> = cfg
        .faults
        .iter()
        .map(|f| FaultReport::Configured { fault: f.clone() })
        .collect();
    let outages = !restarts.is_empty()
        || p.events.iter().any(|e| {
            matches!(
                e.kind,
                PlantEventKind::WatchdogTripped | PlantEventKind::PlantStalled
            )
        });
    let trace = if outages {
        Trace::read(&run_dir.join(plant_proc::output::TRACE_FILE)).ok()
    } else {
        None
    };
    let tracking = trace.as_ref().and_then(Tracking::new);
    let period_s = cfg.period_s();
    for r in restarts {
        let new_pid = r.new_pid.filter(|p| *p != 0);
        let first = new_pid.and_then(|pid| {
            p.events
                .iter()
                .find(|e| e.kind == PlantEventKind::ControllerChanged && e.pid == pid)
        });
        // Resumed: the plant answered the new process's Rejoin with the joint's record, or the
        // process says it restored its parameters (the plant's record outlives a replacement
        // that is itself killed and never writes its result).
        let resumed = new_pid.is_some_and(|pid| {
            p.events
                .iter()
                .any(|e| e.kind == PlantEventKind::ResumeSent && e.pid == pid)
                || controllers
                    .iter()
                    .any(|c| c.pid == pid && !c.resumed_joints.is_empty())
        });
        // When it went down in simulated time: the supervisor knows when it followed the
        // samples (a kill fault); otherwise, in real time the wall clock maps to t, and in
        // lockstep the session stood still until the replacement answered.
        let at_s = if r.injected {
            r.at_s
        } else if cfg.mode == Mode::Realtime && p.cycle0_ns > 0 {
            r.down_ns.saturating_sub(p.cycle0_ns) as f64 * 1e-9
        } else {
            first.map_or(r.at_s, |e| e.t_s)
        };
        let peak_error_rad = first.and_then(|e| {
            let t = trace.as_ref()?;
            let time = t.column("t_s")?;
            let mut peak: f64 = 0.0;
            for j in &r.joints {
                let err = t.column(&format!("e{j}_rad"))?;
                for (ti, ei) in time.iter().zip(err) {
                    if *ti >= at_s && *ti <= e.t_s + 0.5 {
                        peak = peak.max(ei.abs());
                    }
                }
            }
            Some(peak)
        });
        out.push(FaultReport::ControllerRestart {
            injected: r.injected,
            joints: r.joints.clone(),
            at_s,
            ended: r.ended.clone(),
            old_pid: r.old_pid,
            new_pid,
            resumed,
            recovery_ms: first.map(|e| e.wall_ns.saturating_sub(r.down_ns) as f64 / 1e6),
            recovered_at_s: first.map(|e| e.t_s),
            peak_error_rad,
            tracking_at_s: first.and_then(|e| tracking.as_ref()?.recovered_at(at_s, e.t_s)),
        });
    }
    for e in p
        .events
        .iter()
        .filter(|e| e.kind == PlantEventKind::WatchdogTripped)
    {
        let cleared = p.events.iter().find(|c| {
            c.kind == PlantEventKind::WatchdogCleared && c.joint == e.joint && c.cycle > e.cycle
        });
        // The outage began when the joint went silent, watchdog_periods before the trip.
        let silent_s = e.t_s - f64::from(cfg.plant.watchdog_periods) * period_s;
        out.push(FaultReport::Watchdog {
            joint: e.joint,
            tripped_at_s: e.t_s,
            cleared_at_s: cleared.map(|c| c.t_s),
            tracking_at_s: cleared.and_then(|c| tracking.as_ref()?.recovered_at(silent_s, c.t_s)),
            safe_action: cfg.plant.safe_action,
        });
    }
    for e in p
        .events
        .iter()
        .filter(|e| e.kind == PlantEventKind::PlantStalled)
    {
        out.push(FaultReport::PlantStall {
            at_s: e.t_s,
            periods: e.periods,
            duration_ms: e.periods as f64 * period_s * 1e3,
            tracking_at_s: tracking.as_ref().and_then(|t| t.recovered_at(e.t_s, e.t_s)),
        });
    }
    out
}
