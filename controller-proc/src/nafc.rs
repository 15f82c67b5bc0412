//! The nonlinear adaptive fuzzy controller (Sects. 3-4): F^ = p^ . zeta(e, edot), with p^
//! adapted by eqs. (41)-(43) and frozen while the voltage saturates.

use crate::fuzzy::{FuzzyEstimator, Memberships, RULES};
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
}

impl Nafc {
    /// A fresh estimator; `alpha` = gamma kp r^/kb^, `period_s` the control period Ts.
    pub fn new(fuzzy: FuzzyEstimator, alpha: f64, period_s: f64) -> Self {
        Self {
            fuzzy,
            params: [0.0; RULES],
            step_gain: period_s * alpha,
        }
    }

    /// F^ = p^ . zeta (eq. 22) at this sample's errors (V), with zeta (factorised) for
    /// [`Nafc::adapt`]; handed back rather than kept, so it stays in registers.
    #[inline]
    pub fn estimate(&self, err: &TrackingError) -> (f64, Memberships) {
        let zeta = self.fuzzy.memberships(err.e, err.edot);
        (zeta.weighted_sum(&self.params), zeta)
    }

    /// p^ += Ts alpha zeta s (eq. 41, Euler), applied after v is computed, used from the next
    /// sample; `zeta` is this sample's, from [`Nafc::estimate`].
    #[inline]
    pub fn adapt(&mut self, zeta: &Memberships, err: &TrackingError) {
        zeta.add_scaled_basis(self.step_gain * err.s, &mut self.params);
    }
}
