//! `bs-encoder`: the encoder service as its own process.

use anyhow::Context;
use blindswitch_bus::cli::{init_logging, start_service, BusArgs};
use clap::Parser;

/// Turns tactile frames into autoencoder features with a model file's encoders.
///
/// Example: bs-encoder --rig sim --set encoder.model=models/variant-i.safetensors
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
        start_service(&args.bus, blindswitch_encoder::SERVICE).await.context("cannot join the bus")?;
    blindswitch_encoder::run(node, &profile, cancel).await
}
