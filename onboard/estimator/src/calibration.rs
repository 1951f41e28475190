//! Calibration of raw samples through the sensor models (1)–(6).
//!
//! The file is TOML with one section per sensor; a missing section is the identity:
//! ```toml
//! [gyro]                 # (1)-(2): ω = S_g⁻¹ (ω̃ − b_g)
//! bias_deg_s = [-2.0511, -2.5848, -0.0043]
//! scale_misalignment = [[0.9976, 0.0, 0.0], [0.0, 1.0033, 0.0], [0.0, 0.0, 1.0021]]
//! [accel]                # (3)-(4): f = M_a S_a (f̃ − b_a)
//! offset_m_s2 = [0.0, 0.0, 0.0]
//! scale = [1.0, 1.0, 1.0]
//! nonorthogonality = [0.0, 0.0, 0.0]   # ζ_xy, ζ_zx, ζ_zy
//! [mag]                  # (6): m = C_e⁻¹ (m̃ − ε)
//! hard_iron_ut = [0.0, 0.0, 0.0]
//! soft_iron = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
//! [coupling]             # compounded calibration: ω_y,z −= c1 ω_x + c2 ω_x² after (1)
//! linear = [0.0, 0.0]
//! quadratic_s_rad = [0.0, 0.0]
//! [noise]                # optional, from `onboard calibrate allan`: the filter's Q
//! gyro_noise_density_deg_s_sqrt_hz = [0.01, 0.01, 0.01]
//! ...
//! [timing]               # optional, from `onboard calibrate delay`
//! imu_delay_s = 0.0042   # the samples describe the motion this long before their stamps
//! ```
//!
//! `onboard calibrate KIND` writes its own section and keeps the others; the file is read and
//! written by the `onboard` crate (`onboard::calibration::CalibrationFile`).

use crate::math::Vec3;
use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};

#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    #[error("cannot read calibration file {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("calibration file {path}: {message}")]
    Parse { path: String, message: String },
    #[error("calibration [{section}] {field}: {message}")]
    Invalid {
        section: &'static str,
        field: &'static str,
        message: String,
    },
}

const IDENTITY: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// Gyro deterministic errors, (1)–(2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GyroCalibration {
    /// b_g, °/s (Table 1 gives it in °/s).
    pub bias_deg_s: [f64; 3],
    /// S_g: scale factors on the diagonal, misalignments σ off it (row-major).
    pub scale_misalignment: [[f64; 3]; 3],
}

impl Default for GyroCalibration {
    fn default() -> Self {
        Self {
            bias_deg_s: [0.0; 3],
            scale_misalignment: IDENTITY,
        }
    }
}

/// Accelerometer deterministic errors, (3)–(4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AccelCalibration {
    /// b_a, m/s².
    pub offset_m_s2: [f64; 3],
    /// Diagonal of S_a.
    pub scale: [f64; 3],
    /// ζ_xy, ζ_zx, ζ_zy of M_a (lower triangle), rad.
    pub nonorthogonality: [f64; 3],
}

impl Default for AccelCalibration {
    fn default() -> Self {
        Self {
            offset_m_s2: [0.0; 3],
            scale: [1.0; 3],
            nonorthogonality: [0.0; 3],
        }
    }
}

/// Magnetometer hard and soft iron, (6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MagCalibration {
    /// ε, µT.
    pub hard_iron_ut: [f64; 3],
    /// C_e (row-major).
    pub soft_iron: [[f64; 3]; 3],
}

impl Default for MagCalibration {
    fn default() -> Self {
        Self {
            hard_iron_ut: [0.0; 3],
            soft_iron: IDENTITY,
        }
    }
}

/// The compounded calibration of the paper's Section 2.3: the coupling Δω of the two
/// low-dynamic axes (y, z) on the spin rate ω_x (all rad/s, after (1)):
/// Δω_j = c1_j ω_x + c2_j ω_x².
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CouplingCalibration {
    /// c1 for y and z (dimensionless).
    pub linear: [f64; 2],
    /// c2 for y and z, s/rad.
    pub quadratic_s_rad: [f64; 2],
}

/// Stochastic errors identified by Allan variance (per axis), and what the filter uses.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NoiseCalibration {
    /// Angle random walk N, °/s/√Hz (= °/√s).
    pub gyro_noise_density_deg_s_sqrt_hz: [f64; 3],
    /// Bias drift as a first-order Gauss–Markov process: σ (°/s) and correlation time (s).
    pub gyro_bias_sigma_deg_s: [f64; 3],
    pub gyro_bias_tau_s: [f64; 3],
    /// Bias instability B = min σ_A / 0.664, °/s (the classic figure, for data sheets).
    pub gyro_bias_instability_deg_s: [f64; 3],
    /// Velocity random walk, m/s²/√Hz.
    pub accel_noise_density_m_s2_sqrt_hz: [f64; 3],
    pub accel_bias_instability_m_s2: [f64; 3],
}

