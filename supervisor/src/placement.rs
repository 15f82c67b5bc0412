//! Where a session's processes run: `cores = "auto"` resolved at launch, and a claim on the
//! chosen core that other sessions on the machine see.
//!
//! Measured on this project's 2-vCPU machine (`docs/performance.md`, `docs/bench`): every session process
//! on one core (`shared`) is the best placement at every rate and topology, in lockstep and
//! in real time: the core never idles, so a reader is reached by a context switch instead of
//! a 20-50 us interrupt into an idle vCPU, and the other cores are left to the rest of the
//! machine. Auto therefore picks `shared` wherever it can apply, on a core no other live
//! session holds, and says why when it cannot. In real time above 2 kHz it paces a
//! per-joint plant by hybrid, so that its three controllers poll and yield instead of being
//! woken one by one (`Handoff::Yielded`: round trip p50 15-22 us instead of 34-37,
//! `docs/bench/yield-ab.md`), and a single controller's plant by spin, whose one wake-up a
//! cycle is cheaper than polling (p50 14-16 us against 20-22). At 1 kHz and below it asks
//! for SCHED_FIFO where the machine grants it, so that the kernel's own work on the core
//! cannot preempt the session ([`FIFO_FROM_PERIOD_NS`]), and at every rate and in lockstep
//! when other work keeps the allowed cores busy before the start ([`BUSY_SHARE`]).

use shared_types::config::{
    CorePlacement, LinkKind, Mode, PacingStrategy, RealtimeConfig, Topology, WaitStrategy,
};
pub use shared_types::run_dir::Placement;
use shared_types::user_files::{open_private, private_dir, UserDirError, CORES};
use shared_types::SessionConfig;
use std::fs::File;
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Per joint, auto makes the processes poll and yield (hybrid pacing) below this period
/// (ns), above 2 kHz. At 10 kHz that took the woken round trip's tail (p99.9 75-118 us in the sessions of `docs/bench/yield-ab.md`) out
/// of the 90 us deadline. At 1 kHz the woken round trip is far inside the deadline, and one
/// bench round of the sleeping plant began 25 of 10,000 cycles late (0.25 %), where the
/// spinning plant's worst of 10 rounds that day was 1 (`docs/bench/yield-ab.md`). Only the
/// two ends were measured.
pub const YIELDED_BELOW_PERIOD_NS: u64 = 500_000;

/// In real time at this period (ns) or longer, auto asks for SCHED_FIFO where the machine grants
/// it. A plant at SCHED_OTHER, spinning or not, is preempted by the kernel's work items on its core
/// for a tick or more: `perf` saw kworker run 4.0 then 1.8 ms over a spinning plant, netfilter's
/// conntrack `gc_worker` 7-10 ms once a minute and the balloon's page reporting 1-3 ms every 15 s:
/// bursts of late cycles, 4-17 in a 60 s session at 1 kHz. A FIFO plant and controllers that sleep
/// between cycles leave the core's idle time to that work, which cannot preempt them. In three
/// alternating 60 s sessions at 1 kHz per joint the spinning SCHED_OTHER plant missed 16, 5 and 4
/// of 60,000 cycles, and FIFO 0, 3 and 0 (round trip p50 51-77 us against 36-40 us, far inside the
/// 900 us deadline); with one controller process 17 and 8 against 0 and 0 (p50 36-44 against 15-16
/// us; `docs/bench/fifo-ab.md`). The core, which such a session would leave idle between cycles, is
/// kept busy by a SCHED_IDLE spinner (`shared_types::os::CoreKeeper`), since the host wakes an idle
/// vCPU late. Below it auto keeps SCHED_OTHER. At 2 kHz (450 us deadline) FIFO lost: in seven
/// alternating 10 s pairs per joint it missed 137 of 140,000 cycles (one pair 128) against 3 for
/// the spinning SCHED_OTHER plant, at a round trip p50 of 43-83 us against 35-80. At 10 kHz, where
/// everyone polls and yields, FIFO controllers sleep until each sample is due
/// (`Handoff::Clocked`, what `rt = true` gets), and in six alternating 5 s sessions per joint that
/// missed 1, 17, 24, 0, 2 and 63 of 50,000 cycles, nearly all the FIFO plant's own late starts,
/// against 0, 1, 5, 0, 0 and 0 for auto's choice (`docs/bench/fifo-ab.md`). Between 1 and 2 kHz
/// nothing was measured.
pub const FIFO_FROM_PERIOD_NS: u64 = 1_000_000;

