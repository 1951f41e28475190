//! The paper's filter: a UKF on X = [q, b_g] (10) with low/high-dynamic process and measurement
//! models, the adaptive scale factor μ and the RBF correction during GPS outages.
//!
//! One struct serves four estimators, which differ only in what they switch on:
//! `ukf` (no adaptation, nothing during an outage), `aukf` (adaptive μ), `aukf-rbf` (adaptive,
//! RBF output in place of K(z − ẑ) during an outage: the paper's method) and `aukf-fallback`
//! (adaptive, accelerometer tilt with inflated noise and frozen bias during an outage).
//!
//! The quaternion has four components but three degrees of freedom, so a 7×7 covariance of
//! [q, b_g] is singular by construction. The covariance is kept on the 6-dimensional tangent
//! space instead (attitude error in body axes, bias error), with sigma points formed as
//! q ⊗ exp(δθ) — the usual way to keep P symmetric positive definite (USQUE, Crassidis–Markley).

use crate::accmag::{mag_level_projection, tilt_from_accel, yaw_from_mag};
use crate::calibration::Calibrator;
use crate::config::EstimatorConfig;
use crate::coning::{ConingIntegrator, GyroSamples};
use crate::earth::{STANDARD_GRAVITY_M_S2, earth_rate_ned, gravity_m_s2, transport_rate_ned};
use crate::estimator::{
    Accepted, Declination, DynamicMode, Estimate, Estimator, EstimatorStats, Frontend, GpsAiding,
    MeasurementKind, NisTally, RejectReason, initial_attitude, rotate_yaw,
};
use crate::filter_core::{EkfCore, FilterCore};
use crate::math::{Quat, Vec3, euler_zyx, quat_from_rotvec, wrap_pi};
use crate::rbf::{RBF_IN, RBF_OUT, RbfNetwork};
use crate::ukf::{Manifold, UkfCore, UkfError, UkfHealth};
use nalgebra::{Matrix2, Matrix3, SMatrix, SVector, Vector2, Vector3};
use shared::{GpsEpoch, SensorSample};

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
type Tangent = SVector<f64, 7>;
type TangentCov = SMatrix<f64, 7, 7>;

/// What was taken out of the rates an increment was formed from.
#[derive(Debug, Clone, Copy)]
struct Removed {
    bias_rad_s: Vec3,
    spin_scale: f64,
}

/// Which of the four UKF-family estimators.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variant {
    /// The same models through an EKF (no adaptation, nothing during an outage).
    Ekf,
    Ukf,
    /// The UKF with the RBF correction during an outage and no adaptation (the paper's Fig. 11
    /// comparison).
    UkfRbf,
    Aukf,
    AukfRbf,
    AukfFallback,
}

impl Variant {
    pub fn name(self) -> &'static str {
        match self {
            Self::Ekf => "ekf",
            Self::Ukf => "ukf",
            Self::UkfRbf => "ukf-rbf",
            Self::Aukf => "aukf",
            Self::AukfRbf => "aukf-rbf",
            Self::AukfFallback => "aukf-fallback",
        }
    }
    fn adaptive(self) -> bool {
        !matches!(self, Self::Ukf | Self::UkfRbf | Self::Ekf)
    }
    fn rbf(self) -> bool {
        matches!(self, Self::UkfRbf | Self::AukfRbf)
    }
}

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
    forgetting: f64,
    mu_min: f64,
    tr_m: Option<f64>,
    mean_nis_dof: f64,
    weight: f64,
    weight_sq: f64,
    /// The last normalised residuals (newest at `next − 1`).
    history: [[f64; 3]; RESIDUAL_HISTORY],
    next: usize,
    corr_num: f64,
    corr_den: f64,
}

const RESIDUAL_HISTORY: usize = 16;

/// Residuals one window apart must be at least this correlated for μ to act.
const MIN_RESIDUAL_CORRELATION: f64 = 0.3;

/// The upper `z`-quantile of χ²(k)/k.
fn chi2_upper_per_dof(k: f64, z: f64) -> f64 {
    shared::stats::chi2_quantile(k, z) / k.max(0.5)
}

/// The standard normal's 99.9 % point.
const Z_GATE: f64 = 3.090;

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

const DV_CAPACITY: usize = 16_384;
/// Over a gap the rate is assumed to hold to within this fraction of the turn it makes.
const GAP_RATE_PERSISTENCE: f64 = 0.1;
const FIX_CAPACITY: usize = 64;

/// Integrated specific force for the high-dynamic measurement: prefix sums
/// S(t) = Σ C(q_int,i) f_i dt in the frame of a gyro-only attitude q_int, so that the specific
/// force over any window, in the current body axes, is C(q_int,now)ᵀ (S(t₁) − S(t₀)). The same
/// for the magnetic field (with the time it was present) and Σ ‖f‖² dt, whose window mean less
/// ‖f̄‖² is the spread of the specific force (motion) within the window.
#[derive(Debug, Clone)]
struct DeltaVBuffer {
    stamps_ns: Vec<u64>,
    sums: Vec<Prefix>,
    head: usize,
    len: usize,
    q_int: Quat,
    sum: Prefix,
    last_f: Option<Vec3>,
}

/// One entry of the prefix sums.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Prefix {
    f_dt: Vec3,
    f2_dt: f64,
    /// Σ ‖f_k − f_{k−1}‖² dt: sample-to-sample changes, which smooth motion hardly makes and
    /// white noise (vibration) makes at twice its variance.
    df2_dt: f64,
    mag_dt: Vec3,
    mag_t: f64,
}

impl Prefix {
    const ZERO: Self = Self {
        f_dt: Vec3::new(0.0, 0.0, 0.0),
        f2_dt: 0.0,
        df2_dt: 0.0,
        mag_dt: Vec3::new(0.0, 0.0, 0.0),
        mag_t: 0.0,
    };
    fn lerp(&self, other: &Self, a: f64) -> Self {
        Self {
            f_dt: self.f_dt + (other.f_dt - self.f_dt) * a,
            f2_dt: self.f2_dt + (other.f2_dt - self.f2_dt) * a,
            df2_dt: self.df2_dt + (other.df2_dt - self.df2_dt) * a,
            mag_dt: self.mag_dt + (other.mag_dt - self.mag_dt) * a,
            mag_t: self.mag_t + (other.mag_t - self.mag_t) * a,
        }
    }
}

/// Means over a window, in the current body axes.
#[derive(Debug, Clone, Copy)]
struct WindowMeans {
    f_body_m_s2: Vec3,
    /// √(mean ‖f‖² − ‖f̄‖²)/√3: the per-axis spread of the specific force, m/s².
    motion_m_s2: f64,
    /// √(mean ‖Δf‖² / 6): the per-axis white noise of the specific force (vibration), m/s².
    noise_m_s2: f64,
    mag_body_ut: Option<Vec3>,
}

