//! Which gate and which adaptation each kind of update gets.

use crate::config::EstimatorConfig;

/// Which measurement an update belongs to (each has its own gate).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Slot {
    Low,
    Mag,
    High,
    /// The GPS course as the spin axis' heading; `adapt`: μ may adapt to it (the vehicle
    /// drives straight and the GPS velocity agrees with the IMU: `fuse::course`).
    Course {
        adapt: bool,
    },
    Fallback,
}

impl Slot {
    /// The NIS above which an update is an outlier, made with R scaled up to sit on the gate
    /// (a Huber-like bound on what one measurement can do).
    pub fn nis_gate(self, cfg: &EstimatorConfig) -> f64 {
        match self {
            Self::Low | Self::Mag | Self::Course { .. } | Self::Fallback => {
                cfg.low_dynamic.nis_gate
            }
            Self::High => cfg.high_dynamic.nis_gate,
        }
    }

    /// μ only where an excess of the innovation can be a model error: the GPS specific force
    /// (the paper's high-dynamic measurement). The accelerometer's tilt and the
    /// magnetometer's heading are wrong exactly when the body accelerates or the field is
    /// disturbed — adapting to their innovations would trust them most when they are worst
    /// (a magnet near the sensor: 38° of heading error on a shared trial).
    ///
    /// The course adapts too: it is right while the vehicle drives straight whatever the
    /// gyro does, so a heading that keeps disagreeing with it is the prediction's error (a
    /// g-sensitive gyro's drift about the vertical, which no body-fixed bias can follow).
    pub fn adapts(self) -> bool {
        matches!(self, Self::High | Self::Course { adapt: true })
    }

    /// An update beyond the gate is dropped, not bounded: a course that far off the heading
    /// is a spin axis that does not point along the travel, and bounding it would pull the
    /// heading by the gate's worth at every update.
    pub fn drops_outliers(self) -> bool {
        matches!(self, Self::Course { .. })
    }
}
