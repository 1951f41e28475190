//! Reading recordings: the MCAP files `ground record` writes, whether closed cleanly or cut
//! short by a killed recorder (every complete record up to the damage is read, and the damage is
//! reported, never hidden).
//!
//! Two levels: [`scan`] walks the raw records (for tools that copy a file: annotate, replay),
//! [`load`] decodes every message into its type, per vehicle (for info, view, report and
//! re-estimation).

use crate::messages::{
    AnnotationMsg, ConfigMsg, EventMsg, GpsMsg, ImuMsg, ReferenceMsg, RejectedMsg, StateMsg, Topic,
};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: not an MCAP file ({message})")]
    NotMcap { path: String, message: String },
    #[error("{path}: no messages could be read ({message})")]
    Empty { path: String, message: String },
}

/// One recorded message, borrowed from the file's buffer.
#[derive(Debug, Clone, Copy)]
pub struct RawMessage<'a> {
    /// The zenoh key it was published on (`<prefix>/<vehicle>/<topic>`).
    pub key: &'a str,
    /// The channel's message encoding (`json` for ours).
    pub encoding: &'a str,
    /// The channel's schema name (`spinatt.State`, …).
    pub schema_name: &'a str,
    pub sequence: u32,
    /// Receive time at the ground station, ns since the UNIX epoch.
    pub log_time_ns: u64,
    /// Onboard sample time, ns since the start of the run.
    pub publish_time_ns: u64,
    pub data: &'a [u8],
}

/// What a scan found about the file as a whole.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct FileFacts {
    pub path: String,
    pub bytes: u64,
    /// The summary, footer and end magic were read: the recorder closed the file.
    pub closed_cleanly: bool,
    /// What is wrong with the file, in one sentence (a killed recorder leaves a cut-off last
    /// chunk; a bad disk an unreadable chunk in the middle).
    pub damage: Option<String>,
    /// Each damaged place.
    pub damages: Vec<Damage>,
    /// The damage of the file this one was repaired from (`ground annotate --repair`), kept in
    /// its metadata so that no later tool forgets it.
    pub repaired: Option<String>,
    /// The MCAP library that wrote it.
    pub library: String,
    pub messages: u64,
    /// Metadata records: name → entries (the recorder's facts, each vehicle's configuration).
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
}

/// `(prefix, vehicle, topic)` of a key `<prefix>/<vehicle>/<topic>` (the prefix may have
/// several chunks).
pub fn split_key(key: &str) -> Option<(&str, &str, Topic)> {
    let (rest, topic) = key.rsplit_once('/')?;
    let (prefix, vehicle) = rest.rsplit_once('/')?;
    if prefix.is_empty() || vehicle.is_empty() {
        return None;
    }
    Some((prefix, vehicle, Topic::from_name(topic)?))
}

/// The bytes of a recording (for tools that decode it and then walk it again: one read).
pub fn read_file(path: &Path) -> Result<Vec<u8>, RecordingError> {
    std::fs::read(path).map_err(|source| RecordingError::Io {
        path: path.display().to_string(),
        source,
    })
}

