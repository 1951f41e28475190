//! Zenoh options shared by both binaries (one `clap` struct, flattened into each command).

use clap::{Args, ValueEnum};
use std::path::PathBuf;

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ZenohMode {
    Peer,
    Client,
    Router,
}

impl ZenohMode {
    fn name(self) -> &'static str {
        match self {
            Self::Peer => "peer",
            Self::Client => "client",
            Self::Router => "router",
        }
    }
}

/// How this process joins the zenoh network. Without `--zenoh-config` the defaults are a peer
/// with multicast scouting off; with one, only the flags given here change it.
#[derive(Debug, Clone, Args)]
pub struct ZenohArgs {
    /// Zenoh mode (default: the configuration file's, else peer).
    #[arg(long, value_enum)]
    pub mode: Option<ZenohMode>,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447` (repeatable).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Endpoints to connect to, e.g. `tcp/192.168.1.10:7447` (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
    /// A zenoh configuration file (JSON5: TLS, credentials, …, as `ground certs` writes
    /// them); the options given here are applied on top of it.
    #[arg(long = "zenoh-config", id = "zenoh_config")]
    pub config: Option<PathBuf>,
    /// Enable multicast scouting (off by default so that loopback works anywhere; a
    /// configuration file decides otherwise).
    #[arg(long, id = "zenoh_multicast_scouting")]
    pub multicast_scouting: bool,
    /// Key prefix.
    #[arg(long, id = "zenoh_prefix", default_value = crate::keys::DEFAULT_PREFIX)]
    pub prefix: String,
}

#[derive(Debug, thiserror::Error)]
pub enum NetError {
    #[error("zenoh configuration: {0}")]
    Config(String),
}

impl ZenohArgs {
    /// Loopback defaults for one process that listens.
    pub fn listening_on(endpoint: &str) -> Self {
        Self {
            mode: None,
            listen: vec![endpoint.into()],
            connect: vec![],
            config: None,
            multicast_scouting: false,
            prefix: crate::keys::DEFAULT_PREFIX.into(),
        }
    }

    /// Loopback defaults for one process that connects.
    pub fn connecting_to(endpoint: &str) -> Self {
        Self {
            mode: None,
            listen: vec![],
            connect: vec![endpoint.into()],
            config: None,
            multicast_scouting: false,
            prefix: crate::keys::DEFAULT_PREFIX.into(),
        }
    }

    /// The zenoh configuration these options describe.
    pub fn to_config(&self) -> Result<zenoh::Config, NetError> {
        let err = |e: zenoh::Error| NetError::Config(e.to_string());
        let mut cfg = match &self.config {
            Some(path) => zenoh::Config::from_file(path)
                .map_err(|e| NetError::Config(format!("{}: {e}", path.display())))?,
            None => zenoh::Config::default(),
        };
        match (self.mode, &self.config) {
            (Some(m), _) => cfg
                .insert_json5("mode", &format!("\"{}\"", m.name()))
                .map_err(err)?,
            (None, None) => cfg.insert_json5("mode", "\"peer\"").map_err(err)?,
            (None, Some(_)) => {}
        }
        if !self.listen.is_empty() {
            cfg.insert_json5(
                "listen/endpoints",
                &serde_json::to_string(&self.listen).unwrap_or_default(),
            )
            .map_err(err)?;
        }
        if !self.connect.is_empty() {
            cfg.insert_json5(
                "connect/endpoints",
                &serde_json::to_string(&self.connect).unwrap_or_default(),
            )
            .map_err(err)?;
        }
        if self.multicast_scouting || self.config.is_none() {
            cfg.insert_json5(
                "scouting/multicast/enabled",
                if self.multicast_scouting {
                    "true"
                } else {
                    "false"
                },
            )
            .map_err(err)?;
        }
        Ok(cfg)
    }

    /// The configuration for `mode` (a router's, whatever the flags say).
    pub fn to_config_as(&self, mode: ZenohMode) -> Result<zenoh::Config, NetError> {
        Self {
            mode: Some(mode),
            ..self.clone()
        }
        .to_config()
    }
}

/// Why a configuration must not listen where it says it will: a listener on an address other
/// hosts reach, without TLS or without user/password authentication.
pub fn exposed_listeners(cfg: &zenoh::Config) -> Vec<String> {
    let listen: Vec<String> = cfg
        .get_json("listen/endpoints")
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .map(|v| {
            // A list, or per-mode lists ({"router": [...], ...}).
            let mut out = Vec::new();
            let mut collect = |x: &serde_json::Value| {
                if let Some(a) = x.as_array() {
                    out.extend(a.iter().filter_map(|e| e.as_str().map(str::to_string)));
                }
            };
            match &v {
                serde_json::Value::Object(m) => m.values().for_each(&mut collect),
                other => collect(other),
            }
            out
        })
        .unwrap_or_default();
    let has = |path: &str| {
        cfg.get_json(path)
            .ok()
            .is_some_and(|t| t != "null" && !t.is_empty())
    };
    let auth = has("transport/auth/usrpwd/dictionary_file");
    let tls = has("transport/link/tls/listen_certificate");
    let mut problems = Vec::new();
    for e in listen {
        let (proto, addr) = e.split_once('/').unwrap_or(("", e.as_str()));
        let host = addr
            .split('#')
            .next()
            .unwrap_or(addr)
            .rsplit_once(':')
            .map_or(addr, |(h, _)| h)
            .trim_start_matches('[')
            .trim_end_matches(']');
        let loopback = host == "localhost"
            || host
                .parse::<std::net::IpAddr>()
                .is_ok_and(|ip| ip.is_loopback());
        if loopback {
            continue;
        }
        let mut why = Vec::new();
        if !(proto == "tls" && tls) {
            why.push("not TLS (anyone on the path reads and alters the telemetry)");
        }
        if !auth {
            why.push("no user/password dictionary (anyone who reaches it can join)");
        }
        if !why.is_empty() {
            problems.push(format!("{e}: {}", why.join("; ")));
        }
    }
    problems
}

/// A free TCP port on loopback (bound, then released).
pub fn free_loopback_port() -> std::io::Result<u16> {
    let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(listener.local_addr()?.port())
}
