//! Reading a run's per-sample trace (`trace.csv`, or the binary `trace.zst`) back into
//! columns.
//!
//! The file is a plain CSV of numbers with one header row (`t_s`, then per joint
//! `q{j}_rad, qd{j}_rad_s, ..., p{j}_9_v`, [`shared_types::trace::header`]) and one row per
//! control sample. It is read record by record with the `csv` crate, by column name, so that
//! a trace of some columns only (a tool's, a test's) reads too; every malformed line is
//! reported with the file, the 1-based line number and the column, never with a panic.

use shared_types::config::MAX_CYCLES;
use shared_types::input::{open_regular, FileCap, ReadError};
use shared_types::trace::{limit_to_whole_rows, MAX_ROW_BYTES};
use shared_types::trace_zst::{ZstTraceError, ZstTraceReader};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

/// A trace: the header and the MAX_CYCLES + 1 samples of the longest session.
pub const TRACE_FILE_CAP: FileCap = FileCap {
    what: "trace",
    max_bytes: (MAX_CYCLES + 2) * MAX_ROW_BYTES,
};

/// Why a trace could not be read.
#[derive(Debug, thiserror::Error)]
pub enum TraceError {
    /// The file could not be read as CSV.
    #[error("{}: {source}", path.display())]
    Csv {
        /// The file.
        path: PathBuf,
        /// What the csv reader (or the OS) said.
        #[source]
        source: csv::Error,
    },
    /// The file is not a regular file, or larger than a trace can be.
    #[error(transparent)]
    Open(#[from] ReadError),
    /// The file has no header row.
    #[error("{}: no header row", path.display())]
    NoHeader {
        /// The file.
        path: PathBuf,
    },
    /// Two header fields have the same name, so `column` could not tell them apart.
    #[error("{}:{line}: column {column} `{name}` appears twice in the header", path.display())]
    DuplicateColumn {
        /// The file.
        path: PathBuf,
        /// 1-based line number (the header's).
        line: usize,
        /// 1-based column number of the second occurrence.
        column: usize,
        /// The repeated name.
        name: String,
    },
    /// A field is not a number.
    #[error(
        "{}:{line}: column {column} `{name}`: `{text}` is not a number",
        path.display()
    )]
    BadNumber {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// 1-based column number.
        column: usize,
        /// The column's header name.
        name: String,
        /// The offending field.
        text: String,
    },
    /// A column a figure needs is not in the header.
    #[error("{}: no column `{name}`", path.display())]
    MissingColumn {
        /// The file.
        path: PathBuf,
        /// The column.
        name: String,
    },
    /// A binary trace that cannot be read.
    #[error("{}: {source}", path.display())]
    Binary {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        #[source]
        source: ZstTraceError,
    },
    /// A part of a split trace whose header is not the first part's.
    #[error("{}: its header is not that of the trace's first part", path.display())]
    PartHeader {
        /// The part.
        path: PathBuf,
    },
    /// A row has a different number of fields from the header.
    #[error(
        "{}:{line}: {found} fields, but the header has {expected} (ragged row)",
        path.display()
    )]
    Ragged {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// Fields in the header.
        expected: usize,
        /// Fields on this line.
        found: usize,
    },
}

/// Where the rows of a trace's parts go as they are read.
trait RowSink {
    /// The header of the part at `path`: the first part's, or the same again.
    fn header(&mut self, names: Vec<String>, path: &Path) -> Result<(), TraceError>;
    /// Whether a header came already.
    fn has_header(&self) -> bool;
    /// A row, one value per column; `Break` ends the reading.
    fn row(&mut self, values: &[f64]) -> ControlFlow<()>;
}

