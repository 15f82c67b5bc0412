//! The closed loop in one process, no IPC: the plant library driving the controller library
//! directly. A test and benchmark harness (the reference against which the multi-process
//! session is checked and measured), not the product.

use controller_proc::{JointController, JointSample};
use plant_proc::session::{AppliedCommand, PlantSession, Sample, SessionError};
use shared_types::{SessionConfig, JOINTS};

/// Runs a whole session in lockstep in this process and returns the plant's records.
pub fn run_in_process(cfg: &SessionConfig) -> Result<PlantSession, SessionError> {
    let (session, end) = run_to_end(cfg);
    end.map(|()| session)
}

/// Runs a session in lockstep in this process until its end or until the plant diverges; the
/// session keeps what ran either way (a campaign's figures of a diverged run).
pub fn run_to_end(cfg: &SessionConfig) -> (PlantSession, Result<(), SessionError>) {
    let mut session = PlantSession::new(cfg);
    let mut controllers: [JointController; JOINTS] =
        std::array::from_fn(|j| JointController::from_config(cfg, j));
    while !session.is_done() {
        let sample = session.measure();
        let command = compute_commands(&mut controllers, &sample);
        if let Err(e) = session.advance(&command) {
            return (session, Err(e));
        }
    }
    (session, Ok(()))
}

/// Every joint's controller on its own joint's part of the sample.
#[inline]
pub fn compute_commands(
    controllers: &mut [JointController; JOINTS],
    sample: &Sample,
) -> AppliedCommand {
    let mut command = AppliedCommand::default();
    for (j, c) in controllers.iter_mut().enumerate() {
        let out = c.update(&JointSample {
            t_s: sample.t_s,
            q_rad: sample.q_rad[j],
            qd_rad_s: sample.qd_rad_s[j],
            ia_a: sample.ia_a[j],
            // No outage happens in the in-process loop.
            recovering: false,
        });
        command.voltage_v[j] = out.voltage_v;
        command.f_hat_v[j] = out.f_hat_v;
        command.saturated[j] = out.saturated;
        command.adaptive_parameters[j] = c.adaptive_parameters();
    }
    command
}
