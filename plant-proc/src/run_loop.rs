//! The plant's control loop over iceoryx2 (SPEC §4). Lockstep and real time are one loop:
//! publish sample k, collect every joint's command k, integrate the period, go on. They differ
//! only in how they wait: lockstep waits for the commands however long they take; real time
//! starts each period at an absolute time and holds the last command of any joint whose
//! command misses the deadline inside the period.
//!
//! Nothing on the loop allocates, locks or does I/O: the ports, the histograms and the trace
//! are created before the first cycle, and the results are written after the last.

use crate::session::{AppliedCommand, PlantSession, SessionError};
use hdrhistogram::Histogram;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use shared_types::alloc_count::allocations;
use shared_types::config::{Mode, PacingStrategy, SafeAction, WaitStrategy};
use shared_types::latency::new_histogram;
use shared_types::messages::{
    CommandKind, JointCommand, JointResume, PlantSample, SAMPLE_FINAL, SAMPLE_INTERRUPTED,
};
use shared_types::os::{monotonic_ns, sleep_until_ns};
use shared_types::services::{self, Role, ServiceNames, TransportError};
use shared_types::{SessionConfig, JOINTS};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Longest a blocking wait lasts before the loop re-checks for a stop request.
const POLL_SLICE: Duration = Duration::from_millis(50);

/// Why the plant loop failed.
#[derive(Debug, thiserror::Error)]
pub enum PlantLoopError {
    /// Setting up or using the iceoryx2 ports failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// Not every controller said it was ready in time.
    #[error("controllers of joints {missing:?} did not connect within {timeout_s} s")]
    Handshake {
        /// 1-based joints that never sent Ready.
        missing: Vec<usize>,
        /// How long the plant waited (s).
        timeout_s: f64,
    },
    /// In lockstep a joint's command did not come at all.
    #[error("no command from joints {missing:?} for cycle {cycle} within {timeout_s} s (controller dead or stalled)")]
    CommandTimeout {
        /// 1-based joints that did not answer.
        missing: Vec<usize>,
        /// The cycle k waited on.
        cycle: u64,
        /// How long the plant waited (s).
        timeout_s: f64,
    },
    /// The plant itself stopped the session.
    #[error(transparent)]
    Session(#[from] SessionError),
}

/// Counters and histograms of a run, beside the plant's own records.
#[derive(Debug, Clone)]
pub struct LoopReport {
    /// Cycles that ran.
    pub cycles_run: u64,
    /// Whether a stop request ended the run early.
    pub interrupted: bool,
    /// Cycles in which at least one joint's command missed its deadline.
    pub deadline_misses: u64,
    /// Missed commands per joint.
    pub joint_misses: [u64; JOINTS],
    /// Commands refused: non-finite values, unknown joint or kind.
    pub rejected_commands: u64,
    /// Commands that came for an earlier cycle, after their deadline.
    pub late_commands: u64,
    /// Voltages that arrived beyond +/-u_max and were clamped.
    pub clamped_commands: u64,
    /// Real time: samples not published because the plant woke after their deadline.
    pub skipped_samples: u64,
    /// Wall time of the cycles, from the first sample to the last integration (s).
    pub wall_s: f64,
    /// Sample published to last command received (ns), cycles where all commands came.
    pub round_trip: Histogram<u64>,
    /// Period start lateness in real time (ns).
    pub wake_lateness: Histogram<u64>,
    /// Controller compute time carried by the accepted commands (ns).
    pub controller_compute: Histogram<u64>,
    /// Watchdog trips and controller changes, in the order they happened.
    pub events: Vec<PlantEvent>,
    /// Events that did not fit the preallocated list.
    pub events_dropped: u64,
    /// CLOCK_MONOTONIC of cycle 0's period start (ns): in real time, t_k = (start - this) / 1e9.
    pub cycle0_ns: u64,
    /// Heap allocations of this process during the cycles (0 unless the counting allocator
    /// is installed, as plant-proc's binary does).
    pub loop_allocations: u64,
    /// Samples loaned from iceoryx2 during the cycles: iceoryx2 0.10 allocates one small `Rc`
    /// per loan, so a loop that allocates nothing itself shows as many allocations as loans.
    pub iceoryx2_loans: u64,
}

/// Most events a run records; the list is allocated before the first cycle.
pub const MAX_EVENTS: usize = 1024;

/// What happened to a joint's command stream, as the plant saw it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlantEventKind {
    /// No valid command for `watchdog_periods` periods: the safe action applies.
    WatchdogTripped,
    /// Valid commands are back.
    WatchdogCleared,
    /// A Ready came during the run (a restarted controller); the plant answered with its state.
    ResumeSent,
    /// The first command accepted from a controller process (at the start, and after a restart).
    ControllerChanged,
}

