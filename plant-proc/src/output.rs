//! What the plant leaves in the run directory once the loop has ended: its result (figures,
//! counters, latency percentiles, what the OS granted), the per-sample trace as CSV, and its
//! histograms for the supervisor to merge and report.

use crate::run_loop::LoopReport;
use crate::session::{PlantSession, TraceRow};
use crate::trace_rows::TraceReader;
use shared_types::files::{self, WriteError};
use shared_types::latency::{self, LatencySummary};
use shared_types::messages::ADAPTIVE_PARAMETERS;
use shared_types::os::Grants;
use shared_types::run_dir::{
    JointResult, PlantResult, PLANT_RESULT_FILE, ROUND_TRIP_HIST, TIMING_FILE, TRACE_FILE,
    WAKE_JITTER_HIST,
};
use shared_types::NominalModel;
use shared_types::JOINTS;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// The plant's result of a loop that ran (fully, partly, or until it failed).
pub fn plant_result(
    session: &PlantSession,
    report: Option<&LoopReport>,
    error: Option<String>,
    grants: Grants,
) -> PlantResult {
    let figures = session.figures();
    let misses = report.map(|r| r.joint_misses).unwrap_or([0; JOINTS]);
    PlantResult {
        cycles: session.cycles(),
        cycles_run: session.cycle(),
        interrupted: report.is_some_and(|r| r.interrupted),
        error,
        deadline_misses: report.map_or(0, |r| r.deadline_misses),
        rejected_commands: report.map_or(0, |r| r.rejected_commands),
        refused_commands: report.map_or(0, |r| r.refused_commands),
        refused_handshakes: report.map_or(0, |r| r.refused_handshakes),
        spurious_wakeups: report.map_or(0, |r| r.spurious_wakeups),
        slipped_periods: report.map_or(0, |r| r.slipped_periods),
        events_dropped: report.map_or(0, |r| r.events_dropped),
        late_commands: report.map_or(0, |r| r.late_commands),
        clamped_commands: report.map_or(0, |r| r.clamped_commands),
        skipped_samples: report.map_or(0, |r| r.skipped_samples),
        wall_s: report.map_or(0.0, |r| r.wall_s),
        joints: (0..JOINTS)
            .map(|j| JointResult {
                joint: j + 1,
                figures: figures[j],
                deadline_misses: misses[j],
            })
            .collect(),
        round_trip: report
            .map(|r| LatencySummary::of(&r.round_trip))
            .unwrap_or_default(),
        wake_jitter: report
            .map(|r| LatencySummary::of(&r.wake_lateness))
            .unwrap_or_default(),
        controller_compute_reported: report
            .map(|r| LatencySummary::of(&r.controller_compute))
            .unwrap_or_default(),
        grants,
        events: report.map(|r| r.events.clone()).unwrap_or_default(),
        cpu_s: shared_types::os::cpu_time_s(),
        loop_allocations: report.map_or(0, |r| r.loop_allocations),
        iceoryx2_loans: report.map_or(0, |r| r.iceoryx2_loans),
        cycle0_ns: report.map_or(0, |r| r.cycle0_ns),
    }
}

/// How often the trace writer appends the rows recorded since its last pass: what a plant
/// that dies loses at most of its trace.
pub const TRACE_FLUSH_PERIOD: std::time::Duration = std::time::Duration::from_millis(100);

/// The trace's header row.
fn trace_header() -> String {
    let mut h = String::from("t_s");
    for j in 1..=JOINTS {
        let _ = write!(
            h,
            ",q{j}_rad,qd{j}_rad_s,q{j}_desired_rad,e{j}_rad,ia{j}_a,v{j}_v,f{j}_v,f_hat{j}_v,saturated{j},held{j}"
        );
        for l in 1..=ADAPTIVE_PARAMETERS {
            let _ = write!(h, ",p{j}_{l}_v");
        }
    }
    h.push('\n');
    h
}

/// Appends one trace row to `out`.
fn trace_row(out: &mut String, nominal: &NominalModel, r: &TraceRow) {
    let s = &r.sample;
    let _ = write!(out, "{}", s.t_s);
    for j in 0..JOINTS {
        let v = r.command.voltage_v[j];
        let f = nominal.measured_uncertainty(v, s.ia_a[j], s.qd_rad_s[j]);
        let _ = write!(
            out,
            ",{},{},{},{},{},{},{},{},{},{}",
            s.q_rad[j],
            s.qd_rad_s[j],
            r.q_desired_rad[j],
            r.q_desired_rad[j] - s.q_rad[j],
            s.ia_a[j],
            v,
            f,
            r.command.f_hat_v[j],
            r.command.saturated[j] as u8,
            r.command.held[j] as u8
        );
        for p in &r.command.adaptive_parameters[j] {
            let _ = write!(out, ",{p}");
        }
    }
    out.push('\n');
}

