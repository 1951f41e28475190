//! The AUKF's parameters, one struct per section of the configuration, each validating itself.

use crate::coning::{ConingCoefficients, SampleKind, Subsampling};
use crate::filter_core::Propagation;
use crate::params::{ParamError, invalid, non_negative, positive};
use serde::{Deserialize, Serialize};

/// The largest IMU delay the output is carried over: beyond it the rate does not hold.
pub const MAX_IMU_DELAY_S: f64 = 0.1;

/// Process model (12)–(22).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProcessConfig {
    /// Gyro white-noise density (angle random walk), °/s/√Hz.
    pub gyro_noise_density_deg_s_sqrt_hz: f64,
    /// Steady-state σ of the first-order Gauss–Markov gyro bias (12)–(13), °/s.
    pub gyro_bias_sigma_deg_s: f64,
    /// Correlation time τ of the gyro bias (13), s. It is also how long the estimate of the
    /// turn-on bias's residual (a constant) is remembered, so a calibration's faster drift
    /// keeps it and takes only its driving noise (`Calibration::apply_to_config`).
    pub gyro_bias_tau_s: f64,
    /// Residual gyro scale-factor uncertainty (fraction). A change of rate Δω changes the
    /// apparent bias by up to this fraction of Δω, so it drives the bias process noise.
    pub gyro_scale_uncertainty: f64,
    /// Initial roll/pitch σ (accelerometer tilt of one sample, possibly moving), °.
    pub initial_tilt_sigma_deg: f64,
    /// Initial yaw σ (magnetometer heading of one sample, or none), °.
    pub initial_yaw_sigma_deg: f64,
    /// Initial gyro bias σ (per axis), °/s.
    pub initial_bias_sigma_deg_s: f64,
    /// Initial σ of the spin-axis gyro's scale-factor error (fraction; a calibrated MEMS gyro
    /// 5·10⁻⁴, an uncalibrated one 5·10⁻³).
    pub initial_spin_scale_sigma: f64,
    /// Random walk of that scale-factor error, per √s.
    pub spin_scale_random_walk_per_sqrt_s: f64,
    /// Initial σ of the accelerometer's residual bias (per body axis, a state), m/s²
    /// (0.02: about 0.12° of tilt).
    pub initial_accel_bias_sigma_m_s2: f64,
    /// Random walk of that bias, m/s² per √s.
    pub accel_bias_random_walk_m_s2_sqrt_s: f64,
    /// Remove Earth rate and transport rate (14) once GPS gives position and velocity.
    pub earth_and_transport_rate: bool,
    /// Coefficients of the coning term of (22).
    pub coning: ConingCoefficients,
    /// How the three subsamples of (22) are formed.
    pub subsampling: Subsampling,
    /// What a gyro sample is: the rate at its instant, or the mean over its period.
    pub gyro_samples: SampleKind,
    /// What an accelerometer sample is, the same two ways: the specific force at its instant
    /// (a window's mean is then integrated as trapezoids) or the mean over its period (a
    /// delta-velocity output; each sample is then its own rectangle). The GPS specific force
    /// is a velocity difference over the window, which holds the IMU's side to it.
    pub accel_samples: SampleKind,
    /// How the covariance is carried between updates: `linearised` (analytic Jacobian, the
    /// default) or `unscented` (sigma points through the model).
    pub propagation: Propagation,
    /// The IMU's samples describe the motion this long before their stamps (the group delay
    /// of its filters, or a clock offset; `onboard calibrate delay` measures it against a
    /// reference attitude), s. The reported attitude is carried forward over it at the
    /// bias-compensated rate; the filter itself stays on the samples' time. 0: none.
    pub imu_delay_s: f64,
}