/// One event of a run.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PlantEvent {
    /// What happened.
    pub kind: PlantEventKind,
    /// 1-based joint.
    pub joint: usize,
    /// Cycle k it happened in.
    pub cycle: u64,
    /// Simulated time t_k (s).
    pub t_s: f64,
    /// CLOCK_MONOTONIC when the plant saw it (ns).
    pub wall_ns: u64,
    /// Process id of the controller concerned (0 if unknown).
    pub pid: u32,
}

/// How the loop waits, derived from the session.
#[derive(Debug, Clone, Copy)]
pub struct Pacing {
    /// Lockstep or real time.
    pub mode: Mode,
    /// How commands are waited for: event, hybrid or spin.
    pub wait: WaitStrategy,
    /// How each period's start is waited for: sleep, hybrid or spin.
    pub pacing: PacingStrategy,
    /// Control period (ns).
    pub period_ns: u64,
    /// Deadline after the period start (ns).
    pub deadline_ns: u64,
    /// Hybrid spin budget (ns).
    pub spin_budget_ns: u64,
    /// Lockstep: longest wait for a command before the session fails.
    pub command_timeout: Duration,
}

impl Pacing {
    /// The pacing a session asks for.
    pub fn from_config(cfg: &SessionConfig, command_timeout: Duration) -> Self {
        let period_ns = (1e9 / cfg.rate_hz).round() as u64;
        Self {
            mode: cfg.mode,
            wait: cfg.realtime.wait,
            pacing: cfg.realtime.pacing(),
            period_ns,
            deadline_ns: (period_ns as f64 * cfg.realtime.deadline_fraction).round() as u64,
            spin_budget_ns: (cfg.realtime.spin_budget_us * 1e3).round() as u64,
            command_timeout,
        }
    }
}

/// The plant's ports of one session; the plant creates every service.
pub struct PlantPorts {
    // Field order is drop order: ports before their services, services before the node.
    publisher: Publisher<ipc::Service, PlantSample, ()>,
    subscriber: Subscriber<ipc::Service, JointCommand, ()>,
    notifier: Notifier<ipc::Service>,
    listener: Listener<ipc::Service>,
    resume: Publisher<ipc::Service, JointResume, ()>,
    loans: Cell<u64>,
    _resume: services::ResumeService,
    _state: services::StateService,
    _command: services::CommandService,
    _state_event: services::EventService,
    _command_event: services::EventService,
    _node: Node<ipc::Service>,
}

impl PlantPorts {
    /// Connects the ports to every subscriber and listener there is now: iceoryx2 otherwise
    /// does it lazily on the first send, opening shared memory inside the loop.
    fn connect_all(&self) -> Result<(), TransportError> {
        self.publisher
            .update_connections()
            .map_err(|e| TransportError::new("connect sample publisher", e))?;
        self.resume
            .update_connections()
            .map_err(|e| TransportError::new("connect resume publisher", e))?;
        self.notifier
            .update_connections()
            .map_err(|e| TransportError::new("connect sample notifier", e))
    }

