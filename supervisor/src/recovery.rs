//! When a joint tracks again after an outage: the figure "recovered" stands for.
//!
//! Commands coming back is not recovery: after an outage the NAFC can fall into its +/-40 V
//! limit cycle and answer every period without tracking. Here tracking is back at the first
//! sample from which, for [`TRACKING_WINDOW_S`], no joint saturates and every joint's |e|
//! stays within its band: [`BAND_FACTOR`] times its own worst error over the
//! [`BAND_HISTORY_S`] before the outage (at least [`BAND_FLOOR_RAD`]), i.e. near what the
//! same run did while it was clean.

use shared_types::trace::{JointColumn, TIME_COLUMN};
use shared_types::JOINTS;

/// How long every joint must stay unsaturated and within its band (s).
pub const TRACKING_WINDOW_S: f64 = 0.1;
/// The band as a multiple of the joint's worst error before the outage.
pub const BAND_FACTOR: f64 = 4.0;
/// How far before the outage that worst error is taken (s).
pub const BAND_HISTORY_S: f64 = 0.5;
/// The smallest band (rad): a clean 1 kHz run's steady error is about 1e-5 rad.
pub const BAND_FLOOR_RAD: f64 = 2e-5;

/// One outage to assess: when it began, from when tracking is looked for, and optionally the
/// peak |e| of some joints from its start to a time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outage {
    /// When the outage began (s): each joint's band comes from the [`BAND_HISTORY_S`] before.
    pub outage_s: f64,
    /// The first time tracking may be back (s), at or after `outage_s`.
    pub back_s: f64,
    /// The peak |e| over [`outage_s`, this time (s)] of the joints whose bit (j - 1) is set.
    pub peak: Option<(f64, u32)>,
}

/// What a scan found of one outage.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Recovery {
    /// When tracking was back (s); `None` when it was not before the trace ends.
    pub tracking_at_s: Option<f64>,
    /// The peak |e| asked for (rad).
    pub peak_error_rad: Option<f64>,
}

/// The outages' figures taken row by row in one pass over a trace, so that a session of
/// hours is assessed in memory that does not grow with its length.
#[derive(Debug, Clone)]
pub struct OutageScan {
    outages: Vec<Outage>,
    bands: Vec<[f64; JOINTS]>,
    candidates: Vec<Option<f64>>,
    found: Vec<Recovery>,
}

impl OutageScan {
    /// A scan for `outages` (a `back_s` before its `outage_s` is taken as `outage_s`: the
    /// bands must be whole before tracking is looked for).
    pub fn new(mut outages: Vec<Outage>) -> Self {
        for o in &mut outages {
            o.back_s = o.back_s.max(o.outage_s);
        }
        let n = outages.len();
        Self {
            found: outages
                .iter()
                .map(|o| Recovery {
                    tracking_at_s: None,
                    peak_error_rad: o.peak.map(|_| 0.0),
                })
                .collect(),
            outages,
            bands: vec![[BAND_FLOOR_RAD; JOINTS]; n],
            candidates: vec![None; n],
        }
    }

    /// The trace columns [`OutageScan::row`] takes, in order: t, every joint's e, every
    /// joint's saturated flag.
    pub fn columns() -> Vec<String> {
        std::iter::once(TIME_COLUMN.to_string())
            .chain((1..=JOINTS).map(|j| JointColumn::E.name(j)))
            .chain((1..=JOINTS).map(|j| JointColumn::Saturated.name(j)))
            .collect()
    }

    /// The next row, in time order ([`OutageScan::columns`]' values).
    pub fn row(&mut self, values: &[f64]) {
        let t = values[0];
        let e = &values[1..1 + JOINTS];
        let saturated = &values[1 + JOINTS..1 + 2 * JOINTS];
        for (i, o) in self.outages.iter().enumerate() {
            if t < o.outage_s && t >= o.outage_s - BAND_HISTORY_S {
                for (b, e) in self.bands[i].iter_mut().zip(e) {
                    if e.is_finite() {
                        *b = b.max(BAND_FACTOR * e.abs());
                    }
                }
            }
            let found = &mut self.found[i];
            if let (Some((until, joints)), Some(peak)) = (o.peak, &mut found.peak_error_rad) {
                if t >= o.outage_s && t <= until {
                    for (j, e) in e.iter().enumerate() {
                        if joints & (1 << j) != 0 {
                            *peak = peak.max(e.abs());
                        }
                    }
                }
            }
            if t < o.back_s || found.tracking_at_s.is_some() {
                continue;
            }
            let band = &self.bands[i];
            let tracks = (0..JOINTS).all(|j| saturated[j] == 0.0 && e[j].abs() <= band[j]);
            let candidate = &mut self.candidates[i];
            match (tracks, *candidate) {
                (false, _) => *candidate = None,
                (true, None) => *candidate = Some(t),
                (true, Some(c)) if t - c >= TRACKING_WINDOW_S => found.tracking_at_s = Some(c),
                (true, Some(_)) => {}
            }
        }
    }

    /// What was found of each outage, in the order given.
    pub fn finish(self) -> Vec<Recovery> {
        self.found
    }

    /// Each joint's band for outage `i` so far.
    pub fn bands(&self, i: usize) -> [f64; JOINTS] {
        self.bands[i]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scan(rows: &[(f64, f64, bool)], outage: Outage) -> (OutageScan, Recovery) {
        let mut scan = OutageScan::new(vec![outage]);
        for &(t, e, sat) in rows {
            let sat = f64::from(u8::from(sat));
            scan.row(&[t, e, e, e, sat, sat, sat]);
        }
        let found = scan.clone().finish()[0];
        (scan, found)
    }

    #[test]
    fn tracking_is_back_only_after_a_whole_clean_window() {
        // 1 kHz: clean to 1 s, an outage to 1.2 s, a limit cycle to 1.5 s, clean after.
        let rows: Vec<(f64, f64, bool)> = (0..3000)
            .map(|k| {
                let t = k as f64 * 1e-3;
                match t {
                    t if t < 1.0 => (t, 1e-5, false),
                    t if t < 1.2 => (t, 1e-3, false),
                    t if t < 1.5 => (t, 5e-3, k % 2 == 0),
                    _ => (t, 1e-5, false),
                }
            })
            .collect();
        let outage = Outage {
            outage_s: 1.0,
            back_s: 1.2,
            peak: Some((1.7, 0b010)),
        };
        let (s, found) = scan(&rows, outage);
        assert_eq!(s.bands(0), [4e-5; JOINTS]);
        let back = found.tracking_at_s.expect("recovers");
        assert!((back - 1.5).abs() < 1e-9, "{back}");
        assert_eq!(found.peak_error_rad, Some(5e-3));
        // A run that ends in the limit cycle never recovers, whatever commands did.
        assert_eq!(scan(&rows[..1400], outage).1.tracking_at_s, None);
        assert_eq!(
            OutageScan::columns()[..3],
            ["t_s".to_string(), "e1_rad".into(), "e2_rad".into()]
        );
    }
}
