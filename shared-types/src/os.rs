//! What a real-time process asks of Linux: a monotonic clock shared by all processes,
//! absolute-deadline sleeps, timer slack, core pinning, SCHED_FIFO and locked memory.

use serde::{Deserialize, Serialize};

/// CLOCK_MONOTONIC now (ns); comparable across processes of one machine.
#[inline]
pub fn monotonic_ns() -> u64 {
    clock_ns(libc::CLOCK_MONOTONIC)
}

/// Clock `id` in ns; both clocks asked for always exist on Linux.
#[inline]
fn clock_ns(id: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the timespec we own.
    unsafe { libc::clock_gettime(id, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// CLOCK_REALTIME (ns since the Unix epoch): the clock two hosts can agree on (NTP, PTP),
/// for latencies measured across them.
pub fn realtime_ns() -> u64 {
    clock_ns(libc::CLOCK_REALTIME)
}

/// The shortest sleep (ns) that leaves the core to another task at the same SCHED_FIFO
/// priority. A shorter one ends before the sleeper leaves the core, so the sleeper keeps it:
/// on this VM a FIFO thread sleeping 6 or 10 us in a loop held a same-priority thread that
/// was waiting for the core off it for up to 108 and 17 ms, one sleeping 15 or 25 us for at
/// most 0.36 ms. At 10 kHz a plant and its controllers that polled in steps of a
/// sixteenth of the period (6 us) starved each other for 20-160 ms beside other work.
pub const BLOCKING_SLEEP_NS: u64 = 25_000;

/// Gives the core to the next runnable task of this one's priority, then sleeps for `step_ns`
/// but at least [`BLOCKING_SLEEP_NS`] from `now_ns`, and never past `limit_ns`: how a
/// SCHED_FIFO process that shares its core with the peer it waits for polls, since a yield
/// alone never lets the core idle (and the kernel's fair server then takes it back from
/// every FIFO task for tens of ms), and a short sleep alone keeps the core from the peer.
pub fn yield_then_sleep(now_ns: u64, step_ns: u64, limit_ns: u64) {
    std::thread::yield_now();
    sleep_until_ns(limit_ns.min(now_ns + step_ns.max(BLOCKING_SLEEP_NS)));
}

/// Sleeps until CLOCK_MONOTONIC reaches `deadline_ns` (absolute, so periods do not drift).
#[inline]
pub fn sleep_until_ns(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: plain syscall on a timespec we own; EINTR just returns early and the caller re-checks.
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        );
    }
}

/// How a [`DeadlineWait`] ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Woken {
    /// The watched descriptor became readable.
    Ready,
    /// The absolute deadline passed.
    Deadline,
    /// A signal interrupted the wait; the caller re-checks its stop flag.
    Signal,
}

/// Waits for a descriptor to become readable or for an absolute CLOCK_MONOTONIC deadline,
/// whichever comes first, with the clock's precision.
///
/// iceoryx2's `Listener::timed_wait` hands its timeout to `SO_RCVTIMEO`, which rounds up to
/// the kernel tick (4 ms at HZ = 250) and reads a timeout under 1 us as "wait forever". Here
/// the deadline is an absolute `timerfd` (an hrtimer) in the same epoll set as the
/// descriptor, so a wait can neither overshoot by ticks nor become unbounded.
#[derive(Debug)]
pub struct DeadlineWait {
    epoll: std::os::fd::OwnedFd,
    timer: std::os::fd::OwnedFd,
    /// The deadline the timer is armed for (ns; 0: none). A wait whose deadline is no earlier
    /// keeps it, which saves the `timerfd_settime` of most waits (the same deadline waited
    /// for again within a period, or a 50 ms bound renewed): waking earlier than asked is
    /// harmless, every caller re-checks its clock.
    armed_ns: std::cell::Cell<u64>,
}

const WATCHED: u64 = 1;
const TIMER: u64 = 2;

