//! Raw sensor samples as they enter the estimator (before calibration).

use serde::{Deserialize, Serialize};

/// One IMU sample: rate gyro, accelerometer and (optional) magnetometer, body (sensor) axes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ImuSample {
    /// Sample time, nanoseconds since the start of the run.
    pub stamp_ns: u64,
    /// Angular rate of the body with respect to inertial space, body axes, rad/s.
    pub gyr_body_rad_s: [f64; 3],
    /// Specific force, body axes, m/s² (level and at rest with z down: z ≈ −9.81).
    pub acc_body_m_s2: [f64; 3],
    /// Magnetic flux density, body axes, µT; `None` when the device has no magnetometer.
    pub mag_body_ut: Option<[f64; 3]>,
}

/// A GPS position and velocity fix (WGS-84, NED velocity).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GpsFix {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub alt_m: f64,
    pub vel_ned_m_s: [f64; 3],
}

/// What the GPS receiver reported at one epoch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum GpsEpoch {
    /// A fix was available.
    Fix(GpsFix),
    /// The receiver reported no fix (an outage epoch).
    NoFix,
}

/// One row of input: an IMU sample and, when a GPS epoch arrived with it, that epoch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SensorSample {
    pub imu: ImuSample,
    pub gps: Option<GpsEpoch>,
}

impl SensorSample {
    /// The fix carried by this sample, if a GPS epoch with a fix arrived with it.
    pub fn gps_fix(&self) -> Option<&GpsFix> {
        match &self.gps {
            Some(GpsEpoch::Fix(fix)) => Some(fix),
            _ => None,
        }
    }
}

/// A magnetometer slower than the IMU (PX4's HIGHRES_IMU, most IIO or I²C magnetometers, blank
/// field cells) gives the field on some samples only: each field sample stands for the time
/// since the previous one, so that a window's mean field, or a filter's correction per second,
/// is the same at any magnetometer rate — but for no more than `MAX_S` after a pause.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct FieldHold {
    since_s: f64,
}

impl FieldHold {
    pub(crate) const MAX_S: f64 = 1.0;

    /// One IMU sample of `dt_s` has passed.
    pub(crate) fn tick(&mut self, dt_s: f64) {
        self.since_s += dt_s;
    }

    /// A field sample: the time it stands for (since the previous one, at most `MAX_S`).
    pub(crate) fn take(&mut self) -> f64 {
        std::mem::take(&mut self.since_s).min(Self::MAX_S)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sensor_sample_round_trips_through_json() {
        let sample = SensorSample {
            imu: ImuSample {
                stamp_ns: 10_000_000,
                gyr_body_rad_s: [0.1, -0.2, 0.3],
                acc_body_m_s2: [0.0, 0.0, -9.81],
                mag_body_ut: Some([20.0, 1.0, 45.0]),
            },
            gps: Some(GpsEpoch::Fix(GpsFix {
                lat_deg: 41.8,
                lon_deg: 123.4,
                alt_m: 50.0,
                vel_ned_m_s: [10.0, 0.5, 0.0],
            })),
        };
        let text = serde_json::to_string(&sample).expect("serialise");
        let back: SensorSample = serde_json::from_str(&text).expect("parse");
        assert_eq!(back, sample);
        assert_eq!(back.gps_fix().map(|f| f.lat_deg), Some(41.8));
    }
}
