//! RBF neural network feedback correction (56)–(62).
//!
//! Inputs: the calibrated gyro, accelerometer and magnetometer samples (here their means over one
//! GPS epoch, standardised with the training window's mean and spread). Output: the state
//! correction δx = K(z − ẑ) of (56) that the AUKF applied at that epoch. Hidden layer: Gaussian
//! kernels (57) around K-means centres, width σ = d_max/√(2m) (58); m chosen among candidates by
//! the least held-out sum of squared errors; weights by the pseudo-inverse (61); online LMS update
//! (62) between trainings. All buffers are allocated once at construction: training allocates
//! nothing.
//!
//! Training runs off the step's critical path: [`RbfNetwork::start_training`] snapshots the
//! window and [`RbfNetwork::advance`] does a bounded amount of the work (a budget of
//! arithmetic operations, weighed per phase) per call; [`RbfNetwork::advance_step`] makes one
//! such call every [`STEPS_PER_SLICE`] filter steps, with their budgets together, so that no
//! step pays for a whole training (3–4 ms at 1000 samples) and most steps pay nothing. The
//! network in use is replaced only when a training has finished, at a step boundary; the work
//! done per call depends only on the data, so a replay is bit for bit the same.

use crate::params::{ParamError, invalid, positive};
use nalgebra::{Cholesky, SMatrix};
use serde::Deserialize;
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
    /// Its held-out error beat predicting no correction on at least one output, so its output
    /// is used (on those outputs only).
    pub useful: bool,
    /// Per output (attitude x, y, z, bias x, y, z): its held-out error beat predicting no
    /// correction on that output, so that output is used; the others are left at zero.
    pub useful_axes: [bool; RBF_OUT],
    /// A training is in progress (spread over steps).
    pub training: bool,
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
#[derive(Debug, Clone)]
struct Candidate {
    sse_val: [f64; RBF_OUT],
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
    job: Job,
    // scratch (the snapshot the job trains on)
    inputs: Vec<In>,
    targets: Vec<Out>,
    normalised: Vec<In>,
    assignment: Vec<u8>,
    min_dist: Vec<f64>,
}

/// Where a training is: the phase, the sample cursor and the accumulators of the phase.
#[derive(Debug, Clone)]
struct Job {
    phase: Phase,
    stamp_ns: u64,
    n: usize,
    i: usize,
    mean: In,
    var: In,
    zero_sse: [f64; RBF_OUT],
    ci: usize,
    m: usize,
    c: usize,
    far: (usize, f64),
    iteration: usize,
    changed: bool,
    sums: [In; MAX_CENTRES],
    counts: [usize; MAX_CENTRES],
    centres: [In; MAX_CENTRES],
    inv_two_sigma2: f64,
    gtg: SMatrix<f64, MAX_CENTRES, MAX_CENTRES>,
    gtd: SMatrix<f64, MAX_CENTRES, RBF_OUT>,
    weights: SMatrix<f64, MAX_CENTRES, RBF_OUT>,
    sse_val: [f64; RBF_OUT],
    sse_train: f64,
    best: Option<Candidate>,
    /// Steps since the last slice ([`RbfNetwork::advance_step`]).
    banked_steps: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Idle,
    Mean,
    Variance,
    Normalise,
    /// Candidate `ci`: the sample nearest the origin seeds the first centre.
    SeedFirst,
    /// Farthest-point seeding of centre `c`.
    SeedNext,
    /// One K-means assignment pass.
    Assign,
    /// (60)–(61): accumulate GᵀG and GᵀD.
    LeastSquares,
    /// Held-out and training errors of the candidate.
    Evaluate,
}

impl Job {
    fn idle() -> Self {
        Self {
            phase: Phase::Idle,
            stamp_ns: 0,
            n: 0,
            i: 0,
            mean: [0.0; RBF_IN],
            var: [0.0; RBF_IN],
            zero_sse: [0.0; RBF_OUT],
            ci: 0,
            m: 0,
            c: 0,
            far: (0, -1.0),
            iteration: 0,
            changed: false,
            sums: [[0.0; RBF_IN]; MAX_CENTRES],
            counts: [0; MAX_CENTRES],
            centres: [[0.0; RBF_IN]; MAX_CENTRES],
            inv_two_sigma2: 1.0,
            gtg: SMatrix::zeros(),
            gtd: SMatrix::zeros(),
            weights: SMatrix::zeros(),
            sse_val: [0.0; RBF_OUT],
            sse_train: 0.0,
            best: None,
            banked_steps: 0,
        }
    }
}

