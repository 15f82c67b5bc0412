//! The plant's control loop over iceoryx2 (SPEC §4). Lockstep and real time are one loop:
//! publish sample k, collect every joint's command k, integrate the period, go on. They differ
//! only in how they wait: lockstep waits for the commands however long they take; real time
//! starts each period at an absolute time and holds the last command of any joint whose
//! command misses the deadline inside the period.
//!
//! Nothing on the loop allocates, locks or does I/O: the ports, the histograms and the trace
//! are created before the first cycle, and the results are written after the last.

use crate::session::{AppliedCommand, PlantSession, Sample, SessionError};
use hdrhistogram::Histogram;
use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use shared_types::alloc_count::allocations;
use shared_types::config::{Handoff, Mode, PacingStrategy, SafeAction, WaitStrategy};
use shared_types::latency::new_histogram;
use shared_types::messages::{
    sample_skip, CommandKind, Desired, JointCommand, JointResume, PlantSample, ReferencePoint,
    SAMPLE_FINAL, SAMPLE_INTERRUPTED, SAMPLE_LATE, SAMPLE_RECOVERING, SAMPLE_REFERENCE,
};
use shared_types::os::{monotonic_ns, parent_pid, sleep_until_ns, Woken};
use shared_types::run_dir::{PlantEvent, PlantEventKind};
use shared_types::services::{self, EventWait, Role, ServiceNames, TransportError};
use shared_types::timing::{CycleTiming, Timing};
use shared_types::{SessionConfig, JOINTS};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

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
    /// The supervisor, which times the kill faults by the samples, never subscribed to them.
    #[error("the supervisor did not subscribe to the samples within {timeout_s} s (it times the session's kill faults by them)")]
    SupervisorAbsent {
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
    /// Messages refused because their publisher is not the one bound to the joint by a
    /// handshake (a rogue or stale process).
    pub refused_commands: u64,
    /// Ready or Rejoin messages refused: the publisher's process is not a sibling controller
    /// started by the supervisor, or it does not own the publisher it sent from.
    pub refused_handshakes: u64,
    /// Commands that came for an earlier cycle, after their deadline.
    pub late_commands: u64,
    /// Voltages that arrived beyond +/-u_max and were clamped.
    pub clamped_commands: u64,
    /// Real time: samples not published because the plant woke after their deadline.
    pub skipped_samples: u64,
    /// Real time: periods the schedule slipped because the plant itself stood still for at
    /// least `watchdog_periods` periods (simulated time paused with it).
    pub slipped_periods: u64,
    /// Wake-ups that brought no message (a notification flood costs this, bounded per cycle).
    pub spurious_wakeups: u64,
    /// Wall time of the cycles, from the first sample to the last integration (s).
    pub wall_s: f64,
    /// Sample published to last command received (ns), cycles where all commands came.
    pub round_trip: Histogram<u64>,
    /// The last cycle's round trip (ns), 0 when a joint did not answer it: the next
    /// sample carries it.
    pub last_round_trip_ns: u64,
    /// Period start lateness in real time (ns).
    pub wake_lateness: Histogram<u64>,
    /// Controller compute time carried by the accepted commands (ns).
    pub controller_compute: Histogram<u64>,
    /// Watchdog trips and controller changes, in the order they happened.
    pub events: Vec<PlantEvent>,
    /// Events that did not fit the preallocated list.
    pub events_dropped: u64,
    /// CLOCK_MONOTONIC of cycle 0's place on the real-time schedule (ns): t_k = (start -
    /// this) / 1e9 from cycle 1 until the first `PlantStalled` event, which shifts the schedule
    /// by its periods. Cycle 0 itself, the first exchange, ran before the schedule started.
    pub cycle0_ns: u64,
    /// Real time: cycle 0's sample published to its last command received (ns), untimed,
    /// before the schedule starts (see [`services::FIRST_EXCHANGE_TIMEOUT`]); 0 in lockstep.
    pub first_exchange_ns: u64,
    /// Heap allocations of this process during the cycles (0 unless the counting allocator
    /// is installed, as plant-proc's binary does).
    pub loop_allocations: u64,
    /// Samples loaned from iceoryx2 during the cycles: iceoryx2 0.10 allocates one small `Rc`
    /// per loan, so a loop that allocates nothing itself shows as many allocations as loans.
    pub iceoryx2_loans: u64,
}

/// Most events a run records; the list is allocated before the first cycle.
pub const MAX_EVENTS: usize = 1024;

