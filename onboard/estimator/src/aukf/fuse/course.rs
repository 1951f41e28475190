//! The spin axis' heading from the GPS course over ground (a vehicle that travels along its
//! spin axis: a projectile, a table spinning about a car's forward axis).

use super::{Measurement, wrapped};
use crate::aukf::gate::Slot;
use crate::aukf::params::CourseConfig;
use crate::aukf::{AttState, deg};
use crate::estimator::MeasurementKind;
use crate::math::Vec3;
use nalgebra::{SMatrix, SVector};

/// Above this lateral acceleration the course does not adapt μ, m/s² (a sideslip of a few
/// tenths of a degree at most).
const ADAPT_MAX_LATERAL_M_S2: f64 = 0.5;

/// Above this averaged NIS/dof of the specific force (the upper end of the band an honest
/// filter's lies in) the course does not adapt μ: in a burst of GPS velocity noise its
/// disagreement is the GPS's, not the prediction's.
const ADAPT_MAX_GPS_NIS_DOF: f64 = 2.0;

/// What the control gives a course update: the newest GPS velocity and the one a while
/// before it (the turn between them is the lateral acceleration), and how late the fix is.
#[derive(Debug, Clone, Copy)]
pub(in crate::aukf) struct CourseInput {
    pub vel_ned_m_s: Vec3,
    pub prev_vel_ned_m_s: Vec3,
    /// Time between the two velocities, s.
    pub dt_s: f64,
    /// The fix describes this long ago, s.
    pub latency_s: f64,
    pub gps_velocity_sigma_m_s: f64,
}

/// The spin axis must be within this angle of the horizontal for its heading to be the
/// course's (a steeply climbing projectile, a table spinning about the vertical: its heading
/// is ill defined), °.
const MAX_AXIS_ELEVATION_DEG: f64 = 60.0;

/// Whether body axis `axis` is close enough to the horizontal to have a heading.
pub(in crate::aukf) fn heading_defined(x: &AttState, axis: usize) -> bool {
    let c = x.q_ned_from_body.to_rotation_matrix().into_inner();
    c[(2, axis)].abs() <= MAX_AXIS_ELEVATION_DEG.to_radians().sin()
}

/// The heading of body axis `axis` in the navigation frame.
pub(in crate::aukf) fn axis_heading(x: &AttState, axis: usize) -> f64 {
    let c = x.q_ned_from_body.to_rotation_matrix().into_inner();
    c[(1, axis)].atan2(c[(0, axis)])
}

/// The horizontal course, its rate and the speed of two GPS velocities; `None` below the
/// least speed (or for a degenerate interval).
fn course_of(c: &CourseInput, cfg: &CourseConfig) -> Option<(f64, f64, f64)> {
    let speed = c.vel_ned_m_s.x.hypot(c.vel_ned_m_s.y);
    let prev_speed = c.prev_vel_ned_m_s.x.hypot(c.prev_vel_ned_m_s.y);
    if !(speed >= cfg.min_speed_m_s && prev_speed >= cfg.min_speed_m_s && c.dt_s > 0.0) {
        return None;
    }
    let course = c.vel_ned_m_s.y.atan2(c.vel_ned_m_s.x);
    let prev = c.prev_vel_ned_m_s.y.atan2(c.prev_vel_ned_m_s.x);
    let rate = crate::math::wrap_pi(course - prev) / c.dt_s;
    Some((course, rate, speed))
}

