//! The network link's contract: the Zenoh key expressions of a session's streams and the
//! byte layout of their frames, for the supervisor that puts them on the network and any
//! reader or writer on another host.
//!
//! A frame is a fixed header (magic, version, kind, the cycle, the plant's CLOCK_MONOTONIC
//! publish time and its CLOCK_REALTIME equivalent) followed by the message's fields, all
//! little-endian, in the order of the `repr(C)` struct. Bytes from the network are never
//! trusted: [`decode_state`] and [`decode_command`] check the length, the magic, the version
//! and the kind, and return `None` for anything else.

use crate::messages::{
    JointCommand, JointResume, PlantSample, ReferencePoint, ADAPTIVE_PARAMETERS,
};
use crate::JOINTS;

/// First segment of every key of the stack on Zenoh.
pub const KEY_ROOT: &str = "nafc_stack";

/// `b"NAFC"` as a little-endian u32: what every frame starts with.
pub const FRAME_MAGIC: u32 = u32::from_le_bytes(*b"NAFC");
/// The frame layout's version; a reader refuses any other.
pub const FRAME_VERSION: u16 = 2;
/// Bytes of the frame header.
pub const HEADER_BYTES: usize = 4 + 2 + 2 + 8 + 8 + 8;
/// Bytes of a state frame.
pub const STATE_FRAME_BYTES: usize = HEADER_BYTES + 8 + 8 + 5 * 8 * JOINTS + 8 + 4 + 4 + 8 + 8;
/// Bytes of a command frame.
pub const COMMAND_FRAME_BYTES: usize =
    HEADER_BYTES + 8 + 4 + 4 + 8 + 8 + 8 + 4 + 4 + 8 * ADAPTIVE_PARAMETERS;
/// Bytes of a resume frame.
pub const RESUME_FRAME_BYTES: usize = HEADER_BYTES + 8 + 4 + 4 + 8 + 8 + 8 * ADAPTIVE_PARAMETERS;
/// Bytes of a reference frame.
pub const REFERENCE_FRAME_BYTES: usize = HEADER_BYTES + 8 + 2 * 8 * JOINTS + 4 + 4;

/// What a frame holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u16)]
pub enum FrameKind {
    /// A [`PlantSample`].
    State = 1,
    /// A [`JointCommand`].
    Command = 2,
    /// A [`JointResume`].
    Resume = 3,
    /// A [`ReferencePoint`] (the network to host A).
    Reference = 4,
}

/// The key expressions of one session's streams.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LinkKeys {
    session: String,
}

impl LinkKeys {
    /// The keys of `session`.
    pub fn new(session: &str) -> Self {
        Self {
            session: session.to_string(),
        }
    }

    /// Every sample the plant publishes (host A to the network).
    pub fn state(&self) -> String {
        format!("{KEY_ROOT}/{}/state", self.session)
    }

    /// Every command the plant's command service carries, local and remote (host A to the
    /// network).
    pub fn command(&self) -> String {
        format!("{KEY_ROOT}/{}/command", self.session)
    }

    /// Commands and handshakes of remote joints' controllers (the network to host A).
    pub fn remote_command(&self) -> String {
        format!("{KEY_ROOT}/{}/remote_command", self.session)
    }

    /// The plant's answers to restarted controllers (host A to the network).
    pub fn resume(&self) -> String {
        format!("{KEY_ROOT}/{}/resume", self.session)
    }

    /// Points of an external reference (the network to host A, with
    /// `trajectory.reference = "service"`), which the link publishes on the reference service.
    pub fn reference(&self) -> String {
        format!("{KEY_ROOT}/{}/reference", self.session)
    }

    /// A queryable answering with the session's file (TOML), for a remote joint's controller.
    pub fn session_file(&self) -> String {
        format!("{KEY_ROOT}/{}/session", self.session)
    }

    /// The liveliness token host A holds while the session runs.
    pub fn alive(&self) -> String {
        format!("{KEY_ROOT}/{}/alive", self.session)
    }
}

