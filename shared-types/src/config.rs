//! The session file of SPEC §6 (TOML). Every key is optional with SPEC's default; unknown keys
//! are refused, and [`SessionConfig::validate`] names the key, the value and the rule it breaks.

use crate::JOINTS;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::Path;

/// Highest control rate a session accepts (Hz).
pub const MAX_RATE_HZ: f64 = 20_000.0;
/// Most control cycles one session may run: the trace is preallocated, so this bounds its memory.
pub const MAX_CYCLES: u64 = 1_000_000;
/// Most RK4 steps per control period.
pub const MAX_SUBSTEPS: u64 = 100_000;
/// Shortest deadline a real-time period may have (s): below the wake-up latency of any
/// machine, every command would miss.
pub const MIN_DEADLINE_S: f64 = 5e-6;
/// Longest injected controller stall (s): a lockstep plant gives up on a controller after 10 s.
pub const MAX_STALL_S: f64 = 5.0;

/// Why a session configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The session file could not be read.
    #[error("cannot read session file {path}: {source}")]
    Read {
        /// The file named by the user.
        path: String,
        /// What the operating system said.
        source: std::io::Error,
    },
    /// The file is not valid TOML or does not fit the schema (unknown key, wrong type...).
    #[error("session file {origin}: {message}")]
    Parse {
        /// The file name, or "embedded default" / "command line".
        origin: String,
        /// The TOML parser's message, with line and column.
        message: String,
    },
    /// A value is well-formed but breaks a rule.
    #[error("invalid {key} = {value}: {rule}")]
    Invalid {
        /// Dotted path of the key, e.g. `controller.nafc.sigma` or `fault[0].joint`.
        key: String,
        /// The offending value as given.
        value: String,
        /// The rule it breaks.
        rule: String,
    },
}

impl ConfigError {
    /// A rule violation of `key` holding `value`.
    pub fn invalid(
        key: impl Into<String>,
        value: impl fmt::Display,
        rule: impl Into<String>,
    ) -> Self {
        Self::Invalid {
            key: key.into(),
            value: value.to_string(),
            rule: rule.into(),
        }
    }
}

/// How the plant paces the control cycles (SPEC §4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Wait for every joint's command k before integrating: deterministic, as fast as the loop allows.
    #[default]
    Lockstep,
    /// Keep wall-clock periods with absolute deadlines; late commands are deadline misses.
    Realtime,
}

/// How joints are spread over controller processes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Topology {
    /// One controller process per joint (the paper's decentralised control).
    #[default]
    PerJoint,
    /// One controller process hosting every joint.
    Single,
}

/// Desired trajectory shape (SPEC §3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum TrajectoryShape {
    /// q_d = q0 + travel/2 (1 - cos(pi t / T)).
    #[default]
    Cosine,
    /// Fifth-order polynomial with zero velocity and acceleration at both ends.
    Quintic,
}

/// Which uncertainty estimator completes the voltage law (SPEC §2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ControllerKind {
    /// Nonlinear adaptive fuzzy controller (Sects. 3-4).
    #[default]
    Nafc,
    /// Robust nonlinear controller by time-delay estimation (eqs. 78-79).
    Rnc,
    /// F^ = 0: the nominal law alone.
    None,
}

/// How a process waits for the next sample or command in real time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum WaitStrategy {
    /// Block on an iceoryx2 WaitSet until notified.
    #[default]
    Event,
    /// Spin for a short budget, then block.
    Hybrid,
    /// Busy-poll: lowest latency, one core per waiting process.
    Spin,
}

/// How the plant waits for the start of each real-time period.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PacingStrategy {
    /// clock_nanosleep to the absolute start: no CPU between periods, but an idle vCPU wakes
    /// late (tens of us here).
    Sleep,
    /// Sleep to `spin_budget_us` before the start, then spin.
    Hybrid,
    /// Spin on the clock: the core never idles, so wake-ups on it are cheap.
    Spin,
}

/// Which cores the session's processes run on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum CorePlacement {
    /// Chosen at launch by the supervisor from the mode, the rate, the topology, the wait,
    /// the cores it may use and the cores other live sessions hold; the run's session file
    /// and summary say what it chose and why. The default.
    #[default]
    Auto,
    /// Unpinned: the scheduler moves processes to whichever core is free.
    Any,
    /// Plant on core 0, controllers on core 1.
    Split,
    /// Plant and every controller on one core (`shared_core`); the supervisor keeps off it.
    /// With the plant pacing by spin, that core never idles, so a notification wakes its reader with a
    /// context switch instead of a cross-core interrupt into an idle vCPU, and the other
    /// cores are left to the rest of the machine.
    Shared,
}

/// Core numbers a session file may name (Linux's CPU_SETSIZE).
pub const MAX_CORES: usize = 1024;

