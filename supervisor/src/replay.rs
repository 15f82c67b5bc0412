//! `supervisor replay`: a recorded run re-run in lockstep through the real plant and controller
//! processes, with the recorded timing imposed cycle by cycle (`timing.csv`: which samples each
//! controller computed, which commands were held, which samples the plant published late), and
//! the result compared with the recording value for value. Nothing is written into the
//! recorded directory.

use crate::run::{run_session_replaying, Replaying, RunError, RunOutcome};
use crate::table::{Column, Table};
use serde::{Deserialize, Serialize};
use shared_types::config::{FaultConfig, JointSelector, Mode, ReferenceSource, TraceFormat};
use shared_types::run_dir::{
    read_result, trace_files, PlantEventKind, PlantResult, ResultError, PLANT_RESULT_FILE,
    REFERENCES_FILE, REPLAY_FILE, SESSION_FILE, TIMING_FILE, TRACE_FILE,
};
use shared_types::timing::{read_timing_faults, CycleTiming, Timing, TimingError};
use shared_types::trace_zst::{ZstTraceError, ZstTraceReader};
use shared_types::{ConfigError, SessionConfig, JOINTS};
use std::io::Read as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

/// Why a replay could not be made or compared.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The directory cannot be replayed: incomplete, of another version, or modified (exit 2).
    #[error("cannot replay {}: {why}", dir.display())]
    NotReplayable {
        /// The recorded run directory.
        dir: PathBuf,
        /// What is missing or wrong.
        why: String,
    },
    /// Its session file is not a valid session of this version (exit 2).
    #[error("cannot replay {}: {source}", dir.display())]
    Session {
        /// The recorded run directory.
        dir: PathBuf,
        /// The session's error.
        #[source]
        source: ConfigError,
    },
    /// Its timing file is not this version's (exit 2).
    #[error("cannot replay: {0}")]
    Timing(#[from] TimingError),
    /// Its plant result is not this version's (exit 2).
    #[error("cannot replay: {0}")]
    Result(#[from] ResultError),
    /// The replay session failed.
    #[error(transparent)]
    Run(#[from] RunError),
    /// A trace could not be read.
    #[error("{}: {source}", path.display())]
    Trace {
        /// The file.
        path: PathBuf,
        /// What the CSV reader said.
        #[source]
        source: csv::Error,
    },
}

impl ReplayError {
    /// 2 when the recording cannot be replayed, else the run's code (1, 130).
    pub fn exit_code(&self) -> u8 {
        match self {
            ReplayError::Run(e) => e.exit_code(),
            ReplayError::Trace { .. } => 1,
            _ => 2,
        }
    }
}

/// The first value where the replay differs from the recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Difference {
    /// Cycle k (the trace's row).
    pub cycle: u64,
    /// The joint the column belongs to (1-based), if it is a joint's.
    pub joint: Option<usize>,
    /// The trace column.
    pub field: String,
    /// The recorded value (empty past the recording's end).
    pub recorded: String,
    /// The replayed value (empty past the replay's end).
    pub replayed: String,
}

impl std::fmt::Display for Difference {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "first difference at cycle {}", self.cycle)?;
        if let Some(j) = self.joint {
            write!(f, ", joint {j}")?;
        }
        write!(
            f,
            ", field {}: recorded {}, replayed {}",
            self.field,
            if self.recorded.is_empty() {
                "(none)"
            } else {
                &self.recorded
            },
            if self.replayed.is_empty() {
                "(none)"
            } else {
                &self.replayed
            }
        )
    }
}

/// What a replay imposed of the recorded timing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Imposed {
    /// Cycles whose recorded timing was not nominal.
    pub imposed_cycles: u64,
    /// Joint-cycles whose sample the controller did not compute.
    pub skipped_joint_cycles: u64,
    /// Joint-cycles applied with a held command.
    pub held_joint_cycles: u64,
    /// Cycles the plant published late.
    pub plant_late_cycles: u64,
}

impl Imposed {
    /// The counts of `timing` (a nominal cycle counts nowhere).
    pub fn of(timing: &Timing) -> Self {
        let count =
            |f: fn(CycleTiming) -> u32| timing.faults().iter().map(|(_, t)| u64::from(f(*t))).sum();
        Self {
            imposed_cycles: count(|t| u32::from(t != CycleTiming::NOMINAL)),
            skipped_joint_cycles: count(|t| JOINTS as u32 - t.computed_mask().count_ones()),
            held_joint_cycles: count(|t| t.held_mask().count_ones()),
            plant_late_cycles: count(|t| u32::from(t.plant_late())),
        }
    }
}

