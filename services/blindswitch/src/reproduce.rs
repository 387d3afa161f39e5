//! `blindswitch reproduce`: the paper from nothing, as the stages of `blindswitch-stages`, each
//! one `blindswitch` command (its output in `<out>/logs/<stage>.log`, its stamp in
//! `<out>/stages/<stage>.json`).
//!
//! A stage's key covers its command line, the bytes of the repository files it reads
//! (configs, protocol) and the keys of the stages whose outputs it reads, so a run that was
//! killed goes on at the stage it was in (a training there resumes from its checkpoint, an
//! evaluation from its database), and a changed config reruns that stage and what follows.
//! The key does not cover the software: after changing the code, `--force` the stages it
//! touches (or `--fresh`).

use std::ffi::OsString;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use blindswitch_stages::{KeyBasis, Run, Stage};

/// Reproduce the paper from nothing: demonstrations, dataset, cue probe, autoencoders, the
/// four variants, the evaluation, Table I, the results document and the figures.
///
/// Every stage's outputs go under --out, and each stage whose inputs did not change since it
/// last succeeded is skipped: run it again after a kill (Ctrl-C stops the running stages
/// cleanly) and it goes on where it stopped. Logs are in <out>/logs/, the table in
/// <out>/table.txt, the document in <out>/results.md, the figures in <out>/figures/.
///
/// About 12 minutes on 2 cores with a release build (measured 2026-12-24 from a fresh clone:
/// collect 50 s, the four trainings 74-148 s each, the evaluation 161 s), and it gives the
/// shipped models' weights to the bit; --quick runs the same chain at small size (4
/// demonstrations, a few epochs, two short trials per variant) in about a minute, to check
/// the pipeline rather than the paper.
///
/// Examples:
///   blindswitch reproduce                            # into reproduce/
///   blindswitch reproduce --jobs 2                   # two trainings side by side
///   blindswitch reproduce --quick --out /tmp/quick
///   blindswitch reproduce --force variant-iii        # train variant III again, then what needs it
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct ReproduceArgs {
    /// Where every stage's outputs go.
    #[arg(long, default_value = "reproduce")]
    out: PathBuf,
    /// Stages run side by side at most (the trainings and analyses; a stage that runs a rig
    /// runs alone, since its hub takes the rig's port).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u16).range(1..))]
    jobs: u16,
    /// The whole chain at small size: 4 demonstrations, 5 autoencoder and 40 policy epochs,
    /// two 15 s trials per variant (deploy/protocols/quick.toml) without recordings.
    #[arg(long)]
    quick: bool,
    /// Run these stages again even if their inputs did not change (comma-separated; `list`
    /// prints the stages).
    #[arg(long, value_delimiter = ',')]
    force: Vec<String>,
    /// Run every stage again.
    #[arg(long)]
    fresh: bool,
}

const VARIANTS: [&str; 4] = ["i", "ii", "iii", "iv"];

fn os(args: &[&str]) -> Vec<OsString> {
    args.iter().map(OsString::from).collect()
}

fn path_arg(p: &Path) -> OsString {
    p.as_os_str().to_owned()
}

