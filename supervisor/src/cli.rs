//! The supervisor's command line: a session file, if any, then flags that override it.

use clap::{ArgGroup, Args, Parser, Subcommand};
use shared_types::config::{
    Adaptation, ControllerKind, CorePlacement, FaultConfig, JointSelector, LinkKind, Mode,
    PacingStrategy, ReferenceSource, Topology, TraceFormat, WaitStrategy,
};
use shared_types::{ConfigError, SessionConfig};
use std::path::PathBuf;

/// The session file used when none is given (SPEC §6's defaults, every key spelled out).
pub const EMBEDDED_DEFAULT: &str = include_str!("../default-session.toml");

#[derive(Parser, Debug)]
#[command(
    name = "supervisor",
    version,
    about = "Run, measure and compare NAFC/RNC control sessions of an electrically driven arm",
    args_conflicts_with_subcommands = true
)]
pub struct Cli {
    /// What to do; with none, `run` with the flags given here (the embedded default session
    /// when there are none).
    #[command(subcommand)]
    pub command: Option<Command>,
    /// `run`'s session file and flags, for `supervisor [FILE] [FLAGS]` without `run`.
    #[command(flatten)]
    pub run: RunArgs,
}

/// Subcommands.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run a control session across plant and controller processes.
    Run(RunArgs),
    /// Print a finished run's report again (its report.md), or a bench's tables from its
    /// bench.json.
    Report {
        /// Run directory (holds summary.json and report.md), or a bench's `--out`.
        run_dir: PathBuf,
    },
    /// Run the paper's three simulations and compare every figure it quotes with ours.
    Compare(CompareArgs),
    /// List the sessions running on this machine (to attach a monitor to).
    Sessions {
        /// The iceoryx2 domain to list (default: iceoryx2's default domain).
        #[arg(long, value_name = "NAME", env = shared_types::config::DOMAIN_ENV)]
        domain: Option<String>,
    },
    /// Print the iceoryx2 settings (root path, file prefix) of a domain of this user's, for
    /// iceoryx2's own tools: save as `config/iceoryx2.toml` where `iox2` runs.
    Iceoryx2Config {
        /// The iceoryx2 domain (default: the stack's default domain).
        #[arg(long, value_name = "NAME", env = shared_types::config::DOMAIN_ENV)]
        domain: Option<String>,
    },
    /// Watch a running session live: per joint q, e, v, F^ and saturation, the rate, the
    /// misses and the latencies; on this host over iceoryx2, or from another over the link.
    Watch(WatchArgs),
    /// Run one joint's controller on this host for a session whose plant runs on another
    /// host (`supervisor run --link zenoh --remote-joint J` there), over the link.
    Join(JoinArgs),
    /// Measure latency and throughput: a matrix of real-time runs, lockstep, and baselines.
    Bench(BenchArgs),
    /// Run a robustness campaign: one base session over many perturbed plants and gains.
    Campaign(CampaignArgs),
    /// Write a run as iceoryx2 record files, which `iox2 service replay` republishes onto a
    /// live service, or as one MCAP file for Foxglove, PlotJuggler and Rerun.
    #[command(group(ArgGroup::new("format").required(true).args(["iox2", "mcap"])))]
    Export {
        /// The run directory (never written to).
        run_dir: PathBuf,
        /// The state and command streams in iceoryx2's record format (human-readable).
        #[arg(long)]
        iox2: bool,
        /// One MCAP file (ROS 2 messages, CDR): /joint_states, each joint's controller, the
        /// timing faults and the run's events; FILE must not exist.
        #[arg(long, value_name = "FILE")]
        mcap: Option<PathBuf>,
        /// `--iox2`'s output directory (default runs/export-<time>).
        #[arg(long, conflicts_with = "mcap")]
        out: Option<PathBuf>,
    },
    /// Re-run a recorded run in lockstep under its recorded timing and compare it bit for bit;
    /// with `run` flags (`--controller none`, `--rate-hz`, a fault), a counterfactual under the
    /// same timing instead, beside the recording and the same session without timing faults.
    Replay {
        /// The recorded run directory (never written to).
        run_dir: PathBuf,
        /// Feed the recorded samples to the controllers (of the recording, or as the flags
        /// change them) and compare their commands with the recorded ones: a regression check.
        #[arg(long)]
        controllers_only: bool,
        /// `supervisor run`'s flags, over the recorded session; `--out` is the replay's
        /// directory (default runs/replay-<time>), `--json` prints replay.json.
        #[command(flatten)]
        args: RunArgs,
    },
}

