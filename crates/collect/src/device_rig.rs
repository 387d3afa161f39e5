//! `collect` on a rig with devices (real or emulated): the teacher's motion flow over the real
//! drivers, learning the world from an operator. The demonstration protocol says which
//! bottle goes on which marker; the teacher asks for each placement and, after each flick,
//! whether the cap opened; the operator answers with `blindswitch judge` (any terminal), a key
//! in this one, or the dashboard's buttons. Every question and answer is a `teacher/events`
//! message, so it is in the demonstration's recording.
//!
//! A collection is resumable: a demonstration whose sidecar is in the output folder (kept, or
//! under `rejected/`) is done; one the operator aborted, or that Ctrl-C interrupted, is
//! deleted and done again by the next run of the same command.

use std::io::IsTerminal;
use std::path::Path;
use std::time::Duration;

use anyhow::{bail, Context};
use blindswitch_bus::{control, presence, Node, RigProfile};
use blindswitch_calibration::{Calibration, CalibrationSettings};
use blindswitch_dataset::{Sidecar, TimelineSegment};
use blindswitch_schemas::control::{
    JudgeRequest, OperatorPlacement, OperatorVerdict, TeacherStart, TEACHER_ARM, TEACHER_JUDGE, TEACHER_START,
};
use blindswitch_schemas::keys::{ServiceName, Topic};
use blindswitch_schemas::{SubTask, TeacherState, TrialEvent, TrialEventKind, TrialOutcome};
use blindswitch_sim::Catalog;
use blindswitch_teacher::{TeacherJudge, TeacherSettings};
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

use crate::demos::{DemoProtocol, PlannedDemo};
use crate::sim_rig::{extend_timeline, file_demo, CollectArgs, Recording};

/// How one demonstration ended.
enum Ending {
    /// The teacher's flow ran to its end (the cap opened, or it gave up).
    Finished,
    /// It ran past the protocol's limit.
    TimedOut,
    /// The operator aborted it: not kept.
    Aborted(String),
    /// Ctrl-C: not kept, and the collection stops.
    Interrupted,
}

