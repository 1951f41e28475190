//! Foxglove's well-known schemas next to our own channels, so that a recording opened in
//! Foxglove shows the body in its 3D panel and the events in its log panel:
//!
//! - `<prefix>/<vehicle>/foxglove/tf`: `foxglove.FrameTransform` — `ned` → `<vehicle>/body` from
//!   every `state`, `ned` → `<vehicle>/reference` from every `reference`, and once `enu` → `ned`
//!   (display frame `enu` shows z up);
//! - `<prefix>/<vehicle>/foxglove/log`: `foxglove.Log` — every `event` (its severity) and every
//!   annotated window;
//! - `<prefix>/<vehicle>/foxglove/consistency`: `spinatt.Consistency` (our schema,
//!   `shared/foxglove-schemas/spinatt.Consistency.json`) — per state, the error against the
//!   reference of the same stamp with the ±1.96 σ band, the last update's NIS/dof with the 95 %
//!   interval of χ²(dof)/dof, and μ: what a Foxglove plot cannot compute from two topics.
//!
//! They are derived from our messages as they are written ([`Deriver`]), so every writer of a
//! recording (the recorder, `annotate`, `merge`, the onboard black box) carries them, and a
//! reader of our channels skips them. Timestamps are onboard time, as our `publish_time`.

use crate::messages::{AnnotationMsg, Decoded, EventMsg, ReferenceMsg, Severity, StateMsg, Topic};
use serde::Serialize;
#[cfg(test)]
use serde_json::Value;
use std::collections::{HashMap, HashSet, VecDeque};

/// `foxglove.FrameTransform`, from `@foxglove/schemas` 1.6.4 (`shared/foxglove-schemas/`).
pub const FRAME_TRANSFORM_SCHEMA: &str = include_str!("../foxglove-schemas/FrameTransform.json");
/// `foxglove.Log`, from `@foxglove/schemas` 1.6.4.
pub const LOG_SCHEMA: &str = include_str!("../foxglove-schemas/Log.json");
/// `spinatt.Consistency`: ours, documented in its schema.
pub const CONSISTENCY_SCHEMA: &str = include_str!("../foxglove-schemas/spinatt.Consistency.json");

/// The derived channels, by the last chunks of their keys.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FoxgloveChannel {
    Tf,
    Log,
    Consistency,
}

impl FoxgloveChannel {
    pub const ALL: [Self; 3] = [Self::Tf, Self::Log, Self::Consistency];
    /// The channel's key for the vehicle whose keys start `base` (`<prefix>/<vehicle>`).
    pub fn key(self, base: &str) -> String {
        format!("{base}/{}", self.suffix())
    }

    pub fn suffix(self) -> &'static str {
        match self {
            Self::Tf => "foxglove/tf",
            Self::Log => "foxglove/log",
            Self::Consistency => "foxglove/consistency",
        }
    }
    pub fn schema_name(self) -> &'static str {
        match self {
            Self::Tf => "foxglove.FrameTransform",
            Self::Log => "foxglove.Log",
            Self::Consistency => "spinatt.Consistency",
        }
    }
    pub fn schema(self) -> &'static str {
        match self {
            Self::Tf => FRAME_TRANSFORM_SCHEMA,
            Self::Log => LOG_SCHEMA,
            Self::Consistency => CONSISTENCY_SCHEMA,
        }
    }
}

/// Whether `key` is one of the derived channels (`…/<vehicle>/foxglove/tf|log|consistency`).
pub fn is_foxglove_key(key: &str) -> bool {
    FoxgloveChannel::ALL.iter().any(|c| {
        key.strip_suffix(c.suffix())
            .is_some_and(|b| b.ends_with('/'))
    })
}

/// `time` of Foxglove's schemas.
#[derive(Debug, Clone, Copy, Serialize)]
struct Time {
    sec: u64,
    nsec: u64,
}

fn time(stamp_ns: u64) -> Time {
    Time {
        sec: stamp_ns / 1_000_000_000,
        nsec: stamp_ns % 1_000_000_000,
    }
}

#[derive(Debug, Serialize)]
struct Vector3 {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(Debug, Serialize)]
struct Quaternion {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

/// `foxglove.FrameTransform`.
#[derive(Debug, Serialize)]
struct FrameTransform<'a> {
    timestamp: Time,
    parent_frame_id: &'a str,
    child_frame_id: &'a str,
    translation: Vector3,
    rotation: Quaternion,
}