/// `supervisor watch`.
#[derive(Args, Debug, Clone)]
pub struct WatchArgs {
    /// The session id (`supervisor sessions`).
    pub session: String,
    /// The iceoryx2 domain the session runs in.
    #[arg(long, value_name = "NAME", env = shared_types::config::DOMAIN_ENV)]
    pub domain: Option<String>,
    /// Watch over the network link instead: `zenoh` or `zenoh=CONFIG.json5`.
    #[arg(long, value_name = "zenoh[=CONFIG]", value_parser = parse_link)]
    pub link: Option<LinkSpec>,
    /// The link's secret (the session's `link.secret_file`): frames without its tag are
    /// dropped. Without it, the view shows sealed frames unchecked.
    #[arg(long, value_name = "FILE", requires = "link")]
    pub link_secret: Option<PathBuf>,
    /// Stop after S seconds from the first sample (default: when the session ends).
    #[arg(long, value_name = "S")]
    pub seconds: Option<f64>,
    /// How long to wait for the session to appear (s); exit 1 if it does not.
    #[arg(long, default_value_t = 10.0, value_name = "S")]
    pub timeout_s: f64,
    /// No live view: print what was received as JSON at the end.
    #[arg(long)]
    pub json: bool,
}

/// `supervisor join`.
#[derive(Args, Debug, Clone)]
pub struct JoinArgs {
    /// The session id (as host A's `supervisor run` printed it).
    pub session: String,
    /// The joint (1-3) whose controller runs here.
    #[arg(long, value_name = "JOINT")]
    pub joint: usize,
    /// This host's iceoryx2 domain.
    #[arg(long, value_name = "NAME", env = shared_types::config::DOMAIN_ENV)]
    pub domain: Option<String>,
    /// The link to the plant's host: `zenoh` or `zenoh=CONFIG.json5`.
    #[arg(long, value_name = "zenoh[=CONFIG]", value_parser = parse_link)]
    pub link: LinkSpec,
    /// The link's secret, the same as host A's `link.secret_file` (0600, this user's).
    #[arg(long, value_name = "FILE")]
    pub link_secret: Option<PathBuf>,
    /// Join without a secret, as host A's `link.insecure = true` does.
    #[arg(long, conflicts_with = "link_secret")]
    pub link_insecure: bool,
    /// Run directory for the controller's files (default runs/<time>-<session>-joint<J>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// How long to wait for the session to appear on the link (s).
    #[arg(long, default_value_t = 30.0, value_name = "S")]
    pub timeout_s: f64,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

/// `supervisor campaign`.
#[derive(Args, Debug, Clone)]
#[command(args_conflicts_with_subcommands = true)]
pub struct CampaignArgs {
    /// `merge`, or nothing to run a campaign file.
    #[command(subcommand)]
    pub action: Option<CampaignAction>,
    /// Campaign file (TOML): `[campaign]`, `[base]`, `[[vary]]`, `[[grid]]`.
    pub file: Option<PathBuf>,
    /// Output directory (default runs/campaign-<time>); the same one again resumes.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Worker threads (default: one per core the supervisor may run on).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Runs in all (overrides campaign.runs).
    #[arg(long)]
    pub runs: Option<u64>,
    /// Simulated seconds of every run (overrides campaign.duration_s).
    #[arg(long, allow_negative_numbers = true)]
    pub duration_s: Option<f64>,
    /// This machine's part, I/N (0-based); `/N` takes I from SLURM_ARRAY_TASK_ID or
    /// JOB_COMPLETION_INDEX.
    #[arg(long, value_name = "I/N")]
    pub shard: Option<String>,
    /// Every run also through the real processes, checked bit-identical.
    #[arg(long)]
    pub processes: bool,
    /// Print campaign.json instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// `supervisor campaign merge`.
#[derive(Subcommand, Debug, Clone)]
pub enum CampaignAction {
    /// Merge shard directories into the campaign one machine would have written.
    Merge {
        /// Shard directories.
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
    },
}

/// `supervisor run`.
#[derive(Args, Debug, Default, Clone)]
pub struct RunArgs {
    /// Session file (TOML); without one, the embedded default.
    pub session: Option<PathBuf>,
    /// Lockstep or real time.
    #[arg(long, value_enum)]
    pub mode: Option<Mode>,
    /// Control rate (Hz).
    #[arg(long, allow_negative_numbers = true)]
    pub rate_hz: Option<f64>,
    /// Simulated duration (s).
    #[arg(long, allow_negative_numbers = true, conflicts_with = "until_stopped")]
    pub duration_s: Option<f64>,
    /// Run until Ctrl-C or SIGTERM ends the session (exit 130, everything written), or for
    /// the longest a session may run (MAX_CYCLES cycles); `--repeat` keeps the arm moving.
    #[arg(long)]
    pub until_stopped: bool,
    /// Controller kind.
    #[arg(long, value_enum)]
    pub controller: Option<ControllerKind>,
    /// How the NAFC adapts: eq. (41) as printed, or with the robust modifications.
    #[arg(long, value_enum)]
    pub adaptation: Option<Adaptation>,
    /// A step disturbance JOINT:VOLTS@SECONDS (joint 1-3 or "all"); repeatable.
    #[arg(long, value_name = "JOINT:VOLTS@SECONDS")]
    pub step_disturbance: Vec<String>,
    /// Seeded Gaussian noise on the published measurements, JOINT:Q_STD,QD_STD,IA_STD[@SEED]
    /// (rad, rad/s, A; joint 1-3 or "all"); repeatable.
    #[arg(long, value_name = "JOINT:Q,QD,IA[@SEED]")]
    pub sensor_noise: Vec<String>,
    /// A point mass at the tool from a time on, KG@SECONDS; repeatable.
    #[arg(long, value_name = "KG@SECONDS")]
    pub payload: Vec<String>,
    /// A joint's controller goes silent, JOINT@SECONDS+DURATION (s of wall time); repeatable.
    #[arg(long, value_name = "JOINT@SECONDS+DURATION")]
    pub controller_stall: Vec<String>,
    /// SIGKILL a joint's controller at a simulated time, JOINT@SECONDS; repeatable.
    #[arg(long, value_name = "JOINT@SECONDS")]
    pub kill_controller: Vec<String>,
    /// One controller process per joint, or one for all.
    #[arg(long, value_enum)]
    pub topology: Option<Topology>,
    /// How processes wait in real time.
    #[arg(long, value_enum)]
    pub wait: Option<WaitStrategy>,
    /// How the plant waits for each period's start (default: auto's choice, the report says
    /// it; spin with --cores shared; otherwise as --wait).
    #[arg(long, value_enum)]
    pub pacing: Option<PacingStrategy>,
    /// Which cores the processes run on.
    #[arg(long, value_enum)]
    pub cores: Option<CorePlacement>,
    /// Ask for SCHED_FIFO and mlockall (default: auto's choice, the report says it).
    #[arg(long, conflicts_with = "no_rt")]
    pub rt: bool,
    /// Run at SCHED_OTHER, whatever auto would choose.
    #[arg(long)]
    pub no_rt: bool,
    /// The move goes back and forth for as long as the session runs (trajectory.repeat).
    #[arg(long)]
    pub repeat: bool,
    /// Track what another process publishes on the session's reference service
    /// (`nafc_stack/<session>/reference`, trajectory.reference = "service"); the arm holds
    /// q0 until the first point applies.
    #[arg(long, conflicts_with = "reference_file")]
    pub reference_service: bool,
    /// Track the points of a references.csv (trajectory.reference = "file").
    #[arg(long, value_name = "FILE")]
    pub reference_file: Option<PathBuf>,
    /// Write the trace as CSV or as the compressed binary trace.zst (trace.format; default
    /// auto: CSV up to 1,000,001 rows).
    #[arg(long, value_enum, value_name = "FORMAT")]
    pub trace_format: Option<TraceFormat>,
    /// Write every Nth sample to trace.csv (trace.every); the figures stay full-rate.
    #[arg(long, value_name = "N")]
    pub trace_every: Option<u64>,
    /// Split the trace into parts of about this many MB (trace.rotate_mb).
    #[arg(long, value_name = "MB")]
    pub trace_rotate_mb: Option<f64>,
    /// Split the trace into parts of this many seconds of the session (trace.rotate_s).
    #[arg(long, value_name = "SECONDS")]
    pub trace_rotate_s: Option<f64>,
    /// Nice value of the plant and controllers (-20 to 19).
    #[arg(long, allow_negative_numbers = true)]
    pub nice: Option<i32>,
    /// Run directory (default runs/<time>-<session id>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print summary.json instead of the report.
    #[arg(long)]
    pub json: bool,
    /// The iceoryx2 domain the session's processes meet in (`domain`; with neither, the one
    /// `NAFC_DOMAIN` names).
    #[arg(long, value_name = "NAME")]
    pub domain: Option<String>,
    /// Put the session's state and command streams on a network link (`[link]`):
    /// `zenoh`, `zenoh=CONFIG.json5`, or `none`.
    #[arg(long, value_name = "zenoh[=CONFIG]", value_parser = parse_link)]
    pub link: Option<LinkSpec>,
    /// A joint (1-3) whose controller runs on another host, joined by `supervisor join`
    /// over the link (`link.remote_joints`); repeatable.
    #[arg(long, value_name = "JOINT")]
    pub remote_joint: Vec<usize>,
    /// The secret that authenticates the link's frames (`link.secret_file`): a file of at
    /// least 32 bytes, mode 0600, that the joining host holds too.
    #[arg(long, value_name = "FILE")]
    pub link_secret: Option<PathBuf>,
}

/// A `--link` value: which link, and its configuration file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LinkSpec {
    /// The link.
    pub kind: LinkKind,
    /// Its configuration file, if one was given.
    pub config: Option<PathBuf>,
    /// The secret's file (`--link-secret`), if one was given.
    pub secret: Option<PathBuf>,
    /// No secret, knowingly (`--link-insecure`).
    pub insecure: bool,
}

/// Parses `none`, `zenoh` or `zenoh=PATH`.
pub fn parse_link(s: &str) -> Result<LinkSpec, String> {
    let (kind, config) = match s.split_once('=') {
        Some((k, p)) if !p.is_empty() => (k, Some(PathBuf::from(p))),
        Some(_) => return Err("a configuration file must follow '='".into()),
        None => (s, None),
    };
    let kind = match kind {
        "zenoh" => LinkKind::Zenoh,
        "none" if config.is_none() => LinkKind::None,
        other => {
            return Err(format!(
                "{other:?} is not a link: use zenoh, zenoh=CONFIG.json5 or none"
            ))
        }
    };
    Ok(LinkSpec {
        kind,
        config,
        secret: None,
        insecure: false,
    })
}

/// `supervisor compare`.
#[derive(Args, Debug, Clone)]
pub struct CompareArgs {
    /// Control rate of every run (Hz).
    #[arg(long, default_value_t = 10_000.0)]
    pub rate_hz: f64,
    /// Start pose: upright (SPEC's default) or literal (q0 = 0).
    #[arg(long, value_enum, default_value_t = crate::compare::Start::Upright)]
    pub start: crate::compare::Start,
    /// Directory for the runs and the comparison (default runs/compare-<time>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print the comparison as JSON.
    #[arg(long)]
    pub json: bool,
}

/// `supervisor bench`.
#[derive(Args, Debug, Clone)]
pub struct BenchArgs {
    /// Real-time rates to measure (Hz), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1000,2000,5000,10000")]
    pub rates_hz: Vec<f64>,
    /// Seconds of each real-time run.
    #[arg(long, default_value_t = 2.0)]
    pub duration_s: f64,
    /// Core placements to measure, comma-separated; `auto`, the default a user gets, first.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "auto,any,shared"
    )]
    pub cores: Vec<CorePlacement>,
    /// Rounds of the real-time matrix, each with its own timer baselines; more than one adds
    /// a table of medians.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=100))]
    pub rounds: u32,
    /// Ask for SCHED_FIFO and mlockall.
    #[arg(long)]
    pub rt: bool,
    /// Nice value of the plant and controllers, and of the timer baselines (-20 to 19).
    #[arg(long, allow_negative_numbers = true, default_value_t = 0)]
    pub nice: i32,
    /// Busy loops to run beside every measurement, one per allowed core in turn (other work
    /// on the machine); `--load` alone: one per allowed core.
    #[arg(long, num_args = 0..=1, value_parser = clap::value_parser!(u32).range(0..=64))]
    pub load: Option<Option<u32>>,
    /// Directory for the runs and bench.json / bench.md (default runs/bench-<time>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Instead of the matrix, soak: one default real-time session of this many seconds,
    /// with latency and misses per minute, memory over time and the trace's bytes per hour
    /// (soak.json, soak.md, soak_latency.svg, soak_memory.svg).
    #[arg(long, value_name = "SECONDS")]
    pub soak: Option<f64>,
    /// The soak session's rate (Hz).
    #[arg(long, default_value_t = 10_000.0, requires = "soak")]
    pub soak_rate_hz: f64,
    /// The soak session's trace.every: a row of trace.csv every N samples.
    #[arg(long, default_value_t = 1, requires = "soak")]
    pub trace_every: u64,
}

