//! The telemetry contract: one message type per key, JSON payloads, a JSON Schema for each
//! generated from these types (embedded in every MCAP recording). Every message carries
//! `stamp_ns` (the onboard sample time) and `seq` (a per-key sequence number).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// The fields every message starts with, for readers that only need the header.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Header {
    /// Onboard sample time, ns since the start of the run.
    pub stamp_ns: u64,
    /// Sequence number on this key, from 0.
    pub seq: u64,
    /// The onboard run this message belongs to (random per `onboard run`; 0 in recordings
    /// made before runs had ids).
    #[serde(default)]
    pub run_id: u64,
}

/// Low- or high-dynamic mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    Low,
    High,
}

impl Mode {
    /// `low` or `high`.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Low => "low",
            Mode::High => "high",
        }
    }
}

/// GPS aiding status of the estimator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum GpsAiding {
    None,
    Normal,
    Outage,
}

/// The RBF network's status.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RbfStatusMsg {
    pub trained: bool,
    pub useful: bool,
    pub centres: u32,
    pub training_mse: f64,
    pub validation_mse: f64,
    pub window_len: u32,
    pub last_training_stamp_ns: u64,
}

/// `<prefix>/<vehicle>/state`: the estimator's state after one sample.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct StateMsg {
    pub stamp_ns: u64,
    pub seq: u64,
    /// The onboard run this message belongs to (random per `onboard run`; 0 in recordings
    /// made before runs had ids).
    #[serde(default)]
    pub run_id: u64,
    /// Wall clock when the sample was acquired, ns since the UNIX epoch (for latency).
    pub acquired_unix_ns: u64,
    pub estimator: String,
    /// Hamilton, scalar first [w, x, y, z]; rotates body vectors into NED.
    pub q_ned_from_body: [f64; 4],
    pub roll_deg: f64,
    pub pitch_deg: f64,
    pub yaw_deg: f64,
    pub gyro_bias_deg_s: [f64; 3],
    /// The accelerometer's learned residual bias, body axes, m/s² (it reads f + b; 0 for an
    /// estimator without it; older recordings: absent, read as 0).
    #[serde(default)]
    pub acc_bias_body_m_s2: [f64; 3],
    /// Diagonal of P: attitude error (rad², body axes), bias ((rad/s)²).
    pub p_diag: [f64; 6],
    pub mode: Mode,
    /// Adaptive scale factor of the last update (1: not adaptive).
    pub mu: f64,
    /// Which measurement the last update used (`acc-mag`, `tilt`, `mag-yaw`,
    /// `specific-force`, `course`, `rbf-correction`, `tilt-fallback`, `rejected`, `none`).
    pub measurement: String,
    /// Residual ε of the last update (39) and the diagonal of its predicted covariance.
    pub residual: [f64; 3],
    pub residual_var: [f64; 3],
    /// Normalised innovation squared of the last update, from its unadapted innovation
    /// covariance (μ = 1): χ²(`dof`) when the models are right.
    pub nis: f64,
    /// Degrees of freedom of the last update (0: none; older recordings: absent, read as 0).
    #[serde(default)]
    pub dof: u32,
    /// `nis / dof`: 1 on average when the filter is consistent.
    #[serde(default)]
    pub nis_dof: f64,
    /// The step's earlier updates when it made more than one (a tilt, then a heading from
    /// the same window; a specific force, then a course), in order (older recordings: absent,
    /// read as none). The fields above are the last one's.
    #[serde(default)]
    pub earlier_updates: Vec<UpdateNisMsg>,
    /// 1σ of roll, pitch and yaw, degrees: the estimator's `attitude_sigma_rad` (the
    /// attitude covariance and what the estimate takes on that it does not hold).
    #[serde(default)]
    pub attitude_sigma_deg: [f64; 3],
    /// The magnetometer's field is disturbed: heading is held on the gyro.
    #[serde(default)]
    pub mag_disturbed: bool,
    /// A magnet's field learned on the body is being taken out of the magnetometer's: the
    /// raw field is disturbed, the corrected one gives the heading.
    #[serde(default)]
    pub mag_magnet_removed: bool,
    /// The magnetometer's residual offset (what its calibration left), learned from the clean
    /// field, is being taken out.
    #[serde(default)]
    pub mag_offset_removed: bool,
    /// The magnetometer's delay behind the gyro as learned and compensated so far, ms.
    #[serde(default)]
    pub mag_delay_ms: f64,
    pub gps: GpsAiding,
    pub rbf: RbfStatusMsg,
    /// Messages the onboard publisher had to drop (its queue was full), since start.
    pub dropped: u64,
    /// Samples the estimator rejected, since start.
    pub rejected: u64,
    /// The IMU has gone silent: this is the last estimate, republished (at `stamp_ns`, the
    /// onboard clock now) so that a viewer sees the attitude is no longer being updated.
    #[serde(default)]
    pub stale: bool,
}

