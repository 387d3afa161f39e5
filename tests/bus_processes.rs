//! Services and tools as separate OS processes on one rig, talking over Zenoh TCP loopback.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]
#![allow(clippy::disallowed_methods, reason = "tests wait for real processes in wall time")]

use std::time::{Duration, Instant};

use blindswitch_integration::{hand_state_json, only_recording, signal, wait_for, TestRig};
use blindswitch_schemas::{decode, encode, HandCommand, HandState, Message};

const SECOND: Duration = Duration::from_secs(1);

/// Decodes a recording with `scripts/check_mcap_ros2.py` (mcap + mcap-ros2-support, installed
/// by `make test`): per topic, the schema name, the message count and the first message.
fn reference_decode(path: &std::path::Path) -> serde_json::Value {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../scripts/check_mcap_ros2.py");
    let out = std::process::Command::new("python3").arg(script).arg(path).output().expect("python3");
    assert!(
        out.status.success(),
        "the reference decoder failed (run scripts/install-test-tools.sh): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[test]
fn typed_messages_cross_processes_and_the_recorder_writes_them_to_mcap() {
    let rig = TestRig::new("it-xproc", 200);
    let mut up = rig.spawn(&["up", "--only", "recorder"]);
    up.line_where(10 * SECOND, |l| l.starts_with("up:")).expect("up did not start");
    rig.wait_live("recorder");

    let echo = rig.spawn(&["topic", "echo", "hand/state", "--count", "10"]);
    rig.run(&[
        "topic",
        "pub",
        "hand/state",
        "--json",
        &hand_state_json(0.125),
        "--count",
        "40",
        "--rate",
        "50",
    ]);
    assert!(rig.publish_commands(None, 1, 0.5, 5).status.success(), "topic pub hand/command failed");

    // Process 1 (pub) -> process 2 (echo): typed values arrive intact.
    let mut seqs = Vec::new();
    for _ in 0..10 {
        let line = echo.line_where(5 * SECOND, |_| true).expect("echo printed too few messages");
        let msg: serde_json::Value = serde_json::from_str(&line).expect("echo prints JSON");
        assert_eq!(msg["source"], "it-xproc/cli");
        assert_eq!(msg["position_rad"].as_array().map(Vec::len), Some(16));
        assert!(msg["position_rad"].as_array().unwrap().iter().all(|v| v.as_f64() == Some(0.125)));
        seqs.push(msg["seq"].as_u64().unwrap());
    }
    assert!(seqs.windows(2).all(|w| w[1] == w[0] + 1), "echo skipped or reordered: {seqs:?}");

    // Process 3 (recorder, inside `up`): every message, on the right channel, with its schema.
    assert!(up.terminate(), "up did not stop cleanly");
    let path = only_recording(&rig.dir.path().join("recordings"));
    let recording = blindswitch_recording::read(&path).unwrap();
    assert!(recording.complete);
    let state_topic = "bs/it-xproc/hand/state";
    let command_topic = "bs/it-xproc/hand/command";
    let topics = recording.topics();
    assert_eq!(topics.keys().collect::<Vec<_>>(), [command_topic, state_topic]);
    assert_eq!(topics[state_topic].messages, 40);
    assert_eq!(topics[command_topic].messages, 5);
    for m in &recording.messages {
        assert_eq!(m.schema_encoding, "ros2msg");
        assert_eq!(m.message_encoding, "cdr");
        if m.topic == state_topic {
            assert_eq!(m.schema_name, HandState::TYPE_NAME);
            assert_eq!(m.schema_data, HandState::DEFINITION.as_bytes());
            let state = decode::<HandState>(&m.data).unwrap();
            assert_eq!(state.position_rad, [0.125; 16]);
            assert_eq!(m.log_time_ns, state.stamp_ns, "log time is the message's own stamp");
        } else {
            assert_eq!(m.schema_name, HandCommand::TYPE_NAME);
            assert_eq!(decode::<HandCommand>(&m.data).unwrap().target_rad, [0.5; 16]);
        }
    }
    // The reference ROS 2 decoder (what Foxglove's tooling uses) reads the same file.
    let reference = reference_decode(&path);
    assert_eq!(reference[state_topic]["schema"], HandState::TYPE_NAME);
    assert_eq!(reference[state_topic]["count"], 40);
    assert_eq!(reference[state_topic]["first"]["position_rad"], serde_json::json!(vec![0.125; 16]));
    assert_eq!(reference[state_topic]["first"]["source"], "it-xproc/cli");
    assert_eq!(reference[command_topic]["first"]["mode"], 1);
    assert_eq!(reference[command_topic]["first"]["target_rad"], serde_json::json!(vec![0.5; 16]));

    let state_seqs: Vec<u32> = recording
        .messages
        .iter()
        .filter(|m| m.topic == state_topic)
        .map(|m| decode::<HandState>(&m.data).unwrap().seq)
        .collect();
    assert_eq!(state_seqs, (0..40).collect::<Vec<_>>());

    // `inspect --echo` prints one topic of the file as JSON lines, decoded through its schema.
    let out = rig.run(&["inspect", path.to_str().unwrap(), "--echo", "hand/command"]);
    let lines: Vec<serde_json::Value> = out.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 5, "{out}");
    for l in &lines {
        assert_eq!(l["msg"]["target_rad"], serde_json::json!(vec![0.5; 16]));
        assert_eq!(l["log_time_ns"], l["msg"]["stamp_ns"]);
    }
    let missing = rig.command(&["inspect", path.to_str().unwrap(), "--echo", "no/such"]).output().unwrap();
    assert!(!missing.status.success());
    let err = String::from_utf8_lossy(&missing.stderr);
    assert!(err.contains("no topic") && err.contains(state_topic), "the error lists the topics: {err}");
}

#[test]
fn a_malformed_payload_is_dropped_and_counted_and_the_recorder_keeps_running() {
    let rig = TestRig::new("it-bad", 200);
    let mut up = rig.spawn(&["up", "--only", "recorder"]);
    rig.wait_live("recorder");

    rig.run(&["topic", "pub", "hand/state", "--raw-hex", "00010000ff"]);
    let command = encode(&HandCommand::default()).unwrap();
    rig.run(&["topic", "pub", "hand/state", "--raw-hex", &hex(&command)]);
    rig.run(&["topic", "pub", "hand/state", "--json", &hand_state_json(0.75)]);

    let stats = wait_for(5 * SECOND, || {
        let stats = rig.wait_live("recorder");
        (stats["malformed"] == 2 && stats["received"] == 1).then_some(stats)
    })
    .expect("recorder did not count 2 malformed and 1 good message");
    assert_eq!(stats["overflow"], 0);

    assert!(up.terminate());
    let recording = blindswitch_recording::read(&only_recording(&rig.dir.path().join("recordings"))).unwrap();
    assert_eq!(recording.messages.len(), 1, "only the good message is recorded");
    assert_eq!(decode::<HandState>(&recording.messages[0].data).unwrap().position_rad, [0.75; 16]);
}

#[test]
fn a_killed_service_disappears_from_services_within_2_s() {
    let rig = TestRig::new("it-kill", 200);
    let mut up = rig.spawn(&["up", "--process-per-service", "--only", "recorder"]);
    let line =
        up.line_where(10 * SECOND, |l| l.starts_with("service recorder pid")).expect("no recorder pid");
    let pid: u32 = line.rsplit(' ').next().unwrap().parse().unwrap();
    let watch = rig.spawn(&["services", "--watch", "--json"]);
    watch
        .line_where(10 * SECOND, |l| l.contains("\"alive\"") && l.contains("\"recorder\""))
        .expect("watch never saw the recorder");
    assert!(rig.live_services().iter().any(|(n, _)| n == "recorder"));

    let killed_at = Instant::now();
    signal(pid, "KILL");
    watch
        .line_where(3 * SECOND, |l| l.contains("\"gone\"") && l.contains("\"recorder\""))
        .expect("the killed recorder was still listed after 3 s");
    let after = killed_at.elapsed();
    eprintln!("killed recorder gone from `services --watch` after {after:?}");
    assert!(after < 2 * SECOND, "took {after:?}");
    assert!(!rig.live_services().iter().any(|(n, _)| n == "recorder"));
    assert!(up.terminate(), "up should outlive a dead service and stop cleanly");
}

#[test]
fn up_restarts_a_killed_service_after_its_backoff_and_leaves_one_that_was_told_to_stop() {
    let rig = TestRig::new("it-restart", 200);
    let mut text = std::fs::read_to_string(&rig.profile).unwrap();
    text.push_str("[up]\nrestart = \"on-failure\"\nrestart_backoff_s = 0.5\n");
    std::fs::write(&rig.profile, text).unwrap();
    let mut up = rig.spawn(&["up", "--process-per-service", "--only", "recorder"]);
    let pid_of = |line: String| -> u32 { line.rsplit(' ').next().unwrap().parse().unwrap() };
    let first =
        pid_of(up.line_where(10 * SECOND, |l| l.starts_with("service recorder pid")).expect("no recorder"));
    rig.wait_live("recorder");

    // Killed: `up` says so, waits its backoff and starts it again; it is back on the bus.
    let killed_at = Instant::now();
    signal(first, "KILL");
    up.line_where(5 * SECOND, |l| l == "service recorder failed; restart 1 in 0.5 s")
        .expect("no restart notice");
    let second =
        pid_of(up.line_where(5 * SECOND, |l| l.starts_with("service recorder pid")).expect("not restarted"));
    assert_ne!(first, second);
    rig.wait_live("recorder");
    eprintln!("recorder back on the bus {:?} after its SIGKILL", killed_at.elapsed());

    // Told to stop (SIGTERM, a clean exit): not a failure, so it stays stopped. The live
    // recorder leaving the bus with it shows it was the restarted process.
    signal(second, "TERM");
    assert!(
        up.line_where(3 * SECOND, |l| l.starts_with("service recorder")).is_none(),
        "a recorder that stopped cleanly was restarted"
    );
    assert!(!rig.live_services().iter().any(|(n, _)| n == "recorder"), "{:?}", rig.live_services());
    assert!(up.terminate(), "up should stop cleanly");
}

#[test]
fn a_sigkilled_recorder_leaves_every_flushed_message_readable() {
    let rig = TestRig::new("it-sigkill", 200);
    let _hub = {
        let r = rig.spawn(&["hub"]);
        r.line_where(10 * SECOND, |l| l.starts_with("hub:")).expect("hub did not start");
        r
    };
    let path = rig.dir.path().join("killed.mcap");
    let recorder = rig.spawn(&["record", "--out", path.to_str().unwrap()]);
    rig.wait_live("recorder");

    rig.run(&[
        "topic",
        "pub",
        "hand/state",
        "--json",
        &hand_state_json(0.125),
        "--count",
        "30",
        "--rate",
        "100",
    ]);
    wait_for(5 * SECOND, || (rig.wait_live("recorder")["received"] == 30).then_some(()))
        .expect("recorder did not receive the first 30 messages");
    // Three flush intervals: the chunk holding the 30 messages is closed and on disk.
    std::thread::sleep(Duration::from_millis(600));
    rig.run(&[
        "topic",
        "pub",
        "hand/state",
        "--json",
        &hand_state_json(0.9),
        "--count",
        "10",
        "--rate",
        "200",
        "--settle",
        "0s",
    ]);
    signal(recorder.child.id(), "KILL");
    drop(recorder);

    let recording = blindswitch_recording::read(&path).unwrap();
    assert!(!recording.complete, "a killed recorder cannot have written the summary");
    assert!(recording.messages.len() >= 30, "only {} messages recovered", recording.messages.len());
    for (i, m) in recording.messages.iter().enumerate() {
        let state = decode::<HandState>(&m.data).unwrap();
        if i < 30 {
            assert_eq!(state.seq, i as u32);
            assert_eq!(state.position_rad, [0.125; 16]);
        }
    }
}

#[test]
fn a_long_recording_is_split_into_whole_parts_and_the_oldest_go_once_the_cap_is_reached() {
    let rig = TestRig::new("it-rotate", 200);
    let _hub = {
        let r = rig.spawn(&["hub"]);
        r.line_where(10 * SECOND, |l| l.starts_with("hub:")).expect("hub did not start");
        r
    };
    let path = rig.dir.path().join("long.mcap");
    // Uncompressed, 1 MiB parts, 2 MiB kept: about 4.5 MB of tactile frames make five parts.
    let mut recorder = rig.spawn(&[
        "--set",
        "recorder.compression=\"none\"",
        "--set",
        "recorder.split_mb=1",
        "--set",
        "recorder.keep_mb=2",
        "record",
        "--out",
        path.to_str().unwrap(),
    ]);
    rig.wait_live("recorder");
    let frame = serde_json::json!({
        "stamp_ns": 0, "seq": 0, "source": "", "fresh": vec![true; 18], "raw": vec![32000; 1104],
    })
    .to_string();
    rig.run(&["topic", "pub", "tactile/raw", "--json", &frame, "--count", "2000", "--rate", "400"]);
    wait_for(10 * SECOND, || (rig.wait_live("recorder")["received"] == 2000).then_some(()))
        .expect("recorder did not receive the 2000 frames");
    recorder.terminate();

    let mut parts: Vec<std::path::PathBuf> = std::fs::read_dir(rig.dir.path())
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("long")))
        .collect();
    parts.sort();
    let names: Vec<String> =
        parts.iter().map(|p| p.file_name().unwrap().to_string_lossy().into_owned()).collect();
    assert!(!names.contains(&"long.mcap".to_owned()), "the first part is deleted: {names:?}");
    assert!(names.len() >= 2, "{names:?}");
    let on_disk: u64 = parts.iter().map(|p| std::fs::metadata(p).unwrap().len()).sum();
    // The cap holds for the finished parts; the part being written may add up to one more.
    assert!(on_disk <= 3 << 20, "{on_disk} bytes kept in {names:?}");
    let mut kept = 0;
    for p in &parts {
        let r = blindswitch_recording::read(p).unwrap();
        assert!(r.complete, "{} is a whole MCAP file", p.display());
        kept += r.messages.len();
    }
    assert!(kept > 400 && kept < 2000, "the newest frames are kept, the oldest gone: {kept}");
    eprintln!("parts kept {names:?}, {on_disk} bytes, {kept} of 2000 frames");
}

