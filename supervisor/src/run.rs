//! One control session from start to end: run directory, processes, progress, shutdown,
//! clean-up and the summary.

use crate::launch::{self, controller_args, controller_groups, describe, Process};
use crate::link::{LinkError, LinkHost};
use crate::placement;
use crate::recovery::{Outage, OutageScan};
use crate::report::FaultReport;
use crate::report::{Latencies, ProcessGrants, Refused, Summary};
use crate::trace::TraceError;
use hdrhistogram::Histogram;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use shared_types::config::{ConfigError, CorePlacement, FaultConfig, Mode};
use shared_types::files::WriteError;
use shared_types::input::ReadError;
use shared_types::latency::{self, HistogramError, LatencySummary};
use shared_types::os::{monotonic_ns, OffCore};
use shared_types::run_dir::{
    self, ControllerFiles, ControllerResult, Pace, PlantEvent, PlantEventKind, PlantResult,
    ResultError, StallSummary, CONTROLLER_COMPUTE_HIST, PLANT_RESULT_FILE, ROUND_TRIP_HIST,
    RUN_FILE, SESSION_FILE, SUMMARY_FILE, WAKE_JITTER_HIST,
};
use shared_types::services::{self, Role, ServiceNames};
use shared_types::{SessionConfig, JOINTS};
use std::io::IsTerminal;
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::ExitStatus;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Why the timer baseline could not be measured.
#[derive(Debug, thiserror::Error)]
pub enum TimerBaselineError {
    /// plant-proc could not be started.
    #[error("timer baseline: cannot start plant-proc: {0}")]
    Spawn(#[source] std::io::Error),
    /// plant-proc failed.
    #[error("timer baseline: {0}")]
    Failed(String),
    /// What it printed is not a timer baseline.
    #[error("timer baseline: {0}")]
    Output(#[source] shared_types::run_dir::ResultError),
}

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
    /// A result could not be written.
    #[error(transparent)]
    Write(#[from] WriteError),
    /// A process failed; the summary in the run directory says what ran.
    #[error("{failure} (what ran is in {})", run_dir.display())]
    Process {
        /// What failed.
        failure: Box<Failure>,
        /// The run directory.
        run_dir: PathBuf,
    },
    /// What the processes left could not be read back (after a failure, if any).
    #[error("{}{source}", failure.as_ref().map(|f| format!("{f}; ")).unwrap_or_default())]
    Results {
        /// The process failure that came first, if any.
        failure: Option<Box<Failure>>,
        /// What could not be read.
        #[source]
        source: Box<SummaryError>,
    },
    /// A trace could not be read, or lacks a column a figure needs.
    #[error(transparent)]
    Trace(#[from] TraceError),
    /// A built-in session (compare, bench) is not valid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The in-process loop stopped.
    #[error(transparent)]
    InProcess(#[from] plant_proc::session::SessionError),
    /// The timer baseline could not be measured.
    #[error(transparent)]
    TimerBaseline(#[from] TimerBaselineError),
    /// The user asked for something that cannot be done; nothing was started.
    #[error("{0}")]
    BadInput(String),
    /// Stopped by Ctrl-C or SIGTERM before anything ran.
    #[error("{0}")]
    Interrupted(String),
    /// The network link could not be set up.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// A plot could not be drawn.
    #[error(transparent)]
    Plot(#[from] crate::plots::PlotError),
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

/// What ended a session early, found while watching its processes.
#[derive(Debug, thiserror::Error)]
pub enum Failure {
    /// The plant exited with a failure.
    #[error("plant-proc ended with {status}: {log}")]
    Plant {
        /// How it ended.
        status: String,
        /// The end of its log.
        log: String,
    },
    /// A controller died once more than the restarts allow.
    #[error("{label} (pid {pid}) ended with {status} before the session ended, and {max_restarts} restarts are used up: {log}")]
    RestartsUsedUp {
        /// Which controller.
        label: String,
        /// Its process id.
        pid: u32,
        /// How it ended.
        status: String,
        /// The restarts the session allows.
        max_restarts: u32,
        /// The end of its log.
        log: String,
    },
    /// A replacement controller could not be started.
    #[error("cannot restart {label}: {source}")]
    Restart {
        /// Which controller.
        label: String,
        /// Why.
        #[source]
        source: launch::LaunchError,
    },
}

/// Why the results of a run could not be read back.
#[derive(Debug, thiserror::Error)]
pub enum SummaryError {
    /// The plant wrote no result: it did not get to its end.
    #[error("the plant left no result ({source}); its log: {log}")]
    NoPlantResult {
        /// Why it could not be read.
        #[source]
        source: ReadError,
        /// The end of the plant's log.
        log: String,
    },
    /// A result file is missing or corrupt.
    #[error(transparent)]
    Result(#[from] ResultError),
    /// A histogram file is missing or unreadable.
    #[error(transparent)]
    Read(#[from] ReadError),
    /// A histogram file is not a histogram.
    #[error("{}: {source}", path.display())]
    Histogram {
        /// The file.
        path: PathBuf,
        /// What HdrHistogram said.
        #[source]
        source: HistogramError,
    },
    /// A controller that ended normally left no result.
    #[error(
        "{} (pid {pid}) ended with {status} but left no result: {source}",
        label
    )]
    NoControllerResult {
        /// Which controller.
        label: String,
        /// Its process id.
        pid: u32,
        /// How it ended.
        status: String,
        /// Why its result could not be read.
        #[source]
        source: ResultError,
    },
    /// A derived file could not be written.
    #[error(transparent)]
    Write(#[from] WriteError),
}

/// Refuses an `--out` inside the run directory `recorded` (a replay's or an export's
/// source, which is never written to), however either is spelled (`.`, `..`, links).
pub fn check_outside(recorded: &Path, out: &Path) -> Result<(), RunError> {
    let Ok(source) = recorded.canonicalize() else {
        return Ok(());
    };
    // The nearest part of `out` that exists, resolved, and the rest as given.
    let absolute = std::path::absolute(out).unwrap_or_else(|_| out.to_path_buf());
    let resolved = absolute
        .ancestors()
        .find_map(|a| {
            let rest = absolute.strip_prefix(a).ok()?;
            a.canonicalize().ok().map(|c| c.join(rest))
        })
        .unwrap_or(absolute);
    if resolved.starts_with(&source) {
        return Err(RunError::BadInput(format!(
            "invalid --out = {}: it is inside the recording {}, which is never written to; give a directory outside it",
            shared_types::input::elide(&out.display().to_string()),
            shared_types::input::elide(&recorded.display().to_string())
        )));
    }
    Ok(())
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

/// A session id: 48 bits from the OS's random source, in hex. Time and pid made ids another
/// user could guess, and so create the session's iceoryx2 services first (in the shared
/// /tmp/iceoryx2), which makes the session fail.
pub fn new_session_id() -> String {
    let digits = shared_types::config::SESSION_ID_DIGITS;
    let mask = (1u64 << (4 * digits)) - 1;
    format!("{:0digits$x}", rand::random::<u64>() & mask)
}

/// The current UTC time as a file name can hold it, to the second: `2026-12-15T12-00-04Z`.
pub fn utc_now_label() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    utc_label(secs)
}

/// `unix_s` (seconds since 1970 UTC) as `YYYY-MM-DDTHH-MM-SSZ` (colons are awkward in paths).
pub fn utc_label(unix_s: u64) -> String {
    let (days, s) = (unix_s / 86_400, unix_s % 86_400);
    // Civil date from days since 1970-01-01 (H. Hinnant's algorithm, proleptic Gregorian).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}-{:02}-{:02}Z",
        s / 3600,
        s % 3600 / 60,
        s % 60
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
    /// The processes it replaced: pid and exit status.
    replaced: Vec<(u32, ExitStatus)>,
}

/// Whether a dead controller was replaced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Replacement {
    /// Not decided yet.
    Pending,
    /// A replacement runs under this pid.
    Started(u32),
    /// None will be: the restarts are used up, or it could not be started.
    None,
}

impl Replacement {
    /// The replacement's pid, if one was started.
    pub fn pid(self) -> Option<u32> {
        match self {
            Replacement::Started(pid) => Some(pid),
            _ => None,
        }
    }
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
    /// Its replacement.
    pub replacement: Replacement,
}

/// Runs `cfg` to its end (or until `stop`), returning the summary of what ran.
pub fn run_session(
    cfg: &SessionConfig,
    out: Option<PathBuf>,
    progress: bool,
    stop: &AtomicBool,
) -> Result<RunOutcome, RunError> {
    run_session_replaying(cfg, out, progress, stop, Replaying::default())
}

/// What a replay gives the plant: a recorded run's timing to impose, and (controllers only)
/// its trace, whose states the plant publishes instead of simulating.
#[derive(Debug, Clone, Copy, Default)]
pub struct Replaying<'a> {
    /// `timing.csv` of the recording.
    pub timing: Option<&'a Path>,
    /// `trace.csv` of the recording.
    pub playback_trace: Option<&'a Path>,
}

/// [`run_session`], with the plant imposing a recorded run's `timing.csv` cycle by cycle (a
/// lockstep replay, `supervisor replay`).
pub fn run_session_replaying(
    cfg: &SessionConfig,
    out: Option<PathBuf>,
    progress: bool,
    stop: &AtomicBool,
    replaying: Replaying<'_>,
) -> Result<RunOutcome, RunError> {
    // The domain first: every node of this process is in it. A session that names none runs
    // in the one the environment names, and its session file says so.
    let mut cfg = cfg.clone();
    cfg.domain = shared_types::config::domain_or_environment(cfg.domain.as_deref())
        .map_err(|e| RunError::BadInput(e.to_string()))?;
    services::select_domain(cfg.domain.as_deref())
        .map_err(|e| RunError::BadInput(e.to_string()))?;
    if let Some(p) = &cfg.link.zenoh_config {
        crate::link::zenoh_config(p).map_err(|e| RunError::BadInput(e.to_string()))?;
    }
    let secret = cfg
        .link
        .secret_file
        .as_deref()
        .map(shared_types::link::LinkSecret::from_file)
        .transpose()
        .map_err(|e| RunError::BadInput(e.to_string()))?;
    // This user's folders for the core claims and the live session file: made, or refused
    // before anything starts if someone else could change them.
    placement::claim_dir()
        .and_then(|_| run_dir::live_sessions_dir(cfg.domain.as_deref()))
        .and_then(|_| services::prepare_iceoryx2_folder())
        .map_err(|e| RunError::BadInput(e.to_string()))?;
    // What dead sessions (a SIGKILLed supervisor, say) left in shared memory goes first,
    // and then their live session files.
    services::cleanup_dead_nodes();
    remove_stale_live_files(cfg.domain.as_deref());
    // A reference file is read through before anything starts, and the plant, which may run
    // elsewhere, gets its absolute path.
    if let Some(p) = cfg.trajectory.reference_file.clone() {
        shared_types::reference::check_references(&p)
            .map_err(|e| RunError::BadInput(format!("invalid trajectory.reference_file: {e}")))?;
        cfg.trajectory.reference_file = Some(std::path::absolute(&p).unwrap_or(p));
    }
    // The placement is chosen here, from the supervisor's own mask and the cores other
    // sessions hold, and written down: the children read it from the session file, and
    // inherit the supervisor's mask without the shared core.
    let allowed = shared_types::os::allowed_cores();
    if let Some(core) = cfg.realtime.shared_core {
        if !allowed.contains(&core) {
            return Err(RunError::BadInput(format!(
                "invalid realtime.shared_core = {core}: not a core this supervisor may use on this machine (allowed: {allowed:?})"
            )));
        }
    }
    let fifo = shared_types::os::sched_fifo_permitted(cfg.realtime.rt_priority);
    let busy = placement::busy_share(&cfg, &allowed);
    let (placement, _claim) = placement::choose(&cfg, &allowed, fifo, busy, placement::claim);
    placement::apply(&placement, &mut cfg);
    let placement = placement::Placement {
        handoff: Some(cfg.handoff()),
        ..placement
    };
    let cfg = &cfg;
    let session = new_session_id();
    let run_dir =
        out.unwrap_or_else(|| PathBuf::from("runs").join(format!("{}-{session}", utc_now_label())));
    check_run_dir(&run_dir)?;
    std::fs::create_dir_all(&run_dir).map_err(io_err(&run_dir))?;
    let config_path = run_dir.join(SESSION_FILE);
    let session_toml = cfg.to_toml_string();
    std::fs::write(&config_path, &session_toml).map_err(io_err(&config_path))?;
    let launcher = Launcher {
        plant_exe: launch::executable("plant-proc")?,
        controller_exe: launch::executable("controller-proc")?,
        session: session.clone(),
        config_path,
        run_dir: run_dir.clone(),
        replay_timing: replaying.timing.map(Path::to_path_buf),
        playback_trace: replaying.playback_trace.map(Path::to_path_buf),
        join_timeout_s: (!cfg.link.remote_joints.is_empty()).then_some(cfg.link.join_timeout_s),
        times_kills: times_kills(cfg),
        live: LiveSessionFile::new(cfg.domain.as_deref(), &session, &session_toml),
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
                replaced: Vec::new(),
            }),
            Err(e) => {
                plant.kill();
                slots.iter_mut().for_each(|s| s.process.kill());
                return Err(e.into());
            }
        }
    }

    // The link after the children, as the supervisor's own node: nothing leaks into them.
    let link = match LinkHost::start(&session, cfg, session_toml, secret) {
        Ok(l) => l,
        Err(e) => {
            plant.kill();
            slots.iter_mut().for_each(|s| s.process.kill());
            services::cleanup_dead_nodes();
            return Err(e.into());
        }
    };
    let domain_flag = cfg
        .domain
        .as_deref()
        .map(|d| format!(" --domain {d}"))
        .unwrap_or_default();
    shared_types::errln!(
        "session {session}: watch it live with `supervisor watch {session}{domain_flag}` (or `target/py-venv/bin/nafc-monitor attach {session}{domain_flag}`)"
    );
    if !cfg.link.remote_joints.is_empty() {
        shared_types::errln!(
            "session {session}: waiting {} s for joint{} {:?} to join from another host: `supervisor join {session} --joint J --link zenoh=CONFIG`",
            cfg.link.join_timeout_s,
            if cfg.link.remote_joints.len() > 1 { "s" } else { "" },
            cfg.link.remote_joints
        );
    }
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
    let link_stats = link.map(|l| l.finish(Duration::from_secs(1)));
    // Whatever a killed process left in shared memory goes now, not at the next run.
    services::cleanup_dead_nodes();

    let summary = read_results(&run_dir, &plant, &mut slots).map(|results| {
        summarise(
            cfg,
            &session,
            &run_dir,
            results,
            &restarts,
            failure.as_ref().map(ToString::to_string),
            stop.load(Ordering::Relaxed),
        )
    });
    match summary {
        Ok(mut summary) => {
            summary.placement = Some(placement);
            match link_stats {
                Some(Ok(stats)) => summary.link = Some(stats),
                Some(Err(e)) => {
                    summary.error.get_or_insert(format!("link: {e}"));
                }
                None => {}
            }
            shared_types::files::write_json(&run_dir.join(SUMMARY_FILE), &summary)?;
            write_report(&run_dir, &summary)?;
            match failure {
                Some(f) => Err(RunError::Process {
                    failure: Box::new(f),
                    run_dir,
                }),
                None => Ok(RunOutcome { summary, run_dir }),
            }
        }
        Err(_) if failure.is_none() && stop.load(Ordering::Relaxed) => {
            Err(RunError::Interrupted(format!(
                "interrupted before the session started; nothing ran (logs in {})",
                run_dir.display()
            )))
        }
        Err(source) => Err(RunError::Results {
            failure: failure.map(Box::new),
            source: Box::new(source),
        }),
    }
}

/// The live copy of a running session's file ([`run_dir::live_session_file`]), written
/// once the plant has created the session's services (written before, it would tell another
/// process the session id in time to create them first and make the session fail), and
/// removed when the run ends; a copy that cannot be written only costs a local watch its
/// error column.
struct LiveSessionFile {
    domain: Option<String>,
    names: ServiceNames,
    toml: String,
    /// Set once the services exist: where the file was written, if it could be.
    written: std::cell::OnceCell<Option<PathBuf>>,
}

impl LiveSessionFile {
    fn new(domain: Option<&str>, session: &str, toml: &str) -> Self {
        Self {
            domain: domain.map(String::from),
            names: ServiceNames::new(session),
            toml: toml.to_string(),
            written: std::cell::OnceCell::new(),
        }
    }

    /// Writes the file if the services exist now and it was not written yet.
    fn update(&self) {
        use std::io::Write;
        if self.written.get().is_some() || !self.names.all_exist() {
            return;
        }
        // A new file (the session id is new), never through a link.
        let written = run_dir::live_session_file(self.domain.as_deref(), &self.names.session)
            .ok()
            .filter(|path| {
                shared_types::user_files::open_private(path, true)
                    .and_then(|mut f| f.write_all(self.toml.as_bytes()))
                    .is_ok()
            });
        let _ = self.written.set(written);
    }
}

/// Removes the live session files of `domain` whose session no live process serves any
/// more: a supervisor killed by SIGKILL could not remove its own. (A starting session has no
/// file yet: it writes it once its services exist.)
fn remove_stale_live_files(domain: Option<&str>) {
    let Ok(dir) = run_dir::live_sessions_dir(domain) else {
        return;
    };
    let Ok(live) = services::live_sessions() else {
        return;
    };
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        if let Some(session) = name.strip_suffix(".toml") {
            if !live.iter().any(|l| l.session == session && l.alive > 0) {
                let _ = std::fs::remove_file(e.path());
            }
        }
    }
}

impl Drop for LiveSessionFile {
    fn drop(&mut self) {
        if let Some(Some(p)) = self.written.get() {
            let _ = std::fs::remove_file(p);
        }
    }
}

/// Draws the run's plots and writes `report.md`; a plot that cannot be drawn is said in the
/// report, it does not fail the run.
fn write_report(run_dir: &Path, summary: &Summary) -> Result<(), RunError> {
    let (plots, note) = match crate::plots::write_run_plots(run_dir, Some(summary)) {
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
        &run_dir.join(SESSION_FILE),
        shared_types::input::SESSION_FILE,
    )
    .unwrap_or_default();
    let mut md = crate::report::render_markdown(summary, &toml, &plots);
    if let Some(n) = note {
        md.push_str(&format!("\n{n}\n"));
    }
    let path = run_dir.join(run_dir::REPORT_FILE);
    std::fs::write(&path, md).map_err(io_err(&path))
}

/// Starts the session's processes.
struct Launcher {
    plant_exe: PathBuf,
    controller_exe: PathBuf,
    session: String,
    config_path: PathBuf,
    run_dir: PathBuf,
    replay_timing: Option<PathBuf>,
    playback_trace: Option<PathBuf>,
    /// How long the plant waits for remote joints to join, when there are any (s).
    join_timeout_s: Option<f64>,
    /// Whether the supervisor times kill faults by the samples, so that the plant must not
    /// start its cycles before the supervisor subscribes.
    times_kills: bool,
    /// The live copy of the session file, written once the plant's services exist.
    live: LiveSessionFile,
}

impl Launcher {
    fn plant(&self) -> Result<Process, launch::LaunchError> {
        let mut args: Vec<String> = vec![
            "run".into(),
            "--session".into(),
            self.session.clone(),
            "--config".into(),
            self.config_path.display().to_string(),
            "--out".into(),
            self.run_dir.display().to_string(),
        ];
        if let Some(timing) = &self.replay_timing {
            args.push("--replay-timing".into());
            args.push(timing.display().to_string());
        }
        if let Some(trace) = &self.playback_trace {
            args.push("--playback-trace".into());
            args.push(trace.display().to_string());
        }
        if let Some(s) = self.join_timeout_s {
            args.push("--handshake-timeout-s".into());
            args.push(s.to_string());
        }
        if self.times_kills {
            args.push("--await-supervisor".into());
        }
        launch::spawn(
            "plant",
            &self.plant_exe,
            &args,
            &self.run_dir.join(run_dir::PLANT_LOG),
        )
    }

    /// A controller for `joints`; `restart` > 0 makes it resume from the plant's record.
    fn controller(&self, joints: &[usize], restart: u32) -> Result<Process, launch::LaunchError> {
        let label = controller_label(joints);
        let log = run_dir::controller_log(&self.run_dir, joints, restart);
        let mut args = controller_args(&self.session, &self.config_path, &self.run_dir, joints);
        if restart > 0 {
            args.push("--resume".into());
        }
        launch::spawn(&label, &self.controller_exe, &args, &log)
    }
}

/// How messages name the controller process of `joints`.
fn controller_label(joints: &[usize]) -> String {
    format!(
        "controller of joint{} {}",
        if joints.len() > 1 { "s" } else { "" },
        run_dir::joints_label(joints)
    )
}

/// Whether the session has kill faults, which the supervisor injects when the samples it
/// follows reach their time.
fn times_kills(cfg: &SessionConfig) -> bool {
    cfg.faults
        .iter()
        .any(|f| matches!(f, FaultConfig::KillController { .. }))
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
) -> Option<Failure> {
    let mut view = ProgressView::new(
        &launcher.session,
        cfg,
        progress,
        progress || launcher.times_kills,
    );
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
                failure = Some(Failure::Plant {
                    status: describe(status),
                    log: plant.log_tail(3),
                });
            }
            return failure;
        }
        if stop.load(Ordering::Relaxed) && !terminated {
            plant.terminate();
            terminated = true;
            terminate_at = Some(Instant::now());
        }
        let seen_t = view.update();
        launcher.live.update();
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
                    replacement: Replacement::Pending,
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
                .find(|r| r.old_pid == old_pid && r.replacement == Replacement::Pending)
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
                        replacement: Replacement::Pending,
                    });
                    restarts.last_mut().expect("just pushed")
                }
            };
            if record.replacement != Replacement::Pending {
                continue;
            }
            if slot.restarts >= cfg.supervisor.max_restarts {
                failure.get_or_insert_with(|| Failure::RestartsUsedUp {
                    label: slot.process.label.clone(),
                    pid: old_pid,
                    status: describe(status),
                    max_restarts: cfg.supervisor.max_restarts,
                    log: slot.process.log_tail(2),
                });
                record.replacement = Replacement::None;
                plant.terminate();
                terminated = true;
                terminate_at = Some(Instant::now());
                continue;
            }
            slot.restarts += 1;
            match launcher.controller(&slot.joints, slot.restarts) {
                Ok(p) => {
                    record.replacement = Replacement::Started(p.pid());
                    slot.replaced.push((old_pid, status));
                    slot.process = p;
                }
                Err(source) => {
                    failure.get_or_insert(Failure::Restart {
                        label: slot.process.label.clone(),
                        source,
                    });
                    record.replacement = Replacement::None;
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
    /// The progress bar, when one is drawn.
    bar: Option<ProgressBar>,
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
            bar: draw.then(progress_bar),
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
        let Some(bar) = &self.bar else {
            return self.last_t;
        };
        if self.last_draw.elapsed() < Duration::from_millis(100) {
            return self.last_t;
        }
        self.last_draw = Instant::now();
        let t = self.last_t.unwrap_or(0.0);
        let frac = (t / self.duration_s).clamp(0.0, 1.0);
        let cps = t * self.rate_hz / self.started.elapsed().as_secs_f64().max(1e-9);
        bar.set_position((frac * PROGRESS_STEPS as f64).round() as u64);
        bar.set_message(format!(
            "t = {t:.3} / {:.3} s  {cps:>8.0} cycles/s",
            self.duration_s
        ));
        self.last_t
    }

    fn finish(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.finish();
        }
        self.ports = None;
    }
}

