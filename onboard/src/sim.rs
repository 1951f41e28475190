//! A deterministic simulator of the paper's experiments, writing the sensor CSV format.
//!
//! - `high-dynamic` (Section 4.2): a single-axis rotating table on a car. The table spins the
//!   sensor about its x (roll) axis in steps up to 1080 °/s; the car drives over an overpass
//!   (pitch changes) and turns with sideslip (yaw changes); GPS at 10 Hz with an outage from
//!   40 s to 50 s.
//! - `low-dynamic` (Section 4.1): a hand-held sensor, slow rotations, small hand accelerations.
//!
//! Truth is analytic (smooth steps), the body rate comes from the truth attitude by central
//! differences at ±10 µs, specific force from the velocity derivative with the Coriolis and
//! transport terms of (26), and the sensor errors follow the models (1)–(6) forward.

use crate::calibration::Calibration;
use crate::csvio::TruthRow;
use crate::earth::{earth_rate_ned, gravity_m_s2, lat_lon_rates, transport_rate_ned};
use crate::math::{Quat, Vec3, quat_from_euler_zyx, rotvec_between};
use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};
use shared::{GpsEpoch, GpsFix, ImuSample, SensorSample, s_to_stamp};
use std::f64::consts::PI;

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error(
        "unknown scenario {0:?}; expected high-dynamic or low-dynamic (or a scenario TOML file)"
    )]
    UnknownScenario(String),
    #[error("scenario file {path}: {message}")]
    File { path: String, message: String },
    #[error("scenario {field}: {message}")]
    Invalid {
        field: &'static str,
        message: String,
    },
}

/// What moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MotionKind {
    /// A rotating table on a car (Section 4.2).
    TableOnCar,
    /// A hand-held sensor (Section 4.1).
    HandHeld,
    /// A hand-held sensor swept by tens of centimetres at 0.35–0.95 Hz (linear accelerations
    /// of 4 m/s² RMS, up to 7, as in BROAD's fast-translation trials), turning as `hand-held`
    /// does.
    Translation,
    /// A rate table: each body axis in turn vertical, constant rates `table_rates_deg_s` in both
    /// directions (the paper's initial calibration), reoriented smoothly between axes.
    Turntable,
    /// Static positions with each body axis down and up (`six_position_hold_s` each).
    SixPosition,
    /// Static positions at twelve orientations that are not aligned with any axis (a sensor
    /// held by hand against whatever is at hand), `hold_s` each.
    MultiPosition,
    /// Slow tumbling through all orientations (magnetometer ellipsoid fit).
    MagRotation,
    /// Level, spinning about the body x (roll) axis at `spin_steps` (compounded calibration).
    SpinCoupling,
    /// Level and at rest (Allan variance).
    Static,
}

/// How the gyro reports rate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GyroOutput {
    /// The rate at the sample instant.
    #[default]
    Instantaneous,
    /// The mean rate over the sample period (an integrating gyro: exact increments / dt).
    IntervalAverage,
}

/// Sensor errors, the forward models of (1)–(6) and the GPS.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorErrors {
    /// σ of the residual constant gyro bias drawn per seed, °/s (ignored when `gyro_bias_deg_s` is set).
    pub gyro_bias_sigma_deg_s: f64,
    /// Fixed gyro bias b_g, °/s.
    pub gyro_bias_deg_s: Option<[f64; 3]>,
    /// σ of the residual scale-factor error drawn per seed (fraction).
    pub gyro_scale_sigma: f64,
    /// Fixed gyro scale factors k_g (diagonal of S_g).
    pub gyro_scale: Option<[f64; 3]>,
    /// σ of the misalignments σ_ij drawn per seed, °.
    pub gyro_misalignment_sigma_deg: f64,
    /// Gyro white noise density, °/s/√Hz.
    pub gyro_noise_density_deg_s_sqrt_hz: f64,
    /// Gauss–Markov bias drift: σ (°/s) and correlation time (s).
    pub gyro_drift_sigma_deg_s: f64,
    pub gyro_drift_tau_s: f64,
    /// σ of the accelerometer offset drawn per seed, m/s².
    pub accel_bias_sigma_m_s2: f64,
    /// σ of the accelerometer scale error drawn per seed (fraction).
    pub accel_scale_sigma: f64,
    /// σ of the accelerometer non-orthogonality drawn per seed, °.
    pub accel_nonorthogonality_sigma_deg: f64,
    /// Accelerometer white noise density, m/s²/√Hz.
    pub accel_noise_density_m_s2_sqrt_hz: f64,
    /// σ of the residual magnetometer hard iron drawn per seed, µT.
    pub mag_hard_iron_sigma_ut: f64,
    /// σ of the residual soft-iron matrix entries drawn per seed (fraction).
    pub mag_soft_iron_sigma: f64,
    /// Magnetometer noise σ per sample, µT.
    pub mag_noise_ut: f64,
    /// GPS position noise σ (horizontal), m.
    pub gps_position_sigma_m: f64,
    /// GPS velocity noise σ per axis, m/s.
    pub gps_velocity_sigma_m_s: f64,
    /// GPS latency: the fix that arrives at t describes t − latency, s.
    pub gps_latency_s: f64,
    /// GPS antenna position from the IMU in vehicle axes (x forward, y right, z down), m.
    pub lever_arm_m: [f64; 3],
    /// Vibration: σ of random specific force (m/s²) and of random rate (°/s), per sample.
    pub vibration_accel_m_s2: f64,
    pub vibration_rate_deg_s: f64,
    /// A sinusoidal vibration (engine, table imbalance): amplitude m/s² at `vibration_freq_hz`.
    pub vibration_sine_m_s2: f64,
    pub vibration_freq_hz: f64,
    pub gyro_output: GyroOutput,
    /// Cross-axis coupling of the spin: the y and z gyros read c·ω_x² more (s/rad), before
    /// (1): ω̃ = S_g (ω + Δω) + b_g with Δω = [0, c_y ω_x², c_z ω_x²].
    pub gyro_spin_coupling_s_rad: [f64; 2],
    /// Model mismatch the estimator does not model (for the mismatch scenarios):
    /// g-sensitivity of the gyro, °/s per g of specific force, on every axis (ω̃ += k f / g₀).
    pub gyro_g_sensitivity_deg_s_per_g: f64,
    /// A temperature-driven bias ramp, °/s per minute, per axis.
    pub gyro_bias_ramp_deg_s_per_min: [f64; 3],
    /// Windows [start, end] (s) in which the vibration is `vibration_burst_factor` times
    /// stronger.
    pub vibration_bursts_s: Vec<[f64; 2]>,
    pub vibration_burst_factor: f64,
    /// Windows in which the GPS velocity noise is `gps_velocity_burst_factor` times larger.
    pub gps_velocity_bursts_s: Vec<[f64; 2]>,
    pub gps_velocity_burst_factor: f64,
    /// Windows in which a field is added to the magnetometer, body axes (a magnet, a motor), µT.
    pub mag_disturbances_s: Vec<[f64; 2]>,
    pub mag_disturbance_ut: [f64; 3],
    /// Windows [start, end] (s) in which a field fixed in the world is added, NED, µT: the
    /// field the sensor sees shifts (carried near a steel structure, into another room). Each
    /// window's edges ramp over `mag_world_ramp_s` (a raised cosine).
    pub mag_world_disturbances_s: Vec<[f64; 2]>,
    pub mag_world_disturbance_ned_ut: [f64; 3],
    pub mag_world_ramp_s: f64,
    /// The IMU's samples (gyro, accelerometer, magnetometer) describe the motion this long
    /// before their stamps (a sensor's filter delay), s.
    pub imu_delay_s: f64,
}