/// What `replay.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplayReport {
    /// The recorded run directory.
    pub recorded: String,
    /// The replay's run directory.
    pub replayed: String,
    /// Cycles of the session.
    pub cycles: u64,
    /// Trace rows compared.
    pub rows_compared: u64,
    /// What the recorded timing imposed.
    #[serde(flatten)]
    pub imposed: Imposed,
    /// Whether every value of the trace is the same (a counterfactual is not compared).
    pub identical: bool,
    /// Where it is not.
    pub first_difference: Option<Difference>,
    /// A counterfactual: another session under the recorded timing, beside the recording and
    /// the same session without timing faults.
    pub counterfactual: Option<CounterfactualReport>,
}

/// One run's figures in a counterfactual's table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunFigures {
    /// Which run.
    pub run: String,
    /// Its directory.
    pub dir: String,
    /// max |e| per joint (rad).
    pub max_abs_error_rad: [f64; JOINTS],
    /// Mean |e| per joint (rad).
    pub mean_abs_error_rad: [f64; JOINTS],
    /// Commands at +/-u_max per joint.
    pub saturated_samples: [u64; JOINTS],
}

/// What a counterfactual replay found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CounterfactualReport {
    /// The recording, the counterfactual under its timing, the counterfactual without.
    pub runs: [RunFigures; 3],
    /// What the recorded timing faults cost the counterfactual: its max |e| under them less
    /// its max |e| without them, per joint (rad).
    pub cost_of_timing_faults_rad: [f64; JOINTS],
    /// Whether the recorded timing was mapped onto another rate (by time).
    pub rate_mapped: bool,
}

/// A replay run and its comparison.
pub struct Replay {
    /// The comparison.
    pub report: ReplayReport,
    /// The replay's run.
    pub outcome: RunOutcome,
}

/// The lockstep session that replays `cfg`'s recording under `timing`: the same session in
/// lockstep, without the controller stalls, whose effect is in the recorded timing, and with
/// each kill moved to where the recording says the killed (or crashed) controller stopped: a
/// quarter period before the sample after the last one it computed. In lockstep the plant
/// does not wait for that joint until the cycle its successor rejoined in, and there waits
/// for the successor, so the replay's kill and restart land on the recorded cycles.
pub fn replay_config(cfg: &SessionConfig, timing: &Timing) -> SessionConfig {
    let mut replay = cfg.clone();
    replay.mode = Mode::Lockstep;
    // A replay runs on this host alone: a joint recorded on another host gets a local
    // controller under its recorded timing, like any other.
    replay.link = shared_types::config::LinkConfig::default();
    replay.faults.retain(|f| {
        !matches!(
            f,
            FaultConfig::ControllerStall { .. } | FaultConfig::KillController { .. }
        )
    });
    let period = cfg.period_s();
    for &(k, t) in timing.faults() {
        // One kill per process: with one process for all joints they rejoin together.
        let Some(j) = (0..JOINTS).find(|&j| t.rejoined(j)) else {
            continue;
        };
        let last = timing.last_computed_before(j, k);
        let stopped_after = last.map_or(0.0, |c| (c + 1) as f64);
        replay.faults.push(FaultConfig::KillController {
            joint: JointSelector::One(j as i64 + 1),
            at_s: ((stopped_after - 0.25) * period).max(0.0),
        });
    }
    replay
}

/// The recorded timing on `to`'s cycles: cycle k' takes the recorded cycle its time falls in,
/// and each rejoin lands once, on the cycle nearest its time.
pub fn map_timing(timing: &Timing, from: &SessionConfig, to: &SessionConfig) -> Timing {
    let n = to.cycles();
    if from.rate_hz == to.rate_hz && n == timing.cycles() {
        return timing.clone();
    }
    let ratio = from.rate_hz / to.rate_hz;
    let source = |k: u64| (k as f64 * ratio).floor() as u64;
    let mut out = Timing::nominal(n);
    for &(c, t) in timing.faults() {
        // The cycles k' whose time falls in recorded cycle c, found from just below it.
        let mut k = ((c as f64 / ratio).floor() as u64).saturating_sub(1);
        while k < n && source(k) <= c {
            if source(k) == c {
                out.set(k, t.without_rejoins());
            }
            k += 1;
        }
    }
    for &(c, t) in timing.faults() {
        let to_k = ((c as f64) / ratio).round() as u64;
        if to_k >= n {
            continue;
        }
        let mut mapped = out.at(to_k);
        for j in (0..JOINTS).filter(|&j| t.rejoined(j)) {
            mapped.set_rejoined(j);
        }
        out.set(to_k, mapped);
    }
    out
}

