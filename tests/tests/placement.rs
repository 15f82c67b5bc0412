//! `cores = "auto"`: what the supervisor chooses, that it says so, that a named placement is
//! kept, and what two sessions started together get. Real sessions over real processes.

use serde_json::Value;
use stack_tests::*;
use std::process::{Command, Stdio};
use supervisor::bench::BusyLoad;

fn placement(s: &Value) -> &Value {
    &s["placement"]
}

#[test]
fn auto_is_chosen_and_said_and_a_named_placement_is_kept() {
    let _g = ipc_lock();
    let dir = scratch_dir("placement-auto");
    let allowed = shared_types::os::allowed_cores();
    let auto = dir.join("auto");
    let out = supervisor(&[
        "run",
        "--duration-s",
        "0.2",
        "--out",
        &auto.display().to_string(),
    ]);
    assert_exit(&out, 0);
    let s = summary(&auto);
    let p = placement(&s);
    assert_eq!(p["named"], false, "{p}");
    assert!(
        p["reason"].as_str().is_some_and(|r| r.starts_with("auto:")),
        "{p}"
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("placement: auto:"), "{stdout}");
    if allowed.len() >= 2 {
        assert_eq!(p["cores"], "shared", "{p}");
        let core = p["shared_core"].as_u64().expect("shared_core") as usize;
        assert_eq!(Some(&core), allowed.last(), "{p}");
        // The children read the resolved placement from the run's session file.
        let toml = std::fs::read_to_string(auto.join("session.toml")).expect("session.toml");
        assert!(toml.contains("cores = \"shared\""), "{toml}");
        assert!(toml.contains(&format!("shared_core = {core}")), "{toml}");
        // Lockstep on the shared core: the processes hand each cycle over by yielding it.
        assert_eq!(p["handoff"], "yielded", "{p}");
        assert!(stdout.contains("handoff: yielded"), "{stdout}");
    } else {
        assert_eq!(p["cores"], "any", "{p}");
    }
    for named in ["any", "split"] {
        let run = dir.join(named);
        let out = supervisor(&[
            "run",
            "--duration-s",
            "0.2",
            "--cores",
            named,
            "--out",
            &run.display().to_string(),
        ]);
        assert_exit(&out, 0);
        let s = summary(&run);
        assert_eq!(placement(&s)["cores"], named);
        assert_eq!(placement(&s)["named"], true);
        assert_eq!(placement(&s)["handoff"], "notified");
    }
}

