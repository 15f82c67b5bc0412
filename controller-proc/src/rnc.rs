//! The robust nonlinear controller of eqs. (78)-(79), read as time-delay estimation (SPEC §2):
//! F^(t_k) = F(t_k - delta), with F measured from the applied voltage at every sample.

/// RNC estimator state of one joint: a fixed ring of the last `delay` measured uncertainties.
#[derive(Debug, Clone, PartialEq)]
pub struct Rnc {
    history: Box<[f64]>,
    samples_seen: u64,
}

impl Rnc {
    /// An estimator delaying by `delay_s` (s) at `rate_hz`, rounded to whole samples (at least 1).
    pub fn new(delay_s: f64, rate_hz: f64) -> Self {
        let delay = ((delay_s * rate_hz).round() as usize).max(1);
        Self {
            history: vec![0.0; delay].into_boxed_slice(),
            samples_seen: 0,
        }
    }

    /// Delay in samples.
    pub fn delay_samples(&self) -> usize {
        self.history.len()
    }

    /// F^ = F(t_k - delta) (V); 0 until that much history exists.
    #[inline]
    pub fn estimate(&self) -> f64 {
        if self.samples_seen < self.history.len() as u64 {
            0.0
        } else {
            // The slot about to be overwritten holds F from exactly `delay` samples ago.
            self.history[(self.samples_seen % self.history.len() as u64) as usize]
        }
    }

    /// Stores this sample's measured uncertainty F (V), computed from the applied voltage.
    #[inline]
    pub fn record(&mut self, measured_uncertainty: f64) {
        let slot = (self.samples_seen % self.history.len() as u64) as usize;
        self.history[slot] = measured_uncertainty;
        self.samples_seen += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn estimate_is_the_value_recorded_delay_samples_ago() {
        let mut r = Rnc::new(0.003, 1000.0);
        assert_eq!(r.delay_samples(), 3);
        for k in 0..20 {
            let expected = if k < 3 { 0.0 } else { (k - 3) as f64 };
            assert_eq!(r.estimate(), expected, "sample {k}");
            r.record(k as f64);
        }
    }

    #[test]
    fn delay_is_at_least_one_sample() {
        assert_eq!(Rnc::new(1e-6, 1000.0).delay_samples(), 1);
        assert_eq!(Rnc::new(0.001, 10_000.0).delay_samples(), 10);
    }
}
