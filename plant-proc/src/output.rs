//! What the plant leaves in the run directory once the loop has ended: its result (figures,
//! counters, latency percentiles, what the OS granted), the per-sample trace (CSV or binary),
//! and its histograms for the supervisor to merge and report.

use crate::run_loop::LoopReport;
use crate::session::{PlantSession, TraceRow};
use crate::timing_log::TimedCycle;
use crate::trace_rows::TraceReader;
use shared_types::config::{TraceConfig, TraceFormat};
use shared_types::files::{self, WriteError};
use shared_types::latency::{self, LatencySummary};
use shared_types::messages::ReferencePoint;
use shared_types::os::Grants;
use shared_types::reference::ReferenceCsv;
use shared_types::run_dir::{
    trace_file_name, trace_part_name, JointResult, PlantResult, PLANT_RESULT_FILE, REFERENCES_FILE,
    ROUND_TRIP_HIST, TIMING_FILE, TRACE_FILE, TRACE_PART_NAME, WAKE_JITTER_HIST,
};
use shared_types::timing::TimingCsv;
use shared_types::trace::{self, TraceJoint, TraceRecord};
use shared_types::trace_zst::{self, ZstTraceWriter};
use shared_types::NominalModel;
use shared_types::JOINTS;
use std::cell::{Cell, RefCell};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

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
        first_exchange_ns: report.map_or(0, |r| r.first_exchange_ns),
        trace_rows_dropped: session.trace_rows_dropped(),
        timing_faults_dropped: session.timing_faults_dropped(),
        reference: session.reference_figures(),
        trace_writer_cpu_s: 0.0,
        max_rss_kib: shared_types::os::max_rss_kib(),
    }
}

/// Seconds of rows the trace's ring holds between the loop and the writer, at the least
/// [`TRACE_RING_MIN_ROWS`]: how long the writer may fall behind before a real-time row is
/// dropped (a lockstep loop waits instead).
pub const TRACE_RING_S: f64 = 4.0;
/// The fewest rows in the ring (25 MB of rows): a lockstep session of up to this many
/// cycles never waits on the writer.
pub const TRACE_RING_MIN_ROWS: usize = 1 << 16;

/// The ring's rows at `rate_hz`.
pub fn trace_ring_rows(rate_hz: f64) -> usize {
    TRACE_RING_MIN_ROWS.max((TRACE_RING_S * rate_hz) as usize)
}

/// How often the trace writer appends the rows recorded since its last pass: what a plant
/// that dies loses at most of its trace.
pub const TRACE_FLUSH_PERIOD: std::time::Duration = std::time::Duration::from_millis(100);

/// The trace's row of one recorded sample.
fn trace_record(nominal: &NominalModel, r: &TraceRow) -> TraceRecord {
    let s = &r.sample;
    let c = &r.command;
    TraceRecord {
        t_s: s.t_s,
        joints: std::array::from_fn(|j| TraceJoint {
            q_rad: s.q_rad[j],
            qd_rad_s: s.qd_rad_s[j],
            q_desired_rad: r.q_desired_rad[j],
            e_rad: r.q_desired_rad[j] - s.q_rad[j],
            ia_a: s.ia_a[j],
            v_v: c.voltage_v[j],
            f_v: nominal.measured_uncertainty(c.voltage_v[j], s.ia_a[j], s.qd_rad_s[j]),
            f_hat_v: c.f_hat_v[j],
            saturated: u8::from(c.saturated[j]),
            held: u8::from(c.held[j]),
            adaptive_parameters_v: c.adaptive_parameters[j],
        }),
    }
}

/// Writes the trace while the session runs: one [`TraceRecord`] per sample k = 0..N with t
/// and, per joint, q, qd, q_d, e, Ia, v, F, F^, saturated, held (the command missed its
/// deadline and the last one was held) and the nine NAFC adaptive parameters p^, every
/// number in its shortest exact form, so that runs compare bit for bit. A thread appends the
/// rows the loop has published every [`TRACE_FLUSH_PERIOD`], in whole rows, so a plant that
/// dies leaves its trace up to then; the loop itself does no I/O.
pub struct TraceWriter {
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<Result<Written, WriteError>>,
}

