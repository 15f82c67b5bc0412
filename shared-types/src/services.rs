//! iceoryx2 services of one session and the settings they are created with.
//!
//! Every name carries the session id, so two sessions on one machine never cross. iceoryx2's
//! defaults (2 publishers, buffer 2, history 0) do not fit this stack: three controller
//! processes publish commands, each cycle brings one command per joint, and a restarted or
//! monitoring process must be able to join; the limits below say why each is what it is.

use crate::messages::{JointCommand, JointResume, PlantSample, ReferencePoint};
use crate::os::{monotonic_ns, DeadlineWait, Woken};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::EventOpenError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use iceoryx2_bb_posix::unique_system_id::UniqueSystemId;
use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

/// Prefix of every service name of the stack.
pub const SERVICE_PREFIX: &str = "nafc_stack";

/// Command publishers: three per-joint controllers plus room for restarted ones whose dead
/// predecessors are not cleaned up yet.
pub const MAX_COMMAND_PUBLISHERS: usize = 12;
/// Sample subscribers: three controllers, the supervisor's progress view, restarts and monitors.
pub const MAX_STATE_SUBSCRIBERS: usize = 16;
/// Commands the plant can have queued: three per cycle, plus handshakes and late ones; the
/// plant drains its queue every cycle, so this bounds nothing in steady state.
pub const COMMAND_BUFFER: usize = 32;
/// Samples the session's own readers (controllers, the supervisor's view) queue: in lockstep
/// only one is ever outstanding, and in real time a late controller only needs the newest.
pub const STATE_BUFFER: usize = 4;
/// Wall time of samples a subscriber may have queued (s): a monitor or `iox2 service record`
/// that polls every few milliseconds loses nothing, and safe overflow drops the oldest, so a
/// stalled reader never blocks the plant.
pub const READER_WINDOW_S: f64 = 0.05;

/// The sample service's deepest subscriber buffer for a session at `rate_hz`:
/// [`READER_WINDOW_S`] of samples, at least [`STATE_BUFFER`].
pub fn state_buffer(rate_hz: f64) -> usize {
    ((rate_hz * READER_WINDOW_S).ceil() as usize).max(STATE_BUFFER)
}
/// Real time starts once every controller has answered cycle 0, or after this long. That first
/// exchange opens the controllers' last iceoryx2 connections and touches pages and code for
/// the first time (a page fault costs about 30 us on the project's VM): timed, it cost most
/// sessions at 10 kHz their first 1 to 7 deadlines. A controller that does not answer within
/// it misses cycle 0 as it would any other.
pub const FIRST_EXCHANGE_TIMEOUT: Duration = Duration::from_millis(100);
/// Longest a blocking wait of a loop lasts before it re-checks its stop flag and clock.
pub const WAIT_SLICE: Duration = Duration::from_millis(50);
/// Nodes that may share a service (processes, restarts, monitors).
pub const MAX_NODES: usize = 32;

/// Failure to set up or use the session's iceoryx2 ports.
#[derive(Debug, thiserror::Error)]
#[error("iceoryx2: {what}: {source}")]
pub struct TransportError {
    /// What was being done.
    pub what: String,
    /// What iceoryx2 (or the OS, for the event waiter) said.
    #[source]
    pub source: BoxedError,
}

/// An error of iceoryx2 or the OS, kept whole as the source of a [`TransportError`].
pub type BoxedError = Box<dyn std::error::Error + Send + Sync + 'static>;

impl TransportError {
    /// Wraps an iceoryx2 error.
    pub fn new(what: impl Into<String>, source: impl Into<BoxedError>) -> Self {
        Self {
            what: what.into(),
            source: source.into(),
        }
    }
}

/// The names of one session's services.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    /// The session id.
    pub session: String,
}

impl ServiceNames {
    /// Names for session `session`.
    pub fn new(session: &str) -> Self {
        Self {
            session: session.to_string(),
        }
    }

    /// Pub/sub of [`PlantSample`].
    pub fn state(&self) -> String {
        format!("{SERVICE_PREFIX}/{}/state", self.session)
    }