/// Writes the trace while the session runs: one row per sample k = 0..N with t and, per
/// joint, q, qd, q_d, e, Ia, v, F, F^, saturated, held (the command missed its deadline and
/// the last one was held) and the nine NAFC adaptive parameters p^, every number in its
/// shortest exact form, so that runs compare bit for bit. A thread appends the rows the loop
/// has published every [`TRACE_FLUSH_PERIOD`], whole rows in one write each time, so a plant
/// that dies leaves its trace up to then; the loop itself does no I/O.
pub struct TraceWriter {
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<Result<usize, WriteError>>,
}

impl TraceWriter {
    /// Creates `path` with the header and starts the thread; `core` is the loop's, which
    /// the thread keeps off (it runs at the lowest priority).
    pub fn start(
        session: &PlantSession,
        path: &Path,
        core: Option<usize>,
    ) -> Result<Self, WriteError> {
        let err = WriteError::at(path);
        let mut file = std::fs::File::create(path).map_err(&err)?;
        file.write_all(trace_header().as_bytes()).map_err(&err)?;
        let reader = session.trace_reader();
        let nominal = session.nominal;
        let stop = Arc::new(AtomicBool::new(false));
        let path = path.to_path_buf();
        let text = String::with_capacity(TRACE_CHUNK_BYTES + TRACE_ROW_MAX_BYTES);
        // The thread says when it is set up, so that whatever its start allocates is done
        // before the loop's allocations are counted.
        let (ready_tx, ready_rx) = std::sync::mpsc::sync_channel(1);
        let thread = {
            let stop = Arc::clone(&stop);
            std::thread::Builder::new()
                .name("trace-writer".into())
                .spawn(move || {
                    let _off = shared_types::os::background_thread(core);
                    let _ = ready_tx.send(());
                    append_rows(&mut file, &reader, &nominal, &stop, text)
                        .map_err(WriteError::at(&path))
                })
                .map_err(&err)?
        };
        let _ = ready_rx.recv();
        Ok(Self { stop, thread })
    }

    /// Writes the rows still unwritten (call it once the loop has ended) and gives the
    /// number of rows in the file.
    pub fn finish(self) -> Result<usize, WriteError> {
        self.stop.store(true, Ordering::Release);
        match self.thread.join() {
            Ok(r) => r,
            Err(_) => Err(WriteError {
                path: PathBuf::from(TRACE_FILE),
                source: std::io::Error::other("the trace writer panicked"),
            }),
        }
    }
}

/// Bytes of rows the writer formats before it writes them out; with room for one more row
/// (at most 58 numbers of 24 characters and their commas) its buffer never grows, so the
/// writer allocates nothing while the loop runs (the process's allocation count covers
/// every thread).
const TRACE_CHUNK_BYTES: usize = 64 * 1024;
const TRACE_ROW_MAX_BYTES: usize = 2048;

fn append_rows(
    file: &mut std::fs::File,
    reader: &TraceReader,
    nominal: &NominalModel,
    stop: &AtomicBool,
    mut text: String,
) -> std::io::Result<usize> {
    let mut written = 0;
    loop {
        // Read the stop flag before the rows: once it is set, every row is published.
        let last = stop.load(Ordering::Acquire);
        let rows = reader.rows();
        for r in &rows[written..] {
            trace_row(&mut text, nominal, r);
            if text.len() >= TRACE_CHUNK_BYTES {
                file.write_all(text.as_bytes())?;
                text.clear();
            }
        }
        file.write_all(text.as_bytes())?;
        text.clear();
        written = rows.len();
        if last {
            file.sync_data()?;
            return Ok(written);
        }
        std::thread::sleep(TRACE_FLUSH_PERIOD);
    }
}

/// Writes result and histograms into `dir` (the trace is [`TraceWriter`]'s).
pub fn write_run(
    dir: &Path,
    report: Option<&LoopReport>,
    result: &PlantResult,
) -> Result<(), WriteError> {
    std::fs::create_dir_all(dir).map_err(WriteError::at(dir))?;
    // Empty when the loop never ran: every run directory holds both.
    let empty = latency::new_histogram();
    let (round_trip, wake_lateness) =
        report.map_or((&empty, &empty), |r| (&r.round_trip, &r.wake_lateness));
    files::write(&dir.join(ROUND_TRIP_HIST), latency::serialize(round_trip))?;
    files::write(
        &dir.join(WAKE_JITTER_HIST),
        latency::serialize(wake_lateness),
    )?;
    if let Some(r) = report {
        let ran = (r.cycles_run as usize).min(r.timing.len());
        shared_types::timing::write_timing(&dir.join(TIMING_FILE), &r.timing[..ran])?;
    }
    files::write_json(&dir.join(PLANT_RESULT_FILE), result)
}
