//! A controller process's loop over iceoryx2: wait for the plant's sample, compute the hosted
//! joints' commands, publish them and notify. Lockstep and real time share it; in real time a
//! controller that fell behind answers only the newest sample, since older ones are past their
//! deadline already.

use crate::{JointController, JointSample};
use hdrhistogram::Histogram;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use shared_types::alloc_count::allocations;
use shared_types::config::{Mode, WaitStrategy};
use shared_types::latency::new_histogram;
use shared_types::messages::{
    CommandKind, JointCommand, JointResume, PlantSample, SAMPLE_FINAL, SAMPLE_INTERRUPTED,
};
use shared_types::os::monotonic_ns;
use shared_types::services::{self, Role, ServiceNames, TransportError};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// Longest a blocking wait lasts before the loop re-checks for a stop request.
const POLL_SLICE: Duration = Duration::from_millis(50);
/// How often an unanswered Ready is sent again while waiting for the first sample.
const READY_REPEAT: Duration = Duration::from_millis(100);

/// The controller's ports; it opens the services the plant created.
pub struct ControllerPorts {
    publisher: Publisher<ipc::Service, JointCommand, ()>,
    subscriber: Subscriber<ipc::Service, PlantSample, ()>,
    notifier: Notifier<ipc::Service>,
    listener: Listener<ipc::Service>,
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
            subscriber: services::subscriber(&state)?,
            listener: services::listener(&state_event)?,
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

    fn wait_for_sample(&self, timeout: Duration) -> Result<(), TransportError> {
        services::wait(&self.listener, timeout, "wait for sample")
    }

    fn receive(&self) -> Result<Option<PlantSample>, TransportError> {
        self.subscriber
            .receive()
            .map(|s| s.map(|s| *s))
            .map_err(|e| TransportError::new("receive sample", e))
    }
}

/// How the session ended for this controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Ending {
    /// The plant sent the final sample.
    Finished,
    /// The plant said the session was interrupted.
    Interrupted,
    /// This process was asked to stop.
    Stopped,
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
}

