use blindswitch_schemas::TactileFrame;

use crate::{DeviceError, TactileDevice};

/// A frame from the tactile driver.
pub type TactileReading = TactileFrame;

/// The tactile driver: turns device frames into `TactileFrame` messages.
#[derive(Debug, Clone, Default)]
pub struct TactileDriver {
    frames: u64,
}

impl TactileDriver {
    /// A new driver.
    pub fn new() -> Self {
        Self::default()
    }

    /// Reads one frame from the device.
    pub fn read<D: TactileDevice + ?Sized>(&mut self, device: &mut D) -> Result<TactileReading, DeviceError> {
        let frame = device.read_frame()?;
        self.frames += 1;
        Ok(TactileFrame {
            stamp_ns: frame.stamp_ns,
            fresh: frame.fresh,
            raw: frame.raw,
            ..Default::default()
        })
    }

    /// Frames read so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }
}
