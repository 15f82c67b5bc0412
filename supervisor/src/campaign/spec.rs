//! The campaign file: a base session, the distributions its numeric keys are drawn from, and
//! the grids it is crossed with; resolved into the plan of every run.
//!
//! Run r is grid cell `r % cells` with sample `r / cells`, so any prefix of the runs covers
//! the cells evenly and every cell sees the same perturbed plants (common random numbers,
//! which makes the controllers' comparison paired). Its parameters are a function of the
//! seed, r and (for a Latin hypercube, whose strata depend on how many samples there are)
//! the campaign's run count.

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use shared_types::config::{Mode, ReferenceSource};
use shared_types::input::{elide, read_text, FileCap, ReadError, SESSION_FILE};
use shared_types::{ConfigError, SessionConfig};
use statrs::distribution::{ContinuousCDF, Normal};
use std::fmt;
use std::path::Path;

/// A campaign file: a base session plus its dimensions, a few KiB; 1 MiB bounds a mistake.
pub const CAMPAIGN_FILE: FileCap = FileCap {
    what: "campaign file",
    max_bytes: 1 << 20,
};

/// Most runs one campaign may plan.
pub const MAX_RUNS: u64 = 10_000_000;

/// What the user reads in an error: what a campaign file says, where, and why it is refused.
#[derive(Debug, thiserror::Error)]
pub enum SpecError {
    /// The file could not be read.
    #[error(transparent)]
    Read(#[from] ReadError),
    /// Not TOML, or not the schema.
    #[error("campaign file {origin}: {message}")]
    Parse {
        /// The file.
        origin: String,
        /// The parser's message.
        message: String,
    },
    /// A key of the campaign file breaks a rule.
    #[error("campaign file {origin}: invalid {key} = {value}: {rule}")]
    Invalid {
        /// The file.
        origin: String,
        /// Dotted path in the campaign file, e.g. `vary[1].uniform`.
        key: String,
        /// The value, elided if long.
        value: String,
        /// The rule.
        rule: String,
    },
    /// The base session, or the session of one run, is not a valid session.
    #[error("campaign file {origin}: {what}: {source}")]
    Session {
        /// The file.
        origin: String,
        /// `[base]`, or which run and what it set.
        what: String,
        /// The session's own error, naming the key.
        #[source]
        source: ConfigError,
    },
}

/// How the distributions are sampled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sampling {
    /// Independent draws per run.
    MonteCarlo,
    /// One draw in each of `samples` equal-probability strata of every dimension, the strata
    /// paired at random: an even cover of the space with few runs.
    #[default]
    LatinHypercube,
}

impl Sampling {
    /// The name the campaign file uses.
    pub fn name(self) -> &'static str {
        match self {
            Sampling::MonteCarlo => "monte_carlo",
            Sampling::LatinHypercube => "latin_hypercube",
        }
    }
}

/// `[campaign]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Settings {
    /// Seed of every draw.
    pub seed: u64,
    /// Runs in all (grid cells times samples, interleaved); `--runs` overrides it.
    pub runs: Option<u64>,
    /// Monte Carlo or Latin hypercube.
    pub sampling: Sampling,
    /// Simulated duration of every run (s); unset, the base session's. `--duration-s`
    /// overrides it.
    pub duration_s: Option<f64>,
    /// Every this many runs (run 0, N, 2N, ...), a run also goes through the real plant and
    /// controller processes in lockstep, and must give the same figures bit for bit; 0 never.
    pub check_processes_every: u64,
    /// A run tracks when it neither diverges nor limit-cycles and every joint's max |e| stays
    /// within this (rad).
    pub tracks_max_error_rad: f64,
    /// A session file whose keys the `[base]` table's override, relative to the campaign file.
    pub base_file: Option<String>,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            seed: 1,
            runs: None,
            sampling: Sampling::default(),
            duration_s: None,
            check_processes_every: 100,
            tracks_max_error_rad: 1e-3,
            base_file: None,
        }
    }
}

/// One `[[vary]]`: a numeric session key and the one distribution it is drawn from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawVary {
    key: String,
    uniform_percent: Option<f64>,
    uniform: Option<[f64; 2]>,
    normal_percent: Option<f64>,
    normal: Option<[f64; 2]>,
    log_uniform: Option<[f64; 2]>,
    list: Option<Vec<f64>>,
}

/// One `[[grid]]`: a session key and the values the campaign crosses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawGrid {
    key: String,
    values: Vec<toml::Value>,
    labels: Option<Vec<String>>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    #[serde(default)]
    campaign: Settings,
    #[serde(default)]
    base: toml::Table,
    #[serde(default)]
    vary: Vec<RawVary>,
    #[serde(default)]
    grid: Vec<RawGrid>,
}

