//! Two "hosts" on one machine: separate iceoryx2 domains, joined by real Zenoh sessions on
//! explicit `tcp/127.0.0.1` endpoints with multicast scouting off, and in one test also
//! separate network namespaces joined by a veth pair (netem on it where the kernel has it).
//! Every test starts the real supervisor, plant-proc and controller-proc executables.

use serde_json::Value;
use stack_tests::{
    assert_exit, bin, iceoryx2_resources, ipc_lock, scratch_dir, session_of, summary, supervisor,
    trace,
};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

/// A free TCP port on loopback (bound, then released for Zenoh to take).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// Zenoh configs of host A (listening) and host B (connecting) on one loopback port.
fn zenoh_configs(dir: &Path) -> (PathBuf, PathBuf) {
    zenoh_configs_on(dir, "127.0.0.1")
}

/// Zenoh configs of host A (listening on `address`) and host B (connecting to it), on a port
/// free on loopback.
fn zenoh_configs_on(dir: &Path, address: &str) -> (PathBuf, PathBuf) {
    let port = free_port();
    let a = dir.join("hosta.json5");
    let b = dir.join("hostb.json5");
    let scouting = "scouting: { multicast: { enabled: false } }";
    std::fs::write(
        &a,
        format!(
            "{{ mode: \"peer\", listen: {{ endpoints: [\"tcp/{address}:{port}\"] }}, {scouting} }}"
        ),
    )
    .expect("write A");
    std::fs::write(
        &b,
        format!("{{ mode: \"peer\", connect: {{ endpoints: [\"tcp/{address}:{port}\"] }}, {scouting} }}"),
    )
    .expect("write B");
    write_secret(&link_secret_of(&a));
    (a, b)
}

/// The link secret beside a host's Zenoh config: both hosts of a test hold the same one.
fn link_secret_of(config: &Path) -> PathBuf {
    config.with_file_name("link.secret")
}

/// A fresh 0600 secret of 48 random bytes (as base64 would give 36), from /dev/urandom.
fn write_secret(path: &Path) {
    use std::io::Read;
    use std::os::unix::fs::OpenOptionsExt;
    let mut key = [0u8; 48];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut key))
        .expect("urandom");
    let text: String = key.iter().map(|b| format!("{b:02x}")).collect();
    std::fs::OpenOptions::new()
        .create(true)
        .truncate(true)
        .write(true)
        .mode(0o600)
        .open(path)
        .and_then(|mut f| std::io::Write::write_all(&mut f, text.as_bytes()))
        .expect("write the secret");
}

/// A test domain: fixed names, so that iceoryx2's one management segment per domain (16
/// bytes, kept for the machine's lifetime as its default domain's is) is made once, not once
/// per test run.
fn domain(tag: &str) -> String {
    format!("nafc-test-{tag}")
}

/// Starts `supervisor run ARGS --out OUT` (host A) and returns it with its session id.
fn start_host_a(args: &[String], out: &Path) -> (std::process::Child, String) {
    start_host_a_by(Command::new(bin("supervisor")), args, out)
}

/// [`start_host_a`] through `supervisor`, a command that runs the supervisor (in a network
/// namespace, say).
fn start_host_a_by(
    mut supervisor: Command,
    args: &[String],
    out: &Path,
) -> (std::process::Child, String) {
    let mut run = supervisor
        .args(args)
        .arg("--out")
        .arg(out)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("start session");
    let session = session_of(&mut run);
    (run, session)
}

/// `supervisor run --mode MODE --duration-s S EXTRA...` as owned arguments.
fn run_args(mode: &str, duration_s: &str, extra: &[&str]) -> Vec<String> {
    ["run", "--mode", mode, "--duration-s", duration_s]
        .iter()
        .chain(extra)
        .map(|s| s.to_string())
        .collect()
}

/// `args` run as host A: in `domain`, with `--link=zenoh=CONFIG` when a config is given.
fn on_host_a(mut args: Vec<String>, domain: &str, link: Option<&Path>) -> Vec<String> {
    args.extend(["--domain".to_string(), domain.to_string()]);
    if let Some(c) = link {
        args.push(format!("--link=zenoh={}", c.display()));
        args.push(format!("--link-secret={}", link_secret_of(c).display()));
    }
    args
}

/// `supervisor watch SESSION` on host B (`domain`, Zenoh config `link`) for `seconds`.
fn watch_args(session: &str, domain: &str, link: &Path, seconds: &str) -> Vec<String> {
    let secret = format!("--link-secret={}", link_secret_of(link).display());
    let link = format!("--link=zenoh={}", link.display());
    [
        "watch",
        session,
        "--domain",
        domain,
        &link,
        &secret,
        "--seconds",
        seconds,
        "--json",
    ]
    .map(String::from)
    .to_vec()
}

/// `supervisor join SESSION --joint 2` on host B (`domain`, Zenoh config `link`), its
/// controller's files in `out`.
fn join_args(session: &str, domain: &str, link: &Path, out: &Path) -> Vec<String> {
    let secret = format!("--link-secret={}", link_secret_of(link).display());
    let link = format!("--link=zenoh={}", link.display());
    let out = out.display().to_string();
    [
        "join", session, "--joint", "2", "--domain", domain, "--json", &link, &secret, "--out",
        &out,
    ]
    .map(String::from)
    .to_vec()
}

