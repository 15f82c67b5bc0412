//! The network link of a session on its own host (host A): its state, command and resume
//! streams put on Zenoh, and remote joints' commands taken from Zenoh into the plant's
//! command service, after checking them.
//!
//! It runs in the supervisor, off the plant's core, in two threads with iceoryx2 ports of
//! their own. The outbound thread is woken by the plant's own sample notification (or, when
//! the plant does not notify, paced at the control period), so every sample goes out within
//! a wake-up of its publish. Its subscriber holds 50 ms of samples with safe overflow, so a
//! put that waits for room on a busy network delays frames, and a network slower than that
//! for longer loses them at this subscriber: never a plant deadline.
//!
//! Zenoh 1.9 is used directly rather than iceoryx2's link crates: `docs/across-hosts.md` gives the
//! measurements behind that choice.

use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::ipc;
use shared_types::config::{LinkKind, ReferenceSource};
use shared_types::link::{self, FrameHeader, LinkKeys, LinkSecret, Opener, Refused, Sealer};
use shared_types::messages::{CommandKind, JointCommand, SAMPLE_FINAL, SAMPLE_INTERRUPTED};
use shared_types::os::{monotonic_ns, realtime_ns, sleep_until_ns};
use shared_types::run_dir::{LinkStats, Takeover, MAX_TAKEOVERS};
use shared_types::services::{self, EventWait, Role, ServiceNames, TransportError};
use shared_types::{SessionConfig, JOINTS};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

