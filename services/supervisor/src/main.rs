//! `bs-supervisor`: the supervisor service as its own process.

use anyhow::Context;
use blindswitch_bus::cli::{init_logging, start_service, BusArgs};
use clap::Parser;

/// Runs evaluation protocols, decides and stores every trial's outcome, answers result queries.
///
/// Example: bs-supervisor --rig sim --set supervisor.db=results/results.sqlite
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
        start_service(&args.bus, blindswitch_supervisor::SERVICE).await.context("cannot join the bus")?;
    blindswitch_supervisor::run(node, &profile, cancel).await
}
