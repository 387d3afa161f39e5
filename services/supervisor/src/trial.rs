//! One trial, start to end: reset the world, start its recording, start the encoder and the
//! policy at the trial's first stamp, follow `WorldState` and `HandState` with the
//! [`Judge`] until it decides, stop the policy, store the record and announce it. What cannot
//! run to an outcome is stored as aborted with its reason.

use std::time::Duration;

use blindswitch_bus::control;
use blindswitch_bus::{ClockMode, Node, RigProfile};
use blindswitch_schemas::control::{
    Endpoint, JudgeReply, JudgeRequest, ObjectList, ResetRequest, TrialAck, TrialRecord, TrialStart,
    ENCODER_START, POLICY_START, POLICY_STOP, WORLD_OBJECTS, WORLD_RESET,
};
use blindswitch_schemas::timing::{FRAME_NS, TICK_NS};
use blindswitch_schemas::{HandCommand, HandState, TrialEvent, TrialEventKind, TrialOutcome, WorldState};
use tokio_util::sync::CancellationToken;

use crate::classify::{Judge, Outcome, Verdict};
use crate::devices::Devices;
use crate::liveliness::Liveliness;
use crate::protocol::{PlannedTrial, Protocol};
use crate::{software, JudgeMode, SupervisorSettings};
use blindswitch_results::store::Store;

pub(crate) fn trial_id(run_id: &str, t: &PlannedTrial) -> String {
    format!("{run_id}-{:03}", t.index)
}

pub(crate) struct Supervisor {
    pub(crate) node: Node,
    pub(crate) profile: RigProfile,
    pub(crate) settings: SupervisorSettings,
    pub(crate) store: Store,
    pub(crate) events: blindswitch_bus::Publisher<TrialEvent>,
    pub(crate) worlds: blindswitch_bus::Subscriber<WorldState>,
    pub(crate) hands: blindswitch_bus::Subscriber<HandState>,
    /// The newest command to the hand (for [`CommandWatch`]).
    pub(crate) commands: blindswitch_bus::Subscriber<HandCommand>,
    /// Writes each trial's recording (None with `record = false`).
    pub(crate) capture: Option<blindswitch_capture::Capture>,
    /// The policy's liveliness token.
    pub(crate) policy: Liveliness,
    /// The encoder's: a trial without it gets no features, and the policy no input.
    pub(crate) encoder: Liveliness,
    /// The world's (judged by the world only: an operator's rig has none).
    pub(crate) world: Liveliness,
    /// The device drivers' status.
    pub(crate) devices: Devices,
    /// The samples the judge has seen in this trial.
    pub(crate) seen: Seen,
    /// The operator's word (`supervisor/judge`).
    pub(crate) judge: control::Server<JudgeRequest, JudgeReply>,
    pub(crate) cancel: CancellationToken,
}

/// How long a trial's service may be off the bus before it is taken for dead (checked every
/// 500 ms, so it is named within about a second and a half).
const GONE_GRACE: Duration = Duration::from_secs(1);

/// What a trial could not do, as stored.
pub(crate) struct Abort(pub(crate) String);

/// The samples of a trial the judge saw, and those of the 10 ms grid it did not (a gap in a
/// stream's stamps: lost on the way, or dropped by the full queue), per stream.
#[derive(Debug, Clone, Default)]
pub(crate) struct Seen {
    pub(crate) samples: u64,
    pub(crate) lost: u64,
    newest: [Option<u64>; 2],
    /// The newest world states' (stamp, digest, deadline misses), oldest first.
    ticks: std::collections::VecDeque<(u64, u64, u32)>,
    /// The world's digest and deadline misses at the trial's end, once known.
    pub(crate) end: Option<(u64, u32)>,
}

impl Seen {
    pub(crate) const WORLD: usize = 0;
    pub(crate) const HAND: usize = 1;

    pub(crate) fn sample(&mut self, stream: usize, stamp_ns: u64) {
        self.samples += 1;
        if let Some(newest) = self.newest[stream] {
            self.lost += (stamp_ns.saturating_sub(newest) / FRAME_NS).saturating_sub(1);
        }
        self.newest[stream] = Some(self.newest[stream].map_or(stamp_ns, |n| n.max(stamp_ns)));
    }