/// The whole session (SPEC §6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SessionConfig {
    /// Simulated duration D (s); the session runs N = D x rate cycles.
    pub duration_s: f64,
    /// Lockstep or real time.
    pub mode: Mode,
    /// Control rate (Hz), 1/Ts.
    pub rate_hz: f64,
    /// Controller processes: one per joint, or one for all.
    pub topology: Topology,
    /// Plant parameters.
    pub plant: PlantConfig,
    /// Desired trajectory.
    pub trajectory: TrajectoryConfig,
    /// Controller parameters.
    pub controller: ControllerConfig,
    /// Real-time options.
    pub realtime: RealtimeConfig,
    /// Supervision of the processes.
    pub supervisor: SupervisorConfig,
    /// Faults to inject, `[[fault]]` in the file.
    #[serde(rename = "fault")]
    pub faults: Vec<FaultConfig>,
}

/// `[plant]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantConfig {
    /// Start pose q(0) = q0 (rad); also the trajectory's start. Default upright (0, pi/2, 0).
    pub initial_q_rad: [f64; JOINTS],
    /// Fixed RK4 step h (s); must divide the control period.
    pub integration_step_s: f64,
    /// Viscous joint friction fv, tau_f = fv qd (N m s/rad).
    pub viscous_friction_n_m_s: [f64; JOINTS],
    /// Real time: periods without a valid command after which a joint gets the safe action.
    pub watchdog_periods: u32,
    /// What a joint gets once its watchdog trips.
    pub safe_action: SafeAction,
}

/// `[trajectory]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrajectoryConfig {
    /// Shape of the move.
    pub shape: TrajectoryShape,
    /// Distance each joint travels (rad).
    pub travel_rad: [f64; JOINTS],
    /// Duration of the move T (s).
    pub time_s: f64,
}

/// `[controller]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    /// Estimator completing the voltage law.
    pub kind: ControllerKind,
    /// Position gain kp of s = edot + kp e (1/s).
    pub kp: f64,
    /// Ratio of nominal to true motor parameters (R^ = ratio R, ...).
    pub estimate_ratio: f64,
    /// After an outage (a gap of more than `plant.watchdog_periods` cycles in what a
    /// controller answered), the time over which its joints re-enter the desired trajectory
    /// from where they are (s); 0 turns re-entry off.
    pub reentry_s: f64,
    /// Whether sustained saturation (16 of the last 64 commands at +/-u_max: a limit cycle)
    /// also starts a re-entry; off, the paper's law runs alone (as `compare` does).
    pub limit_cycle_reentry: bool,
    /// `[controller.nafc]`.
    pub nafc: NafcConfig,
    /// `[controller.rnc]`.
    pub rnc: RncConfig,
}

/// `[controller.nafc]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NafcConfig {
    /// Adaptation gain gamma of eq. (41).
    pub gamma: f64,
    /// Input scale of x1 = k1 e (1/rad).
    pub k1: f64,
    /// Input scale of x2 = k2 edot (s/rad).
    pub k2: f64,
    /// Width of the Gaussian membership functions.
    pub sigma: f64,
}

/// `[controller.rnc]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RncConfig {
    /// Time delay of the estimate (s), rounded to whole samples (at least one).
    pub delay_s: f64,
}

/// `[realtime]`: how processes wait and what they ask of the operating system.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealtimeConfig {
    /// Wait strategy of plant and controllers.
    pub wait: WaitStrategy,
    /// Commands must arrive within this fraction of the period after the sample is published.
    pub deadline_fraction: f64,
    /// Spin budget of the hybrid strategy before it blocks (us).
    pub spin_budget_us: f64,
    /// How the plant waits for each period's start; unset, spin when `cores = "shared"`
    /// (that core must not idle) and otherwise as `wait` (event sleeps).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub pacing: Option<PacingStrategy>,
    /// Core placement (core_affinity). Unpinned by default: on a shared 2-core machine the
    /// scheduler's freedom to move a process beats a fixed split (measured in `supervisor
    /// bench`); `shared` is what meets 10 kHz here.
    pub cores: CorePlacement,
    /// The core of `cores = "shared"`; unset, the highest core the supervisor may run on (it
    /// writes the one it chose into the run's session.toml).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub shared_core: Option<usize>,
    /// Ask for SCHED_FIFO and mlockall (granted only where permitted).
    pub rt: bool,
    /// SCHED_FIFO priority when `rt` is on (1-99).
    pub rt_priority: i32,
    /// Nice value of the plant and controllers (-20 to 19; below 0 needs CAP_SYS_NICE or
    /// RLIMIT_NICE). Under SCHED_OTHER a lower value gives them a larger share of a contended
    /// core and makes the load balancer move other work away from it.
    pub nice: i32,
}

