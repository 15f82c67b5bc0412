//! Batch evaluation of the paper arm's rigid-body terms on states given as JSON, so the dynamics
//! can be compared against external tools (e.g. `tests/fixtures/dynamics.json`) from outside Rust.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use serde_json::Value;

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
    /// The input does not parse as JSON.
    #[error("input is not valid JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// The top level is not an object.
    #[error("top level: expected a JSON object with a \"states\" array")]
    NotAnObject,
    /// The top-level object has no `states` key.
    #[error("top level: missing \"states\"")]
    MissingStates,
    /// `states` is present but not an array.
    #[error("states: expected an array of objects")]
    StatesNotArray,
    /// An entry of `states` is not an object.
    #[error("states[{index}]: expected an object with q, qd and qdd")]
    StateNotObject {
        /// Position in `states`.
        index: usize,
    },
    /// A state lacks `q`, `qd` or `qdd`.
    #[error("states[{index}].{field}: missing")]
    MissingField {
        /// Position in `states`.
        index: usize,
        /// `q`, `qd` or `qdd`.
        field: &'static str,
    },
    /// A field is not an array.
    #[error("states[{index}].{field}: expected an array of 3 numbers")]
    NotAnArray {
        /// Position in `states`.
        index: usize,
        /// `q`, `qd` or `qdd`.
        field: &'static str,
    },
    /// A field has the wrong number of entries.
    #[error("states[{index}].{field}: expected 3 numbers, got {got}")]
    WrongLength {
        /// Position in `states`.
        index: usize,
        /// `q`, `qd` or `qdd`.
        field: &'static str,
        /// Number of entries found.
        got: usize,
    },
    /// An entry of a field is not a number.
    #[error("states[{index}].{field}[{element}]: expected a number, got {found}")]
    NotANumber {
        /// Position in `states`.
        index: usize,
        /// `q`, `qd` or `qdd`.
        field: &'static str,
        /// Position in the field.
        element: usize,
        /// The offending JSON value.
        found: String,
    },
    /// The inputs are so large that some output overflowed f64 (JSON cannot carry inf/NaN).
    #[error("states[{index}]: dynamics overflow f64 (inputs too large)")]
    NonFinite {
        /// Position in `states`.
        index: usize,
    },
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

fn field3(
    state: &serde_json::Map<String, Value>,
    index: usize,
    field: &'static str,
) -> Result<[f64; 3], DynamicsInputError> {
    let value = state
        .get(field)
        .ok_or(DynamicsInputError::MissingField { index, field })?;
    let items = value
        .as_array()
        .ok_or(DynamicsInputError::NotAnArray { index, field })?;
    if items.len() != 3 {
        return Err(DynamicsInputError::WrongLength {
            index,
            field,
            got: items.len(),
        });
    }
    let mut out = [0.0; 3];
    for (element, (slot, item)) in out.iter_mut().zip(items).enumerate() {
        *slot = item
            .as_f64()
            .ok_or_else(|| DynamicsInputError::NotANumber {
                index,
                field,
                element,
                found: shared_types::input::elide(&item.to_string()),
            })?;
    }
    Ok(out)
}

/// Evaluate `paper_arm()` on every `states[i]` (`q` rad, `qd` rad/s, `qdd` rad/s^2; other keys
/// ignored) and return pretty JSON with `mass_matrix` (kg m^2), `coriolis_times_qd`, `gravity`
/// and `tau` (N m) added.
pub fn evaluate_states_json(input: &str) -> Result<String, DynamicsInputError> {
    let doc: Value = serde_json::from_str(input)?;
    let top = doc.as_object().ok_or(DynamicsInputError::NotAnObject)?;
    let states = top
        .get("states")
        .ok_or(DynamicsInputError::MissingStates)?
        .as_array()
        .ok_or(DynamicsInputError::StatesNotArray)?;
    let arm = paper_arm();
    let mut out = Vec::with_capacity(states.len());
    for (index, state) in states.iter().enumerate() {
        let state = state
            .as_object()
            .ok_or(DynamicsInputError::StateNotObject { index })?;
        let q = field3(state, index, "q")?;
        let qd = field3(state, index, "qd")?;
        let qdd = field3(state, index, "qdd")?;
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

    #[test]
    fn evaluates_states_and_ignores_extra_keys() {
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
        let cases = [
            ("not json", "input is not valid JSON"),
            ("[1]", "top level: expected a JSON object"),
            ("{}", "top level: missing \"states\""),
            (r#"{"states": 3}"#, "states: expected an array"),
            (r#"{"states": [7]}"#, "states[0]: expected an object"),
            (
                r#"{"states": [{"q": [0,0,0], "qd": [0,0,0], "qdd": [0,0,0]},
                               {"qd": [0,0,0], "qdd": [0,0,0]}]}"#,
                "states[1].q: missing",
            ),
            (
                r#"{"states": [{"q": [0,0], "qd": [0,0,0], "qdd": [0,0,0]}]}"#,
                "states[0].q: expected 3 numbers, got 2",
            ),
            (
                r#"{"states": [{"q": [0,0,0], "qd": 1, "qdd": [0,0,0]}]}"#,
                "states[0].qd: expected an array of 3 numbers",
            ),
            (
                r#"{"states": [{"q": [0,0,0], "qd": [0,0,0], "qdd": [0,"x",0]}]}"#,
                "states[0].qdd[1]: expected a number, got \"x\"",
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
