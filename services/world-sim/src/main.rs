//! `bs-world-sim`: the world-sim service as its own process.

use anyhow::Context;
use blindswitch_bus::cli::{init_logging, BusArgs};
use blindswitch_bus::{shutdown, Node};
use clap::Parser;

/// Hosts the simulated hand, skin and bottle, and publishes their streams in sim time.
///
/// Example: bs-world-sim --rig sim
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    #[command(flatten)]
    bus: BusArgs,
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    init_logging();
    let args = Args::parse();
    let profile = args.bus.profile()?;
    let cancel = shutdown::on_signals();
    let node = Node::start(&profile, blindswitch_world_sim::SERVICE).await.context("cannot join the bus")?;
    blindswitch_world_sim::run(node, &profile, cancel).await?;
    Ok(())
}