    /// The world's digest and deadline misses at a world state's stamp.
    pub(crate) fn world(&mut self, w: &WorldState) {
        if self.ticks.len() == 64 {
            self.ticks.pop_front();
        }
        self.ticks.push_back((w.stamp_ns, w.digest, w.deadline_misses));
    }

    /// Whether the world's state at `end_ns` (or a later one) has been seen.
    fn world_reached(&self, end_ns: u64) -> bool {
        self.ticks.back().is_some_and(|(t, _, _)| *t >= end_ns)
    }

    /// Takes the digest of the newest world state at or before `end_ns` as the trial's.
    fn end_at(&mut self, end_ns: u64) {
        self.end = self.ticks.iter().rev().find(|(t, _, _)| *t <= end_ns).map(|(_, d, m)| (*d, *m));
    }

    /// In lockstep a trial is the same on every run only if the world never stepped past a
    /// tick without its command: one that did is aborted, never stored as an outcome.
    pub(crate) fn check_repeatable(&self, lockstep: bool) -> Result<(), Abort> {
        match (lockstep, self.end) {
            (true, Some((_, misses))) if misses > 0 => Err(Abort(format!(
                "the world stepped past {misses} tick(s) of this trial without their command (a deadline fallback): \
                 a lockstep trial that did not repeat itself (a loaded machine, or a policy that did not answer)"
            ))),
            _ => Ok(()),
        }
    }

    /// In lockstep nothing may be lost: the verdict could rest on the sample the judge missed.
    pub(crate) fn check(&self, lockstep: bool) -> Result<(), Abort> {
        match lockstep && self.lost > 0 {
            true => Err(Abort(format!(
                "{} samples of the trial's world and hand state never reached the supervisor \
                 (it saw {}): a verdict without them could be wrong",
                self.lost, self.samples
            ))),
            false => Ok(()),
        }
    }
}

/// When a trial's policy last commanded the hand, on the trial's clock: a trial whose policy
/// has gone silent for `gap` is aborted. Liveliness alone notices a dead process, not one cut
/// off by its link, whose token lives on until Zenoh's lease (10 s) expires.
#[derive(Debug, Clone, Copy)]
pub(crate) struct CommandWatch {
    start_ns: u64,
    newest_ns: Option<u64>,
    newest_arrival: Option<std::time::Instant>,
    gap_ns: u64,
}

impl CommandWatch {
    pub(crate) fn new(start_ns: u64, gap_s: f64) -> Self {
        Self { start_ns, newest_ns: None, newest_arrival: None, gap_ns: (gap_s.max(0.0) * 1e9) as u64 }
    }

    /// A command stamped `stamp_ns` was seen (older ones belong to another trial).
    pub(crate) fn command(&mut self, stamp_ns: u64) {
        if stamp_ns >= self.start_ns {
            self.newest_ns = Some(self.newest_ns.map_or(stamp_ns, |n| n.max(stamp_ns)));
        }
    }

    /// Whether the trial, now at `now_ns`, has had a command recently enough.
    pub(crate) fn check(&self, now_ns: u64) -> Result<(), Abort> {
        let since = self.newest_ns.unwrap_or(self.start_ns);
        if now_ns.saturating_sub(since) <= self.gap_ns {
            return Ok(());
        }
        let at = |ns: u64| ns.saturating_sub(self.start_ns) as f64 * 1e-9;
        Err(Abort(match self.newest_ns {
            Some(last) => format!(
                "no command from the policy for {:.1} s (the last at {:.1} s, now {:.1} s of trial time): the policy or its link is gone",
                self.gap_ns as f64 * 1e-9,
                at(last),
                at(now_ns)
            ),
            None => format!(
                "no command from the policy in the first {:.1} s of the trial",
                self.gap_ns as f64 * 1e-9
            ),
        }))
    }
}

