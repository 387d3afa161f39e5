//! `bs-hand`: the hand driver service as its own process.

use blindswitch_bus::cli::{service_main, ServiceBinary};

const BINARY: ServiceBinary = ServiceBinary {
    bin: "bs-hand",
    about: "Drives an Allegro Hand v4 on CAN: HandCommand in, HandState and hand/status out.",
    example: "bs-hand --rig real --set hand.bus=socketcan:can0",
    spec: blindswitch_hand::SPEC,
};

fn main() -> anyhow::Result<()> {
    service_main(BINARY, |node, profile, cancel| async move {
        blindswitch_hand::run(node, &profile, cancel).await?;
        Ok(())
    })
}
