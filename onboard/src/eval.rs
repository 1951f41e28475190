//! Running estimators over a recording and scoring them against its reference: the paper's
//! roll/pitch/yaw RMS and max (Tables 2 and 3) and the BROAD total/heading/inclination errors.

use crate::csvio::{Recording, RecordingInfo, RefFrame, Row};
use crate::estimator::Estimator;
use crate::math::{Quat, Vec3, euler_zyx, q_ned_from_enu, wrap_pi};
use nalgebra::Matrix3;
use serde::Serialize;
use std::time::Instant;

/// Error statistics over one window, degrees.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct WindowStats {
    pub roll_rms_deg: f64,
    pub pitch_rms_deg: f64,
    pub yaw_rms_deg: f64,
    pub roll_max_deg: f64,
    pub pitch_max_deg: f64,
    pub yaw_max_deg: f64,
    pub total_rms_deg: f64,
    pub heading_rms_deg: f64,
    pub inclination_rms_deg: f64,
    pub samples: usize,
}

/// Accumulates squared and maximum errors of [`attitude_errors`] over one window.
#[derive(Debug, Clone, Copy, Default)]
pub struct Accumulator {
    sq: [f64; 6],
    max: [f64; 3],
    n: usize,
}

impl Accumulator {
    pub fn add(&mut self, e: &[f64; 6]) {
        for i in 0..6 {
            self.sq[i] += e[i] * e[i];
        }
        for i in 0..3 {
            self.max[i] = self.max[i].max(e[i].abs());
        }
        self.n += 1;
    }
    pub fn finish(&self) -> Option<WindowStats> {
        if self.n == 0 {
            return None;
        }
        let rms = |i: usize| (self.sq[i] / self.n as f64).sqrt().to_degrees();
        Some(WindowStats {
            roll_rms_deg: rms(0),
            pitch_rms_deg: rms(1),
            yaw_rms_deg: rms(2),
            roll_max_deg: self.max[0].to_degrees(),
            pitch_max_deg: self.max[1].to_degrees(),
            yaw_max_deg: self.max[2].to_degrees(),
            total_rms_deg: rms(3),
            heading_rms_deg: rms(4),
            inclination_rms_deg: rms(5),
            samples: self.n,
        })
    }
}

/// Windows of one estimator (absent when the data cannot define them).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Windows {
    pub whole: Option<WindowStats>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gps_normal: Option<WindowStats>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gps_outage: Option<WindowStats>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub movement: Option<WindowStats>,
}

/// One estimator's result.
#[derive(Debug, Clone, Serialize)]
pub struct EstimatorResult {
    pub name: String,
    pub us_per_step: f64,
    pub rejected_samples: u64,
    pub windows: Windows,
    /// Counters: rejected samples by reason, covariance repairs and resets, outliers, mode
    /// switches, GPS outages, RBF trainings and corrections.
    pub stats: crate::estimator::EstimatorStats,
    /// How honest the uncertainty is (absent for estimators without a covariance).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub consistency: Option<Consistency>,
    /// The errors split by time scale over the `movement` window where the data marks one,
    /// the whole run otherwise (absent without a reference).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error_split: Option<ErrorSplit>,
}

/// How honest an estimator's uncertainty is: NIS per degree of freedom of each kind of
/// update (1 on average, 95 % of updates inside the χ² interval, when the models are right),
/// and how often the attitude error lies within 1.96 σ (0.95 when σ is right).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Consistency {
    pub updates: Vec<crate::estimator::KindNis>,
    /// Share of scored samples with |error| ≤ 1.96 σ: roll, pitch, yaw.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub coverage_95: Option<[f64; 3]>,
}

/// Accumulates σ coverage.
#[derive(Debug, Clone, Copy, Default)]
struct CoverageAcc {
    covered: [u64; 3],
    scored: u64,
    any_sigma: bool,
}