#[test]
fn metrics_serves_every_live_service_s_counters_in_a_prometheus_text_format_promtool_accepts() {
    let rig = TestRig::new("it-metrics", 200);
    let mut up = rig.spawn(&["up"]);
    rig.wait_live("world");
    rig.wait_live("recorder");
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let address = format!("127.0.0.1:{port}");
    let mut metrics = rig.spawn(&["metrics", "--http", &address]);
    metrics.line_where(10 * SECOND, |l| l.starts_with("metrics of rig it-metrics")).expect("metrics serves");
    let scrape = || {
        use std::io::{Read, Write};
        let mut s = std::net::TcpStream::connect(&address).unwrap();
        write!(s, "GET /metrics HTTP/1.1\r\nHost: {address}\r\nConnection: close\r\n\r\n").unwrap();
        let mut reply = String::new();
        s.read_to_string(&mut reply).unwrap();
        reply
    };
    // The world builds its scene before it publishes.
    let published = |reply: &str| {
        reply
            .lines()
            .find(|l| {
                l.starts_with("blindswitch_messages_published_total{rig=\"it-metrics\",service=\"world\"}")
            })
            .and_then(|l| l.rsplit(' ').next()?.parse::<u64>().ok())
    };
    // Each service's counters reach the scrape on their own schedule: wait until the world has
    // published and the recorder has received (one scrape can see the first before the second).
    let recorded = |reply: &str| {
        reply
            .lines()
            .find(|l| {
                l.starts_with("blindswitch_messages_received_total{rig=\"it-metrics\",service=\"recorder\"}")
            })
            .and_then(|l| l.rsplit(' ').next()?.parse::<u64>().ok())
    };
    let reply = wait_for(10 * SECOND, || {
        Some(scrape()).filter(|r| published(r).is_some_and(|n| n > 0) && recorded(r).is_some_and(|n| n > 0))
    })
    .expect("the world publishes and the recorder receives");
    assert!(reply.starts_with("HTTP/1.1 200"), "{reply}");
    assert!(reply.contains("content-type: text/plain; version=0.0.4"), "{reply}");
    let body = reply.split("\r\n\r\n").nth(1).unwrap().to_owned();
    for service in ["world", "recorder"] {
        assert!(
            body.contains(&format!("blindswitch_service_up{{rig=\"it-metrics\",service=\"{service}\"}} 1")),
            "{body}"
        );
    }
    let value = |metric: &str| -> u64 {
        let line =
            body.lines().find(|l| l.starts_with(metric)).unwrap_or_else(|| panic!("no {metric} in {body}"));
        line.rsplit(' ').next().unwrap().parse().unwrap()
    };
    assert!(value("blindswitch_messages_received_total{rig=\"it-metrics\",service=\"recorder\"}") > 0);
    // The counters count: a later scrape has seen more.
    std::thread::sleep(Duration::from_millis(500));
    let later = scrape();
    let later_body = later.split("\r\n\r\n").nth(1).unwrap();
    let again = later_body
        .lines()
        .find(|l| {
            l.starts_with("blindswitch_messages_received_total{rig=\"it-metrics\",service=\"recorder\"}")
        })
        .and_then(|l| l.rsplit(' ').next()?.parse::<u64>().ok())
        .unwrap();
    assert!(again > value("blindswitch_messages_received_total{rig=\"it-metrics\",service=\"recorder\"}"));

    // Prometheus's own checker (Debian's promtool, installed by scripts/install-test-tools.sh).
    let check = std::process::Command::new("promtool")
        .args(["check", "metrics"])
        .stdin(std::process::Stdio::piped())
        .output_with_stdin(&body)
        .expect("promtool is missing: run scripts/install-test-tools.sh (Debian's prometheus package)");
    assert!(
        check.status.success(),
        "promtool: {}{}",
        String::from_utf8_lossy(&check.stdout),
        String::from_utf8_lossy(&check.stderr)
    );
    assert!(metrics.terminate(), "metrics stops cleanly");
    assert!(up.terminate());
}