    /// Pub/sub of [`JointCommand`].
    pub fn command(&self) -> String {
        format!("{SERVICE_PREFIX}/{}/command", self.session)
    }

    /// Pub/sub of [`JointResume`], the plant's answer to a restarted controller.
    pub fn resume(&self) -> String {
        format!("{SERVICE_PREFIX}/{}/resume", self.session)
    }

    /// Event: a sample was published.
    pub fn state_event(&self) -> String {
        format!("{SERVICE_PREFIX}/{}/state_event", self.session)
    }

    /// Event: a command was published.
    pub fn command_event(&self) -> String {
        format!("{SERVICE_PREFIX}/{}/command_event", self.session)
    }

    /// Pub/sub of [`ReferencePoint`]: an external reference into the session (only with
    /// `trajectory.reference = "service"`).
    pub fn reference(&self) -> String {
        format!("{SERVICE_PREFIX}/{}/reference", self.session)
    }
}

impl ServiceNames {
    /// Whether every service of the session exists now (the plant has created them), as
    /// iceoryx2's own registry says; an error reading it is taken as not yet.
    pub fn all_exist(&self) -> bool {
        use iceoryx2::service::messaging_pattern::MessagingPattern;
        if before_iceoryx2(iceoryx2_config()).is_err() {
            return false;
        }
        let pub_sub = [self.state(), self.command(), self.resume()];
        let events = [self.state_event(), self.command_event()];
        let exists = |name: &str, pattern| {
            service_name(name).is_ok_and(|n| {
                <ipc::Service as iceoryx2::service::Service>::does_exist(
                    &n,
                    iceoryx2_config(),
                    pattern,
                )
                .unwrap_or(false)
            })
        };
        pub_sub
            .iter()
            .all(|n| exists(n, MessagingPattern::PublishSubscribe))
            && events.iter().all(|n| exists(n, MessagingPattern::Event))
    }
}

/// Whether a process creates the session's services (the plant) or opens them (the others).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// Create; fail if they exist (a session id must be unique).
    Create,
    /// Open, waiting for the creator until the timeout.
    Open(Duration),
}

/// iceoryx2's configuration for every process of the stack: its defaults, built in code.
/// iceoryx2 would otherwise read `./config/iceoryx2.toml` of the working directory (or the
/// user's or the system's file), so a stray file could move a session's root path and prefix
/// away from its peers and from the cleanup.
pub fn iceoryx2_config() -> &'static Config {
    CONFIG.get_or_init(|| domain_config(None))
}

static CONFIG: OnceLock<Config> = OnceLock::new();

/// The folder of the user's folder ([`crate::user_files`]) that holds iceoryx2's root
/// paths: this user's sessions' node and service files are there, where no other user can
/// reach, block or delete them (a shared `/tmp/iceoryx2` let whoever made it first do all
/// three, and locked everyone else out).
pub const IOX2_FOLDER: &str = "iox2";

/// The folder of `domain`'s iceoryx2 files within the user's folder: [`IOX2_FOLDER`] for
/// the default domain, `IOX2_FOLDER/domains/<domain>` for the others.
pub fn domain_folder(domain: Option<&str>) -> PathBuf {
    let base = PathBuf::from(IOX2_FOLDER);
    match domain {
        None => base,
        Some(d) => base.join("domains").join(d),
    }
}

/// iceoryx2's file prefix of `domain` for this user: `iox2_u<euid>_` (and `<domain>_` after
/// it), so that shared memory in `/dev/shm`, which every user shares, never clashes with
/// another user's, nor one domain's with another's.
pub fn domain_prefix(domain: Option<&str>) -> String {
    // SAFETY: geteuid has no preconditions and cannot fail.
    let uid = unsafe { libc::geteuid() };
    match domain {
        None => format!("iox2_u{uid}_"),
        Some(d) => format!("iox2_u{uid}_{d}_"),
    }
}