/// The stages, in an order that respects `after`.
fn plan(out: &Path, quick: bool) -> Vec<Stage> {
    let demos = out.join("demos");
    let dataset = out.join("dataset");
    let models = out.join("models");
    let figures = out.join("figures");
    let autoencoders = models.join("autoencoders.safetensors");
    let db = out.join("results.sqlite");
    let protocol =
        PathBuf::from(if quick { "deploy/protocols/quick.toml" } else { "deploy/protocols/paper.toml" });
    let mut stages = Vec::new();

    let mut collect = os(&["collect", "--out"]);
    collect.push(path_arg(&demos));
    if quick {
        collect.extend(os(&["--objects", "trained-a,trained-b", "--positions", "2", "--reps", "1"]));
    }
    stages.push(Stage {
        name: "collect".into(),
        what: format!("{} teacher demonstrations on the sim rig", if quick { 4 } else { 40 }),
        args: collect,
        reads: vec![],
        after: vec![],
        outputs: vec![demos.clone()],
        stdout_to: None,
        alone: true,
    });

    let mut build = os(&["dataset", "build", "--demos"]);
    build.extend([path_arg(&demos), "--out".into(), path_arg(&dataset)]);
    if quick {
        // One of the four held out: the figures plot a validation demonstration.
        build.extend(os(&["--val-fraction", "0.25"]));
    }
    stages.push(Stage {
        name: "dataset".into(),
        what: "10 Hz tensors and the split".into(),
        args: build,
        reads: vec![],
        after: vec!["collect".into()],
        outputs: vec![dataset.join("manifest.json")],
        stdout_to: None,
        alone: false,
    });

    let mut cues = os(&["analyze", "cues", "--demos"]);
    cues.extend([path_arg(&demos), "--png".into(), path_arg(&figures.join("cues.png"))]);
    stages.push(Stage {
        name: "cues".into(),
        what: "can each modality tell an opened cap where an attempt ends".into(),
        args: cues,
        reads: vec![],
        after: vec!["collect".into()],
        outputs: vec![figures.join("cues.png"), out.join("cues.txt")],
        stdout_to: Some(out.join("cues.txt")),
        alone: false,
    });

    // `train CONFIG --dataset D [--autoencoders A] --out OUT [--epochs N]`.
    let train = |config: &Path, autoencoders: Option<&Path>, out: &Path, quick_epochs: &str| {
        let mut args = os(&["train"]);
        args.extend([path_arg(config), "--dataset".into(), path_arg(&dataset)]);
        if let Some(ae) = autoencoders {
            args.extend(["--autoencoders".into(), path_arg(ae)]);
        }
        args.extend(["--out".into(), path_arg(out)]);
        if quick {
            args.extend(os(&["--epochs", quick_epochs]));
        }
        args
    };

    let ae_config = PathBuf::from("deploy/train/autoencoders.toml");
    let ae = train(&ae_config, None, &autoencoders, "5");
    stages.push(Stage {
        name: "autoencoders".into(),
        what: "the tactile autoencoders".into(),
        args: ae,
        reads: vec![ae_config],
        after: vec!["dataset".into()],
        outputs: vec![autoencoders.clone()],
        stdout_to: None,
        alone: false,
    });

    let mut model_files = Vec::new();
    for v in VARIANTS {
        let config = PathBuf::from(format!("deploy/train/variant-{v}.toml"));
        let model = models.join(format!("variant-{v}.safetensors"));
        stages.push(Stage {
            name: format!("variant-{v}"),
            what: format!("policy variant {}", v.to_uppercase()),
            args: train(&config, Some(&autoencoders), &model, "40"),
            reads: vec![config],
            after: vec!["dataset".into(), "autoencoders".into()],
            outputs: vec![model.clone()],
            stdout_to: None,
            alone: false,
        });
        model_files.push(model);
    }

    let mut models_arg = OsString::new();
    for (i, m) in model_files.iter().enumerate() {
        if i > 0 {
            models_arg.push(",");
        }
        models_arg.push(m);
    }
    let mut eval = os(&["eval", "--models"]);
    eval.extend([models_arg, "--protocol".into(), path_arg(&protocol), "--db".into(), path_arg(&db)]);
    let mut recordings = OsString::from("supervisor.recordings=");
    recordings.push(out.join("recordings"));
    eval.extend(["--set".into(), recordings]);
    if quick {
        eval.extend(os(&["--set", "supervisor.record=false"]));
    }
    stages.push(Stage {
        name: "eval".into(),
        what: format!("the four variants in closed loop on {}", protocol.display()),
        args: eval,
        reads: vec![protocol],
        after: VARIANTS.iter().map(|v| format!("variant-{v}")).collect(),
        outputs: vec![db.clone()],
        stdout_to: None,
        alone: true,
    });

    for (name, what, extra, file) in [
        ("table", "Table I", &[][..], "table.txt"),
        ("results", "the results document beside the paper's", &["--markdown"][..], "results.md"),
    ] {
        let mut args = os(&["results", "--db"]);
        args.push(path_arg(&db));
        args.extend(os(extra));
        stages.push(Stage {
            name: name.into(),
            what: what.into(),
            args,
            reads: vec![],
            after: vec!["eval".into()],
            outputs: vec![out.join(file)],
            stdout_to: Some(out.join(file)),
            alone: false,
        });
    }

    let variant_i = &model_files[0];
    for (name, png) in [("attention", "attention.png"), ("pca", "pca.png")] {
        let mut args = os(&["analyze", name, "--model"]);
        args.extend([path_arg(variant_i), "--dataset".into(), path_arg(&dataset), "--png".into()]);
        args.push(path_arg(&figures.join(png)));
        stages.push(Stage {
            name: format!("figure-{name}"),
            what: format!("variant I's {}", if name == "pca" { "hidden states (PCA)" } else { "attention" }),
            args,
            reads: vec![],
            after: vec!["dataset".into(), "variant-i".into()],
            outputs: vec![figures.join(png)],
            stdout_to: None,
            alone: false,
        });
    }
    stages
}

