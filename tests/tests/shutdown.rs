//! Bad input, interruption and crashed children: exit codes, messages, and nothing left behind.

use stack_tests::*;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Bad input is refused with exit code 2 and a message naming the key, before any process
/// starts (no run directory, nothing in shared memory).
#[test]
fn bad_input_exits_2_before_any_process_starts() {
    let _g = ipc_lock();
    let before = iceoryx2_resources();
    let dir = scratch_dir("bad_input");
    let unknown_key = dir.join("unknown.toml");
    std::fs::write(&unknown_key, "duration_s = 1.0\nratehz = 5.0\n").expect("write");
    let syntax = dir.join("syntax.toml");
    std::fs::write(&syntax, "duration_s = = 1.0\n").expect("write");
    let cases: Vec<(Vec<String>, Vec<&str>)> = vec![
        (vec!["--rate-hz".into(), "0".into()], vec!["rate_hz", "0"]),
        (
            vec!["--rate-hz".into(), "25000".into()],
            vec!["rate_hz", "25000", "20000"],
        ),
        (
            vec!["--duration-s".into(), "-1".into()],
            vec!["duration_s", "-1"],
        ),
        (
            vec!["--step-disturbance".into(), "4:2@2".into()],
            vec!["joint", "4"],
        ),
        (
            vec![unknown_key.display().to_string()],
            vec!["ratehz", "line 2"],
        ),
        (vec![syntax.display().to_string()], vec!["line 1"]),
        (
            vec!["/nonexistent/session.toml".into()],
            vec!["/nonexistent/session.toml"],
        ),
        (vec!["--controller".into(), "pid".into()], vec!["pid"]),
    ];
    for (args, needles) in cases {
        let out_dir = dir.join("run");
        let mut full = vec![
            "run".to_string(),
            "--out".into(),
            out_dir.display().to_string(),
        ];
        full.extend(args.iter().cloned());
        let refs: Vec<&str> = full.iter().map(String::as_str).collect();
        let out = supervisor(&refs);
        assert_exit(&out, 2);
        let err = String::from_utf8_lossy(&out.stderr);
        for n in needles {
            assert!(
                err.contains(n),
                "{args:?}: message {err:?} does not mention {n:?}"
            );
        }
        assert!(!out_dir.exists(), "{args:?}: a run directory was created");
    }
    assert_eq!(iceoryx2_resources(), before);
}

/// SIGINT (Ctrl-C) stops every child, writes what ran with `interrupted`, and leaves nothing.
#[test]
fn interrupt_stops_children_and_writes_what_ran() {
    let _g = ipc_lock();
    let before = iceoryx2_resources();
    let dir = scratch_dir("interrupt");
    let child = Command::new(bin("supervisor"))
        .args([
            "run",
            "--out",
            &dir.display().to_string(),
            "--duration-s",
            "60",
            "--rate-hz",
            "10000",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start");
    // Let it get going: the trace and logs appear once processes run.
    let start = Instant::now();
    while !dir.join("plant.log").exists() && start.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(700));
    // SAFETY: signalling our own child.
    unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGINT) };
    let out = child.wait_with_output().expect("wait");
    assert_exit(&out, 130);
    let s = summary(&dir);
    assert_eq!(s["interrupted"], true);
    let run = s["cycles_run"].as_u64().expect("count");
    assert!(run > 0 && run < 600_000, "cycles_run {run}");
    let (_, rows) = trace(&dir);
    assert_eq!(rows.len() as u64, run, "the trace holds what ran");
    for pid in controller_pids(&s) {
        assert!(!pid_alive(pid), "controller {pid} survived");
    }
    assert_eq!(
        iceoryx2_resources(),
        before,
        "iceoryx2 resources left behind"
    );
}

