//! Collecting the teacher's demonstrations, one MCAP recording and one JSON sidecar each (what
//! `blindswitch dataset build` reads).
//!
//! On the simulated rig ([`sim_rig`]) the world, the teacher and a recorder per demonstration
//! run in this process, each with its own bus session, and the teacher sees the world's truth.
//! On a rig with devices, real or emulated ([`device_rig`]), the teacher drives the hand
//! through the real drivers and learns the world from an operator: a demonstration protocol
//! ([`demos`]) says which bottle goes on which marker, the teacher asks, and a person (or, on
//! the emulated rig, [`operator`]) answers.

pub mod demos;
pub mod device_rig;
pub mod operator;
pub mod sim_rig;

pub use sim_rig::{collect, CollectArgs};
