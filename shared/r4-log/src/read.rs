//! Reading r4 logs back: every message decoded, in file order, with the metadata records.
//!
//! The logger writes each tick's messages together and in tick order (State(k), Reference(k),
//! the Commands of k, Truth(k), then tick k+1), so file order is tick order; only a command
//! that reached the logger after its tick was already written comes later. Reading in file
//! order also works for a file cut off mid-write (no summary): what was written before the cut
//! is returned, and [`LogInfo::cut_off`] says where it stopped.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use mcap::read::{ChunkFlattener, Options};
use mcap::records::Record;

use crate::format::{self, DecodeError, Decoded};

/// A log that cannot be read: which file, and what is wrong with it.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    #[error("Cannot open the log {path}: {source}.")]
    Open {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("Cannot read the log {path}: {source}.")]
    Map {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path} is not an MCAP file (it does not start with the MCAP magic bytes).")]
    NotMcap { path: PathBuf },
    #[error("Cannot read the log {path}: {source}.")]
    Mcap {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("{path}: a message refers to channel {channel} that the file never defines.")]
    UnknownChannel { path: PathBuf, channel: u16 },
    #[error("{path}: a message on {topic} does not decode: {source}.")]
    Undecodable {
        path: PathBuf,
        topic: String,
        source: DecodeError,
    },
}

/// Opens and maps `path`, checking that it starts as an MCAP file does.
fn open_mapped(path: &Path) -> Result<memmap2::Mmap, ReadError> {
    let open_error = |source: std::io::Error| ReadError::Open {
        path: path.to_path_buf(),
        source,
    };
    // A log is a regular file: a FIFO would hang the open, a device has no length to map.
    let meta = std::fs::metadata(path).map_err(open_error)?;
    if !meta.is_file() {
        return Err(open_error(std::io::Error::other(
            "it is not a regular file (a log is read only from one)",
        )));
    }
    let file = std::fs::File::open(path).map_err(open_error)?;
    // SAFETY: the mapping is read-only; a log being written by a running logger may grow while
    // mapped, which only means its newest part is not seen (the length is fixed at mapping).
    // Truncating the file while reading would be the writer's misuse, not a memory-safety
    // concern the reader can avoid.
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|source| ReadError::Map {
        path: path.to_path_buf(),
        source,
    })?;
    if map.len() < 8 || &map[..8] != mcap::MAGIC {
        return Err(ReadError::NotMcap {
            path: path.to_path_buf(),
        });
    }
    Ok(map)
}

/// What a log file holds besides its messages.
#[derive(Clone, Debug, Default)]
pub struct LogInfo {
    /// Metadata records in file order: (record name, key → value).
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    /// Messages decoded per topic.
    pub messages: BTreeMap<String, u64>,
    /// Messages of channels whose schema r4 does not know (skipped).
    pub foreign_messages: u64,
    /// Why reading stopped before the end of the file, if it did.
    pub cut_off: Option<String>,
}

impl LogInfo {
    /// The first metadata record of this name.
    pub fn meta(&self, name: &str) -> Option<&BTreeMap<String, String>> {
        self.metadata
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, m)| m)
    }

    /// The last metadata record of this name (the logger's closing counts).
    pub fn last_meta(&self, name: &str) -> Option<&BTreeMap<String, String>> {
        self.metadata
            .iter()
            .rev()
            .find(|(n, _)| n == name)
            .map(|(_, m)| m)
    }
}

/// Reads `path`, calling `on_message(log_time_ns, topic, message)` for every r4 message in file
/// order. Chunk CRCs are checked.
pub fn read_log(
    path: &Path,
    mut on_message: impl FnMut(u64, &str, &Decoded),
) -> Result<LogInfo, ReadError> {
    let mcap_err = |source| ReadError::Mcap {
        path: path.to_path_buf(),
        source,
    };
    let map = open_mapped(path)?;
    let mut info = LogInfo::default();
    let mut schemas: HashMap<u16, String> = HashMap::new();
    let mut channels: HashMap<u16, (String, String)> = HashMap::new();
    let mut read_any = false;
    let records = ChunkFlattener::new_with_options(&map, Options::ValidateChunkCrcs.into())
        .map_err(mcap_err)?;
    for record in records {
        let record = match record {
            Ok(r) => r,
            Err(e) if read_any => {
                info.cut_off = Some(format!(
                    "{} is cut off or damaged after its first messages: {e}",
                    path.display()
                ));
                break;
            }
            Err(e) => return Err(mcap_err(e)),
        };
        match record {
            Record::Schema { header, .. } => {
                schemas.insert(header.id, header.name);
            }
            Record::Channel(c) => {
                let schema = schemas.get(&c.schema_id).cloned().unwrap_or_default();
                channels.insert(c.id, (c.topic, schema));
            }
            Record::Metadata(m) => info.metadata.push((m.name, m.metadata)),
            Record::Message { header, data } => {
                read_any = true;
                let Some((topic, schema)) = channels.get(&header.channel_id) else {
                    return Err(ReadError::UnknownChannel {
                        path: path.to_path_buf(),
                        channel: header.channel_id,
                    });
                };
                match format::decode_any(schema, &data) {
                    Some(Ok(msg)) => {
                        *info.messages.entry(topic.clone()).or_insert(0) += 1;
                        on_message(header.log_time, topic, &msg);
                    }
                    Some(Err(source)) => {
                        return Err(ReadError::Undecodable {
                            path: path.to_path_buf(),
                            topic: topic.clone(),
                            source,
                        });
                    }
                    None => info.foreign_messages += 1,
                }
            }
            _ => {}
        }
    }
    Ok(info)
}

/// The first metadata record of a log (the logger writes `r4_log` before any message), read
/// without decoding the rest of the file: which run and which part of it a file is.
pub fn header_metadata(path: &Path) -> Result<Option<BTreeMap<String, String>>, ReadError> {
    let map = open_mapped(path)?;
    let records = ChunkFlattener::new(&map).map_err(|source| ReadError::Mcap {
        path: path.to_path_buf(),
        source,
    })?;
    for record in records {
        match record {
            Ok(Record::Metadata(m)) if m.name == format::META_LOG => return Ok(Some(m.metadata)),
            // Messages come after the header metadata: a file without it was not written by r4.
            Ok(Record::Message { .. }) | Ok(Record::Chunk { .. }) | Err(_) => return Ok(None),
            Ok(_) => {}
        }
    }
    Ok(None)
}