/// Reads the parts of one trace in order into `rows` (CSV, or binary `.zst`,
/// [`shared_types::trace_zst`]); whether a cut row or block was left out at the end.
fn read_parts(paths: &[PathBuf], rows: &mut dyn RowSink) -> Result<bool, TraceError> {
    let mut cut_row = false;
    let mut values = Vec::new();
    for path in paths {
        let path = path.as_path();
        let csv_err = |source| TraceError::Csv {
            path: path.to_path_buf(),
            source,
        };
        let mut file = open_regular(path, TRACE_FILE_CAP)?;
        let io_err = |e| TraceError::Csv {
            path: path.to_path_buf(),
            source: csv::Error::from(e),
        };
        // A plant killed as it began the last part left it without its whole header:
        // the trace ends before it.
        let last = Some(path) == paths.last().map(PathBuf::as_path);
        let binary = shared_types::run_dir::is_zst_trace(path);
        if rows.has_header()
            && last
            && !binary
            && !shared_types::trace::has_header_line(file.get_ref()).map_err(io_err)?
        {
            break;
        }
        if binary {
            let zst_err = |source| TraceError::Binary {
                path: path.to_path_buf(),
                source,
            };
            let reader = ZstTraceReader::open(std::io::BufReader::new(file));
            let mut reader = match reader {
                // Cut before its header was whole: as a CSV part without its header.
                Err(ZstTraceError::NotATrace) if rows.has_header() && last => break,
                r => r.map_err(zst_err)?,
            };
            rows.header(reader.names().to_vec(), path)?;
            while reader.next_row(&mut values).map_err(zst_err)? {
                if rows.row(&values).is_break() {
                    return Ok(cut_row);
                }
            }
            if reader.cut() {
                cut_row = true;
                shared_types::errln!(
                        "{}: its last block was cut short (the plant was killed while writing it) and is left out",
                        path.display()
                    );
            }
            continue;
        }
        let cut = limit_to_whole_rows(&mut file).map_err(io_err)?;
        cut_row |= cut;
        if cut {
            shared_types::errln!(
                    "{}: its last row was cut short (the plant was killed while writing it) and is left out",
                    path.display()
                );
        }
        // Blank lines are no records to the csv reader; row lengths are checked here, to
        // say which row is ragged.
        let mut records = csv::ReaderBuilder::new()
            .has_headers(false)
            .flexible(true)
            .trim(csv::Trim::All)
            .from_reader(file)
            .into_records();
        let first = records.next().ok_or_else(|| TraceError::NoHeader {
            path: path.to_path_buf(),
        })?;
        let first = first.map_err(csv_err)?;
        let line_of = |r: &csv::StringRecord| r.position().map_or(0, |p| p.line() as usize);
        let names: Vec<String> = first.iter().map(str::to_string).collect();
        for (i, name) in names.iter().enumerate() {
            if names[..i].contains(name) {
                return Err(TraceError::DuplicateColumn {
                    path: path.to_path_buf(),
                    line: line_of(&first),
                    column: i + 1,
                    name: name.clone(),
                });
            }
        }
        let header = names.clone();
        rows.header(names, path)?;
        for record in records {
            let record = record.map_err(csv_err)?;
            let line = line_of(&record);
            if record.len() != header.len() {
                return Err(TraceError::Ragged {
                    path: path.to_path_buf(),
                    line,
                    expected: header.len(),
                    found: record.len(),
                });
            }
            values.clear();
            for (i, text) in record.iter().enumerate() {
                values.push(text.parse().map_err(|_| TraceError::BadNumber {
                    path: path.to_path_buf(),
                    line,
                    column: i + 1,
                    name: header[i].clone(),
                    text: text.to_string(),
                })?);
            }
            if rows.row(&values).is_break() {
                return Ok(cut_row);
            }
        }
    }
    Ok(cut_row)
}

/// Calls `f` with the values of columns `names` (in that order) of every row of run directory
/// `dir`'s trace, part after part, until it returns `Break`, without holding the trace: a pass
/// over a session of hours in the memory of one row.
pub fn for_each_row(
    dir: &Path,
    names: &[String],
    f: impl FnMut(&[f64]) -> ControlFlow<()>,
) -> Result<(), TraceError> {
    let mut files = shared_types::run_dir::trace_files(dir);
    if files.is_empty() {
        files.push(dir.join(shared_types::run_dir::TRACE_FILE));
    }
    let mut select = Select {
        want: names,
        first: None,
        at: Vec::new(),
        values: Vec::with_capacity(names.len()),
        f,
    };
    read_parts(&files, &mut select).map(|_| ())
}

/// A sink that passes the wanted columns of each row on.
struct Select<'a, F> {
    want: &'a [String],
    first: Option<Vec<String>>,
    at: Vec<usize>,
    values: Vec<f64>,
    f: F,
}