/// Which joint a fault acts on: a 1-based index, as in the paper, or "all".
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum JointSelector {
    /// One joint, 1-based.
    One(i64),
    /// Every joint (sim3's disturbance).
    All(AllJoints),
}

/// The literal `"all"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AllJoints {
    /// Every joint.
    All,
}

impl JointSelector {
    /// Whether the 0-based joint `j` is selected.
    pub fn selects(&self, j: usize) -> bool {
        match *self {
            JointSelector::All(_) => true,
            JointSelector::One(n) => n >= 1 && (n - 1) as usize == j,
        }
    }
}

impl fmt::Display for JointSelector {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            JointSelector::One(n) => write!(f, "{n}"),
            JointSelector::All(_) => write!(f, "\"all\""),
        }
    }
}

/// One `[[fault]]` entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum FaultConfig {
    /// A constant disturbance voltage phi on the motor from `at_s` on (eq. 80).
    StepDisturbance {
        /// Joint(s) it acts on.
        joint: JointSelector,
        /// Start time (s).
        at_s: f64,
        /// phi (V).
        volts: f64,
    },
    /// Seeded Gaussian noise on the q, qd and Ia the plant publishes (its own state stays exact).
    SensorNoise {
        /// Joint(s) whose measurements are noisy.
        joint: JointSelector,
        /// Start time (s).
        #[serde(default)]
        at_s: f64,
        /// Standard deviation on q (rad).
        #[serde(default)]
        q_std_rad: f64,
        /// Standard deviation on qd (rad/s).
        #[serde(default)]
        qd_std_rad_s: f64,
        /// Standard deviation on Ia (A).
        #[serde(default)]
        ia_std_a: f64,
        /// Seed of the generator, so a noisy run repeats exactly.
        #[serde(default)]
        seed: u64,
    },
    /// An extra point mass at the tool (the origin of frame 3) from `at_s` on.
    Payload {
        /// Start time (s).
        at_s: f64,
        /// Mass (kg).
        mass_kg: f64,
    },
    /// A joint's controller stops answering for `duration_s` of wall time from `at_s` on.
    ControllerStall {
        /// The joint (one, 1-based).
        joint: JointSelector,
        /// Simulated time it stalls at (s).
        at_s: f64,
        /// Wall time it stays silent (s).
        duration_s: f64,
    },
    /// The supervisor SIGKILLs a joint's controller process at a simulated time.
    KillController {
        /// The joint (one, 1-based).
        joint: JointSelector,
        /// Simulated time of the kill (s).
        at_s: f64,
    },
}

/// What the plant applies to a joint whose controller has been silent too long.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum SafeAction {
    /// Keep the last valid voltage.
    #[default]
    Hold,
    /// Apply 0 V.
    Zero,
}

/// `[supervisor]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SupervisorConfig {
    /// Restarts allowed per joint's controller before the session fails.
    pub max_restarts: u32,
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        Self { max_restarts: 3 }
    }
}

impl Default for SessionConfig {
    fn default() -> Self {
        Self {
            duration_s: 5.0,
            mode: Mode::Lockstep,
            rate_hz: 1000.0,
            topology: Topology::PerJoint,
            plant: PlantConfig::default(),
            trajectory: TrajectoryConfig::default(),
            controller: ControllerConfig::default(),
            realtime: RealtimeConfig::default(),
            supervisor: SupervisorConfig::default(),
            faults: Vec::new(),
        }
    }
}

impl Default for PlantConfig {
    fn default() -> Self {
        Self {
            initial_q_rad: [0.0, std::f64::consts::FRAC_PI_2, 0.0],
            integration_step_s: 1e-5,
            viscous_friction_n_m_s: [0.0; JOINTS],
            watchdog_periods: 10,
            safe_action: SafeAction::Hold,
        }
    }
}

impl Default for TrajectoryConfig {
    fn default() -> Self {
        Self {
            shape: TrajectoryShape::Cosine,
            travel_rad: [2.0; JOINTS],
            time_s: 5.0,
        }
    }
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            kind: ControllerKind::Nafc,
            kp: 100.0,
            estimate_ratio: 0.8,
            reentry_s: 0.2,
            limit_cycle_reentry: true,
            nafc: NafcConfig::default(),
            rnc: RncConfig::default(),
        }
    }
}

impl Default for NafcConfig {
    fn default() -> Self {
        Self {
            gamma: 2000.0,
            k1: 1.0,
            k2: 1000.0,
            sigma: 3.0,
        }
    }
}

impl Default for RncConfig {
    fn default() -> Self {
        Self { delay_s: 0.001 }
    }
}

impl WaitStrategy {
    /// The name the session file uses.
    pub fn name(self) -> &'static str {
        match self {
            WaitStrategy::Event => "event",
            WaitStrategy::Hybrid => "hybrid",
            WaitStrategy::Spin => "spin",
        }
    }
}

