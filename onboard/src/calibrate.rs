//! Calibration from raw test data (the paper's Section 2.3): each function takes a recording in
//! the sensor CSV format, says how good the data was for the job, and fails with a clear
//! message when it cannot give an answer.
//!
//! - [`gyro`]: bias, scale factors and misalignment of (1)–(2) by least squares against the
//!   turntable's true rate (`ref_gyr_*`), ω̃_i = Σ_j S_ij ω_j + b_i (+ c_i ω_x² on y and z,
//!   the spin coupling, estimated alongside so that it does not leak into the biases).
//! - [`accel`]: offsets, scale factors and non-orthogonality of (3)–(4) from static positions:
//!   f̃ = (M_a S_a)⁻¹ f + b_a. With a reference attitude, f is the gravity reaction in body
//!   axes and the fit is linear least squares. Without one, from any nine or more orientations,
//!   the gravity norm is the constraint (the multi-position calibration of imu_tk, Tedaldi et
//!   al. 2014): min Σ (‖M_a S_a (f̃_k − b_a)‖ − g)² by Levenberg–Marquardt over the nine
//!   parameters; six to eight positions must be axis-aligned (each axis down and up).
//! - [`mag`]: hard iron ε and (symmetric) soft iron C_e of (6) by an algebraic ellipsoid fit,
//!   scaled to the field magnitude.
//! - [`allan`]: overlapping Allan deviation per axis, fitted by white noise + a first-order
//!   Gauss–Markov bias (the model the filter uses).
//! - [`coupling`]: Δω of the low-dynamic axes on the spin rate, after (1).
//! - [`delay()`]: the IMU's delay against a reference attitude (the gyro against the reference's
//!   rate at every lag).

use crate::calibration::{
    AccelCalibration, Calibration, Calibrator, CouplingCalibration, GyroCalibration,
    MagCalibration, NoiseCalibration,
};
use crate::csvio::Recording;

mod delay;
use crate::math::Vec3;
pub use delay::{DelayResult, delay, delay_png};
use nalgebra::{DMatrix, DVector, Matrix3, SymmetricEigen};
use serde::Serialize;

#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    /// The data cannot give an answer: why, and what would.
    #[error("{path}: {message}")]
    Data { path: String, message: String },
}

fn data_err(rec: &Recording, message: impl Into<String>) -> CalibrateError {
    CalibrateError::Data {
        path: rec.path.clone(),
        message: message.into(),
    }
}

/// How good the data was, in lines a user reads.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Quality {
    pub lines: Vec<String>,
    pub warnings: Vec<String>,
}

impl Quality {
    fn say(&mut self, s: String) {
        self.lines.push(s);
    }
    fn warn(&mut self, s: String) {
        self.warnings.push(s);
    }
}

const AXES: [&str; 3] = ["x", "y", "z"];

/// Least squares: min ‖A x − y‖ by SVD (rank-revealing).
fn lstsq(a: &DMatrix<f64>, y: &DVector<f64>) -> Option<DVector<f64>> {
    let svd = a.clone().svd(true, true);
    let smax = svd.singular_values.max();
    if smax.is_nan() || smax <= 0.0 || svd.singular_values.min() < smax * 1e-10 {
        return None;
    }
    svd.solve(y, smax * 1e-12).ok()
}

fn rate_hz(rec: &Recording) -> f64 {
    let n = rec.rows.len();
    if n < 2 {
        return 0.0;
    }
    let span =
        (rec.rows[n - 1].sample.imu.stamp_ns - rec.rows[0].sample.imu.stamp_ns) as f64 * 1e-9;
    (n - 1) as f64 / span.max(1e-9)
}

/// The first GPS fix (lat °, lon °, alt m), if any.
fn first_fix(rec: &Recording) -> Option<(f64, f64, f64)> {
    rec.rows
        .iter()
        .find_map(|r| r.sample.gps_fix().map(|f| (f.lat_deg, f.lon_deg, f.alt_m)))
}

/// Turntable result.
#[derive(Debug, Clone, Serialize)]
pub struct GyroResult {
    pub calibration: GyroCalibration,
    /// c of the ω_x² terms of y and z (s/rad), estimated alongside.
    pub spin_coupling_s_rad: [f64; 2],
    pub residual_rms_deg_s: [f64; 3],
    pub quality: Quality,
}