impl<F: FnMut(&[f64]) -> ControlFlow<()>> RowSink for Select<'_, F> {
    fn has_header(&self) -> bool {
        self.first.is_some()
    }

    fn header(&mut self, names: Vec<String>, path: &Path) -> Result<(), TraceError> {
        match &self.first {
            Some(h) if *h == names => Ok(()),
            Some(_) => Err(TraceError::PartHeader {
                path: path.to_path_buf(),
            }),
            None => {
                self.at =
                    self.want
                        .iter()
                        .map(|w| {
                            names.iter().position(|n| n == w).ok_or_else(|| {
                                TraceError::MissingColumn {
                                    path: path.to_path_buf(),
                                    name: w.clone(),
                                }
                            })
                        })
                        .collect::<Result<_, _>>()?;
                self.first = Some(names);
                Ok(())
            }
        }
    }

    fn row(&mut self, values: &[f64]) -> ControlFlow<()> {
        self.values.clear();
        self.values.extend(self.at.iter().map(|&i| values[i]));
        (self.f)(&self.values)
    }
}

/// The rows of a trace as they are read, kept evenly spaced up to a number of them.
struct Rows {
    header: Option<Vec<String>>,
    columns: Vec<Vec<f64>>,
    max_rows: usize,
    stride: usize,
    row: usize,
}

impl RowSink for Rows {
    fn has_header(&self) -> bool {
        self.header.is_some()
    }

    fn header(&mut self, names: Vec<String>, path: &Path) -> Result<(), TraceError> {
        match &self.header {
            None => {
                self.columns = vec![Vec::new(); names.len()];
                self.header = Some(names);
                Ok(())
            }
            Some(h) if *h == names => Ok(()),
            Some(_) => Err(TraceError::PartHeader {
                path: path.to_path_buf(),
            }),
        }
    }

    /// Every `stride`th row is kept, the stride doubled whenever the kept rows would exceed
    /// `max_rows`.
    fn row(&mut self, values: &[f64]) -> ControlFlow<()> {
        let kept = self.row.is_multiple_of(self.stride);
        self.row += 1;
        if kept {
            for (v, col) in values.iter().zip(&mut self.columns) {
                col.push(*v);
            }
        }
        if self
            .columns
            .first()
            .is_some_and(|c| c.len() > self.max_rows)
        {
            // Every other kept row goes: rows 0, 2 s, 4 s, ... stay.
            for col in &mut self.columns {
                let mut i = 0;
                col.retain(|_| {
                    i += 1;
                    i % 2 == 1
                });
            }
            self.stride *= 2;
        }
        ControlFlow::Continue(())
    }
}

/// A trace held column by column.
#[derive(Debug, Clone, PartialEq)]
pub struct Trace {
    /// The header row's names, in file order.
    pub header: Vec<String>,
    columns: Vec<Vec<f64>>,
    cut_row: bool,
}

impl Trace {
    /// Reads a trace CSV. Blank lines are skipped; every other line must have as many
    /// fields as the header, each a number as Rust's `f64` parser reads it.
    pub fn read(path: &Path) -> Result<Trace, TraceError> {
        Self::read_at_most(path, usize::MAX)
    }

    /// Reads a trace CSV as [`Trace::read`] does, checking every row, but keeps at most
    /// `max_rows` (at least 2) of them, evenly spaced: rows 0, s, 2 s, ... with the stride s
    /// doubled whenever they would exceed it. A long session's plots read its trace so,
    /// in memory that does not grow with the session.
    pub fn read_at_most(path: &Path, max_rows: usize) -> Result<Trace, TraceError> {
        Self::read_parts(&[path.to_path_buf()], max_rows)
    }

    /// Reads run directory `dir`'s trace as [`Trace::read_at_most`] does: its `trace.csv`,
    /// or every part of its split trace in order, as one trace.
    pub fn read_run(dir: &Path, max_rows: usize) -> Result<Trace, TraceError> {
        let mut files = shared_types::run_dir::trace_files(dir);
        if files.is_empty() {
            // The error of the file a run has.
            files.push(dir.join(shared_types::run_dir::TRACE_FILE));
        }
        Self::read_parts(&files, max_rows)
    }

