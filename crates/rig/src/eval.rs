//! `eval`: closed-loop evaluation of model files on a protocol, and Table I of what it ran
//! (`blindswitch results` reads the stored trials).

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::{bail, Context};
use blindswitch_bus::cli::BusArgs;
use blindswitch_bus::{control, presence, shutdown, Hub};
use blindswitch_observe::client::query_results;
use blindswitch_observe::latency::{latency_probes, Latency};
use blindswitch_results::table;
use blindswitch_schemas::control::{Outcome, ResultsFilter, RunRequest, TrialRecord, SUPERVISOR_RUN};
use blindswitch_schemas::keys::{ServiceName, Topic};
use blindswitch_schemas::{decode, TrialEvent, TrialEventKind};
use blindswitch_supervisor::protocol::Protocol;
use tokio::process::Child;

/// Evaluate model files in closed loop on a protocol and print Table I.
///
/// Starts the hub, the rig's world and device drivers (as its profile lists them) and the
/// supervisor, then for each model its own encoder and policy processes (every service in its own process), asks the supervisor to run the
/// protocol, and follows the trials. Resumable: trials already stored for a model (same
/// protocol, same model file) are not run again, so an interrupted evaluation goes on where it
/// stopped. With --external nothing is started: the rig's services (e.g. a policy on another
/// machine) must be up.
///
/// Examples:
///   blindswitch eval                                    # the four shipped variants, paper.toml
///   blindswitch eval --lanes 2                          # the same on two rigs side by side
///   blindswitch eval --models models/variant-i.safetensors --protocol deploy/protocols/smoke.toml
///   blindswitch eval --external --connect tcp/10.0.0.5:7447 --mode client
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct EvalArgs {
    /// Model files, comma-separated (default: the four shipped variants).
    #[arg(long, value_delimiter = ',')]
    models: Vec<PathBuf>,
    /// The protocol file.
    #[arg(long, default_value = "deploy/protocols/paper.toml")]
    protocol: PathBuf,
    /// The results database (the supervisor's `db` setting).
    #[arg(long, default_value = "results/results.sqlite")]
    db: PathBuf,
    /// Use the services already on the bus instead of starting them.
    #[arg(long)]
    external: bool,
    /// Evaluate the models on this many rigs side by side (each its own hub on a free
    /// loopback port, world, supervisor, encoder and policy; one results database): the same
    /// trials to the tick, sooner where the machine has cores to spare (on 2 cores one rig
    /// keeps both nearly busy: 5.2 min for paper.toml, 4.9 with 2 lanes).
    #[arg(long, default_value_t = 1)]
    lanes: usize,
    /// After the run, compare each trial's digest of its tick stream with the same trial
    /// (protocol, model, bottle, offset, repetition) in this database; exit 1 if any differs.
    #[arg(long, value_name = "DB")]
    verify_against: Option<PathBuf>,
}

/// Runs `eval` (see [`EvalArgs`]) and prints Table I of what it ran.
pub async fn eval(bus: &BusArgs, args: EvalArgs) -> anyhow::Result<()> {
    let models: Vec<PathBuf> = if args.models.is_empty() && !args.external {
        blindswitch_model::SHIPPED.iter().map(PathBuf::from).collect()
    } else {
        args.models.clone()
    };
    if args.external && !models.is_empty() {
        bail!("--external evaluates the policy already on the bus: leave out --models");
    }
    let kind = bus.profile()?.kind();
    for m in &models {
        let model = blindswitch_model::Model::load(m).with_context(|| format!("model {}", m.display()))?;
        if let Some(warning) = provenance_warning(&m.display().to_string(), &model.meta.provenance, kind) {
            eprintln!("warning: {warning}");
        }
    }
    let protocol_toml = std::fs::read_to_string(&args.protocol)
        .with_context(|| format!("cannot read the protocol {}", args.protocol.display()))?;
    let protocol = Protocol::parse(&protocol_toml, &args.protocol.display().to_string())?;
    let evaluation = Evaluation {
        models,
        protocol_toml,
        protocol_path: args.protocol.clone(),
        protocol,
        db: args.db.clone(),
        external: args.external,
        verify_against: args.verify_against.clone(),
    };
    if args.lanes > 1 && !args.external && evaluation.models.len() > 1 {
        return crate::lanes::eval_lanes(bus, args.lanes, &evaluation).await;
    }
    run(bus, &evaluation, &Report::Terminal).await
}