#[test]
fn fifo_by_default_at_1_khz_clocked_under_rt_at_10_khz_and_refused_under_no_rt() {
    let _g = ipc_lock();
    let dir = scratch_dir("placement-fifo");
    let allowed = shared_types::os::allowed_cores();
    let permitted = shared_types::os::sched_fifo_permitted(80);
    let run = |name: &str, extra: &[&str]| {
        let out_dir = dir.join(name);
        let mut args = vec!["run", "--mode", "realtime"];
        if !extra.contains(&"--duration-s") {
            args.extend(["--duration-s", "0.5"]);
        }
        args.extend_from_slice(extra);
        let out_arg = out_dir.display().to_string();
        args.extend(["--out", out_arg.as_str()]);
        let out = supervisor(&args);
        assert_exit(&out, 0);
        (summary(&out_dir), out_dir)
    };
    let (s, out_dir) = run("auto", &[]);
    let p = placement(&s);
    let plant = &s["grants"]["plant"];
    let controllers = s["grants"]["controllers"].as_array().expect("controllers");
    if allowed.len() >= 2 && permitted {
        assert_eq!(p["sched_fifo"], true, "{p}");
        assert_eq!(
            (&p["pacing"], &p["handoff"]),
            (&"hybrid".into(), &"notified".into()),
            "{p}"
        );
        assert_eq!(
            (&plant["sched_fifo"], &plant["core_keeper"]),
            (&true.into(), &true.into()),
            "{plant}"
        );
        for c in controllers {
            assert_eq!(c["grants"]["sched_fifo"], true, "{c}");
        }
        let toml = std::fs::read_to_string(out_dir.join("session.toml")).expect("session.toml");
        assert!(toml.contains("rt = true"), "{toml}");
        // --rt at 10 kHz: nobody notifies, the FIFO controllers sleep until each sample is
        // due and answer it. (How many deadlines it keeps is the bench's to measure; a
        // controller that slept through its samples would answer none of them.)
        let (s, _) = run("rt-10khz", &["--rt", "--rate-hz", "10000"]);
        let p = placement(&s);
        assert_eq!(
            (&p["sched_fifo"], &p["pacing"], &p["handoff"]),
            (&true.into(), &"hybrid".into(), &"clocked".into()),
            "{p}"
        );
        assert_eq!(s["grants"]["plant"]["core_keeper"], true, "{s}");
        let cycles = s["cycles"].as_u64().expect("cycles");
        let misses = s["deadline_misses"].as_u64().expect("misses");
        assert!(
            cycles == 5000 && misses < cycles / 2,
            "{misses} of {cycles} missed"
        );
        // A stalled and a killed controller: each side looks in steps while its peer is
        // silent, the restarted controller finds the plant's schedule again, and every joint
        // tracks once more before the end. The 1.7 s after the kill leave room for a restart
        // on a busy host: in one CI run joint 3's watchdog cleared 473 ms after the kill, and
        // 0.7 s were then too few to track again.
        let (s, _) = run(
            "rt-10khz-faults",
            &[
                "--rt",
                "--rate-hz",
                "10000",
                "--duration-s",
                "2.5",
                "--controller-stall",
                "2@0.3+0.2",
                "--kill-controller",
                "3@0.8",
            ],
        );
        assert_eq!(placement(&s)["handoff"], "clocked", "{s}");
        let events = s["faults"].as_array().expect("faults");
        let restart = events
            .iter()
            .find(|e| e["event"] == "controller_restart")
            .unwrap_or_else(|| panic!("no restart in {events:?}"));
        assert_eq!(restart["resumed"], true, "{restart}");
        for joint in [2, 3] {
            let watchdog = events
                .iter()
                .find(|e| e["event"] == "watchdog" && e["joint"] == joint)
                .unwrap_or_else(|| panic!("no watchdog of joint {joint} in {events:?}"));
            assert!(watchdog["tracking_at_s"].as_f64().is_some(), "{watchdog}");
        }
    } else if allowed.len() >= 2 {
        assert_eq!(p["sched_fifo"], false, "{p}");
        assert!(
            p["reason"]
                .as_str()
                .is_some_and(|r| r.contains("not permitted")),
            "{p}"
        );
    }
    // --no-rt: the spinning SCHED_OTHER plant, which keeps its core busy itself.
    let (s, _) = run("no-rt", &["--no-rt"]);
    let p = placement(&s);
    assert_eq!(p["sched_fifo"], false, "{p}");
    let plant = &s["grants"]["plant"];
    assert_eq!(
        (&plant["sched_fifo"], &plant["core_keeper"]),
        (&false.into(), &false.into()),
        "{plant}"
    );
    if allowed.len() >= 2 {
        assert_eq!(p["pacing"], "spin", "{p}");
    }
}

