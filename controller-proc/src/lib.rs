//! Per-joint voltage controllers of Fateh & Khorashadizadeh: NAFC, RNC and the uncompensated
//! baseline behind one interface. A controller sees only its own joint's sample; it never
//! needs the manipulator's dynamics, which is the paper's point.

pub mod damping;
pub mod fuzzy;
pub mod nafc;
pub mod rnc;
pub mod run_loop;
pub mod voltage_law;

use damping::{DampedFeedback, ElectricalIdentifier};
use fuzzy::{FuzzyEstimator, RULES};
use nafc::{Nafc, RobustLaw, ShapeGuard};
use rnc::Rnc;
use shared_types::config::{Adaptation, ControllerKind};
use shared_types::{DesiredTrajectory, JointReference, SessionConfig, PAPER_MOTOR};
use voltage_law::{TrackingError, VoltageLaw};

/// The sampled state of one joint at t_k.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointSample {
    /// Sample time t_k (s).
    pub t_s: f64,
    /// Joint position q (rad).
    pub q_rad: f64,
    /// Joint velocity qd (rad/s).
    pub qd_rad_s: f64,
    /// Armature current Ia (A).
    pub ia_a: f64,
    /// Whether the plant flags recovery from an outage (`SAMPLE_RECOVERING`).
    pub recovering: bool,
    /// The external reference the plant forwards (`SAMPLE_REFERENCE`): q_d (rad), qd_d
    /// (rad/s); without it the controller computes its trajectory at t_k itself.
    pub reference: Option<(f64, f64)>,
}

/// What a controller answers to one sample.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointOutput {
    /// Applied voltage v = sat(u) (V).
    pub voltage_v: f64,
    /// Uncertainty estimate F^ held with this command (V).
    pub f_hat_v: f64,
    /// Whether the voltage saturated at +/-u_max.
    pub saturated: bool,
    /// Tracking error at this sample.
    pub tracking_error: TrackingError,
}

/// The uncertainty estimator completing the voltage law.
#[derive(Debug, Clone, PartialEq)]
pub enum Estimator {
    /// Adaptive fuzzy estimate (NAFC).
    Nafc(Nafc),
    /// Time-delay estimate (RNC).
    Rnc(Rnc),
    /// F^ = 0.
    None,
}

/// A recovery reference after an outage: the joint re-enters the desired trajectory from
/// where it is, instead of being thrown at it.
///
/// When a controller comes back from an outage (stalled, stopped, restarted), its joint has
/// drifted from q_d under the held or zeroed voltage. Asked to close that error at once, the
/// voltage law saturates, and at 1 kHz the saturated NAFC falls into its +/-40 V limit cycle
/// and never comes out. So the reference becomes q_d - delta, where delta starts at the
/// measured offset (position and velocity) and goes to zero, with its first and second
/// derivatives, over `duration_s` (a quintic, the same family as the paper's move): the
/// tracking error starts at zero, and the removal of the offset is a smooth, bounded demand.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reentry {
    /// Sample time it started (s).
    pub t0_s: f64,
    /// delta(0) = q_d - q at the start (rad).
    pub offset_rad: f64,
    /// delta'(0) = qd_d - qd at the start (rad/s).
    pub offset_rate_rad_s: f64,
    /// Time over which delta goes to zero (s).
    pub duration_s: f64,
    /// Whether the NAFC adapts meanwhile: after an outage it does, since the uncertainty
    /// moved with the arm (frozen at the old one, the error grew to 30 times a clean run's in
    /// a 0.05 s stall's re-entry); out of a limit cycle it does not, since the parameters were
    /// just reset (adapting, the paper's step at 1 kHz saturated on 6.9 % instead of 3.3 %).
    pub adapting: bool,
}

impl Reentry {
    /// delta and its rate at sample time `t` (s); zero once the re-entry is over.
    #[inline]
    pub fn offset(&self, t: f64) -> (f64, f64) {
        let tt = self.duration_s;
        let s = ((t - self.t0_s) / tt).clamp(0.0, 1.0);
        let (s2, s3) = (s * s, s * s * s);
        // h1 carries delta(0), h2 delta'(0); both vanish with two derivatives at s = 1.
        let h1 = 1.0 - 10.0 * s3 + 15.0 * s3 * s - 6.0 * s3 * s2;
        let h1d = -30.0 * s2 + 60.0 * s3 - 30.0 * s3 * s;
        let h2 = s - 6.0 * s3 + 8.0 * s3 * s - 3.0 * s3 * s2;
        let h2d = 1.0 - 18.0 * s2 + 32.0 * s3 - 15.0 * s3 * s;
        let a = self.offset_rad;
        let b = self.offset_rate_rad_s * tt;
        (a * h1 + b * h2, (a * h1d + b * h2d) / tt)
    }

