//! The IMU's delay against a reference attitude (`onboard calibrate delay`).
//!
//! The reference's body rate between two consecutive rows, ω_ref = log(q_k⁻¹ q_{k+1}) / Δt, is
//! the rate at the middle of the two. The calibrated gyro, interpolated at that instant plus a
//! lag d, is compared with it for every d: g(t + d) = R ω_ref(t) + b, with the rotation R (the
//! reference's body axes against the IMU's, by Kabsch) and the offset b (the gyro's residual
//! bias) fitted at each lag. The lag with the least residual is the delay: the samples stamped
//! t describe the motion at t − d. Coarse steps of half a sample, then an eighth around the
//! least, then a parabola through the least three; the same in each quarter of the recording
//! says whether it holds.

use super::{CalibrateError, Quality, data_err};
use crate::calibration::{Calibration, Calibrator, TimingCalibration};
use crate::compare::median;
use crate::csvio::Recording;
use crate::math::{Vec3, rotvec_between};
use nalgebra::Matrix3;
use serde::Serialize;

/// Lags searched, either side of 0, s.
const MAX_LAG_S: f64 = 0.05;
/// The coarse search over the whole lag range uses at most this many pairs.
const COARSE_PAIRS: usize = 20_000;
/// Fewer rate pairs than this cannot give a delay.
const MIN_PAIRS: usize = 500;
/// The reference must turn at least this much (RMS about its mean), rad/s.
const MIN_RATE_RMS_RAD_S: f64 = 0.2;
/// A pair whose residual is beyond this many times the median is a reference glitch.
const OUTLIER_FACTOR: f64 = 6.0;

#[derive(Debug, Clone, Serialize)]
pub struct DelayResult {
    pub calibration: TimingCalibration,
    pub delay_ms: f64,
    /// The delay in IMU sample periods.
    pub delay_samples: f64,
    pub sample_period_ms: f64,
    /// The delay from each quarter of the recording (a quarter that barely turns is left out).
    pub quarters_ms: Vec<f64>,
    /// The standard error of the delay from the quarters' scatter (∞ with fewer than two).
    pub standard_error_ms: f64,
    /// RMS of g − R ω_ref − b at lag 0 and at the delay, °/s.
    pub residual_at_zero_deg_s: f64,
    pub residual_at_delay_deg_s: f64,
    /// The angle of R: how far the reference's body axes are from the IMU's, °.
    pub reference_misalignment_deg: f64,
    /// Rate pairs used, and those dropped as reference glitches.
    pub pairs: usize,
    pub pairs_dropped: usize,
    /// (lag ms, residual RMS °/s) within four samples of the delay, for the plot.
    pub curve: Vec<(f64, f64)>,
    pub quality: Quality,
}

/// One rate pair: the reference's rate at the middle of two rows (smoothed as the gyro is).
#[derive(Debug, Clone, Copy)]
struct Pair {
    t_s: f64,
    w_ref_rad_s: Vec3,
}

/// Half-width of the smoothing kernel, in its σ.
const KERNEL_HALF_WIDTH: f64 = 4.0;
/// The weights of a whole kernel of σ one sample period sum to √(2π) ≈ 2.507 wherever it is
/// read; one that sums to less lacks samples on one side.
const MIN_KERNEL_WEIGHT: f64 = 0.95 * 2.5066;

/// A rate on its own time line, smoothed by a Gaussian kernel of σ `sigma_s` (one sample
/// period) wherever it is read. Read between samples, a linear interpolation would average the
/// noise of two samples by an amount that depends on where it falls, and pull the least residual
/// towards whole samples; a Gaussian this wide passes the same noise wherever it falls
/// (to 10⁻⁸), and the same kernel on both rates leaves their delay as it was.
struct Smoothed {
    t_s: Vec<f64>,
    w_rad_s: Vec<Vec3>,
    sigma_s: f64,
}

impl Smoothed {
    /// The smoothed rate at each of `times` (ascending), `None` where the kernel does not fit
    /// inside the recording or a gap cuts it. `sigma_s` must be the sample period.
    fn at_sorted(&self, times: impl Iterator<Item = f64>) -> impl Iterator<Item = Option<Vec3>> {
        let reach = KERNEL_HALF_WIDTH * self.sigma_s;
        let (first, last) = (
            self.t_s.first().copied().unwrap_or(0.0),
            self.t_s.last().copied().unwrap_or(0.0),
        );
        let mut lo = 0usize;
        times.map(move |t| {
            if t - reach < first || t + reach > last {
                return None;
            }
            while self.t_s[lo] < t - reach {
                lo += 1;
            }
            let (mut sum, mut weight) = (Vec3::zeros(), 0.0);
            for (tj, wj) in self.t_s[lo..]
                .iter()
                .zip(&self.w_rad_s[lo..])
                .take_while(|(tj, _)| **tj <= t + reach)
            {
                let x = (tj - t) / self.sigma_s;
                let k = (-0.5 * x * x).exp();
                sum += wj * k;
                weight += k;
            }
            // A kernel cut by a gap (a lost reference, dropped samples) is off centre.
            (weight >= MIN_KERNEL_WEIGHT).then(|| sum / weight)
        })
    }
}

