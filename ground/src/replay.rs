//! `ground replay`: publishes a recording's messages back onto zenoh on their original keys
//! with their original timing (receive times × 1/rate), so that a live ground station or any
//! zenoh client sees the run again.
//!
//! A reader thread walks the file and paces the messages into a bounded channel; the async side
//! puts them. `acquired_unix_ns` of state and imu messages is set to the replay's wall clock (a
//! live station then measures the replay's latency, not the age of the recording). Annotation
//! messages are left out unless asked for: a live recorder derives its own windows.

use crate::review::{TimeArg, TimeBase};
use shared::messages::Topic;
use shared::recording::{RecordingError, load_bytes, read_file, scan_bytes, split_key};
use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(transparent)]
    Recording(#[from] RecordingError),
    #[error("{0}")]
    Input(String),
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("the reader thread failed: {0}")]
    Thread(String),
}

#[derive(Debug, Clone)]
pub struct ReplayOptions {
    pub path: PathBuf,
    /// × real time.
    pub rate: f64,
    pub looped: bool,
    pub from: Option<TimeArg>,
    pub to: Option<TimeArg>,
    /// Publish under this prefix instead of the recorded one.
    pub prefix: Option<String>,
    pub with_annotations: bool,
    /// Stop after this many passes (with `looped`; `None`: until stopped).
    pub max_passes: Option<u64>,
}

#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct ReplaySummary {
    pub passes: u64,
    pub published: BTreeMap<String, u64>,
    pub damage: Option<String>,
}

struct Outgoing {
    key: String,
    data: Vec<u8>,
}

/// Sets `acquired_unix_ns` to now in a state or imu message.
fn restamp(data: &[u8], now_ns: u64) -> Vec<u8> {
    match serde_json::from_slice::<serde_json::Value>(data) {
        Ok(mut v) => {
            if let Some(x) = v.get_mut("acquired_unix_ns") {
                *x = serde_json::Value::from(now_ns);
            }
            serde_json::to_vec(&v).unwrap_or_else(|_| data.to_vec())
        }
        Err(_) => data.to_vec(),
    }
}

/// Replays until the file (or the last pass) ends or `stop` is set.
pub async fn replay(
    session: &zenoh::Session,
    opts: &ReplayOptions,
    stop: Arc<AtomicBool>,
) -> Result<ReplaySummary, ReplayError> {
    if !(opts.rate > 0.0 && opts.rate.is_finite()) {
        return Err(ReplayError::Input(
            "--rate must be a positive number".into(),
        ));
    }
    // The file is read once; every pass walks it in memory.
    let bytes = read_file(&opts.path)?;
    let name = opts.path.display().to_string();
    // The time window per vehicle, in onboard stamps.
    let loaded = load_bytes(&name, &bytes)?;
    let mut ranges: HashMap<String, (u64, u64)> = HashMap::new();
    for (vid, v) in &loaded.vehicles {
        let window = TimeBase::of(v)
            .window(opts.from, opts.to)
            .map_err(ReplayError::Input)?;
        ranges.insert(vid.clone(), window);
    }
    let prefixes: Vec<(String, (String, u64))> = loaded
        .vehicles
        .iter()
        .map(|(v, d)| {
            (
                v.clone(),
                (opts.prefix.clone().unwrap_or(d.prefix.clone()), d.run_id()),
            )
        })
        .collect();
    let damage = loaded.facts.damage.clone();
    drop(loaded);
    let zerr = |e: zenoh::Error| ReplayError::Zenoh(e.to_string());
    let mut tokens = Vec::new();
    for (v, (p, run)) in &prefixes {
        tokens.push(
            session
                .liveliness()
                .declare_token(shared::keys::VehicleKeys::new(p, v).alive(*run))
                .await
                .map_err(zerr)?,
        );
    }
    let (tx, mut rx) = tokio::sync::mpsc::channel::<Outgoing>(4096);
    let reader_opts = opts.clone();
    let reader_stop = stop.clone();
    let reader = std::thread::Builder::new()
        .name("replay-reader".into())
        .spawn(move || -> Result<u64, RecordingError> {
            let mut passes = 0;
            loop {
                let start = Instant::now();
                let mut t0: Option<u64> = None;
                scan_pass(
                    &name,
                    &bytes,
                    &reader_opts,
                    &ranges,
                    &reader_stop,
                    |log_time_ns, key, topic, data| {
                        let t0 = *t0.get_or_insert(log_time_ns);
                        let due = Duration::from_secs_f64(
                            log_time_ns.saturating_sub(t0) as f64 * 1e-9 / reader_opts.rate,
                        );
                        let now = start.elapsed();
                        if due > now {
                            std::thread::sleep(due - now);
                        }
                        let data = match topic {
                            Topic::State | Topic::Imu => {
                                restamp(data, onboard::telemetry::unix_ns())
                            }
                            _ => data.to_vec(),
                        };
                        tx.blocking_send(Outgoing { key, data }).is_ok()
                    },
                )?;
                passes += 1;
                let more = reader_opts.looped
                    && reader_opts.max_passes.is_none_or(|m| passes < m)
                    && !reader_stop.load(Ordering::Relaxed);
                if !more {
                    return Ok(passes);
                }
            }
        })
        .map_err(|e| ReplayError::Thread(e.to_string()))?;
    let mut publishers: HashMap<String, zenoh::pubsub::Publisher<'static>> = HashMap::new();
    let mut published: BTreeMap<String, u64> = BTreeMap::new();
    while let Some(m) = rx.recv().await {
        if !publishers.contains_key(&m.key) {
            let p = session
                .declare_publisher(m.key.clone())
                .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .await
                .map_err(zerr)?;
            publishers.insert(m.key.clone(), p);
        }
        if let Some(p) = publishers.get(&m.key) {
            p.put(m.data).await.map_err(zerr)?;
            *published.entry(m.key).or_insert(0) += 1;
        }
    }
    let passes = reader
        .join()
        .map_err(|_| ReplayError::Thread("panicked".into()))??;
    drop(tokens);
    Ok(ReplaySummary {
        passes,
        published,
        damage,
    })
}

/// One pass over the file: the messages inside the window, in file order.
fn scan_pass(
    name: &str,
    bytes: &[u8],
    opts: &ReplayOptions,
    ranges: &HashMap<String, (u64, u64)>,
    stop: &AtomicBool,
    mut send: impl FnMut(u64, String, Topic, &[u8]) -> bool,
) -> Result<(), RecordingError> {
    scan_bytes(name, bytes, &mut |m| {
        if stop.load(Ordering::Relaxed) {
            return false;
        }
        let Some((prefix, vehicle, topic)) = split_key(m.key) else {
            return true;
        };
        // What the recorder wrote about the link is not the vehicle's to publish again.
        if !topic.from_network() || (topic == Topic::Annotation && !opts.with_annotations) {
            return true;
        }
        let (from, to) = ranges.get(vehicle).copied().unwrap_or((0, u64::MAX));
        if m.publish_time_ns < from || m.publish_time_ns > to {
            return true;
        }
        let key = match &opts.prefix {
            Some(p) => shared::keys::VehicleKeys::new(p, vehicle).topic(topic),
            None => format!("{prefix}/{vehicle}/{}", topic.name()),
        };
        send(m.log_time_ns, key, topic, m.data)
    })?;
    Ok(())
}