    /// Whether it is over at sample time `t` (s).
    #[inline]
    pub fn is_over(&self, t: f64) -> bool {
        t >= self.t0_s + self.duration_s
    }
}

/// One joint's decentralised controller: desired trajectory, voltage law and estimator.
#[derive(Debug, Clone, PartialEq)]
pub struct JointController {
    /// 0-based joint index.
    pub joint: usize,
    /// This joint's desired trajectory at the samples.
    pub reference: JointReference,
    /// Eq. (16).
    pub law: VoltageLaw,
    /// F^.
    pub estimator: Estimator,
    /// The recovery reference in force after an outage, if any.
    pub reentry: Option<Reentry>,
    /// The limit-cycle breaker; `None` runs the paper's law alone.
    pub limit_cycle: Option<LimitCycleBreaker>,
    /// Saturation of the last 64 commands, newest in bit 0.
    pub recent_saturation: u64,
    /// Updates since the start, for the 64-sample marks.
    pub updates: u64,
    /// The NAFC's shape during recovery; `None` for other controllers or when turned off.
    pub shape_guard: Option<ShapeGuard>,
    /// The robust law's current feedback, from the motor identified online; `None` feeds
    /// back R^ Ia as eq. (16) does.
    pub damping: Option<DampedFeedback>,
}

/// Samples between a controller's marks (the limit-cycle breaker's tracking parameters, the
/// shape guard's settled shape): the width of `recent_saturation`, so that "no saturation
/// since the last mark" is that one word at zero.
pub const MARK_SAMPLES: u64 = u64::BITS as u64;

/// Saturated commands among the last 64 that make a saturating window: a tracking NAFC
/// saturates on none (the clean runs here: 0 of 5000), the +/-40 V limit cycle on about half.
pub const LIMIT_CYCLE_SATURATED: u32 = 16;

/// How long saturating windows must follow each other before they are a limit cycle (s). A
/// start transient from q0 = 0 at 10 kHz saturates in two windows (13 ms) and decays; the
/// paper's law's limit cycles at 1-5 kHz saturate in every window for seconds. 0.2 s is also
/// 1 % of a 5 s run's samples at 25 % saturation, so it fires in no run the campaign's
/// verdict calls tracking.
pub const LIMIT_CYCLE_PERSIST_S: f64 = 0.2;

/// A saturating span whose latest window's peak |e| has fallen below this share of the
/// span's largest is a transient that decays, not a limit cycle.
pub const LIMIT_CYCLE_UNDECAYED: f64 = 0.5;

/// Tells a sustained limit cycle at +/-u_max (saturation in every window, |e| not decaying)
/// from a start transient (saturation that decays), and breaks only the former: the
/// parameters go back to the mean of the last ones that tracked and the joint re-enters the
/// trajectory from where it is, with its adaptation frozen. It acts at the 64-sample marks
/// only, so until it fires the commands are the paper's law to the bit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LimitCycleBreaker {
    /// Re-entry time after a break (s).
    pub reentry_s: f64,
    /// Consecutive saturating windows that make [`LIMIT_CYCLE_PERSIST_S`] at this rate.
    windows_needed: u32,
    /// Peak |e| in the window under way (rad).
    window_peak_error_rad: f64,
    /// Saturating windows in a row so far.
    saturating_windows: u32,
    /// Largest window peak |e| of that span (rad).
    span_peak_error_rad: f64,
    /// Adaptive parameters at the last two marks with no saturation in the 64 commands
    /// before them (older, newer): what a break restores. The older one, because the
    /// adaptation is already pumping the parameters apart in the samples before the first
    /// saturation.
    tracking_parameters: ([f64; RULES], [f64; RULES]),
    /// Breaks so far.
    pub reentries: u64,
}

