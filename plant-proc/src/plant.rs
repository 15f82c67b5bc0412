//! The electrically driven arm of SPEC §1: the 9-state derivative of eqs. (2)-(8), corrected,
//! integrated by classical RK4 at a fixed step with the voltage and disturbance held.

use crate::arm::{configured_arm, DhChain};
use crate::motor::MotorBank;
use nalgebra::{Matrix3, SVector, Vector3};
use shared_types::SessionConfig;

/// Plant state z = [q (rad), qd (rad/s), Ia (A)].
pub type State = SVector<f64, 9>;

/// The arm, its motors and the integrator's fixed step.
#[derive(Debug, Clone)]
pub struct Plant {
    /// Rigid-body model (eq. 1).
    pub arm: DhChain<3>,
    /// Joint motors.
    pub motors: MotorBank,
    /// Viscous friction fv per joint, tau_f = fv qd (N m s/rad).
    pub viscous_friction: Vector3<f64>,
    /// RK4 step h (s).
    pub step_s: f64,
    reflected_inertia: Matrix3<f64>,
    gear: Vector3<f64>,
}

/// The joint-space parts of a state.
#[inline]
pub fn split(z: &State) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
    (
        z.fixed_rows::<3>(0).into_owned(),
        z.fixed_rows::<3>(3).into_owned(),
        z.fixed_rows::<3>(6).into_owned(),
    )
}

/// A state from its parts.
#[inline]
pub fn join(q: &Vector3<f64>, qd: &Vector3<f64>, ia: &Vector3<f64>) -> State {
    let mut z = State::zeros();
    z.fixed_rows_mut::<3>(0).copy_from(q);
    z.fixed_rows_mut::<3>(3).copy_from(qd);
    z.fixed_rows_mut::<3>(6).copy_from(ia);
    z
}

impl Plant {
    /// The session's arm, motors, step and friction (`[plant]`).
    pub fn from_config(cfg: &SessionConfig) -> Self {
        Self::new(
            configured_arm(&cfg.plant.links),
            MotorBank {
                motors: std::array::from_fn(|j| cfg.plant.motors.motor(j)),
            },
            Vector3::from(cfg.plant.viscous_friction_n_m_s),
            cfg.plant.integration_step_s,
        )
    }

    /// A plant from its parts.
    pub fn new(
        arm: DhChain<3>,
        motors: MotorBank,
        viscous_friction: Vector3<f64>,
        step_s: f64,
    ) -> Self {
        Self {
            arm,
            reflected_inertia: motors.reflected_inertia(),
            gear: motors.gear_ratios(),
            motors,
            viscous_friction,
            step_s,
        }
    }

    /// Rest at `q0` with zero current (SPEC §3).
    pub fn rest_state(q0: &[f64; 3]) -> State {
        join(&Vector3::from(*q0), &Vector3::zeros(), &Vector3::zeros())
    }

    /// dz/dt for voltages `v` (V) and disturbance `phi` (V):
    /// (J r^-1 + r D) qdd = Km Ia - B r^-1 qd - r (C qd + g + tau_f), L dIa = v - R Ia - Kb r^-1 qd - phi.
    #[inline]
    pub fn derivative(&self, z: &State, v: &Vector3<f64>, phi: &Vector3<f64>) -> State {
        let (q, qd, ia) = split(z);
        let (d, n) = self.arm.mass_matrix_and_nonlinear_effects(&q, &qd);
        // Row j of (J r^-1 + r D) is divided by r_j: with gear ratios that differ, r D is not
        // symmetric, and Cholesky (which reads one triangle) would solve another system.
        let a = self.reflected_inertia + d;
        let load = n + self.viscous_friction.component_mul(&qd);
        let rhs = self.motors.drive_torque(&ia, &qd).component_div(&self.gear) - load;
        // A is symmetric positive definite (D is, J/r^2 > 0), so Cholesky always succeeds on a
        // physical state; a non-finite state falls back to NaN, which the caller reports.
        let qdd = a
            .cholesky()
            .map(|ch| ch.solve(&rhs))
            .unwrap_or_else(|| Vector3::repeat(f64::NAN));
        join(&qd, &qdd, &self.motors.current_rate(v, phi, &ia, &qd))
    }

