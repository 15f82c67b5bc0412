//! Real time that cannot hang and comes back, and a plant that keeps rogue clients out: the
//! reliability defects, each through real processes over real iceoryx2 services.

use serde_json::Value;
use shared_types::messages::{CommandKind, JointCommand};
use shared_types::services::{self, Role, ServiceNames};
use shared_types::SessionConfig;
use stack_tests::*;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use supervisor::inprocess::run_in_process;

/// Starts `supervisor run` with `args` into `out`, its output discarded.
fn start(out: &Path, args: &[&str]) -> Child {
    Command::new(bin("supervisor"))
        .args(["run", "--out", &out.display().to_string()])
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start supervisor")
}

/// Waits for `child` at most `limit`; a run that takes longer hangs, and is killed.
fn finish(child: &mut Child, limit: Duration) -> std::process::ExitStatus {
    let start = Instant::now();
    loop {
        if let Some(status) = child.try_wait().expect("wait") {
            return status;
        }
        if start.elapsed() > limit {
            // SAFETY: kill(2) on the supervisor's process group, which its children share.
            unsafe { libc::kill(child.id() as i32, libc::SIGKILL) };
            let _ = child.wait();
            panic!("the run did not end within {limit:?}: it hung");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Sleeps until `s` seconds after `since` (a real-time session runs at wall speed).
fn wait_wall(since: Instant, s: f64) {
    let left = Duration::from_secs_f64(s).saturating_sub(since.elapsed());
    std::thread::sleep(left);
}

fn faults_of(s: &Value, event: &str) -> Vec<Value> {
    s["faults"]
        .as_array()
        .map(|a| a.iter().filter(|f| f["event"] == event).cloned().collect())
        .unwrap_or_default()
}

/// F1, F2: a controller that SIGTERM stops before the session ends is a fault, restarted
/// from the plant's record, and the plant, which waited for its command with a deadline that
/// iceoryx2 turned into "no timeout" when under 1 us, never blocks: the run ends on time.
#[test]
fn a_controller_stopped_by_sigterm_is_restarted_and_the_run_ends() {
    let _g = ipc_lock();
    let dir = scratch_dir("sigterm-controller");
    let out = dir.join("run");
    let mut child = start(&out, &["--mode", "realtime", "--duration-s", "3"]);
    let _ = session_of(&mut child);
    let since = Instant::now();
    wait_wall(since, 1.5);
    let pid = controller_of(&child, 2).expect("joint 2's controller");
    // SAFETY: kill(2) with a pid we just read.
    assert_eq!(unsafe { libc::kill(pid as i32, libc::SIGTERM) }, 0);
    let status = finish(&mut child, Duration::from_secs(60));
    assert!(status.success(), "{status}");
    let s = summary(&out);
    assert_eq!(s["cycles_run"].as_u64(), Some(3000));
    let restarts = faults_of(&s, "controller_restart");
    let r = restarts
        .iter()
        .find(|r| r["old_pid"].as_u64() == Some(u64::from(pid)))
        .unwrap_or_else(|| panic!("no restart of pid {pid}: {restarts:?}"));
    assert!(
        r["ended"]
            .as_str()
            .is_some_and(|e| e.contains("stopped by a signal before the session ended")),
        "{r}"
    );
    assert!(r["new_pid"].as_u64().is_some(), "{r}");
}

/// F3: one joint's missing command costs only that joint. The plant waits for it to the
/// deadline by the clock; `SO_RCVTIMEO` woke it a tick (4 ms) late, so the healthy joints were
/// held on 437 of the 500 stalled periods, and the watchdog took 61-72 ms, not 10 periods.
#[test]
fn one_stalled_joint_costs_only_that_joint() {
    let _g = ipc_lock();
    let dir = scratch_dir("stall-one");
    let out = dir.join("run");
    let mut child = start(
        &out,
        &[
            "--mode",
            "realtime",
            "--duration-s",
            "2",
            "--controller-stall",
            "3@1.0+0.5",
        ],
    );
    let status = finish(&mut child, Duration::from_secs(60));
    assert!(status.success(), "{status}");
    let (header, rows) = trace(&out);
    let col = |name: &str| header.iter().position(|h| h == name).expect(name);
    let (t, held1, held2, held3) = (col("t_s"), col("held1"), col("held2"), col("held3"));
    let stalled: Vec<&Vec<String>> = rows
        .iter()
        .filter(|r| {
            let t: f64 = r[t].parse().expect("t_s");
            (1.05..1.45).contains(&t)
        })
        .collect();
    let held = |c: usize| stalled.iter().filter(|r| r[c] == "1").count();
    // The stalled joint is held throughout; the healthy ones only where the machine itself
    // made the plant late (a clean run here holds about 1 in 1000; the budget is 10 %).
    assert!(held(held3) as f64 > 0.95 * stalled.len() as f64);
    for (j, c) in [(1, held1), (2, held2)] {
        assert!(
            held(c) * 10 <= stalled.len(),
            "joint {j} held on {} of {} periods while joint 3 stalled",
            held(c),
            stalled.len()
        );
    }
    let s = summary(&out);
    let trip = faults_of(&s, "watchdog")
        .into_iter()
        .find(|w| w["joint"].as_u64() == Some(3))
        .expect("joint 3's watchdog tripped");
    // 10 periods of silence at 1 kHz trip it at 1.010 s; the budget allows 20 ms of lateness.
    let tripped = trip["tripped_at_s"].as_f64().expect("tripped_at_s");
    assert!(
        (1.0..1.03).contains(&tripped),
        "watchdog tripped at {tripped} s"
    );
}

/// A rogue client of a session: it opens the session's services and sends what it is told,
/// until stopped. Its notifiers and publishers are real iceoryx2 ports of another process
/// (a thread of this test, not a child of the supervisor).
struct Rogue {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<u64>>,
}

impl Rogue {
    fn start(
        session: &str,
        what: impl FnMut(&Rogues, Option<u64>) + Send + 'static,
        notify_flood: bool,
    ) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let session = session.to_string();
        let flag = Arc::clone(&stop);
        let thread = std::thread::spawn(move || {
            let mut what = what;
            let node = services::create_node("rogue-hostile").expect("node");
            let names = ServiceNames::new(&session);
            let open = Role::Open(Duration::from_secs(20));
            let command = services::command_service(&node, &names, open).expect("command");
            let state = services::state_service(&node, &names, open).expect("state");
            let state_event =
                services::event_service(&node, &names.state_event(), open).expect("event");
            let command_event =
                services::event_service(&node, &names.command_event(), open).expect("event");
            let ports = Rogues {
                publisher: services::publisher(&command).expect("publisher"),
                subscriber: services::subscriber(&state).expect("subscriber"),
                state_notifier: services::notifier(&state_event).expect("notifier"),
                command_notifier: services::notifier(&command_event).expect("notifier"),
            };
            let mut sent = 0u64;
            while !flag.load(Ordering::Relaxed) {
                let mut newest = None;
                while let Ok(Some(s)) = ports.subscriber.receive() {
                    newest = Some(s.cycle);
                }
                what(&ports, newest);
                sent += 1;
                if notify_flood {
                    for _ in 0..200 {
                        let _ = ports.state_notifier.notify();
                        let _ = ports.command_notifier.notify();
                    }
                } else {
                    std::thread::sleep(Duration::from_micros(200));
                }
            }
            sent
        });
        Self {
            stop,
            thread: Some(thread),
        }
    }

    fn stop(mut self) -> u64 {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().map_or(0, |t| t.join().expect("rogue"))
    }
}

/// The rogue's ports.
struct Rogues {
    publisher:
        iceoryx2::port::publisher::Publisher<iceoryx2::prelude::ipc::Service, JointCommand, ()>,
    subscriber: iceoryx2::port::subscriber::Subscriber<
        iceoryx2::prelude::ipc::Service,
        shared_types::messages::PlantSample,
        (),
    >,
    state_notifier: iceoryx2::port::notifier::Notifier<iceoryx2::prelude::ipc::Service>,
    command_notifier: iceoryx2::port::notifier::Notifier<iceoryx2::prelude::ipc::Service>,
}

/// F9: a spoofed Ready during the handshake cannot start the plant before the real
/// controllers subscribe (that deadlocked lockstep in 1 of 4 tries): only a controller the
/// supervisor started, sending from its own publisher, counts.
#[test]
fn a_spoofed_ready_cannot_start_the_plant() {
    let _g = ipc_lock();
    for attempt in 0..3 {
        let dir = scratch_dir(&format!("spoofed-ready-{attempt}"));
        let out = dir.join("run");
        let mut child = start(&out, &["--duration-s", "1"]);
        let session = session_of(&mut child);
        // The rogue says Ready for every joint, as fast as it can, from the moment the
        // command service exists, with the pid of the supervisor's first child.
        let rogue = Rogue::start(
            &session,
            |p, _| {
                for j in 0..3 {
                    let _ = p.publisher.send_copy(JointCommand::ready(j, 1));
                }
                let _ = p.command_notifier.notify();
            },
            false,
        );
        let status = finish(&mut child, Duration::from_secs(60));
        rogue.stop();
        assert!(status.success(), "attempt {attempt}: {status}");
        let s = summary(&out);
        assert_eq!(s["cycles_run"].as_u64(), Some(1000), "attempt {attempt}");
        assert!(
            s["refused"]["handshakes"].as_u64() > Some(0),
            "attempt {attempt}: {}",
            s["refused"]
        );
    }
}

/// F6, F8, F10: a rogue publisher floods the session with current-cycle commands of +/-1e308
/// V, commands with a valid voltage and NaN adaptive parameters, fake Rejoins with fresh
/// (pid, start time), and a notifier floods both event services; meanwhile joint 2's
/// controller is killed and restarted. The plant applies only the commands of the
/// publishers its handshakes bound, answers only real Rejoins, records every real event, and
/// the flood costs a bounded number of wake-ups: lockstep gives exactly the in-process
/// figures, and the restart resumes finite parameters.
#[test]
fn a_rogue_flood_is_refused_and_changes_nothing() {
    let _g = ipc_lock();
    let dir = scratch_dir("rogue-flood");
    let out = dir.join("run");
    let mut child = start(&out, &["--duration-s", "3", "--kill-controller", "2@1.0"]);
    let session = session_of(&mut child);
    let mut fake_start = 1u64;
    let rogue = Rogue::start(
        &session,
        move |p, newest| {
            let Some(k) = newest else { return };
            for j in 0..3 {
                for volts in [1e308, -1e308] {
                    let _ = p.publisher.send_copy(JointCommand {
                        cycle: k,
                        joint: j,
                        kind: CommandKind::Voltage as u32,
                        voltage_v: volts,
                        ..Default::default()
                    });
                }
                let _ = p.publisher.send_copy(JointCommand {
                    cycle: k,
                    joint: j,
                    kind: CommandKind::Voltage as u32,
                    voltage_v: 1.0,
                    adaptive_parameters: [f64::NAN; 9],
                    ..Default::default()
                });
                fake_start += 1;
                let _ = p
                    .publisher
                    .send_copy(JointCommand::rejoin(j, 4242, fake_start));
            }
        },
        true,
    );
    let status = finish(&mut child, Duration::from_secs(120));
    let sent = rogue.stop();
    assert!(status.success(), "{status}");
    assert!(sent > 0);
    let s = summary(&out);
    assert_eq!(s["cycles_run"].as_u64(), Some(3000));
    let refused = &s["refused"];
    assert!(refused["commands"].as_u64() > Some(0), "{refused}");
    assert!(refused["handshakes"].as_u64() > Some(0), "{refused}");
    assert_eq!(refused["events_dropped"].as_u64(), Some(0), "{refused}");
    // A flood of notifications costs at most a few wake-ups per cycle, not one each.
    let spurious = refused["spurious_wakeups"]
        .as_u64()
        .expect("spurious_wakeups");
    assert!(spurious <= 20 * 3000, "{spurious} spurious wake-ups");
    // The real restart is there, resumed from finite parameters.
    let restart = faults_of(&s, "controller_restart");
    assert_eq!(restart.len(), 1, "{restart:?}");
    assert_eq!(restart[0]["resumed"], true, "{}", restart[0]);
    let reference = run_in_process(&SessionConfig {
        duration_s: 3.0,
        ..Default::default()
    })
    .expect("in-process")
    .figures();
    assert_undisturbed(&s, &reference);
}

/// The plant itself stopped (SIGSTOP) for 0.3 s: a plant that stood still slips its schedule,
/// and simulated time pauses with it, instead of integrating 300 periods open loop; the
/// outage is in the summary's faults (it was in none).
#[test]
fn a_stopped_plant_slips_its_schedule_and_says_so() {
    let _g = ipc_lock();
    let dir = scratch_dir("sigstop-plant");
    let out = dir.join("run");
    let mut child = start(&out, &["--mode", "realtime", "--duration-s", "2"]);
    stop_plant(&mut child, 0.8, Duration::from_millis(300));
    let status = finish(&mut child, Duration::from_secs(60));
    assert!(status.success(), "{status}");
    let s = summary(&out);
    assert_eq!(s["cycles_run"].as_u64(), Some(2000));
    let stalls = faults_of(&s, "plant_stall");
    let slipped: u64 = stalls.iter().filter_map(|f| f["periods"].as_u64()).sum();
    assert!(slipped >= 250, "slipped {slipped} periods: {stalls:?}");
}

/// Stops the session's plant-proc (SIGSTOP) `after_s` into the session, for `stopped`.
fn stop_plant(session: &mut Child, after_s: f64, stopped: Duration) {
    let _ = session_of(session);
    wait_wall(Instant::now(), after_s);
    let plant = child_pids(session.id())
        .into_iter()
        .find(|p| {
            cmdline(*p)
                .first()
                .is_some_and(|a| a.ends_with("plant-proc"))
        })
        .expect("plant-proc");
    // SAFETY: kill(2) with a pid we just read.
    unsafe {
        libc::kill(plant as i32, libc::SIGSTOP);
        std::thread::sleep(stopped);
        libc::kill(plant as i32, libc::SIGCONT);
    }
}

/// A plant stopped for a few periods, fewer than the watchdog's, is late itself: it runs those
/// cycles on held commands, and the summary tells these misses, the machine's, from the ones
/// commands caused, as `timing.csv` records them.
#[test]
fn a_plant_late_by_a_few_periods_says_which_misses_were_its_own() {
    let _g = ipc_lock();
    let dir = scratch_dir("plant-late");
    let out = dir.join("run");
    let mut child = start(&out, &["--mode", "realtime", "--duration-s", "1.5"]);
    // 3 periods at 1 kHz: under the watchdog's 10, so the schedule does not slip.
    stop_plant(&mut child, 0.8, Duration::from_millis(3));
    let status = finish(&mut child, Duration::from_secs(60));
    assert!(status.success(), "{status}");
    let s = summary(&out);
    let late = s["plant_late_cycles"].as_u64().expect("plant_late_cycles");
    let misses = s["deadline_misses"].as_u64().expect("deadline_misses");
    assert!(
        late >= 2 && late <= misses,
        "{late} plant-late of {misses} misses"
    );
    let timing =
        shared_types::timing::read_timing(&out.join(shared_types::run_dir::TIMING_FILE), 1500)
            .expect("timing.csv");
    let recorded = timing.iter().filter(|t| t.plant_late()).count() as u64;
    assert_eq!(late, recorded);
    assert!(faults_of(&s, "plant_stall").is_empty(), "{}", s["faults"]);
    let report =
        std::fs::read_to_string(out.join(shared_types::run_dir::REPORT_FILE)).expect("report.md");
    assert!(
        report.contains(&format!("{late} with the plant itself late")),
        "{report}"
    );
}

/// A replacement controller that is itself killed still counts as resumed: the plant's record
/// of answering its Rejoin says so (it read "resumed: false", since the killed replacement
/// never wrote its result).
#[test]
fn a_killed_replacement_still_shows_that_it_resumed() {
    let _g = ipc_lock();
    let dir = scratch_dir("kill-twice");
    let out = dir.join("run");
    let mut child = start(
        &out,
        &[
            "--duration-s",
            "3",
            "--kill-controller",
            "2@1.0",
            "--kill-controller",
            "2@2.0",
        ],
    );
    let status = finish(&mut child, Duration::from_secs(120));
    assert!(status.success(), "{status}");
    let s = summary(&out);
    let restarts = faults_of(&s, "controller_restart");
    assert_eq!(restarts.len(), 2, "{restarts:?}");
    for r in &restarts {
        assert_eq!(r["resumed"], true, "{r}");
    }
}

/// The stack's folder outside a run directory (core claims, live session files) is this
/// user's own: a link, a folder open to others or another user's folder in its place is
/// refused with exit 2 before anything starts, and a link planted where a core's lock goes
/// is not followed. XDG_RUNTIME_DIR moves the folder into the test's scratch directory.
#[test]
fn the_stack_s_folder_is_this_user_s_and_follows_no_link() {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let _ipc = ipc_lock();
    let before = iceoryx2_resources();
    let dir = scratch_dir("user_files");
    // A short folder: iceoryx2's sockets go in it, and a Unix socket's path is short.
    let short = tempfile::Builder::new()
        .prefix("nx")
        .tempdir_in("/tmp")
        .expect("tempdir");
    let xdg = short.path().to_path_buf();
    let root = xdg.join("nafc_stack");
    let victim = dir.join("victim");
    std::fs::create_dir(&victim).expect("mkdir");
    let run = |name: &str| {
        let out = dir.join(name);
        let o = Command::new(bin("supervisor"))
            .env("XDG_RUNTIME_DIR", &xdg)
            .args(["run", "--duration-s", "0.2", "--out"])
            .arg(&out)
            .output()
            .expect("start supervisor");
        (o, out)
    };
    let refused = |name: &str, needle: &str| {
        let (o, out) = run(name);
        assert_exit(&o, 2);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains(&root.display().to_string()) && err.contains(needle),
            "{name}: {err}"
        );
        assert!(!out.exists(), "{name}: a run directory was made");
    };

    std::os::unix::fs::symlink(&victim, &root).expect("symlink");
    refused("link", "is a symbolic link");
    std::fs::remove_file(&root).expect("rm");

    std::fs::create_dir(&root).expect("mkdir");
    std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o777)).expect("chmod");
    refused("open", "is open to other users (mode 777, must be 700)");
    std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o700)).expect("chmod");

    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } == 0 {
        std::os::unix::fs::chown(&root, Some(65534), Some(65534)).expect("chown");
        refused("theirs", "belongs to uid 65534, not to this user (uid 0)");
        std::os::unix::fs::chown(&root, Some(0), Some(0)).expect("chown");
    } else {
        eprintln!("not root: the case of another user's folder needs chown, and is left out");
    }

    // A lock file for every core is a link to the victim's folder: none is followed.
    std::fs::create_dir(root.join("cores")).expect("mkdir");
    std::fs::set_permissions(root.join("cores"), std::fs::Permissions::from_mode(0o700))
        .expect("chmod");
    let cores = shared_types::os::online_cores();
    for c in 0..cores {
        std::os::unix::fs::symlink(
            victim.join(format!("cpu{c}")),
            root.join(format!("cores/cpu{c}.lock")),
        )
        .expect("symlink");
    }
    let (o, _) = run("planted");
    assert_exit(&o, 0);
    assert_eq!(
        std::fs::read_dir(&victim).expect("ls").count(),
        0,
        "a planted link was followed"
    );
    // The live session files of the session's domain, the test domain.
    let live = format!("sessions/{}", stack_tests::test_domain());
    for sub in ["", "cores", "sessions", live.as_str()] {
        let meta = std::fs::symlink_metadata(root.join(sub)).expect("stat");
        assert_eq!(meta.mode() & 0o777, 0o700, "{sub}");
    }
    assert!(
        std::fs::read_dir(root.join(&live))
            .expect("ls")
            .next()
            .is_none(),
        "the live session file outlived its run"
    );
    assert!(iceoryx2_resources().is_subset(&before), "leftovers");
}