/// `args` run on this host alone into `dir/local`, which it returns: the reference a remote
/// joint's run must equal.
fn local_run(dir: &Path, mut args: Vec<String>) -> PathBuf {
    let out = dir.join("local");
    args.extend(["--out".into(), out.display().to_string()]);
    assert_exit(
        &supervisor(&args.iter().map(String::as_str).collect::<Vec<_>>()),
        0,
    );
    out
}

/// The two runs' traces are the same, row for row and bit for bit.
fn assert_same_trace(local: &Path, remote: &Path) {
    let (h1, rows1) = trace(local);
    let (h2, rows2) = trace(remote);
    assert_eq!(h1, h2);
    assert_eq!(rows1.len(), rows2.len());
    for (k, (r1, r2)) in rows1.iter().zip(&rows2).enumerate() {
        assert_eq!(r1, r2, "row {k} differs");
    }
}

/// Waits for host A's session to end successfully and reads its summary.
fn ended(mut run: std::process::Child, run_dir: &Path) -> Value {
    let status = run.wait().expect("session");
    assert!(status.success(), "{status}");
    summary(run_dir)
}

fn json(stdout: &[u8]) -> Value {
    serde_json::from_slice(stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(stdout)))
}

fn u(v: &Value, key: &str) -> u64 {
    v[key]
        .as_u64()
        .unwrap_or_else(|| panic!("{key} missing in {v}"))
}