/// Turns one fault flag's value into the fault.
type FaultFlagParser = fn(&str) -> Result<FaultConfig, ConfigError>;

/// Reads one fault flag: `flag` names it in errors, `form` shows what it takes.
struct FlagParser<'a> {
    flag: &'a str,
    text: &'a str,
    form: &'a str,
}

impl FlagParser<'_> {
    fn bad(&self, rule: &str) -> ConfigError {
        ConfigError::invalid(self.flag, self.text, rule)
    }

    /// `a<sep>b`, or the form's error.
    fn split<'t>(&self, text: &'t str, sep: char) -> Result<(&'t str, &'t str), ConfigError> {
        text.split_once(sep)
            .ok_or_else(|| self.bad(&format!("must be {}", self.form)))
    }

    fn number(&self, text: &str, what: &str) -> Result<f64, ConfigError> {
        text.trim()
            .parse()
            .map_err(|_| self.bad(&format!("{what} must be a number ({})", self.form)))
    }

    fn joint(&self, text: &str) -> Result<JointSelector, ConfigError> {
        if text == "all" {
            return Ok(JointSelector::All(shared_types::config::AllJoints::All));
        }
        text.parse()
            .map(JointSelector::One)
            .map_err(|_| self.bad("JOINT must be 1, 2, 3 or all"))
    }
}

