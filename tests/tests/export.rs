//! `supervisor export --iox2` end to end: a run's state stream written as an iceoryx2 record
//! file is republished by the iceoryx2 CLI itself (`iox2 service replay`, iceoryx2-cli
//! 0.10.0, installed into target/ if the machine has none) onto a live service of the stack's own shape, and a
//! subscriber reads every sample: the cycle, the time and the states of the trace, the
//! session's sensor noise on what the plant published, the final sample flagged final.

use shared_types::messages::{PlantSample, SAMPLE_FINAL};
use shared_types::services::{self, Role, ServiceNames};
use stack_tests::*;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The iceoryx2 CLI 0.10.0: on PATH, in ~/.cargo/bin, or installed once into target/ by this
/// test (as the Python monitor's test makes its venv), so the README's test command works on a
/// machine that has only the registry. `iox2` runs its subcommands (`iox2-service`, ...) from
/// PATH, so the command gets the directory it was found in put first on its PATH.
fn iox2() -> Command {
    let on_path = Command::new("iox2")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if on_path {
        return Command::new("iox2");
    }
    let home = std::env::var_os("HOME")
        .map(PathBuf::from)
        .unwrap_or_default();
    let installed = home.join(".cargo/bin/iox2");
    let exe = if installed.is_file() {
        installed
    } else {
        install_iox2()
    };
    let dir = exe.parent().expect("iox2's directory").to_path_buf();
    let path = std::env::var_os("PATH").unwrap_or_default();
    let paths = std::iter::once(dir).chain(std::env::split_paths(&path));
    let mut command = Command::new(&exe);
    command.env("PATH", std::env::join_paths(paths).expect("PATH"));
    command
}

/// Installs iceoryx2-cli 0.10.0 into `target/iox2-cli` once; returns its `iox2`.
fn install_iox2() -> PathBuf {
    let root = bin("supervisor")
        .parent()
        .and_then(|release| release.parent())
        .expect("target/")
        .join("iox2-cli");
    let local = root.join("bin/iox2");
    if !local.is_file() {
        let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
        let status = Command::new(cargo)
            .args(["install", "iceoryx2-cli@0.10.0", "--locked", "--root"])
            .arg(&root)
            .status()
            .expect("run cargo install");
        assert!(status.success(), "cargo install iceoryx2-cli@0.10.0 failed");
    }
    local
}

#[test]
fn iox2_republishes_an_exported_state_stream_onto_a_live_service() {
    let _ipc = ipc_lock();
    let scratch = scratch_dir("export");
    let s = |p: &std::path::Path| p.to_str().expect("utf-8 path").to_string();
    let (run, exported) = (scratch.join("run"), scratch.join("export"));
    let out = supervisor(&[
        "run",
        "--duration-s",
        "0.5",
        "--sensor-noise",
        "2:1e-4,0,0@7",
        "--out",
        &s(&run),
    ]);
    assert_exit(&out, 0);
    let out = supervisor(&["export", &s(&run), "--iox2", "--out", &s(&exported)]);
    assert_exit(&out, 0);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("501 samples"), "{stdout}");
    let (header, rows) = trace(&run);
    let col = |name: &str| header.iter().position(|h| h == name).expect("column");

    // A live state service of the stack's shape under a fresh session id, and a reader.
    let names = ServiceNames::new(&format!("export{}", std::process::id()));
    let node = services::create_node("export-test").expect("node");
    let svc = services::state_service_with_buffer(&node, &names, Role::Create, 4096)
        .expect("state service");
    let reader = services::subscriber_with_buffer(&svc, 4096).expect("subscriber");
    // iox2 finds the stack's iceoryx2 settings (this user's root path and prefix) where
    // `supervisor iceoryx2-config` says to put them.
    let iox2_cwd = scratch.join("iox2");
    std::fs::create_dir_all(iox2_cwd.join("config")).expect("mkdir");
    let settings = supervisor(&["iceoryx2-config"]);
    assert_exit(&settings, 0);
    std::fs::write(iox2_cwd.join("config/iceoryx2.toml"), &settings.stdout).expect("write");
    let mut replay = iox2()
        .current_dir(&iox2_cwd)
        .args(["service", "replay", "--input"])
        .arg(exported.join("state.iox2"))
        .arg(names.state())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run iox2 (cargo install iceoryx2-cli@0.10.0)");
    let mut got: Vec<PlantSample> = Vec::new();
    let began = Instant::now();
    let mut ended = false;
    while began.elapsed() < Duration::from_secs(60) {
        while let Some(sample) = reader.receive().expect("receive") {
            got.push(*sample.payload());
        }
        ended = ended || replay.try_wait().expect("poll iox2").is_some();
        if ended && (got.len() >= rows.len() || began.elapsed() > Duration::from_secs(30)) {
            break;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    if !ended {
        let _ = replay.kill();
    }
    let status = replay.wait().expect("reap iox2");
    assert!(ended, "iox2 service replay did not end within 60 s");
    let mut stderr = String::new();
    if let Some(mut e) = replay.stderr.take() {
        use std::io::Read;
        let _ = e.read_to_string(&mut stderr);
    }
    assert!(status.success(), "iox2 service replay failed: {stderr}");
    assert_eq!(got.len(), rows.len(), "samples received of the trace's");
    let mut noisy = 0;
    for (k, (sample, row)) in got.iter().zip(&rows).enumerate() {
        assert_eq!(sample.cycle, k as u64);
        assert_eq!(sample.t_s.to_string(), row[col("t_s")]);
        assert_eq!(
            sample.q_rad[0].to_string(),
            row[col("q1_rad")],
            "joint 1 at cycle {k}"
        );
        assert_eq!(
            sample.q_rad[2].to_string(),
            row[col("q3_rad")],
            "joint 3 at cycle {k}"
        );
        noisy += (sample.q_rad[1].to_string() != row[col("q2_rad")]) as usize;
    }
    assert!(
        noisy >= 490,
        "joint 2's published q carries the noise ({noisy} of 501)"
    );
    assert_eq!(
        got.last().map(|s| s.flags & SAMPLE_FINAL),
        Some(SAMPLE_FINAL)
    );
}
