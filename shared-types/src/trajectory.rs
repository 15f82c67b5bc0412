//! Desired joint trajectories of SPEC §3: every joint travels from q0 by `travel` in `time_s`.

use crate::config::{SessionConfig, TrajectoryShape};
use crate::JOINTS;
use std::f64::consts::PI;

/// How near a time must be to k periods (relative to the period) to be sample k: above the
/// rounding of t = k / rate (2.2e-16 k) for the first 4.5e8 samples (12.5 h at 10 kHz), and
/// far below the shortest substep (1e-5 of a period). Past that a sample time is evaluated
/// directly, as any other time is (it agrees with the recurrence to rounding), at the cost
/// of a sine per call.
const SAMPLE_TIME_TOLERANCE: f64 = 1e-7;

/// The desired trajectory q_d(t), qd_d(t) of every joint: it holds at q0 + travel after
/// `time_s`, or with `repeat` goes back to q0 over the next `time_s` and so on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DesiredTrajectory {
    /// Shape of the move.
    pub shape: TrajectoryShape,
    /// Start position of each joint, q0 (rad).
    pub start_rad: [f64; JOINTS],
    /// Distance each joint travels (rad).
    pub travel_rad: [f64; JOINTS],
    /// Duration of the move T (s).
    pub time_s: f64,
    /// Back and forth with period 2T instead of holding after T.
    pub repeat: bool,
}

impl DesiredTrajectory {
    /// The trajectory a session file describes.
    pub fn from_config(cfg: &SessionConfig) -> Self {
        Self {
            shape: cfg.trajectory.shape,
            start_rad: cfg.plant.initial_q_rad,
            travel_rad: cfg.trajectory.travel_rad,
            time_s: cfg.trajectory.time_s,
            repeat: cfg.trajectory.repeat,
        }
    }

    /// Desired position (rad) and velocity (rad/s) of `joint` (0-based) at time `t` (s).
    #[inline]
    pub fn desired(&self, joint: usize, t: f64) -> (f64, f64) {
        let q0 = self.start_rad[joint];
        let travel = self.travel_rad[joint];
        let tt = self.time_s;
        if t >= tt && !self.repeat {
            return (q0 + travel, 0.0);
        }
        let t = t.max(0.0);
        match self.shape {
            // Periodic by itself: back to q0 at 2T.
            TrajectoryShape::Cosine => {
                let w = PI * t / tt;
                (
                    q0 + travel / 2.0 * (1.0 - w.cos()),
                    travel * PI / (2.0 * tt) * w.sin(),
                )
            }
            TrajectoryShape::Quintic => quintic_back_and_forth(q0, travel, tt, t),
        }
    }
}

/// The quintic move at any `t` >= 0 of a back-and-forth with period 2 `tt`: forth over
/// [0, tt), back over [tt, 2 tt), and so on (at rest at each turn, so it stays smooth).
#[inline]
fn quintic_back_and_forth(q0: f64, travel: f64, tt: f64, t: f64) -> (f64, f64) {
    if t < tt {
        return quintic(q0, travel, tt, t);
    }
    let phase = t % (2.0 * tt);
    if phase < tt {
        quintic(q0, travel, tt, phase)
    } else {
        let (q, qd) = quintic(q0, travel, tt, phase - tt);
        (2.0 * q0 + travel - q, -qd)
    }
}

/// The quintic move from `q0` by `travel` in `tt` at `t` in [0, tt): position (rad), velocity
/// (rad/s).
#[inline]
fn quintic(q0: f64, travel: f64, tt: f64, t: f64) -> (f64, f64) {
    let s = t / tt;
    let s2 = s * s;
    let s3 = s2 * s;
    (
        q0 + travel * (10.0 * s3 - 15.0 * s3 * s + 6.0 * s3 * s2),
        travel / tt * (30.0 * s2 - 60.0 * s3 + 30.0 * s3 * s),
    )
}

/// Samples between exact evaluations of a [`JointReference`]'s phase.
pub const REANCHOR_SAMPLES: u64 = 256;

/// One joint's desired trajectory sampled at t_k = k Ts, as a controller needs it: the same
/// values as [`DesiredTrajectory::desired`] to a few ulps, without the cosine's per-sample
/// `cos` and `sin` (the quintic is evaluated as there). The cosine's phase at sample k = k0 + j, with k0 a multiple of
/// [`REANCHOR_SAMPLES`], is the exact phase at k0 (one `sin_cos` per anchor) plus the
/// tabulated step j omega Ts, joined by the angle-addition formulas (4 multiplies). Nothing
/// accumulates from sample to sample, and the values depend on k alone: a controller that
/// skipped samples or was restarted mid-run computes exactly what one that saw every sample
/// does.
#[derive(Debug, Clone, PartialEq)]
pub struct JointReference {
    shape: TrajectoryShape,
    /// q0 (rad).
    start_rad: f64,
    /// q0 + travel (rad).
    end_rad: f64,
    /// travel (rad).
    travel_rad: f64,
    /// T (s).
    time_s: f64,
    /// Back and forth instead of holding after T.
    repeat: bool,
    /// Phase rate pi / T (rad/s).
    omega: f64,
    /// Velocity amplitude travel pi / (2 T) (rad/s).
    velocity_amplitude: f64,
    /// Ts (s).
    period_s: f64,
    /// (cos, sin) of j omega Ts for j < REANCHOR_SAMPLES.
    steps: Box<[(f64, f64)]>,
    /// Time of the last sample (s), -inf when there is none to follow.
    last_t: f64,
    /// Its sample index.
    k: u64,
    /// (cos, sin) of the phase at the anchor k - k mod REANCHOR_SAMPLES.
    anchor: (f64, f64),
}

