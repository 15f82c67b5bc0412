//! summary.json (SPEC §6's keys and more) and the report printed at the end of a run.

use shared_types::latency::LatencySummary;
use shared_types::os::Grants;
// The summary's types live with the run directory's other files; the supervisor's modules
// name them from here too.
use crate::table::{Column, Table};
use shared_types::config::{ReferenceSource, TraceFormat, CSV_TRACE_MAX_ROWS};
use shared_types::run_dir::{
    trace_file_name, JointResult, StallSummary, PACE_WARNING_SHARE, REFERENCES_FILE, TIMING_FILE,
};
pub use shared_types::run_dir::{FaultReport, Latencies, ProcessGrants, Refused, Summary};
use std::fmt::Write as _;

/// Joints that saturated on more than [`shared_types::run_dir::LIMIT_CYCLE_SHARE`] of their
/// commands: a limit cycle, not tracking.
pub fn limit_cycle_warnings(s: &Summary) -> Vec<String> {
    s.joints
        .iter()
        .filter(|j| j.in_limit_cycle(s.cycles_run))
        .map(|j| {
            format!(
                "joint {} saturated on {:.1} % of its commands: a limit cycle at +/-{:.0} V, not tracking",
                j.joint,
                100.0 * j.saturated_share(s.cycles_run),
                j.figures.max_abs_voltage_v
            )
        })
        .collect()
}

/// Per-joint tracking and estimation figures (the terminal leaves out F^'s after 0.5 s).
fn joint_table(joints: &[JointResult]) -> Table {
    let mut t = Table::new(vec![
        Column::markdown("joint").text("joint", 5),
        Column::markdown("max abs e (rad)").text("max|e| rad", 13),
        Column::markdown("mean abs e (rad)").text("mean|e| rad", 13),
        Column::markdown("max abs(F - F^) (V)").text("max|F-F^| V", 14),
        Column::markdown("after 0.5 s (V)"),
        Column::markdown("max abs v (V)").text("max|v| V", 10),
        Column::markdown("saturated").text("saturated", 10),
        Column::markdown("deadline misses").text("misses", 8),
    ]);
    for j in joints {
        let f = &j.figures;
        t.row([
            j.joint.to_string(),
            format!("{:.4e}", f.max_abs_error_rad),
            format!("{:.4e}", f.mean_abs_error_rad),
            format!("{:.4e}", f.max_abs_estimation_error_v),
            format!("{:.4e}", f.max_abs_estimation_error_after_0p5_v),
            format!("{:.3}", f.max_abs_voltage_v),
            f.saturated_samples.to_string(),
            j.deadline_misses.to_string(),
        ]);
    }
    t
}

/// The latency percentiles (us) of a run; the terminal shows an empty histogram as `-`.
fn latency_table(latency: &Latencies) -> Table {
    let mut t = Table::new(
        std::iter::once(Column::markdown("").text_left("latency (us)", 20))
            .chain(
                ["count", "p50", "p90", "p99", "p99.9", "p99.99", "max"]
                    .map(|h| Column::markdown(h).text(h, 9)),
            )
            .collect(),
    );
    for (name, l) in latencies(latency) {
        let cells = std::iter::once(name.to_string()).chain(latency_cells(l));
        if l.count == 0 {
            t.row_shown_as(cells, [name, "-"]);
        } else {
            t.row(cells);
        }
    }
    t
}

/// The three latencies of a run, named as the reports name them.
fn latencies(l: &Latencies) -> [(&'static str, &LatencySummary); 3] {
    [
        ("controller compute", &l.controller_compute),
        ("round trip", &l.round_trip),
        ("wake-up lateness", &l.wake_jitter),
    ]
}

/// count, then p50 .. max in microseconds.
fn latency_cells(l: &LatencySummary) -> [String; 7] {
    [
        l.count.to_string(),
        us(l.p50),
        us(l.p90),
        us(l.p99),
        us(l.p99_9),
        us(l.p99_99),
        us(l.max),
    ]
}

/// ns as us with one decimal, as every latency table prints it.
pub(crate) fn us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1e3)
}

