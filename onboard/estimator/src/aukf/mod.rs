//! The paper's filter: a UKF on X = [q, b_g] (10) with low/high-dynamic process and measurement
//! models, the adaptive scale factor μ and the RBF correction during GPS outages.
//!
//! One struct serves four estimators, which differ only in what they switch on:
//! `ukf` (no adaptation, nothing during an outage), `aukf` (adaptive μ), `aukf-rbf` (adaptive,
//! RBF output in place of K(z − ẑ) during an outage: the paper's method) and `aukf-fallback`
//! (adaptive, accelerometer tilt with inflated noise and frozen bias during an outage).
//!
//! Laid out as PX4's EKF2: `control.rs` decides what a sample is due (mode, GPS state, which
//! window or epoch), each `fuse/*.rs` builds its measurement (z, R, h, kind), `fuse/mod.rs`
//! puts it through the core with its gate (`gate.rs`) and adaptation (`adaptive.rs`);
//! `process.rs` is the time update, `params.rs` the sections of the configuration, `state.rs`
//! the state on its manifold.
//!
//! The quaternion has four components but three degrees of freedom, so a covariance of its
//! components is singular by construction. The covariance is kept on the 10-dimensional
//! tangent space instead (attitude error in body axes, gyro-bias error, spin-scale error,
//! accelerometer-bias error), with sigma points formed as
//! q ⊗ exp(δθ) — the usual way to keep P symmetric positive definite (USQUE, Crassidis–Markley).

use crate::calibration::Calibrator;
use crate::config::EstimatorConfig;
use crate::coning::{ConingIntegrator, SampleKind};
use crate::estimator::{
    Accepted, Declination, DeclinationModel, DynamicMode, Estimate, Estimator, EstimatorStats,
    Frontend, MeasurementKind, NisTally, RejectReason, initial_attitude,
};
use crate::filter_core::{FilterCore, Propagation};
use crate::math::{Quat, Vec3, quat_from_rotvec};
use crate::rbf::{RBF_IN, RbfNetwork};
use crate::sample::SensorSample;
use crate::ukf::{UkfError, UkfHealth};
use nalgebra::{Matrix3, Vector3};

mod adaptive;
mod control;
mod field;
mod fuse;
mod gate;
mod gps;
mod hard_iron;
mod latency;
mod mag_delay;
mod mag_offset;
pub mod params;
mod process;
mod state;
mod tilt_lowpass;
mod window;

pub use adaptive::AdaptiveScale;
pub use field::{FieldVerdict, MagField};
use gps::GpsTracker;
pub use latency::LatencyEstimator;
use process::ProcessStep;
pub use state::{AttState, AttitudeEkf, AttitudeUkf, NX};
pub(crate) use state::{Tangent, TangentCov};
use tilt_lowpass::{TauRule, TiltLowpass};
use window::DeltaVBuffer;

/// Over a gap the rate is assumed to hold to within this fraction of the turn it makes.
const GAP_RATE_PERSISTENCE: f64 = 0.1;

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

/// The AUKF family (and, with an [`AttitudeEkf`] core, the `ekf` baseline).
pub struct AttitudeFilter<C: FilterCore<AttState, NX, NX> = AttitudeUkf> {
    variant: Variant,
    cfg: EstimatorConfig,
    frontend: Frontend,
    core: C,
    deferred_fix: Option<Accepted>,
    initialised: bool,
    integrator: ConingIntegrator,
    dv: DeltaVBuffer,
    /// The specific force low-passed in body axes for the tilt (`tilt_lowpass_tau_s`).
    tilt_lp: TiltLowpass,
    gps: GpsTracker,
    declination: Declination,
    mode: DynamicMode,
    roll_rate_filtered_rad_s: f64,
    last_rate_rad_s: Vec3,
    adaptive_high: AdaptiveScale,
    /// μ of the course updates (their residuals are not the specific force's).
    adaptive_course: AdaptiveScale,
    rbf: RbfNetwork,
    rbf_input_sum: [f64; RBF_IN],
    rbf_input_count: u32,
    last_rbf_training_ns: u64,
    last_outage_aid_ns: u64,
    field: MagField,
    /// How far the body has turned since the field was last judged, rad.
    turned_since_field_rad: f64,
    /// How far the body has turned since the last magnetometer heading update (the sum of the
    /// judged windows' turns), rad.
    turned_since_yaw_rad: f64,
    latency: LatencyEstimator,
    now_ns: u64,
    start_ns: u64,
    prev_gyr_rad_s: Vec3,
    last_low_update_ns: Option<u64>,
    last_yaw_update_ns: Option<u64>,
    last_course_update_ns: Option<u64>,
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
    let accb0 = p.initial_accel_bias_sigma_m_s2;
    let p0 = TangentCov::from_diagonal(&Tangent::from_column_slice(&[
        deg(p.initial_yaw_sigma_deg).powi(2),
        deg(p.initial_yaw_sigma_deg).powi(2),
        deg(p.initial_yaw_sigma_deg).powi(2),
        deg(p.initial_bias_sigma_deg_s).powi(2),
        deg(p.initial_bias_sigma_deg_s).powi(2),
        deg(p.initial_bias_sigma_deg_s).powi(2),
        p.initial_spin_scale_sigma.powi(2),
        accb0 * accb0,
        accb0 * accb0,
        accb0 * accb0,
    ]));
    (
        AttState {
            q_ned_from_body: Quat::identity(),
            gyro_bias_rad_s: Vec3::zeros(),
            spin_scale: 0.0,
            acc_bias_body_m_s2: Vec3::zeros(),
        },
        p0,
    )
}