impl JointReference {
    /// Joint `joint` (0-based) of `trajectory`, sampled every `period_s` seconds.
    pub fn new(trajectory: &DesiredTrajectory, joint: usize, period_s: f64) -> Self {
        let tt = trajectory.time_s;
        let travel = trajectory.travel_rad[joint];
        let omega = PI / tt;
        let steps = (0..REANCHOR_SAMPLES)
            .map(|j| {
                let (s, c) = (omega * (j as f64 * period_s)).sin_cos();
                (c, s)
            })
            .collect();
        Self {
            shape: trajectory.shape,
            start_rad: trajectory.start_rad[joint],
            end_rad: trajectory.start_rad[joint] + travel,
            travel_rad: travel,
            time_s: tt,
            repeat: trajectory.repeat,
            omega,
            velocity_amplitude: travel * PI / (2.0 * tt),
            period_s,
            steps,
            last_t: f64::NEG_INFINITY,
            k: 0,
            anchor: (1.0, 0.0),
        }
    }

    /// Desired position (rad) and velocity (rad/s) at sample time `t` (s).
    #[inline(always)]
    pub fn at(&mut self, t: f64) -> (f64, f64) {
        if t >= self.time_s && !self.repeat {
            return (self.end_rad, 0.0);
        }
        let t = t.max(0.0);
        match self.shape {
            TrajectoryShape::Cosine => {
                // t = k / rate carries an error of ulp(t) <= 2.2e-16 k Ts, inside this
                // tolerance for 4.5e8 samples; any other time is at least a substep away.
                #[allow(clippy::manual_is_multiple_of)] // rust-version 1.85
                if (t - self.last_t - self.period_s).abs() <= SAMPLE_TIME_TOLERANCE * self.period_s
                {
                    self.k += 1;
                    if self.k % REANCHOR_SAMPLES == 0 {
                        self.set_anchor();
                    }
                } else if !self.seek(t) {
                    // Not a sample time: evaluated exactly, and the next call seeks again.
                    let (sin, cos) = (self.omega * t).sin_cos();
                    self.last_t = f64::NEG_INFINITY;
                    return self.cosine(cos, sin);
                }
                self.last_t = t;
                let (ca, sa) = self.anchor;
                let (cj, sj) = self.steps[(self.k % REANCHOR_SAMPLES) as usize];
                self.cosine(ca * cj - sa * sj, sa * cj + ca * sj)
            }
            // No trigonometry to save: the exact trajectory's own arithmetic.
            TrajectoryShape::Quintic => {
                quintic_back_and_forth(self.start_rad, self.travel_rad, self.time_s, t)
            }
        }
    }

    #[inline]
    fn cosine(&self, cos: f64, sin: f64) -> (f64, f64) {
        (
            self.start_rad + 0.5 * self.travel_rad * (1.0 - cos),
            self.velocity_amplitude * sin,
        )
    }

    /// The exact phase at the anchor of sample `self.k`.
    fn set_anchor(&mut self) {
        let k0 = self.k - self.k % REANCHOR_SAMPLES;
        let (s, c) = (self.omega * (k0 as f64 * self.period_s)).sin_cos();
        self.anchor = (c, s);
    }