#[test]
fn domains_share_nothing_and_a_local_watch_sees_every_sample() {
    let _ipc = ipc_lock();
    let before = iceoryx2_resources();
    let dir = scratch_dir("domains");
    let run_dir = dir.join("run");
    let hosta = domain("a");
    let hostb = domain("b");
    let (run, session) = start_host_a(
        &on_host_a(run_args("realtime", "3", &[]), &hosta, None),
        &run_dir,
    );
    // The session is listed in its own domain only.
    let listed = |d: Option<&str>| {
        let mut args = vec!["sessions"];
        if let Some(d) = d {
            args.extend(["--domain", d]);
        }
        let out = supervisor(&args);
        assert_exit(&out, 0);
        String::from_utf8_lossy(&out.stdout).contains(&session)
    };
    let mut seen = false;
    for _ in 0..200 {
        seen = listed(Some(&hosta));
        if seen {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(seen, "session {session} not listed in domain {hosta}");
    assert!(!listed(Some(&hostb)), "domain {hostb} lists {session}");
    assert!(!listed(None), "the default domain lists {session}");
    // A watcher in another domain never finds it; one in its domain sees every sample.
    let wrong = supervisor(&[
        "watch",
        &session,
        "--domain",
        &hostb,
        "--timeout-s",
        "1",
        "--json",
    ]);
    assert_exit(&wrong, 1);
    let out = supervisor(&[
        "watch",
        &session,
        "--domain",
        &hosta,
        "--seconds",
        "1",
        "--json",
    ]);
    assert_exit(&out, 0);
    let w = json(&out.stdout);
    assert_eq!(w["source"], "iceoryx2");
    assert_eq!(w["session_state"], "running");
    assert!(u(&w, "samples_received") >= 500, "{w}");
    assert_eq!(u(&w, "samples_lost"), 0, "{w}");
    let cycles = w["cycles"].as_array().expect("cycles");
    let span = cycles[1].as_u64().unwrap() - cycles[0].as_u64().unwrap() + 1;
    assert_eq!(span, u(&w, "samples_received"), "{w}");
    assert!(u(&w, "commands_received") >= 3 * 500, "{w}");
    let s = ended(run, &run_dir);
    assert_eq!(s["domain"], hosta.as_str());
    // Nothing of either domain is left behind.
    assert!(iceoryx2_resources().is_subset(&before), "leftovers");
}

#[test]
fn a_watcher_on_another_host_follows_the_session_over_zenoh() {
    let _ipc = ipc_lock();
    let before = iceoryx2_resources();
    let dir = scratch_dir("link_watch");
    let (a, b) = zenoh_configs(&dir);
    let run_dir = dir.join("run");
    let hosta = domain("la");
    let hostb = domain("lb");
    let (run, session) = start_host_a(
        &on_host_a(run_args("realtime", "4", &[]), &hosta, Some(&a)),
        &run_dir,
    );
    let watch = watch_args(&session, &hostb, &b, "2");
    let out = supervisor(&watch.iter().map(String::as_str).collect::<Vec<_>>());
    assert_exit(&out, 0);
    let w = json(&out.stdout);
    assert_eq!(w["source"], "zenoh");
    let received = u(&w, "samples_received");
    assert!(received >= 1000, "{w}");
    // Loss is a buffer property, not a speed: the link's reader buffers 50 ms and Zenoh is
    // reliable, so on loopback nothing but a stall of 50 ms loses a frame.
    assert!(u(&w, "samples_lost") * 1000 <= received, "{w}");
    let cycles = w["cycles"].as_array().expect("cycles");
    let span = cycles[1].as_u64().unwrap() - cycles[0].as_u64().unwrap() + 1;
    assert_eq!(span, received + u(&w, "samples_lost"), "{w}");
    // Host B's domain does not list the session.
    let listed = supervisor(&["sessions", "--domain", &hostb]);
    assert_exit(&listed, 0);
    assert!(!String::from_utf8_lossy(&listed.stdout).contains(&session));
    let s = ended(run, &run_dir);
    let link = &s["link"];
    assert_eq!(link["kind"], "zenoh");
    assert_eq!(
        u(link, "state_frames"),
        4001,
        "every sample and the final one: {link}"
    );
    assert_eq!(u(link, "samples_lost"), 0, "{link}");
    assert!(iceoryx2_resources().is_subset(&before), "leftovers");
}

#[test]
fn a_remote_joint_in_lockstep_gives_the_local_run_bit_for_bit() {
    let _ipc = ipc_lock();
    let before = iceoryx2_resources();
    let dir = scratch_dir("remote_joint");
    let (a, b) = zenoh_configs(&dir);
    let remote_dir = dir.join("remote");
    let join_dir = dir.join("join");
    let args = || run_args("lockstep", "0.5", &["--rate-hz", "1000"]);
    let local_dir = local_run(&dir, args());
    let hosta = domain("ra");
    let hostb = domain("rb");
    let mut remote_args = args();
    remote_args.extend(["--remote-joint".into(), "2".into()]);
    let (run, session) = start_host_a(&on_host_a(remote_args, &hosta, Some(&a)), &remote_dir);
    let joined = Command::new(bin("supervisor"))
        .args(join_args(&session, &hostb, &b, &join_dir))
        .output()
        .expect("join");
    assert_exit(&joined, 0);
    let j = json(&joined.stdout);
    assert_eq!(j["session_state"], "ended", "{j}");
    assert_eq!(u(&j, "samples_received"), 501, "{j}");
    assert_eq!(u(&j, "samples_lost"), 0, "{j}");
    let s = ended(run, &remote_dir);
    assert_eq!(s["remote_joints"], serde_json::json!([2]));
    assert_eq!(s["grants"]["controllers"].as_array().map(Vec::len), Some(2));
    assert!(u(&s["link"], "remote_accepted") >= 500, "{}", s["link"]);
    // The controller on host B is the same code on the same samples: the same trace.
    assert_same_trace(&local_dir, &remote_dir);
    assert!(iceoryx2_resources().is_subset(&before), "leftovers");
}

#[test]
fn bad_watch_and_join_input_exits_2_before_anything_starts() {
    // `supervisor run`'s link keys are among docs/bad-input.md's cases (shutdown.rs).
    let dir = scratch_dir("link_bad_input");
    let out_dir = dir.join("never");
    let out_arg = out_dir.display().to_string();
    let cases: [(&[&str], &str); 10] = [
        (
            &["join", "0123456789ab", "--joint", "2", "--link", "none"],
            "--link = none",
        ),
        (
            &["join", "0123456789ab", "--joint", "5", "--link", "zenoh"],
            "--joint = 5",
        ),
        (
            &[
                "join",
                "0123456789ab",
                "--joint",
                "2",
                "--link=zenoh=/nonexistent/b.json5",
            ],
            "/nonexistent/b.json5",
        ),
        (&["watch", "0123456789ab", "--domain", "a b"], "--domain"),
        (&["watch", "0123456789ab", "--seconds", "0"], "--seconds = 0"),
        // A wildcard as the session would subscribe to every session's streams.
        (
            &["watch", "**", "--link", "zenoh"],
            "invalid SESSION = \"**\": must be a session id, 12 hex digits",
        ),
        (
            &["join", "a/*", "--joint", "2", "--link", "zenoh"],
            "invalid SESSION = \"a/*\": must be a session id",
        ),
        (
            &[
                "join",
                "0123456789ab",
                "--joint",
                "2",
                "--link",
                "zenoh",
                "--link-secret",
                "/etc/passwd",
            ],
            "refusing link secret (link.secret_file) /etc/passwd: other users may read or change it (mode 644)",
        ),
        // A wait beyond a day is refused, not a panic converting it to a Duration.
        (
            &["watch", "0123456789ab", "--timeout-s", "1e300"],
            "--timeout-s = 1e300: must be greater than 0 and at most 86400 s",
        ),
        (
            &[
                "join",
                "0123456789ab",
                "--joint",
                "2",
                "--link",
                "zenoh",
                "--timeout-s",
                "1e300",
            ],
            "--timeout-s = 1e300: must be greater than 0 and at most 86400 s",
        ),
    ];
    for (args, needle) in cases {
        let mut all = args.to_vec();
        if args[0] == "join" {
            all.extend(["--out", &out_arg]);
        }
        let out = supervisor(&all);
        assert_exit(&out, 2);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.lines().next().unwrap_or("").contains(needle),
            "{args:?}: {err}"
        );
        assert!(!out_dir.exists(), "{args:?} created the run directory");
    }
}

#[test]
fn a_remote_controller_killed_on_host_b_is_restarted_there_and_resumes() {
    let _ipc = ipc_lock();
    let before = iceoryx2_resources();
    let dir = scratch_dir("remote_restart");
    let (a, b) = zenoh_configs(&dir);
    let run_dir = dir.join("run");
    let join_dir = dir.join("join");
    let hosta = domain("ka");
    let hostb = domain("kb");
    let (run, session) = start_host_a(
        &on_host_a(
            run_args("lockstep", "3", &["--remote-joint", "2"]),
            &hosta,
            Some(&a),
        ),
        &run_dir,
    );
    let join = Command::new(bin("supervisor"))
        .args(join_args(&session, &hostb, &b, &join_dir))
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("join");
    // Once the joined controller has run a while, SIGKILL it.
    let started = std::time::Instant::now();
    let victim = loop {
        let pids = stack_tests::child_pids(join.id());
        if let Some(&pid) = pids.first() {
            break pid;
        }
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "no controller under join"
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    std::thread::sleep(Duration::from_millis(800));
    // SAFETY: kill on a pid of the test's own grandchild.
    unsafe { libc::kill(victim as libc::pid_t, libc::SIGKILL) };
    let out = join.wait_with_output().expect("join ends");
    assert_exit(&out, 0);
    let j = json(&out.stdout);
    assert_eq!(j["session_state"], "ended", "{j}");
    assert_eq!(u(&j, "restarts"), 1, "{j}");
    let s = ended(run, &run_dir);
    assert_eq!(s["cycles_run"], 3000);
    // The replacement resumed from the plant's record, which crossed the link.
    assert!(u(&s["link"], "resume_frames") >= 1, "{}", s["link"]);
    // It took the joint over only once the killed one had fallen silent, and the summary
    // names both.
    let takeovers = s["link"]["takeovers"].as_array().expect("takeovers");
    assert_eq!(takeovers.len(), 1, "{}", s["link"]);
    assert_eq!(takeovers[0]["joint"], 2);
    assert_eq!(takeovers[0]["old_pid"], victim);
    assert!(u(&takeovers[0], "silent_ms") >= 50, "{}", takeovers[0]);
    let resumed = std::fs::read_dir(&join_dir)
        .expect("join dir")
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().ends_with(".json"))
        .filter_map(|e| std::fs::read_to_string(e.path()).ok())
        .filter_map(|t| serde_json::from_str::<Value>(&t).ok())
        .any(|r| r["resumed_joints"] == serde_json::json!([2]));
    assert!(
        resumed,
        "no controller result on host B says it resumed joint 2"
    );
    assert!(iceoryx2_resources().is_subset(&before), "leftovers");
}

/// Two network namespaces joined by a veth pair, each created, configured and removed by
/// this test: the end of one namespace's network stack is not the other's.
struct Namespaces {
    names: [String; 2],
    /// Each namespace's end of the veth pair.
    devices: [String; 2],
}

/// Host A's address on the veth pair (B's is 10.213.0.2).
const HOST_A_ADDRESS: &str = "10.213.0.1";

/// Runs `ip ARGS`; its error output when it fails.
fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("cannot run ip: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

impl Namespaces {
    /// Both namespaces with the veth pair up at 10.213.0.1 (A) and 10.213.0.2 (B), or why
    /// they cannot be made here.
    fn new() -> Result<Self, String> {
        // SAFETY: a plain query of the process's effective uid.
        if unsafe { libc::geteuid() } != 0 {
            return Err("not root: network namespaces need CAP_SYS_ADMIN".into());
        }
        let tag = std::process::id() % 100_000;
        let ns = Self {
            names: [format!("nafcA{tag}"), format!("nafcB{tag}")],
            devices: [format!("nva{tag}"), format!("nvb{tag}")],
        };
        let [a, b] = &ns.names;
        let [va, vb] = &ns.devices;
        let address_a = format!("{HOST_A_ADDRESS}/24");
        let steps: [&[&str]; 9] = [
            &["netns", "add", a],
            &["netns", "add", b],
            &[
                "link", "add", va, "netns", a, "type", "veth", "peer", "name", vb, "netns", b,
            ],
            &["-n", a, "addr", "add", &address_a, "dev", va],
            &["-n", b, "addr", "add", "10.213.0.2/24", "dev", vb],
            &["-n", a, "link", "set", va, "up"],
            &["-n", b, "link", "set", vb, "up"],
            &["-n", a, "link", "set", "lo", "up"],
            &["-n", b, "link", "set", "lo", "up"],
        ];
        for step in steps {
            ip(step)?;
        }
        Ok(ns)
    }

    /// Adds netem's delay and loss on both ends, or says why not.
    fn impair(&self, netem: &[&str]) -> Result<(), String> {
        for (ns, dev) in self.names.iter().zip(&self.devices) {
            let mut args = vec![
                "netns", "exec", ns, "tc", "qdisc", "add", "dev", dev, "root", "netem",
            ];
            args.extend_from_slice(netem);
            ip(&args)?;
        }
        Ok(())
    }

    /// A command run inside namespace `i` (0: A, 1: B).
    fn command(&self, i: usize, program: &Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.names[i]]).arg(program);
        c
    }
}

