//! (23), the accelerometer part: roll and pitch from the specific force (5), low-passed in the
//! gyro's frame or averaged over a window.

use super::{Measurement, tilt_of, wrapped};
use crate::accmag::tilt_from_accel;
use crate::aukf::gate::Slot;
use crate::aukf::params::LowDynamicConfig;
use crate::aukf::tilt_lowpass::LowpassOutput;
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
) -> Measurement<2, impl FnMut(&AttState) -> Vector2<f64> + use<>> {
    let f_ned = Vec3::new(0.0, 0.0, -f_body_m_s2.norm());
    tilt_measured_by(f_body_m_s2, sigma_rad, move |x: &AttState| {
        roll_pitch_of(&(x.q_ned_from_body.inverse() * f_ned + x.acc_bias_body_m_s2))
    })
}

/// Roll and pitch of the low-passed specific force `lp`, whose value depends on the gyro bias
/// it was carried with (see `tilt_lowpass`): h(χ) is the tilt of the specific force a body at
/// χ would give, C(q_χ)ᵀ f^n, less what the low-pass makes of the bias difference
/// b_χ − b̂ (`bias_rad_s` the estimate b̂ it is referred to). A tilt innovation that the
/// low-pass's lag behind a bias error explains then goes to the bias, not to the tilt.
pub(in crate::aukf) fn tilt_lowpassed(
    lp: &LowpassOutput,
    bias_rad_s: &Vec3,
    sigma_rad: f64,
) -> Measurement<2, impl FnMut(&AttState) -> Vector2<f64> + use<>> {
    let f_ned = Vec3::new(0.0, 0.0, -lp.f_body_m_s2.norm());
    let (s, b0) = (lp.sensitivity, *bias_rad_s);
    tilt_measured_by(&lp.f_body_m_s2, sigma_rad, move |x: &AttState| {
        roll_pitch_of(
            &(x.q_ned_from_body.inverse() * f_ned - s * (x.gyro_bias_rad_s - b0)
                + x.acc_bias_body_m_s2),
        )
    })
}

/// Roll and pitch of a body-frame specific force.
fn roll_pitch_of(f_body_m_s2: &Vec3) -> Vector2<f64> {
    let (roll, pitch) = tilt_from_accel(f_body_m_s2);
    Vector2::new(roll, pitch)
}

/// The tilt update of the force `f_body_m_s2` with σ `sigma_rad` and the model `h`.
fn tilt_measured_by<H: FnMut(&AttState) -> Vector2<f64>>(
    f_body_m_s2: &Vec3,
    sigma_rad: f64,
    h: H,
) -> Measurement<2, H> {
    let (z, r) = tilt_of(f_body_m_s2, sigma_rad);
    Measurement {
        slot: Slot::Low,
        kind: MeasurementKind::Tilt,
        z,
        r,
        shared: 1.0,
        deweight: 1.0,
        absorbed: 0.0,
        h,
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

    /// The low-passed tilt's model: at the estimate it is the estimate's roll and pitch; a
    /// sigma point whose bias differs by δ reads the tilt of C(q)ᵀ f^n less S δ, the low-pass
    /// it would have seen (S of a force held 2 s behind: δ = 0.5 °/s about y tips a level
    /// body's by about 1° in pitch).
    #[test]
    fn the_lowpassed_tilt_sees_a_bias_difference_through_the_lowpass() {
        use crate::math::{quat_from_euler_zyx, skew};
        let g = 9.81;
        let x = AttState {
            q_ned_from_body: quat_from_euler_zyx(0.02, -0.03, 1.0),
            gyro_bias_rad_s: Vec3::new(0.001, 0.002, -0.001),
            spin_scale: 0.0,
            acc_bias_body_m_s2: Vec3::zeros(),
        };
        let f = x.q_ned_from_body.inverse() * Vec3::new(0.0, 0.0, -g);
        // ∂f/∂b of a force held 2 s behind a bias error: −[f]× · 2 s.
        let lp = LowpassOutput {
            f_body_m_s2: f,
            sensitivity: -skew(&f) * 2.0,
        };
        let mut m = tilt_lowpassed(&lp, &x.gyro_bias_rad_s, 0.01);
        let at_mean = (m.h)(&x);
        assert!((at_mean - m.z).norm() < 1e-12, "{at_mean} vs {}", m.z);
        let level = AttState {
            q_ned_from_body: quat_from_euler_zyx(0.0, 0.0, 0.3),
            ..x
        };
        let d = 0.5f64.to_radians();
        let shifted = AttState {
            gyro_bias_rad_s: level.gyro_bias_rad_s + Vec3::new(0.0, d, 0.0),
            ..level
        };
        let lp_level = LowpassOutput {
            f_body_m_s2: Vec3::new(0.0, 0.0, -g),
            sensitivity: -skew(&Vec3::new(0.0, 0.0, -g)) * 2.0,
        };
        let mut m = tilt_lowpassed(&lp_level, &level.gyro_bias_rad_s, 0.01);
        let rp = (m.h)(&shifted);
        // f − S δ = f + 2 (f × δ) = (0, 0, −g) + 2 (g d, 0, 0) → pitch atan(2d).
        assert!(rp[0].abs() < 1e-12, "{rp}");
        assert!((rp[1] - (2.0 * d).atan()).abs() < 1e-12, "{rp}");
    }
}