/// The header every frame carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameHeader {
    /// The cycle the message belongs to.
    pub cycle: u64,
    /// The plant's CLOCK_MONOTONIC time of the sample (ns); for a command, of the sample it
    /// answers as far as the sender knows (0 if unknown).
    pub plant_ns: u64,
    /// `plant_ns` on the sending host's CLOCK_REALTIME (ns), so a reader on another host can
    /// measure the latency against its own wall clock (to the hosts' clock agreement).
    pub plant_wall_ns: u64,
}

/// Writes little-endian fields into a fixed buffer.
struct Writer<const N: usize> {
    buf: [u8; N],
    at: usize,
}

impl<const N: usize> Writer<N> {
    fn new(kind: FrameKind, header: &FrameHeader) -> Self {
        let mut w = Self { buf: [0; N], at: 0 };
        w.put(&FRAME_MAGIC.to_le_bytes());
        w.put(&FRAME_VERSION.to_le_bytes());
        w.put(&(kind as u16).to_le_bytes());
        w.put(&header.cycle.to_le_bytes());
        w.put(&header.plant_ns.to_le_bytes());
        w.put(&header.plant_wall_ns.to_le_bytes());
        w
    }

    fn put(&mut self, bytes: &[u8]) {
        self.buf[self.at..self.at + bytes.len()].copy_from_slice(bytes);
        self.at += bytes.len();
    }

    fn u32(&mut self, v: u32) {
        self.put(&v.to_le_bytes());
    }

    fn u64(&mut self, v: u64) {
        self.put(&v.to_le_bytes());
    }

    fn f64s(&mut self, v: &[f64]) {
        for x in v {
            self.put(&x.to_le_bytes());
        }
    }

    fn finish(self) -> [u8; N] {
        debug_assert_eq!(self.at, N, "a frame's fields fill it exactly");
        self.buf
    }
}

/// Reads little-endian fields from a frame whose length and header were checked.
struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    /// Checks the length, magic, version and kind; returns the header and a reader of the
    /// fields.
    fn open(bytes: &'a [u8], kind: FrameKind, len: usize) -> Option<(FrameHeader, Self)> {
        if bytes.len() != len {
            return None;
        }
        let mut r = Self { bytes, at: 0 };
        if r.u32() != FRAME_MAGIC || r.u16() != FRAME_VERSION || r.u16() != kind as u16 {
            return None;
        }
        let header = FrameHeader {
            cycle: r.u64(),
            plant_ns: r.u64(),
            plant_wall_ns: r.u64(),
        };
        Some((header, r))
    }

    fn take<const K: usize>(&mut self) -> [u8; K] {
        let mut out = [0; K];
        out.copy_from_slice(&self.bytes[self.at..self.at + K]);
        self.at += K;
        out
    }

    fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.take())
    }

    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }

    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }

    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.take())
    }

    fn f64s<const K: usize>(&mut self) -> [f64; K] {
        std::array::from_fn(|_| self.f64())
    }
}

/// The frame of a sample.
pub fn encode_state(s: &PlantSample, plant_wall_ns: u64) -> [u8; STATE_FRAME_BYTES] {
    let header = FrameHeader {
        cycle: s.cycle,
        plant_ns: s.published_ns,
        plant_wall_ns,
    };
    let mut w = Writer::<STATE_FRAME_BYTES>::new(FrameKind::State, &header);
    w.u64(s.cycle);
    w.f64s(&[s.t_s]);
    w.f64s(&s.q_rad);
    w.f64s(&s.qd_rad_s);
    w.f64s(&s.ia_a);
    w.u64(s.published_ns);
    w.u32(s.flags);
    w.u32(s.joints);
    w.u64(s.deadline_misses);
    w.u64(s.round_trip_ns);
    w.f64s(&s.q_desired_rad);
    w.f64s(&s.qd_desired_rad_s);
    w.finish()
}

