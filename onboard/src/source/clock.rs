//! Time: every sample carries its sensor's own time; this module maps sensor clocks to the one
//! onboard clock.
//!
//! - [`ClockMap`] relates one sensor clock to the host's monotonic clock from (sensor time,
//!   host receive time) pairs. Transport and scheduling only ever *add* delay, so the offset
//!   host − sensor is the lower envelope of what is observed: the minimum over each window,
//!   and a line under those minima (the clocks' rates differ by a few ppm). Host scheduling
//!   jitter therefore never reaches a mapped time.
//! - [`Timebase`] is the onboard clock: the IMU's own clock, counted from its first sample
//!   (`stamp_ns` = sensor time − first sensor time, so the estimator integrates over the
//!   sensor's own sample intervals). It watches the intervals: lost samples (gaps), rate
//!   changes and clock jumps (a device restart) are reported, and after a jump the stamps
//!   continue from the host clock.

use std::collections::VecDeque;

/// Minima kept for the line fit (windows).
const MAP_POINTS: usize = 32;

/// Maps one sensor clock to the host monotonic clock.
#[derive(Debug, Clone)]
pub struct ClockMap {
    window_ns: i64,
    /// The current window: its start (sensor time) and the smallest host − sensor in it.
    window_start: Option<i64>,
    window_min: Option<(i64, i64)>,
    /// Window minima (sensor time, host − sensor), oldest first.
    points: VecDeque<(i64, i64)>,
    /// The lower support line d(t) = a + b (t − t_ref), once there are enough windows.
    line: Option<(i64, f64, f64)>,
    /// Smallest host − sensor seen since the last reset (before a line exists).
    min_offset: Option<i64>,
    last_t: Option<i64>,
    jump_ns: i64,
}

/// What one observation did to a [`ClockMap`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Observed {
    Normal,
    /// The offset changed by more than the jump threshold (or the sensor time went back): the
    /// map started again.
    Reset {
        offset_change_ns: i64,
    },
}

impl Default for ClockMap {
    fn default() -> Self {
        Self::new(500_000_000, 500_000_000)
    }
}

impl ClockMap {
    /// `window_ns`: span of sensor time over which one minimum is taken; `jump_ns`: an offset
    /// change larger than this is a clock jump.
    pub fn new(window_ns: i64, jump_ns: i64) -> Self {
        Self {
            window_ns,
            window_start: None,
            window_min: None,
            points: VecDeque::with_capacity(MAP_POINTS + 1),
            line: None,
            min_offset: None,
            last_t: None,
            jump_ns,
        }
    }

    pub fn reset(&mut self) {
        *self = Self::new(self.window_ns, self.jump_ns);
    }

    /// The offset host − sensor at sensor time `t_ns`, if anything was observed.
    pub fn offset_at(&self, t_ns: i64) -> Option<i64> {
        let from_line = self
            .line
            .map(|(t_ref, a, b)| (a + b * (t_ns - t_ref) as f64).round() as i64);
        // A new minimum in the current window is evidence the line is too high right now.
        let current = self.window_min.map(|(_, d)| d);
        match (from_line, current) {
            (Some(l), Some(c)) => Some(l.min(c)),
            (Some(l), None) => Some(l),
            (None, _) => self.min_offset,
        }
    }

    /// Host time of sensor time `t_ns`.
    pub fn to_host(&self, t_ns: i64) -> Option<i64> {
        self.offset_at(t_ns).map(|d| t_ns + d)
    }

    /// Sensor time of host time `host_ns` (the offset is evaluated at the last sensor time seen;
    /// it changes by parts per million, so one step is exact enough).
    pub fn to_sensor(&self, host_ns: i64) -> Option<i64> {
        let t = self.last_t.unwrap_or(host_ns);
        let d = self.offset_at(t)?;
        let guess = host_ns - d;
        self.offset_at(guess).map(|d| host_ns - d)
    }

