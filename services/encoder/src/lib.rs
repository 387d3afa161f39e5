//! The encoder service: each `TactileFrame` scaled exactly as the dataset was (baseline of the
//! trial's first frames subtracted, clipped, min-max per patch and axis with the model's
//! stored bounds), then through both autoencoders' encoders; publishes `TactileFeatures`
//! stamped like the frame, so the policy can pair them with the `HandState` of the same tick.
//!
//! The baseline is taken anew at every `encoder/start` (the supervisor calls it with the
//! trial's first stamp, when the hand is open and touches nothing), by the dataset's rule:
//! each taxel's first fresh reading from that stamp on. Until every patch has been seen no
//! features go out (one frame cycle, 100 ms).

use std::path::{Path, PathBuf};

use anyhow::Context;
use blindswitch_bus::control::ControlServer;
use blindswitch_bus::{Node, RigProfile};
use blindswitch_dataset::normalize::scale_tactile;
use blindswitch_dataset::Baseline;
use blindswitch_model::Model;
use blindswitch_schemas::control::{TrialAck, TrialStart};
use blindswitch_schemas::keys::{Query, Topic};
use blindswitch_schemas::layout::thumb_values;
use blindswitch_schemas::{TactileFeatures, TactileFrame};
use serde::Deserialize;
use tokio_util::sync::CancellationToken;

/// The model a profile without a `[encoder]` section runs (shipped in the repository).
pub const DEFAULT_MODEL: &str = "models/variant-i.safetensors";

/// The service's name on the bus.
pub const SERVICE: &str = "encoder";

/// The `[encoder]` section of a rig profile.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EncoderSettings {
    /// The model file whose encoders and bounds to use.
    pub model: PathBuf,
}

impl Default for EncoderSettings {
    fn default() -> Self {
        Self { model: PathBuf::from(DEFAULT_MODEL) }
    }
}

/// A model file and the acknowledgement that names it.
pub fn load_model(path: &Path) -> anyhow::Result<(Model, TrialAck)> {
    let (model, model_id) =
        Model::load_identified(path).with_context(|| format!("cannot load the model {}", path.display()))?;
    let ack = TrialAck { model_id, model_name: model.meta.name.clone(), variant: model.meta.variant.clone() };
    Ok((model, ack))
}

/// The frame-to-features computation, apart from the bus.
#[derive(Debug)]
pub struct Encoder {
    model: Model,
    baseline: Baseline,
    start_ns: u64,
    scaled: Vec<f32>,
    thumb: Vec<f32>,
}

impl Encoder {
    /// An encoder for a model; its baseline comes from the first frames it sees.
    pub fn new(model: Model) -> Self {
        Self { model, baseline: Baseline::default(), start_ns: 0, scaled: Vec::new(), thumb: Vec::new() }
    }

    /// Starts a trial: a new baseline from the frames stamped `start_ns` or later.
    pub fn start(&mut self, start_ns: u64) {
        self.baseline = Baseline::default();
        self.start_ns = start_ns;
    }

    /// The features of a frame, or None while the baseline is still being collected (or the
    /// frame is from before the trial).
    pub fn encode(&mut self, frame: &TactileFrame) -> Option<([f32; 10], [f32; 10])> {
        if frame.stamp_ns < self.start_ns {
            return None;
        }
        if !self.baseline.complete() && !self.baseline.feed(frame) {
            return None;
        }
        scale_tactile(&frame.raw, &self.baseline.values, &self.model.meta.bounds.tactile, &mut self.scaled);
        let array: &[f32; 1104] = self.scaled.as_slice().try_into().ok()?;
        let thumb_in = thumb_values(array);
        let (mut w, mut t) = (Vec::new(), std::mem::take(&mut self.thumb));
        self.model.whole.encode_one(&self.scaled, &mut w);
        self.model.thumb.encode_one(&thumb_in, &mut t);
        let out = (w.as_slice().try_into().ok()?, t.as_slice().try_into().ok()?);
        self.thumb = t;
        Some(out)
    }
}

/// Runs the encoder until `cancel` fires.
pub async fn run(node: Node, profile: &RigProfile, cancel: CancellationToken) -> anyhow::Result<()> {
    let settings: EncoderSettings = profile.section(SERVICE)?;
    let (model, ack) = load_model(&settings.model)?;
    if model.whole.features() != 10 || model.thumb.features() != 10 {
        anyhow::bail!(
            "{}: the encoders give {} and {} features; TactileFeatures carries 10 each",
            settings.model.display(),
            model.whole.features(),
            model.thumb.features()
        );
    }
    let mut encoder = Encoder::new(model);
    let mut frames = node.subscribe_queue::<TactileFrame>(Topic::TactileRaw, 256).await?;
    let features = node.publisher::<TactileFeatures>(Topic::TactileFeatures).await?;
    let start = ControlServer::declare(&node, Query::EncoderStart).await?;
    tracing::info!(model = %ack.model_id, "encoder is ready");
    loop {
        tokio::select! {
            frame = frames.recv() => {
                let frame = frame?;
                if let Some((whole, thumb)) = encoder.encode(&frame) {
                    let mut msg = TactileFeatures { frame_seq: frame.seq, whole, thumb, encoder_model: ack.model_id.clone(), ..Default::default() };
                    features.publish(frame.stamp_ns, &mut msg).await?;
                }
            }
            call = start.next() => {
                let call = call?;
                match call.parse::<TrialStart>() {
                    Ok(req) => {
                        tracing::info!(trial = %req.trial_id, start_ns = req.start_ns, "new baseline");
                        encoder.start(req.start_ns);
                        call.reply(&ack).await;
                    }
                    Err(e) => call.fail(e).await,
                }
            }
            _ = cancel.cancelled() => break,
        }
    }
    node.close().await;
    Ok(())
}