fn transform(stamp_ns: u64, parent: &str, child: &str, q_wxyz: [f64; 4]) -> Vec<u8> {
    to_json(&FrameTransform {
        timestamp: time(stamp_ns),
        parent_frame_id: parent,
        child_frame_id: child,
        translation: Vector3 {
            x: 0.0,
            y: 0.0,
            z: 0.0,
        },
        rotation: Quaternion {
            x: q_wxyz[1],
            y: q_wxyz[2],
            z: q_wxyz[3],
            w: q_wxyz[0],
        },
    })
}

/// q_enu_from_ned: x_enu = y_ned, y_enu = x_ned, z_enu = −z_ned (w, x, y, z).
const Q_ENU_FROM_NED: [f64; 4] = [
    0.0,
    std::f64::consts::FRAC_1_SQRT_2,
    std::f64::consts::FRAC_1_SQRT_2,
    0.0,
];

/// `foxglove.Log`.
#[derive(Debug, Serialize)]
struct Log {
    timestamp: Time,
    level: u8,
    message: String,
    name: String,
    file: &'static str,
    line: u32,
}

fn log(stamp_ns: u64, level: u8, name: String, message: String) -> Vec<u8> {
    to_json(&Log {
        timestamp: time(stamp_ns),
        level,
        message,
        name,
        file: "",
        line: 0,
    })
}

/// Our messages serialise without fail (no maps with non-string keys; non-finite floats are
/// written as `null`, which the schemas then refuse — [`consistency`] leaves them out).
fn to_json<T: Serialize>(v: &T) -> Vec<u8> {
    serde_json::to_vec(v).unwrap_or_default()
}

#[derive(Debug, Serialize)]
struct Angles {
    roll: f64,
    pitch: f64,
    yaw: f64,
}

#[derive(Debug, Default, Serialize)]
struct Band {
    #[serde(skip_serializing_if = "Option::is_none")]
    roll_hi: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    roll_lo: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pitch_hi: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pitch_lo: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    yaw_hi: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    yaw_lo: Option<f64>,
}

#[derive(Debug, Serialize)]
struct Nis<'a> {
    measurement: &'a str,
    dof: u32,
    nis_dof: f64,
    chi2_95_lo_dof: f64,
    chi2_95_hi_dof: f64,
}

/// `spinatt.Consistency`.
#[derive(Debug, Serialize)]
struct Consistency<'a> {
    timestamp: Time,
    mu: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    error_deg: Option<Angles>,
    #[serde(skip_serializing_if = "Option::is_none")]
    band_95_deg: Option<Band>,
    #[serde(skip_serializing_if = "Option::is_none")]
    nis: Option<Nis<'a>>,
}

/// The `spinatt.Consistency` message of a state (`reference`: the vehicle's reference at the
/// same stamp, if any), JSON. JSON has no NaN: a non-finite figure leaves its field out.
pub fn consistency(m: &StateMsg, reference: Option<&ReferenceMsg>) -> Vec<u8> {
    let error_deg = reference
        .filter(|r| r.stamp_ns == m.stamp_ns)
        .map(|r| m.error_deg(r))
        .filter(|e| e.iter().all(|x| x.is_finite()))
        .map(|[roll, pitch, yaw]| Angles { roll, pitch, yaw });
    let [r, p, y] = m.band_95_deg();
    let band = Band {
        roll_hi: r,
        roll_lo: r.map(|b| -b),
        pitch_hi: p,
        pitch_lo: p.map(|b| -b),
        yaw_hi: y,
        yaw_lo: y.map(|b| -b),
    };
    let nis = if m.measurement != "none" && m.nis_dof.is_finite() {
        crate::stats::chi2_95(m.dof).map(|(lo, hi)| {
            let dof = f64::from(m.dof);
            Nis {
                measurement: &m.measurement,
                dof: m.dof,
                nis_dof: m.nis_dof.max(0.0),
                chi2_95_lo_dof: lo / dof,
                chi2_95_hi_dof: hi / dof,
            }
        })
    } else {
        None
    };
    to_json(&Consistency {
        timestamp: time(m.stamp_ns),
        mu: if m.mu.is_finite() { m.mu } else { 1.0 },
        error_deg,
        band_95_deg: (r.is_some() || p.is_some() || y.is_some()).then_some(band),
        nis,
    })
}

