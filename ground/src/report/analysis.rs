//! What a recording says: the error table, NIS and μ statistics, the series the plots draw.

use super::ReportError;
use crate::plot::{Band, LINK_SHADE, OUTAGE_SHADE, USER_SHADE};
use crate::review::{TimeBase, file_state, windows};
use onboard::csvio::RefFrame;
use onboard::eval::{Accumulator, WindowStats, attitude_errors};
use onboard::math::Quat;
use serde::Serialize;
use shared::messages::{AnnotationKind, GpsAiding, Mode};
use shared::recording::Loaded;
use std::collections::HashMap;

/// Updates in the moving mean of NIS per degree of freedom.
pub const NIS_MEAN_N: usize = 50;

pub use shared::stats::chi2_quantile;

/// An update's NIS per degree of freedom and its dof (recordings made before updates carried
/// their dof were all 3-dimensional).
pub(super) fn nis_per_dof(m: &shared::messages::StateMsg) -> (f64, u32) {
    if m.dof > 0 {
        (m.nis_dof, m.dof)
    } else {
        (m.nis / 3.0, 3)
    }
}

/// The NIS per dof and dof of each update a state reports: the step's earlier ones (when it
/// made more than one), then its last; neither a rejected measurement nor the RBF's
/// correction.
pub(super) fn updates_nis(m: &shared::messages::StateMsg) -> impl Iterator<Item = (f64, u32)> + '_ {
    let counted = |kind: &str| !matches!(kind, "" | "none" | "rejected" | "rbf-correction");
    let earlier = m
        .earlier_updates
        .iter()
        .filter(move |u| counted(&u.measurement) && u.dof > 0)
        .map(|u| (u.nis_dof, u.dof));
    let last = counted(&m.measurement).then(|| nis_per_dof(m));
    earlier.chain(last).filter(|(x, _)| x.is_finite())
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
    pub(super) series: RunSeries,
}

/// Time series for the plots (s from the recording start, °).
#[derive(Debug, Clone, Default)]
pub(super) struct RunSeries {
    pub(super) est: [Vec<(f64, f64)>; 3],
    pub(super) reference: [Vec<(f64, f64)>; 3],
    pub(super) error: [Vec<(f64, f64)>; 3],
    pub(super) residual: [Vec<(f64, f64)>; 3],
    pub(super) mu: Vec<(f64, f64)>,
    pub(super) nis: Vec<(f64, f64)>,
    pub(super) nis_mean: Vec<(f64, f64)>,
    /// 1.96 σ of roll, pitch, yaw, ° (absent in recordings made before states carried σ).
    pub(super) sigma: [Vec<(f64, f64)>; 3],
    pub(super) gps_fix: Vec<(f64, f64)>,
    pub(super) aiding: Vec<(f64, f64)>,
    pub(super) mode: Vec<(f64, f64)>,
    pub(super) bands: Vec<Band>,
    pub(super) t_end: f64,
}

pub(super) fn q(a: [f64; 4]) -> Quat {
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
        for (i, b) in m.band_95_deg().into_iter().enumerate() {
            if let Some(b) = b {
                s.sigma[i].push((t, b));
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
            for (x, dof) in updates_nis(m) {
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