/// Share of the allowed cores' time that other work takes before a session starts from
/// which auto asks for SCHED_FIFO at every rate and in lockstep. Beside two busy loops, one
/// per core, SCHED_OTHER stretched a 5 s session at 10 kHz to 128 s of wall time with 48 %
/// of the deadlines missed, and 50,000 lockstep cycles to 73 s; SCHED_FIFO missed 0.02-0.04 %
/// in 12 s and took 10 s (quiet: 1.6-1.7 s; `docs/how-it-works.md`, "Beside other work"). A quarter is a
/// build or a busy loop, not a desktop.
pub const BUSY_SHARE: f64 = 0.25;

/// The stack's own processes, whose work is not "other work" to [`BUSY_SHARE`]: a session
/// started beside another of ours shares a core with it at SCHED_OTHER, as on a quiet
/// machine, rather than taking the core from it.
pub const STACK: &[&str] = &["supervisor", "plant-proc", "controller-proc"];

/// How long the supervisor looks at the allowed cores before choosing ([`BUSY_SHARE`]).
pub const BUSY_PROBE: Duration = Duration::from_millis(50);

/// The spin budget auto gives a plant that paces by hybrid among yielding controllers (us).
/// With 50 us the plant held about 80 % of the core, more than its fair share beside three
/// yielders, and once in a while the kernel kept it waiting after its wake-up while a
/// yielder ran on (209 us seen in `perf sched timehist`). In ten alternating 5 s sessions at
/// 10 kHz, 20 us missed a median of 4 of 50,000 cycles against 8.5, fewer in 8 of the 10
/// (`docs/bench/yield-ab.md`).
pub const YIELDED_SPIN_BUDGET_US: f64 = 20.0;

/// A held claim on a core; dropping it releases the core.
#[derive(Debug)]
pub struct CoreClaim {
    _file: Option<File>,
}

/// What auto chooses here where no other session holds a core and other work takes `busy`
/// of the cores ([`busy_share`]; `None`, a quiet machine), without claiming one: the bench
/// measures each choice's bare timer before its session runs.
pub fn resolve_unclaimed(cfg: &SessionConfig, busy: Option<f64>) -> Placement {
    let allowed = shared_types::os::allowed_cores();
    let fifo = shared_types::os::sched_fifo_permitted(cfg.realtime.rt_priority);
    choose(cfg, &allowed, fifo, busy, |_| {
        Some(CoreClaim { _file: None })
    })
    .0
}

/// The share of the `allowed` cores' time other work takes before session `cfg` starts
/// ([`BUSY_SHARE`]): looked at only where auto chooses the policy, so a session that names
/// its policy or placement does not wait for the look.
pub fn busy_share(cfg: &SessionConfig, allowed: &[usize]) -> Option<f64> {
    (cfg.realtime.rt.is_none() && cfg.realtime.cores == CorePlacement::Auto)
        .then(|| shared_types::os::cpu_busy_share(allowed, BUSY_PROBE, STACK))
        .flatten()
}

/// The per-core claims' folder, checked: one lock file per core, held (flock) by the
/// supervisor of the session on it for as long as it runs; the kernel drops a dead
/// supervisor's lock. Claims are per user ([`shared_types::user_files`]): another user can
/// neither hold this user's cores nor plant a link where the lock is made.
pub fn claim_dir() -> Result<PathBuf, UserDirError> {
    private_dir(Path::new(CORES))
}

/// Tries to claim `core` for this session without waiting.
pub fn claim(core: usize) -> Option<CoreClaim> {
    let dir = claim_dir().ok()?;
    let file = open_private(&dir.join(format!("cpu{core}.lock")), false).ok()?;
    // SAFETY: flock on a descriptor we own; LOCK_NB never blocks.
    let locked = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } == 0;
    locked.then_some(CoreClaim { _file: Some(file) })
}

