//! The one `Estimator` trait, what every estimator reports, and the input front end that all of
//! them share (sample checks and calibration).

use crate::accmag::attitude_from_acc_mag;
use crate::calibration::Calibrator;
use crate::config::EstimatorConfig;
use crate::math::{Quat, Vec3, all_finite, euler_zyx, quat_from_euler_zyx};
use crate::rbf::RbfStatus;
use crate::sample::{GpsEpoch, GpsFix, SensorSample};
use serde::Serialize;

/// Why a sample was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, thiserror::Error)]
#[serde(rename_all = "kebab-case")]
pub enum RejectReason {
    #[error("non-finite value in {0}")]
    NonFinite(&'static str),
    #[error("time did not increase")]
    TimeNotIncreasing,
    #[error("gap larger than the configured limit; not integrated over")]
    Gap,
    /// A value no sensor of this kind gives: |ω| > 100 rad/s, |f| > 2000 m/s², |B| > 10 mT.
    #[error("physically impossible {0}")]
    Implausible(&'static str),
    /// The step would have left the state non-finite; it was undone.
    #[error("numeric failure: the step was undone")]
    NumericFailure,
}

/// Low- or high-dynamic mode (Section 3.3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum DynamicMode {
    #[default]
    Low,
    High,
}

/// GPS aiding status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum GpsAiding {
    /// No fix seen yet.
    #[default]
    None,
    /// Fixes arrive.
    Normal,
    /// Fixes stopped (no-fix epochs or a timeout).
    Outage,
}

/// Which measurement (or substitute) the last update used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum MeasurementKind {
    #[default]
    None,
    /// (23): accelerometer roll/pitch and magnetometer yaw (3 degrees of freedom).
    AccMag,
    /// Accelerometer roll/pitch alone (2): no magnetometer, or its field disturbed.
    Tilt,
    /// Magnetometer yaw (8)–(9) alone, tilt-compensated with the filter's attitude (1).
    MagYaw,
    /// (24)–(26): specific force in NED from GPS velocity.
    SpecificForce,
    /// The spin axis' heading from the GPS course over ground (1).
    Course,
    /// (56): RBF output in place of K(z − ẑ) during a GPS outage.
    RbfCorrection,
    /// Accelerometer tilt with inflated noise during a GPS outage (`aukf-fallback`).
    TiltFallback,
    /// Outlier rejected by the innovation gate.
    Rejected,
}

impl MeasurementKind {
    /// Its name in reports and telemetry (the serialised name).
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::AccMag => "acc-mag",
            Self::Tilt => "tilt",
            Self::MagYaw => "mag-yaw",
            Self::SpecificForce => "specific-force",
            Self::Course => "course",
            Self::RbfCorrection => "rbf-correction",
            Self::TiltFallback => "tilt-fallback",
            Self::Rejected => "rejected",
        }
    }

    /// The factor from its measurement's units to the report's, and the report's unit: the
    /// specific force is in m/s², every other kind in radians, reported in degrees.
    pub fn report_unit(self) -> (f64, &'static str) {
        match self {
            Self::SpecificForce => (1.0, "m/s²"),
            _ => (1.0_f64.to_degrees(), "°"),
        }
    }
}

/// One update's kind, dof and NIS/dof.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct UpdateNis {
    pub kind: MeasurementKind,
    pub dof: u8,
    pub nis_dof: f64,
}

