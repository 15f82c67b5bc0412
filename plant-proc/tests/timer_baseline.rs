//! `plant-proc timer-baseline`: the bare timer loop that `supervisor bench` compares against,
//! run as the real process.

mod common;

use serde_json::Value;
use std::ffi::OsStr;

fn baseline(session: &str, busy_threads: usize) -> Value {
    let dir = tempfile::tempdir().expect("scratch dir");
    let path = dir.path().join("session.toml");
    std::fs::write(&path, session).expect("session file");
    let stdout = common::plant_proc_stdout([
        OsStr::new("timer-baseline"),
        OsStr::new("--config"),
        path.as_os_str(),
        OsStr::new("--busy-threads"),
        OsStr::new(&busy_threads.to_string()),
    ]);
    serde_json::from_slice(&stdout).expect("JSON on stdout")
}

/// The misses counted agree with the wake-up lateness recorded for every period: a period is a
/// miss when its wake-up comes at or after the deadline, so the lateness percentiles bound the
/// count from both sides. (No bound on the count itself: on this shared 2-core machine, under
/// other builds, 0.4 s at 1 kHz missed 8 to 159 of 400 periods in 24 runs.)
fn assert_misses_agree_with_lateness(v: &Value, deadline_ns: f64) {
    let cycles = v["cycles"].as_u64().expect("cycles");
    let misses = v["deadline_misses"].as_u64().expect("misses");
    // HdrHistogram keeps 3 significant digits: a value within 1 % of the deadline says nothing.
    let (below, above) = (0.99 * deadline_ns, 1.01 * deadline_ns);
    let quantiles = [
        ("p50", 0.5),
        ("p90", 0.9),
        ("p99", 0.99),
        ("p99_9", 0.999),
        ("max", 1.0),
    ];
    for (key, quantile) in quantiles {
        let late = v["wake_jitter"][key].as_f64().expect("percentile");
        // HdrHistogram's quantile q is the k-th smallest lateness, k = ceil(q cycles) (at least
        // 1): at least k periods woke that late or earlier, and at most k - 1 earlier.
        let k = ((quantile * cycles as f64).ceil() as u64).max(1);
        if late < below {
            assert!(
                misses <= cycles - k,
                "{key} {late} ns before the deadline, yet {misses} misses: {v}"
            );
        }
        if late > above {
            assert!(
                misses > cycles - k,
                "{key} {late} ns past the deadline, yet {misses} misses: {v}"
            );
        }
    }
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
        // 1 kHz with the default deadline_fraction of 0.9.
        assert_misses_agree_with_lateness(v, 900_000.0);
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