/// iceoryx2's configuration of `domain` (validated with
/// [`crate::config::validate_domain`]): its defaults, with this user's file prefix
/// ([`domain_prefix`]) and the root path [`domain_folder`] in the user's folder, so that
/// nothing, neither a service, a node nor a shared-memory file, is seen from another domain
/// or another user. `None` is the default domain.
pub fn domain_config(domain: Option<&str>) -> Config {
    let mut cfg = Config::default();
    let root = crate::user_files::user_root().join(domain_folder(domain));
    // Both are checked names: ASCII letters, digits, '-' and '_' (and the user's folder).
    if let Ok(prefix) = FileName::new(domain_prefix(domain).as_bytes()) {
        cfg.global.prefix = prefix;
    }
    if let Ok(root) = iceoryx2::prelude::Path::new(format!("{}/", root.display()).as_bytes()) {
        cfg.global.set_root_path(&root);
    }
    cfg
}

/// The settings that put iceoryx2's own tools (the `iox2` CLI, another program) in the
/// stack's `domain` for this user: a `config/iceoryx2.toml` of the directory they run in,
/// with the prefix and root path of [`domain_config`] (the rest stays iceoryx2's default).
pub fn iceoryx2_toml(domain: Option<&str>) -> String {
    let cfg = domain_config(domain);
    format!(
        "# iceoryx2 settings of the nafc stack's domain {} for uid {}: save as config/iceoryx2.toml\n# in the directory where iox2 runs.\n[global]\nroot-path = {:?}\nprefix = {:?}\n",
        domain.unwrap_or("(default)"),
        // SAFETY: geteuid has no preconditions and cannot fail.
        unsafe { libc::geteuid() },
        cfg.global.root_path().to_string(),
        cfg.global.prefix.to_string(),
    )
}

/// Puts this process in `domain` (none: the default one). It must come before the process's
/// first node; a second, different choice is refused, since the nodes already made are in
/// the first domain.
pub fn select_domain(domain: Option<&str>) -> Result<(), TransportError> {
    let wanted = domain_config(domain);
    let chosen = CONFIG.get_or_init(|| wanted.clone());
    if chosen.global.prefix == wanted.global.prefix
        && chosen.global.root_path() == wanted.global.root_path()
    {
        Ok(())
    } else {
        Err(TransportError::new(
            format!("select domain {domain:?}"),
            "this process is already in another iceoryx2 domain",
        ))
    }
}

/// A node of this stack; iceoryx2's own signal handling is off, the processes handle signals.
pub fn create_node(name: &str) -> Result<Node<ipc::Service>, TransportError> {
    before_iceoryx2(iceoryx2_config())?;
    let node_name: NodeName = name
        .try_into()
        .map_err(|e| TransportError::new(format!("node name {name:?}"), e))?;
    NodeBuilder::new()
        .name(&node_name)
        .config(iceoryx2_config())
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| TransportError::new("create node", e))
}

/// What comes before the stack asks iceoryx2 to make a node or to list nodes or services:
/// the root path is made 0700 in the user's folder, or refused if someone else could change
/// it; iceoryx2's log is quiet (it warns on stderr that it found no config file, which is
/// expected here; `IOX2_LOG_LEVEL` still overrides), and the half-made segments that would
/// hang those calls are gone ([`remove_half_made_segments`]).
fn before_iceoryx2(cfg: &Config) -> Result<(), TransportError> {
    set_log_level_from_env_or(LogLevel::Error);
    prepare_folder(cfg).map_err(|e| TransportError::new("prepare iceoryx2's folder", e))?;
    remove_half_made_segments(cfg);
    Ok(())
}

/// Longest path a Unix socket may have (`sun_path` holds 108 bytes with its terminating
/// zero): iceoryx2's event listeners are sockets in the root path.
const SOCKET_PATH_MAX: usize = 107;

/// Digits of the ids iceoryx2 names a socket by: a `UniqueSystemId` as a u128 whose top 32
/// bits are the process's count of ids made so far, so 32 digits hold a process's first
/// 1,262 ids (a session's processes make a few dozen each).
const SOCKET_ID_DIGITS: usize = 32;