    /// Creates the session's services and the plant's ports on them.
    pub fn create(session: &str) -> Result<Self, TransportError> {
        let names = ServiceNames::new(session);
        let node = services::create_node(&format!("plant-{session}"))?;
        let state = services::state_service(&node, &names, Role::Create)?;
        let command = services::command_service(&node, &names, Role::Create)?;
        let state_event = services::event_service(&node, &names.state_event(), Role::Create)?;
        let command_event = services::event_service(&node, &names.command_event(), Role::Create)?;
        let resume = services::resume_service(&node, &names, Role::Create)?;
        Ok(Self {
            resume: services::publisher(&resume)?,
            loans: Cell::new(0),
            _resume: resume,
            subscriber: services::subscriber(&command)?,
            listener: services::listener(&command_event)?,
            publisher: services::publisher(&state)?,
            notifier: services::notifier(&state_event)?,
            _state: state,
            _command: command,
            _state_event: state_event,
            _command_event: command_event,
            _node: node,
        })
    }

    fn publish(&self, sample: PlantSample, notify: bool) -> Result<(), TransportError> {
        self.loans.set(self.loans.get() + 1);
        let loan = self
            .publisher
            .loan_uninit()
            .map_err(|e| TransportError::new("loan sample", e))?;
        loan.write_payload(sample)
            .send()
            .map_err(|e| TransportError::new("send sample", e))?;
        if notify {
            self.notifier
                .notify()
                .map_err(|e| TransportError::new("notify sample", e))?;
        }
        Ok(())
    }

    fn send_resume(&self, msg: JointResume) -> Result<(), TransportError> {
        self.loans.set(self.loans.get() + 1);
        self.resume
            .send_copy(msg)
            .map(|_| ())
            .map_err(|e| TransportError::new("send resume", e))
    }

    /// Blocks until a command is notified or `timeout` passes; drains the notifications.
    fn wait_for_command(&self, timeout: Duration) -> Result<(), TransportError> {
        services::wait(&self.listener, timeout, "wait for command")
    }

    fn drain_notifications(&self) {
        let _ = self.listener.try_wait(|_| {});
    }
}

fn missing_joints(mask: u32, expected: u32) -> Vec<usize> {
    (0..JOINTS)
        .filter(|j| expected & (1 << j) != 0 && mask & (1 << j) == 0)
        .map(|j| j + 1)
        .collect()
}

/// Waits until every joint's controller has sent Ready or Rejoin (its subscriber exists by
/// then, so no sample is lost); returns early, false, on a stop request. A Rejoin (a
/// controller restarted before the first cycle) is answered in the cycles, where it repeats.
pub fn handshake(
    ports: &PlantPorts,
    timeout: Duration,
    stop: &AtomicBool,
) -> Result<bool, PlantLoopError> {
    let all = (1u32 << JOINTS) - 1;
    let mut ready = 0u32;
    let start = monotonic_ns();
    while ready != all {
        if stop.load(Ordering::Relaxed) {
            return Ok(false);
        }
        while let Some(msg) = ports
            .subscriber
            .receive()
            .map_err(|e| TransportError::new("receive handshake", e))?
        {
            let handshake = matches!(msg.kind(), Some(CommandKind::Ready | CommandKind::Rejoin));
            if handshake && (msg.joint as usize) < JOINTS {
                ready |= 1 << msg.joint;
            }
        }
        if ready == all {
            break;
        }
        if monotonic_ns() - start > timeout.as_nanos() as u64 {
            return Err(PlantLoopError::Handshake {
                missing: missing_joints(ready, all),
                timeout_s: timeout.as_secs_f64(),
            });
        }
        ports.wait_for_command(POLL_SLICE)?;
    }
    ports.drain_notifications();
    Ok(true)
}

