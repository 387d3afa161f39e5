//! One policy variant: the attention-LSTM on the autoencoders' features, with checkpoints
//! every few hundred epochs and the weights of the epoch with the lowest validation loss kept.

use std::collections::HashMap;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use blindswitch_dataset::{noise_rng, Dataset};
use blindswitch_inputs::Modality;
use blindswitch_model::file::{AeFile, Model, ModelMeta, FORMAT};
use blindswitch_model::{Adam, AttnLstm, LossConfig, LstmArch, TrainingRecord};
use safetensors::tensor::{Dtype, TensorView};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::config::{PolicyConfig, TactileSource};
use crate::data::{sequences, Sequences};
use crate::{batch_gradient, batch_loss, software, Progress, TrainError};

/// Ticks ahead the model predicts (0.2 s at 10 Hz).
pub const AHEAD: usize = 2;

/// What a policy training run did.
#[derive(Debug, Clone)]
pub struct PolicyReport {
    /// The model written.
    pub model: Model,
    /// Epochs run in this invocation (fewer than configured when resumed).
    pub epochs_run: usize,
    /// Epoch the run resumed from (0 = fresh).
    pub resumed_from: usize,
    /// (epoch, train loss, val loss) at each validation.
    pub history: Vec<(usize, f64, f64)>,
    /// Training-split loop gap `mean ||h(end) - h(start)||` of the kept weights.
    pub loop_gap: f64,
}

/// The input layout of a config: 52 inputs with attention, 42 without.
pub fn layout(cfg: &PolicyConfig, features: usize) -> Vec<(Modality, usize)> {
    let j = blindswitch_schemas::layout::JOINTS;
    if cfg.model.attention {
        vec![
            (Modality::TactileWhole, features),
            (Modality::TactileThumb, features),
            (Modality::Joints, j),
            (Modality::Torques, j),
        ]
    } else {
        let t = match cfg.model.tactile {
            TactileSource::Whole => Modality::TactileWhole,
            TactileSource::Thumb => Modality::TactileThumb,
        };
        vec![(t, features), (Modality::Joints, j), (Modality::Torques, j)]
    }
}

/// Per-output-channel loss weights of a config for a layout.
pub fn channel_weights(cfg: &PolicyConfig, layout: &[(Modality, usize)]) -> Result<Vec<f32>, TrainError> {
    if cfg.loss.joint_scale.len() != blindswitch_schemas::layout::JOINTS {
        return Err(TrainError::Mismatch(format!(
            "loss.joint_scale has {} values, one per joint (16) is needed",
            cfg.loss.joint_scale.len()
        )));
    }
    let mut w = Vec::new();
    for &(m, n) in layout {
        match m {
            Modality::TactileWhole => w.extend(std::iter::repeat_n(cfg.loss.tactile_whole, n)),
            Modality::TactileThumb => w.extend(std::iter::repeat_n(cfg.loss.tactile_thumb, n)),
            Modality::Joints => w.extend(cfg.loss.joint_scale.iter().map(|s| s * cfg.loss.joints)),
            Modality::Torques => w.extend(std::iter::repeat_n(cfg.loss.torques, n)),
        }
    }
    Ok(w)
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct CheckpointMeta {
    key: String,
    epoch: usize,
    adam_step: u64,
    best_epoch: usize,
    best_val: f64,
    best_train: f64,
    history: Vec<(usize, f64, f64)>,
}

/// Where the checkpoint of a model file lives.
pub fn checkpoint_path(out: &Path) -> PathBuf {
    out.with_extension("ckpt.safetensors")
}

fn save_checkpoint(path: &Path, meta: &CheckpointMeta, tensors: &[(&str, &[f32])]) -> Result<(), TrainError> {
    let bytes: Vec<(String, Vec<u8>)> = tensors
        .iter()
        .map(|(n, v)| ((*n).to_owned(), v.iter().flat_map(|x| x.to_le_bytes()).collect()))
        .collect();
    let mut views = Vec::new();
    for (name, data) in &bytes {
        views.push((
            name.clone(),
            TensorView::new(Dtype::F32, vec![data.len() / 4], data).map_err(|e| TrainError::io(path, &e))?,
        ));
    }
    let json = serde_json::to_string(meta).map_err(|e| TrainError::io(path, &e))?;
    let out = safetensors::serialize(views, Some(HashMap::from([("checkpoint".to_owned(), json)])))
        .map_err(|e| TrainError::io(path, &e))?;
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, out).map_err(|e| TrainError::io(&tmp, &e))?;
    std::fs::rename(&tmp, path).map_err(|e| TrainError::io(path, &e))
}

type Checkpoint = (CheckpointMeta, HashMap<String, Vec<f32>>);

