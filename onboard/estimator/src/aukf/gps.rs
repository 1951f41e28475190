//! GPS state: the last fixes, their cadence, the aiding status.

use crate::earth::{STANDARD_GRAVITY_M_S2, earth_rate_ned, gravity_m_s2, transport_rate_ned};
use crate::estimator::GpsAiding;
use crate::math::Vec3;

pub(super) const FIX_CAPACITY: usize = 64;

#[derive(Debug, Clone, Copy)]
pub(super) struct FixRecord {
    pub(super) t_ns: u64,
    pub(super) vel_ned_m_s: Vec3,
}

/// GPS state: the last fixes, their cadence, the aiding status.
#[derive(Debug, Clone)]
pub(super) struct GpsTracker {
    pub(super) fixes: [FixRecord; FIX_CAPACITY],
    pub(super) head: usize,
    pub(super) len: usize,
    pub(super) status: GpsAiding,
    pub(super) last_fix_stamp_ns: u64,
    /// The receiver's cadence: the mean interval between consecutive fixes (exponentially
    /// averaged: arrival jitter does not move it), learned from every fix's arrival whatever
    /// became of the history (a 1 Hz receiver's fixes are further apart than a 10 Hz one's
    /// outage timeout).
    pub(super) mean_interval_ns: f64,
    /// Fixes seen, and gaps in a row too long to be the cadence (a dropout; three in a row
    /// that agree are a receiver whose rate changed).
    fixes_seen: u64,
    long_gaps: u32,
    last_long_gap_ns: u64,
    pub(super) lat_rad: f64,
    pub(super) alt_m: f64,
    pub(super) vel_ned_m_s: Vec3,
}

