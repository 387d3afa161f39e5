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
    /// No service answered a control query in time.
    #[error("{key}: no reply within {timeout:?} (is the service running?)")]
    NoReply {
        /// The query key.
        key: String,
        /// How long the caller waited.
        timeout: std::time::Duration,
    },
    /// The service answered a control query with an error.
    #[error("{key}: {reason}")]
    Refused {
        /// The query key.
        key: String,
        /// The service's error reply.
        reason: String,
    },
    /// A control body is not the JSON its endpoint expects (or could not be written).
    #[error("{key}: bad {what}, field `{field}`: {cause}")]
    BadBody {
        /// The query key.
        key: String,
        /// `request` or `reply`.
        what: &'static str,
        /// Where in the body, e.g. `object` (`.` for the body itself).
        field: String,
        /// What serde_json said.
        #[source]
        cause: serde_json::Error,
    },
    /// The session or subscription is closed.
    #[error("{0} is closed")]
    Closed(String),
    /// A stop request came while the caller waited for the reply to a control query.
    #[error("{key}: the caller was stopped before the reply came")]
    Cancelled {
        /// The query key.
        key: String,
    },
    /// A service a rig has one of is on the bus already.
    #[error(
        "another {service} is already on rig {rig}: a rig has one; stop it (`blindswitch services` \
         lists the rig's services) or give this rig another id"
    )]
    AlreadyOnRig {
        /// The service.
        service: String,
        /// The rig.
        rig: String,
    },
    /// A stop request (SIGINT/SIGTERM) came while the service still waited for its hub.
    #[error("{service} was stopped before it reached its hub")]
    StoppedBeforeHub {
        /// The service.
        service: String,
    },
}

impl BusError {
    pub(crate) fn zenoh(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> BusError {
        let what = what.into();
        move |cause| BusError::Zenoh { what, cause }
    }
}