/// Runs the session's cycles over `ports` until done or `stop` is set.
///
/// The report comes back whatever happens, with the error that ended the run, if any; the
/// last sample (final, or interrupted on a stop or an error) is always published, so the
/// controllers end with the plant.
pub fn run(
    session: &mut PlantSession,
    ports: &PlantPorts,
    pacing: &Pacing,
    stop: &AtomicBool,
) -> (LoopReport, Result<(), PlantLoopError>) {
    let mut report = LoopReport {
        cycles_run: 0,
        interrupted: false,
        deadline_misses: 0,
        joint_misses: [0; JOINTS],
        rejected_commands: 0,
        late_commands: 0,
        clamped_commands: 0,
        skipped_samples: 0,
        wall_s: 0.0,
        round_trip: new_histogram(),
        wake_lateness: new_histogram(),
        controller_compute: new_histogram(),
        events: Vec::with_capacity(MAX_EVENTS),
        events_dropped: 0,
        loop_allocations: 0,
        iceoryx2_loans: 0,
        cycle0_ns: 0,
    };
    let connected = ports.connect_all().map_err(PlantLoopError::from);
    let wall_start = monotonic_ns();
    let allocations_before = allocations();
    let loans_before = ports.loans.get();
    let outcome = connected.and_then(|_| cycles(session, ports, pacing, stop, &mut report));
    report.wall_s = (monotonic_ns() - wall_start) as f64 * 1e-9;
    report.loop_allocations = allocations() - allocations_before;
    report.iceoryx2_loans = ports.loans.get() - loans_before;
    let s = session.sample();
    let last = ports.publish(
        PlantSample {
            cycle: s.cycle,
            t_s: s.t_s,
            q_rad: s.q_rad,
            qd_rad_s: s.qd_rad_s,
            ia_a: s.ia_a,
            published_ns: monotonic_ns(),
            flags: if report.interrupted || outcome.is_err() || !session.is_done() {
                SAMPLE_INTERRUPTED
            } else {
                SAMPLE_FINAL
            },
            joints: JOINTS as u32,
        },
        true,
    );
    (report, outcome.and(last.map_err(PlantLoopError::from)))
}

