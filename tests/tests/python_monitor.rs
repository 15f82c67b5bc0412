//! The Python monitor (python/nafc_monitor, see python/README.md): its ctypes mirrors have the
//! Rust wire layout, attached to a live real-time session it receives what the plant traced, and
//! killing it never disturbs the session or leaves anything in shared memory.
//!
//! The live tests run the monitor from the venv `target/py-venv`, made here if it is missing or
//! stale (`python3 -m venv` and `pip install -e python/[test]`, as `.ci/run` does;
//! [`stack_tests::py_venv`]),
//! so `cargo test --release --workspace` works on a fresh clone. Without the package registry
//! they fail, saying so; they never skip.

use serde_json::Value;
use shared_types::messages::{
    CommandKind, JointCommand, PlantSample, ReferencePoint, ADAPTIVE_PARAMETERS, SAMPLE_FINAL,
    SAMPLE_INTERRUPTED, SAMPLE_LATE, SAMPLE_RECOVERING, SAMPLE_REFERENCE,
};
use shared_types::services::{ServiceNames, SERVICE_PREFIX};
use shared_types::JOINTS;
use stack_tests::py_venv::*;
use stack_tests::*;
use std::collections::BTreeSet;
use std::mem::{align_of, offset_of, size_of};
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// Seconds the live sessions run.
const SESSION_S: &str = "6";

// ---------------------------------------------------------------------------------------------
// Layout guard

/// One field of a wire struct: name, Rust type, offset and size.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Field {
    name: String,
    ty: String,
    offset: usize,
    size: usize,
}

fn field<T, F>(name: &str, offset: usize, _get: fn(&T) -> &F) -> Field {
    Field {
        name: name.to_string(),
        ty: std::any::type_name::<F>().to_string(),
        offset,
        size: size_of::<F>(),
    }
}

/// Every field of `$t` in declaration order; the destructuring fails to compile if a field is
/// added to or removed from the struct without updating this list.
macro_rules! fields {
    ($t:ident { $($f:ident),* $(,)? }) => {{
        let $t { $($f: _),* } = $t::default();
        vec![$(field(stringify!($f), offset_of!($t, $f), |s: &$t| &s.$f)),*]
    }};
}

/// The `#[type_name("..")]` of `pub struct name` in shared-types/src/messages.rs.
fn declared_type_name(name: &str) -> String {
    let source = include_str!("../../shared-types/src/messages.rs");
    let mut last = None;
    for line in source.lines().map(str::trim) {
        if let Some(rest) = line.strip_prefix("#[type_name(\"") {
            last = rest.split('"').next().map(str::to_string);
        } else if line.starts_with(&format!("pub struct {name} "))
            || line == format!("pub struct {name}")
        {
            return last.unwrap_or_else(|| panic!("{name} has no #[type_name] in messages.rs"));
        } else if line.starts_with("pub struct ") || line.starts_with("pub enum ") {
            last = None;
        }
    }
    panic!("no `pub struct {name}` in messages.rs")
}

/// Runs `python3 -c` on the package's layout module (no iceoryx2 needed) and returns its JSON.
fn python_layout(session: &str) -> Value {
    let code = "import sys\nfrom nafc_monitor.layout import as_json\nprint(as_json(sys.argv[1]))";
    let out = Command::new(system_python())
        .args(["-c", code, session])
        .env("PYTHONPATH", python_dir())
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "cannot run {}: {e} (the layout guard needs Python 3)",
                system_python()
            )
        });
    assert!(
        out.status.success(),
        "python layout dump failed ({}):\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("layout JSON")
}

fn check_struct(
    problems: &mut Vec<String>,
    py: &Value,
    name: &str,
    size: usize,
    align: usize,
    fields: &[Field],
) {
    let t = &py["types"][name];
    if t.is_null() {
        problems.push(format!("{name}: no Python mirror"));
        return;
    }
    let want_name = declared_type_name(name);
    if t["type_name"].as_str() != Some(want_name.as_str()) {
        problems.push(format!(
            "{name}: type name: Rust {want_name:?}, Python {}",
            t["type_name"]
        ));
    }
    for (what, rust) in [("size", size), ("align", align)] {
        if t[what].as_u64() != Some(rust as u64) {
            problems.push(format!("{name}: {what}: Rust {rust}, Python {}", t[what]));
        }
    }
    let theirs: Vec<Field> = t["fields"]
        .as_array()
        .map(|a| {
            a.iter()
                .map(|f| Field {
                    name: f["name"].as_str().unwrap_or("?").to_string(),
                    ty: f["type"].as_str().unwrap_or("?").to_string(),
                    offset: f["offset"].as_u64().unwrap_or(u64::MAX) as usize,
                    size: f["size"].as_u64().unwrap_or(u64::MAX) as usize,
                })
                .collect()
        })
        .unwrap_or_default();
    for i in 0..fields.len().max(theirs.len()) {
        match (fields.get(i), theirs.get(i)) {
            (Some(r), Some(p)) if r == p => {}
            (r, p) => problems.push(format!(
                "{name} field #{i}: Rust {}, Python {}",
                r.map_or("none".to_string(), |f| format!(
                    "{} {} @{} ({} B)",
                    f.name, f.ty, f.offset, f.size
                )),
                p.map_or("none".to_string(), |f| format!(
                    "{} {} @{} ({} B)",
                    f.name, f.ty, f.offset, f.size
                )),
            )),
        }
    }
}

