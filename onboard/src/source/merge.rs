//! The acquisition stage: readings of all sources in, samples on the onboard clock out.
//!
//! - IMU readings get their stamps from the [`Timebase`] (the IMU's own clock); gaps, rate
//!   changes and clock jumps become events.
//! - A GPS epoch is carried into the IMU time base (directly when it is stamped on the IMU's
//!   own clock, as in one MAVLink stream; through the host clock otherwise) and rides with the
//!   first IMU sample at or after its stamp: the estimator sees the receiver's real latency.
//! - A source that falls silent is an event: the IMU's (the state is then republished as
//!   stale every half second, on the onboard clock), the GPS's (the estimator sees an outage).
//! - UTC, once a source knows it, is published as the UTC of stamp 0.

use super::clock::{ClockMap, TimeCounts, TimeNote, Timebase};
use super::{Delivery, Item, imu_sample, mono_ns};
use crate::csvio::Row;
use shared::messages::{EventKind, GpsReceiverMsg, Severity};
use shared::time::format_utc;
use shared::{GpsEpoch, SensorSample};
use std::collections::HashMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender};
use std::time::Duration;

/// What the acquisition stage hands to the estimator (or to `capture`).
#[derive(Debug, Clone)]
pub enum Acquired {
    Row {
        row: Box<Row>,
        /// What the receiver said about the GPS epoch riding with this sample.
        receiver: Option<Box<GpsReceiverMsg>>,
        rx_mono_ns: u64,
        rx_unix_ns: u64,
    },
    Event {
        stamp_ns: u64,
        kind: EventKind,
        severity: Severity,
        text: String,
    },
    /// The IMU is silent: republish the last state as stale, at this onboard time.
    Stale { stamp_ns: u64 },
    /// UTC of stamp 0, ns since the UNIX epoch.
    Utc {
        utc_at_stamp0_unix_ns: i64,
        from: String,
    },
}

/// Roles and limits of a run's sources.
#[derive(Debug, Clone)]
pub struct MergeOptions {
    /// Source names in `--source` order (for messages).
    pub names: Vec<String>,
    pub imu_source: usize,
    pub gps_source: Option<usize>,
    /// Replayed data: stamps are final, silence is not watched.
    pub replay: bool,
    /// Stop after this onboard time.
    pub max_stamp_ns: Option<u64>,
}

/// Counts of the acquisition stage, for the run summary.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct MergeSummary {
    pub time: TimeCounts,
    /// IMU sample rate as measured on the sensor's clock, Hz.
    pub imu_rate_hz: Option<f64>,
    pub gps_epochs: u64,
    /// GPS epochs that came before the first IMU sample, or were replaced by a newer one
    /// before an IMU sample could carry them.
    pub gps_dropped: u64,
    pub imu_silences: u64,
    pub gps_silences: u64,
    /// UTC of stamp 0, once known.
    pub utc_at_stamp0_unix_ns: Option<i64>,
}

/// How long the IMU may be silent before it is lost: 20 sample periods, at least this.
const IMU_SILENCE_MIN_NS: u64 = 300_000_000;
/// GPS silence: 3 epoch periods, at least this.
const GPS_SILENCE_MIN_NS: u64 = 1_500_000_000;
/// Stale states while the IMU is silent.
const STALE_EVERY_NS: u64 = 500_000_000;
/// Gap events are gathered over this much host time.
const GAP_REPORT_NS: u64 = 1_000_000_000;
/// A GPS epoch stamped further ahead of the IMU than this rides with the next sample anyway.
const GPS_AHEAD_NS: u64 = 200_000_000;

#[derive(Debug)]
struct PendingGps {
    source: usize,
    clock: u8,
    t_ns: i64,
    epoch: GpsEpoch,
    receiver: GpsReceiverMsg,
}

#[derive(Debug, Default)]
struct Gaps {
    count: u64,
    lost: u64,
    first_s: f64,
    last_s: f64,
    since_mono: Option<u64>,
}

