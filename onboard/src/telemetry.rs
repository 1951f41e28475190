//! `onboard run`: acquisition, estimation and publishing as three stages.
//!
//! - acquisition: one thread per source (replayed sources paced to real time × speed, devices
//!   at their own pace, reopened when they fail), merged onto the onboard clock by the
//!   acquisition thread ([`crate::source::merge`]), into a bounded channel;
//! - estimation (its own thread): `step` per sample, then builds messages and hands them to the
//!   network side with `try_send` on a bounded channel — it never waits; a full queue drops the
//!   message and counts it (`dropped` in every `state` message);
//! - publishing (async, zenoh): one publisher per key, JSON encoding, a liveliness token; the
//!   time from a sample's bytes arriving to its state being put is measured;
//! - live parameters: a queryable on `<prefix>/<vehicle>/param/**` hands each request to the
//!   estimation thread through a bounded channel; that thread answers it between two steps
//!   (a change is validated, taken by the estimator or refused, published as an event and a new
//!   `config` message) and the answer goes back to the query.

use crate::calibration::Calibrator;
use crate::config::ConfigFile;
use crate::config::EstimatorConfig;
use crate::csvio::Row;
use crate::estimator::{DynamicMode, Estimate, GpsAiding};
use crate::math::euler_zyx;
use crate::source::merge::{Acquired, MergeOptions, MergeSummary, Merger};
use crate::source::{SourceContext, SourceCounters, SourceSpec, SourceSummary};
use shared::keys::VehicleKeys;
use shared::messages::{
    ConfigMsg, EventKind, EventMsg, GpsMsg, GpsReceiverMsg, ImuMsg, Mode, RbfStatusMsg,
    ReferenceMsg, Severity, StateMsg, Topic,
};
use shared::stats::{LatencyHistogram, LatencySummary};
use shared::{GpsEpoch, SensorSample};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("{0}")]
    Sources(String),
    #[error(transparent)]
    Source(#[from] crate::source::SourceError),
    #[error(transparent)]
    Build(#[from] crate::BuildError),
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("a pipeline thread failed: {0}")]
    Thread(String),
    #[error("black box: {0}")]
    BlackBox(String),
}

/// Wall-clock time, ns since the UNIX epoch.
pub fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// What `onboard run` does.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// This run's id (in every message and the liveliness token): `shared::keys::new_run_id`.
    pub run_id: u64,
    pub sources: Vec<SourceSpec>,
    /// IMU rate of a simulated source, Hz.
    pub imu_rate_hz: Option<f64>,
    /// Stop after this much onboard time, s.
    pub max_seconds: Option<f64>,
    pub vehicle: String,
    pub estimator: String,
    pub cfg: EstimatorConfig,
    pub calibrator: Calibrator,
    /// Real time × speed; `None`: as fast as possible.
    pub speed: Option<f64>,
    /// Publish every n-th IMU sample.
    pub imu_decimation: u32,
    /// Publish every n-th state.
    pub state_decimation: u32,
    /// Capacity of the estimator → publisher queue (messages).
    pub queue: usize,
    /// Recovery across link drops.
    pub link: LinkOptions,
    /// The onboard black box: everything published, also written to MCAP here.
    pub black_box: Option<BlackBoxOptions>,
}

/// How the publishers bridge a link drop: each keeps its last `cache_s` seconds of messages
/// (zenoh-ext `AdvancedPublisher` cache) for the ground's `AdvancedSubscriber` to recover,
/// and announces its last sequence number every `heartbeat` so a loss at the end is seen too.
#[derive(Debug, Clone)]
pub struct LinkOptions {
    /// Seconds of each key's messages kept for recovery.
    pub cache_s: f64,
    /// The IMU rate the IMU and state caches are sized for when the source does not say
    /// (a device): messages per second before decimation.
    pub nominal_imu_rate_hz: f64,
    pub heartbeat: std::time::Duration,
    /// At the end, wait up to this long for a subscriber to match again (a link still down),
    /// so that it can recover the end of the run from the cache.
    pub linger_s: f64,
}

impl Default for LinkOptions {
    fn default() -> Self {
        Self {
            cache_s: 15.0,
            nominal_imu_rate_hz: 2000.0,
            heartbeat: std::time::Duration::from_millis(500),
            linger_s: 5.0,
        }
    }
}

/// `onboard run --log FILE.mcap [--log-max-mb N]`.
#[derive(Debug, Clone)]
pub struct BlackBoxOptions {
    pub path: std::path::PathBuf,
    /// Start a new file (`FILE.1.mcap`, `FILE.2.mcap`, …) once one reaches this size.
    pub max_bytes: Option<u64>,
}

impl LinkOptions {
    /// Messages kept per key: `cache_s` × the key's rate (at least 64).
    pub fn cache_samples(&self, topic: Topic, opts: &RunOptions) -> usize {
        let imu_hz = opts.imu_rate_hz.unwrap_or(self.nominal_imu_rate_hz);
        let rate_hz = match topic {
            Topic::Imu => imu_hz / f64::from(opts.imu_decimation.max(1)),
            Topic::State | Topic::Reference => imu_hz / f64::from(opts.state_decimation.max(1)),
            Topic::Gps => 20.0,
            _ => 10.0,
        };
        ((rate_hz * self.cache_s).ceil() as usize).max(64)
    }
}

impl RunOptions {
    /// The sources as one text (`mavlink:… + ubx:…`).
    pub fn source_text(&self) -> String {
        self.sources
            .iter()
            .map(|s| s.to_string())
            .collect::<Vec<_>>()
            .join(" + ")
    }
}

