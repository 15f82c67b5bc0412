//! `supervisor export RUN_DIR --mcap FILE`: a run as one MCAP file (profile `ros2`, `ros2msg`
//! schemas, CDR messages), which Foxglove, PlotJuggler and Rerun open as they open a rosbag2
//! recording. Every message's log and publish time is the run's simulated t; the trace is read
//! a row at a time, so an export of hours takes the memory of a row and a chunk.

pub use crate::events::t_ns;
use crate::events::{run_events, RunEvent};
use byteorder::LittleEndian;
use serde::Serialize;
use shared_types::run_dir::{
    read_result, trace_files, ResultError, Summary, SESSION_FILE, SUMMARY_FILE, TIMING_FILE,
    TRACE_FILE,
};
use shared_types::timing::{read_timing_faults, CycleTiming, TimingError};
use shared_types::trace::{header, JointColumn};
use shared_types::{ConfigError, SessionConfig, JOINTS};
use std::collections::BTreeMap;
use std::io::{BufWriter, Write as _};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The joint names `/joint_states` carries, as a URDF of the arm would name them.
pub const JOINT_NAMES: [&str; JOINTS] = ["joint1", "joint2", "joint3"];

/// ROS 2's CDR encapsulation header: plain CDR, little-endian.
const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// The line rosbag2 puts between a message definition and each of its dependencies.
const SEPARATOR: &str =
    "================================================================================";

const TIME_MSG: &str = "int32 sec\nuint32 nanosec\n";
const HEADER_MSG: &str = "builtin_interfaces/Time stamp\nstring frame_id\n";
const JOINT_STATE_MSG: &str = "std_msgs/Header header\n\
string[] name\n\
float64[] position\n\
float64[] velocity\n\
float64[] effort\n";
const JOINT_CONTROLLER_MSG: &str = "# One joint's controller side of one sample (a trace row).\n\
std_msgs/Header header\n\
float64 q_desired_rad\n\
float64 e_rad\n\
float64 v_v\n\
float64 f_v\n\
float64 f_hat_v\n\
bool saturated\n\
bool held\n\
float64[] adaptive_parameters_v\n";
const TIMING_FAULT_MSG: &str =
    "# A cycle that was not nominal for one joint, or for the plant (timing.csv).\n\
std_msgs/Header header\n\
uint64 cycle\n\
# plant_late, skipped, late or rejoined\n\
string kind\n\
# 1-based; 0 for the plant itself\n\
uint8 joint\n\
bool computed\n\
bool held\n\
bool rejoined\n";
const EVENT_MSG: &str =
    "# What happened in the run: an injected fault, a restart, a watchdog trip, a recovery.\n\
std_msgs/Header header\n\
string kind\n\
# 1-based; 0 for every joint or none\n\
uint8 joint\n\
string detail\n";

/// A `ros2msg` schema: the definition, then each dependency after a separator line and its
/// `MSG: pkg/Name` line, as rosbag2 writes them.
fn schema_text(main: &str) -> String {
    let mut text = main.to_string();
    for (name, def) in [
        ("std_msgs/Header", HEADER_MSG),
        ("builtin_interfaces/Time", TIME_MSG),
    ] {
        text += &format!("{SEPARATOR}\nMSG: {name}\n{def}");
    }
    text
}

/// The topics, in the order they are added; `JointController` is per joint.
const JOINT_STATES: &str = "/joint_states";
const TIMING: &str = "/nafc/timing";
const EVENTS: &str = "/nafc/events";

