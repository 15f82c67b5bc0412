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

/// One bad input the supervisor must refuse: the README's table is generated from these.
#[derive(Debug, Clone)]
pub struct BadInput {
    /// What the user gave: flags, or the session file's text.
    pub input: &'static str,
    /// Whether `input` is a session file's text (else command-line flags, space-separated).
    pub is_file: bool,
    /// Words the message must contain (the key, the value, the rule).
    pub needles: &'static [&'static str],
}

/// Every bad-input case of the tests, in the README's order.
pub const BAD_INPUTS: &[BadInput] = &[
    BadInput {
        input: "ratehz = 1000.0",
        is_file: true,
        needles: &["ratehz", "line 1"],
    },
    BadInput {
        input: "rate_hz = \"fast\"",
        is_file: true,
        needles: &["rate_hz", "line 1", "f64"],
    },
    BadInput {
        input: "duration_s = = 5",
        is_file: true,
        needles: &["line 1", "column"],
    },
    BadInput {
        input: "--rate-hz 0",
        is_file: false,
        needles: &["rate_hz", "0", "greater than 0"],
    },
    BadInput {
        input: "--rate-hz -1000",
        is_file: false,
        needles: &["rate_hz", "-1000"],
    },
    BadInput {
        input: "--rate-hz 25000",
        is_file: false,
        needles: &["rate_hz", "25000", "20000"],
    },
    BadInput {
        input: "--duration-s 0",
        is_file: false,
        needles: &["duration_s", "0"],
    },
    BadInput {
        input: "--duration-s -2",
        is_file: false,
        needles: &["duration_s", "-2"],
    },
    BadInput {
        input: "rate_hz = nan",
        is_file: true,
        needles: &["rate_hz", "NaN", "finite"],
    },
    BadInput {
        input: "[[fault]]\nkind = \"step_disturbance\"\njoint = 0\nat_s = 2.0\nvolts = 2.0",
        is_file: true,
        needles: &["fault[0].joint", "0", "1 to 3"],
    },
    BadInput {
        input: "--step-disturbance 4:2.0@2.0",
        is_file: false,
        needles: &["joint", "4", "1 to 3"],
    },
    BadInput {
        input: "--controller pid",
        is_file: false,
        needles: &["pid", "nafc"],
    },
    BadInput {
        input: "[controller]\nkind = \"pid\"",
        is_file: true,
        needles: &["pid", "line 2"],
    },
    BadInput {
        input: "[[fault]]\nkind = \"meteor\"",
        is_file: true,
        needles: &["meteor", "line 2", "fault.kind"],
    },
    BadInput {
        input: "[controller.nafc]\nsigma = 0.0",
        is_file: true,
        needles: &["controller.nafc.sigma", "0"],
    },
    BadInput {
        input: "[plant]\nintegration_step_s = 3e-5",
        is_file: true,
        needles: &["plant.integration_step_s", "divide"],
    },
    BadInput {
        input: "--nice -30",
        is_file: false,
        needles: &["realtime.nice", "-30", "-20 to 19"],
    },
    BadInput {
        input: "--cores shared --wait spin",
        is_file: false,
        needles: &["realtime.wait", "spin", "one core"],
    },
    BadInput {
        input: "[realtime]\nrt = true\npacing = \"spin\"",
        is_file: true,
        needles: &["realtime.pacing", "spin", "throttling"],
    },
    BadInput {
        input: "/nonexistent/session.toml",
        is_file: false,
        needles: &["/nonexistent/session.toml", "No such file"],
    },
];

/// The first line of a message, with the scratch directory replaced so the table is stable.
pub fn message_line(stderr: &str, dir: &Path) -> String {
    let text = stderr.replace(&dir.display().to_string(), "<dir>");
    text.lines()
        .find(|l| !l.trim().is_empty())
        .unwrap_or("")
        .trim()
        .to_string()
}

/// Process ids whose parent is `parent`, from /proc.
pub fn child_pids(parent: u32) -> Vec<u32> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
        let ppid = stat
            .rsplit_once(')')
            .and_then(|(_, rest)| rest.split_whitespace().nth(1))
            .and_then(|p| p.parse::<u32>().ok());
        if ppid == Some(parent) {
            out.push(pid);
        }
    }
    out
}

/// A process's command line, one argument per entry (empty once it is gone).
pub fn cmdline(pid: u32) -> Vec<String> {
    std::fs::read(format!("/proc/{pid}/cmdline"))
        .map(|b| {
            b.split(|c| *c == 0)
                .filter(|a| !a.is_empty())
                .map(|a| String::from_utf8_lossy(a).to_string())
                .collect()
        })
        .unwrap_or_default()
}

/// Entries of iceoryx2's node directory (`/tmp/iceoryx2/nodes`: a node's directory
/// `<node id>` and its `iox2_<node id>.node_monitor*` files) whose node was created by one of
/// `pids`: iceoryx2 puts the creator's pid into the node id.
pub fn iceoryx2_node_entries_of(pids: &[u32]) -> Vec<String> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/tmp/iceoryx2/nodes")
        .into_iter()
        .flatten()
        .flatten()
    {
        let name = e.file_name().to_string_lossy().to_string();
        let id = name
            .strip_prefix("iox2_")
            .and_then(|n| n.split('.').next())
            .unwrap_or(&name);
        if let Ok(id) = id.parse::<u128>() {
            let (pid, _) = shared_types::services::node_creator(id);
            if pids.contains(&pid) {
                out.push(e.path().display().to_string());
            }
        }
    }
    out.sort();
    out
}