impl DeltaVBuffer {
    fn new() -> Self {
        Self {
            stamps_ns: vec![0; DV_CAPACITY],
            sums: vec![Prefix::ZERO; DV_CAPACITY],
            head: 0,
            len: 0,
            q_int: Quat::identity(),
            sum: Prefix::ZERO,
            last_f: None,
        }
    }
    fn clear(&mut self) {
        self.len = 0;
        self.head = 0;
        self.last_f = None;
    }
    fn push(
        &mut self,
        stamp_ns: u64,
        phi_rad: &Vec3,
        f_body_m_s2: &Vec3,
        mag_body_ut: Option<&Vec3>,
        dt_s: f64,
    ) {
        // The sample is the specific force at its own instant: rotate it with the attitude at
        // that instant (at 1080 °/s and 100 Hz half a period is already 5.4°).
        self.q_int *= quat_from_rotvec(phi_rad);
        self.sum.f_dt += self.q_int * (f_body_m_s2 * dt_s);
        self.sum.f2_dt += f_body_m_s2.norm_squared() * dt_s;
        if let Some(last) = self.last_f.replace(*f_body_m_s2) {
            self.sum.df2_dt += (f_body_m_s2 - last).norm_squared() * dt_s;
        }
        if let Some(m) = mag_body_ut {
            self.sum.mag_dt += self.q_int * (m * dt_s);
            self.sum.mag_t += dt_s;
        }
        self.stamps_ns[self.head] = stamp_ns;
        self.sums[self.head] = self.sum;
        self.head = (self.head + 1) % DV_CAPACITY;
        self.len = (self.len + 1).min(DV_CAPACITY);
    }
    fn at(&self, k: usize) -> (u64, Prefix) {
        // k = 0 is the oldest entry.
        let i = (self.head + DV_CAPACITY - self.len + k) % DV_CAPACITY;
        (self.stamps_ns[i], self.sums[i])
    }
    /// The prefix sums at t, linearly interpolated; `None` outside the buffer.
    fn prefix_at(&self, t_ns: u64) -> Option<Prefix> {
        if self.len < 2 {
            return None;
        }
        let (first, _) = self.at(0);
        let (last, last_sum) = self.at(self.len - 1);
        if t_ns < first || t_ns > last {
            return None;
        }
        if t_ns == last {
            return Some(last_sum);
        }
        let (mut lo, mut hi) = (0usize, self.len - 1);
        while hi - lo > 1 {
            let mid = (lo + hi) / 2;
            if self.at(mid).0 <= t_ns {
                lo = mid
            } else {
                hi = mid
            }
        }
        let (t0, s0) = self.at(lo);
        let (t1, s1) = self.at(hi);
        let a = (t_ns - t0) as f64 / (t1 - t0).max(1) as f64;
        Some(s0.lerp(&s1, a))
    }
    /// S(t) of the specific force, linearly interpolated; `None` outside the buffer.
    fn sum_at(&self, t_ns: u64) -> Option<Vec3> {
        self.prefix_at(t_ns).map(|p| p.f_dt)
    }
    /// Means over [t0, t1] in the current body axes; `None` outside the buffer.
    fn means(&self, t0_ns: u64, t1_ns: u64) -> Option<WindowMeans> {
        if t1_ns <= t0_ns {
            return None;
        }
        let (p0, p1) = (self.prefix_at(t0_ns)?, self.prefix_at(t1_ns)?);
        let t_s = (t1_ns - t0_ns) as f64 * 1e-9;
        let to_body = self.q_int.inverse();
        let f_mean = (p1.f_dt - p0.f_dt) / t_s;
        let spread2 = ((p1.f2_dt - p0.f2_dt) / t_s - f_mean.norm_squared()).max(0.0);
        let mag_t = p1.mag_t - p0.mag_t;
        Some(WindowMeans {
            f_body_m_s2: to_body * f_mean,
            motion_m_s2: (spread2 / 3.0).sqrt(),
            noise_m_s2: ((p1.df2_dt - p0.df2_dt) / t_s / 6.0).max(0.0).sqrt(),
            mag_body_ut: (mag_t > 0.5 * t_s).then(|| to_body * ((p1.mag_dt - p0.mag_dt) / mag_t)),
        })
    }
}

#[derive(Debug, Clone, Copy)]
struct FixRecord {
    t_ns: u64,
    vel_ned_m_s: Vec3,
}

/// GPS state: the last fixes, their cadence, the aiding status.
#[derive(Debug, Clone)]
struct GpsTracker {
    fixes: [FixRecord; FIX_CAPACITY],
    head: usize,
    len: usize,
    status: GpsAiding,
    last_fix_stamp_ns: u64,
    epoch_interval_ns: u64,
    /// The mean fix interval (exponentially averaged: arrival jitter does not move it).
    mean_interval_ns: f64,
    lat_rad: f64,
    alt_m: f64,
    vel_ned_m_s: Vec3,
}

impl GpsTracker {
    fn new() -> Self {
        Self {
            fixes: [FixRecord {
                t_ns: 0,
                vel_ned_m_s: Vec3::zeros(),
            }; FIX_CAPACITY],
            head: 0,
            len: 0,
            status: GpsAiding::None,
            last_fix_stamp_ns: 0,
            epoch_interval_ns: 100_000_000,
            mean_interval_ns: 100_000_000.0,
            lat_rad: 0.0,
            alt_m: 0.0,
            vel_ned_m_s: Vec3::zeros(),
        }
    }
    fn push(&mut self, rec: FixRecord) {
        if self.len > 0 {
            let prev = self.fixes[(self.head + FIX_CAPACITY - 1) % FIX_CAPACITY];
            let gap = rec.t_ns.saturating_sub(prev.t_ns);
            if gap > 0 && gap < 2_000_000_000 {
                self.epoch_interval_ns = gap;
                self.mean_interval_ns += 0.1 * (gap as f64 - self.mean_interval_ns);
            }
        }
        self.fixes[self.head] = rec;
        self.head = (self.head + 1) % FIX_CAPACITY;
        self.len = (self.len + 1).min(FIX_CAPACITY);
    }
    fn clear_history(&mut self) {
        self.len = 0;
    }
    /// Fixes per window of `window_s` (at least one), from the mean fix interval: a window is a
    /// count of epochs, so that a fix that arrives a little late spans the same epochs.
    fn epochs_per_window(&self, window_s: f64) -> usize {
        ((window_s * 1e9 / self.mean_interval_ns.max(1.0)).round() as usize)
            .clamp(1, FIX_CAPACITY - 1)
    }
    /// The fix `k` epochs before the newest.
    fn fix_back(&self, k: usize) -> Option<FixRecord> {
        (k < self.len).then(|| self.fixes[(self.head + FIX_CAPACITY - 1 - k) % FIX_CAPACITY])
    }
    fn nav_rate_ned(&self, enabled: bool) -> Vec3 {
        if !enabled || self.status == GpsAiding::None {
            return Vec3::zeros();
        }
        earth_rate_ned(self.lat_rad)
            + transport_rate_ned(self.lat_rad, self.alt_m, &self.vel_ned_m_s)
    }
    fn gravity(&self) -> f64 {
        if self.status == GpsAiding::None {
            STANDARD_GRAVITY_M_S2
        } else {
            gravity_m_s2(self.lat_rad, self.alt_m)
        }
    }
}

const LATENCY_CANDIDATES: usize = 21;

/// Online GPS latency: the norm of the specific force does not depend on attitude, so the GPS
/// velocity derivative can be matched against the IMU over candidate delays without knowing
/// the attitude. Costs are exponentially forgotten squared differences; the best candidate is
/// used once enough epochs with real dynamics have been seen.
#[derive(Debug, Clone, Copy)]
pub struct LatencyEstimator {
    step_ns: u64,
    costs: [f64; LATENCY_CANDIDATES],
    informative_epochs: u32,
    latency_ns: u64,
}

impl LatencyEstimator {
    pub fn new(max_latency_s: f64) -> Self {
        Self {
            step_ns: (max_latency_s.max(0.0) * 1e9 / (LATENCY_CANDIDATES - 1) as f64) as u64,
            costs: [0.0; LATENCY_CANDIDATES],
            informative_epochs: 0,
            latency_ns: 0,
        }
    }