impl GpsTracker {
    pub(super) fn new() -> Self {
        Self {
            fixes: [FixRecord {
                t_ns: 0,
                vel_ned_m_s: Vec3::zeros(),
            }; FIX_CAPACITY],
            head: 0,
            len: 0,
            status: GpsAiding::None,
            last_fix_stamp_ns: 0,
            mean_interval_ns: 100_000_000.0,
            fixes_seen: 0,
            long_gaps: 0,
            last_long_gap_ns: 0,
            lat_rad: 0.0,
            alt_m: 0.0,
            vel_ned_m_s: Vec3::zeros(),
        }
    }
    /// Notes a fix's arrival at `t_ns` (every fix, before any outage logic): the cadence is the
    /// first gap, then the running mean of the gaps shorter than 2.5 of it; three longer gaps
    /// in a row within 10 % of each other become the new cadence; gaps of 5 s or more are
    /// outages, never a cadence.
    pub(super) fn note_fix(&mut self, t_ns: u64) {
        let gap_ns = t_ns.saturating_sub(self.last_fix_stamp_ns);
        if self.fixes_seen > 0 && gap_ns > 0 && gap_ns < 5_000_000_000 {
            let gap = gap_ns as f64;
            if self.fixes_seen == 1 {
                self.mean_interval_ns = gap;
            } else if gap < 2.5 * self.mean_interval_ns {
                self.long_gaps = 0;
                self.mean_interval_ns += 0.1 * (gap - self.mean_interval_ns);
            } else {
                let agrees = (gap - self.last_long_gap_ns as f64).abs() < 0.1 * gap;
                self.long_gaps = if agrees { self.long_gaps + 1 } else { 1 };
                self.last_long_gap_ns = gap_ns;
                if self.long_gaps >= 3 {
                    self.mean_interval_ns = gap;
                    self.long_gaps = 0;
                }
            }
        }
        self.fixes_seen += 1;
        self.last_fix_stamp_ns = t_ns;
    }
    /// The mean fix interval, ns.
    pub(super) fn interval_ns(&self) -> u64 {
        self.mean_interval_ns as u64
    }
    /// Only one fix so far, and the second is later than `timeout_s` at `now_ns`: a slow
    /// receiver (1 Hz) whose cadence is not known yet. Not an outage (see `outage_after_ns`),
    /// but no velocity difference either.
    pub(super) fn second_fix_overdue(&self, now_ns: u64, timeout_s: f64) -> bool {
        self.fixes_seen == 1
            && now_ns.saturating_sub(self.last_fix_stamp_ns) > (timeout_s * 1e9) as u64
    }
    /// No fix for this long is an outage: `timeout_s`, or 2.5 fix intervals of a slower
    /// receiver once its cadence is known (2.5 s after the first fix, before it is: a 1 Hz
    /// receiver's second fix is not late), ns.
    pub(super) fn outage_after_ns(&self, timeout_s: f64) -> u64 {
        let cadence = if self.fixes_seen >= 2 {
            2.5 * self.mean_interval_ns
        } else {
            2.5e9
        };
        (timeout_s * 1e9).max(cadence) as u64
    }
    /// The span of `epochs` fix intervals, s.
    pub(super) fn span_s(&self, epochs: usize) -> f64 {
        epochs as f64 * self.mean_interval_ns * 1e-9
    }
    pub(super) fn push(&mut self, rec: FixRecord) {
        self.fixes[self.head] = rec;
        self.head = (self.head + 1) % FIX_CAPACITY;
        self.len = (self.len + 1).min(FIX_CAPACITY);
    }
    pub(super) fn clear_history(&mut self) {
        self.len = 0;
    }
    /// Fixes per window of `window_s` (at least one), from the mean fix interval: a window is a
    /// count of epochs, so that a fix that arrives a little late spans the same epochs.
    pub(super) fn epochs_per_window(&self, window_s: f64) -> usize {
        ((window_s * 1e9 / self.mean_interval_ns.max(1.0)).round() as usize)
            .clamp(1, FIX_CAPACITY - 1)
    }
    /// The fix `k` epochs before the newest.
    pub(super) fn fix_back(&self, k: usize) -> Option<FixRecord> {
        (k < self.len).then(|| self.fixes[(self.head + FIX_CAPACITY - 1 - k) % FIX_CAPACITY])
    }
    pub(super) fn nav_rate_ned(&self, enabled: bool) -> Vec3 {
        if !enabled || self.status == GpsAiding::None {
            return Vec3::zeros();
        }
        earth_rate_ned(self.lat_rad)
            + transport_rate_ned(self.lat_rad, self.alt_m, &self.vel_ned_m_s)
    }
    pub(super) fn gravity(&self) -> f64 {
        if self.status == GpsAiding::None {
            STANDARD_GRAVITY_M_S2
        } else {
            gravity_m_s2(self.lat_rad, self.alt_m)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    fn fed(stamps_ns: &[u64]) -> GpsTracker {
        let mut g = GpsTracker::new();
        for t in stamps_ns {
            g.note_fix(*t);
        }
        g
    }

    /// Known answers: the first gap is the cadence at once (a 1 Hz receiver's timeout is then
    /// 2.5 s, a 10 Hz one's stays 0.5 s); before the second fix the timeout is 2.5 s and the
    /// second fix is overdue after `timeout_s`; a dropout (one 3 s gap) does not move the
    /// cadence, three agreeing longer gaps (a receiver switched to 0.25 Hz) do.
    #[test]
    fn the_cadence_is_learned_from_the_fixes_arrivals() {
        let one = fed(&[0]);
        assert_eq!(one.outage_after_ns(0.5), 25 * S / 10);
        assert!(!one.second_fix_overdue(S / 2, 0.5));
        assert!(one.second_fix_overdue(S / 2 + 1, 0.5));

        let slow = fed(&[0, S, 2 * S]);
        assert_eq!(slow.interval_ns(), S);
        assert_eq!(slow.outage_after_ns(0.5), 25 * S / 10);
        assert!(!slow.second_fix_overdue(10 * S, 0.5));
        assert_eq!(slow.span_s(1), 1.0);

        let fast: Vec<u64> = (0..20).map(|k| k * S / 10).collect();
        let mut g = fed(&fast);
        assert_eq!(g.interval_ns(), S / 10);
        assert_eq!(g.outage_after_ns(0.5), S / 2);
        g.note_fix(19 * S / 10 + 3 * S);
        assert_eq!(g.interval_ns(), S / 10, "a dropout is not a cadence");

        let mut t = 2 * S;
        let mut h = fed(&[0, S, 2 * S]);
        for _ in 0..2 {
            t += 4 * S;
            h.note_fix(t);
            assert_eq!(h.interval_ns(), S);
        }
        t += 4 * S;
        h.note_fix(t);
        assert_eq!(
            h.interval_ns(),
            4 * S,
            "three agreeing gaps are the new rate"
        );
    }
}
