//! `onboard run`: acquisition, estimation and publishing as three stages.
//!
//! - acquisition (a thread): reads the source and paces samples to real time × speed, into a
//!   bounded channel (it may wait: it is the sensor side);
//! - estimation (its own thread): `step` per sample, then builds messages and hands them to the
//!   network side with `try_send` on a bounded channel — it never waits; a full queue drops the
//!   message and counts it (`dropped` in every `state` message);
//! - publishing (async, zenoh): one publisher per key, JSON encoding, a liveliness token.

use crate::calibration::Calibrator;
use crate::config::EstimatorConfig;
use crate::csvio::{Recording, Row, parse_csv, read_csv, write_csv};
use crate::estimator::{DynamicMode, Estimate, GpsAiding, MeasurementKind};
use crate::math::euler_zyx;
use crate::sim::{Scenario, simulate};
use shared::keys::VehicleKeys;
use shared::messages::{
    ConfigMsg, EventKind, EventMsg, GpsMsg, ImuMsg, Mode, RbfStatusMsg, ReferenceMsg, Severity,
    StateMsg, Topic,
};
use shared::{GpsEpoch, SensorSample};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(
        "source {0:?}: expected sim:high-dynamic|sim:low-dynamic|sim:SCENARIO.toml[:SEED], \
         csv:FILE or mcap:FILE[@VEHICLE]"
    )]
    BadSource(String),
    #[error(transparent)]
    Recording(#[from] shared::recording::RecordingError),
    #[error("{0}")]
    McapSource(String),
    #[error(transparent)]
    Sim(#[from] crate::sim::SimError),
    #[error(transparent)]
    Csv(#[from] crate::csvio::CsvError),
    #[error(transparent)]
    Build(#[from] crate::BuildError),
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("a pipeline thread failed: {0}")]
    Thread(String),
}

/// Wall-clock time, ns since the UNIX epoch.
pub fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// Loads `sim:NAME[:SEED]` (optionally at an IMU rate) or `csv:FILE`.
pub fn load_source(spec: &str, imu_rate_hz: Option<f64>) -> Result<Recording, RunError> {
    if let Some(rest) = spec.strip_prefix("sim:") {
        let (name, seed) = match rest.split_once(':') {
            Some((n, s)) => (
                n,
                s.parse::<u64>()
                    .map_err(|_| RunError::BadSource(spec.into()))?,
            ),
            None => (rest, 1),
        };
        let mut sc = Scenario::by_name(name)?;
        if let Some(r) = imu_rate_hz {
            sc.imu_rate_hz = r;
        }
        let run = simulate(&sc, seed, |_| {})?;
        return Ok(parse_csv(spec, &write_csv(&run.rows, false))?);
    }
    if let Some(path) = spec.strip_prefix("csv:") {
        return Ok(read_csv(std::path::Path::new(path))?);
    }
    if let Some(rest) = spec.strip_prefix("mcap:") {
        let (path, vehicle) = match rest.rsplit_once('@') {
            Some((p, v)) if !v.contains('/') => (p, Some(v)),
            _ => (rest, None),
        };
        return recording_from_mcap(std::path::Path::new(path), vehicle);
    }
    Err(RunError::BadSource(spec.into()))
}

/// The raw sensor samples of a recording (its `imu` and `gps` messages, with the `reference`
/// when there is one), as the estimator saw them: re-estimation with other settings.
pub fn recording_from_mcap(
    path: &std::path::Path,
    vehicle: Option<&str>,
) -> Result<Recording, RunError> {
    use crate::math::Quat;
    use std::collections::HashMap;
    let loaded = shared::recording::load(path)?;
    let (vid, v) = loaded.vehicle(vehicle).map_err(RunError::McapSource)?;
    let bad = |m: String| RunError::McapSource(format!("{}: vehicle {vid}: {m}", path.display()));
    if v.imu.is_empty() {
        return Err(bad("no imu messages: nothing to re-estimate from".into()));
    }
    if let Some(m) = v.imu.iter().find(|m| m.msg.decimation != 1) {
        return Err(bad(format!(
            "the imu channel holds every {}-th sample (published with --imu-decimation {}); \
             re-estimation needs every sample",
            m.msg.decimation, m.msg.decimation
        )));
    }
    let mut imu: Vec<&ImuMsg> = v.imu.iter().map(|m| &m.msg).collect();
    imu.sort_by_key(|m| m.stamp_ns);
    imu.dedup_by_key(|m| m.stamp_ns);
    let seq_gaps = imu.windows(2).filter(|w| w[1].seq != w[0].seq + 1).count();
    if seq_gaps > 0 {
        return Err(bad(format!(
            "{seq_gaps} gaps in the imu sequence numbers (samples lost on the link); \
             re-estimation needs every sample"
        )));
    }
    let gps: HashMap<u64, &GpsMsg> = v.gps.iter().map(|m| (m.msg.stamp_ns, &m.msg)).collect();
    let refs: HashMap<u64, [f64; 4]> = v
        .references
        .iter()
        .map(|m| (m.msg.stamp_ns, m.msg.q_ned_from_body))
        .collect();
    let mut gps_state = None;
    let mut rows = Vec::with_capacity(imu.len());
    for m in imu {
        let epoch = match gps.get(&m.stamp_ns) {
            None => None,
            Some(g) if g.valid => match (g.lat_deg, g.lon_deg, g.alt_m, g.vel_ned_m_s) {
                (Some(lat_deg), Some(lon_deg), Some(alt_m), Some(vel_ned_m_s)) => {
                    Some(GpsEpoch::Fix(shared::GpsFix {
                        lat_deg,
                        lon_deg,
                        alt_m,
                        vel_ned_m_s,
                    }))
                }
                _ => {
                    return Err(bad(format!(
                        "gps message #{} claims a fix but lacks a position or velocity",
                        g.seq
                    )));
                }
            },
            Some(_) => Some(GpsEpoch::NoFix),
        };
        if let Some(e) = &epoch {
            gps_state = Some(matches!(e, GpsEpoch::Fix(_)));
        }
        let q = refs
            .get(&m.stamp_ns)
            .map(|a| Quat::from_quaternion(nalgebra::Quaternion::new(a[0], a[1], a[2], a[3])));
        rows.push(Row {
            sample: SensorSample {
                imu: shared::ImuSample {
                    stamp_ns: m.stamp_ns,
                    gyr_body_rad_s: m.gyr_body_rad_s,
                    acc_body_m_s2: m.acc_body_m_s2,
                    mag_body_ut: m.mag_body_ut,
                },
                gps: epoch,
            },
            ref_q_ned_from_body: q,
            movement: None,
            gps_valid_state: gps_state,
            ref_gyr_body_rad_s: None,
        });
    }
    Ok(Recording {
        path: path.display().to_string(),
        has_gps_valid: !gps.is_empty(),
        ref_frame: (!refs.is_empty()).then_some(crate::csvio::RefFrame::Ned),
        has_movement: false,
        t0_s: 0.0,
        rows,
    })
}

/// What `onboard run` does.
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub source: String,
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
}

/// Counts at the end of a run.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RunSummary {
    pub samples: u64,
    pub published: std::collections::BTreeMap<String, u64>,
    pub dropped: u64,
    pub rejected: u64,
}