/// `Command::output` with `input` written to the child's stdin.
trait OutputWithStdin {
    fn output_with_stdin(&mut self, input: &str) -> std::io::Result<std::process::Output>;
}

impl OutputWithStdin for std::process::Command {
    fn output_with_stdin(&mut self, input: &str) -> std::io::Result<std::process::Output> {
        use std::io::Write;
        let mut child =
            self.stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped()).spawn()?;
        child.stdin.take().expect("piped stdin").write_all(input.as_bytes())?;
        child.wait_with_output()
    }
}

/// A protobuf field's value, as much as the skin picture's check needs.
enum Field {
    Varint(u64),
    Fixed32(u32),
    Bytes(Vec<u8>),
}

impl Field {
    fn as_u32(&self) -> u32 {
        match self {
            Field::Fixed32(v) => *v,
            Field::Varint(v) => u32::try_from(*v).unwrap(),
            Field::Bytes(_) => panic!("not a number"),
        }
    }
    fn bytes(&self) -> &[u8] {
        match self {
            Field::Bytes(b) => b,
            _ => panic!("not bytes"),
        }
    }
}

/// The top-level fields of a protobuf message by number (wire types 0, 2, 5; a test of the
/// bridge, not a decoder for outside input).
fn protobuf_fields(mut b: &[u8]) -> std::collections::BTreeMap<u64, Field> {
    fn varint(b: &mut &[u8]) -> u64 {
        let (mut v, mut shift) = (0u64, 0);
        loop {
            let byte = b[0];
            *b = &b[1..];
            v |= u64::from(byte & 0x7f) << shift;
            if byte & 0x80 == 0 {
                return v;
            }
            shift += 7;
        }
    }
    let mut fields = std::collections::BTreeMap::new();
    while !b.is_empty() {
        let key = varint(&mut b);
        let value = match key & 7 {
            0 => Field::Varint(varint(&mut b)),
            2 => {
                let n = usize::try_from(varint(&mut b)).unwrap();
                let (v, rest) = b.split_at(n);
                b = rest;
                Field::Bytes(v.to_vec())
            }
            5 => {
                let (v, rest) = b.split_at(4);
                b = rest;
                Field::Fixed32(u32::from_le_bytes(v.try_into().unwrap()))
            }
            t => panic!("wire type {t}"),
        };
        fields.insert(key >> 3, value);
    }
    fields
}

