//! Helpers for the cross-process tests: they start the real supervisor, plant-proc and
//! controller-proc executables over real iceoryx2 services and read what the runs left.

use serde_json::Value;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::{Mutex, MutexGuard};

static IPC: Mutex<()> = Mutex::new(());

/// Serialises the IPC tests of one test binary, so that checks of what is left in shared
/// memory see only their own sessions.
pub fn ipc_lock() -> MutexGuard<'static, ()> {
    IPC.lock().unwrap_or_else(|p| p.into_inner())
}

/// The workspace's executable `name`, built by `cargo test` next to the test binaries.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .expect("target/<profile>");
    let path = dir.join(name);
    assert!(
        path.is_file(),
        "{} is missing: run the tests with `cargo test --release --workspace`",
        path.display()
    );
    path
}

/// A fresh, empty directory for one test.
pub fn scratch_dir(test: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("nafc-stack-tests-{}-{test}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create scratch dir");
    dir
}

/// Runs `supervisor` with `args` to its end.
pub fn supervisor(args: &[&str]) -> Output {
    Command::new(bin("supervisor"))
        .args(args)
        .output()
        .expect("start supervisor")
}

/// The iceoryx2 shared-memory objects and node files present now.
pub fn iceoryx2_resources() -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    for dir in ["/dev/shm", "/tmp/iceoryx2/nodes", "/tmp/iceoryx2/services"] {
        if let Ok(entries) = std::fs::read_dir(dir) {
            for e in entries.flatten() {
                let name = e.file_name().to_string_lossy().to_string();
                if dir != "/dev/shm" || name.starts_with("iox2_") {
                    out.insert(format!("{dir}/{name}"));
                }
            }
        }
    }
    out
}

/// Whether process `pid` still exists.
pub fn pid_alive(pid: u64) -> bool {
    // SAFETY: signal 0 only checks for existence.
    unsafe { libc::kill(pid as libc::pid_t, 0) == 0 }
}

/// summary.json of a run directory.
pub fn summary(dir: &Path) -> Value {
    let path = dir.join("summary.json");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).expect("summary.json is JSON")
}

/// trace.csv of a run directory: the header and the rows.
pub fn trace(dir: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let path = dir.join("trace.csv");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header = lines
        .next()
        .unwrap_or("")
        .split(',')
        .map(str::to_string)
        .collect();
    let rows = lines
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    (header, rows)
}

/// Process ids of every process a run started, from its summary.
pub fn controller_pids(s: &Value) -> Vec<u64> {
    s["grants"]["controllers"]
        .as_array()
        .map(|a| a.iter().filter_map(|c| c["pid"].as_u64()).collect())
        .unwrap_or_default()
}

/// Asserts the run exited with `code`, showing its output otherwise.
pub fn assert_exit(out: &Output, code: i32) {
    assert_eq!(
        out.status.code(),
        Some(code),
        "exit status {:?}\nstdout:\n{}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}
