//! Recording a rig's bus traffic to an MCAP file that Foxglove opens: the recorder service
//! runs it for a whole session, the supervisor once per trial.
//!
//! It subscribes to `bs/<rig>/**`, checks each payload against its topic's message type, and
//! writes the wire bytes with the `.msg` schema. Malformed payloads and keys of no known
//! topic are dropped and counted, never written: a file Foxglove cannot decode is worse than a
//! gap. The open chunk is flushed every `flush_interval_ms`, so a killed recorder loses at most
//! that much.
//!
//! A long session is bounded: the file is split every `split_mb` (parts `<name>-001.mcap`, ...,
//! each a whole MCAP file), and once this run's parts hold more than `keep_mb` the oldest are
//! deleted, with a warning, as a rotating log is. At the defaults (1 GiB parts, 20 GiB kept) a
//! rig recording every topic (about 100 MB a minute) keeps its newest three hours or so.

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use blindswitch_bus::{declared_type, wall_ns, Node, RawQueue, RawSample, RigProfile};
use blindswitch_recording::{Compression, RecordingWriter, WriterOptions};
use blindswitch_schemas::keys::Topic;
use blindswitch_schemas::{AnyMessage, MessageType};
use serde::Deserialize;
use tokio_util::sync::CancellationToken;

/// The rig-profile section the settings come from (the recorder service's).
pub const SECTION: &str = blindswitch_schemas::keys::services::RECORDER;

/// The `[recorder]` section of a rig profile.
#[derive(Debug, Clone, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecorderSettings {
    /// Folder for recordings named `<rig>-<UTC time>.mcap`.
    pub dir: PathBuf,
    /// Close and flush the open chunk this often (wall time: it bounds what a crash loses).
    pub flush_interval_ms: u64,
    /// Close a chunk once it holds this many bytes.
    pub chunk_bytes: u64,
    /// Chunk compression: none, zstd or lz4.
    pub compression: String,
    /// Samples buffered between Zenoh and the writer before new ones are dropped.
    pub queue: usize,
    /// Topics (paths such as `tactile/raw`) not to record.
    pub exclude: Vec<String>,
    /// Start a new part once the file holds this many MiB (0: never split).
    pub split_mb: u64,
    /// Delete this run's oldest parts once they hold more than this many MiB together
    /// (0: keep everything). The part being written is never deleted.
    pub keep_mb: u64,
}

impl Default for RecorderSettings {
    fn default() -> Self {
        Self {
            dir: PathBuf::from("recordings"),
            flush_interval_ms: 500,
            chunk_bytes: 4 << 20,
            compression: "zstd".into(),
            queue: 65_536,
            exclude: Vec::new(),
            split_mb: 1024,
            keep_mb: 20 * 1024,
        }
    }
}

/// What a recording run did.
#[derive(Debug, Clone, Default)]
pub struct RecorderReport {
    /// The file written (its first part).
    pub path: PathBuf,
    /// Every part written, oldest first (one unless the file was split).
    pub parts: Vec<PathBuf>,
    /// Parts deleted to stay within `keep_mb`.
    pub deleted: Vec<PathBuf>,
    /// Messages written per topic key.
    pub written: BTreeMap<String, u64>,
    /// Payloads dropped because they did not decode as their topic's type.
    pub malformed: u64,
    /// Samples on keys of no known topic.
    pub unknown: u64,
}

/// Where this run writes: `out` if given, else a new file in the profile's folder.
pub fn output_path(profile: &RigProfile, settings: &RecorderSettings, out: Option<PathBuf>) -> PathBuf {
    out.unwrap_or_else(|| {
        let time = humantime::format_rfc3339_seconds(blindswitch_bus::clock::wall_time()).to_string();
        settings.dir.join(format!("{}-{}.mcap", profile.rig, time.replace(':', "-")))
    })
}

/// Records the rig until `cancel` fires, then closes the file properly.
pub async fn run(
    node: Node,
    profile: &RigProfile,
    out: Option<PathBuf>,
    cancel: CancellationToken,
) -> anyhow::Result<RecorderReport> {
    let settings: RecorderSettings = profile.section(SECTION)?;
    run_with(node, profile, settings, out, cancel).await
}

/// [`run`] with settings other than the profile's (the supervisor records each trial so).
pub async fn run_with(
    node: Node,
    profile: &RigProfile,
    settings: RecorderSettings,
    out: Option<PathBuf>,
    cancel: CancellationToken,
) -> anyhow::Result<RecorderReport> {
    let compression: Compression = settings
        .compression
        .parse()
        .map_err(|e: String| anyhow::anyhow!("rig profile {}: recorder.compression: {e}", profile.origin))?;
    let path = output_path(profile, &settings, out);
    let options = WriterOptions {
        chunk_bytes: settings.chunk_bytes,
        compression,
        metadata: [
            ("rig".to_owned(), profile.rig.to_string()),
            ("profile".to_owned(), profile.origin.clone()),
            ("software".to_owned(), concat!("blindswitch ", env!("CARGO_PKG_VERSION")).to_owned()),
        ]
        .into(),
    };
    let writer = RecordingWriter::create(&path, &options).context("cannot start the recording")?;
    let bounds = Bounds { split_bytes: settings.split_mb << 20, keep_bytes: settings.keep_mb << 20, options };
    let queue = node.subscribe_raw(&node.rig().all(), settings.queue).await?;
    tracing::info!(path = %path.display(), "recording {}", node.rig().all());

    let stop = Arc::new(AtomicBool::new(false));
    let flush_every = Duration::from_millis(settings.flush_interval_ms.max(1));
    let worker = {
        let stop = stop.clone();
        let counters = node.counters().clone();
        std::thread::Builder::new()
            .name("recorder-writer".into())
            .spawn(move || {
                write_loop(writer, bounds, queue, &stop, flush_every, &counters, &settings.exclude)
            })
            .context("cannot start the writer thread")?
    };
    cancel.cancelled().await;
    stop.store(true, Ordering::Release);
    let report = tokio::task::spawn_blocking(move || worker.join())
        .await
        .context("writer thread lost")?
        .map_err(|_| anyhow::anyhow!("the writer thread panicked"))??;
    tracing::info!(
        path = %report.path.display(),
        messages = report.written.values().sum::<u64>(),
        malformed = report.malformed,
        "recording closed"
    );
    node.close().await;
    Ok(report)
}