/// Counts at the end of a run.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RunSummary {
    pub run_id: u64,
    pub samples: u64,
    pub published: std::collections::BTreeMap<String, u64>,
    pub dropped: u64,
    pub rejected: u64,
    /// Per source: bytes, frames, discarded bytes, checksum failures, reopenings.
    pub sources: Vec<SourceSummary>,
    /// The onboard clock: gaps, rate, jumps, silences, GPS epochs carried, UTC.
    pub acquisition: MergeSummary,
    /// From a sample's bytes arriving to its state having been put on the network.
    pub publish_latency: LatencySummary,
    /// States republished as stale while the IMU was silent.
    pub stale_states: u64,
    /// Per topic: messages put while no subscriber matched (nobody acknowledged them; they
    /// stay in the recovery cache, and in the black box).
    pub unmatched: std::collections::BTreeMap<String, u64>,
    /// Per topic: the recovery cache's size, messages.
    pub link_cache: std::collections::BTreeMap<String, usize>,
    /// The black box files written, in order.
    pub black_box: Vec<String>,
}

/// One message on its way to the network.
#[derive(Debug)]
pub enum Outgoing {
    /// A state and the host monotonic time its sample's bytes arrived (0: a stale state).
    State(Box<StateMsg>, u64),
    Imu(ImuMsg),
    Gps(GpsMsg),
    Reference(ReferenceMsg),
    Event(EventMsg),
    Config(Box<ConfigMsg>),
}

impl Outgoing {
    pub fn topic(&self) -> Topic {
        match self {
            Outgoing::State(..) => Topic::State,
            Outgoing::Imu(_) => Topic::Imu,
            Outgoing::Gps(_) => Topic::Gps,
            Outgoing::Reference(_) => Topic::Reference,
            Outgoing::Event(_) => Topic::Event,
            Outgoing::Config(_) => Topic::Config,
        }
    }
    /// (stamp_ns, seq).
    pub fn stamp_seq(&self) -> (u64, u64) {
        match self {
            Outgoing::State(m, _) => (m.stamp_ns, m.seq),
            Outgoing::Imu(m) => (m.stamp_ns, m.seq),
            Outgoing::Gps(m) => (m.stamp_ns, m.seq),
            Outgoing::Reference(m) => (m.stamp_ns, m.seq),
            Outgoing::Event(m) => (m.stamp_ns, m.seq),
            Outgoing::Config(m) => (m.stamp_ns, m.seq),
        }
    }
    pub fn to_json(&self) -> Vec<u8> {
        let r = match self {
            Outgoing::State(m, _) => serde_json::to_vec(m),
            Outgoing::Imu(m) => serde_json::to_vec(m),
            Outgoing::Gps(m) => serde_json::to_vec(m),
            Outgoing::Reference(m) => serde_json::to_vec(m),
            Outgoing::Event(m) => serde_json::to_vec(m),
            Outgoing::Config(m) => serde_json::to_vec(m),
        };
        r.unwrap_or_default()
    }
}

fn mode(m: DynamicMode) -> Mode {
    match m {
        DynamicMode::Low => Mode::Low,
        DynamicMode::High => Mode::High,
    }
}

fn gps_aiding(g: GpsAiding) -> shared::messages::GpsAiding {
    match g {
        GpsAiding::None => shared::messages::GpsAiding::None,
        GpsAiding::Normal => shared::messages::GpsAiding::Normal,
        GpsAiding::Outage => shared::messages::GpsAiding::Outage,
    }
}

fn q_array(q: &crate::math::Quat) -> [f64; 4] {
    let q = q.quaternion();
    [q.w, q.i, q.j, q.k]
}

/// Builds the `state` message of an estimate.
pub fn state_msg(
    e: &Estimate,
    run_id: u64,
    seq: u64,
    acquired_unix_ns: u64,
    estimator: &str,
    dropped: u64,
    rejected: u64,
) -> StateMsg {
    let d = e.euler_rad.map(f64::to_degrees);
    StateMsg {
        stamp_ns: e.stamp_ns,
        seq,
        run_id,
        acquired_unix_ns,
        estimator: estimator.to_string(),
        q_ned_from_body: q_array(&e.q_ned_from_body),
        roll_deg: d.x,
        pitch_deg: d.y,
        yaw_deg: d.z,
        gyro_bias_deg_s: e.gyro_bias_rad_s.map(f64::to_degrees).into(),
        acc_bias_body_m_s2: e.acc_bias_body_m_s2.into(),
        p_diag: e.p_diag,
        mode: mode(e.mode),
        mu: e.mu,
        measurement: e.measurement.name().into(),
        residual: e.residual,
        residual_var: e.residual_var,
        nis: e.nis,
        dof: u32::from(e.dof),
        nis_dof: e.nis_dof,
        earlier_updates: e
            .earlier
            .iter()
            .filter(|u| u.kind != crate::estimator::MeasurementKind::None)
            .map(|u| shared::messages::UpdateNisMsg {
                measurement: u.kind.name().into(),
                dof: u32::from(u.dof),
                nis_dof: u.nis_dof,
            })
            .collect(),
        attitude_sigma_deg: e.attitude_sigma_rad.map(f64::to_degrees),
        mag_disturbed: e.mag_disturbed,
        mag_magnet_removed: e.mag_magnet_removed,
        mag_offset_removed: e.mag_offset_removed,
        mag_delay_ms: e.mag_delay_s * 1e3,
        gps: gps_aiding(e.gps),
        rbf: RbfStatusMsg {
            trained: e.rbf.trained,
            useful: e.rbf.useful,
            centres: e.rbf.centres as u32,
            training_mse: e.rbf.training_mse,
            validation_mse: e.rbf.validation_mse,
            window_len: e.rbf.window_len as u32,
            last_training_stamp_ns: e.rbf.last_training_stamp_ns,
        },
        dropped,
        rejected,
        stale: false,
    }
}