/// Walks every record of the file in order, calling `on_message` for each message (which
/// returns false to stop early); metadata and the file's state end up in the returned facts.
/// Reads the file as a stream (one record in memory at a time, whatever the file's size). A
/// damaged record does not end the walk: an unreadable chunk is skipped (its messages counted
/// as lost from the message indexes after it), a record whose length makes no sense is skipped
/// to the next chunk that reads; everything is said in [`FileFacts::damages`].
pub fn scan(
    path: &Path,
    mut on_message: impl FnMut(&RawMessage<'_>) -> bool,
) -> Result<FileFacts, RecordingError> {
    let name = path.display().to_string();
    let io_err = |source| RecordingError::Io {
        path: name.clone(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io_err)?;
    let len = file.metadata().map_err(io_err)?.len();
    walk(
        &name,
        std::io::BufReader::with_capacity(1 << 16, file),
        len,
        &mut on_message,
    )
}

/// [`scan`] over bytes already in memory.
pub fn scan_bytes(
    path: &str,
    buf: &[u8],
    on_message: &mut dyn FnMut(&RawMessage<'_>) -> bool,
) -> Result<FileFacts, RecordingError> {
    walk(
        path,
        std::io::Cursor::new(buf),
        buf.len() as u64,
        on_message,
    )
}

/// Damage found in a recording.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Damage {
    /// Byte offset of the damaged record.
    pub offset: u64,
    pub what: String,
    /// Messages lost with it, when the file says (a chunk's message indexes).
    pub messages_lost: Option<u64>,
}

/// The longest record we believe (a chunk is about 1 MB; metadata holds a configuration).
const MAX_RECORD: u64 = 256 << 20;

fn read_exact_at<R: std::io::Read + std::io::Seek>(
    r: &mut R,
    at: u64,
    buf: &mut [u8],
) -> std::io::Result<()> {
    use std::io::SeekFrom;
    r.seek(SeekFrom::Start(at))?;
    r.read_exact(buf)
}

/// A chunk record at `at`, checked whole (CRC included): its inner records, or why not.
fn read_chunk<R: std::io::Read + std::io::Seek>(
    r: &mut R,
    at: u64,
    len: u64,
) -> Result<Vec<mcap::records::Record<'static>>, String> {
    let mut body = vec![0u8; len as usize];
    read_exact_at(r, at + 9, &mut body).map_err(|e| e.to_string())?;
    let record = mcap::parse_record(mcap::records::op::CHUNK, &body).map_err(|e| e.to_string())?;
    let mcap::records::Record::Chunk { header, data } = record else {
        return Err("not a chunk".into());
    };
    // The decompressor allocates what the header claims: believe no more than a record's
    // limit (found by fuzzing: a flipped byte claimed 3.7 EB).
    if header.uncompressed_size > MAX_RECORD {
        return Err(format!(
            "the chunk claims {} bytes uncompressed (at most {MAX_RECORD} believed)",
            header.uncompressed_size
        ));
    }
    // Decompressed here rather than by mcap's ChunkReader, which allocates whatever length a
    // record inside claims (found by fuzzing): bounded by the header, CRC checked, then each
    // record's length checked against what is left.
    let size = header.uncompressed_size as usize;
    let raw: std::borrow::Cow<'_, [u8]> = match header.compression.as_str() {
        "" => std::borrow::Cow::Borrowed(&data[..]),
        "zstd" => std::borrow::Cow::Owned(
            zstd::bulk::decompress(&data, size).map_err(|e| format!("zstd: {e}"))?,
        ),
        "lz4" => {
            use std::io::Read as _;
            let mut out = Vec::with_capacity(size);
            lz4::Decoder::new(&data[..])
                .map_err(|e| format!("lz4: {e}"))?
                .take(header.uncompressed_size.saturating_add(1))
                .read_to_end(&mut out)
                .map_err(|e| format!("lz4: {e}"))?;
            std::borrow::Cow::Owned(out)
        }
        other => return Err(format!("unknown compression {other:?}")),
    };
    if raw.len() != size {
        return Err(format!(
            "the chunk holds {} bytes uncompressed, its header says {size}",
            raw.len()
        ));
    }
    if header.uncompressed_crc != 0 && crc32fast::hash(&raw) != header.uncompressed_crc {
        return Err("the chunk's CRC does not match its content".into());
    }
    let mut records = Vec::new();
    let mut at = 0usize;
    while at < raw.len() {
        let Some(head) = raw.get(at..at + 9) else {
            return Err(format!("a record header cut off at byte {at} of the chunk"));
        };
        let op = head[0];
        let mut len8 = [0u8; 8];
        len8.copy_from_slice(&head[1..9]);
        let len = u64::from_le_bytes(len8);
        let body = usize::try_from(len)
            .ok()
            .and_then(|l| raw.get(at + 9..(at + 9).checked_add(l)?))
            .ok_or_else(|| format!("a record at byte {at} of the chunk claims {len} bytes"))?;
        records.push(
            mcap::parse_record(op, body)
                .map_err(|e| e.to_string())?
                .into_owned(),
        );
        at += 9 + body.len();
    }
    Ok(records)
}