impl RealtimeConfig {
    /// The hybrid spin budget (ns), rounded: plant and controllers use this one value.
    pub fn spin_budget_ns(&self) -> u64 {
        (self.spin_budget_us * 1e3).round() as u64
    }

    /// The core of one process, the plant's (`controller = false`) or a controller's, if
    /// it is pinned.
    /// `Auto` is resolved by the supervisor before any process starts (and `Shared` given its
    /// core), so what the processes read is always a placement they can apply.
    pub fn core(&self, controller: bool) -> Option<usize> {
        match self.cores {
            CorePlacement::Auto | CorePlacement::Any => None,
            CorePlacement::Split => Some(controller as usize),
            CorePlacement::Shared => self.shared_core,
        }
    }

    /// The plant's pacing, with the default resolved.
    pub fn pacing(&self) -> PacingStrategy {
        match (self.pacing, self.cores, self.wait) {
            (Some(p), _, _) => p,
            (None, CorePlacement::Shared, _) => PacingStrategy::Spin,
            (None, _, WaitStrategy::Event) => PacingStrategy::Sleep,
            (None, _, WaitStrategy::Hybrid) => PacingStrategy::Hybrid,
            (None, _, WaitStrategy::Spin) => PacingStrategy::Spin,
        }
    }
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        Self {
            wait: WaitStrategy::Event,
            deadline_fraction: 0.9,
            spin_budget_us: 50.0,
            pacing: None,
            cores: CorePlacement::Auto,
            shared_core: None,
            rt: false,
            rt_priority: 80,
            nice: 0,
        }
    }
}

/// A numeric rule: the predicate and how to say it.
fn check(key: &str, value: f64, ok: bool, rule: &str) -> Result<(), ConfigError> {
    if value.is_finite() && ok {
        Ok(())
    } else if !value.is_finite() {
        Err(ConfigError::invalid(key, value, "must be a finite number"))
    } else {
        Err(ConfigError::invalid(key, value, rule))
    }
}

fn positive(key: &str, value: f64) -> Result<(), ConfigError> {
    check(key, value, value > 0.0, "must be greater than 0")
}

fn finite_array(key: &str, values: &[f64]) -> Result<(), ConfigError> {
    for (i, v) in values.iter().enumerate() {
        check(&format!("{key}[{i}]"), *v, true, "")?;
    }
    Ok(())
}

/// The parser's message on one line, prefixed with where it is: "line L, column C: ...".
fn one_line_message(text: &str, e: &toml::de::Error) -> String {
    let what = e.message().trim().replace('\n', "; ");
    match e.span() {
        Some(span) => {
            let before = &text[..span.start.min(text.len())];
            let line = before.matches('\n').count() + 1;
            let line_start = before.rfind('\n').map_or(0, |i| i + 1);
            let column = before.len() - line_start + 1;
            match key_at(text, line_start) {
                Some(key) => format!("line {line}, column {column}: {key}: {what}"),
                None => format!("line {line}, column {column}: {what}"),
            }
        }
        None => what,
    }
}

/// The dotted key assigned on the line starting at byte `line_start`, if it is an assignment:
/// the nearest table header above it, then the name before `=`.
fn key_at(text: &str, line_start: usize) -> Option<String> {
    let line = text[line_start..].lines().next()?;
    let (name, _) = line.split_once('=')?;
    let name = name.trim();
    if name.is_empty() || name.starts_with('[') {
        return None;
    }
    let table = text[..line_start]
        .lines()
        .rev()
        .map(str::trim)
        .find(|l| l.starts_with('['))
        .map(|l| l.trim_matches(|c| c == '[' || c == ']').trim().to_string());
    Some(match table {
        Some(t) if !t.is_empty() => format!("{t}.{name}"),
        _ => name.to_string(),
    })
}

/// Whether `x` is within a relative 1e-9 of a whole number (at least 1); that number.
fn whole(x: f64) -> Option<u64> {
    let n = x.round();
    (n >= 1.0 && (x - n).abs() <= 1e-9 * n).then_some(n as u64)
}