/// The share of predicting no correction that a held-out error of `n_val` samples must stay
/// under for an output to be used: `configured`, and 3 σ of the held-out error's own spread
/// under 1 — a sum of n squared errors spreads by about √(2/n) of itself, so a few held-out
/// samples (a slow GPS, the first trainings) cannot tell a network from noise: no output is
/// used below 18 samples, and `configured` = 0.5 holds from 72 on.
fn useful_ratio(configured: f64, n_val: usize) -> f64 {
    configured.min(1.0 - 3.0 * (2.0 / n_val.max(1) as f64).sqrt())
}

/// RBF network (56)–(62).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RbfConfig {
    /// Capacity of the training window (GPS epochs).
    pub window: usize,
    /// Candidate numbers of centres m; the one with the least held-out squared error is kept.
    pub centre_candidates: Vec<usize>,
    /// K-means iterations at most.
    pub kmeans_iterations: usize,
    /// Retrain this often while GPS works, s.
    pub train_interval_s: f64,
    /// Train only with at least this many samples in the window.
    pub min_samples: usize,
    /// Learning rate η of the online update (62) (normalised).
    pub learning_rate: f64,
    /// An output of the network is used only where its squared error on the held-out newest
    /// quarter of the window is below this share of predicting no correction (and below what
    /// the held-out set's size can vouch for, see `useful_ratio`).
    pub useful_sse_ratio: f64,
}

impl Default for RbfConfig {
    fn default() -> Self {
        Self {
            window: 1000,
            centre_candidates: vec![2, 3, 4, 6, 8, 12, 16],
            kmeans_iterations: 15,
            train_interval_s: 5.0,
            min_samples: 20,
            learning_rate: 0.05,
            useful_sse_ratio: 0.5,
        }
    }
}

impl RbfConfig {
    pub fn validate(&self) -> Result<(), ParamError> {
        if !(self.useful_sse_ratio > 0.0 && self.useful_sse_ratio <= 1.0) {
            return Err(invalid(
                "useful_sse_ratio",
                format!("expected 0 < ratio ≤ 1, got {}", self.useful_sse_ratio),
            ));
        }
        positive("train_interval_s", self.train_interval_s)?;
        positive("learning_rate", self.learning_rate)?;
        if self.window < 10
            || self.window > 20_000
            || self.centre_candidates.is_empty()
            || self
                .centre_candidates
                .iter()
                .any(|&m| m == 0 || m > MAX_CENTRES)
        {
            return Err(invalid(
                "window/centre_candidates",
                format!(
                    "expected 10 ≤ window ≤ 20000 and 1 ≤ m ≤ {MAX_CENTRES} for every candidate"
                ),
            ));
        }
        Ok(())
    }
}

/// Work per [`RbfNetwork::advance`] call, in arithmetic operations (about 1 µs here): each
/// phase counts what one sample costs it (a distance is 3 per input, an activation's
/// exponential `EXP_COST`), so that no slice is much longer than another.
pub const TRAINING_BUDGET_PER_STEP: usize = 6000;

/// Steps whose budgets [`RbfNetwork::advance_step`] spends together, on the last of them: a
/// training takes as many steps as with a slice on every step, but three steps in four do no
/// training work (the median step is the filter's own; a slice's median is 3.6 µs here, the
/// latency bench's last line).
pub const STEPS_PER_SLICE: usize = 4;

/// An exponential, in operations of [`TRAINING_BUDGET_PER_STEP`].
const EXP_COST: usize = 20;
/// A squared distance between two inputs.
const DIST_COST: usize = 3 * RBF_IN;

