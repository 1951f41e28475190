//! Prefix sums of the rotation-compensated specific force and field: window means in the
//! current body axes.

use super::hard_iron::HardIron;
use super::mag_delay::MagDelay;
use super::mag_offset::MagOffset;
use super::params::LowDynamicConfig;
use crate::coning::SampleKind;
use crate::math::{Quat, Vec3};
use crate::sample::FieldHold;
use nalgebra::Matrix3;

pub(super) const DV_CAPACITY: usize = 16_384;

/// Integrated specific force for the high-dynamic measurement: prefix sums
/// S(t) = Σ C(q_int,i) f_i dt in the frame of a gyro-only attitude q_int (each period the
/// trapezoid of its two samples for instantaneous ones, `accel_samples`), so that the specific
/// force over any window, in the current body axes, is C(q_int,now)ᵀ (S(t₁) − S(t₀)). The same
/// for the magnetic field (with the time it was present) and Σ ‖f‖² dt, whose window mean less
/// ‖f̄‖² is the spread of the specific force (motion) within the window.
#[derive(Debug, Clone)]
pub(super) struct DeltaVBuffer {
    pub(super) stamps_ns: Vec<u64>,
    pub(super) sums: Vec<Prefix>,
    /// The gyro's frame q_int after each sample (to carry a late field sample back).
    pub(super) q_ints: Vec<Quat>,
    pub(super) head: usize,
    pub(super) len: usize,
    pub(super) q_int: Quat,
    pub(super) sum: Prefix,
    /// What an accelerometer sample is: the specific force at its instant (the window's
    /// integral is then the trapezoid's) or the mean over its period (its own rectangle).
    samples: SampleKind,
    /// The previous sample's specific force and gyro frame (the trapezoid's other end, and
    /// what the sample-to-sample change is taken from).
    last_int: Option<(Vec3, Matrix3<f64>)>,
    /// What each field sample stands for (a magnetometer slower than the gyro).
    mag_hold: FieldHold,
    /// The magnetometer's delay behind the gyro, learned from the field in this frame.
    pub(super) mag_delay: MagDelay,
    /// A magnet on the body, learned from the raw field samples.
    pub(super) hard_iron: HardIron,
    /// The calibration's residual offset, learned from the clean raw field samples.
    pub(super) mag_offset: MagOffset,
}

/// One entry of the prefix sums.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Prefix {
    pub(super) f_dt: Vec3,
    pub(super) f2_dt: f64,
    /// Σ ‖f_k − f_{k−1}‖² dt in the gyro's frame: sample-to-sample changes, which smooth
    /// motion hardly makes and white noise (vibration) makes at twice its variance. (In body
    /// axes a spin would make them too: gravity turns by 10.8° a sample at 1080 °/s and
    /// 100 Hz, 1.8 m/s² of change that is not noise.)
    pub(super) df2_dt: f64,
    pub(super) mag_dt: Vec3,
    pub(super) mag_t: f64,
    /// Σ R(q_int) dt: what a constant body-frame vector (an accelerometer bias) adds to f_dt,
    /// per unit of that vector.
    pub(super) rot_dt: Matrix3<f64>,
}

impl Prefix {
    const ZERO: Self = Self {
        f_dt: Vec3::new(0.0, 0.0, 0.0),
        f2_dt: 0.0,
        df2_dt: 0.0,
        mag_dt: Vec3::new(0.0, 0.0, 0.0),
        mag_t: 0.0,
        rot_dt: Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    };
    pub(super) fn lerp(&self, other: &Self, a: f64) -> Self {
        Self {
            f_dt: self.f_dt + (other.f_dt - self.f_dt) * a,
            f2_dt: self.f2_dt + (other.f2_dt - self.f2_dt) * a,
            df2_dt: self.df2_dt + (other.df2_dt - self.df2_dt) * a,
            mag_dt: self.mag_dt + (other.mag_dt - self.mag_dt) * a,
            mag_t: self.mag_t + (other.mag_t - self.mag_t) * a,
            rot_dt: self.rot_dt + (other.rot_dt - self.rot_dt) * a,
        }
    }
}

