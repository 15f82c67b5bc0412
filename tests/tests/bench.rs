//! `supervisor bench` end to end, shortened: real sessions and real timer baselines, checked
//! for what the report must hold (never for how fast anything was).

use serde_json::Value;
use shared_types::run_dir::{BENCH_FILE, BENCH_REPORT_FILE};
use stack_tests::*;

#[test]
fn bench_measures_every_combination_against_its_own_baselines_per_round() {
    let _g = ipc_lock();
    let before = iceoryx2_resources();
    let scratch = scratch_dir("bench");
    let dir = scratch.join("out");
    let out_dir = dir.display().to_string();
    let out = supervisor(&[
        "bench",
        "--rates-hz",
        "1000",
        "--duration-s",
        "0.1",
        "--cores",
        "shared",
        "--rounds",
        "2",
        "--out",
        &out_dir,
    ]);
    assert_exit(&out, 0);
    let r: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join(BENCH_FILE)).expect("bench.json"))
            .expect("json");
    // Lockstep: the shared placement runs event waits only, both topologies, 50,000 cycles.
    let lockstep = r["lockstep"].as_array().expect("lockstep");
    assert_eq!(lockstep.len(), 2, "{lockstep:?}");
    for l in lockstep {
        assert_eq!(l["cycles"].as_u64(), Some(50_000));
        assert_eq!(l["wait"], "event");
        assert!(l["ratio_to_in_process"].as_f64().expect("ratio") > 0.0);
    }
    assert!(r["in_process_cycles_per_s"].as_f64().expect("in-process") > 0.0);
    // Real time: 2 topologies x 3 waits, per round; spinning and hybrid waits on one core are
    // refused by validation, with the reason.
    let rt = r["realtime"].as_array().expect("realtime");
    assert_eq!(rt.len(), 2 * 6);
    for x in rt {
        let wait = x["wait"].as_str().expect("wait");
        match x["skipped"].as_str() {
            Some(reason) => {
                assert_ne!(wait, "event", "{x}");
                assert!(reason.contains("realtime.wait"), "{reason}");
            }
            None => {
                assert_eq!(wait, "event");
                assert_eq!(x["cycles"].as_u64(), Some(100));
                assert_eq!(x["pacing"], "spin");
                let miss = x["miss_rate"].as_f64().expect("miss rate");
                assert!((0.0..=1.0).contains(&miss));
                assert_eq!(
                    x["round_trip"]["count"].as_u64().map(|c| c <= 100),
                    Some(true)
                );
            }
        }
    }
    for round in [0, 1] {
        assert_eq!(
            rt.iter()
                .filter(|x| x["round"] == round && x["skipped"].is_null())
                .count(),
            2
        );
    }
    // The bare timer: half the session's duration just before each session and half just
    // after, pooled into its row; and once per round beside a busy thread. All on the shared
    // core.
    let timer = r["timer"].as_array().expect("timer");
    assert_eq!(timer.len(), 2 * (2 * 2 + 1), "{timer:?}");
    for t in timer {
        assert_eq!(t["cores"], "shared");
        assert_eq!(t["pacing"], "spin");
        let (cycles, busy) = match t["brackets"].is_null() {
            true => (100, 1),
            false => (50, 0),
        };
        assert_eq!(t["busy_threads"].as_u64(), Some(busy), "{t}");
        assert_eq!(t["cycles"].as_u64(), Some(cycles), "{t}");
        assert_eq!(t["wake_jitter"]["count"].as_u64(), Some(cycles), "{t}");
    }
    for x in rt.iter().filter(|x| x["skipped"].is_null()) {
        let run = x["run"].as_str().expect("run");
        let session = run.rsplit('/').next().expect("name");
        let halves: Vec<&Value> = timer
            .iter()
            .filter(|t| t["brackets"]["session"] == session)
            .collect();
        let sides: Vec<&str> = halves
            .iter()
            .map(|t| t["brackets"]["side"].as_str().expect("side"))
            .collect();
        assert_eq!(sides, ["before", "after"], "{session}");
        let misses: u64 = halves
            .iter()
            .map(|t| t["deadline_misses"].as_u64().expect("misses"))
            .sum();
        assert_eq!(
            x["timer_miss_rate"].as_f64(),
            Some(misses as f64 / 100.0),
            "{x}"
        );
    }
    // The closed loop in one process in real time: once per round, as the timer is placed
    // (both topologies share it), for half the duration; every session's row quotes it.
    let in_process = r["in_process_realtime"].as_array().expect("in-process");
    assert_eq!(in_process.len(), 2, "{in_process:?}");
    for (round, p) in in_process.iter().enumerate() {
        assert_eq!(p["round"].as_u64(), Some(round as u64), "{p}");
        assert_eq!(
            (&p["cores"], &p["pacing"]),
            (&"shared".into(), &"spin".into())
        );
        let m = &p["measured"];
        assert_eq!(m["cycles"].as_u64(), Some(50), "{p}");
        assert_eq!(m["period_work"]["count"].as_u64(), Some(50), "{p}");
        let rate = m["deadline_misses"].as_f64().expect("misses") / 50.0;
        for x in rt
            .iter()
            .filter(|x| x["round"] == round && x["skipped"].is_null())
        {
            assert_eq!(x["in_process_miss_rate"].as_f64(), Some(rate), "{x}");
        }
    }
    let md = std::fs::read_to_string(dir.join(BENCH_REPORT_FILE)).expect("bench.md");
    assert!(md.contains("## Over the rounds"), "{md}");
    assert!(md.contains("## In-process real time"), "{md}");
    assert!(md.contains("Not run"), "{md}");
    // `supervisor report` renders the same tables again from bench.json.
    let again = supervisor(&["report", &out_dir]);
    assert_exit(&again, 0);
    assert_eq!(String::from_utf8_lossy(&again.stdout).trim(), md.trim());
    let after = iceoryx2_resources();
    let new: Vec<_> = after.difference(&before).collect();
    assert!(new.is_empty(), "iceoryx2 resources left behind: {new:?}");
}

