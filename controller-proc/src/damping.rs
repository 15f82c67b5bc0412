//! The robust law's current feedback: the share of R^ Ia that keeps the current loop damped,
//! from the motor's resistance and inductance identified online (docs/model.md).
//!
//! The voltage law (16) feeds back R^ Ia, and the loop through the motor's electrical equation
//! stays damped only while the true R exceeds the fed-back resistance by about kp L. A motor
//! whose R is near or below R^ limit-cycles under the paper's law. So the robust law
//! identifies R and L from its own joint's current and velocity and its own applied voltage,
//! and feeds back `R_fb = clamp(R - c kp L, floor R^, R^)` instead of R^: the paper's law on a
//! motor with damping to spare, less current feedback where the damping is short.

/// Least-squares identification of one motor's electrical equation from consecutive samples.
///
/// Over one control period the voltage v is held (ZOH) and the velocity changes little, so
/// `L dIa/dt = v - phi - R Ia - (Kb/r) qd` (eq. 8) gives exactly
/// `v_{k-1} = R Ia_{k-1} + Lambda (Ia_k - Ia_{k-1}) + (Kb/r) qd_{k-1/2} + phi` with
/// `Lambda = R / (1 - exp(-R Ts / L))` (about L / Ts at high rates). Differencing two such
/// periods removes the unknown disturbance phi (the paper's step, eq. 80, and any offset of
/// the supply), leaving three parameters (R, Lambda, Kb/r) for recursive least squares on
/// regressors that are all the plant's own signals, never the command: in closed loop the
/// command follows the current, and a regression on both could not tell them apart. Then
/// `L = R Ts / -ln(1 - R / Lambda)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ElectricalIdentifier {
    /// The estimate (R (Ohm), Lambda (Ohm), Kb/r (V s/rad)).
    theta: [f64; 3],
    /// The covariance of the estimate (symmetric).
    p: [[f64; 3]; 3],
    /// Control period Ts (s).
    period_s: f64,
    /// 1 / Ts (Hz).
    rate_hz: f64,
    /// The last two samples, newest first: Ia (A), qd (rad/s) and the voltage applied over the
    /// period each started (V).
    ia_a: [f64; 2],
    /// See `ia_a`.
    qd_rad_s: [f64; 2],
    /// See `ia_a`.
    v: [f64; 2],
    /// Consecutive valid samples so far, up to 2: how much of the history holds.
    chain: u8,
    /// Time of the last sample seen (s).
    last_t_s: f64,
    /// Samples taken since the last update.
    since_update: u32,
    /// Updates so far.
    pub updates: u64,
}

/// Initial covariance: the estimate starts at the nominal motor and moves freely.
const P0: f64 = 1e10;

/// A residual beyond this (V) counts only this much: the one difference that spans a step of
/// the disturbance (2 V in eq. 80) then moves the estimate no more than any other.
const RESIDUAL_CLIP_V: f64 = 0.05;

/// One update per this many samples: R and L are constants, and a quarter of the samples
/// identify them within a second at 1 kHz while keeping the robust law's compute near the
/// paper's law's.
const SAMPLES_PER_UPDATE: u32 = 4;

impl ElectricalIdentifier {
    /// An identifier starting from a motor of resistance `r_ohm`, inductance `l_h` and
    /// back-emf over gear `kb_over_r_v_s_per_rad`, sampled every `period_s`.
    pub fn new(r_ohm: f64, l_h: f64, kb_over_r_v_s_per_rad: f64, period_s: f64) -> Self {
        let lambda = r_ohm / (1.0 - (-r_ohm * period_s / l_h).exp());
        Self {
            theta: [r_ohm, lambda, kb_over_r_v_s_per_rad],
            p: [[P0, 0.0, 0.0], [0.0, P0, 0.0], [0.0, 0.0, P0]],
            period_s,
            rate_hz: 1.0 / period_s,
            ia_a: [0.0; 2],
            qd_rad_s: [0.0; 2],
            v: [0.0; 2],
            chain: 0,
            last_t_s: f64::NAN,
            since_update: 0,
            updates: 0,
        }
    }

