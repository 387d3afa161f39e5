//! The policy service: the attention-LSTM of a self-describing model file, closed around the
//! hand at 10 Hz.
//!
//! At every policy tick of a trial it takes that tick's `HandState` (joints, torques) and the
//! encoder's `TactileFeatures` of the same tick, scales them with the model's stored bounds,
//! steps the LSTM (its state carried across ticks, reset by `policy/start`), and publishes a
//! `HandCommand` stamped for the tick whose targets are the predicted joints plus the PD
//! error that gives the predicted torques ([`Targets`]: the hand is driven to the state *and*
//! the effort of the demonstrations), and a `PolicyOutput` with the prediction, attention
//! weights and hidden state. It talks to the rig only through the bus, so it can run on
//! another machine (`--connect`).
//!
//! The first `warmup_ticks` ticks of a trial (the encoder needs one frame cycle for its
//! baseline) the policy answers with Hold; every later tick waits for the features stamped
//! with that tick, so in lockstep a trial is the same whatever order messages arrive in.
//! On a wall-clock rig the next tick's state may come before this tick's features: ticks wait
//! in order, each answered as soon as its features are in, and a tick still waiting when a
//! newer one is complete is given up (logged and counted), never stepped out of order.
//! Outside a trial it answers nothing, so world waits for the next trial in lockstep.
//! A tick is answered on Zenoh's receive thread, by the callback of the message that
//! completes it: no thread of this service has to wake between a tick's features and its
//! command.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use anyhow::Context;
use blindswitch_bus::control::Server;
use blindswitch_bus::presence::AliveWatch;
use blindswitch_bus::{Node, RigProfile, Setting};
use blindswitch_inputs::Modality;
use blindswitch_model::{Model, Online};
use blindswitch_schemas::control::{TrialAck, POLICY_START, POLICY_STOP};
use blindswitch_schemas::keys::services::SUPERVISOR;
use blindswitch_schemas::keys::{Query, ServiceName, Topic};
use blindswitch_schemas::layout::JOINTS;
use blindswitch_schemas::timing::{is_tick, TICK_NS};
use blindswitch_schemas::{CommandMode, HandCommand, HandState, PolicyOutput, TactileFeatures};
use serde::Deserialize;
use tokio_util::sync::CancellationToken;

/// The model a profile without a `[policy]` section runs (shipped in the repository).
pub const DEFAULT_MODEL: &str = blindswitch_model::VARIANT_I;

/// The service's name on the bus.
pub const SERVICE: &str = blindswitch_schemas::keys::services::POLICY;

/// What this service is on the bus: its part of the graph `blindswitch graph` draws, and
/// what its certificate may do on a secured bus.
pub const SPEC: blindswitch_bus::ServiceSpec = blindswitch_bus::ServiceSpec {
    name: SERVICE,
    role: "the attention-LSTM policy: the one that commands the hand in a trial",
    publishes: &[Topic::HandCommand, Topic::PolicyOutput],
    needs: &[Topic::HandState, Topic::TactileFeatures],
    takes: &[],
    serves: &[Query::PolicyStart, Query::PolicyStop],
    asks: &[],
    may_ask: &[],
    tools_ask: &[],
    // The threads a process running only this service uses: one, for the start and stop
    // queries (the ticks are answered on Zenoh's receive thread).
    workers: blindswitch_bus::cli::Workers::One,
    // On the loop's path.
    priority: blindswitch_bus::cli::Priority::Loop,
};

/// The `[policy]` section of a rig profile.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PolicySettings {
    /// The model file to run.
    pub model: PathBuf,
    /// Ticks at a trial's start that hold without features: the encoder's baseline takes one
    /// whole-skin refresh (100 ms), so the first tick has none. From then on every tick waits
    /// for the features stamped with it, so a trial does not depend on which arrived first.
    pub warmup_ticks: u32,
    /// How the predicted joints and torques become the command's targets.
    pub targets: Targets,
}

impl PolicySettings {
    /// The setting `eval` gives the policy it starts: the model under evaluation.
    pub fn override_model(path: &std::path::Path) -> Setting {
        Setting::path(SERVICE, "model", path)
    }