/// What an estimator reports after every sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Estimate {
    pub stamp_ns: u64,
    pub q_ned_from_body: Quat,
    /// ZYX Euler angles [roll, pitch, yaw], rad.
    pub euler_rad: Vec3,
    pub gyro_bias_rad_s: Vec3,
    /// Scale-factor error of the spin-axis gyro (it reads (1 + s) ω; 0 where not estimated).
    pub spin_scale: f64,
    /// The accelerometer's residual bias, body axes, m/s² (it reads f + b; 0 where not
    /// estimated).
    pub acc_bias_body_m_s2: Vec3,
    /// Diagonal of P: attitude error (rad²) then bias (rad²/s²).
    pub p_diag: [f64; 6],
    pub mode: DynamicMode,
    /// Adaptive scale factor of the last update (1 when not adaptive).
    pub mu: f64,
    pub measurement: MeasurementKind,
    /// Residual ε of the last update (39) and its predicted variance (diagonal of S).
    pub residual: [f64; 3],
    pub residual_var: [f64; 3],
    /// Normalised innovation squared of the last update, from the unadapted innovation
    /// covariance (μ = 1): χ²(`dof`) when the models are right.
    pub nis: f64,
    /// Degrees of freedom of the last update (its measurement's dimension; 0: none).
    pub dof: u8,
    /// `nis / dof` (expectation 1; 0 when there was no update).
    pub nis_dof: f64,
    /// The step's earlier updates when it made more than one (a tilt, then a heading from the
    /// same window; a specific force, then a course), in order; unused slots have kind
    /// `None`. The fields above are the last one's.
    pub earlier: [UpdateNis; 2],
    /// 1σ of roll, pitch and yaw (ZYX Euler angles) from the attitude covariance and, in the
    /// attitude filters, what the estimate takes on that P does not hold (a calibration
    /// residual, a mounting), rad.
    pub attitude_sigma_rad: [f64; 3],
    /// The magnetometer's field is disturbed (norm, dip or their rate off the learned field):
    /// heading held on the gyro.
    pub mag_disturbed: bool,
    /// A magnet's field learned on the body is being taken out of the magnetometer's (whose
    /// raw field is disturbed; the corrected one gives the heading).
    pub mag_magnet_removed: bool,
    /// The magnetometer's residual offset (what its calibration left), learned from the clean
    /// field, is being taken out.
    pub mag_offset_removed: bool,
    /// The magnetometer's delay behind the gyro as learned and compensated so far, s.
    pub mag_delay_s: f64,
    pub gps: GpsAiding,
    pub rbf: RbfStatus,
}

impl Default for Estimate {
    fn default() -> Self {
        Self {
            stamp_ns: 0,
            q_ned_from_body: Quat::identity(),
            euler_rad: Vec3::zeros(),
            gyro_bias_rad_s: Vec3::zeros(),
            spin_scale: 0.0,
            acc_bias_body_m_s2: Vec3::zeros(),
            p_diag: [0.0; 6],
            mode: DynamicMode::Low,
            mu: 1.0,
            measurement: MeasurementKind::None,
            residual: [0.0; 3],
            residual_var: [0.0; 3],
            nis: 0.0,
            dof: 0,
            nis_dof: 0.0,
            earlier: [UpdateNis::default(); 2],
            attitude_sigma_rad: [0.0; 3],
            mag_disturbed: false,
            mag_magnet_removed: false,
            mag_offset_removed: false,
            mag_delay_s: 0.0,
            gps: GpsAiding::None,
            rbf: RbfStatus::default(),
        }
    }
}

impl Estimate {
    /// Sets the attitude and its Euler angles together.
    pub fn set_attitude(&mut self, q: Quat) {
        self.q_ned_from_body = q;
        self.euler_rad = euler_zyx(&q);
    }

    /// Sets `attitude_sigma_rad` from the attitude-error covariance in body axes (the tangent
    /// space of q ⊗ exp(δθ)): δ(roll, pitch, yaw) = W⁻¹ δθ with W the ZYX Euler-rate matrix
    /// (ω_body = W · d[roll, pitch, yaw]/dt), so Σ_euler = W⁻¹ P W⁻ᵀ. Near ±90° pitch roll and
    /// yaw are ill-defined: their σ is capped at 180°.
    pub fn set_attitude_sigma(&mut self, p_att_body: &nalgebra::Matrix3<f64>) {
        let (sr, cr) = self.euler_rad.x.sin_cos();
        let (sp, cp) = self.euler_rad.y.sin_cos();
        let cp = if cp.abs() < 1e-3 {
            1e-3f64.copysign(cp)
        } else {
            cp
        };
        // W⁻¹ for ω = W ė with W = [[1, 0, −sθ], [0, cφ, sφcθ], [0, −sφ, cφcθ]].
        let w_inv = nalgebra::Matrix3::new(
            1.0,
            sr * sp / cp,
            cr * sp / cp,
            0.0,
            cr,
            -sr,
            0.0,
            sr / cp,
            cr / cp,
        );
        let s = w_inv * p_att_body * w_inv.transpose();
        for i in 0..3 {
            self.attitude_sigma_rad[i] = s[(i, i)].max(0.0).sqrt().min(std::f64::consts::PI);
        }
    }
}