/// When the IMU's samples were taken, against their stamps.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TimingCalibration {
    /// The samples describe the motion this long before their stamps (the group delay of the
    /// sensor's filters, a clock offset), s; sets `[process] imu_delay_s`.
    pub imu_delay_s: f64,
}

/// What [`Calibration::apply_to_config`] set.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct AppliedToConfig {
    /// Process noise and tilt σ from `[noise]`.
    pub noise: bool,
    /// The IMU delay from `[timing]`.
    pub timing: bool,
}

/// The calibration file: one section per sensor.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Calibration {
    pub gyro: GyroCalibration,
    pub accel: AccelCalibration,
    pub mag: MagCalibration,
    pub coupling: CouplingCalibration,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub noise: Option<NoiseCalibration>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub timing: Option<TimingCalibration>,
}

impl Calibration {
    /// Sets what the sensor's sections say of the filter:
    /// - from `[noise]`, the gyro's process noise (the largest axis of each: the filter has
    ///   one value for all three; see `apply_noise`) and the accelerometer's tilt σ of one
    ///   window at rest (bias instability and white noise over the window, over g). Each
    ///   raises the configured figure and never lowers it: a static recording sees neither
    ///   the errors of motion nor the calibration's residual offset, which the tilt σ
    ///   stands for. Non-finite or non-positive figures are skipped.
    /// - from `[timing]`, the IMU's delay.
    ///
    /// The configuration is validated again afterwards: an error names the field.
    pub fn apply_to_config(
        &self,
        cfg: &mut crate::config::EstimatorConfig,
    ) -> Result<AppliedToConfig, crate::config::ConfigError> {
        let mut applied = AppliedToConfig::default();
        if let Some(t) = &self.timing {
            cfg.process.imu_delay_s = t.imu_delay_s;
            applied.timing = true;
        }
        if let Some(n) = &self.noise {
            Self::apply_noise(n, cfg);
            applied.noise = true;
        }
        cfg.validate()?;
        Ok(applied)
    }

    /// The Allan figures as the filter's process noise. They raise it and never lower it: a
    /// record at rest sees neither a temperature ramp, nor a g-sensitive gyro, nor the
    /// scale and misalignment errors of a turning one, and the configured noise is the
    /// margin for them (the default noise density is twice the simulator's sensor's; README).
    ///
    /// The bias drift is identified as a Gauss–Markov process about the sensor's turn-on
    /// bias, while the filter's one bias state also holds that turn-on residual, a constant.
    /// A drift's correlation time shorter than the filter's (`gyro_bias_tau_s`, 300 s by
    /// default) would make the estimate of that constant decay to zero within it (a
    /// hand-held run's roll 0.13 → 0.34°, seed 6), so the filter keeps its own memory and
    /// takes the drift's driving noise: σ² (1 − e^(−2dt/τ)) ≈ 2σ² dt/τ the same, σ_f = σ
    /// √(τ_f/τ). A drift slower than the filter's memory is taken as it is. Of the three
    /// axes the one that drives most, if it drives more than the configured bias.
    fn apply_noise(n: &NoiseCalibration, cfg: &mut crate::config::EstimatorConfig) {
        let ok = |v: f64| v.is_finite() && v > 0.0;
        let max = |v: &[f64; 3]| v.iter().copied().filter(|v| ok(*v)).fold(0.0_f64, f64::max);
        let p = &mut cfg.process;
        p.gyro_noise_density_deg_s_sqrt_hz = p
            .gyro_noise_density_deg_s_sqrt_hz
            .max(max(&n.gyro_noise_density_deg_s_sqrt_hz));
        let tau_f = p.gyro_bias_tau_s;
        let drive = |(sigma, tau): (f64, f64)| sigma * sigma / tau;
        let drift = (0..3)
            .filter(|&i| ok(n.gyro_bias_sigma_deg_s[i]))
            .map(|i| {
                let sigma = n.gyro_bias_sigma_deg_s[i];
                let tau = Some(n.gyro_bias_tau_s[i])
                    .filter(|t| ok(*t))
                    .unwrap_or(tau_f);
                if tau < tau_f {
                    (sigma * (tau_f / tau).sqrt(), tau_f)
                } else {
                    (sigma, tau)
                }
            })
            .max_by(|a, b| drive(*a).total_cmp(&drive(*b)));
        if let Some((sigma, tau)) = drift
            && drive((sigma, tau)) > drive((p.gyro_bias_sigma_deg_s, tau_f))
        {
            p.gyro_bias_sigma_deg_s = sigma;
            p.gyro_bias_tau_s = tau;
        }
        let (vrw, bi) = (
            max(&n.accel_noise_density_m_s2_sqrt_hz),
            max(&n.accel_bias_instability_m_s2),
        );
        if vrw > 0.0 || bi > 0.0 {
            let window = cfg.low_dynamic.window_s.max(1e-3);
            let tilt = (vrw / window.sqrt()).hypot(bi) / crate::earth::STANDARD_GRAVITY_M_S2;
            cfg.low_dynamic.tilt_sigma_deg = cfg.low_dynamic.tilt_sigma_deg.max(tilt.to_degrees());
        }
    }
}

