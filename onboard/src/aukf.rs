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
    MeasurementKind, RejectReason, initial_attitude, rotate_yaw,
};
use crate::filter_core::{EkfCore, FilterCore};
use crate::math::{Quat, Vec3, euler_zyx, quat_from_rotvec, wrap_pi};
use crate::rbf::{RBF_IN, RBF_OUT, RbfNetwork};
use crate::ukf::{Manifold, UkfCore, UkfError, UkfHealth};
use nalgebra::{Matrix2, Matrix3, SMatrix, SVector, Vector2, Vector3};
use shared::{GpsEpoch, SensorSample};

/// X = [q, b_g] (10).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttState {
    pub q_ned_from_body: Quat,
    pub gyro_bias_rad_s: Vec3,
}

impl Manifold<6> for AttState {
    fn boxplus(&self, d: &SVector<f64, 6>) -> Self {
        Self {
            q_ned_from_body: self.q_ned_from_body * quat_from_rotvec(&Vec3::new(d[0], d[1], d[2])),
            gyro_bias_rad_s: self.gyro_bias_rad_s + Vec3::new(d[3], d[4], d[5]),
        }
    }
    fn boxminus(&self, origin: &Self) -> SVector<f64, 6> {
        let dq = (origin.q_ned_from_body.inverse() * self.q_ned_from_body).scaled_axis();
        let db = self.gyro_bias_rad_s - origin.gyro_bias_rad_s;
        SVector::<f64, 6>::new(dq.x, dq.y, dq.z, db.x, db.y, db.z)
    }
}

/// 6 tangent states, 6 process noises (gyro white noise, bias driving noise), 12 augmented,
/// 25 sigma points.
pub type AttitudeUkf = UkfCore<AttState, 6, 6, 12, 25>;
/// The same models linearised: the `ekf` baseline.
pub type AttitudeEkf = EkfCore<AttState, 6, 6>;

/// Which of the four UKF-family estimators.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variant {
    /// The same models through an EKF (no adaptation, nothing during an outage).
    Ekf,
    Ukf,
    Aukf,
    AukfRbf,
    AukfFallback,
}

impl Variant {
    pub fn name(self) -> &'static str {
        match self {
            Self::Ekf => "ekf",
            Self::Ukf => "ukf",
            Self::Aukf => "aukf",
            Self::AukfRbf => "aukf-rbf",
            Self::AukfFallback => "aukf-fallback",
        }
    }
    fn adaptive(self) -> bool {
        !matches!(self, Self::Ukf | Self::Ekf)
    }
}

/// The adaptive scale factor μ_k of (41)–(55): μ₀ = tr N_k / tr M_k with N_k the predicted
/// innovation covariance and M_k the residual covariance ε εᵀ (42), averaged with a forgetting
/// factor; μ_k = min(1, μ₀), bounded below. μ < 1 inflates the predicted covariance by 1/μ in
/// (48)–(52), giving new measurements more weight when residuals outgrow their prediction.
#[derive(Debug, Clone, Copy)]
pub struct AdaptiveScale {
    forgetting: f64,
    mu_min: f64,
    tr_m: Option<f64>,
}

impl AdaptiveScale {
    pub fn new(forgetting: f64, mu_min: f64) -> Self {
        Self {
            forgetting,
            mu_min,
            tr_m: None,
        }
    }

    pub fn mu<const M: usize>(
        &mut self,
        pzz: &SMatrix<f64, M, M>,
        r: &SMatrix<f64, M, M>,
        eps: &SVector<f64, M>,
    ) -> f64 {
        let tr_n = (pzz + r).trace();
        let e2 = eps.norm_squared();
        let tr_m = match self.tr_m {
            None => e2,
            Some(prev) => self.forgetting * prev + (1.0 - self.forgetting) * e2,
        };
        self.tr_m = Some(tr_m);
        if tr_m <= 0.0 || !tr_m.is_finite() {
            return 1.0;
        }
        (tr_n / tr_m).clamp(self.mu_min, 1.0)
    }
}

const DV_CAPACITY: usize = 16_384;
const FIX_CAPACITY: usize = 64;

