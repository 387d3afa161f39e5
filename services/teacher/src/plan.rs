//! The motion flow as a plan of key postures, one decision at each sub-task's end.
//!
//! Every sub-task is a list of key postures, each reached by a linear ramp over a number of
//! 10 Hz ticks. A sub-task starts where the previous one ended (the loop constraint of the
//! model relies on it), and the grasp posture is the hinge between them: grasp, open, retract
//! and slide all begin or end there.

use std::collections::VecDeque;

use blindswitch_schemas::layout::JOINTS;
use blindswitch_schemas::SubTask;
use blindswitch_sim::scene::{FLICK_CONFIRM, GRASP_TICKS, RETRACT_TICKS};
use blindswitch_sim::{pre_grasp, Placement};

/// How the teacher decides.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TeacherConfig {
    /// Slide offsets closer to the window centre than this need no slide, in metres.
    pub aligned_m: f64,
    /// Bottle travel per radian of the finger base joints while grasping, in metres
    /// (measured in sim: 0.25 rad moves it about 16.5 mm).
    pub slide_m_per_rad: f64,
    /// Largest base-joint swing of one slide, in radians.
    pub max_slide_rad: f64,
    /// Opening tries before the teacher gives up.
    pub max_attempts: u32,
    /// Ticks the hand holds still after the cap opened, before the demonstration ends: 6 s,
    /// longer than a trial watches the hand after opening (5 s), so stopping is shown for
    /// as long as it is judged.
    pub hold_ticks: u32,
    /// After a slide that left the bottle further than `aligned_m` from the window centre,
    /// slide again (up to [`SLIDES_IN_A_ROW`] in a row) rather than flick. Off, every slide is
    /// followed by a flick: where a flick shoves a far bottle to the end of its slide and one
    /// slide brings it back no further than it began, the teacher then gains only what the
    /// shove loses, which on a hand with backlash is about nothing (docs/imperfect.md).
    pub slide_until_aligned: bool,
}

/// Most slides the teacher makes in a row with `slide_until_aligned`.
pub const SLIDES_IN_A_ROW: u32 = 3;

/// The smallest swing of the base joints in a slide, in radians (about 5 mm of travel).
const MIN_SLIDE_RAD: f64 = 0.08;

impl Default for TeacherConfig {
    fn default() -> Self {
        Self {
            aligned_m: 0.004,
            slide_m_per_rad: 0.066,
            max_slide_rad: 0.3,
            max_attempts: 8,
            hold_ticks: 60,
            slide_until_aligned: false,
        }
    }
}

/// What the teacher commands at one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// Joint targets, in radians.
    pub target_rad: [f64; JOINTS],
    /// The sub-task under way.
    pub subtask: SubTask,
    /// Opening tries so far.
    pub attempt: u32,
    /// Slide direction: -1, +1, or 0.
    pub direction: i8,
    /// True once the demonstration is over (the cap open and held, or the teacher gave up).
    pub finished: bool,
}

/// What the teacher may know of the world (it alone reads `WorldState`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Observation {
    /// Bottle position relative to the window centre, in metres.
    pub slide_offset_m: f64,
    /// True once the lid is open.
    pub opened: bool,
}

/// The scripted teacher of one demonstration.
#[derive(Debug, Clone)]
pub struct Teacher {
    placement: Placement,
    config: TeacherConfig,
    subtask: SubTask,
    attempt: u32,
    direction: i8,
    /// Remaining ticks of the sub-task: each the target of one tick.
    ticks: VecDeque<[f64; JOINTS]>,
    last: [f64; JOINTS],
    finished: bool,
    /// Slides since the last flick.
    slides_in_row: u32,
    /// Where the teacher reckons the bottle is, in metres from the window centre, on a rig
    /// where it cannot see it: the marker the operator placed it on, moved by each slide's
    /// swing. `None`: the offset comes with each [`Observation`].
    reckoned_m: Option<f64>,
    /// Direction of the last slide (-1, +1; 0 before the first).
    last_slide: i8,
}

impl Teacher {
    /// A teacher starting from the pre-grasp posture a reset leaves the hand in.
    pub fn new(placement: Placement, config: TeacherConfig) -> Self {
        let start = pre_grasp(&placement);
        let mut teacher = Self {
            placement,
            config,
            subtask: SubTask::Grasp,
            attempt: 0,
            direction: 0,
            ticks: VecDeque::new(),
            last: start,
            finished: false,
            slides_in_row: 0,
            reckoned_m: None,
            last_slide: 0,
        };
        let grasp = teacher.placement.grasp_rad;
        let [ramp, settle] = GRASP_TICKS;
        teacher.plan(&[(grasp, ramp), (grasp, settle)]);
        teacher
    }

