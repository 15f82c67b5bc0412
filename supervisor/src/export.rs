//! `supervisor export RUN_DIR --iox2`: a run's state and command streams as iceoryx2 record
//! files (the human-readable format of `iceoryx2-userland-record-and-replay`, the crate the
//! `iox2` CLI records and replays with), so that `iox2 service replay` can republish a run
//! onto a live service. The payloads are the stack's own wire types, rebuilt from the run
//! directory: the trace's states with the session's seeded sensor noise applied as the plant
//! applied it, the timing's late-sample flags, and the commands the plant applied fresh.

use iceoryx2::prelude::*;
use iceoryx2::service::header::publish_subscribe::Header;
use iceoryx2::service::static_config::message_type_details::{TypeDetail, TypeVariant};
use iceoryx2_userland_record_and_replay::prelude::*;
use iceoryx2_userland_record_and_replay::recorder::Recorder;
use plant_proc::faults::SensorNoise;
use plant_proc::reference::ExternalReference;
use plant_proc::trace_rows::WhenFull;
use shared_types::config::ReferenceSource;
use shared_types::messages::{
    CommandKind, JointCommand, PlantSample, ADAPTIVE_PARAMETERS, SAMPLE_FINAL, SAMPLE_LATE,
    SAMPLE_REFERENCE,
};
use shared_types::reference::read_references;
use shared_types::run_dir::{
    read_result, ResultError, Summary, REFERENCES_FILE, SESSION_FILE, SUMMARY_FILE, TIMING_FILE,
    TRACE_FILE,
};
use shared_types::services::ServiceNames;
use shared_types::timing::{read_timing_faults, TimingError};
use shared_types::trace::{JointColumn, TIME_COLUMN};
use shared_types::{ConfigError, SessionConfig, JOINTS};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The exported state stream.
pub const STATE_RECORD: &str = "state.iox2";
/// The exported command stream.
pub const COMMAND_RECORD: &str = "command.iox2";

