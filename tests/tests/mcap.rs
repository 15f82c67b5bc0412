//! `supervisor export --mcap` end to end: a real lockstep run with a step disturbance and a
//! controller kill is exported, and the file is read back by the Python `mcap` and
//! `mcap-ros2-support` packages (in the project's venv, [`stack_tests::py_venv`]), as a viewer
//! reads it: every message against the run's trace.csv to the bit, its timestamps against t,
//! the timing faults against timing.csv, the faults among the events. And what it refuses.

use serde_json::Value;
use shared_types::run_dir::TIMING_FILE;
use shared_types::{SessionConfig, JOINTS};
use stack_tests::py_venv::ensure_venv;
use stack_tests::*;
use std::path::Path;
use std::process::Command;

/// Reads an MCAP file with the ROS 2 decoder and prints it as JSON: the header's profile, each
/// channel's encodings and schema, and every decoded message by topic in log-time order.
const READER: &str = r#"
import json, sys
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

out = {"channels": {}, "messages": {}}
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    out["profile"] = reader.get_header().profile
    summary = reader.get_summary()
    for c in summary.channels.values():
        s = summary.schemas[c.schema_id]
        out["channels"][c.topic] = [c.message_encoding, s.name, s.encoding, s.data.decode()]
    # As written: a viewer that streams the file sees it in time order.
    times = [m.log_time for _, _, m in reader.iter_messages(log_time_order=False)]
    out["written_in_time_order"] = times == sorted(times)
    for schema, channel, message, m in reader.iter_decoded_messages():
        stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
        row = [message.log_time, message.publish_time, stamp]
        if channel.topic == "/joint_states":
            row += [list(m.name), list(m.position), list(m.velocity), list(m.effort)]
        elif channel.topic.endswith("/controller"):
            row += [m.q_desired_rad, m.e_rad, m.v_v, m.f_v, m.f_hat_v, m.saturated, m.held,
                    list(m.adaptive_parameters_v)]
        elif channel.topic == "/nafc/timing":
            row += [m.cycle, m.kind, m.joint, m.computed, m.held, m.rejoined]
        else:
            row += [m.kind, m.joint, m.detail]
        out["messages"].setdefault(channel.topic, []).append(row)
json.dump(out, sys.stdout)
"#;

/// The file read back by the Python packages.
fn read_back(file: &Path) -> Value {
    let py = ensure_venv();
    let out = Command::new(&py)
        .args(["-c", READER])
        .arg(file)
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .output()
        .expect("run the venv's python");
    assert!(
        out.status.success(),
        "the Python MCAP reader failed ({}):\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("the reader's JSON")
}

/// A JSON number as the f64 it is (serde_json's float_roundtrip reads Python's repr exactly).
fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("{v} is not a number"))
}

/// A trace field as the f64 it was written as (shortest exact form).
fn num(text: &str) -> f64 {
    text.parse()
        .unwrap_or_else(|e| panic!("trace value {text:?}: {e}"))
}

/// Equal to the bit, saying where not.
fn same(got: f64, want: f64, what: &str) {
    assert_eq!(got.to_bits(), want.to_bits(), "{what}: {got} != {want}");
}

