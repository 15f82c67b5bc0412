//! Fault injection through real processes: disturbances, sensor noise, payload, a stalled and
//! a killed controller, and the plant's defences.

use serde_json::Value;
use shared_types::messages::{CommandKind, JointCommand};
use shared_types::services::{self, Role, ServiceNames};
use shared_types::SessionConfig;
use stack_tests::*;
use std::path::Path;
use std::time::{Duration, Instant};
use supervisor::inprocess::run_in_process;

fn run_file(dir: &Path, toml: &str) -> Value {
    run_file_at_nice(dir, toml, None)
}

/// Runs the session file `toml` in `dir`, with the supervisor, and so every process of the
/// session, at nice value `nice` if given.
fn run_file_at_nice(dir: &Path, toml: &str, nice: Option<i32>) -> Value {
    std::fs::create_dir_all(dir).expect("create dir");
    let cfg = dir.join("session.toml");
    std::fs::write(&cfg, toml).expect("write session");
    let out_dir = dir.join("run");
    let args = [
        "run",
        &cfg.display().to_string(),
        "--out",
        &out_dir.display().to_string(),
    ];
    let out = match nice {
        Some(n) => supervisor_at_nice(&args, n),
        None => supervisor(&args),
    };
    assert_exit(&out, 0);
    summary(&out_dir)
}

/// Every joint's max |e| equals the in-process loop's for the same session file, to 1e-12.
fn assert_max_e_is_in_process(s: &Value, toml: &str, name: &str) {
    let cfg = SessionConfig::from_toml_str(toml, name).expect("valid");
    let reference = run_in_process(&cfg).expect("in-process").figures();
    for (j, f) in reference.iter().enumerate() {
        let ours = max_e(s, j);
        assert!(
            (ours - f.max_abs_error_rad).abs() <= 1e-12 * ours,
            "{name} joint {}: session {ours:e}, in-process {:e}",
            j + 1,
            f.max_abs_error_rad
        );
    }
}

fn events<'a>(s: &'a Value, kind: &str) -> Vec<&'a Value> {
    s["faults"]
        .as_array()
        .map(|f| f.iter().filter(|e| e["event"] == kind).collect())
        .unwrap_or_default()
}

/// Plant faults are deterministic: in lockstep the session equals the in-process loop with the
/// same faults, and each fault changes what it should.
#[test]
fn plant_faults_match_the_in_process_loop_and_change_the_run() {
    let _g = ipc_lock();
    let dir = scratch_dir("plant_faults");
    let base = "duration_s = 3.0\n";
    let clean = run_file(&dir.join("clean"), base);
    for (name, fault, joint_affected) in [
        ("step", "[[fault]]\nkind = \"step_disturbance\"\njoint = \"all\"\nat_s = 2.0\nvolts = 2.0\n", 1),
        ("noise", "[[fault]]\nkind = \"sensor_noise\"\njoint = 2\nq_std_rad = 1e-5\nqd_std_rad_s = 1e-3\nia_std_a = 1e-2\nseed = 42\n", 1),
        ("payload", "[[fault]]\nkind = \"payload\"\nat_s = 1.0\nmass_kg = 5.0\n", 1),
    ] {
        let text = format!("{base}{fault}");
        let s = run_file(&dir.join(name), &text);
        assert_max_e_is_in_process(&s, &text, name);
        let (with, without) = (max_e(&s, joint_affected), max_e(&clean, joint_affected));
        assert!(with != without, "{name} changed nothing on joint {}", joint_affected + 1);
        eprintln!("{name}: joint {} max |e| {without:.3e} -> {with:.3e} rad", joint_affected + 1);
        assert_eq!(events(&s, "configured").len(), 1);
    }
}