/// The events of a field learned on the body being taken out of the magnetometer's, or no
/// longer, between the estimates `prev` and `e` (`stats` holds what was learned). The offset
/// is not said to go while a magnet takes over: the magnet's fit holds it.
fn field_events(
    prev: &Estimate,
    e: &Estimate,
    stats: &crate::estimator::EstimatorStats,
) -> Vec<(Severity, String)> {
    let ut = |nt: Option<[i64; 3]>| {
        nt.map_or(String::new(), |b| {
            let b = b.map(|v| v as f64 * 1e-3);
            format!(" ({:.2}, {:.2}, {:.2}) µT", b[0], b[1], b[2])
        })
    };
    let mut events = Vec::new();
    if e.mag_magnet_removed != prev.mag_magnet_removed {
        events.push(if e.mag_magnet_removed {
            (
                Severity::Warn,
                format!(
                    "magnet on the body learned{}: taken out of the field",
                    ut(stats.mag_hard_iron_nt)
                ),
            )
        } else {
            (
                Severity::Info,
                "magnet on the body no longer taken out (the field left its sphere)".to_string(),
            )
        });
    }
    if e.mag_offset_removed != prev.mag_offset_removed {
        if e.mag_offset_removed {
            events.push((
                Severity::Info,
                format!(
                    "magnetometer offset learned{}: taken out of the field",
                    ut(stats.mag_offset_nt)
                ),
            ));
        } else if !e.mag_magnet_removed {
            events.push((
                Severity::Info,
                "magnetometer offset no longer taken out (the field is not a sphere around it)"
                    .to_string(),
            ));
        }
    }
    events
}

/// A warning when a steady disturbance became the new magnetic field between the stats `prev`
/// and `now` (the heading is kept from the gyro; the field's turn decays into the heading).
fn new_field_event(
    prev: &crate::estimator::EstimatorStats,
    now: &crate::estimator::EstimatorStats,
) -> Option<String> {
    (now.mag_new_fields > prev.mag_new_fields).then(|| {
        format!(
            "magnetic field changed and stayed: taken as the new field ({} so far), its \
             direction from the heading the gyro held",
            now.mag_new_fields
        )
    })
}

/// Courses not used between two warnings: the first disagreement warns at once, a run of them
/// once a minute at the course's 1 Hz.
const COURSE_WARN_EVERY: u64 = 60;

/// A warning when the GPS course starts disagreeing with the heading (`warned`: the count of
/// disagreements at the last warning, updated).
fn course_event(stats: &crate::estimator::EstimatorStats, warned: &mut u64) -> Option<String> {
    let n = stats.course_disagreed;
    if n == 0 || (*warned > 0 && n < *warned + COURSE_WARN_EVERY) {
        return None;
    }
    *warned = n;
    Some(format!(
        "GPS course disagrees with the spin axis' heading beyond the gate: not used ({n} so far, \
         {} used); does the spin axis point along the travel? ([course] mount_yaw_deg, enabled)",
        stats.course_updates
    ))
}

/// Per-topic sequence counters.
#[derive(Debug, Default)]
struct Seqs([u64; 9]);

impl Seqs {
    fn next(&mut self, t: Topic) -> u64 {
        let i = Topic::ALL.iter().position(|x| *x == t).unwrap_or(0);
        let s = self.0[i];
        self.0[i] += 1;
        s
    }
}

/// The estimation stage: turns samples into messages.
struct Stage {
    opts: RunOptions,
    source_text: String,
    seqs: Seqs,
    last: Option<Estimate>,
    /// `dropped` and `rejected` of the last state.
    last_counts: (u64, u64),
    last_stats: crate::estimator::EstimatorStats,
    /// Disagreeing courses at the last course warning.
    course_warned: u64,
    last_config_ns: Option<u64>,
    utc_at_stamp0_unix_ns: Option<i64>,
    last_stamp_ns: u64,
}

impl Stage {
    fn new(opts: RunOptions) -> Self {
        Self {
            source_text: opts.source_text(),
            opts,
            seqs: Seqs::default(),
            last: None,
            last_counts: (0, 0),
            last_stats: Default::default(),
            course_warned: 0,
            last_config_ns: None,
            utc_at_stamp0_unix_ns: None,
            last_stamp_ns: 0,
        }
    }

    fn event(
        &mut self,
        out: &mut Vec<Outgoing>,
        stamp_ns: u64,
        kind: EventKind,
        severity: Severity,
        text: String,
    ) {
        out.push(Outgoing::Event(EventMsg {
            stamp_ns,
            seq: self.seqs.next(Topic::Event),
            run_id: self.opts.run_id,
            kind,
            severity,
            text,
        }));
    }

    fn config(&mut self, stamp_ns: u64) -> Outgoing {
        self.last_config_ns = Some(stamp_ns);
        Outgoing::Config(Box::new(ConfigMsg {
            stamp_ns,
            seq: self.seqs.next(Topic::Config),
            run_id: self.opts.run_id,
            vehicle: self.opts.vehicle.clone(),
            estimator: self.opts.estimator.clone(),
            source: self.source_text.clone(),
            software_version: env!("CARGO_PKG_VERSION").into(),
            config_toml: self.opts.cfg.to_toml(),
            utc_at_stamp0_unix_ns: self.utc_at_stamp0_unix_ns,
        }))
    }