#[test]
fn two_sessions_started_together_get_a_core_each_or_are_told_they_share() {
    let _g = ipc_lock();
    let dir = scratch_dir("placement-two");
    let allowed = shared_types::os::allowed_cores();
    // One per-joint session and one with a single controller process, whose auto choices
    // differ in pacing and handoff.
    let topologies = ["per-joint", "single"];
    let runs: Vec<_> = topologies.iter().map(|t| dir.join(t)).collect();
    let mut children: Vec<_> = runs
        .iter()
        .zip(topologies)
        .map(|(r, topology)| {
            Command::new(bin("supervisor"))
                .args([
                    "run",
                    "--mode",
                    "realtime",
                    "--rate-hz",
                    "10000",
                    "--duration-s",
                    "1.5",
                ])
                .args(["--topology", topology, "--out"])
                .arg(r)
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .expect("start")
        })
        .collect();
    for c in children.iter_mut() {
        assert!(c.wait().expect("wait").success());
    }
    let summaries: Vec<Value> = runs.iter().map(|r| summary(r)).collect();
    // On a shared core, per joint: the plant paces by hybrid and everyone polls and yields.
    // A single controller: the plant spins, notifies it and yields its core, and it is a
    // batch task, which does not preempt the plant. Other handoffs keep the default policy.
    let auto = [("hybrid", "yielded", 3), ("spin", "samples_notified", 1)];
    for (s, (pacing, handoff, processes)) in summaries.iter().zip(auto) {
        let p = placement(s);
        let batched = p["handoff"] == "samples_notified";
        if allowed.len() >= 2 {
            assert_eq!(
                (&p["pacing"], &p["handoff"]),
                (&pacing.into(), &handoff.into()),
                "{p}"
            );
        }
        let controllers = s["grants"]["controllers"].as_array().expect("controllers");
        assert_eq!(controllers.len(), processes);
        for c in controllers {
            assert_eq!(c["grants"]["sched_batch"], batched, "{c}");
        }
        assert_eq!(s["grants"]["plant"]["sched_batch"], false);
    }
    if allowed.len() >= 2 {
        // The yielding plant spins less of each period; the single one keeps its own budget.
        assert_eq!(placement(&summaries[0])["spin_budget_us"], 20.0);
        assert!(placement(&summaries[1])["spin_budget_us"].is_null());
    }
    let p: Vec<Value> = summaries.iter().map(|s| placement(s).clone()).collect();
    let cores: Vec<Option<u64>> = p.iter().map(|p| p["shared_core"].as_u64()).collect();
    let shares: Vec<bool> = p
        .iter()
        .map(|p| p["shares_core_with_another_session"] == true)
        .collect();
    if allowed.len() >= 3 {
        // Enough cores: one each, and one left for the rest of the machine.
        assert_ne!(cores[0], cores[1], "{p:?}");
        assert_eq!(shares, [false, false], "{p:?}");
    } else if allowed.len() == 2 {
        // One core to share and one for the machine: the second session is told it shares.
        assert_eq!(cores[0], cores[1], "{p:?}");
        assert_eq!(shares.iter().filter(|s| **s).count(), 1, "{p:?}");
    }
}

/// A shared core this machine does not let the supervisor use is bad input at launch, exit 2
/// before anything starts (the same file is valid on a machine that has that core).
#[test]
fn a_shared_core_the_machine_lacks_is_refused_at_launch() {
    let dir = scratch_dir("placement-missing-core");
    let file = dir.join("session.toml");
    std::fs::write(
        &file,
        "[realtime]\ncores = \"shared\"\nshared_core = 1000\n",
    )
    .expect("write");
    let run = dir.join("run");
    let out = supervisor(&[
        "run",
        &file.display().to_string(),
        "--out",
        &run.display().to_string(),
    ]);
    assert_exit(&out, 2);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("realtime.shared_core = 1000"), "{stderr}");
    assert!(!run.exists(), "a run directory was made");
}

/// Busy loops, one per allowed core, at nice 0, for as long as the value lives: the bench's
/// own (`bench --load`), given the time for the supervisor's look at the cores to see them.
fn busy_loops(cores: &[usize]) -> BusyLoad {
    let load = BusyLoad::start(cores.len(), cores).expect("busy loops");
    std::thread::sleep(std::time::Duration::from_millis(300));
    load
}