impl CoverageAcc {
    fn add(&mut self, est: &crate::estimator::Estimate, err: Option<&[f64; 6]>) {
        let sigma = est.attitude_sigma_rad;
        if sigma.iter().any(|s| *s > 0.0) {
            self.any_sigma = true;
        }
        if let Some(e) = err {
            self.scored += 1;
            for a in 0..3 {
                self.covered[a] += u64::from(e[a].abs() <= 1.96 * sigma[a]);
            }
        }
    }

    fn finish(&self, tally: Option<crate::estimator::NisTally>) -> Option<Consistency> {
        if !self.any_sigma {
            return None;
        }
        let n = self.scored.max(1) as f64;
        Some(Consistency {
            updates: tally.map(|t| t.summary()).unwrap_or_default(),
            coverage_95: (self.scored > 0).then(|| self.covered.map(|c| c as f64 / n)),
        })
    }
}

/// The scored errors split by time scale, roll / pitch / yaw, degrees: the RMS of their
/// means over consecutive blocks of `block_s` (what an estimator's tilt and heading
/// corrections leave: drift, a slow tilt or heading offset) and the RMS of their deviations
/// within the blocks (timing, vibration, the reference's own fast errors); slow² + fast² is
/// the window's mean square, exactly. Two shares of the fast part's variance say where it
/// comes from, each explained linearly (least squares on three axes within the blocks, so an
/// offset or a calibration of the sensor changes neither):
/// - `fast_explained_by_specific_force`: an error that follows the acceleration sample by
///   sample is a linear-acceleration effect — on the gyro (g-sensitivity), on a mount that
///   flexes, on a reference whose markers lag — or an estimator that follows the
///   accelerometer too closely (on the simulator, which has none of the others, `aukf-rbf`'s
///   share is 0–2 %);
/// - `fast_explained_by_rate`: an error that follows the body rate is a time offset between
///   the IMU and the reference (error ≈ ω Δt).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ErrorSplit {
    /// The window split: "movement" where the data marks one, "whole" otherwise.
    pub window: &'static str,
    pub block_s: f64,
    pub blocks: usize,
    pub slow_rms_deg: [f64; 3],
    pub fast_rms_deg: [f64; 3],
    pub fast_explained_by_specific_force: [f64; 3],
    pub fast_explained_by_rate: [f64; 3],
}

/// The block length of [`ErrorSplit`], s.
pub const ERROR_SPLIT_BLOCK_S: f64 = 1.0;

/// Σx and Σx eᵀ of one regressor x (3 axes) against the errors e over the current block
/// (Σx xᵀ runs over the whole window: centring it needs only the block's Σx), and the centred
/// sums S_xx, S_xe over the closed blocks.
#[derive(Debug, Clone, Copy, Default)]
struct CrossMoments {
    sum_x: Vec3,
    sum_xe: Matrix3<f64>,
    s_xx: Matrix3<f64>,
    s_xe: Matrix3<f64>,
}

impl CrossMoments {
    fn add(&mut self, x: &Vec3, e: &Vec3) {
        self.sum_x += x;
        self.s_xx += x * x.transpose();
        self.sum_xe += x * e.transpose();
    }

    /// Centres the block's sums (n samples, errors summing to `sum_e`) and starts a new one.
    fn close_block(&mut self, n: f64, sum_e: &Vec3) {
        self.s_xx -= self.sum_x * self.sum_x.transpose() / n;
        self.s_xe += self.sum_xe - self.sum_x * sum_e.transpose() / n;
        self.sum_x = Vec3::zeros();
        self.sum_xe = Matrix3::zeros();
    }

    /// The share of each error axis' within-block variance (`fast_sq`) that x explains:
    /// s_xeᵀ S_xx⁻¹ s_xe / fast² per axis.
    fn explained(&self, fast_sq: &Vec3) -> [f64; 3] {
        // A regressor that never changed within a block explains nothing.
        let Some(inv) = self.s_xx.try_inverse() else {
            return [0.0; 3];
        };
        let explained = (self.s_xe.transpose() * inv * self.s_xe).diagonal();
        std::array::from_fn(|a| {
            if fast_sq[a] > 0.0 {
                (explained[a] / fast_sq[a]).clamp(0.0, 1.0)
            } else {
                0.0
            }
        })
    }
}