fn in_windows(windows: &[[f64; 2]], t: f64) -> bool {
    windows.iter().any(|w| t >= w[0] && t < w[1])
}

/// How much of a windowed effect is on at `t`: 1 inside [start, end], rising over `ramp_s`
/// before the start and falling over `ramp_s` after the end as a raised cosine, else 0.
pub fn ramped_share(windows: &[[f64; 2]], ramp_s: f64, t: f64) -> f64 {
    windows
        .iter()
        .map(|w| {
            let outside_s = (w[0] - t).max(t - w[1]);
            if outside_s <= 0.0 {
                1.0
            } else if outside_s < ramp_s {
                0.5 + 0.5 * (PI * outside_s / ramp_s).cos()
            } else {
                0.0
            }
        })
        .fold(0.0, f64::max)
}

impl Default for SensorErrors {
    /// A low-cost MEMS IMU after the paper's calibration: small residual errors.
    fn default() -> Self {
        Self {
            gyro_bias_sigma_deg_s: 0.05,
            gyro_bias_deg_s: None,
            gyro_scale_sigma: 3e-4,
            gyro_scale: None,
            gyro_misalignment_sigma_deg: 0.02,
            gyro_noise_density_deg_s_sqrt_hz: 0.01,
            gyro_drift_sigma_deg_s: 0.02,
            gyro_drift_tau_s: 200.0,
            accel_bias_sigma_m_s2: 0.02,
            accel_scale_sigma: 5e-4,
            accel_nonorthogonality_sigma_deg: 0.02,
            accel_noise_density_m_s2_sqrt_hz: 0.0015,
            mag_hard_iron_sigma_ut: 0.3,
            mag_soft_iron_sigma: 0.005,
            mag_noise_ut: 0.2,
            gps_position_sigma_m: 1.5,
            gps_velocity_sigma_m_s: 0.05,
            gps_latency_s: 0.05,
            lever_arm_m: [0.0; 3],
            vibration_accel_m_s2: 0.1,
            vibration_rate_deg_s: 0.05,
            vibration_sine_m_s2: 0.1,
            vibration_freq_hz: 31.0,
            gyro_output: GyroOutput::Instantaneous,
            gyro_spin_coupling_s_rad: [0.0; 2],
            gyro_g_sensitivity_deg_s_per_g: 0.0,
            gyro_bias_ramp_deg_s_per_min: [0.0; 3],
            vibration_bursts_s: Vec::new(),
            vibration_burst_factor: 1.0,
            gps_velocity_bursts_s: Vec::new(),
            gps_velocity_burst_factor: 1.0,
            mag_disturbances_s: Vec::new(),
            mag_disturbance_ut: [0.0; 3],
            mag_world_disturbances_s: Vec::new(),
            mag_world_disturbance_ned_ut: [0.0; 3],
            mag_world_ramp_s: 1.0,
            imu_delay_s: 0.0,
        }
    }
}

impl SensorErrors {
    /// The raw errors of Table 1 (biases, scale factors) with typical misalignments.
    pub fn uncalibrated() -> Self {
        Self {
            gyro_bias_deg_s: Some([-2.0511, -2.5848, -0.0043]),
            gyro_scale: Some([0.9976, 1.0033, 1.0021]),
            gyro_misalignment_sigma_deg: 0.3,
            accel_bias_sigma_m_s2: 0.2,
            accel_scale_sigma: 5e-3,
            accel_nonorthogonality_sigma_deg: 0.3,
            mag_hard_iron_sigma_ut: 10.0,
            mag_soft_iron_sigma: 0.05,
            // 0.6 °/s on y and −0.4 °/s on z at 1080 °/s of roll.
            gyro_spin_coupling_s_rad: [3.0e-5, -2.0e-5],
            ..Self::default()
        }
    }

    /// No sensor error at all: what is left of an estimator's error is its own (its models,
    /// its integration rules, the initial alignment).
    pub fn ideal() -> Self {
        Self {
            gyro_bias_sigma_deg_s: 0.0,
            gyro_scale_sigma: 0.0,
            gyro_misalignment_sigma_deg: 0.0,
            gyro_noise_density_deg_s_sqrt_hz: 0.0,
            gyro_drift_sigma_deg_s: 0.0,
            accel_bias_sigma_m_s2: 0.0,
            accel_scale_sigma: 0.0,
            accel_nonorthogonality_sigma_deg: 0.0,
            accel_noise_density_m_s2_sqrt_hz: 0.0,
            mag_hard_iron_sigma_ut: 0.0,
            mag_soft_iron_sigma: 0.0,
            mag_noise_ut: 0.0,
            gps_position_sigma_m: 0.0,
            gps_velocity_sigma_m_s: 0.0,
            gps_latency_s: 0.0,
            vibration_accel_m_s2: 0.0,
            vibration_rate_deg_s: 0.0,
            vibration_sine_m_s2: 0.0,
            ..Self::default()
        }
    }
}

/// The model-mismatch scenarios (`onboard/scenarios/*.toml`, built in by name): what the
/// estimator does not model, where μ or the RBF should earn their place.
pub const MISMATCH_SCENARIOS: [(&str, &str); 8] = [
    (
        "uncalibrated",
        include_str!("../scenarios/uncalibrated.toml"),
    ),
    ("g-sensitive", include_str!("../scenarios/g-sensitive.toml")),
    ("bias-ramp", include_str!("../scenarios/bias-ramp.toml")),
    (
        "vibration-bursts",
        include_str!("../scenarios/vibration-bursts.toml"),
    ),
    (
        "gps-noise-bursts",
        include_str!("../scenarios/gps-noise-bursts.toml"),
    ),
    (
        "mag-disturbance",
        include_str!("../scenarios/mag-disturbance.toml"),
    ),
    ("field-shift", include_str!("../scenarios/field-shift.toml")),
    (
        "fast-translation",
        include_str!("../scenarios/fast-translation.toml"),
    ),
];