/// The figures of a finished run directory.
fn figures(run: &str, dir: &Path) -> Result<RunFigures, ReplayError> {
    let plant: PlantResult = read_result(&dir.join(PLANT_RESULT_FILE))?;
    let joint = |j: usize| plant.joints.get(j).map(|r| r.figures);
    Ok(RunFigures {
        run: run.into(),
        dir: dir.display().to_string(),
        max_abs_error_rad: std::array::from_fn(|j| {
            joint(j).map_or(f64::NAN, |f| f.max_abs_error_rad)
        }),
        mean_abs_error_rad: std::array::from_fn(|j| {
            joint(j).map_or(f64::NAN, |f| f.mean_abs_error_rad)
        }),
        saturated_samples: std::array::from_fn(|j| joint(j).map_or(0, |f| f.saturated_samples)),
    })
}

/// The counterfactual's table and plots, in its run directory.
fn write_counterfactual(r: &CounterfactualReport, dir: &Path) -> Result<(), ReplayError> {
    use std::fmt::Write as _;
    let mut table = Table::new(
        [Column::markdown("run"), Column::markdown("directory")]
            .into_iter()
            .chain((1..=JOINTS).map(|j| Column::markdown(format!("max \\|e{j}\\| (rad)")).right()))
            .chain([Column::markdown("saturated commands").right()])
            .collect(),
    );
    for f in &r.runs {
        table.row(
            [f.run.clone(), format!("`{}`", f.dir)]
                .into_iter()
                .chain(f.max_abs_error_rad.iter().map(|e| format!("{e:.4e}")))
                .chain([f.saturated_samples.iter().sum::<u64>().to_string()]),
        );
    }
    let mut md = format!("# Counterfactual under the recorded timing\n\nThe recording; the counterfactual session under the recording's timing faults; the same session without timing faults.\n\n{}", table.markdown());
    md.push_str("\nWhat the recorded timing faults cost the counterfactual (its max |e| with them less without):");
    for (j, c) in r.cost_of_timing_faults_rad.iter().enumerate() {
        let _ = write!(md, " joint {}: {c:+.3e} rad;", j + 1);
    }
    md.push('\n');
    if r.rate_mapped {
        md.push_str("\nThe recorded timing was mapped onto the counterfactual's rate by time.\n");
    }
    shared_types::files::write(&dir.join(COUNTERFACTUAL_MD), md).map_err(RunError::from)?;
    let traces: Vec<(String, crate::trace::Trace)> = r
        .runs
        .iter()
        .filter_map(|f| {
            crate::trace::Trace::read_run(Path::new(&f.dir), crate::plots::PLOT_ROWS)
                .ok()
                .map(|t| (f.run.clone(), t))
        })
        .collect();
    let refs: Vec<(&str, &crate::trace::Trace)> =
        traces.iter().map(|(n, t)| (n.as_str(), t)).collect();
    for j in 1..=JOINTS {
        let path = dir.join(format!("counterfactual_error_joint{j}.svg"));
        if let Err(e) = crate::plots::compare_joint_error(&refs, j, &path) {
            shared_types::errln!("replay: cannot draw {}: {e}", path.display());
        }
    }
    Ok(())
}

/// The table of a counterfactual (`counterfactual.md` in its run directory).
pub const COUNTERFACTUAL_MD: &str = "counterfactual.md";
/// Where a counterfactual's run without timing faults goes, inside its run directory.
pub const NO_TIMING_FAULTS_DIR: &str = "no_timing_faults";