    fn observe(&mut self, dv: &DeltaVBuffer, t1_ns: u64, t0_ns: u64, t_s: f64, z_norm: f64) -> u64 {
        let mut norms = [0.0; LATENCY_CANDIDATES];
        for (k, n) in norms.iter_mut().enumerate() {
            let l = self.step_ns * k as u64;
            match (
                dv.sum_at(t1_ns.saturating_sub(l)),
                dv.sum_at(t0_ns.saturating_sub(l)),
            ) {
                (Some(s1), Some(s0)) => *n = (s1 - s0).norm() / t_s,
                _ => return self.latency_ns,
            }
        }
        let (lo, hi) = norms
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &n| {
                (a.min(n), b.max(n))
            });
        // Only epochs where the candidates differ (the vehicle accelerates) carry information.
        if hi - lo < 0.02 {
            return self.latency_ns;
        }
        for (c, n) in self.costs.iter_mut().zip(norms) {
            *c = 0.98 * *c + (z_norm - n).powi(2);
        }
        self.informative_epochs += 1;
        if self.informative_epochs >= 20 {
            let best = (0..LATENCY_CANDIDATES)
                .min_by(|&a, &b| self.costs[a].total_cmp(&self.costs[b]))
                .unwrap_or(0);
            self.latency_ns = self.step_ns * best as u64;
        }
        self.latency_ns
    }
}

/// The magnetic field the heading is taken from: its norm and dip, learned while they are
/// steady, and the disturbance test (as VQF's magnetic disturbance rejection: a field whose
/// norm or dip is off the learned one, or changes fast, is not used for heading; the heading
/// is held on the gyro; a disturbance that stays unchanged long enough becomes the new field).
#[derive(Debug, Clone, Copy, Default)]
pub struct MagField {
    norm_ut: f64,
    dip_rad: f64,
    known: bool,
    /// The previous window's norm and dip (for the rate test).
    last: Option<(f64, f64)>,
    /// A candidate new field, since when it has been steady, and how far the body has turned
    /// since (rad).
    candidate: Option<(f64, f64, u64, f64)>,
    /// The last window was disturbed.
    pub disturbed: bool,
    /// Windows judged disturbed, since start.
    pub disturbed_windows: u64,
}

/// What the disturbance test says about one window's field.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FieldVerdict {
    /// Not learned yet (converging): use it with the clean-field σ.
    Unlearned,
    /// Clean: use it, σ grown by the deviations (µT, °) within the thresholds.
    Clean { norm_dev_ut: f64, dip_dev_deg: f64 },
    /// Disturbed: hold the heading.
    Disturbed,
}

impl MagField {
    /// Judges one window's field (norm µT, dip rad) at `now_ns`; learns it when clean.
    /// `turned_rad`: how far the body turned during the window (a field fixed to the body
    /// stays steady only while the body does not turn: a new field is accepted only after the
    /// body has turned through it, at `mag_new_field_min_rate_deg_s` on average).
    pub fn judge(
        &mut self,
        cfg: &crate::config::LowDynamicConfig,
        norm_ut: f64,
        dip_rad: f64,
        now_ns: u64,
        learn: bool,
        turned_rad: f64,
    ) -> FieldVerdict {
        let last = self.last.replace((norm_ut, dip_rad));
        if !learn {
            return FieldVerdict::Unlearned;
        }
        if !self.known {
            *self = Self {
                norm_ut,
                dip_rad,
                known: true,
                ..*self
            };
        }
        let th_norm = cfg.mag_norm_threshold * self.norm_ut;
        let th_dip = cfg.mag_dip_threshold_deg.to_radians();
        let dn = norm_ut - self.norm_ut;
        let dd = dip_rad - self.dip_rad;
        let fast = last.is_some_and(|(n, d)| {
            (norm_ut - n).abs() > 0.5 * th_norm || (dip_rad - d).abs() > 0.5 * th_dip
        });
        let disturbed = dn.abs() > th_norm || dd.abs() > th_dip || fast;
        if disturbed {
            self.disturbed_windows += 1;
            // A new field: steady (against the candidate) for `mag_new_field_s`.
            let steady = |c: &(f64, f64, u64, f64)| {
                (norm_ut - c.0).abs() < 0.5 * th_norm && (dip_rad - c.1).abs() < 0.5 * th_dip
            };
            match self.candidate.as_mut() {
                Some(c) if steady(c) && !fast => {
                    c.3 += turned_rad;
                    let since_s = (now_ns.saturating_sub(c.2)) as f64 * 1e-9;
                    if since_s >= cfg.mag_new_field_s
                        && c.3 >= cfg.mag_new_field_min_rate_deg_s.to_radians() * since_s
                    {
                        self.norm_ut = norm_ut;
                        self.dip_rad = dip_rad;
                        self.candidate = None;
                        self.disturbed = false;
                        return FieldVerdict::Clean {
                            norm_dev_ut: 0.0,
                            dip_dev_deg: 0.0,
                        };
                    }
                }
                _ => self.candidate = Some((norm_ut, dip_rad, now_ns, 0.0)),
            }
            self.disturbed = true;
            return FieldVerdict::Disturbed;
        }
        self.candidate = None;
        self.disturbed = false;
        let a = (cfg.window_s / cfg.field_learning_tau_s).min(1.0);
        self.norm_ut += a * dn;
        self.dip_rad += a * dd;
        FieldVerdict::Clean {
            norm_dev_ut: dn.abs(),
            dip_dev_deg: dd.abs().to_degrees(),
        }
    }
}

/// Which measurement an update belongs to (each has its own gate).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Slot {
    Low,
    Mag,
    High,
    Fallback,
}

fn wrapped<const M: usize>(a: &SVector<f64, M>, b: &SVector<f64, M>) -> SVector<f64, M> {
    (a - b).map(wrap_pi)
}

fn plain<const M: usize>(a: &SVector<f64, M>, b: &SVector<f64, M>) -> SVector<f64, M> {
    a - b
}

fn roll_pitch(x: &AttState) -> Vector2<f64> {
    let e = euler_zyx(&x.q_ned_from_body);
    Vector2::new(e.x, e.y)
}

/// The AUKF family (and, with an [`AttitudeEkf`] core, the `ekf` baseline).
pub struct AttitudeFilter<C: FilterCore<AttState, 7, 7> = AttitudeUkf> {
    variant: Variant,
    cfg: EstimatorConfig,
    frontend: Frontend,
    core: C,
    deferred_fix: Option<Accepted>,
    initialised: bool,
    integrator: ConingIntegrator,
    dv: DeltaVBuffer,
    gps: GpsTracker,
    declination: Declination,
    mode: DynamicMode,
    roll_rate_filtered_rad_s: f64,
    last_rate_rad_s: Vec3,
    adaptive_high: AdaptiveScale,
    rbf: RbfNetwork,
    rbf_input_sum: [f64; RBF_IN],
    rbf_input_count: u32,
    last_rbf_training_ns: u64,
    last_outage_aid_ns: u64,
    field: MagField,
    /// How far the body has turned since the field was last judged, rad.
    turned_since_field_rad: f64,
    latency: LatencyEstimator,
    now_ns: u64,
    start_ns: u64,
    prev_gyr_rad_s: Vec3,
    last_low_update_ns: Option<u64>,
    last_yaw_update_ns: Option<u64>,
    estimate: Estimate,
    stats: EstimatorStats,
    nis_tally: NisTally,
    // Derived coefficients.
    gyro_noise_density_rad_s: f64,
    bias_sigma_rad_s: f64,
    enter_high_rad_s: f64,
    exit_high_rad_s: f64,
}

fn deg(v: f64) -> f64 {
    v.to_radians()
}

impl AttitudeFilter<AttitudeUkf> {
    /// A UKF-family estimator (`ukf`, `aukf`, `aukf-rbf`, `aukf-fallback`).
    pub fn new(
        variant: Variant,
        cfg: &EstimatorConfig,
        calibrator: Calibrator,
    ) -> Result<Self, UkfError> {
        let (x0, p0) = initial_state(cfg);
        Ok(Self::with_core(
            variant,
            cfg,
            calibrator,
            AttitudeUkf::new(x0, p0, &cfg.ukf)?,
        ))
    }
}

