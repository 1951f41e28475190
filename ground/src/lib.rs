//! The ground station: records every telemetry message to MCAP (schemas embedded, chunks closed
//! every second), detects GPS-outage and link-loss windows, streams to Rerun.

pub mod mcap_out;
pub mod record;
pub mod viz;
