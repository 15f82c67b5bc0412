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