/// Where the processes ran and why, and a warning when another session shares the core.
fn placement_lines(s: &Summary) -> Vec<String> {
    let Some(p) = &s.placement else {
        return Vec::new();
    };
    let mut lines = vec![format!("placement: {}", p.reason)];
    if let Some(h) = p.handoff {
        lines.push(format!("handoff: {}", h.describe()));
    }
    if let Some(d) = &s.domain {
        lines.push(format!("iceoryx2 domain: {d}"));
    }
    if let Some(l) = &s.link {
        lines.push(format!(
            "link {}: {} state, {} command and {} resume frames put ({} put errors, {} samples lost by the link's reader)",
            l.kind,
            l.state_frames,
            l.command_frames,
            l.resume_frames,
            l.put_errors,
            l.samples_lost,
        ));
        lines.push(format!(
            "link listening on {}",
            if l.listening.is_empty() {
                "what its Zenoh config file says".to_string()
            } else {
                l.listening.join(", ")
            }
        ));
        if s.reference
            .is_some_and(|r| r.source == ReferenceSource::Service)
        {
            lines.push(format!(
                "link references: {} points passed to the plant, {} frames refused on arrival (no valid tag, replayed or malformed)",
                l.references_forwarded, l.references_refused
            ));
        }
        if !s.remote_joints.is_empty() {
            lines.push(format!(
                "remote joints {:?}: {} messages passed to the plant, {} refused on arrival (late, malformed or not theirs)",
                s.remote_joints, l.remote_accepted, l.remote_refused
            ));
            lines.push(if l.authenticated {
                format!(
                    "link authenticated (link.secret_file, HMAC-SHA256): {} remote frames refused without a valid tag, {} as replays",
                    l.remote_forged, l.remote_replayed
                )
            } else {
                "WARNING: link not authenticated (link.insecure = true): anyone who reaches the link can drive the remote joints".to_string()
            });
            if l.refused_takeovers > 0 {
                lines.push(format!(
                    "{} handshakes of another controller process refused: each remote joint stayed with the controller it was bound to while that one was heard from",
                    l.refused_takeovers
                ));
            }
            for t in &l.takeovers {
                lines.push(format!(
                    "takeover: joint {} passed from process {} to process {} at cycle {}, after {} ms of silence",
                    t.joint, t.old_pid, t.new_pid, t.cycle, t.silent_ms
                ));
            }
        }
    }
    if p.shares_core_with_another_session {
        lines.push(format!(
            "WARNING: core {} is shared with another live session; both may miss deadlines",
            p.shared_core.map_or("-".into(), |c| c.to_string())
        ));
    }
    lines
}

/// How a run ended early, if it did: (label, text) pairs that each report emphasises in its
/// own markup.
fn early_end(s: &Summary) -> Vec<(&'static str, String)> {
    let mut v = Vec::new();
    if s.interrupted {
        let text = format!("after {} of {} cycles", s.cycles_run, s.cycles);
        v.push(("Interrupted", text));
    }
    if let Some(e) = &s.error {
        v.push(("Failed:", e.clone()));
    }
    v
}