/// How the loop waits, derived from the session.
#[derive(Debug, Clone, Copy)]
pub struct Pacing {
    /// Lockstep or real time.
    pub mode: Mode,
    /// How commands are waited for: event, hybrid or spin.
    pub wait: WaitStrategy,
    /// Who notifies whom, and whether a side with nothing to read yields its core.
    pub handoff: Handoff,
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
        let period_ns = cfg.period_ns();
        Self {
            mode: cfg.mode,
            wait: cfg.realtime.wait,
            handoff: cfg.handoff(),
            pacing: cfg.realtime.pacing(),
            period_ns,
            deadline_ns: (period_ns as f64 * cfg.realtime.deadline_fraction).round() as u64,
            spin_budget_ns: cfg.realtime.spin_budget_ns(),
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
    commands: EventWait,
    resume: Publisher<ipc::Service, JointResume, ()>,
    /// `trajectory.reference = "service"`: the external reference's points.
    reference: Option<Subscriber<ipc::Service, ReferencePoint, ()>>,
    _reference: Option<services::ReferenceService>,
    loans: Cell<u64>,
    _resume: services::ResumeService,
    state: services::StateService,
    command: services::CommandService,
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

    /// Creates the session's services and the plant's ports on them; sample readers may
    /// queue [`services::state_buffer`] samples at `rate_hz`. With `reference`, also the
    /// reference service, for another process to feed.
    pub fn create(session: &str, rate_hz: f64, reference: bool) -> Result<Self, TransportError> {
        let names = ServiceNames::new(session);
        let node = services::create_node(&format!("plant-{session}"))?;
        let buffer = services::state_buffer(rate_hz);
        let state = services::state_service_with_buffer(&node, &names, Role::Create, buffer)?;
        let command = services::command_service(&node, &names, Role::Create)?;
        let state_event = services::event_service(&node, &names.state_event(), Role::Create)?;
        let command_event = services::event_service(&node, &names.command_event(), Role::Create)?;
        let resume = services::resume_service(&node, &names, Role::Create)?;
        let reference_service = reference
            .then(|| services::reference_service(&node, &names, Role::Create))
            .transpose()?;
        Ok(Self {
            reference: reference_service
                .as_ref()
                .map(services::subscriber)
                .transpose()?,
            _reference: reference_service,
            resume: services::publisher(&resume)?,
            loans: Cell::new(0),
            _resume: resume,
            subscriber: services::subscriber(&command)?,
            commands: EventWait::new(&command_event)?,
            publisher: services::publisher(&state)?,
            notifier: services::notifier(&state_event)?,
            state,
            command,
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

    /// Whether this process's parent (the supervisor) subscribes to the samples, by
    /// iceoryx2's own registry of the service.
    fn parent_subscribed(&self) -> bool {
        let parent = std::os::unix::process::parent_id();
        let mut found = false;
        self.state.dynamic_config().list_subscribers(|s| {
            found = s
                .node_id
                .pid::<ipc::Service>()
                .ok()
                .map(|p| p.value() as u32)
                == Some(parent);
            if found {
                CallbackProgression::Stop
            } else {
                CallbackProgression::Continue
            }
        });
        found
    }

    /// The process id of the node that owns command publisher `id`, from iceoryx2's own
    /// registry of the service (not from what the message says about itself).
    fn publisher_pid(&self, id: UniquePublisherId) -> Option<u32> {
        let mut pid = None;
        self.command.dynamic_config().list_publishers(|p| {
            if p.publisher_id == id {
                pid = p
                    .node_id
                    .pid::<ipc::Service>()
                    .ok()
                    .map(|p| p.value() as u32);
                CallbackProgression::Stop
            } else {
                CallbackProgression::Continue
            }
        });
        pid
    }
}

/// The most messages taken per drain before the loop looks at the clock again: every queue
/// full (publishers times buffer), so a flood cannot keep the plant draining past a deadline.
const DRAIN_LIMIT: usize = services::MAX_COMMAND_PUBLISHERS * services::COMMAND_BUFFER;
/// Wake-ups without a message tolerated per cycle before the plant stops listening and polls
/// the queue on the clock instead: a notification flood then costs a bounded number of
/// wake-ups per period, not one per notification.
const SPURIOUS_LIMIT: u32 = 16;
/// Polling step under a notification flood, as a share of the deadline (real time), or
/// fixed (lockstep).
const FLOOD_STEPS_PER_DEADLINE: u64 = 16;
const FLOOD_STEP_LOCKSTEP_NS: u64 = 20_000;

/// Who sent a handshake, as far as the plant can tell.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Sender {
    /// A sibling: a controller the supervisor started on this host.
    Sibling,
    /// The supervisor itself: its network link, speaking for remote joints' controllers.
    Supervisor,
    /// Anyone else, or a process that does not own the publisher it sent from.
    Untrusted,
}

/// Who process `pid` is to this plant; only asked for a publisher the plant has not judged
/// yet.
fn sender_of(pid: u32) -> Sender {
    let parent = std::os::unix::process::parent_id();
    if parent <= 1 {
        Sender::Untrusted
    } else if pid == parent {
        Sender::Supervisor
    } else if parent_pid(pid) == Some(parent) {
        Sender::Sibling
    } else {
        Sender::Untrusted
    }
}

/// Publishers the plant has judged, by iceoryx2 port id: a fixed table, so judging a flood
/// of messages costs a lookup each, and only a publisher never seen before costs a look at
/// iceoryx2's registry and `/proc`.
struct Senders {
    ids: [u128; SENDERS],
    judged: [Sender; SENDERS],
    len: usize,
    next_evict: usize,
}

/// Entries of [`Senders`]: the service holds at most `MAX_COMMAND_PUBLISHERS` at once; the
/// rest is room for publishers that came and went.
const SENDERS: usize = 4 * services::MAX_COMMAND_PUBLISHERS;

impl Senders {
    fn new() -> Self {
        Self {
            ids: [0; SENDERS],
            judged: [Sender::Untrusted; SENDERS],
            len: 0,
            next_evict: 0,
        }
    }

    /// Who `id`, which sent a handshake claiming process `pid`, is: a controller started by
    /// the supervisor, or the supervisor, that owns that publisher, or neither.
    fn judge(&mut self, ports: &PlantPorts, id: UniquePublisherId, pid: u32) -> Sender {
        let key = id.value();
        if let Some(i) = self.ids[..self.len].iter().position(|k| *k == key) {
            return self.judged[i];
        }
        let trusted = if ports.publisher_pid(id) == Some(pid) {
            sender_of(pid)
        } else {
            Sender::Untrusted
        };
        let i = if self.len < SENDERS {
            self.len += 1;
            self.len - 1
        } else {
            // Full (publishers came and went): forget the oldest judgement.
            self.next_evict = (self.next_evict + 1) % SENDERS;
            self.next_evict
        };
        self.ids[i] = key;
        self.judged[i] = trusted;
        trusted
    }
}

fn missing_joints(mask: u32, expected: u32) -> Vec<usize> {
    (0..JOINTS)
        .filter(|j| expected & (1 << j) != 0 && mask & (1 << j) == 0)
        .map(|j| j + 1)
        .collect()
}

/// What the plant knows of one joint's command stream.
#[derive(Debug, Clone, Copy, Default)]
struct JointLink {
    /// The publisher whose handshake was accepted: only its commands are applied.
    publisher: Option<u128>,
    /// Process id of the last accepted command's sender.
    pid: u32,
    /// Consecutive periods without a valid command.
    silent: u32,
    /// Whether the safe action applies.
    tripped: bool,
    /// Whether any command was accepted yet.
    accepted_any: bool,
    /// The cycle of the last accepted command.
    accepted_cycle: u64,
    /// Handshakes that bound the joint to a new publisher (1 after the first Ready).
    bindings: u32,
}

/// The plant's side of the protocol with the controllers: who is bound to which joint, and
/// what each message does. It outlives the handshake, so the cycles know who said Ready.
pub struct Responder {
    senders: Senders,
    joints: [JointLink; JOINTS],
    /// Bit j: joint j's controller is remote, and its handshakes come from the supervisor's
    /// link; every other joint's come from a sibling controller.
    remote: u32,
}

impl Default for Responder {
    fn default() -> Self {
        Self::new(0)
    }
}

impl Responder {
    /// Nobody bound yet; the joints in `remote` (`LinkConfig::remote_mask`) are served over
    /// the supervisor's link.
    pub fn new(remote: u32) -> Self {
        Self {
            senders: Senders::new(),
            joints: [JointLink::default(); JOINTS],
            remote,
        }
    }

    /// A Ready or Rejoin from publisher `id`: binds the joint to it when it is a trusted
    /// controller (a sibling for a local joint, the supervisor's link for a remote one); says
    /// whether it did, or it was bound already, or the sender is refused.
    fn bind(&mut self, ports: &PlantPorts, id: UniquePublisherId, msg: &JointCommand) -> Bind {
        let j = msg.joint as usize;
        if j >= JOINTS {
            return Bind::Refused;
        }
        let wanted = if self.remote & (1 << j) != 0 {
            Sender::Supervisor
        } else {
            Sender::Sibling
        };
        if self.senders.judge(ports, id, msg.pid) != wanted {
            return Bind::Refused;
        }
        let link = &mut self.joints[j];
        if link.publisher == Some(id.value()) {
            return Bind::Known;
        }
        link.publisher = Some(id.value());
        link.bindings += 1;
        Bind::New(j)
    }

    /// Whether joint `j` takes commands from publisher `id`.
    fn bound(&self, j: usize, id: UniquePublisherId) -> bool {
        self.joints[j].publisher == Some(id.value())
    }
}

/// What a handshake did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Bind {
    /// The joint (0-based) is now bound to this publisher.
    New(usize),
    /// It already was: a repeat.
    Known,
    /// Not a trusted controller.
    Refused,
}

/// Waits until every joint's controller has sent Ready or Rejoin (its subscriber exists by
/// then, so no sample is lost); returns early, false, on a stop request. Only a trusted
/// controller's handshake counts, so a spoofed Ready cannot start the plant before the real
/// controllers subscribe. A Rejoin (a controller restarted before the first cycle) is
/// answered in the cycles, where it repeats. With `await_supervisor` it also waits for the
/// supervisor's subscription to the samples: the supervisor injects the kill faults when the
/// samples reach their time, and a lockstep session can reach it before a late subscriber
/// sees a single sample (a replay then waits forever for the kill's successor).
pub fn handshake(
    ports: &PlantPorts,
    responder: &mut Responder,
    timeout: Duration,
    await_supervisor: bool,
    stop: &AtomicBool,
    refused: &mut u64,
) -> Result<bool, PlantLoopError> {
    let all = (1u32 << JOINTS) - 1;
    let mut ready = 0u32;
    let start = monotonic_ns();
    loop {
        if stop.load(Ordering::Relaxed) {
            return Ok(false);
        }
        for _ in 0..DRAIN_LIMIT {
            let Some(msg) = ports
                .subscriber
                .receive()
                .map_err(|e| TransportError::new("receive handshake", e))?
            else {
                break;
            };
            if !matches!(msg.kind(), Some(CommandKind::Ready | CommandKind::Rejoin)) {
                continue;
            }
            match responder.bind(ports, msg.header().publisher_id(), &msg) {
                Bind::New(j) => ready |= 1 << j,
                Bind::Known => {}
                Bind::Refused => *refused += 1,
            }
        }
        if ready == all && (!await_supervisor || ports.parent_subscribed()) {
            break;
        }
        if monotonic_ns() - start > timeout.as_nanos() as u64 {
            let timeout_s = timeout.as_secs_f64();
            return Err(if ready == all {
                PlantLoopError::SupervisorAbsent { timeout_s }
            } else {
                PlantLoopError::Handshake {
                    missing: missing_joints(ready, all),
                    timeout_s,
                }
            });
        }
        ports
            .commands
            .wait_for(services::WAIT_SLICE, "wait for handshake")?;
    }
    ports.commands.drain();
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
    responder: &mut Responder,
    pacing: &Pacing,
    stop: &AtomicBool,
    refused_handshakes: u64,
    replay: Option<&Timing>,
) -> (LoopReport, Result<(), PlantLoopError>) {
    let mut report = LoopReport {
        cycles_run: 0,
        interrupted: false,
        deadline_misses: 0,
        joint_misses: [0; JOINTS],
        rejected_commands: 0,
        refused_commands: 0,
        refused_handshakes,
        late_commands: 0,
        clamped_commands: 0,
        skipped_samples: 0,
        slipped_periods: 0,
        spurious_wakeups: 0,
        wall_s: 0.0,
        round_trip: new_histogram(),
        last_round_trip_ns: 0,
        wake_lateness: new_histogram(),
        controller_compute: new_histogram(),
        events: Vec::with_capacity(MAX_EVENTS),
        events_dropped: 0,
        loop_allocations: 0,
        iceoryx2_loans: 0,
        cycle0_ns: 0,
        first_exchange_ns: 0,
    };
    let connected = ports.connect_all().map_err(PlantLoopError::from);
    let wall_start = monotonic_ns();
    let allocations_before = allocations();
    let loans_before = ports.loans.get();
    let outcome = connected.and_then(|_| {
        let mut cycles = Cycles::new(session, ports, responder, pacing, stop, &mut report);
        cycles.replay = replay;
        cycles.run()
    });
    session.timing_mut().finish(report.cycles_run);
    report.wall_s = (monotonic_ns() - wall_start) as f64 * 1e-9;
    report.loop_allocations = allocations() - allocations_before;
    report.iceoryx2_loans = ports.loans.get() - loans_before;
    let flags = if report.interrupted || outcome.is_err() || !session.is_done() {
        SAMPLE_INTERRUPTED
    } else {
        SAMPLE_FINAL
    };
    let last = ports.publish(
        wire(
            &session.sample(),
            session.reference_in_force(),
            monotonic_ns(),
            flags,
            &report,
        ),
        true,
    );
    (report, outcome.and(last.map_err(PlantLoopError::from)))
}

/// The sample as it goes on the wire, with the run's misses so far, the previous cycle's
/// round trip, and the external reference in force if there is one.
#[inline]
fn wire(
    s: &Sample,
    reference: Option<Desired>,
    published_ns: u64,
    flags: u32,
    report: &LoopReport,
) -> PlantSample {
    let (flags, desired) = match reference {
        Some(d) => (flags | SAMPLE_REFERENCE, d),
        None => (flags, Desired::default()),
    };
    PlantSample {
        cycle: s.cycle,
        t_s: s.t_s,
        q_rad: s.q_rad,
        qd_rad_s: s.qd_rad_s,
        ia_a: s.ia_a,
        published_ns,
        flags,
        joints: JOINTS as u32,
        deadline_misses: report.deadline_misses,
        round_trip_ns: report.last_round_trip_ns,
        q_desired_rad: desired.q_rad,
        qd_desired_rad_s: desired.qd_rad_s,
    }
}

/// The watchdog's settings.
#[derive(Debug, Clone, Copy)]
struct WatchdogSettings {
    periods: u32,
    action: SafeAction,
    /// Samples flagged `SAMPLE_RECOVERING` after the last tripped watchdog clears.
    recovery_cycles: u64,
}

/// The cycles of one run: the protocol's state between cycles.
struct Cycles<'a> {
    session: &'a mut PlantSession,
    ports: &'a PlantPorts,
    responder: &'a mut Responder,
    pacing: &'a Pacing,
    stop: &'a AtomicBool,
    report: &'a mut LoopReport,
    watchdog: WatchdogSettings,
    realtime: bool,
    /// Spinning readers poll; only blocking ones need the notification's system call.
    notify: bool,
    u_max: f64,
    /// CLOCK_MONOTONIC of cycle 0's period start, moved on by plant stalls (ns).
    start_ns: u64,
    /// A lockstep replay: the recorded timing it imposes, cycle by cycle.
    replay: Option<&'a Timing>,
    /// A replay: the restarted controllers each joint has rejoined with so far.
    rejoins: [u32; JOINTS],
    /// The first cycle after the last watchdog clearance's recovery window.
    recovering_until: u64,
}

/// One cycle's state: the sample it answers and what has come for it.
struct Cycle {
    k: u64,
    sample: Sample,
    wire: PlantSample,
    command: AppliedCommand,
    /// Joints whose command k has been accepted (bit j).
    got: u32,
    /// Joints whose command k the cycle waits for: all, or in a replay those that computed it.
    expect: u32,
    /// A replay: joints whose command k comes but is held, as it came late in the recording.
    held: u32,
    /// A replay: joints that must be bound to a restarted controller before the cycle ends.
    rebind: u32,
    published_ns: u64,
    last_received_ns: u64,
    /// Wake-ups this cycle that brought nothing.
    spurious: u32,
}

const ALL: u32 = (1 << JOINTS) - 1;

/// Periods from the end of the first exchange to cycle 1's start, so that it is not already
/// late; also the lead of the schedule before cycle 0.
const START_LEAD_PERIODS: u64 = 2;

impl<'a> Cycles<'a> {
    fn new(
        session: &'a mut PlantSession,
        ports: &'a PlantPorts,
        responder: &'a mut Responder,
        pacing: &'a Pacing,
        stop: &'a AtomicBool,
        report: &'a mut LoopReport,
    ) -> Self {
        let watchdog = WatchdogSettings {
            periods: session.watchdog_periods,
            action: session.safe_action,
            recovery_cycles: session.recovery_cycles,
        };
        let u_max = session.nominal.max_voltage_v;
        let start_ns = monotonic_ns() + START_LEAD_PERIODS * pacing.period_ns;
        report.cycle0_ns = start_ns;
        Self {
            session,
            ports,
            responder,
            pacing,
            stop,
            report,
            watchdog,
            realtime: pacing.mode == Mode::Realtime,
            notify: pacing.handoff.samples_notified(),
            u_max,
            start_ns,
            replay: None,
            rejoins: [0; JOINTS],
            recovering_until: 0,
        }
    }

