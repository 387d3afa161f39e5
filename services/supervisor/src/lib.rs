//! The experiment supervisor: runs an evaluation protocol trial by trial with whatever policy
//! is on the bus, decides every outcome in trial time, records and stores every trial, and
//! answers result queries.
//!
//! A trial: reset the world (bottle, offset, seed) -> start a recording of the rig -> give the
//! encoder and the policy the trial's first stamp -> follow `WorldState` and `HandState` with a
//! [`classify::Judge`] until it decides (failure at exactly the limit, or the observation
//! after opening is over) -> stop the policy -> store. A policy that disappears mid-trial
//! (its liveliness token goes), a world that stops sending state, a service that does not
//! answer at the start: the trial is stored as aborted with the reason, and the next trial
//! waits until a policy is back.

pub mod classify;
mod devices;
pub mod liveliness;
mod operator;
pub mod protocol;
mod results;
mod trial;

use std::path::PathBuf;

use blindswitch_bus::control::Server;
use blindswitch_bus::{Node, RigProfile, Setting};
use blindswitch_schemas::control::{RunReply, SUPERVISOR_JUDGE, SUPERVISOR_RUN};
use blindswitch_schemas::keys::{services, Query, Topic};
use blindswitch_schemas::{HandCommand, HandState, TrialEvent, WorldState};
use serde::Deserialize;
use tokio_util::sync::CancellationToken;
use tracing::Instrument;

use crate::classify::{Outcome, Verdict};
use crate::devices::Devices;
use crate::liveliness::Liveliness;
use crate::protocol::Protocol;
use crate::trial::{trial_id, Supervisor};
use blindswitch_results::store::Store;

/// The service's name on the bus.
pub const SERVICE: &str = services::SUPERVISOR;

/// What this service is on the bus: its part of the graph `blindswitch graph` draws, and
/// what its certificate may do on a secured bus.
pub const SPEC: blindswitch_bus::ServiceSpec = blindswitch_bus::ServiceSpec {
    name: SERVICE,
    role: "the supervisor: resets the world, starts and stops encoder and policy, stores trials",
    publishes: &[Topic::TrialEvents],
    needs: &[Topic::HandState, Topic::HandCommand],
    // The lid's truth where a simulator judges; the drivers' status where there are drivers.
    takes: &[Topic::WorldState, Topic::HandStatus, Topic::TactileStatus],
    serves: &[Query::SupervisorRun, Query::SupervisorResults, Query::SupervisorJudge],
    asks: &[Query::EncoderStart, Query::PolicyStart, Query::PolicyStop],
    // Only with `judge = "world"`: an operator places the real rig's bottle.
    may_ask: &[Query::WorldReset, Query::WorldObjects],
    // `collect` is the supervisor's side of a demonstration: it arms and starts the teacher.
    tools_ask: &[Query::TeacherArm, Query::TeacherStart],
    // It writes trials to SQLite and per-trial recordings beside its trial loop.
    workers: blindswitch_bus::cli::Workers::PerCore,
    // Off the loop's path (it judges from stamped messages, records and stores), so the loop
    // services go first for a core.
    priority: blindswitch_bus::cli::Priority::Background,
};

/// The `[supervisor]` section of a rig profile.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SupervisorSettings {
    /// The results database.
    pub db: PathBuf,
    /// Folder of the per-trial recordings.
    pub recordings: PathBuf,
    /// Record each trial to MCAP.
    pub record: bool,
    /// Topics left out of trial recordings (raw tactile frames are most of the bytes; the
    /// features the policy saw are kept).
    pub record_exclude: Vec<Topic>,
    /// Wall time without any world state after which a trial is aborted, seconds.
    pub stall_s: f64,
    /// Trial time without a `HandCommand` after which a running trial is aborted, seconds, if
    /// no command has arrived for as long in wall time either (`trial::CommandWatch`): the
    /// policy is gone or cut off (a dropped link) before its liveliness token expires. The
    /// hand holds still meanwhile (its driver's command timeout).
    pub command_gap_s: f64,
    /// Wall time to wait for a policy before a trial, seconds.
    pub policy_wait_s: f64,
    /// Wall time to wait before a trial for the device drivers on the bus (hand, tactile) to
    /// report their devices running, seconds; past it the trial is aborted with what the
    /// driver reports. A rig without drivers waits for nothing.
    pub device_wait_s: f64,
    /// Wall time a start query may take, seconds.
    pub query_timeout_s: f64,
    /// Who judges the trials: "world" (the simulator's ground truth) or "operator" (a person
    /// places the bottle and says whether the cap opened, with `blindswitch judge`).
    pub judge: JudgeMode,
}

