//! `bs-world-sim`: the world-sim service as its own process.

use anyhow::Context;
use blindswitch_bus::cli::{init_logging, start_service, BusArgs};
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
    let (profile, node, cancel) =
        start_service(&args.bus, blindswitch_world_sim::SERVICE).await.context("cannot join the bus")?;
    blindswitch_world_sim::run(node, &profile, cancel).await?;
    Ok(())
}
