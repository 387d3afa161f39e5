//! Recording a rig's bus traffic to MCAP files that Foxglove opens: the recorder service
//! writes one for a whole session, the supervisor one per trial.
//!
//! A [`Capture`] subscribes once and writes into one file at a time, opened and closed while
//! the subscription stays: the supervisor's trials come and go without a new subscription
//! (and the wait for it to reach the publishers) each time. It subscribes to `bs/<rig>/**`, or,
//! with topics excluded, to each other topic's key, so that an excluded topic (the raw tactile
//! frames, most of the bytes) is not even sent to it; keys of no known topic are then not
//! recorded. It checks each payload against its topic's message type, and writes the wire
//! bytes with the `.msg` schema. Malformed payloads and keys of no known
//! topic are dropped and counted, never written: a file Foxglove cannot decode is worse than a
//! gap. The open chunk is flushed every `flush_interval_ms`, so a killed recorder loses at most
//! that much.
//!
//! A long session is bounded: the file is split every `split_mb` (parts `<name>-001.mcap`, ...,
//! each a whole MCAP file), and once this run's parts hold more than `keep_mb` the oldest are
//! deleted, with a warning, as a rotating log is. At the defaults (1 GiB parts, 20 GiB kept) a
//! rig recording every topic (about 100 MB a minute) keeps its newest three hours or so.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Duration;

use blindswitch_bus::{declared_type, wall_ns, BusError, Node, RawQueue, RawSample, RawWaker, RigProfile};
use blindswitch_calibration::{Calibration, CalibrationError, CalibrationSettings};
use blindswitch_recording::{Compression, RecordingError, RecordingWriter, WriterOptions};
use blindswitch_schemas::keys::RigId;
use blindswitch_schemas::keys::Topic;
use blindswitch_schemas::{AnyMessage, MessageType};
use serde::Deserialize;

/// The rig-profile section the settings come from (the recorder service's).
pub const SECTION: &str = blindswitch_schemas::keys::services::RECORDER;