    /// Takes the sample at `t_s` (current `ia_a`, velocity `qd_rad_s`), the one after the
    /// period in which the voltage last passed to [`Self::applied`] was held. A gap in the
    /// samples (one missed, or an outage, flagged by `valid = false`) starts the chain again.
    /// True when the sample updated the estimate.
    #[inline]
    pub fn observe(&mut self, t_s: f64, ia_a: f64, qd_rad_s: f64, valid: bool) -> bool {
        let consecutive = ((t_s - self.last_t_s) * self.rate_hz - 1.0).abs() < 1e-6;
        self.last_t_s = t_s;
        if !(valid && consecutive && ia_a.is_finite() && qd_rad_s.is_finite()) {
            self.chain = 0;
            return false;
        }
        self.since_update += 1;
        let mut updated = false;
        if self.chain == 2 && self.since_update >= SAMPLES_PER_UPDATE {
            let ([i1, i2], [_, q2], [v1, v2]) = (self.ia_a, self.qd_rad_s, self.v);
            // Periods 2->1 and 1->now, each v = R Ia + Lambda dIa + (Kb/r) qd_mid + phi.
            let phi = [i1 - i2, (ia_a - i1) - (i1 - i2), 0.5 * (qd_rad_s - q2)];
            updated = self.update(phi, v1 - v2);
            self.since_update = 0;
        }
        self.ia_a = [ia_a, self.ia_a[0]];
        self.qd_rad_s = [qd_rad_s, self.qd_rad_s[0]];
        self.v = [f64::NAN, self.v[0]];
        self.chain = (self.chain + 1).min(2);
        updated
    }

    /// The voltage applied over the period that starts at the last observed sample (V).
    #[inline]
    pub fn applied(&mut self, v: f64) {
        self.v[0] = v;
    }

    /// One recursive least-squares step with regressor `phi` and measurement `y`, the
    /// residual clipped at [`RESIDUAL_CLIP_V`].
    #[inline]
    fn update(&mut self, phi: [f64; 3], y: f64) -> bool {
        if !y.is_finite() {
            return false;
        }
        let p = &self.p;
        let pphi = [0, 1, 2].map(|i| p[i][0] * phi[0] + p[i][1] * phi[1] + p[i][2] * phi[2]);
        let denom = 1.0 + phi[0] * pphi[0] + phi[1] * pphi[1] + phi[2] * pphi[2];
        let predicted = self.theta[0] * phi[0] + self.theta[1] * phi[1] + self.theta[2] * phi[2];
        let residual = (y - predicted).clamp(-RESIDUAL_CLIP_V, RESIDUAL_CLIP_V);
        let inv = 1.0 / denom;
        let gain = pphi.map(|x| x * inv);
        for (theta, g) in self.theta.iter_mut().zip(gain) {
            *theta += g * residual;
        }
        // P stays symmetric: one triangle computed, mirrored.
        for (i, g) in gain.into_iter().enumerate() {
            for (j, pj) in pphi.into_iter().enumerate().skip(i) {
                let pij = self.p[i][j] - g * pj;
                self.p[i][j] = pij;
                self.p[j][i] = pij;
            }
        }
        self.updates += 1;
        true
    }

    /// The identified (R (Ohm), L (H)), or `None` while the estimate is not a passive motor
    /// (0 < R < Lambda).
    #[inline]
    pub fn motor(&self) -> Option<(f64, f64)> {
        let [r, lambda, _] = self.theta;
        if !(r > 0.0 && lambda > r) {
            return None;
        }
        Some((r, r * self.period_s / -(1.0 - r / lambda).ln()))
    }
}

/// Identification updates between two refreshes of `R_fb` (the first update refreshes it).
const REFRESH_UPDATES: u64 = 4;

/// The robust law's current feedback `R_fb` (see the module).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DampedFeedback {
    /// The motor's identification.
    pub identifier: ElectricalIdentifier,
    /// R^ (Ohm): the most fed back.
    pub nominal_ohm: f64,
    /// The least fed back (Ohm).
    pub floor_ohm: f64,
    /// c kp (1/s): the excess resistance kept is this times L.
    pub excess_per_henry: f64,
    /// The resistance fed back now (Ohm).
    feedback_ohm: f64,
}