/// The ctypes mirrors have exactly the Rust structs' type names, sizes, alignments and fields
/// (name, type, offset, size, order), and the constants and service names match. iceoryx2 checks
/// only name, size and alignment on open, so this is what catches a reordered or retyped field.
#[test]
fn python_mirrors_match_the_rust_wire_layout() {
    let session = "abc123def456";
    let py = python_layout(session);
    let mut problems = Vec::new();
    check_struct(
        &mut problems,
        &py,
        "PlantSample",
        size_of::<PlantSample>(),
        align_of::<PlantSample>(),
        &fields!(PlantSample {
            cycle,
            t_s,
            q_rad,
            qd_rad_s,
            ia_a,
            published_ns,
            flags,
            joints,
            deadline_misses,
            round_trip_ns,
            q_desired_rad,
            qd_desired_rad_s
        }),
    );
    check_struct(
        &mut problems,
        &py,
        "ReferencePoint",
        size_of::<ReferencePoint>(),
        align_of::<ReferencePoint>(),
        &fields!(ReferencePoint {
            from_cycle,
            q_desired_rad,
            qd_desired_rad_s,
            joints,
            reserved
        }),
    );
    check_struct(
        &mut problems,
        &py,
        "JointCommand",
        size_of::<JointCommand>(),
        align_of::<JointCommand>(),
        &fields!(JointCommand {
            cycle,
            joint,
            kind,
            voltage_v,
            f_hat_v,
            compute_ns,
            saturated,
            pid,
            adaptive_parameters
        }),
    );
    let c = &py["constants"];
    for (name, rust) in [
        ("JOINTS", JOINTS as u64),
        ("ADAPTIVE_PARAMETERS", ADAPTIVE_PARAMETERS as u64),
        ("SAMPLE_FINAL", SAMPLE_FINAL as u64),
        ("SAMPLE_INTERRUPTED", SAMPLE_INTERRUPTED as u64),
        ("SAMPLE_LATE", SAMPLE_LATE as u64),
        ("SAMPLE_RECOVERING", SAMPLE_RECOVERING as u64),
        ("SAMPLE_REFERENCE", SAMPLE_REFERENCE as u64),
        ("COMMAND_VOLTAGE", CommandKind::Voltage as u64),
        ("COMMAND_READY", CommandKind::Ready as u64),
        ("COMMAND_REJOIN", CommandKind::Rejoin as u64),
    ] {
        if c[name].as_u64() != Some(rust) {
            problems.push(format!("constant {name}: Rust {rust}, Python {}", c[name]));
        }
    }
    if c["SERVICE_PREFIX"].as_str() != Some(SERVICE_PREFIX) {
        problems.push(format!(
            "SERVICE_PREFIX: Rust {SERVICE_PREFIX:?}, Python {}",
            c["SERVICE_PREFIX"]
        ));
    }
    let names = ServiceNames::new(session);
    for (key, rust) in [
        ("state", names.state()),
        ("command", names.command()),
        ("state_event", names.state_event()),
        ("command_event", names.command_event()),
        ("reference", names.reference()),
    ] {
        if py["services"][key].as_str() != Some(rust.as_str()) {
            problems.push(format!(
                "service {key}: Rust {rust:?}, Python {}",
                py["services"][key]
            ));
        }
    }
    assert!(
        problems.is_empty(),
        "python/nafc_monitor/messages.py does not mirror shared-types/src/messages.rs:\n  {}\n\
         (fix the ctypes classes; a wrong mirror opens the services fine and reads garbage)",
        problems.join("\n  ")
    );
}

// ---------------------------------------------------------------------------------------------
// Processes

/// A real-time session of SESSION_S seconds into `dir`, with its output in files beside it.
fn start_session(dir: &Path) -> (Child, String) {
    start_session_with(dir, SESSION_S, &[])
}