/// The report a user reads at the end of a run.
pub fn render(s: &Summary, run_dir: &str) -> String {
    let mut o = String::new();
    let procs = s.grants.controllers.len();
    let _ = writeln!(
        o,
        "session {}: {} at {} Hz, {} controller, {} ({} controller process{}), wait {}",
        s.session_id,
        s.mode,
        s.rate_hz,
        s.controller,
        s.topology,
        procs,
        if procs == 1 { "" } else { "es" },
        s.wait
    );
    for line in placement_lines(s) {
        let _ = writeln!(o, "{line}");
    }
    for (label, text) in early_end(s) {
        let _ = writeln!(o, "{} {text}", label.to_uppercase());
    }
    let _ = write!(o, "\n{}", joint_table(&s.joints).text());
    for w in limit_cycle_warnings(s) {
        let _ = writeln!(o, "WARNING: {w}");
    }
    let miss_pct = if s.cycles_run > 0 {
        100.0 * s.deadline_misses as f64 / s.cycles_run as f64
    } else {
        0.0
    };
    let _ = writeln!(
        o,
        "\n{} cycles in {:.3} s wall: {:.0} cycles/s; deadline misses {} ({:.3} %{}); rejected {}, late {}, clamped {}",
        s.cycles_run, s.wall_s, s.cycles_per_s, s.deadline_misses, miss_pct, plant_late_text(s), s.rejected_commands, s.late_commands, s.clamped_commands
    );
    if let Some(t) = first_exchange_text(s) {
        let _ = writeln!(o, "{t}");
    }
    if let Some(t) = pace_warning(s) {
        let _ = writeln!(o, "{t}");
    }
    if let Some(t) = reference_text(s) {
        let _ = writeln!(o, "{t}");
    }
    if let Some(t) = trace_text(s) {
        let _ = writeln!(o, "{t}");
    }
    if s.refused.any() {
        let r = &s.refused;
        let _ = writeln!(
            o,
            "refused: {} commands from unbound publishers, {} handshakes from untrusted processes; {} spurious wake-ups; {} events not recorded",
            r.commands, r.handshakes, r.spurious_wakeups, r.events_dropped
        );
    }
    for (file, what, why) in writer_losses(s) {
        let _ = writeln!(o, "{file}: {what}: {why}");
    }
    let _ = write!(o, "\n{}", latency_table(&s.latency_ns).text());
    let (_, events) = fault_reports(s);
    if !events.is_empty() {
        let _ = writeln!(o, "\nfaults:");
        for line in fault_lines(&events) {
            let _ = writeln!(o, "  {line}");
        }
    }
    for (k, (who, granted)) in granted(s).iter().enumerate() {
        let head = if k == 0 { "\ngranted:" } else { "        " };
        let _ = writeln!(o, "{head} {who} {granted}");
    }
    let _ = writeln!(o, "run directory: {run_dir}");
    o
}

/// The faults the session configured, and what happened during the run.
fn fault_reports(s: &Summary) -> (Vec<&FaultReport>, Vec<&FaultReport>) {
    s.faults
        .iter()
        .partition(|f| matches!(f, FaultReport::Configured { .. }))
}

/// Real time: how long the untimed first exchange took, which the misses do not count.
fn first_exchange_text(s: &Summary) -> Option<String> {
    (s.first_exchange_ns > 0).then(|| {
        format!(
            "Real time started after the first exchange: the controllers answered cycle 0 in {} us, untimed (their first connections and page faults)",
            us(s.first_exchange_ns)
        )
    })
}

/// What an external reference did, in one line: where it came from, the points applied,
/// and each reason a point was refused.
fn reference_text(s: &Summary) -> Option<String> {
    let r = s.reference?;
    let source = match r.source {
        ReferenceSource::Service => format!(
            "published on {}",
            shared_types::services::ServiceNames::new(&s.session_id).reference()
        ),
        _ => "from a reference file".to_string(),
    };
    let mut text = format!(
        "reference {source}: {} points applied, {} still waiting at the end",
        r.applied, r.pending_at_end
    );
    if r.refused() > 0 {
        let why = [
            (r.refused_past, "for a cycle run already"),
            (r.refused_wrong_joints, "for another number of joints"),
            (r.refused_not_finite, "with a non-finite value"),
            (r.refused_out_of_order, "not after the last point held"),
            (r.refused_queue_full, "with no room left to hold it"),
        ]
        .iter()
        .filter(|(n, _)| *n > 0)
        .map(|(n, why)| format!("{n} {why}"))
        .collect::<Vec<_>>()
        .join(", ");
        text.push_str(&format!("; {} refused: {why}", r.refused()));
    }
    Some(text)
}

/// The trace as written, in one line: its files, size and format, and why auto chose it.
fn trace_text(s: &Summary) -> Option<String> {
    let t = s.trace;
    if t.files == 0 {
        return None;
    }
    let (what, why) = match t.format {
        TraceFormat::Zstd => (
            "binary, zstd-compressed",
            format!("auto: more than {CSV_TRACE_MAX_ROWS} rows"),
        ),
        _ => ("CSV", format!("auto: at most {CSV_TRACE_MAX_ROWS} rows")),
    };
    let files = if t.files == 1 {
        trace_file_name(t.format).to_string()
    } else {
        format!("{} parts", t.files)
    };
    let chosen = if t.auto {
        format!(" ({why})")
    } else {
        String::new()
    };
    Some(format!(
        "trace: {files}, {:.1} MB, {what}{chosen}; the plant's writer took {:.2} s of CPU",
        t.bytes as f64 / 1e6,
        t.writer_cpu_s
    ))
}

