//! One run's result as a row of `campaign.csv`, the columns a function of the campaign, and
//! the journal of finished runs that makes a campaign resumable.

use super::spec::{Campaign, RunPlan};
use serde::{Deserialize, Serialize};
use shared_types::run_dir::JointFigures;
use shared_types::JOINTS;
use std::path::{Path, PathBuf};

/// The result table, one row per run, sorted by run.
pub const CAMPAIGN_CSV: &str = "campaign.csv";
/// Rows in the order runs finished, appended as each ends: what a resume reads.
pub const JOURNAL_CSV: &str = "runs.csv";

/// What a run did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// Within `tracks_max_error_rad` on every joint, no limit cycle.
    Tracks,
    /// Stable and unsaturated, but some joint's max |e| beyond `tracks_max_error_rad`.
    OffTrack,
    /// Some joint saturated on more than 1 % of its commands: at +/-u_max, not tracking.
    LimitCycle,
    /// The state left the finite numbers.
    Diverged,
}

impl Verdict {
    /// The name in `campaign.csv`.
    pub fn name(self) -> &'static str {
        match self {
            Verdict::Tracks => "tracks",
            Verdict::OffTrack => "off_track",
            Verdict::LimitCycle => "limit_cycle",
            Verdict::Diverged => "diverged",
        }
    }

    fn parse(text: &str) -> Option<Self> {
        [
            Verdict::Tracks,
            Verdict::OffTrack,
            Verdict::LimitCycle,
            Verdict::Diverged,
        ]
        .into_iter()
        .find(|v| v.name() == text)
    }
}

/// One joint's figures in a campaign row.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointMetrics {
    /// max |e| over the samples (rad).
    pub max_abs_error_rad: f64,
    /// Time mean of |e| (rad).
    pub mean_abs_error_rad: f64,
    /// max |F - F^| on the integration grid (V).
    pub max_abs_estimation_error_v: f64,
    /// Share of the commands at +/-u_max.
    pub saturated_share: f64,
    /// max |v| (V).
    pub max_abs_voltage_v: f64,
}

const JOINT_COLUMNS: [&str; 5] = [
    "max_abs_error_rad",
    "mean_abs_error_rad",
    "max_abs_estimation_error_v",
    "saturated_share",
    "max_abs_voltage_v",
];

impl JointMetrics {
    fn values(&self) -> [f64; 5] {
        [
            self.max_abs_error_rad,
            self.mean_abs_error_rad,
            self.max_abs_estimation_error_v,
            self.saturated_share,
            self.max_abs_voltage_v,
        ]
    }

    fn from_values(v: [f64; 5]) -> Self {
        Self {
            max_abs_error_rad: v[0],
            mean_abs_error_rad: v[1],
            max_abs_estimation_error_v: v[2],
            saturated_share: v[3],
            max_abs_voltage_v: v[4],
        }
    }
}

/// One finished run.
#[derive(Debug, Clone, PartialEq)]
pub struct RunRecord {
    /// Which run, and what it drew.
    pub plan: RunPlan,
    /// What it did.
    pub verdict: Verdict,
    /// Per joint.
    pub joints: [JointMetrics; JOINTS],
    /// Cycles that ran (fewer than N when it diverged).
    pub cycles_run: u64,
}

impl RunRecord {
    /// The record of a run from the plant's figures.
    pub fn new(
        plan: RunPlan,
        figures: &[JointFigures; JOINTS],
        cycles_run: u64,
        diverged: bool,
        tracks_max_error_rad: f64,
    ) -> Self {
        let joints = figures.map(|f| JointMetrics {
            max_abs_error_rad: f.max_abs_error_rad,
            mean_abs_error_rad: f.mean_abs_error_rad,
            max_abs_estimation_error_v: f.max_abs_estimation_error_v,
            saturated_share: f.saturated_share(cycles_run),
            max_abs_voltage_v: f.max_abs_voltage_v,
        });
        let verdict = if diverged {
            Verdict::Diverged
        } else {
            verdict_of(&joints, tracks_max_error_rad)
        };
        Self {
            plan,
            verdict,
            joints,
            cycles_run,
        }
    }

    /// The worst joint's max |e| (rad); a diverged run is the worst of all.
    pub fn max_abs_error_rad(&self) -> f64 {
        if self.verdict == Verdict::Diverged {
            return f64::INFINITY;
        }
        self.joints
            .iter()
            .map(|j| j.max_abs_error_rad)
            .fold(0.0, f64::max)
    }
}

/// The verdict of a run that did not diverge, from its joints' metrics: a journal row's
/// verdict must be this, so that an edited one is found.
fn verdict_of(joints: &[JointMetrics; JOINTS], tracks_max_error_rad: f64) -> Verdict {
    if joints
        .iter()
        .any(|j| j.saturated_share > shared_types::run_dir::LIMIT_CYCLE_SHARE)
    {
        Verdict::LimitCycle
    } else if joints
        .iter()
        .all(|j| j.max_abs_error_rad <= tracks_max_error_rad)
    {
        Verdict::Tracks
    } else {
        Verdict::OffTrack
    }
}

