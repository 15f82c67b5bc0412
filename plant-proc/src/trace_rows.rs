//! The per-sample trace in memory, shared with the thread that writes it to disk while the
//! session runs, so that a plant that dies (SIGKILL, SIGSEGV) leaves its rows up to shortly
//! before. The loop only writes the next preallocated row and publishes it with one atomic
//! store: no allocation, lock or I/O; the writer reads only published rows (single producer,
//! single consumer).

use crate::row::TraceRow;
use std::cell::UnsafeCell;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

struct Shared {
    rows: Box<[UnsafeCell<TraceRow>]>,
    /// Rows 0..len are written and never change again.
    len: AtomicUsize,
}

// SAFETY: the one writer (`TraceRows`, not shared: its Clone copies) writes only the row at
// `len` and then publishes it with a Release store; readers read only rows below an Acquire
// load of `len`, which are never written again.
unsafe impl Sync for Shared {}
// SAFETY: TraceRow is plain data; see Sync.
unsafe impl Send for Shared {}

/// The trace rows of one session, preallocated: the writer side.
pub struct TraceRows {
    shared: Arc<Shared>,
}

/// A read-only view of a session's published trace rows, for another thread.
#[derive(Clone)]
pub struct TraceReader {
    shared: Arc<Shared>,
}

impl TraceRows {
    /// Room for `capacity` rows, every one written now: a first touch of a page in the loop
    /// is a page fault, and on a VM the host may take milliseconds to back it.
    pub fn with_capacity(capacity: usize) -> Self {
        let rows = (0..capacity)
            .map(|_| UnsafeCell::new(TraceRow::default()))
            .collect();
        Self {
            shared: Arc::new(Shared {
                rows,
                len: AtomicUsize::new(0),
            }),
        }
    }

    /// Appends a row and publishes it; false (and nothing recorded) when full.
    #[inline]
    pub fn push(&mut self, row: TraceRow) -> bool {
        let len = self.shared.len.load(Ordering::Relaxed);
        let Some(slot) = self.shared.rows.get(len) else {
            return false;
        };
        // SAFETY: only this writer writes, and only the unpublished row at `len`.
        unsafe { *slot.get() = row };
        self.shared.len.store(len + 1, Ordering::Release);
        true
    }

    /// The rows recorded so far.
    pub fn as_slice(&self) -> &[TraceRow] {
        published(&self.shared)
    }

    /// A view for the thread that writes the rows out.
    pub fn reader(&self) -> TraceReader {
        TraceReader {
            shared: Arc::clone(&self.shared),
        }
    }
}

impl TraceReader {
    /// The rows published so far; they never change.
    pub fn rows(&self) -> &[TraceRow] {
        published(&self.shared)
    }
}

fn published(shared: &Shared) -> &[TraceRow] {
    let len = shared.len.load(Ordering::Acquire);
    let rows = &shared.rows[..len];
    // SAFETY: UnsafeCell<T> has T's layout, and rows below `len` are never written again.
    unsafe { std::slice::from_raw_parts(rows.as_ptr().cast::<TraceRow>(), len) }
}

impl Clone for TraceRows {
    /// A copy with its own storage, so that each copy keeps a single writer.
    fn clone(&self) -> Self {
        let mut copy = Self::with_capacity(self.shared.rows.len());
        for r in self.as_slice() {
            copy.push(*r);
        }
        copy
    }
}

impl std::fmt::Debug for TraceRows {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TraceRows")
            .field("len", &self.as_slice().len())
            .field("capacity", &self.shared.rows.len())
            .finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn publishes_rows_in_order_up_to_capacity_and_clones_apart() {
        let mut t = TraceRows::with_capacity(3);
        let reader = t.reader();
        assert!(reader.rows().is_empty());
        for k in 0..3u64 {
            let mut row = TraceRow::default();
            row.sample.cycle = k;
            assert!(t.push(row));
        }
        assert!(!t.push(TraceRow::default()), "full");
        let cycles: Vec<u64> = reader.rows().iter().map(|r| r.sample.cycle).collect();
        assert_eq!(cycles, [0, 1, 2]);
        let copy = t.clone();
        assert_eq!(copy.as_slice(), t.as_slice());
        assert!(!Arc::ptr_eq(&copy.shared, &t.shared));
    }
}
