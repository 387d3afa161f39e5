//! Same seed, same streams: 10 s of sim time with the same scripted commands give the same
//! hand states and tactile frames, bit for bit, as world would publish them.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]

use blindswitch_drivers::HandDriverConfig;
use blindswitch_schemas::{HandState, TactileFrame};
use blindswitch_sim::{Catalog, Rig, Scene, World, WorldConfig};

use blindswitch_schemas::timing::{FRAME_NS, TICK_NS};

fn run(seed: u64) -> (Vec<HandState>, Vec<TactileFrame>) {
    let catalog = Catalog::embedded();
    let scene = Scene::new(catalog.get("trained-d").unwrap()).unwrap();
    let placement = scene.placement.clone();
    let world = World::with_scene(scene, 0.004, seed).unwrap();
    let mut rig = Rig::new(world, WorldConfig::default(), HandDriverConfig::default());
    // Grasp, slide out and back, flick: contact everywhere the skin can feel it.
    let mut script = vec![placement.grasp_rad; 10];
    script.extend([placement.with_base(0.2); 10]);
    script.extend([placement.grasp_rad; 10]);
    for key in placement.flick() {
        script.extend([key; 5]);
    }
    script.resize(100, placement.grasp_rad);
    let (mut states, mut frames) = (Vec::new(), Vec::new());
    for (tick, target) in script.iter().enumerate() {
        rig.set_targets(target);
        for _ in 0..10 {
            rig.advance(FRAME_NS).unwrap();
            states.push(rig.hand().unwrap().to_message());
            frames.push(rig.read_skin().unwrap());
        }
        assert_eq!(rig.time_ns(), (tick as u64 + 1) * TICK_NS);
    }
    (states, frames)
}

#[test]
fn two_runs_with_the_same_seed_give_identical_streams() {
    let (states_a, frames_a) = run(42);
    let (states_b, frames_b) = run(42);
    assert_eq!(states_a.len(), 1000, "10 s at 100 Hz");
    assert_eq!(frames_a.len(), 1000);
    for (a, b) in states_a.iter().zip(&states_b) {
        assert_eq!(a.stamp_ns, b.stamp_ns);
        assert_eq!(
            a.position_rad.map(f64::to_bits),
            b.position_rad.map(f64::to_bits),
            "at {} ns",
            a.stamp_ns
        );
        assert_eq!(a.velocity_rad_s.map(f64::to_bits), b.velocity_rad_s.map(f64::to_bits));
        assert_eq!(a.torque.map(f64::to_bits), b.torque.map(f64::to_bits));
    }
    assert_eq!(frames_a, frames_b);
}

#[test]
fn another_seed_changes_the_sensor_noise_only() {
    let (states_a, frames_a) = run(1);
    let (states_b, frames_b) = run(2);
    let positions = |s: &[HandState]| s.iter().map(|h| h.position_rad.map(f64::to_bits)).collect::<Vec<_>>();
    assert_eq!(positions(&states_a), positions(&states_b), "the physics does not depend on the seed");
    assert_ne!(frames_a, frames_b);
}

#[test]
fn a_reset_world_runs_exactly_like_a_new_one() {
    let catalog = Catalog::embedded();
    let scene = Scene::new(catalog.get("trained-a").unwrap()).unwrap();
    let grasp = scene.placement.grasp_rad;
    let run = |rig: &mut Rig| {
        let mut out = Vec::new();
        for _ in 0..20 {
            rig.set_targets(&grasp);
            for _ in 0..10 {
                rig.advance(FRAME_NS).unwrap();
                out.push(rig.hand().unwrap().position_rad.map(f64::to_bits));
            }
        }
        out
    };
    let mut fresh = Rig::new(
        World::with_scene(scene.clone(), 0.01, 4).unwrap(),
        WorldConfig::default(),
        HandDriverConfig::default(),
    );
    let mut used = Rig::new(
        World::with_scene(scene, -0.02, 9).unwrap(),
        WorldConfig::default(),
        HandDriverConfig::default(),
    );
    for _ in 0..13 {
        used.set_targets(&placement_flick_key(&used));
        used.advance(TICK_NS).unwrap();
    }
    used.reset(0.01, 4).unwrap();
    fresh.reset(0.01, 4).unwrap();
    assert_eq!(run(&mut fresh), run(&mut used));
}

fn placement_flick_key(rig: &Rig) -> [f64; 16] {
    rig.world().scene().unwrap().placement.flick()[3]
}
