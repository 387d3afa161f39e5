//! Trials an operator judges: on the real rig the supervisor cannot see the lid or place the
//! bottle. It asks the operator to place it (a `Reset` event whose detail is the prompt), waits
//! for `blindswitch judge placed`, runs the trial on the hand driver's stamps (wall time), and
//! takes `judge opened` as the moment the cap opened; the hand's rest is judged from
//! `HandState` as in simulation, `judge not-opened` ends the trial as a failure at once, and
//! the 90 s limit holds as ever. The same store, the same Table I.

use std::time::Duration;

use blindswitch_schemas::control::{JudgeReply, OperatorVerdict};
use blindswitch_schemas::timing::TICK_NS;
use blindswitch_schemas::{TrialEventKind, TrialOutcome};

use crate::classify::{Judge, Outcome, Verdict};
use crate::protocol::{PlannedTrial, Protocol};
use crate::trial::{Abort, CommandWatch, Supervisor};

/// What the operator is asked before a trial.
pub(crate) fn prompt(t: &PlannedTrial) -> String {
    format!(
        "place {} at {:+.1} mm, then confirm with `blindswitch judge placed` (or `blindswitch judge abort`)",
        t.object,
        t.position_m * 1e3
    )
}

impl Supervisor {
    /// Runs one operator-judged trial to a verdict, or to an abort with the reason.
    pub(crate) async fn follow_operator(
        &mut self,
        protocol: &Protocol,
        t: &PlannedTrial,
        id: &str,
    ) -> Result<(u64, Verdict), (u64, Abort)> {
        let asked = prompt(t);
        tracing::warn!(trial = %id, "operator: {asked}");
        let _ = self
            .event(blindswitch_bus::wall_ns(), id, TrialEventKind::Reset, TrialOutcome::None, asked)
            .await;
        loop {
            let call = tokio::select! {
                c = self.judge.next() => c,
                _ = self.cancel.cancelled() => return Err((0, Abort("the supervisor was stopped".into()))),
            };
            let Ok(call) = call else { return Err((0, Abort("the bus closed".into()))) };
            match call.body.verdict {
                OperatorVerdict::Placed => {
                    call.reply(&JudgeReply { trial_id: id.to_owned(), message: "the trial starts".into() })
                        .await;
                    break;
                }
                OperatorVerdict::Abort => {
                    call.reply(&JudgeReply {
                        trial_id: id.to_owned(),
                        message: "the trial is aborted".into(),
                    })
                    .await;
                    return Err((0, Abort("the operator aborted the trial before it started".into())));
                }
                _ => {
                    call.fail(&format!("trial {id} has not started: place the bottle, then `judge placed`"))
                        .await
                }
            }
        }
        // The trial starts on a tick of the wall clock at least 100 ms ahead, so the encoder
        // and the policy are started before its first frame.
        let start_ns = (blindswitch_bus::wall_ns() / TICK_NS + 2) * TICK_NS;
        while self.hands.try_recv().is_some() {}
        while self.commands.try_recv().is_some() {}
        // The real hand runs at real time: nothing waits for the policy.
        self.start_learners(start_ns, id, false).await?;
        let mut commands = CommandWatch::new(start_ns, self.settings.command_gap_s);

        let mut judge = Judge::new(protocol.limits.trial_s, protocol.classify);
        let trial_s = |stamp: u64| stamp.saturating_sub(start_ns) as f64 * 1e-9;
        let mut last_state = blindswitch_bus::clock::wall_instant();
        let mut liveness = tokio::time::interval(Duration::from_millis(500));
        loop {
            tokio::select! {
                h = self.hands.recv() => {
                    let Ok(h) = h else { return Err((start_ns, Abort("the bus closed".into()))) };
                    if h.stamp_ns < start_ns { continue; }
                    last_state = blindswitch_bus::clock::wall_instant();
                    self.seen.sample(crate::trial::Seen::HAND, h.stamp_ns);
                    commands.check(h.stamp_ns).map_err(|a| (start_ns, a))?;
                    let speed = h.velocity_rad_s.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                    judge.hand(trial_s(h.stamp_ns), speed);
                }
                c = self.commands.recv() => {
                    let Ok(c) = c else { return Err((start_ns, Abort("the bus closed".into()))) };
                    commands.command(c.stamp_ns);
                }
                c = self.judge.next() => {
                    let Ok(call) = c else { return Err((start_ns, Abort("the bus closed".into()))) };
                    let at = trial_s(blindswitch_bus::wall_ns());
                    let reply = |message: String| JudgeReply { trial_id: id.to_owned(), message };
                    match call.body.verdict {
                        OperatorVerdict::Opened => {
                            judge.world(at, true);
                            call.reply(&reply(format!("opened at {at:.1} s of trial time"))).await;
                            let _ = self.event(start_ns + (at * 1e9) as u64, id, TrialEventKind::Opened, TrialOutcome::None, String::new()).await;
                        }
                        OperatorVerdict::NotOpened => {
                            call.reply(&reply(format!("failure at {at:.1} s"))).await;
                            return Ok((start_ns, Verdict {
                                outcome: Outcome::Failure,
                                opened_s: None,
                                rest_s: None,
                                duration_s: at,
                                reason: format!("the operator judged the cap not opened at {at:.1} s"),
                            }));
                        }
                        OperatorVerdict::Abort => {
                            call.reply(&reply("the trial is aborted".into())).await;
                            return Err((start_ns, Abort(format!("the operator aborted the trial at {at:.1} s"))));
                        }
                        OperatorVerdict::Placed => call.fail(&format!("trial {id} is already running")).await,
                    }
                }
                _ = liveness.tick() => self.still_running(&judge, last_state, "the hand driver").map_err(|a| (start_ns, a))?,
                _ = self.cancel.cancelled() => return Err((start_ns, Abort("the supervisor was stopped".into()))),
            }
            if let Some(v) = judge.verdict() {
                return Ok((start_ns, v));
            }
        }
    }
}