/// The window's Σe² and the current block's Σe, folded into the slow part (n ē² a block) at
/// each block's end: constant memory. The fast part is what is left of Σe².
#[derive(Debug, Clone, Copy)]
struct SplitAcc {
    window: &'static str,
    block_start_ns: Option<u64>,
    n: f64,
    sum_e: Vec3,
    force: CrossMoments,
    rate: CrossMoments,
    blocks: usize,
    samples: f64,
    sum_sq: Vec3,
    slow_sq: Vec3,
}

impl SplitAcc {
    fn new(window: &'static str) -> Self {
        Self {
            window,
            block_start_ns: None,
            n: 0.0,
            sum_e: Vec3::zeros(),
            force: CrossMoments::default(),
            rate: CrossMoments::default(),
            blocks: 0,
            samples: 0.0,
            sum_sq: Vec3::zeros(),
            slow_sq: Vec3::zeros(),
        }
    }

    /// One scored sample: its errors `e_rad` ([`attitude_errors`]; roll, pitch, yaw are used)
    /// and the IMU sample they belong to.
    fn add(&mut self, e_rad: &[f64; 6], imu: &crate::sample::ImuSample) {
        let block_ns = (ERROR_SPLIT_BLOCK_S * 1e9) as u64;
        if self
            .block_start_ns
            .is_none_or(|t0| imu.stamp_ns.saturating_sub(t0) >= block_ns)
        {
            self.close_block();
            self.block_start_ns = Some(imu.stamp_ns);
        }
        let e = Vec3::new(e_rad[0], e_rad[1], e_rad[2]);
        self.n += 1.0;
        self.sum_e += e;
        self.sum_sq += e.component_mul(&e);
        self.force.add(&Vec3::from(imu.acc_body_m_s2), &e);
        self.rate.add(&Vec3::from(imu.gyr_body_rad_s), &e);
    }

    /// Folds the current block in: n ē² to the slow part, the centred cross moments to the
    /// regressions.
    fn close_block(&mut self) {
        let n = self.n;
        if n > 0.0 {
            self.blocks += 1;
            self.samples += n;
            self.slow_sq += self.sum_e.component_mul(&self.sum_e) / n;
            self.force.close_block(n, &self.sum_e);
            self.rate.close_block(n, &self.sum_e);
        }
        self.n = 0.0;
        self.sum_e = Vec3::zeros();
    }

    fn finish(&self) -> Option<ErrorSplit> {
        let mut acc = *self;
        acc.close_block();
        if acc.samples < 2.0 {
            return None;
        }
        let fast_sq = (acc.sum_sq - acc.slow_sq).map(|v| v.max(0.0));
        let rms = |sq: &Vec3| std::array::from_fn(|a| (sq[a] / acc.samples).sqrt().to_degrees());
        Some(ErrorSplit {
            window: acc.window,
            block_s: ERROR_SPLIT_BLOCK_S,
            blocks: acc.blocks,
            slow_rms_deg: rms(&acc.slow_sq),
            fast_rms_deg: rms(&fast_sq),
            fast_explained_by_specific_force: acc.force.explained(&fast_sq),
            fast_explained_by_rate: acc.rate.explained(&fast_sq),
        })
    }
}

