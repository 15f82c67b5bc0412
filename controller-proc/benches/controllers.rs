//! Per-update cost of the joint controllers, and of the NAFC's fuzzy basis in the factorised
//! form (two `exp` per update, SPEC §2) against eq. (22)/(24) evaluated literally (18 `exp`).
//!
//! Every benchmark cycles through the same 1024 samples of joint 2 along the default cosine
//! move, offset by a small smooth tracking error, so that the inputs vary from call to call as
//! they do in a run and the fuzzy inputs x2 = k2 edot sweep across the sets.

use controller_proc::fuzzy::{FuzzyEstimator, RULES};
use controller_proc::voltage_law::VoltageLaw;
use controller_proc::{JointController, JointOutput, JointSample};
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use shared_types::config::{Adaptation, ControllerKind};
use shared_types::{DesiredTrajectory, JointReference, NominalModel, SessionConfig, PAPER_MOTOR};
use std::time::Duration;

/// Length of the cycled input sequence.
const SAMPLES: usize = shared_types::trajectory::REANCHOR_SAMPLES as usize;
/// The joint benchmarked (0-based): joint 2, the gravity-loaded one of SPEC §5's table.
const JOINT: usize = 1;

/// One anchor period of the sampled reference (256 consecutive samples at the session's
/// rate) from the anchor nearest t = 1.5 s (mid-move), so that wrapping around costs what the
/// run's periodic exact evaluation does and no more: the desired trajectory minus
/// a tracking error e = 2e-5 sin(2 pi 7 t) rad (with its derivative as the velocity error),
/// and a current of a few amperes. The unsaturated regime of a normal NAFC run.
fn samples(cfg: &SessionConfig) -> Vec<JointSample> {
    let traj = DesiredTrajectory::from_config(cfg);
    let w = 2.0 * std::f64::consts::PI * 7.0;
    (0..SAMPLES)
        .map(|k| {
            let first = (1.5 * cfg.rate_hz / SAMPLES as f64).round() as usize * SAMPLES;
            let t = (first + k) as f64 / cfg.rate_hz;
            let (q_d, qd_d) = traj.desired(JOINT, t);
            let e = 2e-5 * (w * t).sin();
            let edot = 2e-5 * w * (w * t).cos();
            JointSample {
                t_s: t,
                q_rad: q_d - e,
                qd_rad_s: qd_d - edot,
                ia_a: 5.0 + 3.0 * (0.9 * t).sin(),
                recovering: false,
                reference: None,
            }
        })
        .collect()
}

/// Eq. (24) as printed: nine rules, each firing with the product of two Gaussians
/// exp(-((x - c)/sigma)^2), normalised by the sum of all nine. 18 `exp` per call.
#[inline]
fn literal_basis(k1: f64, k2: f64, sigma: f64, e: f64, edot: f64) -> [f64; RULES] {
    const CENTRES: [f64; 3] = [-1.0, 0.0, 1.0];
    let (x1, x2) = (k1 * e, k2 * edot);
    let mut w = [0.0; RULES];
    let mut sum = 0.0;
    for a in 0..3 {
        for b in 0..3 {
            // Written per rule, as eq. (24) reads: each rule evaluates both its memberships.
            // black_box on the centre keeps the compiler from sharing the three identical
            // evaluations of each membership across rules, so this stays 18 exp.
            let ca = black_box(CENTRES[a]);
            let cb = black_box(CENTRES[b]);
            let wl = (-((x1 - ca) / sigma).powi(2)).exp() * (-((x2 - cb) / sigma).powi(2)).exp();
            w[3 * a + b] = wl;
            sum += wl;
        }
    }
    let inv = 1.0 / sum;
    w.map(|wl| wl * inv)
}

/// The NAFC update of [`JointController::update`] with the basis of [`literal_basis`]: same
/// sampled reference, voltage law, saturation, implied estimate and adaptation
/// (eqs. 16, 22, 41-43, 57-58), so the two differ only in how eq. (22) is evaluated.
#[derive(Debug, Clone)]
struct LiteralNafc {
    reference: JointReference,
    law: VoltageLaw,
    k1: f64,
    k2: f64,
    sigma: f64,
    step_gain: f64,
    params: [f64; RULES],
}

