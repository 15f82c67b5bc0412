//! `supervisor campaign`: the paper's robustness claim tested over many perturbed plants and
//! gains. Every run is a lockstep session, in this process by default (that loop is
//! bit-identical to the multi-process one), and a share of them also through the real
//! processes, checked equal. Runs go in parallel on the cores the supervisor may use, are
//! journalled as each ends (a killed campaign resumes), and shard across machines by index.

pub mod analysis;
pub mod record;
pub mod spec;

use crate::run::{check_run_dir, run_session, RunError};
use record::{read_rows, write_rows, Journal, RowsError, RunRecord, CAMPAIGN_CSV, JOURNAL_CSV};
use serde::{Deserialize, Serialize};
use spec::{Campaign, Overrides, SpecError};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Instant;

/// The campaign's identity and shard, written before the first run (what a resume and a
/// merge check).
pub const MANIFEST_JSON: &str = "manifest.json";
/// Held (flock) by the campaign that works in the directory, with its pid: a second one at
/// the same time would run every run again and leave a journal that cannot be resumed.
pub const LOCK_FILE: &str = "campaign.lock";
/// What a finished campaign (or shard) measured: speed, checks, verdicts.
pub const CAMPAIGN_JSON: &str = "campaign.json";
/// Run directories of the multi-process checks that disagreed (kept to look at).
pub const PROCESSES_DIR: &str = "processes";
/// Runs done alone before the pool starts, whose median wall time is the single-run speed
/// (the first run of a process also pays its page faults, hence more than one).
pub const CALIBRATION_RUNS: usize = 3;
/// Of those, how many run alone again after the pool (timed, and checked equal).
pub const RECHECK_RUNS: usize = 2;
/// Format of the files a campaign writes; another value is another version's campaign.
pub const FORMAT: u32 = 1;

