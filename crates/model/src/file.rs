//! The self-describing model file: safetensors weights with the whole description (variant,
//! architecture, normalisation bounds, modality layout, dataset hash, software version) as
//! JSON in the safetensors header's metadata, under the key `blindswitch`.
//!
//! A policy or encoder service needs nothing but this file. Loading checks every tensor's
//! presence, dtype and shape against the architecture the metadata describes, so a file that
//! does not fit is refused with the tensor and the shapes, not run.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use blindswitch_inputs::Modality;
use blindswitch_inputs::ModalityBounds;
use safetensors::tensor::{Dtype, TensorView};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::ae::{AeArch, Autoencoder};
use crate::lstm::{AttnLstm, LstmArch};
use crate::params::Params;

/// The metadata key the description is stored under.
pub const METADATA_KEY: &str = "blindswitch";
/// Format version written (and the only one read).
pub const FORMAT: u32 = 1;

/// A model file could not be read or written, or does not describe a usable model.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ModelFileError {
    /// Reading or writing failed.
    #[error("{path}: {reason}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// Not a safetensors file.
    #[error("{path}: not a safetensors model file: {reason}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What the parser said.
        reason: String,
    },
    /// The description is missing or a field of it is wrong.
    #[error("{path}: metadata field `{field}`: {reason}")]
    Metadata {
        /// The file.
        path: PathBuf,
        /// The field's path in the JSON, e.g. `lstm.hidden`.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A tensor the architecture needs is not in the file.
    #[error("{path}: tensor `{name}` (shape {expected:?}) is missing")]
    MissingTensor {
        /// The file.
        path: PathBuf,
        /// The tensor.
        name: String,
        /// The shape the architecture needs.
        expected: Vec<usize>,
    },
    /// A tensor has another shape than the architecture needs.
    #[error("{path}: tensor `{name}` has shape {found:?}, the architecture needs {expected:?}")]
    Shape {
        /// The file.
        path: PathBuf,
        /// The tensor.
        name: String,
        /// The shape the architecture needs.
        expected: Vec<usize>,
        /// The shape in the file.
        found: Vec<usize>,
    },
    /// A tensor is not float32.
    #[error("{path}: tensor `{name}` is {found}, expected F32")]
    Dtype {
        /// The file.
        path: PathBuf,
        /// The tensor.
        name: String,
        /// Its dtype.
        found: String,
    },
    /// A tensor the architecture does not have.
    #[error("{path}: tensor `{name}` is not part of the described architecture")]
    Unexpected {
        /// The file.
        path: PathBuf,
        /// The tensor.
        name: String,
    },
}

/// How a model was trained (for the record; not needed to run it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct TrainingRecord {
    /// Seed of initialisation, noise and shuffling.
    pub seed: u64,
    /// Epochs run.
    pub epochs: usize,
    /// The epoch whose weights these are (lowest validation loss).
    pub best_epoch: usize,
    /// Its validation loss.
    pub best_val_loss: f64,
    /// Its training loss.
    pub train_loss: f64,
    /// The training configuration, as given.
    pub config: serde_json::Value,
}

/// Everything a model file says about itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelMeta {
    /// File format version.
    pub format: u32,
    /// Model name (`variant-i`, ...).
    pub name: String,
    /// Paper variant: `I` (constraint + attention), `II` (constraint), `III` (attention),
    /// `IV` (neither).
    pub variant: String,
    /// Strength of the loop constraint it was trained with (0 = none).
    pub constraint_gamma: f32,
    /// Ticks ahead the head predicts (2 = 0.2 s at 10 Hz).
    pub predict_ahead: usize,
    /// Sim or wall time between ticks, in nanoseconds.
    pub tick_ns: u64,
    /// The attention-LSTM; its `modalities` are the input layout.
    pub lstm: LstmArch,
    /// Whole-hand tactile autoencoder (tensors `ae.whole.enc.*`).
    pub ae_whole: AeArch,
    /// Thumb tactile autoencoder (tensors `ae.thumb.enc.*`).
    pub ae_thumb: AeArch,
    /// Scaling bounds of joints, torques and tactile values (from the dataset).
    pub bounds: ModalityBounds,
    /// Content hash of the dataset it was trained on.
    pub dataset_hash: String,
    /// Software that wrote it.
    pub software: String,
    /// How it was trained.
    pub training: TrainingRecord,
    /// Where its demonstrations came from (files older than this field: the sim rig).
    #[serde(default)]
    pub provenance: Provenance,
}