/// A stalled controller in real time: its commands miss, the plant holds the last one, the
/// watchdog trips, the event goes into summary.json, and the joint recovers when it answers again.
#[test]
fn stalled_controller_trips_the_watchdog_and_recovers() {
    let _g = ipc_lock();
    let before = iceoryx2_resources();
    let dir = scratch_dir("stall");
    let s = run_file(
        &dir,
        "mode = \"realtime\"\nduration_s = 2.0\n[plant]\nwatchdog_periods = 5\nsafe_action = \"zero\"\n\
         [[fault]]\nkind = \"controller_stall\"\njoint = 3\nat_s = 1.0\nduration_s = 0.05\n",
    );
    assert_eq!(s["cycles_run"].as_u64(), Some(2000));
    assert!(
        s["joints"][2]["deadline_misses"].as_u64() >= Some(40),
        "a 50 ms stall at 1 kHz misses ~50 commands"
    );
    // This machine's own few-millisecond stalls can trip the watchdog elsewhere too; the
    // injected stall's trip is the one that starts just after 1.0 s and lasts until its 50 ms
    // of silence are nearly over.
    let long = |e: &&Value| {
        let (t, c) = (
            e["tripped_at_s"].as_f64().unwrap_or(-1.0),
            e["cleared_at_s"].as_f64().unwrap_or(9.0),
        );
        e["joint"] == 3 && (1.0..1.1).contains(&t) && c >= 1.04
    };
    let trips: Vec<_> = events(&s, "watchdog").into_iter().filter(long).collect();
    assert_eq!(trips.len(), 1, "{}", s["faults"]);
    let t = trips[0]["tripped_at_s"].as_f64().expect("time");
    let cleared = trips[0]["cleared_at_s"].as_f64().expect("it recovered");
    assert!(cleared > t && cleared < 1.5, "cleared at {cleared}");
    assert_eq!(trips[0]["safe_action"], "zero");
    assert_nothing_left(&before);
}

/// A controller stalls as often as it is told to, in order of time whatever the order of
/// the file (lockstep, so the count does not depend on this machine's timing).
#[test]
fn a_controller_stalls_as_often_as_configured() {
    let _g = ipc_lock();
    let before = iceoryx2_resources();
    let dir = scratch_dir("stalls");
    let s = run_file(
        &dir,
        "duration_s = 0.6\n\
         [[fault]]\nkind = \"controller_stall\"\njoint = 2\nat_s = 0.4\nduration_s = 0.02\n\
         [[fault]]\nkind = \"controller_stall\"\njoint = 2\nat_s = 0.2\nduration_s = 0.02\n",
    );
    assert_eq!(s["cycles_run"].as_u64(), Some(600));
    for c in s["grants"]["controllers"].as_array().expect("controllers") {
        let stalls = if c["joints"] == serde_json::json!([2]) {
            2
        } else {
            0
        };
        assert_eq!(c["stalls"].as_u64(), Some(stalls), "{c}");
    }
    assert_nothing_left(&before);
}

/// Runs a 1 kHz real-time session of `duration_s` whose joint 2 controller stalls for
/// `stall_s` before it answers the first sample; gives the summary and `timing.csv`.
fn first_exchange_with_a_stall(
    name: &str,
    duration_s: f64,
    stall_s: f64,
) -> (Value, Vec<shared_types::timing::CycleTiming>) {
    let dir = scratch_dir(name);
    let s = run_file(
        &dir,
        &format!(
            "mode = \"realtime\"\nduration_s = {duration_s}\n\
             [[fault]]\nkind = \"controller_stall\"\njoint = 2\nat_s = 0.0\nduration_s = {stall_s}\n"
        ),
    );
    let cycles = s["cycles"].as_u64().expect("cycles");
    let timing = shared_types::timing::read_timing(
        &dir.join("run").join(shared_types::run_dir::TIMING_FILE),
        cycles,
    )
    .expect("timing.csv");
    (s, timing)
}

/// Real time starts once every controller has answered cycle 0: a controller that takes
/// 30 ms over its first sample, well inside the first exchange's bound, costs no deadline.
/// Timed, as before, it missed the 30 periods it was silent for.
#[test]
fn real_time_starts_after_the_first_exchange() {
    let _g = ipc_lock();
    let before = iceoryx2_resources();
    let (s, timing) = first_exchange_with_a_stall("first-exchange", 0.5, 0.03);
    let first = s["first_exchange_ns"].as_u64().expect("first_exchange_ns");
    assert!(
        first >= 30_000_000 && first < services::FIRST_EXCHANGE_TIMEOUT.as_nanos() as u64,
        "first exchange {first} ns"
    );
    assert!(
        timing[0].computed(1) && !timing[0].held(1),
        "{:?}",
        timing[0]
    );
    // The machine's own rare misses may fall anywhere; a timed stall would miss all 30.
    let early = timing[..30].iter().filter(|t| t.held_mask() != 0).count();
    assert!(early < 5, "{early} of the first 30 cycles missed");
    assert_nothing_left(&before);
}