/// A sample from a frame, with the frame's header; `None` unless it is a well-formed state
/// frame of this version whose header agrees with its sample.
pub fn decode_state(bytes: &[u8]) -> Option<(FrameHeader, PlantSample)> {
    let (header, mut r) = Reader::open(bytes, FrameKind::State, STATE_FRAME_BYTES)?;
    let s = PlantSample {
        cycle: r.u64(),
        t_s: r.f64(),
        q_rad: r.f64s(),
        qd_rad_s: r.f64s(),
        ia_a: r.f64s(),
        published_ns: r.u64(),
        flags: r.u32(),
        joints: r.u32(),
        deadline_misses: r.u64(),
        round_trip_ns: r.u64(),
        q_desired_rad: r.f64s(),
        qd_desired_rad_s: r.f64s(),
    };
    (header.cycle == s.cycle && header.plant_ns == s.published_ns).then_some((header, s))
}

/// The frame of a command; `header` says which sample it answers, as far as the sender knows.
pub fn encode_command(c: &JointCommand, header: &FrameHeader) -> [u8; COMMAND_FRAME_BYTES] {
    let mut w = Writer::<COMMAND_FRAME_BYTES>::new(FrameKind::Command, header);
    w.u64(c.cycle);
    w.u32(c.joint);
    w.u32(c.kind);
    w.f64s(&[c.voltage_v, c.f_hat_v]);
    w.u64(c.compute_ns);
    w.u32(c.saturated);
    w.u32(c.pid);
    w.f64s(&c.adaptive_parameters);
    w.finish()
}

/// A command from a frame, with the frame's header; `None` unless it is a well-formed command
/// frame of this version. Its values are as sent: the receiver judges them.
pub fn decode_command(bytes: &[u8]) -> Option<(FrameHeader, JointCommand)> {
    let (header, mut r) = Reader::open(bytes, FrameKind::Command, COMMAND_FRAME_BYTES)?;
    let c = JointCommand {
        cycle: r.u64(),
        joint: r.u32(),
        kind: r.u32(),
        voltage_v: r.f64(),
        f_hat_v: r.f64(),
        compute_ns: r.u64(),
        saturated: r.u32(),
        pid: r.u32(),
        adaptive_parameters: r.f64s(),
    };
    Some((header, c))
}

/// The frame of a reference point; `header.cycle` is its `from_cycle`.
pub fn encode_reference(p: &ReferencePoint, header: &FrameHeader) -> [u8; REFERENCE_FRAME_BYTES] {
    let mut w = Writer::<REFERENCE_FRAME_BYTES>::new(FrameKind::Reference, header);
    w.u64(p.from_cycle);
    w.f64s(&p.q_desired_rad);
    w.f64s(&p.qd_desired_rad_s);
    w.u32(p.joints);
    w.u32(p.reserved);
    w.finish()
}

/// A reference point from a frame; `None` unless it is a well-formed reference frame whose
/// header agrees with it. Its values are as sent: the plant judges them.
pub fn decode_reference(bytes: &[u8]) -> Option<ReferencePoint> {
    let (header, mut r) = Reader::open(bytes, FrameKind::Reference, REFERENCE_FRAME_BYTES)?;
    let p = ReferencePoint {
        from_cycle: r.u64(),
        q_desired_rad: r.f64s(),
        qd_desired_rad_s: r.f64s(),
        joints: r.u32(),
        reserved: r.u32(),
    };
    (header.cycle == p.from_cycle).then_some(p)
}

/// The frame of a resume message.
pub fn encode_resume(m: &JointResume, header: &FrameHeader) -> [u8; RESUME_FRAME_BYTES] {
    let mut w = Writer::<RESUME_FRAME_BYTES>::new(FrameKind::Resume, header);
    w.u64(m.cycle);
    w.u32(m.joint);
    w.u32(m.valid);
    w.f64s(&[m.voltage_v, m.f_hat_v]);
    w.f64s(&m.adaptive_parameters);
    w.finish()
}

