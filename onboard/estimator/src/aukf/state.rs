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
    /// The accelerometer's residual bias in body axes, m/s² (it reads f + b_a).
    pub acc_bias_body_m_s2: Vec3,
}

impl Manifold<NX> for AttState {
    fn boxplus(&self, d: &SVector<f64, NX>) -> Self {
        Self {
            q_ned_from_body: self.q_ned_from_body * quat_from_rotvec(&Vec3::new(d[0], d[1], d[2])),
            gyro_bias_rad_s: self.gyro_bias_rad_s + Vec3::new(d[3], d[4], d[5]),
            spin_scale: self.spin_scale + d[6],
            acc_bias_body_m_s2: self.acc_bias_body_m_s2 + Vec3::new(d[7], d[8], d[9]),
        }
    }
    fn boxminus(&self, origin: &Self) -> SVector<f64, NX> {
        let dq = (origin.q_ned_from_body.inverse() * self.q_ned_from_body).scaled_axis();
        let db = self.gyro_bias_rad_s - origin.gyro_bias_rad_s;
        let da = self.acc_bias_body_m_s2 - origin.acc_bias_body_m_s2;
        SVector::<f64, NX>::from_column_slice(&[
            dq.x,
            dq.y,
            dq.z,
            db.x,
            db.y,
            db.z,
            self.spin_scale - origin.spin_scale,
            da.x,
            da.y,
            da.z,
        ])
    }
}

/// 10 tangent states, 10 process noises (gyro white noise, bias driving noise, scale random
/// walk, accelerometer-bias random walk), 20 augmented, 41 sigma points.
pub type AttitudeUkf = UkfCore<AttState, NX, NX, 20, 41>;
/// Tangent dimensions: attitude 3, gyro bias 3, spin scale 1, accelerometer bias 3.
pub const NX: usize = 10;
/// The same models linearised: the `ekf` baseline.
pub type AttitudeEkf = EkfCore<AttState, NX, NX>;
pub(crate) type Tangent = SVector<f64, NX>;
pub(crate) type TangentCov = SMatrix<f64, NX, NX>;