impl TraceWriter {
    /// Creates `TRACE_FILE` (or, with `trace.rotate_mb` or `trace.rotate_s`, the first part
    /// of a split trace), `TIMING_FILE` and, with an external reference, `REFERENCES_FILE` in
    /// `dir` with their headers and starts the thread that writes the session's rows, timing
    /// faults and applied reference points to them; `core` is the loop's, which
    /// the thread keeps off (it runs at the lowest priority). With `yields`, a session with
    /// remote joints, it gives its core up every [`YIELD_EVERY_ROWS`] rows to the link's
    /// threads.
    pub fn start(
        session: &PlantSession,
        cfg: &TraceConfig,
        dir: &Path,
        core: Option<usize>,
        yields: bool,
    ) -> Result<Self, WriteError> {
        let timing_path = dir.join(TIMING_FILE);
        let mut timing = std::fs::File::create(&timing_path)
            .map_err(csv::Error::from)
            .and_then(TimingCsv::new)
            .and_then(|mut t| t.flush().map(|_| t))
            .map_err(|e| WriteError::at(&timing_path)(e.into()))?;
        let mut faults = session.timing_reader();
        let mut references = match session.reference_reader() {
            Some(reader) => {
                let path = dir.join(REFERENCES_FILE);
                let csv = std::fs::File::create(&path)
                    .map_err(csv::Error::from)
                    .and_then(ReferenceCsv::new)
                    .and_then(|mut r| r.flush().map(|_| r))
                    .map_err(|e| WriteError::at(&path)(e.into()))?;
                Some(AppliedReference { csv, reader })
            }
            None => None,
        };
        let format = cfg.format_for(session.cycles());
        let mut name = [0u8; TRACE_PART_NAME.len()];
        let path = &if cfg.rotates() {
            dir.join(trace_part_name(0, format, &mut name))
        } else {
            dir.join(trace_file_name(format))
        };
        let err = WriteError::at(path);
        let header = match format {
            TraceFormat::Zstd => trace_zst::file_header(&trace::header()),
            _ => {
                let mut line = trace::header().join(",").into_bytes();
                line.push(b'\n');
                line
            }
        };
        let rows = match format {
            TraceFormat::Zstd => Some(ZstTraceWriter::new(trace::COLUMNS).map_err(&err)?),
            _ => None,
        };
        let mut file = std::fs::File::create(path).map_err(&err)?;
        file.write_all(&header).map_err(&err)?;
        let rotation = cfg.rotates().then(|| Rotation {
            limit_bytes: if cfg.rotate_mb > 0.0 {
                (cfg.rotate_mb * 1e6) as u64
            } else {
                u64::MAX
            },
            period_s: cfg.rotate_s,
            format,
            part: 0,
            part_t0_s: 0.0,
            // Room for every part's name, so that naming one allocates nothing.
            path: {
                let mut p = PathBuf::with_capacity(path.as_os_str().len() + 64);
                p.push(path);
                p
            },
        });
        let mut reader = session.trace_reader();
        let nominal = session.nominal;
        let stop = Arc::new(AtomicBool::new(false));
        let dir = dir.to_path_buf();
        // The thread says when it is set up, so that whatever its start allocates is done
        // before the loop's allocations are counted.
        let (ready_tx, ready_rx) = std::sync::mpsc::sync_channel(1);
        let thread = {
            let stop = Arc::clone(&stop);
            std::thread::Builder::new()
                .name("trace-writer".into())
                .spawn(move || {
                    let _off = shared_types::os::background_thread(core);
                    let mut out = Sinks::new(file, header, rows, rotation, &mut timing);
                    let _ = ready_tx.send(());
                    let rings = Rings {
                        rows: &mut reader,
                        faults: &mut faults,
                        references: references.as_mut(),
                    };
                    append_rows(&mut out, rings, &nominal, &stop, yields)
                        .map(|rows| Written {
                            rows,
                            cpu_s: shared_types::os::thread_cpu_time_s(),
                        })
                        .map_err(|(file, e)| WriteError::at(&dir.join(file))(e))
                })
                .map_err(&err)?
        };
        let _ = ready_rx.recv();
        Ok(Self { stop, thread })
    }