/// Resolves the placement of session `cfg` on a machine where the supervisor may use
/// `allowed` (ascending) and may (`fifo_permitted`) or may not run at SCHED_FIFO, claiming
/// its core with `claim`. A named placement is kept as named (a `shared` one gets the highest
/// allowed core unless it names one), with SCHED_FIFO only if the session asks for it; `auto`
/// picks `shared` on the highest core that no other session holds, leaving the lowest allowed
/// core to the rest of the machine, and SCHED_FIFO as [`FIFO_FROM_PERIOD_NS`] says.
pub fn choose(
    cfg: &SessionConfig,
    allowed: &[usize],
    fifo_permitted: bool,
    busy: Option<f64>,
    mut claim: impl FnMut(usize) -> Option<CoreClaim>,
) -> (Placement, Option<CoreClaim>) {
    let rt = &cfg.realtime;
    let highest = allowed.last().copied().unwrap_or(0);
    let named_fifo = rt.sched_fifo();
    let placement = |cores, shared_core, pacing, named, shares, reason: String| Placement {
        cores,
        shared_core,
        pacing,
        named,
        shares_core_with_another_session: shares,
        reason,
        handoff: None,
        spin_budget_us: None,
        sched_fifo: named_fifo,
    };
    let resolved_pacing = |cores| {
        RealtimeConfig {
            cores,
            ..rt.clone()
        }
        .pacing()
    };
    match rt.cores {
        CorePlacement::Auto => {}
        CorePlacement::Shared => {
            let core = rt.shared_core.unwrap_or(highest);
            let held = claim(core);
            let shares = held.is_none();
            let reason = if shares {
                format!("named by the session: shared, on core {core}, which another live session holds as well")
            } else {
                format!("named by the session: shared, on core {core}")
            };
            let pacing = resolved_pacing(CorePlacement::Shared);
            return (
                placement(
                    CorePlacement::Shared,
                    Some(core),
                    pacing,
                    true,
                    shares,
                    reason,
                ),
                held,
            );
        }
        named => {
            let pacing = resolved_pacing(named);
            let reason = format!("named by the session: {}", name(named));
            return (placement(named, None, pacing, true, false, reason), None);
        }
    }
    let any = |reason: String| {
        let pacing = resolved_pacing(CorePlacement::Any);
        (
            placement(CorePlacement::Any, None, pacing, false, false, reason),
            None,
        )
    };
    if allowed.len() < 2 {
        return any(format!(
            "auto: any, since the supervisor may use {} core(s): one shared core needs another for the rest of the machine",
            allowed.len()
        ));
    }
    if rt.wait != WaitStrategy::Event {
        return any(format!(
            "auto: any, since wait = \"{}\": on a shared core a reader that spins holds the core its writer needs",
            rt.wait.name()
        ));
    }
    // A SCHED_FIFO plant that spins is throttled by the kernel, so rt paces by hybrid. Without
    // it, per joint paces by hybrid too, which makes the controllers poll and yield; not with
    // a link, whose sender is woken by each sample's notification.
    let topology = match cfg.link.kind {
        LinkKind::None => Some(cfg.topology),
        LinkKind::Zenoh => None,
    };
    // SCHED_FIFO: as the session names it, or auto's choice: at long periods in real time,
    // and at every rate and in lockstep on a machine that other work keeps busy.
    // Highest first, leaving the lowest allowed core to the supervisor and the rest. Claimed
    // before the policy: a session that shares its core with another of ours must not take
    // it over at SCHED_FIFO (the busy work it saw may be that session), so "busy" counts only
    // for a core of its own.
    let candidates = &allowed[1..];
    let claimed = candidates
        .iter()
        .rev()
        .find_map(|&core| claim(core).map(|held| (core, held)));
    let busy = busy
        .filter(|&b| b >= BUSY_SHARE)
        .filter(|_| claimed.is_some());
    let fifo_helps = topology.is_some()
        && rt.pacing != Some(PacingStrategy::Spin)
        && ((cfg.mode == Mode::Realtime && cfg.period_ns() >= FIFO_FROM_PERIOD_NS)
            || busy.is_some());
    let busy_said = busy.map_or(String::new(), |b| {
        format!(
            "other work took {:.0} % of the allowed cores in the {} ms before the start",
            100.0 * b,
            BUSY_PROBE.as_millis()
        )
    });
    let (fifo, fifo_why) = match rt.rt {
        Some(true) if fifo_permitted => (true, "; SCHED_FIFO, as the session asks".to_string()),
        Some(true) => (
            true,
            "; SCHED_FIFO, as the session asks, which is not permitted here (CAP_SYS_NICE or RLIMIT_RTPRIO): the processes will run at SCHED_OTHER, and their grants say what was refused".to_string(),
        ),
        Some(false) => (false, String::new()),
        None if fifo_helps && fifo_permitted && busy.is_some() => (
            true,
            format!("; SCHED_FIFO, since {busy_said}: at SCHED_OTHER the session would get only its fair share of the core beside that work"),
        ),
        None if fifo_helps && fifo_permitted => (
            true,
            "; SCHED_FIFO, so that the kernel's work on the core (its kworkers, for milliseconds at a time) cannot preempt the plant or its controllers".to_string(),
        ),
        None if fifo_helps && busy.is_some() => (
            false,
            format!("; SCHED_OTHER: {busy_said}, and SCHED_FIFO, which would put the session ahead of it, is not permitted here (CAP_SYS_NICE or RLIMIT_RTPRIO): expect missed deadlines, and a lockstep session slowed to its share of the core"),
        ),
        None if fifo_helps => (
            false,
            "; SCHED_OTHER: SCHED_FIFO, which keeps the kernel's work on the core from preempting the plant, is not permitted here (CAP_SYS_NICE or RLIMIT_RTPRIO)".to_string(),
        ),
        None => (false, String::new()),
    };
    // Whether auto's pacing makes everyone poll and yield (`Handoff::Yielded`).
    let (pacing, yields, why) = match (rt.pacing, fifo, topology) {
        (Some(p), _, _) => (p, false, "as the session names it"),
        (None, false, None) => (
            PacingStrategy::Spin,
            false,
            "and notifies each sample, which wakes the link's sender",
        ),
        (None, true, _) => (
            PacingStrategy::Hybrid,
            false,
            "since a SCHED_FIFO plant that spins is throttled by the kernel",
        ),
        (None, false, Some(Topology::PerJoint)) if cfg.period_ns() < YIELDED_BELOW_PERIOD_NS => (
            PacingStrategy::Hybrid,
            true,
            "so that the controllers poll and yield the core instead of being woken",
        ),
        (None, false, Some(Topology::PerJoint)) => (
            PacingStrategy::Spin,
            false,
            "and wakes the controllers each period: at this period their round trip is far inside the deadline, and a plant that spins needs no wake-up",
        ),
        (None, false, Some(Topology::Single)) => (
            PacingStrategy::Spin,
            false,
            "and wakes its one controller each period",
        ),
    };
    // Where everyone yields, a plant that spins less of each period takes nearer its fair
    // share of the core, so the kernel does not hold its wake-up back behind the yielders.
    let spin_budget_us = (yields && cfg.mode == Mode::Realtime && rt.spin_budget_us.is_none())
        .then_some(YIELDED_SPIN_BUDGET_US);
    let spins = spin_budget_us.map_or(String::new(), |b| format!(", spinning the last {b} us,"));
    // Lockstep does not pace.
    let paces = match cfg.mode {
        Mode::Lockstep => fifo_why,
        Mode::Realtime => format!(
            "{fifo_why}; the plant paces by {}{spins} {why}",
            pacing_name(pacing)
        ),
    };
    let placement = |cores, shared_core, pacing, named, shares, reason: String| Placement {
        spin_budget_us,
        sched_fifo: fifo,
        ..placement(cores, shared_core, pacing, named, shares, reason)
    };
    if let Some((core, held)) = claimed {
        let reason = format!(
            "auto: shared on core {core}, the highest allowed core no other session holds (of {allowed:?}), the supervisor keeps off it{paces}"
        );
        return (
            placement(
                CorePlacement::Shared,
                Some(core),
                pacing,
                false,
                false,
                reason,
            ),
            Some(held),
        );
    }
    let reason = format!(
        "auto: shared on core {highest}, which another live session holds: every allowed core but one ({allowed:?}) is taken, so the sessions share it and each may miss more deadlines{paces}"
    );
    (
        placement(
            CorePlacement::Shared,
            Some(highest),
            pacing,
            false,
            true,
            reason,
        ),
        None,
    )
}