    /// Moves to the sample at `t`; false when `t` is no sample time.
    #[cold]
    fn seek(&mut self, t: f64) -> bool {
        let k = (t / self.period_s).round();
        if (t - k * self.period_s).abs() > SAMPLE_TIME_TOLERANCE * self.period_s {
            return false;
        }
        self.k = k as u64;
        self.set_anchor();
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn traj(shape: TrajectoryShape) -> DesiredTrajectory {
        DesiredTrajectory {
            shape,
            start_rad: [0.0, 1.0, -1.0],
            travel_rad: [2.0, 2.0, -0.5],
            time_s: 5.0,
            repeat: false,
        }
    }

    #[test]
    fn a_repeated_move_goes_back_and_forth_smoothly() {
        for shape in [TrajectoryShape::Cosine, TrajectoryShape::Quintic] {
            let tr = DesiredTrajectory {
                repeat: true,
                ..traj(shape)
            };
            for j in 0..JOINTS {
                let (q0, travel) = (tr.start_rad[j], tr.travel_rad[j]);
                for (t, q_want) in [
                    (5.0, q0 + travel),
                    (10.0, q0),
                    (15.0, q0 + travel),
                    (20.0, q0),
                ] {
                    let (q, qd) = tr.desired(j, t);
                    assert!(
                        (q - q_want).abs() < 1e-12 && qd.abs() < 1e-12,
                        "{shape:?} {t}: {q} {qd}"
                    );
                }
                // Back mirrors forth, and the velocity is the position's derivative throughout.
                for i in 1..200 {
                    let x = i as f64 * 0.0249;
                    let (fwd, v_fwd) = tr.desired(j, 5.0 - x);
                    let (back, v_back) = tr.desired(j, 5.0 + x);
                    assert!((fwd - back).abs() < 1e-12 && (v_fwd + v_back).abs() < 1e-12);
                    let t = 3.0 + i as f64 * 0.061;
                    let h = 1e-6;
                    let (qp, _) = tr.desired(j, t + h);
                    let (qm, _) = tr.desired(j, t - h);
                    let (_, qd) = tr.desired(j, t);
                    assert!(((qp - qm) / (2.0 * h) - qd).abs() < 1e-6, "{shape:?} t={t}");
                }
            }
        }
    }

    #[test]
    fn both_shapes_start_at_rest_and_end_at_rest_after_travel() {
        for shape in [TrajectoryShape::Cosine, TrajectoryShape::Quintic] {
            let tr = traj(shape);
            for j in 0..JOINTS {
                let (q, qd) = tr.desired(j, 0.0);
                assert!((q - tr.start_rad[j]).abs() < 1e-15 && qd.abs() < 1e-15);
                let (q, qd) = tr.desired(j, 5.0);
                assert!((q - tr.start_rad[j] - tr.travel_rad[j]).abs() < 1e-12 && qd.abs() < 1e-12);
                let (q, qd) = tr.desired(j, 7.0);
                assert_eq!((q, qd), (tr.start_rad[j] + tr.travel_rad[j], 0.0));
                let (q, _) = tr.desired(j, 2.5);
                assert!((q - tr.start_rad[j] - tr.travel_rad[j] / 2.0).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn velocity_is_the_derivative_of_position() {
        for shape in [TrajectoryShape::Cosine, TrajectoryShape::Quintic] {
            let tr = traj(shape);
            let h = 1e-6;
            for i in 1..50 {
                let t = i as f64 * 0.1;
                let (qp, _) = tr.desired(0, t + h);
                let (qm, _) = tr.desired(0, t - h);
                let (_, qd) = tr.desired(0, t);
                assert!(((qp - qm) / (2.0 * h) - qd).abs() < 1e-7, "{shape:?} t={t}");
            }
        }
    }

    /// The sampled reference equals the exact trajectory to a few ulps along a whole run and
    /// at the end of the move; and its values depend on the sample alone: skipping samples or
    /// starting afresh mid-run gives bit-identical values to seeing every sample.
    #[test]
    fn joint_reference_follows_the_exact_trajectory_and_depends_on_the_sample_alone() {
        for (shape, repeat) in [
            (TrajectoryShape::Cosine, false),
            (TrajectoryShape::Quintic, false),
            (TrajectoryShape::Cosine, true),
            (TrajectoryShape::Quintic, true),
        ] {
            let tr = DesiredTrajectory {
                repeat,
                ..traj(shape)
            };
            for rate_hz in [1000.0, 10_000.0] {
                for j in 0..JOINTS {
                    let mut every = JointReference::new(&tr, j, 1.0 / rate_hz);
                    let mut gappy = JointReference::new(&tr, j, 1.0 / rate_hz);
                    // Past two turns of a repeated move.
                    let seconds = if repeat { 12.0 } else { 6.0 };
                    let cycles = (seconds * rate_hz) as u64;
                    let mut worst = (0.0f64, 0.0f64);
                    for k in 0..cycles {
                        let t = k as f64 / rate_hz;
                        let (q, qd) = every.at(t);
                        let (q_ex, qd_ex) = tr.desired(j, t);
                        worst.0 = worst.0.max((q - q_ex).abs());
                        worst.1 = worst.1.max((qd - qd_ex).abs());
                        // Skip samples now and then, as a late controller does; restart once.
                        if k % 7919 == 3 || k % 7919 == 4 {
                            continue;
                        }
                        if k == cycles / 3 {
                            gappy = JointReference::new(&tr, j, 1.0 / rate_hz);
                        }
                        assert_eq!(
                            gappy.at(t),
                            (q, qd),
                            "{shape:?} {rate_hz} Hz joint {j} k {k}"
                        );
                    }
                    // A few ulps of the phase, which grows with a repeated move's time.
                    let bound = if repeat { 6e-15 } else { 2e-15 };
                    assert!(
                        worst.0 <= bound && worst.1 <= bound,
                        "{shape:?} {rate_hz} Hz joint {j}: worst errors {worst:?}"
                    );
                    // Between samples it is the exact trajectory.
                    let t = 1.234_567_89;
                    let (q, qd) = gappy.at(t);
                    let (q_ex, qd_ex) = tr.desired(j, t);
                    assert!((q - q_ex).abs() < 1e-14 && (qd - qd_ex).abs() < 1e-14);
                }
            }
        }
    }
}
