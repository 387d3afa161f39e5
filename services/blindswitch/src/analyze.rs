//! `analyze`: what a trained model attends to and how its hidden state moves (the paper's
//! Fig. 7 and Fig. 8), the cue probe and the sensitivity table, as PNG and text: the
//! arguments and the printing; blindswitch-analysis measures and draws.

use std::path::{Path, PathBuf};

use blindswitch_analysis::attention::{self, Flick, Plotted};
use blindswitch_analysis::{cues, pca, sensitivity};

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
        levels: Vec<sensitivity::Level>,
        /// Only the trials of this protocol (by name).
        #[arg(long, default_value = "paper")]
        protocol: String,
        /// The PNG to write.
        #[arg(long, default_value = "sensitivity.png")]
        png: PathBuf,
    },
}

/// The teacher's flick, from the simulated scene the demonstrations were made in.
const FLICK: Flick =
    Flick { from_rad: blindswitch_sim::scene::FLICK_FROM_RAD, to_rad: blindswitch_sim::scene::FLICK_TO_RAD };

pub fn analyze(args: AnalyzeArgs) -> anyhow::Result<()> {
    match args.command {
        AnalyzeCommand::Attention { model, dataset, demo, recording, png } => match recording {
            Some(rec) => attention_of_trial(&rec, &png),
            None => {
                let a = attention::of_demo(&model, &dataset, demo, &png)?;
                print_plotted(&a.plot);
                println!("{}: attention of {} over {} ({} ticks)", png.display(), a.model, a.demo, a.ticks);
                Ok(())
            }
        },
        AnalyzeCommand::Pca { model, dataset, png } => {
            let h = pca::pca(&model, &dataset, &png)?;
            println!("{}: {} hidden states of {} on PC1/PC2", png.display(), h.points, h.model);
            Ok(())
        }
        AnalyzeCommand::Cues { demos, png, list } => print_cues(&demos, &png, list),
        AnalyzeCommand::Sensitivity { levels, protocol, png } => {
            let s = sensitivity::sensitivity(&levels, &protocol, &png)?;
            print!("{}", s.markdown);
            println!("{}: complete success (solid) and opening (dashed) against imperfection level, per variant and object set", png.display());
            Ok(())
        }
    }
}

fn print_plotted(p: &Plotted) {
    println!("{}: {} ticks ({:.1} s)", p.title, p.ticks, p.seconds);
}

fn attention_of_trial(recording: &Path, png: &Path) -> anyhow::Result<()> {
    let a = attention::of_trial(recording, png, FLICK)?;
    print_plotted(&a.plot);
    println!("{}: attention over {} ticks of {}", png.display(), a.ticks, recording.display());
    // The paper's Fig. 7: right after an opening motion the model attends to the thumb.
    println!("thumb-tactile attention: {:.3} over the trial", a.thumb_mean);
    for (k, at) in a.attempts.iter().enumerate() {
        // What the thumb felt where the attempt ended (the cue the stop/retract decision needs)
        // and how far back the policy commanded the thumb (the teacher's return is the
        // placement's `return_rad`).
        println!(
            "  flick {} ends at {:.1} s: {:.3} in the second after it; thumb z counts {}, thumb abduction commanded {:.3} rad, lid up to {:.3} rad, slide {:+.1} mm",
            k + 1,
            at.end_s,
            at.thumb_after,
            if a.touch_recorded { format!("{:.0}", at.thumb_z_counts) } else { "not recorded".to_string() },
            at.thumb_commanded_rad,
            at.lid_max_rad,
            1e3 * at.slide_m
        );
    }
    Ok(())
}

fn print_cues(dir: &Path, png: &Path, list: bool) -> anyhow::Result<()> {
    let read = cues::read_demos(dir)?;
    for (path, e) in &read.skipped {
        eprintln!("skipped {}: {e}", path.display());
    }
    let demos = &read.demos;
    let report = cues::probe(demos);
    let opened = report.attempts.iter().filter(|a| a.opened).count();
    println!(
        "{} opening attempts in {} demonstrations ({opened} opened, {} not); leave-one-out kernel ridge:",
        report.attempts.len(),
        demos.len(),
        report.attempts.len() - opened
    );
    println!("{:<14} {:>10} {:>14}", "modality", "at switch", "switch..+0.2 s");
    for (name, acc) in cues::MODALITIES.iter().zip(report.accuracy) {
        println!("{name:<14} {:>9.1}% {:>13.1}%", 100.0 * acc.at_switch, 100.0 * acc.after);
    }
    let plotted = cues::plot(demos, &report, png)?;
    println!(
        "{}: the thumb's summed z counts from {:.1} s before to {:.1} s after the switching tick, \
         {} opened and {} not opened attempts",
        png.display(),
        cues::PLOT_BEFORE as f64 * 0.1,
        cues::AFTER_TICKS as f64 * 0.1,
        plotted.opened,
        plotted.not_opened
    );
    if list {
        println!(
            "{:<36} {:>6} {:>7}  thumb z counts from 0.5 s before to 0.2 s after",
            "demonstration", "s", "opened"
        );
        for a in &report.attempts {
            let Some(d) = demos.iter().find(|d| d.name == a.demo) else { continue };
            let p: Vec<String> = (a.switch.saturating_sub(5)..=a.switch + cues::AFTER_TICKS)
                .map(|t| format!("{:.0}", cues::thumb_pressure(d, t)))
                .collect();
            println!("{:<36} {:>6.1} {:>7}  {}", a.demo, a.switch as f64 * 0.1, a.opened, p.join(" "));
        }
    }
    Ok(())
}
