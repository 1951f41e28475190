//! The magnetometer's delay behind the gyro, learned online, and the field carried to the
//! sample's instant.
//!
//! A field sample that is d late is the field in the body axes of d ago. Carried into the
//! gyro's frame with the current attitude it is off by d (ω × m) there: m_int ≈ const + d u,
//! u = C(q_int) (ω × m). A fixed field is constant in that frame, so the fast part of m_int
//! (high-passed) regressed on the fast part of u gives d. What else moves the field there —
//! a magnet on the body (C b, whose derivative is C (ω × b), a quarter period out of phase), a
//! gyro scale error (a slow rotation of m_int about ω, perpendicular to u) — is not
//! correlated with u, so it widens the estimate's spread but does not bias it.

use crate::math::{Quat, Vec3};

/// The high-pass that leaves the fast part of the field and of u, s.
const HIGHPASS_TAU_S: f64 = 1.0;
/// Above this rate a rotation by ω d is no longer nearly linear in d for the largest delays
/// learned: such samples do not teach it, rad/s.
const MAX_LEARN_RATE_RAD_S: f64 = 10.0;
/// The prior σ of a magnetometer's delay (a few samples of its own filter), s: the delay used
/// is the regression's shrunk by σ₀² / (σ₀² + SE²), so a poorly determined one (a magnet on
/// the body, little rotation) stays near 0 without a threshold.
const PRIOR_SIGMA_S: f64 = 0.01;

#[derive(Debug, Clone, Copy)]
struct HighPassed {
    stamp_ns: u64,
    m_in: Vec3,
    m_out: Vec3,
    u_in: Vec3,
    u_out: Vec3,
}

/// Exponentially weighted sums of the regression and the delay in use.
#[derive(Debug, Clone)]
pub(super) struct MagDelay {
    hp: Option<HighPassed>,
    s_mu: f64,
    s_uu: f64,
    s_mm: f64,
    /// Seconds learned, up to the forgetting time.
    learned_s: f64,
    /// The delay the field is compensated for, s.
    pub(super) delay_s: f64,
}

impl Default for MagDelay {
    fn default() -> Self {
        Self {
            hp: None,
            s_mu: 0.0,
            s_uu: 0.0,
            s_mm: 0.0,
            learned_s: 0.0,
            delay_s: 0.0,
        }
    }
}

impl MagDelay {
    /// After a gap the high-pass starts again; what was learned stays (a sensor property).
    pub(super) fn restart(&mut self) {
        self.hp = None;
    }

