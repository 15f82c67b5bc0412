//! A session's timing faults (`timing.csv`) as the loop records them, without a slot per
//! cycle: the cycles still open to a late command sit in a window, and each one that leaves
//! it other than nominal goes through a ring to the writer thread, so the plant's memory does
//! not grow with the session (two bytes a cycle held 72 MB an hour at 10 kHz).

use crate::trace_rows::{TraceReader, TraceRows, WhenFull};
use shared_types::timing::CycleTiming;

/// Cycles open to a late command (or a rejoin's update): 6.5 s at 10 kHz. A command for an
/// older cycle changes nothing the file records.
pub const TIMING_WINDOW_CYCLES: usize = 1 << 16;

/// Faults the ring holds for the writer; it takes them every few milliseconds.
pub const TIMING_RING_FAULTS: usize = 1 << 16;

/// A cycle and its timing, as the writer receives it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TimedCycle {
    /// The cycle.
    pub cycle: u64,
    /// What happened in it (never [`CycleTiming::NOMINAL`]).
    pub timing: CycleTiming,
}

/// The open cycles' timing and the ring of the closed ones' faults.
#[derive(Debug, Clone)]
pub struct TimingLog {
    window: Box<[CycleTiming]>,
    /// Cycles below this have left the window.
    closed: u64,
    faults: TraceRows<TimedCycle>,
}

impl TimingLog {
    /// A log whose full ring makes a lockstep loop wait for the writer and a real-time one
    /// drop the fault ([`TimingLog::dropped`]), as the trace's ring does.
    pub fn new(window: usize, ring: usize, when_full: WhenFull) -> Self {
        Self {
            window: vec![CycleTiming::EMPTY; window.max(1)].into_boxed_slice(),
            closed: 0,
            faults: TraceRows::ring(ring, when_full),
        }
    }

    /// Cycle `k`'s timing while it is open (at most the window behind the newest cycle
    /// begun); `None` for a cycle closed already.
    #[inline]
    pub fn at(&mut self, k: u64) -> Option<&mut CycleTiming> {
        let w = self.window.len() as u64;
        (k >= self.closed && k < self.closed + w).then(|| &mut self.window[(k % w) as usize])
    }

    /// Cycle `k` begins: the cycles a window or more behind it close.
    #[inline]
    pub fn begin(&mut self, k: u64) {
        let w = self.window.len() as u64;
        while self.closed + w <= k {
            self.close_next();
        }
    }

    /// The session ran `cycles` cycles: every one closes, and nothing after them counts.
    pub fn finish(&mut self, cycles: u64) {
        while self.closed < cycles {
            self.close_next();
        }
    }

    fn close_next(&mut self) {
        let w = self.window.len() as u64;
        let slot = &mut self.window[(self.closed % w) as usize];
        let timing = std::mem::replace(slot, CycleTiming::EMPTY);
        if timing != CycleTiming::NOMINAL {
            self.faults.push(TimedCycle {
                cycle: self.closed,
                timing,
            });
        }
        self.closed += 1;
    }

    /// The closed cycles' faults as the writer thread reads them.
    pub fn reader(&self) -> TraceReader<TimedCycle> {
        self.faults.reader()
    }

    /// Faults a real-time ring dropped because the writer had not taken the older ones.
    pub fn dropped(&self) -> u64 {
        self.faults.dropped()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn faults(reader: &mut TraceReader<TimedCycle>) -> Vec<TimedCycle> {
        let mut out = Vec::new();
        reader
            .take(|f| {
                out.push(*f);
                Ok::<(), ()>(())
            })
            .expect("no error");
        out
    }

    #[test]
    fn only_faults_leave_the_window_and_late_updates_land_while_a_cycle_is_open() {
        let mut log = TimingLog::new(4, 16, WhenFull::Drop);
        let mut reader = log.reader();
        let mut late = CycleTiming::EMPTY;
        late.set_plant_late();
        for k in 0..10u64 {
            log.begin(k);
            let t = log.at(k).expect("open");
            if k == 5 {
                *t = late;
            } else {
                *t = CycleTiming::NOMINAL;
            }
        }
        // Cycle 7 was missed by joint 2 at first, and its command came late.
        *log.at(7).expect("open") = CycleTiming::EMPTY;
        log.at(7).expect("open").set_computed(0);
        log.at(7).expect("open").set_computed(2);
        assert!(log.at(5).is_none(), "closed a window behind cycle 9");
        assert_eq!(
            faults(&mut reader),
            [TimedCycle {
                cycle: 5,
                timing: late
            }]
        );
        log.at(7).expect("open").set_computed(1);
        log.finish(9);
        assert!(faults(&mut reader).is_empty(), "cycle 9 did not run");
        // An uncomputed open cycle at the end is a fault.
        let mut log = TimingLog::new(4, 16, WhenFull::Drop);
        let mut reader = log.reader();
        log.begin(0);
        log.finish(1);
        assert_eq!(
            faults(&mut reader),
            [TimedCycle {
                cycle: 0,
                timing: CycleTiming::EMPTY
            }]
        );
    }
}