pub fn gyro(rec: &Recording) -> Result<GyroResult, CalibrateError> {
    let rows: Vec<([f64; 3], [f64; 3])> = rec
        .rows
        .iter()
        .filter_map(|r| {
            r.ref_gyr_body_rad_s
                .map(|t| (r.sample.imu.gyr_body_rad_s, t))
        })
        .collect();
    if rows.is_empty() {
        return Err(data_err(
            rec,
            "no ref_gyr_x_rad_s/ref_gyr_y_rad_s/ref_gyr_z_rad_s columns: the turntable's true \
             rate is needed for a gyro calibration",
        ));
    }
    let mut q = Quality::default();
    q.say(format!(
        "{} samples with the table rate, {:.0} Hz",
        rows.len(),
        rate_hz(rec)
    ));
    for j in 0..3 {
        let hi = rows
            .iter()
            .map(|r| r.1[j])
            .fold(f64::MIN, f64::max)
            .to_degrees();
        let lo = rows
            .iter()
            .map(|r| r.1[j])
            .fold(f64::MAX, f64::min)
            .to_degrees();
        q.say(format!(
            "axis {}: table rates {lo:+.1} to {hi:+.1} °/s",
            AXES[j]
        ));
        if hi < 10.0 || lo > -10.0 {
            return Err(data_err(
                rec,
                format!(
                    "axis {}: the table turned it only one way ({lo:+.1} to {hi:+.1} °/s); the \
                     bias and the scale factor need rates in both directions (≥ 10 °/s each)",
                    AXES[j]
                ),
            ));
        }
        if hi.min(-lo) < 20.0 {
            return Err(data_err(
                rec,
                format!(
                    "axis {}: rate too low ({:.1} °/s at most): the scale factor needs ≥ 20 °/s",
                    AXES[j],
                    hi.min(-lo)
                ),
            ));
        }
    }
    let mut s = Matrix3::zeros();
    let mut b = [0.0; 3];
    let mut coupling = [0.0; 2];
    let mut rms = [0.0; 3];
    for i in 0..3 {
        let cols = if i == 0 { 4 } else { 5 };
        let a = DMatrix::from_fn(rows.len(), cols, |k, c| match c {
            0..=2 => rows[k].1[c],
            3 => 1.0,
            _ => rows[k].1[0] * rows[k].1[0],
        });
        let y = DVector::from_fn(rows.len(), |k, _| rows[k].0[i]);
        let x = lstsq(&a, &y).ok_or_else(|| {
            data_err(
                rec,
                "the table rates do not separate the axes (singular fit)",
            )
        })?;
        for j in 0..3 {
            s[(i, j)] = x[j];
        }
        b[i] = x[3].to_degrees();
        if i > 0 {
            coupling[i - 1] = x[4];
        }
        let r = &a * &x - &y;
        rms[i] = (r.norm_squared() / rows.len() as f64).sqrt().to_degrees();
    }
    q.say(format!(
        "fit residual RMS {:.4} / {:.4} / {:.4} °/s (noise and bias drift)",
        rms[0], rms[1], rms[2]
    ));
    Ok(GyroResult {
        calibration: GyroCalibration {
            bias_deg_s: b,
            scale_misalignment: std::array::from_fn(|r| std::array::from_fn(|c| s[(r, c)])),
        },
        spin_coupling_s_rad: coupling,
        residual_rms_deg_s: rms,
        quality: q,
    })
}

/// A static stretch: sample range and means.
#[derive(Debug, Clone)]
struct StaticSegment {
    from: usize,
    to: usize,
    acc_mean: Vec3,
}

/// The motion a window may show and still be at rest: the spread of its block means about
/// the window's mean, gyro (°/s) and accelerometer (m/s²), both as vector norms.
const STATIC_GYRO_DEG_S: f64 = 0.5;
const STATIC_ACCEL_M_S2: f64 = 0.08;
/// The blocks those spreads are of, s. White noise of density N spreads a block's mean by
/// N / √T whatever the sample rate, so the test is the same at 100 Hz and 1 kHz; the spread
/// of single samples grows as √rate (a good MEMS gyro at rest, 0.01 °/s/√Hz on each axis,
/// spreads 1 kHz samples by 0.55 °/s, and was refused).
const STATIC_BLOCK_S: f64 = 0.1;

/// Static stretches: 1 s windows whose gyro and accelerometer block means stay at rest
/// (`STATIC_*`) and whose mean specific force equals the previous window's; runs of ≥ 3
/// windows, edges dropped.
fn static_segments(rec: &Recording) -> Vec<StaticSegment> {
    let fs = rate_hz(rec);
    let n_win = fs.round().max(10.0) as usize;
    let n_block = (fs * STATIC_BLOCK_S).round().max(1.0) as usize;
    let rows = &rec.rows;
    let mut windows: Vec<(usize, usize, bool, Vec3)> = Vec::new();
    let mut k = 0;
    while k + n_win <= rows.len() {
        let w = &rows[k..k + n_win];
        let mean = |rows: &[crate::csvio::Row], f: &dyn Fn(&crate::csvio::Row) -> [f64; 3]| {
            rows.iter().fold(Vec3::zeros(), |a, r| a + Vec3::from(f(r))) / rows.len() as f64
        };
        let acc = |r: &crate::csvio::Row| r.sample.imu.acc_body_m_s2;
        let gyr = |r: &crate::csvio::Row| r.sample.imu.gyr_body_rad_s;
        let (am, gm) = (mean(w, &acc), mean(w, &gyr));
        let spread = |f: &dyn Fn(&crate::csvio::Row) -> [f64; 3], m: &Vec3| {
            let (sum, n) = w.chunks_exact(n_block).fold((0.0, 0usize), |(s, n), b| {
                (s + (mean(b, f) - m).norm_squared(), n + 1)
            });
            (sum / n.max(1) as f64).sqrt()
        };
        let a_sd = spread(&acc, &am);
        let g_sd = spread(&gyr, &gm);
        let still_after = windows.last().is_none_or(|p| (p.3 - am).norm() < 0.03);
        let quiet =
            a_sd < STATIC_ACCEL_M_S2 && g_sd < STATIC_GYRO_DEG_S.to_radians() && still_after;
        windows.push((k, k + n_win, quiet, am));
        k += n_win;
    }
    let mut out = Vec::new();
    let mut i = 0;
    while i < windows.len() {
        if !windows[i].2 {
            i += 1;
            continue;
        }
        let mut j = i;
        while j + 1 < windows.len() && windows[j + 1].2 {
            j += 1;
        }
        if j >= i + 2 {
            let (from, to) = (windows[i + 1].0, windows[j - 1].1);
            let seg = &rows[from..to];
            let acc_mean = seg.iter().fold(Vec3::zeros(), |a, r| {
                a + Vec3::from(r.sample.imu.acc_body_m_s2)
            }) / seg.len() as f64;
            out.push(StaticSegment { from, to, acc_mean });
        }
        i = j + 1;
    }
    out
}

#[derive(Debug, Clone, Serialize)]
pub struct AccelResult {
    pub calibration: AccelCalibration,
    pub positions: usize,
    /// How: "reference attitude", "gravity norm (ellipsoid)" or "axis-aligned positions".
    pub method: &'static str,
    /// Per position: ‖calibrated f‖ − g, mg.
    pub residual_per_position_mg: Vec<f64>,
    pub residual_rms_mg: f64,
    pub gravity_m_s2: f64,
    pub quality: Quality,
}