    /// One classical RK4 step of length h with `v` and `phi` held.
    #[inline]
    pub fn rk4_step(&self, z: &State, v: &Vector3<f64>, phi: &Vector3<f64>) -> State {
        let h = self.step_s;
        let k1 = self.derivative(z, v, phi);
        let k2 = self.derivative(&(z + k1 * (h / 2.0)), v, phi);
        let k3 = self.derivative(&(z + k2 * (h / 2.0)), v, phi);
        let k4 = self.derivative(&(z + k3 * h), v, phi);
        z + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plant() -> Plant {
        Plant::from_config(&SessionConfig::default())
    }

    #[test]
    fn upright_rest_without_voltage_stays_at_rest() {
        let p = plant();
        let z = Plant::rest_state(&[0.0, std::f64::consts::FRAC_PI_2, 0.0]);
        let dz = p.derivative(&z, &Vector3::zeros(), &Vector3::zeros());
        let g = p.arm.gravity(&z.fixed_rows::<3>(0).into_owned());
        // qdd = -(J/r + r D)^-1 r g: zero where g is zero.
        for j in 0..3 {
            if g[j].abs() < 1e-9 {
                assert!(dz[3 + j].abs() < 1e-9, "joint {j}: {}", dz[3 + j]);
            }
            assert_eq!(dz[j], 0.0);
            assert_eq!(dz[6 + j], 0.0);
        }
    }

    #[test]
    fn current_responds_to_voltage_through_the_inductance() {
        let p = plant();
        let z = Plant::rest_state(&[0.0, 0.0, 0.0]);
        let dz = p.derivative(
            &z,
            &Vector3::new(1.0, 2.0, -3.0),
            &Vector3::new(0.0, 2.0, 0.0),
        );
        assert!((dz[6] - 1000.0).abs() < 1e-9);
        assert!(
            dz[7].abs() < 1e-9,
            "a 2 V disturbance cancels a 2 V command"
        );
        assert!((dz[8] + 3000.0).abs() < 1e-9);
    }

    #[test]
    fn joint_acceleration_solves_the_coupled_equation() {
        let p = plant();
        let z = join(
            &Vector3::new(0.3, 0.9, -0.4),
            &Vector3::new(0.2, -0.5, 1.1),
            &Vector3::new(1.0, 20.0, 5.0),
        );
        let dz = p.derivative(&z, &Vector3::zeros(), &Vector3::zeros());
        let (q, qd, ia) = split(&z);
        let qdd = dz.fixed_rows::<3>(3).into_owned();
        let r = 0.02;
        // (J/r) qdd + r tau_arm(q, qd, qdd) = Km Ia - (B/r) qd
        let tau = p.arm.inverse_dynamics(&q, &qd, &qdd);
        for j in 0..3 {
            let lhs = 0.0002 / r * qdd[j] + r * tau[j];
            let rhs = 0.26 * ia[j] - 0.001 / r * qd[j];
            assert!((lhs - rhs).abs() < 1e-9, "joint {j}: {lhs} vs {rhs}");
        }
    }

    /// Each joint's own gear ratio: eq. (6) holds row by row (r D alone is not symmetric).
    #[test]
    fn joint_acceleration_solves_the_coupled_equation_with_unequal_gears() {
        let base = plant();
        let gears = [0.017, 0.0166, 0.0248];
        let mut motors = base.motors;
        for (m, r) in motors.motors.iter_mut().zip(gears) {
            m.gear_ratio = r;
        }
        let p = Plant::new(base.arm, motors, Vector3::zeros(), base.step_s);
        let z = join(
            &Vector3::new(0.3, 0.9, -0.4),
            &Vector3::new(0.2, -0.5, 1.1),
            &Vector3::new(1.0, 20.0, 5.0),
        );
        let dz = p.derivative(&z, &Vector3::zeros(), &Vector3::zeros());
        let (q, qd, ia) = split(&z);
        let qdd = dz.fixed_rows::<3>(3).into_owned();
        let tau = p.arm.inverse_dynamics(&q, &qd, &qdd);
        for j in 0..3 {
            let r = gears[j];
            let lhs = 0.0002 / r * qdd[j] + r * tau[j];
            let rhs = 0.26 * ia[j] - 0.001 / r * qd[j];
            assert!((lhs - rhs).abs() < 1e-9, "joint {j}: {lhs} vs {rhs}");
        }
    }

    #[test]
    fn rk4_is_fourth_order() {
        // Global error of a free fall from a tilted pose, against a fine reference.
        let p0 = plant();
        let z0 = Plant::rest_state(&[0.2, 0.3, -0.5]);
        let run = |h: f64, steps: usize| {
            let mut p = p0.clone();
            p.step_s = h;
            let mut z = z0;
            let v = Vector3::new(1.0, 30.0, 5.0);
            for _ in 0..steps {
                z = p.rk4_step(&z, &v, &Vector3::zeros());
            }
            z
        };
        let reference = run(2.5e-5, 8000);
        let e1 = (run(1e-4, 2000) - reference).norm();
        let e2 = (run(2e-4, 1000) - reference).norm();
        let order = (e2 / e1).log2();
        assert!(
            order > 3.5 && order < 4.5,
            "observed order {order} ({e1:e}, {e2:e})"
        );
    }
}
