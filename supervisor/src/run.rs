//! One control session from start to end: run directory, processes, progress, shutdown,
//! clean-up and the summary.

use crate::launch::{self, controller_args, controller_groups, describe, Process};
use crate::report::{Latencies, ProcessGrants, Summary, SUMMARY_FILE};
use controller_proc::run_loop::ControllerResult;
use plant_proc::output::{PlantResult, PLANT_RESULT_FILE, ROUND_TRIP_HIST, WAKE_JITTER_HIST};
use shared_types::latency::{self, LatencySummary};
use shared_types::services::{self, Role, ServiceNames};
use shared_types::SessionConfig;
use std::io::{IsTerminal, Write};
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
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> RunError + '_ {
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

/// Runs `cfg` to its end (or until `stop`), returning the summary of what ran.
pub fn run_session(
    cfg: &SessionConfig,
    out: Option<PathBuf>,
    progress: bool,
    stop: &AtomicBool,
) -> Result<RunOutcome, RunError> {
    let session = new_session_id();
    let run_dir = out.unwrap_or_else(|| {
        let secs = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        PathBuf::from("runs").join(format!("{secs}-{session}"))
    });
    std::fs::create_dir_all(&run_dir).map_err(io_err(&run_dir))?;
    let config_path = run_dir.join("session.toml");
    std::fs::write(&config_path, cfg.to_toml_string()).map_err(io_err(&config_path))?;
    let plant_exe = launch::executable("plant-proc")?;
    let controller_exe = launch::executable("controller-proc")?;

    // Children first: the supervisor's own iceoryx2 node comes after, so nothing leaks into them.
    let plant_args: Vec<String> = vec![
        "run".into(),
        "--session".into(),
        session.clone(),
        "--config".into(),
        config_path.display().to_string(),
        "--out".into(),
        run_dir.display().to_string(),
    ];
    let mut plant = launch::spawn("plant", &plant_exe, &plant_args, &run_dir.join("plant.log"))?;
    let mut controllers: Vec<Process> = Vec::new();
    for group in controller_groups(cfg) {
        let label = format!(
            "controller joint{} {:?}",
            if group.len() > 1 { "s" } else { "" },
            group
        );
        let log = run_dir.join(format!(
            "controller-{}.log",
            group
                .iter()
                .map(|j| j.to_string())
                .collect::<Vec<_>>()
                .join("_")
        ));
        match launch::spawn(
            &label,
            &controller_exe,
            &controller_args(&session, &config_path, &run_dir, &group),
            &log,
        ) {
            Ok(p) => controllers.push(p),
            Err(e) => {
                plant.kill();
                controllers.iter_mut().for_each(Process::kill);
                return Err(e.into());
            }
        }
    }

    let failure = watch(cfg, &session, &mut plant, &mut controllers, progress, stop);
    for c in controllers.iter_mut() {
        c.wait_or_kill(Duration::from_secs(5));
    }
    plant.wait_or_kill(Duration::from_secs(5));
    // Whatever a killed process left in shared memory goes now, not at the next run.
    services::cleanup_dead_nodes();

    let summary = summarise(
        cfg,
        &session,
        &run_dir,
        &plant,
        &controllers,
        failure.clone(),
        stop.load(Ordering::Relaxed),
    );
    match summary {
        Ok(summary) => {
            let path = run_dir.join(SUMMARY_FILE);
            let json = serde_json::to_string_pretty(&summary)
                .map_err(|e| RunError::Failed(e.to_string()))?;
            std::fs::write(&path, json).map_err(io_err(&path))?;
            if let Some(f) = failure {
                return Err(RunError::Failed(format!(
                    "{f} (what ran is in {})",
                    run_dir.display()
                )));
            }
            Ok(RunOutcome { summary, run_dir })
        }
        Err(e) => Err(RunError::Failed(match failure {
            Some(f) => format!("{f}; {e}"),
            None => e,
        })),
    }
}