/// The cycles themselves.
fn cycles(
    session: &mut PlantSession,
    ports: &PlantPorts,
    pacing: &Pacing,
    stop: &AtomicBool,
    report: &mut LoopReport,
) -> Result<(), PlantLoopError> {
    let watchdog = WatchdogSettings {
        periods: session.watchdog_periods,
        action: session.safe_action,
    };
    let mut joints = [JointWatch::default(); JOINTS];
    // The (pid, start time) of the last process each joint's Rejoin was answered for.
    let mut rejoined = [(0u32, 0u64); JOINTS];
    let realtime = pacing.mode == Mode::Realtime;
    // Spinning readers poll; only blocking ones need the notification's system call.
    let notify = pacing.wait != WaitStrategy::Spin;
    let all = (1u32 << JOINTS) - 1;
    let u_max = session.nominal.max_voltage_v;
    // Real time starts a little ahead so the first period is not already late.
    let start_ns = monotonic_ns() + 2 * pacing.period_ns;
    report.cycle0_ns = start_ns;
    while !session.is_done() {
        if stop.load(Ordering::Relaxed) {
            report.interrupted = true;
            break;
        }
        let k = session.cycle();
        let period_start = start_ns + k * pacing.period_ns;
        if realtime {
            wait_until(period_start, pacing);
            report
                .wake_lateness
                .saturating_record(monotonic_ns().saturating_sub(period_start));
        }
        let s = session.measure();
        if realtime && monotonic_ns() >= period_start + pacing.deadline_ns {
            // Woken after this period's deadline (the host stalled us): no command can make it,
            // so the period runs on held commands without a sample nobody could answer in time.
            // Catching up this way costs no IPC, so the loop is back on schedule sooner.
            let mut command = session.last_command();
            command.held = [false; JOINTS];
            // The plant was late, not the controllers: counted as a miss, held, but no
            // controller's watchdog moves for it.
            mark_misses(
                report,
                &mut joints,
                &mut command,
                0,
                None,
                &s,
                monotonic_ns(),
            );
            report.skipped_samples += 1;
            session.advance(&command)?;
            report.cycles_run += 1;
            continue;
        }
        let published_ns = monotonic_ns();
        let wire = PlantSample {
            cycle: s.cycle,
            t_s: s.t_s,
            q_rad: s.q_rad,
            qd_rad_s: s.qd_rad_s,
            ia_a: s.ia_a,
            published_ns,
            flags: 0,
            joints: JOINTS as u32,
        };
        // The first sample is always notified: controllers wait for it blocking.
        ports.publish(wire, notify || k == 0)?;
        let mut command: AppliedCommand = session.last_command();
        command.held = [false; JOINTS];
        let mut got = 0u32;
        let deadline = period_start + pacing.deadline_ns;
        let wait_start = monotonic_ns();
        let mut last_received = published_ns;
        loop {
            while let Some(msg) = ports
                .subscriber
                .receive()
                .map_err(|e| TransportError::new("receive command", e))?
            {
                match accept(&msg, k, u_max) {
                    Verdict::Accept {
                        joint,
                        voltage,
                        clamped,
                    } => {
                        got |= 1 << joint;
                        let w = &mut joints[joint];
                        let now = monotonic_ns();
                        if w.pid != msg.pid {
                            record(
                                report,
                                PlantEventKind::ControllerChanged,
                                joint,
                                &s,
                                now,
                                msg.pid,
                            );
                        }
                        if w.tripped {
                            record(
                                report,
                                PlantEventKind::WatchdogCleared,
                                joint,
                                &s,
                                now,
                                msg.pid,
                            );
                        }
                        *w = JointWatch {
                            pid: msg.pid,
                            silent: 0,
                            tripped: false,
                            accepted_any: true,
                        };
                        command.voltage_v[joint] = voltage;
                        command.f_hat_v[joint] = msg.f_hat_v;
                        command.saturated[joint] = msg.saturated != 0;
                        command.adaptive_parameters[joint] = msg.adaptive_parameters;
                        report.clamped_commands += clamped as u64;
                        report.controller_compute.saturating_record(msg.compute_ns);
                        last_received = monotonic_ns();
                    }
                    Verdict::Late => report.late_commands += 1,
                    // A Ready still queued from the handshake: that process has its sample.
                    Verdict::Handshake { rejoin: false } => {}
                    Verdict::Handshake { rejoin: true } => {
                        let j = msg.joint as usize;
                        // A restarted controller repeats Rejoin until it has its resume and a
                        // sample: each process (pid, start time) is answered once.
                        let process = (msg.pid, msg.cycle);
                        if j < JOINTS && rejoined[j] != process {
                            rejoined[j] = process;
                            let last = session.last_command();
                            ports.send_resume(JointResume {
                                cycle: k.saturating_sub(1),
                                joint: msg.joint,
                                valid: joints[j].accepted_any as u32,
                                voltage_v: last.voltage_v[j],
                                f_hat_v: last.f_hat_v[j],
                                adaptive_parameters: last.adaptive_parameters[j],
                            })?;
                            // A process that subscribed after this cycle's sample went out
                            // would otherwise wait for it forever in lockstep; controllers
                            // that answered it already ignore the repeat.
                            ports.publish(wire, true)?;
                            record(
                                report,
                                PlantEventKind::ResumeSent,
                                j,
                                &s,
                                monotonic_ns(),
                                msg.pid,
                            );
                        }
                    }
                    Verdict::Reject => report.rejected_commands += 1,
                }
            }
            if got == all {
                break;
            }
            let now = monotonic_ns();
            if realtime && now >= deadline {
                mark_misses(
                    report,
                    &mut joints,
                    &mut command,
                    got,
                    Some(&watchdog),
                    &s,
                    now,
                );
                break;
            }
            if !realtime {
                if stop.load(Ordering::Relaxed) {
                    report.interrupted = true;
                    break;
                }
                if now - published_ns > pacing.command_timeout.as_nanos() as u64 {
                    return Err(PlantLoopError::CommandTimeout {
                        missing: missing_joints(got, all),
                        cycle: k,
                        timeout_s: pacing.command_timeout.as_secs_f64(),
                    });
                }
            }
            let remaining = if realtime {
                Duration::from_nanos(deadline - now).min(POLL_SLICE)
            } else {
                POLL_SLICE
            };
            match pacing.wait {
                WaitStrategy::Spin => std::hint::spin_loop(),
                WaitStrategy::Hybrid if now - wait_start < pacing.spin_budget_ns => {
                    std::hint::spin_loop()
                }
                _ => ports.wait_for_command(remaining)?,
            }
        }
        if report.interrupted {
            break;
        }
        if got == all {
            report
                .round_trip
                .saturating_record(last_received - published_ns);
        }
        session.advance(&command)?;
        report.cycles_run += 1;
    }
    Ok(())
}

