//! The adaptive scale factor μ of (41)–(55), bounded and gated.

use nalgebra::{SMatrix, SVector};

/// The adaptive scale factor μ_k of (41)–(55), bounded and gated: μ₀ = tr N_k / tr M_k with
/// N_k the predicted innovation covariance and M_k the residual covariance ε εᵀ (42), averaged
/// with a forgetting factor; μ_k = min(1, μ₀), bounded below. μ < 1 inflates the predicted
/// covariance by 1/μ in (48)–(52), giving new measurements more weight.
///
/// The gate: μ acts only when the data disagree with the *process* model. The unadapted NIS
/// per degree of freedom, averaged with the same forgetting factor, must exceed the 99.9 %
/// point of its distribution under the model (χ² over the effective number of degrees of
/// freedom of the average, Wilson–Hilferty) — residuals of the size the model predicts are no
/// reason to trust the measurement more — and consecutive residuals must point the same way
/// (their averaged normalised product above `MIN_RESIDUAL_CORRELATION`): a prediction that is
/// wrong stays wrong from one window to the next, while a burst of measurement noise (GPS
/// multipath) gives large residuals that are uncorrelated between windows that share no
/// epoch — there, trusting the measurement more would be exactly wrong.
#[derive(Debug, Clone, Copy)]
pub struct AdaptiveScale {
    pub(super) forgetting: f64,
    pub(super) mu_min: f64,
    pub(super) tr_m: Option<f64>,
    pub(super) mean_nis_dof: f64,
    pub(super) weight: f64,
    pub(super) weight_sq: f64,
    /// The last normalised residuals (newest at `next − 1`).
    pub(super) history: [[f64; 3]; RESIDUAL_HISTORY],
    pub(super) next: usize,
    pub(super) corr_num: f64,
    pub(super) corr_den: f64,
}

pub(super) const RESIDUAL_HISTORY: usize = 16;

/// Residuals one window apart must be at least this correlated for μ to act. Independent
/// residuals (a burst of measurement noise) give a correlation of 0 ± 0.19 over the ~27 pairs
/// a 3-D update's average holds at the default forgetting (0.8): 0.3 was passed by chance on
/// about one update in twenty of a GPS-noise burst, each of which, at μ's bound, followed the
/// noise (seeds 6–25: whole-run roll worse than `ukf` on 7 seeds, by up to 14 %, better on
/// none); 0.45 (2.3 σ) leaves one seed 1 % worse. Tuned on seeds 1–5 (0.3 / 0.45 / 0.6: the
/// bursts' roll worse on 1 / 0 / 0 seeds, the uncalibrated sensor's pitch better on 5 / 3 / 1).
pub(super) const MIN_RESIDUAL_CORRELATION: f64 = 0.45;

/// The upper `z`-quantile of χ²(k)/k.
pub(super) fn chi2_upper_per_dof(k: f64, z: f64) -> f64 {
    crate::chi2::chi2_quantile(k, z) / k.max(0.5)
}

/// The standard normal's 99.9 % point.
pub(super) const Z_GATE: f64 = 3.090;

impl AdaptiveScale {
    pub fn new(forgetting: f64, mu_min: f64) -> Self {
        Self {
            forgetting,
            mu_min,
            tr_m: None,
            mean_nis_dof: 0.0,
            weight: 0.0,
            weight_sq: 0.0,
            history: [[0.0; 3]; RESIDUAL_HISTORY],
            next: 0,
            corr_num: 0.0,
            corr_den: 0.0,
        }
    }