#[test]
fn foxglove_serves_every_topic_live_with_its_ros2_schema_and_a_client_decodes_hand_state() {
    use tungstenite::client::IntoClientRequest;
    let rig = TestRig::new("it-foxglove", 200);
    let mut up = rig.spawn(&["up", "--only", "world"]);
    rig.wait_live("world");
    let bridge = rig.spawn(&["foxglove", "--port", "0"]);
    let line = bridge
        .line_where(20 * SECOND, |l| l.starts_with("foxglove: rig it-foxglove on "))
        .expect("bridge up");
    let url = line.split_whitespace().nth(4).unwrap().to_owned();

    // A Foxglove client: the SDK's subprotocol, then serverInfo and advertise.
    let mut request = url.as_str().into_client_request().unwrap();
    request.headers_mut().insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let (mut ws, response) = tungstenite::connect(request).expect("connect to the bridge");
    assert_eq!(response.headers()["sec-websocket-protocol"], "foxglove.sdk.v1");
    let deadline = Instant::now() + 10 * SECOND;
    let mut channels: Vec<serde_json::Value> = Vec::new();
    while channels.len() < 17 && Instant::now() < deadline {
        if let tungstenite::Message::Text(text) = ws.read().unwrap() {
            let m: serde_json::Value = serde_json::from_str(&text).unwrap();
            if m["op"] == "advertise" {
                channels.extend(m["channels"].as_array().unwrap().iter().cloned());
            }
        }
    }
    assert_eq!(channels.len(), 17, "every topic and the three views advertised: {channels:?}");
    let hand = channels.iter().find(|c| c["topic"] == "bs/it-foxglove/hand/state").expect("hand/state");
    assert_eq!(hand["encoding"], "cdr");
    assert_eq!(hand["schemaName"], HandState::TYPE_NAME);
    assert_eq!(hand["schemaEncoding"], "ros2msg");
    assert_eq!(hand["schema"], HandState::DEFINITION, "the .msg text the recorder writes");

    let skin = channels.iter().find(|c| c["topic"] == "bs/it-foxglove/view/skin").expect("view/skin");
    assert_eq!((&skin["encoding"], &skin["schemaName"]), (&"protobuf".into(), &"foxglove.RawImage".into()));
    for view in ["attention", "trial"] {
        let c = channels.iter().find(|c| c["topic"] == format!("bs/it-foxglove/view/{view}")).expect(view);
        assert_eq!((&c["encoding"], &c["schemaEncoding"]), (&"json".into(), &"jsonschema".into()), "{c}");
    }

    let subscribe = serde_json::json!({"op": "subscribe", "subscriptions": [
        {"id": 7, "channelId": hand["id"]}, {"id": 8, "channelId": skin["id"]},
    ]});
    ws.send(tungstenite::Message::Text(subscribe.to_string().into())).unwrap();
    let (mut states, mut pictures) = (Vec::new(), Vec::new());
    while (states.len() < 5 || pictures.is_empty()) && Instant::now() < deadline + 10 * SECOND {
        if let tungstenite::Message::Binary(frame) = ws.read().unwrap() {
            // opcode 1 (message data), u32 subscription id, u64 log time, the payload.
            assert_eq!(frame[0], 1);
            match u32::from_le_bytes(frame[1..5].try_into().unwrap()) {
                7 => states.push(decode::<HandState>(&frame[13..]).expect("a HandState in CDR")),
                8 => pictures.push(protobuf_fields(&frame[13..])),
                id => panic!("subscription {id}"),
            }
        }
    }
    assert!(states.len() >= 5);
    // The skin picture: a foxglove.RawImage of 28 x 26 taxel cells, 6 pixels each, RGB8.
    let picture = &pictures[0];
    let (width, height) = (picture[&2].as_u32(), picture[&3].as_u32());
    assert_eq!((width, height), (168, 156));
    assert_eq!(picture[&4].bytes(), b"rgb8");
    assert_eq!(picture[&5].as_u32(), 3 * width);
    assert_eq!(picture[&6].bytes().len(), (3 * width * height) as usize);
    assert!(states.windows(2).all(|w| w[1].stamp_ns > w[0].stamp_ns), "in order, live");
    assert!(
        states.iter().all(|s| s.position_rad.iter().all(|p| p.is_finite() && p.abs() < 2.0)),
        "{:?}",
        states[0]
    );
    drop(ws);
    drop(bridge);
    assert!(up.terminate());
}