/// A scenario: trajectory, rates, GPS outages and sensor errors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Scenario {
    pub motion: MotionKind,
    pub duration_s: f64,
    pub imu_rate_hz: f64,
    pub gps_rate_hz: f64,
    /// Magnetometer rate, Hz (a magnetometer slower than the IMU: a field on every n-th
    /// sample only); absent: on every IMU sample.
    pub mag_rate_hz: Option<f64>,
    /// GPS outage windows [start, end], s.
    pub gps_outages_s: Vec<[f64; 2]>,
    pub start_lat_deg: f64,
    pub start_lon_deg: f64,
    pub start_alt_m: f64,
    /// Magnetic field date (YYYY-MM-DD) for the World Magnetic Model.
    pub date: String,
    /// Table spin-rate steps: [time s, rate °/s] — the rate ramps to each value over
    /// `spin_ramp_s` starting at that time.
    pub spin_steps: Vec<[f64; 2]>,
    pub spin_ramp_s: f64,
    /// Turntable rates per axis, °/s (each is run in both directions).
    pub table_rates_deg_s: Vec<f64>,
    /// Hold time of each turntable rate or static position, s.
    pub hold_s: f64,
    /// The table-on-car's spin axis, turned from the car's forward axis about the car's
    /// vertical, ° (0: the sensor's x axis points along the road; 90: across it).
    pub table_mount_yaw_deg: f64,
    pub sensor: SensorErrors,
}

impl Default for Scenario {
    fn default() -> Self {
        Self::high_dynamic()
    }
}

impl Scenario {
    /// Section 4.2.
    pub fn high_dynamic() -> Self {
        Self {
            motion: MotionKind::TableOnCar,
            duration_s: 100.0,
            imu_rate_hz: 100.0,
            gps_rate_hz: 10.0,
            mag_rate_hz: None,
            gps_outages_s: vec![[40.0, 50.0]],
            start_lat_deg: 41.76,
            start_lon_deg: 123.41,
            start_alt_m: 50.0,
            date: "2026-07-01".into(),
            spin_steps: vec![
                [5.0, 360.0],
                [20.0, 720.0],
                [32.0, 1080.0],
                [85.0, 575.0],
                [95.0, 1080.0],
            ],
            spin_ramp_s: 2.0,
            table_rates_deg_s: vec![30.0, 100.0, 300.0],
            hold_s: 5.0,
            table_mount_yaw_deg: 0.0,
            sensor: SensorErrors::default(),
        }
    }

    /// A calibration experiment: at rest at the start point, no GPS outage, the raw errors of
    /// Table 1 (the sensor before calibration) without vibration (it sits on a table).
    fn calibration_bench(motion: MotionKind, duration_s: f64) -> Self {
        Self {
            motion,
            duration_s,
            gps_outages_s: vec![],
            spin_steps: vec![],
            sensor: SensorErrors {
                vibration_accel_m_s2: 0.0,
                vibration_rate_deg_s: 0.0,
                vibration_sine_m_s2: 0.0,
                ..SensorErrors::uncalibrated()
            },
            ..Self::high_dynamic()
        }
    }

    /// Rate table: 3 axes × (±30, ±100, ±300 °/s), 5 s each.
    pub fn turntable() -> Self {
        let mut sc = Self::calibration_bench(MotionKind::Turntable, 0.0);
        sc.duration_s = TableProgram::new(&sc).end_s + 1.0;
        sc
    }

    /// Six static positions, 10 s each.
    pub fn six_position() -> Self {
        let mut sc = Self::calibration_bench(MotionKind::SixPosition, 0.0);
        sc.hold_s = 10.0;
        sc.duration_s = 6.0 * sc.hold_s + 5.0 * POSITION_MOVE_S;
        sc
    }

    /// Twelve static positions at arbitrary orientations, 8 s each.
    pub fn multi_position() -> Self {
        let mut sc = Self::calibration_bench(MotionKind::MultiPosition, 0.0);
        sc.hold_s = 8.0;
        sc.duration_s = MULTI_POSITIONS.len() as f64 * (sc.hold_s + POSITION_MOVE_S);
        sc
    }

    /// Two minutes of tumbling.
    pub fn mag_rotation() -> Self {
        Self::calibration_bench(MotionKind::MagRotation, 120.0)
    }

    /// Roll rates 0 → ±1440 °/s, 8 s each.
    pub fn spin_coupling() -> Self {
        let mut sc = Self::calibration_bench(MotionKind::SpinCoupling, 0.0);
        let rates = [
            360.0, 720.0, 1080.0, 1440.0, 0.0, -360.0, -720.0, -1080.0, -1440.0, 0.0,
        ];
        sc.spin_steps = rates
            .iter()
            .enumerate()
            .map(|(i, r)| [2.0 + 8.0 * i as f64, *r])
            .collect();
        sc.spin_ramp_s = 1.5;
        sc.duration_s = 2.0 + 8.0 * rates.len() as f64;
        sc
    }

    /// Two hours at rest, bias drift with a 20 s correlation time (so that two hours hold
    /// hundreds of correlation times and the Allan fit can be checked against the truth).
    pub fn static_bench() -> Self {
        let mut sc = Self::calibration_bench(MotionKind::Static, 7200.0);
        sc.sensor.gyro_drift_tau_s = 20.0;
        sc
    }

    /// Section 4.1.
    pub fn low_dynamic() -> Self {
        Self {
            motion: MotionKind::HandHeld,
            duration_s: 120.0,
            gps_outages_s: vec![],
            spin_steps: vec![],
            ..Self::high_dynamic()
        }
    }