/// Why a capture could not start, or a recording could not be written. Names the profile
/// field or the file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CaptureError {
    /// The profile's recorder section or its calibration is wrong.
    #[error(transparent)]
    Profile(#[from] blindswitch_bus::profile::ProfileError),
    /// The profile's `recorder.compression` names no compression.
    #[error("rig profile {origin}: recorder.compression: {reason}")]
    Compression {
        /// The profile.
        origin: String,
        /// What is wrong with the value.
        reason: String,
    },
    /// The rig's calibration, which a recording carries, could not be read.
    #[error(transparent)]
    Calibration(#[from] CalibrationError),
    /// The subscription to the rig failed.
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The writer thread could not start.
    #[error("cannot start the recording's writer thread: {0}")]
    Thread(std::io::Error),
    /// The writer thread is gone (it panicked), or is so far behind that its commands queue up.
    #[error("the recording's writer thread is {0}")]
    Writer(&'static str),
    /// A close with no recording open.
    #[error("no recording is open")]
    NotOpen,
    /// A file (a recording or its next part) could not be written; the recording takes
    /// nothing more after it.
    #[error(transparent)]
    Recording(#[from] RecordingError),
}

impl CaptureError {
    /// Whether the input is to blame (the profile, the calibration, a recording's path),
    /// rather than the machine: the command line exits 2 for these, as for any bad input.
    pub fn is_bad_input(&self) -> bool {
        matches!(
            self,
            Self::Profile(_) | Self::Compression { .. } | Self::Calibration(_) | Self::Recording(_)
        )
    }
}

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
    pub exclude: Vec<Topic>,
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
    /// Hand and world states not written again: the world publishes an episode's first state
    /// again while its first tick waits (for a service that joined late), and a recording
    /// holds each state once, so that two runs of the same seed record the same stream.
    pub repeated: u64,
}

/// The keys a recording subscribes to: the whole rig, or each topic not excluded.
fn selectors(rig: &RigId, exclude: &[Topic]) -> Vec<String> {
    if exclude.is_empty() {
        return vec![rig.all()];
    }
    Topic::ALL.iter().filter(|t| !exclude.contains(t)).map(|t| rig.topic_key(*t)).collect()
}

/// How long a new subscription is given to reach the publishers ([`Capture::settle`]): without
/// it a trial's first messages (its reset and start events) were missing from the file.
const SETTLE: Duration = Duration::from_millis(200);

/// A subscription to the rig that writes into one MCAP file at a time ([`Capture::open`],
/// [`Capture::close`]); what comes while no file is open is dropped. Dropping it stops the
/// writer thread.
pub struct Capture {
    control: mpsc::SyncSender<Command>,
    waker: RawWaker,
    bounds: Bounds,
    settled: tokio::time::Instant,
}

/// How each file is written, when it is split, and how much of it is kept.
#[derive(Clone)]
struct Bounds {
    options: WriterOptions,
    split_bytes: u64,
    keep_bytes: u64,
}

enum Command {
    Open(Box<OpenFile>),
    Close(tokio::sync::oneshot::Sender<Result<RecorderReport, CaptureError>>),
    Stop,
}

impl Capture {
    /// Subscribes to the rig (less `settings.exclude`) and starts the writer thread.
    pub async fn start(
        node: &Node,
        profile: &RigProfile,
        settings: &RecorderSettings,
    ) -> Result<Capture, CaptureError> {
        let compression: Compression = settings
            .compression
            .parse()
            .map_err(|reason: String| CaptureError::Compression { origin: profile.origin.clone(), reason })?;
        let mut metadata: std::collections::BTreeMap<String, String> = [
            ("rig".to_owned(), profile.rig.to_string()),
            ("rig_kind".to_owned(), profile.kind().name().to_owned()),
            ("profile".to_owned(), profile.origin.clone()),
            ("software".to_owned(), concat!("blindswitch ", env!("CARGO_PKG_VERSION")).to_owned()),
        ]
        .into();
        // A rig with devices records with their calibration, whole: a recording says what its
        // joints and taxels were measured against.
        let calibration: CalibrationSettings = profile.section(blindswitch_calibration::SECTION)?;
        if calibration != CalibrationSettings::default() {
            let c = Calibration::load(&calibration, &profile.origin)?;
            metadata.extend(c.metadata());
        }
        let options = WriterOptions { chunk_bytes: settings.chunk_bytes, compression, metadata };
        let queue = node.subscribe_raw(&selectors(node.rig(), &settings.exclude), settings.queue).await?;
        let settled = tokio::time::Instant::from_std(blindswitch_bus::clock::wall_instant()) + SETTLE;
        let waker = queue.waker();
        // Open and close come one at a time (a close waits for its report): a few is plenty.
        let (control, commands) = mpsc::sync_channel(4);
        let flush_every = Duration::from_millis(settings.flush_interval_ms.max(1));
        let counters = node.counters().clone();
        std::thread::Builder::new()
            .name("recorder-writer".into())
            .spawn(move || write_loop(&queue, &commands, flush_every, &counters))
            .map_err(CaptureError::Thread)?;
        let bounds =
            Bounds { options, split_bytes: settings.split_mb << 20, keep_bytes: settings.keep_mb << 20 };
        Ok(Capture { control, waker, bounds, settled })
    }

    /// Returns once the subscription has had time to reach the publishers (200 ms from
    /// [`Capture::start`]): a file opened before may miss the first messages sent to it.
    pub async fn settle(&self) {
        tokio::time::sleep_until(self.settled).await;
    }

    /// Starts writing into a new file at `path` (closing the one open, if any): every message
    /// that arrives from now on goes into it.
    pub fn open(&self, path: &Path) -> Result<(), CaptureError> {
        let writer = RecordingWriter::create(path, &self.bounds.options)?;
        let file = OpenFile {
            report: RecorderReport {
                path: path.to_owned(),
                parts: vec![path.to_owned()],
                ..Default::default()
            },
            writer,
            bounds: self.bounds.clone(),
            last_flush: blindswitch_bus::clock::wall_instant(),
            failed: None,
            newest_state: HashMap::new(),
        };
        self.send(Command::Open(Box::new(file)))
    }

    /// Closes the open file with everything that arrived before this call; its report, or why
    /// it failed (a full disk).
    pub async fn close(&self) -> Result<RecorderReport, CaptureError> {
        let (reply, report) = tokio::sync::oneshot::channel();
        self.send(Command::Close(reply))?;
        let report = report.await.map_err(|_| CaptureError::Writer("gone"))??;
        tracing::info!(
            path = %report.path.display(),
            messages = report.written.values().sum::<u64>(),
            malformed = report.malformed,
            "recording closed"
        );
        Ok(report)
    }

    fn send(&self, command: Command) -> Result<(), CaptureError> {
        self.control.try_send(command).map_err(|e| match e {
            mpsc::TrySendError::Full(_) => CaptureError::Writer("behind on its commands"),
            mpsc::TrySendError::Disconnected(_) => CaptureError::Writer("gone"),
        })?;
        // Queued behind the samples that came before: the writer acts on the command exactly
        // there. A full queue loses the wake; the writer then sees the command at its timeout.
        self.waker.wake();
        Ok(())
    }
}

impl Drop for Capture {
    fn drop(&mut self) {
        let _ = self.send(Command::Stop);
    }
}

/// The file a [`Capture`] writes into, and what has gone into it.
struct OpenFile {
    writer: RecordingWriter,
    report: RecorderReport,
    bounds: Bounds,
    last_flush: std::time::Instant,
    /// The first write error: the file takes nothing more and its close reports it.
    failed: Option<CaptureError>,
    /// The newest stamp written per key of a state topic.
    newest_state: HashMap<String, u64>,
}

impl OpenFile {
    fn take(
        &mut self,
        sample: RawSample,
        warned_keys: &mut HashSet<String>,
        counters: &blindswitch_bus::Counters,
    ) {
        if self.failed.is_none() {
            let (writer, report, newest) = (&mut self.writer, &mut self.report, &mut self.newest_state);
            if let Err(e) = record(writer, sample, report, newest, warned_keys, counters) {
                self.failed = Some(e);
            }
        }
    }

    /// Flushes the open chunk every `flush_every`, and starts the next part once the file is
    /// past its size.
    fn flush_if_due(&mut self, flush_every: Duration) {
        if self.failed.is_some() || self.last_flush.elapsed() < flush_every {
            return;
        }
        if let Err(e) = self.flush_and_split() {
            self.failed = Some(e);
        }
        self.last_flush = blindswitch_bus::clock::wall_instant();
    }

    fn flush_and_split(&mut self) -> Result<(), CaptureError> {
        self.writer.flush()?;
        let size = std::fs::metadata(self.writer.path()).map(|m| m.len()).unwrap_or(0);
        if self.bounds.split_bytes > 0 && size >= self.bounds.split_bytes {
            let next = part_path(&self.report.path, self.report.parts.len());
            let full =
                std::mem::replace(&mut self.writer, RecordingWriter::create(&next, &self.bounds.options)?);
            full.finish()?;
            tracing::info!(part = %next.display(), "recording split");
            self.report.parts.push(next);
            keep_within(self.bounds.keep_bytes, &mut self.report);
        }
        Ok(())
    }

    fn finish(self) -> Result<RecorderReport, CaptureError> {
        if let Some(e) = self.failed {
            return Err(e);
        }
        self.writer.finish()?;
        Ok(self.report)
    }
}

/// The path of part `n` (1, 2, ...) of a recording whose first part is `first`.
fn part_path(first: &Path, n: usize) -> PathBuf {
    let stem = first.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    first.with_file_name(format!("{stem}-{n:03}.mcap"))
}

fn write_loop(
    queue: &RawQueue,
    commands: &mpsc::Receiver<Command>,
    flush_every: Duration,
    counters: &blindswitch_bus::Counters,
) {
    let mut file: Option<OpenFile> = None;
    let mut warned_keys = HashSet::new();
    let tick = flush_every / 4;
    let mut last_look = blindswitch_bus::clock::wall_instant();
    loop {
        let sample = queue.recv_timeout(tick);
        let woken = sample.is_none();
        // Excluded topics were never subscribed to ([`selectors`]).
        if let Some(sample) = sample {
            if let Some(f) = &mut file {
                f.take(sample, &mut warned_keys, counters);
            }
        }
        // Commands are taken at a wake (or the timeout), so that one falls exactly between the
        // samples that came before its wake and those after; and every tick all the same, in
        // case a full queue lost the wake.
        if woken || last_look.elapsed() >= tick {
            last_look = blindswitch_bus::clock::wall_instant();
            while let Ok(command) = commands.try_recv() {
                match command {
                    Command::Open(next) => {
                        if let Some(Err(e)) = file.replace(*next).map(OpenFile::finish) {
                            tracing::warn!(error = %format!("{e:#}"), "the recording before this one failed");
                        }
                    }
                    Command::Close(reply) => {
                        let report = file.take().map_or_else(|| Err(CaptureError::NotOpen), OpenFile::finish);
                        let _ = reply.send(report);
                    }
                    Command::Stop => {
                        if let Some(Err(e)) = file.take().map(OpenFile::finish) {
                            tracing::warn!(error = %format!("{e:#}"), "the last recording failed");
                        }
                        return;
                    }
                }
            }
        }
        if let Some(f) = &mut file {
            f.flush_if_due(flush_every);
        }
    }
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

fn record(
    writer: &mut RecordingWriter,
    sample: RawSample,
    report: &mut RecorderReport,
    newest_state: &mut HashMap<String, u64>,
    warned_keys: &mut HashSet<String>,
    counters: &blindswitch_bus::Counters,
) -> Result<(), CaptureError> {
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
            if matches!(message, AnyMessage::HandState(_) | AnyMessage::WorldState(_)) {
                let stamp = message.stamp_ns();
                if newest_state.insert(sample.key.clone(), stamp) == Some(stamp) {
                    report.repeated += 1;
                    return Ok(());
                }
            }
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
