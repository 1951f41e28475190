//! Latency statistics in constant memory: a histogram of 10 µs bins up to 100 ms; the χ²
//! quantiles of the estimator's gates and consistency bounds.

pub use spinatt_estimator::chi2::{chi2_95, chi2_quantile};

/// A latency histogram (percentiles to 10 µs, exact maximum).
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    bins: Vec<u32>,
    over: u64,
    count: u64,
    max_ns: u64,
}

const BIN_NS: u64 = 10_000;
const BINS: usize = 10_000;

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self {
            bins: vec![0; BINS],
            over: 0,
            count: 0,
            max_ns: 0,
        }
    }
}

/// Percentiles of a histogram, µs.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LatencySummary {
    pub count: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub max_us: f64,
}

impl LatencyHistogram {
    pub fn add(&mut self, ns: u64) {
        self.count += 1;
        self.max_ns = self.max_ns.max(ns);
        match self.bins.get_mut((ns / BIN_NS) as usize) {
            Some(b) => *b = b.saturating_add(1),
            None => self.over += 1,
        }
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    /// The value below which a fraction `q` of the samples lie (bin centre), ns.
    pub fn quantile_ns(&self, q: f64) -> Option<u64> {
        if self.count == 0 {
            return None;
        }
        let rank = ((self.count - 1) as f64 * q.clamp(0.0, 1.0)).round() as u64 + 1;
        let mut seen = 0u64;
        for (i, &n) in self.bins.iter().enumerate() {
            seen += n as u64;
            if seen >= rank {
                return Some((i as u64 * BIN_NS + BIN_NS / 2).min(self.max_ns));
            }
        }
        Some(self.max_ns)
    }

    pub fn summary(&self) -> LatencySummary {
        let us = |q| self.quantile_ns(q).unwrap_or(0) as f64 * 1e-3;
        LatencySummary {
            count: self.count,
            p50_us: us(0.5),
            p99_us: us(0.99),
            max_us: self.max_ns as f64 * 1e-3,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_known_distribution() {
        let mut h = LatencyHistogram::default();
        assert_eq!(h.quantile_ns(0.5), None);
        // 1..=1000 µs.
        for us in 1..=1000u64 {
            h.add(us * 1000);
        }
        h.add(5_000_000_000); // one 5 s outlier, beyond the bins
        let s = h.summary();
        assert_eq!(s.count, 1001);
        assert!((s.p50_us - 500.0).abs() <= 10.0, "{s:?}");
        assert!((s.p99_us - 990.0).abs() <= 10.0, "{s:?}");
        assert_eq!(s.max_us, 5_000_000.0);
    }
}