impl Default for ProcessConfig {
    fn default() -> Self {
        Self {
            gyro_noise_density_deg_s_sqrt_hz: 0.02,
            gyro_bias_sigma_deg_s: 0.1,
            gyro_bias_tau_s: 300.0,
            gyro_scale_uncertainty: 0.0,
            initial_tilt_sigma_deg: 10.0,
            initial_yaw_sigma_deg: 30.0,
            initial_bias_sigma_deg_s: 0.5,
            initial_spin_scale_sigma: 0.003,
            spin_scale_random_walk_per_sqrt_s: 1e-5,
            initial_accel_bias_sigma_m_s2: 0.02,
            accel_bias_random_walk_m_s2_sqrt_s: 1e-4,
            earth_and_transport_rate: true,
            coning: ConingCoefficients::Paper,
            subsampling: Subsampling::PolynomialFit,
            gyro_samples: SampleKind::Instantaneous,
            accel_samples: SampleKind::Instantaneous,
            propagation: Propagation::Linearised,
            imu_delay_s: 0.0,
        }
    }
}

/// Low-dynamic measurement (23): roll and pitch from the accelerometer (5), yaw from the
/// magnetometer (8)–(9), once per window from the window's mean specific force and field (both
/// carried to the current body axes by the gyro), so that consecutive updates do not share
/// their errors and R can be the error of one such measurement.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LowDynamicConfig {
    /// σ of accelerometer roll/pitch from one window at rest (calibration residual), °.
    pub tilt_sigma_deg: f64,
    /// Added tilt σ per unit of motion: the spread of the specific force within the window
    /// (per axis, m/s²) over g, times this factor, is the tilt error of its mean (a linear
    /// acceleration correlated over τ averages down by √(τ/window)), rad per rad.
    pub tilt_sigma_per_motion: f64,
    /// Tilt from the specific force low-passed in the gyro's frame (two first-order stages of
    /// this time constant at least, longer as the motion asks: `tilt_lowpass_tau_max_s`)
    /// instead of the window's mean, s; 0: the window's mean. Gravity is
    /// constant in that frame, so the filter delays nothing of it, while a linear
    /// acceleration of frequency f is attenuated by 1 + (2π f τ)² (68 at 1.3 Hz, the pace of
    /// hand-held motion, where a 1 s mean passes a fifth of it: |sin(π f T)/(π f T)| = 0.20).
    /// A bias error δb tips the low-pass by about δb · 2τ; the tilt update's model knows that
    /// (`aukf/tilt_lowpass.rs`).
    pub tilt_lowpass_tau_s: f64,
    /// The low-passed tilt's added σ per unit of motion (as `tilt_sigma_per_motion`, which
    /// the window's mean uses). It is the same at any time constant: the leak it stands for
    /// falls as (τ₀/τ)² with a longer one, but consecutive windows then share more of their
    /// error, and R scaled down with the leak was worse (README, tilt under linear
    /// acceleration).
    pub tilt_lowpass_sigma_per_motion: f64,
    /// The longest time constant of that low-pass, s. It follows the motion from
    /// `tilt_lowpass_tau_s` up to this: the leak of a linear acceleration A falls as 1/τ²
    /// and the gyro's error over the angle turned grows as ε ω τ, so τ³ = 2 A / (g (2π f)² ε ω)
    /// at f = 1 Hz (`aukf/tilt_lowpass.rs`); at or below `tilt_lowpass_tau_s`: fixed.
    pub tilt_lowpass_tau_max_s: f64,
    /// ε of that rule: the gyro's relative error of an angle turned (scale and misalignment
    /// after calibration, and whatever else grows with the memory; 0.01 was chosen on seeds
    /// 1–5 and the four BROAD trials).
    pub tilt_lowpass_gyro_error: f64,
    /// The magnetometer's delay behind the gyro is learned online (the field's fast part in
    /// the gyro's frame regressed on ω × m) and compensated, up to this, s; 0: neither.
    pub mag_delay_max_s: f64,
    /// Forgetting time of that learning, s.
    pub mag_delay_tau_s: f64,
    /// A magnet on the body (a constant field in body axes) is learned online — the field
    /// samples fitted with a sphere around it, forgetting over this time, s — and taken out
    /// of the field while the raw field's norm is off (by half the disturbance threshold)
    /// and the sphere explains it; 0: neither.
    pub mag_hard_iron_tau_s: f64,
    /// The calibration's residual offset (a constant field in body axes) is learned online
    /// from the clean field, forgetting over this time, s, and taken out while a sphere
    /// explains the field samples down to their noise; 0: neither.
    pub mag_offset_tau_s: f64,
    /// The prior σ of each component of that offset, µT (directions the body has not turned
    /// through stay near 0).
    pub mag_offset_prior_ut: f64,
    /// Once a GPS fix gives the World Magnetic Model's total intensity there, a field norm off
    /// it by more than this (the model's error and the local crustal field), µT, adds the
    /// heading σ the excess stands for (excess / horizontal field): an uncalibrated
    /// magnetometer's heading is then not trusted from the start.
    pub model_field_tolerance_ut: f64,
    /// Added tilt σ per m/s² of |‖f̄‖ − g| (a mean acceleration along gravity, or a
    /// mis-scaled accelerometer), °/(m/s²).
    pub tilt_sigma_per_accel_deg: f64,
    /// σ of magnetometer yaw from one window in a clean field before its residual is learned
    /// (the prior of the learned residual, which takes over within `field_learning_tau_s`), °.
    pub yaw_sigma_deg: f64,
    /// The least σ of magnetometer yaw from one window (noise, a window's own errors), °. Above
    /// it the σ is the learned field residual: the RMS of the field norm's deviations from the
    /// learned norm over the horizontal field (a hard or soft iron residual that moves the norm
    /// by δ as the body turns moves the heading by about δ / B_h).
    pub yaw_sigma_floor_deg: f64,
    /// Heading updates from orientations closer than this share their error (it is a function
    /// of the orientation); the gain counts an update made after turning less as a fraction of
    /// one, °.
    pub yaw_error_correlation_deg: f64,
    /// At most this many updates are taken to share one error.
    pub yaw_max_shared: f64,
    /// The heading is updated from the magnetometer at most this often (its errors change
    /// only as the body turns), s; the field is still judged every window.
    pub yaw_interval_s: f64,
    /// Added yaw σ per µT of deviation of the field norm from its learned value (within the
    /// rejection threshold), °/µT.
    pub yaw_sigma_per_field_ut_deg: f64,
    /// Added yaw σ per degree of dip-angle deviation from its learned value, °/°.
    pub yaw_sigma_per_dip_deg: f64,
    /// Time constant of the learned field norm and dip, s.
    pub field_learning_tau_s: f64,
    /// The field is disturbed (heading held on the gyro) when its norm is off the learned
    /// one by more than this fraction…
    pub mag_norm_threshold: f64,
    /// …or its dip by more than this, °; or when either changes by more than half of its
    /// threshold from one window to the next.
    pub mag_dip_threshold_deg: f64,
    /// A disturbance that stays unchanged (norm and dip steady) this long is taken to be the
    /// new field, s…
    pub mag_new_field_s: f64,
    /// …if the body turned meanwhile at this mean rate at least (a field fixed to the body —
    /// a magnet on it — is steady only while the body does not turn), °/s.
    pub mag_new_field_min_rate_deg_s: f64,
    /// A new field keeps the heading the gyro held through the disturbance: its direction
    /// in the filter's frame is taken as an offset of the declination, which decays with this
    /// time constant (so the magnetometer is again the heading's reference after a few of
    /// them), s; 0: the new field's direction is north's at once.
    pub mag_new_field_heading_tau_s: f64,
    /// Updates with a normalised innovation squared above this are outliers: made with R
    /// scaled up to put them on the gate.
    pub nis_gate: f64,
    /// The window: the accelerometer and magnetometer are averaged over it and one update is
    /// made per window, s.
    pub window_s: f64,
    /// For this long after start the windows are a quarter as long (the initial error
    /// dominates, so the filter converges quickly), s.
    pub initial_convergence_s: f64,
}

