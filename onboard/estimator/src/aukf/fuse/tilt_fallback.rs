//! `aukf-fallback` during a GPS outage: accelerometer tilt with inflated noise, bias frozen.

use super::{Measurement, roll_pitch, wrapped};
use crate::accmag::tilt_from_accel;
use crate::aukf::gate::Slot;
use crate::aukf::{AttState, Tangent};
use crate::estimator::MeasurementKind;
use crate::math::Vec3;
use nalgebra::{Matrix2, Vector2};

/// Roll and pitch of the mean specific force `f_body_m_s2` with σ `sigma_rad`; the gain
/// touches the attitude only.
pub(in crate::aukf) fn tilt_fallback(
    f_body_m_s2: &Vec3,
    sigma_rad: f64,
) -> Measurement<2, fn(&AttState) -> Vector2<f64>> {
    let (roll_m, pitch_m) = tilt_from_accel(f_body_m_s2);
    let cos_p = pitch_m.cos().abs().max(0.1);
    Measurement {
        slot: Slot::Fallback,
        kind: MeasurementKind::TiltFallback,
        z: Vector2::new(roll_m, pitch_m),
        r: Matrix2::from_diagonal(&Vector2::new(
            (sigma_rad / cos_p).powi(2),
            sigma_rad * sigma_rad,
        )),
        nis_r_scale: 1.0,
        h: roll_pitch,
        residual: wrapped,
        mask: Some(Tangent::from_column_slice(&[
            1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0,
        ])),
    }
}