impl CommandWatch {
    /// The check on a world state at trial time `now_ns`, wall time `wall_now`. A gap in trial
    /// time alone is not proof: in lockstep the world runs 1 s of trial time in tens of
    /// milliseconds, so on a loaded machine this supervisor's command queue can run that far
    /// behind its world queue while the policy answers every tick (seen: one trial in 271,
    /// with two trainings beside the evaluation). A policy that is gone also stops the
    /// commands' arrival here: in lockstep the world waits out a deadline per tick before it
    /// steps on, on the wall clock trial time is wall time. So the trial is aborted where the
    /// gap holds in trial time and, since the newest command arrived, in wall time too (the
    /// same trial time as before in lockstep: ten missed ticks take ten deadlines). Before the
    /// first command there is no arrival to go by, and the world runs free.
    pub(crate) fn check_world(&self, now_ns: u64, wall_now: std::time::Instant) -> Result<(), Abort> {
        let still_arriving = self
            .newest_arrival
            .is_some_and(|at| wall_now.saturating_duration_since(at).as_nanos() <= u128::from(self.gap_ns));
        if still_arriving {
            return Ok(());
        }
        self.check(now_ns)
    }

    /// A command stamped `stamp_ns` arrived at wall time `wall_at`.
    pub(crate) fn arrived(&mut self, stamp_ns: u64, wall_at: std::time::Instant) {
        self.command(stamp_ns);
        if stamp_ns >= self.start_ns {
            self.newest_arrival = Some(wall_at);
        }
    }
}

impl CommandWatch {
    /// A silent world in lockstep is waiting for a tick's command: say so, with the tick, when
    /// the newest command is older than the newest state (the policy is on the bus, or the
    /// trial would have ended with "the policy died", but does not answer).
    pub(crate) fn why_world_waits(&self, abort: Abort, newest_world_ns: u64) -> Abort {
        let tick = newest_world_ns / TICK_NS * TICK_NS;
        if tick < self.start_ns || self.newest_ns.is_some_and(|c| c >= tick) {
            return abort;
        }
        Abort(format!(
            "{}: it waits for the policy's command of the tick at {:.1} s of trial time, which the policy has not sent",
            abort.0,
            tick.saturating_sub(self.start_ns) as f64 * 1e-9
        ))
    }
}

impl Supervisor {
    fn timeout(&self) -> Duration {
        Duration::from_secs_f64(self.settings.query_timeout_s.max(0.1))
    }

    fn policy_alive(&self) -> bool {
        self.policy.alive()
    }

    /// Starts the encoder (a new baseline) and the policy (a new recurrent state) at the
    /// trial's first stamp, and announces the start.
    /// `lockstep`: the world waits for every command, so the policy need not watch for a gap
    /// (`TrialStart::command_gap_ns`).
    pub(crate) async fn start_learners(
        &self,
        start_ns: u64,
        id: &str,
        lockstep: bool,
    ) -> Result<(), (u64, Abort)> {
        let fail = |what: &str, e: blindswitch_bus::BusError| {
            (start_ns, Abort(format!("{what} did not start the trial: {e}")))
        };
        let start = TrialStart {
            start_ns,
            trial_id: id.to_owned(),
            command_gap_ns: if lockstep { 0 } else { (self.settings.command_gap_s * 1e9) as u64 },
        };
        self.ask(ENCODER_START, &start).await.map_err(|e| fail("the encoder", e))?;
        self.ask(POLICY_START, &start).await.map_err(|e| fail("the policy", e))?;
        let _ = self.event(start_ns, id, TrialEventKind::Started, TrialOutcome::None, String::new()).await;
        Ok(())
    }

    /// Whether a running trial can go on: its policy is alive and `source` (whoever sends the
    /// state it is judged on) spoke within `stall_s`.
    pub(crate) fn still_running(
        &self,
        judge: &Judge,
        last_state: std::time::Instant,
        source: &str,
    ) -> Result<(), Abort> {
        // A dead service is named at once: in lockstep its absence would otherwise show only
        // as a world that stops (the policy waits for features, the world for the policy).
        let world = self.settings.judge == JudgeMode::World;
        let dead =
            [("policy", &self.policy, true), ("encoder", &self.encoder, true), ("world", &self.world, world)]
                .into_iter()
                .find(|(_, watch, watched)| *watched && watch.gone_for(GONE_GRACE));
        if let Some((name, _, _)) = dead {
            return Err(Abort(format!("the {name} died at {:.1} s of trial time", judge.now())));
        }
        if last_state.elapsed().as_secs_f64() > self.settings.stall_s {
            return Err(Abort(format!("{source} sent no state for {} s", self.settings.stall_s)));
        }
        Ok(())
    }

