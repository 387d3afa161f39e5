//! The teacher service: the paper's scripted motion flow (grasp, try to open, retract, slide,
//! repeat) that produces demonstrations.
//!
//! [`plan::Teacher`] is the flow itself, a pure function of the ticks and of what it sees of
//! the world; the service runs it on the bus in lockstep with world: at every 10 Hz tick it
//! answers the tick's `HandState` with a `HandCommand` and a `TeacherState` (its sub-task),
//! stamped for that tick. On the sim rig it is the only service that reads `WorldState`: it
//! decides the slide direction from the true slide offset and sees the lid open.
//!
//! On the real and the emulated rig (`[teacher] judge = "operator"`) it reads nothing of a
//! simulator: the operator places the bottle on a marker of the demonstration protocol (the
//! slide offset the teacher starts from, moved by each slide it makes) and says after each
//! flick whether the cap opened (`teacher/judge`); every question and answer is a
//! `TrialEvent` on `teacher/events`, so it is in the demonstration's recording. It runs on the
//! hand driver's wall-clock ticks and holds where it is while it waits for an answer.

pub mod plan;

pub use plan::{Observation, Step, Teacher, TeacherConfig};

/// The service's name on the bus.
pub const SERVICE: &str = blindswitch_schemas::keys::services::TEACHER;

/// What this service is on the bus: its part of the graph `blindswitch graph` draws, and
/// what its certificate may do on a secured bus.
pub const SPEC: blindswitch_bus::ServiceSpec = blindswitch_bus::ServiceSpec {
    name: SERVICE,
    role: "the scripted teacher of the demonstrations (commands the hand when armed)",
    publishes: &[Topic::HandCommand, Topic::TeacherState, Topic::TeacherEvents],
    needs: &[Topic::HandState],
    // The sim rig's teacher reads the world's truth; an operator's teacher reads none.
    takes: &[Topic::WorldState],
    serves: &[Query::TeacherArm, Query::TeacherStart, Query::TeacherJudge],
    asks: &[],
    may_ask: &[],
    tools_ask: &[],
    // One message loop: a tick's `WorldState` in, its command out.
    workers: blindswitch_bus::cli::Workers::One,
    // On the loop's path.
    priority: blindswitch_bus::cli::Priority::Loop,
};

use std::collections::{HashMap, VecDeque};

use anyhow::Context;
use blindswitch_bus::control::Server;
use blindswitch_bus::{Node, RigProfile};
use blindswitch_schemas::control::{
    JudgeReply, OperatorPlacement, OperatorVerdict, TeacherAck, TEACHER_ARM, TEACHER_JUDGE, TEACHER_START,
};
use blindswitch_schemas::keys::{Query, Topic};
use blindswitch_schemas::layout::JOINTS;
use blindswitch_schemas::timing::{is_tick, TICK_NS};
use blindswitch_schemas::{
    CommandMode, HandCommand, HandState, SubTask, TeacherState, TrialEvent, TrialEventKind, TrialOutcome,
    WorldState,
};
use blindswitch_sim::{
    pre_grasp, Catalog, HandBuild, HandImperfections, Imperfections, Placement, PositionFilter, Scene,
    SimError,
};
use tokio_util::sync::CancellationToken;

enum Mode {
    /// No demonstration: hold the hand, so world stays in lockstep.
    Idle,
    /// Waiting for the next demonstration's start: answer nothing, so world waits.
    Armed,
    /// On an operator's rig: the hand goes to the pre-grasp posture and holds there while the
    /// operator places the bottle; `judge placed` starts the demonstration.
    Placing {
        object: String,
        placement: Box<Placement>,
        asked: OperatorPlacement,
        approach: VecDeque<[f64; JOINTS]>,
    },
    /// A demonstration under way; `operator` on a rig where the operator judges the cap.
    Running { teacher: Box<Teacher>, start_ns: u64, operator: Option<Verdicts> },
    /// The demonstration is over: hold, and say so.
    Finished { attempt: u32 },
}