/// Replays `recorded` into `out` and compares the two traces; with `counterfactual`, runs
/// that session instead under the recorded timing (mapped by time onto its rate), and beside
/// it the same session without timing faults. With `controllers_only`, the plant publishes
/// the recorded states instead of simulating, to the controllers of the recording (or of
/// `counterfactual`), and their commands are compared with the recorded ones.
pub fn replay(
    recorded: &Path,
    out: Option<PathBuf>,
    stop: &AtomicBool,
    counterfactual: Option<SessionConfig>,
    controllers_only: bool,
) -> Result<Replay, ReplayError> {
    let not = |why: String| ReplayError::NotReplayable {
        dir: recorded.to_path_buf(),
        why,
    };
    if let Some(o) = &out {
        crate::run::check_outside(recorded, o)?;
    }
    for file in [SESSION_FILE, TIMING_FILE, TRACE_FILE, PLANT_RESULT_FILE] {
        let missing = match file {
            // Or the parts of a split trace.
            TRACE_FILE => trace_files(recorded).is_empty(),
            _ => !recorded.join(file).is_file(),
        };
        if missing {
            return Err(not(format!(
                "it has no {file} (not a finished run directory of this version)"
            )));
        }
    }
    let cfg = SessionConfig::from_file(&recorded.join(SESSION_FILE)).map_err(|source| {
        ReplayError::Session {
            dir: recorded.to_path_buf(),
            source,
        }
    })?;
    let plant: PlantResult = read_result(&recorded.join(PLANT_RESULT_FILE))?;
    if plant.interrupted || plant.error.is_some() || plant.cycles_run != cfg.cycles() {
        return Err(not(format!(
            "the recorded run did not finish ({} of {} cycles{})",
            plant.cycles_run,
            cfg.cycles(),
            plant
                .error
                .as_deref()
                .map(|e| format!(": {e}"))
                .unwrap_or_default()
        )));
    }
    let timing_path = recorded.join(TIMING_FILE);
    let timing = read_timing_faults(&timing_path, cfg.cycles())?;
    let resumes = plant
        .events
        .iter()
        .filter(|e| e.kind == PlantEventKind::ResumeSent)
        .count();
    let rejoins = timing
        .faults()
        .iter()
        .filter(|(_, t)| (0..JOINTS).any(|j| t.rejoined(j)))
        .count();
    if resumes != rejoins {
        return Err(not(format!(
            "its {PLANT_RESULT_FILE} records {resumes} controller restart(s) but its {TIMING_FILE} {rejoins} (was it modified?)"
        )));
    }
    // What would fail only after the whole replay fails here, before anything runs.
    let max = cfg.supervisor.max_restarts as usize;
    for j in 0..JOINTS {
        let n = timing
            .faults()
            .iter()
            .filter(|(_, t)| t.rejoined(j))
            .count();
        if n > max {
            return Err(not(format!(
                "its {TIMING_FILE} records {n} restart(s) of joint {}'s controller, more than its supervisor.max_restarts = {max} allows (was it modified?)",
                j + 1
            )));
        }
    }
    if controllers_only && cfg.trace.every != 1 {
        return Err(not(format!(
            "--controllers-only plays every recorded state back, and its {TRACE_FILE} keeps every {}th sample only (trace.every)",
            cfg.trace.every
        )));
    }
    if controllers_only && cfg.trace.format_for(cfg.cycles()) == TraceFormat::Zstd {
        return Err(not(format!(
            "--controllers-only plays the recorded states back from a {TRACE_FILE}, and its trace is binary (trace.format)"
        )));
    }
    if controllers_only && cfg.trace.rotates() {
        return Err(not(
            "--controllers-only plays the recorded states back from one trace.csv, and its trace is split into parts (trace.rotate_mb, trace.rotate_s)".into(),
        ));
    }
    // Every row is checked; only a controllers-only replay, which plays the states back,
    // needs them all in memory.
    let keep = if controllers_only { usize::MAX } else { 2 };
    let trace = crate::trace::Trace::read_run(recorded, keep)
        .map_err(|e| not(format!("its {TRACE_FILE} cannot be read back: {e}")))?;
    if controllers_only {
        // The plant publishes these values: a NaN would reach the controllers as a state.
        for name in &trace.header {
            let column = trace.column(name).unwrap_or_default();
            if let Some(k) = column.iter().position(|v| !v.is_finite()) {
                return Err(not(format!(
                    "its {TRACE_FILE} has {} in column {name} at row {k}, which --controllers-only would publish as a state",
                    column[k]
                )));
            }
        }
    }
    let recorded_reference = |mut session: SessionConfig| {
        if session.trajectory.reference != ReferenceSource::Move {
            replay_reference(recorded, &cfg, &plant, &mut session).map_err(not)?;
        }
        Ok::<_, ReplayError>(session)
    };
    let session = match counterfactual.map(recorded_reference).transpose()? {
        // Controllers only: the recorded samples, to this session's controllers.
        Some(cf) if controllers_only => {
            if cf.rate_hz != cfg.rate_hz || cf.cycles() != cfg.cycles() {
                return Err(not(
                    "--controllers-only feeds the recorded samples cycle by cycle, so the rate and the duration must stay the recording's".into(),
                ));
            }
            cf
        }
        Some(cf) => return run_counterfactual(recorded, &cfg, &timing, cf, out, stop),
        None => recorded_reference(cfg.clone())?,
    };
    let replay_cfg = replay_config(&session, &timing);
    let outcome = run_session_replaying(
        &replay_cfg,
        out,
        false,
        stop,
        Replaying {
            timing: Some(&timing_path),
            playback_trace: controllers_only
                .then_some(recorded.join(TRACE_FILE))
                .as_deref(),
        },
    )?;
    let first_difference = compare_traces(
        &trace_files(recorded),
        &trace_files(&outcome.run_dir),
        cfg.rate_hz,
    )?;
    let (rows_compared, first_difference) = first_difference;
    let report = ReplayReport {
        recorded: recorded.display().to_string(),
        replayed: outcome.run_dir.display().to_string(),
        cycles: cfg.cycles(),
        rows_compared,
        imposed: Imposed::of(&timing),
        identical: first_difference.is_none(),
        first_difference,
        counterfactual: None,
    };
    shared_types::files::write_json(&outcome.run_dir.join(REPLAY_FILE), &report)
        .map_err(RunError::from)?;
    Ok(Replay { report, outcome })
}

