//! A controller process's loop over iceoryx2: wait for the plant's sample, compute the hosted
//! joints' commands, publish them and notify. Lockstep and real time share it; in real time a
//! controller that fell behind answers only the newest sample, since older ones are past their
//! deadline already.

use crate::{JointController, JointSample};
use hdrhistogram::Histogram;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use shared_types::alloc_count::allocations;
use shared_types::config::{Handoff, Mode, WaitStrategy};
use shared_types::latency::new_histogram;
use shared_types::messages::{
    sample_skip, CommandKind, JointCommand, JointResume, PlantSample, SAMPLE_FINAL,
    SAMPLE_INTERRUPTED, SAMPLE_LATE, SAMPLE_RECOVERING,
};
use shared_types::os::{monotonic_ns, sleep_until_ns, Woken};
use shared_types::run_dir::Ending;
use shared_types::services::{self, EventWait, Role, ServiceNames, TransportError};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// How often an unanswered Ready is sent again while waiting for the first sample.
const READY_REPEAT: Duration = Duration::from_millis(100);

/// The controller's ports; it opens the services the plant created.
pub struct ControllerPorts {
    publisher: Publisher<ipc::Service, JointCommand, ()>,
    subscriber: Subscriber<ipc::Service, PlantSample, ()>,
    notifier: Notifier<ipc::Service>,
    samples: EventWait,
    resume: Subscriber<ipc::Service, JointResume, ()>,
    loans: Cell<u64>,
    _resume: services::ResumeService,
    _state: services::StateService,
    _command: services::CommandService,
    _state_event: services::EventService,
    _command_event: services::EventService,
    _node: Node<ipc::Service>,
}

impl ControllerPorts {
    /// Opens session `session`'s services, waiting up to `timeout` for the plant to create them.
    pub fn open(session: &str, node_name: &str, timeout: Duration) -> Result<Self, TransportError> {
        let names = ServiceNames::new(session);
        let node = services::create_node(node_name)?;
        let role = Role::Open(timeout);
        let state = services::state_service(&node, &names, role)?;
        let command = services::command_service(&node, &names, role)?;
        let state_event = services::event_service(&node, &names.state_event(), role)?;
        let command_event = services::event_service(&node, &names.command_event(), role)?;
        let resume = services::resume_service(&node, &names, role)?;
        Ok(Self {
            resume: services::subscriber(&resume)?,
            loans: Cell::new(0),
            _resume: resume,
            // Subscribe before saying Ready, so the plant's first sample finds us.
            subscriber: services::subscriber_with_buffer(&state, services::STATE_BUFFER)?,
            samples: EventWait::new(&state_event)?,
            publisher: services::publisher(&command)?,
            notifier: services::notifier(&command_event)?,
            _state: state,
            _command: command,
            _state_event: state_event,
            _command_event: command_event,
            _node: node,
        })
    }

    fn send(&self, msg: JointCommand) -> Result<(), TransportError> {
        self.loans.set(self.loans.get() + 1);
        let loan = self
            .publisher
            .loan_uninit()
            .map_err(|e| TransportError::new("loan command", e))?;
        loan.write_payload(msg)
            .send()
            .map(|_| ())
            .map_err(|e| TransportError::new("send command", e))
    }

    fn notify(&self) -> Result<(), TransportError> {
        self.notifier
            .notify()
            .map(|_| ())
            .map_err(|e| TransportError::new("notify command", e))
    }

    /// Blocks until a sample is notified or CLOCK_MONOTONIC reaches `deadline_ns`; true
    /// when notified.
    fn wait_for_sample(&self, deadline_ns: u64) -> Result<bool, TransportError> {
        Ok(self.samples.wait_until(deadline_ns, "wait for sample")? == Woken::Ready)
    }

    fn receive(&self) -> Result<Option<PlantSample>, TransportError> {
        self.subscriber
            .receive()
            .map(|s| s.map(|s| *s))
            .map_err(|e| TransportError::new("receive sample", e))
    }
}