/// Whether a chunk could start at `at`: its opcode, a length within the file, and a chunk
/// header consistent with that length (cheap to check before reading the body).
fn plausible_chunk<R: std::io::Read + std::io::Seek>(
    r: &mut R,
    at: u64,
    file_len: u64,
) -> Option<u64> {
    let mut head = [0u8; 9 + 36 + 16];
    if at + head.len() as u64 > file_len || read_exact_at(r, at, &mut head).is_err() {
        return None;
    }
    if head[0] != mcap::records::op::CHUNK {
        return None;
    }
    let len = u64::from_le_bytes(head[1..9].try_into().ok()?);
    if len > MAX_RECORD || at + 9 + len > file_len {
        return None;
    }
    let clen = u32::from_le_bytes(head[9 + 28..9 + 32].try_into().ok()?) as usize;
    if clen > 16 {
        return None;
    }
    let compression = &head[9 + 32..9 + 32 + clen];
    if !matches!(compression, b"" | b"zstd" | b"lz4") {
        return None;
    }
    let at_size = 9 + 32 + clen;
    let compressed: u64 = u64::from_le_bytes(head.get(at_size..at_size + 8)?.try_into().ok()?);
    (compressed == len.checked_sub(32 + clen as u64 + 8)?).then_some(len)
}

/// The next offset after `from` where a chunk reads whole, if any.
fn resync<R: std::io::Read + std::io::Seek>(r: &mut R, from: u64, file_len: u64) -> Option<u64> {
    let mut block = vec![0u8; 1 << 16];
    let mut base = from;
    while base < file_len {
        let n = ((file_len - base) as usize).min(block.len());
        if read_exact_at(r, base, &mut block[..n]).is_err() {
            return None;
        }
        let candidates: Vec<u64> = block[..n]
            .iter()
            .enumerate()
            .filter(|(_, b)| **b == mcap::records::op::CHUNK)
            .map(|(i, _)| base + i as u64)
            .collect();
        for at in candidates {
            if let Some(len) = plausible_chunk(r, at, file_len)
                && read_chunk(r, at, len).is_ok()
            {
                return Some(at);
            }
        }
        base += n as u64;
    }
    None
}

