//! `blindswitch reproduce`: the paper from nothing, as stages whose outputs are keyed by their
//! inputs.
//!
//! Each stage is one `blindswitch` command run as a child process (its output in
//! `<out>/logs/<stage>.log`). When it succeeds, `<out>/stages/<stage>.json` records the key
//! of its inputs: the stage's command line, the bytes of the files it reads from the
//! repository (configs, protocol) and the keys of the stages it reads the outputs of. A stage
//! whose key is unchanged and whose outputs are all there is skipped, so a run that was
//! killed goes on at the stage it was in (a training there resumes from its checkpoint, an
//! evaluation from its database), and a changed config reruns that stage and what follows.
//! The key does not cover the software: after changing the code, `--force` the stages it
//! touches (or `--fresh`).

use std::collections::{BTreeMap, HashMap};
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use sha2::{Digest, Sha256};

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

/// One stage: a `blindswitch` command, what it reads and what it must leave.
#[derive(Debug, Clone)]
struct Stage {
    name: String,
    /// What it does, for the progress view.
    what: String,
    args: Vec<OsString>,
    /// Files of the repository whose bytes are part of the key.
    reads: Vec<PathBuf>,
    /// Stages whose outputs it reads (their keys are part of its key).
    after: Vec<String>,
    /// What must exist for a stamp to count.
    outputs: Vec<PathBuf>,
    /// The command's stdout is this output (written whole once the command succeeded).
    stdout_to: Option<PathBuf>,
    /// It starts a rig (hub, world): no other such stage at the same time.
    rig: bool,
}

/// What a stage's success leaves in `<out>/stages/`.
#[derive(Debug, serde::Serialize, serde::Deserialize)]
struct Stamp {
    stage: String,
    key: String,
    wall_s: f64,
    finished_at: String,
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
        rig: true,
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
        rig: false,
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
        rig: false,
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
        rig: false,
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
            rig: false,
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
        rig: true,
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
            rig: false,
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
            rig: false,
        });
    }
    stages
}

/// The key of a stage's inputs, given the keys of the stages before it; its files are read
/// relative to `root` (the working directory, where deploy/ is).
fn key_of(stage: &Stage, keys: &HashMap<String, String>, quick: bool, root: &Path) -> anyhow::Result<String> {
    let mut h = Sha256::new();
    h.update(format!(
        "blindswitch reproduce 1\0{}\0{}\0quick={quick}\0",
        env!("CARGO_PKG_VERSION"),
        stage.name
    ));
    for a in &stage.args {
        h.update(a.as_encoded_bytes());
        h.update([0]);
    }
    for file in &stage.reads {
        let bytes = std::fs::read(root.join(file))
            .with_context(|| format!("read {} (an input of stage {})", file.display(), stage.name))?;
        h.update(file.as_os_str().as_encoded_bytes());
        h.update(Sha256::digest(&bytes));
    }
    for dep in &stage.after {
        let k = keys.get(dep).with_context(|| format!("stage {} comes before {dep}", stage.name))?;
        h.update(k.as_bytes());
    }
    Ok(format!("{:x}", h.finalize()))
}

fn stamp_path(out: &Path, stage: &str) -> PathBuf {
    out.join("stages").join(format!("{stage}.json"))
}

/// The stage's stamp, if it says the stage already ran on these inputs.
fn done_before(out: &Path, stage: &Stage, key: &str) -> Option<Stamp> {
    let text = std::fs::read_to_string(stamp_path(out, &stage.name)).ok()?;
    let stamp: Stamp = serde_json::from_str(&text).ok()?;
    (stamp.key == key && stage.outputs.iter().all(|p| p.exists())).then_some(stamp)
}

#[derive(Debug)]
enum Outcome {
    Skipped(Stamp),
    Ran(f64),
    Failed(String),
    Stopped,
}

struct Running {
    /// Its place in the plan.
    idx: usize,
    stage: Stage,
    key: String,
    child: tokio::process::Child,
    started: std::time::Instant,
    bar: ProgressBar,
}

/// Starts a stage's command, its stdout and stderr to its log (stdout to a part file when
/// stdout is the stage's output).
fn start(exe: &Path, out: &Path, stage: &Stage) -> anyhow::Result<tokio::process::Child> {
    let logs = out.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("create {}", logs.display()))?;
    for o in &stage.outputs {
        if let Some(parent) = o.parent() {
            std::fs::create_dir_all(parent).with_context(|| format!("create {}", parent.display()))?;
        }
    }
    let log_path = logs.join(format!("{}.log", stage.name));
    let log = std::fs::File::create(&log_path).with_context(|| format!("create {}", log_path.display()))?;
    let stdout = match &stage.stdout_to {
        Some(file) => {
            std::fs::File::create(part(file)).with_context(|| format!("create {}", part(file).display()))?
        }
        None => log.try_clone().with_context(|| format!("open {} twice", log_path.display()))?,
    };
    let child = tokio::process::Command::new(exe)
        .args(&stage.args)
        .stdin(std::process::Stdio::null())
        .stdout(stdout)
        .stderr(log)
        // The log is the stage's record: each command's own info lines, and zenoh's warnings.
        .env("BS_LOG", std::env::var("BS_LOG").unwrap_or_else(|_| "info,zenoh=warn".into()))
        .kill_on_drop(true)
        .spawn()
        .with_context(|| format!("start {} for stage {}", exe.display(), stage.name))?;
    Ok(child)
}

