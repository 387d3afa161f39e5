//! `blindswitch dataset build` on real demonstrations: segments match the teacher's labels to
//! the tick, values de-normalise to what was recorded, and a broken file is named and skipped.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]

use std::path::Path;

use blindswitch_integration::{segment_rows, TestRig};
use blindswitch_schemas::{decode, HandState};

use blindswitch_schemas::timing::TICK_NS;

#[test]
fn a_dataset_keeps_the_labels_and_values_and_skips_broken_files() {
    let rig = TestRig::new("it-dataset", 200);
    let demos = rig.dir.path().join("demos");
    let out = rig.dir.path().join("dataset");
    rig.run(&[
        "collect",
        "--out",
        demos.to_str().unwrap(),
        "--objects",
        "trained-b",
        "--positions",
        "3",
        "--reps",
        "1",
    ]);
    // A truncated recording and a foreign file beside the good ones.
    let first = std::fs::read_dir(&demos)
        .unwrap()
        .filter_map(Result::ok)
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
        .unwrap();
    let bytes = std::fs::read(&first).unwrap();
    std::fs::write(demos.join("zz-cut.mcap"), &bytes[..bytes.len() / 3]).unwrap();
    let sidecar = std::fs::read_to_string(first.with_extension("json")).unwrap();
    let name = first.file_name().unwrap().to_str().unwrap();
    std::fs::write(demos.join("zz-cut.json"), sidecar.replace(name, "zz-cut.mcap")).unwrap();
    std::fs::write(demos.join("zz-foreign.json"), "{\"hello\": 1}").unwrap();

    let output = rig
        .command(&[
            "dataset",
            "build",
            "--demos",
            demos.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--val-fraction",
            "0.34",
        ])
        .output()
        .unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("zz-cut.mcap") && stderr.contains("cut off"), "{stderr}");
    assert!(stderr.contains("zz-foreign.json"), "{stderr}");

    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap()).unwrap();
    let train = manifest["train"]["demos"].as_array().unwrap();
    let val = manifest["val"]["demos"].as_array().unwrap();
    assert_eq!(train.len() + val.len(), 3);
    assert!(!val.is_empty());

    for entry in train.iter().chain(val) {
        // Segment boundaries are the teacher's, to the tick.
        let side: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(demos.join(format!("{}.json", entry["name"].as_str().unwrap())))
                .unwrap(),
        )
        .unwrap();
        let start = side["start_ns"].as_u64().unwrap();
        let expected: Vec<(String, u64, u64)> = segment_rows(&side["timeline"], "start_ns", "end_ns")
            .into_iter()
            .map(|(name, a, b)| (name, (a - start) / TICK_NS, (b - start) / TICK_NS))
            .collect();
        let got = segment_rows(&entry["segments"], "start", "end");
        assert_eq!(got, expected, "{}", entry["name"]);
    }

    // De-normalising the training tensor gives back the recorded joint angles at each tick.
    let bytes = std::fs::read(out.join("train.safetensors")).unwrap();
    let tensors = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let joints = tensors.tensor("joints").unwrap();
    let t = manifest["train"]["max_len"].as_u64().unwrap() as usize;
    assert_eq!(joints.shape(), [train.len(), t, 16]);
    let values: Vec<f32> =
        joints.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    assert!(values.iter().all(|v| (0.1 - 1e-5..=0.9 + 1e-5).contains(v)), "scaled values leave [0.1, 0.9]");
    let bounds = &manifest["bounds"]["joints"];
    let (lo, hi) = (bounds["min"].as_array().unwrap(), bounds["max"].as_array().unwrap());
    let entry = &train[0];
    let recording = blindswitch_recording::read(Path::new(entry["recording"].as_str().unwrap())).unwrap();
    let side: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(demos.join(format!("{}.json", entry["name"].as_str().unwrap()))).unwrap(),
    )
    .unwrap();
    let start = side["start_ns"].as_u64().unwrap();
    let states: Vec<HandState> = recording
        .messages
        .iter()
        .filter(|m| m.topic.ends_with("hand/state"))
        .map(|m| decode::<HandState>(&m.data).unwrap())
        .collect();
    for k in [0usize, 5, 20] {
        let state = states.iter().find(|s| s.stamp_ns == start + k as u64 * TICK_NS).unwrap();
        for j in [0usize, 1, 12] {
            let (lo, hi) = (lo[j].as_f64().unwrap() as f32, hi[j].as_f64().unwrap() as f32);
            let scaled = values[k * 16 + j];
            let back = lo + (scaled - 0.1) * (hi - lo) / 0.8;
            assert!(
                (back - state.position_rad[j] as f32).abs() < 1e-4,
                "tick {k} joint {j}: {back} vs {}",
                state.position_rad[j]
            );
        }
    }
}