impl DeadlineWait {
    /// Watches `fd` (borrowed: the caller keeps it open for the life of this waiter).
    pub fn new(fd: std::os::fd::RawFd) -> std::io::Result<Self> {
        use std::os::fd::FromRawFd;
        let check = |r: libc::c_int| {
            if r < 0 {
                Err(std::io::Error::last_os_error())
            } else {
                Ok(r)
            }
        };
        // SAFETY: plain syscalls; each returned descriptor is new and owned from here on.
        let epoll = unsafe {
            std::os::fd::OwnedFd::from_raw_fd(check(libc::epoll_create1(libc::EPOLL_CLOEXEC))?)
        };
        let timer = unsafe {
            std::os::fd::OwnedFd::from_raw_fd(check(libc::timerfd_create(
                libc::CLOCK_MONOTONIC,
                libc::TFD_CLOEXEC | libc::TFD_NONBLOCK,
            ))?)
        };
        use std::os::fd::AsRawFd;
        for (watched, token) in [(fd, WATCHED), (timer.as_raw_fd(), TIMER)] {
            let mut ev = libc::epoll_event {
                events: libc::EPOLLIN as u32,
                u64: token,
            };
            // SAFETY: epoll_ctl reads the event we own; both descriptors are open.
            check(unsafe {
                libc::epoll_ctl(epoll.as_raw_fd(), libc::EPOLL_CTL_ADD, watched, &mut ev)
            })?;
        }
        Ok(Self {
            epoll,
            timer,
            armed_ns: std::cell::Cell::new(0),
        })
    }

    /// Blocks until the descriptor is readable, `deadline_ns` (CLOCK_MONOTONIC, absolute)
    /// passes, or a signal arrives; `Deadline` may come early, at an earlier deadline still
    /// armed, so callers re-check their clock. A deadline already past returns at once.
    pub fn wait_until(&self, deadline_ns: u64) -> std::io::Result<Woken> {
        use std::os::fd::AsRawFd;
        let now = monotonic_ns();
        if now >= deadline_ns {
            return Ok(Woken::Deadline);
        }
        let armed = self.armed_ns.get();
        // Re-armed when the armed deadline has passed (its expiry would keep the timer
        // readable) or is later than this one.
        if now < armed && armed <= deadline_ns {
            return self.epoll_wait();
        }
        let spec = libc::itimerspec {
            it_interval: libc::timespec {
                tv_sec: 0,
                tv_nsec: 0,
            },
            it_value: libc::timespec {
                tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
                tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
            },
        };
        // SAFETY: timerfd_settime reads the spec we own. Re-arming also clears an expiry
        // left from an earlier wait, so the timer never reports a stale deadline.
        let armed = unsafe {
            libc::timerfd_settime(
                self.timer.as_raw_fd(),
                libc::TFD_TIMER_ABSTIME,
                &spec,
                std::ptr::null_mut(),
            )
        };
        if armed < 0 {
            return Err(std::io::Error::last_os_error());
        }
        self.armed_ns.set(deadline_ns);
        self.epoll_wait()
    }

    /// Blocks until the descriptor or the armed timer is ready, or a signal comes.
    fn epoll_wait(&self) -> std::io::Result<Woken> {
        use std::os::fd::AsRawFd;
        let mut events = [libc::epoll_event { events: 0, u64: 0 }; 2];
        // SAFETY: epoll_wait writes at most 2 events into the array we own. The armed timer
        // bounds the wait, so an infinite timeout is never an unbounded wait.
        let n = unsafe { libc::epoll_wait(self.epoll.as_raw_fd(), events.as_mut_ptr(), 2, -1) };
        if n < 0 {
            let e = std::io::Error::last_os_error();
            return if e.kind() == std::io::ErrorKind::Interrupted {
                Ok(Woken::Signal)
            } else {
                Err(e)
            };
        }
        let ready = events[..n as usize].iter().any(|e| e.u64 == WATCHED);
        Ok(if ready { Woken::Ready } else { Woken::Deadline })
    }
}

/// The parent of process `pid`, read from `/proc/PID/stat` (`None` once it is gone).
pub fn parent_pid(pid: u32) -> Option<u32> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // "pid (comm) state ppid ...": comm may hold spaces and parentheses, so split after the
    // last ')'.
    stat.rsplit_once(')')
        .and_then(|(_, rest)| rest.split_whitespace().nth(1))
        .and_then(|p| p.parse::<u32>().ok())
}

/// Which of `files` some process holds open or has mapped, from every readable
/// `/proc/PID/fd` and `/proc/PID/maps`. A process of another user is unreadable to a
/// non-root caller, whose own files are the only ones it could remove anyway.
pub fn files_in_use(
    files: &std::collections::HashSet<std::path::PathBuf>,
) -> std::collections::HashSet<std::path::PathBuf> {
    let mut used = std::collections::HashSet::new();
    let Ok(procs) = std::fs::read_dir("/proc") else {
        return used;
    };
    for p in procs.flatten() {
        let dir = p.path();
        if !p
            .file_name()
            .to_string_lossy()
            .bytes()
            .all(|b| b.is_ascii_digit())
        {
            continue;
        }
        if let Ok(fds) = std::fs::read_dir(dir.join("fd")) {
            for fd in fds.flatten() {
                if let Ok(target) = std::fs::read_link(fd.path()) {
                    if files.contains(&target) {
                        used.insert(target);
                    }
                }
            }
        }
        if let Ok(maps) = std::fs::read_to_string(dir.join("maps")) {
            for line in maps.lines() {
                // The path is the sixth field; a mapped file that was unlinked ends in
                // " (deleted)" and is no longer one of `files`.
                if let Some(path) = line.split_whitespace().nth(5) {
                    let path = std::path::Path::new(path);
                    if files.contains(path) {
                        used.insert(path.to_path_buf());
                    }
                }
            }
        }
    }
    used
}

