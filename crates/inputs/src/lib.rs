//! The model's input vector: which modalities, in which order, and the rules that turn raw
//! readings into scaled inputs and back.
//!
//! The dataset builder (offline), the encoder and the policy (online) and the model file all
//! share these rules, so a value is scaled the same way wherever it is scaled: tactile counts
//! have each taxel's no-contact [`Baseline`] subtracted, are clipped to +-[`CLIP_COUNTS`] and
//! min-max scaled per patch and axis ([`tactile_channel`]); joints and torques per joint; all
//! to [[`LOW`], [`HIGH`]] with [`Bounds`] fitted on the training split.
//!
//! Pure data and arithmetic: no files, no Zenoh, no MuJoCo. The policy host links this crate,
//! not the dataset builder.
#![warn(missing_docs)]

mod scale;

pub use scale::{clip_tactile, scale_tactile, Bounds, CLIP_COUNTS, HIGH, LOW, TACTILE_MIN_SPAN};

use blindswitch_schemas::layout::{AXES, PATCHES, SKIN, TACTILE_VALUES};
use blindswitch_schemas::TactileFrame;
use serde::{Deserialize, Serialize};

/// Which modality each input channel belongs to, in order: a run of `n` channels each.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Modality {
    /// Whole-hand tactile.
    TactileWhole,
    /// Thumb tactile.
    TactileThumb,
    /// Joint positions.
    Joints,
    /// Joint torques.
    Torques,
}

impl Modality {
    /// The name used in configs, model files and plots.
    pub fn name(self) -> &'static str {
        match self {
            Modality::TactileWhole => "tactile_whole",
            Modality::TactileThumb => "tactile_thumb",
            Modality::Joints => "joints",
            Modality::Torques => "torques",
        }
    }
}

/// Scaling bounds of every modality (fitted on the training split).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModalityBounds {
    /// Per joint, radians.
    pub joints: Bounds,
    /// Per joint, normalised torque.
    pub torques: Bounds,
    /// Per patch and axis (`patch * 3 + axis`), baseline-subtracted clipped counts.
    pub tactile: Bounds,
}

impl ModalityBounds {
    /// Checks that every modality has one `min` and one `max` per channel (joints and torques
    /// one per joint, tactile one per patch and axis) and that no bound is NaN: a file that
    /// says otherwise is refused before any value is scaled with it. The error names the field.
    pub fn check(&self) -> Result<(), String> {
        let joints = blindswitch_schemas::layout::JOINTS;
        for (field, bounds, channels) in [
            ("joints", &self.joints, joints),
            ("torques", &self.torques, joints),
            ("tactile", &self.tactile, SKIN.len() * AXES),
        ] {
            for (side, values) in [("min", &bounds.min), ("max", &bounds.max)] {
                if values.len() != channels {
                    return Err(format!(
                        "bounds.{field}.{side} has {} values, the layout has {channels} channels",
                        values.len()
                    ));
                }
                if let Some(c) = values.iter().position(|v| v.is_nan()) {
                    return Err(format!("bounds.{field}.{side}[{c}] is NaN"));
                }
            }
        }
        Ok(())
    }
}

/// The scaling channel (`patch * 3 + axis`) of each of the 1104 tactile values.
pub fn tactile_channel(value: usize) -> usize {
    let taxel = value / AXES;
    let patch =
        SKIN.iter().position(|p| (p.first_taxel..p.first_taxel + p.taxels).contains(&taxel)).unwrap_or(0);
    patch * AXES + value % AXES
}

/// [`tactile_channel`] of every tactile value, in order, computed once: the encoder scales
/// every frame with it (the search over the patches per value was a fifth of its step).
pub fn tactile_channels() -> &'static [usize] {
    static CHANNELS: std::sync::LazyLock<Vec<usize>> =
        std::sync::LazyLock::new(|| (0..TACTILE_VALUES).map(tactile_channel).collect());
    &CHANNELS
}

/// Collects a no-contact baseline from a stream of frames: each taxel's value in the first
/// frame in which its patch was fresh. The dataset and the online encoder use the same rule.
#[derive(Debug, Clone)]
pub struct Baseline {
    /// One value per tactile value (NaN until its patch has been seen).
    pub values: Vec<f32>,
    seen: [bool; PATCHES],
}

impl Default for Baseline {
    fn default() -> Self {
        Self { values: vec![f32::NAN; TACTILE_VALUES], seen: [false; PATCHES] }
    }
}

impl Baseline {
    /// Takes the fresh patches of a frame not seen yet; true once every patch is in.
    pub fn feed(&mut self, f: &TactileFrame) -> bool {
        for (p, patch) in SKIN.iter().enumerate() {
            if f.fresh[p] && !self.seen[p] {
                self.seen[p] = true;
                for v in patch.value_range() {
                    self.values[v] = f32::from(f.raw[v]);
                }
            }
        }
        self.complete()
    }

    /// Every patch has been seen.
    pub fn complete(&self) -> bool {
        self.seen.iter().all(|s| *s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_channel_table_is_the_channel_of_every_value() {
        let table = tactile_channels();
        assert_eq!(table.len(), TACTILE_VALUES);
        for (v, c) in table.iter().enumerate() {
            assert_eq!(*c, tactile_channel(v), "value {v}");
        }
        // The thumb's patch is not patch 0: the table is not all zeros.
        assert!(table.iter().any(|c| *c >= AXES));
    }
}