/// The operator's word on a demonstration's opening attempts.
struct Verdicts {
    demo: String,
    /// The answer for the attempt under way, once given.
    opened: Option<bool>,
    /// The attempt whose question was put.
    asked: u32,
}

/// Ticks over which the hand moves to the pre-grasp posture before a placement: 2 s, slow
/// enough for an operator's hand near it.
const APPROACH_TICKS: u32 = 20;

/// Why a demonstration cannot start.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum StartError {
    /// The request names a bottle the catalog does not have.
    #[error("object {0:?} is not in the catalog")]
    UnknownObject(String),
    /// The bottle's scene could not be fitted.
    #[error("object {object:?}: {cause}")]
    Scene {
        /// The bottle.
        object: String,
        /// What the simulator said.
        #[source]
        cause: SimError,
    },
}

/// The `[teacher]` section of a rig profile: how the motion flow adapts to the rig's hand.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TeacherSettings {
    /// Who tells the teacher whether the cap opened and where the bottle is: `world` (the
    /// simulator's `WorldState`, the sim rig) or `operator` (the operator's `judge` answers
    /// and the demonstration protocol's markers: the real and the emulated rig).
    pub judge: TeacherJudge,
    /// Slide again while the bottle is still off the window centre, before the next flick
    /// ([`TeacherConfig::slide_until_aligned`]; the nominal sim rig needs it).
    pub slide_until_aligned: bool,
    /// With `judge = "operator"`: the mechanics of the hand the motion flow's key postures are
    /// fitted on (`[teacher.hand]`: backlash, friction, damping, the rig's nominal values,
    /// docs/imperfect.md), as the paper's flow was programmed for its hand. The sim rig's
    /// teacher fits on the world's own hand instead.
    pub hand: HandImperfections,
}

/// Where the teacher's knowledge of the world comes from ([`TeacherSettings::judge`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TeacherJudge {
    /// The simulator's ground truth.
    #[default]
    World,
    /// The operator and the demonstration protocol.
    Operator,
}

impl TeacherSettings {
    /// The motion flow's configuration with these settings.
    pub fn config(&self) -> TeacherConfig {
        TeacherConfig { slide_until_aligned: self.slide_until_aligned, ..TeacherConfig::default() }
    }
}

/// The placement of a bottle, fitted once per bottle (fitting tries flicks: 1-2 s).
fn placement_of(
    catalog: &Catalog,
    imperfections: &Imperfections,
    position_filter: PositionFilter,
    placements: &mut HashMap<String, Placement>,
    object: &str,
) -> Result<Placement, StartError> {
    if let Some(p) = placements.get(object) {
        return Ok(p.clone());
    }
    let bottle = catalog.get(object).ok_or_else(|| StartError::UnknownObject(object.to_owned()))?;
    // The world fits the same scene on the same hand, so both agree where the bottle opens.
    let p = Scene::for_hand(bottle, imperfections, position_filter)
        .map_err(|cause| StartError::Scene { object: object.to_owned(), cause })?
        .placement;
    placements.insert(object.to_owned(), p.clone());
    Ok(p)
}

