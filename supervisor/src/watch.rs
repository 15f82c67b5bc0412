//! `supervisor watch`: a live view of a running session, on this host over iceoryx2 or from
//! another host over the link, and (`--json`) what it received.
//!
//! Locally it polls the session's services every millisecond (the state service buffers
//! 50 ms of samples), so it adds nothing to the plant's notifications. Over the link, each
//! frame's arrival is stamped in Zenoh's callback, against the frame's CLOCK_REALTIME stamp
//! of the plant's publish on host A.

use crate::cli::LinkSpec;
use crate::link::{open_peer_zenoh, LinkError};
use serde::Serialize;
use shared_types::config::LinkKind;
use shared_types::latency::{self, LatencySummary};
use shared_types::link::{self, LinkKeys};
use shared_types::messages::{
    CommandKind, JointCommand, PlantSample, SAMPLE_FINAL, SAMPLE_INTERRUPTED,
};
use shared_types::os::{monotonic_ns, realtime_ns};
use shared_types::services::{self, Role, ServiceNames, TransportError};
use shared_types::trajectory::DesiredTrajectory;
use shared_types::{SessionConfig, JOINTS};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::Arc;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// What `supervisor watch` was asked.
#[derive(Debug, Clone)]
pub struct WatchRequest {
    /// The session.
    pub session: String,
    /// The iceoryx2 domain it runs in (locally).
    pub domain: Option<String>,
    /// Watch over this link instead of iceoryx2.
    pub link: Option<LinkSpec>,
    /// Stop after this many seconds (default: when the session ends).
    pub seconds: Option<f64>,
    /// How long to wait for the session to appear (s).
    pub timeout_s: f64,
    /// Print the report as JSON at the end, and draw no view.
    pub json: bool,
}

/// What a watch received.
#[derive(Debug, Clone, Serialize)]
pub struct WatchReport {
    /// The session.
    pub session: String,
    /// `iceoryx2` or `zenoh`.
    pub source: String,
    /// Seconds watched, from the first sample.
    pub seconds: f64,
    /// Samples received.
    pub samples_received: u64,
    /// Samples between the first and the last received that never arrived.
    pub samples_lost: u64,
    /// The first and last cycle received.
    pub cycles: [u64; 2],
    /// Latency from the plant's publish to arrival here (ns).
    pub latency_ns: LatencySummary,
    /// The plant's own round trips, as the samples carried them (ns).
    pub round_trip_ns: LatencySummary,
    /// The plant's deadline misses so far, from the last sample.
    pub deadline_misses: u64,
    /// Commands received (voltages).
    pub commands_received: u64,
    /// `running` (the watch stopped first), `ended`, `interrupted`, or `gone` (no sample
    /// for [`GONE_AFTER`] and no end seen).
    pub session_state: String,
}

