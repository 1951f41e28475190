//! Online GPS latency from the specific force: the GPS side against the IMU's shifted by each
//! candidate latency.

use super::window::DeltaVBuffer;
use crate::math::{Quat, Vec3};
use nalgebra::{Matrix3, Matrix3x6, Matrix6, Vector6};

/// The candidates' IMU sides must differ by this much for an epoch to count, m/s².
const INFORMATIVE_M_S2: f64 = 0.05;

const LATENCY_CANDIDATES: usize = 21;

/// Online GPS latency: the GPS velocity's derivative is matched against the IMU's specific
/// force over the same window shifted by each candidate delay, both in NED (the IMU's carried
/// by the filter's attitude). Each candidate's residuals, exponentially forgotten, are fitted
/// with two nuisances that do not depend on the delay, and its cost is what the fit leaves:
/// a constant NED offset (the gravity model's error, a steady tilt error) and a constant
/// accelerometer bias in the body axes (on a spinning body it turns in NED with the spin, and
/// shifting the window by a candidate turns it too: a 0.2 m/s² bias pulled the offset-only
/// fit to 0 or 200 ms for a receiver 50 ms late on the uncalibrated runs). The attitude's own
/// error is common to all candidates; what tells them apart is the acceleration's change over
/// the delay, first order in the horizontal acceleration. An earlier version matched the
/// norms only (attitude-free, but the norm is g plus second-order terms in the horizontal
/// acceleration): on the high-dynamic run it wandered between 20 and 180 ms for a receiver
/// 100 ms late, where the vector finds 100–110 ms within 10 s. The best candidate is used
/// once enough epochs with real dynamics have been seen.
#[derive(Debug, Clone, Copy)]
pub struct LatencyEstimator {
    step_ns: u64,
    /// Of each candidate's residual e = z − C f̄(t − l) (NED) against its nuisance model
    /// A x = b_ned + C R̄ b_body (R̄ the window's mean gyro frame): Σ λ AᵀA, Σ λ Aᵀe, Σ λ ‖e‖².
    normal: [Matrix6<f64>; LATENCY_CANDIDATES],
    sum_ae: [Vector6<f64>; LATENCY_CANDIDATES],
    sum_e2: [f64; LATENCY_CANDIDATES],
    informative_epochs: u32,
    /// The best candidate once learned; 0 until then.
    latency_ns: u64,
}

/// The GPS latency the updates use, and what its uncertainty does to them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct LatencyInUse {
    pub(super) latency_ns: u64,
    /// σ of the latency, ns: the IMU side's error it stands for is σ times the specific
    /// force's rate of change.
    pub(super) sigma_ns: u64,
    /// What that error counts for in R: above 1 while the latency is not learned.
    pub(super) r_scale: f64,
}

impl LatencyInUse {
    /// A configured latency: known, no σ.
    pub(super) fn given(latency_s: f64) -> Self {
        Self {
            latency_ns: (latency_s * 1e9) as u64,
            sigma_ns: 0,
            r_scale: 1.0,
        }
    }
}

/// Forgetting per informative epoch.
const LATENCY_FORGETTING: f64 = 0.98;

/// Informative epochs before the best candidate is used.
const LATENCY_MIN_EPOCHS: u32 = 20;

/// Until the latency is learned its error is the same on every update (a bias, which does not
/// average out as noise does): the IMU side's error that the range stands for is counted this
/// many times over in R, so that the updates all but ignore the direction it lies along. From
/// 1 / 3 / 10 on seeds 1–5 (receivers 0 / 100 / 200 ms late, mean pitch 0.094 / 0.107 / 0.145°
/// → 0.096 / 0.097 / 0.101° → 0.099 / 0.101 / 0.099°), the smaller change of the two alike.
const UNLEARNED_LATENCY_INFLATION: f64 = 3.0;

impl LatencyEstimator {
    pub fn new(max_latency_s: f64) -> Self {
        Self {
            step_ns: (max_latency_s.max(0.0) * 1e9 / (LATENCY_CANDIDATES - 1) as f64) as u64,
            normal: [Matrix6::zeros(); LATENCY_CANDIDATES],
            sum_ae: [Vector6::zeros(); LATENCY_CANDIDATES],
            sum_e2: [0.0; LATENCY_CANDIDATES],
            informative_epochs: 0,
            latency_ns: 0,
        }
    }