    /// The parts of one trace, in order, each with the same header, as one trace: CSV, or
    /// binary (`.zst`, [`shared_types::trace_zst`]).
    fn read_parts(paths: &[PathBuf], max_rows: usize) -> Result<Trace, TraceError> {
        let mut rows = Rows {
            header: None,
            columns: Vec::new(),
            max_rows: max_rows.max(2),
            stride: 1,
            row: 0,
        };
        let cut_row = read_parts(paths, &mut rows)?;
        Ok(Trace {
            header: rows.header.unwrap_or_default(),
            columns: rows.columns,
            cut_row,
        })
    }

    /// Whether the file ended in a row cut short, left out: the plant that wrote it was
    /// killed in the middle of a write.
    pub fn cut_row(&self) -> bool {
        self.cut_row
    }

    /// Builds a trace from named columns of equal length (for tools and tests).
    /// Returns `None` if the lengths differ or a name repeats.
    pub fn from_columns(columns: Vec<(String, Vec<f64>)>) -> Option<Trace> {
        let n = columns.first().map_or(0, |(_, c)| c.len());
        let mut header = Vec::with_capacity(columns.len());
        let mut data = Vec::with_capacity(columns.len());
        for (name, col) in columns {
            if col.len() != n || header.contains(&name) {
                return None;
            }
            header.push(name);
            data.push(col);
        }
        Some(Trace {
            header,
            columns: data,
            cut_row: false,
        })
    }

    /// The column with this header name, or an error naming the trace `path` it came from.
    pub fn required_column(&self, path: &Path, name: &str) -> Result<&[f64], TraceError> {
        self.column(name).ok_or_else(|| TraceError::MissingColumn {
            path: path.to_path_buf(),
            name: name.to_string(),
        })
    }

    /// The column with this header name.
    pub fn column(&self, name: &str) -> Option<&[f64]> {
        self.header
            .iter()
            .position(|h| h == name)
            .and_then(|i| self.columns.get(i))
            .map(Vec::as_slice)
    }

    /// Number of rows (samples).
    pub fn len(&self) -> usize {
        self.columns.first().map_or(0, Vec::len)
    }

