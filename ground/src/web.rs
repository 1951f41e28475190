//! The Rerun web viewer served by the ground station (`--web`): the viewer's page and Wasm over
//! HTTP (`--web-port`), the live stream over gRPC (`--grpc-port`), so that a browser is all a
//! remote engineer needs. Any number of browsers may connect; the gRPC server keeps the stream's
//! history (up to `--web-history-mb`, the oldest dropped first, layouts never) so that a browser
//! that comes late gets the run from its start. Both bind to loopback unless told otherwise.

use std::net::{IpAddr, Ipv4Addr, SocketAddr, TcpListener};
use std::sync::Arc;
use std::time::Duration;

#[derive(Debug, thiserror::Error)]
pub enum WebError {
    #[error("cannot serve the web viewer on {addr}: {reason}")]
    Bind { addr: SocketAddr, reason: String },
    #[error("--grpc-url {0:?}: expected rerun+http://HOST:PORT/proxy or rerun+https://…")]
    GrpcUrl(String),
}

/// Where and how to serve.
#[derive(Debug, Clone)]
pub struct WebOptions {
    pub bind: IpAddr,
    pub web_port: u16,
    pub grpc_port: u16,
    /// History kept for browsers that connect late (bytes).
    pub history_bytes: u64,
    /// Page origins besides `localhost`/`127.0.0.1` allowed to read the stream (glob patterns,
    /// `https://ground.example.org`): the page's address behind a reverse proxy.
    pub origins: Vec<String>,
    /// The stream as browsers reach it (behind a proxy: `rerun+https://host:port/proxy`);
    /// default `rerun+http://<bind>:<grpc-port>/proxy` (this machine's name for 0.0.0.0).
    pub grpc_url: Option<String>,
}

impl Default for WebOptions {
    fn default() -> Self {
        Self {
            bind: IpAddr::V4(Ipv4Addr::LOCALHOST),
            web_port: 9090,
            grpc_port: 9876,
            history_bytes: 1 << 30,
            origins: Vec::new(),
            grpc_url: None,
        }
    }
}

/// The servers, alive as long as this is (the commands hold it past the end of a run, so a
/// browser can still open the whole of it).
pub struct WebStation {
    grpc: Arc<rerun::grpc_server::GrpcServerSink>,
    _http: re_web_viewer_server::WebViewerServer,
    page_url: String,
    grpc_url: String,
}

impl std::fmt::Debug for WebStation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WebStation")
            .field("page_url", &self.page_url)
            .field("grpc_url", &self.grpc_url)
            .finish_non_exhaustive()
    }
}

/// Fails early, with the address, when a port is taken (the gRPC server would only log it
/// from its own thread).
fn check_free(addr: SocketAddr) -> Result<(), WebError> {
    TcpListener::bind(addr)
        .map(drop)
        .map_err(|e| WebError::Bind {
            addr,
            reason: e.to_string(),
        })
}

/// `%`-encoding of a URL put into the page's `?url=` query.
fn encode_query(s: &str) -> String {
    s.bytes()
        .map(|b| match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'.' | b'_' | b'~' => {
                (b as char).to_string()
            }
            _ => format!("%{b:02X}"),
        })
        .collect()
}

impl WebStation {
    /// Starts both servers.
    pub fn start(o: &WebOptions) -> Result<Arc<Self>, WebError> {
        let grpc_addr = SocketAddr::new(o.bind, o.grpc_port);
        let web_addr = SocketAddr::new(o.bind, o.web_port);
        check_free(grpc_addr)?;
        check_free(web_addr)?;
        // The address a browser uses: the bound one, or for "any" this machine's name.
        let host = if o.bind.is_unspecified() {
            std::fs::read_to_string("/proc/sys/kernel/hostname")
                .ok()
                .map(|h| h.trim().to_string())
                .filter(|h| !h.is_empty())
                .unwrap_or_else(|| "localhost".into())
        } else {
            match o.bind {
                IpAddr::V6(a) => format!("[{a}]"),
                IpAddr::V4(a) => a.to_string(),
            }
        };
        let grpc_url = match &o.grpc_url {
            Some(u) => {
                let _: rerun::external::re_uri::ProxyUri =
                    u.parse().map_err(|_| WebError::GrpcUrl(u.clone()))?;
                u.clone()
            }
            None => format!("rerun+http://{host}:{}/proxy", o.grpc_port),
        };
        let options = rerun::ServerOptions {
            memory_limit: rerun::MemoryLimit::from_bytes(o.history_bytes),
            cors_allowed_origins: o.origins.clone(),
            ..Default::default()
        };
        let grpc =
            rerun::grpc_server::GrpcServerSink::new(&o.bind.to_string(), o.grpc_port, options)
                .map_err(|e| WebError::Bind {
                    addr: grpc_addr,
                    reason: e.to_string(),
                })?;
        let http =
            re_web_viewer_server::WebViewerServer::new(&o.bind.to_string(), o.web_port.into())
                .map_err(|e| WebError::Bind {
                    addr: web_addr,
                    reason: e.to_string(),
                })?;
        let page_url = format!(
            "http://{host}:{}/?url={}",
            o.web_port,
            encode_query(&grpc_url)
        );
        Ok(Arc::new(Self {
            grpc: Arc::new(grpc),
            _http: http,
            page_url,
            grpc_url,
        }))
    }

    /// The address to open in a browser (the page, told where the stream is).
    pub fn page_url(&self) -> &str {
        &self.page_url
    }

    /// Where browsers read the stream.
    pub fn grpc_url(&self) -> &str {
        &self.grpc_url
    }

    /// A sink for a recording stream: its messages go to the gRPC server, which outlives the
    /// stream (a stream that ends does not end the server while this station lives).
    pub fn sink(&self) -> Box<dyn rerun::sink::LogSink> {
        Box::new(SharedSink(self.grpc.clone()))
    }
}

/// The gRPC server's sink, shared between the station and a recording stream.
struct SharedSink(Arc<rerun::grpc_server::GrpcServerSink>);

impl rerun::sink::LogSink for SharedSink {
    fn send(&self, msg: rerun::log::LogMsg) {
        self.0.send(msg);
    }

    fn flush_blocking(&self, timeout: Duration) -> Result<(), rerun::sink::SinkFlushError> {
        self.0.flush_blocking(timeout)
    }

    fn default_batcher_config(&self) -> rerun::log::ChunkBatcherConfig {
        self.0.default_batcher_config()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn page_url_carries_the_encoded_stream_url() {
        assert_eq!(
            encode_query("rerun+http://localhost:9876/proxy"),
            "rerun%2Bhttp%3A%2F%2Flocalhost%3A9876%2Fproxy"
        );
    }

    #[test]
    fn a_taken_port_is_a_clear_error() {
        let taken = TcpListener::bind("127.0.0.1:0").unwrap();
        let port = taken.local_addr().unwrap().port();
        let o = WebOptions {
            grpc_port: port,
            web_port: 0,
            ..Default::default()
        };
        let e = WebStation::start(&o).unwrap_err().to_string();
        assert!(e.contains(&format!("127.0.0.1:{port}")), "{e}");
    }

    #[test]
    fn a_bad_grpc_url_is_refused() {
        let o = WebOptions {
            grpc_port: 0,
            web_port: 0,
            grpc_url: Some("http://nowhere".into()),
            ..Default::default()
        };
        assert!(matches!(WebStation::start(&o), Err(WebError::GrpcUrl(_))));
    }
}