impl AttitudeFilter<AttitudeEkf> {
    /// The `ekf` baseline: the same models, linearised.
    pub fn new_ekf(cfg: &EstimatorConfig, calibrator: Calibrator) -> Self {
        let (x0, p0) = initial_state(cfg);
        Self::with_core(Variant::Ekf, cfg, calibrator, AttitudeEkf::new(x0, p0))
    }
}

fn initial_state(cfg: &EstimatorConfig) -> (AttState, TangentCov) {
    let p = &cfg.process;
    let p0 = TangentCov::from_diagonal(&Tangent::from_column_slice(&[
        deg(p.initial_yaw_sigma_deg).powi(2),
        deg(p.initial_yaw_sigma_deg).powi(2),
        deg(p.initial_yaw_sigma_deg).powi(2),
        deg(p.initial_bias_sigma_deg_s).powi(2),
        deg(p.initial_bias_sigma_deg_s).powi(2),
        deg(p.initial_bias_sigma_deg_s).powi(2),
        p.initial_spin_scale_sigma.powi(2),
    ]));
    (
        AttState {
            q_ned_from_body: Quat::identity(),
            gyro_bias_rad_s: Vec3::zeros(),
            spin_scale: 0.0,
        },
        p0,
    )
}

impl<C: FilterCore<AttState, 7, 7>> AttitudeFilter<C> {
    fn with_core(variant: Variant, cfg: &EstimatorConfig, calibrator: Calibrator, core: C) -> Self {
        let p = &cfg.process;
        Self {
            variant,
            frontend: Frontend::new(calibrator, cfg),
            core,
            deferred_fix: None,
            initialised: false,
            integrator: ConingIntegrator::new(p.coning, p.subsampling, p.gyro_samples),
            dv: DeltaVBuffer::new(),
            gps: GpsTracker::new(),
            declination: Declination::new(cfg),
            mode: DynamicMode::Low,
            roll_rate_filtered_rad_s: 0.0,
            last_rate_rad_s: Vec3::zeros(),
            adaptive_high: AdaptiveScale::new(
                cfg.adaptive.residual_forgetting,
                cfg.adaptive.mu_min,
            ),
            rbf: RbfNetwork::new(&cfg.rbf),
            rbf_input_sum: [0.0; RBF_IN],
            rbf_input_count: 0,
            last_rbf_training_ns: 0,
            last_outage_aid_ns: 0,
            field: MagField::default(),
            turned_since_field_rad: 0.0,
            latency: LatencyEstimator::new(cfg.high_dynamic.max_gps_latency_s),
            now_ns: 0,
            start_ns: 0,
            prev_gyr_rad_s: Vec3::zeros(),
            last_low_update_ns: None,
            last_yaw_update_ns: None,
            estimate: Estimate::default(),
            stats: EstimatorStats::default(),
            nis_tally: NisTally::default(),
            gyro_noise_density_rad_s: deg(p.gyro_noise_density_deg_s_sqrt_hz),
            bias_sigma_rad_s: deg(p.gyro_bias_sigma_deg_s),
            enter_high_rad_s: deg(cfg.switching.enter_high_deg_s),
            exit_high_rad_s: deg(cfg.switching.exit_high_deg_s),
            cfg: cfg.clone(),
        }
    }

    /// The UKF core's numerical health counters.
    pub fn health(&self) -> UkfHealth {
        self.core.health()
    }

    fn update_mode(&mut self, s: &Accepted) {
        let rate = s.gyr_body_rad_s[self.cfg.switching.roll_axis].abs();
        let a = s.dt_s / (self.cfg.switching.rate_filter_tau_s + s.dt_s);
        self.roll_rate_filtered_rad_s += a * (rate - self.roll_rate_filtered_rad_s);
        let next = match self.mode {
            DynamicMode::Low if self.roll_rate_filtered_rad_s > self.enter_high_rad_s => {
                DynamicMode::High
            }
            DynamicMode::High if self.roll_rate_filtered_rad_s < self.exit_high_rad_s => {
                DynamicMode::Low
            }
            m => m,
        };
        if next != self.mode {
            self.stats.mode_switches += 1;
            self.mode = next;
        }
    }

    fn update_gps(&mut self, s: &Accepted) {
        match &s.gps {
            Some(GpsEpoch::Fix(fix)) => {
                if let Some(change) = self.declination.on_fix(fix) {
                    let x = *self.core.state();
                    self.core.set_state(AttState {
                        q_ned_from_body: rotate_yaw(&x.q_ned_from_body, change),
                        ..x
                    });
                }
                if self.gps.status == GpsAiding::Outage {
                    // Velocity differences must not span the outage.
                    self.gps.clear_history();
                }
                self.gps.status = GpsAiding::Normal;
                self.gps.last_fix_stamp_ns = s.stamp_ns;
                self.gps.lat_rad = fix.lat_deg.to_radians();
                self.gps.alt_m = fix.alt_m;
                self.gps.vel_ned_m_s = Vec3::from(fix.vel_ned_m_s);
            }
            Some(GpsEpoch::NoFix) => {
                if self.gps.status == GpsAiding::Normal {
                    self.begin_outage(s.stamp_ns);
                }
            }
            None => {
                let timeout_ns = (self.cfg.high_dynamic.gps_timeout_s * 1e9) as u64;
                if self.gps.status == GpsAiding::Normal
                    && s.stamp_ns - self.gps.last_fix_stamp_ns > timeout_ns
                {
                    self.begin_outage(s.stamp_ns);
                }
            }
        }
    }

    fn begin_outage(&mut self, stamp_ns: u64) {
        self.gps.status = GpsAiding::Outage;
        self.stats.gps_outages += 1;
        self.last_outage_aid_ns = stamp_ns;
        self.rbf_input_sum = [0.0; RBF_IN];
        self.rbf_input_count = 0;
    }

    /// Time update: (12)–(14) in the low-dynamic mode (single-sample quaternion update,
    /// exact for a constant rate), (15)–(22) in the high-dynamic mode.
    /// `phi_rad` is the rotation increment from rates already corrected by `removed` (bias and
    /// spin-axis scale of the estimate when they were formed).
    fn predict(&mut self, phi_rad: Vec3, dt_s: f64, rate_rad_s: &Vec3, removed: &Removed) {
        if dt_s <= 0.0 {
            return;
        }
        let w_in_ned = self
            .gps
            .nav_rate_ned(self.cfg.process.earth_and_transport_rate);
        let tau = self.cfg.process.gyro_bias_tau_s;
        let decay = (-dt_s / tau).exp();
        // Gauss–Markov driving noise, plus the scale-factor share of a change of rate.
        let d_rate = (rate_rad_s - self.last_rate_rad_s).norm();
        self.last_rate_rad_s = *rate_rad_s;
        let sf = self.cfg.process.gyro_scale_uncertainty * d_rate;
        let bias_drive = (self.bias_sigma_rad_s.powi(2) * (1.0 - decay * decay) + sf * sf).sqrt();
        let rate_noise = self.gyro_noise_density_rad_s / dt_s.sqrt();
        let scale_drive = self.cfg.process.spin_scale_random_walk_per_sqrt_s * dt_s.sqrt();
        let q_sqrt = TangentCov::from_diagonal(&Tangent::from_column_slice(&[
            rate_noise,
            rate_noise,
            rate_noise,
            bias_drive,
            bias_drive,
            bias_drive,
            scale_drive,
        ]));
        let axis = self.cfg.switching.roll_axis;
        let (b0, s0) = (removed.bias_rad_s, removed.spin_scale);
        self.core.predict(&q_sqrt, |x, w| {
            let n_g = Vec3::new(w[0], w[1], w[2]);
            // (14): ω_nb = ω_ib − b − C_n^b ω_in, the spin axis divided by (1 + s).
            let mut phi = phi_rad - (x.gyro_bias_rad_s - b0 + n_g) * dt_s;
            phi[axis] -= (x.spin_scale - s0) * phi_rad[axis];
            let phi = phi - x.q_ned_from_body.inverse() * (w_in_ned * dt_s);
            AttState {
                q_ned_from_body: x.q_ned_from_body * quat_from_rotvec(&phi),
                gyro_bias_rad_s: x.gyro_bias_rad_s * decay + Vec3::new(w[3], w[4], w[5]),
                spin_scale: x.spin_scale + w[6],
            }
        });
    }

