//! A run's timing faults as data (`timing.csv`): per cycle and joint, whether the controller
//! computed that sample and whether the plant applied a fresh or a held command, and whether
//! the plant itself woke too late. What a lockstep replay imposes to reproduce a real-time run
//! bit for bit; the rest it needs (noise seeds, faults) is in the session file, and restarts
//! are in the plant's events.

use crate::run_dir::ResultError;
use crate::JOINTS;
use std::path::{Path, PathBuf};

/// One cycle: bit j, joint j's controller computed this sample (its command came, in time or
/// late); bit 3 + j, the plant applied a held command to joint j; bit 6, the plant woke after
/// the deadline and published the sample late, for no controller to answer; bit 7 + j, a
/// restarted controller of joint j rejoined (the plant bound it and sent its resume).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CycleTiming(u16);

impl Default for CycleTiming {
    /// Nothing recorded yet ([`CycleTiming::EMPTY`]).
    fn default() -> Self {
        Self::EMPTY
    }
}

const HELD_SHIFT: u32 = 3;
const PLANT_LATE: u16 = 1 << 6;
const REJOINED_SHIFT: u32 = 7;
const ALL_JOINTS: u16 = (1 << JOINTS) - 1;

impl CycleTiming {
    /// Nothing happened: every joint computed and applied fresh (every lockstep cycle).
    pub const NOMINAL: CycleTiming = CycleTiming(ALL_JOINTS);
    /// Nothing recorded yet: how a real-time plant starts each cycle.
    pub const EMPTY: CycleTiming = CycleTiming(0);

    /// Whether joint j's controller computed the sample.
    pub fn computed(self, j: usize) -> bool {
        self.0 & (1 << j) != 0
    }

    /// Joint j's controller computed it.
    pub fn set_computed(&mut self, j: usize) {
        self.0 |= 1 << j;
    }

    /// The joints that computed it (bit j).
    pub fn computed_mask(self) -> u32 {
        u32::from(self.0 & ALL_JOINTS)
    }

    /// Whether the plant applied a held command to joint j.
    pub fn held(self, j: usize) -> bool {
        self.0 & (1 << (HELD_SHIFT + j as u32)) != 0
    }

    /// The joints held (bit j).
    pub fn held_mask(self) -> u32 {
        u32::from((self.0 >> HELD_SHIFT) & ALL_JOINTS)
    }

    /// Records which joints were held.
    pub fn set_held(&mut self, held: &[bool; JOINTS]) {
        for (j, h) in held.iter().enumerate() {
            if *h {
                self.0 |= 1 << (HELD_SHIFT + j as u32);
            }
        }
    }

    /// Whether the plant published this sample after its deadline.
    pub fn plant_late(self) -> bool {
        self.0 & PLANT_LATE != 0
    }

    /// The plant was late.
    pub fn set_plant_late(&mut self) {
        self.0 |= PLANT_LATE;
    }

    /// Whether a restarted controller of joint j rejoined in this cycle.
    pub fn rejoined(self, j: usize) -> bool {
        self.0 & (1 << (REJOINED_SHIFT + j as u32)) != 0
    }

    /// The same without its rejoins (a cycle copied onto another rate keeps them once).
    pub fn without_rejoins(self) -> Self {
        CycleTiming(self.0 & ((1 << REJOINED_SHIFT) - 1))
    }

    /// A restarted controller of joint j rejoined.
    pub fn set_rejoined(&mut self, j: usize) {
        self.0 |= 1 << (REJOINED_SHIFT + j as u32);
    }
}

/// The flags of a cycle in [`HEADER`]'s order after `cycle`: plant late, computed by joint,
/// held by joint, rejoined by joint.
const FLAGS: usize = 1 + 3 * JOINTS;

impl CycleTiming {
    fn flags(self) -> [bool; FLAGS] {
        let mut f = [false; FLAGS];
        f[0] = self.plant_late();
        for j in 0..JOINTS {
            f[1 + j] = self.computed(j);
            f[1 + JOINTS + j] = self.held(j);
            f[1 + 2 * JOINTS + j] = self.rejoined(j);
        }
        f
    }

    fn from_flags(f: [bool; FLAGS]) -> Self {
        let mut t = CycleTiming::EMPTY;
        if f[0] {
            t.set_plant_late();
        }
        t.set_held(&std::array::from_fn(|j| f[1 + JOINTS + j]));
        for j in 0..JOINTS {
            if f[1 + j] {
                t.set_computed(j);
            }
            if f[1 + 2 * JOINTS + j] {
                t.set_rejoined(j);
            }
        }
        t
    }
}

const HEADER: [&str; 1 + FLAGS] = [
    "cycle",
    "plant_late",
    "computed1",
    "computed2",
    "computed3",
    "held1",
    "held2",
    "held3",
    "rejoined1",
    "rejoined2",
    "rejoined3",
];
const _: () = assert!(JOINTS == 3, "the header names three joints");

/// `timing.csv` as it is written, a cycle at a time: the header, then one row of 0/1 flags
/// per cycle that was not [`CycleTiming::NOMINAL`], in order.
pub struct TimingCsv<W: std::io::Write> {
    csv: csv::Writer<W>,
}

