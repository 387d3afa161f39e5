//! The blindswitch service runtime: Zenoh sessions from rig profiles, typed publishers and
//! subscribers, liveliness, clocks, counters and shutdown.
//!
//! A service calls [`Node::start`] with a [`RigProfile`], then declares typed publishers and
//! subscribers by [`Topic`](blindswitch_schemas::keys::Topic). It never spells a key, never
//! encodes a message itself and never reads the wall clock in its logic.
//!
//! This crate knows nothing of MuJoCo, models or files.
#![warn(missing_docs)]

pub mod access;
pub mod cli;
pub mod clock;
pub mod config;
pub mod control;
pub mod counters;
pub mod error;
pub mod hub;
pub mod node;
pub mod presence;
pub mod profile;
pub mod setting;
pub mod shutdown;
pub mod spec;

pub use clock::{wall_ns, Clock};
pub use counters::{CounterSnapshot, Counters, Samples, Spread};
pub use error::BusError;
pub use hub::Hub;
pub use node::{
    declared_type, decode_sample, open_observer_session, open_session, CallbackSubscriber, Node, Publisher,
    RawQueue, RawSample, RawWaker, Subscriber,
};
pub use profile::{BusOverrides, ClockMode, RigKind, RigProfile, ZenohMode};
pub use setting::Setting;
pub use spec::ServiceSpec;
