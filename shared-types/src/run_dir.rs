//! The run directory as a contract: the name of every file a run writes and the serde type
//! of every result in it, in one place that the plant, the controllers, the supervisor, the
//! plots, the bench and the tests all use. A result that is missing or does not parse is an
//! error naming the file, never a default.

use crate::config::{
    ControllerKind, CorePlacement, FaultConfig, Handoff, Mode, PacingStrategy, SafeAction,
    Topology, TraceFormat, WaitStrategy,
};
use crate::input::{FileCap, ReadError};
use crate::latency::LatencySummary;
use crate::os::Grants;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The session file as the supervisor wrote it for its children.
pub const SESSION_FILE: &str = "session.toml";

/// The live copy of `session`'s file in `domain` (`.default` for iceoryx2's default
/// domain: no domain name has a dot), in this user's folder, which is made or checked
/// ([`crate::user_files`]): the supervisor keeps a copy of each running session's file there
/// so that a local `supervisor watch` can follow the session's trajectory, and removes it
/// when the run ends.
pub fn live_session_file(
    domain: Option<&str>,
    session: &str,
) -> Result<PathBuf, crate::user_files::UserDirError> {
    Ok(live_sessions_dir(domain)?.join(format!("{session}.toml")))
}

/// The folder of `domain`'s live session files ([`live_session_file`]), made or checked.
pub fn live_sessions_dir(domain: Option<&str>) -> Result<PathBuf, crate::user_files::UserDirError> {
    let sub = Path::new(crate::user_files::SESSIONS).join(domain.unwrap_or(".default"));
    crate::user_files::private_dir(&sub)
}
/// The plant's result ([`PlantResult`]).
pub const PLANT_RESULT_FILE: &str = "plant.json";
/// The per-sample trace (CSV, one row per sample k = 0..N).
pub const TRACE_FILE: &str = "trace.csv";
/// The per-sample trace in binary ([`crate::trace_zst`], `trace.format = "zstd"`).
pub const TRACE_ZST_FILE: &str = "trace.zst";
/// Part n of a trace split into parts (`trace.rotate_mb`, `trace.rotate_s`) is named this
/// with n in five digits: `trace-00000.csv`, `trace-00001.csv`, ... (`.zst` for a binary one).
pub const TRACE_PART_NAME: &str = "trace-00000.csv";
/// Where the part number starts in [`TRACE_PART_NAME`], and its digits.
pub const TRACE_PART_DIGITS: std::ops::Range<usize> = 6..11;

/// The whole trace's file name in `format` (auto counts as CSV).
pub fn trace_file_name(format: TraceFormat) -> &'static str {
    match format {
        TraceFormat::Zstd => TRACE_ZST_FILE,
        TraceFormat::Csv | TraceFormat::Auto => TRACE_FILE,
    }
}

/// The name of part `n` of a split trace in `format` (n below 100,000), written into `buf` so
/// that a writer thread beside the loop allocates nothing.
pub fn trace_part_name(n: u32, format: TraceFormat, buf: &mut [u8; TRACE_PART_NAME.len()]) -> &str {
    debug_assert!(n < 100_000, "part {n} has more than five digits");
    buf.copy_from_slice(TRACE_PART_NAME.as_bytes());
    let mut v = n;
    for i in TRACE_PART_DIGITS.rev() {
        buf[i] = b'0' + (v % 10) as u8;
        v /= 10;
    }
    if format == TraceFormat::Zstd {
        buf[TRACE_PART_DIGITS.end + 1..].copy_from_slice(b"zst");
    }
    // ASCII throughout.
    std::str::from_utf8(buf).unwrap_or(TRACE_PART_NAME)
}

/// Whether `path` is a binary trace (or a part of one), by its name.
pub fn is_zst_trace(path: &Path) -> bool {
    path.extension().is_some_and(|e| e == "zst")
}

