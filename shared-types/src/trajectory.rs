//! Desired joint trajectories of SPEC §3: every joint travels from q0 by `travel` in `time_s`.

use crate::config::{SessionConfig, TrajectoryShape};
use crate::JOINTS;
use std::f64::consts::PI;

/// The desired trajectory q_d(t), qd_d(t) of every joint; both hold at q0 + travel after `time_s`.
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
}

impl DesiredTrajectory {
    /// The trajectory a session file describes.
    pub fn from_config(cfg: &SessionConfig) -> Self {
        Self {
            shape: cfg.trajectory.shape,
            start_rad: cfg.plant.initial_q_rad,
            travel_rad: cfg.trajectory.travel_rad,
            time_s: cfg.trajectory.time_s,
        }
    }

    /// Desired position (rad) and velocity (rad/s) of `joint` (0-based) at time `t` (s).
    #[inline]
    pub fn desired(&self, joint: usize, t: f64) -> (f64, f64) {
        let q0 = self.start_rad[joint];
        let travel = self.travel_rad[joint];
        let tt = self.time_s;
        if t >= tt {
            return (q0 + travel, 0.0);
        }
        let t = t.max(0.0);
        match self.shape {
            TrajectoryShape::Cosine => {
                let w = PI * t / tt;
                (
                    q0 + travel / 2.0 * (1.0 - w.cos()),
                    travel * PI / (2.0 * tt) * w.sin(),
                )
            }
            TrajectoryShape::Quintic => {
                let s = t / tt;
                let s2 = s * s;
                let s3 = s2 * s;
                (
                    q0 + travel * (10.0 * s3 - 15.0 * s3 * s + 6.0 * s3 * s2),
                    travel / tt * (30.0 * s2 - 60.0 * s3 + 30.0 * s3 * s),
                )
            }
        }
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
}