/// Why a campaign stopped.
#[derive(Debug, thiserror::Error)]
pub enum CampaignError {
    /// The campaign file is wrong; nothing ran.
    #[error(transparent)]
    Spec(#[from] SpecError),
    /// A flag or directory is wrong; nothing ran.
    #[error("{0}")]
    BadInput(String),
    /// The rows of a run directory cannot be used.
    #[error(transparent)]
    Rows(#[from] RowsError),
    /// A file could not be written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
    /// Not even one worker thread could be started (a process limit).
    #[error("cannot start a worker thread: {0}")]
    Spawn(#[source] std::io::Error),
    /// A multi-process check could not run.
    #[error("run {run} through the processes: {source}")]
    Processes {
        /// The run.
        run: u64,
        /// The session's error.
        #[source]
        source: RunError,
    },
    /// A run through the processes gave other figures than in this process.
    #[error("run {run}: the processes gave other figures than the in-process loop ({detail}); the run directory is {}", dir.display())]
    Mismatch {
        /// The run.
        run: u64,
        /// The first figure that differs.
        detail: String,
        /// Its multi-process run directory.
        dir: PathBuf,
    },
    /// A run done again in this process gave another record: the loop is not deterministic.
    #[error("run {run} done again in this process gave other figures than the first time")]
    Rerun {
        /// The run.
        run: u64,
    },
    /// Ctrl-C or SIGTERM: what finished is journalled.
    #[error("interrupted after {done} of {total} runs; rerun the same command to continue")]
    Interrupted {
        /// Runs done.
        done: u64,
        /// Runs of this shard.
        total: u64,
    },
}

impl CampaignError {
    /// 2 for bad input (nothing ran), 130 for an interruption, else 1.
    pub fn exit_code(&self) -> u8 {
        match self {
            CampaignError::Rows(RowsError::Io { .. }) => 1,
            CampaignError::Spec(_) | CampaignError::BadInput(_) | CampaignError::Rows(_) => 2,
            CampaignError::Interrupted { .. } => 130,
            _ => 1,
        }
    }
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> CampaignError + '_ {
    move |source| CampaignError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Which part of the runs a machine does: run r when r % count == index.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    /// 0-based.
    pub index: u64,
    /// Shards in all.
    pub count: u64,
}

impl Shard {
    /// Every run.
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// Whether run r is this shard's.
    pub fn holds(&self, run: u64) -> bool {
        run % self.count == self.index
    }

    /// `I/N` (0-based I), or with `I` left out (`/N`, or nothing at all), the index a cluster
    /// scheduler gives: Slurm's `SLURM_ARRAY_TASK_ID` (less `SLURM_ARRAY_TASK_MIN`, with
    /// `SLURM_ARRAY_TASK_COUNT` as N) or a Kubernetes Indexed Job's `JOB_COMPLETION_INDEX`.
    pub fn parse(
        text: Option<&str>,
        env: impl Fn(&str) -> Option<String>,
    ) -> Result<Shard, String> {
        let bad = |why: String| format!("invalid --shard = {}: {why}", text.unwrap_or(""));
        let (index, count) = match text {
            Some(t) => match t.split_once('/') {
                Some((i, n)) => (Some(i).filter(|i| !i.is_empty()), Some(n)),
                None => {
                    return Err(bad(
                        "must be I/N, e.g. 0/4 (or /N to take I from the scheduler)".into(),
                    ))
                }
            },
            None => (None, None),
        };
        let number = |s: &str, what: &str| {
            s.trim()
                .parse::<u64>()
                .map_err(|_| bad(format!("{what} {s:?} is not a whole number")))
        };
        // The index, the count where the scheduler gives one, and what to give otherwise.
        type FromEnv = (u64, Option<u64>, &'static str);
        let env_index = || -> Result<Option<FromEnv>, String> {
            if let Some(id) = env("SLURM_ARRAY_TASK_ID") {
                let id = number(&id, "SLURM_ARRAY_TASK_ID")?;
                let min = env("SLURM_ARRAY_TASK_MIN")
                    .map(|m| number(&m, "SLURM_ARRAY_TASK_MIN"))
                    .transpose()?
                    .unwrap_or(0);
                if id < min {
                    return Err(bad(format!(
                        "SLURM_ARRAY_TASK_ID = {id} is below SLURM_ARRAY_TASK_MIN = {min}: not a task of this array"
                    )));
                }
                let n = env("SLURM_ARRAY_TASK_COUNT")
                    .map(|n| number(&n, "SLURM_ARRAY_TASK_COUNT"))
                    .transpose()?;
                return Ok(Some((id - min, n, "SLURM_ARRAY_TASK_ID is set without SLURM_ARRAY_TASK_COUNT: give --shard /N with N the array's task count")));
            }
            if let Some(id) = env("JOB_COMPLETION_INDEX") {
                return Ok(Some((
                    number(&id, "JOB_COMPLETION_INDEX")?,
                    None,
                    "JOB_COMPLETION_INDEX is set: give --shard /N with N the Job's completions",
                )));
            }
            Ok(None)
        };
        let (index, count) = match (index, count) {
            (Some(i), Some(n)) => (number(i, "I")?, number(n, "N")?),
            (None, n) => match (env_index()?, n) {
                (Some((i, _, _)), Some(n)) => (i, number(n, "N")?),
                (Some((i, Some(n), _)), None) => (i, n),
                (Some((_, None, what_to_give)), None) => return Err(what_to_give.into()),
                (None, Some(_)) => return Err(bad("no shard index: give I, or run under Slurm (SLURM_ARRAY_TASK_ID) or a Kubernetes Indexed Job (JOB_COMPLETION_INDEX)".into())),
                (None, None) => return Ok(Shard::WHOLE),
            },
            (Some(_), None) => unreachable!("an index comes with a count"),
        };
        if count == 0 || index >= count {
            return Err(bad(format!("needs 0 <= I < N (I = {index}, N = {count})")));
        }
        Ok(Shard { index, count })
    }
}

/// What identifies a campaign's runs: equal manifests (but for the shard) draw equal runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// [`FORMAT`].
    pub format: u32,
    /// The stack's version.
    pub version: String,
    /// The campaign file's text.
    pub campaign_text: String,
    /// Its `base_file`'s text, if it has one.
    pub base_file_text: Option<String>,
    /// Runs in all.
    pub runs: u64,
    /// `--duration-s`, if given.
    pub duration_s: Option<f64>,
    /// This directory's part of the runs.
    pub shard: Shard,
    /// The campaign file as it was given (the worst runs' files name it, also after a
    /// merge); not part of what identifies the runs, so a shard run from elsewhere merges.
    #[serde(default)]
    pub campaign_file: String,
}

/// A manifest holds the campaign file's text (at most [`spec::CAMPAIGN_FILE`]) and a few
/// figures.
const MANIFEST_FILE: shared_types::input::FileCap = shared_types::input::FileCap {
    what: "campaign manifest",
    max_bytes: 2 * spec::CAMPAIGN_FILE.max_bytes,
};

impl Manifest {
    /// Whether both draw the same runs, whichever shard of them each holds.
    fn same_campaign(&self, other: &Manifest) -> bool {
        Manifest {
            shard: Shard::WHOLE,
            campaign_file: String::new(),
            ..self.clone()
        } == Manifest {
            shard: Shard::WHOLE,
            campaign_file: String::new(),
            ..other.clone()
        }
    }

    fn read(dir: &Path) -> Result<Option<Manifest>, CampaignError> {
        let path = dir.join(MANIFEST_JSON);
        if !path.exists() {
            return Ok(None);
        }
        let text = shared_types::input::read_text(&path, MANIFEST_FILE).map_err(SpecError::from)?;
        serde_json::from_str(&text).map(Some).map_err(|e| {
            CampaignError::BadInput(format!(
                "{}: not a campaign manifest of this version: {e}",
                path.display()
            ))
        })
    }

    fn write(&self, dir: &Path) -> Result<(), CampaignError> {
        let path = dir.join(MANIFEST_JSON);
        let text = serde_json::to_string_pretty(self).unwrap_or_default();
        std::fs::write(&path, text).map_err(io_err(&path))
    }

    /// The campaign it names.
    pub fn campaign(&self, origin: &str) -> Result<Campaign, CampaignError> {
        Ok(Campaign::resolve(
            origin,
            &self.campaign_text,
            self.base_file_text.as_deref(),
            Overrides {
                runs: Some(self.runs),
                duration_s: self.duration_s,
            },
        )?)
    }
}

/// How to run a campaign.
#[derive(Debug, Clone)]
pub struct Options {
    /// Output directory.
    pub out: PathBuf,
    /// Worker threads; unset, every core the supervisor may run on.
    pub jobs: Option<usize>,
    /// This machine's part.
    pub shard: Shard,
    /// Every run also through the real processes.
    pub processes: bool,
    /// Draw a progress bar.
    pub progress: bool,
}

/// How fast the in-process runs went, against one run alone on one core.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Speed {
    /// Worker threads.
    pub jobs: usize,
    /// Why that many.
    pub jobs_reason: String,
    /// Wall time of single runs alone: the first runs before the pool started, and some of
    /// them again after it ended (s).
    pub single_run_s: Vec<f64>,
    /// Runs the pool did.
    pub pool_runs: u64,
    /// The pool's wall time (s).
    pub pool_wall_s: f64,
    /// pool_runs / pool_wall_s.
    pub runs_per_s: f64,
    /// jobs / median(single_run_s): the rate of perfect scaling.
    pub ideal_runs_per_s: f64,
    /// runs_per_s / ideal_runs_per_s.
    pub efficiency: f64,
}

/// What `campaign.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Results {
    /// The manifest of the runs.
    pub manifest: Manifest,
    /// Runs in the directory (all of them once complete).
    pub runs_done: u64,
    /// Runs of this shard.
    pub runs_planned: u64,
    /// Speed of this invocation, if it ran anything in the pool.
    pub speed: Option<Speed>,
    /// Runs also run through the real processes, each found bit-identical.
    pub processes_checked: Vec<u64>,
    /// Per cell and metric: the statistics of `campaign.md`.
    pub cells: Vec<analysis::CellStats>,
    /// Files written.
    pub files: Vec<String>,
}

/// A finished campaign (or shard).
pub struct Outcome {
    /// What `campaign.json` says.
    pub results: Results,
    /// The output directory.
    pub dir: PathBuf,
}

/// The campaign's hold on its directory ([`LOCK_FILE`]); the kernel drops it when the
/// process ends, however it ends.
struct DirLock {
    _file: std::fs::File,
}

impl DirLock {
    /// Takes `dir`'s lock without waiting, or says which process holds it.
    fn take(dir: &Path) -> Result<Self, CampaignError> {
        use std::io::Write;
        use std::os::fd::AsRawFd;
        use std::os::unix::fs::OpenOptionsExt;
        let path = dir.join(LOCK_FILE);
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .read(true)
            .write(true)
            .custom_flags(libc::O_NOFOLLOW | libc::O_NONBLOCK)
            .open(&path)
            .map_err(io_err(&path))?;
        // SAFETY: flock on a descriptor we own; LOCK_NB never blocks.
        if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
            let holder = shared_types::input::read_text(&path, LOCK_CAP)
                .ok()
                .and_then(|t| t.trim().parse::<u32>().ok())
                .map_or_else(|| "another process".to_string(), |pid| format!("pid {pid}"));
            return Err(CampaignError::BadInput(format!(
                "invalid --out = {}: it is in use by {holder}, a campaign working in it now; wait for it or give another directory",
                dir.display()
            )));
        }
        file.set_len(0)
            .and_then(|_| writeln!(file, "{}", std::process::id()))
            .map_err(io_err(&path))?;
        Ok(Self { _file: file })
    }
}