impl LimitCycleBreaker {
    /// A breaker for a controller sampling at `rate_hz`, re-entering over `reentry_s`.
    pub fn new(reentry_s: f64, rate_hz: f64) -> Self {
        let windows = (LIMIT_CYCLE_PERSIST_S * rate_hz / MARK_SAMPLES as f64).ceil();
        Self {
            reentry_s,
            windows_needed: (windows as u32).max(1),
            window_peak_error_rad: 0.0,
            saturating_windows: 0,
            span_peak_error_rad: 0.0,
            tracking_parameters: ([0.0; RULES], [0.0; RULES]),
            reentries: 0,
        }
    }

    /// Follows one sample's tracking error (rad).
    #[inline]
    pub fn observe(&mut self, e_rad: f64) {
        self.window_peak_error_rad = self.window_peak_error_rad.max(e_rad.abs());
    }

    /// Closes a window at a mark, given the saturation of its 64 commands and the adaptive
    /// parameters now; returns the parameters to restore when the window completes a
    /// sustained limit cycle.
    #[inline]
    pub fn mark(&mut self, saturation: u64, params: &[f64; RULES]) -> Option<[f64; RULES]> {
        let peak = std::mem::take(&mut self.window_peak_error_rad);
        if saturation == 0 {
            self.tracking_parameters = (self.tracking_parameters.1, *params);
        }
        if saturation.count_ones() < LIMIT_CYCLE_SATURATED {
            self.saturating_windows = 0;
            self.span_peak_error_rad = 0.0;
            return None;
        }
        self.saturating_windows += 1;
        self.span_peak_error_rad = self.span_peak_error_rad.max(peak);
        let sustained = self.saturating_windows >= self.windows_needed
            && peak >= LIMIT_CYCLE_UNDECAYED * self.span_peak_error_rad;
        if !sustained {
            return None;
        }
        self.saturating_windows = 0;
        self.span_peak_error_rad = 0.0;
        self.reentries += 1;
        // Every rule gets the mean of the last parameters that tracked: F^ then no longer
        // switches with the sign of edot, which is what drives the cycle.
        let mean = self.tracking_parameters.0.iter().sum::<f64>() / RULES as f64;
        Some([mean; RULES])
    }
}

impl JointController {
    /// The controller the session configures for `joint` (0-based).
    pub fn from_config(cfg: &SessionConfig, joint: usize) -> Self {
        let c = &cfg.controller;
        let nominal = c.nominal_model();
        let estimator = match c.kind {
            ControllerKind::Nafc => {
                // alpha = gamma kp r^ / kb^ (eq. 43)
                let r_hat = c.estimate_ratio * PAPER_MOTOR.gear_ratio;
                let kb_hat = c.estimate_ratio * PAPER_MOTOR.back_emf_v_s_per_rad;
                let alpha = c.nafc.gamma * c.kp * r_hat / kb_hat;
                let fuzzy = FuzzyEstimator::new(c.nafc.k1, c.nafc.k2, c.nafc.sigma);
                Estimator::Nafc(match c.nafc.adaptation {
                    Adaptation::Paper => Nafc::new(fuzzy, alpha, cfg.period_s()),
                    Adaptation::Robust => {
                        let r = &c.nafc.robust;
                        // The per-sample step of the reference rate, and the derivative
                        // action's bound in proportion to the rate (a sampled loop tolerates
                        // derivative gain in proportion to 1/Ts).
                        let mut n = Nafc::new(fuzzy, alpha, 1.0 / r.reference_rate_hz);
                        n.robust = Some(RobustLaw::new(
                            r.dead_zone_rad_s,
                            r.shape_bound_v * cfg.rate_hz / r.reference_rate_hz,
                            r.projection_boundary,
                        ));
                        n
                    }
                })
            }
            ControllerKind::Rnc => Estimator::Rnc(Rnc::new(c.rnc.delay_s, cfg.rate_hz)),
            ControllerKind::None => Estimator::None,
        };
        Self {
            joint,
            reference: JointReference::new(
                &DesiredTrajectory::from_config(cfg),
                joint,
                cfg.period_s(),
            ),
            law: VoltageLaw { nominal, kp: c.kp },
            estimator,
            reentry: None,
            limit_cycle: (c.limit_cycle_reentry && c.reentry_s > 0.0)
                .then(|| LimitCycleBreaker::new(c.reentry_s, cfg.rate_hz)),
            recent_saturation: 0,
            updates: 0,
            shape_guard: (c.shape_guard && c.kind == ControllerKind::Nafc)
                .then(ShapeGuard::default),
            damping: (c.kind == ControllerKind::Nafc && c.nafc.adaptation == Adaptation::Robust)
                .then(|| {
                    let r = &c.nafc.robust;
                    let l_hat = c.estimate_ratio * PAPER_MOTOR.inductance_h;
                    DampedFeedback::new(
                        ElectricalIdentifier::new(
                            nominal.resistance_ohm,
                            l_hat,
                            nominal.back_emf_over_gear_v_s_per_rad,
                            cfg.period_s(),
                        ),
                        nominal.resistance_ohm,
                        r.min_resistance_share * nominal.resistance_ohm,
                        r.damping_factor_at(cfg.rate_hz) * c.kp,
                    )
                }),
        }
    }