    /// What came from acquisition that is not a sample.
    fn acquired(&mut self, a: Acquired, out: &mut Vec<Outgoing>) -> bool {
        match a {
            Acquired::Event {
                stamp_ns,
                kind,
                severity,
                text,
            } => {
                self.event(out, stamp_ns, kind, severity, text);
            }
            Acquired::Utc {
                utc_at_stamp0_unix_ns,
                ..
            } => {
                self.utc_at_stamp0_unix_ns = Some(utc_at_stamp0_unix_ns);
                // Tell a recorder at once.
                let c = self.config(self.last_stamp_ns);
                out.push(c);
            }
            Acquired::Stale { stamp_ns } => {
                if let Some(e) = self.last {
                    let seq = self.seqs.next(Topic::State);
                    let (dropped, rejected) = self.last_counts;
                    let mut m = state_msg(
                        &e,
                        self.opts.run_id,
                        seq,
                        unix_ns(),
                        &self.opts.estimator,
                        dropped,
                        rejected,
                    );
                    m.stamp_ns = stamp_ns.max(e.stamp_ns);
                    m.stale = true;
                    out.push(Outgoing::State(Box::new(m), 0));
                    return true;
                }
            }
            Acquired::Row { .. } => {}
        }
        false
    }

    #[allow(clippy::too_many_arguments)]
    fn messages(
        &mut self,
        index: u64,
        acquired_unix_ns: u64,
        rx_mono_ns: u64,
        row: &Row,
        receiver: Option<&GpsReceiverMsg>,
        result: Result<Estimate, crate::estimator::RejectReason>,
        stats: crate::estimator::EstimatorStats,
        dropped: u64,
        out: &mut Vec<Outgoing>,
    ) {
        let s: &SensorSample = &row.sample;
        let stamp = s.imu.stamp_ns;
        self.last_stamp_ns = stamp;
        if self
            .last_config_ns
            .is_none_or(|t| stamp.saturating_sub(t) >= 5_000_000_000)
        {
            let c = self.config(stamp);
            out.push(c);
        }
        if index.is_multiple_of(self.opts.imu_decimation.max(1) as u64) {
            out.push(Outgoing::Imu(ImuMsg {
                stamp_ns: stamp,
                seq: self.seqs.next(Topic::Imu),
                run_id: self.opts.run_id,
                acquired_unix_ns,
                gyr_body_rad_s: s.imu.gyr_body_rad_s,
                acc_body_m_s2: s.imu.acc_body_m_s2,
                mag_body_ut: s.imu.mag_body_ut,
                decimation: self.opts.imu_decimation.max(1),
            }));
        }
        if let Some(epoch) = &s.gps {
            out.push(Outgoing::Gps(gps_msg(
                stamp,
                self.opts.run_id,
                self.seqs.next(Topic::Gps),
                epoch,
                receiver,
            )));
        }
        if let Some(q) = &row.ref_q_ned_from_body
            && index.is_multiple_of(self.opts.state_decimation.max(1) as u64)
        {
            let d = euler_zyx(q).map(f64::to_degrees);
            out.push(Outgoing::Reference(ReferenceMsg {
                stamp_ns: stamp,
                seq: self.seqs.next(Topic::Reference),
                run_id: self.opts.run_id,
                q_ned_from_body: q_array(q),
                roll_deg: d.x,
                pitch_deg: d.y,
                yaw_deg: d.z,
            }));
        }
        match result {
            Err(reason) => {
                self.event(
                    out,
                    stamp,
                    EventKind::RejectedSample,
                    Severity::Warn,
                    format!("sample rejected: {reason}"),
                );
            }
            Ok(e) => {
                if let Some(prev) = self.last {
                    if prev.gps != e.gps {
                        let (kind, sev, text) = match e.gps {
                            GpsAiding::Outage => (
                                EventKind::GpsLost,
                                Severity::Warn,
                                "GPS lost: no fix".to_string(),
                            ),
                            _ => (
                                EventKind::GpsRegained,
                                Severity::Info,
                                "GPS fix regained".to_string(),
                            ),
                        };
                        self.event(out, stamp, kind, sev, text);
                    }
                    if prev.mode != e.mode {
                        let text = format!(
                            "mode switch to {}-dynamic",
                            if e.mode == DynamicMode::High {
                                "high"
                            } else {
                                "low"
                            }
                        );
                        self.event(out, stamp, EventKind::ModeSwitch, Severity::Info, text);
                    }
                    for (severity, text) in field_events(&prev, &e, &stats) {
                        self.event(out, stamp, EventKind::MagField, severity, text);
                    }
                }
                if let Some(text) = course_event(&stats, &mut self.course_warned) {
                    self.event(out, stamp, EventKind::Course, Severity::Warn, text);
                }
                if let Some(text) = new_field_event(&self.last_stats, &stats) {
                    self.event(out, stamp, EventKind::MagField, Severity::Warn, text);
                }
                if stats.covariance_resets > self.last_stats.covariance_resets {
                    self.event(
                        out,
                        stamp,
                        EventKind::FilterReset,
                        Severity::Error,
                        "covariance reset to its initial value".into(),
                    );
                }
                if stats.rbf_trainings > self.last_stats.rbf_trainings {
                    let text = format!(
                        "RBF trained: {} centres, validation MSE {:.3e} (zero predictor {:.3e}){}",
                        e.rbf.centres,
                        e.rbf.validation_mse,
                        e.rbf.zero_mse,
                        if e.rbf.useful { "" } else { ", not used" }
                    );
                    self.event(out, stamp, EventKind::RbfTrained, Severity::Info, text);
                }
                if index.is_multiple_of(self.opts.state_decimation.max(1) as u64) {
                    let seq = self.seqs.next(Topic::State);
                    out.push(Outgoing::State(
                        Box::new(state_msg(
                            &e,
                            self.opts.run_id,
                            seq,
                            acquired_unix_ns,
                            &self.opts.estimator,
                            dropped,
                            stats.rejected(),
                        )),
                        rx_mono_ns,
                    ));
                }
                self.last_counts = (dropped, stats.rejected());
                self.last = Some(e);
            }
        }
        self.last_stats = stats;
    }
}