/// A message of ours the derivation reads (decoded once by whoever writes it).
#[derive(Debug, Clone, Copy)]
pub enum Source<'a> {
    State(&'a StateMsg),
    Reference(&'a ReferenceMsg),
    Event(&'a EventMsg),
    Annotation(&'a AnnotationMsg),
}

impl<'a> Source<'a> {
    /// The topics whose messages give Foxglove ones.
    pub const TOPICS: [Topic; 4] = [
        Topic::State,
        Topic::Reference,
        Topic::Event,
        Topic::Annotation,
    ];

    /// The derivation's view of a decoded message (none for the other topics).
    pub fn of(d: &'a Decoded) -> Option<Self> {
        match d {
            Decoded::State(m) => Some(Self::State(m)),
            Decoded::Reference(m) => Some(Self::Reference(m)),
            Decoded::Event(m) => Some(Self::Event(m)),
            Decoded::Annotation(m) => Some(Self::Annotation(m)),
            _ => None,
        }
    }
}

/// The derived messages of one of ours: their channel and JSON.
pub type Derived = Vec<(FoxgloveChannel, Vec<u8>)>;

fn kind_name<T: Serialize>(kind: T) -> String {
    serde_json::to_value(kind)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default()
}

/// How many of a vehicle's states may wait for the reference of their stamp, and how many
/// references wait for their state. State and reference are two topics with no order between
/// them on the network (a loaded recorder, a recovery after a link drop), so either may come
/// first; a state whose reference has not come within this many is written without an error.
pub const PAIRING_WINDOW: usize = 256;

/// Derives the Foxglove messages of one file's stream of our messages: remembers which
/// vehicles had their first state (they get `enu` → `ned` once) and pairs each state with the
/// reference of its stamp, whichever of the two comes first ([`PAIRING_WINDOW`]).
#[derive(Debug, Default)]
pub struct Deriver {
    started: HashSet<String>,
    pairing: HashMap<String, StatePairing>,
}

/// A state with the reference of its stamp, if that came.
pub type Paired = (StateMsg, Option<ReferenceMsg>);

/// One vehicle's states and references not yet paired, oldest first: every state comes out
/// once, with the reference of its stamp whichever of the two came first, or without one
/// once it can wait no longer ([`PAIRING_WINDOW`]). The Foxglove consistency channel and the
/// viewer's error plots both read their pairs from it.
#[derive(Debug, Default)]
pub struct StatePairing {
    states: VecDeque<StateMsg>,
    references: VecDeque<ReferenceMsg>,
    states_seen: usize,
}

impl StatePairing {
    fn reference_of(&self, stamp_ns: u64) -> Option<&ReferenceMsg> {
        self.references
            .iter()
            .rev()
            .find(|r| r.stamp_ns == stamp_ns)
    }

    /// The pairs a state releases: itself with its reference if that came; nothing while it
    /// waits for it; it and the states before it once they can wait no longer.
    pub fn state(&mut self, m: &StateMsg) -> Vec<Paired> {
        self.states_seen += 1;
        if let Some(r) = self.reference_of(m.stamp_ns) {
            return vec![(m.clone(), Some(r.clone()))];
        }
        let wait = match self.references.back() {
            Some(newest) => newest.stamp_ns < m.stamp_ns,
            // Before any reference: the first states wait, in case one comes.
            None => self.states_seen <= PAIRING_WINDOW,
        };
        let mut out = Vec::new();
        if !wait {
            // A vehicle without references, or a state older than the newest reference.
            if self.references.is_empty() {
                self.drain(u64::MAX, &mut out);
            }
            out.push((m.clone(), None));
            return out;
        }
        self.states.push_back(m.clone());
        while self.states.len() > PAIRING_WINDOW {
            if let Some(old) = self.states.pop_front() {
                out.push((old, None));
            }
        }
        out
    }

    /// The pairs a reference releases: the waiting states up to its stamp.
    pub fn reference(&mut self, m: &ReferenceMsg) -> Vec<Paired> {
        self.references.push_back(m.clone());
        while self.references.len() > PAIRING_WINDOW {
            self.references.pop_front();
        }
        let mut out = Vec::new();
        self.drain(m.stamp_ns, &mut out);
        out
    }

    /// Every state still waiting (at the end of a file).
    pub fn finish(&mut self) -> Vec<Paired> {
        let mut out = Vec::new();
        self.drain(u64::MAX, &mut out);
        out
    }

    /// Releases the waiting states up to `stamp_ns`, each with its reference if it came.
    fn drain(&mut self, stamp_ns: u64, out: &mut Vec<Paired>) {
        while self.states.front().is_some_and(|s| s.stamp_ns <= stamp_ns) {
            if let Some(s) = self.states.pop_front() {
                let r = self.reference_of(s.stamp_ns).cloned();
                out.push((s, r));
            }
        }
    }
}

/// The transform from `ned` to one of the vehicle's frames (`<vehicle>/<frame>`).
fn ned_to(
    vehicle: &str,
    frame: &str,
    stamp_ns: u64,
    q_ned_from: [f64; 4],
) -> (FoxgloveChannel, Vec<u8>) {
    (
        FoxgloveChannel::Tf,
        transform(stamp_ns, "ned", &format!("{vehicle}/{frame}"), q_ned_from),
    )
}

fn consistency_of(pairs: Vec<Paired>, out: &mut Derived) {
    out.extend(
        pairs
            .into_iter()
            .map(|(s, r)| (FoxgloveChannel::Consistency, consistency(&s, r.as_ref()))),
    );
}

impl Deriver {
    /// The Foxglove messages one of our messages gives (`key`: `<prefix>/<vehicle>/<topic>`),
    /// decoding it from `data` (nothing for a topic without any, or what does not decode).
    pub fn derive(&mut self, key: &str, topic: Topic, data: &[u8]) -> Derived {
        if !Source::TOPICS.contains(&topic) {
            return Vec::new();
        }
        Decoded::from_json(topic, data)
            .ok()
            .as_ref()
            .and_then(Source::of)
            .map(|m| self.derive_from(key, m))
            .unwrap_or_default()
    }

    fn pairing_of(&mut self, base: &str) -> &mut StatePairing {
        self.pairing.entry(base.to_string()).or_default()
    }

    /// The consistency messages of the states still waiting for their reference, per
    /// `<prefix>/<vehicle>` (at the end of a file: written without an error).
    pub fn finish(&mut self) -> Vec<(String, Derived)> {
        let mut bases: Vec<_> = self.pairing.keys().cloned().collect();
        bases.sort();
        bases
            .into_iter()
            .filter_map(|base| {
                let mut out = Vec::new();
                consistency_of(self.pairing.get_mut(&base)?.finish(), &mut out);
                (!out.is_empty()).then_some((base, out))
            })
            .collect()
    }

    /// The Foxglove messages of one of ours, already decoded. A state's consistency message
    /// may come later, with its reference.
    pub fn derive_from(&mut self, key: &str, msg: Source<'_>) -> Derived {
        let Some((base, _)) = key.rsplit_once('/') else {
            return Vec::new();
        };
        let vehicle = base.rsplit_once('/').map_or(base, |(_, v)| v);
        match msg {
            Source::State(m) => {
                let mut out = Vec::with_capacity(3);
                if !self.started.contains(base) {
                    self.started.insert(base.to_string());
                    out.push((
                        FoxgloveChannel::Tf,
                        transform(m.stamp_ns, "enu", "ned", Q_ENU_FROM_NED),
                    ));
                }
                out.push(ned_to(vehicle, "body", m.stamp_ns, m.q_ned_from_body));
                let pairs = self.pairing_of(base).state(m);
                consistency_of(pairs, &mut out);
                out
            }
            Source::Reference(m) => {
                let mut out = vec![ned_to(vehicle, "reference", m.stamp_ns, m.q_ned_from_body)];
                let pairs = self.pairing_of(base).reference(m);
                consistency_of(pairs, &mut out);
                out
            }
            Source::Event(m) => {
                let level = match m.severity {
                    Severity::Info => 2,
                    Severity::Warn => 3,
                    Severity::Error => 4,
                };
                let kind = kind_name(m.kind);
                vec![(
                    FoxgloveChannel::Log,
                    log(
                        m.stamp_ns,
                        level,
                        format!("{vehicle}/{kind}"),
                        m.text.clone(),
                    ),
                )]
            }
            Source::Annotation(m) => {
                let kind = kind_name(m.kind);
                let note = if m.note.is_empty() {
                    String::new()
                } else {
                    format!(" ({})", m.note)
                };
                vec![(
                    FoxgloveChannel::Log,
                    log(
                        m.stamp_ns,
                        2,
                        format!("{vehicle}/window/{kind}"),
                        format!(
                            "window {kind} {:.3}–{:.3} s: {}{note}",
                            m.start_ns as f64 * 1e-9,
                            m.end_ns as f64 * 1e-9,
                            m.label
                        ),
                    ),
                )]
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_enu_to_ned_rotation_maps_north_to_y_and_down_to_minus_z() {
        // Rotate v by q (w, x, y, z): v' = q v q*.
        let [w, x, y, z] = Q_ENU_FROM_NED;
        let rot = |v: [f64; 3]| {
            let (vx, vy, vz) = (v[0], v[1], v[2]);
            // t = 2 q_vec × v; v' = v + w t + q_vec × t
            let t = [
                2.0 * (y * vz - z * vy),
                2.0 * (z * vx - x * vz),
                2.0 * (x * vy - y * vx),
            ];
            [
                vx + w * t[0] + (y * t[2] - z * t[1]),
                vy + w * t[1] + (z * t[0] - x * t[2]),
                vz + w * t[2] + (x * t[1] - y * t[0]),
            ]
        };
        let close = |a: [f64; 3], b: [f64; 3]| a.iter().zip(b).all(|(p, q)| (p - q).abs() < 1e-12);
        assert!(close(rot([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0])); // north → y (ENU north)
        assert!(close(rot([0.0, 1.0, 0.0]), [1.0, 0.0, 0.0])); // east → x
        assert!(close(rot([0.0, 0.0, 1.0]), [0.0, 0.0, -1.0])); // down → −z
    }

    #[test]
    fn the_embedded_schemas_are_foxgloves() {
        for c in FoxgloveChannel::ALL {
            let v: Value = serde_json::from_str(c.schema()).expect("JSON");
            assert_eq!(v["title"], c.schema_name());
        }
        assert!(is_foxglove_key("spinatt/car1/foxglove/tf"));
        assert!(is_foxglove_key("spinatt/car1/foxglove/consistency"));
        assert!(!is_foxglove_key("spinatt/car1/state"));
        assert!(!is_foxglove_key("spinatt/car1/notfoxglove/tf"));
    }

    fn state(stamp_ns: u64, rpy_deg: [f64; 3]) -> StateMsg {
        use crate::messages::{GpsAiding, Mode, RbfStatusMsg};
        StateMsg {
            stamp_ns,
            seq: 1,
            run_id: 1,
            acquired_unix_ns: 0,
            estimator: "aukf-rbf".into(),
            q_ned_from_body: [1.0, 0.0, 0.0, 0.0],
            roll_deg: rpy_deg[0],
            pitch_deg: rpy_deg[1],
            yaw_deg: rpy_deg[2],
            gyro_bias_deg_s: [0.0; 3],
            acc_bias_body_m_s2: [0.0; 3],
            p_diag: [0.0; 6],
            mode: Mode::High,
            mu: 0.7,
            measurement: "specific-force".into(),
            residual: [0.0; 3],
            residual_var: [0.0; 3],
            nis: 3.0,
            dof: 2,
            nis_dof: 1.5,
            earlier_updates: Vec::new(),
            attitude_sigma_deg: [0.5, 1.0, 4.0],
            mag_disturbed: false,
            mag_magnet_removed: false,
            mag_offset_removed: false,
            mag_delay_ms: 0.0,
            gps: GpsAiding::Outage,
            rbf: RbfStatusMsg {
                trained: false,
                useful: false,
                centres: 0,
                training_mse: 0.0,
                validation_mse: 0.0,
                window_len: 0,
                last_training_stamp_ns: 0,
            },
            dropped: 0,
            rejected: 0,
            stale: false,
        }
    }

    fn reference(stamp_ns: u64, rpy_deg: [f64; 3]) -> ReferenceMsg {
        ReferenceMsg {
            stamp_ns,
            seq: 1,
            run_id: 1,
            q_ned_from_body: [1.0, 0.0, 0.0, 0.0],
            roll_deg: rpy_deg[0],
            pitch_deg: rpy_deg[1],
            yaw_deg: rpy_deg[2],
        }
    }

    #[test]
    fn consistency_wraps_the_error_and_bounds_nis_per_dof() {
        let m = state(5_000_000_000, [1.0, -2.0, 179.0]);
        let c: Value = serde_json::from_slice(&consistency(
            &m,
            Some(&reference(5_000_000_000, [0.5, -2.5, -179.0])),
        ))
        .unwrap();
        assert!((c["error_deg"]["roll"].as_f64().unwrap() - 0.5).abs() < 1e-12);
        assert!((c["error_deg"]["pitch"].as_f64().unwrap() - 0.5).abs() < 1e-12);
        assert!((c["error_deg"]["yaw"].as_f64().unwrap() + 2.0).abs() < 1e-9);
        // 1.96 σ: roll 0.98, pitch 1.96; yaw 7.84 > 5° is left out.
        assert!((c["band_95_deg"]["roll_hi"].as_f64().unwrap() - 0.98).abs() < 1e-12);
        assert!((c["band_95_deg"]["pitch_lo"].as_f64().unwrap() + 1.96).abs() < 1e-12);
        assert!(c["band_95_deg"].get("yaw_hi").is_none());
        // χ²(2) 95 %: 0.0506 … 7.378, per dof.
        assert_eq!(c["nis"]["dof"], 2);
        assert!((c["nis"]["chi2_95_lo_dof"].as_f64().unwrap() - 0.05064 / 2.0).abs() < 1e-9);
        assert!((c["nis"]["chi2_95_hi_dof"].as_f64().unwrap() - 7.3778 / 2.0).abs() < 1e-9);
        assert_eq!(c["mu"], 0.7);
        assert_eq!(c["timestamp"]["sec"], 5);
        // A reference of another stamp gives no error; a step without update no NIS.
        let mut none = m.clone();
        none.measurement = "none".into();
        let c: Value = serde_json::from_slice(&consistency(
            &none,
            Some(&reference(4_990_000_000, [0.0; 3])),
        ))
        .unwrap();
        assert!(c.get("error_deg").is_none());
        assert!(c.get("nis").is_none());
    }

    #[test]
    fn the_deriver_sends_enu_once_per_vehicle_and_pairs_state_with_its_reference() {
        let mut d = Deriver::default();
        let r = serde_json::to_vec(&reference(10, [0.0, 0.0, 10.0])).unwrap();
        let s = serde_json::to_vec(&state(10, [0.0, 0.0, 12.0])).unwrap();
        assert_eq!(d.derive("p/a/reference", Topic::Reference, &r).len(), 1);
        let first = d.derive("p/a/state", Topic::State, &s);
        let kinds: Vec<_> = first.iter().map(|(c, _)| *c).collect();
        assert_eq!(
            kinds,
            [
                FoxgloveChannel::Tf,
                FoxgloveChannel::Tf,
                FoxgloveChannel::Consistency
            ]
        );
        let json = |d: &[u8]| serde_json::from_slice::<Value>(d).unwrap();
        assert_eq!(json(&first[0].1)["child_frame_id"], "ned");
        assert_eq!(json(&first[1].1)["child_frame_id"], "a/body");
        assert!((json(&first[2].1)["error_deg"]["yaw"].as_f64().unwrap() - 2.0).abs() < 1e-12);
        // The second state of `a` has no `enu`; vehicle `b`'s first has, and no reference:
        // its consistency message waits for one, and the end of the file writes it.
        assert_eq!(d.derive("p/a/state", Topic::State, &s).len(), 2);
        let b = d.derive("p/b/state", Topic::State, &s);
        assert_eq!(b.len(), 2);
        let rest = d.finish();
        assert_eq!(rest.len(), 1);
        assert_eq!(rest[0].0, "p/b");
        assert!(json(&rest[0].1[0].1).get("error_deg").is_none());
        // Not our JSON: nothing, and no panic.
        assert!(d.derive("p/a/state", Topic::State, b"{").is_empty());
    }

    fn consistency_json(out: &Derived) -> Vec<Value> {
        out.iter()
            .filter(|(c, _)| *c == FoxgloveChannel::Consistency)
            .map(|(_, b)| serde_json::from_slice(b).unwrap())
            .collect()
    }

    #[test]
    fn a_state_that_comes_before_its_reference_still_gets_its_error() {
        let mut d = Deriver::default();
        let (s1, r1) = (state(10, [0.0, 0.0, 12.0]), reference(10, [0.0, 0.0, 10.0]));
        let (s2, r2) = (state(20, [0.0, 0.0, 13.0]), reference(20, [0.0, 0.0, 10.0]));
        // In order: paired at once.
        d.derive_from("p/a/reference", Source::Reference(&r1));
        let out = d.derive_from("p/a/state", Source::State(&s1));
        let c = consistency_json(&out);
        assert!((c[0]["error_deg"]["yaw"].as_f64().unwrap() - 2.0).abs() < 1e-12);
        // The state first: it waits, and its reference brings its consistency message.
        let out = d.derive_from("p/a/state", Source::State(&s2));
        assert!(consistency_json(&out).is_empty());
        let out = d.derive_from("p/a/reference", Source::Reference(&r2));
        assert_eq!(out[0].0, FoxgloveChannel::Tf);
        let c = consistency_json(&out);
        assert_eq!(c.len(), 1);
        assert!((c[0]["error_deg"]["yaw"].as_f64().unwrap() - 3.0).abs() < 1e-12);
        // A state older than the newest reference and without its own: at once, no error.
        let out = d.derive_from("p/a/state", Source::State(&state(15, [0.0; 3])));
        let c = consistency_json(&out);
        assert_eq!(c.len(), 1);
        assert!(c[0].get("error_deg").is_none());
        // A state whose reference never comes is written at the end of the file.
        d.derive_from("p/a/state", Source::State(&state(30, [0.0; 3])));
        let rest = d.finish();
        assert_eq!(rest.len(), 1);
        assert_eq!(rest[0].0, "p/a");
        let c = consistency_json(&rest[0].1);
        assert_eq!(c.len(), 1);
        assert_eq!(c[0]["timestamp"]["sec"], 0);
        assert!(c[0].get("error_deg").is_none());
        assert!(d.finish().is_empty());
    }

    /// Through the file writer, read back with the `mcap` crate: states written before their
    /// references (every other pair reversed) all get their error, and the one whose
    /// reference never came is in the file after `finish`.
    #[test]
    fn the_written_file_pairs_reversed_states_and_references() {
        let dir = std::env::temp_dir().join(format!("spinatt-pairing-{}", std::process::id()));
        let path = dir.join("pairs.mcap");
        let mut out = crate::mcap_out::McapOut::create(&path, "test").unwrap();
        let n = 100u64;
        for i in 1..=n {
            let s = serde_json::to_vec(&state(i * 10, [0.0, 0.0, 11.0])).unwrap();
            let r = serde_json::to_vec(&reference(i * 10, [0.0, 0.0, 10.0])).unwrap();
            let mut pair = [
                ("p/a/state", Topic::State, s),
                ("p/a/reference", Topic::Reference, r),
            ];
            if i % 2 == 0 {
                pair.reverse();
            }
            for (key, topic, data) in pair {
                out.write(key, topic, i, i, i * 10, &data).unwrap();
            }
        }
        let last = serde_json::to_vec(&state((n + 1) * 10, [0.0; 3])).unwrap();
        out.write("p/a/state", Topic::State, n + 1, n + 1, (n + 1) * 10, &last)
            .unwrap();
        out.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let (mut with_error, mut without) = (0, 0);
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            let m = m.unwrap();
            if m.channel.topic == "p/a/foxglove/consistency" {
                let v: Value = serde_json::from_slice(&m.data).unwrap();
                match v.get("error_deg") {
                    Some(e) => {
                        assert!((e["yaw"].as_f64().unwrap() - 1.0).abs() < 1e-12);
                        with_error += 1;
                    }
                    None => without += 1,
                }
            }
        }
        assert_eq!((with_error, without), (n, 1));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_vehicle_without_references_gets_every_consistency_message_in_order() {
        let mut d = Deriver::default();
        let mut stamps = Vec::new();
        let n = PAIRING_WINDOW as u64 + 10;
        for i in 1..=n {
            let out = d.derive_from("p/b/state", Source::State(&state(i, [0.0; 3])));
            let c = consistency_json(&out);
            // The first states wait for a reference; once that many came without one, they
            // go out together and the rest at once.
            if i <= PAIRING_WINDOW as u64 {
                assert!(c.is_empty(), "{i}");
            } else if i == PAIRING_WINDOW as u64 + 1 {
                assert_eq!(c.len(), PAIRING_WINDOW + 1);
            } else {
                assert_eq!(c.len(), 1);
            }
            stamps.extend(c.iter().map(|m| m["timestamp"]["nsec"].as_u64().unwrap()));
        }
        assert_eq!(stamps, (1..=n).collect::<Vec<_>>());
        assert!(d.finish().is_empty());
    }
}
