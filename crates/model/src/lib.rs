//! The AE-LSTM of Funabashi et al.: fully connected tactile autoencoders and the
//! attention-LSTM with the loop constraint, with hand-written forward and backward passes
//! (checked against finite differences), Adam, online stepping, and the self-describing model
//! file the encoder and policy services load.
//!
//! Why hand-written: one training epoch of the reference model (batch 40 x 600 steps) must
//! take at most 0.2 s on two cores, and one online step at most 10 us. The time loop here does
//! only what must be sequential (the per-step products with the recurrent and attention
//! weights); the weight gradients of all steps are one large GEMM each after the loop.
//!
//! Knows nothing of Zenoh or MuJoCo.
#![warn(missing_docs)]

pub mod ae;
pub mod file;
pub mod kernels;
pub mod lstm;
pub mod params;

pub use ae::{AeArch, Autoencoder, OnlineEncoder};

/// The shipped models of the four variants, in Table I's order, relative to the repository
/// (or the image's working folder): what `eval` runs by default.
pub const SHIPPED: [&str; 4] = [
    VARIANT_I,
    "models/variant-ii.safetensors",
    "models/variant-iii.safetensors",
    "models/variant-iv.safetensors",
];

/// The shipped model of variant I: the encoder's and the policy's default model.
pub const VARIANT_I: &str = "models/variant-i.safetensors";
pub use file::{AeFile, AeMeta, Model, ModelFileError, ModelMeta, TrainingRecord};
pub use lstm::{AttnLstm, Batch, LossConfig, LossParts, LstmArch, Online, Workspace};
pub use params::{Adam, Params};