impl Drop for Namespaces {
    fn drop(&mut self) {
        // Deleting a namespace deletes its end of the veth pair, and with it the other.
        for n in &self.names {
            let _ = Command::new("ip").args(["netns", "del", n]).status();
        }
    }
}

/// Host A and host B in their own network namespaces, Zenoh over the veth pair between them:
/// a watcher on B follows a 1 kHz session on A, and joint 2's controller on B controls A's
/// plant at 100 Hz. Where netem exists, both ends first get 1 ms +/- 0.3 ms of delay and
/// 0.5 % loss, and the test reports what the NAFC did; where it does not (this project's
/// machine: CONFIG_NET_SCH_NETEM is not set), it says so and runs the unimpaired link. Without
/// root it says why and runs nothing.
#[test]
fn two_hosts_in_network_namespaces_over_a_veth_link() {
    let ns = match Namespaces::new() {
        Ok(ns) => ns,
        Err(why) => {
            eprintln!("skipped: {why}");
            return;
        }
    };
    let _ipc = ipc_lock();
    let impaired = match ns.impair(&["delay", "1ms", "0.3ms", "loss", "0.5%"]) {
        Ok(()) => true,
        Err(why) => {
            eprintln!("netem not run ({why}): the link between the namespaces is unimpaired");
            false
        }
    };
    let dir = scratch_dir("netns_link");
    let (a, b) = zenoh_configs_on(&dir, HOST_A_ADDRESS);
    let sv = bin("supervisor");
    let (hosta, hostb) = (domain("na"), domain("nb"));

    // A watcher on B.
    let run_dir = dir.join("watched");
    let (run, session) = start_host_a_by(
        ns.command(0, &sv),
        &on_host_a(run_args("realtime", "4", &[]), &hosta, Some(&a)),
        &run_dir,
    );
    let out = ns
        .command(1, &sv)
        .args(watch_args(&session, &hostb, &b, "2"))
        .output()
        .expect("watch");
    assert_exit(&out, 0);
    let w = json(&out.stdout);
    let received = u(&w, "samples_received");
    assert!(received >= 1000, "{w}");
    ended(run, &run_dir);
    if impaired {
        eprintln!("watcher behind netem: {w}");
    } else {
        assert!(u(&w, "samples_lost") * 1000 <= received, "{w}");
    }

    // Joint 2's controller on B, at 100 Hz: a 10 ms period leaves room for the delay.
    let run_dir = dir.join("remote");
    let (run, session) = start_host_a_by(
        ns.command(0, &sv),
        &on_host_a(
            run_args(
                "realtime",
                "3",
                &["--rate-hz", "100", "--remote-joint", "2"],
            ),
            &hosta,
            Some(&a),
        ),
        &run_dir,
    );
    let join = ns
        .command(1, &sv)
        .args(join_args(&session, &hostb, &b, &dir.join("join")))
        .output()
        .expect("join");
    assert_exit(&join, 0);
    let s = ended(run, &run_dir);
    assert_eq!(s["cycles_run"], 300);
    let misses = s["joints"][1]["deadline_misses"].as_u64().expect("misses");
    let trips = s["faults"]
        .as_array()
        .map(|f| f.iter().filter(|e| e["event"] == "watchdog").count())
        .unwrap_or(0);
    let e2 = s["joints"][1]["max_abs_error_rad"].as_f64().expect("e2");
    if impaired {
        eprintln!(
            "remote joint 2 at 100 Hz behind netem: {misses} of 300 deadlines missed, {trips} watchdog trips, max |e2| {e2:.3e} rad, round trip {}",
            s["latency_ns"]["round_trip"]
        );
    } else {
        assert!(misses <= 3, "{misses} of 300 missed");
        assert_eq!(trips, 0, "{}", s["faults"]);
    }
    // As the same joint local at 100 Hz (9.4e-2 rad): the move outruns a 100 Hz NAFC alike.
    assert!(e2 < 0.2, "max |e2| {e2}");
}