/// Why watching failed.
#[derive(Debug, thiserror::Error)]
pub enum WatchError {
    /// The request itself is invalid (exit 2).
    #[error("{0}")]
    BadInput(String),
    /// The session did not appear in time (exit 1).
    #[error("session {session} did not appear within {timeout_s} s{hint}")]
    NotFound {
        /// The session.
        session: String,
        /// How long was waited.
        timeout_s: f64,
        /// Where it was looked for.
        hint: String,
    },
    /// The link failed.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// iceoryx2 failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The terminal could not be drawn on.
    #[error("terminal: {0}")]
    Terminal(#[from] std::io::Error),
}

impl WatchError {
    /// The process exit code.
    pub fn exit_code(&self) -> u8 {
        match self {
            Self::BadInput(_) => 2,
            _ => 1,
        }
    }
}

/// A session that sends nothing for this long, without having said it ended, is gone.
pub const GONE_AFTER: Duration = Duration::from_secs(3);
/// Refreshes of the live view per second.
const REFRESH: Duration = Duration::from_millis(250);
/// The local poll step: far below the 50 ms the state service buffers.
const POLL: Duration = Duration::from_millis(1);

/// One message as it arrived.
enum Arrival {
    /// A sample, with its latency (ns).
    State(PlantSample, u64),
    /// A command.
    Command(JointCommand),
}

/// Where the messages come from.
enum Source {
    Local {
        state: iceoryx2::port::subscriber::Subscriber<
            iceoryx2::prelude::ipc::Service,
            PlantSample,
            (),
        >,
        commands: iceoryx2::port::subscriber::Subscriber<
            iceoryx2::prelude::ipc::Service,
            JointCommand,
            (),
        >,
        _services: (services::StateService, services::CommandService),
        _node: iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
    },
    Link {
        inbox: mpsc::Receiver<Arrival>,
        _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
        zenoh: zenoh::Session,
    },
}

impl Source {
    /// Everything that arrived, waiting up to about `POLL` (local) or `wait` (link).
    fn take(&mut self, wait: Duration, out: &mut Vec<Arrival>) -> Result<(), WatchError> {
        match self {
            Self::Local {
                state, commands, ..
            } => {
                std::thread::sleep(POLL);
                while let Some(s) = state
                    .receive()
                    .map_err(|e| TransportError::new("watch: receive sample", e))?
                {
                    let latency = monotonic_ns().saturating_sub(s.published_ns);
                    out.push(Arrival::State(*s, latency));
                }
                while let Some(c) = commands
                    .receive()
                    .map_err(|e| TransportError::new("watch: receive command", e))?
                {
                    out.push(Arrival::Command(*c));
                }
            }
            Self::Link { inbox, .. } => {
                if let Ok(a) = inbox.recv_timeout(wait) {
                    out.push(a);
                }
                out.extend(inbox.try_iter());
            }
        }
        Ok(())
    }
}

/// How long a local watch waits for the live session file once the services exist.
const LIVE_FILE_WAIT: Duration = Duration::from_millis(500);

/// Opens the session's streams: locally, waiting for its services; over the link, its
/// frames (which arrive once the session is there).
fn open(
    req: &WatchRequest,
    stop: &AtomicBool,
) -> Result<(Source, Option<SessionConfig>), WatchError> {
    match &req.link {
        Some(spec) if spec.kind == LinkKind::Zenoh => {
            let secret = spec
                .secret
                .as_deref()
                .map(shared_types::link::LinkSecret::from_file)
                .transpose()
                .map_err(|e| WatchError::BadInput(e.to_string()))?;
            // With the secret, frames without its tag are dropped; without, sealed frames
            // are shown unchecked (a view acts on nothing).
            let state_opener = Arc::new(shared_types::link::Opener::new(
                secret.clone(),
                &req.session,
            ));
            let command_opener = Arc::clone(&state_opener);
            let timeout = Duration::from_secs_f64(req.timeout_s);
            let Some(z) = open_peer_zenoh(spec.config.as_deref(), &req.session, timeout, stop)?
            else {
                return Err(WatchError::NotFound {
                    session: req.session.clone(),
                    timeout_s: req.timeout_s,
                    hint: crate::link::LOOPBACK_HINT.into(),
                });
            };
            let keys = LinkKeys::new(&req.session);
            // Bounded: a view that cannot keep up drops frames here, never upstream.
            let (tx, inbox) = mpsc::sync_channel::<Arrival>(1 << 16);
            let state_tx = tx.clone();
            let states = z
                .declare_subscriber(keys.state())
                .callback(move |sample| {
                    let arrived = realtime_ns();
                    let bytes = sample.payload().to_bytes();
                    if let Some((h, s)) = state_opener.verify(&bytes).and_then(link::decode_state) {
                        let _ = state_tx
                            .try_send(Arrival::State(s, arrived.saturating_sub(h.plant_wall_ns)));
                    }
                })
                .wait()
                .map_err(LinkError::zenoh_err("subscribe to samples"))?;
            let commands = z
                .declare_subscriber(keys.command())
                .callback(move |sample| {
                    let bytes = sample.payload().to_bytes();
                    if let Some((_, c)) =
                        command_opener.verify(&bytes).and_then(link::decode_command)
                    {
                        let _ = tx.try_send(Arrival::Command(c));
                    }
                })
                .wait()
                .map_err(LinkError::zenoh_err("subscribe to commands"))?;
            let cfg = match crate::link::fetch_session_file(
                &z,
                &keys,
                &req.session,
                secret.as_ref(),
                Duration::from_secs_f64(req.timeout_s),
                stop,
            ) {
                Ok(cfg) => Some(cfg),
                Err(crate::link::FetchError::NotFound { .. }) if !stop.load(Ordering::Relaxed) => {
                    return Err(WatchError::NotFound {
                        session: req.session.clone(),
                        timeout_s: req.timeout_s,
                        hint: " on the link (no host answered for it)".into(),
                    })
                }
                Err(crate::link::FetchError::Link(e)) => return Err(e.into()),
                // Stopped, or a file this version cannot read: watch without the trajectory.
                Err(_) => None,
            };
            Ok((
                Source::Link {
                    inbox,
                    _subscribers: vec![states, commands],
                    zenoh: z,
                },
                cfg,
            ))
        }
        _ => {
            services::select_domain(req.domain.as_deref())?;
            let names = ServiceNames::new(&req.session);
            let node = services::create_node(&format!("watch-{}", std::process::id()))?;
            let opened =
                crate::link::open_waiting(stop, Duration::from_secs_f64(req.timeout_s), |role| {
                    services::state_service(&node, &names, role)
                });
            let Ok(Some(state_svc)) = opened else {
                return Err(WatchError::NotFound {
                    session: req.session.clone(),
                    timeout_s: req.timeout_s,
                    hint: format!(
                        " in iceoryx2 domain {} (`supervisor sessions{}`)",
                        req.domain.as_deref().unwrap_or("default"),
                        req.domain
                            .as_deref()
                            .map(|d| format!(" --domain {d}"))
                            .unwrap_or_default()
                    ),
                });
            };
            let command_svc =
                services::command_service(&node, &names, Role::Open(Duration::from_secs(1)))?;
            let buffer = iceoryx2::service::port_factory::PortFactory::static_config(&state_svc)
                .subscriber_max_buffer_size();
            let state = services::subscriber_with_buffer(&state_svc, buffer)?;
            let commands = services::subscriber(&command_svc)?;
            // The supervisor writes it within its watch period of the services appearing.
            let until = Instant::now() + LIVE_FILE_WAIT;
            let cfg = loop {
                let cfg =
                    shared_types::run_dir::live_session_file(req.domain.as_deref(), &req.session)
                        .ok()
                        .and_then(|p| SessionConfig::from_file(&p).ok());
                if cfg.is_some() || Instant::now() >= until {
                    break cfg;
                }
                std::thread::sleep(Duration::from_millis(10));
            };
            Ok((
                Source::Local {
                    state,
                    commands,
                    _services: (state_svc, command_svc),
                    _node: node,
                },
                cfg,
            ))
        }
    }
}

/// What the view shows of one joint.
#[derive(Debug, Clone, Copy, Default)]
struct JointView {
    q_rad: f64,
    e_rad: Option<f64>,
    v_v: f64,
    f_hat_v: f64,
    saturated: u64,
    commands: u64,
}

/// Everything received so far.
struct Tally {
    first: Option<(u64, Instant)>,
    last: Option<PlantSample>,
    received: u64,
    lost: u64,
    commands: u64,
    latency: hdrhistogram::Histogram<u64>,
    round_trip: hdrhistogram::Histogram<u64>,
    joints: [JointView; JOINTS],
    /// (arrival, cycle) of the last second, for the rate.
    recent: VecDeque<(Instant, u64)>,
    last_arrival: Instant,
    state: &'static str,
}

impl Tally {
    fn new() -> Self {
        Self {
            first: None,
            last: None,
            received: 0,
            lost: 0,
            commands: 0,
            latency: latency::new_histogram(),
            round_trip: latency::new_histogram(),
            joints: [JointView::default(); JOINTS],
            recent: VecDeque::new(),
            last_arrival: Instant::now(),
            state: "running",
        }
    }