/// Who judges the trials.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum JudgeMode {
    /// The world resets the bottle and `WorldState` says when the lid opened.
    #[default]
    World,
    /// The operator places the bottle and judges the lid (`blindswitch judge`).
    Operator,
}

impl Default for SupervisorSettings {
    fn default() -> Self {
        Self {
            db: PathBuf::from("results/results.sqlite"),
            recordings: PathBuf::from("recordings/trials"),
            record: true,
            record_exclude: vec![Topic::TactileRaw],
            stall_s: 20.0,
            command_gap_s: 1.0,
            policy_wait_s: 120.0,
            device_wait_s: 30.0,
            query_timeout_s: 10.0,
            judge: JudgeMode::World,
        }
    }
}

impl SupervisorSettings {
    /// The setting `eval` gives the supervisor it starts: where the results go.
    pub fn override_db(path: &std::path::Path) -> Setting {
        Setting::path(SERVICE, "db", path)
    }

    /// The setting `soak` gives: where the trials' recordings go.
    pub fn override_recordings(path: &std::path::Path) -> Setting {
        Setting::path(SERVICE, "recordings", path)
    }

    /// The setting `soak --no-record` gives: whether trials are recorded.
    pub fn override_record(record: bool) -> Setting {
        Setting::new(SERVICE, "record", record)
    }
}

/// The version written with every trial.
pub fn software() -> String {
    concat!("blindswitch ", env!("CARGO_PKG_VERSION")).to_owned()
}

/// The per-trial recordings' subscription, on the supervisor's own session for its whole life
/// (a session and a subscription per trial cost every peer a new link and the trial a wait for
/// the subscription to arrive), and without the excluded topics: those are not sent to it.
async fn trial_capture(
    node: &Node,
    profile: &RigProfile,
    settings: &SupervisorSettings,
) -> anyhow::Result<blindswitch_capture::Capture> {
    let mut recorder: blindswitch_capture::RecorderSettings =
        profile.section(blindswitch_capture::SECTION).unwrap_or_default();
    recorder.exclude = settings.record_exclude.clone();
    Ok(blindswitch_capture::Capture::start(node, profile, &recorder).await?)
}