#[test]
fn an_mcap_export_reads_back_in_python_as_the_trace_to_the_bit() {
    let _ipc = ipc_lock();
    let scratch = scratch_dir("mcap");
    let s = |p: &Path| p.to_str().expect("utf-8 path").to_string();
    let (run, file) = (scratch.join("run"), scratch.join("run.mcap"));
    let out = supervisor(&[
        "run",
        "--mode",
        "lockstep",
        "--rate-hz",
        "1000",
        "--duration-s",
        "1",
        "--step-disturbance",
        "2:1.0@0.5",
        "--kill-controller",
        "3@0.7",
        "--out",
        &s(&run),
    ]);
    assert_exit(&out, 0);
    let out = supervisor(&["export", &s(&run), "--mcap", &s(&file)]);
    assert_exit(&out, 0);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("1001 trace rows (every sample)"),
        "{stdout}"
    );
    let leftovers: Vec<String> = std::fs::read_dir(&*scratch)
        .expect("scratch")
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");

    let got = read_back(&file);
    assert_eq!(got["profile"], "ros2");
    assert_eq!(got["written_in_time_order"], true);
    let types = [
        ("/joint_states", "sensor_msgs/msg/JointState"),
        ("/nafc/joint1/controller", "nafc_stack/msg/JointController"),
        ("/nafc/joint2/controller", "nafc_stack/msg/JointController"),
        ("/nafc/joint3/controller", "nafc_stack/msg/JointController"),
        ("/nafc/timing", "nafc_stack/msg/TimingFault"),
        ("/nafc/events", "nafc_stack/msg/Event"),
    ];
    for (topic, name) in types {
        let channel = &got["channels"][topic];
        assert_eq!(channel[0], "cdr", "{topic}");
        assert_eq!(channel[1], name, "{topic}");
        assert_eq!(channel[2], "ros2msg", "{topic}");
    }
    // The Foxglove layout the docs point at plots fields the file has.
    let layout_path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/foxglove/layout.json");
    let layout: Value = serde_json::from_str(
        &std::fs::read_to_string(&layout_path).expect("examples/foxglove/layout.json"),
    )
    .expect("layout JSON");
    let mut plotted = 0;
    for panel in layout["configById"].as_object().expect("panels").values() {
        for path in panel["paths"].as_array().into_iter().flatten() {
            let value = path["value"].as_str().expect("a path");
            let (topic, field) = value.split_once('.').expect("topic.field");
            let schema = got["channels"][topic][3].as_str().unwrap_or("");
            assert!(
                schema.lines().any(|l| l == format!("float64 {field}")),
                "layout.json plots {value}, which the file does not have"
            );
            plotted += 1;
        }
    }
    assert_eq!(plotted, 4 * JOINTS, "e, v, F and F^ of each joint");
    let messages = |topic: &str| -> Vec<Value> {
        got["messages"][topic]
            .as_array()
            .unwrap_or_else(|| panic!("no {topic} messages"))
            .clone()
    };
    // Each message's log and publish times and its header's stamp are t in ns.
    let times = |m: &Value, ns: u64, what: &str| {
        for (i, name) in ["log_time", "publish_time", "header.stamp"]
            .iter()
            .enumerate()
        {
            assert_eq!(m[i].as_u64(), Some(ns), "{what}: {name}");
        }
    };

    let (header, rows) = trace(&run);
    let col = |name: String| {
        header
            .iter()
            .position(|h| *h == name)
            .unwrap_or_else(|| panic!("no column {name}"))
    };
    let cfg = SessionConfig::from_file(&run.join("session.toml")).expect("session.toml");
    let km = cfg.plant.motors.torque_constant_n_m_per_a;
    let states = messages("/joint_states");
    assert_eq!(
        states.len(),
        rows.len(),
        "/joint_states messages of the trace's rows"
    );
    for (k, (m, row)) in states.iter().zip(&rows).enumerate() {
        let t = num(&row[col("t_s".into())]);
        // 1 kHz: t_k = k / 1000 s is k ms, whatever the float's last bits.
        assert_eq!(
            (t * 1e9).round() as u64,
            k as u64 * 1_000_000,
            "t at row {k}"
        );
        times(m, k as u64 * 1_000_000, &format!("/joint_states {k}"));
        assert_eq!(m[3], serde_json::json!(["joint1", "joint2", "joint3"]));
        for j in 0..JOINTS {
            let at = |name: String| num(&row[col(name)]);
            let what = |field: &str| format!("/joint_states {k} {field}[{j}]");
            same(
                f(&m[4][j]),
                at(format!("q{}_rad", j + 1)),
                &what("position"),
            );
            same(
                f(&m[5][j]),
                at(format!("qd{}_rad_s", j + 1)),
                &what("velocity"),
            );
            same(
                f(&m[6][j]),
                km[j] * at(format!("ia{}_a", j + 1)),
                &what("effort"),
            );
        }
    }
    for j in 1..=JOINTS {
        let topic = format!("/nafc/joint{j}/controller");
        let controller = messages(&topic);
        assert_eq!(controller.len(), rows.len(), "{topic} messages");
        for (k, (m, row)) in controller.iter().zip(&rows).enumerate() {
            let at = |name: String| num(&row[col(name)]);
            let what = |field: &str| format!("{topic} {k} {field}");
            times(m, k as u64 * 1_000_000, &what("time"));
            same(
                f(&m[3]),
                at(format!("q{j}_desired_rad")),
                &what("q_desired_rad"),
            );
            same(f(&m[4]), at(format!("e{j}_rad")), &what("e_rad"));
            same(f(&m[5]), at(format!("v{j}_v")), &what("v_v"));
            same(f(&m[6]), at(format!("f{j}_v")), &what("f_v"));
            same(f(&m[7]), at(format!("f_hat{j}_v")), &what("f_hat_v"));
            assert_eq!(
                m[8],
                at(format!("saturated{j}")) != 0.0,
                "{}",
                what("saturated")
            );
            assert_eq!(m[9], at(format!("held{j}")) != 0.0, "{}", what("held"));
            for p in 1..=9 {
                same(
                    f(&m[10][p - 1]),
                    at(format!("p{j}_{p}_v")),
                    &what("parameter"),
                );
            }
        }
    }

    // The timing faults are timing.csv's cycles, each at its t; the kill's rejoin among them.
    let timing_csv = std::fs::read_to_string(run.join(TIMING_FILE)).expect("timing.csv");
    let cycles: Vec<u64> = timing_csv
        .lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .next()
                .and_then(|c| c.parse().ok())
                .expect("cycle")
        })
        .collect();
    let timing = messages("/nafc/timing");
    let mut seen: Vec<u64> = timing
        .iter()
        .map(|m| m[3].as_u64().expect("cycle"))
        .collect();
    for (m, cycle) in timing.iter().zip(&seen) {
        times(m, cycle * 1_000_000, "/nafc/timing");
    }
    seen.dedup();
    assert_eq!(seen, cycles, "timing faults of timing.csv's rows");
    assert!(
        timing.iter().any(|m| m[4] == "rejoined" && m[5] == 3),
        "joint 3's replacement rejoined: {timing:?}"
    );

    // The events: the faults as configured, at their times, and the restart they caused.
    let events = messages("/nafc/events");
    let event = |kind: &str| {
        events
            .iter()
            .find(|m| m[3] == kind)
            .unwrap_or_else(|| panic!("no {kind} event among {events:?}"))
    };
    let step = event("step_disturbance");
    times(step, 500_000_000, "step_disturbance");
    assert_eq!(step[4], 2);
    let detail: Value = serde_json::from_str(step[5].as_str().expect("detail")).expect("JSON");
    assert_eq!(detail["volts"], 1.0, "{detail}");
    times(event("kill_controller"), 700_000_000, "kill_controller");
    assert_eq!(event("controller_restart")[4], 3);
    assert!(events.iter().any(|m| m[3] == "commands_back"), "{events:?}");
    let at: Vec<u64> = events
        .iter()
        .map(|m| m[0].as_u64().expect("time"))
        .collect();
    assert!(at.windows(2).all(|w| w[0] <= w[1]), "events in time order");
}