impl SessionConfig {
    /// Parses a session file's text; `origin` names it in errors. The result is validated.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: SessionConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            origin: origin.to_string(),
            message: one_line_message(text, &e),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Reads and parses a session file.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// The session as TOML, every key spelled out.
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).unwrap_or_else(|e| format!("# cannot serialise session: {e}\n"))
    }

    /// Control period Ts (s).
    pub fn period_s(&self) -> f64 {
        1.0 / self.rate_hz
    }

    /// Control period (ns), rounded: every process's real-time schedule uses this one value.
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.rate_hz).round() as u64
    }

    /// Number of control cycles N = D x rate.
    pub fn cycles(&self) -> u64 {
        (self.duration_s * self.rate_hz).round() as u64
    }

    /// RK4 steps per control period.
    pub fn substeps(&self) -> u64 {
        (self.period_s() / self.plant.integration_step_s).round() as u64
    }

    /// Checks every rule; the first broken one is returned with its key and value.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check(
            "rate_hz",
            self.rate_hz,
            self.rate_hz > 0.0 && self.rate_hz <= MAX_RATE_HZ,
            &format!("must be greater than 0 and at most {MAX_RATE_HZ} Hz"),
        )?;
        positive("duration_s", self.duration_s)?;
        let cycles = self.duration_s * self.rate_hz;
        let Some(n) = whole(cycles) else {
            return Err(ConfigError::invalid(
                "duration_s",
                self.duration_s,
                format!(
                    "must be a whole number of control periods at rate_hz = {} (gives {cycles} cycles)",
                    self.rate_hz
                ),
            ));
        };
        if n > MAX_CYCLES {
            return Err(ConfigError::invalid(
                "duration_s",
                self.duration_s,
                format!("gives {n} cycles at rate_hz = {}; at most {MAX_CYCLES} (the trace is preallocated)", self.rate_hz),
            ));
        }
        finite_array("plant.initial_q_rad", &self.plant.initial_q_rad)?;
        let h = self.plant.integration_step_s;
        positive("plant.integration_step_s", h)?;
        if whole(self.period_s() / h).is_none_or(|n| n > MAX_SUBSTEPS) {
            return Err(ConfigError::invalid(
                "plant.integration_step_s",
                h,
                format!(
                    "must divide the control period 1/rate_hz = {} s into whole steps, at most {MAX_SUBSTEPS}",
                    self.period_s()
                ),
            ));
        }
        for (i, fv) in self.plant.viscous_friction_n_m_s.iter().enumerate() {
            check(
                &format!("plant.viscous_friction_n_m_s[{i}]"),
                *fv,
                *fv >= 0.0,
                "must be 0 or more",
            )?;
        }
        finite_array("trajectory.travel_rad", &self.trajectory.travel_rad)?;
        positive("trajectory.time_s", self.trajectory.time_s)?;
        let c = &self.controller;
        positive("controller.kp", c.kp)?;
        positive("controller.estimate_ratio", c.estimate_ratio)?;
        check(
            "controller.reentry_s",
            c.reentry_s,
            (0.0..=60.0).contains(&c.reentry_s),
            "must be from 0 (off) to 60 s",
        )?;
        check(
            "controller.nafc.gamma",
            c.nafc.gamma,
            c.nafc.gamma >= 0.0,
            "must be 0 or more",
        )?;
        positive("controller.nafc.k1", c.nafc.k1)?;
        positive("controller.nafc.k2", c.nafc.k2)?;
        check(
            "controller.nafc.sigma",
            c.nafc.sigma,
            c.nafc.sigma >= 0.04,
            "must be at least 0.04 (exp(1/sigma^2) must stay representable)",
        )?;
        check(
            "controller.rnc.delay_s",
            c.rnc.delay_s,
            c.rnc.delay_s > 0.0 && c.rnc.delay_s <= self.duration_s,
            "must be greater than 0 and at most duration_s",
        )?;
        let rt = &self.realtime;
        check(
            "realtime.deadline_fraction",
            rt.deadline_fraction,
            rt.deadline_fraction > 0.0 && rt.deadline_fraction <= 1.0,
            "must be greater than 0 and at most 1 (the deadline lies inside the period)",
        )?;
        if rt.deadline_fraction * self.period_s() < MIN_DEADLINE_S {
            return Err(ConfigError::invalid(
                "realtime.deadline_fraction",
                rt.deadline_fraction,
                format!(
                    "gives a deadline of {} s at rate_hz = {}; at least {MIN_DEADLINE_S} s",
                    rt.deadline_fraction * self.period_s(),
                    self.rate_hz
                ),
            ));
        }
        check(
            "realtime.spin_budget_us",
            rt.spin_budget_us,
            (0.0..=1e6).contains(&rt.spin_budget_us),
            "must be from 0 to 1e6 us",
        )?;
        if rt.rt && rt.wait == WaitStrategy::Spin {
            return Err(ConfigError::invalid(
                "realtime.wait",
                "\"spin\"",
                "cannot be combined with realtime.rt = true: a busy-polling SCHED_FIFO process starves its core until RT throttling stalls it",
            ));
        }
        if rt.cores == CorePlacement::Shared && rt.wait != WaitStrategy::Event {
            return Err(ConfigError::invalid(
                "realtime.wait",
                format!("\"{}\"", rt.wait.name()),
                "cannot be combined with realtime.cores = \"shared\": every process is on one core, where a reader that spins holds the core its writer needs; use \"event\"",
            ));
        }
        if rt.rt && rt.pacing() == PacingStrategy::Spin {
            return Err(ConfigError::invalid(
                "realtime.pacing",
                "\"spin\"",
                "cannot be combined with realtime.rt = true: a SCHED_FIFO plant spinning between periods starves its core until RT throttling stalls it (cores = \"shared\" paces by spin unless pacing says otherwise)",
            ));
        }
        // Whether shared_core exists on this machine is checked at launch, not here: a session
        // file is valid or not whatever machine reads it.
        if let Some(core) = rt.shared_core {
            if core >= MAX_CORES {
                return Err(ConfigError::invalid(
                    "realtime.shared_core",
                    core,
                    format!("must be a core number below {MAX_CORES}"),
                ));
            }
        }
        if !(-20..=19).contains(&rt.nice) {
            return Err(ConfigError::invalid(
                "realtime.nice",
                rt.nice,
                "must be a nice value from -20 to 19",
            ));
        }
        if !(1..=99).contains(&rt.rt_priority) {
            return Err(ConfigError::invalid(
                "realtime.rt_priority",
                rt.rt_priority,
                "must be a SCHED_FIFO priority from 1 to 99",
            ));
        }
        if self.plant.watchdog_periods == 0 {
            return Err(ConfigError::invalid(
                "plant.watchdog_periods",
                0,
                "must be at least 1",
            ));
        }
        for (i, fault) in self.faults.iter().enumerate() {
            let key = format!("fault[{i}]");
            fault.validate(&key)?;
            let process_fault = matches!(
                fault,
                FaultConfig::ControllerStall { .. } | FaultConfig::KillController { .. }
            );
            if process_fault && fault.at_s() >= self.duration_s {
                return Err(ConfigError::invalid(
                    format!("{key}.at_s"),
                    fault.at_s(),
                    format!(
                        "must be before the end of the session (duration_s = {})",
                        self.duration_s
                    ),
                ));
            }
        }
        Ok(())
    }
}

