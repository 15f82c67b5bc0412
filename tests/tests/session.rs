//! Real control sessions: supervisor, plant-proc and controller-proc as separate processes
//! over real iceoryx2 services.

use serde_json::Value;
use shared_types::run_dir;
use shared_types::SessionConfig;
use stack_tests::*;
use supervisor::inprocess::run_in_process;

fn run_ok(dir: &std::path::Path, extra: &[&str]) -> Value {
    let out_dir = dir.display().to_string();
    let mut args = vec!["run", "--out", out_dir.as_str()];
    args.extend_from_slice(extra);
    let out = supervisor(&args);
    assert_exit(&out, 0);
    summary(dir)
}

/// `supervisor replay RECORDED --out OUT` compares `rows` trace rows and finds them identical.
fn assert_replays_identically(recorded: &std::path::Path, out: &std::path::Path, rows: u64) {
    let replay = supervisor(&[
        "replay",
        &recorded.display().to_string(),
        "--out",
        &out.display().to_string(),
    ]);
    assert_exit(&replay, 0);
    let report: Value = serde_json::from_str(
        &std::fs::read_to_string(out.join(run_dir::REPLAY_FILE)).expect("replay.json"),
    )
    .expect("json");
    assert_eq!(report["identical"], true, "{report}");
    assert_eq!(report["rows_compared"], rows, "{report}");
}

fn assert_nothing_left(before: &std::collections::BTreeSet<String>, s: &Value) {
    let after = iceoryx2_resources();
    let new: Vec<_> = after.difference(before).collect();
    assert!(new.is_empty(), "iceoryx2 resources left behind: {new:?}");
    for pid in controller_pids(s) {
        assert!(!pid_alive(pid), "controller process {pid} survived the run");
    }
}

/// The control loops allocate nothing of their own: every allocation a process counted during
/// its cycles is the one iceoryx2 0.10 makes per loaned sample (an `Rc` in `loan_uninit`).
fn assert_loops_allocate_only_iceoryx2_loans(dir: &std::path::Path) {
    let mut files = vec![dir.join(run_dir::PLANT_RESULT_FILE)];
    for c in summary(dir)["grants"]["controllers"]
        .as_array()
        .expect("controllers")
    {
        let joints: Vec<usize> =
            serde_json::from_value(c["joints"].clone()).expect("controller joints");
        let pid = c["pid"].as_u64().expect("controller pid") as u32;
        files.push(run_dir::ControllerFiles::new(dir, &joints, pid).result);
    }
    assert!(
        files.len() >= 2,
        "no controller results in {}",
        dir.display()
    );
    for f in files {
        let v: Value =
            serde_json::from_str(&std::fs::read_to_string(&f).expect("read")).expect("json");
        let (allocations, loans) = (v["loop_allocations"].as_u64(), v["iceoryx2_loans"].as_u64());
        assert!(loans > Some(0), "{}: no loans counted", f.display());
        assert_eq!(
            allocations,
            loans,
            "{}: allocations beyond iceoryx2's per-loan Rc",
            f.display()
        );
    }
}

/// Compares the summary's per-joint figures with the in-process loop's to 1e-12 (relative).
fn assert_same_figures(s: &Value, cfg: &SessionConfig) {
    let reference = run_in_process(cfg).expect("in-process run");
    let figures = reference.figures();
    for (j, f) in figures.iter().enumerate() {
        let joint = &s["joints"][j];
        for (key, ours) in [
            ("max_abs_error_rad", f.max_abs_error_rad),
            ("mean_abs_error_rad", f.mean_abs_error_rad),
            ("max_abs_estimation_error_v", f.max_abs_estimation_error_v),
            ("max_abs_voltage_v", f.max_abs_voltage_v),
        ] {
            let theirs = joint[key].as_f64().expect("number");
            assert!(
                (ours - theirs).abs() <= 1e-12 * ours.abs(),
                "joint {} {key}: in-process {ours:e}, session {theirs:e}",
                j + 1
            );
        }
        assert_eq!(
            joint["saturated_samples"].as_u64(),
            Some(f.saturated_samples)
        );
    }
}