/// A lock file holds a pid.
const LOCK_CAP: shared_types::input::FileCap = shared_types::input::FileCap {
    what: "campaign lock",
    max_bytes: 64,
};

/// Checks and prepares `dir` for `manifest`: a new or empty directory, or one holding the same
/// campaign's shard (a resume); the directory is this process's ([`DirLock`]) until it ends.
fn prepare_dir(dir: &Path, manifest: &Manifest) -> Result<DirLock, CampaignError> {
    if !dir.join(MANIFEST_JSON).exists() && !only_a_lock(dir) {
        check_run_dir(dir).map_err(|e| CampaignError::BadInput(e.to_string()))?;
    }
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let lock = DirLock::take(dir)?;
    match Manifest::read(dir)? {
        Some(found) if found.same_campaign(manifest) && found.shard == manifest.shard => Ok(lock),
        Some(found) if found.same_campaign(manifest) => Err(CampaignError::BadInput(format!(
            "invalid --out = {}: it holds shard {}/{} of this campaign, not {}/{}",
            dir.display(),
            found.shard.index,
            found.shard.count,
            manifest.shard.index,
            manifest.shard.count
        ))),
        Some(_) => Err(CampaignError::BadInput(format!(
            "invalid --out = {}: it holds another campaign (its file, run count, duration or stack version differ); give a new directory",
            dir.display()
        ))),
        None if only_a_lock(dir) => {
            manifest.write(dir)?;
            Ok(lock)
        }
        None => Err(CampaignError::BadInput(format!(
            "invalid --out = {}: the run directory must be new or empty, so runs never mix",
            dir.display()
        ))),
    }
}