    /// A built-in scenario by name, or a TOML file.
    pub fn by_name(name: &str) -> Result<Self, SimError> {
        match name {
            "high-dynamic" => Ok(Self::high_dynamic()),
            "low-dynamic" => Ok(Self::low_dynamic()),
            "turntable" => Ok(Self::turntable()),
            "six-position" => Ok(Self::six_position()),
            "multi-position" => Ok(Self::multi_position()),
            "mag-rotation" => Ok(Self::mag_rotation()),
            "spin-coupling" => Ok(Self::spin_coupling()),
            "static" => Ok(Self::static_bench()),
            name if MISMATCH_SCENARIOS.iter().any(|(n, _)| *n == name) => {
                let text = MISMATCH_SCENARIOS
                    .iter()
                    .find(|(n, _)| *n == name)
                    .map(|(_, t)| *t)
                    .unwrap_or_default();
                toml::from_str(text).map_err(|e| SimError::File {
                    path: format!("onboard/scenarios/{name}.toml"),
                    message: e.to_string(),
                })
            }
            path if path.ends_with(".toml") => {
                let text = std::fs::read_to_string(path).map_err(|e| SimError::File {
                    path: path.into(),
                    message: e.to_string(),
                })?;
                toml::from_str(&text).map_err(|e| SimError::File {
                    path: path.into(),
                    message: e.to_string(),
                })
            }
            other => Err(SimError::UnknownScenario(other.into())),
        }
    }

    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |field, message: &str| {
            Err(SimError::Invalid {
                field,
                message: message.into(),
            })
        };
        if !(self.imu_rate_hz >= 10.0 && self.imu_rate_hz <= 2000.0) {
            return bad("imu_rate_hz", "expected 10 to 2000 Hz");
        }
        if !(self.gps_rate_hz > 0.0 && self.gps_rate_hz <= self.imu_rate_hz) {
            return bad("gps_rate_hz", "expected 0 < GPS rate ≤ IMU rate");
        }
        if let Some(r) = self.mag_rate_hz
            && !(r >= 1.0 && r <= self.imu_rate_hz)
        {
            return bad(
                "mag_rate_hz",
                "expected 1 Hz ≤ magnetometer rate ≤ IMU rate",
            );
        }
        if !(self.duration_s > 0.0 && self.duration_s <= 36_000.0) {
            return bad("duration_s", "expected 0 to 36000 s");
        }
        if !self.table_mount_yaw_deg.is_finite() || self.table_mount_yaw_deg.abs() > 180.0 {
            return bad("table_mount_yaw_deg", "expected −180 to 180°");
        }
        if !(0.0..=0.1).contains(&self.sensor.imu_delay_s) {
            return bad("sensor.imu_delay_s", "expected 0 to 0.1 s");
        }
        if !(self.sensor.mag_world_ramp_s > 0.0 && self.sensor.mag_world_ramp_s <= 600.0) {
            return bad("sensor.mag_world_ramp_s", "expected 0 < ramp ≤ 600 s");
        }
        if !self
            .sensor
            .mag_world_disturbance_ned_ut
            .iter()
            .all(|v| v.is_finite())
        {
            return bad("sensor.mag_world_disturbance_ned_ut", "expected finite µT");
        }
        crate::config::parse_date(&self.date).map_err(|_| SimError::Invalid {
            field: "date",
            message: "expected YYYY-MM-DD".into(),
        })?;
        Ok(())
    }
}

/// xoshiro256** seeded by splitmix64: deterministic across platforms and versions.
#[derive(Debug, Clone)]
pub struct Rng {
    s: [u64; 4],
    spare: Option<f64>,
}

impl Rng {
    pub fn new(seed: u64) -> Self {
        let mut z = seed;
        let mut next = || {
            z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut x = z;
            x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            x ^ (x >> 31)
        };
        Self {
            s: [next(), next(), next(), next()],
            spare: None,
        }
    }
    pub fn next_u64(&mut self) -> u64 {
        let result = self.s[1].wrapping_mul(5).rotate_left(7).wrapping_mul(9);
        let t = self.s[1] << 17;
        self.s[2] ^= self.s[0];
        self.s[3] ^= self.s[1];
        self.s[1] ^= self.s[2];
        self.s[0] ^= self.s[3];
        self.s[2] ^= t;
        self.s[3] = self.s[3].rotate_left(45);
        result
    }
    /// Uniform in (0, 1).
    pub fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        if let Some(v) = self.spare.take() {
            return v;
        }
        let (u1, u2) = (self.uniform(), self.uniform());
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (2.0 * PI * u2).sin_cos();
        self.spare = Some(r * s);
        r * c
    }
    pub fn normal3(&mut self, sigma: f64) -> Vec3 {
        Vec3::new(
            self.normal() * sigma,
            self.normal() * sigma,
            self.normal() * sigma,
        )
    }
}

/// Quintic smooth step: 0 before 0, 1 after 1, C² in between.
fn smooth(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * x * (10.0 + x * (-15.0 + 6.0 * x))
}

/// ∫₀ˣ smooth(u) du.
fn smooth_integral(x: f64) -> f64 {
    if x <= 0.0 {
        0.0
    } else if x >= 1.0 {
        0.5 + (x - 1.0)
    } else {
        x.powi(4) * (2.5 + x * (-3.0 + x))
    }
}

/// A sum of smooth steps: value(t) = v0 + Σ Δᵢ·smooth((t − tᵢ)/dᵢ).
#[derive(Debug, Clone)]
struct Steps {
    v0: f64,
    steps: Vec<(f64, f64, f64)>,
}

impl Steps {
    fn value(&self, t: f64) -> f64 {
        self.v0
            + self
                .steps
                .iter()
                .map(|&(t0, d, dv)| dv * smooth((t - t0) / d))
                .sum::<f64>()
    }
    fn integral(&self, t: f64) -> f64 {
        self.v0 * t
            + self
                .steps
                .iter()
                .map(|&(t0, d, dv)| dv * d * smooth_integral((t - t0) / d))
                .sum::<f64>()
    }
}

/// Moving between static orientations, s.
const POSITION_MOVE_S: f64 = 3.0;

/// Orientation of the body with axis `axis` (0 x, 1 y, 2 z) pointing down (`down`) or up.
fn axis_vertical(axis: usize, down: bool) -> Quat {
    let half = std::f64::consts::FRAC_PI_2;
    match (axis, down) {
        (2, true) => Quat::identity(),
        (2, false) => Quat::from_axis_angle(&Vec3::x_axis(), PI),
        (0, true) => Quat::from_axis_angle(&Vec3::y_axis(), -half),
        (0, false) => Quat::from_axis_angle(&Vec3::y_axis(), half),
        (_, true) => Quat::from_axis_angle(&Vec3::x_axis(), half),
        (_, false) => Quat::from_axis_angle(&Vec3::x_axis(), -half),
    }
}

/// The rate-table programme: per axis a segment of rate steps, smooth reorientation between.
struct TableProgram {
    /// (start s, end s, axis, rate steps in absolute time).
    segments: Vec<(f64, f64, usize, Steps)>,
    end_s: f64,
}

impl TableProgram {
    fn new(sc: &Scenario) -> Self {
        let ramp = 1.0;
        let mut t = 2.0;
        let mut segments = Vec::new();
        for axis in 0..3 {
            let t0 = t;
            let mut steps = Vec::new();
            let mut prev = 0.0;
            let mut tc = t0 + 1.0;
            for r in &sc.table_rates_deg_s {
                for target in [r.to_radians(), -r.to_radians()] {
                    steps.push((tc, ramp, target - prev));
                    prev = target;
                    tc += ramp + sc.hold_s;
                }
            }
            steps.push((tc, ramp, -prev));
            tc += ramp + 1.0;
            segments.push((t0, tc, axis, Steps { v0: 0.0, steps }));
            t = tc + POSITION_MOVE_S;
        }
        Self { end_s: t, segments }
    }

    fn attitude(&self, t: f64) -> Quat {
        let at_end = |(t0, t1, axis, steps): &(f64, f64, usize, Steps)| {
            let turn = steps.integral(*t1) - steps.integral(*t0);
            axis_vertical(*axis, true) * Quat::from_axis_angle(&axis_unit(*axis), turn)
        };
        for (i, seg) in self.segments.iter().enumerate() {
            let (t0, t1, axis, steps) = seg;
            if t < *t0 {
                // Reorienting from the previous segment's end (or resting before the first).
                let Some(prev) = i.checked_sub(1).map(|j| &self.segments[j]) else {
                    return axis_vertical(*axis, true);
                };
                let from = at_end(prev);
                let to = axis_vertical(*axis, true);
                let x = smooth((t - prev.1) / POSITION_MOVE_S);
                return from.slerp(&to, x);
            }
            if t <= *t1 {
                let turn = steps.integral(t) - steps.integral(*t0);
                return axis_vertical(*axis, true) * Quat::from_axis_angle(&axis_unit(*axis), turn);
            }
        }
        self.segments.last().map_or(Quat::identity(), at_end)
    }
}

