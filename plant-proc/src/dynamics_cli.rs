//! Batch evaluation of the paper arm's rigid-body terms on states given as JSON, so the dynamics
//! can be compared against external tools (e.g. `tests/fixtures/dynamics.json`) from outside Rust.

use nalgebra::Vector3;
use serde::de::IgnoredAny;
use serde::{Deserialize, Serialize};

use crate::arm::paper_arm;

/// A `--states` file: the reference's 20 states take 17 KB, so 16 MiB holds some 20 000,
/// more than any comparison needs, while a wrong path cannot exhaust memory.
pub const STATES_FILE: shared_types::input::FileCap = shared_types::input::FileCap {
    what: "states file",
    max_bytes: 16 << 20,
};

/// What is wrong with a `states` document, located by JSON path (e.g. `states[3].q`).
#[derive(Debug, thiserror::Error)]
pub enum DynamicsInputError {
    /// The input is not JSON, or not a `states` document: serde's message, after the path of
    /// the value it is about.
    #[error("{0}")]
    Parse(#[from] serde_path_to_error::Error<serde_json::Error>),
    /// The output could not be written as JSON.
    #[error("cannot write the output as JSON: {0}")]
    Output(#[from] serde_json::Error),
    /// The inputs are so large that some output overflowed f64 (JSON cannot carry inf/NaN).
    #[error("states[{index}]: dynamics overflow f64 (inputs too large)")]
    NonFinite {
        /// Position in `states`.
        index: usize,
    },
}

/// A `--states` document: the reference file's shape, or what `dynamics --states` prints.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Input {
    states: Vec<InputState>,
    /// Where the states and their terms come from (the reference names its tool).
    #[serde(default, rename = "source")]
    _source: Option<String>,
}

/// One state to evaluate (rad, rad/s, rad/s^2); the terms an output already holds for it are
/// accepted and computed afresh.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct InputState {
    q: [f64; 3],
    qd: [f64; 3],
    qdd: [f64; 3],
    #[serde(default, rename = "mass_matrix")]
    _mass_matrix: Option<IgnoredAny>,
    #[serde(default, rename = "coriolis_times_qd")]
    _coriolis_times_qd: Option<IgnoredAny>,
    #[serde(default, rename = "gravity")]
    _gravity: Option<IgnoredAny>,
    #[serde(default, rename = "tau")]
    _tau: Option<IgnoredAny>,
}

/// The JSON document: what `dynamics --states` prints, and the shape of the reference file.
#[derive(Serialize, Deserialize)]
pub(crate) struct Output {
    pub(crate) states: Vec<OutputState>,
}

/// One state and the model's terms at it (rad, rad/s, rad/s^2; kg m^2; N m).
#[derive(Serialize, Deserialize)]
pub(crate) struct OutputState {
    pub(crate) q: [f64; 3],
    pub(crate) qd: [f64; 3],
    pub(crate) qdd: [f64; 3],
    pub(crate) mass_matrix: [[f64; 3]; 3],
    pub(crate) coriolis_times_qd: [f64; 3],
    pub(crate) gravity: [f64; 3],
    pub(crate) tau: [f64; 3],
}

