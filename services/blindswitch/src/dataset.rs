//! `dataset`: turn demonstrations into model-ready tensors, and look at them.

use std::path::PathBuf;

use anyhow::Context;
use blindswitch_dataset::{build, BuildOptions, Dataset, Manifest};
use plotters::prelude::*;

use blindswitch_analysis::plot::{subtask_index, SHADES};

/// Build, inspect and export datasets.
///
/// Examples:
///   blindswitch dataset build --demos demos --out dataset
///   blindswitch dataset inspect --dataset dataset --demo 0 --png demo0.png
///   blindswitch dataset export --format lerobot --demos demos --out lerobot/flip-cap
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct DatasetArgs {
    #[command(subcommand)]
    command: DatasetCommand,
}

#[derive(Debug, clap::Subcommand)]
enum DatasetCommand {
    /// Resample to 10 Hz, subtract baselines, clip, scale to [0.1, 0.9], mark the sub-task
    /// segments, and write train/val safetensors and a manifest.
    Build {
        /// The folder `blindswitch collect` wrote.
        #[arg(long, default_value = "demos")]
        demos: PathBuf,
        /// Where the dataset goes.
        #[arg(long, default_value = "dataset")]
        out: PathBuf,
        /// Share of the demonstrations held out for validation.
        #[arg(long, default_value_t = 0.2)]
        val_fraction: f64,
        /// Picks which demonstrations are held out.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Build one dataset of demonstrations from different kinds of rig (sim, emulated,
        /// real) or different calibrations of a rig, which is refused otherwise.
        #[arg(long)]
        mix_rigs: bool,
    },
    /// Write the demonstrations in another project's format. `lerobot`: a LeRobot v3.0
    /// dataset, one episode per kept demonstration at 10 Hz (joints, torques, raw tactile
    /// counts and the sub-task as `observation.*`, the commanded joints as `action`), written
    /// by LeRobot's own writer through the project's Python package: the Python named by
    /// --python needs `pip install lerobot ./python` (docs/python.md).
    Export {
        /// The format: `lerobot`.
        #[arg(long, value_enum)]
        format: ExportFormat,
        /// The folder `blindswitch collect` wrote.
        #[arg(long, default_value = "demos")]
        demos: PathBuf,
        /// The new dataset's folder (must not exist).
        #[arg(long)]
        out: PathBuf,
        /// The Python that has LeRobot and the `blindswitch` package.
        #[arg(long, default_value = "python3", env = "BS_PYTHON")]
        python: PathBuf,
    },
    /// Print a summary, and plot one training demonstration: joints (top), torques (middle)
    /// and tactile activity (bottom) over time, sub-tasks shaded (grasp grey, open blue,
    /// retract orange, slide green, done purple).
    Inspect {
        /// The dataset folder.
        #[arg(long, default_value = "dataset")]
        dataset: PathBuf,
        /// Index of the training demonstration to plot.
        #[arg(long, default_value_t = 0)]
        demo: usize,
        /// The PNG to write.
        #[arg(long)]
        png: Option<PathBuf>,
    },
}

/// Formats `dataset export` writes.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum ExportFormat {
    /// LeRobot's dataset format, v3.0.
    Lerobot,
}

/// Runs the Python package's exporter, which writes through LeRobot's own writer (its format
/// is defined by that code, in Python).
fn export_lerobot(
    demos: &std::path::Path,
    out: &std::path::Path,
    python: &std::path::Path,
) -> anyhow::Result<()> {
    if !demos.is_dir() {
        return Err(crate::BadArgument(format!("--demos {}: no such folder", demos.display())).into());
    }
    let status = std::process::Command::new(python)
        .args(["-m", "blindswitch.lerobot", "--demos"])
        .arg(demos)
        .arg("--out")
        .arg(out)
        .status()
        .with_context(|| {
            format!(
                "run {} (the Python with LeRobot and `pip install ./python`; --python names another)",
                python.display()
            )
        })?;
    if !status.success() {
        anyhow::bail!(
            "the LeRobot export ({} -m blindswitch.lerobot) failed with {status}: its message is above",
            python.display()
        );
    }
    Ok(())
}

pub fn dataset(args: DatasetArgs) -> anyhow::Result<()> {
    match args.command {
        DatasetCommand::Build { demos, out, val_fraction, seed, mix_rigs } => {
            let started = blindswitch_bus::clock::wall_instant();
            let report = build(&BuildOptions {
                demos_dir: demos,
                out_dir: out.clone(),
                val_fraction,
                seed,
                mix_rigs,
            })?;
            for (path, why) in &report.skipped {
                eprintln!("skipped {}: {why}", path.display());
            }
            let m = &report.manifest;
            println!(
                "{}: {} train + {} val demonstrations of the {} rig ({} + {} max ticks), {} skipped, hash {} ({:.1} s)",
                out.display(),
                m.train.demos.len(),
                m.val.demos.len(),
                m.rig,
                m.train.max_len,
                m.val.max_len,
                report.skipped.len(),
                &m.content_hash[..16],
                started.elapsed().as_secs_f64()
            );
            Ok(())
        }
        DatasetCommand::Inspect { dataset, demo, png } => inspect(&dataset, demo, png),
        DatasetCommand::Export { format: ExportFormat::Lerobot, demos, out, python } => {
            export_lerobot(&demos, &out, &python)
        }
    }
}