/// What the plant's writer could not write (a real-time ring that was full): per file, how
/// much and what it costs, for the terminal report and report.md alike.
fn writer_losses(s: &Summary) -> Vec<(&'static str, String, &'static str)> {
    let mut out = Vec::new();
    if s.trace_rows_dropped > 0 {
        out.push((
            "trace",
            format!("{} rows not written", s.trace_rows_dropped),
            "the plant's writer fell a whole ring behind (the figures count every sample)",
        ));
    }
    if let Some(r) = s.reference.filter(|r| r.rows_dropped > 0) {
        out.push((
            "references",
            format!(
                "{} applied points not written to {REFERENCES_FILE}",
                r.rows_dropped
            ),
            "the plant's writer fell a whole ring behind, so a replay differs after them",
        ));
    }
    if s.timing_faults_dropped > 0 {
        out.push((
            "timing",
            format!(
                "{} faults not written to {TIMING_FILE}",
                s.timing_faults_dropped
            ),
            "the plant's writer fell a whole ring behind, so a replay differs there",
        ));
    }
    out
}

/// A real-time run that kept less than [`PACE_WARNING_SHARE`] of its rate, said in one line.
fn pace_warning(s: &Summary) -> Option<String> {
    let p = s.pace?;
    (p.rate_share < PACE_WARNING_SHARE).then(|| {
        format!(
            "warning: the session fell behind its rate: it ran at {:.0} % of {} Hz, {:.2} s of cycles in {:.2} s of wall time ({:.2} times); the plant stood still {} times, {:.1} ms in all",
            p.rate_share * 100.0,
            s.rate_hz,
            s.cycles_run as f64 / s.rate_hz,
            s.wall_s,
            p.stretch,
            s.stalls.count,
            s.stalls.total_ms,
        )
    })
}

/// ", N with the plant itself late" where the plant was stalled past a deadline.
fn plant_late_text(s: &Summary) -> String {
    match s.plant_late_cycles {
        0 => String::new(),
        n => format!(", {n} with the plant itself late"),
    }
}

/// What each process was granted: (the process, its grants), the plant first.
fn granted(s: &Summary) -> Vec<(String, String)> {
    let plant = ("plant".to_string(), grants_text(&s.grants.plant));
    let controllers = s.grants.controllers.iter().map(|c| {
        let who = format!("controller of joints {:?} (pid {})", c.joints, c.pid);
        (who, grants_text(&c.grants))
    });
    std::iter::once(plant).chain(controllers).collect()
}

fn grants_text(g: &Grants) -> String {
    let mut parts = vec![match g.pinned_core {
        Some(c) => format!("core {c}"),
        None => "unpinned".into(),
    }];
    parts.push(
        match (g.sched_fifo, g.sched_batch) {
            (true, _) => "SCHED_FIFO",
            (false, true) => "SCHED_BATCH",
            (false, false) => "SCHED_OTHER",
        }
        .into(),
    );
    if g.memory_locked {
        parts.push("mlockall".into());
    }
    if let Some(n) = g.nice {
        parts.push(format!("nice {n}"));
    }
    if g.core_keeper {
        parts.push("core kept busy by a SCHED_IDLE spinner".into());
    }
    for r in &g.refused {
        parts.push(format!("refused: {r}"));
    }
    parts.join(", ")
}

/// "recovered: tracking again at ..." or why not.
fn tracking_text(tracking_at_s: Option<f64>, since_s: Option<f64>) -> String {
    match (tracking_at_s, since_s) {
        (Some(t), Some(s)) => format!(
            "recovered: every joint tracking again at {t:.4} s ({:.0} ms later)",
            (t - s) * 1e3
        ),
        (Some(t), None) => format!("recovered: every joint tracking again at {t:.4} s"),
        (None, _) => "NOT recovered: the joints did not track again before the run ended".into(),
    }
}