/// The acquisition stage's state.
pub struct Merger {
    opts: MergeOptions,
    timebase: Timebase,
    clocks: HashMap<(usize, u8), ClockMap>,
    imu_clock: Option<(usize, u8)>,
    /// The latest GPS epoch not yet carried by an IMU sample, with its time on its own clock
    /// (its stamp is found when the IMU sample comes: an epoch may arrive before the first).
    pending_gps: Option<PendingGps>,
    gps_state: Option<bool>,
    last_imu_mono: Option<u64>,
    imu_lost_since: Option<u64>,
    last_stale_mono: u64,
    last_gps_mono: Option<u64>,
    gps_period_ns: Option<u64>,
    gps_lost_since: Option<u64>,
    gaps: Gaps,
    notes: Vec<TimeNote>,
    summary: MergeSummary,
    done: bool,
}

impl Merger {
    pub fn new(opts: MergeOptions) -> Self {
        Self {
            opts,
            timebase: Timebase::default(),
            clocks: HashMap::new(),
            imu_clock: None,
            pending_gps: None,
            gps_state: None,
            last_imu_mono: None,
            imu_lost_since: None,
            last_stale_mono: 0,
            last_gps_mono: None,
            gps_period_ns: None,
            gps_lost_since: None,
            gaps: Gaps::default(),
            notes: Vec::new(),
            summary: MergeSummary::default(),
            done: false,
        }
    }

    pub fn summary(&self) -> MergeSummary {
        MergeSummary {
            time: self.timebase.counts,
            imu_rate_hz: self.timebase.rate_hz(),
            ..self.summary.clone()
        }
    }

    /// The run reached `--max-seconds`.
    pub fn done(&self) -> bool {
        self.done
    }

    fn stamp_now(&self, host_ns: u64) -> u64 {
        self.timebase
            .stamp_at_host(host_ns as i64)
            .or(self.timebase.last_stamp_ns())
            .unwrap_or(0)
    }

    fn event(
        &self,
        out: &mut Vec<Acquired>,
        stamp_ns: u64,
        kind: EventKind,
        severity: Severity,
        text: String,
    ) {
        out.push(Acquired::Event {
            stamp_ns,
            kind,
            severity,
            text,
        });
    }

    /// Feeds a reading's (sensor time, arrival) to its clock's map (not the IMU's own clock).
    fn observe_clock(&mut self, source: usize, clock: u8, t_ns: i64, rx_mono: u64) {
        if self.imu_clock != Some((source, clock)) {
            self.clocks
                .entry((source, clock))
                .or_default()
                .observe(t_ns, rx_mono as i64);
        }
    }

    /// The stamp of a reading on another clock (GPS, UTC), in the IMU time base.
    fn carried_stamp(&self, source: usize, clock: u8, t_ns: i64) -> Option<u64> {
        if self.imu_clock == Some((source, clock)) {
            return self.timebase.stamp_of_sensor(t_ns);
        }
        let host = self.clocks.get(&(source, clock))?.to_host(t_ns)?;
        self.timebase.stamp_at_host(host)
    }

    fn time_notes(&mut self, stamp_ns: u64, rx_mono: u64, out: &mut Vec<Acquired>) {
        for note in std::mem::take(&mut self.notes) {
            match note {
                TimeNote::Gap { lost, at_s, .. } => {
                    if self.gaps.count == 0 {
                        self.gaps.first_s = at_s;
                        self.gaps.since_mono = Some(rx_mono);
                    }
                    self.gaps.count += 1;
                    self.gaps.lost += lost;
                    self.gaps.last_s = at_s;
                }
                TimeNote::RateChange { from_hz, to_hz } => self.event(
                    out,
                    stamp_ns,
                    EventKind::RateChange,
                    Severity::Warn,
                    format!("IMU sample rate changed from {from_hz:.1} Hz to {to_hz:.1} Hz"),
                ),
                TimeNote::ClockJump { by_s } => self.event(
                    out,
                    stamp_ns,
                    EventKind::ClockJump,
                    Severity::Error,
                    format!(
                        "IMU clock jumped {} by {:.3} s (device restarted?); stamps go on from the host clock",
                        if by_s < 0.0 { "back" } else { "forward" },
                        by_s.abs()
                    ),
                ),
            }
        }
        self.flush_gaps(stamp_ns, rx_mono, false, out);
    }