/// A trace's rows, part after part (a split trace's parts each begin with the header, which
/// must be the first part's), each file read to its last whole row: a recording whose plant
/// was killed mid-row ends where its last whole row does, as every reader of a trace reads
/// it, so it differs by a missing row, not by a number cut short.
struct TraceRows {
    paths: Vec<PathBuf>,
    next: usize,
    current: Option<(PathBuf, PartRows)>,
    header: Option<csv::StringRecord>,
}

/// The rows of one part: a CSV's records, or a binary trace's rows written out as the CSV
/// writes each value (`Display`, shortest exact), so that both compare as text.
enum PartRows {
    Csv(csv::StringRecordsIntoIter<std::io::Take<std::fs::File>>),
    Zst(
        Box<ZstTraceReader<std::io::BufReader<std::fs::File>>>,
        Vec<f64>,
    ),
}

impl PartRows {
    fn next(&mut self, path: &Path) -> Result<Option<csv::StringRecord>, ReplayError> {
        match self {
            PartRows::Csv(rows) => rows
                .next()
                .transpose()
                .map_err(|source| ReplayError::Trace {
                    path: path.to_path_buf(),
                    source,
                }),
            PartRows::Zst(reader, values) => {
                let more = reader.next_row(values).map_err(|e| zst_error(path, e))?;
                Ok(more.then(|| values.iter().map(f64::to_string).collect()))
            }
        }
    }
}

/// A binary trace's error as the replay reports a trace's.
fn zst_error(path: &Path, e: ZstTraceError) -> ReplayError {
    ReplayError::Trace {
        path: path.to_path_buf(),
        source: csv::Error::from(std::io::Error::new(std::io::ErrorKind::InvalidData, e)),
    }
}

impl TraceRows {
    fn new(paths: &[PathBuf]) -> Self {
        Self {
            paths: paths.to_vec(),
            next: 0,
            current: None,
            header: None,
        }
    }

