//! An external reference as data (`references.csv`): the points another process published on
//! a session's reference service, each with the cycle it applied from, as the plant applied
//! them. A replay feeds them back (`trajectory.reference = "file"`), so a run driven from
//! outside replays bit for bit; a user may write one by hand too.

use crate::input::{open_regular, FileCap, ReadError};
use crate::messages::ReferencePoint;
use crate::JOINTS;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The most points a reference file may hold: a point per cycle of an hour at 10 kHz (the
/// plant holds a file's points, 64 bytes each: 2.3 GB at the most).
pub const MAX_REFERENCE_POINTS: usize = 36_000_000;

/// A reference file: [`MAX_REFERENCE_POINTS`] rows of at most 256 bytes (seven numbers in
/// shortest exact form are under 200), so a wrong path cannot cost more.
pub const REFERENCE_FILE_CAP: FileCap = FileCap {
    what: "reference file",
    max_bytes: MAX_REFERENCE_POINTS as u64 * 256,
};

/// One row of `references.csv`: the cycle a point applies from and its desired state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct ReferenceRecord {
    cycle: u64,
    q_desired_rad: [f64; JOINTS],
    qd_desired_rad_s: [f64; JOINTS],
}

/// The header of `references.csv`: `cycle`, then q_d and qd_d of every joint.
pub fn header() -> Vec<String> {
    std::iter::once("cycle".to_string())
        .chain((1..=JOINTS).map(|j| format!("q_d{j}_rad")))
        .chain((1..=JOINTS).map(|j| format!("qd_d{j}_rad_s")))
        .collect()
}

/// Values per row: the cycle and two per joint.
const VALUES: usize = 1 + 2 * JOINTS;

/// Writes `references.csv`: the header, then a row per point, every number in its shortest
/// exact form. Allocates nothing per row (the plant's writer thread runs beside the loop,
/// whose allocations are counted).
pub struct ReferenceCsv<W: std::io::Write> {
    csv: csv::Writer<W>,
}

impl<W: std::io::Write> ReferenceCsv<W> {
    /// Writes the header to `sink`.
    pub fn new(sink: W) -> Result<Self, csv::Error> {
        let mut csv = csv::WriterBuilder::new()
            .has_headers(false)
            .from_writer(sink);
        csv.write_record(header())?;
        Ok(Self { csv })
    }

    /// A point's row.
    pub fn write(&mut self, p: &ReferencePoint) -> Result<(), csv::Error> {
        self.csv.serialize(ReferenceRecord {
            cycle: p.from_cycle,
            q_desired_rad: p.q_desired_rad,
            qd_desired_rad_s: p.qd_desired_rad_s,
        })
    }

    /// Writes out what it holds.
    pub fn flush(&mut self) -> Result<(), csv::Error> {
        Ok(self.csv.flush()?)
    }

    /// The sink, for a final sync.
    pub fn get_ref(&self) -> &W {
        self.csv.get_ref()
    }
}