    /// Writes the rows still unwritten (call it once the loop has ended) and says what it
    /// wrote and at what cost.
    pub fn finish(self) -> Result<Written, WriteError> {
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

/// What the writer thread did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Written {
    /// Trace rows written.
    pub rows: usize,
    /// The thread's CPU time (s).
    pub cpu_s: f64,
}

/// Rows the writer formats between two yields of its core (about 50 us of work), where it
/// yields. Beside a busy loop every yield hands the core to the loop for its whole slice:
/// a writer that yielded every 8 rows got 3 % of its core and wrote a 5 s session's trace
/// 4.7 s after the session ended, so it yields only for a link's threads.
const YIELD_EVERY_ROWS: usize = 8;
/// Bytes of rows the writer collects before it writes them out.
const TRACE_CHUNK_BYTES: usize = 64 * 1024;
/// The csv writer's own buffer: more than the longest row (58 numbers of at most 327
/// characters each, the longest `Display` of an f64, with their commas).
const CSV_BUFFER_BYTES: usize = 32 * 1024;

/// The file end of the csv writer: it writes out only whole rows (up to the last newline)
/// once it holds a chunk, and everything on `flush`, which the writer calls at the end of
/// each pass, when every row is whole. Its buffer never grows, so writing allocates nothing.
/// The file is shared with [`Sinks`], which moves it on to the next part of a split trace,
/// and so is the count of the bytes the part has taken.
struct WholeRows {
    file: Rc<RefCell<std::fs::File>>,
    bytes: Rc<Cell<u64>>,
    pending: Vec<u8>,
}

impl std::io::Write for WholeRows {
    fn write(&mut self, bytes: &[u8]) -> std::io::Result<usize> {
        self.bytes.set(self.bytes.get() + bytes.len() as u64);
        self.pending.extend_from_slice(bytes);
        if self.pending.len() >= TRACE_CHUNK_BYTES {
            if let Some(last) = self.pending.iter().rposition(|b| *b == b'\n') {
                self.file.borrow_mut().write_all(&self.pending[..=last])?;
                self.pending.copy_within(last + 1.., 0);
                self.pending.truncate(self.pending.len() - (last + 1));
            }
        }
        Ok(bytes.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.file.borrow_mut().write_all(&self.pending)?;
        self.pending.clear();
        Ok(())
    }
}

/// The file a binary trace's blocks go to: the current part, counting its bytes.
struct PartFile<'a> {
    file: &'a Rc<RefCell<std::fs::File>>,
    bytes: &'a Rc<Cell<u64>>,
}

impl std::io::Write for PartFile<'_> {
    fn write(&mut self, bytes: &[u8]) -> std::io::Result<usize> {
        let n = self.file.borrow_mut().write(bytes)?;
        self.bytes.set(self.bytes.get() + n as u64);
        Ok(n)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// The rows at which a binary trace's block ends at a writer's pass: shorter blocks compress
/// worse (10 s real-time sessions at 1 kHz with `--repeat`: 287 bytes a row with a block per
/// 100 ms pass, 100 rows; 274 with blocks of 1,024 rows).
const ZST_PASS_ROWS: usize = 1024;

/// The longest a binary trace's rows wait for their block: what a plant that dies loses of a
/// binary trace at most (a CSV's rows go out at every pass).
const ZST_BLOCK_AGE: std::time::Duration = std::time::Duration::from_secs(1);

/// Where a split trace's next part begins.
struct Rotation {
    /// Bytes a part may take before the next begins (`u64::MAX`: no limit).
    limit_bytes: u64,
    /// Seconds of the session a part may span before the next begins (0: no limit).
    period_s: f64,
    /// The trace's format, which names the parts.
    format: TraceFormat,
    /// The current part.
    part: u32,
    /// The session time its first row has (s).
    part_t0_s: f64,
    /// Its path, made with room for every part's name.
    path: PathBuf,
}

/// The last part a split trace may have ([`trace_part_name`]'s five digits); it then grows.
const LAST_TRACE_PART: u32 = 99_999;

/// Where the writer thread writes: the trace (its current part) and the timing faults.
struct Sinks<'a> {
    csv: csv::Writer<WholeRows>,
    /// A binary trace's blocks (the csv writer then stays unused).
    zst: Option<ZstTraceWriter>,
    /// When the writer first saw the binary trace's unwritten rows.
    zst_since: Option<Instant>,
    file: Rc<RefCell<std::fs::File>>,
    bytes: Rc<Cell<u64>>,
    header: Vec<u8>,
    rotation: Option<Rotation>,
    timing: &'a mut TimingCsv<std::fs::File>,
}

impl<'a> Sinks<'a> {
    /// Sinks writing the trace to `file`, which holds `header` already: as CSV, or with
    /// `zst` as a binary trace.
    fn new(
        file: std::fs::File,
        header: Vec<u8>,
        zst: Option<ZstTraceWriter>,
        rotation: Option<Rotation>,
        timing: &'a mut TimingCsv<std::fs::File>,
    ) -> Self {
        let file = Rc::new(RefCell::new(file));
        let bytes = Rc::new(Cell::new(header.len() as u64));
        let csv = csv::WriterBuilder::new()
            .has_headers(false)
            .buffer_capacity(CSV_BUFFER_BYTES)
            .from_writer(WholeRows {
                file: Rc::clone(&file),
                bytes: Rc::clone(&bytes),
                pending: Vec::with_capacity(TRACE_CHUNK_BYTES + CSV_BUFFER_BYTES),
            });
        Self {
            csv,
            zst,
            zst_since: None,
            file,
            bytes,
            header,
            rotation,
            timing,
        }
    }

