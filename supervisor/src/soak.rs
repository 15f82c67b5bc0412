//! `supervisor bench --soak SECONDS`: one default real-time session for that long, watched from
//! beside it as a soak test is: the round trip's maximum and p99.9 per minute (the OSADL latency
//! farm's plot), the deadlines missed per minute, the plant's and the controllers' resident
//! memory over time, and the trace bytes written per hour.

use crate::run::{io_err, run_session, RunError};
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};
use shared_types::config::{Mode, MAX_TRACE_EVERY};
use shared_types::latency::new_histogram;
use shared_types::run_dir::trace_files;
use shared_types::services::{self, Role, ServiceNames};
use shared_types::SessionConfig;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

/// The soak's files in its directory.
pub const SOAK_FILE: &str = "soak.json";
/// The soak's report.
pub const SOAK_REPORT_FILE: &str = "soak.md";

/// The time one row of the latency-over-time plot and table covers (s of the session).
pub const WINDOW_S: f64 = 60.0;
/// How often the memory and the trace's size are looked at (s of wall time).
pub const MEMORY_EVERY: Duration = Duration::from_secs(5);
/// Bytes a trace row takes on disk, measured: 1,162,182,383 for 1,100,001 rows at 10 kHz. A
/// soak that would not fit on its disk is refused before it starts.
pub const TRACE_ROW_BYTES: u64 = 1_057;

/// What to soak.
#[derive(Debug, Clone)]
pub struct SoakPlan {
    /// Simulated seconds of the session.
    pub duration_s: f64,
    /// Its rate (Hz).
    pub rate_hz: f64,
    /// `trace.every` of the session.
    pub trace_every: u64,
    /// Where the session and the soak's files go.
    pub dir: PathBuf,
}

/// One window of the session ([`WINDOW_S`]).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SoakWindow {
    /// Index of the window from the start (minute, with the default window).
    pub window: u64,
    /// Samples the observer saw in it (it reads the plant's sample stream, and may miss some).
    pub samples_seen: u64,
    /// Round trip of the seen samples: median, p99.9 and maximum (ns).
    pub round_trip_p50_ns: u64,
    /// See `round_trip_p50_ns`.
    pub round_trip_p99_9_ns: u64,
    /// See `round_trip_p50_ns`.
    pub round_trip_max_ns: u64,
    /// Deadlines missed in it (from the plant's running count, exact whatever was seen).
    pub misses: u64,
}

/// The processes' memory at one moment.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MemoryPoint {
    /// Wall time since the session started (s).
    pub wall_s: f64,
    /// The plant's resident memory (KiB).
    pub plant_rss_kib: u64,
    /// Every controller process's resident memory, summed (KiB).
    pub controllers_rss_kib: u64,
    /// The trace's size on disk so far (bytes).
    pub trace_bytes: u64,
}

/// What a soak measured (`soak.json`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SoakReport {
    /// The machine.
    pub machine: String,
    /// The session's rate (Hz), duration (s) and `trace.every`.
    pub rate_hz: f64,
    /// See `rate_hz`.
    pub duration_s: f64,
    /// See `rate_hz`.
    pub trace_every: u64,
    /// Cycles run and deadlines missed, as the session's summary says.
    pub cycles: u64,
    /// See `cycles`.
    pub deadline_misses: u64,
    /// Rows the writer dropped (a real-time ring that was full).
    pub trace_rows_dropped: u64,
    /// The plant's peak resident memory (KiB), as it reports it.
    pub plant_max_rss_kib: u64,
    /// Per window of [`WINDOW_S`].
    pub windows: Vec<SoakWindow>,
    /// Every [`MEMORY_EVERY`].
    pub memory: Vec<MemoryPoint>,
    /// The largest resident memory after the first minute over that at its end, minus 1, for
    /// the plant and for the controllers: how far memory grew once the session was going.
    pub plant_growth_after_first_minute: f64,
    /// See `plant_growth_after_first_minute`.
    pub controllers_growth_after_first_minute: f64,
    /// The trace's size at the end (bytes), and per hour of the session.
    pub trace_bytes: u64,
    /// See `trace_bytes`.
    pub trace_bytes_per_hour: f64,
    /// The session's run directory.
    pub run: String,
}

