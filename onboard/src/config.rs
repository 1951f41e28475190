//! Estimator configuration (TOML). Every field carries its unit; every default is a physical
//! statement about a calibrated low-cost MEMS IMU and a single-antenna GPS, not a fit to a file.

use crate::coning::{ConingCoefficients, GyroSamples, Subsampling};
use crate::filter_core::Propagation;
use crate::ukf::UkfParams;
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read configuration file {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("configuration file {path}: {message}")]
    Parse { path: String, message: String },
    #[error("configuration [{section}] {field}: {message}")]
    Invalid {
        section: &'static str,
        field: &'static str,
        message: String,
    },
}

/// Process model (12)–(22).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProcessConfig {
    /// Gyro white-noise density (angle random walk), °/s/√Hz.
    pub gyro_noise_density_deg_s_sqrt_hz: f64,
    /// Steady-state σ of the first-order Gauss–Markov gyro bias (12)–(13), °/s.
    pub gyro_bias_sigma_deg_s: f64,
    /// Correlation time τ of the gyro bias (13), s.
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
    /// Remove Earth rate and transport rate (14) once GPS gives position and velocity.
    pub earth_and_transport_rate: bool,
    /// Coefficients of the coning term of (22).
    pub coning: ConingCoefficients,
    /// How the three subsamples of (22) are formed.
    pub subsampling: Subsampling,
    /// What a gyro sample is: the rate at its instant, or the mean over its period.
    pub gyro_samples: GyroSamples,
    /// How the covariance is carried between updates: `linearised` (analytic Jacobian, the
    /// default) or `unscented` (sigma points through the model).
    pub propagation: Propagation,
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
            earth_and_transport_rate: true,
            coning: ConingCoefficients::Paper,
            subsampling: Subsampling::PolynomialFit,
            gyro_samples: GyroSamples::Instantaneous,
            propagation: Propagation::Linearised,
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
    /// Added tilt σ per m/s² of |‖f̄‖ − g| (a mean acceleration along gravity, or a
    /// mis-scaled accelerometer), °/(m/s²).
    pub tilt_sigma_per_accel_deg: f64,
    /// σ of magnetometer yaw from one window in a clean field, °.
    pub yaw_sigma_deg: f64,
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
            tilt_sigma_per_accel_deg: 6.0,
            yaw_sigma_deg: 2.0,
            yaw_interval_s: 1.0,
            yaw_sigma_per_field_ut_deg: 0.5,
            yaw_sigma_per_dip_deg: 0.5,
            field_learning_tau_s: 30.0,
            mag_norm_threshold: 0.1,
            mag_dip_threshold_deg: 10.0,
            mag_new_field_s: 20.0,
            mag_new_field_min_rate_deg_s: 20.0,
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
    /// online (0 to `max_gps_latency_s`) by matching the norm of the GPS-derived specific force,
    /// which does not depend on attitude, against the IMU's over candidate delays.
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
    /// quarter of the window is below this share of predicting no correction.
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

/// Input checks and environment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InputConfig {
    /// A gap between samples larger than this is not integrated over, s.
    pub max_gap_s: f64,
    /// Magnetic declination, °; `None`: from the World Magnetic Model at the first GPS fix,
    /// else 0.
    pub declination_deg: Option<f64>,
    /// Date at which the World Magnetic Model is evaluated (YYYY-MM-DD).
    pub wmm_date: String,
}

impl Default for InputConfig {
    fn default() -> Self {
        Self {
            max_gap_s: 0.5,
            declination_deg: None,
            wmm_date: "2026-07-01".into(),
        }
    }
}

/// Complementary filter gains (the `cf` baseline).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ComplementaryConfig {
    /// Proportional gain on the accelerometer/magnetometer error, 1/s.
    pub kp_per_s: f64,
    /// Integral gain (gyro bias), 1/s².
    pub ki_per_s2: f64,
}

impl Default for ComplementaryConfig {
    fn default() -> Self {
        Self {
            kp_per_s: 1.0,
            ki_per_s2: 0.01,
        }
    }
}

/// The whole estimator configuration.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EstimatorConfig {
    pub ukf: UkfParams,
    pub process: ProcessConfig,
    pub low_dynamic: LowDynamicConfig,
    pub high_dynamic: HighDynamicConfig,
    pub switching: SwitchingConfig,
    pub adaptive: AdaptiveConfig,
    pub rbf: RbfConfig,
    pub fallback: FallbackConfig,
    pub input: InputConfig,
    pub complementary: ComplementaryConfig,
}

fn non_negative(section: &'static str, field: &'static str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(ConfigError::Invalid {
            section,
            field,
            message: format!("expected a finite number ≥ 0, got {v}"),
        })
    }
}