/// A controller that dies mid-run (here SIGKILLed from outside) is restarted and the session
/// completes; with no restarts allowed it is a runtime failure (exit 1) naming it. Either way
/// the supervisor cleans up what the dead process left in shared memory.
#[test]
fn dead_controller_is_restarted_or_reported_and_cleaned_up() {
    let _g = ipc_lock();
    let before = iceoryx2_resources();
    for max_restarts in [1, 0] {
        let dir = scratch_dir(&format!("dead_controller_{max_restarts}"));
        let cfg = dir.join("session.toml");
        std::fs::write(&cfg, format!("duration_s = 3.0\nrate_hz = 10000.0\n[supervisor]\nmax_restarts = {max_restarts}\n"))
            .expect("write");
        let child = Command::new(bin("supervisor"))
            .args([
                "run",
                &cfg.display().to_string(),
                "--out",
                &dir.join("run").display().to_string(),
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start");
        let start = Instant::now();
        let victim = loop {
            assert!(
                start.elapsed() < Duration::from_secs(20),
                "controller never started"
            );
            if let Some(pid) = child_pids(child.id())
                .into_iter()
                .find(|p| cmdline(*p).contains("--joint\u{0}2"))
            {
                break pid;
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        std::thread::sleep(Duration::from_millis(300));
        // SAFETY: the victim is a grandchild of this test, found by its command line.
        unsafe { libc::kill(victim as libc::pid_t, libc::SIGKILL) };
        let out = child.wait_with_output().expect("wait");
        let s = summary(&dir.join("run"));
        if max_restarts == 0 {
            assert_exit(&out, 1);
            let err = String::from_utf8_lossy(&out.stderr);
            assert!(err.contains("joint 2") && err.contains("signal 9"), "{err}");
        } else {
            assert_exit(&out, 0);
            assert_eq!(s["cycles_run"], s["cycles"], "the session completed");
            let restart = s["faults"]
                .as_array()
                .and_then(|f| f.iter().find(|e| e["event"] == "controller_restart"))
                .expect("a restart is reported");
            assert_eq!(restart["injected"], false);
            assert_eq!(restart["old_pid"].as_u64(), Some(victim as u64));
            assert_eq!(restart["resumed"], true);
            assert!(restart["recovery_ms"].as_f64().is_some(), "{restart}");
        }
        for pid in controller_pids(&s) {
            assert!(!pid_alive(pid), "controller {pid} survived");
        }
        assert!(!pid_alive(victim as u64));
        assert_eq!(
            iceoryx2_resources(),
            before,
            "iceoryx2 resources left behind"
        );
    }
}

/// After a supervisor is SIGKILLed, its children die with it and the next run cleans what
/// they left in shared memory, then succeeds.
#[test]
fn next_run_cleans_up_after_a_killed_supervisor() {
    let _g = ipc_lock();
    let before = iceoryx2_resources();
    let dir = scratch_dir("killed_supervisor");
    let child = Command::new(bin("supervisor"))
        .args([
            "run",
            "--out",
            &dir.join("a").display().to_string(),
            "--duration-s",
            "60",
            "--rate-hz",
            "10000",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start");
    let start = Instant::now();
    while child_pids(child.id()).len() < 4 && start.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let children = child_pids(child.id());
    assert_eq!(children.len(), 4, "plant and three controllers");
    std::thread::sleep(Duration::from_millis(500));
    let mut child = child;
    child.kill().expect("SIGKILL supervisor");
    let _ = child.wait();
    let start = Instant::now();
    while children.iter().any(|p| pid_alive(*p as u64)) && start.elapsed() < Duration::from_secs(10)
    {
        std::thread::sleep(Duration::from_millis(20));
    }
    for p in &children {
        assert!(!pid_alive(*p as u64), "child {p} outlived its supervisor");
    }
    assert_ne!(
        iceoryx2_resources(),
        before,
        "the killed processes left resources (nothing to test otherwise)"
    );
    let out = supervisor(&[
        "run",
        "--out",
        &dir.join("b").display().to_string(),
        "--duration-s",
        "0.2",
    ]);
    assert_exit(&out, 0);
    assert_eq!(iceoryx2_resources(), before, "the next run cleaned up");
}

fn child_pids(parent: u32) -> Vec<u32> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
        // Fields after the parenthesised name: state, ppid, ...
        let ppid = stat
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().nth(1))
            .and_then(|p| p.parse::<u32>().ok());
        if ppid == Some(parent) {
            out.push(pid);
        }
    }
    out
}

fn cmdline(pid: u32) -> String {
    std::fs::read(format!("/proc/{pid}/cmdline"))
        .map(|b| String::from_utf8_lossy(&b).to_string())
        .unwrap_or_default()
}