/// Watches the children until the plant ends; returns what went wrong, if anything.
fn watch(
    cfg: &SessionConfig,
    session: &str,
    plant: &mut Process,
    controllers: &mut [Process],
    progress: bool,
    stop: &AtomicBool,
) -> Option<String> {
    let mut view = progress.then(|| ProgressView::new(session, cfg));
    let mut failure = None;
    let mut terminated = false;
    let mut terminate_at: Option<Instant> = None;
    loop {
        if let Some(status) = plant.poll() {
            if let Some(v) = view.as_mut() {
                v.finish();
            }
            if !status.success() && failure.is_none() {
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
        for c in controllers.iter_mut() {
            if let Some(status) = c.poll() {
                // A controller exits cleanly only after the plant's last sample or a stop.
                if !terminated && !status.success() && failure.is_none() {
                    failure = Some(format!(
                        "{} (pid {}) ended with {} before the session ended: {}",
                        c.label,
                        c.pid(),
                        describe(status),
                        c.log_tail(2)
                    ));
                    plant.terminate();
                    terminated = true;
                    terminate_at = Some(Instant::now());
                }
            }
        }
        if terminate_at.is_some_and(|t| t.elapsed() > Duration::from_secs(10)) {
            plant.kill();
        }
        if let Some(v) = view.as_mut() {
            v.update();
        }
        std::thread::sleep(Duration::from_millis(20));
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

/// A progress bar on a terminal, fed by the supervisor's own subscription to the samples.
struct ProgressView {
    ports: Option<ProgressPorts>,
    session: String,
    duration_s: f64,
    rate_hz: f64,
    last_t: f64,
    started: Instant,
    last_draw: Instant,
    tried_until: Instant,
}

impl ProgressView {
    fn new(session: &str, cfg: &SessionConfig) -> Self {
        Self {
            ports: None,
            session: session.to_string(),
            duration_s: cfg.duration_s,
            rate_hz: cfg.rate_hz,
            last_t: 0.0,
            started: Instant::now(),
            last_draw: Instant::now(),
            tried_until: Instant::now() + Duration::from_secs(30),
        }
    }

    fn connect(&mut self) {
        if self.ports.is_some() || Instant::now() > self.tried_until {
            return;
        }
        let names = ServiceNames::new(&self.session);
        let Ok(node) = services::create_node(&format!("supervisor-{}", self.session)) else {
            return;
        };
        let Ok(svc) = services::state_service(&node, &names, Role::Open(Duration::ZERO)) else {
            return;
        };
        if let Ok(sub) = services::subscriber(&svc) {
            self.ports = Some((sub, svc, node));
            self.started = Instant::now();
        }
    }

    fn update(&mut self) {
        self.connect();
        if let Some((sub, _, _)) = &self.ports {
            while let Ok(Some(s)) = sub.receive() {
                self.last_t = s.t_s;
            }
        }
        if self.last_draw.elapsed() < Duration::from_millis(100) {
            return;
        }
        self.last_draw = Instant::now();
        let frac = (self.last_t / self.duration_s).clamp(0.0, 1.0);
        let width = 30;
        let filled = (frac * width as f64).round() as usize;
        let cps = self.last_t * self.rate_hz / self.started.elapsed().as_secs_f64().max(1e-9);
        eprint!(
            "\r[{}{}] t = {:.3} / {:.3} s  {:>8.0} cycles/s ",
            "#".repeat(filled),
            " ".repeat(width - filled),
            self.last_t,
            self.duration_s,
            cps
        );
        let _ = std::io::stderr().flush();
    }

    fn finish(&mut self) {
        if self.ports.is_some() {
            eprintln!();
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
    controllers: &[Process],
    failure: Option<String>,
    interrupted_by_user: bool,
) -> Result<Summary, String> {
    let plant_path = run_dir.join(PLANT_RESULT_FILE);
    let text = std::fs::read_to_string(&plant_path).map_err(|e| {
        format!(
            "the plant left no result ({}: {e}); its log: {}",
            plant_path.display(),
            plant.log_tail(3)
        )
    })?;
    let p: PlantResult =
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", plant_path.display()))?;
    let read_hist = |name: &str| -> LatencySummary {
        std::fs::read(run_dir.join(name))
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
            if let Some(h) = std::fs::read(&path)
                .ok()
                .and_then(|b| latency::deserialize(&b).ok())
            {
                let _ = compute.add(&h);
            }
        } else if name.ends_with(".json") {
            if let Some(r) = std::fs::read_to_string(&path)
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
    let _ = controllers;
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
    })
}
