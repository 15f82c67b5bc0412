//! Which iceoryx2 calls of the hot path allocate: measured with a counting allocator on a
//! real (in-process) pair of ports of this stack's services.

use shared_types::alloc_count::{thread_allocations as allocations, CountingAllocator};
use shared_types::messages::{JointCommand, PlantSample};
use shared_types::services::{self, Role, ServiceNames};
use std::time::Duration;

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

fn per_call(n: u64, mut f: impl FnMut()) -> f64 {
    let before = allocations();
    for _ in 0..n {
        f();
    }
    (allocations() - before) as f64 / n as f64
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
    let send_only = per_call(4, || {
        cmd_pub.send_copy(JointCommand::default()).expect("send");
    });
    let receive_only = per_call(4, || {
        let _ = cmd_sub.receive().expect("receive");
    });
    let receive_empty = per_call(n, || {
        let _ = subscriber.receive().expect("receive");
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
    eprintln!(
        "allocations per call: loan+send+receive {loan_send}, send_copy+receive {send_copy}, send {send_only}, receive {receive_only}, empty receive {receive_empty}, notify+timed_wait {notify_wait}, try_wait {try_wait}"
    );
}