    fn flush_gaps(&mut self, stamp_ns: u64, now_mono: u64, force: bool, out: &mut Vec<Acquired>) {
        let Some(since) = self.gaps.since_mono else {
            return;
        };
        if !force && now_mono.saturating_sub(since) < GAP_REPORT_NS {
            return;
        }
        let g = std::mem::take(&mut self.gaps);
        let text = if g.count == 1 {
            format!(
                "IMU sample gap: {} samples lost before {:.3} s",
                g.lost, g.last_s
            )
        } else {
            format!(
                "IMU sample gaps: {} samples lost in {} gaps, {:.3}–{:.3} s",
                g.lost, g.count, g.first_s, g.last_s
            )
        };
        self.event(out, stamp_ns, EventKind::SampleGap, Severity::Warn, text);
    }

    /// One delivery from a source.
    pub fn delivery(&mut self, d: Delivery, out: &mut Vec<Acquired>) {
        if self.done {
            return;
        }
        let name = self.opts.names.get(d.source).cloned().unwrap_or_default();
        match d.item {
            Item::Row(row) => {
                let stamp = row.sample.imu.stamp_ns;
                if self.opts.max_stamp_ns.is_some_and(|m| stamp > m) {
                    self.done = true;
                    return;
                }
                self.timebase
                    .replayed(stamp, d.rx_mono_ns as i64, &mut self.notes);
                self.time_notes(stamp, d.rx_mono_ns, out);
                if row.sample.gps.is_some() {
                    self.summary.gps_epochs += 1;
                }
                out.push(Acquired::Row {
                    row,
                    receiver: None,
                    rx_mono_ns: d.rx_mono_ns,
                    rx_unix_ns: d.rx_unix_ns,
                });
            }
            Item::Imu(r) if d.source == self.opts.imu_source => {
                let clock = (d.source, r.time.clock);
                match self.imu_clock {
                    None => self.imu_clock = Some(clock),
                    Some(c) if c != clock => {
                        // The device switched clocks (e.g. boot → UNIX time): that is a jump.
                        self.imu_clock = Some(clock);
                    }
                    _ => {}
                }
                let Some(stamp) =
                    self.timebase
                        .imu(r.time.t_ns, d.rx_mono_ns as i64, &mut self.notes)
                else {
                    return;
                };
                if self.opts.max_stamp_ns.is_some_and(|m| stamp > m) {
                    self.done = true;
                    return;
                }
                self.time_notes(stamp, d.rx_mono_ns, out);
                if let Some(since) = self.imu_lost_since.take() {
                    self.event(
                        out,
                        stamp,
                        EventKind::ImuRegained,
                        Severity::Info,
                        format!(
                            "IMU back ({name}) after {:.2} s",
                            d.rx_mono_ns.saturating_sub(since) as f64 * 1e-9
                        ),
                    );
                }
                self.last_imu_mono = Some(d.rx_mono_ns);
                let due = self.pending_gps.as_ref().map(|p| {
                    // No stamp (no clock relation yet): it rides with this sample.
                    self.carried_stamp(p.source, p.clock, p.t_ns)
                        .is_none_or(|g| stamp >= g || g > stamp + GPS_AHEAD_NS)
                });
                let (gps, receiver) = match (due, self.pending_gps.take()) {
                    (Some(true), Some(p)) => (Some(p.epoch), Some(Box::new(p.receiver))),
                    (_, pending) => {
                        self.pending_gps = pending;
                        (None, None)
                    }
                };
                if let Some(e) = &gps {
                    self.gps_state = Some(matches!(e, GpsEpoch::Fix(_)));
                }
                out.push(Acquired::Row {
                    row: Box::new(Row {
                        sample: SensorSample {
                            imu: imu_sample(&r, stamp),
                            gps,
                        },
                        ref_q_ned_from_body: None,
                        movement: None,
                        gps_valid_state: self.gps_state,
                        ref_gyr_body_rad_s: None,
                    }),
                    receiver,
                    rx_mono_ns: d.rx_mono_ns,
                    rx_unix_ns: d.rx_unix_ns,
                });
            }
            Item::Gps(g) if Some(d.source) == self.opts.gps_source => {
                self.summary.gps_epochs += 1;
                if let Some(last) = self.last_gps_mono {
                    let p = d.rx_mono_ns.saturating_sub(last);
                    self.gps_period_ns = Some(match self.gps_period_ns {
                        Some(q) => (q * 7 + p) / 8,
                        None => p,
                    });
                }
                self.last_gps_mono = Some(d.rx_mono_ns);
                if let Some(since) = self.gps_lost_since.take() {
                    let stamp = self.stamp_now(d.rx_mono_ns);
                    self.event(
                        out,
                        stamp,
                        EventKind::GpsReceiverRegained,
                        Severity::Info,
                        format!(
                            "GPS receiver back ({name}) after {:.2} s",
                            d.rx_mono_ns.saturating_sub(since) as f64 * 1e-9
                        ),
                    );
                }
                self.observe_clock(d.source, g.time.clock, g.time.t_ns, d.rx_mono_ns);
                if self.pending_gps.is_some() {
                    self.summary.gps_dropped += 1;
                }
                let g = *g;
                self.pending_gps = Some(PendingGps {
                    source: d.source,
                    clock: g.time.clock,
                    t_ns: g.time.t_ns,
                    epoch: g.epoch,
                    receiver: g.receiver,
                });
            }
            Item::Imu(_) | Item::Gps(_) => {
                // A reading from a source that does not have that role (a MAVLink stream's GPS
                // when a receiver gives it): ignored.
            }
            Item::Utc { time, utc_unix_ns } => {
                if self.summary.utc_at_stamp0_unix_ns.is_some() {
                    return;
                }
                self.observe_clock(d.source, time.clock, time.t_ns, d.rx_mono_ns);
                let Some(stamp) = self.carried_stamp(d.source, time.clock, time.t_ns) else {
                    return;
                };
                let at0 = utc_unix_ns - stamp as i64;
                self.summary.utc_at_stamp0_unix_ns = Some(at0);
                out.push(Acquired::Utc {
                    utc_at_stamp0_unix_ns: at0,
                    from: name.clone(),
                });
                self.event(
                    out,
                    stamp,
                    EventKind::UtcKnown,
                    Severity::Info,
                    format!("UTC from {name}: {}", format_utc(utc_unix_ns)),
                );
            }
            Item::Event {
                kind,
                severity,
                text,
            } => {
                let stamp = self.stamp_now(d.rx_mono_ns);
                self.event(out, stamp, kind, severity, text);
            }
        }
    }

