//! The contract every process of the stack shares: the session configuration (SPEC §6), the
//! desired trajectory (SPEC §3), the motors' nameplate and the controllers' nominal model
//! (SPEC §1-2), the wire messages and service names exchanged over iceoryx2, and the
//! real-time process setup.

pub mod alloc_count;
pub mod arm;
pub mod config;
pub mod console;
pub mod files;
pub mod input;
pub mod latency;
pub mod link;
pub mod messages;
pub mod motor;
pub mod os;
pub mod reference;
pub mod run_dir;
pub mod services;
pub mod timing;
pub mod trace;
pub mod trace_zst;
pub mod trajectory;
pub mod user_files;

pub use config::{ConfigError, SessionConfig};
pub use motor::{MotorParams, NominalModel, PAPER_MOTOR};
pub use trajectory::{DesiredTrajectory, JointReference};

/// Number of joints of the paper's articulated arm.
pub const JOINTS: usize = 3;

/// Exit code of a session process (a controller) that was stopped by a signal before the
/// plant ended the session: an early end, which the supervisor treats as a fault of that
/// process, unlike exit 0 after the plant's last sample.
pub const STOPPED_BEFORE_END: u8 = 3;
