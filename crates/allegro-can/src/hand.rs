//! The PC side of the hand, as the public reference driver runs it.

use std::time::Duration;

use blindswitch_allegro::{counts_to_rad, JOINT_SPECS, PWM_PER_TORQUE};
use blindswitch_can::{CanBus, CanError};
use blindswitch_schemas::layout::JOINTS;

use crate::protocol::{self, DecodeError, HandInfo, Message, Periods};

/// How to bring the hand up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StartConfig {
    /// The hand's device id on the bus (0 unless configured otherwise).
    pub device: u8,
    /// Period of the position stream, in milliseconds (the reference driver asks for 3).
    pub position_period_ms: u16,
    /// How long to wait for the hand's answer to each request at start-up.
    pub reply_timeout: Duration,
}

impl Default for StartConfig {
    fn default() -> Self {
        Self { device: 0, position_period_ms: 3, reply_timeout: Duration::from_secs(1) }
    }
}

/// The hand could not be brought up or driven.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum HandError {
    /// The transport failed.
    #[error(transparent)]
    Can(#[from] CanError),
    /// The hand did not answer a request at start-up.
    #[error(
        "no {what} from the hand (device {device}) within {timeout_ms} ms: is it powered, on this bus, \
         at 1 Mbit/s, and an Allegro v4 (v3 hands speak another protocol)?"
    )]
    NoReply {
        /// What was asked for.
        what: &'static str,
        /// The device id asked.
        device: u8,
        /// How long we waited.
        timeout_ms: u64,
    },
}

/// An Allegro Hand v4 on a CAN bus, started.
pub struct AllegroHand {
    bus: Box<dyn CanBus>,
    config: StartConfig,
    info: Option<HandInfo>,
    serial: Option<String>,
    counts: [i16; JOINTS],
    mask: u8,
    temperatures_c: [Option<i32>; 4],
    decode_errors: u64,
    cycles: u64,
}

impl std::fmt::Debug for AllegroHand {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AllegroHand")
            .field("info", &self.info)
            .field("serial", &self.serial)
            .finish_non_exhaustive()
    }
}

impl AllegroHand {
    /// Brings the hand up as the reference driver does: flush, system off, hand info and
    /// serial requests (each answered before going on), position period, system on. From
    /// then on positions stream from the hand.
    pub fn start(bus: Box<dyn CanBus>, config: StartConfig) -> Result<Self, HandError> {
        let mut hand = Self {
            bus,
            config,
            info: None,
            serial: None,
            counts: [0; JOINTS],
            mask: 0,
            temperatures_c: [None; 4],
            decode_errors: 0,
            cycles: 0,
        };
        while hand.bus.recv(Duration::ZERO)?.is_some() {}
        hand.send(&Message::SystemOff)?;
        hand.send(&Message::Request { command: protocol::INFO })?;
        hand.await_reply("hand info", |h| h.info.is_some())?;
        hand.send(&Message::Request { command: protocol::SERIAL })?;
        hand.await_reply("serial number", |h| h.serial.is_some())?;
        hand.send(&Message::SetPeriod(Periods {
            position_ms: config.position_period_ms,
            imu_ms: 0,
            temperature_ms: 0,
        }))?;
        hand.send(&Message::SystemOn)?;
        Ok(hand)
    }

    fn send(&mut self, message: &Message) -> Result<(), HandError> {
        let frame = message.encode(self.config.device).map_err(CanError::from)?;
        Ok(self.bus.send(&frame)?)
    }

    fn await_reply(&mut self, what: &'static str, got: impl Fn(&Self) -> bool) -> Result<(), HandError> {
        let timeout = self.config.reply_timeout;
        #[expect(clippy::disallowed_methods, reason = "how long the hardware takes to answer is wall time")]
        let start = std::time::Instant::now();
        while !got(self) {
            let left = timeout.saturating_sub(start.elapsed());
            if left.is_zero() {
                return Err(HandError::NoReply {
                    what,
                    device: self.config.device,
                    timeout_ms: timeout.as_millis() as u64,
                });
            }
            if let Some(frame) = self.bus.recv(left)? {
                self.take(&frame);
            }
        }
        Ok(())
    }

