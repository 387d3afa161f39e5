//! The teacher service: the paper's scripted motion flow (grasp, try to open, retract, slide,
//! repeat) that produces demonstrations.
//!
//! [`plan::Teacher`] is the flow itself, a pure function of the ticks and of what it sees of
//! the world; the service runs it on the bus in lockstep with world: at every 10 Hz tick it
//! answers the tick's `HandState` with a `HandCommand` and a `TeacherState` (its sub-task),
//! stamped for that tick. It is the only service that reads `WorldState`: it decides the
//! slide direction from the true slide offset, as the paper's programmed motion does.

pub mod plan;

pub use plan::{Observation, Step, Teacher, TeacherConfig};

/// The service's name on the bus.
pub const SERVICE: &str = blindswitch_schemas::keys::services::TEACHER;

/// What this service is on the bus: the graph `blindswitch graph` draws and the access
/// table is checked against.
pub const SPEC: blindswitch_bus::ServiceSpec = blindswitch_bus::ServiceSpec {
    name: SERVICE,
    role: "the scripted teacher of the demonstrations (commands the hand when armed)",
    publishes: &[Topic::HandCommand, Topic::TeacherState],
    needs: &[Topic::HandState, Topic::WorldState],
    takes: &[],
    serves: &[Query::TeacherArm, Query::TeacherStart],
    asks: &[],
    may_ask: &[],
    // One message loop: a tick's `WorldState` in, its command out.
    workers: blindswitch_bus::cli::Workers::One,
    // On the loop's path.
    priority: blindswitch_bus::cli::Priority::Loop,
};

use std::collections::HashMap;

use anyhow::Context;
use blindswitch_bus::control::Server;
use blindswitch_bus::{Node, RigProfile};
use blindswitch_schemas::control::{TeacherAck, TEACHER_ARM, TEACHER_START};
use blindswitch_schemas::keys::{Query, Topic};
use blindswitch_schemas::timing::is_tick;
use blindswitch_schemas::{CommandMode, HandCommand, HandState, SubTask, TeacherState, WorldState};
use blindswitch_sim::{Catalog, HandBuild, Imperfections, Placement, PositionFilter, Scene, SimError};
use tokio_util::sync::CancellationToken;

enum Mode {
    /// No demonstration: hold the hand, so world stays in lockstep.
    Idle,
    /// Waiting for the next demonstration's start: answer nothing, so world waits.
    Armed,
    /// A demonstration under way.
    Running { teacher: Box<Teacher>, start_ns: u64 },
    /// The demonstration is over: hold, and say so.
    Finished { attempt: u32 },
}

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
    /// Slide again while the bottle is still off the window centre, before the next flick
    /// ([`TeacherConfig::slide_until_aligned`]; the nominal sim rig needs it).
    pub slide_until_aligned: bool,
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
    let build: HandBuild = profile.section("world")?;
    let config = profile.section::<TeacherSettings>(SERVICE)?.config();
    let imperfections = build.imperfections().context("rig profile [world]")?;
    let mut states = node.subscribe_latest::<HandState>(Topic::HandState).await?;
    let mut worlds = node.subscribe_latest::<WorldState>(Topic::WorldState).await?;
    let commands = node.publisher::<HandCommand>(Topic::HandCommand).await?;
    let labels = node.publisher::<TeacherState>(Topic::TeacherState).await?;
    let arm = Server::declare(&node, TEACHER_ARM).await?;
    let start = Server::declare(&node, TEACHER_START).await?;
    let mut placements: HashMap<String, Placement> = HashMap::new();
    let mut mode = Mode::Idle;
    let mut answered: Option<u64> = None;
    let mut latest_tick: Option<u64> = None;
    let mut seen = Observation::default();
    let mut seen_ns: Option<u64> = None;
    tracing::info!("teacher is ready");
    loop {
        tokio::select! {
            state = states.recv() => {
                let state = state?;
                if is_tick(state.stamp_ns) {
                    latest_tick = Some(state.stamp_ns);
                }
            }
            world = worlds.recv() => {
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
                match placement_of(&catalog, &imperfections, build.position_filter, &mut placements, &call.body.object) {
                    Ok(placement) => {
                        let req = &call.body;
                        tracing::info!(object = %req.object, start_ns = req.start_ns, "demonstration starts");
                        mode = Mode::Running { teacher: Box::new(Teacher::new(placement, config)), start_ns: req.start_ns };
                        call.reply(&TeacherAck { ok: true }).await;
                    }
                    Err(e) => call.fail(&e).await,
                }
            }
            _ = cancel.cancelled() => break,
        }
        // Answer the newest tick once, when the world's state of that same tick is in: the
        // decision must not depend on which of the two messages arrived first.
        let Some(tick) = latest_tick else { continue };
        if answered == Some(tick) || seen_ns != Some(tick) {
            continue;
        }
        let reply = match &mut mode {
            Mode::Armed => None,
            Mode::Running { start_ns, .. } if tick < *start_ns => None,
            Mode::Running { teacher, .. } => {
                let step = teacher.tick(&seen);
                let label = TeacherState {
                    subtask: step.subtask,
                    attempt: step.attempt,
                    direction: step.direction,
                    finished: step.finished,
                    ..Default::default()
                };
                if step.finished {
                    tracing::info!(opened = seen.opened, attempts = step.attempt, "demonstration finished");
                    mode = Mode::Finished { attempt: step.attempt };
                }
                Some((
                    HandCommand {
                        mode: CommandMode::Position,
                        target_rad: step.target_rad,
                        ..Default::default()
                    },
                    Some(label),
                ))
            }
            Mode::Idle => Some((HandCommand { mode: CommandMode::Hold, ..Default::default() }, None)),
            Mode::Finished { attempt } => Some((
                HandCommand { mode: CommandMode::Hold, ..Default::default() },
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
