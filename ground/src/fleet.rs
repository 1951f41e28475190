//! The fleet status panel of `ground record --vehicle all`: one row per recorded run (alive,
//! GPS, mode, state rate, latency), rebuilt every second from what the recorder tracks and shown
//! in the viewer as a Markdown table (entity `/fleet/status`) above one tab per vehicle.

use std::fmt::Write as _;

/// A run's link, as its liveliness token and its last message say.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Link {
    /// Its token is there and a message came within [`SILENT_AFTER_S`].
    Alive,
    /// Its token is there but nothing came for longer.
    Silent,
    /// Its token went away before the run announced its end.
    Lost,
    /// The run announced its end.
    Ended,
    /// Messages came but no token (yet).
    Unknown,
}

/// A run whose last message is older than this is shown silent, s.
pub const SILENT_AFTER_S: f64 = 2.0;

impl Link {
    pub fn of(alive: bool, finished: bool, lost: bool, silent_s: f64) -> Self {
        if finished {
            Self::Ended
        } else if lost {
            Self::Lost
        } else if alive && silent_s > SILENT_AFTER_S {
            Self::Silent
        } else if alive {
            Self::Alive
        } else {
            Self::Unknown
        }
    }
    fn text(self, silent_s: f64) -> String {
        match self {
            Self::Alive => "alive".into(),
            Self::Silent => format!("**silent {silent_s:.0} s**"),
            Self::Lost => format!("**LOST** ({silent_s:.0} s)"),
            Self::Ended => "ended".into(),
            Self::Unknown => "?".into(),
        }
    }
}

/// One row of the panel.
#[derive(Debug, Clone, PartialEq)]
pub struct FleetRow {
    /// The recorded run name (`car1`, `car1~2`).
    pub run: String,
    pub link: Link,
    /// Seconds since its last message (wall clock).
    pub silent_s: f64,
    /// The estimator's GPS aiding (`normal`, `outage`, `none`) and mode (`low`, `high`).
    pub gps: String,
    pub mode: String,
    pub estimator: String,
    /// States per second over the last update interval.
    pub state_rate_hz: f64,
    /// Mean acquisition → receive latency of those states, ms.
    pub latency_ms: Option<f64>,
    /// Messages the onboard publisher had to drop, since its start.
    pub dropped: u64,
}

fn or_q(s: &str) -> &str {
    if s.is_empty() { "?" } else { s }
}

/// The panel's Markdown: a heading with the count alive and a table sorted by run.
pub fn markdown(rows: &[FleetRow], utc_now: &str) -> String {
    let mut rows: Vec<&FleetRow> = rows.iter().collect();
    rows.sort_by(|a, b| a.run.cmp(&b.run));
    let alive = rows.iter().filter(|r| r.link == Link::Alive).count();
    let mut out = String::new();
    let _ = writeln!(
        out,
        "**fleet: {alive} of {} runs alive** — {utc_now}\n",
        rows.len()
    );
    out.push_str(
        "| vehicle | link | GPS | mode | estimator | states/s | latency ms | dropped |\n\
         |---|---|---|---|---|---:|---:|---:|\n",
    );
    for r in rows {
        let gps = match r.gps.as_str() {
            "outage" => "**outage**",
            g => or_q(g),
        };
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {:.0} | {} | {} |",
            r.run,
            r.link.text(r.silent_s),
            gps,
            or_q(&r.mode),
            or_q(&r.estimator),
            r.state_rate_hz,
            r.latency_ms.map_or("–".into(), |l| format!("{l:.1}")),
            r.dropped
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(run: &str, link: Link, gps: &str) -> FleetRow {
        FleetRow {
            run: run.into(),
            link,
            silent_s: 7.4,
            gps: gps.into(),
            mode: "high".into(),
            estimator: "aukf-rbf".into(),
            state_rate_hz: 99.6,
            latency_ms: Some(1.234),
            dropped: 3,
        }
    }

    #[test]
    fn the_table_has_one_sorted_row_per_run_and_counts_the_alive() {
        let md = markdown(
            &[
                row("car2", Link::Lost, "normal"),
                row("car1", Link::Alive, "outage"),
                row("car1~2", Link::Ended, ""),
            ],
            "2026-12-15T12:00:00Z",
        );
        let lines: Vec<&str> = md.lines().collect();
        assert_eq!(
            lines[0],
            "**fleet: 1 of 3 runs alive** — 2026-12-15T12:00:00Z"
        );
        assert_eq!(
            &lines[4..],
            [
                "| car1 | alive | **outage** | high | aukf-rbf | 100 | 1.2 | 3 |",
                "| car1~2 | ended | ? | high | aukf-rbf | 100 | 1.2 | 3 |",
                "| car2 | **LOST** (7 s) | normal | high | aukf-rbf | 100 | 1.2 | 3 |",
            ]
        );
    }

    #[test]
    fn the_link_follows_the_token_the_end_and_the_silence() {
        assert_eq!(Link::of(true, false, false, 0.5), Link::Alive);
        assert_eq!(Link::of(true, false, false, 2.5), Link::Silent);
        assert_eq!(Link::of(false, false, true, 9.0), Link::Lost);
        assert_eq!(Link::of(false, true, false, 9.0), Link::Ended);
        assert_eq!(Link::of(false, false, false, 0.1), Link::Unknown);
    }
}