/// The G1 attack of issue 30, against a session with a secret. A third Zenoh peer that knows
/// the session id sends Rejoins for joint 2 with fresh pids, then -13.37 V for every sample
/// it sees, each both bare and under a made-up seal, and sends the legitimate controller's
/// own sealed frames again. Host A refuses every one before reading it: the lockstep run is
/// the local run bit for bit, the controller on host B keeps its joint to the end, and the
/// summary counts the forged and the replayed frames.
#[test]
fn a_stranger_on_the_link_cannot_take_over_an_authenticated_joint() {
    use shared_types::link::{self, FrameHeader, LinkKeys, Opener};
    use shared_types::messages::JointCommand;
    use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
    use std::sync::Arc;
    use zenoh::Wait;
    let _ipc = ipc_lock();
    let before = iceoryx2_resources();
    let dir = scratch_dir("link_attack");
    let (a, b) = zenoh_configs(&dir);
    let args = || run_args("lockstep", "0.5", &["--rate-hz", "1000"]);
    let local_dir = local_run(&dir, args());
    let (hosta, hostb) = (domain("xa"), domain("xb"));
    let remote_dir = dir.join("remote");
    let mut remote_args = args();
    remote_args.extend(["--remote-joint".into(), "2".into()]);
    let (run, session) = start_host_a(&on_host_a(remote_args, &hosta, Some(&a)), &remote_dir);

    let stop = Arc::new(AtomicBool::new(false));
    let sent = Arc::new(AtomicU64::new(0));
    let (ready_tx, ready) = std::sync::mpsc::channel();
    let attacker = {
        let (stop, sent, session, b) = (
            Arc::clone(&stop),
            Arc::clone(&sent),
            session.clone(),
            b.clone(),
        );
        std::thread::spawn(move || {
            let cfg = zenoh::Config::from_file(&b).expect("B's config");
            let z = zenoh::open(cfg)
                .wait()
                .expect("the stranger's Zenoh session");
            let keys = LinkKeys::new(&session);
            let out = z
                .declare_publisher(keys.remote_command())
                .wait()
                .expect("publisher");
            let states = z
                .declare_subscriber(keys.state())
                .with(zenoh::handlers::FifoChannel::new(4096))
                .wait()
                .expect("subscribe to samples");
            let overheard = z
                .declare_subscriber(keys.remote_command())
                // Not its own frames, which it would send again for ever.
                .allowed_origin(zenoh::sample::Locality::Remote)
                .with(zenoh::handlers::FifoChannel::new(4096))
                .wait()
                .expect("subscribe to the controller's frames");
            // Host A answers the session-file query once its link is up: from then on the
            // stranger hears every sample (the plant starts only when joint 2 joins).
            while z
                .get(keys.session_file())
                .wait()
                .ok()
                .and_then(|replies| replies.recv_timeout(Duration::from_secs(1)).ok().flatten())
                .is_none()
            {}
            let _ = ready_tx.send(());
            let view = Opener::new(None, &session);
            let send = |frame: &[u8]| {
                let mut sealed = frame.to_vec();
                sealed.extend_from_slice(&[0x5a; link::SEAL_BYTES]);
                for f in [frame.to_vec(), sealed] {
                    if out.put(f).wait().is_ok() {
                        sent.fetch_add(1, Ordering::Relaxed);
                    }
                }
            };
            let mut pid = 4_000_000;
            while !stop.load(Ordering::Relaxed) {
                while let Ok(Some(frame)) = overheard.try_recv() {
                    let bytes = frame.payload().to_bytes();
                    if out.put(bytes.to_vec()).wait().is_ok() {
                        sent.fetch_add(1, Ordering::Relaxed);
                    }
                }
                let Ok(Some(frame)) = states.recv_timeout(Duration::from_millis(5)) else {
                    continue;
                };
                let bytes = frame.payload().to_bytes();
                let Some((_, s)) = view.verify(&bytes).and_then(link::decode_state) else {
                    continue;
                };
                pid += 1;
                let rejoin = JointCommand::rejoin(1, pid, s.cycle);
                send(&link::encode_command(&rejoin, &FrameHeader::default()));
                let mut v = JointCommand::ready(1, pid);
                v.kind = shared_types::messages::CommandKind::Voltage as u32;
                v.cycle = s.cycle;
                v.voltage_v = -13.37;
                send(&link::encode_command(&v, &FrameHeader::default()));
            }
        })
    };

    ready
        .recv_timeout(Duration::from_secs(60))
        .expect("the stranger reached host A's link");
    let joined = Command::new(bin("supervisor"))
        .args(join_args(&session, &hostb, &b, &dir.join("join")))
        .output()
        .expect("join");
    stop.store(true, Ordering::Relaxed);
    attacker.join().expect("the stranger's thread");
    assert_exit(&joined, 0);
    let j = json(&joined.stdout);
    assert_eq!(j["session_state"], "ended", "{j}");
    assert_eq!(u(&j, "restarts"), 0, "{j}");
    let s = ended(run, &remote_dir);
    let l = &s["link"];
    eprintln!(
        "the stranger sent {} frames; host A: {l}",
        sent.load(Ordering::Relaxed)
    );
    assert_eq!(l["authenticated"], true, "{l}");
    assert!(
        sent.load(Ordering::Relaxed) > 1000,
        "the stranger sent too little to tell"
    );
    assert!(u(l, "remote_forged") > 1000, "{l}");
    assert!(u(l, "remote_replayed") > 0, "{l}");
    // Any stranger's frame that reached the plant would change a row.
    assert_same_trace(&local_dir, &remote_dir);
    assert!(iceoryx2_resources().is_subset(&before), "leftovers");
}

