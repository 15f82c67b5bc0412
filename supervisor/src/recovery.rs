//! When a joint tracks again after an outage: the figure "recovered" stands for.
//!
//! Commands coming back is not recovery: after an outage the NAFC can fall into its +/-40 V
//! limit cycle and answer every period without tracking. Here tracking is back at the first
//! sample from which, for [`TRACKING_WINDOW_S`], no joint saturates and every joint's |e|
//! stays within its band: [`BAND_FACTOR`] times its own worst error over the
//! [`BAND_HISTORY_S`] before the outage (at least [`BAND_FLOOR_RAD`]), i.e. near what the
//! same run did while it was clean.

use crate::trace::Trace;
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

/// The trace columns the figure needs.
pub struct Tracking<'a> {
    t_s: &'a [f64],
    error_rad: [&'a [f64]; JOINTS],
    saturated: [&'a [f64]; JOINTS],
}

impl<'a> Tracking<'a> {
    /// The columns of `trace`, if it has them all.
    pub fn new(trace: &'a Trace) -> Option<Self> {
        let col = |name: String| trace.column(&name);
        let mut error_rad = [&[][..]; JOINTS];
        let mut saturated = [&[][..]; JOINTS];
        for j in 0..JOINTS {
            error_rad[j] = col(JointColumn::E.name(j + 1))?;
            saturated[j] = col(JointColumn::Saturated.name(j + 1))?;
        }
        Some(Self {
            t_s: trace.column(TIME_COLUMN)?,
            error_rad,
            saturated,
        })
    }

    /// Each joint's band for an outage that started at `outage_s`.
    pub fn bands(&self, outage_s: f64) -> [f64; JOINTS] {
        let mut band = [BAND_FLOOR_RAD; JOINTS];
        for (i, t) in self.t_s.iter().enumerate() {
            if *t >= outage_s {
                break;
            }
            if *t >= outage_s - BAND_HISTORY_S {
                for (j, b) in band.iter_mut().enumerate() {
                    let e = self.error_rad[j][i].abs();
                    if e.is_finite() {
                        *b = b.max(BAND_FACTOR * e);
                    }
                }
            }
        }
        band
    }

    /// The first sample time at or after `from_s` from which every joint tracks (within
    /// `bands`, unsaturated) for [`TRACKING_WINDOW_S`]; `None` when that never happens
    /// before the run ends.
    pub fn back_at(&self, from_s: f64, bands: &[f64; JOINTS]) -> Option<f64> {
        let mut candidate: Option<f64> = None;
        for (i, t) in self.t_s.iter().enumerate() {
            if *t < from_s {
                continue;
            }
            let tracks = (0..JOINTS)
                .all(|j| self.saturated[j][i] == 0.0 && self.error_rad[j][i].abs() <= bands[j]);
            match (tracks, candidate) {
                (false, _) => candidate = None,
                (true, None) => candidate = Some(*t),
                (true, Some(c)) if *t - c >= TRACKING_WINDOW_S => return Some(c),
                (true, Some(_)) => {}
            }
        }
        None
    }

    /// [`Self::back_at`] after an outage from `outage_s` to `back_s`.
    pub fn recovered_at(&self, outage_s: f64, back_s: f64) -> Option<f64> {
        self.back_at(back_s, &self.bands(outage_s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trace(rows: &[(f64, f64, bool)]) -> Trace {
        let mut columns = vec![(
            TIME_COLUMN.to_string(),
            rows.iter().map(|r| r.0).collect::<Vec<f64>>(),
        )];
        for j in 1..=JOINTS {
            columns.push((JointColumn::E.name(j), rows.iter().map(|r| r.1).collect()));
            columns.push((
                JointColumn::Saturated.name(j),
                rows.iter().map(|r| f64::from(u8::from(r.2))).collect(),
            ));
        }
        Trace::from_columns(columns).expect("columns of one length")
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
        let tr = trace(&rows);
        let tracking = Tracking::new(&tr).expect("columns");
        assert_eq!(tracking.bands(1.0), [4e-5; JOINTS]);
        let back = tracking.recovered_at(1.0, 1.2).expect("recovers");
        assert!((back - 1.5).abs() < 1e-9, "{back}");
        // A run that ends in the limit cycle never recovers, whatever commands did.
        let tr = trace(&rows[..1400]);
        assert_eq!(
            Tracking::new(&tr).expect("columns").recovered_at(1.0, 1.2),
            None
        );
    }
}
