//! `supervisor join`: one joint's controller on this host (host B), controlling the plant of
//! a session on another host (host A) over the link.
//!
//! The session's file comes from host A's link (a Zenoh query), so both hosts run the same
//! session. Host B gets the session's services in its own iceoryx2 domain, fed from Zenoh:
//! the samples (and resume answers) come in and are published locally, the controller's
//! commands go out. `controller-proc` itself is the one that runs on host A's machine; it
//! cannot tell the difference. Host A's link checks every command on arrival, and the
//! plant's held-command and watchdog paths absorb the network's lateness.

use crate::cli::LinkSpec;
use crate::launch::{self, controller_args, describe};
use crate::link::{
    fetch_session_file, frame_publisher, open_peer_zenoh, FetchError, LinkError, Stream,
    LOOPBACK_HINT,
};
use crate::placement;
use crate::run::{check_run_dir, io_err, utc_now_label, RunError};
use serde::Serialize;
use shared_types::config::{LinkConfig, LinkKind};
use shared_types::latency::{self, LatencySummary};
use shared_types::link::{self, FrameHeader, LinkKeys, LinkSecret, Opener, Sealer};
use shared_types::messages::{SAMPLE_FINAL, SAMPLE_INTERRUPTED};
use shared_types::os::{realtime_ns, OffCore};
use shared_types::run_dir::{self as run_dir_files, SESSION_FILE};
use shared_types::services::{self, EventWait, Role, ServiceNames, TransportError};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;
use zenoh::Wait;

/// What `supervisor join` was asked.
#[derive(Debug, Clone)]
pub struct JoinRequest {
    /// The session on host A.
    pub session: String,
    /// The joint (1-based) whose controller runs here.
    pub joint: usize,
    /// This host's iceoryx2 domain.
    pub domain: Option<String>,
    /// The link to host A.
    pub link: LinkSpec,
    /// Run directory for the controller's files.
    pub out: Option<PathBuf>,
    /// How long to wait for the session to appear on the link (s).
    pub timeout_s: f64,
}

/// What a joined controller's run gave, from this host's side.
#[derive(Debug, Clone, Serialize)]
pub struct JoinReport {
    /// The session.
    pub session: String,
    /// The joint (1-based).
    pub joint: usize,
    /// The run directory on this host.
    pub run_dir: PathBuf,
    /// Samples received from host A.
    pub samples_received: u64,
    /// Samples that never arrived (gaps in the cycles).
    pub samples_lost: u64,
    /// Commands and handshakes sent to host A.
    pub commands_sent: u64,
    /// Frames that were not well-formed, and dropped.
    pub malformed_frames: u64,
    /// Sample latency from the plant's publish on host A to arrival here (ns; CLOCK_REALTIME
    /// of both hosts, so across machines it includes their clock offset).
    pub latency_ns: LatencySummary,
    /// How the controller process ended.
    pub controller: String,
    /// Restarts of the controller.
    pub restarts: u32,
    /// Where the controller ran, and why.
    pub placement: String,
    /// How the session ended, as the last sample said: `ended`, `interrupted`, or `lost`.
    pub session_state: String,
}