/// Counters an estimator keeps (reported, never a panic).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct EstimatorStats {
    pub accepted: u64,
    pub rejected_non_finite: u64,
    pub rejected_time: u64,
    pub rejected_gap: u64,
    pub rejected_implausible: u64,
    /// Steps undone because they left the state non-finite.
    pub numeric_failures: u64,
    pub cholesky_repairs: u64,
    pub covariance_resets: u64,
    pub skipped_updates: u64,
    pub outliers_rejected: u64,
    pub mode_switches: u64,
    pub gps_outages: u64,
    pub rbf_trainings: u64,
    pub rbf_corrections: u64,
    /// Windows in which the magnetometer's field was judged disturbed (heading held).
    pub mag_disturbed_windows: u64,
    /// Disturbances that stayed steady long enough to become the new field.
    pub mag_new_fields: u64,
    /// The magnetometer's delay behind the gyro as learned and compensated, µs.
    pub mag_delay_us: u64,
    /// The GPS latency used for the specific force (learned unless configured), µs.
    pub gps_latency_us: u64,
    /// Time during which a magnet's field learned on the body was taken out of the field, ms.
    pub mag_hard_iron_ms: u64,
    /// The magnet's field last taken out (the centre of the sphere fitted to the field
    /// samples), body axes, nT.
    pub mag_hard_iron_nt: Option<[i64; 3]>,
    /// Milliseconds during which the magnetometer's residual offset was taken out.
    pub mag_offset_ms: u64,
    /// That offset as last learned (the centre of the sphere fitted to the clean field), body
    /// axes, nT; None when it was never taken out.
    pub mag_offset_nt: Option<[i64; 3]>,
    /// GPS course updates made, and courses not used because they disagreed with the heading
    /// by more than the gate (a spin axis that does not point along the travel).
    pub course_updates: u64,
    pub course_disagreed: u64,
}

impl EstimatorStats {
    pub fn rejected(&self) -> u64 {
        self.rejected_non_finite
            + self.rejected_time
            + self.rejected_gap
            + self.rejected_implausible
            + self.numeric_failures
    }
}

/// NIS statistics of one kind of update.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct KindNis {
    pub kind: &'static str,
    pub dof: u8,
    pub updates: u64,
    pub mean_nis_dof: f64,
    /// Share of updates whose NIS is inside the two-sided 95 % interval of χ²(dof).
    pub inside_95: f64,
    /// What makes the NIS, innovation² / (R + P_zz): the innovation and R's σ, RMS per
    /// component in the kind's unit (`unit`), and R's mean share of R + P_zz (traces; the rest
    /// is the filter's own uncertainty). An innovation much smaller than R's σ with R most of
    /// the sum says R is too large, or that the measurement's error is slow and the filter has
    /// followed it; with P_zz most of it, the filter's own σ is too large.
    pub innovation_rms: f64,
    pub r_sigma: f64,
    pub r_share: f64,
    pub unit: &'static str,
}

/// One update, for [`NisTally::add`]: its NIS, dof, and the traces of εεᵀ, R and P_zz.
#[derive(Debug, Clone, Copy)]
pub struct UpdateStat {
    pub nis: f64,
    pub dof: u8,
    pub innovation_sq: f64,
    pub r_trace: f64,
    pub predicted_trace: f64,
}

#[derive(Debug, Clone, Copy, Default)]
struct KindSums {
    dof: u8,
    updates: u64,
    nis_dof: f64,
    inside_95: u64,
    innovation_sq: f64,
    r_trace: f64,
    r_share: f64,
}

/// Tallies the NIS of every update by kind (a step can make more than one update: tilt and
/// yaw), in constant memory.
#[derive(Debug, Clone, Copy, Default)]
pub struct NisTally {
    kinds: [KindSums; 7],
}

/// The kinds of update whose NIS is tallied.
const TALLY_KINDS: [MeasurementKind; 7] = [
    MeasurementKind::AccMag,
    MeasurementKind::Tilt,
    MeasurementKind::MagYaw,
    MeasurementKind::SpecificForce,
    MeasurementKind::Course,
    MeasurementKind::TiltFallback,
    MeasurementKind::RbfCorrection,
];

