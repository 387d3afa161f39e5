//! Training the AE-LSTM: the autoencoders first (`kind = "autoencoders"`), then each policy
//! variant (`kind = "policy"`) on the features they give.
//!
//! Training is full-batch (one epoch = one Adam step over every training sequence, as the
//! paper's EIPL setup does with its small datasets), the batch split into a fixed number of
//! shards computed on parallel threads. Deterministic for a seed: the shard count comes from
//! the config, shard gradients are summed in a fixed order, and each epoch's input noise
//! comes from a generator seeded by (seed, epoch), so a resumed run is bit-identical to an
//! uninterrupted one.
#![warn(missing_docs)]

pub mod autoencoders;
pub mod config;
pub mod data;
pub mod policy;

use std::path::{Path, PathBuf};

use blindswitch_model::{AttnLstm, Batch, LossConfig, LossParts, ModelFileError, Workspace};

pub use autoencoders::train_autoencoders;
pub use config::{AeConfig, PolicyConfig, TrainConfig};
pub use policy::{train_policy, PolicyReport};

/// Training failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrainError {
    /// A file could not be read or written.
    #[error("{path}: {reason}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// A config field is wrong.
    #[error("{path}: field `{field}`: {reason}")]
    Config {
        /// The config file.
        path: PathBuf,
        /// The field.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The dataset could not be read.
    #[error(transparent)]
    Dataset(#[from] blindswitch_dataset::LoadError),
    /// A model file could not be read or written.
    #[error(transparent)]
    Model(#[from] ModelFileError),
    /// Stopped on request; the state is in the checkpoint.
    #[error("stopped after epoch {epoch}; run the same command again to go on from {checkpoint}")]
    Interrupted {
        /// Last epoch done.
        epoch: usize,
        /// Where the state is.
        checkpoint: PathBuf,
    },
    /// The inputs do not fit together.
    #[error("{0}")]
    Mismatch(String),
}

impl TrainError {
    pub(crate) fn io(path: &Path, e: &dyn std::fmt::Display) -> Self {
        Self::Io { path: path.to_owned(), reason: e.to_string() }
    }
}

/// Where a long training run is, for progress bars.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    /// Epochs done.
    pub epoch: usize,
    /// Epochs in all.
    pub epochs: usize,
    /// Training loss of the last epoch.
    pub train_loss: f64,
    /// Last validation loss.
    pub val_loss: f64,
    /// Lowest validation loss so far.
    pub best_val_loss: f64,
}

/// One full-batch gradient: every shard's forward and backward pass on its own thread, the
/// gradients summed in shard order into `grads[0]`. Returns the loss of the whole batch.
pub fn batch_gradient(
    model: &AttnLstm,
    shards: &[Batch],
    cfg: &LossConfig,
    workspaces: &mut Vec<Workspace>,
    grads: &mut Vec<Vec<f32>>,
) -> LossParts {
    let n = model.params.len();
    workspaces.resize_with(shards.len(), Workspace::default);
    grads.resize_with(shards.len(), Vec::new);
    for g in grads.iter_mut() {
        g.clear();
        g.resize(n, 0.0);
    }
    let parts: Vec<LossParts> = std::thread::scope(|scope| {
        let mut jobs = shards.iter().zip(workspaces.iter_mut()).zip(grads.iter_mut());
        let first = jobs.next();
        let handles: Vec<_> = jobs
            .map(|((b, ws), g)| {
                scope.spawn(move || {
                    model.forward(b, ws);
                    model.loss(b, cfg, ws, Some(g))
                })
            })
            .collect();
        let mut out = Vec::new();
        if let Some(((b, ws), g)) = first {
            model.forward(b, ws);
            out.push(model.loss(b, cfg, ws, Some(g)));
        }
        for h in handles {
            out.push(h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)));
        }
        out
    });
    let (head, rest) = grads.split_at_mut(1);
    for g in rest.iter() {
        for (a, b) in head[0].iter_mut().zip(g) {
            *a += b;
        }
    }
    let mut total = LossParts::default();
    for p in &parts {
        total.add(p);
    }
    total
}

/// The loss of a batch without gradients (validation), shards on parallel threads.
pub fn batch_loss(
    model: &AttnLstm,
    shards: &[Batch],
    cfg: &LossConfig,
    workspaces: &mut Vec<Workspace>,
) -> LossParts {
    workspaces.resize_with(shards.len(), Workspace::default);
    let parts: Vec<LossParts> = std::thread::scope(|scope| {
        let handles: Vec<_> = shards
            .iter()
            .zip(workspaces.iter_mut())
            .map(|(b, ws)| {
                scope.spawn(move || {
                    model.forward(b, ws);
                    model.loss(b, cfg, ws, None)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e))).collect()
    });
    let mut total = LossParts::default();
    for p in &parts {
        total.add(p);
    }
    total
}

/// The software version written into model files.
pub fn software() -> String {
    concat!("blindswitch ", env!("CARGO_PKG_VERSION")).to_owned()
}