impl Default for LowDynamicConfig {
    fn default() -> Self {
        Self {
            tilt_sigma_deg: 0.5,
            tilt_sigma_per_motion: 0.2,
            tilt_lowpass_tau_s: 1.0,
            tilt_lowpass_sigma_per_motion: 0.05,
            tilt_lowpass_tau_max_s: 3.0,
            tilt_lowpass_gyro_error: 0.01,
            mag_delay_max_s: 0.05,
            mag_delay_tau_s: 60.0,
            mag_hard_iron_tau_s: 20.0,
            mag_offset_tau_s: 300.0,
            mag_offset_prior_ut: 2.0,
            model_field_tolerance_ut: 1.0,
            tilt_sigma_per_accel_deg: 6.0,
            yaw_sigma_deg: 2.0,
            yaw_sigma_floor_deg: 0.3,
            yaw_error_correlation_deg: 120.0,
            yaw_max_shared: 10.0,
            yaw_interval_s: 1.0,
            yaw_sigma_per_field_ut_deg: 0.5,
            yaw_sigma_per_dip_deg: 0.5,
            field_learning_tau_s: 30.0,
            mag_norm_threshold: 0.1,
            mag_dip_threshold_deg: 10.0,
            mag_new_field_s: 20.0,
            mag_new_field_min_rate_deg_s: 20.0,
            mag_new_field_heading_tau_s: 120.0,
            nis_gate: 25.0,
            window_s: 1.0,
            initial_convergence_s: 2.0,
        }
    }
}