/// Runs the soak: the session in a thread, the observer in this one, until the session ends
/// (or `stop`, which ends the session with what ran written).
pub fn soak(plan: &SoakPlan, stop: &AtomicBool) -> Result<SoakReport, RunError> {
    let mut cfg = SessionConfig {
        mode: Mode::Realtime,
        rate_hz: plan.rate_hz,
        duration_s: plan.duration_s,
        ..Default::default()
    };
    // The arm keeps moving for the whole soak.
    cfg.trajectory.repeat = true;
    cfg.trace.every = plan.trace_every;
    cfg.validate()
        .map_err(|e| RunError::BadInput(format!("soak: {e}")))?;
    let rows = cfg.cycles() / plan.trace_every.clamp(1, MAX_TRACE_EVERY) + 2;
    let needed = rows.saturating_mul(TRACE_ROW_BYTES);
    if let Some(free) = free_bytes(&plan.dir) {
        if needed > free {
            return Err(RunError::BadInput(format!(
                "soak: its trace would take about {} MB ({rows} rows of {TRACE_ROW_BYTES} bytes), and {} has {} MB free: pass --trace-every N to keep every Nth sample",
                needed / 1_000_000,
                plan.dir.display(),
                free / 1_000_000
            )));
        }
    }
    std::fs::create_dir_all(&plan.dir).map_err(io_err(&plan.dir))?;
    let run_dir = plan.dir.join("session");
    let started = Instant::now();
    let (windows, memory, outcome) = std::thread::scope(|s| {
        let session = s.spawn(|| run_session(&cfg, Some(run_dir.clone()), false, stop));
        let mut observer = Observer::new(plan.rate_hz, &run_dir);
        while !session.is_finished() {
            observer.step(started);
            std::thread::sleep(Duration::from_millis(10));
        }
        let outcome = session
            .join()
            .unwrap_or_else(|panic| std::panic::resume_unwind(panic));
        (observer.windows(), observer.memory, outcome)
    });
    let outcome = outcome?;
    let s = &outcome.summary;
    let windows = windows_with_misses(windows, s.deadline_misses);
    let trace_bytes = s.trace.bytes;
    let hours = s.cycles_run as f64 / plan.rate_hz / 3600.0;
    let report = SoakReport {
        machine: crate::bench::machine(),
        rate_hz: plan.rate_hz,
        duration_s: plan.duration_s,
        trace_every: plan.trace_every,
        cycles: s.cycles_run,
        deadline_misses: s.deadline_misses,
        trace_rows_dropped: s.trace_rows_dropped,
        plant_max_rss_kib: s.plant_max_rss_kib,
        plant_growth_after_first_minute: growth(&memory, |m| m.plant_rss_kib),
        controllers_growth_after_first_minute: growth(&memory, |m| m.controllers_rss_kib),
        windows,
        memory,
        trace_bytes,
        trace_bytes_per_hour: if hours > 0.0 {
            trace_bytes as f64 / hours
        } else {
            0.0
        },
        run: outcome.run_dir.display().to_string(),
    };
    shared_types::files::write_json(&plan.dir.join(SOAK_FILE), &report)?;
    let md = plan.dir.join(SOAK_REPORT_FILE);
    std::fs::write(&md, render_markdown(&report)).map_err(io_err(&md))?;
    let windows: Vec<_> = report
        .windows
        .iter()
        .map(|w| {
            (
                w.window as f64 * WINDOW_S / 60.0,
                w.round_trip_p50_ns,
                w.round_trip_p99_9_ns,
                w.round_trip_max_ns,
                w.misses,
            )
        })
        .collect();
    let memory: Vec<_> = report
        .memory
        .iter()
        .map(|m| {
            (
                m.wall_s / 60.0,
                m.plant_rss_kib,
                m.controllers_rss_kib,
                m.trace_bytes,
            )
        })
        .collect();
    crate::plots::soak_plots(&windows, &memory, WINDOW_S, &plan.dir)?;
    Ok(report)
}

/// A window's running state: its round-trip histogram and the plant's miss count at its last
/// seen sample.
struct Window {
    round_trip: Histogram<u64>,
    samples: u64,
    misses_at_end: u64,
}

/// A subscription to the session's samples, with the node and service it lives on.
type StatePorts = (
    iceoryx2::port::subscriber::Subscriber<
        iceoryx2::prelude::ipc::Service,
        shared_types::messages::PlantSample,
        (),
    >,
    services::StateService,
    iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
);

/// Subscribes to session `id`'s samples with a reader's buffer.
fn subscribe(id: &str, rate_hz: f64) -> Option<StatePorts> {
    let node = services::create_node(&format!("soak-{id}")).ok()?;
    let buffer = services::state_buffer(rate_hz);
    let svc = services::state_service_with_buffer(
        &node,
        &ServiceNames::new(id),
        Role::Open(Duration::ZERO),
        buffer,
    )
    .ok()?;
    let sub = services::subscriber_with_buffer(&svc, buffer).ok()?;
    Some((sub, svc, node))
}

