//! Key expressions, in one place: `<prefix>/<vehicle>/<topic>` and the liveliness token
//! `<prefix>/<vehicle>/alive/<run_id>` (16 hex digits; recordings made before runs had ids
//! used `<prefix>/<vehicle>/alive`).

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
    /// The vehicle's live parameters (its queryable): `…/param/list`, `…/param/get/KEY`,
    /// `…/param/set/KEY` (payload [`crate::messages::ParamSetRequest`]).
    pub fn params(&self) -> String {
        format!("{}/{}/param/**", self.prefix, self.vehicle)
    }
    /// One parameter request: `op` is `list`, `get/KEY` or `set/KEY`.
    pub fn param(&self, op: &str) -> String {
        format!("{}/{}/param/{op}", self.prefix, self.vehicle)
    }
    /// What follows `…/param/` in a request's key, if it is one of this vehicle's.
    pub fn param_op<'a>(&self, key: &'a str) -> Option<&'a str> {
        key.strip_prefix(&self.prefix)?
            .strip_prefix('/')?
            .strip_prefix(&self.vehicle)?
            .strip_prefix("/param/")
    }
    /// The liveliness token of one run.
    pub fn alive(&self, run_id: u64) -> String {
        format!("{}/{}/alive/{run_id:016x}", self.prefix, self.vehicle)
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

/// Liveliness tokens of one vehicle or all (every run; `**` also matches the old token).
pub fn alive_subscription(prefix: &str, vehicle: Option<&str>) -> String {
    format!(
        "{}/{}/alive/**",
        prefix.trim_end_matches('/'),
        vehicle.unwrap_or("*")
    )
}

/// `(vehicle, run_id)` of a liveliness token under `prefix` (run 0: the old token).
pub fn parse_alive<'a>(prefix: &str, key: &'a str) -> Option<(&'a str, u64)> {
    let rest = key
        .strip_prefix(prefix.trim_end_matches('/'))?
        .strip_prefix('/')?;
    let (vehicle, tail) = rest.split_once('/')?;
    let run = match tail {
        "alive" => 0,
        t => u64::from_str_radix(t.strip_prefix("alive/")?, 16).ok()?,
    };
    (!vehicle.is_empty()).then_some((vehicle, run))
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

/// A vehicle id must be one key chunk: no `/`, `*`, `$`, `?`, `#`, `@`, not empty; and no `~`
/// (a recorder names a vehicle's later runs `<vehicle>~2`, `~3`, …).
pub fn valid_vehicle_id(id: &str) -> bool {
    !id.is_empty() && !id.contains(['/', '*', '$', '?', '#', '@', '~']) && id != "alive"
}

/// A fresh run id: random enough that two runs never share one (the time and the process).
pub fn new_run_id(unix_ns: u64) -> u64 {
    let mut z = unix_ns ^ ((std::process::id() as u64) << 40);
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    (z ^ (z >> 31)).max(1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_round_trip() {
        let k = VehicleKeys::new("spinatt/", "table-1");
        assert_eq!(k.topic(Topic::State), "spinatt/table-1/state");
        assert_eq!(k.alive(0xab), "spinatt/table-1/alive/00000000000000ab");
        assert_eq!(
            parse_alive("spinatt", &k.alive(0xab)),
            Some(("table-1", 0xab))
        );
        assert_eq!(
            parse_alive("spinatt", "spinatt/table-1/alive"),
            Some(("table-1", 0))
        );
        assert_eq!(parse_alive("spinatt", "spinatt/table-1/state"), None);
        assert!(!valid_vehicle_id("car~2") && !valid_vehicle_id("a@b"));
        assert_ne!(new_run_id(1), new_run_id(2));
        assert_eq!(
            parse_key("spinatt", &k.topic(Topic::Gps)),
            Some(("table-1", "gps"))
        );
        assert_eq!(parse_key("spinatt", "other/table-1/gps"), None);
        assert_eq!(subscription("spinatt", None), "spinatt/*/*");
        assert!(valid_vehicle_id("v1") && !valid_vehicle_id("a/b") && !valid_vehicle_id("*"));
    }
}