/// Integrated specific force for the high-dynamic measurement: prefix sums
/// S(t) = Σ C(q_int,i) f_i dt in the frame of a gyro-only attitude q_int, so that the specific
/// force over any window, in the current body axes, is C(q_int,now)ᵀ (S(t₁) − S(t₀)).
#[derive(Debug, Clone)]
struct DeltaVBuffer {
    stamps_ns: Vec<u64>,
    sums: Vec<Vec3>,
    head: usize,
    len: usize,
    q_int: Quat,
    sum: Vec3,
}

impl DeltaVBuffer {
    fn new() -> Self {
        Self {
            stamps_ns: vec![0; DV_CAPACITY],
            sums: vec![Vec3::zeros(); DV_CAPACITY],
            head: 0,
            len: 0,
            q_int: Quat::identity(),
            sum: Vec3::zeros(),
        }
    }
    fn clear(&mut self) {
        self.len = 0;
        self.head = 0;
    }
    fn push(&mut self, stamp_ns: u64, phi_rad: &Vec3, f_body_m_s2: &Vec3, dt_s: f64) {
        // The sample is the specific force at its own instant: rotate it with the attitude at
        // that instant (at 1080 °/s and 100 Hz half a period is already 5.4°).
        self.q_int *= quat_from_rotvec(phi_rad);
        self.sum += self.q_int * (f_body_m_s2 * dt_s);
        self.stamps_ns[self.head] = stamp_ns;
        self.sums[self.head] = self.sum;
        self.head = (self.head + 1) % DV_CAPACITY;
        self.len = (self.len + 1).min(DV_CAPACITY);
    }
    fn at(&self, k: usize) -> (u64, Vec3) {
        // k = 0 is the oldest entry.
        let i = (self.head + DV_CAPACITY - self.len + k) % DV_CAPACITY;
        (self.stamps_ns[i], self.sums[i])
    }
    /// S(t), linearly interpolated; `None` outside the buffer.
    fn sum_at(&self, t_ns: u64) -> Option<Vec3> {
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
        Some(s0 + (s1 - s0) * a)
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
            }
        }
        self.fixes[self.head] = rec;
        self.head = (self.head + 1) % FIX_CAPACITY;
        self.len = (self.len + 1).min(FIX_CAPACITY);
    }
    fn clear_history(&mut self) {
        self.len = 0;
    }
    /// The fix nearest to `t_ns` (not the newest).
    fn nearest_before_newest(&self, t_ns: u64) -> Option<FixRecord> {
        (1..self.len)
            .map(|k| self.fixes[(self.head + FIX_CAPACITY - 1 - k) % FIX_CAPACITY])
            .min_by_key(|f| f.t_ns.abs_diff(t_ns))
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

/// Learned magnetic field norm and dip, for disturbance detection.
#[derive(Debug, Clone, Copy, Default)]
struct FieldReference {
    norm_ut: f64,
    dip_rad: f64,
    known: bool,
}

/// Which measurement an update belongs to (each has its own gate).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Slot {
    Low,
    Mag,
    High,
    Fallback,
}

/// The outlier gate of one measurement: an update whose NIS exceeds the gate is skipped, but
/// only for `max_reject_s`; then updates are forced through (the residual is taken to be a real
/// change the filter must follow) until one passes the gate again.
#[derive(Debug, Clone, Copy, Default)]
struct Gate {
    rejecting_since_ns: Option<u64>,
    forcing: bool,
}

