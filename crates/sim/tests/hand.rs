//! The simulated hand under the real driver: it tracks commanded targets, clamps them to the
//! joint limits, holds still when commands stop (in sim time), and runs the same every time.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]

use blindswitch_allegro::JOINT_SPECS;
use blindswitch_drivers::HandDriverConfig;
use blindswitch_schemas::layout::JOINTS;
use blindswitch_sim::{Rig, World, WorldConfig};

const MS: u64 = 1_000_000;

fn rig() -> Rig {
    Rig::new(World::new(7).unwrap(), WorldConfig::default(), HandDriverConfig::default())
}

fn mid_range() -> [f64; JOINTS] {
    std::array::from_fn(|j| 0.5 * (JOINT_SPECS[j].lower_rad + JOINT_SPECS[j].upper_rad))
}

/// Sends `target` every 100 ms (as a 10 Hz policy does) for `ms` milliseconds.
fn command_for(rig: &mut Rig, target: [f64; JOINTS], ms: u64) {
    for _ in 0..ms / 100 {
        rig.set_targets(&target);
        rig.advance(100 * MS).unwrap();
    }
}

/// A scripted motion: a slow sine on every joint around its mid-range.
fn scripted_target(t_ns: u64) -> [f64; JOINTS] {
    let t = t_ns as f64 * 1e-9;
    std::array::from_fn(|j| {
        let s = &JOINT_SPECS[j];
        let mid = 0.5 * (s.lower_rad + s.upper_rad);
        mid + 0.3 * (s.upper_rad - s.lower_rad) * (0.7 * t + j as f64).sin()
    })
}

#[test]
fn same_commands_give_bit_identical_runs() {
    let run = || {
        let mut rig = rig();
        let mut trace = Vec::new();
        while rig.time_ns() < 10_000 * MS {
            rig.set_targets(&scripted_target(rig.time_ns()));
            rig.advance(100 * MS).unwrap();
            let h = *rig.hand().unwrap();
            trace.push((h.stamp_ns, h.position_rad, h.velocity_rad_s, h.torque));
        }
        trace
    };
    let a = run();
    let b = run();
    assert_eq!(a.len(), 100);
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.0, y.0);
        assert_eq!(x.1.map(f64::to_bits), y.1.map(f64::to_bits), "positions differ at {} ns", x.0);
        assert_eq!(x.2.map(f64::to_bits), y.2.map(f64::to_bits));
        assert_eq!(x.3.map(f64::to_bits), y.3.map(f64::to_bits));
    }
}

#[test]
fn the_pd_loop_brings_every_joint_to_its_target() {
    let mut rig = rig();
    let target = mid_range();
    command_for(&mut rig, target, 2_000);
    let h = rig.hand().unwrap();
    for j in 0..JOINTS {
        let error = (h.position_rad[j] - target[j]).abs();
        assert!(error < 0.02, "{} is {error:.4} rad off its target", JOINT_SPECS[j].name);
        assert!(h.velocity_rad_s[j].abs() < 0.05, "{} still moving", JOINT_SPECS[j].name);
        assert!(h.torque[j].abs() <= JOINT_SPECS[j].torque_limit() + 1e-12);
    }
}

#[test]
fn targets_beyond_the_limits_are_clamped() {
    let mut rig = rig();
    command_for(&mut rig, [5.0; JOINTS], 2_000);
    assert!(rig.targets().iter().zip(&JOINT_SPECS).all(|(t, s)| *t == s.upper_rad));
    let h = *rig.hand().unwrap();
    for (j, spec) in JOINT_SPECS.iter().enumerate() {
        assert!(h.position_rad[j] <= spec.upper_rad + 0.01, "{} past its limit", spec.name);
    }
    command_for(&mut rig, [-5.0; JOINTS], 2_000);
    let h = *rig.hand().unwrap();
    for (j, spec) in JOINT_SPECS.iter().enumerate() {
        assert!(h.position_rad[j] >= spec.lower_rad - 0.01, "{} past its limit", spec.name);
    }
}

#[test]
fn when_commands_stop_the_hand_holds_still_in_sim_time() {
    let mut rig = rig();
    // A motion in progress: targets move every 100 ms.
    for _ in 0..10 {
        rig.set_targets(&scripted_target(rig.time_ns() * 3));
        rig.advance(100 * MS).unwrap();
    }
    assert!(!rig.hand().unwrap().holding);
    // Commands stop. Within the timeout (300 ms of sim time) the watchdog holds the hand.
    rig.advance(400 * MS).unwrap();
    assert!(rig.hand().unwrap().holding, "the watchdog did not engage");
    let before = rig.hand().unwrap().position_rad;
    rig.advance(3_000 * MS).unwrap();
    let after = rig.hand().unwrap().position_rad;
    for j in 0..JOINTS {
        assert!((after[j] - before[j]).abs() < 0.01, "{} moved while held", JOINT_SPECS[j].name);
    }
    // The next command takes over again.
    rig.set_targets(&mid_range());
    rig.advance(50 * MS).unwrap();
    assert!(!rig.hand().unwrap().holding);
}

#[test]
fn a_hold_command_keeps_the_hand_where_it_is() {
    let mut rig = rig();
    rig.set_targets(&scripted_target(0));
    rig.advance(300 * MS).unwrap();
    for _ in 0..5 {
        rig.hold();
        rig.advance(100 * MS).unwrap();
    }
    let before = rig.hand().unwrap().position_rad;
    for _ in 0..20 {
        rig.hold();
        rig.advance(100 * MS).unwrap();
    }
    let after = rig.hand().unwrap().position_rad;
    for j in 0..JOINTS {
        assert!((after[j] - before[j]).abs() < 0.005, "{} drifted while held", JOINT_SPECS[j].name);
    }
}