/// A run's trace files in order: its `trace.csv` or `trace.zst`, or the parts of its split
/// trace (none when it has neither).
pub fn trace_files(dir: &Path) -> Vec<PathBuf> {
    for format in [TraceFormat::Csv, TraceFormat::Zstd] {
        let whole = dir.join(trace_file_name(format));
        if whole.is_file() {
            return vec![whole];
        }
        let mut buf = [0u8; TRACE_PART_NAME.len()];
        let parts: Vec<PathBuf> = (0..100_000)
            .map(|n| dir.join(trace_part_name(n, format, &mut buf)))
            .take_while(|p| p.is_file())
            .collect();
        if !parts.is_empty() {
            return parts;
        }
    }
    Vec::new()
}
/// The external reference's points the plant applied, each with its cycle
/// ([`crate::reference`]); only with `trajectory.reference = "service"` or `"file"`.
pub const REFERENCES_FILE: &str = "references.csv";
/// The run's timing faults, one row per cycle that was not nominal ([`crate::timing`]).
pub const TIMING_FILE: &str = "timing.csv";
/// A replay's comparison with its recording (`supervisor replay`).
pub const REPLAY_FILE: &str = "replay.json";
/// The plant's log (its stderr).
pub const PLANT_LOG: &str = "plant.log";
/// Serialized (HdrHistogram V2) round-trip histogram.
pub const ROUND_TRIP_HIST: &str = "round_trip.hist";
/// Serialized wake-up lateness histogram.
pub const WAKE_JITTER_HIST: &str = "wake_jitter.hist";
/// Serialized controller compute histogram, every controller process's merged.
pub const CONTROLLER_COMPUTE_HIST: &str = "controller_compute.hist";
/// The supervisor's summary (summary.json).
pub const SUMMARY_FILE: &str = "summary.json";
/// The markdown report.
pub const REPORT_FILE: &str = "report.md";
/// A bench's results (`supervisor bench`).
pub const BENCH_FILE: &str = "bench.json";
/// A bench's tables (markdown).
pub const BENCH_REPORT_FILE: &str = "bench.md";
/// A bench run's timer baseline session file.
pub const TIMER_SESSION_FILE: &str = "timer.toml";

/// The histograms a run directory holds, with the label the plots and the report give each.
pub const HISTOGRAMS: [(&str, &str); 3] = [
    (ROUND_TRIP_HIST, "round trip"),
    (CONTROLLER_COMPUTE_HIST, "controller compute"),
    (WAKE_JITTER_HIST, "wake-up lateness"),
];

/// What is read back from a run directory (results, histograms, report.md). The largest a
/// valid session writes is plant.json with an event per watchdog trip, at most one per cycle
/// and joint: 3 x 1e6 events of under 80 bytes, within this cap.
pub const RUN_FILE: FileCap = FileCap {
    what: "run file",
    max_bytes: 256 << 20,
};

/// The joints a controller process hosts as they appear in its file names: `1_2_3`.
pub fn joints_label(joints: &[usize]) -> String {
    joints
        .iter()
        .map(|j| j.to_string())
        .collect::<Vec<_>>()
        .join("_")
}

/// The files one controller process leaves: its result and its compute histogram, named by
/// its joints and process id so that a restarted process never overwrites its predecessor's.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ControllerFiles {
    /// Its [`ControllerResult`].
    pub result: PathBuf,
    /// Its serialized compute histogram.
    pub hist: PathBuf,
}

impl ControllerFiles {
    /// The files of the controller process `pid` hosting `joints` (1-based) in `dir`.
    pub fn new(dir: &Path, joints: &[usize], pid: u32) -> Self {
        let base = dir.join(format!("compute-joint{}-{pid}", joints_label(joints)));
        Self {
            result: base.with_extension("json"),
            hist: base.with_extension("hist"),
        }
    }
}

/// The log of a controller process hosting `joints`; `restart` > 0 for its replacements.
pub fn controller_log(dir: &Path, joints: &[usize], restart: u32) -> PathBuf {
    let ids = joints_label(joints);
    match restart {
        0 => dir.join(format!("controller-{ids}.log")),
        n => dir.join(format!("controller-{ids}.restart{n}.log")),
    }
}

/// Why a result could not be read back.
#[derive(Debug, thiserror::Error)]
pub enum ResultError {
    /// The file is missing or unreadable.
    #[error(transparent)]
    Read(#[from] ReadError),
    /// The file is not the result it should be.
    #[error("{}: not a valid result: {source}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// What serde said.
        #[source]
        source: serde_json::Error,
    },
}

/// Reads the JSON result `path`.
pub fn read_result<T: DeserializeOwned>(path: &Path) -> Result<T, ResultError> {
    let text = crate::input::read_text(path, RUN_FILE)?;
    parse_result(path, &text)
}

/// Parses the JSON result `text` that was read from `path`.
pub fn parse_result<T: DeserializeOwned>(path: &Path, text: &str) -> Result<T, ResultError> {
    serde_json::from_str(text).map_err(|source| ResultError::Parse {
        path: path.to_path_buf(),
        source,
    })
}