/// One message on its way to the network.
#[derive(Debug)]
pub enum Outgoing {
    State(Box<StateMsg>),
    Imu(ImuMsg),
    Gps(GpsMsg),
    Reference(ReferenceMsg),
    Event(EventMsg),
    Config(Box<ConfigMsg>),
}

impl Outgoing {
    pub fn topic(&self) -> Topic {
        match self {
            Outgoing::State(_) => Topic::State,
            Outgoing::Imu(_) => Topic::Imu,
            Outgoing::Gps(_) => Topic::Gps,
            Outgoing::Reference(_) => Topic::Reference,
            Outgoing::Event(_) => Topic::Event,
            Outgoing::Config(_) => Topic::Config,
        }
    }
    pub fn to_json(&self) -> Vec<u8> {
        let r = match self {
            Outgoing::State(m) => serde_json::to_vec(m),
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

fn measurement_name(m: MeasurementKind) -> &'static str {
    match m {
        MeasurementKind::None => "none",
        MeasurementKind::AccMag => "acc-mag",
        MeasurementKind::SpecificForce => "specific-force",
        MeasurementKind::RbfCorrection => "rbf-correction",
        MeasurementKind::TiltFallback => "tilt-fallback",
        MeasurementKind::Rejected => "rejected",
    }
}

fn q_array(q: &crate::math::Quat) -> [f64; 4] {
    let q = q.quaternion();
    [q.w, q.i, q.j, q.k]
}

/// Builds the `state` message of an estimate.
pub fn state_msg(
    e: &Estimate,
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
        acquired_unix_ns,
        estimator: estimator.to_string(),
        q_ned_from_body: q_array(&e.q_ned_from_body),
        roll_deg: d.x,
        pitch_deg: d.y,
        yaw_deg: d.z,
        gyro_bias_deg_s: e.gyro_bias_rad_s.map(f64::to_degrees).into(),
        p_diag: e.p_diag,
        mode: mode(e.mode),
        mu: e.mu,
        measurement: measurement_name(e.measurement).into(),
        residual: e.residual,
        residual_var: e.residual_var,
        nis: e.nis,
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
    }
}

/// Per-topic sequence counters.
#[derive(Debug, Default)]
struct Seqs([u64; 7]);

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
    seqs: Seqs,
    last: Option<Estimate>,
    last_stats: crate::estimator::EstimatorStats,
    last_config_ns: Option<u64>,
}

