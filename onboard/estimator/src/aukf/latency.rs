//! Online GPS latency from the norm of the specific force.

use super::window::DeltaVBuffer;

pub(super) const LATENCY_CANDIDATES: usize = 21;

/// Online GPS latency: the norm of the specific force does not depend on attitude, so the GPS
/// velocity derivative can be matched against the IMU over candidate delays without knowing
/// the attitude. Costs are exponentially forgotten squared differences; the best candidate is
/// used once enough epochs with real dynamics have been seen.
#[derive(Debug, Clone, Copy)]
pub struct LatencyEstimator {
    pub(super) step_ns: u64,
    pub(super) costs: [f64; LATENCY_CANDIDATES],
    pub(super) informative_epochs: u32,
    pub(super) latency_ns: u64,
}

impl LatencyEstimator {
    pub fn new(max_latency_s: f64) -> Self {
        Self {
            step_ns: (max_latency_s.max(0.0) * 1e9 / (LATENCY_CANDIDATES - 1) as f64) as u64,
            costs: [0.0; LATENCY_CANDIDATES],
            informative_epochs: 0,
            latency_ns: 0,
        }
    }

    pub(super) fn observe(
        &mut self,
        dv: &DeltaVBuffer,
        t1_ns: u64,
        t0_ns: u64,
        t_s: f64,
        z_norm: f64,
    ) -> u64 {
        let mut norms = [0.0; LATENCY_CANDIDATES];
        for (k, n) in norms.iter_mut().enumerate() {
            let l = self.step_ns * k as u64;
            match (
                dv.sum_at(t1_ns.saturating_sub(l)),
                dv.sum_at(t0_ns.saturating_sub(l)),
            ) {
                (Some(s1), Some(s0)) => *n = (s1 - s0).norm() / t_s,
                _ => return self.latency_ns,
            }
        }
        let (lo, hi) = norms
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &n| {
                (a.min(n), b.max(n))
            });
        // Only epochs where the candidates differ (the vehicle accelerates) carry information.
        if hi - lo < 0.02 {
            return self.latency_ns;
        }
        for (c, n) in self.costs.iter_mut().zip(norms) {
            *c = 0.98 * *c + (z_norm - n).powi(2);
        }
        self.informative_epochs += 1;
        if self.informative_epochs >= 20 {
            let best = (0..LATENCY_CANDIDATES)
                .min_by(|&a, &b| self.costs[a].total_cmp(&self.costs[b]))
                .unwrap_or(0);
            self.latency_ns = self.step_ns * best as u64;
        }
        self.latency_ns
    }
}