/// Makes (0700) or checks this process's iceoryx2 root path in the user's folder, and that
/// iceoryx2's sockets fit in it: a long `$XDG_RUNTIME_DIR` or domain name would otherwise
/// fail later, in the plant, as "create listener: ResourceCreationFailed".
pub fn prepare_iceoryx2_folder() -> Result<PathBuf, crate::user_files::UserDirError> {
    prepare_folder(iceoryx2_config())
}

fn prepare_folder(cfg: &Config) -> Result<PathBuf, crate::user_files::UserDirError> {
    let root = PathBuf::from(cfg.global.root_path().to_string());
    let socket = root.as_os_str().len()
        + cfg.global.prefix.to_string().len()
        + SOCKET_ID_DIGITS
        + ".event".len();
    if socket > SOCKET_PATH_MAX {
        return Err(crate::user_files::UserDirError::TooLong {
            path: root,
            bytes: socket,
            max: SOCKET_PATH_MAX,
        });
    }
    match root.strip_prefix(crate::user_files::user_root()) {
        Ok(sub) => crate::user_files::private_dir(sub),
        Err(_) => Ok(root),
    }
}

fn service_name(name: &str) -> Result<ServiceName, TransportError> {
    name.try_into()
        .map_err(|e| TransportError::new(format!("service name {name:?}"), e))
}

/// One failed attempt to create or open a service: whether waiting can heal it (the creator
/// has not made the service yet, or is making it now), and what iceoryx2 said.
struct Attempt {
    heals: bool,
    source: BoxedError,
}

impl Attempt {
    fn pub_sub(e: PublishSubscribeOpenError) -> Self {
        use PublishSubscribeOpenError as E;
        Self {
            heals: matches!(e, E::DoesNotExist | E::HangsInCreation | E::Interrupt),
            source: e.into(),
        }
    }

    fn event(e: EventOpenError) -> Self {
        use EventOpenError as E;
        Self {
            heals: matches!(e, E::DoesNotExist | E::HangsInCreation | E::Interrupt),
            source: e.into(),
        }
    }

    fn fails(e: impl Into<BoxedError>) -> Self {
        Self {
            heals: false,
            source: e.into(),
        }
    }
}

/// Retries `attempt` while what failed can heal and the role's timeout allows (opening
/// waits for the creator); a service that exists but does not match (another payload type,
/// fewer ports or a smaller buffer than asked for) fails at once, saying what mismatched.
fn with_retry<T>(
    role: Role,
    what: &str,
    mut attempt: impl FnMut() -> Result<T, Attempt>,
) -> Result<T, TransportError> {
    let deadline = match role {
        Role::Create => Instant::now(),
        Role::Open(timeout) => Instant::now() + timeout,
    };
    loop {
        match attempt() {
            Ok(v) => return Ok(v),
            Err(e) if e.heals && Instant::now() < deadline => {
                std::thread::sleep(Duration::from_millis(5))
            }
            Err(e) => return Err(TransportError::new(what, e.source)),
        }
    }
}

/// The sample service.
pub type StateService = publish_subscribe::PortFactory<ipc::Service, PlantSample, ()>;
/// The command service.
pub type CommandService = publish_subscribe::PortFactory<ipc::Service, JointCommand, ()>;
/// An event service.
pub type EventService = event::PortFactory<ipc::Service>;

/// The sample service of a session, created with the deepest subscriber buffer
/// [`STATE_BUFFER`]; see [`state_service_with_buffer`].
pub fn state_service(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    role: Role,
) -> Result<StateService, TransportError> {
    state_service_with_buffer(node, names, role, STATE_BUFFER)
}

/// The sample service of a session, whose subscribers may queue up to `buffer` samples (the
/// plant creates it with [`state_buffer`]; an opener asks for at least `buffer`).
pub fn state_service_with_buffer(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    role: Role,
    buffer: usize,
) -> Result<StateService, TransportError> {
    let shape = PubSubShape {
        publishers: 1,
        subscribers: MAX_STATE_SUBSCRIBERS,
        buffer,
    };
    pub_sub_service(node, &names.state(), role, shape)
}

