//! Permanent-magnet DC motor nameplate (Table 4) and the nominal model the controllers use (eq. 11).

use serde::{Deserialize, Serialize};

/// Electrical and mechanical constants of one geared PM DC motor, in SI units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MotorParams {
    /// Armature resistance R (Ohm).
    pub resistance_ohm: f64,
    /// Back-emf constant Kb (V s/rad).
    pub back_emf_v_s_per_rad: f64,
    /// Torque constant Km (N m/A); Table 4 omits it, in SI it equals Kb.
    pub torque_constant_n_m_per_a: f64,
    /// Armature inductance L (H).
    pub inductance_h: f64,
    /// Rotor inertia J (kg m^2).
    pub rotor_inertia_kg_m2: f64,
    /// Viscous damping of the rotor B (N m s/rad).
    pub damping_n_m_s_per_rad: f64,
    /// Gear reduction r (joint rad per motor rad).
    pub gear_ratio: f64,
    /// Supply limit u_max (V): every command is clamped to +/- this.
    pub max_voltage_v: f64,
}

/// The three identical motors of the paper (Table 4; its column k = 500 is unused, SPEC §1).
pub const PAPER_MOTOR: MotorParams = MotorParams {
    resistance_ohm: 1.6,
    back_emf_v_s_per_rad: 0.26,
    torque_constant_n_m_per_a: 0.26,
    inductance_h: 0.001,
    rotor_inertia_kg_m2: 0.0002,
    damping_n_m_s_per_rad: 0.001,
    gear_ratio: 0.02,
    max_voltage_v: 40.0,
};

/// What a controller believes of its motor: R^, kb^ and r^ are the nameplate times
/// `estimate_ratio` (eq. 11). The plant uses the same model to report F and F - F^.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NominalModel {
    /// Estimated armature resistance R^ (Ohm).
    pub resistance_ohm: f64,
    /// Estimated back-emf constant over estimated gear ratio, kb^/r^ (V s/rad, joint side).
    pub back_emf_over_gear_v_s_per_rad: f64,
    /// Supply limit u_max (V).
    pub max_voltage_v: f64,
}

impl NominalModel {
    /// The nominal model for a motor whose every parameter is underestimated by `estimate_ratio`.
    pub fn new(motor: &MotorParams, estimate_ratio: f64) -> Self {
        let kb_hat = estimate_ratio * motor.back_emf_v_s_per_rad;
        let r_hat = estimate_ratio * motor.gear_ratio;
        Self {
            resistance_ohm: estimate_ratio * motor.resistance_ohm,
            back_emf_over_gear_v_s_per_rad: kb_hat / r_hat,
            max_voltage_v: motor.max_voltage_v,
        }
    }

    /// The lumped uncertainty F = v - R^ Ia - (kb^/r^) qd (V), eq. (13) seen through the nominal model.
    #[inline]
    pub fn measured_uncertainty(&self, v: f64, ia: f64, qd: f64) -> f64 {
        v - self.resistance_ohm * ia - self.back_emf_over_gear_v_s_per_rad * qd
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nominal_model_scales_the_nameplate() {
        let m = NominalModel::new(&PAPER_MOTOR, 0.8);
        assert!((m.resistance_ohm - 1.28).abs() < 1e-15);
        assert!((m.back_emf_over_gear_v_s_per_rad - 13.0).abs() < 1e-12);
        assert_eq!(m.measured_uncertainty(1.0, 0.0, 0.0), 1.0);
    }
}