/// Why a run could not be exported to MCAP.
#[derive(Debug, thiserror::Error)]
pub enum McapExportError {
    /// A file of the run is missing or not this version's (exit 2).
    #[error("cannot export {}: {why}", dir.display())]
    NotExportable {
        /// The run directory.
        dir: PathBuf,
        /// What is wrong.
        why: String,
    },
    /// The output file cannot be the one given (exit 2).
    #[error("cannot export to --mcap {}: {why}", path.display())]
    Out {
        /// The file given.
        path: PathBuf,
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
    /// The file could not be written (exit 1).
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
    /// The MCAP writer refused (exit 1).
    #[error("{}: {source}", path.display())]
    Mcap {
        /// The file.
        path: PathBuf,
        /// What the writer said.
        #[source]
        source: mcap::McapError,
    },
    /// A message could not be encoded (exit 1).
    #[error("{topic}: {source}")]
    Cdr {
        /// Its topic.
        topic: String,
        /// What the encoder said.
        #[source]
        source: cdr_encoding::Error,
    },
}

impl McapExportError {
    /// 2 for what the run directory or `--mcap` is, 1 for a failure to write.
    pub fn exit_code(&self) -> u8 {
        match self {
            McapExportError::Io { .. }
            | McapExportError::Mcap { .. }
            | McapExportError::Cdr { .. } => 1,
            _ => 2,
        }
    }
}

/// What `export --mcap` wrote.
#[derive(Debug, Clone)]
pub struct McapExported {
    /// The file.
    pub path: PathBuf,
    /// Trace rows read (one `/joint_states` message each).
    pub rows: u64,
    /// The session's `trace.every`: rows are every this many samples.
    pub trace_every: u64,
    /// Each topic with its message type and message count, in the file's channel order.
    pub topics: Vec<(String, &'static str, u64)>,
    /// The file's size.
    pub bytes: u64,
    /// Wall time of the export (s).
    pub seconds: f64,
}

#[derive(Serialize)]
struct Time {
    sec: i32,
    nanosec: u32,
}

#[derive(Serialize)]
struct Header {
    stamp: Time,
    frame_id: &'static str,
}

impl Header {
    fn at(ns: u64) -> Self {
        Self {
            stamp: Time {
                sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX),
                nanosec: (ns % 1_000_000_000) as u32,
            },
            frame_id: "",
        }
    }
}

#[derive(Serialize)]
struct JointState<'a> {
    header: Header,
    name: &'a [&'a str],
    position: &'a [f64],
    velocity: &'a [f64],
    effort: &'a [f64],
}

#[derive(Serialize)]
struct JointController<'a> {
    header: Header,
    q_desired_rad: f64,
    e_rad: f64,
    v_v: f64,
    f_v: f64,
    f_hat_v: f64,
    saturated: bool,
    held: bool,
    adaptive_parameters_v: &'a [f64],
}

#[derive(Serialize)]
struct TimingFault<'a> {
    header: Header,
    cycle: u64,
    kind: &'a str,
    joint: u8,
    computed: bool,
    held: bool,
    rejoined: bool,
}

#[derive(Serialize)]
struct Event<'a> {
    header: Header,
    kind: &'a str,
    joint: u8,
    detail: &'a str,
}

/// The messages a non-nominal cycle gives: the plant's lateness, and each joint that did not
/// compute and apply the sample fresh.
fn timing_faults(t: CycleTiming) -> impl Iterator<Item = (&'static str, u8, bool, bool, bool)> {
    let plant = t
        .plant_late()
        .then_some(("plant_late", 0, false, false, false));
    let joints = (0..JOINTS).filter_map(move |j| {
        let (computed, held, rejoined) = (t.computed(j), t.held(j), t.rejoined(j));
        let kind = if rejoined {
            "rejoined"
        } else if !computed {
            "skipped"
        } else if held {
            "late"
        } else {
            return None;
        };
        Some((kind, j as u8 + 1, computed, held, rejoined))
    });
    plant.into_iter().chain(joints)
}

/// One topic of the file.
struct Channel {
    id: u16,
    topic: String,
    type_name: &'static str,
    messages: u64,
}

/// The file as it is written: temporary, beside the target.
type Sink<'a> = BufWriter<&'a std::fs::File>;

/// The MCAP file being written: its channels, their counts and a buffer reused per message.
struct Out<'a> {
    writer: mcap::Writer<Sink<'a>>,
    path: PathBuf,
    channels: Vec<Channel>,
    buf: Vec<u8>,
}