/// Parses `JOINT:VOLTS@SECONDS`.
pub fn parse_step_disturbance(text: &str) -> Result<FaultConfig, ConfigError> {
    let p = FlagParser {
        flag: "--step-disturbance",
        text,
        form: "JOINT:VOLTS@SECONDS, e.g. 2:2.0@2.0",
    };
    let (joint, rest) = p.split(text, ':')?;
    let (volts, at) = p.split(rest, '@')?;
    Ok(FaultConfig::StepDisturbance {
        joint: p.joint(joint)?,
        volts: p.number(volts, "VOLTS")?,
        at_s: p.number(at, "SECONDS")?,
    })
}

/// Parses `JOINT:Q_STD,QD_STD,IA_STD[@SEED]`.
pub fn parse_sensor_noise(text: &str) -> Result<FaultConfig, ConfigError> {
    let p = FlagParser {
        flag: "--sensor-noise",
        text,
        form: "JOINT:Q_STD,QD_STD,IA_STD[@SEED], e.g. 2:1e-5,1e-3,1e-2@7",
    };
    let (joint, rest) = p.split(text, ':')?;
    let (stds, seed) = rest.split_once('@').unwrap_or((rest, "0"));
    let v: Vec<&str> = stds.split(',').collect();
    if v.len() != 3 {
        return Err(p.bad(&format!("must be {}", p.form)));
    }
    Ok(FaultConfig::SensorNoise {
        joint: p.joint(joint)?,
        at_s: 0.0,
        q_std_rad: p.number(v[0], "Q_STD")?,
        qd_std_rad_s: p.number(v[1], "QD_STD")?,
        ia_std_a: p.number(v[2], "IA_STD")?,
        seed: seed
            .parse()
            .map_err(|_| p.bad("SEED must be a whole number"))?,
    })
}

