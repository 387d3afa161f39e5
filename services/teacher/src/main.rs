//! `bs-teacher`: the teacher service as its own process.

use anyhow::Context;
use blindswitch_bus::cli::{init_logging, start_service, BusArgs};
use clap::Parser;

/// Drives the simulated hand through the scripted motion flow, for demonstrations.
///
/// Example: bs-teacher --rig sim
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
    let (_profile, node, cancel) =
        start_service(&args.bus, blindswitch_teacher::SERVICE).await.context("cannot join the bus")?;
    blindswitch_teacher::run(node, cancel).await
}
