//! One row of the per-sample trace and its parts: the state the plant published at sample k
//! and the commands it applied from it. Their own module, so that the session that fills the
//! rows and the ring that hands them to the writer both use them without using each other.

use shared_types::messages::ADAPTIVE_PARAMETERS;
use shared_types::JOINTS;

/// The plant state published at sample k.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sample {
    /// Cycle index k.
    pub cycle: u64,
    /// t_k = k / rate (s).
    pub t_s: f64,
    /// Joint positions q (rad).
    pub q_rad: [f64; JOINTS],
    /// Joint velocities qd (rad/s).
    pub qd_rad_s: [f64; JOINTS],
    /// Armature currents Ia (A).
    pub ia_a: [f64; JOINTS],
}

/// The commands the plant applies over one period.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AppliedCommand {
    /// Voltages v (V), already clamped to +/-u_max.
    pub voltage_v: [f64; JOINTS],
    /// Each controller's F^ for this period (V), for the estimation-error figures.
    pub f_hat_v: [f64; JOINTS],
    /// Whether each controller saturated.
    pub saturated: [bool; JOINTS],
    /// Whether each joint's command is the previous one, held because the new one missed its deadline.
    pub held: [bool; JOINTS],
    /// Each controller's NAFC adaptive parameters p^ after computing this command (V).
    pub adaptive_parameters: [[f64; ADAPTIVE_PARAMETERS]; JOINTS],
}

/// One row of the per-sample trace: the state at t_k and the command computed from it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TraceRow {
    /// The sample.
    pub sample: Sample,
    /// Desired positions q_d(t_k) (rad).
    pub q_desired_rad: [f64; JOINTS],
    /// The command applied from t_k (at t_N, the last one).
    pub command: AppliedCommand,
}