/// The course, carried forward over the fix's latency at its own rate and turned by the
/// mounting (`mount_yaw_deg`), as the heading of the spin axis `axis`. Its σ: the mounting and crab (`sigma_deg`), the sideslip of a turn (per m/s²
/// of lateral acceleration), the GPS velocity's noise across the track (σ_v / speed) and what
/// the latency's extrapolation may miss (a tenth of the turn over it). The mounting and crab
/// are constant or slow, and while the course is the heading's reference the heading takes them
/// on: no innovation shows them, and the NIS leaves them out (`absorbed`; the gain, the gate
/// and μ count them). `None` below the least speed. μ may adapt to it while the vehicle drives straight (a turn's sideslip is a
/// persistent error of the course itself) and the specific force's averaged NIS/dof
/// `gps_nis_dof` says the GPS velocity agrees with the IMU.
pub(in crate::aukf) fn course(
    c: &CourseInput,
    cfg: &CourseConfig,
    axis: usize,
    gps_nis_dof: f64,
) -> Option<Measurement<1, impl FnMut(&AttState) -> SVector<f64, 1> + use<>>> {
    let (course, rate, speed) = course_of(c, cfg)?;
    let lateral_m_s2 = (speed * rate).abs();
    let turn_over_latency = rate * c.latency_s;
    let sigma = deg(cfg.sigma_deg)
        .hypot(deg(cfg.sigma_per_lateral_accel_deg) * lateral_m_s2)
        .hypot(c.gps_velocity_sigma_m_s / speed)
        .hypot(0.1 * turn_over_latency);
    Some(Measurement {
        slot: Slot::Course {
            adapt: lateral_m_s2 <= ADAPT_MAX_LATERAL_M_S2 && gps_nis_dof <= ADAPT_MAX_GPS_NIS_DOF,
        },
        kind: MeasurementKind::Course,
        z: SVector::<f64, 1>::new(crate::math::wrap_pi(
            course + turn_over_latency + deg(cfg.mount_yaw_deg),
        )),
        r: SMatrix::<f64, 1, 1>::new(sigma * sigma),
        shared: 1.0,
        deweight: 1.0,
        absorbed: cfg.mounting_var_rad2(),
        h: move |x: &AttState| SVector::<f64, 1>::new(axis_heading(x, axis)),
        residual: wrapped,
        mask: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::quat_from_euler_zyx;

    fn input(v: Vec3, prev: Vec3) -> CourseInput {
        CourseInput {
            vel_ned_m_s: v,
            prev_vel_ned_m_s: prev,
            dt_s: 1.0,
            latency_s: 0.0,
            gps_velocity_sigma_m_s: 0.05,
        }
    }

    /// Known answers: north-east at 10 m/s is a course of 45°; a body rolled and pitched with
    /// its x axis at yaw 45° has that heading whatever its spin angle; driving straight the σ
    /// is the mounting's and the velocity noise's.
    #[test]
    fn the_course_is_the_heading_of_the_spin_axis() {
        let cfg = CourseConfig::default();
        let v = Vec3::new(10.0, 10.0, 0.0) / 2f64.sqrt();
        let mut m = course(&input(v, v), &cfg, 0, 0.6).expect("moving");
        assert!((m.z[0] - 45f64.to_radians()).abs() < 1e-12);
        for spin in [0.0, 1.0, 2.5, -2.0] {
            let x = AttState {
                q_ned_from_body: quat_from_euler_zyx(spin, 0.2, 45f64.to_radians()),
                gyro_bias_rad_s: Vec3::zeros(),
                spin_scale: 0.0,
                acc_bias_body_m_s2: Vec3::zeros(),
            };
            assert!(
                ((m.h)(&x)[0] - 45f64.to_radians()).abs() < 1e-12,
                "spin {spin}"
            );
        }
        let straight = deg(cfg.sigma_deg).hypot(0.05 / 10.0);
        assert!((m.r[(0, 0)].sqrt() - straight).abs() < 1e-12);
        // The mounting's share is the heading's to take on: the NIS leaves it out.
        assert!((m.absorbed - deg(cfg.sigma_deg).powi(2)).abs() < 1e-18);
        // Driving straight with the GPS agreeing with the IMU, μ may adapt to it; not while
        // the GPS disagrees (a noise burst).
        assert_eq!(m.slot, Slot::Course { adapt: true });
        let burst = course(&input(v, v), &cfg, 0, 12.0).expect("moving");
        assert_eq!(burst.slot, Slot::Course { adapt: false });
    }

    /// An axis 30° above the horizontal has a heading, one 70° above or vertical has none.
    #[test]
    fn a_steep_spin_axis_has_no_heading() {
        let at = |pitch_deg: f64| AttState {
            q_ned_from_body: quat_from_euler_zyx(0.3, pitch_deg.to_radians(), 1.0),
            gyro_bias_rad_s: Vec3::zeros(),
            spin_scale: 0.0,
            acc_bias_body_m_s2: Vec3::zeros(),
        };
        assert!(heading_defined(&at(30.0), 0));
        assert!(!heading_defined(&at(70.0), 0));
        assert!(
            !heading_defined(&at(0.0), 2),
            "the body z axis of a level body is vertical"
        );
    }

    /// A turn adds its sideslip σ, is carried over the latency and does not adapt μ; too slow is
    /// no course.
    #[test]
    fn a_turn_adds_sideslip_and_a_standing_vehicle_has_no_course() {
        let cfg = CourseConfig::default();
        let prev = Vec3::new(10.0, 0.0, 0.0);
        let rate = 0.1f64; // rad/s
        let v = Vec3::new(10.0 * rate.cos(), 10.0 * rate.sin(), 0.0);
        let mut c = input(v, prev);
        c.latency_s = 0.2;
        let m = course(&c, &cfg, 0, 0.6).expect("moving");
        assert!((m.z[0] - rate * 1.2).abs() < 1e-9);
        let lateral = 10.0 * rate;
        assert!(m.r[(0, 0)].sqrt() > deg(cfg.sigma_per_lateral_accel_deg) * lateral);
        // In the turn (1 m/s² lateral) its sideslip persists: μ does not adapt to it.
        assert_eq!(m.slot, Slot::Course { adapt: false });
        let slow = input(Vec3::new(2.0, 0.0, 0.0), Vec3::new(2.0, 0.0, 0.0));
        assert!(course(&slow, &cfg, 0, 0.6).is_none());
    }
}