    /// Opens the next part, checking its header; false when there is none.
    fn open_next(&mut self) -> Result<bool, ReplayError> {
        let Some(p) = self.paths.get(self.next).cloned() else {
            return Ok(false);
        };
        self.next += 1;
        let err = |e: std::io::Error| ReplayError::Trace {
            path: p.clone(),
            source: csv::Error::from(e),
        };
        let mut file = std::fs::File::open(&p).map_err(err)?.take(u64::MAX);
        // A plant killed as it began the last part left it without its whole header: the
        // trace ends before it.
        let last = self.next == self.paths.len();
        if shared_types::run_dir::is_zst_trace(&p) {
            let reader = match ZstTraceReader::open(std::io::BufReader::new(file.into_inner())) {
                Err(ZstTraceError::NotATrace) if self.header.is_some() && last => return Ok(false),
                r => r.map_err(|e| zst_error(&p, e))?,
            };
            let h: csv::StringRecord = reader.names().iter().collect();
            self.check_header(h, &p)?;
            self.current = Some((p, PartRows::Zst(Box::new(reader), Vec::new())));
            return Ok(true);
        }
        if self.header.is_some()
            && last
            && !shared_types::trace::has_header_line(file.get_ref()).map_err(err)?
        {
            return Ok(false);
        }
        shared_types::trace::limit_to_whole_rows(&mut file).map_err(err)?;
        let mut reader = csv::Reader::from_reader(file);
        let h = reader
            .headers()
            .cloned()
            .map_err(|source| ReplayError::Trace {
                path: p.clone(),
                source,
            })?;
        self.check_header(h, &p)?;
        self.current = Some((p, PartRows::Csv(reader.into_records())));
        Ok(true)
    }

    /// A part's header `h`: the first part's, or the same again.
    fn check_header(&mut self, h: csv::StringRecord, p: &Path) -> Result<(), ReplayError> {
        match &self.header {
            None => self.header = Some(h),
            Some(first) if *first == h => {}
            Some(_) => {
                return Err(ReplayError::NotReplayable {
                    dir: p.parent().unwrap_or(p).to_path_buf(),
                    why: format!(
                        "{} has other columns than the trace's first part",
                        p.display()
                    ),
                })
            }
        }
        Ok(())
    }

    /// The header (of the first part); an error when the trace has no file.
    fn header(&mut self) -> Result<csv::StringRecord, ReplayError> {
        if self.header.is_none() && !self.open_next()? {
            return Err(ReplayError::Trace {
                path: PathBuf::from(TRACE_FILE),
                source: csv::Error::from(std::io::Error::new(
                    std::io::ErrorKind::NotFound,
                    "the run has no trace",
                )),
            });
        }
        Ok(self.header.clone().unwrap_or_default())
    }

    /// The next row, across parts.
    fn next_row(&mut self) -> Result<Option<csv::StringRecord>, ReplayError> {
        loop {
            if let Some((p, rows)) = &mut self.current {
                match rows.next(p)? {
                    Some(r) => return Ok(Some(r)),
                    None => self.current = None,
                }
            }
            if !self.open_next()? {
                return Ok(None);
            }
        }
    }
}

/// Rows compared and the first cell that differs (as text: the trace writes floats
/// shortest-exact, so equal text is equal bits), between the files of a recorded trace and
/// of its replay; the difference names the cycle of its row from the row's time at
/// `rate_hz` (a decimated trace's row k is not cycle k), or the row's number without one.
fn compare_traces(
    recorded: &[PathBuf],
    replayed: &[PathBuf],
    rate_hz: f64,
) -> Result<(u64, Option<Difference>), ReplayError> {
    let (mut a, mut b) = (TraceRows::new(recorded), TraceRows::new(replayed));
    let (ha, hb) = (a.header()?, b.header()?);
    if ha != hb {
        let first = recorded
            .first()
            .map_or(Path::new(TRACE_FILE), PathBuf::as_path);
        return Err(ReplayError::NotReplayable {
            dir: first.parent().unwrap_or(first).to_path_buf(),
            why: format!("its {TRACE_FILE} has other columns than this version writes"),
        });
    }
    let mut k = 0u64;
    loop {
        let (x, y) = (a.next_row()?, b.next_row()?);
        match (x, y) {
            (None, None) => return Ok((k, None)),
            (x, y) => {
                let empty = csv::StringRecord::new();
                let (x, y) = (
                    x.unwrap_or_else(|| empty.clone()),
                    y.unwrap_or_else(|| empty.clone()),
                );
                let time = ha
                    .iter()
                    .position(|h| h == shared_types::trace::TIME_COLUMN);
                let cycle = |r: &csv::StringRecord| {
                    time.and_then(|i| r.get(i))
                        .and_then(|t| t.parse::<f64>().ok())
                        .filter(|t| t.is_finite() && *t >= 0.0)
                        .map(|t| (t * rate_hz).round() as u64)
                };
                for (i, name) in ha.iter().enumerate() {
                    let (u, v) = (x.get(i).unwrap_or(""), y.get(i).unwrap_or(""));
                    if u != v {
                        return Ok((
                            k,
                            Some(Difference {
                                cycle: cycle(&x).or_else(|| cycle(&y)).unwrap_or(k),
                                joint: shared_types::trace::joint_of(name),
                                field: name.to_string(),
                                recorded: u.to_string(),
                                replayed: v.to_string(),
                            }),
                        ));
                    }
                }
            }
        }
        k += 1;
    }
}