/// A real-time session of `seconds` into run directory `dir`, with `extra` flags.
fn start_session_with(dir: &Path, seconds: &str, extra: &[&str]) -> (Child, String) {
    let parent = dir.parent().expect("run dir has a parent");
    let out = std::fs::File::create(parent.join("supervisor.stdout")).expect("stdout file");
    let err = std::fs::File::create(parent.join("supervisor.stderr")).expect("stderr file");
    let mut child = Command::new(bin("supervisor"))
        .args([
            "run",
            "--mode",
            "realtime",
            "--duration-s",
            seconds,
            "--out",
            &dir.display().to_string(),
        ])
        .args(extra)
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        .spawn()
        .expect("start supervisor");
    let session = session_of(&mut child);
    (child, session)
}

fn wait_for(child: &mut Child, what: &str, timeout: Duration) -> ExitStatus {
    let start = Instant::now();
    loop {
        if let Some(status) = child.try_wait().expect("try_wait") {
            return status;
        }
        if start.elapsed() > timeout {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{what} did not end within {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_default()
}

fn assert_session_ok(status: ExitStatus, run: &Path) -> Value {
    let parent = run.parent().expect("parent");
    assert_eq!(
        status.code(),
        Some(0),
        "supervisor: {status}\nstdout:\n{}\nstderr:\n{}",
        read(&parent.join("supervisor.stdout")),
        read(&parent.join("supervisor.stderr"))
    );
    let s = summary(run);
    assert_eq!(s["interrupted"], false, "{s}");
    assert!(s["error"].is_null(), "session error: {}", s["error"]);
    assert_eq!(
        s["cycles_run"].as_u64(),
        s["cycles"].as_u64(),
        "the session did not run all its cycles"
    );
    s
}

/// iceoryx2's folder `sub` of the test domain, as a path and as the prefix of its
/// entries in `iceoryx2_resources()`.
fn iceoryx2_dir(sub: &str) -> (PathBuf, String) {
    let dir = stack_tests::iceoryx2_root().join(sub);
    let prefix = format!("{}/", dir.display());
    (dir, prefix)
}

/// The file in a node's directory that names the node and its process.
fn node_details() -> String {
    format!("{}node.details", stack_tests::iceoryx2_prefix())
}

/// The iceoryx2 node directories of process `pid` (their details file names it).
fn iceoryx2_nodes_of(pid: u32) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(iceoryx2_dir("nodes").0)
        .into_iter()
        .flatten()
        .flatten()
    {
        let details = read(&e.path().join(node_details()));
        if details
            .lines()
            .any(|l| l.replace(' ', "") == format!("process={pid}"))
        {
            out.push(e.path());
        }
    }
    out
}

/// The session a resource of `iceoryx2_resources()` belongs to, where it says: a service file
/// names its service, a node's details name the node (`plant-<session>`, ...) and its process.
fn owner_of(resource: &str) -> Option<String> {
    let path = Path::new(resource);
    let name = path.file_name()?.to_string_lossy().to_string();
    let (nodes, nodes_prefix) = iceoryx2_dir("nodes");
    let text = if resource.starts_with(&iceoryx2_dir("services").1) {
        read(path)
    } else if resource.starts_with(&nodes_prefix) {
        // `<node id>` (a directory) or `<prefix><node id>.node_monitor*`.
        let id = name
            .strip_prefix(&stack_tests::iceoryx2_prefix())
            .and_then(|n| n.split('.').next())
            .unwrap_or(&name);
        read(&nodes.join(id).join(node_details()))
    } else {
        return None;
    };
    text.lines().find_map(|l| {
        let l = l.replace(' ', "");
        l.strip_prefix("service_name=\"")
            .or_else(|| l.strip_prefix("name=\""))
            .map(|v| v.trim_end_matches('"').to_string())
    })
}

/// Session ids of the stack's services that exist now.
fn live_sessions() -> BTreeSet<String> {
    let prefix = format!("{SERVICE_PREFIX}/");
    iceoryx2_resources()
        .iter()
        .filter(|r| r.starts_with(&iceoryx2_dir("services").1))
        .filter_map(|r| owner_of(r))
        .filter_map(|n| {
            n.strip_prefix(&prefix)
                .map(|rest| rest.split('/').next().unwrap_or("").to_string())
        })
        .collect()
}

/// Nothing is left in /dev/shm or /tmp/iceoryx2 that was not there before. Other people's
/// sessions on this machine (sessions of other ids) may come and go meanwhile: then this waits
/// up to 30 s for them to end, and in any case fails at once on anything of `ours` (our session
/// ids, or `monitor-<pid>` for the monitors' nodes).
fn assert_nothing_new_left(before: &BTreeSet<String>, ours: &[String]) {
    let start = Instant::now();
    loop {
        let after = iceoryx2_resources();
        let new: Vec<&String> = after.difference(before).collect();
        if new.is_empty() {
            return;
        }
        let mine: Vec<String> = new
            .iter()
            .filter_map(|r| owner_of(r).map(|o| (r, o)))
            .filter(|(_, o)| ours.iter().any(|id| o.contains(id.as_str())))
            .map(|(r, o)| format!("{r} ({o})"))
            .collect();
        assert!(mine.is_empty(), "iceoryx2 resources left behind: {mine:?}");
        let foreign: Vec<String> = live_sessions()
            .into_iter()
            .filter(|s| !ours.contains(s))
            .collect();
        assert!(
            !foreign.is_empty(),
            "iceoryx2 resources left behind: {new:?}"
        );
        if start.elapsed() > Duration::from_secs(30) {
            println!(
                "note: {} new iceoryx2 resources belong to no session of this test while other \
                 sessions run on this machine ({foreign:?}); not counted",
                new.len()
            );
            return;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

// ---------------------------------------------------------------------------------------------
// The monitor's CSV and the trace

/// One `sample` row of the monitor's CSV: cycle, t_s, then q, qd, Ia per joint.
struct MonitorSample {
    cycle: u64,
    values: Vec<(String, f64)>,
}

/// One `command` row: cycle, 1-based joint, v, F^, saturated.
struct MonitorCommand {
    cycle: u64,
    joint: usize,
    v: f64,
    f_hat: f64,
    saturated: String,
}

fn parse_f64(text: &str, what: &str) -> f64 {
    text.parse()
        .unwrap_or_else(|_| panic!("{what}: {text:?} is not a number"))
}

fn read_monitor_csv(path: &Path) -> (Vec<MonitorSample>, Vec<MonitorCommand>) {
    let mut rows = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .from_path(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .into_records()
        .map(|r| r.unwrap_or_else(|e| panic!("{}: {e}", path.display())));
    let header = rows.next().expect("csv header");
    let header: Vec<&str> = header.iter().collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .unwrap_or_else(|| panic!("monitor csv has no column {name}: {header:?}"))
    };
    let mut sample_cols = vec!["t_s".to_string()];
    for j in 1..=JOINTS {
        sample_cols.extend([
            format!("q{j}_rad"),
            format!("qd{j}_rad_s"),
            format!("ia{j}_a"),
        ]);
    }
    let sample_idx: Vec<(String, usize)> =
        sample_cols.iter().map(|c| (c.clone(), col(c))).collect();
    let (record, cycle) = (col("record"), col("cycle"));
    let (joint, v, f_hat, sat) = (col("joint"), col("v_v"), col("f_hat_v"), col("saturated"));
    let mut samples = Vec::new();
    let mut commands = Vec::new();
    for (n, row) in rows.enumerate() {
        let f: Vec<&str> = row.iter().collect();
        assert_eq!(f.len(), header.len(), "monitor csv line {}: {f:?}", n + 2);
        let k: u64 = f[cycle].parse().expect("cycle");
        match f[record] {
            "sample" => samples.push(MonitorSample {
                cycle: k,
                values: sample_idx
                    .iter()
                    .map(|(name, i)| (name.clone(), parse_f64(f[*i], name)))
                    .collect(),
            }),
            "command" => commands.push(MonitorCommand {
                cycle: k,
                joint: f[joint].parse().expect("joint"),
                v: parse_f64(f[v], "v_v"),
                f_hat: parse_f64(f[f_hat], "f_hat_v"),
                saturated: f[sat].to_string(),
            }),
            other => panic!("monitor csv line {}: record {other:?}", n + 2),
        }
    }
    (samples, commands)
}

/// The monitor attached to a live real-time session for 2 s receives at least 95 % of the
/// cycles of its window, in increasing order, with q, qd, Ia (and t) bit-equal to trace.csv's
/// rows; its voltage commands equal the trace's where the plant applied them. It leaves nothing
/// in shared memory.
#[test]
fn monitor_attached_to_a_realtime_session_receives_the_traced_samples() {
    let _venv = ensure_venv();
    let _g = ipc_lock();
    let before = iceoryx2_resources();
    let dir = scratch_dir("python_monitor_attach");
    let run = dir.join("run");
    let csv = dir.join("monitor.csv");
    let (mut sup, session) = start_session(&run);
    let monitor_out = dir.join("monitor.stdout");
    let monitor_err = dir.join("monitor.stderr");
    let mut monitor = Command::new(venv_dir().join("bin").join("nafc-monitor"))
        .args([
            "attach",
            &session,
            "--seconds",
            "2",
            "--csv",
            &csv.display().to_string(),
            "--refresh",
            "2",
        ])
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&monitor_out).expect("file"))
        .stderr(std::fs::File::create(&monitor_err).expect("file"))
        .spawn()
        .expect("start nafc-monitor");
    let monitor_pid = monitor.id();
    let mstatus = wait_for(&mut monitor, "nafc-monitor", Duration::from_secs(60));
    // It released its node itself: the session still runs, so nobody has cleaned up for it.
    let session_running = sup.try_wait().expect("try_wait").is_none();
    let leftover = iceoryx2_nodes_of(monitor_pid);
    let sstatus = wait_for(&mut sup, "supervisor", Duration::from_secs(120));
    let mout = read(&monitor_out);
    println!("nafc-monitor output (last view and summary):");
    for line in mout
        .lines()
        .rev()
        .take(8)
        .collect::<Vec<_>>()
        .into_iter()
        .rev()
    {
        println!("  {line}");
    }
    assert!(
        mstatus.success(),
        "nafc-monitor: {mstatus}\nstdout:\n{mout}\nstderr:\n{}",
        read(&monitor_err)
    );
    assert!(
        session_running,
        "the session ended before the monitor: it cannot show that the monitor released its node"
    );
    assert!(
        leftover.is_empty(),
        "the exited monitor left its iceoryx2 node: {leftover:?}"
    );
    let s = assert_session_ok(sstatus, &run);
    assert_eq!(s["session_id"].as_str(), Some(session.as_str()));
    let rate_hz = s["rate_hz"].as_f64().expect("rate_hz");

    let (samples, commands) = read_monitor_csv(&csv);
    assert!(!samples.is_empty(), "the monitor received no sample");
    let first = samples[0].cycle;
    let last = samples[samples.len() - 1].cycle;
    for w in samples.windows(2) {
        assert!(
            w[1].cycle > w[0].cycle,
            "cycles out of order: {} after {}",
            w[1].cycle,
            w[0].cycle
        );
    }
    let window = last - first + 1;
    let ratio = samples.len() as f64 / window as f64;
    println!(
        "monitor: {} samples of the {window} cycles {first}..{last} ({:.2} %), {} commands; \
         session: {} cycles, {} deadline misses with the monitor attached for 2 of {SESSION_S} s",
        samples.len(),
        ratio * 100.0,
        commands.len(),
        s["cycles_run"],
        s["deadline_misses"]
    );
    assert!(
        window as f64 >= 0.75 * 2.0 * rate_hz,
        "the window of {window} cycles is far shorter than the 2 s attached"
    );
    assert!(
        ratio >= 0.95,
        "the monitor received {} of {window} cycles ({:.2} %), less than 95 %",
        samples.len(),
        ratio * 100.0
    );

    let (header, rows) = trace(&run);
    let tcol = |name: &str| {
        header
            .iter()
            .position(|h| h == name)
            .unwrap_or_else(|| panic!("trace.csv has no column {name}"))
    };
    let mut mismatches = Vec::new();
    for smp in &samples {
        let Some(row) = rows.get(smp.cycle as usize) else {
            mismatches.push(format!("cycle {} is not in trace.csv", smp.cycle));
            continue;
        };
        for (name, ours) in &smp.values {
            let theirs = parse_f64(&row[tcol(name)], name);
            if theirs.to_bits() != ours.to_bits() {
                mismatches.push(format!(
                    "cycle {} {name}: monitor {ours:?}, trace {theirs:?}",
                    smp.cycle
                ));
            }
        }
    }
    assert!(
        mismatches.is_empty(),
        "{} sample values differ from trace.csv, e.g.:\n  {}",
        mismatches.len(),
        mismatches
            .iter()
            .take(10)
            .cloned()
            .collect::<Vec<_>>()
            .join("\n  ")
    );

    // Commands: where the plant applied joint j's command k (not held), the trace row k has its
    // F^, saturation and (nothing was clamped) its voltage.
    let clamped = s["clamped_commands"].as_u64().unwrap_or(0);
    let mut checked = 0usize;
    let mut in_window = 0usize;
    for c in &commands {
        assert!((1..=JOINTS).contains(&c.joint), "command joint {}", c.joint);
        if (first..=last).contains(&c.cycle) {
            in_window += 1;
        }
        let Some(row) = rows.get(c.cycle as usize) else {
            continue;
        };
        let j = c.joint;
        if row[tcol(&format!("held{j}"))] != "0" {
            continue;
        }
        checked += 1;
        let f_hat = parse_f64(&row[tcol(&format!("f_hat{j}_v"))], "f_hat");
        let v = parse_f64(&row[tcol(&format!("v{j}_v"))], "v");
        let sat = &row[tcol(&format!("saturated{j}"))];
        if f_hat.to_bits() != c.f_hat.to_bits()
            || (clamped == 0 && v.to_bits() != c.v.to_bits())
            || *sat != c.saturated
        {
            mismatches.push(format!(
                "cycle {} joint {j}: monitor v {:?} F^ {:?} sat {}, trace v {v:?} F^ {f_hat:?} sat {sat}",
                c.cycle, c.v, c.f_hat, c.saturated
            ));
        }
    }
    // What the controllers sent in the window: every joint of every cycle, but for the
    // samples a late plant published flagged late, which controllers do not answer
    // (timing.csv's computed bits, the plant's own record).
    let cycles = s["cycles"].as_u64().expect("cycles");
    let timing =
        shared_types::timing::read_timing(&run.join(shared_types::run_dir::TIMING_FILE), cycles)
            .expect("timing.csv");
    let sent: usize = (first..=last)
        .filter_map(|k| timing.get(k as usize))
        .map(|t| t.computed_mask().count_ones() as usize)
        .sum();
    let command_ratio = in_window as f64 / sent.max(1) as f64;
    println!(
        "monitor: {in_window} voltage commands in the window ({:.2} % of the {sent} the \
         controllers computed, of {} cycles x joints), {checked} compared with applied trace rows",
        command_ratio * 100.0,
        window as usize * JOINTS
    );
    assert!(
        mismatches.is_empty(),
        "{} commands differ from trace.csv, e.g.:\n  {}",
        mismatches.len(),
        mismatches
            .iter()
            .take(10)
            .cloned()
            .collect::<Vec<_>>()
            .join("\n  ")
    );
    assert!(
        command_ratio >= 0.95,
        "the monitor received {in_window} of the {sent} commands computed in its window"
    );
    assert!(
        mout.contains("attached") && mout.contains(&session),
        "no summary in the monitor's output:\n{mout}"
    );
    assert_nothing_new_left(&before, &[session, format!("monitor-{monitor_pid}")]);
}

/// A monitor killed with SIGKILL mid-session cannot release anything: the session still ends
/// with exit 0 after all its cycles, with deadline misses like a session without a monitor, and
/// the supervisor's dead-node cleanup leaves nothing in /dev/shm or /tmp/iceoryx2.
#[test]
fn monitor_killed_mid_session_disturbs_nothing_and_leaves_nothing() {
    let venv_py = ensure_venv();
    let _g = ipc_lock();
    let before = iceoryx2_resources();
    let dir = scratch_dir("python_monitor_kill");

    // The same session without a monitor, for its deadline misses.
    let base = dir.join("baseline");
    let (mut sup, _) = start_session(&base);
    let status = wait_for(&mut sup, "supervisor (baseline)", Duration::from_secs(120));
    let b = assert_session_ok(status, &base);
    let base_misses = b["deadline_misses"].as_u64().expect("misses");

    let run = dir.join("run");
    let csv = dir.join("monitor.csv");
    let (mut sup, session) = start_session(&run);
    let monitor_err = dir.join("monitor.stderr");
    let mut monitor = Command::new(&venv_py)
        .args([
            "-m",
            "nafc_monitor",
            "attach",
            &session,
            "--csv",
            &csv.display().to_string(),
            "--quiet",
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&monitor_err).expect("file"))
        .spawn()
        .expect("start python -m nafc_monitor");
    // Kill it once it is receiving: its CSV, flushed a few times a second, has rows.
    let start = Instant::now();
    let rows_at_kill = loop {
        let rows = read(&csv)
            .lines()
            .filter(|l| l.starts_with("sample,"))
            .count();
        if rows >= 500 {
            break rows;
        }
        if let Some(st) = monitor.try_wait().expect("try_wait") {
            let _ = sup.kill();
            panic!(
                "the monitor ended ({st}) before receiving:\n{}",
                read(&monitor_err)
            );
        }
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "the monitor received nothing within 20 s:\n{}",
            read(&monitor_err)
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let monitor_pid = monitor.id();
    assert!(
        !iceoryx2_nodes_of(monitor_pid).is_empty(),
        "the receiving monitor has no iceoryx2 node"
    );
    // SAFETY: signalling our own child.
    assert_eq!(
        unsafe { libc::kill(monitor_pid as libc::pid_t, libc::SIGKILL) },
        0
    );
    let mstatus = monitor.wait().expect("wait monitor");
    assert_eq!(mstatus.signal(), Some(libc::SIGKILL), "monitor: {mstatus}");
    assert!(
        sup.try_wait().expect("try_wait").is_none(),
        "the session ended before the monitor was killed: kill earlier"
    );
    let status = wait_for(&mut sup, "supervisor", Duration::from_secs(120));
    let s = assert_session_ok(status, &run);
    let misses = s["deadline_misses"].as_u64().expect("misses");
    let cycles = s["cycles"].as_u64().expect("cycles");
    println!(
        "SIGKILLed monitor after {rows_at_kill} samples: session {} cycles of {cycles}, \
         {misses} deadline misses; without a monitor {base_misses}",
        s["cycles_run"]
    );
    // Misses on this 2-core VM come from host and machine load and vary from run to run (0.5 %
    // on a quiet machine, up to 8 % while other builds run); a plant blocked on the dead
    // subscriber or a loop the monitor disturbed shows as far more.
    assert!(
        misses <= base_misses + cycles / 10,
        "{misses} deadline misses with a killed monitor, {base_misses} without"
    );
    let base_session = b["session_id"].as_str().unwrap_or("").to_string();
    assert_nothing_new_left(
        &before,
        &[base_session, session, format!("monitor-{monitor_pid}")],
    );
}

/// The monitor finds a session in its iceoryx2 domain only (`--domain`, as the stack builds
/// the domain's configuration), and reads every sample there.
#[test]
fn monitor_follows_a_session_in_another_domain() {
    let _ipc = ipc_lock();
    let _venv = ensure_venv();
    let dir = scratch_dir("py_domain");
    let run = dir.join("run");
    let (mut child, session) = start_session_with(&run, "3", &["--domain", "nafc-test-py"]);
    let monitor = |args: &[&str]| {
        Command::new(venv_dir().join("bin").join("nafc-monitor"))
            .args(args)
            .output()
            .expect("nafc-monitor")
    };
    // Wait for the services, then list both domains.
    let start = Instant::now();
    let listed = loop {
        let out = monitor(&["sessions", "--domain", "nafc-test-py"]);
        let text = String::from_utf8_lossy(&out.stdout).to_string();
        if text.contains(&session) || start.elapsed() > Duration::from_secs(10) {
            break text;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(listed.contains(&session), "{listed}");
    let default = monitor(&["sessions"]);
    assert!(!String::from_utf8_lossy(&default.stdout).contains(&session));
    let out = monitor(&[
        "attach",
        &session,
        "--domain",
        "nafc-test-py",
        "--seconds",
        "1",
        "--quiet",
    ]);
    let said = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "{said}");
    assert!(said.contains("; 0 lost"), "{said}");
    let status = wait_for(&mut child, "supervisor", Duration::from_secs(30));
    assert!(status.success(), "{status}");
}

/// The monitor started before any run of the stack, beside a segment half made by a killed
/// process (which hangs iceoryx2 0.10's dead-node cleanup and service listing forever):
/// `sessions` and `attach` each end, and the segment is gone.
#[test]
fn monitor_beside_a_half_made_segment_hangs_nothing() {
    let _ipc = ipc_lock();
    let _venv = ensure_venv();
    let dir = scratch_dir("py_half_made");
    let monitor = |args: &[&str]| {
        output_within(
            Command::new(venv_dir().join("bin").join("nafc-monitor")).args(args),
            Duration::from_secs(60),
        )
    };
    let segment = half_made_segment_of_a_killed_plant(&dir);
    let listed = monitor(&["sessions"]);
    assert!(listed.status.success(), "{listed:?}");
    assert!(!Path::new(&segment).exists(), "sessions left {segment}");
    let segment = half_made_segment_of_a_killed_plant(&dir);
    let attached = monitor(&["attach", "nosuchsession", "--wait", "0.2", "--quiet"]);
    // No such session: the monitor says so, after its wait, instead of hanging.
    assert_eq!(attached.status.code(), Some(1), "{attached:?}");
    assert!(!Path::new(&segment).exists(), "attach left {segment}");
}

/// A second process (the monitor package's reference publisher) drives a real-time session
/// through its reference service: the joints follow what it publishes, the plant refuses and
/// counts the bad points it sends first, records what it applied, and a lockstep replay of
/// the run (which feeds the recorded points back) is bit-identical.
#[test]
fn an_external_reference_from_python_drives_the_arm_and_replays_bit_for_bit() {
    let _venv = ensure_venv();
    let _g = ipc_lock();
    let before = iceoryx2_resources();
    let dir = scratch_dir("python_reference");
    let run = dir.join("run");
    let (mut sup, session) =
        start_session_with(&run, "3", &["--reference-service", "--rate-hz", "1000"]);
    let publisher = Command::new(venv_dir().join("bin").join("nafc-monitor"))
        .args([
            "reference",
            &session,
            "--amplitude-rad",
            "0.3",
            "--period-s",
            "4",
            "--bad-points",
        ])
        .stdin(Stdio::null())
        .output()
        .expect("run nafc-monitor reference");
    let pout = String::from_utf8_lossy(&publisher.stdout);
    assert!(
        publisher.status.success(),
        "publisher: {}\n{pout}\n{}",
        publisher.status,
        String::from_utf8_lossy(&publisher.stderr)
    );
    println!("{pout}");
    let status = wait_for(&mut sup, "supervisor", Duration::from_secs(120));
    let s = assert_session_ok(status, &run);
    let r = &s["reference"];
    assert_eq!(r["source"], "service", "{r}");
    assert_eq!(r["refused_wrong_joints"], 1, "{r}");
    assert_eq!(r["refused_not_finite"], 1, "{r}");
    assert_eq!(r["refused_past"], 1, "{r}");
    assert_eq!(r["rows_dropped"], 0, "{r}");
    let applied = r["applied"].as_u64().expect("applied");
    assert!(applied > 1000, "only {applied} points applied: {r}");
    let stdout = read(&dir.join("supervisor.stdout"));
    assert!(
        stdout.contains("3 refused: 1 for a cycle run already, 1 for another number of joints, 1 with a non-finite value"),
        "{stdout}"
    );

    // The points the plant applied are in references.csv, and the trace's q_d is theirs.
    let points = shared_types::reference::read_references(&run.join("references.csv"))
        .expect("references.csv");
    assert_eq!(points.len() as u64, applied);
    let (header, rows) = trace(&run);
    let col = |name: &str| header.iter().position(|h| h == name).expect(name);
    let value = |row: &Vec<String>, name: &str| parse_f64(&row[col(name)], name);
    let first = points[0].from_cycle as usize;
    let mut next = 0;
    let mut moved = [0.0f64; JOINTS];
    for (k, row) in rows.iter().enumerate().take(3000) {
        while next < points.len() && points[next].from_cycle as usize <= k {
            next += 1;
        }
        for (j, moved) in moved.iter_mut().enumerate() {
            let q_d = value(row, &format!("q{}_desired_rad", j + 1));
            let expected = match next {
                0 => value(&rows[0], &format!("q{}_rad", j + 1)),
                n => points[n - 1].q_desired_rad[j],
            };
            assert_eq!(q_d, expected, "cycle {k}, joint {}", j + 1);
            *moved = moved.max((q_d - value(&rows[0], &format!("q{}_rad", j + 1))).abs());
            // The joints follow it, from a tenth of a second after it starts.
            if k > first + 100 {
                let e = value(row, &format!("e{}_rad", j + 1)).abs();
                assert!(
                    e < 5e-3,
                    "cycle {k}: joint {} is {e} rad off the reference",
                    j + 1
                );
            }
        }
    }
    assert!(
        moved.iter().all(|m| *m > 0.2),
        "the reference moved the joints only {moved:?} rad"
    );

    let replayed = dir.join("replayed");
    let out = stack_tests::supervisor(&[
        "replay",
        &run.display().to_string(),
        "--out",
        &replayed.display().to_string(),
    ]);
    assert_exit(&out, 0);
    let report: Value =
        serde_json::from_str(&read(&replayed.join("replay.json"))).expect("replay.json");
    assert_eq!(report["identical"], true, "{report}");
    assert_eq!(
        read(&replayed.join("trace.csv")),
        read(&run.join("trace.csv")),
        "the replayed trace differs from the recording"
    );
    assert_eq!(
        read(&replayed.join("references.csv")),
        read(&run.join("references.csv")),
        "the replay applied other points"
    );
    assert_nothing_new_left(&before, &[session]);
}

/// The monitor package reads the binary trace (`trace.zst` parts) as the stack writes it: its
/// CSV of a binary run holds, value for value and to the bit, the CSV trace of the same
/// lockstep session.
#[test]
fn the_python_reader_gives_a_binary_trace_s_values_to_the_bit() {
    let _venv = ensure_venv();
    let _g = ipc_lock();
    let dir = scratch_dir("python_trace");
    let session = ["run", "--duration-s", "1.5", "--rate-hz", "2000"];
    let (csv_run, zst_run) = (dir.join("csv"), dir.join("zst"));
    let out = stack_tests::supervisor(
        &[&session[..], &["--out", &csv_run.display().to_string()]].concat(),
    );
    assert_exit(&out, 0);
    let out = stack_tests::supervisor(
        &[
            &session[..],
            &[
                "--out",
                &zst_run.display().to_string(),
                "--trace-format",
                "zstd",
                "--trace-rotate-s",
                "1",
                "--trace-every",
                "1",
            ],
        ]
        .concat(),
    );
    assert_exit(&out, 0);
    assert!(zst_run.join("trace-00001.zst").is_file(), "two parts");
    let converted = dir.join("converted.csv");
    let py = Command::new(venv_dir().join("bin").join("nafc-monitor"))
        .args([
            "trace",
            &zst_run.display().to_string(),
            "--csv",
            &converted.display().to_string(),
        ])
        .output()
        .expect("nafc-monitor trace");
    assert!(
        py.status.success(),
        "{}",
        String::from_utf8_lossy(&py.stderr)
    );
    let rows = |path: &Path| -> Vec<Vec<u64>> {
        let mut r = csv::Reader::from_path(path).expect("csv");
        r.records()
            .map(|rec| {
                rec.expect("row")
                    .iter()
                    .map(|x| parse_f64(x, "value").to_bits())
                    .collect()
            })
            .collect()
    };
    let (want, got) = (rows(&csv_run.join("trace.csv")), rows(&converted));
    assert_eq!(want.len(), 3001);
    assert_eq!(
        got, want,
        "the Python reader's values differ from the CSV trace's"
    );
}