fn mat(rows: &[[f64; 3]; 3]) -> Matrix3<f64> {
    Matrix3::from_fn(|r, c| rows[r][c])
}

fn invert(
    m: Matrix3<f64>,
    section: &'static str,
    field: &'static str,
) -> Result<Matrix3<f64>, CalibrationError> {
    if !m.iter().all(|v| v.is_finite()) {
        return Err(CalibrationError::Invalid {
            section,
            field,
            message: "expected finite numbers".into(),
        });
    }
    let det = m.determinant();
    if det.abs() < 1e-6 {
        return Err(CalibrationError::Invalid {
            section,
            field,
            message: format!(
                "matrix is singular (determinant {det:.3e}); expected an invertible 3x3 matrix"
            ),
        });
    }
    m.try_inverse().ok_or(CalibrationError::Invalid {
        section,
        field,
        message: "matrix is not invertible".into(),
    })
}

fn finite3(
    v: &[f64; 3],
    section: &'static str,
    field: &'static str,
) -> Result<Vec3, CalibrationError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(Vec3::new(v[0], v[1], v[2]))
    } else {
        Err(CalibrationError::Invalid {
            section,
            field,
            message: "expected three finite numbers".into(),
        })
    }
}

fn finite2(v: &[f64; 2], field: &'static str) -> Result<[f64; 2], CalibrationError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(*v)
    } else {
        Err(CalibrationError::Invalid {
            section: "coupling",
            field,
            message: "expected two finite numbers".into(),
        })
    }
}

/// The calibration with its matrices inverted once, ready to apply per sample.
#[derive(Debug, Clone, Copy)]
pub struct Calibrator {
    gyro_bias_rad_s: Vec3,
    gyro_s_inv: Matrix3<f64>,
    acc_offset_m_s2: Vec3,
    acc_ma_sa: Matrix3<f64>,
    mag_hard_iron_ut: Vec3,
    mag_ce_inv: Matrix3<f64>,
    coupling_linear: [f64; 2],
    coupling_quadratic_s_rad: [f64; 2],
}

impl Default for Calibrator {
    fn default() -> Self {
        Self {
            gyro_bias_rad_s: Vec3::zeros(),
            gyro_s_inv: Matrix3::identity(),
            acc_offset_m_s2: Vec3::zeros(),
            acc_ma_sa: Matrix3::identity(),
            mag_hard_iron_ut: Vec3::zeros(),
            mag_ce_inv: Matrix3::identity(),
            coupling_linear: [0.0; 2],
            coupling_quadratic_s_rad: [0.0; 2],
        }
    }
}

impl Calibrator {
    pub fn new(cal: &Calibration) -> Result<Self, CalibrationError> {
        let z = cal.accel.nonorthogonality;
        // (4): M_a lower-triangular with ζ_xy, ζ_zx, ζ_zy.
        let m_a = Matrix3::new(1.0, 0.0, 0.0, z[0], 1.0, 0.0, z[1], z[2], 1.0);
        let s_a = Matrix3::from_diagonal(&finite3(&cal.accel.scale, "accel", "scale")?);
        let acc_ma_sa = m_a * s_a;
        invert(acc_ma_sa, "accel", "scale/nonorthogonality")?;
        Ok(Self {
            gyro_bias_rad_s: finite3(&cal.gyro.bias_deg_s, "gyro", "bias_deg_s")?
                * (std::f64::consts::PI / 180.0),
            gyro_s_inv: invert(
                mat(&cal.gyro.scale_misalignment),
                "gyro",
                "scale_misalignment",
            )?,
            acc_offset_m_s2: finite3(&cal.accel.offset_m_s2, "accel", "offset_m_s2")?,
            acc_ma_sa,
            mag_hard_iron_ut: finite3(&cal.mag.hard_iron_ut, "mag", "hard_iron_ut")?,
            mag_ce_inv: invert(mat(&cal.mag.soft_iron), "mag", "soft_iron")?,
            coupling_linear: finite2(&cal.coupling.linear, "linear")?,
            coupling_quadratic_s_rad: finite2(&cal.coupling.quadratic_s_rad, "quadratic_s_rad")?,
        })
    }

