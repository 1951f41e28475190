//! `ground mark [VEHICLE] --label TEXT [--from T] [--to T] [--note TEXT]`: marks a window in a
//! live run. The annotation goes over zenoh to `<prefix>/<vehicle>/annotation`, where the
//! running recorder writes it into its recording (with its own window id) and shows it in the
//! viewer at once. Times are wall-clock (`now`, `-30` = 30 s ago, or a UTC time), mapped to the
//! vehicle's onboard time through its latest state; the note says who marked it.

use shared::keys::{VehicleKeys, parse_alive};
use shared::messages::{AnnotationKind, AnnotationMsg, Decoded, Topic};
use std::time::Duration;

#[derive(Debug, thiserror::Error)]
pub enum MarkError {
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("{0}")]
    Run(String),
}

/// A time of `ground mark`: now, seconds relative to now, or a UTC time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MarkTime {
    /// Seconds relative to now (≤ 0 in the past).
    Relative(f64),
    /// ns since the UNIX epoch.
    Unix(i128),
}

impl std::str::FromStr for MarkTime {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "now" {
            return Ok(Self::Relative(0.0));
        }
        if let Ok(v) = s.parse::<f64>() {
            return if v.is_finite() && v.abs() <= 86_400.0 {
                Ok(Self::Relative(v))
            } else {
                Err(format!(
                    "{s:?}: seconds from now must be finite, within a day"
                ))
            };
        }
        shared::time::parse_utc(s).map(Self::Unix).ok_or_else(|| {
            format!(
                "{s:?}: expected now, seconds from now (-30) or a UTC time (2026-12-14T18:42:40Z)"
            )
        })
    }
}

impl MarkTime {
    fn unix_ns(self, now_unix_ns: u64) -> i128 {
        match self {
            Self::Relative(s) => i128::from(now_unix_ns) + (s * 1e9) as i128,
            Self::Unix(t) => t,
        }
    }
}

/// Who marks: `user@host`.
pub fn who() -> String {
    let user = std::env::var("USER").unwrap_or_else(|_| "someone".into());
    let host = std::fs::read_to_string("/etc/hostname")
        .ok()
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| "unknown".into());
    format!("{user}@{host}")
}

/// What to mark.
#[derive(Debug, Clone)]
pub struct MarkOptions {
    pub prefix: String,
    pub vehicle: String,
    pub label: String,
    pub note: String,
    pub from: MarkTime,
    pub to: Option<MarkTime>,
    /// How long to wait for the vehicle's liveliness and a state.
    pub wait: Duration,
}

/// Finds the vehicle's live run and its clock, sends the window, returns it.
pub async fn mark(session: &zenoh::Session, o: &MarkOptions) -> Result<AnnotationMsg, MarkError> {
    let zerr = |e: zenoh::Error| MarkError::Zenoh(e.to_string());
    let keys = VehicleKeys::new(&o.prefix, &o.vehicle);
    // The live run: its liveliness token.
    let replies = session
        .liveliness()
        .get(format!("{}/{}/alive/*", o.prefix, o.vehicle))
        .timeout(o.wait)
        .await
        .map_err(zerr)?;
    let mut runs = Vec::new();
    while let Ok(r) = replies.recv_async().await {
        if let Ok(s) = r.result()
            && let Some((_, run)) = parse_alive(&o.prefix, s.key_expr().as_str())
        {
            runs.push(run);
        }
    }
    runs.sort_unstable();
    runs.dedup();
    let run_id = match runs.as_slice() {
        [one] => *one,
        [] => {
            return Err(MarkError::Run(format!(
                "{} is not live (no liveliness token under {}/{}/alive/)",
                o.vehicle, o.prefix, o.vehicle
            )));
        }
        many => {
            return Err(MarkError::Run(format!(
                "{} has {} live runs ({}): a second onboard with the same id",
                o.vehicle,
                many.len(),
                many.iter()
                    .map(|r| format!("{r:016x}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            )));
        }
    };
    // Its clock: a state of that run, acquired at a known wall time.
    let states = session
        .declare_subscriber(keys.topic(Topic::State))
        .await
        .map_err(zerr)?;
    let deadline = tokio::time::Instant::now() + o.wait;
    let state = loop {
        let s = tokio::time::timeout_at(deadline, states.recv_async())
            .await
            .map_err(|_| {
                MarkError::Run(format!(
                    "no state from {} within {:.0} s",
                    o.vehicle,
                    o.wait.as_secs_f64()
                ))
            })?
            .map_err(|e| MarkError::Zenoh(e.to_string()))?;
        if let Ok(Decoded::State(m)) = Decoded::from_json(Topic::State, &s.payload().to_bytes())
            && m.run_id == run_id
            && m.acquired_unix_ns > 0
        {
            break m;
        }
    };
    let now = onboard::telemetry::unix_ns();
    let to_stamp = |t: MarkTime| -> u64 {
        let d = t.unix_ns(now) - i128::from(state.acquired_unix_ns);
        (i128::from(state.stamp_ns) + d).clamp(0, i128::from(u64::MAX)) as u64
    };
    let start_ns = to_stamp(o.from);
    let end_ns = to_stamp(o.to.unwrap_or(o.from));
    if end_ns < start_ns {
        return Err(MarkError::Run("--to is before --from".into()));
    }
    let by = format!("marked by {}", who());
    let a = AnnotationMsg {
        stamp_ns: end_ns,
        seq: 0,
        run_id,
        id: 0,
        start_ns,
        end_ns,
        kind: AnnotationKind::User,
        label: o.label.clone(),
        note: if o.note.is_empty() {
            by
        } else {
            format!("{} ({by})", o.note)
        },
    };
    let data = serde_json::to_vec(&a).map_err(|e| MarkError::Run(e.to_string()))?;
    session
        .put(keys.topic(Topic::Annotation), data)
        .encoding(zenoh::bytes::Encoding::APPLICATION_JSON)
        .await
        .map_err(zerr)?;
    Ok(a)
}