/// Per-joint figures of a finished session.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct JointFigures {
    /// max |e| over the recorded samples k = 0..N (rad).
    pub max_abs_error_rad: f64,
    /// Time mean of |e| over [0, D] from the samples, trapezoidal (rad).
    pub mean_abs_error_rad: f64,
    /// max |e| at every integration step and t = D (rad), the reference's grid.
    pub max_abs_error_fine_rad: f64,
    /// Trapezoidal time mean of |e| on the integration grid (rad).
    pub mean_abs_error_fine_rad: f64,
    /// max |F - F^| at the start of every integration step (V).
    pub max_abs_estimation_error_v: f64,
    /// The same after t = 0.5 s (V).
    pub max_abs_estimation_error_after_0p5_v: f64,
    /// max |v| over the commands k < N (V).
    pub max_abs_voltage_v: f64,
    /// Commands k < N that saturated.
    pub saturated_samples: u64,
}

/// Per-joint figures as JSON: summary.json's `joints[i]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct JointResult {
    /// 1-based joint.
    pub joint: usize,
    /// The plant's figures, flattened into the object.
    #[serde(flatten)]
    pub figures: JointFigures,
    /// Commands that missed their deadline.
    pub deadline_misses: u64,
}

/// Share of saturated commands above which a joint is in a limit cycle at +/-u_max, not
/// tracking.
pub const LIMIT_CYCLE_SHARE: f64 = 0.01;

impl JointFigures {
    /// Share of the `cycles_run` commands of a run that saturated (a run stopped early
    /// counts the commands it had).
    pub fn saturated_share(&self, cycles_run: u64) -> f64 {
        self.saturated_samples as f64 / cycles_run.max(1) as f64
    }

    /// Whether the joint saturated so often ([`LIMIT_CYCLE_SHARE`]) that it was in a limit
    /// cycle, not tracking.
    pub fn in_limit_cycle(&self, cycles_run: u64) -> bool {
        self.saturated_share(cycles_run) > LIMIT_CYCLE_SHARE
    }
}

impl JointResult {
    /// See [`JointFigures::saturated_share`].
    pub fn saturated_share(&self, cycles_run: u64) -> f64 {
        self.figures.saturated_share(cycles_run)
    }

    /// See [`JointFigures::in_limit_cycle`].
    pub fn in_limit_cycle(&self, cycles_run: u64) -> bool {
        self.figures.in_limit_cycle(cycles_run)
    }
}

/// What happened to a joint's command stream, as the plant saw it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlantEventKind {
    /// No valid command for `watchdog_periods` periods: the safe action applies.
    WatchdogTripped,
    /// Valid commands are back (the controller answers again; whether the joint tracks again
    /// is the supervisor's recovery figure).
    WatchdogCleared,
    /// A restarted controller's Rejoin was answered with the joint's record.
    ResumeSent,
    /// The first command accepted from a controller process (at the start, and after a restart).
    ControllerChanged,
    /// The plant itself stood still (stopped or descheduled) for `periods` periods; the
    /// schedule slipped by them instead of integrating them open loop (joint 0: every joint).
    PlantStalled,
}

/// One event of a run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlantEvent {
    /// What happened.
    pub kind: PlantEventKind,
    /// 1-based joint (0 for the plant itself).
    pub joint: usize,
    /// Cycle k it happened in.
    pub cycle: u64,
    /// Simulated time t_k (s).
    pub t_s: f64,
    /// CLOCK_MONOTONIC when the plant saw it (ns).
    pub wall_ns: u64,
    /// Process id of the controller concerned (0 if unknown).
    pub pid: u32,
    /// `PlantStalled`: the periods the schedule slipped.
    #[serde(default)]
    pub periods: u64,
}