fn walk<R: std::io::Read + std::io::Seek>(
    path: &str,
    mut r: R,
    file_len: u64,
    on_message: &mut dyn FnMut(&RawMessage<'_>) -> bool,
) -> Result<FileFacts, RecordingError> {
    use mcap::records::op;
    let not_mcap = |message: &str| RecordingError::NotMcap {
        path: path.into(),
        message: message.into(),
    };
    let mut magic = [0u8; 8];
    if file_len < 8 || read_exact_at(&mut r, 0, &mut magic).is_err() || magic != mcap::MAGIC {
        return Err(not_mcap("the file does not start with the MCAP magic"));
    }
    let mut scanner = Scanner::new(path, file_len);
    let mut pos = 8u64;
    // Messages of a chunk that did not read: counted from the message indexes after it.
    let mut lost_chunk: Option<usize> = None;
    let mut stopped = false;
    while pos < file_len && !stopped {
        let mut head = [0u8; 9];
        if file_len - pos < 9 {
            scanner.damage(
                pos,
                format!(
                    "the file ends inside a record header ({} bytes)",
                    file_len - pos
                ),
            );
            break;
        }
        if read_exact_at(&mut r, pos, &mut head).is_err() {
            scanner.damage(pos, "cannot read a record header".into());
            break;
        }
        let opcode = head[0];
        let len = u64::from_le_bytes([
            head[1], head[2], head[3], head[4], head[5], head[6], head[7], head[8],
        ]);
        let fits = len <= MAX_RECORD && len <= file_len - pos - 9;
        if !fits {
            // A cut-off last record (a killed recorder), or a length that is damage.
            match resync(&mut r, pos + 1, file_len) {
                Some(next) => {
                    scanner.damage(
                        pos,
                        format!("unreadable bytes {pos}–{next} (a record claims {len} bytes); reading on from the next chunk"),
                    );
                    pos = next;
                    continue;
                }
                None => {
                    scanner.damage(
                        pos,
                        format!(
                            "the file ends inside a record ({} of {len} bytes there): cut off",
                            file_len - pos - 9
                        ),
                    );
                    break;
                }
            }
        }
        match opcode {
            op::CHUNK => match read_chunk(&mut r, pos, len) {
                Ok(records) => {
                    lost_chunk = None;
                    for rec in records {
                        if !scanner.record(rec, on_message) {
                            stopped = true;
                            break;
                        }
                    }
                }
                Err(e) => {
                    scanner.damage(pos, format!("chunk at byte {pos} is unreadable: {e}"));
                    lost_chunk = Some(scanner.damages.len() - 1);
                }
            },
            op::MESSAGE_INDEX => {
                if let Some(i) = lost_chunk {
                    let mut body = vec![0u8; len as usize];
                    if read_exact_at(&mut r, pos + 9, &mut body).is_ok() && body.len() >= 6 {
                        let entries =
                            u32::from_le_bytes([body[2], body[3], body[4], body[5]]) as u64 / 16;
                        let d = &mut scanner.damages[i];
                        d.messages_lost = Some(d.messages_lost.unwrap_or(0) + entries);
                    }
                }
            }
            _ => {
                lost_chunk = None;
                let mut body = vec![0u8; len as usize];
                match read_exact_at(&mut r, pos + 9, &mut body) {
                    Ok(()) => match mcap::parse_record(opcode, &body) {
                        Ok(record) => {
                            if !scanner.record(record, on_message) {
                                stopped = true;
                            }
                        }
                        Err(e) => {
                            scanner.damage(pos, format!("record at byte {pos} is unreadable: {e}"))
                        }
                    },
                    Err(e) => {
                        scanner.damage(pos, format!("cannot read the record at byte {pos}: {e}"))
                    }
                }
                if opcode == op::FOOTER {
                    break;
                }
            }
        }
        pos += 9 + len;
    }
    Ok(scanner.finish())
}

/// The state of a walk over records: channels and schemas seen, the file's facts.
struct Scanner {
    facts: FileFacts,
    damages: Vec<Damage>,
    /// channel id → (key, encoding, schema id); schema id → name.
    channels: HashMap<u16, (String, String, u16)>,
    schemas: HashMap<u16, String>,
    footer: bool,
}

impl Scanner {
    fn new(path: &str, bytes: u64) -> Self {
        Self {
            facts: FileFacts {
                path: path.into(),
                bytes,
                ..Default::default()
            },
            damages: Vec::new(),
            channels: HashMap::new(),
            schemas: HashMap::new(),
            footer: false,
        }
    }

    fn damage(&mut self, offset: u64, what: String) {
        self.damages.push(Damage {
            offset,
            what,
            messages_lost: None,
        });
    }

    /// One record; false when reading must stop (the caller asked to).
    fn record(
        &mut self,
        record: mcap::records::Record<'_>,
        on_message: &mut dyn FnMut(&RawMessage<'_>) -> bool,
    ) -> bool {
        use mcap::records::Record;
        match record {
            Record::Header(h) => self.facts.library = h.library,
            Record::Schema { header, .. } => {
                self.schemas.insert(header.id, header.name);
            }
            Record::Channel(c) => {
                self.channels
                    .insert(c.id, (c.topic, c.message_encoding, c.schema_id));
            }
            Record::Message { header, data } => {
                let Some((key, encoding, schema)) = self.channels.get(&header.channel_id) else {
                    let n = self.facts.messages;
                    self.damage(
                        0,
                        format!(
                            "message {n} names channel {} that was never defined",
                            header.channel_id
                        ),
                    );
                    return true;
                };
                self.facts.messages += 1;
                return on_message(&RawMessage {
                    key,
                    encoding,
                    schema_name: self.schemas.get(schema).map_or("", String::as_str),
                    sequence: header.sequence,
                    log_time_ns: header.log_time,
                    publish_time_ns: header.publish_time,
                    data: &data,
                });
            }
            Record::Metadata(m) => self.facts.metadata.push((m.name, m.metadata)),
            Record::Footer(_) => self.footer = true,
            _ => {}
        }
        true
    }

    fn finish(mut self) -> FileFacts {
        if !self.footer {
            let ends = "the file ends without a footer (not closed by its writer)";
            if !self
                .damages
                .iter()
                .any(|d| d.what.contains("cut off") || d.what.contains("record header"))
            {
                self.damage(self.facts.bytes, ends.into());
            }
        }
        self.facts.closed_cleanly = self.footer && self.damages.is_empty();
        if !self.damages.is_empty() {
            let lost: u64 = self.damages.iter().filter_map(|d| d.messages_lost).sum();
            let mut text = self
                .damages
                .iter()
                .map(|d| d.what.clone())
                .collect::<Vec<_>>()
                .join("; ");
            if lost > 0 {
                text.push_str(&format!(" ({lost} messages lost)"));
            }
            self.facts.damage = Some(format!("{text}; {} messages read", self.facts.messages));
        }
        self.facts.repaired = self
            .facts
            .metadata
            .iter()
            .rev()
            .find(|(n, _)| n == "repair")
            .and_then(|(_, m)| m.get("damage").cloned());
        self.facts.damages = self.damages;
        self.facts
    }
}

/// A decoded message with its receive time.
#[derive(Debug, Clone, PartialEq)]
pub struct Received<T> {
    pub log_time_ns: u64,
    pub msg: T,
}

/// Everything recorded for one vehicle, each topic in file order.
#[derive(Debug, Clone, Default)]
pub struct VehicleData {
    pub prefix: String,
    pub states: Vec<Received<StateMsg>>,
    pub imu: Vec<Received<ImuMsg>>,
    pub gps: Vec<Received<GpsMsg>>,
    pub references: Vec<Received<ReferenceMsg>>,
    pub events: Vec<Received<EventMsg>>,
    pub annotations: Vec<Received<AnnotationMsg>>,
    pub configs: Vec<Received<ConfigMsg>>,
    /// Payloads the recorder refused, with the reasons.
    pub rejected: Vec<Received<RejectedMsg>>,
    /// What the recorder noticed (a second publisher, a new run, recovered messages).
    pub recorder: Vec<Received<EventMsg>>,
}

impl VehicleData {
    /// The first and last onboard stamp of any message.
    pub fn stamp_range_ns(&self) -> Option<(u64, u64)> {
        let mut lo = u64::MAX;
        let mut hi = 0;
        let mut any = false;
        let mut see = |s: u64| {
            any = true;
            lo = lo.min(s);
            hi = hi.max(s);
        };
        self.states.iter().for_each(|m| see(m.msg.stamp_ns));
        self.imu.iter().for_each(|m| see(m.msg.stamp_ns));
        self.gps.iter().for_each(|m| see(m.msg.stamp_ns));
        self.references.iter().for_each(|m| see(m.msg.stamp_ns));
        self.events.iter().for_each(|m| see(m.msg.stamp_ns));
        any.then_some((lo, hi))
    }

    /// The run these messages belong to (0 for recordings made before runs had ids).
    pub fn run_id(&self) -> u64 {
        self.configs
            .first()
            .map(|c| c.msg.run_id)
            .or_else(|| self.states.first().map(|s| s.msg.run_id))
            .unwrap_or(0)
    }

    /// The estimator named by the state messages or the configuration.
    pub fn estimator(&self) -> Option<&str> {
        self.configs
            .last()
            .map(|c| c.msg.estimator.as_str())
            .or_else(|| self.states.last().map(|s| s.msg.estimator.as_str()))
    }
}

/// Per-channel counts and times.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct ChannelFacts {
    pub key: String,
    pub schema: String,
    pub encoding: String,
    pub messages: u64,
    pub first_log_time_ns: u64,
    pub last_log_time_ns: u64,
    pub first_stamp_ns: u64,
    pub last_stamp_ns: u64,
}

impl ChannelFacts {
    /// Messages per second of onboard time.
    pub fn rate_hz(&self) -> f64 {
        let span = self.last_stamp_ns.saturating_sub(self.first_stamp_ns) as f64 * 1e-9;
        if self.messages < 2 || span <= 0.0 {
            0.0
        } else {
            (self.messages - 1) as f64 / span
        }
    }
}

/// A message that could not be decoded.
#[derive(Debug, Clone, serde::Serialize)]
pub struct DecodeProblem {
    pub key: String,
    /// Index of the message on its channel, from 0.
    pub index: u64,
    pub message: String,
}

/// A whole recording, decoded.
#[derive(Debug, Clone, Default)]
pub struct Loaded {
    pub facts: FileFacts,
    pub channels: BTreeMap<String, ChannelFacts>,
    pub vehicles: BTreeMap<String, VehicleData>,
    /// Messages on keys that are not `<prefix>/<vehicle>/<topic>` of ours, or not JSON.
    pub foreign_messages: u64,
    /// Messages on the Foxglove channels derived from ours (`crate::foxglove`).
    pub foxglove_messages: u64,
    pub problems: Problems,
}

/// Messages that could not be decoded: the first 20, and how many there were.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Problems {
    pub first: Vec<DecodeProblem>,
    pub count: u64,
}

