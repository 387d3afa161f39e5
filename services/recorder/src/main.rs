//! `bs-recorder`: the recorder service as its own process, for another machine or a compose file.

use std::path::PathBuf;

use anyhow::Context;
use blindswitch_bus::cli::{init_logging, service_runtime, start_service, BusArgs};
use clap::Parser;

/// Records every message of a rig to an MCAP file that Foxglove opens.
///
/// Example: bs-recorder --rig sim --out run1.mcap
#[derive(Debug, Parser)]
#[command(version)]
struct Args {
    #[command(flatten)]
    bus: BusArgs,
    /// The file to write (default: a new file in the profile's recorder folder).
    #[arg(long)]
    out: Option<PathBuf>,
}

fn main() -> anyhow::Result<()> {
    init_logging();
    let args = Args::parse();
    let runtime = service_runtime(blindswitch_recorder::SPEC.workers, blindswitch_recorder::SPEC.priority)?;
    runtime.block_on(async {
        let (profile, node, cancel) =
            start_service(&args.bus, blindswitch_recorder::SERVICE).await.context("cannot join the bus")?;
        let report = blindswitch_recorder::run(node, &profile, args.out, cancel).await?;
        println!("{}", report.path.display());
        Ok(())
    })
}
