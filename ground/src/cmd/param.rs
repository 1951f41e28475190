//! `ground param`: read and change a running vehicle's estimator parameters over zenoh (the
//! onboard's queryable `<prefix>/<vehicle>/param/**`), as QGroundControl does with the MAVLink
//! parameter protocol: a change is answered by the value now in force, or refused with the
//! reason.

use anyhow::{Result, anyhow, bail};
use serde_json::Value;
use shared::keys::VehicleKeys;

#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct Args {
    /// The vehicle id.
    vehicle: String,
    /// list | get KEY | set KEY VALUE (KEY is `section.field`, e.g. `low_dynamic.tilt_sigma_deg`;
    /// VALUE JSON or text).
    #[arg(value_enum)]
    action: ActionKind,
    /// `section.field` (get, set).
    key: Option<String>,
    /// The new value (set).
    value: Option<String>,
    /// One JSON object on stdout.
    #[arg(long)]
    json: bool,
    /// How long to wait for the vehicle's answer, s.
    #[arg(long, default_value_t = 5.0, value_parser = shared::cli::positive_seconds)]
    timeout_s: f64,
    #[command(flatten)]
    zenoh: shared::net::ZenohArgs,
}

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum ActionKind {
    /// Every parameter and its value.
    List,
    /// One parameter.
    Get,
    /// Change one parameter; applied between two steps, answered with the value in force.
    Set,
}

#[derive(Debug)]
enum Action {
    List,
    Get { key: String },
    Set { key: String, value: String },
}

fn action(a: &Args) -> Result<Action> {
    Ok(match (a.action, &a.key, &a.value) {
        (ActionKind::List, None, None) => Action::List,
        (ActionKind::Get, Some(key), None) => Action::Get { key: key.clone() },
        (ActionKind::Set, Some(key), Some(value)) => Action::Set {
            key: key.clone(),
            value: value.clone(),
        },
        _ => bail!("expected `list`, `get KEY` or `set KEY VALUE`"),
    })
}

pub async fn run(a: Args) -> Result<()> {
    if !shared::keys::valid_vehicle_id(&a.vehicle) {
        bail!("vehicle id {:?} must be one key chunk", a.vehicle);
    }
    let keys = VehicleKeys::new(&a.zenoh.prefix, &a.vehicle);
    let act = action(&a)?;
    let (op, payload) = match &act {
        Action::List => ("list".to_string(), None),
        Action::Get { key } => (format!("get/{key}"), None),
        Action::Set { key, value } => (
            format!("set/{key}"),
            Some(serde_json::to_string(&shared::messages::ParamSetRequest {
                value: value.clone(),
                by: ground::mark::who(),
            })?),
        ),
    };
    let session = zenoh::open(a.zenoh.to_config()?)
        .await
        .map_err(|e| anyhow!("zenoh: {e}"))?;
    let answer = ask(&session, &keys.param(&op), payload, a.timeout_s).await;
    session.close().await.map_err(|e| anyhow!("zenoh: {e}"))?;
    let v = match answer? {
        Some(v) => v,
        None => bail!(
            "{} did not answer within {} s: is it live (and may this user query it)?",
            a.vehicle,
            a.timeout_s
        ),
    };
    if a.json {
        println!("{v}");
        return Ok(());
    }
    match &act {
        Action::List => {
            if let Some(Value::Object(params)) = v.get("params") {
                for (k, val) in params {
                    println!("{k:<48} {val}");
                }
            }
        }
        Action::Get { .. } => println!("{} = {}", v["key"].as_str().unwrap_or(""), v["value"]),
        Action::Set { .. } => println!(
            "{} = {} (was {}), in force from onboard time {:.3} s",
            v["key"].as_str().unwrap_or(""),
            v["value"],
            v["previous"],
            v["stamp_ns"].as_f64().unwrap_or(0.0) * 1e-9
        ),
    }
    Ok(())
}

/// How long to wait before asking again after a query that found no route.
const ASK_AGAIN_AFTER: std::time::Duration = std::time::Duration::from_millis(100);

/// One query; the vehicle's answer (`None`: none came within the timeout), its refusal as the
/// error.
///
/// A query that zenoh finishes with no reply long before its timeout never reached a queryable:
/// the router had no route for it yet (zenoh issue #2767, seen here right after a session
/// opens through a TLS router under load). It is asked again until the timeout. A query that
/// reached the vehicle is always answered, with the value or the refusal, so it is not repeated.
async fn ask(
    session: &zenoh::Session,
    key: &str,
    payload: Option<String>,
    timeout_s: f64,
) -> Result<Option<Value>> {
    let deadline = tokio::time::Instant::now() + std::time::Duration::from_secs_f64(timeout_s);
    let reply = loop {
        let left = deadline.saturating_duration_since(tokio::time::Instant::now());
        if left.is_zero() {
            return Ok(None);
        }
        let mut get = session.get(key).timeout(left);
        if let Some(p) = &payload {
            get = get.payload(p.clone());
        }
        let replies = get.await.map_err(|e| anyhow!("zenoh: {e}"))?;
        if let Ok(reply) = replies.recv_async().await {
            break reply;
        }
        tokio::time::sleep(ASK_AGAIN_AFTER.min(left)).await;
    };
    match reply.result() {
        Ok(sample) => Ok(Some(serde_json::from_slice(&sample.payload().to_bytes())?)),
        Err(e) => {
            let v: Value = serde_json::from_slice(&e.payload().to_bytes()).unwrap_or_else(|_| {
                Value::String(String::from_utf8_lossy(&e.payload().to_bytes()).into())
            });
            bail!(
                "refused: {}",
                v.get("error")
                    .and_then(Value::as_str)
                    .unwrap_or(&v.to_string())
            )
        }
    }
}