/// Where a model's demonstrations came from: `eval` warns when it runs on another kind of rig.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// The kind of rig the demonstrations were recorded on: `sim`, `emulated` or `real`
    /// (`mixed` for a dataset built with `--mix-rigs`).
    pub rig: String,
    /// The dataset folder it was trained from, as given to training.
    pub dataset: String,
    /// The rig calibrations of its demonstrations (`Calibration::id`; none on the sim rig).
    pub calibrations: Vec<String>,
}

impl Default for Provenance {
    fn default() -> Self {
        Self { rig: "sim".into(), dataset: String::new(), calibrations: Vec::new() }
    }
}

impl ModelMeta {
    /// Where a modality's run starts in the input (and output) vector.
    pub fn offset_of(&self, m: Modality) -> Option<(usize, usize)> {
        let mut at = 0;
        for &(mm, n) in &self.lstm.modalities {
            if mm == m {
                return Some((at, n));
            }
            at += n;
        }
        None
    }
}

/// A loaded model: the two encoders and the attention-LSTM.
#[derive(Debug, Clone)]
pub struct Model {
    /// Its description.
    pub meta: ModelMeta,
    /// Whole-hand encoder.
    pub whole: Autoencoder,
    /// Thumb encoder.
    pub thumb: Autoencoder,
    /// The policy network.
    pub lstm: AttnLstm,
}

/// Prefix of the whole-hand autoencoder's tensors.
pub const WHOLE: &str = "ae.whole";
/// Prefix of the thumb autoencoder's tensors.
pub const THUMB: &str = "ae.thumb";

impl Model {
    /// Writes the model file.
    pub fn save(&self, path: &Path) -> Result<(), ModelFileError> {
        let meta = serde_json::to_string(&self.meta).map_err(|e| io(path, &e))?;
        save_tensors(
            path,
            &meta,
            &[
                &self.whole.encoder_only(WHOLE).params,
                &self.thumb.encoder_only(THUMB).params,
                &self.lstm.params,
            ],
        )
    }

    /// Reads a model file and names it `<name>@<first 12 hex digits of the file's SHA-256>`,
    /// the id that results and outputs carry.
    pub fn load_identified(path: &Path) -> Result<(Self, String), ModelFileError> {
        use sha2::Digest;
        let bytes = std::fs::read(path).map_err(|e| io(path, &e))?;
        let hash = format!("{:x}", sha2::Sha256::digest(&bytes));
        let model = Self::load(path)?;
        let id = format!("{}@{}", model.meta.name, &hash[..12]);
        Ok((model, id))
    }

    /// Reads and checks a model file.
    pub fn load(path: &Path) -> Result<Self, ModelFileError> {
        let bytes = std::fs::read(path).map_err(|e| io(path, &e))?;
        Self::from_bytes(path, &bytes)
    }

    /// Checks and reads the bytes of a model file; `path` names it in errors.
    pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<Self, ModelFileError> {
        let (meta_json, tensors) = load_tensors(path, bytes)?;
        let meta: ModelMeta = parse_meta(path, &meta_json)?;
        if meta.format != FORMAT {
            return Err(ModelFileError::Metadata {
                path: path.to_owned(),
                field: "format".into(),
                reason: format!("{} is not a known format (this software reads {FORMAT})", meta.format),
            });
        }
        check_arch(path, &meta)?;
        let mut shapes = meta.ae_whole.param_shapes(WHOLE, false);
        shapes.extend(meta.ae_thumb.param_shapes(THUMB, false));
        shapes.extend(meta.lstm.param_shapes());
        let [whole_p, thumb_p, lstm_p] = take_tensors(path, tensors, &shapes)?;
        Ok(Self {
            whole: Autoencoder::new(meta.ae_whole.clone(), whole_p, WHOLE),
            thumb: Autoencoder::new(meta.ae_thumb.clone(), thumb_p, THUMB),
            lstm: AttnLstm::new(meta.lstm.clone(), lstm_p),
            meta,
        })
    }
}