/// Plant stalls a report lists one by one; more are summed in one line (a machine busy with
/// other work stalled a 2 s session some 9,000 times, a line each).
const STALLS_LISTED: usize = 3;

/// The lines of `events`: each event's, except that beyond [`STALLS_LISTED`] plant stalls
/// the rest are summed (every one stays in summary.json's `faults`).
fn fault_lines(events: &[&FaultReport]) -> Vec<String> {
    let stalls = StallSummary::of(events.iter().copied());
    let summed = stalls.count > STALLS_LISTED as u64;
    let mut lines = Vec::new();
    let mut listed = 0;
    for f in events {
        let stall = matches!(f, FaultReport::PlantStall { .. });
        if stall && summed {
            if listed < STALLS_LISTED - 1 {
                lines.push(fault_text(f));
            }
            listed += 1;
            continue;
        }
        lines.push(fault_text(f));
    }
    if summed {
        lines.push(format!(
            "plant stood still {} times in all (the first {} above, every one in summary.json's faults; the sums in its stalls): {:.1} ms in total, the longest {:.1} ms; the schedule slipped {} periods in all",
            stalls.count,
            STALLS_LISTED - 1,
            stalls.total_ms,
            stalls.longest_ms,
            stalls.slipped_periods,
        ));
    }
    lines
}

/// One fault's line in words, as the report and the MCAP export's events give it.
pub(crate) fn fault_text(f: &FaultReport) -> String {
    let opt = |v: Option<f64>, unit: &str, digits: usize| match v {
        Some(x) => format!("{x:.digits$} {unit}"),
        None => "never".to_string(),
    };
    match f {
        FaultReport::Configured { fault } => {
            format!("configured: {}", serde_json::to_string(fault).unwrap_or_else(|_| format!("{fault:?}")))
        }
        FaultReport::ControllerRestart {
            injected,
            joints,
            at_s,
            ended,
            old_pid,
            new_pid,
            resumed,
            recovery_ms,
            peak_error_rad,
            tracking_at_s,
            ..
        } => format!(
            "{} joints {joints:?} at t = {at_s:.4} s: pid {old_pid} {ended}; {}; commands back after {}, peak |e| {}; {}",
            if *injected { "kill_controller" } else { "controller died" },
            match new_pid {
                Some(p) => format!("restarted as pid {p}{}", if *resumed { " from the last accepted state" } else { "" }),
                None => "not restarted".into(),
            },
            opt(*recovery_ms, "ms", 2),
            peak_error_rad.map_or("-".into(), |e| format!("{e:.3e} rad")),
            tracking_text(*tracking_at_s, Some(*at_s)),
        ),
        FaultReport::Watchdog {
            joint,
            tripped_at_s,
            cleared_at_s,
            tracking_at_s,
            safe_action,
        } => format!(
            "watchdog joint {joint}: tripped at t = {tripped_at_s:.4} s (safe action {}), commands back at {}; {}",
            shared_types::config::spelling(safe_action),
            opt(*cleared_at_s, "s", 4),
            tracking_text(*tracking_at_s, *cleared_at_s)
        ),
        FaultReport::PlantStall {
            at_s,
            periods,
            duration_ms,
            tracking_at_s,
        } => format!(
            "plant stood still at t = {at_s:.4} s for {duration_ms:.1} ms: the schedule slipped {periods} periods; {}",
            tracking_text(*tracking_at_s, Some(*at_s))
        ),
    }
}