    /// True when the trace has no rows.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_split_trace_reads_as_one_and_its_parts_must_agree() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut buf = [0u8; shared_types::run_dir::TRACE_PART_NAME.len()];
        let mut part = |n: u32, text: &str| {
            let csv = shared_types::config::TraceFormat::Csv;
            let name = shared_types::run_dir::trace_part_name(n, csv, &mut buf).to_string();
            std::fs::write(dir.path().join(name), text).expect("part");
        };
        part(0, "t_s,x\n0,0\n1,2\n2,4\n");
        part(1, "t_s,x\n3,6\n4,8\n");
        // The last part of a plant killed as it began it, its header cut short.
        part(2, "t_");
        let t = Trace::read_run(dir.path(), usize::MAX).expect("read");
        assert_eq!(t.column("x"), Some(&[0.0, 2.0, 4.0, 6.0, 8.0][..]));
        let t = Trace::read_run(dir.path(), 2).expect("read");
        assert_eq!(t.column("t_s"), Some(&[0.0, 4.0][..]));
        part(1, "t_s,y\n3,6\n");
        assert!(matches!(
            Trace::read_run(dir.path(), usize::MAX),
            Err(TraceError::PartHeader { .. })
        ));
    }

    #[test]
    fn at_most_keeps_evenly_spaced_rows_and_checks_every_one() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("trace.csv");
        let mut text = String::from("t_s,x\n");
        for k in 0..100 {
            text.push_str(&format!("{k},{}\n", 2 * k));
        }
        std::fs::write(&p, &text).expect("write");
        let t = Trace::read_at_most(&p, 10).expect("read");
        assert!(t.len() <= 10 && t.len() >= 5, "{}", t.len());
        let ts = t.column("t_s").expect("t_s");
        let stride = ts[1] - ts[0];
        assert!(ts.windows(2).all(|w| w[1] - w[0] == stride), "{ts:?}");
        assert_eq!(ts[0], 0.0);
        assert_eq!(Trace::read(&p).expect("read").len(), 100);
        text.push_str("100,oops\n");
        std::fs::write(&p, &text).expect("write");
        assert!(matches!(
            Trace::read_at_most(&p, 10),
            Err(TraceError::BadNumber { line: 102, .. })
        ));
    }

    /// A file named `name` in a directory of its own, both removed when dropped.
    struct TempFile {
        _dir: tempfile::TempDir,
        path: PathBuf,
    }

    impl std::ops::Deref for TempFile {
        type Target = Path;

        fn deref(&self) -> &Path {
            &self.path
        }
    }

    fn write(name: &str, text: &str) -> TempFile {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        TempFile { _dir: dir, path: p }
    }

    #[test]
    fn reads_columns() {
        let p = write("ok.csv", "t_s,e1_rad\r\n0,1e-5\n0.001,-2\n\n");
        let t = Trace::read(&p).unwrap();
        assert_eq!(t.header, vec!["t_s", "e1_rad"]);
        assert_eq!(t.len(), 2);
        assert!(!t.is_empty());
        assert_eq!(t.column("e1_rad"), Some(&[1e-5, -2.0][..]));
        assert_eq!(t.column("nope"), None);
    }

    #[test]
    fn a_plant_trace_cut_by_a_kill_reads_up_to_its_last_whole_row() {
        let header = shared_types::trace::header();
        let row = |t: f64| {
            std::iter::once(t.to_string())
                .chain((1..header.len()).map(|i| format!("{}", i as f64 * 1.25e-3)))
                .collect::<Vec<_>>()
                .join(",")
        };
        let whole = format!("{}\n{}\n{}\n", header.join(","), row(0.0), row(0.001));
        let third = row(0.002);
        // Cut among the fields, and inside the last number (every field there, one wrong).
        for cut in [third.len() / 2, third.len() - 2] {
            let p = write("cut.csv", &format!("{whole}{}", &third[..cut]));
            let t = Trace::read(&p).unwrap();
            assert_eq!((t.len(), t.cut_row()), (2, true), "cut at {cut}");
            assert_eq!(t.column("t_s"), Some(&[0.0, 0.001][..]));
        }
        let p = write("whole.csv", &whole);
        let t = Trace::read(&p).unwrap();
        assert_eq!((t.len(), t.cut_row()), (2, false));
        // Any other CSV is read as it is, its last line too.
        let p = write("other.csv", "t_s,e1_rad\n0,1\n0.1,2");
        let t = Trace::read(&p).unwrap();
        assert_eq!((t.len(), t.cut_row()), (2, false));
    }

    #[test]
    fn header_only_is_empty() {
        let p = write("empty.csv", "t_s,e1_rad\n");
        let t = Trace::read(&p).unwrap();
        assert!(t.is_empty());
        assert_eq!(t.column("t_s"), Some(&[][..]));
    }

    #[test]
    fn bad_number_names_line_and_column() {
        let p = write("bad.csv", "t_s,e1_rad\n0,1\n0.1,x\n");
        let err = Trace::read(&p).unwrap_err();
        let msg = err.to_string();
        assert!(
            matches!(
                err,
                TraceError::BadNumber {
                    line: 3,
                    column: 2,
                    ..
                }
            ),
            "{msg}"
        );
        assert!(msg.contains("bad.csv:3") && msg.contains("e1_rad"), "{msg}");
    }

    #[test]
    fn ragged_row_is_an_error() {
        let p = write("ragged.csv", "t_s,e1_rad\n0,1\n0.1\n");
        let err = Trace::read(&p).unwrap_err();
        assert!(
            matches!(
                err,
                TraceError::Ragged {
                    line: 3,
                    expected: 2,
                    found: 1,
                    ..
                }
            ),
            "{err}"
        );
        let p = write("long.csv", "t_s,e1_rad\n0,1,2\n");
        assert!(matches!(
            Trace::read(&p),
            Err(TraceError::Ragged { found: 3, .. })
        ));
    }

    #[test]
    fn missing_file_and_no_header() {
        let p = std::env::temp_dir().join("definitely-not-here-trace.csv");
        assert!(matches!(Trace::read(&p), Err(TraceError::Open(_))));
        let p = write("blank.csv", "\n\n");
        assert!(matches!(Trace::read(&p), Err(TraceError::NoHeader { .. })));
    }
}