/// High-dynamic measurement (24)–(26): specific force in NED from the GPS velocity derivative.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HighDynamicConfig {
    /// The velocity derivative is taken over this window (smoothing), s.
    pub velocity_window_s: f64,
    /// GPS velocity noise σ per axis, m/s.
    pub gps_velocity_sigma_m_s: f64,
    /// Specific-force noise σ that is not GPS noise (vibration, lever arm, timing), m/s².
    pub specific_force_sigma_m_s2: f64,
    /// GPS latency: the fix that arrives at t describes t − latency, s. `None`: estimated
    /// online (0 to `max_gps_latency_s`) by matching the GPS-derived specific force against the
    /// IMU's over candidate delays, both in NED (`latency.rs`).
    pub gps_latency_s: Option<f64>,
    /// Largest latency the online estimate considers, s.
    pub max_gps_latency_s: f64,
    /// No fix for this long counts as a GPS outage, s.
    pub gps_timeout_s: f64,
    /// Updates with a normalised innovation squared above this are outliers: made with R
    /// scaled up to put them on the gate.
    pub nis_gate: f64,
    /// Also take yaw from the magnetometer in the high-dynamic mode (the paper does not).
    pub use_magnetometer: bool,
}

impl Default for HighDynamicConfig {
    fn default() -> Self {
        Self {
            velocity_window_s: 0.5,
            gps_velocity_sigma_m_s: 0.05,
            specific_force_sigma_m_s2: 0.15,
            gps_latency_s: None,
            max_gps_latency_s: 0.2,
            gps_timeout_s: 0.5,
            nis_gate: 30.0,
            use_magnetometer: false,
        }
    }
}

/// Heading of the spin axis from the GPS velocity: a projectile flies along its spin axis, and
/// a table spinning about a car's forward axis points it along the road, so while the vehicle
/// moves the course over ground is that axis' heading, up to the vehicle's sideslip (which
/// grows with the lateral acceleration) and the axis' mounting. It sees the heading whether or
/// not the vehicle accelerates, which the specific force (24)–(26) does not.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CourseConfig {
    /// Use it. Off for a vehicle whose spin axis does not point along the travel (a table
    /// spinning about a vertical or lateral axis); a course that disagrees with the heading
    /// by more than the gate is not used either way.
    pub enabled: bool,
    /// The spin axis' heading minus the course when driving straight, ° (0: it points along the
    /// travel; 90: across it, to the right).
    pub mount_yaw_deg: f64,
    /// Horizontal speed below which the course is not used (its σ grows as σ_v / speed, and a
    /// standing vehicle has none), m/s.
    pub min_speed_m_s: f64,
    /// σ of the course as the spin axis' heading when driving straight (mounting, crab), °.
    pub sigma_deg: f64,
    /// Added σ per m/s² of lateral acceleration (sideslip in a turn), °/(m/s²).
    pub sigma_per_lateral_accel_deg: f64,
    /// One course update per this interval (a sideslip and a mounting error persist: closer
    /// updates would count the same error again), s.
    pub interval_s: f64,
}

