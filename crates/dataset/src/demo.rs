//! One demonstration: its sidecar and recording, resampled to the 10 Hz policy ticks.

use std::path::{Path, PathBuf};

use blindswitch_inputs::{clip_tactile, Baseline};
use blindswitch_schemas::layout::JOINTS;
use blindswitch_schemas::timing::TICK_NS;
use blindswitch_schemas::{decode, HandState, SubTask, TactileFrame, TeacherState};
use serde::{Deserialize, Serialize};

/// A demonstration could not be read. Names the file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DemoError {
    /// The sidecar is missing or unreadable.
    #[error("{path}: {reason}")]
    Sidecar {
        /// The sidecar file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The recording cannot be read.
    #[error(transparent)]
    Recording(#[from] blindswitch_recording::RecordingError),
    /// The recording lacks what a demonstration needs, or is cut off.
    #[error("{path}: {reason}")]
    Incomplete {
        /// The recording.
        path: PathBuf,
        /// What is missing.
        reason: String,
    },
}

/// The sidecar of one demonstration (`<name>.json`, next to `<name>.mcap`): what `collect`
/// writes and `dataset build` reads, one type for both. Fields an older `collect` did not
/// write read as their defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sidecar {
    /// The recording's file name (or, in `collect`'s summary, its path).
    pub recording: String,
    /// Bottle.
    pub object: String,
    /// Trained set or not.
    pub trained: bool,
    /// Start offset from the window centre, in metres.
    pub initial_offset_m: f64,
    /// The world's seed for the demonstration.
    pub seed: u64,
    /// Which run of this bottle and offset.
    #[serde(default)]
    pub repetition: u32,
    /// Sim time of the first tick, in nanoseconds.
    pub start_ns: u64,
    /// Sim time of the last tick, in nanoseconds.
    pub end_ns: u64,
    /// Its length, in seconds.
    #[serde(default)]
    pub duration_s: f64,
    /// Whether the cap opened.
    #[serde(default)]
    pub opened: bool,
    /// Opening attempts (flicks).
    #[serde(default)]
    pub attempts: u32,
    /// Slides of the bottle.
    #[serde(default)]
    pub slides: usize,
    /// Whether `collect` kept it (a rejected one is under `rejected/`).
    pub kept: bool,
    /// Why it was not kept.
    #[serde(default)]
    pub reason: Option<String>,
    /// The teacher's sub-tasks in order.
    #[serde(default)]
    pub timeline: Vec<TimelineSegment>,
    /// The software that recorded it.
    #[serde(default)]
    pub software: String,
    /// The kind of rig it was recorded on: `sim`, `emulated` or `real` (older sidecars: sim).
    #[serde(default = "sim_kind")]
    pub rig: String,
    /// The rig's calibration it was recorded with: a digest of the hand's zero file and the
    /// skin's baseline file (`calibration::Calibration::id`); empty on the sim rig.
    #[serde(default)]
    pub calibration: String,
}

fn sim_kind() -> String {
    "sim".into()
}

/// One sub-task of a demonstration's timeline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TimelineSegment {
    /// `grasp`, `open`, `retract`, `slide` or `done` ([`SubTask::name`]).
    pub subtask: String,
    /// Slide direction of a slide segment (-1, +1), else 0.
    pub direction: i8,
    /// Sim time of its first tick, in nanoseconds.
    pub start_ns: u64,
    /// Sim time of its last tick, in nanoseconds.
    pub end_ns: u64,
}

