//! The closed loop in one process, no IPC: the plant library driving the controller library
//! directly. A test and benchmark harness (the reference against which the multi-process
//! session is checked and measured), not the product.

use controller_proc::{JointController, JointSample};
use plant_proc::run_loop::{periods_to_slip, wait_until, Pacing};
use plant_proc::session::{AppliedCommand, PlantSession, Sample, SessionError};
use serde::{Deserialize, Serialize};
use shared_types::latency::{new_histogram, LatencySummary};
use shared_types::os::{monotonic_ns, setup_realtime, CoreKeeper, Grants};
use shared_types::{SessionConfig, JOINTS};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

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

/// What the closed loop in one process measured in real time: the floor a session is held to
/// once the plant's and the controllers' work is counted, with no IPC. Beside the bare timer
/// (the same pacing with no work), it tells how much a period's work itself exposes the loop
/// to the machine's stalls, and beside the session, what the separate processes cost.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct InProcessRealtime {
    /// Periods run.
    pub cycles: u64,
    /// Periods whose commands were ready at or after the deadline.
    pub deadline_misses: u64,
    /// The part of them whose period itself began at or after the deadline (what the bare
    /// timer counts).
    pub late_starts: u64,
    /// Periods the schedule slipped by after stalls, as a plant's does (not misses).
    pub slipped_periods: u64,
    /// Period start lateness (ns).
    pub wake_jitter: LatencySummary,
    /// Period start to every joint's command ready (ns): the sample and the updates.
    pub to_commands: LatencySummary,
    /// Period start to the next state integrated (ns): the whole of a period's work.
    pub period_work: LatencySummary,
    /// What the OS granted the loop's thread.
    pub grants: Grants,
}

impl InProcessRealtime {
    /// Share of the periods that missed their deadline.
    pub fn miss_rate(&self) -> f64 {
        self.deadline_misses as f64 / self.cycles.max(1) as f64
    }
}

/// Runs a session's closed loop in real time in this thread: pinned, scheduled and paced as
/// `cfg`'s plant is (resolved; the caller gives it a thread of its own), each period's
/// sample at its absolute start, then every joint's update, then the integration, with the
/// plant's slip after a stall. Memory the thread locked is unlocked again before it returns.
pub fn run_in_process_realtime(
    cfg: &SessionConfig,
    stop: &AtomicBool,
) -> Result<InProcessRealtime, SessionError> {
    let mut grants = setup_realtime(cfg.realtime.core(false), &cfg.realtime);
    let keeper = CoreKeeper::beside(&mut grants, cfg.realtime.pacing());
    let pacing = Pacing::from_config(cfg, Duration::from_secs(10));
    let mut session = PlantSession::new(cfg);
    let mut controllers: [JointController; JOINTS] =
        std::array::from_fn(|j| JointController::from_config(cfg, j));
    let (mut wake, mut to_commands, mut work) = (new_histogram(), new_histogram(), new_histogram());
    let mut out = InProcessRealtime::default();
    let period = pacing.period_ns;
    let mut start_ns = monotonic_ns() + 2 * period;
    let mut k = 0u64;
    let end = loop {
        if session.is_done() || stop.load(Ordering::Relaxed) {
            break Ok(());
        }
        let mut period_start = start_ns + k * period;
        let slip = periods_to_slip(
            monotonic_ns(),
            period_start,
            period,
            cfg.plant.watchdog_periods,
        );
        if slip > 0 {
            start_ns += slip * period;
            out.slipped_periods += slip;
            period_start = start_ns + k * period;
        }
        wait_until(period_start, &pacing);
        let woke = monotonic_ns();
        let sample = session.measure();
        let command = compute_commands(&mut controllers, &sample);
        let ready = monotonic_ns();
        if let Err(e) = session.advance(&command) {
            break Err(e);
        }
        let done = monotonic_ns();
        let deadline = period_start + pacing.deadline_ns;
        out.deadline_misses += (ready >= deadline) as u64;
        out.late_starts += (woke >= deadline) as u64;
        wake.saturating_record(woke.saturating_sub(period_start));
        to_commands.saturating_record(ready.saturating_sub(period_start));
        work.saturating_record(done.saturating_sub(period_start));
        k += 1;
    };
    drop(keeper);
    if grants.memory_locked {
        // SAFETY: munlockall takes no arguments; the rest of the process never asked for it.
        unsafe { libc::munlockall() };
    }
    end?;
    out.cycles = k;
    out.wake_jitter = LatencySummary::of(&wake);
    out.to_commands = LatencySummary::of(&to_commands);
    out.period_work = LatencySummary::of(&work);
    out.grants = grants;
    Ok(out)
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
            // Nor an external reference: no other process publishes to it.
            reference: None,
        });
        command.voltage_v[j] = out.voltage_v;
        command.f_hat_v[j] = out.f_hat_v;
        command.saturated[j] = out.saturated;
        command.adaptive_parameters[j] = c.adaptive_parameters();
    }
    command
}