/// The ring's stamps and gyro frames: where a time falls between two entries.
#[derive(Clone, Copy)]
struct Ring<'a> {
    stamps_ns: &'a [u64],
    q_ints: &'a [Quat],
    head: usize,
    len: usize,
}

impl Ring<'_> {
    /// The slot of the k-th entry, 0 the oldest.
    fn slot(&self, k: usize) -> usize {
        (self.head + DV_CAPACITY - self.len + k) % DV_CAPACITY
    }
    /// The two slots around `t_ns` and how far between them it is; `None` outside the ring
    /// (or with fewer than two entries).
    fn bracket(&self, t_ns: u64) -> Option<(usize, usize, f64)> {
        if self.len < 2 {
            return None;
        }
        let stamp = |k: usize| self.stamps_ns[self.slot(k)];
        let (first, last) = (stamp(0), stamp(self.len - 1));
        if t_ns < first || t_ns > last {
            return None;
        }
        let last_slot = self.slot(self.len - 1);
        if t_ns == last {
            return Some((last_slot, last_slot, 0.0));
        }
        let (mut lo, mut hi) = (0usize, self.len - 1);
        while hi - lo > 1 {
            let mid = (lo + hi) / 2;
            if stamp(mid) <= t_ns {
                lo = mid
            } else {
                hi = mid
            }
        }
        let (t0, t1) = (stamp(lo), stamp(hi));
        let a = (t_ns - t0) as f64 / (t1 - t0).max(1) as f64;
        Some((self.slot(lo), self.slot(hi), a))
    }
    /// The gyro's frame at `t_ns` from the ring and the sample `now` (stamp, q_int) not yet
    /// in it, interpolated; the oldest entry's when `t_ns` is older.
    fn attitude_at(&self, now: (u64, Quat), t_ns: u64) -> Quat {
        if self.len == 0 {
            return now.1;
        }
        let last = self.slot(self.len - 1);
        let (t_last, q_last) = (self.stamps_ns[last], self.q_ints[last]);
        if t_ns >= t_last {
            let span = now.0.saturating_sub(t_last).max(1) as f64;
            let a = ((t_ns - t_last) as f64 / span).min(1.0);
            return q_last.nlerp(&now.1, a);
        }
        match self.bracket(t_ns) {
            Some((lo, hi, a)) => self.q_ints[lo].nlerp(&self.q_ints[hi], a),
            None => self.q_ints[self.slot(0)],
        }
    }
}

/// Means over a window, in the current body axes.
#[derive(Debug, Clone, Copy)]
pub(super) struct WindowMeans {
    pub(super) f_body_m_s2: Vec3,
    /// √(mean ‖f‖² − ‖f̄‖²)/√3: the per-axis spread of the specific force, m/s².
    pub(super) motion_m_s2: f64,
    /// √(mean ‖Δf‖² / 6), Δf between samples in the gyro's frame (a spin makes none): the
    /// per-axis white noise of the specific force (vibration), m/s².
    pub(super) noise_m_s2: f64,
    pub(super) mag_body_ut: Option<Vec3>,
}