    /// Silence checks (call often).
    pub fn tick(&mut self, now_mono: u64, out: &mut Vec<Acquired>) {
        if self.opts.replay {
            return;
        }
        if let Some(last) = self.last_imu_mono {
            let period = self.timebase.rate_hz().map_or(0, |r| (20e9 / r) as u64);
            let limit = period.max(IMU_SILENCE_MIN_NS);
            if now_mono.saturating_sub(last) > limit {
                if self.imu_lost_since.is_none() {
                    self.imu_lost_since = Some(last);
                    self.summary.imu_silences += 1;
                    let stamp = self.stamp_now(now_mono);
                    let name = self.opts.names[self.opts.imu_source].clone();
                    self.event(
                        out,
                        stamp,
                        EventKind::ImuLost,
                        Severity::Error,
                        format!(
                            "IMU lost ({name}): no sample for {:.2} s; the state is stale",
                            now_mono.saturating_sub(last) as f64 * 1e-9
                        ),
                    );
                    self.last_stale_mono = 0;
                }
                if now_mono.saturating_sub(self.last_stale_mono) >= STALE_EVERY_NS {
                    self.last_stale_mono = now_mono;
                    out.push(Acquired::Stale {
                        stamp_ns: self.stamp_now(now_mono),
                    });
                }
            }
        }
        if let (Some(g), Some(last)) = (self.opts.gps_source, self.last_gps_mono) {
            let limit = self
                .gps_period_ns
                .map_or(0, |p| 3 * p)
                .max(GPS_SILENCE_MIN_NS);
            if self.gps_lost_since.is_none() && now_mono.saturating_sub(last) > limit {
                self.gps_lost_since = Some(last);
                self.summary.gps_silences += 1;
                let stamp = self.stamp_now(now_mono);
                let name = self.opts.names[g].clone();
                self.event(
                    out,
                    stamp,
                    EventKind::GpsReceiverLost,
                    Severity::Warn,
                    format!(
                        "GPS receiver lost ({name}): no epoch for {:.2} s",
                        now_mono.saturating_sub(last) as f64 * 1e-9
                    ),
                );
            }
        }
        let stamp = self.timebase.last_stamp_ns().unwrap_or(0);
        self.flush_gaps(stamp, now_mono, false, out);
    }