impl<W: std::io::Write> TimingCsv<W> {
    /// Writes the header to `sink`.
    pub fn new(sink: W) -> Result<Self, csv::Error> {
        let mut csv = csv::Writer::from_writer(sink);
        csv.write_record(HEADER)?;
        Ok(Self { csv })
    }

    /// Cycle `k`'s row, unless it was nominal.
    pub fn write(&mut self, k: u64, t: CycleTiming) -> Result<(), csv::Error> {
        if t == CycleTiming::NOMINAL {
            return Ok(());
        }
        let mut cycle = [0u8; 20];
        let flags = t.flags().map(|b| if b { "1" } else { "0" });
        self.csv
            .write_record(std::iter::once(decimal(k, &mut cycle)).chain(flags))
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

/// `k` in decimal, in `buf` (no allocation: the plant's writer thread runs beside the loop,
/// whose allocations are counted).
fn decimal(mut k: u64, buf: &mut [u8; 20]) -> &str {
    let mut i = buf.len();
    loop {
        i -= 1;
        buf[i] = b'0' + (k % 10) as u8;
        k /= 10;
        if k == 0 {
            break;
        }
    }
    // The bytes are ASCII digits.
    std::str::from_utf8(&buf[i..]).unwrap_or("0")
}

/// Writes the cycles that were not [`CycleTiming::NOMINAL`] to `path` (a CSV of 0/1 flags).
pub fn write_timing(path: &Path, timing: &[CycleTiming]) -> Result<(), crate::files::WriteError> {
    let write = || -> Result<(), csv::Error> {
        let mut w = TimingCsv::new(std::fs::File::create(path)?)?;
        for (k, t) in timing.iter().enumerate() {
            w.write(k as u64, *t)?;
        }
        w.flush()
    };
    write().map_err(|e| crate::files::WriteError::at(path)(e.into()))
}

/// Why a timing file cannot be replayed.
#[derive(Debug, thiserror::Error)]
pub enum TimingError {
    /// It cannot be read.
    #[error(transparent)]
    Read(#[from] ResultError),
    /// A row is not a cycle's timing.
    #[error("{}: line {line}: {message}", path.display())]
    Bad {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: u64,
        /// What is wrong.
        message: String,
    },
}

/// Reads `path` back into one timing per cycle of a run of `cycles` cycles.
pub fn read_timing(path: &Path, cycles: u64) -> Result<Vec<CycleTiming>, TimingError> {
    let text =
        crate::input::read_text(path, crate::run_dir::RUN_FILE).map_err(ResultError::from)?;
    let bad = |line: u64, message: String| TimingError::Bad {
        path: path.to_path_buf(),
        line,
        message,
    };
    let mut reader = csv::Reader::from_reader(text.as_bytes());
    let header: Vec<String> = reader
        .headers()
        .map_err(|e| bad(1, e.to_string()))?
        .iter()
        .map(String::from)
        .collect();
    if header != HEADER {
        return Err(bad(1, format!("the columns must be {}", HEADER.join(","))));
    }
    let mut out = vec![CycleTiming::NOMINAL; cycles as usize];
    let mut last: Option<u64> = None;
    for (i, rec) in reader.records().enumerate() {
        let line = i as u64 + 2;
        let rec = rec.map_err(|e| bad(line, e.to_string()))?;
        let field = |n: usize| rec.get(n).unwrap_or("");
        let k: u64 = field(0).parse().map_err(|_| {
            bad(
                line,
                format!("cycle = {:?} is not a whole number", field(0)),
            )
        })?;
        if k >= cycles || last.is_some_and(|l| k <= l) {
            return Err(bad(
                line,
                format!("cycle {k} is out of order or beyond the run's {cycles} cycles"),
            ));
        }
        last = Some(k);
        let mut flags = [false; FLAGS];
        for (n, f) in flags.iter_mut().enumerate() {
            *f = match field(n + 1) {
                "0" => false,
                "1" => true,
                other => {
                    return Err(bad(
                        line,
                        format!("{} = {other:?} must be 0 or 1", HEADER[n + 1]),
                    ))
                }
            };
        }
        let t = CycleTiming::from_flags(flags);
        out[k as usize] = t;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timing_round_trips_through_its_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("timing.csv");
        let mut t = vec![CycleTiming::NOMINAL; 10];
        t[3] = CycleTiming::EMPTY;
        t[3].set_plant_late();
        t[3].set_held(&[true, true, true]);
        t[7] = CycleTiming::EMPTY;
        t[7].set_computed(0);
        t[7].set_computed(2);
        t[7].set_held(&[false, true, false]);
        t[7].set_rejoined(1);
        write_timing(&path, &t).expect("write");
        let text = std::fs::read_to_string(&path).expect("read");
        assert_eq!(text.lines().count(), 3, "{text}");
        assert_eq!(read_timing(&path, 10).expect("read back"), t);
        assert_eq!(t[7].computed_mask(), 0b101);
        assert_eq!(t[7].held_mask(), 0b010);
        let err = read_timing(&path, 5)
            .expect_err("beyond the run")
            .to_string();
        assert!(err.contains("line 3") && err.contains("cycle 7"), "{err}");
    }
}
