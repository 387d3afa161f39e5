//! The bottle task is physical: the lid opens only when a flick meets its lip inside the
//! window, stays open, and the finger base joints slide the bottle both ways.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]

use blindswitch_drivers::HandDriverConfig;
use blindswitch_schemas::layout::JOINTS;
use blindswitch_sim::{Catalog, Rig, Scene, World, WorldConfig};

const MS: u64 = 1_000_000;

fn world(bottle: &str, offset_m: f64) -> Rig {
    world_of(&Catalog::embedded(), bottle, offset_m)
}

/// The first catalog's round bottles, which the ideal rig keeps.
fn cylinders() -> Catalog {
    Catalog::of_rig(Some(std::path::Path::new("cylinders"))).unwrap()
}

fn world_of(catalog: &Catalog, bottle: &str, offset_m: f64) -> Rig {
    let scene = Scene::new(catalog.get(bottle).unwrap()).unwrap();
    let world = World::with_scene(scene, offset_m, 7).unwrap();
    Rig::new(world, WorldConfig::default(), HandDriverConfig::default())
}

/// Moves the targets linearly to `to` over `ms` milliseconds of sim time, in 10 Hz commands.
fn ramp(w: &mut Rig, to: [f64; JOINTS], ms: u64) {
    let from = w.targets();
    let n = (ms / 100).max(1);
    for i in 1..=n {
        let a = i as f64 / n as f64;
        w.set_targets(&std::array::from_fn(|j| from[j] + a * (to[j] - from[j])));
        w.advance(100 * MS).unwrap();
    }
}

/// Keeps commanding the current targets for `ms` milliseconds.
fn dwell(w: &mut Rig, ms: u64) {
    let t = w.targets();
    ramp(w, t, ms);
}

fn grasp(w: &mut Rig) {
    let grasp = w.world().scene().unwrap().placement.grasp_rad;
    ramp(w, grasp, 500);
    dwell(w, 300);
}

fn flick(w: &mut Rig) {
    for key in w.world().scene().unwrap().placement.flick() {
        ramp(w, key, 300);
    }
}

#[test]
fn a_flick_opens_the_lid_at_an_aligned_offset_and_it_stays_open() {
    for bottle in ["trained-a", "untrained-e"] {
        let mut w = world(bottle, 0.0);
        grasp(&mut w);
        assert!(!w.world().bottle().unwrap().opened, "{bottle}: open before the flick");
        flick(&mut w);
        dwell(&mut w, 2_000);
        let state = w.world().bottle().unwrap();
        assert!(state.opened, "{bottle}: the aligned flick did not open the lid");
        assert!(state.lid_angle_rad > 1.5, "{bottle}: lid only at {} rad", state.lid_angle_rad);
        // Another flick and a grasp later it is still open.
        flick(&mut w);
        grasp(&mut w);
        assert!(w.world().bottle().unwrap().opened && w.world().bottle().unwrap().lid_angle_rad > 1.5);
    }
}

#[test]
fn a_flick_does_not_open_the_lid_at_a_misaligned_offset() {
    for offset in [-0.03, 0.03] {
        let mut w = world("trained-a", offset);
        grasp(&mut w);
        flick(&mut w);
        dwell(&mut w, 1_000);
        let state = w.world().bottle().unwrap();
        assert!(!state.opened, "opened at offset {offset}");
        assert!(state.lid_angle_rad < 0.05, "lid moved to {} at offset {offset}", state.lid_angle_rad);
    }
}

#[test]
fn the_finger_base_joints_slide_the_bottle_both_ways() {
    let mut w = world("trained-a", 0.0);
    grasp(&mut w);
    let placement = w.world().scene().unwrap().placement.clone();
    let start = w.world().bottle().unwrap().slide_offset_m;
    ramp(&mut w, placement.with_base(0.25), 1_000);
    let out = w.world().bottle().unwrap().slide_offset_m;
    assert!(out - start > 0.01, "+0.25 rad on the base joints moved the bottle {} m", out - start);
    ramp(&mut w, placement.with_base(0.0), 1_000);
    let back = w.world().bottle().unwrap().slide_offset_m;
    assert!((back - start).abs() < 0.003, "reversing left it {} m away", back - start);
    ramp(&mut w, placement.with_base(-0.25), 1_000);
    let other = w.world().bottle().unwrap().slide_offset_m;
    assert!(start - other > 0.01, "-0.25 rad moved it {} m", other - start);
}

#[test]
fn reset_puts_the_bottle_where_asked_with_the_lid_closed() {
    let mut w = world("trained-b", 0.0);
    grasp(&mut w);
    flick(&mut w);
    dwell(&mut w, 500);
    assert!(w.world().bottle().unwrap().opened);
    w.reset(-0.02, 7).unwrap();
    let state = w.world().bottle().unwrap();
    assert_eq!(w.time_ns(), 0);
    assert_eq!(state.slide_offset_m, -0.02);
    assert_eq!(state.lid_angle_rad, 0.0);
    assert!(!state.opened);
    assert!(w.reset(0.2, 7).is_err(), "an offset beyond the slide is refused");
}