/// The sums a rigid fit g = R w + b needs.
#[derive(Debug, Clone, Copy)]
struct Sums {
    n: f64,
    g: Vec3,
    w: Vec3,
    gg: f64,
    ww: f64,
    gw: Matrix3<f64>,
}

impl Sums {
    fn new() -> Self {
        Self {
            n: 0.0,
            g: Vec3::zeros(),
            w: Vec3::zeros(),
            gg: 0.0,
            ww: 0.0,
            gw: Matrix3::zeros(),
        }
    }
    fn add(&mut self, g: &Vec3, w: &Vec3) {
        self.n += 1.0;
        self.g += g;
        self.w += w;
        self.gg += g.norm_squared();
        self.ww += w.norm_squared();
        self.gw += g * w.transpose();
    }
    /// The least mean square residual of g − R w − b over rotations R and offsets b, and R
    /// (Kabsch, from the centred cross-covariance).
    fn fit(&self) -> Option<(f64, Matrix3<f64>)> {
        if self.n < 3.0 {
            return None;
        }
        let (gm, wm) = (self.g / self.n, self.w / self.n);
        let m = self.gw - gm * wm.transpose() * self.n;
        let svd = m.svd(true, true);
        let (u, v_t) = (svd.u?, svd.v_t?);
        let d = (u * v_t).determinant().signum();
        let s = svd.singular_values;
        let trace = s[0] + s[1] + d * s[2];
        let gg = self.gg - self.n * gm.norm_squared();
        let ww = self.ww - self.n * wm.norm_squared();
        let r = u * Matrix3::from_diagonal(&Vec3::new(1.0, 1.0, d)) * v_t;
        Some((((gg + ww - 2.0 * trace) / self.n).max(0.0), r))
    }
}

/// The mean square residual at `lag_s` over `pairs`, and R.
fn cost(gyro: &Smoothed, pairs: &[Pair], lag_s: f64) -> Option<(f64, Matrix3<f64>)> {
    let mut sums = Sums::new();
    for (p, g) in pairs
        .iter()
        .zip(gyro.at_sorted(pairs.iter().map(|p| p.t_s + lag_s)))
    {
        if let Some(g) = g {
            sums.add(&g, &p.w_ref_rad_s);
        }
    }
    sums.fit()
}

/// Where the least of the cost over a grid of lags fell.
#[derive(Debug, Clone, Copy)]
enum Least {
    /// Inside: refined by a parabola through the least three.
    Inside(f64),
    /// At an end of the grid: the minimum lies beyond it (or there is none).
    AtEnd(f64),
}

/// The least of the cost over `lo..=hi` in steps of `step`; `None` without any cost.
fn least(gyro: &Smoothed, pairs: &[Pair], lo: f64, hi: f64, step: f64) -> Option<Least> {
    let n = ((hi - lo) / step).round() as usize;
    let curve: Vec<(f64, f64)> = (0..=n)
        .filter_map(|i| {
            let lag = lo + i as f64 * step;
            cost(gyro, pairs, lag).map(|(c, _)| (lag, c))
        })
        .collect();
    let (i, _) = curve
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.1.total_cmp(&b.1.1))?;
    if i == 0 || i + 1 >= curve.len() {
        return Some(Least::AtEnd(curve[i].0));
    }
    let (c0, c1, c2) = (curve[i - 1].1, curve[i].1, curve[i + 1].1);
    let den = c0 - 2.0 * c1 + c2;
    let shift = if den > 0.0 {
        (0.5 * (c0 - c2) / den).clamp(-1.0, 1.0)
    } else {
        0.0
    };
    Some(Least::Inside(curve[i].0 + shift * step))
}

