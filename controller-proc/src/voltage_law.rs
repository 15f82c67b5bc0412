//! The nominal voltage law of eqs. (12)-(16): feedback linearisation of the motor's electrical
//! equation alone, so it needs no knowledge of the manipulator's dynamics.

use shared_types::NominalModel;

/// Tracking errors of one joint at one sample.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TrackingError {
    /// e = q_d - q (rad).
    pub e: f64,
    /// edot = qd_d - qd (rad/s).
    pub edot: f64,
    /// Sliding variable s = edot + kp e (rad/s).
    pub s: f64,
}

/// The voltage a controller applies, after saturation (eqs. 14-15).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SaturatedVoltage {
    /// Applied voltage v = sat(u) (V).
    pub v: f64,
    /// Whether |u| reached u_max, so v = +/-u_max.
    pub saturated: bool,
}

/// u = R^ Ia + (kb^/r^)(qd_d + kp e) + F^ (eq. 16) for one joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VoltageLaw {
    /// The motor as the controller believes it to be.
    pub nominal: NominalModel,
    /// Position gain kp (1/s).
    pub kp: f64,
}

impl VoltageLaw {
    /// Errors of a joint at position `q` (rad), velocity `qd` (rad/s) against the desired
    /// `q_d` (rad) and `qd_d` (rad/s).
    #[inline]
    pub fn tracking_error(&self, q_d: f64, qd_d: f64, q: f64, qd: f64) -> TrackingError {
        let e = q_d - q;
        let edot = qd_d - qd;
        TrackingError {
            e,
            edot,
            s: edot + self.kp * e,
        }
    }

    /// The unsaturated command u (V) for current `ia` (A), desired velocity `qd_d` (rad/s),
    /// error `e` (rad) and uncertainty estimate `f_hat` (V).
    #[inline]
    pub fn command(&self, ia: f64, qd_d: f64, e: f64, f_hat: f64) -> f64 {
        self.nominal.resistance_ohm * ia
            + self.nominal.back_emf_over_gear_v_s_per_rad * (qd_d + self.kp * e)
            + f_hat
    }

    /// v = clamp(u, -u_max, u_max); saturated while |u| >= u_max.
    #[inline]
    pub fn saturate(&self, u: f64) -> SaturatedVoltage {
        let u_max = self.nominal.max_voltage_v;
        if u >= u_max {
            SaturatedVoltage {
                v: u_max,
                saturated: true,
            }
        } else if u <= -u_max {
            SaturatedVoltage {
                v: -u_max,
                saturated: true,
            }
        } else if u.is_nan() {
            // A NaN estimate must not reach the motor; hold zero and say it saturated.
            SaturatedVoltage {
                v: 0.0,
                saturated: true,
            }
        } else {
            SaturatedVoltage {
                v: u,
                saturated: false,
            }
        }
    }

    /// The estimate implied by the applied voltage (eqs. 57-58 with eq. 17's sign): while
    /// saturated, F^ = v - R^ Ia - (kb^/r^) qd (V).
    #[inline]
    pub fn implied_estimate(&self, v: f64, ia: f64, qd: f64) -> f64 {
        self.nominal.measured_uncertainty(v, ia, qd)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared_types::PAPER_MOTOR;

    fn law() -> VoltageLaw {
        VoltageLaw {
            nominal: NominalModel::new(&PAPER_MOTOR, 0.8),
            kp: 100.0,
        }
    }

    #[test]
    fn command_is_eq_16() {
        let l = law();
        let u = l.command(2.0, 0.5, 1e-3, 0.25);
        assert!((u - (1.28 * 2.0 + 13.0 * (0.5 + 0.1) + 0.25)).abs() < 1e-12);
    }

    #[test]
    fn saturation_clamps_at_u_max_and_flags_it() {
        let l = law();
        assert_eq!(
            l.saturate(12.0),
            SaturatedVoltage {
                v: 12.0,
                saturated: false
            }
        );
        assert_eq!(
            l.saturate(40.0),
            SaturatedVoltage {
                v: 40.0,
                saturated: true
            }
        );
        assert_eq!(
            l.saturate(-1e9),
            SaturatedVoltage {
                v: -40.0,
                saturated: true
            }
        );
        assert!(l.saturate(f64::NAN).saturated);
    }

    #[test]
    fn implied_estimate_reproduces_the_voltage() {
        let l = law();
        let (ia, qd, qd_d, e) = (3.0, 0.2, 0.3, 2e-4);
        let v = l.saturate(l.command(ia, qd_d, e, 99.0)).v;
        let f = l.implied_estimate(v, ia, qd);
        // With this F^ and the joint at qd = qd_d + kp e, eq. (16) gives v back.
        assert!((l.command(ia, qd, 0.0, f) - v).abs() < 1e-12);
    }
}