    fn record_innovation<const M: usize>(
        &mut self,
        kind: MeasurementKind,
        inn: &crate::ukf::Innovation<M, 7>,
    ) {
        self.estimate.measurement = kind;
        self.estimate.mu = inn.mu;
        self.estimate.nis = inn.nis;
        self.nis_tally.add(kind, inn.nis, M as u8);
        self.estimate.dof = M as u8;
        self.estimate.nis_dof = inn.nis / M as f64;
        self.estimate.residual = [0.0; 3];
        self.estimate.residual_var = [0.0; 3];
        for i in 0..M.min(3) {
            self.estimate.residual[i] = inn.residual[i];
            self.estimate.residual_var[i] = inn.covariance[(i, i)];
        }
    }

    /// One measurement update through the core, with the slot's adaptive scale factor;
    /// records the innovation. Returns the correction applied.
    ///
    /// Outliers are down-weighted, not dropped: an update whose NIS exceeds the slot's gate is
    /// made again with R scaled by NIS / gate (so that it would sit on the gate) and no
    /// adaptation — a Huber-like bound on what one measurement can do, which neither lets a
    /// wrong measurement through whole nor ignores a real change for ever. The NIS reported is
    /// the first one (the consistency statistic).
    #[allow(clippy::too_many_arguments)]
    fn update_with<const M: usize>(
        &mut self,
        slot: Slot,
        kind: MeasurementKind,
        z: &SVector<f64, M>,
        r: &SMatrix<f64, M, M>,
        nis_r_scale: f64,
        mut h: impl FnMut(&AttState) -> SVector<f64, M>,
        residual: fn(&SVector<f64, M>, &SVector<f64, M>) -> SVector<f64, M>,
        mask: Option<&Tangent>,
    ) -> Option<Tangent> {
        let gate = match slot {
            Slot::Low | Slot::Mag | Slot::Fallback => self.cfg.low_dynamic.nis_gate,
            Slot::High => self.cfg.high_dynamic.nis_gate,
        };
        // "Model disturbance usually exists in the first stage of AUKF … μ_k is approximately
        // set to 1" (Section 3.2): no adaptation while the filter converges from its start.
        let adaptive = self.variant.adaptive() && !self.converging();
        // μ only where an excess of the innovation can be a model error: the GPS specific force
        // (the paper's high-dynamic measurement). The accelerometer's tilt and the
        // magnetometer's heading are wrong exactly when the body accelerates or the field is
        // disturbed — adapting to their innovations would trust them most when they are worst
        // (a magnet near the sensor: 38° of heading error on a shared trial).
        let scale = match slot {
            Slot::High => Some(&mut self.adaptive_high),
            Slot::Low | Slot::Mag | Slot::Fallback => None,
        };
        // Bounded: 1/μ never inflates the attitude σ beyond `max_attitude_sigma_deg` (an
        // inflation compounds over updates; past a few degrees the sigma points leave the
        // region where the models are near linear and the filter diverges).
        let p = self.core.covariance();
        let att_var_max = p[(0, 0)].max(p[(1, 1)]).max(p[(2, 2)]);
        // Residuals of windows that share no epoch.
        let lag = (1.0 / nis_r_scale.max(1e-3)).round() as usize;
        let mu_floor =
            (att_var_max / deg(self.cfg.adaptive.max_attitude_sigma_deg).powi(2)).clamp(0.0, 1.0);
        let result = self.core.update(
            z,
            r,
            nis_r_scale,
            gate,
            &mut h,
            residual,
            |nis, pzz, r, e| match scale {
                Some(a) if adaptive => a.mu(lag, nis, pzz, r, e).max(mu_floor),
                _ => 1.0,
            },
            mask,
        );
        let result = match result {
            Err(UkfError::Outlier(nis)) => {
                self.stats.outliers_rejected += 1;
                let r_scaled = r * (nis / gate);
                self.core
                    .update(
                        z,
                        &r_scaled,
                        nis_r_scale,
                        f64::INFINITY,
                        &mut h,
                        residual,
                        |_, _, _, _| 1.0,
                        mask,
                    )
                    .map(|inn| crate::ukf::Innovation { nis, ..inn })
            }
            other => other,
        };
        match result {
            Ok(inn) => {
                self.record_innovation(kind, &inn);
                Some(inn.correction)
            }
            Err(_) => None,
        }
    }

    /// The low-dynamic window: `window_s`, a quarter of it while converging.
    fn low_window_ns(&self) -> u64 {
        let w = self.cfg.low_dynamic.window_s;
        let w = if self.converging() { 0.25 * w } else { w };
        (w * 1e9) as u64
    }

    /// The low-dynamic (and fallback) updates: one per window (non-overlapping windows, so
    /// that their errors are independent); the window's start, when one is due.
    fn low_update_due(&mut self, s: &Accepted) -> Option<u64> {
        let period_ns = self.low_window_ns();
        match self.last_low_update_ns {
            Some(t) if s.stamp_ns.saturating_sub(t) + period_ns / 20 < period_ns => None,
            last => {
                self.last_low_update_ns = Some(s.stamp_ns);
                // After a pause (GPS aiding, the high-dynamic mode) the window is the last one.
                let t0 = s.stamp_ns.saturating_sub(period_ns);
                Some(last.map_or(t0, |t| t.max(t0)))
            }
        }
    }

    /// Means over [t0, now] in the current body axes (rotation compensated by the gyro, so a
    /// spinning body averages correctly); the sample itself before the buffer is filled.
    fn window_means(&self, s: &Accepted, t0_ns: u64) -> WindowMeans {
        let t0 = t0_ns.max(self.dv_first_ns());
        self.dv.means(t0, s.stamp_ns).unwrap_or(WindowMeans {
            f_body_m_s2: s.acc_body_m_s2,
            motion_m_s2: 0.0,
            noise_m_s2: 0.0,
            mag_body_ut: s.mag_body_ut,
        })
    }

    fn dv_first_ns(&self) -> u64 {
        if self.dv.len == 0 {
            u64::MAX
        } else {
            self.dv.at(0).0
        }
    }

    /// Tilt from a window's mean specific force (5) and its σ: the calibration residual, the
    /// motion within the window (the mean of a linear acceleration that varies within the
    /// window is what is left of it), and |‖f̄‖ − g|.
    fn tilt_measurement(&self, w: &WindowMeans) -> (f64, f64, f64) {
        let lc = self.cfg.low_dynamic;
        let g = self.gps.gravity();
        let (roll_m, pitch_m) = tilt_from_accel(&w.f_body_m_s2);
        let sigma_tilt = deg(lc.tilt_sigma_deg)
            .hypot(lc.tilt_sigma_per_motion * w.motion_m_s2 / g)
            .hypot(deg(lc.tilt_sigma_per_accel_deg) * (w.f_body_m_s2.norm() - g).abs());
        (roll_m, pitch_m, sigma_tilt)
    }