/// Options of the loop.
#[derive(Debug, Clone)]
pub struct LoopOptions {
    /// Lockstep or real time.
    pub mode: Mode,
    /// How to wait for samples.
    pub wait: WaitStrategy,
    /// Hybrid spin budget (ns).
    pub spin_budget_ns: u64,
    /// Control period (ns): when the next real-time sample is due.
    pub period_ns: u64,
    /// A restarted controller: resume from the plant's record of the last accepted command.
    pub resume: bool,
    /// Fault injection, in order of time: at each simulated time (s), stay silent for that
    /// wall time.
    pub stalls: Vec<(f64, Duration)>,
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
        ports.wait_for_sample(READY_REPEAT)?;
        while let Some(r) = ports
            .resume
            .receive()
            .map_err(|e| TransportError::new("receive resume", e))?
        {
            if let Some(pos) = to_resume.iter().position(|j| *j == r.joint as usize) {
                to_resume.swap_remove(pos);
                if let Some(c) = controllers.iter_mut().find(|c| c.joint == r.joint as usize) {
                    if r.valid != 0 {
                        c.restore_adaptive_parameters(&r.adaptive_parameters);
                        report.resumed_joints.push(c.joint + 1);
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
    let mut stall: &[(f64, Duration)] = &opts.stalls;
    // A restarted controller joins mid-run: the stalls before its first sample were its
    // predecessor's, and replaying them would stall the session again.
    if let Some(f) = &first {
        stall = &stall[stall.partition_point(|(at_s, _)| *at_s < f.t_s)..];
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
    let result = serve(
        controllers,
        ports,
        opts,
        stop,
        &mut report,
        first,
        &mut stall,
        pid,
    );
    report.loop_allocations = allocations() - allocations_before;
    report.iceoryx2_loans = ports.loans.get() - loans_before;
    result.map(|ending| {
        report.ending = ending;
        report
    })
}

/// The loop after the handshake: answer samples until the session ends; returns how it ended.
#[allow(clippy::too_many_arguments)]
fn serve(
    controllers: &mut [JointController],
    ports: &ControllerPorts,
    opts: &LoopOptions,
    stop: &AtomicBool,
    report: &mut ControllerReport,
    first: Option<PlantSample>,
    stall: &mut &[(f64, Duration)],
    pid: u32,
) -> Result<Ending, TransportError> {
    let notify = opts.wait != WaitStrategy::Spin;
    let mut pending = first;
    let mut last_published_ns = 0u64;
    loop {
        if stop.load(Ordering::Relaxed) {
            return Ok(Ending::Stopped);
        }
        // Take what has arrived; in real time only the newest matters.
        while let Some(s) = ports.receive()? {
            if pending.is_some() && opts.mode == Mode::Realtime {
                report.skipped_samples += 1;
            } else if let Some(p) = pending {
                if let Some(end) = answer(controllers, ports, &p, report, pid, notify, stall)? {
                    return Ok(end);
                }
            }
            pending = Some(s);
        }
        if let Some(p) = pending.take() {
            if let Some(end) = answer(controllers, ports, &p, report, pid, notify, stall)? {
                return Ok(end);
            }
            last_published_ns = p.published_ns;
            continue;
        }
        match opts.wait {
            WaitStrategy::Event => ports.wait_for_sample(POLL_SLICE)?,
            WaitStrategy::Spin => std::hint::spin_loop(),
            WaitStrategy::Hybrid => {
                let now = monotonic_ns();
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
                    ports.wait_for_sample(Duration::from_nanos(spin_from - now))?;
                    continue;
                }
                let mut seen = false;
                while monotonic_ns() < until {
                    if ports.subscriber.has_samples().unwrap_or(true) {
                        seen = true;
                        break;
                    }
                    std::hint::spin_loop();
                }
                if !seen {
                    ports.wait_for_sample(POLL_SLICE)?;
                }
            }
        }
    }
}

/// Computes and publishes the commands for one sample; `Some` when the sample ends the session.
#[inline]
fn answer(
    controllers: &mut [JointController],
    ports: &ControllerPorts,
    s: &PlantSample,
    report: &mut ControllerReport,
    pid: u32,
    notify: bool,
    stall: &mut &[(f64, Duration)],
) -> Result<Option<Ending>, TransportError> {
    if s.flags & SAMPLE_INTERRUPTED != 0 {
        return Ok(Some(Ending::Interrupted));
    }
    if s.flags & SAMPLE_FINAL != 0 {
        return Ok(Some(Ending::Finished));
    }
    if report.last_cycle.is_some_and(|c| s.cycle <= c) {
        // The plant repeats a sample for a controller that joined late; answered already.
        report.repeated_samples += 1;
        return Ok(None);
    }
    report.last_cycle = Some(s.cycle);
    let stalls: &[(f64, Duration)] = stall;
    if let Some(((at_s, silence), later)) = stalls.split_first() {
        if s.t_s >= *at_s {
            // The injected fault: this controller goes silent, then answers as if nothing happened.
            std::thread::sleep(*silence);
            *stall = later;
            report.stalled = true;
            report.stalls += 1;
        }
    }
    for c in controllers.iter_mut() {
        let j = c.joint;
        let t0 = monotonic_ns();
        let out = c.update(&JointSample {
            t_s: s.t_s,
            q_rad: s.q_rad[j],
            qd_rad_s: s.qd_rad_s[j],
            ia_a: s.ia_a[j],
        });
        let compute_ns = monotonic_ns() - t0;
        report.compute.saturating_record(compute_ns);
        ports.send(JointCommand {
            cycle: s.cycle,
            joint: j as u32,
            kind: CommandKind::Voltage as u32,
            voltage_v: out.voltage_v,
            f_hat_v: out.f_hat_v,
            compute_ns,
            saturated: out.saturated as u32,
            pid,
            adaptive_parameters: c.adaptive_parameters(),
        })?;
        report.updates += 1;
    }
    if notify {
        ports.notify()?;
    }
    Ok(None)
}

/// What a controller process leaves in the run directory (`compute-joint*.json`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ControllerResult {
    /// Hosted joints, 1-based.
    pub joints: Vec<usize>,
    /// Process id.
    pub pid: u32,
    /// How it ended.
    pub ending: Ending,
    /// Commands published.
    pub updates: u64,
    /// Samples skipped in real time.
    pub skipped_samples: u64,
    /// Joints resumed from the plant's record (1-based).
    pub resumed_joints: Vec<usize>,
    /// Whether an injected stall happened.
    pub stalled: bool,
    /// Injected stalls that happened.
    #[serde(default)]
    pub stalls: u32,
    /// CPU time of the process, user plus system (s).
    #[serde(default)]
    pub cpu_s: f64,
    /// Heap allocations after the handshake.
    #[serde(default)]
    pub loop_allocations: u64,
    /// iceoryx2 loans after the handshake (one allocation each inside iceoryx2 0.10).
    #[serde(default)]
    pub iceoryx2_loans: u64,
    /// What the OS granted.
    pub grants: shared_types::os::Grants,
}
