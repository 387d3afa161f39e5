//! Frames of the Allegro Hand v4 CAN protocol.
//!
//! 1 Mbit/s, 11-bit ids, `id = (command << 2) | device_id` (device 0 unless the hand was
//! configured otherwise). Multi-byte values are little-endian. From the hand: positions
//! `0x20 + finger` (four i16 counts, joints base to tip), IMU `0x30`, temperatures
//! `0x38 + finger` (i32 degC), hand info `0x80`, serial `0x88`. To the hand: system on `0x40`
//! and off `0x41` (no data), torques `0x60 + finger` (four i16 PWM), set period `0x81` (three
//! u16 ms: position, IMU, temperature; all zero stops the streams); and remote requests (RTR)
//! with the ids of the replies they ask for.

use blindswitch_can::{Frame, FrameError};

/// Command: servo on.
pub const SYSTEM_ON: u8 = 0x40;
/// Command: servo off.
pub const SYSTEM_OFF: u8 = 0x41;
/// Command: the joint positions of finger 0; fingers 1-3 follow.
pub const POSITION: u8 = 0x20;
/// Command: the IMU reading.
pub const IMU: u8 = 0x30;
/// Command: the temperature of finger 0; fingers 1-3 follow.
pub const TEMPERATURE: u8 = 0x38;
/// Command: the torques (PWM) of finger 0; fingers 1-3 follow.
pub const TORQUE: u8 = 0x60;
/// Command: hand configuration.
pub const CONFIG: u8 = 0x68;
/// Command: hand information (versions, handedness, temperature, status).
pub const INFO: u8 = 0x80;
/// Command: the streams' periods.
pub const SET_PERIOD: u8 = 0x81;
/// Command: the serial number.
pub const SERIAL: u8 = 0x88;

/// Status bit of the info frame: the servos are on.
pub const STATUS_SERVO_ON: u8 = 0x01;
/// Status bit of the info frame: a motor is too hot.
pub const STATUS_HIGH_TEMPERATURE: u8 = 0x02;
/// Status bit of the info frame: the hand's internal communication failed.
pub const STATUS_INTERNAL_COMMS: u8 = 0x04;

/// The wire id of `command` for `device`.
pub const fn wire_id(command: u8, device: u8) -> u16 {
    ((command as u16) << 2) | (device as u16 & 0x03)
}

/// Which hand.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Handedness {
    /// A right hand (byte 4 of the info frame is 0).
    Right,
    /// A left hand.
    Left,
}

/// The hand's answer to an info request.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HandInfo {
    /// Hardware version.
    pub hardware_version: u16,
    /// Firmware version.
    pub firmware_version: u16,
    /// Right or left.
    pub handedness: Handedness,
    /// Temperature, in degrees Celsius.
    pub temperature_c: u8,
    /// Status bits (`STATUS_*`).
    pub status: u8,
}

impl HandInfo {
    /// The fault bits that are set, as words (empty when none).
    pub fn faults(&self) -> Vec<&'static str> {
        let mut out = Vec::new();
        if self.status & STATUS_HIGH_TEMPERATURE != 0 {
            out.push("high temperature");
        }
        if self.status & STATUS_INTERNAL_COMMS != 0 {
            out.push("internal communication");
        }
        out
    }

    fn encode(&self) -> [u8; 8] {
        let hw = self.hardware_version.to_le_bytes();
        let fw = self.firmware_version.to_le_bytes();
        let hand = match self.handedness {
            Handedness::Right => 0,
            Handedness::Left => 1,
        };
        [hw[0], hw[1], fw[0], fw[1], hand, self.temperature_c, self.status, 0]
    }
}

/// Periods of the hand's streams, in milliseconds (0 = off).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Periods {
    /// Joint positions.
    pub position_ms: u16,
    /// IMU.
    pub imu_ms: u16,
    /// Temperatures.
    pub temperature_ms: u16,
}

/// A frame of the protocol, either way.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Message {
    /// PC -> hand: servos on.
    SystemOn,
    /// PC -> hand: servos off.
    SystemOff,
    /// PC -> hand: stream periods.
    SetPeriod(Periods),
    /// PC -> hand: the four motor PWMs of a finger.
    Torque {
        /// Finger 0-3 (index, middle, ring, thumb).
        finger: u8,
        /// PWM counts, joints base to tip.
        pwm: [i16; 4],
    },
    /// PC -> hand: configuration (not interpreted).
    Config(Vec<u8>),
    /// PC -> hand: a remote request for the reply with this command.
    Request {
        /// The command asked for (`INFO`, `SERIAL`, `POSITION + f`, `TEMPERATURE + f`, `IMU`).
        command: u8,
    },
    /// Hand -> PC: the joint positions of a finger.
    Position {
        /// Finger 0-3.
        finger: u8,
        /// Encoder counts, joints base to tip.
        counts: [i16; 4],
    },
    /// Hand -> PC: hand information.
    Info(HandInfo),
    /// Hand -> PC: the serial number.
    Serial(String),
    /// Hand -> PC: a finger's temperature.
    Temperature {
        /// Finger 0-3.
        finger: u8,
        /// Degrees Celsius.
        celsius: i32,
    },
    /// Hand -> PC: the IMU's raw bytes (not interpreted).
    Imu(Vec<u8>),
}

