//! The run's events, one list for every view of a run (the MCAP export's `/nafc/events`, the
//! plots' markers): the faults the session injected, and what the supervisor saw happen
//! (restarts, watchdog trips, plant stalls, recovery), from `summary.json`, in time order.

use crate::report::FaultReport;
use shared_types::config::{FaultConfig, JointSelector};
use shared_types::run_dir::Summary;

/// `t_s` in whole nanoseconds (a time before 0 counts as 0): MCAP's timestamps.
pub fn t_ns(t_s: f64) -> u64 {
    (t_s.max(0.0) * 1e9).round() as u64
}

/// One event of the run, at its simulated time.
#[derive(Debug, Clone, PartialEq)]
pub struct RunEvent {
    /// When (ns of the run's t).
    pub at_ns: u64,
    /// What: `step_disturbance`, `kill_controller`, `controller_restart`, `watchdog_tripped`,
    /// `tracking_back`, ...
    pub kind: &'static str,
    /// The joint (1-based), 0 for every joint or none.
    pub joint: u8,
    /// The words of the report, or the configured fault as JSON.
    pub detail: String,
}

impl RunEvent {
    /// When, in s of the run's t.
    pub fn at_s(&self) -> f64 {
        self.at_ns as f64 * 1e-9
    }

    /// A few words for a plot's marker: `kill controller j3`, `tracking back`.
    pub fn label(&self) -> String {
        let what = self.kind.replace('_', " ");
        match self.joint {
            0 => what,
            j => format!("{what} j{j}"),
        }
    }
}

/// The joint a selector names, 0 for all.
fn joint_of(selector: &JointSelector) -> u8 {
    match selector {
        JointSelector::One(n) => u8::try_from(*n).unwrap_or(0),
        JointSelector::All(_) => 0,
    }
}

/// The run's events from summary.json's faults, in time order: each configured fault at its
/// time (its session entry as JSON), each restart, watchdog trip and plant stall as the report
/// words it, and when commands and tracking came back.
pub fn run_events(summary: &Summary) -> Vec<RunEvent> {
    let mut out = Vec::new();
    let mut push = |at_s: f64, kind: &'static str, joint: u8, detail: String| {
        out.push(RunEvent {
            at_ns: t_ns(at_s),
            kind,
            joint,
            detail,
        })
    };
    for f in &summary.faults {
        let text = crate::report::fault_text(f);
        match f {
            FaultReport::Configured { fault } => {
                let joint = match fault {
                    FaultConfig::StepDisturbance { joint, .. }
                    | FaultConfig::SensorNoise { joint, .. }
                    | FaultConfig::ControllerStall { joint, .. }
                    | FaultConfig::KillController { joint, .. } => joint_of(joint),
                    FaultConfig::Payload { .. } => 0,
                };
                let (kind, at_s) = (fault.kind_name(), fault.at_s());
                let detail = serde_json::to_string(fault).unwrap_or(text);
                push(at_s, kind, joint, detail);
            }
            FaultReport::ControllerRestart {
                joints,
                at_s,
                recovered_at_s,
                tracking_at_s,
                ..
            } => {
                let joint = match joints.as_slice() {
                    [j] => u8::try_from(*j).unwrap_or(0),
                    _ => 0,
                };
                push(*at_s, "controller_restart", joint, text);
                if let Some(t) = recovered_at_s {
                    let d = format!("joints {joints:?}: the replacement's first command");
                    push(*t, "commands_back", joint, d);
                }
                if let Some(t) = tracking_at_s {
                    push(
                        *t,
                        "tracking_back",
                        joint,
                        "every joint tracks again".into(),
                    );
                }
            }
            FaultReport::Watchdog {
                joint,
                tripped_at_s,
                cleared_at_s,
                tracking_at_s,
                ..
            } => {
                let joint = u8::try_from(*joint).unwrap_or(0);
                push(*tripped_at_s, "watchdog_tripped", joint, text);
                if let Some(t) = cleared_at_s {
                    push(*t, "watchdog_cleared", joint, "valid commands back".into());
                }
                if let Some(t) = tracking_at_s {
                    push(
                        *t,
                        "tracking_back",
                        joint,
                        "every joint tracks again".into(),
                    );
                }
            }
            FaultReport::PlantStall {
                at_s,
                tracking_at_s,
                ..
            } => {
                push(*at_s, "plant_stall", 0, text);
                if let Some(t) = tracking_at_s {
                    push(*t, "tracking_back", 0, "every joint tracks again".into());
                }
            }
        }
    }
    // Stable: events of one time keep the summary's order.
    out.sort_by_key(|e| e.at_ns);
    out
}
