//! The report's figures (PNG).

use super::ReportError;
use super::analysis::*;
use crate::plot::{BLUE, GREEN, GREY, ORANGE, PURPLE, Panel, RED, Series, render_png};

pub(super) const AXES: [&str; 3] = ["roll", "pitch", "yaw"];

/// (time s, value) pairs.
type Points = Vec<(f64, f64)>;

/// Removes the ±180° jumps of an angle series.
pub(super) fn unwrap_deg(points: &[(f64, f64)]) -> Vec<(f64, f64)> {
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
pub(super) fn rate_deg_s(unwrapped: &[(f64, f64)], baseline_s: f64) -> Vec<(f64, f64)> {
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
pub(super) fn attitude_view(axis: usize, points: &[(f64, f64)], spinning: bool) -> Vec<(f64, f64)> {
    match axis {
        0 if spinning => rate_deg_s(&unwrap_deg(points), 0.1),
        2 => unwrap_deg(points),
        _ => points.to_vec(),
    }
}

pub(super) fn line(
    name: String,
    color: crate::plot::RGBColor,
    points: &[(f64, f64)],
    thin: bool,
) -> Series {
    Series {
        name,
        color,
        points: points.to_vec(),
        thin,
    }
}

/// The plots: (file name, caption, PNG).
pub(super) fn plots(runs: &[RunReport]) -> Result<Vec<(String, String, Vec<u8>)>, ReportError> {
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
