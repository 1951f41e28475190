//! High-dynamic attitude propagation (15)–(22): rotation vector with three-subsample coning
//! correction.
//!
//! (22) gives the rotation vector over one update interval from three angle increments:
//! Φ = Δθ₁ + Δθ₂ + Δθ₃ + k₁·Δθ₁ × Δθ₃ + k₂·Δθ₂ × (Δθ₃ − Δθ₁), with the paper's polynomial
//! coefficients k₁ = 33/80, k₂ = 57/80 (drift +α²Ωλ⁴/6480 under pure coning) or Miller's
//! k₁ = 9/20, k₂ = 27/40 (drift −α²Ωλ⁶/204120), λ = Ω·T.
//!
//! How the three subsamples are formed ([`Subsampling`]):
//! - `polynomial-fit` (default): the paper's (18)–(21). The angular rate over the last IMU period
//!   is fitted with the quadratic ω(τ) = a + 2bτ + 3cτ² through the last three rate samples, and
//!   Δθ₁..₃ are its integrals over the three thirds of the period. One attitude update per IMU
//!   sample. The fit honours what a sample is ([`SampleKind`]): the rate at the sample instant
//!   (most MEMS gyros, filtered), or the mean rate over the sample period (integrating gyros,
//!   exact increments) — then the quadratic is the one whose integrals over the last three
//!   periods match the samples.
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
    #[default]
    PolynomialFit,
    ConsecutiveSamples,
}

/// What one inertial sample is (`process.gyro_samples` for the gyro, `accel_samples` for the
/// accelerometer): the quantity at its instant, or its mean over the period ending at it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SampleKind {
    /// The rate (specific force) at the sample instant.
    #[default]
    Instantaneous,
    /// The mean rate (specific force) over the period that ends at the sample (an angle or
    /// velocity increment / dt).
    IntervalAverage,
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

/// (18) for interval-average samples: the quadratic ω(τ) = a + 2bτ + 3cτ² whose integrals over
/// the last three periods [−2h, −h], [−h, 0], [0, h] equal the samples times h, written for the
/// interval τ ∈ [0, h] that ends at the newest sample. Returns (a, b, c).
pub fn fit_rate_polynomial_to_means(
    w_prev2: &Vec3,
    w_prev: &Vec3,
    w_now: &Vec3,
    h_s: f64,
) -> (Vec3, Vec3, Vec3) {
    let a = (2.0 * w_now + 5.0 * w_prev - w_prev2) / 6.0;
    let b = (w_now - w_prev) / (2.0 * h_s);
    let c = (w_now - 2.0 * w_prev + w_prev2) / (6.0 * h_s * h_s);
    (a, b, c)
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
    samples: SampleKind,
    seen: u64,
    /// Increments collected for the consecutive-samples scheme.
    pending: [Vec3; 3],
    pending_dt_s: f64,
    pending_len: usize,
}

impl ConingIntegrator {
    pub fn new(coeffs: ConingCoefficients, subsampling: Subsampling, samples: SampleKind) -> Self {
        Self {
            coeffs,
            subsampling,
            history: [Vec3::zeros(); 2],
            samples,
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
            Subsampling::PolynomialFit => {
                let phi = if self.seen >= 2 {
                    let fit = match self.samples {
                        SampleKind::Instantaneous => fit_rate_polynomial,
                        SampleKind::IntervalAverage => fit_rate_polynomial_to_means,
                    };
                    let (a, b, c) = fit(&self.history[0], &self.history[1], w_rad_s, dt_s);
                    let [d1, d2, d3] = increments_from_polynomial(&a, &b, &c, dt_s);
                    rotation_vector_3(&d1, &d2, &d3, self.coeffs)
                } else if self.seen == 1 && self.samples == SampleKind::Instantaneous {
                    // Trapezoid over the first interval (linear fit, no coning term yet).
                    (self.history[1] + w_rad_s) * (0.5 * dt_s)
                } else {
                    w_rad_s * dt_s
                };
                self.history[0] = self.history[1];
                self.history[1] = *w_rad_s;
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
    fn mean_rate_fit_reproduces_the_integrals_of_a_quadratic() {
        // ω(t) = 1 + 2t + 3t²; samples are its means over [−2h,−h], [−h,0], [0,h].
        let h = 0.01;
        let integral =
            |t0: f64, t1: f64| (t1 - t0) + (t1 * t1 - t0 * t0) + (t1.powi(3) - t0.powi(3));
        let mean = |t0: f64, t1: f64| Vec3::new(integral(t0, t1) / (t1 - t0), 0.0, 0.0);
        let (a, b, c) =
            fit_rate_polynomial_to_means(&mean(-2.0 * h, -h), &mean(-h, 0.0), &mean(0.0, h), h);
        let d = increments_from_polynomial(&a, &b, &c, h);
        for (i, di) in d.iter().enumerate() {
            let (t0, t1) = (h * i as f64 / 3.0, h * (i + 1) as f64 / 3.0);
            assert!((di.x - integral(t0, t1)).abs() < 1e-15, "{i}");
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
