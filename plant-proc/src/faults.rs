//! Plant-side faults: the disturbance voltages phi of eq. (8), as a schedule over integration steps.

use nalgebra::Vector3;
use shared_types::config::FaultConfig;
use shared_types::SessionConfig;

/// One step disturbance (eq. 80): `volts` on the selected joints from step `start_step` on.
#[derive(Debug, Clone, Copy, PartialEq)]
struct StepDisturbance {
    start_step: u64,
    volts: Vector3<f64>,
}

/// All disturbances of a session, evaluated per RK4 step.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DisturbanceSchedule {
    steps: Vec<StepDisturbance>,
}

impl DisturbanceSchedule {
    /// The `step_disturbance` faults of a session; a step applies from the first integration
    /// step that starts at or after its time, n >= round(t_phi / h) (SPEC §1).
    pub fn from_config(cfg: &SessionConfig) -> Self {
        let h = cfg.plant.integration_step_s;
        let steps = cfg
            .faults
            .iter()
            .map(|f| match f {
                FaultConfig::StepDisturbance { joint, at_s, volts } => StepDisturbance {
                    start_step: (at_s / h).round() as u64,
                    volts: Vector3::from_fn(|j, _| if joint.selects(j) { *volts } else { 0.0 }),
                },
            })
            .collect();
        Self { steps }
    }

    /// phi (V) during integration step `n`.
    #[inline]
    pub fn phi(&self, n: u64) -> Vector3<f64> {
        let mut phi = Vector3::zeros();
        for s in &self.steps {
            if n >= s.start_step {
                phi += s.volts;
            }
        }
        phi
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_starts_on_the_step_nearest_its_time_on_the_selected_joints() {
        let cfg = SessionConfig::from_toml_str(
            "[[fault]]\nkind = \"step_disturbance\"\njoint = 2\nat_s = 2.0\nvolts = 2.0\n\
             [[fault]]\nkind = \"step_disturbance\"\njoint = \"all\"\nat_s = 3.0\nvolts = -0.5\n",
            "test",
        )
        .expect("valid");
        let s = DisturbanceSchedule::from_config(&cfg);
        assert_eq!(s.phi(199_999), Vector3::zeros());
        assert_eq!(s.phi(200_000), Vector3::new(0.0, 2.0, 0.0));
        assert_eq!(s.phi(300_000), Vector3::new(-0.5, 1.5, -0.5));
    }
}