/// A signal whose handler could not be installed.
#[derive(Debug, thiserror::Error)]
#[error("cannot handle signal {signal}: {source}")]
pub struct SignalError {
    /// The signal number.
    pub signal: i32,
    /// What the OS said.
    #[source]
    pub source: std::io::Error,
}

/// A flag that SIGTERM or SIGINT sets, for a loop to stop at its next check: every process of
/// the stack stops the same way, by its own loop, so it writes what it measured.
pub fn stop_flag() -> Result<std::sync::Arc<std::sync::atomic::AtomicBool>, SignalError> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(signal, std::sync::Arc::clone(&stop))
            .map_err(|source| SignalError { signal, source })?;
    }
    Ok(stop)
}

/// CPU time this process has used, user plus system (s).
pub fn cpu_time_s() -> f64 {
    rusage_cpu_s(libc::RUSAGE_SELF)
}

/// The calling thread's CPU time so far, user and system (s).
pub fn thread_cpu_time_s() -> f64 {
    rusage_cpu_s(libc::RUSAGE_THREAD)
}

/// User and system CPU time of `who` (`RUSAGE_SELF`, `RUSAGE_THREAD`) so far (s); 0 if the
/// kernel does not say.
fn rusage_cpu_s(who: libc::c_int) -> f64 {
    // SAFETY: getrusage fills the struct we own.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(who, &mut ru) } != 0 {
        return 0.0;
    }
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(ru.ru_utime) + tv(ru.ru_stime)
}

/// This process's peak resident memory so far (KiB; 0 if the kernel does not say).
pub fn max_rss_kib() -> u64 {
    // SAFETY: getrusage fills the struct we own.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) } != 0 {
        return 0;
    }
    // Linux gives ru_maxrss in KiB.
    u64::try_from(ru.ru_maxrss).unwrap_or(0)
}

/// What a process asked for and what it got.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Grants {
    /// Core the process was pinned to, if pinning was asked and granted.
    pub pinned_core: Option<usize>,
    /// Whether SCHED_FIFO was granted.
    pub sched_fifo: bool,
    /// Whether the process runs SCHED_BATCH (see [`set_batch_policy`]).
    #[serde(default)]
    pub sched_batch: bool,
    /// Whether mlockall was granted.
    pub memory_locked: bool,
    /// Whether the timer slack was set to 1 ns.
    pub timer_slack_1ns: bool,
    /// The nice value set, when one other than 0 was asked for and granted.
    #[serde(default)]
    pub nice: Option<i32>,
    /// Whether a [`CoreKeeper`] kept the pinned core busy between periods.
    #[serde(default)]
    pub core_keeper: bool,
    /// Why something asked for was refused.
    pub refused: Vec<String>,
}

/// Online cores, counted by sysconf rather than the current mask (a pinned parent would hide the rest).
pub fn online_cores() -> usize {
    // SAFETY: sysconf has no preconditions.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    if n < 1 {
        1
    } else {
        n as usize
    }
}

/// Applies the real-time setup of `cfg`: timer slack always, pinning to `core % online` if
/// given, the nice value, and SCHED_FIFO with mlockall if `cfg.rt`.
pub fn setup_realtime(core: Option<usize>, cfg: &crate::config::RealtimeConfig) -> Grants {
    let (rt, priority) = (cfg.sched_fifo(), cfg.rt_priority);
    // SAFETY: prctl with PR_SET_TIMERSLACK takes an integer and touches no memory of ours.
    let slack_ok =
        unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) } == 0;
    let mut g = Grants {
        timer_slack_1ns: slack_ok,
        ..Default::default()
    };
    if let Some(c) = core {
        let id = c % online_cores();
        if let Some(set) = affinity() {
            let _ = LAUNCH_MASK.set(set);
        }
        if core_affinity_set(id) {
            g.pinned_core = Some(id);
        } else {
            g.refused.push(format!("pinning to core {id}"));
        }
    }
    if cfg.nice != 0 {
        // SAFETY: setpriority takes plain integers; who = 0 is this process.
        if unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, cfg.nice) } == 0 {
            g.nice = Some(cfg.nice);
        } else {
            g.refused.push(format!(
                "nice {}: {}",
                cfg.nice,
                std::io::Error::last_os_error()
            ));
        }
    }
    if rt {
        match set_scheduler(libc::SCHED_FIFO, priority) {
            Ok(()) => g.sched_fifo = true,
            Err(e) => g.refused.push(format!("SCHED_FIFO {priority}: {e}")),
        }
        match memory_lock_limit() {
            Some(limit) => g.refused.push(format!(
                "mlockall: this process may lock only {} KiB (RLIMIT_MEMLOCK, no CAP_IPC_LOCK), and with every future mapping locked an allocation or a stack growing past that would fail",
                limit / 1024
            )),
            // SAFETY: mlockall takes flags only.
            None if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 => {
                g.memory_locked = true;
            }
            None => g
                .refused
                .push(format!("mlockall: {}", std::io::Error::last_os_error())),
        }
    }
    g
}

