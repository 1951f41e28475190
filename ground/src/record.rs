//! `ground record`: subscribes to one vehicle or all, records every message to MCAP, detects
//! GPS-outage and link-loss windows, streams to Rerun and prints a live status line.

use crate::viz::{ViewerTarget, Viz, VizError};
use shared::keys::{VehicleKeys, alive_subscription, parse_key, subscription};
use shared::mcap_out::{McapOut, McapOutError};
use shared::messages::{
    AnnotationKind, AnnotationMsg, EventMsg, GpsMsg, Header, ReferenceMsg, StateMsg, Topic,
};
use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error(transparent)]
    Mcap(#[from] McapOutError),
    #[error(transparent)]
    Viz(#[from] VizError),
    #[error("zenoh: {0}")]
    Zenoh(String),
}

/// What to record.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    pub prefix: String,
    /// `None`: every vehicle.
    pub vehicle: Option<String>,
    pub mcap: PathBuf,
    pub rrd: Option<PathBuf>,
    pub viewer: ViewerTarget,
    /// Print the live status line.
    pub status: bool,
}

/// Per-vehicle tracking: GPS windows, link loss, sequence numbers, latency.
#[derive(Debug, Default)]
struct Track {
    gps_valid: Option<bool>,
    outage_start_ns: Option<u64>,
    link_lost_at_ns: Option<u64>,
    last_stamp_ns: u64,
    last_seq: HashMap<Topic, u64>,
    annotation_seq: u64,
    estimator: Option<String>,
    gps_status: String,
    dropped: u64,
    config_written: bool,
    utc_written: bool,
    /// The vehicle announced the end of its run: losing its liveliness then is not link loss.
    finished: bool,
}

/// Counts and figures at the end of a recording.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RecordSummary {
    pub messages: BTreeMap<String, u64>,
    pub annotations: Vec<AnnotationMsg>,
    pub latency_p50_ms: Option<f64>,
    pub latency_p99_ms: Option<f64>,
    pub sequence_gaps: u64,
    pub onboard_dropped: u64,
    pub duration_s: f64,
}

/// The recorder: everything but the network.
pub struct Recorder {
    prefix: String,
    mcap: McapOut,
    viz: Option<Viz>,
    tracks: HashMap<String, Track>,
    latencies_ms: Vec<f64>,
    /// (vehicle, window).
    annotations: Vec<(String, AnnotationMsg)>,
    sequence_gaps: u64,
    next_annotation_id: u64,
    started: Instant,
    last_status: Instant,
    status_count: u64,
    status: bool,
    status_every: Duration,
}

fn unix_ns() -> u64 {
    onboard::telemetry::unix_ns()
}

impl Recorder {
    pub fn new(opts: &RecordOptions) -> Result<Self, RecordError> {
        let mut mcap = McapOut::create(&opts.mcap, crate::WRITER)?;
        let mut meta = BTreeMap::new();
        meta.insert("software_version".into(), env!("CARGO_PKG_VERSION").into());
        meta.insert("start_unix_ns".into(), unix_ns().to_string());
        meta.insert("prefix".into(), opts.prefix.clone());
        meta.insert(
            "vehicle".into(),
            opts.vehicle.clone().unwrap_or_else(|| "all".into()),
        );
        mcap.metadata("recording", meta)?;
        mcap.flush()?;
        let viz = Viz::open("spinatt", &opts.viewer, opts.rrd.as_deref())?;
        Ok(Self {
            prefix: opts.prefix.clone(),
            mcap,
            viz,
            tracks: HashMap::new(),
            latencies_ms: Vec::new(),
            annotations: Vec::new(),
            sequence_gaps: 0,
            next_annotation_id: 1,
            started: Instant::now(),
            last_status: Instant::now(),
            status_count: 0,
            status: opts.status,
            status_every: {
                use std::io::IsTerminal as _;
                Duration::from_secs(if std::io::stderr().is_terminal() {
                    1
                } else {
                    10
                })
            },
        })
    }

