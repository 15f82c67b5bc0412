//! `plant-proc dynamics` against Pinocchio's values for all 20 states of
//! tests/fixtures/dynamics.json.

mod common;

use serde_json::Value;
use std::process::Command;

const REFERENCE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../tests/fixtures/dynamics.json"
);

#[test]
fn dynamics_command_agrees_with_pinocchio_to_1e_9() {
    let stdout = common::plant_proc_stdout(["dynamics", "--states", REFERENCE]);
    let ours: Value = serde_json::from_slice(&stdout).expect("JSON on stdout");
    let theirs: Value =
        serde_json::from_str(&std::fs::read_to_string(REFERENCE).expect("reference"))
            .expect("JSON");
    let (ours, theirs) = (
        ours["states"].as_array().expect("states"),
        theirs["states"].as_array().expect("states"),
    );
    assert_eq!(ours.len(), 20);
    assert_eq!(ours.len(), theirs.len());
    let flat = |v: &Value| -> Vec<f64> {
        match v {
            Value::Array(a) => a
                .iter()
                .flat_map(|x| match x {
                    Value::Array(row) => row.iter().filter_map(Value::as_f64).collect::<Vec<_>>(),
                    other => other.as_f64().into_iter().collect(),
                })
                .collect(),
            _ => vec![],
        }
    };
    for (i, (o, t)) in ours.iter().zip(theirs).enumerate() {
        for key in ["mass_matrix", "coriolis_times_qd", "gravity", "tau"] {
            let (a, b) = (flat(&o[key]), flat(&t[key]));
            assert_eq!(a.len(), b.len(), "state {i} {key}");
            for (x, y) in a.iter().zip(&b) {
                assert!((x - y).abs() <= 1e-9, "state {i} {key}: {x} vs {y}");
            }
        }
    }
}

#[test]
fn dynamics_command_refuses_bad_input_with_exit_2() {
    let dir = tempfile::tempdir().expect("scratch dir");
    let bad = dir.path().join("bad.json");
    std::fs::write(
        &bad,
        r#"{"states": [{"q": [0, 0], "qd": [0, 0, 0], "qdd": [0, 0, 0]}]}"#,
    )
    .expect("write");
    for path in [
        bad.display().to_string(),
        "/nonexistent/states.json".to_string(),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_plant-proc"))
            .args(["dynamics", "--states", &path])
            .output()
            .expect("run plant-proc");
        assert_eq!(out.status.code(), Some(2), "{path}");
        assert!(!String::from_utf8_lossy(&out.stderr).trim().is_empty());
    }
}