impl LiteralNafc {
    fn from_config(cfg: &SessionConfig) -> Self {
        let c = &cfg.controller;
        let fuzzy = FuzzyEstimator::new(c.nafc.k1, c.nafc.k2, c.nafc.sigma);
        let r_hat = c.estimate_ratio * PAPER_MOTOR.gear_ratio;
        let kb_hat = c.estimate_ratio * PAPER_MOTOR.back_emf_v_s_per_rad;
        let alpha = c.nafc.gamma * c.kp * r_hat / kb_hat;
        Self {
            reference: JointReference::new(
                &DesiredTrajectory::from_config(cfg),
                JOINT,
                cfg.period_s(),
            ),
            law: VoltageLaw {
                nominal: NominalModel::new(&PAPER_MOTOR, c.estimate_ratio),
                kp: c.kp,
            },
            k1: fuzzy.k1,
            k2: fuzzy.k2,
            sigma: c.nafc.sigma,
            step_gain: cfg.period_s() * alpha,
            params: [0.0; RULES],
        }
    }

    #[inline]
    fn update(&mut self, s: &JointSample) -> JointOutput {
        let (q_d, qd_d) = self.reference.at(s.t_s);
        let err = self.law.tracking_error(q_d, qd_d, s.q_rad, s.qd_rad_s);
        let zeta = literal_basis(self.k1, self.k2, self.sigma, err.e, err.edot);
        let mut f_hat = 0.0;
        for (p, z) in self.params.iter().zip(&zeta) {
            f_hat += p * z;
        }
        let u = self.law.command(s.ia_a, qd_d, err.e, f_hat);
        let sat = self.law.saturate(u);
        if sat.saturated {
            f_hat = self.law.implied_estimate(sat.v, s.ia_a, s.qd_rad_s);
        } else {
            let g = self.step_gain * err.s;
            for (p, z) in self.params.iter_mut().zip(&zeta) {
                *p += g * z;
            }
        }
        JointOutput {
            voltage_v: sat.v,
            f_hat_v: f_hat,
            saturated: sat.saturated,
            tracking_error: err,
        }
    }
}

/// Before timing anything: the literal update must give the factorised one's numbers, and the
/// sequence must keep the NAFC unsaturated (the regime these figures describe).
fn check_equivalence(cfg: &SessionConfig, input: &[JointSample]) {
    let mut fac = JointController::from_config(cfg, JOINT);
    let mut lit = LiteralNafc::from_config(cfg);
    for s in input {
        let a = fac.update(s);
        let b = lit.update(s);
        assert!(!a.saturated && !b.saturated, "the bench input saturates");
        assert!(
            (a.voltage_v - b.voltage_v).abs() < 1e-9 && (a.f_hat_v - b.f_hat_v).abs() < 1e-9,
            "literal eq. (24) and the factorised basis disagree at t = {}: {a:?} vs {b:?}",
            s.t_s
        );
    }
}

fn nafc_update(c: &mut Criterion) {
    let cfg = SessionConfig::default();
    let input = samples(&cfg);
    check_equivalence(&cfg, &input);
    let mut group = c.benchmark_group("nafc_update");

    // p^ is reset to 0 each time the sequence wraps (one store of 9 values per 1024 updates),
    // so the estimator never drifts away from the regime the sequence describes. Beside the
    // paper's law, the robust law (issue 29: within 1.5 times its cost): the same, plus the
    // projection and the online identification of the motor behind the current feedback.
    let mut robust = cfg.clone();
    robust.controller.nafc.adaptation = Adaptation::Robust;
    for (name, session) in [("factorised", &cfg), ("robust", &robust)] {
        group.bench_function(name, |b| {
            let mut ctl = JointController::from_config(session, JOINT);
            let mut k = 0;
            b.iter(|| {
                if k == SAMPLES {
                    k = 0;
                    ctl.restore_adaptive_parameters(&[0.0; RULES]);
                }
                let out = ctl.update(black_box(&input[k]));
                k += 1;
                black_box(out)
            })
        });
    }
    group.bench_function("literal_eq22", |b| {
        let mut ctl = LiteralNafc::from_config(&cfg);
        let mut k = 0;
        b.iter(|| {
            if k == SAMPLES {
                k = 0;
                ctl.params = [0.0; RULES];
            }
            let out = ctl.update(black_box(&input[k]));
            k += 1;
            black_box(out)
        })
    });
    group.finish();
}

