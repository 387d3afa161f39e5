//! Building a dataset from a folder of demonstrations.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use blindswitch_schemas::layout::{
    thumb_values, AXES, JOINTS, PATCHES, TACTILE_VALUES, THUMB_TACTILE_VALUES,
};
use blindswitch_schemas::SubTask;
use safetensors::tensor::{Dtype, TensorView};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use blindswitch_schemas::timing::TICK_NS;

use crate::demo::{read_demo, Demo};
use blindswitch_inputs::{tactile_channel, Bounds, ModalityBounds, CLIP_COUNTS, HIGH, LOW, TACTILE_MIN_SPAN};

/// How a dataset is built.
#[derive(Debug, Clone)]
pub struct BuildOptions {
    /// The folder `blindswitch collect` wrote.
    pub demos_dir: PathBuf,
    /// Where the dataset goes.
    pub out_dir: PathBuf,
    /// Share of the demonstrations held out for validation.
    pub val_fraction: f64,
    /// Picks which demonstrations are held out.
    pub seed: u64,
    /// Build one dataset of demonstrations of different kinds of rig or calibrations (by
    /// default refused: a model would learn two hands as one).
    pub mix_rigs: bool,
}

/// A dataset could not be built.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BuildError {
    /// A file could not be read or written.
    #[error("{path}: {reason}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// No demonstration could be read.
    #[error("{0}: no readable demonstrations")]
    Empty(PathBuf),
    /// The demonstrations come from different rigs or calibrations.
    #[error("{dir}: demonstrations of different {what}: {found}; build one dataset per rig, or pass --mix-rigs to mix them anyway")]
    Mixed {
        /// The demonstrations' folder.
        dir: PathBuf,
        /// `kinds of rig` or `calibrations`.
        what: &'static str,
        /// Each value with how many demonstrations have it and the first of them.
        found: String,
    },
}

/// A sub-task segment of a demonstration, in tick indices (end inclusive).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Segment {
    /// `grasp`, `open`, `retract`, `slide` or `done`.
    pub subtask: String,
    /// First tick.
    pub start: usize,
    /// Last tick.
    pub end: usize,
}

/// One demonstration in the manifest.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DemoEntry {
    /// Name.
    pub name: String,
    /// Its recording.
    pub recording: String,
    /// Bottle.
    pub object: String,
    /// Trained set or not.
    pub trained: bool,
    /// Start offset from the window centre, in metres.
    pub initial_offset_m: f64,
    /// Seed.
    pub seed: u64,
    /// Ticks (valid rows of its tensors).
    pub length: usize,
    /// Sub-task segments.
    pub segments: Vec<Segment>,
    /// The kind of rig it was recorded on (`sim`, `emulated`, `real`).
    #[serde(default = "sim_kind")]
    pub rig: String,
    /// The rig's calibration id it was recorded with (empty on the sim rig).
    #[serde(default)]
    pub calibration: String,
    /// Ticks at which the sub-task switches (the first tick of each segment but the first).
    pub switches: Vec<usize>,
}

/// One split's tensors and demonstrations.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Split {
    /// The safetensors file, relative to the manifest.
    pub file: String,
    /// Padded sequence length of its tensors.
    pub max_len: usize,
    /// Its demonstrations, in tensor order.
    pub demos: Vec<DemoEntry>,
}

/// The dataset's description: everything a model needs to undo the preparation.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Manifest {
    /// Format version of this manifest.
    pub format: u32,
    /// Software that built it.
    pub software: String,
    /// Sim time between samples, in nanoseconds (10 Hz).
    pub tick_ns: u64,
    /// Tactile values are clipped to +-this (counts) before scaling.
    pub clip_counts: f32,
    /// The scaled range.
    pub range: [f32; 2],
    /// Tensor names and their per-tick sizes.
    pub layout: Vec<(String, usize)>,
    /// Scaling bounds.
    pub bounds: ModalityBounds,
    /// The training split.
    pub train: Split,
    /// The validation split.
    pub val: Split,
    /// SHA-256 of the tensor files (train, then val), hex.
    pub content_hash: String,
    /// The kind of rig of its demonstrations: `sim`, `emulated`, `real`, or `mixed`.
    #[serde(default = "sim_kind")]
    pub rig: String,
    /// The calibration ids of its demonstrations, each once (none on the sim rig).
    #[serde(default)]
    pub calibrations: Vec<String>,
}

