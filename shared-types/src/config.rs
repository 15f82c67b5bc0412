//! The session file of SPEC §6 (TOML). Every key is optional with SPEC's default; unknown keys
//! are refused, and [`SessionConfig::validate`] names the key, the value and the rule it breaks.

use crate::arm::PAPER_LINKS;
use crate::input::{elide, read_text, ReadError, SESSION_FILE};
use crate::{MotorParams, NominalModel, JOINTS, PAPER_MOTOR};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};

/// Highest control rate a session accepts (Hz).
pub const MAX_RATE_HZ: f64 = 20_000.0;
/// Most control cycles one session may run: 11.6 days at 10 kHz, 116 days at 1 kHz. A bound on
/// a session's length, not on memory: the plant's trace and timing pass through rings, so its
/// memory does not grow with the session, and the report's plots read at most
/// `PLOT_ROWS` of a trace.
pub const MAX_CYCLES: u64 = 10_000_000_000;
/// Largest `controller.nafc.robust.damping_factor`: beyond it R_fb is at its floor for any
/// motor near the nameplate.
pub const MAX_DAMPING_FACTOR: f64 = 100.0;
/// Most RK4 steps per control period.
pub const MAX_SUBSTEPS: u64 = 100_000;
/// Shortest deadline a real-time period may have (s): below the wake-up latency of any
/// machine, every command would miss.
pub const MIN_DEADLINE_S: f64 = 5e-6;
/// Longest injected controller stall (s): a lockstep plant gives up on a controller after 10 s.
pub const MAX_STALL_S: f64 = 5.0;

/// Most the nominal model may be off the nameplate, as a factor either way (eq. 11): an
/// estimate more than an order of magnitude from the motor it describes is not a model of
/// it, and far enough out (5e-324) R^, kb^ and r^ underflow to 0 and kb^/r^ is NaN.
pub const MAX_ESTIMATE_FACTOR: f64 = 10.0;
/// Real-axis stability limit of classical RK4: a decay of rate lambda is integrated stably
/// only while h lambda is at most this.
pub const RK4_STABILITY_LIMIT: f64 = 2.785;
/// Reach of the tool from joint 2's axis, a2 + a3 of SPEC Table 2 (m); plant-proc's arm
/// tests check it against the DH chain.
pub const TOOL_REACH_M: f64 = PAPER_LINKS[1].a_m + PAPER_LINKS[2].a_m;
pub use crate::arm::GRAVITY_M_S2;

/// Fastest joint speed motor `m` reaches at u_max with no load, u_max r / Kb (rad/s): the
/// back-emf then cancels the supply.
pub fn no_load_speed_rad_s(m: &MotorParams) -> f64 {
    m.max_voltage_v * m.gear_ratio / m.back_emf_v_s_per_rad
}

/// Joint torque motor `m` gives at stall with u_max applied, Km (u_max / R) / r (N m).
pub fn stall_torque_n_m(m: &MotorParams) -> f64 {
    m.torque_constant_n_m_per_a * (m.max_voltage_v / m.resistance_ohm) / m.gear_ratio
}

/// Heaviest payload joint 2's motor `m` could hold at the tool even if the arm weighed
/// nothing: its gravity torque on joint 2 at full reach equals the stall torque (kg).
pub fn max_payload_kg(m: &MotorParams) -> f64 {
    stall_torque_n_m(m) / (GRAVITY_M_S2 * TOOL_REACH_M)
}

/// Highest viscous joint friction RK4 integrates stably at step `h` (N m s/rad) on motor `m`.
/// The friction decays the joint speed at r^2 fv / (J + r^2 D) (SPEC §1's state equation), at
/// most r^2 fv / J with J the rotor inertia, so h r^2 fv / J <= [`RK4_STABILITY_LIMIT`] keeps
/// it stable whatever the pose; a stiffer friction makes the integration diverge.
pub fn max_viscous_friction_n_m_s(h: f64, m: &MotorParams) -> f64 {
    RK4_STABILITY_LIMIT * m.rotor_inertia_kg_m2 / (h * m.gear_ratio * m.gear_ratio)
}

/// Why a session configuration was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The session file could not be read (missing, not a regular file, too large...).
    #[error(transparent)]
    Read(#[from] ReadError),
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
    /// A rule violation of `key` holding `value` (elided if long, so the message stays one
    /// readable line).
    pub fn invalid(
        key: impl Into<String>,
        value: impl fmt::Display,
        rule: impl Into<String>,
    ) -> Self {
        Self::Invalid {
            key: key.into(),
            value: elide(&short_number(value.to_string())),
            rule: rule.into(),
        }
    }
}

/// `text`, or the number it is as [`number`] writes it when Rust's `Display` wrote it out
/// in full (1e300 has 301 digits, 1e-300 as many zeros).
fn short_number(text: String) -> String {
    match text.parse::<f64>() {
        Ok(x) if x.is_finite() && text.len() > 20 => number(x),
        _ => text,
    }
}

/// How the plant paces the control cycles (SPEC §4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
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
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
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

/// What the controllers track (`trajectory.reference`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ReferenceSource {
    /// The move of `[trajectory]`, a function of k that every controller computes itself.
    #[default]
    Move,
    /// Points another process publishes on the session's reference service while it runs;
    /// the arm holds q0 until the first applies. The plant forwards the reference in force in
    /// each sample and records the points it applied in `references.csv`.
    Service,
    /// The points of `trajectory.reference_file` (a `references.csv`), as a recorded service
    /// reference is replayed.
    File,
}

/// Which uncertainty estimator completes the voltage law (SPEC §2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum ControllerKind {
    /// Nonlinear adaptive fuzzy controller (Sects. 3-4).
    #[default]
    Nafc,
    /// Robust nonlinear controller by time-delay estimation (eqs. 78-79).
    Rnc,
    /// F^ = 0: the nominal law alone.
    None,
}

/// How the NAFC adapts its fuzzy estimator (`controller.nafc.adaptation`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum Adaptation {
    /// Eq. (41) as the paper gives it.
    #[default]
    Paper,
    /// Eq. (41) with robust-adaptive modifications (`[controller.nafc.robust]`,
    /// docs/model.md): a dead zone, the estimate's shape over edot projected onto a bounded
    /// set, and the per-sample step of a reference rate.
    Robust,
}

/// How a process waits for the next sample or command in real time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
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
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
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
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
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
    #[serde(rename = "fault", deserialize_with = "faults")]
    pub faults: Vec<FaultConfig>,
    /// The iceoryx2 domain the session's processes meet in (its own file prefix and root
    /// path); none is iceoryx2's default domain. Sessions in two domains share nothing, as
    /// on two hosts.
    pub domain: Option<String>,
    /// `[link]`: the session seen, and joined, from other hosts.
    pub link: LinkConfig,
    /// `[trace]`: which samples the run's trace keeps.
    pub trace: TraceConfig,
}

/// Characters a domain name may have at most: it becomes part of every shared-memory file
/// name, which Linux limits to 255 bytes with iceoryx2's hashes and suffixes.
pub const MAX_DOMAIN_CHARS: usize = 32;

/// How the session file spells `value` (`per-joint`, `event`, `auto`): what reports and
/// tables print, never Rust's own names. A value serde does not spell as one string is
/// given as its JSON.
pub fn spelling<T: Serialize>(value: &T) -> String {
    match serde_json::to_value(value) {
        Ok(serde_json::Value::String(s)) => s,
        Ok(other) => other.to_string(),
        Err(e) => format!("({e})"),
    }
}

/// The environment variable naming the iceoryx2 domain of whatever names none (as
/// `ROS_DOMAIN_ID` does for ROS 2): a `--domain` flag or a session's `domain` key wins.
pub const DOMAIN_ENV: &str = "NAFC_DOMAIN";

/// `given`, or else the domain [`DOMAIN_ENV`] names (validated; unset or empty is none).
pub fn domain_or_environment(given: Option<&str>) -> Result<Option<String>, ConfigError> {
    if let Some(d) = given {
        return Ok(Some(d.to_string()));
    }
    let key = format!("{DOMAIN_ENV} (environment)");
    match std::env::var(DOMAIN_ENV) {
        Ok(d) if d.is_empty() => Ok(None),
        Ok(d) => validate_domain(&key, &d).map(|_| Some(d)),
        Err(std::env::VarError::NotPresent) => Ok(None),
        // Not UTF-8, so not ASCII: refused with the rule.
        Err(std::env::VarError::NotUnicode(v)) => {
            validate_domain(&key, &v.to_string_lossy()).map(|_| None)
        }
    }
}

/// The network link a session's streams cross hosts by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum LinkKind {
    /// None: the session stays on its machine.
    #[default]
    None,
    /// Zenoh: the state and command streams are put on Zenoh, and remote joints' commands
    /// come back by it.
    Zenoh,
}

/// `[link]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkConfig {
    /// Which link, if any.
    pub kind: LinkKind,
    /// A Zenoh configuration file (JSON5), read at launch; without one the link stays on
    /// this machine's loopback, with scouting off.
    pub zenoh_config: Option<PathBuf>,
    /// Joints (1-based) whose controllers run on another host and reach the plant over the
    /// link (`supervisor join`); the supervisor starts no local controller for them.
    pub remote_joints: Vec<usize>,
    /// How long the plant waits for the remote joints' controllers to join (s).
    pub join_timeout_s: f64,
    /// The file of the secret that authenticates every frame on the link (0600, this
    /// user's, at least 32 bytes; [`crate::link::LinkSecret`]); host B's `join` reads its own
    /// copy. A session with remote joints needs it, unless `insecure`.
    pub secret_file: Option<PathBuf>,
    /// Remote joints without a secret: anyone who reaches the link can drive them.
    pub insecure: bool,
}

impl LinkConfig {
    /// `remote_joints` as a mask, bit j for joint j + 1 (out-of-range joints, which
    /// validation refuses, are left out).
    pub fn remote_mask(&self) -> u32 {
        self.remote_joints
            .iter()
            .filter(|j| (1..=JOINTS).contains(j))
            .fold(0, |m, j| m | 1 << (j - 1))
    }
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            kind: LinkKind::None,
            zenoh_config: None,
            remote_joints: Vec::new(),
            join_timeout_s: 60.0,
            secret_file: None,
            insecure: false,
        }
    }
}

/// `[plant]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlantConfig {
    /// Start pose q(0) = q0 (rad); also the trajectory's start. Default upright (0, pi/2, 0).
    #[serde(deserialize_with = "per_joint")]
    pub initial_q_rad: [f64; JOINTS],
    /// Fixed RK4 step h (s); must divide the control period.
    pub integration_step_s: f64,
    /// Viscous joint friction fv, tau_f = fv qd (N m s/rad).
    #[serde(deserialize_with = "per_joint")]
    pub viscous_friction_n_m_s: [f64; JOINTS],
    /// Real time: periods without a valid command after which a joint gets the safe action.
    pub watchdog_periods: u32,
    /// What a joint gets once its watchdog trips.
    pub safe_action: SafeAction,
    /// How long after the last tripped watchdog clears the plant still flags its samples as
    /// recovering (`SAMPLE_RECOVERING`), so that the controllers of every joint, the coupled
    /// ones too, know the arm is coming back from an outage (s).
    pub recovery_s: f64,
    /// `[plant.links]`: the arm's mass properties.
    pub links: LinksConfig,
    /// `[plant.motors]`: the motors the plant simulates.
    pub motors: MotorsConfig,
}

