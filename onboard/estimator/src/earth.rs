//! WGS-84 Earth model: radii, normal gravity, Earth rate and transport rate in NED (14), (26).

use crate::math::Vec3;

/// WGS-84 semi-major axis, m.
pub const WGS84_A_M: f64 = 6_378_137.0;
/// WGS-84 first eccentricity squared.
pub const WGS84_E2: f64 = 6.694_379_990_14e-3;
/// Earth rotation rate, rad/s.
pub const EARTH_RATE_RAD_S: f64 = 7.292_115e-5;
/// Standard gravity, m/s², used when no position is known.
pub const STANDARD_GRAVITY_M_S2: f64 = 9.806_65;

/// Meridian and prime-vertical radii of curvature (R_M, R_N), m.
pub fn radii_m(lat_rad: f64) -> (f64, f64) {
    let s2 = lat_rad.sin().powi(2);
    let w = (1.0 - WGS84_E2 * s2).sqrt();
    let r_n = WGS84_A_M / w;
    let r_m = WGS84_A_M * (1.0 - WGS84_E2) / (w * w * w);
    (r_m, r_n)
}

/// Normal gravity magnitude (Somigliana with a free-air height term), m/s².
pub fn gravity_m_s2(lat_rad: f64, alt_m: f64) -> f64 {
    let s2 = lat_rad.sin().powi(2);
    let g0 = 9.780_325_335_9 * (1.0 + 0.001_931_852_652_41 * s2) / (1.0 - WGS84_E2 * s2).sqrt();
    g0 - 3.086e-6 * alt_m
}

/// Earth rate in NED, ω_ie^n, rad/s.
pub fn earth_rate_ned(lat_rad: f64) -> Vec3 {
    Vec3::new(
        EARTH_RATE_RAD_S * lat_rad.cos(),
        0.0,
        -EARTH_RATE_RAD_S * lat_rad.sin(),
    )
}

/// Transport rate in NED, ω_en^n, rad/s, from the NED velocity.
pub fn transport_rate_ned(lat_rad: f64, alt_m: f64, vel_ned_m_s: &Vec3) -> Vec3 {
    let (r_m, r_n) = radii_m(lat_rad);
    Vec3::new(
        vel_ned_m_s.y / (r_n + alt_m),
        -vel_ned_m_s.x / (r_m + alt_m),
        -vel_ned_m_s.y * lat_rad.tan() / (r_n + alt_m),
    )
}

/// Rates of change of latitude and longitude (rad/s) from the NED velocity.
pub fn lat_lon_rates(lat_rad: f64, alt_m: f64, vel_ned_m_s: &Vec3) -> (f64, f64) {
    let (r_m, r_n) = radii_m(lat_rad);
    (
        vel_ned_m_s.x / (r_m + alt_m),
        vel_ned_m_s.y / ((r_n + alt_m) * lat_rad.cos()),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gravity_known_values() {
        assert!((gravity_m_s2(0.0, 0.0) - 9.7803).abs() < 1e-3);
        assert!((gravity_m_s2(std::f64::consts::FRAC_PI_2, 0.0) - 9.8322).abs() < 1e-3);
    }

    #[test]
    fn earth_rate_points_north_and_up_in_northern_hemisphere() {
        let w = earth_rate_ned(45f64.to_radians());
        assert!(w.x > 0.0 && w.z < 0.0 && (w.norm() - EARTH_RATE_RAD_S).abs() < 1e-12);
    }
}
