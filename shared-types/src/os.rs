//! What a real-time process asks of Linux: a monotonic clock shared by all processes,
//! absolute-deadline sleeps, timer slack, core pinning, SCHED_FIFO and locked memory.

use serde::{Deserialize, Serialize};

/// CLOCK_MONOTONIC now (ns); comparable across processes of one machine.
#[inline]
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the timespec we own; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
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

/// CPU time this process has used, user plus system (s).
pub fn cpu_time_s() -> f64 {
    // SAFETY: getrusage fills the struct we own.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) } != 0 {
        return 0.0;
    }
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(ru.ru_utime) + tv(ru.ru_stime)
}

/// What a process asked for and what it got.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Grants {
    /// Core the process was pinned to, if pinning was asked and granted.
    pub pinned_core: Option<usize>,
    /// Whether SCHED_FIFO was granted.
    pub sched_fifo: bool,
    /// Whether mlockall was granted.
    pub memory_locked: bool,
    /// Whether the timer slack was set to 1 ns.
    pub timer_slack_1ns: bool,
    /// The nice value set, when one other than 0 was asked for and granted.
    #[serde(default)]
    pub nice: Option<i32>,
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
    let (rt, priority) = (cfg.rt, cfg.rt_priority);
    // SAFETY: prctl with PR_SET_TIMERSLACK takes an integer and touches no memory of ours.
    let slack_ok =
        unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) } == 0;
    let mut g = Grants {
        timer_slack_1ns: slack_ok,
        ..Default::default()
    };
    if let Some(c) = core {
        let id = c % online_cores();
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
        let param = libc::sched_param {
            sched_priority: priority,
        };
        // SAFETY: sched_setscheduler reads the param we own; pid 0 is this process.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
            g.sched_fifo = true;
        } else {
            g.refused.push(format!(
                "SCHED_FIFO {priority}: {}",
                std::io::Error::last_os_error()
            ));
        }
        // SAFETY: mlockall takes flags only.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
            g.memory_locked = true;
        } else {
            g.refused
                .push(format!("mlockall: {}", std::io::Error::last_os_error()));
        }
    }
    g
}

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
        let saved = affinity().filter(|set| {
            let mut rest = *set;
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

/// Makes the calling thread a background one beside a real-time loop: SCHED_OTHER at nice 19
/// (it may have inherited SCHED_FIFO and a negative nice value from the process), and off the
/// loop's `core` while the returned guard lives, when the loop is pinned.
pub fn background_thread(core: Option<usize>) -> Option<OffCore> {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: both take plain values or a param we own; 0 is the calling thread on Linux.
    unsafe {
        libc::sched_setscheduler(0, libc::SCHED_OTHER, &param);
        libc::setpriority(libc::PRIO_PROCESS, 0, 19);
    }
    core.map(OffCore::new)
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