/// The header of `campaign.csv` for `c`.
pub fn header(c: &Campaign) -> Vec<String> {
    let mut h: Vec<String> = ["run", "cell", "sample"].map(String::from).to_vec();
    h.extend(c.grid.iter().map(|g| g.key.to_string()));
    h.extend(c.dims.iter().map(|d| d.key.to_string()));
    h.push("verdict".into());
    h.push("max_abs_error_rad".into());
    for j in 1..=JOINTS {
        h.extend(JOINT_COLUMNS.iter().map(|name| format!("j{j}_{name}")));
    }
    h.push("cycles_run".into());
    h
}

/// A record as a row under [`header`]. Floats are written shortest-exact, so a row read back
/// is the same record bit for bit.
pub fn row(c: &Campaign, r: &RunRecord) -> Vec<String> {
    let mut v = vec![
        r.plan.run.to_string(),
        r.plan.cell.to_string(),
        r.plan.sample.to_string(),
    ];
    v.extend(
        c.grid
            .iter()
            .zip(&r.plan.grid)
            .map(|(g, &i)| g.labels[i].clone()),
    );
    v.extend(r.plan.params.iter().map(|x| x.to_string()));
    v.push(r.verdict.name().into());
    v.push(r.max_abs_error_rad().to_string());
    for j in &r.joints {
        v.extend(j.values().iter().map(|x| x.to_string()));
    }
    v.push(r.cycles_run.to_string());
    v
}

