//! The encoder service: each `TactileFrame` scaled exactly as the dataset was (baseline of the
//! trial's first frames subtracted, clipped, min-max per patch and axis with the model's
//! stored bounds), then through both autoencoders' encoders; publishes `TactileFeatures`
//! stamped like the frame, so the policy can pair them with the `HandState` of the same tick.
//!
//! The baseline is taken anew at every `encoder/start` (the supervisor calls it with the
//! trial's first stamp, when the hand is open and touches nothing), by the dataset's rule:
//! each taxel's first fresh reading from that stamp on. Until every patch has been seen no
//! features go out (one frame cycle, 100 ms).

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use anyhow::Context;
use blindswitch_bus::control::Server;
use blindswitch_bus::{Counters, Node, RigProfile, Setting};
use blindswitch_inputs::scale_tactile;
use blindswitch_inputs::Baseline;
use blindswitch_model::{Model, OnlineEncoder};
use blindswitch_schemas::control::{TrialAck, ENCODER_START};
use blindswitch_schemas::keys::{Query, Topic};
use blindswitch_schemas::layout::thumb_values;
use blindswitch_schemas::{TactileFeatures, TactileFrame};
use serde::Deserialize;
use tokio_util::sync::CancellationToken;

/// The model a profile without a `[encoder]` section runs (shipped in the repository).
pub const DEFAULT_MODEL: &str = blindswitch_model::VARIANT_I;

/// The service's name on the bus.
pub const SERVICE: &str = blindswitch_schemas::keys::services::ENCODER;

/// What this service is on the bus: its part of the graph `blindswitch graph` draws, and
/// what its certificate may do on a secured bus.
pub const SPEC: blindswitch_bus::ServiceSpec = blindswitch_bus::ServiceSpec {
    name: SERVICE,
    role: "the tactile feature encoder",
    publishes: &[Topic::TactileFeatures],
    needs: &[Topic::TactileRaw],
    takes: &[],
    serves: &[Query::EncoderStart],
    asks: &[],
    may_ask: &[],
    tools_ask: &[],
    // The threads a process running only this service uses: one, for the start query (frames
    // are encoded on Zenoh's receive thread).
    workers: blindswitch_bus::cli::Workers::One,
    // On the loop's path.
    priority: blindswitch_bus::cli::Priority::Loop,
};

/// Frames kept for a trial start that comes after its first frames (one whole-skin cycle).
const RECENT_FRAMES: usize = 10;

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

impl EncoderSettings {
    /// The setting `eval` gives the encoder it starts: the model under evaluation.
    pub fn override_model(path: &Path) -> Setting {
        Setting::path(SERVICE, "model", path)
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
    whole: OnlineEncoder,
    thumb: OnlineEncoder,
    baseline: Baseline,
    start_ns: u64,
    scaled: Vec<f32>,
}

impl Encoder {
    /// An encoder for a model; its baseline comes from the first frames it sees.
    pub fn new(model: Model) -> Self {
        let (whole, thumb) = (model.whole.online(), model.thumb.online());
        Self { model, whole, thumb, baseline: Baseline::default(), start_ns: 0, scaled: Vec::new() }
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
        let (mut w, mut t) = (Vec::new(), Vec::new());
        self.whole.encode(&self.scaled, &mut w);
        self.thumb.encode(&thumb_in, &mut t);
        Some((w.as_slice().try_into().ok()?, t.as_slice().try_into().ok()?))
    }

