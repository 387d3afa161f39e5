//! `train`: the autoencoders and the policy variants from their configs.

use std::ops::ControlFlow;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::Context;
use blindswitch_training::config::TrainConfig;
use blindswitch_training::{train_autoencoders, train_policy, Progress};

/// Train the autoencoders or a policy variant from a config in deploy/train/.
///
/// A `kind = "autoencoders"` config trains both tactile autoencoders (whole hand 1104 -> 10,
/// thumb 186 -> 10); a `kind = "policy"` config trains one attention-LSTM variant on their
/// features and writes a self-describing model file (safetensors + JSON metadata) that the
/// encoder and policy services run as it is. Configs run in the order given. A policy run
/// checkpoints every few hundred epochs next to its output and resumes from there when
/// started again with the same config and data (unless --fresh).
///
/// Examples:
///   blindswitch collect && blindswitch dataset build
///   blindswitch train deploy/train/autoencoders.toml
///   blindswitch train deploy/train/variant-{i,ii,iii,iv}.toml
///   blindswitch train deploy/train/variant-i.toml --epochs 500 --out /tmp/quick.safetensors
///   blindswitch train deploy/train/variant-ii.toml --seed 1 --out models/seeds/variant-ii-seed1.safetensors
///   blindswitch train deploy/train/variant-iv.toml --dataset dataset-nominal \
///       --autoencoders models/nominal/autoencoders.safetensors --out models/nominal/variant-iv.safetensors
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct TrainArgs {
    /// Config files.
    #[arg(required = true)]
    configs: Vec<PathBuf>,
    /// Dataset folder (instead of the config's).
    #[arg(long)]
    dataset: Option<PathBuf>,
    /// Epochs (instead of the config's).
    #[arg(long)]
    epochs: Option<usize>,
    /// Output file (instead of the config's; only with one config).
    #[arg(long)]
    out: Option<PathBuf>,
    /// The autoencoders a policy is trained on (instead of the config's), e.g. those trained
    /// on another rig's demonstrations.
    #[arg(long)]
    autoencoders: Option<PathBuf>,
    /// Seed (instead of the config's): a policy's initial weights and input noise, the
    /// autoencoders' initialisation and shuffling; e.g. to train one variant several times
    /// and see how far its results move with the seed. A policy trained with another seed
    /// than its config's is named for it (`variant-i-seed2`), so results tell the seeds apart.
    #[arg(long)]
    seed: Option<u64>,
    /// Start over even when a checkpoint exists.
    #[arg(long)]
    fresh: bool,
}

fn show(bar: &indicatif::ProgressBar, p: Progress) {
    bar.set_position(p.epoch as u64);
    if p.epoch % 10 == 0 || p.epoch == p.epochs {
        bar.set_message(format!(
            "loss {:.5}  val {:.5}  best {:.5}",
            p.train_loss, p.val_loss, p.best_val_loss
        ));
    }
}

/// Set by Ctrl-C: the policy run checkpoints and stops at the end of its epoch.
static STOP: AtomicBool = AtomicBool::new(false);

pub async fn train(args: TrainArgs) -> anyhow::Result<()> {
    tokio::spawn(async {
        if tokio::signal::ctrl_c().await.is_ok() {
            eprintln!("stopping after this epoch (Ctrl-C again to quit at once)");
            STOP.store(true, Ordering::Relaxed);
            if tokio::signal::ctrl_c().await.is_ok() {
                std::process::exit(130);
            }
        }
    });
    tokio::task::spawn_blocking(move || run(args)).await?
}

fn run(args: TrainArgs) -> anyhow::Result<()> {
    if args.out.is_some() && args.configs.len() > 1 {
        anyhow::bail!("--out names one file: give one config with it");
    }
    for path in &args.configs {
        let mut config = TrainConfig::load(path)?;
        let started = blindswitch_bus::clock::wall_instant();
        match &mut config {
            TrainConfig::Autoencoders(cfg) => {
                if let Some(d) = &args.dataset {
                    cfg.dataset = d.clone();
                }
                if let Some(e) = args.epochs {
                    cfg.epochs = e;
                }
                if let Some(o) = &args.out {
                    cfg.out = o.clone();
                }
                if let Some(s) = args.seed {
                    cfg.seed = s;
                }
                let pb = blindswitch_rig::progress::bar(cfg.epochs, "autoencoders");
                let file = train_autoencoders(cfg, |p| show(&pb, p))
                    .with_context(|| format!("training {}", path.display()))?;
                pb.finish();
                println!(
                    "{}: whole {} -> {} (val MSE {:.6}), thumb {} -> {} (val MSE {:.6}), best epoch {} of {} ({:.1} s)",
                    cfg.out.display(),
                    file.meta.ae_whole.input,
                    file.meta.ae_whole.features,
                    file.meta.val_mse[0],
                    file.meta.ae_thumb.input,
                    file.meta.ae_thumb.features,
                    file.meta.val_mse[1],
                    file.meta.training.best_epoch,
                    cfg.epochs,
                    started.elapsed().as_secs_f64()
                );
            }
            TrainConfig::Policy(cfg) => {
                if let Some(d) = &args.dataset {
                    cfg.dataset = d.clone();
                }
                if let Some(e) = args.epochs {
                    cfg.optim.epochs = e;
                }
                if let Some(o) = &args.out {
                    cfg.out = o.clone();
                }
                if let Some(a) = &args.autoencoders {
                    cfg.autoencoders = a.clone();
                }
                seed_policy(cfg, args.seed);
                let pb = blindswitch_rig::progress::bar(cfg.optim.epochs, &cfg.name);
                let report = train_policy(cfg, args.fresh, |p| {
                    show(&pb, p);
                    if STOP.load(Ordering::Relaxed) {
                        ControlFlow::Break(())
                    } else {
                        ControlFlow::Continue(())
                    }
                })
                .with_context(|| format!("training {}", path.display()))?;
                pb.finish();
                let t = &report.model.meta.training;
                if report.resumed_from > 0 {
                    println!("resumed from epoch {}", report.resumed_from);
                }
                println!(
                    "{}: variant {} ({} inputs), best epoch {} of {}: val loss {:.6}, train loss {:.6}, loop gap {:.4} ({:.1} s)",
                    cfg.out.display(),
                    cfg.variant,
                    report.model.meta.lstm.inputs(),
                    t.best_epoch,
                    t.epochs,
                    t.best_val_loss,
                    t.train_loss,
                    report.loop_gap,
                    started.elapsed().as_secs_f64()
                );
            }
        }
    }
    Ok(())
}

/// `--seed` for a policy config: replaces its seed, and names a model trained with another
/// seed than the config's for that seed (the name is only metadata: the weights are the same).
fn seed_policy(cfg: &mut blindswitch_training::PolicyConfig, seed: Option<u64>) {
    if let Some(s) = seed {
        if s != cfg.seed {
            cfg.name = format!("{}-seed{s}", cfg.name);
        }
        cfg.seed = s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_policy_trained_with_another_seed_is_named_for_it() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/train/variant-i.toml");
        let Ok(TrainConfig::Policy(base)) = TrainConfig::load(&path) else {
            panic!("{} is a policy config", path.display());
        };
        let named = |seed| {
            let mut cfg = base.clone();
            seed_policy(&mut cfg, seed);
            (cfg.name, cfg.seed)
        };
        assert_eq!(named(Some(2)), ("variant-i-seed2".to_owned(), 2));
        assert_eq!(named(Some(base.seed)), ("variant-i".to_owned(), base.seed));
        assert_eq!(named(None), ("variant-i".to_owned(), base.seed));
    }
}
