//! One interface over the two ways of propagating a mean and covariance through the same
//! models: the unscented transform ([`UkfCore`]) and first-order linearisation ([`EkfCore`]).
//! The `ekf` baseline is the AUKF's models with this one thing changed, so comparing them
//! isolates what the unscented transform buys.

use crate::ukf::{
    Innovation, Manifold, UkfCore, UkfError, UkfHealth, propagate_covariance, robust_cholesky,
};
use nalgebra::{Cholesky, SMatrix, SVector};
use serde::{Deserialize, Serialize};

/// How the time update carries the covariance from one IMU increment to the next.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Propagation {
    /// P ← F P Fᵀ + Q with the model's analytic Jacobian: with the paper's α = 10⁻³ the
    /// unscented time update to within rounding, at a fraction of the cost.
    #[default]
    Linearised,
    /// Sigma points through the process model with the augmented noise of (37)–(38) (the
    /// paper's time update; the `ekf` baseline: Jacobians by central differences).
    Unscented,
}

/// A Kalman-type filter on a manifold state.
pub trait FilterCore<S: Manifold<D>, const D: usize, const NQ: usize> {
    fn state(&self) -> &S;
    fn covariance(&self) -> &SMatrix<f64, D, D>;
    fn health(&self) -> UkfHealth;
    fn set_state(&mut self, x: S);
    /// Replaces the covariance (and the one a failed repair resets to).
    fn set_covariance(&mut self, p: SMatrix<f64, D, D>);
    fn inflate(&mut self, q: &SMatrix<f64, D, D>);
    fn apply_correction(&mut self, dx: &SVector<f64, D>);
    fn predict(&mut self, q_sqrt: &SMatrix<f64, NQ, NQ>, f: impl FnMut(&S, &SVector<f64, NQ>) -> S);
    /// Time update with a given linearisation: `x_next` = f(x̂, 0), P ← F P Fᵀ + Q, F's rows
    /// from `K` on diagonal ([`crate::ukf::propagate_covariance`]).
    fn propagate_linear<const K: usize>(
        &mut self,
        x_next: S,
        f: &SMatrix<f64, D, D>,
        q: &SMatrix<f64, D, D>,
    );
    #[allow(clippy::too_many_arguments)]
    fn update<const M: usize>(
        &mut self,
        z: &SVector<f64, M>,
        r: &SMatrix<f64, M, M>,
        nis_r_scale: f64,
        nis_gate: f64,
        h: impl FnMut(&S) -> SVector<f64, M>,
        residual: impl Fn(&SVector<f64, M>, &SVector<f64, M>) -> SVector<f64, M>,
        mu_of: impl FnOnce(f64, &SMatrix<f64, M, M>, &SMatrix<f64, M, M>, &SVector<f64, M>) -> f64,
        gain_mask: Option<&SMatrix<f64, D, D>>,
    ) -> Result<Innovation<M, D>, UkfError>;
}

impl<S: Manifold<D>, const D: usize, const NQ: usize, const NA: usize, const NS: usize>
    FilterCore<S, D, NQ> for UkfCore<S, D, NQ, NA, NS>
{
    fn state(&self) -> &S {
        &self.x
    }
    fn covariance(&self) -> &SMatrix<f64, D, D> {
        &self.p
    }
    fn health(&self) -> UkfHealth {
        self.health
    }
    fn set_state(&mut self, x: S) {
        UkfCore::set_state(self, x)
    }
    fn set_covariance(&mut self, p: SMatrix<f64, D, D>) {
        self.p = p;
        self.p_reset = p;
        self.set_state(self.x);
    }
    fn inflate(&mut self, q: &SMatrix<f64, D, D>) {
        UkfCore::inflate(self, q)
    }
    fn apply_correction(&mut self, dx: &SVector<f64, D>) {
        UkfCore::apply_correction(self, dx)
    }
    fn predict(
        &mut self,
        q_sqrt: &SMatrix<f64, NQ, NQ>,
        f: impl FnMut(&S, &SVector<f64, NQ>) -> S,
    ) {
        UkfCore::predict(self, q_sqrt, f)
    }
    fn propagate_linear<const K: usize>(
        &mut self,
        x_next: S,
        f: &SMatrix<f64, D, D>,
        q: &SMatrix<f64, D, D>,
    ) {
        UkfCore::propagate_linear::<K>(self, x_next, f, q)
    }
    fn update<const M: usize>(
        &mut self,
        z: &SVector<f64, M>,
        r: &SMatrix<f64, M, M>,
        nis_r_scale: f64,
        nis_gate: f64,
        h: impl FnMut(&S) -> SVector<f64, M>,
        residual: impl Fn(&SVector<f64, M>, &SVector<f64, M>) -> SVector<f64, M>,
        mu_of: impl FnOnce(f64, &SMatrix<f64, M, M>, &SMatrix<f64, M, M>, &SVector<f64, M>) -> f64,
        gain_mask: Option<&SMatrix<f64, D, D>>,
    ) -> Result<Innovation<M, D>, UkfError> {
        UkfCore::update(
            self,
            z,
            r,
            nis_r_scale,
            nis_gate,
            h,
            residual,
            mu_of,
            gain_mask,
        )
    }
}

/// Extended Kalman filter with Jacobians by central differences on the manifold.
#[derive(Debug, Clone)]
pub struct EkfCore<S: Manifold<D>, const D: usize, const NQ: usize> {
    pub x: S,
    pub p: SMatrix<f64, D, D>,
    pub p_reset: SMatrix<f64, D, D>,
    pub health: UkfHealth,
}

const EPS: f64 = 1e-6;