/// The first exchange is bounded: a controller silent for longer misses cycle 0, and real time
/// starts without it after [`services::FIRST_EXCHANGE_TIMEOUT`].
#[test]
fn the_first_exchange_waits_no_longer_than_its_bound() {
    let _g = ipc_lock();
    let before = iceoryx2_resources();
    let (s, timing) = first_exchange_with_a_stall("first-exchange-bound", 0.6, 0.3);
    let first = s["first_exchange_ns"].as_u64().expect("first_exchange_ns");
    let bound = services::FIRST_EXCHANGE_TIMEOUT.as_nanos() as u64;
    assert!(
        first >= bound && first < 3 * bound,
        "first exchange {first} ns, bound {bound} ns"
    );
    assert!(timing[0].held(1) && !timing[0].held(0), "{:?}", timing[0]);
    // Silent 0.2 s more once real time has started: about 200 periods held.
    let misses = s["joints"][1]["deadline_misses"].as_u64().expect("misses");
    assert!(misses >= 100, "joint 2 missed {misses}");
    assert_nothing_left(&before);
}

/// A controller restarted after its joint's stall does not stall again: the stalls before
/// it joined were its predecessor's.
#[test]
fn restarted_controller_does_not_repeat_past_stalls() {
    let _g = ipc_lock();
    let before = iceoryx2_resources();
    let dir = scratch_dir("stall_then_kill");
    let s = run_file(
        &dir,
        "duration_s = 1.0\n\
         [[fault]]\nkind = \"controller_stall\"\njoint = 2\nat_s = 0.2\nduration_s = 0.05\n\
         [[fault]]\nkind = \"kill_controller\"\njoint = 2\nat_s = 0.6\n",
    );
    assert_eq!(s["cycles_run"].as_u64(), Some(1000));
    let r = events(&s, "controller_restart");
    assert_eq!(r.len(), 1, "{}", s["faults"]);
    let new_pid = r[0]["new_pid"].as_u64().expect("restarted");
    let controllers = s["grants"]["controllers"].as_array().expect("controllers");
    let replacement = controllers
        .iter()
        .find(|c| c["pid"].as_u64() == Some(new_pid))
        .expect("the replacement wrote its result");
    assert_eq!(replacement["stalled"], false, "{replacement}");
    assert_nothing_left(&before);
}

/// Budget of a restart's recovery (kill to the replacement's first accepted command), ms: 10
/// times the worst seen. Measured on this 2-core machine in the session below, with two other
/// engineers' builds running (load average 6-8): 54-174 ms over 16 runs. (Quiet and unpinned,
/// 13-19 ms, README.)
const RECOVERY_BUDGET_MS: f64 = 1_750.0;
/// Budget of the peak |e| of joint 2 from the kill to 0.5 s after recovery, rad: 10 times the
/// worst seen. The joint is held at its last voltage while it is down, and the transient after
/// resuming may saturate: over the same 16 runs 7.9e-5 to 3.0e-2 rad. (Quiet, 1.4e-5 to
/// 1.9e-5 rad.)
const PEAK_ERROR_BUDGET_RAD: f64 = 0.3;

