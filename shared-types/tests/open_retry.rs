//! Opening a session's services waits only for what can heal: a service that does not exist
//! yet is waited for, one that exists but does not match fails at once and says why (it was
//! retried until the open timeout: a controller with a mismatched type hung for 30 s).

use iceoryx2::prelude::*;
use shared_types::services::{self, Role, ServiceNames};
use std::time::{Duration, Instant};

#[test]
fn a_mismatched_service_fails_at_once_and_a_missing_one_is_waited_for() {
    let names = ServiceNames::new(&format!("openretry{}", std::process::id()));
    let node = services::create_node("open-retry").expect("node");
    // Another payload type under the session's state service name.
    let name: ServiceName = names.state().as_str().try_into().expect("name");
    let _wrong = node
        .service_builder(&name)
        .publish_subscribe::<u64>()
        .create()
        .expect("create the mismatched service");
    let start = Instant::now();
    let err = services::state_service(&node, &names, Role::Open(Duration::from_secs(20)))
        .expect_err("a mismatched service must not open");
    assert!(
        start.elapsed() < Duration::from_secs(2),
        "took {:?}: retried what cannot heal",
        start.elapsed()
    );
    assert!(err.to_string().contains("Incompatible"), "{err}");
    // A service nobody created is waited for, to the timeout.
    let start = Instant::now();
    let missing = services::command_service(&node, &names, Role::Open(Duration::from_millis(300)));
    assert!(missing.is_err());
    assert!(
        start.elapsed() >= Duration::from_millis(300),
        "gave up early"
    );
}