/// What a controller measured.
#[derive(Debug, Clone)]
pub struct ControllerReport {
    /// How it ended.
    pub ending: Ending,
    /// Commands computed and published, per hosted joint.
    pub updates: u64,
    /// Samples skipped in real time because a newer one was already waiting.
    pub skipped_samples: u64,
    /// Compute time of each joint update (ns).
    pub compute: Histogram<u64>,
    /// Joints whose adaptive parameters were restored from the plant (1-based).
    pub resumed_joints: Vec<usize>,
    /// Whether the injected stall happened.
    pub stalled: bool,
    /// Injected stalls that happened.
    pub stalls: u32,
    /// The last cycle answered.
    pub last_cycle: Option<u64>,
    /// Heap allocations after the handshake (0 unless the counting allocator is installed).
    pub loop_allocations: u64,
    /// Commands loaned from iceoryx2 after the handshake (iceoryx2 0.10 allocates once per loan).
    pub iceoryx2_loans: u64,
    /// Repeated samples of cycles already answered, ignored.
    pub repeated_samples: u64,
    /// Outages after which the joints re-entered the trajectory.
    pub reentries: u64,
}

/// Options of the loop.
#[derive(Debug, Clone)]
pub struct LoopOptions {
    /// Lockstep or real time.
    pub mode: Mode,
    /// How to wait for samples.
    pub wait: WaitStrategy,
    /// Whether the plant is notified of commands, and whether a controller with no sample yet
    /// yields its core instead of blocking.
    pub handoff: Handoff,
    /// Hybrid spin budget (ns).
    pub spin_budget_ns: u64,
    /// Control period (ns): when the next real-time sample is due.
    pub period_ns: u64,
    /// A restarted controller: resume from the plant's record of the last accepted command.
    pub resume: bool,
    /// Fault injection, in order of time: at each simulated time (s), stay silent for that
    /// wall time.
    pub stalls: Vec<(f64, Duration)>,
    /// A gap of more than this many cycles between two answered samples (or since the
    /// plant's last accepted command, for a restarted controller) is an outage, after which
    /// the joints re-enter the trajectory (see [`crate::Reentry`]).
    pub outage_cycles: u64,
    /// How long a re-entry lasts (s).
    pub reentry_s: f64,
}

/// Runs the hosted joints' controllers until the plant ends the session or `stop` is set.
pub fn run(
    controllers: &mut [JointController],
    ports: &ControllerPorts,
    opts: &LoopOptions,
    stop: &AtomicBool,
) -> Result<ControllerReport, TransportError> {
    let mut report = ControllerReport {
        ending: Ending::Stopped,
        updates: 0,
        skipped_samples: 0,
        compute: new_histogram(),
        resumed_joints: Vec::new(),
        stalled: false,
        stalls: 0,
        last_cycle: None,
        repeated_samples: 0,
        reentries: 0,
        loop_allocations: 0,
        iceoryx2_loans: 0,
    };
    let pid = std::process::id();
    // With the pid, this tells the plant one process from another (pids can be reused).
    let started_ns = monotonic_ns();
    // Handshake: Ready (Rejoin when restarted) for every hosted joint, repeated until the first
    // sample shows up (and, for a restarted controller, until the plant has said where each
    // joint stood).
    let mut first: Option<PlantSample> = None;
    let mut resumed_after: Option<u64> = None;
    let mut to_resume: Vec<usize> = if opts.resume {
        controllers.iter().map(|c| c.joint).collect()
    } else {
        Vec::new()
    };
    while first.is_none() || !to_resume.is_empty() {
        if stop.load(Ordering::Relaxed) {
            return Ok(report);
        }
        for c in controllers.iter() {
            ports.send(if opts.resume {
                JointCommand::rejoin(c.joint as u32, pid, started_ns)
            } else {
                JointCommand::ready(c.joint as u32, pid)
            })?;
        }
        ports.notify()?;
        ports.wait_for_sample(monotonic_ns() + READY_REPEAT.as_nanos() as u64)?;
        while let Some(r) = ports
            .resume
            .receive()
            .map_err(|e| TransportError::new("receive resume", e))?
        {
            if let Some(pos) = to_resume.iter().position(|j| *j == r.joint as usize) {
                to_resume.swap_remove(pos);
                if let Some(c) = controllers.iter_mut().find(|c| c.joint == r.joint as usize) {
                    if r.valid != 0 && c.restore_adaptive_parameters(&r.adaptive_parameters) {
                        report.resumed_joints.push(c.joint + 1);
                    }
                    if r.valid != 0 {
                        // The predecessor's last accepted command: the outage runs from there.
                        resumed_after =
                            Some(resumed_after.map_or(r.cycle, |c: u64| c.min(r.cycle)));
                    }
                }
            }
        }
        // Keep the newest sample; a resuming controller answers only after its resume. A
        // session that ends meanwhile ends this controller too.
        while let Some(s) = ports.receive()? {
            if s.flags & (SAMPLE_FINAL | SAMPLE_INTERRUPTED) != 0 {
                report.ending = if s.flags & SAMPLE_FINAL != 0 {
                    Ending::Finished
                } else {
                    Ending::Interrupted
                };
                return Ok(report);
            }
            first = Some(s);
        }
    }
    let mut stalls: &[(f64, Duration)] = &opts.stalls;
    // A restarted controller joins mid-run: the stalls before its first sample were its
    // predecessor's, and replaying them would stall the session again.
    if let Some(f) = &first {
        stalls = &stalls[stalls.partition_point(|(at_s, _)| *at_s < f.t_s)..];
    }
    // Connect to the plant's subscriber and listener now: iceoryx2 would otherwise do it on
    // the first send, opening shared memory inside the loop.
    ports
        .publisher
        .update_connections()
        .map_err(|e| TransportError::new("connect command publisher", e))?;
    ports
        .notifier
        .update_connections()
        .map_err(|e| TransportError::new("connect command notifier", e))?;
    let allocations_before = allocations();
    let loans_before = ports.loans.get();
    let mut server = Server {
        controllers,
        ports,
        opts,
        report: &mut report,
        stalls,
        pid,
        notify: opts.handoff.commands_notified(),
        answered: resumed_after,
    };
    let result = server.serve(stop, first);
    report.loop_allocations = allocations() - allocations_before;
    report.iceoryx2_loans = ports.loans.get() - loans_before;
    result.map(|ending| {
        report.ending = ending;
        report
    })
}