    /// Judges the window's field; the heading σ from it when it may be used.
    fn field_yaw_sigma(&mut self, m_body_ut: &Vec3, now_ns: u64) -> Option<f64> {
        let lc = self.cfg.low_dynamic;
        let norm = m_body_ut.norm();
        if !norm.is_finite() || norm <= 0.0 {
            return None;
        }
        // The dip from the filter's own attitude (gyro-propagated, smooth), not from one
        // window's accelerometer.
        let m_ned = self.core.state().q_ned_from_body * m_body_ut;
        let dip = (m_ned.z / norm).clamp(-1.0, 1.0).asin();
        let learn = !self.converging();
        let turned = std::mem::take(&mut self.turned_since_field_rad);
        match self.field.judge(&lc, norm, dip, now_ns, learn, turned) {
            FieldVerdict::Unlearned => Some(deg(lc.yaw_sigma_deg)),
            FieldVerdict::Clean {
                norm_dev_ut,
                dip_dev_deg,
            } => Some(
                deg(lc.yaw_sigma_deg)
                    .hypot(deg(lc.yaw_sigma_per_field_ut_deg) * norm_dev_ut)
                    .hypot(deg(lc.yaw_sigma_per_dip_deg) * dip_dev_deg),
            ),
            FieldVerdict::Disturbed => None,
        }
    }

    /// (23): roll/pitch from (5), yaw from (8)–(9), once per window from its mean specific
    /// force and field, as two updates: tilt (2 dof), then yaw (1 dof) tilt-compensated with
    /// the filter's attitude — the accelerometer's tilt moves the heading by tan(dip) times its
    /// error (×2.4 at 67° dip), so it must not compensate the heading while the body
    /// accelerates. No yaw while the field is disturbed (heading held on the gyro).
    fn accmag_update(&mut self, s: &Accepted, t0_ns: u64) {
        let w = self.window_means(s, t0_ns);
        let (roll_m, pitch_m, sigma_tilt) = self.tilt_measurement(&w);
        let cos_p = pitch_m.cos().abs().max(0.1);
        let z = Vector2::new(roll_m, pitch_m);
        let r = Matrix2::from_diagonal(&Vector2::new(
            (sigma_tilt / cos_p).powi(2),
            sigma_tilt.powi(2),
        ));
        self.update_with(
            Slot::Low,
            MeasurementKind::Tilt,
            &z,
            &r,
            1.0,
            roll_pitch,
            wrapped,
            None,
        );
        if let Some(m) = w.mag_body_ut {
            self.mag_yaw_from(&m, s.stamp_ns);
        }
    }

    /// Yaw from the magnetometer, (8)–(9), from the window's mean field, tilt-compensated with
    /// the filter's own roll and pitch (the accelerometer's are corrupted by vehicle
    /// acceleration when GPS is aiding). Nothing while the field is disturbed.
    fn mag_yaw_update(&mut self, s: &Accepted, t0_ns: u64) {
        if let Some(m) = self.window_means(s, t0_ns).mag_body_ut {
            self.mag_yaw_from(&m, s.stamp_ns);
        }
    }

    fn mag_yaw_from(&mut self, m: &Vec3, now_ns: u64) {
        let m = *m;
        // The field is judged every window (a disturbance is caught at once); the heading is
        // updated once per `yaw_interval_s`: its errors (hard and soft iron residuals, nearby
        // iron) change only as the body turns, so updates closer together would count the
        // same error again.
        let Some(sigma_mag) = self.field_yaw_sigma(&m, now_ns) else {
            return;
        };
        let interval_ns = (self.cfg.low_dynamic.yaw_interval_s * 1e9) as u64;
        if !self.converging()
            && self
                .last_yaw_update_ns
                .is_some_and(|t| now_ns.saturating_sub(t) + interval_ns / 20 < interval_ns)
        {
            return;
        }
        self.last_yaw_update_ns = Some(now_ns);
        let e = euler_zyx(&self.core.state().q_ned_from_body);
        let yaw_m = yaw_from_mag(&m, e.x, e.y, self.declination.rad);
        let norm = m.norm();
        let dip = (mag_level_projection(&m, e.x, e.y).z / norm.max(1e-9))
            .clamp(-1.0, 1.0)
            .asin();
        // The heading is tilt-compensated with the filter's own tilt: its uncertainty enters
        // the heading with the factor tan(dip) (a tilt error δ moves the level field by δ·B_z).
        let c = self
            .core
            .state()
            .q_ned_from_body
            .to_rotation_matrix()
            .into_inner();
        let p_nav = c * self.core.covariance().fixed_view::<3, 3>(0, 0) * c.transpose();
        let tilt_var = 0.5 * (p_nav[(0, 0)] + p_nav[(1, 1)]);
        let k = dip.tan().abs().min(3.0);
        let sigma_yaw = (sigma_mag * sigma_mag + k * k * tilt_var).sqrt();
        let cos_p = e.y.cos().abs().max(0.1);
        let z = SVector::<f64, 1>::new(yaw_m);
        let r = SMatrix::<f64, 1, 1>::new((sigma_yaw / cos_p).powi(2));
        self.update_with(
            Slot::Mag,
            MeasurementKind::MagYaw,
            &z,
            &r,
            1.0,
            |x| SVector::<f64, 1>::new(euler_zyx(&x.q_ned_from_body).z),
            wrapped,
            None,
        );
    }

    /// Within `initial_convergence_s` of the first sample.
    fn converging(&self) -> bool {
        (self.now_ns.saturating_sub(self.start_ns)) as f64 * 1e-9
            < self.cfg.low_dynamic.initial_convergence_s
    }

    /// (24)–(26): Z = F^n = V̇^n + (2ω_ie + ω_en) × V^n − g^n from the GPS velocity over a
    /// window; h(X) = C_b^n f^b with f^b the IMU specific force over the same window, carried to
    /// the current body axes by the gyro. Returns the correction applied (for RBF training).
    fn specific_force_update(&mut self, s: &Accepted) -> Option<Tangent> {
        let hc = self.cfg.high_dynamic;
        let fix = s.gps_fix()?;
        let v1 = Vec3::from(fix.vel_ned_m_s);
        // Fix records hold arrival stamps; both ends of the window shift by the latency.
        let epochs = self.gps.epochs_per_window(hc.velocity_window_s);
        let prev = self.gps.fix_back(epochs)?;
        let t_s = (s.stamp_ns - prev.t_ns) as f64 * 1e-9;
        if !(0.5 * hc.velocity_window_s..=1.5 * hc.velocity_window_s).contains(&t_s) {
            return None;
        }
        let v_mid = (v1 + prev.vel_ned_m_s) * 0.5;
        let w_ie = earth_rate_ned(self.gps.lat_rad);
        let w_en = transport_rate_ned(self.gps.lat_rad, self.gps.alt_m, &v_mid);
        let g_ned = Vec3::new(0.0, 0.0, self.gps.gravity());
        let z = (v1 - prev.vel_ned_m_s) / t_s + (2.0 * w_ie + w_en).cross(&v_mid) - g_ned;
        let latency_ns = match hc.gps_latency_s {
            Some(l) => (l * 1e9) as u64,
            None => self
                .latency
                .observe(&self.dv, s.stamp_ns, prev.t_ns, t_s, z.norm()),
        };
        let means = self.dv.means(
            prev.t_ns.saturating_sub(latency_ns),
            s.stamp_ns.saturating_sub(latency_ns),
        )?;
        let f_body_mean = means.f_body_m_s2;
        // R of one window: the GPS velocity noise of its two ends, the rest of the specific
        // force's error, and the IMU's own white noise (vibration) over √samples.
        let samples = (t_s / s.dt_s.max(1e-6)).max(1.0);
        let var = 2.0 * hc.gps_velocity_sigma_m_s.powi(2) / (t_s * t_s)
            + hc.specific_force_sigma_m_s2.powi(2)
            + means.noise_m_s2.powi(2) / samples;
        // One update per epoch over the last `epochs` epochs: consecutive windows share all but
        // one epoch, so each counts 1/`epochs` of its information (R × epochs in the gain). The
        // NIS uses R itself: the innovation's real predicted covariance.
        let overlap = epochs as f64;
        let r = Matrix3::from_diagonal(&Vector3::new(var, var, var)) * overlap;
        self.update_with(
            Slot::High,
            MeasurementKind::SpecificForce,
            &z,
            &r,
            1.0 / overlap,
            |x| x.q_ned_from_body * f_body_mean,
            plain,
            None,
        )
    }

