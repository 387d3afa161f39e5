//! A chain of commands whose outputs are keyed by their inputs.
//!
//! Each [`Stage`] is one command run as a child process, its output in
//! `<out>/logs/<stage>.log`. When it succeeds, `<out>/stages/<stage>.json` records the key of
//! its inputs: the stage's command line, the bytes of the files it reads and the keys of the
//! stages it reads the outputs of. A stage whose key is unchanged and whose outputs are all
//! there is skipped, so a run that was killed goes on at the stage it was in, and a changed
//! input reruns that stage and what follows. The key does not cover the program the stages
//! run: after changing it, force the stages it touches.
//!
//! Child processes rather than calls in this process, because a stage is what a user would
//! type (its log is that command's output, and a failed stage is rerun by hand from it), and
//! because stopping one (SIGTERM: a training keeps its checkpoint) must not stop the rest.

use std::collections::{BTreeMap, HashMap};
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::time::Duration;

use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use sha2::{Digest, Sha256};
use tokio_util::sync::CancellationToken;

/// One stage: a command, what it reads and what it must leave.
#[derive(Debug, Clone)]
pub struct Stage {
    /// Its name: the names of its log and stamp, and what `after` and forcing name.
    pub name: String,
    /// What it does, for the progress view.
    pub what: String,
    /// The command's arguments (the program is [`Run::exe`]).
    pub args: Vec<OsString>,
    /// Files whose bytes are part of the key, relative to [`Run::root`].
    pub reads: Vec<PathBuf>,
    /// Stages whose outputs it reads (their keys are part of its key); each comes before it in
    /// the plan.
    pub after: Vec<String>,
    /// What must exist for a stamp to count.
    pub outputs: Vec<PathBuf>,
    /// The command's stdout is this output (written whole once the command succeeded).
    pub stdout_to: Option<PathBuf>,
    /// It runs alone (a stage that starts a rig: its hub takes the rig's port).
    pub alone: bool,
}

/// What a stage's success leaves in `<out>/stages/`.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct Stamp {
    /// The stage's name.
    pub stage: String,
    /// The key of the inputs it ran on.
    pub key: String,
    /// How long it ran, in seconds.
    pub wall_s: f64,
    /// When it finished (RFC 3339).
    pub finished_at: String,
}

/// How a stage of a run ended.
#[derive(Debug, Clone)]
pub enum Outcome {
    /// Its inputs had not changed since the stamp.
    Skipped(Stamp),
    /// It ran and succeeded, in this many seconds.
    Ran(f64),
    /// It ran and failed: why, with its log's last lines.
    Failed(String),
    /// The run was stopped while it ran.
    Stopped,
}

/// A stage could not be keyed, started or recorded.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// A file could not be read, written or created.
    #[error("{action} {}: {source}", path.display())]
    File {
        /// What was being done ("read", "create", ...).
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// Why it failed.
        source: std::io::Error,
    },
    /// A stage names a stage after which it comes that is not before it in the plan.
    #[error("stage {stage} comes after {before}, which is not before it")]
    Order {
        /// The stage.
        stage: String,
        /// The stage it names.
        before: String,
    },
    /// A stage's command could not be started.
    #[error("start {} for stage {stage}: {source}", exe.display())]
    Start {
        /// The program.
        exe: PathBuf,
        /// The stage.
        stage: String,
        /// Why it could not start.
        source: std::io::Error,
    },
}

fn file_error(action: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> StageError {
    let path = path.to_owned();
    move |source| StageError::File { action, path, source }
}

/// How to run a plan.
#[derive(Debug, Clone)]
pub struct Run {
    /// The program every stage runs.
    pub exe: PathBuf,
    /// Where the logs (`logs/`) and stamps (`stages/`) go.
    pub out: PathBuf,
    /// Where the files the stages read are (`Stage::reads` is relative to it).
    pub root: PathBuf,
    /// What the keys cover besides the stages: the tool and its version, the mode of the run;
    /// runs with another basis never share a stamp.
    pub basis: KeyBasis,
    /// Stages side by side at most.
    pub jobs: u16,
    /// Run these stages even if their inputs did not change.
    pub force: Vec<String>,
    /// Run every stage.
    pub fresh: bool,
    /// Environment variables every stage gets.
    pub env: Vec<(OsString, OsString)>,
}

/// What a key covers besides the stage: hashed as `{tool}\0{stage}\0{mode}\0`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct KeyBasis {
    /// The tool and its version.
    pub tool: String,
    /// The run's mode (a size, a protocol).
    pub mode: String,
}

/// How a run ended: each stage's outcome in plan order, and its wall time.
#[derive(Debug, Clone)]
pub struct Summary {
    /// Every stage's name and outcome (`None`: it never started).
    pub outcomes: Vec<(String, Option<Outcome>)>,
    /// The run's wall time, in seconds.
    pub wall_s: f64,
    /// Whether the run was stopped.
    pub stopped: bool,
    /// Stages it ran side by side at most.
    pub jobs: u16,
}