pub fn accel(rec: &Recording) -> Result<AccelResult, CalibrateError> {
    let mut q = Quality::default();
    let g = match first_fix(rec) {
        Some((lat, _, alt)) => {
            let g = crate::earth::gravity_m_s2(lat.to_radians(), alt);
            q.say(format!("local gravity {g:.5} m/s² at the first GPS fix"));
            g
        }
        None => {
            q.warn("no GPS fix: standard gravity 9.80665 m/s² assumed".into());
            9.80665
        }
    };
    let segs = static_segments(rec);
    q.say(format!("{} static positions found", segs.len()));
    if segs.len() < 6 {
        return Err(data_err(
            rec,
            format!(
                "too few orientations: {} static positions (≥ 3 s each) found, six or more are \
                 needed (each axis down and up); if the sensor was held still, it was not static \
                 enough (its {STATIC_BLOCK_S} s means must stay within {STATIC_ACCEL_M_S2} m/s² \
                 and {STATIC_GYRO_DEG_S} °/s)",
                segs.len()
            ),
        ));
    }
    let has_reference = segs.iter().all(|s| {
        rec.rows[s.from..s.to]
            .iter()
            .all(|r| r.ref_q_ned_from_body.is_some())
    });
    if !has_reference && segs.len() >= 9 {
        return accel_ellipsoid(rec, &segs, g, q);
    }
    let down = Vec3::new(0.0, 0.0, 1.0);
    let mut truth = Vec::new();
    for (n, s) in segs.iter().enumerate() {
        let refs: Vec<Vec3> = rec.rows[s.from..s.to]
            .iter()
            .filter_map(|r| r.ref_q_ned_from_body.map(|qr| qr.inverse() * (-g * down)))
            .collect();
        let f = if refs.len() == s.to - s.from {
            refs.iter().fold(Vec3::zeros(), |a, v| a + v) / refs.len() as f64
        } else {
            let k = s.acc_mean.iamax();
            let axis_vec = Vec3::from_fn(|i, _| if i == k { s.acc_mean[k].signum() } else { 0.0 });
            let angle = s.acc_mean.angle(&axis_vec).to_degrees();
            if angle > 15.0 {
                return Err(data_err(
                    rec,
                    format!(
                        "position {} (t = {:.1} s): {angle:.1}° from the nearest axis, no \
                         reference attitude in the file and only {} positions: give nine or \
                         more static orientations (any), or hold each axis down and up",
                        n + 1,
                        rec.rows[s.from].sample.imu.stamp_ns as f64 * 1e-9,
                        segs.len()
                    ),
                ));
            }
            axis_vec * g
        };
        truth.push(f);
    }
    for k in 0..3 {
        let up = truth.iter().any(|f| f[k] > 0.7 * g);
        let dn = truth.iter().any(|f| f[k] < -0.7 * g);
        if !(up && dn) {
            return Err(data_err(
                rec,
                format!(
                    "too few orientations: axis {} never pointed {}; the six-position test needs \
                     each axis down and up",
                    AXES[k],
                    if up {
                        "down (reading −g)"
                    } else {
                        "up (reading +g)"
                    }
                ),
            ));
        }
    }
    // f̃ = A f + b, per output axis, weighted by the samples of each position.
    let mut a_mat = Matrix3::zeros();
    let mut b = Vec3::zeros();
    let mut sq = 0.0;
    for i in 0..3 {
        let a = DMatrix::from_fn(segs.len(), 4, |k, c| if c < 3 { truth[k][c] } else { 1.0 });
        let y = DVector::from_fn(segs.len(), |k, _| segs[k].acc_mean[i]);
        let x = lstsq(&a, &y).ok_or_else(|| data_err(rec, "the positions do not span 3-D"))?;
        for c in 0..3 {
            a_mat[(i, c)] = x[c];
        }
        b[i] = x[3];
        sq += (&a * &x - &y).norm_squared();
    }
    let ma_sa = a_mat
        .try_inverse()
        .ok_or_else(|| data_err(rec, "the fitted sensitivity matrix is singular"))?;
    let upper = ma_sa[(0, 1)]
        .abs()
        .max(ma_sa[(0, 2)].abs())
        .max(ma_sa[(1, 2)].abs());
    if upper > 1e-3 {
        q.warn(format!(
            "the fit has an upper-triangle part of {upper:.2e}, which the model (4) cannot hold \
             (the positions were not aligned with the body axes?)"
        ));
    }
    let residual_rms_mg = (sq / (3 * segs.len()) as f64).sqrt() / 9.80665 * 1e3;
    q.say(format!("fit residual RMS {residual_rms_mg:.3} mg"));
    let per_position = segs
        .iter()
        .map(|s| (ma_sa * (s.acc_mean - b)).norm() - g)
        .map(|r| r / 9.80665 * 1e3)
        .collect();
    Ok(AccelResult {
        method: if has_reference {
            "reference attitude"
        } else {
            "axis-aligned positions"
        },
        residual_per_position_mg: per_position,
        calibration: AccelCalibration {
            offset_m_s2: b.into(),
            scale: [ma_sa[(0, 0)], ma_sa[(1, 1)], ma_sa[(2, 2)]],
            nonorthogonality: [
                ma_sa[(1, 0)] / ma_sa[(0, 0)],
                ma_sa[(2, 0)] / ma_sa[(0, 0)],
                ma_sa[(2, 1)] / ma_sa[(1, 1)],
            ],
        },
        positions: segs.len(),
        residual_rms_mg,
        gravity_m_s2: g,
        quality: q,
    })
}

