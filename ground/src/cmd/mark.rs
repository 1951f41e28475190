//! `ground mark`: mark a window in a live run.

use anyhow::{Result, bail};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The vehicle id.
    #[arg(default_value = "car1")]
    vehicle: String,
    #[arg(long)]
    label: String,
    /// Start: now, seconds from now (-30: half a minute ago), or a UTC time.
    #[arg(long, default_value = "now", allow_hyphen_values = true)]
    from: ground::mark::MarkTime,
    /// End (default: the start).
    #[arg(long, allow_hyphen_values = true)]
    to: Option<ground::mark::MarkTime>,
    #[arg(long, default_value = "")]
    note: String,
    #[command(flatten)]
    zenoh: shared::net::ZenohArgs,
}

pub async fn run(a: Args) -> Result<()> {
    if !shared::keys::valid_vehicle_id(&a.vehicle) {
        bail!("vehicle id {:?} must be one key chunk", a.vehicle);
    }
    let session = zenoh::open(a.zenoh.to_config()?)
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let m = ground::mark::mark(
        &session,
        &ground::mark::MarkOptions {
            prefix: a.zenoh.prefix.clone(),
            vehicle: a.vehicle.clone(),
            label: a.label,
            note: a.note,
            from: a.from,
            to: a.to,
            wait: std::time::Duration::from_secs(5),
        },
    )
    .await?;
    // Let the put leave before the session closes.
    tokio::time::sleep(std::time::Duration::from_millis(300)).await;
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    eprintln!(
        "marked {} run {:016x}: {:.2}–{:.2} s onboard time, {:?} ({})",
        a.vehicle,
        m.run_id,
        m.start_ns as f64 * 1e-9,
        m.end_ns as f64 * 1e-9,
        m.label,
        m.note
    );
    Ok(())
}