/// SPEC §5 table, joint 2 at 1 kHz, through real processes: the lockstep session gives the
/// in-process loop's figures and matches tests/fixtures/closed_loop.json's nafc_default_upright_1kHz.
#[test]
fn lockstep_default_session_reproduces_in_process_and_reference_figures() {
    let _g = ipc_lock();
    let before = iceoryx2_resources();
    let dir = scratch_dir("lockstep_default");
    let s = run_ok(&dir, &[]);
    assert_eq!(s["mode"], "lockstep");
    assert_eq!(s["cycles"].as_u64(), Some(5000));
    assert_eq!(s["cycles_run"].as_u64(), Some(5000));
    assert_eq!(s["deadline_misses"].as_u64(), Some(0));
    assert_eq!(
        controller_pids(&s).len(),
        3,
        "per-joint topology runs three controller processes"
    );
    assert_same_figures(&s, &SessionConfig::default());
    let refs = fixture_json("closed_loop.json");
    let r = &refs["nafc_default_upright_1kHz"]["summary"];
    for j in 0..3 {
        for (key, theirs) in [
            ("max_abs_error_rad", "max_e"),
            ("mean_abs_error_rad", "mean_e"),
            ("max_abs_voltage_v", "max_v"),
        ] {
            let ours = s["joints"][j][key].as_f64().expect("number");
            let theirs = r[theirs][j].as_f64().expect("number");
            assert!(
                (ours - theirs).abs() <= 0.01 * theirs,
                "joint {} {key}: {ours:e} vs reference {theirs:e}",
                j + 1
            );
        }
    }
    let (header, rows) = trace(&dir);
    assert_eq!(header[0], "t_s");
    assert_eq!(rows.len(), 5001, "one row per sample k = 0..N");
    for name in [
        "round_trip.hgrm",
        "controller_compute.hgrm",
        run_dir::CONTROLLER_COMPUTE_HIST,
        run_dir::SESSION_FILE,
    ] {
        assert!(dir.join(name).is_file(), "{name} missing");
    }
    assert!(s["latency_ns"]["controller_compute"]["count"].as_u64() >= Some(15_000));
    assert_loops_allocate_only_iceoryx2_loans(&dir);
    assert_eq!(s["latency_ns"]["round_trip"]["count"].as_u64(), Some(5000));
    assert_nothing_left(&before, &s);
}

/// The default session from q0 = 0 at 10 kHz is the paper's law to the bit, through the real
/// processes: its saturated start transient (50 commands on joint 2 in the first 30 ms) is not
/// a limit cycle, and the breaker that fired on it 13 times leaves it alone.
#[test]
fn default_session_from_q0_zero_at_10khz_is_the_law_alone_to_the_bit() {
    let _g = ipc_lock();
    let dir = scratch_dir("q0_zero_law");
    let start = "rate_hz = 10000.0\nduration_s = 0.5\n[plant]\ninitial_q_rad = [0.0, 0.0, 0.0]\n";
    let alone = format!("{start}[controller]\nlimit_cycle_reentry = false\nshape_guard = false\n");
    let mut columns = Vec::new();
    for (name, text) in [("default", start.to_string()), ("alone", alone)] {
        let file = dir.join(format!("{name}.toml"));
        std::fs::write(&file, text).expect("write session");
        let out = dir.join(name);
        run_ok(&out, &[&file.display().to_string()]);
        let (header, rows) = trace(&out);
        let wanted: Vec<usize> = (0..header.len())
            .filter(|&i| header[i].starts_with('v') || header[i].starts_with("f_hat"))
            .collect();
        assert_eq!(wanted.len(), 6, "{header:?}");
        let saturated = header
            .iter()
            .position(|h| h == "saturated2")
            .expect("saturated2");
        columns.push((
            rows.iter()
                .map(|r| wanted.iter().map(|&i| r[i].clone()).collect::<Vec<_>>())
                .collect::<Vec<_>>(),
            rows.iter()
                .filter(|r| r[saturated] == "1" || r[saturated] == "true")
                .count(),
        ));
    }
    assert!(
        columns[1].1 > 0,
        "the start transient no longer saturates joint 2"
    );
    assert_eq!(columns[0].0.len(), 5001);
    assert!(
        columns[0] == columns[1],
        "the default's commands differ from the law alone's"
    );
}