    /// Appends one row.
    fn row(&mut self, record: &TraceRecord) -> std::io::Result<()> {
        match &mut self.zst {
            Some(z) => {
                let mut sink = PartFile {
                    file: &self.file,
                    bytes: &self.bytes,
                };
                z.push(&record.values(), &mut sink).map(|_| ())
            }
            None => Ok(self.csv.serialize(record)?),
        }
    }

    /// The end of a writer's pass: a CSV's rows go out; a binary trace's block ends once it
    /// holds [`ZST_PASS_ROWS`] rows, once its first row waited [`ZST_BLOCK_AGE`], or at the
    /// `last` pass.
    fn end_pass(&mut self, last: bool) -> std::io::Result<()> {
        let Some(z) = &self.zst else {
            return self.csv.flush();
        };
        if z.pending_rows() == 0 {
            self.zst_since = None;
            return Ok(());
        }
        let since = *self.zst_since.get_or_insert_with(Instant::now);
        if last || z.pending_rows() >= ZST_PASS_ROWS || since.elapsed() >= ZST_BLOCK_AGE {
            self.zst_since = None;
            self.flush()?;
        }
        Ok(())
    }

    /// Writes out every row so far (a binary trace's as a block).
    fn flush(&mut self) -> std::io::Result<()> {
        match &mut self.zst {
            Some(z) => {
                let mut sink = PartFile {
                    file: &self.file,
                    bytes: &self.bytes,
                };
                z.flush(&mut sink).map(|_| ())
            }
            None => self.csv.flush(),
        }
    }

    /// Before the row of session time `t_s`: a split trace whose part is full (or spans its
    /// seconds) goes on in the next part, each beginning with the header. Allocates nothing.
    fn before_row(&mut self, t_s: f64) -> std::io::Result<()> {
        let Some(r) = &self.rotation else {
            return Ok(());
        };
        let full = self.bytes.get() >= r.limit_bytes;
        let spans = r.period_s > 0.0 && t_s >= r.part_t0_s + r.period_s;
        if !(full || spans) || r.part >= LAST_TRACE_PART {
            return Ok(());
        }
        // Every row so far into the part that ends (the last part is synced at the end; the
        // page cache keeps the others through the plant's death, and a sync per part would
        // stall the writer).
        self.flush()?;
        let Some(r) = &mut self.rotation else {
            return Ok(());
        };
        let mut file = self.file.borrow_mut();
        r.part += 1;
        // Parts of whole periods from t = 0, whatever rows the trace keeps.
        if r.period_s > 0.0 {
            while r.part_t0_s + r.period_s <= t_s {
                r.part_t0_s += r.period_s;
            }
        }
        let mut name = [0u8; TRACE_PART_NAME.len()];
        r.path
            .set_file_name(trace_part_name(r.part, r.format, &mut name));
        let mut next = std::fs::File::create(&r.path)?;
        next.write_all(&self.header)?;
        *file = next;
        self.bytes.set(self.header.len() as u64);
        Ok(())
    }
}

/// An external reference's applied points on their way to `REFERENCES_FILE`.
struct AppliedReference {
    csv: ReferenceCsv<std::fs::File>,
    reader: TraceReader<ReferencePoint>,
}

/// What the loop hands the writer: its rows, its timing faults, its applied reference points.
struct Rings<'a> {
    rows: &'a mut TraceReader,
    faults: &'a mut TraceReader<TimedCycle>,
    references: Option<&'a mut AppliedReference>,
}