    /// Computes this sample's command and advances the estimator; allocates nothing.
    #[inline]
    pub fn update(&mut self, s: &JointSample) -> JointOutput {
        let (q_d, qd_d) = self.desired(s);
        let err = self.law.tracking_error(q_d, qd_d, s.q_rad, s.qd_rad_s);
        let (f_hat, zeta) = match &self.estimator {
            Estimator::Nafc(n) => {
                let (f, z) = n.estimate(&err);
                (f, Some(z))
            }
            Estimator::Rnc(r) => (r.estimate(), None),
            Estimator::None => (0.0, None),
        };
        // The robust law feeds back R_fb Ia: in eq. (16)'s terms, F^ less (R^ - R_fb) Ia.
        let f_hat = match &mut self.damping {
            Some(d) => {
                let r_fb = d.observe(s.t_s, s.ia_a, s.qd_rad_s, !s.recovering);
                f_hat - (d.nominal_ohm - r_fb) * s.ia_a
            }
            None => f_hat,
        };
        let u = self.law.command(s.ia_a, qd_d, err.e, f_hat);
        let sat = self.law.saturate(u);
        if let Some(d) = &mut self.damping {
            d.identifier.applied(sat.v);
        }
        let f_hat = if sat.saturated {
            self.law.implied_estimate(sat.v, s.ia_a, s.qd_rad_s)
        } else {
            f_hat
        };
        let adapting = self.reentry.is_none_or(|r| r.adapting);
        match (&mut self.estimator, zeta) {
            (Estimator::Nafc(n), Some(z)) if !sat.saturated && adapting => n.adapt(&z, &err),
            (Estimator::Rnc(r), _) => r.record(
                self.law
                    .nominal
                    .measured_uncertainty(sat.v, s.ia_a, s.qd_rad_s),
            ),
            _ => {}
        }
        self.recent_saturation = (self.recent_saturation << 1) | u64::from(sat.saturated);
        self.updates += 1;
        if let (Some(g), Estimator::Nafc(n)) = (&mut self.shape_guard, &mut self.estimator) {
            if self.updates.is_multiple_of(MARK_SAMPLES) {
                g.mark(n.params(), self.recent_saturation == 0, s.recovering);
            }
            if s.recovering {
                g.project(n.params_mut());
            }
        }
        if let Some(b) = &mut self.limit_cycle {
            b.observe(err.e);
            if self.updates.is_multiple_of(MARK_SAMPLES) {
                let params = match &self.estimator {
                    Estimator::Nafc(n) => *n.params(),
                    _ => [0.0; RULES],
                };
                if let Some(good) = b.mark(self.recent_saturation, &params) {
                    // Caught in a limit cycle: the joint starts again from where it is, in the
                    // small-error regime where the law tracks.
                    let reentry_s = b.reentry_s;
                    self.restore_adaptive_parameters(&good);
                    self.begin_reentry(s, reentry_s, false);
                    self.recent_saturation = 0;
                }
            }
        }
        JointOutput {
            voltage_v: sat.v,
            f_hat_v: f_hat,
            saturated: sat.saturated,
            tracking_error: err,
        }
    }

