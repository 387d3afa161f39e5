//! The runtime's behaviour with real Zenoh sessions in one process: a hub and two nodes.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]

use std::time::Duration;

use blindswitch_bus::{presence, BusOverrides, Hub, Node, RigProfile};
use blindswitch_schemas::keys::Topic;
use blindswitch_schemas::{encode, zenoh_encoding, CommandMode, HandCommand, HandState};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn profile(rig: &str, port: u16) -> RigProfile {
    let mut p = RigProfile::load("sim").unwrap();
    p.apply(&BusOverrides::own_hub(rig, &format!("tcp/127.0.0.1:{port}"))).unwrap();
    p
}

/// Publishes until the subscriber has one, so the test does not race discovery.
async fn until_received<T>(mut publish: impl AsyncFnMut(), mut poll: impl FnMut() -> Option<T>) -> T {
    for _ in 0..200 {
        publish().await;
        tokio::time::sleep(Duration::from_millis(10)).await;
        if let Some(v) = poll() {
            return v;
        }
    }
    panic!("nothing received in 2 s");
}

/// A publisher of raw bytes on `key`, sent as the typed ones are (express, blocking when
/// congested), so that it keeps its place among them: a batched, droppable put could arrive
/// after the typed messages that follow it, or not at all on a loaded machine.
async fn raw_publisher(node: &Node, key: String) -> zenoh::pubsub::Publisher<'static> {
    node.session()
        .declare_publisher(key)
        .express(true)
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .unwrap()
}