/// Writes rows, timing faults and reference points as the loop publishes them, until `stop`
/// and every ring is empty; the rows written, or the file that failed and why.
fn append_rows(
    out: &mut Sinks,
    rings: Rings,
    nominal: &NominalModel,
    stop: &AtomicBool,
    yields: bool,
) -> Result<usize, (&'static str, std::io::Error)> {
    let trace_name = if out.rotation.is_some() {
        "trace-NNNNN.csv (a part of the trace)"
    } else {
        TRACE_FILE
    };
    let trace_err = |e: std::io::Error| (trace_name, e);
    let timing_err = |e: csv::Error| (TIMING_FILE, std::io::Error::from(e));
    let reference_err = |e: csv::Error| (REFERENCES_FILE, std::io::Error::from(e));
    let Rings {
        rows: reader,
        faults,
        mut references,
    } = rings;
    let mut written = 0;
    loop {
        // Read the stop flag before the rows: once it is set, every row is published.
        let last = stop.load(Ordering::Acquire);
        let mut i = 0;
        written += reader
            .take(|r| {
                out.before_row(r.sample.t_s)?;
                out.row(&trace_record(nominal, r))?;
                i += 1;
                if yields && i % YIELD_EVERY_ROWS == 0 {
                    // This kernel preempts nothing in the middle of a burst (PREEMPT_NONE), and
                    // EEVDF picks even an idle-policy thread while a woken one has no lag left:
                    // a whole pass (100 rows at 1 kHz, 1 ms of formatting) then kept a remote
                    // joint's link threads waiting for 1 ms, one missed deadline per pass. Short
                    // bursts that yield let them in within tens of microseconds.
                    std::thread::yield_now();
                }
                Ok::<(), std::io::Error>(())
            })
            .map_err(trace_err)?;
        out.end_pass(last).map_err(trace_err)?;
        let timing = &mut *out.timing;
        faults
            .take(|f| timing.write(f.cycle, f.timing))
            .map_err(timing_err)?;
        timing.flush().map_err(timing_err)?;
        if let Some(r) = references.as_deref_mut() {
            let csv = &mut r.csv;
            r.reader.take(|p| csv.write(p)).map_err(reference_err)?;
            csv.flush().map_err(reference_err)?;
        }
        if last {
            // The writer flushed its sinks above; the rows reach the disk here.
            out.file.borrow().sync_data().map_err(trace_err)?;
            let timing = &*out.timing;
            timing.get_ref().sync_data().map_err(|e| (TIMING_FILE, e))?;
            if let Some(r) = &references {
                r.csv
                    .get_ref()
                    .sync_data()
                    .map_err(|e| (REFERENCES_FILE, e))?;
            }
            return Ok(written);
        }
        // A ring more than half full is taken again at once: the loop may be waiting on it.
        let references_filling = references.as_ref().is_some_and(|r| r.reader.filling());
        if !reader.filling() && !faults.filling() && !references_filling {
            std::thread::sleep(TRACE_FLUSH_PERIOD);
        }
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
    files::write_json(&dir.join(PLANT_RESULT_FILE), result)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::session::{AppliedCommand, Sample};

    /// The row as the plant formatted it by hand before the csv crate: the columns must not
    /// change (lockstep traces are compared bit for bit across versions).
    fn hand_formatted(nominal: &NominalModel, r: &TraceRow) -> String {
        let s = &r.sample;
        let mut out = format!("{}", s.t_s);
        for j in 0..JOINTS {
            let v = r.command.voltage_v[j];
            let f = nominal.measured_uncertainty(v, s.ia_a[j], s.qd_rad_s[j]);
            out += &format!(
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
                out += &format!(",{p}");
            }
        }
        out + "\n"
    }

    #[test]
    fn csv_rows_are_the_hand_formatted_rows() {
        let nominal = NominalModel::new(&shared_types::PAPER_MOTOR, 0.8);
        let mut command = AppliedCommand {
            voltage_v: [40.0, -1e-7, 3.25],
            f_hat_v: [f64::NAN, 0.1 + 0.2, -0.0],
            saturated: [true, false, false],
            held: [false, true, false],
            ..Default::default()
        };
        command.adaptive_parameters[1][4] = 1e300;
        command.adaptive_parameters[2][8] = -5e-324;
        let row = TraceRow {
            sample: Sample {
                cycle: 1,
                t_s: 0.0001,
                q_rad: [0.0, 1.2345678901234567, -2.0],
                qd_rad_s: [1e-12, f64::INFINITY, 7.0],
                ia_a: [0.5, -0.25, 123456789.0],
            },
            q_desired_rad: [0.1, 0.2, 0.3],
            command,
        };
        let mut csv = trace::writer(Vec::new());
        csv.serialize(trace_record(&nominal, &row)).expect("row");
        let text = String::from_utf8(csv.into_inner().expect("flush")).expect("utf-8");
        assert_eq!(text, hand_formatted(&nominal, &row));
    }
}