/// The widest layer a model file may describe. Far above any model of this project (the
/// widest is the 1104 tactile values); it bounds what a file can make the loader allocate
/// before its tensors are checked, and keeps the shapes' products from overflowing.
pub const MAX_WIDTH: usize = 1 << 16;
/// The most hidden layers an autoencoder may describe.
pub const MAX_LAYERS: usize = 16;

/// A model name is a file stem of the recordings and results: no path, no control character.
fn check_name(name: &str) -> Result<(), String> {
    if name.is_empty() || name.len() > 128 {
        return Err(format!("{} characters; 1 to 128 are allowed", name.len()));
    }
    if let Some(c) = name.chars().find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))) {
        return Err(format!("{name:?} holds {c:?}: a name is letters, digits, '-', '_' and '.'"));
    }
    if name.starts_with('.') {
        return Err(format!("{name:?} starts with '.'"));
    }
    Ok(())
}

fn check_ae(path: &Path, field: &str, ae: &AeArch) -> Result<(), ModelFileError> {
    let bad =
        |reason: String| ModelFileError::Metadata { path: path.to_owned(), field: field.into(), reason };
    if ae.hidden.len() > MAX_LAYERS {
        return Err(bad(format!("{} hidden layers; at most {MAX_LAYERS}", ae.hidden.len())));
    }
    for w in std::iter::once(ae.input).chain(ae.hidden.iter().copied()).chain([ae.features]) {
        if w == 0 || w > MAX_WIDTH {
            return Err(bad(format!("a layer of width {w}; 1 to {MAX_WIDTH} are allowed")));
        }
    }
    Ok(())
}

fn check_arch(path: &Path, meta: &ModelMeta) -> Result<(), ModelFileError> {
    let bad = |field: &str, reason: String| ModelFileError::Metadata {
        path: path.to_owned(),
        field: field.into(),
        reason,
    };
    check_name(&meta.name).map_err(|reason| bad("name", reason))?;
    meta.bounds.check().map_err(|reason| bad("bounds", reason))?;
    check_ae(path, "ae_whole", &meta.ae_whole)?;
    check_ae(path, "ae_thumb", &meta.ae_thumb)?;
    let skin = blindswitch_schemas::layout::TACTILE_VALUES;
    if meta.ae_whole.input != skin {
        return Err(bad(
            "ae_whole.input",
            format!("{}; the whole skin gives {skin} values", meta.ae_whole.input),
        ));
    }
    if meta.lstm.hidden == 0 || meta.lstm.hidden > MAX_WIDTH {
        return Err(bad("lstm.hidden", format!("{}; 1 to {MAX_WIDTH} are allowed", meta.lstm.hidden)));
    }
    if meta.lstm.attention_hidden > MAX_WIDTH {
        return Err(bad(
            "lstm.attention_hidden",
            format!("{}; at most {MAX_WIDTH}", meta.lstm.attention_hidden),
        ));
    }
    if meta.lstm.modalities.is_empty() || meta.lstm.modalities.len() > 8 {
        return Err(bad(
            "lstm.modalities",
            format!("{} runs; 1 to 8 are supported", meta.lstm.modalities.len()),
        ));
    }
    if meta.lstm.attention && meta.lstm.attention_hidden == 0 {
        return Err(bad("lstm.attention_hidden", "must be at least 1 with attention".into()));
    }
    for (m, n) in &meta.lstm.modalities {
        let need = match m {
            Modality::TactileWhole => meta.ae_whole.features,
            Modality::TactileThumb => meta.ae_thumb.features,
            Modality::Joints | Modality::Torques => blindswitch_schemas::layout::JOINTS,
        };
        if *n != need {
            return Err(bad(
                "lstm.modalities",
                format!("{} has {n} channels, its source gives {need}", m.name()),
            ));
        }
    }
    Ok(())
}

