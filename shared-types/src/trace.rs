//! The row of the per-sample trace ([`crate::run_dir::TRACE_FILE`]): one type that the plant
//! writes with the `csv` crate and that readers parse back. Every float is written in Rust's
//! shortest exact form (`Display`: `0`, `0.00001`, never an exponent), so that it reads back
//! to the same bits and two runs compare bit for bit.

use crate::messages::ADAPTIVE_PARAMETERS;
use crate::JOINTS;
use serde::ser::{Error as _, SerializeTuple};
use serde::{Deserialize, Serialize, Serializer};
use std::fmt::Write as _;

/// Most bytes of one trace row: t_s and 19 numbers per joint (58), each at most 25
/// characters in shortest exact form with its comma, is under 1.5 KiB.
pub const MAX_ROW_BYTES: u64 = 2048;

/// Where the whole rows of a plant's trace end, if its last row is cut short: the plant ends
/// every row with a newline, but a write is not atomic against SIGKILL (Linux stops it at a
/// page), so a plant killed while it wrote can leave a row cut anywhere, even inside its
/// last number. `None` for a file that ends in a newline, and for any other CSV (the first
/// line is not the plant's header), which is read as it is.
pub fn whole_rows_end(file: &std::fs::File) -> std::io::Result<Option<u64>> {
    use std::os::unix::fs::FileExt;
    let len = file.metadata()?.len();
    let mut last = [0u8; 1];
    if len == 0 || (file.read_at(&mut last, len - 1)? == 1 && last[0] == b'\n') {
        return Ok(None);
    }
    let header = header().join(",");
    let mut first = vec![0u8; header.len() + 2];
    let n = file.read_at(&mut first, 0)?;
    let first = &first[..n];
    let line = first.split(|b| *b == b'\n').next().unwrap_or(first);
    if line.strip_suffix(b"\r").unwrap_or(line) != header.as_bytes() {
        return Ok(None);
    }
    // The cut row is at most a row long.
    let window = MAX_ROW_BYTES.min(len);
    let mut tail = vec![0u8; window as usize];
    let n = file.read_at(&mut tail, len - window)?;
    Ok(tail[..n]
        .iter()
        .rposition(|b| *b == b'\n')
        .map(|i| len - window + i as u64 + 1))
}

/// Whether `file` holds a whole first line (its header): a plant killed as it began a part of
/// a split trace leaves the part empty or with its header cut short.
pub fn has_header_line(file: &std::fs::File) -> std::io::Result<bool> {
    use std::os::unix::fs::FileExt;
    // A header is far shorter than a row may be.
    let mut first = vec![0u8; MAX_ROW_BYTES as usize];
    let n = file.read_at(&mut first, 0)?;
    Ok(first[..n].contains(&b'\n'))
}

/// Limits `file` to its whole rows ([`whole_rows_end`]), never past the limit it already has;
/// returns whether a cut row was left out.
pub fn limit_to_whole_rows(file: &mut std::io::Take<std::fs::File>) -> std::io::Result<bool> {
    let end = whole_rows_end(file.get_ref())?;
    if let Some(end) = end {
        file.set_limit(end.min(file.limit()));
    }
    Ok(end.is_some())
}

/// One sample k of the trace: t_k, and per joint the state, the command and the estimates.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TraceRecord {
    /// Time t_k (s).
    #[serde(serialize_with = "exact")]
    pub t_s: f64,
    /// Joints 1..=3, in order.
    pub joints: [TraceJoint; JOINTS],
}

/// One joint's columns of a [`TraceRecord`], in file order.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TraceJoint {
    /// Position q (rad).
    #[serde(serialize_with = "exact")]
    pub q_rad: f64,
    /// Velocity qd (rad/s).
    #[serde(serialize_with = "exact")]
    pub qd_rad_s: f64,
    /// Desired position q_d (rad).
    #[serde(serialize_with = "exact")]
    pub q_desired_rad: f64,
    /// Tracking error e = q_d - q (rad).
    #[serde(serialize_with = "exact")]
    pub e_rad: f64,
    /// Armature current Ia (A).
    #[serde(serialize_with = "exact")]
    pub ia_a: f64,
    /// Applied voltage v (V).
    #[serde(serialize_with = "exact")]
    pub v_v: f64,
    /// Lumped uncertainty F as measured from the nominal model (V).
    #[serde(serialize_with = "exact")]
    pub f_v: f64,
    /// The controller's estimate F^ (V).
    #[serde(serialize_with = "exact")]
    pub f_hat_v: f64,
    /// 1 if the command saturated at +/-u_max.
    pub saturated: u8,
    /// 1 if the command missed its deadline and the previous one was held.
    pub held: u8,
    /// The NAFC adaptive parameters p^ (V).
    #[serde(serialize_with = "exact_all")]
    pub adaptive_parameters_v: [f64; ADAPTIVE_PARAMETERS],
}

