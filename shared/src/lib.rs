//! Types shared by `onboard` and `ground`.
//!
//! Frames and units are part of every name: `gyr_body_rad_s` is an angular rate in body axes in
//! rad/s, `q_ned_from_body` rotates body vectors into NED (`v_ned = q ⊗ v_body ⊗ q*`), `stamp_ns`
//! is a sample time in integer nanoseconds since the start of the run.

pub mod cli;
pub mod foxglove;
#[doc(hidden)]
pub mod fuzzing;
pub mod keys;
pub mod mcap_out;
pub mod messages;
pub mod net;
pub mod recording;
/// Raw sensor samples: the estimator's input types.
pub use spinatt_estimator::sample;
pub mod stats;
pub mod time;

pub use sample::{GpsEpoch, GpsFix, ImuSample, SensorSample};

/// Nanoseconds per second, for converting `stamp_ns` at the edges.
pub const NS_PER_S: f64 = 1e9;

/// Seconds from a `stamp_ns`.
pub fn stamp_to_s(stamp_ns: u64) -> f64 {
    stamp_ns as f64 / NS_PER_S
}

/// `stamp_ns` from seconds (rounded to the nearest nanosecond, negative times clamp to 0).
pub fn s_to_stamp(t_s: f64) -> u64 {
    if t_s <= 0.0 {
        0
    } else {
        (t_s * NS_PER_S).round() as u64
    }
}
