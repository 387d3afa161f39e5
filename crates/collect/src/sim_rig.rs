//! `collect`: demonstrations on the simulated rig. World-sim, the teacher and a recorder run in
//! this process (each with its own bus session); every demonstration is reset, driven by the
//! teacher in lockstep and recorded to its own MCAP file with a JSON sidecar. On a rig with
//! devices the teacher learns the world from an operator instead (`device_rig`).

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context};
use blindswitch_bus::cli::BusArgs;
use blindswitch_bus::{control, presence, Hub, Node, RigKind, RigProfile};
use blindswitch_dataset::{Sidecar, TimelineSegment};
use blindswitch_schemas::control::{ResetRequest, TeacherStart, TEACHER_ARM, TEACHER_START, WORLD_RESET};
use blindswitch_schemas::keys::{ServiceName, Topic};
use blindswitch_schemas::{SubTask, TeacherState, WorldState};
use blindswitch_sim::Catalog;
use tokio_util::sync::CancellationToken;

/// Record demonstrations of the scripted teacher on the simulated rig.
///
/// By default the paper's set: the 4 trained bottles x 5 evenly spaced start positions x 2
/// repetitions = 40 demonstrations, one MCAP file (+ JSON sidecar) each. A demonstration that
/// does not end with the cap open and the hand at rest is reported and moved to `rejected/`.
///
/// On the real and the emulated rig the operator places each bottle on the protocol's marker
/// and says after each flick whether the cap opened (`blindswitch judge`, or one key here:
/// p placed, o opened, n not opened, a abort); Ctrl-C stops, the same command goes on.
///
/// Examples:
///   blindswitch collect
///   blindswitch collect --out demos --objects trained-a,untrained-e --positions 3 --reps 1
///   blindswitch --rig real collect --protocol deploy/protocols/demos-real.toml --out demos-real
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct CollectArgs {
    /// Folder for the demonstrations.
    #[arg(long, default_value = "demos")]
    pub(crate) out: PathBuf,
    /// On the real and the emulated rig: the demonstration protocol the operator follows
    /// (bottles, markers in millimetres from the index finger, runs of each), e.g.
    /// deploy/protocols/demos-real.toml. The options above are for the sim rig.
    #[arg(long)]
    pub(crate) protocol: Option<PathBuf>,
    /// Bottles: `trained`, `untrained`, `all`, or comma-separated catalog names.
    #[arg(long, default_value = "trained")]
    objects: String,
    /// Start positions per bottle, evenly spaced over +-range.
    #[arg(long, default_value_t = 5)]
    positions: usize,
    /// Largest start offset from the window centre, in metres.
    #[arg(long, default_value_t = 0.03)]
    range_m: f64,
    /// Repetitions of each bottle and position (each with its own seed).
    #[arg(long, default_value_t = 2)]
    reps: u32,
    /// Seed of the first demonstration; the others count up from it.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Sim-time limit of one demonstration, in seconds.
    #[arg(long, default_value_t = 90.0)]
    limit_s: f64,
    /// Join a hub that already runs instead of starting one.
    #[arg(long)]
    no_hub: bool,
}

fn objects(spec: &str, catalog: &Catalog) -> anyhow::Result<Vec<(String, bool)>> {
    let all: Vec<(String, bool)> = catalog.bottles.iter().map(|b| (b.name.clone(), b.trained)).collect();
    Ok(match spec {
        "all" => all,
        "trained" => all.into_iter().filter(|b| b.1).collect(),
        "untrained" => all.into_iter().filter(|b| !b.1).collect(),
        names => names
            .split(',')
            .map(|n| {
                let b = catalog
                    .get(n.trim())
                    .with_context(|| format!("--objects: {n:?} is not in the catalog"))?;
                Ok((b.name.clone(), b.trained))
            })
            .collect::<anyhow::Result<_>>()?,
    })
}

/// Evenly spaced start positions over [-range, range].
fn positions(n: usize, range_m: f64) -> Vec<f64> {
    match n {
        0 => vec![],
        1 => vec![0.0],
        n => (0..n).map(|i| -range_m + 2.0 * range_m * i as f64 / (n - 1) as f64).collect(),
    }
}

