//! (8)–(9): heading from the magnetometer, tilt-compensated with the filter's own attitude.

use super::{Measurement, wrapped};
use crate::accmag::{mag_level_projection, yaw_from_mag};
use crate::aukf::field::about_vertical;
use crate::aukf::gate::Slot;
use crate::aukf::{AttState, TangentCov};
use crate::estimator::MeasurementKind;
use crate::math::{Vec3, euler_zyx};
use nalgebra::{SMatrix, SVector};

/// Yaw of the field `m_body_ut` (a window's mean) levelled with the estimate's roll and pitch
/// (the accelerometer's are corrupted by vehicle acceleration when GPS is aiding).
/// `shared`: how many updates share its error.
///
/// The heading so measured depends on the tilt it was levelled with: a tilt error δ about the
/// horizontal field's direction moves the level field across by δ·B_z, the heading by
/// tan(dip)·δ. The model says so: h(χ) is the yaw of the field a body at χ would sense,
/// levelled with the estimate's roll and pitch, so that P_zz carries the tilt's share and the
/// cross-covariance the link (later tilt updates then correct the heading they moved). The
/// correction is kept about the vertical (the heading and the gyro bias about it): the
/// accelerometer owns the tilt, and a field the model does not know (soft iron, a nearby
/// magnet not yet detected) must not tip it.
///
/// R is the field's own `sigma_mag_rad`²; the gain counts the tilt's share, tan²(dip) times
/// the tilt variance `p` gives, again beside P_zz (`deweight`), so that the field weighs no
/// more than it did before the link was modelled: the link holds only while the field is the
/// one modelled, and a heading off by an iron error the model does not know would otherwise
/// carry a later correction of it into the tilt (the uncalibrated sensor, seed 15: roll 0.72
/// → 1.20° with the share counted once, 0.78° counted twice). The NIS and the gate count it
/// once, in P_zz: the second count is a margin of the gain's, not an error the innovation has.
pub(in crate::aukf) fn mag_yaw(
    m_body_ut: &Vec3,
    x: &AttState,
    p: &TangentCov,
    sigma_mag_rad: f64,
    declination_rad: f64,
    shared: f64,
) -> Measurement<1, impl FnMut(&AttState) -> SVector<f64, 1> + use<>> {
    let m = *m_body_ut;
    let e = euler_zyx(&x.q_ned_from_body);
    let (roll, pitch) = (e.x, e.y);
    let yaw_m = yaw_from_mag(&m, roll, pitch, declination_rad);
    // The field in NED: its level and vertical parts as measured, toward magnetic north.
    let level = mag_level_projection(&m, roll, pitch);
    let h_ut = level.x.hypot(level.y);
    let m_ned = Vec3::new(
        h_ut * declination_rad.cos(),
        h_ut * declination_rad.sin(),
        level.z,
    );
    let h = move |s: &AttState| {
        let sensed = s.q_ned_from_body.inverse() * m_ned;
        SVector::<f64, 1>::new(yaw_from_mag(&sensed, roll, pitch, declination_rad))
    };
    let about_vertical = about_vertical(&x.q_ned_from_body);
    let mut mask = TangentCov::identity();
    mask.fixed_view_mut::<3, 3>(0, 0).copy_from(&about_vertical);
    mask.fixed_view_mut::<3, 3>(3, 3).copy_from(&about_vertical);
    // Nor may it move the accelerometer's bias.
    for i in 7..10 {
        mask[(i, i)] = 0.0;
    }
    let c = x.q_ned_from_body.to_rotation_matrix().into_inner();
    let p_nav = c * p.fixed_view::<3, 3>(0, 0) * c.transpose();
    let tilt_var = 0.5 * (p_nav[(0, 0)] + p_nav[(1, 1)]);
    let tan_dip = (level.z / h_ut.max(1e-9)).abs().min(3.0);
    let field_var = (sigma_mag_rad * sigma_mag_rad).max(1e-12);
    let tilt_share = tan_dip * tan_dip * tilt_var;
    let cos_p = pitch.cos().abs().max(0.1);
    Measurement {
        slot: Slot::Mag,
        kind: MeasurementKind::MagYaw,
        z: SVector::<f64, 1>::new(yaw_m),
        r: SMatrix::<f64, 1, 1>::new(field_var / (cos_p * cos_p)),
        shared,
        deweight: (field_var + tilt_share) / field_var,
        absorbed: 0.0,
        h,
        residual: wrapped,
        mask: Some(mask),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::aukf::Tangent;
    use crate::math::{Quat, quat_from_rotvec};

    fn level(q: Quat) -> AttState {
        AttState {
            q_ned_from_body: q,
            gyro_bias_rad_s: Vec3::zeros(),
            spin_scale: 0.0,
            acc_bias_body_m_s2: Vec3::zeros(),
        }
    }

    /// Level, no tilt uncertainty to speak of: the heading of the field, R = σ², and h at the
    /// estimate is the estimate's yaw.
    #[test]
    fn a_level_field_gives_its_heading_with_the_fields_own_sigma() {
        let x = level(Quat::identity());
        let p = TangentCov::identity() * 1e-12;
        let mut m = mag_yaw(&Vec3::new(20.0, 5.0, 45.0), &x, &p, 0.01, 0.0, 4.0);
        assert!((m.r[(0, 0)] / 1e-4 - 1.0).abs() < 1e-6);
        assert!((m.deweight - 1.0).abs() < 1e-6);
        assert_eq!(m.shared, 4.0);
        // A field 5 µT east of north in body axes: the body's x axis points west of north.
        assert!((m.z[0] + 5.0f64.atan2(20.0)).abs() < 1e-9);
        assert!((m.h)(&x)[0].abs() < 1e-12);
        let turned = level(quat_from_rotvec(&Vec3::new(0.0, 0.0, 0.3)));
        assert!(((m.h)(&turned)[0] - 0.3).abs() < 1e-12);
    }

    /// Known answer for the coupling: a body rolled by δ about north (field along north, dip
    /// 60°), levelled as if it were level, senses the vertical field across and reads the
    /// heading −tan(60°)·δ; turned by ψ about the vertical it reads ψ. The correction's
    /// projection keeps the turn and removes the roll.
    #[test]
    fn the_heading_model_carries_the_tilt_it_was_levelled_with() {
        let dip = 60f64.to_radians();
        let field = Vec3::new(dip.cos(), 0.0, dip.sin()) * 50.0;
        let x = level(Quat::identity());
        // A tilt σ of 1° adds tan(60°) · 1° to the field's 0.5° in the gain's R, not in R.
        let p = TangentCov::identity() * 1f64.to_radians().powi(2);
        let mut m = mag_yaw(&field, &x, &p, 0.5f64.to_radians(), 0.0, 1.0);
        let field_r = 0.5f64.to_radians().powi(2);
        let gain_r = field_r + 3.0 * 1f64.to_radians().powi(2);
        assert!((m.r[(0, 0)] / field_r - 1.0).abs() < 1e-9);
        assert!((m.r[(0, 0)] * m.deweight / gain_r - 1.0).abs() < 1e-9);
        let delta = 0.2f64.to_radians();
        let rolled = level(quat_from_rotvec(&Vec3::new(delta, 0.0, 0.0)));
        let read = (m.h)(&rolled)[0];
        assert!((read + dip.tan() * delta).abs() < 1e-3 * delta, "{read}");
        let psi = 3f64.to_radians();
        let turned = level(quat_from_rotvec(&Vec3::new(0.0, 0.0, psi)));
        assert!(((m.h)(&turned)[0] - psi).abs() < 1e-9);
        let mask = m.mask.expect("projected");
        let roll_and_turn =
            Tangent::from_column_slice(&[delta, 0.0, psi, 0.1, 0.0, 0.2, 0.3, 0.01, 0.02, 0.03]);
        let kept = mask * roll_and_turn;
        let want = Tangent::from_column_slice(&[0.0, 0.0, psi, 0.0, 0.0, 0.2, 0.3, 0.0, 0.0, 0.0]);
        assert!((kept - want).abs().max() < 1e-12, "{kept}");
    }
}