/// The watchdog's settings.
#[derive(Debug, Clone, Copy)]
struct WatchdogSettings {
    periods: u32,
    action: SafeAction,
}

/// What the plant tracks of one joint's command stream.
#[derive(Debug, Clone, Copy, Default)]
struct JointWatch {
    /// Process id of the last accepted command's sender.
    pid: u32,
    /// Consecutive periods without a valid command.
    silent: u32,
    /// Whether the safe action applies.
    tripped: bool,
    /// Whether any command was accepted yet.
    accepted_any: bool,
}

/// Counts a deadline miss for every joint not in `got`: the command is held (or zeroed once the
/// watchdog has tripped and the safe action says so). `watchdog` is `None` when the plant
/// itself was late, which says nothing about the controllers.
#[inline]
fn mark_misses(
    report: &mut LoopReport,
    joints: &mut [JointWatch; JOINTS],
    command: &mut AppliedCommand,
    got: u32,
    watchdog: Option<&WatchdogSettings>,
    s: &crate::session::Sample,
    now: u64,
) {
    report.deadline_misses += 1;
    for (j, w) in joints.iter_mut().enumerate() {
        let missed = got & (1 << j) == 0;
        report.joint_misses[j] += missed as u64;
        command.held[j] = missed;
        let Some(watchdog) = watchdog.filter(|_| missed) else {
            continue;
        };
        w.silent += 1;
        if w.silent >= watchdog.periods && !w.tripped {
            w.tripped = true;
            let pid = w.pid;
            record(report, PlantEventKind::WatchdogTripped, j, s, now, pid);
        }
        if w.tripped && watchdog.action == SafeAction::Zero {
            command.voltage_v[j] = 0.0;
            command.f_hat_v[j] = 0.0;
            command.saturated[j] = false;
        }
    }
}

/// Appends an event without ever growing the preallocated list.
#[inline]
fn record(
    report: &mut LoopReport,
    kind: PlantEventKind,
    joint: usize,
    s: &crate::session::Sample,
    wall_ns: u64,
    pid: u32,
) {
    if report.events.len() < report.events.capacity() {
        report.events.push(PlantEvent {
            kind,
            joint: joint + 1,
            cycle: s.cycle,
            t_s: s.t_s,
            wall_ns,
            pid,
        });
    } else {
        report.events_dropped += 1;
    }
}

/// The machine's own misses: the plant's pacing with no work and no IPC. Each period waits
/// for its absolute start as the plant does; a period whose wake-up comes after its deadline
/// is a miss. Returns (misses, wake-up lateness in ns).
pub fn timer_baseline(pacing: &Pacing, cycles: u64, stop: &AtomicBool) -> (u64, Histogram<u64>) {
    let mut lateness = new_histogram();
    let mut misses = 0;
    let start_ns = monotonic_ns() + 2 * pacing.period_ns;
    for k in 0..cycles {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        let period_start = start_ns + k * pacing.period_ns;
        wait_until(period_start, pacing);
        let now = monotonic_ns();
        lateness.saturating_record(now.saturating_sub(period_start));
        misses += (now >= period_start + pacing.deadline_ns) as u64;
    }
    (misses, lateness)
}

/// Sleeps, spins, or both, until the absolute time `t_ns`.
#[inline]
fn wait_until(t_ns: u64, pacing: &Pacing) {
    match pacing.pacing {
        PacingStrategy::Sleep => sleep_until_ns(t_ns),
        PacingStrategy::Hybrid => {
            sleep_until_ns(t_ns.saturating_sub(pacing.spin_budget_ns));
            while monotonic_ns() < t_ns {
                std::hint::spin_loop();
            }
        }
        PacingStrategy::Spin => {
            while monotonic_ns() < t_ns {
                std::hint::spin_loop();
            }
        }
    }
}

