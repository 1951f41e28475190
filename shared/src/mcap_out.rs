//! The MCAP side of the recorder: one channel per key, a JSON Schema per message type, zstd
//! chunks closed at least every second so a killed recorder loses at most the last second.
//! Every `state`, `reference`, `event` and `annotation` written also gives its Foxglove
//! messages ([`crate::foxglove`]) on the vehicle's `foxglove/tf`, `foxglove/log` and
//! `foxglove/consistency` channels.

use crate::foxglove::{Derived, Deriver, Source};
use crate::messages::Topic;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

#[derive(Debug, thiserror::Error)]
pub enum McapOutError {
    #[error("{path} exists; give --force to overwrite it")]
    Exists { path: String },
    #[error("{path} is being written by another process (it holds the file's lock)")]
    Locked { path: String },
    #[error("cannot create {path}: {source}")]
    Create {
        path: String,
        source: std::io::Error,
    },
    #[error("writing {path}: {source}")]
    Write {
        path: String,
        source: mcap::McapError,
    },
}

/// Is handed every message as it is written, ours and the derived Foxglove ones (the live
/// Foxglove server of `ground record --foxglove-ws`). `schema` gives the channel's JSON Schema
/// (only worth calling the first time a key is seen).
pub trait Tap: Send {
    fn message(
        &mut self,
        key: &str,
        schema_name: &str,
        schema: &dyn Fn() -> Vec<u8>,
        log_time_ns: u64,
        data: &[u8],
    );
}

/// A recording being written.
pub struct McapOut {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    /// Schema ids by name.
    schemas: HashMap<&'static str, u16>,
    channels: HashMap<String, u16>,
    counts: BTreeMap<String, u64>,
    /// Derived messages per key, and what derives them.
    foxglove_counts: BTreeMap<String, u64>,
    deriver: Deriver,
    /// Log and publish time of the last message written.
    last_times_ns: (u64, u64),
    tap: Option<Box<dyn Tap>>,
    last_flush: Instant,
    flush_every: Duration,
}

impl McapOut {
    /// Creates `path`, refusing one that exists (a recording is never overwritten by accident).
    pub fn create_new(path: &Path, library: &str) -> Result<Self, McapOutError> {
        if path.exists() {
            return Err(McapOutError::Exists {
                path: path.display().to_string(),
            });
        }
        Self::create(path, library)
    }