#[test]
fn a_second_joining_host_cannot_take_a_bound_joint() {
    let _ipc = ipc_lock();
    let before = iceoryx2_resources();
    let dir = scratch_dir("second_join");
    let (a, b) = zenoh_configs(&dir);
    let args = || run_args("lockstep", "1", &["--rate-hz", "1000"]);
    let local_dir = local_run(&dir, args());
    let mut remote_args = args();
    remote_args.extend(["--remote-joint".into(), "2".into()]);
    let run_dir = dir.join("remote");
    let (run, session) = start_host_a(&on_host_a(remote_args, &domain("sa"), Some(&a)), &run_dir);
    let first = Command::new(bin("supervisor"))
        .args(join_args(&session, &domain("sb"), &b, &dir.join("join1")))
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("first join");
    // Once the first joined controller runs, a second host joins the same joint with the
    // same secret: it holds the key, but the joint is taken.
    let started = std::time::Instant::now();
    while stack_tests::child_pids(first.id()).is_empty() {
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "no controller under join"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(200));
    let second = Command::new(bin("supervisor"))
        .args(join_args(&session, &domain("sc"), &b, &dir.join("join2")))
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("second join");
    let first = first.wait_with_output().expect("first join ends");
    let _second = second.wait_with_output().expect("second join ends");
    assert_exit(&first, 0);
    let s = ended(run, &run_dir);
    let l = &s["link"];
    assert!(u(l, "refused_takeovers") >= 1, "{l}");
    assert_eq!(l["takeovers"], serde_json::json!([]), "{l}");
    // The first host's controller drove joint 2 throughout: the local run, bit for bit.
    assert_same_trace(&local_dir, &run_dir);
    assert!(iceoryx2_resources().is_subset(&before), "leftovers");
}