/// When a recording is split, and how much of it is kept.
struct Bounds {
    split_bytes: u64,
    keep_bytes: u64,
    options: WriterOptions,
}

/// The path of part `n` (1, 2, ...) of a recording whose first part is `first`.
fn part_path(first: &Path, n: usize) -> PathBuf {
    let stem = first.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    first.with_file_name(format!("{stem}-{n:03}.mcap"))
}

fn write_loop(
    mut writer: RecordingWriter,
    bounds: Bounds,
    queue: RawQueue,
    stop: &AtomicBool,
    flush_every: Duration,
    counters: &blindswitch_bus::Counters,
    exclude: &[String],
) -> anyhow::Result<RecorderReport> {
    let first = writer.path().to_owned();
    let mut report = RecorderReport { path: first.clone(), parts: vec![first.clone()], ..Default::default() };
    let mut warned_keys = HashSet::new();
    let mut last_flush = blindswitch_bus::clock::wall_instant();
    loop {
        let stopping = stop.load(Ordering::Acquire);
        // On stop, drain what is queued without waiting, then close.
        let sample = if stopping { queue.try_recv() } else { queue.recv_timeout(flush_every / 4)? };
        match sample {
            Some(sample) if excluded(&sample.key, exclude) => {}
            Some(sample) => record(&mut writer, sample, &mut report, &mut warned_keys, counters)?,
            None if stopping => break,
            None => {}
        }
        if last_flush.elapsed() >= flush_every {
            writer.flush()?;
            last_flush = blindswitch_bus::clock::wall_instant();
            let size = std::fs::metadata(writer.path()).map(|m| m.len()).unwrap_or(0);
            if bounds.split_bytes > 0 && size >= bounds.split_bytes {
                let next = part_path(&first, report.parts.len());
                let full = std::mem::replace(
                    &mut writer,
                    RecordingWriter::create(&next, &bounds.options).context("cannot start the next part")?,
                );
                full.finish()?;
                tracing::info!(part = %next.display(), "recording split");
                report.parts.push(next);
                keep_within(bounds.keep_bytes, &mut report);
            }
        }
    }
    writer.finish()?;
    Ok(report)
}

/// Deletes the oldest finished parts while the parts on disk hold more than `keep_bytes`.
fn keep_within(keep_bytes: u64, report: &mut RecorderReport) {
    if keep_bytes == 0 {
        return;
    }
    let size = |p: &PathBuf| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
    loop {
        let kept: Vec<&PathBuf> = report.parts.iter().filter(|p| !report.deleted.contains(p)).collect();
        let total: u64 = kept.iter().map(|p| size(p)).sum();
        // The newest part is the one being written.
        let [oldest, _, ..] = kept.as_slice() else { return };
        if total <= keep_bytes {
            return;
        }
        let oldest = (*oldest).clone();
        match std::fs::remove_file(&oldest) {
            Ok(()) => tracing::warn!(
                part = %oldest.display(), keep_mb = keep_bytes >> 20,
                "deleted the oldest part of the recording to stay within keep_mb"
            ),
            Err(e) => tracing::warn!(part = %oldest.display(), error = %e, "cannot delete an old part"),
        }
        report.deleted.push(oldest);
    }
}

fn excluded(key: &str, exclude: &[String]) -> bool {
    !exclude.is_empty() && Topic::from_key(key).is_some_and(|(_, t)| exclude.iter().any(|e| *e == t.path()))
}

fn record(
    writer: &mut RecordingWriter,
    sample: RawSample,
    report: &mut RecorderReport,
    warned_keys: &mut HashSet<String>,
    counters: &blindswitch_bus::Counters,
) -> anyhow::Result<()> {
    let ty = match Topic::from_key(&sample.key) {
        Some((_, topic)) => Some(topic.message_type()),
        None => declared_type(&sample.encoding).and_then(MessageType::by_name),
    };
    let Some(ty) = ty else {
        report.unknown += 1;
        if warned_keys.insert(sample.key.clone()) {
            tracing::warn!(key = %sample.key, encoding = %sample.encoding, "not recording a key of no known topic");
        }
        return Ok(());
    };
    let checked = match declared_type(&sample.encoding) {
        Some(declared) if declared != ty.name => {
            Err(format!("the sender declared {declared}, the topic carries {}", ty.name))
        }
        _ => AnyMessage::decode(ty.name, &sample.payload).map_err(|e| e.to_string()),
    };
    match checked {
        Ok(message) => {
            writer.write(&sample.key, ty, message.stamp_ns(), wall_ns(), &sample.payload)?;
            counters.add_received();
            *report.written.entry(sample.key).or_insert(0) += 1;
        }
        Err(error) => {
            counters.add_malformed();
            report.malformed += 1;
            tracing::warn!(key = %sample.key, %error, "dropped a malformed message");
        }
    }
    Ok(())
}
