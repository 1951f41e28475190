//! Onboard attitude estimation for small spinning vehicles with a low-cost MEMS IMU and GPS.
//!
//! The estimators themselves (the paper's AUKF-RBF and its baselines) are the
//! `spinatt-estimator` crate (`onboard/estimator/`), re-exported here; this crate adds what
//! runs them: device and file sources, calibration fits, configuration and calibration files,
//! the World Magnetic Model, a simulator of the paper's experiments, replay, evaluation, plots
//! and the telemetry link.
#![cfg_attr(not(test), warn(clippy::unwrap_used, clippy::expect_used))]

pub use spinatt_estimator::{
    BuildError, DEFAULT_ESTIMATOR, ESTIMATOR_NAMES, accmag, aukf, baselines, coning, earth,
    estimator, filter_core, math, params, rbf, sample, ukf,
};

pub mod calibrate;
pub mod calibration;
pub mod config;
#[doc(hidden)]
pub mod fuzzing;
pub mod live_params;
pub mod plot;
pub mod wmm;

use calibration::Calibrator;
use config::EstimatorConfig;
use estimator::Estimator;

/// Builds an estimator by name, with the World Magnetic Model's declination at the first GPS
/// fix when the configuration gives none.
pub fn build_estimator(
    name: &str,
    cfg: &EstimatorConfig,
    calibrator: Calibrator,
) -> Result<Box<dyn Estimator>, BuildError> {
    spinatt_estimator::build_estimator(name, cfg, calibrator, Some(wmm::model_field))
}

/// One estimator as run by `eval` and `compare`: its `name`, the configuration it runs with and
/// the `label` it is reported under (the name, or `NAME:STEM` for one given its own
/// configuration file, so that settings of one estimator can be compared).
#[derive(Debug, Clone)]
pub struct EstimatorSetup {
    pub label: String,
    pub name: String,
    pub cfg: EstimatorConfig,
}

/// `NAME` or `NAME:CONFIG.toml` (an estimator with its own configuration file), as
/// `--estimator` takes it: the name (one of `ESTIMATOR_NAMES`) and the file, if any.
pub fn parse_estimator_arg(text: &str) -> Result<(String, Option<std::path::PathBuf>), String> {
    let (name, file) = match text.split_once(':') {
        Some((n, f)) => (n, Some(f)),
        None => (text, None),
    };
    if !ESTIMATOR_NAMES.contains(&name) {
        return Err(format!(
            "unknown estimator {name:?}: expected one of {} (or NAME:CONFIG.toml)",
            ESTIMATOR_NAMES.join(", ")
        ));
    }
    match file {
        Some("") => Err(format!(
            "{text:?}: expected a configuration file after the ':'"
        )),
        Some(f) => Ok((name.to_string(), Some(f.into()))),
        None => Ok((name.to_string(), None)),
    }
}

/// The label of `name` run with `file` (`NAME:STEM`), or the name alone; a label already
/// in `taken` gets `#2`, `#3`, … so that every row of a table is told apart.
pub fn estimator_label(name: &str, file: Option<&std::path::Path>, taken: &[String]) -> String {
    let base = match file.and_then(|f| f.file_stem()) {
        Some(stem) => format!("{name}:{}", stem.to_string_lossy()),
        None => name.to_string(),
    };
    let mut label = base.clone();
    let mut k = 2;
    while taken.contains(&label) {
        label = format!("{base}#{k}");
        k += 1;
    }
    label
}

pub mod capture;
pub mod compare;
pub mod csvio;
pub mod eval;
pub mod sim;
pub mod source;
pub mod telemetry;

/// The writer named in the files the onboard writes (MCAP header `library`).
pub const WRITER: &str = concat!("spinatt-onboard ", env!("CARGO_PKG_VERSION"));

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn an_estimator_argument_is_a_name_and_maybe_its_configuration() {
        assert_eq!(parse_estimator_arg("ukf"), Ok(("ukf".into(), None)));
        assert_eq!(
            parse_estimator_arg("aukf-rbf:tau2.toml"),
            Ok(("aukf-rbf".into(), Some("tau2.toml".into())))
        );
        let e = parse_estimator_arg("ufk").expect_err("unknown");
        assert!(
            e.contains("unknown estimator \"ufk\"") && e.contains("aukf-rbf"),
            "{e}"
        );
        assert!(parse_estimator_arg("ukf:").is_err());
    }

    #[test]
    fn labels_tell_every_estimator_apart() {
        let mut taken = Vec::new();
        for (name, file) in [
            ("ukf", None),
            ("ukf", None),
            ("aukf-rbf", Some(Path::new("cfg/tau2.toml"))),
            ("aukf-rbf", Some(Path::new("other/tau2.toml"))),
        ] {
            let label = estimator_label(name, file, &taken);
            taken.push(label);
        }
        assert_eq!(taken, ["ukf", "ukf#2", "aukf-rbf:tau2", "aukf-rbf:tau2#2"]);
    }
}
