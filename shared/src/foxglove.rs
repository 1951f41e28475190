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

use crate::messages::{AnnotationMsg, EventMsg, ReferenceMsg, Severity, StateMsg, Topic};
use serde_json::{Map, Value, json};
use std::collections::{HashMap, HashSet};

/// `foxglove.FrameTransform`, from `@foxglove/schemas` 1.6.4 (`shared/foxglove-schemas/`).
pub const FRAME_TRANSFORM_SCHEMA: &str = include_str!("../foxglove-schemas/FrameTransform.json");
/// `foxglove.Log`, from `@foxglove/schemas` 1.6.4.
pub const LOG_SCHEMA: &str = include_str!("../foxglove-schemas/Log.json");
/// `spinatt.Consistency`: ours, documented in its schema.
pub const CONSISTENCY_SCHEMA: &str = include_str!("../foxglove-schemas/spinatt.Consistency.json");

/// The ±1.96 σ band is left out while it is wider than this, ° (the first seconds, from the
/// initial yaw σ, would set a plot's scale); the Rerun viewer does the same.
pub const MAX_BAND_DEG: f64 = 5.0;

/// The derived channels, by the last chunks of their keys.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FoxgloveChannel {
    Tf,
    Log,
    Consistency,
}

impl FoxgloveChannel {
    pub const ALL: [Self; 3] = [Self::Tf, Self::Log, Self::Consistency];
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

fn time(stamp_ns: u64) -> Value {
    json!({ "sec": stamp_ns / 1_000_000_000, "nsec": stamp_ns % 1_000_000_000 })
}

fn transform(stamp_ns: u64, parent: &str, child: &str, q_wxyz: [f64; 4]) -> Value {
    json!({
        "timestamp": time(stamp_ns),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": { "x": 0.0, "y": 0.0, "z": 0.0 },
        "rotation": { "x": q_wxyz[1], "y": q_wxyz[2], "z": q_wxyz[3], "w": q_wxyz[0] },
    })
}

/// q_enu_from_ned: x_enu = y_ned, y_enu = x_ned, z_enu = −z_ned (w, x, y, z).
const Q_ENU_FROM_NED: [f64; 4] = [
    0.0,
    std::f64::consts::FRAC_1_SQRT_2,
    std::f64::consts::FRAC_1_SQRT_2,
    0.0,
];

fn log(stamp_ns: u64, level: u8, name: String, message: String) -> Value {
    json!({
        "timestamp": time(stamp_ns),
        "level": level,
        "message": message,
        "name": name,
        "file": "",
        "line": 0,
    })
}

/// Angle difference wrapped to [−180, 180), °.
fn wrap_deg(a: f64) -> f64 {
    (a + 180.0).rem_euclid(360.0) - 180.0
}

/// The `spinatt.Consistency` message of a state (`reference`: the vehicle's reference at the
/// same stamp, if any). JSON has no NaN: a non-finite figure leaves its field out.
pub fn consistency(m: &StateMsg, reference: Option<&ReferenceMsg>) -> Value {
    let mut out = Map::new();
    out.insert("timestamp".into(), time(m.stamp_ns));
    out.insert(
        "mu".into(),
        json!(if m.mu.is_finite() { m.mu } else { 1.0 }),
    );
    if let Some(r) = reference.filter(|r| r.stamp_ns == m.stamp_ns) {
        let e = [
            wrap_deg(m.roll_deg - r.roll_deg),
            wrap_deg(m.pitch_deg - r.pitch_deg),
            wrap_deg(m.yaw_deg - r.yaw_deg),
        ];
        if e.iter().all(|x| x.is_finite()) {
            out.insert(
                "error_deg".into(),
                json!({ "roll": e[0], "pitch": e[1], "yaw": e[2] }),
            );
        }
    }
    let mut band = Map::new();
    for (i, axis) in ["roll", "pitch", "yaw"].iter().enumerate() {
        let b = 1.96 * m.attitude_sigma_deg[i];
        if b > 0.0 && b <= MAX_BAND_DEG {
            band.insert(format!("{axis}_hi"), json!(b));
            band.insert(format!("{axis}_lo"), json!(-b));
        }
    }
    if !band.is_empty() {
        out.insert("band_95_deg".into(), Value::Object(band));
    }
    if m.measurement != "none"
        && m.nis_dof.is_finite()
        && let Some((lo, hi)) = crate::stats::chi2_95(m.dof)
    {
        let dof = f64::from(m.dof);
        out.insert(
            "nis".into(),
            json!({
                "measurement": m.measurement,
                "dof": m.dof,
                "nis_dof": m.nis_dof.max(0.0),
                "chi2_95_lo_dof": lo / dof,
                "chi2_95_hi_dof": hi / dof,
            }),
        );
    }
    Value::Object(out)
}

/// Derives the Foxglove messages of one file's stream of our messages: remembers which
/// vehicles had their first state (they get `enu` → `ned` once) and each vehicle's last
/// reference (the error of a state is against the reference of its stamp).
#[derive(Debug, Default)]
pub struct Deriver {
    started: HashSet<String>,
    last_reference: HashMap<String, ReferenceMsg>,
}

impl Deriver {
    /// The Foxglove messages one of our messages gives (`key`: `<prefix>/<vehicle>/<topic>`).
    pub fn derive(
        &mut self,
        key: &str,
        topic: Topic,
        data: &[u8],
    ) -> Vec<(FoxgloveChannel, Value)> {
        let Some((base, _)) = key.rsplit_once('/') else {
            return Vec::new();
        };
        let vehicle = base.rsplit_once('/').map_or(base, |(_, v)| v);
        match topic {
            Topic::State => {
                let Ok(m) = serde_json::from_slice::<StateMsg>(data) else {
                    return Vec::new();
                };
                let mut out = Vec::with_capacity(3);
                if self.started.insert(base.to_string()) {
                    out.push((
                        FoxgloveChannel::Tf,
                        transform(m.stamp_ns, "enu", "ned", Q_ENU_FROM_NED),
                    ));
                }
                out.push((
                    FoxgloveChannel::Tf,
                    transform(
                        m.stamp_ns,
                        "ned",
                        &format!("{vehicle}/body"),
                        m.q_ned_from_body,
                    ),
                ));
                out.push((
                    FoxgloveChannel::Consistency,
                    consistency(&m, self.last_reference.get(base)),
                ));
                out
            }
            Topic::Reference => {
                let Ok(m) = serde_json::from_slice::<ReferenceMsg>(data) else {
                    return Vec::new();
                };
                let tf = transform(
                    m.stamp_ns,
                    "ned",
                    &format!("{vehicle}/reference"),
                    m.q_ned_from_body,
                );
                self.last_reference.insert(base.to_string(), m);
                vec![(FoxgloveChannel::Tf, tf)]
            }
            Topic::Event => serde_json::from_slice::<EventMsg>(data)
                .map(|m| {
                    let level = match m.severity {
                        Severity::Info => 2,
                        Severity::Warn => 3,
                        Severity::Error => 4,
                    };
                    let kind = serde_json::to_value(m.kind)
                        .ok()
                        .and_then(|v| v.as_str().map(str::to_string))
                        .unwrap_or_default();
                    vec![(
                        FoxgloveChannel::Log,
                        log(m.stamp_ns, level, format!("{vehicle}/{kind}"), m.text),
                    )]
                })
                .unwrap_or_default(),
            Topic::Annotation => serde_json::from_slice::<AnnotationMsg>(data)
                .map(|m| {
                    let kind = serde_json::to_value(m.kind)
                        .ok()
                        .and_then(|v| v.as_str().map(str::to_string))
                        .unwrap_or_default();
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
                })
                .unwrap_or_default(),
            _ => Vec::new(),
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
            p_diag: [0.0; 6],
            mode: Mode::High,
            mu: 0.7,
            measurement: "specific-force".into(),
            residual: [0.0; 3],
            residual_var: [0.0; 3],
            nis: 3.0,
            dof: 2,
            nis_dof: 1.5,
            attitude_sigma_deg: [0.5, 1.0, 4.0],
            mag_disturbed: false,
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
        let c = consistency(&m, Some(&reference(5_000_000_000, [0.5, -2.5, -179.0])));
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
        let c = consistency(&none, Some(&reference(4_990_000_000, [0.0; 3])));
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
        assert_eq!(first[0].1["child_frame_id"], "ned");
        assert_eq!(first[1].1["child_frame_id"], "a/body");
        assert!((first[2].1["error_deg"]["yaw"].as_f64().unwrap() - 2.0).abs() < 1e-12);
        // The second state of `a` has no `enu`; vehicle `b`'s first has, and no reference.
        assert_eq!(d.derive("p/a/state", Topic::State, &s).len(), 2);
        let b = d.derive("p/b/state", Topic::State, &s);
        assert_eq!(b.len(), 3);
        assert!(b[2].1.get("error_deg").is_none());
        // Not our JSON: nothing, and no panic.
        assert!(d.derive("p/a/state", Topic::State, b"{").is_empty());
    }
}
