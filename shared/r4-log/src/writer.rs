//! Writing r4 logs: MCAP files with one channel per topic, numbered files when rotating,
//! periodic flushes at chunk boundaries, and metadata records saying what was logged (at the
//! start of each file) and what was written and lost (when it is closed).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use mcap::records::{MessageHeader, Metadata};
use r4_bus::{
    Command, DriverStatus, LoggerStatus, ParamEvent, Reference, SafetyEvent, State, Truth,
};

use crate::format::{self, Sample};

/// The topics of a log, in the order messages of one tick are written.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum TopicId {
    State = 0,
    Reference = 1,
    Command = 2,
    Truth = 3,
    DriverStatus = 4,
    LoggerStatus = 5,
    /// Live gain changes, `/r4/events`.
    Event = 6,
    /// Safety stops and resets, `/r4/events` too, on a channel of their own schema.
    SafetyEvent = 7,
}

pub const N_TOPICS: usize = 8;

impl TopicId {
    pub const ALL: [TopicId; N_TOPICS] = [
        TopicId::State,
        TopicId::Reference,
        TopicId::Command,
        TopicId::Truth,
        TopicId::DriverStatus,
        TopicId::LoggerStatus,
        TopicId::Event,
        TopicId::SafetyEvent,
    ];

    /// The key used in metadata and JSON (the service suffix).
    pub fn key(self) -> &'static str {
        use r4_bus::services::Topic;
        match self {
            TopicId::State => State::SUFFIX,
            TopicId::Reference => Reference::SUFFIX,
            TopicId::Command => Command::SUFFIX,
            TopicId::Truth => Truth::SUFFIX,
            TopicId::DriverStatus => DriverStatus::SUFFIX,
            TopicId::LoggerStatus => LoggerStatus::SUFFIX,
            TopicId::Event => ParamEvent::SUFFIX,
            TopicId::SafetyEvent => "safety_events",
        }
    }

    fn channel(self, namespace: &str) -> (String, format::MsgDef) {
        match self {
            TopicId::State => (format::topic::<State>(namespace), State::def()),
            TopicId::Reference => (format::topic::<Reference>(namespace), Reference::def()),
            TopicId::Command => (format::topic::<Command>(namespace), Command::def()),
            TopicId::Truth => (format::topic::<Truth>(namespace), Truth::def()),
            TopicId::DriverStatus => (
                format::topic::<DriverStatus>(namespace),
                DriverStatus::def(),
            ),
            TopicId::LoggerStatus => (
                format::topic::<LoggerStatus>(namespace),
                LoggerStatus::def(),
            ),
            TopicId::Event => (format::topic::<ParamEvent>(namespace), ParamEvent::def()),
            TopicId::SafetyEvent => (format::topic::<ParamEvent>(namespace), SafetyEvent::def()),
        }
    }
}

/// A channel beside the log's own topics, added to every file of the log (`r4 replay`'s
/// replayed commands). It carries one of the samples' layouts under a schema name of its own:
/// r4's reader chooses the sample type by schema name, and `r4 report` takes every Command it
/// decodes for one the driver received, so a replayed one must not read as a Command. Foxglove
/// and the Python readers decode it from the schema text, by field name, all the same.
#[derive(Clone, Debug)]
pub struct ExtraTopic {
    /// The MCAP topic (`/r4/replay/command`).
    pub topic: String,
    /// The schema name (`r4_msgs/msg/ReplayedCommand`).
    pub schema: String,
    pub def: format::MsgDef,
}

/// `--compression`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Compression {
    Zstd,
    Lz4,
    None,
}

impl Compression {
    fn mcap(self) -> Option<mcap::Compression> {
        match self {
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::Lz4 => Some(mcap::Compression::Lz4),
            Compression::None => None,
        }
    }

    /// The level r4 compresses at unless told otherwise, chosen by measurement (BENCHMARKS.md,
    /// "Logger": `r4-logger --bench-from`): 0 is the library's own default.
    pub fn default_level(self) -> u32 {
        match self {
            Compression::Zstd => ZSTD_LEVEL,
            Compression::Lz4 | Compression::None => 0,
        }
    }

