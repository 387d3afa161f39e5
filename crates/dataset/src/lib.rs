//! Demonstrations to model-ready tensors: 10 Hz resampling, baseline, clipping and min-max
//! scaling, sub-task segments, safetensors and a manifest.
//!
//! The preparation follows the paper: recordings at 100 Hz are resampled to the 10 Hz policy
//! ticks; tactile values have each taxel's no-contact baseline subtracted, are clipped to
//! +-1000 counts, then min-max scaled per patch and axis to [0.1, 0.9]; joints and torques are
//! min-max scaled per joint to [0.1, 0.9]. Bounds come from the training split and are stored
//! with the dataset, so the model (and the encoder and policy services) can undo them.
//!
//! The scaling rules themselves live in `blindswitch-inputs`, shared with the online services.
//!
//! Knows nothing of Zenoh or MuJoCo: it reads recordings and writes files.
#![warn(missing_docs)]

pub mod build;
pub mod demo;
pub mod load;
pub mod noise;

pub use build::{build, BuildOptions, BuildReport, Manifest};
pub use demo::{read_demo, Demo, DemoError, Sidecar, TimelineSegment};
pub use load::{Dataset, LoadError, SplitTensors};
pub use noise::{noise_rng, NoiseConfig};