/// A demonstration at 10 Hz, before scaling.
#[derive(Debug, Clone)]
pub struct Demo {
    /// The demonstration's name (its files' stem).
    pub name: String,
    /// Its recording.
    pub recording: PathBuf,
    /// Bottle.
    pub object: String,
    /// Trained set or not.
    pub trained: bool,
    /// Start offset from the window centre, in metres.
    pub initial_offset_m: f64,
    /// Seed.
    pub seed: u64,
    /// Tick stamps, in nanoseconds.
    pub ticks_ns: Vec<u64>,
    /// Joint positions per tick, in radians.
    pub joints: Vec<[f32; JOINTS]>,
    /// Joint torques per tick, normalised units.
    pub torques: Vec<[f32; JOINTS]>,
    /// Baseline-subtracted, clipped tactile counts per tick.
    pub tactile: Vec<Vec<f32>>,
    /// The teacher's sub-task per tick.
    pub subtasks: Vec<SubTask>,
    /// The kind of rig it was recorded on ([`Sidecar::rig`]).
    pub rig: String,
    /// The calibration it was recorded with ([`Sidecar::calibration`]).
    pub calibration: String,
}

/// The newest sample at or before each tick (zero-order hold); before the first, the first.
pub fn hold_at<T: Clone>(samples: &[(u64, T)], ticks: &[u64]) -> Vec<T> {
    let mut out = Vec::with_capacity(ticks.len());
    let mut i = 0;
    for &t in ticks {
        while i + 1 < samples.len() && samples[i + 1].0 <= t {
            i += 1;
        }
        out.push(samples[i].1.clone());
    }
    out
}

/// Per-taxel no-contact baseline: the first fresh reading of every patch at the start.
fn baseline(frames: &[(u64, TactileFrame)]) -> Option<Vec<f32>> {
    let mut base = Baseline::default();
    frames.iter().find(|(_, f)| base.feed(f)).map(|_| base.values)
}

/// The demonstration sidecars (`<name>.json`, not `collection.json`) of a folder, sorted.
pub fn sidecars(dir: &Path) -> std::io::Result<Vec<std::path::PathBuf>> {
    let mut paths: Vec<std::path::PathBuf> = std::fs::read_dir(dir)?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| {
            p.extension().is_some_and(|x| x == "json")
                && p.file_name().is_some_and(|n| n != "collection.json")
        })
        .collect();
    paths.sort();
    Ok(paths)
}