/// The errors of `q_est` against `q_ref` (both `q_ned_from_body`), evaluated in the reference's
/// own navigation frame: [roll, pitch, yaw] Euler differences (wrapped), then BROAD's
/// total = 2 acos|w|, heading = 2 atan|z/w|, inclination = 2 acos √(w² + z²) of
/// q_err = q_est ⊗ q_ref⁻¹.
pub fn attitude_errors(q_est_ned: &Quat, q_ref_ned: &Quat, frame: RefFrame) -> [f64; 6] {
    let (qe, qr) = match frame {
        RefFrame::Ned => (*q_est_ned, *q_ref_ned),
        RefFrame::Enu => {
            let enu_from_ned = q_ned_from_enu().inverse();
            (enu_from_ned * q_est_ned, enu_from_ned * q_ref_ned)
        }
    };
    let ee = euler_zyx(&qe);
    let er = euler_zyx(&qr);
    let q_err = (qe * qr.inverse()).into_inner();
    let (w, z) = (q_err.w.abs(), q_err.k.abs());
    let total = 2.0 * w.clamp(0.0, 1.0).acos();
    let heading = 2.0 * (z / w.max(1e-12)).atan();
    let inclination = 2.0 * (w * w + z * z).sqrt().clamp(0.0, 1.0).acos();
    [
        wrap_pi(ee.x - er.x),
        wrap_pi(ee.y - er.y),
        wrap_pi(ee.z - er.z),
        total,
        heading,
        inclination,
    ]
}

/// Scores one estimator row by row (a run of any length in constant memory).
#[derive(Debug, Clone)]
pub struct Scorer {
    frame: RefFrame,
    has_gps_valid: bool,
    has_movement: bool,
    whole: Accumulator,
    normal: Accumulator,
    outage: Accumulator,
    moving: Accumulator,
    step_ns: u128,
    rows: usize,
    consistency: CoverageAcc,
    split: SplitAcc,
}

impl Scorer {
    pub fn new(info: &RecordingInfo) -> Self {
        Self {
            frame: info.ref_frame.unwrap_or(RefFrame::Ned),
            has_gps_valid: info.has_gps_valid,
            has_movement: info.has_movement,
            whole: Accumulator::default(),
            normal: Accumulator::default(),
            outage: Accumulator::default(),
            moving: Accumulator::default(),
            step_ns: 0,
            rows: 0,
            consistency: CoverageAcc::default(),
            split: SplitAcc::new(if info.has_movement {
                "movement"
            } else {
                "whole"
            }),
        }
    }

    /// One row and what the estimator made of it (`None`: rejected), with its step time.
    pub fn add(&mut self, row: &Row, est: Option<&crate::estimator::Estimate>, step_ns: u128) {
        self.rows += 1;
        self.step_ns += step_ns;
        let Some(est) = est else { return };
        let Some(q_ref) = row.ref_q_ned_from_body else {
            self.consistency.add(est, None);
            return;
        };
        let e = attitude_errors(&est.q_ned_from_body, &q_ref, self.frame);
        self.consistency.add(est, Some(&e));
        self.whole.add(&e);
        match row.gps_valid_state {
            Some(true) => self.normal.add(&e),
            Some(false) => self.outage.add(&e),
            None => {}
        }
        if row.movement == Some(true) {
            self.moving.add(&e);
        }
        if !self.has_movement || row.movement == Some(true) {
            let imu = &row.sample.imu;
            self.split.add(&e, imu);
        }
    }

    /// The result of `estimator`, reported as `name` (its own, or a label for one setting of
    /// it).
    pub fn finish(&self, estimator: &dyn Estimator, name: &str) -> EstimatorResult {
        let stats = estimator.stats();
        EstimatorResult {
            name: name.to_string(),
            us_per_step: self.step_ns as f64 / 1e3 / self.rows.max(1) as f64,
            rejected_samples: stats.rejected(),
            windows: Windows {
                whole: self.whole.finish(),
                gps_normal: self.has_gps_valid.then(|| self.normal.finish()).flatten(),
                gps_outage: self.has_gps_valid.then(|| self.outage.finish()).flatten(),
                movement: self.has_movement.then(|| self.moving.finish()).flatten(),
            },
            stats,
            consistency: self.consistency.finish(estimator.nis_tally()),
            error_split: self.split.finish(),
        }
    }
}

