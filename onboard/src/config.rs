//! The estimator configuration ([`spinatt_estimator::config`]) and its file: TOML, validated
//! on reading.

pub use spinatt_estimator::config::*;
use std::path::Path;

/// Reading and writing an [`EstimatorConfig`] as TOML.
pub trait ConfigFile: Sized {
    /// Reads and validates a configuration file.
    fn from_file(path: &Path) -> Result<Self, ConfigError>;
    /// Parses and validates a configuration (`name` says where it came from in messages).
    fn from_toml_str(name: &str, text: &str) -> Result<Self, ConfigError>;
    /// The configuration as TOML text.
    fn to_toml(&self) -> String;
}

impl ConfigFile for EstimatorConfig {
    fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&path.display().to_string(), &text)
    }

    fn from_toml_str(name: &str, text: &str) -> Result<Self, ConfigError> {
        let cfg: Self = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: name.to_string(),
            message: e.to_string(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bad_value_names_the_file_section_and_field() {
        let err =
            EstimatorConfig::from_toml_str("run.toml", "[rbf]\nwindow = 3\n").expect_err("invalid");
        let text = err.to_string();
        assert!(text.contains("[rbf]") && text.contains("window"), "{text}");
        let err = EstimatorConfig::from_toml_str("run.toml", "[process\n").expect_err("syntax");
        assert!(err.to_string().contains("run.toml"), "{err}");
    }

    #[test]
    fn written_configuration_reads_back() {
        let mut cfg = EstimatorConfig::default();
        cfg.low_dynamic.window_s = 0.75;
        let back = EstimatorConfig::from_toml_str("x", &cfg.to_toml()).expect("parse");
        assert_eq!(back, cfg);
    }
}