/// The run's `report.md`: configuration, the error and latency tables, faults, what was
/// granted, and the plots.
pub fn render_markdown(s: &Summary, session_toml: &str, plots: &[String]) -> String {
    let mut o = String::new();
    let _ = writeln!(o, "# Control session {}\n", s.session_id);
    let _ = writeln!(
        o,
        "{} at {} Hz, {} controller, {} topology ({} controller processes), wait {}.\n",
        s.mode,
        s.rate_hz,
        s.controller,
        s.topology,
        s.grants.controllers.len(),
        s.wait
    );
    for line in placement_lines(s) {
        let _ = writeln!(o, "{line}\n");
    }
    for (label, text) in early_end(s) {
        let _ = writeln!(o, "**{label}** {text}.\n");
    }
    let _ = writeln!(o, "## Tracking and estimation\n");
    let _ = write!(o, "{}", joint_table(&s.joints).markdown());
    for w in limit_cycle_warnings(s) {
        let _ = writeln!(o, "\n**Warning:** {w}.");
    }
    let _ = writeln!(
        o,
        "\n{} cycles in {:.3} s wall ({:.0} cycles/s); {} cycles with a deadline miss{}; {} commands rejected, {} late, {} clamped.\n",
        s.cycles_run, s.wall_s, s.cycles_per_s, s.deadline_misses, plant_late_text(s), s.rejected_commands, s.late_commands, s.clamped_commands
    );
    if let Some(t) = first_exchange_text(s) {
        let _ = writeln!(o, "{t}.\n");
    }
    if let Some(t) = pace_warning(s) {
        let _ = writeln!(o, "**{t}.**\n");
    }
    if let Some(t) = reference_text(s) {
        let _ = writeln!(o, "{t}.\n");
    }
    if let Some(t) = trace_text(s) {
        let _ = writeln!(o, "{t}.\n");
    }
    for (file, what, why) in writer_losses(s) {
        let mut label = file.to_string();
        label[..1].make_ascii_uppercase();
        let _ = writeln!(o, "**{label}: {what}**: {why}.\n");
    }
    let _ = writeln!(o, "## Latency (us)\n");
    let _ = write!(o, "{}", latency_table(&s.latency_ns).markdown());
    let (configured, events) = fault_reports(s);
    if !s.faults.is_empty() {
        let _ = writeln!(o, "\n## Faults\n");
        for f in &configured {
            let _ = writeln!(o, "- {}", fault_text(f));
        }
        for line in fault_lines(&events) {
            let _ = writeln!(o, "- {line}");
        }
    }
    let _ = writeln!(o, "\n## Granted\n");
    for (who, granted) in granted(s) {
        let _ = writeln!(o, "- {who}: {granted}");
    }
    if !plots.is_empty() {
        let _ = writeln!(o, "\n## Plots\n");
        for p in plots {
            let _ = writeln!(o, "![{p}]({p})\n");
        }
    }
    let _ = writeln!(o, "## Configuration\n\n```toml\n{}```", session_toml);
    o
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::run_dir::JointFigures;

    #[test]
    fn a_run_below_its_rate_says_so_in_one_line() {
        let mut s: Summary = serde_json::from_value(serde_json::json!({
            "session_id": "x", "mode": "realtime", "rate_hz": 10000.0, "cycles": 20000,
            "cycles_run": 20000, "deadline_misses": 0, "wall_s": 3.03, "cycles_per_s": 6600.0,
            "interrupted": false, "error": null, "controller": "nafc", "topology": "per-joint",
            "wait": "event", "rejected_commands": 0, "late_commands": 0, "clamped_commands": 0,
            "joints": [], "latency_ns": serde_json::to_value(Latencies::default()).expect("json"),
            "grants": serde_json::to_value(ProcessGrants::default()).expect("json"),
            "faults": [], "plant_cpu_s": 1.0,
        }))
        .expect("a summary");
        assert_eq!(
            pace_warning(&s),
            None,
            "no pace: lockstep, or an old summary"
        );
        s.pace = shared_types::run_dir::Pace::of(20_000, 10_000.0, 3.03);
        s.stalls.count = 320;
        s.stalls.total_ms = 1010.0;
        let w = pace_warning(&s).expect("a warning");
        assert!(
            w.contains("66 % of 10000 Hz")
                && w.contains("2.00 s of cycles in 3.03 s")
                && w.contains("320 times"),
            "{w}"
        );
        s.pace = shared_types::run_dir::Pace::of(20_000, 10_000.0, 2.01);
        assert_eq!(pace_warning(&s), None, "within 5 % of the rate");
    }

    #[test]
    fn many_plant_stalls_are_summed_in_one_line() {
        let stall = |at_s: f64, ms: f64| FaultReport::PlantStall {
            at_s,
            periods: 10,
            duration_ms: ms,
            tracking_at_s: None,
        };
        let few: Vec<FaultReport> = (0..3).map(|k| stall(k as f64, 1.0)).collect();
        assert_eq!(fault_lines(&few.iter().collect::<Vec<_>>()).len(), 3);
        let many: Vec<FaultReport> = (0..9000).map(|k| stall(k as f64, 1.5)).collect();
        let lines = fault_lines(&many.iter().collect::<Vec<_>>());
        assert_eq!(lines.len(), 3, "{lines:?}");
        assert!(
            lines[2].starts_with("plant stood still 9000 times in all")
                && lines[2].contains("13500.0 ms in total, the longest 1.5 ms")
                && lines[2].contains("slipped 90000 periods"),
            "{}",
            lines[2]
        );
    }

    /// The per-joint table prints what both reports printed by hand before [`Table`].
    #[test]
    fn joint_table_prints_as_the_reports_did() {
        let joints: Vec<JointResult> = (1..=3)
            .map(|joint| JointResult {
                joint,
                figures: JointFigures {
                    max_abs_error_rad: 1.2063e-5 * joint as f64,
                    mean_abs_error_rad: 6.6361e-7,
                    max_abs_estimation_error_v: 0.33,
                    max_abs_estimation_error_after_0p5_v: 0.01,
                    max_abs_voltage_v: 12.0289,
                    saturated_samples: 7,
                    ..Default::default()
                },
                deadline_misses: 75,
            })
            .collect();
        let mut text = format!(
            "{:>5} {:>13} {:>13} {:>14} {:>10} {:>10} {:>8}\n",
            "joint", "max|e| rad", "mean|e| rad", "max|F-F^| V", "max|v| V", "saturated", "misses"
        );
        let mut md = "| joint | max abs e (rad) | mean abs e (rad) | max abs(F - F^) (V) | after 0.5 s (V) | max abs v (V) | saturated | deadline misses |\n|---|---|---|---|---|---|---|---|\n".to_string();
        for j in &joints {
            let f = &j.figures;
            text += &format!(
                "{:>5} {:>13.4e} {:>13.4e} {:>14.4e} {:>10.3} {:>10} {:>8}\n",
                j.joint,
                f.max_abs_error_rad,
                f.mean_abs_error_rad,
                f.max_abs_estimation_error_v,
                f.max_abs_voltage_v,
                f.saturated_samples,
                j.deadline_misses
            );
            md += &format!(
                "| {} | {:.4e} | {:.4e} | {:.4e} | {:.4e} | {:.3} | {} | {} |\n",
                j.joint,
                f.max_abs_error_rad,
                f.mean_abs_error_rad,
                f.max_abs_estimation_error_v,
                f.max_abs_estimation_error_after_0p5_v,
                f.max_abs_voltage_v,
                f.saturated_samples,
                j.deadline_misses
            );
        }
        let table = joint_table(&joints);
        assert_eq!(table.text(), text);
        assert_eq!(table.markdown(), md);
    }

    /// The latency table prints what both reports printed by hand before [`Table`].
    #[test]
    fn latency_table_prints_as_the_reports_did() {
        let l = LatencySummary {
            count: 3000,
            p50: 1500,
            p90: 2500,
            p99: 9100,
            p99_9: 41_000,
            p99_99: 52_000,
            max: 52_049,
        };
        let latency = Latencies {
            controller_compute: l,
            round_trip: l,
            wake_jitter: LatencySummary::default(),
        };
        let mut text = format!(
            "{:<20} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}\n",
            "latency (us)", "count", "p50", "p90", "p99", "p99.9", "p99.99", "max"
        );
        let mut md = "| | count | p50 | p90 | p99 | p99.9 | p99.99 | max |\n|---|---|---|---|---|---|---|---|\n".to_string();
        for (name, l) in latencies(&latency) {
            let cells = latency_cells(l);
            if l.count == 0 {
                text += &format!("{name:<20} {:>9}\n", "-");
            } else {
                text += &format!(
                    "{name:<20} {}\n",
                    cells.clone().map(|c| format!("{c:>9}")).join(" ")
                );
            }
            md += &format!("| {name} | {} |\n", cells.join(" | "));
        }
        let table = latency_table(&latency);
        assert_eq!(table.text(), text);
        assert_eq!(table.markdown(), md);
    }
}