    /// [`Encoder::encode`] as the message the service publishes.
    pub fn features(&mut self, frame: &TactileFrame, model_id: &str) -> Option<TactileFeatures> {
        let (whole, thumb) = self.encode(frame)?;
        Some(TactileFeatures {
            frame_seq: frame.seq,
            whole,
            thumb,
            encoder_model: model_id.to_owned(),
            ..Default::default()
        })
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
    // The frames are encoded on Zenoh's receive thread as they arrive, and their features
    // published from there: a frame handed to this service's own thread would wait for that
    // thread to wake, which on a busy 2-core machine is the loop's largest single delay. The
    // start query (and the frames it replays) takes the same lock, so features still go out
    // in frame order.
    let state = Arc::new(Mutex::new(FrameLoop {
        encoder: Encoder::new(model),
        recent: VecDeque::with_capacity(RECENT_FRAMES),
        features: node.publisher::<TactileFeatures>(Topic::TactileFeatures).await?,
        model_id: ack.model_id.clone(),
        counters: node.counters().clone(),
    }));
    let on_frame = state.clone();
    let _frames = node
        .subscribe_callback::<TactileFrame>(Topic::TactileRaw, move |frame| {
            lock(&on_frame).frame(frame);
        })
        .await?;
    let start = Server::declare(&node, ENCODER_START).await?;
    tracing::info!(model = %ack.model_id, "encoder is ready");
    loop {
        tokio::select! {
            call = start.next() => {
                let call = call?;
                let req = &call.body;
                tracing::info!(trial = %req.trial_id, start_ns = req.start_ns, "new baseline");
                lock(&state).start(req.start_ns);
                call.reply(&ack).await;
            }
            _ = cancel.cancelled() => break,
        }
    }
    node.close().await;
    Ok(())
}

/// The encoder in the loop: what it holds between frames: the model and its baseline, the frames of the last
/// frame cycle (a trial's first frame, which world publishes with the reset before
/// `encoder/start` is called, may arrive before the start does), and where features go.
struct FrameLoop {
    encoder: Encoder,
    recent: VecDeque<TactileFrame>,
    features: blindswitch_bus::Publisher<TactileFeatures>,
    model_id: String,
    /// Where each frame's encoding time goes (the stats query's `step_us`).
    counters: Arc<Counters>,
}

impl FrameLoop {
    fn frame(&mut self, frame: TactileFrame) {
        // Wall time on purpose: how long the machine took, not a decision of the trial.
        let t0 = blindswitch_bus::clock::wall_instant();
        let features = self.encoder.features(&frame, &self.model_id);
        if let Some(mut msg) = features {
            self.counters.add_step(t0.elapsed());
            publish(&self.features, frame.stamp_ns, &mut msg);
        }
        if self.recent.len() == RECENT_FRAMES {
            self.recent.pop_front();
        }
        self.recent.push_back(frame);
    }