/// What the keys cover besides the stages: this tool, its version, and the run's size.
fn basis(quick: bool) -> KeyBasis {
    KeyBasis {
        tool: format!("blindswitch reproduce 1\0{}", env!("CARGO_PKG_VERSION")),
        mode: format!("quick={quick}"),
    }
}

pub async fn reproduce(args: ReproduceArgs) -> anyhow::Result<()> {
    let stages = plan(&args.out, args.quick);
    let names: Vec<&str> = stages.iter().map(|s| s.name.as_str()).collect();
    if args.force.iter().any(|f| f == "list") {
        for s in &stages {
            println!("{:<17} {}", s.name, s.what);
        }
        return Ok(());
    }
    for f in &args.force {
        if !names.contains(&f.as_str()) {
            return Err(crate::BadArgument(format!(
                "--force {f}: no such stage (the stages are {})",
                names.join(", ")
            ))
            .into());
        }
    }
    let run = Run {
        exe: std::env::current_exe().context("find the blindswitch binary")?,
        out: args.out.clone(),
        root: PathBuf::from("."),
        basis: basis(args.quick),
        jobs: args.jobs,
        force: args.force.clone(),
        fresh: args.fresh,
        // The log is the stage's record: each command's own info lines, and zenoh's warnings.
        env: vec![("BS_LOG".into(), std::env::var_os("BS_LOG").unwrap_or_else(|| "info,zenoh=warn".into()))],
    };
    let cancel = blindswitch_bus::shutdown::on_signals();
    let summary = blindswitch_stages::run(&stages, &run, &cancel).await?;

    println!("\nreproduce{}: {}", if args.quick { " --quick" } else { "" }, args.out.display());
    print!("{}", summary.table());
    if let Some((stage, why)) = summary.failure() {
        bail!("stage {stage} {why}; fix it and run the same command again to go on");
    }
    if !summary.complete() {
        bail!("stopped before the end: run the same command again to go on where it stopped");
    }
    let table = args.out.join("table.txt");
    if let Ok(text) = std::fs::read_to_string(&table) {
        print!("\n{text}");
    }
    println!(
        "results: {}, {}; figures: {}",
        table.display(),
        args.out.join("results.md").display(),
        args.out.join("figures").display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::collections::HashMap;

    use super::*;

    #[test]
    fn stages_come_after_what_they_read_and_keys_follow_their_inputs() {
        let out = Path::new("/tmp/r");
        let stages = plan(out, true);
        let mut seen = Vec::new();
        for s in &stages {
            for d in &s.after {
                assert!(seen.contains(d), "{} comes before {d}", s.name);
            }
            seen.push(s.name.clone());
        }
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let keys = blindswitch_stages::keys(&stages, &basis(true), &root).unwrap();
        // Another dataset changes the key of every stage that reads it, directly or through
        // another stage, and of none other.
        let mut changed = HashMap::new();
        for s in &stages {
            let k = if s.name == "dataset" {
                "other".to_owned()
            } else {
                blindswitch_stages::key_of(s, &changed, &basis(true), &root).unwrap()
            };
            changed.insert(s.name.clone(), k);
        }
        let before_dataset = ["collect", "cues"];
        for s in stages.iter().filter(|s| s.name != "dataset") {
            let differs = changed[&s.name] != keys[&s.name];
            assert_eq!(differs, !before_dataset.contains(&s.name.as_str()), "{}", s.name);
        }
        // Quick and full runs never share a stamp.
        let full = plan(out, false);
        assert_ne!(
            blindswitch_stages::key_of(&full[0], &HashMap::new(), &basis(false), &root).unwrap(),
            keys["collect"]
        );
    }
}