    /// (1): ω_ib^b = S_g⁻¹ (ω̃ − b_g), then the spin coupling of the y and z axes removed.
    pub fn gyro(&self, raw_rad_s: &Vec3) -> Vec3 {
        let mut w = self.gyro_s_inv * (raw_rad_s - self.gyro_bias_rad_s);
        let x = w.x;
        for j in 0..2 {
            w[j + 1] -= self.coupling_linear[j] * x + self.coupling_quadratic_s_rad[j] * x * x;
        }
        w
    }

    /// (3): f^b = M_a S_a (f̃ − b_a).
    pub fn accel(&self, raw_m_s2: &Vec3) -> Vec3 {
        self.acc_ma_sa * (raw_m_s2 - self.acc_offset_m_s2)
    }

    /// (6): m^b = C_e⁻¹ (m̃ − ε).
    pub fn mag(&self, raw_ut: &Vec3) -> Vec3 {
        self.mag_ce_inv * (raw_ut - self.mag_hard_iron_ut)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A NaN in `[noise]` used to become the bias σ (and freeze the attitude): non-finite
    /// figures are skipped and the result is validated. Known answers for the rest: figures
    /// below the configured ones leave them; a faster, larger drift keeps the filter's 300 s
    /// memory with the same driving noise; a slower one is taken as it is; a noisy
    /// accelerometer raises the tilt σ.
    #[test]
    fn noise_section_raises_the_noise_and_keeps_the_bias_memory() {
        let quiet = NoiseCalibration {
            gyro_noise_density_deg_s_sqrt_hz: [0.01, f64::NAN, 0.012],
            gyro_bias_sigma_deg_s: [f64::NAN, 0.03, 0.02],
            gyro_bias_tau_s: [100.0, 250.0, f64::INFINITY],
            gyro_bias_instability_deg_s: [0.0; 3],
            accel_noise_density_m_s2_sqrt_hz: [0.002, 0.002, 0.003],
            accel_bias_instability_m_s2: [0.03, 0.02, f64::NAN],
        };
        let apply = |n: &NoiseCalibration| {
            let cal = Calibration {
                noise: Some(n.clone()),
                ..Default::default()
            };
            let mut cfg = crate::config::EstimatorConfig::default();
            let applied = cal.apply_to_config(&mut cfg).expect("valid");
            assert!(applied.noise && !applied.timing);
            assert!(cfg.validate().is_ok());
            cfg
        };
        let defaults = crate::config::EstimatorConfig::default();
        let (p0, tilt0) = (&defaults.process, defaults.low_dynamic.tilt_sigma_deg);

        // Below the defaults (0.02 °/s/√Hz; 0.1 °/s over 300 s; 0.176° of tilt against 0.5°).
        let cfg = apply(&quiet);
        assert_eq!(cfg.process, *p0);
        assert_eq!(cfg.low_dynamic.tilt_sigma_deg, tilt0);

        // y drifts 0.1 °/s over 30 s: ten times the default's drive, kept over 300 s as
        // σ 0.1 √(300/30).
        let fast = NoiseCalibration {
            gyro_noise_density_deg_s_sqrt_hz: [0.03, f64::NAN, 0.012],
            gyro_bias_sigma_deg_s: [f64::NAN, 0.1, 0.02],
            gyro_bias_tau_s: [100.0, 30.0, f64::INFINITY],
            ..quiet.clone()
        };
        let cfg = apply(&fast);
        assert_eq!(cfg.process.gyro_noise_density_deg_s_sqrt_hz, 0.03);
        assert_eq!(cfg.process.gyro_bias_tau_s, p0.gyro_bias_tau_s);
        let want = 0.1 * (p0.gyro_bias_tau_s / 30.0).sqrt();
        assert!((cfg.process.gyro_bias_sigma_deg_s - want).abs() < 1e-12);

        // 0.2 °/s over 1000 s drives more than the default and is slower: taken as it is;
        // 0.2 m/s² of bias instability is 1.17° of tilt.
        let slow = NoiseCalibration {
            gyro_bias_sigma_deg_s: [0.2, 0.2, 0.2],
            gyro_bias_tau_s: [1000.0, 1000.0, 1000.0],
            accel_bias_instability_m_s2: [0.2, 0.0, 0.0],
            ..quiet
        };
        let cfg = apply(&slow);
        assert_eq!(cfg.process.gyro_bias_sigma_deg_s, 0.2);
        assert_eq!(cfg.process.gyro_bias_tau_s, 1000.0);
        let want = (0.003f64).hypot(0.2) / crate::earth::STANDARD_GRAVITY_M_S2;
        assert!((cfg.low_dynamic.tilt_sigma_deg - want.to_degrees()).abs() < 1e-9);
    }

    /// `[timing]` sets the IMU delay; one beyond what the output may be carried over is
    /// refused, naming the field.
    #[test]
    fn timing_section_sets_the_imu_delay_and_is_validated() {
        let mut cal = Calibration {
            timing: Some(TimingCalibration {
                imu_delay_s: 0.0042,
            }),
            ..Default::default()
        };
        let mut cfg = crate::config::EstimatorConfig::default();
        let applied = cal.apply_to_config(&mut cfg).expect("valid");
        assert!(applied.timing && !applied.noise);
        assert_eq!(cfg.process.imu_delay_s, 0.0042);
        cal.timing = Some(TimingCalibration { imu_delay_s: 0.5 });
        let e = cal
            .apply_to_config(&mut crate::config::EstimatorConfig::default())
            .expect_err("0.5 s refused")
            .to_string();
        assert!(e.contains("imu_delay_s"), "{e}");
        cal.timing = Some(TimingCalibration {
            imu_delay_s: f64::NAN,
        });
        assert!(
            cal.apply_to_config(&mut crate::config::EstimatorConfig::default())
                .is_err()
        );
    }

    #[test]
    fn identity_by_default() {
        let c = Calibrator::new(&Calibration::default()).expect("identity");
        let v = Vec3::new(1.0, -2.0, 3.0);
        assert_eq!(c.gyro(&v), v);
        assert_eq!(c.accel(&v), v);
        assert_eq!(c.mag(&v), v);
    }

    #[test]
    fn inverts_the_forward_models() {
        let mut cal = Calibration::default();
        cal.gyro.bias_deg_s = [-2.0511, -2.5848, -0.0043];
        cal.gyro.scale_misalignment = [
            [0.9976, 0.001, -0.002],
            [0.0005, 1.0033, 0.001],
            [0.0, -0.001, 1.0021],
        ];
        cal.accel.offset_m_s2 = [0.1, -0.05, 0.2];
        cal.accel.scale = [1.01, 0.99, 1.002];
        cal.accel.nonorthogonality = [0.001, -0.002, 0.0015];
        cal.mag.hard_iron_ut = [5.0, -3.0, 10.0];
        cal.mag.soft_iron = [[1.05, 0.02, 0.0], [0.02, 0.97, 0.01], [0.0, 0.01, 1.01]];
        let c = Calibrator::new(&cal).expect("valid");
        let truth = Vec3::new(0.3, -1.2, 18.0);
        // Forward models: ω̃ = S_g ω + b_g; f̃ = (M_a S_a)⁻¹ f + b_a; m̃ = C_e m + ε.
        let raw_gyro = mat(&cal.gyro.scale_misalignment) * truth
            + Vec3::from(cal.gyro.bias_deg_s) * (std::f64::consts::PI / 180.0);
        assert!((c.gyro(&raw_gyro) - truth).norm() < 1e-12);
        let raw_acc =
            c.acc_ma_sa.try_inverse().expect("inv") * truth + Vec3::from(cal.accel.offset_m_s2);
        assert!((c.accel(&raw_acc) - truth).norm() < 1e-12);
        let raw_mag = mat(&cal.mag.soft_iron) * truth + Vec3::from(cal.mag.hard_iron_ut);
        assert!((c.mag(&raw_mag) - truth).norm() < 1e-12);
        // And the TOML round trip.
        let back: Calibration =
            toml::from_str(&toml::to_string_pretty(&cal).expect("serialise")).expect("parse");
        assert_eq!(back, cal);
    }

    #[test]
    fn singular_matrix_is_a_clear_error() {
        let mut cal = Calibration::default();
        cal.mag.soft_iron = [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]];
        let err = Calibrator::new(&cal).expect_err("singular");
        assert!(err.to_string().contains("[mag] soft_iron"), "{err}");
    }
}