    pub fn label(self) -> &'static str {
        match self {
            Compression::Zstd => "zstd",
            Compression::Lz4 => "lz4",
            Compression::None => "none",
        }
    }
}

/// zstd's level. Level 1 (zstd's "fast" strategy) costs a third less CPU per message than the
/// library's default 3 ("double fast", over half of the logger's time in a lockstep run's
/// profile) for files 3 % larger.
const ZSTD_LEVEL: u32 = 1;

/// How files are written and when they are cut.
#[derive(Clone, Debug)]
pub struct WriterOptions {
    pub compression: Compression,
    /// The compressor's level (`None`: [`Compression::default_level`]).
    pub compression_level: Option<u32>,
    /// Target uncompressed chunk size, bytes (`None`: the mcap crate's 1 MiB).
    pub chunk_size: Option<u64>,
    /// Start the next numbered file once the current one reaches this size.
    pub rotate_bytes: Option<u64>,
    /// ... or once it has been open this long.
    pub rotate_after: Option<Duration>,
    /// Finish the current chunk and flush to disk this often, so a crash loses little.
    pub flush_every: Option<Duration>,
    /// Δt in integer nanoseconds: a message's log time is its tick × this.
    pub dt_ns: u64,
    pub namespace: String,
    /// Written into each file's `r4_log` metadata record.
    pub meta: BTreeMap<String, String>,
}

/// A log file that could not be written: which file, at which step, and why.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error("Cannot create the log folder {dir}: {source}.")]
    CreateDir {
        dir: PathBuf,
        source: std::io::Error,
    },
    #[error(
        "The log file {path} is being written by another logger{}: two writers would damage \
         it; give this one another file.",
        pid.map(|p| format!(" (pid {p})")).unwrap_or_default()
    )]
    Locked { path: PathBuf, pid: Option<u32> },
    #[error("Cannot create the log file {path}: {source}.")]
    CreateFile {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("Writing the log file {path} failed: {source}.")]
    Write {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("the log is already closed")]
    Closed,
    #[error("Flushing the log file {path} failed: {source}.")]
    Flush {
        path: PathBuf,
        source: mcap::McapError,
    },
    /// The summary did not fit (a full disk): the file was cut back and closed as
    /// [`LogWriter::salvage`] does.
    #[error(
        "Finishing the log file {path} failed: {source}. It was cut back to its last complete \
         chunk ({sealed} bytes) and closed without a summary."
    )]
    FinishCutBack {
        path: PathBuf,
        source: mcap::McapError,
        sealed: u64,
    },
    #[error("Finishing the log file {path} failed: {source}. Closing it failed too: {seal}.")]
    FinishUnclosed {
        path: PathBuf,
        source: mcap::McapError,
        seal: std::io::Error,
    },
    #[error("Finishing the log file {path} failed: {source}.")]
    FinishFlush {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("Syncing the log file {path} to disk failed: {source}.")]
    Sync {
        path: PathBuf,
        source: std::io::Error,
    },
}

/// File names: the given path, or `stem-000.ext`, `stem-001.ext`, ... when rotating.
#[derive(Clone, Debug)]
pub struct FileNamer {
    base: PathBuf,
    numbered: bool,
}

impl FileNamer {
    pub fn new(base: PathBuf, numbered: bool) -> FileNamer {
        FileNamer { base, numbered }
    }

    pub fn path(&self, index: u64) -> PathBuf {
        if !self.numbered {
            return self.base.clone();
        }
        let stem = self
            .base
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("r4");
        let ext = self
            .base
            .extension()
            .and_then(|s| s.to_str())
            .unwrap_or("mcap");
        self.base.with_file_name(format!("{stem}-{index:03}.{ext}"))
    }
}

/// A file that knows its size (the mcap writer seeks back to patch chunk lengths).
struct Counting {
    inner: BufWriter<File>,
    pos: u64,
    /// Shared with [`Open`]: the mcap writer owns the sink and does not lend it out.
    end: Arc<AtomicU64>,
}