/// The delay of one set of pairs: coarse over ±`MAX_LAG_S` (on at most `COARSE_PAIRS` of them,
/// evenly spread) or from `around`, then fine steps of an eighth of a sample, moved on while
/// the least falls at their end (a flat coarse curve: slow motion against the gyro's noise);
/// `None` when there is no minimum within ±`MAX_LAG_S`.
fn delay_of(gyro: &Smoothed, pairs: &[Pair], period_s: f64, around: Option<f64>) -> Option<f64> {
    let mut centre = match around {
        Some(d) => d,
        None => {
            let stride = pairs.len().div_ceil(COARSE_PAIRS).max(1);
            let some: Vec<Pair> = pairs.iter().step_by(stride).copied().collect();
            match least(gyro, &some, -MAX_LAG_S, MAX_LAG_S, 0.5 * period_s)? {
                Least::Inside(d) => d,
                Least::AtEnd(_) => return None,
            }
        }
    };
    let half = 0.75 * period_s;
    for _ in 0..(2.0 * MAX_LAG_S / half) as usize {
        match least(gyro, pairs, centre - half, centre + half, 0.125 * period_s)? {
            Least::Inside(d) => return Some(d),
            Least::AtEnd(d) if d.abs() < MAX_LAG_S => centre = d,
            Least::AtEnd(_) => return None,
        }
    }
    None
}

/// The reference's rates smoothed by the gyro's kernel at their own instants; those whose
/// kernel does not fit inside the recording are dropped.
fn smooth_pairs(pairs: &[Pair], period_s: f64) -> Vec<Pair> {
    let reference = Smoothed {
        t_s: pairs.iter().map(|p| p.t_s).collect(),
        w_rad_s: pairs.iter().map(|p| p.w_ref_rad_s).collect(),
        sigma_s: period_s,
    };
    pairs
        .iter()
        .zip(reference.at_sorted(pairs.iter().map(|p| p.t_s)))
        .filter_map(|(p, w)| {
            w.map(|w| Pair {
                t_s: p.t_s,
                w_ref_rad_s: w,
            })
        })
        .collect()
}

/// "4.15, 4.14, …" (ms, two decimals).
fn ms_list(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{x:.2}"))
        .collect::<Vec<_>>()
        .join(", ")
}

fn rate_rms(pairs: &[Pair]) -> f64 {
    let n = pairs.len().max(1) as f64;
    let mean = pairs.iter().fold(Vec3::zeros(), |a, p| a + p.w_ref_rad_s) / n;
    (pairs
        .iter()
        .map(|p| (p.w_ref_rad_s - mean).norm_squared())
        .sum::<f64>()
        / n)
        .sqrt()
}