fn positive(section: &'static str, field: &'static str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::Invalid {
            section,
            field,
            message: format!("expected a positive number, got {v}"),
        })
    }
}

impl EstimatorConfig {
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&path.display().to_string(), &text)
    }

    /// Parses and validates a configuration (`name` says where it came from in messages).
    pub fn from_toml_str(name: &str, text: &str) -> Result<Self, ConfigError> {
        let cfg: Self = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: name.to_string(),
            message: e.to_string(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }

    /// Checks ranges that the types cannot express.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let p = &self.process;
        positive(
            "process",
            "gyro_noise_density_deg_s_sqrt_hz",
            p.gyro_noise_density_deg_s_sqrt_hz,
        )?;
        positive("process", "gyro_bias_sigma_deg_s", p.gyro_bias_sigma_deg_s)?;
        positive("process", "gyro_bias_tau_s", p.gyro_bias_tau_s)?;
        positive(
            "process",
            "initial_tilt_sigma_deg",
            p.initial_tilt_sigma_deg,
        )?;
        positive("process", "initial_yaw_sigma_deg", p.initial_yaw_sigma_deg)?;
        positive(
            "process",
            "initial_bias_sigma_deg_s",
            p.initial_bias_sigma_deg_s,
        )?;
        positive(
            "process",
            "initial_spin_scale_sigma",
            p.initial_spin_scale_sigma,
        )?;
        positive(
            "process",
            "spin_scale_random_walk_per_sqrt_s",
            p.spin_scale_random_walk_per_sqrt_s,
        )?;
        if p.initial_spin_scale_sigma > 0.1 {
            return Err(ConfigError::Invalid {
                section: "process",
                field: "initial_spin_scale_sigma",
                message: format!(
                    "expected at most 0.1 (10 %), got {}",
                    p.initial_spin_scale_sigma
                ),
            });
        }
        positive(
            "low_dynamic",
            "tilt_sigma_deg",
            self.low_dynamic.tilt_sigma_deg,
        )?;
        positive(
            "low_dynamic",
            "yaw_sigma_deg",
            self.low_dynamic.yaw_sigma_deg,
        )?;
        let l = &self.low_dynamic;
        positive(
            "low_dynamic",
            "field_learning_tau_s",
            l.field_learning_tau_s,
        )?;
        positive("low_dynamic", "window_s", l.window_s)?;
        positive("low_dynamic", "yaw_interval_s", l.yaw_interval_s)?;
        positive("low_dynamic", "mag_norm_threshold", l.mag_norm_threshold)?;
        positive(
            "low_dynamic",
            "mag_dip_threshold_deg",
            l.mag_dip_threshold_deg,
        )?;
        positive("low_dynamic", "mag_new_field_s", l.mag_new_field_s)?;
        non_negative(
            "low_dynamic",
            "mag_new_field_min_rate_deg_s",
            l.mag_new_field_min_rate_deg_s,
        )?;
        non_negative(
            "low_dynamic",
            "tilt_sigma_per_motion",
            l.tilt_sigma_per_motion,
        )?;
        non_negative(
            "low_dynamic",
            "tilt_sigma_per_accel_deg",
            l.tilt_sigma_per_accel_deg,
        )?;
        non_negative(
            "low_dynamic",
            "yaw_sigma_per_field_ut_deg",
            l.yaw_sigma_per_field_ut_deg,
        )?;
        non_negative(
            "low_dynamic",
            "yaw_sigma_per_dip_deg",
            l.yaw_sigma_per_dip_deg,
        )?;
        non_negative(
            "low_dynamic",
            "initial_convergence_s",
            l.initial_convergence_s,
        )?;
        if l.window_s > 4.0 {
            return Err(ConfigError::Invalid {
                section: "low_dynamic",
                field: "window_s",
                message: format!(
                    "expected at most 4 s (the gyro buffer holds 8 s at 2 kHz), got {}",
                    l.window_s
                ),
            });
        }
        positive(
            "high_dynamic",
            "velocity_window_s",
            self.high_dynamic.velocity_window_s,
        )?;
        positive(
            "high_dynamic",
            "gps_velocity_sigma_m_s",
            self.high_dynamic.gps_velocity_sigma_m_s,
        )?;
        positive(
            "high_dynamic",
            "specific_force_sigma_m_s2",
            self.high_dynamic.specific_force_sigma_m_s2,
        )?;
        positive(
            "high_dynamic",
            "gps_timeout_s",
            self.high_dynamic.gps_timeout_s,
        )?;
        positive(
            "switching",
            "enter_high_deg_s",
            self.switching.enter_high_deg_s,
        )?;
        positive(
            "switching",
            "rate_filter_tau_s",
            self.switching.rate_filter_tau_s,
        )?;
        positive("input", "max_gap_s", self.input.max_gap_s)?;
        positive("fallback", "tilt_sigma_deg", self.fallback.tilt_sigma_deg)?;
        let latency = self
            .high_dynamic
            .gps_latency_s
            .unwrap_or(self.high_dynamic.max_gps_latency_s);
        if !(0.0..=0.5).contains(&latency) || self.high_dynamic.velocity_window_s + latency > 2.0 {
            return Err(ConfigError::Invalid {
                section: "high_dynamic",
                field: "gps_latency_s/max_gps_latency_s",
                message: "expected a latency from 0 to 0.5 s and window + latency ≤ 2 s".into(),
            });
        }
        if self.switching.exit_high_deg_s > self.switching.enter_high_deg_s {
            return Err(ConfigError::Invalid {
                section: "switching",
                field: "exit_high_deg_s",
                message: "expected exit_high_deg_s ≤ enter_high_deg_s (hysteresis)".into(),
            });
        }
        if self.switching.roll_axis > 2 {
            return Err(ConfigError::Invalid {
                section: "switching",
                field: "roll_axis",
                message: "expected 0, 1 or 2".into(),
            });
        }
        positive(
            "adaptive",
            "max_attitude_sigma_deg",
            self.adaptive.max_attitude_sigma_deg,
        )?;
        let mu_ok = self.adaptive.mu_min > 0.0 && self.adaptive.mu_min <= 1.0;
        if !((0.0..1.0).contains(&self.adaptive.residual_forgetting) && mu_ok) {
            return Err(ConfigError::Invalid {
                section: "adaptive",
                field: "mu_min/residual_forgetting",
                message: "expected 0 < mu_min ≤ 1 and 0 ≤ residual_forgetting < 1".into(),
            });
        }
        let r = &self.rbf;
        if !(r.useful_sse_ratio > 0.0 && r.useful_sse_ratio <= 1.0) {
            return Err(ConfigError::Invalid {
                section: "rbf",
                field: "useful_sse_ratio",
                message: format!("expected 0 < ratio ≤ 1, got {}", r.useful_sse_ratio),
            });
        }
        if r.window < 10
            || r.window > 20_000
            || r.centre_candidates.is_empty()
            || r.centre_candidates
                .iter()
                .any(|&m| m == 0 || m > crate::rbf::MAX_CENTRES)
        {
            return Err(ConfigError::Invalid {
                section: "rbf",
                field: "window/centre_candidates",
                message: format!(
                    "expected 10 ≤ window ≤ 20000 and 1 ≤ m ≤ {} for every candidate",
                    crate::rbf::MAX_CENTRES
                ),
            });
        }
        parse_date(&self.input.wmm_date).map(|_| ())
    }
}