/// A resume message from a frame; `None` unless it is a well-formed resume frame.
pub fn decode_resume(bytes: &[u8]) -> Option<(FrameHeader, JointResume)> {
    let (header, mut r) = Reader::open(bytes, FrameKind::Resume, RESUME_FRAME_BYTES)?;
    let m = JointResume {
        cycle: r.u64(),
        joint: r.u32(),
        valid: r.u32(),
        voltage_v: r.f64(),
        f_hat_v: r.f64(),
        adaptive_parameters: r.f64s(),
    };
    Some((header, m))
}

/// Bytes a sealed frame carries after the frame: the sender's counter (u64) and the tag
/// (HMAC-SHA256).
pub const SEAL_BYTES: usize = 8 + 32;
/// Fewest bytes a link secret may hold: the key of HMAC-SHA256 is as strong as its 32 bytes.
pub const MIN_SECRET_BYTES: usize = 32;
/// A link secret file: a key, a few hundred bytes at most; 4 KiB bounds a mistake.
pub const SECRET_FILE: crate::input::FileCap = crate::input::FileCap {
    what: "link secret (link.secret_file)",
    max_bytes: 4096,
};
/// What the tag covers before the session id and the frame: the purpose and the layout.
const TAG_DOMAIN: &[u8] = b"nafc_stack link frame v1\0";
/// The same for the session file host A answers with: a tag of one purpose never passes
/// for the other's.
const DOCUMENT_DOMAIN: &[u8] = b"nafc_stack session file v1\0";
/// The last line of a sealed session file: a TOML comment, so a reader without the secret
/// (a read-only watch) parses the file as it is; the tag follows in hex.
const DOCUMENT_SEAL_LINE: &str = "# nafc_stack link seal ";

/// Why a link secret file is refused.
#[derive(Debug, thiserror::Error)]
pub enum SecretError {
    /// It cannot be read (missing, not a regular file, too large).
    #[error(transparent)]
    Read(#[from] crate::input::ReadError),
    /// It is not a secret: others may read it, or it is too short.
    #[error("refusing link secret (link.secret_file) {path}: {why}")]
    Unsafe {
        /// The file, elided.
        path: String,
        /// What is wrong.
        why: String,
    },
}

/// The secret both hosts of a session read from a file the user made (0600, theirs): the
/// key of the MAC every frame on the link carries, so that a peer without it can neither
/// drive a joint nor feed a remote controller a state.
#[derive(Clone)]
pub struct LinkSecret {
    key: std::sync::Arc<[u8]>,
}

impl std::fmt::Debug for LinkSecret {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("LinkSecret(..)")
    }
}

impl LinkSecret {
    /// The secret in `path`: its bytes without trailing white space, at least
    /// [`MIN_SECRET_BYTES`], from a regular file of this user's that nobody else may read.
    pub fn from_file(path: &std::path::Path) -> Result<Self, SecretError> {
        use std::os::unix::fs::MetadataExt;
        let shown = crate::input::elide(&path.display().to_string());
        let unsafe_because = |why: String| SecretError::Unsafe {
            path: shown.clone(),
            why,
        };
        let bytes = crate::input::read_bytes(path, SECRET_FILE)?;
        let meta = std::fs::metadata(path).map_err(|source| crate::input::ReadError::Io {
            what: SECRET_FILE.what,
            path: shown.clone(),
            source,
        })?;
        let mode = meta.mode() & 0o777;
        if mode & 0o077 != 0 {
            return Err(unsafe_because(format!(
                "other users may read or change it (mode {mode:03o}); make it 600 (chmod 600)"
            )));
        }
        // SAFETY: geteuid has no preconditions.
        let me = unsafe { libc::geteuid() };
        if meta.uid() != me {
            return Err(unsafe_because(format!(
                "it belongs to uid {}, not to this user (uid {me})",
                meta.uid()
            )));
        }
        let end = bytes
            .iter()
            .rposition(|b| !b.is_ascii_whitespace())
            .map_or(0, |i| i + 1);
        if end < MIN_SECRET_BYTES {
            return Err(unsafe_because(format!(
                "it holds {end} bytes, fewer than the {MIN_SECRET_BYTES} a key needs (e.g. `head -c 32 /dev/urandom | base64 > FILE`)"
            )));
        }
        Ok(Self {
            key: bytes[..end].into(),
        })
    }