impl<C: FilterCore<AttState, NX, NX>> AttitudeFilter<C> {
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
            dv: DeltaVBuffer::new(p.accel_samples),
            tilt_lp: TiltLowpass::new(),
            gps: GpsTracker::new(),
            declination: Declination::new(cfg, declination),
            mode: DynamicMode::Low,
            roll_rate_filtered_rad_s: 0.0,
            last_rate_rad_s: Vec3::zeros(),
            adaptive_high: AdaptiveScale::new(
                cfg.adaptive.residual_forgetting,
                cfg.adaptive.mu_min,
            ),
            adaptive_course: AdaptiveScale::new(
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
            turned_since_yaw_rad: 0.0,
            latency: LatencyEstimator::new(cfg.high_dynamic.max_gps_latency_s),
            now_ns: 0,
            start_ns: 0,
            prev_gyr_rad_s: Vec3::zeros(),
            last_low_update_ns: None,
            last_yaw_update_ns: None,
            last_course_update_ns: None,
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
            acc_bias_drive_m_s2: self.cfg.process.accel_bias_random_walk_m_s2_sqrt_s * dt_s.sqrt(),
        };
        match self.cfg.process.propagation {
            Propagation::Linearised => {
                let (x_next, f, q) = step.linearised(self.core.state());
                // Only the attitude's rows of F are dense (process.rs).
                self.core.propagate_linear::<3>(x_next, &f, &q);
            }
            Propagation::Unscented => self
                .core
                .predict(&step.noise_sqrt(), |x, w| step.model(x, w)),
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
                att, att, att, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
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
            acc_bias_body_m_s2: Vec3::zeros(),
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
            && crate::math::all_finite(self.core.covariance().as_slice())
    }

    /// The heading has been taken from the field lately (within two heading intervals): not in
    /// the high-dynamic mode, whose heading is the GPS's, nor while the field is disturbed.
    fn heading_from_field(&self, now_ns: u64) -> bool {
        let recent_ns = (2.0
            * self
                .cfg
                .low_dynamic
                .yaw_interval_s
                .max(self.cfg.low_dynamic.window_s)
            * 1e9) as u64;
        self.last_yaw_update_ns
            .is_some_and(|t| now_ns.saturating_sub(t) <= recent_ns)
    }