impl Loaded {
    /// The recorder's metadata entry `name`, if any.
    pub fn recording_meta(&self, entry: &str) -> Option<&str> {
        self.facts
            .metadata
            .iter()
            .find(|(n, _)| n == "recording")
            .and_then(|(_, m)| m.get(entry))
            .map(String::as_str)
    }

    /// The one vehicle, or the one named; a clear error otherwise.
    pub fn vehicle(&self, name: Option<&str>) -> Result<(&str, &VehicleData), String> {
        match name {
            Some(v) => self
                .vehicles
                .get_key_value(v)
                .map(|(k, d)| (k.as_str(), d))
                .ok_or_else(|| {
                    format!(
                        "{}: no vehicle {v:?} (it holds {})",
                        self.facts.path,
                        self.vehicle_list()
                    )
                }),
            None => {
                let mut it = self.vehicles.iter();
                match (it.next(), it.next()) {
                    (Some((k, d)), None) => Ok((k.as_str(), d)),
                    (None, _) => Err(format!("{}: holds no vehicle's messages", self.facts.path)),
                    _ => Err(format!(
                        "{}: holds several vehicles ({}); choose one with --vehicle",
                        self.facts.path,
                        self.vehicle_list()
                    )),
                }
            }
        }
    }

    fn vehicle_list(&self) -> String {
        self.vehicles
            .keys()
            .map(String::as_str)
            .collect::<Vec<_>>()
            .join(", ")
    }
}

