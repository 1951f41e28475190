//! `ground replay`: a recording published back onto zenoh.

use super::*;
use anyhow::Result;
use ground::review::TimeArg;
use shared::net::ZenohArgs;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

#[derive(Debug, clap::Args)]
pub struct Args {
    recording: PathBuf,
    /// × real time.
    #[arg(long, default_value_t = 1.0, value_parser = shared::cli::positive_factor)]
    rate: f64,
    /// Start again at the end (until Ctrl-C).
    #[arg(long = "loop")]
    looped: bool,
    /// Stop after this many passes of --loop.
    #[arg(long, value_parser = shared::cli::count)]
    passes: Option<u32>,
    /// Start: seconds from the recording start, or a UTC time.
    #[arg(long)]
    from: Option<TimeArg>,
    /// End: seconds from the recording start, or a UTC time.
    #[arg(long)]
    to: Option<TimeArg>,
    /// Also publish the recorded annotation messages.
    #[arg(long)]
    with_annotations: bool,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

pub async fn run(a: Args) -> Result<()> {
    let session = zenoh::open(a.zenoh.to_config()?)
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    // Give subscribers a moment to meet the new session.
    tokio::time::sleep(std::time::Duration::from_millis(500)).await;
    let stop = Arc::new(AtomicBool::new(false));
    let stop_on_signal = stop.clone();
    tokio::spawn(async move {
        shutdown_signal().await;
        stop_on_signal.store(true, std::sync::atomic::Ordering::Relaxed);
    });
    let prefix = (a.zenoh.prefix != shared::keys::DEFAULT_PREFIX).then(|| a.zenoh.prefix.clone());
    let opts = ground::replay::ReplayOptions {
        path: a.recording.clone(),
        rate: a.rate,
        looped: a.looped,
        from: a.from,
        to: a.to,
        prefix,
        with_annotations: a.with_annotations,
        max_passes: a.passes.map(u64::from),
    };
    let s = ground::replay::replay(&session, &opts, stop).await?;
    if let Some(d) = &s.damage {
        eprintln!("note: the recording is truncated ({d}); replayed what precedes the damage");
    }
    let total: u64 = s.published.values().sum();
    eprintln!("replayed {} messages in {} pass(es)", total, s.passes);
    for (k, n) in &s.published {
        eprintln!("  {k:<34} {n:>8}");
    }
    println!("{}", serde_json::to_string(&s)?);
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    Ok(())
}
