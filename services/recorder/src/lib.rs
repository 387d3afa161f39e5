//! The recorder service: writes every message of a rig to an MCAP file that Foxglove opens.
//! The recording itself lives in blindswitch-capture (the supervisor records trials with it
//! too); this crate is the service around it.

pub use blindswitch_capture::{output_path, run, Capture, RecorderReport, RecorderSettings};

/// The service's name on the bus.
pub const SERVICE: &str = blindswitch_capture::SECTION;

/// The threads a process running only this service uses: it writes and compresses MCAP chunks
/// beside taking every message.
pub const WORKERS: blindswitch_bus::cli::Workers = blindswitch_bus::cli::Workers::PerCore;

/// Its process's priority: off the loop's path.
pub const PRIORITY: blindswitch_bus::cli::Priority = blindswitch_bus::cli::Priority::Background;