/// The checkpoint at `path`: `None` when there is none; a file that is there but does not
/// read is an error with its path and reason (training from epoch 0 over it would throw away
/// the run it holds without a word).
fn load_checkpoint(path: &Path) -> Result<Option<Checkpoint>, TrainError> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(TrainError::io(path, &e)),
    };
    let unreadable = |reason: String| TrainError::Io {
        path: path.to_owned(),
        reason: format!(
            "the checkpoint does not read ({reason}): move it away, or pass --fresh to train from epoch 0"
        ),
    };
    let (_, header) =
        safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| unreadable(e.to_string()))?;
    let json = header
        .metadata()
        .as_ref()
        .and_then(|m| m.get("checkpoint"))
        .ok_or_else(|| unreadable("no `checkpoint` metadata".into()))?;
    let meta: CheckpointMeta = serde_json::from_str(json).map_err(|e| unreadable(e.to_string()))?;
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| unreadable(e.to_string()))?;
    let tensors = st
        .tensors()
        .into_iter()
        .map(|(n, v)| {
            (n, v.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
        })
        .collect();
    Ok(Some((meta, tensors)))
}

/// Trains one variant and writes its model file. Resumes from the checkpoint next to the
/// output when one of the same config and data exists, unless `fresh`. When `progress`
/// breaks, the state is checkpointed and [`TrainError::Interrupted`] returned: running again
/// goes on from there and ends with the same weights as an uninterrupted run.
pub fn train_policy(
    cfg: &PolicyConfig,
    fresh: bool,
    mut progress: impl FnMut(Progress) -> ControlFlow<()>,
) -> Result<PolicyReport, TrainError> {
    let data = Dataset::open(&cfg.dataset)?;
    let aes = AeFile::load(&cfg.autoencoders)?;
    if aes.meta.dataset_hash != data.manifest.content_hash {
        return Err(TrainError::Mismatch(format!(
            "{} was trained on dataset {}, {} is {}: train the autoencoders on this dataset first",
            cfg.autoencoders.display(),
            short(&aes.meta.dataset_hash),
            cfg.dataset.display(),
            short(&data.manifest.content_hash)
        )));
    }
    let layout = layout(cfg, aes.whole.features());
    let arch = LstmArch {
        modalities: layout.clone(),
        hidden: cfg.model.hidden,
        attention: cfg.model.attention,
        attention_hidden: cfg.model.attention_hidden,
        attention_floor: if cfg.model.attention { cfg.model.attention_floor } else { 0.0 },
        attention_gain: if cfg.model.attention { cfg.model.attention_gain } else { 1.0 },
    };
    let weights = channel_weights(cfg, &layout)?;
    let train = sequences(&data.train, &aes.whole, &aes.thumb, &layout);
    let val = sequences(&data.val, &aes.whole, &aes.thumb, &layout);
    let val_shards = val.shards(cfg.optim.shards, AHEAD, None);
    let clean_train = train.shards(cfg.optim.shards, AHEAD, None);
    let train_cfg = LossConfig::for_shards(weights.clone(), cfg.constraint.gamma, &clean_train);
    let val_cfg = LossConfig::for_shards(weights, cfg.constraint.gamma, &val_shards);

    let mut model = AttnLstm::new(arch.clone(), arch.init(cfg.seed));
    let mut adam = Adam::new(model.params.len(), cfg.optim.lr, cfg.optim.clip_norm);
    let key = {
        let mut h = Sha256::new();
        h.update(serde_json::to_string(cfg).unwrap_or_default());
        h.update(&data.manifest.content_hash);
        h.update(&aes.meta.dataset_hash);
        h.update(aes.whole.params.data.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>());
        format!("{:x}", h.finalize())
    };
    let ckpt_path = checkpoint_path(&cfg.out);
    let mut state = CheckpointMeta {
        key: key.clone(),
        epoch: 0,
        adam_step: 0,
        best_epoch: 0,
        best_val: f64::INFINITY,
        best_train: f64::INFINITY,
        history: Vec::new(),
    };
    let mut best = model.params.data.clone();
    if !fresh {
        match load_checkpoint(&ckpt_path)? {
            Some((meta, _)) if meta.key != key => tracing::warn!(
                checkpoint = %ckpt_path.display(),
                "the checkpoint is of another config or dataset: training from epoch 0 (it is replaced at the first checkpoint)"
            ),
            Some((meta, t)) => {
                let n = model.params.len();
                let tensor = |name: &str| {
                    match t.get(name) {
                    Some(v) if v.len() == n => Ok(v),
                    other => Err(TrainError::Io {
                        path: ckpt_path.clone(),
                        reason: format!(
                            "the checkpoint's `{name}` has {} values, the model {n}: move it away, or pass --fresh",
                            other.map_or(0, Vec::len)
                        ),
                    }),
                }
                };
                model.params.data.copy_from_slice(tensor("params")?);
                adam.m.copy_from_slice(tensor("adam.m")?);
                adam.v.copy_from_slice(tensor("adam.v")?);
                best.copy_from_slice(tensor("best")?);
                adam.step = meta.adam_step;
                state = meta;
            }
            None => {}
        }
    }
    let resumed_from = state.epoch;
    let (mut ws, mut grads, mut vws) = (Vec::new(), Vec::new(), Vec::new());
    let mut last_val = state.history.last().map_or(f64::NAN, |h| h.2);
    for epoch in state.epoch + 1..=cfg.optim.epochs {
        let mut rng = noise_rng(cfg.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ epoch as u64);
        let shards = train.shards(cfg.optim.shards, AHEAD, Some((&cfg.noise, &mut rng)));
        let parts = batch_gradient(&model, &shards, &train_cfg, &mut ws, &mut grads);
        if epoch == 1 || epoch % cfg.optim.val_every.max(1) == 0 || epoch == cfg.optim.epochs {
            // Validation of the weights this epoch's gradient was taken at.
            let v = batch_loss(&model, &val_shards, &val_cfg, &mut vws).total();
            if v < state.best_val {
                state.best_val = v;
                state.best_epoch = epoch - 1;
                state.best_train = parts.total();
                best.copy_from_slice(&model.params.data);
            }
            last_val = v;
            state.history.push((epoch - 1, parts.total(), v));
        }
        adam.update(&mut model.params.data, &grads[0]);
        state.epoch = epoch;
        state.adam_step = adam.step;
        let flow = progress(Progress {
            epoch,
            epochs: cfg.optim.epochs,
            train_loss: parts.total(),
            val_loss: last_val,
            best_val_loss: state.best_val,
        });
        let stop = flow.is_break() && epoch < cfg.optim.epochs;
        if stop || (epoch % cfg.optim.checkpoint_every.max(1) == 0 && epoch < cfg.optim.epochs) {
            save_checkpoint(
                &ckpt_path,
                &state,
                &[("params", &model.params.data), ("adam.m", &adam.m), ("adam.v", &adam.v), ("best", &best)],
            )?;
        }
        if stop {
            return Err(TrainError::Interrupted { epoch, checkpoint: ckpt_path });
        }
    }
    model.params.data.copy_from_slice(&best);
    let gap_cfg = LossConfig::for_shards(train_cfg.channel_weights.clone(), 0.0, &clean_train);
    let gap = batch_loss(&model, &clean_train, &gap_cfg, &mut vws);
    let out = Model {
        meta: ModelMeta {
            format: FORMAT,
            name: cfg.name.clone(),
            variant: cfg.variant.clone(),
            constraint_gamma: cfg.constraint.gamma,
            predict_ahead: AHEAD,
            tick_ns: data.manifest.tick_ns,
            lstm: arch,
            ae_whole: aes.meta.ae_whole.clone(),
            ae_thumb: aes.meta.ae_thumb.clone(),
            bounds: data.manifest.bounds.clone(),
            dataset_hash: data.manifest.content_hash.clone(),
            software: software(),
            training: TrainingRecord {
                seed: cfg.seed,
                epochs: cfg.optim.epochs,
                best_epoch: state.best_epoch,
                best_val_loss: state.best_val,
                train_loss: state.best_train,
                config: serde_json::to_value(cfg).unwrap_or_default(),
            },
            provenance: blindswitch_model::file::Provenance {
                rig: data.manifest.rig.clone(),
                dataset: cfg.dataset.display().to_string(),
                calibrations: data.manifest.calibrations.clone(),
            },
        },
        whole: aes.whole.encoder_only(blindswitch_model::file::WHOLE),
        thumb: aes.thumb.encoder_only(blindswitch_model::file::THUMB),
        lstm: model,
    };
    out.save(&cfg.out)?;
    let _ = std::fs::remove_file(&ckpt_path);
    Ok(PolicyReport {
        model: out,
        epochs_run: cfg.optim.epochs - resumed_from,
        resumed_from,
        history: state.history,
        loop_gap: gap.loop_gap / gap.segments.max(1) as f64,
    })
}

fn short(h: &str) -> &str {
    &h[..h.len().min(16)]
}

/// Sequences of a split as a model sees them (for analysis).
pub fn model_sequences(model: &Model, split: &blindswitch_dataset::SplitTensors) -> Sequences {
    sequences(split, &model.whole, &model.thumb, &model.meta.lstm.modalities)
}