/// Parses `YYYY-MM-DD` into (year, day of year).
pub fn parse_date(text: &str) -> Result<(i32, u16), ConfigError> {
    let bad = || ConfigError::Invalid {
        section: "input",
        field: "wmm_date",
        message: format!("expected a date YYYY-MM-DD, got {text:?}"),
    };
    let mut parts = text.split('-');
    let (Some(y), Some(m), Some(d), None) =
        (parts.next(), parts.next(), parts.next(), parts.next())
    else {
        return Err(bad());
    };
    let (y, m, d): (i32, u32, u32) = (
        y.parse().map_err(|_| bad())?,
        m.parse().map_err(|_| bad())?,
        d.parse().map_err(|_| bad())?,
    );
    let leap = (y % 4 == 0 && y % 100 != 0) || y % 400 == 0;
    let days = [
        31,
        if leap { 29 } else { 28 },
        31,
        30,
        31,
        30,
        31,
        31,
        30,
        31,
        30,
        31,
    ];
    if !(1..=12).contains(&m) || d == 0 || d > days[(m - 1) as usize] {
        return Err(bad());
    }
    let ordinal: u32 = days[..(m - 1) as usize].iter().sum::<u32>() + d;
    Ok((y, ordinal as u16))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_config_round_trips_and_validates() {
        let cfg = EstimatorConfig::default();
        cfg.validate().expect("defaults are valid");
        let back: EstimatorConfig = toml::from_str(&cfg.to_toml()).expect("parse");
        assert_eq!(back, cfg);
    }

    #[test]
    fn unknown_field_is_an_error_naming_it() {
        let err = toml::from_str::<EstimatorConfig>("[process]\ngyro_nosie = 1.0\n")
            .expect_err("unknown");
        assert!(err.to_string().contains("gyro_nosie"), "{err}");
    }

    #[test]
    fn dates_parse_to_ordinals() {
        assert_eq!(parse_date("2026-07-01").expect("date"), (2026, 182));
        assert_eq!(parse_date("2024-12-31").expect("date"), (2024, 366));
        assert!(parse_date("2026-02-30").is_err());
    }
}
