//! What a model attends to (the paper's Fig. 7): its four attention weights over a
//! demonstration, run teacher-forced as in training, or over a recorded closed-loop trial,
//! sub-tasks shaded behind them; and, in a trial, the thumb-tactile weight in the second after
//! each opening attempt.

use std::path::{Path, PathBuf};

use blindswitch_dataset::Dataset;
use blindswitch_model::Model;
use blindswitch_schemas::layout::TACTILE_VALUES;
use blindswitch_schemas::{
    decode, CommandMode, HandCommand, PolicyOutput, TactileFrame, TrialEvent, TrialEventKind, WorldState,
};
use plotters::prelude::*;

use crate::error::{AnalysisError, DrawError};
use crate::plot::{subtask_index, SHADES, SHADE_NAMES};
use crate::run_split;

/// Each modality's name and colour in the plots.
const MODALITIES: [(&str, RGBColor); 4] = [
    ("whole tactile", RGBColor(200, 30, 30)),
    ("thumb tactile", RGBColor(230, 140, 0)),
    ("joints", RGBColor(30, 90, 200)),
    ("torques", RGBColor(20, 150, 80)),
];

fn modality_slot(m: blindswitch_inputs::Modality) -> usize {
    match m {
        blindswitch_inputs::Modality::TactileWhole => 0,
        blindswitch_inputs::Modality::TactileThumb => 1,
        blindswitch_inputs::Modality::Joints => 2,
        blindswitch_inputs::Modality::Torques => 3,
    }
}

/// A plot of attention weights against time that was written.
#[derive(Debug, Clone, PartialEq)]
pub struct Plotted {
    /// The PNG.
    pub png: PathBuf,
    /// Its title.
    pub title: String,
    /// Ticks on its time axis.
    pub ticks: usize,
    /// Its time axis' length, seconds.
    pub seconds: f64,
}

/// [`of_demo`]'s plot and what it was of.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoAttention {
    /// The plot.
    pub plot: Plotted,
    /// The model's name.
    pub model: String,
    /// The demonstration's name.
    pub demo: String,
    /// Its length in ticks.
    pub ticks: usize,
}

/// Plots the attention of the model at `model_path` over demonstration `index` of the
/// validation split of the dataset in `dataset` (sub-tasks shaded as labelled).
pub fn of_demo(
    model_path: &Path,
    dataset: &Path,
    index: usize,
    png: &Path,
) -> Result<DemoAttention, AnalysisError> {
    let model = Model::load(model_path)?;
    if !model.meta.lstm.attention {
        return Err(AnalysisError::NoAttention {
            path: model_path.to_owned(),
            variant: model.meta.variant.clone(),
        });
    }
    let data = Dataset::open(dataset)?;
    let split = &data.val;
    let entry = split.split.demos.get(index).ok_or(AnalysisError::NoSuchDemo { index, n: split.n })?;
    let (_, alpha) = run_split(&model, split);
    let m_n = model.meta.lstm.modalities.len();
    let len = entry.length;
    let series: Vec<Vec<f32>> =
        (0..m_n).map(|m| (0..len).map(|t| alpha[(t * split.n + index) * m_n + m]).collect()).collect();
    let shading: Vec<(usize, usize, usize)> =
        entry.segments.iter().map(|s| (s.start, s.end + 1, subtask_index(&s.subtask))).collect();
    let labels: Vec<(&str, RGBColor)> =
        model.meta.lstm.modalities.iter().map(|(m, _)| MODALITIES[modality_slot(*m)]).collect();
    let title = format!("{} on {} (teacher-forced)", model.meta.name, entry.name);
    let plot = plot_attention(png, &title, &series, &labels, &shading, 0.1)?;
    Ok(DemoAttention { plot, model: model.meta.name.clone(), demo: entry.name.clone(), ticks: len })
}

/// The thumb's opening motion as the teacher makes it: joint 0 of the thumb sweeps from
/// `from_rad` to `to_rad` (the simulated scene's `FLICK_FROM_RAD` and `FLICK_TO_RAD`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Flick {
    /// Thumb joint 0 where the sweep starts, rad.
    pub from_rad: f64,
    /// Where it ends, rad.
    pub to_rad: f64,
}

/// [`of_trial`]'s plot and what the trial's attention did around each opening attempt.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialAttention {
    /// The plot.
    pub plot: Plotted,
    /// Policy outputs in the recording (one a tick).
    pub ticks: usize,
    /// Mean thumb-tactile weight over the trial.
    pub thumb_mean: f64,
    /// Whether the raw tactile frames were recorded (trial recordings leave them out by
    /// default), so [`AttemptAttention::thumb_z_counts`] means something.
    pub touch_recorded: bool,
    /// Each opening attempt, in order.
    pub attempts: Vec<AttemptAttention>,
}

