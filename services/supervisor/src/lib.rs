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
pub mod protocol;
pub mod store;
pub mod table;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use blindswitch_bus::control::{self, ControlServer};
use blindswitch_bus::{Node, RigProfile};
use blindswitch_schemas::control::{
    ResetReply, ResetRequest, RunReply, RunRequest, TrialAck, TrialRecord, TrialStart,
};
use blindswitch_schemas::keys::{Query, ServiceName, Topic};
use blindswitch_schemas::{HandState, TrialEvent, TrialEventKind, TrialOutcome, WorldState};
use serde::Deserialize;
use tokio_util::sync::CancellationToken;
use tracing::Instrument;

use crate::classify::{Judge, Outcome, Verdict};
use crate::protocol::{PlannedTrial, Protocol};
use crate::store::{Filter, Store};

/// The service's name on the bus.
pub const SERVICE: &str = "supervisor";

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
    pub record_exclude: Vec<String>,
    /// Wall time without any world state after which a trial is aborted, seconds.
    pub stall_s: f64,
    /// Wall time to wait for a policy before a trial, seconds.
    pub policy_wait_s: f64,
    /// Wall time a start query may take, seconds.
    pub query_timeout_s: f64,
}

impl Default for SupervisorSettings {
    fn default() -> Self {
        Self {
            db: PathBuf::from("results/results.sqlite"),
            recordings: PathBuf::from("recordings/trials"),
            record: true,
            record_exclude: vec!["tactile/raw".into()],
            stall_s: 20.0,
            policy_wait_s: 120.0,
            query_timeout_s: 10.0,
        }
    }
}

/// The version written with every trial.
pub fn software() -> String {
    concat!("blindswitch ", env!("CARGO_PKG_VERSION")).to_owned()
}

/// Runs the supervisor until `cancel` fires.
pub async fn run(node: Node, profile: &RigProfile, cancel: CancellationToken) -> anyhow::Result<()> {
    let settings: SupervisorSettings = profile.section(SERVICE)?;
    let store = Store::open(&settings.db)?;
    let results_task = tokio::spawn(serve_results(
        node.session().clone(),
        node.rig().query_key(Query::SupervisorResults),
        settings.db.clone(),
        cancel.clone(),
    ));
    let runs = ControlServer::declare(&node, Query::SupervisorRun).await?;
    let policy_alive = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let policy_key =
        node.rig().alive_key(&ServiceName::new("policy").unwrap_or_else(|_| unreachable!("a valid name")));
    let flag = policy_alive.clone();
    let policy_watch = node
        .session()
        .liveliness()
        .declare_subscriber(policy_key.clone())
        .history(true)
        .callback(move |sample| {
            let alive = sample.kind() == zenoh::sample::SampleKind::Put;
            flag.store(alive, std::sync::atomic::Ordering::Release);
        })
        .await
        .map_err(|e| anyhow::anyhow!("watch {policy_key}: {e}"))?;
    let mut sup = Supervisor {
        policy_alive,
        _policy_watch: policy_watch,
        events: node.publisher::<TrialEvent>(Topic::TrialEvents).await?,
        worlds: node.subscribe_queue::<WorldState>(Topic::WorldState, 4096).await?,
        hands: node.subscribe_queue::<HandState>(Topic::HandState, 4096).await?,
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
                let req = match call.parse::<RunRequest>() {
                    Ok(r) => r,
                    Err(e) => { call.fail(e).await; continue; }
                };
                let protocol = match Protocol::parse(&req.protocol_toml, &req.protocol_origin) {
                    Ok(p) => p,
                    Err(e) => { call.fail(e.to_string()).await; continue; }
                };
                let ack = match sup.identify_policy().await {
                    Ok(a) => a,
                    Err(e) => { call.fail(format!("no policy to evaluate: {e:#}")).await; continue; }
                };
                let run_id = format!("{}-{}", ack.model_name, humantime::format_rfc3339_seconds(std::time::SystemTime::now()).to_string().replace(':', ""));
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
            _ = cancel.cancelled() => break,
        }
    }
    results_task.abort();
    sup.node.close().await;
    Ok(())
}