/// Evaluate `paper_arm()` on every `states[i]` (`q` rad, `qd` rad/s, `qdd` rad/s^2; a
/// `source` and the terms of a previous output are accepted, any other key is refused) and
/// return pretty JSON with `mass_matrix` (kg m^2), `coriolis_times_qd`, `gravity` and `tau`
/// (N m) added.
pub fn evaluate_states_json(input: &str) -> Result<String, DynamicsInputError> {
    let doc: Input =
        serde_path_to_error::deserialize(&mut serde_json::Deserializer::from_str(input))?;
    let arm = paper_arm();
    let mut out = Vec::with_capacity(doc.states.len());
    for (index, state) in doc.states.iter().enumerate() {
        let &InputState { q, qd, qdd, .. } = state;
        let (qv, qdv, qddv) = (Vector3::from(q), Vector3::from(qd), Vector3::from(qdd));
        let d = arm.mass_matrix(&qv);
        let c = arm.coriolis_times_qd(&qv, &qdv);
        let g = arm.gravity(&qv);
        let tau = arm.inverse_dynamics(&qv, &qdv, &qddv);
        let finite = d
            .iter()
            .chain(&c)
            .chain(&g)
            .chain(&tau)
            .all(|x| x.is_finite());
        if !finite {
            return Err(DynamicsInputError::NonFinite { index });
        }
        out.push(OutputState {
            q,
            qd,
            qdd,
            mass_matrix: [0, 1, 2].map(|r| [0, 1, 2].map(|k| d[(r, k)])),
            coriolis_times_qd: c.into(),
            gravity: g.into(),
            tau: tau.into(),
        });
    }
    Ok(serde_json::to_string_pretty(&Output { states: out })?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::Value;

    #[test]
    fn evaluates_states_and_recomputes_the_terms_given() {
        let input = r#"{"source": "x", "states": [
            {"q": [0, 0, 0], "qd": [0, 0, 0], "qdd": [0, 0, 0], "tau": "ignored"},
            {"q": [0.3, -0.2, 1.1], "qd": [1, -2, 0.5], "qdd": [0.1, 0.2, -0.3]}
        ]}"#;
        let out: Value = serde_json::from_str(&evaluate_states_json(input).expect("valid input"))
            .expect("output is JSON");
        let states = out["states"].as_array().expect("states array");
        assert_eq!(states.len(), 2);
        let g0: Vec<f64> = serde_json::from_value(states[0]["gravity"].clone()).expect("gravity");
        assert!((g0[1] - 154.554588).abs() < 1e-6 && (g0[2] - 28.031094).abs() < 1e-6);
        let d0: Vec<Vec<f64>> =
            serde_json::from_value(states[0]["mass_matrix"].clone()).expect("mass_matrix");
        assert!((d0[1][2] - 3.844548).abs() < 1e-6);

        let arm = paper_arm();
        let q = Vector3::new(0.3, -0.2, 1.1);
        let qd = Vector3::new(1.0, -2.0, 0.5);
        let qdd = Vector3::new(0.1, 0.2, -0.3);
        // serde_json's default float parser may be off by an ulp, hence no exact equality.
        let tau: [f64; 3] = serde_json::from_value(states[1]["tau"].clone()).expect("tau");
        let tau_err = Vector3::from(tau) - arm.inverse_dynamics(&q, &qd, &qdd);
        assert!(tau_err.amax() < 1e-12, "tau error {tau_err}");
        let c: [f64; 3] =
            serde_json::from_value(states[1]["coriolis_times_qd"].clone()).expect("C qd");
        let c_err = Vector3::from(c) - arm.coriolis_times_qd(&q, &qd);
        assert!(c_err.amax() < 1e-12, "C qd error {c_err}");
        let qdd_echo: [f64; 3] = serde_json::from_value(states[1]["qdd"].clone()).expect("qdd");
        assert_eq!(qdd_echo, [0.1, 0.2, -0.3]);
    }

    #[test]
    fn reports_exactly_what_is_wrong() {
        // (input, the message's start: where, then serde's words)
        let cases = [
            ("not json", "expected ident at line 1 column 2"),
            // serde reads a struct from an array too, field by field.
            ("[1]", "[0]: invalid type: integer `1`, expected a sequence"),
            ("{}", "missing field `states`"),
            (
                r#"{"states": 3}"#,
                "states: invalid type: integer `3`, expected a sequence",
            ),
            (r#"{"states": [7]}"#, "states[0]: invalid type: integer `7`"),
            (
                r#"{"states": [{"q": [0,0,0], "qd": [0,0,0], "qdd": [0,0,0]},
                               {"qd": [0,0,0], "qdd": [0,0,0]}]}"#,
                "states[1]: missing field `q`",
            ),
            (
                r#"{"states": [{"q": [0,0], "qd": [0,0,0], "qdd": [0,0,0]}]}"#,
                "states[0].q: invalid length 2, expected an array of length 3",
            ),
            (
                r#"{"states": [{"q": [0,0,0], "qd": 1, "qdd": [0,0,0]}]}"#,
                "states[0].qd: invalid type: integer `1`, expected an array of length 3",
            ),
            (
                r#"{"states": [{"q": [0,0,0], "qd": [0,0,0], "qdd": [0,"x",0]}]}"#,
                "states[0].qdd[1]: invalid type: string \"x\", expected f64",
            ),
            (
                r#"{"states": [{"q": [0,0,0], "qd": [0,0,0], "qdd": [0,0,0], "qdd2": 1}]}"#,
                "states[0].qdd2: unknown field `qdd2`",
            ),
            (
                r#"{"state": []}"#,
                "state: unknown field `state`, expected `states` or `source`",
            ),
            (
                r#"{"states": [{"q": [0,0,0], "qd": [1e200,0,0], "qdd": [0,0,0]}]}"#,
                "states[0]: dynamics overflow f64",
            ),
        ];
        for (input, expected) in cases {
            let err = evaluate_states_json(input).expect_err(input);
            let msg = err.to_string();
            assert!(
                msg.starts_with(expected),
                "{input}: got {msg:?}, want {expected:?}"
            );
        }
    }
}
