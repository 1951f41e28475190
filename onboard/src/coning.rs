//! High-dynamic attitude propagation (15)–(22): rotation vector with three-subsample coning
//! correction.
//!
//! (22) gives the rotation vector over one update interval from three angle increments:
//! Φ = Δθ₁ + Δθ₂ + Δθ₃ + k₁·Δθ₁ × Δθ₃ + k₂·Δθ₂ × (Δθ₃ − Δθ₁), with the paper's polynomial
//! coefficients k₁ = 33/80, k₂ = 57/80 (drift +α²Ωλ⁴/6480 under pure coning) or Miller's
//! k₁ = 9/20, k₂ = 27/40 (drift −α²Ωλ⁶/204120), λ = Ω·T.
//!
//! How the three subsamples are formed ([`Subsampling`]):
//! - `polynomial-fit`: the paper's (18)–(21). The angular rate over the last IMU period
//!   is fitted with the quadratic ω(τ) = a + 2bτ + 3cτ² through the last three rate samples, and
//!   Δθ₁..₃ are its integrals over the three thirds of the period. One attitude update per IMU
//!   sample; suited to rate gyros that output instantaneous (filtered) rates.
//! - `despun-polynomial-fit` (default): the same fit, made in a frame that does not spin with
//!   the body about x. On a spinning vehicle the transverse rates oscillate at the spin
//!   frequency (1080 °/s is 18.8 rad/s: a fifth of a cycle per 100 Hz sample), which a
//!   quadratic through three samples follows poorly; in the despun frame they vary as slowly as
//!   the vehicle (car) rotates. The increments are rotated back to the body axes exactly for a
//!   constant spin rate over each third of the period. Without spin it equals `polynomial-fit`.
//! - `consecutive-samples`: three consecutive IMU samples are taken as the three increments
//!   Δθᵢ = ωᵢ·dtᵢ (each sample read as the mean rate over its period, as an integrating gyro
//!   gives). One attitude update per three IMU samples; between them the attitude is propagated
//!   by the increments seen so far.

use crate::math::Vec3;
use serde::{Deserialize, Serialize};

/// Coefficients of the coning correction term in (22).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ConingCoefficients {
    /// The paper's (22): 33/80 and 57/80, from the quadratic rate fit.
    #[default]
    Paper,
    /// Miller's optimised three-sample coefficients: 9/20 and 27/40.
    Miller,
}

impl ConingCoefficients {
    /// (k₁, k₂).
    pub fn k(self) -> (f64, f64) {
        match self {
            Self::Paper => (33.0 / 80.0, 57.0 / 80.0),
            Self::Miller => (9.0 / 20.0, 27.0 / 40.0),
        }
    }
}

/// How the three subsamples of (22) are formed from the IMU stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Subsampling {
    PolynomialFit,
    #[default]
    DespunPolynomialFit,
    ConsecutiveSamples,
}

/// (22): the rotation vector from three angle increments.
pub fn rotation_vector_3(d1: &Vec3, d2: &Vec3, d3: &Vec3, coeffs: ConingCoefficients) -> Vec3 {
    let (k1, k2) = coeffs.k();
    d1 + d2 + d3 + k1 * d1.cross(d3) + k2 * d2.cross(&(d3 - d1))
}

/// (21): the three angle increments over an interval of length `h_s` of the fitted rate
/// ω(τ) = a + 2bτ + 3cτ², τ ∈ [0, h].
pub fn increments_from_polynomial(a: &Vec3, b: &Vec3, c: &Vec3, h_s: f64) -> [Vec3; 3] {
    let h2 = h_s * h_s;
    let h3 = h2 * h_s;
    [
        a * (h_s / 3.0) + b * (h2 / 9.0) + c * (h3 / 27.0),
        a * (h_s / 3.0) + b * (3.0 * h2 / 9.0) + c * (7.0 * h3 / 27.0),
        a * (h_s / 3.0) + b * (5.0 * h2 / 9.0) + c * (19.0 * h3 / 27.0),
    ]
}

