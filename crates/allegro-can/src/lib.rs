//! The Allegro Hand v4 on CAN.
//!
//! - [`protocol`]: every frame of the v4 protocol, both ways, encoded and decoded; a frame of
//!   the wrong length is refused with its id and length.
//! - [`hand`]: the PC side as the public reference driver (allegro_hand_ros v4) does it:
//!   start-up (system off, hand info and serial requests, position period 3 ms, system on),
//!   one position frame per finger collected into a joint reading, four torque frames back,
//!   and on shutdown the position stream stopped and the torques zeroed.
//! - [`emulator`]: the hand side, for a simulated hand behind a real transport (the world
//!   service exposes its MuJoCo hand this way), so the driver is tested as it runs on the rig.
//!
//! The PD law, PWM clamps and count scale are `blindswitch-allegro`'s; the transport is any
//! `blindswitch-can` bus. Knows nothing of Zenoh or the simulator.
#![warn(missing_docs)]

pub mod emulator;
pub mod hand;
pub mod protocol;

pub use emulator::Emulator;
pub use hand::{AllegroHand, HandError, StartConfig};
pub use protocol::{DecodeError, HandInfo, Handedness, Message};
