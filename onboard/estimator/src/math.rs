//! Rotations, Euler angles and angle wrapping.
//!
//! Quaternions are Hamilton, scalar first, and named `q_a_from_b`: `v_a = q_a_from_b * v_b`.

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};
use std::f64::consts::PI;

pub type Vec3 = Vector3<f64>;
pub type Quat = UnitQuaternion<f64>;

/// Wraps an angle to (−π, π].
pub fn wrap_pi(angle_rad: f64) -> f64 {
    let wrapped = (angle_rad + PI).rem_euclid(2.0 * PI) - PI;
    if wrapped <= -PI {
        wrapped + 2.0 * PI
    } else {
        wrapped
    }
}

/// ZYX Euler angles `[roll, pitch, yaw]` (rad) of `q_nav_from_body`, as in (23):
/// roll = atan2(2q2q3 + 2q0q1, 2q0² + 2q3² − 1), pitch = −asin(2q1q3 − 2q0q2),
/// yaw = atan2(2q1q2 + 2q0q3, 2q0² + 2q1² − 1).
pub fn euler_zyx(q_nav_from_body: &Quat) -> Vec3 {
    let q = q_nav_from_body.quaternion();
    let (q0, q1, q2, q3) = (q.w, q.i, q.j, q.k);
    let roll = (2.0 * q2 * q3 + 2.0 * q0 * q1).atan2(2.0 * q0 * q0 + 2.0 * q3 * q3 - 1.0);
    let pitch = -(2.0 * q1 * q3 - 2.0 * q0 * q2).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * q1 * q2 + 2.0 * q0 * q3).atan2(2.0 * q0 * q0 + 2.0 * q1 * q1 - 1.0);
    Vec3::new(roll, pitch, yaw)
}

/// `q_nav_from_body` from ZYX Euler angles (rad): C_b^n = Rz(yaw)·Ry(pitch)·Rx(roll), as in (11).
pub fn quat_from_euler_zyx(roll_rad: f64, pitch_rad: f64, yaw_rad: f64) -> Quat {
    UnitQuaternion::from_euler_angles(roll_rad, pitch_rad, yaw_rad)
}

/// The quaternion of a rotation vector (15): r = cos(|Φ|/2) + Φ/|Φ|·sin(|Φ|/2).
pub fn quat_from_rotvec(phi_rad: &Vec3) -> Quat {
    UnitQuaternion::from_scaled_axis(*phi_rad)
}

/// The rotation vector of `q` (the shortest one, |Φ| ≤ π).
pub fn rotvec_from_quat(q: &Quat) -> Vec3 {
    q.scaled_axis()
}

/// The rotation vector that takes `from` to `to` in `from`'s own (body) axes: `to = from ⊗ exp(Φ)`.
pub fn rotvec_between(from: &Quat, to: &Quat) -> Vec3 {
    (from.inverse() * to).scaled_axis()
}

/// `q_ned_from_enu`: x_ned = y_enu, y_ned = x_enu, z_ned = −z_enu.
pub fn q_ned_from_enu() -> Quat {
    let s = std::f64::consts::FRAC_1_SQRT_2;
    UnitQuaternion::new_unchecked(Quaternion::new(0.0, s, s, 0.0))
}

/// Skew-symmetric cross-product matrix: `skew(a) * b == a × b`.
pub fn skew(a: &Vec3) -> Matrix3<f64> {
    Matrix3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0)
}

/// True when every component is finite: 0 x is ±0 for a finite x and NaN otherwise, summed
/// in four lanes (a loop that stops early, or one chain of sums, does not vectorise; the
/// covariance's check per step is a quarter of its time update otherwise).
pub fn all_finite(values: &[f64]) -> bool {
    let mut lanes = [0.0f64; 4];
    let mut chunks = values.chunks_exact(4);
    for chunk in &mut chunks {
        for (lane, v) in lanes.iter_mut().zip(chunk) {
            *lane += v * 0.0;
        }
    }
    for v in chunks.remainder() {
        lanes[0] += v * 0.0;
    }
    lanes.iter().sum::<f64>() == 0.0
}

/// A deterministic standard normal generator for tests (Box–Muller over a 64-bit LCG): no
/// dependency, the same draws on every machine.
#[cfg(test)]
pub(crate) fn lcg_normal(seed: u64) -> impl FnMut() -> f64 {
    let mut rng = seed;
    move || {
        let mut u = || {
            rng = rng
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((rng >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        let (a, b) = (u(), u());
        (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Known answers on both the four-lane part and the remainder, for each kind of
    /// non-finite value; an empty slice is all finite.
    #[test]
    fn all_finite_finds_any_non_finite_value() {
        assert!(all_finite(&[]));
        assert!(all_finite(&[1.0, -0.0, 1e300, -1e-300, 5.0, 6.0, 7.0]));
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            for at in 0..7 {
                let mut v = [1.0, -2.0, 3.0, 1e300, 5.0, 6.0, 7.0];
                v[at] = bad;
                assert!(!all_finite(&v), "{bad} at {at}");
            }
        }
    }

    #[test]
    fn wrap_pi_maps_into_half_open_interval() {
        assert!((wrap_pi(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_pi(-PI) - PI).abs() < 1e-12);
        assert!((wrap_pi(0.5) - 0.5).abs() < 1e-15);
        assert!((wrap_pi(-0.5 - 4.0 * PI) + 0.5).abs() < 1e-12);
    }

    #[test]
    fn euler_round_trip_matches_nalgebra() {
        for &(r, p, y) in &[(0.1, -0.2, 0.3), (-2.5, 1.2, -3.0), (3.0, -0.01, 1.5)] {
            let q = quat_from_euler_zyx(r, p, y);
            let e = euler_zyx(&q);
            let (r2, p2, y2) = q.euler_angles();
            assert!((e.x - r).abs() < 1e-12 && (e.y - p).abs() < 1e-12 && (e.z - y).abs() < 1e-12);
            assert!(
                (e.x - r2).abs() < 1e-12 && (e.y - p2).abs() < 1e-12 && (e.z - y2).abs() < 1e-12
            );
        }
    }

    #[test]
    fn pitch_up_is_positive_and_yaw_east_is_positive() {
        // Nose (body x) up: body x points to −z_ned.
        let q = quat_from_euler_zyx(0.0, 0.3, 0.0);
        assert!((q * Vec3::x()).z < 0.0);
        // Yaw +90°: body x points east.
        let q = quat_from_euler_zyx(0.0, 0.0, PI / 2.0);
        assert!(((q * Vec3::x()) - Vec3::y()).norm() < 1e-12);
    }

    #[test]
    fn ned_from_enu_maps_axes() {
        let q = q_ned_from_enu();
        assert!(((q * Vec3::new(1.0, 0.0, 0.0)) - Vec3::new(0.0, 1.0, 0.0)).norm() < 1e-12);
        assert!(((q * Vec3::new(0.0, 0.0, 1.0)) - Vec3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
    }
}
