//! `supervisor campaign` under a real Slurm: a single-node cluster (munged, slurmctld and
//! slurmd as root, started by tools/slurm/one-node-cluster.sh, no systemd) runs the small
//! campaign of tests/tests/campaign.rs as a job array of 4 shards (`sbatch --wait`), and
//! their merge equals the one-machine campaign byte for byte. The daemons are stopped by
//! their pids however the test ends, and none is left.
//!
//! It needs root and Debian's `slurm-wlm` and `munge` (.ci/run installs them); without them
//! it fails saying so, never skips.

use stack_tests::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// The small campaign of campaign.rs: 16 runs of 1 s, 4 of them per shard.
const SMALL: [&str; 4] = ["--runs", "16", "--duration-s", "1"];

/// What the script and sbatch need on the PATH, and which package brings it.
const NEEDED: &[(&str, &str)] = &[
    ("munged", "munge"),
    ("munge", "munge"),
    ("unmunge", "munge"),
    ("slurmctld", "slurm-wlm"),
    ("slurmd", "slurm-wlm"),
    ("sbatch", "slurm-wlm"),
    ("sinfo", "slurm-wlm"),
    ("squeue", "slurm-wlm"),
    ("scancel", "slurm-wlm"),
];

fn on_path(cmd: &str) -> bool {
    std::env::var_os("PATH")
        .map(|p| std::env::split_paths(&p).any(|d| d.join(cmd).is_file()))
        .unwrap_or(false)
}

/// Whether `pid` is a running process: a zombie is dead, only not yet reaped by init.
fn running(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|st| st.rsplit_once(") ").map(|(_, rest)| rest.to_string()))
        .is_some_and(|rest| !rest.starts_with('Z'))
}

fn run_script(script: &Path, args: &[&str]) -> Output {
    let mut cmd = Command::new(script);
    cmd.args(args);
    // The script's waits are bounded (60 s each); this only tells "ends" from "hangs".
    output_within(&mut cmd, Duration::from_secs(300))
}

/// The cluster of one directory, stopped (by the script, by pid) when dropped: a failed
/// assertion leaves no slurmctld, slurmd or munged of the test's running.
struct Cluster {
    script: PathBuf,
    dir: PathBuf,
}

impl Cluster {
    fn stop(&self) -> Output {
        run_script(&self.script, &["stop", s(&self.dir)])
    }

    /// Pids of the daemons of this cluster's pid files now, with their names.
    fn pids(&self) -> Vec<(&'static str, u32)> {
        ["slurmctld", "slurmd", "munged"]
            .into_iter()
            .filter_map(|name| {
                let text = std::fs::read_to_string(self.dir.join(format!("{name}.pid"))).ok()?;
                Some((name, text.trim().parse().ok()?))
            })
            .collect()
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let out = self.stop();
        if !out.status.success() {
            eprintln!(
                "stopping the cluster in {}: {}",
                self.dir.display(),
                String::from_utf8_lossy(&out.stderr)
            );
        }
    }
}

