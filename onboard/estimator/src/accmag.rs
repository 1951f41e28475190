//! Attitude from the accelerometer and magnetometer: (5), (8), (9).
//!
//! Sign convention: the accelerometer measures specific force, so at rest
//! f^b = −g·(third row of C_b^n)ᵀ = g·[sin θ, −sin φ cos θ, −cos φ cos θ] (NED, z down).
//! (5) is written there for small angles with `arctan`; here it is the same relation solved over
//! the full circle with `atan2`.

use crate::math::{Vec3, wrap_pi};

/// Roll and pitch (rad) from a specific-force sample, (5).
pub fn tilt_from_accel(f_body_m_s2: &Vec3) -> (f64, f64) {
    let (fx, fy, fz) = (f_body_m_s2.x, f_body_m_s2.y, f_body_m_s2.z);
    let pitch = fx.atan2((fy * fy + fz * fz).sqrt());
    let roll = (-fy).atan2(-fz);
    (roll, pitch)
}

/// Horizontal projection of the body magnetic field, (8): rotates m^b by roll and pitch back to
/// the level frame. Returns `[m_x^p, m_y^p, m_z^p]`.
pub fn mag_level_projection(m_body_ut: &Vec3, roll_rad: f64, pitch_rad: f64) -> Vec3 {
    let (sp, cp) = roll_rad.sin_cos();
    let (st, ct) = pitch_rad.sin_cos();
    Vec3::new(
        ct * m_body_ut.x + sp * st * m_body_ut.y + cp * st * m_body_ut.z,
        cp * m_body_ut.y - sp * m_body_ut.z,
        -st * m_body_ut.x + sp * ct * m_body_ut.y + cp * ct * m_body_ut.z,
    )
}

/// Yaw (rad, from true north when `declination_rad` is the local declination), (9).
/// In NED the level-frame field of a body at heading ψ is B_h·[cos ψ, −sin ψ], hence the sign.
pub fn yaw_from_mag(m_body_ut: &Vec3, roll_rad: f64, pitch_rad: f64, declination_rad: f64) -> f64 {
    let m_p = mag_level_projection(m_body_ut, roll_rad, pitch_rad);
    wrap_pi((-m_p.y).atan2(m_p.x) + declination_rad)
}

/// Roll, pitch and (when a magnetometer sample is given) yaw, rad.
pub fn attitude_from_acc_mag(
    f_body_m_s2: &Vec3,
    m_body_ut: Option<&Vec3>,
    declination_rad: f64,
) -> (f64, f64, Option<f64>) {
    let (roll, pitch) = tilt_from_accel(f_body_m_s2);
    let yaw = m_body_ut.map(|m| yaw_from_mag(m, roll, pitch, declination_rad));
    (roll, pitch, yaw)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::{euler_zyx, quat_from_euler_zyx};

    #[test]
    fn recovers_attitude_from_ideal_vectors() {
        let g_ned = Vec3::new(0.0, 0.0, 9.81);
        // A field with 60° dip pointing north (magnetic north = true north here).
        let m_ned = Vec3::new(25.0, 0.0, 43.3);
        for &(r, p, y) in &[
            (0.2, -0.3, 1.0),
            (-2.8, 0.7, -2.0),
            (1.5, 1.2, 3.0),
            (0.0, 0.0, -0.5),
        ] {
            let q = quat_from_euler_zyx(r, p, y);
            let f_body = q.inverse() * (-g_ned);
            let m_body = q.inverse() * m_ned;
            let (roll, pitch, yaw) = attitude_from_acc_mag(&f_body, Some(&m_body), 0.0);
            let e = euler_zyx(&q);
            assert!((roll - e.x).abs() < 1e-9, "roll {roll} vs {}", e.x);
            assert!((pitch - e.y).abs() < 1e-9);
            assert!((wrap_pi(yaw.expect("mag") - e.z)).abs() < 1e-9);
        }
    }

    #[test]
    fn declination_is_added_to_magnetic_heading() {
        let decl = -9f64.to_radians();
        // Body pointing to magnetic north: the field is along body x (plus dip).
        let m_body = Vec3::new(25.0, 0.0, 43.3);
        let f_body = Vec3::new(0.0, 0.0, -9.81);
        let (_, _, yaw) = attitude_from_acc_mag(&f_body, Some(&m_body), decl);
        assert!((yaw.expect("mag") - decl).abs() < 1e-12);
    }
}
