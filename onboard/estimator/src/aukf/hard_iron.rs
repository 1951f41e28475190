//! A magnet on the body, learned online and taken out of the field.
//!
//! A magnet fixed to the body adds a constant b to every field sample in body axes: the
//! samples then lie on a sphere of the earth field's norm r₀ around b. Every sample goes into
//! exponentially weighted sums of x = (2m, 1) and y = ‖m‖² (the free sphere fit is linear:
//! ‖m‖² = 2 m·b + c with c = r² − ‖b‖²). From them b is found by the free fit (a ridge on b,
//! so that directions the body has not turned through stay at 0) and then by Gauss–Newton on
//! the sphere of the learned norm, which removes the free fit's trade between b and r over the
//! cap of orientations the body has turned through.
//!
//! The raw field is used whenever its norm is consistent with the learned one; only when it
//! is not (RMS off by more than half the disturbance threshold over a second) is b solved
//! for, and taken out only when the samples lie on the learned-norm sphere (RMS within half
//! of that threshold; the free fit finds that radius too; ‖b‖ above half of it) and the
//! corrected field stays constant in the gyro's frame over `DIRECTION_TAU_S` — which a field
//! that changes around the body does not, whatever sphere its norms happen to fit. So a clean
//! field is left exactly as it was. b stays out while the corrected norm fits better than the
//! raw one and the corrected field stays steady. A field the sphere stops explaining (the magnet moved or
//! was removed, the field around the body changed) starts the learning again.

use super::field::{SphereSums, across_horizontal_field};
use crate::math::{Quat, Vec3};
use nalgebra::Matrix3;

/// The prior σ of each component of a magnet's field at the sensor, µT (a ridge: a direction
/// the body has not turned through stays near 0).
const PRIOR_SIGMA_UT: f64 = 100.0;
/// The σ of one sample's norm that scales the ridge (a calibrated magnetometer's), µT.
const RIDGE_NOISE_UT: f64 = 1.0;
/// The norm errors of either hypothesis, and the corrected field's deviation in the gyro's
/// frame, are smoothed over this, s (shorter than a window, longer than a magnetometer's
/// noise).
const CONSISTENCY_TAU_S: f64 = 1.0;
/// A fit needs this many seconds of samples since it started.
const MIN_LEARNED_S: f64 = 2.0;
/// The corrected field in the gyro's frame is compared with its own mean over this, s (short
/// enough for the gyro's drift over it to be far below a µT's worth).
const DIRECTION_TAU_S: f64 = 2.0;

/// The sphere fitted to the field samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct SphereFit {
    /// The magnet's field at the sensor, body axes, µT.
    pub(super) b_body_ut: Vec3,
    /// RMS of the samples' distance from the sphere (of the learned field norm), µT.
    pub(super) rms_ut: f64,
    /// The radius of the sphere fitted with the radius free, µT.
    pub(super) free_radius_ut: f64,
    /// The regularised JᵀJ of b on the sphere and the residual variance of ‖m − b‖² − r₀²
    /// (µT⁴): var_e (JᵀJ)⁻¹ is the covariance of b.
    normal: Matrix3<f64>,
    var_e: f64,
}

impl SphereFit {
    /// Covariance of b (body axes), µT².
    fn cov_b_ut2(&self) -> Matrix3<f64> {
        self.normal.try_inverse().unwrap_or_else(Matrix3::zeros) * self.var_e
    }
}

#[derive(Debug, Clone)]
pub(super) struct HardIron {
    /// The sums of the sphere fit, forgetting over the learning's time.
    sums: SphereSums,
    pub(super) fit: Option<SphereFit>,
    /// Smoothed squares of the raw norm's error and of the corrected one's (against the
    /// learned field norm; None until there is a fit), µT².
    e2_raw: f64,
    e2_fit: Option<f64>,
    /// The corrected field in the gyro's frame low-passed, and the smoothed square of its
    /// deviation from that (a magnet on the body leaves it constant; a field that changes
    /// around the body does not, whatever sphere its norms happen to fit), µT².
    dir_mean_ut: Option<Vec3>,
    e2_dir: Option<f64>,
    /// b is being taken out of the field.
    pub(super) active: bool,
    /// Seconds during which b was taken out, since start.
    pub(super) active_s: f64,
    /// The b last taken out, µT.
    pub(super) last_applied_ut: Option<Vec3>,
    /// The last field sample's stamp: the smoothing and forgetting run on the time between
    /// field samples (a magnetometer slower than the gyro is the rule).
    last_stamp_ns: Option<u64>,
}