/// Follows the session from beside it: its samples and its processes' memory.
struct Observer<'a> {
    rate_hz: f64,
    run_dir: &'a Path,
    ports: Option<StatePorts>,
    open: Vec<Window>,
    memory: Vec<MemoryPoint>,
    last_memory: Option<Instant>,
}

impl<'a> Observer<'a> {
    fn new(rate_hz: f64, run_dir: &'a Path) -> Self {
        Self {
            rate_hz,
            run_dir,
            ports: None,
            open: Vec::new(),
            memory: Vec::new(),
            last_memory: None,
        }
    }

    fn step(&mut self, started: Instant) {
        // The processes are looked up in /proc only until the subscription stands and then
        // with each memory point: a scan of /proc every 10 ms made the plant begin ten times
        // as many 10 kHz cycles late.
        let due = self.last_memory.is_none_or(|t| t.elapsed() >= MEMORY_EVERY);
        if self.ports.is_none() {
            self.ports = children()
                .0
                .and_then(session_of)
                .and_then(|id| subscribe(&id, self.rate_hz));
        }
        if let Some((sub, _, _)) = &self.ports {
            while let Ok(Some(s)) = sub.receive() {
                let w = (s.t_s / WINDOW_S).floor().max(0.0) as usize;
                while self.open.len() <= w {
                    self.open.push(Window {
                        round_trip: new_histogram(),
                        samples: 0,
                        misses_at_end: self.open.last().map_or(0, |p| p.misses_at_end),
                    });
                }
                let win = &mut self.open[w];
                win.samples += 1;
                if s.round_trip_ns > 0 {
                    let _ = win.round_trip.record(s.round_trip_ns);
                }
                win.misses_at_end = win.misses_at_end.max(s.deadline_misses);
            }
        }
        if due && self.ports.is_some() {
            let (plant, controllers) = children();
            if let Some(plant) = plant {
                self.last_memory = Some(Instant::now());
                self.memory.push(MemoryPoint {
                    wall_s: started.elapsed().as_secs_f64(),
                    plant_rss_kib: rss_kib(plant),
                    controllers_rss_kib: controllers.iter().map(|&p| rss_kib(p)).sum(),
                    trace_bytes: trace_files(self.run_dir)
                        .iter()
                        .filter_map(|f| f.metadata().ok())
                        .map(|m| m.len())
                        .sum(),
                });
            }
        }
    }

    /// Each window's figures, its misses still the plant's running count at its end.
    fn windows(&self) -> Vec<SoakWindow> {
        self.open
            .iter()
            .enumerate()
            .map(|(i, w)| {
                let h = &w.round_trip;
                SoakWindow {
                    window: i as u64,
                    samples_seen: w.samples,
                    round_trip_p50_ns: h.value_at_quantile(0.5),
                    round_trip_p99_9_ns: h.value_at_quantile(0.999),
                    round_trip_max_ns: h.max(),
                    misses: w.misses_at_end,
                }
            })
            .collect()
    }
}

/// Turns each window's running miss count into the misses in it; the last window ends at the
/// session's total.
fn windows_with_misses(mut windows: Vec<SoakWindow>, total: u64) -> Vec<SoakWindow> {
    if let Some(last) = windows.last_mut() {
        last.misses = last.misses.max(total);
    }
    let mut before = 0;
    for w in &mut windows {
        let at_end = w.misses.max(before);
        w.misses = at_end - before;
        before = at_end;
    }
    windows
}

/// The largest value after the first minute over the last one, minus 1 (0 without enough
/// points).
fn growth(memory: &[MemoryPoint], of: impl Fn(&MemoryPoint) -> u64) -> f64 {
    let after: Vec<u64> = memory
        .iter()
        .filter(|m| m.wall_s >= 60.0)
        .map(&of)
        .collect();
    match (after.first(), after.iter().max()) {
        (Some(&first), Some(&max)) if first > 0 => max as f64 / first as f64 - 1.0,
        _ => 0.0,
    }
}

/// This process's children that are the session's plant and controllers, by name.
fn children() -> (Option<u32>, Vec<u32>) {
    let me = std::process::id();
    let (mut plant, mut controllers) = (None, Vec::new());
    for p in shared_types::os::processes().filter(|p| p.ppid == me) {
        match p.comm.as_str() {
            "plant-proc" => plant = Some(p.pid),
            "controller-proc" => controllers.push(p.pid),
            _ => {}
        }
    }
    (plant, controllers)
}