/// `[plant.links]`: each link's mass properties, the value (Tables 2-3 by default) times a
/// scale (1 by default), so that a campaign can set either. The DH geometry stays the paper's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinksConfig {
    /// Link masses (kg).
    #[serde(deserialize_with = "per_joint")]
    pub mass_kg: [f64; JOINTS],
    /// Factors on `mass_kg`.
    #[serde(deserialize_with = "per_joint")]
    pub mass_scale: [f64; JOINTS],
    /// Centres of mass, each in its link's frame (m).
    pub com_m: [[f64; 3]; JOINTS],
    /// Factors on each `com_m`.
    #[serde(deserialize_with = "per_joint")]
    pub com_scale: [f64; JOINTS],
    /// Principal moments of inertia about each COM, along its link frame's axes (kg m^2).
    pub inertia_kg_m2: [[f64; 3]; JOINTS],
    /// Factors on each `inertia_kg_m2`.
    #[serde(deserialize_with = "per_joint")]
    pub inertia_scale: [f64; JOINTS],
}

impl LinksConfig {
    /// Link `i`'s mass (kg).
    pub fn mass_kg(&self, i: usize) -> f64 {
        self.mass_kg[i] * self.mass_scale[i]
    }

    /// Link `i`'s centre of mass in its frame (m).
    pub fn com_m(&self, i: usize) -> [f64; 3] {
        self.com_m[i].map(|c| c * self.com_scale[i])
    }

    /// Link `i`'s principal moments of inertia about its COM (kg m^2).
    pub fn inertia_kg_m2(&self, i: usize) -> [f64; 3] {
        self.inertia_kg_m2[i].map(|m| m * self.inertia_scale[i])
    }
}

/// `[plant.motors]`: the constants of each joint's motor as the plant simulates it (Table 4
/// by default). The controllers' nominal model stays `controller.estimate_ratio` times the
/// nameplate (eq. 11), so changing these is a real mismatch between plant and model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MotorsConfig {
    /// Armature resistance R (Ohm).
    #[serde(deserialize_with = "per_joint")]
    pub resistance_ohm: [f64; JOINTS],
    /// Armature inductance L (H).
    #[serde(deserialize_with = "per_joint")]
    pub inductance_h: [f64; JOINTS],
    /// Torque constant Km (N m/A).
    #[serde(deserialize_with = "per_joint")]
    pub torque_constant_n_m_per_a: [f64; JOINTS],
    /// Back-emf constant Kb (V s/rad).
    #[serde(deserialize_with = "per_joint")]
    pub back_emf_v_s_per_rad: [f64; JOINTS],
    /// Rotor inertia J (kg m^2).
    #[serde(deserialize_with = "per_joint")]
    pub rotor_inertia_kg_m2: [f64; JOINTS],
    /// Rotor viscous damping B (N m s/rad).
    #[serde(deserialize_with = "per_joint")]
    pub damping_n_m_s_per_rad: [f64; JOINTS],
    /// Gear reduction r (joint rad per motor rad).
    #[serde(deserialize_with = "per_joint")]
    pub gear_ratio: [f64; JOINTS],
}

impl MotorsConfig {
    /// Joint `j`'s motor; the supply limit u_max stays the nameplate's.
    pub fn motor(&self, j: usize) -> MotorParams {
        MotorParams {
            resistance_ohm: self.resistance_ohm[j],
            back_emf_v_s_per_rad: self.back_emf_v_s_per_rad[j],
            torque_constant_n_m_per_a: self.torque_constant_n_m_per_a[j],
            inductance_h: self.inductance_h[j],
            rotor_inertia_kg_m2: self.rotor_inertia_kg_m2[j],
            damping_n_m_s_per_rad: self.damping_n_m_s_per_rad[j],
            gear_ratio: self.gear_ratio[j],
            max_voltage_v: PAPER_MOTOR.max_voltage_v,
        }
    }
}

/// `[trajectory]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrajectoryConfig {
    /// Shape of the move.
    pub shape: TrajectoryShape,
    /// Distance each joint travels (rad).
    #[serde(deserialize_with = "per_joint")]
    pub travel_rad: [f64; JOINTS],
    /// Duration of the move T (s).
    pub time_s: f64,
    /// Whether the move goes back and forth for as long as the session runs (period 2T)
    /// instead of holding at q0 + travel after T.
    pub repeat: bool,
    /// What the controllers track: this move, or an external reference.
    pub reference: ReferenceSource,
    /// With `reference = "file"`: the points, as `references.csv` holds them.
    pub reference_file: Option<PathBuf>,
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
    /// Whether a sustained limit cycle (16 of each 64 commands at +/-u_max for 0.2 s, |e| not
    /// decaying) also starts a re-entry; a start transient does not. Off, the paper's law
    /// runs alone (as `compare` does).
    pub limit_cycle_reentry: bool,
    /// Whether, while the plant flags recovery from an outage, the NAFC keeps the shape of F^
    /// over edot that it last learned while tracking (within half of it); off, the paper's
    /// law adapts alone then too.
    pub shape_guard: bool,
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
    /// Eq. (41) as printed, or with the robust modifications of `robust`.
    pub adaptation: Adaptation,
    /// `[controller.nafc.robust]`: used when `adaptation = "robust"`.
    pub robust: RobustAdaptationConfig,
}

/// `[controller.nafc.robust]`: the robust-adaptive modifications of eq. (41) (docs/model.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobustAdaptationConfig {
    /// Dead zone on s = edot + kp e: no adaptation while |s| is below it (rad/s).
    pub dead_zone_rad_s: f64,
    /// Bound on each rule row's odd and even parts over edot at `reference_rate_hz` (V),
    /// scaled with the rate: the derivative action the estimate may learn.
    pub shape_bound_v: f64,
    /// Boundary layer of the smooth projection, a share of the bound: the projection starts
    /// to bend the update at 1/sqrt(1 + this) of the bound.
    pub projection_boundary: f64,
    /// Rate at which gamma is the paper's (Hz): the per-sample step Ts alpha is held at its
    /// value there, and the shape bound scales with rate / this.
    pub reference_rate_hz: f64,
    /// c at `reference_rate_hz`: the law feeds back R_fb Ia with R_fb = R - c kp L of the
    /// motor it identifies online (at most R^), since the current loop is damped only while
    /// the true R exceeds the fed-back resistance by about kp L (docs/model.md).
    pub damping_factor: f64,
    /// Added to c per decade of rate below `reference_rate_hz` (taken off above it): the
    /// sampled loop needs more damping at lower rates.
    pub damping_factor_per_decade: f64,
    /// The least R_fb, a share of R^: a floor under the identified feedback.
    pub min_resistance_share: f64,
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
    /// Spin budget of the hybrid strategy before it blocks, and of hybrid pacing before the
    /// period start (us); unset, [`DEFAULT_SPIN_BUDGET_US`], or what auto chooses for the
    /// placement it picks (the run's session.toml then says it).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub spin_budget_us: Option<f64>,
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
    /// Ask for SCHED_FIFO and mlockall (granted only where permitted). Unset, `cores =
    /// "auto"` chooses (the run's session.toml then says what), and any other placement runs
    /// without.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rt: Option<bool>,
    /// SCHED_FIFO priority when `rt` is on (1-99).
    pub rt_priority: i32,
    /// Nice value of the plant and controllers (-20 to 19; below 0 needs CAP_SYS_NICE or
    /// RLIMIT_NICE). Under SCHED_OTHER a lower value gives them a larger share of a contended
    /// core and makes the load balancer move other work away from it.
    pub nice: i32,
}

/// Which joint a fault acts on: a 1-based index, as in the paper, or "all".
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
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

/// A joint is a whole number or "all"; anything else is refused saying so (an untagged
/// enum's derived error only says that no variant matched).
impl<'de> Deserialize<'de> for JointSelector {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = JointSelector;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                write!(f, "a joint number from 1 to {JOINTS}, or \"all\"")
            }
            fn visit_i64<E: serde::de::Error>(self, n: i64) -> Result<Self::Value, E> {
                Ok(JointSelector::One(n))
            }
            fn visit_u64<E: serde::de::Error>(self, n: u64) -> Result<Self::Value, E> {
                i64::try_from(n)
                    .map(JointSelector::One)
                    .map_err(|_| E::invalid_value(serde::de::Unexpected::Unsigned(n), &self))
            }
            fn visit_str<E: serde::de::Error>(self, s: &str) -> Result<Self::Value, E> {
                match s {
                    "all" => Ok(JointSelector::All(AllJoints::All)),
                    _ => Err(E::invalid_value(serde::de::Unexpected::Str(s), &self)),
                }
            }
        }
        d.deserialize_any(V)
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

/// One `[[fault]]` entry. It is read through [`RawFault`], so an error names the key it is in.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(
    tag = "kind",
    rename_all = "snake_case",
    deny_unknown_fields,
    try_from = "RawFault"
)]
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

/// `kind` of a `[[fault]]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
enum FaultKind {
    StepDisturbance,
    SensorNoise,
    Payload,
    ControllerStall,
    KillController,
}

impl FaultKind {
    /// The name the session file uses, the keys this kind needs and those it may have.
    fn keys(
        self,
    ) -> (
        &'static str,
        &'static [&'static str],
        &'static [&'static str],
    ) {
        match self {
            FaultKind::StepDisturbance => ("step_disturbance", &["joint", "at_s", "volts"], &[]),
            FaultKind::SensorNoise => (
                "sensor_noise",
                &["joint"],
                &["at_s", "q_std_rad", "qd_std_rad_s", "ia_std_a", "seed"],
            ),
            FaultKind::Payload => ("payload", &["at_s", "mass_kg"], &[]),
            FaultKind::ControllerStall => {
                ("controller_stall", &["joint", "at_s", "duration_s"], &[])
            }
            FaultKind::KillController => ("kill_controller", &["joint", "at_s"], &[]),
        }
    }
}

/// A `[[fault]]` table as written, every key of every kind read in place: an internally tagged
/// enum buffers the table before reading it, which loses where a bad value is, so a float
/// `seed` would be reported at the `[[fault]]` line. [`RawFault::into_fault`] then checks the
/// keys against the kind.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFault {
    kind: FaultKind,
    joint: Option<JointSelector>,
    at_s: Option<f64>,
    volts: Option<f64>,
    q_std_rad: Option<f64>,
    qd_std_rad_s: Option<f64>,
    ia_std_a: Option<f64>,
    seed: Option<u64>,
    mass_kg: Option<f64>,
    duration_s: Option<f64>,
}