    /// One (sensor time, host receive time) pair.
    pub fn observe(&mut self, t_ns: i64, host_ns: i64) -> Observed {
        let d = host_ns - t_ns;
        let mut result = Observed::Normal;
        if let Some(expected) = self.offset_at(t_ns) {
            let went_back = self.last_t.is_some_and(|last| t_ns < last - self.jump_ns);
            // Delays only add: an observation far below the envelope, or the sensor time
            // going back, is a jump; far above it is a jump only if it persists (a stall of
            // the host would otherwise reset the map), which the next windows show.
            if went_back || d < expected - self.jump_ns {
                self.reset();
                result = Observed::Reset {
                    offset_change_ns: d - expected,
                };
            } else if d > expected + self.jump_ns
                && self
                    .window_min
                    .is_some_and(|(_, m)| m > expected + self.jump_ns)
            {
                let change = d - expected;
                self.reset();
                result = Observed::Reset {
                    offset_change_ns: change,
                };
            }
        }
        self.last_t = Some(self.last_t.map_or(t_ns, |l| l.max(t_ns)));
        self.min_offset = Some(self.min_offset.map_or(d, |m| m.min(d)));
        let start = *self.window_start.get_or_insert(t_ns);
        if t_ns - start >= self.window_ns {
            if let Some(p) = self.window_min.take() {
                if self.points.len() == MAP_POINTS {
                    self.points.pop_front();
                }
                self.points.push_back(p);
                self.fit();
            }
            self.window_start = Some(t_ns);
        }
        match self.window_min {
            Some((_, m)) if m <= d => {}
            _ => self.window_min = Some((t_ns, d)),
        }
        result
    }

    /// Least squares through the window minima, then lowered until no minimum is under it.
    fn fit(&mut self) {
        let n = self.points.len();
        if n < 3 {
            return;
        }
        let t_ref = self.points[n - 1].0;
        let (mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0);
        for &(t, d) in &self.points {
            let x = (t - t_ref) as f64;
            let y = d as f64;
            sx += x;
            sy += y;
            sxx += x * x;
            sxy += x * y;
        }
        let nf = n as f64;
        let den = nf * sxx - sx * sx;
        // Clock rates differ by parts per million; a slope beyond 0.1 % is not a clock.
        let b = if den.abs() > 0.0 {
            ((nf * sxy - sx * sy) / den).clamp(-1e-3, 1e-3)
        } else {
            0.0
        };
        let mut a = (sy - b * sx) / nf;
        for &(t, d) in &self.points {
            let below = a + b * (t - t_ref) as f64 - d as f64;
            if below > 0.0 {
                a -= below;
            }
        }
        self.line = Some((t_ref, a, b));
    }
}

/// Something the timebase noticed about the IMU's clock.
#[derive(Debug, Clone, PartialEq)]
pub enum TimeNote {
    /// `lost` samples missing before sensor time `at_s`.
    Gap {
        lost: u64,
        span_s: f64,
        at_s: f64,
    },
    RateChange {
        from_hz: f64,
        to_hz: f64,
    },
    /// The sensor time jumped by `by_s` (negative: back); stamps continue from the host clock.
    ClockJump {
        by_s: f64,
    },
}

/// Counts of what the timebase saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct TimeCounts {
    pub samples: u64,
    pub gaps: u64,
    pub lost_samples: u64,
    pub duplicates: u64,
    pub rate_changes: u64,
    pub clock_jumps: u64,
}

/// Watches sample intervals: gaps, rate changes. Shared by device and replayed samples.
#[derive(Debug, Clone, Default)]
struct IntervalWatch {
    period_ns: Option<f64>,
    candidate: Option<(f64, u32)>,
}

impl IntervalWatch {
    fn rate_hz(&self) -> Option<f64> {
        self.period_ns.map(|p| 1e9 / p)
    }

