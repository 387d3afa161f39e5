//! `scripted-operator`: the operator of a demonstration collection on the emulated rig, as a
//! process of its own. It does what a person at the real rig does, from what the simulator
//! knows: it puts the bottle on the marker the teacher asks for (a world reset, the emulated
//! rig's hands) and answers each "did the cap open?" from the simulated lid. It speaks to the
//! teacher only through `teacher/judge`, the query `blindswitch judge` sends: the teacher and
//! the collection never learn anything of the simulator but what an operator would say.

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{bail, Context};
use blindswitch_bus::cli::BusArgs;
use blindswitch_bus::{control, BusError, Node, RigKind};
use blindswitch_schemas::control::{JudgeRequest, OperatorVerdict, ResetRequest, TEACHER_JUDGE, WORLD_RESET};
use blindswitch_schemas::keys::Topic;
use blindswitch_schemas::{TrialEvent, TrialEventKind, WorldState};
use blindswitch_sim::Catalog;

use crate::demos::{DemoProtocol, PlannedDemo};

/// Play the operator of `collect` on the emulated rig: place each bottle where the teacher
/// asks (a world reset) and answer after each flick whether the cap opened (from the
/// simulated lid), through the query `blindswitch judge` sends. It prints the transcript.
///
/// Only on the emulated rig: on the real rig the operator is a person.
///
/// Examples:
///   blindswitch --rig emulated scripted-operator --protocol deploy/protocols/demos-emulated.toml
///   blindswitch --rig emulated scripted-operator --protocol demos.toml --demos 4
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct ScriptedOperatorArgs {
    /// The demonstration protocol `collect` runs (the markers it asks for).
    #[arg(long)]
    protocol: PathBuf,
    /// Stop after this many demonstrations ended (finished or aborted); 0: run until Ctrl-C.
    #[arg(long, default_value_t = 0)]
    demos: usize,
    /// Wall seconds between the teacher's prompt and the answer, as a person takes.
    #[arg(long, default_value_t = 0.5)]
    think_s: f64,
}

/// Answers the teacher's questions from the simulator until told to stop.
pub async fn scripted(bus: &BusArgs, args: ScriptedOperatorArgs) -> anyhow::Result<()> {
    let profile = bus.profile()?;
    if profile.kind() != RigKind::Emulated {
        bail!(
            "rig profile {}: the scripted operator runs only on the emulated rig (this one is {}): on the real rig the operator is a person",
            profile.origin,
            profile.kind().name()
        );
    }
    let catalog = Catalog::of_rig(profile.catalog.as_deref())?;
    let plan: HashMap<String, PlannedDemo> = DemoProtocol::load(&args.protocol)?
        .plan(&catalog)?
        .into_iter()
        .map(|d| (d.name.clone(), d))
        .collect();
    let cancel = blindswitch_bus::shutdown::on_signals();
    let node = Node::start(&profile, "operator-scripted").await?;
    let mut events = node.subscribe_queue::<TrialEvent>(Topic::TeacherEvents, 256).await?;
    let mut worlds = node.subscribe_latest::<WorldState>(Topic::WorldState).await?;
    let think = Duration::from_secs_f64(args.think_s.max(0.0));
    let mut ended = 0;
    println!("operator: ready for {} demonstrations of {}", plan.len(), args.protocol.display());
    loop {
        let event = tokio::select! {
            e = events.recv() => e?,
            _ = cancel.cancelled() => break,
        };
        let demo = event.trial_id.as_str();
        match event.kind {
            TrialEventKind::Asked => {
                println!("teacher [{demo}]: {}", event.detail);
                tokio::time::sleep(think).await;
                let verdict = if blindswitch_schemas::prompt::Placement::parse(&event.detail).is_some() {
                    let Some(planned) = plan.get(demo) else {
                        bail!(
                            "the teacher asks for demonstration {demo:?}, which {} does not plan",
                            args.protocol.display()
                        )
                    };
                    // The operator's hands: the bottle goes on the marker, here by a reset of
                    // the simulated world (the seed: the demonstration's place in the protocol).
                    let request = ResetRequest {
                        object: planned.object.clone(),
                        slide_offset_m: planned.offset_m,
                        seed: planned.index as u64,
                    };
                    control::ask(
                        node.session(),
                        &profile.rig,
                        WORLD_RESET,
                        &request,
                        Duration::from_secs(10),
                    )
                    .await
                    .context("cannot place the bottle (world reset)")?;
                    println!(
                        "operator [{demo}]: {} is on marker {} ({:+.1} mm from the window)",
                        planned.object,
                        planned.marker,
                        planned.offset_m * 1e3
                    );
                    OperatorVerdict::Placed
                } else {
                    // Whatever the lid does from here, the answer is what it is now.
                    let world = worlds.recv().await?;
                    if world.opened {
                        OperatorVerdict::Opened
                    } else {
                        OperatorVerdict::NotOpened
                    }
                };
                say(&node, &profile.rig, demo, verdict).await?;
            }
            TrialEventKind::Finished | TrialEventKind::Aborted => {
                println!("teacher [{demo}]: {} {}", event.kind.name(), event.detail);
                ended += 1;
                if args.demos > 0 && ended >= args.demos {
                    break;
                }
            }
            _ => {}
        }
    }
    node.close().await;
    Ok(())
}

/// Sends the operator's word, again while the teacher says it is not time yet (the hand still
/// moving to the pre-grasp posture), as a person would wait and press again.
async fn say(
    node: &Node,
    rig: &blindswitch_schemas::keys::RigId,
    demo: &str,
    verdict: OperatorVerdict,
) -> anyhow::Result<()> {
    let deadline = blindswitch_bus::clock::wall_instant() + Duration::from_secs(20);
    loop {
        match control::ask(
            node.session(),
            rig,
            TEACHER_JUDGE,
            &JudgeRequest { verdict },
            Duration::from_secs(5),
        )
        .await
        {
            Ok(reply) => {
                println!("operator [{demo}]: judge {}: {}", verdict.name(), reply.message);
                return Ok(());
            }
            Err(BusError::Refused { reason, .. }) if blindswitch_bus::clock::wall_instant() < deadline => {
                tracing::debug!("the teacher refused {verdict:?} ({reason}): again in 0.5 s");
                tokio::time::sleep(Duration::from_millis(500)).await;
            }
            Err(e) => return Err(e).context(format!("judge {}", verdict.name())),
        }
    }
}
