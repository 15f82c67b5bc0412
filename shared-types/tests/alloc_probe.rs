//! Which iceoryx2 calls of the hot path allocate: measured with a counting allocator on a
//! real (in-process) pair of ports of this stack's services. The loops' allocation checks rest
//! on these figures (a run's `loop_allocations` must equal its `iceoryx2_loans`), so a change
//! in iceoryx2 that makes another call allocate, or stops the one known allocation, fails here.

use shared_types::alloc_count::{thread_allocations as allocations, CountingAllocator};
use shared_types::messages::{JointCommand, PlantSample};
use shared_types::services::{self, Role, ServiceNames};
use std::time::Duration;

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

/// Allocations of `n` calls of `f` in steady state, and `n`. One call is made before counting:
/// on it iceoryx2 opens the connection to a new peer (19 allocations more for a first send, 87
/// for a first notification, measured here), which the loops do before their first cycle.
fn per_call(n: u64, mut f: impl FnMut()) -> (u64, u64) {
    f();
    let before = allocations();
    for _ in 0..n {
        f();
    }
    (allocations() - before, n)
}

#[test]
fn hot_path_calls_allocation_count() {
    let names = ServiceNames::new(&format!("probe{}", std::process::id()));
    let node = services::create_node("alloc-probe").expect("node");
    let state = services::state_service(&node, &names, Role::Create).expect("state");
    let command = services::command_service(&node, &names, Role::Create).expect("command");
    let ev = services::event_service(&node, &names.state_event(), Role::Create).expect("event");
    let publisher = services::publisher(&state).expect("pub");
    let subscriber = services::subscriber(&state).expect("sub");
    let cmd_pub = services::publisher(&command).expect("pub");
    let cmd_sub = services::subscriber(&command).expect("sub");
    let notifier = services::notifier(&ev).expect("notifier");
    let listener = services::listener(&ev).expect("listener");
    let n = 2000;
    let loan_send = per_call(n, || {
        let s = publisher.loan_uninit().expect("loan");
        s.write_payload(PlantSample::default())
            .send()
            .expect("send");
        let _ = subscriber.receive().expect("receive");
    });
    let send_copy = per_call(n, || {
        cmd_pub.send_copy(JointCommand::default()).expect("send");
        let _ = cmd_sub.receive().expect("receive");
    });
    // Within the command buffer (32), so every receive below finds a sample.
    let send_only = per_call(4, || {
        cmd_pub.send_copy(JointCommand::default()).expect("send");
    });
    let receive_only = per_call(4, || {
        assert!(cmd_sub.receive().expect("receive").is_some());
    });
    let receive_empty = per_call(n, || {
        assert!(subscriber.receive().expect("receive").is_none());
    });
    let notify_wait = per_call(n, || {
        notifier.notify().expect("notify");
        listener
            .timed_wait(|_| {}, Duration::from_millis(1))
            .expect("wait");
    });
    let try_wait = per_call(n, || {
        listener.try_wait(|_| {}).expect("wait");
    });
    let measured = [
        // `Publisher::loan_uninit` creates one `Rc` per loaned sample (iceoryx2 0.10,
        // sample_mut_uninit.rs); `send_copy` loans too.
        ("loan+send+receive", loan_send, 1),
        ("send_copy+receive", send_copy, 1),
        ("send_copy", send_only, 1),
        // Receiving, and the event listener the loops wait on, allocate nothing.
        ("receive", receive_only, 0),
        ("empty receive", receive_empty, 0),
        ("notify+timed_wait", notify_wait, 0),
        ("try_wait", try_wait, 0),
    ];
    let report: Vec<String> = measured
        .iter()
        .map(|(name, (allocs, calls), _)| format!("{name} {allocs} in {calls}"))
        .collect();
    eprintln!("allocations: {}", report.join(", "));
    for (name, (allocs, calls), per) in measured {
        assert_eq!(allocs, per * calls, "{name}: {}", report.join(", "));
    }
}