/// The attention around one opening attempt of a trial.
#[derive(Debug, Clone, PartialEq)]
pub struct AttemptAttention {
    /// Where the attempt ended, seconds from the first policy output.
    pub end_s: f64,
    /// Mean thumb-tactile weight over the 10 ticks (1 s) after it.
    pub thumb_after: f64,
    /// What the thumb felt where it ended: the thumb's taxels' summed positive z deviation from
    /// the trial's first frame (0 without frames).
    pub thumb_z_counts: f64,
    /// How far back the policy commanded the thumb at the end (joint 0, rad).
    pub thumb_commanded_rad: f64,
    /// The lid's largest angle during the attempt (the simulator's truth; NaN without it), rad.
    pub lid_max_rad: f64,
    /// The bottle's slide offset at the end (the simulator's truth; NaN without it), m.
    pub slide_m: f64,
}

/// Plots the attention weights the policy published over a recorded trial (the time after the
/// cap opened shaded), and measures them around each opening attempt: the paper's Fig. 7
/// says that right after an opening motion the model attends to the thumb.
pub fn of_trial(recording: &Path, png: &Path, flick: Flick) -> Result<TrialAttention, AnalysisError> {
    let rec = blindswitch_recording::read(recording)?;
    let mut rows: Vec<(u64, [f32; 4])> = Vec::new();
    let mut thumb: Vec<(u64, f64)> = Vec::new();
    let mut opened: Option<u64> = None;
    // The thumb's touch: summed positive z deviation of its taxels from the trial's first frame.
    let mut touch: Vec<(u64, f64)> = Vec::new();
    // The simulator's truth (a real rig has no such topic): slide offset and lid angle.
    let mut world: Vec<(u64, f64, f64)> = Vec::new();
    let mut first_raw: Option<Box<[u16; TACTILE_VALUES]>> = None;
    for m in &rec.messages {
        let bad =
            |source| AnalysisError::Decode { path: recording.to_owned(), topic: m.topic.clone(), source };
        if m.topic.ends_with("/world/state") {
            let w: WorldState = decode(&m.data).map_err(bad)?;
            world.push((w.stamp_ns, w.slide_offset_m, w.lid_angle_rad));
        } else if m.topic.ends_with("/tactile/raw") {
            let f: TactileFrame = decode(&m.data).map_err(bad)?;
            let base = first_raw.get_or_insert_with(|| Box::new(f.raw));
            touch.push((f.stamp_ns, thumb_z_counts(&f.raw, &base[..])));
        } else if m.topic.ends_with("/policy/output") {
            let o: PolicyOutput = decode(&m.data).map_err(bad)?;
            rows.push((o.stamp_ns, o.attention));
        } else if m.topic.ends_with("/hand/command") {
            let c: HandCommand = decode(&m.data).map_err(bad)?;
            if c.mode == CommandMode::Position {
                thumb.push((c.stamp_ns, c.target_rad[12]));
            }
        } else if m.topic.ends_with("/supervisor/events") {
            let e: TrialEvent = decode(&m.data).map_err(bad)?;
            if e.kind == TrialEventKind::Opened {
                opened = Some(e.stamp_ns);
            }
        }
    }
    if rows.is_empty() {
        return Err(AnalysisError::NoPolicyOutputs { path: recording.to_owned() });
    }
    rows.sort_by_key(|r| r.0);
    let series: Vec<Vec<f32>> = (0..4).map(|m| rows.iter().map(|r| r.1[m]).collect()).collect();
    let shading: Vec<(usize, usize, usize)> = opened
        .map(|o| vec![(rows.iter().position(|r| r.0 >= o).unwrap_or(rows.len()), rows.len(), 4)])
        .unwrap_or_default();
    let name = recording
        .file_stem()
        .map_or_else(|| recording.display().to_string(), |s| s.to_string_lossy().into_owned());
    let title = format!("attention over trial {name} (closed loop)");
    let plot = plot_attention(png, &title, &series, &MODALITIES, &shading, 0.1)?;
    thumb.sort_by_key(|t| t.0);
    let mean = |from: usize, to: usize| {
        let span = &rows[from.min(rows.len())..to.min(rows.len())];
        span.iter().map(|r| f64::from(r.1[1])).sum::<f64>() / span.len().max(1) as f64
    };
    let mut attempts = Vec::new();
    let mut since = 0;
    for end in flick_ends(&thumb, flick) {
        let at = rows.iter().position(|r| r.0 >= end).unwrap_or(rows.len());
        let during: Vec<&(u64, f64, f64)> = world.iter().filter(|w| w.0 > since && w.0 <= end).collect();
        since = end;
        attempts.push(AttemptAttention {
            end_s: (end - rows[0].0) as f64 * 1e-9,
            thumb_after: mean(at, at + 10),
            thumb_z_counts: touch.iter().rev().find(|t| t.0 <= end).map_or(0.0, |t| t.1),
            thumb_commanded_rad: thumb.iter().find(|t| t.0 == end).map_or(f64::NAN, |t| t.1),
            lid_max_rad: during.iter().map(|w| w.2).fold(f64::NAN, f64::max),
            slide_m: during.last().map_or(f64::NAN, |w| w.1),
        });
    }
    Ok(TrialAttention {
        plot,
        ticks: rows.len(),
        thumb_mean: mean(0, rows.len()),
        touch_recorded: !touch.is_empty(),
        attempts,
    })
}

