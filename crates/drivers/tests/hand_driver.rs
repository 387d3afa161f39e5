//! The hand driver's logic against a recording test double of the hand (the real ones are
//! the simulated world and, later, the Allegro on CAN).
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]

use blindswitch_drivers::{DeviceError, HandDevice, HandDriver, HandDriverConfig, JointReading};
use blindswitch_schemas::layout::JOINTS;
use blindswitch_schemas::{CommandMode, HandCommand};

/// A hand that stays where it is put and records the torques it is sent.
struct StillHand {
    now_ns: u64,
    position_rad: [f64; JOINTS],
    torques: Vec<[f64; JOINTS]>,
}

impl HandDevice for StillHand {
    fn read_joints(&mut self) -> Result<JointReading, DeviceError> {
        Ok(JointReading { stamp_ns: self.now_ns, position_rad: self.position_rad })
    }
    fn write_torques(&mut self, torque: &[f64; JOINTS]) -> Result<(), DeviceError> {
        self.torques.push(*torque);
        Ok(())
    }
}

fn hand() -> StillHand {
    StillHand { now_ns: 0, position_rad: [0.1; JOINTS], torques: vec![] }
}

fn position(target: f64) -> HandCommand {
    HandCommand { mode: CommandMode::Position, target_rad: [target; JOINTS], ..Default::default() }
}

#[test]
fn targets_are_interpolated_over_the_command_period() {
    let mut dev = hand();
    let mut driver = HandDriver::new(HandDriverConfig::default());
    driver.tick(&mut dev).unwrap();
    driver.command(&position(0.3), 0);
    dev.now_ns = 50_000_000;
    driver.tick(&mut dev).unwrap();
    // Half way from the held 0.1 to 0.3.
    assert!((driver.targets()[1] - 0.2).abs() < 1e-9, "{}", driver.targets()[1]);
    dev.now_ns = 150_000_000;
    driver.tick(&mut dev).unwrap();
    assert!((driver.targets()[1] - 0.3).abs() < 1e-12);
}

#[test]
fn targets_are_clamped_and_torques_respect_the_pwm_limits() {
    let mut dev = hand();
    let mut driver = HandDriver::new(HandDriverConfig { interpolation_ns: 0, ..Default::default() });
    driver.command(&position(9.0), 0);
    let out = driver.tick(&mut dev).unwrap();
    assert_eq!(driver.targets()[0], 0.47);
    for (j, spec) in blindswitch_allegro::JOINT_SPECS.iter().enumerate() {
        assert!(out.torque[j].abs() <= spec.torque_limit() + 1e-12);
    }
}

#[test]
fn the_watchdog_holds_where_the_hand_is_when_commands_stop() {
    let mut dev = hand();
    let config = HandDriverConfig::default();
    let mut driver = HandDriver::new(config);
    driver.command(&position(0.5), 0);
    dev.now_ns = 50_000_000;
    dev.position_rad = [0.3; JOINTS];
    assert!(!driver.tick(&mut dev).unwrap().holding);
    dev.now_ns = config.command_timeout_ns + 1;
    let out = driver.tick(&mut dev).unwrap();
    assert!(out.holding);
    assert_eq!(driver.targets(), [0.3; JOINTS], "holds where the hand is, not where it was going");
    assert!(out.torque.iter().all(|t| t.abs() < 1e-9), "no torque needed to stay put");
}

#[test]
fn relax_sends_no_torque_and_hold_freezes_the_targets() {
    let mut dev = hand();
    let mut driver = HandDriver::new(HandDriverConfig::default());
    driver.tick(&mut dev).unwrap();
    driver.command(&HandCommand { mode: CommandMode::Relax, ..Default::default() }, 0);
    dev.position_rad = [0.4; JOINTS];
    assert_eq!(driver.tick(&mut dev).unwrap().torque, [0.0; JOINTS]);
    driver.command(
        &HandCommand { mode: CommandMode::Hold, target_rad: [1.0; JOINTS], ..Default::default() },
        0,
    );
    driver.tick(&mut dev).unwrap();
    assert_eq!(driver.targets(), [0.4; JOINTS], "hold ignores the command's targets");
}

#[test]
fn the_commanded_effort_is_added_to_the_pd_law_and_dropped_when_the_hand_holds() {
    // At 0.3 rad, inside every joint's range, and commanded there: the PD law gives nothing
    // of its own.
    let mut dev = StillHand { position_rad: [0.3; JOINTS], ..hand() };
    let config = HandDriverConfig::default();
    let mut driver = HandDriver::new(config);
    driver.tick(&mut dev).unwrap();
    let mut command = position(0.3);
    command.effort[13] = 0.2;
    command.effort[1] = -0.1;
    driver.command(&command, 0);
    dev.now_ns = 50_000_000;
    let half = driver.tick(&mut dev).unwrap();
    assert!((half.torque[13] - 0.1).abs() < 1e-9, "half way to the effort: {}", half.torque[13]);
    dev.now_ns = 100_000_000;
    let full = driver.tick(&mut dev).unwrap();
    assert!((full.torque[13] - 0.2).abs() < 1e-9, "{}", full.torque[13]);
    assert!((full.torque[1] + 0.1).abs() < 1e-9, "{}", full.torque[1]);
    assert!(full.torque[0].abs() < 1e-9, "no effort, no torque: {}", full.torque[0]);
    // The effort goes in before the firmware's clamp (thumb j1: 405 PWM).
    command.effort[13] = 5.0;
    driver.command(&command, 100_000_000);
    dev.now_ns = 300_000_000;
    let clamped = driver.tick(&mut dev).unwrap();
    assert_eq!(clamped.torque[13], blindswitch_allegro::JOINT_SPECS[13].torque_limit());
    // Commands stop: the watchdog holds with no feed-forward, so the hand does not push on.
    dev.now_ns = 100_000_000 + config.command_timeout_ns + 1;
    let held = driver.tick(&mut dev).unwrap();
    assert!(held.holding);
    assert!(held.torque.iter().all(|t| t.abs() < 1e-9), "{:?}", held.torque);
    // A fresh command starts its effort from zero, not from the one before the hold.
    command.effort[13] = 0.2;
    driver.command(&command, dev.now_ns);
    dev.now_ns += 50_000_000;
    let again = driver.tick(&mut dev).unwrap();
    assert!((again.torque[13] - 0.1).abs() < 1e-9, "{}", again.torque[13]);
}