/// SPEC §4: a real-time run gives exactly the lockstep numbers up to its first deadline miss
/// (all of them when nothing misses); a miss holds the previous command and is counted.
#[test]
fn realtime_1khz_equals_lockstep_until_a_deadline_miss() {
    let _g = ipc_lock();
    let before = iceoryx2_resources();
    let lock_dir = scratch_dir("rt_lockstep");
    run_ok(&lock_dir, &["--duration-s", "1"]);
    let (header, lock_rows) = trace(&lock_dir);
    let held: Vec<usize> = header
        .iter()
        .enumerate()
        .filter(|(_, h)| h.starts_with("held"))
        .map(|(i, _)| i)
        .collect();
    // Unpinned and sleeping, then every process on one core with the plant pacing by spin.
    // (A positive nice is always granted, so the grant can be checked anywhere.)
    for (name, extra) in [
        ("any", &["--cores", "any"][..]),
        ("shared", &["--cores", "shared", "--nice", "5"][..]),
    ] {
        let rt_dir = scratch_dir(&format!("rt_realtime_{name}"));
        let mut args = vec!["--duration-s", "1", "--mode", "realtime"];
        args.extend_from_slice(extra);
        let s = run_ok(&rt_dir, &args);
        assert_eq!(s["mode"], "realtime");
        assert_eq!(s["cycles_run"].as_u64(), Some(1000));
        assert_eq!(s["latency_ns"]["wake_jitter"]["count"].as_u64(), Some(1000));
        let (_, rt_rows) = trace(&rt_dir);
        assert_eq!(lock_rows.len(), rt_rows.len());
        let first_miss = rt_rows
            .iter()
            .position(|r| held.iter().any(|&i| r[i] == "1"));
        let misses = s["deadline_misses"].as_u64().expect("count");
        assert_eq!(
            first_miss.is_none(),
            misses == 0,
            "{name}: held commands and counted misses agree"
        );
        // Rows before the first miss are bit-identical; the missed row still has the same state.
        let identical = first_miss.unwrap_or(rt_rows.len());
        for k in 0..identical {
            assert_eq!(
                lock_rows[k], rt_rows[k],
                "{name}: row {k} differs before any miss"
            );
        }
        if let Some(k) = first_miss {
            assert_eq!(
                lock_rows[k][..6],
                rt_rows[k][..6],
                "{name}: the state at the first missed cycle is the lockstep state"
            );
        }
        let grants = &s["grants"];
        let cores: Vec<Option<u64>> = std::iter::once(&grants["plant"])
            .chain(grants["controllers"].as_array().expect("controllers"))
            .map(|g| g["grants"].as_object().map_or(g, |_| &g["grants"])["pinned_core"].as_u64())
            .collect();
        assert_eq!(cores.len(), 4, "{name}: plant and three controllers");
        let nice: Vec<Option<i64>> = std::iter::once(&grants["plant"])
            .chain(grants["controllers"].as_array().expect("controllers"))
            .map(|g| g["grants"].as_object().map_or(g, |_| &g["grants"])["nice"].as_i64())
            .collect();
        let expected_nice = (name == "shared").then_some(5);
        assert!(
            nice.iter().all(|n| *n == expected_nice),
            "{name}: nice {nice:?}"
        );
        let expected = match name {
            // The highest core this process may use, which the supervisor and its children
            // inherit: in a cpuset-restricted container that is not the online count - 1.
            "shared" => Some(shared_types::os::highest_allowed_core() as u64),
            _ => None,
        };
        assert!(
            cores.iter().all(|c| *c == expected),
            "{name}: cores {cores:?}, expected all {expected:?}"
        );
        assert_loops_allocate_only_iceoryx2_loans(&rt_dir);
        // Nobody restarted, so the plant resumed nobody, however the controllers' repeated
        // Ready messages interleaved with the first sample.
        let plant: Value = serde_json::from_str(
            &std::fs::read_to_string(rt_dir.join("plant.json")).expect("plant.json"),
        )
        .expect("json");
        let resumes = plant["events"]
            .as_array()
            .expect("events")
            .iter()
            .filter(|e| e["kind"] == "resume_sent")
            .count();
        assert_eq!(resumes, 0, "{name}: resumes sent without a restart");
        eprintln!("real time 1 kHz, cores {name}: {misses} deadline misses; {identical} of {} rows bit-identical to lockstep", rt_rows.len());
        assert_nothing_left(&before, &s);
    }
}

