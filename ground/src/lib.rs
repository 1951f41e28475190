//! The ground station: records every telemetry message to MCAP (schemas embedded, chunks closed
//! every second), detects GPS-outage and link-loss windows, streams to Rerun; reviews saved
//! recordings (info, view, annotate, report, replay).

pub mod annotate;
pub mod certs;
pub mod fleet;
pub mod foxglove_ws;
#[doc(hidden)]
pub mod fuzzing;
pub mod mark;
pub mod merge;
pub use onboard::plot;

pub mod record;
pub mod replay;
pub mod report;
pub mod review;
pub mod viz;
pub mod web;

/// How the ground station names itself in the files it writes.
pub const WRITER: &str = concat!("spinatt-ground ", env!("CARGO_PKG_VERSION"));

/// A progress bar for long work (hidden when stderr is not a terminal).
pub fn progress_bar(len: u64, msg: &str) -> indicatif::ProgressBar {
    let pb = indicatif::ProgressBar::new(len);
    pb.set_style(
        indicatif::ProgressStyle::with_template(
            "{msg:>12} [{bar:30}] {percent:>3}% {pos}/{len} {elapsed}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    pb.set_message(msg.to_string());
    pb
}
