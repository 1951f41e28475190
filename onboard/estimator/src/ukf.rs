//! The unscented Kalman filter core, (27)–(38), with the adaptive scale factor hooks of
//! (48)–(52).
//!
//! Generic over a state that lives on a manifold (`S: Manifold<D>`, D its tangent dimension), an
//! additive-free process noise of dimension NQ that enters the process model (the augmented
//! state of (37)–(38), NA = D + NQ), and NS = 2·NA + 1 sigma points. Everything is fixed-size:
//! no step allocates. The innovation, its predicted covariance and the gain are returned from
//! [`UkfCore::update`] so that the caller can monitor filter health (NIS) and adapt.

use nalgebra::{Cholesky, SMatrix, SVector};
use serde::{Deserialize, Serialize};

/// A state with a box-plus / box-minus pair (Euclidean vectors, or quaternion + vector).
pub trait Manifold<const D: usize>: Copy {
    /// `self ⊞ delta`.
    fn boxplus(&self, delta: &SVector<f64, D>) -> Self;
    /// `self ⊟ origin`: the tangent vector at `origin` that reaches `self`.
    fn boxminus(&self, origin: &Self) -> SVector<f64, D>;
}

impl<const D: usize> Manifold<D> for SVector<f64, D> {
    fn boxplus(&self, delta: &SVector<f64, D>) -> Self {
        self + delta
    }
    fn boxminus(&self, origin: &Self) -> SVector<f64, D> {
        self - origin
    }
}

/// Sigma-point parameters of (28)–(29).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UkfParams {
    /// Spread of the sigma points (the paper: 0.001 for strongly nonlinear systems).
    pub alpha: f64,
    /// Prior-distribution parameter (2 for Gaussians).
    pub beta: f64,
    /// Secondary scaling; `None` is the paper's κ = 3 − n.
    pub kappa: Option<f64>,
}

impl Default for UkfParams {
    fn default() -> Self {
        Self {
            alpha: 1e-3,
            beta: 2.0,
            kappa: None,
        }
    }
}

