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

/// 20 position commands (every target 0.2 rad) with the bus flags `flags` (another rig's
/// certificates, another hub, another identity), whether or not they are let through; then
/// a second for any that were to arrive.
fn publish_commands_with(rig: &TestRig, flags: &[&str]) {
    let command =
        serde_json::json!({"stamp_ns": 0, "seq": 0, "source": "", "mode": 0, "target_rad": vec![0.2; 16]})
            .to_string();
    let mut args = flags.to_vec();
    args.extend(["topic", "pub", "hand/command", "--json", &command, "--count", "20", "--rate", "50"]);
    let _ = rig.command(&args).output().unwrap();
    std::thread::sleep(SECOND);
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
    // `topic pub` says so: it exits non-zero, naming the identity (it exited 0 before).
    let out = rig.publish_commands(Some("viewer"), 0, 0.8, 20);
    assert!(!out.status.success(), "a topic pub the access control denies exited 0");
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

    // Finding: every rule said `*` for the rig, so one rig's policy certificate commanded
    // every rig on the hub. A policy certificate of another rig, from the same CA, now
    // connects but commands nothing here.
    let other = rig.dir.path().join("tls-other");
    std::fs::create_dir_all(&other).unwrap();
    for f in ["ca.pem", "ca.key"] {
        std::fs::copy(tls.join(f), other.join(f)).unwrap();
    }
    let out = rig
        .command(&["--rig-id", "other", "certs", "rotate", "--dir", other.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(out.status.success(), "certs rotate: {}", String::from_utf8_lossy(&out.stderr));
    assert!(connects(&rig.hub, &ca, Some((&other.join("policy.pem"), &other.join("policy.key")))), "same CA");
    let received = stats(&rig, "world")["received"].as_u64().unwrap();
    publish_commands_with(&rig, &["--tls-dir", other.to_str().unwrap(), "--identity", "policy"]);
    assert_eq!(
        stats(&rig, "world")["received"].as_u64().unwrap(),
        received,
        "another rig's policy certificate commanded this rig"
    );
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

#[test]
fn a_policy_behind_a_chained_hub_runs_trials_and_the_relay_carries_nothing_else() {
    // The GPU host's layout (`blindswitch hub --chain`): encoder and policy are clients of a
    // hub of their own, chained to the rig's; the rig's hub grants that hub (the `relay`
    // certificate) what an encoder and a policy may do, and the relay admits no one else.
    let rig = TestRig::secure("it-sec-chain");
    let _hub = rig.spawn(&["hub"]);
    let _world = rig.spawn(&["service", "world"]);
    let _supervisor = rig.spawn(&["service", "supervisor"]);
    let relay = format!("tls/127.0.0.1:{}", blindswitch_integration::free_port());
    let relay_hub = rig.spawn(&["--hub-listen", &relay, "hub", "--chain", &rig.hub]);
    assert!(
        relay_hub.line_where(10 * SECOND, |l| l.contains("chained to")).is_some(),
        "the relay hub did not start"
    );
    let model = format!("policy.model={:?}", shipped_model("variant-i").display().to_string());
    let _encoder = rig.spawn(&["--connect", &relay, "service", "encoder"]);
    let _policy = rig.spawn(&["--connect", &relay, "--set", &model, "service", "policy"]);
    for name in ["world", "supervisor", "encoder", "policy"] {
        rig.wait_live(name);
    }

    let protocol = rig.protocol("chained", &[("trained-a", 0.0)], 90.0);
    let out = rig.run(&["eval", "--external", "--protocol", protocol.to_str().unwrap()]);
    assert!(out.contains("Table I"), "{out}");
    let rows: Vec<serde_json::Value> = serde_json::from_str(rig.run(&["results", "--json"]).trim()).unwrap();
    assert_eq!(rows.len(), 1, "{rows:?}");
    assert!(["complete", "partial"].contains(&rows[0]["outcome"].as_str().unwrap()), "{}", rows[0]);
    assert!(stats(&rig, "policy")["published"].as_u64().unwrap() > 10, "the policy's commands crossed");

    // The rig's hub lets the relay certificate ask nothing: not the results, let alone a run.
    let asked = rig.command(&["--identity", "relay", "results", "--json"]).output().unwrap();
    let refused = !asked.status.success() || String::from_utf8_lossy(&asked.stdout).trim() == "[]";
    assert!(refused, "the relay's certificate read the results: {}", String::from_utf8_lossy(&asked.stdout));
    // And the relay admits only what it carries: the teacher's certificate, which may command
    // the hand at the rig's hub, commands nothing through the relay (whose own rights at the
    // rig's hub would carry the command).
    let received = stats(&rig, "world")["received"].as_u64().unwrap();
    publish_commands_with(&rig, &["--connect", &relay, "--identity", "teacher"]);
    assert_eq!(
        stats(&rig, "world")["received"].as_u64().unwrap(),
        received,
        "the teacher's certificate commanded the hand through the relay"
    );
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

/// Finding: a policy outlived its supervisor. SIGKILLed 0.6 s into a run, the supervisor
/// left a policy that went on commanding the hand (13,836 commands in the next 60 s). Now the
/// policy watches the supervisor that started its trial and stops once it has been gone for
/// `OWNER_GRACE` (three ticks).
#[test]
fn a_policy_stops_commanding_once_the_supervisor_of_its_trial_is_killed() {
    let rig = TestRig::new("it-sec-orphan", 200);
    let set = format!("policy.model={:?}", shipped_model("variant-i").display().to_string());
    blindswitch_integration::assert_policy_stops_when_its_supervisor_is_killed(&rig, || {
        rig.spawn(&["--set", &set, "service", "policy"])
    });
}

/// Finding: the real rig's bus was open (`tcp/0.0.0.0:7447`, no TLS: 20 of 20 `hand/command`
/// from another host reached the hand). A hub beyond loopback without TLS now refuses to
/// start, naming the endpoint and the way out; `--insecure-open-bus` starts it with a warning.
#[test]
fn a_hub_beyond_loopback_without_tls_refuses_to_start_unless_told_it_is_insecure() {
    let rig = TestRig::new("it-sec-open", 200);
    let open = format!("tcp/0.0.0.0:{}", blindswitch_integration::free_port());
    let out = rig.command(&["hub", "--hub-listen", &open]).output().unwrap();
    assert!(!out.status.success(), "an open hub started");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&open) && err.contains("--insecure-open-bus") && err.contains("certs init"),
        "{err}"
    );

    let mut hub = rig.spawn(&["hub", "--hub-listen", &open, "--insecure-open-bus"]);
    let up = hub.line_where(20 * SECOND, |l| l.starts_with("hub: listening on"));
    assert!(up.is_some(), "the hub did not start with --insecure-open-bus");
    assert!(hub.terminate(), "the hub did not stop cleanly");
}

/// Finding: a read-only subscriber stalled the loop. A `topic echo tactile/raw` stopped with
/// SIGSTOP made every publisher through the hub block on its full link: `hand/state` stopped
/// for 1.1-1.7 s until Zenoh closed that link. The hub now forwards puts as droppable, so the
/// stopped reader loses its own backlog and nobody else waits.
#[test]
fn a_stopped_viewer_costs_the_loop_nothing() {
    let rig = TestRig::new("it-sec-stall", 200);
    // Small socket buffers on the hub's side and the stopped reader's, so that its link
    // fills in a second rather than after the megabytes a kernel buffers by default.
    let small = |endpoint: &str, option: &str| format!("{endpoint}#{option}=4096");
    let _hub = rig.spawn(&["hub", "--hub-listen", &small(&rig.hub, "so_sndbuf")]);
    // In wall time: the world publishes 100 hand states and 100 skin frames a second whoever
    // reads them, as the real rig does.
    let _world = rig.spawn(&["--set", "world.pace=wall", "service", "world"]);
    rig.wait_live("world");
    let stopped = rig.spawn(&["--connect", &small(&rig.hub, "so_rcvbuf"), "topic", "echo", "tactile/raw"]);
    assert!(stopped.line_where(20 * SECOND, |l| l.starts_with('{')).is_some(), "the viewer read nothing");
    blindswitch_integration::signal(stopped.child.id(), "STOP");
    // Another reader through the hub times every hand state it gets.
    let watcher = rig.spawn(&["topic", "echo", "hand/state", "--header-only"]);
    assert!(watcher.line_where(20 * SECOND, |l| l.starts_with('{')).is_some(), "the watcher read nothing");
    let (mut last, mut worst, mut seen) = (std::time::Instant::now(), Duration::ZERO, 0u32);
    let end = last + 20 * SECOND;
    while std::time::Instant::now() < end {
        if watcher.line_where(2 * SECOND, |l| l.starts_with('{')).is_some() {
            let now = std::time::Instant::now();
            worst = worst.max(now - last);
            last = now;
            seen += 1;
        }
    }
    blindswitch_integration::signal(stopped.child.id(), "CONT");
    eprintln!("{seen} hand states in 20 s beside a stopped viewer, worst gap {worst:?}");
    assert!(seen > 1000, "only {seen} hand states in 20 s");
    assert!(
        worst < Duration::from_millis(100),
        "the loop stalled {worst:?} behind a stopped viewer (a tick is 100 ms)"
    );
}

/// One HTTP/1.1 GET to `addr` with the given Host header: the status code and the body.
fn http_get(addr: &str, host: &str, path: &str) -> (u16, Vec<u8>) {
    use std::io::{Read, Write};
    let mut stream = std::net::TcpStream::connect(addr).unwrap();
    stream.set_read_timeout(Some(10 * SECOND)).unwrap();
    write!(stream, "GET {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n").unwrap();
    let mut response = Vec::new();
    stream.read_to_end(&mut response).unwrap();
    let head_end = response.windows(4).position(|w| w == b"\r\n\r\n").expect("an HTTP response");
    let status = std::str::from_utf8(&response[9..12]).unwrap().parse().unwrap();
    (status, response[head_end + 4..].to_vec())
}

/// Finding: the dashboard served any file a trial record named (`/etc/passwd` from a crafted
/// `--db`), answered any Host (a page could reach it by DNS rebinding), and `--db` on a
/// missing path created a database. Now: recordings only from under the recordings folder,
/// Host checked, and a missing database is an error that creates nothing.
#[test]
fn the_dashboard_serves_only_recordings_under_its_folder_and_only_to_its_own_host() {
    let rig = TestRig::new("it-sec-dash", 200);
    let recordings = rig.dir.path().join("recordings");
    std::fs::create_dir_all(&recordings).unwrap();
    std::fs::write(recordings.join("good.mcap"), b"an mcap file").unwrap();
    std::os::unix::fs::symlink("/etc/passwd", recordings.join("link.mcap")).unwrap();
    let db = rig.dir.path().join("crafted.sqlite");
    let store = blindswitch_results::store::Store::open(&db).unwrap();
    let mut record: blindswitch_schemas::control::TrialRecord = serde_json::from_value(serde_json::json!({
        "trial_id": "good", "protocol": "p", "model_id": "m@1", "model_name": "m", "variant": "I",
        "object": "trained-a", "object_set": "trained", "position_m": 0.0, "repetition": 0, "seed": 0,
        "outcome": "complete", "opened_s": 1.0, "rest_s": 2.0, "duration_s": 7.0, "reason": "",
        "recording": recordings.join("good.mcap").display().to_string(), "software": "", "finished_at": ""
    }))
    .unwrap();
    store.insert("trained/trained-a/+0.0000/0", &record).unwrap();
    for (id, path, rep) in [
        ("passwd", "/etc/passwd".to_owned(), 1),
        ("link", recordings.join("link.mcap").display().to_string(), 2),
    ] {
        record.trial_id = id.into();
        record.recording = path;
        record.repetition = rep;
        store.insert(&format!("trained/trained-a/+0.0000/{rep}"), &record).unwrap();
    }
    drop(store);

    let _hub = rig.spawn(&["hub"]);
    let db_arg = db.display().to_string();
    let rec_arg = recordings.display().to_string();
    let dashboard =
        rig.spawn(&["dashboard", "--http", "127.0.0.1:0", "--db", &db_arg, "--recordings", &rec_arg]);
    let line = dashboard
        .line_where(20 * SECOND, |l| l.starts_with("dashboard of rig it-sec-dash on "))
        .expect("the dashboard prints its address");
    let addr =
        line.rsplit(' ').next().unwrap().trim_start_matches("http://").trim_end_matches('/').to_owned();

    let (status, body) = http_get(&addr, &addr, "/api/trial/good/recording.mcap");
    assert_eq!((status, body.as_slice()), (200, b"an mcap file".as_slice()));
    for id in ["passwd", "link"] {
        let (status, body) = http_get(&addr, &addr, &format!("/api/trial/{id}/recording.mcap"));
        assert_eq!(status, 403, "{id}: {}", String::from_utf8_lossy(&body));
        assert!(!String::from_utf8_lossy(&body).contains("root:"), "{id}: the file was served");
    }
    let (status, _) = http_get(&addr, "attacker.example", "/api/trials");
    assert_eq!(status, 421, "a request for another host was answered");
    assert_eq!(http_get(&addr, "localhost", "/api/trials").0, 200);

    let missing = rig.dir.path().join("missing.sqlite");
    let out = rig
        .command(&["dashboard", "--http", "127.0.0.1:0", "--db", missing.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!out.status.success(), "a dashboard on a missing database started");
    assert!(String::from_utf8_lossy(&out.stderr).contains("missing.sqlite"));
    assert!(!missing.exists(), "a read-only view created a database");
}
