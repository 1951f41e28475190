//! (24)–(26): the specific force in NED from the GPS velocity, against the IMU's over the same
//! window.

use super::{Measurement, plain};
use crate::aukf::AttState;
use crate::aukf::gate::Slot;
use crate::aukf::params::HighDynamicConfig;
use crate::earth::{earth_rate_ned, transport_rate_ned};
use crate::estimator::MeasurementKind;
use crate::math::Vec3;
use nalgebra::{Matrix3, Vector3};

/// Z = F^n = V̇^n + (2ω_ie + ω_en) × V^n − g^n from two GPS velocities `t_s` apart.
pub(in crate::aukf) fn gps_specific_force_ned(
    v_end_ned_m_s: &Vec3,
    v_start_ned_m_s: &Vec3,
    t_s: f64,
    lat_rad: f64,
    alt_m: f64,
    gravity_m_s2: f64,
) -> Vec3 {
    let v_mid = (v_end_ned_m_s + v_start_ned_m_s) * 0.5;
    let w_ie = earth_rate_ned(lat_rad);
    let w_en = transport_rate_ned(lat_rad, alt_m, &v_mid);
    let g_ned = Vec3::new(0.0, 0.0, gravity_m_s2);
    (v_end_ned_m_s - v_start_ned_m_s) / t_s + (2.0 * w_ie + w_en).cross(&v_mid) - g_ned
}

/// What the window of one specific-force update holds.
pub(in crate::aukf) struct ForceWindow {
    /// The GPS side, Z (NED), m/s².
    pub z_ned_m_s2: Vec3,
    /// The IMU side's error that the latency's σ stands for (NED), m/s².
    pub latency_ned_m_s2: Vec3,
    /// The IMU's mean specific force over the window, in the current body axes, m/s².
    pub f_body_mean_m_s2: Vec3,
    /// The IMU's own white noise within the window (per axis), m/s².
    pub imu_noise_m_s2: f64,
    pub t_s: f64,
    /// IMU samples in the window.
    pub samples: f64,
    /// Epochs in the window (one update per epoch: consecutive windows overlap by all but one).
    pub epochs: usize,
}

/// h(X) = C_b^n f^b. R of one window: the GPS velocity noise of its two ends, the rest of the
/// specific force's error, the IMU's own white noise (vibration) over √samples and, along its
/// direction, what the latency's uncertainty moves the IMU's window mean by. One update
/// per epoch over the last `epochs` epochs, each counted 1/`epochs` of one (R × epochs in the
/// gain); the NIS uses R itself, the innovation's real predicted covariance.
///
/// What the windows share: the IMU side, all but one epoch of its samples, and with it what
/// `specific_force_sigma_m_s2` stands for (vibration, lever arm, timing). The GPS side is the
/// difference of the window's two end velocities, and consecutive windows have no end in
/// common: white velocity noise makes their GPS errors independent. Counting the GPS part
/// once and only the rest `epochs` times was measured (seeds 1–5, every `compare` scenario)
/// and not kept: on `high-dynamic` (seed 2) the roll σ falls by 9–19 % but stays 3–8 × the
/// roll error (counting every window whole, a probe, takes σ from 5.7 to 3.3 × the error: the
/// IMU side's weighting is part of that excess, right where the IMU's errors are shared, as a
/// real IMU's are and the simulator's are not; README, honest uncertainty); the medians move
/// both ways (bias-ramp roll 0.274 → 0.240°, uncalibrated pitch 0.84 → 0.77° but its yaw
/// 3.24 → 3.49°, fast translation's outage yaw 0.551 → 0.577°, high-dynamic roll 0.116 →
/// 0.122°). A real receiver's velocity errors are correlated over its own filter's time, too.
pub(in crate::aukf) fn specific_force(
    w: &ForceWindow,
    hc: &HighDynamicConfig,
) -> Measurement<3, impl FnMut(&AttState) -> Vector3<f64>> {
    let var = 2.0 * hc.gps_velocity_sigma_m_s.powi(2) / (w.t_s * w.t_s)
        + hc.specific_force_sigma_m_s2.powi(2)
        + w.imu_noise_m_s2.powi(2) / w.samples.max(1.0);
    let f_body = w.f_body_mean_m_s2;
    Measurement {
        slot: Slot::High,
        kind: MeasurementKind::SpecificForce,
        z: w.z_ned_m_s2,
        r: Matrix3::from_diagonal(&Vector3::new(var, var, var))
            + w.latency_ned_m_s2 * w.latency_ned_m_s2.transpose(),
        shared: w.epochs as f64,
        deweight: 1.0,
        absorbed: 0.0,
        h: move |x: &AttState| x.q_ned_from_body * (f_body - x.acc_bias_body_m_s2),
        residual: plain,
        mask: None,
    }
}