/// The bytes this process may lock, where that is bounded: RLIMIT_MEMLOCK without
/// CAP_IPC_LOCK. `mlockall(MCL_FUTURE)` under such a limit succeeds while the process is
/// small, and then its later mappings fail: an unprivileged `--rt` plant (8 MiB) died of
/// SIGSEGV when its stack could not grow. `None` where locking all memory is permitted.
pub fn memory_lock_limit() -> Option<u64> {
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes the struct we own.
    let limited = unsafe { libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut lim) } == 0
        && lim.rlim_cur != libc::RLIM_INFINITY;
    (limited && !has_effective_capability(CAP_IPC_LOCK)).then_some(lim.rlim_cur)
}

/// CAP_IPC_LOCK's bit in the capability sets.
const CAP_IPC_LOCK: u32 = 14;

/// Whether the process holds capability `bit` in its effective set (`/proc/self/status`).
fn has_effective_capability(bit: u32) -> bool {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("CapEff:"))
                .and_then(|v| u64::from_str_radix(v.trim(), 16).ok())
        })
        .is_some_and(|caps| caps & (1 << bit) != 0)
}

/// Whether this process may run at SCHED_FIFO `priority` (capability, RLIMIT_RTPRIO, or the
/// cgroup's real-time budget): asked of a short-lived thread, so the caller keeps its own
/// policy. The processes a supervisor starts have its credentials and cgroup.
pub fn sched_fifo_permitted(priority: libc::c_int) -> bool {
    std::thread::spawn(move || set_scheduler(libc::SCHED_FIFO, priority).is_ok())
        .join()
        .unwrap_or(false)
}

/// Sets the calling thread's scheduling policy (threads it spawns later inherit it).
fn set_scheduler(policy: libc::c_int, priority: libc::c_int) -> std::io::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: sched_setscheduler reads the param we own; pid 0 is the calling thread on Linux.
    if unsafe { libc::sched_setscheduler(0, policy, &param) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Moves the calling thread, the loop's, to SCHED_BATCH, its nice value kept, and records it
/// in `g` (or why not). The kernel lets a woken batch task wait for the running one to give
/// up its core instead of preempting it: a plant that notifies three such controllers on its
/// core then finishes its notifications before any of them runs.
pub fn set_batch_policy(g: &mut Grants) {
    match set_scheduler(libc::SCHED_BATCH, 0) {
        Ok(()) => g.sched_batch = true,
        Err(e) => g.refused.push(format!("SCHED_BATCH: {e}")),
    }
}

/// The process's mask before [`setup_realtime`] pinned it: where its background threads go,
/// since a thread spawned after the pinning inherits only the loop's core.
static LAUNCH_MASK: std::sync::OnceLock<libc::cpu_set_t> = std::sync::OnceLock::new();

fn set_affinity(set: &libc::cpu_set_t) -> bool {
    // SAFETY: sched_setaffinity reads the cpu_set_t we own; pid 0 is the calling thread.
    unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), set) == 0 }
}

fn affinity() -> Option<libc::cpu_set_t> {
    // SAFETY: sched_getaffinity fills the cpu_set_t we own; pid 0 is the calling thread.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    let size = std::mem::size_of::<libc::cpu_set_t>();
    (unsafe { libc::sched_getaffinity(0, size, &mut set) } == 0).then_some(set)
}

fn cores_in(set: &libc::cpu_set_t) -> impl Iterator<Item = usize> + '_ {
    // SAFETY: CPU_ISSET reads the set we own, for ids below CPU_SETSIZE.
    (0..libc::CPU_SETSIZE as usize).filter(move |&c| unsafe { libc::CPU_ISSET(c, set) })
}