fn decode<T: serde::de::DeserializeOwned>(
    m: &RawMessage<'_>,
    index: u64,
    problems: &mut Problems,
) -> Option<Received<T>> {
    match serde_json::from_slice::<T>(m.data) {
        Ok(msg) => Some(Received {
            log_time_ns: m.log_time_ns,
            msg,
        }),
        Err(e) => {
            problems.count += 1;
            if problems.first.len() < 20 {
                problems.first.push(DecodeProblem {
                    key: m.key.to_string(),
                    index,
                    message: e.to_string(),
                });
            }
            None
        }
    }
}

/// Reads and decodes a recording. A damaged file gives what precedes the damage (see
/// `facts.damage`); a file with no readable message at all is an error.
pub fn load(path: &Path) -> Result<Loaded, RecordingError> {
    load_bytes(&path.display().to_string(), &read_file(path)?)
}

/// [`load`] over bytes already in memory (`path` names them in messages).
pub fn load_bytes(path: &str, buf: &[u8]) -> Result<Loaded, RecordingError> {
    let mut loaded = Loaded::default();
    let facts = scan_bytes(path, buf, &mut |m| {
        let index = {
            let c = loaded
                .channels
                .entry(m.key.to_string())
                .or_insert_with(|| ChannelFacts {
                    key: m.key.to_string(),
                    schema: m.schema_name.to_string(),
                    encoding: m.encoding.to_string(),
                    first_log_time_ns: m.log_time_ns,
                    first_stamp_ns: m.publish_time_ns,
                    ..Default::default()
                });
            c.messages += 1;
            c.first_log_time_ns = c.first_log_time_ns.min(m.log_time_ns);
            c.last_log_time_ns = c.last_log_time_ns.max(m.log_time_ns);
            c.first_stamp_ns = c.first_stamp_ns.min(m.publish_time_ns);
            c.last_stamp_ns = c.last_stamp_ns.max(m.publish_time_ns);
            c.messages - 1
        };
        if crate::foxglove::is_foxglove_key(m.key) {
            // Derived from ours as they were written (and again by any rewrite).
            loaded.foxglove_messages += 1;
            return true;
        }
        let Some((prefix, vehicle, topic)) = split_key(m.key).filter(|_| m.encoding == "json")
        else {
            loaded.foreign_messages += 1;
            return true;
        };
        if !loaded.vehicles.contains_key(vehicle) {
            loaded.vehicles.insert(
                vehicle.to_string(),
                VehicleData {
                    prefix: prefix.to_string(),
                    ..Default::default()
                },
            );
        }
        let p = &mut loaded.problems;
        if let Some(v) = loaded.vehicles.get_mut(vehicle) {
            match topic {
                Topic::State => v.states.extend(decode(m, index, p)),
                Topic::Imu => v.imu.extend(decode(m, index, p)),
                Topic::Gps => v.gps.extend(decode(m, index, p)),
                Topic::Reference => v.references.extend(decode(m, index, p)),
                Topic::Event => v.events.extend(decode(m, index, p)),
                Topic::Annotation => v.annotations.extend(decode(m, index, p)),
                Topic::Config => v.configs.extend(decode(m, index, p)),
                Topic::Rejected => v.rejected.extend(decode(m, index, p)),
                Topic::Recorder => v.recorder.extend(decode(m, index, p)),
            }
        }
        true
    })?;
    if facts.messages == 0 && facts.damage.is_some() {
        return Err(RecordingError::Empty {
            path: facts.path.clone(),
            message: facts.damage.clone().unwrap_or_default(),
        });
    }
    loaded.facts = facts;
    Ok(loaded)
}