#[test]
fn an_mcap_export_refuses_an_existing_file_and_a_missing_run_naming_the_path() {
    let _ipc = ipc_lock();
    let scratch = scratch_dir("mcap_bad");
    let s = |p: &Path| p.to_str().expect("utf-8 path").to_string();
    let run = scratch.join("run");
    let out = supervisor(&["run", "--duration-s", "0.05", "--out", &s(&run)]);
    assert_exit(&out, 0);

    let existing = scratch.join("taken.mcap");
    std::fs::write(&existing, "keep me").expect("write");
    let missing = scratch.join("no-such-run");
    let inside = run.join("x.mcap");
    let nowhere = scratch.join("no-such-dir").join("x.mcap");
    for (args, path, words) in [
        ((&run, &existing), &existing, "exists already"),
        (
            (&missing, &scratch.join("a.mcap")),
            &missing,
            "no such directory",
        ),
        ((&run, &inside), &inside, "inside the recording"),
        ((&run, &nowhere), &nowhere, "does not exist"),
    ] {
        let out = supervisor(&["export", &s(args.0), "--mcap", &s(args.1)]);
        assert_exit(&out, 2);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(&s(path)), "{err:?} names {}", path.display());
        assert!(err.contains(words), "{err:?} says {words:?}");
    }
    assert_eq!(
        std::fs::read_to_string(&existing).expect("read"),
        "keep me",
        "the existing file was touched"
    );
    assert!(!inside.exists() && !scratch.join("a.mcap").exists());
    let names: Vec<String> = std::fs::read_dir(&*scratch)
        .expect("scratch")
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        !names.iter().any(|n| n.ends_with(".tmp")),
        "a refused export left {names:?}"
    );
    // A choice of one: neither, or both, is a usage error.
    assert_exit(&supervisor(&["export", &s(&run)]), 2);
    let out = supervisor(&[
        "export",
        &s(&run),
        "--iox2",
        "--mcap",
        &s(&scratch.join("b.mcap")),
    ]);
    assert_exit(&out, 2);
}