/// Summed positive z deviation from `base` over the thumb's taxels (as `analyze cues` sums the
/// baseline-subtracted demonstrations).
fn thumb_z_counts(raw: &[u16], base: &[u16]) -> f64 {
    use blindswitch_schemas::layout::{AXES, SKIN};
    SKIN.iter()
        .filter(|p| p.is_thumb())
        .flat_map(|p| p.value_range().step_by(AXES))
        .map(|v| (f64::from(raw[v + 2]) - f64::from(base[v + 2])).max(0.0))
        .sum()
}

/// The stamps where opening attempts end in a series of commanded thumb abductions: the
/// thumb swept outward (below the middle of the flick) and came back to its furthest return.
fn flick_ends(thumb: &[(u64, f64)], flick: Flick) -> Vec<u64> {
    let mid = 0.5 * (flick.from_rad + flick.to_rad);
    let mut ends = Vec::new();
    let mut swept = false;
    for (i, &(stamp, j0)) in thumb.iter().enumerate() {
        if j0 < mid {
            swept = true;
        } else if swept && j0 >= flick.from_rad && thumb.get(i + 1).is_none_or(|n| n.1 <= j0) {
            ends.push(stamp);
            swept = false;
        }
    }
    ends
}

/// Attention weights against time (s), sub-tasks shaded behind them, with a title, labelled
/// axes and a legend of the modalities and of the shades used.
fn plot_attention(
    png: &Path,
    title: &str,
    series: &[Vec<f32>],
    labels: &[(&str, RGBColor)],
    shading: &[(usize, usize, usize)],
    tick_s: f64,
) -> Result<Plotted, AnalysisError> {
    let len = series.first().map_or(0, Vec::len).max(2);
    let t_end = len as f64 * tick_s;
    let draw = || -> Result<(), DrawError> {
        use blindswitch_figures as fig;
        fig::init()?;
        let root = BitMapBackend::new(png, (1200, 520)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, fig::title())
            .margin(14)
            .x_label_area_size(48)
            .y_label_area_size(64)
            .build_cartesian_2d(0.0..t_end, 0.0..1.0)?;
        fig::axes(&mut chart, Some("time (s)"), "attention weight")?;
        let mut shown = [false; 5];
        for &(a, b, k) in shading {
            let rect =
                Rectangle::new([(a as f64 * tick_s, 0.0), (b as f64 * tick_s, 1.0)], SHADES[k].filled());
            let drawn = chart.draw_series(std::iter::once(rect))?;
            if !std::mem::replace(&mut shown[k], true) {
                let shade = SHADES[k];
                drawn
                    .label(SHADE_NAMES[k])
                    .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 20, y + 6)], shade.filled()));
            }
        }
        for (m, values) in series.iter().enumerate() {
            let (name, color) = labels[m];
            chart
                .draw_series(LineSeries::new(
                    values.iter().enumerate().map(|(t, v)| (t as f64 * tick_s, f64::from(*v))),
                    color.stroke_width(2),
                ))?
                .label(name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(3)));
        }
        fig::legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        root.present()?;
        Ok(())
    };
    draw().map_err(AnalysisError::plot(png))?;
    Ok(Plotted { png: png.to_owned(), title: title.to_owned(), ticks: len, seconds: t_end })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_attempt_ends_where_the_thumb_is_furthest_back_after_its_sweep() {
        // Parked, swept out to 0.5, back to 1.25 and resting, then again with a stop at 1.1.
        let flick = Flick { from_rad: 1.0, to_rad: 0.5 };
        let j0 = [1.35, 1.0, 0.8, 0.6, 0.5, 0.5, 0.9, 1.2, 1.25, 1.25, 1.25, 1.3, 0.7, 0.5, 1.0, 1.1, 1.05];
        let thumb: Vec<(u64, f64)> = j0.iter().enumerate().map(|(t, v)| (t as u64 * 100, *v)).collect();
        assert_eq!(flick_ends(&thumb, flick), vec![800, 1500]);
        assert!(
            flick_ends(&thumb[..4], flick).is_empty(),
            "a sweep that has not come back is no attempt yet"
        );
    }

    /// A closed-loop trial as the recorder writes it: two flicks (the second opens the cap),
    /// the policy attending to the thumb in the second after each.
    #[test]
    fn a_recorded_trial_gives_each_attempt_its_thumb_attention_lid_and_slide() {
        use blindswitch_recording::{RecordingWriter, WriterOptions};
        use blindswitch_schemas::encode;
        use blindswitch_schemas::keys::{RigId, Topic};

        let dir = tempfile::tempdir().unwrap();
        let (path, png) = (dir.path().join("trial.mcap"), dir.path().join("trial.png"));
        let rig = RigId::new("sim0").unwrap();
        let mut w = RecordingWriter::create(&path, &WriterOptions::default()).unwrap();
        let mut put = |topic: Topic, stamp: u64, bytes: Vec<u8>| {
            w.write(&rig.topic_key(topic), topic.message_type(), stamp, stamp, &bytes).unwrap();
        };
        // Thumb joint 0 per tick: parked, a sweep that ends at tick 8, another that ends at 20.
        let j0 = |t: usize| match t {
            4..=6 | 14..=17 => 0.5,
            _ => 1.2,
        };
        let tick = 100_000_000u64;
        for t in 0..40usize {
            let stamp = t as u64 * tick;
            let mut target_rad = [0.0; 16];
            target_rad[12] = j0(t);
            put(
                Topic::HandCommand,
                stamp,
                encode(&HandCommand { stamp_ns: stamp, target_rad, ..Default::default() }).unwrap(),
            );
            let thumb = if (7..17).contains(&t) || t >= 18 { 0.7 } else { 0.1 };
            let attention = [0.1, thumb, 0.1, 0.1];
            put(
                Topic::PolicyOutput,
                stamp,
                encode(&PolicyOutput { stamp_ns: stamp, attention, ..Default::default() }).unwrap(),
            );
            let lid = if t >= 18 { 1.0 } else { 0.01 * t as f64 };
            let world = WorldState {
                stamp_ns: stamp,
                slide_offset_m: -0.001 * t as f64,
                lid_angle_rad: lid,
                ..Default::default()
            };
            put(Topic::WorldState, stamp, encode(&world).unwrap());
        }
        let opened = TrialEvent { stamp_ns: 18 * tick, kind: TrialEventKind::Opened, ..Default::default() };
        put(Topic::TrialEvents, 18 * tick, encode(&opened).unwrap());
        w.finish().unwrap();

        let a = of_trial(&path, &png, Flick { from_rad: 1.0, to_rad: 0.5 }).unwrap();
        assert_eq!(a.ticks, 40);
        assert!(!a.touch_recorded, "no raw frames were recorded");
        let ends: Vec<f64> = a.attempts.iter().map(|at| at.end_s).collect();
        assert_eq!(ends.len(), 2, "{:?}", a.attempts);
        assert!((ends[0] - 0.7).abs() < 1e-9 && (ends[1] - 1.8).abs() < 1e-9, "{ends:?}");
        let first = &a.attempts[0];
        assert!((first.thumb_after - 0.7).abs() < 1e-6, "{first:?}");
        assert!((first.thumb_commanded_rad - 1.2).abs() < 1e-12);
        assert!(
            (first.lid_max_rad - 0.07).abs() < 1e-12 && (first.slide_m + 0.007).abs() < 1e-12,
            "{first:?}"
        );
        assert!((a.attempts[1].lid_max_rad - 1.0).abs() < 1e-12, "the lid opened during the second");
        let expect_mean =
            (0..40).map(|t| if (7..17).contains(&t) || t >= 18 { 0.7 } else { 0.1 }).sum::<f64>() / 40.0;
        assert!((a.thumb_mean - expect_mean).abs() < 1e-6, "{} {expect_mean}", a.thumb_mean);
        assert!(png.metadata().unwrap().len() > 1000, "the plot is written");
        assert_eq!(a.plot.ticks, 40);

        // A recording without policy outputs says so, naming the file.
        let empty = dir.path().join("empty.mcap");
        RecordingWriter::create(&empty, &WriterOptions::default()).unwrap().finish().unwrap();
        let e = of_trial(&empty, &png, Flick { from_rad: 1.0, to_rad: 0.5 }).unwrap_err();
        assert!(
            matches!(e, AnalysisError::NoPolicyOutputs { .. }) && e.to_string().contains("empty.mcap"),
            "{e}"
        );
    }
}