impl UkfParams {
    /// α > 0, β ≥ 0, κ finite (whether n + λ > 0 is checked when a filter of a given n is made).
    pub fn validate(&self) -> Result<(), crate::params::ParamError> {
        crate::params::positive("alpha", self.alpha)?;
        crate::params::non_negative("beta", self.beta)?;
        match self.kappa {
            Some(k) if !k.is_finite() => Err(crate::params::invalid(
                "kappa",
                format!("expected a finite number, got {k}"),
            )),
            _ => Ok(()),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum UkfError {
    #[error("UKF parameters give n + λ = {0} ≤ 0; choose a larger alpha or kappa")]
    BadParams(f64),
    #[error("innovation covariance is not positive definite; update skipped")]
    InnovationNotPd,
    #[error("non-finite value in the update; update skipped")]
    NonFinite,
    #[error("normalised innovation squared {0:.1} above the gate; update skipped")]
    Outlier(f64),
}

/// Counters of the numerical safety net (reported, never a panic).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct UkfHealth {
    /// Cholesky factorisations that needed jitter on the diagonal to succeed.
    pub cholesky_repairs: u64,
    /// Covariances that could not be repaired and were reset to the initial covariance.
    pub covariance_resets: u64,
    /// Updates skipped because of a non-PD innovation covariance or non-finite numbers.
    pub skipped_updates: u64,
}

/// What one measurement update did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Innovation<const M: usize, const D: usize> {
    /// ε_k = z_k − ẑ_k|k−1 (39).
    pub residual: SVector<f64, M>,
    /// Innovation covariance used in the gain (48).
    pub covariance: SMatrix<f64, M, M>,
    /// P_zz (33): the covariance of the predicted measurement, the filter's own share of the
    /// innovation covariance (R is the measurement's).
    pub predicted: SMatrix<f64, M, M>,
    /// Normalised innovation squared εᵀ S₀⁻¹ ε with the unadapted S₀ = P_zz + R (μ = 1): the
    /// consistency statistic, χ²(M) when the models are right, whatever μ did.
    pub nis: f64,
    /// Adaptive scale factor μ_k used (1 = plain UKF).
    pub mu: f64,
    /// State correction δx = K ε (56).
    pub correction: SVector<f64, D>,
}

/// The normalised innovation squared εᵀ S⁻¹ ε (S symmetrised); `None` when S is not positive
/// definite.
pub fn nis_of<const M: usize>(eps: &SVector<f64, M>, s: &SMatrix<f64, M, M>) -> Option<f64> {
    Cholesky::new((s + s.transpose()) * 0.5).map(|c| eps.dot(&c.solve(eps)))
}

/// Lower Cholesky factor with a repair path: symmetrise, then add growing jitter.
pub fn robust_cholesky<const N: usize>(
    m: &SMatrix<f64, N, N>,
    health: &mut UkfHealth,
) -> Option<SMatrix<f64, N, N>> {
    if !m.iter().all(|v| v.is_finite()) {
        return None;
    }
    let sym = (m + m.transpose()) * 0.5;
    if let Some(c) = Cholesky::new(sym) {
        return Some(c.l());
    }
    let scale = (sym.trace().abs() / N as f64).max(1e-30);
    let mut jitter = 1e-12 * scale;
    for _ in 0..8 {
        let mut trial = sym;
        for i in 0..N {
            trial[(i, i)] += jitter;
        }
        if let Some(c) = Cholesky::new(trial) {
            health.cholesky_repairs += 1;
            return Some(c.l());
        }
        jitter *= 100.0;
    }
    None
}

/// P ← F P Fᵀ + Q (symmetrised; `p_reset` if it is not finite) for an F whose rows from `K`
/// on are diagonal (states that only decay or hold: biases, scales). With T = F[..K, :] P, the
/// first K rows of F P Fᵀ are T Fᵀ and the rest are F's diagonal scaling P: 2 K D² + D²
/// multiplications instead of 2 D³ (`K` = D: the plain product).
pub fn propagate_covariance<const D: usize, const K: usize>(
    p: &SMatrix<f64, D, D>,
    f: &SMatrix<f64, D, D>,
    q: &SMatrix<f64, D, D>,
    p_reset: &SMatrix<f64, D, D>,
    health: &mut UkfHealth,
) -> SMatrix<f64, D, D> {
    // F's dense rows, each contiguous (nalgebra stores by column).
    let mut f_dense = [[0.0; D]; K];
    for (i, row) in f_dense.iter_mut().enumerate() {
        for (m, v) in row.iter_mut().enumerate() {
            *v = f[(i, m)];
        }
    }
    let dot = |a: &[f64; D], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    // T = F[..K, :] P: T[i][j] is row i of F dotted with column j of P.
    let mut t = [[0.0; D]; K];
    for (t_row, f_row) in t.iter_mut().zip(&f_dense) {
        for (j, v) in t_row.iter_mut().enumerate() {
            *v = dot(f_row, p.column(j).as_slice());
        }
    }
    let mut out = SMatrix::<f64, D, D>::zeros();
    for j in K..D {
        for i in K..D {
            out[(i, j)] = f[(i, i)] * p[(i, j)] * f[(j, j)];
        }
    }
    // The first K rows are T Fᵀ: dense against F's dense rows, T scaled by the diagonal beyond.
    for (i, t_row) in t.iter().enumerate() {
        for (j, f_row) in f_dense.iter().enumerate() {
            out[(i, j)] = dot(t_row, f_row);
        }
        for j in K..D {
            let v = t_row[j] * f[(j, j)];
            out[(i, j)] = v;
            out[(j, i)] = v;
        }
    }
    let out = out + q;
    if crate::math::all_finite(out.as_slice()) {
        (out + out.transpose()) * 0.5
    } else {
        health.covariance_resets += 1;
        *p_reset
    }
}

/// The UKF state, covariance and the preallocated sigma points.
#[derive(Debug, Clone)]
pub struct UkfCore<
    S: Manifold<D>,
    const D: usize,
    const NQ: usize,
    const NA: usize,
    const NS: usize,
> {
    /// State estimate x̂.
    pub x: S,
    /// Covariance P (tangent space at x̂).
    pub p: SMatrix<f64, D, D>,
    /// Covariance to fall back to when P cannot be repaired.
    pub p_reset: SMatrix<f64, D, D>,
    pub health: UkfHealth,
    gamma: f64,
    wm: [f64; NS],
    wc: [f64; NS],
    sigma: [S; NS],
    dev: [SVector<f64, D>; NS],
    sigma_valid: bool,
}

impl<S: Manifold<D>, const D: usize, const NQ: usize, const NA: usize, const NS: usize>
    UkfCore<S, D, NQ, NA, NS>
{
    /// A filter at `x0` with covariance `p0`.
    pub fn new(x0: S, p0: SMatrix<f64, D, D>, params: &UkfParams) -> Result<Self, UkfError> {
        const {
            assert!(
                NA == D + NQ && NS == 2 * NA + 1,
                "NA must be D + NQ and NS = 2 NA + 1"
            )
        };
        let n = NA as f64;
        let kappa = params.kappa.unwrap_or(3.0 - n);
        // (29): λ = α²(n + κ) − n.
        let lambda = params.alpha * params.alpha * (n + kappa) - n;
        let n_lambda = n + lambda;
        if n_lambda <= 0.0 || !n_lambda.is_finite() {
            return Err(UkfError::BadParams(n_lambda));
        }
        let mut wm = [1.0 / (2.0 * n_lambda); NS];
        let mut wc = wm;
        // (29) prints λ/(2(n+λ)) for i ≠ 0; the unscented transform of [25] uses 1/(2(n+λ)),
        // which is what makes the weights sum to one.
        wm[0] = lambda / n_lambda;
        wc[0] = lambda / n_lambda + 1.0 - params.alpha * params.alpha + params.beta;
        Ok(Self {
            x: x0,
            p: p0,
            p_reset: p0,
            health: UkfHealth::default(),
            gamma: n_lambda.sqrt(),
            wm,
            wc,
            sigma: [x0; NS],
            dev: [SVector::zeros(); NS],
            sigma_valid: false,
        })
    }

    fn factor_p(&mut self) -> SMatrix<f64, D, D> {
        match robust_cholesky(&self.p, &mut self.health) {
            Some(l) => l,
            None => {
                self.health.covariance_resets += 1;
                self.p = self.p_reset;
                robust_cholesky(&self.p_reset, &mut self.health).unwrap_or_else(SMatrix::identity)
            }
        }
    }

    /// Time update (30) with the augmented noise of (37)–(38): `f(x, w)` is the process model,
    /// `q_sqrt` a square root of the process-noise covariance Q_k (lower triangular, L Lᵀ = Q).
    pub fn predict(
        &mut self,
        q_sqrt: &SMatrix<f64, NQ, NQ>,
        mut f: impl FnMut(&S, &SVector<f64, NQ>) -> S,
    ) {
        let l = self.factor_p();
        let g = self.gamma;
        let zero_w = SVector::<f64, NQ>::zeros();
        self.sigma[0] = f(&self.x, &zero_w);
        // (28): x ± (√((n+λ)P))_i, over the augmented columns.
        for j in 0..NA {
            let (plus, minus) = if j < D {
                let col: SVector<f64, D> = l.column(j) * g;
                (
                    f(&self.x.boxplus(&col), &zero_w),
                    f(&self.x.boxplus(&(-col)), &zero_w),
                )
            } else {
                let col: SVector<f64, NQ> = q_sqrt.column(j - D) * g;
                (f(&self.x, &col), f(&self.x, &(-col)))
            };
            self.sigma[1 + j] = plus;
            self.sigma[1 + NA + j] = minus;
        }
        self.recompute_mean_and_covariance();
    }

    /// Time update by linearisation: `x_next` = f(x̂, 0), P ← F P Fᵀ + Q (F and Q in the tangent
    /// space). The sigma points are drawn afresh at the next update.
    pub fn propagate_linear<const K: usize>(
        &mut self,
        x_next: S,
        f: &SMatrix<f64, D, D>,
        q: &SMatrix<f64, D, D>,
    ) {
        self.p = propagate_covariance::<D, K>(&self.p, f, q, &self.p_reset, &mut self.health);
        self.x = x_next;
        self.sigma_valid = false;
    }

    fn recompute_mean_and_covariance(&mut self) {
        let origin = self.sigma[0];
        let mut mean_delta = SVector::<f64, D>::zeros();
        for i in 1..NS {
            mean_delta += self.sigma[i].boxminus(&origin) * self.wm[i];
        }
        let mean = origin.boxplus(&mean_delta);
        let mut p = SMatrix::<f64, D, D>::zeros();
        for i in 0..NS {
            let d = self.sigma[i].boxminus(&mean);
            p += d * d.transpose() * self.wc[i];
            self.dev[i] = d;
        }
        if mean_delta.iter().all(|v| v.is_finite()) && p.iter().all(|v| v.is_finite()) {
            self.x = mean;
            self.p = (p + p.transpose()) * 0.5;
            self.sigma_valid = true;
        } else {
            self.health.covariance_resets += 1;
            self.p = self.p_reset;
            self.sigma_valid = false;
        }
    }

    /// Sigma points about the current estimate (after an update, or before the first predict).
    fn redraw_sigma(&mut self) {
        let l = self.factor_p();
        let g = self.gamma;
        self.sigma[0] = self.x;
        for j in 0..NA {
            let (plus, minus) = if j < D {
                let col: SVector<f64, D> = l.column(j) * g;
                (self.x.boxplus(&col), self.x.boxplus(&(-col)))
            } else {
                (self.x, self.x)
            };
            self.sigma[1 + j] = plus;
            self.sigma[1 + NA + j] = minus;
        }
        for i in 0..NS {
            self.dev[i] = self.sigma[i].boxminus(&self.x);
        }
        self.sigma_valid = true;
    }

    /// Measurement update (31)–(36), with the adaptive scale factor of (48)–(52).
    ///
    /// - `h`: measurement model on a sigma point;
    /// - `residual(a, b)`: a − b in measurement space (wraps angles);
    /// - `mu_of(NIS with μ = 1, P_zz without R, R, ε)`: returns μ_k ∈ (0, 1]; 1 gives the plain UKF (34)–(36);
    /// - `gain_mask`: K becomes M K (a diagonal M of 1 and 0 freezes the states of its zeros;
    ///   a projection keeps the correction in a subspace); P then follows the general form for
    ///   that gain, P − K P_xzᵀ − P_xz Kᵀ + K S Kᵀ;
    /// - `nis_r_scale`: R × this is the measurement's real error covariance, for the NIS and μ
    ///   (less than 1 where R in the gain is inflated for measurements that share errors);
    /// - `nis_gate`: an innovation whose NIS (with μ = 1) exceeds it is not applied
    ///   (`f64::INFINITY`: no gate).
    #[allow(clippy::too_many_arguments)]
    pub fn update<const M: usize>(
        &mut self,
        z: &SVector<f64, M>,
        r: &SMatrix<f64, M, M>,
        nis_r_scale: f64,
        nis_gate: f64,
        mut h: impl FnMut(&S) -> SVector<f64, M>,
        residual: impl Fn(&SVector<f64, M>, &SVector<f64, M>) -> SVector<f64, M>,
        mu_of: impl FnOnce(f64, &SMatrix<f64, M, M>, &SMatrix<f64, M, M>, &SVector<f64, M>) -> f64,
        gain_mask: Option<&SMatrix<f64, D, D>>,
    ) -> Result<Innovation<M, D>, UkfError> {
        if !self.sigma_valid {
            self.redraw_sigma();
        }
        // (31)–(32): predicted measurements and their mean (taken about the centre point so
        // that wrapped angles average correctly).
        let mut zs = [SVector::<f64, M>::zeros(); NS];
        for (zi, si) in zs.iter_mut().zip(self.sigma.iter()) {
            *zi = h(si);
        }
        let z0 = zs[0];
        let mut z_hat = z0;
        for i in 1..NS {
            z_hat += residual(&zs[i], &z0) * self.wm[i];
        }
        // (33) without R, and the cross covariance.
        let mut pzz = SMatrix::<f64, M, M>::zeros();
        let mut pxz = SMatrix::<f64, D, M>::zeros();
        for i in 0..NS {
            let dz = residual(&zs[i], &z_hat);
            pzz += dz * dz.transpose() * self.wc[i];
            pxz += self.dev[i] * dz.transpose() * self.wc[i];
        }
        // (39)
        let eps = residual(z, &z_hat);
        if !eps.iter().all(|v| v.is_finite()) || !pzz.iter().all(|v| v.is_finite()) {
            self.health.skipped_updates += 1;
            return Err(UkfError::NonFinite);
        }
        let r_true = r * nis_r_scale;
        let Some(nis) = nis_of(&eps, &(pzz + r_true)) else {
            self.health.skipped_updates += 1;
            return Err(UkfError::InnovationNotPd);
        };
        if nis > nis_gate {
            return Err(UkfError::Outlier(nis));
        }
        let mu = mu_of(nis, &pzz, &r_true, &eps).clamp(1e-6, 1.0);
        // (48)–(49)
        let s = pzz / mu + r;
        let pxz = pxz / mu;
        let Some(chol) = Cholesky::new((s + s.transpose()) * 0.5) else {
            self.health.skipped_updates += 1;
            return Err(UkfError::InnovationNotPd);
        };
        // (50): K = P_xz S⁻¹  ⇔  S Kᵀ = P_xzᵀ.
        let mut k: SMatrix<f64, D, M> = chol.solve(&pxz.transpose()).transpose();
        let p_new = if let Some(mask) = gain_mask {
            k = mask * k;
            let kp = k * pxz.transpose();
            self.p / mu - kp - kp.transpose() + k * s * k.transpose()
        } else {
            // (51)–(52)
            self.p / mu - k * s * k.transpose()
        };
        let dx = k * eps;
        if !dx.iter().all(|v| v.is_finite()) || !p_new.iter().all(|v| v.is_finite()) {
            self.health.skipped_updates += 1;
            return Err(UkfError::NonFinite);
        }
        self.x = self.x.boxplus(&dx);
        self.p = (p_new + p_new.transpose()) * 0.5;
        self.sigma_valid = false;
        Ok(Innovation {
            residual: eps,
            covariance: s,
            predicted: pzz,
            nis,
            mu,
            correction: dx,
        })
    }

    /// Applies an external state correction δx (the RBF output during a GPS outage).
    pub fn apply_correction(&mut self, dx: &SVector<f64, D>) {
        if dx.iter().all(|v| v.is_finite()) {
            self.x = self.x.boxplus(dx);
            self.sigma_valid = false;
        }
    }

    /// Adds `q` to the covariance (used to grow P over a gap in the data).
    pub fn inflate(&mut self, q: &SMatrix<f64, D, D>) {
        self.p += q;
        self.sigma_valid = false;
    }

    /// Replaces the state (and invalidates the sigma points).
    pub fn set_state(&mut self, x: S) {
        self.x = x;
        self.sigma_valid = false;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix1, Matrix2, Matrix4, Vector1, Vector2, Vector4};

    /// The structured product equals the dense one when the rows from `K` on are
    /// diagonal (and with every row dense), and does not when a later row is not diagonal.
    #[test]
    fn structured_propagation_equals_the_dense_product() {
        const D: usize = 6;
        let mut a = SMatrix::<f64, D, D>::zeros();
        let mut f = SMatrix::<f64, D, D>::zeros();
        for i in 0..D {
            for j in 0..D {
                a[(i, j)] = ((i * 7 + j * 3) as f64).sin();
                if i < 2 {
                    f[(i, j)] = ((i * 5 + j) as f64).cos();
                }
            }
            if i >= 2 {
                f[(i, i)] = 0.9 + 0.01 * i as f64;
            }
        }
        let p = a * a.transpose() + SMatrix::<f64, D, D>::identity();
        let q = SMatrix::<f64, D, D>::identity() * 0.01;
        let mut health = UkfHealth::default();
        let dense = |f: &SMatrix<f64, D, D>| f * p * f.transpose() + q;
        let structured = propagate_covariance::<D, 2>(&p, &f, &q, &p, &mut health);
        assert!((dense(&f) - structured).abs().max() < 1e-12);
        let all_dense = propagate_covariance::<D, D>(&p, &f, &q, &p, &mut health);
        assert!((dense(&f) - all_dense).abs().max() < 1e-12);
        f[(4, 1)] = 0.5;
        let structured = propagate_covariance::<D, 2>(&p, &f, &q, &p, &mut health);
        assert!((dense(&f) - structured).abs().max() > 1e-3);
        let all_dense = propagate_covariance::<D, D>(&p, &f, &q, &p, &mut health);
        assert!((dense(&f) - all_dense).abs().max() < 1e-12);
        assert_eq!(health.covariance_resets, 0);
        // A value that is not finite anywhere (one off-diagonal entry) resets P, counted.
        let reset = SMatrix::<f64, D, D>::identity() * 7.0;
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let mut p_bad = p;
            p_bad[(5, 4)] = bad;
            let out = propagate_covariance::<D, 2>(&p_bad, &f, &q, &reset, &mut health);
            assert_eq!(out, reset);
        }
        assert_eq!(health.covariance_resets, 3);
    }

