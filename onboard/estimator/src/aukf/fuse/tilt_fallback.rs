//! `aukf-fallback` during a GPS outage: accelerometer tilt with inflated noise, bias frozen.

use super::{Measurement, roll_pitch, tilt_of, wrapped};
use crate::aukf::gate::Slot;
use crate::aukf::{AttState, Tangent, TangentCov};
use crate::estimator::MeasurementKind;
use crate::math::Vec3;
use nalgebra::Vector2;

/// Roll and pitch of the mean specific force `f_body_m_s2` with σ `sigma_rad`; the gain
/// touches the attitude only.
pub(in crate::aukf) fn tilt_fallback(
    f_body_m_s2: &Vec3,
    sigma_rad: f64,
) -> Measurement<2, fn(&AttState) -> Vector2<f64>> {
    let (z, r) = tilt_of(f_body_m_s2, sigma_rad);
    Measurement {
        slot: Slot::Fallback,
        kind: MeasurementKind::TiltFallback,
        z,
        r,
        shared: 1.0,
        deweight: 1.0,
        absorbed: 0.0,
        h: roll_pitch,
        residual: wrapped,
        mask: Some(TangentCov::from_diagonal(&Tangent::from_column_slice(&[
            1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        ]))),
    }
}