#[test]
fn a_slurm_job_array_of_4_shards_merges_to_the_one_machine_campaign() {
    // SAFETY: geteuid has no preconditions.
    assert_eq!(
        unsafe { libc::geteuid() },
        0,
        "this test starts munged, slurmctld and slurmd, which needs root (CI runs as root)"
    );
    let missing: Vec<String> = NEEDED
        .iter()
        .filter(|(cmd, _)| !on_path(cmd))
        .map(|(cmd, pkg)| format!("{cmd} ({pkg})"))
        .collect();
    assert!(
        missing.is_empty(),
        "missing {}: install them with `apt-get install --no-install-recommends slurm-wlm munge` \
         (.ci/run does)",
        missing.join(", ")
    );

    // Run 0 goes through the real processes in both, so sessions run.
    let _ipc = ipc_lock();
    let before = iceoryx2_resources();
    let scratch = scratch_dir("slurm");
    let file = root().join("examples/campaigns/robustness.toml");
    let supervisor_bin = bin("supervisor");

    // One machine.
    let one = scratch.join("one");
    let out = supervisor(&[&["campaign", s(&file)][..], &SMALL, &["--out", s(&one)]].concat());
    assert_exit(&out, 0);

    // The cluster. Stopping one that never ran is nothing to do.
    let script = root().join("tools/slurm/one-node-cluster.sh");
    assert_exit(&run_script(&script, &["stop", s(&scratch.join("none"))]), 0);
    let cluster = Cluster {
        script: script.clone(),
        dir: scratch.join("cluster"),
    };
    let began = Instant::now();
    let out = run_script(&script, &["start", s(&cluster.dir)]);
    let started_in = began.elapsed();
    assert_exit(&out, 0);
    let started = String::from_utf8_lossy(&out.stderr).to_string();
    let conf = PathBuf::from(String::from_utf8_lossy(&out.stdout).trim());
    assert_eq!(conf, cluster.dir.join("slurm.conf"), "{out:?}");
    let daemons = cluster.pids();
    let names: Vec<&str> = daemons.iter().map(|(n, _)| *n).collect();
    assert!(
        names.starts_with(&["slurmctld", "slurmd"]),
        "pid files: {daemons:?}"
    );
    for (name, pid) in &daemons {
        assert!(running(*pid), "{name} (pid {pid}) is not running");
    }
    // Started again, it finds them running and starts nothing.
    let out = run_script(&script, &["start", s(&cluster.dir)]);
    assert_exit(&out, 0);
    assert_eq!(
        cluster.pids(),
        daemons,
        "a second start changed the daemons"
    );

    // The array: sbatch --wait exits non-zero if any task failed.
    let shards = scratch.join("shards");
    std::fs::create_dir(&shards).expect("mkdir");
    let began = Instant::now();
    let mut sbatch = Command::new("sbatch");
    sbatch
        .env("SLURM_CONF", &conf)
        .arg("--wait")
        .arg("--array=0-3")
        .arg("--time=5")
        .arg(format!("--chdir={}", s(&shards)))
        .arg(format!("--output={}/slurm-%A_%a.out", s(&shards)))
        .arg(root().join("tools/slurm/campaign-shard.sh"))
        .arg(&supervisor_bin)
        .arg(&file)
        .arg(&shards)
        .args(SMALL)
        .stdin(Stdio::null());
    let out = output_within(&mut sbatch, Duration::from_secs(240));
    let array_in = began.elapsed();
    let logs: String = (0..4)
        .filter_map(|i| {
            std::fs::read_dir(&shards)
                .ok()?
                .flatten()
                .find(|e| {
                    e.file_name()
                        .to_string_lossy()
                        .ends_with(&format!("_{i}.out"))
                })
                .map(|e| format!("task {i}:\n{}", String::from_utf8_lossy(&read(&e.path()))))
        })
        .collect();
    assert!(
        out.status.success(),
        "sbatch --wait: {:?}\n{}\n{}\n{logs}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let dirs: Vec<PathBuf> = (0..4).map(|i| shards.join(format!("shard-{i}"))).collect();
    for d in &dirs {
        assert!(
            d.join("campaign.csv").is_file(),
            "{} has no campaign.csv:\n{logs}",
            d.display()
        );
    }

    // Stopped by pid, and nothing of theirs is left.
    let out = cluster.stop();
    assert_exit(&out, 0);
    for (name, pid) in &daemons {
        assert!(!running(*pid), "{name} (pid {pid}) still runs after stop");
    }
    assert!(
        cluster.pids().is_empty(),
        "pid files left: {:?}",
        cluster.pids()
    );
    assert_exit(&cluster.stop(), 0);

    // Merged, it is the one machine's campaign.
    let merged = scratch.join("merged");
    let mut args = vec!["campaign", "merge"];
    args.extend(dirs.iter().map(|d| s(d)));
    args.extend(["--out", s(&merged)]);
    assert_exit(&supervisor(&args), 0);
    let csv = read(&one.join("campaign.csv"));
    assert_eq!(
        String::from_utf8_lossy(&csv).lines().count(),
        17,
        "16 runs and a header"
    );
    for f in [
        "campaign.csv",
        "manifest.json",
        "max_error_distribution.svg",
        "sensitivity.svg",
    ] {
        assert!(
            read(&merged.join(f)) == read(&one.join(f)),
            "{f}: the merged shards differ from one machine"
        );
    }
    // The worst runs' session files, byte for byte: their first line names the campaign
    // file also after the merge (the manifest keeps it).
    let mut worst = 0;
    for e in std::fs::read_dir(&one).expect("read dir").flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        if name.starts_with("worst-") && name.ends_with(".toml") {
            assert!(read(&merged.join(&name)) == read(&e.path()), "{name}");
            worst += 1;
        }
    }
    assert_eq!(worst, 16, "worst-run files of one machine");
    // The journals hold the same rows, in the order the runs finished.
    let rows = |p: &Path| {
        let mut r: Vec<String> = String::from_utf8(read(&p.join("runs.csv")))
            .expect("utf-8")
            .lines()
            .map(str::to_string)
            .collect();
        r.sort();
        r
    };
    assert_eq!(rows(&merged), rows(&one), "runs.csv rows");
    assert_nothing_left(&before);

    eprintln!(
        "{started}slurm: the cluster was idle {:.2} s after start; the 4-shard array took \
         {:.2} s (sbatch --wait)",
        started_in.as_secs_f64(),
        array_in.as_secs_f64()
    );
}
