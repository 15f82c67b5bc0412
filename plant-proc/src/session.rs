//! One control session as the plant runs it (SPEC §4): sample k at t_k, the commands computed
//! from it held over [t_k, t_{k+1}), and everything a report needs recorded on the way into
//! buffers sized before the first cycle, so that the loop allocates nothing.

use crate::faults::{payload_from_config, DisturbanceSchedule, PayloadChange, SensorNoise};
use crate::plant::{split, Plant, State};
use crate::reference::ExternalReference;
pub use crate::row::{AppliedCommand, Sample, TraceRow};
use crate::timing_log::{TimedCycle, TimingLog, TIMING_RING_FAULTS, TIMING_WINDOW_CYCLES};
use crate::trace_rows::{TraceReader, TraceRows, WhenFull};
use nalgebra::Vector3;
use shared_types::config::SafeAction;
use shared_types::config::{Mode, ReferenceSource, TraceConfig};
use shared_types::messages::{Desired, ReferencePoint};
use shared_types::run_dir::{JointFigures, ReferenceFigures};
use shared_types::{DesiredTrajectory, NominalModel, SessionConfig, JOINTS};

/// Fine-grid figures of one joint, taken at the start of every integration step (SPEC §5).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct FineStats {
    max_abs_error: f64,
    abs_error_integral: f64,
    max_abs_estimation_error: f64,
    max_abs_estimation_error_after_0p5: f64,
}

/// Sample-grid figures of one joint, taken as each row is recorded, so that they cover the
/// whole session whatever the trace's ring still holds.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct SampleStats {
    max_abs_error: f64,
    /// Trapezoidal integral of |e| over the samples so far (rad s).
    abs_error_integral: f64,
    /// |e| and t of the last row (rad, s).
    last: Option<(f64, f64)>,
    max_abs_voltage: f64,
    saturated_samples: u64,
}

/// Why the plant stopped a session.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SessionError {
    /// The state left the finite numbers: the integration or the closed loop diverged.
    #[error("the plant state became non-finite at t = {t_s} s (cycle {cycle}): the closed loop diverged")]
    Diverged {
        /// Cycle whose period produced it.
        cycle: u64,
        /// Time at the end of that period (s).
        t_s: f64,
    },
    /// A command came for a cycle the session does not have.
    #[error("session already finished all {cycles} cycles")]
    Finished {
        /// N.
        cycles: u64,
    },
}

/// The plant's side of a session: state, schedule and records.
#[derive(Debug, Clone)]
pub struct PlantSession {
    /// The simulated arm.
    pub plant: Plant,
    /// What the tracking error is measured against, without an external reference.
    pub trajectory: DesiredTrajectory,
    /// The external reference, which then replaces the trajectory.
    reference: Option<ExternalReference>,
    /// The controllers' nominal model, to report F - F^.
    pub nominal: NominalModel,
    /// Disturbance voltages.
    pub disturbances: DisturbanceSchedule,
    /// Noise on the published measurements.
    pub noise: SensorNoise,
    /// Real time: periods without a valid command before a joint gets the safe action.
    pub watchdog_periods: u32,
    /// What it gets then.
    pub safe_action: SafeAction,
    /// Samples flagged recovering after the last tripped watchdog clears.
    pub recovery_cycles: u64,
    payload: Option<PayloadChange<3>>,
    rate_hz: f64,
    cycles: u64,
    substeps: u64,
    state: State,
    cycle: u64,
    fine: [FineStats; JOINTS],
    sampled: [SampleStats; JOINTS],
    last_command: AppliedCommand,
    trace: TraceRows,
    /// Which samples the trace keeps (`trace.every`).
    trace_rows: TraceConfig,
    /// The loop's timing faults on their way to `timing.csv`.
    timing: TimingLog,
    /// Playback: the recorded states t_0..t_N the session steps through instead of
    /// integrating (a controllers-only replay feeds the controllers a recorded run's samples).
    playback: Option<Vec<State>>,
}

/// The longest trace an in-process session keeps (rows): that of a 100 s session at 10 kHz.
pub const IN_MEMORY_TRACE_ROWS: usize = 1_000_001;