fn inspect(dir: &std::path::Path, index: usize, png: Option<PathBuf>) -> anyhow::Result<()> {
    let path = dir.join("manifest.json");
    let manifest: Manifest = serde_json::from_str(
        &std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?,
    )
    .with_context(|| format!("{} is not a dataset manifest", path.display()))?;
    for (name, split) in [("train", &manifest.train), ("val", &manifest.val)] {
        println!("{name}: {} demonstrations, up to {} ticks", split.demos.len(), split.max_len);
        for d in &split.demos {
            let flow: Vec<&str> = d.segments.iter().map(|s| s.subtask.as_str()).collect();
            println!("  {:<28} {:>4} ticks  {}", d.name, d.length, flow.join(" > "));
        }
    }
    let Some(png) = png else { return Ok(()) };
    let entry = manifest.train.demos.get(index).with_context(|| {
        format!("--demo {index}: the training split has {} demonstrations", manifest.train.demos.len())
    })?;
    let data = Dataset::open(dir)?;
    let t = data.train.t;
    let demo = |values: &[f32], width: usize| values[index * t * width..(index + 1) * t * width].to_vec();
    let joints = demo(&data.train.joints, 16);
    let torques = demo(&data.train.torques, 16);
    let whole = demo(&data.train.tactile_whole, 1104);
    let len = entry.length;
    // Touch: how far each value is from where its baseline (0 counts) scales to, on average.
    let zero: Vec<f32> = (0..1104)
        .map(|v| {
            let taxel = v / 3;
            let patch = blindswitch_schemas::layout::SKIN
                .iter()
                .position(|p| (p.first_taxel..p.first_taxel + p.taxels).contains(&taxel))
                .unwrap_or(0);
            manifest.bounds.tactile.scale(patch * 3 + v % 3, 0.0)
        })
        .collect();
    let activity: Vec<f32> = (0..len)
        .map(|i| {
            whole[i * 1104..(i + 1) * 1104].iter().zip(&zero).map(|(v, z)| (v - z).abs()).sum::<f32>()
                / 1104.0
        })
        .collect();
    let amax = activity.iter().cloned().fold(1e-6f32, f32::max);

    blindswitch_figures::init()?;
    let root = BitMapBackend::new(&png, (1200, 960)).into_drawing_area();
    root.fill(&WHITE)?;
    let (head, body) = root.split_vertically(40);
    head.draw(&Text::new(
        format!("{} ({} ticks at 10 Hz), as the model sees it", entry.name, len),
        (14, 10),
        blindswitch_figures::title(),
    ))?;
    let panels = body.split_evenly((3, 1));
    let t_end = len.max(2) as f64 * 0.1;
    let joint_series = |values: &[f32]| -> Vec<Vec<(f64, f64)>> {
        (0..16).map(|j| (0..len).map(|i| (i as f64 * 0.1, f64::from(values[i * 16 + j]))).collect()).collect()
    };
    // (what the panel shows, its lines of (time, value), the top of its axis)
    type Panel<'a> = (&'a str, Vec<Vec<(f64, f64)>>, f64);
    let rows: [Panel; 3] = [
        ("joint angles (scaled 0-1)", joint_series(&joints), 1.0),
        ("joint torques (scaled 0-1)", joint_series(&torques), 1.0),
        (
            "touch: mean |value - baseline| (scaled)",
            vec![(0..len).map(|i| (i as f64 * 0.1, f64::from(activity[i]))).collect()],
            f64::from(amax) * 1.1,
        ),
    ];
    for (k, (panel, (what, lines, top))) in panels.iter().zip(rows).enumerate() {
        let mut chart = ChartBuilder::on(panel)
            .margin(10)
            .x_label_area_size(if k == 2 { 44 } else { 24 })
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..t_end, 0.0..top)?;
        blindswitch_figures::axes(&mut chart, (k == 2).then_some("time (s)"), what)?;
        let mut shown = [false; 5];
        for s in &entry.segments {
            let c = subtask_index(&s.subtask);
            let rect = Rectangle::new(
                [(s.start as f64 * 0.1, 0.0), ((s.end + 1) as f64 * 0.1, top)],
                SHADES[c].filled(),
            );
            let drawn = chart.draw_series(std::iter::once(rect))?;
            if k == 0 && !std::mem::replace(&mut shown[c], true) {
                let shade = SHADES[c];
                drawn
                    .label(blindswitch_analysis::plot::SUBTASKS[c].name())
                    .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 20, y + 6)], shade.filled()));
            }
        }
        for (j, line) in lines.into_iter().enumerate() {
            let c = if k == 2 {
                RGBColor(200, 30, 30)
            } else {
                let c = Palette99::pick(j).to_rgba();
                RGBColor(c.0, c.1, c.2)
            };
            chart.draw_series(LineSeries::new(line, c.stroke_width(2)))?;
        }
        if k == 0 {
            blindswitch_figures::legend(&mut chart, SeriesLabelPosition::UpperRight)?;
        }
    }
    root.present()?;
    println!("{}: {} ({} ticks)", png.display(), entry.name, len);
    Ok(())
}