/// One step of a session key's path: a table key or an array index.
#[derive(Debug, Clone, PartialEq)]
enum Segment {
    Key(String),
    Index(usize),
}

/// A session key as a campaign names it: `controller.nafc.gamma`, `plant.motors.gear_ratio[1]`,
/// `fault[0].volts`.
#[derive(Debug, Clone, PartialEq)]
pub struct KeyPath {
    text: String,
    segments: Vec<Segment>,
}

impl fmt::Display for KeyPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.text)
    }
}

impl KeyPath {
    fn parse(text: &str) -> Option<Self> {
        let mut segments = Vec::new();
        for part in text.split('.') {
            let (name, mut rest) = part.split_once('[').map_or((part, ""), |(n, r)| (n, r));
            if name.is_empty() || !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
                return None;
            }
            segments.push(Segment::Key(name.to_string()));
            while !rest.is_empty() {
                let (index, after) = rest.split_once(']')?;
                segments.push(Segment::Index(index.parse().ok()?));
                rest = match after {
                    "" => "",
                    a => a.strip_prefix('[')?,
                };
            }
        }
        Some(Self {
            text: text.to_string(),
            segments,
        })
    }

    /// Whether setting one of the two keys sets (part of) the other: one is the other or a
    /// table or array that holds it.
    fn overlaps(&self, other: &KeyPath) -> bool {
        let n = self.segments.len().min(other.segments.len());
        self.segments[..n] == other.segments[..n]
    }

    fn child(&self, index: usize) -> Self {
        let mut segments = self.segments.clone();
        segments.push(Segment::Index(index));
        Self {
            text: format!("{}[{index}]", self.text),
            segments,
        }
    }

    fn get<'a>(&self, mut v: &'a toml::Value) -> Option<&'a toml::Value> {
        for s in &self.segments {
            v = match s {
                Segment::Key(k) => v.as_table()?.get(k)?,
                Segment::Index(i) => v.as_array()?.get(*i)?,
            };
        }
        Some(v)
    }

    fn get_mut<'a>(&self, mut v: &'a mut toml::Value) -> Option<&'a mut toml::Value> {
        for s in &self.segments {
            v = match s {
                Segment::Key(k) => v.as_table_mut()?.get_mut(k)?,
                Segment::Index(i) => v.as_array_mut()?.get_mut(*i)?,
            };
        }
        Some(v)
    }

    /// Sets the key, which must exist in `v` (the full session); a top-level key may be new
    /// (a grid may set `fault` on a base without faults).
    fn set(&self, v: &mut toml::Value, value: toml::Value) -> bool {
        if let [Segment::Key(k)] = self.segments.as_slice() {
            if let Some(t) = v.as_table_mut() {
                t.insert(k.clone(), value);
                return true;
            }
        }
        match self.get_mut(v) {
            Some(slot) => {
                *slot = value;
                true
            }
            None => false,
        }
    }
}

/// A distribution a dimension is drawn from, as a map from a uniform u in (0, 1).
#[derive(Debug, Clone, PartialEq)]
pub enum Distribution {
    /// Uniform on [lo, hi].
    Uniform {
        /// Low end.
        lo: f64,
        /// High end.
        hi: f64,
    },
    /// Gaussian.
    Normal {
        /// Mean.
        mean: f64,
        /// Standard deviation.
        sd: f64,
    },
    /// Uniform in log on [lo, hi], lo > 0.
    LogUniform {
        /// Low end.
        lo: f64,
        /// High end.
        hi: f64,
    },
    /// One of these, equally likely.
    List(Vec<f64>),
}

impl Distribution {
    /// The value at quantile `u` in (0, 1).
    pub fn at(&self, u: f64) -> f64 {
        match self {
            Distribution::Uniform { lo, hi } => lo + u * (hi - lo),
            Distribution::Normal { mean, sd } => match Normal::new(*mean, *sd) {
                Ok(n) => n.inverse_cdf(u),
                Err(_) => *mean,
            },
            Distribution::LogUniform { lo, hi } => (lo.ln() + u * (hi.ln() - lo.ln())).exp(),
            Distribution::List(values) => {
                values[((u * values.len() as f64) as usize).min(values.len() - 1)]
            }
        }
    }
}

/// One scalar the campaign draws: a session key (an element of an array key) and its law.
#[derive(Debug, Clone, PartialEq)]
pub struct Dimension {
    /// The session key.
    pub key: KeyPath,
    /// Its distribution.
    pub law: Distribution,
}