impl<S: Manifold<D>, const D: usize, const NQ: usize> EkfCore<S, D, NQ> {
    pub fn new(x0: S, p0: SMatrix<f64, D, D>) -> Self {
        Self {
            x: x0,
            p: p0,
            p_reset: p0,
            health: UkfHealth::default(),
        }
    }
}

impl<S: Manifold<D>, const D: usize, const NQ: usize> FilterCore<S, D, NQ> for EkfCore<S, D, NQ> {
    fn state(&self) -> &S {
        &self.x
    }
    fn covariance(&self) -> &SMatrix<f64, D, D> {
        &self.p
    }
    fn health(&self) -> UkfHealth {
        self.health
    }
    fn set_state(&mut self, x: S) {
        self.x = x;
    }
    fn set_covariance(&mut self, p: SMatrix<f64, D, D>) {
        self.p = p;
        self.p_reset = p;
    }
    fn inflate(&mut self, q: &SMatrix<f64, D, D>) {
        self.p += q;
    }
    fn apply_correction(&mut self, dx: &SVector<f64, D>) {
        if dx.iter().all(|v| v.is_finite()) {
            self.x = self.x.boxplus(dx);
        }
    }
    fn predict(
        &mut self,
        q_sqrt: &SMatrix<f64, NQ, NQ>,
        mut f: impl FnMut(&S, &SVector<f64, NQ>) -> S,
    ) {
        let w0 = SVector::<f64, NQ>::zeros();
        let x_next = f(&self.x, &w0);
        let mut fx = SMatrix::<f64, D, D>::zeros();
        for j in 0..D {
            let mut d = SVector::<f64, D>::zeros();
            d[j] = EPS;
            let plus = f(&self.x.boxplus(&d), &w0).boxminus(&x_next);
            let minus = f(&self.x.boxplus(&(-d)), &w0).boxminus(&x_next);
            fx.set_column(j, &((plus - minus) / (2.0 * EPS)));
        }
        let mut gw = SMatrix::<f64, D, NQ>::zeros();
        for j in 0..NQ {
            let mut w = SVector::<f64, NQ>::zeros();
            w[j] = EPS;
            let plus = f(&self.x, &w).boxminus(&x_next);
            let minus = f(&self.x, &(-w)).boxminus(&x_next);
            gw.set_column(j, &((plus - minus) / (2.0 * EPS)));
        }
        let gq = gw * q_sqrt;
        let p = fx * self.p * fx.transpose() + gq * gq.transpose();
        if p.iter().all(|v| v.is_finite()) && robust_cholesky(&p, &mut self.health).is_some() {
            self.p = (p + p.transpose()) * 0.5;
        } else {
            self.health.covariance_resets += 1;
            self.p = self.p_reset;
        }
        self.x = x_next;
    }
    fn propagate_linear<const K: usize>(
        &mut self,
        x_next: S,
        f: &SMatrix<f64, D, D>,
        q: &SMatrix<f64, D, D>,
    ) {
        self.p = propagate_covariance::<D, K>(&self.p, f, q, &self.p_reset, &mut self.health);
        self.x = x_next;
    }
    fn update<const M: usize>(
        &mut self,
        z: &SVector<f64, M>,
        r: &SMatrix<f64, M, M>,
        nis_r_scale: f64,
        nis_gate: f64,
        mut h: impl FnMut(&S) -> SVector<f64, M>,
        residual: impl Fn(&SVector<f64, M>, &SVector<f64, M>) -> SVector<f64, M>,
        _mu_of: impl FnOnce(f64, &SMatrix<f64, M, M>, &SMatrix<f64, M, M>, &SVector<f64, M>) -> f64,
        gain_mask: Option<&SMatrix<f64, D, D>>,
    ) -> Result<Innovation<M, D>, UkfError> {
        let z_hat = h(&self.x);
        let mut hx = SMatrix::<f64, M, D>::zeros();
        for j in 0..D {
            let mut d = SVector::<f64, D>::zeros();
            d[j] = EPS;
            let col = residual(&h(&self.x.boxplus(&d)), &h(&self.x.boxplus(&(-d)))) / (2.0 * EPS);
            hx.set_column(j, &col);
        }
        let eps = residual(z, &z_hat);
        let pzz = hx * self.p * hx.transpose();
        let s = pzz + r;
        let Some(chol) = Cholesky::new((s + s.transpose()) * 0.5) else {
            self.health.skipped_updates += 1;
            return Err(UkfError::InnovationNotPd);
        };
        let s_true = pzz + r * nis_r_scale;
        let nis = match Cholesky::new((s_true + s_true.transpose()) * 0.5) {
            Some(c) => eps.dot(&c.solve(&eps)),
            None => eps.dot(&chol.solve(&eps)),
        };
        if nis > nis_gate {
            return Err(UkfError::Outlier(nis));
        }
        let mut k: SMatrix<f64, D, M> = chol.solve(&(hx * self.p)).transpose();
        if let Some(mask) = gain_mask {
            k = mask * k;
        }
        let dx = k * eps;
        // Joseph form.
        let i_kh = SMatrix::<f64, D, D>::identity() - k * hx;
        let p = i_kh * self.p * i_kh.transpose() + k * r * k.transpose();
        if !dx.iter().all(|v| v.is_finite()) || !p.iter().all(|v| v.is_finite()) {
            self.health.skipped_updates += 1;
            return Err(UkfError::NonFinite);
        }
        self.x = self.x.boxplus(&dx);
        self.p = (p + p.transpose()) * 0.5;
        Ok(Innovation {
            residual: eps,
            covariance: s,
            predicted: pzz,
            nis,
            mu: 1.0,
            correction: dx,
        })
    }
}
