//! The process model of (12)–(22) for one increment, and its linearisation.
//!
//! With the paper's α = 10⁻³ the sigma points sit 10⁻³ σ from the mean, so the unscented time
//! update of the attitude is the linearised one to within rounding: over one IMU period the
//! model is a rotation by a small increment, nearly linear in the attitude error, the bias error
//! and the scale error. Propagating P with the analytic Jacobian (P ← F P Fᵀ + Q, of whose F
//! only the attitude's three rows are dense) costs about 500 multiplications instead of 41 model
//! evaluations and a Cholesky factor per sample; the unscented
//! transform keeps the measurement updates, where the models are nonlinear
//! (`process.propagation = "unscented"` restores the sigma-point time update).

use super::{AttState, Tangent, TangentCov};
use crate::math::{Quat, Vec3, quat_from_rotvec, skew};
use nalgebra::Matrix3;

/// One increment of the time update.
#[derive(Debug, Clone, Copy)]
pub(super) struct ProcessStep {
    /// Rotation increment from rates already corrected by `bias0_rad_s` and `scale0`.
    pub phi_rad: Vec3,
    pub dt_s: f64,
    pub bias0_rad_s: Vec3,
    pub scale0: f64,
    /// The body axis the vehicle spins about.
    pub spin_axis: usize,
    /// Earth rate plus transport rate, NED, rad/s.
    pub w_in_ned_rad_s: Vec3,
    /// Gauss–Markov factor of the bias over the increment, e^(−dt/τ).
    pub bias_decay: f64,
    /// σ of the process noises: gyro white noise (rad/s, per axis), bias driving noise (rad/s),
    /// scale random walk.
    pub rate_noise_rad_s: f64,
    pub bias_drive_rad_s: f64,
    pub scale_drive: f64,
    /// Accelerometer-bias random walk over the increment, m/s².
    pub acc_bias_drive_m_s2: f64,
}

impl ProcessStep {
    /// The rotation the body makes over the increment for a state (and gyro noise `n_g`).
    fn rotation(&self, x: &AttState, n_g_rad_s: &Vec3) -> Vec3 {
        // (14): ω_nb = ω_ib − b − C_n^b ω_in, the spin axis divided by (1 + s).
        let mut phi = self.phi_rad - (x.gyro_bias_rad_s - self.bias0_rad_s + n_g_rad_s) * self.dt_s;
        phi[self.spin_axis] -= (x.spin_scale - self.scale0) * self.phi_rad[self.spin_axis];
        phi - x.q_ned_from_body.inverse() * (self.w_in_ned_rad_s * self.dt_s)
    }

    /// x_{k+1} = f(x_k, w): `w` = [gyro noise (3), bias driving noise (3), scale noise].
    pub fn model(&self, x: &AttState, w: &Tangent) -> AttState {
        let phi = self.rotation(x, &Vec3::new(w[0], w[1], w[2]));
        AttState {
            q_ned_from_body: x.q_ned_from_body * quat_from_rotvec(&phi),
            gyro_bias_rad_s: x.gyro_bias_rad_s * self.bias_decay + Vec3::new(w[3], w[4], w[5]),
            spin_scale: x.spin_scale + w[6],
            acc_bias_body_m_s2: x.acc_bias_body_m_s2 + Vec3::new(w[7], w[8], w[9]),
        }
    }

    /// Square root of the process-noise covariance of `w` (diagonal).
    pub fn noise_sqrt(&self) -> TangentCov {
        TangentCov::from_diagonal(&Tangent::from_column_slice(&[
            self.rate_noise_rad_s,
            self.rate_noise_rad_s,
            self.rate_noise_rad_s,
            self.bias_drive_rad_s,
            self.bias_drive_rad_s,
            self.bias_drive_rad_s,
            self.scale_drive,
            self.acc_bias_drive_m_s2,
            self.acc_bias_drive_m_s2,
            self.acc_bias_drive_m_s2,
        ]))
    }