impl Counting {
    fn grew(&mut self) {
        if self.pos > self.end.load(Ordering::Relaxed) {
            self.end.store(self.pos, Ordering::Relaxed);
        }
    }
}

impl Write for Counting {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.pos += n as u64;
        self.grew();
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

impl Seek for Counting {
    fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
        self.pos = self.inner.seek(to)?;
        self.grew();
        Ok(self.pos)
    }
}

struct Open {
    w: mcap::Writer<Counting>,
    path: PathBuf,
    channels: [u16; N_TOPICS],
    /// The channels of [`LogWriter::extra`], in its order.
    extra_channels: Vec<u16>,
    opened: Instant,
    messages: u64,
    end: Arc<AtomicU64>,
    /// The file's length at its last flush: everything before it is complete records (whole
    /// chunks and their indexes), the place to cut a file whose writing failed.
    sealed: u64,
    /// Message bytes written since the last flush.
    unflushed: usize,
}

/// Writes messages into the current file, rotating and flushing as configured.
pub struct LogWriter {
    o: WriterOptions,
    namer: FileNamer,
    open: Option<Open>,
    index: u64,
    last_flush: Instant,
    bytes_closed: u64,
    sequence: u32,
    /// Messages written per topic, all files.
    pub written: [u64; N_TOPICS],
    /// Every file started so far, in order.
    pub files: Vec<PathBuf>,
    /// The latest counters of what was lost, written into each file's closing metadata.
    pub closing_meta: BTreeMap<String, String>,
    extra: Vec<ExtraTopic>,
    /// The first file, kept open (and so locked) across rotation: a second writer on the same
    /// name is refused at its start ([`crate::lock`]).
    first_file: Option<File>,
}

impl LogWriter {
    /// Creates the first file.
    pub fn create(o: WriterOptions, namer: FileNamer) -> Result<LogWriter, WriteError> {
        LogWriter::create_with(o, namer, Vec::new())
    }

    /// Creates the first file, with channels `extra` beside the log's topics (written with
    /// [`LogWriter::write_extra_at`]).
    pub fn create_with(
        o: WriterOptions,
        namer: FileNamer,
        extra: Vec<ExtraTopic>,
    ) -> Result<LogWriter, WriteError> {
        let mut w = LogWriter {
            o,
            namer,
            open: None,
            index: 0,
            last_flush: Instant::now(),
            bytes_closed: 0,
            sequence: 0,
            written: [0; N_TOPICS],
            files: Vec::new(),
            closing_meta: BTreeMap::new(),
            extra,
            first_file: None,
        };
        w.open_file()?;
        Ok(w)
    }

