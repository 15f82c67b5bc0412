//! `supervisor campaign` end to end: the real supervisor runs the committed robustness example
//! on one machine, as two shards merged, and killed and resumed, and all three give the same
//! `campaign.csv` byte for byte; its worst run re-run as a session (through the real plant and
//! controller processes) gives the same max |e|; bad campaigns exit 2 before anything runs;
//! and `--processes` checks every run bit-identical through the processes.

use stack_tests::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn example(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .join("examples/campaigns")
        .join(name)
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&read(path)).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The small campaign: 16 runs of 1 s.
const SMALL: [&str; 4] = ["--runs", "16", "--duration-s", "1"];

fn campaign(args: &[&str]) -> std::process::Output {
    let mut all = vec!["campaign"];
    all.extend_from_slice(args);
    supervisor(&all)
}

/// Data rows of a journal now (its header excluded).
fn journal_rows(dir: &Path) -> usize {
    std::fs::read_to_string(dir.join("runs.csv"))
        .map(|t| t.lines().count().saturating_sub(1))
        .unwrap_or(0)
}

#[test]
fn one_machine_two_shards_and_a_resume_write_the_same_csv() {
    let _ipc = ipc_lock();
    let scratch = scratch_dir("campaign-three-ways");
    let file = example("robustness.toml");
    let file = file.to_str().expect("utf-8 path");
    let dir = |n: &str| scratch.join(n);
    let s = |p: &Path| p.to_str().expect("utf-8 path").to_string();

    // One machine.
    let one = dir("one");
    let out = campaign(&[&[file][..], &SMALL, &["--out", &s(&one)]].concat());
    assert_exit(&out, 0);
    // The example's 2 V step starts at 2 s; cut to 1 s, no run applies it, and the campaign
    // says so on the terminal and in campaign.md rather than let it pass as applied.
    let late =
        "fault[1] (step_disturbance) starts at 2 s, after the runs end at 1 s: no run applies it";
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(late), "{err}");
    let md = std::fs::read_to_string(one.join("campaign.md")).expect("campaign.md");
    assert!(md.contains(&format!("**Not applied:** {late}.")), "{md}");

    // Two shards, merged.
    for i in 0..2 {
        let shard = format!("{i}/2");
        let out = campaign(
            &[
                &[file][..],
                &SMALL,
                &["--shard", &shard, "--out", &s(&dir(&format!("shard{i}")))],
            ]
            .concat(),
        );
        assert_exit(&out, 0);
    }
    let merged = dir("merged");
    let out = campaign(&[
        "merge",
        &s(&dir("shard0")),
        &s(&dir("shard1")),
        "--out",
        &s(&merged),
    ]);
    assert_exit(&out, 0);

    // Killed part way, then the same command again.
    let resumed = dir("resumed");
    let args: Vec<String> = [&[file][..], &SMALL, &["--jobs", "1", "--out", &s(&resumed)]]
        .concat()
        .iter()
        .map(|a| a.to_string())
        .collect();
    let mut child = Command::new(bin("supervisor"))
        .arg("campaign")
        .args(&args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start supervisor");
    let began = Instant::now();
    while journal_rows(&resumed) < 4 {
        assert!(
            began.elapsed() < Duration::from_secs(120),
            "no rows journalled"
        );
        assert!(
            child.try_wait().expect("poll").is_none(),
            "finished before the kill"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().expect("SIGKILL");
    child.wait().expect("reap");
    let done = journal_rows(&resumed);
    assert!(
        done < 16,
        "the kill came too late to test a resume ({done} rows)"
    );
    assert!(!resumed.join("campaign.csv").exists());
    let mut again: Vec<&str> = vec!["campaign"];
    again.extend(args.iter().map(String::as_str));
    let out = supervisor(&again);
    assert_exit(&out, 0);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("resuming") && stderr.contains(&format!("{done} of 16 runs done")),
        "{stderr}"
    );

    let csv = read(&one.join("campaign.csv"));
    assert_eq!(csv.lines().count(), 17, "{csv}");
    assert_eq!(
        read(&merged.join("campaign.csv")),
        csv,
        "two merged shards differ from one machine"
    );
    assert_eq!(
        read(&resumed.join("campaign.csv")),
        csv,
        "a resumed campaign differs from one run"
    );

    // Run 0 went through the real processes and matched, in the one-machine run.
    let results = json(&one.join("campaign.json"));
    assert_eq!(
        results["processes_checked"],
        serde_json::json!([0]),
        "{results}"
    );
    assert!(
        results["speed"]["runs_per_s"]
            .as_f64()
            .is_some_and(|r| r > 0.0),
        "{results}"
    );
    for svg in ["max_error_distribution.svg", "sensitivity.svg"] {
        let text = read(&one.join(svg));
        assert!(text.starts_with("<svg") && text.contains("nafc"), "{svg}");
    }
    let md = read(&one.join("campaign.md"));
    for needle in [
        "| nafc 1000 | 2 |",
        "| robust 1000 | 2 |",
        "| robust 10000 | 2 |",
        "| rnc 10000 | 2 |",
        "| none 1000 | 2 |",
        "worst-robust_1000-1.toml",
    ] {
        assert!(md.contains(needle), "campaign.md lacks {needle:?}:\n{md}");
    }

    // The worst robust NAFC run, re-run from its session file through the real processes.
    let worst = one.join("worst-robust_1000-1.toml");
    let header = read(&worst);
    let run: u64 = header
        .split(", run ")
        .nth(1)
        .and_then(|t| t.split(')').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no run index in {header}"));
    let rerun = dir("rerun");
    let out = supervisor(&["run", &s(&worst), "--out", &s(&rerun)]);
    assert_exit(&out, 0);
    let summary = summary(&rerun);
    let mut rows = ::csv::Reader::from_reader(csv.as_bytes());
    let columns = rows.headers().expect("header").clone();
    let row = rows
        .records()
        .map(|r| r.expect("campaign.csv row"))
        .find(|r| r.get(0) == Some(run.to_string().as_str()))
        .expect("the worst run's row");
    for j in 1..=3 {
        let col = columns
            .iter()
            .position(|c| c == format!("j{j}_max_abs_error_rad"))
            .expect("column");
        let expected: f64 = row[col].parse().expect("number");
        assert_eq!(
            max_e(&summary, j - 1),
            expected,
            "joint {j} of the worst run re-run"
        );
    }
}

#[test]
fn every_run_goes_through_the_processes_with_the_flag() {
    let _ipc = ipc_lock();
    let scratch = scratch_dir("campaign-processes");
    let file = scratch.join("small.toml");
    std::fs::write(
        &file,
        "[campaign]\ncheck_processes_every = 0\n[base]\nduration_s = 0.2\n[[grid]]\nkey = \"controller.kind\"\nvalues = [\"nafc\", \"rnc\", \"none\"]\n",
    )
    .expect("write");
    let before = iceoryx2_resources();
    let out_dir = scratch.join("out");
    let out = campaign(&[
        file.to_str().expect("utf-8"),
        "--processes",
        "--out",
        out_dir.to_str().expect("utf-8"),
    ]);
    assert_exit(&out, 0);
    let results = json(&out_dir.join("campaign.json"));
    assert_eq!(
        results["processes_checked"],
        serde_json::json!([0, 1, 2]),
        "{results}"
    );
    assert!(
        !out_dir.join("processes").exists(),
        "matching runs leave no run directory"
    );
    // What another test's session held meanwhile may be gone; nothing new may be left.
    assert_nothing_left(&before);
}

#[test]
fn bad_campaigns_exit_2_before_anything_runs() {
    let scratch = scratch_dir("campaign-bad");
    let cases: &[(&str, &[&str], &[&str])] = &[
        ("[campaign]\nrunz = 3\n", &[], &["campaign file", "runz", "line 2"]),
        ("[[vary]]\nkey = \"plant.motors.resistence_ohm\"\nuniform_percent = 5\n[campaign]\nruns = 2\n", &[], &["vary[0].key", "resistence_ohm"]),
        ("[campaign]\nruns = 4\n[[vary]]\nkey = \"plant.links.mass_scale[1]\"\nuniform = [-1.0, -0.5]\n", &[], &["run 0", "plant.links.mass_scale[1]", "greater than 0"]),
        ("[[grid]]\nkey = \"controller.kind\"\nvalues = [\"nafc\", \"pid\"]\n", &[], &["run 1", "controller.kind", "pid"]),
        ("[base]\nduration_s = 0.01\n", &["--shard", "2/2"], &["--shard", "2/2", "I < N"]),
        ("[base]\nduration_s = 0.01\n", &["--jobs", "0"], &["--jobs", "at least 1"]),
        ("[base]\nduration_s = 0.01\n", &["--jobs", "5000"], &["--jobs = 5000", "at most 1024"]),
        ("[base]\nduration_s = 0.01\n", &["--duration-s", "-1"], &["--duration-s", "-1", "greater than 0"]),
    ];
    // 8 axes of 256 values: 2^64 cells, which wrapped to 0 and divided by it.
    let keys = [
        "rate_hz",
        "duration_s",
        "controller.estimate_ratio",
        "controller.nafc.gamma",
        "controller.nafc.sigma",
        "plant.integration_step_s",
        "trajectory.time_s",
        "realtime.nice",
    ];
    let values: Vec<String> = (1..=256).map(|v| format!("{v}.0")).collect();
    let huge_grid: String = keys
        .iter()
        .map(|k| {
            format!(
                "[[grid]]\nkey = \"{k}\"\nvalues = [{}]\n",
                values.join(", ")
            )
        })
        .collect();
    let more: Vec<(&str, &[&str], &[&str])> = vec![
        (&huge_grid, &[], &["grid", "256 x 256 x 256 x 256 x 256 x 256 x 256 x 256", "more than 10000000 cells"]),
        // The second axis would set every run's kind, whatever the first one's label says.
        (
            "[[grid]]\nkey = \"controller\"\nlabels = [\"nafc\", \"rnc\"]\nvalues = [{ kind = \"nafc\" }, { kind = \"rnc\" }]\n[[grid]]\nkey = \"controller.kind\"\nvalues = [\"nafc\"]\n",
            &[],
            &["grid[1].key", "controller.kind", "grid[0].key `controller`", "override"],
        ),
        ("[[grid]]\nkey = \"rate_hz\"\nvalues = [1000.0]\n[[grid]]\nkey = \"rate_hz\"\nvalues = [2000.0]\n", &[], &["grid[1].key", "rate_hz", "grid[0].key `rate_hz`"]),
        (
            "[campaign]\nruns = 2\n[[grid]]\nkey = \"plant.motors.resistance_ohm[1]\"\nvalues = [1.5, 1.7]\n[[vary]]\nkey = \"plant.motors.resistance_ohm\"\nuniform_percent = 5\n",
            &[],
            &["vary[0].key", "would override grid[0].key `plant.motors.resistance_ohm[1]`"],
        ),
    ];
    for (i, (text, flags, needles)) in cases.iter().chain(&more).enumerate() {
        let file = scratch.join(format!("bad{i}.toml"));
        std::fs::write(&file, text).expect("write");
        let out_dir = scratch.join(format!("out{i}"));
        let mut args = vec![file.to_str().expect("utf-8")];
        args.extend_from_slice(flags);
        args.extend_from_slice(&["--out", out_dir.to_str().expect("utf-8")]);
        let out = campaign(&args);
        assert_exit(&out, 2);
        let stderr = String::from_utf8_lossy(&out.stderr);
        for n in *needles {
            assert!(stderr.contains(n), "case {i}: {stderr:?} lacks {n:?}");
        }
        assert_eq!(stderr.lines().count(), 1, "case {i}: one line: {stderr}");
        assert!(
            !out_dir.exists(),
            "case {i}: {} was created",
            out_dir.display()
        );
    }

    // Slurm's variables, wrong: named as Slurm's, before anything runs.
    let small = scratch.join("small.toml");
    std::fs::write(&small, "[base]\nduration_s = 0.01\n").expect("write");
    for (vars, needle) in [
        (
            &[("SLURM_ARRAY_TASK_ID", "3")][..],
            "SLURM_ARRAY_TASK_ID is set without SLURM_ARRAY_TASK_COUNT",
        ),
        (
            &[
                ("SLURM_ARRAY_TASK_ID", "0"),
                ("SLURM_ARRAY_TASK_MIN", "1"),
                ("SLURM_ARRAY_TASK_COUNT", "4"),
            ][..],
            "SLURM_ARRAY_TASK_ID = 0 is below SLURM_ARRAY_TASK_MIN = 1",
        ),
    ] {
        let out_dir = scratch.join("slurm-out");
        let out = Command::new(bin("supervisor"))
            .args(["campaign", small.to_str().expect("utf-8"), "--out"])
            .arg(&out_dir)
            .envs(vars.iter().copied())
            .output()
            .expect("start supervisor");
        assert_exit(&out, 2);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(needle), "{vars:?}: {stderr}");
        assert!(!out_dir.exists(), "{vars:?}: a directory was made");
    }

    // A FIFO or a device in a campaign's directory is refused, never opened: reading one
    // would block for ever or fill the memory.
    for (file, target, kind) in [
        ("manifest.json", None, "a named pipe (FIFO)"),
        ("runs.csv", None, "a named pipe (FIFO)"),
        ("runs.csv", Some("/dev/zero"), "a character device"),
    ] {
        let dir = scratch.join(format!("special-{file}-{}", target.is_some()));
        if file == "manifest.json" {
            std::fs::create_dir_all(&dir).expect("mkdir");
        } else {
            // A finished campaign whose journal is swapped: its resume reads the journal.
            let out = campaign(&[
                small.to_str().expect("utf-8"),
                "--out",
                dir.to_str().expect("utf-8"),
            ]);
            assert_exit(&out, 0);
        }
        let path = dir.join(file);
        let _ = std::fs::remove_file(&path);
        match target {
            Some(t) => std::os::unix::fs::symlink(t, &path).expect("symlink"),
            None => {
                let c = std::ffi::CString::new(path.to_str().expect("utf-8")).expect("path");
                // SAFETY: mkfifo on a NUL-terminated path we own.
                assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0, "mkfifo");
            }
        }
        let mut cmd = std::process::Command::new(bin("supervisor"));
        cmd.args(["campaign", small.to_str().expect("utf-8"), "--out"])
            .arg(&dir);
        let out = output_within(&mut cmd, std::time::Duration::from_secs(60));
        assert_exit(&out, 2);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            stderr.contains(file) && stderr.contains(kind),
            "{file}: {stderr}"
        );
        if file == "runs.csv" {
            let mut cmd = std::process::Command::new(bin("supervisor"));
            cmd.args(["campaign", "merge"])
                .arg(&dir)
                .arg("--out")
                .arg(dir.join("merged"));
            let out = output_within(&mut cmd, std::time::Duration::from_secs(60));
            assert_exit(&out, 2);
            let stderr = String::from_utf8_lossy(&out.stderr);
            assert!(stderr.contains(kind), "merge of {file}: {stderr}");
        }
    }

    // Another campaign's directory is refused, and so is an unfinished merge.
    let a = scratch.join("a.toml");
    std::fs::write(&a, "[base]\nduration_s = 0.01\n[[grid]]\nkey = \"controller.kind\"\nvalues = [\"nafc\", \"none\"]\n").expect("write");
    let out_dir = scratch.join("a-out");
    let o = out_dir.to_str().expect("utf-8");
    assert_exit(
        &campaign(&[a.to_str().expect("utf-8"), "--shard", "0/2", "--out", o]),
        0,
    );
    let b = scratch.join("b.toml");
    std::fs::write(&b, "[base]\nduration_s = 0.02\n").expect("write");
    let out = campaign(&[b.to_str().expect("utf-8"), "--out", o]);
    assert_exit(&out, 2);
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("another campaign"),
        "{out:?}"
    );
    let out = campaign(&[
        "merge",
        o,
        "--out",
        scratch.join("merged").to_str().expect("utf-8"),
    ]);
    assert_exit(&out, 2);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("1 of 2 runs are missing") && stderr.contains("run 1"),
        "{stderr}"
    );
    // A journal whose numbers were edited is not this campaign's.
    let journal = out_dir.join("runs.csv");
    let text = read(&journal).replacen(",0,0,nafc,", ",0,1,nafc,", 1);
    std::fs::write(&journal, text).expect("write");
    let out = campaign(&[a.to_str().expect("utf-8"), "--shard", "0/2", "--out", o]);
    assert_exit(&out, 2);
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("runs.csv: line 2"),
        "{out:?}"
    );
    // A finished campaign whose verdict was edited against its own metrics: merge refuses it.
    let c = scratch.join("c.toml");
    std::fs::write(&c, "[base]\nduration_s = 0.05\n[[grid]]\nkey = \"controller.kind\"\nvalues = [\"nafc\", \"none\"]\n").expect("write");
    let c_out = scratch.join("c-out");
    let co = c_out.to_str().expect("utf-8");
    assert_exit(&campaign(&[c.to_str().expect("utf-8"), "--out", co]), 0);
    let journal = c_out.join("runs.csv");
    let text = read(&journal);
    let edited = if text.contains(",tracks,") {
        text.replacen(",tracks,", ",off_track,", 1)
    } else {
        text.replacen(",off_track,", ",tracks,", 1)
    };
    assert_ne!(edited, text, "no verdict to edit in {text}");
    std::fs::write(&journal, edited).expect("write");
    let out = campaign(&[
        "merge",
        co,
        "--out",
        scratch.join("c-merged").to_str().expect("utf-8"),
    ]);
    assert_exit(&out, 2);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("disagrees with its own metrics"),
        "{stderr}"
    );
}

