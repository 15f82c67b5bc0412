//! `supervisor replay` end to end: a 1 kHz real-time run beside a busy loop (natural misses),
//! with a controller stall, a killed controller, sensor noise, a step and a payload, replays in lockstep through the real
//! processes to a trace equal to the recorded one byte for byte; one value changed in the
//! recording is named by its cycle (exit 1); a counterfactual runs beside the recording; the
//! controllers-only replay reproduces the commands, and catches a changed controller;
//! directories that cannot be replayed exit 2; nothing is written into the recording.

use shared_types::run_dir::{TIMING_FILE, TRACE_FILE};
use shared_types::timing::{read_timing, CycleTiming};
use shared_types::trace::{self, TraceRecord};
use stack_tests::*;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Every file of `dir` with its length and modification time.
fn listing(dir: &Path) -> Vec<(String, u64, std::time::SystemTime)> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .expect("read dir")
        .flatten()
        .map(|e| {
            let m = e.metadata().expect("metadata");
            (
                e.file_name().to_string_lossy().into_owned(),
                m.len(),
                m.modified().expect("mtime"),
            )
        })
        .collect();
    v.sort();
    v
}

/// Damage done to a copy of a recording.
type Spoil = Box<dyn Fn(&Path)>;

#[test]
fn a_realtime_run_with_every_fault_kind_replays_bit_for_bit() {
    let _ipc = ipc_lock();
    let scratch = scratch_dir("replay");
    let recorded = scratch.join("recorded");
    let s = |p: &Path| p.to_str().expect("utf-8 path").to_string();

    // A busy loop beside the session: the host's own misses, which no lockstep run has.
    let busy = Arc::new(AtomicBool::new(true));
    let spinner = {
        let busy = Arc::clone(&busy);
        std::thread::spawn(move || {
            let mut x = 0u64;
            while busy.load(Ordering::Relaxed) {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
                std::hint::black_box(x);
            }
        })
    };
    let out = supervisor(&[
        "run",
        "--mode",
        "realtime",
        "--rate-hz",
        "1000",
        "--duration-s",
        "3",
        "--controller-stall",
        "2@1.0+0.03",
        "--kill-controller",
        "3@2.0",
        // The other fault kinds, which lockstep reproduces from the session file alone.
        "--sensor-noise",
        "1:1e-5,1e-4,1e-3@11",
        "--step-disturbance",
        "2:1.0@0.5",
        "--payload",
        "2.0@1.5",
        "--out",
        &s(&recorded),
    ]);
    busy.store(false, Ordering::Relaxed);
    spinner.join().expect("spinner");
    assert_exit(&out, 0);
    let cycles = summary(&recorded)["cycles"].as_u64().expect("cycles");
    let timing = read_timing(&recorded.join(TIMING_FILE), cycles).expect("timing.csv");
    let cycles_where = |f: &dyn Fn(CycleTiming) -> bool| timing.iter().filter(|t| f(**t)).count();
    let held2 = cycles_where(&|t| t.held(1));
    assert!(
        held2 >= 20,
        "the 30 ms stall held joint 2 in {held2} cycles"
    );
    assert_eq!(
        cycles_where(&|t| t.rejoined(2)),
        1,
        "joint 3's successor rejoined once"
    );
    assert!(
        cycles_where(&|t| !t.computed(2)) > 0,
        "joint 3 missed samples"
    );

    let before = listing(&recorded);
    let replayed = scratch.join("replayed");
    let out = supervisor(&["replay", &s(&recorded), "--out", &s(&replayed)]);
    assert_exit(&out, 0);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("bit-identical"), "{stdout}");
    assert_eq!(
        read(&replayed.join("trace.csv")),
        read(&recorded.join("trace.csv")),
        "the replayed trace differs from the recording"
    );
    let report: serde_json::Value =
        serde_json::from_str(&read(&replayed.join("replay.json"))).expect("replay.json");
    assert_eq!(report["identical"], true, "{report}");
    assert!(report["held_joint_cycles"].as_u64() > Some(20), "{report}");
    let replay_summary = summary(&replayed);
    assert_eq!(replay_summary["mode"], "lockstep");
    assert!(
        replay_summary["faults"]
            .as_array()
            .expect("faults")
            .iter()
            .any(|f| f["event"] == "controller_restart"),
        "the replay killed and restarted joint 3's controller: {replay_summary}"
    );
    // An --out inside the recording, however spelled, is refused before anything runs.
    let inside = recorded.join("x");
    let dotted = recorded
        .join("..")
        .join(recorded.file_name().expect("name"))
        .join("e");
    for args in [
        vec![
            "replay".to_string(),
            s(&recorded),
            "--out".into(),
            s(&inside),
        ],
        vec![
            "export".to_string(),
            s(&recorded),
            "--iox2".into(),
            "--out".into(),
            s(&dotted),
        ],
    ] {
        let out = supervisor(&args.iter().map(String::as_str).collect::<Vec<_>>());
        assert_exit(&out, 2);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("is inside the recording"), "{args:?}: {err}");
    }
    assert_eq!(
        listing(&recorded),
        before,
        "the replay wrote into the recording"
    );

    // One trace value changed at cycle 1500: the replay names that cycle and exits 1.
    let modified = scratch.join("modified");
    copy_dir(&recorded, &modified);
    let trace_path = modified.join(TRACE_FILE);
    let mut rows: Vec<TraceRecord> = trace::records(read(&trace_path).as_bytes())
        .collect::<Result<_, _>>()
        .expect("trace rows");
    rows[1500].joints[1].q_rad += 1e-9;
    let mut w = trace::writer(Vec::new());
    w.write_record(trace::header()).expect("header");
    for r in &rows {
        w.serialize(r).expect("row");
    }
    std::fs::write(&trace_path, w.into_inner().expect("flush")).expect("write");
    let out = supervisor(&[
        "replay",
        &s(&modified),
        "--out",
        &s(&scratch.join("replay2")),
    ]);
    assert_exit(&out, 1);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("cycle 1500") && stdout.contains("joint 2") && stdout.contains("q2_rad"),
        "{stdout}"
    );

    // What would fail only after the whole replay is found first, exit 2, nothing run: a
    // ragged trace row, more restarts than the session allows, a NaN under
    // --controllers-only.
    let ragged = scratch.join("ragged");
    copy_dir(&recorded, &ragged);
    let text = read(&ragged.join(TRACE_FILE));
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let cut = lines[100].rfind(',').expect("a comma");
    lines[100].truncate(cut);
    std::fs::write(ragged.join(TRACE_FILE), lines.join("\n") + "\n").expect("write");
    let nan = scratch.join("nan");
    copy_dir(&recorded, &nan);
    let mut rows: Vec<TraceRecord> = trace::records(read(&nan.join(TRACE_FILE)).as_bytes())
        .collect::<Result<_, _>>()
        .expect("trace rows");
    rows[700].joints[0].qd_rad_s = f64::NAN;
    let mut w = trace::writer(Vec::new());
    w.write_record(trace::header()).expect("header");
    for r in &rows {
        w.serialize(r).expect("row");
    }
    std::fs::write(nan.join(TRACE_FILE), w.into_inner().expect("flush")).expect("write");
    let strict = scratch.join("strict");
    copy_dir(&recorded, &strict);
    let mut cfg = shared_types::SessionConfig::from_file(&strict.join("session.toml"))
        .expect("the recording's session");
    cfg.supervisor.max_restarts = 0;
    cfg.faults
        .retain(|f| !matches!(f, shared_types::config::FaultConfig::KillController { .. }));
    std::fs::write(strict.join("session.toml"), cfg.to_toml_string()).expect("write");
    for (dir, extra, needle) in [
        (
            &ragged,
            None,
            "trace.csv:101: 57 fields, but the header has 58 (ragged row)",
        ),
        (
            &strict,
            None,
            "more than its supervisor.max_restarts = 0 allows",
        ),
        (
            &nan,
            Some("--controllers-only"),
            "has NaN in column qd1_rad_s at row 700",
        ),
    ] {
        let out_dir = scratch.join("never");
        let mut args = vec!["replay".to_string(), s(dir), "--out".into(), s(&out_dir)];
        args.extend(extra.map(String::from));
        let out = supervisor(&args.iter().map(String::as_str).collect::<Vec<_>>());
        assert_exit(&out, 2);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{}: {err}", dir.display());
        assert!(!out_dir.exists(), "{}: the replay ran", dir.display());
    }

    // A counterfactual: no estimator under the same timing faults, beside the recording and
    // the same session without them; the kill lands on the recorded cycles again.
    let cf = scratch.join("counterfactual");
    let out = supervisor(&[
        "replay",
        &s(&recorded),
        "--controller",
        "none",
        "--out",
        &s(&cf),
    ]);
    assert_exit(&out, 0);
    let md = read(&cf.join("counterfactual.md"));
    for row in [
        "| recording |",
        "| counterfactual |",
        "| no timing faults |",
        "cost",
    ] {
        assert!(md.contains(row), "counterfactual.md lacks {row:?}:\n{md}");
    }
    let report: serde_json::Value =
        serde_json::from_str(&read(&cf.join("replay.json"))).expect("replay.json");
    let runs = report["counterfactual"]["runs"]
        .as_array()
        .expect("three runs");
    assert_eq!(runs.len(), 3, "{report}");
    assert_ne!(
        runs[1]["max_abs_error_rad"], runs[0]["max_abs_error_rad"],
        "{report}"
    );
    assert_eq!(summary(&cf)["controller"], "none");
    assert!(
        summary(&cf)["faults"]
            .as_array()
            .expect("faults")
            .iter()
            .any(|f| f["event"] == "controller_restart"),
        "the counterfactual killed and restarted joint 3's controller too"
    );
    assert!(cf.join("counterfactual_error_joint2.svg").is_file());
    assert!(cf.join("no_timing_faults").join("trace.csv").is_file());

    // Controllers only: the recorded states fed to the controllers; the same controllers give
    // the recorded commands, another controller is caught at its first differing command.
    let only = scratch.join("controllers-only");
    let out = supervisor(&[
        "replay",
        &s(&recorded),
        "--controllers-only",
        "--out",
        &s(&only),
    ]);
    assert_exit(&out, 0);
    assert_eq!(
        read(&only.join("trace.csv")),
        read(&recorded.join("trace.csv"))
    );
    let changed = scratch.join("controllers-only-none");
    let out = supervisor(&[
        "replay",
        &s(&recorded),
        "--controllers-only",
        "--controller",
        "none",
        "--out",
        &s(&changed),
    ]);
    assert_exit(&out, 1);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("first difference at cycle"), "{stdout}");
    let out = supervisor(&[
        "replay",
        &s(&recorded),
        "--controllers-only",
        "--rate-hz",
        "2000",
    ]);
    assert_exit(&out, 2);
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("--controllers-only"),
        "{out:?}"
    );

    // What cannot be replayed exits 2: a missing timing file, a timing file with other
    // columns, a restart the timing does not record.
    let cases: [(&str, Spoil, &str); 3] = [
        (
            "no-timing",
            Box::new(|d: &Path| std::fs::remove_file(d.join("timing.csv")).expect("rm")),
            "no timing.csv",
        ),
        (
            "bad-timing",
            Box::new(|d: &Path| {
                std::fs::write(d.join("timing.csv"), "cycle,late\n1,0\n").expect("write")
            }),
            "timing.csv: line 1",
        ),
        (
            "lost-rejoin",
            Box::new(|d: &Path| {
                let t = read(&d.join("timing.csv"));
                let t: Vec<&str> = t.lines().filter(|l| !l.ends_with(",1")).collect();
                std::fs::write(d.join("timing.csv"), t.join("\n") + "\n").expect("write")
            }),
            "controller restart",
        ),
    ];
    for (name, spoil, needle) in cases {
        let dir = scratch.join(name);
        copy_dir(&recorded, &dir);
        spoil(&dir);
        let out = supervisor(&[
            "replay",
            &s(&dir),
            "--out",
            &s(&scratch.join(format!("{name}-out"))),
        ]);
        assert_exit(&out, 2);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(needle), "{name}: {stderr}");
        assert!(
            !scratch.join(format!("{name}-out")).exists(),
            "{name}: a replay started"
        );
    }
}