fn trial_id(run_id: &str, t: &PlannedTrial) -> String {
    format!("{run_id}-{:03}", t.index)
}

struct Supervisor {
    node: Node,
    profile: RigProfile,
    settings: SupervisorSettings,
    store: Store,
    events: blindswitch_bus::Publisher<TrialEvent>,
    worlds: blindswitch_bus::Subscriber<WorldState>,
    hands: blindswitch_bus::Subscriber<HandState>,
    /// Follows the policy's liveliness token (set and cleared by Zenoh's liveliness events,
    /// so a busy machine cannot make a live policy look dead).
    policy_alive: std::sync::Arc<std::sync::atomic::AtomicBool>,
    _policy_watch: zenoh::pubsub::Subscriber<()>,
    cancel: CancellationToken,
}

/// What a trial could not do, as stored.
struct Abort(String);

impl Supervisor {
    fn timeout(&self) -> Duration {
        Duration::from_secs_f64(self.settings.query_timeout_s.max(0.1))
    }

    fn policy_alive(&self) -> bool {
        self.policy_alive.load(std::sync::atomic::Ordering::Acquire)
    }

    /// Which model the policy on the bus runs (`policy/stop` answers with it and leaves the
    /// policy idle).
    async fn identify_policy(&self) -> anyhow::Result<TrialAck> {
        let key = self.node.rig().query_key(Query::PolicyStop);
        Ok(control::call(self.node.session(), &key, &(), self.timeout()).await?)
    }

    async fn event(
        &self,
        stamp_ns: u64,
        trial: &str,
        kind: TrialEventKind,
        outcome: TrialOutcome,
        detail: String,
    ) -> anyhow::Result<()> {
        let mut e = TrialEvent { trial_id: trial.to_owned(), kind, outcome, detail, ..Default::default() };
        self.events.publish(stamp_ns, &mut e).await?;
        Ok(())
    }

    async fn trial(&mut self, protocol: &Protocol, t: &PlannedTrial, id: &str) -> anyhow::Result<()> {
        // A policy that died in the last trial may be restarting: wait until it is on the bus
        // and answers (its liveliness token comes before its queries are served).
        let waited = Instant::now();
        let ack = loop {
            if self.policy_alive() {
                if let Ok(ack) = self.identify_policy().await {
                    break ack;
                }
            }
            if waited.elapsed().as_secs_f64() > self.settings.policy_wait_s || self.cancel.is_cancelled() {
                anyhow::bail!("no policy answered for {} s: the run stops here", self.settings.policy_wait_s);
            }
            tokio::time::sleep(Duration::from_millis(250)).await;
        };
        let recording = self.settings.recordings.join(format!("{id}.mcap"));
        let rec = if self.settings.record { Some(self.start_recording(&recording).await?) } else { None };
        let started_wall = Instant::now();
        let (start_ns, verdict) = match self.follow(protocol, t, id).await {
            Ok((start_ns, v)) => (start_ns, v),
            Err((start_ns, Abort(reason))) => {
                tracing::warn!(%reason, "trial aborted");
                (
                    start_ns,
                    Verdict {
                        outcome: Outcome::Aborted,
                        opened_s: None,
                        rest_s: None,
                        duration_s: 0.0,
                        reason,
                    },
                )
            }
        };
        // Whatever happened, the policy stops answering (if it is still there).
        let stop_key = self.node.rig().query_key(Query::PolicyStop);
        let _ =
            control::call::<(), TrialAck>(self.node.session(), &stop_key, &(), Duration::from_secs(1)).await;
        if let Some((cancel, task)) = rec {
            cancel.cancel();
            match task.await {
                Ok(Ok(_)) => {}
                Ok(Err(e)) => tracing::warn!(error = %e, "trial recording failed"),
                Err(e) => tracing::warn!(error = %e, "trial recording task lost"),
            }
        }
        let recorded = self.settings.record.then_some(recording.as_path());
        self.conclude(protocol, t, id, &ack, start_ns, &verdict, recorded).await?;
        tracing::info!(
            object = %t.object, position_m = t.position_m, outcome = verdict.outcome.name(),
            opened_s = ?verdict.opened_s, wall_s = started_wall.elapsed().as_secs_f64(), "trial stored"
        );
        Ok(())
    }