/// The plant's account of a run ([`PLANT_RESULT_FILE`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlantResult {
    /// Cycles N the session asked for.
    pub cycles: u64,
    /// Cycles that ran.
    pub cycles_run: u64,
    /// Whether a stop request ended it early.
    pub interrupted: bool,
    /// What stopped the plant, if it failed.
    pub error: Option<String>,
    /// Cycles with at least one missed command.
    pub deadline_misses: u64,
    /// Commands refused (non-finite, wrong joint, wrong kind, future cycle).
    pub rejected_commands: u64,
    /// Messages refused because their publisher is not the one bound to the joint.
    #[serde(default)]
    pub refused_commands: u64,
    /// Handshakes refused: not from a controller the supervisor started.
    #[serde(default)]
    pub refused_handshakes: u64,
    /// Wake-ups for commands that brought none (a notification flood shows here).
    #[serde(default)]
    pub spurious_wakeups: u64,
    /// Periods the real-time schedule slipped because the plant itself stood still.
    #[serde(default)]
    pub slipped_periods: u64,
    /// Events that did not fit the preallocated list.
    #[serde(default)]
    pub events_dropped: u64,
    /// Commands for an earlier cycle.
    pub late_commands: u64,
    /// Voltages clamped to +/-u_max on arrival.
    pub clamped_commands: u64,
    /// Real time: samples not published because the plant woke after their deadline.
    #[serde(default)]
    pub skipped_samples: u64,
    /// Wall time of the loop (s).
    pub wall_s: f64,
    /// Per-joint figures.
    pub joints: Vec<JointResult>,
    /// Sample published to last command received (ns).
    pub round_trip: LatencySummary,
    /// Period start lateness (ns), real time only.
    pub wake_jitter: LatencySummary,
    /// Controller compute time as carried by the commands (ns).
    pub controller_compute_reported: LatencySummary,
    /// What the OS granted the plant.
    pub grants: Grants,
    /// Watchdog trips and controller changes.
    pub events: Vec<PlantEvent>,
    /// CPU time of the plant process, user plus system (s).
    pub cpu_s: f64,
    /// Heap allocations during the cycles.
    #[serde(default)]
    pub loop_allocations: u64,
    /// iceoryx2 loans during the cycles (one allocation each inside iceoryx2 0.10).
    #[serde(default)]
    pub iceoryx2_loans: u64,
    /// CLOCK_MONOTONIC of cycle 0's place on the real-time schedule (ns), to place wall-clock
    /// events in real time.
    #[serde(default)]
    pub cycle0_ns: u64,
    /// Real time: how long cycle 0, the untimed first exchange, took (ns); 0 in lockstep.
    #[serde(default)]
    pub first_exchange_ns: u64,
    /// Real time: trace rows dropped because the writer had fallen a whole ring behind (the
    /// figures still count every sample).
    #[serde(default)]
    pub trace_rows_dropped: u64,
    /// Real time: timing faults (rows of timing.csv) dropped because the writer had fallen a
    /// whole ring behind.
    #[serde(default)]
    pub timing_faults_dropped: u64,
    /// An external reference's points: applied, and refused with why.
    #[serde(default)]
    pub reference: Option<ReferenceFigures>,
    /// CPU time of the thread that wrote the trace, timing and references files (s): what
    /// the trace's format costs beside the loop.
    #[serde(default)]
    pub trace_writer_cpu_s: f64,
    /// The plant process's peak resident memory (KiB), at the end of the session.
    #[serde(default)]
    pub max_rss_kib: u64,
}

/// How the session ended for a controller process.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Ending {
    /// The plant sent the final sample.
    Finished,
    /// The plant said the session was interrupted.
    Interrupted,
    /// This process was asked to stop.
    Stopped,
}

/// What a controller process leaves in the run directory ([`ControllerFiles::result`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControllerResult {
    /// Hosted joints, 1-based.
    pub joints: Vec<usize>,
    /// Process id.
    pub pid: u32,
    /// How it ended.
    pub ending: Ending,
    /// Commands published.
    pub updates: u64,
    /// Samples skipped in real time.
    pub skipped_samples: u64,
    /// Joints resumed from the plant's record (1-based).
    pub resumed_joints: Vec<usize>,
    /// Whether an injected stall happened.
    pub stalled: bool,
    /// Outages after which the joints re-entered the trajectory.
    #[serde(default)]
    pub reentries: u64,
    /// Re-entries out of sustained saturation (a limit cycle), all hosted joints.
    #[serde(default)]
    pub limit_cycle_reentries: u64,
    /// Samples on which the NAFC's shape guard moved the parameters during a recovery, all
    /// hosted joints.
    #[serde(default)]
    pub shape_projections: u64,
    /// Injected stalls that happened.
    #[serde(default)]
    pub stalls: u32,
    /// CPU time of the process, user plus system (s).
    #[serde(default)]
    pub cpu_s: f64,
    /// Heap allocations after the handshake.
    #[serde(default)]
    pub loop_allocations: u64,
    /// iceoryx2 loans after the handshake (one allocation each inside iceoryx2 0.10).
    #[serde(default)]
    pub iceoryx2_loans: u64,
    /// What the OS granted.
    pub grants: Grants,
}