impl Default for CourseConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            mount_yaw_deg: 0.0,
            min_speed_m_s: 3.0,
            sigma_deg: 0.5,
            sigma_per_lateral_accel_deg: 0.5,
            interval_s: 1.0,
        }
    }
}

impl CourseConfig {
    /// The mounting's and crab's variance (`sigma_deg`²), rad²: constant or slow, what the
    /// heading takes on while the course is its reference (the NIS leaves it out, the σ holds it).
    pub fn mounting_var_rad2(&self) -> f64 {
        self.sigma_deg.to_radians().powi(2)
    }

    pub fn validate(&self) -> Result<(), ParamError> {
        if !self.mount_yaw_deg.is_finite() || self.mount_yaw_deg.abs() > 180.0 {
            return Err(invalid(
                "mount_yaw_deg",
                format!("expected −180 to 180°, got {}", self.mount_yaw_deg),
            ));
        }
        positive("min_speed_m_s", self.min_speed_m_s)?;
        positive("sigma_deg", self.sigma_deg)?;
        non_negative(
            "sigma_per_lateral_accel_deg",
            self.sigma_per_lateral_accel_deg,
        )?;
        positive("interval_s", self.interval_s)
    }
}

/// Low/high-dynamic switching by the roll rate (Section 3.3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SwitchingConfig {
    /// Enter the high-dynamic mode above this filtered roll rate, °/s.
    pub enter_high_deg_s: f64,
    /// Leave it below this filtered roll rate (hysteresis), °/s.
    pub exit_high_deg_s: f64,
    /// Time constant of the roll-rate low-pass, s.
    pub rate_filter_tau_s: f64,
    /// Body axis that spins (0 = x, the roll axis).
    pub roll_axis: usize,
}

impl Default for SwitchingConfig {
    fn default() -> Self {
        Self {
            enter_high_deg_s: 180.0,
            exit_high_deg_s: 90.0,
            rate_filter_tau_s: 0.25,
            roll_axis: 0,
        }
    }
}

/// Adaptive scale factor μ (39)–(55).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdaptiveConfig {
    /// Lower bound of μ (μ ≤ 1 always).
    pub mu_min: f64,
    /// Forgetting factor ρ of the residual covariance estimate M_k (42): a single residual is
    /// a one-sample estimate, so M_k = ρ M_{k−1} + (1 − ρ) ε εᵀ.
    pub residual_forgetting: f64,
    /// μ never inflates the attitude σ beyond this, °.
    pub max_attitude_sigma_deg: f64,
}

impl Default for AdaptiveConfig {
    fn default() -> Self {
        Self {
            mu_min: 0.5,
            residual_forgetting: 0.8,
            max_attitude_sigma_deg: 3.0,
        }
    }
}

/// The attitude-only fallback of `aukf-fallback` during a GPS outage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FallbackConfig {
    /// σ of the accelerometer tilt in the high-dynamic mode (inflated), °.
    pub tilt_sigma_deg: f64,
}

impl Default for FallbackConfig {
    fn default() -> Self {
        Self {
            tilt_sigma_deg: 10.0,
        }
    }
}