/// Collects demonstrations on the profile's rig: here on the simulated rig, through
/// [`device_rig`](crate::device_rig) on one with devices.
pub async fn collect(bus: &BusArgs, args: CollectArgs) -> anyhow::Result<()> {
    let profile = bus.profile()?;
    if profile.kind() != RigKind::Sim {
        return crate::device_rig::collect(profile, args).await;
    }
    if let Some(p) = &args.protocol {
        bail!("--protocol {}: a demonstration protocol is for a rig with an operator (--rig real or emulated); the sim rig's teacher sees the world", p.display());
    }
    let catalog = Catalog::of_rig(profile.catalog.as_deref())?;
    let bottles = objects(&args.objects, &catalog)?;
    let starts = positions(args.positions, args.range_m);
    if starts.iter().any(|o| o.abs() > blindswitch_sim::mjcf::SLIDE_RANGE_M) {
        bail!(
            "--range-m {}: start offsets must stay within the slide range of +-{} m",
            args.range_m,
            blindswitch_sim::mjcf::SLIDE_RANGE_M
        );
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let mut plan = Vec::new();
    for (object, trained) in &bottles {
        for &offset in &starts {
            for rep in 0..args.reps {
                plan.push((object.clone(), *trained, offset, rep));
            }
        }
    }

    let cancel = blindswitch_bus::shutdown::on_signals();
    let hub = if args.no_hub {
        None
    } else {
        Some(Hub::start(&profile, &blindswitch_rig::registry::access_table()).await?)
    };
    let services = start_services(&profile, &cancel).await?;
    let node = Node::start(&profile, "collect").await?;
    let mut labels = node.subscribe_queue::<TeacherState>(Topic::TeacherState, 8192).await?;
    let mut worlds = node.subscribe_latest::<WorldState>(Topic::WorldState).await?;
    for name in [blindswitch_world::SERVICE, blindswitch_teacher::SERVICE] {
        wait_alive(&node, &profile, name).await?;
    }

    let bar = blindswitch_rig::progress::bar(plan.len(), "collect");
    let wall = blindswitch_bus::clock::wall_instant();
    let mut demos = Vec::new();
    for (i, (object, trained, offset, rep)) in plan.iter().enumerate() {
        if cancel.is_cancelled() {
            break;
        }
        bar.set_message(format!("{object} {offset:+.3} m #{rep}"));
        let seed = args.seed + i as u64;
        let side = if *offset < 0.0 { "m" } else { "p" };
        let name = format!("{i:03}-{object}-{side}{:02.0}mm-r{rep}", offset.abs() * 1000.0);
        let demo = demonstrate(
            &profile,
            &node,
            &mut labels,
            &mut worlds,
            &args,
            &name,
            object,
            *trained,
            *offset,
            *rep,
            seed,
        )
        .await?;
        if !demo.kept {
            bar.println(format!("rejected {name}: {}", demo.reason.clone().unwrap_or_default()));
        }
        demos.push(demo);
        bar.inc(1);
    }
    bar.finish_and_clear();
    let wall_s = wall.elapsed().as_secs_f64();

    let kept: Vec<&Sidecar> = demos.iter().filter(|d| d.kept).collect();
    let manifest = serde_json::json!({
        "demonstrations": demos,
        "kept": kept.len(),
        "wall_s": wall_s,
        "software": concat!("blindswitch ", env!("CARGO_PKG_VERSION")),
    });
    let manifest_path = args.out.join("collection.json");
    std::fs::write(&manifest_path, serde_json::to_string_pretty(&manifest)?)
        .with_context(|| format!("cannot write {}", manifest_path.display()))?;
    let lengths: Vec<f64> = kept.iter().map(|d| d.duration_s).collect();
    let slides: Vec<usize> = kept.iter().map(|d| d.slides).collect();
    println!(
        "{} of {} demonstrations kept in {} ({wall_s:.1} s wall)",
        kept.len(),
        demos.len(),
        args.out.display()
    );
    if !lengths.is_empty() {
        let max = lengths.iter().cloned().fold(f64::MIN, f64::max);
        let min = lengths.iter().cloned().fold(f64::MAX, f64::min);
        let retried = kept.iter().filter(|d| d.attempts > 1).count();
        let directions =
            [-1i8, 1].map(|d| kept.iter().filter(|x| x.timeline.iter().any(|s| s.direction == d)).count());
        println!(
            "lengths {min:.1}-{max:.1} s; {retried} needed retries (slides per demonstration: max {}); slid toward -y in {}, toward +y in {}",
            slides.iter().max().unwrap_or(&0),
            directions[0],
            directions[1]
        );
    }
    cancel.cancel();
    for task in services {
        let _ = task.await;
    }
    node.close().await;
    if let Some(hub) = hub {
        hub.close().await;
    }
    Ok(())
}

async fn start_services(
    profile: &RigProfile,
    cancel: &CancellationToken,
) -> anyhow::Result<Vec<tokio::task::JoinHandle<()>>> {
    let mut tasks = Vec::new();
    let world = Node::start(profile, blindswitch_world::SERVICE).await?;
    let (p, c) = (profile.clone(), cancel.clone());
    tasks.push(tokio::spawn(async move {
        if let Err(e) = blindswitch_world::run(world, &p, c).await {
            tracing::error!("world failed: {e:#}");
        }
    }));
    let teacher = Node::start(profile, blindswitch_teacher::SERVICE).await?;
    let (p, c) = (profile.clone(), cancel.clone());
    tasks.push(tokio::spawn(async move {
        if let Err(e) = blindswitch_teacher::run(teacher, &p, c).await {
            tracing::error!("teacher failed: {e:#}");
        }
    }));
    Ok(tasks)
}

pub(crate) async fn wait_alive(node: &Node, profile: &RigProfile, name: &str) -> anyhow::Result<()> {
    let service = ServiceName::new(name)?;
    let deadline = blindswitch_bus::clock::wall_instant() + Duration::from_secs(20);
    while blindswitch_bus::clock::wall_instant() < deadline {
        if presence::alive(node.session(), &profile.rig, Duration::from_secs(1)).await?.contains(&service) {
            return Ok(());
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    bail!("{name} did not come up")
}

#[allow(clippy::too_many_arguments, reason = "one demonstration's coordinates, each named at the call")]
async fn demonstrate(
    profile: &RigProfile,
    node: &Node,
    labels: &mut blindswitch_bus::Subscriber<TeacherState>,
    worlds: &mut blindswitch_bus::Subscriber<WorldState>,
    args: &CollectArgs,
    name: &str,
    object: &str,
    trained: bool,
    offset: f64,
    rep: u32,
    seed: u64,
) -> anyhow::Result<Sidecar> {
    let timeout = Duration::from_secs(10);
    let session = node.session();
    let rig = &profile.rig;
    let path = args.out.join(format!("{name}.mcap"));
    let recording = Recording::start(profile, name, &path).await?;

    control::ask(session, rig, TEACHER_ARM, &(), timeout).await?;
    let reset = control::ask(
        session,
        rig,
        WORLD_RESET,
        &ResetRequest { object: object.to_owned(), slide_offset_m: offset, seed },
        timeout,
    )
    .await?;
    let start_ns = reset.start_ns;
    control::ask(
        session,
        rig,
        TEACHER_START,
        &TeacherStart { start_ns, object: object.to_owned(), operator: None },
        timeout,
    )
    .await?;

    let limit_ns = start_ns + (args.limit_s * 1e9) as u64;
    let mut timeline: Vec<TimelineSegment> = Vec::new();
    let mut attempts = 0;
    let mut finished = false;
    let mut end_ns = start_ns;
    let mut opened = false;
    loop {
        tokio::select! {
            label = labels.recv() => {
                let label = label?;
                if label.stamp_ns < start_ns {
                    continue;
                }
                end_ns = end_ns.max(label.stamp_ns);
                attempts = label.attempt;
                extend_timeline(&mut timeline, &label);
                if label.finished {
                    finished = true;
                    break;
                }
            }
            world = worlds.recv() => {
                let world = world?;
                if world.stamp_ns >= start_ns {
                    opened = world.opened;
                    if world.stamp_ns > limit_ns {
                        break;
                    }
                }
            }
        }
    }
    // Arm the teacher for the next one: it stops answering, so world waits at the next
    // tick and the recording ends there, not after seconds of holding.
    control::ask(session, rig, TEACHER_ARM, &(), timeout).await?;
    let report = recording.finish().await?;
    if let Some(world) = worlds.try_recv() {
        opened = world.opened;
    }
    let slides = timeline.iter().filter(|s| s.subtask == SubTask::Slide.name()).count();
    let reason = if !finished {
        Some(format!("not finished within {} s of sim time", args.limit_s))
    } else if !opened {
        Some("the teacher gave up: the cap is still closed".to_owned())
    } else if report.malformed > 0 {
        Some(format!("{} malformed messages", report.malformed))
    } else {
        None
    };
    let kept = reason.is_none();
    let mut demo = Sidecar {
        recording: path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
        object: object.to_owned(),
        trained,
        initial_offset_m: offset,
        seed,
        repetition: rep,
        start_ns,
        end_ns,
        duration_s: (end_ns - start_ns) as f64 * 1e-9,
        opened,
        attempts,
        slides,
        kept,
        reason,
        timeline,
        software: concat!("blindswitch ", env!("CARGO_PKG_VERSION")).to_owned(),
        rig: profile.kind().name().to_owned(),
        calibration: String::new(),
    };
    file_demo(&args.out, &path, name, &mut demo)?;
    Ok(demo)
}

/// Writes a demonstration's sidecar next to its recording `path` in `out`, first moving both
/// to `out/rejected/` when it was not kept; `demo.recording` becomes the recording's path.
pub(crate) fn file_demo(out: &Path, path: &Path, name: &str, demo: &mut Sidecar) -> anyhow::Result<()> {
    let dir = if demo.kept { out.to_owned() } else { out.join("rejected") };
    if !demo.kept {
        std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let moved = dir.join(&demo.recording);
        std::fs::rename(path, &moved)
            .with_context(|| format!("cannot move {} to {}", path.display(), moved.display()))?;
    }
    write_sidecar(&dir.join(format!("{name}.json")), demo)?;
    demo.recording = dir.join(&demo.recording).display().to_string();
    Ok(())
}

/// A demonstration's recorder, in this process with its own bus session.
pub(crate) struct Recording {
    cancel: CancellationToken,
    task: tokio::task::JoinHandle<anyhow::Result<blindswitch_recorder::RecorderReport>>,
}

impl Recording {
    /// Starts recording to `path`, and returns once the recorder hears the bus: a
    /// demonstration started after this is in the file from its first frame.
    pub(crate) async fn start(profile: &RigProfile, name: &str, path: &Path) -> anyhow::Result<Self> {
        let cancel = CancellationToken::new();
        let recorder =
            Node::start(profile, &format!("recorder-{}", name.split('-').next().unwrap_or("x"))).await?;
        let (p, c, out) = (profile.clone(), cancel.clone(), path.to_owned());
        let task = tokio::spawn(async move { blindswitch_recorder::run(recorder, &p, Some(out), c).await });
        tokio::time::sleep(Duration::from_millis(300)).await;
        // A recorder that could not open its file ends at once: no demonstration without it.
        if task.is_finished() {
            return match task.await.context("recorder task")? {
                Err(e) => Err(e),
                Ok(_) => Err(anyhow::anyhow!(
                    "the recorder of {} stopped before the demonstration",
                    path.display()
                )),
            };
        }
        Ok(Self { cancel, task })
    }

    /// Stops it after the last messages are in, and returns what it wrote.
    pub(crate) async fn finish(self) -> anyhow::Result<blindswitch_recorder::RecorderReport> {
        tokio::time::sleep(Duration::from_millis(100)).await;
        self.cancel.cancel();
        self.task.await.context("recorder task")?
    }
}

/// Adds a tick's label to a demonstration's timeline of sub-tasks.
pub(crate) fn extend_timeline(timeline: &mut Vec<TimelineSegment>, label: &TeacherState) {
    match timeline.last_mut() {
        Some(s) if s.subtask == label.subtask.name() => s.end_ns = label.stamp_ns,
        _ => timeline.push(TimelineSegment {
            subtask: label.subtask.name().to_owned(),
            direction: label.direction,
            start_ns: label.stamp_ns,
            end_ns: label.stamp_ns,
        }),
    }
}

fn write_sidecar(path: &Path, demo: &Sidecar) -> anyhow::Result<()> {
    std::fs::write(path, serde_json::to_string_pretty(demo)?)
        .with_context(|| format!("cannot write {}", path.display()))
}