/// The ±1.96 σ band around the error is shown only where it is narrower than this, ° (the
/// first seconds, from the initial yaw σ, would set a plot's scale and hide the error).
pub const MAX_BAND_DEG: f64 = 5.0;

/// One earlier update of a step: its measurement, dof and NIS/dof.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct UpdateNisMsg {
    pub measurement: String,
    pub dof: u32,
    pub nis_dof: f64,
}

impl StateMsg {
    /// Estimate minus `reference`, roll/pitch/yaw, wrapped to (−180, 180] °.
    pub fn error_deg(&self, reference: &ReferenceMsg) -> [f64; 3] {
        let wrap = |a: f64| spinatt_estimator::math::wrap_pi(a.to_radians()).to_degrees();
        [
            wrap(self.roll_deg - reference.roll_deg),
            wrap(self.pitch_deg - reference.pitch_deg),
            wrap(self.yaw_deg - reference.yaw_deg),
        ]
    }

    /// The 95 % half-width (1.96 σ) of roll, pitch and yaw, °, where σ is known and the band
    /// no wider than [`MAX_BAND_DEG`].
    pub fn band_95_deg(&self) -> [Option<f64>; 3] {
        self.attitude_sigma_deg.map(|sigma| {
            let b = 1.96 * sigma;
            (b > 0.0 && b <= MAX_BAND_DEG).then_some(b)
        })
    }
}

/// `<prefix>/<vehicle>/imu`: a raw sensor sample as acquired, before calibration (every
/// `decimation`-th; with decimation 1 a recording can be re-estimated).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ImuMsg {
    pub stamp_ns: u64,
    pub seq: u64,
    /// The onboard run this message belongs to (random per `onboard run`; 0 in recordings
    /// made before runs had ids).
    #[serde(default)]
    pub run_id: u64,
    /// Wall clock when the sample was acquired, ns since the UNIX epoch (for latency).
    pub acquired_unix_ns: u64,
    pub gyr_body_rad_s: [f64; 3],
    pub acc_body_m_s2: [f64; 3],
    pub mag_body_ut: Option<[f64; 3]>,
    pub decimation: u32,
}

/// `<prefix>/<vehicle>/gps`: one GPS epoch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct GpsMsg {
    pub stamp_ns: u64,
    pub seq: u64,
    /// The onboard run this message belongs to (random per `onboard run`; 0 in recordings
    /// made before runs had ids).
    #[serde(default)]
    pub run_id: u64,
    /// A fix (true) or a no-fix epoch (false).
    pub valid: bool,
    pub lat_deg: Option<f64>,
    pub lon_deg: Option<f64>,
    pub alt_m: Option<f64>,
    pub vel_ned_m_s: Option<[f64; 3]>,
    /// What the receiver reported, as far as its protocol says (absent for replayed data).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub receiver: Option<GpsReceiverMsg>,
}

/// Receiver-reported quality of one GPS epoch.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct GpsReceiverMsg {
    /// The receiver's fix type in words (`no-fix`, `2d`, `3d`, `gnss+dr`, `dgps`, `rtk-float`,
    /// `rtk-fixed`, `time-only`, `dead-reckoning`).
    pub fix: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub satellites: Option<u32>,
    /// Horizontal and vertical position accuracy (1σ as the receiver states it), m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub h_acc_m: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub v_acc_m: Option<f64>,
    /// Speed accuracy, m/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub s_acc_m_s: Option<f64>,
    /// The vertical velocity was derived from the altitude rate (the protocol has none).
    #[serde(default)]
    pub vel_d_from_altitude: bool,
    /// UTC of the navigation epoch, ns since the UNIX epoch, when the receiver knows it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub utc_unix_ns: Option<u64>,
}