/// Whether `dir` holds nothing but a lock file: a campaign that ended before its manifest.
fn only_a_lock(dir: &Path) -> bool {
    std::fs::read_dir(dir).is_ok_and(|entries| {
        entries
            .filter_map(Result::ok)
            .all(|e| e.file_name() == LOCK_FILE)
    })
}

/// Most worker threads a campaign starts.
pub const MAX_JOBS: usize = 1024;

/// Why that many workers: the cores the supervisor may run on.
fn jobs(requested: Option<usize>) -> (usize, String) {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    match requested {
        Some(n) => (n, format!("--jobs {n} ({cores} cores available)")),
        None => (
            cores,
            format!("one per core this process may run on ({cores})"),
        ),
    }
}

/// Runs a campaign (or its shard) into `opts.out`, continuing what a previous invocation
/// journalled there.
pub fn run_campaign(
    c: &Campaign,
    opts: &Options,
    stop: &AtomicBool,
) -> Result<Outcome, CampaignError> {
    let mine: Vec<u64> = (0..c.runs).filter(|&r| opts.shard.holds(r)).collect();
    for late in c.faults_after_end() {
        shared_types::errln!("campaign: {late}");
    }
    // Every run's session is checked before any runs: a bad draw is bad input. Tens of
    // thousands a second: a large campaign says so rather than stay silent for minutes.
    if mine.len() >= LARGE_CAMPAIGN {
        shared_types::errln!(
            "campaign: checking the sessions of {} runs before any starts",
            mine.len()
        );
    }
    for (i, &r) in mine.iter().enumerate() {
        if i % 4096 == 0 && stop.load(Ordering::Relaxed) {
            return Err(CampaignError::Interrupted {
                done: 0,
                total: mine.len() as u64,
            });
        }
        c.session(&c.plan(r))?;
    }
    if let Some(n) = opts.jobs.filter(|&n| n == 0 || n > MAX_JOBS) {
        return Err(CampaignError::BadInput(format!(
            "invalid --jobs = {n}: must be at least 1 and at most {MAX_JOBS} (a run takes a core; more workers than cores only share them)"
        )));
    }
    let manifest = Manifest {
        format: FORMAT,
        version: env!("CARGO_PKG_VERSION").to_string(),
        campaign_text: c.text.clone(),
        base_file_text: c.base_file_text.clone(),
        runs: c.runs,
        duration_s: c.overrides.duration_s,
        shard: opts.shard,
        campaign_file: c.origin.clone(),
    };
    let _lock = prepare_dir(&opts.out, &manifest)?;
    let (mut journal, done) = Journal::open(c, &opts.out)?;
    let mut records: BTreeMap<u64, RunRecord> = BTreeMap::new();
    for r in done {
        let run = r.plan.run;
        if !opts.shard.holds(run) || records.insert(run, r).is_some() {
            return Err(CampaignError::BadInput(format!(
                "{}: run {run} is not this shard's or appears twice",
                opts.out.join(JOURNAL_CSV).display(),
            )));
        }
    }
    let pending: Vec<u64> = mine
        .iter()
        .copied()
        .filter(|r| !records.contains_key(r))
        .collect();
    let (mut jobs, mut jobs_reason) = jobs(opts.jobs);
    if !records.is_empty() {
        shared_types::errln!(
            "campaign: resuming in {}: {} of {} runs done",
            opts.out.display(),
            records.len(),
            mine.len()
        );
    }
    let bar = progress_bar(opts.progress, mine.len() as u64, records.len() as u64);
    let mut append =
        |rec: RunRecord, records: &mut BTreeMap<u64, RunRecord>| -> Result<(), CampaignError> {
            journal.append(c, &rec)?;
            records.insert(rec.plan.run, rec);
            bar.inc(1);
            Ok(())
        };
    // The first runs alone: the single-run speed the pool is measured against.
    let calibration = CALIBRATION_RUNS.min(pending.len().saturating_sub(jobs));
    let mut single_run_s = Vec::new();
    for &r in &pending[..calibration] {
        let began = Instant::now();
        let rec = simulate(c, r)?;
        single_run_s.push(began.elapsed().as_secs_f64());
        append(rec, &mut records)?;
    }
    let pool = &pending[calibration..];
    if !single_run_s.is_empty() {
        let expected_s =
            crate::stats::median(&single_run_s) * pool.len() as f64 / jobs.max(1) as f64;
        if expected_s > LONG_CAMPAIGN_S {
            shared_types::errln!(
                "campaign: {} runs to go at {:.3} s each on {jobs} worker(s): about {} of wall time; Ctrl-C stops it, and the same command resumes it",
                pool.len(),
                crate::stats::median(&single_run_s),
                human_duration(expected_s)
            );
        }
    }
    let next = AtomicUsize::new(0);
    let began = Instant::now();
    let mut failure = None;
    std::thread::scope(|s| {
        let (tx, rx) = std::sync::mpsc::channel::<Result<RunRecord, CampaignError>>();
        let wanted = jobs.min(pool.len());
        let mut started = 0;
        for _ in 0..wanted {
            let tx = tx.clone();
            let next = &next;
            let worker = std::thread::Builder::new().spawn_scoped(s, move || loop {
                if stop.load(Ordering::Relaxed) {
                    break;
                }
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(&r) = pool.get(i) else { break };
                if tx.send(simulate(c, r)).is_err() {
                    break;
                }
            });
            match worker {
                Ok(_) => started += 1,
                // A process limit (ulimit -u, a container's pids.max): fewer workers, said.
                Err(e) if started > 0 => {
                    jobs_reason = format!(
                        "{jobs_reason}; the system started only {started} of {wanted} worker threads ({e})"
                    );
                    jobs = started;
                    break;
                }
                Err(e) => {
                    failure = Some(CampaignError::Spawn(e));
                    break;
                }
            }
        }
        drop(tx);
        for result in rx {
            match result.and_then(|rec| append(rec, &mut records)) {
                Ok(()) => {}
                Err(e) => {
                    // The workers stop at their next run; what finished stays journalled.
                    next.store(pool.len(), Ordering::Relaxed);
                    failure.get_or_insert(e);
                }
            }
        }
    });
    let pool_wall_s = began.elapsed().as_secs_f64();
    bar.finish_and_clear();
    if let Some(e) = failure {
        return Err(e);
    }
    if records.len() < mine.len() {
        return Err(CampaignError::Interrupted {
            done: records.len() as u64,
            total: mine.len() as u64,
        });
    }
    // The same runs alone again after the pool: the host's speed drifts on a shared machine,
    // so the single-run time is taken on both sides of the pool; and a rerun must give the
    // same record (the loop is deterministic).
    if !pool.is_empty() {
        for &r in &pending[..calibration.min(RECHECK_RUNS)] {
            let began = Instant::now();
            let again = simulate(c, r)?;
            single_run_s.push(began.elapsed().as_secs_f64());
            if records.get(&r) != Some(&again) {
                return Err(CampaignError::Rerun { run: r });
            }
        }
    }
    let speed = (!pool.is_empty() && !single_run_s.is_empty()).then(|| {
        let single = crate::stats::median(&single_run_s);
        let runs_per_s = pool.len() as f64 / pool_wall_s;
        let ideal = jobs.min(pool.len()) as f64 / single;
        Speed {
            jobs,
            jobs_reason,
            single_run_s,
            pool_runs: pool.len() as u64,
            pool_wall_s,
            runs_per_s,
            ideal_runs_per_s: ideal,
            efficiency: runs_per_s / ideal,
        }
    });
    let checked = check_processes(c, opts, &mine, &records, stop)?;
    finish(
        c,
        &opts.out,
        manifest,
        records,
        mine.len() as u64,
        speed,
        checked,
    )
}