/// Parses `KG@SECONDS`.
pub fn parse_payload(text: &str) -> Result<FaultConfig, ConfigError> {
    let p = FlagParser {
        flag: "--payload",
        text,
        form: "KG@SECONDS, e.g. 5.0@2.0",
    };
    let (kg, at) = p.split(text, '@')?;
    Ok(FaultConfig::Payload {
        mass_kg: p.number(kg, "KG")?,
        at_s: p.number(at, "SECONDS")?,
    })
}

/// Parses `JOINT@SECONDS+DURATION`.
pub fn parse_controller_stall(text: &str) -> Result<FaultConfig, ConfigError> {
    let p = FlagParser {
        flag: "--controller-stall",
        text,
        form: "JOINT@SECONDS+DURATION, e.g. 3@1.0+0.05",
    };
    let (joint, rest) = p.split(text, '@')?;
    let (at, duration) = p.split(rest, '+')?;
    Ok(FaultConfig::ControllerStall {
        joint: p.joint(joint)?,
        at_s: p.number(at, "SECONDS")?,
        duration_s: p.number(duration, "DURATION")?,
    })
}

/// Parses `JOINT@SECONDS`.
pub fn parse_kill_controller(text: &str) -> Result<FaultConfig, ConfigError> {
    let p = FlagParser {
        flag: "--kill-controller",
        text,
        form: "JOINT@SECONDS, e.g. 2@1.0",
    };
    let (joint, at) = p.split(text, '@')?;
    Ok(FaultConfig::KillController {
        joint: p.joint(joint)?,
        at_s: p.number(at, "SECONDS")?,
    })
}