/// `existing`: the calibration already in the file (its gyro section is applied first).
pub fn delay(rec: &Recording, existing: &Calibration) -> Result<DelayResult, CalibrateError> {
    let mut q = Quality::default();
    let cal = Calibrator::new(existing).map_err(|e| data_err(rec, e.to_string()))?;
    if rec.rows.iter().all(|r| r.ref_q_ned_from_body.is_none()) {
        return Err(data_err(
            rec,
            "no reference attitude (ref_q_ned_* or ref_q_enu_* columns): the delay is measured \
             against one",
        ));
    }
    let t0_ns = rec.rows.first().map_or(0, |r| r.sample.imu.stamp_ns);
    let t_of = |ns: u64| ns.saturating_sub(t0_ns) as f64 * 1e-9;
    let t_s: Vec<f64> = rec
        .rows
        .iter()
        .map(|r| t_of(r.sample.imu.stamp_ns))
        .collect();
    let mut periods: Vec<f64> = t_s.windows(2).map(|w| w[1] - w[0]).collect();
    let period_s = median(&mut periods);
    if period_s.is_nan() || period_s <= 0.0 {
        return Err(data_err(rec, "fewer than two samples"));
    }
    let gyro = Smoothed {
        t_s,
        w_rad_s: rec
            .rows
            .iter()
            .map(|r| cal.gyro(&Vec3::from(r.sample.imu.gyr_body_rad_s)))
            .collect(),
        sigma_s: period_s,
    };
    let mut pairs: Vec<Pair> = rec
        .rows
        .windows(2)
        .filter_map(|w| {
            let (q0, q1) = (w[0].ref_q_ned_from_body?, w[1].ref_q_ned_from_body?);
            let (t0, t1) = (
                t_of(w[0].sample.imu.stamp_ns),
                t_of(w[1].sample.imu.stamp_ns),
            );
            let dt = t1 - t0;
            // Across a gap the rate is not the rate at the middle.
            (dt > 0.0 && dt <= 2.5 * period_s).then(|| Pair {
                t_s: 0.5 * (t0 + t1),
                w_ref_rad_s: rotvec_between(&q0, &q1) / dt,
            })
        })
        .filter(|p| p.w_ref_rad_s.iter().all(|v| v.is_finite()))
        .collect();
    let too_few = |n: usize| {
        data_err(
            rec,
            format!(
                "{n} pairs of consecutive rows with a reference; expected at least {MIN_PAIRS}"
            ),
        )
    };
    if pairs.len() < MIN_PAIRS {
        return Err(too_few(pairs.len()));
    }
    pairs = smooth_pairs(&pairs, period_s);
    let rms = rate_rms(&pairs);
    if rms < MIN_RATE_RMS_RAD_S {
        return Err(data_err(
            rec,
            format!(
                "the reference turns at {:.1} °/s RMS; the delay shows only in rotation: record \
                 at least {:.0} °/s RMS of turning",
                rms.to_degrees(),
                MIN_RATE_RMS_RAD_S.to_degrees()
            ),
        ));
    }
    let no_minimum = || {
        data_err(
            rec,
            format!(
                "no least residual within ±{:.0} ms: the gyro and the reference do not match \
                 at any lag",
                MAX_LAG_S * 1e3
            ),
        )
    };
    // A first estimate, then without the pairs a glitch of the reference spoiled.
    let first = delay_of(&gyro, &pairs, period_s, None).ok_or_else(no_minimum)?;
    let (_, r) = cost(&gyro, &pairs, first).ok_or_else(no_minimum)?;
    let residuals: Vec<f64> = gyro
        .at_sorted(pairs.iter().map(|p| p.t_s + first))
        .zip(&pairs)
        .map(|(g, p)| g.map_or(f64::INFINITY, |g| (g - r * p.w_ref_rad_s).norm()))
        .collect();
    let limit = OUTLIER_FACTOR * median(&mut residuals.clone()).max(1e-6);
    let before = pairs.len();
    let mut keep = residuals.iter().map(|e| *e <= limit);
    pairs.retain(|_| keep.next().unwrap_or(false));
    let dropped = before - pairs.len();
    if pairs.len() < MIN_PAIRS {
        return Err(too_few(pairs.len()));
    }
    let d = delay_of(&gyro, &pairs, period_s, Some(first)).ok_or_else(no_minimum)?;
    let (c_d, r) = cost(&gyro, &pairs, d).ok_or_else(no_minimum)?;
    let curve: Vec<(f64, f64)> = (-20..=20)
        .filter_map(|i| {
            let lag = d + f64::from(i) * 0.2 * period_s;
            cost(&gyro, &pairs, lag).map(|(c, _)| (lag, c))
        })
        .collect();
    let (c_0, _) = cost(&gyro, &pairs, 0.0).ok_or_else(no_minimum)?;
    let misalignment_deg = ((r.trace() - 1.0) / 2.0)
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees();
    let quarter = pairs.len() / 4;
    let quarters_ms: Vec<f64> = pairs
        .chunks(quarter.max(1))
        .take(4)
        .filter(|c| c.len() >= MIN_PAIRS && rate_rms(c) >= MIN_RATE_RMS_RAD_S)
        .filter_map(|c| delay_of(&gyro, c, period_s, Some(d)).map(|x| x * 1e3))
        .collect();
    let to_deg_s = |mean_square: f64| mean_square.sqrt().to_degrees();
    let standard_error_ms = if quarters_ms.len() >= 2 {
        let n = quarters_ms.len() as f64;
        let mean = quarters_ms.iter().sum::<f64>() / n;
        let var = quarters_ms.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
        (var / n).sqrt()
    } else {
        f64::INFINITY
    };
    q.say(format!(
        "{} rate pairs ({dropped} dropped as reference glitches), the reference turning at {:.0} \
         °/s RMS",
        pairs.len(),
        rms.to_degrees()
    ));
    q.say(format!(
        "IMU delay {:.2} ± {:.2} ms ({:.2} samples of {:.2} ms): the samples describe the \
         motion this long before their stamps",
        d * 1e3,
        standard_error_ms,
        d / period_s,
        period_s * 1e3
    ));
    q.say(format!(
        "gyro − reference rate: {:.3} °/s RMS at no delay, {:.3} °/s at the delay",
        to_deg_s(c_0),
        to_deg_s(c_d)
    ));
    q.say(format!("per quarter: {} ms", ms_list(&quarters_ms)));
    q.say(format!(
        "the reference's axes are {misalignment_deg:.2}° from the IMU's (a rotation fitted at \
         each lag)"
    ));
    let spread = quarters_ms
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max)
        - quarters_ms.iter().copied().fold(f64::INFINITY, f64::min);
    if quarters_ms.len() >= 2 && spread > (0.25 * period_s * 1e3).max(0.5) {
        q.warn(format!(
            "the quarters disagree by {spread:.2} ms: the delay drifts (clock) or the reference \
             is not smooth; check the reference's timing"
        ));
    }
    if quarters_ms.len() < 2 {
        q.warn("fewer than two quarters turn enough to check the delay on".into());
    }
    if c_d > 0.95 * c_0 && d.abs() > 0.25 * period_s {
        q.warn("the delay explains little of the gyro − reference difference".into());
    }
    if d < -0.1 * period_s {
        q.warn(format!(
            "the samples lead the reference by {:.2} ms; the estimator carries its output \
             forward only: [timing] imu_delay_s is set to 0",
            -d * 1e3
        ));
    }
    Ok(DelayResult {
        calibration: TimingCalibration {
            imu_delay_s: d.max(0.0),
        },
        delay_ms: d * 1e3,
        delay_samples: d / period_s,
        sample_period_ms: period_s * 1e3,
        quarters_ms,
        standard_error_ms,
        residual_at_zero_deg_s: to_deg_s(c_0),
        residual_at_delay_deg_s: to_deg_s(c_d),
        reference_misalignment_deg: misalignment_deg,
        pairs: pairs.len(),
        pairs_dropped: dropped,
        curve: curve
            .into_iter()
            .map(|(lag, c)| (lag * 1e3, to_deg_s(c)))
            .collect(),
        quality: q,
    })
}