/// Why a reference file cannot be used; every variant names the file, and the line where
/// there is one.
#[derive(Debug, thiserror::Error)]
pub enum ReferenceFileError {
    /// It is not a regular file, or larger than [`REFERENCE_FILE_CAP`].
    #[error(transparent)]
    Open(#[from] ReadError),
    /// Its first line is not [`header`].
    #[error("reference file {}: its first line must be the header {}", path.display(), header().join(","))]
    Header {
        /// The file.
        path: PathBuf,
    },
    /// It cannot be read, or is not CSV.
    #[error("reference file {}: {source}", path.display())]
    Csv {
        /// The file.
        path: PathBuf,
        /// What the reader said.
        #[source]
        source: csv::Error,
    },
    /// A row has another number of values than this arm's reference.
    #[error("reference file {} line {line}: {values} values, where a point of this arm has {VALUES} (cycle, then q_d and qd_d of each of its {JOINTS} joints)", path.display())]
    WrongJoints {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: u64,
        /// Values in the row.
        values: usize,
    },
    /// A value is not what its column holds: a whole number for `cycle`, else a finite one.
    #[error("reference file {} line {line}: {column} = {value} is not a {}", path.display(), if column == "cycle" { "whole number" } else { "finite number" })]
    NotFinite {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: u64,
        /// The column's name.
        column: String,
        /// The value as written.
        value: String,
    },
    /// A point's cycle is not after the one before it.
    #[error("reference file {} line {line}: cycle {cycle} is not after the previous point's cycle {previous}: a reference cannot go back in time", path.display())]
    NotAfter {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: u64,
        /// Its cycle.
        cycle: u64,
        /// The previous point's.
        previous: u64,
    },
    /// It holds more than [`MAX_REFERENCE_POINTS`].
    #[error("reference file {}: more than {MAX_REFERENCE_POINTS} points", path.display())]
    TooMany {
        /// The file.
        path: PathBuf,
    },
}

/// The points of a reference file, checked: the header, this arm's number of values per row,
/// finite numbers, and cycles that only go forward. A file of no point (a session whose
/// publisher never sent one) holds q0 throughout.
pub fn read_references(path: &Path) -> Result<Vec<ReferencePoint>, ReferenceFileError> {
    let mut points = Vec::new();
    each_reference(path, |p| points.push(p))?;
    Ok(points)
}

/// Checks a reference file as [`read_references`] does, without holding its points; their
/// number.
pub fn check_references(path: &Path) -> Result<usize, ReferenceFileError> {
    let mut n = 0;
    each_reference(path, |_| n += 1)?;
    Ok(n)
}

/// Reads and checks the file's points one by one into `f`.
fn each_reference(
    path: &Path,
    mut f: impl FnMut(ReferencePoint),
) -> Result<(), ReferenceFileError> {
    let csv_err = |source| ReferenceFileError::Csv {
        path: path.to_path_buf(),
        source,
    };
    let file = open_regular(path, REFERENCE_FILE_CAP)?;
    let mut reader = csv::ReaderBuilder::new()
        .flexible(true)
        .from_reader(std::io::BufReader::new(file));
    let names = header();
    if reader
        .headers()
        .map_err(csv_err)?
        .iter()
        .ne(names.iter().map(String::as_str))
    {
        return Err(ReferenceFileError::Header {
            path: path.to_path_buf(),
        });
    }
    let mut previous: Option<u64> = None;
    for (count, record) in reader.records().enumerate() {
        let record = record.map_err(csv_err)?;
        let line = record.position().map_or(0, |p| p.line());
        if record.len() != VALUES {
            return Err(ReferenceFileError::WrongJoints {
                path: path.to_path_buf(),
                line,
                values: record.len(),
            });
        }
        let not_finite = |i: usize| ReferenceFileError::NotFinite {
            path: path.to_path_buf(),
            line,
            column: names[i].clone(),
            value: crate::input::elide(&record[i]),
        };
        let cycle: u64 = record[0].trim().parse().map_err(|_| not_finite(0))?;
        let mut values = [0.0; 2 * JOINTS];
        for (i, v) in values.iter_mut().enumerate() {
            *v = record[i + 1]
                .trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| not_finite(i + 1))?;
        }
        if let Some(previous) = previous.filter(|&p| cycle <= p) {
            return Err(ReferenceFileError::NotAfter {
                path: path.to_path_buf(),
                line,
                cycle,
                previous,
            });
        }
        previous = Some(cycle);
        if count == MAX_REFERENCE_POINTS {
            return Err(ReferenceFileError::TooMany {
                path: path.to_path_buf(),
            });
        }
        f(ReferencePoint {
            from_cycle: cycle,
            q_desired_rad: std::array::from_fn(|j| values[j]),
            qd_desired_rad_s: std::array::from_fn(|j| values[JOINTS + j]),
            joints: JOINTS as u32,
            reserved: 0,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(k: u64, x: f64) -> ReferencePoint {
        ReferencePoint {
            from_cycle: k,
            q_desired_rad: [x, -x, 0.1 + x],
            qd_desired_rad_s: [1.0 / 3.0, 0.0, -2.5e-300],
            joints: JOINTS as u32,
            reserved: 0,
        }
    }

    #[test]
    fn points_written_read_back_exactly() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("references.csv");
        let points = [
            point(0, 0.1),
            point(7, std::f64::consts::PI),
            point(8, 1e-17),
        ];
        let mut w = ReferenceCsv::new(std::fs::File::create(&path).expect("create")).expect("w");
        for p in &points {
            w.write(p).expect("row");
        }
        w.flush().expect("flush");
        let text = std::fs::read_to_string(&path).expect("read");
        assert!(text.starts_with("cycle,q_d1_rad,q_d2_rad,q_d3_rad,qd_d1_rad_s,"));
        assert_eq!(read_references(&path).expect("read"), points);
        std::fs::write(&path, header().join(",") + "\n").expect("write");
        assert!(read_references(&path).expect("no point").is_empty());
    }

    #[test]
    fn a_wrong_count_a_non_finite_value_and_a_cycle_in_the_past_are_named() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("r.csv");
        let head = header().join(",");
        let cases = [
            ("0,1,2,3,4,5,6\n5,1,2,3,4,5,6,7,8\n", "line 3: 9 values"),
            (
                "0,1,2,NaN,4,5,6\n",
                "line 2: q_d3_rad = NaN is not a finite",
            ),
            ("0,1,2,3,4,5,inf\n", "qd_d3_rad_s = inf"),
            ("-1,1,2,3,4,5,6\n", "cycle = -1 is not a whole number"),
            ("9,1,2,3,4,5,6\n9,1,2,3,4,5,6\n", "cycle 9 is not after"),
        ];
        for (rows, expected) in cases {
            std::fs::write(&path, format!("{head}\n{rows}")).expect("write");
            let e = read_references(&path).expect_err(rows).to_string();
            assert!(e.contains(expected), "{rows:?}: {e}");
        }
        std::fs::write(
            &path,
            "cycle,q_d2_rad,q_d1_rad,q_d3_rad,qd_d1_rad_s,qd_d2_rad_s,qd_d3_rad_s\n",
        )
        .expect("write");
        let e = check_references(&path)
            .expect_err("columns swapped")
            .to_string();
        assert!(e.contains("must be the header"), "{e}");
    }
}
