//! `bs-policy`: the policy service as its own process.

use anyhow::Context;
use blindswitch_bus::cli::{init_logging, start_service, BusArgs};
use clap::Parser;

/// Runs a model file as the rig's policy, at 10 Hz on the bus.
///
/// Example: bs-policy --rig sim --set policy.model=models/variant-i.safetensors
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
        start_service(&args.bus, blindswitch_policy::SERVICE).await.context("cannot join the bus")?;
    blindswitch_policy::run(node, &profile, cancel).await
}