/// The residual against the lag near the least (the search covers ±50 ms), the delay marked.
pub fn delay_png(r: &DelayResult) -> Result<Vec<u8>, crate::plot::PlotError> {
    use crate::plot::{BLUE, Panel, RED, Series, render_png_x};
    let (lo, hi) = r
        .curve
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p.1), b.max(p.1))
        });
    let quarters = ms_list(&r.quarters_ms);
    let panel = Panel {
        title: format!(
            "IMU delay {:.2} ms ({:.2} samples of {:.2} ms); per quarter {quarters} ms",
            r.delay_ms, r.delay_samples, r.sample_period_ms
        ),
        y_label: "residual RMS (°/s)".into(),
        series: vec![
            Series {
                name: "gyro − reference rate (rotation and offset fitted at each lag)".into(),
                color: BLUE,
                points: r.curve.clone(),
                thin: false,
            },
            Series {
                name: format!("delay {:.2} ms", r.delay_ms),
                color: RED,
                points: vec![(r.delay_ms, lo), (r.delay_ms, hi)],
                thin: true,
            },
        ],
        ..Default::default()
    };
    let x = (
        r.curve.first().map_or(-1.0, |p| p.0),
        r.curve.last().map_or(1.0, |p| p.0),
    );
    render_png_x(&[panel], &[], x, "lag (ms)", 1000, 420)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The kernel passes a line unchanged wherever it is read between samples (it is
    /// symmetric; cut at ±4σ, to a thousandth of a sample), and gives nothing where a gap cuts
    /// it or the recording ends.
    #[test]
    fn smoothing_keeps_a_line_and_refuses_a_cut_kernel() {
        let t_s: Vec<f64> = (0..100)
            .map(f64::from)
            .filter(|t| !(50.0..60.0).contains(t))
            .collect();
        let w_rad_s = t_s.iter().map(|t| Vec3::new(*t, -2.0 * t, 1.0)).collect();
        let s = Smoothed {
            t_s,
            w_rad_s,
            sigma_s: 1.0,
        };
        let got: Vec<Option<Vec3>> = s
            .at_sorted([2.0, 30.0, 30.4, 45.5, 52.0, 97.0].into_iter())
            .collect();
        assert!(got[0].is_none(), "the start");
        for (k, t) in [(1, 30.0), (2, 30.4), (3, 45.5)] {
            let w = got[k].expect("inside");
            assert!((w - Vec3::new(t, -2.0 * t, 1.0)).norm() < 1e-3, "{t}: {w}");
        }
        assert!(got[4].is_none(), "the gap");
        assert!(got[5].is_none(), "the end");
    }

    /// The rigid fit recovers a known rotation and offset with no residual.
    #[test]
    fn sums_fit_a_rotation_and_an_offset_exactly() {
        let r = nalgebra::Rotation3::from_euler_angles(0.1, -0.2, 0.3).into_inner();
        let b = Vec3::new(0.01, -0.02, 0.03);
        let mut s = Sums::new();
        for k in 0..50 {
            let x = k as f64 * 0.37;
            let w = Vec3::new(x.sin(), (1.3 * x).cos(), (0.7 * x).sin() * 2.0);
            s.add(&(r * w + b), &w);
        }
        let (c, got) = s.fit().expect("fit");
        assert!(c < 1e-20, "residual {c}");
        assert!((got - r).norm() < 1e-9);
    }
}