    fn annotate(
        &mut self,
        vehicle: &str,
        kind: AnnotationKind,
        start_ns: u64,
        end_ns: u64,
        label: String,
    ) -> Result<(), RecordError> {
        let track = self.tracks.entry(vehicle.to_string()).or_default();
        let a = AnnotationMsg {
            stamp_ns: end_ns,
            seq: track.annotation_seq,
            id: self.next_annotation_id,
            start_ns,
            end_ns,
            kind,
            label,
            note: String::new(),
        };
        track.annotation_seq += 1;
        self.next_annotation_id += 1;
        let key = VehicleKeys::new(&self.prefix, vehicle).topic(Topic::Annotation);
        let data = serde_json::to_vec(&a).unwrap_or_default();
        self.mcap
            .write(&key, Topic::Annotation, a.seq, unix_ns(), a.stamp_ns, &data)?;
        if let Some(viz) = self.viz.as_mut() {
            viz.annotation(vehicle, &a, unix_ns())?;
        }
        self.annotations.push((vehicle.to_string(), a));
        Ok(())
    }

    /// Liveliness of a vehicle changed. A loss opens a link-loss window that the vehicle's
    /// return closes (messages still queued from before the loss do not); a loss after the
    /// vehicle announced the end of its run is no link loss.
    pub fn liveliness(&mut self, vehicle: &str, alive: bool) -> Result<(), RecordError> {
        let track = self.tracks.entry(vehicle.to_string()).or_default();
        if !alive {
            if track.link_lost_at_ns.is_none() && !track.finished {
                track.link_lost_at_ns = Some(track.last_stamp_ns);
            }
        } else if let Some(start) = track.link_lost_at_ns.take() {
            let end = track.last_stamp_ns.max(start);
            self.annotate(
                vehicle,
                AnnotationKind::LinkLoss,
                start,
                end,
                "liveliness lost".into(),
            )?;
        }
        Ok(())
    }

