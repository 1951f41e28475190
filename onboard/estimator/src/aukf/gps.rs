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
    pub(super) epoch_interval_ns: u64,
    /// The mean fix interval (exponentially averaged: arrival jitter does not move it).
    pub(super) mean_interval_ns: f64,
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
            epoch_interval_ns: 100_000_000,
            mean_interval_ns: 100_000_000.0,
            lat_rad: 0.0,
            alt_m: 0.0,
            vel_ned_m_s: Vec3::zeros(),
        }
    }
    pub(super) fn push(&mut self, rec: FixRecord) {
        if self.len > 0 {
            let prev = self.fixes[(self.head + FIX_CAPACITY - 1) % FIX_CAPACITY];
            let gap = rec.t_ns.saturating_sub(prev.t_ns);
            if gap > 0 && gap < 2_000_000_000 {
                self.epoch_interval_ns = gap;
                self.mean_interval_ns += 0.1 * (gap as f64 - self.mean_interval_ns);
            }
        }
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