impl Summary {
    /// The first failed stage and why, if one failed.
    pub fn failure(&self) -> Option<(&str, &str)> {
        self.outcomes.iter().find_map(|(name, o)| match o {
            Some(Outcome::Failed(why)) => Some((name.as_str(), why.as_str())),
            _ => None,
        })
    }

    /// Whether every stage ran or was skipped.
    pub fn complete(&self) -> bool {
        !self.stopped
            && self.outcomes.iter().all(|(_, o)| matches!(o, Some(Outcome::Ran(_) | Outcome::Skipped(_))))
    }

    /// The table a run prints at its end: each stage, what became of it, its wall time.
    pub fn table(&self) -> String {
        let width = self.outcomes.iter().map(|(n, _)| n.len()).max().unwrap_or(5).max(5);
        let mut text = format!("{:<width$} {:<10} {:>9}\n", "stage", "", "wall s");
        let mut ran = 0.0;
        for (name, outcome) in &self.outcomes {
            let (what, wall) = match outcome {
                Some(Outcome::Ran(w)) => {
                    ran += w;
                    ("ran", format!("{w:.1}"))
                }
                Some(Outcome::Skipped(st)) => ("skipped", format!("({:.1})", st.wall_s)),
                Some(Outcome::Failed(_)) => ("FAILED", String::new()),
                Some(Outcome::Stopped) => ("stopped", String::new()),
                None => ("waiting", String::new()),
            };
            text.push_str(&format!("{name:<width$} {what:<10} {wall:>9}\n"));
        }
        text.push_str(&format!(
            "wall time {:.1} s (stages that ran: {ran:.1} s of work, --jobs {})\n",
            self.wall_s, self.jobs
        ));
        text
    }
}

/// The key of every stage's inputs, in plan order (each stage's key covers those of the
/// stages it comes after).
pub fn keys(stages: &[Stage], basis: &KeyBasis, root: &Path) -> Result<HashMap<String, String>, StageError> {
    let mut keys = HashMap::new();
    for s in stages {
        let k = key_of(s, &keys, basis, root)?;
        keys.insert(s.name.clone(), k);
    }
    Ok(keys)
}

