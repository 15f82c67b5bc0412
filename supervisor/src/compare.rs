//! `supervisor compare`: the paper's three simulations (SPEC §3) as real multi-process lockstep
//! sessions, and one table of every figure the paper quotes (SPEC §5) beside ours. A run that
//! saturates is called a limit cycle, never shown as a bare number as if it tracked.

use crate::plots;
use crate::report::Summary;
use crate::run::{io_err, run_session, RunError};
use crate::table::{Column, Table};
use crate::trace::Trace;
use serde::{Deserialize, Serialize};
use shared_types::config::{
    Adaptation, AllJoints, ControllerKind, FaultConfig, JointSelector, Mode,
};
use shared_types::trace::{JointColumn, TIME_COLUMN};
use shared_types::SessionConfig;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

/// The joint whose figures the paper quotes (1-based).
pub const PAPER_JOINT: usize = 2;
/// Time and size of sim3's step disturbance (eq. 80): 2 V on every motor from 2 s.
pub const STEP_AT_S: f64 = 2.0;
/// Volts of sim3's step.
pub const STEP_VOLTS: f64 = 2.0;

/// The start pose of the runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Start {
    /// q0 = (0, pi/2, 0), SPEC's default.
    Upright,
    /// q0 = 0, the paper read literally.
    Literal,
}

/// One of the paper's simulations.
#[derive(Debug, Clone, Copy)]
struct Scenario {
    name: &'static str,
    controller: ControllerKind,
    adaptation: Adaptation,
    step: bool,
}

/// Sim 1, NAFC: max |e| of joint 2 (rad); the paper's figures (SPEC §5) here are shared by
/// its NAFC rows and the robust rows beside them.
const PAPER_SIM1_MAX_E_RAD: f64 = 2.6e-5;
/// Sim 1, NAFC: mean |e| of joint 2 (rad).
const PAPER_SIM1_MEAN_E_RAD: f64 = 3.4e-6;
/// Sim 3, NAFC: max |e| of joint 2 under the 2 V step (rad).
const PAPER_SIM3_NAFC_STEP_MAX_E_RAD: f64 = 6.5e-4;

/// The paper's four runs, and the NAFC's two with the robust adaptation beside them.
const SCENARIOS: [Scenario; 6] = [
    Scenario {
        name: "sim1_nafc",
        controller: ControllerKind::Nafc,
        adaptation: Adaptation::Paper,
        step: false,
    },
    Scenario {
        name: "sim2_rnc",
        controller: ControllerKind::Rnc,
        adaptation: Adaptation::Paper,
        step: false,
    },
    Scenario {
        name: "sim3_nafc_step",
        controller: ControllerKind::Nafc,
        adaptation: Adaptation::Paper,
        step: true,
    },
    Scenario {
        name: "sim3_rnc_step",
        controller: ControllerKind::Rnc,
        adaptation: Adaptation::Paper,
        step: true,
    },
    Scenario {
        name: "sim1_nafc_robust",
        controller: ControllerKind::Nafc,
        adaptation: Adaptation::Robust,
        step: false,
    },
    Scenario {
        name: "sim3_nafc_robust_step",
        controller: ControllerKind::Nafc,
        adaptation: Adaptation::Robust,
        step: true,
    },
];

/// Whether a run tracked or limit-cycled.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "state", rename_all = "snake_case")]
pub enum Verdict {
    /// Saturated on at most 1 % of the samples.
    Tracks,
    /// Saturated on more than 1 % of the samples: at +/-u_max, not tracking.
    LimitCycle {
        /// Share of saturated commands of the paper's joint.
        saturated_share: f64,
        /// The supply limit it sits at (V).
        u_max_v: f64,
    },
}

impl Verdict {
    fn text(&self) -> String {
        match self {
            Verdict::Tracks => "tracks".into(),
            Verdict::LimitCycle {
                saturated_share,
                u_max_v,
            } => format!(
                "limit cycle at +/-{u_max_v:.0} V ({:.0} % of samples saturated)",
                saturated_share * 100.0
            ),
        }
    }
}

/// One figure the paper quotes, beside ours.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FigureRow {
    /// What it is.
    pub figure: String,
    /// Unit of the values.
    pub unit: String,
    /// The paper's value.
    pub paper: f64,
    /// Ours, as measured.
    pub ours: f64,
    /// ours / paper.
    pub ratio: f64,
    /// Whether the run behind it tracked.
    pub verdict: Verdict,
    /// Run directory.
    pub run: String,
}

/// The whole comparison.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CompareReport {
    /// Control rate (Hz).
    pub rate_hz: f64,
    /// Start pose.
    pub start: Start,
    /// One row per quoted figure.
    pub rows: Vec<FigureRow>,
    /// Where the runs and plots are.
    pub dir: String,
    /// Wall time of the whole comparison (s).
    pub wall_s: f64,
}