    fn add(&mut self, a: Arrival, trajectory: Option<&DesiredTrajectory>) {
        let now = Instant::now();
        match a {
            Arrival::State(s, latency) => {
                if let Some(last) = &self.last {
                    self.lost += s.cycle.saturating_sub(last.cycle + 1);
                }
                self.first.get_or_insert((s.cycle, now));
                self.received += 1;
                self.latency.saturating_record(latency);
                if s.round_trip_ns > 0 {
                    self.round_trip.saturating_record(s.round_trip_ns);
                }
                // An external reference comes with the sample; the move is the session file's.
                let reference = s.reference();
                for j in 0..JOINTS {
                    let view = &mut self.joints[j];
                    view.q_rad = s.q_rad[j];
                    let q_d = match reference {
                        Some(d) => Some(d.q_rad[j]),
                        None => trajectory.map(|t| t.desired(j, s.t_s).0),
                    };
                    view.e_rad = q_d.map(|q_d| q_d - s.q_rad[j]);
                }
                if s.flags & SAMPLE_FINAL != 0 {
                    self.state = "ended";
                } else if s.flags & SAMPLE_INTERRUPTED != 0 {
                    self.state = "interrupted";
                }
                self.recent.push_back((now, s.cycle));
                while self
                    .recent
                    .front()
                    .is_some_and(|(t, _)| now.duration_since(*t) > Duration::from_secs(1))
                {
                    self.recent.pop_front();
                }
                self.last = Some(s);
                self.last_arrival = now;
            }
            Arrival::Command(c) if c.kind() == Some(CommandKind::Voltage) => {
                if let Some(view) = self.joints.get_mut(c.joint as usize) {
                    view.v_v = c.voltage_v;
                    view.f_hat_v = c.f_hat_v;
                    view.saturated += u64::from(c.saturated != 0);
                    view.commands += 1;
                }
                self.commands += 1;
            }
            Arrival::Command(_) => {}
        }
    }

