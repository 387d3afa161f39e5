//! Messages whose type is known only at run time: by the recorder, `blindswitch topic echo`
//! and other tools that handle every topic.

use serde::Serialize;

use crate::codec::{decode, encode, DecodeError, EncodeError};
use crate::messages::*;

/// Calls `$mac!(Type)` for every message type of the contract, so that adding a message means
/// adding it to this list only.
macro_rules! for_each_message {
    ($mac:ident) => {
        $mac!(HandState);
        $mac!(HandCommand);
        $mac!(TactileFrame);
        $mac!(TactileFeatures);
        $mac!(PolicyOutput);
        $mac!(WorldState);
        $mac!(TrialEvent);
        $mac!(TeacherState);
        $mac!(Ping);
        $mac!(DeviceStatus);
    };
}

/// Static facts about one message type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MessageType {
    /// ROS 2 type name, e.g. `blindswitch_msgs/msg/HandState`.
    pub name: &'static str,
    /// The `.msg` definition text.
    pub definition: &'static str,
}

impl MessageType {
    /// The facts of message type `M`.
    pub const fn of<M: Message>() -> Self {
        Self { name: M::TYPE_NAME, definition: M::DEFINITION }
    }

    /// Short name without the package, e.g. `HandState`.
    pub fn short_name(&self) -> &'static str {
        self.name.rsplit('/').next().unwrap_or(self.name)
    }

    /// Looks a type up by its full (`blindswitch_msgs/msg/HandState`) or short (`HandState`) name.
    pub fn by_name(name: &str) -> Option<Self> {
        ALL_TYPES.iter().copied().find(|t| t.name == name || t.short_name() == name)
    }
}

/// Every message type of the contract.
pub const ALL_TYPES: &[MessageType] = &[
    MessageType::of::<HandState>(),
    MessageType::of::<HandCommand>(),
    MessageType::of::<TactileFrame>(),
    MessageType::of::<TactileFeatures>(),
    MessageType::of::<PolicyOutput>(),
    MessageType::of::<WorldState>(),
    MessageType::of::<TrialEvent>(),
    MessageType::of::<TeacherState>(),
    MessageType::of::<Ping>(),
    MessageType::of::<DeviceStatus>(),
];

/// Any message of the contract.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
#[allow(missing_docs, reason = "one variant per message type, named after it")]
#[allow(
    clippy::large_enum_variant,
    reason = "values are short-lived (decode, inspect, drop); boxing the tactile frame would cost an allocation per recorded frame for no gain"
)]
pub enum AnyMessage {
    HandState(HandState),
    HandCommand(HandCommand),
    TactileFrame(TactileFrame),
    TactileFeatures(TactileFeatures),
    PolicyOutput(PolicyOutput),
    WorldState(WorldState),
    TrialEvent(TrialEvent),
    TeacherState(TeacherState),
    Ping(Ping),
    DeviceStatus(DeviceStatus),
}

impl AnyMessage {
    /// Decodes a payload as the named type (full or short name).
    pub fn decode(type_name: &str, payload: &[u8]) -> Result<Self, DecodeError> {
        let ty =
            MessageType::by_name(type_name).ok_or_else(|| DecodeError::UnknownType(type_name.to_owned()))?;
        macro_rules! try_type {
            ($t:ident) => {
                if ty.name == <$t as Message>::TYPE_NAME {
                    return decode::<$t>(payload).map(AnyMessage::$t);
                }
            };
        }
        for_each_message!(try_type);
        Err(DecodeError::UnknownType(type_name.to_owned()))
    }

    /// Builds a message of the named type from JSON (missing fields are an error).
    pub fn from_json(type_name: &str, json: &str) -> Result<Self, JsonError> {
        let ty =
            MessageType::by_name(type_name).ok_or_else(|| JsonError::UnknownType(type_name.to_owned()))?;
        macro_rules! try_type {
            ($t:ident) => {
                if ty.name == <$t as Message>::TYPE_NAME {
                    let mut de = serde_json::Deserializer::from_str(json);
                    return serde_path_to_error::deserialize::<_, $t>(&mut de).map(AnyMessage::$t).map_err(
                        |e| JsonError::Invalid {
                            type_name: ty.name,
                            field: e.path().to_string(),
                            reason: e.into_inner().to_string(),
                        },
                    );
                }
            };
        }
        for_each_message!(try_type);
        Err(JsonError::UnknownType(type_name.to_owned()))
    }