/// Runs one estimator over a recording; `per_sample` sees every estimate (for plots/CSV).
pub fn evaluate(
    rec: &Recording,
    estimator: &mut dyn Estimator,
    mut per_sample: impl FnMut(usize, &crate::estimator::Estimate),
) -> EstimatorResult {
    let mut scorer = Scorer::new(&rec.info());
    for (i, row) in rec.rows.iter().enumerate() {
        let t0 = Instant::now();
        let result = estimator.step(&row.sample).copied();
        let dt = t0.elapsed().as_nanos();
        if let Ok(est) = &result {
            per_sample(i, est);
        }
        scorer.add(row, result.as_ref().ok(), dt);
    }
    scorer.finish(estimator, estimator.name())
}

/// The report as one JSON object.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub input: String,
    pub samples: usize,
    pub estimators: Vec<EstimatorResult>,
}

/// " | LABEL N× (WHY)" for a count that happened, nothing for none.
fn counted(label: &str, n: u64, why: &str) -> String {
    if n == 0 {
        String::new()
    } else {
        format!(" | {label} {n}× ({why})")
    }
}

/// A text table shaped like the paper's Tables 2 and 3.
pub fn format_table(report: &Report) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    let _ = writeln!(out, "{}  ({} samples)", report.input, report.samples);
    // The estimator column fits the longest label (`NAME:CONFIG` for a setting of one).
    let ew = report
        .estimators
        .iter()
        .map(|r| r.name.chars().count())
        .max()
        .unwrap_or(0)
        .max(14);
    let _ = writeln!(
        out,
        "{:<ew$} {:<11} {:>7} {:>7} {:>7} | {:>7} {:>7} {:>7} | {:>7} {:>7} {:>7} | {:>7} {:>6}",
        "estimator",
        "window",
        "roll",
        "pitch",
        "yaw",
        "roll",
        "pitch",
        "yaw",
        "total",
        "head",
        "incl",
        "µs/step",
        "rej"
    );
    let _ = writeln!(
        out,
        "{:<w$} {:^23} | {:^23} | {:^23} |",
        "",
        "RMS error (°)",
        "max error (°)",
        "BROAD RMS (°)",
        w = ew + 12
    );
    for r in &report.estimators {
        let windows = [
            ("whole", &r.windows.whole),
            ("gps normal", &r.windows.gps_normal),
            ("gps outage", &r.windows.gps_outage),
            ("movement", &r.windows.movement),
        ];
        for (name, w) in windows {
            if let Some(w) = w {
                let _ = writeln!(
                    out,
                    "{:<ew$} {:<11} {:>7.3} {:>7.3} {:>7.3} | {:>7.2} {:>7.2} {:>7.2} | {:>7.3} {:>7.3} {:>7.3} | {:>7} {:>6}",
                    r.name,
                    name,
                    w.roll_rms_deg,
                    w.pitch_rms_deg,
                    w.yaw_rms_deg,
                    w.roll_max_deg,
                    w.pitch_max_deg,
                    w.yaw_max_deg,
                    w.total_rms_deg,
                    w.heading_rms_deg,
                    w.inclination_rms_deg,
                    // Unknown (a table of received messages) is shown as "-".
                    if r.us_per_step.is_finite() {
                        format!("{:.2}", r.us_per_step)
                    } else {
                        "-".into()
                    },
                    r.rejected_samples
                );
            }
        }
    }
    let mut header = false;
    for r in &report.estimators {
        let Some(c) = &r.consistency else { continue };
        if !header {
            let _ = writeln!(
                out,
                "consistency: mean NIS/dof per kind of update (1 when honest; share inside the \
                 χ² 95 % interval; RMS per component of the innovation and of R's σ, R less \
                 what the state takes on of it, and R's share of the innovation covariance \
                 S = R + P_zz), share of errors within 1.96 σ (roll/pitch/yaw; 0.95 when \
                 honest)"
            );
            header = true;
        }
        let kinds: Vec<String> = c
            .updates
            .iter()
            .map(|k| {
                format!(
                    "{} {:.2} ({:.0} %, {}×{}; innovation {:.2} {u}, R σ {:.2} {u}, R {:.0} % of S)",
                    k.kind,
                    k.mean_nis_dof,
                    100.0 * k.inside_95,
                    k.updates,
                    k.dof,
                    k.innovation_rms,
                    k.r_sigma,
                    100.0 * k.r_share,
                    u = k.unit
                )
            })
            .collect();
        let cover = c.coverage_95.map_or("-".to_string(), |v| {
            format!("{:.2}/{:.2}/{:.2}", v[0], v[1], v[2])
        });
        let delay = if r.stats.mag_delay_us > 0 {
            format!(
                " | magnetometer {:.1} ms late (learned)",
                r.stats.mag_delay_us as f64 * 1e-3
            )
        } else {
            String::new()
        };
        let gps_latency = if c
            .updates
            .iter()
            .any(|k| k.kind == "specific-force" && k.updates > 0)
        {
            format!(" | GPS {:.0} ms late", r.stats.gps_latency_us as f64 * 1e-3)
        } else {
            String::new()
        };
        let magnet = removed_field(
            "magnet on the body",
            r.stats.mag_hard_iron_nt,
            r.stats.mag_hard_iron_ms,
        );
        let offset = removed_field(
            "magnetometer offset",
            r.stats.mag_offset_nt,
            r.stats.mag_offset_ms,
        );
        let new_fields = counted(
            "new magnetic field",
            r.stats.mag_new_fields,
            "a steady disturbance; its direction from the held heading",
        );
        let course = counted(
            "GPS course not used",
            r.stats.course_disagreed,
            "it disagreed with the heading",
        );
        let _ = writeln!(
            out,
            "{:<ew$} {} | σ cover {}{gps_latency}{delay}{magnet}{offset}{new_fields}{course}",
            r.name,
            kinds.join(", "),
            cover
        );
    }
    let mut header = false;
    for r in &report.estimators {
        let Some(sp) = &r.error_split else { continue };
        if !header {
            let _ = writeln!(
                out,
                "error by time scale ({}, {:.0} s blocks; roll/pitch/yaw °): RMS of the \
                 blocks' means (slow: what the tilt and heading corrections leave) and within them \
                 (fast), and the shares of the fast part that follow the specific force sample \
                 by sample (a linear-acceleration effect on the gyro, the mount or the reference) \
                 and the body rate (a time offset to the reference)",
                sp.window, sp.block_s
            );
            header = true;
        }
        let three = |v: [f64; 3]| format!("{:.3}/{:.3}/{:.3}", v[0], v[1], v[2]);
        let share = |v: [f64; 3]| {
            format!(
                "{:.0}/{:.0}/{:.0} %",
                100.0 * v[0],
                100.0 * v[1],
                100.0 * v[2]
            )
        };
        let _ = writeln!(
            out,
            "{:<ew$} slow {} | fast {} | of the fast part, the specific force explains {}, the rate {}",
            r.name,
            three(sp.slow_rms_deg),
            three(sp.fast_rms_deg),
            share(sp.fast_explained_by_specific_force),
            share(sp.fast_explained_by_rate),
        );
    }
    out
}

