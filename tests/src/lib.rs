//! Helpers for the cross-process tests: they start the real supervisor, plant-proc and
//! controller-proc executables over real iceoryx2 services and read what the runs left.

use serde_json::Value;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::{Mutex, MutexGuard, OnceLock};

static IPC: Mutex<()> = Mutex::new(());

/// Serialises the IPC tests of one test binary, so that checks of what is left in shared
/// memory see only their own sessions.
pub fn ipc_lock() -> MutexGuard<'static, ()> {
    test_domain();
    IPC.lock().unwrap_or_else(|p| p.into_inner())
}

/// Test domains the tests name themselves (the link's two hosts, say), which
/// [`iceoryx2_resources`] checks beside [`test_domain`].
pub const NAMED_TEST_DOMAINS: &str = "nafc-test-";

/// The iceoryx2 domain every session of this test process runs in, and its own nodes: set as
/// `NAFC_DOMAIN` for the whole process (so for every process it starts) at its first use,
/// before any of them starts ([`bin`] and [`ipc_lock`] make sure). A session another user
/// or terminal runs meanwhile, in the default domain or its own, shares nothing with the
/// tests', and their leak checks do not see it. The name is `t-<test binary>-<slot>`, the
/// slot the first one that no other process holds (a `flock` held for the process's life),
/// so that a second copy of the suite gets domains of its own while the names, and the one
/// management segment iceoryx2 keeps per domain for the machine's life, stay a few.
pub fn test_domain() -> &'static str {
    static DOMAIN: OnceLock<String> = OnceLock::new();
    DOMAIN.get_or_init(|| {
        use std::os::unix::io::AsRawFd;
        let exe = std::env::current_exe().expect("test executable path");
        let stem = exe
            .file_stem()
            .map(|s| s.to_string_lossy().to_string())
            .unwrap_or_default();
        // Cargo names a test binary `<name>-<hash>`. The domain's name goes into the paths of
        // iceoryx2's sockets, which Unix limits to 107 bytes, so it is short: `t`, three
        // letters of the name and the slot.
        let name: String = stem
            .split('-')
            .next()
            .unwrap_or("tests")
            .chars()
            .filter(char::is_ascii_alphanumeric)
            .take(3)
            .collect();
        let dir = shared_types::user_files::private_dir(Path::new("test-domains"))
            .expect("this user's folder for the test domains' locks");
        let domain = (0..64)
            .find_map(|slot| {
                let domain = format!("t{name}{slot}");
                let lock = std::fs::OpenOptions::new()
                    .create(true)
                    .truncate(false)
                    .write(true)
                    .open(dir.join(format!("{domain}.lock")))
                    .expect("a test domain's lock file");
                // SAFETY: flock on a descriptor this process owns; the file is kept open
                // (leaked) so the lock holds until the process ends.
                let held = unsafe { libc::flock(lock.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
                (held == 0).then(|| {
                    std::mem::forget(lock);
                    domain
                })
            })
            .expect("a free test domain slot of 64");
        // The test process's other threads read the environment only through std, which
        // takes its lock against this write.
        std::env::set_var(shared_types::config::DOMAIN_ENV, &domain);
        // And the test process's own nodes (a rogue publisher, a squatter) are there too.
        shared_types::services::select_domain(Some(&domain))
            .expect("the test process's nodes in the test domain");
        domain
    })
}

/// The workspace's executable `name`, built by `cargo test` next to the test binaries.
pub fn bin(name: &str) -> PathBuf {
    test_domain();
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

/// The reference data the tests hold the stack to: a file of `tests/fixtures/`, copied byte for
/// byte from the independent reference runs (docs/model.md, §5), so a plain clone has them.
pub fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures")
        .join(name)
}

/// A JSON file of `tests/fixtures/`.
pub fn fixture_json(name: &str) -> Value {
    let path = fixture(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A test's scratch directory, removed with everything in it when dropped (at the end of the
/// test, or as a failed test unwinds); it derefs to its path.
#[derive(Debug)]
pub struct ScratchDir(tempfile::TempDir);

impl std::ops::Deref for ScratchDir {
    type Target = Path;

    fn deref(&self) -> &Path {
        self.0.path()
    }
}

impl AsRef<Path> for ScratchDir {
    fn as_ref(&self) -> &Path {
        self.0.path()
    }
}

/// Copies the files (not the subdirectories) of `from` into `to`, made if missing: a run
/// directory to modify without touching the recording.
pub fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("mkdir");
    for e in std::fs::read_dir(from).expect("read dir").flatten() {
        if e.path().is_file() {
            std::fs::copy(e.path(), to.join(e.file_name())).expect("copy");
        }
    }
}

/// A fresh, empty directory for one test, named after it; keep it alive for as long as the
/// test uses it.
pub fn scratch_dir(test: &str) -> ScratchDir {
    let dir = tempfile::Builder::new()
        .prefix(&format!("nafc-stack-tests-{test}-"))
        .tempdir()
        .expect("create scratch dir");
    ScratchDir(dir)
}

/// Children killed (SIGKILL) and reaped when dropped, so that a test that fails halfway
/// leaves none of the processes it started by hand.
pub struct Reaped(pub Vec<std::process::Child>);

impl Drop for Reaped {
    fn drop(&mut self) {
        for c in &mut self.0 {
            // An ended and reaped child refuses the kill; that is fine.
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Runs `supervisor` with `args` to its end.
pub fn supervisor(args: &[&str]) -> Output {
    Command::new(bin("supervisor"))
        .args(args)
        .output()
        .expect("start supervisor")
}

/// Runs `supervisor` with `args` to its end at nice value `nice`, which its children inherit:
/// a session whose every process, the supervisor's watching included, must keep up on a
/// machine busy with other work. Where the value is refused (it needs CAP_SYS_NICE below 0),
/// it runs at the test's own.
pub fn supervisor_at_nice(args: &[&str], nice: i32) -> Output {
    use std::os::unix::process::CommandExt;
    let mut cmd = Command::new(bin("supervisor"));
    cmd.args(args);
    // SAFETY: the closure runs between fork and exec and only makes the setpriority system
    // call, which is async-signal-safe; its result is deliberately ignored (see above).
    unsafe {
        cmd.pre_exec(move || {
            libc::setpriority(libc::PRIO_PROCESS, 0, nice);
            Ok(())
        });
    }
    cmd.output().expect("start supervisor")
}

/// This user's iceoryx2 root path of the test domain ([`test_domain`]), as the stack sets it.
pub fn iceoryx2_root() -> PathBuf {
    shared_types::user_files::user_root()
        .join(shared_types::services::domain_folder(Some(test_domain())))
}

/// iceoryx2's file prefix of the test domain ([`test_domain`]).
pub fn iceoryx2_prefix() -> String {
    shared_types::services::domain_prefix(Some(test_domain()))
}

/// The iceoryx2 shared-memory objects and node files present now of the tests' domains:
/// [`test_domain`] and those the tests name ([`NAMED_TEST_DOMAINS`]), none of anyone else's.
pub fn iceoryx2_resources() -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let user = shared_types::user_files::user_root();
    let mut domains = vec![test_domain().to_string()];
    let named = user.join(shared_types::services::domain_folder(Some("x")));
    if let Some(all) = named.parent() {
        for d in std::fs::read_dir(all).into_iter().flatten().flatten() {
            let name = d.file_name().to_string_lossy().to_string();
            if name.starts_with(NAMED_TEST_DOMAINS) {
                domains.push(name);
            }
        }
    }
    let mut dirs = Vec::new();
    let mut prefixes = Vec::new();
    for d in &domains {
        let root = user.join(shared_types::services::domain_folder(Some(d)));
        for sub in ["nodes", "services"] {
            dirs.push(root.join(sub));
        }
        prefixes.push(shared_types::services::domain_prefix(Some(d)));
    }
    let keep = |name: &str| {
        // iceoryx2 keeps one management segment per domain for the machine's lifetime; it
        // is no session's leftover.
        !name.ends_with(".global_mgmt")
    };
    for dir in &dirs {
        for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let name = e.file_name().to_string_lossy().to_string();
            if keep(&name) {
                out.insert(format!("{}/{name}", dir.display()));
            }
        }
    }
    for e in std::fs::read_dir("/dev/shm")
        .into_iter()
        .flatten()
        .flatten()
    {
        let name = e.file_name().to_string_lossy().to_string();
        if keep(&name) && prefixes.iter().any(|p| name.starts_with(p.as_str())) {
            out.insert(format!("/dev/shm/{name}"));
        }
    }
    out
}

/// Nothing of iceoryx2's is here now that was not in `before` (what an earlier test's
/// killed process left may be cleaned meanwhile, which is no leftover of this one).
pub fn assert_nothing_left(before: &BTreeSet<String>) {
    let left: Vec<String> = iceoryx2_resources().difference(before).cloned().collect();
    assert!(left.is_empty(), "leftovers: {left:?}");
}

/// Whether process `pid` still exists.
pub fn pid_alive(pid: u64) -> bool {
    // SAFETY: signal 0 only checks for existence.
    unsafe { libc::kill(pid as libc::pid_t, 0) == 0 }
}

/// summary.json of a run directory.
pub fn summary(dir: &Path) -> Value {
    let path = dir.join(shared_types::run_dir::SUMMARY_FILE);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).expect("summary.json is JSON")
}

/// Joint `j`'s (0-based) max |e| in a summary (rad).
pub fn max_e(s: &Value, j: usize) -> f64 {
    s["joints"][j]["max_abs_error_rad"]
        .as_f64()
        .expect("max_abs_error_rad")
}

/// Every joint's max |e| in summary `s` is, to the bit, the reference's (the in-process
/// loop's figures for the same session): nothing the test did disturbed the run.
pub fn assert_undisturbed(s: &Value, reference: &[shared_types::run_dir::JointFigures]) {
    for (j, f) in reference.iter().enumerate() {
        assert_eq!(
            max_e(s, j),
            f.max_abs_error_rad,
            "joint {} disturbed",
            j + 1
        );
    }
}

/// trace.csv of a run directory: the header and the rows, each field as written. Every row
/// must also read back as the shared row type, as any reader gets it. A binary `trace.zst`
/// (a long session's, `trace.format = "auto"`) reads as its values written as the CSV would
/// write them.
pub fn trace(dir: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let zst = dir.join(shared_types::run_dir::TRACE_ZST_FILE);
    if zst.is_file() {
        let file = std::fs::File::open(&zst).unwrap_or_else(|e| panic!("{}: {e}", zst.display()));
        let mut r = shared_types::trace_zst::ZstTraceReader::open(std::io::BufReader::new(file))
            .unwrap_or_else(|e| panic!("{}: {e}", zst.display()));
        let header = r.names().to_vec();
        assert_eq!(header, shared_types::trace::header(), "{}", zst.display());
        let (mut rows, mut values) = (Vec::new(), Vec::new());
        while r
            .next_row(&mut values)
            .unwrap_or_else(|e| panic!("{}: {e}", zst.display()))
        {
            rows.push(values.iter().map(f64::to_string).collect());
        }
        return (header, rows);
    }
    read_trace(dir, false)
}

/// [`trace`] of a run whose plant was SIGKILLed: a row the kill cut short is left out, by the
/// rule `supervisor`'s trace reader follows ([`shared_types::trace::whole_rows_end`]).
pub fn trace_up_to_a_kill(dir: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    read_trace(dir, true)
}

fn read_trace(dir: &Path, killed: bool) -> (Vec<String>, Vec<Vec<String>>) {
    let path = dir.join(shared_types::run_dir::TRACE_FILE);
    let mut text =
        std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    if killed {
        let file = std::fs::File::open(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let end = shared_types::trace::whole_rows_end(&file)
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        if let Some(end) = end {
            text.truncate(end as usize);
        }
    }
    let mut records = csv::ReaderBuilder::new()
        .has_headers(false)
        .from_reader(text.as_bytes())
        .into_records()
        .map(|r| {
            r.unwrap_or_else(|e| panic!("{}: {e}", path.display()))
                .iter()
                .map(str::to_string)
                .collect::<Vec<String>>()
        });
    let header = records.next().unwrap_or_default();
    assert_eq!(header, shared_types::trace::header(), "{}", path.display());
    let rows: Vec<Vec<String>> = records.collect();
    let mut typed = 0;
    for (i, r) in shared_types::trace::records(text.as_bytes()).enumerate() {
        r.unwrap_or_else(|e| panic!("{} row {}: {e}", path.display(), i + 1));
        typed += 1;
    }
    assert_eq!(typed, rows.len(), "{}", path.display());
    (header, rows)
}

/// Process ids of every process a run started, from its summary.
pub fn controller_pids(s: &Value) -> Vec<u64> {
    s["grants"]["controllers"]
        .as_array()
        .map(|a| a.iter().filter_map(|c| c["pid"].as_u64()).collect())
        .unwrap_or_default()
}

/// Runs `cmd` to its end, or kills it and panics once `budget` has passed: for inputs that
/// could block a process forever. The budget only tells "ends" from "never ends", so it is
/// far above what the command needs.
pub fn output_within(cmd: &mut Command, budget: std::time::Duration) -> Output {
    let child = cmd
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start");
    let pid = child.id();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(child.wait_with_output());
    });
    match rx.recv_timeout(budget) {
        Ok(out) => out.expect("wait for the child"),
        Err(_) => {
            // SAFETY: killing our own child, which has not been reaped (its waiter is blocked).
            unsafe { libc::kill(pid as libc::pid_t, libc::SIGKILL) };
            panic!("{cmd:?} still running after {budget:?}");
        }
    }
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

/// One bad input the supervisor must refuse: docs/bad-input.md's table is generated from these.
#[derive(Debug, Clone)]
pub struct BadInput {
    /// What the user gave: flags, or the session file's text.
    pub input: &'static str,
    /// Whether `input` is a session file's text (else command-line flags, space-separated).
    pub is_file: bool,
    /// Words the message must contain (the key, the value, the rule).
    pub needles: &'static [&'static str],
}

/// Every bad-input case of the tests, in docs/bad-input.md's order.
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
        input: "--duration-s 2000000 --rate-hz 10000",
        is_file: false,
        needles: &["duration_s", "20000000000 cycles", "at most 10000000000"],
    },
    BadInput {
        input: "--trace-every 0",
        is_file: false,
        needles: &["--trace-every (trace.every)", "must be from 1"],
    },
    BadInput {
        input: "--trace-rotate-mb 0.5",
        is_file: false,
        needles: &["--trace-rotate-mb (trace.rotate_mb)", "must be 0 (one file) or from 1"],
    },
    BadInput {
        input: "--reference-file fixtures/bad-reference-joints.csv",
        is_file: false,
        needles: &["bad-reference-joints.csv line 3", "9 values", "has 7"],
    },
    BadInput {
        input: "--reference-file fixtures/bad-reference-nan.csv",
        is_file: false,
        needles: &["line 3", "q_d2_rad = NaN is not a finite number"],
    },
    BadInput {
        input: "--reference-file fixtures/bad-reference-backwards.csv",
        is_file: false,
        needles: &["line 4", "cycle 400 is not after", "cannot go back in time"],
    },
    BadInput {
        input: "--reference-file fixtures/no-such-reference.csv",
        is_file: false,
        needles: &["no-such-reference.csv", "No such file"],
    },
    BadInput {
        input: "[trajectory]\nreference = \"file\"",
        is_file: true,
        needles: &["trajectory.reference", "needs trajectory.reference_file"],
    },
    BadInput {
        input: "--reference-service --reference-file fixtures/bad-reference-nan.csv",
        is_file: false,
        needles: &["--reference-service", "cannot be used with"],
    },
    BadInput {
        input: "--link zenoh --reference-service",
        is_file: false,
        needles: &["trajectory.reference", "needs link.secret_file", "steer the arm"],
    },
    BadInput {
        input: "[trace]\nformat = \"parquet\"",
        is_file: true,
        needles: &["format", "parquet", "auto", "csv", "zstd"],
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
        input: "--duration-s 1e-300",
        is_file: false,
        needles: &["duration_s", "1e-300", "gives 1e-297 cycles"],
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
        needles: &["meteor", "line 2", "fault[0].kind"],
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
    BadInput {
        input: "/dev/zero",
        is_file: false,
        needles: &["/dev/zero", "character device", "not a regular file"],
    },
    BadInput {
        input: "[controller]\nestimate_ratio = 5e-324",
        is_file: true,
        needles: &["controller.estimate_ratio", "5e-324", "0.1 to 10"],
    },
    BadInput {
        input: "[trajectory]\ntravel_rad = [2.0, 1.7e308, 2.0]",
        is_file: true,
        needles: &["trajectory.travel_rad[1]", "1.7e308", "no load"],
    },
    BadInput {
        input: "[trajectory]\ntravel_rad = [-1.7e308, 2.0, 2.0]",
        is_file: true,
        needles: &["trajectory.travel_rad[0]", "-1.7e308", "no load"],
    },
    BadInput {
        input: "[plant]\nviscous_friction_n_m_s = [0.0, 1e9, 0.0]",
        is_file: true,
        needles: &["plant.viscous_friction_n_m_s[1]", "1000000000", "RK4"],
    },
    BadInput {
        input: "--step-disturbance 2:1e308@1",
        is_file: false,
        needles: &["fault[0].volts", "1e308", "40 V"],
    },
    BadInput {
        input: "--payload 1e308@1",
        is_file: false,
        needles: &["fault[0].mass_kg", "1e308", "19.60 kg"],
    },
    BadInput {
        input: "[plant]\ninitial_q_rad = [0.0, 1.5, 0.0, \"junk\", {a=1}]",
        is_file: true,
        needles: &["plant.initial_q_rad", "length 5", "exactly 3"],
    },
    BadInput {
        input: "[plant]\ninitial_q_rad = [0.0, 1.5]",
        is_file: true,
        needles: &["plant.initial_q_rad", "length 2", "exactly 3"],
    },
    BadInput {
        input: "[[fault]]\nkind = \"step_disturbance\"\njoint = \"2\"\nat_s = 2.0\nvolts = 2.0",
        is_file: true,
        needles: &["fault[0].joint", "\"2\"", "1 to 3"],
    },
    BadInput {
        input: "[realtime]\nrt = false\n[realtime]\nnice = 0",
        is_file: true,
        needles: &["line 3", "realtime", "duplicate key"],
    },
    BadInput {
        input: "[[fault]]\nkind = \"sensor_noise\"\njoint = 2\nseed = 1.5",
        is_file: true,
        needles: &["fault[0].seed", "1.5", "u64"],
    },
    BadInput {
        input: "[[fault]]\nkind = \"step_disturbance\"\njoint = 2\nat_s = 2.0",
        is_file: true,
        needles: &["fault[0].volts", "missing", "needs joint, at_s, volts"],
    },
    BadInput {
        input: "--kill-controller 2@1 --kill-controller 2@2 --kill-controller 2@3 --kill-controller 2@4",
        is_file: false,
        needles: &["fault[3].joint", "kill number 4", "max_restarts = 3"],
    },
    BadInput {
        input: "--domain a/b",
        is_file: false,
        needles: &["--domain (domain)", "a/b", "ASCII letters"],
    },
    BadInput {
        input: "--link tcp",
        is_file: false,
        needles: &["--link", "tcp", "not a link"],
    },
    BadInput {
        input: "--remote-joint 2",
        is_file: false,
        needles: &["link.remote_joints", "[2]", "needs link.kind"],
    },
    BadInput {
        input: "--link zenoh --remote-joint 4",
        is_file: false,
        needles: &["link.remote_joints[0]", "4", "joint from 1 to 3"],
    },
    BadInput {
        input: "[link]\nkind = \"zenoh\"\nzenoh_config = \"/nonexistent/nafc.json5\"",
        is_file: true,
        needles: &["link.zenoh_config", "/nonexistent/nafc.json5"],
    },
    BadInput {
        input: "[controller.nafc]\nadaptation = \"fast\"",
        is_file: true,
        needles: &["controller.nafc.adaptation", "fast", "paper", "robust"],
    },
    BadInput {
        input: "--adaptation fast",
        is_file: false,
        needles: &["--adaptation", "fast", "paper, robust"],
    },
    BadInput {
        input: "[controller.nafc.robust]\nmin_resistance_share = 1.5",
        is_file: true,
        needles: &["controller.nafc.robust.min_resistance_share", "1.5", "at most 1"],
    },
    BadInput {
        input: "[controller.nafc.robust]\nshape_bound_v = 0.0",
        is_file: true,
        needles: &["controller.nafc.robust.shape_bound_v", "greater than 0"],
    },
    BadInput {
        input: "[link]\njoin_timeout_s = 1e300",
        is_file: true,
        needles: &["link.join_timeout_s", "1e300", "at most 86400 s"],
    },
    BadInput {
        input: "[link]\nkind = \"zenoh\"\nremote_joints = [2]",
        is_file: true,
        needles: &["link.remote_joints", "needs link.secret_file", "link.insecure = true"],
    },
    BadInput {
        input: "[link]\nkind = \"zenoh\"\nremote_joints = [2]\nsecret_file = \"/etc/passwd\"",
        is_file: true,
        needles: &["link secret", "/etc/passwd", "mode 644", "chmod 600"],
    },
    BadInput {
        input: "[link]\nkind = \"zenoh\"\nremote_joints = [2]\nsecret_file = \"/nonexistent/link.secret\"",
        is_file: true,
        needles: &["link secret", "/nonexistent/link.secret", "No such file"],
    },
    BadInput {
        input: "[link]\nkind = \"zenoh\"\ninsecure = true\nsecret_file = \"/etc/passwd\"",
        is_file: true,
        needles: &["link.insecure", "cannot be combined with link.secret_file"],
    },
    BadInput {
        input: "[controller.nafc]\ngamma = 1e308",
        is_file: true,
        needles: &["controller.nafc.gamma", "1e308", "from 0 to 10000000"],
    },
    BadInput {
        input: "[plant.links]\ncom_scale = [1.0, 1e300, 1.0]",
        is_file: true,
        needles: &["plant.links.com_scale[1]", "1e300", "from 0.001 to 1000"],
    },
    BadInput {
        input: "[plant.links]\nmass_kg = [1e300, 18.18, 10.99]",
        is_file: true,
        needles: &["plant.links.mass_kg[0]", "1e300", "within a factor of 1000"],
    },
    BadInput {
        input: "[plant.motors]\ngear_ratio = [0.02, 1e30, 0.02]",
        is_file: true,
        needles: &["plant.motors.gear_ratio[1]", "1e30", "within a factor of 1000"],
    },
    BadInput {
        input: "[plant]\ninitial_q_rad = [0.0, 1e300, 0.0]",
        is_file: true,
        needles: &["plant.initial_q_rad[1]", "1e300", "from -2 pi to 2 pi rad"],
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
    std::fs::read_dir("/proc")
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| e.file_name().to_string_lossy().parse::<u32>().ok())
        .filter(|pid| shared_types::os::parent_pid(*pid) == Some(parent))
        .collect()
}