/// (18): the quadratic through three equally spaced rate samples at τ = −h, 0, h, written for
/// the interval τ ∈ [0, h] that ends at the newest sample. Returns (a, b, c).
pub fn fit_rate_polynomial(
    w_prev2: &Vec3,
    w_prev: &Vec3,
    w_now: &Vec3,
    h_s: f64,
) -> (Vec3, Vec3, Vec3) {
    let a = *w_prev;
    let b = (w_now - w_prev2) / (4.0 * h_s);
    let c = (w_now - 2.0 * w_prev + w_prev2) / (6.0 * h_s * h_s);
    (a, b, c)
}

/// Rotation of a transverse (y, z) pair by +ψ about x.
fn rot_x(psi: f64, y: f64, z: f64) -> (f64, f64) {
    let (s, c) = psi.sin_cos();
    (c * y - s * z, s * y + c * z)
}

/// ∫ R(−ψ(τ)) dτ applied to a constant despun pair, for ψ linear from `psi_a` to `psi_b` over a
/// span of `len_s`: the transverse increment in body axes.
fn despun_to_body_increment(psi_a: f64, psi_b: f64, len_s: f64, uy: f64, uz: f64) -> (f64, f64) {
    let dpsi = psi_b - psi_a;
    let (int_cos, int_sin) = if dpsi.abs() < 1e-6 {
        let mid = 0.5 * (psi_a + psi_b);
        (mid.cos() * len_s, mid.sin() * len_s)
    } else {
        let rate = dpsi / len_s;
        (
            (psi_b.sin() - psi_a.sin()) / rate,
            (psi_a.cos() - psi_b.cos()) / rate,
        )
    };
    // R(−ψ)·u = [cos ψ·uy + sin ψ·uz, −sin ψ·uy + cos ψ·uz].
    (int_cos * uy + int_sin * uz, -int_sin * uy + int_cos * uz)
}

/// The three increments of (21) over the last period, fitted in the despun frame: the x rate
/// and the despun transverse rates are each fitted by (18) through the last three samples.
pub fn despun_increments(
    w_prev2: &Vec3,
    w_prev: &Vec3,
    w_now: &Vec3,
    dt_prev_s: f64,
    dt_s: f64,
) -> [Vec3; 3] {
    // Spin angles of the three samples relative to the middle one (trapezoid on x).
    let psi_prev2 = -0.5 * (w_prev2.x + w_prev.x) * dt_prev_s;
    let psi_now = 0.5 * (w_prev.x + w_now.x) * dt_s;
    let despin = |w: &Vec3, psi: f64| {
        let (y, z) = rot_x(psi, w.y, w.z);
        Vec3::new(w.x, y, z)
    };
    let (a, b, c) = fit_rate_polynomial(
        &despin(w_prev2, psi_prev2),
        &despin(w_prev, 0.0),
        &despin(w_now, psi_now),
        dt_s,
    );
    // ψ(τ) = ∫ω_x = a_x τ + b_x τ² + c_x τ³; despun rate at τ: a + 2bτ + 3cτ².
    // ∫ of the fitted despun rate: aτ + bτ² + cτ³ (its x component is the spin angle ψ).
    let integral = |t: f64| a * t + b * (t * t) + c * (t * t * t);
    let third = dt_s / 3.0;
    std::array::from_fn(|i| {
        let (ta, tb) = (third * i as f64, third * (i + 1) as f64);
        let d = integral(tb) - integral(ta);
        let (pa, pb) = (integral(ta).x, integral(tb).x);
        // The mean despun rate over the third, carried to body axes by the exact rotation
        // integral for a constant spin rate (exact without spin, and for a fixed despun rate).
        let (y, z) = despun_to_body_increment(pa, pb, third, d.y / third, d.z / third);
        Vec3::new(d.x, y, z)
    })
}