    /// One message from the network.
    pub fn message(
        &mut self,
        key: &str,
        payload: &[u8],
        receive_unix_ns: u64,
    ) -> Result<(), RecordError> {
        let Some((vehicle, topic_name)) = parse_key(&self.prefix, key) else {
            return Ok(());
        };
        let Some(topic) = Topic::from_name(topic_name) else {
            return Ok(());
        };
        let vehicle = vehicle.to_string();
        let header: Option<Header> = serde_json::from_slice(payload).ok();
        let (stamp, seq) = header.map(|h| (h.stamp_ns, h.seq)).unwrap_or((0, 0));
        self.mcap
            .write(key, topic, seq, receive_unix_ns, stamp, payload)?;
        self.status_count += 1;
        // The end of a run also ends the vehicle's liveliness: that is no link loss, whichever
        // of the two arrives first.
        let event = if topic == Topic::Event {
            serde_json::from_slice::<EventMsg>(payload).ok()
        } else {
            None
        };
        let finished = event
            .as_ref()
            .is_some_and(|m| m.kind == shared::messages::EventKind::Finished);
        // Sequence gaps are link loss (never a GPS outage).
        let mut gap = None;
        {
            let track = self.tracks.entry(vehicle.clone()).or_default();
            if finished {
                track.finished = true;
                track.link_lost_at_ns = None;
            }
            if let Some(last) = track.last_seq.insert(topic, seq)
                && seq > last + 1
            {
                gap = Some((track.last_stamp_ns, stamp, seq - last - 1));
            }
            track.last_stamp_ns = track.last_stamp_ns.max(stamp);
        }
        if let Some((start, end, lost)) = gap {
            self.sequence_gaps += lost;
            self.annotate(
                &vehicle,
                AnnotationKind::LinkLoss,
                start,
                end,
                format!("{lost} {topic_name} messages lost"),
            )?;
        }
        match topic {
            Topic::State => {
                if let Ok(m) = serde_json::from_slice::<StateMsg>(payload) {
                    if m.acquired_unix_ns > 0 && receive_unix_ns >= m.acquired_unix_ns {
                        self.latencies_ms
                            .push((receive_unix_ns - m.acquired_unix_ns) as f64 * 1e-6);
                    }
                    let track = self.tracks.entry(vehicle.clone()).or_default();
                    track.estimator = Some(m.estimator.clone());
                    track.dropped = m.dropped;
                    track.gps_status = format!("{:?}", m.gps).to_lowercase();
                    if let Some(viz) = self.viz.as_mut() {
                        viz.state(&vehicle, &m, receive_unix_ns)?;
                    }
                }
            }
            Topic::Reference => {
                if let Ok(m) = serde_json::from_slice::<ReferenceMsg>(payload)
                    && let Some(viz) = self.viz.as_mut()
                {
                    viz.reference(&vehicle, &m, receive_unix_ns)?;
                }
            }
            Topic::Gps => {
                if let Ok(m) = serde_json::from_slice::<GpsMsg>(payload) {
                    let track = self.tracks.entry(vehicle.clone()).or_default();
                    let was = track.gps_valid.replace(m.valid);
                    match (was, m.valid) {
                        (Some(true), false) => track.outage_start_ns = Some(m.stamp_ns),
                        (_, true) => {
                            if let Some(start) = track.outage_start_ns.take() {
                                self.annotate(
                                    &vehicle,
                                    AnnotationKind::GpsOutage,
                                    start,
                                    m.stamp_ns,
                                    "GPS outage".into(),
                                )?;
                            }
                        }
                        _ => {}
                    }
                }
            }
            Topic::Event => {
                if let (Some(m), Some(viz)) = (event.as_ref(), self.viz.as_mut()) {
                    viz.event(&vehicle, m, receive_unix_ns)?;
                }
            }
            Topic::Config => {
                let track = self.tracks.entry(vehicle.clone()).or_default();
                let config = serde_json::from_slice::<shared::messages::ConfigMsg>(payload).ok();
                // UTC of the vehicle's clock, once GPS time gave it.
                if let Some(utc) = config.as_ref().and_then(|c| c.utc_at_stamp0_unix_ns)
                    && !track.utc_written
                {
                    track.utc_written = true;
                    let mut meta = BTreeMap::new();
                    meta.insert("utc_at_stamp0_unix_ns".into(), utc.to_string());
                    meta.insert("utc_at_stamp0".into(), shared::time::format_utc(utc));
                    self.mcap
                        .metadata(&format!("vehicle/{vehicle}/utc"), meta)?;
                }
                let track = self.tracks.entry(vehicle.clone()).or_default();
                if !track.config_written
                    && let Some(m) = config
                {
                    track.config_written = true;
                    let mut meta = BTreeMap::new();
                    meta.insert("vehicle".into(), m.vehicle.clone());
                    meta.insert("estimator".into(), m.estimator.clone());
                    meta.insert("source".into(), m.source.clone());
                    meta.insert(
                        "onboard_software_version".into(),
                        m.software_version.clone(),
                    );
                    meta.insert("estimator_config_toml".into(), m.config_toml.clone());
                    self.mcap.metadata(&format!("vehicle/{vehicle}"), meta)?;
                }
            }
            Topic::Imu | Topic::Annotation => {}
        }
        if self.status && self.last_status.elapsed() >= self.status_every {
            self.print_status();
        }
        Ok(())
    }

    fn latency_percentiles(&self) -> (Option<f64>, Option<f64>) {
        if self.latencies_ms.is_empty() {
            return (None, None);
        }
        let mut v = self.latencies_ms.clone();
        v.sort_by(f64::total_cmp);
        let p = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
        (Some(p(0.5)), Some(p(0.99)))
    }

    fn print_status(&mut self) {
        let dt = self.last_status.elapsed().as_secs_f64();
        let rate = self.status_count as f64 / dt.max(1e-9);
        let (p50, p99) = self.latency_percentiles();
        let vehicles: Vec<String> = self
            .tracks
            .iter()
            .map(|(v, t)| {
                format!(
                    "{v}: {} gps={} dropped={}",
                    t.estimator.as_deref().unwrap_or("?"),
                    if t.gps_status.is_empty() {
                        "?"
                    } else {
                        &t.gps_status
                    },
                    t.dropped
                )
            })
            .collect();
        let line = format!(
            "{:>7.0} msg/s  latency p50 {:>6.2} ms p99 {:>6.2} ms  gaps {}  {}",
            rate,
            p50.unwrap_or(f64::NAN),
            p99.unwrap_or(f64::NAN),
            self.sequence_gaps,
            vehicles.join("  ")
        );
        use std::io::IsTerminal as _;
        if std::io::stderr().is_terminal() {
            eprint!("\r{line}   ");
        } else {
            eprintln!("{line}");
        }
        self.status_count = 0;
        self.last_status = Instant::now();
    }