/// Collects the demonstration protocol's demonstrations on a rig with devices, asking the
/// operator for each placement and each flick's outcome (resumable).
pub async fn collect(profile: RigProfile, args: CollectArgs) -> anyhow::Result<()> {
    let kind = profile.kind();
    let Some(protocol_path) = args.protocol.as_deref() else {
        bail!(
            "collect on the {} rig needs --protocol: the demonstration protocol the operator follows (bottles and markers, e.g. deploy/protocols/demos-real.toml)",
            kind.name()
        )
    };
    let teacher: TeacherSettings = profile.section(blindswitch_teacher::SERVICE)?;
    if teacher.judge != TeacherJudge::Operator {
        bail!(
            "rig profile {}: teacher.judge: the teacher of the {} rig must learn the world from the operator: set `judge = \"operator\"` in [teacher]",
            profile.origin,
            kind.name()
        );
    }
    let settings: CalibrationSettings = profile.section(blindswitch_calibration::SECTION)?;
    let calibration = Calibration::load(&settings, &profile.origin)?;
    let catalog = Catalog::of_rig(profile.catalog.as_deref())?;
    let protocol = DemoProtocol::load(protocol_path)?;
    let plan = protocol.plan(&catalog)?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    let done = |d: &PlannedDemo| {
        let file = format!("{}.json", d.name);
        args.out.join(&file).exists() || args.out.join("rejected").join(&file).exists()
    };
    let todo: Vec<&PlannedDemo> = plan.iter().filter(|d| !done(d)).collect();
    println!(
        "{}: {} demonstrations, {} to go, into {} (calibration {})",
        protocol.name,
        plan.len(),
        todo.len(),
        args.out.display(),
        calibration.id()
    );

    let cancel = blindswitch_bus::shutdown::on_signals();
    // The operator's node: on a secured bus it presents the operator's certificate, which may
    // arm, start and answer the teacher (the teacher and the recorders present their own).
    let node = Node::start(&profile, "operator-collect").await?;
    let mut events = node.subscribe_queue::<TrialEvent>(Topic::TeacherEvents, 1024).await?;
    let mut labels = node.subscribe_queue::<TeacherState>(Topic::TeacherState, 8192).await?;
    let teacher_name = ServiceName::new(blindswitch_teacher::SERVICE)?;
    let alive = presence::alive(node.session(), &profile.rig, Duration::from_secs(1)).await?;
    // The teacher runs in this process unless the rig runs one; it outlives Ctrl-C, which
    // it must still hear about (the abort in the recording).
    let teacher_cancel = CancellationToken::new();
    let teacher_task = match alive.contains(&teacher_name) {
        true => None,
        false => {
            let teacher = Node::start(&profile, blindswitch_teacher::SERVICE).await?;
            let (p, c) = (profile.clone(), teacher_cancel.clone());
            Some(tokio::spawn(async move {
                if let Err(e) = blindswitch_teacher::run(teacher, &p, c).await {
                    tracing::error!("teacher failed: {e:#}");
                }
            }))
        }
    };
    for name in [blindswitch_hand::SERVICE, blindswitch_teacher::SERVICE] {
        crate::sim_rig::wait_alive(&node, &profile, name).await.with_context(|| {
            format!("is the {} rig up (`blindswitch --rig {} up`)?", kind.name(), kind.name())
        })?;
    }
    let mut keys = Keys::start();
    if keys.live {
        println!("keys: p placed, o opened, n not opened, a abort (or `blindswitch judge ...` anywhere)");
    }

    let wall = blindswitch_bus::clock::wall_instant();
    let (mut kept, mut rejected, mut aborted) = (0, 0, 0);
    for (k, planned) in todo.iter().enumerate() {
        if cancel.is_cancelled() {
            break;
        }
        println!("[{}/{}] {}", k + 1, todo.len(), planned.name);
        let rig = Rig {
            profile: &profile,
            node: &node,
            protocol: &protocol,
            calibration: &calibration,
            planned: plan.len(),
        };
        let (ending, sidecar) =
            demonstrate(&rig, &mut events, &mut labels, &mut keys, &cancel, &args.out, planned).await?;
        match (ending, sidecar) {
            (Ending::Interrupted, _) => {
                println!("interrupted: {} is not kept; the same command goes on from it", planned.name);
                break;
            }
            (Ending::Aborted(why), _) => {
                aborted += 1;
                println!(
                    "aborted {}: {why}; not kept (the next run of this command records it again)",
                    planned.name
                );
            }
            (_, Some(demo)) if demo.kept => kept += 1,
            (_, Some(demo)) => {
                rejected += 1;
                println!("rejected {}: {}", planned.name, demo.reason.unwrap_or_default());
            }
            (_, None) => {}
        }
    }
    keys.stop();
    let wall_s = wall.elapsed().as_secs_f64();
    let left = plan.iter().filter(|d| !done(d)).count();
    let manifest = serde_json::json!({
        "protocol": protocol.name,
        "planned": plan.len(),
        "left": left,
        "rig": kind.name(),
        "calibration": calibration.id(),
        "software": concat!("blindswitch ", env!("CARGO_PKG_VERSION")),
    });
    let manifest_path = args.out.join("collection.json");
    std::fs::write(&manifest_path, serde_json::to_string_pretty(&manifest)?)
        .with_context(|| format!("cannot write {}", manifest_path.display()))?;
    println!(
        "this run: {kept} kept, {rejected} rejected, {aborted} aborted in {wall_s:.1} s wall; {left} of {} demonstrations left",
        plan.len()
    );
    teacher_cancel.cancel();
    if let Some(task) = teacher_task {
        let _ = task.await;
    }
    node.close().await;
    Ok(())
}

/// What every demonstration of a collection shares.
struct Rig<'a> {
    profile: &'a RigProfile,
    node: &'a Node,
    protocol: &'a DemoProtocol,
    calibration: &'a Calibration,
    /// Demonstrations in the protocol.
    planned: usize,
}

