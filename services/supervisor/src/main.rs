//! `bs-supervisor`: the supervisor service as its own process.

use blindswitch_bus::cli::{service_main, ServiceBinary};

const BINARY: ServiceBinary = ServiceBinary {
    bin: "bs-supervisor",
    about: "Runs evaluation protocols, decides and stores every trial's outcome, answers result queries.",
    example: "bs-supervisor --rig sim --set supervisor.db=results/results.sqlite",
    spec: blindswitch_supervisor::SPEC,
};

fn main() -> anyhow::Result<()> {
    service_main(BINARY, |node, profile, cancel| async move {
        blindswitch_supervisor::run(node, &profile, cancel).await
    })
}