    /// `SAMPLE_RECOVERING` while a watchdog is tripped and for `recovery_cycles` samples
    /// after the last one cleared, else 0. Derived from the watchdog alone, which a replay
    /// re-derives, so a replay flags the same samples.
    #[inline]
    fn recovery_flag(&self, k: u64) -> u32 {
        let tripped = self.responder.joints.iter().any(|l| l.tripped);
        if tripped || k < self.recovering_until {
            SAMPLE_RECOVERING
        } else {
            0
        }
    }

    /// Cycle `k`'s timing while it is open to changes (`TimingLog`).
    #[inline]
    fn timing(&mut self, k: u64) -> Option<&mut CycleTiming> {
        self.session.timing_mut().at(k)
    }

    fn run(&mut self) -> Result<(), PlantLoopError> {
        while !self.session.is_done() {
            if self.stop.load(Ordering::Relaxed) {
                self.report.interrupted = true;
                break;
            }
            let k = self.session.cycle();
            self.session.timing_mut().begin(k);
            let mut period_start = self.start_ns + k * self.pacing.period_ns;
            if self.realtime {
                period_start = self.start_period(k, period_start);
            }
            // After the wait: a point for cycle k that came while the plant waited applies.
            self.take_reference(k)?;
            let sample = self.session.measure();
            let planned = self.replay.map(|r| r.at(k));
            let first_exchange = self.realtime && k == 0;
            let deadline = if first_exchange {
                monotonic_ns() + services::FIRST_EXCHANGE_TIMEOUT.as_nanos() as u64
            } else {
                period_start + self.pacing.deadline_ns
            };
            let plant_late = match planned {
                Some(p) => p.plant_late(),
                None => self.realtime && monotonic_ns() >= deadline,
            };
            if plant_late {
                self.catch_up(&sample)?;
                continue;
            }
            let (expect, held) = planned.map_or((ALL, 0), |p| (p.computed_mask(), p.held_mask()));
            let skips = (0..JOINTS)
                .filter(|j| expect & (1 << j) == 0)
                .fold(0, |f, j| f | sample_skip(j));
            let published_ns = monotonic_ns();
            let flags = skips | self.recovery_flag(k);
            let reference = self.session.reference_in_force();
            let wire = wire(&sample, reference, published_ns, flags, self.report);
            // The first sample is always notified: controllers wait for it blocking.
            self.ports.publish(wire, self.notify || k == 0)?;
            let mut command = self.session.last_command();
            command.held = [false; JOINTS];
            let mut cycle = Cycle {
                k,
                sample,
                wire,
                command,
                got: 0,
                expect,
                held,
                rebind: 0,
                published_ns,
                last_received_ns: published_ns,
                spurious: 0,
            };
            if let Some(p) = planned {
                // The recording's restarted controller rejoined here: the replay's must be
                // bound (the supervisor restarts it) before the cycle can end.
                for j in (0..JOINTS).filter(|&j| p.rejoined(j)) {
                    self.rejoins[j] += 1;
                    if self.responder.joints[j].bindings < 1 + self.rejoins[j] {
                        // The predecessor, if the supervisor has not killed it yet, must not
                        // answer for its successor: only a new binding counts now.
                        self.responder.joints[j].publisher = None;
                        cycle.rebind |= 1 << j;
                    }
                }
            }
            if !self.collect(&mut cycle, deadline)? {
                self.report.interrupted = true;
                break;
            }
            if held != 0 {
                // The recording held these joints: their commands came after the deadline.
                self.mark_misses(&mut cycle.command, ALL & !held, true, &cycle.sample);
            }
            if let Some(t) = self.timing(k) {
                t.set_held(&cycle.command.held);
            }
            self.report.last_round_trip_ns = if cycle.got == ALL {
                let rtt = cycle.last_received_ns - cycle.published_ns;
                if !first_exchange {
                    self.report.round_trip.saturating_record(rtt);
                }
                rtt
            } else {
                0
            };
            if first_exchange {
                // The schedule starts now: cycle 1 a lead ahead, as cycle 0 was.
                let now = monotonic_ns();
                self.report.first_exchange_ns = now - cycle.published_ns;
                self.start_ns = now + (START_LEAD_PERIODS - 1) * self.pacing.period_ns;
                self.report.cycle0_ns = self.start_ns;
            }
            self.session.advance(&cycle.command)?;
            self.report.cycles_run += 1;
        }
        Ok(())
    }

