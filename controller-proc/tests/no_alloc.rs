//! The controllers' per-sample update allocates nothing: a counting global allocator sees no
//! allocation across thousands of updates of every controller kind.

use controller_proc::{JointController, JointSample};
use shared_types::alloc_count::{thread_allocations as allocations, CountingAllocator};
use shared_types::config::ControllerKind;
use shared_types::SessionConfig;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

#[test]
fn update_allocates_nothing() {
    for kind in [
        ControllerKind::Nafc,
        ControllerKind::Rnc,
        ControllerKind::None,
    ] {
        let mut cfg = SessionConfig::default();
        cfg.controller.kind = kind;
        let mut controllers: Vec<JointController> = (0..3)
            .map(|j| JointController::from_config(&cfg, j))
            .collect();
        let before = allocations();
        let mut sum = 0.0;
        for k in 0..10_000u32 {
            let t = k as f64 * 1e-3;
            for c in controllers.iter_mut() {
                // Small errors, then large ones that saturate: both paths.
                let q = if k % 100 < 50 { 1e-5 } else { -2.0 };
                let out = c.update(&JointSample {
                    t_s: t,
                    q_rad: q,
                    qd_rad_s: 0.1,
                    ia_a: 1.0,
                    // The shape guard's branch too.
                    recovering: k % 1000 >= 500,
                    reference: None,
                });
                sum += out.voltage_v;
            }
        }
        let after = allocations();
        assert!(sum.is_finite());
        assert_eq!(
            after - before,
            0,
            "{kind:?}: {} allocations in 30,000 updates",
            after - before
        );
    }
}
