//! The control plane: JSON bodies of the Zenoh queries that services answer. Their shapes are
//! part of the contract, like the messages; fields are only ever added.

use serde::{Deserialize, Serialize};

/// Body of a query on `bs/<rig>/world/reset` ([`crate::keys::Query::WorldReset`]): put the
/// simulated world in a known state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ResetRequest {
    /// Catalog name of the bottle, e.g. `trained-a`.
    pub object: String,
    /// Bottle position along its axis relative to the openable window's centre, in metres.
    pub slide_offset_m: f64,
    /// Seed of the sensor noise (and anything else random in the world).
    pub seed: u64,
}

/// Reply to a [`ResetRequest`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResetReply {
    /// The request as applied.
    pub request: ResetRequest,
    /// Sim time at which the reset world starts, in nanoseconds: the stamp of its first state.
    /// Sim time never runs backwards across resets; trial time is `stamp_ns - start_ns`.
    pub start_ns: u64,
}

/// Body of a query on `bs/<rig>/teacher/start`: begin a demonstration whose first tick is
/// `start_ns` (the `start_ns` of the world's reset reply).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TeacherStart {
    /// Stamp of the demonstration's first tick, in nanoseconds.
    pub start_ns: u64,
    /// Catalog name of the bottle in the hand (the teacher's postures depend on it).
    pub object: String,
}

/// Reply to `teacher/arm` and `teacher/start`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TeacherAck {
    /// True: the teacher took the request.
    pub ok: bool,
}

/// The error reply of a control query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControlError {
    /// What was wrong, naming the field and value.
    pub error: String,
}