    /// f(x, 0), the transition matrix F = ∂(f ⊟ f(x))/∂(x ⊞ δ) and the process noise G Q Gᵀ in
    /// the tangent space of the result.
    ///
    /// With the error on the right (q = q̂ ⊗ exp δθ) and q̂' = q̂ ⊗ exp φ̂:
    /// δθ' = R(φ̂)ᵀ δθ + J_r(φ̂) δφ, δφ = −[v]× δθ − dt δb − e_spin φ_spin δs − dt n_g, where
    /// v = q̂⁻¹ ω_in dt (the navigation rate seen from a rotated body) and J_r the right Jacobian
    /// of SO(3).
    pub fn linearised(&self, x: &AttState) -> (AttState, TangentCov, TangentCov) {
        let phi = self.rotation(x, &Vec3::zeros());
        let dq: Quat = quat_from_rotvec(&phi);
        let r_t = dq.to_rotation_matrix().into_inner().transpose();
        let j_r = right_jacobian(&phi);
        let v = x.q_ned_from_body.inverse() * (self.w_in_ned_rad_s * self.dt_s);
        let mut f = TangentCov::zeros();
        f.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(r_t - j_r * skew(&v)));
        f.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(j_r * (-self.dt_s)));
        let d_scale = j_r.column(self.spin_axis) * (-self.phi_rad[self.spin_axis]);
        f.fixed_view_mut::<3, 1>(0, 6).copy_from(&d_scale);
        for i in 3..6 {
            f[(i, i)] = self.bias_decay;
        }
        for i in 6..10 {
            f[(i, i)] = 1.0;
        }
        let mut q = TangentCov::zeros();
        let angle_noise = self.rate_noise_rad_s * self.dt_s;
        q.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(j_r * j_r.transpose() * (angle_noise * angle_noise)));
        for i in 3..6 {
            q[(i, i)] = self.bias_drive_rad_s * self.bias_drive_rad_s;
        }
        q[(6, 6)] = self.scale_drive * self.scale_drive;
        for i in 7..10 {
            q[(i, i)] = self.acc_bias_drive_m_s2 * self.acc_bias_drive_m_s2;
        }
        let x_next = AttState {
            q_ned_from_body: x.q_ned_from_body * dq,
            gyro_bias_rad_s: x.gyro_bias_rad_s * self.bias_decay,
            spin_scale: x.spin_scale,
            acc_bias_body_m_s2: x.acc_bias_body_m_s2,
        };
        (x_next, f, q)
    }
}