    fn rbf_input_mean(&self) -> [f64; RBF_IN] {
        let mut x = self.rbf_input_sum;
        let n = self.rbf_input_count.max(1) as f64;
        for v in x.iter_mut() {
            *v /= n;
        }
        x
    }

    fn accumulate_rbf_input(&mut self, s: &Accepted) {
        let m = s.mag_body_ut.unwrap_or_else(Vec3::zeros);
        let x = [
            s.gyr_body_rad_s.x,
            s.gyr_body_rad_s.y,
            s.gyr_body_rad_s.z,
            s.acc_body_m_s2.x,
            s.acc_body_m_s2.y,
            s.acc_body_m_s2.z,
            m.x,
            m.y,
            m.z,
        ];
        for (acc, v) in self.rbf_input_sum.iter_mut().zip(x) {
            *acc += v;
        }
        self.rbf_input_count += 1;
    }

    fn train_rbf(&mut self, s: &Accepted, correction: &Tangent) {
        let input = self.rbf_input_mean();
        let mut target = [0.0; RBF_OUT];
        // Attitude and bias (the scale is not the RBF's to correct).
        target.copy_from_slice(&correction.as_slice()[..RBF_OUT]);
        self.rbf.window.push(&input, &target);
        let interval_ns = (self.cfg.rbf.train_interval_s * 1e9) as u64;
        if s.stamp_ns.saturating_sub(self.last_rbf_training_ns) >= interval_ns
            && self.rbf.window.len() >= self.cfg.rbf.min_samples
            && self.rbf.start_training(s.stamp_ns)
        {
            // Carried on a bounded slice per step (`advance_rbf_training`).
            self.last_rbf_training_ns = s.stamp_ns;
        } else {
            // (62) between trainings.
            self.rbf.online_update(&input, &target);
        }
    }

    /// A bounded slice of a running RBF training (no step pays for a whole one).
    fn advance_rbf_training(&mut self) {
        let before = self.rbf.status().trainings;
        self.rbf.advance(crate::rbf::TRAINING_BUDGET_PER_STEP);
        if self.rbf.status().trainings > before {
            self.stats.rbf_trainings += 1;
        }
    }

    /// During a GPS outage in the high-dynamic mode, once per GPS epoch interval.
    fn outage_aid(&mut self, s: &Accepted) {
        match self.variant {
            Variant::AukfRbf | Variant::UkfRbf => {
                if s.stamp_ns.saturating_sub(self.last_outage_aid_ns) >= self.gps.epoch_interval_ns
                {
                    let input = self.rbf_input_mean();
                    let dx = self.rbf.predict(&input);
                    if dx.iter().any(|v| *v != 0.0) {
                        // (56): the RBF output replaces K(z − ẑ).
                        let mut d = Tangent::zeros();
                        d.as_mut_slice()[..RBF_OUT].copy_from_slice(&dx);
                        self.core.apply_correction(&d);
                        self.stats.rbf_corrections += 1;
                        self.estimate.measurement = MeasurementKind::RbfCorrection;
                    }
                    self.last_outage_aid_ns = s.stamp_ns;
                    self.rbf_input_sum = [0.0; RBF_IN];
                    self.rbf_input_count = 0;
                }
            }
            Variant::AukfFallback => {
                // Attitude-only fallback: accelerometer tilt with inflated noise, bias frozen.
                let Some(t0) = self.low_update_due(s) else {
                    return;
                };
                let f = self.window_means(s, t0).f_body_m_s2;
                let (roll_m, pitch_m) = tilt_from_accel(&f);
                let sigma = deg(self.cfg.fallback.tilt_sigma_deg);
                let cos_p = pitch_m.cos().abs().max(0.1);
                let z = Vector2::new(roll_m, pitch_m);
                let r =
                    Matrix2::from_diagonal(&Vector2::new((sigma / cos_p).powi(2), sigma * sigma));
                let mask = Tangent::from_column_slice(&[1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0]);
                self.update_with(
                    Slot::Fallback,
                    MeasurementKind::TiltFallback,
                    &z,
                    &r,
                    1.0,
                    roll_pitch,
                    wrapped,
                    Some(&mask),
                );
            }
            Variant::Ekf | Variant::Ukf | Variant::Aukf => {}
        }
    }

    /// Over a gap of `gap_s`: the attitude coasts at the last bias-compensated rate; P grows by
    /// the gyro's noise and bias over the gap and by `GAP_RATE_PERSISTENCE` of the turn.
    fn coast_over_gap(&mut self, gap_s: f64) {
        let x = *self.core.state();
        let turn = self.corrected_rate(&self.prev_gyr_rad_s, &x) * gap_s;
        let att = (self.gyro_noise_density_rad_s.powi(2) * gap_s
            + (self.bias_sigma_rad_s * gap_s).powi(2)
            + (GAP_RATE_PERSISTENCE * turn.norm()).powi(2))
        .min(std::f64::consts::PI.powi(2));
        self.core.set_state(AttState {
            q_ned_from_body: x.q_ned_from_body * quat_from_rotvec(&turn),
            ..x
        });
        self.core
            .inflate(&TangentCov::from_diagonal(&Tangent::from_column_slice(&[
                att, att, att, 0.0, 0.0, 0.0, 0.0,
            ])));
    }

    /// A rate with the estimate's bias and spin-axis scale removed.
    fn corrected_rate(&self, w_raw: &Vec3, x: &AttState) -> Vec3 {
        let mut w = w_raw - x.gyro_bias_rad_s;
        let axis = self.cfg.switching.roll_axis;
        w[axis] /= 1.0 + x.spin_scale;
        w
    }

    fn initialise(&mut self, s: &Accepted) {
        if let Some(fix) = s.gps_fix() {
            self.declination.on_fix(fix);
        }
        let q0 = initial_attitude(s, self.declination.rad);
        self.core.set_state(AttState {
            q_ned_from_body: q0,
            gyro_bias_rad_s: Vec3::zeros(),
            spin_scale: 0.0,
        });
        // Initial covariance: tilt and yaw σ in NED, carried into the body axes of q0.
        let p = &self.cfg.process;
        let c = q0.to_rotation_matrix().into_inner();
        let p_nav = Matrix3::from_diagonal(&Vector3::new(
            deg(p.initial_tilt_sigma_deg).powi(2),
            deg(p.initial_tilt_sigma_deg).powi(2),
            deg(p.initial_yaw_sigma_deg).powi(2),
        ));
        let p_att = c.transpose() * p_nav * c;
        let mut p0 = *self.core.covariance();
        p0.fixed_view_mut::<3, 3>(0, 0).copy_from(&p_att);
        self.core.set_covariance(p0);
        self.initialised = true;
        self.start_ns = s.stamp_ns;
        self.last_rate_rad_s = s.gyr_body_rad_s;
        self.prev_gyr_rad_s = s.gyr_body_rad_s;
    }

    fn estimate_is_finite(&self) -> bool {
        let e = &self.estimate;
        let q = e.q_ned_from_body.quaternion();
        [q.w, q.i, q.j, q.k].iter().all(|v| v.is_finite())
            && e.gyro_bias_rad_s.iter().all(|v| v.is_finite())
            && e.p_diag.iter().all(|v| v.is_finite())
            && self.core.covariance().iter().all(|v| v.is_finite())
    }