/// The `gps` message of an epoch.
pub fn gps_msg(
    stamp_ns: u64,
    run_id: u64,
    seq: u64,
    epoch: &GpsEpoch,
    receiver: Option<&GpsReceiverMsg>,
) -> GpsMsg {
    let (valid, fix) = match epoch {
        GpsEpoch::Fix(f) => (true, Some(f)),
        GpsEpoch::NoFix => (false, None),
    };
    GpsMsg {
        stamp_ns,
        seq,
        run_id,
        valid,
        lat_deg: fix.map(|f| f.lat_deg),
        lon_deg: fix.map(|f| f.lon_deg),
        alt_m: fix.map(|f| f.alt_m),
        vel_ned_m_s: fix.map(|f| f.vel_ned_m_s),
        receiver: receiver.cloned(),
    }
}

/// The sources of a run, started: deliveries flow into `tx`.
pub struct Acquisition {
    pub running: Vec<crate::source::Running>,
    pub merger: std::thread::JoinHandle<MergeSummary>,
}

/// Starts the sources and the acquisition thread; `Acquired` items come out of the returned
/// receiver until the sources end, `max_seconds` is reached, or `stop`.
pub fn start_acquisition(
    sources: &[SourceSpec],
    imu_rate_hz: Option<f64>,
    speed: Option<f64>,
    max_seconds: Option<f64>,
    stop: &Arc<AtomicBool>,
) -> Result<(Acquisition, std::sync::mpsc::Receiver<Acquired>), RunError> {
    let (imu_source, gps_source) =
        crate::source::spec::roles(sources).map_err(RunError::Sources)?;
    let (tx, rx) = std::sync::mpsc::sync_channel(4096);
    let mut running = Vec::new();
    for (i, spec) in sources.iter().enumerate() {
        let ctx = SourceContext {
            index: i,
            tx: tx.clone(),
            stop: stop.clone(),
            counters: Arc::new(SourceCounters::default()),
            speed,
        };
        running.push(crate::source::start(
            spec,
            ctx,
            imu_rate_hz,
            i == imu_source,
            Some(i) == gps_source,
        )?);
    }
    drop(tx);
    let merger = Merger::new(MergeOptions {
        names: sources.iter().map(|s| s.to_string()).collect(),
        imu_source,
        gps_source,
        replay: sources.iter().any(SourceSpec::is_replay),
        max_stamp_ns: max_seconds.map(shared::s_to_stamp),
    });
    let (acq_tx, acq_rx) = std::sync::mpsc::sync_channel::<Acquired>(4096);
    let merge_stop = stop.clone();
    let merger = std::thread::Builder::new()
        .name("acquisition".into())
        .spawn(move || crate::source::merge::run(merger, rx, acq_tx, merge_stop))
        .map_err(|e| RunError::Thread(e.to_string()))?;
    Ok((Acquisition { running, merger }, acq_rx))
}

impl Acquisition {
    /// Stops the sources, waits for them (a device blocked in a read gets up to a second),
    /// undoes what they changed on their devices; returns the counts.
    pub fn finish(self, stop: &AtomicBool) -> (MergeSummary, Vec<SourceSummary>) {
        stop.store(true, Ordering::Relaxed);
        let merge = self.merger.join().unwrap_or_default();
        let mut summaries = Vec::new();
        for mut r in self.running {
            if let Some(t) = r.thread.take() {
                let deadline = std::time::Instant::now() + Duration::from_secs(1);
                while !t.is_finished() && std::time::Instant::now() < deadline {
                    std::thread::sleep(Duration::from_millis(10));
                }
                if t.is_finished() {
                    let _ = t.join();
                }
            }
            if let Some(f) = r.on_end.take() {
                f();
            }
            summaries.push(r.counters.summary(&r.name));
        }
        (merge, summaries)
    }
}