/// The `single` topology runs one controller process for all joints, with the same numbers.
#[test]
fn single_topology_runs_one_controller_process_with_the_same_numbers() {
    let _g = ipc_lock();
    let before = iceoryx2_resources();
    let dir = scratch_dir("single");
    let s = run_ok(&dir, &["--topology", "single", "--duration-s", "1"]);
    let controllers = s["grants"]["controllers"].as_array().expect("controllers");
    assert_eq!(controllers.len(), 1);
    assert_eq!(controllers[0]["joints"], serde_json::json!([1, 2, 3]));
    let cfg = SessionConfig {
        duration_s: 1.0,
        ..Default::default()
    };
    assert_same_figures(&s, &cfg);
    assert_nothing_left(&before, &s);
}

/// Two sessions at once on one machine never cross: each gives its own in-process figures.
#[test]
fn two_sessions_at_once_do_not_cross() {
    let _g = ipc_lock();
    let before = iceoryx2_resources();
    let a = scratch_dir("two_a");
    let b = scratch_dir("two_b");
    let (a_s, b_s) = (a.display().to_string(), b.display().to_string());
    let ta = std::thread::spawn(move || supervisor(&["run", "--out", &a_s, "--duration-s", "1"]));
    let tb = std::thread::spawn(move || {
        supervisor(&[
            "run",
            "--out",
            &b_s,
            "--duration-s",
            "1",
            "--controller",
            "none",
        ])
    });
    let (oa, ob) = (ta.join().expect("thread"), tb.join().expect("thread"));
    assert_exit(&oa, 0);
    assert_exit(&ob, 0);
    let (sa, sb) = (summary(&a), summary(&b));
    assert_ne!(sa["session_id"], sb["session_id"]);
    let mut cfg = SessionConfig {
        duration_s: 1.0,
        ..Default::default()
    };
    assert_same_figures(&sa, &cfg);
    cfg.controller.kind = shared_types::config::ControllerKind::None;
    assert_same_figures(&sb, &cfg);
    assert_nothing_left(&before, &sa);
    assert_nothing_left(&before, &sb);
}

