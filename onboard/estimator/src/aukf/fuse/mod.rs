//! How each measurement is fused: every `fuse/*` file builds its [`Measurement`] (z, R, h,
//! kind) from what the control gives it; [`AttitudeFilter::fuse`] puts it through the core with
//! its slot's gate and adaptation and records the innovation.

mod accmag;
mod course;
mod mag_yaw;
mod rbf;
mod specific_force;
mod tilt_fallback;

pub(super) use accmag::{tilt, tilt_lowpassed, tilt_sigma};
pub(super) use course::{CourseInput, course, heading_defined};
pub(super) use mag_yaw::mag_yaw;
pub(super) use specific_force::{ForceWindow, gps_specific_force_ned, specific_force};
pub(super) use tilt_fallback::tilt_fallback;

use super::gate::Slot;
use super::{AttState, AttitudeFilter, NX, Tangent, TangentCov, deg};
use crate::accmag::tilt_from_accel;
use crate::estimator::{MeasurementKind, UpdateStat};
use crate::filter_core::FilterCore;
use crate::math::Vec3;
use crate::math::{euler_zyx, wrap_pi};
use crate::ukf::{Innovation, UkfError, nis_of};
use nalgebra::{Matrix2, SMatrix, SVector, Vector2};

/// What became of a measurement.
pub(super) enum Fused {
    /// Made; the correction it applied.
    Applied(Tangent),
    /// Beyond the gate of a slot that drops outliers (`Slot::drops_outliers`).
    Dropped,
    /// The core could not make it (numerically).
    Failed,
}

impl Fused {
    pub(super) fn correction(self) -> Option<Tangent> {
        match self {
            Self::Applied(dx) => Some(dx),
            Self::Dropped | Self::Failed => None,
        }
    }
}

/// One measurement: z with its R and model h, and how the filter treats it.
pub(super) struct Measurement<const M: usize, H: FnMut(&AttState) -> SVector<f64, M>> {
    pub slot: Slot,
    pub kind: MeasurementKind,
    pub z: SVector<f64, M>,
    /// The error covariance of this one measurement (μ and the gate use it, the NIS it less
    /// `absorbed`).
    pub r: SMatrix<f64, M, M>,
    /// How many consecutive updates share its error (≥ 1): the gain counts each as that
    /// fraction of one independent measurement (R × this in the gain).
    pub shared: f64,
    /// R × this in the gain beyond `shared` (≥ 1): a margin the model's innovation covariance
    /// does not have (the NIS, the gate and μ leave it out).
    pub deweight: f64,
    /// Variance per component of R that the state takes on (≥ 0, ≤ R's least diagonal): a
    /// constant error of a reference the filter has no other of — a mounting, a calibration
    /// residual — moves the estimate with it, so the innovation does not show it. The gain,
    /// the gate and μ count it (R), the reported NIS does not (R less this).
    pub absorbed: f64,
    pub h: H,
    /// a − b in measurement space (wraps angles).
    pub residual: fn(&SVector<f64, M>, &SVector<f64, M>) -> SVector<f64, M>,
    /// K becomes this times K: a diagonal of 1 and 0 freezes states, a projection keeps the
    /// correction in a subspace.
    pub mask: Option<TangentCov>,
}

impl<const M: usize, H: FnMut(&AttState) -> SVector<f64, M>> Measurement<M, H> {
    /// The same measurement with `var` of its R taken on by the state (`absorbed`).
    pub fn absorbing(self, var: f64) -> Self {
        Self {
            absorbed: var,
            ..self
        }
    }
}

pub(super) fn wrapped<const M: usize>(a: &SVector<f64, M>, b: &SVector<f64, M>) -> SVector<f64, M> {
    (a - b).map(wrap_pi)
}

pub(super) fn plain<const M: usize>(a: &SVector<f64, M>, b: &SVector<f64, M>) -> SVector<f64, M> {
    a - b
}

/// Roll and pitch of the specific force `f_body_m_s2` with σ `sigma_rad` (roll's grows as
/// 1/cos(pitch): the roll of a near-vertical body is ill defined).
pub(super) fn tilt_of(f_body_m_s2: &Vec3, sigma_rad: f64) -> (Vector2<f64>, Matrix2<f64>) {
    let (roll_m, pitch_m) = tilt_from_accel(f_body_m_s2);
    let cos_p = pitch_m.cos().abs().max(0.1);
    (
        Vector2::new(roll_m, pitch_m),
        Matrix2::from_diagonal(&Vector2::new(
            (sigma_rad / cos_p).powi(2),
            sigma_rad * sigma_rad,
        )),
    )
}

pub(super) fn roll_pitch(x: &AttState) -> Vector2<f64> {
    let e = euler_zyx(&x.q_ned_from_body);
    Vector2::new(e.x, e.y)
}

impl<C: FilterCore<AttState, NX, NX>> AttitudeFilter<C> {
    /// `r_trace`: the trace of the measurement's own R (not scaled by `shared`, `deweight`
    /// or μ).
    fn record_innovation<const M: usize>(
        &mut self,
        kind: MeasurementKind,
        inn: &Innovation<M, NX>,
        r_trace: f64,
    ) {
        // Another update in this step: the one before is kept among the earlier ones (the
        // oldest goes if there were more than three).
        if self.estimate.measurement != MeasurementKind::None && self.estimate.dof > 0 {
            let e = &mut self.estimate.earlier;
            let before = crate::estimator::UpdateNis {
                kind: self.estimate.measurement,
                dof: self.estimate.dof,
                nis_dof: self.estimate.nis_dof,
            };
            match e.iter().position(|u| u.kind == MeasurementKind::None) {
                Some(i) => e[i] = before,
                None => {
                    e.rotate_left(1);
                    e[e.len() - 1] = before;
                }
            }
        }
        self.estimate.measurement = kind;
        self.estimate.mu = inn.mu;
        self.estimate.nis = inn.nis;
        self.nis_tally.add(
            kind,
            &UpdateStat {
                nis: inn.nis,
                dof: M as u8,
                innovation_sq: inn.residual.norm_squared(),
                r_trace,
                predicted_trace: inn.predicted.trace(),
            },
        );
        self.estimate.dof = M as u8;
        self.estimate.nis_dof = inn.nis / M as f64;
        self.estimate.residual = [0.0; 3];
        self.estimate.residual_var = [0.0; 3];
        for i in 0..M.min(3) {
            self.estimate.residual[i] = inn.residual[i];
            self.estimate.residual_var[i] = inn.covariance[(i, i)];
        }
    }