/// A session that tracked an external reference (`session`, the recording's or a
/// counterfactual of it) replays the points the recording applied, from its references.csv:
/// the same points at the same cycles, so it needs the recording's rate.
fn replay_reference(
    recorded: &Path,
    cfg: &SessionConfig,
    plant: &PlantResult,
    session: &mut SessionConfig,
) -> Result<(), String> {
    let path = recorded.join(REFERENCES_FILE);
    if !path.is_file() {
        return Err(format!(
            "it tracked an external reference and has no {REFERENCES_FILE} of the points it applied"
        ));
    }
    if let Some(d) = plant.reference.filter(|r| r.rows_dropped > 0) {
        return Err(format!(
            "its {REFERENCES_FILE} lacks {} applied points (the plant's writer fell behind)",
            d.rows_dropped
        ));
    }
    if session.rate_hz != cfg.rate_hz {
        return Err(format!(
            "its reference points are by cycle at {} Hz, and the replay runs at {} Hz",
            cfg.rate_hz, session.rate_hz
        ));
    }
    session.trajectory.reference = ReferenceSource::File;
    session.trajectory.reference_file = Some(std::path::absolute(&path).unwrap_or(path));
    Ok(())
}

/// The counterfactual `cf` under `recorded`'s timing, and without it.
fn run_counterfactual(
    recorded: &Path,
    cfg: &SessionConfig,
    timing: &Timing,
    cf: SessionConfig,
    out: Option<PathBuf>,
    stop: &AtomicBool,
) -> Result<Replay, ReplayError> {
    let mapped = map_timing(timing, cfg, &cf);
    let file = tempfile::NamedTempFile::new().map_err(|e| {
        RunError::from(shared_types::files::WriteError::at(Path::new("timing.csv"))(e))
    })?;
    shared_types::timing::write_timing(file.path(), &mapped).map_err(RunError::from)?;
    let cf_cfg = replay_config(&cf, &mapped);
    let outcome = run_session_replaying(
        &cf_cfg,
        out,
        false,
        stop,
        Replaying {
            timing: Some(file.path()),
            playback_trace: None,
        },
    )?;
    let baseline_dir = outcome.run_dir.join(NO_TIMING_FAULTS_DIR);
    // No timing faults: no stalls, no kills (replay_config of an empty timing adds none).
    let baseline = replay_config(&cf, &Timing::nominal(cf.cycles()));
    run_session_replaying(
        &baseline,
        Some(baseline_dir.clone()),
        false,
        stop,
        Replaying::default(),
    )?;
    let runs = [
        figures("recording", recorded)?,
        figures("counterfactual", &outcome.run_dir)?,
        figures("no timing faults", &baseline_dir)?,
    ];
    let cost = std::array::from_fn(|j| runs[1].max_abs_error_rad[j] - runs[2].max_abs_error_rad[j]);
    let counterfactual = CounterfactualReport {
        runs,
        cost_of_timing_faults_rad: cost,
        rate_mapped: cf.rate_hz != cfg.rate_hz || cf.cycles() != cfg.cycles(),
    };
    write_counterfactual(&counterfactual, &outcome.run_dir)?;
    let report = ReplayReport {
        recorded: recorded.display().to_string(),
        replayed: outcome.run_dir.display().to_string(),
        cycles: cf.cycles(),
        rows_compared: 0,
        imposed: Imposed::of(&mapped),
        identical: false,
        first_difference: None,
        counterfactual: Some(counterfactual),
    };
    shared_types::files::write_json(&outcome.run_dir.join(REPLAY_FILE), &report)
        .map_err(RunError::from)?;
    Ok(Replay { report, outcome })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The mapping of one slot per cycle that `map_timing` keeps sparse.
    fn map_dense(timing: &[CycleTiming], ratio: f64, n: usize) -> Vec<CycleTiming> {
        let mut out: Vec<CycleTiming> = (0..n)
            .map(|k| {
                timing
                    .get((k as f64 * ratio).floor() as usize)
                    .map_or(CycleTiming::NOMINAL, |t| t.without_rejoins())
            })
            .collect();
        for (k, t) in timing.iter().enumerate() {
            let to_k = ((k as f64) / ratio).round() as usize;
            for j in (0..JOINTS).filter(|&j| t.rejoined(j)) {
                if let Some(c) = out.get_mut(to_k) {
                    c.set_rejoined(j);
                }
            }
        }
        out
    }

    #[test]
    fn timing_maps_onto_another_rate_as_one_slot_per_cycle_would() {
        let mut dense = vec![CycleTiming::NOMINAL; 1000];
        for k in [0, 1, 7, 300, 301, 302, 999] {
            dense[k] = CycleTiming::EMPTY;
            dense[k].set_computed(k % JOINTS);
        }
        dense[500].set_rejoined(1);
        dense[998].set_plant_late();
        let timing = Timing::from_cycles(&dense);
        let from = SessionConfig {
            rate_hz: 1000.0,
            duration_s: 1.0,
            ..SessionConfig::default()
        };
        for (rate_hz, duration_s) in [(1000.0, 1.0), (10_000.0, 1.0), (300.0, 1.0), (2000.0, 0.5)] {
            let to = SessionConfig {
                rate_hz,
                duration_s,
                ..SessionConfig::default()
            };
            let want = map_dense(&dense, from.rate_hz / rate_hz, to.cycles() as usize);
            assert_eq!(
                map_timing(&timing, &from, &to).to_cycles(),
                want,
                "onto {rate_hz} Hz for {duration_s} s"
            );
        }
    }

    #[test]
    fn the_first_differing_value_is_named() {
        let dir = tempfile::tempdir().expect("tempdir");
        let (a, b) = (dir.path().join("a.csv"), dir.path().join("b.csv"));
        std::fs::write(&a, "t_s,q1_rad,held2\n0,0.5,0\n0.001,0.25,1\n").expect("write");
        std::fs::write(&b, "t_s,q1_rad,held2\n0,0.5,0\n0.001,0.25,0\n").expect("write");
        let (rows, d) = compare_traces(std::slice::from_ref(&a), std::slice::from_ref(&b), 1000.0)
            .expect("compare");
        let d = d.expect("a difference");
        assert_eq!(
            (rows, d.cycle, d.joint, d.field.as_str()),
            (1, 1, Some(2), "held2")
        );
        assert_eq!(
            d.to_string(),
            "first difference at cycle 1, joint 2, field held2: recorded 1, replayed 0"
        );
        std::fs::write(&b, "t_s,q1_rad,held2\n0,0.5,0\n").expect("write");
        let d = compare_traces(std::slice::from_ref(&a), std::slice::from_ref(&b), 1000.0)
            .expect("compare")
            .1
            .expect("shorter");
        assert_eq!(
            (d.cycle, d.field.as_str(), d.replayed.as_str()),
            (1, "t_s", "")
        );
        assert_eq!(
            compare_traces(std::slice::from_ref(&a), std::slice::from_ref(&a), 1000.0)
                .expect("compare"),
            (2, None)
        );
    }

    #[test]
    fn a_recording_cut_mid_row_differs_by_the_missing_row() {
        let dir = tempfile::tempdir().expect("tempdir");
        let (a, b) = (dir.path().join("a.csv"), dir.path().join("b.csv"));
        let header = shared_types::trace::header().join(",");
        let row = vec!["0.5"; shared_types::trace::header().len()].join(",");
        std::fs::write(&a, format!("{header}\n{row}\n{row}\n0.")).expect("write");
        std::fs::write(&b, format!("{header}\n{row}\n{row}\n{row}\n")).expect("write");
        let (rows, d) = compare_traces(std::slice::from_ref(&a), std::slice::from_ref(&b), 1000.0)
            .expect("compare");
        let d = d.expect("the missing row");
        assert_eq!(
            (
                rows,
                d.cycle,
                d.field.as_str(),
                d.recorded.as_str(),
                d.replayed.as_str()
            ),
            // The cycle is the replayed row's time, 0.5 s, at 1 kHz.
            (2, 500, "t_s", "", "0.5")
        );
    }
}