fn sim_kind() -> String {
    "sim".into()
}

/// Each distinct value of `key` among the demonstrations, with how many have it and the
/// first of them, in the order met.
fn distinct<'a>(demos: &'a [Demo], key: impl Fn(&'a Demo) -> &'a str) -> Vec<(&'a str, usize, &'a str)> {
    let mut seen: Vec<(&str, usize, &str)> = Vec::new();
    for d in demos {
        match seen.iter_mut().find(|(v, ..)| *v == key(d)) {
            Some(s) => s.1 += 1,
            None => seen.push((key(d), 1, &d.name)),
        }
    }
    seen
}

/// Refuses demonstrations whose values of `key` differ (unless mixing is asked for).
fn one_of<'a>(
    dir: &Path,
    what: &'static str,
    demos: &'a [Demo],
    key: impl Fn(&'a Demo) -> &'a str,
) -> Result<Vec<String>, BuildError> {
    let seen = distinct(demos, key);
    if seen.len() > 1 {
        let found = seen
            .iter()
            .map(|(v, n, first)| format!("{} ({n}, e.g. {first})", if v.is_empty() { "none" } else { v }))
            .collect::<Vec<_>>()
            .join(", ");
        return Err(BuildError::Mixed { dir: dir.to_owned(), what, found });
    }
    Ok(seen.into_iter().map(|s| s.0.to_owned()).collect())
}

/// What a build did.
#[derive(Debug, Clone)]
pub struct BuildReport {
    /// The manifest written.
    pub manifest: Manifest,
    /// Demonstrations that could not be used, with the reason.
    pub skipped: Vec<(PathBuf, String)>,
}

fn segments(subtasks: &[SubTask]) -> Vec<Segment> {
    let mut out: Vec<Segment> = Vec::new();
    for (i, s) in subtasks.iter().enumerate() {
        match out.last_mut() {
            Some(seg) if seg.subtask == s.name() => seg.end = i,
            _ => out.push(Segment { subtask: s.name().to_owned(), start: i, end: i }),
        }
    }
    out
}