impl ProcessConfig {
    pub fn validate(&self) -> Result<(), ParamError> {
        positive(
            "gyro_noise_density_deg_s_sqrt_hz",
            self.gyro_noise_density_deg_s_sqrt_hz,
        )?;
        positive("gyro_bias_sigma_deg_s", self.gyro_bias_sigma_deg_s)?;
        positive("gyro_bias_tau_s", self.gyro_bias_tau_s)?;
        non_negative("gyro_scale_uncertainty", self.gyro_scale_uncertainty)?;
        positive("initial_tilt_sigma_deg", self.initial_tilt_sigma_deg)?;
        positive("initial_yaw_sigma_deg", self.initial_yaw_sigma_deg)?;
        positive("initial_bias_sigma_deg_s", self.initial_bias_sigma_deg_s)?;
        positive("initial_spin_scale_sigma", self.initial_spin_scale_sigma)?;
        positive(
            "spin_scale_random_walk_per_sqrt_s",
            self.spin_scale_random_walk_per_sqrt_s,
        )?;
        positive(
            "initial_accel_bias_sigma_m_s2",
            self.initial_accel_bias_sigma_m_s2,
        )?;
        positive(
            "accel_bias_random_walk_m_s2_sqrt_s",
            self.accel_bias_random_walk_m_s2_sqrt_s,
        )?;
        if !(0.0..=MAX_IMU_DELAY_S).contains(&self.imu_delay_s) {
            return Err(invalid(
                "imu_delay_s",
                format!(
                    "expected 0 to {MAX_IMU_DELAY_S} s (a filter's group delay), got {}",
                    self.imu_delay_s
                ),
            ));
        }
        if self.initial_spin_scale_sigma > 0.1 {
            return Err(invalid(
                "initial_spin_scale_sigma",
                format!(
                    "expected at most 0.1 (10 %), got {}",
                    self.initial_spin_scale_sigma
                ),
            ));
        }
        Ok(())
    }
}

impl LowDynamicConfig {
    /// The accelerometer's calibration residual's variance (`tilt_sigma_deg`²), rad²: constant
    /// in body axes, what the tilt takes on (the NIS leaves it out, the σ holds it).
    pub fn tilt_residual_var_rad2(&self) -> f64 {
        self.tilt_sigma_deg.to_radians().powi(2)
    }

    pub fn validate(&self) -> Result<(), ParamError> {
        positive("tilt_sigma_deg", self.tilt_sigma_deg)?;
        positive("yaw_sigma_deg", self.yaw_sigma_deg)?;
        positive("yaw_sigma_floor_deg", self.yaw_sigma_floor_deg)?;
        non_negative("yaw_error_correlation_deg", self.yaw_error_correlation_deg)?;
        if !(self.yaw_max_shared >= 1.0 && self.yaw_max_shared <= 1000.0) {
            return Err(invalid(
                "yaw_max_shared",
                format!("expected 1 to 1000, got {}", self.yaw_max_shared),
            ));
        }
        positive("field_learning_tau_s", self.field_learning_tau_s)?;
        positive("window_s", self.window_s)?;
        positive("yaw_interval_s", self.yaw_interval_s)?;
        positive("mag_norm_threshold", self.mag_norm_threshold)?;
        positive("mag_dip_threshold_deg", self.mag_dip_threshold_deg)?;
        positive("mag_new_field_s", self.mag_new_field_s)?;
        positive("nis_gate", self.nis_gate)?;
        non_negative(
            "mag_new_field_min_rate_deg_s",
            self.mag_new_field_min_rate_deg_s,
        )?;
        non_negative(
            "mag_new_field_heading_tau_s",
            self.mag_new_field_heading_tau_s,
        )?;
        non_negative("tilt_sigma_per_motion", self.tilt_sigma_per_motion)?;
        non_negative("tilt_lowpass_tau_s", self.tilt_lowpass_tau_s)?;
        non_negative(
            "tilt_lowpass_sigma_per_motion",
            self.tilt_lowpass_sigma_per_motion,
        )?;
        non_negative("tilt_lowpass_tau_max_s", self.tilt_lowpass_tau_max_s)?;
        non_negative("tilt_lowpass_gyro_error", self.tilt_lowpass_gyro_error)?;
        non_negative("tilt_sigma_per_accel_deg", self.tilt_sigma_per_accel_deg)?;
        if !(self.mag_delay_max_s >= 0.0 && self.mag_delay_max_s <= 0.1) {
            return Err(invalid(
                "mag_delay_max_s",
                format!(
                    "expected 0 to 0.1 s (a rotation by ω d stays nearly linear), got {}",
                    self.mag_delay_max_s
                ),
            ));
        }
        positive("mag_delay_tau_s", self.mag_delay_tau_s)?;
        non_negative("mag_hard_iron_tau_s", self.mag_hard_iron_tau_s)?;
        non_negative("mag_offset_tau_s", self.mag_offset_tau_s)?;
        positive("mag_offset_prior_ut", self.mag_offset_prior_ut)?;
        non_negative("model_field_tolerance_ut", self.model_field_tolerance_ut)?;
        non_negative(
            "yaw_sigma_per_field_ut_deg",
            self.yaw_sigma_per_field_ut_deg,
        )?;
        non_negative("yaw_sigma_per_dip_deg", self.yaw_sigma_per_dip_deg)?;
        non_negative("initial_convergence_s", self.initial_convergence_s)?;
        if self.window_s > 4.0 {
            return Err(invalid(
                "window_s",
                format!(
                    "expected at most 4 s (the gyro buffer holds 8 s at 2 kHz), got {}",
                    self.window_s
                ),
            ));
        }
        Ok(())
    }
}

