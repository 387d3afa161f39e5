//! `blindswitch collect` end to end: world, the teacher and the recorder on one rig, one
//! MCAP file and sidecar per demonstration, reproducible for a seed.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]

use std::path::Path;

use blindswitch_integration::{segment_rows, TestRig};
use blindswitch_schemas::{decode, HandState, SubTask, TeacherState};

fn collect(rig: &TestRig, out: &Path, extra: &[&str]) -> serde_json::Value {
    let mut args = vec!["collect", "--out", out.to_str().unwrap(), "--objects", "trained-a", "--reps", "1"];
    args.extend_from_slice(extra);
    rig.run(&args);
    serde_json::from_str(&std::fs::read_to_string(out.join("collection.json")).unwrap()).unwrap()
}

#[test]
fn demonstrations_open_the_cap_both_ways_and_labels_match_the_recording() {
    let rig = TestRig::new("it-collect", 200);
    let out = rig.dir.path().join("demos");
    let manifest = collect(&rig, &out, &["--positions", "3"]);
    assert_eq!(manifest["kept"], 3, "{manifest:#}");
    // Where each opening attempt ends, the thumb's touch tells whether it opened the cap.
    let png = rig.dir.path().join("cues.png");
    let cues =
        rig.run(&["analyze", "cues", "--demos", out.to_str().unwrap(), "--png", png.to_str().unwrap()]);
    // (At -30 mm the press on the shut lid pushes the bottle further in: 6 slides.)
    assert!(cues.starts_with("10 opening attempts in 3 demonstrations (3 opened, 7 not)"), "{cues}");
    let thumb = cues.lines().find(|l| l.starts_with("thumb tactile")).unwrap();
    assert_eq!(thumb.split_whitespace().nth(2), Some("100.0%"), "{cues}");
    assert!(png.metadata().unwrap().len() > 1000, "the plot is written");
    let demos = manifest["demonstrations"].as_array().unwrap();
    let directions: Vec<i64> = demos
        .iter()
        .flat_map(|d| d["timeline"].as_array().unwrap().iter().map(|s| s["direction"].as_i64().unwrap()))
        .filter(|d| *d != 0)
        .collect();
    assert!(directions.contains(&1) && directions.contains(&-1), "{directions:?}");
    for demo in demos {
        assert_eq!(demo["opened"], true);
        let recording = blindswitch_recording::read(Path::new(demo["recording"].as_str().unwrap())).unwrap();
        assert!(recording.complete);
        // Segment boundaries in the sidecar are the teacher's labels in the recording, to the tick.
        let (start, end) = (demo["start_ns"].as_u64().unwrap(), demo["end_ns"].as_u64().unwrap());
        let labels: Vec<TeacherState> = recording
            .messages
            .iter()
            .filter(|m| m.topic.ends_with("teacher/state"))
            .map(|m| decode::<TeacherState>(&m.data).unwrap())
            .filter(|l| (start..=end).contains(&l.stamp_ns))
            .collect();
        let mut from_recording: Vec<(String, u64, u64)> = Vec::new();
        for l in &labels {
            match from_recording.last_mut() {
                Some(s) if s.0 == l.subtask.name() => s.2 = l.stamp_ns,
                _ => from_recording.push((l.subtask.name().to_owned(), l.stamp_ns, l.stamp_ns)),
            }
        }
        let from_sidecar = segment_rows(&demo["timeline"], "start_ns", "end_ns");
        assert_eq!(from_sidecar, from_recording);
        assert_eq!(labels.first().unwrap().subtask, SubTask::Grasp);
        assert!(labels.last().unwrap().finished);
        // The recording holds the demonstration's first state, at its start.
        assert!(recording.messages.iter().filter(|m| m.topic.ends_with("hand/state")).any(|m| decode::<
            HandState,
        >(
            &m.data
        )
        .unwrap()
        .stamp_ns
            == start));
    }
}

#[test]
fn the_same_seed_gives_the_same_demonstration() {
    let rig = TestRig::new("it-collect-det", 200);
    let states = |out: &Path| -> Vec<(u64, [u64; 16])> {
        let manifest = collect(&rig, out, &["--positions", "1", "--range-m", "0.0", "--seed", "9"]);
        let path = manifest["demonstrations"][0]["recording"].as_str().unwrap().to_owned();
        let start = manifest["demonstrations"][0]["start_ns"].as_u64().unwrap();
        let end = manifest["demonstrations"][0]["end_ns"].as_u64().unwrap();
        blindswitch_recording::read(Path::new(&path))
            .unwrap()
            .messages
            .iter()
            .filter(|m| m.topic.ends_with("hand/state"))
            .map(|m| decode::<HandState>(&m.data).unwrap())
            .filter(|s| (start..=end).contains(&s.stamp_ns))
            .map(|s| (s.stamp_ns - start, s.position_rad.map(f64::to_bits)))
            .collect()
    };
    let a = states(&rig.dir.path().join("a"));
    let b = states(&rig.dir.path().join("b"));
    assert!(a.len() > 300, "{} states", a.len());
    let first_difference = a.iter().zip(&b).position(|(x, y)| x != y);
    assert_eq!(first_difference, None, "runs differ at state {first_difference:?}");
    assert_eq!(a.len(), b.len());
}
