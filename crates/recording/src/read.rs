use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::RecordingError;

/// One message read back from a recording.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordedMessage {
    /// Channel topic (the key expression).
    pub topic: String,
    /// Schema name, e.g. `blindswitch_msgs/msg/HandState`.
    pub schema_name: String,
    /// Schema encoding (`ros2msg`).
    pub schema_encoding: String,
    /// The schema text.
    pub schema_data: Vec<u8>,
    /// Message encoding (`cdr`).
    pub message_encoding: String,
    /// Per-channel sequence number.
    pub sequence: u32,
    /// Time the message refers to, in nanoseconds.
    pub log_time_ns: u64,
    /// Time the recorder received it, in nanoseconds.
    pub publish_time_ns: u64,
    /// The wire bytes.
    pub data: Vec<u8>,
}

/// Messages of one topic in a recording.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicSummary {
    /// Schema name.
    pub schema_name: String,
    /// Number of messages.
    pub messages: u64,
    /// First log time, in nanoseconds.
    pub first_ns: u64,
    /// Last log time, in nanoseconds.
    pub last_ns: u64,
}

/// Everything readable in a recording.
#[derive(Debug, Clone)]
pub struct Recording {
    /// The file.
    pub path: PathBuf,
    /// Messages in file order.
    pub messages: Vec<RecordedMessage>,
    /// True if the file was closed properly (it has its summary and footer).
    pub complete: bool,
    /// Why reading stopped early, for a file cut off mid-write (a killed recorder).
    pub cut_off: Option<String>,
    /// The `blindswitch` metadata record, if any.
    pub metadata: BTreeMap<String, String>,
}

impl Recording {
    /// Message counts and time spans per topic.
    pub fn topics(&self) -> BTreeMap<String, TopicSummary> {
        let mut topics: BTreeMap<String, TopicSummary> = BTreeMap::new();
        for m in &self.messages {
            let t = topics.entry(m.topic.clone()).or_insert_with(|| TopicSummary {
                schema_name: m.schema_name.clone(),
                messages: 0,
                first_ns: m.log_time_ns,
                last_ns: m.log_time_ns,
            });
            t.messages += 1;
            t.first_ns = t.first_ns.min(m.log_time_ns);
            t.last_ns = t.last_ns.max(m.log_time_ns);
        }
        topics
    }
}

/// The MCAP reader reserves a record's stated length before it reads the record: a damaged
/// length field (found by `fuzz`: 119 TB stated inside a chunk of a 1 kB file) would abort
/// the process. No record the recorder writes comes near this (a tactile frame is 2.3 kB, a
/// chunk 4 MiB).
const MAX_RECORD_BYTES: usize = 64 << 20;

/// Reads a recording, recovering every message before the point where a killed writer
/// stopped. A file that is not MCAP at all is an error.
pub fn read(path: &Path) -> Result<Recording, RecordingError> {
    let bytes = std::fs::read(path).map_err(|cause| RecordingError::Io { path: path.to_owned(), cause })?;
    read_bytes(path, &bytes)
}

/// [`read`] of a recording's bytes; `path` names it in errors.
pub fn read_bytes(path: &Path, bytes: &[u8]) -> Result<Recording, RecordingError> {
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(RecordingError::NotMcap { path: path.to_owned() });
    }
    let complete = bytes.len() >= 2 * mcap::MAGIC.len() && bytes.ends_with(mcap::MAGIC);
    let options = mcap::sans_io::LinearReaderOptions::default()
        .with_skip_end_magic(true)
        .with_record_length_limit(MAX_RECORD_BYTES);
    let mut reader = mcap::sans_io::MessageReader::new_with_options(options);
    let mut messages = Vec::new();
    let mut cut_off = None;
    let mut fed = 0;
    while let Some(event) = reader.next_event() {
        match event {
            Ok(mcap::sans_io::MessageReadEvent::ReadRequest(need)) => {
                let n = need.min(bytes.len() - fed);
                reader.insert(n).copy_from_slice(&bytes[fed..fed + n]);
                reader.notify_read(n);
                fed += n;
            }
            Ok(mcap::sans_io::MessageReadEvent::Message(m)) => messages.push(RecordedMessage {
                topic: m.channel.topic.clone(),
                schema_name: m.channel.schema.as_ref().map(|s| s.name.clone()).unwrap_or_default(),
                schema_encoding: m.channel.schema.as_ref().map(|s| s.encoding.clone()).unwrap_or_default(),
                schema_data: m.channel.schema.as_ref().map(|s| s.data.to_vec()).unwrap_or_default(),
                message_encoding: m.channel.message_encoding.clone(),
                sequence: m.sequence,
                log_time_ns: m.log_time,
                publish_time_ns: m.publish_time,
                data: m.data.into_owned(),
            }),
            Err(e) => {
                cut_off = Some(e.to_string());
                break;
            }
        }
    }
    Ok(Recording {
        path: path.to_owned(),
        messages,
        complete: complete && cut_off.is_none(),
        cut_off,
        metadata: read_metadata(bytes),
    })
}