    fn fill_estimate(&mut self, stamp_ns: u64, pending: Option<(Vec3, f64)>) {
        let x = *self.core.state();
        let mut q = x.q_ned_from_body;
        if let Some((phi, _dt)) = pending {
            // Bias-compensated already.
            q *= quat_from_rotvec(&phi);
        }
        let e = &mut self.estimate;
        e.stamp_ns = stamp_ns;
        e.set_attitude(q);
        e.gyro_bias_rad_s = x.gyro_bias_rad_s;
        let p = self.core.covariance();
        for i in 0..6 {
            e.p_diag[i] = p[(i, i)];
        }
        e.spin_scale = x.spin_scale;
        e.set_attitude_sigma(&p.fixed_view::<3, 3>(0, 0).into_owned());
        e.mag_disturbed = self.field.disturbed;
        e.mode = self.mode;
        e.gps = self.gps.status;
        e.rbf = self.rbf.status();
    }
}

impl<C: FilterCore<AttState, 7, 7> + Send> AttitudeFilter<C> {
    /// One sample; see [`Estimator::step`] (which guards it).
    fn step_unguarded(&mut self, sample: &SensorSample) -> Result<(), RejectReason> {
        let s = match self.frontend.accept(sample) {
            Ok(s) => s,
            Err(RejectReason::Gap) => {
                // Not integrated over: coast the attitude at the last bias-compensated rate,
                // grow P by what the gap's length and that rate leave unknown (gyro noise, the
                // bias, a rate that does not hold: `GAP_RATE_PERSISTENCE` of the turn), and
                // restart the histories.
                self.integrator.reset();
                self.dv.clear();
                self.gps.clear_history();
                if self.initialised {
                    self.coast_over_gap(self.frontend.last_gap_s);
                }
                return Err(RejectReason::Gap);
            }
            Err(e) => return Err(e),
        };
        if !self.initialised {
            self.initialise(&s);
            self.update_gps(&s);
            self.integrator.push(&s.gyr_body_rad_s, 0.0);
            self.fill_estimate(s.stamp_ns, None);
            return Ok(());
        }
        self.now_ns = s.stamp_ns;
        self.estimate.measurement = MeasurementKind::None;
        self.update_gps(&s);
        self.update_mode(&s);
        self.accumulate_rbf_input(&s);
        let dt = s.dt_s;
        // The integrators see bias-compensated rates (the coning term of biased increments is
        // wrong by b × φ); the filter then removes only its bias correction since.
        let x = *self.core.state();
        let removed = Removed {
            bias_rad_s: x.gyro_bias_rad_s,
            spin_scale: x.spin_scale,
        };
        let w_raw = s.gyr_body_rad_s;
        let w = self.corrected_rate(&w_raw, &x);
        let increment = self.integrator.push(&w, dt);
        self.turned_since_field_rad += w.norm() * dt;
        // (12)–(13) low-dynamic: one rotation per sample, no coning term, the rate taken at the
        // middle of the period (trapezoid).
        let single = match self.cfg.process.gyro_samples {
            GyroSamples::Instantaneous => {
                (w + self.corrected_rate(&self.prev_gyr_rad_s, &x)) * (0.5 * dt)
            }
            GyroSamples::IntervalAverage => w * dt,
        };
        let mut pending = None;
        // The rotation over this sample's period, for the specific-force buffer: the best the
        // integrator has (its per-sample increment, or the single-sample rule).
        let mut phi_sample = single;
        match (self.mode, increment) {
            (DynamicMode::Low, _) => self.predict(single, dt, &w_raw, &removed),
            (DynamicMode::High, Some(inc)) => {
                if inc.dt_s == dt {
                    phi_sample = inc.phi_rad;
                }
                self.predict(inc.phi_rad, inc.dt_s, &w_raw, &removed)
            }
            (DynamicMode::High, None) => {
                pending = self.integrator.partial().map(|p| (p.phi_rad, p.dt_s));
            }
        }
        if self.mode == DynamicMode::Low
            && let Some(inc) = increment
            && inc.dt_s == dt
        {
            phi_sample = inc.phi_rad;
        }
        self.dv.push(
            s.stamp_ns,
            &phi_sample,
            &s.acc_body_m_s2,
            s.mag_body_ut.as_ref(),
            dt,
        );
        if let Some(fix) = s.gps_fix() {
            self.gps.push(FixRecord {
                t_ns: s.stamp_ns,
                vel_ned_m_s: Vec3::from(fix.vel_ned_m_s),
            });
        }
        if pending.is_none() {
            // A fix that arrived between two whole updates (consecutive-samples) is used at the
            // next one; its window is still aligned to its own time.
            let fix_sample = if s.gps_fix().is_some() {
                Some(s)
            } else {
                self.deferred_fix.take()
            };
            match (self.mode, self.gps.status) {
                (DynamicMode::Low, GpsAiding::None | GpsAiding::Outage)
                | (DynamicMode::High, GpsAiding::None) => {
                    if let Some(t0) = self.low_update_due(&s) {
                        self.accmag_update(&s, t0);
                    }
                }
                (_, GpsAiding::Normal) => {
                    // With GPS, tilt comes from (24)–(26) in both modes: the accelerometer alone
                    // cannot tell gravity from the vehicle's acceleration. The magnetometer still
                    // gives yaw in the low-dynamic mode (and in the high one when configured).
                    if (self.mode == DynamicMode::Low || self.cfg.high_dynamic.use_magnetometer)
                        && let Some(t0) = self.low_update_due(&s)
                    {
                        self.mag_yaw_update(&s, t0);
                    }
                    if let Some(fs) = fix_sample
                        && let Some(dx) = self.specific_force_update(&fs)
                    {
                        // The RBF learns the correction of one epoch from the samples of that
                        // epoch.
                        if self.variant.rbf() {
                            self.train_rbf(&fs, &dx);
                        }
                        self.rbf_input_sum = [0.0; RBF_IN];
                        self.rbf_input_count = 0;
                    }
                }
                (DynamicMode::High, GpsAiding::Outage) => self.outage_aid(&s),
            }
        } else if s.gps_fix().is_some() {
            self.deferred_fix = Some(s);
        }
        self.advance_rbf_training();
        self.prev_gyr_rad_s = w_raw;
        self.fill_estimate(s.stamp_ns, pending);
        Ok(())
    }
}

impl<C: FilterCore<AttState, 7, 7> + Send> Estimator for AttitudeFilter<C> {
    fn name(&self) -> &'static str {
        self.variant.name()
    }

    /// Guarded: a step that left the state non-finite (which no accepted sample should do)
    /// is undone — state, covariance and estimate as before it — and counted.
    fn step(&mut self, sample: &SensorSample) -> Result<&Estimate, RejectReason> {
        let state = *self.core.state();
        let covariance = *self.core.covariance();
        let estimate = self.estimate;
        self.step_unguarded(sample)?;
        if !self.estimate_is_finite() {
            self.core.set_state(state);
            self.core.set_covariance(covariance);
            self.estimate = estimate;
            self.stats.numeric_failures += 1;
            return Err(RejectReason::NumericFailure);
        }
        Ok(&self.estimate)
    }

    fn estimate(&self) -> &Estimate {
        &self.estimate
    }

    fn nis_tally(&self) -> Option<NisTally> {
        Some(self.nis_tally)
    }

    fn stats(&self) -> EstimatorStats {
        let h = self.core.health();
        EstimatorStats {
            cholesky_repairs: h.cholesky_repairs,
            covariance_resets: h.covariance_resets,
            skipped_updates: h.skipped_updates,
            ..merge(self.frontend.stats, self.stats)
        }
    }
}

/// Input counters from the front end, the rest from the filter.
pub fn merge(input: EstimatorStats, filter: EstimatorStats) -> EstimatorStats {
    EstimatorStats {
        accepted: input.accepted,
        rejected_non_finite: input.rejected_non_finite,
        rejected_time: input.rejected_time,
        rejected_gap: input.rejected_gap,
        rejected_implausible: input.rejected_implausible,
        ..filter
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
