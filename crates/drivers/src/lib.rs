//! Hand and tactile driver logic over a Device trait: command interpolation, clamping, the
//! firmware PD loop, the hold watchdog, frame assembly.
//!
//! A device is the hardware seen from the PC: [`HandDevice`] gives joint positions and takes
//! motor torques, [`TactileDevice`] gives raw skin frames. The simulated devices (world)
//! and the real ones (Allegro over CAN, the XELA server) implement them; the drivers on top
//! are the same code either way, so the bus cannot tell sim from real.
//!
//! Time is the device's: every reading carries the time it refers to, and the watchdog and
//! interpolation run on it, never on the wall clock.
//!
//! Knows nothing of Zenoh or MuJoCo.
#![warn(missing_docs)]

mod hand;
mod tactile;

pub use hand::{HandDriver, HandDriverConfig, HandOutput, PositionFilter};
pub use tactile::{TactileDriver, TactileReading};

use blindswitch_schemas::layout::{JOINTS, PATCHES, TACTILE_VALUES};

/// A device failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum DeviceError {
    /// The device stopped answering or its link failed.
    #[error("device {device}: {reason}")]
    Io {
        /// Which device.
        device: String,
        /// What went wrong.
        reason: String,
    },
    /// The device sent something that cannot be right (a wrong size, an impossible value).
    #[error("device {device}: bad reading: {reason}")]
    BadReading {
        /// Which device.
        device: String,
        /// What is wrong with it.
        reason: String,
    },
}

/// Joint positions read from the hand, with the time they refer to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointReading {
    /// Device time of the reading, in nanoseconds.
    pub stamp_ns: u64,
    /// Joint positions, in radians.
    pub position_rad: [f64; JOINTS],
}

/// The hand as the driver sees it: positions in, torques out.
pub trait HandDevice {
    /// The newest joint positions.
    fn read_joints(&mut self) -> Result<JointReading, DeviceError>;
    /// Sets the motor torques (normalised units; the driver has clamped them to the PWM limits).
    fn write_torques(&mut self, torque: &[f64; JOINTS]) -> Result<(), DeviceError>;
}

/// A raw skin frame from the device.
#[derive(Debug, Clone, PartialEq)]
pub struct RawTactile {
    /// Device time of the frame, in nanoseconds.
    pub stamp_ns: u64,
    /// Raw counts, taxel-major, axes x y z.
    pub raw: [u16; TACTILE_VALUES],
    /// Which patches were refreshed in this frame.
    pub fresh: [bool; PATCHES],
}

/// The skin as the driver sees it.
pub trait TactileDevice {
    /// The next frame.
    fn read_frame(&mut self) -> Result<RawTactile, DeviceError>;
}