/// Why a run could not be exported.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// A file of the run is missing or not this version's (exit 2).
    #[error("cannot export {}: {why}", dir.display())]
    NotExportable {
        /// The run directory.
        dir: PathBuf,
        /// What is wrong.
        why: String,
    },
    /// Its session is not valid here (exit 2).
    #[error("cannot export: {0}")]
    Session(#[from] ConfigError),
    /// Its result is not this version's (exit 2).
    #[error("cannot export: {0}")]
    Result(#[from] ResultError),
    /// Its timing is not this version's (exit 2).
    #[error("cannot export: {0}")]
    Timing(#[from] TimingError),
    /// Its trace cannot be read (exit 2).
    #[error("cannot export: {0}")]
    Trace(#[from] crate::trace::TraceError),
    /// The output directory is not new or empty (exit 2).
    #[error(transparent)]
    Out(#[from] crate::run::RunError),
    /// iceoryx2's recorder refused (exit 1).
    #[error("{}: {message}", path.display())]
    Record {
        /// The record file.
        path: PathBuf,
        /// What the recorder said.
        message: String,
    },
}

impl ExportError {
    /// 2 for what the run directory or `--out` is, 1 for a failure to write.
    pub fn exit_code(&self) -> u8 {
        match self {
            ExportError::Record { .. } => 1,
            ExportError::Out(e) => e.exit_code(),
            _ => 2,
        }
    }
}

/// What `export` wrote.
#[derive(Debug, Clone)]
pub struct Exported {
    /// The state record and its service.
    pub state: (PathBuf, String),
    /// The command record and its service.
    pub command: (PathBuf, String),
    /// Samples written.
    pub samples: u64,
    /// Commands written.
    pub commands: u64,
}

/// The record types of a pub/sub service of `T` without a user header, as `iox2` reads them
/// off a live service.
fn types<T: ZeroCopySend>() -> ServiceTypes {
    ServiceTypes {
        payload: TypeDetail::new::<T>(TypeVariant::FixedSize),
        user_header: TypeDetail::new::<()>(TypeVariant::FixedSize),
        system_header: TypeDetail::new::<Header>(TypeVariant::FixedSize),
    }
}

/// The bytes of a wire value (`repr(C)`, plain numbers).
fn bytes_of<T: ZeroCopySend>(value: &T) -> &[u8] {
    // SAFETY: T is a ZeroCopySend wire type: repr(C), Copy, no pointers; reading its bytes is
    // what iceoryx2 itself does when it copies it into shared memory.
    unsafe { std::slice::from_raw_parts((value as *const T).cast(), std::mem::size_of::<T>()) }
}

/// A record file, created new.
fn recorder(path: &Path, types: &ServiceTypes, service: &str) -> Result<Recorder, ExportError> {
    let err = |message: String| ExportError::Record {
        path: path.to_path_buf(),
        message,
    };
    let file = FilePath::new(path.display().to_string().as_bytes())
        .map_err(|e| err(format!("not a file path: {e:?}")))?;
    let name = ServiceName::new(service).map_err(|e| err(format!("{e:?}")))?;
    RecorderBuilder::new(types)
        .data_representation(DataRepresentation::HumanReadable)
        .create(&file, &name)
        .map_err(|e| err(format!("{e:?}")))
}

/// Writes `run`'s state and command streams into `out` (a new or empty directory).
pub fn export_iox2(run: &Path, out: &Path) -> Result<Exported, ExportError> {
    crate::run::check_outside(run, out)?;
    for file in [SESSION_FILE, TRACE_FILE, TIMING_FILE, SUMMARY_FILE] {
        let missing = match file {
            // Or the parts of a split trace.
            TRACE_FILE => shared_types::run_dir::trace_files(run).is_empty(),
            _ => !run.join(file).is_file(),
        };
        if missing {
            return Err(ExportError::NotExportable {
                dir: run.to_path_buf(),
                why: format!("it has no {file} (not a finished run directory of this version)"),
            });
        }
    }
    let cfg = SessionConfig::from_file(&run.join(SESSION_FILE))?;
    if cfg.trace.every != 1 {
        return Err(ExportError::NotExportable {
            dir: run.to_path_buf(),
            why: format!(
                "its {TRACE_FILE} keeps every {}th sample only (trace.every), and the wire carried every one",
                cfg.trace.every
            ),
        });
    }
    let summary: Summary = read_result(&run.join(SUMMARY_FILE))?;
    let timing = read_timing_faults(&run.join(TIMING_FILE), cfg.cycles())?;
    // The columns the wire carried, in this order: t, then per quantity every joint's.
    let per_joint = |c: JointColumn| (1..=JOINTS).map(move |j| c.name(j));
    let columns: Vec<String> = std::iter::once(TIME_COLUMN.to_string())
        .chain(per_joint(JointColumn::Q))
        .chain(per_joint(JointColumn::Qd))
        .chain(per_joint(JointColumn::Ia))
        .chain(per_joint(JointColumn::V))
        .chain(per_joint(JointColumn::FHat))
        .chain(per_joint(JointColumn::Saturated))
        .chain((1..=JOINTS).flat_map(|j| {
            (1..=ADAPTIVE_PARAMETERS).map(move |p| JointColumn::AdaptiveParameter(p).name(j))
        }))
        .collect();
    let at = |quantity: usize, j: usize| 1 + quantity * JOINTS + j;
    crate::run::check_run_dir(out)?;
    std::fs::create_dir_all(out).map_err(|e| ExportError::Record {
        path: out.to_path_buf(),
        message: e.to_string(),
    })?;
    let names = ServiceNames::new(&summary.session_id);
    let (state_path, command_path) = (out.join(STATE_RECORD), out.join(COMMAND_RECORD));
    let mut states = recorder(&state_path, &types::<PlantSample>(), &names.state())?;
    let mut commands = recorder(&command_path, &types::<JointCommand>(), &names.command())?;
    let zero_header = vec![0u8; std::mem::size_of::<Header>()];
    let mut noise = SensorNoise::from_config(&cfg);
    let n = cfg.cycles() as usize;
    let (mut samples, mut sent) = (0u64, 0u64);
    let write = |r: &mut Recorder, path: &Path, at: f64, payload: &[u8]| {
        r.write(RawRecord {
            timestamp: Duration::from_secs_f64(at.max(0.0)),
            system_header: &zero_header,
            user_header: &[],
            payload,
        })
        .map_err(|e| ExportError::Record {
            path: path.to_path_buf(),
            message: format!("{e:?}"),
        })
    };
    let mut reference = match cfg.trajectory.reference {
        ReferenceSource::Move => None,
        _ => {
            let points = read_references(&run.join(REFERENCES_FILE)).map_err(|e| {
                ExportError::NotExportable {
                    dir: run.to_path_buf(),
                    why: format!("its external reference cannot be read back: {e}"),
                }
            })?;
            // The points as the plant applied them (its writer ring unread: nothing waits).
            Some(ExternalReference::recorded(
                cfg.plant.initial_q_rad,
                points,
                WhenFull::Drop,
            ))
        }
    };
    let mut k = 0usize;
    let mut failed: Option<ExportError> = None;
    let mut one_row = |row: &[f64]| -> Result<(), ExportError> {
        if k > n {
            return Ok(());
        }
        let cycle_timing = timing.at(k as u64);
        let mut sample = PlantSample {
            cycle: k as u64,
            t_s: row[0],
            q_rad: std::array::from_fn(|j| row[at(0, j)]),
            qd_rad_s: std::array::from_fn(|j| row[at(1, j)]),
            ia_a: std::array::from_fn(|j| row[at(2, j)]),
            published_ns: 0,
            flags: 0,
            joints: JOINTS as u32,
            // The trace keeps neither the live miss count nor the round trips.
            deadline_misses: 0,
            round_trip_ns: 0,
            q_desired_rad: [0.0; JOINTS],
            qd_desired_rad_s: [0.0; JOINTS],
        };
        if let Some(r) = &mut reference {
            // The points the plant applied, as it forwarded them.
            r.apply(k as u64);
            let desired = r.current();
            sample.flags |= SAMPLE_REFERENCE;
            sample.q_desired_rad = desired.q_rad;
            sample.qd_desired_rad_s = desired.qd_rad_s;
        }
        if k < n {
            // What the plant published: the measurement, noise included (drawn per cycle).
            noise.apply(
                sample.t_s,
                &mut sample.q_rad,
                &mut sample.qd_rad_s,
                &mut sample.ia_a,
            );
            if cycle_timing.plant_late() {
                sample.flags |= SAMPLE_LATE;
            }
        } else {
            sample.flags |= SAMPLE_FINAL;
        }
        write(&mut states, &state_path, row[0], bytes_of(&sample))?;
        samples += 1;
        if k >= n {
            k += 1;
            return Ok(());
        }
        for j in 0..JOINTS {
            if cycle_timing.plant_late() || cycle_timing.held(j) || !cycle_timing.computed(j) {
                continue;
            }
            let command = JointCommand {
                cycle: k as u64,
                joint: j as u32,
                kind: CommandKind::Voltage as u32,
                voltage_v: row[at(3, j)],
                f_hat_v: row[at(4, j)],
                compute_ns: 0,
                saturated: (row[at(5, j)] != 0.0) as u32,
                pid: 0,
                adaptive_parameters: std::array::from_fn(|p| {
                    row[1 + 6 * JOINTS + j * ADAPTIVE_PARAMETERS + p]
                }),
            };
            write(&mut commands, &command_path, row[0], bytes_of(&command))?;
            sent += 1;
        }
        k += 1;
        Ok(())
    };
    // One row at a time: a session of hours exports in the memory of a row.
    crate::trace::for_each_row(run, &columns, |row| match one_row(row) {
        Ok(()) => std::ops::ControlFlow::Continue(()),
        Err(e) => {
            failed = Some(e);
            std::ops::ControlFlow::Break(())
        }
    })?;
    if let Some(e) = failed {
        return Err(e);
    }
    Ok(Exported {
        state: (state_path, names.state()),
        command: (command_path, names.command()),
        samples,
        commands: sent,
    })
}