impl FaultConfig {
    /// The simulated time the fault starts (s).
    pub fn at_s(&self) -> f64 {
        match self {
            FaultConfig::StepDisturbance { at_s, .. }
            | FaultConfig::SensorNoise { at_s, .. }
            | FaultConfig::Payload { at_s, .. }
            | FaultConfig::ControllerStall { at_s, .. }
            | FaultConfig::KillController { at_s, .. } => *at_s,
        }
    }

    fn validate(&self, key: &str) -> Result<(), ConfigError> {
        let at = self.at_s();
        check(&format!("{key}.at_s"), at, at >= 0.0, "must be 0 or more")?;
        match self {
            FaultConfig::StepDisturbance { joint, volts, .. } => {
                validate_joint(&format!("{key}.joint"), joint)?;
                check(&format!("{key}.volts"), *volts, true, "")
            }
            FaultConfig::SensorNoise {
                joint,
                q_std_rad,
                qd_std_rad_s,
                ia_std_a,
                ..
            } => {
                validate_joint(&format!("{key}.joint"), joint)?;
                for (name, v) in [
                    ("q_std_rad", q_std_rad),
                    ("qd_std_rad_s", qd_std_rad_s),
                    ("ia_std_a", ia_std_a),
                ] {
                    check(&format!("{key}.{name}"), *v, *v >= 0.0, "must be 0 or more")?;
                }
                Ok(())
            }
            FaultConfig::Payload { mass_kg, .. } => check(
                &format!("{key}.mass_kg"),
                *mass_kg,
                *mass_kg > 0.0,
                "must be greater than 0",
            ),
            FaultConfig::ControllerStall {
                joint, duration_s, ..
            } => {
                validate_single_joint(&format!("{key}.joint"), joint)?;
                check(
                    &format!("{key}.duration_s"),
                    *duration_s,
                    *duration_s > 0.0 && *duration_s <= MAX_STALL_S,
                    &format!("must be greater than 0 and at most {MAX_STALL_S} s"),
                )
            }
            FaultConfig::KillController { joint, .. } => {
                validate_single_joint(&format!("{key}.joint"), joint)
            }
        }
    }
}

fn validate_single_joint(key: &str, joint: &JointSelector) -> Result<(), ConfigError> {
    match joint {
        JointSelector::All(_) => Err(ConfigError::invalid(
            key,
            joint,
            format!("must be one joint from 1 to {JOINTS}: a process fault acts on one controller"),
        )),
        _ => validate_joint(key, joint),
    }
}