impl PlantSession {
    /// A session at rest at q0, with its whole trace (N + 1 rows) kept in memory up to
    /// [`IN_MEMORY_TRACE_ROWS`] rows; a longer one keeps only its figures
    /// ([`PlantSession::trace`] is then `None`), so an in-process run's memory stays bounded.
    pub fn new(cfg: &SessionConfig) -> Self {
        let timing = TimingLog::new(1, 1, WhenFull::Drop);
        let rows = cfg.cycles() as usize + 1;
        let trace = if rows <= IN_MEMORY_TRACE_ROWS {
            TraceRows::with_capacity(rows)
        } else {
            TraceRows::ring(1, WhenFull::Drop)
        };
        Self::with_trace(cfg, trace, timing, WhenFull::Drop)
    }

    /// A session whose trace passes through a ring of at most `slots` rows to a writer
    /// ([`PlantSession::trace_reader`]): the memory a long session takes stays that of the
    /// ring. A full ring makes a lockstep loop wait for the writer and a real-time one drop
    /// the row ([`PlantSession::trace_rows_dropped`]).
    pub fn with_trace_ring(cfg: &SessionConfig, slots: usize) -> Self {
        let when_full = match cfg.mode {
            Mode::Lockstep => WhenFull::Wait,
            Mode::Realtime => WhenFull::Drop,
        };
        let slots = slots.min(cfg.cycles() as usize + 1);
        let window = TIMING_WINDOW_CYCLES.min(cfg.cycles() as usize + 1);
        let timing = TimingLog::new(window, TIMING_RING_FAULTS, when_full);
        Self::with_trace(cfg, TraceRows::ring(slots, when_full), timing, when_full)
    }

    fn with_trace(
        cfg: &SessionConfig,
        trace: TraceRows,
        timing: TimingLog,
        when_full: WhenFull,
    ) -> Self {
        let cycles = cfg.cycles();
        let plant = Plant::from_config(cfg);
        // Every slot of the trace was touched as it was made: a first touch in the loop is a
        // page fault, and on a VM the host may take milliseconds to back it (measured: the
        // source of most 10 kHz deadline misses before this).
        Self {
            payload: payload_from_config(cfg, &plant.arm),
            noise: SensorNoise::from_config(cfg),
            watchdog_periods: cfg.plant.watchdog_periods,
            safe_action: cfg.plant.safe_action,
            recovery_cycles: (cfg.plant.recovery_s * cfg.rate_hz).round() as u64,
            plant,
            trajectory: DesiredTrajectory::from_config(cfg),
            // A file's points come with load_reference; until then it holds q0 as a live one.
            reference: (cfg.trajectory.reference != ReferenceSource::Move)
                .then(|| ExternalReference::live(cfg.plant.initial_q_rad, when_full)),
            nominal: cfg.controller.nominal_model(),
            disturbances: DisturbanceSchedule::from_config(cfg),
            rate_hz: cfg.rate_hz,
            cycles,
            substeps: cfg.substeps(),
            state: Plant::rest_state(&cfg.plant.initial_q_rad),
            cycle: 0,
            fine: [FineStats::default(); JOINTS],
            sampled: [SampleStats::default(); JOINTS],
            last_command: AppliedCommand::default(),
            trace,
            trace_rows: cfg.trace.clone(),
            timing,
            playback: None,
        }
    }

    /// Steps through `states` (t_0..t_N, N + 1 of them) instead of integrating: the plant then
    /// publishes a recorded run's states whatever the controllers answer. Refused unless
    /// there is one state per sample.
    pub fn play_back(&mut self, states: Vec<State>) -> Result<(), usize> {
        if states.len() != self.cycles as usize + 1 {
            return Err(states.len());
        }
        self.state = states[0];
        self.playback = Some(states);
        Ok(())
    }

    /// Takes its external reference from recorded `points` (`trajectory.reference = "file"`,
    /// read and checked by [`shared_types::reference::read_references`]).
    pub fn load_reference(&mut self, points: Vec<ReferencePoint>) {
        let when_full = self.trace.when_full();
        self.reference = Some(ExternalReference::recorded(
            self.trajectory.start_rad,
            points,
            when_full,
        ));
    }