/// A frame that is not a v4 protocol frame of this hand.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum DecodeError {
    /// The frame has the length of no frame with its id.
    #[error("frame {id:#05x} ({what}): {len} data bytes, expected {expected}")]
    Length {
        /// The wire id.
        id: u16,
        /// What the id is.
        what: &'static str,
        /// Its length.
        len: usize,
        /// The length it must have.
        expected: usize,
    },
    /// The id carries no command of the v4 protocol.
    #[error("frame {id:#05x}: command {command:#04x} is not in the Allegro v4 protocol")]
    Unknown {
        /// The wire id.
        id: u16,
        /// Its command.
        command: u8,
    },
    /// A frame for another hand on the same bus.
    #[error("frame {id:#05x} is for device {device}, this hand is device {ours}")]
    OtherDevice {
        /// The wire id.
        id: u16,
        /// The device it addresses.
        device: u8,
        /// Ours.
        ours: u8,
    },
}

impl Message {
    /// This message as a frame for `device`. Every v4 command fits an 11-bit id; the one
    /// failure is a `Config` or `Imu` payload longer than 8 bytes.
    pub fn encode(&self, device: u8) -> Result<Frame, FrameError> {
        let id = |command: u8| wire_id(command, device);
        let quad = |v: [i16; 4]| {
            let mut out = [0u8; 8];
            for (i, x) in v.iter().enumerate() {
                out[2 * i..2 * i + 2].copy_from_slice(&x.to_le_bytes());
            }
            out
        };
        let frame = match self {
            Self::SystemOn => Frame::data(id(SYSTEM_ON), &[]),
            Self::SystemOff => Frame::data(id(SYSTEM_OFF), &[]),
            Self::SetPeriod(p) => {
                let [a, b] = p.position_ms.to_le_bytes();
                let [c, d] = p.imu_ms.to_le_bytes();
                let [e, f] = p.temperature_ms.to_le_bytes();
                Frame::data(id(SET_PERIOD), &[a, b, c, d, e, f])
            }
            Self::Torque { finger, pwm } => Frame::data(id(TORQUE + (finger & 0x03)), &quad(*pwm)),
            Self::Config(bytes) => Frame::data(id(CONFIG), bytes),
            Self::Request { command } => Frame::remote(id(*command), 0),
            Self::Position { finger, counts } => Frame::data(id(POSITION + (finger & 0x03)), &quad(*counts)),
            Self::Info(info) => Frame::data(id(INFO), &info.encode()),
            Self::Serial(text) => {
                let mut bytes = [b' '; 8];
                for (b, c) in bytes.iter_mut().zip(text.bytes()) {
                    *b = c;
                }
                Frame::data(id(SERIAL), &bytes)
            }
            Self::Temperature { finger, celsius } => {
                let [a, b, c, d] = celsius.to_le_bytes();
                Frame::data(id(TEMPERATURE + (finger & 0x03)), &[a, b, c, d])
            }
            Self::Imu(bytes) => Frame::data(id(IMU), bytes),
        };
        frame
    }