    /// A teacher that cannot see the bottle: it starts from the placement's `offset_m` (the
    /// operator's marker) and moves its own estimate by each slide, ignoring the offset of
    /// every [`Observation`], as the paper's programmed motion flow branches on the side of
    /// the window the bottle was placed on. Whether the cap opened still comes with the
    /// observation: the operator's word.
    ///
    /// Two branches differ from the seeing teacher's, because it cannot see what a flick does
    /// to a far bottle (shoves it to the end of its slide, docs/imperfect.md): a bottle placed
    /// off the window is slid toward it before the first flick, and a flick that fails where
    /// the estimate says the bottle is centred is followed by the smallest slide onward in
    /// the last slide's direction (its slides fell short), not by the same flick again.
    pub fn reckoning_from(mut self, offset_m: f64) -> Self {
        self.reckoned_m = Some(offset_m);
        self
    }

    /// True when the opening attempt's motion is over and the next step depends on whether
    /// the cap opened: a teacher that learns it from an operator waits here for the answer.
    pub fn awaiting_verdict(&self) -> bool {
        self.ticks.is_empty() && self.subtask == SubTask::Open
    }

    /// The targets of the last tick: where the hand holds while the teacher waits.
    pub fn last_target(&self) -> [f64; JOINTS] {
        self.last
    }

    /// Opening tries so far.
    pub fn attempt(&self) -> u32 {
        self.attempt
    }

    /// Where the teacher reckons the bottle is (see [`Teacher::reckoning_from`]).
    pub fn reckoned_offset_m(&self) -> Option<f64> {
        self.reckoned_m
    }

    /// Queues ramps from the last target through each key posture over its number of ticks.
    fn plan(&mut self, keys: &[([f64; JOINTS], u32)]) {
        let mut from = self.ticks.back().copied().unwrap_or(self.last);
        for (to, n) in keys {
            for i in 1..=*n {
                let a = f64::from(i) / f64::from(*n);
                self.ticks.push_back(std::array::from_fn(|j| from[j] + a * (to[j] - from[j])));
            }
            from = *to;
        }
    }

    /// The targets of the next tick, deciding the next sub-task when one ends.
    pub fn tick(&mut self, seen: &Observation) -> Step {
        if self.ticks.is_empty() {
            self.decide(seen);
        }
        if let Some(target) = self.ticks.pop_front() {
            self.last = target;
        }
        Step {
            target_rad: self.last,
            subtask: self.subtask,
            attempt: self.attempt,
            direction: self.direction,
            finished: self.finished,
        }
    }

    fn decide(&mut self, seen: &Observation) {
        let seen = &Observation { slide_offset_m: self.reckoned_m.unwrap_or(seen.slide_offset_m), ..*seen };
        let p = self.placement.clone();
        let flick = p.flick();
        match self.subtask {
            SubTask::Done => {
                // Holding until told to stop; the demonstration is over.
                self.finished = true;
                self.ticks.push_back(self.last);
            }
            SubTask::Open if seen.opened => {
                // Stop at once and hold where the hand is.
                self.subtask = SubTask::Done;
                self.direction = 0;
                for _ in 0..self.config.hold_ticks {
                    self.ticks.push_back(self.last);
                }
            }
            SubTask::Open => {
                self.subtask = SubTask::Retract;
                let [a, b, c, d] = RETRACT_TICKS;
                // After the confirming return: drop the thumb, park it, back to the grasp.
                let k = FLICK_CONFIRM;
                self.plan(&[(flick[k + 1], a), (flick[k + 2], b), (flick[k + 3], c), (p.grasp_rad, d)]);
            }
            _ if self.attempt >= self.config.max_attempts => {
                self.subtask = SubTask::Done;
                self.finished = true;
                self.ticks.push_back(self.last);
            }
            SubTask::Slide
                if self.config.slide_until_aligned
                    && seen.slide_offset_m.abs() > self.config.aligned_m
                    && self.slides_in_row < SLIDES_IN_A_ROW =>
            {
                self.slide(seen)
            }
            SubTask::Grasp if self.reckoned_m.is_some_and(|r| r.abs() > self.config.aligned_m) => {
                self.slide(seen)
            }
            SubTask::Grasp | SubTask::Slide => self.open(),
            SubTask::Retract if self.reckoned_m.is_some_and(|r| r.abs() <= self.config.aligned_m) => {
                let onward = if self.last_slide != 0 { self.last_slide } else { -1 };
                let step = -f64::from(onward) * MIN_SLIDE_RAD * self.config.slide_m_per_rad;
                self.reckoned_m = Some(step);
                self.slide(&Observation { slide_offset_m: step, ..*seen })
            }
            SubTask::Retract if seen.slide_offset_m.abs() <= self.config.aligned_m => self.open(),
            SubTask::Retract => self.slide(seen),
        }
    }

