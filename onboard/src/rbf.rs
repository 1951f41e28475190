//! RBF neural network feedback correction (56)–(62).
//!
//! Inputs: the calibrated gyro, accelerometer and magnetometer samples (here their means over one
//! GPS epoch, standardised with the training window's mean and spread). Output: the state
//! correction δx = K(z − ẑ) of (56) that the AUKF applied at that epoch. Hidden layer: Gaussian
//! kernels (57) around K-means centres, width σ = d_max/√(2m) (58); m chosen among candidates by
//! the least held-out sum of squared errors; weights by the pseudo-inverse (61); online LMS update
//! (62) between trainings. All buffers are allocated once at construction: training allocates
//! nothing.

use crate::config::RbfConfig;
use nalgebra::{Cholesky, SMatrix};
use serde::Serialize;

/// Input dimension: gyro, accelerometer, magnetometer (3 each).
pub const RBF_IN: usize = 9;
/// Output dimension: attitude and bias correction.
pub const RBF_OUT: usize = 6;
/// Most centres a network can have.
pub const MAX_CENTRES: usize = 16;

type In = [f64; RBF_IN];
type Out = [f64; RBF_OUT];

/// What a ground station shows about the network.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct RbfStatus {
    /// A network has been trained.
    pub trained: bool,
    /// Its held-out error beat predicting no correction, so its output is used.
    pub useful: bool,
    /// Number of centres m.
    pub centres: usize,
    /// Mean squared error per output on the training samples.
    pub training_mse: f64,
    /// Mean squared error per output on the held-out samples.
    pub validation_mse: f64,
    /// Held-out mean squared error of predicting zero correction (the yardstick).
    pub zero_mse: f64,
    /// Samples in the training window.
    pub window_len: usize,
    /// Stamp of the last training, ns.
    pub last_training_stamp_ns: u64,
    /// Trainings so far.
    pub trainings: u64,
}

/// A fixed-capacity ring of (input, target) pairs.
#[derive(Debug, Clone)]
pub struct TrainingWindow {
    inputs: Vec<In>,
    targets: Vec<Out>,
    next: usize,
    len: usize,
}

impl TrainingWindow {
    pub fn new(capacity: usize) -> Self {
        Self {
            inputs: vec![[0.0; RBF_IN]; capacity.max(1)],
            targets: vec![[0.0; RBF_OUT]; capacity.max(1)],
            next: 0,
            len: 0,
        }
    }
    pub fn push(&mut self, input: &In, target: &Out) {
        let cap = self.inputs.len();
        self.inputs[self.next] = *input;
        self.targets[self.next] = *target;
        self.next = (self.next + 1) % cap;
        self.len = (self.len + 1).min(cap);
    }
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    pub fn clear(&mut self) {
        self.len = 0;
        self.next = 0;
    }
}

/// One trained candidate network (m centres) and its errors.
struct Candidate {
    sse_val: f64,
    sse_train: f64,
    m: usize,
    inv_two_sigma2: f64,
    weights: SMatrix<f64, MAX_CENTRES, RBF_OUT>,
    centres: [In; MAX_CENTRES],
}

/// The network, its standardisation and its training scratch space.
#[derive(Debug, Clone)]
pub struct RbfNetwork {
    cfg: RbfConfig,
    pub window: TrainingWindow,
    mean: In,
    scale: In,
    centres: [In; MAX_CENTRES],
    m: usize,
    inv_two_sigma2: f64,
    weights: SMatrix<f64, MAX_CENTRES, RBF_OUT>,
    status: RbfStatus,
    // scratch
    normalised: Vec<In>,
    assignment: Vec<u8>,
    trial_centres: [In; MAX_CENTRES],
}

fn dist2(a: &In, b: &In) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