/// The autoencoders on their own, with decoders (what `blindswitch train` writes first and
/// each variant's training then reuses).
#[derive(Debug, Clone)]
pub struct AeFile {
    /// Description.
    pub meta: AeMeta,
    /// Whole-hand autoencoder.
    pub whole: Autoencoder,
    /// Thumb autoencoder.
    pub thumb: Autoencoder,
}

/// Description of an [`AeFile`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AeMeta {
    /// File format version.
    pub format: u32,
    /// Whole-hand architecture.
    pub ae_whole: AeArch,
    /// Thumb architecture.
    pub ae_thumb: AeArch,
    /// Dataset bounds.
    pub bounds: ModalityBounds,
    /// Dataset hash.
    pub dataset_hash: String,
    /// Software.
    pub software: String,
    /// Validation reconstruction MSE of (whole, thumb).
    pub val_mse: [f64; 2],
    /// How they were trained.
    pub training: TrainingRecord,
}

impl AeFile {
    /// Writes it.
    pub fn save(&self, path: &Path) -> Result<(), ModelFileError> {
        let meta = serde_json::to_string(&self.meta).map_err(|e| io(path, &e))?;
        save_tensors(path, &meta, &[&self.whole.params, &self.thumb.params])
    }

    /// Reads and checks it.
    pub fn load(path: &Path) -> Result<Self, ModelFileError> {
        let bytes = std::fs::read(path).map_err(|e| io(path, &e))?;
        let (meta_json, tensors) = load_tensors(path, &bytes)?;
        let meta: AeMeta = parse_meta(path, &meta_json)?;
        meta.bounds.check().map_err(|reason| ModelFileError::Metadata {
            path: path.to_owned(),
            field: "bounds".into(),
            reason,
        })?;
        check_ae(path, "ae_whole", &meta.ae_whole)?;
        check_ae(path, "ae_thumb", &meta.ae_thumb)?;
        let mut shapes = meta.ae_whole.param_shapes(WHOLE, true);
        shapes.extend(meta.ae_thumb.param_shapes(THUMB, true));
        let [whole_p, thumb_p] = take_tensors(path, tensors, &shapes)?;
        Ok(Self {
            whole: Autoencoder::new(meta.ae_whole.clone(), whole_p, WHOLE),
            thumb: Autoencoder::new(meta.ae_thumb.clone(), thumb_p, THUMB),
            meta,
        })
    }
}

fn io(path: &Path, e: &dyn std::fmt::Display) -> ModelFileError {
    ModelFileError::Io { path: path.to_owned(), reason: e.to_string() }
}

fn parse_meta<T: DeserializeOwned>(path: &Path, json: &str) -> Result<T, ModelFileError> {
    let de = &mut serde_json::Deserializer::from_str(json);
    serde_path_to_error::deserialize(de).map_err(|e| ModelFileError::Metadata {
        path: path.to_owned(),
        field: e.path().to_string(),
        reason: e.inner().to_string(),
    })
}

/// Writes the tensors of every set (names must be distinct) with `meta` as the description.
fn save_tensors(path: &Path, meta: &str, sets: &[&Params]) -> Result<(), ModelFileError> {
    let mut bytes: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
    for set in sets {
        for spec in set.specs() {
            let data: Vec<u8> = set.data[spec.range.clone()].iter().flat_map(|v| v.to_le_bytes()).collect();
            bytes.push((spec.name.clone(), spec.shape.clone(), data));
        }
    }
    let mut views = Vec::new();
    for (name, shape, data) in &bytes {
        let view = TensorView::new(Dtype::F32, shape.clone(), data).map_err(|e| io(path, &e))?;
        views.push((name.clone(), view));
    }
    let metadata = HashMap::from([(METADATA_KEY.to_owned(), meta.to_owned())]);
    let out = safetensors::serialize(views, Some(metadata)).map_err(|e| io(path, &e))?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| io(dir, &e))?;
    }
    // Write then rename, so a reader (or a crash) never sees half a model.
    let tmp = path.with_extension("safetensors.tmp");
    std::fs::write(&tmp, out).map_err(|e| io(&tmp, &e))?;
    std::fs::rename(&tmp, path).map_err(|e| io(path, &e))
}

type Loaded = BTreeMap<String, (Dtype, Vec<usize>, Vec<f32>)>;