    /// Cycle k begins: the reference points received since the last cycle are judged, and
    /// those of a cycle up to k apply. At most [`services::REFERENCE_BUFFER`] are taken, so a
    /// flood cannot hold the cycle up.
    #[inline]
    fn take_reference(&mut self, k: u64) -> Result<(), PlantLoopError> {
        let Some(reference) = self.session.external_reference() else {
            return Ok(());
        };
        if let Some(sub) = &self.ports.reference {
            for _ in 0..services::REFERENCE_BUFFER {
                match sub.receive() {
                    Ok(Some(p)) => reference.offer(p.payload(), k),
                    Ok(None) => break,
                    Err(e) => return Err(TransportError::new("receive reference", e).into()),
                }
            }
        }
        reference.apply(k);
        Ok(())
    }

    /// Waits for period k's start; returns it. A plant that stood still for at least
    /// `watchdog_periods` periods (stopped, or its core taken away) slips its schedule
    /// instead of integrating those periods open loop: the simulated arm stood still with
    /// its simulator, and no controller was at fault.
    fn start_period(&mut self, k: u64, period_start: u64) -> u64 {
        let period = self.pacing.period_ns;
        let now = monotonic_ns();
        let slip = periods_to_slip(now, period_start, period, self.watchdog.periods);
        let period_start = if slip > 0 {
            self.start_ns += slip * period;
            self.report.slipped_periods += slip;
            let sample = self.session.sample();
            self.record(PlantEventKind::PlantStalled, None, &sample, now, 0, slip);
            self.start_ns + k * period
        } else {
            period_start
        };
        wait_until(period_start, self.pacing);
        self.report
            .wake_lateness
            .saturating_record(monotonic_ns().saturating_sub(period_start));
        period_start
    }