/// One axis of the grid.
#[derive(Debug, Clone, PartialEq)]
pub struct GridAxis {
    /// The session key it sets.
    pub key: KeyPath,
    /// The values it takes.
    pub values: Vec<toml::Value>,
    /// How each value is named in tables and files.
    pub labels: Vec<String>,
}

impl GridAxis {
    /// The values as numbers, when all are numbers (a stability map's axis).
    pub fn numbers(&self) -> Option<Vec<f64>> {
        self.values.iter().map(number_of).collect()
    }
}

fn number_of(v: &toml::Value) -> Option<f64> {
    match v {
        toml::Value::Float(x) => Some(*x),
        toml::Value::Integer(i) => Some(*i as f64),
        _ => None,
    }
}

/// What run r is: its cell, its sample and the values it draws.
#[derive(Debug, Clone, PartialEq)]
pub struct RunPlan {
    /// Run index.
    pub run: u64,
    /// Grid cell (row-major over the grid axes, the first slowest).
    pub cell: u64,
    /// Sample index within the cell.
    pub sample: u64,
    /// Index of each grid axis's value.
    pub grid: Vec<usize>,
    /// The value of each dimension.
    pub params: Vec<f64>,
}

/// A campaign resolved: the base session, the dimensions and the grid, the run count.
#[derive(Debug, Clone)]
pub struct Campaign {
    /// Where it came from (for messages).
    pub origin: String,
    /// The campaign file's text, as read.
    pub text: String,
    /// `[campaign]`.
    pub settings: Settings,
    /// The base session, every key filled in, in lockstep, at the campaign's duration.
    pub base: SessionConfig,
    base_value: toml::Value,
    /// What is drawn.
    pub dims: Vec<Dimension>,
    /// What is crossed.
    pub grid: Vec<GridAxis>,
    /// Runs in all.
    pub runs: u64,
    /// Latin hypercube strata: `strata[d][sample]`.
    strata: Vec<Vec<u32>>,
    /// The `base_file`'s text, if it has one.
    pub base_file_text: Option<String>,
    /// What the command line overrode.
    pub overrides: Overrides,
}

/// Overrides from the command line.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Overrides {
    /// `--runs`.
    pub runs: Option<u64>,
    /// `--duration-s`.
    pub duration_s: Option<f64>,
}

impl Campaign {
    /// The base's faults that start after its runs end (`duration_s`, after `--duration-s`),
    /// which no run applies unless its draw moves the fault or the duration: a sentence each,
    /// for the terminal and `campaign.md`.
    pub fn faults_after_end(&self) -> Vec<String> {
        let drawn: Vec<String> = self
            .dims
            .iter()
            .map(|d| d.key.to_string())
            .chain(self.grid.iter().map(|g| g.key.to_string()))
            .collect();
        let end = self.base.duration_s;
        self.base
            .faults
            .iter()
            .enumerate()
            .filter(|(i, f)| {
                let moved = drawn
                    .iter()
                    .any(|k| k == "duration_s" || k == &format!("fault[{i}].at_s"));
                f.at_s() > end && !moved
            })
            .map(|(i, f)| {
                format!(
                    "fault[{i}] ({}) starts at {} s, after the runs end at {end} s: no run applies it",
                    f.kind_name(),
                    f.at_s()
                )
            })
            .collect()
    }

    /// Reads and resolves a campaign file.
    pub fn from_file(path: &Path, overrides: Overrides) -> Result<Self, SpecError> {
        let text = read_text(path, CAMPAIGN_FILE)?;
        let origin = path.display().to_string();
        let base_text = Self::base_file_text(path, &text, &origin)?;
        Self::resolve(&origin, &text, base_text.as_deref(), overrides)
    }

    /// The text of `campaign.base_file`, read relative to the campaign file.
    fn base_file_text(path: &Path, text: &str, origin: &str) -> Result<Option<String>, SpecError> {
        let raw = parse_raw(origin, text)?;
        let Some(name) = raw.campaign.base_file else {
            return Ok(None);
        };
        let file = path.parent().unwrap_or(Path::new(".")).join(&name);
        read_text(&file, SESSION_FILE)
            .map(Some)
            .map_err(SpecError::from)
    }

