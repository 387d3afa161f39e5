//! `dataset`: turn demonstrations into model-ready tensors, and look at them.

use std::path::PathBuf;

use anyhow::Context;
use blindswitch_dataset::{build, BuildOptions, Dataset, Manifest};
use plotters::prelude::*;

use crate::plot::{subtask_index, SHADES};

/// Build and inspect datasets.
///
/// Examples:
///   blindswitch dataset build --demos demos --out dataset
///   blindswitch dataset inspect --dataset dataset --demo 0 --png demo0.png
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

pub fn dataset(args: DatasetArgs) -> anyhow::Result<()> {
    match args.command {
        DatasetCommand::Build { demos, out, val_fraction, seed } => {
            let started = blindswitch_bus::clock::wall_instant();
            let report = build(&BuildOptions { demos_dir: demos, out_dir: out.clone(), val_fraction, seed })?;
            for (path, why) in &report.skipped {
                eprintln!("skipped {}: {why}", path.display());
            }
            let m = &report.manifest;
            println!(
                "{}: {} train + {} val demonstrations ({} + {} max ticks), {} skipped, hash {} ({:.1} s)",
                out.display(),
                m.train.demos.len(),
                m.val.demos.len(),
                m.train.max_len,
                m.val.max_len,
                report.skipped.len(),
                &m.content_hash[..16],
                started.elapsed().as_secs_f64()
            );
            Ok(())
        }
        DatasetCommand::Inspect { dataset, demo, png } => inspect(&dataset, demo, png),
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

    let (w, h) = (1200u32, 900u32);
    let root = BitMapBackend::new(&png, (w, h)).into_drawing_area();
    root.fill(&WHITE)?;
    let panels = root.split_evenly((3, 1));
    let x = |i: usize| (i as f64 / len.max(2) as f64 * f64::from(w)) as i32;
    for panel in &panels {
        let ph = panel.dim_in_pixel().1 as i32;
        for s in &entry.segments {
            let c = subtask_index(&s.subtask);
            panel.draw(&Rectangle::new([(x(s.start), 0), (x(s.end + 1), ph)], SHADES[c].filled()))?;
        }
    }
    let line = |panel: &DrawingArea<BitMapBackend, plotters::coord::Shift>,
                values: &[f32],
                lo: f32,
                hi: f32,
                color: RGBColor|
     -> anyhow::Result<()> {
        let ph = panel.dim_in_pixel().1 as f32;
        let pts: Vec<(i32, i32)> =
            values.iter().enumerate().map(|(i, v)| (x(i), (ph - (v - lo) / (hi - lo) * ph) as i32)).collect();
        panel.draw(&PathElement::new(pts, color.stroke_width(2)))?;
        Ok(())
    };
    for j in 0..16 {
        let color = Palette99::pick(j).to_rgba();
        let color = RGBColor(color.0, color.1, color.2);
        line(&panels[0], &(0..len).map(|i| joints[i * 16 + j]).collect::<Vec<_>>(), 0.0, 1.0, color)?;
        line(&panels[1], &(0..len).map(|i| torques[i * 16 + j]).collect::<Vec<_>>(), 0.0, 1.0, color)?;
    }
    line(&panels[2], &activity, 0.0, amax * 1.1, RGBColor(200, 30, 30))?;
    root.present()?;
    println!("{}: {} ({} ticks)", png.display(), entry.name, len);
    Ok(())
}