    /// The latency to use. Until it is learned, 0 with σ the whole range: the latency may be
    /// anywhere in it, and its error is the same for every update until then (it does not
    /// average out as the GPS noise does; the range's uniform spread, a third of this, let the
    /// first seconds' updates tilt the filter: seeds 1–5, a receiver 0 ms late, the latency
    /// starting at 100 ms: pitch 0.174° RMS against 0.123°, 0.088° with the latency given),
    /// counted `UNLEARNED_LATENCY_INFLATION` times in R. The best candidate after, σ half a
    /// candidate step.
    pub(super) fn in_use(&self) -> LatencyInUse {
        if self.learned() {
            LatencyInUse {
                latency_ns: self.latency_ns,
                sigma_ns: self.step_ns / 2,
                r_scale: 1.0,
            }
        } else {
            LatencyInUse {
                latency_ns: 0,
                sigma_ns: self.step_ns * (LATENCY_CANDIDATES - 1) as u64,
                r_scale: UNLEARNED_LATENCY_INFLATION,
            }
        }
    }

    /// Whether enough informative epochs have been seen for the best candidate to be used.
    pub(super) fn learned(&self) -> bool {
        self.informative_epochs >= LATENCY_MIN_EPOCHS
    }

    /// One epoch: the GPS specific force `z_ned` over [t0, t1] against the IMU's over the
    /// same window shifted by each candidate, carried to NED by `to_ned` (the filter's
    /// attitude times the gyro frame's inverse).
    pub(super) fn observe(
        &mut self,
        dv: &DeltaVBuffer,
        t1_ns: u64,
        t0_ns: u64,
        t_s: f64,
        z_ned: &Vec3,
        to_ned: &Quat,
    ) {
        let mut f = [Vec3::zeros(); LATENCY_CANDIDATES];
        let mut m = [Matrix3::zeros(); LATENCY_CANDIDATES];
        let to_ned_m = to_ned.to_rotation_matrix().into_inner();
        for (k, (fk, mk)) in f.iter_mut().zip(m.iter_mut()).enumerate() {
            let l = self.step_ns * k as u64;
            match (
                dv.prefix_at(t1_ns.saturating_sub(l)),
                dv.prefix_at(t0_ns.saturating_sub(l)),
            ) {
                (Some(p1), Some(p0)) => {
                    *fk = to_ned * ((p1.f_dt - p0.f_dt) / t_s);
                    *mk = to_ned_m * ((p1.rot_dt - p0.rot_dt) / t_s);
                }
                _ => return,
            }
        }
        // Only epochs where the candidates differ (the vehicle accelerates) carry information.
        if (f[LATENCY_CANDIDATES - 1] - f[0]).norm() < INFORMATIVE_M_S2 {
            return;
        }
        let lambda = LATENCY_FORGETTING;
        for (k, (fk, mk)) in f.iter().zip(m.iter()).enumerate() {
            let e = z_ned - fk;
            let mut a = Matrix3x6::zeros();
            a.fixed_view_mut::<3, 3>(0, 0)
                .copy_from(&Matrix3::identity());
            a.fixed_view_mut::<3, 3>(0, 3).copy_from(mk);
            self.normal[k] = self.normal[k] * lambda + a.transpose() * a;
            self.sum_ae[k] = self.sum_ae[k] * lambda + a.transpose() * e;
            self.sum_e2[k] = lambda * self.sum_e2[k] + e.norm_squared();
        }
        self.informative_epochs += 1;
        if self.learned() {
            let mut costs = [0.0; LATENCY_CANDIDATES];
            for (k, c) in costs.iter_mut().enumerate() {
                let mut h = self.normal[k];
                let ridge = 1e-9 * h.trace();
                for i in 0..6 {
                    h[(i, i)] += ridge;
                }
                *c = match h.cholesky() {
                    Some(ch) => self.sum_e2[k] - self.sum_ae[k].dot(&ch.solve(&self.sum_ae[k])),
                    None => self.sum_e2[k],
                };
            }
            let best = (0..LATENCY_CANDIDATES)
                .min_by(|&a, &b| costs[a].total_cmp(&costs[b]))
                .unwrap_or(0);
            self.latency_ns = self.step_ns * best as u64;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::aukf::params::LowDynamicConfig;
    use crate::coning::SampleKind;
    use crate::math::quat_from_rotvec;
    use std::f64::consts::TAU;

    /// The vehicle's specific force in NED at t, m/s²: swerving and braking, and gravity.
    fn f_ned_m_s2(t_s: f64) -> Vec3 {
        Vec3::new(
            2.0 * (TAU * 0.5 * t_s).sin(),
            1.5 * (TAU * 0.3 * t_s).cos(),
            -9.81,
        )
    }

    /// Its mean over [t0, t1] in closed form.
    fn mean_f_ned_m_s2(t0_s: f64, t1_s: f64) -> Vec3 {
        let (w0, w1) = (TAU * 0.5, TAU * 0.3);
        let t = t1_s - t0_s;
        Vec3::new(
            2.0 * ((w0 * t0_s).cos() - (w0 * t1_s).cos()) / (w0 * t),
            1.5 * ((w1 * t1_s).sin() - (w1 * t0_s).sin()) / (w1 * t),
            -9.81,
        )
    }

    /// A body at a fixed tilt and heading spinning about its x axis at `spin_deg_s`, IMU at
    /// 100 Hz, a fix every 100 ms whose velocity describes `latency_s` earlier, its specific
    /// force off by a constant (a gravity model's error): the latency in use after 30 s, for a
    /// 0–200 ms range (10 ms candidates), and the estimator.
    fn learn(latency_s: f64, moving: bool, spin_deg_s: f64) -> (LatencyInUse, LatencyEstimator) {
        let cfg = LowDynamicConfig::default();
        let q0 = quat_from_rotvec(&Vec3::new(0.3, -0.2, 1.1));
        let offset_m_s2 = Vec3::new(0.1, -0.05, 0.2);
        let mut dv = DeltaVBuffer::new(SampleKind::Instantaneous);
        let mut est = LatencyEstimator::new(0.2);
        let dt_s = 0.01;
        let phi_rad = Vec3::new(spin_deg_s.to_radians() * dt_s, 0.0, 0.0);
        let dq = quat_from_rotvec(&phi_rad);
        let f_at = |t_s: f64| {
            if moving {
                f_ned_m_s2(t_s)
            } else {
                Vec3::new(0.0, 0.0, -9.81)
            }
        };
        for k in 1..=3000u64 {
            let stamp_ns = k * 10_000_000;
            let t_s = stamp_ns as f64 * 1e-9;
            // The sample stands for the 10 ms before its stamp: its value at their middle, in
            // the body's axes (the gyro frame's: q_ned_from_body = q0 · q_int).
            let f_body = (q0 * dv.q_int * dq).inverse() * f_at(t_s - 0.5 * dt_s);
            dv.push(
                stamp_ns, &phi_rad, &dq, &f_body, None, dt_s, &cfg, None, false,
            );
            if k % 10 == 0 && k > 300 {
                let (t0_s, t1_s) = (t_s - 0.1 - latency_s, t_s - latency_s);
                let z = if moving {
                    mean_f_ned_m_s2(t0_s, t1_s)
                } else {
                    f_at(t1_s)
                } + offset_m_s2;
                est.observe(&dv, stamp_ns, stamp_ns - 100_000_000, 0.1, &z, &q0);
            }
        }
        (est.in_use(), est)
    }

    #[test]
    fn a_known_latency_is_found_among_the_candidates() {
        for (latency_ms, spin_deg_s) in [
            (0u64, 0.0),
            (30, 1080.0),
            (80, 0.0),
            (150, 1080.0),
            (200, 0.0),
        ] {
            let (used, _) = learn(latency_ms as f64 * 1e-3, true, spin_deg_s);
            let want = LatencyInUse {
                latency_ns: latency_ms * 1_000_000,
                sigma_ns: 5_000_000,
                r_scale: 1.0,
            };
            assert_eq!(
                used, want,
                "a receiver {latency_ms} ms late, {spin_deg_s} °/s"
            );
        }
    }

    /// Without acceleration every candidate is alike: nothing is learned, the latency's σ stays
    /// the whole range and counts three times over in R.
    #[test]
    fn a_still_vehicle_teaches_nothing() {
        let (used, est) = learn(0.1, false, 1080.0);
        assert_eq!(est.informative_epochs, 0);
        let want = LatencyInUse {
            latency_ns: 0,
            sigma_ns: 200_000_000,
            r_scale: UNLEARNED_LATENCY_INFLATION,
        };
        assert_eq!(used, want);
    }
}
