use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use blindswitch_schemas::MessageType;

use crate::{RecordingError, MESSAGE_ENCODING, PROFILE, SCHEMA_ENCODING};

/// Chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Compression {
    /// No compression: fastest, largest.
    None,
    /// Zstandard: about 3-5x smaller for tactile streams; Foxglove reads it.
    #[default]
    Zstd,
    /// LZ4: faster than zstd, less compact.
    Lz4,
}

impl std::str::FromStr for Compression {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "none" => Ok(Compression::None),
            "zstd" => Ok(Compression::Zstd),
            "lz4" => Ok(Compression::Lz4),
            other => Err(format!("`{other}` is not a compression (none, zstd, lz4)")),
        }
    }
}

/// How a recording is written.
#[derive(Debug, Clone)]
pub struct WriterOptions {
    /// A chunk is closed and written once it holds this many bytes.
    pub chunk_bytes: u64,
    /// Chunk compression.
    pub compression: Compression,
    /// Written as an MCAP metadata record named `blindswitch`.
    pub metadata: BTreeMap<String, String>,
}

impl Default for WriterOptions {
    fn default() -> Self {
        Self { chunk_bytes: 4 << 20, compression: Compression::Zstd, metadata: BTreeMap::new() }
    }
}

/// Counts of what a writer has written.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct WriterStats {
    /// Messages written.
    pub messages: u64,
    /// Channels (topics) created.
    pub channels: u64,
}

/// Writes bus messages to an MCAP file, one channel per key expression.
///
/// What has been [`flush`](Self::flush)ed survives the process being killed: the reader
/// recovers every message of every closed chunk.
pub struct RecordingWriter {
    path: PathBuf,
    writer: Option<mcap::Writer<BufWriter<File>>>,
    schemas: HashMap<&'static str, u16>,
    channels: HashMap<String, u16>,
    sequences: HashMap<u16, u32>,
    stats: WriterStats,
}

impl std::fmt::Debug for RecordingWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RecordingWriter").field("path", &self.path).field("stats", &self.stats).finish()
    }
}

impl RecordingWriter {
    /// Creates the file and writes the header. A file already there is refused
    /// ([`RecordingError::Exists`]), never truncated.
    pub fn create(path: &Path, options: &WriterOptions) -> Result<Self, RecordingError> {
        let io = |cause| RecordingError::Io { path: path.to_owned(), cause };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let file = match File::options().write(true).create_new(true).open(path) {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                return Err(RecordingError::Exists { path: path.to_owned() })
            }
            Err(e) => return Err(io(e)),
        };
        // A file that could not even take its header (a full disk) holds nothing: remove it
        // rather than leave an empty file that is not an MCAP file.
        let started = Self::start(path, file, options);
        if started.is_err() {
            let _ = std::fs::remove_file(path);
        }
        started
    }

    fn start(path: &Path, file: File, options: &WriterOptions) -> Result<Self, RecordingError> {
        let mc = |cause| RecordingError::Mcap { path: path.to_owned(), cause };
        let compression = match options.compression {
            Compression::None => None,
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::Lz4 => Some(mcap::Compression::Lz4),
        };
        let mut writer = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(concat!("blindswitch-recording ", env!("CARGO_PKG_VERSION")))
            .compression(compression)
            .chunk_size(Some(options.chunk_bytes))
            .create(BufWriter::new(file))
            .map_err(mc)?;
        if !options.metadata.is_empty() {
            writer
                .write_metadata(&mcap::records::Metadata {
                    name: "blindswitch".into(),
                    metadata: options.metadata.clone(),
                })
                .map_err(mc)?;
        }
        Ok(Self {
            path: path.to_owned(),
            writer: Some(writer),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            sequences: HashMap::new(),
            stats: WriterStats::default(),
        })
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// What has been written so far.
    pub fn stats(&self) -> WriterStats {
        self.stats
    }

    fn writer(&mut self) -> &mut mcap::Writer<BufWriter<File>> {
        // `writer` is only `None` after `finish`, which consumes `self`.
        self.writer.as_mut().unwrap_or_else(|| unreachable!("writer used after finish"))
    }

    fn mcap_error(&self, cause: mcap::McapError) -> RecordingError {
        RecordingError::Mcap { path: self.path.clone(), cause }
    }

    fn channel(&mut self, topic: &str, ty: MessageType) -> Result<u16, RecordingError> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let schema = match self.schemas.get(ty.name) {
            Some(&id) => id,
            None => {
                let id = self
                    .writer()
                    .add_schema(ty.name, SCHEMA_ENCODING, ty.definition.as_bytes())
                    .map_err(|e| self.mcap_error(e))?;
                self.schemas.insert(ty.name, id);
                id
            }
        };
        let id = self
            .writer()
            .add_channel(schema, topic, MESSAGE_ENCODING, &BTreeMap::new())
            .map_err(|e| self.mcap_error(e))?;
        self.channels.insert(topic.to_owned(), id);
        self.stats.channels += 1;
        Ok(id)
    }

    /// Writes one message's wire bytes on `topic`.
    ///
    /// `log_time_ns` is the time the message refers to (its stamp), so Foxglove's timeline is
    /// sim time in simulation; `publish_time_ns` is when the recorder received it.
    pub fn write(
        &mut self,
        topic: &str,
        ty: MessageType,
        log_time_ns: u64,
        publish_time_ns: u64,
        payload: &[u8],
    ) -> Result<(), RecordingError> {
        let channel_id = self.channel(topic, ty)?;
        let sequence = self.sequences.entry(channel_id).or_insert(0);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: *sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        *sequence = sequence.wrapping_add(1);
        self.writer().write_to_known_channel(&header, payload).map_err(|e| self.mcap_error(e))?;
        self.stats.messages += 1;
        Ok(())
    }

    /// Closes the open chunk and flushes it to the file.
    pub fn flush(&mut self) -> Result<(), RecordingError> {
        self.writer().flush().map_err(|e| self.mcap_error(e))
    }

    /// Writes the summary and footer (indexes, statistics) and closes the file.
    pub fn finish(mut self) -> Result<WriterStats, RecordingError> {
        if let Some(mut writer) = self.writer.take() {
            writer.finish().map_err(|e| self.mcap_error(e))?;
        }
        Ok(self.stats)
    }
}

impl Drop for RecordingWriter {
    fn drop(&mut self) {
        // Unfinished (an early return): close the file properly rather than leave it unindexed.
        if let Some(mut writer) = self.writer.take() {
            if let Err(e) = writer.finish() {
                eprintln!("{}: could not finish the recording: {e}", self.path.display());
            }
        }
    }
}