/// The share of `cores`' time (0 to 1) that went to work other than idling over `window`,
/// less what the processes named `ours` ran meanwhile, from /proc: before a session starts,
/// what the rest of the machine takes of them. `None` where /proc/stat does not say.
pub fn cpu_busy_share(cores: &[usize], window: std::time::Duration, ours: &[&str]) -> Option<f64> {
    let (before, ours_before) = (core_times()?, ticks_of(ours));
    std::thread::sleep(window);
    let (after, ours_after) = (core_times()?, ticks_of(ours));
    let (mut total, mut idle) = (0u64, 0u64);
    for &c in cores {
        let (t0, i0) = before.get(c).copied().flatten()?;
        let (t1, i1) = after.get(c).copied().flatten()?;
        total += t1.saturating_sub(t0);
        idle += i1.saturating_sub(i0);
    }
    // What the named processes ran meanwhile is not other work (wherever it ran: at most
    // it understates the rest).
    let busy = total
        .saturating_sub(idle)
        .saturating_sub(ours_after.saturating_sub(ours_before));
    (total > 0).then(|| busy as f64 / total as f64)
}

/// One process as `/proc/PID/stat` gives it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ProcessStat {
    /// Its pid.
    pub pid: u32,
    /// Its name (`comm`).
    pub comm: String,
    /// Its parent's pid.
    pub ppid: u32,
    /// CPU time, user and system (ticks).
    pub cpu_ticks: u64,
}

/// Every process of the machine that /proc shows, as its `stat` file says.
pub fn processes() -> impl Iterator<Item = ProcessStat> {
    std::fs::read_dir("/proc")
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let pid = e.file_name().to_str()?.parse::<u32>().ok()?;
            let stat = std::fs::read_to_string(e.path().join("stat")).ok()?;
            // "pid (comm) state ppid ...": comm may hold spaces, so split at the last ')'.
            let (head, rest) = stat.rsplit_once(')')?;
            let comm = head.split_once('(').map_or("", |(_, c)| c).to_string();
            // After the comm: state, ppid, ...; utime and stime are fields 14 and 15 of the
            // line (11 and 12 here).
            let f: Vec<&str> = rest.split_whitespace().collect();
            let field = |i: usize| f.get(i).and_then(|v| v.parse::<u64>().ok()).unwrap_or(0);
            Some(ProcessStat {
                pid,
                comm,
                ppid: u32::try_from(field(1)).unwrap_or(0),
                cpu_ticks: field(11) + field(12),
            })
        })
}

/// CPU time (user and system, in ticks) of every process whose name (`comm`) is one of
/// `names`, from /proc.
fn ticks_of(names: &[&str]) -> u64 {
    if names.is_empty() {
        return 0;
    }
    processes()
        .filter(|p| names.contains(&p.comm.as_str()))
        .map(|p| p.cpu_ticks)
        .sum()
}

/// Per core (by index), its total and idle (idle + iowait) times from /proc/stat, in ticks.
fn core_times() -> Option<Vec<Option<(u64, u64)>>> {
    let text = std::fs::read_to_string("/proc/stat").ok()?;
    let mut out: Vec<Option<(u64, u64)>> = Vec::new();
    for line in text.lines() {
        let Some(rest) = line.strip_prefix("cpu") else {
            continue;
        };
        let mut fields = rest.split_whitespace();
        let Some(Ok(core)) = fields.next().map(str::parse::<usize>) else {
            continue;
        };
        let v: Vec<u64> = fields.take(8).filter_map(|f| f.parse().ok()).collect();
        if v.len() < 5 {
            continue;
        }
        if out.len() <= core {
            out.resize(core + 1, None);
        }
        out[core] = Some((v.iter().sum(), v[3] + v[4]));
    }
    Some(out)
}

/// The cores the calling thread may run on, ascending (its affinity mask: a cpuset's say).
pub fn allowed_cores() -> Vec<usize> {
    affinity()
        .map(|set| cores_in(&set).collect())
        .unwrap_or_else(|| (0..online_cores()).collect())
}

/// The highest core the calling thread may run on (its affinity mask, a cpuset's say, not
/// merely the online count).
pub fn highest_allowed_core() -> usize {
    affinity()
        .and_then(|set| cores_in(&set).last())
        .unwrap_or_else(|| online_cores() - 1)
}

/// Keeps the calling thread off one core until dropped, then gives back its old mask: the
/// supervisor stays off the core a session's processes share, and later sessions it starts
/// inherit the mask it had before.
pub struct OffCore {
    saved: Option<libc::cpu_set_t>,
}

