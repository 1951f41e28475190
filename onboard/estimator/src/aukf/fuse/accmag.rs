//! (23), the accelerometer part: roll and pitch from the specific force (5), low-passed in the
//! gyro's frame or averaged over a window.

use super::{Measurement, roll_pitch, tilt_of, wrapped};
use crate::aukf::gate::Slot;
use crate::aukf::params::LowDynamicConfig;
use crate::aukf::{AttState, deg};
use crate::estimator::MeasurementKind;
use crate::math::Vec3;
use nalgebra::Vector2;

/// The σ of the tilt of a smoothed specific force `f_body_m_s2`: the calibration residual, the
/// motion within the window (`motion_m_s2`, the spread of the specific force: what is left of
/// a linear acceleration after smoothing is a share `per_motion` of it), and |‖f‖ − g|.
pub(in crate::aukf) fn tilt_sigma(
    f_body_m_s2: &Vec3,
    motion_m_s2: f64,
    per_motion: f64,
    lc: &LowDynamicConfig,
    gravity_m_s2: f64,
) -> f64 {
    let g = gravity_m_s2;
    deg(lc.tilt_sigma_deg)
        .hypot(per_motion * motion_m_s2 / g)
        .hypot(deg(lc.tilt_sigma_per_accel_deg) * (f_body_m_s2.norm() - g).abs())
}

/// Roll and pitch of the smoothed specific force `f_body_m_s2` with σ `sigma_rad`.
pub(in crate::aukf) fn tilt(
    f_body_m_s2: &Vec3,
    sigma_rad: f64,
) -> Measurement<2, fn(&AttState) -> Vector2<f64>> {
    let (z, r) = tilt_of(f_body_m_s2, sigma_rad);
    Measurement {
        slot: Slot::Low,
        kind: MeasurementKind::Tilt,
        z,
        r,
        shared: 1.0,
        h: roll_pitch,
        residual: wrapped,
        mask: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Known answers: at rest and level the σ is the calibration residual; the motion adds
    /// its share over g in quadrature, and a norm off g its own term.
    #[test]
    fn tilt_sigma_adds_motion_and_norm_in_quadrature() {
        let g = 9.81;
        let lc = LowDynamicConfig::default();
        let level = Vec3::new(0.0, 0.0, -g);
        let base = deg(lc.tilt_sigma_deg);
        assert!((tilt_sigma(&level, 0.0, 0.05, &lc, g) - base).abs() < 1e-15);
        let moving = tilt_sigma(&level, 2.0, 0.05, &lc, g);
        assert!((moving - base.hypot(0.05 * 2.0 / g)).abs() < 1e-15);
        let heavy = Vec3::new(0.0, 0.0, -g - 0.5);
        let off = tilt_sigma(&heavy, 0.0, 0.05, &lc, g);
        assert!((off - base.hypot(deg(lc.tilt_sigma_per_accel_deg) * 0.5)).abs() < 1e-12);
    }

    /// A specific force 1° rolled (about x) and level in pitch gives roll 1°, pitch 0.
    #[test]
    fn tilt_is_the_roll_and_pitch_of_the_force() {
        let g = 9.81;
        let roll = 1f64.to_radians();
        let f = Vec3::new(0.0, -g * roll.sin(), -g * roll.cos());
        let m = tilt(&f, 0.01);
        assert!((m.z[0] - roll).abs() < 1e-12);
        assert!(m.z[1].abs() < 1e-12);
        assert!((m.r[(1, 1)] - 1e-4).abs() < 1e-15);
    }
}
