//! The services this build can run, by name. Profiles list services by these names.

use anyhow::{bail, Context};
use blindswitch_bus::{Node, RigProfile};
use tokio_util::sync::CancellationToken;
use tracing::Instrument;

/// Every service this build knows, in the order `up` starts them.
pub const KNOWN: &[&str] = &[
    blindswitch_world_sim::SERVICE,
    blindswitch_teacher::SERVICE,
    blindswitch_recorder::SERVICE,
    blindswitch_encoder::SERVICE,
    blindswitch_policy::SERVICE,
    blindswitch_supervisor::SERVICE,
];

/// Checks that every service a profile lists is known, naming the profile and entry if not.
pub fn check(profile: &RigProfile, names: &[String]) -> anyhow::Result<()> {
    for (i, name) in names.iter().enumerate() {
        if !KNOWN.contains(&name.as_str()) {
            bail!(
                "rig profile {}: services[{i}] = {name:?} is not a service of this build (known: {})",
                profile.origin,
                KNOWN.join(", ")
            );
        }
    }
    Ok(())
}

/// Runs one service until `cancel` fires.
pub async fn run(name: &str, profile: &RigProfile, cancel: CancellationToken) -> anyhow::Result<()> {
    let node = Node::start(profile, name).await.with_context(|| format!("{name} cannot join the bus"))?;
    let span = tracing::info_span!("service", rig = %profile.rig, service = name);
    async move {
        match name {
            blindswitch_recorder::SERVICE => {
                blindswitch_recorder::run(node, profile, None, cancel).await?;
            }
            blindswitch_world_sim::SERVICE => {
                blindswitch_world_sim::run(node, profile, cancel).await?;
            }
            blindswitch_teacher::SERVICE => blindswitch_teacher::run(node, cancel).await?,
            blindswitch_encoder::SERVICE => blindswitch_encoder::run(node, profile, cancel).await?,
            blindswitch_policy::SERVICE => blindswitch_policy::run(node, profile, cancel).await?,
            blindswitch_supervisor::SERVICE => blindswitch_supervisor::run(node, profile, cancel).await?,
            other => bail!("{other} is not a service of this build (known: {})", KNOWN.join(", ")),
        }
        Ok(())
    }
    .instrument(span)
    .await
}
