//! The nonlinear adaptive fuzzy controller (Sects. 3-4): F^ = p^ . zeta(e, edot), with p^
//! adapted by eqs. (41)-(43) and frozen while the voltage saturates.

use crate::fuzzy::{FuzzyEstimator, RULES};
use crate::voltage_law::TrackingError;

/// NAFC estimator state of one joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Nafc {
    /// The fuzzy basis.
    pub fuzzy: FuzzyEstimator,
    /// Adaptive consequents p^ (V), one per rule; p^(0) = 0.
    pub params: [f64; RULES],
    /// Adaptation rate Ts * alpha, with alpha = gamma kp r^ / kb^ (eq. 43).
    step_gain: f64,
    basis: [f64; RULES],
}

impl Nafc {
    /// A fresh estimator; `alpha` = gamma kp r^/kb^, `period_s` the control period Ts.
    pub fn new(fuzzy: FuzzyEstimator, alpha: f64, period_s: f64) -> Self {
        Self {
            fuzzy,
            params: [0.0; RULES],
            step_gain: period_s * alpha,
            basis: [0.0; RULES],
        }
    }

    /// F^ = p^ . zeta (eq. 22) at this sample's errors (V); remembers zeta for [`Nafc::adapt`].
    #[inline]
    pub fn estimate(&mut self, err: &TrackingError) -> f64 {
        self.basis = self.fuzzy.basis(err.e, err.edot);
        let mut f = 0.0;
        for l in 0..RULES {
            f += self.params[l] * self.basis[l];
        }
        f
    }

    /// p^ += Ts alpha zeta s (eq. 41, Euler), applied after v is computed, used from the next sample.
    #[inline]
    pub fn adapt(&mut self, err: &TrackingError) {
        let g = self.step_gain * err.s;
        for l in 0..RULES {
            self.params[l] += g * self.basis[l];
        }
    }
}