    /// The reference the law tracks at sample `s`: q_d (the external one the sample carries,
    /// or the trajectory's), or q_d - delta during a re-entry.
    #[inline]
    fn desired(&mut self, s: &JointSample) -> (f64, f64) {
        let t = s.t_s;
        let (q_d, qd_d) = self.reference_at(s);
        match self.reentry {
            Some(r) if r.is_over(t) => {
                self.reentry = None;
                (q_d, qd_d)
            }
            Some(r) => {
                let (d, dd) = r.offset(t);
                (q_d - d, qd_d - dd)
            }
            None => (q_d, qd_d),
        }
    }

    /// The desired trajectory at sample `s`, without re-entry: the external reference it
    /// carries, or this joint's trajectory at t_k.
    #[inline]
    fn reference_at(&mut self, s: &JointSample) -> (f64, f64) {
        s.reference.unwrap_or_else(|| self.reference.at(s.t_s))
    }

    /// Starts a re-entry at sample `s` lasting `duration_s`: the reference starts at the
    /// measured state (see [`Reentry`]). A non-finite sample starts none.
    pub fn begin_reentry(&mut self, s: &JointSample, duration_s: f64, adapting: bool) {
        if !(s.q_rad.is_finite() && s.qd_rad_s.is_finite()) || duration_s <= 0.0 {
            return;
        }
        self.reentry = None;
        let (q_d, qd_d) = self.reference_at(s);
        self.reentry = Some(Reentry {
            t0_s: s.t_s,
            offset_rad: q_d - s.q_rad,
            offset_rate_rad_s: qd_d - s.qd_rad_s,
            duration_s,
            adapting,
        });
    }

    /// The NAFC's adaptive parameters p^ (V), zeros for other controllers; sent with every
    /// command so a restarted controller can resume.
    pub fn adaptive_parameters(&self) -> [f64; RULES] {
        match &self.estimator {
            Estimator::Nafc(n) => *n.params(),
            _ => [0.0; RULES],
        }
    }