/// The session of one scenario.
fn scenario_config(s: &Scenario, rate_hz: f64, start: Start) -> SessionConfig {
    let mut cfg = SessionConfig {
        mode: Mode::Lockstep,
        rate_hz,
        duration_s: 5.0,
        ..Default::default()
    };
    cfg.controller.kind = s.controller;
    cfg.controller.nafc.adaptation = s.adaptation;
    // The paper's law alone: no re-entry out of a limit cycle, which would hide it.
    cfg.controller.limit_cycle_reentry = false;
    if start == Start::Literal {
        cfg.plant.initial_q_rad = [0.0; 3];
    }
    if s.step {
        cfg.faults.push(FaultConfig::StepDisturbance {
            joint: JointSelector::All(AllJoints::All),
            at_s: STEP_AT_S,
            volts: STEP_VOLTS,
        });
    }
    cfg
}

fn verdict(s: &Summary, u_max_v: f64) -> Verdict {
    let j = &s.joints[PAPER_JOINT - 1];
    if j.in_limit_cycle(s.cycles_run) {
        Verdict::LimitCycle {
            saturated_share: j.saturated_share(s.cycles_run),
            u_max_v,
        }
    } else {
        Verdict::Tracks
    }
}

/// max |e| of a joint over t >= `from_s` in a run's trace (rad).
fn max_error_from(run_dir: &Path, joint: usize, from_s: f64) -> Result<f64, RunError> {
    let path = run_dir.join(shared_types::run_dir::TRACE_FILE);
    let trace = Trace::read(&path)?;
    let t = trace.required_column(&path, TIME_COLUMN)?;
    let e = trace.required_column(&path, &JointColumn::E.name(joint))?;
    Ok(t.iter()
        .zip(e)
        .filter(|(ti, _)| **ti >= from_s)
        .fold(0.0, |m, (_, ei)| m.max(ei.abs())))
}

/// Runs the four sessions into `dir` and compares them with the paper.
pub fn run_compare(
    rate_hz: f64,
    start: Start,
    dir: &Path,
    stop: &AtomicBool,
) -> Result<CompareReport, RunError> {
    let began = std::time::Instant::now();
    crate::run::check_run_dir(dir)?;
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let u_max_v = shared_types::PAPER_MOTOR.max_voltage_v;
    let mut runs: Vec<(Scenario, Summary, PathBuf)> = Vec::new();
    for s in SCENARIOS {
        let cfg = scenario_config(&s, rate_hz, start);
        cfg.validate()?;
        let run_dir = dir.join(s.name);
        shared_types::errln!(
            "compare: running {} ({:?}) at {rate_hz} Hz ...",
            s.name,
            s.controller
        );
        let outcome = run_session(&cfg, Some(run_dir.clone()), false, stop)?;
        runs.push((s, outcome.summary, run_dir));
    }
    let j = PAPER_JOINT - 1;
    let find = |name: &str| {
        runs.iter()
            .find(|r| r.0.name == name)
            .expect("every scenario ran")
    };
    let mut rows = Vec::new();
    let mut row =
        |figure: &str, unit: &str, paper: f64, ours: f64, run: &(Scenario, Summary, PathBuf)| {
            rows.push(FigureRow {
                figure: figure.into(),
                unit: unit.into(),
                paper,
                ours,
                ratio: ours / paper,
                verdict: verdict(&run.1, u_max_v),
                run: run.2.display().to_string(),
            });
        };
    let sim1 = find("sim1_nafc");
    let sim2 = find("sim2_rnc");
    let sim3n = find("sim3_nafc_step");
    let sim3r = find("sim3_rnc_step");
    row(
        "sim1 NAFC: max |e| joint 2",
        "rad",
        PAPER_SIM1_MAX_E_RAD,
        sim1.1.joints[j].figures.max_abs_error_rad,
        sim1,
    );
    row(
        "sim1 NAFC: mean |e| joint 2",
        "rad",
        PAPER_SIM1_MEAN_E_RAD,
        sim1.1.joints[j].figures.mean_abs_error_rad,
        sim1,
    );
    row(
        "sim1 NAFC: max |F - F^| joint 2, at start",
        "V",
        0.1,
        sim1.1.joints[j].figures.max_abs_estimation_error_v,
        sim1,
    );
    row(
        "sim1 NAFC: max |F - F^| joint 2 after 0.5 s (paper: below)",
        "V",
        0.03,
        sim1.1.joints[j]
            .figures
            .max_abs_estimation_error_after_0p5_v,
        sim1,
    );
    row(
        "sim2 RNC: max |e| joint 2",
        "rad",
        2.25e-5,
        sim2.1.joints[j].figures.max_abs_error_rad,
        sim2,
    );
    row(
        "sim2 RNC: mean |e| joint 2",
        "rad",
        1.6e-5,
        sim2.1.joints[j].figures.mean_abs_error_rad,
        sim2,
    );
    let sim1b = find("sim1_nafc_robust");
    let sim3b = find("sim3_nafc_robust_step");
    row(
        "sim1 NAFC robust: max |e| joint 2",
        "rad",
        PAPER_SIM1_MAX_E_RAD,
        sim1b.1.joints[j].figures.max_abs_error_rad,
        sim1b,
    );
    row(
        "sim1 NAFC robust: mean |e| joint 2",
        "rad",
        PAPER_SIM1_MEAN_E_RAD,
        sim1b.1.joints[j].figures.mean_abs_error_rad,
        sim1b,
    );
    let step_nafc = max_error_from(&sim3n.2, PAPER_JOINT, STEP_AT_S)?;
    let step_rnc = max_error_from(&sim3r.2, PAPER_JOINT, STEP_AT_S)?;
    row(
        "sim3 NAFC: max |e| joint 2 under the 2 V step",
        "rad",
        PAPER_SIM3_NAFC_STEP_MAX_E_RAD,
        step_nafc,
        sim3n,
    );
    row(
        "sim3 RNC: max |e| joint 2 under the 2 V step",
        "rad",
        1.2e-4,
        step_rnc,
        sim3r,
    );
    row(
        "sim3 NAFC robust: max |e| joint 2 under the 2 V step",
        "rad",
        PAPER_SIM3_NAFC_STEP_MAX_E_RAD,
        max_error_from(&sim3b.2, PAPER_JOINT, STEP_AT_S)?,
        sim3b,
    );
    // Fig. 10: NAFC against RNC on joint 2 under the step.
    let load = |p: &Path| Trace::read(&p.join(shared_types::run_dir::TRACE_FILE));
    let (tn, tr) = (load(&sim3n.2)?, load(&sim3r.2)?);
    if let Err(e) = plots::compare_joint_error(
        &[("NAFC", &tn), ("RNC", &tr)],
        PAPER_JOINT,
        &dir.join("fig10_nafc_vs_rnc_joint2_step.svg"),
    ) {
        shared_types::errln!("compare: cannot draw Fig. 10: {e}");
    }
    let report = CompareReport {
        rate_hz,
        start,
        rows,
        dir: dir.display().to_string(),
        wall_s: began.elapsed().as_secs_f64(),
    };
    shared_types::files::write_json(&dir.join("compare.json"), &report)?;
    let md_path = dir.join("compare.md");
    std::fs::write(&md_path, render_markdown(&report)).map_err(io_err(&md_path))?;
    Ok(report)
}