/// kill_controller at 1 kHz real time: the supervisor kills joint 2's controller, restarts it,
/// the new process resumes from the plant's last accepted adaptive parameters, and the session
/// completes; the summary gives the recovery time and the peak error around it, within their
/// budgets. The session runs on one core, and the supervisor and so every process it starts at
/// nice -20 (root may; refused, it runs at the test's nice), so that what is measured is the
/// restart, not the machine's load. Measured under that load, without them: the unpinned
/// session's own misses drove the peak to 3.7e-3 to 0.53 rad (8 of 13 runs over the former
/// 0.1 rad bound); on the shared core at nice 0, the supervisor, kept off that core, fell so
/// far behind that it killed at 1.03-2.68 s of simulated time, and 6 of 23 times not at all.
#[test]
fn killed_controller_is_restarted_with_its_state() {
    let _g = ipc_lock();
    let before = iceoryx2_resources();
    let dir = scratch_dir("kill");
    let s = run_file_at_nice(
        &dir,
        "mode = \"realtime\"\nduration_s = 3.0\n[realtime]\ncores = \"shared\"\nnice = -20\n\
         [[fault]]\nkind = \"kill_controller\"\njoint = 2\nat_s = 1.0\n",
        Some(-20),
    );
    assert_eq!(s["cycles_run"].as_u64(), Some(3000));
    let r = events(&s, "controller_restart");
    assert_eq!(r.len(), 1, "{}", s["faults"]);
    let r = r[0];
    assert_eq!(r["injected"], true);
    assert_eq!(r["joints"], serde_json::json!([2]));
    assert_eq!(r["resumed"], true);
    let recovery = r["recovery_ms"].as_f64().expect("recovered");
    let peak = r["peak_error_rad"].as_f64().expect("peak");
    eprintln!(
        "kill_controller at 1 kHz: recovery {recovery:.2} ms, peak |e| {peak:.3e} rad, misses {}",
        s["deadline_misses"]
    );
    assert!(
        recovery > 0.0 && recovery < RECOVERY_BUDGET_MS,
        "recovery {recovery} ms, budget {RECOVERY_BUDGET_MS} ms"
    );
    assert!(
        peak.is_finite() && peak < PEAK_ERROR_BUDGET_RAD,
        "peak |e| {peak} rad, budget {PEAK_ERROR_BUDGET_RAD} rad"
    );
    let controllers = s["grants"]["controllers"].as_array().expect("controllers");
    let joint2 = controllers
        .iter()
        .find(|c| c["joints"] == serde_json::json!([2]))
        .expect("joint 2");
    assert_eq!(joint2["resumed_joints"], serde_json::json!([2]));
    assert_nothing_left(&before);
}

/// A controller killed at t = 0 in lockstep dies as the first samples go out; its replacement
/// asks to rejoin and is answered, and because a resumed NAFC and the sampled reference
/// continue exactly, the session still gives the in-process loop's figures. Nothing is left
/// in iceoryx2's directories.
#[test]
fn controller_killed_at_the_start_rejoins_and_lockstep_is_unchanged() {
    let _g = ipc_lock();
    let before = iceoryx2_resources();
    let dir = scratch_dir("kill_at_start");
    let text = "duration_s = 0.5\n[[fault]]\nkind = \"kill_controller\"\njoint = 2\nat_s = 0.0\n";
    let s = run_file(&dir, text);
    assert_eq!(s["cycles_run"].as_u64(), Some(500));
    let r = events(&s, "controller_restart");
    assert_eq!(r.len(), 1, "{}", s["faults"]);
    assert_max_e_is_in_process(&s, text, "kill_at_start");
    assert_nothing_left(&before);
}