    /// A new baseline from `start_ns`: the trial's frames that came before the start feed it
    /// now, in order, as if they had come after it.
    fn start(&mut self, start_ns: u64) {
        self.encoder.start(start_ns);
        for frame in self.recent.iter().filter(|f| f.stamp_ns >= start_ns) {
            if let Some(mut msg) = self.encoder.features(frame, &self.model_id) {
                publish(&self.features, frame.stamp_ns, &mut msg);
            }
        }
    }
}

fn publish(features: &blindswitch_bus::Publisher<TactileFeatures>, stamp_ns: u64, msg: &mut TactileFeatures) {
    // Only a closed session fails here (the service is stopping); the frame's features are
    // then of no use to anyone.
    if let Err(e) = features.publish_blocking(stamp_ns, msg) {
        tracing::warn!(stamp_ns, error = %e, "features not published");
    }
}

fn lock(frames: &Mutex<FrameLoop>) -> std::sync::MutexGuard<'_, FrameLoop> {
    // A panic inside the encoder would poison the lock; the state is still whole (a frame is
    // applied or not), so the next frame goes on with it.
    frames.lock().unwrap_or_else(|e| e.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;
    use blindswitch_inputs::Bounds;
    use blindswitch_inputs::{tactile_channel, ModalityBounds};
    use blindswitch_model::file::{ModelMeta, FORMAT, THUMB, WHOLE};
    use blindswitch_model::{AeArch, AttnLstm, Autoencoder, LstmArch, TrainingRecord};

    fn model() -> Model {
        let whole = AeArch { input: 1104, hidden: vec![8], features: 10 };
        let thumb = AeArch { input: 186, hidden: vec![8], features: 10 };
        let lstm = LstmArch {
            modalities: vec![(blindswitch_inputs::Modality::Joints, 16)],
            hidden: 4,
            attention: false,
            attention_hidden: 0,
            attention_floor: 0.0,
            attention_gain: 1.0,
        };
        let b = |n, lo: f32, hi: f32| Bounds { min: vec![lo; n], max: vec![hi; n] };
        Model {
            meta: ModelMeta {
                format: FORMAT,
                name: "t".into(),
                variant: "IV".into(),
                constraint_gamma: 0.0,
                predict_ahead: 2,
                tick_ns: blindswitch_schemas::timing::TICK_NS,
                lstm: lstm.clone(),
                ae_whole: whole.clone(),
                ae_thumb: thumb.clone(),
                bounds: ModalityBounds {
                    joints: b(16, -1.0, 1.0),
                    torques: b(16, -1.0, 1.0),
                    tactile: b(54, -200.0, 600.0),
                },
                dataset_hash: String::new(),
                software: String::new(),
                training: TrainingRecord::default(),
                provenance: Default::default(),
            },
            whole: Autoencoder::init(whole, WHOLE, 1).encoder_only(WHOLE),
            thumb: Autoencoder::init(thumb, THUMB, 2).encoder_only(THUMB),
            lstm: AttnLstm::new(lstm.clone(), lstm.init(0)),
        }
    }

    #[test]
    fn frames_are_scaled_as_the_dataset_was_from_a_baseline_taken_at_the_trial_start() {
        let m = model();
        let mut enc = Encoder::new(m.clone());
        enc.start(1_000);
        let base: Vec<u16> = (0..1104).map(|v| 32_000 + (v % 7) as u16 * 100).collect();
        let mut frame = TactileFrame { stamp_ns: 500, fresh: [true; 18], ..Default::default() };
        frame.raw.copy_from_slice(&base);
        assert_eq!(enc.encode(&frame), None, "a frame from before the trial is not used");
        frame.stamp_ns = 1_000;
        assert!(enc.encode(&frame).is_some(), "all patches fresh: the baseline is complete at once");
        // Press one taxel of the thumb by 300 counts and one of a fingertip by 5000 (clipped).
        let mut pressed = frame.clone();
        pressed.stamp_ns = 1_010;
        let thumb_value =
            blindswitch_schemas::layout::SKIN.iter().find(|p| p.is_thumb()).unwrap().value_range().start + 2;
        pressed.raw[thumb_value] += 300;
        pressed.raw[5] += 5_000;
        let (w, t) = enc.encode(&pressed).unwrap();
        let scaled: Vec<f32> = (0..1104)
            .map(|v| {
                let counts = match v {
                    _ if v == thumb_value => 300.0,
                    5 => 1000.0,
                    _ => 0.0,
                };
                m.meta.bounds.tactile.scale(tactile_channel(v), counts)
            })
            .collect();
        let array: &[f32; 1104] = scaled.as_slice().try_into().unwrap();
        let (mut ew, mut et) = (Vec::new(), Vec::new());
        m.whole.online().encode(&scaled, &mut ew);
        m.thumb.online().encode(&thumb_values(array), &mut et);
        assert_eq!(w.to_vec(), ew);
        assert_eq!(t.to_vec(), et);
        // A new trial takes a new baseline: the pressed frame is then "no contact".
        enc.start(2_000);
        pressed.stamp_ns = 2_000;
        let (w2, _) = enc.encode(&pressed).unwrap();
        let zero: Vec<f32> =
            (0..1104).map(|v| m.meta.bounds.tactile.scale(tactile_channel(v), 0.0)).collect();
        let mut ez = Vec::new();
        m.whole.online().encode(&zero, &mut ez);
        assert_eq!(w2.to_vec(), ez);
    }
}