    /// Reads a frame addressed to or from `device`.
    pub fn decode(frame: &Frame, device: u8) -> Result<Self, DecodeError> {
        let id = frame.id();
        let (command, addressed) = ((id >> 2) as u8, (id & 0x03) as u8);
        if addressed != device {
            return Err(DecodeError::OtherDevice { id, device: addressed, ours: device });
        }
        if frame.is_remote() {
            return match command {
                INFO | SERIAL | IMU | POSITION..=0x23 | TEMPERATURE..=0x3B => Ok(Self::Request { command }),
                _ => Err(DecodeError::Unknown { id, command }),
            };
        }
        let data = frame.payload();
        let need = |what: &'static str, expected: usize| {
            if data.len() == expected {
                Ok(())
            } else {
                Err(DecodeError::Length { id, what, len: data.len(), expected })
            }
        };
        let quad =
            || -> [i16; 4] { std::array::from_fn(|i| i16::from_le_bytes([data[2 * i], data[2 * i + 1]])) };
        match command {
            SYSTEM_ON => need("system on", 0).map(|()| Self::SystemOn),
            SYSTEM_OFF => need("system off", 0).map(|()| Self::SystemOff),
            SET_PERIOD => need("set period", 6).map(|()| {
                let u = |i: usize| u16::from_le_bytes([data[i], data[i + 1]]);
                Self::SetPeriod(Periods { position_ms: u(0), imu_ms: u(2), temperature_ms: u(4) })
            }),
            TORQUE..=0x63 => {
                need("torque", 8).map(|()| Self::Torque { finger: command - TORQUE, pwm: quad() })
            }
            CONFIG => Ok(Self::Config(data.to_vec())),
            POSITION..=0x23 => {
                need("position", 8).map(|()| Self::Position { finger: command - POSITION, counts: quad() })
            }
            INFO => need("hand info", 8).map(|()| {
                Self::Info(HandInfo {
                    hardware_version: u16::from_le_bytes([data[0], data[1]]),
                    firmware_version: u16::from_le_bytes([data[2], data[3]]),
                    handedness: if data[4] == 0 { Handedness::Right } else { Handedness::Left },
                    temperature_c: data[5],
                    status: data[6],
                })
            }),
            SERIAL => need("serial", 8).map(|()| {
                Self::Serial(String::from_utf8_lossy(data).trim_end_matches(['\0', ' ']).to_owned())
            }),
            TEMPERATURE..=0x3B => need("temperature", 4).map(|()| Self::Temperature {
                finger: command - TEMPERATURE,
                celsius: i32::from_le_bytes([data[0], data[1], data[2], data[3]]),
            }),
            IMU => Ok(Self::Imu(data.to_vec())),
            _ => Err(DecodeError::Unknown { id, command }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(id: u16, data: &[u8]) -> Frame {
        Frame::data(id, data).unwrap()
    }

    #[test]
    fn positions_written_by_hand_decode_to_counts() {
        // finger 2 (ring), device 0: id (0x22 << 2) = 0x088; counts 1000, -2, 0, 32767.
        let f = frame(0x088, &[0xE8, 0x03, 0xFE, 0xFF, 0x00, 0x00, 0xFF, 0x7F]);
        assert_eq!(Message::decode(&f, 0), Ok(Message::Position { finger: 2, counts: [1000, -2, 0, 32767] }));
        // the same frame on device 1 is 0x089
        let f1 = frame(0x089, &[0; 8]);
        assert!(matches!(Message::decode(&f1, 1), Ok(Message::Position { finger: 2, .. })));
        assert!(matches!(Message::decode(&f1, 0), Err(DecodeError::OtherDevice { device: 1, .. })));
    }

    #[test]
    fn the_info_frame_gives_versions_handedness_and_faults() {
        // hw 0x0400, fw 0x0123, left hand, 41 degC, servo on + high temperature
        let f = frame(0x200, &[0x00, 0x04, 0x23, 0x01, 0x01, 41, 0x03, 0]);
        let Ok(Message::Info(info)) = Message::decode(&f, 0) else { panic!("not info") };
        assert_eq!(info.hardware_version, 0x0400);
        assert_eq!(info.firmware_version, 0x0123);
        assert_eq!(info.handedness, Handedness::Left);
        assert_eq!(info.temperature_c, 41);
        assert_eq!(info.faults(), vec!["high temperature"]);
        assert_eq!(Message::Info(info).encode(0).unwrap(), f);
    }

    #[test]
    fn temperatures_serial_and_requests_decode() {
        // thumb temperature: (0x3B << 2) = 0x0EC, 38 degC as i32 LE
        assert_eq!(
            Message::decode(&frame(0x0EC, &[38, 0, 0, 0]), 0),
            Ok(Message::Temperature { finger: 3, celsius: 38 })
        );
        assert_eq!(Message::decode(&frame(0x220, b"AH4R0123"), 0), Ok(Message::Serial("AH4R0123".into())));
        assert_eq!(
            Message::decode(&Frame::remote(0x200, 0).unwrap(), 0),
            Ok(Message::Request { command: INFO })
        );
    }

    #[test]
    fn commands_encode_as_the_reference_driver_sends_them() {
        assert_eq!(Message::SystemOn.encode(0).unwrap(), frame(0x100, &[]));
        assert_eq!(Message::SystemOff.encode(0).unwrap(), frame(0x104, &[]));
        let p = Periods { position_ms: 3, imu_ms: 0, temperature_ms: 0 };
        assert_eq!(Message::SetPeriod(p).encode(0).unwrap(), frame(0x204, &[3, 0, 0, 0, 0, 0]));
        // thumb torques: (0x63 << 2) = 0x18C; PWM 525, -525, 0, 1
        let t = Message::Torque { finger: 3, pwm: [525, -525, 0, 1] };
        assert_eq!(t.encode(0).unwrap(), frame(0x18C, &[0x0D, 0x02, 0xF3, 0xFD, 0, 0, 1, 0]));
        for m in [Message::SystemOn, Message::SetPeriod(p), t, Message::Request { command: SERIAL }] {
            assert_eq!(Message::decode(&m.encode(0).unwrap(), 0), Ok(m));
        }
    }

    #[test]
    fn a_frame_of_the_wrong_length_is_refused_with_its_id_and_length() {
        let e = Message::decode(&frame(0x080, &[1, 2, 3, 4, 5, 6]), 0).unwrap_err();
        assert_eq!(e, DecodeError::Length { id: 0x080, what: "position", len: 6, expected: 8 });
        assert_eq!(e.to_string(), "frame 0x080 (position): 6 data bytes, expected 8");
        let e = Message::decode(&frame(0x200, &[0; 5]), 0).unwrap_err();
        assert_eq!(e.to_string(), "frame 0x200 (hand info): 5 data bytes, expected 8");
        let e = Message::decode(&frame(0x3FC, &[]), 0).unwrap_err();
        assert_eq!(e.to_string(), "frame 0x3fc: command 0xff is not in the Allegro v4 protocol");
    }
}