    /// Cycles per second over the last second.
    fn rate_hz(&self) -> f64 {
        match (self.recent.front(), self.recent.back()) {
            (Some((t0, c0)), Some((t1, c1))) if t1 > t0 => {
                (c1 - c0) as f64 / t1.duration_since(*t0).as_secs_f64()
            }
            _ => 0.0,
        }
    }

    fn report(&self, session: &str, source: &str) -> WatchReport {
        let (first_cycle, seconds) = self
            .first
            .map_or((0, 0.0), |(c, t)| (c, t.elapsed().as_secs_f64()));
        WatchReport {
            session: session.to_string(),
            source: source.to_string(),
            seconds,
            samples_received: self.received,
            samples_lost: self.lost,
            cycles: [first_cycle, self.last.map_or(0, |s| s.cycle)],
            latency_ns: LatencySummary::of(&self.latency),
            round_trip_ns: LatencySummary::of(&self.round_trip),
            deadline_misses: self.last.map_or(0, |s| s.deadline_misses),
            commands_received: self.commands,
            session_state: self.state.to_string(),
        }
    }
}

/// Follows the session until it ends, `seconds` pass (from its first sample), `stop` is set
/// or (live view) `q` is pressed.
pub fn watch(req: &WatchRequest, stop: &AtomicBool) -> Result<WatchReport, WatchError> {
    shared_types::config::validate_session_id("SESSION", &req.session)
        .map_err(|e| WatchError::BadInput(e.to_string()))?;
    if let Some(d) = &req.domain {
        shared_types::config::validate_domain("--domain", d)
            .map_err(|e| WatchError::BadInput(e.to_string()))?;
    }
    if let Some(v) = req.seconds {
        if !(v.is_finite() && v > 0.0) {
            return Err(WatchError::BadInput(format!(
                "invalid --seconds = {v}: must be greater than 0"
            )));
        }
    }
    shared_types::config::validate_wait_s("--timeout-s", req.timeout_s)
        .map_err(|e| WatchError::BadInput(e.to_string()))?;
    if let Some(p) = req.link.as_ref().and_then(|l| l.config.as_ref()) {
        crate::link::zenoh_config(p).map_err(|e| WatchError::BadInput(e.to_string()))?;
    }
    let (mut source, cfg) = open(req, stop)?;
    let source_name = match source {
        Source::Local { .. } => "iceoryx2",
        Source::Link { .. } => "zenoh",
    };
    let trajectory = cfg.as_ref().map(DesiredTrajectory::from_config);
    let mut tally = Tally::new();
    let mut view = if req.json || !std::io::IsTerminal::is_terminal(&std::io::stdout()) {
        None
    } else {
        Some(ratatui::init())
    };
    let opened = Instant::now();
    let mut last_draw = Instant::now() - REFRESH;
    let mut batch = Vec::new();
    let outcome = loop {
        if stop.load(Ordering::Relaxed) {
            break Ok(());
        }
        if let Err(e) = source.take(Duration::from_millis(20), &mut batch) {
            break Err(e);
        }
        for a in batch.drain(..) {
            tally.add(a, trajectory.as_ref());
        }
        if tally.state != "running" {
            break Ok(());
        }
        match tally.first {
            None if opened.elapsed().as_secs_f64() > req.timeout_s => {
                break Err(WatchError::NotFound {
                    session: req.session.clone(),
                    timeout_s: req.timeout_s,
                    hint: format!(" ({source_name}: no sample arrived)"),
                });
            }
            Some((_, t)) if req.seconds.is_some_and(|s| t.elapsed().as_secs_f64() >= s) => {
                break Ok(());
            }
            Some(_) if tally.last_arrival.elapsed() > GONE_AFTER => {
                tally.state = "gone";
                break Ok(());
            }
            _ => {}
        }
        if let Some(terminal) = view.as_mut() {
            if last_draw.elapsed() >= REFRESH {
                last_draw = Instant::now();
                let cfg_rate = cfg.as_ref().map(|c| c.rate_hz);
                if let Err(e) =
                    terminal.draw(|f| draw(f, &req.session, source_name, &tally, cfg_rate))
                {
                    break Err(e.into());
                }
                if quit_pressed() {
                    break Ok(());
                }
            }
        }
    };
    if view.is_some() {
        ratatui::restore();
    }
    if let Source::Link { zenoh, .. } = &source {
        let _ = zenoh.close().wait();
    }
    outcome.map(|()| tally.report(&req.session, source_name))
}

/// Whether `q`, Esc or Ctrl-C was pressed (the live view's terminal is raw, so Ctrl-C comes
/// as a key, not a signal).
fn quit_pressed() -> bool {
    use ratatui::crossterm::event::{self, Event, KeyCode, KeyModifiers};
    while event::poll(Duration::ZERO).unwrap_or(false) {
        if let Ok(Event::Key(k)) = event::read() {
            let ctrl_c =
                k.code == KeyCode::Char('c') && k.modifiers.contains(KeyModifiers::CONTROL);
            if ctrl_c || matches!(k.code, KeyCode::Char('q') | KeyCode::Esc) {
                return true;
            }
        }
    }
    false
}

fn us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1e3)
}

