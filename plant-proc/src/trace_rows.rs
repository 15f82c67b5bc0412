//! The per-sample trace in memory, shared with the thread that writes it to disk while the
//! session runs, so that a plant that dies (SIGKILL, SIGSEGV) leaves its rows up to shortly
//! before. The loop only writes the next preallocated slot and publishes it with one atomic
//! store: no allocation, lock or I/O; the writer reads only published rows (single producer,
//! single consumer). The slots are a ring: a row's slot is written again once the writer has
//! taken it, so the plant's memory does not grow with the length of the session. When the
//! ring is full, a lockstep loop waits for the writer (the trace stays whole) and a real-time
//! one drops the row and counts it (the loop never waits on the disk).

use crate::row::TraceRow;
use std::cell::UnsafeCell;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;

struct Shared<T> {
    slots: Box<[UnsafeCell<T>]>,
    /// Rows published so far; row n sits in slot n % slots.len().
    len: AtomicUsize,
    /// Rows the reader has taken: their slots may be written again.
    taken: AtomicUsize,
    /// Whether a reader is taking rows, so that a full ring empties: only then does a
    /// waiting loop wait.
    reading: AtomicBool,
}

// SAFETY: the one writer (`TraceRows`, not shared: its Clone copies) writes only the slot of
// row `len`, and only while `len - taken < slots`, so never a slot of the rows taken..len
// that the reader may be reading; it then publishes the row with a Release store. The one
// reader (`TraceReader`, not Clone) reads only rows below an Acquire load of `len` and at or
// above `taken`, and moves `taken` past them with a Release store once it has read them.
unsafe impl<T: Send> Sync for Shared<T> {}
// SAFETY: the rows are plain data (Copy); see Sync.
unsafe impl<T: Send> Send for Shared<T> {}

/// What the loop does with a row when the ring is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WhenFull {
    /// Waits for the writer to take rows (lockstep: the trace stays whole).
    Wait,
    /// Drops the row and counts it (real time: the loop never waits on the disk).
    Drop,
}

/// The trace rows of one session, in preallocated slots: the writer side. Any plain record
/// passes the same way (the plant's timing faults, `T` = a cycle and its timing).
pub struct TraceRows<T = TraceRow> {
    shared: Arc<Shared<T>>,
    when_full: WhenFull,
    /// Rows dropped because the ring was full.
    dropped: u64,
}

/// The reading side, for the thread that writes the rows out.
pub struct TraceReader<T = TraceRow> {
    shared: Arc<Shared<T>>,
}

impl<T: Copy + Default> TraceRows<T> {
    /// Room for `capacity` rows that are never written over: the whole trace of a session of
    /// at most `capacity` rows stays readable ([`TraceRows::as_slice`]).
    pub fn with_capacity(capacity: usize) -> Self {
        Self::ring(capacity, WhenFull::Drop)
    }

    /// A ring of `slots` rows (at least one), each written now: a first touch of a page in
    /// the loop is a page fault, and on a VM the host may take milliseconds to back it.
    pub fn ring(slots: usize, when_full: WhenFull) -> Self {
        let slots = (0..slots.max(1))
            .map(|_| UnsafeCell::new(T::default()))
            .collect();
        Self {
            shared: Arc::new(Shared {
                slots,
                len: AtomicUsize::new(0),
                taken: AtomicUsize::new(0),
                reading: AtomicBool::new(false),
            }),
            when_full,
            dropped: 0,
        }
    }

    /// Appends a row and publishes it; false (and the row counted as dropped) when the ring
    /// is full and the loop may not wait, or nobody empties it.
    #[inline]
    pub fn push(&mut self, row: T) -> bool {
        let shared = &*self.shared;
        let len = shared.len.load(Ordering::Relaxed);
        let slots = shared.slots.len();
        let full = || len - shared.taken.load(Ordering::Acquire) >= slots;
        if full() {
            if self.when_full == WhenFull::Wait {
                while full() && shared.reading.load(Ordering::Acquire) {
                    std::thread::yield_now();
                }
            }
            if full() {
                self.dropped += 1;
                return false;
            }
        }
        // SAFETY: only this writer writes, and only the slot of the unpublished row `len`,
        // which no row the reader may still read shares (see Shared).
        unsafe { *shared.slots[len % slots].get() = row };
        shared.len.store(len + 1, Ordering::Release);
        true
    }

    /// Every row recorded so far, while none has been written over (the ring has not
    /// wrapped); `None` after.
    pub fn as_slice(&self) -> Option<&[T]> {
        let len = self.shared.len.load(Ordering::Acquire);
        let slots = &self.shared.slots;
        (len <= slots.len()).then(|| {
            // SAFETY: UnsafeCell<T> has T's layout, and rows below `len` are not written
            // again while the ring has not wrapped (this writer is the only one).
            unsafe { std::slice::from_raw_parts(slots.as_ptr().cast::<T>(), len) }
        })
    }

    /// What the loop does with a row when the ring is full.
    pub fn when_full(&self) -> WhenFull {
        self.when_full
    }

    /// Rows dropped because the ring was full.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// The reading side, for the thread that writes the rows out; one per trace. While it
    /// lives, a full lockstep ring waits for it.
    pub fn reader(&self) -> TraceReader<T> {
        self.shared.reading.store(true, Ordering::Release);
        TraceReader {
            shared: Arc::clone(&self.shared),
        }
    }
}

/// Rows taken between two moves of `taken`, so a waiting loop goes on within a pass.
const TAKE_BATCH: usize = 256;

