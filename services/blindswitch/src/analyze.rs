//! `analyze`: what a trained model attends to and how its hidden state moves (the paper's
//! Fig. 7 and Fig. 8), as PNG.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use blindswitch_dataset::{Dataset, SplitTensors};
use blindswitch_model::{Batch, Model, Workspace};
use blindswitch_training::policy::model_sequences;
use plotters::prelude::*;

use crate::plot::{subtask_index, SHADES, SHADE_NAMES, STRONG, SUBTASKS};

/// Plots of a trained model.
///
/// Examples:
///   blindswitch analyze attention --model models/variant-i.safetensors --demo 3 --png attention.png
///   blindswitch analyze attention --model models/variant-i.safetensors --recording recordings/trials/X.mcap --png trial.png
///   blindswitch analyze pca --model models/variant-i.safetensors --png pca.png
///   blindswitch analyze cues --demos demos --png cues.png
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct AnalyzeArgs {
    #[command(subcommand)]
    command: AnalyzeCommand,
}

#[derive(Debug, clap::Subcommand)]
enum AnalyzeCommand {
    /// The four attention weights over a demonstration (the model run on it) or over a
    /// recorded trial, sub-tasks shaded (grasp grey, open blue, retract orange, slide green,
    /// done purple; in a trial, the time after the cap opened is shaded purple).
    Attention {
        /// The model file.
        #[arg(long)]
        model: PathBuf,
        /// Dataset folder.
        #[arg(long, default_value = "dataset")]
        dataset: PathBuf,
        /// Index of the demonstration in the validation split.
        #[arg(long, default_value_t = 0)]
        demo: usize,
        /// Plot a trial's recording instead (its PolicyOutput messages).
        #[arg(long)]
        recording: Option<PathBuf>,
        /// The PNG to write.
        #[arg(long, default_value = "attention.png")]
        png: PathBuf,
    },
    /// The LSTM hidden states of the training demonstrations on their first two principal
    /// components, coloured by sub-task.
    Pca {
        /// The model file.
        #[arg(long)]
        model: PathBuf,
        /// Dataset folder.
        #[arg(long, default_value = "dataset")]
        dataset: PathBuf,
        /// The PNG to write.
        #[arg(long, default_value = "pca.png")]
        png: PathBuf,
    },
    /// Whether the cap's state can be told from each modality where an opening attempt
    /// ends: leave-one-out accuracy of opened vs not for every attempt of a set of
    /// demonstrations, at the switching tick and over the ticks after it; plots the mean
    /// thumb pressure of opened and not-opened attempts.
    Cues {
        /// Folder of demonstrations (`blindswitch collect --out DIR`).
        #[arg(long, default_value = "demos")]
        demos: PathBuf,
        /// The PNG to write.
        #[arg(long, default_value = "cues.png")]
        png: PathBuf,
        /// Also list every attempt with the thumb's pressure around its end.
        #[arg(long)]
        list: bool,
    },
    /// Complete success of each variant (pooled over its seeds) against the imperfection
    /// level, from one results database per level: a table and a plot.
    ///
    /// Example (each database from `eval --set world.imperfection_level=L --db ...`):
    ///   blindswitch analyze sensitivity --level 0=results/level0.sqlite \
    ///       --level 1=results/results.sqlite --level 2=results/level2.sqlite --png sensitivity.png
    #[command(verbatim_doc_comment)]
    Sensitivity {
        /// LEVEL=PATH: the results database evaluated at that level (repeatable).
        #[arg(long = "level", required = true)]
        levels: Vec<crate::sensitivity::Level>,
        /// Only the trials of this protocol (by name).
        #[arg(long, default_value = "paper")]
        protocol: String,
        /// The PNG to write.
        #[arg(long, default_value = "sensitivity.png")]
        png: PathBuf,
    },
}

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

pub fn analyze(args: AnalyzeArgs) -> anyhow::Result<()> {
    match args.command {
        AnalyzeCommand::Attention { model, dataset, demo, recording, png } => match recording {
            Some(rec) => attention_of_trial(&rec, &png),
            None => attention_of_demo(&model, &dataset, demo, &png),
        },
        AnalyzeCommand::Pca { model, dataset, png } => pca(&model, &dataset, &png),
        AnalyzeCommand::Cues { demos, png, list } => cues(&demos, &png, list),
        AnalyzeCommand::Sensitivity { levels, protocol, png } => {
            crate::sensitivity::sensitivity(&levels, &protocol, &png)
        }
    }
}

