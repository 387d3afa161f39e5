//! Reading a built dataset back: the manifest and each split's tensors.

use std::path::{Path, PathBuf};

use blindswitch_schemas::layout::{JOINTS, TACTILE_VALUES, THUMB_TACTILE_VALUES};

use crate::build::{Manifest, Split};

/// A dataset could not be read.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {reason}")]
pub struct LoadError {
    /// The file.
    pub path: PathBuf,
    /// What is wrong.
    pub reason: String,
}

/// One split's tensors, `[N][T][C]` row-major, as `dataset build` wrote them.
#[derive(Debug, Clone)]
pub struct SplitTensors {
    /// The split's description (demonstrations, segments, padded length).
    pub split: Split,
    /// Demonstrations.
    pub n: usize,
    /// Padded length.
    pub t: usize,
    /// Scaled joint positions, 16 per tick.
    pub joints: Vec<f32>,
    /// Scaled torques, 16 per tick.
    pub torques: Vec<f32>,
    /// Scaled whole-hand tactile values, 1104 per tick.
    pub tactile_whole: Vec<f32>,
    /// Scaled thumb tactile values, 186 per tick.
    pub tactile_thumb: Vec<f32>,
    /// 1 on real ticks, 0 on padding.
    pub mask: Vec<f32>,
}

/// A whole dataset.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// Its manifest.
    pub manifest: Manifest,
    /// Training split.
    pub train: SplitTensors,
    /// Validation split.
    pub val: SplitTensors,
}

impl Dataset {
    /// Reads `manifest.json` and both splits from a dataset folder.
    pub fn open(dir: &Path) -> Result<Self, LoadError> {
        let path = dir.join("manifest.json");
        let err = |path: &Path, reason: String| LoadError { path: path.to_owned(), reason };
        let text = std::fs::read_to_string(&path).map_err(|e| err(&path, e.to_string()))?;
        let manifest: Manifest =
            serde_json::from_str(&text).map_err(|e| err(&path, format!("not a dataset manifest: {e}")))?;
        let train = read_split(dir, &manifest.train)?;
        let val = read_split(dir, &manifest.val)?;
        Ok(Self { manifest, train, val })
    }
}

fn read_split(dir: &Path, split: &Split) -> Result<SplitTensors, LoadError> {
    let path = dir.join(&split.file);
    let err = |reason: String| LoadError { path: path.clone(), reason };
    let bytes = std::fs::read(&path).map_err(|e| err(e.to_string()))?;
    let st =
        safetensors::SafeTensors::deserialize(&bytes).map_err(|e| err(format!("not safetensors: {e}")))?;
    let (n, t) = (split.demos.len(), split.max_len);
    let floats = |name: &str, width: usize| -> Result<Vec<f32>, LoadError> {
        let view = st.tensor(name).map_err(|e| err(format!("tensor {name}: {e}")))?;
        let want = if width == 1 { vec![n, t] } else { vec![n, t, width] };
        if view.shape() != want.as_slice() || view.dtype() != safetensors::Dtype::F32 {
            return Err(err(format!(
                "tensor {name} is {:?} {:?}, the manifest needs F32 {want:?}",
                view.dtype(),
                view.shape()
            )));
        }
        Ok(view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
    };
    Ok(SplitTensors {
        split: split.clone(),
        n,
        t,
        joints: floats("joints", JOINTS)?,
        torques: floats("torques", JOINTS)?,
        tactile_whole: floats("tactile_whole", TACTILE_VALUES)?,
        tactile_thumb: floats("tactile_thumb", THUMB_TACTILE_VALUES)?,
        mask: floats("mask", 1)?,
    })
}