/// What the integrator produced for one IMU sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RotationIncrement {
    /// Rotation vector over `dt_s` (body axes, rad), to be applied as q ⊗ exp(Φ).
    pub phi_rad: Vec3,
    /// Time the increment covers, s.
    pub dt_s: f64,
}

/// Turns a stream of rate samples into rotation increments, as configured.
#[derive(Debug, Clone)]
pub struct ConingIntegrator {
    coeffs: ConingCoefficients,
    subsampling: Subsampling,
    /// Last two rate samples (older first) and the count seen, for the polynomial fit.
    history: [Vec3; 2],
    /// Periods that ended at those two samples, s.
    history_dt_s: [f64; 2],
    seen: u64,
    /// Increments collected for the consecutive-samples scheme.
    pending: [Vec3; 3],
    pending_dt_s: f64,
    pending_len: usize,
}

impl ConingIntegrator {
    pub fn new(coeffs: ConingCoefficients, subsampling: Subsampling) -> Self {
        Self {
            coeffs,
            subsampling,
            history: [Vec3::zeros(); 2],
            history_dt_s: [0.0; 2],
            seen: 0,
            pending: [Vec3::zeros(); 3],
            pending_dt_s: 0.0,
            pending_len: 0,
        }
    }

    /// Forgets the history (after a gap in the data).
    pub fn reset(&mut self) {
        self.seen = 0;
        self.pending_len = 0;
        self.pending_dt_s = 0.0;
    }

    /// Feeds one bias-compensated rate sample `w_rad_s` that ends an interval of `dt_s`.
    ///
    /// Polynomial fit: returns the increment over that interval. Consecutive samples: returns the
    /// whole (22) increment on every third sample and `None` on the others; see
    /// [`Self::partial`] for the rotation accumulated so far.
    pub fn push(&mut self, w_rad_s: &Vec3, dt_s: f64) -> Option<RotationIncrement> {
        match self.subsampling {
            Subsampling::PolynomialFit | Subsampling::DespunPolynomialFit => {
                let phi = if self.seen >= 2 {
                    let [d1, d2, d3] = if self.subsampling == Subsampling::DespunPolynomialFit {
                        despun_increments(
                            &self.history[0],
                            &self.history[1],
                            w_rad_s,
                            self.history_dt_s[1],
                            dt_s,
                        )
                    } else {
                        let (a, b, c) =
                            fit_rate_polynomial(&self.history[0], &self.history[1], w_rad_s, dt_s);
                        increments_from_polynomial(&a, &b, &c, dt_s)
                    };
                    rotation_vector_3(&d1, &d2, &d3, self.coeffs)
                } else if self.seen == 1 {
                    // Trapezoid over the first interval (linear fit, no coning term yet).
                    (self.history[1] + w_rad_s) * (0.5 * dt_s)
                } else {
                    w_rad_s * dt_s
                };
                self.history[0] = self.history[1];
                self.history[1] = *w_rad_s;
                self.history_dt_s[0] = self.history_dt_s[1];
                self.history_dt_s[1] = dt_s;
                self.seen += 1;
                Some(RotationIncrement { phi_rad: phi, dt_s })
            }
            Subsampling::ConsecutiveSamples => {
                self.pending[self.pending_len] = w_rad_s * dt_s;
                self.pending_len += 1;
                self.pending_dt_s += dt_s;
                if self.pending_len == 3 {
                    let phi = rotation_vector_3(
                        &self.pending[0],
                        &self.pending[1],
                        &self.pending[2],
                        self.coeffs,
                    );
                    let out = RotationIncrement {
                        phi_rad: phi,
                        dt_s: self.pending_dt_s,
                    };
                    self.pending_len = 0;
                    self.pending_dt_s = 0.0;
                    Some(out)
                } else {
                    None
                }
            }
        }
    }