impl Default for HardIron {
    fn default() -> Self {
        Self {
            sums: SphereSums::default(),
            fit: None,
            e2_raw: 0.0,
            e2_fit: None,
            dir_mean_ut: None,
            e2_dir: None,
            active: false,
            active_s: 0.0,
            last_applied_ut: None,
            last_stamp_ns: None,
        }
    }
}

impl HardIron {
    fn restart(&mut self) {
        *self = Self {
            active_s: self.active_s,
            last_applied_ut: self.last_applied_ut,
            last_stamp_ns: self.last_stamp_ns,
            e2_raw: self.e2_raw,
            ..Self::default()
        };
    }

    /// One field sample `m_body_ut` at `stamp_ns`, with the gyro's attitude `q_int`;
    /// `field_norm_ut` the learned field norm (None until it is learned), `threshold_ut` the
    /// disturbance test's norm threshold, `tau_s` the forgetting time (0: off). Returns the
    /// field to use.
    pub(super) fn step(
        &mut self,
        m_body_ut: &Vec3,
        q_int: &Quat,
        stamp_ns: u64,
        field_norm_ut: Option<f64>,
        threshold_ut: f64,
        tau_s: f64,
    ) -> Vec3 {
        if tau_s <= 0.0 {
            return *m_body_ut;
        }
        let last = self.last_stamp_ns.replace(stamp_ns);
        let dt_s = match last {
            Some(t) if stamp_ns > t => (stamp_ns - t) as f64 * 1e-9,
            // The first sample, or one not after the last: nothing to weigh it by.
            _ => return *m_body_ut,
        };
        let forget = (-dt_s / tau_s).exp();
        self.sums.add(m_body_ut, dt_s, forget);
        let Some(norm_ut) = field_norm_ut else {
            self.active = false;
            return *m_body_ut;
        };
        let a = dt_s / (CONSISTENCY_TAU_S + dt_s);
        let raw = m_body_ut.norm() - norm_ut;
        self.e2_raw += a * (raw * raw - self.e2_raw);
        let half2 = 0.25 * threshold_ut * threshold_ut;
        let th2 = threshold_ut * threshold_ut;
        // While the raw field is clean nothing is solved (the sums still run): the sphere is
        // needed only to decide for a disturbed field, and to stay with it.
        self.fit = if self.sums.w_s >= MIN_LEARNED_S && (self.active || self.e2_raw > half2) {
            self.solve(norm_ut)
        } else {
            None
        };
        let Some(f) = self.fit else {
            self.e2_fit = None;
            self.dir_mean_ut = None;
            self.e2_dir = None;
            self.active = false;
            return *m_body_ut;
        };
        let v = q_int * (m_body_ut - f.b_body_ut);
        let mean = self.dir_mean_ut.get_or_insert(v);
        *mean += (v - *mean) * (dt_s / (DIRECTION_TAU_S + dt_s));
        let dev2 = (v - *mean).norm_squared();
        let e2_dir = self.e2_dir.map_or(th2, |e2| e2 + a * (dev2 - e2));
        self.e2_dir = Some(e2_dir);
        let c = (m_body_ut - f.b_body_ut).norm() - norm_ut;
        // A new fit starts on the threshold: it has to show that it explains the samples.
        let e2_fit = self.e2_fit.map_or(th2, |e2| e2 + a * (c * c - e2));
        self.e2_fit = Some(e2_fit);
        if e2_fit > th2 {
            // The samples have left the sphere: the magnet moved or went, or the field around
            // the body changed. Learn again from here.
            self.restart();
            return *m_body_ut;
        }
        // The samples lie on the sphere of the learned norm, a free fit finds that radius too
        // (the body has turned through enough of it to tell), and b is large enough to be
        // what puts the raw field off.
        let sphere_ok = f.rms_ut * f.rms_ut < half2
            && (f.free_radius_ut - norm_ut).abs() < 0.5 * threshold_ut
            && f.b_body_ut.norm() > 0.5 * threshold_ut;
        self.active = sphere_ok
            && if self.active {
                // Until the raw field fits the learned norm better (the magnet went) or the
                // corrected one stops being steady in the gyro's frame.
                e2_fit < self.e2_raw && e2_dir < th2
            } else {
                e2_fit < half2 && e2_dir < half2 && self.e2_raw > half2
            };
        if !self.active {
            return *m_body_ut;
        }
        self.active_s += dt_s;
        self.last_applied_ut = Some(f.b_body_ut);
        m_body_ut - f.b_body_ut
    }