impl NisTally {
    pub fn add(&mut self, kind: MeasurementKind, u: &UpdateStat) {
        let Some(i) = TALLY_KINDS.iter().position(|k| *k == kind) else {
            return;
        };
        let finite = [u.nis, u.innovation_sq, u.r_trace, u.predicted_trace]
            .iter()
            .all(|v| v.is_finite());
        if u.dof == 0 || !finite {
            return;
        }
        let k = &mut self.kinds[i];
        k.dof = u.dof;
        k.updates += 1;
        k.nis_dof += u.nis / f64::from(u.dof);
        if let Some((lo, hi)) = crate::chi2::chi2_95(u32::from(u.dof)) {
            k.inside_95 += u64::from((lo..=hi).contains(&u.nis));
        }
        k.innovation_sq += u.innovation_sq;
        k.r_trace += u.r_trace;
        let s_trace = u.r_trace + u.predicted_trace;
        k.r_share += if s_trace > 0.0 {
            u.r_trace / s_trace
        } else {
            0.0
        };
    }

    pub fn summary(&self) -> Vec<KindNis> {
        self.kinds
            .iter()
            .zip(TALLY_KINDS)
            .filter(|(k, _)| k.updates > 0)
            .map(|(k, kind)| {
                let (scale, unit) = kind.report_unit();
                let rms = |sum: f64| (sum / (k.updates as f64 * f64::from(k.dof))).sqrt() * scale;
                KindNis {
                    kind: kind.name(),
                    dof: k.dof,
                    updates: k.updates,
                    mean_nis_dof: k.nis_dof / k.updates as f64,
                    inside_95: k.inside_95 as f64 / k.updates as f64,
                    innovation_rms: rms(k.innovation_sq),
                    r_sigma: rms(k.r_trace),
                    r_share: k.r_share / k.updates as f64,
                    unit,
                }
            })
            .collect()
    }
}

/// Every estimator: one sample in, the estimate out. `step` allocates nothing, does no I/O and
/// takes no locks.
pub trait Estimator: Send {
    /// The name used on the command line and in reports.
    fn name(&self) -> &'static str;
    /// Feeds one raw sample. A bad sample is counted and its reason returned; the state is kept.
    fn step(&mut self, sample: &SensorSample) -> Result<&Estimate, RejectReason>;
    /// The latest estimate.
    fn estimate(&self) -> &Estimate;
    /// Counters.
    fn stats(&self) -> EstimatorStats;
    /// The NIS of its updates by kind (none for estimators without a covariance).
    fn nis_tally(&self) -> Option<NisTally> {
        None
    }
    /// Takes a new, validated configuration between two steps (a live parameter change).
    /// Refused, with the reason, where the change needs a new estimator
    /// ([`crate::config::restart_needed`]) or the estimator has no such parameters.
    fn reconfigure(&mut self, cfg: &EstimatorConfig) -> Result<(), String> {
        let _ = cfg;
        Err(format!("{} has no live parameters", self.name()))
    }
}

/// A checked, calibrated sample.
#[derive(Debug, Clone, Copy)]
pub struct Accepted {
    pub stamp_ns: u64,
    /// Time since the previous accepted sample, s (0 for the first).
    pub dt_s: f64,
    pub gyr_body_rad_s: Vec3,
    pub acc_body_m_s2: Vec3,
    pub mag_body_ut: Option<Vec3>,
    pub gps: Option<GpsEpoch>,
}

impl Accepted {
    pub fn gps_fix(&self) -> Option<&GpsFix> {
        match &self.gps {
            Some(GpsEpoch::Fix(f)) => Some(f),
            _ => None,
        }
    }
}

/// Checks samples (finite, time increasing, no large gap) and applies the calibration (1)–(6).
#[derive(Debug, Clone)]
pub struct Frontend {
    calibrator: Calibrator,
    max_gap_ns: u64,
    last_stamp_ns: Option<u64>,
    /// Length of the last gap (the time the sample that was refused as a gap skipped), s.
    pub last_gap_s: f64,
    pub stats: EstimatorStats,
}