fn fuzzy_basis(c: &mut Criterion) {
    let cfg = SessionConfig::default();
    let traj = DesiredTrajectory::from_config(&cfg);
    let law = JointController::from_config(&cfg, JOINT).law;
    let errors: Vec<(f64, f64)> = samples(&cfg)
        .iter()
        .map(|s| {
            let (q_d, qd_d) = traj.desired(JOINT, s.t_s);
            let e = law.tracking_error(q_d, qd_d, s.q_rad, s.qd_rad_s);
            (e.e, e.edot)
        })
        .collect();
    let n = &cfg.controller.nafc;
    let fuzzy = FuzzyEstimator::new(n.k1, n.k2, n.sigma);
    let mut group = c.benchmark_group("fuzzy_basis");
    group.bench_function("factorised", |b| {
        let mut k = 0;
        b.iter(|| {
            let (e, edot) = black_box(errors[k % SAMPLES]);
            k += 1;
            black_box(fuzzy.basis(e, edot))
        })
    });
    group.bench_function("literal", |b| {
        let mut k = 0;
        b.iter(|| {
            let (e, edot) = black_box(errors[k % SAMPLES]);
            k += 1;
            black_box(literal_basis(fuzzy.k1, fuzzy.k2, n.sigma, e, edot))
        })
    });
    group.finish();
}

/// The desired trajectory at the samples: evaluated exactly (a `sin_cos` and two divisions)
/// against the controller's sampled reference (a rotation per sample).
fn reference(c: &mut Criterion) {
    let cfg = SessionConfig::default();
    let traj = DesiredTrajectory::from_config(&cfg);
    let times: Vec<f64> = samples(&cfg).iter().map(|s| s.t_s).collect();
    let mut group = c.benchmark_group("reference");
    group.bench_function("exact", |b| {
        let mut k = 0;
        b.iter(|| {
            let t = black_box(times[k % SAMPLES]);
            k += 1;
            black_box(traj.desired(JOINT, t))
        })
    });
    group.bench_function("sampled", |b| {
        let mut r = JointReference::new(&traj, JOINT, cfg.period_s());
        let mut k = 0;
        b.iter(|| {
            let t = black_box(times[k % SAMPLES]);
            k += 1;
            black_box(r.at(t))
        })
    });
    group.finish();
}

fn rnc_update(c: &mut Criterion) {
    let mut cfg = SessionConfig::default();
    cfg.controller.kind = ControllerKind::Rnc;
    let input = samples(&cfg);
    let mut ctl = JointController::from_config(&cfg, JOINT);
    // Open loop on this sequence the time-delay estimate soon rides the +/-40 V limit, as the
    // closed loop does on about half its samples (SPEC §5); the update's cost is the same.
    let mut k = 0;
    c.bench_function("rnc_update", |b| {
        b.iter(|| {
            let out = ctl.update(black_box(&input[k % SAMPLES]));
            k += 1;
            black_box(out)
        })
    });
}

criterion_group! {
    name = benches;
    // Short enough that the whole file runs in about a minute on a 2-core machine.
    config = Criterion::default()
        .measurement_time(Duration::from_secs(3))
        .warm_up_time(Duration::from_secs(1))
        .sample_size(50);
    targets = nafc_update, fuzzy_basis, reference, rnc_update
}
criterion_main!(benches);