impl OffCore {
    /// Moves off `core`, within the cores the thread may use already; stays where it is when
    /// that leaves none.
    pub fn new(core: usize) -> Self {
        Self::within(None, core)
    }

    /// Moves off `core`, within `cores` (none: those the thread may use already).
    fn within(cores: Option<libc::cpu_set_t>, core: usize) -> Self {
        let saved = affinity().filter(|set| {
            let mut rest = cores.unwrap_or(*set);
            // SAFETY: CPU_CLR writes into our copy, for an id checked against CPU_SETSIZE.
            if core < libc::CPU_SETSIZE as usize {
                unsafe { libc::CPU_CLR(core, &mut rest) };
            }
            cores_in(&rest).next().is_some() && set_affinity(&rest)
        });
        Self { saved }
    }

    /// Whether the thread was moved.
    pub fn moved(&self) -> bool {
        self.saved.is_some()
    }
}

impl Drop for OffCore {
    fn drop(&mut self) {
        if let Some(set) = &self.saved {
            set_affinity(set);
        }
    }
}

fn core_affinity_set(id: usize) -> bool {
    // Built from the id, not from get_core_ids(), which lists only the cores of the current mask.
    core_affinity::set_for_current(core_affinity::CoreId { id })
}

/// Makes the calling thread a background one beside a real-time loop, off the loop's `core`
/// while the returned guard lives when the loop is pinned: on the other cores the process was
/// launched with, not on the pinned core it inherited (where the plant's trace writer took the
/// spinning plant's core for ms at a time, 1 % misses at 1 kHz). Moved off, it is an ordinary
/// thread there (SCHED_OTHER, nice 0; it may have inherited SCHED_FIFO and a negative nice
/// value from the process): at SCHED_IDLE, beside a busy loop on the other core, the trace
/// writer got almost no time, and a 1 s lockstep session waited 37 s for it to write the
/// trace. Where it shares the loop's core, it is SCHED_IDLE at nice 19, the least weight there
/// is; under EEVDF even that does not keep it from a core that a woken task may not take yet,
/// so a background thread must also work in short bursts (the trace writer yields every few
/// rows).
pub fn background_thread(core: Option<usize>) -> Option<OffCore> {
    let off = core.map(|c| OffCore::within(LAUNCH_MASK.get().copied(), c));
    let (policy, nice) = match &off {
        Some(o) if o.moved() => (libc::SCHED_OTHER, 0),
        _ => (libc::SCHED_IDLE, 19),
    };
    if set_scheduler(policy, 0).is_err() {
        let _ = set_scheduler(libc::SCHED_OTHER, 0);
    }
    // SAFETY: setpriority takes plain values; 0 is the calling thread on Linux.
    unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, nice) };
    off
}

/// A SCHED_IDLE thread that spins on a SCHED_FIFO loop's core while the loop sleeps between
/// periods, for as long as it lives. On this VM an idle vCPU is woken late by the host now and
/// then: a FIFO plant pacing by hybrid on an idle core woke up to 1.6-2.3 ms late (`perf`:
/// swapper ran all the while), and in alternating 30 s sessions at 1 kHz its wake-up lateness
/// reached 315-2183 us (p99.9 14-47 us) against 31-441 us (p99.9 0) beside a spinner
/// (`docs/bench/fifo-ab.md`). Any task preempts a SCHED_IDLE one at once, so it holds back
/// neither the FIFO processes nor the kernel's work, which then runs in its place.
#[derive(Debug)]
pub struct CoreKeeper {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl CoreKeeper {
    /// Starts one where a loop with `grants` would leave its core idle between periods: pinned,
    /// at SCHED_FIFO, and not pacing by spin; `grants.core_keeper` says whether it did.
    pub fn beside(grants: &mut Grants, pacing: crate::config::PacingStrategy) -> Option<Self> {
        let keeper = Self::start(grants, pacing);
        grants.core_keeper = keeper.is_some();
        keeper
    }