impl Frontend {
    pub fn new(calibrator: Calibrator, cfg: &EstimatorConfig) -> Self {
        Self {
            calibrator,
            max_gap_ns: (cfg.input.max_gap_s * 1e9) as u64,
            last_stamp_ns: None,
            last_gap_s: 0.0,
            stats: EstimatorStats::default(),
        }
    }

    fn check(sample: &SensorSample) -> Result<(), RejectReason> {
        let imu = &sample.imu;
        if !all_finite(&imu.gyr_body_rad_s) {
            return Err(RejectReason::NonFinite("gyr_body_rad_s"));
        }
        if !all_finite(&imu.acc_body_m_s2) {
            return Err(RejectReason::NonFinite("acc_body_m_s2"));
        }
        if let Some(m) = &imu.mag_body_ut
            && !all_finite(m)
        {
            return Err(RejectReason::NonFinite("mag_body_ut"));
        }
        if let Some(GpsEpoch::Fix(f)) = &sample.gps
            && !(all_finite(&[f.lat_deg, f.lon_deg, f.alt_m]) && all_finite(&f.vel_ned_m_s))
        {
            return Err(RejectReason::NonFinite("gps"));
        }
        Ok(())
    }

    /// Values no sensor of these kinds gives (an order of magnitude beyond the fastest
    /// spinning projectile and the hardest shock a MEMS part survives).
    pub const MAX_RATE_RAD_S: f64 = 100.0;
    pub const MAX_SPECIFIC_FORCE_M_S2: f64 = 2000.0;
    pub const MAX_FIELD_UT: f64 = 10_000.0;

    fn plausible(sample: &SensorSample) -> Result<(), RejectReason> {
        let norm = |v: &[f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        let imu = &sample.imu;
        if norm(&imu.gyr_body_rad_s) > Self::MAX_RATE_RAD_S {
            return Err(RejectReason::Implausible("gyr_body_rad_s"));
        }
        if norm(&imu.acc_body_m_s2) > Self::MAX_SPECIFIC_FORCE_M_S2 {
            return Err(RejectReason::Implausible("acc_body_m_s2"));
        }
        if imu
            .mag_body_ut
            .is_some_and(|m| norm(&m) > Self::MAX_FIELD_UT)
        {
            return Err(RejectReason::Implausible("mag_body_ut"));
        }
        if let Some(GpsEpoch::Fix(f)) = &sample.gps
            && (f.lat_deg.abs() > 90.0 || f.lon_deg.abs() > 360.0 || norm(&f.vel_ned_m_s) > 3000.0)
        {
            return Err(RejectReason::Implausible("gps"));
        }
        Ok(())
    }

    /// Checks and calibrates one sample.
    pub fn accept(&mut self, sample: &SensorSample) -> Result<Accepted, RejectReason> {
        if let Err(e) = Self::check(sample) {
            self.stats.rejected_non_finite += 1;
            return Err(e);
        }
        if let Err(e) = Self::plausible(sample) {
            self.stats.rejected_implausible += 1;
            return Err(e);
        }
        let stamp_ns = sample.imu.stamp_ns;
        let dt_s = match self.last_stamp_ns {
            None => 0.0,
            Some(last) if stamp_ns <= last => {
                self.stats.rejected_time += 1;
                return Err(RejectReason::TimeNotIncreasing);
            }
            Some(last) if stamp_ns - last > self.max_gap_ns => {
                // Re-anchor time here; the state is not propagated across the gap.
                self.last_gap_s = (stamp_ns - last) as f64 * 1e-9;
                self.last_stamp_ns = Some(stamp_ns);
                self.stats.rejected_gap += 1;
                return Err(RejectReason::Gap);
            }
            Some(last) => (stamp_ns - last) as f64 * 1e-9,
        };
        let imu = &sample.imu;
        let accepted = Accepted {
            stamp_ns,
            dt_s,
            gyr_body_rad_s: self.calibrator.gyro(&Vec3::from(imu.gyr_body_rad_s)),
            acc_body_m_s2: self.calibrator.accel(&Vec3::from(imu.acc_body_m_s2)),
            mag_body_ut: imu.mag_body_ut.map(|m| self.calibrator.mag(&Vec3::from(m))),
            gps: sample.gps,
        };
        if !(accepted.gyr_body_rad_s.iter().all(|v| v.is_finite())
            && accepted.acc_body_m_s2.iter().all(|v| v.is_finite())
            && accepted
                .mag_body_ut
                .is_none_or(|m| m.iter().all(|v| v.is_finite())))
        {
            self.stats.rejected_non_finite += 1;
            return Err(RejectReason::NonFinite("calibrated sample"));
        }
        self.last_stamp_ns = Some(stamp_ns);
        self.stats.accepted += 1;
        Ok(accepted)
    }
}

/// Initial attitude from one sample: roll/pitch from the accelerometer, yaw from the
/// magnetometer (0 without one).
pub fn initial_attitude(s: &Accepted, declination_rad: f64) -> Quat {
    let (roll, pitch, yaw) =
        attitude_from_acc_mag(&s.acc_body_m_s2, s.mag_body_ut.as_ref(), declination_rad);
    quat_from_euler_zyx(roll, pitch, yaw.unwrap_or(0.0))
}

/// What a model of the earth's field gives at a place and date: the declination (east
/// positive) and the total intensity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelField {
    pub declination_rad: f64,
    pub intensity_ut: f64,
}

