//! `bs-tactile`: the tactile driver service as its own process.

use blindswitch_bus::cli::{service_main, ServiceBinary};

const BINARY: ServiceBinary = ServiceBinary {
    bin: "bs-tactile",
    about: "Reads uSkin from the XELA server: TactileFrame at 100 Hz and tactile/status out.",
    example: "bs-tactile --rig real --set tactile.url=ws://127.0.0.1:5000",
    spec: blindswitch_tactile::SPEC,
};

fn main() -> anyhow::Result<()> {
    service_main(BINARY, |node, profile, cancel| async move {
        blindswitch_tactile::run(node, &profile, cancel).await?;
        Ok(())
    })
}