    /// A control query of this rig, given up when the supervisor is stopped.
    async fn ask<Req: serde::Serialize, Rep: serde::de::DeserializeOwned>(
        &self,
        endpoint: Endpoint<Req, Rep>,
        request: &Req,
    ) -> Result<Rep, blindswitch_bus::BusError> {
        control::ask_cancellable(
            self.node.session(),
            self.node.rig(),
            endpoint,
            request,
            self.timeout(),
            &self.cancel,
        )
        .await
    }

    /// The bottles the world on the bus can be reset to.
    pub(crate) async fn world_objects(&self) -> anyhow::Result<ObjectList> {
        Ok(self.ask(WORLD_OBJECTS, &()).await?)
    }

    /// Which model the policy on the bus runs (`policy/stop` answers with it and leaves the
    /// policy idle).
    pub(crate) async fn identify_policy(&self) -> anyhow::Result<TrialAck> {
        Ok(self.ask(POLICY_STOP, &()).await?)
    }

    pub(crate) async fn event(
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

    pub(crate) async fn trial(
        &mut self,
        protocol: &Protocol,
        t: &PlannedTrial,
        id: &str,
    ) -> anyhow::Result<()> {
        // A policy that died in the last trial may be restarting: wait until it is on the bus
        // and answers (its liveliness token comes before its queries are served). So may an
        // encoder.
        let waited = blindswitch_bus::clock::wall_instant();
        let ack = loop {
            if self.policy_alive() && self.encoder.alive() {
                if let Ok(ack) = self.identify_policy().await {
                    break ack;
                }
            }
            if waited.elapsed().as_secs_f64() > self.settings.policy_wait_s || self.cancel.is_cancelled() {
                let missing = if self.policy_alive() { "encoder" } else { "policy" };
                anyhow::bail!(
                    "no {missing} answered for {} s: the run stops here",
                    self.settings.policy_wait_s
                );
            }
            tokio::time::sleep(Duration::from_millis(250)).await;
        };
        // Before the recording starts, so a recording holds the trial and not the wait.
        let devices = self.devices.ready(self.settings.device_wait_s, &self.cancel).await;
        let recording = self.settings.recordings.join(format!("{id}.mcap"));
        // A recording that cannot start (or fails later: a full disk) marks the trial; its
        // outcome stands.
        let mut recording_error = String::new();
        if let Some(capture) = &self.capture {
            capture.settle().await;
            if let Err(e) = capture.open(&recording) {
                recording_error = format!("{e:#}");
                tracing::warn!(error = %recording_error, "trial recording failed");
            }
        }
        let started_wall = blindswitch_bus::clock::wall_instant();
        self.seen = Seen::default();
        // What the results keep if this supervisor dies before the trial ends: the next one
        // stores it at its start.
        let interrupted = Verdict {
            outcome: Outcome::Aborted,
            opened_s: None,
            rest_s: None,
            duration_s: 0.0,
            reason: "the supervisor stopped during this trial (stored when it started again)".into(),
        };
        let recorded = self.settings.record.then_some((recording.as_path(), ""));
        self.store.begin(
            self.node.rig().as_str(),
            &t.key(),
            &self.record(protocol, t, id, &ack, &interrupted, recorded),
        )?;
        let followed = match devices {
            Err(why) => Err((0, Abort(why))),
            Ok(()) => match self.settings.judge {
                JudgeMode::World => self.follow(protocol, t, id).await,
                JudgeMode::Operator => self.follow_operator(protocol, t, id).await,
            },
        };
        let (start_ns, verdict) = match followed {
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
        let _ = control::ask(self.node.session(), self.node.rig(), POLICY_STOP, &(), Duration::from_secs(1))
            .await;
        if let (Some(capture), true) = (&self.capture, recording_error.is_empty()) {
            if let Err(e) = capture.close().await {
                recording_error = format!("{e:#}");
                tracing::warn!(error = %recording_error, "trial recording failed");
            }
        }
        let recorded = self.settings.record.then_some((recording.as_path(), recording_error.as_str()));
        self.conclude(protocol, t, id, &ack, start_ns, &verdict, recorded).await?;
        tracing::info!(
            object = %t.object, position_m = t.position_m, outcome = verdict.outcome.name(),
            opened_s = ?verdict.opened_s, wall_s = started_wall.elapsed().as_secs_f64(), "trial stored"
        );
        Ok(())
    }

    /// Stores a trial's outcome and announces it (a `finished` or `aborted` event carrying
    /// the record as JSON).
    #[allow(
        clippy::too_many_arguments,
        reason = "a trial's coordinates and its verdict, each named at the call"
    )]
    pub(crate) async fn conclude(
        &self,
        protocol: &Protocol,
        t: &PlannedTrial,
        id: &str,
        ack: &TrialAck,
        start_ns: u64,
        verdict: &Verdict,
        recording: Option<(&std::path::Path, &str)>,
    ) -> anyhow::Result<()> {
        let mut record = self.record(protocol, t, id, ack, verdict, recording);
        // Announced even when it cannot be stored (a full disk), so that whoever runs the
        // evaluation hears of every trial and of why it is not in the results; the error
        // then stops the run.
        let stored = self.store.insert(&t.key(), &record);
        if let Err(e) = &stored {
            record.reason = format!("{}; not stored: {e}", record.reason);
        }
        let kind = match verdict.outcome {
            Outcome::Aborted => TrialEventKind::Aborted,
            _ => TrialEventKind::Finished,
        };
        let outcome = verdict.outcome.as_event();
        let end_ns = start_ns + (verdict.duration_s * 1e9).round() as u64;
        self.event(end_ns, id, kind, outcome, serde_json::to_string(&record)?).await?;
        Ok(stored?)
    }