/// Why the link could not be set up or went down.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The Zenoh configuration file cannot be read.
    #[error(transparent)]
    Read(#[from] shared_types::input::ReadError),
    /// The Zenoh configuration file is not one Zenoh accepts.
    #[error("invalid link.zenoh_config = {path}: {message}")]
    Config {
        /// The file.
        path: PathBuf,
        /// What Zenoh said, without its source location.
        message: String,
        /// What Zenoh said.
        #[source]
        source: zenoh::Error,
    },
    /// Zenoh refused an operation.
    #[error("zenoh: {what}: {source}")]
    Zenoh {
        /// What was being done.
        what: String,
        /// What Zenoh said.
        #[source]
        source: zenoh::Error,
    },
    /// iceoryx2 refused an operation.
    #[error(transparent)]
    Transport(#[from] TransportError),
}

impl LinkError {
    /// A mapper of Zenoh's error while doing `what`.
    pub(crate) fn zenoh_err(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> Self {
        let what = what.into();
        move |source| Self::Zenoh { what, source }
    }
}

/// A Zenoh configuration file: JSON5, at most this big.
const ZENOH_CONFIG_FILE: shared_types::input::FileCap = shared_types::input::FileCap {
    what: "Zenoh configuration (link.zenoh_config)",
    max_bytes: 1 << 20,
};

/// Reads a Zenoh configuration file (JSON5).
pub fn zenoh_config(p: &Path) -> Result<zenoh::Config, LinkError> {
    let text = shared_types::input::read_text(p, ZENOH_CONFIG_FILE)?;
    zenoh::Config::from_json5(&text).map_err(|source| {
        // Zenoh's messages end with the Rust source line they came from.
        let full = source.to_string();
        let message = match full.rsplit_once(" at ") {
            Some((m, at)) if at.contains(".rs:") => m.to_string(),
            _ => full,
        };
        LinkError::Config {
            path: p.to_path_buf(),
            // One line: the JSON5 parser draws its position over several.
            message: message.split_whitespace().collect::<Vec<_>>().join(" "),
            source,
        }
    })
}

/// Zenoh's configuration when the user gave no file: a peer on loopback only, with
/// multicast and gossip scouting off, so that nobody beyond this machine finds or reaches
/// the session. Host A listens on `listen`; the other side connects to the locators host A
/// wrote down ([`LoopbackFile`]) and listens nowhere.
fn loopback_config(listen: &[String], connect: &[String]) -> Result<zenoh::Config, LinkError> {
    let mut cfg = zenoh::Config::default();
    let set = |cfg: &mut zenoh::Config, key: &str, value: String| {
        cfg.insert_json5(key, &value)
            .map_err(LinkError::zenoh_err(format!(
                "set {key} in the loopback configuration"
            )))
    };
    set(&mut cfg, "mode", "\"peer\"".into())?;
    set(&mut cfg, "listen/endpoints", json_list(listen))?;
    set(&mut cfg, "connect/endpoints", json_list(connect))?;
    set(&mut cfg, "scouting/multicast/enabled", "false".into())?;
    set(&mut cfg, "scouting/gossip/enabled", "false".into())?;
    Ok(cfg)
}

/// Tries of a loopback port for host A: one the system just gave out can be taken by
/// another process before Zenoh binds it.
const LOOPBACK_TRIES: usize = 8;

/// A TCP port free on loopback now (bound, then released for Zenoh to take).
fn free_loopback_port() -> std::io::Result<u16> {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
}

fn json_list(items: &[String]) -> String {
    // A list of strings always serializes.
    serde_json::to_string(items).unwrap_or_else(|_| "[]".into())
}

/// The locators host A's link listens on when it runs without a Zenoh config file, in this
/// user's folder ([`shared_types::user_files`]): how `join` and `watch` on this machine,
/// without a file either, find it. Removed when the link ends.
pub struct LoopbackFile(PathBuf);

/// A loopback file: a few locators, one per line.
const LOCATORS_FILE: shared_types::input::FileCap = shared_types::input::FileCap {
    what: "link locators",
    max_bytes: 1 << 16,
};

/// The loopback files' folder in the user's folder.
const LOOPBACK_FILES: &str = "links";

impl LoopbackFile {
    /// Where session `session`'s locators are written.
    fn path(session: &str) -> Result<PathBuf, shared_types::user_files::UserDirError> {
        Ok(
            shared_types::user_files::private_dir(Path::new(LOOPBACK_FILES))?
                .join(format!("{session}.locators")),
        )
    }

    /// Writes `locators`, where host A listens for `session`.
    fn write(locators: &[String], session: &str) -> Result<Self, LinkError> {
        use std::io::Write;
        let path = Self::path(session).map_err(|e| {
            LinkError::Transport(TransportError::new("write the link's locators", e))
        })?;
        let text: String = locators.iter().map(|l| format!("{l}\n")).collect();
        shared_types::user_files::open_private(&path, true)
            .and_then(|mut f| f.write_all(text.as_bytes()))
            .map_err(|e| {
                LinkError::Transport(TransportError::new(
                    format!("write the link's locators to {}", path.display()),
                    e,
                ))
            })?;
        Ok(Self(path))
    }

    /// The locators of `session` on this machine, waiting for them until `timeout` or
    /// `stop` (then `None`).
    fn read(session: &str, timeout: Duration, stop: &AtomicBool) -> Option<Vec<String>> {
        let path = Self::path(session).ok()?;
        let until = Instant::now() + timeout;
        loop {
            if let Ok(text) = shared_types::input::read_text(&path, LOCATORS_FILE) {
                let locators: Vec<String> = text.lines().map(str::to_string).collect();
                if !locators.is_empty() {
                    return Some(locators);
                }
            }
            if Instant::now() >= until || stop.load(Ordering::Relaxed) {
                return None;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for LoopbackFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Opens host A's Zenoh session for `session`: with the configuration at `path`, or on
/// loopback only ([`loopback_config`]), its locators then written down for this machine's
/// `join` and `watch`. Says where it listens, as far as it knows (a file's endpoints).
pub fn open_host_zenoh(
    path: Option<&Path>,
    session: &str,
) -> Result<(zenoh::Session, Vec<String>, Option<LoopbackFile>), LinkError> {
    if let Some(p) = path {
        let cfg = zenoh_config(p)?;
        let listening = cfg
            .get_json("listen/endpoints")
            .ok()
            .and_then(|j| serde_json::from_str::<serde_json::Value>(&j).ok())
            .map(|v| listening_of(&v))
            .unwrap_or_default();
        return Ok((open_with(cfg)?, listening, None));
    }
    let mut last = None;
    for _ in 0..LOOPBACK_TRIES {
        let port = free_loopback_port().map_err(|e| {
            LinkError::Transport(TransportError::new("find a free loopback port", e))
        })?;
        let listen = vec![format!("tcp/127.0.0.1:{port}")];
        match open_with(loopback_config(&listen, &[])?) {
            Ok(z) => {
                let file = LoopbackFile::write(&listen, session)?;
                return Ok((z, listen, Some(file)));
            }
            Err(e) => last = Some(e),
        }
    }
    Err(last.unwrap_or_else(|| {
        LinkError::Transport(TransportError::new("listen on loopback", "no port"))
    }))
}

/// The endpoints of a Zenoh `listen/endpoints` value: a list, or a map by mode of lists.
fn listening_of(v: &serde_json::Value) -> Vec<String> {
    let list = match v {
        serde_json::Value::Object(by_mode) => by_mode.get("peer").cloned().unwrap_or_default(),
        other => other.clone(),
    };
    list.as_array()
        .map(|a| {
            a.iter()
                .filter_map(|e| e.as_str().map(String::from))
                .collect()
        })
        .unwrap_or_default()
}

/// Opens the Zenoh session of a host that follows `session` (`join`, `watch`): with the
/// configuration at `path`, or connected to the session's loopback locators on this
/// machine, waited for until `timeout` or `stop` (then `None`).
pub fn open_peer_zenoh(
    path: Option<&Path>,
    session: &str,
    timeout: Duration,
    stop: &AtomicBool,
) -> Result<Option<zenoh::Session>, LinkError> {
    let cfg = match path {
        Some(p) => zenoh_config(p)?,
        None => match LoopbackFile::read(session, timeout, stop) {
            Some(locators) => loopback_config(&[], &locators)?,
            None => return Ok(None),
        },
    };
    open_with(cfg).map(Some)
}

/// Where a follower without a Zenoh config file looks for a session, for its not-found
/// message.
pub const LOOPBACK_HINT: &str = " on this machine's loopback (without --link zenoh=CONFIG the link stays on loopback: host A's run and this command both need a Zenoh config file to cross hosts)";

fn open_with(cfg: zenoh::Config) -> Result<zenoh::Session, LinkError> {
    zenoh::open(cfg)
        .wait()
        .map_err(LinkError::zenoh_err("open session"))
}

/// How a stream's frames go out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    /// At once (`express`), waiting for room when Zenoh's queue to a peer is full (bounded
    /// by its `wait_before_close`): host A's newest sample. The link thread is not the
    /// plant's, and its iceoryx2 subscriber buffers 50 ms of samples meanwhile, so a busy
    /// machine delays frames instead of losing them.
    Now,
    /// Batched with what else is queued, waiting for room: samples the link is behind on,
    /// and the copies of the commands (three per cycle). One write per frame cost the link
    /// thread so much at 10 kHz here that it lost 25-43 % of the samples at its buffer.
    Queued,
    /// At once, dropped on a full queue: a remote controller's commands, where a late
    /// command is as missed as a lost one.
    Commands,
}

/// A publisher of one stream's frames.
pub fn frame_publisher(
    z: &zenoh::Session,
    key: String,
    stream: Stream,
) -> Result<zenoh::pubsub::Publisher<'static>, LinkError> {
    let (congestion, express) = match stream {
        Stream::Now => (CongestionControl::Block, true),
        Stream::Queued => (CongestionControl::Block, false),
        Stream::Commands => (CongestionControl::Drop, true),
    };
    z.declare_publisher(key.clone())
        .congestion_control(congestion)
        .express(express)
        .wait()
        .map_err(LinkError::zenoh_err(format!("declare publisher {key}")))
}

/// CLOCK_REALTIME at CLOCK_MONOTONIC time `monotonic_ns` on this host, for a frame's
/// `plant_wall_ns`.
pub fn wall_of(monotonic: u64) -> u64 {
    let (wall, mono) = (realtime_ns(), monotonic_ns());
    (wall + monotonic).saturating_sub(mono)
}

/// Why a session's file could not be had from the link.
#[derive(Debug, thiserror::Error)]
pub enum FetchError {
    /// Nobody answered for the session in time.
    #[error("session {session} did not appear on the link within {timeout_s} s")]
    NotFound {
        /// The session.
        session: String,
        /// How long was waited.
        timeout_s: f64,
    },
    /// The file that came is not a valid session.
    #[error(transparent)]
    Invalid(#[from] shared_types::ConfigError),
    /// The link failed.
    #[error(transparent)]
    Link(#[from] LinkError),
}

/// Asks host A's link for the session's file until `timeout` or `stop`; with `secret`, a
/// reply without its tag (a stranger's answer) is passed over.
pub fn fetch_session_file(
    z: &zenoh::Session,
    keys: &LinkKeys,
    session: &str,
    secret: Option<&LinkSecret>,
    timeout: Duration,
    stop: &AtomicBool,
) -> Result<SessionConfig, FetchError> {
    let until = Instant::now() + timeout;
    while Instant::now() < until && !stop.load(Ordering::Relaxed) {
        let replies = z
            .get(keys.session_file())
            .timeout(Duration::from_millis(500))
            .wait()
            .map_err(LinkError::zenoh_err("ask for the session file"))?;
        while let Ok(reply) = replies.recv() {
            let Ok(sample) = reply.result() else {
                continue;
            };
            let bytes = sample.payload().to_bytes();
            let Some(text) = std::str::from_utf8(&bytes)
                .ok()
                .and_then(|t| link::open_session_file(secret, session, t))
            else {
                continue;
            };
            return Ok(SessionConfig::from_toml_str(
                text,
                &format!("session {session} (from the link)"),
            )?);
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    Err(FetchError::NotFound {
        session: session.to_string(),
        timeout_s: timeout.as_secs_f64(),
    })
}

/// How long the link waits for the plant's services to appear.
const OPEN_TIMEOUT: Duration = Duration::from_secs(30);
/// Longest a link thread blocks before it looks at its stop flag.
const POLL_SLICE: Duration = Duration::from_millis(50);
/// Remote messages queued between Zenoh's threads and the inbound thread.
const INBOX: usize = 256;

/// Opens a service of the plant, waiting for it until `timeout` or `stop` (then `None`).
pub fn open_waiting<T>(
    stop: &AtomicBool,
    timeout: Duration,
    mut open: impl FnMut(Role) -> Result<T, TransportError>,
) -> Result<Option<T>, TransportError> {
    let until = Instant::now() + timeout;
    loop {
        match open(Role::Open(POLL_SLICE)) {
            Ok(v) => return Ok(Some(v)),
            Err(_) if Instant::now() < until && !stop.load(Ordering::Relaxed) => {}
            Err(_) if stop.load(Ordering::Relaxed) => return Ok(None),
            Err(e) => return Err(e),
        }
    }
}

/// What the two threads share: the newest sample forwarded, so remote commands can be
/// checked against the current cycle.
#[derive(Debug, Default)]
struct Latest {
    /// Whether a sample was forwarded yet.
    any: AtomicBool,
    cycle: AtomicU64,
    plant_ns: AtomicU64,
    /// The outbound thread is subscribed: from now on, no sample is lost to the network.
    subscribed: AtomicBool,
}

/// Host A's link: running until [`LinkHost::finish`].
pub struct LinkHost {
    stop: Arc<AtomicBool>,
    outbound: Option<JoinHandle<Result<LinkStats, LinkError>>>,
    inbound: Option<JoinHandle<Result<InboundCounts, LinkError>>>,
    references: Option<JoinHandle<Result<ReferenceCounts, LinkError>>>,
    authenticated: bool,
    listening: Vec<String>,
    _loopback: Option<LoopbackFile>,
    _session_file: zenoh::query::Queryable<()>,
    _alive: zenoh::liveliness::LivelinessToken,
    zenoh: zenoh::Session,
}

impl LinkHost {
    /// Starts the link of session `session` (whose run file is `session_toml`), when `cfg`
    /// has one.
    pub fn start(
        session: &str,
        cfg: &SessionConfig,
        session_toml: String,
        secret: Option<LinkSecret>,
    ) -> Result<Option<Self>, LinkError> {
        if cfg.link.kind == LinkKind::None {
            return Ok(None);
        }
        let (z, listening, loopback) = open_host_zenoh(cfg.link.zenoh_config.as_deref(), session)?;
        let keys = LinkKeys::new(session);
        let reply_key = keys.session_file();
        let session_toml = link::seal_session_file(secret.as_ref(), session, &session_toml);
        let session_file = z
            .declare_queryable(keys.session_file())
            .callback(move |q| {
                // A reader that went away gets no answer; nothing else to do.
                let _ = q.reply(reply_key.clone(), session_toml.clone()).wait();
            })
            .wait()
            .map_err(LinkError::zenoh_err("declare the session file"))?;
        let alive = z
            .liveliness()
            .declare_token(keys.alive())
            .wait()
            .map_err(LinkError::zenoh_err("declare the liveliness token"))?;
        let stop = Arc::new(AtomicBool::new(false));
        let latest = Arc::new(Latest::default());
        let pace_ns = outbound_pace_ns(cfg);
        let outbound = {
            let (session, z, stop, latest) = (
                session.to_string(),
                z.clone(),
                Arc::clone(&stop),
                Arc::clone(&latest),
            );
            let rate_hz = cfg.rate_hz;
            let sealer = Sealer::new(secret.clone(), &session);
            std::thread::Builder::new()
                .name("link-out".into())
                .spawn(move || outbound(&session, rate_hz, pace_ns, &z, &stop, &latest, sealer))
                .map_err(|e| LinkError::Transport(TransportError::new("start link thread", e)))?
        };
        let remote = cfg.link.remote_mask();
        let takeover = takeover_after(cfg);
        let inbound = (remote != 0)
            .then(|| {
                let (session, z, stop, latest) = (
                    session.to_string(),
                    z.clone(),
                    Arc::clone(&stop),
                    Arc::clone(&latest),
                );
                let opener = Opener::new(secret.clone(), &session);
                std::thread::Builder::new()
                    .name("link-in".into())
                    .spawn(move || inbound(&session, remote, takeover, &z, &stop, &latest, opener))
                    .map_err(|e| LinkError::Transport(TransportError::new("start link thread", e)))
            })
            .transpose()?;
        let references = (cfg.trajectory.reference == ReferenceSource::Service)
            .then(|| {
                let (session, z, stop) = (session.to_string(), z.clone(), Arc::clone(&stop));
                let opener = Opener::new(secret.clone(), &session);
                std::thread::Builder::new()
                    .name("link-ref".into())
                    .spawn(move || references_in(&session, &z, &stop, opener))
                    .map_err(|e| LinkError::Transport(TransportError::new("start link thread", e)))
            })
            .transpose()?;
        Ok(Some(Self {
            stop,
            outbound: Some(outbound),
            inbound,
            references,
            authenticated: secret.is_some(),
            listening,
            _loopback: loopback,
            _session_file: session_file,
            _alive: alive,
            zenoh: z,
        }))
    }

    /// Whether the outbound thread has ended (it does after the plant's last sample).
    pub fn is_finished(&self) -> bool {
        self.outbound.as_ref().is_none_or(JoinHandle::is_finished)
    }

    /// Stops the link, once the outbound thread has forwarded the plant's last sample or
    /// `grace` has passed, and says what it carried.
    pub fn finish(mut self, grace: Duration) -> Result<LinkStats, LinkError> {
        let until = Instant::now() + grace;
        while !self.is_finished() && Instant::now() < until {
            std::thread::sleep(Duration::from_millis(5));
        }
        self.stop.store(true, Ordering::Relaxed);
        let mut stats = match self.outbound.take().map(JoinHandle::join) {
            Some(Ok(r)) => r?,
            _ => LinkStats::default(),
        };
        if let Some(Ok(r)) = self.inbound.take().map(JoinHandle::join) {
            let counts = r?;
            stats.remote_accepted = counts.accepted;
            stats.remote_refused = counts.refused;
            stats.remote_forged = counts.forged;
            stats.remote_replayed = counts.replayed;
            stats.refused_takeovers = counts.refused_takeovers;
            stats.takeovers = counts.takeovers;
        }
        if let Some(Ok(r)) = self.references.take().map(JoinHandle::join) {
            let counts = r?;
            stats.references_forwarded = counts.forwarded;
            stats.references_refused = counts.forged + counts.replayed + counts.malformed;
        }
        stats.authenticated = self.authenticated;
        stats.listening = std::mem::take(&mut self.listening);
        stats.kind = "zenoh".into();
        // Frames in flight get out before the session closes.
        let _ = self.zenoh.close().wait();
        Ok(stats)
    }
}

impl Drop for LinkHost {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// The outbound thread's wake-up interval when the clock paces it above 1 kHz (ns): a
/// sample's frame waits at most this long for its batch.
const LINK_PACE_NS: u64 = 1_000_000;

/// How the outbound thread wakes: `None`, on each of the plant's sample notifications; or
/// every so many ns by the clock. The clock paces it where the plant notifies no reader (a
/// spinning session, or lockstep on a shared core), and above 1 kHz: a reader woken per
/// sample costs the plant one more notification every cycle and the machine a wake-up per
/// cycle on the other core (at 10 kHz on this 2-vCPU host the link then raised host A's misses
/// from 5-38 % to 45-58 %, side by side), while a batch each millisecond keeps every sample
/// and bounds their wait by it.
pub fn outbound_pace_ns(cfg: &SessionConfig) -> Option<u64> {
    let period = cfg.period_ns();
    if !cfg.handoff().samples_notified() {
        Some(period)
    } else if period < LINK_PACE_NS {
        Some(LINK_PACE_NS)
    } else {
        None
    }
}

/// How the outbound thread wakes ([`outbound_pace_ns`]): on the sample notification, with
/// the listener and then its service (dropped in that order), or every so many ns.
enum Wake {
    Event(Box<(EventWait, services::EventService)>),
    Clock(u64),
}

/// The outbound thread: every sample, command and resume message of the session, as frames.
fn outbound(
    session: &str,
    rate_hz: f64,
    pace_ns: Option<u64>,
    z: &zenoh::Session,
    stop: &AtomicBool,
    latest: &Latest,
    mut sealer: Sealer,
) -> Result<LinkStats, LinkError> {
    let mut stats = LinkStats::default();
    let names = ServiceNames::new(session);
    let keys = LinkKeys::new(session);
    let node = services::create_node(&format!("link-{session}"))?;
    let buffer = services::state_buffer(rate_hz);
    let Some(state) = open_waiting(stop, OPEN_TIMEOUT, |role| {
        services::state_service_with_buffer(&node, &names, role, buffer)
    })?
    else {
        return Ok(stats);
    };
    let samples = services::subscriber_with_buffer(&state, buffer)?;
    let command = services::command_service(&node, &names, Role::Open(OPEN_TIMEOUT))?;
    let commands = services::subscriber(&command)?;
    let resume = services::resume_service(&node, &names, Role::Open(OPEN_TIMEOUT))?;
    let resumes = services::subscriber(&resume)?;
    // Paced by the clock, the thread holds no listener: the plant would notify it each cycle.
    let wake = match pace_ns {
        Some(pace) => Wake::Clock(pace),
        None => {
            let svc =
                services::event_service(&node, &names.state_event(), Role::Open(OPEN_TIMEOUT))?;
            Wake::Event(Box::new((EventWait::new(&svc)?, svc)))
        }
    };
    latest.subscribed.store(true, Ordering::Release);
    // Two publishers on the state key: what is queued behind goes batched, the newest at
    // once, which also flushes the batch (one priority, so the order holds).
    let state_now = frame_publisher(z, keys.state(), Stream::Now)?;
    let state_queued = frame_publisher(z, keys.state(), Stream::Queued)?;
    let command_out = frame_publisher(z, keys.command(), Stream::Queued)?;
    let resume_out = frame_publisher(z, keys.resume(), Stream::Now)?;
    let mut last_cycle: Option<u64> = None;
    let mut ended = false;
    let mut put = |publisher: &zenoh::pubsub::Publisher<'static>, frame: &[u8], sent: &mut u64| {
        match publisher.put(sealer.seal(frame)).wait() {
            Ok(()) => *sent += 1,
            Err(_) => stats.put_errors += 1,
        }
    };
    while !ended && !stop.load(Ordering::Relaxed) {
        match &wake {
            Wake::Event(event) => {
                event.0.wait_for(POLL_SLICE, "link: wait for a sample")?;
            }
            Wake::Clock(pace) => sleep_until_ns(monotonic_ns() + pace),
        }
        // Commands first: those of cycle k came before sample k + 1, which flushes them.
        let header = FrameHeader {
            cycle: latest.cycle.load(Ordering::Acquire),
            plant_ns: latest.plant_ns.load(Ordering::Acquire),
            plant_wall_ns: wall_of(latest.plant_ns.load(Ordering::Acquire)),
        };
        let of = |cycle| FrameHeader { cycle, ..header };
        while let Some(c) = commands
            .receive()
            .map_err(|e| TransportError::new("link: receive command", e))?
        {
            let frame = link::encode_command(&c, &of(c.cycle));
            put(&command_out, &frame, &mut stats.command_frames);
        }
        while let Some(r) = resumes
            .receive()
            .map_err(|e| TransportError::new("link: receive resume", e))?
        {
            put(
                &resume_out,
                &link::encode_resume(&r, &of(r.cycle)),
                &mut stats.resume_frames,
            );
        }
        while let Some(s) = samples
            .receive()
            .map_err(|e| TransportError::new("link: receive sample", e))?
        {
            let s = *s;
            if let Some(last) = last_cycle {
                stats.samples_lost += s.cycle.saturating_sub(last + 1);
            }
            last_cycle = Some(s.cycle);
            latest.cycle.store(s.cycle, Ordering::Release);
            latest.plant_ns.store(s.published_ns, Ordering::Release);
            latest.any.store(true, Ordering::Release);
            let frame = link::encode_state(&s, wall_of(s.published_ns));
            // Behind (more samples queued): batch; the newest goes at once.
            let behind = samples.has_samples().unwrap_or(false);
            let publisher = if behind { &state_queued } else { &state_now };
            put(publisher, &frame, &mut stats.state_frames);
            ended |= s.flags & (SAMPLE_FINAL | SAMPLE_INTERRUPTED) != 0;
        }
    }
    Ok(stats)
}

/// A port of the plant's command service.
type CommandPublisher = Publisher<ipc::Service, JointCommand, ()>;

/// Whether a remote joint's message may go to the plant: a well-formed frame for a remote
/// joint, a handshake or a voltage with finite values for the cycle the plant published last.
pub fn admit_remote(bytes: &[u8], remote: u32, current_cycle: Option<u64>) -> Option<JointCommand> {
    let (_, c) = link::decode_command(bytes)?;
    let j = c.joint as usize;
    if j >= JOINTS || remote & (1 << j) == 0 {
        return None;
    }
    match c.kind()? {
        CommandKind::Ready | CommandKind::Rejoin => Some(c),
        CommandKind::Voltage => {
            let finite = c.voltage_v.is_finite()
                && c.f_hat_v.is_finite()
                && c.adaptive_parameters.iter().all(|p| p.is_finite());
            (finite && current_cycle == Some(c.cycle)).then_some(c)
        }
    }
}

/// What the inbound thread let through and kept out.
#[derive(Debug, Default, Clone)]
struct InboundCounts {
    accepted: u64,
    refused: u64,
    forged: u64,
    replayed: u64,
    refused_takeovers: u64,
    takeovers: Vec<Takeover>,
}

/// What the reference thread did with the frames it received.
#[derive(Debug, Default)]
struct ReferenceCounts {
    forwarded: u64,
    forged: u64,
    replayed: u64,
    malformed: u64,
}

/// An external reference from the network (`trajectory.reference = "service"` with a link):
/// each frame on [`LinkKeys::reference`] with the session secret's tag and a counter above
/// the last (a recorded frame sent again is refused) and well formed is published on the
/// plant's reference service, where the plant judges the point as it judges a local one.
fn references_in(
    session: &str,
    z: &zenoh::Session,
    stop: &AtomicBool,
    mut opener: Opener,
) -> Result<ReferenceCounts, LinkError> {
    let names = ServiceNames::new(session);
    let keys = LinkKeys::new(session);
    let node = services::create_node(&format!("link-ref-{session}"))?;
    let Some(service) = open_waiting(stop, OPEN_TIMEOUT, |role| {
        services::reference_service(&node, &names, role)
    })?
    else {
        return Ok(ReferenceCounts::default());
    };
    let publisher = services::publisher(&service)?;
    let inbox = z
        .declare_subscriber(keys.reference())
        .with(zenoh::handlers::FifoChannel::new(INBOX))
        .wait()
        .map_err(LinkError::zenoh_err("subscribe to reference points"))?;
    let mut n = ReferenceCounts::default();
    while !stop.load(Ordering::Relaxed) {
        let sample = match inbox.recv_timeout(POLL_SLICE) {
            Ok(Some(s)) => s,
            Ok(None) => continue,
            Err(_) => break,
        };
        let bytes = sample.payload().to_bytes();
        // One lane: the points of a reference are one stream, whoever sends them.
        let frame = match opener.open(&bytes, |_| 0) {
            Ok(f) => f,
            Err(Refused::Forged) => {
                n.forged += 1;
                continue;
            }
            Err(Refused::Replayed) => {
                n.replayed += 1;
                continue;
            }
        };
        let Some(point) = link::decode_reference(frame) else {
            n.malformed += 1;
            continue;
        };
        publisher
            .send_copy(point)
            .map_err(|e| TransportError::new("link: send reference point", e))?;
        n.forwarded += 1;
    }
    Ok(n)
}

/// Shortest silence of a remote joint's bound controller before another process may take
/// the joint: lockstep cycles can pass much faster than their period, and a network pause
/// of a live controller must not pass for its death.
const TAKEOVER_FLOOR: Duration = Duration::from_millis(50);

/// How long a remote joint's bound controller must have been silent before a handshake of
/// another process takes the joint over: the plant's watchdog time
/// (`plant.watchdog_periods` periods), and at least [`TAKEOVER_FLOOR`].
pub fn takeover_after(cfg: &SessionConfig) -> Duration {
    let watchdog = Duration::from_secs_f64(f64::from(cfg.plant.watchdog_periods) / cfg.rate_hz);
    watchdog.max(TAKEOVER_FLOOR)
}

/// A remote joint's controller process as host A knows it.
struct Bound {
    /// Its pid on its host, from the handshake that bound it.
    pid: u32,
    /// The port its messages reach the plant through.
    publisher: CommandPublisher,
    /// When a message of it last came.
    heard: Instant,
    /// The counter of its last frame: an older one is a replay.
    counter: u64,
}

/// Former controller processes of a joint whose frames host A still recognises as replays.
const RETIRED: usize = 8;

/// The inbound thread: remote joints' commands and handshakes, their tags checked
/// (`opener`) and then their contents, into the plant's command service as this process's
/// own (the plant binds remote joints to the supervisor).
fn inbound(
    session: &str,
    remote: u32,
    takeover_after: Duration,
    z: &zenoh::Session,
    stop: &AtomicBool,
    latest: &Latest,
    opener: Opener,
) -> Result<InboundCounts, LinkError> {
    let names = ServiceNames::new(session);
    let keys = LinkKeys::new(session);
    let node = services::create_node(&format!("link-in-{session}"))?;
    let Some(command) = open_waiting(stop, OPEN_TIMEOUT, |role| {
        services::command_service(&node, &names, role)
    })?
    else {
        return Ok(InboundCounts::default());
    };
    // One publisher per remote controller process and joint: the plant binds a joint to a
    // publisher, so a restarted controller on host B (a new pid) must reach it through a
    // new one, to be answered with the joint's record as a local one would be. The joint
    // stays with the process that completed its handshake while that one is heard from.
    let mut bound: [Option<Bound>; JOINTS] = std::array::from_fn(|_| None);
    // The processes each joint was bound to before, with their last counters.
    let mut retired = [[(0u32, u64::MAX); RETIRED]; JOINTS];
    let command_event =
        services::event_service(&node, &names.command_event(), Role::Open(OPEN_TIMEOUT))?;
    let notifier = services::notifier(&command_event)?;
    let inbox = z
        .declare_subscriber(keys.remote_command())
        .with(zenoh::handlers::FifoChannel::new(INBOX))
        .wait()
        .map_err(LinkError::zenoh_err("subscribe to remote commands"))?;
    // A handshake passed before the outbound side subscribed could start the plant with
    // samples nobody forwards.
    while !latest.subscribed.load(Ordering::Acquire) && !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(1));
    }
    let pid = std::process::id();
    let mut n = InboundCounts::default();
    while !stop.load(Ordering::Relaxed) {
        let sample = match inbox.recv_timeout(POLL_SLICE) {
            Ok(Some(s)) => s,
            Ok(None) => continue,
            Err(_) => break,
        };
        let current = latest
            .any
            .load(Ordering::Acquire)
            .then(|| latest.cycle.load(Ordering::Acquire));
        let bytes = sample.payload().to_bytes();
        // Ordered per sender below, not per joint: two senders' counters (two joining
        // hosts, their clocks apart) say nothing about each other.
        let Some((frame, counter)) = opener.authentic(&bytes) else {
            n.forged += 1;
            continue;
        };
        let Some(mut c) = admit_remote(frame, remote, current) else {
            n.refused += 1;
            continue;
        };
        let j = c.joint as usize;
        let handshake = c.kind() != Some(CommandKind::Voltage);
        let now = Instant::now();
        let ordered = opener.authenticates();
        let slot = &mut bound[j];
        let replayed = match slot {
            Some(b) if b.pid == c.pid => ordered && counter <= b.counter,
            _ => {
                ordered
                    && retired[j]
                        .iter()
                        .any(|&(p, last)| p == c.pid && counter <= last)
            }
        };
        if replayed {
            n.replayed += 1;
            continue;
        }
        match slot {
            Some(b) if b.pid == c.pid => {
                b.heard = now;
                b.counter = counter;
            }
            // Another process while the bound one still speaks: not a restart of it.
            Some(b) if handshake && now.duration_since(b.heard) < takeover_after => {
                n.refused_takeovers += 1;
                continue;
            }
            // A new controller process announces itself: a new port for it.
            _ if handshake => {
                if let Some(old) = slot.as_ref() {
                    // Its frames, sent again, must not bind the joint back to it.
                    retired[j].rotate_right(1);
                    retired[j][0] = (old.pid, old.counter);
                    if n.takeovers.len() < MAX_TAKEOVERS {
                        n.takeovers.push(Takeover {
                            joint: j + 1,
                            cycle: current.unwrap_or(0),
                            old_pid: old.pid,
                            new_pid: c.pid,
                            silent_ms: now.duration_since(old.heard).as_millis() as u64,
                        });
                    }
                }
                *slot = Some(Bound {
                    pid: c.pid,
                    publisher: services::publisher(&command)?,
                    heard: now,
                    counter,
                });
            }
            // Voltages from a process that has not (or no longer) said Ready.
            _ => {
                n.refused += 1;
                continue;
            }
        }
        let Some(Bound { publisher, .. }) = slot.as_ref() else {
            continue;
        };
        c.pid = pid;
        publisher
            .send_copy(c)
            .map_err(|e| TransportError::new("link: send remote command", e))?;
        notifier
            .notify()
            .map_err(|e| TransportError::new("link: notify remote command", e))?;
        n.accepted += 1;
    }
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn voltage(joint: u32, cycle: u64, v: f64) -> Vec<u8> {
        let c = JointCommand {
            cycle,
            joint,
            voltage_v: v,
            ..Default::default()
        };
        link::encode_command(&c, &FrameHeader::default()).to_vec()
    }

    #[test]
    fn remote_commands_are_checked_on_arrival() {
        let remote = 0b010; // joint 2
        assert!(admit_remote(&voltage(1, 7, 1.0), remote, Some(7)).is_some());
        // Another joint, another cycle, no cycle yet, a non-finite voltage, garbage.
        assert!(admit_remote(&voltage(0, 7, 1.0), remote, Some(7)).is_none());
        assert!(admit_remote(&voltage(1, 6, 1.0), remote, Some(7)).is_none());
        assert!(admit_remote(&voltage(1, 0, 1.0), remote, None).is_none());
        assert!(admit_remote(&voltage(1, 7, f64::NAN), remote, Some(7)).is_none());
        assert!(admit_remote(&[1, 2, 3], remote, Some(7)).is_none());
        // A handshake needs no cycle.
        let ready = JointCommand::ready(1, 5);
        let frame = link::encode_command(&ready, &FrameHeader::default());
        assert!(admit_remote(&frame, remote, None).is_some());
        // An unknown kind.
        let odd = JointCommand { kind: 9, ..ready };
        let frame = link::encode_command(&odd, &FrameHeader::default());
        assert!(admit_remote(&frame, remote, None).is_none());
    }
}