/// Wake-ups without a new sample tolerated before the controller stops listening and polls
/// on the clock: a notification flood then costs a bounded number of wake-ups per period.
const SPURIOUS_LIMIT: u32 = 16;
/// Polling step under a flood: this share of the period in real time, or fixed in lockstep.
const FLOOD_STEPS_PER_PERIOD: u64 = 16;
const FLOOD_STEP_LOCKSTEP_NS: u64 = 20_000;

/// The loop after the handshake: the controller's side of the protocol.
struct Server<'a> {
    controllers: &'a mut [JointController],
    ports: &'a ControllerPorts,
    opts: &'a LoopOptions,
    report: &'a mut ControllerReport,
    /// The injected stalls still to come, in order of time.
    stalls: &'a [(f64, Duration)],
    pid: u32,
    /// Whether the plant blocks for commands and must be notified of them.
    notify: bool,
    /// The last cycle answered, by this process or (restarted) by its predecessor.
    answered: Option<u64>,
}

/// When the plant's next sample is due, for a controller that sleeps until then
/// ([`Handoff::Clocked`]). The plant publishes cycle k at its epoch + k periods plus its own
/// lateness, so the earliest offset seen estimates the epoch, and one late publish does not
/// move the next wake-up; an offset a period or more later means the plant's schedule
/// slipped (after a stall), and it becomes the estimate.
#[derive(Debug, Default, Clone, Copy, PartialEq)]
struct SampleClock {
    /// The plant's estimated epoch: when cycle 0 was due (CLOCK_MONOTONIC ns).
    epoch_ns: Option<u64>,
    /// The last cycle observed.
    cycle: u64,
}

impl SampleClock {
    /// Takes sample `s` of a plant with period `period_ns`; one published past its deadline
    /// says nothing of the schedule.
    fn observe(&mut self, s: &PlantSample, period_ns: u64) {
        if s.flags & SAMPLE_LATE != 0 {
            return;
        }
        let offset = s
            .published_ns
            .saturating_sub(s.cycle.saturating_mul(period_ns));
        self.epoch_ns = match self.epoch_ns {
            Some(e) if offset >= e && offset < e + period_ns => Some(e),
            _ => Some(offset),
        };
        self.cycle = s.cycle;
    }

    /// When the sample after the last observed is due (ns); `None` before the first.
    fn next_due_ns(self, period_ns: u64) -> Option<u64> {
        self.epoch_ns
            .map(|e| e + (self.cycle + 1).saturating_mul(period_ns))
    }
}

