//! Entry points of the fuzz targets (`tests/fuzz`, `cargo fuzz run … -s none`) and of their
//! bounded pass in the test suite: each takes arbitrary bytes, must never panic, and checks
//! what must hold whatever the input.

use crate::calibration::CalibrationFile;
use crate::calibration::{Calibration, Calibrator};
use crate::config::ConfigFile;
use crate::config::EstimatorConfig;
use crate::csvio::CsvReader;

/// At most this many rows of one input go through the estimator.
const MAX_ROWS: usize = 2_000;

fn assert_finite(e: &crate::estimator::Estimate) {
    let q = e.q_ned_from_body;
    assert!(
        [q.w, q.i, q.j, q.k].iter().all(|v| v.is_finite())
            && e.euler_rad.iter().all(|v| v.is_finite())
            && e.gyro_bias_rad_s.iter().all(|v| v.is_finite())
            && e.p_diag.iter().all(|v| v.is_finite())
            && e.mu.is_finite(),
        "the estimator emitted a non-finite state: {e:?}"
    );
}

/// The CSV reader, strict and skipping bad rows, then the estimator's front end and filter on
/// what it accepted: never a panic, never a non-finite estimate.
/// True when the input got through the reader to the estimator.
pub fn csv(data: &[u8]) -> bool {
    csv_inner(data).unwrap_or(false)
}

fn csv_inner(data: &[u8]) -> Option<bool> {
    let mut stepped = false;
    for skip in [false, true] {
        let Ok(reader) = CsvReader::new("fuzz.csv", std::io::Cursor::new(data)) else {
            continue;
        };
        let mut reader = if skip { reader.skip_bad_rows() } else { reader };
        let Ok(mut est) = crate::build_estimator(
            crate::DEFAULT_ESTIMATOR,
            &EstimatorConfig::default(),
            Calibrator::new(&Calibration::default()).ok()?,
        ) else {
            continue;
        };
        for _ in 0..MAX_ROWS {
            match reader.next_row() {
                Ok(Some(row)) => {
                    stepped = true;
                    if let Ok(e) = est.step(&row.sample) {
                        assert_finite(e);
                    }
                }
                Ok(None) | Err(_) => break,
            }
        }
    }
    Some(stepped)
}

/// The configuration and calibration loaders: what they accept validates and builds every
/// estimator, whose first steps stay finite.
/// True when the input loaded as a configuration or a calibration.
pub fn config(data: &[u8]) -> bool {
    config_inner(data).unwrap_or(false)
}

fn config_inner(data: &[u8]) -> Option<bool> {
    let text = std::str::from_utf8(data).ok()?;
    let mut loaded = false;
    if let Ok(cfg) = EstimatorConfig::from_toml_str("fuzz.toml", text) {
        loaded = true;
        assert!(
            cfg.validate().is_ok(),
            "a loaded configuration must validate"
        );
        for name in crate::ESTIMATOR_NAMES {
            if let Ok(mut est) =
                crate::build_estimator(name, &cfg, Calibrator::new(&Calibration::default()).ok()?)
            {
                for s in samples() {
                    if let Ok(e) = est.step(&s) {
                        assert_finite(e);
                    }
                }
            }
        }
    }
    if let Ok(cal) = Calibration::from_toml_str("fuzz-calibration.toml", text) {
        loaded = true;
        let mut cfg = EstimatorConfig::default();
        // A [noise] or [timing] section that makes the configuration invalid is refused, not
        // run.
        let cfg_ok = cal.apply_to_config(&mut cfg).is_ok();
        if cfg_ok
            && let Ok(c) = Calibrator::new(&cal)
            && let Ok(mut est) = crate::build_estimator(crate::DEFAULT_ESTIMATOR, &cfg, c)
        {
            for s in samples() {
                if let Ok(e) = est.step(&s) {
                    assert_finite(e);
                }
            }
        }
    }
    Some(loaded)
}

/// Two seconds at rest, level, at 100 Hz, a GPS fix every 10th sample.
fn samples() -> impl Iterator<Item = shared::sample::SensorSample> {
    (0..200u64).map(|i| shared::sample::SensorSample {
        imu: shared::sample::ImuSample {
            stamp_ns: (i + 1) * 10_000_000,
            gyr_body_rad_s: [0.01, -0.02, 0.5],
            acc_body_m_s2: [0.0, 0.0, -9.81],
            mag_body_ut: Some([20.0, 0.0, 45.0]),
        },
        gps: (i % 10 == 0).then_some(shared::sample::GpsEpoch::Fix(shared::sample::GpsFix {
            lat_deg: 48.0,
            lon_deg: 11.0,
            alt_m: 500.0,
            vel_ned_m_s: [0.0, 0.0, 0.0],
        })),
    })
}
