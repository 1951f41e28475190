//! (56)–(62): the RBF network learns, while GPS works, the correction each epoch's update made
//! from the mean sensor readings of that epoch, and gives it in place of K(z − ẑ) during an
//! outage (only on the outputs whose held-out error shows it predicts).

use crate::aukf::{AttState, AttitudeFilter, NX, Tangent};
use crate::estimator::{Accepted, MeasurementKind};
use crate::filter_core::FilterCore;
use crate::math::Vec3;
use crate::rbf::{RBF_IN, RBF_OUT};

impl<C: FilterCore<AttState, NX, NX>> AttitudeFilter<C> {
    pub(in crate::aukf) fn rbf_input_mean(&self) -> [f64; RBF_IN] {
        let mut x = self.rbf_input_sum;
        let n = self.rbf_input_count.max(1) as f64;
        for v in x.iter_mut() {
            *v /= n;
        }
        x
    }

    pub(in crate::aukf) fn accumulate_rbf_input(&mut self, s: &Accepted) {
        let m = s.mag_body_ut.unwrap_or_else(Vec3::zeros);
        let x = [
            s.gyr_body_rad_s.x,
            s.gyr_body_rad_s.y,
            s.gyr_body_rad_s.z,
            s.acc_body_m_s2.x,
            s.acc_body_m_s2.y,
            s.acc_body_m_s2.z,
            m.x,
            m.y,
            m.z,
        ];
        for (acc, v) in self.rbf_input_sum.iter_mut().zip(x) {
            *acc += v;
        }
        self.rbf_input_count += 1;
    }

    pub(in crate::aukf) fn train_rbf(&mut self, s: &Accepted, correction: &Tangent) {
        let input = self.rbf_input_mean();
        let mut target = [0.0; RBF_OUT];
        // Attitude and bias (the scale is not the RBF's to correct).
        target.copy_from_slice(&correction.as_slice()[..RBF_OUT]);
        self.rbf.window.push(&input, &target);
        let interval_ns = (self.cfg.rbf.train_interval_s * 1e9) as u64;
        if s.stamp_ns.saturating_sub(self.last_rbf_training_ns) >= interval_ns
            && self.rbf.window.len() >= self.cfg.rbf.min_samples
            && self.rbf.start_training(s.stamp_ns)
        {
            // Carried on bounded slices between steps (`advance_rbf_training`).
            self.last_rbf_training_ns = s.stamp_ns;
        } else {
            // (62) between trainings.
            self.rbf.online_update(&input, &target);
        }
    }

    /// This step's share of a running RBF training (a bounded slice every few steps: no step
    /// pays for a whole one).
    pub(in crate::aukf) fn advance_rbf_training(&mut self) {
        let before = self.rbf.status().trainings;
        self.rbf.advance_step();
        if self.rbf.status().trainings > before {
            self.stats.rbf_trainings += 1;
        }
    }

    /// During an outage in the high-dynamic mode, once per GPS epoch interval: (56), the
    /// network's output applied as the correction.
    pub(in crate::aukf) fn rbf_correction(&mut self, s: &Accepted) {
        if s.stamp_ns.saturating_sub(self.last_outage_aid_ns) < self.gps.interval_ns() {
            return;
        }
        let input = self.rbf_input_mean();
        let dx = self.rbf.predict(&input);
        if dx.iter().any(|v| *v != 0.0) {
            let mut d = Tangent::zeros();
            d.as_mut_slice()[..RBF_OUT].copy_from_slice(&dx);
            self.core.apply_correction(&d);
            self.stats.rbf_corrections += 1;
            self.estimate.measurement = MeasurementKind::RbfCorrection;
        }
        self.last_outage_aid_ns = s.stamp_ns;
        self.rbf_input_sum = [0.0; RBF_IN];
        self.rbf_input_count = 0;
    }
}