    /// Resolves a campaign from its text; `base_text` is its `base_file`'s text, if it has
    /// one (a merge passes the one recorded with the runs).
    pub fn resolve(
        origin: &str,
        text: &str,
        base_text: Option<&str>,
        overrides: Overrides,
    ) -> Result<Self, SpecError> {
        let raw = parse_raw(origin, text)?;
        let invalid = |key: &str, value: &dyn fmt::Display, rule: &str| SpecError::Invalid {
            origin: origin.to_string(),
            key: key.to_string(),
            value: elide(&value.to_string()),
            rule: rule.to_string(),
        };
        // The base: the base file's keys, then [base]'s over them.
        let mut table = match base_text {
            Some(t) => toml::from_str::<toml::Table>(t).map_err(|e| SpecError::Parse {
                origin: format!("{origin} (campaign.base_file)"),
                message: e.message().to_string(),
            })?,
            None => toml::Table::new(),
        };
        merge_tables(&mut table, raw.base.clone());
        let base_session = |what: &str, source| SpecError::Session {
            origin: origin.to_string(),
            what: what.to_string(),
            source,
        };
        let mut base =
            SessionConfig::from_toml_str(&toml::to_string(&table).unwrap_or_default(), "[base]")
                .map_err(|e| base_session("[base]", e))?;
        base.mode = Mode::Lockstep;
        let s = &raw.campaign;
        if let Some(d) = overrides.duration_s.or(s.duration_s) {
            let key = if overrides.duration_s.is_some() {
                "--duration-s"
            } else {
                "campaign.duration_s"
            };
            if !(d.is_finite() && d > 0.0) {
                return Err(invalid(key, &d, "must be a finite number greater than 0"));
            }
            base.duration_s = d;
        }
        base.validate()
            .map_err(|e| base_session("[base] at the campaign's duration", e))?;
        // Its runs are in-process sessions, where no other process publishes.
        let no_external = "a campaign runs each session in one process, where no other process publishes a reference: its runs track the move of [trajectory]";
        if base.trajectory.reference != ReferenceSource::Move {
            return Err(invalid(
                "trajectory.reference",
                &format!("{:?}", base.trajectory.reference).to_lowercase(),
                no_external,
            ));
        }
        if !(s.tracks_max_error_rad.is_finite() && s.tracks_max_error_rad > 0.0) {
            return Err(invalid(
                "campaign.tracks_max_error_rad",
                &s.tracks_max_error_rad,
                "must be a finite number greater than 0",
            ));
        }
        let base_value = toml::Value::try_from(&base).map_err(|e| SpecError::Parse {
            origin: origin.to_string(),
            message: format!("the base session cannot be written as TOML: {e}"),
        })?;

        let mut grid = Vec::new();
        for (i, g) in raw.grid.iter().enumerate() {
            let name = format!("grid[{i}]");
            let key = KeyPath::parse(&g.key).ok_or_else(|| {
                invalid(
                    &format!("{name}.key"),
                    &g.key,
                    "is not a session key (dotted names, [i] for an element)",
                )
            })?;
            if g.key.starts_with("trajectory.reference") {
                return Err(invalid(&format!("{name}.key"), &g.key, no_external));
            }
            if key.get(&base_value).is_none() && key.segments.len() > 1 {
                return Err(invalid(
                    &format!("{name}.key"),
                    &g.key,
                    "is not a key of the session (see `supervisor run`'s session file)",
                ));
            }
            if let Some((j, earlier)) = grid
                .iter()
                .enumerate()
                .find(|(_, e): &(usize, &GridAxis)| e.key.overlaps(&key))
            {
                return Err(invalid(
                    &format!("{name}.key"),
                    &g.key,
                    &format!(
                        "sets what grid[{j}].key `{}` sets as well: the later axis would override the earlier one",
                        earlier.key
                    ),
                ));
            }
            if g.values.is_empty() {
                return Err(invalid(
                    &format!("{name}.values"),
                    &"[]",
                    "must list at least one value",
                ));
            }
            let labels = match &g.labels {
                Some(l) if l.len() != g.values.len() => {
                    return Err(invalid(
                        &format!("{name}.labels"),
                        &format!("{} labels", l.len()),
                        &format!("must name each of the {} values", g.values.len()),
                    ))
                }
                Some(l) => l.clone(),
                None => g
                    .values
                    .iter()
                    .enumerate()
                    .map(|(j, v)| label_of(v).unwrap_or_else(|| format!("{}#{j}", g.key)))
                    .collect(),
            };
            if let Some(dup) = labels
                .iter()
                .enumerate()
                .find(|(j, l)| labels[..*j].contains(l))
            {
                return Err(invalid(
                    &format!("{name}.labels"),
                    dup.1,
                    "names two values alike",
                ));
            }
            grid.push(GridAxis {
                key,
                values: g.values.clone(),
                labels,
            });
        }

        let mut dims = Vec::new();
        for (i, v) in raw.vary.iter().enumerate() {
            let name = format!("vary[{i}]");
            let key = KeyPath::parse(&v.key).ok_or_else(|| {
                invalid(
                    &format!("{name}.key"),
                    &v.key,
                    "is not a session key (dotted names, [i] for an element)",
                )
            })?;
            // Draws are set after the grid, so a draw inside a grid's table refines it (a
            // gamma drawn for each controller of a grid), but one over a grid key erases it.
            if let Some((j, g)) = grid
                .iter()
                .enumerate()
                .find(|(_, g)| g.key.segments.starts_with(&key.segments))
            {
                return Err(invalid(
                    &format!("{name}.key"),
                    &v.key,
                    &format!(
                        "would override grid[{j}].key `{}`: each run's draw replaces the grid's value",
                        g.key
                    ),
                ));
            }
            let Some(value) = key.get(&base_value) else {
                return Err(invalid(
                    &format!("{name}.key"),
                    &v.key,
                    "is not a key of the session (see `supervisor run`'s session file)",
                ));
            };
            let mut scalars = Vec::new();
            expand(&key, value, &mut scalars).map_err(|what| invalid(&format!("{name}.key"), &v.key, &format!("is {what} in the session; a distribution draws numbers (a [[grid]] crosses other values)")))?;
            for (element, base_value) in scalars {
                let law = law_of(v, base_value).map_err(|(field, value, rule)| {
                    invalid(&format!("{name}.{field}"), &value, &rule)
                })?;
                if dims.iter().any(|d: &Dimension| d.key.text == element.text) {
                    return Err(invalid(
                        &format!("{name}.key"),
                        &v.key,
                        &format!("draws {element} a second time"),
                    ));
                }
                dims.push(Dimension { key: element, law });
            }
        }

        let cells = grid
            .iter()
            .try_fold(1u64, |n, g| n.checked_mul(g.values.len() as u64))
            .filter(|&n| n <= MAX_RUNS)
            .ok_or_else(|| {
                invalid(
                    "grid",
                    &grid
                        .iter()
                        .map(|g| g.values.len().to_string())
                        .collect::<Vec<_>>()
                        .join(" x "),
                    &format!("crosses into more than {MAX_RUNS} cells, the most runs a campaign may plan"),
                )
            })?;
        let runs = match overrides.runs.or(s.runs) {
            Some(r) => r,
            None if dims.is_empty() => cells,
            None => {
                return Err(invalid(
                    "campaign.runs",
                    &"unset",
                    "must be set (or --runs given) when the campaign draws from distributions",
                ))
            }
        };
        let key = if overrides.runs.is_some() {
            "--runs"
        } else {
            "campaign.runs"
        };
        if runs == 0 || runs > MAX_RUNS {
            return Err(invalid(
                key,
                &runs,
                &format!("must be from 1 to {MAX_RUNS}"),
            ));
        }
        let samples = runs.div_ceil(cells.max(1));
        let strata = match s.sampling {
            Sampling::MonteCarlo => Vec::new(),
            Sampling::LatinHypercube => (0..dims.len())
                .map(|d| {
                    let mut p: Vec<u32> = (0..samples as u32).collect();
                    p.shuffle(&mut rng(s.seed, STRATA_STREAM + d as u64));
                    p
                })
                .collect(),
        };
        let campaign = Self {
            origin: origin.to_string(),
            text: text.to_string(),
            settings: raw.campaign.clone(),
            base,
            base_value,
            dims,
            grid,
            runs,
            strata,
            base_file_text: base_text.map(String::from),
            overrides,
        };
        Ok(campaign)
    }

