//! The plant's control period allocates nothing: a counting global allocator sees no
//! allocation across a whole session of `advance` and `measure`, faults included.

use plant_proc::session::{AppliedCommand, PlantSession};
use shared_types::alloc_count::{thread_allocations as allocations, CountingAllocator};
use shared_types::SessionConfig;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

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
    let before = allocations();
    while !session.is_done() {
        let s = session.measure();
        assert!(s.t_s.is_finite());
        session.advance(&command).expect("finite");
    }
    let after = allocations();
    assert_eq!(
        after - before,
        0,
        "{} allocations in {} periods",
        after - before,
        session.cycles()
    );
    assert_eq!(
        session.trace().expect("whole").len() as u64,
        session.cycles() + 1
    );
}