/// The paper's figures against ours, for both renderings.
fn figures_table(r: &CompareReport) -> Table {
    let mut t = Table::new(vec![
        Column::markdown("figure").text_left("figure", 58),
        Column::markdown("paper").text("paper", 10),
        Column::markdown("ours").text("ours", 10),
        Column::markdown("ours/paper").text("ours/paper", 10),
        Column::markdown("behaviour").text_left("behaviour", 0),
    ]);
    for row in &r.rows {
        t.row([
            format!("{} ({})", row.figure, row.unit),
            format!("{:.3e}", row.paper),
            format!("{:.3e}", row.ours),
            format!("{:.2}", row.ratio),
            row.verdict.text(),
        ]);
    }
    t
}

/// The table for a terminal.
pub fn render(r: &CompareReport) -> String {
    let mut o = String::new();
    let _ = writeln!(
        o,
        "The paper's figures (SPEC §5) against ours: lockstep, {} Hz, {:?} start, joint 2\n",
        r.rate_hz, r.start
    );
    let _ = write!(o, "{}", figures_table(r).text());
    let _ = writeln!(
        o,
        "\nruns, plots and compare.md in {} ({:.1} s)",
        r.dir, r.wall_s
    );
    o
}

/// The table as markdown, with the plots.
pub fn render_markdown(r: &CompareReport) -> String {
    let mut o = String::new();
    let _ = writeln!(o, "# The paper's simulations against ours\n");
    let _ = writeln!(
        o,
        "Lockstep, {} Hz, {:?} start; figures of joint 2 (SPEC §5).\n",
        r.rate_hz, r.start
    );
    let _ = write!(o, "{}", figures_table(r).markdown());
    let _ = writeln!(o, "\n![Fig. 10: NAFC against RNC, joint 2, under the step](fig10_nafc_vs_rnc_joint2_step.svg)\n");
    for s in SCENARIOS {
        let _ = writeln!(o, "- [{}]({}/report.md)", s.name, s.name);
    }
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `examples/` holds the paper's simulations as session files: each is exactly the session
    /// `compare` runs by that name at 10 kHz from the upright start, so running one by hand
    /// gives that row's figures.
    #[test]
    fn example_files_are_the_scenarios_compare_runs() {
        let examples = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples");
        for s in SCENARIOS {
            let path = examples.join(format!("{}.toml", s.name));
            let file = SessionConfig::from_file(&path)
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            assert_eq!(
                file,
                scenario_config(&s, 10_000.0, Start::Upright),
                "{}",
                path.display()
            );
        }
    }
}
