//! The filter's state X = [q, b_g] (10) plus the spin-axis scale, on its manifold.

use crate::filter_core::EkfCore;
use crate::math::{Quat, Vec3, quat_from_rotvec};
use crate::ukf::{Manifold, UkfCore};
use nalgebra::{SMatrix, SVector};

/// X = [q, b_g] (10), plus the scale-factor error of the spin-axis gyro.
///
/// A spin-axis gyro whose scale is off by s reads (1 + s) ω: at 1080 °/s a residual of 3·10⁻⁴
/// (a calibrated MEMS gyro) is 0.32 °/s of apparent bias that changes with every change of the
/// spin rate — a bias state cannot follow it without a random walk so loose that it absorbs
/// every accelerometer disturbance. Estimated as a state it is observable whenever the body
/// spins with aiding, and costs 4 more sigma points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttState {
    pub q_ned_from_body: Quat,
    pub gyro_bias_rad_s: Vec3,
    /// s: the spin-axis gyro reads (1 + s) times the true rate.
    pub spin_scale: f64,
}

impl Manifold<7> for AttState {
    fn boxplus(&self, d: &SVector<f64, 7>) -> Self {
        Self {
            q_ned_from_body: self.q_ned_from_body * quat_from_rotvec(&Vec3::new(d[0], d[1], d[2])),
            gyro_bias_rad_s: self.gyro_bias_rad_s + Vec3::new(d[3], d[4], d[5]),
            spin_scale: self.spin_scale + d[6],
        }
    }
    fn boxminus(&self, origin: &Self) -> SVector<f64, 7> {
        let dq = (origin.q_ned_from_body.inverse() * self.q_ned_from_body).scaled_axis();
        let db = self.gyro_bias_rad_s - origin.gyro_bias_rad_s;
        SVector::<f64, 7>::from_column_slice(&[
            dq.x,
            dq.y,
            dq.z,
            db.x,
            db.y,
            db.z,
            self.spin_scale - origin.spin_scale,
        ])
    }
}

/// 7 tangent states, 7 process noises (gyro white noise, bias driving noise, scale random
/// walk), 14 augmented, 29 sigma points.
pub type AttitudeUkf = UkfCore<AttState, 7, 7, 14, 29>;
/// The same models linearised: the `ekf` baseline.
pub type AttitudeEkf = EkfCore<AttState, 7, 7>;
pub(crate) type Tangent = SVector<f64, 7>;
pub(crate) type TangentCov = SMatrix<f64, 7, 7>;
