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

/// Body of `encoder/start` and `policy/start`: a trial whose first tick is `start_ns`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrialStart {
    /// Stamp of the trial's first tick (the world's `ResetReply::start_ns`), in nanoseconds.
    pub start_ns: u64,
    /// The trial's id, for logs and outputs.
    pub trial_id: String,
}

/// Reply to `encoder/start`, `policy/start` and `policy/stop`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TrialAck {
    /// The model the service runs: `<name>@<first 12 hex digits of the file's SHA-256>`.
    pub model_id: String,
    /// The model's name (`variant-i`).
    pub model_name: String,
    /// Its paper variant (`I`..`IV`).
    pub variant: String,
}

/// Body of `supervisor/run`: run a protocol with whatever policy is on the bus.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunRequest {
    /// The protocol file's text (TOML), so the supervisor needs no access to the caller's files.
    pub protocol_toml: String,
    /// Where the protocol came from (for the record).
    pub protocol_origin: String,
}

/// Reply to `supervisor/run`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunReply {
    /// The run's id; every `TrialEvent` of it has a `trial_id` starting with it.
    pub run_id: String,
    /// The model the trials run with.
    pub model_id: String,
    /// Trials in the protocol.
    pub planned: usize,
    /// Their ids, in order, of the trials that will run (those not stored yet).
    pub to_run: Vec<String>,
}

/// One stored trial, as `supervisor/results` returns it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialRecord {
    /// Unique id of this attempt.
    pub trial_id: String,
    /// Protocol name.
    pub protocol: String,
    /// `<name>@<hash>` of the model.
    pub model_id: String,
    /// Model name.
    pub model_name: String,
    /// Paper variant.
    pub variant: String,
    /// Bottle.
    pub object: String,
    /// `trained` or `untrained`.
    pub object_set: String,
    /// Start offset from the openable window's centre, metres.
    pub position_m: f64,
    /// Repetition index (0-based).
    pub repetition: u32,
    /// World seed.
    pub seed: u64,
    /// `complete`, `partial`, `failure` or `aborted`.
    pub outcome: String,
    /// Trial time at which the cap opened, seconds.
    pub opened_s: Option<f64>,
    /// Trial time at which the hand came to rest after opening, seconds.
    pub rest_s: Option<f64>,
    /// Trial time when the trial ended, seconds.
    pub duration_s: f64,
    /// Why it ended so (always set for aborted trials).
    pub reason: String,
    /// The trial's MCAP recording.
    pub recording: String,
    /// Software that ran it.
    pub software: String,
    /// Wall-clock time it ended, RFC 3339.
    pub finished_at: String,
}
