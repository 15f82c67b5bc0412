//! Plant-side faults: the disturbance voltages phi of eq. (8), as a schedule over integration steps.

use crate::arm::DhChain;
use nalgebra::{Matrix3, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use shared_types::config::{FaultConfig, JointSelector};
use shared_types::{SessionConfig, JOINTS};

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
            .filter_map(|f| match f {
                FaultConfig::StepDisturbance { joint, at_s, volts } => Some(StepDisturbance {
                    start_step: (at_s / h).round() as u64,
                    volts: Vector3::from_fn(|j, _| if joint.selects(j) { *volts } else { 0.0 }),
                }),
                _ => None,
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

/// One `sensor_noise` fault: its own seeded generator, so a noisy run repeats exactly.
#[derive(Debug, Clone)]
struct NoiseSource {
    joint: JointSelector,
    from_s: f64,
    std: [f64; 3],
    rng: ChaCha8Rng,
}

/// Gaussian measurement noise on what the plant publishes (its own state stays exact).
#[derive(Debug, Clone, Default)]
pub struct SensorNoise {
    sources: Vec<NoiseSource>,
}

impl SensorNoise {
    /// The `sensor_noise` faults of a session.
    pub fn from_config(cfg: &SessionConfig) -> Self {
        let sources = cfg
            .faults
            .iter()
            .filter_map(|f| match f {
                FaultConfig::SensorNoise {
                    joint,
                    at_s,
                    q_std_rad,
                    qd_std_rad_s,
                    ia_std_a,
                    seed,
                } => Some(NoiseSource {
                    joint: *joint,
                    from_s: *at_s,
                    std: [*q_std_rad, *qd_std_rad_s, *ia_std_a],
                    rng: ChaCha8Rng::seed_from_u64(*seed),
                }),
                _ => None,
            })
            .collect();
        Self { sources }
    }

    /// Adds this sample's noise to q (rad), qd (rad/s) and Ia (A) at time `t_s`.
    #[inline]
    pub fn apply(
        &mut self,
        t_s: f64,
        q: &mut [f64; JOINTS],
        qd: &mut [f64; JOINTS],
        ia: &mut [f64; JOINTS],
    ) {
        for src in &mut self.sources {
            if t_s < src.from_s {
                continue;
            }
            for j in 0..JOINTS {
                if !src.joint.selects(j) {
                    continue;
                }
                let n: [f64; 3] = std::array::from_fn(|_| StandardNormal.sample(&mut src.rng));
                q[j] += src.std[0] * n[0];
                qd[j] += src.std[1] * n[1];
                ia[j] += src.std[2] * n[2];
            }
        }
    }
}

/// The arm with a point mass `mass_kg` added at the origin of its last frame (the tool):
/// the last link's mass, centre of mass and inertia about it change by the parallel-axis rule.
pub fn with_tool_mass<const N: usize>(arm: &DhChain<N>, mass_kg: f64) -> DhChain<N> {
    let mut out = *arm;
    let last = &mut out.links[N - 1];
    let m = last.mass_kg;
    let c = last.com_m;
    let total = m + mass_kg;
    // The point mass sits at the frame's origin, so the new COM moves towards it.
    let new_c = c * (m / total);
    let shift = |mass: f64, r: Vector3<f64>| {
        mass * (Matrix3::identity() * r.norm_squared() - r * r.transpose())
    };
    last.inertia_kg_m2 = last.inertia_kg_m2 + shift(m, c - new_c) + shift(mass_kg, -new_c);
    last.mass_kg = total;
    last.com_m = new_c;
    out
}

/// A `payload` fault: the loaded arm and the integration step it applies from.
#[derive(Debug, Clone)]
pub struct PayloadChange<const N: usize> {
    /// First integration step with the payload, n >= round(t / h).
    pub start_step: u64,
    /// The arm carrying it.
    pub arm: DhChain<N>,
}

/// The first `payload` fault of a session, applied to `arm` (later ones add up).
pub fn payload_from_config(cfg: &SessionConfig, arm: &DhChain<3>) -> Option<PayloadChange<3>> {
    let h = cfg.plant.integration_step_s;
    let mut loads: Vec<(f64, f64)> = cfg
        .faults
        .iter()
        .filter_map(|f| match f {
            FaultConfig::Payload { at_s, mass_kg } => Some((*at_s, *mass_kg)),
            _ => None,
        })
        .collect();
    if loads.is_empty() {
        return None;
    }
    loads.sort_by(|a, b| a.0.total_cmp(&b.0));
    let total: f64 = loads.iter().map(|l| l.1).sum();
    if loads.len() > 1 {
        // Several payloads: the stack models the common case of one; they are merged at the first time.
        shared_types::errln!(
            "plant-proc: {} payload faults merged into one of {total} kg at {} s",
            loads.len(),
            loads[0].0
        );
    }
    Some(PayloadChange {
        start_step: (loads[0].0 / h).round() as u64,
        arm: with_tool_mass(arm, total),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::paper_arm;
    use nalgebra::Vector3 as V3;

    #[test]
    fn tool_mass_adds_its_weight_at_the_tool() {
        let arm = paper_arm();
        let loaded = with_tool_mass(&arm, 2.0);
        // Arm horizontal (q = 0): the extra gravity torque on joint 2 is m g times the reach
        // a2 + a3 = 1.69 m, on joint 3 it is m g a3.
        let q = V3::zeros();
        let dg = loaded.gravity(&q) - arm.gravity(&q);
        assert!((dg[1] - 2.0 * 9.81 * 1.69).abs() < 1e-9, "{dg}");
        assert!((dg[2] - 2.0 * 9.81 * 0.93).abs() < 1e-9, "{dg}");
        // And its inertia about joint 3's axis grows by m a3^2.
        let dd = loaded.mass_matrix(&q) - arm.mass_matrix(&q);
        assert!((dd[(2, 2)] - 2.0 * 0.93 * 0.93).abs() < 1e-9, "{dd}");
    }

    #[test]
    fn noise_is_seeded_and_only_on_selected_joints_after_its_start() {
        let cfg = SessionConfig::from_toml_str(
            "[[fault]]\nkind = \"sensor_noise\"\njoint = 2\nat_s = 0.5\nq_std_rad = 1e-3\nqd_std_rad_s = 1e-2\nseed = 9\n",
            "test",
        )
        .expect("valid");
        let draw = |t: f64| {
            let mut n = SensorNoise::from_config(&cfg);
            let (mut q, mut qd, mut ia) = ([0.0; 3], [0.0; 3], [0.0; 3]);
            n.apply(t, &mut q, &mut qd, &mut ia);
            (q, qd, ia)
        };
        assert_eq!(draw(0.1), ([0.0; 3], [0.0; 3], [0.0; 3]));
        let (q, qd, ia) = draw(0.6);
        assert_eq!((q[0], q[2], qd[0], ia[1]), (0.0, 0.0, 0.0, 0.0));
        assert!(q[1] != 0.0 && q[1].abs() < 1e-2 && qd[1] != 0.0);
        assert_eq!(draw(0.6), (q, qd, ia), "same seed, same noise");
    }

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