    /// Learns from one field sample (`mag_body_ut` as measured, `w_body_rad_s` the gyro's rate,
    /// `q_int` the gyro's frame after this sample) and returns the field at the sample's
    /// instant, carried there with `attitude_at` (the gyro's frame at an earlier time, from the
    /// window's ring). `max_s` bounds the delay (0: none is learned or applied); `tau_s` is the
    /// forgetting time. The field may come less often than the gyro: the high-pass and the
    /// forgetting run on the time between field samples.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn step(
        &mut self,
        stamp_ns: u64,
        q_int: &Quat,
        w_body_rad_s: &Vec3,
        mag_body_ut: &Vec3,
        max_s: f64,
        tau_s: f64,
        attitude_at: impl Fn(u64) -> Quat,
    ) -> Vec3 {
        if max_s <= 0.0 {
            return *mag_body_ut;
        }
        let m_int = q_int * mag_body_ut;
        let u_int = q_int * w_body_rad_s.cross(mag_body_ut);
        match self.hp.as_mut() {
            None => {
                self.hp = Some(HighPassed {
                    stamp_ns,
                    m_in: m_int,
                    m_out: Vec3::zeros(),
                    u_in: u_int,
                    u_out: Vec3::zeros(),
                });
            }
            Some(h) if stamp_ns > h.stamp_ns => {
                let dt_s = (stamp_ns - h.stamp_ns) as f64 * 1e-9;
                h.stamp_ns = stamp_ns;
                let a = HIGHPASS_TAU_S / (HIGHPASS_TAU_S + dt_s);
                h.m_out = (h.m_out + m_int - h.m_in) * a;
                h.u_out = (h.u_out + u_int - h.u_in) * a;
                h.m_in = m_int;
                h.u_in = u_int;
                if w_body_rad_s.norm() < MAX_LEARN_RATE_RAD_S {
                    let k = (dt_s / tau_s).min(1.0);
                    self.s_mu += (h.m_out.dot(&h.u_out) - self.s_mu) * k;
                    self.s_uu += (h.u_out.norm_squared() - self.s_uu) * k;
                    self.s_mm += (h.m_out.norm_squared() - self.s_mm) * k;
                    self.learned_s = (self.learned_s + dt_s).min(tau_s);
                    self.adopt(max_s);
                }
            }
            // A repeated stamp: nothing to learn from.
            Some(_) => {}
        }
        // The rotation the gyro measured over the delay (not ω d: a tap's short spike of rate
        // is averaged over it, as the magnetometer's own filter does).
        if self.delay_s > 0.0 {
            let then_ns = stamp_ns.saturating_sub((self.delay_s * 1e9) as u64);
            q_int.inverse() * (attitude_at(then_ns) * mag_body_ut)
        } else {
            *mag_body_ut
        }
    }

    /// The delay used: the regression's, shrunk towards 0 by its standard error, within
    /// [0, max_s].
    fn adopt(&mut self, max_s: f64) {
        if let Some((d, se)) = self.estimate() {
            let shrink = PRIOR_SIGMA_S.powi(2) / (PRIOR_SIGMA_S.powi(2) + se * se);
            self.delay_s = (d * shrink).clamp(0.0, max_s);
        }
    }

    /// The regression's delay and its standard error (residual power over the regressor's,
    /// per independent stretch of the high-pass), s.
    fn estimate(&self) -> Option<(f64, f64)> {
        // No rotation learned from yet (or a NaN): no estimate.
        if self.s_uu.is_nan() || self.s_uu <= 0.0 {
            return None;
        }
        let d = self.s_mu / self.s_uu;
        let residual = (self.s_mm - d * self.s_mu).max(0.0);
        let stretches = (self.learned_s / HIGHPASS_TAU_S).max(1.0);
        let se = (residual / self.s_uu / stretches).sqrt();
        (d.is_finite() && se.is_finite()).then_some((d, se))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::quat_from_rotvec;

    /// A body tumbling at a few rad/s in a fixed field, its magnetometer `delay` late (the
    /// field of `delay` ago, interpolated exactly), with white noise: the learned delay.
    fn learn(
        delay_s: f64,
        noise_ut: f64,
        magnet_ut: Vec3,
        every: usize,
        max_s: f64,
    ) -> (MagDelay, f64) {
        let dt = 1.0 / 286.0;
        let field_ned_ut = Vec3::new(20.0, 1.0, 45.0);
        let mut md = MagDelay::default();
        let mut normal = crate::math::lcg_normal(12345);
        let rate = |t: f64| {
            Vec3::new(
                3.0 * (1.3 * t).sin(),
                2.0 * (0.7 * t + 1.0).sin(),
                4.0 * (0.45 * t).cos(),
            )
        };
        // The attitude at a fine step, so that the delayed one is exact.
        let fine = 20;
        let h = dt / fine as f64;
        let n = (120.0 / dt) as usize;
        let mut q_hist = Vec::with_capacity(n * fine + 1);
        let mut q = Quat::identity();
        q_hist.push(q);
        for k in 0..n * fine {
            q *= quat_from_rotvec(&(rate(k as f64 * h) * h));
            q_hist.push(q);
        }
        let lag = (delay_s / h).round() as usize;
        let mut err2 = 0.0;
        let mut count = 0.0;
        for i in 1..n {
            let t = i as f64 * dt;
            let w = rate(t);
            // The gyro's attitude at the sample's instant (a rate integrated over the period
            // before it would lead by half a sample, which is a delay of its own).
            let q_int = q_hist[i * fine];
            let j = (i * fine).saturating_sub(lag);
            let m_meas = q_hist[j].inverse() * field_ned_ut
                + magnet_ut
                + Vec3::new(normal(), normal(), normal()) * noise_ut;
            let m_now = q_hist[i * fine].inverse() * field_ned_ut + magnet_ut;
            let stamp_ns = (t * 1e9) as u64;
            if i % every != 0 {
                continue;
            }
            // The gyro's frame at an earlier time, exact (the filter interpolates its ring).
            let at = |t_ns: u64| q_hist[((t_ns as f64 * 1e-9 / h).round() as usize).min(i * fine)];
            let m = md.step(stamp_ns, &q_int, &w, &m_meas, max_s, 60.0, at);
            if t > 60.0 {
                err2 += (m - m_now).norm_squared();
                count += 1.0;
            }
        }
        (md, (err2 / count).sqrt())
    }

    #[test]
    fn a_late_magnetometer_is_learned_and_compensated() {
        let (md, rms) = learn(0.010, 0.3, Vec3::zeros(), 1, 0.05);
        let (_, rms_uncompensated) = learn(0.010, 0.3, Vec3::zeros(), 1, 0.0);
        let (d, se) = md.estimate().unwrap();
        assert!((d - 0.010).abs() < 0.001, "delay {d} (se {se})");
        // The standard error is conservative (one independent value per second of high-pass).
        assert!(se < 0.002, "se {se}");
        assert!((md.delay_s - 0.010).abs() < 0.001, "{}", md.delay_s);
        // Uncompensated, 10 ms of a few rad/s in a 50 µT field; compensated, the noise
        // (0.3 µT per axis, 0.52 µT in norm) and the linearisation are what is left.
        assert!(
            rms_uncompensated > 1.5,
            "uncompensated {rms_uncompensated} µT"
        );
        assert!(
            rms < 0.7,
            "rms {rms} µT (uncompensated {rms_uncompensated})"
        );
    }

    /// A field at a fifth of the gyro's rate (57 Hz), 15 ms late: the same.
    #[test]
    fn a_slower_magnetometer_is_learned_too() {
        let (md, _) = learn(0.015, 0.3, Vec3::zeros(), 5, 0.05);
        let (d, se) = md.estimate().unwrap();
        assert!((d - 0.015).abs() < 0.0015, "delay {d} (se {se})");
        assert!((md.delay_s - 0.015).abs() < 0.0015, "{}", md.delay_s);
    }

    #[test]
    fn a_timely_magnetometer_and_a_magnet_on_the_body_learn_no_delay() {
        let (md, _) = learn(0.0, 0.3, Vec3::new(15.0, -8.0, 4.0), 1, 0.05);
        let (d, se) = md.estimate().unwrap();
        assert!(d.abs() < 0.001, "delay {d} (se {se})");
        assert!(md.delay_s < 0.001, "{}", md.delay_s);
    }

    #[test]
    fn at_rest_nothing_is_learned_and_off_means_off() {
        let mut md = MagDelay::default();
        let q = Quat::identity();
        let m = Vec3::new(20.0, 0.0, 45.0);
        let at = |_: u64| Quat::identity();
        for k in 0..10_000 {
            assert_eq!(
                md.step(k * 10_000_000, &q, &Vec3::zeros(), &m, 0.05, 60.0, at),
                m
            );
        }
        assert_eq!(md.delay_s, 0.0);
        let w = Vec3::new(0.0, 0.0, 3.0);
        md.delay_s = 0.01;
        assert_eq!(md.step(100_000_000_000, &q, &w, &m, 0.0, 60.0, at), m);
    }
}
