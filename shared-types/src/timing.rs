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

/// A run's timing as `timing.csv` holds it: the number of cycles, and only the cycles that
/// were not [`CycleTiming::NOMINAL`], in order, so that its memory follows the faults, not the
/// session's length (a slot per cycle is 72 MB an hour at 10 kHz).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Timing {
    cycles: u64,
    faults: Vec<(u64, CycleTiming)>,
}

impl Timing {
    /// `cycles` nominal cycles.
    pub fn nominal(cycles: u64) -> Self {
        Self {
            cycles,
            faults: Vec::new(),
        }
    }

    /// The timing of one slot per cycle.
    pub fn from_cycles(timing: &[CycleTiming]) -> Self {
        Self {
            cycles: timing.len() as u64,
            faults: (0..)
                .zip(timing.iter().copied())
                .filter(|(_, t)| *t != CycleTiming::NOMINAL)
                .collect(),
        }
    }

    /// One slot per cycle.
    pub fn to_cycles(&self) -> Vec<CycleTiming> {
        let mut out = vec![CycleTiming::NOMINAL; self.cycles as usize];
        for &(k, t) in &self.faults {
            out[k as usize] = t;
        }
        out
    }

    /// The run's cycles.
    pub fn cycles(&self) -> u64 {
        self.cycles
    }

    /// The cycles that were not nominal, in order.
    pub fn faults(&self) -> &[(u64, CycleTiming)] {
        &self.faults
    }

    /// Cycle `k`'s timing (nominal past the end).
    #[inline]
    pub fn at(&self, k: u64) -> CycleTiming {
        match self.faults.binary_search_by_key(&k, |f| f.0) {
            Ok(i) => self.faults[i].1,
            Err(_) => CycleTiming::NOMINAL,
        }
    }

    /// The last cycle before `k` in which joint `j` computed its sample, if any.
    pub fn last_computed_before(&self, j: usize, k: u64) -> Option<u64> {
        let below = self.faults.partition_point(|f| f.0 < k);
        let mut c = k.checked_sub(1)?;
        // Faults of the cycles c, c - 1, ... in turn; the first cycle that is not one is nominal.
        for &(fault, t) in self.faults[..below].iter().rev() {
            if fault != c || t.computed(j) {
                return Some(c);
            }
            c = c.checked_sub(1)?;
        }
        Some(c)
    }

    /// Sets cycle `k` (below `cycles`), keeping the faults in order.
    pub fn set(&mut self, k: u64, t: CycleTiming) {
        match self.faults.binary_search_by_key(&k, |f| f.0) {
            Ok(i) if t == CycleTiming::NOMINAL => {
                self.faults.remove(i);
            }
            Ok(i) => self.faults[i].1 = t,
            Err(_) if t == CycleTiming::NOMINAL => {}
            Err(i) => self.faults.insert(i, (k, t)),
        }
    }
}

/// Writes the cycles that were not [`CycleTiming::NOMINAL`] to `path` (a CSV of 0/1 flags).
pub fn write_timing(path: &Path, timing: &Timing) -> Result<(), crate::files::WriteError> {
    let write = || -> Result<(), csv::Error> {
        let mut w = TimingCsv::new(std::fs::File::create(path)?)?;
        for &(k, t) in timing.faults() {
            w.write(k, t)?;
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
    read_timing_faults(path, cycles).map(|t| t.to_cycles())
}

/// Reads `path` back as the timing of a run of `cycles` cycles, holding its faults only.
pub fn read_timing_faults(path: &Path, cycles: u64) -> Result<Timing, TimingError> {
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
    let mut out = Timing::nominal(cycles);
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
        if t != CycleTiming::NOMINAL {
            // In order (checked above): appended.
            out.faults.push((k, t));
        }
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
        write_timing(&path, &Timing::from_cycles(&t)).expect("write");
        let text = std::fs::read_to_string(&path).expect("read");
        assert_eq!(text.lines().count(), 3, "{text}");
        assert_eq!(read_timing(&path, 10).expect("read back"), t);
        assert_eq!(t[7].computed_mask(), 0b101);
        assert_eq!(t[7].held_mask(), 0b010);
        let err = read_timing(&path, 5)
            .expect_err("beyond the run")
            .to_string();
        assert!(err.contains("line 3") && err.contains("cycle 7"), "{err}");
        let sparse = read_timing_faults(&path, 10).expect("read back");
        assert_eq!(sparse.faults().len(), 2);
        assert_eq!((0..10).map(|k| sparse.at(k)).collect::<Vec<_>>(), t);
    }

    #[test]
    fn the_last_computed_cycle_skips_the_faults_that_did_not_compute() {
        let mut dense = vec![CycleTiming::NOMINAL; 20];
        dense[10..15].fill(CycleTiming::EMPTY);
        dense[12].set_computed(1);
        let t = Timing::from_cycles(&dense);
        for j in 0..JOINTS {
            for k in 0..21u64 {
                let want = (0..k as usize).rev().find(|&c| dense[c].computed(j));
                assert_eq!(
                    t.last_computed_before(j, k),
                    want.map(|c| c as u64),
                    "joint {j}, before {k}"
                );
            }
        }
        let mut u = Timing::nominal(5);
        u.set(3, CycleTiming::EMPTY);
        u.set(1, CycleTiming::EMPTY);
        u.set(3, CycleTiming::NOMINAL);
        assert_eq!(u.faults(), &[(1, CycleTiming::EMPTY)]);
    }
}