/// Beside a busy loop on every allowed core, auto asks for SCHED_FIFO in real time at 10 kHz
/// and in lockstep (where the machine permits it; else it says what it could not get), says
/// why, and the session ends in a bounded time: the trace writer, off the session's core,
/// is not starved by the loops either. How well it holds is the bench's (issue 31's table).
#[test]
fn beside_busy_loops_auto_asks_for_sched_fifo_and_the_session_ends() {
    let _g = ipc_lock();
    let dir = scratch_dir("placement-busy");
    let allowed = shared_types::os::allowed_cores();
    let permitted = shared_types::os::sched_fifo_permitted(80);
    let _busy = busy_loops(&allowed);
    for (name, args) in [
        ("rt10k", ["--mode", "realtime", "--rate-hz", "10000"]),
        ("lockstep", ["--mode", "lockstep", "--rate-hz", "10000"]),
    ] {
        let out_dir = dir.join(name);
        let began = std::time::Instant::now();
        let mut all = vec!["run", "--duration-s", "1"];
        all.extend(args);
        let out_arg = out_dir.display().to_string();
        all.extend(["--out", out_arg.as_str()]);
        let out = supervisor(&all);
        let wall = began.elapsed();
        assert_exit(&out, 0);
        let s = summary(&out_dir);
        let p = placement(&s);
        let reason = p["reason"].as_str().unwrap_or_default();
        assert!(reason.contains("other work took"), "{name}: {reason}");
        if allowed.len() >= 2 {
            assert_eq!(p["sched_fifo"], permitted, "{name}: {p}");
            if !permitted {
                assert!(reason.contains("is not permitted here"), "{name}: {reason}");
            }
        }
        assert_eq!(s["cycles_run"], 10000, "{name}");
        // What the run kept of its rate, and its stalls summed, are in summary.json (a pace
        // only in real time); the stall count agrees with the faults it sums.
        let stalls = s["faults"]
            .as_array()
            .expect("faults")
            .iter()
            .filter(|f| f["event"] == "plant_stall")
            .count() as u64;
        assert_eq!(
            s["stalls"]["count"].as_u64(),
            Some(stalls),
            "{name}: {}",
            s["stalls"]
        );
        let share = s["pace"]["rate_share"].as_f64();
        if name.starts_with("rt") {
            assert!(share.is_some_and(|x| x > 0.0), "{name}: {}", s["pace"]);
        } else {
            assert_eq!(s["pace"], Value::Null, "{name}");
        }
        eprintln!(
            "{name} beside busy loops: {:.2} s of wall time for 1 s, {:?} of its rate",
            wall.as_secs_f64(),
            share
        );
        // A bound that catches a session stretched fiftyfold (the trace writer starved), not
        // a performance target.
        assert!(
            wall < std::time::Duration::from_secs(30),
            "{name}: {wall:?}"
        );
    }
}

/// Without the permissions (another user, by `setpriv`: no CAP_SYS_NICE or CAP_IPC_LOCK, and
/// root's RLIMIT_RTPRIO and RLIMIT_MEMLOCK, 0 and 8 MiB here) a session beside busy loops still
/// runs, by auto's choice or asking for SCHED_FIFO (`--rt`), and its report says what it could
/// not get: the placement line, and each refusal in `granted:`. An `--rt` plant that locked
/// every future mapping under the 8 MiB limit died of SIGSEGV. Needs root (for `setpriv`).
#[test]
fn without_the_permissions_a_session_still_runs_and_says_what_was_refused() {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("not root: running as another user needs setpriv as root; left out");
        return;
    }
    let _g = ipc_lock();
    let other = OtherUser::new("nafc-stack-tests-unprivileged-");
    let theirs = &other.theirs;
    let _busy = busy_loops(&shared_types::os::allowed_cores());
    for (name, extra) in [("auto", None), ("rt", Some("--rt"))] {
        let out_dir = theirs.join(name);
        let out_arg = out_dir.display().to_string();
        let mut args = vec![
            "run",
            "--mode",
            "realtime",
            "--rate-hz",
            "1000",
            "--duration-s",
            "1",
        ];
        args.extend(extra);
        args.extend(["--out", out_arg.as_str()]);
        let mut c = other.supervisor(&args);
        c.stdin(Stdio::null());
        let out = output_within(&mut c, std::time::Duration::from_secs(120));
        assert_exit(&out, 0);
        let stdout = String::from_utf8_lossy(&out.stdout);
        let s = summary(&out_dir);
        assert_eq!(s["cycles_run"], 1000, "{name}");
        let plant = &s["grants"]["plant"];
        let refused: Vec<&str> = plant["refused"]
            .as_array()
            .expect("refused")
            .iter()
            .filter_map(Value::as_str)
            .collect();
        let reason = s["placement"]["reason"].as_str().unwrap_or_default();
        if plant["sched_fifo"] == false {
            assert!(reason.contains("is not permitted here"), "{name}: {reason}");
            if extra.is_some() {
                assert!(
                    refused.iter().any(|r| r.starts_with("SCHED_FIFO")),
                    "{name}: {refused:?}"
                );
            }
        }
        if extra.is_some() && plant["memory_locked"] == false {
            assert!(
                refused.iter().any(|r| r.starts_with("mlockall")),
                "{name}: {refused:?}"
            );
        }
        for r in &refused {
            assert!(
                stdout.contains(&format!("refused: {r}")),
                "{name}: {stdout}"
            );
        }
        eprintln!("{name} as another user beside busy loops: refused {refused:?}");
    }
}