/// Runs from which a campaign says that it checks its sessions before any starts.
const LARGE_CAMPAIGN: usize = 100_000;

/// Expected wall time (s) from which a campaign says how long it will take.
const LONG_CAMPAIGN_S: f64 = 600.0;

/// `s` seconds as hours and minutes, or minutes and seconds.
fn human_duration(s: f64) -> String {
    let total = s.round() as u64;
    match total {
        t if t >= 3600 => format!("{} h {:02} min", t / 3600, (t % 3600) / 60),
        t => format!("{} min {:02} s", t / 60, t % 60),
    }
}

fn progress_bar(show: bool, total: u64, done: u64) -> indicatif::ProgressBar {
    if !show {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "campaign [{bar:40}] {pos}/{len} runs, {per_sec}, ETA {eta}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_position(done);
    bar.reset_eta();
    bar
}

/// Run r in this process.
fn simulate(c: &Campaign, run: u64) -> Result<RunRecord, CampaignError> {
    let plan = c.plan(run);
    let cfg = c.session(&plan)?;
    let (session, end) = crate::inprocess::run_to_end(&cfg);
    Ok(RunRecord::new(
        plan,
        &session.figures(),
        session.cycle(),
        end.is_err(),
        c.settings.tracks_max_error_rad,
    ))
}

/// The runs of this shard that also go through the real processes, each checked equal to its
/// in-process figures; a diverged run has no multi-process figures to compare and is skipped.
fn check_processes(
    c: &Campaign,
    opts: &Options,
    mine: &[u64],
    records: &BTreeMap<u64, RunRecord>,
    stop: &AtomicBool,
) -> Result<Vec<u64>, CampaignError> {
    let every = c.settings.check_processes_every;
    let chosen: Vec<u64> = mine
        .iter()
        .copied()
        .filter(|&r| opts.processes || (every > 0 && r % every == 0))
        .filter(|r| {
            records
                .get(r)
                .is_some_and(|rec| rec.verdict != record::Verdict::Diverged)
        })
        .collect();
    let mut checked = Vec::new();
    for (i, &r) in chosen.iter().enumerate() {
        if stop.load(Ordering::Relaxed) {
            return Err(CampaignError::Interrupted {
                done: mine.len() as u64,
                total: mine.len() as u64,
            });
        }
        if opts.progress {
            shared_types::errln!(
                "campaign: checking run {r} through the processes ({} of {})",
                i + 1,
                chosen.len()
            );
        }
        let plan = c.plan(r);
        let mut cfg = c.session(&plan)?;
        // The check compares with the in-process loop on this host: no link, every joint here.
        cfg.link = shared_types::config::LinkConfig::default();
        let dir = opts.out.join(PROCESSES_DIR).join(format!("run-{r:07}"));
        let _ = std::fs::remove_dir_all(&dir);
        let outcome = run_session(&cfg, Some(dir.clone()), false, stop)
            .map_err(|source| CampaignError::Processes { run: r, source })?;
        let (session, _) = crate::inprocess::run_to_end(&cfg);
        let ours = session.figures();
        for (j, joint) in outcome.summary.joints.iter().enumerate() {
            if joint.figures != ours[j] {
                return Err(CampaignError::Mismatch {
                    run: r,
                    detail: format!(
                        "joint {}: processes {:?}, in-process {:?}",
                        j + 1,
                        joint.figures,
                        ours[j]
                    ),
                    dir,
                });
            }
        }
        std::fs::remove_dir_all(&dir).map_err(io_err(&dir))?;
        checked.push(r);
    }
    let parent = opts.out.join(PROCESSES_DIR);
    let _ = std::fs::remove_dir(&parent);
    Ok(checked)
}

/// Writes `campaign.csv`, the analysis and `campaign.json` for the records of `dir`.
fn finish(
    c: &Campaign,
    dir: &Path,
    manifest: Manifest,
    records: BTreeMap<u64, RunRecord>,
    planned: u64,
    speed: Option<Speed>,
    processes_checked: Vec<u64>,
) -> Result<Outcome, CampaignError> {
    let rows: Vec<RunRecord> = records.into_values().collect();
    let csv = dir.join(CAMPAIGN_CSV);
    write_rows(c, &csv, &rows)?;
    let mut results = Results {
        runs_done: rows.len() as u64,
        runs_planned: planned,
        speed,
        processes_checked,
        cells: analysis::cell_stats(c, &rows),
        files: vec![CAMPAIGN_CSV.into()],
        manifest,
    };
    results
        .files
        .extend(analysis::write(c, &rows, &results, dir)?);
    let path = dir.join(CAMPAIGN_JSON);
    std::fs::write(
        &path,
        serde_json::to_string_pretty(&results).unwrap_or_default(),
    )
    .map_err(io_err(&path))?;
    Ok(Outcome {
        results,
        dir: dir.to_path_buf(),
    })
}

/// `supervisor campaign merge`: the shards' rows into one directory, exactly the
/// `campaign.csv` one machine would have written, and its analysis.
pub fn merge(dirs: &[PathBuf], out: &Path) -> Result<Outcome, CampaignError> {
    let mut first: Option<(Manifest, Campaign)> = None;
    let mut records: BTreeMap<u64, RunRecord> = BTreeMap::new();
    for dir in dirs {
        let manifest = Manifest::read(dir)?.ok_or_else(|| {
            CampaignError::BadInput(format!(
                "{}: no {MANIFEST_JSON}: not a campaign directory",
                dir.display()
            ))
        })?;
        let campaign = match &first {
            Some((m, c)) if m.same_campaign(&manifest) => c.clone(),
            Some(_) => {
                return Err(CampaignError::BadInput(format!(
                    "{}: another campaign than {} (file, runs, duration or version differ)",
                    dir.display(),
                    dirs[0].display()
                )))
            }
            // Named as the shard's campaign was, or by the shard's directory for a manifest
            // from before the name was kept.
            None if manifest.campaign_file.is_empty() => {
                manifest.campaign(&dir.display().to_string())?
            }
            None => manifest.campaign(&manifest.campaign_file)?,
        };
        let (rows, _) = read_rows(&campaign, &dir.join(JOURNAL_CSV))?;
        for r in rows {
            if !manifest.shard.holds(r.plan.run) {
                return Err(CampaignError::BadInput(format!(
                    "{}: run {} is not shard {}/{}'s",
                    dir.display(),
                    r.plan.run,
                    manifest.shard.index,
                    manifest.shard.count
                )));
            }
            if let Some(old) = records.get(&r.plan.run) {
                if *old != r {
                    return Err(CampaignError::BadInput(format!(
                        "{}: run {} differs from the same run in another directory",
                        dir.display(),
                        r.plan.run
                    )));
                }
            }
            records.insert(r.plan.run, r);
        }
        if first.is_none() {
            first = Some((manifest, campaign));
        }
    }
    let Some((manifest, campaign)) = first else {
        return Err(CampaignError::BadInput(
            "campaign merge: give at least one directory".into(),
        ));
    };
    let missing: Vec<u64> = (0..campaign.runs)
        .filter(|r| !records.contains_key(r))
        .collect();
    if let Some(m) = missing.first() {
        return Err(CampaignError::BadInput(format!(
            "campaign merge: {} of {} runs are missing (first: run {m}); is a shard unfinished or left out?",
            missing.len(),
            campaign.runs
        )));
    }
    let manifest = Manifest {
        shard: Shard::WHOLE,
        ..manifest
    };
    prepare_dir(out, &manifest)?;
    let journal = out.join(JOURNAL_CSV);
    write_rows(&campaign, &journal, records.values())?;
    finish(
        &campaign,
        out,
        manifest,
        records,
        campaign.runs,
        None,
        Vec::new(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env<'a>(vars: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |k| {
            vars.iter()
                .find(|(n, _)| *n == k)
                .map(|(_, v)| v.to_string())
        }
    }

    #[test]
    fn shards_come_from_the_flag_or_the_scheduler() {
        assert_eq!(Shard::parse(None, env(&[])), Ok(Shard::WHOLE));
        assert_eq!(
            Shard::parse(Some("1/4"), env(&[])),
            Ok(Shard { index: 1, count: 4 })
        );
        let slurm = [
            ("SLURM_ARRAY_TASK_ID", "3"),
            ("SLURM_ARRAY_TASK_MIN", "1"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
        ];
        assert_eq!(
            Shard::parse(None, env(&slurm)),
            Ok(Shard { index: 2, count: 4 })
        );
        assert_eq!(
            Shard::parse(Some("/8"), env(&slurm)),
            Ok(Shard { index: 2, count: 8 })
        );
        let k8s = [("JOB_COMPLETION_INDEX", "5")];
        assert_eq!(
            Shard::parse(Some("/6"), env(&k8s)),
            Ok(Shard { index: 5, count: 6 })
        );
        assert!(Shard::parse(None, env(&k8s))
            .unwrap_err()
            .contains("--shard /N"));
        // Slurm without its count names Slurm's variable, and an id below the array's first
        // is no task of it (it became shard 0).
        let e = Shard::parse(None, env(&[("SLURM_ARRAY_TASK_ID", "3")])).expect_err("no count");
        assert!(
            e.contains("SLURM_ARRAY_TASK_COUNT") && !e.contains("JOB_COMPLETION_INDEX"),
            "{e}"
        );
        let below = [
            ("SLURM_ARRAY_TASK_ID", "0"),
            ("SLURM_ARRAY_TASK_MIN", "1"),
            ("SLURM_ARRAY_TASK_COUNT", "4"),
        ];
        let e = Shard::parse(None, env(&below)).expect_err("below the first task");
        assert!(e.contains("below SLURM_ARRAY_TASK_MIN = 1"), "{e}");
        for bad in ["4/4", "1/0", "x/2", "3", "/2"] {
            let e = Shard::parse(Some(bad), env(&[])).expect_err(bad);
            assert!(e.contains("--shard"), "{bad}: {e}");
        }
        let shards: Vec<Shard> = (0..3).map(|index| Shard { index, count: 3 }).collect();
        for r in 0..30 {
            assert_eq!(shards.iter().filter(|s| s.holds(r)).count(), 1);
        }
    }
}
