//! The supervisor's watch on the policy, with real Zenoh sessions in one process: it sees a
//! policy come, including one that was there before the watch, and go when it closes.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]

use std::time::Duration;

use blindswitch_bus::{BusOverrides, Hub, Node, RigProfile};
use blindswitch_schemas::keys::services;
use blindswitch_supervisor::liveliness::Liveliness;

fn profile(rig: &str) -> RigProfile {
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let mut p = RigProfile::load("sim").unwrap();
    p.apply(&BusOverrides::own_hub(rig, &format!("tcp/127.0.0.1:{port}"))).unwrap();
    p
}

async fn until(want: bool, watch: &Liveliness) -> bool {
    for _ in 0..300 {
        if watch.alive() == want {
            return true;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    false
}

#[tokio::test(flavor = "multi_thread")]
async fn the_watch_sees_a_policy_that_was_there_before_it_and_sees_it_go() {
    let p = profile("t-liveliness");
    let hub = Hub::start(&p, &blindswitch_bus::access::AccessTable::new(&[])).await.unwrap();
    let policy = Node::start(&p, services::POLICY).await.unwrap();
    let supervisor = Node::start(&p, services::SUPERVISOR).await.unwrap();
    let watch = Liveliness::watch(&supervisor, services::POLICY).await.unwrap();
    assert!(until(true, &watch).await, "a policy declared before the watch counts (history)");
    policy.close().await;
    assert!(until(false, &watch).await, "a closed policy is seen to go");
    let again = Node::start(&p, services::POLICY).await.unwrap();
    assert!(until(true, &watch).await, "and to come back");
    // Another service's token is not the policy's.
    let other = Liveliness::watch(&supervisor, services::ENCODER).await.unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert!(!other.alive());
    again.close().await;
    supervisor.close().await;
    hub.close().await;
}