fn cues(dir: &Path, png: &Path, list: bool) -> anyhow::Result<()> {
    let demos = crate::cues::read_demos(dir)?;
    let report = crate::cues::probe(&demos);
    let opened = report.attempts.iter().filter(|a| a.opened).count();
    println!(
        "{} opening attempts in {} demonstrations ({opened} opened, {} not); leave-one-out kernel ridge:",
        report.attempts.len(),
        demos.len(),
        report.attempts.len() - opened
    );
    println!("{:<14} {:>10} {:>14}", "modality", "at switch", "switch..+0.2 s");
    for (name, acc) in crate::cues::MODALITIES.iter().zip(report.accuracy) {
        println!("{name:<14} {:>9.1}% {:>13.1}%", 100.0 * acc.at_switch, 100.0 * acc.after);
    }
    crate::cues::plot(&demos, &report, png)?;
    if list {
        println!(
            "{:<36} {:>6} {:>7}  thumb z counts from 0.5 s before to 0.2 s after",
            "demonstration", "s", "opened"
        );
        for a in &report.attempts {
            let Some(d) = demos.iter().find(|d| d.name == a.demo) else { continue };
            let p: Vec<String> = (a.switch.saturating_sub(5)..=a.switch + crate::cues::AFTER_TICKS)
                .map(|t| format!("{:.0}", crate::cues::thumb_pressure(d, t)))
                .collect();
            println!("{:<36} {:>6.1} {:>7}  {}", a.demo, a.switch as f64 * 0.1, a.opened, p.join(" "));
        }
    }
    Ok(())
}

/// Runs the model over a split (inputs as in training, no noise): `[T][N][H]` hidden states
/// and `[T][N][M]` attention weights.
fn run_split(model: &Model, split: &SplitTensors) -> (Vec<f32>, Vec<f32>) {
    let seqs = model_sequences(model, split);
    let batch: Batch = seqs.shards(1, 2, None).pop().unwrap_or_default();
    let mut ws = Workspace::default();
    model.lstm.forward(&batch, &mut ws);
    (model.lstm.hidden(&ws).to_vec(), model.lstm.attention(&ws).to_vec())
}

fn attention_of_demo(model_path: &Path, dataset: &Path, index: usize, png: &Path) -> anyhow::Result<()> {
    let model = Model::load(model_path)?;
    if !model.meta.lstm.attention {
        bail!("{}: variant {} has no attention to plot", model_path.display(), model.meta.variant);
    }
    let data = Dataset::open(dataset)?;
    let split = &data.val;
    let entry =
        split.split.demos.get(index).with_context(|| {
            format!("--demo {index}: the validation split has {} demonstrations", split.n)
        })?;
    let (_, alpha) = run_split(&model, split);
    let m_n = model.meta.lstm.modalities.len();
    let len = entry.length;
    let series: Vec<Vec<f32>> =
        (0..m_n).map(|m| (0..len).map(|t| alpha[(t * split.n + index) * m_n + m]).collect()).collect();
    let shading: Vec<(usize, usize, usize)> =
        entry.segments.iter().map(|s| (s.start, s.end + 1, subtask_index(&s.subtask))).collect();
    let labels: Vec<(&str, RGBColor)> =
        model.meta.lstm.modalities.iter().map(|(m, _)| MODALITIES[modality_slot(*m)]).collect();
    plot_attention(
        png,
        &format!("{} on {} (teacher-forced)", model.meta.name, entry.name),
        &series,
        &labels,
        &shading,
        0.1,
    )?;
    println!("{}: attention of {} over {} ({len} ticks)", png.display(), model.meta.name, entry.name);
    Ok(())
}