    /// A plain linear Kalman filter, the oracle.
    fn kf_step(
        x: &mut Vector4<f64>,
        p: &mut Matrix4<f64>,
        a: &Matrix4<f64>,
        q: &Matrix4<f64>,
        h: &SMatrix<f64, 2, 4>,
        r: &Matrix2<f64>,
        z: &Vector2<f64>,
    ) {
        *x = a * *x;
        *p = a * *p * a.transpose() + q;
        let s = h * *p * h.transpose() + r;
        let k = *p * h.transpose() * s.try_inverse().expect("S invertible");
        *x += k * (z - h * *x);
        *p -= k * s * k.transpose();
    }

    fn check_linear_equivalence(params: UkfParams) {
        // A constant-velocity model in 2D: state [px, py, vx, vy].
        let dt = 0.1;
        let a = Matrix4::new(
            1.0, 0.0, dt, 0.0, 0.0, 1.0, 0.0, dt, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
        );
        let q = Matrix4::from_diagonal(&Vector4::new(0.01, 0.02, 0.1, 0.05));
        let q_sqrt = Cholesky::new(q).expect("Q PD").l();
        let h = SMatrix::<f64, 2, 4>::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0);
        let r = Matrix2::new(0.5, 0.1, 0.1, 0.3);
        let x0 = Vector4::new(1.0, -2.0, 0.5, 0.3);
        let p0 = Matrix4::from_diagonal(&Vector4::new(1.0, 2.0, 0.5, 0.5));
        let mut ukf = UkfCore::<Vector4<f64>, 4, 4, 8, 17>::new(x0, p0, &params).expect("params");
        let (mut x, mut p) = (x0, p0);
        let mut seed = 12345u64;
        let mut noise = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((seed >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        for k in 0..200 {
            // A bounded trajectory: with α = 10⁻³ the sigma points sit 10⁻³ σ from the mean, so the
            // agreement is relative to the state's size (≈1 here).
            let z = Vector2::new(
                (0.1 * k as f64).sin() + noise(),
                -(0.07 * k as f64).cos() + noise(),
            );
            ukf.predict(&q_sqrt, |s, w| a * s + w);
            ukf.update(
                &z,
                &r,
                1.0,
                f64::INFINITY,
                |s| h * s,
                |a, b| a - b,
                |_, _, _, _| 1.0,
                None,
            )
            .expect("update");
            kf_step(&mut x, &mut p, &a, &q, &h, &r, &z);
            let dx = (ukf.x - x).abs().max();
            let dp = (ukf.p - p).abs().max();
            assert!(
                dx < 1e-9 && dp < 1e-9,
                "step {k}: |Δx| = {dx:e}, |ΔP| = {dp:e}"
            );
        }
    }

    #[test]
    fn linear_gaussian_system_matches_kalman_filter_with_paper_parameters() {
        check_linear_equivalence(UkfParams::default());
    }

    #[test]
    fn linear_gaussian_system_matches_kalman_filter_with_wide_sigma_points() {
        check_linear_equivalence(UkfParams {
            alpha: 1.0,
            beta: 2.0,
            kappa: Some(0.0),
        });
    }

    /// A measurement whose error four updates share: the gain is the Kalman gain with R × 4,
    /// the NIS the one of R itself (εᵀ (H P Hᵀ + R)⁻¹ ε), the innovation covariance H P Hᵀ + 4R.
    #[test]
    fn shared_errors_weigh_the_gain_and_leave_the_nis_to_the_real_r() {
        let p0 = Matrix2::new(2.0, 0.3, 0.3, 1.0);
        let x0 = Vector2::new(0.5, -1.0);
        let r_gain = Matrix2::new(0.8, 0.0, 0.0, 0.4);
        let z = Vector2::new(1.7, -0.2);
        let mut ukf =
            UkfCore::<Vector2<f64>, 2, 2, 4, 9>::new(x0, p0, &UkfParams::default()).expect("ok");
        let inn = ukf
            .update(
                &z,
                &r_gain,
                0.25,
                f64::INFINITY,
                |s| *s,
                |a, b| a - b,
                |_, _, _, _| 1.0,
                None,
            )
            .expect("update");
        let eps = z - x0;
        let s_gain = p0 + r_gain;
        let k = p0 * s_gain.try_inverse().expect("S invertible");
        let nis = eps.dot(&((p0 + r_gain * 0.25).try_inverse().expect("S₀ invertible") * eps));
        assert!((inn.correction - k * eps).abs().max() < 1e-9, "{inn:?}");
        assert!((inn.covariance - s_gain).abs().max() < 1e-9, "{inn:?}");
        assert!((inn.nis - nis).abs() < 1e-9 * nis, "{} vs {nis}", inn.nis);
        // The filter's own share, H P Hᵀ (H = I here).
        assert!((inn.predicted - p0).abs().max() < 1e-9, "{inn:?}");
    }

    /// One linear update of a 2-state filter with the gain masked by `mask` (h = `h_row` x):
    /// returns the filter's correction and P, and the Joseph form's for the gain M K.
    fn masked_update(
        h_row: [f64; 2],
        mask: Matrix2<f64>,
    ) -> (Vector2<f64>, Matrix2<f64>, Vector2<f64>, Matrix2<f64>) {
        let p0 = Matrix2::new(2.0, 0.6, 0.6, 1.0);
        let x0 = Vector2::new(0.5, -1.0);
        let r = Matrix1::new(0.4);
        let z = Vector1::new(1.7);
        let h = SMatrix::<f64, 1, 2>::new(h_row[0], h_row[1]);
        let mut ukf =
            UkfCore::<Vector2<f64>, 2, 2, 4, 9>::new(x0, p0, &UkfParams::default()).expect("ok");
        let inn = ukf
            .update(
                &z,
                &r,
                1.0,
                f64::INFINITY,
                |s| Vector1::new(h_row[0] * s[0] + h_row[1] * s[1]),
                |a, b| a - b,
                |_, _, _, _| 1.0,
                Some(&mask),
            )
            .expect("update");
        let s = h * p0 * h.transpose() + r;
        let k = mask * p0 * h.transpose() * s.try_inverse().expect("S invertible");
        let i_kh = Matrix2::identity() - k * h;
        let p_joseph = i_kh * p0 * i_kh.transpose() + k * r * k.transpose();
        (inn.correction, ukf.p, k * (z - h * x0), p_joseph)
    }

    /// A gain with a frozen state (the mask) is not the Kalman gain, so P must follow the
    /// general (Joseph) form with that gain: (I − K'H) P (I − K'H)ᵀ + K' R K'ᵀ. P − K'SK'ᵀ, the
    /// optimal gain's shortcut, leaves the cross-covariance of the frozen state unreduced (a
    /// filter fusing tilt with a frozen bias that way diverges on BROAD). A projection of the
    /// gain (the magnetometer's heading kept about the vertical) the same: the correction lies
    /// in the projection's range.
    #[test]
    fn a_masked_gain_updates_p_in_the_joseph_form() {
        let (dx, p, dx_want, p_joseph) =
            masked_update([1.0, 0.0], Matrix2::from_diagonal(&Vector2::new(1.0, 0.0)));
        assert!((dx - dx_want).abs().max() < 1e-9);
        assert!((p - p_joseph).abs().max() < 1e-9, "{p} vs {p_joseph}");
        // The frozen state's variance is unchanged, its cross-covariance reduced.
        assert!((p[(1, 1)] - 1.0).abs() < 1e-9);
        assert!(p[(0, 1)].abs() < 0.6);
        let v = Vector2::new(1.0, 1.0) / 2f64.sqrt();
        let (dx, p, dx_want, p_joseph) = masked_update([1.0, 0.5], v * v.transpose());
        assert!((dx - dx_want).abs().max() < 1e-9);
        assert!((dx[0] - dx[1]).abs() < 1e-12 && dx[0].abs() > 1e-3, "{dx}");
        assert!((p - p_joseph).abs().max() < 1e-9, "{p} vs {p_joseph}");
    }

    #[test]
    fn broken_covariance_is_repaired_or_reset_not_a_panic() {
        let mut ukf = UkfCore::<Vector2<f64>, 2, 2, 4, 9>::new(
            Vector2::zeros(),
            Matrix2::identity(),
            &UkfParams::default(),
        )
        .expect("params");
        ukf.p = Matrix2::new(1.0, 2.0, 2.0, 1.0); // indefinite
        ukf.predict(&Matrix2::identity(), |s, w| s + w * 0.1);
        assert!(ukf.p.iter().all(|v| v.is_finite()));
        assert!(ukf.health.cholesky_repairs + ukf.health.covariance_resets >= 1);
        ukf.p[(0, 0)] = f64::NAN;
        ukf.predict(&Matrix2::identity(), |s, w| s + w * 0.1);
        assert!(ukf.p.iter().all(|v| v.is_finite()));
    }
}
