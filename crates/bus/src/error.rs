//! Errors of the service runtime.

use blindswitch_schemas::EncodeError;

use crate::profile::ProfileError;

/// Something the runtime could not do.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BusError {
    /// A Zenoh operation failed.
    #[error("zenoh: cannot {what}: {cause}")]
    Zenoh {
        /// What was being done, e.g. `open a session for recorder`.
        what: String,
        /// What Zenoh said.
        cause: zenoh::Error,
    },
    /// The rig profile is unusable.
    #[error(transparent)]
    Profile(#[from] ProfileError),
    /// A message could not be encoded.
    #[error(transparent)]
    Encode(#[from] EncodeError),
    /// A typed publisher or subscriber was asked for a topic of another type.
    #[error("topic {topic} carries {expected}, not {requested}")]
    TopicType {
        /// The topic path.
        topic: String,
        /// The type the topic carries.
        expected: &'static str,
        /// The type asked for.
        requested: &'static str,
    },
    /// A control query failed or was refused.
    #[error("{key}: {message}")]
    Control {
        /// The query key.
        key: String,
        /// What went wrong, or the service's error reply.
        message: String,
    },
    /// The session or subscription is closed.
    #[error("{0} is closed")]
    Closed(String),
}

impl BusError {
    pub(crate) fn zenoh(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> BusError {
        let what = what.into();
        move |cause| BusError::Zenoh { what, cause }
    }
}