    /// A trial's record with `verdict`, finished now.
    fn record(
        &self,
        protocol: &Protocol,
        t: &PlannedTrial,
        id: &str,
        ack: &TrialAck,
        verdict: &Verdict,
        recording: Option<(&std::path::Path, &str)>,
    ) -> TrialRecord {
        TrialRecord {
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
            outcome: verdict.outcome,
            opened_s: verdict.opened_s,
            rest_s: verdict.rest_s,
            duration_s: verdict.duration_s,
            reason: verdict.reason.clone(),
            recording: recording.map(|(p, _)| p.display().to_string()).unwrap_or_default(),
            software: software(),
            finished_at: humantime::format_rfc3339_seconds(blindswitch_bus::clock::wall_time()).to_string(),
            samples: self.seen.samples,
            samples_lost: self.seen.lost,
            recording_error: recording.map(|(_, e)| e.to_owned()).unwrap_or_default(),
            digest: self.seen.end.map(|(d, _)| format!("{d:016x}")).unwrap_or_default(),
            deadline_misses: self.seen.end.map_or(0, |(_, m)| m),
        }
    }

    /// Runs one trial to a verdict, or to an abort with the reason. Returns the start stamp.
    async fn follow(
        &mut self,
        protocol: &Protocol,
        t: &PlannedTrial,
        id: &str,
    ) -> Result<(u64, Verdict), (u64, Abort)> {
        let request = ResetRequest { object: t.object.clone(), slide_offset_m: t.position_m, seed: t.seed };
        let reset = self
            .ask(WORLD_RESET, &request)
            .await
            .map_err(|e| (0, Abort(format!("world reset failed: {e}"))))?;
        let start_ns = reset.start_ns;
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
        while self.commands.try_recv().is_some() {}
        self.start_learners(start_ns, id, reset.lockstep).await?;

        let mut judge = Judge::new(protocol.limits.trial_s, protocol.classify);
        let mut commands = CommandWatch::new(start_ns, self.settings.command_gap_s);
        let trial_s = |stamp: u64| (stamp.saturating_sub(start_ns)) as f64 * 1e-9;
        let mut last_state = blindswitch_bus::clock::wall_instant();
        let mut opened_said = false;
        let mut newest_world_ns = start_ns;
        let mut liveness = tokio::time::interval(Duration::from_millis(500));
        loop {
            tokio::select! {
                w = self.worlds.recv() => {
                    let Ok(w) = w else { return Err((start_ns, Abort("the bus closed".into()))) };
                    if w.stamp_ns < start_ns { continue; }
                    last_state = blindswitch_bus::clock::wall_instant();
                    newest_world_ns = newest_world_ns.max(w.stamp_ns);
                    self.seen.sample(Seen::WORLD, w.stamp_ns);
                    self.seen.world(&w);
                    // Commands already queued count before the gap is judged.
                    while let Some(c) = self.commands.try_recv() {
                        commands.arrived(c.stamp_ns, blindswitch_bus::clock::wall_instant());
                    }
                    commands
                        .check_world(w.stamp_ns, blindswitch_bus::clock::wall_instant())
                        .map_err(|a| (start_ns, a))?;
                    judge.world(trial_s(w.stamp_ns), w.opened);
                    if w.opened && !opened_said {
                        opened_said = true;
                        let _ = self.event(w.stamp_ns, id, TrialEventKind::Opened, TrialOutcome::None, String::new()).await;
                    }
                }
                h = self.hands.recv() => {
                    let Ok(h) = h else { return Err((start_ns, Abort("the bus closed".into()))) };
                    if h.stamp_ns < start_ns { continue; }
                    self.seen.sample(Seen::HAND, h.stamp_ns);
                    let speed = h.velocity_rad_s.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                    judge.hand(trial_s(h.stamp_ns), speed);
                }
                c = self.commands.recv() => {
                    let Ok(c) = c else { return Err((start_ns, Abort("the bus closed".into()))) };
                    commands.arrived(c.stamp_ns, blindswitch_bus::clock::wall_instant());
                }
                _ = liveness.tick() => self
                    .still_running(&judge, last_state, "world")
                    .map_err(|a| (start_ns, commands.why_world_waits(a, newest_world_ns)))?,
                _ = self.cancel.cancelled() => return Err((start_ns, Abort("the supervisor was stopped".into()))),
            }
            if let Some(v) = judge.verdict() {
                let lockstep = self.profile.clock != ClockMode::Wall;
                self.seen.check(lockstep).map_err(|a| (start_ns, a))?;
                self.settle_world(start_ns + (v.duration_s * 1e9).round() as u64).await;
                self.seen.check_repeatable(lockstep).map_err(|a| (start_ns, a))?;
                return Ok((start_ns, v));
            }
        }
    }