    fn mac(&self, session: &[u8], frame: &[u8], counter: u64) -> hmac::Hmac<sha2::Sha256> {
        self.mac_of(TAG_DOMAIN, session, frame, counter)
    }

    fn mac_of(
        &self,
        domain: &[u8],
        session: &[u8],
        frame: &[u8],
        counter: u64,
    ) -> hmac::Hmac<sha2::Sha256> {
        use hmac::Mac;
        // HMAC takes a key of any length; new_from_slice cannot fail for it.
        let mut mac = <hmac::Hmac<sha2::Sha256> as Mac>::new_from_slice(&self.key)
            .unwrap_or_else(|_| unreachable!("HMAC accepts every key length"));
        mac.update(domain);
        mac.update(&(session.len() as u64).to_le_bytes());
        mac.update(session);
        mac.update(frame);
        mac.update(&counter.to_le_bytes());
        mac
    }
}

/// Seals one sender's frames: each gets the next counter (from the sender's start on
/// CLOCK_REALTIME, so a restarted sender goes on above its predecessor) and the tag over the
/// session id, the frame and the counter. Without a secret (`link.insecure`), frames go as
/// they are.
#[derive(Debug)]
pub struct Sealer {
    secret: Option<LinkSecret>,
    session: Vec<u8>,
    counter: u64,
}

impl Sealer {
    /// The sealer of `session`'s frames with `secret`.
    pub fn new(secret: Option<LinkSecret>, session: &str) -> Self {
        Self {
            secret,
            session: session.as_bytes().to_vec(),
            counter: crate::os::realtime_ns(),
        }
    }

    /// `frame`, sealed.
    pub fn seal(&mut self, frame: &[u8]) -> Vec<u8> {
        use hmac::Mac;
        let Some(secret) = &self.secret else {
            return frame.to_vec();
        };
        self.counter += 1;
        let tag = secret.mac(&self.session, frame, self.counter).finalize();
        let mut out = Vec::with_capacity(frame.len() + SEAL_BYTES);
        out.extend_from_slice(frame);
        out.extend_from_slice(&self.counter.to_le_bytes());
        out.extend_from_slice(&tag.into_bytes());
        out
    }
}

/// Host A's session file, sealed with `secret` for `session` (as it is without one): a
/// joining host configures its controller from it, so a stranger's answer to the query must
/// not pass for it. The tag is a last comment line, over the session id and the text before.
pub fn seal_session_file(secret: Option<&LinkSecret>, session: &str, text: &str) -> String {
    use hmac::Mac;
    let Some(secret) = secret else {
        return text.to_string();
    };
    let mut body = text.to_string();
    if !body.ends_with('\n') {
        body.push('\n');
    }
    let tag = secret.mac_of(DOCUMENT_DOMAIN, session.as_bytes(), body.as_bytes(), 0);
    let hex: String = tag
        .finalize()
        .into_bytes()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    format!("{body}{DOCUMENT_SEAL_LINE}{hex}\n")
}

/// The session file in a reply sealed by [`seal_session_file`], if its tag is good; without
/// a secret, the reply as it is (its seal line is a comment).
pub fn open_session_file<'a>(
    secret: Option<&LinkSecret>,
    session: &str,
    reply: &'a str,
) -> Option<&'a str> {
    use hmac::Mac;
    let Some(secret) = secret else {
        return Some(reply);
    };
    let at = reply.strip_suffix('\n')?.rfind('\n')? + 1;
    let (body, seal) = reply.split_at(at);
    let hex = seal.strip_prefix(DOCUMENT_SEAL_LINE)?.trim_end();
    if hex.len() != 64 || !hex.is_ascii() {
        return None;
    }
    let tag = (0..32)
        .map(|i| u8::from_str_radix(&hex[2 * i..2 * i + 2], 16).ok())
        .collect::<Option<Vec<u8>>>()?;
    secret
        .mac_of(DOCUMENT_DOMAIN, session.as_bytes(), body.as_bytes(), 0)
        .verify_slice(&tag)
        .ok()?;
    Some(body)
}

