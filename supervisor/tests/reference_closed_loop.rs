//! The in-process closed loop against the independent reference runs of
//! `tests/fixtures/closed_loop.json` (docs/model.md, §5).

use serde_json::Value;
use shared_types::config::{ControllerKind, FaultConfig, JointSelector, TrajectoryShape};
use shared_types::SessionConfig;
use supervisor::inprocess::run_in_process;

fn reference() -> Value {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../tests/fixtures/closed_loop.json"
    );
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("cannot read {path}: {e}"));
    serde_json::from_str(&text).expect("closed_loop.json is JSON")
}

fn num(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} is not a number in {v}"))
}

fn vec3(v: &Value, key: &str) -> [f64; 3] {
    let a = v[key]
        .as_array()
        .unwrap_or_else(|| panic!("{key} is not an array"));
    std::array::from_fn(|i| a[i].as_f64().expect("number"))
}

/// The session a reference case's `config` block describes.
fn config_of(case: &Value) -> SessionConfig {
    let c = &case["config"];
    let mut cfg = SessionConfig::default();
    cfg.controller.kind = match c["ctrl"].as_str() {
        Some("nafc") => ControllerKind::Nafc,
        Some("rnc") => ControllerKind::Rnc,
        Some("none") => ControllerKind::None,
        other => panic!("unknown ctrl {other:?}"),
    };
    cfg.rate_hz = num(c, "rate");
    cfg.trajectory.shape = match c["traj"].as_str() {
        Some("cos") => TrajectoryShape::Cosine,
        Some("quintic") => TrajectoryShape::Quintic,
        other => panic!("unknown traj {other:?}"),
    };
    cfg.duration_s = num(c, "t_end");
    cfg.controller.kp = num(c, "kp");
    cfg.controller.estimate_ratio = num(c, "est");
    cfg.controller.nafc.k1 = num(c, "k1");
    cfg.controller.nafc.k2 = num(c, "k2");
    cfg.controller.nafc.sigma = num(c, "sigma");
    cfg.controller.nafc.gamma = num(c, "gamma");
    cfg.controller.rnc.delay_s = num(c, "delta");
    cfg.plant.initial_q_rad = vec3(c, "q0");
    cfg.trajectory.travel_rad = [num(c, "travel_rad"); 3];
    cfg.trajectory.time_s = num(c, "time_s");
    let phi = vec3(c, "phi");
    for (j, volts) in phi.iter().enumerate() {
        if *volts != 0.0 {
            cfg.faults.push(FaultConfig::StepDisturbance {
                joint: JointSelector::One(j as i64 + 1),
                at_s: num(c, "t_phi"),
                volts: *volts,
            });
        }
    }
    cfg.validate().expect("reference config is valid");
    cfg
}

/// |ours - theirs| within `rel` of theirs, or within `abs`.
fn close(ours: f64, theirs: f64, rel: f64, abs: f64) -> bool {
    (ours - theirs).abs() <= rel * theirs.abs() || (ours - theirs).abs() <= abs
}

fn check_case(name: &str) {
    let refs = reference();
    let case = &refs[name];
    let cfg = config_of(case);
    let session = run_in_process(&cfg).unwrap_or_else(|e| panic!("{name}: {e}"));
    let figures = session.figures();
    let summary = &case["summary"];
    let mut failures = Vec::new();
    let mut worst = (0.0_f64, String::new());
    let mut note = |key: String, ours: f64, theirs: f64| {
        let rel = (ours - theirs).abs() / theirs.abs().max(1e-300);
        if rel > worst.0 {
            worst = (rel, key);
        }
    };
    // SPEC §5: joint 1 of the 10 kHz default case goes through a rounding-started burst: 10 %.
    let tolerance = |j: usize| {
        if name == "nafc_default_upright_10kHz" && j == 0 {
            0.10
        } else {
            0.01
        }
    };
    for j in 0..3 {
        let f = &figures[j];
        let pairs = [
            ("max_e", f.max_abs_error_fine_rad),
            ("mean_e", f.mean_abs_error_fine_rad),
            ("max_dF", f.max_abs_estimation_error_v),
            ("max_dF_after_0p5", f.max_abs_estimation_error_after_0p5_v),
            ("max_v", f.max_abs_voltage_v),
        ];
        for (key, ours) in pairs {
            let theirs = summary[key][j].as_f64().expect("number");
            note(format!("joint {} {key}", j + 1), ours, theirs);
            if !close(ours, theirs, tolerance(j), 0.0) {
                failures.push(format!(
                    "joint {} {key}: ours {ours:e}, reference {theirs:e}",
                    j + 1
                ));
            }
        }
        let n_sat = summary["n_sat"][j].as_u64().expect("count");
        if f.saturated_samples != n_sat {
            failures.push(format!(
                "joint {} n_sat: ours {}, reference {n_sat}",
                j + 1,
                f.saturated_samples
            ));
        }
        // summary.json's figures come from the samples; SPEC: within 0.3 % of the fine grid's.
        assert!(
            close(f.max_abs_error_rad, f.max_abs_error_fine_rad, 0.003, 0.0),
            "{name} joint {j}"
        );
    }
    let trace = session.trace().expect("the whole trace");
    for s in case["samples"].as_array().expect("samples") {
        let t = num(s, "t");
        let k = (t * cfg.rate_hz).round() as usize;
        let row = &trace[k];
        assert!((row.sample.t_s - t).abs() < 1e-12);
        for j in 0..3 {
            let tol = tolerance(j);
            let e = row.q_desired_rad[j] - row.sample.q_rad[j];
            for (key, ours) in [
                ("e", e),
                ("Ia", row.sample.ia_a[j]),
                ("v", row.command.voltage_v[j]),
                ("F_hat", row.command.f_hat_v[j]),
            ] {
                let theirs = s[key][j].as_f64().expect("number");
                if !close(ours, theirs, tol, 1e-9) {
                    failures.push(format!(
                        "t={t} joint {} {key}: ours {ours:e}, reference {theirs:e}",
                        j + 1
                    ));
                }
            }
        }
    }
    eprintln!(
        "{name}: largest relative summary difference {:.2e} ({})",
        worst.0, worst.1
    );
    assert!(failures.is_empty(), "{name}:\n{}", failures.join("\n"));
}

#[test]
fn no_compensation_1khz_matches_reference() {
    check_case("no_compensation_1kHz");
}

#[test]
fn nafc_small_inputs_gamma20_1khz_matches_reference() {
    check_case("nafc_gamma20_small_inputs_1kHz");
}

/// The default NAFC at 1 kHz, joint 2's row of SPEC §5's table (max |e| 1.10e-4 rad).
#[test]
fn nafc_default_upright_1khz_matches_reference() {
    check_case("nafc_default_upright_1kHz");
}

/// The default NAFC at 10 kHz, joint 2's row of SPEC §5's table (max |e| 8.02e-5 rad).
#[test]
fn nafc_default_upright_10khz_matches_reference() {
    check_case("nafc_default_upright_10kHz");
}