/// `supervisor run` says its session id at once, and `supervisor sessions` lists it while it runs.
#[test]
fn running_session_is_announced_and_listed() {
    use std::io::BufRead;
    let _g = ipc_lock();
    let dir = scratch_dir("sessions");
    let mut child = std::process::Command::new(bin("supervisor"))
        .args([
            "run",
            "--out",
            &dir.display().to_string(),
            "--mode",
            "realtime",
            "--duration-s",
            "3",
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start");
    let mut first = String::new();
    let stderr = child.stderr.take().expect("stderr");
    std::io::BufReader::new(stderr)
        .read_line(&mut first)
        .expect("read");
    let id = first
        .strip_prefix("session ")
        .and_then(|r| r.split(':').next())
        .unwrap_or_else(|| panic!("first line {first:?} does not announce the session"))
        .to_string();
    assert!(first.contains("nafc-monitor attach"), "{first}");
    let start = std::time::Instant::now();
    let mut listed = false;
    while start.elapsed() < std::time::Duration::from_secs(3) && !listed {
        let out = supervisor(&["sessions"]);
        listed = String::from_utf8_lossy(&out.stdout)
            .lines()
            .any(|l| l.starts_with(&id));
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    assert!(listed, "session {id} was never listed");
    assert!(child.wait().expect("wait").success());
    assert_eq!(summary(&dir)["session_id"], id.as_str());
    let after = supervisor(&["sessions"]);
    assert!(
        !String::from_utf8_lossy(&after.stdout).contains(&id),
        "a finished session is still listed"
    );
}

/// Issue 35: a session past the 1,000,000 cycles a session was once capped at. The plant's
/// trace and timing pass through rings to its writer, so its memory is the rings' whatever the
/// session's length: 1,100,000 cycles (110 s at 10 kHz, in lockstep) take no more of the
/// plant's memory than 100,000, where the whole trace in memory took 234 MB for 600,000. The
/// long run keeps every 100th sample in its trace (`--trace-every`, 11,001 rows in order)
/// split into parts of about 1 MB (`--trace-rotate-mb`, rosbag2's splitting), its figures
/// come from every sample, and a replay of it through the processes reproduces its trace, row
/// for row across the parts, bit for bit.
#[test]
fn a_session_past_a_million_cycles_keeps_the_plant_s_memory_flat_and_replays() {
    let _g = ipc_lock();
    let dir = scratch_dir("long_ring");
    let mut peak_kib = Vec::new();
    for (seconds, every, rotate) in [("10", "1", "0"), ("110", "100", "1")] {
        let out = dir.join(format!("run{seconds}"));
        let s = run_ok(
            &out,
            &[
                "--duration-s",
                seconds,
                "--rate-hz",
                "10000",
                "--trace-every",
                every,
                "--trace-rotate-mb",
                rotate,
            ],
        );
        assert_eq!(
            s["trace_rows_dropped"].as_u64(),
            Some(0),
            "lockstep drops nothing"
        );
        peak_kib.push(s["plant_max_rss_kib"].as_u64().expect("plant_max_rss_kib"));
    }
    let (short, long) = (peak_kib[0], peak_kib[1]);
    assert!(short > 0, "the plant reports its memory");
    assert!(
        long <= short + short / 10 && long < 64 * 1024,
        "the plant's peak memory grew with the session: {short} KiB for 100,000 cycles, {long} KiB for 1,100,000"
    );
    let long_run = dir.join("run110");
    let s = summary(&long_run);
    assert_eq!(s["cycles_run"], 1_100_000);
    assert!(
        !long_run.join(run_dir::TRACE_FILE).exists(),
        "a split trace has parts only"
    );
    let parts = run_dir::trace_files(&long_run);
    assert!(parts.len() >= 10, "{} parts of about 1 MB", parts.len());
    let header = shared_types::trace::header().join(",");
    let mut rows = 0u64;
    for part in &parts {
        let text = std::fs::read_to_string(part).expect("part");
        assert!(
            text.len() <= 1_100_000,
            "{}: {} bytes",
            part.display(),
            text.len()
        );
        let mut lines = text.lines();
        assert_eq!(lines.next(), Some(header.as_str()), "{}", part.display());
        for line in lines {
            let t: f64 = line
                .split(',')
                .next()
                .and_then(|x| x.parse().ok())
                .expect("t_s");
            assert!(
                (t - rows as f64 * 0.01).abs() < 1e-9,
                "row {rows} is not sample {}: t = {t}",
                rows * 100
            );
            rows += 1;
        }
    }
    assert_eq!(rows, 11_001);
    assert_replays_identically(&long_run, &dir.join("replay"), 11_001);
}

/// Issue 35: the binary trace (`--trace-format zstd`) holds the values the CSV trace holds,
/// to the bit, split into parts as the CSV one is, at about a fifteenth of its size; its
/// loops allocate nothing more than with CSV, and its replay is bit-identical.
#[test]
fn the_binary_trace_holds_the_csv_traces_values_and_replays() {
    let _g = ipc_lock();
    let dir = scratch_dir("binary_trace");
    // 40,001 rows: about 2.6 MB of binary trace, so three parts of 1 MB.
    let session = ["--duration-s", "4", "--rate-hz", "10000"];
    let csv_run = dir.join("csv");
    let s = run_ok(&csv_run, &session);
    assert_eq!(s["trace"]["format"], "csv", "{}", s["trace"]);
    assert_eq!(s["trace"]["auto"], true);
    let zst_run = dir.join("zst");
    let mut args = session.to_vec();
    args.extend(["--trace-format", "zstd", "--trace-rotate-mb", "1"]);
    let z = run_ok(&zst_run, &args);
    assert_eq!(z["trace"]["format"], "zstd", "{}", z["trace"]);
    assert_loops_allocate_only_iceoryx2_loans(&zst_run);
    let parts = run_dir::trace_files(&zst_run);
    assert!(parts.len() >= 3, "{parts:?}");
    assert!(parts.iter().all(|p| run_dir::is_zst_trace(p)), "{parts:?}");
    let (csv_bytes, zst_bytes) = (
        s["trace"]["bytes"].as_u64().expect("bytes"),
        z["trace"]["bytes"].as_u64().expect("bytes"),
    );
    assert_eq!(z["trace"]["files"].as_u64(), Some(parts.len() as u64));
    println!(
        "trace of 40,001 rows: CSV {csv_bytes} B, zstd {zst_bytes} B in {} parts",
        parts.len()
    );
    // Measured: 16 times smaller at 10 kHz (3.2 MB against 52.1 MB for 5 s).
    assert!(
        zst_bytes * 8 < csv_bytes,
        "binary {zst_bytes} B against CSV {csv_bytes} B"
    );
    let a = supervisor::trace::Trace::read_run(&csv_run, usize::MAX).expect("csv");
    let b = supervisor::trace::Trace::read_run(&zst_run, usize::MAX).expect("zst");
    assert_eq!(a.header, b.header);
    assert_eq!(a.len(), 40_001);
    for name in &a.header {
        let (x, y) = (a.column(name).expect(name), b.column(name).expect(name));
        let differs = x
            .iter()
            .zip(y)
            .position(|(u, v)| u.to_bits() != v.to_bits());
        assert_eq!(differs, None, "column {name}");
    }
    assert_replays_identically(&zst_run, &dir.join("replay"), 40_001);
}

/// Issue 35: `--repeat` keeps the arm moving for the whole session: the move goes back to q0
/// at 2T = 10 s and out again, through the real processes, and the controllers, which compute
/// the reference from the sample time alone, track it all the way.
#[test]
fn a_repeated_move_goes_back_and_forth_for_the_whole_session() {
    let _g = ipc_lock();
    let dir = scratch_dir("repeat");
    let s = run_ok(
        &dir,
        &["--duration-s", "12", "--rate-hz", "1000", "--repeat"],
    );
    for j in 0..3 {
        assert!(max_e(&s, j) < 2e-3, "joint {}: {}", j + 1, max_e(&s, j));
    }
    let (header, rows) = trace(&dir);
    let col = |name: &str| header.iter().position(|h| h == name).expect(name);
    let (q1, q1_d) = (col("q1_rad"), col("q1_desired_rad"));
    let at = |t: usize, c: usize| -> f64 { rows[t * 1000][c].parse().expect("number") };
    // Out by 2 rad at 5 s, back at 10 s, on the way out again at 12 s.
    assert!((at(5, q1_d) - 2.0).abs() < 1e-12);
    assert!(at(10, q1_d).abs() < 1e-12);
    assert!(at(12, q1_d) > 0.5);
    for t in [5, 10, 12] {
        assert!((at(t, q1) - at(t, q1_d)).abs() < 2e-3, "t = {t} s");
    }
}

/// Issue 32: a session that names no domain runs in the one `NAFC_DOMAIN` names (the tests'
/// own, [`stack_tests::test_domain`]), and says so in its session file and report; a bad
/// value is refused with exit 2 before anything starts, naming the variable.
#[test]
fn nafc_domain_chooses_the_domain_and_a_bad_one_is_refused() {
    let _g = ipc_lock();
    let dir = scratch_dir("nafc_domain");
    let run = dir.join("run");
    let out = supervisor(&[
        "run",
        "--duration-s",
        "0.2",
        "--out",
        &run.display().to_string(),
    ]);
    assert_exit(&out, 0);
    let cfg = SessionConfig::from_file(&run.join(run_dir::SESSION_FILE)).expect("session");
    assert_eq!(cfg.domain.as_deref(), Some(test_domain()));
    let report = String::from_utf8_lossy(&out.stdout);
    assert!(report.contains(test_domain()), "{report}");
    // The listing of the domain, through the same variable, is empty again.
    let listed = supervisor(&["sessions"]);
    assert_exit(&listed, 0);
    assert_eq!(
        String::from_utf8_lossy(&listed.stdout).trim(),
        "no live session"
    );
    let bad = dir.join("bad");
    let refused = std::process::Command::new(bin("supervisor"))
        .args(["run", "--duration-s", "0.2", "--out"])
        .arg(&bad)
        .env(shared_types::config::DOMAIN_ENV, "a/b")
        .output()
        .expect("supervisor");
    assert_exit(&refused, 2);
    let err = String::from_utf8_lossy(&refused.stderr);
    for needle in ["NAFC_DOMAIN (environment)", "a/b", "ASCII letters"] {
        assert!(err.contains(needle), "{needle:?} not in {err}");
    }
    assert!(!bad.exists(), "the run directory of a refused session");
}

/// Issue 34: the run's plots mark what happened: the tracking error and the voltages have a
/// marker with its words at each injected fault, kill and restart; a fault timed after the
/// end is said in the caption, not drawn; the latency plot has the deadline.
#[test]
fn the_plots_mark_the_runs_events_and_the_deadline() {
    let _g = ipc_lock();
    let dir = scratch_dir("plot_markers");
    run_ok(
        &dir,
        &[
            "--mode",
            "lockstep",
            "--rate-hz",
            "1000",
            "--duration-s",
            "1",
            "--step-disturbance",
            "2:1.0@0.5",
            "--kill-controller",
            "3@0.6",
            "--payload",
            "1.0@5",
        ],
    );
    for svg in [
        supervisor::plots::TRACKING_ERROR_SVG,
        supervisor::plots::VOLTAGES_SVG,
    ] {
        let text = std::fs::read_to_string(dir.join(svg)).expect(svg);
        for words in [
            "step disturbance j2",
            "kill controller j3",
            "controller restart j3",
            "(payload at 5 s is after the run&apos;s end)",
        ] {
            let plain = text.replace("&#39;", "&apos;");
            assert!(plain.contains(words), "{svg}: no {words:?}");
        }
        // A marker's words are a text element of their own (the SVG puts them on a line of
        // their own inside it).
        let drawn = text
            .split("</text>")
            .any(|t| t.rsplit('>').next().map(str::trim) == Some("payload"));
        assert!(!drawn, "{svg}: the payload drawn");
    }
    let latency = std::fs::read_to_string(dir.join(supervisor::plots::LATENCY_SVG)).expect("svg");
    assert!(latency.contains("deadline 1000 us"), "{latency}");
}