    /// The grid's cells.
    pub fn cells(&self) -> u64 {
        self.grid.iter().map(|g| g.values.len() as u64).product()
    }

    /// Samples per cell (the last may be short).
    pub fn samples(&self) -> u64 {
        self.runs.div_ceil(self.cells())
    }

    /// Run r's plan.
    pub fn plan(&self, run: u64) -> RunPlan {
        let cells = self.cells();
        let (cell, sample) = (run % cells, run / cells);
        let mut rest = cell;
        let mut grid = vec![0; self.grid.len()];
        for (g, axis) in self.grid.iter().enumerate().rev() {
            let n = axis.values.len() as u64;
            grid[g] = (rest % n) as usize;
            rest /= n;
        }
        let mut draws = rng(self.settings.seed, sample);
        let samples = self.samples() as f64;
        let params = self
            .dims
            .iter()
            .enumerate()
            .map(|(d, dim)| {
                // In (0, 1): the normal's quantile is finite at both ends.
                let v = (((draws.random::<u64>() >> 11) as f64) + 0.5) / (1u64 << 53) as f64;
                let u = match self.strata.get(d) {
                    Some(p) => (p[sample as usize] as f64 + v) / samples,
                    None => v,
                };
                dim.law.at(u)
            })
            .collect();
        RunPlan {
            run,
            cell,
            sample,
            grid,
            params,
        }
    }