/// M_a S_a of (4) from the nine parameters [s_x, s_y, s_z, ζ_xy, ζ_zx, ζ_zy, b_x, b_y, b_z].
fn accel_model(p: &[f64; 9]) -> (Matrix3<f64>, Vec3) {
    let m_a = Matrix3::new(1.0, 0.0, 0.0, p[3], 1.0, 0.0, p[4], p[5], 1.0);
    let s_a = Matrix3::from_diagonal(&Vec3::new(p[0], p[1], p[2]));
    (m_a * s_a, Vec3::new(p[6], p[7], p[8]))
}

/// The gravity-norm fit (imu_tk): any nine or more static orientations.
fn accel_ellipsoid(
    rec: &Recording,
    segs: &[StaticSegment],
    g: f64,
    mut q: Quality,
) -> Result<AccelResult, CalibrateError> {
    // The orientations must cover the sphere: along one great circle the offsets and scales
    // of the axis out of its plane are not determined.
    let dirs: Vec<Vec3> = segs.iter().map(|s| s.acc_mean.normalize()).collect();
    let scatter = dirs
        .iter()
        .fold(Matrix3::zeros(), |a, d| a + d * d.transpose())
        / dirs.len() as f64;
    let cover = SymmetricEigen::new(scatter).eigenvalues.min();
    q.say(format!(
        "{} orientations, none assumed axis-aligned; cover of the sphere {cover:.3} (1/3: even)",
        segs.len()
    ));
    if cover < 0.05 {
        return Err(data_err(
            rec,
            format!(
                "the {} orientations do not cover the sphere (smallest direction scatter {cover:.3}, \
                 need ≥ 0.05): gravity must also point along the axis they avoid",
                segs.len()
            ),
        ));
    }
    let residuals = |p: &[f64; 9]| -> Vec<f64> {
        let (ma_sa, b) = accel_model(p);
        segs.iter()
            .map(|s| (ma_sa * (s.acc_mean - b)).norm() - g)
            .collect()
    };
    let mean_norm = segs.iter().map(|s| s.acc_mean.norm()).sum::<f64>() / segs.len() as f64;
    let s0 = g / mean_norm.max(1e-9);
    let mut p = [s0, s0, s0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let cost = |r: &[f64]| r.iter().map(|v| v * v).sum::<f64>();
    let mut r = residuals(&p);
    let mut lambda = 1e-3;
    for _ in 0..200 {
        // Jacobian by central differences.
        let n = r.len();
        let mut jac = DMatrix::zeros(n, 9);
        for c in 0..9 {
            // Scales and angles are O(1) and O(10⁻³), offsets O(0.1) m/s².
            let h = if c < 6 { 1e-7 } else { 1e-6 };
            let (mut pp, mut pm) = (p, p);
            pp[c] += h;
            pm[c] -= h;
            let (rp, rm) = (residuals(&pp), residuals(&pm));
            for k in 0..n {
                jac[(k, c)] = (rp[k] - rm[k]) / (2.0 * h);
            }
        }
        let jtj = jac.transpose() * &jac;
        let jtr = jac.transpose() * DVector::from_column_slice(&r);
        let mut improved = false;
        for _ in 0..10 {
            let mut a = jtj.clone();
            for d in 0..9 {
                a[(d, d)] += lambda * jtj[(d, d)].max(1e-12);
            }
            let Some(step) = a.clone().cholesky().map(|c| c.solve(&(-&jtr))) else {
                lambda *= 10.0;
                continue;
            };
            let mut trial = p;
            for d in 0..9 {
                trial[d] += step[d];
            }
            let rt = residuals(&trial);
            if cost(&rt) < cost(&r) {
                let done = (cost(&r) - cost(&rt)) < 1e-16 * (1.0 + cost(&r));
                p = trial;
                r = rt;
                lambda = (lambda * 0.3).max(1e-12);
                improved = !done;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    if !p.iter().all(|v| v.is_finite()) {
        return Err(data_err(rec, "the gravity-norm fit did not converge"));
    }
    let (ma_sa, b) = accel_model(&p);
    ma_sa
        .try_inverse()
        .ok_or_else(|| data_err(rec, "the fitted sensitivity matrix is singular"))?;
    let per_position: Vec<f64> = r.iter().map(|v| v / 9.80665 * 1e3).collect();
    let residual_rms_mg =
        (per_position.iter().map(|v| v * v).sum::<f64>() / per_position.len() as f64).sqrt();
    q.say(format!(
        "gravity-norm fit: residual RMS {residual_rms_mg:.3} mg; per orientation (mg): {}",
        per_position
            .iter()
            .map(|v| format!("{v:+.2}"))
            .collect::<Vec<_>>()
            .join(" ")
    ));
    if let Some((k, worst)) = per_position
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
        && worst.abs() > 5.0 * residual_rms_mg.max(0.2)
    {
        q.warn(format!(
            "orientation {} is off by {worst:+.2} mg, far more than the others: was the sensor \
             still there?",
            k + 1
        ));
    }
    Ok(AccelResult {
        calibration: AccelCalibration {
            offset_m_s2: b.into(),
            scale: [p[0], p[1], p[2]],
            nonorthogonality: [p[3], p[4], p[5]],
        },
        positions: segs.len(),
        method: "gravity norm (ellipsoid)",
        residual_per_position_mg: per_position,
        residual_rms_mg,
        gravity_m_s2: g,
        quality: q,
    })
}

#[derive(Debug, Clone, Serialize)]
pub struct MagResult {
    pub calibration: MagCalibration,
    pub field_ut: f64,
    /// RMS of |C⁻¹(m̃ − ε)| − B over the samples, µT.
    pub residual_rms_ut: f64,
    /// Smallest eigenvalue of the direction scatter (1/3 for an even cover of the sphere).
    pub coverage: f64,
    pub quality: Quality,
}

/// `field_ut`: the local field magnitude (None: from the World Magnetic Model at the first GPS
/// fix on `date`).
pub fn mag(
    rec: &Recording,
    field_ut: Option<f64>,
    date: (i32, u16),
) -> Result<MagResult, CalibrateError> {
    let mut q = Quality::default();
    let samples: Vec<Vec3> = rec
        .rows
        .iter()
        .filter_map(|r| r.sample.imu.mag_body_ut.map(Vec3::from))
        .collect();
    if samples.len() < 100 {
        return Err(data_err(
            rec,
            format!(
                "{} magnetometer samples: an ellipsoid fit needs hundreds over many orientations",
                samples.len()
            ),
        ));
    }
    // The field magnitude: given, or from the World Magnetic Model at the first GPS fix, or —
    // neither — the ellipsoid's own mean radius (the shape is fitted all the same; only the
    // absolute norm is then the sensor's).
    let b_known = match field_ut {
        Some(b) => Some(b),
        None => match first_fix(rec) {
            Some((lat, lon, alt)) => {
                let f = crate::wmm::field_ned_ut(lat, lon, alt, date)
                    .ok_or_else(|| data_err(rec, "the World Magnetic Model has no field there"))?;
                Some(Vec3::from(f).norm())
            }
            None => None,
        },
    };
    match b_known {
        Some(b) => q.say(format!(
            "{} samples, field magnitude {b:.2} µT",
            samples.len()
        )),
        None => q.say(format!(
            "{} samples, field magnitude unknown",
            samples.len()
        )),
    }
    // The points must spread in 3-D: turned about one axis they lie on a circle, which no
    // ellipsoid is determined by.
    let mean = samples.iter().fold(Vec3::zeros(), |a, p| a + p) / samples.len() as f64;
    let cov = samples.iter().fold(Matrix3::zeros(), |a, p| {
        a + (p - mean) * (p - mean).transpose()
    }) / samples.len() as f64;
    let ev = SymmetricEigen::new(cov).eigenvalues;
    let spread = ev.min() / ev.max().max(1e-300);
    q.say(format!(
        "spread of the samples: smallest/largest axis {spread:.3} (1: all directions evenly)"
    ));
    if spread < 0.02 {
        return Err(data_err(
            rec,
            format!(
                "too few orientations: the samples lie nearly in one plane (spread {spread:.4},                  need ≥ 0.02) — turned about one axis only? Turn the sensor through all                  directions"
            ),
        ));
    }
    // Every k-th sample: at most 20 000.
    let step = samples.len().div_ceil(20_000).max(1);
    let pts: Vec<&Vec3> = samples.iter().step_by(step).collect();
    let d = DMatrix::from_fn(pts.len(), 9, |k, c| {
        let p = pts[k];
        match c {
            0 => p.x * p.x,
            1 => p.y * p.y,
            2 => p.z * p.z,
            3 => 2.0 * p.x * p.y,
            4 => 2.0 * p.x * p.z,
            5 => 2.0 * p.y * p.z,
            6 => 2.0 * p.x,
            7 => 2.0 * p.y,
            _ => 2.0 * p.z,
        }
    });
    let ones = DVector::from_element(pts.len(), 1.0);
    let not_ellipsoid = || {
        data_err(
            rec,
            "the samples do not define an ellipsoid: too few orientations (turn the sensor \
             through all directions)",
        )
    };
    let v = lstsq(&d, &ones).ok_or_else(not_ellipsoid)?;
    let a = Matrix3::new(v[0], v[3], v[4], v[3], v[1], v[5], v[4], v[5], v[2]);
    let bv = Vec3::new(v[6], v[7], v[8]);
    let centre = -(a.try_inverse().ok_or_else(not_ellipsoid)? * bv);
    let k = 1.0 + centre.dot(&(a * centre));
    let a_n = a / k;
    let eig = SymmetricEigen::new(a_n);
    if eig.eigenvalues.iter().any(|l| *l <= 0.0) {
        return Err(not_ellipsoid());
    }
    // C⁻¹ = B · A_n^{1/2} (symmetric), so |C⁻¹ (m̃ − ε)| = B on the ellipsoid.
    let sqrt = eig.eigenvectors
        * Matrix3::from_diagonal(&eig.eigenvalues.map(f64::sqrt))
        * eig.eigenvectors.transpose();
    let b_ut = match b_known {
        Some(b) => b,
        None => {
            // The radius of the sphere with the ellipsoid's volume: hard and soft iron are
            // removed, the norm stays in the sensor's units.
            let radius = eig.eigenvalues.iter().product::<f64>().powf(-1.0 / 6.0);
            q.warn(format!(
                "no GPS fix and no --field-ut: the field is normalised to the ellipsoid's mean \
                 radius, {radius:.2} µT as the sensor reads it; heading is unaffected, but the \
                 absolute norm is only as good as the sensor's scale (give --field-ut, or \
                 record with a GPS fix, for a true magnitude)"
            ));
            radius
        }
    };
    let c_inv = sqrt * b_ut;
    let c = c_inv.try_inverse().ok_or_else(not_ellipsoid)?;
    let mut sq = 0.0;
    let mut scatter = Matrix3::zeros();
    for p in &samples {
        let m = c_inv * (p - centre);
        sq += (m.norm() - b_ut).powi(2);
        let u = m / m.norm().max(1e-9);
        scatter += u * u.transpose();
    }
    let scatter = scatter / samples.len() as f64;
    let coverage = SymmetricEigen::new(scatter).eigenvalues.min();
    let residual_rms_ut = (sq / samples.len() as f64).sqrt();
    q.say(format!(
        "fit residual RMS {residual_rms_ut:.3} µT; direction cover {coverage:.3} (1/3: all \
         directions evenly)"
    ));
    if coverage < 0.05 {
        return Err(data_err(
            rec,
            format!(
                "too few orientations: the field directions cover a narrow cap or one plane \
                 (smallest scatter eigenvalue {coverage:.3}, need ≥ 0.05); turn the sensor \
                 through all directions"
            ),
        ));
    }
    Ok(MagResult {
        calibration: MagCalibration {
            hard_iron_ut: centre.into(),
            soft_iron: std::array::from_fn(|r| std::array::from_fn(|cc| c[(r, cc)])),
        },
        field_ut: b_ut,
        residual_rms_ut,
        coverage,
        quality: q,
    })
}

/// Overlapping Allan deviation of a rate series at `fs` Hz: (τ s, σ) at about ten τ per decade.
pub fn allan_deviation(rate: &[f64], fs: f64) -> Vec<(f64, f64)> {
    let n = rate.len();
    let mut theta = Vec::with_capacity(n + 1);
    theta.push(0.0);
    for r in rate {
        let last = theta[theta.len() - 1];
        theta.push(last + r / fs);
    }
    let mut out = Vec::new();
    let mut m_prev = 0;
    let mut e = 0.0;
    loop {
        let m = 10f64.powf(e).round() as usize;
        e += 0.1;
        if m == m_prev {
            continue;
        }
        if 2 * m + 1 > n / 2 {
            break;
        }
        m_prev = m;
        let tau = m as f64 / fs;
        let count = n + 1 - 2 * m;
        let mut sum = 0.0;
        for k in 0..count {
            let d = theta[k + 2 * m] - 2.0 * theta[k + m] + theta[k];
            sum += d * d;
        }
        let avar = sum / (2.0 * tau * tau * count as f64);
        out.push((tau, avar.sqrt()));
    }
    out
}

/// Allan variance of a first-order Gauss–Markov process of steady σ² and correlation time T.
pub fn gauss_markov_avar(sigma2: f64, t_c: f64, tau: f64) -> f64 {
    let a = tau / t_c;
    sigma2 * t_c * t_c / (tau * tau) * (4.0 * (-a).exp() - (-2.0 * a).exp() + 2.0 * a - 3.0)
}

/// The noise model fitted to one axis.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct NoiseFit {
    /// White noise density N (units/√Hz).
    pub density: f64,
    /// Gauss–Markov σ and T (0 when not detected).
    pub gm_sigma: f64,
    pub gm_tau_s: f64,
    /// min σ_A / 0.664.
    pub bias_instability: f64,
}

/// Weighted least squares of y ≈ x1 f1 + x2 f2 with x ≥ 0; returns (x1, x2, cost).
fn fit_two(rows: &[(f64, f64, f64, f64)]) -> (f64, f64, f64) {
    // rows: (f1, f2, y, weight)
    let (mut a11, mut a12, mut a22, mut b1, mut b2) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for &(f1, f2, y, w) in rows {
        a11 += w * f1 * f1;
        a12 += w * f1 * f2;
        a22 += w * f2 * f2;
        b1 += w * f1 * y;
        b2 += w * f2 * y;
    }
    let det = a11 * a22 - a12 * a12;
    let (mut x1, mut x2) = if det.abs() > 1e-300 * a11.max(1.0) && a22 > 0.0 {
        ((b1 * a22 - b2 * a12) / det, (a11 * b2 - a12 * b1) / det)
    } else {
        (b1 / a11.max(1e-300), 0.0)
    };
    if x2 < 0.0 {
        x2 = 0.0;
        x1 = b1 / a11.max(1e-300);
    }
    if x1 < 0.0 {
        x1 = 0.0;
        x2 = if a22 > 0.0 { (b2 / a22).max(0.0) } else { 0.0 };
    }
    let cost = rows
        .iter()
        .map(|&(f1, f2, y, w)| w * (x1 * f1 + x2 * f2 - y).powi(2))
        .sum();
    (x1, x2, cost)
}

/// Fits σ_A²(τ) = N²/τ + GM(σ², T): for each T on a grid the model is linear in (N², σ²),
/// solved by weighted least squares with both ≥ 0. Each τ is weighted by its number of
/// independent clusters (record/τ) over the square of the model (twice, iteratively
/// reweighted: weights from the measured values would pull the fit down where the estimate
/// happens to be low).
///
/// Only τ up to a tenth of the record enter (beyond, too few clusters), and the correlation
/// time is searched from max(1 s, 50 τ_min): a shorter one is indistinguishable from white
/// noise and would split it. When a Gauss–Markov hump does not explain the curve clearly better
/// than white noise alone, the result is white noise alone.
pub fn fit_noise(adev: &[(f64, f64)], record_s: f64) -> NoiseFit {
    let pts: Vec<(f64, f64)> = adev
        .iter()
        .filter(|p| p.0 <= record_s / 10.0)
        .map(|&(t, s)| (t, s * s))
        .collect();
    let t_max = pts.last().map_or(1.0, |p| p.0);
    let t_min = pts.first().map_or(0.01, |p| p.0);
    let lo = (50.0 * t_min).max(1.0);
    let hi = (10.0 * t_max).max(lo * 1.01);
    let fit_at = |t_c: Option<f64>| -> (f64, f64, f64) {
        let mut refs: Vec<f64> = pts.iter().map(|p| p.1).collect();
        let mut out = (0.0, 0.0, f64::INFINITY);
        for _ in 0..3 {
            let rows: Vec<(f64, f64, f64, f64)> = pts
                .iter()
                .zip(&refs)
                .map(|(&(tau, y), &r)| {
                    let f2 = t_c.map_or(0.0, |t| gauss_markov_avar(1.0, t, tau));
                    (1.0 / tau, f2, y, (record_s / tau) / (r * r).max(1e-300))
                })
                .collect();
            out = fit_two(&rows);
            refs = pts
                .iter()
                .map(|&(tau, _)| {
                    out.0 / tau + t_c.map_or(0.0, |t| out.1 * gauss_markov_avar(1.0, t, tau))
                })
                .collect();
        }
        out
    };
    let white = fit_at(None);
    let mut best = (white.2, white.0, 0.0, 0.0);
    let mut best_gm = (f64::INFINITY, 0.0, 0.0, 0.0);
    for g in 0..=160 {
        let t_c = lo * (hi / lo).powf(g as f64 / 160.0);
        let (x1, x2, cost) = fit_at(Some(t_c));
        if cost < best_gm.0 {
            best_gm = (cost, x1, x2, t_c);
        }
    }
    if best_gm.2 > 0.0 && best_gm.0 < 0.5 * white.2 {
        best = best_gm;
    }
    let min_adev = adev.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
    NoiseFit {
        density: best.1.sqrt(),
        gm_sigma: best.2.sqrt(),
        gm_tau_s: if best.2 > 0.0 { best.3 } else { 0.0 },
        bias_instability: min_adev / 0.664,
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct AllanResult {
    pub noise: NoiseCalibration,
    /// Per sensor (gyro °/s, accel m/s²) and axis: the Allan deviation curve.
    pub gyro_adev_deg_s: [Vec<(f64, f64)>; 3],
    pub accel_adev_m_s2: [Vec<(f64, f64)>; 3],
    pub gyro_fit: [NoiseFit; 3],
    pub accel_fit: [NoiseFit; 3],
    pub duration_s: f64,
    pub quality: Quality,
}

pub fn allan(
    rec: &Recording,
    mut progress: impl FnMut(f64),
) -> Result<AllanResult, CalibrateError> {
    let mut q = Quality::default();
    let fs = rate_hz(rec);
    let duration_s = rec.rows.len() as f64 / fs.max(1e-9);
    q.say(format!("{:.0} s at {fs:.0} Hz", duration_s));
    if duration_s < 600.0 {
        return Err(data_err(
            rec,
            format!(
                "{duration_s:.0} s is too short for an Allan analysis: the bias drift needs a \
                 static recording of an hour or more (at least 10 minutes)"
            ),
        ));
    }
    if duration_s < 3600.0 {
        q.warn(format!(
            "{duration_s:.0} s: the long-τ end (bias drift) is uncertain below an hour"
        ));
    }
    // Static: the specific force may not change (beyond noise) over the recording.
    let segs = static_segments(rec);
    let static_samples: usize = segs.iter().map(|s| s.to - s.from).sum();
    let share = static_samples as f64 / rec.rows.len() as f64;
    q.say(format!("{:.1} % of the samples are static", 100.0 * share));
    if share < 0.9 {
        return Err(data_err(
            rec,
            format!(
                "not static enough: only {:.0} % of the recording is at rest (need ≥ 90 %); the \
                 Allan analysis needs the sensor untouched",
                100.0 * share
            ),
        ));
    }
    let mut gyro_adev: [Vec<(f64, f64)>; 3] = Default::default();
    let mut accel_adev: [Vec<(f64, f64)>; 3] = Default::default();
    for i in 0..3 {
        let g: Vec<f64> = rec
            .rows
            .iter()
            .map(|r| r.sample.imu.gyr_body_rad_s[i].to_degrees())
            .collect();
        gyro_adev[i] = allan_deviation(&g, fs);
        progress((2 * i + 1) as f64 / 6.0);
        let a: Vec<f64> = rec
            .rows
            .iter()
            .map(|r| r.sample.imu.acc_body_m_s2[i])
            .collect();
        accel_adev[i] = allan_deviation(&a, fs);
        progress((2 * i + 2) as f64 / 6.0);
    }
    let gyro_fit = std::array::from_fn(|i| fit_noise(&gyro_adev[i], duration_s));
    let accel_fit: [NoiseFit; 3] = std::array::from_fn(|i| fit_noise(&accel_adev[i], duration_s));
    let gf: &[NoiseFit; 3] = &gyro_fit;
    for i in 0..3 {
        q.say(format!(
            "gyro {}: ARW {:.4} °/s/√Hz, bias GM σ {:.4} °/s τ {:.1} s, bias instability {:.4} °/s",
            AXES[i], gf[i].density, gf[i].gm_sigma, gf[i].gm_tau_s, gf[i].bias_instability
        ));
    }
    for i in 0..3 {
        q.say(format!(
            "accel {}: VRW {:.5} m/s²/√Hz, bias instability {:.5} m/s²",
            AXES[i], accel_fit[i].density, accel_fit[i].bias_instability
        ));
    }
    Ok(AllanResult {
        noise: NoiseCalibration {
            gyro_noise_density_deg_s_sqrt_hz: gf.map(|f| f.density),
            gyro_bias_sigma_deg_s: gf.map(|f| f.gm_sigma),
            gyro_bias_tau_s: gf.map(|f| f.gm_tau_s),
            gyro_bias_instability_deg_s: gf.map(|f| f.bias_instability),
            accel_noise_density_m_s2_sqrt_hz: accel_fit.map(|f| f.density),
            accel_bias_instability_m_s2: accel_fit.map(|f| f.bias_instability),
        },
        gyro_adev_deg_s: gyro_adev,
        accel_adev_m_s2: accel_adev,
        gyro_fit,
        accel_fit,
        duration_s,
        quality: q,
    })
}

/// The log-log plot of the Allan deviations with the fitted models.
pub fn allan_png(r: &AllanResult) -> Result<Vec<u8>, crate::plot::PlotError> {
    use crate::plot::{BLUE, GREEN, GREY, Panel, RED, Series, render_png_x};
    let colors = [RED, GREEN, BLUE];
    let lg = |pts: &[(f64, f64)]| -> Vec<(f64, f64)> {
        pts.iter()
            .filter(|p| p.1 > 0.0)
            .map(|p| (p.0.log10(), p.1.log10()))
            .collect()
    };
    let model = |f: &NoiseFit, pts: &[(f64, f64)]| -> Vec<(f64, f64)> {
        pts.iter()
            .map(|&(tau, _)| {
                let v = f.density * f.density / tau
                    + if f.gm_tau_s > 0.0 {
                        gauss_markov_avar(f.gm_sigma * f.gm_sigma, f.gm_tau_s, tau)
                    } else {
                        0.0
                    };
                (tau.log10(), v.max(1e-30).sqrt().log10())
            })
            .collect()
    };
    let mut panels = Vec::new();
    for (title, unit, adev, fits) in [
        (
            "gyro Allan deviation",
            "log₁₀ σ (°/s)",
            &r.gyro_adev_deg_s,
            &r.gyro_fit,
        ),
        (
            "accelerometer Allan deviation",
            "log₁₀ σ (m/s²)",
            &r.accel_adev_m_s2,
            &r.accel_fit,
        ),
    ] {
        let mut series = Vec::new();
        for i in 0..3 {
            series.push(Series {
                name: AXES[i].to_string(),
                color: colors[i],
                points: lg(&adev[i]),
                thin: false,
            });
            series.push(Series {
                name: format!("{} fit: white + Gauss–Markov", AXES[i]),
                color: GREY,
                points: model(&fits[i], &adev[i]),
                thin: true,
            });
        }
        panels.push(Panel {
            title: title.into(),
            y_label: unit.into(),
            series,
            ..Default::default()
        });
    }
    let t_hi = r
        .gyro_adev_deg_s
        .iter()
        .flat_map(|v| v.last().map(|p| p.0.log10()))
        .fold(0.0_f64, f64::max);
    let t_lo = r
        .gyro_adev_deg_s
        .iter()
        .flat_map(|v| v.first().map(|p| p.0.log10()))
        .fold(0.0_f64, f64::min);
    render_png_x(&panels, &[], (t_lo, t_hi), "log₁₀ τ (s)", 1100, 380)
}

#[derive(Debug, Clone, Serialize)]
pub struct CouplingResult {
    pub calibration: CouplingCalibration,
    pub max_spin_deg_s: f64,
    /// |Δω| of y and z at the largest spin (what the correction removes), °/s.
    pub at_max_spin_deg_s: [f64; 2],
    /// RMS of what the fit leaves (noise, drift), °/s.
    pub fit_residual_rms_deg_s: [f64; 2],
    pub quality: Quality,
}

/// `existing`: the calibration already in the file (its gyro section is applied first).
pub fn coupling(rec: &Recording, existing: &Calibration) -> Result<CouplingResult, CalibrateError> {
    let mut q = Quality::default();
    let mut base = existing.clone();
    base.coupling = CouplingCalibration::default();
    let cal = Calibrator::new(&base).map_err(|e| data_err(rec, e.to_string()))?;
    if existing.gyro == GyroCalibration::default() {
        q.warn("no [gyro] section yet: the coupling fit also absorbs the bias and misalignment; run `calibrate gyro` first".into());
    }
    let rows: Vec<(Vec3, [f64; 3])> = rec
        .rows
        .iter()
        .filter_map(|r| {
            r.ref_gyr_body_rad_s
                .map(|t| (cal.gyro(&Vec3::from(r.sample.imu.gyr_body_rad_s)), t))
        })
        .collect();
    if rows.is_empty() {
        return Err(data_err(
            rec,
            "no ref_gyr_* columns: the table's true rate is needed for the coupling fit",
        ));
    }
    let max_spin = rows
        .iter()
        .map(|r| r.1[0].abs())
        .fold(0.0, f64::max)
        .to_degrees();
    q.say(format!(
        "{} samples, spin up to {max_spin:.0} °/s",
        rows.len()
    ));
    if max_spin < 360.0 {
        return Err(data_err(
            rec,
            format!(
                "rate too low: the roll axis reached {max_spin:.0} °/s; the compounded \
                 calibration needs a spin of at least 360 °/s"
            ),
        ));
    }
    let other = rows
        .iter()
        .map(|r| r.1[1].abs().max(r.1[2].abs()))
        .fold(0.0, f64::max)
        .to_degrees();
    if other > 30.0 {
        return Err(data_err(
            rec,
            format!(
                "the low-dynamic axes turned at up to {other:.0} °/s; the coupling test keeps \
                 them (nearly) still while the roll axis spins"
            ),
        ));
    }
    let mut c = CouplingCalibration::default();
    let mut at_max = [0.0; 2];
    let mut rms = [0.0; 2];
    let wmax = max_spin.to_radians();
    for j in 0..2 {
        let a = DMatrix::from_fn(rows.len(), 3, |k, col| match col {
            0 => 1.0,
            1 => rows[k].0.x,
            _ => rows[k].0.x * rows[k].0.x,
        });
        let y = DVector::from_fn(rows.len(), |k, _| rows[k].0[j + 1] - rows[k].1[j + 1]);
        let x = lstsq(&a, &y).ok_or_else(|| data_err(rec, "singular coupling fit"))?;
        c.linear[j] = x[1];
        c.quadratic_s_rad[j] = x[2];
        at_max[j] = (x[1] * wmax + x[2] * wmax * wmax).to_degrees().abs();
        let r = &a * &x - &y;
        rms[j] = (r.norm_squared() / rows.len() as f64).sqrt().to_degrees();
        q.say(format!(
            "axis {}: Δω = {:+.3e} ω_x {:+.3e} ω_x² ({:.3} °/s at {max_spin:.0} °/s); residual \
             bias {:+.4} °/s; fit residual RMS {:.4} °/s",
            AXES[j + 1],
            x[1],
            x[2],
            at_max[j],
            x[0].to_degrees(),
            rms[j]
        ));
    }
    Ok(CouplingResult {
        calibration: c,
        max_spin_deg_s: max_spin,
        at_max_spin_deg_s: at_max,
        fit_residual_rms_deg_s: rms,
        quality: q,
    })
}
