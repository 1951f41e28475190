//! Onboard attitude estimation for small spinning vehicles with a low-cost MEMS IMU and GPS.
//!
//! The paper's method (Wang, Meng, Guan 2020, "AUKF-RBF") and its baselines behind one
//! [`estimator::Estimator`] trait, a simulator of the paper's experiments, CSV replay and
//! evaluation. Equation numbers in comments are the paper's.
#![cfg_attr(not(test), warn(clippy::unwrap_used, clippy::expect_used))]

pub mod accmag;
pub mod aukf;
pub mod baselines;
pub mod calibrate;
pub mod calibration;
pub mod config;
pub mod coning;
pub mod earth;
pub mod estimator;
pub mod filter_core;
#[doc(hidden)]
pub mod fuzzing;
pub mod math;
pub mod plot;
pub mod rbf;
pub mod ukf;
pub mod wmm;

use calibration::Calibrator;
use config::EstimatorConfig;
use estimator::Estimator;

/// The estimator names, in report order; `aukf-rbf` (the paper's method) is the default.
pub const ESTIMATOR_NAMES: [&str; 9] = [
    "gyro",
    "accmag",
    "cf",
    "ekf",
    "ukf",
    "ukf-rbf",
    "aukf",
    "aukf-rbf",
    "aukf-fallback",
];

/// The default estimator.
pub const DEFAULT_ESTIMATOR: &str = "aukf-rbf";

#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    #[error("unknown estimator {0:?}; expected one of {names}", names = ESTIMATOR_NAMES.join(", "))]
    UnknownEstimator(String),
    #[error(transparent)]
    Ukf(#[from] ukf::UkfError),
}

/// Builds an estimator by name.
pub fn build_estimator(
    name: &str,
    cfg: &EstimatorConfig,
    calibrator: Calibrator,
) -> Result<Box<dyn Estimator>, BuildError> {
    use aukf::{AttitudeFilter, Variant};
    Ok(match name {
        "gyro" => Box::new(baselines::GyroOnly::new(cfg, calibrator)),
        "accmag" => Box::new(baselines::AccMag::new(cfg, calibrator)),
        "cf" => Box::new(baselines::Complementary::new(cfg, calibrator)),
        "ekf" => Box::new(AttitudeFilter::new_ekf(cfg, calibrator)),
        "ukf" => Box::new(AttitudeFilter::new(Variant::Ukf, cfg, calibrator)?),
        "ukf-rbf" => Box::new(AttitudeFilter::new(Variant::UkfRbf, cfg, calibrator)?),
        "aukf" => Box::new(AttitudeFilter::new(Variant::Aukf, cfg, calibrator)?),
        "aukf-rbf" => Box::new(AttitudeFilter::new(Variant::AukfRbf, cfg, calibrator)?),
        "aukf-fallback" => Box::new(AttitudeFilter::new(Variant::AukfFallback, cfg, calibrator)?),
        other => return Err(BuildError::UnknownEstimator(other.to_string())),
    })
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