impl Server<'_> {
    /// Answers samples until the session ends; returns how it ended.
    fn serve(
        &mut self,
        stop: &AtomicBool,
        first: Option<PlantSample>,
    ) -> Result<Ending, TransportError> {
        let mut pending = first;
        let mut last_published_ns = 0u64;
        let mut clock = SampleClock::default();
        // Wake-ups since the last sample that brought none.
        let mut spurious = 0u32;
        loop {
            if stop.load(Ordering::Relaxed) {
                return Ok(Ending::Stopped);
            }
            // Take what has arrived; in real time only the newest matters.
            while let Some(s) = self.ports.receive()? {
                if pending.is_some() && self.opts.mode == Mode::Realtime {
                    self.report.skipped_samples += 1;
                } else if let Some(p) = pending {
                    if let Some(end) = self.answer(&p)? {
                        return Ok(end);
                    }
                }
                pending = Some(s);
            }
            if let Some(p) = pending.take() {
                if let Some(end) = self.answer(&p)? {
                    return Ok(end);
                }
                last_published_ns = p.published_ns;
                clock.observe(&p, self.opts.period_ns);
                spurious = 0;
                continue;
            }
            if self.wait(last_published_ns, clock, spurious)? {
                spurious += 1;
            }
        }
    }

    /// Waits for the next sample as the strategy says; true when a notification came (the
    /// caller counts it as spurious if no sample follows). No wait is unbounded.
    fn wait(
        &self,
        last_published_ns: u64,
        clock: SampleClock,
        spurious: u32,
    ) -> Result<bool, TransportError> {
        let opts = self.opts;
        let now = monotonic_ns();
        if spurious > SPURIOUS_LIMIT && opts.wait != WaitStrategy::Spin {
            let step = if opts.mode == Mode::Realtime {
                (opts.period_ns / FLOOD_STEPS_PER_PERIOD).max(1)
            } else {
                FLOOD_STEP_LOCKSTEP_NS
            };
            sleep_until_ns(now + step);
            self.ports.samples.drain();
            return Ok(false);
        }
        if opts.handoff == Handoff::Clocked {
            // Nobody notifies: sleep until half the spin budget before the next sample is
            // due, then poll, yielding the core to the plant (both at SCHED_FIFO); for at
            // most a period, after which (the plant late, stalled or gone) look in steps
            // that leave the core to the plant (`BLOCKING_SLEEP_NS`), as a FIFO task that
            // never sleeps is throttled by the kernel.
            if let Some(due) = clock.next_due_ns(opts.period_ns) {
                let wake = due.saturating_sub(opts.spin_budget_ns / 2);
                if now < wake {
                    sleep_until_ns(wake);
                    return Ok(false);
                }
                if now < due + opts.period_ns {
                    std::thread::yield_now();
                    return Ok(false);
                }
            }
            let step = (opts.period_ns / FLOOD_STEPS_PER_PERIOD).max(1);
            shared_types::os::yield_then_sleep(now, step, u64::MAX);
            return Ok(false);
        }
        if opts.handoff == Handoff::Yielded {
            // Lockstep on a shared core: the plant, which does not notify, runs when this
            // process gives the core up.
            std::thread::yield_now();
            return Ok(false);
        }
        match opts.wait {
            WaitStrategy::Event => self
                .ports
                .wait_for_sample(now + services::WAIT_SLICE.as_nanos() as u64),
            WaitStrategy::Spin => {
                std::hint::spin_loop();
                Ok(false)
            }
            WaitStrategy::Hybrid => {
                // In real time the next sample is due one period after the last: block until
                // just before it, then spin through its arrival. In lockstep it follows the
                // commands at once, so spin right away.
                let (spin_from, until) = if opts.mode == Mode::Realtime && last_published_ns > 0 {
                    let next = last_published_ns + opts.period_ns;
                    (
                        next.saturating_sub(opts.spin_budget_ns),
                        next + opts.spin_budget_ns,
                    )
                } else {
                    (now, now + opts.spin_budget_ns)
                };
                if now < spin_from {
                    // A notification (the sample came early) ends this wait at once.
                    return self.ports.wait_for_sample(spin_from);
                }
                while monotonic_ns() < until {
                    if self.ports.subscriber.has_samples().unwrap_or(true) {
                        return Ok(false);
                    }
                    std::hint::spin_loop();
                }
                self.ports
                    .wait_for_sample(monotonic_ns() + services::WAIT_SLICE.as_nanos() as u64)
            }
        }
    }

    /// Computes and publishes the commands for one sample; `Some` when the sample ends the
    /// session.
    #[inline]
    fn answer(&mut self, s: &PlantSample) -> Result<Option<Ending>, TransportError> {
        if s.flags & SAMPLE_INTERRUPTED != 0 {
            return Ok(Some(Ending::Interrupted));
        }
        if s.flags & SAMPLE_FINAL != 0 {
            return Ok(Some(Ending::Finished));
        }
        if s.flags & SAMPLE_LATE != 0 {
            // Past its deadline already: the plant applies no command for it.
            self.report.skipped_samples += 1;
            return Ok(None);
        }
        if self
            .controllers
            .iter()
            .all(|c| s.flags & sample_skip(c.joint) != 0)
        {
            // A replay: the recorded run's controller never computed this sample.
            self.report.skipped_samples += 1;
            return Ok(None);
        }
        if self.report.last_cycle.is_some_and(|c| s.cycle <= c) {
            // The plant repeats a sample for a controller that joined late; answered already.
            self.report.repeated_samples += 1;
            return Ok(None);
        }
        self.report.last_cycle = Some(s.cycle);
        if let Some(((at_s, silence), later)) = self.stalls.split_first() {
            if s.t_s >= *at_s {
                // The injected fault: this controller goes silent, then answers the sample it
                // had, and then the newest, as a controller that froze would.
                std::thread::sleep(*silence);
                self.stalls = later;
                self.report.stalled = true;
                self.report.stalls += 1;
            }
        }
        let outage = self
            .answered
            .is_some_and(|c| s.cycle > c + self.opts.outage_cycles);
        self.answered = Some(s.cycle);
        for c in self.controllers.iter_mut() {
            let j = c.joint;
            let sample = JointSample {
                t_s: s.t_s,
                q_rad: s.q_rad[j],
                qd_rad_s: s.qd_rad_s[j],
                ia_a: s.ia_a[j],
                recovering: s.flags & SAMPLE_RECOVERING != 0,
                reference: s.reference().map(|d| (d.q_rad[j], d.qd_rad_s[j])),
            };
            if outage {
                c.begin_reentry(&sample, self.opts.reentry_s, true);
            }
            let t0 = monotonic_ns();
            let out = c.update(&sample);
            let compute_ns = monotonic_ns() - t0;
            self.report.compute.saturating_record(compute_ns);
            self.ports.send(JointCommand {
                cycle: s.cycle,
                joint: j as u32,
                kind: CommandKind::Voltage as u32,
                voltage_v: out.voltage_v,
                f_hat_v: out.f_hat_v,
                compute_ns,
                saturated: out.saturated as u32,
                pid: self.pid,
                adaptive_parameters: c.adaptive_parameters(),
            })?;
            self.report.updates += 1;
        }
        self.report.reentries += outage as u64;
        if self.notify {
            self.ports.notify()?;
        }
        Ok(None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(cycle: u64, published_ns: u64, flags: u32) -> PlantSample {
        PlantSample {
            cycle,
            published_ns,
            flags,
            ..PlantSample::default()
        }
    }

    #[test]
    fn the_sample_clock_keeps_the_earliest_epoch_and_follows_a_slip() {
        let period = 100_000;
        let mut clock = SampleClock::default();
        assert_eq!(clock.next_due_ns(period), None);
        // Cycle 10 published 3 us after its start at 1 ms + 10 periods.
        clock.observe(&sample(10, 1_000_000 + 10 * period + 3_000, 0), period);
        assert_eq!(clock.next_due_ns(period), Some(1_003_000 + 11 * period));
        // A publish 40 us late does not move the next one's due time; an earlier one does.
        clock.observe(&sample(11, 1_000_000 + 11 * period + 40_000, 0), period);
        assert_eq!(clock.next_due_ns(period), Some(1_003_000 + 12 * period));
        clock.observe(&sample(12, 1_000_000 + 12 * period + 1_000, 0), period);
        assert_eq!(clock.next_due_ns(period), Some(1_001_000 + 13 * period));
        // Published past its deadline: ignored.
        clock.observe(
            &sample(13, 1_000_000 + 13 * period + 95_000, SAMPLE_LATE),
            period,
        );
        assert_eq!(clock.next_due_ns(period), Some(1_001_000 + 13 * period));
        // The schedule slipped by 2.5 periods: the new offset is the estimate.
        clock.observe(&sample(14, 1_250_000 + 14 * period + 2_000, 0), period);
        assert_eq!(clock.next_due_ns(period), Some(1_252_000 + 15 * period));
    }
}