fn validate_joint(key: &str, joint: &JointSelector) -> Result<(), ConfigError> {
    match joint {
        JointSelector::One(n) if !(1..=JOINTS as i64).contains(n) => Err(ConfigError::invalid(
            key,
            n,
            format!("must be a joint from 1 to {JOINTS}, or \"all\""),
        )),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<SessionConfig, ConfigError> {
        SessionConfig::from_toml_str(text, "test.toml")
    }

    #[test]
    fn empty_file_is_spec_default() {
        let cfg = parse("").expect("empty file is valid");
        assert_eq!(cfg, SessionConfig::default());
        assert_eq!(cfg.cycles(), 5000);
        assert_eq!(cfg.substeps(), 100);
        assert_eq!(cfg.controller.nafc.k2, 1000.0);
        assert_eq!(cfg.plant.initial_q_rad[1], std::f64::consts::FRAC_PI_2);
    }

    #[test]
    fn spec_example_file_parses() {
        let text = r#"
            duration_s = 5.0
            mode = "lockstep"
            rate_hz = 1000.0
            [plant]
            initial_q_rad = [0.0, 1.5707963267948966, 0.0]
            [trajectory]
            shape = "cosine"
            travel_rad = [2.0, 2.0, 2.0]
            time_s = 5.0
            [controller]
            kind = "nafc"
            kp = 100.0
            estimate_ratio = 0.8
            [controller.nafc]
            gamma = 2000.0
            k1 = 1.0
            k2 = 1000.0
            sigma = 3.0
            [controller.rnc]
            delay_s = 0.001
            [[fault]]
            kind = "step_disturbance"
            joint = 2
            at_s = 2.0
            volts = 2.0
            [[fault]]
            kind = "step_disturbance"
            joint = "all"
            at_s = 2.0
            volts = 2.0
        "#;
        let cfg = parse(text).expect("SPEC's example is valid");
        assert_eq!(cfg.faults.len(), 2);
        let FaultConfig::StepDisturbance { joint, .. } = &cfg.faults[1] else {
            panic!("a step disturbance")
        };
        assert!(joint.selects(0) && joint.selects(2));
        let FaultConfig::StepDisturbance { joint, .. } = &cfg.faults[0] else {
            panic!("a step disturbance")
        };
        assert!(joint.selects(1) && !joint.selects(0));
        let again = parse(&cfg.to_toml_string()).expect("round trip");
        assert_eq!(again, cfg);
    }

    fn invalid_key(text: &str) -> String {
        match parse(text) {
            Err(ConfigError::Invalid { key, .. }) => key,
            other => panic!("expected a rule violation for {text:?}, got {other:?}"),
        }
    }

    #[test]
    fn rule_violations_name_the_key() {
        assert_eq!(invalid_key("rate_hz = 0.0"), "rate_hz");
        assert_eq!(invalid_key("rate_hz = -5.0"), "rate_hz");
        assert_eq!(invalid_key("rate_hz = 25000.0"), "rate_hz");
        assert_eq!(invalid_key("rate_hz = nan"), "rate_hz");
        assert_eq!(invalid_key("duration_s = 0.0"), "duration_s");
        assert_eq!(invalid_key("duration_s = 0.00055"), "duration_s");
        assert_eq!(
            invalid_key("[plant]\nintegration_step_s = 3e-5"),
            "plant.integration_step_s"
        );
        assert_eq!(
            invalid_key("[plant]\ninitial_q_rad = [0.0, inf, 0.0]"),
            "plant.initial_q_rad[1]"
        );
        assert_eq!(
            invalid_key("[controller.nafc]\nsigma = 0.0"),
            "controller.nafc.sigma"
        );
        assert_eq!(
            invalid_key(
                "[[fault]]\nkind = \"step_disturbance\"\njoint = 4\nat_s = 1.0\nvolts = 2.0"
            ),
            "fault[0].joint"
        );
        assert_eq!(
            invalid_key(
                "[[fault]]\nkind = \"step_disturbance\"\njoint = 0\nat_s = 1.0\nvolts = 2.0"
            ),
            "fault[0].joint"
        );
    }

    #[test]
    fn pacing_follows_wait_unless_cores_are_shared_or_it_is_set() {
        let pacing = |text: &str| parse(text).expect("valid").realtime.pacing();
        assert_eq!(pacing(""), PacingStrategy::Sleep);
        assert_eq!(
            pacing("[realtime]\nwait = \"hybrid\""),
            PacingStrategy::Hybrid
        );
        assert_eq!(pacing("[realtime]\nwait = \"spin\""), PacingStrategy::Spin);
        assert_eq!(
            pacing("[realtime]\ncores = \"shared\""),
            PacingStrategy::Spin
        );
        assert_eq!(
            pacing("[realtime]\ncores = \"shared\"\npacing = \"hybrid\""),
            PacingStrategy::Hybrid
        );
        assert_eq!(
            pacing("[realtime]\nwait = \"spin\"\npacing = \"sleep\""),
            PacingStrategy::Sleep
        );
        let rt = |text: &str| parse(text).expect("valid").realtime;
        let split = rt("[realtime]\ncores = \"split\"");
        assert_eq!((split.core(false), split.core(true)), (Some(0), Some(1)));
        // Unresolved (the supervisor fills it in at launch): nobody is pinned.
        let shared = rt("[realtime]\ncores = \"shared\"");
        assert_eq!((shared.core(false), shared.core(true)), (None, None));
        assert_eq!(rt("").cores, CorePlacement::Auto);
        assert_eq!(rt("[realtime]\nshared_core = 7").shared_core, Some(7));
        let chosen = rt("[realtime]\ncores = \"shared\"\nshared_core = 0");
        assert_eq!((chosen.core(false), chosen.core(true)), (Some(0), Some(0)));
        assert_eq!(rt("").core(true), None);
        assert_eq!(
            invalid_key("[realtime]\ncores = \"shared\"\nshared_core = 4096"),
            "realtime.shared_core"
        );
        // What is written back reads the same.
        let cfg = parse("[realtime]\ncores = \"shared\"\npacing = \"hybrid\"").expect("valid");
        assert_eq!(parse(&cfg.to_toml_string()).expect("round trip"), cfg);
    }

    #[test]
    fn shared_cores_need_event_waits_and_rt_refuses_spin_pacing() {
        for wait in ["hybrid", "spin"] {
            let text = format!("[realtime]\ncores = \"shared\"\nwait = \"{wait}\"");
            let msg = parse(&text).unwrap_err().to_string();
            assert!(
                msg.contains("realtime.wait") && msg.contains(wait) && msg.contains("one core"),
                "{msg}"
            );
        }
        for text in [
            "[realtime]\nrt = true\ncores = \"shared\"",
            "[realtime]\nrt = true\npacing = \"spin\"",
        ] {
            let msg = parse(text).unwrap_err().to_string();
            assert!(
                msg.contains("realtime.pacing") && msg.contains("throttling"),
                "{msg}"
            );
        }
        parse("[realtime]\nrt = true\ncores = \"shared\"\npacing = \"hybrid\"")
            .expect("SCHED_FIFO on a shared core that sleeps between periods");
        let msg = parse("[realtime]\ncores = \"all\"")
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("realtime.cores") && msg.contains("shared"),
            "{msg}"
        );
    }

    #[test]
    fn every_fault_kind_parses_and_is_checked() {
        let cfg = parse(
            "[[fault]]\nkind = \"sensor_noise\"\njoint = \"all\"\nq_std_rad = 1e-6\nseed = 7\n\
             [[fault]]\nkind = \"payload\"\nat_s = 2.0\nmass_kg = 3.0\n\
             [[fault]]\nkind = \"controller_stall\"\njoint = 1\nat_s = 1.0\nduration_s = 0.05\n\
             [[fault]]\nkind = \"kill_controller\"\njoint = 3\nat_s = 1.5\n",
        )
        .expect("valid");
        assert_eq!(cfg.faults.len(), 4);
        assert_eq!(
            invalid_key("[[fault]]\nkind = \"kill_controller\"\njoint = \"all\"\nat_s = 1.0"),
            "fault[0].joint"
        );
        assert_eq!(
            invalid_key("[[fault]]\nkind = \"payload\"\nat_s = 1.0\nmass_kg = -1.0"),
            "fault[0].mass_kg"
        );
        assert_eq!(
            invalid_key(
                "[[fault]]\nkind = \"controller_stall\"\njoint = 2\nat_s = 1.0\nduration_s = 0.0"
            ),
            "fault[0].duration_s"
        );
        assert_eq!(
            invalid_key("[[fault]]\nkind = \"sensor_noise\"\njoint = 2\nia_std_a = nan"),
            "fault[0].ia_std_a"
        );
    }

    #[test]
    fn invalid_message_has_key_value_and_rule() {
        let msg = parse("rate_hz = 25000.0").unwrap_err().to_string();
        assert!(
            msg.contains("rate_hz") && msg.contains("25000") && msg.contains("at most"),
            "{msg}"
        );
    }

    #[test]
    fn schema_errors_are_parse_errors_with_location() {
        for text in [
            "rate_hz = \"fast\"",
            "ratehz = 1000.0",
            "[controller]\nkind = \"pid\"",
            "[[fault]]\nkind = \"meteor\"",
            "duration_s = = 5",
            "[controller.nafc]\nsigma = 3.0\nsigmma = 2.0",
        ] {
            match parse(text) {
                Err(ConfigError::Parse { message, .. }) => {
                    assert!(message.contains("line"), "{text:?}: {message}")
                }
                other => panic!("expected a parse error for {text:?}, got {other:?}"),
            }
        }
    }

    #[test]
    fn unreadable_file_is_a_read_error() {
        let e = SessionConfig::from_file(Path::new("/nonexistent/session.toml")).unwrap_err();
        assert!(matches!(e, ConfigError::Read { .. }), "{e}");
    }
}