    /// The cell's name: its grid labels joined, or "all" without a grid.
    pub fn cell_label(&self, grid: &[usize]) -> String {
        if self.grid.is_empty() {
            return "all".into();
        }
        self.grid
            .iter()
            .zip(grid)
            .map(|(axis, &i)| axis.labels[i].as_str())
            .collect::<Vec<_>>()
            .join(" ")
    }

    /// Run r's session: the base with its grid values and draws set, validated.
    pub fn session(&self, plan: &RunPlan) -> Result<SessionConfig, SpecError> {
        let mut v = self.base_value.clone();
        for (axis, &i) in self.grid.iter().zip(&plan.grid) {
            axis.key.set(&mut v, axis.values[i].clone());
        }
        for (dim, x) in self.dims.iter().zip(&plan.params) {
            // Integer keys (a seed, a count) take the draw rounded.
            let value = match dim.key.get(&v) {
                Some(toml::Value::Integer(_)) => toml::Value::Integer(x.round() as i64),
                _ => toml::Value::Float(*x),
            };
            dim.key.set(&mut v, value);
        }
        let what = || format!("run {} ({})", plan.run, self.describe(plan));
        let mut cfg: SessionConfig =
            v.try_into()
                .map_err(|e: toml::de::Error| SpecError::Session {
                    origin: self.origin.clone(),
                    what: what(),
                    source: ConfigError::Parse {
                        origin: "the run's session".into(),
                        message: e.message().to_string(),
                    },
                })?;
        cfg.mode = Mode::Lockstep;
        cfg.validate().map_err(|source| SpecError::Session {
            origin: self.origin.clone(),
            what: what(),
            source,
        })?;
        Ok(cfg)
    }

    /// What a run sets, one `key = value` each: its grid values, then its draws.
    pub fn settings(&self, plan: &RunPlan) -> Vec<String> {
        let grid = self
            .grid
            .iter()
            .zip(&plan.grid)
            .map(|(a, &i)| format!("{} = {}", a.key, a.labels[i]));
        let dims = self
            .dims
            .iter()
            .zip(&plan.params)
            .map(|(d, x)| format!("{} = {x}", d.key));
        grid.chain(dims).collect()
    }

    /// [`Campaign::settings`] on one line, for messages.
    pub fn describe(&self, plan: &RunPlan) -> String {
        self.settings(plan).join(", ")
    }
}

/// The stream of the Latin hypercube's permutations (far from any sample's stream).
const STRATA_STREAM: u64 = 1 << 62;

/// The draws of one stream of a seed: sample s's, or a permutation's.
fn rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(stream);
    r
}

fn parse_raw(origin: &str, text: &str) -> Result<RawFile, SpecError> {
    toml::from_str(text).map_err(|e| {
        let at = e
            .span()
            .map(|s| {
                let line = text[..s.start.min(text.len())].matches('\n').count() + 1;
                format!("line {line}: ")
            })
            .unwrap_or_default();
        SpecError::Parse {
            origin: origin.to_string(),
            message: format!("{at}{}", e.message().trim()),
        }
    })
}

/// `over`'s keys into `into`, tables merged key by key.
fn merge_tables(into: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (into.get_mut(&k), v) {
            (Some(toml::Value::Table(a)), toml::Value::Table(b)) => merge_tables(a, b),
            (_, v) => {
                into.insert(k, v);
            }
        }
    }
}

/// A grid value's plain name, when it has one.
fn label_of(v: &toml::Value) -> Option<String> {
    match v {
        toml::Value::String(s) => Some(s.clone()),
        toml::Value::Integer(i) => Some(i.to_string()),
        toml::Value::Float(x) => Some(x.to_string()),
        toml::Value::Boolean(b) => Some(b.to_string()),
        _ => None,
    }
}

/// The numbers under `key`: itself, or every element of an array (of arrays) of numbers.
fn expand(key: &KeyPath, v: &toml::Value, out: &mut Vec<(KeyPath, f64)>) -> Result<(), String> {
    match v {
        toml::Value::Array(items) => {
            for (i, item) in items.iter().enumerate() {
                expand(&key.child(i), item, out)?;
            }
            Ok(())
        }
        other => match number_of(other) {
            Some(x) => {
                out.push((key.clone(), x));
                Ok(())
            }
            None => Err(format!("a {}", other.type_str())),
        },
    }
}