/// Why a frame was refused before it was decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refused {
    /// No valid tag of this session's secret (or no seal at all).
    Forged,
    /// A valid tag on a counter not above the last accepted on its lane: a replay.
    Replayed,
}

/// Checks one receiver's frames: the tag, and (per lane, a joint say) a counter above the
/// last accepted, so that a recorded frame sent again is refused. Without a secret, frames
/// are taken as they are, and a sealed one has its seal cut off unchecked (a read-only view).
#[derive(Debug)]
pub struct Opener {
    secret: Option<LinkSecret>,
    session: Vec<u8>,
    last: [u64; JOINTS],
}

impl Opener {
    /// The opener of `session`'s frames with `secret`.
    pub fn new(secret: Option<LinkSecret>, session: &str) -> Self {
        Self {
            secret,
            session: session.as_bytes().to_vec(),
            last: [0; JOINTS],
        }
    }

    /// The frame inside `bytes`, if its tag is good and its counter is above the last one
    /// accepted on lane `lane(frame)` (taken modulo the lanes); the counter is then the lane's.
    pub fn open<'a>(
        &mut self,
        bytes: &'a [u8],
        lane: impl FnOnce(&[u8]) -> usize,
    ) -> Result<&'a [u8], Refused> {
        let (frame, counter) = self.authentic(bytes).ok_or(Refused::Forged)?;
        if self.secret.is_none() {
            return Ok(frame);
        }
        let last = &mut self.last[lane(frame) % JOINTS];
        if counter <= *last {
            return Err(Refused::Replayed);
        }
        *last = counter;
        Ok(frame)
    }
}

impl Opener {
    /// The frame inside `bytes` if its tag is good, whatever its counter: for frames whose
    /// own contents order them (a state's cycle), and for a read-only view.
    pub fn verify<'a>(&self, bytes: &'a [u8]) -> Option<&'a [u8]> {
        self.authentic(bytes).map(|(frame, _)| frame)
    }

    /// The frame inside `bytes` and its sender's counter if its tag is good (the counter is
    /// 0 without a secret): for a receiver that orders frames per sender itself.
    pub fn authentic<'a>(&self, bytes: &'a [u8]) -> Option<(&'a [u8], u64)> {
        use hmac::Mac;
        let sealed_len = frame_len(bytes).map(|n| n + SEAL_BYTES);
        let Some(secret) = &self.secret else {
            return Some(match sealed_len {
                Some(n) if bytes.len() == n => (&bytes[..n - SEAL_BYTES], 0),
                _ => (bytes, 0),
            });
        };
        if sealed_len != Some(bytes.len()) {
            return None;
        }
        let (frame, seal) = bytes.split_at(bytes.len() - SEAL_BYTES);
        let (counter, tag) = seal.split_at(8);
        let counter = u64::from_le_bytes(counter.try_into().ok()?);
        secret
            .mac(&self.session, frame, counter)
            .verify_slice(tag)
            .ok()?;
        Some((frame, counter))
    }

    /// Whether frames are checked against a secret (else every frame passes unordered).
    pub fn authenticates(&self) -> bool {
        self.secret.is_some()
    }
}

/// The length of the frame that `bytes` starts with, from its header's kind.
fn frame_len(bytes: &[u8]) -> Option<usize> {
    let kind = u16::from_le_bytes(bytes.get(6..8)?.try_into().ok()?);
    match kind {
        k if k == FrameKind::State as u16 => Some(STATE_FRAME_BYTES),
        k if k == FrameKind::Command as u16 => Some(COMMAND_FRAME_BYTES),
        k if k == FrameKind::Resume as u16 => Some(RESUME_FRAME_BYTES),
        k if k == FrameKind::Reference as u16 => Some(REFERENCE_FRAME_BYTES),
        _ => None,
    }
}