/// A GPS-outage window derived from the GPS messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OutageWindow {
    pub start_ns: u64,
    pub end_ns: u64,
    /// Still open at the end of the recording (`end_ns` is then the last stamp).
    pub open: bool,
}

/// GPS-outage windows: from the first no-fix epoch after a fix to the next fix, the rule the
/// live recorder applies (a run that starts without a fix has no outage until it had one).
pub fn gps_outage_windows(
    epochs: impl IntoIterator<Item = (u64, bool)>,
    last_stamp_ns: u64,
) -> Vec<OutageWindow> {
    let mut out = Vec::new();
    let mut was: Option<bool> = None;
    let mut start: Option<u64> = None;
    for (stamp_ns, valid) in epochs {
        match (was.replace(valid), valid) {
            (Some(true), false) => start = Some(stamp_ns),
            (_, true) => {
                if let Some(s) = start.take() {
                    out.push(OutageWindow {
                        start_ns: s,
                        end_ns: stamp_ns,
                        open: false,
                    });
                }
            }
            _ => {}
        }
    }
    if let Some(s) = start {
        out.push(OutageWindow {
            start_ns: s,
            end_ns: last_stamp_ns.max(s),
            open: true,
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outage_windows_follow_fix_transitions() {
        let epochs = [
            (0, false),
            (1, true),
            (2, true),
            (3, false),
            (4, false),
            (5, true),
            (6, false),
        ];
        let w = gps_outage_windows(epochs, 9);
        assert_eq!(
            w,
            vec![
                OutageWindow {
                    start_ns: 3,
                    end_ns: 5,
                    open: false
                },
                OutageWindow {
                    start_ns: 6,
                    end_ns: 9,
                    open: true
                }
            ]
        );
    }

    #[test]
    fn keys_split_with_any_prefix() {
        assert_eq!(
            split_key("spinatt/demo/state"),
            Some(("spinatt", "demo", Topic::State))
        );
        assert_eq!(
            split_key("lab/a/b/v1/gps"),
            Some(("lab/a/b", "v1", Topic::Gps))
        );
        assert_eq!(split_key("demo/state"), None);
        assert_eq!(split_key("spinatt/demo/unknown"), None);
    }

    #[test]
    fn not_an_mcap_file_is_a_clear_error() {
        let e = scan_bytes("x.mcap", b"hello world, not mcap", &mut |_| true).unwrap_err();
        assert!(e.to_string().contains("x.mcap: not an MCAP file"), "{e}");
    }
}
