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

/// How this process joins the zenoh network.
#[derive(Debug, Clone, Args)]
pub struct ZenohArgs {
    /// Zenoh mode.
    #[arg(long, value_enum, default_value_t = ZenohMode::Peer)]
    pub mode: ZenohMode,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447` (repeatable).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Endpoints to connect to, e.g. `tcp/192.168.1.10:7447` (repeatable).
    #[arg(long)]
    pub connect: Vec<String>,
    /// A zenoh configuration file (JSON5); the options above override it.
    #[arg(long = "zenoh-config")]
    pub config: Option<PathBuf>,
    /// Enable multicast scouting (off by default so that loopback works anywhere).
    #[arg(long)]
    pub multicast_scouting: bool,
    /// Key prefix.
    #[arg(long, default_value = crate::keys::DEFAULT_PREFIX)]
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
            mode: ZenohMode::Peer,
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
            mode: ZenohMode::Peer,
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
            Some(path) => zenoh::Config::from_file(path).map_err(err)?,
            None => zenoh::Config::default(),
        };
        cfg.insert_json5("mode", &format!("\"{}\"", self.mode.name()))
            .map_err(err)?;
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
        cfg.insert_json5(
            "scouting/multicast/enabled",
            if self.multicast_scouting {
                "true"
            } else {
                "false"
            },
        )
        .map_err(err)?;
        Ok(cfg)
    }
}

/// A free TCP port on loopback (bound, then released).
pub fn free_loopback_port() -> std::io::Result<u16> {
    let listener = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(listener.local_addr()?.port())
}