    /// Woken after this period's deadline (the host stalled us briefly): no command can make
    /// it, so the period runs on held commands. The sample still goes out, flagged late and
    /// not notified, so that a monitor or a recorder sees every state, while the controllers,
    /// which are not woken for it and do not answer it, cost the catch-up nothing.
    fn catch_up(&mut self, sample: &Sample) -> Result<(), PlantLoopError> {
        self.ports.publish(
            wire(
                sample,
                self.session.reference_in_force(),
                monotonic_ns(),
                SAMPLE_LATE,
                self.report,
            ),
            false,
        )?;
        let mut command = self.session.last_command();
        command.held = [false; JOINTS];
        // The plant was late, not the controllers: counted as a miss, held, but no
        // controller's watchdog moves for it.
        self.mark_misses(&mut command, 0, false, sample);
        self.report.skipped_samples += 1;
        if let Some(t) = self.timing(sample.cycle) {
            t.set_plant_late();
            t.set_held(&command.held);
        }
        self.session.advance(&command)?;
        self.report.cycles_run += 1;
        Ok(())
    }

    /// Collects cycle k's commands until every joint has answered or (real time) the
    /// deadline passes; false on a stop request in lockstep.
    fn collect(&mut self, cycle: &mut Cycle, deadline: u64) -> Result<bool, PlantLoopError> {
        let wait_start = monotonic_ns();
        let mut notified = false;
        loop {
            let took = self.drain(cycle)?;
            if notified && took == 0 {
                cycle.spurious += 1;
                self.report.spurious_wakeups += 1;
            }
            notified = false;
            if cycle.got & cycle.expect == cycle.expect && cycle.rebind == 0 {
                return Ok(true);
            }
            let now = monotonic_ns();
            if self.realtime && now >= deadline {
                let got = cycle.got;
                self.mark_misses(&mut cycle.command, got, true, &cycle.sample);
                return Ok(true);
            }
            if !self.realtime {
                if self.stop.load(Ordering::Relaxed) {
                    return Ok(false);
                }
                if now - cycle.published_ns > self.pacing.command_timeout.as_nanos() as u64 {
                    return Err(PlantLoopError::CommandTimeout {
                        missing: missing_joints(
                            cycle.got & !cycle.rebind,
                            cycle.expect | cycle.rebind,
                        ),
                        cycle: cycle.k,
                        timeout_s: self.pacing.command_timeout.as_secs_f64(),
                    });
                }
            }
            let wake_by = if self.realtime {
                deadline.min(now + services::WAIT_SLICE.as_nanos() as u64)
            } else {
                now + services::WAIT_SLICE.as_nanos() as u64
            };
            match (self.pacing.handoff, self.pacing.wait) {
                (Handoff::Spun, _) => std::hint::spin_loop(),
                (_, WaitStrategy::Hybrid) if now - wait_start < self.pacing.spin_budget_ns => {
                    std::hint::spin_loop()
                }
                // A plant that paces by spin (or runs lockstep on a shared core) shares its
                // core with its controllers: it never lets the core idle while a command is
                // missing either, but yields it to whichever controller is runnable. Blocking
                // here would idle the vCPU, and a host that takes idle vCPUs away then wakes
                // the plant late at the deadline, costing every joint the next period (F3
                // under CPU steal). No controller notifies it, so it does not read its
                // listener: iceoryx2 sends a listener one datagram until it reads, so what
                // others notify meanwhile (a handshake, a flood) piles up nowhere.
                // At SCHED_FIFO a yield lets only FIFO tasks run, and a FIFO task that never
                // sleeps is throttled by the kernel: past half the deadline with a command
                // missing (its controller stalled, late or gone), the plant looks in steps
                // that leave the core to its controllers (`BLOCKING_SLEEP_NS`).
                (Handoff::Clocked, _) if now - cycle.published_ns > self.pacing.deadline_ns / 2 => {
                    let step = (self.pacing.deadline_ns / FLOOD_STEPS_PER_DEADLINE).max(1);
                    shared_types::os::yield_then_sleep(now, step, wake_by);
                }
                (Handoff::SamplesNotified | Handoff::Yielded | Handoff::Clocked, _) => {
                    std::thread::yield_now()
                }
                _ if cycle.spurious > SPURIOUS_LIMIT => {
                    let step = if self.realtime {
                        (self.pacing.deadline_ns / FLOOD_STEPS_PER_DEADLINE).max(1)
                    } else {
                        FLOOD_STEP_LOCKSTEP_NS
                    };
                    sleep_until_ns(wake_by.min(now + step));
                    self.ports.commands.drain();
                }
                _ => {
                    notified = self
                        .ports
                        .commands
                        .wait_until(wake_by, "wait for command")?
                        == Woken::Ready;
                }
            }
        }
    }

