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
use crate::earth::{earth_rate_ned, transport_rate_ned};
use crate::estimator::{
    Accepted, Declination, DeclinationModel, DynamicMode, Estimate, Estimator, EstimatorStats,
    Frontend, GpsAiding, MeasurementKind, NisTally, RejectReason, initial_attitude, rotate_yaw,
};
use crate::filter_core::{EkfCore, FilterCore, Propagation};
use crate::math::{Quat, Vec3, euler_zyx, quat_from_rotvec, wrap_pi};
use crate::rbf::{RBF_IN, RBF_OUT, RbfNetwork};
use crate::sample::{GpsEpoch, SensorSample};
use crate::ukf::{Manifold, UkfCore, UkfError, UkfHealth};
use nalgebra::{Matrix2, Matrix3, SMatrix, SVector, Vector2, Vector3};

mod adaptive;
mod field;
mod gps;
mod latency;
pub mod params;
mod process;
mod window;

pub use adaptive::AdaptiveScale;
pub use field::{FieldVerdict, MagField};
use gps::{FixRecord, GpsTracker};
pub use latency::LatencyEstimator;
use process::ProcessStep;
use window::{DeltaVBuffer, WindowMeans};

/// Over a gap the rate is assumed to hold to within this fraction of the turn it makes.
const GAP_RATE_PERSISTENCE: f64 = 0.1;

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
        declination: Option<DeclinationModel>,
    ) -> Result<Self, UkfError> {
        let (x0, p0) = initial_state(cfg);
        Ok(Self::with_core(
            variant,
            cfg,
            (calibrator, declination),
            AttitudeUkf::new(x0, p0, &cfg.ukf)?,
        ))
    }
}

impl AttitudeFilter<AttitudeEkf> {
    /// The `ekf` baseline: the same models, linearised.
    pub fn new_ekf(
        cfg: &EstimatorConfig,
        calibrator: Calibrator,
        declination: Option<DeclinationModel>,
    ) -> Self {
        let (x0, p0) = initial_state(cfg);
        Self::with_core(
            Variant::Ekf,
            cfg,
            (calibrator, declination),
            AttitudeEkf::new(x0, p0),
        )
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
    fn with_core(
        variant: Variant,
        cfg: &EstimatorConfig,
        (calibrator, declination): (Calibrator, Option<DeclinationModel>),
        core: C,
    ) -> Self {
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
            declination: Declination::new(cfg, declination),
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
        let step = ProcessStep {
            phi_rad,
            dt_s,
            bias0_rad_s: removed.bias_rad_s,
            scale0: removed.spin_scale,
            spin_axis: self.cfg.switching.roll_axis,
            w_in_ned_rad_s: w_in_ned,
            bias_decay: decay,
            rate_noise_rad_s: rate_noise,
            bias_drive_rad_s: bias_drive,
            scale_drive,
        };
        match self.cfg.process.propagation {
            Propagation::Linearised => {
                let (x_next, f, q) = step.linearised(self.core.state());
                self.core.propagate_linear(x_next, &f, &q);
            }
            Propagation::Unscented => self
                .core
                .predict(&step.noise_sqrt(), |x, w| step.model(x, w)),
        }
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
            mag_disturbed_windows: self.field.disturbed_windows,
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