/// The one distribution a `[[vary]]` gives, around the key's base value `base`.
fn law_of(v: &RawVary, base: f64) -> Result<Distribution, (&'static str, String, String)> {
    let given: Vec<&str> = [
        ("uniform_percent", v.uniform_percent.is_some()),
        ("uniform", v.uniform.is_some()),
        ("normal_percent", v.normal_percent.is_some()),
        ("normal", v.normal.is_some()),
        ("log_uniform", v.log_uniform.is_some()),
        ("list", v.list.is_some()),
    ]
    .into_iter()
    .filter_map(|(n, g)| g.then_some(n))
    .collect();
    if given.len() != 1 {
        return Err((
            "key",
            v.key.clone(),
            format!(
                "needs exactly one of uniform_percent, uniform, normal_percent, normal, log_uniform, list (has {})",
                if given.is_empty() { "none".to_string() } else { given.join(", ") }
            ),
        ));
    }
    let finite = |field: &'static str, xs: &[f64]| {
        if xs.iter().all(|x| x.is_finite()) {
            Ok(())
        } else {
            Err((
                field,
                format!("{xs:?}"),
                "must be finite numbers".to_string(),
            ))
        }
    };
    let percent = |field: &'static str, p: f64| {
        finite(field, &[p])?;
        if !(0.0..100.0).contains(&p) {
            return Err((
                field,
                p.to_string(),
                "must be from 0 to below 100 (%)".to_string(),
            ));
        }
        if base == 0.0 {
            return Err((field, p.to_string(), format!("is a share of the base value, which is 0 for {}; give uniform = [lo, hi] instead", v.key)));
        }
        Ok(p / 100.0)
    };
    let ordered = |field: &'static str, [lo, hi]: [f64; 2]| {
        finite(field, &[lo, hi])?;
        if lo >= hi {
            return Err((
                field,
                format!("[{lo}, {hi}]"),
                "must be [low, high] with low below high".to_string(),
            ));
        }
        Ok((lo, hi))
    };
    if let Some(p) = v.uniform_percent {
        let p = percent("uniform_percent", p)?;
        let (a, b) = (base * (1.0 - p), base * (1.0 + p));
        return Ok(Distribution::Uniform {
            lo: a.min(b),
            hi: a.max(b),
        });
    }
    if let Some(range) = v.uniform {
        let (lo, hi) = ordered("uniform", range)?;
        return Ok(Distribution::Uniform { lo, hi });
    }
    if let Some(p) = v.normal_percent {
        let p = percent("normal_percent", p)?;
        return Ok(Distribution::Normal {
            mean: base,
            sd: (base * p).abs(),
        });
    }
    if let Some([mean, sd]) = v.normal {
        finite("normal", &[mean, sd])?;
        if sd <= 0.0 {
            return Err((
                "normal",
                format!("[{mean}, {sd}]"),
                "must be [mean, standard deviation] with a deviation above 0".to_string(),
            ));
        }
        return Ok(Distribution::Normal { mean, sd });
    }
    if let Some(range) = v.log_uniform {
        let (lo, hi) = ordered("log_uniform", range)?;
        if lo <= 0.0 {
            return Err((
                "log_uniform",
                format!("[{lo}, {hi}]"),
                "must be above 0 at both ends".to_string(),
            ));
        }
        return Ok(Distribution::LogUniform { lo, hi });
    }
    let list = v.list.clone().unwrap_or_default();
    finite("list", &list)?;
    if list.is_empty() {
        return Err(("list", "[]".into(), "must hold at least one value".into()));
    }
    Ok(Distribution::List(list))
}

#[cfg(test)]
mod tests {
    use super::*;

    const FILE: &str = r#"
[campaign]
seed = 7
runs = 12
[base]
duration_s = 0.01
[[grid]]
key = "controller.kind"
values = ["nafc", "rnc", "none"]
[[vary]]
key = "plant.motors.resistance_ohm"
uniform_percent = 20
[[vary]]
key = "controller.nafc.gamma"
log_uniform = [100.0, 10000.0]
"#;

    fn resolve(text: &str, runs: Option<u64>) -> Result<Campaign, SpecError> {
        Campaign::resolve(
            "test.toml",
            text,
            None,
            Overrides {
                runs,
                duration_s: None,
            },
        )
    }

    #[test]
    fn a_runs_draws_are_a_function_of_the_seed_and_its_index() {
        let a = resolve(FILE, None).expect("valid");
        let b = resolve(FILE, None).expect("valid");
        assert_eq!(a.dims.len(), 4, "an array key is one dimension per element");
        for r in 0..a.runs {
            assert_eq!(a.plan(r), b.plan(r));
        }
        // Interleaved cells share their sample: the three controllers see the same plants.
        let (p0, p1, p3) = (a.plan(0), a.plan(1), a.plan(3));
        assert_eq!((p0.cell, p1.cell, p3.cell), (0, 1, 0));
        assert_eq!(p0.params, p1.params);
        assert_ne!(p0.params, p3.params);
        let other = resolve(&FILE.replace("seed = 7", "seed = 8"), None).expect("valid");
        assert_ne!(other.plan(0).params, a.plan(0).params);
        let cfg = a.session(&a.plan(4)).expect("valid run");
        assert_eq!(
            cfg.controller.kind,
            shared_types::config::ControllerKind::Rnc
        );
        assert_eq!(cfg.plant.motors.resistance_ohm[1], a.plan(4).params[1]);
        assert_eq!(cfg.mode, Mode::Lockstep);
    }