    /// Takes what has arrived, at most [`DRAIN_LIMIT`] messages; returns how many.
    fn drain(&mut self, cycle: &mut Cycle) -> Result<usize, PlantLoopError> {
        let mut took = 0;
        while took < DRAIN_LIMIT {
            let Some(msg) = self
                .ports
                .subscriber
                .receive()
                .map_err(|e| TransportError::new("receive command", e))?
            else {
                break;
            };
            took += 1;
            let from = msg.header().publisher_id();
            match accept(&msg, cycle.k, self.u_max) {
                Verdict::Accept { joint, .. }
                    if cycle.held & (1 << joint) != 0 && self.responder.bound(joint, from) =>
                {
                    // A replay: computed as in the recording, and late as there.
                    cycle.got |= 1 << joint;
                    if let Some(t) = self.timing(cycle.k) {
                        t.set_computed(joint);
                    }
                    self.report.late_commands += 1;
                }
                Verdict::Accept {
                    joint,
                    voltage,
                    clamped,
                } if self.responder.bound(joint, from) => {
                    self.apply(cycle, &msg, joint, voltage, clamped)
                }
                Verdict::Accept { .. } => self.report.refused_commands += 1,
                Verdict::Late => {
                    let joint = msg.joint as usize;
                    if self.responder.bound(joint, from) {
                        if let Some(t) = self.timing(msg.cycle) {
                            t.set_computed(joint);
                        }
                    }
                    self.report.late_commands += 1
                }
                Verdict::Handshake { rejoin } => self.handshake(cycle, &msg, from, rejoin)?,
                Verdict::Reject => self.report.rejected_commands += 1,
            }
        }
        Ok(took)
    }