/// What `plant-proc timer-baseline` prints: the plant's timer alone, without a session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimerBaseline {
    /// Periods timed.
    pub cycles: u64,
    /// Threads that spun beside the timer.
    pub busy_threads: usize,
    /// Periods whose wake-up came after the period's end.
    pub deadline_misses: u64,
    /// Periods the schedule slipped by after a stall, as a plant's does (no misses).
    #[serde(default)]
    pub slipped_periods: u64,
    /// Period start lateness (ns).
    pub wake_jitter: LatencySummary,
    /// CPU time of the process (s).
    pub cpu_s: f64,
    /// What the OS granted.
    pub grants: Grants,
}

impl TimerBaseline {
    /// Share of the periods that missed their deadline (0 for a baseline of no periods).
    pub fn miss_rate(&self) -> f64 {
        self.deadline_misses as f64 / self.cycles.max(1) as f64
    }
}

// The supervisor's summary of a run and the types in it.

/// The three latencies every run measures (ns).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Latencies {
    /// Controller compute time per joint update, from the controllers' own histograms.
    pub controller_compute: LatencySummary,
    /// Sample published to last command received.
    pub round_trip: LatencySummary,
    /// Plant wake-up lateness at each period start (real time).
    pub wake_jitter: LatencySummary,
}

/// What each process was granted.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ProcessGrants {
    /// The plant's.
    pub plant: Grants,
    /// Each controller process's result, grants included.
    pub controllers: Vec<ControllerResult>,
}

/// A finished (or stopped) run, as the supervisor sums it up ([`SUMMARY_FILE`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Session id (in every service name).
    pub session_id: String,
    /// Lockstep or real time.
    pub mode: Mode,
    /// Control rate (Hz).
    pub rate_hz: f64,
    /// Cycles N the session asked for.
    pub cycles: u64,
    /// Cycles that ran.
    pub cycles_run: u64,
    /// Cycles with a missed command.
    pub deadline_misses: u64,
    /// Real time: the misses in which the plant itself began the cycle after its deadline
    /// (its process or vCPU stood still), so every joint missed it before any sample was
    /// sent; the rest are commands that came too late.
    #[serde(default)]
    pub plant_late_cycles: u64,
    /// Wall time of the control loop (s).
    pub wall_s: f64,
    /// Cycles per wall second.
    pub cycles_per_s: f64,
    /// Whether the run was stopped before its end.
    pub interrupted: bool,
    /// What went wrong, if anything.
    pub error: Option<String>,
    /// Controller kind.
    pub controller: ControllerKind,
    /// Process topology.
    pub topology: Topology,
    /// Wait strategy.
    pub wait: WaitStrategy,
    /// Commands the plant refused.
    pub rejected_commands: u64,
    /// Commands that came after their cycle.
    pub late_commands: u64,
    /// Voltages clamped on arrival.
    pub clamped_commands: u64,
    /// What the plant refused from processes it does not trust, and what a flood cost.
    #[serde(default)]
    pub refused: Refused,
    /// Per-joint figures.
    pub joints: Vec<JointResult>,
    /// Latency percentiles (ns).
    pub latency_ns: Latencies,
    /// What the OS granted.
    pub grants: ProcessGrants,
    /// Configured faults and what happened: restarts, watchdog trips.
    pub faults: Vec<FaultReport>,
    /// CPU time of the plant process (s); each controller's is in `grants.controllers`.
    pub plant_cpu_s: f64,
    /// Where the processes ran, and why (what `cores = "auto"` chose, or the named placement).
    #[serde(default)]
    pub placement: Option<Placement>,
    /// What the network link carried, when the session had one (`[link]`).
    #[serde(default)]
    pub link: Option<LinkStats>,
    /// The iceoryx2 domain the session ran in (none: the default domain).
    #[serde(default)]
    pub domain: Option<String>,
    /// Joints (1-based) whose controllers ran on another host.
    #[serde(default)]
    pub remote_joints: Vec<usize>,
    /// Real time: how long cycle 0, the untimed first exchange before the schedule started,
    /// took (ns); 0 in lockstep.
    #[serde(default)]
    pub first_exchange_ns: u64,
    /// Real time: trace rows the plant dropped because its writer had fallen a whole ring
    /// behind; trace.csv lacks them, the figures do not.
    #[serde(default)]
    pub trace_rows_dropped: u64,
    /// What the trace was written as, and its size.
    #[serde(default)]
    pub trace: TraceSummary,
    /// Real time: rows of timing.csv the plant dropped because its writer had fallen a whole
    /// ring behind (a replay of the run then differs where they were).
    #[serde(default)]
    pub timing_faults_dropped: u64,
    /// An external reference's points: applied, and refused with why.
    #[serde(default)]
    pub reference: Option<ReferenceFigures>,
    /// The plant's stalls, summed.
    #[serde(default)]
    pub stalls: StallSummary,
    /// Real time: how much of its rate the run kept; `None` in lockstep.
    #[serde(default)]
    pub pace: Option<Pace>,
    /// The plant process's peak resident memory (KiB): bounded by its trace ring, whatever
    /// the session's length.
    #[serde(default)]
    pub plant_max_rss_kib: u64,
}