fn part(file: &Path) -> PathBuf {
    let mut p = file.as_os_str().to_owned();
    p.push(".part");
    PathBuf::from(p)
}

/// The last lines of a stage's log, for the error that names it.
fn log_tail(out: &Path, stage: &str) -> String {
    let path = out.join("logs").join(format!("{stage}.log"));
    let text = std::fs::read_to_string(&path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().rev().take(3).collect();
    let tail: Vec<&str> = lines.into_iter().rev().collect();
    format!("{} (last lines of {}: {})", tail.last().copied().unwrap_or(""), path.display(), tail.join(" | "))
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
    let exe = std::env::current_exe().context("find the blindswitch binary")?;
    std::fs::create_dir_all(args.out.join("stages"))
        .with_context(|| format!("create {}", args.out.display()))?;
    let cancel = blindswitch_bus::shutdown::on_signals();
    let started = blindswitch_bus::clock::wall_instant();

    let mut keys = HashMap::new();
    for s in &stages {
        let k = key_of(s, &keys, args.quick, Path::new("."))?;
        keys.insert(s.name.clone(), k);
    }
    let multi = MultiProgress::new();
    let style = ProgressStyle::with_template("{spinner} {prefix:<17} {msg} {elapsed}")
        .unwrap_or_else(|_| ProgressStyle::default_spinner());
    let mut outcomes: BTreeMap<usize, Outcome> = BTreeMap::new();
    let mut pending: Vec<usize> = (0..stages.len()).collect();
    let mut running: Vec<Running> = Vec::new();
    let mut failed = false;
    loop {
        // Start what can start: its stages before are done, a slot is free, no rig is up.
        let mut i = 0;
        while i < pending.len() && !failed && !cancel.is_cancelled() {
            let idx = pending[i];
            let stage = &stages[idx];
            let ready = stage.after.iter().all(|d| {
                names
                    .iter()
                    .position(|n| *n == d.as_str())
                    .and_then(|j| outcomes.get(&j))
                    .is_some_and(|o| matches!(o, Outcome::Skipped(_) | Outcome::Ran(_)))
            });
            if !ready {
                i += 1;
                continue;
            }
            let key = keys[&stage.name].clone();
            let forced = args.fresh || args.force.contains(&stage.name);
            if !forced {
                if let Some(stamp) = done_before(&args.out, stage, &key) {
                    say(
                        &multi,
                        format!(
                            "  {:<17} skipped: inputs unchanged since {} ({:.1} s then)",
                            stage.name, stamp.finished_at, stamp.wall_s
                        ),
                    );
                    outcomes.insert(idx, Outcome::Skipped(stamp));
                    pending.remove(i);
                    i = 0;
                    continue;
                }
            }
            let rig_busy = running.iter().any(|r| r.stage.rig);
            // A rig stage runs alone: its hub takes the rig's port.
            if running.len() >= usize::from(args.jobs) || rig_busy || (stage.rig && !running.is_empty()) {
                i += 1;
                continue;
            }
            let _ = std::fs::remove_file(stamp_path(&args.out, &stage.name));
            let child = start(&exe, &args.out, stage)?;
            let bar = multi.add(ProgressBar::new_spinner());
            bar.set_style(style.clone());
            bar.set_prefix(stage.name.clone());
            bar.set_message(stage.what.clone());
            bar.enable_steady_tick(Duration::from_millis(200));
            if multi.is_hidden() {
                say(&multi, format!("  {:<17} started: {}", stage.name, stage.what));
            }
            running.push(Running {
                idx,
                stage: stage.clone(),
                key,
                child,
                started: blindswitch_bus::clock::wall_instant(),
                bar,
            });
            pending.remove(i);
        }
        if running.is_empty() {
            break;
        }
        // Wait for the first running stage to end, or for a stop request.
        let ended = tokio::select! {
            r = first_exit(&mut running) => Some(r),
            _ = cancel.cancelled() => None,
        };
        let Some((pos, status)) = ended else {
            for mut r in running.drain(..) {
                stop_child(&mut r.child).await;
                r.bar.finish_with_message("stopped");
                outcomes.insert(r.idx, Outcome::Stopped);
            }
            break;
        };
        let r = running.remove(pos);
        let idx = r.idx;
        let wall = r.started.elapsed().as_secs_f64();
        match status {
            Ok(s) if s.success() => {
                if let Some(file) = &r.stage.stdout_to {
                    std::fs::rename(part(file), file).with_context(|| format!("write {}", file.display()))?;
                }
                let stamp = Stamp {
                    stage: r.stage.name.clone(),
                    key: r.key.clone(),
                    wall_s: wall,
                    finished_at: humantime::format_rfc3339_seconds(blindswitch_bus::clock::wall_time())
                        .to_string(),
                };
                let path = stamp_path(&args.out, &r.stage.name);
                std::fs::write(&path, serde_json::to_string_pretty(&stamp)?)
                    .with_context(|| format!("write {}", path.display()))?;
                r.bar.finish_with_message(format!("done in {wall:.1} s"));
                if multi.is_hidden() {
                    say(&multi, format!("  {:<17} done in {wall:.1} s", r.stage.name));
                }
                outcomes.insert(idx, Outcome::Ran(wall));
            }
            other => {
                let why = match other {
                    Ok(s) => format!("exited with {s}: {}", log_tail(&args.out, &r.stage.name)),
                    Err(e) => format!("could not be waited for: {e}"),
                };
                r.bar.finish_with_message(format!("FAILED after {wall:.1} s"));
                if multi.is_hidden() {
                    say(&multi, format!("  {:<17} FAILED after {wall:.1} s", r.stage.name));
                }
                outcomes.insert(idx, Outcome::Failed(why));
                failed = true;
            }
        }
    }
    multi.clear().ok();

    let total = started.elapsed().as_secs_f64();
    println!("\nreproduce{}: {}", if args.quick { " --quick" } else { "" }, args.out.display());
    println!("{:<17} {:<10} {:>9}", "stage", "", "wall s");
    let mut ran = 0.0;
    for (idx, s) in stages.iter().enumerate() {
        let (what, wall) = match outcomes.get(&idx) {
            Some(Outcome::Ran(w)) => {
                ran += w;
                ("ran", format!("{w:.1}"))
            }
            Some(Outcome::Skipped(st)) => ("skipped", format!("({:.1})", st.wall_s)),
            Some(Outcome::Failed(_)) => ("FAILED", String::new()),
            Some(Outcome::Stopped) => ("stopped", String::new()),
            None => ("waiting", String::new()),
        };
        println!("{:<17} {:<10} {:>9}", s.name, what, wall);
    }
    println!("wall time {total:.1} s (stages that ran: {ran:.1} s of work, --jobs {})", args.jobs);
    if let Some((idx, Outcome::Failed(why))) = outcomes.iter().find(|(_, o)| matches!(o, Outcome::Failed(_)))
    {
        bail!("stage {} {why}; fix it and run the same command again to go on", stages[*idx].name);
    }
    if cancel.is_cancelled() || outcomes.len() < stages.len() {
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

/// A line above the progress view, or on stdout where there is no view (not a terminal).
fn say(multi: &MultiProgress, line: String) {
    if multi.is_hidden() {
        println!("{line}");
    } else {
        let _ = multi.println(line);
    }
}

/// Waits until one of the running stages exits: its position and exit status.
async fn first_exit(running: &mut [Running]) -> (usize, std::io::Result<std::process::ExitStatus>) {
    loop {
        for (i, r) in running.iter_mut().enumerate() {
            match r.child.try_wait() {
                Ok(Some(status)) => return (i, Ok(status)),
                Ok(None) => {}
                Err(e) => return (i, Err(e)),
            }
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// Asks a stage's process to stop (SIGTERM: a training stops at the end of its epoch and
/// keeps its checkpoint, an evaluation stops its services), then kills it after 30 s.
async fn stop_child(child: &mut tokio::process::Child) {
    if let Some(pid) = child.id() {
        let _ = std::process::Command::new("kill").arg("-TERM").arg(pid.to_string()).status();
    }
    if tokio::time::timeout(Duration::from_secs(30), child.wait()).await.is_err() {
        let _ = child.kill().await;
    }
}

#[cfg(test)]
mod tests {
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
        let mut keys = HashMap::new();
        for s in &stages {
            let k = key_of(s, &keys, true, &root).unwrap();
            keys.insert(s.name.clone(), k);
        }
        // Another dataset changes the key of every stage that reads it, directly or through
        // another stage, and of none other.
        let mut changed = HashMap::new();
        for s in &stages {
            let k = if s.name == "dataset" {
                "other".to_owned()
            } else {
                key_of(s, &changed, true, &root).unwrap()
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
        assert_ne!(key_of(&full[0], &HashMap::new(), false, &root).unwrap(), keys["collect"]);
    }
}