/// Runs the onboard pipeline on `session` until the sources end, `max_seconds`, or `stop`.
pub async fn run_onboard(
    session: &zenoh::Session,
    prefix: &str,
    opts: RunOptions,
    stop: Arc<AtomicBool>,
) -> Result<RunSummary, RunError> {
    let keys = VehicleKeys::new(prefix, &opts.vehicle);
    let zerr = |e: zenoh::Error| RunError::Zenoh(e.to_string());
    let _token = session
        .liveliness()
        .declare_token(keys.alive(opts.run_id))
        .await
        .map_err(zerr)?;
    let mut publishers = Vec::new();
    let mut matched = Vec::new();
    let mut link_cache = std::collections::BTreeMap::new();
    for t in Topic::ONBOARD {
        use zenoh_ext::AdvancedPublisherBuilderExt as _;
        let samples = opts.link.cache_samples(t, &opts);
        link_cache.insert(t.name().to_string(), samples);
        let p = session
            .declare_publisher(keys.topic(t))
            .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .cache(zenoh_ext::CacheConfig::default().max_samples(samples))
            .sample_miss_detection(
                zenoh_ext::MissDetectionConfig::default().heartbeat(opts.link.heartbeat),
            )
            .publisher_detection()
            .await
            .map_err(zerr)?;
        let m = Arc::new(std::sync::atomic::AtomicBool::new(
            p.matching_status().await.map_err(zerr)?.matching(),
        ));
        let flag = m.clone();
        p.matching_listener()
            .callback(move |s| flag.store(s.matching(), Ordering::Relaxed))
            .background()
            .await
            .map_err(zerr)?;
        matched.push(m);
        publishers.push(p);
    }
    let mut black_box = match &opts.black_box {
        Some(b) => Some(BlackBox::create(b.clone())?),
        None => None,
    };
    let mut estimator = crate::build_estimator(&opts.estimator, &opts.cfg, opts.calibrator)?;
    let (acquisition, rx_acquired) = start_acquisition(
        &opts.sources,
        opts.imu_rate_hz,
        opts.speed,
        opts.max_seconds,
        &stop,
    )?;
    let (tx_out, mut rx_out) = tokio::sync::mpsc::channel::<Outgoing>(opts.queue.max(16));
    let (tx_param, rx_param) = std::sync::mpsc::sync_channel::<ParamRequest>(8);
    let queryable = session
        .declare_queryable(keys.params())
        .await
        .map_err(zerr)?;
    let param_server = tokio::spawn(serve_params(queryable, keys.clone(), tx_param));
    let dropped = Arc::new(AtomicU64::new(0));

    // Estimation.
    let est_dropped = dropped.clone();
    let est_opts = opts.clone();
    let estimation = std::thread::Builder::new()
        .name("estimator".into())
        .spawn(move || {
            let mut stage = Stage::new(est_opts);
            let mut out = Vec::with_capacity(16);
            let mut samples = 0u64;
            let mut rejected = 0u64;
            let mut stale = 0u64;
            let mut published: std::collections::BTreeMap<String, u64> = Default::default();
            let send =
                |out: &mut Vec<Outgoing>,
                 published: &mut std::collections::BTreeMap<String, u64>| {
                    for m in out.drain(..) {
                        let topic = m.topic().name();
                        match tx_out.try_send(m) {
                            Ok(()) => *published.entry(topic.to_string()).or_insert(0) += 1,
                            Err(_) => {
                                est_dropped.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                    }
                };
            while let Ok(a) = rx_acquired.recv() {
                match a {
                    Acquired::Row {
                        row,
                        receiver,
                        rx_mono_ns,
                        rx_unix_ns,
                    } => {
                        let result = estimator.step(&row.sample).copied();
                        let stats = estimator.stats();
                        rejected = stats.rejected();
                        stage.messages(
                            samples,
                            rx_unix_ns,
                            rx_mono_ns,
                            &row,
                            receiver.as_deref(),
                            result,
                            stats,
                            est_dropped.load(Ordering::Relaxed),
                            &mut out,
                        );
                        samples += 1;
                    }
                    other => {
                        if stage.acquired(other, &mut out) {
                            stale += 1;
                        }
                    }
                }
                // Between two steps: the parameter requests that came meanwhile.
                while let Ok(req) = rx_param.try_recv() {
                    answer_param(req, estimator.as_mut(), &mut stage, &mut out);
                }
                send(&mut out, &mut published);
            }
            drop(rx_param);
            let stamp = stage.last_stamp_ns;
            stage.event(
                &mut out,
                stamp,
                EventKind::Finished,
                Severity::Info,
                format!("run finished: {samples} samples"),
            );
            for m in out.drain(..) {
                let topic = m.topic().name();
                if tx_out.blocking_send(m).is_ok() {
                    *published.entry(topic.to_string()).or_insert(0) += 1;
                }
            }
            (samples, rejected, published, stale)
        })
        .map_err(|e| RunError::Thread(e.to_string()))?;

    // Publishing (and the black box: I/O stays on this side of the queue).
    let mut latency = LatencyHistogram::default();
    let mut unmatched = std::collections::BTreeMap::<String, u64>::new();
    while let Some(m) = rx_out.recv().await {
        let topic = m.topic();
        let i = Topic::ONBOARD.iter().position(|t| *t == topic).unwrap_or(0);
        let json = m.to_json();
        if let Some(b) = black_box.as_mut() {
            let (stamp_ns, seq) = m.stamp_seq();
            b.write(&keys.topic(topic), topic, seq, unix_ns(), stamp_ns, &json)?;
        }
        publishers[i].put(json).await.map_err(zerr)?;
        if !matched[i].load(Ordering::Relaxed) {
            *unmatched.entry(topic.name().to_string()).or_insert(0) += 1;
        }
        if let Outgoing::State(_, rx) = &m
            && *rx > 0
        {
            latency.add(crate::source::mono_ns().saturating_sub(*rx));
        }
    }
    param_server.abort();
    // A link still down at the end: wait a while for the ground to come back and recover the
    // end of the run from the caches (the heartbeat tells it what it missed).
    let linger_until =
        std::time::Instant::now() + std::time::Duration::from_secs_f64(opts.link.linger_s.max(0.0));
    while matched.iter().any(|m| !m.load(Ordering::Relaxed))
        && std::time::Instant::now() < linger_until
    {
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
    if !unmatched.is_empty() {
        // Time for the recovery queries the heartbeat triggers.
        tokio::time::sleep(opts.link.heartbeat * 3).await;
    }
    let black_box = match black_box {
        Some(b) => b.finish()?,
        None => Vec::new(),
    };
    let (samples, rejected, published, stale_states) = estimation
        .join()
        .map_err(|_| RunError::Thread("estimator panicked".into()))?;
    let (acquisition, sources) = acquisition.finish(&stop);
    Ok(RunSummary {
        run_id: opts.run_id,
        samples,
        published,
        dropped: dropped.load(Ordering::Relaxed),
        rejected,
        sources,
        acquisition,
        publish_latency: latency.summary(),
        stale_states,
        unmatched,
        link_cache,
        black_box,
    })
}

/// A parameter request handed to the estimation thread, and where its answer goes.
pub struct ParamRequest {
    op: ParamOp,
    reply: tokio::sync::oneshot::Sender<Result<serde_json::Value, String>>,
}

enum ParamOp {
    List,
    Get(String),
    Set {
        key: String,
        value: String,
        by: String,
    },
}

/// How long a query waits for the estimation thread (a step boundary comes every sample).
const PARAM_ANSWER_TIMEOUT: Duration = Duration::from_secs(3);

fn parse_param_op(op: &str, payload: Option<&[u8]>) -> Result<ParamOp, String> {
    if op == "list" {
        return Ok(ParamOp::List);
    }
    if let Some(key) = op.strip_prefix("get/") {
        return Ok(ParamOp::Get(key.to_string()));
    }
    if let Some(key) = op.strip_prefix("set/") {
        let req: shared::messages::ParamSetRequest = payload
            .ok_or_else(|| "a set needs a payload {\"value\": …, \"by\": …}".to_string())
            .and_then(|p| serde_json::from_slice(p).map_err(|e| format!("set payload: {e}")))?;
        return Ok(ParamOp::Set {
            key: key.to_string(),
            value: req.value,
            by: req.by,
        });
    }
    Err(format!(
        "unknown parameter request {op:?}; expected list, get/KEY or set/KEY"
    ))
}

/// The queryable's side: each query to the estimation thread and its answer back. Queries on
/// wildcard keys (another's recovery or discovery) are not parameter requests: no reply.
async fn serve_params(
    queryable: zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<zenoh::query::Query>>,
    keys: VehicleKeys,
    tx: std::sync::mpsc::SyncSender<ParamRequest>,
) {
    while let Ok(q) = queryable.recv_async().await {
        let key = q.key_expr().as_str().to_string();
        if key.contains('*') {
            continue;
        }
        let Some(op) = keys.param_op(&key) else {
            continue;
        };
        let payload = q.payload().map(|p| p.to_bytes().into_owned());
        let answer = match parse_param_op(op, payload.as_deref()) {
            Err(e) => Err(e),
            Ok(op) => {
                let (reply, rx) = tokio::sync::oneshot::channel();
                match tx.try_send(ParamRequest { op, reply }) {
                    Err(std::sync::mpsc::TrySendError::Full(_)) => {
                        Err("busy: too many parameter requests at once".to_string())
                    }
                    Err(std::sync::mpsc::TrySendError::Disconnected(_)) => {
                        Err("the run has finished".to_string())
                    }
                    Ok(()) => match tokio::time::timeout(PARAM_ANSWER_TIMEOUT, rx).await {
                        Ok(Ok(a)) => a,
                        Ok(Err(_)) => Err("the run has finished".to_string()),
                        Err(_) => Err("no step boundary within 3 s (source silent?)".to_string()),
                    },
                }
            }
        };
        let _ = match answer {
            Ok(v) => q.reply(&key, v.to_string()).await,
            Err(e) => {
                q.reply_err(serde_json::json!({ "error": e }).to_string())
                    .await
            }
        };
    }
}

/// The estimation thread's side, between two steps.
fn answer_param(
    req: ParamRequest,
    estimator: &mut dyn crate::estimator::Estimator,
    stage: &mut Stage,
    out: &mut Vec<Outgoing>,
) {
    use crate::live_params;
    let cfg = &stage.opts.cfg;
    let answer = match req.op {
        ParamOp::List => Ok(serde_json::json!({ "params": live_params::list(cfg) })),
        ParamOp::Get(key) => live_params::get(cfg, &key)
            .map(|value| serde_json::json!({ "key": key, "value": value }))
            .map_err(|e| e.to_string()),
        ParamOp::Set { key, value, by } => {
            let stamp_ns = stage.last_stamp_ns;
            let previous = live_params::get(cfg, &key).ok();
            let applied = live_params::with_value(cfg, &key, &value)
                .map_err(|e| e.to_string())
                .and_then(|new| estimator.reconfigure(&new).map(|()| new));
            match applied {
                Ok(new) => {
                    let now = live_params::get(&new, &key).unwrap_or_default();
                    let was = previous.clone().unwrap_or_default();
                    stage.opts.cfg = new;
                    stage.event(
                        out,
                        stamp_ns,
                        EventKind::ParamSet,
                        Severity::Info,
                        format!("parameter {key} = {now} (was {was}), set by {by}"),
                    );
                    let c = stage.config(stamp_ns);
                    out.push(c);
                    Ok(serde_json::json!({
                        "key": key, "value": now, "previous": was, "by": by, "stamp_ns": stamp_ns
                    }))
                }
                Err(e) => {
                    stage.event(
                        out,
                        stamp_ns,
                        EventKind::ParamRefused,
                        Severity::Warn,
                        format!("parameter {key} = {value} refused ({e}), asked by {by}"),
                    );
                    Err(e)
                }
            }
        }
    };
    let _ = req.reply.send(answer);
}

/// The onboard black box: what is published, to MCAP (the recorder's channels and schemas,
/// chunks closed every second), in files of at most `max_bytes`.
struct BlackBox {
    opts: BlackBoxOptions,
    out: Option<shared::mcap_out::McapOut>,
    files: Vec<String>,
}

impl BlackBox {
    fn path(&self, n: usize) -> std::path::PathBuf {
        if n == 0 {
            return self.opts.path.clone();
        }
        let p = &self.opts.path;
        let stem = p
            .file_stem()
            .map(|s| s.to_string_lossy().to_string())
            .unwrap_or_default();
        p.with_file_name(format!("{stem}.{n}.mcap"))
    }

    fn create(opts: BlackBoxOptions) -> Result<Self, RunError> {
        let mut b = Self {
            opts,
            out: None,
            files: Vec::new(),
        };
        b.open_next()?;
        Ok(b)
    }

    fn open_next(&mut self) -> Result<(), RunError> {
        let path = self.path(self.files.len());
        let out = shared::mcap_out::McapOut::create_new(&path, crate::WRITER)
            .map_err(|e| RunError::BlackBox(e.to_string()))?;
        self.files.push(path.display().to_string());
        self.out = Some(out);
        Ok(())
    }

    fn write(
        &mut self,
        key: &str,
        topic: Topic,
        seq: u64,
        log_time_ns: u64,
        stamp_ns: u64,
        data: &[u8],
    ) -> Result<(), RunError> {
        let err = |e: shared::mcap_out::McapOutError| RunError::BlackBox(e.to_string());
        let Some(out) = self.out.as_mut() else {
            return Ok(());
        };
        let flushed = out
            .write(key, topic, seq, log_time_ns, stamp_ns, data)
            .map_err(err)?;
        if flushed
            && let Some(max) = self.opts.max_bytes
            && out.bytes_on_disk() >= max
            && let Some(full) = self.out.take()
        {
            full.finish().map_err(err)?;
            self.open_next()?;
        }
        Ok(())
    }

    fn finish(mut self) -> Result<Vec<String>, RunError> {
        if let Some(out) = self.out.take() {
            out.finish()
                .map_err(|e| RunError::BlackBox(e.to_string()))?;
        }
        Ok(self.files)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The state message carries the biases in its units: the gyro's in °/s, the
    /// accelerometer's in m/s², each axis where it was.
    #[test]
    fn the_state_message_carries_both_biases() {
        let e = Estimate {
            gyro_bias_rad_s: crate::math::Vec3::new(0.01, -0.02, 0.03),
            acc_bias_body_m_s2: crate::math::Vec3::new(0.04, -0.05, 0.06),
            ..Estimate::default()
        };
        let m = state_msg(&e, 1, 2, 3, "aukf-rbf", 0, 0);
        assert_eq!(m.acc_bias_body_m_s2, [0.04, -0.05, 0.06]);
        for (got, rad_s) in m.gyro_bias_deg_s.iter().zip([0.01f64, -0.02, 0.03]) {
            assert!((got - rad_s.to_degrees()).abs() < 1e-12);
        }
    }

    /// Known answers: each flag's change is one event, with what was learned; nothing while
    /// the flags stay; the offset's going unsaid while a magnet takes over.
    #[test]
    fn taking_a_learned_field_out_or_no_longer_is_an_event() {
        let stats = crate::estimator::EstimatorStats {
            mag_offset_nt: Some([810, -490, 600]),
            mag_hard_iron_nt: Some([-7500, -1000, 57600]),
            ..Default::default()
        };
        let clean = Estimate::default();
        let offset = Estimate {
            mag_offset_removed: true,
            ..clean
        };
        let magnet = Estimate {
            mag_magnet_removed: true,
            ..clean
        };
        assert!(field_events(&clean, &clean, &stats).is_empty());
        assert!(field_events(&offset, &offset, &stats).is_empty());
        let on = field_events(&clean, &offset, &stats);
        assert_eq!(on.len(), 1);
        assert_eq!(
            on[0].1,
            "magnetometer offset learned (0.81, -0.49, 0.60) µT: taken out of the field"
        );
        let off = field_events(&offset, &clean, &stats);
        assert_eq!(off.len(), 1);
        assert!(off[0].1.starts_with("magnetometer offset no longer"));
        let taken_over = field_events(&offset, &magnet, &stats);
        assert_eq!(taken_over.len(), 1, "{taken_over:?}");
        assert_eq!(taken_over[0].0, Severity::Warn);
        assert_eq!(
            taken_over[0].1,
            "magnet on the body learned (-7.50, -1.00, 57.60) µT: taken out of the field"
        );
    }

    /// A new field warns once per field, with the count; nothing while the count stays.
    #[test]
    fn a_new_magnetic_field_warns_once() {
        let mut prev = crate::estimator::EstimatorStats::default();
        let mut now = prev;
        assert_eq!(new_field_event(&prev, &now), None);
        now.mag_new_fields = 1;
        let text = new_field_event(&prev, &now).expect("warns");
        assert!(text.contains("new field (1 so far)"), "{text}");
        prev = now;
        assert_eq!(new_field_event(&prev, &now), None, "no change, no event");
    }

    /// The first course not used warns at once; more of them once per `COURSE_WARN_EVERY`.
    #[test]
    fn a_disagreeing_course_warns_at_once_then_once_a_minute() {
        let mut warned = 0;
        let mut stats = crate::estimator::EstimatorStats::default();
        assert_eq!(course_event(&stats, &mut warned), None);
        stats.course_updates = 3;
        stats.course_disagreed = 1;
        let first = course_event(&stats, &mut warned).expect("warns");
        assert!(first.contains("not used (1 so far, 3 used)"), "{first}");
        assert_eq!(
            course_event(&stats, &mut warned),
            None,
            "no change, no event"
        );
        stats.course_disagreed = COURSE_WARN_EVERY;
        assert_eq!(course_event(&stats, &mut warned), None);
        stats.course_disagreed = COURSE_WARN_EVERY + 1;
        assert!(course_event(&stats, &mut warned).is_some());
    }
}