    /// The id results are stored and resumed under: the model file's id, with the settings
    /// that change what the policy does appended where they are not the defaults (e.g.
    /// `variant-i@a8e71c4f2215+targets=position`), so a run with other settings is neither
    /// taken for the stored one on resume nor counted with it in Table I.
    pub fn identify(&self, file_id: &str) -> String {
        let default = Self::default();
        let mut differs = Vec::new();
        if self.targets != default.targets {
            differs.push(format!("targets={}", self.targets.name()));
        }
        if self.warmup_ticks != default.warmup_ticks {
            differs.push(format!("warmup_ticks={}", self.warmup_ticks));
        }
        match differs.is_empty() {
            true => file_id.to_owned(),
            false => format!("{file_id}+{}", differs.join(",")),
        }
    }
}

impl Default for PolicySettings {
    fn default() -> Self {
        Self { model: PathBuf::from(DEFAULT_MODEL), warmup_ticks: 1, targets: Targets::default() }
    }
}

/// How a prediction becomes joint targets.
///
/// The model predicts the hand's *state* two ticks ahead, joints and torques, but the hand is
/// commanded by *targets* that its PD loop turns into torque. Where a finger pushes on
/// something (the grasp, the thumb on the lid's lip) the state lags the target by the PD
/// error that makes the force, so commanding the predicted joints alone asks for less force
/// than the demonstration used: the thumb stalls on the lip short of the detent. With
/// `Force`, the command carries the predicted torque as its feed-forward `effort` beside the
/// predicted joints as targets, so at the predicted state the driver's PD law adds nothing
/// and the hand gives the predicted torque: the command that produces the predicted state
/// and effort together.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Targets {
    /// The predicted joints as targets and the predicted torque as the feed-forward effort.
    #[default]
    Force,
    /// The predicted joints as they are.
    Position,
}

impl Targets {
    /// The name a profile gives it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Force => "force",
            Self::Position => "position",
        }
    }
}

/// How long the supervisor that started a trial may be off the bus before the policy stops
/// commanding: three ticks. Wall time on purpose: the question is whether a process is alive,
/// not what the world does (a secured bus was seen to drop a live token for a moment).
pub const OWNER_GRACE: std::time::Duration = std::time::Duration::from_millis(300);

/// Tick states and tick features kept waiting for their other half (1.6 s of ticks).
const TICKS_KEPT: usize = 16;

/// The policy ticks of a trial waiting to be answered: their `HandState`s and the
/// `TactileFeatures` of policy ticks, each oldest first. In lockstep at most one state waits
/// (world waits for its command); on a wall-clock rig the next tick's state can come before
/// this tick's features, and the older tick must not then be lost for good.
#[derive(Debug, Default)]
struct Pending {
    states: VecDeque<HandState>,
    features: VecDeque<TactileFeatures>,
    answered: Option<u64>,
    /// Ticks given up since the service started.
    given_up: u64,
}

/// A tick to answer now.
#[derive(Debug)]
struct Ready {
    hand: HandState,
    /// The tick's features; None during the warm-up (the command holds).
    features: Option<TactileFeatures>,
    /// Older ticks still waiting that are given up for this one.
    given_up: usize,
}

impl Pending {
    fn state(&mut self, s: HandState) {
        // A tick is answered once, even if its state comes twice.
        if is_tick(s.stamp_ns) && self.answered.is_none_or(|a| s.stamp_ns > a) {
            keep_newest(&mut self.states, s);
        }
    }

    fn features(&mut self, f: TactileFeatures) {
        if is_tick(f.stamp_ns) {
            keep_newest(&mut self.features, f);
        }
    }

    fn start(&mut self, start_ns: u64) {
        self.answered = None;
        self.states.retain(|s| s.stamp_ns >= start_ns);
        self.features.retain(|f| f.stamp_ns >= start_ns);
    }

    fn stop(&mut self) {
        self.states.clear();
    }

