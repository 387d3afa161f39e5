//! The simulated hand obeys the firmware's law: it tracks targets, clamps them to the joint
//! limits, holds still when told, and runs the same way every time.
#![allow(clippy::unwrap_used)] // test helpers: a panic is the failure report

use blindswitch_allegro::JOINT_SPECS;
use blindswitch_schemas::layout::JOINTS;
use blindswitch_sim::{World, WorldConfig};

const MS: u64 = 1_000_000;

fn mid_range() -> [f64; JOINTS] {
    std::array::from_fn(|j| 0.5 * (JOINT_SPECS[j].lower_rad + JOINT_SPECS[j].upper_rad))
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
        let mut world = World::new(WorldConfig::default(), 7).unwrap();
        let mut trace = Vec::new();
        while world.time_ns() < 10_000 * MS {
            world.set_targets(&scripted_target(world.time_ns()));
            world.advance(100 * MS);
            let r = world.hand();
            trace.push((world.time_ns(), r.position_rad, r.velocity_rad_s, r.torque));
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
    let mut world = World::new(WorldConfig::default(), 7).unwrap();
    let target = mid_range();
    world.set_targets(&target);
    world.advance(2_000 * MS);
    let reading = world.hand();
    for j in 0..JOINTS {
        let error = (reading.position_rad[j] - target[j]).abs();
        assert!(error < 0.02, "{} is {error:.4} rad off its target", JOINT_SPECS[j].name);
        assert!(reading.velocity_rad_s[j].abs() < 0.05, "{} still moving", JOINT_SPECS[j].name);
        assert!(reading.torque[j].abs() <= JOINT_SPECS[j].torque_limit() + 1e-12);
    }
}

#[test]
fn targets_beyond_the_limits_are_clamped() {
    let mut world = World::new(WorldConfig::default(), 7).unwrap();
    let clamped = world.set_targets(&[5.0; JOINTS]);
    assert!(clamped.iter().zip(&JOINT_SPECS).all(|(t, s)| *t == s.upper_rad));
    world.advance(2_000 * MS);
    let reading = world.hand();
    for (j, spec) in JOINT_SPECS.iter().enumerate() {
        assert!(reading.position_rad[j] <= spec.upper_rad + 0.01, "{} past its limit", spec.name);
    }
    world.set_targets(&[-5.0; JOINTS]);
    world.advance(2_000 * MS);
    let reading = world.hand();
    for (j, spec) in JOINT_SPECS.iter().enumerate() {
        assert!(reading.position_rad[j] >= spec.lower_rad - 0.01, "{} past its limit", spec.name);
    }
}

#[test]
fn a_held_hand_stays_where_it_is() {
    let mut world = World::new(WorldConfig::default(), 7).unwrap();
    world.set_targets(&scripted_target(0));
    world.advance(300 * MS); // mid-motion
    world.hold();
    world.advance(300 * MS); // settle on the hold targets
    let before = world.hand().position_rad;
    world.advance(2_000 * MS);
    let after = world.hand().position_rad;
    for j in 0..JOINTS {
        assert!((after[j] - before[j]).abs() < 0.005, "{} drifted while held", JOINT_SPECS[j].name);
    }
}