    /// Takes over the parameters a predecessor learned; returns false, keeping its own, when
    /// any is non-finite (a record the plant should never have kept).
    pub fn restore_adaptive_parameters(&mut self, params: &[f64; RULES]) -> bool {
        if !params.iter().all(|p| p.is_finite()) {
            return false;
        }
        if let Estimator::Nafc(n) = &mut self.estimator {
            *n.params_mut() = *params;
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t: f64, q: f64) -> JointSample {
        JointSample {
            t_s: t,
            q_rad: q,
            qd_rad_s: 0.0,
            ia_a: 0.0,
            recovering: false,
            reference: None,
        }
    }

    #[test]
    fn nafc_adapts_only_while_unsaturated() {
        let cfg = SessionConfig::default();
        let mut c = JointController::from_config(&cfg, 1);
        let q_d = cfg.plant.initial_q_rad[1];
        // Below the desired position: s > 0, so every active consequent grows.
        let out = c.update(&sample(0.1, q_d - 1e-4));
        assert!(!out.saturated && out.f_hat_v == 0.0);
        assert!(c.adaptive_parameters().iter().all(|p| *p >= 0.0));
        assert!(c.adaptive_parameters().iter().any(|p| *p > 0.0));
        let before = c.adaptive_parameters();
        // Far below: u saturates, so p^ is frozen and F^ is what v implies.
        let out = c.update(&sample(0.2, q_d - 1.0));
        assert!(out.saturated && out.voltage_v == 40.0);
        assert_eq!(c.adaptive_parameters(), before);
        assert!((out.f_hat_v - 40.0).abs() < 1e-12);
    }

    #[test]
    fn none_is_the_nominal_law_alone() {
        let mut cfg = SessionConfig::default();
        cfg.controller.kind = ControllerKind::None;
        let mut c = JointController::from_config(&cfg, 0);
        let out = c.update(&sample(0.0, -1e-3));
        assert_eq!(out.f_hat_v, 0.0);
        assert!((out.voltage_v - 13.0 * 100.0 * 1e-3).abs() < 1e-12);
    }

    #[test]
    fn restored_parameters_continue_where_the_predecessor_stopped() {
        let cfg = SessionConfig::default();
        let mut a = JointController::from_config(&cfg, 2);
        for k in 0..50 {
            a.update(&sample(k as f64 * 1e-3, 1e-5 * k as f64));
        }
        let mut b = JointController::from_config(&cfg, 2);
        b.restore_adaptive_parameters(&a.adaptive_parameters());
        let s = sample(0.05, 3e-4);
        assert_eq!(a.update(&s), b.update(&s));
    }

    #[test]
    fn non_finite_parameters_are_not_restored() {
        let cfg = SessionConfig::default();
        let mut c = JointController::from_config(&cfg, 1);
        let mut bad = [0.5; RULES];
        bad[3] = f64::NAN;
        assert!(!c.restore_adaptive_parameters(&bad));
        assert_eq!(c.adaptive_parameters(), [0.0; RULES]);
        assert!(c.restore_adaptive_parameters(&[0.5; RULES]));
        assert_eq!(c.adaptive_parameters(), [0.5; RULES]);
    }

    #[test]
    fn reentry_starts_at_the_measured_state_and_ends_on_the_trajectory() {
        let cfg = SessionConfig::default();
        let mut c = JointController::from_config(&cfg, 1);
        let mut exact = JointController::from_config(&cfg, 1);
        let t0 = 1.0;
        let (q_d, qd_d) = exact.reference.at(t0);
        let s = JointSample {
            t_s: t0,
            q_rad: q_d - 0.05,
            qd_rad_s: qd_d + 0.3,
            ia_a: 0.0,
            recovering: false,
            reference: None,
        };
        c.begin_reentry(&s, 0.2, true);
        // At the start the reference is where the joint is: no error to throw it at.
        let (r, rd) = c.desired(&s);
        assert!((r - s.q_rad).abs() < 1e-12 && (rd - s.qd_rad_s).abs() < 1e-12);
        // Halfway it is between; after the duration it is q_d again, and the re-entry ends.
        let (mid, _) = c.desired(&JointSample { t_s: t0 + 0.1, ..s });
        let (q_mid, _) = exact.reference.at(t0 + 0.1);
        assert!(mid < q_mid && mid > q_mid - 0.05);
        assert_eq!(
            c.desired(&JointSample { t_s: t0 + 0.2, ..s }),
            exact.reference.at(t0 + 0.2)
        );
        assert!(c.reentry.is_none());
        // The offset's rate is the derivative of the offset.
        let r = Reentry {
            t0_s: 0.0,
            offset_rad: 0.05,
            offset_rate_rad_s: -0.3,
            duration_s: 0.2,
            adapting: true,
        };
        for t in [0.01, 0.05, 0.1, 0.15, 0.19] {
            let h = 1e-6;
            let numeric = (r.offset(t + h).0 - r.offset(t - h).0) / (2.0 * h);
            assert!((numeric - r.offset(t).1).abs() < 1e-6, "t = {t}");
        }
    }

    #[test]
    fn the_breaker_fires_on_sustained_saturation_only_and_not_on_a_decaying_transient() {
        // 1 kHz: 0.2 s of saturating windows is 4 windows of 64 samples.
        let mut b = LimitCycleBreaker::new(0.2, 1000.0);
        let half = u64::MAX >> 32;
        let p = [0.5; RULES];
        // A transient: saturating windows whose peak |e| halves each window.
        for w in 0..8 {
            b.observe(1e-3 / f64::powi(2.0, w));
            assert_eq!(b.mark(half, &p), None, "window {w}");
        }
        // A window under 16 of 64 ends a span; then one that does not decay: the fourth
        // saturating window breaks it, with the mean of the last tracking parameters.
        b.observe(1e-3);
        assert_eq!(b.mark(0xF, &p), None);
        for w in 0..3 {
            b.observe(1e-3);
            assert_eq!(b.mark(half, &p), None, "window {w}");
        }
        b.observe(9e-4);
        assert_eq!(b.mark(half, &p), Some([0.0; RULES]));
        assert_eq!(b.reentries, 1);
    }

    #[test]
    fn rnc_uses_the_uncertainty_measured_one_delay_ago() {
        let mut cfg = SessionConfig::default();
        cfg.controller.kind = ControllerKind::Rnc;
        let mut c = JointController::from_config(&cfg, 0);
        let first = c.update(&sample(0.0, -1e-4));
        assert_eq!(first.f_hat_v, 0.0);
        let second = c.update(&sample(0.001, 0.0));
        // F measured at sample 0 = v0 (Ia = qd = 0).
        assert!((second.f_hat_v - first.voltage_v).abs() < 1e-15);
    }
}