/// Runs the supervisor until `cancel` fires.
pub async fn run(node: Node, profile: &RigProfile, cancel: CancellationToken) -> anyhow::Result<()> {
    let settings: SupervisorSettings = profile.section(SERVICE)?;
    let store = Store::open(&settings.db)?;
    // Node::start has made sure this is the rig's only supervisor: a trial still marked
    // running was cut short by the last one's death.
    let now = humantime::format_rfc3339_seconds(blindswitch_bus::clock::wall_time()).to_string();
    for r in store.recover_interrupted(node.rig().as_str(), &now)? {
        tracing::warn!(trial = %r.trial_id, object = %r.object, "stored as aborted: the last supervisor stopped during this trial");
    }
    let results_task = tokio::spawn(results::serve_results(
        node.session().clone(),
        node.rig().query_tree(Query::SupervisorResults),
        settings.db.clone(),
        cancel.clone(),
    ));
    let runs = Server::declare(&node, SUPERVISOR_RUN).await?;
    let judge = Server::declare(&node, SUPERVISOR_JUDGE).await?;
    let alive =
        std::sync::Arc::new(blindswitch_bus::presence::AliveWatch::start(node.session(), node.rig()).await?);
    let mut sup = Supervisor {
        policy: Liveliness::of(alive.clone(), services::POLICY)?,
        encoder: Liveliness::of(alive.clone(), services::ENCODER)?,
        world: Liveliness::of(alive.clone(), services::WORLD)?,
        devices: Devices::watch(&node, alive).await?,
        seen: Default::default(),
        events: node.publisher::<TrialEvent>(Topic::TrialEvents).await?,
        worlds: node.subscribe_queue::<WorldState>(Topic::WorldState, 4096).await?,
        hands: node.subscribe_queue::<HandState>(Topic::HandState, 4096).await?,
        commands: node.subscribe_latest::<HandCommand>(Topic::HandCommand).await?,
        capture: match settings.record {
            true => Some(trial_capture(&node, profile, &settings).await?),
            false => None,
        },
        judge,
        store,
        settings,
        profile: profile.clone(),
        node,
        cancel: cancel.clone(),
    };
    tracing::info!(db = %sup.settings.db.display(), "supervisor is ready");
    loop {
        tokio::select! {
            call = runs.next() => {
                let call = call?;
                let req = &call.body;
                let protocol = match Protocol::parse(&req.protocol_toml, &req.protocol_origin) {
                    Ok(p) => p,
                    Err(e) => { call.fail(&e).await; continue; }
                };
                if sup.settings.judge == JudgeMode::World {
                    let checked = sup.world_objects().await.map_err(|e| format!("no world to run {} on: {e:#}", req.protocol_origin))
                        .and_then(|known| protocol.check_objects(&known.objects, &req.protocol_origin).map_err(|e| e.to_string()));
                    if let Err(e) = checked { call.fail(&e).await; continue; }
                }
                let ack = match sup.identify_policy().await {
                    Ok(a) => a,
                    Err(e) => { call.fail(&format!("no policy to evaluate: {e:#}")).await; continue; }
                };
                let run_id = format!("{}-{}", ack.model_name, humantime::format_rfc3339_seconds(blindswitch_bus::clock::wall_time()).to_string().replace(':', ""));
                let mut todo = Vec::new();
                for t in protocol.plan() {
                    if !sup.store.has_outcome(&protocol.name, &ack.model_id, &t.key())? {
                        todo.push(t);
                    }
                }
                let ids: Vec<String> = todo.iter().map(|t| trial_id(&run_id, t)).collect();
                call.reply(&RunReply { run_id: run_id.clone(), model_id: ack.model_id.clone(), planned: protocol.plan().len(), to_run: ids }).await;
                tracing::info!(run = %run_id, model = %ack.model_id, trials = todo.len(), "run starts");
                let mut stopped: Option<String> = None;
                for t in todo {
                    let id = trial_id(&run_id, &t);
                    if cancel.is_cancelled() {
                        stopped.get_or_insert_with(|| "the supervisor was stopped".to_owned());
                    }
                    if stopped.is_none() {
                        let span = tracing::info_span!("trial", trial = %id);
                        match sup.trial(&protocol, &t, &id).instrument(span).await {
                            Ok(()) => continue,
                            Err(e) => {
                                tracing::error!(run = %run_id, "run stopped: {e:#}");
                                stopped = Some(format!("{e:#}"));
                            }
                        }
                    }
                    // A run that cannot go on ends with its remaining trials stored as aborted
                    // (resuming runs them); the supervisor stays up for the next run.
                    let reason = stopped.clone().unwrap_or_default();
                    let verdict = Verdict { outcome: Outcome::Aborted, opened_s: None, rest_s: None, duration_s: 0.0, reason };
                    if let Err(e) = sup.conclude(&protocol, &t, &id, &ack, 0, &verdict, None).await {
                        tracing::error!(trial = %id, "could not store the aborted trial: {e:#}");
                    }
                }
            }
            call = sup.judge.next() => {
                call?.fail(&"no trial is running: start one with `blindswitch eval`").await;
            }
            _ = cancel.cancelled() => break,
        }
    }
    results_task.abort();
    sup.node.close().await;
    Ok(())
}