/// The command service of a session.
pub fn command_service(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    role: Role,
) -> Result<CommandService, TransportError> {
    let shape = PubSubShape {
        publishers: MAX_COMMAND_PUBLISHERS,
        subscribers: 4,
        buffer: COMMAND_BUFFER,
    };
    pub_sub_service(node, &names.command(), role, shape)
}

/// The resume service: few messages, each answering one Ready, so a small buffer does.
pub type ResumeService = publish_subscribe::PortFactory<ipc::Service, JointResume, ()>;

/// The resume service of a session.
pub fn resume_service(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    role: Role,
) -> Result<ResumeService, TransportError> {
    let shape = PubSubShape {
        publishers: 1,
        subscribers: MAX_STATE_SUBSCRIBERS,
        buffer: 8,
    };
    pub_sub_service(node, &names.resume(), role, shape)
}

/// The reference service: points of an external reference ([`ReferencePoint`]).
pub type ReferenceService = publish_subscribe::PortFactory<ipc::Service, ReferencePoint, ()>;

/// Publishers a reference service admits: the reference's source, and one to take over.
pub const MAX_REFERENCE_PUBLISHERS: usize = 4;

/// Points the plant's reference subscriber queues between two cycles, and the most it takes
/// at the start of each: beyond them in one period the oldest go (safe overflow), uncounted.
pub const REFERENCE_BUFFER: usize = 64;

/// The reference service of a session.
pub fn reference_service(
    node: &Node<ipc::Service>,
    names: &ServiceNames,
    role: Role,
) -> Result<ReferenceService, TransportError> {
    let shape = PubSubShape {
        publishers: MAX_REFERENCE_PUBLISHERS,
        subscribers: 4,
        buffer: REFERENCE_BUFFER,
    };
    pub_sub_service(node, &names.reference(), role, shape)
}

/// The three numbers in which the session's publish-subscribe services differ.
struct PubSubShape {
    publishers: usize,
    subscribers: usize,
    /// The deepest subscriber buffer.
    buffer: usize,
}

/// A publish-subscribe service of the session: no history, and safe overflow, so that a slow
/// or dead reader (a dead plant, for a controller's commands) never blocks a sender.
fn pub_sub_service<T: std::fmt::Debug + ZeroCopySend>(
    node: &Node<ipc::Service>,
    name: &str,
    role: Role,
    shape: PubSubShape,
) -> Result<publish_subscribe::PortFactory<ipc::Service, T, ()>, TransportError> {
    let sname = service_name(name)?;
    with_retry(role, &format!("{} service {name}", verb(role)), || {
        let b = node
            .service_builder(&sname)
            .publish_subscribe::<T>()
            .max_publishers(shape.publishers)
            .max_subscribers(shape.subscribers)
            .max_nodes(MAX_NODES)
            .subscriber_max_buffer_size(shape.buffer)
            .history_size(0)
            .enable_safe_overflow(true);
        match role {
            Role::Create => b.create().map_err(Attempt::fails),
            Role::Open(_) => b.open().map_err(Attempt::pub_sub),
        }
    })
}

/// The greatest event id a session's event services carry. Every notification is the
/// default id 0, and a listener's drain visits every id up to this one: iceoryx2's default
/// of 255 made the drain about 1.9 us of each controller's 12 us per 10 kHz cycle here.
const EVENT_ID_MAX: usize = 0;

/// An event service of a session (`name` from [`ServiceNames`]).
pub fn event_service(
    node: &Node<ipc::Service>,
    name: &str,
    role: Role,
) -> Result<EventService, TransportError> {
    let sname = service_name(name)?;
    with_retry(role, &format!("{} event {name}", verb(role)), || {
        let b = node
            .service_builder(&sname)
            .event()
            .event_id_max_value(EVENT_ID_MAX)
            .max_notifiers(MAX_COMMAND_PUBLISHERS + 4)
            .max_listeners(MAX_STATE_SUBSCRIBERS)
            .max_nodes(MAX_NODES);
        match role {
            Role::Create => b.create().map_err(Attempt::fails),
            Role::Open(_) => b.open().map_err(Attempt::event),
        }
    })
}