/// A model of the earth's magnetic field at a place and date (year, day of the year); `None`
/// outside its range. The `onboard` crate gives the World Magnetic Model's.
pub type DeclinationModel =
    fn(lat_deg: f64, lon_deg: f64, alt_m: f64, date: (i32, u16)) -> Option<ModelField>;

/// Declination handling shared by all estimators: a configured value, or the model's at the
/// first GPS fix, else 0. The model's total intensity at that fix is kept too (what a
/// calibrated magnetometer's norm should be there), whether or not the declination is
/// configured.
#[derive(Debug, Clone, Copy)]
pub struct Declination {
    pub rad: f64,
    model: Option<DeclinationModel>,
    configured: bool,
    resolved: bool,
    date: (i32, u16),
    intensity_ut: Option<f64>,
}

impl Declination {
    pub fn new(cfg: &EstimatorConfig, model: Option<DeclinationModel>) -> Self {
        let date = crate::config::parse_date(&cfg.input.wmm_date).unwrap_or((2026, 182));
        Self {
            rad: cfg.input.declination_deg.map_or(0.0, f64::to_radians),
            model,
            configured: cfg.input.declination_deg.is_some(),
            resolved: false,
            date,
            intensity_ut: None,
        }
    }

    /// On the first fix: the model's intensity is kept, and when the declination comes from
    /// the model, the change (rad) that the caller rotates its yaw by is returned.
    pub fn on_fix(&mut self, fix: &GpsFix) -> Option<f64> {
        let model = self.model?;
        if self.resolved {
            return None;
        }
        self.resolved = true;
        let f = model(fix.lat_deg, fix.lon_deg, fix.alt_m, self.date)?;
        self.intensity_ut =
            (f.intensity_ut.is_finite() && f.intensity_ut > 0.0).then_some(f.intensity_ut);
        if self.configured {
            return None;
        }
        let change = f.declination_rad - self.rad;
        self.rad = f.declination_rad;
        Some(change)
    }

    /// The model's total intensity at the first fix, µT.
    pub fn intensity_ut(&self) -> Option<f64> {
        self.intensity_ut
    }
}

