//! The magnetometer's residual offset (what its calibration left of the hard iron), learned
//! online from a clean field and taken out while a sphere explains the field samples down to
//! their noise.
//!
//! A calibrated magnetometer still reads a small constant b in body axes (the sphere's centre
//! moved by a µT is a heading error of up to b / B_h, ~2° at 30 µT of horizontal field). Every
//! clean field sample goes into sums of x = (2m, 1) and y = ‖m‖², forgetting over
//! `mag_offset_tau_s`: the free sphere fit ‖m‖² = 2 m·b + c is linear in (b, c). b is the
//! maximum a posteriori estimate with a prior N(0, σ₀² I): directions the body has not turned
//! through stay at 0, whatever the samples' number.
//!
//! Whether a sphere is the field's model at all is decided from the samples: the RMS distance
//! from the sphere of every sample the norm lets through (over `SPHERE_TAU_S`) must be within
//! `FIT_NOISE_RATIO_ON` of the norm's own white noise (measured from sample-to-sample
//! differences). A field that a sphere does not explain — a
//! soft iron, a field that changes as the body moves through a room, as in the BROAD trials,
//! whose residual is three times its noise — is left as it is.

use super::field::{SphereSums, across_horizontal_field};
use crate::math::{Quat, Vec3};
use nalgebra::Matrix3;

/// The fit's RMS over the noise's below which b is taken out…
const FIT_NOISE_RATIO_ON: f64 = 1.5;
/// …and above which it is no longer.
const FIT_NOISE_RATIO_OFF: f64 = 1.8;
/// A direction counts as turned through when the samples' scatter along it is this many
/// times the noise's variance.
const MIN_SCATTER_NOISE: f64 = 10.0;
/// Seconds of clean samples before b is taken out.
const MIN_LEARNED_S: f64 = 10.0;
/// The sums are solved this often (field time), s.
const SOLVE_EVERY_S: f64 = 0.1;
/// A sample is learned from while the field norm's error, smoothed over this (s), is within
/// `CLEAN_SHARE` of the disturbance threshold (a magnet, nearby iron: not the offset), and it
/// lies that close to the sphere found so far.
const CLEAN_TAU_S: f64 = 1.0;
const CLEAN_SHARE: f64 = 0.25;
/// The least noise σ the fit assumes, µT.
const NOISE_FLOOR_UT: f64 = 0.01;
/// The samples' distance from the sphere found is averaged over this, s.
const SPHERE_TAU_S: f64 = 30.0;

/// The offset found, with what decides whether it is used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct OffsetFit {
    pub(super) b_body_ut: Vec3,
    /// Covariance of b (body axes), µT².
    pub(super) cov_b_ut2: Matrix3<f64>,
    /// The sphere's radius, µT.
    pub(super) radius_ut: f64,
}

#[derive(Debug, Clone)]
pub(super) struct MagOffset {
    /// The sums of the sphere fit over the clean samples.
    sums: SphereSums,
    /// Σ λ (‖m_k‖ − ‖m_{k−1}‖)² and its weight: twice the norm's white-noise variance.
    d2: f64,
    d2_w: f64,
    last_norm_ut: Option<f64>,
    /// Smoothed square of the norm's error against the learned one, µT².
    e2_norm: f64,
    /// Σ λ of the squared distance of the samples from the sphere found, and its weight.
    e2_sphere: f64,
    e2_sphere_w: f64,
    since_solve_s: f64,
    pub(super) fit: Option<OffsetFit>,
    /// The offset is being taken out.
    pub(super) active: bool,
    /// Seconds during which it was, since start.
    pub(super) active_s: f64,
    /// How far the offset taken out has moved since the filter last looked, µT: the heading
    /// taken from the field moves with it.
    pub(super) moved_ut: Vec3,
    last_stamp_ns: Option<u64>,
}

