//! An external reference as the plant holds it (`trajectory.reference = "service"` or
//! `"file"`): the point in force, the points waiting for their cycle, and a ring that hands
//! each applied point to the writer thread for `references.csv`. Points come from another
//! process, so each is judged before it is held; nothing here allocates after it is made.

use crate::trace_rows::{TraceReader, TraceRows, WhenFull};
use shared_types::config::ReferenceSource;
use shared_types::messages::{Desired, ReferencePoint};
use shared_types::run_dir::ReferenceFigures;
use shared_types::JOINTS;
use std::collections::VecDeque;

/// Points a live reference may have waiting for their cycle: a publisher may work this far
/// ahead (a second at 10 kHz if it sends a point per cycle).
pub const REFERENCE_QUEUE: usize = 1 << 14;

/// Applied points the ring to the writer holds: it takes them every few milliseconds, and a
/// publisher works a point or a few per cycle.
pub const REFERENCE_RING: usize = 1 << 16;

/// The external reference of a session.
#[derive(Debug, Clone)]
pub struct ExternalReference {
    current: Desired,
    pending: VecDeque<ReferencePoint>,
    /// The live queue's room; a file's points are all waiting from the start.
    room: usize,
    /// The last point held or applied: a later one may not come before it.
    last_from_cycle: Option<u64>,
    applied: TraceRows<ReferencePoint>,
    figures: ReferenceFigures,
}

impl ExternalReference {
    /// A reference fed while the session runs, holding `start` (at rest) until its first
    /// point applies.
    pub fn live(start: [f64; JOINTS], when_full: WhenFull) -> Self {
        Self::new(start, VecDeque::with_capacity(REFERENCE_QUEUE), when_full)
    }

    /// A reference of recorded points (already checked: in order, finite).
    pub fn recorded(
        start: [f64; JOINTS],
        points: Vec<ReferencePoint>,
        when_full: WhenFull,
    ) -> Self {
        let mut r = Self::new(start, VecDeque::from(points), when_full);
        r.figures.source = ReferenceSource::File;
        r.room = r.pending.len();
        r.last_from_cycle = r.pending.back().map(|p| p.from_cycle);
        r
    }

    fn new(start: [f64; JOINTS], pending: VecDeque<ReferencePoint>, when_full: WhenFull) -> Self {
        Self {
            current: Desired {
                q_rad: start,
                qd_rad_s: [0.0; JOINTS],
            },
            room: REFERENCE_QUEUE,
            pending,
            last_from_cycle: None,
            applied: TraceRows::ring(REFERENCE_RING, when_full),
            figures: ReferenceFigures {
                source: ReferenceSource::Service,
                ..Default::default()
            },
        }
    }

    /// A point received while cycle `k` is next: held until its cycle, or refused and
    /// counted (for a cycle run already, another joint count, a non-finite value, not after
    /// the last point held, or no room). Points go strictly forward, as a reference file's do.
    #[inline]
    pub fn offer(&mut self, p: &ReferencePoint, k: u64) {
        let f = &mut self.figures;
        if p.joints as usize != JOINTS {
            f.refused_wrong_joints += 1;
        } else if !p.is_finite() {
            f.refused_not_finite += 1;
        } else if p.from_cycle < k {
            f.refused_past += 1;
        } else if self
            .last_from_cycle
            .is_some_and(|last| p.from_cycle <= last)
        {
            f.refused_out_of_order += 1;
        } else if self.pending.len() >= self.room {
            f.refused_queue_full += 1;
        } else {
            self.last_from_cycle = Some(p.from_cycle);
            self.pending.push_back(*p);
        }
    }

    /// Cycle `k` begins: every waiting point of a cycle up to `k` applies, in order (the
    /// last one is in force), and goes to the writer.
    #[inline]
    pub fn apply(&mut self, k: u64) {
        while self.pending.front().is_some_and(|p| p.from_cycle <= k) {
            if let Some(p) = self.pending.pop_front() {
                self.current = p.desired();
                self.figures.applied += 1;
                self.applied.push(p);
            }
        }
    }

    /// The desired state in force.
    #[inline]
    pub fn current(&self) -> Desired {
        self.current
    }

    /// What became of the points so far.
    pub fn figures(&self) -> ReferenceFigures {
        ReferenceFigures {
            pending_at_end: self.pending.len() as u64,
            rows_dropped: self.applied.dropped(),
            ..self.figures
        }
    }

    /// The applied points as the writer thread reads them.
    pub fn reader(&self) -> TraceReader<ReferencePoint> {
        self.applied.reader()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(k: u64, q: f64) -> ReferencePoint {
        ReferencePoint {
            from_cycle: k,
            q_desired_rad: [q; JOINTS],
            qd_desired_rad_s: [0.5; JOINTS],
            joints: JOINTS as u32,
            reserved: 0,
        }
    }

    #[test]
    fn points_apply_at_their_cycle_and_bad_ones_are_counted() {
        let mut r = ExternalReference::live([0.1; JOINTS], WhenFull::Drop);
        let mut reader = r.reader();
        assert_eq!(r.current().q_rad, [0.1; JOINTS]);
        assert_eq!(r.current().qd_rad_s, [0.0; JOINTS]);
        r.offer(&point(5, 1.0), 3);
        r.offer(&point(5, 2.0), 3);
        r.offer(&point(2, 9.0), 3);
        r.offer(&point(4, 9.0), 3);
        r.offer(
            &ReferencePoint {
                joints: 4,
                ..point(9, 9.0)
            },
            3,
        );
        let mut nan = point(9, 9.0);
        nan.qd_desired_rad_s[2] = f64::NAN;
        r.offer(&nan, 3);
        r.apply(4);
        assert_eq!(r.current().q_rad, [0.1; JOINTS]);
        r.apply(5);
        assert_eq!(
            r.current().q_rad,
            [1.0; JOINTS],
            "the first of two for one cycle: the second is not after it"
        );
        let f = r.figures();
        assert_eq!(
            (
                f.applied,
                f.refused_past,
                f.refused_out_of_order,
                f.refused_wrong_joints,
                f.refused_not_finite
            ),
            (1, 1, 2, 1, 1)
        );
        let mut written = Vec::new();
        reader
            .take(|p| {
                written.push(p.from_cycle);
                Ok::<(), ()>(())
            })
            .expect("taken");
        assert_eq!(written, [5]);
    }

    #[test]
    fn a_recorded_reference_applies_as_the_live_one_did() {
        let mut r = ExternalReference::recorded(
            [0.0; JOINTS],
            vec![point(0, 1.0), point(10, 2.0)],
            WhenFull::Drop,
        );
        r.apply(0);
        assert_eq!(r.current().q_rad, [1.0; JOINTS]);
        r.apply(9);
        assert_eq!(r.current().q_rad, [1.0; JOINTS]);
        r.apply(10);
        assert_eq!(r.current().q_rad, [2.0; JOINTS]);
        assert_eq!(r.figures().pending_at_end, 0);
    }
}