impl RawFault {
    /// The fault, or why not, naming `key.name` (`key` is e.g. `fault[0]`).
    fn into_fault(self, key: &str) -> Result<FaultConfig, String> {
        let (kind, needs, may) = self.kind.keys();
        let given = [
            ("joint", self.joint.is_some()),
            ("at_s", self.at_s.is_some()),
            ("volts", self.volts.is_some()),
            ("q_std_rad", self.q_std_rad.is_some()),
            ("qd_std_rad_s", self.qd_std_rad_s.is_some()),
            ("ia_std_a", self.ia_std_a.is_some()),
            ("seed", self.seed.is_some()),
            ("mass_kg", self.mass_kg.is_some()),
            ("duration_s", self.duration_s.is_some()),
        ];
        let takes = || {
            let all: Vec<&str> = needs.iter().chain(may).copied().collect();
            all.join(", ")
        };
        if let Some((name, _)) = given
            .iter()
            .find(|(name, set)| *set && !needs.contains(name) && !may.contains(name))
        {
            return Err(format!(
                "{key}.{name}: not a key of a {kind} fault, which takes {}",
                takes()
            ));
        }
        let missing = |name: &str| {
            format!(
                "{key}.{name}: missing: a {kind} fault needs {}",
                needs.join(", ")
            )
        };
        let joint = || self.joint.ok_or_else(|| missing("joint"));
        let at_s = || self.at_s.ok_or_else(|| missing("at_s"));
        Ok(match self.kind {
            FaultKind::StepDisturbance => FaultConfig::StepDisturbance {
                joint: joint()?,
                at_s: at_s()?,
                volts: self.volts.ok_or_else(|| missing("volts"))?,
            },
            FaultKind::SensorNoise => FaultConfig::SensorNoise {
                joint: joint()?,
                at_s: self.at_s.unwrap_or(0.0),
                q_std_rad: self.q_std_rad.unwrap_or(0.0),
                qd_std_rad_s: self.qd_std_rad_s.unwrap_or(0.0),
                ia_std_a: self.ia_std_a.unwrap_or(0.0),
                seed: self.seed.unwrap_or(0),
            },
            FaultKind::Payload => FaultConfig::Payload {
                at_s: at_s()?,
                mass_kg: self.mass_kg.ok_or_else(|| missing("mass_kg"))?,
            },
            FaultKind::ControllerStall => FaultConfig::ControllerStall {
                joint: joint()?,
                at_s: at_s()?,
                duration_s: self.duration_s.ok_or_else(|| missing("duration_s"))?,
            },
            FaultKind::KillController => FaultConfig::KillController {
                joint: joint()?,
                at_s: at_s()?,
            },
        })
    }
}

impl TryFrom<RawFault> for FaultConfig {
    type Error = String;

    fn try_from(raw: RawFault) -> Result<Self, String> {
        raw.into_fault("fault")
    }
}

/// `[[fault]]`: each table read as a [`RawFault`], so errors name `fault[i]`.
fn faults<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<FaultConfig>, D::Error> {
    Vec::<RawFault>::deserialize(d)?
        .into_iter()
        .enumerate()
        .map(|(i, raw)| {
            raw.into_fault(&format!("fault[{i}]"))
                .map_err(serde::de::Error::custom)
        })
        .collect()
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

/// The sparsest trace a session may ask for (`trace.every`): a row a million samples.
pub const MAX_TRACE_EVERY: u64 = 1_000_000;

/// `[trace]`: which samples `trace.csv` keeps. The figures, histograms and `timing.csv`
/// stay full-rate whatever it keeps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TraceConfig {
    /// Every how many samples a row is written: 1 writes each one; N writes samples 0, N,
    /// 2N, ... and the last (a trace of a long session costs 1/N of the disk and the writer).
    pub every: u64,
    /// Split the trace into parts of about this many MB (10^6 bytes), as rosbag2 splits a
    /// bag: `trace-00000.csv`, `trace-00001.csv`, ... each with the header; 0 writes one
    /// `trace.csv`.
    pub rotate_mb: f64,
    /// Split the trace into parts of this many seconds of the session each; 0 does not. With
    /// `rotate_mb` too, a part ends at whichever comes first.
    pub rotate_s: f64,
    /// CSV, the compressed binary trace, or auto: CSV up to [`CSV_TRACE_MAX_ROWS`] rows.
    pub format: TraceFormat,
}

/// How the trace is written (`trace.format`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum TraceFormat {
    /// CSV for a trace of up to [`CSV_TRACE_MAX_ROWS`] rows (100 s at 10 kHz, about 1 GB),
    /// the binary trace for a longer one.
    #[default]
    Auto,
    /// `trace.csv`: text, every number in its shortest exact form (about 1 kB a row).
    Csv,
    /// `trace.zst`: the same values to the bit in zstd-compressed blocks of predictor
    /// residuals, a fifteenth of the CSV's size and no number formatted
    /// ([`crate::trace_zst`]).
    Zstd,
}

/// The most rows `trace.format = "auto"` writes as CSV: a session of the old cap of
/// 1,000,000 cycles.
pub const CSV_TRACE_MAX_ROWS: u64 = 1_000_001;

impl Default for TraceConfig {
    fn default() -> Self {
        Self {
            every: 1,
            rotate_mb: 0.0,
            rotate_s: 0.0,
            format: TraceFormat::Auto,
        }
    }
}

/// The smallest trace part `trace.rotate_mb` may ask for (MB), and the largest.
pub const TRACE_ROTATE_MB: (f64, f64) = (1.0, 1e6);
/// The shortest trace part `trace.rotate_s` may ask for (s of the session), and the longest.
pub const TRACE_ROTATE_S: (f64, f64) = (1.0, 1e9);

impl TraceConfig {
    /// Whether the trace is split into parts.
    pub fn rotates(&self) -> bool {
        self.rotate_mb > 0.0 || self.rotate_s > 0.0
    }

    /// The format a session of `cycles` cycles writes its trace in: `format`, with auto
    /// resolved by the rows it keeps.
    pub fn format_for(&self, cycles: u64) -> TraceFormat {
        match self.format {
            TraceFormat::Auto if self.rows(cycles) > CSV_TRACE_MAX_ROWS => TraceFormat::Zstd,
            TraceFormat::Auto => TraceFormat::Csv,
            f => f,
        }
    }

    /// The rows the trace of a session of `cycles` cycles has: samples 0, every, 2 every, ...
    /// and the last, t_N.
    pub fn rows(&self, cycles: u64) -> u64 {
        let every = self.every.max(1);
        cycles / every + 1 + u64::from(!cycles.is_multiple_of(every))
    }

    /// Whether sample `k` of a session of `cycles` cycles (samples 0..=cycles) has a row.
    #[inline]
    #[allow(clippy::manual_is_multiple_of)] // rust-version 1.85
    pub fn keeps(&self, k: u64, cycles: u64) -> bool {
        k % self.every.max(1) == 0 || k == cycles
    }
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

/// `Display` as the session file spells the value (`lockstep`, `per-joint`), for reports.
macro_rules! display_as_in_session_file {
    ($($t:ty),*) => {$(
        impl std::fmt::Display for $t {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                match serde_json::to_value(self) {
                    Ok(serde_json::Value::String(name)) => f.write_str(&name),
                    _ => Err(std::fmt::Error),
                }
            }
        }
    )*};
}

display_as_in_session_file!(
    Mode,
    Topology,
    ControllerKind,
    Adaptation,
    WaitStrategy,
    PacingStrategy,
    CorePlacement,
    SafeAction
);

impl TrajectoryShape {
    /// Peak |qd_d| of a move of 1 rad in 1 s: pi/2 for the cosine, 15/8 for the quintic.
    pub fn peak_speed_factor(self) -> f64 {
        match self {
            TrajectoryShape::Cosine => std::f64::consts::FRAC_PI_2,
            TrajectoryShape::Quintic => 15.0 / 8.0,
        }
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
            domain: None,
            link: LinkConfig::default(),
            trace: TraceConfig::default(),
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
            recovery_s: 0.5,
            links: LinksConfig::default(),
            motors: MotorsConfig::default(),
        }
    }
}

impl Default for LinksConfig {
    fn default() -> Self {
        Self {
            mass_kg: PAPER_LINKS.map(|l| l.mass_kg),
            mass_scale: [1.0; JOINTS],
            com_m: PAPER_LINKS.map(|l| l.com_m),
            com_scale: [1.0; JOINTS],
            inertia_kg_m2: PAPER_LINKS.map(|l| l.inertia_kg_m2),
            inertia_scale: [1.0; JOINTS],
        }
    }
}

impl Default for MotorsConfig {
    fn default() -> Self {
        let m = PAPER_MOTOR;
        Self {
            resistance_ohm: [m.resistance_ohm; JOINTS],
            inductance_h: [m.inductance_h; JOINTS],
            torque_constant_n_m_per_a: [m.torque_constant_n_m_per_a; JOINTS],
            back_emf_v_s_per_rad: [m.back_emf_v_s_per_rad; JOINTS],
            rotor_inertia_kg_m2: [m.rotor_inertia_kg_m2; JOINTS],
            damping_n_m_s_per_rad: [m.damping_n_m_s_per_rad; JOINTS],
            gear_ratio: [m.gear_ratio; JOINTS],
        }
    }
}

impl Default for TrajectoryConfig {
    fn default() -> Self {
        Self {
            shape: TrajectoryShape::Cosine,
            travel_rad: [2.0; JOINTS],
            time_s: 5.0,
            repeat: false,
            reference: ReferenceSource::Move,
            reference_file: None,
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
            shape_guard: true,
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
            adaptation: Adaptation::Paper,
            robust: RobustAdaptationConfig::default(),
        }
    }
}

impl ControllerConfig {
    /// The nominal model (eq. 11) the voltage law uses and the plant reports F through:
    /// the nameplate times `estimate_ratio`.
    pub fn nominal_model(&self) -> NominalModel {
        NominalModel::new(&PAPER_MOTOR, self.estimate_ratio)
    }
}

impl RobustAdaptationConfig {
    /// c at `rate_hz`: `damping_factor` plus `damping_factor_per_decade` per decade below
    /// `reference_rate_hz`, never below 0.
    pub fn damping_factor_at(&self, rate_hz: f64) -> f64 {
        let decades_below = (self.reference_rate_hz / rate_hz).log10();
        (self.damping_factor + self.damping_factor_per_decade * decades_below).max(0.0)
    }
}