/// Issue 31: `bench --load N` measures beside N busy loops (other work on the machine), says
/// so in bench.json and bench.md, and leaves none of them behind.
#[test]
fn bench_with_load_runs_beside_busy_loops_and_ends_them() {
    let _g = ipc_lock();
    let scratch = scratch_dir("bench_load");
    let dir = scratch.join("out");
    let out = supervisor(&[
        "bench",
        "--load",
        "1",
        "--rates-hz",
        "1000",
        "--duration-s",
        "0.1",
        "--cores",
        "auto",
        "--out",
        &dir.display().to_string(),
    ]);
    assert_exit(&out, 0);
    let r: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join(BENCH_FILE)).expect("bench.json"))
            .expect("json");
    assert_eq!(
        r["load_cores"].as_array().map(Vec::len),
        Some(1),
        "{}",
        r["load_cores"]
    );
    let md = std::fs::read_to_string(dir.join(BENCH_REPORT_FILE)).expect("bench.md");
    assert!(md.contains("beside 1 busy loops"), "{md}");
    let left: Vec<u32> = std::fs::read_dir("/proc")
        .expect("/proc")
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.parse().ok())
        .filter(|&pid| cmdline(pid).iter().any(|a| a == "while :; do :; done"))
        .collect();
    assert!(left.is_empty(), "busy loops left running: {left:?}");
    let bad = supervisor(&["bench", "--load", "65"]);
    assert_exit(&bad, 2);
}

/// Issue 35: `bench --soak` runs one real-time session for its duration, watched from beside
/// it through the real processes: its windows saw every sample and count every miss the
/// session's summary does, memory and the trace's size are sampled over time, and the plots
/// are drawn. A soak whose trace would not fit on its disk is refused before anything starts.
#[test]
fn soak_watches_one_session_for_its_duration() {
    let _g = ipc_lock();
    let dir = scratch_dir("soak");
    let out = dir.join("soak");
    let o = supervisor(&[
        "bench",
        "--soak",
        "6",
        "--soak-rate-hz",
        "1000",
        "--trace-every",
        "10",
        "--out",
        &out.display().to_string(),
    ]);
    assert_exit(&o, 0);
    let r: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("soak.json")).expect("soak.json"))
            .expect("json");
    assert_eq!(r["cycles"], 6000, "{r}");
    let session = summary(&out.join("session"));
    let windows = r["windows"].as_array().expect("windows");
    assert_eq!(windows.len(), 1, "{r}");
    let seen = windows[0]["samples_seen"].as_u64().expect("seen");
    assert!(seen > 5000, "the observer saw {seen} of 6001 samples");
    let misses: u64 = windows
        .iter()
        .map(|w| w["misses"].as_u64().unwrap_or(0))
        .sum();
    assert_eq!(Some(misses), session["deadline_misses"].as_u64(), "{r}");
    assert!(windows[0]["round_trip_max_ns"].as_u64() > Some(0), "{r}");
    let memory = r["memory"].as_array().expect("memory");
    assert!(memory.len() >= 2, "{r}");
    assert!(
        memory.iter().any(|m| m["plant_rss_kib"].as_u64() > Some(0)),
        "{r}"
    );
    assert!(r["trace_bytes"].as_u64() > Some(0), "{r}");
    for f in ["soak.md", "soak_latency.svg", "soak_memory.svg"] {
        assert!(out.join(f).is_file(), "{f}");
    }
    let refused = dir.join("too-big");
    let o = supervisor(&[
        "bench",
        "--soak",
        "1000000",
        "--out",
        &refused.display().to_string(),
    ]);
    assert_exit(&o, 2);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("--trace-every"), "{stderr}");
    assert!(!refused.exists(), "the soak made its directory");
}
