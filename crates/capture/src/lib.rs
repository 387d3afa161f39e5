//! Recording a rig's bus traffic to an MCAP file that Foxglove opens: the recorder service
//! runs it for a whole session, the supervisor once per trial.
//!
//! It subscribes to `bs/<rig>/**`, checks each payload against its topic's message type, and
//! writes the wire bytes with the `.msg` schema. Malformed payloads and keys of no known
//! topic are dropped and counted, never written: a file Foxglove cannot decode is worse than a
//! gap. The open chunk is flushed every `flush_interval_ms`, so a killed recorder loses at most
//! that much.

use std::collections::{BTreeMap, HashSet};
use std::path::PathBuf;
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
        }
    }
}

/// What a recording run did.
#[derive(Debug, Clone, Default)]
pub struct RecorderReport {
    /// The file written.
    pub path: PathBuf,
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
    let queue = node.subscribe_raw(&node.rig().all(), settings.queue).await?;
    tracing::info!(path = %path.display(), "recording {}", node.rig().all());

    let stop = Arc::new(AtomicBool::new(false));
    let flush_every = Duration::from_millis(settings.flush_interval_ms.max(1));
    let worker = {
        let stop = stop.clone();
        let counters = node.counters().clone();
        std::thread::Builder::new()
            .name("recorder-writer".into())
            .spawn(move || write_loop(writer, queue, &stop, flush_every, &counters, &settings.exclude))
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

fn write_loop(
    mut writer: RecordingWriter,
    queue: RawQueue,
    stop: &AtomicBool,
    flush_every: Duration,
    counters: &blindswitch_bus::Counters,
    exclude: &[String],
) -> anyhow::Result<RecorderReport> {
    let mut report = RecorderReport { path: writer.path().to_owned(), ..Default::default() };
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
        }
    }
    writer.finish()?;
    Ok(report)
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
