//! Reading recordings: the MCAP files `ground record` writes, whether closed cleanly or cut
//! short by a killed recorder (every complete record up to the damage is read, and the damage is
//! reported, never hidden).
//!
//! Two levels: [`scan`] walks the raw records (for tools that copy a file: annotate, replay),
//! [`load`] decodes every message into its type, per vehicle (for info, view, report and
//! re-estimation).

use crate::messages::{
    AnnotationMsg, ConfigMsg, EventMsg, GpsMsg, ImuMsg, ReferenceMsg, StateMsg, Topic,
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
    /// Why reading stopped early (a killed recorder leaves a cut-off last chunk).
    pub damage: Option<String>,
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
/// Stops at the first damaged record and says where in [`FileFacts::damage`]. Reads the file
/// as a stream: one chunk in memory at a time, whatever the file's size.
pub fn scan(
    path: &Path,
    mut on_message: impl FnMut(&RawMessage<'_>) -> bool,
) -> Result<FileFacts, RecordingError> {
    use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
    use std::io::Read as _;
    let name = path.display().to_string();
    let io_err = |source| RecordingError::Io {
        path: name.clone(),
        source,
    };
    let mut file = std::fs::File::open(path).map_err(io_err)?;
    let bytes = file.metadata().map_err(io_err)?.len();
    let mut magic = [0u8; 8];
    let got = read_up_to(&mut file, &mut magic).map_err(io_err)?;
    if got < 8 || magic != mcap::MAGIC {
        return Err(RecordingError::NotMcap {
            path: name,
            message: "the file does not start with the MCAP magic".into(),
        });
    }
    let mut scanner = Scanner::new(&name, bytes);
    let go_on = std::cell::Cell::new(true);
    let mut on_message = |m: &RawMessage<'_>| {
        if go_on.get() {
            go_on.set(on_message(m));
        }
    };
    // Every chunk is checked whole before its messages are given out: a chunk cut off by a
    // killed recorder yields nothing (as the independent readers do).
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_prevalidate_chunk_crcs(true),
    );
    while let Some(event) = reader.next_event() {
        match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let n = file.read(reader.insert(need)).map_err(io_err)?;
                reader.notify_read(n);
            }
            Ok(LinearReadEvent::Record { opcode, data }) => {
                match mcap::parse_record(opcode, data) {
                    Ok(record) => {
                        if !scanner.record(record, &mut on_message) || !go_on.get() {
                            break;
                        }
                    }
                    Err(e) => {
                        scanner.damaged(e);
                        break;
                    }
                }
            }
            Err(e) => {
                scanner.damaged(e);
                break;
            }
        }
    }
    Ok(scanner.finish())
}

fn read_up_to(file: &mut std::fs::File, buf: &mut [u8]) -> std::io::Result<usize> {
    use std::io::Read as _;
    let mut got = 0;
    while got < buf.len() {
        match file.read(&mut buf[got..])? {
            0 => break,
            n => got += n,
        }
    }
    Ok(got)
}

/// [`scan`] over bytes already in memory.
pub fn scan_bytes(
    path: &str,
    buf: &[u8],
    on_message: &mut dyn FnMut(&RawMessage<'_>),
) -> Result<FileFacts, RecordingError> {
    if buf.len() < 8 || &buf[..8] != mcap::MAGIC {
        return Err(RecordingError::NotMcap {
            path: path.into(),
            message: "the file does not start with the MCAP magic".into(),
        });
    }
    let reader = mcap::read::ChunkFlattener::new(buf).map_err(|e| RecordingError::NotMcap {
        path: path.into(),
        message: e.to_string(),
    })?;
    let mut scanner = Scanner::new(path, buf.len() as u64);
    for record in reader {
        match record {
            Ok(r) => {
                if !scanner.record(r, on_message) {
                    break;
                }
            }
            Err(e) => {
                scanner.damaged(e);
                break;
            }
        }
    }
    Ok(scanner.finish())
}

/// The state of a walk over records: channels and schemas seen, the file's facts.
struct Scanner {
    facts: FileFacts,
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
            channels: HashMap::new(),
            schemas: HashMap::new(),
            footer: false,
        }
    }

    fn damaged(&mut self, e: mcap::McapError) {
        self.facts.damage = Some(format!(
            "reading stopped after {} messages: {e}",
            self.facts.messages
        ));
    }

    /// One record; false when reading must stop (the damage is recorded).
    fn record(
        &mut self,
        record: mcap::records::Record<'_>,
        on_message: &mut dyn FnMut(&RawMessage<'_>),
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
                    self.facts.damage = Some(format!(
                        "message {} names channel {} that was never defined",
                        self.facts.messages, header.channel_id
                    ));
                    return false;
                };
                self.facts.messages += 1;
                on_message(&RawMessage {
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
        self.facts.closed_cleanly = self.footer && self.facts.damage.is_none();
        if !self.footer && self.facts.damage.is_none() {
            self.facts.damage = Some("the file ends without a footer".into());
        }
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
        let Some((prefix, vehicle, topic)) = split_key(m.key).filter(|_| m.encoding == "json")
        else {
            loaded.foreign_messages += 1;
            return;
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
            }
        }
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
        let e = scan_bytes("x.mcap", b"hello world, not mcap", &mut |_| {}).unwrap_err();
        assert!(e.to_string().contains("x.mcap: not an MCAP file"), "{e}");
    }
}