    /// Takes one frame from the hand; true when it completed a set of four fingers.
    fn take(&mut self, frame: &blindswitch_can::Frame) -> bool {
        match Message::decode(frame, self.config.device) {
            Ok(Message::Position { finger, counts }) => {
                let f = usize::from(finger);
                self.counts[4 * f..4 * f + 4].copy_from_slice(&counts);
                self.mask |= 1 << finger;
                if self.mask == 0x0F {
                    self.mask = 0;
                    self.cycles += 1;
                    return true;
                }
            }
            Ok(Message::Info(info)) => {
                if info.faults() != self.info.map(|i| i.faults()).unwrap_or_default()
                    && !info.faults().is_empty()
                {
                    tracing::error!(faults = ?info.faults(), "the hand reports a fault");
                }
                self.info = Some(info);
            }
            Ok(Message::Serial(serial)) => self.serial = Some(serial),
            Ok(Message::Temperature { finger, celsius }) => {
                self.temperatures_c[usize::from(finger & 3)] = Some(celsius)
            }
            // Our own commands echoed by a bus that loops them back, IMU frames: not ours to use.
            Ok(_) | Err(DecodeError::OtherDevice { .. }) => {}
            Err(e) => {
                self.decode_errors += 1;
                if self.decode_errors.is_power_of_two() {
                    tracing::warn!(count = self.decode_errors, "dropped a frame: {e}");
                }
            }
        }
        false
    }

    /// Waits up to `timeout` for the next full set of joint positions (one frame from each
    /// finger); `None` when the stream did not complete one in time.
    pub fn next_positions(&mut self, timeout: Duration) -> Result<Option<[f64; JOINTS]>, HandError> {
        #[expect(
            clippy::disallowed_methods,
            reason = "the position stream's silence is measured in wall time"
        )]
        let start = std::time::Instant::now();
        loop {
            let left = timeout.saturating_sub(start.elapsed());
            match self.bus.recv(left)? {
                Some(frame) => {
                    if self.take(&frame) {
                        return Ok(Some(self.counts.map(counts_to_rad)));
                    }
                }
                None => return Ok(None),
            }
        }
    }

    /// Sends the four torque frames, in finger order: normalised torques to PWM (x 1200),
    /// clamped to each joint's PWM limit.
    pub fn send_torques(&mut self, torque: &[f64; JOINTS]) -> Result<(), HandError> {
        let frames: Vec<blindswitch_can::Frame> = (0..4u8)
            .map(|finger| {
                let pwm: [i16; 4] = std::array::from_fn(|i| {
                    let j = 4 * usize::from(finger) + i;
                    let limit = JOINT_SPECS[j].pwm_limit;
                    let value = if torque[j].is_finite() { torque[j] * PWM_PER_TORQUE } else { 0.0 };
                    value.clamp(-limit, limit).round() as i16
                });
                Message::Torque { finger, pwm }.encode(self.config.device)
            })
            .collect::<Result<_, _>>()
            .map_err(CanError::from)?;
        Ok(self.bus.send_all(&frames)?)
    }

    /// Stops the hand as the reference driver's destructor does (position stream off) and
    /// zeroes the torques first.
    pub fn stop(&mut self) -> Result<(), HandError> {
        self.send_torques(&[0.0; JOINTS])?;
        self.send(&Message::SetPeriod(Periods::default()))
    }

    /// The hand's info frame (versions, handedness, status).
    pub fn info(&self) -> Option<HandInfo> {
        self.info
    }

    /// The hand's serial number.
    pub fn serial(&self) -> Option<&str> {
        self.serial.as_deref()
    }

    /// The newest temperature of each finger, in degrees Celsius.
    pub fn temperatures_c(&self) -> [Option<i32>; 4] {
        self.temperatures_c
    }

    /// Frames that did not decode, transport packets that were malformed, and packets from
    /// a sender that is not the hand's tunnel.
    pub fn dropped(&self) -> u64 {
        self.decode_errors + self.bus.malformed() + self.bus.foreign()
    }

    /// Complete position sets received.
    pub fn cycles(&self) -> u64 {
        self.cycles
    }
}
