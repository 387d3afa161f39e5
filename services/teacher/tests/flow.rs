//! The motion flow on the simulated rig: from every start position of a small set it opens the
//! cap, sliding the bottle both ways where it must, and its sub-task labels match the motion.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]

use blindswitch_drivers::HandDriverConfig;
use blindswitch_schemas::SubTask;
use blindswitch_sim::{Catalog, Rig, Scene, World, WorldConfig};
use blindswitch_teacher::{Observation, Teacher, TeacherConfig};

use blindswitch_schemas::timing::TICK_NS;

struct Tick {
    subtask: SubTask,
    direction: i8,
    slide_offset_m: f64,
    thumb_j0: f64,
}

fn demonstrate(bottle: &str, offset: f64) -> (Vec<Tick>, bool, f64) {
    let catalog = Catalog::embedded();
    let scene = Scene::new(catalog.get(bottle).unwrap()).unwrap();
    let mut teacher = Teacher::new(scene.placement.clone(), TeacherConfig::default());
    let world = World::with_scene(scene, offset, 1).unwrap();
    let mut rig = Rig::new(world, WorldConfig::default(), HandDriverConfig::default());
    let mut ticks = Vec::new();
    while rig.time_ns() < 90_000_000_000 {
        let b = rig.world().bottle().unwrap();
        let step = teacher.tick(&Observation { slide_offset_m: b.slide_offset_m, opened: b.opened });
        if step.finished {
            break;
        }
        ticks.push(Tick {
            subtask: step.subtask,
            direction: step.direction,
            slide_offset_m: b.slide_offset_m,
            thumb_j0: rig.hand().map_or(0.0, |h| h.position_rad[12]),
        });
        rig.set_targets(&step.target_rad);
        rig.advance(TICK_NS).unwrap();
    }
    let speed = rig.hand().unwrap().velocity_rad_s.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    (ticks, rig.world().bottle().unwrap().opened, speed)
}

/// Runs of the same sub-task, as (sub-task, first tick, last tick).
fn segments(ticks: &[Tick]) -> Vec<(SubTask, usize, usize)> {
    let mut out: Vec<(SubTask, usize, usize)> = Vec::new();
    for (i, t) in ticks.iter().enumerate() {
        match out.last_mut() {
            Some(s) if s.0 == t.subtask => s.2 = i,
            _ => out.push((t.subtask, i, i)),
        }
    }
    out
}

#[test]
fn the_teacher_opens_the_cap_from_every_start_and_slides_both_ways() {
    let mut directions = Vec::new();
    for offset in [-0.03, 0.0, 0.03] {
        let (ticks, opened, speed) = demonstrate("trained-a", offset);
        let segs = segments(&ticks);
        assert!(
            opened,
            "offset {offset}: not opened; segments {:?}",
            segs.iter().map(|s| s.0).collect::<Vec<_>>()
        );
        assert!(speed < 0.05, "offset {offset}: the hand is not at rest at the end ({speed} rad/s)");
        assert_eq!(segs.first().unwrap().0, SubTask::Grasp);
        assert_eq!(segs.last().unwrap().0, SubTask::Done);
        for (subtask, first, last) in &segs {
            match subtask {
                SubTask::Slide => {
                    let d = ticks[*first].direction;
                    let moved = ticks[*last].slide_offset_m - ticks[*first].slide_offset_m;
                    assert!(
                        moved * f64::from(d) > 0.005,
                        "offset {offset}: a slide labelled {d} moved the bottle {moved} m"
                    );
                    directions.push(d);
                }
                SubTask::Open => {
                    // Out along the bottle (abduction down), on out beyond the lip, then back
                    // inward to feel for it: the attempt ends there.
                    let span = &ticks[*first..=*last];
                    let outmost = span.iter().map(|t| t.thumb_j0).fold(f64::INFINITY, f64::min);
                    let swept = ticks[*first].thumb_j0 - outmost;
                    assert!(swept > 0.5, "offset {offset}: an opening try swept the thumb only {swept} rad");
                    // (0.1-0.2 rad where a shut lip beyond the window stops it on the way back,
                    // about 0.8 after an opening)
                    let back = ticks[*last].thumb_j0 - outmost;
                    assert!(back > 0.1, "offset {offset}: the thumb came back only {back} rad");
                }
                _ => {}
            }
        }
        if offset == 0.0 {
            assert!(!segs.iter().any(|s| s.0 == SubTask::Slide), "an aligned bottle needs no slide");
        }
    }
    assert!(directions.contains(&1) && directions.contains(&-1), "slide directions seen: {directions:?}");
}

/// Runs the teacher on the `sim` rig (its hand with backlash, friction and sensor offsets, its
/// windows fitted on that hand, its teacher settings) with `bottle` at `offset_m`, for at most
/// 90 s of sim time; the bottle's final state and the sub-tasks in order.
fn teach_on_the_sim_rig(bottle: &str, offset_m: f64) -> (bool, Vec<SubTask>) {
    use blindswitch_bus::RigProfile;
    use blindswitch_sim::HandBuild;
    use blindswitch_teacher::TeacherSettings;

    let profile = RigProfile::load("sim").unwrap();
    let build: HandBuild = profile.section("world").unwrap();
    let settings: TeacherSettings = profile.section("teacher").unwrap();
    assert!(settings.slide_until_aligned);
    let im = build.imperfections().unwrap();
    let scene =
        Scene::for_hand(Catalog::embedded().get(bottle).unwrap(), &im, build.position_filter).unwrap();
    let mut teacher = Teacher::new(scene.placement.clone(), settings.config());
    let world = World::with_imperfections(scene, offset_m, 1, &im).unwrap();
    let driver = HandDriverConfig { position_filter: build.position_filter, ..HandDriverConfig::default() };
    let mut rig = Rig::new(world, WorldConfig::default(), driver);
    let mut subtasks: Vec<SubTask> = Vec::new();
    while rig.time_ns() < 90_000_000_000 {
        let b = rig.world().bottle().unwrap();
        let step = teacher.tick(&Observation { slide_offset_m: b.slide_offset_m, opened: b.opened });
        if step.finished {
            break;
        }
        if subtasks.last() != Some(&step.subtask) {
            subtasks.push(step.subtask);
        }
        rig.set_targets(&step.target_rad);
        rig.advance(TICK_NS).unwrap();
    }
    (rig.world().bottle().unwrap().opened, subtasks)
}

/// On the nominal rig a flick at -30 mm shoves the bottle to the end of its slide; sliding
/// until aligned, the teacher still opens the cap (with one slide between flicks it gave up
/// there after 8 attempts: docs/imperfect.md).
#[test]
fn on_the_nominal_rig_the_teacher_slides_until_aligned_and_opens_from_far_out() {
    let (opened, subtasks) = teach_on_the_sim_rig("trained-a", -0.03);
    assert!(opened, "not opened: {subtasks:?}");
    assert!(subtasks.contains(&SubTask::Slide), "{subtasks:?}");
}

/// A rectangular bottle (sharp edges under the fingers) beyond its window and a tapered oval
/// soft one load, and the teacher opens both.
#[test]
fn the_teacher_opens_a_box_bottle_and_a_tapered_oval_one() {
    for (bottle, offset_m) in [("trained-c", 0.0225), ("untrained-f", -0.015)] {
        let (opened, subtasks) = teach_on_the_sim_rig(bottle, offset_m);
        assert!(opened, "{bottle} at {offset_m} m not opened: {subtasks:?}");
    }
}