/// Steps of the progress bar from t = 0 to the session's duration.
const PROGRESS_STEPS: u64 = 1000;

/// The bar drawn on stderr while a session runs: the share of simulated time done, then the
/// time and the cycles per wall second.
fn progress_bar() -> ProgressBar {
    let bar = ProgressBar::with_draw_target(Some(PROGRESS_STEPS), ProgressDrawTarget::stderr());
    // The template is a constant; should it ever be refused, the default bar still shows progress.
    let style = ProgressStyle::with_template("[{bar:30}] {msg}")
        .map(|s| s.progress_chars("## "))
        .unwrap_or_else(|_| ProgressStyle::default_bar());
    bar.set_style(style);
    bar
}

/// Whether progress should be drawn: only on a terminal.
pub fn stderr_is_terminal() -> bool {
    std::io::stderr().is_terminal()
}

/// What the processes left in the run directory, read back.
struct RunResults {
    plant: PlantResult,
    round_trip: LatencySummary,
    wake_jitter: LatencySummary,
    controller_compute: LatencySummary,
    controllers: Vec<ControllerResult>,
}

/// Reads the plant's and every controller process's results (restarted ones included) and
/// the histograms, and writes the histograms' `.hgrm` text beside them. A controller that
/// ended normally must have left its result; one that was killed or failed may have none.
fn read_results(
    dir: &Path,
    plant: &Process,
    slots: &mut [ControllerSlot],
) -> Result<RunResults, SummaryError> {
    let p: PlantResult =
        run_dir::read_result(&dir.join(PLANT_RESULT_FILE)).map_err(|e| match e {
            ResultError::Read(source) => SummaryError::NoPlantResult {
                source,
                log: plant.log_tail(3),
            },
            e => e.into(),
        })?;
    let round_trip = read_histogram(&dir.join(ROUND_TRIP_HIST))?;
    let wake_jitter = read_histogram(&dir.join(WAKE_JITTER_HIST))?;
    let mut compute = latency::new_histogram();
    let mut controllers: Vec<ControllerResult> = Vec::new();
    for slot in slots.iter_mut() {
        let current = (slot.process.pid(), slot.process.poll());
        let processes = slot.replaced.iter().map(|(pid, s)| (*pid, Some(*s)));
        for (pid, status) in processes.chain(std::iter::once(current)) {
            let files = ControllerFiles::new(dir, &slot.joints, pid);
            let wrote = status.filter(|s| {
                s.success() || s.code() == Some(i32::from(shared_types::STOPPED_BEFORE_END))
            });
            if wrote.is_none() && !files.result.exists() {
                continue;
            }
            let result = run_dir::read_result(&files.result).map_err(|source| match wrote {
                Some(status) => SummaryError::NoControllerResult {
                    label: controller_label(&slot.joints),
                    pid,
                    status: describe(status),
                    source,
                },
                None => source.into(),
            })?;
            let _ = compute.add(&read_histogram(&files.hist)?);
            controllers.push(result);
        }
    }
    controllers.sort_by(|a, b| a.joints.cmp(&b.joints).then(a.pid.cmp(&b.pid)));
    // The merged histogram, for the plots, and each histogram's text, for HdrHistogram's
    // own plotter; neither is needed to finish the run.
    let _ = std::fs::write(
        dir.join(CONTROLLER_COMPUTE_HIST),
        latency::serialize(&compute),
    );
    for (name, h) in [
        (ROUND_TRIP_HIST, &round_trip),
        (WAKE_JITTER_HIST, &wake_jitter),
        (CONTROLLER_COMPUTE_HIST, &compute),
    ] {
        let _ = std::fs::write(dir.join(name).with_extension("hgrm"), latency::to_hgrm(h));
    }
    Ok(RunResults {
        plant: p,
        round_trip: LatencySummary::of(&round_trip),
        wake_jitter: LatencySummary::of(&wake_jitter),
        controller_compute: LatencySummary::of(&compute),
        controllers,
    })
}