    /// The newest tick whose state and features are both in (or that holds, before
    /// `warmup_end`). Every message completes at most one tick and a complete tick is taken at
    /// once, so ticks come out in order; older ones still waiting then are late, given up.
    fn next(&mut self, warmup_end: u64) -> Option<Ready> {
        let has_features = |s: &HandState| self.features.iter().any(|f| f.stamp_ns == s.stamp_ns);
        let ready = self.states.iter().rposition(|s| s.stamp_ns < warmup_end || has_features(s))?;
        let hand = self.states.drain(..=ready).next_back()?;
        let tick = hand.stamp_ns;
        let features = match tick < warmup_end {
            true => None,
            false => self.features.iter().find(|f| f.stamp_ns == tick).cloned(),
        };
        self.features.retain(|f| f.stamp_ns > tick);
        self.answered = Some(tick);
        self.given_up += ready as u64;
        Some(Ready { hand, features, given_up: ready })
    }
}

/// Appends `item`, dropping the oldest once [`TICKS_KEPT`] are kept.
fn keep_newest<T>(queue: &mut VecDeque<T>, item: T) {
    if queue.len() == TICKS_KEPT {
        queue.pop_front();
    }
    queue.push_back(item);
}

/// The model in the loop, apart from the bus: inputs in, command and outputs out.
#[derive(Debug)]
pub struct Policy {
    model: Model,
    state: Online,
    x: Vec<f32>,
    targets: Targets,
}

/// What one step gives.
#[derive(Debug, Clone)]
pub struct StepOut {
    /// Joint targets, radians.
    pub target_rad: [f64; JOINTS],
    /// Feed-forward torque per joint, normalised units (zero unless `Targets::Force`).
    pub effort: [f64; JOINTS],
    /// The whole prediction (scaled units).
    pub predicted: Vec<f32>,
    /// Attention per modality in the order whole, thumb, joints, torques (1 for every modality
    /// present without attention, 0 for one absent).
    pub attention: [f32; 4],
    /// The new hidden state.
    pub hidden: Vec<f32>,
}

impl Policy {
    /// A policy with a fresh state that turns predictions into targets as `targets` says.
    pub fn new(model: Model, targets: Targets) -> Self {
        let state = model.lstm.online();
        Self { model, state, x: Vec::new(), targets }
    }

    /// The model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// Forgets the recurrent state (a new trial).
    pub fn reset(&mut self) {
        self.state = self.model.lstm.online();
    }

    /// One tick.
    pub fn step(&mut self, hand: &HandState, features: &TactileFeatures) -> StepOut {
        let b = &self.model.meta.bounds;
        self.x.clear();
        for &(m, _) in &self.model.meta.lstm.modalities {
            match m {
                Modality::TactileWhole => self.x.extend_from_slice(&features.whole),
                Modality::TactileThumb => self.x.extend_from_slice(&features.thumb),
                Modality::Joints => {
                    self.x.extend((0..JOINTS).map(|j| b.joints.scale(j, hand.position_rad[j] as f32)))
                }
                Modality::Torques => {
                    self.x.extend((0..JOINTS).map(|j| b.torques.scale(j, hand.torque[j] as f32)))
                }
            }
        }
        self.model.lstm.step(&mut self.state, &self.x);
        let mut target_rad = hand.position_rad;
        let mut effort = [0.0; JOINTS];
        if let Some((at, _)) = self.model.meta.offset_of(Modality::Joints) {
            for (j, t) in target_rad.iter_mut().enumerate() {
                *t = f64::from(b.joints.unscale(j, self.state.y[at + j]));
            }
            let torques = self.model.meta.offset_of(Modality::Torques);
            if let (Targets::Force, Some((at, _))) = (self.targets, torques) {
                for (j, e) in effort.iter_mut().enumerate() {
                    *e = f64::from(b.torques.unscale(j, self.state.y[at + j]));
                }
            }
        }
        let mut attention = [0.0f32; 4];
        for (i, &(m, _)) in self.model.meta.lstm.modalities.iter().enumerate() {
            let slot = match m {
                Modality::TactileWhole => 0,
                Modality::TactileThumb => 1,
                Modality::Joints => 2,
                Modality::Torques => 3,
            };
            attention[slot] = self.state.alpha[i];
        }
        StepOut {
            target_rad,
            effort,
            predicted: self.state.y.clone(),
            attention,
            hidden: self.state.h.clone(),
        }
    }
}