    /// The ridge-regularised least squares over the sums; None when not solvable. The free
    /// fit (b, c) starts b, which is then found on the sphere of the learned field norm
    /// (Gauss–Newton on ‖m − b‖² − r₀², from the same sums): over the cap of orientations a
    /// body turns through, b along the cap's axis and the radius trade off in the free fit,
    /// and the known norm removes that freedom.
    fn solve(&self, norm_ut: f64) -> Option<SphereFit> {
        let ridge = (2.0 * norm_ut * RIDGE_NOISE_UT / PRIOR_SIGMA_UT).powi(2);
        let mut n = self.sums.ata;
        for i in 0..3 {
            n[(i, i)] += ridge;
        }
        // c is free; a tiny ridge keeps n definite before any sample varies.
        n[(3, 3)] += 1e-9 * (1.0 + n[(3, 3)]);
        let theta = n.cholesky()?.solve(&self.sums.aty);
        let b_free = Vec3::new(theta[0], theta[1], theta[2]);
        let free_radius_ut = (theta[3] + b_free.norm_squared()).max(0.0).sqrt();
        let (b, normal, var_e) = self.on_sphere(b_free, norm_ut, ridge)?;
        let rms_ut = var_e.sqrt() / (2.0 * norm_ut);
        (rms_ut.is_finite() && b.iter().all(|v| v.is_finite())).then_some(SphereFit {
            b_body_ut: b,
            rms_ut,
            free_radius_ut,
            normal,
            var_e,
        })
    }

    /// b on the sphere of radius `r0_ut`: Gauss–Newton from `b0` on e = ‖m‖² − 2 m·b + ‖b‖² −
    /// r₀², whose sums over the samples follow from Σ m, Σ m mᵀ, Σ y, Σ y m and Σ y² (y =
    /// ‖m‖²). Returns b, the regularised JᵀJ and the residual variance of e.
    fn on_sphere(&self, b0: Vec3, r0_ut: f64, ridge: f64) -> Option<(Vec3, Matrix3<f64>, f64)> {
        let s2: Matrix3<f64> = self.sums.ata.fixed_view::<3, 3>(0, 0) / 4.0;
        let s1: Vec3 = self.sums.ata.fixed_view::<3, 1>(0, 3) / 2.0;
        let s0 = self.sums.ata[(3, 3)];
        let sym: Vec3 = self.sums.aty.fixed_rows::<3>(0) / 2.0;
        let sy = self.sums.aty[3];
        let jtj_at = |b: &Vec3| {
            (s2 - s1 * b.transpose() - b * s1.transpose() + b * b.transpose() * s0) * 4.0
                + Matrix3::identity() * ridge
        };
        let mut b = b0;
        for _ in 0..3 {
            let k = b.norm_squared() - r0_ut * r0_ut;
            let sum_e = sy - 2.0 * s1.dot(&b) + s0 * k;
            let sum_me = sym - s2 * b * 2.0 + s1 * k;
            // Σ J e with J = −2 (m − b), plus the ridge's pull towards 0.
            let grad = (sum_me - b * sum_e) * -2.0 + b * ridge;
            b -= jtj_at(&b).cholesky()?.solve(&grad);
        }
        let k = b.norm_squared() - r0_ut * r0_ut;
        let cost = self.sums.yty + 4.0 * b.dot(&(s2 * b)) + s0 * k * k - 4.0 * b.dot(&sym)
            + 2.0 * k * sy
            - 4.0 * k * s1.dot(&b);
        let var_e = cost.max(0.0) / (s0 - 3.0).max(1.0);
        Some((b, jtj_at(&b), var_e))
    }

