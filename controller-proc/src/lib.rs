//! Per-joint voltage controllers of Fateh & Khorashadizadeh: NAFC, RNC and the uncompensated
//! baseline behind one interface. A controller sees only its own joint's sample; it never
//! needs the manipulator's dynamics, which is the paper's point.

pub mod fuzzy;
pub mod nafc;
pub mod rnc;
pub mod run_loop;
pub mod voltage_law;

use fuzzy::{FuzzyEstimator, RULES};
use nafc::Nafc;
use rnc::Rnc;
use shared_types::config::ControllerKind;
use shared_types::{DesiredTrajectory, JointReference, NominalModel, SessionConfig, PAPER_MOTOR};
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
}

impl JointController {
    /// The controller the session configures for `joint` (0-based).
    pub fn from_config(cfg: &SessionConfig, joint: usize) -> Self {
        let c = &cfg.controller;
        let nominal = NominalModel::new(&PAPER_MOTOR, c.estimate_ratio);
        let estimator = match c.kind {
            ControllerKind::Nafc => {
                // alpha = gamma kp r^ / kb^ (eq. 43)
                let r_hat = c.estimate_ratio * PAPER_MOTOR.gear_ratio;
                let kb_hat = c.estimate_ratio * PAPER_MOTOR.back_emf_v_s_per_rad;
                let alpha = c.nafc.gamma * c.kp * r_hat / kb_hat;
                let fuzzy = FuzzyEstimator::new(c.nafc.k1, c.nafc.k2, c.nafc.sigma);
                Estimator::Nafc(Nafc::new(fuzzy, alpha, cfg.period_s()))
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
        }
    }

    /// Computes this sample's command and advances the estimator; allocates nothing.
    #[inline]
    pub fn update(&mut self, s: &JointSample) -> JointOutput {
        let (q_d, qd_d) = self.reference.at(s.t_s);
        let err = self.law.tracking_error(q_d, qd_d, s.q_rad, s.qd_rad_s);
        let (f_hat, zeta) = match &self.estimator {
            Estimator::Nafc(n) => {
                let (f, z) = n.estimate(&err);
                (f, Some(z))
            }
            Estimator::Rnc(r) => (r.estimate(), None),
            Estimator::None => (0.0, None),
        };
        let u = self.law.command(s.ia_a, qd_d, err.e, f_hat);
        let sat = self.law.saturate(u);
        let f_hat = if sat.saturated {
            self.law.implied_estimate(sat.v, s.ia_a, s.qd_rad_s)
        } else {
            f_hat
        };
        match (&mut self.estimator, zeta) {
            (Estimator::Nafc(n), Some(z)) if !sat.saturated => n.adapt(&z, &err),
            (Estimator::Rnc(r), _) => r.record(
                self.law
                    .nominal
                    .measured_uncertainty(sat.v, s.ia_a, s.qd_rad_s),
            ),
            _ => {}
        }
        JointOutput {
            voltage_v: sat.v,
            f_hat_v: f_hat,
            saturated: sat.saturated,
            tracking_error: err,
        }
    }

    /// The NAFC's adaptive parameters p^ (V), zeros for other controllers; sent with every
    /// command so a restarted controller can resume.
    pub fn adaptive_parameters(&self) -> [f64; RULES] {
        match &self.estimator {
            Estimator::Nafc(n) => n.params,
            _ => [0.0; RULES],
        }
    }

    /// Resumes a NAFC from parameters published by a predecessor; ignored by other controllers.
    pub fn restore_adaptive_parameters(&mut self, params: &[f64; RULES]) {
        if let Estimator::Nafc(n) = &mut self.estimator {
            n.params = *params;
        }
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