/// The right Jacobian of SO(3): exp(φ + δ) ≈ exp(φ) exp(J_r(φ) δ).
pub(super) fn right_jacobian(phi: &Vec3) -> Matrix3<f64> {
    let theta2 = phi.norm_squared();
    let k = skew(phi);
    let (a, b) = if theta2 < 1e-8 {
        // Series to the order that matters for |φ| < 10⁻⁴.
        (0.5 - theta2 / 24.0, 1.0 / 6.0 - theta2 / 120.0)
    } else {
        let theta = theta2.sqrt();
        (
            (1.0 - theta.cos()) / theta2,
            (theta - theta.sin()) / (theta2 * theta),
        )
    };
    Matrix3::identity() - k * a + k * k * b
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ukf::{Manifold, UkfCore, UkfParams};

    fn step() -> ProcessStep {
        ProcessStep {
            // 1080 °/s about x at 1 kHz, with some cross-axis motion.
            phi_rad: Vec3::new(0.0188, 0.0011, -0.0007),
            dt_s: 1e-3,
            bias0_rad_s: Vec3::new(0.001, -0.002, 0.0005),
            scale0: 0.001,
            spin_axis: 0,
            w_in_ned_rad_s: Vec3::new(5e-5, 0.0, -5e-5),
            bias_decay: (-1e-3f64 / 300.0).exp(),
            rate_noise_rad_s: 0.02f64.to_radians() / 1e-3f64.sqrt(),
            bias_drive_rad_s: 1e-6,
            scale_drive: 1e-5 * 1e-3f64.sqrt(),
            acc_bias_drive_m_s2: 1e-4 * 1e-3f64.sqrt(),
        }
    }

    fn state_and_covariance() -> (AttState, TangentCov) {
        let x = AttState {
            q_ned_from_body: crate::math::quat_from_euler_zyx(0.4, -0.2, 1.3),
            gyro_bias_rad_s: Vec3::new(0.0015, -0.0025, 0.0008),
            spin_scale: 0.002,
            acc_bias_body_m_s2: Vec3::new(0.02, -0.01, 0.03),
        };
        // A correlated P: attitude σ ~ 1°, bias σ ~ 0.1 °/s, scale σ 3·10⁻³.
        let mut a = TangentCov::zeros();
        let s = [
            0.017, 0.015, 0.02, 1.7e-3, 1.5e-3, 1.9e-3, 3e-3, 0.05, 0.04, 0.06,
        ];
        for i in 0..10 {
            a[(i, i)] = s[i];
            for j in 0..i {
                a[(i, j)] = 0.3 * s[i] * ((i * 7 + j) as f64).sin();
            }
        }
        (x, a * a.transpose())
    }

    /// The analytic F agrees with central differences of the model on the manifold.
    #[test]
    fn transition_matrix_matches_finite_differences() {
        let st = step();
        let (x, _) = state_and_covariance();
        let (x_next, f, _) = st.linearised(&x);
        let x_model = st.model(&x, &Tangent::zeros());
        assert!(x_next.boxminus(&x_model).norm() < 1e-15);
        let eps = 1e-6;
        for j in 0..10 {
            let mut d = Tangent::zeros();
            d[j] = eps;
            let plus = st
                .model(&x.boxplus(&d), &Tangent::zeros())
                .boxminus(&x_next);
            let minus = st
                .model(&x.boxplus(&(-d)), &Tangent::zeros())
                .boxminus(&x_next);
            let col = (plus - minus) / (2.0 * eps);
            let err = (col - f.column(j)).norm();
            assert!(err < 1e-8, "column {j}: {col:?} vs {:?}", f.column(j));
        }
    }

    /// One linearised time update gives the unscented one's covariance with the paper's
    /// sigma-point parameters (relative 10⁻⁶), and its mean but for the unscented transform's
    /// second-order term (E[δθ × δφ] from the attitude–scale correlation: σ_θ σ_s φ ≈ 10⁻⁷ rad
    /// here; 1.5·10⁻⁷ measured).
    #[test]
    fn linearised_time_update_equals_the_unscented_one() {
        let st = step();
        let (x, p) = state_and_covariance();
        let mut ukf = UkfCore::<AttState, 10, 10, 20, 41>::new(x, p, &UkfParams::default())
            .expect("parameters");
        ukf.predict(&st.noise_sqrt(), |x, w| st.model(x, w));
        let (x_next, f, q) = st.linearised(&x);
        let p_lin = f * p * f.transpose() + q;
        let rel = (p_lin - ukf.p).abs().max() / p.abs().max();
        assert!(rel < 1e-6, "relative covariance difference {rel:e}");
        let dx = ukf.x.boxminus(&x_next).norm();
        assert!(dx < 5e-7, "mean difference {dx:e}");
    }

    #[test]
    fn right_jacobian_series_and_closed_form_agree() {
        let small = Vec3::new(3e-5, -2e-5, 4e-5);
        let closed = {
            let theta2 = small.norm_squared();
            let theta = theta2.sqrt();
            let k = skew(&small);
            Matrix3::identity() - k * ((1.0 - theta.cos()) / theta2)
                + k * k * ((theta - theta.sin()) / (theta2 * theta))
        };
        assert!((right_jacobian(&small) - closed).abs().max() < 1e-9);
        // exp(φ + δ) ≈ exp(φ) exp(J_r δ) for a large φ.
        let phi = Vec3::new(0.9, -0.4, 0.3);
        let d = Vec3::new(1e-6, 2e-6, -1e-6);
        let lhs = quat_from_rotvec(&(phi + d));
        let rhs = quat_from_rotvec(&phi) * quat_from_rotvec(&(right_jacobian(&phi) * d));
        assert!(lhs.angle_to(&rhs) < 1e-11);
    }
}
