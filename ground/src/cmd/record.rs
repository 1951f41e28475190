//! `ground record`: record telemetry to MCAP (and Rerun) until Ctrl-C / SIGTERM.

use super::*;
use anyhow::{Result, bail};
use ground::record::{RecordOptions, Recorder, record};
use ground::viz::ViewerTarget;
use shared::net::ZenohArgs;
use std::path::PathBuf;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum MarkKeys {
    Auto,
    On,
    Off,
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A vehicle id, or `all`.
    #[arg(long, default_value = "all")]
    vehicle: String,
    #[arg(long)]
    out: Option<PathBuf>,
    #[arg(long)]
    rrd: Option<PathBuf>,
    /// `spawn`, `none` or a rerun+http://HOST:PORT/proxy URL.
    #[arg(long, default_value = "none")]
    viewer: ViewerTarget,
    /// Stop after this many seconds (default: at Ctrl-C / SIGTERM).
    #[arg(long, value_parser = shared::cli::positive_seconds)]
    duration_s: Option<f64>,
    /// Print the summary as JSON on stdout at the end.
    #[arg(long)]
    json: bool,
    /// Overwrite an existing --out file (refused otherwise).
    #[arg(long)]
    force: bool,
    /// Mark windows from this terminal: Enter starts one (text typed first: its label), Enter
    /// again ends it (text: its note). `auto`: when standard input is a terminal.
    #[arg(long, value_enum, default_value_t = MarkKeys::Auto)]
    mark_keys: MarkKeys,
    #[command(flatten)]
    web: WebArgs,
    #[command(flatten)]
    foxglove: FoxgloveArgs,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

pub async fn run(a: Args) -> Result<()> {
    let vehicle = if a.vehicle == "all" {
        None
    } else {
        Some(a.vehicle.clone())
    };
    if let Some(v) = &vehicle
        && !shared::keys::valid_vehicle_id(v)
    {
        bail!("vehicle id {v:?} must be one key chunk (no '/', '*', '$', '?', '#')");
    }
    let mcap = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("recordings/{}-{}.mcap", a.vehicle, time_tag())));
    let opts = RecordOptions {
        prefix: a.zenoh.prefix.clone(),
        vehicle,
        mcap: mcap.clone(),
        rrd: a.rrd.clone(),
        viewer: a.viewer.clone(),
        status: true,
        force: a.force,
        web: a.web.start()?,
        foxglove: a.foxglove.start().await?,
        terminal_marks: match a.mark_keys {
            MarkKeys::On => true,
            MarkKeys::Off => false,
            MarkKeys::Auto => std::io::IsTerminal::is_terminal(&std::io::stdin()),
        },
    };
    if opts.terminal_marks {
        eprintln!("Enter marks a window (type its label first); Enter again ends it");
    }
    let session = zenoh::open(a.zenoh.to_config()?)
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let recorder = Recorder::new(&opts)?;
    let duration = a.duration_s;
    let stop = async move {
        match duration {
            Some(d) => {
                tokio::select! { _ = tokio::time::sleep(std::time::Duration::from_secs_f64(d)) => {}, _ = shutdown_signal() => {} }
            }
            None => shutdown_signal().await,
        }
    };
    let summary = record(&session, &opts, recorder, stop).await?;
    stop_foxglove(opts.foxglove.clone()).await;
    print_summary(&summary, &mcap, a.rrd.as_deref());
    if a.json {
        println!("{}", serde_json::to_string(&summary)?);
    }
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    Ok(())
}