    fn fill_estimate(&mut self, stamp_ns: u64, pending: Option<(Vec3, f64)>) {
        let x = *self.core.state();
        let mut q = x.q_ned_from_body;
        if let Some((phi, _dt)) = pending {
            // Bias-compensated already.
            q *= quat_from_rotvec(&phi);
        }
        let delay_s = self.cfg.process.imu_delay_s;
        if delay_s > 0.0 && self.initialised {
            // The samples lag the motion: the attitude at the stamp is the last one carried on
            // at the last rate.
            q *= quat_from_rotvec(&(self.corrected_rate(&self.prev_gyr_rad_s, &x) * delay_s));
        }
        // What the estimate takes on and P does not hold (`fuse::Measurement::absorbed`): the
        // accelerometer's calibration residual about the horizontal and, once the course has
        // been the heading's reference, the mounting about the vertical — until the field
        // gives the heading again (it stays through a GPS outage: nothing takes it out). The
        // σ holds them.
        let c = q.to_rotation_matrix().into_inner();
        let tilt = self.cfg.low_dynamic.tilt_residual_var_rad2();
        let yaw = if self.last_course_update_ns.is_some() && !self.heading_from_field(stamp_ns) {
            self.cfg.course.mounting_var_rad2()
        } else {
            0.0
        };
        let e = &mut self.estimate;
        e.stamp_ns = stamp_ns;
        e.set_attitude(q);
        e.gyro_bias_rad_s = x.gyro_bias_rad_s;
        let p = self.core.covariance();
        for i in 0..6 {
            e.p_diag[i] = p[(i, i)];
        }
        e.spin_scale = x.spin_scale;
        e.acc_bias_body_m_s2 = x.acc_bias_body_m_s2;
        let taken_on = Matrix3::from_diagonal(&Vec3::new(tilt, tilt, yaw));
        e.set_attitude_sigma(&(p.fixed_view::<3, 3>(0, 0) + c.transpose() * taken_on * c));
        e.mag_disturbed = self.field.disturbed;
        e.mag_magnet_removed = self.dv.hard_iron.active;
        e.mag_offset_removed = self.dv.mag_offset.active && !self.dv.hard_iron.active;
        e.mag_delay_s = self.dv.mag_delay.delay_s;
        e.mode = self.mode;
        e.gps = self.gps.status;
        e.rbf = self.rbf.status();
    }
}

impl<C: FilterCore<AttState, NX, NX> + Send> AttitudeFilter<C> {
    /// One sample; see [`Estimator::step`] (which guards it).
    fn step_unguarded(&mut self, sample: &SensorSample) -> Result<(), RejectReason> {
        let s = match self.frontend.accept(sample) {
            Ok(s) => s,
            Err(RejectReason::Gap) => {
                self.on_gap();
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
        self.estimate.earlier = Default::default();
        self.update_gps(&s);
        self.update_mode(&s);
        self.accumulate_rbf_input(&s);
        // `pending`: a high-dynamic increment not yet whole (no update on this sample).
        let pending = self.time_update(&s);
        self.record_fix(&s);
        if pending.is_none() {
            self.fuse_for_sample(&s);
        } else if s.gps_fix().is_some() {
            self.deferred_fix = Some(s);
        }
        self.advance_rbf_training();
        self.prev_gyr_rad_s = s.gyr_body_rad_s;
        self.fill_estimate(s.stamp_ns, pending);
        Ok(())
    }

    /// A gap is not integrated over: the attitude coasts at the last bias-compensated rate, P
    /// grows by what the gap's length and that rate leave unknown (gyro noise, the bias, a
    /// rate that does not hold: `GAP_RATE_PERSISTENCE` of the turn), and the histories restart.
    fn on_gap(&mut self) {
        self.integrator.reset();
        self.dv.clear();
        self.tilt_lp.clear();
        self.gps.clear_history();
        if self.initialised {
            self.coast_over_gap(self.frontend.last_gap_s);
        }
    }

    /// Integrates the sample's rate and makes the time update when an increment is whole;
    /// pushes the sample into the specific-force buffer. Returns the partial increment
    /// (rotation, period) when the high-dynamic integrator is between two whole ones.
    fn time_update(&mut self, s: &Accepted) -> Option<(Vec3, f64)> {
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
        let rate_rad_s = w.norm();
        self.turned_since_field_rad += rate_rad_s * dt;
        // (12)–(13) low-dynamic: one rotation per sample, no coning term, the rate taken at the
        // middle of the period (trapezoid).
        let single = match self.cfg.process.gyro_samples {
            SampleKind::Instantaneous => {
                (w + self.corrected_rate(&self.prev_gyr_rad_s, &x)) * (0.5 * dt)
            }
            SampleKind::IntervalAverage => w * dt,
        };
        let mut pending = None;
        // The rotation over this sample's period, for the specific-force buffer: the best the
        // integrator has (its per-sample increment, or the single-sample rule).
        let phi_sample = match increment {
            Some(inc) if inc.dt_s == dt => inc.phi_rad,
            _ => single,
        };
        match (self.mode, increment) {
            (DynamicMode::Low, _) => self.predict(single, dt, &w_raw, &removed),
            (DynamicMode::High, Some(inc)) => self.predict(inc.phi_rad, inc.dt_s, &w_raw, &removed),
            (DynamicMode::High, None) => {
                pending = self.integrator.partial().map(|p| (p.phi_rad, p.dt_s));
            }
        }
        let dq = quat_from_rotvec(&phi_sample);
        self.tilt_lp.push(
            &dq,
            rate_rad_s,
            &s.acc_body_m_s2,
            dt,
            &TauRule::from(&self.cfg.low_dynamic),
            &removed.bias_rad_s,
        );
        self.dv.push(
            s.stamp_ns,
            &phi_sample,
            &dq,
            &s.acc_body_m_s2,
            s.mag_body_ut.as_ref(),
            dt,
            &self.cfg.low_dynamic,
            self.field.known.then_some(self.field.norm_ut),
            self.field.disturbed,
        );
        let moved_ut = std::mem::take(&mut self.dv.mag_offset.moved_ut);
        if let Some(m) = s.mag_body_ut
            && moved_ut != Vec3::zeros()
            && self.heading_from_field(s.stamp_ns)
        {
            self.heading_reference_moved(&m, &moved_ut);
        }
        pending
    }

    /// The magnetometer's offset taken out moved by `moved_ut`: the heading the filter took
    /// from the field was off by the part of it across the horizontal field over that field,
    /// which the yaw variance gains (`m_body_ut` the sample's field).
    fn heading_reference_moved(&mut self, m_body_ut: &Vec3, moved_ut: &Vec3) {
        let q = self.core.state().q_ned_from_body;
        let (across_body, h) = field::across_horizontal_field(&q, &(q * m_body_ut));
        let d_yaw_rad = moved_ut.dot(&across_body) / h;
        let mut add = TangentCov::zeros();
        add.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(field::about_vertical(&q) * d_yaw_rad * d_yaw_rad));
        self.core.inflate(&add);
    }
}

impl<C: FilterCore<AttState, NX, NX> + Send> Estimator for AttitudeFilter<C> {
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