/// The plant defends itself: commands with NaN or infinity, for an unknown joint or for a future
/// cycle are rejected and counted, and the run is unaffected: in lockstep it gives exactly the
/// in-process figures.
#[test]
fn plant_rejects_bad_commands_from_a_rogue_publisher() {
    let _g = ipc_lock();
    let dir = scratch_dir("rogue");
    let out_dir = dir.join("run");
    let mut child = std::process::Command::new(bin("supervisor"))
        .args([
            "run",
            "--out",
            &out_dir.display().to_string(),
            "--duration-s",
            "10",
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("start");
    // Find the session id on the plant's command line, then publish garbage into its command service.
    let session = session_of(&mut child);
    std::thread::sleep(Duration::from_millis(500));
    let node = services::create_node("rogue-test").expect("node");
    let names = ServiceNames::new(&session);
    let svc =
        services::command_service(&node, &names, Role::Open(Duration::from_secs(5))).expect("open");
    let state =
        services::state_service(&node, &names, Role::Open(Duration::from_secs(5))).expect("open");
    let publisher = services::publisher(&svc).expect("publisher");
    let sub = services::subscriber(&state).expect("subscriber");
    let mut sent = 0;
    let until = Instant::now() + Duration::from_millis(500);
    while Instant::now() < until {
        if let Ok(Some(sample)) = sub.receive() {
            let k = sample.cycle;
            for bad in [
                JointCommand {
                    cycle: k,
                    joint: 1,
                    voltage_v: f64::NAN,
                    ..Default::default()
                },
                JointCommand {
                    cycle: k,
                    joint: 0,
                    voltage_v: f64::INFINITY,
                    ..Default::default()
                },
                JointCommand {
                    cycle: k,
                    joint: 7,
                    voltage_v: 1.0,
                    ..Default::default()
                },
                JointCommand {
                    cycle: k + 1000,
                    joint: 2,
                    voltage_v: 1.0,
                    kind: CommandKind::Voltage as u32,
                    ..Default::default()
                },
            ] {
                publisher.send_copy(bad).expect("send");
                sent += 1;
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    drop(sub);
    drop(publisher);
    drop(svc);
    drop(state);
    drop(node);
    let status = child.wait().expect("wait");
    assert!(status.success());
    let s = summary(&out_dir);
    assert!(sent > 0);
    assert!(
        s["rejected_commands"].as_u64() >= Some(sent as u64 / 2),
        "rejected {} of {sent}",
        s["rejected_commands"]
    );
    assert_eq!(s["cycles_run"].as_u64(), Some(10_000));
    let cfg = SessionConfig {
        duration_s: 10.0,
        ..Default::default()
    };
    let reference = run_in_process(&cfg).expect("in-process").figures();
    assert_undisturbed(&s, &reference);
}

/// A plant told to await the supervisor (as the supervisor tells it when it times kill faults
/// by the samples) starts its cycles only once its parent, here this test, subscribes to them,
/// and without that subscription says so and ends. Otherwise a lockstep session can reach a
/// kill's time before a late subscriber sees one sample: the kill never lands, and a replay
/// waits for the kill's successor until its command timeout (seen once in CI).
#[test]
fn a_plant_that_awaits_the_supervisor_starts_only_once_it_follows_the_samples() {
    use shared_types::messages::SAMPLE_FINAL;
    use std::process::{Command, Stdio};
    let _g = ipc_lock();
    let dir = scratch_dir("await");
    let cfg = dir.join("session.toml");
    std::fs::write(&cfg, "duration_s = 0.04\n").expect("write session file");
    for follow in [true, false] {
        let session = format!("await{}x{}", std::process::id(), follow as u8);
        let out = dir.join(format!("run-{follow}"));
        let plant = Command::new(bin("plant-proc"))
            .args(["run", "--session", &session, "--config"])
            .arg(&cfg)
            .arg("--out")
            .arg(&out)
            .args(["--await-supervisor", "--handshake-timeout-s", "3"])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start plant");
        // Killed if the test fails before they end: they would wait for a plant for ever.
        let mut controllers = stack_tests::Reaped(
            (1..=3)
                .map(|j| {
                    Command::new(bin("controller-proc"))
                        .args(["--session", &session, "--config"])
                        .arg(&cfg)
                        .args(["--joint", &j.to_string(), "--out"])
                        .arg(&out)
                        .stdout(Stdio::null())
                        .stderr(Stdio::null())
                        .spawn()
                        .expect("start controller")
                })
                .collect(),
        );
        // Long enough for every controller to connect: the 40 cycles would be over by then.
        std::thread::sleep(Duration::from_secs(1));
        if follow {
            let node = services::create_node("await-test").expect("node");
            let names = ServiceNames::new(&session);
            let state = services::state_service(&node, &names, Role::Open(Duration::from_secs(5)))
                .expect("open the state service");
            let sub = services::subscriber_with_buffer(&state, services::state_buffer(1000.0))
                .expect("subscriber");
            let mut cycles = Vec::new();
            let until = Instant::now() + Duration::from_secs(20);
            while cycles
                .last()
                .is_none_or(|(_, flags)| flags & SAMPLE_FINAL == 0)
            {
                assert!(
                    Instant::now() < until,
                    "no final sample in 20 s: {cycles:?}"
                );
                match sub.receive().expect("receive") {
                    Some(s) => cycles.push((s.cycle, s.flags)),
                    None => std::thread::sleep(Duration::from_millis(1)),
                }
            }
            let got: Vec<u64> = cycles.iter().map(|(k, _)| *k).collect();
            assert_eq!(
                got,
                (0..=40).collect::<Vec<u64>>(),
                "the samples a late subscriber saw"
            );
            let done = plant.wait_with_output().expect("wait for the plant");
            assert!(
                done.status.success(),
                "{}",
                String::from_utf8_lossy(&done.stderr)
            );
            for c in controllers.0.iter_mut() {
                assert!(c.wait().expect("wait for a controller").success());
            }
        } else {
            let done = plant.wait_with_output().expect("wait for the plant");
            let stderr = String::from_utf8_lossy(&done.stderr);
            assert_eq!(done.status.code(), Some(1), "{stderr}");
            assert!(
                stderr.contains("the supervisor did not subscribe to the samples within 3 s"),
                "{stderr}"
            );
            for c in controllers.0.iter_mut() {
                assert_eq!(unsafe { libc::kill(c.id() as i32, libc::SIGTERM) }, 0);
                c.wait().expect("wait for a controller");
            }
        }
    }
}

/// F4: after a 0.3 s outage at 1 kHz the whole arm tracks again, deterministically. The
/// outage is imposed by a replay: a lockstep recording whose timing says joint 2's controller
/// computed none of 300 samples, held by the plant meanwhile, as a real-time stall records
/// it. The replay runs the real processes under that timing, so the plant's watchdog trips,
/// flags recovery, and the controllers come back exactly as they would in real time, minus
/// the host's noise. With `controller.shape_guard = false` the same outage drives the coupled
/// joints into the 1 kHz limit cycle, as every outage of 0.3 s did before the guard.
#[test]
fn a_long_outage_at_1khz_is_recovered_deterministically() {
    use shared_types::run_dir::{SESSION_FILE, TIMING_FILE};
    use shared_types::timing::{write_timing, CycleTiming, Timing};
    let _g = ipc_lock();
    let dir = scratch_dir("outage-recovery");
    let recorded = dir.join("recorded");
    let p = |p: &Path| p.display().to_string();
    let out = supervisor(&[
        "run",
        "--mode",
        "lockstep",
        "--rate-hz",
        "1000",
        "--duration-s",
        "3",
        "--out",
        &p(&recorded),
    ]);
    assert_exit(&out, 0);
    // Joint 2 silent from cycle 1000 to 1299 (t = 1.0 to 1.3 s).
    let mut timing = vec![CycleTiming::NOMINAL; 3000];
    for t in &mut timing[1000..1300] {
        *t = CycleTiming::EMPTY;
        t.set_computed(0);
        t.set_computed(2);
        t.set_held(&[false, true, false]);
    }
    write_timing(&recorded.join(TIMING_FILE), &Timing::from_cycles(&timing)).expect("write timing");
    let unguarded = dir.join("unguarded");
    copy_dir(&recorded, &unguarded);
    let session = std::fs::read_to_string(recorded.join(SESSION_FILE)).expect("session");
    let off = session.replace("shape_guard = true", "shape_guard = false");
    assert_ne!(
        off, session,
        "the recorded session names controller.shape_guard"
    );
    std::fs::write(unguarded.join(SESSION_FILE), off).expect("write session");

    let recovery = |from: &Path, to: &Path| {
        // Exit 1: the replay differs from the outage-free recording, as it must.
        assert_exit(&supervisor(&["replay", &p(from), "--out", &p(to)]), 1);
        let s = summary(to);
        let trips = events(&s, "watchdog");
        assert_eq!(trips.len(), 1, "{}", s["faults"]);
        let t = &trips[0];
        assert_eq!(t["joint"], 2);
        let cleared = t["cleared_at_s"].as_f64().expect("commands came back");
        assert!((cleared - 1.3).abs() < 1e-9, "cleared at {cleared}");
        let projections: u64 = s["grants"]["controllers"]
            .as_array()
            .expect("controller results")
            .iter()
            .filter_map(|c| c["shape_projections"].as_u64())
            .sum();
        (cleared, t["tracking_at_s"].as_f64(), projections)
    };
    let (cleared, back, projections) = recovery(&recorded, &dir.join("guarded"));
    assert!(projections > 0, "the guard acted during the recovery");
    let back = back.expect("the arm tracks again after a 0.3 s outage");
    assert!(
        back - cleared <= 0.6,
        "tracking again {:.0} ms after commands came back",
        (back - cleared) * 1e3
    );
    let (_, unguarded_back, none) = recovery(&unguarded, &dir.join("unguarded-replay"));
    assert_eq!(none, 0);
    assert_eq!(
        unguarded_back, None,
        "without the guard the coupled joints limit-cycle to the end"
    );
}