/// The sockets process `pid` holds, as (protocol, state, local address in /proc's hex)
/// from /proc/net: its TCP listeners and any UDP socket (Zenoh's scouting uses UDP).
fn sockets_of(pid: u32) -> Vec<(String, String, String)> {
    let inodes: std::collections::HashSet<String> = std::fs::read_dir(format!("/proc/{pid}/fd"))
        .expect("fds")
        .flatten()
        .filter_map(|e| std::fs::read_link(e.path()).ok())
        .filter_map(|l| {
            let l = l.to_string_lossy().to_string();
            l.strip_prefix("socket:[")
                .and_then(|r| r.strip_suffix(']'))
                .map(String::from)
        })
        .collect();
    let mut out = Vec::new();
    for proto in ["tcp", "tcp6", "udp", "udp6"] {
        let text = std::fs::read_to_string(format!("/proc/{pid}/net/{proto}")).unwrap_or_default();
        for line in text.lines().skip(1) {
            let f: Vec<&str> = line.split_whitespace().collect();
            if f.len() > 9 && inodes.contains(f[9]) {
                out.push((proto.to_string(), f[3].to_string(), f[1].to_string()));
            }
        }
    }
    out
}

#[test]
fn without_a_zenoh_config_the_link_stays_on_loopback_and_same_user_peers_find_it() {
    let _ipc = ipc_lock();
    let before = iceoryx2_resources();
    let dir = scratch_dir("loopback_link");
    let secret = dir.join("link.secret");
    write_secret(&secret);
    let secret_flag = format!("--link-secret={}", secret.display());
    let args = || run_args("lockstep", "1", &["--rate-hz", "1000"]);
    let local_dir = local_run(&dir, args());
    let mut remote_args = args();
    remote_args.extend(
        [
            "--remote-joint",
            "2",
            "--link",
            "zenoh",
            &secret_flag,
            "--domain",
        ]
        .map(String::from),
    );
    remote_args.push(domain("la"));
    let run_dir = dir.join("remote");
    let (run, session) = start_host_a(&remote_args, &run_dir);
    // Host A's listeners, before anyone joins: loopback only, and no UDP (no scouting).
    let started = std::time::Instant::now();
    let sockets = loop {
        let s = sockets_of(run.id());
        if s.iter().any(|(_, state, _)| state == "0A") {
            break s;
        }
        assert!(
            started.elapsed() < Duration::from_secs(30),
            "host A never listened: {s:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    for (proto, state, local) in &sockets {
        assert!(
            !proto.starts_with("udp"),
            "a UDP socket {local} (scouting?) in {sockets:?}"
        );
        if state == "0A" {
            assert!(
                local.starts_with("0100007F:"),
                "listening beyond loopback: {proto} {local} in {sockets:?}"
            );
        }
    }
    let join_dir = dir.join("join").display().to_string();
    let join = supervisor(&[
        "join",
        &session,
        "--joint",
        "2",
        "--domain",
        &domain("lb"),
        "--json",
        "--link",
        "zenoh",
        &secret_flag,
        "--out",
        &join_dir,
    ]);
    assert_exit(&join, 0);
    let s = ended(run, &run_dir);
    let listening = s["link"]["listening"].as_array().expect("listening");
    assert_eq!(listening.len(), 1, "{}", s["link"]);
    assert!(
        listening[0]
            .as_str()
            .is_some_and(|l| l.starts_with("tcp/127.0.0.1:")),
        "{}",
        s["link"]
    );
    assert_same_trace(&local_dir, &run_dir);
    // A follower of a session nobody serves here is told where it looked.
    let lost = supervisor(&[
        "watch",
        "0123456789ab",
        "--link",
        "zenoh",
        "--timeout-s",
        "0.3",
        "--seconds",
        "1",
    ]);
    assert_exit(&lost, 1);
    let err = String::from_utf8_lossy(&lost.stderr);
    assert!(err.contains("loopback"), "{err}");
    assert!(iceoryx2_resources().is_subset(&before), "leftovers");
}

/// Issue 35: with a link, an external reference may come from the network. A Zenoh peer
/// (this test's process, on "host B") reads the samples and sends a sealed reference point
/// 20 cycles ahead of each, plus one frame under a made-up seal and one sealed frame sent
/// twice. Host A's link passes the points to the plant, which applies them: the joints
/// follow the move, the forged and the replayed frames are refused and counted, and the
/// run replays bit for bit from its references.csv.
#[test]
fn a_reference_from_across_the_link_drives_the_arm_and_replays() {
    use shared_types::link::{self, FrameHeader, LinkKeys, LinkSecret, Opener, Sealer};
    use shared_types::messages::ReferencePoint;
    use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
    use std::sync::Arc;
    use zenoh::Wait;
    let _ipc = ipc_lock();
    let before = iceoryx2_resources();
    let dir = scratch_dir("link_reference");
    let (a, b) = zenoh_configs(&dir);
    let run_dir = dir.join("run");
    let args = run_args(
        "realtime",
        "4",
        &["--rate-hz", "1000", "--reference-service"],
    );
    let (run, session) = start_host_a(&on_host_a(args, &domain("ra"), Some(&a)), &run_dir);
    let stop = Arc::new(AtomicBool::new(false));
    let sent = Arc::new(AtomicU64::new(0));
    let publisher = {
        let (stop, sent, session, b) = (
            Arc::clone(&stop),
            Arc::clone(&sent),
            session.clone(),
            b.clone(),
        );
        let secret = LinkSecret::from_file(&link_secret_of(&a)).expect("the secret");
        std::thread::spawn(move || {
            let z = zenoh::open(zenoh::Config::from_file(&b).expect("B's config"))
                .wait()
                .expect("host B's Zenoh session");
            let keys = LinkKeys::new(&session);
            let out = z
                .declare_publisher(keys.reference())
                .wait()
                .expect("publisher");
            let states = z
                .declare_subscriber(keys.state())
                .with(zenoh::handlers::FifoChannel::new(4096))
                .wait()
                .expect("subscribe to samples");
            let view = Opener::new(Some(secret.clone()), &session);
            let mut sealer = Sealer::new(Some(secret), &session);
            // The first point's cycle, and the next point's.
            let mut first: Option<(u64, u64)> = None;
            let mut q0 = [0.0; shared_types::JOINTS];
            while !stop.load(Ordering::Relaxed) {
                let Ok(Some(frame)) = states.recv_timeout(Duration::from_millis(5)) else {
                    continue;
                };
                let bytes = frame.payload().to_bytes();
                let Some((_, s)) = view.verify(&bytes).and_then(link::decode_state) else {
                    continue;
                };
                let (start, mut k) = *first.get_or_insert_with(|| {
                    q0 = s.q_rad;
                    (s.cycle + 20, s.cycle + 20)
                });
                while k <= s.cycle + 20 {
                    // 0.2 rad and back in 4 s, from rest, on every joint.
                    let w = std::f64::consts::PI / 2.0;
                    let t = (k - start) as f64 / 1000.0;
                    let p = ReferencePoint {
                        from_cycle: k,
                        q_desired_rad: q0.map(|q| q + 0.1 * (1.0 - (w * t).cos())),
                        qd_desired_rad_s: [0.1 * w * (w * t).sin(); shared_types::JOINTS],
                        joints: shared_types::JOINTS as u32,
                        reserved: 0,
                    };
                    let frame = link::encode_reference(
                        &p,
                        &FrameHeader {
                            cycle: k,
                            ..FrameHeader::default()
                        },
                    );
                    let sealed = sealer.seal(&frame);
                    if k == start + 100 {
                        // A stranger's seal, and this frame again, after it.
                        let mut forged = frame.to_vec();
                        forged.extend_from_slice(&[0x5a; link::SEAL_BYTES]);
                        let _ = out.put(forged).wait();
                        let _ = out.put(sealed.clone()).wait();
                    }
                    if out.put(sealed).wait().is_ok() {
                        sent.fetch_add(1, Ordering::Relaxed);
                    }
                    k += 1;
                }
                first = Some((start, k));
            }
        })
    };
    let s = ended(run, &run_dir);
    stop.store(true, Ordering::Relaxed);
    publisher.join().expect("host B's publisher");
    let r = &s["reference"];
    let l = &s["link"];
    let applied = u(r, "applied");
    assert!(applied > 2000, "{r}\n{l}");
    assert!(u(l, "references_forwarded") >= applied, "{l}");
    println!(
        "sent {} points; reference {r}",
        sent.load(Ordering::Relaxed)
    );
    assert_eq!(
        u(l, "references_refused"),
        2,
        "the forged and the replayed frame: {l}"
    );
    assert_eq!(
        u(r, "refused_past") + u(r, "refused_out_of_order"),
        0,
        "{r}"
    );
    // The joints follow the move from a tenth of a second after it starts.
    let points = shared_types::reference::read_references(&run_dir.join("references.csv"))
        .expect("references.csv");
    let first = points[0].from_cycle as usize;
    let (header, rows) = trace(&run_dir);
    let moved = header
        .iter()
        .position(|h| h == "q1_desired_rad")
        .expect("q_d");
    let span = rows
        .iter()
        .map(|r| r[moved].parse::<f64>().expect("q_d"))
        .fold((f64::MAX, f64::MIN), |(lo, hi), q| (lo.min(q), hi.max(q)));
    assert!(span.1 - span.0 > 0.15, "q_d of joint 1 spans {span:?}");
    for j in 1..=shared_types::JOINTS {
        let e = header
            .iter()
            .position(|h| *h == format!("e{j}_rad"))
            .expect("e");
        let worst = rows[first + 100..]
            .iter()
            .map(|r| r[e].parse::<f64>().expect("e").abs())
            .fold(0.0, f64::max);
        assert!(worst < 5e-3, "joint {j} off the reference by {worst} rad");
    }
    let replayed = dir.join("replayed");
    let out = supervisor(&[
        "replay",
        &run_dir.display().to_string(),
        "--out",
        &replayed.display().to_string(),
    ]);
    assert_exit(&out, 0);
    let report: Value =
        serde_json::from_slice(&std::fs::read(replayed.join("replay.json")).expect("replay.json"))
            .expect("json");
    assert_eq!(report["identical"], true, "{report}");
    stack_tests::assert_nothing_left(&before);
}