    fn open_file(&mut self) -> Result<(), WriteError> {
        let path = self.namer.path(self.index);
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| WriteError::CreateDir {
                dir: dir.to_path_buf(),
                source,
            })?;
        }
        let file = crate::lock::open_locked(&path).map_err(|e| match e {
            crate::lock::LockError::Held(pid) => WriteError::Locked {
                path: path.clone(),
                pid,
            },
            crate::lock::LockError::Open(source) => WriteError::CreateFile {
                path: path.clone(),
                source,
            },
        })?;
        if self.first_file.is_none() {
            // the same open file (and lock) as the writer's: held until the writer is dropped
            self.first_file = file.try_clone().ok();
        }
        let end = Arc::new(AtomicU64::new(0));
        let sink = Counting {
            inner: BufWriter::with_capacity(1 << 20, file),
            pos: 0,
            end: end.clone(),
        };
        let err = |source| WriteError::Write {
            path: path.clone(),
            source,
        };
        let mut w = mcap::WriteOptions::new()
            .compression(self.o.compression.mcap())
            .compression_level(
                self.o
                    .compression_level
                    .unwrap_or(self.o.compression.default_level()),
            )
            .chunk_size(Some(
                self.o
                    .chunk_size
                    .unwrap_or(mcap::WriteOptions::DEFAULT_CHUNK_SIZE),
            ))
            .profile(format::PROFILE)
            .library(concat!("r4-logger ", env!("CARGO_PKG_VERSION")))
            // Inline on this (writer) thread: see the comment on `mcap` in Cargo.toml.
            .compression_threads(0)
            .create(sink)
            .map_err(err)?;
        let mut channels = [0u16; N_TOPICS];
        for t in TopicId::ALL {
            let (topic, def) = t.channel(&self.o.namespace);
            channels[t as usize] =
                add_channel(&mut w, &topic, &format::schema_name(&def), &def).map_err(err)?;
        }
        let extra_channels = self
            .extra
            .iter()
            .map(|x| add_channel(&mut w, &x.topic, &x.schema, &x.def))
            .collect::<Result<Vec<_>, _>>()
            .map_err(err)?;
        let mut meta = self.o.meta.clone();
        meta.insert("namespace".into(), self.o.namespace.clone());
        meta.insert("dt_ns".into(), self.o.dt_ns.to_string());
        meta.insert("part".into(), self.index.to_string());
        meta.insert("compression".into(), self.o.compression.label().into());
        w.write_metadata(&Metadata {
            name: format::META_LOG.into(),
            metadata: meta,
        })
        .map_err(err)?;
        // The header, schemas, channels and metadata on disk: the first place a failed file
        // can be cut back to.
        w.flush().map_err(err)?;
        let sealed = end.load(Ordering::Relaxed);
        self.files.push(path.clone());
        self.open = Some(Open {
            w,
            path,
            channels,
            extra_channels,
            opened: Instant::now(),
            messages: 0,
            end,
            sealed,
            unflushed: 0,
        });
        Ok(())
    }

    /// The current file.
    pub fn path(&self) -> Option<&Path> {
        self.open.as_ref().map(|o| o.path.as_path())
    }

    /// Index of the current file (0 until the first rotation).
    pub fn index(&self) -> u64 {
        self.index
    }

    /// Bytes written so far, all files.
    pub fn bytes(&self) -> u64 {
        self.bytes_closed + self.open.as_ref().map_or(0, |o| o.w_end())
    }

    /// Writes one encoded message (see [`format::encode`]) of `tick`, at log time tick × Δt.
    /// A State message may first start the next file, so a file begins at a tick's first
    /// message.
    pub fn write(&mut self, topic: TopicId, tick: u64, data: &[u8]) -> Result<(), WriteError> {
        self.write_at(topic, tick.saturating_mul(self.o.dt_ns), data)
    }

    /// [`write`](Self::write) at log time `time_ns` (a later driver run's tick, shifted: see
    /// [`crate::runs`]).
    pub fn write_at(
        &mut self,
        topic: TopicId,
        time_ns: u64,
        data: &[u8],
    ) -> Result<(), WriteError> {
        if topic == TopicId::State && self.rotation_due() {
            self.rotate()?;
        }
        let Some(open) = self.open.as_ref() else {
            return Err(WriteError::Closed);
        };
        self.write_on(open.channels[topic as usize], time_ns, data)?;
        self.written[topic as usize] += 1;
        Ok(())
    }

    /// Writes one encoded message at log time `time_ns` on the `index`th of the extra topics
    /// the writer was created with.
    pub fn write_extra_at(
        &mut self,
        index: usize,
        time_ns: u64,
        data: &[u8],
    ) -> Result<(), WriteError> {
        let channel = self
            .open
            .as_ref()
            .and_then(|o| o.extra_channels.get(index).copied())
            .ok_or(WriteError::Closed)?;
        self.write_on(channel, time_ns, data)
    }

    fn write_on(&mut self, channel_id: u16, t: u64, data: &[u8]) -> Result<(), WriteError> {
        let Some(open) = self.open.as_mut() else {
            return Err(WriteError::Closed);
        };
        let header = MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: t,
            publish_time: t,
        };
        self.sequence = self.sequence.wrapping_add(1);
        open.w
            .write_to_known_channel(&header, data)
            .map_err(|source| WriteError::Write {
                path: open.path.clone(),
                source,
            })?;
        open.messages += 1;
        // Nearly a chunk's worth (the mcap writer counts record headers too, so it would end
        // the chunk a little later): end it here, so that every chunk's end is a place a
        // failed file can be cut back to.
        open.unflushed += data.len();
        let chunk = self
            .o
            .chunk_size
            .unwrap_or(mcap::WriteOptions::DEFAULT_CHUNK_SIZE);
        if open.unflushed as u64 >= chunk - chunk / 8 {
            open.w.flush().map_err(|source| WriteError::Write {
                path: open.path.clone(),
                source,
            })?;
            open.sealed = open.w_end();
            open.unflushed = 0;
        }
        Ok(())
    }

    fn rotation_due(&self) -> bool {
        let Some(open) = &self.open else { return false };
        if open.messages == 0 {
            return false;
        }
        self.o.rotate_bytes.is_some_and(|b| open.w_end() >= b)
            || self
                .o
                .rotate_after
                .is_some_and(|d| open.opened.elapsed() >= d)
    }

    /// Closes the current file and starts the next numbered one.
    pub fn rotate(&mut self) -> Result<(), WriteError> {
        self.close_current(false)?;
        self.index += 1;
        self.open_file()
    }

    /// Flushes (ends the chunk, writes it to disk) when the flush period has passed.
    pub fn maybe_flush(&mut self) -> Result<(), WriteError> {
        let Some(every) = self.o.flush_every else {
            return Ok(());
        };
        if self.last_flush.elapsed() < every {
            return Ok(());
        }
        self.last_flush = Instant::now();
        if let Some(open) = self.open.as_mut() {
            open.w.flush().map_err(|source| WriteError::Flush {
                path: open.path.clone(),
                source,
            })?;
            open.sealed = open.w_end();
            open.unflushed = 0;
        }
        Ok(())
    }

    /// After a failed write (a full disk, say): the current file is cut back to its last
    /// flush and closed with a data-end record and a footer without summary, so that every
    /// MCAP reader, seeking ones included, reads what it holds. The mcap writer is not
    /// finished (its drop would try to write the summary onto the full disk, and leave a chunk
    /// whose length is still the placeholder u64::MAX). Returns what was done, as a sentence.
    pub fn salvage(mut self) -> String {
        let Some(open) = self.open.take() else {
            return String::new();
        };
        let (path, sealed) = (open.path.clone(), open.sealed);
        // Its buffer holds the records after `sealed`, which are cut anyway; its file handle
        // is closed with the process.
        std::mem::forget(open);
        match seal(&path, sealed) {
            Ok(()) => format!(
                "; the log {} was cut back to its last complete chunk ({sealed} bytes) and \
                 closed: it reads in any MCAP reader",
                path.display()
            ),
            Err(e) => format!(
                "; the log {} could not be closed either ({e}): it ends in a partial record",
                path.display()
            ),
        }
    }

    fn close_current(&mut self, last: bool) -> Result<(), WriteError> {
        let Some(mut open) = self.open.take() else {
            return Ok(());
        };
        let mut meta = self.closing_meta.clone();
        meta.insert("part".into(), self.index.to_string());
        meta.insert("last_part".into(), last.to_string());
        meta.insert("messages_in_file".into(), open.messages.to_string());
        for t in TopicId::ALL {
            meta.insert(
                format!("written_{}", t.key()),
                self.written[t as usize].to_string(),
            );
        }
        let finished = open
            .w
            .write_metadata(&Metadata {
                name: format::META_LOGGER.into(),
                metadata: meta,
            })
            .and_then(|()| open.w.finish());
        if let Err(source) = finished {
            // The summary did not fit (a full disk): cut back and close as `salvage` does.
            let (path, sealed) = (open.path.clone(), open.sealed);
            std::mem::forget(open);
            return Err(match seal(&path, sealed) {
                Ok(()) => WriteError::FinishCutBack {
                    path,
                    source,
                    sealed,
                },
                Err(seal) => WriteError::FinishUnclosed { path, source, seal },
            });
        }
        let end = open.w_end();
        let mut sink = open.w.into_inner();
        sink.flush().map_err(|source| WriteError::FinishFlush {
            path: open.path.clone(),
            source,
        })?;
        sink.inner
            .get_ref()
            .sync_data()
            .map_err(|source| WriteError::Sync {
                path: open.path.clone(),
                source,
            })?;
        self.bytes_closed += end;
        Ok(())
    }

    /// Finishes the last file (summary, indexes, closing metadata).
    pub fn finish(mut self) -> Result<Vec<PathBuf>, WriteError> {
        self.close_current(true)?;
        Ok(self.files)
    }
}