    /// Stores a trial's outcome and announces it (a `finished` or `aborted` event carrying
    /// the record as JSON).
    #[allow(clippy::too_many_arguments)]
    async fn conclude(
        &self,
        protocol: &Protocol,
        t: &PlannedTrial,
        id: &str,
        ack: &TrialAck,
        start_ns: u64,
        verdict: &Verdict,
        recording: Option<&std::path::Path>,
    ) -> anyhow::Result<()> {
        let record = TrialRecord {
            trial_id: id.to_owned(),
            protocol: protocol.name.clone(),
            model_id: ack.model_id.clone(),
            model_name: ack.model_name.clone(),
            variant: ack.variant.clone(),
            object: t.object.clone(),
            object_set: t.set.clone(),
            position_m: t.position_m,
            repetition: t.repetition,
            seed: t.seed,
            outcome: verdict.outcome.name().to_owned(),
            opened_s: verdict.opened_s,
            rest_s: verdict.rest_s,
            duration_s: verdict.duration_s,
            reason: verdict.reason.clone(),
            recording: recording.map(|p| p.display().to_string()).unwrap_or_default(),
            software: software(),
            finished_at: humantime::format_rfc3339_seconds(std::time::SystemTime::now()).to_string(),
        };
        self.store.insert(&t.key(), &record)?;
        let (kind, outcome) = match verdict.outcome {
            Outcome::Complete => (TrialEventKind::Finished, TrialOutcome::Complete),
            Outcome::Partial => (TrialEventKind::Finished, TrialOutcome::Partial),
            Outcome::Failure => (TrialEventKind::Finished, TrialOutcome::Failure),
            Outcome::Aborted => (TrialEventKind::Aborted, TrialOutcome::Aborted),
        };
        let end_ns = start_ns + (verdict.duration_s * 1e9).round() as u64;
        self.event(end_ns, id, kind, outcome, serde_json::to_string(&record)?).await
    }

    async fn start_recording(
        &self,
        path: &std::path::Path,
    ) -> anyhow::Result<(
        CancellationToken,
        tokio::task::JoinHandle<anyhow::Result<blindswitch_capture::RecorderReport>>,
    )> {
        let mut settings: blindswitch_capture::RecorderSettings =
            self.profile.section(blindswitch_capture::SECTION).unwrap_or_default();
        settings.exclude = self.settings.record_exclude.clone();
        let node = Node::start(&self.profile, "supervisor-recorder").await.context("trial recorder")?;
        let cancel = CancellationToken::new();
        let (c, p, out) = (cancel.clone(), self.profile.clone(), path.to_owned());
        let task =
            tokio::spawn(
                async move { blindswitch_capture::run_with(node, &p, settings, Some(out), c).await },
            );
        // The recorder's subscription needs a moment to reach the publishers; without it the
        // trial's first messages (its reset and start events) were missing from the file.
        tokio::time::sleep(Duration::from_millis(200)).await;
        Ok((cancel, task))
    }

