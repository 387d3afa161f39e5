//! `bs-world-sim`: the world-sim service as its own process.

use blindswitch_bus::cli::{service_main, ServiceBinary};

const BINARY: ServiceBinary = ServiceBinary {
    bin: "bs-world-sim",
    service: blindswitch_world_sim::SERVICE,
    about: "Hosts the simulated hand, skin and bottle, and publishes their streams in sim time.",
    example: "bs-world-sim --rig sim",
};

fn main() -> anyhow::Result<()> {
    service_main(BINARY, |node, profile, cancel| async move {
        blindswitch_world_sim::run(node, &profile, cancel).await?;
        Ok(())
    })
}