impl Out<'_> {
    fn mcap_err(&self) -> impl FnOnce(mcap::McapError) -> McapExportError + '_ {
        |source| McapExportError::Mcap {
            path: self.path.clone(),
            source,
        }
    }

    /// Adds `topic` of type `name`; returns its index.
    fn channel(
        &mut self,
        topic: &str,
        name: &'static str,
        def: &str,
    ) -> Result<usize, McapExportError> {
        let schema = self
            .writer
            .add_schema(name, "ros2msg", schema_text(def).as_bytes())
            .map_err(|source| McapExportError::Mcap {
                path: self.path.clone(),
                source,
            })?;
        let id = self
            .writer
            .add_channel(schema, topic, "cdr", &BTreeMap::new())
            .map_err(|source| McapExportError::Mcap {
                path: self.path.clone(),
                source,
            })?;
        self.channels.push(Channel {
            id,
            topic: topic.to_string(),
            type_name: name,
            messages: 0,
        });
        Ok(self.channels.len() - 1)
    }

    /// Writes the summary and flushes; each topic with its type and message count.
    fn finish(mut self) -> Result<Vec<(String, &'static str, u64)>, McapExportError> {
        self.writer.finish().map_err(self.mcap_err())?;
        self.writer
            .into_inner()
            .flush()
            .map_err(|source| McapExportError::Io {
                path: self.path.clone(),
                source,
            })?;
        Ok(self
            .channels
            .into_iter()
            .map(|c| (c.topic, c.type_name, c.messages))
            .collect())
    }

    /// Writes `message` on channel `c` at `ns`.
    fn write<T: Serialize>(
        &mut self,
        c: usize,
        ns: u64,
        message: &T,
    ) -> Result<(), McapExportError> {
        self.buf.clear();
        self.buf.extend_from_slice(&CDR_LE);
        let channel = &mut self.channels[c];
        cdr_encoding::to_writer::<_, LittleEndian, _>(&mut self.buf, message).map_err(
            |source| McapExportError::Cdr {
                topic: channel.topic.clone(),
                source,
            },
        )?;
        let header = mcap::records::MessageHeader {
            channel_id: channel.id,
            // MCAP's sequence is 32 bits: a session of more rows wraps it, as it allows.
            sequence: channel.messages as u32,
            log_time: ns,
            publish_time: ns,
        };
        channel.messages += 1;
        let buf = std::mem::take(&mut self.buf);
        let written = self.writer.write_to_known_channel(&header, &buf);
        self.buf = buf;
        written.map_err(self.mcap_err())
    }
}

/// Refuses an output file that exists, lies inside the run directory, or has no directory.
fn check_out(run: &Path, path: &Path) -> Result<PathBuf, McapExportError> {
    let bad = |why: String| McapExportError::Out {
        path: path.to_path_buf(),
        why,
    };
    if path.symlink_metadata().is_ok() {
        return Err(bad(
            "it exists already; export never overwrites, give a new file".into(),
        ));
    }
    let name = path
        .file_name()
        .ok_or_else(|| bad("it names no file".into()))?;
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let parent = parent
        .canonicalize()
        .ok()
        .filter(|p| p.is_dir())
        .ok_or_else(|| bad(format!("its directory {} does not exist", parent.display())))?;
    if run.canonicalize().is_ok_and(|run| parent.starts_with(run)) {
        return Err(bad(format!(
            "it is inside the recording {}, which is never written to; give a file outside it",
            run.display()
        )));
    }
    Ok(parent.join(name))
}