    /// One interval (> 0); returns what it shows.
    fn interval(
        &mut self,
        dt_ns: i64,
        at_ns: i64,
        notes: &mut Vec<TimeNote>,
        counts: &mut TimeCounts,
    ) {
        let dt = dt_ns as f64;
        let Some(p) = self.period_ns else {
            if dt < 1e9 {
                self.period_ns = Some(dt);
            }
            return;
        };
        let off_nominal = (dt - p).abs() > 0.15 * p;
        if !off_nominal {
            self.period_ns = Some(p + 0.01 * (dt - p));
            self.candidate = None;
            return;
        }
        // A new rate shows as the same off-nominal interval again and again.
        let same = self
            .candidate
            .is_some_and(|(c, _)| (dt - c).abs() <= 0.05 * c);
        self.candidate = Some(match self.candidate {
            Some((c, k)) if same => (c + (dt - c) / (k as f64 + 1.0), k + 1),
            _ => (dt, 1),
        });
        if let Some((c, k)) = self.candidate
            && k >= 20
        {
            notes.push(TimeNote::RateChange {
                from_hz: 1e9 / p,
                to_hz: 1e9 / c,
            });
            counts.rate_changes += 1;
            self.period_ns = Some(c);
            self.candidate = None;
            return;
        }
        if dt > 1.5 * p {
            let lost = ((dt / p).round() as u64).saturating_sub(1).max(1);
            counts.gaps += 1;
            counts.lost_samples += lost;
            notes.push(TimeNote::Gap {
                lost,
                span_s: dt * 1e-9,
                at_s: at_ns as f64 * 1e-9,
            });
        }
    }
}

/// The onboard clock: the IMU's own clock from its first sample.
#[derive(Debug, Clone)]
pub struct Timebase {
    /// stamp = anchor_stamp + (t − anchor_t).
    anchor: Option<(i64, u64)>,
    last: Option<(i64, u64, i64)>,
    map: ClockMap,
    watch: IntervalWatch,
    pub counts: TimeCounts,
    /// Sensor time going back by less than this is a repeated or reordered sample, not a jump.
    jump_ns: i64,
}

impl Default for Timebase {
    fn default() -> Self {
        Self {
            anchor: None,
            last: None,
            map: ClockMap::default(),
            watch: IntervalWatch::default(),
            counts: TimeCounts::default(),
            jump_ns: 1_000_000_000,
        }
    }
}

impl Timebase {
    /// The IMU's sample rate as measured, Hz.
    pub fn rate_hz(&self) -> Option<f64> {
        self.watch.rate_hz()
    }

    /// The last stamp given out.
    pub fn last_stamp_ns(&self) -> Option<u64> {
        self.last.map(|l| l.1)
    }

    /// An IMU sample at sensor time `t_ns` that arrived at host time `host_ns`: its stamp, or
    /// `None` for a repeated or out-of-order sample (counted). Notes go to `notes`.
    pub fn imu(&mut self, t_ns: i64, host_ns: i64, notes: &mut Vec<TimeNote>) -> Option<u64> {
        let Some((last_t, last_stamp, last_host)) = self.last else {
            self.anchor = Some((t_ns, 0));
            self.last = Some((t_ns, 0, host_ns));
            self.map.observe(t_ns, host_ns);
            self.counts.samples += 1;
            return Some(0);
        };
        let dt = t_ns - last_t;
        let host_dt = (host_ns - last_host).max(0);
        // A jump: back by more than a reordering could explain, or forward by far more than
        // the host clock moved.
        let jumped = dt < -self.jump_ns || dt - host_dt > 2 * self.jump_ns + 1_000_000_000;
        if jumped {
            let stamp = last_stamp + (host_dt.max(1_000)) as u64;
            self.anchor = Some((t_ns, stamp));
            self.last = Some((t_ns, stamp, host_ns));
            self.map.reset();
            self.map.observe(t_ns, host_ns);
            self.watch.candidate = None;
            self.counts.clock_jumps += 1;
            self.counts.samples += 1;
            notes.push(TimeNote::ClockJump {
                by_s: dt as f64 * 1e-9,
            });
            return Some(stamp);
        }
        if dt <= 0 {
            self.counts.duplicates += 1;
            return None;
        }
        let (anchor_t, anchor_stamp) = self.anchor.unwrap_or((last_t, last_stamp));
        let stamp = anchor_stamp + (t_ns - anchor_t) as u64;
        self.watch
            .interval(dt, stamp as i64, notes, &mut self.counts);
        if let Observed::Reset { .. } = self.map.observe(t_ns, host_ns) {
            // The host saw the offset move (a stalled link catching up): the sensor's own
            // intervals are still right; only the mapping starts again.
        }
        self.last = Some((t_ns, stamp, host_ns));
        self.counts.samples += 1;
        Some(stamp)
    }

