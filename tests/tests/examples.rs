//! Every session file of `examples/` runs: the real supervisor starts the real plant and
//! controllers on it, shortened, and the run ends with exit 0 and a summary that has the
//! file's session and faults. The files are found by listing the folder, so a new example is
//! covered without touching this test, and each needs its line in `examples/README.md`.

use shared_types::config::FaultConfig;
use shared_types::SessionConfig;
use stack_tests::*;
use std::path::{Path, PathBuf};

/// Simulated seconds each example runs for, unless a fault needs more.
const SHORT_S: f64 = 0.3;
/// Simulated seconds kept after the latest fault starts (or, for a stall, ends), so it acts
/// and its effect (a restart, a watchdog trip) lands in the run.
const AFTER_FAULT_S: f64 = 0.3;

fn examples_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .join("examples")
}

/// The session files of `examples/`, by name.
fn example_files() -> Vec<PathBuf> {
    let dir = examples_dir();
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    files
}

/// How long a shortened run of `cfg` must last for its faults to act (s).
fn short_duration(cfg: &SessionConfig) -> f64 {
    cfg.faults
        .iter()
        .map(|f| match f {
            FaultConfig::ControllerStall { duration_s, .. } => f.at_s() + duration_s,
            _ => f.at_s(),
        })
        .map(|t| t + AFTER_FAULT_S)
        .fold(SHORT_S, f64::max)
        .min(cfg.duration_s)
}

#[test]
fn every_example_is_listed_in_the_examples_readme() {
    let readme_path = examples_dir().join("README.md");
    let readme = std::fs::read_to_string(&readme_path)
        .unwrap_or_else(|e| panic!("{}: {e}", readme_path.display()));
    let files = example_files();
    assert!(!files.is_empty(), "no session files in examples/");
    for f in files {
        let name = f.file_name().expect("file name").to_string_lossy();
        let command = format!("supervisor run examples/{name}");
        assert!(
            readme.lines().any(|l| l.contains(&command)),
            "examples/README.md has no line with `{command}`"
        );
    }
}

#[test]
fn every_example_runs_and_writes_its_summary() {
    let _g = ipc_lock();
    let before = iceoryx2_resources();
    let scratch = scratch_dir("examples");
    let started = std::time::Instant::now();
    let files = example_files();
    assert!(!files.is_empty(), "no session files in examples/");
    for file in files {
        let name = file.file_stem().expect("file stem").to_string_lossy();
        let cfg = SessionConfig::from_file(&file).unwrap_or_else(|e| panic!("{name}: {e}"));
        let duration = short_duration(&cfg);
        let out_dir = scratch.join(&*name);
        let run_started = std::time::Instant::now();
        let out = supervisor(&[
            "run",
            &file.display().to_string(),
            "--duration-s",
            &duration.to_string(),
            "--out",
            &out_dir.display().to_string(),
        ]);
        assert_exit(&out, 0);
        let s = summary(&out_dir);
        eprintln!(
            "{name}: {duration} s simulated in {:.1} s",
            run_started.elapsed().as_secs_f64()
        );
        assert_eq!(
            s["mode"],
            serde_json::to_value(cfg.mode).expect("mode"),
            "{name}"
        );
        assert_eq!(s["rate_hz"].as_f64(), Some(cfg.rate_hz), "{name}");
        let cycles = (duration * cfg.rate_hz).round() as u64;
        assert_eq!(s["cycles_run"].as_u64(), Some(cycles), "{name}");
        let configured = s["faults"].as_array().map_or(0, |f| {
            f.iter().filter(|e| e["event"] == "configured").count()
        });
        assert_eq!(configured, cfg.faults.len(), "{name}: {}", s["faults"]);
    }
    eprintln!("every example in {:.1} s", started.elapsed().as_secs_f64());
    assert_nothing_left(&before);
}