impl Default for RobustAdaptationConfig {
    fn default() -> Self {
        Self {
            dead_zone_rad_s: 0.0,
            shape_bound_v: 40.0,
            projection_boundary: 0.1,
            reference_rate_hz: 10_000.0,
            damping_factor: 3.0,
            damping_factor_per_decade: 1.0,
            min_resistance_share: 0.25,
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

/// How the plant and its controllers hand a cycle to one another, resolved from a session's
/// mode, wait, placement and pacing: the one rule both sides (and the link) follow, since a
/// side that notifies a reader that never listens wastes a syscall per cycle, and a reader
/// that blocks for a notification that never comes misses its cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Handoff {
    /// Each side notifies the other, and a reader blocks on its listener (after a spin, in
    /// hybrid).
    Notified,
    /// Real time with a plant that paces by spin (on a shared core, by default): the plant
    /// notifies each sample to controllers that sleep between periods, and polls for their
    /// commands, yielding its core between looks, so the controllers notify nothing.
    SamplesNotified,
    /// One shared core without SCHED_FIFO, in lockstep, or in real time with a plant that
    /// paces by hybrid: nobody notifies; the plant and its controllers poll, each yielding
    /// the core to the others between looks, so a cycle costs a context switch per process
    /// and no wake-up syscalls (per joint, lockstep's 50,000 cycles took 1.30 s instead of
    /// 2.74-2.83 s, `docs/bench/handoff-ab.md`; real time's round trip p50 fell from 34-37 to
    /// 15-22 us, `docs/bench/yield-ab.md`). In real time the plant sleeps through most of each
    /// period, so the polling controllers keep the core busy without competing with its
    /// pacing; a plant that spun to its period start instead would wait for their fair share
    /// of the core (measured: more misses, not fewer).
    Yielded,
    /// Real time at SCHED_FIFO on a shared core, with a plant that paces by hybrid, at a period
    /// below [`CLOCKED_BELOW_PERIOD_NS`]: nobody notifies. The controllers sleep on the clock
    /// until just before each sample is due and then poll, yielding the core, as the plant
    /// does for their commands; SCHED_FIFO keeps the kernel's work on the core from preempting
    /// any of them, and sleeping between cycles keeps them far below the kernel's limit on
    /// real-time tasks (a FIFO task that never sleeps would be throttled). Woken round trips,
    /// the other way to leave the core between cycles, do not fit 90 us: notified at FIFO, round
    /// trip p50 42-44 us at 10 kHz and a 53 ms stall, most likely the kernel throttling FIFO
    /// (`docs/bench/fifo-ab.md`).
    Clocked,
    /// wait = "spin": nobody notifies; each side polls, spinning.
    Spun,
}

/// Below this period (ns), real time at SCHED_FIFO on a shared core hands over by the clock
/// ([`Handoff::Clocked`]); at it and above, where the notified round trip is far inside the
/// deadline (1 kHz: p50 45-78 us of 900), each side notifies the other.
pub const CLOCKED_BELOW_PERIOD_NS: u64 = 500_000;

impl Handoff {
    /// Whether the plant notifies each sample's readers; where it does not, a reader that
    /// blocks (the link) must pace itself.
    pub fn samples_notified(self) -> bool {
        matches!(self, Handoff::Notified | Handoff::SamplesNotified)
    }

    /// Whether the controllers run SCHED_BATCH: where the plant notifies them and then
    /// yields its core to them (samples notified), a woken controller that does not preempt
    /// the plant lets it finish notifying all of them, so a per-joint cycle costs four context
    /// switches (plant, three controllers) instead of five (measured per cycle on the shared
    /// core, `docs/bench/batch-ab.md`). Not where the plant blocks, nor under SCHED_FIFO.
    pub fn controllers_batched(self, rt: bool) -> bool {
        self == Handoff::SamplesNotified && !rt
    }

    /// Whether the controllers notify the plant of each command.
    pub fn commands_notified(self) -> bool {
        self == Handoff::Notified
    }

    /// What it means, for the report.
    pub fn describe(self) -> &'static str {
        match self {
            Handoff::Notified => "notified: each side notifies the other, whose reader blocks",
            Handoff::SamplesNotified => {
                "samples notified: the plant wakes the controllers and polls for their commands, yielding its core"
            }
            Handoff::Yielded => {
                "yielded: nobody notifies; the plant and the controllers poll, each yielding the shared core to the others"
            }
            Handoff::Clocked => {
                "clocked: nobody notifies; the controllers sleep until each sample is due, then poll as the plant does for their commands, yielding the shared core"
            }
            Handoff::Spun => "spun: nobody notifies; each side polls, spinning",
        }
    }
}

/// The hybrid spin budget where neither the session nor auto sets one (us).
pub const DEFAULT_SPIN_BUDGET_US: f64 = 50.0;

impl RealtimeConfig {
    /// Whether the processes ask for SCHED_FIFO: `rt` as set, or as auto resolved it.
    pub fn sched_fifo(&self) -> bool {
        self.rt == Some(true)
    }

    /// The hybrid spin budget (ns), rounded: plant and controllers use this one value.
    pub fn spin_budget_ns(&self) -> u64 {
        (self.spin_budget_us.unwrap_or(DEFAULT_SPIN_BUDGET_US) * 1e3).round() as u64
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
            spin_budget_us: None,
            pacing: None,
            cores: CorePlacement::Auto,
            shared_core: None,
            rt: None,
            rt_priority: 80,
            nice: 0,
        }
    }
}

/// One number per joint: exactly [`JOINTS`] of them, so a longer array is refused instead of
/// cut short (serde's fixed-size arrays stop reading after the last element they need).
fn per_joint<'de, D: serde::Deserializer<'de>>(d: D) -> Result<[f64; JOINTS], D::Error> {
    struct V;
    impl<'de> serde::de::Visitor<'de> for V {
        type Value = [f64; JOINTS];
        fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            write!(f, "an array of exactly {JOINTS} numbers, one per joint")
        }
        fn visit_seq<A: serde::de::SeqAccess<'de>>(
            self,
            mut seq: A,
        ) -> Result<Self::Value, A::Error> {
            use serde::de::Error;
            let mut out = [0.0; JOINTS];
            for (i, v) in out.iter_mut().enumerate() {
                *v = seq
                    .next_element()?
                    .ok_or_else(|| A::Error::invalid_length(i, &self))?;
            }
            let mut n = JOINTS;
            while seq.next_element::<serde::de::IgnoredAny>()?.is_some() {
                n += 1;
            }
            if n > JOINTS {
                return Err(A::Error::invalid_length(n, &self));
            }
            Ok(out)
        }
    }
    d.deserialize_seq(V)
}

/// `value` as a message shows it: plainly (`2`, `0.001`), or in exponent form where that is
/// long (`5e-324`, `1.7e308`, not 300 digits).
fn number(value: f64) -> String {
    let plain = value.to_string();
    if plain.len() <= 20 {
        plain
    } else {
        format!("{value:e}")
    }
}

/// A numeric rule: the predicate and how to say it.
/// Widest dead zone on s the robust adaptation takes (rad/s): 1 rad/s is already e = 1e-2 rad
/// at kp = 100, five times the campaign's tracking bound.
const MAX_DEAD_ZONE_RAD_S: f64 = 1.0;

/// Largest bound on F^'s shape over edot (V): ten times the supply.
const MAX_SHAPE_BOUND_V: f64 = 400.0;

fn check(key: &str, value: f64, ok: bool, rule: &str) -> Result<(), ConfigError> {
    if value.is_finite() && ok {
        Ok(())
    } else if !value.is_finite() {
        Err(ConfigError::invalid(key, value, "must be a finite number"))
    } else {
        Err(ConfigError::invalid(key, number(value), rule))
    }
}

/// The longest wait a timeout of the stack may name (s): a day. A longer one is a mistake,
/// and `Duration` cannot hold 1e300 s at all.
pub const MAX_WAIT_S: f64 = 86_400.0;

/// Checks the timeout `value` (s) named by `key`: greater than 0 and at most [`MAX_WAIT_S`].
pub fn validate_wait_s(key: &str, value: f64) -> Result<(), ConfigError> {
    check(
        key,
        value,
        value > 0.0 && value <= MAX_WAIT_S,
        &format!("must be greater than 0 and at most {MAX_WAIT_S} s (a day)"),
    )
}

/// A timeout flag's value (s), for clap: a number [`validate_wait_s`] accepts.
pub fn parse_wait_s(text: &str) -> Result<f64, String> {
    let value: f64 = text.parse().map_err(|e| format!("{e}"))?;
    validate_wait_s("the timeout", value).map_err(|e| e.to_string())?;
    Ok(value)
}

/// Largest adaptation gain gamma: 5000 times the paper's (the gamma x rate campaign maps up
/// to 2e5).
pub const MAX_GAMMA: f64 = 1e7;

/// How far a centre of mass may be from its joint (m), scaled: about 6 times the arm's reach.
pub const MAX_COM_M: f64 = 10.0;

/// How far a plant constant may be from the paper's: three decades either way. Beyond it
/// the plant is not the paper's arm any more (its DH geometry stays the paper's), and values
/// like 1e300 overflow the dynamics, or pass as a run with max |e| = 0.
pub const PLANT_DECADES: f64 = 1e3;

/// Checks a plant constant against the paper's value `paper` ([`PLANT_DECADES`]).
fn near_paper(key: &str, value: f64, paper: f64, unit: &str) -> Result<(), ConfigError> {
    let (lo, hi) = (paper / PLANT_DECADES, paper * PLANT_DECADES);
    check(
        key,
        value,
        (lo..=hi).contains(&value),
        &format!(
            "must be from {} to {}{unit}, within a factor of {PLANT_DECADES} of the paper's {} (a plant further off is not the paper's arm, whose geometry this stack keeps)",
            number(lo),
            number(hi),
            number(paper)
        ),
    )
}

/// Checks a scale factor on a plant constant: within [`PLANT_DECADES`] of 1.
fn near_one(key: &str, value: f64) -> Result<(), ConfigError> {
    check(
        key,
        value,
        (1.0 / PLANT_DECADES..=PLANT_DECADES).contains(&value),
        &format!(
            "must be from {} to {PLANT_DECADES}: a factor on the paper's value, which a plant keeps within three decades",
            number(1.0 / PLANT_DECADES)
        ),
    )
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

/// The parser's message on one line, prefixed with where it is and the key it is about:
/// "line L, column C: KEY: ...". Long values it echoes are elided.
fn one_line_message(text: &str, e: &toml::de::Error) -> String {
    let mut what = elide_quoted(&e.message().trim().replace('\n', "; "));
    if what == "duplicate key" {
        what.push_str(": each key and table may be given once");
    }
    match e.span() {
        Some(span) => {
            let before = &text[..span.start.min(text.len())];
            let line = before.matches('\n').count() + 1;
            let line_start = before.rfind('\n').map_or(0, |i| i + 1);
            let column = before.chars().count() - before[..line_start].chars().count() + 1;
            match key_at(text, line_start) {
                // A message that names its key already (`fault[1].volts: missing...`).
                Some(key) if what.starts_with(key.split(['[', '.']).next().unwrap_or("")) => {
                    format!("line {line}, column {column}: {what}")
                }
                Some(key) => format!("line {line}, column {column}: {}: {what}", elide(&key)),
                None => format!("line {line}, column {column}: {what}"),
            }
        }
        None => what,
    }
}

/// `message` with every `...` or "..." segment longer than
/// [`ECHO_MAX_CHARS`](crate::input::ECHO_MAX_CHARS) elided.
fn elide_quoted(message: &str) -> String {
    let chars: Vec<char> = message.chars().collect();
    let mut out = String::new();
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        out.push(c);
        i += 1;
        if c != '`' && c != '"' {
            continue;
        }
        // The segment up to the matching delimiter, skipping escaped characters.
        let start = i;
        while i < chars.len() && chars[i] != c {
            i += if chars[i] == '\\' { 2 } else { 1 };
        }
        let end = i.min(chars.len());
        let segment: String = chars[start..end].iter().collect();
        out.push_str(&elide(&segment));
        if i < chars.len() {
            out.push(c);
            i += 1;
        }
    }
    out
}

/// `[name]` or `[[name]]` (with `true`), if `line` is a table header; `name` dotted without
/// spaces (`[ controller . nafc ]` is `controller.nafc`).
fn table_header(line: &str) -> Option<(String, bool)> {
    let line = line.trim();
    let (name, array) = match line.strip_prefix("[[") {
        Some(rest) => (rest.split("]]").next()?, true),
        None => (line.strip_prefix('[')?.split(']').next()?, false),
    };
    let name: Vec<&str> = name.split('.').map(str::trim).collect();
    Some((name.join("."), array))
}