impl Default for MagOffset {
    fn default() -> Self {
        Self {
            sums: SphereSums::default(),
            d2: 0.0,
            d2_w: 0.0,
            last_norm_ut: None,
            e2_norm: 0.0,
            e2_sphere: 0.0,
            e2_sphere_w: 0.0,
            since_solve_s: 0.0,
            fit: None,
            active: false,
            active_s: 0.0,
            moved_ut: Vec3::zeros(),
            last_stamp_ns: None,
        }
    }
}

impl MagOffset {
    /// One raw field sample `m_body_ut` at `stamp_ns`; `field_norm_ut` the learned field norm
    /// (None until it is learned), `threshold_ut` the disturbance test's norm threshold,
    /// `learn`: the sample may be learned from (the field is not disturbed); `apply`: the
    /// offset may be taken out of it (no magnet is being taken out: that fit holds the offset
    /// too); `tau_s` the forgetting time (0: off), `prior_ut` σ₀. Returns the offset to take
    /// out (zero when none).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn step(
        &mut self,
        m_body_ut: &Vec3,
        stamp_ns: u64,
        field_norm_ut: Option<f64>,
        threshold_ut: f64,
        learn: bool,
        apply: bool,
        tau_s: f64,
        prior_ut: f64,
    ) -> Vec3 {
        if tau_s <= 0.0 {
            return Vec3::zeros();
        }
        let last = self.last_stamp_ns.replace(stamp_ns);
        let dt_s = match last {
            Some(t) if stamp_ns > t => (stamp_ns - t) as f64 * 1e-9,
            _ => return self.applied_if(apply),
        };
        let norm = m_body_ut.norm();
        let last_norm = self.last_norm_ut.replace(norm);
        let Some(field_norm_ut) = field_norm_ut else {
            return self.applied_if(apply);
        };
        let e = norm - field_norm_ut;
        self.e2_norm += dt_s / (CLEAN_TAU_S + dt_s) * (e * e - self.e2_norm);
        // Against the sphere found so far (the learned norm before there is one).
        let off_ut = match self.fit {
            Some(f) => (m_body_ut - f.b_body_ut).norm() - f.radius_ut,
            None => e,
        };
        let norm_clean =
            learn && apply && self.e2_norm < CLEAN_SHARE.powi(2) * threshold_ut * threshold_ut;
        let forget = (-dt_s / tau_s).exp();
        if norm_clean && self.fit.is_some() {
            // Every sample the norm does not reject tells how well the sphere explains the
            // field, the ones it then leaves out included.
            let forget = (-dt_s / SPHERE_TAU_S).exp();
            self.e2_sphere = self.e2_sphere * forget + off_ut * off_ut;
            self.e2_sphere_w = self.e2_sphere_w * forget + 1.0;
        }
        if norm_clean && off_ut.abs() < CLEAN_SHARE * threshold_ut {
            self.sums.add(m_body_ut, dt_s, forget);
            if let Some(n0) = last_norm {
                self.d2 = self.d2 * forget + (norm - n0).powi(2);
                self.d2_w = self.d2_w * forget + 1.0;
            }
        }
        self.since_solve_s += dt_s;
        if self.since_solve_s >= SOLVE_EVERY_S {
            self.since_solve_s = 0.0;
            self.solve_and_decide(prior_ut);
        }
        if apply && self.active {
            self.active_s += dt_s;
        }
        self.applied_if(apply)
    }

    fn applied_if(&self, apply: bool) -> Vec3 {
        if apply { self.applied() } else { Vec3::zeros() }
    }

    fn applied(&self) -> Vec3 {
        match (self.active, self.fit) {
            (true, Some(f)) => f.b_body_ut,
            _ => Vec3::zeros(),
        }
    }

    /// RMS distance from the sphere of the samples the norm does not reject, µT.
    pub(super) fn sphere_rms_ut(&self) -> Option<f64> {
        (self.e2_sphere_w > 0.0).then(|| (self.e2_sphere / self.e2_sphere_w).sqrt())
    }

    /// The norm's white-noise σ, µT (at least `NOISE_FLOOR_UT`: a noiseless or quantised
    /// field still leaves the fit a finite weight).
    fn noise_ut(&self) -> Option<f64> {
        (self.d2_w > 0.0).then(|| (0.5 * self.d2 / self.d2_w).sqrt().max(NOISE_FLOOR_UT))
    }

    /// Solves the sums and decides whether b is taken out; how far the offset taken out moves
    /// is kept for the filter (`moved_ut`).
    fn solve_and_decide(&mut self, prior_ut: f64) {
        let was = self.applied();
        self.fit = self.solve(prior_ut);
        self.active = match (self.fit, self.noise_ut(), self.sphere_rms_ut()) {
            (Some(_), Some(noise), Some(rms)) if self.sums.w_s >= MIN_LEARNED_S => {
                let ratio = rms / noise.max(1e-6);
                ratio
                    < if self.active {
                        FIT_NOISE_RATIO_OFF
                    } else {
                        FIT_NOISE_RATIO_ON
                    }
            }
            _ => false,
        };
        self.moved_ut += self.applied() - was;
    }

    /// The MAP fit over the sums, centred: y − ȳ = 2 (m − m̄)·b, so b = S_mm⁻¹ S_my / 2 from
    /// the samples' covariances. Both are first freed of what the noise (σ² per axis) puts
    /// into them — σ² I into S_mm and 2σ² m̄ into S_my — or a direction along which only the
    /// noise varies would put b at the origin's distance (y moves by 2 m·n with the noise n:
    /// errors in the variables); then the prior N(0, σ₀² I) holds the directions the body has
    /// not turned through at 0.
    fn solve(&self, prior_ut: f64) -> Option<OffsetFit> {
        let w = self.sums.ata[(3, 3)];
        let noise = self.noise_ut()?;
        if w < 10.0 || prior_ut <= 0.0 {
            return None;
        }
        let mean_m: Vec3 = self.sums.ata.fixed_view::<3, 1>(0, 3) / (2.0 * w);
        let mean_y = self.sums.aty[3] / w;
        let s_mm: Matrix3<f64> =
            self.sums.ata.fixed_view::<3, 3>(0, 0) / (4.0 * w) - mean_m * mean_m.transpose();
        let s_my: Vec3 = self.sums.aty.fixed_rows::<3>(0) / (2.0 * w) - mean_m * mean_y;
        let var_n = noise * noise;
        // In the directions of S_mm's eigenvectors: the scatter beyond the noise, where it is
        // `MIN_SCATTER_NOISE` times the noise at least (below, the noise's own estimate is too
        // rough to tell a scatter from it: the direction counts as not turned through).
        let eig = s_mm.symmetric_eigen();
        let s_my_c = s_my - mean_m * (2.0 * var_n);
        // y moves by 2 r δ for a norm error δ; one sample's information on b is 4 S_mm / var_y.
        let var_y = 4.0 * mean_y * var_n;
        let ridge = var_y / (4.0 * w * prior_ut * prior_ut);
        let mut b = Vec3::zeros();
        let mut inv_diag = Vec3::zeros();
        for i in 0..3 {
            let lambda = eig.eigenvalues[i];
            let v = eig.eigenvectors.column(i);
            let scatter = if lambda >= MIN_SCATTER_NOISE * var_n {
                lambda - var_n
            } else {
                0.0
            };
            inv_diag[i] = 1.0 / (scatter + ridge);
            if scatter > 0.0 {
                b += v * (0.5 * v.dot(&s_my_c) * inv_diag[i]);
            }
        }
        let c = mean_y - 2.0 * mean_m.dot(&b);
        let r = (c + b.norm_squared()).max(1e-6).sqrt();
        let cov_b_ut2 = eig.eigenvectors
            * Matrix3::from_diagonal(&inv_diag)
            * eig.eigenvectors.transpose()
            * (var_y / (4.0 * w));
        (r.is_finite() && b.iter().all(|v| v.is_finite())).then_some(OffsetFit {
            b_body_ut: b,
            cov_b_ut2,
            radius_ut: r,
        })
    }

    /// The heading σ that the uncertainty of b adds, rad (as
    /// [`super::hard_iron::HardIron::yaw_sigma_rad`]); 0 while b is not taken out.
    pub(super) fn yaw_sigma_rad(&self, q_ned_from_body: &Quat, m_ned_ut: &Vec3) -> f64 {
        let (true, Some(f)) = (self.active, self.fit) else {
            return 0.0;
        };
        let (u, h) = across_horizontal_field(q_ned_from_body, m_ned_ut);
        let sigma = u.dot(&(f.cov_b_ut2 * u)).max(0.0).sqrt() / h;
        if sigma.is_finite() { sigma } else { 0.0 }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::quat_from_rotvec;
    use nalgebra::Matrix3;

    const EARTH_NED_UT: Vec3 = Vec3::new(20.0, 1.0, 40.0);
    const DT_S: f64 = 0.01;
    const TAU_S: f64 = 300.0;
    const PRIOR_UT: f64 = 2.0;
    const NOISE_UT: f64 = 0.2;

    /// Uniform white noise of σ `NOISE_UT` per axis (xorshift: deterministic).
    struct Noise(u64);
    impl Noise {
        fn next(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            ((self.0 >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * NOISE_UT * 12f64.sqrt()
        }
        fn vec(&mut self) -> Vec3 {
            Vec3::new(self.next(), self.next(), self.next())
        }
    }

    /// What one run gives: the offset returned for the last sample.
    struct Run {
        offset: MagOffset,
        noise: Noise,
        t_s: f64,
    }

    impl Run {
        fn new() -> Self {
            Self {
                offset: MagOffset::default(),
                noise: Noise(0x9e37_79b9_7f4a_7c15),
                t_s: 0.0,
            }
        }
        /// `secs` of the field seen by a body at `attitude(t)`, through `sensor` (the
        /// magnetometer's distortion of the true body field), plus noise.
        fn feed(
            &mut self,
            secs: f64,
            attitude: impl Fn(f64) -> Vec3,
            sensor: impl Fn(Vec3) -> Vec3,
            learn: bool,
        ) -> Vec3 {
            let norm = EARTH_NED_UT.norm();
            let mut out = Vec3::zeros();
            for _ in 0..(secs / DT_S) as usize {
                self.t_s += DT_S;
                let q = quat_from_rotvec(&attitude(self.t_s));
                let m = sensor(q.inverse() * EARTH_NED_UT) + self.noise.vec();
                let stamp = (self.t_s * 1e9).round() as u64;
                out = self.offset.step(
                    &m,
                    stamp,
                    Some(norm),
                    0.1 * norm,
                    learn,
                    learn,
                    TAU_S,
                    PRIOR_UT,
                );
            }
            out
        }
    }

    /// A body tumbling about a slowly turning axis: all orientations in a minute.
    fn tumbling(t: f64) -> Vec3 {
        Vec3::new(0.9 * t, 0.5 * (0.3 * t).sin() * t, 0.4 * t)
    }

    const B_UT: Vec3 = Vec3::new(0.8, -0.5, 0.6);

    #[test]
    fn an_offset_is_learned_and_taken_out() {
        let mut run = Run::new();
        let early = run.feed(5.0, tumbling, |m| m + B_UT, true);
        assert_eq!(early, Vec3::zeros(), "not before {MIN_LEARNED_S} s");
        let out = run.feed(55.0, tumbling, |m| m + B_UT, true);
        assert!(run.offset.active);
        assert!((out - B_UT).norm() < 0.05, "offset {out:?} µT");
        assert!(run.offset.active_s > 40.0, "{} s", run.offset.active_s);
        // It moved from nothing to b: the filter is told so.
        assert!((run.offset.moved_ut - out).norm() < 1e-12);
    }

    /// A soft iron of 3 % (an ellipsoid no sphere fits to within the noise): nothing is taken
    /// out once the body has turned through enough of it to show (a cap of it is fitted by
    /// some sphere: a few seconds are, after the first ten).
    #[test]
    fn a_field_no_sphere_explains_is_left_as_it_is() {
        let soft = Matrix3::new(1.0, 0.03, 0.0, 0.03, 1.0, 0.02, 0.0, 0.02, 0.97);
        let mut run = Run::new();
        run.feed(20.0, tumbling, |m| soft * m + B_UT, true);
        let active_s = run.offset.active_s;
        assert!(active_s < 6.0, "taken out for {active_s} s");
        for _ in 0..40 {
            assert_eq!(
                run.feed(1.0, tumbling, |m| soft * m + B_UT, true),
                Vec3::zeros()
            );
        }
        assert_eq!(run.offset.active_s, active_s);
        let rms = run.offset.sphere_rms_ut().expect("a fit");
        assert!(rms > FIT_NOISE_RATIO_OFF * NOISE_UT, "rms {rms} µT");
    }

    /// Turning about the body z axis only, the z component and the radius trade off: the
    /// prior keeps it at 0 while the two the body turned through are learned.
    #[test]
    fn a_direction_the_body_has_not_turned_through_stays_at_zero() {
        let mut run = Run::new();
        let out = run.feed(60.0, |t| Vec3::new(0.0, 0.0, 0.8 * t), |m| m + B_UT, true);
        assert!(run.offset.active);
        assert!((out.xy() - B_UT.xy()).norm() < 0.05, "offset {out:?} µT");
        assert!(out.z.abs() < 0.1, "offset {out:?} µT");
    }

    /// A magnet near the sensor for 20 s (the norm off by far more than half the threshold)
    /// is not learned as the offset.
    #[test]
    fn a_disturbed_field_is_not_learned_from() {
        let mut run = Run::new();
        run.feed(30.0, tumbling, |m| m + B_UT, true);
        let before = run.offset.fit.expect("a fit").b_body_ut;
        let magnet = Vec3::new(15.0, -10.0, 5.0);
        run.feed(20.0, tumbling, |m| m + B_UT + magnet, true);
        let after = run.offset.fit.expect("a fit").b_body_ut;
        assert!((after - before).norm() < 0.02, "{before:?} → {after:?}");
        let out = run.feed(10.0, tumbling, |m| m + B_UT, true);
        assert!((out - B_UT).norm() < 0.05, "offset {out:?} µT");
    }

    /// A field without noise (a replayed synthetic one): learned exactly, its σ finite.
    #[test]
    fn a_noiseless_field_is_learned_with_a_finite_sigma() {
        let mut off = MagOffset::default();
        let norm = EARTH_NED_UT.norm();
        let mut out = Vec3::zeros();
        for k in 0..6000u64 {
            let t = k as f64 * DT_S;
            let q = quat_from_rotvec(&tumbling(t));
            let m = q.inverse() * EARTH_NED_UT + B_UT;
            out = off.step(
                &m,
                k * 10_000_000,
                Some(norm),
                0.1 * norm,
                true,
                true,
                TAU_S,
                PRIOR_UT,
            );
        }
        assert!((out - B_UT).norm() < 1e-3, "offset {out:?} µT");
        let s = off.yaw_sigma_rad(&Quat::identity(), &EARTH_NED_UT);
        assert!(s.is_finite() && s < 1e-3, "σ {s}");
    }

    /// While a magnet is taken out (apply = false) nothing is returned; off is off.
    #[test]
    fn off_is_off_and_a_magnet_taken_out_suspends_it() {
        let mut run = Run::new();
        run.feed(30.0, tumbling, |m| m + B_UT, true);
        assert!(run.offset.active);
        let active_s = run.offset.active_s;
        assert_eq!(run.feed(5.0, tumbling, |m| m + B_UT, false), Vec3::zeros());
        assert_eq!(run.offset.active_s, active_s);
        let mut off = MagOffset::default();
        let m = Vec3::new(20.0, 1.0, 40.0);
        for k in 0..3000u64 {
            assert_eq!(
                off.step(
                    &m,
                    k * 10_000_000,
                    Some(44.7),
                    4.5,
                    true,
                    true,
                    0.0,
                    PRIOR_UT
                ),
                Vec3::zeros()
            );
        }
        assert!(off.fit.is_none());
    }
}