/// Reads one demonstration from its sidecar (`<name>.json`, next to `<name>.mcap`).
pub fn read_demo(sidecar_path: &Path) -> Result<Demo, DemoError> {
    let sidecar_err = |reason: String| DemoError::Sidecar { path: sidecar_path.to_owned(), reason };
    let text = std::fs::read_to_string(sidecar_path).map_err(|e| sidecar_err(e.to_string()))?;
    let side: Sidecar = serde_json::from_str(&text).map_err(|e| sidecar_err(e.to_string()))?;
    if !side.kept {
        return Err(sidecar_err("the demonstration was not kept by collect".into()));
    }
    let dir = sidecar_path.parent().unwrap_or(Path::new("."));
    let file = Path::new(&side.recording)
        .file_name()
        .map(|n| dir.join(n))
        .unwrap_or_else(|| dir.join(&side.recording));
    let recording = blindswitch_recording::read(&file)?;
    let incomplete = |reason: String| DemoError::Incomplete { path: file.clone(), reason };
    if let Some(why) = &recording.cut_off {
        return Err(incomplete(format!("cut off ({why})")));
    }
    let in_span = |stamp: u64| (side.start_ns..=side.end_ns).contains(&stamp);
    let mut states = Vec::new();
    let mut frames = Vec::new();
    let mut labels = Vec::new();
    for m in &recording.messages {
        let bad = |e: blindswitch_schemas::DecodeError| incomplete(format!("{}: {e}", m.topic));
        if m.topic.ends_with("/hand/state") {
            let s = decode::<HandState>(&m.data).map_err(bad)?;
            if in_span(s.stamp_ns) {
                states.push((s.stamp_ns, s));
            }
        } else if m.topic.ends_with("/tactile/raw") {
            let f = decode::<TactileFrame>(&m.data).map_err(bad)?;
            if in_span(f.stamp_ns) {
                frames.push((f.stamp_ns, f));
            }
        } else if m.topic.ends_with("/teacher/state") {
            let l = decode::<TeacherState>(&m.data).map_err(bad)?;
            if in_span(l.stamp_ns) {
                labels.push((l.stamp_ns, l.subtask));
            }
        }
    }
    if states.is_empty() || frames.is_empty() || labels.is_empty() {
        return Err(incomplete(format!(
            "{} hand states, {} tactile frames, {} teacher labels between {} and {} ns",
            states.len(),
            frames.len(),
            labels.len(),
            side.start_ns,
            side.end_ns
        )));
    }
    let base = baseline(&frames).ok_or_else(|| incomplete("no full refresh of the skin".into()))?;
    let ticks: Vec<u64> = (side.start_ns..=side.end_ns).step_by(TICK_NS as usize).collect();
    let held_states = hold_at(&states, &ticks);
    let held_frames = hold_at(&frames, &ticks);
    Ok(Demo {
        name: sidecar_path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default(),
        recording: file,
        object: side.object,
        trained: side.trained,
        initial_offset_m: side.initial_offset_m,
        seed: side.seed,
        joints: held_states.iter().map(|s| s.position_rad.map(|v| v as f32)).collect(),
        torques: held_states.iter().map(|s| s.torque.map(|v| v as f32)).collect(),
        tactile: held_frames
            .iter()
            .map(|f| f.raw.iter().zip(&base).map(|(r, b)| clip_tactile(f32::from(*r), *b)).collect())
            .collect(),
        subtasks: hold_at(&labels, &ticks),
        ticks_ns: ticks,
        rig: side.rig,
        calibration: side.calibration,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn holding_takes_the_newest_sample_at_or_before_each_tick() {
        let samples = [(0u64, 'a'), (30, 'b'), (100, 'c'), (190, 'd')];
        assert_eq!(hold_at(&samples, &[0, 100, 200]), vec!['a', 'c', 'd']);
        assert_eq!(hold_at(&samples, &[99, 101]), vec!['b', 'c']);
        // A 100 Hz sine resampled to 10 Hz keeps the value at each tick exactly.
        let sine: Vec<(u64, f64)> = (0..1000).map(|i| (i * 10, (i as f64 * 0.01).sin())).collect();
        let ticks: Vec<u64> = (0..100).map(|k| k * 100).collect();
        let held = hold_at(&sine, &ticks);
        for (k, v) in held.iter().enumerate() {
            assert_eq!(*v, ((k * 10) as f64 * 0.01).sin());
        }
    }

    #[test]
    fn a_sidecar_reads_back_as_written_and_one_of_an_older_collect_takes_the_defaults() {
        let side = Sidecar {
            recording: "demo-003.mcap".into(),
            object: "trained-b".into(),
            trained: true,
            initial_offset_m: -0.0075,
            seed: 11,
            repetition: 1,
            start_ns: 1_000_000_000,
            end_ns: 9_000_000_000,
            duration_s: 8.0,
            opened: true,
            attempts: 2,
            slides: 1,
            kept: true,
            reason: None,
            timeline: vec![TimelineSegment {
                subtask: SubTask::Slide.name().into(),
                direction: -1,
                start_ns: 2_000_000_000,
                end_ns: 3_000_000_000,
            }],
            software: "blindswitch 0.1.0".into(),
            rig: "emulated".into(),
            calibration: "3f2a".into(),
        };
        let text = serde_json::to_string_pretty(&side).unwrap();
        assert_eq!(serde_json::from_str::<Sidecar>(&text).unwrap(), side);
        let old = r#"{"recording": "d.mcap", "object": "trained-a", "trained": true,
            "initial_offset_m": 0.0, "seed": 3, "start_ns": 5, "end_ns": 9, "kept": false}"#;
        let old: Sidecar = serde_json::from_str(old).unwrap();
        assert_eq!((old.repetition, old.attempts, old.timeline.len(), old.kept), (0, 0, 0, false));
        assert_eq!((old.rig.as_str(), old.calibration.as_str()), ("sim", ""));
    }
}