/// The key of `line` if it assigns one (`name = ...`, name a bare, dotted or quoted key).
fn assigned_key(line: &str) -> Option<&str> {
    let (name, _) = line.split_once('=')?;
    let name = name.trim();
    let bare = |c: char| c.is_alphanumeric() || "_-.\"' ".contains(c);
    (!name.is_empty() && name.chars().all(bare)).then_some(name)
}

/// The dotted key the line starting at byte `line_start` is about: an assignment's key under
/// the nearest table header above it (`fault[1].seed` under the second `[[fault]]`), a
/// header's own table (`realtime`, `fault[1]`), or for a line that continues a value (a
/// multi-line array) the assignment it continues.
fn key_at(text: &str, line_start: usize) -> Option<String> {
    let above: Vec<&str> = text[..line_start].lines().collect();
    let line = text[line_start..].lines().next()?;
    // The header's name as a key: `name`, or `name[i]` for the i-th `[[name]]` so far.
    let table = |upto: usize, name: &str, array: bool| {
        if !array {
            return name.to_string();
        }
        let earlier = above[..upto]
            .iter()
            .filter(|l| table_header(l).is_some_and(|(n, a)| a && n == name))
            .count();
        format!("{name}[{earlier}]")
    };
    if let Some((name, array)) = table_header(line) {
        return Some(table(above.len(), &name, array));
    }
    // This line's assignment, or the one it continues.
    let (mut at, mut key) = (above.len(), assigned_key(line));
    while key.is_none() && at > 0 {
        at -= 1;
        if table_header(above[at]).is_some() {
            return None;
        }
        key = assigned_key(above[at]);
    }
    let key = key?;
    let header = (0..at)
        .rev()
        .find_map(|i| table_header(above[i]).map(|(name, array)| table(i, &name, array)));
    Some(match header {
        Some(t) if !t.is_empty() => format!("{t}.{key}"),
        _ => key.to_string(),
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
        let text = read_text(path, SESSION_FILE)?;
        Self::from_toml_str(&text, &elide(&path.display().to_string()))
    }

    /// The session as TOML, every key spelled out.
    pub fn to_toml_string(&self) -> String {
        toml::to_string(self).unwrap_or_else(|e| format!("# cannot serialise session: {e}\n"))
    }

    /// Control period Ts (s).
    pub fn period_s(&self) -> f64 {
        1.0 / self.rate_hz
    }

    /// How the plant and the controllers hand each cycle over (see [`Handoff`]); `cores` is
    /// read as resolved, so an unresolved `auto` counts as not shared.
    pub fn handoff(&self) -> Handoff {
        let rt = &self.realtime;
        match (self.mode, rt.wait, rt.cores, rt.pacing()) {
            (_, WaitStrategy::Spin, _, _) => Handoff::Spun,
            // Not under SCHED_FIFO: processes that never sleep are throttled by the kernel.
            (Mode::Lockstep, WaitStrategy::Event, CorePlacement::Shared, _) if !rt.sched_fifo() => {
                Handoff::Yielded
            }
            (
                Mode::Realtime,
                WaitStrategy::Event,
                CorePlacement::Shared,
                PacingStrategy::Hybrid,
            ) if !rt.sched_fifo() => Handoff::Yielded,
            (
                Mode::Realtime,
                WaitStrategy::Event,
                CorePlacement::Shared,
                PacingStrategy::Hybrid,
            ) if self.period_ns() < CLOCKED_BELOW_PERIOD_NS => Handoff::Clocked,
            (Mode::Realtime, _, _, PacingStrategy::Spin) => Handoff::SamplesNotified,
            _ => Handoff::Notified,
        }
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
        if let Some(d) = &self.domain {
            validate_domain("domain", d)?;
        }
        self.validate_link()?;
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
                number(self.duration_s),
                format!(
                    "must be a whole number of control periods at rate_hz = {} (gives {} cycles)",
                    self.rate_hz,
                    number(cycles)
                ),
            ));
        };
        if n > MAX_CYCLES {
            return Err(ConfigError::invalid(
                "duration_s",
                number(self.duration_s),
                format!(
                    "gives {n} cycles at rate_hz = {}; at most {MAX_CYCLES}",
                    self.rate_hz
                ),
            ));
        }
        let every = self.trace.every;
        if !(1..=MAX_TRACE_EVERY).contains(&every) {
            return Err(ConfigError::invalid(
                "trace.every",
                every.to_string(),
                format!("must be from 1 (every sample) to {MAX_TRACE_EVERY}"),
            ));
        }
        for (key, value, (lo, hi), unit) in [
            (
                "trace.rotate_mb",
                self.trace.rotate_mb,
                TRACE_ROTATE_MB,
                "MB",
            ),
            ("trace.rotate_s", self.trace.rotate_s, TRACE_ROTATE_S, "s"),
        ] {
            check(
                key,
                value,
                value == 0.0 || (lo..=hi).contains(&value),
                &format!("must be 0 (one file) or from {lo} to {hi} {unit}"),
            )?;
        }
        finite_array("plant.initial_q_rad", &self.plant.initial_q_rad)?;
        for (j, q) in self.plant.initial_q_rad.iter().enumerate() {
            check(
                &format!("plant.initial_q_rad[{j}]"),
                *q,
                q.abs() <= std::f64::consts::TAU,
                "must be from -2 pi to 2 pi rad: one turn either way is every pose of a revolute joint, and at 1e300 rad q keeps no digit of the motion",
            )?;
        }
        let h = self.plant.integration_step_s;
        positive("plant.integration_step_s", h)?;
        if whole(self.period_s() / h).is_none_or(|n| n > MAX_SUBSTEPS) {
            return Err(ConfigError::invalid(
                "plant.integration_step_s",
                number(h),
                format!(
                    "must divide the control period 1/rate_hz = {} s into whole steps, at most {MAX_SUBSTEPS}",
                    self.period_s()
                ),
            ));
        }
        self.plant.links.validate()?;
        self.plant.motors.validate(h)?;
        for (i, fv) in self.plant.viscous_friction_n_m_s.iter().enumerate() {
            let fv_max = max_viscous_friction_n_m_s(h, &self.plant.motors.motor(i));
            check(
                &format!("plant.viscous_friction_n_m_s[{i}]"),
                *fv,
                (0.0..=fv_max).contains(fv),
                &format!("must be from 0 to {fv_max:.0} N m s/rad at integration_step_s = {h}: a stiffer friction decays the joint speed faster than RK4 at that step can follow (h r^2 fv / J_rotor <= {RK4_STABILITY_LIMIT}), and the simulation diverges"),
            )?;
        }
        finite_array("trajectory.travel_rad", &self.trajectory.travel_rad)?;
        positive("trajectory.time_s", self.trajectory.time_s)?;
        let t = &self.trajectory;
        match (t.reference, &t.reference_file) {
            (ReferenceSource::File, None) => {
                return Err(ConfigError::invalid(
                    "trajectory.reference",
                    "\"file\"",
                    "needs trajectory.reference_file (--reference-file FILE)",
                ))
            }
            (ReferenceSource::Move | ReferenceSource::Service, Some(p)) => {
                return Err(ConfigError::invalid(
                    "trajectory.reference_file",
                    p.display(),
                    "needs trajectory.reference = \"file\"",
                ))
            }
            _ => {}
        }
        for (i, travel) in t.travel_rad.iter().enumerate() {
            let speed_max = no_load_speed_rad_s(&self.plant.motors.motor(i));
            let peak = travel.abs() / t.time_s * t.shape.peak_speed_factor();
            if peak > speed_max {
                let peak = if peak < 1e6 {
                    format!("{peak:.4}")
                } else {
                    format!("{peak:.3e}")
                };
                return Err(ConfigError::invalid(
                    format!("trajectory.travel_rad[{i}]"),
                    number(*travel),
                    format!("asks for a peak speed of {peak} rad/s in trajectory.time_s = {} s; joint {}'s motor reaches at most {speed_max:.4} rad/s with no load (u_max r / Kb), so the arm could not follow", t.time_s, i + 1),
                ));
            }
        }
        let c = &self.controller;
        positive("controller.kp", c.kp)?;
        check(
            "controller.estimate_ratio",
            c.estimate_ratio,
            (1.0 / MAX_ESTIMATE_FACTOR..=MAX_ESTIMATE_FACTOR).contains(&c.estimate_ratio),
            &format!("must be from {} to {MAX_ESTIMATE_FACTOR}: the nominal model estimates the nameplate (R^ = ratio R, eq. 11), and one more than an order of magnitude off is not a model of this motor", 1.0 / MAX_ESTIMATE_FACTOR),
        )?;
        check(
            "controller.reentry_s",
            c.reentry_s,
            (0.0..=60.0).contains(&c.reentry_s),
            "must be from 0 (off) to 60 s",
        )?;
        check(
            "plant.recovery_s",
            self.plant.recovery_s,
            (0.0..=60.0).contains(&self.plant.recovery_s),
            "must be from 0 (only while a watchdog is tripped) to 60 s",
        )?;
        check(
            "controller.nafc.gamma",
            c.nafc.gamma,
            (0.0..=MAX_GAMMA).contains(&c.nafc.gamma),
            &format!("must be from 0 to {MAX_GAMMA} (the paper's is 2000; beyond it the parameters' per-sample step overflows, and the controller dies on its first NaN)"),
        )?;
        positive("controller.nafc.k1", c.nafc.k1)?;
        positive("controller.nafc.k2", c.nafc.k2)?;
        check(
            "controller.nafc.sigma",
            c.nafc.sigma,
            c.nafc.sigma >= 0.04,
            "must be at least 0.04 (exp(1/sigma^2) must stay representable)",
        )?;
        let r = &c.nafc.robust;
        check(
            "controller.nafc.robust.dead_zone_rad_s",
            r.dead_zone_rad_s,
            (0.0..=MAX_DEAD_ZONE_RAD_S).contains(&r.dead_zone_rad_s),
            &format!("must be from 0 (off) to {MAX_DEAD_ZONE_RAD_S} rad/s: a wider dead zone stops the adaptation at errors the arm cannot afford"),
        )?;
        check(
            "controller.nafc.robust.shape_bound_v",
            r.shape_bound_v,
            r.shape_bound_v > 0.0 && r.shape_bound_v <= MAX_SHAPE_BOUND_V,
            &format!("must be greater than 0 and at most {MAX_SHAPE_BOUND_V} V"),
        )?;
        check(
            "controller.nafc.robust.projection_boundary",
            r.projection_boundary,
            r.projection_boundary > 0.0 && r.projection_boundary <= 1.0,
            "must be greater than 0 and at most 1 (a share of the bound)",
        )?;
        check(
            "controller.nafc.robust.reference_rate_hz",
            r.reference_rate_hz,
            r.reference_rate_hz > 0.0 && r.reference_rate_hz <= MAX_RATE_HZ,
            &format!("must be greater than 0 and at most {MAX_RATE_HZ} Hz"),
        )?;
        check(
            "controller.nafc.robust.damping_factor",
            r.damping_factor,
            (0.0..=MAX_DAMPING_FACTOR).contains(&r.damping_factor),
            &format!("must be at least 0 and at most {MAX_DAMPING_FACTOR} (R_fb = R - c kp L)"),
        )?;
        check(
            "controller.nafc.robust.damping_factor_per_decade",
            r.damping_factor_per_decade,
            (0.0..=MAX_DAMPING_FACTOR).contains(&r.damping_factor_per_decade),
            &format!("must be at least 0 and at most {MAX_DAMPING_FACTOR}"),
        )?;
        check(
            "controller.nafc.robust.min_resistance_share",
            r.min_resistance_share,
            r.min_resistance_share > 0.0 && r.min_resistance_share <= 1.0,
            "must be greater than 0 and at most 1 (the least share of R^ fed back)",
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
                number(rt.deadline_fraction),
                format!(
                    "gives a deadline of {} s at rate_hz = {}; at least {MIN_DEADLINE_S} s",
                    rt.deadline_fraction * self.period_s(),
                    self.rate_hz
                ),
            ));
        }
        if let Some(budget) = rt.spin_budget_us {
            check(
                "realtime.spin_budget_us",
                budget,
                (0.0..=1e6).contains(&budget),
                "must be from 0 to 1e6 us",
            )?;
        }
        if rt.sched_fifo() && rt.wait == WaitStrategy::Spin {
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
        if rt.sched_fifo() && rt.pacing() == PacingStrategy::Spin {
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
            fault.validate(&key, &self.plant.motors.motor(1))?;
            let process_fault = matches!(
                fault,
                FaultConfig::ControllerStall { .. } | FaultConfig::KillController { .. }
            );
            if process_fault && fault.at_s() >= self.duration_s {
                return Err(ConfigError::invalid(
                    format!("{key}.at_s"),
                    number(fault.at_s()),
                    format!(
                        "must be before the end of the session (duration_s = {})",
                        self.duration_s
                    ),
                ));
            }
        }
        self.validate_kills()?;
        // The processes read the session back as written into the run directory, within the
        // session file's cap; written out in full it is longer than a compact file.
        let written = self.to_toml_string().len() as u64;
        if written > SESSION_FILE.max_bytes {
            return Err(ConfigError::invalid(
                "fault",
                format!("{} faults", self.faults.len()),
                format!(
                    "make the session {written} bytes as written for the processes; at most {} bytes",
                    SESSION_FILE.max_bytes
                ),
            ));
        }
        Ok(())
    }

    /// Each `kill_controller` uses up one restart of the process it hits (one per joint, or
    /// the single process of `topology = "single"`): more than `supervisor.max_restarts` would
    /// fail the session when they run out, so they are refused before it starts.
    fn validate_link(&self) -> Result<(), ConfigError> {
        let link = &self.link;
        validate_wait_s("link.join_timeout_s", link.join_timeout_s)?;
        if link.kind == LinkKind::None {
            if let Some(p) = &link.zenoh_config {
                return Err(ConfigError::invalid(
                    "link.zenoh_config",
                    p.display(),
                    "needs link.kind = \"zenoh\"",
                ));
            }
            if !link.remote_joints.is_empty() {
                return Err(ConfigError::invalid(
                    "link.remote_joints",
                    format!("{:?}", link.remote_joints),
                    "needs link.kind = \"zenoh\": remote controllers reach the plant over the link",
                ));
            }
        }
        let mut seen = [false; JOINTS];
        for (i, &j) in link.remote_joints.iter().enumerate() {
            let key = format!("link.remote_joints[{i}]");
            if !(1..=JOINTS).contains(&j) {
                return Err(ConfigError::invalid(
                    key,
                    j,
                    format!("must be a joint from 1 to {JOINTS}"),
                ));
            }
            if std::mem::replace(&mut seen[j - 1], true) {
                return Err(ConfigError::invalid(key, j, "is listed twice"));
            }
        }
        if link.insecure && link.secret_file.is_some() {
            return Err(ConfigError::invalid(
                "link.insecure",
                true,
                "cannot be combined with link.secret_file: with a secret, every frame is authenticated",
            ));
        }
        if let (LinkKind::None, Some(p)) = (link.kind, &link.secret_file) {
            return Err(ConfigError::invalid(
                "link.secret_file",
                p.display(),
                "needs link.kind = \"zenoh\"",
            ));
        }
        if link.kind != LinkKind::None
            && self.trajectory.reference == ReferenceSource::Service
            && link.secret_file.is_none()
            && !link.insecure
        {
            return Err(ConfigError::invalid(
                "trajectory.reference",
                "\"service\"",
                "with a link needs link.secret_file (--link-secret FILE): without it anyone who reaches the link can steer the arm (set link.insecure = true to accept that)",
            ));
        }
        if !link.remote_joints.is_empty() && link.secret_file.is_none() && !link.insecure {
            return Err(ConfigError::invalid(
                "link.remote_joints",
                format!("{:?}", link.remote_joints),
                "needs link.secret_file (--link-secret FILE, the same secret as the joining host's): without it anyone who reaches the link can take the joint over (set link.insecure = true to accept that)",
            ));
        }
        if !link.remote_joints.is_empty() && self.topology != Topology::PerJoint {
            return Err(ConfigError::invalid(
                "link.remote_joints",
                format!("{:?}", link.remote_joints),
                "needs topology = \"per-joint\": a remote joint has a controller process of its own",
            ));
        }
        Ok(())
    }

    fn validate_kills(&self) -> Result<(), ConfigError> {
        let max = self.supervisor.max_restarts;
        let mut kills = [0u32; JOINTS];
        for (i, fault) in self.faults.iter().enumerate() {
            let FaultConfig::KillController {
                joint: JointSelector::One(n),
                ..
            } = fault
            else {
                continue;
            };
            let (process, which) = match self.topology {
                Topology::PerJoint => ((*n - 1) as usize, format!("joint {n}'s controller")),
                Topology::Single => (
                    0,
                    "the single controller process (topology = \"single\")".to_string(),
                ),
            };
            kills[process] += 1;
            if kills[process] > max {
                return Err(ConfigError::invalid(
                    format!("fault[{i}].joint"),
                    n,
                    format!("is kill number {} of {which}, but supervisor.max_restarts = {max} restarts it at most {max} times, so the session would fail", kills[process]),
                ));
            }
        }
        Ok(())
    }
}

