//! `bs-world`: the world service as its own process.

use blindswitch_bus::cli::{service_main, ServiceBinary};

const BINARY: ServiceBinary = ServiceBinary {
    bin: "bs-world",
    about: "Hosts the simulated hand, skin and bottle, and publishes their streams in sim time.",
    example: "bs-world --rig sim",
    spec: blindswitch_world::SPEC,
};

fn main() -> anyhow::Result<()> {
    service_main(BINARY, |node, profile, cancel| async move {
        blindswitch_world::run(node, &profile, cancel).await?;
        Ok(())
    })
}