/// Values in a row: t and 19 per joint.
pub const COLUMNS: usize = 1 + JOINTS * (10 + ADAPTIVE_PARAMETERS);

impl TraceRecord {
    /// The row's values in [`header`]'s order, the flags as 0 or 1 (the binary trace's row).
    pub fn values(&self) -> [f64; COLUMNS] {
        let mut out = [0.0; COLUMNS];
        out[0] = self.t_s;
        for (j, c) in self.joints.iter().enumerate() {
            let at = 1 + j * (COLUMNS - 1) / JOINTS;
            let scalars = [
                c.q_rad,
                c.qd_rad_s,
                c.q_desired_rad,
                c.e_rad,
                c.ia_a,
                c.v_v,
                c.f_v,
                c.f_hat_v,
                f64::from(c.saturated),
                f64::from(c.held),
            ];
            out[at..at + scalars.len()].copy_from_slice(&scalars);
            out[at + scalars.len()..at + scalars.len() + ADAPTIVE_PARAMETERS]
                .copy_from_slice(&c.adaptive_parameters_v);
        }
        out
    }
}

/// The time column's header name.
pub const TIME_COLUMN: &str = "t_s";

/// A joint's column of a [`TraceRecord`]; [`JointColumn::name`] is its header name, the one
/// spelling that the writer and every reader use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointColumn {
    /// [`TraceJoint::q_rad`].
    Q,
    /// [`TraceJoint::qd_rad_s`].
    Qd,
    /// [`TraceJoint::q_desired_rad`].
    QDesired,
    /// [`TraceJoint::e_rad`].
    E,
    /// [`TraceJoint::ia_a`].
    Ia,
    /// [`TraceJoint::v_v`].
    V,
    /// [`TraceJoint::f_v`].
    F,
    /// [`TraceJoint::f_hat_v`].
    FHat,
    /// [`TraceJoint::saturated`].
    Saturated,
    /// [`TraceJoint::held`].
    Held,
    /// [`TraceJoint::adaptive_parameters_v`]`[l - 1]`, l = 1..=[`ADAPTIVE_PARAMETERS`].
    AdaptiveParameter(usize),
}

impl JointColumn {
    /// One joint's columns, in file order.
    pub fn all() -> impl Iterator<Item = JointColumn> {
        use JointColumn::*;
        [Q, Qd, QDesired, E, Ia, V, F, FHat, Saturated, Held]
            .into_iter()
            .chain((1..=ADAPTIVE_PARAMETERS).map(AdaptiveParameter))
    }

    /// The header name of this column of `joint` (1-based): `e2_rad`, `p2_5_v`.
    pub fn name(self, joint: usize) -> String {
        use JointColumn::*;
        match self {
            Q => format!("q{joint}_rad"),
            Qd => format!("qd{joint}_rad_s"),
            QDesired => format!("q{joint}_desired_rad"),
            E => format!("e{joint}_rad"),
            Ia => format!("ia{joint}_a"),
            V => format!("v{joint}_v"),
            F => format!("f{joint}_v"),
            FHat => format!("f_hat{joint}_v"),
            Saturated => format!("saturated{joint}"),
            Held => format!("held{joint}"),
            AdaptiveParameter(l) => format!("p{joint}_{l}_v"),
        }
    }
}

/// The trace's header row, naming every column of a [`TraceRecord`].
pub fn header() -> Vec<String> {
    std::iter::once(TIME_COLUMN.to_string())
        .chain((1..=JOINTS).flat_map(|j| JointColumn::all().map(move |c| c.name(j))))
        .collect()
}

/// The joint (1-based) whose column `name` is, or `None` for the time or an unknown column.
pub fn joint_of(name: &str) -> Option<usize> {
    (1..=JOINTS).find(|&j| JointColumn::all().any(|c| c.name(j) == name))
}

/// A CSV writer of trace rows: the header is [`header`], written once by the caller; rows
/// go in with `serialize`.
pub fn writer<W: std::io::Write>(out: W) -> csv::Writer<W> {
    csv::WriterBuilder::new()
        .has_headers(false)
        .from_writer(out)
}

/// The rows of a trace read from `input`, after its header, by position.
pub fn records<R: std::io::Read>(
    input: R,
) -> impl Iterator<Item = Result<TraceRecord, csv::Error>> {
    csv::Reader::from_reader(input)
        .into_records()
        .map(|r| r.and_then(|r| r.deserialize(None)))
}

/// Characters of the longest `Display` of an f64 (the smallest subnormal, 0.000...5, has 326).
const F64_TEXT_MAX: usize = 400;