fn axis_unit(axis: usize) -> nalgebra::Unit<Vec3> {
    match axis {
        0 => Vec3::x_axis(),
        1 => Vec3::y_axis(),
        _ => Vec3::z_axis(),
    }
}

/// The six positions: z down, z up, x down, x up, y down, y up, each held, moved between.
fn six_position_attitude(t: f64, hold_s: f64) -> Quat {
    let positions = [
        (2, true),
        (2, false),
        (0, true),
        (0, false),
        (1, true),
        (1, false),
    ];
    let period = hold_s + POSITION_MOVE_S;
    let i = ((t / period).floor().max(0.0) as usize).min(positions.len() - 1);
    let q = axis_vertical(positions[i].0, positions[i].1);
    let into = t - i as f64 * period;
    if into <= hold_s || i + 1 >= positions.len() {
        return q;
    }
    let next = axis_vertical(positions[i + 1].0, positions[i + 1].1);
    q.slerp(&next, smooth((into - hold_s) / POSITION_MOVE_S))
}

/// Roll, pitch, yaw (°) of the multi-position test: spread over the sphere of gravity
/// directions, none within 20° of an axis.
const MULTI_POSITIONS: [[f64; 3]; 12] = [
    [25.0, 30.0, 0.0],
    [-35.0, 20.0, 40.0],
    [150.0, -25.0, 80.0],
    [-140.0, 35.0, 10.0],
    [70.0, -40.0, 200.0],
    [-65.0, -30.0, 120.0],
    [110.0, 55.0, 300.0],
    [-100.0, -55.0, 30.0],
    [35.0, -65.0, 60.0],
    [-30.0, 62.0, 250.0],
    [160.0, 40.0, 170.0],
    [-160.0, -35.0, 90.0],
];

fn multi_position_attitude(t: f64, hold_s: f64) -> Quat {
    let at = |i: usize| {
        let [r, p, y] = MULTI_POSITIONS[i];
        quat_from_euler_zyx(r.to_radians(), p.to_radians(), y.to_radians())
    };
    let period = hold_s + POSITION_MOVE_S;
    let i = ((t / period).floor().max(0.0) as usize).min(MULTI_POSITIONS.len() - 1);
    let into = t - i as f64 * period;
    if into <= hold_s || i + 1 >= MULTI_POSITIONS.len() {
        return at(i);
    }
    at(i).slerp(&at(i + 1), smooth((into - hold_s) / POSITION_MOVE_S))
}

/// The truth trajectory.
struct Truth {
    kind: MotionKind,
    table: Option<TableProgram>,
    hold_s: f64,
    table_mount_rad: f64,
    speed: Steps,
    course: Steps,
    grade: Steps,
    spin_rate: Steps,
}

impl Truth {
    fn new(sc: &Scenario) -> Self {
        let mut prev = 0.0;
        let spin = sc
            .spin_steps
            .iter()
            .map(|&[t, r]| {
                let d = r.to_radians() - prev;
                prev = r.to_radians();
                (t, sc.spin_ramp_s.max(0.01), d)
            })
            .collect();
        Self {
            kind: sc.motion,
            table: (sc.motion == MotionKind::Turntable).then(|| TableProgram::new(sc)),
            hold_s: sc.hold_s,
            table_mount_rad: sc.table_mount_yaw_deg.to_radians(),
            // Drive off at 2 s, 14 m/s; slow for the turns; speed up again.
            speed: Steps {
                v0: 0.0,
                steps: vec![
                    (2.0, 6.0, 14.0),
                    (18.0, 3.0, -5.0),
                    (30.0, 4.0, 6.0),
                    (58.0, 3.0, -6.0),
                    (70.0, 5.0, 4.0),
                ],
            },
            // Turns (course changes, deg → rad).
            course: Steps {
                v0: 30f64.to_radians(),
                steps: vec![
                    (8.3, 2.5, 20f64.to_radians()),
                    (20.0, 6.0, 90f64.to_radians()),
                    (25.0, 3.0, -25f64.to_radians()),
                    (30.0, 3.0, 35f64.to_radians()),
                    (52.0, 6.0, -90f64.to_radians()),
                    (75.0, 8.0, 120f64.to_radians()),
                ],
            },
            // Overpass: up a 6 % ramp, over, and down.
            grade: Steps {
                v0: 0.0,
                steps: vec![
                    (36.0, 3.0, 4f64.to_radians()),
                    (41.0, 3.0, -8f64.to_radians()),
                    (46.0, 3.0, 4f64.to_radians()),
                ],
            },
            spin_rate: Steps {
                v0: 0.0,
                steps: spin,
            },
        }
    }

    /// NED velocity of the vehicle, m/s.
    fn velocity(&self, t: f64) -> Vec3 {
        match self.kind {
            MotionKind::TableOnCar => {
                let v = self.speed.value(t);
                let (chi, gam) = (self.course.value(t), self.grade.value(t));
                Vec3::new(
                    v * chi.cos() * gam.cos(),
                    v * chi.sin() * gam.cos(),
                    -v * gam.sin(),
                )
            }
            MotionKind::HandHeld | MotionKind::Translation => {
                let h = 1e-4;
                (self.hand_position(t + h) - self.hand_position(t - h)) / (2.0 * h)
            }
            MotionKind::Turntable
            | MotionKind::SixPosition
            | MotionKind::MultiPosition
            | MotionKind::MagRotation
            | MotionKind::SpinCoupling
            | MotionKind::Static => Vec3::zeros(),
        }
    }

    /// The test starts as real ones do: the sensor rests for 2 s, then the hand motion fades in
    /// over 3 s.
    fn hand_envelope(t: f64) -> f64 {
        smooth((t - 2.0) / 3.0)
    }

    /// Where the hand holds the sensor (NED offsets from the start point, m): a few centimetres
    /// at about 1 Hz (`hand-held`), or sweeps of tens of centimetres at 0.35–0.95 Hz
    /// (`translation`).
    fn hand_position(&self, t: f64) -> Vec3 {
        let w = |f: f64| 2.0 * PI * f;
        let p = if self.kind == MotionKind::Translation {
            Vec3::new(
                0.30 * (w(0.45) * t).sin() + 0.12 * (w(0.80) * t + 0.7).sin(),
                0.25 * (w(0.35) * t + 1.2).sin() + 0.10 * (w(0.95) * t + 2.1).sin(),
                0.12 * (w(0.55) * t + 0.4).sin(),
            )
        } else {
            Vec3::new(
                0.05 * (w(0.9) * t).sin(),
                0.04 * (w(1.3) * t + 1.0).sin(),
                0.03 * (w(0.9) * t + 2.0).sin(),
            )
        };
        p * Self::hand_envelope(t)
    }