    /// Creates `path` (and its directory), replacing a file there; `library` names the writer
    /// in the file header (`spinatt-ground 0.1.0`). The file is locked (advisory, exclusive)
    /// while it is written: a tool that would rewrite it sees that and refuses.
    pub fn create(path: &Path, library: &str) -> Result<Self, McapOutError> {
        if let Some(dir) = path.parent()
            && !dir.as_os_str().is_empty()
        {
            std::fs::create_dir_all(dir).map_err(|source| McapOutError::Create {
                path: path.display().to_string(),
                source,
            })?;
        }
        let file = File::create(path).map_err(|source| McapOutError::Create {
            path: path.display().to_string(),
            source,
        })?;
        file.try_lock().map_err(|_| McapOutError::Locked {
            path: path.display().to_string(),
        })?;
        let writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(1 << 20))
            // Buffer each chunk in memory and write it whole when it closes: the file never
            // holds a chunk with a placeholder header, so a killed recorder leaves only
            // complete chunks (at most the last second is lost).
            .disable_seeking(true)
            .library(library)
            .create(BufWriter::new(file))
            .map_err(|source| McapOutError::Write {
                path: path.display().to_string(),
                source,
            })?;
        Ok(Self {
            path: path.to_path_buf(),
            writer,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            counts: BTreeMap::new(),
            foxglove_counts: BTreeMap::new(),
            deriver: Deriver::default(),
            last_times_ns: (0, 0),
            tap: None,
            last_flush: Instant::now(),
            flush_every: Duration::from_secs(1),
        })
    }

    /// Hands every message written from now on to `tap` as well.
    pub fn set_tap(&mut self, tap: Box<dyn Tap>) {
        self.tap = Some(tap);
    }

    fn err(&self, source: mcap::McapError) -> McapOutError {
        McapOutError::Write {
            path: self.path.display().to_string(),
            source,
        }
    }

    fn channel(&mut self, key: &str, topic: Topic) -> Result<u16, McapOutError> {
        self.channel_with(key, topic.schema_name(), || topic.json_schema())
    }

    /// The channel of `key`, added (with its schema, added once per name) on first use.
    fn channel_with<S: AsRef<[u8]>>(
        &mut self,
        key: &str,
        schema_name: &'static str,
        schema: impl FnOnce() -> S,
    ) -> Result<u16, McapOutError> {
        if let Some(id) = self.channels.get(key) {
            return Ok(*id);
        }
        let schema = match self.schemas.get(schema_name) {
            Some(id) => *id,
            None => {
                let id = self
                    .writer
                    .add_schema(schema_name, "jsonschema", schema().as_ref())
                    .map_err(|e| self.err(e))?;
                self.schemas.insert(schema_name, id);
                id
            }
        };
        let id = self
            .writer
            .add_channel(schema, key, "json", &BTreeMap::new())
            .map_err(|e| self.err(e))?;
        self.channels.insert(key.to_string(), id);
        Ok(id)
    }

    /// Writes one message: `log_time` is the receive time, `publish_time` the onboard sample
    /// time (both ns). True when this write closed a chunk (at least once a second). Its
    /// Foxglove messages are derived from `data` (decoded for that).
    pub fn write(
        &mut self,
        key: &str,
        topic: Topic,
        seq: u64,
        log_time_ns: u64,
        publish_time_ns: u64,
        data: &[u8],
    ) -> Result<bool, McapOutError> {
        let derived = self.deriver.derive(key, topic, data);
        self.write_with(
            key,
            topic,
            seq,
            (log_time_ns, publish_time_ns),
            data,
            derived,
        )
    }

    /// [`McapOut::write`] of a message the caller has decoded already (the recorder: the
    /// derivation then costs no second decode).
    #[allow(clippy::too_many_arguments)]
    pub fn write_decoded(
        &mut self,
        key: &str,
        topic: Topic,
        seq: u64,
        log_time_ns: u64,
        publish_time_ns: u64,
        data: &[u8],
        decoded: Option<Source<'_>>,
    ) -> Result<bool, McapOutError> {
        let derived = decoded
            .map(|m| self.deriver.derive_from(key, m))
            .unwrap_or_default();
        self.write_with(
            key,
            topic,
            seq,
            (log_time_ns, publish_time_ns),
            data,
            derived,
        )
    }

    fn write_with(
        &mut self,
        key: &str,
        topic: Topic,
        seq: u64,
        (log_time_ns, publish_time_ns): (u64, u64),
        data: &[u8],
        derived: Derived,
    ) -> Result<bool, McapOutError> {
        let channel_id = self.channel(key, topic)?;
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: seq as u32,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|e| self.err(e))?;
        *self.counts.entry(key.to_string()).or_insert(0) += 1;
        if let Some(tap) = self.tap.as_mut() {
            tap.message(
                key,
                topic.schema_name(),
                &|| topic.json_schema().into_bytes(),
                log_time_ns,
                data,
            );
        }
        self.last_times_ns = (log_time_ns, publish_time_ns);
        if !derived.is_empty()
            && let Some((base, _)) = key.rsplit_once('/')
        {
            self.write_derived(base, derived, (log_time_ns, publish_time_ns))?;
        }
        if self.last_flush.elapsed() >= self.flush_every {
            self.flush()?;
            return Ok(true);
        }
        Ok(false)
    }

    /// Writes the Foxglove messages of `<prefix>/<vehicle>` (`base`).
    fn write_derived(
        &mut self,
        base: &str,
        derived: Derived,
        (log_time_ns, publish_time_ns): (u64, u64),
    ) -> Result<(), McapOutError> {
        for (c, bytes) in derived {
            let fkey = c.key(base);
            let channel_id = self.channel_with(&fkey, c.schema_name(), || c.schema())?;
            let n = self.foxglove_counts.entry(fkey.clone()).or_insert(0);
            let header = mcap::records::MessageHeader {
                channel_id,
                sequence: *n as u32,
                log_time: log_time_ns,
                publish_time: publish_time_ns,
            };
            *n += 1;
            self.writer
                .write_to_known_channel(&header, &bytes)
                .map_err(|e| self.err(e))?;
            if let Some(tap) = self.tap.as_mut() {
                tap.message(
                    &fkey,
                    c.schema_name(),
                    &|| c.schema().as_bytes().to_vec(),
                    log_time_ns,
                    &bytes,
                );
            }
        }
        Ok(())
    }

    /// Foxglove messages written, per key.
    pub fn foxglove_counts(&self) -> &BTreeMap<String, u64> {
        &self.foxglove_counts
    }

    /// The file's size on disk (what the closed chunks take).
    pub fn bytes_on_disk(&self) -> u64 {
        std::fs::metadata(&self.path).map(|m| m.len()).unwrap_or(0)
    }

    /// Closes the current chunk and pushes it to the file.
    pub fn flush(&mut self) -> Result<(), McapOutError> {
        self.last_flush = Instant::now();
        self.writer.flush().map_err(|e| self.err(e))
    }

    pub fn metadata(
        &mut self,
        name: &str,
        entries: BTreeMap<String, String>,
    ) -> Result<(), McapOutError> {
        let m = mcap::records::Metadata {
            name: name.to_string(),
            metadata: entries,
        };
        self.writer.write_metadata(&m).map_err(|e| self.err(e))
    }

    pub fn counts(&self) -> &BTreeMap<String, u64> {
        &self.counts
    }

    /// Writes the summary and indexes.
    pub fn finish(mut self) -> Result<BTreeMap<String, u64>, McapOutError> {
        // The states still waiting for their reference: without an error, at the last time.
        for (base, derived) in self.deriver.finish() {
            self.write_derived(&base, derived, self.last_times_ns)?;
        }
        self.writer.finish().map_err(|e| McapOutError::Write {
            path: self.path.display().to_string(),
            source: e,
        })?;
        Ok(self.counts)
    }
}