    #[test]
    fn latin_hypercube_puts_one_draw_in_each_stratum() {
        let text = FILE.replace("runs = 12", "runs = 300");
        let c = resolve(&text, None).expect("valid");
        let n = c.samples() as usize;
        assert_eq!(n, 100);
        for (d, dim) in c.dims.iter().enumerate() {
            let Distribution::Uniform { lo, hi } = dim.law else {
                continue;
            };
            let mut hits = vec![0; n];
            for s in 0..n as u64 {
                let x = c.plan(s * c.cells()).params[d];
                assert!((lo..=hi).contains(&x), "{x} outside [{lo}, {hi}]");
                hits[(((x - lo) / (hi - lo)) * n as f64).min(n as f64 - 1.0) as usize] += 1;
            }
            assert!(hits.iter().all(|&h| h == 1), "{}: {hits:?}", dim.key);
        }
        let mc = resolve(
            &text.replace("[campaign]", "[campaign]\nsampling = \"monte_carlo\""),
            None,
        )
        .expect("valid");
        assert_ne!(mc.plan(0).params, c.plan(0).params);
    }

    #[test]
    fn distributions_map_quantiles() {
        let n = Distribution::Normal { mean: 2.0, sd: 0.5 };
        assert!((n.at(0.5) - 2.0).abs() < 1e-12);
        assert!((n.at(0.975) - (2.0 + 0.5 * 1.959963984540054)).abs() < 1e-9);
        let l = Distribution::LogUniform { lo: 1.0, hi: 100.0 };
        assert!((l.at(0.5) - 10.0).abs() < 1e-9);
        let list = Distribution::List(vec![1.0, 2.0, 3.0]);
        assert_eq!(
            [list.at(0.01), list.at(0.5), list.at(0.99)],
            [1.0, 2.0, 3.0]
        );
    }

    #[test]
    fn bad_campaigns_name_the_key() {
        for (text, needles) in [
            ("[campaign]\nrunz = 3", vec!["runz", "line 2"]),
            ("[[vary]]\nkey = \"plant.motors.resistence_ohm\"\nuniform_percent = 5", vec!["vary[0].key", "resistence_ohm", "not a key"]),
            ("[[vary]]\nkey = \"controller.kind\"\nuniform_percent = 5", vec!["vary[0].key", "string", "[[grid]]"]),
            ("[[vary]]\nkey = \"controller.kp\"\nuniform_percent = 5\nuniform = [1.0, 2.0]", vec!["vary[0].key", "exactly one", "uniform_percent, uniform"]),
            ("[[vary]]\nkey = \"controller.kp\"\nuniform_percent = 150", vec!["vary[0].uniform_percent", "150", "below 100"]),
            ("[[vary]]\nkey = \"controller.kp\"\nuniform = [3.0, 1.0]", vec!["vary[0].uniform", "low below high"]),
            ("[[vary]]\nkey = \"plant.viscous_friction_n_m_s\"\nuniform_percent = 10", vec!["vary[0].uniform_percent", "which is 0", "uniform = [lo, hi]"]),
            ("[[vary]]\nkey = \"controller.kp\"\nuniform = [1.0, 2.0]", vec!["campaign.runs", "must be set"]),
            ("[[grid]]\nkey = \"controller.kind\"\nvalues = []", vec!["grid[0].values", "at least one"]),
            ("[base]\nrate_hz = -1.0", vec!["[base]", "rate_hz", "-1"]),
            ("[campaign]\nruns = 3\n[[vary]]\nkey = \"plant.links.mass_scale[1]\"\nuniform = [-1.0, -0.5]", vec!["run 0", "plant.links.mass_scale[1]", "greater than 0"]),
        ] {
            let msg = match resolve(text, None).and_then(|c| (0..c.runs).try_for_each(|r| c.session(&c.plan(r)).map(|_| ())).map(|_| c)) {
                Ok(_) => panic!("{text:?} was accepted"),
                Err(e) => e.to_string(),
            };
            for n in needles {
                assert!(msg.contains(n), "{text:?}: {msg:?} lacks {n:?}");
            }
        }
        let msg = resolve(FILE, Some(0)).expect_err("no runs").to_string();
        assert!(msg.contains("--runs") && msg.contains("from 1"), "{msg}");
    }
}