impl Gate {
    fn threshold(&self, base: f64) -> f64 {
        if self.forcing || base <= 0.0 {
            f64::INFINITY
        } else {
            base
        }
    }
    fn accepted(&mut self, nis: f64, base: f64) {
        if !self.forcing || nis < base {
            self.forcing = false;
            self.rejecting_since_ns = None;
        }
    }
    fn rejected(&mut self, now_ns: u64, max_reject_s: f64) {
        let since = *self.rejecting_since_ns.get_or_insert(now_ns);
        if (now_ns - since) as f64 * 1e-9 > max_reject_s {
            self.forcing = true;
        }
    }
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
pub struct AttitudeFilter<C: FilterCore<AttState, 6, 6> = AttitudeUkf> {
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
    adaptive_low: AdaptiveScale,
    adaptive_high: AdaptiveScale,
    adaptive_fallback: AdaptiveScale,
    rbf: RbfNetwork,
    rbf_input_sum: [f64; RBF_IN],
    rbf_input_count: u32,
    last_rbf_training_ns: u64,
    last_outage_aid_ns: u64,
    field: FieldReference,
    gates: [Gate; 4],
    latency: LatencyEstimator,
    now_ns: u64,
    start_ns: u64,
    prev_gyr_rad_s: Vec3,
    last_low_update_ns: Option<u64>,
    estimate: Estimate,
    stats: EstimatorStats,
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

fn initial_state(cfg: &EstimatorConfig) -> (AttState, SMatrix<f64, 6, 6>) {
    let p = &cfg.process;
    let p0 = SMatrix::<f64, 6, 6>::from_diagonal(&SVector::<f64, 6>::new(
        deg(p.initial_yaw_sigma_deg).powi(2),
        deg(p.initial_yaw_sigma_deg).powi(2),
        deg(p.initial_yaw_sigma_deg).powi(2),
        deg(p.initial_bias_sigma_deg_s).powi(2),
        deg(p.initial_bias_sigma_deg_s).powi(2),
        deg(p.initial_bias_sigma_deg_s).powi(2),
    ));
    (
        AttState {
            q_ned_from_body: Quat::identity(),
            gyro_bias_rad_s: Vec3::zeros(),
        },
        p0,
    )
}

impl<C: FilterCore<AttState, 6, 6>> AttitudeFilter<C> {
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
            adaptive_low: AdaptiveScale::new(cfg.adaptive.residual_forgetting, cfg.adaptive.mu_min),
            adaptive_high: AdaptiveScale::new(
                cfg.adaptive.residual_forgetting,
                cfg.adaptive.mu_min,
            ),
            adaptive_fallback: AdaptiveScale::new(
                cfg.adaptive.residual_forgetting,
                cfg.adaptive.mu_min,
            ),
            rbf: RbfNetwork::new(&cfg.rbf),
            rbf_input_sum: [0.0; RBF_IN],
            rbf_input_count: 0,
            last_rbf_training_ns: 0,
            last_outage_aid_ns: 0,
            field: FieldReference::default(),
            gates: [Gate::default(); 4],
            latency: LatencyEstimator::new(cfg.high_dynamic.max_gps_latency_s),
            now_ns: 0,
            start_ns: 0,
            prev_gyr_rad_s: Vec3::zeros(),
            last_low_update_ns: None,
            estimate: Estimate::default(),
            stats: EstimatorStats::default(),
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
    fn predict(&mut self, phi_rad: Vec3, dt_s: f64, rate_rad_s: &Vec3) {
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
        let q_sqrt = SMatrix::<f64, 6, 6>::from_diagonal(&SVector::<f64, 6>::new(
            rate_noise, rate_noise, rate_noise, bias_drive, bias_drive, bias_drive,
        ));
        self.core.predict(&q_sqrt, |x, w| {
            let n_g = Vec3::new(w[0], w[1], w[2]);
            // (14): ω_nb = ω_ib − b − C_n^b ω_in.
            let phi = phi_rad
                - (x.gyro_bias_rad_s + n_g) * dt_s
                - x.q_ned_from_body.inverse() * (w_in_ned * dt_s);
            AttState {
                q_ned_from_body: x.q_ned_from_body * quat_from_rotvec(&phi),
                gyro_bias_rad_s: x.gyro_bias_rad_s * decay + Vec3::new(w[3], w[4], w[5]),
            }
        });
    }

    fn record_innovation<const M: usize>(
        &mut self,
        kind: MeasurementKind,
        inn: &crate::ukf::Innovation<M, 6>,
    ) {
        self.estimate.measurement = kind;
        self.estimate.mu = inn.mu;
        self.estimate.nis = inn.nis;
        self.estimate.residual = [0.0; 3];
        self.estimate.residual_var = [0.0; 3];
        for i in 0..M.min(3) {
            self.estimate.residual[i] = inn.residual[i];
            self.estimate.residual_var[i] = inn.covariance[(i, i)];
        }
    }