/// Writes placement `p` into `cfg`'s real-time settings, as the processes are to apply it.
pub fn apply(p: &Placement, cfg: &mut SessionConfig) {
    cfg.realtime.cores = p.cores;
    cfg.realtime.shared_core = p.shared_core;
    cfg.realtime.pacing = Some(p.pacing);
    cfg.realtime.rt = Some(p.sched_fifo);
    if p.spin_budget_us.is_some() {
        cfg.realtime.spin_budget_us = p.spin_budget_us;
    }
}

/// The session file's name of a placement.
pub fn name(c: CorePlacement) -> &'static str {
    match c {
        CorePlacement::Auto => "auto",
        CorePlacement::Any => "any",
        CorePlacement::Split => "split",
        CorePlacement::Shared => "shared",
    }
}

fn pacing_name(p: PacingStrategy) -> &'static str {
    match p {
        PacingStrategy::Sleep => "sleep",
        PacingStrategy::Hybrid => "hybrid",
        PacingStrategy::Spin => "spin",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn session(text: &str) -> SessionConfig {
        SessionConfig::from_toml_str(text, "test").expect("valid")
    }

    /// A machine where the cores in `taken` are held by other sessions.
    fn machine(taken: &[usize]) -> impl FnMut(usize) -> Option<CoreClaim> + '_ {
        move |core| (!taken.contains(&core)).then_some(CoreClaim { _file: None })
    }

    /// What auto (or the session's named placement) gives `text` on two free cores, where
    /// SCHED_FIFO is permitted.
    fn on_two_free_cores(text: &str) -> Placement {
        choose(&session(text), &[0, 1], true, None, machine(&[])).0
    }

    #[test]
    fn auto_shares_the_highest_free_core_and_leaves_the_lowest_to_the_machine() {
        let (p, held) = choose(&session(""), &[0, 1], true, None, machine(&[]));
        assert_eq!((p.cores, p.shared_core), (CorePlacement::Shared, Some(1)));
        // Lockstep, the default mode, does not pace, so the reason does not speak of it.
        assert!(!p.reason.contains("paces"), "{}", p.reason);
        // 1 kHz, the default rate: the plant spins and wakes the controllers.
        assert_eq!(p.pacing, PacingStrategy::Spin);
        assert!(!p.named && !p.shares_core_with_another_session && held.is_some());
        // Above 2 kHz per joint: hybrid, and everyone polls and yields.
        for rate in ["2500.0", "10000.0"] {
            let p = on_two_free_cores(&format!("mode = \"realtime\"\nrate_hz = {rate}"));
            assert_eq!(p.pacing, PacingStrategy::Hybrid, "{rate}");
            assert!(p.reason.contains("poll and yield"), "{}", p.reason);
            // It spins less of each period than a plant whose readers block.
            assert_eq!(p.spin_budget_us, Some(YIELDED_SPIN_BUDGET_US), "{rate}");
            assert!(p.reason.contains("spinning the last 20 us"), "{}", p.reason);
        }
        // A budget the session names is kept, and so is its own pacing's default budget.
        for extra in ["spin_budget_us = 35.0", "pacing = \"hybrid\""] {
            let text = format!("mode = \"realtime\"\nrate_hz = 10000.0\n[realtime]\n{extra}");
            let p = on_two_free_cores(&text);
            assert_eq!(
                (p.pacing, p.spin_budget_us),
                (PacingStrategy::Hybrid, None),
                "{extra}"
            );
        }
        // Spin pacing has no budget to choose.
        assert_eq!(on_two_free_cores("").spin_budget_us, None);
        let p = on_two_free_cores("rate_hz = 2000.0");
        assert_eq!(p.pacing, PacingStrategy::Spin);
        // One controller process: the plant spins and wakes it.
        let p = on_two_free_cores("rate_hz = 10000.0\ntopology = \"single\"");
        assert_eq!(
            (p.cores, p.pacing),
            (CorePlacement::Shared, PacingStrategy::Spin)
        );
        // With a link the plant spins and notifies each sample, which wakes the link's sender.
        let p =
            on_two_free_cores("mode = \"realtime\"\nrate_hz = 10000.0\n[link]\nkind = \"zenoh\"");
        assert_eq!(
            (p.cores, p.pacing),
            (CorePlacement::Shared, PacingStrategy::Spin)
        );
        assert!(p.reason.contains("link"), "{}", p.reason);
        // A pacing the session names is kept.
        let p = on_two_free_cores("[realtime]\npacing = \"spin\"");
        assert_eq!(
            (p.cores, p.pacing),
            (CorePlacement::Shared, PacingStrategy::Spin)
        );
        // Four cores, the top one taken: the next one down.
        let (p, _) = choose(&session(""), &[0, 1, 2, 3], true, None, machine(&[3]));
        assert_eq!(p.shared_core, Some(2));
        // A cpuset of cores 4-7: the highest allowed, not "online - 1".
        let (p, _) = choose(&session(""), &[4, 5, 6, 7], true, None, machine(&[]));
        assert_eq!(p.shared_core, Some(7));
    }

    #[test]
    fn auto_asks_for_sched_fifo_in_real_time_at_1_khz_and_below_where_permitted() {
        let fifo = |text: &str, permitted| {
            choose(&session(text), &[0, 1], permitted, None, machine(&[])).0
        };
        for topology in ["per-joint", "single"] {
            for rate in ["1000.0", "250.0"] {
                let text =
                    format!("mode = \"realtime\"\nrate_hz = {rate}\ntopology = \"{topology}\"");
                let p = fifo(&text, true);
                assert!(p.sched_fifo, "{text}");
                // A FIFO plant that spun would be throttled: it paces by hybrid.
                assert_eq!(p.pacing, PacingStrategy::Hybrid, "{text}");
                assert!(p.reason.contains("SCHED_FIFO, so that"), "{}", p.reason);
                // Where it is not permitted: SCHED_OTHER, spinning, and the report says why.
                let p = fifo(&text, false);
                assert!(!p.sched_fifo, "{text}");
                assert_eq!(p.pacing, PacingStrategy::Spin, "{text}");
                assert!(p.reason.contains("not permitted"), "{}", p.reason);
            }
        }
        // Above 1 kHz SCHED_OTHER: at 2 kHz the plant spins and wakes the controllers, above it
        // everyone polls and yields. Lockstep does not pace, nor is a link's sender woken at
        // FIFO. And what the session says is kept: rt = false, a spinning plant, or a named
        // placement.
        for text in [
            "mode = \"realtime\"\nrate_hz = 10000.0",
            "mode = \"realtime\"\nrate_hz = 2500.0",
            "mode = \"realtime\"\nrate_hz = 2000.0",
            "mode = \"realtime\"\nrate_hz = 2000.0\ntopology = \"single\"",
            "mode = \"lockstep\"",
            "mode = \"realtime\"\nrate_hz = 1000.0\n[link]\nkind = \"zenoh\"",
            "mode = \"realtime\"\n[realtime]\nrt = false",
            "mode = \"realtime\"\n[realtime]\npacing = \"spin\"",
            "mode = \"realtime\"\n[realtime]\ncores = \"any\"",
            "mode = \"realtime\"\n[realtime]\ncores = \"shared\"",
        ] {
            let p = fifo(text, true);
            assert!(!p.sched_fifo, "{text}");
            assert!(!p.reason.contains("SCHED_FIFO"), "{}", p.reason);
        }
        // rt = true is kept at 10 kHz too.
        let p = fifo(
            "mode = \"realtime\"\nrate_hz = 10000.0\n[realtime]\nrt = true",
            false,
        );
        assert!(p.sched_fifo);
        // What auto chose reaches the processes through the session file.
        let mut cfg = session("mode = \"realtime\"");
        apply(&fifo("mode = \"realtime\"", true), &mut cfg);
        assert_eq!(cfg.realtime.rt, Some(true));
        assert!(cfg.validate().is_ok());
        let again = SessionConfig::from_toml_str(&cfg.to_toml_string(), "again").expect("valid");
        assert_eq!(again.realtime.rt, Some(true));
    }

    #[test]
    fn auto_asks_for_sched_fifo_at_every_rate_and_in_lockstep_on_a_busy_machine() {
        let pick = |text: &str, permitted, busy| {
            choose(&session(text), &[0, 1], permitted, busy, machine(&[])).0
        };
        for text in [
            "",
            "mode = \"realtime\"\nrate_hz = 10000",
            "mode = \"realtime\"\nrate_hz = 2000",
        ] {
            let quiet = pick(text, true, Some(0.0));
            assert!(!quiet.sched_fifo, "{text}: {}", quiet.reason);
            let busy = pick(text, true, Some(0.9));
            assert!(busy.sched_fifo, "{text}: {}", busy.reason);
            assert!(
                busy.reason.contains("other work took 90 %"),
                "{}",
                busy.reason
            );
            let refused = pick(text, false, Some(0.9));
            assert!(!refused.sched_fifo);
            assert!(
                refused.reason.contains("is not permitted here"),
                "{}",
                refused.reason
            );
        }
        // Sharing its core with another session of ours, it keeps the quiet choice: the
        // work it saw may be that session's.
        let shared = choose(&session(""), &[0, 1], true, Some(0.9), machine(&[1])).0;
        assert!(shared.shares_core_with_another_session && !shared.sched_fifo);
        // A session that names its policy keeps it, busy or not.
        assert!(!pick("[realtime]\nrt = false", true, Some(0.9)).sched_fifo);
    }

    #[test]
    fn auto_says_when_sessions_must_share() {
        // Two cores, and another session on core 1: core 0 stays for the machine.
        let (p, held) = choose(&session(""), &[0, 1], true, None, machine(&[1]));
        assert_eq!((p.cores, p.shared_core), (CorePlacement::Shared, Some(1)));
        assert!(p.shares_core_with_another_session && held.is_none());
        assert!(p.reason.contains("share"), "{}", p.reason);
    }

    #[test]
    fn auto_falls_back_to_any_where_sharing_cannot_work() {
        let (p, _) = choose(&session(""), &[0], true, None, machine(&[]));
        assert_eq!(p.cores, CorePlacement::Any);
        assert!(p.reason.contains("1 core"), "{}", p.reason);
        let p = on_two_free_cores("[realtime]\nwait = \"spin\"");
        assert_eq!(
            (p.cores, p.pacing),
            (CorePlacement::Any, PacingStrategy::Spin)
        );
        // SCHED_FIFO: shared, paced by hybrid (a spinning FIFO plant is throttled).
        let p = on_two_free_cores("[realtime]\nrt = true");
        assert_eq!(
            (p.cores, p.pacing),
            (CorePlacement::Shared, PacingStrategy::Hybrid)
        );
    }

    #[test]
    fn a_named_placement_is_kept_exactly() {
        for (text, cores) in [
            ("[realtime]\ncores = \"any\"", CorePlacement::Any),
            ("[realtime]\ncores = \"split\"", CorePlacement::Split),
        ] {
            let (p, held) = choose(&session(text), &[0, 1], true, None, machine(&[]));
            assert_eq!((p.cores, p.shared_core, p.named), (cores, None, true));
            assert!(held.is_none());
        }
        let (p, _) = choose(
            &session("[realtime]\ncores = \"shared\"\nshared_core = 0"),
            &[0, 1],
            true,
            None,
            machine(&[0]),
        );
        assert_eq!((p.cores, p.shared_core), (CorePlacement::Shared, Some(0)));
        assert!(p.named && p.shares_core_with_another_session);
    }

    #[test]
    fn a_claim_is_exclusive_while_held() {
        // A core number no real session of this machine uses.
        let core = 1000 + std::process::id() as usize % 20;
        let first = claim(core).expect("a free core can be claimed");
        assert!(claim(core).is_none(), "claimed twice");
        drop(first);
        // A child that another test forks in this process holds a copy of the descriptor
        // until it execs (the flock goes with the open file), so the release may take a moment.
        let released = (0..100).any(|_| {
            claim(core).is_some() || {
                std::thread::sleep(std::time::Duration::from_millis(10));
                false
            }
        });
        assert!(released, "not released within 1 s");
    }
}
