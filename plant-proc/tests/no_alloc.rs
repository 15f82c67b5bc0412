//! The plant's control period allocates nothing: a counting global allocator sees no
//! allocation across a whole session of `advance` and `measure`, faults included.

use plant_proc::session::{AppliedCommand, PlantSession};
use shared_types::SessionConfig;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: forwarded unchanged to the system allocator.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn a_whole_session_of_periods_allocates_nothing() {
    let cfg = SessionConfig::from_toml_str(
        "duration_s = 1.0\n\
         [[fault]]\nkind = \"step_disturbance\"\njoint = \"all\"\nat_s = 0.5\nvolts = 2.0\n\
         [[fault]]\nkind = \"sensor_noise\"\njoint = 2\nq_std_rad = 1e-6\nseed = 3\n\
         [[fault]]\nkind = \"payload\"\nat_s = 0.7\nmass_kg = 2.0\n",
        "test",
    )
    .expect("valid");
    let mut session = PlantSession::new(&cfg);
    let command = AppliedCommand {
        voltage_v: [1.0, 12.0, 3.0],
        ..Default::default()
    };
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    while !session.is_done() {
        let s = session.measure();
        assert!(s.t_s.is_finite());
        session.advance(&command).expect("finite");
    }
    let after = ALLOCATIONS.load(Ordering::Relaxed);
    assert_eq!(
        after - before,
        0,
        "{} allocations in {} periods",
        after - before,
        session.cycles()
    );
    assert_eq!(session.trace().len() as u64, session.cycles() + 1);
}