    /// Closes open windows, writes the summary and indexes, flushes the Rerun stream.
    pub fn finish(mut self) -> Result<RecordSummary, RecordError> {
        let open: Vec<(String, Option<u64>, Option<u64>, u64)> = self
            .tracks
            .iter()
            .map(|(v, t)| {
                (
                    v.clone(),
                    t.outage_start_ns,
                    t.link_lost_at_ns,
                    t.last_stamp_ns,
                )
            })
            .collect();
        for (v, outage, link, last) in open {
            if let Some(start) = outage {
                self.annotate(
                    &v,
                    AnnotationKind::GpsOutage,
                    start,
                    last.max(start),
                    "GPS outage (open at end of recording)".into(),
                )?;
            }
            if let Some(start) = link {
                self.annotate(
                    &v,
                    AnnotationKind::LinkLoss,
                    start,
                    last.max(start),
                    "liveliness lost (open at end of recording)".into(),
                )?;
            }
        }
        if self.status && {
            use std::io::IsTerminal as _;
            std::io::stderr().is_terminal()
        } {
            eprintln!();
        }
        let (p50, p99) = self.latency_percentiles();
        let onboard_dropped = self.tracks.values().map(|t| t.dropped).sum();
        if let Some(viz) = self.viz.as_mut() {
            viz.flush()?;
        }
        let messages = self.mcap.finish()?;
        Ok(RecordSummary {
            messages,
            annotations: self.annotations.into_iter().map(|(_, a)| a).collect(),
            latency_p50_ms: p50,
            latency_p99_ms: p99,
            sequence_gaps: self.sequence_gaps,
            onboard_dropped,
            duration_s: self.started.elapsed().as_secs_f64(),
        })
    }
}

/// Subscribes and records until `stop` resolves (Ctrl-C, SIGTERM, or the caller's condition).
pub async fn record(
    session: &zenoh::Session,
    opts: &RecordOptions,
    recorder: Recorder,
    stop: impl std::future::Future<Output = ()>,
) -> Result<RecordSummary, RecordError> {
    let zerr = |e: zenoh::Error| RecordError::Zenoh(e.to_string());
    let mut recorder = recorder;
    let data = session
        .declare_subscriber(subscription(&opts.prefix, opts.vehicle.as_deref()))
        .await
        .map_err(zerr)?;
    let alive = session
        .liveliness()
        .declare_subscriber(alive_subscription(&opts.prefix, opts.vehicle.as_deref()))
        .history(true)
        .await
        .map_err(zerr)?;
    tokio::pin!(stop);
    let mut flush = tokio::time::interval(Duration::from_millis(500));
    loop {
        tokio::select! {
            _ = &mut stop => break,
            s = data.recv_async() => {
                let Ok(sample) = s else { break };
                let payload = sample.payload().to_bytes();
                recorder.message(sample.key_expr().as_str(), &payload, unix_ns())?;
            }
            s = alive.recv_async() => {
                let Ok(sample) = s else { break };
                if let Some((vehicle, _)) = parse_key(&opts.prefix, sample.key_expr().as_str()) {
                    let is_alive = sample.kind() == zenoh::sample::SampleKind::Put;
                    recorder.liveliness(vehicle, is_alive)?;
                }
            }
            _ = flush.tick() => recorder.mcap.flush()?,
        }
    }
    // Drain what already arrived.
    while let Ok(Some(sample)) = data.try_recv() {
        let payload = sample.payload().to_bytes();
        recorder.message(sample.key_expr().as_str(), &payload, unix_ns())?;
    }
    recorder.finish()
}