/// Why joining failed.
#[derive(Debug, thiserror::Error)]
pub enum JoinError {
    /// The request itself is invalid (exit 2).
    #[error("{0}")]
    BadInput(String),
    /// The session did not appear on the link in time (exit 1).
    #[error("session {session} did not appear on the link within {timeout_s} s{hint}")]
    NotFound {
        /// The session.
        session: String,
        /// How long was waited.
        timeout_s: f64,
        /// Where it was looked for, when that is not obvious.
        hint: &'static str,
    },
    /// The link failed.
    #[error(transparent)]
    Link(#[from] LinkError),
    /// iceoryx2 failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The run directory or a process could not be set up.
    #[error(transparent)]
    Run(#[from] RunError),
}

impl JoinError {
    /// The process exit code.
    pub fn exit_code(&self) -> u8 {
        match self {
            Self::BadInput(_) => 2,
            _ => 1,
        }
    }
}

/// Checks a request before anything starts.
pub fn check(req: &JoinRequest) -> Result<(), JoinError> {
    shared_types::config::validate_session_id("SESSION", &req.session)
        .map_err(|e| JoinError::BadInput(e.to_string()))?;
    if req.link.kind != LinkKind::Zenoh {
        return Err(JoinError::BadInput(
            "invalid --link = none: joining a session on another host needs --link zenoh[=CONFIG]"
                .into(),
        ));
    }
    if !(1..=shared_types::JOINTS).contains(&req.joint) {
        return Err(JoinError::BadInput(format!(
            "invalid --joint = {}: must be a joint from 1 to {}",
            req.joint,
            shared_types::JOINTS
        )));
    }
    if let Some(d) = &req.domain {
        shared_types::config::validate_domain("--domain", d)
            .map_err(|e| JoinError::BadInput(e.to_string()))?;
    }
    shared_types::config::validate_wait_s("--timeout-s", req.timeout_s)
        .map_err(|e| JoinError::BadInput(e.to_string()))?;
    // The cores this user's sessions hold are read from this user's folder.
    placement::claim_dir().map_err(|e| JoinError::BadInput(e.to_string()))?;
    if let Some(p) = &req.link.config {
        crate::link::zenoh_config(p).map_err(|e| JoinError::BadInput(e.to_string()))?;
    }
    Ok(())
}

/// Counters the bridge threads share with the report.
#[derive(Debug, Default)]
struct Counts {
    received: AtomicU64,
    lost: AtomicU64,
    sent: AtomicU64,
    malformed: AtomicU64,
    /// 0 running, 1 ended, 2 interrupted.
    ended: AtomicU64,
    cycle: AtomicU64,
    plant_ns: AtomicU64,
}

/// Runs `req` until the session ends (or `stop`); the controller's files go to the run
/// directory.
pub fn join(req: &JoinRequest, stop: &AtomicBool) -> Result<JoinReport, JoinError> {
    check(req)?;
    let secret = req
        .link
        .secret
        .as_deref()
        .map(LinkSecret::from_file)
        .transpose()
        .map_err(|e| JoinError::BadInput(e.to_string()))?;
    services::select_domain(req.domain.as_deref())?;
    let timeout = Duration::from_secs_f64(req.timeout_s);
    let Some(z) = open_peer_zenoh(req.link.config.as_deref(), &req.session, timeout, stop)? else {
        return Err(JoinError::NotFound {
            session: req.session.clone(),
            timeout_s: req.timeout_s,
            hint: LOOPBACK_HINT,
        });
    };
    let keys = LinkKeys::new(&req.session);
    let remote = fetch_session_file(
        &z,
        &keys,
        &req.session,
        secret.as_ref(),
        Duration::from_secs_f64(req.timeout_s),
        stop,
    )
    .map_err(|e| match e {
        FetchError::NotFound { session, timeout_s } => JoinError::NotFound {
            session,
            timeout_s,
            hint: "",
        },
        FetchError::Invalid(e) => JoinError::BadInput(e.to_string()),
        FetchError::Link(e) => JoinError::Link(e),
    })?;
    if !remote.link.remote_joints.contains(&req.joint) {
        return Err(JoinError::BadInput(format!(
            "invalid --joint = {}: session {} runs that joint's controller on its own host (its link.remote_joints = {:?})",
            req.joint, req.session, remote.link.remote_joints
        )));
    }
    // Both hosts seal their frames with the secret, or neither does (knowingly).
    match (&secret, remote.link.insecure) {
        (Some(_), false) => {}
        (None, true) if req.link.insecure => {}
        (None, false) => {
            return Err(JoinError::BadInput(format!(
                "session {} authenticates its link (link.secret_file on its host): give --link-secret FILE with the same secret",
                req.session
            )))
        }
        (_, true) => {
            return Err(JoinError::BadInput(format!(
                "session {} runs its link without a secret (link.insecure = true on its host): join it only knowingly, with --link-insecure and no --link-secret",
                req.session
            )))
        }
    }
    // This host's own session file: the same session, in this host's domain. Its one
    // controller waits on events with no plant of its own to share a core with, so it runs
    // unpinned, but off the cores other sessions here hold (where their plants spin); the
    // bridge threads and the controller inherit that mask.
    let mut cfg = remote.clone();
    cfg.domain = req.domain.clone();
    cfg.link = LinkConfig::default();
    cfg.realtime.cores = shared_types::config::CorePlacement::Any;
    cfg.realtime.shared_core = None;
    cfg.realtime.pacing = None;
    let held: Vec<usize> = shared_types::os::allowed_cores()
        .into_iter()
        .filter(|&c| placement::claim(c).is_none())
        .collect();
    let mut off_held: Vec<OffCore> = held.iter().map(|&c| OffCore::new(c)).collect();
    let placement = if held.is_empty() {
        "unpinned (no other session holds a core here)".to_string()
    } else {
        format!("unpinned, off core(s) {held:?}, which other sessions here hold")
    };
    let run_dir = req.out.clone().unwrap_or_else(|| {
        PathBuf::from("runs").join(format!(
            "{}-{}-joint{}",
            utc_now_label(),
            req.session,
            req.joint
        ))
    });
    check_run_dir(&run_dir)?;
    std::fs::create_dir_all(&run_dir).map_err(io_err(&run_dir))?;
    let config_path = run_dir.join(SESSION_FILE);
    std::fs::write(&config_path, cfg.to_toml_string()).map_err(io_err(&config_path))?;

    // The session's services in this domain, as the plant makes them on host A.
    services::cleanup_dead_nodes();
    let names = ServiceNames::new(&req.session);
    let node = services::create_node(&format!("join-{}-joint{}", req.session, req.joint))?;
    let buffer = services::state_buffer(cfg.rate_hz);
    let _state = services::state_service_with_buffer(&node, &names, Role::Create, buffer)?;
    let _command = services::command_service(&node, &names, Role::Create)?;
    let _state_event = services::event_service(&node, &names.state_event(), Role::Create)?;
    let _command_event = services::event_service(&node, &names.command_event(), Role::Create)?;
    let _resume = services::resume_service(&node, &names, Role::Create)?;

    let counts = Arc::new(Counts::default());
    let halt = Arc::new(AtomicBool::new(false));
    // Each bridge thread gets its own handles, and makes its own iceoryx2 ports.
    let bridge = |name: &str| {
        (
            name.to_string(),
            req.session.clone(),
            z.clone(),
            Arc::clone(&counts),
            Arc::clone(&halt),
        )
    };
    let spawn_err = |e| TransportError::new("start bridge thread", e);
    let (name, session, zi, counts_in, halt_in) = bridge("join-in");
    let (opener, sealer) = (
        Opener::new(secret.clone(), &req.session),
        Sealer::new(secret, &req.session),
    );
    let latencies = std::thread::Builder::new()
        .name(name)
        .spawn(move || bridge_in(&session, buffer, &zi, &counts_in, &halt_in, opener))
        .map_err(spawn_err)?;
    let (name, session, zo, counts_out, halt_out) = bridge("join-out");
    let outbound = std::thread::Builder::new()
        .name(name)
        .spawn(move || bridge_out(&session, &zo, &counts_out, &halt_out, sealer))
        .map_err(spawn_err)?;

    let exe = launch::executable("controller-proc").map_err(RunError::from)?;
    let joints = [req.joint];
    let start = |restart: u32| {
        let mut args = controller_args(&req.session, &config_path, &run_dir, &joints);
        if restart > 0 {
            args.push("--resume".into());
        }
        launch::spawn(
            &format!("controller of joint {}", req.joint),
            &exe,
            &args,
            &run_dir_files::controller_log(&run_dir, &joints, restart),
        )
    };
    let mut process = start(0).map_err(RunError::from)?;
    let mut restarts = 0;
    let controller = loop {
        if let Some(status) = process.poll() {
            let ended = counts.ended.load(Ordering::Acquire) != 0;
            if status.success() || ended || stop.load(Ordering::Relaxed) {
                break describe(status);
            }
            if restarts >= cfg.supervisor.max_restarts {
                break format!("{} (restarts used up)", describe(status));
            }
            restarts += 1;
            process = start(restarts).map_err(RunError::from)?;
        }
        if stop.load(Ordering::Relaxed) {
            process.terminate();
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    halt.store(true, Ordering::Relaxed);
    let latency = latencies.join().ok().transpose()?.unwrap_or_default();
    let _ = outbound.join();
    let _ = z.close().wait();
    drop((
        _state,
        _command,
        _state_event,
        _command_event,
        _resume,
        node,
    ));
    services::cleanup_dead_nodes();
    // Each guard gives back the mask it found: the last one taken first.
    while off_held.pop().is_some() {}
    Ok(JoinReport {
        session: req.session.clone(),
        joint: req.joint,
        run_dir,
        samples_received: counts.received.load(Ordering::Relaxed),
        samples_lost: counts.lost.load(Ordering::Relaxed),
        commands_sent: counts.sent.load(Ordering::Relaxed),
        malformed_frames: counts.malformed.load(Ordering::Relaxed),
        latency_ns: latency,
        controller,
        restarts,
        placement,
        session_state: match counts.ended.load(Ordering::Relaxed) {
            1 => "ended",
            2 => "interrupted",
            _ => "lost",
        }
        .into(),
    })
}

/// Host A's samples and resume answers, published into this host's services; returns the
/// latency distribution of the samples.
fn bridge_in(
    session: &str,
    buffer: usize,
    z: &zenoh::Session,
    counts: &Counts,
    halt: &AtomicBool,
    mut opener: Opener,
) -> Result<LatencySummary, JoinError> {
    let names = ServiceNames::new(session);
    let keys = LinkKeys::new(session);
    let node = services::create_node(&format!("join-in-{session}"))?;
    let open = Role::Open(Duration::from_secs(5));
    let state = services::state_service_with_buffer(&node, &names, open, buffer)?;
    let publisher = services::publisher(&state)?;
    let state_event = services::event_service(&node, &names.state_event(), open)?;
    let notifier = services::notifier(&state_event)?;
    let resume = services::resume_service(&node, &names, open)?;
    let resume_publisher = services::publisher(&resume)?;
    let states = z
        .declare_subscriber(keys.state())
        .with(zenoh::handlers::FifoChannel::new(buffer.max(64)))
        .wait()
        .map_err(LinkError::zenoh_err("subscribe to samples"))?;
    let resumes = z
        .declare_subscriber(keys.resume())
        .with(zenoh::handlers::FifoChannel::new(64))
        .wait()
        .map_err(LinkError::zenoh_err("subscribe to resume answers"))?;
    let mut hist = latency::new_histogram();
    let mut last: Option<u64> = None;
    while !halt.load(Ordering::Relaxed) {
        while let Ok(Some(r)) = resumes.try_recv() {
            let bytes = r.payload().to_bytes();
            let frame = opener.open(&bytes, link::frame_joint).ok();
            match frame.and_then(link::decode_resume) {
                Some((_, m)) => resume_publisher
                    .send_copy(m)
                    .map(|_| ())
                    .map_err(|e| TransportError::new("join: send resume", e))?,
                None => {
                    counts.malformed.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
        let Ok(Some(frame)) = states.recv_timeout(Duration::from_millis(10)) else {
            continue;
        };
        let arrived = realtime_ns();
        let bytes = frame.payload().to_bytes();
        // A state's cycle orders it (the controller answers only A's current one), so only
        // its tag is checked, not its counter.
        let Some((header, s)) = opener.verify(&bytes).and_then(link::decode_state) else {
            counts.malformed.fetch_add(1, Ordering::Relaxed);
            continue;
        };
        if let Some(l) = last {
            counts
                .lost
                .fetch_add(s.cycle.saturating_sub(l + 1), Ordering::Relaxed);
        }
        last = Some(s.cycle);
        hist.saturating_record(arrived.saturating_sub(header.plant_wall_ns));
        counts.received.fetch_add(1, Ordering::Relaxed);
        counts.cycle.store(s.cycle, Ordering::Release);
        counts.plant_ns.store(s.published_ns, Ordering::Release);
        publisher
            .send_copy(s)
            .map_err(|e| TransportError::new("join: send sample", e))?;
        notifier
            .notify()
            .map_err(|e| TransportError::new("join: notify sample", e))?;
        if s.flags & SAMPLE_FINAL != 0 {
            counts.ended.store(1, Ordering::Release);
        } else if s.flags & SAMPLE_INTERRUPTED != 0 {
            counts.ended.store(2, Ordering::Release);
        }
    }
    Ok(LatencySummary::of(&hist))
}

/// This host's controller's commands and handshakes, sent to host A as they come.
fn bridge_out(
    session: &str,
    z: &zenoh::Session,
    counts: &Counts,
    halt: &AtomicBool,
    mut sealer: Sealer,
) -> Result<(), JoinError> {
    let names = ServiceNames::new(session);
    let keys = LinkKeys::new(session);
    let node = services::create_node(&format!("join-out-{session}"))?;
    let open = Role::Open(Duration::from_secs(5));
    let command = services::command_service(&node, &names, open)?;
    let commands = services::subscriber(&command)?;
    let command_event = services::event_service(&node, &names.command_event(), open)?;
    let woken = EventWait::new(&command_event)?;
    let out = frame_publisher(z, keys.remote_command(), Stream::Commands)?;
    while !halt.load(Ordering::Relaxed) {
        woken.wait_for(Duration::from_millis(50), "join: wait for a command")?;
        while let Some(c) = commands
            .receive()
            .map_err(|e| TransportError::new("join: receive command", e))?
        {
            let plant_ns = counts.plant_ns.load(Ordering::Acquire);
            let header = FrameHeader {
                cycle: c.cycle,
                plant_ns,
                plant_wall_ns: 0,
            };
            if out
                .put(sealer.seal(&link::encode_command(&c, &header)))
                .wait()
                .is_ok()
            {
                counts.sent.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
    Ok(())
}

/// The report as text.
pub fn render(r: &JoinReport) -> String {
    let l = &r.latency_ns;
    format!(
        "joined session {} as joint {}'s controller (run directory {})\n\
         samples received {}, lost {}, malformed {}; commands sent {}\n\
         latency from the plant's publish (us): p50 {:.1}, p90 {:.1}, p99 {:.1}, max {:.1}\n\
         controller: {} after {} restart(s), {}; session {}\n",
        r.session,
        r.joint,
        r.run_dir.display(),
        r.samples_received,
        r.samples_lost,
        r.malformed_frames,
        r.commands_sent,
        l.p50 as f64 / 1e3,
        l.p90 as f64 / 1e3,
        l.p99 as f64 / 1e3,
        l.max as f64 / 1e3,
        r.controller,
        r.restarts,
        r.placement,
        r.session_state,
    )
}