impl RunArgs {
    /// The session: the file (or the embedded default) with the flags applied, validated.
    pub fn session_config(&self) -> Result<SessionConfig, ConfigError> {
        let mut cfg = match &self.session {
            Some(path) => SessionConfig::from_file(path)?,
            None => SessionConfig::from_toml_str(EMBEDDED_DEFAULT, "embedded default")?,
        };
        if let Some(m) = self.mode {
            cfg.mode = m;
        }
        if let Some(r) = self.rate_hz {
            cfg.rate_hz = r;
        }
        if let Some(d) = self.duration_s {
            cfg.duration_s = d;
        }
        if self.until_stopped && cfg.rate_hz > 0.0 {
            cfg.duration_s = shared_types::config::MAX_CYCLES as f64 / cfg.rate_hz;
        }
        if let Some(a) = self.adaptation {
            cfg.controller.nafc.adaptation = a;
        }
        if let Some(c) = self.controller {
            cfg.controller.kind = c;
        }
        if let Some(t) = self.topology {
            cfg.topology = t;
        }
        if let Some(w) = self.wait {
            cfg.realtime.wait = w;
        }
        if self.rt {
            cfg.realtime.rt = Some(true);
        }
        if self.repeat {
            cfg.trajectory.repeat = true;
        }
        if self.reference_service {
            cfg.trajectory.reference = ReferenceSource::Service;
            cfg.trajectory.reference_file = None;
        }
        if let Some(f) = &self.reference_file {
            cfg.trajectory.reference = ReferenceSource::File;
            cfg.trajectory.reference_file = Some(f.clone());
        }
        if let Some(n) = self.trace_every {
            cfg.trace.every = n;
        }
        if let Some(f) = self.trace_format {
            cfg.trace.format = f;
        }
        if let Some(mb) = self.trace_rotate_mb {
            cfg.trace.rotate_mb = mb;
        }
        if let Some(s) = self.trace_rotate_s {
            cfg.trace.rotate_s = s;
        }
        if self.no_rt {
            cfg.realtime.rt = Some(false);
        }
        if let Some(p) = self.pacing {
            cfg.realtime.pacing = Some(p);
        }
        if let Some(c) = self.cores {
            cfg.realtime.cores = c;
        }
        if let Some(n) = self.nice {
            cfg.realtime.nice = n;
        }
        if let Some(d) = &self.domain {
            cfg.domain = Some(d.clone());
        }
        if let Some(l) = &self.link {
            cfg.link.kind = l.kind;
            cfg.link.zenoh_config = l.config.clone();
        }
        if !self.remote_joint.is_empty() {
            cfg.link.remote_joints = self.remote_joint.clone();
        }
        if let Some(f) = &self.link_secret {
            cfg.link.secret_file = Some(f.clone());
        }
        let flags: [(&Vec<String>, FaultFlagParser); 5] = [
            (&self.step_disturbance, parse_step_disturbance),
            (&self.sensor_noise, parse_sensor_noise),
            (&self.payload, parse_payload),
            (&self.controller_stall, parse_controller_stall),
            (&self.kill_controller, parse_kill_controller),
        ];
        for (values, parse) in flags {
            for v in values {
                cfg.faults.push(parse(v)?);
            }
        }
        // Flags name themselves in errors the same way the file's keys do.
        cfg.validate().map_err(|e| match e {
            ConfigError::Invalid { key, value, rule } => ConfigError::Invalid {
                key: flag_for(&key, self).unwrap_or(key),
                value,
                rule,
            },
            other => other,
        })?;
        Ok(cfg)
    }
}