    /// The heading σ that the uncertainty of b adds, rad: its part across the horizontal
    /// field, over the horizontal field (`q_ned_from_body` the attitude, `m_ned_ut` the
    /// field). 0 while b is not taken out.
    pub(super) fn yaw_sigma_rad(&self, q_ned_from_body: &Quat, m_ned_ut: &Vec3) -> f64 {
        let (true, Some(f)) = (self.active, self.fit) else {
            return 0.0;
        };
        let (u, h) = across_horizontal_field(q_ned_from_body, m_ned_ut);
        // The residuals are the orientation's (iron, scale), not white: b is known no better
        // than the sphere's own residual, whatever the number of samples.
        let var = u.dot(&(f.cov_b_ut2() * u)).max(0.0) + f.rms_ut * f.rms_ut;
        var.sqrt() / h
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::quat_from_rotvec;

    const EARTH_NED_UT: Vec3 = Vec3::new(20.0, 1.0, 40.0);
    const DT_S: f64 = 0.01;
    const TAU_S: f64 = 20.0;

    fn stamp(t_s: f64) -> u64 {
        (t_s * 1e9).round() as u64
    }

    /// The field of a body tumbling about a slowly turning axis, plus `b`, with a
    /// deterministic ±0.5 µT ripple, from `t0` for `secs`, every `DT_S`.
    fn run(h: &mut HardIron, b: Vec3, t0: f64, secs: f64, out: &mut Vec<(Vec3, Vec3)>) {
        run_every(h, b, t0, secs, 1, out);
    }

    /// The same with a field sample every `every` steps.
    fn run_every(
        h: &mut HardIron,
        b: Vec3,
        t0: f64,
        secs: f64,
        every: usize,
        out: &mut Vec<(Vec3, Vec3)>,
    ) {
        let norm = EARTH_NED_UT.norm();
        let th = 0.1 * norm;
        let n = (secs / DT_S) as usize;
        for k in (0..n).step_by(every) {
            let t = t0 + k as f64 * DT_S;
            let q = quat_from_rotvec(&Vec3::new(0.9 * t, 0.5 * (0.3 * t).sin() * t, 0.4 * t));
            let ripple = Vec3::new((7.0 * t).sin(), (11.0 * t).cos(), (5.0 * t).sin()) * 0.5;
            let truth = q.inverse() * EARTH_NED_UT;
            let m = truth + b + ripple;
            out.push((truth, h.step(&m, &q, stamp(t), Some(norm), th, TAU_S)));
        }
    }

    fn rms(v: &[(Vec3, Vec3)]) -> f64 {
        (v.iter().map(|(a, b)| (a - b).norm_squared()).sum::<f64>() / v.len() as f64).sqrt()
    }

    #[test]
    fn a_magnet_on_the_body_is_learned_and_taken_out() {
        let mut h = HardIron::default();
        let b = Vec3::new(-7.0, -1.0, 58.0);
        let mut out = Vec::new();
        run(&mut h, b, 0.0, 30.0, &mut out);
        assert!(h.active, "the magnet's field is taken out");
        let f = h.fit.unwrap();
        assert!((f.b_body_ut - b).norm() < 0.5, "b = {:?}", f.b_body_ut);
        // After the first 10 s the corrected field is the earth's within the ripple.
        let late = rms(&out[1000..]);
        assert!(late < 1.0, "corrected field RMS {late} µT");
        assert!(h.active_s > 20.0, "applied {} s", h.active_s);
    }

    #[test]
    fn a_weaker_magnet_is_taken_out_too() {
        // 6 µT: the raw norm is off by less than the disturbance threshold (4.5 µT) most of
        // the time, so the field passes the disturbance test while its heading is off by up
        // to 6 / 20 rad; its RMS over a second is above half the threshold.
        let mut h = HardIron::default();
        let b = Vec3::new(1.0, 0.0, 6.0);
        let mut out = Vec::new();
        run(&mut h, b, 0.0, 30.0, &mut out);
        assert!(h.active, "taken out");
        let got = h.last_applied_ut.expect("applied");
        assert!((got - b).norm() < 0.5, "b = {got:?}");
        assert!(rms(&out[1000..]) < 1.0, "RMS {} µT", rms(&out[1000..]));
    }

    /// A magnetometer at a fifth of the rate learns on the same clock: taken out after about
    /// as many seconds.
    #[test]
    fn a_slower_magnetometer_learns_on_the_same_clock() {
        let b = Vec3::new(-7.0, -1.0, 58.0);
        let (mut fast, mut slow) = (HardIron::default(), HardIron::default());
        let mut out = Vec::new();
        run(&mut fast, b, 0.0, 30.0, &mut out);
        run_every(&mut slow, b, 0.0, 30.0, 5, &mut out);
        assert!(slow.active);
        let f = slow.last_applied_ut.expect("applied");
        assert!((f - b).norm() < 0.5, "b = {f:?}");
        assert!(
            (slow.active_s - fast.active_s).abs() < 2.0,
            "taken out for {} s at a fifth of the rate, {} s at the full rate",
            slow.active_s,
            fast.active_s
        );
    }

    #[test]
    fn a_clean_field_is_left_as_it_was() {
        let mut h = HardIron::default();
        let mut out = Vec::new();
        run(&mut h, Vec3::zeros(), 0.0, 30.0, &mut out);
        assert!(!h.active);
        assert_eq!(h.active_s, 0.0);
        assert!(
            out.iter()
                .all(|(t, m)| (t - m).norm() <= 0.51 * 3f64.sqrt())
        );
    }

    #[test]
    fn a_removed_magnet_is_forgotten() {
        let mut h = HardIron::default();
        let mut out = Vec::new();
        run(&mut h, Vec3::new(30.0, 0.0, -20.0), 0.0, 30.0, &mut out);
        assert!(h.active);
        let b = h.last_applied_ut.expect("applied");
        assert!((b - Vec3::new(30.0, 0.0, -20.0)).norm() < 0.5, "b = {b:?}");
        out.clear();
        run(&mut h, Vec3::zeros(), 30.0, 20.0, &mut out);
        assert!(!h.active, "the raw field is used again");
        // Within 2 s of the removal the raw field is passed through again.
        assert!(rms(&out[200..]) < 1.0, "RMS {} µT", rms(&out[200..]));
    }

    #[test]
    fn a_field_no_sphere_explains_is_not_corrected() {
        // A field that changes in the navigation frame (iron nearby moving past) is no magnet
        // on the body: nothing is taken out.
        let mut h = HardIron::default();
        let norm = EARTH_NED_UT.norm();
        for k in 0..4000 {
            let t = k as f64 * DT_S;
            let q = quat_from_rotvec(&Vec3::new(0.9 * t, 0.2 * t, 0.4 * t));
            let disturbance = Vec3::new(25.0 * (0.7 * t).sin(), 15.0 * (1.3 * t).cos(), 0.0);
            let m = q.inverse() * (EARTH_NED_UT + disturbance);
            let out = h.step(&m, &q, stamp(t), Some(norm), 0.1 * norm, TAU_S);
            assert_eq!(out, m, "at {t} s");
        }
        assert!(!h.active);
    }

    #[test]
    fn off_means_off() {
        let mut h = HardIron::default();
        let m = Vec3::new(100.0, 0.0, 0.0);
        for k in 0..1000u64 {
            assert_eq!(
                h.step(&m, &Quat::identity(), k * 10_000_000, Some(45.0), 4.5, 0.0),
                m
            );
        }
        assert!(h.fit.is_none());
    }
}