    fn start(grants: &Grants, pacing: crate::config::PacingStrategy) -> Option<Self> {
        let core = grants.pinned_core?;
        if !grants.sched_fifo || pacing == crate::config::PacingStrategy::Spin {
            return None;
        }
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = std::sync::Arc::clone(&stop);
        let thread = std::thread::Builder::new()
            .name("core-keeper".into())
            .spawn(move || {
                // It inherits SCHED_FIFO: a FIFO spinner would starve the core, so it stops
                // unless it could leave it (the loop's thread is not preempted meanwhile, being
                // FIFO at the same priority).
                if set_scheduler(libc::SCHED_IDLE, 0).is_err() || !core_affinity_set(core) {
                    return;
                }
                while !flag.load(std::sync::atomic::Ordering::Relaxed) {
                    std::hint::spin_loop();
                }
            })
            .ok()?;
        Some(Self {
            stop,
            thread: Some(thread),
        })
    }
}

impl Drop for CoreKeeper {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pipe whose read end the waiter watches.
    fn pipe() -> (std::fs::File, std::fs::File) {
        use std::os::fd::FromRawFd;
        let mut fds = [0; 2];
        // SAFETY: pipe2 writes two new descriptors into the array we own.
        assert_eq!(unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_CLOEXEC) }, 0);
        // SAFETY: both descriptors are new and owned by the files from here on.
        unsafe {
            (
                std::fs::File::from_raw_fd(fds[0]),
                std::fs::File::from_raw_fd(fds[1]),
            )
        }
    }

    #[test]
    fn deadline_wait_is_bounded_even_below_a_microsecond() {
        use std::os::fd::AsRawFd;
        let (read, _write) = pipe();
        let wait = DeadlineWait::new(read.as_raw_fd()).expect("waiter");
        // SO_RCVTIMEO read these as "no timeout" and blocked forever.
        for remaining_ns in [1, 10, 500, 999] {
            let deadline = monotonic_ns() + remaining_ns;
            assert_eq!(wait.wait_until(deadline).expect("wait"), Woken::Deadline);
            assert!(monotonic_ns() >= deadline);
        }
        assert_eq!(wait.wait_until(0).expect("past"), Woken::Deadline);
    }

    #[test]
    fn deadline_wait_keeps_the_clock_not_the_tick() {
        use std::os::fd::AsRawFd;
        let (read, _write) = pipe();
        let wait = DeadlineWait::new(read.as_raw_fd()).expect("waiter");
        // SO_RCVTIMEO overshot an 850 us timeout by 7 ms (the 4 ms tick) here. A busy machine
        // can be late too, so the median of many waits is what tells the mechanism.
        let mut overshoot: Vec<u64> = (0..50)
            .map(|_| {
                let deadline = monotonic_ns() + 850_000;
                assert_eq!(wait.wait_until(deadline).expect("wait"), Woken::Deadline);
                monotonic_ns() - deadline
            })
            .collect();
        overshoot.sort_unstable();
        assert!(
            overshoot[25] < 1_000_000,
            "median overshoot {} ns: the wait rounds to the tick",
            overshoot[25]
        );
    }

    #[test]
    fn deadline_wait_wakes_on_the_descriptor() {
        use std::io::Write;
        use std::os::fd::AsRawFd;
        let (read, mut write) = pipe();
        let wait = DeadlineWait::new(read.as_raw_fd()).expect("waiter");
        write.write_all(b"x").expect("write");
        let start = monotonic_ns();
        let woken = wait.wait_until(start + 5_000_000_000).expect("wait");
        assert_eq!(woken, Woken::Ready);
        assert!(monotonic_ns() - start < 1_000_000_000);
    }

    fn mask() -> Vec<usize> {
        cores_in(&affinity().expect("affinity")).collect()
    }

    #[test]
    fn off_core_leaves_the_core_and_gives_the_mask_back() {
        let before = mask();
        let core = highest_allowed_core();
        assert_eq!(mask().last(), Some(&core));
        {
            let guard = OffCore::new(core);
            if before.len() > 1 {
                assert!(guard.moved());
                assert!(
                    !mask().contains(&core),
                    "still allowed on core {core}: {:?}",
                    mask()
                );
                assert!(!mask().is_empty());
            }
        }
        assert_eq!(mask(), before);
    }

    /// The threads of this process named `name`: (tid, policy, allowed cores).
    fn threads_named(name: &str) -> Vec<(i32, i32, String)> {
        let mut out = Vec::new();
        for task in std::fs::read_dir("/proc/self/task")
            .expect("tasks")
            .flatten()
        {
            let comm = std::fs::read_to_string(task.path().join("comm")).unwrap_or_default();
            if comm.trim() != name {
                continue;
            }
            let tid: i32 = task.file_name().to_string_lossy().parse().expect("tid");
            // SAFETY: a plain query of a thread's policy.
            let policy = unsafe { libc::sched_getscheduler(tid) };
            let status = std::fs::read_to_string(task.path().join("status")).unwrap_or_default();
            let cores = status
                .lines()
                .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
                .unwrap_or("")
                .trim()
                .to_string();
            out.push((tid, policy, cores));
        }
        out
    }

    /// A keeper runs only beside a pinned FIFO loop that sleeps, at SCHED_IDLE on its core,
    /// and is gone once dropped.
    #[test]
    fn a_core_keeper_spins_at_sched_idle_on_a_sleeping_fifo_loops_core_while_it_lives() {
        use crate::config::PacingStrategy;
        let core = highest_allowed_core();
        let fifo = Grants {
            pinned_core: Some(core),
            sched_fifo: true,
            ..Default::default()
        };
        assert!(CoreKeeper::beside(&mut fifo.clone(), PacingStrategy::Spin).is_none());
        let mut other = Grants {
            sched_fifo: false,
            ..fifo.clone()
        };
        assert!(CoreKeeper::beside(&mut other, PacingStrategy::Hybrid).is_none());
        let mut unpinned = Grants {
            pinned_core: None,
            ..fifo.clone()
        };
        assert!(CoreKeeper::beside(&mut unpinned, PacingStrategy::Sleep).is_none());
        let mut granted = fifo.clone();
        let keeper = CoreKeeper::beside(&mut granted, PacingStrategy::Hybrid).expect("a keeper");
        assert!(granted.core_keeper);
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(5);
        let seen = loop {
            let t = threads_named("core-keeper");
            if t.iter().any(|(_, p, _)| *p == libc::SCHED_IDLE)
                || std::time::Instant::now() > deadline
            {
                break t;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        };
        assert!(
            seen.iter()
                .any(|(_, p, c)| *p == libc::SCHED_IDLE && *c == core.to_string()),
            "{seen:?} (core {core})"
        );
        drop(keeper);
        // The thread is joined; its /proc entry may outlive the join by a moment.
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(5);
        while !threads_named("core-keeper").is_empty() && std::time::Instant::now() < deadline {
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
        assert!(threads_named("core-keeper").is_empty());
    }

    /// Asking whether SCHED_FIFO is permitted leaves the asking thread's policy as it was.
    #[test]
    fn the_sched_fifo_probe_leaves_the_caller_as_it_was() {
        // SAFETY: plain queries of the calling thread's policy.
        let before = unsafe { libc::sched_getscheduler(0) };
        let _ = sched_fifo_permitted(1);
        assert_eq!(unsafe { libc::sched_getscheduler(0) }, before);
    }

    /// A thread spawned by a loop pinned to its core inherits only that core; a background
    /// one must still leave it, for the cores the process had.
    #[test]
    fn a_background_thread_of_a_pinned_loop_leaves_the_loops_core() {
        let launched = mask();
        let core = highest_allowed_core();
        let cfg = crate::config::RealtimeConfig {
            rt: Some(false),
            nice: 0,
            ..Default::default()
        };
        let background = std::thread::spawn(move || {
            let grants = setup_realtime(Some(core), &cfg);
            assert_eq!(grants.pinned_core, Some(core));
            assert_eq!(mask(), vec![core]);
            std::thread::spawn(move || {
                let off = background_thread(Some(core));
                // SAFETY: a plain query of the calling thread's policy.
                let policy = unsafe { libc::sched_getscheduler(0) };
                let expected = if off.as_ref().is_some_and(OffCore::moved) {
                    libc::SCHED_OTHER
                } else {
                    libc::SCHED_IDLE
                };
                assert_eq!(
                    policy, expected,
                    "ordinary off the loop's core, least on it"
                );
                mask()
            })
            .join()
            .expect("background thread")
        })
        .join()
        .expect("loop thread");
        if launched.len() > 1 {
            assert!(
                !background.contains(&core),
                "on the loop's core: {background:?}"
            );
            let others: Vec<usize> = launched.into_iter().filter(|&c| c != core).collect();
            assert_eq!(background, others);
        }
    }

    /// The batch policy is the calling thread's, and granted without privileges.
    #[test]
    fn the_batch_policy_is_granted_and_applied() {
        // SAFETY: a plain query of the calling thread's policy.
        let before = unsafe { libc::sched_getscheduler(0) };
        let (grants, policy) = std::thread::spawn(|| {
            let mut g = Grants::default();
            set_batch_policy(&mut g);
            // SAFETY: a plain query of the calling thread's policy.
            (g, unsafe { libc::sched_getscheduler(0) })
        })
        .join()
        .expect("thread");
        assert!(
            grants.sched_batch && grants.refused.is_empty(),
            "{grants:?}"
        );
        assert_eq!(policy, libc::SCHED_BATCH);
        // SAFETY: as above; the test's own thread kept its policy.
        assert_eq!(unsafe { libc::sched_getscheduler(0) }, before);
    }
}