    /// One measurement update through the core, with the slot's adaptive scale factor;
    /// records the innovation.
    ///
    /// Outliers are down-weighted, not dropped (but in a slot that drops them, where an
    /// outlier is a measurement that does not apply): an update whose NIS exceeds the slot's gate is
    /// made again with R scaled by NIS / gate (so that it would sit on the gate) and no
    /// adaptation — a Huber-like bound on what one measurement can do, which neither lets a
    /// wrong measurement through whole nor ignores a real change for ever. The NIS reported is
    /// the first one's, with R less what the state takes on of it (`absorbed`: the
    /// consistency statistic).
    pub(super) fn fuse<const M: usize, H: FnMut(&AttState) -> SVector<f64, M>>(
        &mut self,
        m: Measurement<M, H>,
    ) -> Fused {
        let Measurement {
            slot,
            kind,
            z,
            r,
            shared,
            deweight,
            absorbed,
            mut h,
            residual,
            mask,
        } = m;
        // Not `clamp`: it panics on a NaN bound, and a non-finite R is for the core to refuse.
        let absorbed = absorbed.min(r.diagonal().min()).max(0.0);
        let r_seen = r - SMatrix::<f64, M, M>::identity() * absorbed;
        let gate = slot.nis_gate(&self.cfg);
        // "Model disturbance usually exists in the first stage of AUKF … μ_k is approximately
        // set to 1" (Section 3.2): no adaptation while the filter converges from its start.
        let adaptive = self.variant.adaptive() && !self.converging() && slot.adapts();
        // Bounded: 1/μ never inflates the attitude σ beyond `max_attitude_sigma_deg` (an
        // inflation compounds over updates; past a few degrees the sigma points leave the
        // region where the models are near linear and the filter diverges).
        let p = self.core.covariance();
        let att_var_max = p[(0, 0)].max(p[(1, 1)]).max(p[(2, 2)]);
        let shared = shared.max(1.0);
        let gain_r_scale = shared * deweight.max(1.0);
        let (r, nis_r_scale) = (r * gain_r_scale, 1.0 / gain_r_scale);
        // Residuals of updates that share no error.
        let lag = shared.round() as usize;
        let mu_floor =
            (att_var_max / deg(self.cfg.adaptive.max_attitude_sigma_deg).powi(2)).clamp(0.0, 1.0);
        let scale = match slot {
            Slot::Course { .. } => &mut self.adaptive_course,
            _ => &mut self.adaptive_high,
        };
        let result = self.core.update(
            &z,
            &r,
            nis_r_scale,
            gate,
            &mut h,
            residual,
            |nis, pzz, r, e| {
                if adaptive {
                    scale.mu(lag, nis, pzz, r, e).max(mu_floor)
                } else {
                    1.0
                }
            },
            mask.as_ref(),
        );
        let result = match result {
            Err(UkfError::Outlier(_)) if slot.drops_outliers() => return Fused::Dropped,
            Err(UkfError::Outlier(nis)) => {
                self.stats.outliers_rejected += 1;
                let r_scaled = r * (nis / gate);
                self.core
                    .update(
                        &z,
                        &r_scaled,
                        nis_r_scale,
                        f64::INFINITY,
                        &mut h,
                        residual,
                        |_, _, _, _| 1.0,
                        mask.as_ref(),
                    )
                    .map(|inn| Innovation { nis, ..inn })
            }
            other => other,
        };
        match result {
            Ok(inn) => {
                let nis = if absorbed > 0.0 {
                    nis_of(&inn.residual, &(inn.predicted + r_seen)).unwrap_or(inn.nis)
                } else {
                    inn.nis
                };
                self.record_innovation(kind, &Innovation { nis, ..inn }, r_seen.trace());
                Fused::Applied(inn.correction)
            }
            Err(_) => Fused::Failed,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::aukf::Variant;
    use crate::calibration::Calibrator;
    use crate::config::EstimatorConfig;

    /// A measurement whose R is not finite (here a NaN σ, with part of R taken on by the
    /// state) is refused by the core as a failed update: no panic bounding `absorbed`, and the
    /// state stays as it was.
    #[test]
    fn a_non_finite_r_fails_the_update_and_leaves_the_state() {
        let cfg = EstimatorConfig::default();
        let mut filter =
            AttitudeFilter::new(Variant::Ukf, &cfg, Calibrator::default(), None).expect("filter");
        let before = *filter.core.state();
        let f = Vec3::new(0.0, 0.0, -9.80665);
        let residual = cfg.low_dynamic.tilt_residual_var_rad2();
        let fused = filter.fuse(tilt(&f, f64::NAN).absorbing(residual));
        assert!(matches!(fused, Fused::Failed));
        assert_eq!(filter.core.state().q_ned_from_body, before.q_ned_from_body);
        assert!(crate::math::all_finite(filter.core.covariance().as_slice()));
    }
}