fn load_tensors(path: &Path, bytes: &[u8]) -> Result<(String, Loaded), ModelFileError> {
    let (_, header) = safetensors::SafeTensors::read_metadata(bytes)
        .map_err(|e| ModelFileError::Format { path: path.to_owned(), reason: e.to_string() })?;
    let meta = header.metadata().as_ref().and_then(|m| m.get(METADATA_KEY)).cloned().ok_or_else(|| {
        ModelFileError::Metadata {
            path: path.to_owned(),
            field: METADATA_KEY.into(),
            reason: "missing: not a blindswitch model file".into(),
        }
    })?;
    let st = safetensors::SafeTensors::deserialize(bytes)
        .map_err(|e| ModelFileError::Format { path: path.to_owned(), reason: e.to_string() })?;
    let mut out = BTreeMap::new();
    for (name, view) in st.tensors() {
        let values = if view.dtype() == Dtype::F32 {
            view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
        } else {
            Vec::new()
        };
        out.insert(name, (view.dtype(), view.shape().to_vec(), values));
    }
    Ok((meta, out))
}

/// Splits the loaded tensors into one [`Params`] per group of `shapes` (groups are runs of the
/// same prefix up to the second dot: `ae.whole`, `ae.thumb`, then everything else).
/// The file's tensors as `N` parameter groups (each autoencoder, then the LSTM), in the
/// order of `shapes`.
fn take_tensors<const N: usize>(
    path: &Path,
    mut tensors: Loaded,
    shapes: &[(String, Vec<usize>)],
) -> Result<[Params; N], ModelFileError> {
    let group = |name: &str| {
        if name.starts_with("ae.") {
            name.splitn(3, '.').take(2).collect::<Vec<_>>().join(".")
        } else {
            "lstm".to_owned()
        }
    };
    type Shapes = Vec<(String, Vec<usize>)>;
    let mut groups: Vec<(String, Shapes)> = Vec::new();
    for (name, shape) in shapes {
        let g = group(name);
        match groups.last_mut() {
            Some((last, v)) if *last == g => v.push((name.clone(), shape.clone())),
            _ => groups.push((g, vec![(name.clone(), shape.clone())])),
        }
    }
    // Every tensor checked against the file before anything is allocated: the file's own
    // tensors bound what a described shape may cost.
    for (name, expected) in shapes {
        match tensors.get(name) {
            None => {
                return Err(ModelFileError::MissingTensor {
                    path: path.to_owned(),
                    name: name.clone(),
                    expected: expected.clone(),
                })
            }
            Some((_, found, _)) if found != expected => {
                return Err(ModelFileError::Shape {
                    path: path.to_owned(),
                    name: name.clone(),
                    expected: expected.clone(),
                    found: found.clone(),
                })
            }
            Some(_) => {}
        }
    }
    let mut out = Vec::new();
    for (_, specs) in groups {
        let mut params = Params::zeros(&specs);
        for spec in params.specs().to_vec() {
            let (dtype, shape, values) =
                tensors.remove(&spec.name).ok_or_else(|| ModelFileError::MissingTensor {
                    path: path.to_owned(),
                    name: spec.name.clone(),
                    expected: spec.shape.clone(),
                })?;
            if dtype != Dtype::F32 {
                return Err(ModelFileError::Dtype {
                    path: path.to_owned(),
                    name: spec.name,
                    found: format!("{dtype:?}"),
                });
            }
            if shape != spec.shape {
                return Err(ModelFileError::Shape {
                    path: path.to_owned(),
                    name: spec.name,
                    expected: spec.shape,
                    found: shape,
                });
            }
            params.data[spec.range.clone()].copy_from_slice(&values);
        }
        out.push(params);
    }
    if let Some(name) = tensors.keys().next() {
        return Err(ModelFileError::Unexpected { path: path.to_owned(), name: name.clone() });
    }
    let groups = out.len();
    out.try_into().map_err(|_| ModelFileError::Metadata {
        path: path.to_owned(),
        field: "architecture".into(),
        reason: format!("it describes {groups} parameter groups, this kind of file has {N}"),
    })
}