/// `<prefix>/<vehicle>/reference`: the true attitude, when the source has one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ReferenceMsg {
    pub stamp_ns: u64,
    pub seq: u64,
    /// The onboard run this message belongs to (random per `onboard run`; 0 in recordings
    /// made before runs had ids).
    #[serde(default)]
    pub run_id: u64,
    pub q_ned_from_body: [f64; 4],
    pub roll_deg: f64,
    pub pitch_deg: f64,
    pub yaw_deg: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum EventKind {
    GpsLost,
    GpsRegained,
    ModeSwitch,
    FilterReset,
    RejectedSample,
    RbfTrained,
    Started,
    Finished,
    /// The IMU source stopped delivering samples (device silent or gone): states go stale.
    ImuLost,
    ImuRegained,
    /// The GPS source stopped delivering epochs (the estimator then sees an outage).
    GpsReceiverLost,
    GpsReceiverRegained,
    /// A device could not be read (unplugged, closed); the source keeps trying to reopen it.
    DeviceClosed,
    DeviceOpened,
    /// Samples missing in the sensor's own time (lost on the wire or by the device).
    SampleGap,
    /// The sensor's sample rate changed.
    RateChange,
    /// The sensor's clock jumped (went back, or forward by far more than a gap).
    ClockJump,
    /// Bytes discarded, checksum failures, undecodable frames (counts).
    StreamErrors,
    /// UTC is known from GPS time.
    UtcKnown,
    /// A source's own message (receiver configured, IMU selected, …).
    Source,
    /// (recorder) Another onboard publishes under the same vehicle id: recorded apart.
    SecondPublisher,
    /// (recorder) The vehicle started a new run (a restarted onboard): recorded apart.
    NewRun,
    /// (recorder) A payload on one of the vehicle's keys was refused (see `rejected`).
    PayloadRejected,
    /// (recorder) Messages missed during a link loss were recovered from the publisher's cache.
    LinkRecovered,
    /// A live parameter was changed (`ground param set`): the text says which, from what to
    /// what, and who set it; a `config` message with the new configuration follows.
    ParamSet,
    /// A live parameter change was refused (the text says why and who asked).
    ParamRefused,
    /// The estimator began or stopped taking a field learned on the body out of the
    /// magnetometer's: a magnet on the body, or the residual offset its calibration left.
    MagField,
    /// The GPS course disagreed with the spin axis' heading beyond the gate and was not used
    /// (a spin axis that does not point along the travel, a mounting not configured).
    Course,
}

/// The payload of a `…/param/set/KEY` query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ParamSetRequest {
    /// The new value as text (JSON: a number, `true`, `null`, …; else a string).
    pub value: String,
    /// Who asks (user@host), recorded with the change.
    pub by: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum Severity {
    Info,
    Warn,
    Error,
}

/// `<prefix>/<vehicle>/event`: something happened.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct EventMsg {
    pub stamp_ns: u64,
    pub seq: u64,
    /// The onboard run this message belongs to (random per `onboard run`; 0 in recordings
    /// made before runs had ids).
    #[serde(default)]
    pub run_id: u64,
    pub kind: EventKind,
    pub severity: Severity,
    pub text: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum AnnotationKind {
    GpsOutage,
    LinkLoss,
    User,
}

/// `<prefix>/<vehicle>/annotation`: a time window (written by the ground station).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct AnnotationMsg {
    /// When the window was closed (onboard time), ns.
    pub stamp_ns: u64,
    pub seq: u64,
    /// The onboard run this message belongs to (random per `onboard run`; 0 in recordings
    /// made before runs had ids).
    #[serde(default)]
    pub run_id: u64,
    /// Unique within a recording; `ground annotate remove` names windows by it.
    #[serde(default)]
    pub id: u64,
    pub start_ns: u64,
    pub end_ns: u64,
    pub kind: AnnotationKind,
    pub label: String,
    pub note: String,
}

