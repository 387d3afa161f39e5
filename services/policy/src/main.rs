//! `bs-policy`: the policy service as its own process.

use blindswitch_bus::cli::{service_main, ServiceBinary};

const BINARY: ServiceBinary = ServiceBinary {
    bin: "bs-policy",
    about: "Runs a model file as the rig's policy, at 10 Hz on the bus.",
    example: "bs-policy --rig sim --set policy.model=models/variant-i.safetensors",
    spec: blindswitch_policy::SPEC,
};

fn main() -> anyhow::Result<()> {
    service_main(BINARY, |node, profile, cancel| async move {
        blindswitch_policy::run(node, &profile, cancel).await
    })
}