    /// One measurement update through the core, with the slot's outlier gate and adaptive
    /// scale factor; records the innovation. Returns the correction applied.
    #[allow(clippy::too_many_arguments)]
    fn update_with<const M: usize>(
        &mut self,
        slot: Slot,
        kind: MeasurementKind,
        z: &SVector<f64, M>,
        r: &SMatrix<f64, M, M>,
        h: impl FnMut(&AttState) -> SVector<f64, M>,
        residual: fn(&SVector<f64, M>, &SVector<f64, M>) -> SVector<f64, M>,
        mask: Option<&SVector<f64, 6>>,
    ) -> Option<SVector<f64, 6>> {
        let base_gate = match slot {
            Slot::Low | Slot::Mag | Slot::Fallback => self.cfg.low_dynamic.nis_gate,
            Slot::High => self.cfg.high_dynamic.nis_gate,
        };
        let max_reject_s = self.cfg.low_dynamic.max_reject_s;
        // "Model disturbance usually exists in the first stage of AUKF … μ_k is approximately
        // set to 1" (Section 3.2): no adaptation while the filter converges from its start.
        let adaptive = self.variant.adaptive() && !self.converging();
        let (gate, scale) = match slot {
            Slot::Low => (&mut self.gates[0], Some(&mut self.adaptive_low)),
            Slot::Mag => (&mut self.gates[1], None),
            Slot::High => (&mut self.gates[2], Some(&mut self.adaptive_high)),
            Slot::Fallback => (&mut self.gates[3], Some(&mut self.adaptive_fallback)),
        };
        let threshold = gate.threshold(base_gate);
        let result = self.core.update(
            z,
            r,
            threshold,
            h,
            residual,
            |pzz, r, e| match scale {
                Some(a) if adaptive => a.mu(pzz, r, e),
                _ => 1.0,
            },
            mask,
        );
        match result {
            Ok(inn) => {
                gate.accepted(inn.nis, base_gate);
                self.record_innovation(kind, &inn);
                Some(inn.correction)
            }
            Err(UkfError::Outlier(nis)) => {
                gate.rejected(self.now_ns, max_reject_s);
                self.stats.outliers_rejected += 1;
                self.estimate.measurement = MeasurementKind::Rejected;
                self.estimate.nis = nis;
                None
            }
            Err(_) => None,
        }
    }

    /// The low-dynamic (and fallback) updates run at `low_dynamic.update_rate_hz`.
    fn low_update_due(&mut self, s: &Accepted) -> bool {
        let period_ns = (1e9 / self.cfg.low_dynamic.update_rate_hz) as u64;
        match self.last_low_update_ns {
            Some(t) if s.stamp_ns.saturating_sub(t) + period_ns / 20 < period_ns => false,
            _ => {
                self.last_low_update_ns = Some(s.stamp_ns);
                true
            }
        }
    }

    /// Mean specific force over the last `window_s`, in the current body axes (rotation
    /// compensated by the gyro, so a spinning body averages correctly); the sample itself
    /// before the window is filled.
    fn mean_specific_force(&self, s: &Accepted, window_s: f64) -> Vec3 {
        let t0 = s.stamp_ns.saturating_sub((window_s * 1e9) as u64);
        match (self.dv.sum_at(s.stamp_ns), self.dv.sum_at(t0)) {
            (Some(s1), Some(s0)) if s.stamp_ns > t0 => {
                self.dv.q_int.inverse() * (s1 - s0) / ((s.stamp_ns - t0) as f64 * 1e-9)
            }
            _ => s.acc_body_m_s2,
        }
    }