/// What an evaluation runs, read and checked: the models, the protocol, where the trials go.
#[derive(Debug, Clone)]
pub(crate) struct Evaluation {
    /// The model files, one pass each (none with `external`).
    pub(crate) models: Vec<PathBuf>,
    /// The protocol's text, as the supervisor is sent it.
    pub(crate) protocol_toml: String,
    /// Where it was read from.
    pub(crate) protocol_path: PathBuf,
    /// The protocol, parsed.
    pub(crate) protocol: Protocol,
    /// The results database.
    pub(crate) db: PathBuf,
    /// Evaluate the services already on the bus.
    pub(crate) external: bool,
    /// A database whose digests this run must repeat.
    pub(crate) verify_against: Option<PathBuf>,
}

/// Where an evaluation's report goes: to the terminal (every line, the progress bars), or,
/// for one lane of `--lanes`, the lines worth reading among several rigs, each named with its
/// rig, and no bar of its own (the lanes have one for all).
#[derive(Debug, Clone)]
pub(crate) enum Report {
    Terminal,
    Lane(String),
}

impl Report {
    /// The lines of a lane's evaluation that are printed: its trials' aborts, what was already
    /// stored, its latency and step times, its wall time and warnings. Its own Table I (of the
    /// database so far) is not: the table of all lanes follows at the end.
    const LANE_KEEPS: [&'static str; 7] =
        ["aborted:", "already stored", "latency", "step time inside", "; policy ", "wall time", "warning"];

    fn line(&self, text: &str) {
        match self {
            Self::Terminal => println!("{text}"),
            Self::Lane(lane) => {
                for line in text.lines().filter(|l| Self::LANE_KEEPS.iter().any(|k| l.contains(k))) {
                    println!("[{lane}] {line}");
                }
            }
        }
    }

    fn warn(&self, text: &str) {
        match self {
            Self::Terminal => eprintln!("{text}"),
            Self::Lane(lane) => eprintln!("[{lane}] {text}"),
        }
    }

    fn bar(&self, len: usize, prefix: &str) -> indicatif::ProgressBar {
        match self {
            Self::Terminal => crate::progress::bar(len, prefix),
            Self::Lane(_) => indicatif::ProgressBar::hidden(),
        }
    }
}

/// Runs `evaluation` on the rig of `bus`: its side of the rig, then per model its encoder and
/// policy, and Table I of the database at the end.
pub(crate) async fn run(bus: &BusArgs, evaluation: &Evaluation, report: &Report) -> anyhow::Result<()> {
    let started = blindswitch_bus::clock::wall_instant();
    let cpu_start = crate::host::CpuTimes::now();
    let Evaluation { models, protocol, .. } = evaluation;
    let mut bus = bus.clone();
    bus.push_setting(&blindswitch_supervisor::SupervisorSettings::override_db(&evaluation.db));
    let profile = bus.profile()?;
    crate::registry::check_settings(&profile)?;
    let cancel = shutdown::on_signals();

    let mut hub = None;
    let mut rig_children: Vec<(String, Child)> = Vec::new();
    // The rig's side: the world and the device drivers, as the profile lists them (sim: the
    // world; emulated: the world and both drivers; real: the drivers), and the supervisor.
    let rig_side = [blindswitch_world::SERVICE, blindswitch_hand::SERVICE, blindswitch_tactile::SERVICE];
    let rig_services: Vec<&str> = rig_side
        .into_iter()
        .filter(|s| profile.services.iter().any(|p| p == s))
        .chain(std::iter::once(blindswitch_supervisor::SERVICE))
        .collect();
    if !evaluation.external {
        hub = Some(Hub::start(&profile, &crate::registry::access_table()).await?);
        for name in &rig_services {
            rig_children.push(((*name).to_owned(), crate::up::spawn_service(&bus, name)?));
        }
    }
    let session = blindswitch_bus::open_session(&profile, "eval").await?;
    let rig = profile.rig.clone();
    wait_for(&session, &rig, &rig_services, Duration::from_secs(30)).await?;

    let latency = Arc::new(Mutex::new(Latency::default()));
    let _probes = latency_probes(&session, &rig, latency.clone()).await?;
    // Two events a trial, read as they come: the bound is never reached in practice, and a
    // full queue would drop (and the progress would show a missing trial), never block Zenoh.
    let (ev_tx, mut ev_rx) = tokio::sync::mpsc::channel::<TrialEvent>(1024);
    let _events = session
        .declare_subscriber(rig.topic_key(Topic::TrialEvents))
        .callback(move |s| {
            if let Ok(e) = decode::<TrialEvent>(&s.payload().to_bytes()) {
                let _ = ev_tx.try_send(e);
            }
        })
        .await
        .map_err(|e| anyhow::anyhow!("subscribe to trial events: {e}"))?;

    let mut result = Ok(());
    // Per pass: the model and the step times its encoder and policy report.
    let mut steps = Vec::new();
    // With --external the policy on the bus is whatever it is: one pass.
    let passes: Vec<Option<&PathBuf>> =
        if evaluation.external { vec![None] } else { models.iter().map(Some).collect() };
    for model in passes {
        if cancel.is_cancelled() {
            break;
        }
        let mut children = Vec::new();
        if let Some(model) = model {
            let mut b = bus.clone();
            b.push_setting(&blindswitch_encoder::EncoderSettings::override_model(model));
            b.push_setting(&blindswitch_policy::PolicySettings::override_model(model));
            for name in [blindswitch_encoder::SERVICE, blindswitch_policy::SERVICE] {
                children.push((name.to_owned(), crate::up::spawn_service(&b, name)?));
            }
            wait_for(
                &session,
                &rig,
                &[blindswitch_encoder::SERVICE, blindswitch_policy::SERVICE],
                Duration::from_secs(30),
            )
            .await?;
        }
        let mut exited = || first_exited(&mut [&mut rig_children, &mut children]);
        let r = run_model(&session, &rig, evaluation, &mut ev_rx, &cancel, &mut exited, report).await;
        if r.is_ok() {
            let label = model.map_or("the policy on the bus".to_owned(), |m| model_label(m));
            steps.push((label, step_times(&session, &rig).await));
        }
        // A query that failed because a service this eval started died (the run request
        // while the world is gone) is that death, and says so.
        let r = match r {
            Err(e) => match exited() {
                Some(dead) => Err(e.context(format!("{dead}; run the same command again to resume"))),
                None => Err(e),
            },
            ok => ok,
        };
        stop_children(children).await;
        if let Err(e) = r {
            let what = model.map_or("the policy on the bus".to_owned(), |m| m.display().to_string());
            result = Err(e.context(format!("evaluating {what}")));
            break;
        }
    }

    let rows = query_results(&session, &rig, &ResultsFilter::default()).await;
    let wall = started.elapsed().as_secs_f64();
    stop_children(rig_children).await;
    if let Some(hub) = hub {
        hub.close().await;
    }
    result?;
    let rows = rows?;
    if let Report::Terminal = report {
        println!("\nTable I: {} ({} trials per model), simulation", protocol.name, protocol.plan().len());
        print!("{}", table::render(&table::table(&rows)));
    }
    let mut l = std::mem::take(&mut latency.lock().unwrap_or_else(|e| e.into_inner()).samples_us);
    if !l.is_empty() {
        l.sort_by(f64::total_cmp);
        let p = |q: f64| l[((l.len() - 1) as f64 * q) as usize];
        // A command later than one tick acts on the hand after the next frame: a missed deadline.
        let late = l.iter().filter(|us| **us > blindswitch_schemas::timing::TICK_NS as f64 / 1e3).count();
        report.line(&format!(
            "TactileFrame -> HandCommand latency (seen from another process, {} ticks): median {:.2} ms, p99 {:.2} ms, later than one tick: {late}",
            l.len(),
            p(0.5) / 1e3,
            p(0.99) / 1e3
        ));
    }
    print_step_times(&steps, report);
    if let Some(steal) = crate::host::Steal::since(cpu_start) {
        report.line(&steal.to_string());
    }
    let misses: u64 =
        rows.iter().filter(|r| r.protocol == protocol.name).map(|r| u64::from(r.deadline_misses)).sum();
    report.line(&format!("deadline fallbacks in the stored trials of {}: {misses}", protocol.name));
    let verified = match &evaluation.verify_against {
        Some(other) => {
            let theirs =
                blindswitch_results::store::Store::open_existing(other)?.query(&ResultsFilter::default())?;
            let compared = compare_digests(&rows, &theirs, &protocol.name);
            report.line(&compared.summary(other));
            compared.differ.is_empty()
        }
        None => true,
    };
    if evaluation.external {
        // The supervisor on the bus stored them where its own profile says.
        report.line(&format!(
            "wall time {wall:.1} s; results stored by the supervisor on the bus (`blindswitch results`)"
        ));
    } else {
        report.line(&format!("wall time {:.1} s; results in {}", wall, evaluation.db.display()));
    }
    if !verified {
        bail!("the run did not repeat the one it was verified against: trials with other digests are listed above");
    }
    Ok(())
}

/// Two runs' digests of the same trials, compared.
#[derive(Debug, Default, PartialEq)]
pub(crate) struct DigestComparison {
    /// Trials with the same digest in both.
    pub(crate) same: usize,
    /// Trials (slot, this run's digest, the other's) whose digests differ.
    pub(crate) differ: Vec<(String, String, String)>,
    /// Trials of this run the other has no finished trial for, or either has no digest.
    pub(crate) unmatched: usize,
}

impl DigestComparison {
    fn summary(&self, other: &Path) -> String {
        let mut out = format!(
            "verify against {}: {} trials with the same digest, {} differ, {} without a counterpart",
            other.display(),
            self.same,
            self.differ.len(),
            self.unmatched
        );
        for (slot, ours, theirs) in &self.differ {
            out.push_str(&format!("\n  {slot}: {ours} here, {theirs} there"));
        }
        out
    }
}

/// Compares the finished trials of `protocol` in `ours` with the same slots (model, bottle,
/// offset, repetition) in `theirs`, by the digest of their tick streams.
pub(crate) fn compare_digests(
    ours: &[TrialRecord],
    theirs: &[TrialRecord],
    protocol: &str,
) -> DigestComparison {
    let slot = |r: &TrialRecord| {
        let position = blindswitch_supervisor::protocol::position_key(r.position_m);
        format!("{}/{}/{}/{position}/{}", r.model_id, r.object_set, r.object, r.repetition)
    };
    let finished = |r: &&TrialRecord| r.protocol == protocol && r.outcome != Outcome::Aborted;
    let theirs: HashMap<String, &TrialRecord> =
        theirs.iter().filter(finished).map(|r| (slot(r), r)).collect();
    let mut out = DigestComparison::default();
    for r in ours.iter().filter(finished) {
        match theirs.get(&slot(r)) {
            Some(t) if !r.digest.is_empty() && r.digest == t.digest => out.same += 1,
            Some(t) if !r.digest.is_empty() && !t.digest.is_empty() => {
                out.differ.push((slot(r), r.digest.clone(), t.digest.clone()))
            }
            _ => out.unmatched += 1,
        }
    }
    out
}

/// The encoder's and the policy's step times as they report them (`None` for one that did
/// not answer): a tactile frame to its features, a tick's inputs to its command, each timed
/// inside its own process.
async fn step_times(
    session: &zenoh::Session,
    rig: &blindswitch_schemas::keys::RigId,
) -> [Option<blindswitch_bus::CounterSnapshot>; 2] {
    let mut out = [None, None];
    for (slot, name) in out.iter_mut().zip([blindswitch_encoder::SERVICE, blindswitch_policy::SERVICE]) {
        if let Ok(name) = ServiceName::new(name) {
            *slot = presence::stats(session, rig, &name, Duration::from_secs(2)).await.ok().flatten();
        }
    }
    out
}

fn model_label(path: &Path) -> String {
    path.file_stem().map_or_else(|| path.display().to_string(), |s| s.to_string_lossy().into_owned())
}

fn print_step_times(steps: &[(String, [Option<blindswitch_bus::CounterSnapshot>; 2])], report: &Report) {
    if steps.is_empty() {
        return;
    }
    report.line("step time inside the services (wall, median / p99):");
    for (label, [encoder, policy]) in steps {
        let show = |s: &Option<blindswitch_bus::CounterSnapshot>, what: &str| match s {
            Some(s) if s.steps > 0 => {
                format!("{:.1} / {:.1} us per {what} ({} {what}s)", s.step_us.median, s.step_us.p99, s.steps)
            }
            Some(_) => format!("no {what} timed"),
            None => "did not answer".to_owned(),
        };
        report.line(&format!(
            "  {label:<14} encoder {}; policy {}",
            show(encoder, "frame"),
            show(policy, "tick")
        ));
    }
}

/// How long the supervisor's token may be gone before `eval` gives up on it (a hub restart
/// takes a few seconds to reconnect through).
const SUPERVISOR_GRACE: Duration = Duration::from_secs(10);

/// How long without a trial event before `eval` also asks the store which trials are done, at
/// every check (a long trial is quiet that long too; the query is cheap).
const EVENTS_QUIET: Duration = Duration::from_secs(10);

async fn run_model(
    session: &zenoh::Session,
    rig: &blindswitch_schemas::keys::RigId,
    evaluation: &Evaluation,
    events: &mut tokio::sync::mpsc::Receiver<TrialEvent>,
    cancel: &tokio_util::sync::CancellationToken,
    exited: &mut dyn FnMut() -> Option<String>,
    report: &Report,
) -> anyhow::Result<()> {
    while events.try_recv().is_ok() {}
    let reply = control::ask(
        session,
        rig,
        SUPERVISOR_RUN,
        &RunRequest {
            protocol_toml: evaluation.protocol_toml.clone(),
            protocol_origin: evaluation.protocol_path.display().to_string(),
        },
        Duration::from_secs(30),
    )
    .await?;
    let name = reply.model_id.split('@').next().unwrap_or("model").to_owned();
    let pb = report.bar(reply.to_run.len(), &name);
    if reply.to_run.len() < reply.planned {
        let msg = format!(
            "{}: {} of {} trials already stored; running the rest",
            reply.model_id,
            reply.planned - reply.to_run.len(),
            reply.planned
        );
        pb.suspend(|| report.line(&msg));
    }
    let mut left: HashSet<String> = reply.to_run.iter().cloned().collect();
    let mut reasons: HashMap<String, String> = HashMap::new();
    let mut recording_failed: Vec<String> = Vec::new();
    let mut counts: HashMap<String, usize> = HashMap::new();
    // Event-driven, not a liveliness query with a timeout: on a busy machine a slow reply made
    // a live supervisor look gone.
    let supervisor = blindswitch_supervisor::liveliness::Liveliness::watch_on(
        session,
        rig,
        blindswitch_supervisor::SERVICE,
    )
    .await?;
    let mut gone_since: Option<std::time::Instant> = None;
    let mut last_event = blindswitch_bus::clock::wall_instant();
    let mut check = tokio::time::interval(Duration::from_secs(2));
    while !left.is_empty() {
        let e = tokio::select! {
            e = events.recv() => e.context("trial events stopped")?,
            _ = cancel.cancelled() => bail!("stopped; run the same command again to resume"),
            _ = check.tick() => {
                // A service this eval started that died makes every trial after it an abort
                // (or a long wait for a policy): stop and say which.
                if let Some(dead) = exited() {
                    bail!("{dead}, with {} trials to go; run the same command again to resume", left.len());
                }
                // It answered the run request, so it was there (whether or not the watch had
                // its token yet at this check: one killed within a second of the trial's start
                // was never seen alive here, and eval waited for it forever); no token for
                // SUPERVISOR_GRACE is news: a restarted hub takes every token off this
                // (client) session until it has reconnected, so shorter gaps are not.
                let alive = supervisor.alive();
                gone_since = if alive { None } else { gone_since.or(Some(blindswitch_bus::clock::wall_instant())) };
                if gone_since.is_some_and(|t| t.elapsed() > SUPERVISOR_GRACE) {
                    bail!("the supervisor left the bus with {} trials to go; start it and run the same command again to resume", left.len());
                }
                // Events can be lost (this session's subscription across a hub restart):
                // when none has come for a while, ask the store which trials are done.
                if alive && last_event.elapsed() > EVENTS_QUIET {
                    let model = ResultsFilter::model(reply.model_id.as_str());
                    if let Ok(stored) = query_results(session, rig, &model).await {
                        for r in &stored {
                            if !left.remove(&r.trial_id) {
                                continue;
                            }
                            *counts.entry(r.outcome.name().to_owned()).or_default() += 1;
                            pb.inc(1);
                        }
                    }
                }
                continue;
            }
        };
        last_event = blindswitch_bus::clock::wall_instant();
        // An operator-judged trial's reset is a prompt for the operator: show it.
        if e.kind == TrialEventKind::Reset && e.detail.starts_with("place ") {
            pb.suspend(|| report.line(&format!("{}: {}", e.trial_id, e.detail)));
        }
        if !matches!(e.kind, TrialEventKind::Finished | TrialEventKind::Aborted) || !left.remove(&e.trial_id)
        {
            continue;
        }
        let record: Option<TrialRecord> = serde_json::from_str(&e.detail).ok();
        if let Some(r) = &record {
            reasons.insert(r.trial_id.clone(), r.reason.clone());
            if !r.recording_error.is_empty() {
                recording_failed.push(format!("{}: {}", r.trial_id, r.recording_error));
            }
        }
        let outcome = record.as_ref().map_or("?", |r| r.outcome.name()).to_owned();
        *counts.entry(outcome.clone()).or_default() += 1;
        if let Some(r) = record.as_ref().filter(|r| r.outcome == Outcome::Aborted) {
            pb.suspend(|| report.line(&format!("{}: aborted: {}", r.trial_id, r.reason)));
        }
        pb.inc(1);
        let mut c: Vec<_> = counts.iter().map(|(k, v)| format!("{k} {v}")).collect();
        c.sort();
        pb.set_message(c.join(", "));
    }
    pb.finish();
    // Every trial was announced; each must also be in the results (a full disk under the
    // database lets the supervisor judge a trial but not store it).
    let stored: HashSet<String> = query_results(session, rig, &ResultsFilter::model(reply.model_id.as_str()))
        .await?
        .into_iter()
        .map(|r| r.trial_id)
        .collect();
    let unstored: Vec<&String> = reply.to_run.iter().filter(|id| !stored.contains(*id)).collect();
    if let Some(first) = unstored.first() {
        bail!(
            "{} of the {} trials run are not in the results database; {first}: {}",
            unstored.len(),
            reply.to_run.len(),
            reasons.get(*first).map_or("no reason was given", String::as_str)
        );
    }
    if let Some(first) = recording_failed.first() {
        report.warn(&format!(
            "warning: the recordings of {} trials failed (their outcomes stand); {first}",
            recording_failed.len()
        ));
    }
    Ok(())
}

async fn wait_for(
    session: &zenoh::Session,
    rig: &blindswitch_schemas::keys::RigId,
    names: &[&str],
    limit: Duration,
) -> anyhow::Result<()> {
    let t0 = blindswitch_bus::clock::wall_instant();
    loop {
        let alive = presence::alive(session, rig, Duration::from_millis(500)).await?;
        let missing: Vec<&str> = names
            .iter()
            .copied()
            .filter(|n| ServiceName::new(n).map(|s| !alive.contains(&s)).unwrap_or(true))
            .collect();
        if missing.is_empty() {
            return Ok(());
        }
        if t0.elapsed() > limit {
            bail!("{} did not come up within {limit:?}", missing.join(", "));
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// The first of these child services that has exited, as a sentence.
fn first_exited(groups: &mut [&mut Vec<(String, Child)>]) -> Option<String> {
    groups.iter_mut().flat_map(|g| g.iter_mut()).find_map(|(name, child)| match child.try_wait() {
        Ok(Some(status)) => Some(format!("the {name} service exited ({status})")),
        Ok(None) => None,
        Err(e) => Some(format!("the {name} service cannot be watched: {e}")),
    })
}

async fn stop_children(children: Vec<(String, Child)>) {
    for (name, mut child) in children {
        if let Some(pid) = child.id().and_then(|p| i32::try_from(p).ok()) {
            let _ =
                nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid), nix::sys::signal::Signal::SIGTERM);
        }
        if tokio::time::timeout(Duration::from_secs(5), child.wait()).await.is_err() {
            tracing::warn!(service = %name, "did not stop in 5 s; killing it");
            let _ = child.kill().await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trial(object: &str, repetition: u32, outcome: Outcome, digest: &str) -> TrialRecord {
        TrialRecord {
            trial_id: format!("{object}-{repetition}"),
            protocol: "paper".into(),
            model_id: "variant-i@abc".into(),
            object: object.into(),
            object_set: "trained".into(),
            repetition,
            outcome,
            digest: digest.into(),
            ..serde_json::from_value(serde_json::json!({
                "trial_id": "", "protocol": "", "model_id": "", "model_name": "", "variant": "",
                "object": "", "object_set": "", "position_m": 0.0, "repetition": 0, "seed": 0,
                "outcome": "complete", "opened_s": null, "rest_s": null, "duration_s": 0.0,
                "reason": "", "recording": "", "software": "", "finished_at": ""
            }))
            .unwrap()
        }
    }

    #[test]
    fn digests_are_compared_slot_by_slot_and_a_different_one_is_named() {
        let ours = [
            trial("a", 0, Outcome::Complete, "01"),
            trial("a", 1, Outcome::Partial, "02"),
            trial("b", 0, Outcome::Complete, "03"),
            trial("c", 0, Outcome::Aborted, "04"),
        ];
        let theirs = [
            trial("a", 1, Outcome::Partial, "02"),
            trial("a", 0, Outcome::Complete, "01"),
            trial("b", 0, Outcome::Complete, "ff"),
        ];
        let c = compare_digests(&ours, &theirs, "paper");
        assert_eq!(c.same, 2);
        assert_eq!(
            c.differ,
            [("variant-i@abc/trained/b/+0.0000/0".to_owned(), "03".to_owned(), "ff".to_owned())]
        );
        assert_eq!(c.unmatched, 0, "an aborted trial is not compared");
        assert_eq!(compare_digests(&ours, &[], "paper").unmatched, 3);
    }
}

/// One line when a model meets a kind of rig its demonstrations were not recorded on: the
/// real hand and skin against the simulated ones (the emulated rig's devices are simulated).
fn provenance_warning(
    model: &str,
    provenance: &blindswitch_model::file::Provenance,
    rig: blindswitch_bus::RigKind,
) -> Option<String> {
    let trained_real = provenance.rig == "real";
    let on_real = rig == blindswitch_bus::RigKind::Real;
    let from = match provenance.dataset.as_str() {
        "" => String::new(),
        d => format!(" (dataset {d})"),
    };
    match (provenance.rig.as_str(), trained_real, on_real) {
        ("mixed", ..) => Some(format!("{model} was trained on demonstrations of several kinds of rig{from}; on the {} rig it meets one of them", rig.name())),
        (_, false, true) => Some(format!(
            "{model} was trained on demonstrations of the {} rig{from}: on the real hand it meets joints, skin and bottles it never saw (train on `collect --rig real` demonstrations, docs/real-rig.md)",
            provenance.rig
        )),
        (_, true, false) => Some(format!(
            "{model} was trained on the real rig's demonstrations{from}: on the {} rig its results say little about the real hand",
            rig.name()
        )),
        _ => None,
    }
}

#[cfg(test)]
mod provenance_tests {
    use super::*;
    use blindswitch_bus::RigKind;
    use blindswitch_model::file::Provenance;

    #[test]
    fn a_model_warns_only_on_the_other_side_of_the_real_rig() {
        let sim = Provenance::default();
        let real = Provenance {
            rig: "real".into(),
            dataset: "dataset-real".into(),
            calibrations: vec!["ab".into()],
        };
        let line = provenance_warning("m.safetensors", &sim, RigKind::Real).unwrap();
        assert!(
            line.contains("trained on demonstrations of the sim rig") && line.contains("real hand"),
            "{line}"
        );
        assert!(provenance_warning("m", &sim, RigKind::Sim).is_none());
        assert!(provenance_warning("m", &sim, RigKind::Emulated).is_none());
        assert!(provenance_warning("m", &real, RigKind::Real).is_none());
        let line = provenance_warning("m", &real, RigKind::Sim).unwrap();
        assert!(line.contains("real rig's demonstrations (dataset dataset-real)"), "{line}");
    }
}
