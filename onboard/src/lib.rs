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
pub mod capture;
pub mod compare;
pub mod csvio;
pub mod eval;
pub mod sim;
pub mod source;
pub mod telemetry;

/// The writer named in the files the onboard writes (MCAP header `library`).
pub const WRITER: &str = concat!("spinatt-onboard ", env!("CARGO_PKG_VERSION"));