/// The flag that set `key`, when a flag did.
fn flag_for(key: &str, a: &RunArgs) -> Option<String> {
    let flag = match key {
        "rate_hz" if a.rate_hz.is_some() => "--rate-hz",
        "duration_s" if a.duration_s.is_some() => "--duration-s",
        "trace.every" if a.trace_every.is_some() => "--trace-every",
        "trajectory.reference_file" if a.reference_file.is_some() => "--reference-file",
        "trace.rotate_mb" if a.trace_rotate_mb.is_some() => "--trace-rotate-mb",
        "trace.rotate_s" if a.trace_rotate_s.is_some() => "--trace-rotate-s",
        "domain" if a.domain.is_some() => "--domain",
        "link.zenoh_config" if a.link.is_some() => "--link",
        k if k.starts_with("link.remote_joints") && !a.remote_joint.is_empty() => "--remote-joint",
        "link.secret_file" if a.link_secret.is_some() => "--link-secret",
        k if k.starts_with("fault[") => return fault_flag(k, a),
        _ => return None,
    };
    Some(format!("{flag} ({key})"))
}

/// The flag that added fault `key` (`fault[i]...`): flags append in a fixed order after the
/// file's faults, so the index says which.
fn fault_flag(key: &str, a: &RunArgs) -> Option<String> {
    let index: usize = key
        .strip_prefix("fault[")?
        .split(']')
        .next()?
        .parse()
        .ok()?;
    let from_file = a.session_config_file_faults();
    let mut i = from_file;
    for (flag, n) in [
        ("--step-disturbance", a.step_disturbance.len()),
        ("--sensor-noise", a.sensor_noise.len()),
        ("--payload", a.payload.len()),
        ("--controller-stall", a.controller_stall.len()),
        ("--kill-controller", a.kill_controller.len()),
    ] {
        if index < i + n {
            return Some(format!("{flag} ({key})"));
        }
        i += n;
    }
    None
}