impl DampedFeedback {
    /// The feedback of a motor whose identification starts at `identifier`, feeding back at
    /// most `nominal_ohm` (R^) and at least `floor_ohm`, keeping `excess_per_henry` x L; until
    /// the first update it is the starting motor's.
    pub fn new(
        identifier: ElectricalIdentifier,
        nominal_ohm: f64,
        floor_ohm: f64,
        excess_per_henry: f64,
    ) -> Self {
        let mut fb = Self {
            identifier,
            nominal_ohm,
            floor_ohm,
            excess_per_henry,
            feedback_ohm: nominal_ohm,
        };
        fb.refresh();
        fb
    }

    /// R_fb from the identified motor, kept while the estimate is not a passive motor.
    fn refresh(&mut self) {
        if let Some((r, l)) = self.identifier.motor() {
            let r_fb = r - self.excess_per_henry * l;
            if r_fb.is_finite() {
                self.feedback_ohm = r_fb.clamp(self.floor_ohm, self.nominal_ohm);
            }
        }
    }

    /// Takes this sample and gives the resistance to feed back at it (Ohm).
    #[inline]
    pub fn observe(&mut self, t_s: f64, ia_a: f64, qd_rad_s: f64, valid: bool) -> f64 {
        let updated = self.identifier.observe(t_s, ia_a, qd_rad_s, valid);
        // R and L change slowly; the logarithm behind L is taken every few updates.
        if updated && self.identifier.updates % REFRESH_UPDATES == 1 {
            self.refresh();
        }
        self.feedback_ohm
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A motor held against a spring-free load, driven by a varied voltage in closed loop
    /// with a current feedback, integrated finely between samples.
    #[test]
    fn the_identifier_finds_r_and_l_of_a_motor_in_closed_loop_under_a_step() {
        let (r, l, kbr) = (1.21, 1.3e-3, 0.3);
        for rate in [1_000.0, 10_000.0] {
            let ts = 1.0 / rate;
            // Starts from a motor 20 % off in every constant.
            let mut id = ElectricalIdentifier::new(0.8 * 1.6, 0.8e-3, 0.8 * kbr, ts);
            let (mut ia, mut qd) = (0.0, 0.0);
            let steps = 200;
            let h = ts / steps as f64;
            for k in 0..(rate as usize) {
                let t = k as f64 * ts;
                id.observe(t, ia, qd, true);
                let phi = if t > 0.5 { 2.0 } else { 0.0 };
                let v = (1.0 * ia + 3.0 * (7.0 * t).sin() + (31.0 * t).cos()).clamp(-40.0, 40.0);
                id.applied(v);
                for _ in 0..steps {
                    // a joint of inertia 0.05 kg m^2 through Km/r = 0.3 N m/A
                    let did = (v + phi - r * ia - kbr * qd) / l;
                    let dqd = 0.3 * ia / 0.05 - 0.5 * qd;
                    ia += h * did;
                    qd += h * dqd;
                }
            }
            let (r_id, l_id) = id.motor().expect("a passive motor");
            assert!((r_id / r - 1.0).abs() < 0.01, "{rate} Hz: R {r_id}");
            // The velocity's change within a period, which the midpoint leaves out, costs L
            // a few percent at 1 kHz.
            assert!((l_id / l - 1.0).abs() < 0.05, "{rate} Hz: L {l_id}");
        }
    }

    #[test]
    fn a_gap_in_the_samples_starts_the_chain_again_and_feedback_stays_in_its_bounds() {
        let mut fb = DampedFeedback::new(
            ElectricalIdentifier::new(1.28, 0.8e-3, 1.0, 1e-4),
            1.28,
            0.32,
            300.0,
        );
        // Nothing identified yet: R^ - c kp L^ of the starting motor.
        let r0 = fb.observe(0.0, 0.0, 0.0, true);
        assert!((r0 - (1.28 - 300.0 * 0.8e-3)).abs() < 1e-9, "{r0}");
        fb.identifier.applied(1.0);
        fb.observe(1e-4, 0.1, 0.0, true);
        fb.identifier.applied(2.0);
        // A skipped sample: no update from the pair across the gap.
        fb.observe(3e-4, 0.3, 0.0, true);
        assert_eq!(fb.identifier.updates, 0);
        assert!(fb.feedback_ohm >= 0.32 && fb.feedback_ohm <= 1.28);
    }
}