    /// q_ned_from_body.
    fn attitude(&self, t: f64) -> Quat {
        match self.kind {
            MotionKind::TableOnCar => {
                let v = self.speed.value(t);
                let dt = 1e-3;
                let yaw_rate = (self.course.value(t + dt) - self.course.value(t - dt)) / (2.0 * dt);
                let accel = (self.speed.value(t + dt) - self.speed.value(t - dt)) / (2.0 * dt);
                // Sideslip grows with lateral acceleration; body roll and pitch from suspension.
                let lat_acc = v * yaw_rate;
                let sideslip = (-0.006 * lat_acc).clamp(-0.08, 0.08);
                let car_roll = 0.008 * lat_acc;
                let car_pitch = self.grade.value(t) - 0.006 * accel;
                let car = quat_from_euler_zyx(car_roll, car_pitch, self.course.value(t) + sideslip);
                let mount = Quat::from_axis_angle(&Vec3::z_axis(), self.table_mount_rad);
                let spin = Quat::from_axis_angle(&Vec3::x_axis(), self.spin_rate.integral(t));
                car * mount * spin
            }
            MotionKind::HandHeld | MotionKind::Translation => {
                let env = Self::hand_envelope(t);
                let roll = env
                    * (30f64.to_radians() * (2.0 * PI * 0.07 * t).sin()
                        + 10f64.to_radians() * (2.0 * PI * 0.23 * t).sin());
                let pitch = env
                    * (20f64.to_radians() * (2.0 * PI * 0.05 * t + 0.5).sin()
                        + 5f64.to_radians() * (2.0 * PI * 0.31 * t).sin());
                let yaw =
                    40f64.to_radians() + env * 90f64.to_radians() * (2.0 * PI * 0.02 * t).sin();
                quat_from_euler_zyx(roll, pitch, yaw)
            }
            MotionKind::Turntable => self
                .table
                .as_ref()
                .map_or(Quat::identity(), |p| p.attitude(t)),
            MotionKind::SixPosition => six_position_attitude(t, self.hold_s),
            MotionKind::MultiPosition => multi_position_attitude(t, self.hold_s),
            MotionKind::MagRotation => quat_from_euler_zyx(
                PI * (2.0 * PI * 0.021 * t).sin(),
                1.3 * (2.0 * PI * 0.013 * t + 0.3).sin(),
                2.0 * PI * 0.05 * t,
            ),
            MotionKind::SpinCoupling => {
                Quat::from_axis_angle(&Vec3::x_axis(), self.spin_rate.integral(t))
            }
            MotionKind::Static => quat_from_euler_zyx(0.0, 0.0, 30f64.to_radians()),
        }
    }

    /// Body rate with respect to NED, body axes (central difference).
    fn rate_nb(&self, t: f64) -> Vec3 {
        let h = 1e-5;
        rotvec_between(&self.attitude(t - h), &self.attitude(t + h)) / (2.0 * h)
    }
}

/// Sensor error values drawn for one run.
struct DrawnErrors {
    gyro_bias: Vec3,
    gyro_s: Matrix3<f64>,
    acc_bias: Vec3,
    acc_ma_sa_inv: Matrix3<f64>,
    mag_hard: Vec3,
    mag_soft: Matrix3<f64>,
}

fn draw_errors(e: &SensorErrors, rng: &mut Rng) -> DrawnErrors {
    let d2r = PI / 180.0;
    let gyro_bias = e
        .gyro_bias_deg_s
        .map(|b| Vec3::from(b) * d2r)
        .unwrap_or_else(|| rng.normal3(e.gyro_bias_sigma_deg_s * d2r));
    let scale = e
        .gyro_scale
        .map(Vec3::from)
        .unwrap_or_else(|| Vec3::repeat(1.0) + rng.normal3(e.gyro_scale_sigma));
    let mut gyro_s = Matrix3::from_diagonal(&scale);
    for r in 0..3 {
        for c in 0..3 {
            if r != c {
                gyro_s[(r, c)] = rng.normal() * e.gyro_misalignment_sigma_deg * d2r;
            }
        }
    }
    let acc_bias = rng.normal3(e.accel_bias_sigma_m_s2);
    let acc_scale = Vec3::repeat(1.0) + rng.normal3(e.accel_scale_sigma);
    let z = rng.normal3(e.accel_nonorthogonality_sigma_deg * d2r);
    let m_a = Matrix3::new(1.0, 0.0, 0.0, z.x, 1.0, 0.0, z.y, z.z, 1.0);
    let acc_ma_sa_inv = (m_a * Matrix3::from_diagonal(&acc_scale))
        .try_inverse()
        .unwrap_or_else(Matrix3::identity);
    let mag_hard = rng.normal3(e.mag_hard_iron_sigma_ut);
    let mut mag_soft = Matrix3::identity();
    for r in 0..3 {
        for c in r..3 {
            let v = rng.normal() * e.mag_soft_iron_sigma;
            mag_soft[(r, c)] += v;
            if r != c {
                mag_soft[(c, r)] += v;
            }
        }
    }
    DrawnErrors {
        gyro_bias,
        gyro_s,
        acc_bias,
        acc_ma_sa_inv,
        mag_hard,
        mag_soft,
    }
}

/// The simulated run: rows for the CSV and the calibration that would undo the drawn errors.
pub struct SimRun {
    pub rows: Vec<TruthRow>,
    /// The exact inverse of the drawn deterministic errors (for calibration tests).
    pub true_calibration: Calibration,
    /// The mean of the Gauss–Markov bias drift over the run, °/s: a calibration over this run
    /// sees bias + this.
    pub mean_gyro_drift_deg_s: [f64; 3],
}

/// A scenario run sample by sample: the simulator holds only the state of the moment (and the
/// last few positions, for the GPS latency), so a run of any length takes constant memory.
pub struct SimStream {
    sc: Scenario,
    rng: Rng,
    drawn: DrawnErrors,
    truth: Truth,
    m_ned: Vec3,
    dt: f64,
    n: usize,
    k: usize,
    gps_every: usize,
    mag_every: usize,
    gyro_sigma: f64,
    acc_sigma: f64,
    drift_phi: f64,
    drift_drive: f64,
    drift: Vec3,
    drift_sum: Vec3,
    vib_phase: f64,
    lever: Vec3,
    lat: f64,
    lon: f64,
    alt: f64,
    /// (sample index, lat, lon, alt) of the last samples, for the delayed GPS position.
    history: std::collections::VecDeque<(usize, f64, f64, f64)>,
    history_len: usize,
    prev_q: Quat,
    t_prev: f64,
}

