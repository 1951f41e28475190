//! `ground report`: a self-contained HTML report (PNG plots embedded, also written beside it)
//! and `report.json`, from one recording or two side by side.
//!
//! The table has the shape of the paper's Tables 2 and 3: roll/pitch/yaw RMS and max error
//! against the reference over the whole run, while GPS was normal, during GPS outages, and for
//! each annotated GPS-outage window. "GPS normal/outage" follow the last GPS epoch at or before
//! each state (the rule of `onboard eval`, so the figures agree with it); each outage window is
//! `[start, end)` of its annotation.

use crate::plot::{
    BLUE, Band, GREEN, GREY, LINK_SHADE, ORANGE, OUTAGE_SHADE, PURPLE, Panel, PlotError, RED,
    Series, USER_SHADE, render_png,
};
use crate::review::{TimeBase, file_state, windows};
use onboard::csvio::RefFrame;
use onboard::eval::{Accumulator, WindowStats, attitude_errors};
use onboard::math::Quat;
use serde::Serialize;
use shared::messages::{AnnotationKind, GpsAiding, Mode};
use shared::recording::Loaded;
use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error(transparent)]
    Plot(#[from] PlotError),
    #[error("{0}")]
    Input(String),
    #[error("writing {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
}

/// Updates in the moving mean of NIS per degree of freedom.
pub const NIS_MEAN_N: usize = 50;

pub use shared::stats::chi2_quantile;

/// An update's NIS per degree of freedom and its dof (recordings made before updates carried
/// their dof were all 3-dimensional).
fn nis_per_dof(m: &shared::messages::StateMsg) -> (f64, u32) {
    if m.dof > 0 {
        (m.nis_dof, m.dof)
    } else {
        (m.nis / 3.0, 3)
    }
}

/// One row of the table.
#[derive(Debug, Clone, Serialize)]
pub struct WindowRow {
    pub name: String,
    pub from_s: Option<f64>,
    pub to_s: Option<f64>,
    pub stats: Option<WindowStats>,
}