    /// Consecutive samples: the rotation accumulated since the last whole update (with the
    /// two-sample coning term when two increments are pending), for intermediate outputs.
    pub fn partial(&self) -> Option<RotationIncrement> {
        match (self.subsampling, self.pending_len) {
            (Subsampling::ConsecutiveSamples, 1) => Some(RotationIncrement {
                phi_rad: self.pending[0],
                dt_s: self.pending_dt_s,
            }),
            (Subsampling::ConsecutiveSamples, 2) => Some(RotationIncrement {
                // Two-sample algorithm: Φ = Δθ₁ + Δθ₂ + (2/3)·Δθ₁ × Δθ₂.
                phi_rad: self.pending[0]
                    + self.pending[1]
                    + (2.0 / 3.0) * self.pending[0].cross(&self.pending[1]),
                dt_s: self.pending_dt_s,
            }),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polynomial_increments_integrate_a_quadratic_exactly() {
        // ω(t) = 1 + 2t + 3t² on one axis: the fit through t = −h, 0, h reproduces it.
        let h = 0.01;
        let w = |t: f64| Vec3::new(1.0 + 2.0 * t + 3.0 * t * t, 0.0, 0.0);
        let (a, b, c) = fit_rate_polynomial(&w(-h), &w(0.0), &w(h), h);
        let d = increments_from_polynomial(&a, &b, &c, h);
        let exact = |t0: f64, t1: f64| (t1 - t0) + (t1 * t1 - t0 * t0) + (t1.powi(3) - t0.powi(3));
        for (i, di) in d.iter().enumerate() {
            let t0 = h * i as f64 / 3.0;
            let t1 = h * (i + 1) as f64 / 3.0;
            assert!((di.x - exact(t0, t1)).abs() < 1e-15, "{i}");
        }
    }

    #[test]
    fn despun_fit_equals_polynomial_fit_without_spin_and_is_exact_for_spin_with_fixed_transverse_rate()
     {
        let h = 0.01;
        let w = |t: f64| Vec3::new(0.0, 0.3 + 0.2 * t, -0.1 + t * t);
        let (a, b, c) = fit_rate_polynomial(&w(-h), &w(0.0), &w(h), h);
        let poly = increments_from_polynomial(&a, &b, &c, h);
        let despun = despun_increments(&w(-h), &w(0.0), &w(h), h, h);
        for i in 0..3 {
            assert!((poly[i] - despun[i]).norm() < 1e-12, "{i}");
        }
        // Spin Ω about x and a transverse rate u fixed in the despun frame: ω_t(t) = R(−Ωt)·u,
        // whose exact increments are ∫ R(−Ωτ) u dτ (checked here by fine quadrature).
        let omega = 1080f64.to_radians();
        let (uy, uz) = (0.3, -0.2);
        let body = |t: f64| {
            let (y, z) = rot_x(-omega * t, uy, uz);
            Vec3::new(omega, y, z)
        };
        let d = despun_increments(&body(-h), &body(0.0), &body(h), h, h);
        for i in 0..3 {
            let (ta, tb) = (h * i as f64 / 3.0, h * (i + 1) as f64 / 3.0);
            let n = 10_000;
            let exact: Vec3 = (0..n)
                .map(|k| {
                    body(ta + (k as f64 + 0.5) * (tb - ta) / n as f64) * ((tb - ta) / n as f64)
                })
                .sum();
            assert!(
                (d[i] - exact).norm() < 1e-9,
                "{i}: {:?} vs {:?}",
                d[i],
                exact
            );
        }
    }

    #[test]
    fn single_axis_rate_has_no_coning_term() {
        let d = Vec3::new(0.01, 0.0, 0.0);
        for coeffs in [ConingCoefficients::Paper, ConingCoefficients::Miller] {
            assert_eq!(rotation_vector_3(&d, &d, &d, coeffs), 3.0 * d);
        }
    }
}
