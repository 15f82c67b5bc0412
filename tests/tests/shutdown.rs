//! Bad input, interruption and crashed children: exit codes, messages, and nothing left behind.

use stack_tests::*;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Bad input is refused with exit code 2 and a message naming the key, the value and the
/// rule, before any process starts (no run directory, nothing in shared memory). The
/// table of these cases in docs/bad-input.md is generated here: `UPDATE_README=1 cargo test ...` rewrites it.
#[test]
fn bad_input_exits_2_before_any_process_starts() {
    let _g = ipc_lock();
    let before = iceoryx2_resources();
    let dir = scratch_dir("bad_input");
    let mut table = String::from("| input | message | exit code |\n|---|---|---|\n");
    for (i, case) in BAD_INPUTS.iter().enumerate() {
        let out_dir = dir.join("run");
        let mut args = vec![
            "run".to_string(),
            "--out".into(),
            out_dir.display().to_string(),
        ];
        if case.is_file {
            let path = dir.join(format!("case{i}.toml"));
            std::fs::write(&path, case.input).expect("write");
            args.push(path.display().to_string());
        } else {
            args.extend(case.input.split(' ').map(str::to_string));
        }
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = supervisor(&refs);
        assert_exit(&out, 2);
        let err = String::from_utf8_lossy(&out.stderr);
        for n in case.needles {
            assert!(
                err.contains(n),
                "{:?}: message {err:?} does not mention {n:?}",
                case.input
            );
        }
        assert!(
            !out_dir.exists(),
            "{:?}: a run directory was created",
            case.input
        );
        let shown = if case.is_file {
            format!("file: `{}`", case.input.replace('\n', "` `"))
        } else {
            format!("`supervisor run {}`", case.input)
        };
        let msg = message_line(&err, &dir)
            .replace(&format!("case{i}.toml"), "session.toml")
            .replace('|', "\\|");
        table.push_str(&format!(
            "| {shown} | {msg} | {} |\n",
            out.status.code().unwrap_or(-1)
        ));
    }
    assert_nothing_left(&before);
    let readme_path = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/bad-input.md");
    let readme = std::fs::read_to_string(readme_path).expect("docs/bad-input.md");
    let (begin, end) = (
        "<!-- bad-input-table:begin -->\n",
        "<!-- bad-input-table:end -->",
    );
    let (Some(b), Some(e)) = (readme.find(begin), readme.find(end)) else {
        panic!("docs/bad-input.md has no {begin:?} ... {end:?} section")
    };
    let current = &readme[b + begin.len()..e];
    if std::env::var_os("UPDATE_README").is_some() {
        let updated = format!("{}{table}{}", &readme[..b + begin.len()], &readme[e..]);
        std::fs::write(readme_path, updated).expect("write docs/bad-input.md");
    } else {
        assert_eq!(
            current, table,
            "docs/bad-input.md's table is stale: rerun with UPDATE_README=1"
        );
    }
}