/// Why a file of rows could not be used.
#[derive(Debug, thiserror::Error)]
pub enum RowsError {
    /// Writing failed (a full disk, say): the input was fine, so not bad input.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
    /// The file is not a regular file or is larger than this campaign's rows can be.
    #[error(transparent)]
    Read(#[from] shared_types::input::ReadError),
    /// The file is not this campaign's rows.
    #[error("{}: line {line}: {message}", path.display())]
    Bad {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: u64,
        /// What is wrong.
        message: String,
    },
}

/// The most bytes a file of `c`'s rows holds: a header and a row per run, every field at
/// most [`MAX_NUMBER_BYTES`] long with its comma, or a grid's longest label; a FIFO, a device or a larger file is refused
/// before it is read, so a stray `/dev/zero` cannot fill the memory.
fn rows_cap(c: &Campaign) -> shared_types::input::FileCap {
    let columns = header(c).len() as u64;
    // A label is quoted with its quotes doubled at worst.
    let labels: u64 = c
        .grid
        .iter()
        .map(|g| {
            g.labels
                .iter()
                .map(|l| 2 * l.len() as u64 + 2)
                .max()
                .unwrap_or(0)
        })
        .sum();
    let row = columns * MAX_NUMBER_BYTES + labels;
    shared_types::input::FileCap {
        what: "file of campaign rows",
        max_bytes: c.runs.saturating_add(1).saturating_mul(row),
    }
}

/// The longest field a row holds but a label: an f64 in Rust's shortest form
/// ("-1.2345678901234567e-300", 24 bytes) or a column's name, with room to spare.
const MAX_NUMBER_BYTES: u64 = 64;

/// Reads the rows of `path` (a journal or a `campaign.csv`) back into records. A last line
/// without its newline is what a kill mid-write leaves; it is dropped, and `complete` says
/// how many bytes of the file are whole rows.
pub fn read_rows(c: &Campaign, path: &Path) -> Result<(Vec<RunRecord>, u64), RowsError> {
    let bytes = shared_types::input::read_bytes(path, rows_cap(c))?;
    let complete = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    let bad = |line: u64, message: String| RowsError::Bad {
        path: path.to_path_buf(),
        line,
        message,
    };
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .from_reader(&bytes[..complete]);
    let expected = header(c);
    let found = reader
        .headers()
        .map_err(|e| bad(1, e.to_string()))?
        .iter()
        .map(String::from)
        .collect::<Vec<_>>();
    if complete > 0 && found != expected {
        return Err(bad(
            1,
            "its columns are not this campaign's (another campaign, or another version of the stack wrote it)".into(),
        ));
    }
    let mut out = Vec::new();
    for (i, rec) in reader.records().enumerate() {
        let line = i as u64 + 2;
        let rec = rec.map_err(|e| bad(line, e.to_string()))?;
        out.push(parse_row(c, &rec).map_err(|m| bad(line, m))?);
    }
    Ok((out, complete as u64))
}

fn parse_row(c: &Campaign, rec: &csv::StringRecord) -> Result<RunRecord, String> {
    let mut fields = rec.iter();
    let mut next = |what: &str| fields.next().ok_or_else(|| format!("no {what}"));
    let int = |s: &str, what: &str| {
        s.parse::<u64>()
            .map_err(|_| format!("{what} = {s:?} is not a whole number"))
    };
    let float = |s: &str, what: &str| {
        s.parse::<f64>()
            .map_err(|_| format!("{what} = {s:?} is not a number"))
    };
    let run = int(next("run")?, "run")?;
    if run >= c.runs {
        return Err(format!(
            "run {run} is beyond this campaign's {} runs",
            c.runs
        ));
    }
    let cell = int(next("cell")?, "cell")?;
    let sample = int(next("sample")?, "sample")?;
    let mut grid = Vec::new();
    for g in &c.grid {
        let label = next(&g.key.to_string())?;
        grid.push(
            g.labels
                .iter()
                .position(|l| l == label)
                .ok_or_else(|| format!("{} = {label:?} is not one of the grid's values", g.key))?,
        );
    }
    let mut params = Vec::new();
    for d in &c.dims {
        let key = d.key.to_string();
        params.push(float(next(&key)?, &key)?);
    }
    let plan = RunPlan {
        run,
        cell,
        sample,
        grid,
        params,
    };
    let expected = c.plan(run);
    if plan.cell != expected.cell
        || plan.sample != expected.sample
        || plan.grid != expected.grid
        || plan
            .params
            .iter()
            .map(|x| x.to_bits())
            .ne(expected.params.iter().map(|x| x.to_bits()))
    {
        return Err(format!("run {run}'s parameters are not what this campaign draws for it (was the campaign file changed?)"));
    }
    let verdict = next("verdict")?;
    let verdict =
        Verdict::parse(verdict).ok_or_else(|| format!("verdict = {verdict:?} is not a verdict"))?;
    next("max_abs_error_rad")?;
    let mut joints = [JointMetrics::default(); JOINTS];
    for (j, m) in joints.iter_mut().enumerate() {
        let mut v = [0.0; 5];
        for (k, x) in v.iter_mut().enumerate() {
            let what = format!("j{}_{}", j + 1, JOINT_COLUMNS[k]);
            *x = float(next(&what)?, &what)?;
        }
        *m = JointMetrics::from_values(v);
    }
    let cycles_run = int(next("cycles_run")?, "cycles_run")?;
    let measured = verdict_of(&joints, c.settings.tracks_max_error_rad);
    if verdict != Verdict::Diverged && verdict != measured {
        return Err(format!(
            "run {run}'s verdict = {} disagrees with its own metrics, which say {} (was the file edited?)",
            verdict.name(),
            measured.name()
        ));
    }
    Ok(RunRecord {
        plan,
        verdict,
        joints,
        cycles_run,
    })
}

/// Writes `rows` with the header to `path` (replacing it).
pub fn write_rows<'a>(
    c: &Campaign,
    path: &Path,
    rows: impl IntoIterator<Item = &'a RunRecord>,
) -> Result<(), RowsError> {
    let io = |source: csv::Error| RowsError::Io {
        path: path.to_path_buf(),
        source: source.into(),
    };
    let mut w = csv::Writer::from_path(path).map_err(io)?;
    w.write_record(header(c)).map_err(io)?;
    for r in rows {
        w.write_record(row(c, r)).map_err(io)?;
    }
    w.flush().map_err(|source| RowsError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// The journal: `runs.csv`, one row appended and flushed per finished run.
pub struct Journal {
    writer: csv::Writer<std::fs::File>,
    path: PathBuf,
}

impl Journal {
    /// Opens the journal of `dir`, returning the runs it already holds. A torn last row is cut
    /// off, so the run it was is done again.
    pub fn open(c: &Campaign, dir: &Path) -> Result<(Self, Vec<RunRecord>), RowsError> {
        let path = dir.join(JOURNAL_CSV);
        let io = |source| RowsError::Io {
            path: path.clone(),
            source,
        };
        let (done, complete) = if path.exists() {
            read_rows(c, &path)?
        } else {
            (Vec::new(), 0)
        };
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(io)?;
        file.set_len(complete).map_err(io)?;
        let mut writer = csv::WriterBuilder::new()
            .has_headers(false)
            .from_writer(file);
        if complete == 0 {
            writer.write_record(header(c)).map_err(|e| io(e.into()))?;
            writer.flush().map_err(io)?;
        }
        Ok((Self { writer, path }, done))
    }

    /// Appends one run and flushes it to the file.
    pub fn append(&mut self, c: &Campaign, r: &RunRecord) -> Result<(), RowsError> {
        let io = |source| RowsError::Io {
            path: self.path.clone(),
            source,
        };
        self.writer
            .write_record(row(c, r))
            .map_err(|e| io(e.into()))?;
        self.writer.flush().map_err(io)
    }
}
