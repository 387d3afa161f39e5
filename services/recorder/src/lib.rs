//! The recorder service: writes every message of a rig to an MCAP file that Foxglove opens.
//! The recording itself lives in blindswitch-capture (the supervisor records trials with it
//! too); this crate is the service around it.

pub use blindswitch_capture::{output_path, run, run_with, RecorderReport, RecorderSettings};

/// The service's name on the bus.
pub const SERVICE: &str = blindswitch_capture::SECTION;