impl<T> TraceReader<T> {
    /// Hands every published row not yet taken to `each`, in order, and frees their slots;
    /// the number of rows taken. It stops at the first error, with that row not taken.
    pub fn take<E>(&mut self, mut each: impl FnMut(&T) -> Result<(), E>) -> Result<usize, E> {
        let shared = &*self.shared;
        let len = shared.len.load(Ordering::Acquire);
        let from = shared.taken.load(Ordering::Relaxed);
        let slots = shared.slots.len();
        let mut batch = 0;
        for n in from..len {
            // SAFETY: row n is published (n < len) and not yet taken, so its slot is not
            // written until `taken` passes it (see Shared).
            each(unsafe { &*shared.slots[n % slots].get() })?;
            batch += 1;
            if batch == TAKE_BATCH {
                shared.taken.store(n + 1, Ordering::Release);
                batch = 0;
            }
        }
        shared.taken.store(len, Ordering::Release);
        Ok(len - from)
    }

    /// Whether the ring holds more than half its slots of rows not yet taken.
    pub fn filling(&self) -> bool {
        let shared = &*self.shared;
        let waiting = shared.len.load(Ordering::Acquire) - shared.taken.load(Ordering::Relaxed);
        2 * waiting > shared.slots.len()
    }
}

impl<T> Drop for TraceReader<T> {
    /// Nobody empties the ring any more: a waiting loop stops waiting.
    fn drop(&mut self) {
        self.shared.reading.store(false, Ordering::Release);
    }
}

impl<T: Copy + Default> Clone for TraceRows<T> {
    /// A copy with its own slots, so that each copy keeps a single writer: the rows not yet
    /// written over, and the count of those dropped.
    fn clone(&self) -> Self {
        let mut copy = Self::ring(self.shared.slots.len(), self.when_full);
        let len = self.shared.len.load(Ordering::Acquire);
        let slots = self.shared.slots.len();
        for n in len.saturating_sub(slots)..len {
            // SAFETY: this writer is the only one; a row still in its slot is not changing.
            let row = unsafe { *self.shared.slots[n % slots].get() };
            copy.push(row);
        }
        copy.dropped = self.dropped;
        copy
    }
}

impl<T> std::fmt::Debug for TraceRows<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TraceRows")
            .field("len", &self.shared.len.load(Ordering::Acquire))
            .field("slots", &self.shared.slots.len())
            .field("dropped", &self.dropped)
            .finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(k: u64) -> TraceRow {
        let mut row = TraceRow::default();
        row.sample.cycle = k;
        row
    }

    fn taken(reader: &mut TraceReader) -> Vec<u64> {
        let mut out = Vec::new();
        reader
            .take(|r| {
                out.push(r.sample.cycle);
                Ok::<(), ()>(())
            })
            .expect("no error");
        out
    }

    #[test]
    fn publishes_rows_in_order_up_to_capacity_and_clones_apart() {
        let mut t = TraceRows::with_capacity(3);
        let mut reader = t.reader();
        assert_eq!(t.as_slice().map(<[TraceRow]>::len), Some(0));
        for k in 0..3u64 {
            assert!(t.push(row(k)));
        }
        assert!(!t.push(row(3)), "full, and nobody took a row");
        assert_eq!(t.dropped(), 1);
        let copy = t.clone();
        assert_eq!(copy.as_slice(), t.as_slice());
        assert!(!Arc::ptr_eq(&copy.shared, &t.shared));
        assert_eq!(taken(&mut reader), [0, 1, 2]);
        assert!(taken(&mut reader).is_empty());
    }

    #[test]
    fn a_ring_reuses_taken_slots_and_a_real_time_one_drops_when_full() {
        let mut t = TraceRows::ring(4, WhenFull::Drop);
        let mut reader = t.reader();
        let mut seen = Vec::new();
        for k in 0..10u64 {
            assert!(t.push(row(k)));
            if k % 3 == 2 {
                seen.extend(taken(&mut reader));
            }
        }
        seen.extend(taken(&mut reader));
        assert_eq!(seen, (0..10).collect::<Vec<_>>());
        assert_eq!(t.as_slice(), None, "wrapped");
        for k in 10..16u64 {
            t.push(row(k));
        }
        assert_eq!(t.dropped(), 2);
        assert_eq!(taken(&mut reader), [10, 11, 12, 13]);
    }

    #[test]
    fn a_lockstep_ring_waits_for_its_reader_and_keeps_every_row() {
        let mut t = TraceRows::ring(8, WhenFull::Wait);
        let mut reader = t.reader();
        let done = Arc::new(AtomicBool::new(false));
        let thread = {
            let done = Arc::clone(&done);
            std::thread::spawn(move || {
                let mut all = Vec::new();
                loop {
                    let last = done.load(Ordering::Acquire);
                    all.extend(taken(&mut reader));
                    if last {
                        return all;
                    }
                    std::thread::sleep(std::time::Duration::from_micros(50));
                }
            })
        };
        for k in 0..10_000u64 {
            assert!(t.push(row(k)));
        }
        done.store(true, Ordering::Release);
        let all = thread.join().expect("reader");
        assert_eq!(all, (0..10_000).collect::<Vec<_>>());
        assert_eq!(t.dropped(), 0);
        // With the reader gone a full ring no longer waits: it drops.
        for k in 0..9u64 {
            t.push(row(k));
        }
        assert_eq!(t.dropped(), 1);
    }
}