    /// The message's type.
    pub fn message_type(&self) -> MessageType {
        match self {
            AnyMessage::HandState(_) => MessageType::of::<HandState>(),
            AnyMessage::HandCommand(_) => MessageType::of::<HandCommand>(),
            AnyMessage::TactileFrame(_) => MessageType::of::<TactileFrame>(),
            AnyMessage::TactileFeatures(_) => MessageType::of::<TactileFeatures>(),
            AnyMessage::PolicyOutput(_) => MessageType::of::<PolicyOutput>(),
            AnyMessage::WorldState(_) => MessageType::of::<WorldState>(),
            AnyMessage::TrialEvent(_) => MessageType::of::<TrialEvent>(),
            AnyMessage::TeacherState(_) => MessageType::of::<TeacherState>(),
            AnyMessage::Ping(_) => MessageType::of::<Ping>(),
            AnyMessage::DeviceStatus(_) => MessageType::of::<DeviceStatus>(),
        }
    }

    fn as_dyn(&self) -> &dyn DynMessage {
        match self {
            AnyMessage::HandState(m) => m,
            AnyMessage::HandCommand(m) => m,
            AnyMessage::TactileFrame(m) => m,
            AnyMessage::TactileFeatures(m) => m,
            AnyMessage::PolicyOutput(m) => m,
            AnyMessage::WorldState(m) => m,
            AnyMessage::TrialEvent(m) => m,
            AnyMessage::TeacherState(m) => m,
            AnyMessage::Ping(m) => m,
            AnyMessage::DeviceStatus(m) => m,
        }
    }

    fn as_dyn_mut(&mut self) -> &mut dyn DynMessage {
        match self {
            AnyMessage::HandState(m) => m,
            AnyMessage::HandCommand(m) => m,
            AnyMessage::TactileFrame(m) => m,
            AnyMessage::TactileFeatures(m) => m,
            AnyMessage::PolicyOutput(m) => m,
            AnyMessage::WorldState(m) => m,
            AnyMessage::TrialEvent(m) => m,
            AnyMessage::TeacherState(m) => m,
            AnyMessage::Ping(m) => m,
            AnyMessage::DeviceStatus(m) => m,
        }
    }

    /// Time the message refers to, in nanoseconds.
    pub fn stamp_ns(&self) -> u64 {
        self.as_dyn().stamp_ns_dyn()
    }

    /// Sequence number.
    pub fn seq(&self) -> u32 {
        self.as_dyn().seq_dyn()
    }

    /// Sets the header fields.
    pub fn set_header(&mut self, stamp_ns: u64, seq: u32, source: &str) {
        self.as_dyn_mut().set_header_dyn(stamp_ns, seq, source);
    }

    /// Encodes the message as CDR with its header.
    pub fn encode(&self) -> Result<Vec<u8>, EncodeError> {
        self.as_dyn().encode_dyn()
    }
}

/// Object-safe view of [`Message`] for [`AnyMessage`].
trait DynMessage {
    fn stamp_ns_dyn(&self) -> u64;
    fn seq_dyn(&self) -> u32;
    fn set_header_dyn(&mut self, stamp_ns: u64, seq: u32, source: &str);
    fn encode_dyn(&self) -> Result<Vec<u8>, EncodeError>;
}

impl<M: Message> DynMessage for M {
    fn stamp_ns_dyn(&self) -> u64 {
        self.stamp_ns()
    }
    fn seq_dyn(&self) -> u32 {
        self.seq()
    }
    fn set_header_dyn(&mut self, stamp_ns: u64, seq: u32, source: &str) {
        self.set_header(stamp_ns, seq, source);
    }
    fn encode_dyn(&self) -> Result<Vec<u8>, EncodeError> {
        encode(self)
    }
}

/// A message could not be built from JSON.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum JsonError {
    /// No message type of this contract has this name.
    #[error("`{0}` is not a message type of this contract")]
    UnknownType(String),
    /// The JSON does not fit the type.
    #[error("{type_name}: field `{field}`: {reason}")]
    Invalid {
        /// Message type.
        type_name: &'static str,
        /// Path of the field.
        field: String,
        /// What is wrong.
        reason: String,
    },
}
