//! The hand's side of the protocol, for a simulated hand behind a real transport.
//!
//! It answers info and serial requests, takes system on and off, the stream periods and the
//! torque frames, and streams the positions it is given at the period asked for. It behaves
//! as a v4 hand does as far as the reference driver can tell; what it cannot know (motor
//! temperatures, the IMU) it reports as constants.

use blindswitch_allegro::{rad_to_counts, JOINT_SPECS, PWM_PER_TORQUE};
use blindswitch_can::{CanBus, CanError, Frame, FrameError};
use blindswitch_schemas::layout::JOINTS;

use crate::protocol::{self, HandInfo, Handedness, Message, Periods, STATUS_SERVO_ON};

/// An emulated Allegro Hand v4.
#[derive(Debug, Clone)]
pub struct Emulator {
    device: u8,
    info: HandInfo,
    serial: String,
    servo_on: bool,
    periods: Periods,
    pwm: [i16; JOINTS],
    positions_rad: [f64; JOINTS],
    next_stream_ns: Option<u64>,
    refused: u64,
    torque_frames: u64,
}

impl Emulator {
    /// A right hand, firmware 4.0, serial `SIM00000`, device `device`.
    pub fn new(device: u8) -> Self {
        Self {
            device,
            info: HandInfo {
                hardware_version: 0x0400,
                firmware_version: 0x0400,
                handedness: Handedness::Right,
                temperature_c: 30,
                status: 0,
            },
            serial: "SIM00000".into(),
            servo_on: false,
            periods: Periods::default(),
            pwm: [0; JOINTS],
            positions_rad: [0.0; JOINTS],
            next_stream_ns: None,
            refused: 0,
            torque_frames: 0,
        }
    }

    /// One step of the hand on a bus at `now_ns`: takes every frame that has come (without
    /// waiting), answers them, reports `positions_rad` and streams them if their period is up.
    pub fn serve(
        &mut self,
        bus: &mut dyn CanBus,
        now_ns: u64,
        positions_rad: &[f64; JOINTS],
    ) -> Result<(), CanError> {
        while let Some(frame) = bus.recv(std::time::Duration::ZERO)? {
            let replies = self.on_frame(&frame, now_ns)?;
            bus.send_all(&replies)?;
        }
        self.set_positions(positions_rad);
        let frames = self.stream(now_ns)?;
        bus.send_all(&frames)
    }

    /// Takes a frame from the PC at `now_ns`; returns the hand's replies.
    pub fn on_frame(&mut self, frame: &Frame, now_ns: u64) -> Result<Vec<Frame>, FrameError> {
        let message = match Message::decode(frame, self.device) {
            Ok(m) => m,
            Err(_) => {
                self.refused += 1;
                return Ok(Vec::new());
            }
        };
        let reply = |m: Message| m.encode(self.device).map(|f| vec![f]);
        match message {
            Message::SystemOn => self.servo_on = true,
            Message::SystemOff => {
                self.servo_on = false;
                self.pwm = [0; JOINTS];
            }
            Message::SetPeriod(p) => {
                self.periods = p;
                self.next_stream_ns = (p.position_ms > 0).then_some(now_ns);
            }
            Message::Torque { finger, pwm } => {
                let f = usize::from(finger & 3);
                self.pwm[4 * f..4 * f + 4].copy_from_slice(&pwm);
                self.torque_frames += 1;
            }
            Message::Request { command: protocol::INFO } => {
                let mut info = self.info;
                info.status |= if self.servo_on { STATUS_SERVO_ON } else { 0 };
                return reply(Message::Info(info));
            }
            Message::Request { command: protocol::SERIAL } => {
                return reply(Message::Serial(self.serial.clone()))
            }
            Message::Request { command }
                if (protocol::POSITION..protocol::POSITION + 4).contains(&command) =>
            {
                return self.finger_frame(command - protocol::POSITION).map(|f| vec![f]);
            }
            Message::Request { command }
                if (protocol::TEMPERATURE..protocol::TEMPERATURE + 4).contains(&command) =>
            {
                let celsius = i32::from(self.info.temperature_c);
                return reply(Message::Temperature { finger: command - protocol::TEMPERATURE, celsius });
            }
            // Frames a hand sends, or that it takes without answering.
            _ => {}
        }
        Ok(Vec::new())
    }