    /// Applies joint `joint`'s command for this cycle.
    fn apply(
        &mut self,
        cycle: &mut Cycle,
        msg: &JointCommand,
        joint: usize,
        voltage: f64,
        clamped: bool,
    ) {
        cycle.got |= 1 << joint;
        if let Some(t) = self.timing(cycle.k) {
            t.set_computed(joint);
        }
        let now = monotonic_ns();
        let link = self.responder.joints[joint];
        if link.pid != msg.pid {
            let kind = PlantEventKind::ControllerChanged;
            self.record(kind, Some(joint), &cycle.sample, now, msg.pid, 0);
        }
        if link.tripped {
            let kind = PlantEventKind::WatchdogCleared;
            self.record(kind, Some(joint), &cycle.sample, now, msg.pid, 0);
            let until = cycle.k + 1 + self.watchdog.recovery_cycles;
            self.recovering_until = self.recovering_until.max(until);
        }
        self.responder.joints[joint] = JointLink {
            pid: msg.pid,
            silent: 0,
            tripped: false,
            accepted_any: true,
            accepted_cycle: cycle.k,
            ..link
        };
        let c = &mut cycle.command;
        c.voltage_v[joint] = voltage;
        c.f_hat_v[joint] = msg.f_hat_v;
        c.saturated[joint] = msg.saturated != 0;
        c.adaptive_parameters[joint] = msg.adaptive_parameters;
        self.report.clamped_commands += clamped as u64;
        self.report
            .controller_compute
            .saturating_record(msg.compute_ns);
        cycle.last_received_ns = monotonic_ns();
    }

    /// A Ready or Rejoin during the cycles. A restarted controller's Rejoin (or a Ready from a
    /// controller whose first sample went out before it subscribed) is answered once per
    /// publisher: the joint's record, and this cycle's sample again, which it would otherwise
    /// wait for forever in lockstep. Refused handshakes are only counted.
    fn handshake(
        &mut self,
        cycle: &mut Cycle,
        msg: &JointCommand,
        from: UniquePublisherId,
        rejoin: bool,
    ) -> Result<(), PlantLoopError> {
        let j = match self.responder.bind(self.ports, from, msg) {
            Bind::New(j) => {
                if rejoin {
                    cycle.rebind &= !(1 << j);
                    if let Some(t) = self.timing(cycle.k) {
                        t.set_rejoined(j);
                    }
                }
                j
            }
            Bind::Known => return Ok(()),
            Bind::Refused => {
                self.report.refused_handshakes += 1;
                return Ok(());
            }
        };
        if rejoin {
            let last = self.session.last_command();
            self.ports.send_resume(JointResume {
                cycle: self.responder.joints[j].accepted_cycle,
                joint: msg.joint,
                valid: self.responder.joints[j].accepted_any as u32,
                voltage_v: last.voltage_v[j],
                f_hat_v: last.f_hat_v[j],
                adaptive_parameters: last.adaptive_parameters[j],
            })?;
        }
        // Controllers that answered this sample already ignore the repeat.
        self.ports.publish(cycle.wire, true)?;
        if rejoin {
            let kind = PlantEventKind::ResumeSent;
            self.record(kind, Some(j), &cycle.sample, monotonic_ns(), msg.pid, 0);
        }
        Ok(())
    }

