//! `tactile zero`: the skin's no-contact baselines, recorded into the file the rig profile's
//! `[calibration] skin` names.

use std::path::PathBuf;

use anyhow::Context;
use blindswitch_bus::cli::BusArgs;
use blindswitch_calibration::{Calibration, CalibrationSettings, SkinBaseline};

/// The skin's calibration.
#[derive(Debug, clap::Args)]
pub struct TactileArgs {
    #[command(subcommand)]
    command: TactileCommand,
}

#[derive(Debug, clap::Subcommand)]
enum TactileCommand {
    Zero(ZeroArgs),
}

/// Record the skin's no-contact baselines from the XELA server: open the hand, make sure
/// nothing touches the skin, then run this. The tactile driver refuses to start without the
/// file; every recording carries it. Run it again after the skin was re-mounted or the XELA
/// server re-configured: it prints how far each value moved from the previous file.
///
/// Examples:
///   blindswitch --rig real tactile zero
///   blindswitch --rig emulated tactile zero --seconds 2 --out calibration/emu0/skin.json
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
struct ZeroArgs {
    /// How long to average, in seconds.
    #[arg(long, default_value_t = 3.0)]
    seconds: f64,
    /// Where to write; by default the file the profile's `[calibration] skin` names.
    #[arg(long)]
    out: Option<PathBuf>,
}

pub async fn tactile(bus: &BusArgs, args: TactileArgs) -> anyhow::Result<()> {
    let TactileCommand::Zero(args) = args.command;
    let profile = bus.profile()?;
    let settings: CalibrationSettings = profile.section(blindswitch_calibration::SECTION)?;
    let out = match args.out {
        Some(out) => out,
        None => Calibration::skin_path(&settings, &profile.origin)?,
    };
    let previous = SkinBaseline::load(&out).ok();
    let baseline = blindswitch_tactile::record_baseline(&profile, args.seconds).await?;
    let noise = baseline.std_counts.iter().sum::<f64>() / baseline.std_counts.len() as f64;
    let worst = baseline.std_counts.iter().cloned().fold(0.0f64, f64::max);
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    std::fs::write(&out, serde_json::to_string_pretty(&baseline)?)
        .with_context(|| format!("cannot write {}", out.display()))?;
    println!(
        "{} frames from {} averaged into {}: noise mean {noise:.2} counts, largest {worst:.2}",
        baseline.frames,
        baseline.url,
        out.display()
    );
    if let Some((prev, _)) = previous {
        let (i, moved) = baseline
            .mean_counts
            .iter()
            .zip(&prev.mean_counts)
            .map(|(a, b)| (a - b).abs())
            .enumerate()
            .fold((0, 0.0f64), |best, (i, d)| if d > best.1 { (i, d) } else { best });
        println!(
            "largest change from the previous file: {moved:.1} counts (taxel {}, axis {})",
            i / 3,
            ["x", "y", "z"][i % 3]
        );
    }
    Ok(())
}