impl RbfNetwork {
    pub fn new(cfg: &RbfConfig) -> Self {
        Self {
            cfg: cfg.clone(),
            window: TrainingWindow::new(cfg.window),
            mean: [0.0; RBF_IN],
            scale: [1.0; RBF_IN],
            centres: [[0.0; RBF_IN]; MAX_CENTRES],
            m: 0,
            inv_two_sigma2: 1.0,
            weights: SMatrix::zeros(),
            status: RbfStatus::default(),
            normalised: vec![[0.0; RBF_IN]; cfg.window.max(1)],
            assignment: vec![0; cfg.window.max(1)],
            trial_centres: [[0.0; RBF_IN]; MAX_CENTRES],
        }
    }

    pub fn status(&self) -> RbfStatus {
        RbfStatus {
            window_len: self.window.len(),
            ..self.status
        }
    }

    fn normalise(&self, x: &In) -> In {
        let mut out = [0.0; RBF_IN];
        for i in 0..RBF_IN {
            out[i] = (x[i] - self.mean[i]) / self.scale[i];
        }
        out
    }

    /// (57): hidden-layer activations for a standardised input.
    fn activations(centres: &[In], m: usize, inv_two_sigma2: f64, x: &In) -> [f64; MAX_CENTRES] {
        let mut phi = [0.0; MAX_CENTRES];
        for j in 0..m {
            phi[j] = (-dist2(x, &centres[j]) * inv_two_sigma2).exp();
        }
        phi
    }

    /// (59): the network output for a raw input; zero while untrained or not useful.
    pub fn predict(&self, input: &In) -> Out {
        let mut out = [0.0; RBF_OUT];
        if !(self.status.trained && self.status.useful) {
            return out;
        }
        let x = self.normalise(input);
        let phi = Self::activations(&self.centres, self.m, self.inv_two_sigma2, &x);
        for (k, o) in out.iter_mut().enumerate() {
            *o = (0..self.m).map(|j| self.weights[(j, k)] * phi[j]).sum();
        }
        out
    }

    /// (62): ΔW_kj = η (d_k − W_kᵀ Φ) φ_j, normalised by ‖Φ‖².
    pub fn online_update(&mut self, input: &In, target: &Out) {
        if !self.status.trained {
            return;
        }
        let x = self.normalise(input);
        let phi = Self::activations(&self.centres, self.m, self.inv_two_sigma2, &x);
        let norm2: f64 = phi[..self.m].iter().map(|p| p * p).sum::<f64>() + 1e-9;
        for k in 0..RBF_OUT {
            let y: f64 = (0..self.m).map(|j| self.weights[(j, k)] * phi[j]).sum();
            let err = target[k] - y;
            for j in 0..self.m {
                self.weights[(j, k)] += self.cfg.learning_rate * err * phi[j] / norm2;
            }
        }
    }

    /// K-means on the training subset (every sample with `i % 4 != 3`), deterministic
    /// farthest-point initialisation. Writes `trial_centres[..m]`.
    fn kmeans(&mut self, n: usize, m: usize) {
        // Farthest-point seeding from the sample nearest the mean (the origin after scaling).
        let train = |i: usize| i % 4 != 3;
        let mut first = 0;
        let mut best = f64::INFINITY;
        for i in (0..n).filter(|&i| train(i)) {
            let d: f64 = self.normalised[i].iter().map(|v| v * v).sum();
            if d < best {
                best = d;
                first = i;
            }
        }
        self.trial_centres[0] = self.normalised[first];
        for c in 1..m {
            let mut far = first;
            let mut far_d = -1.0;
            for i in (0..n).filter(|&i| train(i)) {
                let d = (0..c)
                    .map(|j| dist2(&self.normalised[i], &self.trial_centres[j]))
                    .fold(f64::INFINITY, f64::min);
                if d > far_d {
                    far_d = d;
                    far = i;
                }
            }
            self.trial_centres[c] = self.normalised[far];
        }
        for _ in 0..self.cfg.kmeans_iterations {
            let mut changed = false;
            for i in (0..n).filter(|&i| train(i)) {
                let mut best_j = 0u8;
                let mut best_d = f64::INFINITY;
                for j in 0..m {
                    let d = dist2(&self.normalised[i], &self.trial_centres[j]);
                    if d < best_d {
                        best_d = d;
                        best_j = j as u8;
                    }
                }
                if self.assignment[i] != best_j {
                    changed = true;
                    self.assignment[i] = best_j;
                }
            }
            let mut sums = [[0.0; RBF_IN]; MAX_CENTRES];
            let mut counts = [0usize; MAX_CENTRES];
            for i in (0..n).filter(|&i| train(i)) {
                let j = self.assignment[i] as usize;
                counts[j] += 1;
                for d in 0..RBF_IN {
                    sums[j][d] += self.normalised[i][d];
                }
            }
            for j in 0..m {
                if counts[j] > 0 {
                    for d in 0..RBF_IN {
                        self.trial_centres[j][d] = sums[j][d] / counts[j] as f64;
                    }
                }
            }
            if !changed {
                break;
            }
        }
    }