    /// (23): roll/pitch from (5), yaw from (8)–(9), at `update_rate_hz` with the accelerometer
    /// averaged over `accel_window_s` (motion accelerations are strongly correlated in time;
    /// per-sample updates would count the same error hundreds of times). R grows with the
    /// evidence of linear acceleration and magnetic disturbance, and near ±90° pitch where roll
    /// and yaw are ill-conditioned.
    fn accmag_update(&mut self, s: &Accepted) {
        let lc = self.cfg.low_dynamic;
        let f = self.mean_specific_force(s, lc.accel_window_s);
        let g = self.gps.gravity();
        let (roll_m, pitch_m) = tilt_from_accel(&f);
        let accel_dev = (f.norm() - g)
            .abs()
            .max((s.acc_body_m_s2.norm() - g).abs() * 0.5);
        // Errors correlated over τ count once per τ, not once per update.
        let tilt_factor = self.correlation_factor(lc.tilt_correlation_s);
        let sigma_tilt = deg(lc.tilt_sigma_deg).hypot(deg(lc.tilt_sigma_per_accel_deg) * accel_dev)
            * tilt_factor;
        let cos_p = pitch_m.cos().abs().max(0.1);
        match s.mag_body_ut {
            Some(m) => {
                let yaw_m = yaw_from_mag(&m, roll_m, pitch_m, self.declination.rad);
                let norm = m.norm();
                let dip = (mag_level_projection(&m, roll_m, pitch_m).z / norm.max(1e-9))
                    .clamp(-1.0, 1.0)
                    .asin();
                let sigma_yaw = self
                    .field_yaw_sigma(norm, dip, lc.update_rate_hz)
                    .unwrap_or(std::f64::consts::PI)
                    / cos_p;
                let z = Vector3::new(roll_m, pitch_m, yaw_m);
                let r = Matrix3::from_diagonal(&Vector3::new(
                    (sigma_tilt / cos_p).powi(2),
                    sigma_tilt.powi(2),
                    sigma_yaw.powi(2),
                ));
                self.update_with(
                    Slot::Low,
                    MeasurementKind::AccMag,
                    &z,
                    &r,
                    |x| euler_zyx(&x.q_ned_from_body),
                    wrapped,
                    None,
                );
            }
            None => {
                let z = Vector2::new(roll_m, pitch_m);
                let r = Matrix2::from_diagonal(&Vector2::new(
                    (sigma_tilt / cos_p).powi(2),
                    sigma_tilt.powi(2),
                ));
                self.update_with(
                    Slot::Low,
                    MeasurementKind::AccMag,
                    &z,
                    &r,
                    roll_pitch,
                    wrapped,
                    None,
                );
            }
        }
    }

    /// Yaw from the magnetometer, (8)–(9), tilt-compensated with the filter's own roll and
    /// pitch (the accelerometer's are corrupted by vehicle acceleration when GPS is aiding).
    fn mag_yaw_update(&mut self, s: &Accepted) {
        let Some(m) = s.mag_body_ut else { return };
        let e = euler_zyx(&self.core.state().q_ned_from_body);
        let yaw_m = yaw_from_mag(&m, e.x, e.y, self.declination.rad);
        let norm = m.norm();
        let dip = (mag_level_projection(&m, e.x, e.y).z / norm.max(1e-9))
            .clamp(-1.0, 1.0)
            .asin();
        let Some(sigma_mag) = self.field_yaw_sigma(norm, dip, self.cfg.low_dynamic.update_rate_hz)
        else {
            return;
        };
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
            MeasurementKind::AccMag,
            &z,
            &r,
            |x| SVector::<f64, 1>::new(euler_zyx(&x.q_ned_from_body).z),
            wrapped,
            None,
        );
    }

    /// The yaw σ for a magnetometer sample (rad), after learning the field; grows with the
    /// deviation of the field norm and dip from their learned values.
    /// How much a measurement error correlated over `tau_s` is inflated per update: √(rate·τ)
    /// (it counts once per τ), except while the filter converges from its initial attitude,
    /// where the initial error dwarfs the correlated one.
    fn correlation_factor(&self, tau_s: f64) -> f64 {
        if self.converging() {
            1.0
        } else {
            (self.cfg.low_dynamic.update_rate_hz * tau_s)
                .max(1.0)
                .sqrt()
        }
    }

    /// Within `initial_convergence_s` of the first sample.
    fn converging(&self) -> bool {
        (self.now_ns.saturating_sub(self.start_ns)) as f64 * 1e-9
            < self.cfg.low_dynamic.initial_convergence_s
    }

    fn field_yaw_sigma(&mut self, norm_ut: f64, dip_rad: f64, update_rate_hz: f64) -> Option<f64> {
        let lc = self.cfg.low_dynamic;
        if !norm_ut.is_finite() || norm_ut <= 0.0 {
            return None;
        }
        if self.converging() {
            // The dip needs a converged tilt: learn the field only afterwards.
            return Some(deg(lc.yaw_sigma_deg));
        }
        if !self.field.known {
            self.field = FieldReference {
                norm_ut,
                dip_rad,
                known: true,
            };
        }
        let dn = (norm_ut - self.field.norm_ut).abs();
        let dd = (dip_rad - self.field.dip_rad).abs().to_degrees();
        if dn < 0.1 * self.field.norm_ut && dd < 5.0 {
            let a = 1.0 / (lc.field_learning_tau_s * update_rate_hz + 1.0);
            self.field.norm_ut += a * (norm_ut - self.field.norm_ut);
            self.field.dip_rad += a * (dip_rad - self.field.dip_rad);
        }
        // Magnetometer heading errors (calibration residuals, nearby iron) are correlated over
        // `yaw_correlation_s`: they count once per correlation time.
        let factor = self.correlation_factor(self.cfg.low_dynamic.yaw_correlation_s);
        Some(
            deg(lc.yaw_sigma_deg)
                .hypot(deg(lc.yaw_sigma_per_field_ut_deg) * dn)
                .hypot(deg(lc.yaw_sigma_per_dip_deg) * dd)
                * factor,
        )
    }

