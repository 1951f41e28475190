//! Attitude estimation for small spinning vehicles with a low-cost MEMS IMU and GPS: the
//! paper's method (Wang, Meng, Guan 2020, "AUKF-RBF") and its baselines behind one
//! [`estimator::Estimator`] trait, with their models, parameters and the sensor calibration
//! they apply. Equation numbers in comments are the paper's.
//!
//! Depends on nalgebra, serde and thiserror only: no I/O, no clock, no network. Files
//! (configuration and calibration TOML), the World Magnetic Model, the simulator, replay and
//! plots live in the `onboard` crate, which also supplies the field model (declination and
//! intensity, [`estimator::DeclinationModel`]).
#![cfg_attr(not(test), warn(clippy::unwrap_used, clippy::expect_used))]

pub mod accmag;
pub mod aukf;
pub mod baselines;
pub mod calibration;
pub mod chi2;
pub mod config;
pub mod coning;
pub mod earth;
pub mod estimator;
pub mod filter_core;
pub mod math;
pub mod params;
pub mod rbf;
pub mod sample;
pub mod ukf;

use calibration::Calibrator;
use config::EstimatorConfig;
use estimator::Estimator;

pub use estimator::DeclinationModel;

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

/// Builds an estimator by name. `declination` gives the magnetic declination at the first GPS
/// fix when the configuration does not set one (`None`: 0 then).
pub fn build_estimator(
    name: &str,
    cfg: &EstimatorConfig,
    calibrator: Calibrator,
    declination: Option<DeclinationModel>,
) -> Result<Box<dyn Estimator>, BuildError> {
    use aukf::{AttitudeFilter, Variant};
    let d = declination;
    Ok(match name {
        "gyro" => Box::new(baselines::GyroOnly::new(cfg, calibrator, d)),
        "accmag" => Box::new(baselines::AccMag::new(cfg, calibrator, d)),
        "cf" => Box::new(baselines::Complementary::new(cfg, calibrator, d)),
        "ekf" => Box::new(AttitudeFilter::new_ekf(cfg, calibrator, d)),
        "ukf" => Box::new(AttitudeFilter::new(Variant::Ukf, cfg, calibrator, d)?),
        "ukf-rbf" => Box::new(AttitudeFilter::new(Variant::UkfRbf, cfg, calibrator, d)?),
        "aukf" => Box::new(AttitudeFilter::new(Variant::Aukf, cfg, calibrator, d)?),
        "aukf-rbf" => Box::new(AttitudeFilter::new(Variant::AukfRbf, cfg, calibrator, d)?),
        "aukf-fallback" => Box::new(AttitudeFilter::new(
            Variant::AukfFallback,
            cfg,
            calibrator,
            d,
        )?),
        other => return Err(BuildError::UnknownEstimator(other.to_string())),
    })
}