/// The live view: the session's line, a table per joint, and the latencies.
fn draw(f: &mut ratatui::Frame, session: &str, source: &str, t: &Tally, rate_hz: Option<f64>) {
    use ratatui::layout::{Constraint, Layout};
    use ratatui::style::{Modifier, Style};
    use ratatui::widgets::{Block, Paragraph, Row, Table};
    let [head, joints, lat] = Layout::vertical([
        // Three lines inside the border.
        Constraint::Length(5),
        Constraint::Length(JOINTS as u16 + 3),
        Constraint::Min(5),
    ])
    .areas(f.area());
    let last = t.last.unwrap_or_default();
    let header = format!(
        "session {session} over {source}: {}\nt = {:.3} s, cycle {}, {:.0} cycles/s{}; deadline misses so far {}\nsamples {} received, {} lost; commands {}    (q to quit)",
        t.state,
        last.t_s,
        last.cycle,
        t.rate_hz(),
        rate_hz.map(|r| format!(" (session rate {r} Hz)")).unwrap_or_default(),
        last.deadline_misses,
        t.received,
        t.lost,
        t.commands,
    );
    f.render_widget(
        Paragraph::new(header).block(Block::bordered().title("nafc-stack watch")),
        head,
    );
    let rows = t.joints.iter().enumerate().map(|(j, v)| {
        let share = if v.commands > 0 {
            100.0 * v.saturated as f64 / v.commands as f64
        } else {
            0.0
        };
        Row::new(vec![
            format!("{}", j + 1),
            format!("{:+.6}", v.q_rad),
            v.e_rad.map_or("-".into(), |e| format!("{e:+.3e}")),
            format!("{:+.3}", v.v_v),
            format!("{:+.4}", v.f_hat_v),
            format!("{share:.1} %"),
        ])
    });
    let widths = [Constraint::Length(6); 6].map(|_| Constraint::Fill(1));
    f.render_widget(
        Table::new(rows, widths)
            .header(
                Row::new(vec!["joint", "q rad", "e rad", "v V", "F^ V", "saturated"])
                    .style(Style::new().add_modifier(Modifier::BOLD)),
            )
            .block(Block::bordered().title("joints")),
        joints,
    );
    let line = |name: &str, h: &hdrhistogram::Histogram<u64>| {
        let s = LatencySummary::of(h);
        Row::new(vec![
            name.to_string(),
            s.count.to_string(),
            us(s.p50),
            us(s.p90),
            us(s.p99),
            us(s.p99_9),
            us(s.max),
        ])
    };
    f.render_widget(
        Table::new(
            vec![
                line("plant round trip", &t.round_trip),
                line(&format!("{source} latency"), &t.latency),
            ],
            [
                Constraint::Fill(2),
                Constraint::Fill(1),
                Constraint::Fill(1),
                Constraint::Fill(1),
                Constraint::Fill(1),
                Constraint::Fill(1),
                Constraint::Fill(1),
            ],
        )
        .header(
            Row::new(vec![
                "latency (us)",
                "count",
                "p50",
                "p90",
                "p99",
                "p99.9",
                "max",
            ])
            .style(Style::new().add_modifier(Modifier::BOLD)),
        )
        .block(Block::bordered().title("latency")),
        lat,
    );
}

/// The report as text.
pub fn render(r: &WatchReport) -> String {
    let l = &r.latency_ns;
    let rt = &r.round_trip_ns;
    format!(
        "watched session {} over {} for {:.2} s: {}\n\
         samples received {}, lost {} (cycles {}-{}); commands {}; deadline misses {}\n\
         latency from the plant's publish (us): p50 {}, p99 {}, max {}\n\
         plant round trip (us): p50 {}, p99 {}, max {}\n",
        r.session,
        r.source,
        r.seconds,
        r.session_state,
        r.samples_received,
        r.samples_lost,
        r.cycles[0],
        r.cycles[1],
        r.commands_received,
        r.deadline_misses,
        us(l.p50),
        us(l.p99),
        us(l.max),
        us(rt.p50),
        us(rt.p99),
        us(rt.max),
    )
}