/// Text on the stack, so that a row is written without allocating.
struct StackText {
    bytes: [u8; F64_TEXT_MAX],
    len: usize,
}

impl std::fmt::Write for StackText {
    fn write_str(&mut self, s: &str) -> std::fmt::Result {
        let end = self.len + s.len();
        let slot = self.bytes.get_mut(self.len..end).ok_or(std::fmt::Error)?;
        slot.copy_from_slice(s.as_bytes());
        self.len = end;
        Ok(())
    }
}

/// Serializes `v` as its `Display` text (the csv crate would write ryu's `1e-5` and `0.0`).
fn exact<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
    let mut text = StackText {
        bytes: [0; F64_TEXT_MAX],
        len: 0,
    };
    write!(text, "{v}").map_err(|_| S::Error::custom("an f64 longer than its buffer"))?;
    // Display writes ASCII only.
    let text = std::str::from_utf8(&text.bytes[..text.len]).map_err(S::Error::custom)?;
    s.serialize_str(text)
}

/// [`exact`] for each element.
fn exact_all<S: Serializer, const N: usize>(v: &[f64; N], s: S) -> Result<S::Ok, S::Error> {
    struct Exact(f64);
    impl Serialize for Exact {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            exact(&self.0, s)
        }
    }
    let mut t = s.serialize_tuple(N)?;
    for x in v {
        t.serialize_element(&Exact(*x))?;
    }
    t.end()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(rows: &[TraceRecord]) -> String {
        let mut w = writer(Vec::new());
        w.write_record(header()).expect("header");
        for r in rows {
            w.serialize(r).expect("row");
        }
        String::from_utf8(w.into_inner().expect("flush")).expect("utf-8")
    }

    #[test]
    fn rows_are_written_in_shortest_exact_form_and_read_back_to_the_bit() {
        let mut r = TraceRecord {
            t_s: 0.001,
            ..Default::default()
        };
        r.joints[0].q_rad = 1e-5;
        r.joints[0].saturated = 1;
        r.joints[1].e_rad = -f64::MIN_POSITIVE / 8.0;
        r.joints[2].f_hat_v = f64::MAX;
        r.joints[2].adaptive_parameters_v[8] = 0.1 + 0.2;
        let text = write(&[r, TraceRecord::default()]);
        let mut lines = text.lines();
        assert_eq!(lines.next(), Some(header().join(",").as_str()));
        let first = lines.next().expect("row");
        assert!(
            first.starts_with("0.001,0.00001,0,0,0,0,0,0,0,1,0,"),
            "{first}"
        );
        assert!(first.ends_with(",0.30000000000000004"), "{first}");
        assert_eq!(first.split(',').count(), header().len());
        let back: Vec<TraceRecord> = records(text.as_bytes())
            .collect::<Result<_, _>>()
            .expect("read");
        assert_eq!(back.len(), 2);
        assert_eq!(
            back[0].joints[1].e_rad.to_bits(),
            r.joints[1].e_rad.to_bits()
        );
        assert_eq!(back[0], r);
    }

    #[test]
    fn a_rows_values_are_in_header_order() {
        let mut r = TraceRecord {
            t_s: 0.5,
            ..Default::default()
        };
        r.joints[1].held = 1;
        r.joints[2].adaptive_parameters_v[8] = -3.0;
        r.joints[0].qd_rad_s = 2.0;
        let v = r.values();
        let h = header();
        let at = |name: &str| v[h.iter().position(|n| n == name).expect(name)];
        assert_eq!(
            (at("t_s"), at("held2"), at("p3_9_v"), at("qd1_rad_s")),
            (0.5, 1.0, -3.0, 2.0)
        );
        // Through the CSV and back, every value is the one the binary trace keeps.
        let text = write(&[r]);
        let row = text.lines().nth(1).expect("row");
        let parsed: Vec<f64> = row.split(',').map(|x| x.parse().expect("number")).collect();
        assert_eq!(parsed, v);
    }

    #[test]
    fn the_header_names_each_field_once_and_its_joint() {
        let h = header();
        assert_eq!(h.len(), 1 + JOINTS * (10 + ADAPTIVE_PARAMETERS));
        assert_eq!(
            &h[..5],
            ["t_s", "q1_rad", "qd1_rad_s", "q1_desired_rad", "e1_rad"]
        );
        assert_eq!(h.last().map(String::as_str), Some("p3_9_v"));
        for (i, name) in h.iter().enumerate() {
            assert!(!h[..i].contains(name), "{name} twice");
        }
        assert_eq!(joint_of("held2"), Some(2));
        assert_eq!(joint_of("p3_1_v"), Some(3));
        assert_eq!((joint_of(TIME_COLUMN), joint_of("e4_rad")), (None, None));
    }
}