impl LinksConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        for i in 0..JOINTS {
            let key = |name: &str| format!("plant.links.{name}[{i}]");
            let paper = &crate::arm::PAPER_LINKS[i];
            positive(&key("mass_kg"), self.mass_kg[i])?;
            near_paper(&key("mass_kg"), self.mass_kg[i], paper.mass_kg, " kg")?;
            positive(&key("mass_scale"), self.mass_scale[i])?;
            near_one(&key("mass_scale"), self.mass_scale[i])?;
            positive(&key("com_scale"), self.com_scale[i])?;
            near_one(&key("com_scale"), self.com_scale[i])?;
            positive(&key("inertia_scale"), self.inertia_scale[i])?;
            near_one(&key("inertia_scale"), self.inertia_scale[i])?;
            finite_array(&key("com_m"), &self.com_m[i])?;
            for (a, c) in self.com_m(i).iter().enumerate() {
                check(
                    &format!("{}[{a}]", key("com_m")),
                    *c,
                    c.abs() <= MAX_COM_M,
                    &format!("must be within {MAX_COM_M} m of the joint (scaled): the arm reaches {TOOL_REACH_M:.2} m"),
                )?;
            }
            for (a, moment) in self.inertia_kg_m2[i].iter().enumerate() {
                let k = format!("{}[{a}]", key("inertia_kg_m2"));
                positive(&k, *moment)?;
                near_paper(&k, *moment, paper.inertia_kg_m2[a], " kg m^2")?;
            }
            // Principal moments of a real body obey the triangle inequality; a tensor that
            // breaks it has a negative mass somewhere and the mass matrix can lose definiteness.
            let [x, y, z] = self.inertia_kg_m2(i);
            if x + y < z || y + z < x || z + x < y {
                return Err(ConfigError::invalid(
                    key("inertia_kg_m2"),
                    format!("[{x}, {y}, {z}] (scaled)"),
                    "breaks the triangle inequality of principal moments (each at most the sum of the other two): no rigid body has that inertia",
                ));
            }
        }
        Ok(())
    }
}

impl MotorsConfig {
    /// Every constant positive (B may be 0), and the electrical and rotor time constants
    /// within what RK4 at step `h` (s) integrates stably.
    fn validate(&self, h: f64) -> Result<(), ConfigError> {
        for j in 0..JOINTS {
            let key = |name: &str| format!("plant.motors.{name}[{j}]");
            positive(&key("resistance_ohm"), self.resistance_ohm[j])?;
            positive(&key("inductance_h"), self.inductance_h[j])?;
            positive(
                &key("torque_constant_n_m_per_a"),
                self.torque_constant_n_m_per_a[j],
            )?;
            positive(&key("back_emf_v_s_per_rad"), self.back_emf_v_s_per_rad[j])?;
            positive(&key("rotor_inertia_kg_m2"), self.rotor_inertia_kg_m2[j])?;
            positive(&key("gear_ratio"), self.gear_ratio[j])?;
            let m = crate::PAPER_MOTOR;
            for (name, v, paper, unit) in [
                (
                    "resistance_ohm",
                    self.resistance_ohm[j],
                    m.resistance_ohm,
                    " Ohm",
                ),
                ("inductance_h", self.inductance_h[j], m.inductance_h, " H"),
                (
                    "torque_constant_n_m_per_a",
                    self.torque_constant_n_m_per_a[j],
                    m.torque_constant_n_m_per_a,
                    " N m/A",
                ),
                (
                    "back_emf_v_s_per_rad",
                    self.back_emf_v_s_per_rad[j],
                    m.back_emf_v_s_per_rad,
                    " V s/rad",
                ),
                (
                    "rotor_inertia_kg_m2",
                    self.rotor_inertia_kg_m2[j],
                    m.rotor_inertia_kg_m2,
                    " kg m^2",
                ),
                ("gear_ratio", self.gear_ratio[j], m.gear_ratio, ""),
            ] {
                near_paper(&key(name), v, paper, unit)?;
            }
            let b = self.damping_n_m_s_per_rad[j];
            check(
                &key("damping_n_m_s_per_rad"),
                b,
                b >= 0.0,
                "must be 0 or more",
            )?;
            let (r, l) = (self.resistance_ohm[j], self.inductance_h[j]);
            if h * r / l > RK4_STABILITY_LIMIT {
                return Err(ConfigError::invalid(
                    key("inductance_h"),
                    number(l),
                    format!("must be at least {} H with resistance_ohm = {r} at integration_step_s = {h}: the current's time constant L/R must stay within what RK4 at that step follows (h R / L <= {RK4_STABILITY_LIMIT}), or the simulation diverges", h * r / RK4_STABILITY_LIMIT),
                ));
            }
            let rotor = self.rotor_inertia_kg_m2[j];
            if h * b / rotor > RK4_STABILITY_LIMIT {
                return Err(ConfigError::invalid(
                    key("damping_n_m_s_per_rad"),
                    number(b),
                    format!("must be at most {} N m s/rad with rotor_inertia_kg_m2 = {rotor} at integration_step_s = {h} (h B / J <= {RK4_STABILITY_LIMIT}), or the simulation diverges", RK4_STABILITY_LIMIT * rotor / h),
                ));
            }
        }
        Ok(())
    }
}

