//! The stack against its environment: processes killed at the worst moment, a stray
//! iceoryx2 configuration in the working directory, closed or full output streams and a full
//! disk, a crashed plant.

use stack_tests::*;
use std::process::{Command, Stdio};
use std::time::Duration;

/// A process SIGKILLed while iceoryx2 creates its node leaves a half-made node (a directory
/// with only its details, or monitor files in their initial state) that iceoryx2's own
/// dead-node cleanup never sees; the next run's cleanup removes them. Kills the supervisor,
/// a plant and a controller a few dozen times at 1-18 ms after start, where node creation
/// happens on this machine.
#[test]
fn nodes_half_made_by_killed_processes_are_removed_by_the_next_run() {
    let _g = ipc_lock();
    let dir = scratch_dir("half_made_nodes");
    let cfg = dir.join("session.toml");
    std::fs::write(&cfg, "duration_s = 0.2\n").expect("write session file");
    let cfg = cfg.display().to_string();
    let mut killed: Vec<u32> = Vec::new();
    for i in 0..45u32 {
        let session = format!("halfmade{}x{i}", std::process::id());
        let out = dir.join(format!("run{i}")).display().to_string();
        let (exe, args): (&str, Vec<&str>) = match i % 3 {
            0 => (
                "supervisor",
                vec!["run", "--duration-s", "0.2", "--out", &out],
            ),
            1 => (
                "plant-proc",
                vec![
                    "run",
                    "--session",
                    &session,
                    "--config",
                    &cfg,
                    "--out",
                    &out,
                ],
            ),
            _ => (
                "controller-proc",
                vec![
                    "--session",
                    &session,
                    "--config",
                    &cfg,
                    "--joint",
                    "1",
                    "--out",
                    &out,
                ],
            ),
        };
        std::fs::create_dir_all(&out).expect("run dir");
        let mut child = Command::new(bin(exe))
            .args(&args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start");
        std::thread::sleep(Duration::from_millis(1 + u64::from(i % 18)));
        killed.push(child.id());
        killed.extend(child_pids(child.id()));
        let _ = child.kill();
        let _ = child.wait();
    }
    // The supervisor's children die with it (SIGKILL on the parent's death): let them go.
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    while killed.iter().any(|&p| pid_alive(u64::from(p))) && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    let left = iceoryx2_node_entries_of(&killed);
    println!(
        "{} iceoryx2 node entries left by {} killed processes",
        left.len(),
        killed.len()
    );

    let next = dir.join("next");
    let out = supervisor(&[
        "run",
        "--duration-s",
        "0.2",
        "--out",
        &next.display().to_string(),
    ]);
    assert_exit(&out, 0);
    let left = iceoryx2_node_entries_of(&killed);
    assert!(
        left.is_empty(),
        "the next run left {} node entries of killed processes: {left:?}",
        left.len()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A `config/iceoryx2.toml` in the working directory, which iceoryx2 reads first, moves
/// nothing: every process of the session builds its iceoryx2 configuration in code, so the
/// session's services are where the stack (and `supervisor sessions`, and cleanup) look, and
/// nothing appears under the file's root path or prefix.
/// A segment iceoryx2 began and never initialised because its maker was killed (zero size,
/// write-only) hung every later process of the machine: iceoryx2 0.10 retries an empty
/// mapping forever when a dead node's cleanup opens it, and every new node cleans up dead
/// ones. Makes one from a killed plant's own service segment, as a kill at the worst moment
/// leaves it, beside a write-only segment that this test holds open (one being made now),
/// and runs a session: it must end, remove the first and leave the second.
#[test]
fn a_segment_half_made_by_a_killed_process_hangs_nothing() {
    use std::os::unix::fs::PermissionsExt;
    let _g = ipc_lock();
    let dir = scratch_dir("half_made_segment");
    let segment = half_made_segment_of_a_killed_plant(&dir);
    let held_path = format!("/dev/shm/iox2_heldby{}.dynamic", std::process::id());
    let held = std::fs::File::create(&held_path).expect("create the held segment");
    held.set_permissions(std::fs::Permissions::from_mode(0o200))
        .expect("chmod");

    let out = output_within(
        Command::new(bin("supervisor")).args([
            "run",
            "--duration-s",
            "0.2",
            "--out",
            &dir.join("next").display().to_string(),
        ]),
        Duration::from_secs(120),
    );
    let held_stayed = std::path::Path::new(&held_path).exists();
    drop(held);
    let _ = std::fs::remove_file(&held_path);
    assert_exit(&out, 0);
    assert!(
        !std::path::Path::new(&segment).exists(),
        "the half-made {segment} is still there"
    );
    assert!(held_stayed, "a segment a live process holds was removed");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_stray_iceoryx2_config_in_the_working_directory_changes_nothing() {
    let _g = ipc_lock();
    let dir = scratch_dir("stray_iceoryx2_config");
    let alt_root = dir.join("alt-root");
    std::fs::create_dir_all(dir.join("config")).expect("config dir");
    std::fs::write(
        dir.join("config/iceoryx2.toml"),
        format!(
            "[global]\nroot-path = \"{}/\"\nprefix = \"straycfg_\"\n",
            alt_root.display()
        ),
    )
    .expect("write config");
    let run = dir.join("run");
    let mut child = Command::new(bin("supervisor"))
        .args(["run", "--mode", "realtime", "--duration-s", "3", "--out"])
        .arg(&run)
        .current_dir(&dir)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start supervisor");
    // Every session seen at the stack's own root while this one runs.
    let mut seen = std::collections::BTreeSet::new();
    let status = loop {
        if let Some(status) = child.try_wait().expect("wait") {
            break status;
        }
        for s in shared_types::services::live_sessions().unwrap_or_default() {
            seen.insert(s.session);
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let stderr = child
        .stderr
        .take()
        .map(|mut e| {
            let mut s = String::new();
            let _ = std::io::Read::read_to_string(&mut e, &mut s);
            s
        })
        .unwrap_or_default();
    assert!(status.success(), "{status}: {stderr}");
    let session = summary(&run)["session_id"]
        .as_str()
        .expect("session_id")
        .to_string();
    assert!(
        seen.contains(&session),
        "session {session} was not at the stack's iceoryx2 root; seen there: {seen:?}"
    );
    assert!(!alt_root.exists(), "{} was created", alt_root.display());
    let stray: Vec<String> = std::fs::read_dir("/dev/shm")
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().to_string())
        .filter(|n| n.starts_with("straycfg_"))
        .collect();
    assert!(
        stray.is_empty(),
        "shared memory under the stray prefix: {stray:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Runs `exe args` with stdout and stderr as given, to its end: (exit code, stderr text if
/// stderr was piped).
fn run_with(exe: &str, args: &[&str], stdout: Stdio, stderr: Stdio) -> (Option<i32>, String) {
    let out = Command::new(bin(exe))
        .args(args)
        .stdin(Stdio::null())
        .stdout(stdout)
        .stderr(stderr)
        .output()
        .expect("start");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

/// A pipe whose reader has already gone (`| head -c 0`): writing to it is EPIPE.
fn closed_pipe() -> Stdio {
    let (reader, writer) = std::io::pipe().expect("pipe");
    drop(reader);
    writer.into()
}

fn dev_full() -> Stdio {
    std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/full")
        .expect("open /dev/full")
        .into()
}

/// A closed stdout ends a command quietly with its own exit code, a full one (`>/dev/full`)
/// is an error naming stdout and the OS error, and a closed or full stderr is ignored: no
/// binary panics (exit code 101), and a session run with its stderr on /dev/full or a closed
/// pipe still runs, cleans up and leaves nothing in iceoryx2's shared memory.
#[test]
fn closed_or_full_stdout_and_stderr_never_panic() {
    let _g = ipc_lock();
    let dir = scratch_dir("closed_streams");
    for (name, stderr) in [("full", dev_full()), ("closed", closed_pipe())] {
        let run = dir.join(format!("run-stderr-{name}"));
        let mut child = Command::new(bin("supervisor"))
            .args(["run", "--duration-s", "0.3", "--out"])
            .arg(&run)
            .stdout(Stdio::null())
            .stderr(stderr)
            .spawn()
            .expect("start supervisor");
        let pid = child.id();
        let status = child.wait().expect("wait");
        assert_eq!(status.code(), Some(0), "run with stderr {name}: {status}");
        let s = summary(&run);
        let session = s["session_id"].as_str().unwrap_or_default().to_string();
        let mut pids = controller_pids(&s)
            .into_iter()
            .map(|p| p as u32)
            .collect::<Vec<_>>();
        pids.push(pid);
        assert_eq!(
            iceoryx2_node_entries_of(&pids),
            Vec::<String>::new(),
            "stderr {name}: nodes left"
        );
        let live = shared_types::services::live_sessions().unwrap_or_default();
        assert!(
            live.iter().all(|l| l.session != session),
            "stderr {name}: session {session} still has services"
        );
    }
    let run = dir.join("run-stderr-full").display().to_string();
    let states = dir.join("states.json");
    std::fs::write(
        &states,
        r#"{"states": [{"q": [0, 0.1, 0.2], "qd": [0, 0, 0], "qdd": [0, 0, 0]}]}"#,
    )
    .expect("write states");
    let states = states.display().to_string();
    let printing: [(&str, Vec<&str>); 4] = [
        ("supervisor", vec!["report", &run]),
        ("supervisor", vec!["sessions"]),
        ("supervisor", vec!["run", "--help"]),
        ("plant-proc", vec!["dynamics", "--states", &states]),
    ];
    for (exe, args) in &printing {
        let (code, err) = run_with(exe, args, closed_pipe(), Stdio::piped());
        assert_eq!(code, Some(0), "{exe} {args:?} | head -c 0: {err}");
        assert!(!err.contains("panicked"), "{exe} {args:?}: {err}");
    }
    for (exe, args) in &printing[..2] {
        let (code, err) = run_with(exe, args, dev_full(), Stdio::piped());
        assert_eq!(code, Some(1), "{exe} {args:?} >/dev/full: {err}");
        assert!(
            err.contains("stdout") && err.contains("No space left on device"),
            "{exe} {args:?} >/dev/full: {err}"
        );
    }
    // Refusals whose message cannot be written still exit 2.
    let refusals: [(&str, Vec<&str>); 3] = [
        ("supervisor", vec!["run", "--rate-hz", "0"]),
        (
            "plant-proc",
            vec!["dynamics", "--states", "/nonexistent.json"],
        ),
        (
            "controller-proc",
            vec![
                "--session",
                "x",
                "--config",
                &states,
                "--joint",
                "9",
                "--out",
                "/tmp",
            ],
        ),
    ];
    for (exe, args) in &refusals {
        for stderr in [dev_full(), closed_pipe()] {
            let (code, _) = run_with(exe, args, Stdio::null(), stderr);
            assert_eq!(code, Some(2), "{exe} {args:?} 2>/dev/full");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// A full disk is named: the plant's trace on a file that refuses every byte (/dev/full)
/// makes plant-proc fail with a message naming the file and ENOSPC instead of panicking.
#[test]
fn plant_names_the_file_and_enospc_when_its_trace_cannot_be_written() {
    let dir = scratch_dir("plant_enospc");
    let cfg = dir.join("session.toml");
    std::fs::write(&cfg, "duration_s = 0.1\n").expect("write session file");
    let out = dir.join("out");
    std::fs::create_dir_all(&out).expect("out dir");
    std::os::unix::fs::symlink("/dev/full", out.join("trace.csv")).expect("symlink");
    let session = format!("enospc{}", std::process::id());
    let (code, err) = run_with(
        "plant-proc",
        &[
            "run",
            "--session",
            &session,
            "--config",
            &cfg.display().to_string(),
            "--out",
            &out.display().to_string(),
            "--handshake-timeout-s",
            "0.2",
        ],
        Stdio::null(),
        Stdio::piped(),
    );
    assert_eq!(code, Some(1), "{err}");
    assert!(
        err.contains("trace.csv") && err.contains("No space left on device"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A session whose run directory fills up (a 64 KiB tmpfs: the trace alone needs more) fails
/// with exit code 1 and a message naming the file and ENOSPC, though the plant's log on that
/// disk could not keep it. Needs `mount` (root); skipped with the reason otherwise.
#[test]
fn a_full_disk_under_the_run_directory_is_named() {
    let _g = ipc_lock();
    let dir = scratch_dir("full_disk");
    let mnt = dir.join("mnt");
    std::fs::create_dir_all(&mnt).expect("mount point");
    let mount = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=64k", "tmpfs"])
        .arg(&mnt)
        .output();
    match mount {
        Ok(o) if o.status.success() => {}
        Ok(o) => {
            println!(
                "skipped: cannot mount a tmpfs ({}): {}",
                o.status,
                String::from_utf8_lossy(&o.stderr).trim()
            );
            return;
        }
        Err(e) => {
            println!("skipped: cannot run mount: {e}");
            return;
        }
    }
    let run = mnt.join("run");
    let out = supervisor(&[
        "run",
        "--duration-s",
        "1",
        "--out",
        &run.display().to_string(),
    ]);
    let _ = Command::new("umount").arg(&mnt).status();
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert_exit(&out, 1);
    assert!(err.contains("No space left on device"), "{err}");
    assert!(!err.contains("exit code 101"), "{err}");
    assert!(
        err.contains(&run.display().to_string()),
        "names no file: {err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A plant that dies mid-run (SIGKILL: no handler, nothing written at the end) leaves its
/// trace up to shortly before: the rows are appended while the session runs, whole rows
/// each time. Waits (up to 60 s) for 300 rows on disk, kills the plant, and reads them back.
#[test]
fn a_plant_killed_mid_run_leaves_its_trace_up_to_the_kill() {
    let _g = ipc_lock();
    let dir = scratch_dir("plant_killed_trace");
    let run = dir.join("run");
    let mut sup = Command::new(bin("supervisor"))
        .args(["run", "--mode", "realtime", "--duration-s", "60", "--out"])
        .arg(&run)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start supervisor");
    let trace_path = run.join("trace.csv");
    // Whole rows only: the writer's row in flight may be half on disk.
    let rows_on_disk = || {
        std::fs::read_to_string(&trace_path)
            .map(|t| t.matches('\n').count().saturating_sub(1))
            .unwrap_or(0)
    };
    let start = std::time::Instant::now();
    let mut plant = None;
    while rows_on_disk() < 300 && start.elapsed() < Duration::from_secs(60) {
        plant = plant.or_else(|| {
            child_pids(sup.id()).into_iter().find(|&p| {
                cmdline(p)
                    .first()
                    .is_some_and(|c| c.ends_with("plant-proc"))
            })
        });
        std::thread::sleep(Duration::from_millis(20));
    }
    let before_kill = rows_on_disk();
    if let Some(p) = plant {
        // SAFETY: kill on a child of our child, found just now.
        unsafe { libc::kill(p as libc::pid_t, libc::SIGKILL) };
    }
    let _ = sup.wait();
    assert!(plant.is_some(), "no plant-proc child found");
    assert!(
        before_kill >= 300,
        "only {before_kill} trace rows on disk after {:?} of a real-time session",
        start.elapsed()
    );
    let (header, rows) = trace_up_to_a_kill(&run);
    assert!(
        rows.len() >= before_kill,
        "{} rows after the kill",
        rows.len()
    );
    for (k, r) in rows.iter().enumerate() {
        assert_eq!(r.len(), header.len(), "row {k} is not whole");
        let t: f64 = r[0].parse().expect("t_s");
        assert_eq!(t, k as f64 / 1000.0, "row {k}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
