//! What the trained models and the collected demonstrations say, as figures a paper or a lab
//! notebook can take: the attention weights over a demonstration or a trial (the paper's
//! Fig. 7, [`attention`]), the hidden state's principal components (Fig. 8, [`pca`]), whether
//! each input modality can tell an opened cap from a shut one where an opening attempt ends
//! ([`cues`]), and each variant's success against the simulator's imperfection level
//! ([`sensitivity`]).
//!
//! Offline and pure: it reads model files, datasets, demonstrations, recordings and results
//! databases, and writes PNGs; it reaches no bus. Each function returns what it measured; the
//! `blindswitch analyze` command prints it.

pub mod attention;
pub mod cues;
pub mod error;
pub mod pca;
pub mod plot;
pub mod sensitivity;

pub use error::AnalysisError;

use blindswitch_dataset::SplitTensors;
use blindswitch_model::{Batch, Model, Workspace};
use blindswitch_training::policy::model_sequences;

/// Runs the model over a split (inputs as in training, no noise): `[T][N][H]` hidden states
/// and `[T][N][M]` attention weights.
fn run_split(model: &Model, split: &SplitTensors) -> (Vec<f32>, Vec<f32>) {
    let seqs = model_sequences(model, split);
    let batch: Batch = seqs.shards(1, 2, None).pop().unwrap_or_default();
    let mut ws = Workspace::default();
    model.lstm.forward(&batch, &mut ws);
    (model.lstm.hidden(&ws).to_vec(), model.lstm.attention(&ws).to_vec())
}