impl FaultConfig {
    /// Its `kind` as the session file spells it (`step_disturbance`, `kill_controller`, ...).
    pub fn kind_name(&self) -> &'static str {
        match self {
            FaultConfig::StepDisturbance { .. } => "step_disturbance",
            FaultConfig::SensorNoise { .. } => "sensor_noise",
            FaultConfig::Payload { .. } => "payload",
            FaultConfig::ControllerStall { .. } => "controller_stall",
            FaultConfig::KillController { .. } => "kill_controller",
        }
    }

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

    /// `joint2_motor` bounds the payload: joint 2 carries it at full reach.
    fn validate(&self, key: &str, joint2_motor: &MotorParams) -> Result<(), ConfigError> {
        let at = self.at_s();
        check(&format!("{key}.at_s"), at, at >= 0.0, "must be 0 or more")?;
        match self {
            FaultConfig::StepDisturbance { joint, volts, .. } => {
                validate_joint(&format!("{key}.joint"), joint)?;
                let u_max = crate::PAPER_MOTOR.max_voltage_v;
                check(
                    &format!("{key}.volts"),
                    *volts,
                    volts.abs() <= u_max,
                    &format!("must be from -{u_max} to {u_max} V: a disturbance beyond the supply u_max is not one a controller limited to +/-u_max can act against (eq. 80's is 2 V)"),
                )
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
            FaultConfig::Payload { mass_kg, .. } => {
                let max = max_payload_kg(joint2_motor);
                check(
                    &format!("{key}.mass_kg"),
                    *mass_kg,
                    *mass_kg > 0.0 && *mass_kg <= max,
                    &format!("must be greater than 0 and at most {max:.2} kg: a heavier mass at the tool needs more torque at full reach ({TOOL_REACH_M} m) than joint 2's motor gives at stall ({:.0} N m), even on a weightless arm", stall_torque_n_m(joint2_motor)),
                )
            }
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

/// Hex digits of a session id (`supervisor run` draws them from the OS's random source).
pub const SESSION_ID_DIGITS: usize = 12;

/// Checks a session id given by a user (`watch`, `join`): exactly what `run` makes, so that
/// no wildcard (`*`, `**`) or separator of a Zenoh key or an iceoryx2 service name can reach
/// another session's streams.
pub fn validate_session_id(key: &str, id: &str) -> Result<(), ConfigError> {
    if id.len() == SESSION_ID_DIGITS && id.bytes().all(|b| b.is_ascii_hexdigit()) {
        Ok(())
    } else {
        Err(ConfigError::invalid(
            key,
            format!("{id:?}"),
            format!("must be a session id, {SESSION_ID_DIGITS} hex digits as `supervisor run` prints it (`supervisor sessions` lists them)"),
        ))
    }
}

/// Checks an iceoryx2 domain name: it becomes part of file names, so it is 1 to
/// [`MAX_DOMAIN_CHARS`] ASCII letters, digits, `-` or `_`.
pub fn validate_domain(key: &str, name: &str) -> Result<(), ConfigError> {
    let ok = !name.is_empty()
        && name.len() <= MAX_DOMAIN_CHARS
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_');
    if ok {
        Ok(())
    } else {
        Err(ConfigError::invalid(
            key,
            format!("{name:?}"),
            format!("must be 1 to {MAX_DOMAIN_CHARS} ASCII letters, digits, '-' or '_'"),
        ))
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
    fn auto_writes_csv_up_to_a_million_and_one_rows() {
        let mut t = TraceConfig::default();
        for (cycles, every, rows) in [(10, 1, 11), (10, 3, 5), (9, 3, 4), (0, 7, 1)] {
            t.every = every;
            assert_eq!(t.rows(cycles), rows, "{cycles} cycles, every {every}");
            let kept = (0..=cycles).filter(|&k| t.keeps(k, cycles)).count() as u64;
            assert_eq!(kept, rows, "{cycles} cycles, every {every}");
        }
        t.every = 1;
        assert_eq!(t.format_for(1_000_000), TraceFormat::Csv, "100 s at 10 kHz");
        assert_eq!(t.format_for(1_000_001), TraceFormat::Zstd);
        t.every = 10;
        assert_eq!(t.format_for(10_000_000), TraceFormat::Csv);
        assert_eq!(t.format_for(10_000_001), TraceFormat::Zstd);
        t.format = TraceFormat::Csv;
        assert_eq!(t.format_for(u64::MAX / 2), TraceFormat::Csv);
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
    fn plant_parameters_are_validated_by_key() {
        for (text, key) in [
            ("[plant.links]\nmass_kg = [19.0, 0.0, 10.99]", "plant.links.mass_kg[1]"),
            ("[plant.links]\nmass_scale = [1.0, 1.0, -1.0]", "plant.links.mass_scale[2]"),
            ("[plant.links]\ncom_m = [[0, nan, 0], [-0.51, 0, 0], [-0.67, 0, 0]]", "plant.links.com_m[0][1]"),
            ("[plant.links]\ninertia_kg_m2 = [[0.34, 0.36, 0.31], [0.1, 1.32, 0.1], [0.07, 0.92, 0.93]]", "plant.links.inertia_kg_m2[1]"),
            ("[plant.motors]\nresistance_ohm = [1.6, 1.6, 0.0]", "plant.motors.resistance_ohm[2]"),
            ("[plant.motors]\ninductance_h = [1e-6, 0.001, 0.001]", "plant.motors.inductance_h[0]"),
            ("[plant.motors]\ndamping_n_m_s_per_rad = [0.001, -1, 0.001]", "plant.motors.damping_n_m_s_per_rad[1]"),
            ("[plant.motors]\ngear_ratio = [0.02, 0.02, inf]", "plant.motors.gear_ratio[2]"),
        ] {
            assert_eq!(invalid_key(text), key, "{text}");
        }
        let msg = parse("[plant.motors]\ninductance_h = [1e-6, 0.001, 0.001]")
            .and_then(|c| c.validate().map(|_| c))
            .unwrap_err()
            .to_string();
        assert!(msg.contains("h R / L"), "{msg}");
        let cfg = parse("[plant.links]\nmass_scale = [1.0, 1.3, 1.0]\n[plant.motors]\nresistance_ohm = [1.6, 1.92, 1.6]")
            .expect("valid");
        cfg.validate()
            .expect("a perturbed plant is a valid session");
        assert_eq!(cfg.plant.links.mass_kg(1), 18.18 * 1.3);
        assert_eq!(cfg.plant.motors.motor(1).resistance_ohm, 1.92);
        assert_eq!(cfg.plant.motors.motor(0), PAPER_MOTOR);
        let text = cfg.to_toml_string();
        assert_eq!(parse(&text).expect("round trip"), cfg, "{text}");
    }

    #[test]
    fn robust_adaptation_keys_are_checked_by_name() {
        for (text, key) in [
            (
                "[controller.nafc.robust]\ndead_zone_rad_s = -1e-3",
                "controller.nafc.robust.dead_zone_rad_s",
            ),
            (
                "[controller.nafc.robust]\ndead_zone_rad_s = 5.0",
                "controller.nafc.robust.dead_zone_rad_s",
            ),
            (
                "[controller.nafc.robust]\nshape_bound_v = 0.0",
                "controller.nafc.robust.shape_bound_v",
            ),
            (
                "[controller.nafc.robust]\nshape_bound_v = inf",
                "controller.nafc.robust.shape_bound_v",
            ),
            (
                "[controller.nafc.robust]\nprojection_boundary = 2.0",
                "controller.nafc.robust.projection_boundary",
            ),
            (
                "[controller.nafc.robust]\nreference_rate_hz = 0.0",
                "controller.nafc.robust.reference_rate_hz",
            ),
            (
                "[controller.nafc.robust]\nmin_resistance_share = 1.5",
                "controller.nafc.robust.min_resistance_share",
            ),
            (
                "[controller.nafc.robust]\ndamping_factor = nan",
                "controller.nafc.robust.damping_factor",
            ),
        ] {
            assert_eq!(invalid_key(text), key, "{text}");
        }
        // An unknown value or key is a parse error that names the key.
        for (text, key) in [
            (
                "[controller.nafc]\nadaptation = \"fast\"",
                "controller.nafc.adaptation",
            ),
            ("[controller.nafc.robust]\nmargin = 0.5", "margin"),
        ] {
            match parse(text) {
                Err(ConfigError::Parse { message, .. }) => {
                    assert!(message.contains(key), "{message}")
                }
                other => panic!("expected a parse error for {text:?}, got {other:?}"),
            }
        }
        let cfg = parse("[controller.nafc]\nadaptation = \"robust\"").expect("robust");
        assert_eq!(cfg.controller.nafc.adaptation, Adaptation::Robust);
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
    fn the_handoff_follows_mode_wait_placement_and_pacing() {
        let handoff = |text: &str| parse(text).expect("valid").handoff();
        let lockstep = "mode = \"lockstep\"\n[realtime]\n";
        let realtime = "mode = \"realtime\"\n[realtime]\n";
        // Lockstep on a shared core: nobody notifies, everyone yields.
        assert_eq!(
            handoff(&format!("{lockstep}cores = \"shared\"")),
            Handoff::Yielded
        );
        // SCHED_FIFO processes that never sleep would be throttled: they block instead.
        assert_eq!(
            handoff(&format!(
                "{lockstep}cores = \"shared\"\npacing = \"hybrid\"\nrt = true"
            )),
            Handoff::Notified
        );
        // Real time on a shared core: the plant spins to each period and polls for commands.
        let shared_rt = handoff(&format!("{realtime}cores = \"shared\""));
        assert_eq!(shared_rt, Handoff::SamplesNotified);
        assert!(shared_rt.samples_notified() && !shared_rt.commands_notified());
        // Its controllers are batch tasks, unless they run SCHED_FIFO.
        assert!(shared_rt.controllers_batched(false) && !shared_rt.controllers_batched(true));
        // A shared core whose plant sleeps, then spins to each period: everyone polls and
        // yields, so the core never idles while the plant sleeps.
        assert_eq!(
            handoff(&format!(
                "{realtime}cores = \"shared\"\npacing = \"hybrid\""
            )),
            Handoff::Yielded
        );
        // Under SCHED_FIFO, or where the plant sleeps to the start itself, readers block.
        for extra in ["pacing = \"hybrid\"\nrt = true", "pacing = \"sleep\""] {
            assert_eq!(
                handoff(&format!("{realtime}cores = \"shared\"\n{extra}")),
                Handoff::Notified,
                "{extra}"
            );
        }
        // Under SCHED_FIFO at 2.5 kHz and above, nobody notifies: the controllers sleep until
        // each sample is due.
        for rate in ["2500.0", "10000.0"] {
            let text = format!(
                "mode = \"realtime\"\nrate_hz = {rate}\n[realtime]\ncores = \"shared\"\npacing = \"hybrid\"\nrt = true"
            );
            let clocked = handoff(&text);
            assert_eq!(clocked, Handoff::Clocked, "{rate}");
            assert!(!clocked.samples_notified() && !clocked.commands_notified());
            assert!(!clocked.controllers_batched(true) && !clocked.controllers_batched(false));
        }
        assert_eq!(
            handoff(&format!("{realtime}pacing = \"spin\"")),
            Handoff::SamplesNotified
        );
        // Unresolved auto, any and split block and notify, in either mode.
        for mode in [lockstep, realtime] {
            for cores in ["auto", "any", "split"] {
                let h = handoff(&format!("{mode}cores = \"{cores}\""));
                assert_eq!(h, Handoff::Notified, "{mode} {cores}");
                assert!(h.samples_notified() && h.commands_notified());
            }
            let spun = handoff(&format!("{mode}wait = \"spin\""));
            assert_eq!(spun, Handoff::Spun);
            assert!(!spun.samples_notified() && !spun.commands_notified());
        }
        let yielded = Handoff::Yielded;
        assert!(!yielded.samples_notified() && !yielded.commands_notified());
        // Nobody else: a plant that blocks, or never yields, would keep a batch task waiting.
        for h in [Handoff::Notified, Handoff::Yielded, Handoff::Spun] {
            assert!(!h.controllers_batched(false), "{h:?}");
        }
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
    fn values_that_cannot_run_are_refused_with_physical_bounds() {
        for (text, key) in [
            (
                "[controller]\nestimate_ratio = 5e-324",
                "controller.estimate_ratio",
            ),
            (
                "[controller]\nestimate_ratio = 11.0",
                "controller.estimate_ratio",
            ),
            (
                "[trajectory]\ntravel_rad = [2.0, 1.7e308, 2.0]",
                "trajectory.travel_rad[1]",
            ),
            (
                "[trajectory]\ntravel_rad = [-1.7e308, 2.0, 2.0]",
                "trajectory.travel_rad[0]",
            ),
            // 2 rad in 1 s peaks at pi rad/s, above the no-load 3.08 rad/s.
            (
                "[trajectory]\ntravel_rad = [2.0, 2.0, 2.0]\ntime_s = 1.0",
                "trajectory.travel_rad[0]",
            ),
            (
                "[plant]\nviscous_friction_n_m_s = [0.0, 1e9, 0.0]",
                "plant.viscous_friction_n_m_s[1]",
            ),
            ("[plant]\nrecovery_s = -0.1", "plant.recovery_s"),
            ("[plant]\nrecovery_s = nan", "plant.recovery_s"),
            ("[plant]\nrecovery_s = 1e308", "plant.recovery_s"),
            (
                "[[fault]]\nkind = \"step_disturbance\"\njoint = 2\nat_s = 1.0\nvolts = 1e308",
                "fault[0].volts",
            ),
            (
                "[[fault]]\nkind = \"payload\"\nat_s = 1.0\nmass_kg = 1e308",
                "fault[0].mass_kg",
            ),
            (
                "[[fault]]\nkind = \"payload\"\nat_s = 1.0\nmass_kg = 20.0",
                "fault[0].mass_kg",
            ),
        ] {
            assert_eq!(invalid_key(text), key, "{text}");
        }
        // The bounds themselves: the motor's no-load speed, the payload it can hold, the
        // friction RK4 follows at h = 1e-5 s.
        let m = &PAPER_MOTOR;
        assert!((no_load_speed_rad_s(m) - 40.0 * 0.02 / 0.26).abs() < 1e-12);
        assert!((stall_torque_n_m(m) - 325.0).abs() < 1e-9);
        assert!((max_payload_kg(m) - 325.0 / (9.81 * 1.69)).abs() < 1e-9);
        assert!((max_viscous_friction_n_m_s(1e-5, &PAPER_MOTOR) - 139_250.0).abs() < 1e-6);
        // What is physically possible still runs: the edges, the paper's and the tests' values.
        for text in [
            "[controller]\nestimate_ratio = 0.1",
            "[controller]\nestimate_ratio = 10.0",
            "[trajectory]\ntravel_rad = [9.0, -9.0, 0.0]",
            "[trajectory]\nshape = \"quintic\"\ntravel_rad = [8.0, 2.0, 2.0]",
            "[plant]\nviscous_friction_n_m_s = [139000.0, 1.0, 0.0]",
            "[[fault]]\nkind = \"step_disturbance\"\njoint = \"all\"\nat_s = 2.0\nvolts = -40.0",
            "[[fault]]\nkind = \"payload\"\nat_s = 2.0\nmass_kg = 19.0",
        ] {
            parse(text).unwrap_or_else(|e| panic!("{text}: {e}"));
        }
    }

    #[test]
    fn per_joint_arrays_need_exactly_three_numbers() {
        for text in [
            "[plant]\ninitial_q_rad = [0.0, 1.5, 0.0, \"junk\", {a=1}]",
            "[plant]\ninitial_q_rad = [0.0, 1.5, 0.0, 0.0]",
            "[plant]\ninitial_q_rad = [0.0, 1.5]",
            "[plant]\ninitial_q_rad = [0.0, \"junk\", 0.0]",
            "[plant]\ninitial_q_rad = [\n  0.0,\n  1.5,\n  0.0,\n  4.0,\n]",
        ] {
            let msg = parse(text).unwrap_err().to_string();
            assert!(msg.contains("plant.initial_q_rad"), "{text}: {msg}");
        }
        let msg = parse("[trajectory]\ntravel_rad = [1.0, 1.0, 1.0, 1.0, 1.0]")
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("trajectory.travel_rad")
                && msg.contains("length 5")
                && msg.contains("exactly 3"),
            "{msg}"
        );
        let cfg = parse("[plant]\ninitial_q_rad = [0, 1, 0]").expect("whole numbers are numbers");
        assert_eq!(cfg.plant.initial_q_rad, [0.0, 1.0, 0.0]);
    }

    #[test]
    fn every_parse_error_names_its_key() {
        for (text, key) in [
            ("[[fault]]\nkind = \"step_disturbance\"\njoint = \"2\"\nat_s = 1.0\nvolts = 2.0", "fault[0].joint"),
            ("[realtime]\nrt = false\n[realtime]\nnice = 0", "realtime: duplicate key"),
            ("rate_hz = 1000.0\nrate_hz = 500.0", "rate_hz: duplicate key"),
            ("[[fault]]\nkind = \"sensor_noise\"\njoint = 2\nseed = 1.5", "fault[0].seed"),
            (
                "[[fault]]\nkind = \"payload\"\nat_s = 1.0\nmass_kg = 1.0\n[[fault]]\nkind = \"sensor_noise\"\njoint = 2\nseed = -1",
                "fault[1].seed",
            ),
            ("[[fault]]\nkind = \"step_disturbance\"\njoint = 2\nat_s = 1.0", "fault[0].volts: missing"),
            (
                "[[fault]]\nkind = \"step_disturbance\"\njoint = 2\nat_s = 1.0\nvolts = 1.0\nmass_kg = 3.0",
                "fault[0].mass_kg: not a key",
            ),
            ("[[fault]]\nkind = \"payload\"\nat_s = 1.0\nmass = 1.0", "fault[0].mass"),
            ("[[fault]]\njoint = 2", "fault[0]"),
            ("[[fault]]\nkind = \"kill_controller\"\njoint = 1.5\nat_s = 1.0", "fault[0].joint"),
            ("[supervisor]\nmax_restarts = -1", "supervisor.max_restarts"),
            ("[ controller . nafc ]\nsigma = \"x\"", "controller.nafc.sigma"),
            ("[plant]\ninitial_q_rad = [\n  0.0,\n  \"a\",\n  0.0]", "plant.initial_q_rad"),
        ] {
            let msg = parse(text).unwrap_err().to_string();
            assert!(msg.contains(key), "{text:?}: {msg}");
        }
        let msg =
            parse("[[fault]]\nkind = \"step_disturbance\"\njoint = \"2\"\nat_s = 1.0\nvolts = 2.0")
                .unwrap_err()
                .to_string();
        assert!(msg.contains("\"2\"") && msg.contains("1 to 3"), "{msg}");
    }

    #[test]
    fn echoed_values_are_elided() {
        let huge = "x".repeat(1_000_000);
        for text in [
            format!("rate_hz = \"{huge}\""),
            format!("{huge} = 1.0"),
            format!("[controller]\nkind = \"{huge}\""),
            format!("[[fault]]\nkind = \"step_disturbance\"\njoint = \"{huge}\"\nat_s = 1.0\nvolts = 2.0"),
        ] {
            let msg = parse(&text).unwrap_err().to_string();
            assert!(msg.len() < 600 && msg.contains("(1000000 chars)"), "{}", &msg[..msg.len().min(600)]);
        }
        let e = ConfigError::invalid("k", huge, "rule").to_string();
        assert!(e.len() < 200, "{e}");
        // Numbers too large or too small for a plain decimal come out as Rust reads them.
        let e = ConfigError::invalid("k", 1e300, "rule").to_string();
        assert_eq!(e, "invalid k = 1e300: rule");
        let e = ConfigError::invalid("k", -2.5e-300, "rule").to_string();
        assert_eq!(e, "invalid k = -2.5e-300: rule");
        let e = ConfigError::invalid("k", 0.001, "rule").to_string();
        assert_eq!(e, "invalid k = 0.001: rule");
    }

    #[test]
    fn kills_beyond_the_restarts_and_repeated_stalls() {
        let kill = |j: u32, t: f64| {
            format!("[[fault]]\nkind = \"kill_controller\"\njoint = {j}\nat_s = {t}\n")
        };
        let three = format!("{}{}{}", kill(2, 1.0), kill(2, 2.0), kill(2, 3.0));
        parse(&three).expect("three kills, three restarts");
        let four = format!("{three}{}", kill(2, 4.0));
        let msg = parse(&four).unwrap_err().to_string();
        assert!(
            msg.contains("fault[3].joint") && msg.contains("max_restarts = 3"),
            "{msg}"
        );
        // Kills of different joints' controllers count apart, of the one process together.
        parse(&format!("{three}{}", kill(1, 4.0))).expect("joint 1 has its own restarts");
        assert_eq!(
            invalid_key(&format!("topology = \"single\"\n{three}{}", kill(1, 4.0))),
            "fault[3].joint"
        );
        assert_eq!(
            invalid_key(&format!("[supervisor]\nmax_restarts = 0\n{}", kill(1, 1.0))),
            "fault[0].joint"
        );
        let stall = |t: f64| {
            format!("[[fault]]\nkind = \"controller_stall\"\njoint = 2\nat_s = {t}\nduration_s = 0.05\n")
        };
        let cfg = parse(&format!("{}{}", stall(2.0), stall(1.0))).expect("two stalls of one joint");
        assert_eq!(cfg.faults.len(), 2);
    }

    #[test]
    fn a_session_too_long_to_write_back_is_refused() {
        let fault = "[[fault]]\nkind=\"payload\"\nat_s=1\nmass_kg=1\n";
        let text = fault.repeat(((SESSION_FILE.max_bytes - 1000) / fault.len() as u64) as usize);
        assert!(text.len() as u64 <= SESSION_FILE.max_bytes);
        assert_eq!(invalid_key(&text), "fault");
        parse(&fault.repeat(100)).expect("a hundred faults");
    }

    #[test]
    fn unreadable_file_is_a_read_error() {
        let e = SessionConfig::from_file(Path::new("/nonexistent/session.toml")).unwrap_err();
        assert!(matches!(e, ConfigError::Read(_)), "{e}");
    }
}
