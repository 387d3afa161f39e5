//! `bs-encoder`: the encoder service as its own process.

use blindswitch_bus::cli::{service_main, ServiceBinary};

const BINARY: ServiceBinary = ServiceBinary {
    bin: "bs-encoder",
    about: "Turns tactile frames into autoencoder features with a model file's encoders.",
    example: "bs-encoder --rig sim --set encoder.model=models/variant-i.safetensors",
    spec: blindswitch_encoder::SPEC,
};

fn main() -> anyhow::Result<()> {
    service_main(BINARY, |node, profile, cancel| async move {
        blindswitch_encoder::run(node, &profile, cancel).await
    })
}