impl DeltaVBuffer {
    pub(super) fn new(samples: SampleKind) -> Self {
        Self {
            stamps_ns: vec![0; DV_CAPACITY],
            sums: vec![Prefix::ZERO; DV_CAPACITY],
            q_ints: vec![Quat::identity(); DV_CAPACITY],
            head: 0,
            len: 0,
            q_int: Quat::identity(),
            sum: Prefix::ZERO,
            samples,
            last_int: None,
            mag_hold: FieldHold::default(),
            mag_delay: MagDelay::default(),
            hard_iron: HardIron::default(),
            mag_offset: MagOffset::default(),
        }
    }
    pub(super) fn clear(&mut self) {
        self.len = 0;
        self.head = 0;
        self.last_int = None;
        self.mag_hold = FieldHold::default();
        self.mag_delay.restart();
    }
    // One sample's five inputs (the rotation increment `phi_rad` also as its quaternion `dq`),
    // and what the field's learning needs from the filter.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn push(
        &mut self,
        stamp_ns: u64,
        phi_rad: &Vec3,
        dq: &Quat,
        f_body_m_s2: &Vec3,
        mag_body_ut: Option<&Vec3>,
        dt_s: f64,
        cfg: &LowDynamicConfig,
        field_norm_ut: Option<f64>,
        field_disturbed: bool,
    ) {
        // The sample is the specific force at its own instant: rotate it with the attitude at
        // that instant (at 1080 °/s and 100 Hz half a period is already 5.4°).
        self.q_int *= dq;
        let f_int = self.q_int * f_body_m_s2;
        let rot = self.q_int.to_rotation_matrix().into_inner();
        // Over the period since the previous sample: the mean of its two ends for instants (a
        // sample's own value alone would stand half a period late, which a GPS velocity
        // difference over the same window does not: 0.04 m/s² of hand-held motion's jerk at
        // 100 Hz, a tenth of a degree of heading on an ideal sensor); the sample for means.
        let prev = self.last_int.replace((f_int, rot));
        if let Some((f_prev, _)) = prev {
            self.sum.df2_dt += (f_int - f_prev).norm_squared() * dt_s;
        }
        let (f_period, rot_period) = match (self.samples, prev) {
            (SampleKind::Instantaneous, Some((f_prev, rot_prev))) => {
                ((f_prev + f_int) * 0.5, (rot_prev + rot) * 0.5)
            }
            _ => (f_int, rot),
        };
        self.sum.f_dt += f_period * dt_s;
        self.sum.rot_dt += rot_period * dt_s;
        self.sum.f2_dt += f_body_m_s2.norm_squared() * dt_s;
        self.mag_hold.tick(dt_s);
        if let Some(m) = mag_body_ut {
            // Without a magnet on the body (when one is learned and the raw field is off), or
            // else without the calibration's residual offset (when a sphere explains it)…
            let threshold_ut = field_norm_ut.map_or(0.0, |n| cfg.mag_norm_threshold * n);
            let offset_ut = self.mag_offset.step(
                m,
                stamp_ns,
                field_norm_ut,
                threshold_ut,
                !field_disturbed,
                !self.hard_iron.active,
                cfg.mag_offset_tau_s,
                cfg.mag_offset_prior_ut,
            );
            let without_magnet = self.hard_iron.step(
                m,
                &self.q_int,
                stamp_ns,
                field_norm_ut,
                threshold_ut,
                cfg.mag_hard_iron_tau_s,
            );
            let m = if self.hard_iron.active {
                without_magnet
            } else {
                m - offset_ut
            };
            // …at the sample's instant: carried back over the magnetometer's learned delay, with
            // the gyro's frame of then from the ring (this sample's entry is not written yet).
            let ring = Ring {
                stamps_ns: &self.stamps_ns,
                q_ints: &self.q_ints,
                head: self.head,
                len: self.len,
            };
            let now = (stamp_ns, self.q_int);
            let attitude_at = |t_ns: u64| ring.attitude_at(now, t_ns);
            let m = self.mag_delay.step(
                stamp_ns,
                &self.q_int,
                &(phi_rad / dt_s),
                &m,
                cfg.mag_delay_max_s,
                cfg.mag_delay_tau_s,
                attitude_at,
            );
            // The sample covers the time since the previous one: at the gyro's rate that is
            // dt, at a tenth of it ten samples' time, so a window's mean field is the same.
            let covered_s = self.mag_hold.take();
            self.sum.mag_dt += self.q_int * (m * covered_s);
            self.sum.mag_t += covered_s;
        }
        self.stamps_ns[self.head] = stamp_ns;
        self.sums[self.head] = self.sum;
        self.q_ints[self.head] = self.q_int;
        self.head = (self.head + 1) % DV_CAPACITY;
        self.len = (self.len + 1).min(DV_CAPACITY);
    }
    /// The oldest entry's stamp; `None` while empty.
    pub(super) fn first_stamp_ns(&self) -> Option<u64> {
        let ring = self.ring();
        (ring.len > 0).then(|| ring.stamps_ns[ring.slot(0)])
    }
    fn ring(&self) -> Ring<'_> {
        Ring {
            stamps_ns: &self.stamps_ns,
            q_ints: &self.q_ints,
            head: self.head,
            len: self.len,
        }
    }
    /// The prefix sums at t, linearly interpolated; `None` outside the buffer.
    pub(super) fn prefix_at(&self, t_ns: u64) -> Option<Prefix> {
        let (lo, hi, a) = self.ring().bracket(t_ns)?;
        Some(self.sums[lo].lerp(&self.sums[hi], a))
    }
    /// Means over [t0, t1] in the current body axes; `None` outside the buffer.
    pub(super) fn means(&self, t0_ns: u64, t1_ns: u64) -> Option<WindowMeans> {
        if t1_ns <= t0_ns {
            return None;
        }
        let (p0, p1) = (self.prefix_at(t0_ns)?, self.prefix_at(t1_ns)?);
        let t_s = (t1_ns - t0_ns) as f64 * 1e-9;
        let to_body = self.q_int.inverse();
        let f_mean = (p1.f_dt - p0.f_dt) / t_s;
        let spread2 = ((p1.f2_dt - p0.f2_dt) / t_s - f_mean.norm_squared()).max(0.0);
        let mag_t = p1.mag_t - p0.mag_t;
        Some(WindowMeans {
            f_body_m_s2: to_body * f_mean,
            motion_m_s2: (spread2 / 3.0).sqrt(),
            noise_m_s2: ((p1.df2_dt - p0.df2_dt) / t_s / 6.0).max(0.0).sqrt(),
            mag_body_ut: (mag_t > 0.5 * t_s).then(|| to_body * ((p1.mag_dt - p0.mag_dt) / mag_t)),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::quat_from_rotvec;

    /// The window's sums alone: no offset, magnet or delay learned from the field.
    fn without_field_learning() -> LowDynamicConfig {
        LowDynamicConfig {
            mag_offset_tau_s: 0.0,
            mag_hard_iron_tau_s: 0.0,
            mag_delay_max_s: 0.0,
            ..LowDynamicConfig::default()
        }
    }

    /// A specific force that ramps at hand-held motion's jerk (8 m/s³ on x) with the body
    /// still, at 100 Hz: the window's mean is the ramp's mean over the window whether the
    /// samples are the force at their instants (integrated as trapezoids) or its means over
    /// their periods (each its own rectangle). A rectangle per instant would stand half a
    /// period late: 0.04 m/s² off here.
    #[test]
    fn a_ramp_gives_its_mean_over_the_window_for_either_kind_of_sample() {
        let cfg = without_field_learning();
        let dt_s = 0.01;
        let f_at = |t_s: f64| Vec3::new(0.2, 0.1, -9.81) + Vec3::new(8.0, -3.0, 1.0) * t_s;
        for (samples, stands_for_s) in [
            (SampleKind::Instantaneous, 0.0),
            (SampleKind::IntervalAverage, 0.5 * dt_s),
        ] {
            let mut dv = DeltaVBuffer::new(samples);
            for k in 1..=300u64 {
                let t_s = k as f64 * dt_s;
                dv.push(
                    k * 10_000_000,
                    &Vec3::zeros(),
                    &Quat::identity(),
                    &f_at(t_s - stands_for_s),
                    None,
                    dt_s,
                    &cfg,
                    None,
                    false,
                );
            }
            let means = dv
                .means(1_000_000_000, 1_100_000_000)
                .expect("in the buffer");
            let off = (means.f_body_m_s2 - f_at(1.05)).norm();
            assert!(off < 1e-9, "{samples:?}: {off:e} m/s² off the ramp's mean");
        }
    }

    /// `n` samples at 100 Hz of a body turning at `w_rad_s` from identity: (k, the turn since
    /// the sample before and its quaternion, the attitude after it).
    fn turning(w_rad_s: Vec3, n: u64) -> impl Iterator<Item = (u64, Vec3, Quat, Quat)> {
        let phi = w_rad_s * 0.01;
        let dq = quat_from_rotvec(&phi);
        (0..n).scan(Quat::identity(), move |q, k| {
            *q *= dq;
            Some((k, phi, dq, *q))
        })
    }

    /// Sample `k` at 100 Hz (stamped at its end) of a body turned by `phi_rad` (`dq`) since
    /// the one before, with its specific force and maybe a field.
    fn push_turned(
        dv: &mut DeltaVBuffer,
        k: u64,
        phi_rad: &Vec3,
        dq: &Quat,
        f_body_m_s2: &Vec3,
        mag_body_ut: Option<&Vec3>,
        cfg: &LowDynamicConfig,
    ) {
        let stamp_ns = (k + 1) * 10_000_000;
        dv.push(
            stamp_ns,
            phi_rad,
            dq,
            f_body_m_s2,
            mag_body_ut,
            0.01,
            cfg,
            None,
            false,
        );
    }

    /// A body spinning at 1080 °/s about x at 100 Hz with a still force (gravity) plus white
    /// noise of 0.1 m/s² per axis: the window's noise is the white noise's (known answer,
    /// within its sampling spread over 100 samples), not the 0.75 m/s² that the spin's turn of
    /// gravity between samples would read in body axes; without the noise it is nil.
    #[test]
    fn a_spin_is_not_read_as_vibration() {
        let cfg = without_field_learning();
        let w_rad_s = Vec3::new(1080f64.to_radians(), 0.0, 0.0);
        let g_world = Vec3::new(0.0, 0.0, -9.81);
        let mut normal = crate::math::lcg_normal(7);
        for sigma in [0.0, 0.1] {
            let mut dv = DeltaVBuffer::new(SampleKind::Instantaneous);
            for (k, phi, dq, q) in turning(w_rad_s, 300) {
                let noise = Vec3::new(normal(), normal(), normal()) * sigma;
                push_turned(
                    &mut dv,
                    k,
                    &phi,
                    &dq,
                    &(q.inverse() * g_world + noise),
                    None,
                    &cfg,
                );
            }
            let means = dv
                .means(1_000_000_000, 2_000_000_000)
                .expect("in the buffer");
            let read = means.noise_m_s2;
            if sigma == 0.0 {
                assert!(
                    read < 1e-9,
                    "a noiseless spin read {read} m/s² of vibration"
                );
            } else {
                assert!((read / sigma - 1.0).abs() < 0.2, "{read} m/s² for {sigma}");
            }
        }
    }

    /// A body turning at 30 °/s about z through a field fixed in the world, at 100 Hz: the
    /// window's mean field in the current body axes is the same whether the magnetometer
    /// gives it on every sample or on every 10th (and absent below half the window).
    #[test]
    fn a_field_on_every_tenth_sample_gives_the_windows_mean() {
        let cfg = without_field_learning();
        let w_rad_s = Vec3::new(0.0, 0.0, 30f64.to_radians());
        let m_world_ut = Vec3::new(20.0, 5.0, 40.0);
        let mean_with = |every: usize| {
            let mut dv = DeltaVBuffer::new(SampleKind::Instantaneous);
            let mut q = Quat::identity();
            for (k, phi, dq, q_k) in turning(w_rad_s, 300) {
                q = q_k;
                let m_body = q.inverse() * m_world_ut;
                let mag = (k as usize).is_multiple_of(every).then_some(m_body);
                let g_body = Vec3::new(0.0, 0.0, -9.81);
                push_turned(&mut dv, k, &phi, &dq, &g_body, mag.as_ref(), &cfg);
            }
            let means = dv
                .means(2_000_000_000, 3_000_000_000)
                .expect("in the buffer");
            (means.mag_body_ut, q.inverse() * m_world_ut)
        };
        let (every, now_body) = mean_with(1);
        let (tenth, _) = mean_with(10);
        let (every, tenth) = (every.expect("field"), tenth.expect("field at 10 Hz"));
        // The rotation-compensated mean is the field in the current axes.
        assert!(
            (every - now_body).norm() < 0.05,
            "{every:?} vs {now_body:?}"
        );
        assert!((tenth - every).norm() < 0.05, "{tenth:?} vs {every:?}");
        // One sample a second covers at most a second: a 1 s window still has it.
        let (one_hz, _) = mean_with(100);
        assert!(one_hz.is_some(), "a 1 Hz field in a 1 s window");
    }
}
