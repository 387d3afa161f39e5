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
        };
        let grasp = teacher.placement.grasp_rad;
        let [ramp, settle] = GRASP_TICKS;
        teacher.plan(&[(grasp, ramp), (grasp, settle)]);
        teacher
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
            SubTask::Grasp | SubTask::Slide => self.open(),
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
        let swing =
            (seen.slide_offset_m.abs() / self.config.slide_m_per_rad).clamp(0.08, self.config.max_slide_rad);
        let sign = -seen.slide_offset_m.signum();
        self.direction = sign as i8;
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