fn verb(role: Role) -> &'static str {
    match role {
        Role::Create => "create",
        Role::Open(_) => "open",
    }
}

/// A publisher that never blocks: with safe overflow the oldest sample of a slow reader goes.
pub fn publisher<T: std::fmt::Debug + ZeroCopySend>(
    svc: &publish_subscribe::PortFactory<ipc::Service, T, ()>,
) -> Result<Publisher<ipc::Service, T, ()>, TransportError> {
    svc.publisher_builder()
        .max_loaned_samples(2)
        .backpressure_strategy(BackpressureStrategy::DiscardData)
        .create()
        .map_err(|e| TransportError::new("create publisher", e))
}

/// A subscriber that queues at most `buffer` samples (the session's own readers need few).
pub fn subscriber_with_buffer<T: std::fmt::Debug + ZeroCopySend>(
    svc: &publish_subscribe::PortFactory<ipc::Service, T, ()>,
    buffer: usize,
) -> Result<Subscriber<ipc::Service, T, ()>, TransportError> {
    svc.subscriber_builder()
        .buffer_size(buffer)
        .create()
        .map_err(|e| TransportError::new("create subscriber", e))
}

/// A subscriber with the service's full buffer.
pub fn subscriber<T: std::fmt::Debug + ZeroCopySend>(
    svc: &publish_subscribe::PortFactory<ipc::Service, T, ()>,
) -> Result<Subscriber<ipc::Service, T, ()>, TransportError> {
    svc.subscriber_builder()
        .create()
        .map_err(|e| TransportError::new("create subscriber", e))
}

/// A notifier on an event service.
pub fn notifier(svc: &EventService) -> Result<Notifier<ipc::Service>, TransportError> {
    svc.notifier_builder()
        .create()
        .map_err(|e| TransportError::new("create notifier", e))
}

/// A listener the loops block on: notifications or an absolute deadline, whichever comes
/// first, with the clock's precision and never unbounded (see [`DeadlineWait`] for why not
/// `Listener::timed_wait`).
pub struct EventWait {
    // The waiter borrows the listener's descriptor, so it goes first.
    deadline: DeadlineWait,
    listener: Listener<ipc::Service>,
}

impl EventWait {
    /// A listener on `svc` and its waiter.
    pub fn new(svc: &EventService) -> Result<Self, TransportError> {
        let listener = listener(svc)?;
        // SAFETY: the descriptor stays open as long as the listener, which this struct owns
        // and drops after the waiter.
        let fd = unsafe { listener.file_descriptor().native_handle() };
        let deadline = DeadlineWait::new(fd).map_err(|e| TransportError::new("event waiter", e))?;
        Ok(Self { deadline, listener })
    }

    /// Blocks until notified or until CLOCK_MONOTONIC reaches `deadline_ns`, then drains the
    /// notifications. A signal is a wake-up like any other: the caller's loop then sees its
    /// stop flag.
    pub fn wait_until(&self, deadline_ns: u64, what: &str) -> Result<Woken, TransportError> {
        let woken = self
            .deadline
            .wait_until(deadline_ns)
            .map_err(|e| TransportError::new(what, e))?;
        self.drain();
        Ok(woken)
    }

    /// [`Self::wait_until`] `timeout` from now.
    pub fn wait_for(&self, timeout: Duration, what: &str) -> Result<Woken, TransportError> {
        self.wait_until(monotonic_ns() + timeout.as_nanos() as u64, what)
    }

    /// Consumes the notifications that have arrived, without blocking.
    pub fn drain(&self) {
        // Its only failures are an interrupt (a wake-up) and an internal error that the next
        // wait reports.
        let _ = self.listener.try_wait(|_| {});
    }
}

/// A listener on an event service.
pub fn listener(svc: &EventService) -> Result<Listener<ipc::Service>, TransportError> {
    svc.listener_builder()
        .create()
        .map_err(|e| TransportError::new("create listener", e))
}