async fn demonstrate(
    rig: &Rig<'_>,
    events: &mut blindswitch_bus::Subscriber<TrialEvent>,
    labels: &mut blindswitch_bus::Subscriber<TeacherState>,
    keys: &mut Keys,
    cancel: &CancellationToken,
    out: &Path,
    planned: &PlannedDemo,
) -> anyhow::Result<(Ending, Option<Sidecar>)> {
    let timeout = Duration::from_secs(10);
    let (session, id) = (rig.node.session(), &rig.profile.rig);
    let path = out.join(format!("{}.mcap", planned.name));
    if path.exists() {
        // No sidecar: an earlier run stopped in it (killed, not Ctrl-C). It was never kept.
        println!("  removing {}, the unfinished recording of an earlier run", path.display());
        std::fs::remove_file(&path).with_context(|| format!("cannot delete {}", path.display()))?;
    }
    let recording = Recording::start(rig.profile, &planned.name, &path).await?;
    control::ask(session, id, TEACHER_ARM, &(), timeout).await?;
    let placement = OperatorPlacement {
        demo: planned.name.clone(),
        marker: planned.marker.clone(),
        marker_mm: planned.marker_mm,
        slide_offset_m: planned.offset_m,
        number: planned.index as u32 + 1,
        of: rig.planned as u32,
    };
    let start = TeacherStart { start_ns: 0, object: planned.object.clone(), operator: Some(placement) };
    control::ask(session, id, TEACHER_START, &start, timeout).await?;

    let limit = Duration::from_secs_f64(rig.protocol.limit_s);
    let mut started: Option<(u64, std::time::Instant)> = None;
    let mut timeline: Vec<TimelineSegment> = Vec::new();
    let (mut attempts, mut end_ns, mut opened) = (0, 0, false);
    let (mut verdict_in, mut last_label) = (false, None::<std::time::Instant>);
    let mut poll = tokio::time::interval(Duration::from_millis(200));
    let ending = loop {
        tokio::select! {
            event = events.recv() => {
                let event = event?;
                if event.trial_id != planned.name {
                    continue;
                }
                match event.kind {
                    TrialEventKind::Asked => println!("  teacher: {}", event.detail),
                    TrialEventKind::Answered => println!("  operator: {}", event.detail),
                    TrialEventKind::Started => started = Some((event.stamp_ns, blindswitch_bus::clock::wall_instant())),
                    TrialEventKind::Finished => {
                        opened = event.outcome == TrialOutcome::Complete;
                        verdict_in = true;
                        if last_label.is_some() {
                            break Ending::Finished;
                        }
                    }
                    TrialEventKind::Aborted => break Ending::Aborted(event.detail),
                    _ => {}
                }
            }
            label = labels.recv() => {
                let label = label?;
                let Some((start_ns, _)) = started else { continue };
                if label.stamp_ns < start_ns {
                    continue;
                }
                end_ns = end_ns.max(label.stamp_ns);
                attempts = label.attempt;
                extend_timeline(&mut timeline, &label);
                // The teacher says how it ended on `teacher/events` and labels the tick: both
                // in, in either order, the demonstration is over.
                if label.finished && last_label.is_none() {
                    last_label = Some(blindswitch_bus::clock::wall_instant());
                    if verdict_in {
                        break Ending::Finished;
                    }
                }
            }
            Some(verdict) = keys.next() => {
                match control::ask(session, id, TEACHER_JUDGE, &JudgeRequest { verdict }, timeout).await {
                    Ok(_) => {}
                    Err(e) => println!("  {}: {e}", verdict.name()),
                }
            }
            _ = poll.tick() => {
                if started.is_some_and(|(_, at)| at.elapsed() > limit) {
                    break Ending::TimedOut;
                }
                if last_label.is_some_and(|at| at.elapsed() > Duration::from_secs(2)) {
                    tracing::warn!("the teacher's finished event never came: the demonstration counts as not opened");
                    break Ending::Finished;
                }
            }
            _ = cancel.cancelled() => break Ending::Interrupted,
        }
    };
    if matches!(ending, Ending::Interrupted | Ending::TimedOut) {
        // The teacher stops at once and says so in the recording.
        let abort = JudgeRequest { verdict: OperatorVerdict::Abort };
        if let Err(e) = control::ask(session, id, TEACHER_JUDGE, &abort, timeout).await {
            tracing::warn!("the teacher did not take the abort: {e}");
        }
    }
    control::ask(session, id, TEACHER_ARM, &(), timeout).await?;
    let report = recording.finish().await?;
    if matches!(ending, Ending::Aborted(_) | Ending::Interrupted) {
        std::fs::remove_file(&path).with_context(|| format!("cannot delete {}", path.display()))?;
        return Ok((ending, None));
    }
    let start_ns = started.map_or(0, |(s, _)| s);
    let reason = match ending {
        Ending::TimedOut => Some(format!("not finished within the protocol's {} s", rig.protocol.limit_s)),
        _ if !opened => Some("the teacher gave up: the operator said the cap is still closed".to_owned()),
        _ if report.malformed > 0 => Some(format!("{} malformed messages", report.malformed)),
        _ => None,
    };
    let kept = reason.is_none();
    let mut demo = Sidecar {
        recording: format!("{}.mcap", planned.name),
        object: planned.object.clone(),
        trained: planned.trained,
        initial_offset_m: planned.offset_m,
        seed: planned.index as u64,
        repetition: planned.repetition,
        start_ns,
        end_ns: end_ns.max(start_ns),
        duration_s: end_ns.saturating_sub(start_ns) as f64 * 1e-9,
        opened,
        attempts,
        slides: timeline.iter().filter(|s| s.subtask == SubTask::Slide.name()).count(),
        kept,
        reason,
        timeline,
        software: concat!("blindswitch ", env!("CARGO_PKG_VERSION")).to_owned(),
        rig: rig.profile.kind().name().to_owned(),
        calibration: rig.calibration.id(),
    };
    file_demo(out, &path, &planned.name, &mut demo)?;
    Ok((ending, Some(demo)))
}

