//! The simple baselines of the paper's Section 4.1: gyro integration, accelerometer/magnetometer
//! attitude and a complementary filter.

use crate::accmag::attitude_from_acc_mag;
use crate::calibration::Calibrator;
use crate::config::EstimatorConfig;
use crate::estimator::{
    Accepted, Declination, DeclinationModel, Estimate, Estimator, EstimatorStats, Frontend,
    MeasurementKind, RejectReason, initial_attitude, rotate_yaw,
};
use crate::math::{Quat, Vec3, quat_from_euler_zyx, quat_from_rotvec};
use crate::params::{ParamError, non_negative};
use crate::sample::{FieldHold, SensorSample};
use serde::{Deserialize, Serialize};

/// Complementary filter gains (the `cf` baseline).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ComplementaryConfig {
    /// Proportional gain on the accelerometer/magnetometer error, 1/s.
    pub kp_per_s: f64,
    /// Integral gain (gyro bias), 1/s².
    pub ki_per_s2: f64,
}

impl Default for ComplementaryConfig {
    fn default() -> Self {
        Self {
            kp_per_s: 1.0,
            ki_per_s2: 0.01,
        }
    }
}

impl ComplementaryConfig {
    pub fn validate(&self) -> Result<(), ParamError> {
        non_negative("kp_per_s", self.kp_per_s)?;
        non_negative("ki_per_s2", self.ki_per_s2)
    }
}

/// Shared plumbing of the baselines: checks, calibration, declination, initialisation.
struct Base {
    frontend: Frontend,
    declination: Declination,
    initialised: bool,
    estimate: Estimate,
}

impl Base {
    fn new(
        cfg: &EstimatorConfig,
        calibrator: Calibrator,
        declination: Option<DeclinationModel>,
    ) -> Self {
        Self {
            frontend: Frontend::new(calibrator, cfg),
            declination: Declination::new(cfg, declination),
            initialised: false,
            estimate: Estimate::default(),
        }
    }

    /// Accepts a sample; on the first one (or a declination change) returns the attitude to
    /// start from.
    fn accept(
        &mut self,
        sample: &SensorSample,
        current: &Quat,
    ) -> Result<(Accepted, Option<Quat>), RejectReason> {
        let s = self.frontend.accept(sample)?;
        let change = s.gps_fix().and_then(|f| self.declination.on_fix(f));
        if !self.initialised {
            self.initialised = true;
            return Ok((s, Some(initial_attitude(&s, self.declination.rad))));
        }
        Ok((s, change.map(|c| rotate_yaw(current, c))))
    }
}

/// `gyro`: integration only, from the initial accelerometer/magnetometer attitude.
pub struct GyroOnly {
    base: Base,
    q: Quat,
}

impl GyroOnly {
    pub fn new(
        cfg: &EstimatorConfig,
        calibrator: Calibrator,
        declination: Option<DeclinationModel>,
    ) -> Self {
        Self {
            base: Base::new(cfg, calibrator, declination),
            q: Quat::identity(),
        }
    }
}

impl Estimator for GyroOnly {
    fn name(&self) -> &'static str {
        "gyro"
    }
    fn step(&mut self, sample: &SensorSample) -> Result<&Estimate, RejectReason> {
        let (s, start) = self.base.accept(sample, &self.q)?;
        match start {
            Some(q0) => self.q = q0,
            None => self.q *= quat_from_rotvec(&(s.gyr_body_rad_s * s.dt_s)),
        }
        self.base.estimate.stamp_ns = s.stamp_ns;
        self.base.estimate.set_attitude(self.q);
        Ok(&self.base.estimate)
    }
    fn estimate(&self) -> &Estimate {
        &self.base.estimate
    }
    fn stats(&self) -> EstimatorStats {
        self.base.frontend.stats
    }
}

/// `accmag`: attitude from the accelerometer and magnetometer alone, (5), (8), (9); between
/// the samples of a magnetometer slower than the IMU the last yaw is kept.
pub struct AccMag {
    base: Base,
    q: Quat,
    yaw_rad: f64,
}

impl AccMag {
    pub fn new(
        cfg: &EstimatorConfig,
        calibrator: Calibrator,
        declination: Option<DeclinationModel>,
    ) -> Self {
        Self {
            base: Base::new(cfg, calibrator, declination),
            q: Quat::identity(),
            yaw_rad: 0.0,
        }
    }
}

impl Estimator for AccMag {
    fn name(&self) -> &'static str {
        "accmag"
    }
    fn step(&mut self, sample: &SensorSample) -> Result<&Estimate, RejectReason> {
        let (s, _) = self.base.accept(sample, &self.q)?;
        let (roll, pitch, yaw) = attitude_from_acc_mag(
            &s.acc_body_m_s2,
            s.mag_body_ut.as_ref(),
            self.base.declination.rad,
        );
        self.yaw_rad = yaw.unwrap_or(self.yaw_rad);
        self.q = quat_from_euler_zyx(roll, pitch, self.yaw_rad);
        self.base.estimate.stamp_ns = s.stamp_ns;
        self.base.estimate.measurement = MeasurementKind::AccMag;
        self.base.estimate.set_attitude(self.q);
        Ok(&self.base.estimate)
    }
    fn estimate(&self) -> &Estimate {
        &self.base.estimate
    }
    fn stats(&self) -> EstimatorStats {
        self.base.frontend.stats
    }
}

