//! The MuJoCo world of the Allegro Hand: a model written from the hand's facts, driven by the
//! firmware PD law.
//!
//! [`mjcf`] writes the MuJoCo model from [`blindswitch_allegro`]'s kinematics; [`World`] steps
//! it in fixed time steps, running the firmware's PD loop at its own rate (every 3 ms) on the
//! joint targets it is given. Time is sim time only: nothing here reads the wall clock, so a
//! run is a pure function of its inputs.
//!
//! Only this crate (and world-sim, which hosts it) links MuJoCo. It knows nothing of the bus.
#![warn(missing_docs)]

pub mod catalog;
pub mod mjcf;
pub mod scene;
pub mod skin;
mod world;

pub use catalog::{Bottle, Catalog};
pub use scene::Placement;
pub use skin::Skin;
pub use world::{pre_grasp, BottleState, HandReading, Scene, SimError, World, WorldConfig, DETENT_RAD};