    /// μ for one update from its unadapted NIS, P_zz (without R), R and residual; `lag`: how
    /// many updates apart two residuals no longer share measurement data (1 for disjoint
    /// windows; the overlap for windows that slide by one epoch).
    pub fn mu<const M: usize>(
        &mut self,
        lag: usize,
        nis: f64,
        pzz: &SMatrix<f64, M, M>,
        r: &SMatrix<f64, M, M>,
        eps: &SVector<f64, M>,
    ) -> f64 {
        let rho = self.forgetting;
        let tr_n = (pzz + r).trace();
        let e2 = eps.norm_squared();
        let tr_m = match self.tr_m {
            None => e2,
            Some(prev) => rho * prev + (1.0 - rho) * e2,
        };
        self.tr_m = Some(tr_m);
        // Exponentially weighted mean of NIS/dof and its effective number of samples.
        let w_prev = self.weight;
        self.weight = rho * self.weight + 1.0;
        self.weight_sq = rho * rho * self.weight_sq + 1.0;
        let x = nis / M as f64;
        if x.is_finite() {
            self.mean_nis_dof = (rho * w_prev * self.mean_nis_dof + x) / self.weight;
        }
        // Residuals normalised by their predicted σ, and their lag-one correlation.
        let s_pred = pzz + r;
        let mut eps_n = [0.0; 3];
        for i in 0..M.min(3) {
            eps_n[i] = eps[i] / s_pred[(i, i)].max(1e-30).sqrt();
        }
        let lag = lag.clamp(1, RESIDUAL_HISTORY - 1);
        let before = self.history[(self.next + RESIDUAL_HISTORY - lag) % RESIDUAL_HISTORY];
        let dot: f64 = (0..3).map(|i| eps_n[i] * before[i]).sum();
        let norm2: f64 = (0..3).map(|i| eps_n[i] * eps_n[i]).sum();
        if dot.is_finite() && norm2.is_finite() {
            self.corr_num = rho * self.corr_num + dot;
            self.corr_den = rho * self.corr_den + norm2;
        }
        self.history[self.next] = eps_n;
        self.next = (self.next + 1) % RESIDUAL_HISTORY;
        let correlation = self.corr_num / self.corr_den.max(1e-30);
        let n_eff = M as f64 * self.weight * self.weight / self.weight_sq;
        if correlation < MIN_RESIDUAL_CORRELATION {
            return 1.0;
        }
        if tr_m <= 0.0
            || !tr_m.is_finite()
            || self.mean_nis_dof <= chi2_upper_per_dof(n_eff, Z_GATE)
        {
            return 1.0;
        }
        (tr_n / tr_m).clamp(self.mu_min, 1.0)
    }

    /// The averaged NIS per degree of freedom (1 when the model is right).
    pub fn mean_nis_dof(&self) -> f64 {
        self.mean_nis_dof
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Vector3};

    fn feed(a: &mut AdaptiveScale, eps: &[[f64; 3]]) -> f64 {
        let pzz = Matrix3::identity() * 0.5;
        let r = Matrix3::identity() * 0.5;
        let mut mu = 1.0;
        for e in eps {
            let e = Vector3::new(e[0], e[1], e[2]);
            // S = I: the NIS is |ε|².
            mu = a.mu(1, e.norm_squared(), &pzz, &r, &e);
        }
        mu
    }

    /// Residuals of the predicted size: μ stays 1. Residuals three times too large and of one
    /// sign (a prediction that is wrong): μ < 1, bounded below. Residuals three times too large
    /// but alternating in sign (a burst of measurement noise): μ stays 1.
    #[test]
    fn mu_acts_only_on_persistent_excess() {
        let mut s = 11u64;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            // Roughly N(0, 1) from the sum of four uniforms.
            (0..4)
                .map(|_| {
                    s = s.wrapping_mul(6364136223846793005).wrapping_add(1);
                    (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
                })
                .sum::<f64>()
                * 3f64.sqrt()
        };
        let honest: Vec<[f64; 3]> = (0..200).map(|_| [rnd(), rnd(), rnd()]).collect();
        let mut a = AdaptiveScale::new(0.8, 0.5);
        let honest_mu: Vec<f64> = honest.iter().map(|e| feed(&mut a, &[*e])).collect();
        assert!(honest_mu.iter().all(|m| *m == 1.0), "{honest_mu:?}");
        let mut a = AdaptiveScale::new(0.8, 0.5);
        let biased: Vec<[f64; 3]> = (0..20).map(|_| [3.0, 3.0, -3.0]).collect();
        let mu = feed(&mut a, &biased);
        assert!((0.5..0.9).contains(&mu), "{mu}");
        let mut a = AdaptiveScale::new(0.8, 0.5);
        let noisy: Vec<[f64; 3]> = (0..20)
            .map(|k| {
                let s = if k % 2 == 0 { 3.0 } else { -3.0 };
                [s, -s, s]
            })
            .collect();
        assert_eq!(feed(&mut a, &noisy), 1.0);
    }

    /// Residuals three times too large that turn by θ from one window to the next, so that
    /// their lag-one correlation is cos θ: a burst whose residuals are correlated by chance at
    /// 0.4 (2 σ of 27 independent pairs) leaves μ at 1; a wrong prediction that turns slowly
    /// (0.9) is adapted to.
    #[test]
    fn a_chance_correlation_does_not_adapt() {
        let turning = |cos_theta: f64| -> Vec<[f64; 3]> {
            let theta = cos_theta.acos();
            (0..40)
                .map(|k| {
                    let a = theta * k as f64;
                    [3.0 * a.cos(), 3.0 * a.sin(), 0.0]
                })
                .collect()
        };
        let mut a = AdaptiveScale::new(0.8, 0.5);
        assert_eq!(feed(&mut a, &turning(0.4)), 1.0);
        let mut a = AdaptiveScale::new(0.8, 0.5);
        let mu = feed(&mut a, &turning(0.9));
        assert!((0.5..0.9).contains(&mu), "{mu}");
    }
}