/// A serialized histogram of the run directory.
fn read_histogram(path: &Path) -> Result<Histogram<u64>, SummaryError> {
    let bytes = shared_types::input::read_bytes(path, RUN_FILE)?;
    latency::deserialize(&bytes).map_err(|source| SummaryError::Histogram {
        path: path.to_path_buf(),
        source,
    })
}

fn summarise(
    cfg: &SessionConfig,
    session: &str,
    run_dir: &Path,
    results: RunResults,
    restarts: &[RestartRecord],
    failure: Option<String>,
    interrupted_by_user: bool,
) -> Summary {
    let p = results.plant;
    let faults = fault_reports(cfg, run_dir, &p, restarts, &results.controllers);
    let error = p.error.clone().or(failure);
    Summary {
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
        plant_late_cycles: p.skipped_samples,
        refused: Refused {
            commands: p.refused_commands,
            handshakes: p.refused_handshakes,
            spurious_wakeups: p.spurious_wakeups,
            events_dropped: p.events_dropped,
        },
        joints: p.joints,
        latency_ns: Latencies {
            controller_compute: results.controller_compute,
            round_trip: results.round_trip,
            wake_jitter: results.wake_jitter,
        },
        grants: ProcessGrants {
            plant: p.grants,
            controllers: results.controllers,
        },
        plant_cpu_s: p.cpu_s,
        placement: None,
        link: None,
        domain: cfg.domain.clone(),
        remote_joints: cfg.link.remote_joints.clone(),
        first_exchange_ns: p.first_exchange_ns,
        trace_rows_dropped: p.trace_rows_dropped,
        trace: {
            let files = shared_types::run_dir::trace_files(run_dir);
            shared_types::run_dir::TraceSummary {
                format: cfg.trace.format_for(cfg.cycles()),
                auto: cfg.trace.format == shared_types::config::TraceFormat::Auto,
                files: files.len() as u64,
                bytes: files
                    .iter()
                    .filter_map(|f| f.metadata().ok())
                    .map(|m| m.len())
                    .sum(),
                writer_cpu_s: p.trace_writer_cpu_s,
            }
        },
        timing_faults_dropped: p.timing_faults_dropped,
        reference: p.reference,
        plant_max_rss_kib: p.max_rss_kib,
        stalls: StallSummary::of(&faults),
        pace: (cfg.mode == Mode::Realtime)
            .then(|| Pace::of(p.cycles_run, cfg.rate_hz, p.wall_s))
            .flatten(),
        faults,
    }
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
    // Each outage's figures come from one pass over the trace, in the memory of a row.
    let period_s = cfg.period_s();
    let firsts: Vec<Option<&PlantEvent>> = restarts
        .iter()
        .map(|r| {
            let pid = r.replacement.pid()?;
            p.events
                .iter()
                .find(|e| e.kind == PlantEventKind::ControllerChanged && e.pid == pid)
        })
        .collect();
    // When a restarted controller went down in simulated time: the supervisor knows when it
    // followed the samples (a kill fault); otherwise, in real time the wall clock maps to t,
    // and in lockstep the session stood still until the replacement answered.
    let down_at_s: Vec<f64> = restarts
        .iter()
        .zip(&firsts)
        .map(|(r, first)| {
            if r.injected {
                r.at_s
            } else if cfg.mode == Mode::Realtime && p.cycle0_ns > 0 {
                r.down_ns.saturating_sub(p.cycle0_ns) as f64 * 1e-9
            } else {
                first.map_or(r.at_s, |e| e.t_s)
            }
        })
        .collect();
    let trips: Vec<(&PlantEvent, Option<&PlantEvent>)> = p
        .events
        .iter()
        .filter(|e| e.kind == PlantEventKind::WatchdogTripped)
        .map(|e| {
            let cleared = p.events.iter().find(|c| {
                c.kind == PlantEventKind::WatchdogCleared && c.joint == e.joint && c.cycle > e.cycle
            });
            (e, cleared)
        })
        .collect();
    let stalls: Vec<&PlantEvent> = p
        .events
        .iter()
        .filter(|e| e.kind == PlantEventKind::PlantStalled)
        .collect();
    // The outage began when the joint went silent, watchdog_periods before the trip.
    let silent_s = |e: &PlantEvent| e.t_s - f64::from(cfg.plant.watchdog_periods) * period_s;
    let mut outages = Vec::new();
    for ((r, first), at_s) in restarts.iter().zip(&firsts).zip(&down_at_s) {
        if let Some(e) = first {
            let joints = r.joints.iter().fold(0, |m, j| m | 1 << (j - 1));
            outages.push(Outage {
                outage_s: *at_s,
                back_s: e.t_s,
                peak: Some((e.t_s + 0.5, joints)),
            });
        }
    }
    for (e, cleared) in &trips {
        if let Some(c) = cleared {
            outages.push(Outage {
                outage_s: silent_s(e),
                back_s: c.t_s,
                peak: None,
            });
        }
    }
    for e in &stalls {
        outages.push(Outage {
            outage_s: e.t_s,
            back_s: e.t_s,
            peak: None,
        });
    }
    let found = if outages.is_empty() {
        Vec::new()
    } else {
        let mut scan = OutageScan::new(outages);
        crate::trace::for_each_row(run_dir, &OutageScan::columns(), |row| {
            scan.row(row);
            std::ops::ControlFlow::Continue(())
        })
        .map(|()| scan.finish())
        .unwrap_or_default()
    };
    let mut found = found.into_iter();
    for ((r, first), at_s) in restarts.iter().zip(&firsts).zip(down_at_s) {
        let new_pid = r.replacement.pid();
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
        let recovery = first.and_then(|_| found.next()).unwrap_or_default();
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
            peak_error_rad: recovery.peak_error_rad,
            tracking_at_s: recovery.tracking_at_s,
        });
    }
    for (e, cleared) in trips {
        let recovery = cleared.and_then(|_| found.next()).unwrap_or_default();
        out.push(FaultReport::Watchdog {
            joint: e.joint,
            tripped_at_s: e.t_s,
            cleared_at_s: cleared.map(|c| c.t_s),
            tracking_at_s: recovery.tracking_at_s,
            safe_action: cfg.plant.safe_action,
        });
    }
    for e in stalls {
        let recovery = found.next().unwrap_or_default();
        out.push(FaultReport::PlantStall {
            at_s: e.t_s,
            periods: e.periods,
            duration_ms: e.periods as f64 * period_s * 1e3,
            tracking_at_s: recovery.tracking_at_s,
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn session_ids_are_what_watch_accepts_and_do_not_repeat() {
        let ids: std::collections::BTreeSet<String> = (0..1000).map(|_| new_session_id()).collect();
        assert_eq!(ids.len(), 1000, "an id came twice");
        for id in &ids {
            shared_types::config::validate_session_id("SESSION", id).expect("a valid id");
        }
    }

    #[test]
    fn utc_labels_are_readable_and_sort_by_time() {
        assert_eq!(utc_label(0), "1970-01-01T00-00-00Z");
        assert_eq!(utc_label(1_796_817_604), "2026-12-09T12-00-04Z");
        assert_eq!(utc_label(951_782_400), "2000-02-29T00-00-00Z");
        assert!(utc_label(1_796_817_604) < utc_label(1_796_817_605));
    }
}