#[derive(Debug, Clone, Copy)]
enum Mode {
    Idle,
    /// A trial from `start_ns`, given up once its ticks stop reaching the policy for
    /// `command_gap_ns` (0: never).
    Running {
        start_ns: u64,
        command_gap_ns: u64,
    },
}

/// Whether a tick `tick` that comes after `since` (the last tick answered, or the trial's
/// start), `silent_ns` of wall time after the policy last answered one, means the trial is
/// over: the policy commanded nothing for the supervisor's whole command gap, so the
/// supervisor has aborted the trial (`TrialStart::command_gap_ns`). Of the ticks' time: the
/// ticks between never came (a lossy link); of the wall clock: they come late, all at once
/// (a link that came back and delivers what it held, a process that was stopped).
fn trial_lost(since: u64, tick: u64, silent_ns: u64, command_gap_ns: u64) -> bool {
    command_gap_ns > 0 && (tick.saturating_sub(since) >= command_gap_ns || silent_ns >= command_gap_ns)
}

/// The policy in the loop: the model, the trial it runs and the ticks waiting for their other
/// half, with where commands and outputs go. Both subscribers' callbacks and the start and
/// stop queries take it under one lock, so a tick is answered by whichever of its two
/// messages completes it, on the thread that delivered that message.
struct TickLoop {
    policy: Policy,
    mode: Mode,
    pending: Pending,
    warmup_ticks: u32,
    model_id: String,
    commands: blindswitch_bus::Publisher<HandCommand>,
    outputs: blindswitch_bus::Publisher<PolicyOutput>,
    /// Where each step's time goes (the stats query's `step_us`).
    counters: Arc<blindswitch_bus::Counters>,
    /// When the policy last answered a tick of its trial, or the trial started: wall time on
    /// purpose, since a link that held the ticks back shows only there.
    answered_at: std::time::Instant,
}

impl TickLoop {
    fn state(&mut self, s: HandState) {
        self.pending.state(s);
        self.answer();
    }

    fn features(&mut self, f: TactileFeatures) {
        self.pending.features(f);
        self.answer();
    }

    /// A new trial from `start_ns`. Its first tick's state may already be in (world publishes
    /// it with the reset, before the supervisor starts the policy): it is answered now.
    fn start(&mut self, start_ns: u64, command_gap_ns: u64) {
        self.policy.reset();
        self.mode = Mode::Running { start_ns, command_gap_ns };
        self.answered_at = blindswitch_bus::clock::wall_instant();
        self.pending.start(start_ns);
        self.answer();
    }

    fn stop(&mut self) {
        self.mode = Mode::Idle;
        self.pending.stop();
    }

    /// Steps and publishes the tick that is complete, if one is.
    fn answer(&mut self) {
        let Mode::Running { start_ns, command_gap_ns } = self.mode else { return };
        let warmup_end = start_ns + u64::from(self.warmup_ticks) * TICK_NS;
        let since = self.pending.answered.unwrap_or(start_ns);
        let Some(ready) = self.pending.next(warmup_end) else { return };
        let now = blindswitch_bus::clock::wall_instant();
        let silent_ns = now.duration_since(self.answered_at).as_nanos() as u64;
        if trial_lost(since, ready.hand.stamp_ns, silent_ns, command_gap_ns) {
            // The link came back (or the process woke) after the supervisor gave the trial
            // up: commanding its ticks now would move a hand nobody owns. Idle until the
            // next `policy/start`; the hand driver holds meanwhile.
            tracing::warn!(
                last_tick_ns = since,
                tick_ns = ready.hand.stamp_ns,
                silent_s = silent_ns as f64 * 1e-9,
                "the policy answered no tick for the supervisor's command gap: the trial is over, no more commands"
            );
            self.stop();
            return;
        }
        self.answered_at = now;
        if ready.given_up > 0 {
            tracing::warn!(
                given_up = ready.given_up,
                skipped = self.pending.given_up,
                tick_ns = ready.hand.stamp_ns,
                "ticks whose features never came are given up (the encoder runs behind)"
            );
        }
        let tick = ready.hand.stamp_ns;
        let (mut command, output) = match ready.features {
            // The encoder is still taking the trial's baseline: hold (whatever features of
            // this tick exist were made before the encoder heard of the trial).
            None => (HandCommand { mode: CommandMode::Hold, ..Default::default() }, None),
            Some(f) => {
                // Wall time on purpose: how long the machine took (the stats query reports it).
                let t0 = blindswitch_bus::clock::wall_instant();
                let out = self.policy.step(&ready.hand, &f);
                self.counters.add_step(t0.elapsed());
                let output = PolicyOutput {
                    model_id: self.model_id.clone(),
                    predicted: out.predicted,
                    attention: out.attention,
                    hidden: out.hidden,
                    ..Default::default()
                };
                let command = HandCommand {
                    mode: CommandMode::Position,
                    target_rad: out.target_rad,
                    effort: out.effort,
                    ..Default::default()
                };
                (command, Some(output))
            }
        };
        // The command first: the world (in lockstep) waits for it; the output is for the
        // record and the live view. Only a closed session fails here (the service is
        // stopping), and then the tick is of no use to anyone.
        if let Err(e) = self.commands.publish_blocking(tick, &mut command) {
            tracing::warn!(tick_ns = tick, error = %e, "command not published");
        }
        if let Some(mut output) = output {
            if let Err(e) = self.outputs.publish_blocking(tick, &mut output) {
                tracing::warn!(tick_ns = tick, error = %e, "policy output not published");
            }
        }
    }
}

