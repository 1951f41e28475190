//! (8)–(9): heading from the magnetometer, tilt-compensated with the filter's own attitude.

use super::{Measurement, wrapped};
use crate::accmag::{mag_level_projection, yaw_from_mag};
use crate::aukf::gate::Slot;
use crate::aukf::{AttState, TangentCov};
use crate::estimator::MeasurementKind;
use crate::math::{Vec3, euler_zyx};
use nalgebra::{SMatrix, SVector};

fn yaw(x: &AttState) -> SVector<f64, 1> {
    SVector::<f64, 1>::new(euler_zyx(&x.q_ned_from_body).z)
}

/// Yaw of the field `m_body_ut` (a window's mean) levelled with the estimate's roll and pitch
/// (the accelerometer's are corrupted by vehicle acceleration when GPS is aiding). Its σ: the
/// field's own `sigma_mag_rad` and the filter's tilt uncertainty, which enters the heading with
/// the factor tan(dip) (a tilt error δ moves the level field by δ·B_z). `shared`: how many
/// updates share its error.
pub(in crate::aukf) fn mag_yaw(
    m_body_ut: &Vec3,
    x: &AttState,
    p: &TangentCov,
    sigma_mag_rad: f64,
    declination_rad: f64,
    shared: f64,
) -> Measurement<1, fn(&AttState) -> SVector<f64, 1>> {
    let m = *m_body_ut;
    let e = euler_zyx(&x.q_ned_from_body);
    let yaw_m = yaw_from_mag(&m, e.x, e.y, declination_rad);
    let norm = m.norm();
    let dip = (mag_level_projection(&m, e.x, e.y).z / norm.max(1e-9))
        .clamp(-1.0, 1.0)
        .asin();
    let c = x.q_ned_from_body.to_rotation_matrix().into_inner();
    let p_nav = c * p.fixed_view::<3, 3>(0, 0) * c.transpose();
    let tilt_var = 0.5 * (p_nav[(0, 0)] + p_nav[(1, 1)]);
    let k = dip.tan().abs().min(3.0);
    let sigma_yaw = (sigma_mag_rad * sigma_mag_rad + k * k * tilt_var).sqrt();
    let cos_p = e.y.cos().abs().max(0.1);
    Measurement {
        slot: Slot::Mag,
        kind: MeasurementKind::MagYaw,
        z: SVector::<f64, 1>::new(yaw_m),
        r: SMatrix::<f64, 1, 1>::new((sigma_yaw / cos_p).powi(2)),
        shared,
        h: yaw,
        residual: wrapped,
        mask: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Quat;

    /// Level, no tilt uncertainty to speak of: the heading of the field and R = σ².
    #[test]
    fn a_level_field_gives_its_heading_with_the_fields_own_sigma() {
        let x = AttState {
            q_ned_from_body: Quat::identity(),
            gyro_bias_rad_s: Vec3::zeros(),
            spin_scale: 0.0,
        };
        let p = TangentCov::identity() * 1e-12;
        let m = mag_yaw(&Vec3::new(20.0, 5.0, 45.0), &x, &p, 0.01, 0.0, 4.0);
        assert!((m.r[(0, 0)] / 1e-4 - 1.0).abs() < 1e-3);
        assert_eq!(m.shared, 4.0);
        // A field 5 µT east of north in body axes: the body's x axis points west of north.
        assert!((m.z[0] + 5.0f64.atan2(20.0)).abs() < 1e-9);
    }
}