#[test]
fn the_same_script_gives_the_same_bottle_motion_bit_for_bit() {
    let run = || {
        let mut w = world("trained-c", 0.004);
        grasp(&mut w);
        flick(&mut w);
        let s = w.world().bottle().unwrap();
        (
            s.slide_offset_m.to_bits(),
            s.roll_rad.to_bits(),
            s.lid_angle_rad.to_bits(),
            w.hand().unwrap().torque.map(f64::to_bits),
        )
    };
    assert_eq!(run(), run());
}

/// One opening attempt as the teacher makes it (grasp, sweep, the pass from beyond the lip,
/// return, rest), with the sweep ending at thumb abduction `sweep_to_rad` (the teacher's is
/// `FLICK_TO_RAD`; a larger one falls short, as a learned copy of the flick can), then a full
/// refresh of the skin without moving: whether the lid opened, and the thumb's normal force
/// there in newtons (z counts above baseline over the thumb's taxels, at 1200 counts/N).
fn attempt_and_feel(catalog: &Catalog, bottle: &str, offset_m: f64, sweep_to_rad: f64) -> (bool, f64) {
    use blindswitch_schemas::layout::{AXES, SKIN};
    use blindswitch_sim::skin::REFRESH_FRAMES;
    const COUNTS_PER_N_NORMAL: f64 = blindswitch_sim::SkinImperfections::IDEAL.counts_per_n[2];
    let mut w = world_of(catalog, bottle, offset_m);
    let p = w.world().scene().unwrap().placement.clone();
    grasp(&mut w);
    for (k, (mut key, ticks)) in p.attempt().into_iter().enumerate() {
        // Steps 3 and 4 are the sweep's end and the hold there.
        if k == 3 || k == 4 {
            key[12] = sweep_to_rad;
        }
        ramp(&mut w, key, 100 * u64::from(ticks));
    }
    let mut raw = w.world_mut().tactile().0;
    for _ in 1..REFRESH_FRAMES {
        raw = w.world_mut().tactile().0;
    }
    let skin = w.world().skin();
    let counts: f64 = SKIN
        .iter()
        .filter(|p| p.is_thumb())
        .flat_map(|p| p.value_range().step_by(AXES))
        .map(|v| (f64::from(raw[v + 2]) - skin.baseline(v + 2)).max(0.0))
        .sum();
    (w.world().bottle().unwrap().opened, counts / COUNTS_PER_N_NORMAL)
}

#[test]
fn where_an_attempt_ends_the_thumb_rests_on_a_shut_lid_however_the_flick_failed_and_is_free_once_it_opened() {
    use blindswitch_sim::scene::FLICK_TO_RAD;
    let round = cylinders();
    for bottle in ["trained-a", "untrained-e", "untrained-h"] {
        let window = Scene::new(round.get(bottle).unwrap()).unwrap().placement.window_m;
        let (opened, free) = attempt_and_feel(&round, bottle, 0.0, FLICK_TO_RAD);
        assert!(opened, "{bottle}: the aligned attempt did not open the lid");
        // 62 taxels of noise (10 counts sd) read about 0.2 N in this sum.
        assert!(free < 0.4, "{bottle}: {free:.2} N on the thumb after the lid opened");
        // Bottle too far in: the sweep starts beyond the lip.
        let (opened, inward) = attempt_and_feel(&round, bottle, window[0] - 0.008, FLICK_TO_RAD);
        assert!(!opened && inward > 1.5, "{bottle}: near miss inward: opened {opened}, {inward:.2} N");
        // Bottle too far out: the sweep cannot push the lip past its detent.
        let (opened, outward) = attempt_and_feel(&round, bottle, window[1] + 0.008, FLICK_TO_RAD);
        assert!(!opened && outward > 1.5, "{bottle}: near miss outward: opened {opened}, {outward:.2} N");
        // Inside the window, a sweep that stops 0.12 rad short pushes the lip only part way:
        // the lid springs back shut, and the thumb coming back from beyond the lip meets it.
        let (opened, short) = attempt_and_feel(&round, bottle, 0.8 * window[1], FLICK_TO_RAD + 0.12);
        assert!(!opened && short > 1.5, "{bottle}: short flick in the window: opened {opened}, {short:.2} N");
    }
}