    /// The external reference, if the session has one: points are offered to it and applied
    /// at the start of each cycle.
    pub fn external_reference(&mut self) -> Option<&mut ExternalReference> {
        self.reference.as_mut()
    }

    /// The external reference's desired state in force, if the session has one.
    #[inline]
    pub fn reference_in_force(&self) -> Option<Desired> {
        self.reference.as_ref().map(ExternalReference::current)
    }

    /// The external reference's applied points as another thread may read them.
    pub fn reference_reader(&self) -> Option<TraceReader<ReferencePoint>> {
        self.reference.as_ref().map(ExternalReference::reader)
    }

    /// What became of the external reference's points, if the session has one.
    pub fn reference_figures(&self) -> Option<ReferenceFigures> {
        self.reference.as_ref().map(ExternalReference::figures)
    }

    /// Desired position of joint `j` at time `t` within the current cycle (rad): the
    /// external reference in force, or the trajectory.
    #[inline]
    fn desired_q(&self, j: usize, t: f64) -> f64 {
        match &self.reference {
            Some(r) => r.current().q_rad[j],
            None => self.trajectory.desired(j, t).0,
        }
    }

    /// N, the number of control cycles.
    pub fn cycles(&self) -> u64 {
        self.cycles
    }

    /// The next cycle to run, k.
    pub fn cycle(&self) -> u64 {
        self.cycle
    }

    /// Whether all N cycles have run.
    pub fn is_done(&self) -> bool {
        self.cycle >= self.cycles
    }

    /// The sample at t_k for the current k (after the last cycle, the final state at t_N).
    #[inline]
    pub fn sample(&self) -> Sample {
        let (q, qd, ia) = split(&self.state);
        Sample {
            cycle: self.cycle,
            t_s: self.cycle as f64 / self.rate_hz,
            q_rad: q.into(),
            qd_rad_s: qd.into(),
            ia_a: ia.into(),
        }
    }

    /// The sample as the sensors report it: the state at t_k plus any configured noise. The
    /// controllers see this one; the trace and the figures keep the exact state.
    #[inline]
    pub fn measure(&mut self) -> Sample {
        let mut s = self.sample();
        self.noise
            .apply(s.t_s, &mut s.q_rad, &mut s.qd_rad_s, &mut s.ia_a);
        s
    }

    /// The command held from the last cycle.
    pub fn last_command(&self) -> AppliedCommand {
        self.last_command
    }

    /// Applies command k over [t_k, t_{k+1}): records row k, integrates the substeps with the
    /// voltage held, and takes the fine-grid figures at the start of each step.
    pub fn advance(&mut self, command: &AppliedCommand) -> Result<(), SessionError> {
        if self.is_done() {
            return Err(SessionError::Finished {
                cycles: self.cycles,
            });
        }
        let v = Vector3::from(command.voltage_v);
        let first_step = self.cycle * self.substeps;
        self.record_row(command);
        if let Some(states) = &self.playback {
            // The next recorded state, whatever the command: the controllers are under test.
            // Nothing is integrated, so the integration-grid figures stay 0; the sample-grid
            // ones (max and mean |e|) come from the trace as always.
            self.state = states[(self.cycle as usize + 1).min(states.len() - 1)];
        } else {
            for i in 0..self.substeps {
                let n = first_step + i;
                if self.payload.as_ref().is_some_and(|p| n >= p.start_step) {
                    if let Some(p) = self.payload.take() {
                        self.plant.arm = p.arm;
                    }
                }
                self.take_fine_figures(n, Some(command));
                self.state = self
                    .plant
                    .rk4_step(&self.state, &v, &self.disturbances.phi(n));
            }
        }
        self.last_command = *command;
        self.cycle += 1;
        if !self.state.iter().all(|x| x.is_finite()) {
            return Err(SessionError::Diverged {
                cycle: self.cycle - 1,
                t_s: self.cycle as f64 / self.rate_hz,
            });
        }
        if self.is_done() {
            // The final state at t_N is recorded too; no command is computed from it.
            if self.playback.is_none() {
                self.take_fine_figures(self.cycle * self.substeps, None);
            }
            let last = self.last_command;
            self.record_row(&last);
        }
        Ok(())
    }