fn attention_of_trial(recording: &Path, png: &Path) -> anyhow::Result<()> {
    let rec = blindswitch_recording::read(recording)?;
    let mut rows: Vec<(u64, [f32; 4])> = Vec::new();
    let mut thumb: Vec<(u64, f64)> = Vec::new();
    let mut opened: Option<u64> = None;
    // The thumb's touch: summed positive z deviation of its taxels from the trial's first frame.
    let mut touch: Vec<(u64, f64)> = Vec::new();
    // The simulator's truth (a real rig has no such topic): slide offset and lid angle.
    let mut world: Vec<(u64, f64, f64)> = Vec::new();
    let mut first_raw: Option<Box<[u16; blindswitch_schemas::layout::TACTILE_VALUES]>> = None;
    for m in &rec.messages {
        if m.topic.ends_with("/world/state") {
            let w: blindswitch_schemas::WorldState = blindswitch_schemas::decode(&m.data)?;
            world.push((w.stamp_ns, w.slide_offset_m, w.lid_angle_rad));
        } else if m.topic.ends_with("/tactile/raw") {
            let f: blindswitch_schemas::TactileFrame = blindswitch_schemas::decode(&m.data)?;
            let base = first_raw.get_or_insert_with(|| Box::new(f.raw));
            touch.push((f.stamp_ns, thumb_z_counts(&f.raw, &base[..])));
        } else if m.topic.ends_with("/policy/output") {
            let o: blindswitch_schemas::PolicyOutput = blindswitch_schemas::decode(&m.data)?;
            rows.push((o.stamp_ns, o.attention));
        } else if m.topic.ends_with("/hand/command") {
            let c: blindswitch_schemas::HandCommand = blindswitch_schemas::decode(&m.data)?;
            if c.mode == blindswitch_schemas::CommandMode::Position {
                thumb.push((c.stamp_ns, c.target_rad[12]));
            }
        } else if m.topic.ends_with("/supervisor/events") {
            let e: blindswitch_schemas::TrialEvent = blindswitch_schemas::decode(&m.data)?;
            if e.kind == blindswitch_schemas::TrialEventKind::Opened {
                opened = Some(e.stamp_ns);
            }
        }
    }
    if rows.is_empty() {
        bail!("{}: no policy outputs recorded", recording.display());
    }
    rows.sort_by_key(|r| r.0);
    let series: Vec<Vec<f32>> = (0..4).map(|m| rows.iter().map(|r| r.1[m]).collect()).collect();
    let shading: Vec<(usize, usize, usize)> = opened
        .map(|o| vec![(rows.iter().position(|r| r.0 >= o).unwrap_or(rows.len()), rows.len(), 4)])
        .unwrap_or_default();
    let labels = MODALITIES;
    let name = recording
        .file_stem()
        .map_or_else(|| recording.display().to_string(), |s| s.to_string_lossy().into_owned());
    plot_attention(
        png,
        &format!("attention over trial {name} (closed loop)"),
        &series,
        &labels,
        &shading,
        0.1,
    )?;
    println!("{}: attention over {} ticks of {}", png.display(), rows.len(), recording.display());
    // The paper's Fig. 7: right after an opening motion the model attends to the thumb.
    thumb.sort_by_key(|t| t.0);
    let mean = |from: usize, to: usize| {
        let span = &rows[from.min(rows.len())..to.min(rows.len())];
        span.iter().map(|r| f64::from(r.1[1])).sum::<f64>() / span.len().max(1) as f64
    };
    let ends = flick_ends(&thumb);
    println!("thumb-tactile attention: {:.3} over the trial", mean(0, rows.len()));
    let mut since = 0;
    for (k, end) in ends.iter().enumerate() {
        let at = rows.iter().position(|r| r.0 >= *end).unwrap_or(rows.len());
        let during: Vec<&(u64, f64, f64)> = world.iter().filter(|w| w.0 > since && w.0 <= *end).collect();
        since = *end;
        let lid = during.iter().map(|w| w.2).fold(f64::NAN, f64::max);
        let slide = during.last().map_or(f64::NAN, |w| w.1);
        // What the thumb felt where the attempt ended (the cue the stop/retract decision needs)
        // and how far back the policy commanded the thumb (the teacher's return is the
        // placement's `return_rad`).
        let felt = touch.iter().rev().find(|t| t.0 <= *end).map_or(0.0, |t| t.1);
        let back = thumb.iter().find(|t| t.0 == *end).map_or(f64::NAN, |t| t.1);
        println!(
            "  flick {} ends at {:.1} s: {:.3} in the second after it; thumb z counts {}, thumb abduction commanded {back:.3} rad, lid up to {lid:.3} rad, slide {:+.1} mm",
            k + 1,
            (*end - rows[0].0) as f64 * 1e-9,
            mean(at, at + 10),
            if touch.is_empty() { "not recorded".to_string() } else { format!("{felt:.0}") },
            1e3 * slide
        );
    }
    Ok(())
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
fn flick_ends(thumb: &[(u64, f64)]) -> Vec<u64> {
    use blindswitch_sim::scene::{FLICK_FROM_RAD, FLICK_TO_RAD};
    let mid = 0.5 * (FLICK_FROM_RAD + FLICK_TO_RAD);
    let mut ends = Vec::new();
    let mut swept = false;
    for (i, &(stamp, j0)) in thumb.iter().enumerate() {
        if j0 < mid {
            swept = true;
        } else if swept && j0 >= FLICK_FROM_RAD && thumb.get(i + 1).is_none_or(|n| n.1 <= j0) {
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
) -> anyhow::Result<()> {
    use blindswitch_figures as fig;
    fig::init()?;
    let len = series.first().map_or(0, Vec::len).max(2);
    let t_end = len as f64 * tick_s;
    let root = BitMapBackend::new(png, (1200, 520)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, fig::title())
        .margin(14)
        .x_label_area_size(48)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..t_end, 0.0..1.0)?;
    blindswitch_figures::axes(&mut chart, Some("time (s)"), "attention weight")?;
    let mut shown = [false; 5];
    for &(a, b, k) in shading {
        let rect = Rectangle::new([(a as f64 * tick_s, 0.0), (b as f64 * tick_s, 1.0)], SHADES[k].filled());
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
    blindswitch_figures::legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    root.present()?;
    println!("{title}: {len} ticks ({t_end:.1} s)");
    Ok(())
}

/// The first two principal components of the rows of `x` (`n` rows of `d`): the mean and
/// the eigenvectors of the covariance with the two largest eigenvalues (nalgebra's symmetric
/// eigendecomposition), each with its largest component positive so the plot's orientation
/// does not flip between runs.
fn principal_components(x: &[f32], d: usize) -> (Vec<f64>, [Vec<f64>; 2]) {
    let n = (x.len() / d).max(1);
    let rows = nalgebra::DMatrix::from_row_iterator(n, d, x.iter().take(n * d).map(|v| f64::from(*v)));
    let mean = rows.row_mean();
    let centred = nalgebra::DMatrix::from_fn(n, d, |r, c| rows[(r, c)] - mean[c]);
    let cov = centred.transpose() * &centred / n as f64;
    let eigen = nalgebra::SymmetricEigen::new(cov);
    let mut order: Vec<usize> = (0..d).collect();
    order.sort_by(|&a, &b| eigen.eigenvalues[b].total_cmp(&eigen.eigenvalues[a]));
    let component = |k: usize| -> Vec<f64> {
        let v: Vec<f64> =
            order.get(k).map_or(vec![0.0; d], |&c| eigen.eigenvectors.column(c).iter().copied().collect());
        let largest = v.iter().copied().fold(0.0f64, |m, x| if x.abs() > m.abs() { x } else { m });
        v.into_iter().map(|x| if largest < 0.0 { -x } else { x }).collect()
    };
    (mean.iter().copied().collect(), [component(0), component(1)])
}

fn pca(model_path: &Path, dataset: &Path, png: &Path) -> anyhow::Result<()> {
    let model = Model::load(model_path)?;
    let data = Dataset::open(dataset)?;
    let split = &data.train;
    let (hidden, _) = run_split(&model, split);
    let h_n = model.meta.lstm.hidden;
    let mut rows = Vec::new();
    let mut labels = Vec::new();
    for (s, d) in split.split.demos.iter().enumerate() {
        for seg in &d.segments {
            for t in seg.start..=seg.end.min(d.length - 1) {
                rows.extend_from_slice(&hidden[(t * split.n + s) * h_n..(t * split.n + s + 1) * h_n]);
                labels.push(subtask_index(&seg.subtask));
            }
        }
    }
    let (mean, pcs) = principal_components(&rows, h_n);
    let points: Vec<(f64, f64, usize)> = rows
        .chunks_exact(h_n)
        .zip(&labels)
        .map(|(r, l)| {
            let p = |c: &Vec<f64>| {
                r.iter().zip(c).zip(&mean).map(|((v, c), m)| (f64::from(*v) - m) * c).sum::<f64>()
            };
            (p(&pcs[0]), p(&pcs[1]), *l)
        })
        .collect();
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y, _) in &points {
        (x0, x1, y0, y1) = (x0.min(*x), x1.max(*x), y0.min(*y), y1.max(*y));
    }
    blindswitch_figures::init()?;
    let pad = |lo: f64, hi: f64| {
        let m = 0.05 * (hi - lo).max(1e-9);
        (lo - m)..(hi + m)
    };
    let root = BitMapBackend::new(png, (900, 820)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            format!("{}: LSTM hidden states of the training demonstrations", model.meta.name),
            blindswitch_figures::title(),
        )
        .margin(14)
        .x_label_area_size(48)
        .y_label_area_size(64)
        .build_cartesian_2d(pad(x0, x1), pad(y0, y1))?;
    blindswitch_figures::axes(&mut chart, Some("principal component 1"), "principal component 2")?;
    for (k, subtask) in SUBTASKS.iter().enumerate() {
        let colour = STRONG[k];
        chart
            .draw_series(
                points.iter().filter(|p| p.2 == k).map(|(x, y, _)| Circle::new((*x, *y), 3, colour.filled())),
            )?
            .label(subtask.name())
            .legend(move |(x, y)| Circle::new((x + 10, y), 5, colour.filled()));
    }
    blindswitch_figures::legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    root.present()?;
    println!("{}: {} hidden states of {} on PC1/PC2", png.display(), points.len(), model.meta.name);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_attempt_ends_where_the_thumb_is_furthest_back_after_its_sweep() {
        // Parked, swept out to 0.5, back to 1.25 and resting, then again with a stop at 1.1.
        let j0 = [1.35, 1.0, 0.8, 0.6, 0.5, 0.5, 0.9, 1.2, 1.25, 1.25, 1.25, 1.3, 0.7, 0.5, 1.0, 1.1, 1.05];
        let thumb: Vec<(u64, f64)> = j0.iter().enumerate().map(|(t, v)| (t as u64 * 100, *v)).collect();
        assert_eq!(flick_ends(&thumb), vec![800, 1500]);
        assert!(flick_ends(&thumb[..4]).is_empty(), "a sweep that has not come back is no attempt yet");
    }

    #[test]
    fn principal_components_are_the_covariance_axes_of_largest_spread() {
        // Points along (1, 1, 0) with a smaller spread along (1, -1, 0) and a little along z.
        let mut x = Vec::new();
        for k in 0..200 {
            let t = (k as f32 * 0.37).sin() * 3.0;
            let u = (k as f32 * 1.13).cos();
            let w = (k as f32 * 2.71).sin() * 0.1;
            x.extend_from_slice(&[5.0 + t + u, -2.0 + t - u, 1.0 + w]);
        }
        let (mean, [pc1, pc2]) = principal_components(&x, 3);
        let expect_mean = [5.0, -2.0, 1.0];
        for (m, e) in mean.iter().zip(expect_mean) {
            assert!((m - e).abs() < 0.1, "mean {mean:?}");
        }
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let close = |v: &[f64], e: [f64; 3]| v.iter().zip(e).all(|(a, b)| (a - b).abs() < 0.05);
        assert!(close(&pc1, [s, s, 0.0]), "PC1 {pc1:?}");
        assert!(close(&pc2, [s, -s, 0.0]) || close(&pc2, [-s, s, 0.0]), "PC2 {pc2:?}");
        let dot: f64 = pc1.iter().zip(&pc2).map(|(a, b)| a * b).sum();
        assert!(dot.abs() < 1e-9, "orthogonal");
    }
}
