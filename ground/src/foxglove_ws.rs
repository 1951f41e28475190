//! The live Foxglove connection (`ground record --foxglove-ws [ADDR:]PORT`): the Foxglove SDK's
//! WebSocket server (protocol `foxglove.sdk.v1`) serving, as they are recorded, the very
//! channels of the MCAP — ours (`spinatt.*`, JSON) and the derived `foxglove/tf`, `foxglove/log`
//! and `foxglove/consistency` — under the same topics and schemas, each message with the MCAP's
//! log time (receive time). The Foxglove app opens `ws://ADDR:PORT` ("Open connection →
//! Foxglove WebSocket") and the layout of `docs/foxglove-layout.json` works on it as on a file.
//! Slow clients lose messages (the SDK's per-client queue); the recording never waits for them.

use foxglove::{Context, PartialMetadata, RawChannel, Schema, WebSocketServerHandle};
use shared::foxglove::FoxgloveChannel;
use shared::keys::VehicleKeys;
use shared::mcap_out::Tap;
use shared::messages::Topic;
use std::collections::HashMap;
use std::net::{IpAddr, Ipv4Addr, SocketAddr};
use std::sync::Arc;

#[derive(Debug, thiserror::Error)]
pub enum FoxgloveWsError {
    #[error("--foxglove-ws {0:?}: expected PORT or ADDR:PORT (127.0.0.1:8765)")]
    Address(String),
    #[error("cannot serve the Foxglove WebSocket on {addr}: {reason}")]
    Start { addr: SocketAddr, reason: String },
}

/// `PORT` (on loopback) or `ADDR:PORT`.
pub fn parse_address(s: &str) -> Result<SocketAddr, FoxgloveWsError> {
    if let Ok(port) = s.parse::<u16>() {
        return Ok(SocketAddr::new(IpAddr::V4(Ipv4Addr::LOCALHOST), port));
    }
    s.parse::<SocketAddr>()
        .map_err(|_| FoxgloveWsError::Address(s.to_string()))
}

/// The running server.
pub struct FoxgloveLive {
    context: Arc<Context>,
    handle: std::sync::Mutex<Option<WebSocketServerHandle>>,
    addr: SocketAddr,
}

impl std::fmt::Debug for FoxgloveLive {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FoxgloveLive")
            .field("addr", &self.addr)
            .finish_non_exhaustive()
    }
}

impl FoxgloveLive {
    /// Starts the server (inside a tokio runtime).
    pub async fn start(addr: SocketAddr) -> Result<Self, FoxgloveWsError> {
        let context = Context::new();
        let handle = context
            .websocket_server()
            .name(crate::WRITER)
            .bind(addr.ip().to_string(), addr.port())
            .start()
            .await
            .map_err(|e| FoxgloveWsError::Start {
                addr,
                reason: e.to_string(),
            })?;
        let addr = SocketAddr::new(addr.ip(), handle.port());
        Ok(Self {
            context,
            handle: std::sync::Mutex::new(Some(handle)),
            addr,
        })
    }

    /// The address it listens on (the port chosen when 0 was asked for).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// What the Foxglove app connects to.
    pub fn url(&self) -> String {
        format!("ws://{}", self.addr)
    }

    /// A tap for the recorder's MCAP writer: every message it writes is served as well.
    pub fn tap(&self) -> Box<dyn Tap> {
        Box::new(LiveTap {
            context: self.context.clone(),
            channels: HashMap::new(),
        })
    }

    /// Stops the server: clients are disconnected (once; later calls do nothing).
    pub async fn stop(&self) {
        let handle = self.handle.lock().ok().and_then(|mut h| h.take());
        if let Some(h) = handle {
            h.stop().wait().await;
        }
    }
}

/// Channels by key, with the MCAP's schemas. A vehicle's first message advertises all of its
/// channels at once: a channel advertised with its first message would lose that message to
/// every client (they subscribe on the advertisement), and a rare one — an annotated window,
/// an event — may be all its channel ever carries.
struct LiveTap {
    context: Arc<Context>,
    channels: HashMap<String, Option<Arc<RawChannel>>>,
}

impl LiveTap {
    fn channel(&mut self, key: &str, schema_name: &str, schema: &dyn Fn() -> Vec<u8>) {
        if !self.channels.contains_key(key) {
            let c = self
                .context
                .channel_builder(key)
                .message_encoding("json")
                .schema(Schema::new(schema_name, "jsonschema", schema()))
                .build_raw()
                .ok();
            self.channels.insert(key.to_string(), c);
        }
    }

    /// `<prefix>/<vehicle>` of one of its keys (ours or a derived Foxglove one).
    fn vehicle_base(key: &str) -> &str {
        FoxgloveChannel::ALL
            .iter()
            .find_map(|c| key.strip_suffix(c.suffix())?.strip_suffix('/'))
            .or_else(|| key.rsplit_once('/').map(|(base, _)| base))
            .unwrap_or(key)
    }

    /// Every channel of the vehicle (those there already are kept).
    fn advertise_vehicle(&mut self, base: &str) {
        if let Some((prefix, vehicle)) = base.rsplit_once('/') {
            let keys = VehicleKeys::new(prefix, vehicle);
            for t in Topic::ALL {
                self.channel(&keys.topic(t), t.schema_name(), &|| {
                    t.json_schema().into_bytes()
                });
            }
        }
        for c in FoxgloveChannel::ALL {
            self.channel(&c.key(base), c.schema_name(), &|| {
                c.schema().as_bytes().to_vec()
            });
        }
    }
}

impl Tap for LiveTap {
    fn message(
        &mut self,
        key: &str,
        schema_name: &str,
        schema: &dyn Fn() -> Vec<u8>,
        log_time_ns: u64,
        data: &[u8],
    ) {
        if !self.channels.contains_key(key) {
            // A key not seen yet: its vehicle's first message (or one outside its channels).
            self.advertise_vehicle(Self::vehicle_base(key));
            self.channel(key, schema_name, schema);
        }
        if let Some(Some(c)) = self.channels.get(key) {
            c.log_with_meta(
                data,
                PartialMetadata {
                    log_time: Some(log_time_ns),
                },
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vehicle_of_a_key() {
        assert_eq!(LiveTap::vehicle_base("spinatt/car1/state"), "spinatt/car1");
        assert_eq!(
            LiveTap::vehicle_base("spinatt/car1/foxglove/tf"),
            "spinatt/car1"
        );
        assert_eq!(LiveTap::vehicle_base("a/b/car1~2/annotation"), "a/b/car1~2");
        assert_eq!(
            LiveTap::vehicle_base("spinatt/foxglove/state"),
            "spinatt/foxglove"
        );
    }

    #[test]
    fn addresses() {
        assert_eq!(
            parse_address("8765").unwrap(),
            "127.0.0.1:8765".parse().unwrap()
        );
        assert_eq!(
            parse_address("0.0.0.0:9000").unwrap(),
            "0.0.0.0:9000".parse().unwrap()
        );
        assert!(parse_address("localhost").is_err());
        assert!(parse_address("70000").is_err());
    }
}