/// Removes what dead nodes of any session left in shared memory; returns (cleaned, failed).
/// iceoryx2 cleans the nodes it sees as dead; what a process killed while iceoryx2 created
/// its node leaves (a node directory without a monitor, or a monitor still in its initial
/// state) iceoryx2 never reports, so those go by [`remove_orphaned_nodes`].
pub fn cleanup_dead_nodes() -> (usize, usize) {
    let cfg = iceoryx2_config();
    if before_iceoryx2(cfg).is_err() {
        // Not this user's folder: nothing of this user's is in it to clean.
        return (0, 0);
    }
    let mut cleaned = 0;
    let mut failed = HashSet::new();
    let mut alive = HashSet::new();
    let _ = Node::<ipc::Service>::list(cfg, |state| {
        let id = state.node_id().value();
        match state {
            NodeState::Dead(view) => match view.try_remove_stale_resources() {
                Ok(_) => cleaned += 1,
                Err(_) => {
                    failed.insert(id);
                }
            },
            NodeState::Alive(_) => {
                alive.insert(id);
            }
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => {}
        }
        CallbackProgression::Continue
    });
    let (removed, not_removed) = remove_orphaned_nodes(cfg, &alive);
    let failed = failed.difference(&removed).count() + not_removed;
    (cleaned + removed.len(), failed)
}

/// Where Linux's `shm_open` keeps shared memory, iceoryx2's segments among it.
const SHM_DIR: &str = "/dev/shm";

/// Removes the shared-memory segments of this user that iceoryx2 began to make and never
/// finished, because their maker was killed in between: iceoryx2 makes a segment write-only
/// and grants read only once it is initialised, and a maker holds it open or mapped
/// throughout, so a write-only segment that no process holds is one nobody will finish.
/// iceoryx2 0.10 waits forever on such a segment of zero size (`posix_shared_memory`'s open
/// retries an empty mapping without its timeout), so a dead node's cleanup, which every new
/// node runs, hung every later process of the machine. Returns how many were removed.
pub fn remove_half_made_segments(cfg: &Config) -> usize {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let prefix = cfg.global.prefix.to_string();
    let Ok(entries) = std::fs::read_dir(SHM_DIR) else {
        return 0;
    };
    // SAFETY: geteuid has no preconditions.
    let uid = unsafe { libc::geteuid() };
    let write_only = |p: &Path| {
        std::fs::symlink_metadata(p)
            .is_ok_and(|m| m.is_file() && m.uid() == uid && m.permissions().mode() & 0o400 == 0)
    };
    let half_made: HashSet<PathBuf> = entries
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
        .map(|e| e.path())
        .filter(|p| write_only(p))
        .collect();
    if half_made.is_empty() {
        return 0;
    }
    let in_use = crate::os::files_in_use(&half_made);
    // Checked again: one whose maker finished it while the processes were read is readable
    // now, and stays.
    half_made
        .difference(&in_use)
        .filter(|p| write_only(p) && std::fs::remove_file(p).is_ok())
        .count()
}

/// The process id and the creation time (seconds of CLOCK_MONOTONIC) that an iceoryx2 node
/// id carries: iceoryx2 makes node ids from them (`UniqueSystemId`), so the creator of a
/// half-made node, which has no monitor to ask, can still be found.
pub fn node_creator(node_id: u128) -> (u32, u64) {
    let id = UniqueSystemId::from(node_id);
    (id.pid().value() as u32, id.creation_time().seconds())
}

/// Whether the process that created node `node_id` still runs: its pid exists and started
/// no later than the node (else the pid was reused).
fn node_creator_alive(node_id: u128) -> bool {
    let (pid, created_s) = node_creator(node_id);
    let Ok(pid) = libc::pid_t::try_from(pid) else {
        return false;
    };
    // SAFETY: signal 0 only checks for existence.
    let exists = unsafe { libc::kill(pid, 0) } == 0
        || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM);
    if !exists {
        return false;
    }
    // Field 22 of /proc/PID/stat, the start in clock ticks since boot; unreadable, it counts
    // as the node's creator.
    let started_s = std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|stat| {
            let (_, rest) = stat.rsplit_once(')')?;
            rest.split_whitespace().nth(19)?.parse::<u64>().ok()
        })
        .map(|ticks| {
            // SAFETY: sysconf has no preconditions.
            let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) }.max(1) as u64;
            ticks / hz
        });
    // Two seconds of slack for the two clocks' rounding.
    started_s.is_none_or(|s| s <= created_s + 2)
}

