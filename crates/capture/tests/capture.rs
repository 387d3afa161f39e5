//! A capture with real Zenoh sessions in one process: one subscription, files opened and
//! closed on it, each holding exactly what arrived while it was open.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]

use blindswitch_bus::{BusOverrides, Hub, Node, RigProfile};
use blindswitch_capture::{Capture, RecorderSettings};
use blindswitch_schemas::keys::Topic;
use blindswitch_schemas::{HandState, TactileFrame};

fn profile(rig: &str) -> RigProfile {
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let mut p = RigProfile::load("sim").unwrap();
    p.apply(&BusOverrides::own_hub(rig, &format!("tcp/127.0.0.1:{port}"))).unwrap();
    p
}

/// A hub, a node on it, a capture on the node and a folder for its files.
struct Rig {
    hub: Hub,
    node: Node,
    capture: Capture,
    dir: tempfile::TempDir,
}

impl Rig {
    async fn start(rig: &str, settings: &RecorderSettings) -> Rig {
        let p = profile(rig);
        let hub = Hub::start(&p, &blindswitch_bus::access::AccessTable::new(&[])).await.unwrap();
        let node = Node::start(&p, "capturer").await.unwrap();
        let capture = Capture::start(&node, &p, settings).await.unwrap();
        Rig { hub, node, capture, dir: tempfile::tempdir().unwrap() }
    }

    async fn stop(self) {
        drop(self.capture);
        self.node.close().await;
        self.hub.close().await;
    }
}

/// Zenoh hands a message to its subscribers after publish returns: time for what was published
/// to land before the next step.
async fn land() {
    tokio::time::sleep(std::time::Duration::from_millis(300)).await;
}

/// The stamps of a file's hand states, and how many tactile frames it holds.
fn contents(path: &std::path::Path) -> (Vec<u64>, usize) {
    let recording = blindswitch_recording::read(path).unwrap();
    assert!(recording.complete, "{} is closed properly", path.display());
    let hands = recording
        .messages
        .iter()
        .filter(|m| m.topic.ends_with("/hand/state"))
        .map(|m| m.log_time_ns)
        .collect();
    let frames = recording.messages.iter().filter(|m| m.topic.ends_with("/tactile/raw")).count();
    (hands, frames)
}

#[tokio::test(flavor = "multi_thread")]
async fn each_file_holds_exactly_what_came_while_it_was_open_and_no_excluded_topic() {
    let settings = RecorderSettings { exclude: vec![Topic::TactileRaw], ..Default::default() };
    let rig = Rig::start("t-capture", &settings).await;
    let (node, capture, dir) = (&rig.node, &rig.capture, &rig.dir);
    capture.settle().await;
    let hands = node.publisher::<HandState>(Topic::HandState).await.unwrap();
    let frames = node.publisher::<TactileFrame>(Topic::TactileRaw).await.unwrap();
    let mut state = HandState::default();
    let mut frame = TactileFrame::default();
    let mut publish = async |from: u64, to: u64| {
        for stamp in from..to {
            hands.publish(stamp, &mut state).await.unwrap();
            frames.publish(stamp, &mut frame).await.unwrap();
        }
    };
    publish(0, 10).await;
    land().await;
    let (first, second) = (dir.path().join("first.mcap"), dir.path().join("second.mcap"));
    capture.open(&first).unwrap();
    publish(10, 20).await;
    land().await;
    let report = capture.close().await.unwrap();
    assert_eq!(report.written.values().sum::<u64>(), 10, "{report:?}");
    publish(20, 30).await;
    land().await;
    capture.open(&second).unwrap();
    publish(30, 35).await;
    land().await;
    capture.close().await.unwrap();
    assert!(capture.close().await.is_err(), "nothing is open");
    assert_eq!(contents(&first), ((10..20).collect(), 0));
    assert_eq!(contents(&second), ((30..35).collect(), 0));
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread")]
async fn a_file_that_cannot_be_created_is_an_error_naming_it_and_the_capture_goes_on() {
    let rig = Rig::start("t-capture-err", &RecorderSettings::default()).await;
    let (node, capture, dir) = (&rig.node, &rig.capture, &rig.dir);
    // A folder that is a file: no recording can be made under it.
    std::fs::write(dir.path().join("not-a-folder"), b"").unwrap();
    let impossible = dir.path().join("not-a-folder").join("trial.mcap");
    let e = format!("{:#}", capture.open(&impossible).unwrap_err());
    assert!(e.contains("not-a-folder/trial.mcap"), "{e}");
    assert!(capture.close().await.is_err(), "nothing was opened");
    let path = dir.path().join("next.mcap");
    capture.open(&path).unwrap();
    let hands = node.publisher::<HandState>(Topic::HandState).await.unwrap();
    hands.publish(7, &mut HandState::default()).await.unwrap();
    land().await;
    capture.close().await.unwrap();
    assert_eq!(contents(&path), (vec![7], 0));
    rig.stop().await;
}