/// Rotates an attitude about the NED down axis by `yaw_change_rad`.
pub fn rotate_yaw(q: &Quat, yaw_change_rad: f64) -> Quat {
    Quat::from_axis_angle(&Vec3::z_axis(), yaw_change_rad) * q
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model(_: f64, _: f64, _: f64, _: (i32, u16)) -> Option<ModelField> {
        Some(ModelField {
            declination_rad: -0.15,
            intensity_ut: 54.5,
        })
    }

    fn fix() -> GpsFix {
        GpsFix {
            lat_deg: 41.8,
            lon_deg: 123.4,
            alt_m: 50.0,
            vel_ned_m_s: [0.0; 3],
        }
    }

    /// Two tilt updates and one specific force: the means, RMS and shares by hand, the tilt's
    /// in degrees and the specific force's in m/s²; a non-finite update is not counted.
    #[test]
    fn the_nis_tally_gives_each_kinds_innovation_r_and_share() {
        let mut t = NisTally::default();
        let d = 1.0_f64.to_radians();
        // Tilt: ε = (1°, 1°) then (3°, 1°); R = diag(2°², 2°²) both times; P_zz traces 4°², 12°².
        for (e0, e1, p) in [(1.0, 1.0, 4.0), (3.0, 1.0, 12.0)] {
            t.add(
                MeasurementKind::Tilt,
                &UpdateStat {
                    nis: 1.0,
                    dof: 2,
                    innovation_sq: (e0 * d).powi(2) + (e1 * d).powi(2),
                    r_trace: 4.0 * d * d,
                    predicted_trace: p * d * d,
                },
            );
        }
        t.add(
            MeasurementKind::SpecificForce,
            &UpdateStat {
                nis: 6.0,
                dof: 3,
                innovation_sq: 0.27,
                r_trace: 0.12,
                predicted_trace: 0.0,
            },
        );
        t.add(
            MeasurementKind::SpecificForce,
            &UpdateStat {
                nis: f64::NAN,
                dof: 3,
                innovation_sq: 1.0,
                r_trace: 1.0,
                predicted_trace: 1.0,
            },
        );
        let s = t.summary();
        assert_eq!(s.len(), 2);
        let tilt = &s[0];
        assert_eq!(
            (tilt.kind, tilt.dof, tilt.updates, tilt.unit),
            ("tilt", 2, 2, "°")
        );
        assert!((tilt.mean_nis_dof - 0.5).abs() < 1e-12);
        // (1 + 1 + 9 + 1) / 4 = 3 deg²; R 2 deg² per component; shares 4/8 and 4/16.
        assert!(
            (tilt.innovation_rms - 3.0_f64.sqrt()).abs() < 1e-9,
            "{tilt:?}"
        );
        assert!((tilt.r_sigma - 2.0_f64.sqrt()).abs() < 1e-9, "{tilt:?}");
        assert!((tilt.r_share - 0.375).abs() < 1e-12, "{tilt:?}");
        let sf = &s[1];
        assert_eq!(
            (sf.kind, sf.updates, sf.unit),
            ("specific-force", 1, "m/s²")
        );
        assert!((sf.mean_nis_dof - 2.0).abs() < 1e-12);
        assert!((sf.innovation_rms - 0.3).abs() < 1e-12, "{sf:?}");
        assert!((sf.r_sigma - 0.2).abs() < 1e-12, "{sf:?}");
        assert!((sf.r_share - 1.0).abs() < 1e-12, "{sf:?}");
    }

    /// A kind's name is its serialised one.
    #[test]
    fn measurement_names_are_the_serialised_ones() {
        use MeasurementKind::*;
        for k in [
            None,
            AccMag,
            Tilt,
            MagYaw,
            SpecificForce,
            Course,
            RbfCorrection,
            TiltFallback,
            Rejected,
        ] {
            let serialised = serde_json::to_string(&k).expect("serialise");
            assert_eq!(serialised, format!("\"{}\"", k.name()));
        }
    }

    /// From the model: the first fix gives the declination (the change returned once) and the
    /// intensity. Configured: the declination stays, the intensity still comes from the model.
    #[test]
    fn the_first_fix_gives_the_models_declination_and_intensity() {
        let mut d = Declination::new(&EstimatorConfig::default(), Some(model));
        assert_eq!(d.intensity_ut(), None);
        assert_eq!(d.on_fix(&fix()), Some(-0.15));
        assert_eq!(d.on_fix(&fix()), None);
        assert_eq!((d.rad, d.intensity_ut()), (-0.15, Some(54.5)));
        let mut cfg = EstimatorConfig::default();
        cfg.input.declination_deg = Some(5.0);
        let mut d = Declination::new(&cfg, Some(model));
        assert_eq!(d.on_fix(&fix()), None);
        assert_eq!((d.rad, d.intensity_ut()), (5f64.to_radians(), Some(54.5)));
        let mut none = Declination::new(&EstimatorConfig::default(), None);
        assert_eq!((none.on_fix(&fix()), none.intensity_ut()), (None, None));
    }
}
