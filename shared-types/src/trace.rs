//! The row of the per-sample trace ([`crate::run_dir::TRACE_FILE`]): one type that the plant
//! writes with the `csv` crate and that readers parse back. Every float is written in Rust's
//! shortest exact form (`Display`: `0`, `0.00001`, never an exponent), so that it reads back
//! to the same bits and two runs compare bit for bit.

use crate::messages::ADAPTIVE_PARAMETERS;
use crate::JOINTS;
use serde::ser::{Error as _, SerializeTuple};
use serde::{Deserialize, Serialize, Serializer};
use std::fmt::Write as _;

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

/// The trace's header row, naming every column of a [`TraceRecord`].
pub fn header() -> Vec<String> {
    let mut h = vec!["t_s".to_string()];
    for j in 1..=JOINTS {
        h.extend(
            [
                format!("q{j}_rad"),
                format!("qd{j}_rad_s"),
                format!("q{j}_desired_rad"),
                format!("e{j}_rad"),
                format!("ia{j}_a"),
                format!("v{j}_v"),
                format!("f{j}_v"),
                format!("f_hat{j}_v"),
                format!("saturated{j}"),
                format!("held{j}"),
            ]
            .into_iter()
            .chain((1..=ADAPTIVE_PARAMETERS).map(|l| format!("p{j}_{l}_v"))),
        );
    }
    h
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
}
