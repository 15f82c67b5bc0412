//! `plant-proc timer-baseline`: the bare timer loop that `supervisor bench` compares against,
//! run as the real process.

use serde_json::Value;
use std::process::Command;

fn baseline(session: &str, busy_threads: usize) -> Value {
    let dir = tempfile::tempdir().expect("scratch dir");
    let path = dir.path().join("session.toml");
    std::fs::write(&path, session).expect("session file");
    let out = Command::new(env!("CARGO_BIN_EXE_plant-proc"))
        .args(["timer-baseline", "--config"])
        .arg(&path)
        .args(["--busy-threads", &busy_threads.to_string()])
        .output()
        .expect("run plant-proc");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON on stdout")
}

/// A sleeping timer uses almost no CPU; the loaded baseline's busy thread really spins beside
/// it for the whole run (the CPU time of the process says so), and every period is measured.
#[test]
fn loaded_baseline_really_runs_a_busy_thread() {
    let session = "mode = \"realtime\"\nrate_hz = 1000.0\nduration_s = 0.4\n";
    let idle = baseline(session, 0);
    let loaded = baseline(session, 1);
    for v in [&idle, &loaded] {
        assert_eq!(v["cycles"].as_u64(), Some(400));
        assert_eq!(v["wake_jitter"]["count"].as_u64(), Some(400));
        assert!(v["deadline_misses"].as_u64().expect("misses") <= 400);
    }
    assert_eq!(loaded["busy_threads"].as_u64(), Some(1));
    let (idle_cpu, loaded_cpu) = (
        idle["cpu_s"].as_f64().expect("cpu"),
        loaded["cpu_s"].as_f64().expect("cpu"),
    );
    // Generous on a shared machine: a thread spinning for 0.4 s gets far more than 0.1 s.
    assert!(idle_cpu < 0.1, "sleeping timer used {idle_cpu} s of CPU");
    assert!(
        loaded_cpu > 0.1,
        "busy thread used only {loaded_cpu} s of CPU"
    );
}

/// Pinned to the shared core (by default the highest core the process may use: in a
/// cpuset-restricted container not the online count - 1), the timer is granted that core and
/// paces by spinning.
#[test]
fn shared_core_baseline_is_pinned_and_spins() {
    let v = baseline(
        "mode = \"realtime\"\nrate_hz = 1000.0\nduration_s = 0.2\n[realtime]\ncores = \"shared\"\n",
        0,
    );
    assert_eq!(
        v["grants"]["pinned_core"].as_u64(),
        Some(shared_types::os::highest_allowed_core() as u64),
        "{v}"
    );
    // Spinning through 0.2 s of periods costs most of that in CPU.
    assert!(v["cpu_s"].as_f64().expect("cpu") > 0.05, "{v}");
}
