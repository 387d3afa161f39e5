//! A secured bus: mutual TLS with one certificate per identity, and the hub's access control
//! (crates/bus/src/access.rs). Real processes, real TLS handshakes, the real Zenoh ACL.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]
#![allow(clippy::disallowed_methods, reason = "tests wait for real processes in wall time")]

use std::path::Path;
use std::time::Duration;

use blindswitch_integration::{shipped_model, wait_for, TestRig};

const SECOND: Duration = Duration::from_secs(1);

/// The counters of one live service (asked again while a loaded machine answers late: a
/// liveliness or stats query that times out lists it without them, or not at all).
fn stats(rig: &TestRig, service: &str) -> serde_json::Value {
    wait_for(20 * SECOND, || {
        rig.live_services()
            .into_iter()
            .find(|(n, _)| n == service)
            .map(|(_, s)| s)
            .filter(|s| s["received"].is_u64())
    })
    .unwrap_or_else(|| panic!("{service} answered no counters for 20 s"))
}

/// The hand's joint positions, from one `hand/state` message read as `identity`.
fn hand_positions(rig: &TestRig, identity: &str) -> Vec<f64> {
    let out = rig.run(&["--identity", identity, "topic", "echo", "hand/state", "--count", "1"]);
    let line = out.lines().find(|l| l.starts_with('{')).expect("a HandState line");
    let state: serde_json::Value = serde_json::from_str(line).unwrap();
    state["position_rad"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect()
}

/// A Zenoh client of the rig's hub with the given TLS files (or none): whether it connects.
fn connects(hub: &str, ca: &Path, identity: Option<(&Path, &Path)>) -> bool {
    let mut config = zenoh::Config::default();
    let set = |config: &mut zenoh::Config, key: &str, value: serde_json::Value| {
        config.insert_json5(key, &value.to_string()).unwrap();
    };
    set(&mut config, "mode", "client".into());
    set(&mut config, "connect/endpoints", serde_json::json!([hub]));
    set(&mut config, "connect/timeout_ms", 3000.into());
    set(&mut config, "connect/exit_on_failure", true.into());
    set(&mut config, "scouting/multicast/enabled", false.into());
    set(&mut config, "transport/link/tls/root_ca_certificate", ca.display().to_string().into());
    set(&mut config, "transport/link/tls/enable_mtls", identity.is_some().into());
    if let Some((cert, key)) = identity {
        set(&mut config, "transport/link/tls/connect_certificate", cert.display().to_string().into());
        set(&mut config, "transport/link/tls/connect_private_key", key.display().to_string().into());
    }
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().unwrap();
    runtime.block_on(async {
        match zenoh::open(config).await {
            Ok(session) => {
                let _ = session.close().await;
                true
            }
            Err(_) => false,
        }
    })
}

#[test]
fn only_certified_sessions_join_and_a_viewer_cannot_move_the_hand() {
    let rig = TestRig::secure("it-sec-acl");
    let _hub = rig.spawn(&["hub"]);
    let _world = rig.spawn(&["service", "world"]);
    rig.wait_live("world");
    let tls = rig.tls_dir();

    // The handshake: our CA's certificate gets in; no certificate, another CA's, or plain TCP
    // do not.
    let (ca, cert, key) = (tls.join("ca.pem"), tls.join("viewer.pem"), tls.join("viewer.key"));
    assert!(connects(&rig.hub, &ca, Some((&cert, &key))), "the viewer's certificate must connect");
    assert!(!connects(&rig.hub, &ca, None), "a client without a certificate connected");
    let stranger = rig.dir.path().join("stranger");
    let out = rig.command(&["certs", "init", "--dir", stranger.to_str().unwrap()]).output().unwrap();
    assert!(out.status.success());
    assert!(
        !connects(&rig.hub, &ca, Some((&stranger.join("policy.pem"), &stranger.join("policy.key")))),
        "a certificate of another CA connected"
    );
    assert!(!connects(&rig.hub.replace("tls/", "tcp/"), &ca, None), "plain TCP reached the secured hub");

    // The viewer reads the hand, but its commands never reach the world and the hand stays.
    let before = hand_positions(&rig, "viewer");
    let received_before = stats(&rig, "world")["received"].as_u64().unwrap();
    let out = rig.publish_commands(Some("viewer"), 0, 0.8, 20);
    assert!(out.status.success(), "topic pub: {}", String::from_utf8_lossy(&out.stderr));
    std::thread::sleep(SECOND);
    let after = hand_positions(&rig, "viewer");
    assert_eq!(
        stats(&rig, "world")["received"].as_u64().unwrap(),
        received_before,
        "a viewer's command arrived"
    );
    let moved = before.iter().zip(&after).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(moved < 1e-3, "the hand moved {moved} rad on a viewer's command");

    // The same command from the policy's certificate is delivered: the refusal above was the
    // access control, not a broken publisher.
    let out = rig.publish_commands(Some("policy"), 0, 0.8, 20);
    assert!(out.status.success());
    let arrived = wait_for(5 * SECOND, || {
        (stats(&rig, "world")["received"].as_u64().unwrap() > received_before).then_some(())
    });
    assert!(arrived.is_some(), "the policy's commands did not reach the world");
    let moved =
        hand_positions(&rig, "viewer").iter().zip(&before).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(moved > 0.05, "the policy's command did not move the hand ({moved} rad)");
}

#[test]
fn every_service_does_its_job_under_the_access_control() {
    let rig = TestRig::secure("it-sec-trial");
    let _services = rig.start_loop(&shipped_model("variant-i"));
    // Two trials, both through: on the secured bus every message goes through the hub over
    // TLS, and a lockstep trial that lost a sample would be aborted. (Zenoh's TLS link read
    // and wrote one TLS stream from two tasks at once and lost samples on a loaded machine,
    // then corrupted the connection; patches/zenoh-link-tls splits the stream.)
    let protocol = rig.protocol("two", &[("trained-a", 0.0), ("trained-b", 0.0)], 90.0);
    let out = rig.run(&["eval", "--external", "--protocol", protocol.to_str().unwrap()]);
    assert!(out.contains("Table I"), "{out}");

    // The trials ran: the supervisor reset the world and started encoder and policy, the
    // policy's commands drove the hand (the lid opened), the supervisor stored them.
    for identity in ["operator", "viewer"] {
        let out = rig.run(&["--identity", identity, "results", "--json"]);
        let rows: Vec<serde_json::Value> = serde_json::from_str(out.trim()).unwrap();
        assert_eq!(rows.len(), 2, "{identity}: {rows:?}");
        for r in &rows {
            assert!(["complete", "partial"].contains(&r["outcome"].as_str().unwrap()), "{identity}: {r}");
        }
    }
    assert!(stats(&rig, "policy")["published"].as_u64().unwrap() > 10);
    assert!(stats(&rig, "encoder")["published"].as_u64().unwrap() > 10);
}

/// A zenoh session config over TLS with the rig's certificates: listening with the hub's, or
/// connecting with the operator's.
fn tls_session(tls: &Path, endpoint: &str, listen: bool) -> zenoh::Config {
    let mut config = zenoh::Config::default();
    let set = |config: &mut zenoh::Config, key: &str, value: serde_json::Value| {
        config.insert_json5(key, &value.to_string()).unwrap();
    };
    let file = |name: &str| serde_json::Value::from(tls.join(name).display().to_string());
    set(&mut config, "mode", "peer".into());
    set(&mut config, "scouting/multicast/enabled", false.into());
    set(&mut config, "transport/link/tls/root_ca_certificate", file("ca.pem"));
    set(&mut config, "transport/link/tls/enable_mtls", true.into());
    if listen {
        set(&mut config, "listen/endpoints", serde_json::json!([endpoint]));
        set(&mut config, "transport/link/tls/listen_certificate", file("hub.pem"));
        set(&mut config, "transport/link/tls/listen_private_key", file("hub.key"));
    } else {
        set(&mut config, "listen/endpoints", serde_json::json!([]));
        set(&mut config, "connect/endpoints", serde_json::json!([endpoint]));
        set(&mut config, "transport/link/tls/connect_certificate", file("operator.pem"));
        set(&mut config, "transport/link/tls/connect_private_key", file("operator.key"));
    }
    config
}

#[test]
fn a_tls_link_carries_a_flood_both_ways_at_once_without_losing_or_corrupting_a_sample() {
    // Both directions at once is what a TLS link must survive: Zenoh's link read and wrote
    // one TLS stream from two tasks, and under such traffic it lost samples and then
    // corrupted the connection (patches/zenoh-link-tls/README.md).
    const N: u32 = 20_000;
    const BYTES: usize = 600;
    let rig = TestRig::secure("it-sec-flood");
    let endpoint = format!("tls/127.0.0.1:{}", blindswitch_integration::free_port());
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(4).enable_all().build().unwrap();
    // A stalled link blocks a put for good (congestion control Block), a lost wakeup leaves the
    // test asleep: fail, don't hang CI.
    let received = runtime
        .block_on(async {
            tokio::time::timeout(Duration::from_secs(180), async {
                let a = zenoh::open(tls_session(&rig.tls_dir(), &endpoint, true)).await.unwrap();
                let b = zenoh::open(tls_session(&rig.tls_dir(), &endpoint, false)).await.unwrap();
                let flood = |session: zenoh::Session, from: &'static str, to: &'static str| async move {
                    // Every sample carries its number and a pattern that depends on it: a sample that
                    // arrives out of order, twice, or with other bytes is counted as bad.
                    let sub = session.declare_subscriber(format!("it/flood/{to}")).await.unwrap();
                    let publisher = session
                        .declare_publisher(format!("it/flood/{from}"))
                        .congestion_control(zenoh::qos::CongestionControl::Block)
                        .await
                        .unwrap();
                    tokio::time::sleep(Duration::from_millis(500)).await;
                    // Sending and receiving on tasks of their own: a put that blocks on congestion
                    // must not keep this side from draining what the other side sends.
                    let send = tokio::spawn(async move {
                        for i in 0..N {
                            let mut payload = vec![0u8; BYTES];
                            payload[..4].copy_from_slice(&i.to_le_bytes());
                            for (k, byte) in payload.iter_mut().enumerate().skip(4) {
                                *byte = (i as usize).wrapping_mul(31).wrapping_add(k) as u8;
                            }
                            publisher.put(payload).await.unwrap();
                        }
                        publisher
                    });
                    let receive = tokio::spawn(async move {
                        let (mut good, mut bad, mut next) = (0u32, 0u32, 0u32);
                        while good + bad < N {
                            let Ok(Ok(sample)) =
                                tokio::time::timeout(Duration::from_secs(20), sub.recv_async()).await
                            else {
                                break;
                            };
                            let bytes = sample.payload().to_bytes();
                            let i = u32::from_le_bytes(bytes[..4].try_into().unwrap());
                            let intact =
                                bytes.len() == BYTES
                                    && bytes.iter().enumerate().skip(4).all(|(k, b)| {
                                        *b == (i as usize).wrapping_mul(31).wrapping_add(k) as u8
                                    });
                            if intact && i == next {
                                good += 1;
                            } else {
                                bad += 1;
                            }
                            next = i + 1;
                        }
                        (good, bad)
                    });
                    let publisher = send.await.unwrap();
                    let got = receive.await.unwrap();
                    // Keep the session until the other side has had its samples.
                    tokio::time::sleep(Duration::from_secs(1)).await;
                    drop(publisher);
                    // Closed, not dropped: dropping the last handle closes the session through
                    // a nested block_on on this thread, which shares the thread's parker with
                    // the test's own block_on and can swallow the other side's timer wakeup.
                    session.close().await.unwrap();
                    got
                };
                let (got_b, got_a) = tokio::join!(flood(a, "a", "b"), flood(b, "b", "a"));
                [got_b, got_a]
            })
            .await
        })
        .expect("the two-way flood stalled for 180 s: a put blocked (the link stopped carrying samples) or a wakeup was lost");
    for (side, (good, bad)) in ["a from b", "b from a"].iter().zip(received) {
        assert_eq!((good, bad), (N, 0), "{side}: {good} intact samples in order, {bad} bad, of {N}");
    }
}