    /// Counts a deadline miss for every joint not in `got`: the command is held (or zeroed
    /// once the watchdog has tripped and the safe action says so). `controllers_late` is false
    /// when the plant itself was late, which says nothing about the controllers.
    #[inline]
    fn mark_misses(
        &mut self,
        command: &mut AppliedCommand,
        got: u32,
        controllers_late: bool,
        s: &Sample,
    ) {
        self.report.deadline_misses += 1;
        let now = monotonic_ns();
        for j in 0..JOINTS {
            let missed = got & (1 << j) == 0;
            self.report.joint_misses[j] += missed as u64;
            command.held[j] = missed;
            if !(missed && controllers_late) {
                continue;
            }
            let link = &mut self.responder.joints[j];
            link.silent += 1;
            if link.silent >= self.watchdog.periods && !link.tripped {
                link.tripped = true;
                let pid = link.pid;
                self.record(PlantEventKind::WatchdogTripped, Some(j), s, now, pid, 0);
            }
            if self.responder.joints[j].tripped && self.watchdog.action == SafeAction::Zero {
                command.voltage_v[j] = 0.0;
                command.f_hat_v[j] = 0.0;
                command.saturated[j] = false;
            }
        }
    }

    /// Appends an event without ever growing the preallocated list.
    #[inline]
    fn record(
        &mut self,
        kind: PlantEventKind,
        joint: Option<usize>,
        s: &Sample,
        wall_ns: u64,
        pid: u32,
        periods: u64,
    ) {
        let events = &mut self.report.events;
        if events.len() < events.capacity() {
            events.push(PlantEvent {
                kind,
                joint: joint.map_or(0, |j| j + 1),
                cycle: s.cycle,
                t_s: s.t_s,
                wall_ns,
                pid,
                periods,
            });
        } else {
            self.report.events_dropped += 1;
        }
    }
}

/// The plant's schedule rule: a loop `slip_after` periods or more behind its schedule stood
/// still (SIGSTOP, its vCPU taken away), and moves its schedule on by the periods it lost
/// instead of running them late. The periods to slip at `now` (0: none).
pub fn periods_to_slip(now: u64, period_start: u64, period: u64, slip_after: u32) -> u64 {
    let behind = now.saturating_sub(period_start) / period;
    if behind >= u64::from(slip_after) {
        behind + 1
    } else {
        0
    }
}

/// What the bare timer loop measured.
#[derive(Debug)]
pub struct TimerCount {
    /// Periods whose wake-up came at or after the deadline.
    pub misses: u64,
    /// Periods the schedule slipped by, which are not misses (see [`periods_to_slip`]).
    pub slipped_periods: u64,
    /// Wake-up lateness of each period (ns).
    pub lateness: Histogram<u64>,
}

/// The machine's own misses: the plant's pacing and schedule with no work and no IPC. Each
/// period waits for its absolute start as the plant does, and the schedule slips after
/// `slip_after` lost periods as the plant's does, so a long stall counts here as it does in a
/// session; a period whose wake-up comes after its deadline is a miss.
pub fn timer_baseline(
    pacing: &Pacing,
    cycles: u64,
    slip_after: u32,
    stop: &AtomicBool,
) -> TimerCount {
    let mut count = TimerCount {
        misses: 0,
        slipped_periods: 0,
        lateness: new_histogram(),
    };
    let period = pacing.period_ns;
    let mut start_ns = monotonic_ns() + 2 * period;
    for k in 0..cycles {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        let mut period_start = start_ns + k * period;
        let slip = periods_to_slip(monotonic_ns(), period_start, period, slip_after);
        if slip > 0 {
            start_ns += slip * period;
            count.slipped_periods += slip;
            period_start = start_ns + k * period;
        }
        wait_until(period_start, pacing);
        let now = monotonic_ns();
        count
            .lateness
            .saturating_record(now.saturating_sub(period_start));
        count.misses += (now >= period_start + pacing.deadline_ns) as u64;
    }
    count
}

/// Sleeps, spins, or both, until the absolute time `t_ns`.
#[inline]
pub fn wait_until(t_ns: u64, pacing: &Pacing) {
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
    // Non-finite adaptive parameters would be stored, and resumed by a restarted controller.
    let finite = msg.voltage_v.is_finite()
        && msg.f_hat_v.is_finite()
        && msg.adaptive_parameters.iter().all(|p| p.is_finite());
    if msg.joint as usize >= JOINTS || !finite {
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

    /// The plant and the timer baseline slip by one rule: not for fewer than `slip_after`
    /// lost periods, and past the period they are in once they are that far behind.
    #[test]
    fn a_schedule_slips_only_after_the_watchdogs_periods() {
        let (start, period) = (1_000_000, 100_000);
        assert_eq!(periods_to_slip(start - 5, start, period, 10), 0, "early");
        assert_eq!(
            periods_to_slip(start + 9 * period + 99_999, start, period, 10),
            0
        );
        assert_eq!(periods_to_slip(start + 10 * period, start, period, 10), 11);
        assert_eq!(
            periods_to_slip(start + 25 * period + 1, start, period, 10),
            26
        );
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
        // A valid voltage with a NaN adaptive parameter: stored, it would be resumed.
        let mut bad_p = cmd(5, 1, 1.0);
        bad_p.adaptive_parameters[4] = f64::NAN;
        assert_eq!(accept(&bad_p, 5, 40.0), Verdict::Reject);
        bad_p.adaptive_parameters[4] = f64::INFINITY;
        assert_eq!(accept(&bad_p, 5, 40.0), Verdict::Reject);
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