    /// A replayed sample whose stamp is already final: only watched (gaps, rate).
    pub fn replayed(&mut self, stamp_ns: u64, host_ns: i64, notes: &mut Vec<TimeNote>) {
        let t = stamp_ns as i64;
        if let Some((last_t, _, _)) = self.last
            && t > last_t
        {
            self.watch.interval(t - last_t, t, notes, &mut self.counts);
        }
        if self.anchor.is_none() {
            self.anchor = Some((t, stamp_ns));
        }
        self.map.observe(t, host_ns);
        self.last = Some((t, stamp_ns, host_ns));
        self.counts.samples += 1;
    }

    /// The stamp of IMU sensor time `t_ns` (a reading on the IMU's own clock, e.g. GPS in the
    /// same MAVLink stream).
    pub fn stamp_of_sensor(&self, t_ns: i64) -> Option<u64> {
        let (anchor_t, anchor_stamp) = self.anchor?;
        Some((anchor_stamp as i64 + (t_ns - anchor_t)).max(0) as u64)
    }

    /// The stamp at host time `host_ns` (through the IMU clock's map).
    pub fn stamp_at_host(&self, host_ns: i64) -> Option<u64> {
        self.stamp_of_sensor(self.map.to_sensor(host_ns)?)
    }

    /// The IMU clock's offset to the host (host − sensor) now, ns.
    pub fn host_offset_ns(&self) -> Option<i64> {
        self.map.offset_at(self.last?.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::Rng;

    /// Delays: 0.2 ms floor, exponential jitter of mean 0.5 ms, and now and then a 30 ms stall.
    fn delay_ns(rng: &mut Rng) -> i64 {
        let mut d = 200_000.0 - 500_000.0 * rng.uniform().ln();
        if rng.uniform() < 0.01 {
            d += 30e6;
        }
        d as i64
    }

    #[test]
    fn host_jitter_does_not_reach_the_mapped_time() {
        let mut rng = Rng::new(5);
        // Sensor clock 40 ppm slow against the host, offset 123 s.
        let skew = 40e-6;
        let mut map = ClockMap::default();
        let mut worst = 0i64;
        for k in 0..60_000i64 {
            let t = k * 1_000_000; // 1 kHz, 60 s
            let true_host = 123_000_000_000 + t + (t as f64 * skew) as i64;
            let rx = true_host + delay_ns(&mut rng);
            assert_eq!(map.observe(t, rx), Observed::Normal, "sample {k}");
            if k > 5_000 {
                let err = map.to_host(t).unwrap() - true_host;
                worst = worst.max((err - 200_000).abs());
            }
        }
        // The envelope sits on the 0.2 ms floor: what is left is far below the 0.5 ms mean
        // jitter and the 30 ms stalls.
        assert!(
            worst < 60_000,
            "worst mapping error {worst} ns beyond the floor"
        );
        let host = 123_000_000_000 + 30_000_000_000 + (30e9 * skew) as i64;
        let back = map.to_sensor(host + 200_000).unwrap();
        assert!((back - 30_000_000_000).abs() < 60_000, "{back}");
    }

    #[test]
    fn a_clock_that_restarts_resets_the_map() {
        let mut map = ClockMap::default();
        for k in 0..2000 {
            map.observe(k * 1_000_000, 10_000_000_000 + k * 1_000_000 + 300_000);
        }
        // The device restarts: its clock begins at 0 again, 2 s of host time later.
        let r = map.observe(0, 10_000_000_000 + 4_000_000_000);
        assert!(matches!(r, Observed::Reset { .. }), "{r:?}");
        assert_eq!(map.to_host(0), Some(14_000_000_000));
    }

    #[test]
    fn timebase_counts_gaps_and_sees_rate_changes_and_jumps() {
        let mut tb = Timebase::default();
        let mut notes = Vec::new();
        let mut t = 5_000_000_000i64; // the sensor clock starts at 5 s
        let mut host = 100_000_000_000i64;
        let mut stamps = Vec::new();
        for k in 0..3000 {
            // 12 samples lost at k = 1000.
            let step = if k == 1000 { 13_000_000 } else { 1_000_000 };
            t += step;
            host += step;
            stamps.push(tb.imu(t, host + 300_000, &mut notes).unwrap());
        }
        assert_eq!(stamps[0], 0);
        assert_eq!(stamps[1] - stamps[0], 1_000_000);
        assert_eq!(
            stamps[1000] - stamps[999],
            13_000_000,
            "a gap stays a gap in time"
        );
        assert_eq!(notes.len(), 1, "{notes:?}");
        assert!(
            matches!(notes[0], TimeNote::Gap { lost: 12, span_s, at_s }
                if (span_s - 0.013).abs() < 1e-12 && (at_s - stamps[1000] as f64 * 1e-9).abs() < 1e-12),
            "{notes:?}"
        );
        assert!((tb.rate_hz().unwrap() - 1000.0).abs() < 1.0);
        // The device halves its rate: after 20 intervals that is a rate change, not gaps.
        notes.clear();
        for _ in 0..100 {
            t += 2_000_000;
            host += 2_000_000;
            tb.imu(t, host + 300_000, &mut notes);
        }
        let changes: Vec<_> = notes
            .iter()
            .filter(|n| matches!(n, TimeNote::RateChange { .. }))
            .collect();
        assert_eq!(changes.len(), 1, "{notes:?}");
        assert!((tb.rate_hz().unwrap() - 500.0).abs() < 1.0);
        // A repeated sample is dropped.
        assert_eq!(tb.imu(t, host + 400_000, &mut notes), None);
        assert_eq!(tb.counts.duplicates, 1);
        // The device restarts (its clock back to 0) after 3 s of host time: stamps go on.
        notes.clear();
        let before = tb.last_stamp_ns().unwrap();
        host += 3_000_000_000;
        let s = tb.imu(0, host + 300_000, &mut notes).unwrap();
        assert!(
            matches!(notes[0], TimeNote::ClockJump { by_s } if by_s < -5.0),
            "{notes:?}"
        );
        assert!(
            (s - before) as i64 - 3_000_000_000 < 2_000_000,
            "{}",
            s - before
        );
        let next = tb.imu(2_000_000, host + 2_300_000, &mut notes).unwrap();
        assert_eq!(next - s, 2_000_000);
    }

    #[test]
    fn another_clock_is_carried_into_the_imu_time_base() {
        // IMU clock: boot time of an autopilot; GPS clock: GPS time of week, 10 Hz.
        let mut rng = Rng::new(9);
        let mut tb = Timebase::default();
        let mut gps = ClockMap::default();
        let mut notes = Vec::new();
        let imu0 = 77_000_000i64;
        let gps0 = 345_600_000_000_000i64;
        let mut worst = 0i64;
        for k in 0..20_000i64 {
            let host = 1_000_000_000_000 + k * 1_000_000;
            tb.imu(imu0 + k * 1_000_000, host + delay_ns(&mut rng), &mut notes);
            if k % 100 == 0 {
                // The epoch that describes host time `host` arrives 80 ms later (+ jitter).
                gps.observe(gps0 + k * 1_000_000, host + 80_000_000 + delay_ns(&mut rng));
                if k > 5_000 {
                    let h = gps.to_host(gps0 + k * 1_000_000).unwrap();
                    let stamp = tb.stamp_at_host(h).unwrap() as i64;
                    // Stamped at its earliest arrival: 80 ms after the IMU sample of that
                    // instant (the latency the estimator is to see), within the jitter floors.
                    worst = worst.max((stamp - (k * 1_000_000 + 80_000_000)).abs());
                }
            }
        }
        assert!(worst < 1_500_000, "{worst}");
    }
}