fn lock(ticks: &Mutex<TickLoop>) -> std::sync::MutexGuard<'_, TickLoop> {
    // A panic inside a step would poison the lock; the state is still whole (a tick is
    // answered or not), so the next message goes on with it.
    ticks.lock().unwrap_or_else(|e| e.into_inner())
}

/// Runs the policy until `cancel` fires.
pub async fn run(node: Node, profile: &RigProfile, cancel: CancellationToken) -> anyhow::Result<()> {
    let settings: PolicySettings = profile.section(SERVICE)?;
    let (model, file_id) = Model::load_identified(&settings.model)
        .with_context(|| format!("cannot load the model {}", settings.model.display()))?;
    let model_id = settings.identify(&file_id);
    let ack = TrialAck {
        model_id: model_id.clone(),
        model_name: model.meta.name.clone(),
        variant: model.meta.variant.clone(),
    };
    let inputs = model.meta.lstm.inputs();
    // A tick is stepped and its command published on Zenoh's receive thread, from the
    // callback of whichever message completes it: handing it to this service's own thread
    // would cost a thread wakeup, on a busy 2-core machine the loop's largest single delay
    // (as in the encoder). A step takes a few microseconds.
    let ticks = Arc::new(Mutex::new(TickLoop {
        policy: Policy::new(model, settings.targets),
        mode: Mode::Idle,
        pending: Pending::default(),
        warmup_ticks: settings.warmup_ticks,
        model_id: model_id.clone(),
        commands: node.publisher::<HandCommand>(Topic::HandCommand).await?,
        outputs: node.publisher::<PolicyOutput>(Topic::PolicyOutput).await?,
        counters: node.counters().clone(),
        answered_at: blindswitch_bus::clock::wall_instant(),
    }));
    let on_state = ticks.clone();
    let _states =
        node.subscribe_callback::<HandState>(Topic::HandState, move |s| lock(&on_state).state(s)).await?;
    let on_features = ticks.clone();
    let _features = node
        .subscribe_callback::<TactileFeatures>(Topic::TactileFeatures, move |f| {
            lock(&on_features).features(f)
        })
        .await?;
    let start = Server::declare(&node, POLICY_START).await?;
    let stop = Server::declare(&node, POLICY_STOP).await?;
    // Only the supervisor starts a trial (on a secured bus, only it may): a trial whose
    // supervisor is gone has no owner, and the policy stops commanding (the hand driver then
    // holds where the hand is).
    let owner = ServiceName::new(SUPERVISOR)?;
    let watch = AliveWatch::start(node.session(), node.rig()).await?;
    let mut trial: Option<String> = None;
    tracing::info!(model = %model_id, inputs, "policy is ready");
    loop {
        tokio::select! {
            call = start.next() => {
                let call = call?;
                let req = &call.body;
                tracing::info!(trial = %req.trial_id, start_ns = req.start_ns, "trial starts");
                lock(&ticks).start(req.start_ns, req.command_gap_ns);
                trial = Some(req.trial_id.clone());
                call.reply(&ack).await;
            }
            call = stop.next() => {
                let call = call?;
                lock(&ticks).stop();
                trial = None;
                call.reply(&ack).await;
            }
            () = watch.gone(&owner), if trial.is_some() => {
                tokio::select! {
                    () = watch.arrives(&owner) => {}
                    () = tokio::time::sleep(OWNER_GRACE) => {
                        tracing::warn!(
                            trial = trial.as_deref().unwrap_or_default(),
                            "the supervisor that started this trial left the bus: no more commands (the hand holds)"
                        );
                        lock(&ticks).stop();
                        trial = None;
                    }
                }
            }
            _ = cancel.cancelled() => break,
        }
    }
    node.close().await;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped_model() -> Model {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").join(DEFAULT_MODEL);
        Model::load(&path).expect("the shipped variant I model loads")
    }

    fn inputs() -> (HandState, TactileFeatures) {
        // A grasp-like posture pressing on something: the torques are not zero.
        let hand = HandState {
            position_rad: std::array::from_fn(|j| [0.0, 0.3, 1.1, 0.7][j % 4]),
            torque: std::array::from_fn(|j| if j % 4 == 1 { 0.2 } else { 0.01 }),
            ..Default::default()
        };
        let features = TactileFeatures { whole: [0.3; 10], thumb: [0.2; 10], ..Default::default() };
        (hand, features)
    }

    fn at(stamp_ns: u64) -> (HandState, TactileFeatures) {
        let (mut h, mut f) = inputs();
        (h.stamp_ns, f.stamp_ns) = (stamp_ns, stamp_ns);
        (h, f)
    }

    #[test]
    fn settings_that_change_the_policy_are_part_of_the_id_results_are_stored_under() {
        let id = "variant-i@a8e71c4f2215";
        assert_eq!(PolicySettings::default().identify(id), id, "the defaults keep the file's id");
        let position = PolicySettings { targets: Targets::Position, ..Default::default() };
        assert_eq!(position.identify(id), "variant-i@a8e71c4f2215+targets=position");
        let both = PolicySettings { warmup_ticks: 2, ..position };
        assert_eq!(both.identify(id), "variant-i@a8e71c4f2215+targets=position,warmup_ticks=2");
        let model_only = PolicySettings { model: "elsewhere.safetensors".into(), ..Default::default() };
        assert_eq!(model_only.identify(id), id, "the file is named by its hash, not its path");
    }

    #[test]
    fn ticks_are_answered_in_order_when_a_tick_s_features_come_after_the_next_tick_s_state() {
        let mut p = Pending::default();
        p.start(0);
        let ((h1, f1), (h2, f2)) = (at(TICK_NS), at(2 * TICK_NS));
        p.state(h1);
        p.state(h2);
        assert!(p.next(TICK_NS).is_none(), "no features yet");
        p.features(f1);
        let first = p.next(TICK_NS).expect("tick 1 is complete");
        assert_eq!((first.hand.stamp_ns, first.given_up), (TICK_NS, 0));
        assert_eq!(first.features.map(|f| f.stamp_ns), Some(TICK_NS));
        p.features(f2);
        let second = p.next(TICK_NS).expect("tick 2 is complete");
        assert_eq!((second.hand.stamp_ns, second.given_up), (2 * TICK_NS, 0));
        assert!(p.next(TICK_NS).is_none(), "each tick once");
    }

    #[test]
    fn a_tick_whose_features_never_come_is_given_up_for_a_newer_complete_one_and_never_answered_late() {
        let mut p = Pending::default();
        p.start(0);
        let ((h1, f1), (h2, f2)) = (at(TICK_NS), at(2 * TICK_NS));
        p.state(h1.clone());
        p.state(h2);
        p.features(f2);
        let r = p.next(TICK_NS).expect("tick 2 is complete");
        assert_eq!((r.hand.stamp_ns, r.given_up, p.given_up), (2 * TICK_NS, 1, 1));
        p.features(f1);
        p.state(h1);
        assert!(p.next(TICK_NS).is_none(), "tick 1 is past: not stepped out of order");
    }

    #[test]
    fn warm_up_ticks_hold_without_features_and_frames_between_ticks_are_not_ticks() {
        let mut p = Pending::default();
        p.start(0);
        let (h0, _) = at(0);
        let r = p.next(TICK_NS);
        assert!(r.is_none());
        p.state(h0);
        let r = p.next(TICK_NS).expect("the warm-up tick holds at once");
        assert!(r.features.is_none());
        let (h, _) = at(TICK_NS + 10_000_000);
        p.state(h);
        assert!(p.states.is_empty(), "a 100 Hz state between ticks is not kept");
    }

    #[test]
    fn a_trial_whose_ticks_stopped_coming_for_the_command_gap_is_lost() {
        let gap = 10 * TICK_NS;
        let mut p = Pending::default();
        p.start(0);
        for tick in 0..10 {
            let (h, f) = at(tick * TICK_NS);
            p.state(h);
            p.features(f);
            let since = p.answered.unwrap_or(0);
            let r = p.next(0).expect("each tick is complete");
            assert!(!trial_lost(since, r.hand.stamp_ns, TICK_NS, gap), "tick {tick} follows the one before");
        }
        // The link drops after tick 9 (0.9 s); what comes next is tick 19, the supervisor's
        // 1 s later: the supervisor has aborted the trial by then.
        let since = p.answered.unwrap();
        assert!(!trial_lost(since, 18 * TICK_NS, 9 * TICK_NS, gap), "0.9 s of silence is inside the gap");
        assert!(trial_lost(since, 19 * TICK_NS, 10 * TICK_NS, gap), "1.0 s is the gap");
        // The link held the ticks and delivers them now, in order: the next tick follows the
        // last one answered, but it comes 2 s late.
        assert!(trial_lost(since, 10 * TICK_NS, 20 * TICK_NS, gap), "ticks that come a gap late");
        assert!(!trial_lost(since, 10 * TICK_NS, 9 * TICK_NS, gap));
        assert!(
            !trial_lost(since, 19 * TICK_NS, 20 * TICK_NS, 0),
            "in lockstep a trial is never lost to a gap"
        );
        // A trial whose very first ticks never came is lost as well.
        assert!(trial_lost(5 * TICK_NS, 15 * TICK_NS, 0, gap));
    }

    #[test]
    fn force_targets_make_the_pd_law_give_the_predicted_torque_at_the_predicted_joints() {
        let (hand, features) = inputs();
        let mut force = Policy::new(shipped_model(), Targets::Force);
        let mut position = Policy::new(shipped_model(), Targets::Position);
        let f = force.step(&hand, &features);
        let p = position.step(&hand, &features);
        assert_eq!(f.predicted, p.predicted, "the targets setting does not touch the model");
        let meta = &force.model().meta;
        let (jt, _) = meta.offset_of(Modality::Torques).expect("variant I predicts torques");
        let mut pushing = 0;
        for j in 0..JOINTS {
            // Both command the predicted joints; only force adds the predicted torque.
            let q = p.target_rad[j];
            assert_eq!(f.target_rad[j], q, "joint {j}: the targets are the predicted joints");
            assert_eq!(p.effort[j], 0.0, "joint {j}: position targets carry no effort");
            let tau = f64::from(meta.bounds.torques.unscale(j, f.predicted[jt + j]));
            assert_eq!(f.effort[j], tau, "joint {j}: the effort is the predicted torque");
            // At rest at the predicted joints, the hand's PD law on the force command gives the
            // predicted torque (where it is inside the joint's PWM clamp).
            let pd = blindswitch_allegro::pd_torque(j, f.target_rad[j], q, 0.0, f.effort[j]);
            if tau.abs() < blindswitch_allegro::JOINT_SPECS[j].torque_limit() {
                assert!((pd - tau).abs() < 1e-9, "joint {j}: PD gives {pd}, predicted torque {tau}");
            }
            // Not vacuous: some torque well above the 1e-6 of the check (the shipped variant I
            // predicts up to about 0.03 N m at these inputs).
            if tau.abs() > 0.02 {
                pushing += 1;
            }
        }
        assert!(pushing > 0, "some predicted torque is large enough to matter: {:?}", f.predicted);
    }
}