/// A run's trace as written: its format (auto resolved), its files and their bytes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TraceSummary {
    /// CSV or zstd.
    pub format: TraceFormat,
    /// Whether `trace.format` was auto, which chose `format`.
    pub auto: bool,
    /// Files: 1, or the parts of a split trace.
    pub files: u64,
    /// Their bytes.
    pub bytes: u64,
    /// CPU time of the plant's writer thread (s), which wrote them.
    pub writer_cpu_s: f64,
}

/// What became of an external reference's points (`trajectory.reference`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct ReferenceFigures {
    /// Where the points came from.
    pub source: crate::config::ReferenceSource,
    /// Points that took effect (the rows of references.csv).
    pub applied: u64,
    /// Points still waiting for their cycle when the session ended.
    pub pending_at_end: u64,
    /// Refused: for a cycle the plant had run already.
    pub refused_past: u64,
    /// Refused: for another number of joints.
    pub refused_wrong_joints: u64,
    /// Refused: a value was not finite.
    pub refused_not_finite: u64,
    /// Refused: for a cycle not after the last point the plant held.
    pub refused_out_of_order: u64,
    /// Refused: the plant held as many waiting points as it has room for.
    pub refused_queue_full: u64,
    /// Real time: applied points references.csv lacks, because its writer had fallen a whole
    /// ring behind (a replay of the run then differs from where they were).
    pub rows_dropped: u64,
}

impl ReferenceFigures {
    /// Points refused, for whatever reason.
    pub fn refused(&self) -> u64 {
        self.refused_past
            + self.refused_wrong_joints
            + self.refused_not_finite
            + self.refused_out_of_order
            + self.refused_queue_full
    }
}

/// What a session's network link carried (`supervisor run --link`), from host A's side.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LinkStats {
    /// The link (`zenoh`).
    pub kind: String,
    /// State frames put on the network.
    pub state_frames: u64,
    /// Command frames put on the network (every command the plant's service carried).
    pub command_frames: u64,
    /// Resume frames put on the network.
    pub resume_frames: u64,
    /// Samples the link's own subscriber lost (its buffer overflowed): never the plant's.
    pub samples_lost: u64,
    /// Puts the network layer refused.
    pub put_errors: u64,
    /// Remote joints' messages passed to the plant.
    pub remote_accepted: u64,
    /// Remote messages refused on arrival: malformed frames, another joint, non-finite
    /// values, or a command for another cycle than the current one.
    pub remote_refused: u64,
    /// The locators host A's link listened on (Zenoh's, `tcp/127.0.0.1:PORT` say).
    #[serde(default)]
    pub listening: Vec<String>,
    /// Whether every frame carried and was checked for the session secret's tag
    /// (`link.secret_file`); false under `link.insecure`.
    #[serde(default)]
    pub authenticated: bool,
    /// Remote frames refused before they were read: no valid tag of the session's secret.
    #[serde(default)]
    pub remote_forged: u64,
    /// Remote frames with a valid tag refused as replays (a counter not above the last).
    #[serde(default)]
    pub remote_replayed: u64,
    /// Handshakes of another controller process for a remote joint whose bound controller
    /// was still heard from: refused, the joint stays with the controller it has.
    #[serde(default)]
    pub refused_takeovers: u64,
    /// Remote joints that passed to a new controller process after their bound one fell
    /// silent (the first [`MAX_TAKEOVERS`]).
    #[serde(default)]
    pub takeovers: Vec<Takeover>,
    /// Reference points from the network published on the reference service (the plant
    /// then judges each as a local one).
    #[serde(default)]
    pub references_forwarded: u64,
    /// Reference frames refused on arrival: no valid tag, a replay, or malformed.
    #[serde(default)]
    pub references_refused: u64,
}

/// Takeovers a run's summary lists at most: each needs its predecessor silent for the
/// takeover time, so more than this in one run is a fault worth reading in the log.
pub const MAX_TAKEOVERS: usize = 64;

