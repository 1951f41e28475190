//! Sensor calibration ([`spinatt_estimator::calibration`]) and its file: TOML, one section
//! per sensor.

pub use spinatt_estimator::calibration::*;
use std::path::Path;

/// Reading and writing a [`Calibration`] as TOML.
pub trait CalibrationFile: Sized {
    /// Reads a calibration TOML file.
    fn from_file(path: &Path) -> Result<Self, CalibrationError>;
    /// Parses a calibration (`name` says where it came from in messages).
    fn from_toml_str(name: &str, text: &str) -> Result<Self, CalibrationError>;
    /// The calibration as TOML text.
    fn to_toml(&self) -> String;
    /// Reads `path` if it exists (else the identity), for a command that replaces one section.
    fn load_or_default(path: &Path) -> Result<Self, CalibrationError>;
}

impl CalibrationFile for Calibration {
    fn from_file(path: &Path) -> Result<Self, CalibrationError> {
        let text = std::fs::read_to_string(path).map_err(|source| CalibrationError::Read {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&path.display().to_string(), &text)
    }

    fn from_toml_str(name: &str, text: &str) -> Result<Self, CalibrationError> {
        toml::from_str(text).map_err(|e| CalibrationError::Parse {
            path: name.to_string(),
            message: e.to_string(),
        })
    }

    fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }

    fn load_or_default(path: &Path) -> Result<Self, CalibrationError> {
        if path.exists() {
            Self::from_file(path)
        } else {
            Ok(Self::default())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_file_is_the_identity_and_a_bad_one_names_itself() {
        let dir = std::env::temp_dir().join(format!("spinatt-cal-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let missing = dir.join("none.toml");
        assert_eq!(
            Calibration::load_or_default(&missing).expect("identity"),
            Calibration::default()
        );
        let bad = dir.join("bad.toml");
        std::fs::write(&bad, "[gyro]\nbias_deg_s = [1.0, 2.0]\n").expect("write");
        let err = Calibration::from_file(&bad).expect_err("two values for three axes");
        assert!(err.to_string().contains("bad.toml"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