/// What the plant makes of one received command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// A valid voltage for this cycle, clamped to +/-u_max.
    Accept {
        /// 0-based joint.
        joint: usize,
        /// The voltage to apply (V).
        voltage: f64,
        /// Whether it had to be clamped.
        clamped: bool,
    },
    /// A valid command for an earlier cycle.
    Late,
    /// A Ready message, or a restarted controller's Rejoin.
    Handshake {
        /// Whether it is a Rejoin, which asks for the joint's resume.
        rejoin: bool,
    },
    /// Non-finite values, an unknown joint or kind, or a future cycle.
    Reject,
}

/// The plant defends itself: it applies only finite voltages for this cycle and a known joint,
/// clamped to +/-u_max whatever arrives.
#[inline]
pub fn accept(msg: &JointCommand, cycle: u64, u_max: f64) -> Verdict {
    match msg.kind() {
        Some(CommandKind::Ready) => return Verdict::Handshake { rejoin: false },
        Some(CommandKind::Rejoin) => return Verdict::Handshake { rejoin: true },
        Some(CommandKind::Voltage) => {}
        None => return Verdict::Reject,
    }
    if msg.joint as usize >= JOINTS || !msg.voltage_v.is_finite() || !msg.f_hat_v.is_finite() {
        return Verdict::Reject;
    }
    if msg.cycle < cycle {
        return Verdict::Late;
    }
    if msg.cycle > cycle {
        return Verdict::Reject;
    }
    let voltage = msg.voltage_v.clamp(-u_max, u_max);
    Verdict::Accept {
        joint: msg.joint as usize,
        voltage,
        clamped: voltage != msg.voltage_v,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cmd(cycle: u64, joint: u32, v: f64) -> JointCommand {
        JointCommand {
            cycle,
            joint,
            voltage_v: v,
            ..Default::default()
        }
    }

    #[test]
    fn plant_refuses_what_it_must_not_apply() {
        assert_eq!(
            accept(&cmd(5, 1, 3.0), 5, 40.0),
            Verdict::Accept {
                joint: 1,
                voltage: 3.0,
                clamped: false
            }
        );
        assert_eq!(
            accept(&cmd(5, 2, 1e6), 5, 40.0),
            Verdict::Accept {
                joint: 2,
                voltage: 40.0,
                clamped: true
            }
        );
        assert_eq!(
            accept(&cmd(5, 0, -41.0), 5, 40.0),
            Verdict::Accept {
                joint: 0,
                voltage: -40.0,
                clamped: true
            }
        );
        assert_eq!(accept(&cmd(5, 1, f64::NAN), 5, 40.0), Verdict::Reject);
        assert_eq!(accept(&cmd(5, 1, f64::INFINITY), 5, 40.0), Verdict::Reject);
        assert_eq!(accept(&cmd(5, 3, 1.0), 5, 40.0), Verdict::Reject);
        assert_eq!(accept(&cmd(6, 1, 1.0), 5, 40.0), Verdict::Reject);
        assert_eq!(accept(&cmd(4, 1, 1.0), 5, 40.0), Verdict::Late);
        let mut bad_f = cmd(5, 1, 1.0);
        bad_f.f_hat_v = f64::NAN;
        assert_eq!(accept(&bad_f, 5, 40.0), Verdict::Reject);
        let mut unknown = cmd(5, 1, 1.0);
        unknown.kind = 7;
        assert_eq!(accept(&unknown, 5, 40.0), Verdict::Reject);
        assert_eq!(
            accept(&JointCommand::ready(1, 1), 5, 40.0),
            Verdict::Handshake { rejoin: false }
        );
        assert_eq!(
            accept(&JointCommand::rejoin(1, 1, 99), 5, 40.0),
            Verdict::Handshake { rejoin: true }
        );
    }
}