impl RunArgs {
    /// How many faults the session file (or the embedded default) holds.
    fn session_config_file_faults(&self) -> usize {
        match &self.session {
            Some(path) => SessionConfig::from_file(path)
                .map(|c| c.faults.len())
                .unwrap_or(0),
            None => 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_flags_need_no_run_subcommand() {
        use clap::Parser;
        let cli = Cli::try_parse_from(["supervisor", "--mode", "realtime", "--rate-hz", "10000"])
            .expect("run's flags at the top level");
        assert!(cli.command.is_none());
        assert_eq!(cli.run.mode, Some(Mode::Realtime));
        assert_eq!(cli.run.rate_hz, Some(10000.0));
        // A subcommand is still one, and its arguments are its own.
        let cli = Cli::try_parse_from(["supervisor", "report", "runs/x"]).expect("report");
        assert!(matches!(cli.command, Some(Command::Report { .. })));
        // A session file without `run`, and no mixing of top-level flags with a subcommand.
        let cli = Cli::try_parse_from(["supervisor", "a.toml"]).expect("a session file");
        assert_eq!(cli.run.session, Some(PathBuf::from("a.toml")));
        assert!(Cli::try_parse_from(["supervisor", "--mode", "realtime", "report", "x"]).is_err());
    }

    #[test]
    fn embedded_default_is_spec_default() {
        let cfg = RunArgs::default().session_config().expect("valid");
        assert_eq!(cfg, SessionConfig::default());
    }

    #[test]
    fn flags_override_and_are_validated() {
        let a = RunArgs {
            rate_hz: Some(10_000.0),
            step_disturbance: vec!["all:2@2".into()],
            ..Default::default()
        };
        let cfg = a.session_config().expect("valid");
        assert_eq!(cfg.rate_hz, 10_000.0);
        assert_eq!(cfg.faults.len(), 1);
        let bad = RunArgs {
            rate_hz: Some(0.0),
            ..Default::default()
        };
        let msg = bad.session_config().unwrap_err().to_string();
        assert!(msg.contains("--rate-hz") && msg.contains('0'), "{msg}");
        for s in ["2:2.0", "x:1@1", "4:1@1", "2:a@1"] {
            let a = RunArgs {
                step_disturbance: vec![s.into()],
                ..Default::default()
            };
            assert!(a.session_config().is_err(), "{s}");
        }
        let a = RunArgs {
            sensor_noise: vec!["all:1e-5,1e-3,1e-2@7".into()],
            payload: vec!["5@2".into()],
            controller_stall: vec!["3@1+0.05".into()],
            kill_controller: vec!["2@1.5".into()],
            ..Default::default()
        };
        let cfg = a.session_config().expect("valid");
        assert_eq!(cfg.faults.len(), 4);
        let bad = RunArgs {
            payload: vec!["5@2".into()],
            kill_controller: vec!["all@1".into()],
            ..Default::default()
        };
        let msg = bad.session_config().unwrap_err().to_string();
        assert!(msg.contains("--kill-controller (fault[1].joint)"), "{msg}");
        for (field, v) in [
            ("--sensor-noise", "2:1,2"),
            ("--payload", "5"),
            ("--controller-stall", "3@1"),
            ("--kill-controller", "2"),
        ] {
            let mut a = RunArgs::default();
            match field {
                "--sensor-noise" => a.sensor_noise.push(v.into()),
                "--payload" => a.payload.push(v.into()),
                "--controller-stall" => a.controller_stall.push(v.into()),
                _ => a.kill_controller.push(v.into()),
            }
            let msg = a.session_config().unwrap_err().to_string();
            assert!(msg.contains(field), "{msg}");
        }
    }
}