/// G12: a process of the same user watches the live sessions folder and, the moment a
/// session's file appears, tries to create that session's sample service first. The file
/// appears only once the plant has made every service, so the squatter finds them taken and
/// the session runs to its end.
#[test]
fn the_live_session_file_appears_only_once_the_services_exist() {
    let _ipc = ipc_lock();
    let before = iceoryx2_resources();
    let dir = scratch_dir("live_file_race");
    // This user's own folder: the squatter, this process, uses this user's iceoryx2 root.
    let sessions = shared_types::run_dir::live_sessions_dir(Some(stack_tests::test_domain()))
        .expect("sessions folder");
    let names = || -> std::collections::BTreeSet<String> {
        std::fs::read_dir(&sessions)
            .map(|d| {
                d.flatten()
                    .filter_map(|e| {
                        e.file_name()
                            .to_string_lossy()
                            .strip_suffix(".toml")
                            .map(String::from)
                    })
                    .collect()
            })
            .unwrap_or_default()
    };
    let earlier = names();
    let out = dir.join("run");
    // The child keeps this process's environment, so both find the same folder; the session
    // lasts long enough for the squatter to try on a busy machine.
    let mut child = Command::new(bin("supervisor"))
        .args(["run", "--duration-s", "2", "--out"])
        .arg(&out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start supervisor");
    let started = Instant::now();
    let session = loop {
        if let Some(s) = names().difference(&earlier).next() {
            break s.clone();
        }
        assert!(
            started.elapsed() < Duration::from_secs(30)
                && child.try_wait().expect("wait").is_none(),
            "no live session file appeared"
        );
        std::thread::yield_now();
    };
    let node = services::create_node("squatter").expect("node");
    let squatted = services::state_service(&node, &ServiceNames::new(&session), Role::Create);
    assert!(
        squatted.is_err(),
        "the live file named session {session} before its sample service existed"
    );
    drop(squatted);
    drop(node);
    let status = finish(&mut child, Duration::from_secs(60));
    assert!(status.success(), "{status}");
    assert_eq!(summary(&out)["cycles_run"].as_u64(), Some(2000));
    services::cleanup_dead_nodes();
    assert!(iceoryx2_resources().is_subset(&before), "leftovers");
}

/// G2: root and another user (nobody, by `setpriv`) run a session each at the same time on
/// this machine, after the other user planted links where the stack's shared folders used to
/// be. Each lists and watches its own session and cannot see the other's; no planted link is
/// followed; each user's folder and iceoryx2 files are its own. Needs root (for `setpriv`).
#[test]
fn two_users_run_list_and_watch_their_own_sessions_side_by_side() {
    use std::os::unix::fs::MetadataExt;
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("not root: running as another user needs setpriv as root; left out");
        return;
    }
    let _ipc = ipc_lock();
    let before = iceoryx2_resources();
    const OTHER: u32 = OtherUser::ID;
    let other = OtherUser::new("nafc-stack-tests-two-users-");
    let shared = other.shared();
    let theirs = &other.theirs;
    let victim = shared.join("victim");
    let as_other = |args: &[&str]| other.supervisor(args);
    let as_root = |args: &[&str]| {
        let mut c = Command::new(bin("supervisor"));
        c.args(args).env_remove("XDG_RUNTIME_DIR");
        c
    };
    // The other user plants links where the stack's shared folders were: the core locks
    // and a live session folder under /tmp/nafc_stack (which an older stack of root's may
    // have left; nothing uses it now).
    let _ = std::fs::remove_dir_all("/tmp/nafc_stack");
    let planted = Command::new("setpriv")
        .args([&format!("--reuid={OTHER}"), &format!("--regid={OTHER}"), "--clear-groups", "--"])
        .args(["sh", "-c"])
        .arg(format!(
            "mkdir -p /tmp/nafc_stack/cores /tmp/nafc_stack/sessions && \
             for c in 0 1 2 3 4 5 6 7; do ln -sf {v}-cpu$c /tmp/nafc_stack/cores/cpu$c.lock; done && \
             ln -sfn {v}-sessions /tmp/nafc_stack/sessions/.default",
            v = victim.display()
        ))
        .status()
        .expect("setpriv");
    let _cleanup = RemoveOnDrop("/tmp/nafc_stack".into());
    assert!(
        planted.success(),
        "the other user could not plant its links"
    );

    let root_dir = shared.join("root-run");
    let run = ["run", "--mode", "realtime", "--duration-s", "3", "--out"];
    let mut root_run = as_root(&run)
        .arg(&root_dir)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("root's run");
    let their_dir = theirs.join("run");
    let mut their_run = as_other(&run)
        .arg(&their_dir)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the other user's run");
    let root_session = session_of(&mut root_run);
    let their_session = session_of(&mut their_run);
    let listed = |c: &mut Command| {
        let o = c.output().expect("sessions");
        assert_exit(&o, 0);
        String::from_utf8_lossy(&o.stdout).to_string()
    };
    let watch = |c: &mut Command| c.output().expect("watch");
    // Both are listed to their own user only, once each session's services exist.
    let started = Instant::now();
    loop {
        let mine = listed(&mut as_root(&["sessions"]));
        let other = listed(&mut as_other(&["sessions"]));
        assert!(
            !mine.contains(&their_session),
            "root sees {their_session}: {mine}"
        );
        assert!(
            !other.contains(&root_session),
            "the other user sees {root_session}: {other}"
        );
        if mine.contains(&root_session) && other.contains(&their_session) {
            break;
        }
        assert!(
            started.elapsed() < Duration::from_secs(20),
            "root: {mine}; other: {other}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let seconds = ["--seconds", "0.5", "--timeout-s", "2", "--json"];
    let w = watch(as_root(&["watch", &root_session]).args(seconds));
    assert_exit(&w, 0);
    let w = watch(as_other(&["watch", &their_session]).args(seconds));
    assert_exit(&w, 0);
    let w = watch(as_root(&["watch", &their_session]).args(seconds));
    assert_exit(&w, 1);
    let w = watch(as_other(&["watch", &root_session]).args(seconds));
    assert_exit(&w, 1);
    let root_status = finish(&mut root_run, Duration::from_secs(60));
    let their_status = finish(&mut their_run, Duration::from_secs(60));
    let mut their_err = String::new();
    if let Some(mut e) = their_run.stderr.take() {
        use std::io::Read;
        let _ = e.read_to_string(&mut their_err);
    }
    assert!(root_status.success(), "root's run: {root_status}");
    assert!(
        their_status.success(),
        "the other user's run: {their_status}: {their_err}"
    );
    assert_eq!(summary(&root_dir)["cycles_run"].as_u64(), Some(3000));
    assert_eq!(summary(&their_dir)["cycles_run"].as_u64(), Some(3000));
    // No planted link was followed: nothing was made where they point.
    let followed: Vec<_> = std::fs::read_dir(shared)
        .expect("ls")
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("victim"))
        .map(|e| e.path())
        .collect();
    assert!(followed.is_empty(), "followed: {followed:?}");
    // Each user's folder is its own, closed to the other, with its iceoryx2 files in it.
    let other_root = Path::new("/tmp").join(format!("nafc_stack-{OTHER}"));
    let meta = std::fs::symlink_metadata(&other_root).expect("the other user's folder");
    assert_eq!((meta.uid(), meta.mode() & 0o777), (OTHER, 0o700));
    let other_iox2 = other_root.join(shared_types::services::IOX2_FOLDER);
    for sub in ["nodes", "services"] {
        let left: Vec<_> = std::fs::read_dir(other_iox2.join(sub))
            .map(|d| d.flatten().map(|e| e.path()).collect())
            .unwrap_or_default();
        assert!(left.is_empty(), "the other user's session left {left:?}");
    }
    assert!(iceoryx2_resources().is_subset(&before), "leftovers");
}

/// Removes a folder tree when dropped (a test's planted files, outside its scratch folder).
struct RemoveOnDrop(std::path::PathBuf);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// G13: the live session file a SIGKILLed supervisor could not remove goes at the next run;
/// a running session's stays.
#[test]
fn a_killed_supervisor_s_live_session_file_goes_at_the_next_run() {
    let _ipc = ipc_lock();
    let dir = scratch_dir("stale_live_file");
    // A short folder: iceoryx2's sockets go in it, and a Unix socket's path is short.
    let short = tempfile::Builder::new()
        .prefix("nx")
        .tempdir_in("/tmp")
        .expect("tempdir");
    let xdg = short.path().to_path_buf();
    // A folder too long for them is refused before anything starts.
    let long = dir.join("x".repeat(60));
    std::fs::create_dir(&long).expect("mkdir");
    let refused = Command::new(bin("supervisor"))
        .env("XDG_RUNTIME_DIR", &long)
        .args(["run", "--duration-s", "0.1", "--out"])
        .arg(dir.join("long"))
        .output()
        .expect("run");
    assert_exit(&refused, 2);
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(
        err.contains("more than the 107 a Unix socket may have"),
        "{err}"
    );
    let run = |name: &str, duration: &str, mode: &str| {
        Command::new(bin("supervisor"))
            .env("XDG_RUNTIME_DIR", &xdg)
            .args(["run", "--mode", mode, "--duration-s", duration, "--out"])
            .arg(dir.join(name))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start supervisor")
    };
    let sessions = xdg
        .join("nafc_stack/sessions")
        .join(stack_tests::test_domain());
    let live_files = || -> Vec<String> {
        std::fs::read_dir(&sessions)
            .map(|d| {
                d.flatten()
                    .map(|e| e.file_name().to_string_lossy().to_string())
                    .collect()
            })
            .unwrap_or_default()
    };
    let mut killed = run("killed", "30", "realtime");
    let session = session_of(&mut killed);
    let started = Instant::now();
    while !live_files().contains(&format!("{session}.toml")) {
        assert!(started.elapsed() < Duration::from_secs(30), "no live file");
        std::thread::sleep(Duration::from_millis(10));
    }
    // SIGKILL the supervisor and its children, as an OOM killer would.
    let mut group = vec![killed.id()];
    group.extend(child_pids(killed.id()));
    for &pid in &group {
        // SAFETY: kill(2) on processes this test started.
        unsafe { libc::kill(pid as libc::pid_t, libc::SIGKILL) };
    }
    let _ = killed.wait();
    // The children exit on their own time (a loaded machine took longer than the next run's
    // start): until then they hold their iceoryx2 nodes, and their session is alive.
    let exited = |pid: &u32| {
        std::fs::read_to_string(format!("/proc/{pid}/stat")).map_or(true, |s| {
            s.rsplit_once(')')
                .is_some_and(|(_, r)| r.trim_start().starts_with('Z'))
        })
    };
    let started = Instant::now();
    while !group.iter().all(exited) {
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "the killed processes live on"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(
        live_files().contains(&format!("{session}.toml")),
        "nothing to clean"
    );
    let next = Command::new(bin("supervisor"))
        .env("XDG_RUNTIME_DIR", &xdg)
        .args(["run", "--duration-s", "0.3", "--out"])
        .arg(dir.join("next"))
        .output()
        .expect("next run");
    assert_exit(&next, 0);
    assert!(live_files().is_empty(), "left: {:?}", live_files());
    services::cleanup_dead_nodes();
}
