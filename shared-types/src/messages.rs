//! Wire messages: `repr(C)` and [`ZeroCopySend`], so iceoryx2 moves them through shared memory
//! without serialising. Each carries an explicit type name, so any language can open the
//! services without knowing Rust's module paths.

use crate::JOINTS;
use iceoryx2::prelude::ZeroCopySend;

/// Number of NAFC adaptive parameters carried with each command (nine rules).
pub const ADAPTIVE_PARAMETERS: usize = 9;

/// [`PlantSample::flags`]: the final state at t_N; no command is wanted and controllers stop.
pub const SAMPLE_FINAL: u32 = 1;
/// [`PlantSample::flags`]: the session was interrupted; controllers stop.
pub const SAMPLE_INTERRUPTED: u32 = 2;
/// [`PlantSample::flags`]: published after its deadline (the plant woke too late for any
/// command to make it): for readers that want every state; controllers do not answer it.
pub const SAMPLE_LATE: u32 = 4;
/// [`PlantSample::flags`]: bit `SAMPLE_SKIP << j` tells joint j's controller not to compute
/// this sample, as it did not in the real-time run a lockstep replay reproduces.
pub const SAMPLE_SKIP: u32 = 8;

/// The skip flag of joint j (0-based).
pub const fn sample_skip(j: usize) -> u32 {
    SAMPLE_SKIP << j
}

/// [`PlantSample::flags`]: some joint's watchdog has tripped, or one cleared less than
/// `plant.recovery_s` ago. The plant says only that the arm is recovering from an outage; what
/// a controller does about it is its own (the NAFC keeps the shape it learned).
pub const SAMPLE_RECOVERING: u32 = 64;

const _: () = assert!(SAMPLE_RECOVERING > sample_skip(JOINTS - 1));

/// [`PlantSample::flags`]: the sample carries the reference the controllers track
/// ([`PlantSample::q_desired_rad`], [`PlantSample::qd_desired_rad_s`]): an external one
/// (`trajectory.reference = "service"` or `"file"`), which no controller could compute itself.
pub const SAMPLE_REFERENCE: u32 = 128;

/// The sampled plant state at t_k, published by plant-proc once per cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("nafc_stack::PlantSample")]
pub struct PlantSample {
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
    /// CLOCK_MONOTONIC time the plant published this sample (ns).
    pub published_ns: u64,
    /// `SAMPLE_*` bits.
    pub flags: u32,
    /// Number of joints whose command the plant expects per cycle.
    pub joints: u32,
    /// Cycles so far in which a command missed its deadline: the plant's own count, so a
    /// monitor on any host shows the figure the report will give.
    pub deadline_misses: u64,
    /// Round trip of the previous cycle as the plant measured it, from its publish to the
    /// last joint's command (ns); 0 when a joint did not answer it.
    pub round_trip_ns: u64,
    /// With [`SAMPLE_REFERENCE`]: the desired positions q_d(t_k) in force (rad), else 0.
    pub q_desired_rad: [f64; JOINTS],
    /// With [`SAMPLE_REFERENCE`]: the desired velocities qd_d(t_k) in force (rad/s), else 0.
    pub qd_desired_rad_s: [f64; JOINTS],
}

impl PlantSample {
    /// The external reference this sample carries, if it carries one.
    pub fn reference(&self) -> Option<Desired> {
        (self.flags & SAMPLE_REFERENCE != 0).then_some(Desired {
            q_rad: self.q_desired_rad,
            qd_rad_s: self.qd_desired_rad_s,
        })
    }
}

/// A desired state of every joint: what a controller tracks.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Desired {
    /// Desired positions q_d (rad).
    pub q_rad: [f64; JOINTS],
    /// Desired velocities qd_d (rad/s).
    pub qd_rad_s: [f64; JOINTS],
}