/// The key of a stage's inputs, given the keys of the stages before it.
pub fn key_of(
    stage: &Stage,
    keys: &HashMap<String, String>,
    basis: &KeyBasis,
    root: &Path,
) -> Result<String, StageError> {
    let mut h = Sha256::new();
    h.update(format!("{}\0{}\0{}\0", basis.tool, stage.name, basis.mode));
    for a in &stage.args {
        h.update(a.as_encoded_bytes());
        h.update([0]);
    }
    for file in &stage.reads {
        let path = root.join(file);
        let bytes = std::fs::read(&path).map_err(file_error("read", &path))?;
        h.update(file.as_os_str().as_encoded_bytes());
        h.update(Sha256::digest(&bytes));
    }
    for dep in &stage.after {
        let k = keys
            .get(dep)
            .ok_or_else(|| StageError::Order { stage: stage.name.clone(), before: dep.clone() })?;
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

struct Running {
    /// Its place in the plan.
    idx: usize,
    key: String,
    child: tokio::process::Child,
    started: std::time::Instant,
    bar: ProgressBar,
}

/// Starts a stage's command, its stdout and stderr to its log (stdout to a part file when
/// stdout is the stage's output).
fn start(run: &Run, stage: &Stage) -> Result<tokio::process::Child, StageError> {
    let logs = run.out.join("logs");
    std::fs::create_dir_all(&logs).map_err(file_error("create", &logs))?;
    for o in &stage.outputs {
        if let Some(parent) = o.parent() {
            std::fs::create_dir_all(parent).map_err(file_error("create", parent))?;
        }
    }
    let log_path = logs.join(format!("{}.log", stage.name));
    let log = std::fs::File::create(&log_path).map_err(file_error("create", &log_path))?;
    let stdout = match &stage.stdout_to {
        Some(file) => {
            let part = part(file);
            std::fs::File::create(&part).map_err(file_error("create", &part))?
        }
        None => log.try_clone().map_err(file_error("open again", &log_path))?,
    };
    tokio::process::Command::new(&run.exe)
        .args(&stage.args)
        .envs(run.env.iter().map(|(k, v)| (k, v)))
        .stdin(std::process::Stdio::null())
        .stdout(stdout)
        .stderr(log)
        .kill_on_drop(true)
        .spawn()
        .map_err(|source| StageError::Start { exe: run.exe.clone(), stage: stage.name.clone(), source })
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

/// Runs the plan: each stage once the stages it comes after succeeded, skipped where its
/// stamp matches its key, at most `run.jobs` at a time and an `alone` stage with no other.
/// A failed stage lets the running ones finish and starts no more; `cancel` stops the running
/// ones (SIGTERM, then a kill after 30 s). The stages are in an order that respects `after`.
pub async fn run(stages: &[Stage], run: &Run, cancel: &CancellationToken) -> Result<Summary, StageError> {
    std::fs::create_dir_all(run.out.join("stages")).map_err(file_error("create", &run.out))?;
    let started = blindswitch_bus::clock::wall_instant();
    let keys = keys(stages, &run.basis, &run.root)?;
    let multi = MultiProgress::new();
    let width = stages.iter().map(|s| s.name.len()).max().unwrap_or(0);
    let style = ProgressStyle::with_template(&format!("{{spinner}} {{prefix:<{width}}} {{msg}} {{elapsed}}"))
        .unwrap_or_else(|_| ProgressStyle::default_spinner());
    let mut outcomes: BTreeMap<usize, Outcome> = BTreeMap::new();
    let mut pending: Vec<usize> = (0..stages.len()).collect();
    let mut running: Vec<Running> = Vec::new();
    let mut failed = false;
    let succeeded = |outcomes: &BTreeMap<usize, Outcome>, name: &str| {
        stages
            .iter()
            .position(|s| s.name == name)
            .and_then(|j| outcomes.get(&j))
            .is_some_and(|o| matches!(o, Outcome::Skipped(_) | Outcome::Ran(_)))
    };
    loop {
        // Start what can start: its stages before are done, a slot is free, no lone stage runs.
        let mut i = 0;
        while i < pending.len() && !failed && !cancel.is_cancelled() {
            let idx = pending[i];
            let stage = &stages[idx];
            if !stage.after.iter().all(|d| succeeded(&outcomes, d)) {
                i += 1;
                continue;
            }
            let key = keys[&stage.name].clone();
            let forced = run.fresh || run.force.contains(&stage.name);
            if !forced {
                if let Some(stamp) = done_before(&run.out, stage, &key) {
                    say(
                        &multi,
                        format!(
                            "  {:<width$} skipped: inputs unchanged since {} ({:.1} s then)",
                            stage.name, stamp.finished_at, stamp.wall_s
                        ),
                    );
                    outcomes.insert(idx, Outcome::Skipped(stamp));
                    pending.remove(i);
                    i = 0;
                    continue;
                }
            }
            let lone_busy = running.iter().any(|r| stages[r.idx].alone);
            if running.len() >= usize::from(run.jobs) || lone_busy || (stage.alone && !running.is_empty()) {
                i += 1;
                continue;
            }
            let _ = std::fs::remove_file(stamp_path(&run.out, &stage.name));
            let child = start(run, stage)?;
            let bar = multi.add(ProgressBar::new_spinner());
            bar.set_style(style.clone());
            bar.set_prefix(stage.name.clone());
            bar.set_message(stage.what.clone());
            bar.enable_steady_tick(Duration::from_millis(200));
            if multi.is_hidden() {
                say(&multi, format!("  {:<width$} started: {}", stage.name, stage.what));
            }
            running.push(Running { idx, key, child, started: blindswitch_bus::clock::wall_instant(), bar });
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
        let stage = &stages[r.idx];
        let wall = r.started.elapsed().as_secs_f64();
        match status {
            Ok(s) if s.success() => {
                if let Some(file) = &stage.stdout_to {
                    std::fs::rename(part(file), file).map_err(file_error("write", file))?;
                }
                let stamp = Stamp {
                    stage: stage.name.clone(),
                    key: r.key.clone(),
                    wall_s: wall,
                    finished_at: humantime::format_rfc3339_seconds(blindswitch_bus::clock::wall_time())
                        .to_string(),
                };
                let path = stamp_path(&run.out, &stage.name);
                let text = serde_json::to_string_pretty(&stamp).map_err(|e| StageError::File {
                    action: "write",
                    path: path.clone(),
                    source: e.into(),
                })?;
                std::fs::write(&path, text).map_err(file_error("write", &path))?;
                r.bar.finish_with_message(format!("done in {wall:.1} s"));
                if multi.is_hidden() {
                    say(&multi, format!("  {:<width$} done in {wall:.1} s", stage.name));
                }
                outcomes.insert(r.idx, Outcome::Ran(wall));
            }
            other => {
                let why = match other {
                    Ok(s) => format!("exited with {s}: {}", log_tail(&run.out, &stage.name)),
                    Err(e) => format!("could not be waited for: {e}"),
                };
                r.bar.finish_with_message(format!("FAILED after {wall:.1} s"));
                if multi.is_hidden() {
                    say(&multi, format!("  {:<width$} FAILED after {wall:.1} s", stage.name));
                }
                outcomes.insert(r.idx, Outcome::Failed(why));
                failed = true;
            }
        }
    }
    multi.clear().ok();
    Ok(Summary {
        outcomes: stages.iter().enumerate().map(|(i, s)| (s.name.clone(), outcomes.remove(&i))).collect(),
        wall_s: started.elapsed().as_secs_f64(),
        stopped: cancel.is_cancelled(),
        jobs: run.jobs,
    })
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

    /// A stage that runs `script` in `sh`, leaving `output`.
    fn sh(name: &str, script: &str, after: &[&str], output: &Path) -> Stage {
        Stage {
            name: name.into(),
            what: format!("the {name} script"),
            args: vec!["-c".into(), script.into()],
            reads: vec![],
            after: after.iter().map(|s| s.to_string()).collect(),
            outputs: vec![output.to_owned()],
            stdout_to: None,
            alone: false,
        }
    }

    fn ran(summary: &Summary) -> Vec<&str> {
        summary
            .outcomes
            .iter()
            .filter(|(_, o)| matches!(o, Some(Outcome::Ran(_))))
            .map(|(n, _)| n.as_str())
            .collect()
    }

    #[tokio::test]
    async fn an_unchanged_stage_is_skipped_and_a_changed_input_reruns_it_and_what_follows() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("repo");
        std::fs::create_dir_all(&root).unwrap();
        std::fs::write(root.join("config.toml"), "epochs = 1\n").unwrap();
        let (a, b, c) = (dir.path().join("a.txt"), dir.path().join("b.txt"), dir.path().join("c.txt"));
        let mut first = sh("first", &format!("echo one > {}", a.display()), &[], &a);
        first.reads = vec![PathBuf::from("config.toml")];
        let second = sh("second", &format!("cat {} > {}", a.display(), b.display()), &["first"], &b);
        let apart = sh("apart", &format!("echo apart > {}", c.display()), &[], &c);
        let stages = vec![first, second, apart];
        let run = Run {
            exe: "sh".into(),
            out: dir.path().join("out"),
            root: root.clone(),
            basis: KeyBasis { tool: "test 1".into(), mode: "".into() },
            jobs: 2,
            force: vec![],
            fresh: false,
            env: vec![],
        };
        let cancel = CancellationToken::new();

        let summary = super::run(&stages, &run, &cancel).await.unwrap();
        assert!(summary.complete(), "{}", summary.table());
        assert_eq!(ran(&summary), ["first", "second", "apart"]);
        assert_eq!(std::fs::read_to_string(&b).unwrap(), "one\n");

        let again = super::run(&stages, &run, &cancel).await.unwrap();
        assert!(again.complete());
        assert!(ran(&again).is_empty(), "{}", again.table());

        // The file `first` reads changed: it and `second`, which reads its output, run again.
        std::fs::write(root.join("config.toml"), "epochs = 2\n").unwrap();
        let changed = super::run(&stages, &run, &cancel).await.unwrap();
        assert_eq!(ran(&changed), ["first", "second"]);

        // A missing output is no stamp; forcing runs a stage whatever its key.
        std::fs::remove_file(&c).unwrap();
        let forced = Run { force: vec!["second".into()], ..run.clone() };
        assert_eq!(ran(&super::run(&stages, &forced, &cancel).await.unwrap()), ["second", "apart"]);
    }

    #[tokio::test]
    async fn a_failed_stage_is_named_with_its_log_and_what_follows_never_starts() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a.txt"), dir.path().join("b.txt"));
        let stages = vec![
            sh("broken", "echo the config has no epochs >&2; exit 3", &[], &a),
            sh("after", &format!("touch {}", b.display()), &["broken"], &b),
        ];
        let run = Run {
            exe: "sh".into(),
            out: dir.path().join("out"),
            root: dir.path().to_owned(),
            basis: KeyBasis { tool: "test 1".into(), mode: "".into() },
            jobs: 1,
            force: vec![],
            fresh: false,
            env: vec![],
        };
        let summary = super::run(&stages, &run, &CancellationToken::new()).await.unwrap();
        assert!(!summary.complete());
        let (name, why) = summary.failure().unwrap();
        assert_eq!(name, "broken");
        assert!(why.contains("the config has no epochs"), "{why}");
        assert!(summary.outcomes[1].1.is_none());
        assert!(!b.exists());
        assert!(!dir.path().join("out/stages/broken.json").exists());
    }

    #[test]
    fn a_stage_after_one_not_before_it_is_refused() {
        let out = Path::new("/nonexistent");
        let stages = vec![sh("late", "true", &["early"], out), sh("early", "true", &[], out)];
        let basis = KeyBasis { tool: "t".into(), mode: "".into() };
        let err = keys(&stages, &basis, out).unwrap_err();
        assert!(
            matches!(err, StageError::Order { ref stage, ref before } if stage == "late" && before == "early")
        );
    }
}