/// The session id of a running supervisor: the `--session` argument of its plant-proc
/// child, waited for up to 30 s.
pub fn session_of(supervisor: &mut std::process::Child) -> String {
    let start = std::time::Instant::now();
    loop {
        for pid in child_pids(supervisor.id()) {
            let args = cmdline(pid);
            let is_plant = args
                .first()
                .and_then(|a| Path::new(a).file_name())
                .is_some_and(|n| n == "plant-proc");
            if is_plant {
                if let Some(i) = args.iter().position(|a| a == "--session") {
                    if let Some(id) = args.get(i + 1) {
                        return id.clone();
                    }
                }
            }
        }
        if let Ok(Some(status)) = supervisor.try_wait() {
            panic!("the supervisor ended ({status}) before its plant-proc was seen");
        }
        if start.elapsed() > std::time::Duration::from_secs(30) {
            let _ = supervisor.kill();
            panic!("no plant-proc child of the supervisor within 30 s");
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
}

/// The pid of the supervisor's controller-proc child hosting `joint` (1-based), if running.
pub fn controller_of(supervisor: &std::process::Child, joint: usize) -> Option<u32> {
    child_pids(supervisor.id()).into_iter().find(|pid| {
        let args = cmdline(*pid);
        let is_controller = args.first().is_some_and(|a| a.ends_with("controller-proc"));
        let joints = args
            .iter()
            .position(|a| a == "--joint")
            .and_then(|i| args.get(i + 1));
        is_controller && joints.is_some_and(|j| j.split(',').any(|x| x.parse() == Ok(joint)))
    })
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

/// Entries of iceoryx2's node directory (`nodes` in [`iceoryx2_root`]: a node's directory
/// `<node id>` and its `iox2_<node id>.node_monitor*` files) whose node was created by one of
/// `pids`: iceoryx2 puts the creator's pid into the node id.
pub fn iceoryx2_node_entries_of(pids: &[u32]) -> Vec<String> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(iceoryx2_root().join("nodes"))
        .into_iter()
        .flatten()
        .flatten()
    {
        let name = e.file_name().to_string_lossy().to_string();
        let id = name
            .strip_prefix(&iceoryx2_prefix())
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

/// Makes a shared-memory segment as a process SIGKILLed in the middle of making it leaves it
/// (zero size, write-only, held by nobody), from a service segment of a plant started in
/// `dir` and SIGKILLed: its node is then dead, and its cleanup opens that segment, on which
/// iceoryx2 0.10 waits forever. Returns the segment's path.
pub fn half_made_segment_of_a_killed_plant(dir: &Path) -> String {
    use std::os::unix::fs::PermissionsExt;
    use std::process::Stdio;
    use std::time::Duration;
    static MADE: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let n = MADE.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let cfg = dir.join("session.toml");
    std::fs::write(&cfg, "duration_s = 60\n").expect("write session file");
    // The segment found may be gone by the time it is opened (seen once in a full suite; most
    // likely another dead node's, which the plant's start-up cleanup removes), so a new plant
    // is tried.
    let half_made = (0..5).find_map(|attempt| {
        let session = format!("halfseg{}x{n}a{attempt}", std::process::id());
        let mut plant = Command::new(bin("plant-proc"))
            .args(["run", "--session", &session, "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(dir.join(format!("plant{n}-{attempt}")))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start plant");
        let maps = format!("/proc/{}/maps", plant.id());
        let start = std::time::Instant::now();
        let segment = loop {
            let mapped = std::fs::read_to_string(&maps)
                .unwrap_or_default()
                .lines()
                .filter_map(|l| l.split_whitespace().nth(5).map(str::to_string))
                .find(|p| p.starts_with("/dev/shm/iox2_") && p.ends_with(".dynamic"));
            if let Some(p) = mapped {
                break p;
            }
            assert!(
                start.elapsed() < Duration::from_secs(30),
                "the plant mapped no service segment in 30 s"
            );
            std::thread::sleep(Duration::from_millis(20));
        };
        let _ = plant.kill();
        let _ = plant.wait();
        match std::fs::OpenOptions::new().write(true).open(&segment) {
            Ok(f) => Some((f, segment)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(e) => panic!("open the dead plant's segment {segment}: {e}"),
        }
    });
    let (half_made, segment) = half_made.expect("a dead plant's segment in 5 tries");
    half_made.set_len(0).expect("truncate");
    half_made
        .set_permissions(std::fs::Permissions::from_mode(0o200))
        .expect("chmod");
    drop(half_made);
    segment
}

/// Another user (`nobody`, 65534) to run the stack as, by `setpriv` (root only): a folder both
/// reach, 0755, with the binaries copied in (so the other user can run them wherever the
/// checkout lives) and `theirs`, a folder of the other user's for its runs. Removed when
/// dropped.
pub struct OtherUser {
    shared: tempfile::TempDir,
    /// The other user's folder, inside the shared one.
    pub theirs: PathBuf,
}

impl OtherUser {
    /// The other user's uid and gid.
    pub const ID: u32 = 65534;

    /// The shared folder, named `prefix...` in /tmp.
    pub fn new(prefix: &str) -> Self {
        use std::os::unix::fs::PermissionsExt;
        let shared = tempfile::Builder::new()
            .prefix(prefix)
            .tempdir_in("/tmp")
            .expect("tempdir");
        std::fs::set_permissions(shared.path(), std::fs::Permissions::from_mode(0o755))
            .expect("chmod");
        let bins = shared.path().join("bin");
        std::fs::create_dir(&bins).expect("mkdir");
        for exe in ["supervisor", "plant-proc", "controller-proc"] {
            std::fs::copy(bin(exe), bins.join(exe)).expect("copy binary");
        }
        let theirs = shared.path().join("theirs");
        std::fs::create_dir(&theirs).expect("mkdir");
        std::os::unix::fs::chown(&theirs, Some(Self::ID), Some(Self::ID)).expect("chown");
        Self { shared, theirs }
    }

    /// The folder both users reach.
    pub fn shared(&self) -> &Path {
        self.shared.path()
    }

    /// `supervisor ARGS` as the other user, in its folder, without this process's
    /// `XDG_RUNTIME_DIR` (the other user has its own files).
    pub fn supervisor(&self, args: &[&str]) -> Command {
        let mut c = Command::new("setpriv");
        c.args([
            &format!("--reuid={}", Self::ID),
            &format!("--regid={}", Self::ID),
            "--clear-groups",
            "--",
        ])
        .arg(self.shared.path().join("bin").join("supervisor"))
        .args(args)
        .env_remove("XDG_RUNTIME_DIR")
        .current_dir(&self.theirs);
        c
    }
}

/// The project's Python venv `target/py-venv`: the monitor (python/, editable) with its pinned
/// iceoryx2 bindings and the `test` extra (the MCAP readers), made or repaired here when it is
/// missing or stale, so a fresh clone's `cargo test` works. Without the package registry the
/// tests that need it fail, saying so; they never skip.
pub mod py_venv {
    use std::os::unix::io::AsRawFd;
    use std::path::{Path, PathBuf};
    use std::process::Command;
    use std::sync::Mutex;

    /// The bindings the monitor needs: the services' shared-memory layout is iceoryx2's,
    /// versioned (python/pyproject.toml pins the same).
    pub const ICEORYX2_PIN: &str = "iceoryx2==0.10.0";

    /// pip's arguments that install the venv, run in the workspace: the one install command,
    /// which `.ci/run` runs too (its dependencies pin iceoryx2; `[test]` adds the readers).
    pub const PIP_INSTALL: [&str; 3] = ["install", "-e", "python/[test]"];

    /// The workspace's root.
    pub fn workspace() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .parent()
            .expect("workspace root")
            .to_path_buf()
    }

    /// The Python package's folder.
    pub fn python_dir() -> PathBuf {
        workspace().join("python")
    }

    /// The venv's folder.
    pub fn venv_dir() -> PathBuf {
        workspace().join("target").join("py-venv")
    }

    /// The interpreter that makes the venv and checks the layout (`NAFC_PYTHON` overrides).
    pub fn system_python() -> String {
        std::env::var("NAFC_PYTHON").unwrap_or_else(|_| "python3".to_string())
    }

    static VENV: Mutex<()> = Mutex::new(());

    /// The venv's interpreter (which may not exist yet: see [`ensure_venv`]).
    pub fn venv_python() -> PathBuf {
        venv_dir().join("bin").join("python")
    }

    /// Whether the venv lacks the pinned bindings, the test extra's readers or this
    /// checkout's package (editable).
    fn venv_problem() -> Option<String> {
        let py = venv_python();
        if !py.is_file() {
            return Some(format!("{} is missing", py.display()));
        }
        if !venv_dir().join("bin").join("nafc-monitor").is_file() {
            return Some("the nafc-monitor entry point is missing".to_string());
        }
        let code = "import importlib.metadata as m, os, iceoryx2, zstandard, nafc_monitor\n\
                    import mcap.reader, mcap_ros2.decoder\n\
                    print(m.version('iceoryx2'))\n\
                    print(os.path.realpath(os.path.dirname(nafc_monitor.__file__)))";
        let out = match Command::new(&py)
            .args(["-c", code])
            .env("PYTHONDONTWRITEBYTECODE", "1")
            .output()
        {
            Ok(o) => o,
            Err(e) => return Some(format!("cannot run {}: {e}", py.display())),
        };
        if !out.status.success() {
            return Some(format!(
                "imports fail: {}",
                String::from_utf8_lossy(&out.stderr).trim()
            ));
        }
        let text = String::from_utf8_lossy(&out.stdout).to_string();
        let mut lines = text.lines();
        let version = lines.next().unwrap_or("");
        let pkg = lines.next().unwrap_or("");
        let want_pkg = python_dir()
            .join("nafc_monitor")
            .canonicalize()
            .expect("python/nafc_monitor");
        if Some(version) != ICEORYX2_PIN.split("==").nth(1) {
            return Some(format!(
                "iceoryx2 {version} installed, {ICEORYX2_PIN} wanted"
            ));
        }
        if Path::new(pkg) != want_pkg {
            return Some(format!(
                "nafc_monitor comes from {pkg}, not {}",
                want_pkg.display()
            ));
        }
        None
    }

    fn run_step(what: &str, cmd: &mut Command) {
        let out = cmd
            .current_dir(workspace())
            .output()
            .unwrap_or_else(|e| panic!("{what}: cannot start: {e}"));
        if !out.status.success() {
            let err = String::from_utf8_lossy(&out.stderr);
            let tail: Vec<&str> = err.lines().rev().take(15).collect();
            panic!(
                "{what} failed ({}). The Python tests need the package registry (PyPI) for \
                 {ICEORYX2_PIN}, mcap, mcap-ros2-support and setuptools, or wheels in \
                 PIP_FIND_LINKS; they do not skip.\n\
                 output:\n{}\n{}",
                out.status,
                String::from_utf8_lossy(&out.stdout)
                    .lines()
                    .rev()
                    .take(5)
                    .collect::<Vec<_>>()
                    .into_iter()
                    .rev()
                    .collect::<Vec<_>>()
                    .join("\n"),
                tail.into_iter().rev().collect::<Vec<_>>().join("\n")
            );
        }
    }

    /// The venv's python, after making or repairing `target/py-venv` if needed. Serialised
    /// within a test binary by a mutex and across processes by an flock on
    /// `target/py-venv.lock`.
    pub fn ensure_venv() -> PathBuf {
        let _g = VENV.lock().unwrap_or_else(|p| p.into_inner());
        let target = workspace().join("target");
        std::fs::create_dir_all(&target).expect("target dir");
        let lock = std::fs::File::create(target.join("py-venv.lock")).expect("venv lock file");
        // SAFETY: flock on a descriptor we own; released when `lock` is dropped.
        assert_eq!(
            unsafe { libc::flock(lock.as_raw_fd(), libc::LOCK_EX) },
            0,
            "flock"
        );
        if let Some(why) = venv_problem() {
            eprintln!("making {}: {why}", venv_dir().display());
            let _ = std::fs::remove_dir_all(venv_dir());
            run_step(
                &format!("{} -m venv target/py-venv", system_python()),
                Command::new(system_python()).args(["-m", "venv", "target/py-venv"]),
            );
            run_step(
                &format!("target/py-venv/bin/pip {}", PIP_INSTALL.join(" ")),
                Command::new(venv_dir().join("bin").join("pip")).args(PIP_INSTALL),
            );
            if let Some(why) = venv_problem() {
                panic!(
                    "{} is still not usable after installing: {why}",
                    venv_dir().display()
                );
            }
        }
        drop(lock);
        venv_python()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A test leaves nothing in the temporary directory: its scratch directory goes with
    /// everything a run wrote into it, and two tests of one name never share one.
    #[test]
    fn scratch_dir_is_fresh_and_removed_after_the_test() {
        let dir = scratch_dir("scratch_probe");
        let other = scratch_dir("scratch_probe");
        assert_ne!(dir.to_path_buf(), other.to_path_buf());
        assert_eq!(std::fs::read_dir(&*dir).expect("exists").count(), 0);
        let run = dir.join("run");
        std::fs::create_dir_all(&run).expect("create");
        std::fs::write(run.join("summary.json"), "{}").expect("write");
        let path = dir.to_path_buf();
        drop(dir);
        assert!(!path.exists(), "{} is left behind", path.display());
    }
}