/// One GPS outage: how the error grew and what happened when GPS returned.
#[derive(Debug, Clone, Serialize)]
pub struct OutageRow {
    pub id: u64,
    pub label: String,
    pub start_s: f64,
    pub end_s: f64,
    pub duration_s: f64,
    /// Signed roll/pitch/yaw error at the first and last state of the window, °.
    pub error_start_deg: [f64; 3],
    pub error_end_deg: [f64; 3],
    /// (|error at end| − |error at start|) / duration, °/s.
    pub growth_deg_s: [f64; 3],
    pub max_abs_error_deg: [f64; 3],
    /// Largest change of the error within 3 s after GPS returned, relative to the error at the
    /// end of the window, °: how hard the filter pulled back.
    pub jump_after_return_deg: [f64; 3],
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct NisStats {
    pub samples: u64,
    /// Mean NIS per degree of freedom (1 for a consistent filter).
    pub mean: f64,
    /// Share of updates whose NIS lies inside the two-sided 95 % interval of χ²(its dof)
    /// (0.95 for a consistent filter).
    pub inside_95: f64,
    /// The dof of most updates (the bounds drawn in the plot).
    pub dof: u32,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct MuStats {
    pub samples: u64,
    pub min: f64,
    pub mean: f64,
    /// Share of updates with μ < 1 (the adaptive factor inflated the measurement noise).
    pub below_one: f64,
}

/// The analysis of one run.
#[derive(Debug, Clone, Serialize)]
pub struct RunReport {
    pub path: String,
    pub vehicle: String,
    pub estimator: String,
    pub source: String,
    pub file_state: String,
    pub duration_s: f64,
    pub states: u64,
    pub has_reference: bool,
    /// The annotated windows, sorted by start.
    pub windows: Vec<crate::review::WindowInfo>,
    pub table: Vec<WindowRow>,
    pub outages: Vec<OutageRow>,
    pub nis: NisStats,
    pub mu: MuStats,
    #[serde(skip)]
    series: RunSeries,
}

/// Time series for the plots (s from the recording start, °).
#[derive(Debug, Clone, Default)]
struct RunSeries {
    est: [Vec<(f64, f64)>; 3],
    reference: [Vec<(f64, f64)>; 3],
    error: [Vec<(f64, f64)>; 3],
    residual: [Vec<(f64, f64)>; 3],
    mu: Vec<(f64, f64)>,
    nis: Vec<(f64, f64)>,
    nis_mean: Vec<(f64, f64)>,
    /// 1.96 σ of roll, pitch, yaw, ° (absent in recordings made before states carried σ).
    sigma: [Vec<(f64, f64)>; 3],
    gps_fix: Vec<(f64, f64)>,
    aiding: Vec<(f64, f64)>,
    mode: Vec<(f64, f64)>,
    bands: Vec<Band>,
    t_end: f64,
}

fn q(a: [f64; 4]) -> Quat {
    Quat::from_quaternion(nalgebra::Quaternion::new(a[0], a[1], a[2], a[3]))
}

/// Analyses one vehicle of a recording.
pub fn analyse(l: &Loaded, vehicle: Option<&str>) -> Result<RunReport, ReportError> {
    let (vid, v) = l.vehicle(vehicle).map_err(ReportError::Input)?;
    if v.states.is_empty() {
        return Err(ReportError::Input(format!(
            "{}: vehicle {vid} has no state messages to report on",
            l.facts.path
        )));
    }
    let tb = TimeBase::of(v);
    let rel = |ns: u64| tb.rel_s(ns);
    let refs: HashMap<u64, &shared::messages::ReferenceMsg> = v
        .references
        .iter()
        .map(|r| (r.msg.stamp_ns, &r.msg))
        .collect();
    // GPS validity in force at each stamp: the last epoch at or before it.
    let mut gps: Vec<(u64, bool)> = v
        .gps
        .iter()
        .map(|g| (g.msg.stamp_ns, g.msg.valid))
        .collect();
    gps.sort_by_key(|g| g.0);
    let gps_at = |stamp: u64| -> Option<bool> {
        let i = gps.partition_point(|g| g.0 <= stamp);
        (i > 0).then(|| gps[i - 1].1)
    };
    let outage_windows: Vec<_> = v
        .annotations
        .iter()
        .filter(|a| a.msg.kind == AnnotationKind::GpsOutage)
        .map(|a| a.msg.clone())
        .collect();
    let mut states: Vec<&shared::messages::StateMsg> = v.states.iter().map(|s| &s.msg).collect();
    states.sort_by_key(|s| s.stamp_ns);
    let (mut whole, mut normal, mut outage) = (
        Accumulator::default(),
        Accumulator::default(),
        Accumulator::default(),
    );
    let mut per_outage = vec![Accumulator::default(); outage_windows.len()];
    let mut s = RunSeries::default();
    // (stamp, error rad) for the outage analysis.
    let mut errors: Vec<(u64, [f64; 3])> = Vec::new();
    let (mut nis_n, mut nis_sum, mut nis_in) = (0u64, 0.0, 0u64);
    let mut dof_counts = [0u64; 4];
    let (mut mu_n, mut mu_sum, mut mu_min, mut mu_below) = (0u64, 0.0, f64::INFINITY, 0u64);
    let mut nis_window: std::collections::VecDeque<f64> = Default::default();
    for m in &states {
        let t = rel(m.stamp_ns);
        for (i, a) in [m.roll_deg, m.pitch_deg, m.yaw_deg].into_iter().enumerate() {
            s.est[i].push((t, a));
        }
        // The band is left out while wider than the viewer leaves it out (the first seconds:
        // it would set the plot's scale and hide the error).
        if m.attitude_sigma_deg.iter().any(|v| *v > 0.0) {
            for i in 0..3 {
                let b = 1.96 * m.attitude_sigma_deg[i];
                if b <= crate::viz::MAX_BAND_DEG {
                    s.sigma[i].push((t, b));
                }
            }
        }
        if m.measurement != "none" {
            for i in 0..3 {
                s.residual[i].push((t, m.residual[i]));
            }
            if m.mu.is_finite() {
                s.mu.push((t, m.mu));
                mu_n += 1;
                mu_sum += m.mu;
                mu_min = mu_min.min(m.mu);
                mu_below += u64::from(m.mu < 1.0 - 1e-9);
            }
            let (x, dof) = nis_per_dof(m);
            if x.is_finite() && !matches!(m.measurement.as_str(), "rejected" | "rbf-correction") {
                s.nis.push((t, x));
                nis_n += 1;
                nis_sum += x;
                if let Some((lo, hi)) = shared::stats::chi2_95(dof) {
                    nis_in += u64::from((lo..=hi).contains(&(x * f64::from(dof))));
                }
                dof_counts[dof.min(3) as usize] += 1;
                nis_window.push_back(x);
                if nis_window.len() > NIS_MEAN_N {
                    nis_window.pop_front();
                }
                if nis_window.len() == NIS_MEAN_N {
                    s.nis_mean
                        .push((t, nis_window.iter().sum::<f64>() / NIS_MEAN_N as f64));
                }
            }
        }
        s.aiding.push((
            t,
            match m.gps {
                GpsAiding::Normal => 1.6,
                GpsAiding::Outage => 1.0,
                GpsAiding::None => 0.8,
            },
        ));
        s.mode
            .push((t, if m.mode == Mode::High { 0.6 } else { 0.0 }));
        let Some(r) = refs.get(&m.stamp_ns) else {
            continue;
        };
        for (i, a) in [r.roll_deg, r.pitch_deg, r.yaw_deg].into_iter().enumerate() {
            s.reference[i].push((t, a));
        }
        let e = attitude_errors(&q(m.q_ned_from_body), &q(r.q_ned_from_body), RefFrame::Ned);
        for i in 0..3 {
            s.error[i].push((t, e[i].to_degrees()));
        }
        errors.push((m.stamp_ns, [e[0], e[1], e[2]]));
        whole.add(&e);
        match gps_at(m.stamp_ns) {
            Some(true) => normal.add(&e),
            Some(false) => outage.add(&e),
            None => {}
        }
        for (w, acc) in outage_windows.iter().zip(per_outage.iter_mut()) {
            if m.stamp_ns >= w.start_ns && m.stamp_ns < w.end_ns {
                acc.add(&e);
            }
        }
    }
    for g in &gps {
        s.gps_fix.push((rel(g.0), if g.1 { 2.6 } else { 2.0 }));
    }
    for a in &v.annotations {
        let color = match a.msg.kind {
            AnnotationKind::GpsOutage => OUTAGE_SHADE,
            AnnotationKind::LinkLoss => LINK_SHADE,
            AnnotationKind::User => USER_SHADE,
        };
        s.bands.push(Band {
            from_s: rel(a.msg.start_ns),
            to_s: rel(a.msg.end_ns),
            color,
        });
    }
    s.t_end = rel(tb.end_ns);
    let has_reference = !errors.is_empty();
    let mut table = vec![WindowRow {
        name: "whole run".into(),
        from_s: None,
        to_s: None,
        stats: whole.finish(),
    }];
    if !gps.is_empty() {
        table.push(WindowRow {
            name: "GPS normal".into(),
            from_s: None,
            to_s: None,
            stats: normal.finish(),
        });
        table.push(WindowRow {
            name: "GPS outage".into(),
            from_s: None,
            to_s: None,
            stats: outage.finish(),
        });
    }
    let mut outages = Vec::new();
    for (w, acc) in outage_windows.iter().zip(per_outage.iter()) {
        table.push(WindowRow {
            name: format!("outage #{} ({})", w.id, w.label),
            from_s: Some(rel(w.start_ns)),
            to_s: Some(rel(w.end_ns)),
            stats: acc.finish(),
        });
        let inside: Vec<&(u64, [f64; 3])> = errors
            .iter()
            .filter(|(t, _)| *t >= w.start_ns && *t < w.end_ns)
            .collect();
        let (Some(first), Some(last)) = (inside.first(), inside.last()) else {
            continue;
        };
        let duration_s = (w.end_ns - w.start_ns) as f64 * 1e-9;
        let deg = |e: [f64; 3]| e.map(f64::to_degrees);
        let mut max_abs = [0.0f64; 3];
        for (_, e) in &inside {
            for i in 0..3 {
                max_abs[i] = max_abs[i].max(e[i].abs().to_degrees());
            }
        }
        let mut jump = [0.0f64; 3];
        for (_, e) in errors
            .iter()
            .filter(|(t, _)| *t >= w.end_ns && *t < w.end_ns + 3_000_000_000)
        {
            for i in 0..3 {
                jump[i] = jump[i].max((e[i] - last.1[i]).abs().to_degrees());
            }
        }
        let mut growth = [0.0; 3];
        for i in 0..3 {
            growth[i] = (last.1[i].abs() - first.1[i].abs()).to_degrees() / duration_s.max(1e-9);
        }
        outages.push(OutageRow {
            id: w.id,
            label: w.label.clone(),
            start_s: rel(w.start_ns),
            end_s: rel(w.end_ns),
            duration_s,
            error_start_deg: deg(first.1),
            error_end_deg: deg(last.1),
            growth_deg_s: growth,
            max_abs_error_deg: max_abs,
            jump_after_return_deg: jump,
        });
    }
    let config = v.configs.last().map(|c| &c.msg);
    Ok(RunReport {
        path: l.facts.path.clone(),
        vehicle: vid.to_string(),
        estimator: v.estimator().unwrap_or("?").to_string(),
        source: config.map_or("?".into(), |c| c.source.clone()),
        file_state: file_state(l),
        duration_s: (tb.end_ns - tb.start_ns) as f64 * 1e-9,
        states: states.len() as u64,
        has_reference,
        windows: windows(v),
        table,
        outages,
        nis: NisStats {
            samples: nis_n,
            mean: if nis_n > 0 {
                nis_sum / nis_n as f64
            } else {
                0.0
            },
            inside_95: if nis_n > 0 {
                nis_in as f64 / nis_n as f64
            } else {
                0.0
            },
            dof: (1..=3).max_by_key(|&d| dof_counts[d]).unwrap_or(3) as u32,
        },
        mu: MuStats {
            samples: mu_n,
            min: if mu_n > 0 { mu_min } else { 1.0 },
            mean: if mu_n > 0 { mu_sum / mu_n as f64 } else { 1.0 },
            below_one: if mu_n > 0 {
                mu_below as f64 / mu_n as f64
            } else {
                0.0
            },
        },
        series: s,
    })
}

const AXES: [&str; 3] = ["roll", "pitch", "yaw"];

/// (time s, value) pairs.
type Points = Vec<(f64, f64)>;

/// Removes the ±180° jumps of an angle series.
fn unwrap_deg(points: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(points.len());
    let mut offset = 0.0;
    let mut prev: Option<f64> = None;
    for &(t, a) in points {
        if let Some(p) = prev {
            let d = a - p;
            if d > 180.0 {
                offset -= 360.0;
            } else if d < -180.0 {
                offset += 360.0;
            }
        }
        prev = Some(a);
        out.push((t, a + offset));
    }
    out
}

/// The rate of an unwrapped angle over a `baseline_s` baseline, °/s.
fn rate_deg_s(unwrapped: &[(f64, f64)], baseline_s: f64) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(unwrapped.len());
    let mut j = 0;
    for i in 0..unwrapped.len() {
        while j < i && unwrapped[i].0 - unwrapped[j + 1].0 >= baseline_s {
            j += 1;
        }
        let dt = unwrapped[i].0 - unwrapped[j].0;
        if dt >= baseline_s * 0.5 {
            out.push((
                0.5 * (unwrapped[i].0 + unwrapped[j].0),
                (unwrapped[i].1 - unwrapped[j].1) / dt,
            ));
        }
    }
    out
}

/// What the attitude figure shows of an axis: the angle, or for a spinning roll axis (more
/// than two turns) its rate, and yaw without its ±180° jumps.
fn attitude_view(axis: usize, points: &[(f64, f64)], spinning: bool) -> Vec<(f64, f64)> {
    match axis {
        0 if spinning => rate_deg_s(&unwrap_deg(points), 0.1),
        2 => unwrap_deg(points),
        _ => points.to_vec(),
    }
}

fn line(name: String, color: crate::plot::RGBColor, points: &[(f64, f64)], thin: bool) -> Series {
    Series {
        name,
        color,
        points: points.to_vec(),
        thin,
    }
}

/// The plots: (file name, caption, PNG).
fn plots(runs: &[RunReport]) -> Result<Vec<(String, String, Vec<u8>)>, ReportError> {
    let colors = [BLUE, ORANGE];
    let t = (
        0.0,
        runs.iter().map(|r| r.series.t_end).fold(0.0_f64, f64::max),
    );
    let bands = &runs[0].series.bands;
    let tag = |r: &RunReport, i: usize| {
        if runs.len() > 1 {
            format!("{} ({})", r.estimator, ["A", "B"][i.min(1)])
        } else {
            r.estimator.clone()
        }
    };
    let mut out = Vec::new();
    let (w, h) = (1200, 240);
    // Attitude against the reference.
    let spinning = {
        let u = unwrap_deg(&runs[0].series.est[0]);
        let (lo, hi) = u
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), p| {
                (l.min(p.1), h.max(p.1))
            });
        hi - lo > 720.0
    };
    let panels: Vec<Panel> = (0..3)
        .map(|a| {
            let mut series: Vec<Series> = runs
                .iter()
                .enumerate()
                .map(|(i, r)| {
                    line(
                        tag(r, i),
                        colors[i.min(1)],
                        &attitude_view(a, &r.series.est[a], spinning),
                        false,
                    )
                })
                .collect();
            if !runs[0].series.reference[a].is_empty() {
                series.push(line(
                    "reference".into(),
                    GREY,
                    &attitude_view(a, &runs[0].series.reference[a], spinning),
                    true,
                ));
            }
            let title = match a {
                0 if spinning => "spin: roll rate from the unwrapped roll angle (°/s)".into(),
                2 => "yaw, unwrapped (°)".into(),
                _ => format!("{} (°)", AXES[a]),
            };
            Panel {
                title,
                y_label: if a == 0 && spinning { "°/s" } else { "°" }.into(),
                series,
                ..Default::default()
            }
        })
        .collect();
    out.push((
        "attitude.png".to_string(),
        "Roll, pitch and yaw: estimate and reference (shaded: annotated windows — orange GPS \
         outage, blue user, red link loss)"
            .to_string(),
        render_png(&panels, bands, t, w, h)?,
    ));
    // One panel per axis, one line per run, a zero line.
    let per_axis = |title: &dyn Fn(usize) -> String,
                    y_label: &str,
                    pick: &dyn Fn(&RunSeries, usize) -> Points| {
        (0..3)
            .map(|a| Panel {
                title: title(a),
                y_label: y_label.into(),
                series: runs
                    .iter()
                    .enumerate()
                    .map(|(i, r)| line(tag(r, i), colors[i.min(1)], &pick(&r.series, a), false))
                    .collect(),
                hlines: vec![(0.0, GREY)],
                ..Default::default()
            })
            .collect::<Vec<Panel>>()
    };
    if runs.iter().any(|r| r.has_reference) {
        let mut panels = per_axis(&|a| format!("{} error (°)", AXES[a]), "°", &|s, a| {
            s.error[a].clone()
        });
        // The estimator's own ±1.96 σ: 95 % of the error should lie inside.
        for (a, panel) in panels.iter_mut().enumerate() {
            let sigma = &runs[0].series.sigma[a];
            if sigma.is_empty() {
                continue;
            }
            let minus: Points = sigma.iter().map(|&(t, v)| (t, -v)).collect();
            panel
                .series
                .push(line("±1.96 σ (estimator)".into(), GREY, sigma, true));
            panel.series.push(line(String::new(), GREY, &minus, true));
        }
        out.push((
            "error.png".into(),
            "Error against the reference, with the estimator's own ±1.96 σ (grey): a consistent \
             estimator keeps 95 % of its error inside"
                .into(),
            render_png(&panels, bands, t, w, h)?,
        ));
    }
    let panels = per_axis(&|a| format!("residual ε[{a}]"), "ε", &|s, a| {
        s.residual[a].clone()
    });
    out.push((
        "residuals.png".into(),
        "Measurement residuals (39) of each update; none during a GPS outage unless the RBF \
         correction runs"
            .into(),
        render_png(&panels, bands, t, w, h)?,
    ));
    // Bounds for the dof of most updates: one update's NIS/dof, and the moving mean's.
    let dof = runs[0].nis.dof.max(1);
    let (one_lo, one_hi) = shared::stats::chi2_95(dof).unwrap_or((0.2158, 9.3484));
    let (one_lo, one_hi) = (one_lo / f64::from(dof), one_hi / f64::from(dof));
    let k = f64::from(dof) * NIS_MEAN_N as f64;
    let mean_lo = chi2_quantile(k, -1.96) / k;
    let mean_hi = chi2_quantile(k, 1.96) / k;
    let log10 = |pts: &[(f64, f64)]| -> Vec<(f64, f64)> {
        pts.iter().map(|&(t, v)| (t, v.max(1e-6).log10())).collect()
    };
    let mut nis_series: Vec<Series> = Vec::new();
    for (i, r) in runs.iter().enumerate() {
        nis_series.push(line(
            format!("NIS/dof {}", tag(r, i)),
            colors[i.min(1)],
            &log10(&r.series.nis),
            true,
        ));
        nis_series.push(line(
            format!("{NIS_MEAN_N}-sample mean {}", tag(r, i)),
            if i == 0 { PURPLE } else { RED },
            &log10(&r.series.nis_mean),
            false,
        ));
    }
    let panels = vec![
        Panel {
            title: "adaptive scale factor μ".into(),
            y_label: "μ".into(),
            series: runs
                .iter()
                .enumerate()
                .map(|(i, r)| line(tag(r, i), colors[i.min(1)], &r.series.mu, false))
                .collect(),
            hlines: vec![(1.0, GREY)],
            y_range: Some((0.0, 1.05)),
        },
        Panel {
            title: format!(
                "log₁₀ NIS/dof (unadapted) with the χ²({dof})/{dof} 95 % bounds \
                 [{one_lo:.3}, {one_hi:.2}] (green) and the {NIS_MEAN_N}-update mean's \
                 [{mean_lo:.2}, {mean_hi:.2}] (red)"
            ),
            y_label: "log₁₀ NIS/dof".into(),
            series: nis_series,
            hlines: vec![
                (one_lo.log10(), GREEN),
                (one_hi.log10(), GREEN),
                (mean_lo.log10(), RED),
                (mean_hi.log10(), RED),
            ],
            y_range: Some((-3.0, 2.0)),
        },
    ];
    out.push((
        "mu_nis.png".into(),
        "Adaptive scale factor μ (39)–(55) and the normalised innovation squared".into(),
        render_png(&panels, bands, t, w, h + 40)?,
    ));
    let mut series = vec![line(
        "GPS epochs: fix (high) / no fix (low)".into(),
        GREEN,
        &runs[0].series.gps_fix,
        false,
    )];
    for (i, r) in runs.iter().enumerate() {
        series.push(line(
            format!(
                "estimator {}: GPS aiding normal (high) / outage (low)",
                tag(r, i)
            ),
            colors[i.min(1)],
            &r.series.aiding,
            false,
        ));
        series.push(line(
            format!(
                "mode {}: high-dynamic (high) / low-dynamic (low)",
                tag(r, i)
            ),
            if i == 0 { PURPLE } else { RED },
            &r.series.mode,
            false,
        ));
    }
    out.push((
        "gps.png".into(),
        "GPS status, the estimator's aiding state and its dynamic mode".into(),
        render_png(
            &[Panel {
                title: "GPS and mode".into(),
                y_label: "".into(),
                series,
                y_range: Some((-0.2, 3.6)),
                ..Default::default()
            }],
            bands,
            t,
            w,
            h + 40,
        )?,
    ));
    Ok(out)
}