    /// Between two steps: every parameter the filter reads as it runs (noise, windows,
    /// σ, gates, switching thresholds, adaptation, the fallback); the coefficients derived from
    /// them are recomputed, the adaptive factor and the latency estimate restarted if their own
    /// parameters changed. Refused where [`crate::config::restart_needed`] says so.
    fn reconfigure(&mut self, cfg: &EstimatorConfig) -> Result<(), String> {
        if let Some(what) = crate::config::restart_needed(&self.cfg, cfg) {
            return Err(format!(
                "{what} takes effect only when the estimator starts: restart the run"
            ));
        }
        if cfg.adaptive != self.cfg.adaptive {
            self.adaptive_high =
                AdaptiveScale::new(cfg.adaptive.residual_forgetting, cfg.adaptive.mu_min);
            self.adaptive_course = self.adaptive_high;
        }
        if cfg.high_dynamic.max_gps_latency_s != self.cfg.high_dynamic.max_gps_latency_s {
            self.latency = LatencyEstimator::new(cfg.high_dynamic.max_gps_latency_s);
        }
        self.gyro_noise_density_rad_s = deg(cfg.process.gyro_noise_density_deg_s_sqrt_hz);
        self.bias_sigma_rad_s = deg(cfg.process.gyro_bias_sigma_deg_s);
        self.enter_high_rad_s = deg(cfg.switching.enter_high_deg_s);
        self.exit_high_rad_s = deg(cfg.switching.exit_high_deg_s);
        self.cfg = cfg.clone();
        Ok(())
    }