fn read_metadata(bytes: &[u8]) -> BTreeMap<String, String> {
    let options = enumset::EnumSet::only(mcap::read::Options::IgnoreEndMagic);
    let Ok(reader) = mcap::read::LinearReader::new_with_options(bytes, options) else {
        return BTreeMap::new();
    };
    for record in reader {
        match record {
            Ok(mcap::records::Record::Metadata(m)) if m.name == "blindswitch" => return m.metadata,
            Ok(_) => {}
            Err(_) => break,
        }
    }
    BTreeMap::new()
}

#[cfg(test)]
mod tests {
    use blindswitch_schemas::{encode, HandState, MessageType};

    use super::*;
    use crate::{Compression, RecordingWriter, WriterOptions};

    fn state(seq: u32) -> Vec<u8> {
        encode(&HandState { stamp_ns: u64::from(seq) * 10_000_000, seq, ..Default::default() }).unwrap()
    }

    #[test]
    fn a_finished_file_reads_back_every_message_with_its_schema() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.mcap");
        let options = WriterOptions {
            metadata: [("rig".to_string(), "sim0".to_string())].into(),
            ..Default::default()
        };
        let mut w = RecordingWriter::create(&path, &options).unwrap();
        for seq in 0..50 {
            w.write("bs/sim0/hand/state", MessageType::of::<HandState>(), u64::from(seq), 7, &state(seq))
                .unwrap();
        }
        assert_eq!(w.finish().unwrap().messages, 50);
        let rec = read(&path).unwrap();
        assert!(rec.complete);
        assert_eq!(rec.messages.len(), 50);
        assert_eq!(rec.messages[3].data, state(3));
        assert_eq!(rec.messages[3].schema_encoding, "ros2msg");
        assert_eq!(rec.messages[3].message_encoding, "cdr");
        assert_eq!(rec.messages[3].schema_data, MessageType::of::<HandState>().definition.as_bytes());
        assert_eq!(rec.metadata.get("rig").map(String::as_str), Some("sim0"));
        assert_eq!(rec.topics()["bs/sim0/hand/state"].messages, 50);
        // Named again, the file is refused and stays as it was.
        let before = std::fs::read(&path).unwrap();
        let e = RecordingWriter::create(&path, &options).unwrap_err();
        assert!(matches!(e, crate::RecordingError::Exists { .. }), "{e}");
        assert_eq!(std::fs::read(&path).unwrap(), before, "an existing recording was touched");
    }

    #[test]
    fn a_file_cut_after_a_flush_gives_back_everything_flushed() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cut.mcap");
        for compression in [Compression::None, Compression::Zstd, Compression::Lz4] {
            let options = WriterOptions { compression, ..Default::default() };
            let _ = std::fs::remove_file(&path);
            let mut w = RecordingWriter::create(&path, &options).unwrap();
            for seq in 0..20 {
                w.write("k", MessageType::of::<HandState>(), 0, 0, &state(seq)).unwrap();
            }
            w.flush().unwrap();
            let flushed_len = std::fs::metadata(&path).unwrap().len();
            for seq in 20..30 {
                w.write("k", MessageType::of::<HandState>(), 0, 0, &state(seq)).unwrap();
            }
            // Simulate SIGKILL: the process dies without finishing; keep only flushed bytes,
            // plus some garbage of a half-written chunk.
            std::mem::forget(w);
            let mut bytes = std::fs::read(&path).unwrap();
            bytes.truncate(flushed_len as usize);
            bytes.extend_from_slice(&[0x06, 0xff, 0x00]);
            std::fs::write(&path, &bytes).unwrap();
            let rec = read(&path).unwrap();
            assert!(!rec.complete);
            assert!(rec.cut_off.is_some());
            assert_eq!(rec.messages.len(), 20, "{compression:?}");
            assert_eq!(rec.messages[19].data, state(19));
        }
    }

    #[test]
    fn a_foreign_file_is_named_in_the_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notes.mcap");
        std::fs::write(&path, b"hello").unwrap();
        let e = read(&path).unwrap_err().to_string();
        assert!(e.contains("notes.mcap") && e.contains("not an MCAP"), "{e}");
        let e = read(&dir.path().join("missing.mcap")).unwrap_err().to_string();
        assert!(e.contains("missing.mcap"), "{e}");
    }
}
