//! The MuJoCo world of the Allegro Hand: a model written from the hand's facts, driven by the
//! firmware PD law.
//!
//! [`mjcf`] writes the MuJoCo model from [`blindswitch_allegro`]'s kinematics and the object
//! catalog; [`scene`] places a bottle in the hand; [`World`] steps the physics and is the
//! simulated hand and skin device, as imperfect as [`Imperfections`] says; [`Rig`] runs the
//! real hand driver on it at the firmware's rate. Time is sim time only: nothing here reads the
//! wall clock, so a run is a pure function of its inputs (and seed).
//!
//! Only this crate (and world, which hosts it) links MuJoCo. It knows nothing of the bus.
#![warn(missing_docs)]

pub mod catalog;
pub mod imperfect;
pub mod mjcf;
mod rig;
pub mod scene;
pub mod skin;
pub mod snapshot;
mod world;

/// The first of `(field, value, lo, hi)` whose value is outside `lo..=hi` (NaN is outside
/// every range): the one range check of the catalog's and the imperfections' fields.
pub(crate) fn first_out_of_range<const N: usize>(
    checks: [(&'static str, f64, f64, f64); N],
) -> Option<(&'static str, f64, f64, f64)> {
    checks.into_iter().find(|(_, value, lo, hi)| !(*lo..=*hi).contains(value))
}

/// The driver's position filter, which a [`HandBuild`] names.
pub use blindswitch_drivers::PositionFilter;
pub use catalog::{Bottle, Catalog};
pub use imperfect::{HandBuild, HandImperfections, ImperfectionError, Imperfections, SkinImperfections};
pub use rig::Rig;
pub use scene::Placement;
pub use skin::Skin;
pub use world::{pre_grasp, BottleState, Scene, SimError, World, WorldConfig, DETENT_RAD};