    fn record_row(&mut self, command: &AppliedCommand) {
        let sample = self.sample();
        let q_desired_rad = std::array::from_fn(|j| self.desired_q(j, sample.t_s));
        for (j, f) in self.sampled.iter_mut().enumerate() {
            let e = (q_desired_rad[j] - sample.q_rad[j]).abs();
            f.max_abs_error = f.max_abs_error.max(e);
            if let Some((ep, tp)) = f.last {
                f.abs_error_integral += 0.5 * (e + ep) * (sample.t_s - tp);
            }
            f.last = Some((e, sample.t_s));
            // The final row (t_N) holds the last command again; it is not one more sample.
            if sample.cycle < self.cycles {
                f.max_abs_voltage = f.max_abs_voltage.max(command.voltage_v[j].abs());
                f.saturated_samples += u64::from(command.saturated[j]);
            }
        }
        if self.trace_rows.keeps(sample.cycle, self.cycles) {
            self.trace.push(TraceRow {
                sample,
                q_desired_rad,
                command: *command,
            });
        }
    }

    #[inline]
    fn take_fine_figures(&mut self, n: u64, command: Option<&AppliedCommand>) {
        let h = self.plant.step_s;
        let t = n as f64 * h;
        let (q, qd, ia) = split(&self.state);
        let end = n == self.cycles * self.substeps;
        for j in 0..JOINTS {
            let e = (self.desired_q(j, t) - q[j]).abs();
            let f = &mut self.fine[j];
            if !e.is_finite() {
                // A diverged step: advance() reports it; the figures keep what was finite.
                continue;
            }
            f.max_abs_error = f.max_abs_error.max(e);
            let weight = if n == 0 || end { 0.5 } else { 1.0 };
            f.abs_error_integral += weight * e * h;
            if let Some(c) = command {
                let df = (self
                    .nominal
                    .measured_uncertainty(c.voltage_v[j], ia[j], qd[j])
                    - c.f_hat_v[j])
                    .abs();
                f.max_abs_estimation_error = f.max_abs_estimation_error.max(df);
                if t >= 0.5 {
                    f.max_abs_estimation_error_after_0p5 =
                        f.max_abs_estimation_error_after_0p5.max(df);
                }
            }
        }
    }

    /// The recorded rows, k = 0..N once done; `None` once a ring wrapped over them.
    pub fn trace(&self) -> Option<&[TraceRow]> {
        self.trace.as_slice()
    }

    /// Rows a real-time ring dropped because the writer had not taken the older ones.
    pub fn trace_rows_dropped(&self) -> u64 {
        self.trace.dropped()
    }

    /// The trace as another thread may read it while the session runs.
    pub fn trace_reader(&self) -> TraceReader {
        self.trace.reader()
    }

    /// The loop's record of each cycle's timing faults ([`TimingLog`]).
    pub fn timing_mut(&mut self) -> &mut TimingLog {
        &mut self.timing
    }

    /// The closed cycles' timing faults as another thread may read them.
    pub fn timing_reader(&self) -> TraceReader<TimedCycle> {
        self.timing.reader()
    }

    /// Timing faults a real-time ring dropped because the writer had not taken the older
    /// ones.
    pub fn timing_faults_dropped(&self) -> u64 {
        self.timing.dropped()
    }

    /// Per-joint figures over what has run.
    pub fn figures(&self) -> [JointFigures; JOINTS] {
        let duration = self.cycle as f64 / self.rate_hz;
        std::array::from_fn(|j| {
            let mut out = JointFigures {
                max_abs_error_fine_rad: self.fine[j].max_abs_error,
                mean_abs_error_fine_rad: self.fine[j].abs_error_integral
                    / duration.max(f64::MIN_POSITIVE),
                max_abs_estimation_error_v: self.fine[j].max_abs_estimation_error,
                max_abs_estimation_error_after_0p5_v: self.fine[j]
                    .max_abs_estimation_error_after_0p5,
                ..Default::default()
            };
            let f = &self.sampled[j];
            out.max_abs_error_rad = f.max_abs_error;
            out.max_abs_voltage_v = f.max_abs_voltage;
            out.saturated_samples = f.saturated_samples;
            out.mean_abs_error_rad = f.abs_error_integral / duration.max(f64::MIN_POSITIVE);
            out
        })
    }
}
