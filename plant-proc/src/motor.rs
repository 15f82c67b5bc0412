//! The geared PM DC motors of eqs. (2)-(5) and (8), one per joint, as the plant sees them.

use nalgebra::{Matrix3, Vector3};
use shared_types::MotorParams;

/// The three joint motors (all alike in the paper, but each may differ).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorBank {
    /// Per-joint motor constants.
    pub motors: [MotorParams; 3],
}

impl MotorBank {
    /// Rotor inertia reflected to the joint side, diag(J/r^2) (kg m^2): eq. (6)'s row j
    /// divided by r_j, which keeps the coupled system symmetric when the gear ratios differ.
    pub fn reflected_inertia(&self) -> Matrix3<f64> {
        Matrix3::from_diagonal(&Vector3::from_fn(|j, _| {
            let m = &self.motors[j];
            m.rotor_inertia_kg_m2 / (m.gear_ratio * m.gear_ratio)
        }))
    }

    /// Gear ratios r.
    pub fn gear_ratios(&self) -> Vector3<f64> {
        Vector3::from_fn(|j, _| self.motors[j].gear_ratio)
    }

    /// Motor torque at the joint side of eq. (6)'s second row, without the arm load:
    /// Km Ia - B r^-1 qd (N m).
    #[inline]
    pub fn drive_torque(&self, ia: &Vector3<f64>, qd: &Vector3<f64>) -> Vector3<f64> {
        Vector3::from_fn(|j, _| {
            let m = &self.motors[j];
            m.torque_constant_n_m_per_a * ia[j] - m.damping_n_m_s_per_rad / m.gear_ratio * qd[j]
        })
    }

    /// dIa/dt = (v - R Ia - Kb r^-1 qd - phi) / L (A/s), eq. (8) with the disturbance phi (V).
    #[inline]
    pub fn current_rate(
        &self,
        v: &Vector3<f64>,
        phi: &Vector3<f64>,
        ia: &Vector3<f64>,
        qd: &Vector3<f64>,
    ) -> Vector3<f64> {
        Vector3::from_fn(|j, _| {
            let m = &self.motors[j];
            (v[j]
                - m.resistance_ohm * ia[j]
                - m.back_emf_v_s_per_rad / m.gear_ratio * qd[j]
                - phi[j])
                / m.inductance_h
        })
    }
}
