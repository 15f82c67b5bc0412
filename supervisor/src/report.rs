//! summary.json (SPEC §6's keys and more) and the report printed at the end of a run.

use controller_proc::run_loop::ControllerResult;
use plant_proc::output::JointResult;
use serde::{Deserialize, Serialize};
use shared_types::config::{ControllerKind, Mode, Topology, WaitStrategy};
use shared_types::latency::LatencySummary;
use shared_types::os::Grants;
use std::fmt::Write as _;

/// File name of the summary in the run directory.
pub const SUMMARY_FILE: &str = "summary.json";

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

/// A finished (or stopped) run.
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
    /// Per-joint figures.
    pub joints: Vec<JointResult>,
    /// Latency percentiles (ns).
    pub latency_ns: Latencies,
    /// What the OS granted.
    pub grants: ProcessGrants,
}

fn us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1e3)
}

/// The report a user reads at the end of a run.
pub fn render(s: &Summary, run_dir: &str) -> String {
    let mut o = String::new();
    let procs = s.grants.controllers.len();
    let _ = writeln!(
        o,
        "session {}: {:?} at {} Hz, {:?} controller, {:?} ({} controller process{}), wait {:?}",
        s.session_id,
        s.mode,
        s.rate_hz,
        s.controller,
        s.topology,
        procs,
        if procs == 1 { "" } else { "es" },
        s.wait
    );
    if s.interrupted {
        let _ = writeln!(
            o,
            "INTERRUPTED after {} of {} cycles",
            s.cycles_run, s.cycles
        );
    }
    if let Some(e) = &s.error {
        let _ = writeln!(o, "FAILED: {e}");
    }
    let _ = writeln!(
        o,
        "\n{:>5} {:>13} {:>13} {:>14} {:>10} {:>10} {:>8}",
        "joint", "max|e| rad", "mean|e| rad", "max|F-F^| V", "max|v| V", "saturated", "misses"
    );
    for j in &s.joints {
        let _ = writeln!(
            o,
            "{:>5} {:>13.4e} {:>13.4e} {:>14.4e} {:>10.3} {:>10} {:>8}",
            j.joint,
            j.max_abs_error_rad,
            j.mean_abs_error_rad,
            j.max_abs_estimation_error_v,
            j.max_abs_voltage_v,
            j.saturated_samples,
            j.deadline_misses
        );
    }
    let miss_pct = if s.cycles_run > 0 {
        100.0 * s.deadline_misses as f64 / s.cycles_run as f64
    } else {
        0.0
    };
    let _ = writeln!(
        o,
        "\n{} cycles in {:.3} s wall: {:.0} cycles/s; deadline misses {} ({:.3} %); rejected {}, late {}, clamped {}",
        s.cycles_run, s.wall_s, s.cycles_per_s, s.deadline_misses, miss_pct, s.rejected_commands, s.late_commands, s.clamped_commands
    );
    let _ = writeln!(
        o,
        "\n{:<20} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}",
        "latency (us)", "count", "p50", "p90", "p99", "p99.9", "p99.99", "max"
    );
    for (name, l) in [
        ("controller compute", &s.latency_ns.controller_compute),
        ("round trip", &s.latency_ns.round_trip),
        ("wake-up lateness", &s.latency_ns.wake_jitter),
    ] {
        if l.count == 0 {
            let _ = writeln!(o, "{name:<20} {:>9}", "-");
            continue;
        }
        let _ = writeln!(
            o,
            "{name:<20} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}",
            l.count,
            us(l.p50),
            us(l.p90),
            us(l.p99),
            us(l.p99_9),
            us(l.p99_99),
            us(l.max)
        );
    }
    let _ = writeln!(o, "\ngranted: plant {}", grants_text(&s.grants.plant));
    for c in &s.grants.controllers {
        let _ = writeln!(
            o,
            "         controller joints {:?} (pid {}) {}",
            c.joints,
            c.pid,
            grants_text(&c.grants)
        );
    }
    let _ = writeln!(o, "run directory: {run_dir}");
    o
}

fn grants_text(g: &Grants) -> String {
    let mut parts = vec![match g.pinned_core {
        Some(c) => format!("core {c}"),
        None => "unpinned".into(),
    }];
    parts.push(if g.sched_fifo {
        "SCHED_FIFO".into()
    } else {
        "SCHED_OTHER".into()
    });
    if g.memory_locked {
        parts.push("mlockall".into());
    }
    for r in &g.refused {
        parts.push(format!("refused: {r}"));
    }
    parts.join(", ")
}