#[test]
fn a_second_campaign_in_a_busy_directory_is_refused_naming_the_first() {
    let scratch = scratch_dir("campaign-lock");
    let file = scratch.join("lock.toml");
    std::fs::write(
        &file,
        "[campaign]\nruns = 8\ncheck_processes_every = 0\n[base]\nduration_s = 1.0\n[[grid]]\nkey = \"controller.kind\"\nvalues = [\"nafc\", \"none\"]\n",
    )
    .expect("write");
    let out_dir = scratch.join("out");
    let args = [
        "campaign",
        file.to_str().expect("utf-8"),
        "--out",
        out_dir.to_str().expect("utf-8"),
    ];
    let mut first = Command::new(bin("supervisor"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start the first campaign");
    let deadline = Instant::now() + Duration::from_secs(60);
    while !out_dir.join("manifest.json").exists() {
        assert!(
            Instant::now() < deadline,
            "the first campaign wrote no manifest"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    // Both at once would each run every run; the second is refused while the first works.
    let second = supervisor(&args[..]);
    assert_exit(&second, 2);
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert!(
        stderr.contains(&format!("in use by pid {}", first.id())),
        "{stderr}"
    );
    assert!(
        first.wait().expect("wait").success(),
        "the first campaign failed"
    );
    // Once it is over, the directory is the campaign's again: a rerun finds every run done once.
    assert_exit(&supervisor(&args[..]), 0);
    assert_eq!(
        journal_rows(&out_dir),
        8,
        "{}",
        read(&out_dir.join("runs.csv"))
    );
}

/// Under a process limit (`ulimit -u`, a container's pids.max) the pool starts the workers
/// the system allows and says so, instead of a panic ("failed to spawn thread"). The limit
/// binds an unprivileged user only, so this runs the campaign as `nobody` (setpriv), which
/// needs root; elsewhere it says why it is left out.
#[test]
fn a_process_limit_gives_fewer_workers_said_in_the_report() {
    use std::os::unix::fs::PermissionsExt;
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("not root: running as another user under a process limit needs root");
        return;
    }
    let scratch = scratch_dir("campaign-nproc");
    let open = std::fs::Permissions::from_mode(0o777);
    std::fs::set_permissions(&*scratch, open.clone()).expect("chmod");
    let file = scratch.join("nproc.toml");
    std::fs::write(
        &file,
        "[campaign]\nruns = 40\ncheck_processes_every = 0\n[base]\nduration_s = 0.05\n[[grid]]\nkey = \"controller.kind\"\nvalues = [\"nafc\", \"none\"]\n",
    )
    .expect("write");
    std::fs::set_permissions(&file, open).expect("chmod");
    // The limit counts every thread of the user: those `nobody` runs already, and 4 more
    // (the supervisor's main thread and the first few of the eight workers).
    let theirs: usize = std::fs::read_dir("/proc")
        .expect("/proc")
        .filter_map(|e| std::fs::read_to_string(e.ok()?.path().join("status")).ok())
        .filter(|st| {
            st.lines()
                .any(|l| l.starts_with("Uid:") && l.split_whitespace().nth(1) == Some("65534"))
        })
        .filter_map(|st| {
            st.lines()
                .find_map(|l| l.strip_prefix("Threads:"))
                .and_then(|n| n.trim().parse::<usize>().ok())
        })
        .sum();
    let out_dir = scratch.join("out");
    let out = output_within(
        Command::new("setpriv")
            .args(["--reuid=65534", "--regid=65534", "--clear-groups"])
            .arg("prlimit")
            .arg(format!("--nproc={}", theirs + 4))
            .arg(bin("supervisor"))
            .args([
                "campaign",
                file.to_str().expect("utf-8"),
                "--jobs",
                "8",
                "--out",
            ])
            .arg(&out_dir),
        Duration::from_secs(120),
    );
    assert_exit(&out, 0);
    let md = read(&out_dir.join("campaign.md"));
    assert!(
        md.contains("worker threads (Resource temporarily unavailable"),
        "campaign.md does not say the pool was cut: {md}"
    );
    assert_eq!(journal_rows(&out_dir), 40, "every run done once");
}

/// A full disk under the journal is a failure of the machine, exit 1, not bad input (exit
/// 2, as it was). The disk is a 200 KiB tmpfs, which needs root to mount; elsewhere the test
/// says why it is left out.
#[test]
fn a_full_disk_under_the_journal_exits_1_naming_the_file() {
    struct Mounted(PathBuf);
    impl Drop for Mounted {
        fn drop(&mut self) {
            let _ = Command::new("umount").arg(&self.0).status();
        }
    }
    let scratch = scratch_dir("campaign-enospc");
    let disk = scratch.join("disk");
    std::fs::create_dir(&disk).expect("mkdir");
    let mounted = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=200k", "tmpfs"])
        .arg(&disk)
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !mounted {
        eprintln!("cannot mount a small tmpfs here (it needs root): the full disk is left out");
        return;
    }
    let _mounted = Mounted(disk.clone());
    let file = scratch.join("fill.toml");
    std::fs::write(
        &file,
        "[campaign]\nruns = 2000\ncheck_processes_every = 0\n[base]\nduration_s = 0.002\n[[grid]]\nkey = \"controller.kind\"\nvalues = [\"nafc\", \"none\"]\n",
    )
    .expect("write");
    let out = campaign(&[
        file.to_str().expect("utf-8"),
        "--out",
        disk.join("c").to_str().expect("utf-8"),
    ]);
    assert_exit(&out, 1);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("runs.csv: No space left on device"),
        "{stderr}"
    );
}

#[test]
fn a_campaign_of_a_million_runs_says_what_it_does_and_stops_when_asked() {
    use std::io::BufRead;
    let scratch = scratch_dir("campaign-large");
    let file = scratch.join("large.toml");
    std::fs::write(&file, "[campaign]\nruns = 1000000\n[base]\nduration_s = 0.001\n[[vary]]\nkey = \"plant.motors.resistance_ohm\"\nuniform_percent = 20\n").expect("write");
    let mut child = std::process::Command::new(bin("supervisor"))
        .args(["campaign", file.to_str().expect("utf-8"), "--out"])
        .arg(scratch.join("out"))
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("campaign");
    let stderr = child.stderr.take().expect("stderr");
    let first = std::io::BufReader::new(stderr)
        .lines()
        .next()
        .and_then(Result::ok)
        .unwrap_or_default();
    assert!(
        first.contains("checking the sessions of 1000000 runs"),
        "first line: {first:?}"
    );
    // SAFETY: kill(2) on the campaign this test started.
    unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
    let began = std::time::Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().expect("wait") {
            break s;
        }
        assert!(
            began.elapsed() < std::time::Duration::from_secs(10),
            "SIGTERM did not stop the check"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    assert_eq!(status.code(), Some(130), "{status}");
}
