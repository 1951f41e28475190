//! (23), the accelerometer part: roll and pitch from a window's mean specific force (5).

use super::{Measurement, roll_pitch, wrapped};
use crate::accmag::tilt_from_accel;
use crate::aukf::gate::Slot;
use crate::aukf::params::LowDynamicConfig;
use crate::aukf::window::WindowMeans;
use crate::aukf::{AttState, deg};
use crate::estimator::MeasurementKind;
use nalgebra::{Matrix2, Vector2};

/// Tilt from a window's mean specific force and its σ: the calibration residual, the motion
/// within the window (the mean of a linear acceleration that varies within the window is what
/// is left of it), and |‖f̄‖ − g|. Roll's σ grows as 1/cos(pitch) (the roll of a near-vertical
/// body is ill defined).
pub(in crate::aukf) fn tilt(
    w: &WindowMeans,
    lc: &LowDynamicConfig,
    gravity_m_s2: f64,
) -> Measurement<2, fn(&AttState) -> Vector2<f64>> {
    let g = gravity_m_s2;
    let (roll_m, pitch_m) = tilt_from_accel(&w.f_body_m_s2);
    let sigma_tilt = deg(lc.tilt_sigma_deg)
        .hypot(lc.tilt_sigma_per_motion * w.motion_m_s2 / g)
        .hypot(deg(lc.tilt_sigma_per_accel_deg) * (w.f_body_m_s2.norm() - g).abs());
    let cos_p = pitch_m.cos().abs().max(0.1);
    Measurement {
        slot: Slot::Low,
        kind: MeasurementKind::Tilt,
        z: Vector2::new(roll_m, pitch_m),
        r: Matrix2::from_diagonal(&Vector2::new(
            (sigma_tilt / cos_p).powi(2),
            sigma_tilt.powi(2),
        )),
        nis_r_scale: 1.0,
        h: roll_pitch,
        residual: wrapped,
        mask: None,
    }
}
