//! The imperfect hand: its sensor's calibration offsets and noise have the configured
//! statistics, its gears have a dead band, and the perfect hand is what it always was.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]

use blindswitch_allegro::{JOINT_SPECS, RAD_PER_COUNT};
use blindswitch_drivers::{HandDevice, HandDriverConfig};
use blindswitch_schemas::layout::JOINTS;
use blindswitch_sim::{HandImperfections, Imperfections, Rig, World, WorldConfig};

const MS: u64 = 1_000_000;

fn hand(h: HandImperfections) -> Imperfections {
    Imperfections { hand: h, ..Imperfections::IDEAL }
}

fn mean_sd(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    (mean, (x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt())
}

#[test]
fn calibration_offsets_and_read_noise_have_the_configured_spread() {
    let im = hand(HandImperfections {
        calibration_offset_rad: 0.02,
        read_noise_rad: 0.01,
        quantize: true,
        ..HandImperfections::IDEAL
    });
    // Offsets: one draw per joint per trial seed, fixed within the trial.
    let mut offsets = Vec::new();
    for seed in 0..40 {
        let world = World::hand_alone(seed, &im).unwrap();
        offsets.extend(world.calibration_offsets());
    }
    let (mean, sd) = mean_sd(&offsets);
    assert!(mean.abs() < 0.004, "offset mean {mean}");
    assert!((sd - 0.02).abs() < 0.002, "offset sd {sd} of {} draws", offsets.len());
    // The same seed gives the same offsets; another seed others.
    let a = World::hand_alone(5, &im).unwrap().calibration_offsets();
    assert_eq!(a, World::hand_alone(5, &im).unwrap().calibration_offsets());
    assert_ne!(a, World::hand_alone(6, &im).unwrap().calibration_offsets());

    // Noise: repeated reads of a hand at rest scatter about motor angle + offset, in counts.
    let mut world = World::hand_alone(3, &im).unwrap();
    let motor = world.motor_positions();
    let offset = world.calibration_offsets();
    let mut noise = Vec::new();
    for _ in 0..500 {
        let read = world.read_joints().unwrap().position_rad;
        for j in 0..JOINTS {
            let counts = read[j] / RAD_PER_COUNT;
            assert!((counts - counts.round()).abs() < 1e-6, "joint {j} reads {} counts", counts);
            noise.push(read[j] - motor[j] - offset[j]);
        }
    }
    let (mean, sd) = mean_sd(&noise);
    assert!(mean.abs() < 0.001, "noise mean {mean}");
    assert!((sd - 0.01).abs() < 0.0005, "noise sd {sd}");
}

#[test]
fn the_perfect_hand_reads_its_exact_angles() {
    let mut world = World::new(3).unwrap();
    assert_eq!(world.read_joints().unwrap().position_rad, world.positions());
    assert_eq!(world.calibration_offsets(), [0.0; JOINTS]);
}

/// Commands `targets` every 100 ms for `ms` milliseconds (as a 10 Hz policy does).
fn hold(rig: &mut Rig, targets: [f64; JOINTS], ms: u64) {
    for _ in 0..ms / 100 {
        rig.set_targets(&targets);
        rig.advance(100 * MS).unwrap();
    }
}

#[test]
fn a_reversal_smaller_than_the_backlash_turns_the_motor_but_not_the_link() {
    // The middle finger's base joint turns about the vertical: gravity does not load it, so
    // its link stays wherever the motor last left it inside the play (the gears' friction
    // holds it there).
    const J: usize = 4;
    let backlash = 0.02;
    let im =
        hand(HandImperfections { backlash_rad: backlash, friction_nm: 0.005, ..HandImperfections::IDEAL });
    let world = World::hand_alone(1, &im).unwrap();
    let mut rig = Rig::new(world, WorldConfig::default(), HandDriverConfig::default());
    let mut targets: [f64; JOINTS] =
        std::array::from_fn(|j| 0.5 * (JOINT_SPECS[j].lower_rad + JOINT_SPECS[j].upper_rad));
    targets[J] = 0.2;
    hold(&mut rig, targets, 1500);
    let (link0, motor0) = (rig.world().positions()[J], rig.world().motor_positions()[J]);
    // The link rests against one face of the play: the side the motor last pushed it from
    // (after the step's overshoot, the way back).
    let gap = link0 - motor0;
    assert!((gap.abs() - 0.5 * backlash).abs() < 0.002, "link {link0} motor {motor0}: gap {gap}");
    let dir = gap.signum();

    // A reversal of 60% of the play, toward the link: the motor follows, the link stays.
    targets[J] = 0.2 + dir * 0.6 * backlash;
    hold(&mut rig, targets, 1500);
    let (link1, motor1) = (rig.world().positions()[J], rig.world().motor_positions()[J]);
    assert!((motor1 - motor0 - dir * 0.6 * backlash).abs() < 0.003, "motor moved {}", motor1 - motor0);
    assert!((link1 - link0).abs() < 0.1 * backlash, "link moved {} inside the dead band", link1 - link0);

    // Three times the play: the gears mesh on the other face and the link follows, at least
    // the motor's travel less the play, and never further than half the play from the motor.
    targets[J] = 0.2 + dir * 3.0 * backlash;
    hold(&mut rig, targets, 1500);
    let (link2, motor2) = (rig.world().positions()[J], rig.world().motor_positions()[J]);
    let moved = dir * (link2 - link0);
    assert!(moved > 1.9 * backlash && moved < 3.1 * backlash, "link moved {moved}");
    assert!((link2 - motor2).abs() <= 0.5 * backlash + 0.002, "link {link2} motor {motor2}");

    // Without backlash the same reversal moves the link with the motor.
    let mut stiff = Rig::new(World::new(1).unwrap(), WorldConfig::default(), HandDriverConfig::default());
    targets[J] = 0.2;
    hold(&mut stiff, targets, 1500);
    let before = stiff.world().positions()[J];
    targets[J] = 0.2 + 0.6 * backlash;
    hold(&mut stiff, targets, 1500);
    let after = stiff.world().positions()[J];
    assert!((after - before - 0.6 * backlash).abs() < 0.003, "perfect joint moved {}", after - before);
}

#[test]
fn a_bottle_fitted_on_the_nominal_hand_keeps_an_openable_window_with_backlash() {
    use blindswitch_sim::{Catalog, PositionFilter, Scene};
    let im = hand(HandImperfections {
        backlash_rad: 0.01,
        friction_nm: 0.01,
        damping_nm_s: 0.015,
        quantize: true,
        ..HandImperfections::IDEAL
    });
    let bottle = Catalog::embedded().get("trained-b").cloned().unwrap();
    let perfect = Scene::new(&bottle).unwrap();
    let nominal = Scene::for_hand(&bottle, &im, PositionFilter::Reference).unwrap();
    // The window is the hand's: centred on 0 again for this hand, still more than +-8 mm wide
    // (a soft gear mesh once shrank it to +-2 mm), and the cap sits a few mm elsewhere.
    let [lo, hi] = nominal.placement.window_m;
    assert!(hi > 0.008 && (lo + hi).abs() < 1e-9, "window {lo} .. {hi}");
    let moved = nominal.placement.cap_y_m - perfect.placement.cap_y_m;
    assert!(moved.abs() > 0.0005 && moved.abs() < 0.01, "cap moved {moved} m");
    // The perfect hand's scene is what Scene::new always gave.
    assert_eq!(
        Scene::for_hand(&bottle, &blindswitch_sim::Imperfections::IDEAL, PositionFilter::None).unwrap(),
        perfect
    );
}