/// Writes `run` as the MCAP file `path` (new, outside the run): written beside it under a
/// temporary name and renamed into place when whole, so a failed export leaves nothing.
pub fn export_mcap(run: &Path, path: &Path) -> Result<McapExported, McapExportError> {
    let began = Instant::now();
    let not_exportable = |why: String| McapExportError::NotExportable {
        dir: run.to_path_buf(),
        why,
    };
    if !run.is_dir() {
        return Err(not_exportable("no such directory".into()));
    }
    for file in [SESSION_FILE, TRACE_FILE, TIMING_FILE, SUMMARY_FILE] {
        let missing = match file {
            // Or the binary trace, or the parts of a split one.
            TRACE_FILE => trace_files(run).is_empty(),
            _ => !run.join(file).is_file(),
        };
        if missing {
            return Err(not_exportable(format!(
                "it has no {file} (not a finished run directory of this version)"
            )));
        }
    }
    let target = check_out(run, path)?;
    let cfg = SessionConfig::from_file(&run.join(SESSION_FILE))?;
    let summary: Summary = read_result(&run.join(SUMMARY_FILE))?;
    let timing = read_timing_faults(&run.join(TIMING_FILE), cfg.cycles())?;
    let events = run_events(&summary);
    // Km Ia: the motor's torque on its shaft (the joint gets it through the gear, over r).
    let km = cfg.plant.motors.torque_constant_n_m_per_a;
    let rate_hz = cfg.rate_hz;

    let io_err = |source| McapExportError::Io {
        path: target.clone(),
        source,
    };
    let dir = target.parent().unwrap_or(Path::new("."));
    let name = target.file_name().unwrap_or_default();
    let mut prefix = std::ffi::OsString::from(".");
    prefix.push(name);
    prefix.push(".");
    // The umask applies, as to any file the user makes (tempfile's own default is 0600).
    use std::os::unix::fs::PermissionsExt;
    let tmp = tempfile::Builder::new()
        .prefix(&prefix)
        .suffix(".tmp")
        .permissions(std::fs::Permissions::from_mode(0o666))
        .tempfile_in(dir)
        .map_err(io_err)?;
    let options = mcap::WriteOptions::new()
        .profile("ros2")
        .compression(Some(mcap::Compression::Zstd));
    let writer = options
        .create(BufWriter::with_capacity(1 << 20, tmp.as_file()))
        .map_err(|source| McapExportError::Mcap {
            path: target.clone(),
            source,
        })?;
    let mut out = Out {
        writer,
        path: target.clone(),
        channels: Vec::new(),
        buf: Vec::with_capacity(512),
    };
    let joint_states = out.channel(JOINT_STATES, "sensor_msgs/msg/JointState", JOINT_STATE_MSG)?;
    let mut controllers = [0; JOINTS];
    for (j, c) in controllers.iter_mut().enumerate() {
        *c = out.channel(
            &format!("/nafc/joint{}/controller", j + 1),
            "nafc_stack/msg/JointController",
            JOINT_CONTROLLER_MSG,
        )?;
    }
    let timing_channel = out.channel(TIMING, "nafc_stack/msg/TimingFault", TIMING_FAULT_MSG)?;
    let events_channel = out.channel(EVENTS, "nafc_stack/msg/Event", EVENT_MSG)?;

    // Every column, in the trace's own order: per joint, JointColumn::all()'s.
    let columns = header();
    let per_joint = JointColumn::all().count();
    let slot = |c: JointColumn| JointColumn::all().position(|x| x == c).unwrap_or(0);
    let [q, qd, q_desired, e, ia, v, f, f_hat, saturated, held, p1] = [
        JointColumn::Q,
        JointColumn::Qd,
        JointColumn::QDesired,
        JointColumn::E,
        JointColumn::Ia,
        JointColumn::V,
        JointColumn::F,
        JointColumn::FHat,
        JointColumn::Saturated,
        JointColumn::Held,
        JointColumn::AdaptiveParameter(1),
    ]
    .map(slot);
    let parameters = per_joint - p1;

    let mut faults = timing.faults().iter().peekable();
    let mut pending = events.iter().peekable();
    // The timing faults of cycles up to `cycle` and the events up to `ns`, merged in time
    // order; `after` marks events past the trace's last sample (at `after` ns).
    let drain = |out: &mut Out,
                 faults: &mut std::iter::Peekable<std::slice::Iter<(u64, CycleTiming)>>,
                 pending: &mut std::iter::Peekable<std::slice::Iter<RunEvent>>,
                 cycle: u64,
                 ns: u64,
                 after: Option<u64>| {
        loop {
            let fault_ns = faults
                .peek()
                .filter(|(k, _)| *k <= cycle)
                .map(|(k, _)| t_ns(*k as f64 / rate_hz));
            let event_ns = pending.peek().filter(|e| e.at_ns <= ns).map(|e| e.at_ns);
            match (fault_ns, event_ns) {
                (Some(f), e) if e.is_none_or(|e| f <= e) => {
                    if let Some((k, t)) = faults.next() {
                        for (kind, joint, computed, held, rejoined) in timing_faults(*t) {
                            let m = TimingFault {
                                header: Header::at(f),
                                cycle: *k,
                                kind,
                                joint,
                                computed,
                                held,
                                rejoined,
                            };
                            out.write(timing_channel, f, &m)?;
                        }
                    }
                }
                (_, Some(at_ns)) => {
                    if let Some(e) = pending.next() {
                        let detail = match after {
                            Some(last) => format!(
                                "{} (after the trace's last sample, t = {} s)",
                                e.detail,
                                last as f64 * 1e-9
                            ),
                            None => e.detail.clone(),
                        };
                        let m = Event {
                            header: Header::at(at_ns),
                            kind: e.kind,
                            joint: e.joint,
                            detail: &detail,
                        };
                        out.write(events_channel, at_ns, &m)?;
                    }
                }
                _ => return Ok::<(), McapExportError>(()),
            }
        }
    };
    let mut rows = 0u64;
    let mut last_ns = 0u64;
    let mut failed: Option<McapExportError> = None;
    let mut one_row = |row: &[f64]| -> Result<(), McapExportError> {
        let t_s = row[0];
        let ns = t_ns(t_s);
        // What happened up to this sample goes first: the file is in time order.
        let cycle = (t_s * rate_hz).round() as u64;
        drain(&mut out, &mut faults, &mut pending, cycle, ns, None)?;
        let joint = |j: usize, c: usize| row[1 + j * per_joint + c];
        let position: [f64; JOINTS] = std::array::from_fn(|j| joint(j, q));
        let velocity: [f64; JOINTS] = std::array::from_fn(|j| joint(j, qd));
        let effort: [f64; JOINTS] = std::array::from_fn(|j| km[j] * joint(j, ia));
        let state = JointState {
            header: Header::at(ns),
            name: &JOINT_NAMES,
            position: &position,
            velocity: &velocity,
            effort: &effort,
        };
        out.write(joint_states, ns, &state)?;
        for (j, &c) in controllers.iter().enumerate() {
            let base = 1 + j * per_joint;
            let m = JointController {
                header: Header::at(ns),
                q_desired_rad: joint(j, q_desired),
                e_rad: joint(j, e),
                v_v: joint(j, v),
                f_v: joint(j, f),
                f_hat_v: joint(j, f_hat),
                saturated: joint(j, saturated) != 0.0,
                held: joint(j, held) != 0.0,
                adaptive_parameters_v: &row[base + p1..base + p1 + parameters],
            };
            out.write(c, ns, &m)?;
        }
        rows += 1;
        last_ns = ns;
        Ok(())
    };
    crate::trace::for_each_row(run, &columns, |row| match one_row(row) {
        Ok(()) => ControlFlow::Continue(()),
        Err(e) => {
            failed = Some(e);
            ControlFlow::Break(())
        }
    })?;
    if let Some(e) = failed {
        return Err(e);
    }
    // What came after the trace's last row (a fault timed past the session's end).
    drain(
        &mut out,
        &mut faults,
        &mut pending,
        u64::MAX,
        u64::MAX,
        Some(last_ns),
    )?;
    let topics = out.finish()?;
    let bytes = tmp.as_file().metadata().map_err(io_err)?.len();
    tmp.persist_noclobber(&target).map_err(|e| {
        if e.error.kind() == std::io::ErrorKind::AlreadyExists {
            McapExportError::Out {
                path: path.to_path_buf(),
                why: "it appeared while the export ran; export never overwrites".into(),
            }
        } else {
            io_err(e.error)
        }
    })?;
    Ok(McapExported {
        path: path.to_path_buf(),
        rows,
        trace_every: cfg.trace.every,
        topics,
        bytes,
        seconds: began.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schemas_append_their_dependencies_as_rosbag2_does() {
        let text = schema_text(JOINT_STATE_MSG);
        let parts: Vec<&str> = text.split(&format!("{SEPARATOR}\n")).collect();
        assert_eq!(parts.len(), 3, "{text}");
        assert!(parts[0].starts_with("std_msgs/Header header\n"));
        assert!(parts[1].starts_with("MSG: std_msgs/Header\n"));
        assert!(parts[2].starts_with("MSG: builtin_interfaces/Time\nint32 sec\n"));
        assert_eq!(SEPARATOR.len(), 80);
    }

    #[test]
    fn a_header_is_cdr_aligned_after_the_encapsulation() {
        let m = Event {
            header: Header::at(1_500_000_001),
            kind: "x",
            joint: 2,
            detail: "",
        };
        let mut buf = CDR_LE.to_vec();
        cdr_encoding::to_writer::<_, LittleEndian, _>(&mut buf, &m).expect("encode");
        // sec, nanosec, frame_id "" (length 1 and its NUL), then each string's length at a
        // multiple of 4 from the encapsulation's end, the u8 joint where it falls.
        let want: Vec<u8> = [
            &CDR_LE[..],
            &1i32.to_le_bytes(),
            &500_000_001u32.to_le_bytes(),
            &1u32.to_le_bytes(),
            &[0],
            &[0, 0, 0],
            &2u32.to_le_bytes(),
            b"x\0",
            &[2],
            &[0],
            &1u32.to_le_bytes(),
            &[0],
        ]
        .concat();
        assert_eq!(buf, want);
    }

    #[test]
    fn timing_faults_name_what_each_joint_missed() {
        let mut t = CycleTiming::EMPTY;
        t.set_plant_late();
        t.set_computed(0);
        t.set_computed(1);
        t.set_held(&[false, true, true]);
        let kinds: Vec<(&str, u8)> = timing_faults(t).map(|f| (f.0, f.1)).collect();
        assert_eq!(kinds, [("plant_late", 0), ("late", 2), ("skipped", 3)]);
        assert_eq!(timing_faults(CycleTiming::NOMINAL).count(), 0);
        assert_eq!(t_ns(0.0001), 100_000);
        assert_eq!(t_ns(1.5), 1_500_000_000);
    }
}