    /// Runs one trial to a verdict, or to an abort with the reason. Returns the start stamp.
    async fn follow(
        &mut self,
        protocol: &Protocol,
        t: &PlannedTrial,
        id: &str,
    ) -> Result<(u64, Verdict), (u64, Abort)> {
        let session = self.node.session().clone();
        let rig = self.node.rig().clone();
        let timeout = self.timeout();
        let reset: ResetReply = control::call(
            &session,
            &rig.query_key(Query::WorldReset),
            &ResetRequest { object: t.object.clone(), slide_offset_m: t.position_m, seed: t.seed },
            timeout,
        )
        .await
        .map_err(|e| (0, Abort(format!("world reset failed: {e}"))))?;
        let start_ns = reset.start_ns;
        let fail = |what: &str, e: blindswitch_bus::BusError| {
            (start_ns, Abort(format!("{what} did not start the trial: {e}")))
        };
        let _ = self
            .event(
                start_ns,
                id,
                TrialEventKind::Reset,
                TrialOutcome::None,
                serde_json::to_string(&reset.request).unwrap_or_default(),
            )
            .await;
        // Messages of the previous world are of no use now.
        while self.worlds.try_recv().is_some() {}
        while self.hands.try_recv().is_some() {}
        let start = TrialStart { start_ns, trial_id: id.to_owned() };
        let _: TrialAck = control::call(&session, &rig.query_key(Query::EncoderStart), &start, timeout)
            .await
            .map_err(|e| fail("the encoder", e))?;
        let _: TrialAck = control::call(&session, &rig.query_key(Query::PolicyStart), &start, timeout)
            .await
            .map_err(|e| fail("the policy", e))?;
        let _ = self.event(start_ns, id, TrialEventKind::Started, TrialOutcome::None, String::new()).await;

        let mut judge = Judge::new(protocol.limits.trial_s, protocol.classify);
        let trial_s = |stamp: u64| (stamp.saturating_sub(start_ns)) as f64 * 1e-9;
        let mut last_state = Instant::now();
        let mut opened_said = false;
        let mut liveness = tokio::time::interval(Duration::from_millis(500));
        loop {
            tokio::select! {
                w = self.worlds.recv() => {
                    let Ok(w) = w else { return Err((start_ns, Abort("the bus closed".into()))) };
                    if w.stamp_ns < start_ns { continue; }
                    last_state = Instant::now();
                    judge.world(trial_s(w.stamp_ns), w.opened);
                    if w.opened && !opened_said {
                        opened_said = true;
                        let _ = self.event(w.stamp_ns, id, TrialEventKind::Opened, TrialOutcome::None, String::new()).await;
                    }
                }
                h = self.hands.recv() => {
                    let Ok(h) = h else { return Err((start_ns, Abort("the bus closed".into()))) };
                    if h.stamp_ns < start_ns { continue; }
                    let speed = h.velocity_rad_s.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                    judge.hand(trial_s(h.stamp_ns), speed);
                }
                _ = liveness.tick() => {
                    if !self.policy_alive() {
                        return Err((start_ns, Abort(format!("the policy died at {:.1} s of trial time", judge.now()))));
                    }
                    if last_state.elapsed().as_secs_f64() > self.settings.stall_s {
                        return Err((start_ns, Abort(format!("world-sim sent no state for {} s", self.settings.stall_s))));
                    }
                }
                _ = self.cancel.cancelled() => return Err((start_ns, Abort("the supervisor was stopped".into()))),
            }
            if let Some(v) = judge.verdict() {
                return Ok((start_ns, v));
            }
        }
    }
}

/// Answers `supervisor/results/**` from the database until `cancel`.
async fn serve_results(
    session: zenoh::Session,
    key: String,
    db: PathBuf,
    cancel: CancellationToken,
) -> anyhow::Result<()> {
    let store = Store::open(&db)?;
    let selector = format!("{key}/**");
    let queryable = session
        .declare_queryable(selector.clone())
        .await
        .map_err(|e| anyhow::anyhow!("declare {selector}: {e}"))?;
    loop {
        let query = tokio::select! {
            q = queryable.recv_async() => match q { Ok(q) => q, Err(_) => break },
            _ = cancel.cancelled() => break,
        };
        let p = query.parameters();
        let get = |k: &str| p.get(k).filter(|v| !v.is_empty()).map(str::to_owned);
        let filter =
            Filter { model: get("model"), variant: get("variant"), set: get("set"), outcome: get("outcome") };
        let reply = store
            .query(&filter)
            .map_err(|e| e.to_string())
            .and_then(|rows| serde_json::to_vec(&rows).map_err(|e| e.to_string()));
        let result = match reply {
            Ok(body) => query.reply(query.key_expr().clone(), body).await,
            Err(e) => {
                query
                    .reply_err(
                        serde_json::to_vec(&blindswitch_schemas::control::ControlError { error: e })
                            .unwrap_or_default(),
                    )
                    .await
            }
        };
        if let Err(e) = result {
            tracing::warn!(error = %e, "could not answer a results query");
        }
    }
    Ok(())
}