/// Runs the teacher until `cancel` fires.
pub async fn run(node: Node, profile: &RigProfile, cancel: CancellationToken) -> anyhow::Result<()> {
    let catalog = Catalog::of_rig(profile.catalog.as_deref())?;
    let settings = profile.section::<TeacherSettings>(SERVICE)?;
    let config = settings.config();
    let operator = settings.judge == TeacherJudge::Operator;
    // An operator's teacher reads nothing of a simulator: its key postures are fitted once on
    // the rig's nominal hand (`[teacher.hand]`) behind the real driver's reference position
    // filter, as the paper's motion flow was programmed for the hand, not for a run.
    let (imperfections, position_filter) = if operator {
        (Imperfections { hand: settings.hand, ..Imperfections::IDEAL }, PositionFilter::Reference)
    } else {
        let build: HandBuild = profile.section("world")?;
        (build.imperfections().context("rig profile [world]")?, build.position_filter)
    };
    let mut states = node.subscribe_latest::<HandState>(Topic::HandState).await?;
    let mut worlds = match operator {
        true => None,
        false => Some(node.subscribe_latest::<WorldState>(Topic::WorldState).await?),
    };
    let commands = node.publisher::<HandCommand>(Topic::HandCommand).await?;
    let labels = node.publisher::<TeacherState>(Topic::TeacherState).await?;
    let events = node.publisher::<TrialEvent>(Topic::TeacherEvents).await?;
    let arm = Server::declare(&node, TEACHER_ARM).await?;
    let start = Server::declare(&node, TEACHER_START).await?;
    let judge = Server::declare(&node, TEACHER_JUDGE).await?;
    let mut placements: HashMap<String, Placement> = HashMap::new();
    let mut mode = Mode::Idle;
    let mut answered: Option<u64> = None;
    let mut latest_tick: Option<u64> = None;
    let mut seen = Observation::default();
    let mut seen_ns: Option<u64> = None;
    let mut hand_now: Option<[f64; JOINTS]> = None;
    tracing::info!(judge = ?settings.judge, "teacher is ready");
    loop {
        tokio::select! {
            state = states.recv() => {
                let state = state?;
                hand_now = Some(state.position_rad);
                if is_tick(state.stamp_ns) {
                    latest_tick = Some(state.stamp_ns);
                }
            }
            Some(world) = next_world(&mut worlds) => {
                let world = world?;
                seen = Observation { slide_offset_m: world.slide_offset_m, opened: world.opened };
                seen_ns = Some(world.stamp_ns);
            }
            call = arm.next() => {
                let call = call?;
                mode = Mode::Armed;
                call.reply(&TeacherAck { ok: true }).await;
            }
            call = start.next() => {
                let call = call?;
                let req = call.body.clone();
                match placement_of(&catalog, &imperfections, position_filter, &mut placements, &req.object) {
                    Err(e) => call.fail(&e).await,
                    Ok(_) if operator && req.operator.is_none() => {
                        call.fail(&"this teacher learns the world from the operator ([teacher] judge = \"operator\"): a start must name the placement").await
                    }
                    Ok(_) if !operator && req.operator.is_some() => {
                        call.fail(&"this teacher sees the simulated world: a start that names an operator's placement is for a rig with [teacher] judge = \"operator\"").await
                    }
                    Ok(placement) => match req.operator {
                        Some(asked) => {
                            let home = pre_grasp(&placement);
                            let approach = ramp(hand_now.unwrap_or(home), home, APPROACH_TICKS);
                            let prompt = blindswitch_schemas::prompt::Placement {
                                object: req.object.clone(),
                                marker: asked.marker.clone(),
                                marker_mm: asked.marker_mm,
                                number: asked.number,
                                of: asked.of,
                            }
                            .to_string();
                            tracing::warn!(demo = %asked.demo, "operator: {prompt}");
                            event(&events, &asked.demo, TrialEventKind::Asked, prompt).await?;
                            mode = Mode::Placing { object: req.object, placement: Box::new(placement), asked, approach };
                            call.reply(&TeacherAck { ok: true }).await;
                        }
                        None => {
                            tracing::info!(object = %req.object, start_ns = req.start_ns, "demonstration starts");
                            mode = Mode::Running { teacher: Box::new(Teacher::new(placement, config)), start_ns: req.start_ns, operator: None };
                            call.reply(&TeacherAck { ok: true }).await;
                        }
                    },
                }
            }
            call = judge.next() => {
                let call = call?;
                match answer(&mut mode, call.body.verdict, config) {
                    Ok((demo, message, started)) => {
                        if let Some(start_ns) = started {
                            event_at(&events, start_ns, &demo, TrialEventKind::Started, String::new()).await?;
                        }
                        let kind = if call.body.verdict == OperatorVerdict::Abort { TrialEventKind::Aborted } else { TrialEventKind::Answered };
                        tracing::info!(demo = %demo, "operator: {message}");
                        event(&events, &demo, kind, message.clone()).await?;
                        call.reply(&JudgeReply { trial_id: demo, message }).await;
                    }
                    Err(why) => call.fail(&why).await,
                }
            }
            _ = cancel.cancelled() => break,
        }
        // Answer the newest tick once, when the world's state of that same tick is in: the
        // decision must not depend on which of the two messages arrived first. An operator's
        // teacher has no world state to wait for.
        let Some(tick) = latest_tick else { continue };
        if answered == Some(tick) || (!operator && seen_ns != Some(tick)) {
            continue;
        }
        let hold = || HandCommand { mode: CommandMode::Hold, ..Default::default() };
        let reply = match &mut mode {
            Mode::Armed => None,
            Mode::Placing { approach, placement, .. } => {
                let target = approach.pop_front().unwrap_or_else(|| pre_grasp(placement));
                Some((position(target), None))
            }
            Mode::Running { start_ns, .. } if tick < *start_ns => operator.then(|| (hold(), None)),
            Mode::Running { teacher, operator: Some(v), .. }
                if teacher.awaiting_verdict() && v.opened.is_none() =>
            {
                // The attempt's motion is over: hold there until the operator says.
                if v.asked < teacher.attempt() {
                    v.asked = teacher.attempt();
                    let question = format!(
                        "attempt {}: did the cap open? `blindswitch judge opened` or `blindswitch judge not-opened`",
                        v.asked
                    );
                    tracing::warn!(demo = %v.demo, "operator: {question}");
                    event(&events, &v.demo, TrialEventKind::Asked, question).await?;
                }
                let label = TeacherState {
                    subtask: teacher.subtask(),
                    attempt: teacher.attempt(),
                    ..Default::default()
                };
                Some((position(teacher.last_target()), Some(label)))
            }
            Mode::Running { teacher, operator: verdicts, .. } => {
                let seen = match verdicts {
                    Some(v) => Observation { slide_offset_m: 0.0, opened: v.opened == Some(true) },
                    None => seen,
                };
                let step = teacher.tick(&seen);
                if let Some(v) = verdicts.as_mut() {
                    // An answer is for the attempt it was given in.
                    if teacher.subtask() != SubTask::Open && teacher.subtask() != SubTask::Done {
                        v.opened = None;
                    }
                }
                let label = TeacherState {
                    subtask: step.subtask,
                    attempt: step.attempt,
                    direction: step.direction,
                    finished: step.finished,
                    ..Default::default()
                };
                if step.finished {
                    tracing::info!(opened = seen.opened, attempts = step.attempt, "demonstration finished");
                    if let Some(v) = verdicts.as_ref() {
                        let (outcome, detail) = match seen.opened {
                            true => (
                                TrialOutcome::Complete,
                                format!("the cap opened at attempt {}", step.attempt),
                            ),
                            false => (
                                TrialOutcome::Failure,
                                format!("the teacher gave up after {} attempts", step.attempt),
                            ),
                        };
                        let mut e = TrialEvent {
                            trial_id: v.demo.clone(),
                            kind: TrialEventKind::Finished,
                            outcome,
                            detail,
                            ..Default::default()
                        };
                        events.publish(blindswitch_bus::wall_ns(), &mut e).await?;
                    }
                    mode = Mode::Finished { attempt: step.attempt };
                }
                Some((position(step.target_rad), Some(label)))
            }
            Mode::Idle => Some((hold(), None)),
            Mode::Finished { attempt } => Some((
                hold(),
                Some(TeacherState {
                    subtask: SubTask::Done,
                    attempt: *attempt,
                    finished: true,
                    ..Default::default()
                }),
            )),
        };
        if let Some((mut command, label)) = reply {
            // The label first: whoever waits for `finished` then knows this tick's command is the last.
            if let Some(mut label) = label {
                labels.publish(tick, &mut label).await?;
            }
            commands.publish(tick, &mut command).await?;
            answered = Some(tick);
        }
    }
    node.close().await;
    Ok(())
}