    /// Reads world states until the one at the verdict's stamp is in (it may still be on its
    /// way when a hand state decided), then takes its digest as the trial's: the digest at a
    /// fixed stamp, whatever order the streams arrived in.
    async fn settle_world(&mut self, end_ns: u64) {
        let give_up =
            tokio::time::Instant::from_std(blindswitch_bus::clock::wall_instant()) + Duration::from_secs(2);
        while !self.seen.world_reached(end_ns) {
            tokio::select! {
                w = self.worlds.recv() => match w {
                    Ok(w) => self.seen.world(&w),
                    Err(_) => break,
                },
                () = tokio::time::sleep_until(give_up) => break,
            }
        }
        self.seen.end_at(end_ns);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    #[test]
    fn a_gap_in_a_stream_of_samples_counts_what_the_judge_missed_and_aborts_a_lockstep_trial() {
        let mut seen = Seen::default();
        for k in [0u64, 1, 2, 5, 6] {
            seen.sample(Seen::WORLD, k * FRAME_NS);
        }
        // The hand stream is its own: interleaving with the world's is not a gap.
        for k in [0u64, 1, 2, 3] {
            seen.sample(Seen::HAND, k * FRAME_NS);
        }
        assert_eq!((seen.samples, seen.lost), (9, 2), "frames 3 and 4 of the world never came");
        assert!(seen.check(false).is_ok(), "on a wall-clock rig the count is stored, not judged");
        let why = seen.check(true).err().map(|a| a.0).unwrap_or_default();
        assert!(why.starts_with("2 samples of the trial's world and hand state never reached"), "{why}");
    }

    #[test]
    fn the_digest_at_the_verdicts_stamp_is_the_trials_and_a_deadline_fallback_aborts_in_lockstep() {
        let mut seen = Seen::default();
        for (k, misses) in [(0u64, 0u32), (1, 0), (2, 1), (3, 1)] {
            seen.world(&WorldState {
                stamp_ns: k * FRAME_NS,
                digest: 100 + k,
                deadline_misses: misses,
                ..Default::default()
            });
        }
        assert!(seen.world_reached(2 * FRAME_NS) && !seen.world_reached(4 * FRAME_NS));
        seen.end_at(FRAME_NS);
        assert_eq!(seen.end, Some((101, 0)));
        assert!(seen.check_repeatable(true).is_ok());
        seen.end_at(2 * FRAME_NS + 5);
        assert_eq!(seen.end, Some((102, 1)), "the newest state at or before the stamp");
        let Err(Abort(why)) = seen.check_repeatable(true) else {
            panic!("a fallback in lockstep must abort")
        };
        assert!(why.contains("1 tick(s)") && why.contains("deadline"), "{why}");
        assert!(seen.check_repeatable(false).is_ok(), "in wall time a late command is no fallback");
    }

    #[test]
    fn a_silent_world_waiting_for_a_tick_the_policy_did_not_command_says_which() {
        let mut watch = CommandWatch::new(10 * S, 1.0);
        watch.command(10 * S + S / 10 * 3);
        let why = |w: &CommandWatch, world_ns| {
            w.why_world_waits(Abort("world sent no state for 20 s".into()), world_ns).0
        };
        let waiting = why(&watch, 10 * S + S / 10 * 4);
        assert!(
            waiting.starts_with(
                "world sent no state for 20 s: it waits for the policy's command of the tick at 0.4 s"
            ),
            "{waiting}"
        );
        watch.command(10 * S + S / 10 * 4);
        assert_eq!(
            why(&watch, 10 * S + S / 10 * 4 + S / 100),
            "world sent no state for 20 s",
            "the tick was commanded: world itself is stuck"
        );
    }

    #[test]
    fn a_policy_that_goes_silent_aborts_the_trial_with_when() {
        let mut watch = CommandWatch::new(10 * S, 1.0);
        assert!(watch.check(10 * S + S).is_ok(), "the first second is the policy's");
        let Err(Abort(first)) = watch.check(10 * S + S + 1) else { panic!("no command at all must abort") };
        assert!(first.contains("first 1.0 s"), "{first}");
        watch.command(9 * S); // the previous trial's
        watch.command(12 * S);
        assert!(watch.check(13 * S).is_ok());
        let Err(Abort(reason)) = watch.check(13 * S + S / 2) else { panic!("1.5 s of silence must abort") };
        assert!(reason.contains("the last at 2.0 s") && reason.contains("now 3.5 s"), "{reason}");
    }

    #[test]
    fn a_command_gap_in_trial_time_aborts_only_once_the_commands_stopped_arriving() {
        let t0 = blindswitch_bus::clock::wall_instant();
        let ms = |n: u64| t0 + std::time::Duration::from_millis(n);
        let mut watch = CommandWatch::new(10 * S, 1.0);
        // No command yet: the world runs free, and a policy that never answers is aborted.
        assert!(watch.check_world(11 * S + 1, ms(0)).is_err());
        watch.arrived(12 * S, ms(0));
        // 2 s of trial time past the newest command seen, 50 ms of wall time after it arrived:
        // a lockstep world ran ahead of this supervisor's command queue, the policy is there.
        assert!(watch.check_world(14 * S, ms(50)).is_ok());
        // No command has arrived for longer than the gap: the policy is gone.
        assert!(watch.check_world(14 * S, ms(1001)).is_err());
        // Within the gap in trial time it never aborts, however long the wall clock ran.
        assert!(watch.check_world(12 * S + S / 2, ms(5000)).is_ok());
    }
}