/// `cf`: a complementary filter (Mahony's explicit form): the gyro is corrected by the
/// directions of gravity and of the horizontal magnetic field, with a PI gain on the error.
pub struct Complementary {
    base: Base,
    q: Quat,
    bias_rad_s: Vec3,
    /// What each field sample stands for (a magnetometer slower than the IMU).
    mag_hold: FieldHold,
    kp: f64,
    ki: f64,
}

impl Complementary {
    pub fn new(
        cfg: &EstimatorConfig,
        calibrator: Calibrator,
        declination: Option<DeclinationModel>,
    ) -> Self {
        Self {
            base: Base::new(cfg, calibrator, declination),
            q: Quat::identity(),
            bias_rad_s: Vec3::zeros(),
            mag_hold: FieldHold::default(),
            kp: cfg.complementary.kp_per_s,
            ki: cfg.complementary.ki_per_s2,
        }
    }
}

impl Estimator for Complementary {
    fn name(&self) -> &'static str {
        "cf"
    }
    fn step(&mut self, sample: &SensorSample) -> Result<&Estimate, RejectReason> {
        let (s, start) = self.base.accept(sample, &self.q)?;
        if let Some(q0) = start {
            self.q = q0;
        } else {
            // Error between measured and predicted directions, body axes (Mahony: e = v̂ × v).
            // At rest the specific force points up: f / |f| = C_n^b·[0, 0, −1].
            let up_meas = s.acc_body_m_s2.normalize();
            let up_pred = self.q.inverse() * Vec3::new(0.0, 0.0, -1.0);
            let mut err = up_meas.cross(&up_pred);
            self.mag_hold.tick(s.dt_s);
            if let Some(m) = s.mag_body_ut {
                // A magnetometer slower than the IMU corrects as much per second.
                let weight = self.mag_hold.take() / s.dt_s.max(1e-9);
                // Reference field: the measured one levelled and turned to magnetic north.
                let m_ned = self.q * m;
                let h = m_ned.x.hypot(m_ned.y);
                let d = self.base.declination.rad;
                let b_ref = Vec3::new(h * d.cos(), h * d.sin(), m_ned.z);
                let m_pred = self.q.inverse() * b_ref;
                if m.norm() > 1e-6 && m_pred.norm() > 1e-6 {
                    err += m.normalize().cross(&m_pred.normalize()) * weight;
                }
            }
            if !err.iter().all(|v| v.is_finite()) {
                err = Vec3::zeros();
            }
            self.bias_rad_s -= err * (self.ki * s.dt_s);
            let w = s.gyr_body_rad_s - self.bias_rad_s + err * self.kp;
            self.q *= quat_from_rotvec(&(w * s.dt_s));
        }
        self.base.estimate.stamp_ns = s.stamp_ns;
        self.base.estimate.gyro_bias_rad_s = self.bias_rad_s;
        self.base.estimate.set_attitude(self.q);
        Ok(&self.base.estimate)
    }
    fn estimate(&self) -> &Estimate {
        &self.base.estimate
    }
    fn stats(&self) -> EstimatorStats {
        self.base.frontend.stats
    }
    /// The gains change between two steps (the rest of the configuration is not the
    /// complementary filter's).
    fn reconfigure(&mut self, cfg: &EstimatorConfig) -> Result<(), String> {
        self.kp = cfg.complementary.kp_per_s;
        self.ki = cfg.complementary.ki_per_s2;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use crate::build_estimator;
    use crate::calibration::Calibrator;
    use crate::config::EstimatorConfig;
    use crate::math::{Vec3, quat_from_euler_zyx};
    use crate::sample::{ImuSample, SensorSample};

    /// At rest with a yaw of 40° and the field on every 10th sample only, `accmag` keeps the
    /// field's yaw between the field's samples (it was 0 there) and `cf` holds it too.
    #[test]
    fn a_field_on_some_samples_keeps_the_yaw_between_them() {
        let q = quat_from_euler_zyx(0.0, 0.0, 40f64.to_radians());
        let f_body = q.inverse() * Vec3::new(0.0, 0.0, -9.81);
        let m_body = q.inverse() * Vec3::new(22.0, 0.0, 42.0);
        for name in ["accmag", "cf"] {
            let mut est = build_estimator(
                name,
                &EstimatorConfig::default(),
                Calibrator::default(),
                None,
            )
            .expect("build");
            for k in 0..500u64 {
                let s = SensorSample {
                    imu: ImuSample {
                        stamp_ns: k * 10_000_000,
                        gyr_body_rad_s: [0.0; 3],
                        acc_body_m_s2: f_body.into(),
                        mag_body_ut: k.is_multiple_of(10).then(|| m_body.into()),
                    },
                    gps: None,
                };
                let e = est.step(&s).expect("accepted");
                let yaw_deg = e.euler_rad.z.to_degrees();
                assert!(
                    (yaw_deg - 40.0).abs() < 0.5,
                    "{name}, sample {k}: yaw {yaw_deg:.2}°"
                );
            }
        }
    }
}