    /// Sets the joint positions the hand reports.
    pub fn set_positions(&mut self, positions_rad: &[f64; JOINTS]) {
        self.positions_rad = *positions_rad;
    }

    fn finger_frame(&self, finger: u8) -> Result<Frame, FrameError> {
        let f = usize::from(finger);
        let counts = std::array::from_fn(|i| rad_to_counts(self.positions_rad[4 * f + i]));
        Message::Position { finger, counts }.encode(self.device)
    }

    /// The position frames due at `now_ns` (one per finger, when the stream's period is up).
    pub fn stream(&mut self, now_ns: u64) -> Result<Vec<Frame>, FrameError> {
        let Some(due) = self.next_stream_ns else { return Ok(Vec::new()) };
        if now_ns < due {
            return Ok(Vec::new());
        }
        let period_ns = u64::from(self.periods.position_ms) * 1_000_000;
        // Late by more than a period (a slow step): stream once, then keep the period from now.
        self.next_stream_ns =
            Some(if now_ns - due >= period_ns { now_ns + period_ns } else { due + period_ns });
        (0..4).map(|f| self.finger_frame(f)).collect()
    }

    /// The motor torques now, in normalised units: the PWMs received, clamped as the
    /// firmware clamps them; zero with the servos off.
    pub fn torques(&self) -> [f64; JOINTS] {
        if !self.servo_on {
            return [0.0; JOINTS];
        }
        std::array::from_fn(|j| {
            let limit = JOINT_SPECS[j].pwm_limit;
            f64::from(self.pwm[j]).clamp(-limit, limit) / PWM_PER_TORQUE
        })
    }

    /// True once system on was received (and no system off since).
    pub fn servo_on(&self) -> bool {
        self.servo_on
    }

    /// The stream periods asked for.
    pub fn periods(&self) -> Periods {
        self.periods
    }

    /// Frames that did not decode.
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// Torque frames received.
    pub fn torque_frames(&self) -> u64 {
        self.torque_frames
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn torques_are_clamped_as_the_firmware_does_and_zero_with_the_servos_off() {
        let mut hand = Emulator::new(0);
        let torque = |finger, pwm| Message::Torque { finger, pwm }.encode(0).unwrap();
        hand.on_frame(&torque(3, [2000, -2000, 100, 0]), 0).unwrap();
        assert_eq!(hand.torques(), [0.0; JOINTS], "servos are off until system on");
        hand.on_frame(&Message::SystemOn.encode(0).unwrap(), 0).unwrap();
        let t = hand.torques();
        assert_eq!(t[12], JOINT_SPECS[12].pwm_limit / PWM_PER_TORQUE);
        assert_eq!(t[13], -JOINT_SPECS[13].pwm_limit / PWM_PER_TORQUE);
        assert_eq!(t[14], 100.0 / PWM_PER_TORQUE);
        hand.on_frame(&Message::SystemOff.encode(0).unwrap(), 0).unwrap();
        assert_eq!(hand.torques(), [0.0; JOINTS]);
    }

    #[test]
    fn positions_stream_at_the_period_asked_for() {
        let mut hand = Emulator::new(0);
        assert!(hand.stream(0).unwrap().is_empty(), "no stream before set period");
        let period = Periods { position_ms: 3, imu_ms: 0, temperature_ms: 0 };
        hand.on_frame(&Message::SetPeriod(period).encode(0).unwrap(), 1_000_000).unwrap();
        let sent: usize = (0..=30).map(|ms| hand.stream(1_000_000 + ms * 1_000_000).unwrap().len()).sum();
        // at 0, 3, ..., 30 ms: 11 sets of four frames
        assert_eq!(sent, 44);
        hand.on_frame(&Message::SetPeriod(Periods::default()).encode(0).unwrap(), 40_000_000).unwrap();
        assert!(hand.stream(50_000_000).unwrap().is_empty());
    }

    #[test]
    fn requests_are_answered_and_garbage_is_counted() {
        let mut hand = Emulator::new(0);
        let info =
            hand.on_frame(&Message::Request { command: protocol::INFO }.encode(0).unwrap(), 0).unwrap();
        assert!(matches!(Message::decode(&info[0], 0), Ok(Message::Info(_))));
        let bad = Frame::data(protocol::wire_id(protocol::TORQUE, 0), &[1, 2]).unwrap();
        assert!(hand.on_frame(&bad, 0).unwrap().is_empty());
        assert_eq!(hand.refused(), 1);
    }
}
