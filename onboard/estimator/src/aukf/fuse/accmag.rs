//! (23), the accelerometer part: roll and pitch from a window's mean specific force (5).

use super::{Measurement, roll_pitch, tilt_of, wrapped};
use crate::aukf::gate::Slot;
use crate::aukf::params::LowDynamicConfig;
use crate::aukf::window::WindowMeans;
use crate::aukf::{AttState, deg};
use crate::estimator::MeasurementKind;
use nalgebra::Vector2;

/// Tilt from a window's mean specific force and its σ: the calibration residual, the motion
/// within the window (the mean of a linear acceleration that varies within the window is what
/// is left of it), and |‖f̄‖ − g|.
pub(in crate::aukf) fn tilt(
    w: &WindowMeans,
    lc: &LowDynamicConfig,
    gravity_m_s2: f64,
) -> Measurement<2, fn(&AttState) -> Vector2<f64>> {
    let g = gravity_m_s2;
    let sigma_tilt = deg(lc.tilt_sigma_deg)
        .hypot(lc.tilt_sigma_per_motion * w.motion_m_s2 / g)
        .hypot(deg(lc.tilt_sigma_per_accel_deg) * (w.f_body_m_s2.norm() - g).abs());
    let (z, r) = tilt_of(&w.f_body_m_s2, sigma_tilt);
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