/// The joint a command or resume frame is for (its lane in an [`Opener`]).
pub fn frame_joint(frame: &[u8]) -> usize {
    frame
        .get(HEADER_BYTES + 8..HEADER_BYTES + 12)
        .and_then(|b| b.try_into().ok())
        .map_or(0, |b| u32::from_le_bytes(b) as usize)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> PlantSample {
        PlantSample {
            cycle: 42,
            t_s: 0.042,
            q_rad: [0.1, -0.2, 0.3],
            qd_rad_s: [1.0, 2.0, -3.0],
            ia_a: [0.5, f64::MIN_POSITIVE, -7.25],
            published_ns: 123_456_789,
            flags: 5,
            joints: 3,
            deadline_misses: 7,
            round_trip_ns: 23_000,
            q_desired_rad: [0.25, 1.5, -1e-300],
            qd_desired_rad_s: [0.0, -0.5, 3.0],
        }
    }

    #[test]
    fn frames_round_trip_bit_for_bit() {
        let s = sample();
        let (h, back) = decode_state(&encode_state(&s, 99)).expect("state frame");
        assert_eq!(back, s);
        assert_eq!(
            (h.cycle, h.plant_ns, h.plant_wall_ns),
            (42, 123_456_789, 99)
        );
        let c = JointCommand {
            cycle: 42,
            joint: 1,
            kind: 0,
            voltage_v: -3.5,
            f_hat_v: 0.25,
            compute_ns: 300,
            saturated: 1,
            pid: 77,
            adaptive_parameters: std::array::from_fn(|i| i as f64 * 0.5),
        };
        let header = FrameHeader {
            cycle: 42,
            plant_ns: 1,
            plant_wall_ns: 2,
        };
        assert_eq!(
            decode_command(&encode_command(&c, &header)),
            Some((header, c))
        );
        let m = JointResume {
            cycle: 40,
            joint: 2,
            valid: 1,
            voltage_v: 1.0,
            f_hat_v: -1.0,
            adaptive_parameters: [3.0; ADAPTIVE_PARAMETERS],
        };
        assert_eq!(
            decode_resume(&encode_resume(&m, &header)),
            Some((header, m))
        );
        let p = ReferencePoint {
            from_cycle: 42,
            q_desired_rad: [0.5, f64::NAN, -1e-300],
            qd_desired_rad_s: [1.0, 2.0, 3.0],
            joints: 4,
            reserved: 0,
        };
        let back = decode_reference(&encode_reference(&p, &header)).expect("reference frame");
        // Values as sent, a NaN too: the plant judges them.
        assert_eq!((back.from_cycle, back.joints), (42, 4));
        assert!(back.q_desired_rad[1].is_nan());
        assert_eq!(back.qd_desired_rad_s, p.qd_desired_rad_s);
        let other = FrameHeader {
            cycle: 41,
            ..header
        };
        assert!(decode_reference(&encode_reference(&p, &other)).is_none());
        assert!(decode_reference(&encode_resume(&m, &header)).is_none());
    }

    #[test]
    fn malformed_frames_are_refused() {
        let frame = encode_state(&sample(), 0);
        // Short, long, empty.
        assert!(decode_state(&frame[..frame.len() - 1]).is_none());
        assert!(decode_state(&[frame.as_slice(), &[0]].concat()).is_none());
        assert!(decode_state(&[]).is_none());
        // Another magic, version or kind.
        for at in [0, 4, 6] {
            let mut bad = frame;
            bad[at] ^= 0xff;
            assert!(decode_state(&bad).is_none(), "byte {at} changed");
        }
        // A header that disagrees with its sample.
        let mut bad = frame;
        bad[8] ^= 1;
        assert!(decode_state(&bad).is_none());
        // A state frame is not a command frame.
        assert!(decode_command(&frame).is_none());
    }

    fn secret(text: &str) -> LinkSecret {
        let f = tempfile::NamedTempFile::new().expect("temp file");
        std::fs::write(f.path(), text).expect("write");
        LinkSecret::from_file(f.path()).expect("a 0600 secret of 32 bytes or more")
    }

    #[test]
    fn a_sealed_frame_opens_once_and_only_with_its_secret_and_session() {
        let key = secret("0123456789abcdef0123456789abcdef\n");
        let frame = encode_command(&JointCommand::ready(1, 42), &FrameHeader::default());
        let mut sealer = Sealer::new(Some(key.clone()), "s1");
        let sealed = sealer.seal(&frame);
        assert_eq!(sealed.len(), COMMAND_FRAME_BYTES + SEAL_BYTES);

        let mut a = Opener::new(Some(key.clone()), "s1");
        assert_eq!(a.open(&sealed, frame_joint), Ok(&frame[..]));
        assert_eq!(a.open(&sealed, frame_joint), Err(Refused::Replayed));
        let next = sealer.seal(&frame);
        assert_eq!(a.open(&next, frame_joint), Ok(&frame[..]));

        // Another session, another secret, a flipped bit, a bare frame: all forged.
        let mut other_session = Opener::new(Some(key.clone()), "s2");
        assert_eq!(
            other_session.open(&sealed, frame_joint),
            Err(Refused::Forged)
        );
        let mut other_key = Opener::new(Some(secret("fedcba9876543210fedcba9876543210")), "s1");
        assert_eq!(other_key.open(&sealed, frame_joint), Err(Refused::Forged));
        for at in [0, 30, COMMAND_FRAME_BYTES + 3, sealed.len() - 1] {
            let mut tampered = sealer.seal(&frame);
            tampered[at] ^= 1;
            assert_eq!(
                a.open(&tampered, frame_joint),
                Err(Refused::Forged),
                "byte {at}"
            );
        }
        assert_eq!(a.open(&frame, frame_joint), Err(Refused::Forged));

        // Without a secret the seal is cut off unchecked, for a read-only view.
        let view = Opener::new(None, "s1");
        assert_eq!(view.verify(&sealed), Some(&frame[..]));
        assert_eq!(view.verify(&frame), Some(&frame[..]));
    }

    #[test]
    fn a_sealed_session_file_opens_only_with_its_secret_and_session() {
        let key = secret("0123456789abcdef0123456789abcdef\n");
        let text = "rate_hz = 1000\n";
        let sealed = seal_session_file(Some(&key), "s1", text);
        assert_eq!(open_session_file(Some(&key), "s1", &sealed), Some(text));
        assert_eq!(open_session_file(Some(&key), "s2", &sealed), None);
        let other = secret("fedcba9876543210fedcba9876543210");
        assert_eq!(open_session_file(Some(&other), "s1", &sealed), None);
        let edited = sealed.replace("1000", "9000");
        assert_eq!(open_session_file(Some(&key), "s1", &edited), None);
        assert_eq!(open_session_file(Some(&key), "s1", text), None);
        assert_eq!(open_session_file(Some(&key), "s1", ""), None);
        // A read-only view without the secret reads it as TOML, the seal a comment.
        let view = open_session_file(None, "s1", &sealed).expect("as it is");
        let parsed: toml::Table = toml::from_str(view).expect("TOML");
        assert_eq!(parsed["rate_hz"].as_integer(), Some(1000));
    }

    #[test]
    fn a_secret_others_may_read_or_a_short_one_is_refused() {
        use std::os::unix::fs::PermissionsExt;
        let f = tempfile::NamedTempFile::new().expect("temp file");
        std::fs::write(f.path(), "short\n").expect("write");
        let e = LinkSecret::from_file(f.path()).expect_err("5 bytes");
        assert!(e.to_string().contains("holds 5 bytes"), "{e}");
        std::fs::write(f.path(), "0123456789abcdef0123456789abcdef").expect("write");
        std::fs::set_permissions(f.path(), std::fs::Permissions::from_mode(0o640)).expect("chmod");
        let e = LinkSecret::from_file(f.path()).expect_err("mode 640");
        assert!(e.to_string().contains("mode 640"), "{e}");
    }
}