impl HighDynamicConfig {
    pub fn validate(&self) -> Result<(), ParamError> {
        positive("velocity_window_s", self.velocity_window_s)?;
        positive("gps_velocity_sigma_m_s", self.gps_velocity_sigma_m_s)?;
        positive("specific_force_sigma_m_s2", self.specific_force_sigma_m_s2)?;
        positive("gps_timeout_s", self.gps_timeout_s)?;
        positive("nis_gate", self.nis_gate)?;
        let latency = self.gps_latency_s.unwrap_or(self.max_gps_latency_s);
        if !(0.0..=0.5).contains(&latency) || self.velocity_window_s + latency > 2.0 {
            return Err(invalid(
                "gps_latency_s/max_gps_latency_s",
                "expected a latency from 0 to 0.5 s and window + latency ≤ 2 s".into(),
            ));
        }
        Ok(())
    }
}

impl SwitchingConfig {
    pub fn validate(&self) -> Result<(), ParamError> {
        positive("enter_high_deg_s", self.enter_high_deg_s)?;
        positive("rate_filter_tau_s", self.rate_filter_tau_s)?;
        non_negative("exit_high_deg_s", self.exit_high_deg_s)?;
        if self.exit_high_deg_s > self.enter_high_deg_s {
            return Err(invalid(
                "exit_high_deg_s",
                "expected exit_high_deg_s ≤ enter_high_deg_s (hysteresis)".into(),
            ));
        }
        if self.roll_axis > 2 {
            return Err(invalid("roll_axis", "expected 0, 1 or 2".into()));
        }
        Ok(())
    }
}

impl AdaptiveConfig {
    pub fn validate(&self) -> Result<(), ParamError> {
        positive("max_attitude_sigma_deg", self.max_attitude_sigma_deg)?;
        let mu_ok = self.mu_min > 0.0 && self.mu_min <= 1.0;
        if !((0.0..1.0).contains(&self.residual_forgetting) && mu_ok) {
            return Err(invalid(
                "mu_min/residual_forgetting",
                "expected 0 < mu_min ≤ 1 and 0 ≤ residual_forgetting < 1".into(),
            ));
        }
        Ok(())
    }
}

impl FallbackConfig {
    pub fn validate(&self) -> Result<(), ParamError> {
        positive("tilt_sigma_deg", self.tilt_sigma_deg)
    }
}
