//! Estimator configuration (TOML). Every field carries its unit; every default is a physical
//! statement about a calibrated low-cost MEMS IMU and a single-antenna GPS, not a fit to a file.

pub use crate::aukf::params::{
    AdaptiveConfig, CourseConfig, FallbackConfig, HighDynamicConfig, LowDynamicConfig,
    ProcessConfig, SwitchingConfig,
};
pub use crate::baselines::ComplementaryConfig;
use crate::params::{ParamError, positive};
pub use crate::rbf::RbfConfig;
use crate::ukf::UkfParams;
use serde::{Deserialize, Serialize};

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

/// The whole estimator configuration.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EstimatorConfig {
    pub ukf: UkfParams,
    pub process: ProcessConfig,
    pub low_dynamic: LowDynamicConfig,
    pub high_dynamic: HighDynamicConfig,
    pub course: CourseConfig,
    pub switching: SwitchingConfig,
    pub adaptive: AdaptiveConfig,
    pub rbf: RbfConfig,
    pub fallback: FallbackConfig,
    pub input: InputConfig,
    pub complementary: ComplementaryConfig,
}

impl EstimatorConfig {
    /// Every section by its own rules; an error names the section and the field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let at = |section: &'static str| move |e: ParamError| e.in_section(section);
        self.ukf.validate().map_err(at("ukf"))?;
        self.process.validate().map_err(at("process"))?;
        self.low_dynamic.validate().map_err(at("low_dynamic"))?;
        self.high_dynamic.validate().map_err(at("high_dynamic"))?;
        self.course.validate().map_err(at("course"))?;
        self.switching.validate().map_err(at("switching"))?;
        self.adaptive.validate().map_err(at("adaptive"))?;
        self.rbf.validate().map_err(at("rbf"))?;
        self.fallback.validate().map_err(at("fallback"))?;
        self.complementary.validate().map_err(at("complementary"))?;
        positive("max_gap_s", self.input.max_gap_s).map_err(at("input"))?;
        parse_date(&self.input.wmm_date).map(|_| ())
    }
}

/// The first parameter of `new` that differs from `old` and takes effect only when an estimator
/// is made (sizes, sigma-point weights, the integrator, the input checks, the initial state);
/// `None` when every change can be made between two steps.
pub fn restart_needed(old: &EstimatorConfig, new: &EstimatorConfig) -> Option<&'static str> {
    let (a, b) = (&old.process, &new.process);
    if old.ukf != new.ukf {
        Some("ukf (the sigma-point weights)")
    } else if old.rbf != new.rbf {
        Some("rbf (the network's buffers)")
    } else if old.input != new.input {
        Some("input (the input checks and the declination)")
    } else if a.coning != b.coning
        || a.subsampling != b.subsampling
        || a.gyro_samples != b.gyro_samples
        || a.accel_samples != b.accel_samples
    {
        Some("process.coning/subsampling/gyro_samples/accel_samples (the integrators)")
    } else if a.initial_tilt_sigma_deg != b.initial_tilt_sigma_deg
        || a.initial_yaw_sigma_deg != b.initial_yaw_sigma_deg
        || a.initial_bias_sigma_deg_s != b.initial_bias_sigma_deg_s
        || a.initial_spin_scale_sigma != b.initial_spin_scale_sigma
    {
        Some("process.initial_* (the initial state)")
    } else {
        None
    }
}

impl ParamError {
    /// The error as the configuration's, naming the section.
    pub fn in_section(self, section: &'static str) -> ConfigError {
        ConfigError::Invalid {
            section,
            field: self.field,
            message: self.message,
        }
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
        let back: EstimatorConfig =
            toml::from_str(&toml::to_string_pretty(&cfg).expect("serialise")).expect("parse");
        assert_eq!(back, cfg);
    }

    #[test]
    fn unknown_field_is_an_error_naming_it() {
        let err = toml::from_str::<EstimatorConfig>("[process]\ngyro_nosie = 1.0\n")
            .expect_err("unknown");
        assert!(err.to_string().contains("gyro_nosie"), "{err}");
    }

    /// A bad course parameter is an error naming its section and field.
    #[test]
    fn a_bad_course_parameter_names_section_and_field() {
        for (toml_text, field) in [
            ("[course]\nmount_yaw_deg = nan\n", "mount_yaw_deg"),
            ("[course]\nmount_yaw_deg = 270.0\n", "mount_yaw_deg"),
            ("[course]\nsigma_deg = 0.0\n", "sigma_deg"),
            ("[course]\nmin_speed_m_s = -1.0\n", "min_speed_m_s"),
        ] {
            let cfg: EstimatorConfig = toml::from_str(toml_text).expect("parses");
            let err = cfg.validate().expect_err("invalid").to_string();
            assert!(
                err.contains("[course]") && err.contains(field),
                "{toml_text}: {err}"
            );
        }
    }

    #[test]
    fn dates_parse_to_ordinals() {
        assert_eq!(parse_date("2026-07-01").expect("date"), (2026, 182));
        assert_eq!(parse_date("2024-12-31").expect("date"), (2024, 366));
        assert!(parse_date("2026-02-30").is_err());
    }
}
