//! The blindswitch message contract: typed messages, their CDR codec, ROS 2 .msg definitions
//! and key expressions.
//!
//! This crate is what other languages and tools read. Every data-plane message is a Rust type
//! here and a ROS 2 `.msg` file under `schemas/msg/`; on the wire it is ROS 2 CDR with the
//! encapsulation header, so Foxglove and ROS 2 tools decode it. Keys follow
//! `bs/<rig>/<service>/<topic>` and are built only by [`keys`].
//!
//! ```
//! use blindswitch_schemas::{decode, encode, HandState, keys::{RigId, Topic}};
//!
//! let state = HandState { seq: 7, ..Default::default() };
//! let bytes = encode(&state).unwrap();
//! assert_eq!(&bytes[..4], &[0, 1, 0, 0]);
//! assert_eq!(decode::<HandState>(&bytes).unwrap(), state);
//! assert_eq!(RigId::new("sim0").unwrap().topic_key(Topic::HandState), "bs/sim0/hand/state");
//! ```
#![warn(missing_docs)]

pub mod any;
pub mod codec;
pub mod control;
pub mod keys;
pub mod layout;
pub mod messages;
pub mod msgdef;
pub mod prompt;
pub mod timing;

pub use any::{AnyMessage, MessageType, ALL_TYPES};
pub use codec::{decode, encode, DecodeError, EncodeError, CDR_LE_HEADER};
pub use messages::*;

/// Zenoh encoding string for a message type: `application/cdr;<type name>`.
/// Publishers declare it so that a subscriber can tell a wrong type from a malformed payload.
pub fn zenoh_encoding(type_name: &str) -> String {
    format!("application/cdr;{type_name}")
}
