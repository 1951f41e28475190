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
}

/// Low- or high-dynamic mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    Low,
    High,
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
    /// Wall clock when the sample was acquired, ns since the UNIX epoch (for latency).
    pub acquired_unix_ns: u64,
    pub estimator: String,
    /// Hamilton, scalar first [w, x, y, z]; rotates body vectors into NED.
    pub q_ned_from_body: [f64; 4],
    pub roll_deg: f64,
    pub pitch_deg: f64,
    pub yaw_deg: f64,
    pub gyro_bias_deg_s: [f64; 3],
    /// Diagonal of P: attitude error (rad², body axes), bias ((rad/s)²).
    pub p_diag: [f64; 6],
    pub mode: Mode,
    /// Adaptive scale factor of the last update (1: not adaptive).
    pub mu: f64,
    /// Which measurement the last update used (`acc-mag`, `specific-force`, `rbf-correction`,
    /// `tilt-fallback`, `rejected`, `none`).
    pub measurement: String,
    /// Residual ε of the last update (39) and the diagonal of its predicted covariance.
    pub residual: [f64; 3],
    pub residual_var: [f64; 3],
    /// Normalised innovation squared of the last update.
    pub nis: f64,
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

/// `<prefix>/<vehicle>/imu`: a raw sensor sample as acquired, before calibration (every
/// `decimation`-th; with decimation 1 a recording can be re-estimated).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct ImuMsg {
    pub stamp_ns: u64,
    pub seq: u64,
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
}

impl Topic {
    pub const ALL: [Topic; 7] = [
        Topic::State,
        Topic::Imu,
        Topic::Gps,
        Topic::Reference,
        Topic::Event,
        Topic::Annotation,
        Topic::Config,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Topic::State => "state",
            Topic::Imu => "imu",
            Topic::Gps => "gps",
            Topic::Reference => "reference",
            Topic::Event => "event",
            Topic::Annotation => "annotation",
            Topic::Config => "config",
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
        };
        serde_json::to_string(&schema).unwrap_or_default()
    }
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
            acquired_unix_ns: 1_700_000_000_000_000_000,
            estimator: "aukf-rbf".into(),
            q_ned_from_body: [1.0, 0.0, 0.0, 0.0],
            roll_deg: 1.0,
            pitch_deg: -2.0,
            yaw_deg: 30.0,
            gyro_bias_deg_s: [0.01, -0.02, 0.03],
            p_diag: [1e-5; 6],
            mode: Mode::High,
            mu: 0.8,
            measurement: "specific-force".into(),
            residual: [0.1, -0.2, 0.05],
            residual_var: [0.3; 3],
            nis: 1.5,
            gps: GpsAiding::Outage,
            rbf,
            dropped: 0,
            rejected: 2,
            stale: false,
        });
        round_trip(&ImuMsg {
            stamp_ns: 2,
            seq: 1,
            acquired_unix_ns: 5,
            gyr_body_rad_s: [18.8, 0.1, 0.0],
            acc_body_m_s2: [0.0, 0.1, -9.8],
            mag_body_ut: None,
            decimation: 1,
        });
        round_trip(&GpsMsg {
            stamp_ns: 3,
            seq: 2,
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
            q_ned_from_body: [0.0, 1.0, 0.0, 0.0],
            roll_deg: 180.0,
            pitch_deg: 0.0,
            yaw_deg: 0.0,
        });
        round_trip(&EventMsg {
            stamp_ns: 6,
            seq: 5,
            kind: EventKind::GpsLost,
            severity: Severity::Warn,
            text: "GPS lost".into(),
        });
        round_trip(&AnnotationMsg {
            stamp_ns: 7,
            seq: 6,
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
            vehicle: "v1".into(),
            estimator: "aukf-rbf".into(),
            source: "sim:high-dynamic".into(),
            software_version: "0.1.0".into(),
            config_toml: "[ukf]\n".into(),
            utc_at_stamp0_unix_ns: Some(1_797_000_000_000_000_000),
        });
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