/// The next world state, or never where the teacher does not read the world.
async fn next_world(
    worlds: &mut Option<blindswitch_bus::Subscriber<WorldState>>,
) -> Option<Result<WorldState, blindswitch_bus::BusError>> {
    match worlds {
        Some(w) => Some(w.recv().await),
        None => std::future::pending().await,
    }
}

fn position(target_rad: [f64; JOINTS]) -> HandCommand {
    HandCommand { mode: CommandMode::Position, target_rad, ..Default::default() }
}

/// Targets from `from` to `to` over `n` ticks, the last one `to`.
fn ramp(from: [f64; JOINTS], to: [f64; JOINTS], n: u32) -> VecDeque<[f64; JOINTS]> {
    (1..=n)
        .map(|i| {
            let a = f64::from(i) / f64::from(n);
            std::array::from_fn(|j| from[j] + a * (to[j] - from[j]))
        })
        .collect()
}

async fn event(
    events: &blindswitch_bus::Publisher<TrialEvent>,
    demo: &str,
    kind: TrialEventKind,
    detail: String,
) -> anyhow::Result<()> {
    event_at(events, blindswitch_bus::wall_ns(), demo, kind, detail).await
}

async fn event_at(
    events: &blindswitch_bus::Publisher<TrialEvent>,
    stamp_ns: u64,
    demo: &str,
    kind: TrialEventKind,
    detail: String,
) -> anyhow::Result<()> {
    let mut e = TrialEvent { trial_id: demo.to_owned(), kind, detail, ..Default::default() };
    events.publish(stamp_ns, &mut e).await?;
    Ok(())
}

