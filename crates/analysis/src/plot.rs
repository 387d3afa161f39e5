//! What the plots of `dataset inspect` and `analyze` share: one colour per sub-task, so a
//! sub-task looks the same in every picture.

use blindswitch_schemas::SubTask;
use plotters::style::RGBColor;

/// The sub-tasks in plotting order (their wire values).
pub const SUBTASKS: [SubTask; 5] =
    [SubTask::Grasp, SubTask::Open, SubTask::Retract, SubTask::Slide, SubTask::Done];

/// Light shades behind a time axis, one per sub-task.
pub const SHADES: [RGBColor; 5] = [
    RGBColor(225, 225, 225),
    RGBColor(200, 215, 250),
    RGBColor(250, 220, 190),
    RGBColor(200, 240, 200),
    RGBColor(225, 205, 240),
];

/// What each shade of [`SHADES`] stands for in a legend (in a recorded trial the last one
/// marks the time after the cap opened).
pub const SHADE_NAMES: [&str; 5] = ["grasp", "open", "retract", "slide", "done / after opening"];

/// Strong colours for points, one per sub-task.
pub const STRONG: [RGBColor; 5] = [
    RGBColor(120, 120, 120),
    RGBColor(40, 90, 220),
    RGBColor(230, 120, 20),
    RGBColor(30, 160, 60),
    RGBColor(140, 60, 190),
];

/// The colour index of a sub-task by its name in a manifest; an unknown name plots as `done`.
pub fn subtask_index(name: &str) -> usize {
    SUBTASKS.iter().position(|s| s.name() == name).unwrap_or(SubTask::Done as usize)
}