    /// Slides the bottle toward the window centre by the offset seen.
    fn slide(&mut self, seen: &Observation) {
        let p = self.placement.clone();
        self.slides_in_row += 1;
        self.subtask = SubTask::Slide;
        // The bottle moves with the base joints: turn them against the offset while grasping,
        // lift the fingers, turn back, grasp again.
        let swing = (seen.slide_offset_m.abs() / self.config.slide_m_per_rad)
            .clamp(MIN_SLIDE_RAD, self.config.max_slide_rad);
        let sign = -seen.slide_offset_m.signum();
        self.direction = sign as i8;
        self.last_slide = self.direction;
        if let Some(r) = self.reckoned_m.as_mut() {
            *r += sign * swing * self.config.slide_m_per_rad;
        }
        let j0 = sign * swing;
        let mut lifted_out = pre_grasp(&p);
        let mut lifted_back = pre_grasp(&p);
        for f in 0..3 {
            lifted_out[4 * f] = j0;
            lifted_back[4 * f] = 0.0;
        }
        self.plan(&[
            (p.with_base(j0), 6),
            (lifted_out, 3),
            (lifted_back, 4),
            (p.grasp_rad, 4),
            (p.grasp_rad, 2),
        ]);
    }

    fn open(&mut self) {
        let p = self.placement.clone();
        self.slides_in_row = 0;
        self.subtask = SubTask::Open;
        self.direction = 0;
        self.attempt += 1;
        // The sweep, then from beyond the lip back inward to feel for it; the attempt ends
        // resting there.
        self.plan(&p.attempt());
    }

    /// The sub-task under way.
    pub fn subtask(&self) -> SubTask {
        self.subtask
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use blindswitch_sim::{Catalog, Scene};

    /// Runs the flow to its next decision (the tick its sub-task changes) with `seen`.
    fn until_change(t: &mut Teacher, seen: &Observation) -> SubTask {
        let from = t.subtask();
        for _ in 0..400 {
            let step = t.tick(seen);
            if step.subtask != from {
                return step.subtask;
            }
        }
        panic!("no decision in 400 ticks");
    }

    #[test]
    fn a_reckoning_teacher_slides_from_the_marker_before_flicking_and_steps_on_after_a_miss() {
        let scene = Scene::new(Catalog::embedded().get("trained-a").unwrap()).unwrap();
        let config = TeacherConfig { slide_until_aligned: true, ..TeacherConfig::default() };
        let mut t = Teacher::new(scene.placement.clone(), config).reckoning_from(0.012);
        // What the observation says of the offset is ignored: only the operator's marker counts.
        let blind = Observation { slide_offset_m: -0.04, opened: false };
        assert_eq!(until_change(&mut t, &blind), SubTask::Slide, "placed 12 mm off: slide first");
        assert_eq!(t.tick(&blind).direction, -1, "toward the window, from the marker's side");
        assert!(t.reckoned_offset_m().unwrap().abs() < 1e-9, "one slide reckoned to cover 12 mm");
        assert_eq!(until_change(&mut t, &blind), SubTask::Open);
        assert!(t.awaiting_verdict() || t.subtask() == SubTask::Open);
        // The cap stays shut where the teacher reckons the bottle centred: the smallest slide on.
        assert_eq!(until_change(&mut t, &blind), SubTask::Retract);
        assert_eq!(until_change(&mut t, &blind), SubTask::Slide);
        assert_eq!(t.tick(&blind).direction, -1, "onward, in the last slide's direction");
        // The operator's `opened` ends it at the next decision.
        assert_eq!(until_change(&mut t, &blind), SubTask::Open);
        assert_eq!(until_change(&mut t, &Observation { opened: true, ..blind }), SubTask::Done);
        assert_eq!(t.attempt(), 2);
    }
}