/// Builds the dataset: reads every demonstration sidecar in the folder (skipping, with the
/// reason, any that cannot be read), fits the bounds on the training split, writes
/// `train.safetensors`, `val.safetensors` and `manifest.json`.
pub fn build(options: &BuildOptions) -> Result<BuildReport, BuildError> {
    let io = |path: &Path, e: &dyn std::fmt::Display| BuildError::Io {
        path: path.to_owned(),
        reason: e.to_string(),
    };
    let sidecars = crate::demo::sidecars(&options.demos_dir).map_err(|e| io(&options.demos_dir, &e))?;
    let mut demos = Vec::new();
    let mut skipped = Vec::new();
    for path in sidecars {
        match read_demo(&path) {
            Ok(d) => demos.push(d),
            Err(e) => skipped.push((path, e.to_string())),
        }
    }
    if demos.is_empty() {
        return Err(BuildError::Empty(options.demos_dir.clone()));
    }
    let dir = &options.demos_dir;
    if !options.mix_rigs {
        one_of(dir, "kinds of rig", &demos, |d| d.rig.as_str())?;
        one_of(dir, "calibrations", &demos, |d| d.calibration.as_str())?;
    }
    let rig = match distinct(&demos, |d| d.rig.as_str()).as_slice() {
        [(only, ..)] => (*only).to_owned(),
        _ => "mixed".to_owned(),
    };
    let calibrations: Vec<String> = distinct(&demos, |d| d.calibration.as_str())
        .into_iter()
        .filter(|(c, ..)| !c.is_empty())
        .map(|(c, ..)| c.to_owned())
        .collect();
    // Every k-th demonstration (in name order, offset by the seed) is held out: the split
    // spreads over bottles and positions and is the same for the same seed.
    let k = (1.0 / options.val_fraction.clamp(0.01, 1.0)).round().max(1.0) as usize;
    let (mut train, mut val): (Vec<Demo>, Vec<Demo>) = (Vec::new(), Vec::new());
    for (i, d) in demos.into_iter().enumerate() {
        if options.val_fraction > 0.0 && (i + options.seed as usize) % k == k - 1 {
            val.push(d);
        } else {
            train.push(d);
        }
    }
    if train.is_empty() {
        train = std::mem::take(&mut val);
    }

    let joints = Bounds::fit(JOINTS, train.iter().flat_map(|d| d.joints.iter().map(|j| j.as_slice())));
    let torques = Bounds::fit(JOINTS, train.iter().flat_map(|d| d.torques.iter().map(|t| t.as_slice())));
    let mut tmin = vec![f32::INFINITY; PATCHES * AXES];
    let mut tmax = vec![f32::NEG_INFINITY; PATCHES * AXES];
    let channel: Vec<usize> = (0..TACTILE_VALUES).map(tactile_channel).collect();
    for d in &train {
        for row in &d.tactile {
            for (v, x) in row.iter().enumerate() {
                let c = channel[v];
                tmin[c] = tmin[c].min(*x);
                tmax[c] = tmax[c].max(*x);
            }
        }
    }
    for c in 0..PATCHES * AXES {
        tmin[c] = tmin[c].min(-TACTILE_MIN_SPAN);
        tmax[c] = tmax[c].max(TACTILE_MIN_SPAN);
    }
    let tactile = Bounds { min: tmin, max: tmax };
    let bounds = ModalityBounds { joints, torques, tactile };

    std::fs::create_dir_all(&options.out_dir).map_err(|e| io(&options.out_dir, &e))?;
    let mut hasher = Sha256::new();
    let mut write_split = |name: &str, set: &[Demo]| -> Result<Split, BuildError> {
        let file = format!("{name}.safetensors");
        let path = options.out_dir.join(&file);
        let bytes = tensors(set, &bounds, &channel).map_err(|e| io(&path, &e))?;
        hasher.update(&bytes);
        std::fs::write(&path, &bytes).map_err(|e| io(&path, &e))?;
        Ok(Split {
            file,
            max_len: set.iter().map(|d| d.ticks_ns.len()).max().unwrap_or(0),
            demos: set
                .iter()
                .map(|d| {
                    let segs = segments(&d.subtasks);
                    DemoEntry {
                        name: d.name.clone(),
                        recording: d.recording.display().to_string(),
                        object: d.object.clone(),
                        trained: d.trained,
                        initial_offset_m: d.initial_offset_m,
                        seed: d.seed,
                        length: d.ticks_ns.len(),
                        switches: segs.iter().skip(1).map(|s| s.start).collect(),
                        segments: segs,
                        rig: d.rig.clone(),
                        calibration: d.calibration.clone(),
                    }
                })
                .collect(),
        })
    };
    // Train first, then val: the content hash covers the files in that order.
    let train_split = write_split("train", &train)?;
    let val_split = write_split("val", &val)?;
    let manifest = Manifest {
        format: 1,
        software: concat!("blindswitch ", env!("CARGO_PKG_VERSION")).to_owned(),
        tick_ns: TICK_NS,
        clip_counts: CLIP_COUNTS,
        range: [LOW, HIGH],
        layout: vec![
            ("joints".into(), JOINTS),
            ("torques".into(), JOINTS),
            ("tactile_whole".into(), TACTILE_VALUES),
            ("tactile_thumb".into(), THUMB_TACTILE_VALUES),
            ("mask".into(), 1),
            ("subtask".into(), 1),
        ],
        bounds,
        train: train_split,
        val: val_split,
        content_hash: format!("{:x}", hasher.finalize()),
        rig,
        calibrations,
    };
    let path = options.out_dir.join("manifest.json");
    let text = serde_json::to_string_pretty(&manifest).map_err(|e| io(&path, &e))?;
    std::fs::write(&path, text).map_err(|e| io(&path, &e))?;
    Ok(BuildReport { manifest, skipped })
}