/// Adds a channel `topic` whose messages are `def`'s CDR, under the schema name `schema`.
fn add_channel(
    w: &mut mcap::Writer<Counting>,
    topic: &str,
    schema: &str,
    def: &format::MsgDef,
) -> Result<u16, mcap::McapError> {
    let text = format::schema_text(def);
    let schema = w.add_schema(schema, format::SCHEMA_ENCODING, text.as_bytes())?;
    w.add_channel(schema, topic, format::MESSAGE_ENCODING, &BTreeMap::new())
}

impl Open {
    /// Bytes of the file so far.
    fn w_end(&self) -> u64 {
        self.end.load(Ordering::Relaxed)
    }
}

/// Cuts `path` to `len` (a record boundary of the data section) and ends it with DataEnd
/// (opcode 0x0F, no CRC), Footer (opcode 0x02, no summary) and the magic: 50 bytes, which fit
/// in the room the cut freed.
fn seal(path: &Path, len: u64) -> std::io::Result<()> {
    let mut f = std::fs::OpenOptions::new().write(true).open(path)?;
    f.set_len(len)?;
    f.seek(SeekFrom::End(0))?;
    let mut tail = Vec::with_capacity(50);
    tail.push(0x0F);
    tail.extend_from_slice(&4u64.to_le_bytes());
    tail.extend_from_slice(&0u32.to_le_bytes());
    tail.push(0x02);
    tail.extend_from_slice(&20u64.to_le_bytes());
    tail.extend_from_slice(&0u64.to_le_bytes()); // summary start: none
    tail.extend_from_slice(&0u64.to_le_bytes()); // summary offset start: none
    tail.extend_from_slice(&0u32.to_le_bytes()); // summary CRC: none
    tail.extend_from_slice(mcap::MAGIC);
    f.write_all(&tail)?;
    f.sync_data()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An extra topic is a channel of every file with its own schema name; r4's reader skips
    /// its messages (foreign), so `r4 report` never takes them for the log's own.
    #[test]
    fn an_extra_topic_is_written_beside_the_logs_and_read_as_foreign() {
        let path = std::env::temp_dir().join(format!("r4-log-extra-{}.mcap", std::process::id()));
        let o = WriterOptions {
            compression: Compression::None,
            compression_level: None,
            chunk_size: None,
            rotate_bytes: None,
            rotate_after: None,
            flush_every: None,
            dt_ns: 100_000,
            namespace: "t".into(),
            meta: BTreeMap::new(),
        };
        let extra = ExtraTopic {
            topic: "/t/replay/command".into(),
            schema: format!("{}/msg/ReplayedCommand", format::PACKAGE),
            def: format::command(),
        };
        let mut w = LogWriter::create_with(o, FileNamer::new(path.clone(), false), vec![extra])
            .expect("create");
        let mut buf = Vec::new();
        format::encode(&State::default(), &mut buf);
        w.write(TopicId::State, 0, &buf).expect("state");
        buf.clear();
        format::encode(&Command::default(), &mut buf);
        w.write_extra_at(0, 0, &buf).expect("extra");
        assert!(
            w.write_extra_at(1, 0, &buf).is_err(),
            "no second extra topic"
        );
        w.finish().expect("finish");
        let mut seen = 0;
        let info = crate::read::read_log(&path, |_, _, _| seen += 1).expect("read");
        let _ = std::fs::remove_file(&path);
        assert_eq!(seen, 1);
        assert_eq!(info.foreign_messages, 1);
    }
}