/// Takes the operator's word: the demonstration it is for, what the teacher made of it, and
/// the start stamp when it started a demonstration; or why it cannot be taken now.
fn answer(
    mode: &mut Mode,
    verdict: OperatorVerdict,
    config: TeacherConfig,
) -> Result<(String, String, Option<u64>), String> {
    match (verdict, &mut *mode) {
        (OperatorVerdict::Placed, Mode::Placing { approach, .. }) if !approach.is_empty() => {
            Err("the hand is still moving to the pre-grasp posture: place the bottle once it stops".into())
        }
        (OperatorVerdict::Placed, Mode::Placing { .. }) => {
            let Mode::Placing { placement, asked, object, .. } = std::mem::replace(mode, Mode::Idle) else {
                return Err("no placement is waiting".into());
            };
            // On a tick of the wall clock at least 100 ms ahead, as an operator's trial.
            let start_ns = (blindswitch_bus::wall_ns() / TICK_NS + 2) * TICK_NS;
            let teacher = Teacher::new(*placement, config).reckoning_from(asked.slide_offset_m);
            tracing::info!(object = %object, start_ns, "demonstration starts");
            *mode = Mode::Running {
                teacher: Box::new(teacher),
                start_ns,
                operator: Some(Verdicts { demo: asked.demo.clone(), opened: None, asked: 0 }),
            };
            Ok((asked.demo, "placed: the demonstration starts".into(), Some(start_ns)))
        }
        (
            OperatorVerdict::Opened | OperatorVerdict::NotOpened,
            Mode::Running { teacher, operator: Some(v), .. },
        ) => {
            if teacher.subtask() != SubTask::Open {
                return Err(format!(
                    "no opening attempt is under way (the teacher is in {}): answer after the flick",
                    teacher.subtask().name()
                ));
            }
            let opened = verdict == OperatorVerdict::Opened;
            v.opened = Some(opened);
            let said = if opened { "opened" } else { "not opened" };
            Ok((v.demo.clone(), format!("attempt {}: {said}", teacher.attempt()), None))
        }
        (OperatorVerdict::Abort, Mode::Placing { asked, .. }) => {
            let demo = asked.demo.clone();
            *mode = Mode::Idle;
            Ok((demo, "the demonstration is aborted before it started".into(), None))
        }
        (OperatorVerdict::Abort, Mode::Running { operator: Some(v), .. }) => {
            let demo = v.demo.clone();
            *mode = Mode::Idle;
            Ok((demo, "the operator aborted the demonstration".into(), None))
        }
        (OperatorVerdict::Placed, Mode::Running { operator: Some(_), .. }) => {
            Err("the demonstration is already running".into())
        }
        _ => Err("no demonstration is waiting for the operator".into()),
    }
}