/// Whether this process sees other pids than the host's (a pid namespace): iceoryx2 puts
/// host pids into node ids, which it then could not check.
fn in_pid_namespace() -> bool {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("NSpid:"))
                .map(|l| l.split_whitespace().count() > 2)
        })
        .unwrap_or(true)
}

/// Removes the files of every node in iceoryx2's node directory that is not alive and
/// whose creating process is gone: half-made nodes (a directory with only its details, or
/// nothing, or monitor files in their initial state) and dead nodes whose cleanup failed
/// (one killed while it was being cleaned up). A node whose process runs is never touched,
/// so a node being created right now stays. Returns the removed node ids and how many could
/// not be removed.
pub fn remove_orphaned_nodes(cfg: &Config, alive: &HashSet<u128>) -> (HashSet<u128>, usize) {
    let mut removed = HashSet::new();
    if in_pid_namespace() {
        return (removed, 0);
    }
    let dir =
        Path::new(&cfg.global.root_path().to_string()).join(cfg.global.node.directory.to_string());
    let prefix = cfg.global.prefix.to_string();
    let monitor_suffix = cfg.global.node.monitor_suffix.to_string();
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return (removed, 0);
    };
    // Node id -> its directory and its monitor files.
    let mut nodes: BTreeMap<u128, Vec<PathBuf>> = BTreeMap::new();
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        let id = match name.parse::<u128>() {
            Ok(id) => Some(id),
            Err(_) => name
                .strip_prefix(&prefix)
                .and_then(|rest| rest.split_once('.'))
                .filter(|(_, suffix)| format!(".{suffix}").starts_with(&monitor_suffix))
                .and_then(|(id, _)| id.parse::<u128>().ok()),
        };
        if let Some(id) = id {
            nodes.entry(id).or_default().push(e.path());
        }
    }
    let mut failed = 0;
    for (id, paths) in nodes {
        if alive.contains(&id) || node_creator_alive(id) {
            continue;
        }
        let mut ok = true;
        for p in paths {
            let r = if p.is_dir() {
                std::fs::remove_dir_all(&p)
            } else {
                std::fs::remove_file(&p)
            };
            ok &= r.is_ok() || !p.exists();
        }
        if ok {
            removed.insert(id);
        } else {
            failed += 1;
        }
    }
    (removed, failed)
}

/// A live session found on this machine.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LiveSession {
    /// The session id.
    pub session: String,
    /// Nodes (processes) attached to its sample service, and how many of them are alive.
    pub nodes: usize,
    /// Of those, alive.
    pub alive: usize,
}

/// The sessions whose sample service exists now, from iceoryx2's own service list.
pub fn live_sessions() -> Result<Vec<LiveSession>, TransportError> {
    before_iceoryx2(iceoryx2_config())?;
    let mut out = Vec::new();
    let prefix = format!("{SERVICE_PREFIX}/");
    <ipc::Service as iceoryx2::service::Service>::list(iceoryx2_config(), |details| {
        let name = details.static_details.name().to_string();
        if let Some(rest) = name.strip_prefix(&prefix) {
            if let Some(session) = rest.strip_suffix("/state") {
                let (nodes, alive) = details.dynamic_details.as_ref().map_or((0, 0), |d| {
                    (
                        d.nodes.len(),
                        d.nodes
                            .iter()
                            .filter(|n| matches!(n, NodeState::Alive(_)))
                            .count(),
                    )
                });
                out.push(LiveSession {
                    session: session.to_string(),
                    nodes,
                    alive,
                });
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| TransportError::new("list services", e))?;
    out.sort_by(|a, b| a.session.cmp(&b.session));
    Ok(out)
}