/// The same cue on the bottles of other shapes, caps and materials (a box with a narrow cap,
/// a tapered soft oval, a tapered box, a tall oval with a sprung hinge), within the offsets
/// the protocols use: past a window's outer edge by more than the protocols go, a wide box's
/// lip lies beyond where the confirming return rises, and the shut lid is not felt
/// (docs/objects.md).
#[test]
fn the_touch_tells_an_open_lid_from_a_shut_one_on_every_shape() {
    use blindswitch_sim::scene::FLICK_TO_RAD;
    let catalog = Catalog::embedded();
    for bottle in ["trained-b", "trained-c", "untrained-e", "untrained-f", "untrained-h", "untrained-i"] {
        let window = Scene::new(catalog.get(bottle).unwrap()).unwrap().placement.window_m;
        let (opened, free) = attempt_and_feel(&catalog, bottle, 0.0, FLICK_TO_RAD);
        assert!(opened && free < 0.4, "{bottle}: aligned: opened {opened}, {free:.2} N on the thumb");
        let (opened, inward) = attempt_and_feel(&catalog, bottle, window[0] - 0.008, FLICK_TO_RAD);
        assert!(!opened && inward > 1.5, "{bottle}: near miss inward: opened {opened}, {inward:.2} N");
        let (opened, short) = attempt_and_feel(&catalog, bottle, 0.8 * window[1], FLICK_TO_RAD + 0.12);
        assert!(!opened && short > 1.5, "{bottle}: short flick in the window: opened {opened}, {short:.2} N");
    }
}

#[test]
fn the_openable_window_is_narrow_and_centred() {
    for b in Catalog::embedded().set(true).chain(Catalog::embedded().set(false)) {
        let w = Scene::new(b).unwrap().placement.window_m;
        assert!((w[0] + w[1]).abs() < 1e-3, "{}: window {w:?} not centred", b.name);
        assert!((0.006..0.02).contains(&w[1]), "{}: window +-{} m", b.name, w[1]);
    }
}

/// A body that is not a plain cylinder is a convex mesh whose vertices lie where the catalog's
/// sizes say: the cap end at the cap, the base a body length in and `taper` times larger, a
/// box as wide as its half width.
#[test]
fn a_mesh_bottle_has_the_catalogs_shape_where_the_placement_puts_it() {
    use mujoco_rs::prelude::*;
    for name in ["trained-b", "trained-c", "trained-d", "untrained-h"] {
        let bottle = Catalog::embedded().get(name).unwrap().clone();
        assert!(!bottle.is_plain_cylinder(), "{name}");
        let w = world(name, 0.0);
        let (model, data) = (w.world().model(), w.world().data());
        let p = &w.world().scene().unwrap().placement;
        let g = model.name_to_id(MjtObjBase::mjOBJ_GEOM, "bottle").unwrap();
        assert_eq!(model.geom_type()[g], MjtGeomBase::mjGEOM_MESH, "{name}");
        let mesh = model.geom_dataid()[g] as usize;
        let (from, n) = (model.mesh_vertadr()[mesh] as usize, model.mesh_vertnum()[mesh] as usize);
        let (pos, mat) = (data.geom_xpos()[g], data.geom_xmat()[g]);
        // Palm frame: the world's, lowered by the palm's height.
        let verts: Vec<[f64; 3]> = model.mesh_vert()[from..from + n]
            .iter()
            .map(|v| {
                let v = v.map(f64::from);
                std::array::from_fn(|i| {
                    pos[i] + mat[3 * i] * v[0] + mat[3 * i + 1] * v[1] + mat[3 * i + 2] * v[2]
                        - if i == 2 { blindswitch_sim::mjcf::PALM_HEIGHT_M } else { 0.0 }
                })
            })
            .collect();
        let max = |i: usize| verts.iter().map(|v| v[i]).fold(f64::NEG_INFINITY, f64::max);
        let near = |a: f64, b: f64| (a - b).abs() < 2e-4;
        let cap_y = max(1);
        assert!(near(cap_y, p.cap_y_m), "{name}: cap end at y {cap_y}, placed at {}", p.cap_y_m);
        let base_y = verts.iter().map(|v| v[1]).fold(f64::INFINITY, f64::min);
        assert!(near(cap_y - base_y, bottle.length_m), "{name}: length {}", cap_y - base_y);
        let bottom_at =
            |y: f64| verts.iter().filter(|v| near(v[1], y)).map(|v| v[2]).fold(f64::INFINITY, f64::min);
        let [axis_x, axis_z] = p.axis_xz_m;
        let (cap, base) = (axis_z - bottom_at(cap_y), axis_z - bottom_at(base_y));
        assert!(near(cap, bottle.radius_m), "{name}: cap end {cap} m below the axis");
        assert!(near(base, bottle.taper * bottle.radius_m), "{name}: base {base} m below the axis");
        let across = verts.iter().filter(|v| near(v[1], cap_y)).map(|v| v[0] - axis_x).fold(0.0, f64::max);
        assert!(near(across, bottle.half_width()), "{name}: {across} m across, not {}", bottle.half_width());
    }
}