fn base64(data: &[u8]) -> String {
    const T: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(data.len().div_ceil(3) * 4);
    for c in data.chunks(3) {
        let b = [c[0], *c.get(1).unwrap_or(&0), *c.get(2).unwrap_or(&0)];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        for (i, shift) in [18, 12, 6, 0].into_iter().enumerate() {
            if i <= c.len() {
                out.push(T[((n >> shift) & 63) as usize] as char);
            } else {
                out.push('=');
            }
        }
    }
    out
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn cells(w: &Option<WindowStats>) -> String {
    match w {
        Some(w) => format!(
            "<td>{:.3}</td><td>{:.3}</td><td>{:.3}</td><td>{:.2}</td><td>{:.2}</td><td>{:.2}</td><td>{}</td>",
            w.roll_rms_deg,
            w.pitch_rms_deg,
            w.yaw_rms_deg,
            w.roll_max_deg,
            w.pitch_max_deg,
            w.yaw_max_deg,
            w.samples
        ),
        None => "<td colspan=7 class=na>no samples with a reference</td>".into(),
    }
}

fn html(runs: &[RunReport], figures: &[(String, String, Vec<u8>)]) -> String {
    let mut h = String::new();
    let title = if runs.len() > 1 {
        format!("{} vs {}", runs[0].estimator, runs[1].estimator)
    } else {
        format!("{} on {}", runs[0].estimator, runs[0].vehicle)
    };
    let _ = write!(
        h,
        "<!doctype html><html><head><meta charset=utf-8><title>spinatt report: {}</title>\
<style>body{{font-family:DejaVu Sans,Helvetica,Arial,sans-serif;margin:24px;max-width:1260px;color:#222}}\
table{{border-collapse:collapse;margin:8px 0 18px}}td,th{{border:1px solid #ccc;padding:3px 8px;text-align:right}}\
th{{background:#f0f0f0}}td.l,th.l{{text-align:left}}td.na{{color:#888;text-align:center}}\
.runs{{display:flex;gap:24px}}.run{{flex:1}}figure{{margin:14px 0}}figcaption{{color:#555;font-size:90%}}\
img{{max-width:100%;border:1px solid #ddd}}pre{{background:#f7f7f7;padding:6px}}.warn{{color:#b00}}</style></head><body>",
        esc(&title)
    );
    let _ = write!(h, "<h1>Attitude estimation report: {}</h1>", esc(&title));
    h.push_str("<div class=runs>");
    for (i, r) in runs.iter().enumerate() {
        let _ = write!(
            h,
            "<div class=run><h2>{}{}</h2><table>\
<tr><th class=l>recording</th><td class=l>{}</td></tr>\
<tr><th class=l>vehicle</th><td class=l>{}</td></tr>\
<tr><th class=l>estimator</th><td class=l>{}</td></tr>\
<tr><th class=l>source</th><td class=l>{}</td></tr>\
<tr><th class=l>file</th><td class=l{}>{}</td></tr>\
<tr><th class=l>duration</th><td class=l>{:.2} s, {} states</td></tr>\
<tr><th class=l>NIS</th><td class=l>mean NIS/dof {:.2} (1 when consistent), {:.1} % of updates inside the χ²(dof) 95 % bounds</td></tr>\
<tr><th class=l>μ</th><td class=l>min {:.3}, mean {:.3}, below 1 in {:.1} % of updates</td></tr>\
</table><p>Windows (s from the recording start):</p><pre>{}</pre></div>",
            if runs.len() > 1 {
                format!("Run {}: ", ["A", "B"][i.min(1)])
            } else {
                String::new()
            },
            esc(&r.estimator),
            esc(&r.path),
            esc(&r.vehicle),
            esc(&r.estimator),
            esc(&r.source),
            if r.file_state != "closed cleanly" {
                " style='color:#b00'"
            } else {
                ""
            },
            esc(&r.file_state),
            r.duration_s,
            r.states,
            r.nis.mean,
            100.0 * r.nis.inside_95,
            r.mu.min,
            r.mu.mean,
            100.0 * r.mu.below_one,
            esc(&crate::review::format_windows(&r.windows))
        );
    }
    h.push_str("</div>");
    h.push_str("<h2>Error against the reference (the shape of the paper's Tables 2 and 3)</h2>");
    if !runs.iter().any(|r| r.has_reference) {
        h.push_str("<p class=warn>The recording holds no reference attitude: no errors.</p>");
    }
    h.push_str(
        "<table><tr><th class=l>run</th><th class=l>window</th><th class=l>span (s)</th>\
<th>roll RMS °</th><th>pitch RMS °</th><th>yaw RMS °</th><th>roll max °</th><th>pitch max °</th><th>yaw max °</th><th>samples</th></tr>",
    );
    for (i, r) in runs.iter().enumerate() {
        for row in &r.table {
            let span = match (row.from_s, row.to_s) {
                (Some(a), Some(b)) => format!("{a:.2} – {b:.2}"),
                _ => String::new(),
            };
            let _ = write!(
                h,
                "<tr><td class=l>{}</td><td class=l>{}</td><td class=l>{}</td>{}</tr>",
                if runs.len() > 1 {
                    format!("{} {}", ["A", "B"][i.min(1)], esc(&r.estimator))
                } else {
                    esc(&r.estimator)
                },
                esc(&row.name),
                span,
                cells(&row.stats)
            );
        }
    }
    h.push_str("</table>");
    if runs.iter().any(|r| !r.outages.is_empty()) {
        h.push_str(
            "<h2>GPS outages: error growth and the jump when GPS returns</h2><table>\
<tr><th class=l>run</th><th class=l>window</th><th>duration s</th><th class=l>error at start r/p/y °</th>\
<th class=l>error at end r/p/y °</th><th class=l>growth r/p/y °/s</th><th class=l>max |error| r/p/y °</th>\
<th class=l>jump within 3 s of return r/p/y °</th></tr>",
        );
        let f3 =
            |v: [f64; 3], p: usize| format!("{:.p$} / {:.p$} / {:.p$}", v[0], v[1], v[2], p = p);
        for (i, r) in runs.iter().enumerate() {
            for o in &r.outages {
                let _ = write!(
                    h,
                    "<tr><td class=l>{}</td><td class=l>#{} {} ({:.2} – {:.2} s)</td><td>{:.2}</td>\
<td class=l>{}</td><td class=l>{}</td><td class=l>{}</td><td class=l>{}</td><td class=l>{}</td></tr>",
                    if runs.len() > 1 {
                        format!("{} {}", ["A", "B"][i.min(1)], esc(&r.estimator))
                    } else {
                        esc(&r.estimator)
                    },
                    o.id,
                    esc(&o.label),
                    o.start_s,
                    o.end_s,
                    o.duration_s,
                    f3(o.error_start_deg, 3),
                    f3(o.error_end_deg, 3),
                    f3(o.growth_deg_s, 4),
                    f3(o.max_abs_error_deg, 3),
                    f3(o.jump_after_return_deg, 3)
                );
            }
        }
        h.push_str("</table>");
    }
    for (name, caption, png) in figures {
        let _ = write!(
            h,
            "<figure><img alt='{}' src='data:image/png;base64,{}'><figcaption>{} ({})</figcaption></figure>",
            esc(name),
            base64(png),
            esc(caption),
            esc(name)
        );
    }
    let _ = write!(
        h,
        "<p style='color:#888'>spinatt ground {} — {}</p></body></html>",
        env!("CARGO_PKG_VERSION"),
        shared::time::format_utc(onboard::telemetry::unix_ns() as i64)
    );
    h
}

/// What `ground report` wrote.
#[derive(Debug, Clone, Serialize)]
pub struct ReportOut {
    pub html: PathBuf,
    pub json: PathBuf,
    pub pngs: Vec<PathBuf>,
    pub runs: Vec<RunReport>,
}

/// Writes `DIR/report.html` (plots embedded), `DIR/*.png` and `DIR/report.json`.
pub fn write_report(
    main: (&Loaded, Option<&str>),
    other: Option<(&Loaded, Option<&str>)>,
    dir: &Path,
) -> Result<ReportOut, ReportError> {
    let io = |path: &Path| {
        let path = path.display().to_string();
        move |source| ReportError::Io {
            path: path.clone(),
            source,
        }
    };
    let mut runs = vec![analyse(main.0, main.1)?];
    if let Some((l, v)) = other {
        runs.push(analyse(l, v)?);
    }
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let figures = plots(&runs)?;
    let mut pngs = Vec::new();
    for (name, _, png) in &figures {
        let p = dir.join(name);
        std::fs::write(&p, png).map_err(io(&p))?;
        pngs.push(p);
    }
    let html_path = dir.join("report.html");
    std::fs::write(&html_path, html(&runs, &figures)).map_err(io(&html_path))?;
    let json_path = dir.join("report.json");
    let json = serde_json::to_string_pretty(&runs).unwrap_or_default();
    std::fs::write(&json_path, json).map_err(io(&json_path))?;
    Ok(ReportOut {
        html: html_path,
        json: json_path,
        pngs,
        runs,
    })
}

/// The table as text (what `ground report` prints).
pub fn format_text(runs: &[RunReport]) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<12} {:<28} {:>7} {:>7} {:>7} | {:>7} {:>7} {:>7} | {:>7}",
        "estimator", "window", "roll", "pitch", "yaw", "roll", "pitch", "yaw", "samples"
    );
    let _ = writeln!(
        out,
        "{:<41} {:^23} | {:^23} |",
        "", "RMS error (°)", "max error (°)"
    );
    for r in runs {
        for row in &r.table {
            match &row.stats {
                Some(w) => {
                    let _ = writeln!(
                        out,
                        "{:<12} {:<28} {:>7.3} {:>7.3} {:>7.3} | {:>7.2} {:>7.2} {:>7.2} | {:>7}",
                        r.estimator,
                        row.name,
                        w.roll_rms_deg,
                        w.pitch_rms_deg,
                        w.yaw_rms_deg,
                        w.roll_max_deg,
                        w.pitch_max_deg,
                        w.yaw_max_deg,
                        w.samples
                    );
                }
                None => {
                    let _ = writeln!(out, "{:<12} {:<28} (no reference)", r.estimator, row.name);
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_known_answers() {
        assert_eq!(base64(b""), "");
        assert_eq!(base64(b"f"), "Zg==");
        assert_eq!(base64(b"fo"), "Zm8=");
        assert_eq!(base64(b"foo"), "Zm9v");
        assert_eq!(base64(b"foobar"), "Zm9vYmFy");
    }

    #[test]
    fn chi2_quantiles_match_tables() {
        // χ²(150): 2.5 % 117.98, 97.5 % 185.80.
        assert!((chi2_quantile(150.0, -1.96) - 117.98).abs() < 0.3);
        assert!((chi2_quantile(150.0, 1.96) - 185.80).abs() < 0.3);
        assert!((chi2_quantile(3.0, 1.96) - 9.3484).abs() < 0.1);
    }
}