    /// (24)–(26): Z = F^n = V̇^n + (2ω_ie + ω_en) × V^n − g^n from the GPS velocity over a
    /// window; h(X) = C_b^n f^b with f^b the IMU specific force over the same window, carried to
    /// the current body axes by the gyro. Returns the correction applied (for RBF training).
    fn specific_force_update(&mut self, s: &Accepted) -> Option<SVector<f64, 6>> {
        let hc = self.cfg.high_dynamic;
        let fix = s.gps_fix()?;
        let v1 = Vec3::from(fix.vel_ned_m_s);
        let window_ns = (hc.velocity_window_s * 1e9) as u64;
        // Fix records hold arrival stamps; both ends of the window shift by the latency.
        let prev = self
            .gps
            .nearest_before_newest(s.stamp_ns.saturating_sub(window_ns))?;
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
        let s1 = self.dv.sum_at(s.stamp_ns.saturating_sub(latency_ns))?;
        let s0 = self.dv.sum_at(prev.t_ns.saturating_sub(latency_ns))?;
        let f_body_mean = self.dv.q_int.inverse() * (s1 - s0) / t_s;
        // Windows overlap (one per epoch), so their errors are correlated: weight accordingly.
        let overlap = (t_s * 1e9 / self.gps.epoch_interval_ns.max(1) as f64).max(1.0);
        let var = 2.0 * hc.gps_velocity_sigma_m_s.powi(2) / (t_s * t_s) * overlap
            + hc.specific_force_sigma_m_s2.powi(2);
        let r = Matrix3::from_diagonal(&Vector3::new(var, var, var));
        self.update_with(
            Slot::High,
            MeasurementKind::SpecificForce,
            &z,
            &r,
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

    fn train_rbf(&mut self, s: &Accepted, correction: &SVector<f64, 6>) {
        let input = self.rbf_input_mean();
        let mut target = [0.0; RBF_OUT];
        target.copy_from_slice(correction.as_slice());
        self.rbf.window.push(&input, &target);
        let interval_ns = (self.cfg.rbf.train_interval_s * 1e9) as u64;
        if s.stamp_ns.saturating_sub(self.last_rbf_training_ns) >= interval_ns
            && self.rbf.window.len() >= self.cfg.rbf.min_samples
        {
            let status = self.rbf.train(s.stamp_ns);
            if status.trained {
                self.stats.rbf_trainings += 1;
            }
            self.last_rbf_training_ns = s.stamp_ns;
        } else {
            // (62) between trainings.
            self.rbf.online_update(&input, &target);
        }
    }

    /// During a GPS outage in the high-dynamic mode, once per GPS epoch interval.
    fn outage_aid(&mut self, s: &Accepted) {
        match self.variant {
            Variant::AukfRbf => {
                if s.stamp_ns.saturating_sub(self.last_outage_aid_ns) >= self.gps.epoch_interval_ns
                {
                    let input = self.rbf_input_mean();
                    let dx = self.rbf.predict(&input);
                    if dx.iter().any(|v| *v != 0.0) {
                        // (56): the RBF output replaces K(z − ẑ).
                        self.core
                            .apply_correction(&SVector::<f64, 6>::from_column_slice(&dx));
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
                if !self.low_update_due(s) {
                    return;
                }
                let f = self.mean_specific_force(s, self.cfg.low_dynamic.accel_window_s);
                let (roll_m, pitch_m) = tilt_from_accel(&f);
                let sigma = deg(self.cfg.fallback.tilt_sigma_deg);
                let cos_p = pitch_m.cos().abs().max(0.1);
                let z = Vector2::new(roll_m, pitch_m);
                let r =
                    Matrix2::from_diagonal(&Vector2::new((sigma / cos_p).powi(2), sigma * sigma));
                let mask = SVector::<f64, 6>::new(1.0, 1.0, 1.0, 0.0, 0.0, 0.0);
                self.update_with(
                    Slot::Fallback,
                    MeasurementKind::TiltFallback,
                    &z,
                    &r,
                    roll_pitch,
                    wrapped,
                    Some(&mask),
                );
            }
            Variant::Ekf | Variant::Ukf | Variant::Aukf => {}
        }
    }

    fn initialise(&mut self, s: &Accepted) {
        if let Some(fix) = s.gps_fix() {
            self.declination.on_fix(fix);
        }
        let q0 = initial_attitude(s, self.declination.rad);
        self.core.set_state(AttState {
            q_ned_from_body: q0,
            gyro_bias_rad_s: Vec3::zeros(),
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
        if let Some((phi, dt)) = pending {
            q *= quat_from_rotvec(&(phi - x.gyro_bias_rad_s * dt));
        }
        let e = &mut self.estimate;
        e.stamp_ns = stamp_ns;
        e.set_attitude(q);
        e.gyro_bias_rad_s = x.gyro_bias_rad_s;
        for i in 0..6 {
            e.p_diag[i] = self.core.covariance()[(i, i)];
        }
        e.mode = self.mode;
        e.gps = self.gps.status;
        e.rbf = self.rbf.status();
    }
}

impl<C: FilterCore<AttState, 6, 6> + Send> AttitudeFilter<C> {
    /// One sample; see [`Estimator::step`] (which guards it).
    fn step_unguarded(&mut self, sample: &SensorSample) -> Result<(), RejectReason> {
        let s = match self.frontend.accept(sample) {
            Ok(s) => s,
            Err(RejectReason::Gap) => {
                // Not integrated over: grow P as the gap would have, and restart the histories.
                self.integrator.reset();
                self.dv.clear();
                self.gps.clear_history();
                let gap_s = self.cfg.input.max_gap_s;
                let att = (self.gyro_noise_density_rad_s.powi(2) * gap_s).max(deg(1.0).powi(2));
                self.core.inflate(&SMatrix::<f64, 6, 6>::from_diagonal(
                    &SVector::<f64, 6>::new(att, att, att, 0.0, 0.0, 0.0),
                ));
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
        let w = s.gyr_body_rad_s;
        let increment = self.integrator.push(&w, dt);
        let bias = self.core.state().gyro_bias_rad_s;
        // (12)–(13) low-dynamic: one rotation per sample, no coning term, the rate taken at the
        // middle of the period (trapezoid).
        let single = match self.cfg.process.gyro_samples {
            GyroSamples::Instantaneous => (w + self.prev_gyr_rad_s) * (0.5 * dt),
            GyroSamples::IntervalAverage => w * dt,
        };
        let mut pending = None;
        // The rotation over this sample's period, for the specific-force buffer: the best the
        // integrator has (its per-sample increment, or the single-sample rule).
        let mut phi_sample = single;
        match (self.mode, increment) {
            (DynamicMode::Low, _) => self.predict(single, dt, &w),
            (DynamicMode::High, Some(inc)) => {
                if inc.dt_s == dt {
                    phi_sample = inc.phi_rad;
                }
                self.predict(inc.phi_rad, inc.dt_s, &w)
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
        self.dv
            .push(s.stamp_ns, &(phi_sample - bias * dt), &s.acc_body_m_s2, dt);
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
                    if self.low_update_due(&s) {
                        self.accmag_update(&s);
                    }
                }
                (_, GpsAiding::Normal) => {
                    // With GPS, tilt comes from (24)–(26) in both modes: the accelerometer alone
                    // cannot tell gravity from the vehicle's acceleration. The magnetometer still
                    // gives yaw in the low-dynamic mode (and in the high one when configured).
                    if (self.mode == DynamicMode::Low || self.cfg.high_dynamic.use_magnetometer)
                        && self.low_update_due(&s)
                    {
                        self.mag_yaw_update(&s);
                    }
                    if let Some(fs) = fix_sample {
                        if let Some(dx) = self.specific_force_update(&fs)
                            && self.variant == Variant::AukfRbf
                        {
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
        self.prev_gyr_rad_s = w;
        self.fill_estimate(s.stamp_ns, pending);
        Ok(())
    }
}

impl<C: FilterCore<AttState, 6, 6> + Send> Estimator for AttitudeFilter<C> {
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