impl SimStream {
    pub fn new(sc: &Scenario, seed: u64) -> Result<Self, SimError> {
        sc.validate()?;
        let mut rng = Rng::new(seed);
        let e = &sc.sensor;
        let drawn = draw_errors(e, &mut rng);
        let truth = Truth::new(sc);
        let date = crate::config::parse_date(&sc.date).unwrap_or((2026, 182));
        let m_ned =
            crate::wmm::field_ned_ut(sc.start_lat_deg, sc.start_lon_deg, sc.start_alt_m, date)
                .map(Vec3::from)
                .unwrap_or_else(|| Vec3::new(25.0, -4.0, 45.0));
        let dt = 1.0 / sc.imu_rate_hz;
        let d2r = PI / 180.0;
        let drift_phi = (-dt / e.gyro_drift_tau_s.max(1e-3)).exp();
        let drift = rng.normal3(e.gyro_drift_sigma_deg_s * d2r);
        let vib_phase = rng.uniform() * 2.0 * PI;
        let history_len = (e.gps_latency_s.max(0.0) / dt).ceil() as usize + 3;
        Ok(Self {
            n: (sc.duration_s * sc.imu_rate_hz).round() as usize + 1,
            gps_every: (sc.imu_rate_hz / sc.gps_rate_hz).round().max(1.0) as usize,
            mag_every: sc
                .mag_rate_hz
                .map_or(1, |r| (sc.imu_rate_hz / r).round().max(1.0) as usize),
            gyro_sigma: e.gyro_noise_density_deg_s_sqrt_hz * d2r * sc.imu_rate_hz.sqrt(),
            acc_sigma: e.accel_noise_density_m_s2_sqrt_hz * sc.imu_rate_hz.sqrt(),
            drift_phi,
            drift_drive: e.gyro_drift_sigma_deg_s * d2r * (1.0 - drift_phi * drift_phi).sqrt(),
            drift,
            drift_sum: Vec3::zeros(),
            vib_phase,
            lever: Vec3::from(e.lever_arm_m),
            lat: sc.start_lat_deg.to_radians(),
            lon: sc.start_lon_deg.to_radians(),
            alt: sc.start_alt_m,
            history: std::collections::VecDeque::with_capacity(history_len + 1),
            history_len,
            prev_q: truth.attitude(-dt),
            t_prev: 0.0,
            k: 0,
            dt,
            m_ned,
            truth,
            drawn,
            rng,
            sc: sc.clone(),
        })
    }

    /// Samples in the whole run.
    pub fn len(&self) -> usize {
        self.n
    }

    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Fraction of the run produced.
    pub fn fraction_done(&self) -> f64 {
        self.k as f64 / self.n.max(1) as f64
    }

    /// The exact inverse of the drawn deterministic errors (drift and noise aside).
    pub fn true_calibration(&self) -> Calibration {
        let d2r = PI / 180.0;
        let drawn = &self.drawn;
        let mut cal = Calibration::default();
        cal.gyro.bias_deg_s = (drawn.gyro_bias / d2r).into();
        cal.gyro.scale_misalignment =
            std::array::from_fn(|r| std::array::from_fn(|c| drawn.gyro_s[(r, c)]));
        cal.accel.offset_m_s2 = drawn.acc_bias.into();
        let ma_sa = drawn
            .acc_ma_sa_inv
            .try_inverse()
            .unwrap_or_else(Matrix3::identity);
        cal.accel.scale = [ma_sa[(0, 0)], ma_sa[(1, 1)], ma_sa[(2, 2)]];
        cal.accel.nonorthogonality = [
            ma_sa[(1, 0)] / ma_sa[(0, 0)],
            ma_sa[(2, 0)] / ma_sa[(0, 0)],
            ma_sa[(2, 1)] / ma_sa[(1, 1)],
        ];
        cal.mag.hard_iron_ut = drawn.mag_hard.into();
        cal.mag.soft_iron =
            std::array::from_fn(|r| std::array::from_fn(|c| drawn.mag_soft[(r, c)]));
        cal.coupling.quadratic_s_rad = self.sc.sensor.gyro_spin_coupling_s_rad;
        cal
    }

    /// The mean of the bias drift over the samples produced so far, °/s.
    pub fn mean_gyro_drift_deg_s(&self) -> [f64; 3] {
        (self.drift_sum / self.k.max(1) as f64 / (PI / 180.0)).into()
    }
}

impl Iterator for SimStream {
    type Item = TruthRow;