/// A remote joint passing from one controller process to another (its restart on the
/// joining host, or another joining host after the first fell silent).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Takeover {
    /// The joint (1-based).
    pub joint: usize,
    /// The cycle host A had reached.
    pub cycle: u64,
    /// The process the joint was bound to (its host's pid).
    pub old_pid: u32,
    /// The process it is bound to now.
    pub new_pid: u32,
    /// How long the old one had been silent (ms).
    pub silent_ms: u64,
}

/// What the plant kept out: messages from publishers no handshake bound, handshakes from
/// processes that are not the supervisor's controllers, wake-ups that brought nothing, and
/// events beyond the preallocated list (the rest of the run's record).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Refused {
    /// Commands from publishers not bound to their joint.
    pub commands: u64,
    /// Ready or Rejoin messages from untrusted processes.
    pub handshakes: u64,
    /// Plant wake-ups for commands that brought none.
    pub spurious_wakeups: u64,
    /// Events the plant could not record.
    pub events_dropped: u64,
}

impl Refused {
    /// Whether anything was refused or lost.
    pub fn any(&self) -> bool {
        self.commands + self.handshakes + self.events_dropped > 0
    }
}

/// One entry of summary.json's `faults`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum FaultReport {
    /// A fault of the session file or the flags.
    Configured {
        /// As configured.
        fault: FaultConfig,
    },
    /// A controller process died (or was killed) and was restarted.
    ControllerRestart {
        /// Whether it was the `kill_controller` fault.
        injected: bool,
        /// Joints it hosted (1-based).
        joints: Vec<usize>,
        /// Simulated time it went down (s).
        at_s: f64,
        /// How it ended.
        ended: String,
        /// The dead process.
        old_pid: u32,
        /// Its replacement (none when restarts were used up).
        new_pid: Option<u32>,
        /// Whether the plant sent the replacement the last accepted state.
        resumed: bool,
        /// Down (kill or noticed death) to the first accepted command of the replacement (ms).
        recovery_ms: Option<f64>,
        /// Simulated time of that first command (s).
        recovered_at_s: Option<f64>,
        /// Peak |e| of its joints from going down to 0.5 s after recovery (rad).
        peak_error_rad: Option<f64>,
        /// When every joint tracked again (see `recovery`), if it did before the end (s).
        #[serde(default)]
        tracking_at_s: Option<f64>,
    },
    /// A joint had no valid command for `watchdog_periods` periods.
    Watchdog {
        /// 1-based joint.
        joint: usize,
        /// Simulated time it tripped (s).
        tripped_at_s: f64,
        /// When valid commands came back (s).
        cleared_at_s: Option<f64>,
        /// When every joint tracked again (see `recovery`), if it did before the end: what
        /// "recovered" means (s).
        #[serde(default)]
        tracking_at_s: Option<f64>,
        /// What the joint got meanwhile.
        safe_action: SafeAction,
    },
    /// The plant itself stood still (stopped, or its core taken) for `periods` periods; the
    /// real-time schedule slipped by them, and simulated time paused with it.
    PlantStall {
        /// Simulated time it happened (s).
        at_s: f64,
        /// Periods slipped.
        periods: u64,
        /// Wall time it stood still (ms).
        duration_ms: f64,
        /// When every joint tracked again, if it did before the end (s).
        tracking_at_s: Option<f64>,
    },
}

/// The plant's stalls of a run summed ([`Summary::stalls`]): every one is also in
/// [`Summary::faults`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StallSummary {
    /// How many times the plant stood still.
    pub count: u64,
    /// Wall time it stood still in all (ms).
    pub total_ms: f64,
    /// The longest stall (ms).
    pub longest_ms: f64,
    /// Periods the schedule slipped in all.
    pub slipped_periods: u64,
}

impl StallSummary {
    /// The stalls among `faults`.
    pub fn of<'a>(faults: impl IntoIterator<Item = &'a FaultReport>) -> Self {
        faults.into_iter().fold(Self::default(), |mut s, f| {
            if let FaultReport::PlantStall {
                periods,
                duration_ms,
                ..
            } = f
            {
                s.count += 1;
                s.total_ms += duration_ms;
                s.longest_ms = s.longest_ms.max(*duration_ms);
                s.slipped_periods += periods;
            }
            s
        })
    }
}

/// A real-time run's pace ([`Summary::pace`]): how much of its rate it kept.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pace {
    /// Cycles per wall second over the rate: 1 when the run kept its rate.
    pub rate_share: f64,
    /// Wall time over the simulated time of the cycles that ran.
    pub stretch: f64,
}