/// The session id a plant was started with (`--session ID` in its command line).
fn session_of(pid: u32) -> Option<String> {
    let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
    let args: Vec<&[u8]> = cmdline.split(|b| *b == 0).collect();
    let i = args.iter().position(|a| *a == b"--session")?;
    args.get(i + 1)
        .and_then(|a| std::str::from_utf8(a).ok())
        .map(str::to_string)
}

/// A process's resident memory (KiB, VmRSS), 0 once it is gone.
fn rss_kib(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmRSS:"))
                .and_then(|v| v.split_whitespace().next()?.parse().ok())
        })
        .unwrap_or(0)
}

/// Free bytes on the file system `dir` is (or will be) on, where the OS says: that of its
/// nearest existing ancestor.
fn free_bytes(dir: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let dir = dir.ancestors().find(|a| a.exists())?;
    let path = std::ffi::CString::new(dir.as_os_str().as_bytes()).ok()?;
    // SAFETY: statvfs reads the NUL-terminated path and writes the struct we own.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    (unsafe { libc::statvfs(path.as_ptr(), &mut st) } == 0)
        .then(|| st.f_bavail as u64 * st.f_frsize as u64)
}

/// `soak.md`: what ran, the targets' figures, and the table per window.
pub fn render_markdown(r: &SoakReport) -> String {
    use std::fmt::Write;
    let mut o = String::new();
    let hours = r.cycles as f64 / r.rate_hz / 3600.0;
    let _ = writeln!(
        o,
        "# supervisor bench --soak\n\nMachine: {}. One default real-time session at {} Hz for {:.0} s ({:.2} h), the move repeated, trace.every = {}.\n",
        r.machine, r.rate_hz, r.duration_s, hours, r.trace_every
    );
    let _ = writeln!(
        o,
        "- cycles {}, deadline misses {} ({:.4} %); trace rows dropped {}",
        r.cycles,
        r.deadline_misses,
        100.0 * r.deadline_misses as f64 / r.cycles.max(1) as f64,
        r.trace_rows_dropped
    );
    let _ = writeln!(
        o,
        "- the plant's peak resident memory {:.1} MB; after the first minute the plant's grew {:+.1} % and the controllers' {:+.1} %",
        r.plant_max_rss_kib as f64 / 1024.0,
        100.0 * r.plant_growth_after_first_minute,
        100.0 * r.controllers_growth_after_first_minute
    );
    let _ = writeln!(
        o,
        "- trace {:.1} MB, {:.1} MB per hour of session\n",
        r.trace_bytes as f64 / 1e6,
        r.trace_bytes_per_hour / 1e6
    );
    let _ = writeln!(o, "| window ({WINDOW_S:.0} s) | samples seen | round trip p50 (us) | p99.9 (us) | max (us) | misses |\n|---|---|---|---|---|---|");
    for w in &r.windows {
        let _ = writeln!(
            o,
            "| {} | {} | {:.1} | {:.1} | {:.1} | {} |",
            w.window,
            w.samples_seen,
            w.round_trip_p50_ns as f64 / 1e3,
            w.round_trip_p99_9_ns as f64 / 1e3,
            w.round_trip_max_ns as f64 / 1e3,
            w.misses
        );
    }
    let _ = writeln!(
        o,
        "\n| wall (s) | plant RSS (MB) | controllers RSS (MB) | trace (MB) |\n|---|---|---|---|"
    );
    for m in &r.memory {
        let _ = writeln!(
            o,
            "| {:.0} | {:.1} | {:.1} | {:.1} |",
            m.wall_s,
            m.plant_rss_kib as f64 / 1024.0,
            m.controllers_rss_kib as f64 / 1024.0,
            m.trace_bytes as f64 / 1e6
        );
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_get_the_misses_in_them_and_growth_is_after_the_first_minute() {
        let w = |misses| SoakWindow {
            misses,
            ..Default::default()
        };
        let got = windows_with_misses(vec![w(3), w(3), w(10)], 12);
        assert_eq!(got.iter().map(|w| w.misses).collect::<Vec<_>>(), [3, 0, 9]);
        let m = |wall_s, plant_rss_kib| MemoryPoint {
            wall_s,
            plant_rss_kib,
            ..Default::default()
        };
        let memory = [m(5.0, 10), m(60.0, 100), m(120.0, 105), m(180.0, 104)];
        assert!((growth(&memory, |m| m.plant_rss_kib) - 0.05).abs() < 1e-12);
        assert_eq!(growth(&memory[..1], |m| m.plant_rss_kib), 0.0);
    }
}