fn le_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// The scaled, padded tensors of a split as safetensors bytes. Padding repeats the last tick
/// and has mask 0.
fn tensors(
    set: &[Demo],
    bounds: &ModalityBounds,
    channel: &[usize],
) -> Result<Vec<u8>, safetensors::SafeTensorError> {
    let n = set.len();
    let t = set.iter().map(|d| d.ticks_ns.len()).max().unwrap_or(0);
    let mut joints = Vec::with_capacity(n * t * JOINTS);
    let mut torques = Vec::with_capacity(n * t * JOINTS);
    let mut whole = Vec::with_capacity(n * t * TACTILE_VALUES);
    let mut thumb = Vec::with_capacity(n * t * THUMB_TACTILE_VALUES);
    let mut mask = Vec::with_capacity(n * t);
    let mut subtask = Vec::with_capacity(n * t);
    for d in set {
        for i in 0..t {
            let k = i.min(d.ticks_ns.len() - 1);
            joints.extend((0..JOINTS).map(|j| bounds.joints.scale(j, d.joints[k][j])));
            torques.extend((0..JOINTS).map(|j| bounds.torques.scale(j, d.torques[k][j])));
            let scaled: Vec<f32> =
                d.tactile[k].iter().enumerate().map(|(v, x)| bounds.tactile.scale(channel[v], *x)).collect();
            let array: &[f32; TACTILE_VALUES] =
                scaled.as_slice().try_into().unwrap_or_else(|_| unreachable!("a frame has 1104 values"));
            thumb.extend(thumb_values(array));
            whole.extend(scaled);
            mask.push(if i < d.ticks_ns.len() { 1.0f32 } else { 0.0 });
            subtask.push(d.subtasks[k] as u8);
        }
    }
    let (jb, tb, wb, hb, mb) =
        (le_bytes(&joints), le_bytes(&torques), le_bytes(&whole), le_bytes(&thumb), le_bytes(&mask));
    let views = vec![
        ("joints", TensorView::new(Dtype::F32, vec![n, t, JOINTS], &jb)?),
        ("torques", TensorView::new(Dtype::F32, vec![n, t, JOINTS], &tb)?),
        ("tactile_whole", TensorView::new(Dtype::F32, vec![n, t, TACTILE_VALUES], &wb)?),
        ("tactile_thumb", TensorView::new(Dtype::F32, vec![n, t, THUMB_TACTILE_VALUES], &hb)?),
        ("mask", TensorView::new(Dtype::F32, vec![n, t], &mb)?),
        ("subtask", TensorView::new(Dtype::U8, vec![n, t], &subtask)?),
    ];
    let info: HashMap<String, String> = [("format".to_owned(), "blindswitch-dataset-1".to_owned())].into();
    safetensors::serialize(views, Some(info))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn demo(name: &str, rig: &str, calibration: &str) -> Demo {
        Demo {
            name: name.into(),
            recording: PathBuf::from(format!("{name}.mcap")),
            object: "trained-a".into(),
            trained: true,
            initial_offset_m: 0.0,
            seed: 0,
            ticks_ns: vec![],
            joints: vec![],
            torques: vec![],
            tactile: vec![],
            subtasks: vec![],
            rig: rig.into(),
            calibration: calibration.into(),
        }
    }

    #[test]
    fn demonstrations_of_two_rigs_or_two_calibrations_are_refused_naming_both() {
        let dir = Path::new("demos");
        let same = [demo("a", "emulated", "6fa1"), demo("b", "emulated", "6fa1")];
        assert_eq!(one_of(dir, "calibrations", &same, |d| d.calibration.as_str()).unwrap(), ["6fa1"]);
        let rigs = [demo("a", "sim", ""), demo("b", "sim", ""), demo("c", "real", "77aa")];
        let e = one_of(dir, "kinds of rig", &rigs, |d| d.rig.as_str()).unwrap_err().to_string();
        assert_eq!(
            e,
            "demos: demonstrations of different kinds of rig: sim (2, e.g. a), real (1, e.g. c); build one dataset per rig, or pass --mix-rigs to mix them anyway"
        );
        let recalibrated = [demo("a", "real", "77aa"), demo("b", "real", "0c1d")];
        let e =
            one_of(dir, "calibrations", &recalibrated, |d| d.calibration.as_str()).unwrap_err().to_string();
        assert!(e.contains("different calibrations: 77aa (1, e.g. a), 0c1d (1, e.g. b)"), "{e}");
    }
}