/// `<prefix>/<vehicle>/config`: the estimator configuration (TOML text) and run facts,
/// republished every few seconds so a late recorder gets it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ConfigMsg {
    pub stamp_ns: u64,
    pub seq: u64,
    /// The onboard run this message belongs to (random per `onboard run`; 0 in recordings
    /// made before runs had ids).
    #[serde(default)]
    pub run_id: u64,
    pub vehicle: String,
    pub estimator: String,
    pub source: String,
    pub software_version: String,
    pub config_toml: String,
    /// UTC at `stamp_ns = 0` (ns since the UNIX epoch), once GPS time is known:
    /// `utc = utc_at_stamp0_unix_ns + stamp_ns`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub utc_at_stamp0_unix_ns: Option<i64>,
}

/// `<prefix>/<vehicle>/rejected` (written by the ground station): a payload that arrived on
/// one of our keys and could not be taken as its message — undecodable, schema-violating or
/// implausible — kept with the reason, never in the typed channels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RejectedMsg {
    /// The vehicle's last good onboard stamp when it came (0 before any).
    pub stamp_ns: u64,
    pub seq: u64,
    #[serde(default)]
    pub run_id: u64,
    /// The key it came on.
    pub key: String,
    pub reason: String,
    /// Its bytes, base64 (RFC 4648).
    pub payload_base64: String,
    pub bytes: u64,
}

/// The topics under a vehicle and their message types.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Topic {
    State,
    Imu,
    Gps,
    Reference,
    Event,
    Annotation,
    Config,
    /// Written by the ground station: payloads refused, with the reason.
    Rejected,
    /// Written by the ground station: what it noticed about the vehicle's runs (a second
    /// publisher, a new run, messages recovered after a link loss).
    Recorder,
}

impl Topic {
    pub const ALL: [Topic; 9] = [
        Topic::State,
        Topic::Imu,
        Topic::Gps,
        Topic::Reference,
        Topic::Event,
        Topic::Annotation,
        Topic::Config,
        Topic::Rejected,
        Topic::Recorder,
    ];

    /// What an onboard publishes.
    pub const ONBOARD: [Topic; 6] = [
        Topic::State,
        Topic::Imu,
        Topic::Gps,
        Topic::Reference,
        Topic::Event,
        Topic::Config,
    ];

    /// What the onboard publishes (and its black box records).
    pub fn from_onboard(self) -> bool {
        Self::ONBOARD.contains(&self)
    }

    /// What may arrive from the network (the onboard's topics, and annotations from
    /// `ground mark`/`replay`); `rejected` and `recorder` only the recorder writes.
    pub fn from_network(self) -> bool {
        !matches!(self, Topic::Rejected | Topic::Recorder)
    }

    pub fn name(self) -> &'static str {
        match self {
            Topic::State => "state",
            Topic::Imu => "imu",
            Topic::Gps => "gps",
            Topic::Reference => "reference",
            Topic::Event => "event",
            Topic::Annotation => "annotation",
            Topic::Config => "config",
            Topic::Rejected => "rejected",
            Topic::Recorder => "recorder",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.name() == name)
    }

    /// The schema name recorded with the channel.
    pub fn schema_name(self) -> &'static str {
        match self {
            Topic::State => "spinatt.State",
            Topic::Imu => "spinatt.Imu",
            Topic::Gps => "spinatt.Gps",
            Topic::Reference => "spinatt.Reference",
            Topic::Event => "spinatt.Event",
            Topic::Annotation => "spinatt.Annotation",
            Topic::Config => "spinatt.Config",
            Topic::Rejected => "spinatt.Rejected",
            Topic::Recorder => "spinatt.Event",
        }
    }

    /// The JSON Schema of this topic's message type.
    pub fn json_schema(self) -> String {
        let schema = match self {
            Topic::State => schemars::schema_for!(StateMsg),
            Topic::Imu => schemars::schema_for!(ImuMsg),
            Topic::Gps => schemars::schema_for!(GpsMsg),
            Topic::Reference => schemars::schema_for!(ReferenceMsg),
            Topic::Event => schemars::schema_for!(EventMsg),
            Topic::Annotation => schemars::schema_for!(AnnotationMsg),
            Topic::Config => schemars::schema_for!(ConfigMsg),
            Topic::Rejected => schemars::schema_for!(RejectedMsg),
            Topic::Recorder => schemars::schema_for!(EventMsg),
        };
        serde_json::to_string(&schema).unwrap_or_default()
    }
}

