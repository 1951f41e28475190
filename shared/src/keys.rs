//! Key expressions, in one place: `<prefix>/<vehicle>/<topic>` and the liveliness token
//! `<prefix>/<vehicle>/alive`.

use crate::messages::Topic;

/// The default key prefix.
pub const DEFAULT_PREFIX: &str = "spinatt";

/// Keys of one vehicle.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct VehicleKeys {
    pub prefix: String,
    pub vehicle: String,
}

impl VehicleKeys {
    pub fn new(prefix: &str, vehicle: &str) -> Self {
        Self {
            prefix: prefix.trim_end_matches('/').to_string(),
            vehicle: vehicle.to_string(),
        }
    }
    pub fn topic(&self, topic: Topic) -> String {
        format!("{}/{}/{}", self.prefix, self.vehicle, topic.name())
    }
    pub fn alive(&self) -> String {
        format!("{}/{}/alive", self.prefix, self.vehicle)
    }
}

/// What a recorder subscribes to: one vehicle, or all (`*`).
pub fn subscription(prefix: &str, vehicle: Option<&str>) -> String {
    format!(
        "{}/{}/*",
        prefix.trim_end_matches('/'),
        vehicle.unwrap_or("*")
    )
}

/// Liveliness tokens of one vehicle or all.
pub fn alive_subscription(prefix: &str, vehicle: Option<&str>) -> String {
    format!(
        "{}/{}/alive",
        prefix.trim_end_matches('/'),
        vehicle.unwrap_or("*")
    )
}

/// `(vehicle, topic name)` of a key under `prefix`.
pub fn parse_key<'a>(prefix: &str, key: &'a str) -> Option<(&'a str, &'a str)> {
    let rest = key
        .strip_prefix(prefix.trim_end_matches('/'))?
        .strip_prefix('/')?;
    let (vehicle, topic) = rest.split_once('/')?;
    if vehicle.is_empty() || topic.is_empty() || topic.contains('/') {
        return None;
    }
    Some((vehicle, topic))
}

/// A vehicle id must be one key chunk: no `/`, `*`, `$`, `?`, `#`, and not empty.
pub fn valid_vehicle_id(id: &str) -> bool {
    !id.is_empty() && !id.contains(['/', '*', '$', '?', '#']) && id != "alive"
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_round_trip() {
        let k = VehicleKeys::new("spinatt/", "table-1");
        assert_eq!(k.topic(Topic::State), "spinatt/table-1/state");
        assert_eq!(k.alive(), "spinatt/table-1/alive");
        assert_eq!(
            parse_key("spinatt", &k.topic(Topic::Gps)),
            Some(("table-1", "gps"))
        );
        assert_eq!(parse_key("spinatt", "other/table-1/gps"), None);
        assert_eq!(subscription("spinatt", None), "spinatt/*/*");
        assert!(valid_vehicle_id("v1") && !valid_vehicle_id("a/b") && !valid_vehicle_id("*"));
    }
}
