//! MCAP files of blindswitch bus traffic: a chunked writer that survives being killed, and a
//! reader that recovers what was flushed.
//!
//! Files follow the MCAP `ros2` profile: each channel is one key expression, its messages are
//! the wire bytes (message encoding `cdr`), and its schema is the `.msg` text (schema encoding
//! `ros2msg`), so Foxglove decodes and plots every field and a ROS 2 user can bridge.
//!
//! This crate knows nothing of Zenoh: it takes bytes and writes files.
#![warn(missing_docs)]

mod read;
mod write;

pub use read::{read, read_bytes, RecordedMessage, Recording, TopicSummary};
pub use write::{Compression, RecordingWriter, WriterOptions, WriterStats};

use std::path::PathBuf;

/// MCAP schema encoding of `.msg` text.
pub const SCHEMA_ENCODING: &str = "ros2msg";
/// MCAP message encoding of CDR payloads.
pub const MESSAGE_ENCODING: &str = "cdr";
/// MCAP profile of ROS 2 recordings.
pub const PROFILE: &str = "ros2";

/// A recording could not be written or read. Names the file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RecordingError {
    /// The file could not be opened, read or written.
    #[error("{path}: {cause}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        cause: std::io::Error,
    },
    /// The MCAP library refused an operation or the file's contents.
    #[error("{path}: {}", with_source(cause))]
    Mcap {
        /// The file.
        path: PathBuf,
        /// What the MCAP library said.
        cause: mcap::McapError,
    },
    /// A recording is never overwritten: the file is there already.
    #[error(
        "{path} exists already: a recording is never overwritten (name another file, or move this one away)"
    )]
    Exists {
        /// The file.
        path: PathBuf,
    },
    /// The file is not an MCAP file at all.
    #[error("{path}: not an MCAP file (it does not start with the MCAP magic bytes)")]
    NotMcap {
        /// The file.
        path: PathBuf,
    },
}

/// An MCAP error with what caused it: the library's I/O error says only "I/O error from
/// writing", the OS error under it ("No space left on device") is what a person can act on.
fn with_source(e: &mcap::McapError) -> String {
    match std::error::Error::source(e) {
        Some(cause) => format!("{e}: {cause}"),
        None => e.to_string(),
    }
}
