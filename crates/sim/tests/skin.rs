//! The simulated skin reads touch where there is touch, and only there.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]

use blindswitch_drivers::HandDriverConfig;
use blindswitch_schemas::layout::{PATCHES, SKIN, TACTILE_VALUES};
use blindswitch_sim::skin::REFRESH_FRAMES;
const NOISE_COUNTS: f64 = blindswitch_sim::SkinImperfections::IDEAL.noise_counts;
use blindswitch_sim::{Catalog, Rig, Scene, World, WorldConfig};

const MS: u64 = 1_000_000;

/// A full refresh of the skin: the newest value of every taxel.
fn full_frame(w: &mut Rig) -> [u16; TACTILE_VALUES] {
    let mut raw = [0; TACTILE_VALUES];
    let mut seen = [false; PATCHES];
    for _ in 0..REFRESH_FRAMES {
        w.advance(10 * MS).unwrap();
        let (values, fresh) = w.world_mut().tactile();
        raw = values;
        for p in 0..PATCHES {
            seen[p] |= fresh[p];
        }
    }
    assert!(seen.iter().all(|s| *s), "some patch never refreshed in {REFRESH_FRAMES} frames");
    raw
}

fn active_patches(w: &Rig, raw: &[u16; TACTILE_VALUES], threshold: f64) -> Vec<&'static str> {
    SKIN.iter()
        .filter(|p| {
            p.value_range().any(|v| (f64::from(raw[v]) - w.world().skin().baseline(v)).abs() > threshold)
        })
        .map(|p| p.name)
        .collect()
}

#[test]
fn without_contact_every_taxel_reads_its_baseline_within_noise() {
    let mut w = Rig::new(World::new(3).unwrap(), WorldConfig::default(), HandDriverConfig::default());
    w.advance(200 * MS).unwrap();
    let raw = full_frame(&mut w);
    assert!(active_patches(&w, &raw, 5.0 * NOISE_COUNTS).is_empty());
    assert!(raw.iter().all(|&v| v > 30_000), "baselines are about 32-37k counts");
}

#[test]
fn while_grasping_only_the_touching_patches_change() {
    let catalog = Catalog::embedded();
    let scene = Scene::new(catalog.get("trained-a").unwrap()).unwrap();
    let grasp = scene.placement.grasp_rad;
    let world = World::with_scene(scene, 0.0, 3).unwrap();
    let mut w = Rig::new(world, WorldConfig::default(), HandDriverConfig::default());
    w.advance(100 * MS).unwrap();
    let before = full_frame(&mut w);
    assert!(
        active_patches(&w, &before, 5.0 * NOISE_COUNTS)
            .iter()
            .all(|p| p.starts_with("thumb") || p.starts_with("palm")),
        "fingers off the bottle read touch: {:?}",
        active_patches(&w, &before, 5.0 * NOISE_COUNTS)
    );
    for _ in 0..8 {
        w.set_targets(&grasp);
        w.advance(100 * MS).unwrap();
    }
    w.set_targets(&grasp);
    let during = full_frame(&mut w);
    let active = active_patches(&w, &during, 8.0 * NOISE_COUNTS);
    for finger in ["index", "middle", "ring"] {
        assert!(
            active.iter().any(|p| p.starts_with(finger)),
            "{finger} touches the bottle but reads nothing: {active:?}"
        );
    }
    assert!(!active.iter().any(|p| p.starts_with("palm")), "the palm does not touch the bottle: {active:?}");
    // Pressing reads as a rise on z of the touching taxels.
    let z_rise = SKIN
        .iter()
        .filter(|p| p.name.starts_with("middle"))
        .flat_map(|p| p.value_range().skip(2).step_by(3))
        .map(|v| f64::from(during[v]) - w.world().skin().baseline(v))
        .fold(f64::MIN, f64::max);
    assert!(z_rise > 200.0, "largest z rise on the middle finger: {z_rise} counts");
}

#[test]
fn counts_stay_in_range_and_the_same_seed_gives_the_same_frames() {
    let run = |seed| {
        let catalog = Catalog::embedded();
        let scene = Scene::new(catalog.get("trained-b").unwrap()).unwrap();
        let grasp = scene.placement.grasp_rad;
        let world = World::with_scene(scene, 0.0, seed).unwrap();
        let mut w = Rig::new(world, WorldConfig::default(), HandDriverConfig::default());
        let mut frames = Vec::new();
        for i in 0..100 {
            if i % 10 == 0 {
                w.set_targets(&grasp);
            }
            w.advance(10 * MS).unwrap();
            frames.push(w.world_mut().tactile());
        }
        frames
    };
    let a = run(11);
    assert_eq!(a, run(11));
    assert_ne!(a, run(12), "another seed gives other noise");
    // u16 cannot leave 0..65535; what matters is that nothing saturates in a normal grasp.
    assert!(a.iter().all(|(raw, _)| raw.iter().all(|&v| v > 0 && v < 65_535)));
}
