//! What the GPS protocols share: NED velocity from ground speed and course, vertical velocity
//! from the altitude rate (NMEA and GPS_RAW_INT have none). (UTC: `shared::time`.)

/// Vertical velocity from the altitudes of the last epochs: the least-squares slope over the
/// last ≤ 1.2 s (at most 8 epochs). Noisy and about half a window late; used only where the
/// protocol gives no vertical velocity.
#[derive(Debug, Clone, Default)]
pub struct AltitudeRate {
    points: [(i64, f64); 8],
    len: usize,
}

impl AltitudeRate {
    const SPAN_NS: i64 = 1_200_000_000;

    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// Adds an epoch (time ns on the receiver's clock, altitude m); returns the down velocity
    /// (m/s) once two epochs at least 50 ms apart are in the window.
    pub fn push(&mut self, t_ns: i64, alt_m: f64) -> Option<f64> {
        if self.len > 0 && t_ns <= self.points[self.len - 1].0 {
            self.clear();
        }
        if self.len == self.points.len() {
            self.points.copy_within(1.., 0);
            self.len -= 1;
        }
        self.points[self.len] = (t_ns, alt_m);
        self.len += 1;
        let mut first = 0;
        while first < self.len && t_ns - self.points[first].0 > Self::SPAN_NS {
            first += 1;
        }
        if first > 0 {
            self.points.copy_within(first..self.len, 0);
            self.len -= first;
        }
        let pts = &self.points[..self.len];
        if pts.len() < 2 || pts[pts.len() - 1].0 - pts[0].0 < 50_000_000 {
            return None;
        }
        let t_ref = pts[pts.len() - 1].0;
        let n = pts.len() as f64;
        let (mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0);
        for &(t, a) in pts {
            let x = (t - t_ref) as f64 * 1e-9;
            sx += x;
            sy += a;
            sxx += x * x;
            sxy += x * a;
        }
        let den = n * sxx - sx * sx;
        (den > 0.0).then(|| -(n * sxy - sx * sy) / den)
    }
}

/// NED velocity from ground speed (m/s), course over ground (° from true north) and down
/// velocity.
pub fn ned_from_speed_course(speed_m_s: f64, course_deg: f64, vel_d_m_s: f64) -> [f64; 3] {
    let c = course_deg.to_radians();
    [speed_m_s * c.cos(), speed_m_s * c.sin(), vel_d_m_s]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn altitude_rate_is_the_slope_of_the_last_epochs() {
        let mut r = AltitudeRate::default();
        assert_eq!(r.push(0, 100.0), None);
        // Climbing at 2 m/s, 10 Hz: down velocity −2.
        let mut last = None;
        for k in 1..20 {
            last = r.push(k * 100_000_000, 100.0 + 0.2 * k as f64);
        }
        assert!((last.unwrap() + 2.0).abs() < 1e-9, "{last:?}");
        // The receiver restarts its clock: history is dropped.
        assert_eq!(r.push(0, 50.0), None);
        let v = ned_from_speed_course(10.0, 90.0, 0.5);
        assert!(v[0].abs() < 1e-12 && (v[1] - 10.0).abs() < 1e-12 && v[2] == 0.5);
    }
}