/// Single-key answers in the terminal collect runs in: `p` placed, `o` opened, `n` not
/// opened, `a` abort. The terminal is put out of line mode (no echo, no Enter) while the
/// collection runs and restored after; Ctrl-C still interrupts. Nothing is read when standard
/// input is not a terminal (a script, CI): answers then come from `blindswitch judge`.
struct Keys {
    live: bool,
    rx: mpsc::Receiver<OperatorVerdict>,
    saved: Option<nix::sys::termios::Termios>,
}

impl Keys {
    fn start() -> Self {
        // A key waits in the reading thread while eight are unread: none is dropped.
        let (tx, rx) = mpsc::channel(8);
        let stdin = std::io::stdin();
        if !stdin.is_terminal() {
            return Self { live: false, rx, saved: None };
        }
        use nix::sys::termios::{tcgetattr, tcsetattr, LocalFlags, SetArg};
        let saved = match tcgetattr(&stdin) {
            Ok(t) => t,
            Err(e) => {
                tracing::warn!("no single-key answers: cannot read the terminal's mode: {e}");
                return Self { live: false, rx, saved: None };
            }
        };
        let mut raw = saved.clone();
        raw.local_flags.remove(LocalFlags::ICANON | LocalFlags::ECHO);
        if let Err(e) = tcsetattr(&stdin, SetArg::TCSANOW, &raw) {
            tracing::warn!("no single-key answers: cannot set the terminal's mode: {e}");
            return Self { live: false, rx, saved: None };
        }
        // A blocking read of one byte at a time; the thread ends with the process.
        std::thread::spawn(move || {
            use std::io::Read;
            let mut byte = [0u8; 1];
            let mut stdin = std::io::stdin();
            while let Ok(1) = stdin.read(&mut byte) {
                let verdict = match byte[0].to_ascii_lowercase() {
                    b'p' => OperatorVerdict::Placed,
                    b'o' => OperatorVerdict::Opened,
                    b'n' => OperatorVerdict::NotOpened,
                    b'a' => OperatorVerdict::Abort,
                    _ => continue,
                };
                if tx.blocking_send(verdict).is_err() {
                    break;
                }
            }
        });
        Self { live: true, rx, saved: Some(saved) }
    }

    /// The next key's answer; never, where keys are not read.
    async fn next(&mut self) -> Option<OperatorVerdict> {
        match self.live {
            true => self.rx.recv().await,
            false => std::future::pending().await,
        }
    }

    /// Gives the terminal its line mode back.
    fn stop(&mut self) {
        if let Some(saved) = self.saved.take() {
            let _ =
                nix::sys::termios::tcsetattr(std::io::stdin(), nix::sys::termios::SetArg::TCSANOW, &saved);
        }
    }
}

impl Drop for Keys {
    fn drop(&mut self) {
        self.stop();
    }
}
