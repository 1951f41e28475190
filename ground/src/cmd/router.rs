//! `ground router`: a zenoh router.

use super::*;
use anyhow::{Result, bail};
use shared::net::ZenohArgs;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Listen without TLS and authentication on an address other hosts reach (refused
    /// otherwise).
    #[arg(long)]
    insecure: bool,
    /// Listen on --listen (default: tcp/127.0.0.1:7447 without a configuration file), with
    /// --zenoh-config's TLS, credentials and access control.
    #[command(flatten)]
    zenoh: ZenohArgs,
    /// Stop after this many seconds (default: at Ctrl-C / SIGTERM).
    #[arg(long, value_parser = shared::cli::positive_seconds)]
    duration_s: Option<f64>,
}

pub async fn run(a: Args) -> Result<()> {
    let mut args = a.zenoh.clone();
    if args.listen.is_empty() && args.config.is_none() {
        args.listen = vec!["tcp/127.0.0.1:7447".into()];
    }
    let cfg = args.to_config_as(shared::net::ZenohMode::Router)?;
    let exposed = shared::net::exposed_listeners(&cfg);
    if !exposed.is_empty() {
        let list = exposed.join("\n  ");
        if a.insecure {
            eprintln!("warning: --insecure: listening without TLS and authentication on\n  {list}");
        } else {
            bail!(
                "refusing to listen where other hosts reach it without TLS and authentication:\n  {list}\n\
                 Give a configuration with both (`ground certs --out DIR --host NAME` writes one: \
                 `ground router --zenoh-config DIR/router.json5`), listen on loopback only, or \
                 accept the risk with --insecure."
            );
        }
    }
    let listening = cfg.get_json("listen/endpoints").unwrap_or_default();
    let session = zenoh::open(cfg)
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    eprintln!("router listening on {listening}");
    match a.duration_s {
        Some(d) => {
            tokio::select! { _ = tokio::time::sleep(std::time::Duration::from_secs_f64(d)) => {}, _ = shutdown_signal() => {} }
        }
        None => shutdown_signal().await,
    }
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    Ok(())
}