/// A message of any topic, decoded and checked.
#[derive(Debug, Clone, PartialEq)]
pub enum Decoded {
    State(Box<StateMsg>),
    Imu(ImuMsg),
    Gps(GpsMsg),
    Reference(ReferenceMsg),
    Event(EventMsg),
    Annotation(AnnotationMsg),
    Config(Box<ConfigMsg>),
    Rejected(RejectedMsg),
    Recorder(EventMsg),
}

fn norm(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

fn check(ok: bool, what: &str) -> Result<(), String> {
    if ok { Ok(()) } else { Err(what.to_string()) }
}

impl Decoded {
    /// Decodes a payload as `topic`'s message and checks what its schema cannot say: an
    /// attitude is a unit quaternion, values are within what sensors give, windows are ordered.
    pub fn from_json(topic: Topic, payload: &[u8]) -> Result<Self, String> {
        fn de<T: serde::de::DeserializeOwned>(p: &[u8]) -> Result<T, String> {
            serde_json::from_slice(p).map_err(|e| format!("does not decode: {e}"))
        }
        let d = match topic {
            Topic::State => Decoded::State(Box::new(de(payload)?)),
            Topic::Imu => Decoded::Imu(de(payload)?),
            Topic::Gps => Decoded::Gps(de(payload)?),
            Topic::Reference => Decoded::Reference(de(payload)?),
            Topic::Event => Decoded::Event(de(payload)?),
            Topic::Annotation => Decoded::Annotation(de(payload)?),
            Topic::Config => Decoded::Config(Box::new(de(payload)?)),
            Topic::Rejected => Decoded::Rejected(de(payload)?),
            Topic::Recorder => Decoded::Recorder(de(payload)?),
        };
        d.validate()?;
        Ok(d)
    }

    /// The message as JSON again.
    pub fn to_json(&self) -> Vec<u8> {
        match self {
            Decoded::State(m) => serde_json::to_vec(m),
            Decoded::Imu(m) => serde_json::to_vec(m),
            Decoded::Gps(m) => serde_json::to_vec(m),
            Decoded::Reference(m) => serde_json::to_vec(m),
            Decoded::Event(m) | Decoded::Recorder(m) => serde_json::to_vec(m),
            Decoded::Annotation(m) => serde_json::to_vec(m),
            Decoded::Config(m) => serde_json::to_vec(m),
            Decoded::Rejected(m) => serde_json::to_vec(m),
        }
        .unwrap_or_default()
    }

    pub fn header(&self) -> Header {
        let (stamp_ns, seq, run_id) = match self {
            Decoded::State(m) => (m.stamp_ns, m.seq, m.run_id),
            Decoded::Imu(m) => (m.stamp_ns, m.seq, m.run_id),
            Decoded::Gps(m) => (m.stamp_ns, m.seq, m.run_id),
            Decoded::Reference(m) => (m.stamp_ns, m.seq, m.run_id),
            Decoded::Event(m) | Decoded::Recorder(m) => (m.stamp_ns, m.seq, m.run_id),
            Decoded::Annotation(m) => (m.stamp_ns, m.seq, m.run_id),
            Decoded::Config(m) => (m.stamp_ns, m.seq, m.run_id),
            Decoded::Rejected(m) => (m.stamp_ns, m.seq, m.run_id),
        };
        Header {
            stamp_ns,
            seq,
            run_id,
        }
    }

    fn validate(&self) -> Result<(), String> {
        let unit = |q: &[f64; 4], what: &str| {
            check(
                (norm(q) - 1.0).abs() < 1e-3,
                &format!("{what} is not a unit quaternion (norm {:.6})", norm(q)),
            )
        };
        match self {
            Decoded::State(m) => {
                unit(&m.q_ned_from_body, "q_ned_from_body")?;
                check(
                    m.p_diag.iter().all(|p| *p >= 0.0),
                    "a variance of p_diag is negative",
                )?;
                check(m.mu > 0.0, "mu is not positive")
            }
            Decoded::Imu(m) => {
                check(
                    norm(&m.gyr_body_rad_s) <= 100.0,
                    "|gyr_body_rad_s| > 100 rad/s",
                )?;
                check(
                    norm(&m.acc_body_m_s2) <= 2000.0,
                    "|acc_body_m_s2| > 2000 m/s²",
                )?;
                check(
                    m.mag_body_ut.is_none_or(|b| norm(&b) <= 10_000.0),
                    "|mag_body_ut| > 10 mT",
                )?;
                check(m.decimation >= 1, "decimation 0")
            }
            Decoded::Gps(m) => {
                check(
                    m.lat_deg.is_none_or(|v| v.abs() <= 90.0)
                        && m.lon_deg.is_none_or(|v| v.abs() <= 360.0),
                    "latitude or longitude out of range",
                )?;
                check(
                    m.vel_ned_m_s.is_none_or(|v| norm(&v) <= 3000.0),
                    "|vel_ned_m_s| > 3000 m/s",
                )?;
                check(
                    !m.valid || (m.lat_deg.is_some() && m.vel_ned_m_s.is_some()),
                    "valid without a position or velocity",
                )
            }
            Decoded::Reference(m) => unit(&m.q_ned_from_body, "q_ned_from_body"),
            Decoded::Annotation(m) => check(m.start_ns <= m.end_ns, "window ends before it starts"),
            Decoded::Event(_)
            | Decoded::Config(_)
            | Decoded::Rejected(_)
            | Decoded::Recorder(_) => Ok(()),
        }
    }
}

/// Base64 (RFC 4648, with padding) of bytes, for payloads kept as text.
pub fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for c in bytes.chunks(3) {
        let b = [c[0], *c.get(1).unwrap_or(&0), *c.get(2).unwrap_or(&0)];
        let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        for (i, shift) in [18, 12, 6, 0].into_iter().enumerate() {
            if i <= c.len() {
                out.push(A[(n >> shift & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round_trip<T: Serialize + for<'a> Deserialize<'a> + PartialEq + std::fmt::Debug>(value: &T) {
        let text = serde_json::to_string(value).expect("serialise");
        let back: T = serde_json::from_str(&text).expect("parse");
        assert_eq!(&back, value);
        let header: Header = serde_json::from_str(&text).expect("every message has a header");
        let v: serde_json::Value = serde_json::from_str(&text).expect("json");
        assert_eq!(header.stamp_ns, v["stamp_ns"].as_u64().expect("stamp"));
    }

    #[test]
    fn every_message_round_trips_and_carries_a_header() {
        let rbf = RbfStatusMsg {
            trained: true,
            useful: false,
            centres: 6,
            training_mse: 1e-9,
            validation_mse: 2e-9,
            window_len: 500,
            last_training_stamp_ns: 30_000_000_000,
        };
        round_trip(&StateMsg {
            stamp_ns: 1_000_000,
            seq: 7,
            run_id: 9,
            acquired_unix_ns: 1_700_000_000_000_000_000,
            estimator: "aukf-rbf".into(),
            q_ned_from_body: [1.0, 0.0, 0.0, 0.0],
            roll_deg: 1.0,
            pitch_deg: -2.0,
            yaw_deg: 30.0,
            gyro_bias_deg_s: [0.01, -0.02, 0.03],
            acc_bias_body_m_s2: [0.004, -0.005, 0.006],
            p_diag: [1e-5; 6],
            mode: Mode::High,
            mu: 0.8,
            measurement: "specific-force".into(),
            residual: [0.1, -0.2, 0.05],
            residual_var: [0.3; 3],
            nis: 1.5,
            dof: 3,
            nis_dof: 0.5,
            earlier_updates: vec![UpdateNisMsg {
                measurement: "tilt".into(),
                dof: 2,
                nis_dof: 0.25,
            }],
            attitude_sigma_deg: [0.2, 0.3, 1.5],
            mag_disturbed: true,
            mag_magnet_removed: false,
            mag_offset_removed: true,
            mag_delay_ms: 10.0,
            gps: GpsAiding::Outage,
            rbf,
            dropped: 0,
            rejected: 2,
            stale: false,
        });
        round_trip(&ImuMsg {
            stamp_ns: 2,
            seq: 1,
            run_id: 9,
            acquired_unix_ns: 5,
            gyr_body_rad_s: [18.8, 0.1, 0.0],
            acc_body_m_s2: [0.0, 0.1, -9.8],
            mag_body_ut: None,
            decimation: 1,
        });
        round_trip(&GpsMsg {
            stamp_ns: 3,
            seq: 2,
            run_id: 9,
            valid: false,
            lat_deg: None,
            lon_deg: None,
            alt_m: None,
            vel_ned_m_s: None,
            receiver: None,
        });
        round_trip(&GpsMsg {
            stamp_ns: 4,
            seq: 3,
            run_id: 9,
            valid: true,
            lat_deg: Some(41.7),
            lon_deg: Some(123.4),
            alt_m: Some(50.0),
            vel_ned_m_s: Some([10.0, 1.0, 0.0]),
            receiver: Some(GpsReceiverMsg {
                fix: "3d".into(),
                satellites: Some(12),
                h_acc_m: Some(1.5),
                v_acc_m: None,
                s_acc_m_s: Some(0.05),
                vel_d_from_altitude: false,
                utc_unix_ns: Some(1_797_000_000_000_000_000),
            }),
        });
        round_trip(&ReferenceMsg {
            stamp_ns: 5,
            seq: 4,
            run_id: 9,
            q_ned_from_body: [0.0, 1.0, 0.0, 0.0],
            roll_deg: 180.0,
            pitch_deg: 0.0,
            yaw_deg: 0.0,
        });
        round_trip(&EventMsg {
            stamp_ns: 6,
            seq: 5,
            run_id: 9,
            kind: EventKind::GpsLost,
            severity: Severity::Warn,
            text: "GPS lost".into(),
        });
        round_trip(&AnnotationMsg {
            stamp_ns: 7,
            seq: 6,
            run_id: 9,
            id: 3,
            start_ns: 40_000_000_000,
            end_ns: 50_000_000_000,
            kind: AnnotationKind::GpsOutage,
            label: "gps outage".into(),
            note: String::new(),
        });
        round_trip(&ConfigMsg {
            stamp_ns: 8,
            seq: 7,
            run_id: 9,
            vehicle: "v1".into(),
            estimator: "aukf-rbf".into(),
            source: "sim:high-dynamic".into(),
            software_version: "0.1.0".into(),
            config_toml: "[ukf]\n".into(),
            utc_at_stamp0_unix_ns: Some(1_797_000_000_000_000_000),
        });
    }

    #[test]
    fn payloads_are_decoded_and_checked() {
        let ok = br#"{"stamp_ns":1,"seq":0,"acquired_unix_ns":0,"gyr_body_rad_s":[1,0,0],"acc_body_m_s2":[0,0,-9.8],"mag_body_ut":null,"decimation":1}"#;
        let d = Decoded::from_json(Topic::Imu, ok).expect("an imu message");
        assert_eq!(
            d.header(),
            Header {
                stamp_ns: 1,
                seq: 0,
                run_id: 0
            }
        );
        let e = Decoded::from_json(Topic::Imu, br#"{"stamp_ns":1}"#).unwrap_err();
        assert!(e.starts_with("does not decode: missing field"), "{e}");
        let e = Decoded::from_json(Topic::State, b"\xff\x00").unwrap_err();
        assert!(e.starts_with("does not decode"), "{e}");
        let fast = String::from_utf8_lossy(ok).replace("[1,0,0]", "[1e300,0,0]");
        assert_eq!(
            Decoded::from_json(Topic::Imu, fast.as_bytes()).unwrap_err(),
            "|gyr_body_rad_s| > 100 rad/s"
        );
        let r = br#"{"stamp_ns":1,"seq":0,"q_ned_from_body":[0,0,0,0],"roll_deg":0,"pitch_deg":0,"yaw_deg":0}"#;
        assert!(
            Decoded::from_json(Topic::Reference, r)
                .unwrap_err()
                .contains("not a unit quaternion")
        );
        assert_eq!(base64(b"Man"), "TWFu");
        assert_eq!(base64(b"Ma"), "TWE=");
        assert_eq!(base64(b"M"), "TQ==");
        assert_eq!(base64(b""), "");
    }

    #[test]
    fn schemas_are_json_objects_naming_their_fields() {
        for topic in Topic::ALL {
            let schema: serde_json::Value =
                serde_json::from_str(&topic.json_schema()).expect("schema is JSON");
            assert!(schema["properties"]["stamp_ns"].is_object(), "{topic:?}");
            assert!(schema["properties"]["seq"].is_object(), "{topic:?}");
        }
        let state: serde_json::Value =
            serde_json::from_str(&Topic::State.json_schema()).expect("schema");
        assert!(state["properties"]["q_ned_from_body"].is_object());
    }
}