    /// At the end: reports what is still gathered.
    pub fn finish(&mut self, out: &mut Vec<Acquired>) {
        let stamp = self.timebase.last_stamp_ns().unwrap_or(0);
        self.flush_gaps(stamp, mono_ns(), true, out);
    }
}

/// The acquisition thread: deliveries in, [`Acquired`] out, until every source has ended, the
/// run reached its end, or `stop`.
pub fn run(
    mut merger: Merger,
    rx: Receiver<Delivery>,
    tx: SyncSender<Acquired>,
    stop: Arc<AtomicBool>,
) -> MergeSummary {
    let mut out = Vec::with_capacity(16);
    loop {
        if stop.load(Ordering::Relaxed) || merger.done() {
            break;
        }
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(d) => merger.delivery(d, &mut out),
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        merger.tick(mono_ns(), &mut out);
        for a in out.drain(..) {
            if tx.send(a).is_err() {
                return merger.summary();
            }
        }
    }
    merger.finish(&mut out);
    for a in out.drain(..) {
        let _ = tx.send(a);
    }
    merger.summary()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::source::{GpsReading, ImuReading, SensorTime};
    use shared::GpsFix;

    fn imu(source: usize, t_ns: i64, rx: u64) -> Delivery {
        Delivery {
            source,
            rx_mono_ns: rx,
            rx_unix_ns: 0,
            item: Item::Imu(ImuReading {
                time: SensorTime { clock: 0, t_ns },
                gyr_body_rad_s: [0.0; 3],
                acc_body_m_s2: [0.0, 0.0, -9.8],
                mag_body_ut: None,
            }),
        }
    }

    fn gps(source: usize, clock: u8, t_ns: i64, rx: u64) -> Delivery {
        Delivery {
            source,
            rx_mono_ns: rx,
            rx_unix_ns: 0,
            item: Item::Gps(Box::new(GpsReading {
                time: SensorTime { clock, t_ns },
                epoch: GpsEpoch::Fix(GpsFix {
                    lat_deg: 1.0,
                    lon_deg: 2.0,
                    alt_m: 3.0,
                    vel_ned_m_s: [0.0; 3],
                }),
                receiver: GpsReceiverMsg::default(),
            })),
        }
    }

    fn rows(out: &[Acquired]) -> Vec<(u64, bool)> {
        out.iter()
            .filter_map(|a| match a {
                Acquired::Row { row, .. } => {
                    Some((row.sample.imu.stamp_ns, row.sample.gps.is_some()))
                }
                _ => None,
            })
            .collect()
    }

    fn options(gps_source: usize) -> MergeOptions {
        MergeOptions {
            names: vec!["imu".into(), "gps".into()],
            imu_source: 0,
            gps_source: Some(gps_source),
            replay: false,
            max_stamp_ns: None,
        }
    }

    #[test]
    fn gps_on_the_imu_clock_rides_with_the_sample_of_its_stamp() {
        let mut m = Merger::new(options(0));
        let mut out = Vec::new();
        for k in 0..10i64 {
            // The epoch of sample 5 arrives just before it.
            if k == 5 {
                m.delivery(gps(0, 0, 1_000_000 + k * 10_000_000, 50), &mut out);
            }
            m.delivery(imu(0, 1_000_000 + k * 10_000_000, 100 + k as u64), &mut out);
        }
        let r = rows(&out);
        assert_eq!(r[5], (50_000_000, true));
        assert_eq!(r.iter().filter(|x| x.1).count(), 1);
        assert_eq!(r[0].0, 0);
    }

    #[test]
    fn gps_of_another_receiver_is_carried_through_the_host_clock() {
        let mut m = Merger::new(options(1));
        let mut out = Vec::new();
        let host0 = 5_000_000_000u64;
        for k in 0..2000i64 {
            let host = host0 + k as u64 * 10_000_000;
            m.delivery(imu(0, 777_000 + k * 10_000_000, host + 200_000), &mut out);
            if k % 10 == 3 {
                // GPS time of week, arriving 30 ms after the instant it describes.
                m.delivery(
                    gps(1, 0, 9_000_000_000_000 + k * 10_000_000, host + 30_200_000),
                    &mut out,
                );
            }
        }
        let with_gps: Vec<u64> = rows(&out).iter().filter(|r| r.1).map(|r| r.0).collect();
        assert!(with_gps.len() > 190, "{}", with_gps.len());
        // Each rides with the sample 3 periods (30 ms) after the instant it describes.
        for s in &with_gps[20..] {
            let k = (*s / 10_000_000) as i64;
            assert_eq!(k % 10, 6, "stamp {s}");
        }
    }

    #[test]
    fn a_silent_imu_is_lost_then_regained_and_states_go_stale() {
        let mut m = Merger::new(options(0));
        let mut out = Vec::new();
        for k in 0..100u64 {
            m.delivery(
                imu(0, k as i64 * 1_000_000, 1_000_000_000 + k * 1_000_000),
                &mut out,
            );
        }
        out.clear();
        m.tick(1_000_000_000 + 100_000_000, &mut out);
        assert!(out.is_empty(), "{out:?}");
        m.tick(1_000_000_000 + 400_000_000, &mut out);
        m.tick(1_000_000_000 + 600_000_000, &mut out);
        m.tick(1_000_000_000 + 1_000_000_000, &mut out);
        let lost = out
            .iter()
            .filter(|a| {
                matches!(
                    a,
                    Acquired::Event {
                        kind: EventKind::ImuLost,
                        ..
                    }
                )
            })
            .count();
        let stale: Vec<u64> = out
            .iter()
            .filter_map(|a| match a {
                Acquired::Stale { stamp_ns } => Some(*stamp_ns),
                _ => None,
            })
            .collect();
        assert_eq!(lost, 1);
        assert_eq!(stale.len(), 2, "{out:?}");
        // Stale stamps follow the onboard clock through the silence.
        assert!(
            (stale[1] as i64 - 1_000_000_000).abs() < 2_000_000,
            "{stale:?}"
        );
        out.clear();
        m.delivery(imu(0, 2_000_000_000, 3_000_000_000), &mut out);
        assert!(out.iter().any(|a| matches!(
            a,
            Acquired::Event {
                kind: EventKind::ImuRegained,
                ..
            }
        )));
    }
}
