//! `bs-teacher`: the teacher service as its own process.

use blindswitch_bus::cli::{service_main, ServiceBinary};

const BINARY: ServiceBinary = ServiceBinary {
    bin: "bs-teacher",
    about: "Drives the simulated hand through the scripted motion flow, for demonstrations.",
    example: "bs-teacher --rig sim",
    spec: blindswitch_teacher::SPEC,
};

fn main() -> anyhow::Result<()> {
    service_main(BINARY, |node, profile, cancel| async move {
        blindswitch_teacher::run(node, &profile, cancel).await
    })
}