    fn next(&mut self) -> Option<TruthRow> {
        if self.k >= self.n {
            return None;
        }
        let k = self.k;
        self.k += 1;
        let e = &self.sc.sensor;
        let truth = &self.truth;
        let rng = &mut self.rng;
        let dt = self.dt;
        let d2r = PI / 180.0;
        let t = k as f64 * dt;
        let sub = 10;
        for j in 0..sub {
            let tm = self.t_prev + (t - self.t_prev) * (j as f64 + 0.5) / sub as f64;
            let v = truth.velocity(tm);
            let (dlat, dlon) = lat_lon_rates(self.lat, self.alt, &v);
            let h = (t - self.t_prev) / sub as f64;
            self.lat += dlat * h;
            self.lon += dlon * h;
            self.alt -= v.z * h;
        }
        self.t_prev = t;
        let (lat, alt) = (self.lat, self.alt);
        if self.history.len() >= self.history_len {
            self.history.pop_front();
        }
        self.history.push_back((k, lat, self.lon, alt));
        let q_true = truth.attitude(t);
        // What the IMU senses: the motion `imu_delay_s` before the stamp.
        let ts = (t - e.imu_delay_s).max(0.0);
        let q = truth.attitude(ts);
        let v = truth.velocity(ts);
        let hv = 1e-4;
        let a_ned = (truth.velocity(ts + hv) - truth.velocity(ts - hv)) / (2.0 * hv);
        let w_ie = earth_rate_ned(lat);
        let w_en = transport_rate_ned(lat, alt, &v);
        let g_ned = Vec3::new(0.0, 0.0, gravity_m_s2(lat, alt));
        // (26): f^n = V̇ + (2ω_ie + ω_en) × V − g.
        let f_ned = a_ned + (2.0 * w_ie + w_en).cross(&v) - g_ned;
        let w_nb = match e.gyro_output {
            GyroOutput::Instantaneous => truth.rate_nb(ts),
            GyroOutput::IntervalAverage => rotvec_between(&self.prev_q, &q) / dt,
        };
        self.prev_q = q;
        // (14): the gyro measures ω_ib = ω_nb + C_n^b ω_in.
        let w_ib = w_nb + q.inverse() * (w_ie + w_en);
        let vib = if in_windows(&e.vibration_bursts_s, t) {
            e.vibration_burst_factor
        } else {
            1.0
        };
        let f_true_body = q.inverse() * f_ned;
        let f_body = f_true_body
            + rng.normal3(e.vibration_accel_m_s2 * vib)
            + Vec3::new(0.0, 1.0, 1.0)
                * (e.vibration_sine_m_s2 * vib)
                * (2.0 * PI * e.vibration_freq_hz * t + self.vib_phase).sin();
        let mut m_body = q.inverse() * self.m_ned;
        if in_windows(&e.mag_disturbances_s, t) {
            m_body += Vec3::from(e.mag_disturbance_ut);
        }
        let world = ramped_share(&e.mag_world_disturbances_s, e.mag_world_ramp_s, t);
        if world > 0.0 {
            m_body += q.inverse() * (Vec3::from(e.mag_world_disturbance_ned_ut) * world);
        }
        let g_sens = f_true_body * (e.gyro_g_sensitivity_deg_s_per_g * d2r / 9.80665);
        let ramp = Vec3::from(e.gyro_bias_ramp_deg_s_per_min) * (d2r * t / 60.0);
        self.drift = self.drift * self.drift_phi + rng.normal3(self.drift_drive);
        self.drift_sum += self.drift;
        // Forward models: ω̃ = S_g ω + b_g (1)–(2), f̃ = (M_a S_a)⁻¹ f + b_a (3)–(4), m̃ = C_e m + ε (6).
        let coupling = Vec3::new(
            0.0,
            e.gyro_spin_coupling_s_rad[0] * w_ib.x * w_ib.x,
            e.gyro_spin_coupling_s_rad[1] * w_ib.x * w_ib.x,
        );
        let drawn = &self.drawn;
        let gyr = drawn.gyro_s
            * (w_ib + coupling + rng.normal3(e.vibration_rate_deg_s * vib * d2r))
            + drawn.gyro_bias
            + g_sens
            + ramp
            + self.drift
            + rng.normal3(self.gyro_sigma);
        let acc = drawn.acc_ma_sa_inv * f_body + drawn.acc_bias + rng.normal3(self.acc_sigma);
        let mag = drawn.mag_soft * m_body + drawn.mag_hard + rng.normal3(e.mag_noise_ut);
        let gps = if k.is_multiple_of(self.gps_every) {
            let in_outage = self.sc.gps_outages_s.iter().any(|w| t >= w[0] && t < w[1]);
            if in_outage {
                Some(GpsEpoch::NoFix)
            } else {
                let td = (t - e.gps_latency_s).max(0.0);
                let idx = ((td / dt).round() as usize).min(k);
                // The oldest kept sample when the latency reaches further back than kept.
                let (_, la, lo, al) = self
                    .history
                    .iter()
                    .find(|h| h.0 >= idx)
                    .copied()
                    .unwrap_or((k, lat, self.lon, alt));
                let q_d = truth.attitude(td);
                let w_d = truth.rate_nb(td);
                // Antenna velocity: vehicle velocity plus ω × lever arm (vehicle axes ≈ body without spin).
                let car_q =
                    q_d * Quat::from_axis_angle(&Vec3::x_axis(), -truth.spin_rate.integral(td));
                let v_ant = truth.velocity(td) + car_q * w_d.cross(&self.lever);
                let p_ant = car_q * self.lever;
                let (r_m, r_n) = crate::earth::radii_m(la);
                let noise_p = rng.normal3(e.gps_position_sigma_m);
                let v_factor = if in_windows(&e.gps_velocity_bursts_s, t) {
                    e.gps_velocity_burst_factor
                } else {
                    1.0
                };
                let noise_v = rng.normal3(e.gps_velocity_sigma_m_s * v_factor);
                Some(GpsEpoch::Fix(GpsFix {
                    lat_deg: (la + (p_ant.x + noise_p.x) / (r_m + al)).to_degrees(),
                    lon_deg: (lo + (p_ant.y + noise_p.y) / ((r_n + al) * la.cos())).to_degrees(),
                    alt_m: al - p_ant.z + 2.0 * noise_p.z,
                    vel_ned_m_s: [
                        v_ant.x + noise_v.x,
                        v_ant.y + noise_v.y,
                        v_ant.z + 1.5 * noise_v.z,
                    ],
                }))
            }
        } else {
            None
        };
        Some(TruthRow {
            sample: SensorSample {
                imu: ImuSample {
                    stamp_ns: s_to_stamp(t),
                    gyr_body_rad_s: gyr.into(),
                    acc_body_m_s2: acc.into(),
                    // Drawn on every sample either way (the other channels stay the same).
                    mag_body_ut: k.is_multiple_of(self.mag_every).then(|| mag.into()),
                },
                gps,
            },
            q_ned_from_body: q_true,
            gyr_true_body_rad_s: Some(if e.imu_delay_s > 0.0 {
                (truth.rate_nb(t) + q_true.inverse() * (w_ie + w_en)).into()
            } else {
                w_ib.into()
            }),
        })
    }
}

/// Runs a scenario with a seed, all in memory. `progress` is called with the fraction done.
pub fn simulate(
    sc: &Scenario,
    seed: u64,
    mut progress: impl FnMut(f64),
) -> Result<SimRun, SimError> {
    let mut stream = SimStream::new(sc, seed)?;
    let n = stream.len();
    let mut rows = Vec::with_capacity(n);
    for row in stream.by_ref() {
        if rows.len().is_multiple_of(1000) {
            progress(rows.len() as f64 / n.max(1) as f64);
        }
        rows.push(row);
    }
    progress(1.0);
    Ok(SimRun {
        rows,
        true_calibration: stream.true_calibration(),
        mean_gyro_drift_deg_s: stream.mean_gyro_drift_deg_s(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_data_other_seed_other_data() {
        let mut sc = Scenario::high_dynamic();
        sc.duration_s = 2.0;
        let a = simulate(&sc, 1, |_| {}).expect("sim");
        let b = simulate(&sc, 1, |_| {}).expect("sim");
        let c = simulate(&sc, 2, |_| {}).expect("sim");
        assert_eq!(a.rows[150].sample, b.rows[150].sample);
        assert_ne!(a.rows[150].sample, c.rows[150].sample);
    }

    #[test]
    fn smooth_integral_matches_numeric() {
        let n = 10_000;
        let x = 1.7;
        let numeric: f64 = (0..n)
            .map(|i| smooth((i as f64 + 0.5) * x / n as f64) * x / n as f64)
            .sum();
        assert!((numeric - smooth_integral(x)).abs() < 1e-8);
    }

    #[test]
    fn spin_reaches_1080_deg_s_and_gps_drops_out() {
        let run = simulate(&Scenario::high_dynamic(), 3, |_| {}).expect("sim");
        let at = |t: f64| &run.rows[(t * 100.0) as usize];
        let roll_rate = at(60.0).gyr_true_body_rad_s.expect("truth")[0].to_degrees();
        assert!((roll_rate - 1080.0).abs() < 5.0, "{roll_rate}");
        assert_eq!(at(45.0).sample.gps, Some(GpsEpoch::NoFix));
        assert!(matches!(at(30.0).sample.gps, Some(GpsEpoch::Fix(_))));
    }
}