impl Stage {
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
            kind,
            severity,
            text,
        }));
    }

    fn config(&mut self, stamp_ns: u64) -> Outgoing {
        Outgoing::Config(Box::new(ConfigMsg {
            stamp_ns,
            seq: self.seqs.next(Topic::Config),
            vehicle: self.opts.vehicle.clone(),
            estimator: self.opts.estimator.clone(),
            source: self.opts.source.clone(),
            software_version: env!("CARGO_PKG_VERSION").into(),
            config_toml: self.opts.cfg.to_toml(),
        }))
    }

    #[allow(clippy::too_many_arguments)]
    fn messages(
        &mut self,
        index: u64,
        acquired_unix_ns: u64,
        row: &Row,
        result: Result<Estimate, crate::estimator::RejectReason>,
        stats: crate::estimator::EstimatorStats,
        dropped: u64,
        out: &mut Vec<Outgoing>,
    ) {
        let s: &SensorSample = &row.sample;
        let stamp = s.imu.stamp_ns;
        if self
            .last_config_ns
            .is_none_or(|t| stamp.saturating_sub(t) >= 5_000_000_000)
        {
            let c = self.config(stamp);
            out.push(c);
            self.last_config_ns = Some(stamp);
        }
        if index.is_multiple_of(self.opts.imu_decimation.max(1) as u64) {
            out.push(Outgoing::Imu(ImuMsg {
                stamp_ns: stamp,
                seq: self.seqs.next(Topic::Imu),
                acquired_unix_ns,
                gyr_body_rad_s: s.imu.gyr_body_rad_s,
                acc_body_m_s2: s.imu.acc_body_m_s2,
                mag_body_ut: s.imu.mag_body_ut,
                decimation: self.opts.imu_decimation.max(1),
            }));
        }
        if let Some(epoch) = &s.gps {
            let (valid, fix) = match epoch {
                GpsEpoch::Fix(f) => (true, Some(f)),
                GpsEpoch::NoFix => (false, None),
            };
            out.push(Outgoing::Gps(GpsMsg {
                stamp_ns: stamp,
                seq: self.seqs.next(Topic::Gps),
                valid,
                lat_deg: fix.map(|f| f.lat_deg),
                lon_deg: fix.map(|f| f.lon_deg),
                alt_m: fix.map(|f| f.alt_m),
                vel_ned_m_s: fix.map(|f| f.vel_ned_m_s),
            }));
        }
        if let Some(q) = &row.ref_q_ned_from_body
            && index.is_multiple_of(self.opts.state_decimation.max(1) as u64)
        {
            let d = euler_zyx(q).map(f64::to_degrees);
            out.push(Outgoing::Reference(ReferenceMsg {
                stamp_ns: stamp,
                seq: self.seqs.next(Topic::Reference),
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
                    out.push(Outgoing::State(Box::new(state_msg(
                        &e,
                        seq,
                        acquired_unix_ns,
                        &self.opts.estimator,
                        dropped,
                        stats.rejected(),
                    ))));
                }
                self.last = Some(e);
            }
        }
        self.last_stats = stats;
    }
}

