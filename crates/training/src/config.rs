//! Training configurations (`deploy/train/*.toml`): one file for the autoencoders, one per
//! policy variant.

use std::path::{Path, PathBuf};

use blindswitch_dataset::NoiseConfig;
use serde::{Deserialize, Serialize};

use crate::TrainError;

/// A training configuration file: either the autoencoders or a policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum TrainConfig {
    /// `kind = "autoencoders"`.
    Autoencoders(AeConfig),
    /// `kind = "policy"`.
    Policy(PolicyConfig),
}

impl TrainConfig {
    /// Reads a config; errors name the file and the field.
    pub fn load(path: &Path) -> Result<Self, TrainError> {
        let text = std::fs::read_to_string(path).map_err(|e| TrainError::io(path, &e))?;
        let de = toml::Deserializer::parse(&text).map_err(|e| TrainError::Config {
            path: path.to_owned(),
            field: String::new(),
            reason: e.to_string(),
        })?;
        serde_path_to_error::deserialize(de).map_err(|e| TrainError::Config {
            path: path.to_owned(),
            field: e.path().to_string(),
            reason: e.inner().to_string(),
        })
    }

    /// The model file it writes.
    pub fn out(&self) -> &Path {
        match self {
            TrainConfig::Autoencoders(c) => &c.out,
            TrainConfig::Policy(c) => &c.out,
        }
    }
}

/// The autoencoders' training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AeConfig {
    /// Dataset folder.
    #[serde(default = "default_dataset")]
    pub dataset: PathBuf,
    /// The file written.
    pub out: PathBuf,
    /// Seed of initialisation and shuffling.
    #[serde(default)]
    pub seed: u64,
    /// Hidden widths between input and features.
    pub hidden: Vec<usize>,
    /// Features per autoencoder (10 in the paper).
    pub features: usize,
    /// Epochs.
    pub epochs: usize,
    /// Rows per minibatch.
    pub batch: usize,
    /// Adam learning rate.
    pub lr: f32,
}

/// Which tactile features a 42-input variant (no attention) takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TactileSource {
    /// Whole hand (the default).
    Whole,
    /// Thumb only.
    Thumb,
}

/// A policy variant's training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyConfig {
    /// Model name (`variant-i`).
    pub name: String,
    /// Paper variant (`I`..`IV`).
    pub variant: String,
    /// Seed of initialisation and noise.
    #[serde(default)]
    pub seed: u64,
    /// Dataset folder.
    #[serde(default = "default_dataset")]
    pub dataset: PathBuf,
    /// The autoencoder file (from a `kind = "autoencoders"` config).
    pub autoencoders: PathBuf,
    /// The model file written.
    pub out: PathBuf,
    /// Network shape.
    pub model: ModelSection,
    /// Loop constraint.
    pub constraint: ConstraintSection,
    /// Optimiser and schedule.
    pub optim: OptimSection,
    /// Loss weights.
    pub loss: LossSection,
    /// Input noise per modality.
    #[serde(default)]
    pub noise: NoiseConfig,
}

/// Network shape.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSection {
    /// LSTM hidden size.
    pub hidden: usize,
    /// Modality attention (and with it both tactile feature sets: 52 inputs).
    pub attention: bool,
    /// Attention MLP width.
    #[serde(default = "default_attention_hidden")]
    pub attention_hidden: usize,
    /// Share of each modality's weight kept out of the attention's reach (0 = the paper's
    /// attention; see `LstmArch::attention_floor`).
    #[serde(default)]
    pub attention_floor: f32,
    /// Factor on the attention weights where they multiply their modalities (1 = the paper's
    /// form; 4 = uniform attention leaves the inputs unscaled; see `LstmArch::attention_gain`).
    #[serde(default = "default_attention_gain")]
    pub attention_gain: f32,
    /// Tactile features of the variants without attention (42 inputs).
    #[serde(default = "default_tactile")]
    pub tactile: TactileSource,
}

/// Loop constraint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConstraintSection {
    /// Strength; 0 turns it off.
    pub gamma: f32,
}

/// Optimiser and schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OptimSection {
    /// Adam learning rate.
    pub lr: f32,
    /// Epochs (one epoch = one full-batch step over the training split).
    pub epochs: usize,
    /// Global gradient-norm clip (0 = off).
    #[serde(default)]
    pub clip_norm: f32,
    /// Validation every this many epochs.
    #[serde(default = "default_val_every")]
    pub val_every: usize,
    /// Checkpoint every this many epochs.
    #[serde(default = "default_checkpoint_every")]
    pub checkpoint_every: usize,
    /// The batch is split into this many shards computed in parallel. Fixed by the config, not
    /// by the machine, so results are the same on any number of cores.
    #[serde(default = "default_shards")]
    pub shards: usize,
}

/// Loss weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossSection {
    /// Weight of the joint channels.
    pub joints: f32,
    /// Weight of the torque channels.
    pub torques: f32,
    /// Weight of the whole-hand tactile features.
    pub tactile_whole: f32,
    /// Weight of the thumb tactile features.
    pub tactile_thumb: f32,
    /// Per-joint multiplier of the joint weight (16 values; strong on the finger base joints
    /// and the thumb).
    pub joint_scale: Vec<f32>,
}

fn default_dataset() -> PathBuf {
    PathBuf::from("dataset")
}
fn default_attention_hidden() -> usize {
    64
}
fn default_attention_gain() -> f32 {
    1.0
}
fn default_tactile() -> TactileSource {
    TactileSource::Whole
}
fn default_val_every() -> usize {
    10
}
fn default_checkpoint_every() -> usize {
    200
}
fn default_shards() -> usize {
    2
}