/// A point of an external reference, published by another process on the session's
/// reference service (`trajectory.reference = "service"`): the desired state that holds from
/// cycle `from_cycle` until the next point's. The plant refuses, and counts, a point for a
/// cycle it has run already, one for another number of joints, one with a non-finite value,
/// one not after the last point it holds, and one it has no room left for.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("nafc_stack::ReferencePoint")]
pub struct ReferencePoint {
    /// The first cycle k it applies to.
    pub from_cycle: u64,
    /// Desired positions q_d (rad).
    pub q_desired_rad: [f64; JOINTS],
    /// Desired velocities qd_d (rad/s).
    pub qd_desired_rad_s: [f64; JOINTS],
    /// The number of joints the publisher means: the arm's, or the point is refused.
    pub joints: u32,
    /// 0: room for a later field, so that the layout has no hidden padding.
    pub reserved: u32,
}

impl ReferencePoint {
    /// The desired state it gives.
    pub fn desired(&self) -> Desired {
        Desired {
            q_rad: self.q_desired_rad,
            qd_rad_s: self.qd_desired_rad_s,
        }
    }

    /// Whether every value is finite.
    pub fn is_finite(&self) -> bool {
        self.q_desired_rad
            .iter()
            .chain(&self.qd_desired_rad_s)
            .all(|v| v.is_finite())
    }
}

/// What a [`JointCommand`] message is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum CommandKind {
    /// A voltage for cycle `cycle`.
    Voltage = 0,
    /// The controller of `joint` is connected and subscribed; the plant may start.
    Ready = 1,
    /// Ready from a restarted controller, which asks for the plant's record of the joint (a
    /// [`JointResume`]); `cycle` carries the process's start time (CLOCK_MONOTONIC ns), so that
    /// the plant answers each process once however often it repeats itself.
    Rejoin = 2,
}

/// One joint's answer to a sample, published by controller-proc.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("nafc_stack::JointCommand")]
pub struct JointCommand {
    /// The cycle k of the sample this answers.
    pub cycle: u64,
    /// 0-based joint index.
    pub joint: u32,
    /// A [`CommandKind`] as u32.
    pub kind: u32,
    /// Applied voltage v = sat(u) (V).
    pub voltage_v: f64,
    /// Uncertainty estimate F^ (V).
    pub f_hat_v: f64,
    /// Time the controller spent computing this command (ns).
    pub compute_ns: u64,
    /// 1 if the voltage saturated at +/-u_max, else 0.
    pub saturated: u32,
    /// Process id of the sending controller.
    pub pid: u32,
    /// NAFC adaptive parameters p^ after this update (V), zeros for other controllers.
    pub adaptive_parameters: [f64; ADAPTIVE_PARAMETERS],
}

impl JointCommand {
    /// The handshake message of `joint`.
    pub fn ready(joint: u32, pid: u32) -> Self {
        Self {
            joint,
            kind: CommandKind::Ready as u32,
            pid,
            ..Default::default()
        }
    }

    /// The handshake message of a restarted controller of `joint`, started at `started_ns`.
    pub fn rejoin(joint: u32, pid: u32, started_ns: u64) -> Self {
        Self {
            cycle: started_ns,
            joint,
            kind: CommandKind::Rejoin as u32,
            pid,
            ..Default::default()
        }
    }

    /// The message's kind, if it is a known one.
    pub fn kind(&self) -> Option<CommandKind> {
        match self.kind {
            0 => Some(CommandKind::Voltage),
            1 => Some(CommandKind::Ready),
            2 => Some(CommandKind::Rejoin),
            _ => None,
        }
    }
}

/// The plant's answer to a Ready in mid-session: the state a restarted controller resumes from,
/// taken from the last command the plant accepted for that joint.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("nafc_stack::JointResume")]
pub struct JointResume {
    /// Cycle of the last accepted command.
    pub cycle: u64,
    /// 0-based joint index.
    pub joint: u32,
    /// 1 if the plant had accepted any command for this joint, else 0 (start from scratch).
    pub valid: u32,
    /// Voltage of that command (V).
    pub voltage_v: f64,
    /// F^ of that command (V).
    pub f_hat_v: f64,
    /// NAFC adaptive parameters p^ after that command (V).
    pub adaptive_parameters: [f64; ADAPTIVE_PARAMETERS],
}