/// Input that is not a regular file (a FIFO blocks a read forever, /dev/zero never ends),
/// larger than its cap, or holding a value too long to echo, and an `--out` that names a
/// file: each refused with exit code 2 and a short message naming the file, and nothing
/// started.
#[test]
fn special_oversized_and_huge_inputs_are_refused() {
    let _g = ipc_lock();
    let before = iceoryx2_resources();
    let dir = scratch_dir("special_inputs");
    let out_dir = dir.join("run");
    let fifo = |path: &std::path::Path| {
        let c = std::ffi::CString::new(path.display().to_string()).expect("path");
        // SAFETY: mkfifo on a path in our scratch directory.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0, "mkfifo");
        path.display().to_string()
    };
    // Far above the milliseconds these take; only "never ends" exceeds it.
    let budget = Duration::from_secs(30);
    let refused = |exe: &str, args: &[&str], needles: &[&str]| {
        let out = output_within(Command::new(bin(exe)).args(args), budget);
        assert_exit(&out, 2);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.len() < 2000,
            "{exe} {:?}: a {}-byte message",
            &args[..1],
            err.len()
        );
        for n in needles {
            assert!(
                err.contains(n),
                "{exe} {:?}: {err:?} lacks {n:?}",
                &args[..1]
            );
        }
    };
    let out = out_dir.display().to_string();
    let session_fifo = fifo(&dir.join("session.toml"));
    refused(
        "supervisor",
        &["run", &session_fifo, "--out", &out],
        &[&session_fifo, "named pipe"],
    );
    let report_dir = dir.join("report");
    std::fs::create_dir_all(&report_dir).expect("mkdir");
    let report_fifo = fifo(&report_dir.join("report.md"));
    refused(
        "supervisor",
        &["report", &report_dir.display().to_string()],
        &[&report_fifo, "named pipe"],
    );
    let states_fifo = fifo(&dir.join("states.json"));
    refused(
        "plant-proc",
        &["dynamics", "--states", &states_fifo],
        &[&states_fifo, "named pipe"],
    );
    let big = dir.join("big.toml");
    std::fs::write(&big, format!("#{}\n", "x".repeat(1 << 20))).expect("write");
    let big = big.display().to_string();
    refused(
        "supervisor",
        &["run", &big, "--out", &out],
        &[&big, "more than 1048576 bytes"],
    );
    let states = dir.join("states.json");
    let _ = std::fs::remove_file(&states);
    std::fs::write(&states, " ".repeat(17 << 20)).expect("write");
    refused(
        "plant-proc",
        &["dynamics", "--states", &states.display().to_string()],
        &["states file", "more than 16777216 bytes"],
    );
    // A million-character value in the file, and 100 000 characters in flags.
    let huge = dir.join("huge.toml");
    std::fs::write(&huge, format!("rate_hz = \"{}\"\n", "x".repeat(1_000_000))).expect("write");
    refused(
        "supervisor",
        &["run", &huge.display().to_string(), "--out", &out],
        &["rate_hz", "(1000000 chars)"],
    );
    let long = "x".repeat(100_000);
    refused(
        "supervisor",
        &[
            "run",
            "--step-disturbance",
            &format!("2:{long}@1"),
            "--out",
            &out,
        ],
        &["--step-disturbance", "chars)"],
    );
    refused(
        "supervisor",
        &["run", "--rate-hz", &long, "--out", &out],
        &["--rate-hz", "chars)"],
    );
    let file = dir.join("a-file");
    std::fs::write(&file, "").expect("write");
    let file = file.display().to_string();
    refused(
        "supervisor",
        &["run", "--out", &file],
        &["--out", &file, "existing file"],
    );
    assert!(!out_dir.exists(), "a run directory was created");
    assert_nothing_left(&before);
}

/// SIGINT (Ctrl-C) stops every child, writes what ran with `interrupted`, and leaves nothing.
#[test]
fn interrupt_stops_children_and_writes_what_ran() {
    let _g = ipc_lock();
    let before = iceoryx2_resources();
    // A signal to the supervisor alone (`kill`), and to its whole process group, as a
    // terminal's Ctrl-C sends it to every child too; and SIGTERM to a real-time session that
    // runs until it is stopped (issue 35).
    let lockstep: &[&str] = &["--duration-s", "60", "--rate-hz", "10000"];
    let until_stopped: &[&str] = &["--until-stopped", "--mode", "realtime", "--repeat"];
    for (whole_group, args, signal) in [
        (false, lockstep, libc::SIGINT),
        (true, lockstep, libc::SIGINT),
        (false, until_stopped, libc::SIGTERM),
    ] {
        let dir = scratch_dir(&format!("interrupt_{whole_group}_{signal}"));
        let mut cmd = Command::new(bin("supervisor"));
        cmd.args(["run", "--out", &dir.display().to_string()])
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        if whole_group {
            std::os::unix::process::CommandExt::process_group(&mut cmd, 0);
        }
        let mut child = cmd.spawn().expect("start");
        // Let it get going: its plant and three controllers on its session's services, alive
        // (another session on the machine, a soak say, is not this one).
        let session = session_of(&mut child);
        let start = Instant::now();
        while start.elapsed() < Duration::from_secs(20) {
            let running = shared_types::services::live_sessions()
                .unwrap_or_default()
                .iter()
                .any(|s| s.session == session && s.alive >= 4);
            if running {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        std::thread::sleep(Duration::from_millis(300));
        let target = if whole_group {
            -(child.id() as libc::pid_t)
        } else {
            child.id() as libc::pid_t
        };
        // SAFETY: signalling our own child (or its process group).
        unsafe { libc::kill(target, signal) };
        let out = child.wait_with_output().expect("wait");
        assert_exit(&out, 130);
        let s = summary(&dir);
        assert_eq!(s["interrupted"], true);
        let run = s["cycles_run"].as_u64().expect("count");
        assert!(run > 0 && run < 600_000, "cycles_run {run}");
        let (_, rows) = trace(&dir);
        assert_eq!(rows.len() as u64, run, "the trace holds what ran");
        assert_eq!(
            controller_pids(&s).len(),
            3,
            "every controller wrote its results"
        );
        for pid in controller_pids(&s) {
            assert!(!pid_alive(pid), "controller {pid} survived");
        }
        assert_eq!(
            iceoryx2_resources(),
            before,
            "iceoryx2 resources left behind"
        );
    }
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
            if let Some(pid) = child_pids(child.id()).into_iter().find(|p| {
                cmdline(*p)
                    .windows(2)
                    .any(|w| w[0] == "--joint" && w[1] == "2")
            }) {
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