#[tokio::test(flavor = "multi_thread")]
async fn typed_messages_travel_with_their_header_and_values() {
    let port = free_port();
    let p = profile("t-typed", port);
    let hub = Hub::start(&p, &blindswitch_bus::access::AccessTable::new(&[])).await.unwrap();
    let a = Node::start(&p, "alpha").await.unwrap();
    let b = Node::start(&p, "beta").await.unwrap();
    let publisher = a.publisher::<HandState>(Topic::HandState).await.unwrap();
    let mut sub = b.subscribe_queue::<HandState>(Topic::HandState, 64).await.unwrap();
    let mut state = HandState { position_rad: [0.25; 16], ..Default::default() };
    let got =
        until_received(async || publisher.publish(1_000_000, &mut state).await.unwrap(), || sub.try_recv())
            .await;
    assert_eq!(got.source, "t-typed/alpha");
    assert_eq!(got.stamp_ns, 1_000_000);
    assert_eq!(got.position_rad, [0.25; 16]);
    // Sim clock: the subscriber's node now reads the newest stamp.
    assert_eq!(b.clock().now_ns(), 1_000_000);
    assert!(a.counters().snapshot().published >= 1);
    assert!(b.counters().snapshot().received >= 1);
    a.close().await;
    b.close().await;
    hub.close().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn a_command_with_a_nan_target_is_dropped_and_counted_as_malformed() {
    let port = free_port();
    let p = profile("t-nan", port);
    let hub = Hub::start(&p, &blindswitch_bus::access::AccessTable::new(&[])).await.unwrap();
    let a = Node::start(&p, "alpha").await.unwrap();
    let b = Node::start(&p, "beta").await.unwrap();
    let mut sub = b.subscribe_queue::<HandCommand>(Topic::HandCommand, 64).await.unwrap();
    let commands = a.publisher::<HandCommand>(Topic::HandCommand).await.unwrap();
    let mut good = HandCommand::default();
    until_received(async || commands.publish(1, &mut good).await.unwrap(), || sub.try_recv()).await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    while sub.try_recv().is_some() {}
    let before = b.counters().snapshot();

    let mut nan = HandCommand { target_rad: [0.3; 16], ..Default::default() };
    nan.target_rad[7] = f64::NAN;
    commands.publish(2, &mut nan).await.unwrap();
    let mut marker = HandCommand { target_rad: [0.5; 16], ..Default::default() };
    commands.publish(3, &mut marker).await.unwrap();

    let next = tokio::time::timeout(Duration::from_secs(2), sub.recv()).await.unwrap().unwrap();
    assert_eq!(next.target_rad, [0.5; 16], "the NaN command never reaches the subscriber");
    assert_eq!(b.counters().snapshot().malformed - before.malformed, 1);
    a.close().await;
    b.close().await;
    hub.close().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn malformed_and_wrong_type_payloads_are_dropped_and_counted() {
    let port = free_port();
    let p = profile("t-bad", port);
    let hub = Hub::start(&p, &blindswitch_bus::access::AccessTable::new(&[])).await.unwrap();
    let a = Node::start(&p, "alpha").await.unwrap();
    let b = Node::start(&p, "beta").await.unwrap();
    let key = p.rig.topic_key(Topic::HandState);
    let mut sub = b.subscribe_queue::<HandState>(Topic::HandState, 64).await.unwrap();
    let raw = raw_publisher(&a, key.clone()).await;
    let typed = a.publisher::<HandState>(Topic::HandState).await.unwrap();
    // Wait for discovery with good messages first.
    let mut good = HandState::default();
    until_received(async || typed.publish(1, &mut good).await.unwrap(), || sub.try_recv()).await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    while sub.try_recv().is_some() {}
    let before = b.counters().snapshot();

    raw.put(vec![0u8, 1, 0, 0, 0xff]).await.unwrap(); // truncated
    let command = encode(&HandCommand { mode: CommandMode::Hold, ..Default::default() }).unwrap();
    a.session()
        .put(key.clone(), command)
        .encoding(zenoh::bytes::Encoding::from(zenoh_encoding("blindswitch_msgs/msg/HandCommand")))
        .express(true)
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .unwrap(); // declared as another type
    let mut marker = HandState { position_rad: [0.5; 16], ..Default::default() };
    typed.publish(2, &mut marker).await.unwrap();

    let next = tokio::time::timeout(Duration::from_secs(2), sub.recv()).await.unwrap().unwrap();
    assert_eq!(next.position_rad, [0.5; 16], "the good message after the bad ones arrives");
    let after = b.counters().snapshot();
    assert_eq!(after.malformed - before.malformed, 2);
    a.close().await;
    b.close().await;
    hub.close().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn a_callback_subscriber_gets_every_good_message_in_order_and_can_publish_from_the_callback() {
    let port = free_port();
    let p = profile("t-callback", port);
    let hub = Hub::start(&p, &blindswitch_bus::access::AccessTable::new(&[])).await.unwrap();
    let a = Node::start(&p, "alpha").await.unwrap();
    let b = Node::start(&p, "beta").await.unwrap();
    // beta answers every HandState with a HandCommand stamped like it, from Zenoh's receive
    // thread (as the encoder answers frames with features).
    let seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let answers = b.publisher::<HandCommand>(Topic::HandCommand).await.unwrap();
    let log = seen.clone();
    let _sub = b
        .subscribe_callback::<HandState>(Topic::HandState, move |state| {
            log.lock().unwrap().push(state.stamp_ns);
            let mut answer = HandCommand { target_rad: state.position_rad, ..Default::default() };
            answers.publish_blocking(state.stamp_ns, &mut answer).unwrap();
        })
        .await
        .unwrap();
    let mut replies = a.subscribe_queue::<HandCommand>(Topic::HandCommand, 256).await.unwrap();
    let states = a.publisher::<HandState>(Topic::HandState).await.unwrap();
    let key = p.rig.topic_key(Topic::HandState);
    let raw = raw_publisher(&a, key).await;
    let mut first = HandState::default();
    until_received(async || states.publish(1, &mut first).await.unwrap(), || replies.try_recv()).await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    while replies.try_recv().is_some() {}
    let before = b.counters().snapshot();
    let from = seen.lock().unwrap().len();

    for stamp in 10..60u64 {
        if stamp == 30 {
            raw.put(vec![0u8, 1, 0, 0, 0xff]).await.unwrap(); // truncated: dropped and counted
        }
        let mut state = HandState { position_rad: [stamp as f64 * 1e-3; 16], ..Default::default() };
        states.publish(stamp, &mut state).await.unwrap();
    }
    for stamp in 10..60u64 {
        let reply = tokio::time::timeout(Duration::from_secs(2), replies.recv()).await.unwrap().unwrap();
        assert_eq!((reply.stamp_ns, reply.target_rad[0]), (stamp, stamp as f64 * 1e-3));
        assert_eq!(reply.source, "t-callback/beta");
    }
    assert_eq!(seen.lock().unwrap()[from..], (10..60).collect::<Vec<u64>>()[..], "every message, in order");
    let after = b.counters().snapshot();
    assert_eq!(after.malformed - before.malformed, 1);
    assert_eq!(after.received - before.received, 50);
    assert_eq!(after.published - before.published, 50);
    assert_eq!(b.clock().now_ns(), 59, "the clock follows the callback's messages too");
    a.close().await;
    b.close().await;
    hub.close().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn a_latest_value_subscriber_skips_stale_messages() {
    let port = free_port();
    let p = profile("t-latest", port);
    let hub = Hub::start(&p, &blindswitch_bus::access::AccessTable::new(&[])).await.unwrap();
    let a = Node::start(&p, "alpha").await.unwrap();
    let b = Node::start(&p, "beta").await.unwrap();
    let publisher = a.publisher::<HandState>(Topic::HandState).await.unwrap();
    let mut latest = b.subscribe_latest::<HandState>(Topic::HandState).await.unwrap();
    let mut state = HandState::default();
    until_received(async || publisher.publish(0, &mut state).await.unwrap(), || latest.try_recv()).await;
    for stamp in 1..=100 {
        publisher.publish(stamp, &mut state).await.unwrap();
    }
    tokio::time::sleep(Duration::from_millis(300)).await;
    let newest = latest.try_recv().expect("the newest value is kept");
    assert_eq!(newest.stamp_ns, 100);
    assert!(latest.try_recv().is_none(), "older values were not queued");
    a.close().await;
    b.close().await;
    hub.close().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn a_publisher_of_the_wrong_type_for_a_topic_is_refused() {
    let port = free_port();
    let p = profile("t-type", port);
    let hub = Hub::start(&p, &blindswitch_bus::access::AccessTable::new(&[])).await.unwrap();
    let a = Node::start(&p, "alpha").await.unwrap();
    let err = a.publisher::<HandCommand>(Topic::HandState).await.err().unwrap();
    assert!(err.to_string().contains("hand/state carries blindswitch_msgs/msg/HandState"), "{err}");
    a.close().await;
    hub.close().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn services_are_listed_while_alive_with_their_counters() {
    let port = free_port();
    let p = profile("t-alive", port);
    let hub = Hub::start(&p, &blindswitch_bus::access::AccessTable::new(&[])).await.unwrap();
    let a = Node::start(&p, "alpha").await.unwrap();
    let tool = blindswitch_bus::open_session(&p, "test").await.unwrap();
    let mut names = vec![];
    for _ in 0..50 {
        names = presence::alive(&tool, &p.rig, Duration::from_secs(1)).await.unwrap();
        if !names.is_empty() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(names.iter().map(|n| n.as_str()).collect::<Vec<_>>(), ["alpha"]);
    let stats = presence::stats(&tool, &p.rig, &names[0], Duration::from_secs(1)).await.unwrap();
    assert_eq!(stats.unwrap().malformed, 0);
    a.close().await;
    let mut gone = false;
    for _ in 0..100 {
        if presence::alive(&tool, &p.rig, Duration::from_secs(1)).await.unwrap().is_empty() {
            gone = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(gone, "a closed node's token was withdrawn");
    hub.close().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn a_tool_with_no_hub_fails_with_a_hint() {
    let p = profile("t-nohub", free_port());
    let err = blindswitch_bus::open_session(&p, "test").await.unwrap_err().to_string();
    assert!(err.contains("no hub answered"), "{err}");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_typed_endpoint_answers_refuses_a_malformed_body_by_field_and_keeps_serving() {
    use blindswitch_bus::control::{self, Server};
    use blindswitch_bus::BusError;
    use blindswitch_schemas::control::{ResetReply, ResetRequest, WORLD_RESET};

    let port = free_port();
    let p = profile("t-endpoint", port);
    let hub = Hub::start(&p, &blindswitch_bus::access::AccessTable::new(&[])).await.unwrap();
    let server_node = Node::start(&p, "world").await.unwrap();
    let client = Node::start(&p, "caller").await.unwrap();
    let server = Server::declare(&server_node, WORLD_RESET).await.unwrap();
    let serving = tokio::spawn(async move {
        for _ in 0..2 {
            let call = server.next().await.unwrap();
            if call.body.object == "nope" {
                call.fail(&"object \"nope\" is not in the catalog").await;
            } else {
                let reply = ResetReply { request: call.body.clone(), start_ns: 700_000_000, lockstep: true };
                call.reply(&reply).await;
            }
        }
    });
    let key = p.rig.query_key(WORLD_RESET.query);
    let timeout = Duration::from_secs(5);
    // A body that is not a ResetRequest: refused with the parse error, naming the field.
    let bad =
        control::call::<_, ResetReply>(client.session(), &key, &serde_json::json!({ "object": 3 }), timeout)
            .await
            .unwrap_err();
    match &bad {
        BusError::Refused { key: k, reason } => {
            assert_eq!(k, &key);
            assert!(reason.contains("bad request, field `object`"), "{reason}");
        }
        other => panic!("expected a refusal, got {other:?}"),
    }
    // The server went on: a good request gets its typed reply, a refused one its reason.
    let request = ResetRequest { object: "trained-a".into(), slide_offset_m: 0.01, seed: 3 };
    let reply = control::ask(client.session(), &p.rig, WORLD_RESET, &request, timeout).await.unwrap();
    assert_eq!((&reply.request, reply.start_ns), (&request, 700_000_000));
    let nope = ResetRequest { object: "nope".into(), slide_offset_m: 0.0, seed: 0 };
    let refused = control::ask(client.session(), &p.rig, WORLD_RESET, &nope, timeout).await.unwrap_err();
    assert!(
        matches!(&refused, BusError::Refused { reason, .. } if reason.contains("not in the catalog")),
        "{refused}"
    );
    serving.await.unwrap();
    // Nobody serves any more: the caller is told no reply came, and after how long.
    let gone = control::ask(client.session(), &p.rig, WORLD_RESET, &request, Duration::from_millis(300))
        .await
        .unwrap_err();
    assert!(matches!(gone, BusError::NoReply { .. }), "{gone}");
    server_node.close().await;
    client.close().await;
    hub.close().await;
}