/// Held out: the newest quarter of the `n` samples (in time order).
fn is_validation(i: usize, n: usize) -> bool {
    i >= n - n / 4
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
            job: Job::idle(),
            inputs: vec![[0.0; RBF_IN]; cfg.window.max(1)],
            targets: vec![[0.0; RBF_OUT]; cfg.window.max(1)],
            normalised: vec![[0.0; RBF_IN]; cfg.window.max(1)],
            assignment: vec![0; cfg.window.max(1)],
            min_dist: vec![0.0; cfg.window.max(1)],
        }
    }

    pub fn status(&self) -> RbfStatus {
        RbfStatus {
            window_len: self.window.len(),
            training: self.job.phase != Phase::Idle,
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
            if self.status.useful_axes[k] {
                *o = (0..self.m).map(|j| self.weights[(j, k)] * phi[j]).sum();
            }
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

    /// Starts a training on a snapshot of the current window (nothing if one is running or
    /// the window is too small). Returns whether one started.
    pub fn start_training(&mut self, stamp_ns: u64) -> bool {
        let n = self.window.len();
        if self.job.phase != Phase::Idle || n < self.cfg.min_samples.max(8) {
            return false;
        }
        // In time order: the newest quarter is the held-out set (an outage extrapolates in
        // time, so the network must predict samples after those it learnt from — interleaved
        // hold-out samples are near copies of their neighbours and flatter any network).
        let cap = self.window.inputs.len();
        let oldest = (self.window.next + cap - n) % cap;
        let first = (cap - oldest).min(n);
        self.inputs[..first].copy_from_slice(&self.window.inputs[oldest..oldest + first]);
        self.targets[..first].copy_from_slice(&self.window.targets[oldest..oldest + first]);
        self.inputs[first..n].copy_from_slice(&self.window.inputs[..n - first]);
        self.targets[first..n].copy_from_slice(&self.window.targets[..n - first]);
        self.job = Job {
            phase: Phase::Mean,
            stamp_ns,
            n,
            ..Job::idle()
        };
        true
    }

    /// Trains on the current window to the end (tests, benches); returns the status.
    pub fn train(&mut self, stamp_ns: u64) -> RbfStatus {
        if self.start_training(stamp_ns) {
            while self.advance(usize::MAX) {}
        }
        self.status()
    }

    /// Does up to `budget` operations of the running training; returns whether it
    /// is still running. Allocates nothing.
    pub fn advance(&mut self, budget: usize) -> bool {
        let mut spent = 0usize;
        while self.job.phase != Phase::Idle && spent < budget {
            spent += self.work(budget - spent);
        }
        self.job.phase != Phase::Idle
    }

    /// A filter step's share of the running training: every [`STEPS_PER_SLICE`]-th call does
    /// the work of that many steps' budgets, the others none. Returns whether it is still
    /// running. Allocates nothing.
    pub fn advance_step(&mut self) -> bool {
        if self.job.phase == Phase::Idle {
            return false;
        }
        self.job.banked_steps += 1;
        if self.job.banked_steps < STEPS_PER_SLICE {
            return true;
        }
        self.job.banked_steps = 0;
        self.advance(STEPS_PER_SLICE * TRAINING_BUDGET_PER_STEP)
    }

    /// One slice of the current phase; the operations it cost.
    fn work(&mut self, budget: usize) -> usize {
        let n = self.job.n;
        let m = self.job.m.max(1);
        let activations = m * (DIST_COST + EXP_COST);
        let per_sample = match self.job.phase {
            Phase::Idle => 1,
            Phase::Mean | Phase::SeedFirst => 2 * RBF_IN,
            Phase::Variance => 3 * RBF_IN,
            // A square root and a division per input.
            Phase::Normalise => RBF_IN * EXP_COST / 2 + RBF_OUT,
            Phase::SeedNext => DIST_COST,
            Phase::Assign => m * DIST_COST + 2 * RBF_IN,
            Phase::LeastSquares => activations + m * m + m * RBF_OUT,
            Phase::Evaluate => activations + m * RBF_OUT,
        };
        let count = (budget / per_sample).max(1).min(n - self.job.i.min(n));
        let (from, to) = (self.job.i, self.job.i + count);
        let j = &mut self.job;
        match j.phase {
            Phase::Idle => return 0,
            Phase::Mean => {
                for x in &self.inputs[from..to] {
                    for d in 0..RBF_IN {
                        j.mean[d] += x[d] / n as f64;
                    }
                }
            }
            Phase::Variance => {
                for x in &self.inputs[from..to] {
                    for d in 0..RBF_IN {
                        j.var[d] += (x[d] - j.mean[d]).powi(2) / n as f64;
                    }
                }
            }
            Phase::Normalise => {
                for i in from..to {
                    for d in 0..RBF_IN {
                        self.normalised[i][d] =
                            (self.inputs[i][d] - j.mean[d]) / j.var[d].sqrt().max(1e-6);
                    }
                    self.assignment[i] = 0;
                    if is_validation(i, n) {
                        for k in 0..RBF_OUT {
                            j.zero_sse[k] += self.targets[i][k].powi(2);
                        }
                    }
                }
            }
            Phase::SeedFirst => {
                for i in (from..to).filter(|&i| !is_validation(i, n)) {
                    let d: f64 = self.normalised[i].iter().map(|v| v * v).sum();
                    // Here `far` holds the sample nearest the origin.
                    if d < j.far.1 {
                        j.far = (i, d);
                    }
                    self.min_dist[i] = f64::INFINITY;
                }
            }
            Phase::SeedNext => {
                let last = j.centres[j.c - 1];
                for i in (from..to).filter(|&i| !is_validation(i, n)) {
                    let d = dist2(&self.normalised[i], &last).min(self.min_dist[i]);
                    self.min_dist[i] = d;
                    if d > j.far.1 {
                        j.far = (i, d);
                    }
                }
            }
            Phase::Assign => {
                for i in (from..to).filter(|&i| !is_validation(i, n)) {
                    let mut best_j = 0u8;
                    let mut best_d = f64::INFINITY;
                    for c in 0..j.m {
                        let d = dist2(&self.normalised[i], &j.centres[c]);
                        if d < best_d {
                            best_d = d;
                            best_j = c as u8;
                        }
                    }
                    if self.assignment[i] != best_j {
                        j.changed = true;
                        self.assignment[i] = best_j;
                    }
                    let c = best_j as usize;
                    j.counts[c] += 1;
                    for d in 0..RBF_IN {
                        j.sums[c][d] += self.normalised[i][d];
                    }
                }
            }
            Phase::LeastSquares => {
                for i in (from..to).filter(|&i| !is_validation(i, n)) {
                    let phi =
                        Self::activations(&j.centres, j.m, j.inv_two_sigma2, &self.normalised[i]);
                    for a in 0..j.m {
                        for b in 0..j.m {
                            j.gtg[(a, b)] += phi[a] * phi[b];
                        }
                        for k in 0..RBF_OUT {
                            j.gtd[(a, k)] += phi[a] * self.targets[i][k];
                        }
                    }
                }
            }
            Phase::Evaluate => {
                for i in from..to {
                    let phi =
                        Self::activations(&j.centres, j.m, j.inv_two_sigma2, &self.normalised[i]);
                    for k in 0..RBF_OUT {
                        let y: f64 = (0..j.m).map(|c| j.weights[(c, k)] * phi[c]).sum();
                        let e = (self.targets[i][k] - y).powi(2);
                        if is_validation(i, n) {
                            j.sse_val[k] += e;
                        } else {
                            j.sse_train += e;
                        }
                    }
                }
            }
        }
        j.i = to;
        if j.i >= n {
            self.next_phase();
        }
        count * per_sample
    }

    /// The end of a pass: finish what it computed and set up the next one.
    fn next_phase(&mut self) {
        let n = self.job.n;
        let n_train = n - n / 4;
        let j = &mut self.job;
        j.i = 0;
        j.phase = match j.phase {
            Phase::Idle => Phase::Idle,
            Phase::Mean => Phase::Variance,
            Phase::Variance => Phase::Normalise,
            Phase::Normalise => {
                j.ci = 0;
                Self::begin_candidate(j, &self.cfg.centre_candidates, n_train)
            }
            Phase::SeedFirst | Phase::SeedNext => {
                j.centres[j.c] = self.normalised[j.far.0];
                j.c += 1;
                j.far = (j.far.0, -1.0);
                if j.c < j.m {
                    Phase::SeedNext
                } else {
                    j.iteration = 0;
                    Self::begin_assign(j)
                }
            }
            Phase::Assign => {
                for c in 0..j.m {
                    if j.counts[c] > 0 {
                        for d in 0..RBF_IN {
                            j.centres[c][d] = j.sums[c][d] / j.counts[c] as f64;
                        }
                    }
                }
                j.iteration += 1;
                if j.changed && j.iteration < self.cfg.kmeans_iterations {
                    Self::begin_assign(j)
                } else {
                    // (58): σ = d_max / √(2m).
                    let mut d_max2: f64 = 0.0;
                    for a in 0..j.m {
                        for b in (a + 1)..j.m {
                            d_max2 = d_max2.max(dist2(&j.centres[a], &j.centres[b]));
                        }
                    }
                    let sigma2 = if j.m > 1 {
                        (d_max2 / (2.0 * j.m as f64)).max(1e-6)
                    } else {
                        1.0
                    };
                    j.inv_two_sigma2 = 1.0 / (2.0 * sigma2);
                    j.gtg = SMatrix::zeros();
                    j.gtd = SMatrix::zeros();
                    Phase::LeastSquares
                }
            }
            Phase::LeastSquares => {
                let m = j.m;
                let ridge = 1e-8 * (j.gtg.trace() / m as f64).max(1e-12);
                let mut gtg = j.gtg;
                for a in 0..MAX_CENTRES {
                    gtg[(a, a)] += if a < m { ridge } else { 1.0 };
                }
                match Cholesky::new(gtg) {
                    Some(chol) => {
                        j.weights = chol.solve(&j.gtd);
                        j.sse_val = [0.0; RBF_OUT];
                        j.sse_train = 0.0;
                        Phase::Evaluate
                    }
                    None => {
                        j.ci += 1;
                        Self::begin_candidate(j, &self.cfg.centre_candidates, n_train)
                    }
                }
            }
            Phase::Evaluate => {
                let total: f64 = j.sse_val.iter().sum();
                if total.is_finite()
                    && j.best
                        .as_ref()
                        .is_none_or(|b| total < b.sse_val.iter().sum::<f64>())
                {
                    j.best = Some(Candidate {
                        sse_val: j.sse_val,
                        sse_train: j.sse_train,
                        m: j.m,
                        inv_two_sigma2: j.inv_two_sigma2,
                        weights: j.weights,
                        centres: j.centres,
                    });
                }
                j.ci += 1;
                Self::begin_candidate(j, &self.cfg.centre_candidates, n_train)
            }
        };
        if self.job.phase == Phase::Idle {
            self.install();
        }
    }

    fn begin_candidate(j: &mut Job, candidates: &[usize], n_train: usize) -> Phase {
        while j.ci < candidates.len() {
            let m = candidates[j.ci].min(MAX_CENTRES).min(n_train);
            if m > 0 {
                j.m = m;
                j.c = 0;
                j.far = (0, f64::INFINITY);
                return Phase::SeedFirst;
            }
            j.ci += 1;
        }
        Phase::Idle
    }

    fn begin_assign(j: &mut Job) -> Phase {
        j.changed = false;
        j.sums = [[0.0; RBF_IN]; MAX_CENTRES];
        j.counts = [0; MAX_CENTRES];
        Phase::Assign
    }

    /// The finished training: the best candidate becomes the network in use.
    fn install(&mut self) {
        let j = &self.job;
        let n = j.n;
        let n_val = (n / 4).max(1);
        let n_train = n - (n / 4);
        let Some(best) = j.best.clone() else {
            return;
        };
        for d in 0..RBF_IN {
            self.mean[d] = j.mean[d];
            self.scale[d] = j.var[d].sqrt().max(1e-6);
        }
        self.m = best.m;
        self.inv_two_sigma2 = best.inv_two_sigma2;
        self.weights = best.weights;
        self.centres = best.centres;
        let ratio = useful_ratio(self.cfg.useful_sse_ratio, n_val);
        let mut useful_axes = [false; RBF_OUT];
        for k in 0..RBF_OUT {
            useful_axes[k] = j.zero_sse[k] > 0.0 && best.sse_val[k] < ratio * j.zero_sse[k];
        }
        let sse_val: f64 = best.sse_val.iter().sum();
        let zero_sse: f64 = j.zero_sse.iter().sum();
        self.status = RbfStatus {
            trained: true,
            useful: useful_axes.iter().any(|u| *u),
            useful_axes,
            training: false,
            centres: best.m,
            training_mse: best.sse_train / (n_train.max(1) * RBF_OUT) as f64,
            validation_mse: sse_val / (n_val * RBF_OUT) as f64,
            zero_mse: zero_sse / (n_val * RBF_OUT) as f64,
            window_len: n,
            last_training_stamp_ns: j.stamp_ns,
            trainings: self.status.trainings + 1,
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> RbfConfig {
        RbfConfig::default()
    }

    /// A smooth target of the roll rate `w` (input 0), like a scale-factor residual, with an
    /// unrelated input 4 (`other`).
    fn smooth_sample(w: f64, other: f64) -> ([f64; RBF_IN], [f64; RBF_OUT]) {
        let mut x = [0.0; RBF_IN];
        x[0] = w;
        x[4] = other;
        let mut y = [0.0; RBF_OUT];
        y[0] = 1e-4 * w + 2e-6 * w * w;
        y[3] = -1e-5 * w;
        (x, y)
    }

    /// Known answers: 3 σ of a sum of n squared errors (√(2/n) of itself) under 1, capped by
    /// the configured share.
    #[test]
    fn the_useful_share_is_what_the_held_out_size_vouches_for() {
        assert_eq!(useful_ratio(0.5, 18), 0.0);
        assert!(useful_ratio(0.5, 5) < 0.0);
        assert!((useful_ratio(0.5, 72) - 0.5).abs() < 1e-12);
        assert_eq!(useful_ratio(0.5, 500), 0.5);
        assert!((useful_ratio(0.9, 200) - (1.0 - 0.3)).abs() < 1e-12);
    }

    /// The smooth function of `learns_a_smooth_function_of_the_inputs` from 40 epochs (a 1 Hz
    /// GPS's first 40 s): the network fits its 10 held-out samples well enough for the
    /// configured share, but 10 samples cannot vouch for it, so no output is used.
    #[test]
    fn a_few_held_out_samples_do_not_make_a_network_useful() {
        let mut net = RbfNetwork::new(&cfg());
        for i in 0..40 {
            let (x, y) = smooth_sample((i as f64 * 0.37).sin() * 18.0, 0.0);
            net.window.push(&x, &y);
        }
        let status = net.train(1);
        assert!(status.trained, "{status:?}");
        assert!(
            status.validation_mse < 0.5 * status.zero_mse,
            "the fit itself must pass the configured share: {status:?}"
        );
        assert!(!status.useful, "{status:?}");
        assert_eq!(net.predict(&[0.0; RBF_IN]), [0.0; RBF_OUT]);
    }

    #[test]
    fn learns_a_smooth_function_of_the_inputs() {
        let mut net = RbfNetwork::new(&cfg());
        for i in 0..800 {
            let (x, y) = smooth_sample((i as f64 * 0.037).sin() * 18.0, (i as f64 * 0.11).cos());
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

    /// Training spread over steps gives the very network a training in one go gives, while
    /// each slice stays within its budget (so that no step pays for a whole training).
    #[test]
    fn training_in_slices_equals_training_at_once() {
        let fill = |net: &mut RbfNetwork| {
            for i in 0..1000 {
                let w = (i as f64 * 0.037).sin() * 18.0;
                let mut x = [0.0; RBF_IN];
                x[0] = w;
                x[4] = (i as f64 * 0.11).cos();
                x[7] = (i as f64 * 0.013).sin();
                let mut y = [0.0; RBF_OUT];
                y[0] = 1e-4 * w + 2e-6 * w * w;
                y[3] = -1e-5 * w;
                net.window.push(&x, &y);
            }
        };
        let mut once = RbfNetwork::new(&cfg());
        fill(&mut once);
        let a = once.train(7);
        let mut sliced = RbfNetwork::new(&cfg());
        fill(&mut sliced);
        assert!(sliced.start_training(7));
        let mut calls = 0;
        while sliced.advance(TRAINING_BUDGET_PER_STEP) {
            calls += 1;
            assert!(sliced.status().training);
        }
        let b = sliced.status();
        assert_eq!(a, b);
        assert!(b.trained && b.useful && b.useful_axes[0], "{b:?}");
        assert!(calls > 100, "{calls} slices: not spread");
        let x = [3.0, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.2, 0.0];
        assert_eq!(once.predict(&x), sliced.predict(&x));

        // A slice every fourth step: the same network, over about as many steps.
        let mut batched = RbfNetwork::new(&cfg());
        fill(&mut batched);
        assert!(batched.start_training(7));
        let mut steps = 0usize;
        let mut steps_with_work = 0usize;
        loop {
            let before = batched.job.clone();
            let running = batched.advance_step();
            steps += 1;
            let after = &batched.job;
            if (after.phase, after.i, after.ci, after.iteration)
                != (before.phase, before.i, before.ci, before.iteration)
            {
                steps_with_work += 1;
            }
            if !running {
                break;
            }
        }
        assert_eq!(a, batched.status());
        assert_eq!(once.predict(&x), batched.predict(&x));
        let slices = calls + 1;
        // Within 5 %: a slice overruns its budget by up to one sample's work, four budgets
        // together overrun once where four apart overrun four times.
        assert!(
            steps >= slices && steps * 20 <= slices * 21,
            "{steps} steps for {slices} slices"
        );
        assert_eq!(
            steps_with_work,
            steps / STEPS_PER_SLICE,
            "{steps_with_work} of {steps} steps worked"
        );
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