/// Below this share of its rate a real-time run is reported as having fallen behind.
pub const PACE_WARNING_SHARE: f64 = 0.95;

impl Pace {
    /// The pace of `cycles` cycles at `rate_hz` in `wall_s` of wall time; `None` when none ran.
    pub fn of(cycles: u64, rate_hz: f64, wall_s: f64) -> Option<Self> {
        let simulated_s = cycles as f64 / rate_hz;
        (cycles > 0 && wall_s > 0.0).then(|| Self {
            rate_share: simulated_s / wall_s,
            stretch: wall_s / simulated_s,
        })
    }
}

/// Where the processes ran ([`Summary::placement`]): what was chosen, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Placement {
    /// The placement the session runs with (never `auto`).
    pub cores: CorePlacement,
    /// The shared core, for `shared`.
    pub shared_core: Option<usize>,
    /// How the plant paces its periods.
    pub pacing: PacingStrategy,
    /// Whether the user named the placement (it is then applied exactly as named).
    pub named: bool,
    /// Another live session holds the same core.
    pub shares_core_with_another_session: bool,
    /// Why, in words.
    pub reason: String,
    /// How the plant and the controllers handed each cycle over, which follows from the
    /// placement (absent from runs made before it was recorded).
    #[serde(default)]
    pub handoff: Option<Handoff>,
    /// The hybrid spin budget auto chose (us); absent where the session's own applies.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub spin_budget_us: Option<f64>,
    /// Whether the processes ask for SCHED_FIFO (the session's `rt`, or auto's choice;
    /// absent from runs made before auto chose it).
    #[serde(default)]
    pub sched_fifo: bool,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trace_parts_are_named_in_five_digits_and_found_in_order() {
        let mut buf = [0u8; TRACE_PART_NAME.len()];
        let csv = TraceFormat::Csv;
        assert_eq!(trace_part_name(0, csv, &mut buf), "trace-00000.csv");
        assert_eq!(trace_part_name(12345, csv, &mut buf), "trace-12345.csv");
        assert_eq!(
            trace_part_name(7, TraceFormat::Zstd, &mut buf),
            "trace-00007.zst"
        );
        let dir = tempfile::tempdir().expect("tempdir");
        assert!(trace_files(dir.path()).is_empty());
        for n in [0, 1, 2, 4] {
            std::fs::write(dir.path().join(trace_part_name(n, csv, &mut buf)), "t_s\n")
                .expect("part");
        }
        let names: Vec<String> = trace_files(dir.path())
            .iter()
            .map(|p| {
                p.file_name()
                    .unwrap_or_default()
                    .to_string_lossy()
                    .into_owned()
            })
            .collect();
        assert_eq!(
            names,
            ["trace-00000.csv", "trace-00001.csv", "trace-00002.csv"]
        );
        std::fs::write(dir.path().join(TRACE_FILE), "t_s\n").expect("trace");
        assert_eq!(trace_files(dir.path()), [dir.path().join(TRACE_FILE)]);
    }

    #[test]
    fn controller_files_are_named_by_joints_and_pid() {
        let f = ControllerFiles::new(Path::new("run"), &[1, 2, 3], 42);
        assert_eq!(f.result, Path::new("run/compute-joint1_2_3-42.json"));
        assert_eq!(f.hist, Path::new("run/compute-joint1_2_3-42.hist"));
        assert_eq!(
            controller_log(Path::new("run"), &[2], 1),
            Path::new("run/controller-2.restart1.log")
        );
    }

    #[test]
    fn a_missing_or_corrupt_result_names_its_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join(PLANT_RESULT_FILE);
        let e = read_result::<PlantResult>(&path).expect_err("missing");
        assert!(e.to_string().contains(PLANT_RESULT_FILE), "{e}");
        std::fs::write(&path, "{\"cycles\": 1}").expect("write");
        let e = read_result::<PlantResult>(&path).expect_err("corrupt");
        assert!(e.to_string().contains(PLANT_RESULT_FILE), "{e}");
    }

    #[test]
    fn a_renamed_timer_baseline_key_is_refused() {
        let text = r#"{"cycles": 10, "busy_threads": 0, "misses": 3,
            "wake_jitter": {}, "cpu_s": 0.0, "grants": {}}"#;
        let e = parse_result::<TimerBaseline>(Path::new("stdout"), text).expect_err("renamed");
        assert!(e.to_string().contains("stdout"), "{e}");
    }
}