    /// Trains on the current window; returns the status. No allocation.
    pub fn train(&mut self, stamp_ns: u64) -> RbfStatus {
        let n = self.window.len();
        if n < self.cfg.min_samples.max(8) {
            return self.status();
        }
        // Standardise.
        let mut mean = [0.0; RBF_IN];
        let mut var = [0.0; RBF_IN];
        for x in &self.window.inputs[..n] {
            for d in 0..RBF_IN {
                mean[d] += x[d] / n as f64;
            }
        }
        for x in &self.window.inputs[..n] {
            for d in 0..RBF_IN {
                var[d] += (x[d] - mean[d]).powi(2) / n as f64;
            }
        }
        for d in 0..RBF_IN {
            self.mean[d] = mean[d];
            self.scale[d] = var[d].sqrt().max(1e-6);
        }
        for i in 0..n {
            self.normalised[i] = self.normalise(&self.window.inputs[i]);
            self.assignment[i] = 0;
        }
        let zero_sse: f64 = (0..n)
            .filter(|i| i % 4 == 3)
            .map(|i| self.window.targets[i].iter().map(|t| t * t).sum::<f64>())
            .sum();
        let n_val = (0..n).filter(|i| i % 4 == 3).count().max(1);
        let n_train = n - (n / 4);
        let mut best: Option<Candidate> = None;
        for ci in 0..self.cfg.centre_candidates.len() {
            let m = self.cfg.centre_candidates[ci].min(MAX_CENTRES).min(n_train);
            if m == 0 {
                continue;
            }
            self.kmeans(n, m);
            // (58): σ = d_max / √(2m).
            let mut d_max2: f64 = 0.0;
            for a in 0..m {
                for b in (a + 1)..m {
                    d_max2 = d_max2.max(dist2(&self.trial_centres[a], &self.trial_centres[b]));
                }
            }
            let sigma2 = if m > 1 {
                (d_max2 / (2.0 * m as f64)).max(1e-6)
            } else {
                1.0
            };
            let inv_two_sigma2 = 1.0 / (2.0 * sigma2);
            // (60)–(61): W = (GᵀG)⁻¹ GᵀD, accumulated without storing G.
            let mut gtg = SMatrix::<f64, MAX_CENTRES, MAX_CENTRES>::zeros();
            let mut gtd = SMatrix::<f64, MAX_CENTRES, RBF_OUT>::zeros();
            for i in (0..n).filter(|i| i % 4 != 3) {
                let phi =
                    Self::activations(&self.trial_centres, m, inv_two_sigma2, &self.normalised[i]);
                for a in 0..m {
                    for b in 0..m {
                        gtg[(a, b)] += phi[a] * phi[b];
                    }
                    for k in 0..RBF_OUT {
                        gtd[(a, k)] += phi[a] * self.window.targets[i][k];
                    }
                }
            }
            let ridge = 1e-8 * (gtg.trace() / m as f64).max(1e-12);
            for a in 0..MAX_CENTRES {
                gtg[(a, a)] += if a < m { ridge } else { 1.0 };
            }
            let Some(chol) = Cholesky::new(gtg) else {
                continue;
            };
            let w = chol.solve(&gtd);
            let mut sse_train = 0.0;
            let mut sse_val = 0.0;
            for i in 0..n {
                let phi =
                    Self::activations(&self.trial_centres, m, inv_two_sigma2, &self.normalised[i]);
                let mut e = 0.0;
                for k in 0..RBF_OUT {
                    let y: f64 = (0..m).map(|j| w[(j, k)] * phi[j]).sum();
                    e += (self.window.targets[i][k] - y).powi(2);
                }
                if i % 4 == 3 {
                    sse_val += e
                } else {
                    sse_train += e
                }
            }
            if !sse_val.is_finite() {
                continue;
            }
            if best.as_ref().is_none_or(|b| sse_val < b.sse_val) {
                best = Some(Candidate {
                    sse_val,
                    sse_train,
                    m,
                    inv_two_sigma2,
                    weights: w,
                    centres: self.trial_centres,
                });
            }
        }
        if let Some(Candidate {
            sse_val,
            sse_train,
            m,
            inv_two_sigma2,
            weights: w,
            centres,
        }) = best
        {
            self.m = m;
            self.inv_two_sigma2 = inv_two_sigma2;
            self.weights = w;
            self.centres = centres;
            self.status = RbfStatus {
                trained: true,
                useful: sse_val < 0.95 * zero_sse,
                centres: m,
                training_mse: sse_train / (n_train.max(1) * RBF_OUT) as f64,
                validation_mse: sse_val / (n_val * RBF_OUT) as f64,
                zero_mse: zero_sse / (n_val * RBF_OUT) as f64,
                window_len: n,
                last_training_stamp_ns: stamp_ns,
                trainings: self.status.trainings + 1,
            };
        }
        self.status()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> RbfConfig {
        RbfConfig::default()
    }

    #[test]
    fn learns_a_smooth_function_of_the_inputs() {
        let mut net = RbfNetwork::new(&cfg());
        // Target: a smooth function of the roll rate (input 0), like a scale-factor residual.
        for i in 0..800 {
            let w = (i as f64 * 0.037).sin() * 18.0;
            let mut x = [0.0; RBF_IN];
            x[0] = w;
            x[4] = (i as f64 * 0.11).cos();
            let mut y = [0.0; RBF_OUT];
            y[0] = 1e-4 * w + 2e-6 * w * w;
            y[3] = -1e-5 * w;
            net.window.push(&x, &y);
        }
        let status = net.train(1);
        assert!(status.trained && status.useful, "{status:?}");
        assert!(status.validation_mse < 0.05 * status.zero_mse, "{status:?}");
        let mut x = [0.0; RBF_IN];
        x[0] = 9.0;
        let y = net.predict(&x);
        let truth = 1e-4 * 9.0 + 2e-6 * 81.0;
        assert!((y[0] - truth).abs() < 0.1 * truth, "{} vs {truth}", y[0]);
    }

    #[test]
    fn pure_noise_is_not_useful_and_predicts_zero() {
        let mut net = RbfNetwork::new(&cfg());
        let mut s = 7u64;
        let mut rnd = || {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1);
            (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        for _ in 0..600 {
            let mut x = [0.0; RBF_IN];
            for v in x.iter_mut() {
                *v = rnd();
            }
            let mut y = [0.0; RBF_OUT];
            for v in y.iter_mut() {
                *v = rnd() * 1e-3;
            }
            net.window.push(&x, &y);
        }
        let status = net.train(1);
        assert!(status.trained && !status.useful, "{status:?}");
        assert_eq!(net.predict(&[0.1; RBF_IN]), [0.0; RBF_OUT]);
    }
}