    fn stats(&self) -> EstimatorStats {
        let h = self.core.health();
        EstimatorStats {
            cholesky_repairs: h.cholesky_repairs,
            covariance_resets: h.covariance_resets,
            skipped_updates: h.skipped_updates,
            mag_disturbed_windows: self.field.disturbed_windows,
            mag_new_fields: self.field.new_fields,
            mag_delay_us: (self.dv.mag_delay.delay_s * 1e6).round() as u64,
            gps_latency_us: self.gps_latency().latency_ns / 1_000,
            mag_hard_iron_ms: (self.dv.hard_iron.active_s * 1e3).round() as u64,
            mag_hard_iron_nt: self
                .dv
                .hard_iron
                .last_applied_ut
                .map(|b| b.map(|v| (v * 1e3).round() as i64).into()),
            mag_offset_ms: (self.dv.mag_offset.active_s * 1e3).round() as u64,
            mag_offset_nt: self
                .dv
                .mag_offset
                .fit
                .filter(|_| self.dv.mag_offset.active_s > 0.0)
                .map(|f| f.b_body_ut.map(|v| (v * 1e3).round() as i64).into()),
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
    use crate::calibration::Calibrator;
    use crate::config::EstimatorConfig;
    use crate::math::{Vec3, quat_from_rotvec};
    use crate::sample::{ImuSample, SensorSample};

    /// The σ holds what the estimate takes on and P does not: a level body at rest reports
    /// roll and pitch σ² = P's + the calibration residual's (`tilt_sigma_deg`)², yaw σ² = P's
    /// (no course: no mounting taken on).
    #[test]
    fn the_attitude_sigma_holds_the_calibration_residual_the_tilt_takes_on() {
        let cfg = EstimatorConfig::default();
        let residual = cfg.low_dynamic.tilt_sigma_deg.to_radians().powi(2);
        let mut est =
            crate::build_estimator("aukf-rbf", &cfg, Calibrator::default(), None).expect("build");
        let mut checked = 0;
        for k in 0..300u64 {
            let s = SensorSample {
                imu: ImuSample {
                    stamp_ns: k * 10_000_000,
                    gyr_body_rad_s: [0.0; 3],
                    acc_body_m_s2: [0.0, 0.0, -9.80665],
                    mag_body_ut: Some([20.0, 1.0, 45.0]),
                },
                gps: None,
            };
            let Ok(e) = est.step(&s) else {
                continue;
            };
            // Near level the Euler map is the identity to O(angle).
            if e.euler_rad.x.abs() + e.euler_rad.y.abs() > 1e-4 {
                continue;
            }
            let var = e.attitude_sigma_rad.map(|v| v * v);
            for (axis, taken_on) in [(0, residual), (1, residual), (2, 0.0)] {
                assert!(
                    (var[axis] - e.p_diag[axis] - taken_on).abs() <= 1e-3 * var[axis],
                    "axis {axis}: σ² {} against P {} + {taken_on}",
                    var[axis],
                    e.p_diag[axis]
                );
            }
            checked += 1;
        }
        assert!(checked > 200, "{checked} level estimates");
    }

    /// With an IMU delay d the reported attitude is the filter's own carried on over d at the
    /// last rate, corrected (bias, spin-axis scale): the same filter without it, rotated by
    /// exp(ω d), on every sample; the filter itself (its bias) is the same with and without.
    #[test]
    fn the_imu_delay_carries_the_reported_attitude_forward_at_the_last_rate() {
        let delay_s = 0.004;
        let mut delayed = EstimatorConfig::default();
        delayed.process.imu_delay_s = delay_s;
        let build = |cfg: &EstimatorConfig| {
            crate::build_estimator("aukf-rbf", cfg, Calibrator::default(), None).expect("build")
        };
        let (mut plain, mut carried) = (build(&EstimatorConfig::default()), build(&delayed));
        let mut checked = 0;
        for k in 0..500u64 {
            let t = k as f64 * 0.01;
            let w = [0.3 * t.sin(), 0.2, 1.5 + 0.5 * (2.0 * t).cos()];
            let s = SensorSample {
                imu: ImuSample {
                    stamp_ns: k * 10_000_000,
                    gyr_body_rad_s: w,
                    acc_body_m_s2: [0.1, -0.2, -9.8],
                    mag_body_ut: Some([20.0, 1.0, 45.0]),
                },
                gps: None,
            };
            let (Ok(a), Ok(b)) = (plain.step(&s), carried.step(&s)) else {
                continue;
            };
            assert_eq!(a.gyro_bias_rad_s, b.gyro_bias_rad_s);
            if k > 0 {
                let mut rate = Vec3::from(w) - a.gyro_bias_rad_s;
                rate.x /= 1.0 + a.spin_scale;
                let want = a.q_ned_from_body * quat_from_rotvec(&(rate * delay_s));
                assert!(
                    want.angle_to(&b.q_ned_from_body) < 1e-12,
                    "sample {k}: {}",
                    want.angle_to(&b.q_ned_from_body)
                );
                checked += 1;
            }
        }
        assert!(checked > 400);
    }
}