/// Runs the onboard pipeline on `session` until the source ends or `stop` is set.
pub async fn run_onboard(
    session: &zenoh::Session,
    prefix: &str,
    opts: RunOptions,
    rec: Arc<Recording>,
    stop: Arc<AtomicBool>,
) -> Result<RunSummary, RunError> {
    let keys = VehicleKeys::new(prefix, &opts.vehicle);
    let zerr = |e: zenoh::Error| RunError::Zenoh(e.to_string());
    let _token = session
        .liveliness()
        .declare_token(keys.alive())
        .await
        .map_err(zerr)?;
    let mut publishers = Vec::new();
    for t in Topic::ALL {
        let p = session
            .declare_publisher(keys.topic(t))
            .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .map_err(zerr)?;
        publishers.push(p);
    }
    let (tx_samples, rx_samples) = std::sync::mpsc::sync_channel::<(u64, usize)>(4096);
    let (tx_out, mut rx_out) = tokio::sync::mpsc::channel::<Outgoing>(opts.queue.max(16));
    let dropped = Arc::new(AtomicU64::new(0));

    // Acquisition.
    let acq_rec = rec.clone();
    let acq_stop = stop.clone();
    let speed = opts.speed;
    let acquisition = std::thread::Builder::new()
        .name("acquisition".into())
        .spawn(move || {
            let start = Instant::now();
            for (i, row) in acq_rec.rows.iter().enumerate() {
                if acq_stop.load(Ordering::Relaxed) {
                    break;
                }
                if let Some(speed) = speed {
                    let due =
                        Duration::from_secs_f64(row.sample.imu.stamp_ns as f64 * 1e-9 / speed);
                    let now = start.elapsed();
                    if due > now {
                        std::thread::sleep(due - now);
                    }
                }
                if tx_samples.send((unix_ns(), i)).is_err() {
                    break;
                }
            }
        })
        .map_err(|e| RunError::Thread(e.to_string()))?;

    // Estimation.
    let mut estimator = crate::build_estimator(&opts.estimator, &opts.cfg, opts.calibrator)?;
    let est_rec = rec.clone();
    let est_dropped = dropped.clone();
    let est_opts = opts.clone();
    let estimation = std::thread::Builder::new()
        .name("estimator".into())
        .spawn(move || {
            let mut stage = Stage {
                opts: est_opts,
                seqs: Seqs::default(),
                last: None,
                last_stats: Default::default(),
                last_config_ns: None,
            };
            let mut out = Vec::with_capacity(16);
            let mut samples = 0u64;
            let mut rejected = 0u64;
            let mut published: std::collections::BTreeMap<String, u64> = Default::default();
            while let Ok((acquired_ns, i)) = rx_samples.recv() {
                let row = &est_rec.rows[i];
                let result = estimator.step(&row.sample).copied();
                let stats = estimator.stats();
                rejected = stats.rejected();
                samples += 1;
                stage.messages(
                    i as u64,
                    acquired_ns,
                    row,
                    result,
                    stats,
                    est_dropped.load(Ordering::Relaxed),
                    &mut out,
                );
                for m in out.drain(..) {
                    let topic = m.topic().name();
                    match tx_out.try_send(m) {
                        Ok(()) => *published.entry(topic.to_string()).or_insert(0) += 1,
                        Err(_) => {
                            est_dropped.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                }
            }
            let stamp = est_rec
                .rows
                .last()
                .map(|r| r.sample.imu.stamp_ns)
                .unwrap_or(0);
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
            (samples, rejected, published)
        })
        .map_err(|e| RunError::Thread(e.to_string()))?;

    // Publishing.
    while let Some(m) = rx_out.recv().await {
        let i = Topic::ALL.iter().position(|t| *t == m.topic()).unwrap_or(0);
        publishers[i].put(m.to_json()).await.map_err(zerr)?;
    }
    let (samples, rejected, published) = estimation
        .join()
        .map_err(|_| RunError::Thread("estimator panicked".into()))?;
    acquisition
        .join()
        .map_err(|_| RunError::Thread("acquisition panicked".into()))?;
    Ok(RunSummary {
        samples,
        published,
        dropped: dropped.load(Ordering::Relaxed),
        rejected,
    })
}
