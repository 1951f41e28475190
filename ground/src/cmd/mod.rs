//! One file per subcommand, each with its `Args` and `run`; what several share is here
//! (value parsers are `shared::cli`).

use anyhow::Result;

pub mod annotate;
pub mod certs;
pub mod demo;
pub mod info;
pub mod mark;
pub mod merge;
pub mod param;
pub mod record;
pub mod replay;
pub mod report;
pub mod router;
pub mod view;

/// Serving the Rerun web viewer (`record`, `demo`, `view`).
#[derive(Debug, Clone, clap::Args)]
pub struct WebArgs {
    /// Serve the Rerun web viewer with the stream: open the address it prints in a browser
    /// (any number of them; one that comes late gets the history).
    #[arg(long)]
    pub web: bool,
    /// The viewer page's port.
    #[arg(long, default_value_t = 9090, requires = "web")]
    web_port: u16,
    /// The stream's port (gRPC-web: the browser connects there too).
    #[arg(long, default_value_t = 9876, requires = "web")]
    grpc_port: u16,
    /// The address both bind to. Loopback by default: reach it through an SSH tunnel or a
    /// reverse proxy with TLS (README); 0.0.0.0 exposes it, unencrypted, to the network.
    #[arg(long, default_value = "127.0.0.1", requires = "web")]
    bind: std::net::IpAddr,
    /// History kept for browsers that come late (MB; beyond it the oldest goes first).
    #[arg(long, default_value_t = 1024, requires = "web")]
    web_history_mb: u64,
    /// A page origin allowed besides localhost (behind a reverse proxy:
    /// https://ground.example.org); repeatable, `*` globs.
    #[arg(long, requires = "web")]
    web_origin: Vec<String>,
    /// The stream's address as browsers reach it (behind a reverse proxy:
    /// rerun+https://ground.example.org:9877/proxy).
    #[arg(long, requires = "web")]
    grpc_url: Option<String>,
}

impl WebArgs {
    /// Starts the servers when `--web` is given, and says where to point a browser.
    pub fn start(&self) -> Result<Option<std::sync::Arc<ground::web::WebStation>>> {
        if !self.web {
            return Ok(None);
        }
        let station = ground::web::WebStation::start(&ground::web::WebOptions {
            bind: self.bind,
            web_port: self.web_port,
            grpc_port: self.grpc_port,
            history_bytes: self.web_history_mb.saturating_mul(1 << 20),
            origins: self.web_origin.clone(),
            grpc_url: self.grpc_url.clone(),
        })?;
        eprintln!(
            "web viewer: open {}  (stream {})",
            station.page_url(),
            station.grpc_url()
        );
        Ok(Some(station))
    }
}

/// `--foxglove-ws [ADDR:]PORT` (`record`, `demo`).
#[derive(Debug, Clone, clap::Args)]
pub struct FoxgloveArgs {
    /// Serve the recorded channels live over the Foxglove WebSocket protocol (Foxglove app:
    /// Open connection → Foxglove WebSocket → ws://ADDR:PORT). PORT alone binds loopback.
    #[arg(long, value_name = "[ADDR:]PORT", value_parser = parse_foxglove_address)]
    foxglove_ws: Option<std::net::SocketAddr>,
}

fn parse_foxglove_address(s: &str) -> Result<std::net::SocketAddr, String> {
    ground::foxglove_ws::parse_address(s).map_err(|e| e.to_string())
}

impl FoxgloveArgs {
    pub async fn start(&self) -> Result<Option<std::sync::Arc<ground::foxglove_ws::FoxgloveLive>>> {
        let Some(addr) = self.foxglove_ws else {
            return Ok(None);
        };
        let live = ground::foxglove_ws::FoxgloveLive::start(addr).await?;
        eprintln!("foxglove websocket: {}", live.url());
        Ok(Some(std::sync::Arc::new(live)))
    }
}

/// Disconnects the Foxglove clients at the end.
pub async fn stop_foxglove(live: Option<std::sync::Arc<ground::foxglove_ws::FoxgloveLive>>) {
    if let Some(l) = live {
        l.stop().await;
    }
}

/// Keeps a served web viewer up after the work is done, until Ctrl-C / SIGTERM (a browser can
/// still open the whole run).
pub async fn linger(web: Option<std::sync::Arc<ground::web::WebStation>>) {
    if let Some(w) = web {
        eprintln!(
            "web viewer: still serving {} — Ctrl-C to stop",
            w.page_url()
        );
        shutdown_signal().await;
    }
}

/// `YYYYMMDD-HHMMSS` (UTC) for file names.
pub fn time_tag() -> String {
    let utc = shared::time::format_utc(onboard::telemetry::unix_ns() as i64);
    // 2026-12-14T18:42:23.123Z → 20261214-184223
    let digits: String = utc.chars().filter(char::is_ascii_digit).collect();
    format!("{}-{}", &digits[..8], &digits[8..14])
}

pub async fn shutdown_signal() {
    #[cfg(unix)]
    {
        let mut term =
            match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                Ok(t) => t,
                Err(_) => {
                    let _ = tokio::signal::ctrl_c().await;
                    return;
                }
            };
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

pub fn print_summary(
    s: &ground::record::RecordSummary,
    mcap: &std::path::Path,
    rrd: Option<&std::path::Path>,
) {
    eprintln!("recorded {} ({:.1} s)", mcap.display(), s.duration_s);
    if let Some(r) = rrd {
        eprintln!("rerun recording {}", r.display());
    }
    for (k, n) in &s.messages {
        eprintln!("  {k:<32} {n:>8} messages");
    }
    eprintln!(
        "  latency p50 {} ms, p99 {} ms; sequence gaps {}; dropped onboard {}; recovered after link loss {}, unrecoverable {}",
        s.latency_p50_ms.map_or("-".into(), |v| format!("{v:.2}")),
        s.latency_p99_ms.map_or("-".into(), |v| format!("{v:.2}")),
        s.sequence_gaps,
        s.onboard_dropped,
        s.recovered,
        s.unrecovered
    );
    eprintln!(
        "  receive queue: at most {} of {} samples waiting",
        s.max_backlog,
        ground::record::RECEIVE_QUEUE
    );
    for a in &s.annotations {
        eprintln!(
            "  window {:?} {:.2}–{:.2} s: {}",
            a.kind,
            a.start_ns as f64 * 1e-9,
            a.end_ns as f64 * 1e-9,
            a.label
        );
    }
}

pub fn load(path: &std::path::Path) -> Result<shared::recording::Loaded> {
    let l = shared::recording::load(path)?;
    if !l.facts.closed_cleanly || l.facts.repaired.is_some() {
        eprintln!(
            "warning: {}: {}",
            path.display(),
            ground::review::file_state(&l)
        );
    }
    if l.problems.count > 0 {
        eprintln!(
            "warning: {}: {} messages could not be decoded and are skipped; first: {} #{}: {}",
            path.display(),
            l.problems.count,
            l.problems.first[0].key,
            l.problems.first[0].index,
            l.problems.first[0].message
        );
    }
    Ok(l)
}