/// " | LABEL (x, y, z) µT taken out for N s" for a field learned and taken out (`nt` in body
/// axes, nT, for `ms` milliseconds); empty when it never was.
fn removed_field(label: &str, nt: Option<[i64; 3]>, ms: u64) -> String {
    match nt {
        Some(b) if ms > 0 => {
            let b_ut = b.map(|v| v as f64 * 1e-3);
            format!(
                " | {label} ({:.2}, {:.2}, {:.2}) µT taken out for {:.1} s",
                b_ut[0],
                b_ut[1],
                b_ut[2],
                ms as f64 * 1e-3
            )
        }
        _ => String::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::quat_from_euler_zyx;

    /// Known answer: at 100 Hz over 20 blocks of 1 s, roll error = the block's offset c_k plus
    /// 0.05 rad per m/s² of the y specific force's 5 Hz swing plus a 7 Hz term the force does
    /// not have. Whole periods in every block: the sines have zero block means and are
    /// orthogonal, so slow = RMS(c_k), fast² = (0.05 B)²/2 + D²/2, and the force explains
    /// (0.05 B)² / ((0.05 B)² + D²); the rate (other frequencies) explains nothing.
    #[test]
    fn error_split_recovers_the_slow_the_fast_and_what_the_force_explains() {
        use std::f64::consts::TAU;
        let (b, d, k) = (2.0, 0.004, 0.05);
        let mut acc = SplitAcc::new("whole");
        let mut mean_sq = [0.0; 3];
        let n = 2000;
        let offset = |block: usize| 0.01 * ((block % 5) as f64 - 1.0);
        for i in 0..n {
            let t = i as f64 * 0.01;
            let block = i / 100;
            let f = [
                0.1 * (TAU * 3.0 * t).sin(),
                b * (TAU * 5.0 * t).sin(),
                -9.81 + 0.1 * (TAU * 19.0 * t).sin(),
            ];
            let w = [
                0.2 * (TAU * 11.0 * t).sin(),
                0.2 * (TAU * 13.0 * t).sin(),
                0.2 * (TAU * 17.0 * t).sin(),
            ];
            let roll = offset(block) + k * f[1] + d * (TAU * 7.0 * t).sin();
            let e = [roll, 0.003, 0.0, 0.0, 0.0, 0.0];
            for a in 0..3 {
                mean_sq[a] += e[a] * e[a] / n as f64;
            }
            let imu = crate::sample::ImuSample {
                stamp_ns: (i as u64) * 10_000_000,
                gyr_body_rad_s: w,
                acc_body_m_s2: f,
                mag_body_ut: None,
            };
            acc.add(&e, &imu);
        }
        let sp = acc.finish().expect("scored samples");
        assert_eq!(sp.blocks, 20);
        let slow = (0..20).map(|j| offset(j).powi(2)).sum::<f64>() / 20.0;
        let fast = (k * b).powi(2) / 2.0 + d * d / 2.0;
        let rel = |got_deg: f64, want_rad_sq: f64| {
            (got_deg.to_radians().powi(2) / want_rad_sq - 1.0).abs()
        };
        assert!(rel(sp.slow_rms_deg[0], slow) < 1e-9, "{sp:?}");
        assert!(rel(sp.fast_rms_deg[0], fast) < 1e-9, "{sp:?}");
        // slow² + fast² is the window's mean square, on every axis.
        for a in 0..3 {
            let total = sp.slow_rms_deg[a].powi(2) + sp.fast_rms_deg[a].powi(2);
            assert!((total - mean_sq[a].sqrt().to_degrees().powi(2)).abs() < 1e-9);
        }
        // A constant error is all slow.
        assert!(
            sp.fast_rms_deg[1] < 1e-6 && (sp.slow_rms_deg[1] - 0.003f64.to_degrees()).abs() < 1e-9
        );
        let share = (k * b).powi(2) / ((k * b).powi(2) + d * d);
        assert!(
            (sp.fast_explained_by_specific_force[0] - share).abs() < 1e-6,
            "{sp:?}"
        );
        assert!(sp.fast_explained_by_rate[0] < 1e-6, "{sp:?}");
    }

    #[test]
    fn broad_metric_separates_heading_and_inclination() {
        let q_ref = quat_from_euler_zyx(0.2, -0.1, 1.0);
        // Pure heading error of 3°: a rotation about the navigation vertical.
        let q_est = Quat::from_axis_angle(&nalgebra::Vector3::z_axis(), 3f64.to_radians()) * q_ref;
        let e = attitude_errors(&q_est, &q_ref, RefFrame::Ned);
        assert!(
            (e[3].to_degrees() - 3.0).abs() < 1e-9
                && (e[4].to_degrees() - 3.0).abs() < 1e-9
                && e[5].abs() < 1e-6
        );
        // Pure tilt error of 2° about north.
        let q_est = Quat::from_axis_angle(&nalgebra::Vector3::x_axis(), 2f64.to_radians()) * q_ref;
        let e = attitude_errors(&q_est, &q_ref, RefFrame::Enu);
        assert!((e[5].to_degrees() - 2.0).abs() < 1e-9 && e[4].abs() < 1e-6);
    }
}
