//! Estimators compared over many seeds of simulated scenarios: the median (and the worst) of
//! each window's roll/pitch/yaw RMS error, with the consistency of each kind of update — the
//! figures to choose an estimator by, on seeds that were not used to tune it.

use crate::config::EstimatorConfig;
use crate::eval::{EstimatorResult, Scorer, WindowStats};
use crate::source::RowSource;
use crate::source::sim::SimRows;
use serde::Serialize;

#[derive(Debug, thiserror::Error)]
pub enum CompareError {
    #[error(transparent)]
    Source(#[from] crate::source::SourceError),
    #[error(transparent)]
    Build(#[from] crate::BuildError),
    #[error("no seeds: expected FROM-TO with FROM ≤ TO")]
    NoSeeds,
}

/// One window of one estimator over the seeds: median and worst RMS (°), roll/pitch/yaw.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct WindowSummary {
    pub seeds: usize,
    pub median_rms_deg: [f64; 3],
    pub worst_rms_deg: [f64; 3],
}

/// One estimator on one scenario.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub scenario: String,
    pub estimator: String,
    pub whole: WindowSummary,
    /// The GPS-outage window (absent when the scenario has none).
    pub outage: Option<WindowSummary>,
    /// Mean NIS/dof over the seeds, per kind of update.
    pub nis_dof: Vec<(String, f64)>,
}

/// The median (of the middle two for an even count; NaN when empty); sorts `v`.
pub(crate) fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn summarise(stats: &[WindowStats]) -> WindowSummary {
    let pick = |a: usize, s: &WindowStats| match a {
        0 => s.roll_rms_deg,
        1 => s.pitch_rms_deg,
        _ => s.yaw_rms_deg,
    };
    let mut out = WindowSummary {
        seeds: stats.len(),
        ..Default::default()
    };
    for a in 0..3 {
        let mut v: Vec<f64> = stats.iter().map(|s| pick(a, s)).collect();
        out.median_rms_deg[a] = median(&mut v);
        out.worst_rms_deg[a] = v.iter().copied().fold(f64::NAN, f64::max);
    }
    out
}

/// Runs every estimator over one seed of a scenario (one pass, in memory).
pub fn run_seed(
    scenario: &str,
    seed: u64,
    imu_rate_hz: Option<f64>,
    names: &[String],
    cfg: &EstimatorConfig,
) -> Result<Vec<EstimatorResult>, CompareError> {
    let mut rows = SimRows::open(scenario, seed, imu_rate_hz)?;
    let info = rows.info().clone();
    let mut estimators = Vec::new();
    for name in names {
        estimators.push(crate::build_estimator(name, cfg, Default::default())?);
    }
    let mut scorers: Vec<Scorer> = names.iter().map(|_| Scorer::new(&info)).collect();
    while let Some(row) = rows.next_row()? {
        for (est, scorer) in estimators.iter_mut().zip(scorers.iter_mut()) {
            let result = est.step(&row.sample).copied();
            scorer.add(&row, result.as_ref().ok(), 0);
        }
    }
    Ok(estimators
        .iter()
        .zip(&scorers)
        .map(|(e, s)| s.finish(e.as_ref()))
        .collect())
}

/// Every estimator on every scenario over `seeds`, two seeds at a time; `progress` sees each
/// finished (scenario, seed).
pub fn compare(
    scenarios: &[String],
    seeds: std::ops::RangeInclusive<u64>,
    imu_rate_hz: Option<f64>,
    names: &[String],
    cfg: &EstimatorConfig,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<Row>, CompareError> {
    let seeds: Vec<u64> = seeds.collect();
    if seeds.is_empty() {
        return Err(CompareError::NoSeeds);
    }
    let mut out = Vec::new();
    for scenario in scenarios {
        let results: Vec<Result<Vec<EstimatorResult>, CompareError>> = std::thread::scope(|s| {
            let chunks: Vec<&[u64]> = seeds.chunks(seeds.len().div_ceil(2)).collect();
            let handles: Vec<_> = chunks
                .into_iter()
                .map(|chunk| {
                    s.spawn(move || {
                        chunk
                            .iter()
                            .map(|&seed| {
                                let r = run_seed(scenario, seed, imu_rate_hz, names, cfg);
                                progress();
                                r
                            })
                            .collect::<Vec<_>>()
                    })
                })
                .collect();
            handles
                .into_iter()
                .flat_map(|h| h.join().unwrap_or_default())
                .collect()
        });
        let results: Vec<Vec<EstimatorResult>> = results.into_iter().collect::<Result<_, _>>()?;
        for (k, name) in names.iter().enumerate() {
            let whole: Vec<WindowStats> =
                results.iter().filter_map(|r| r[k].windows.whole).collect();
            let outage: Vec<WindowStats> = results
                .iter()
                .filter_map(|r| r[k].windows.gps_outage)
                .collect();
            let mut kinds: Vec<(String, f64, usize)> = Vec::new();
            for r in &results {
                for u in r[k].consistency.iter().flat_map(|c| c.updates.iter()) {
                    match kinds.iter_mut().find(|(n, _, _)| n == u.kind) {
                        Some(e) => {
                            e.1 += u.mean_nis_dof;
                            e.2 += 1;
                        }
                        None => kinds.push((u.kind.to_string(), u.mean_nis_dof, 1)),
                    }
                }
            }
            out.push(Row {
                scenario: scenario.clone(),
                estimator: name.clone(),
                whole: summarise(&whole),
                outage: (!outage.is_empty()).then(|| summarise(&outage)),
                nis_dof: kinds
                    .into_iter()
                    .map(|(n, sum, c)| (n, sum / c as f64))
                    .collect(),
            });
        }
    }
    Ok(out)
}

/// The table: per scenario and estimator, median (worst) roll/pitch/yaw RMS, whole run and
/// outage, and the mean NIS/dof of each kind of update.
pub fn format_table(rows: &[Row], seeds: &str) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "median over seeds {seeds} of the RMS error, roll/pitch/yaw (°); worst seed in brackets"
    );
    let _ = writeln!(
        out,
        "{:<18} {:<14} {:<38} {:<38} mean NIS/dof",
        "scenario", "estimator", "whole run", "GPS outage"
    );
    let fmt = |w: &WindowSummary| {
        format!(
            "{:.3}/{:.3}/{:.3} ({:.2}/{:.2}/{:.2})",
            w.median_rms_deg[0],
            w.median_rms_deg[1],
            w.median_rms_deg[2],
            w.worst_rms_deg[0],
            w.worst_rms_deg[1],
            w.worst_rms_deg[2]
        )
    };
    for r in rows {
        let nis: Vec<String> = r
            .nis_dof
            .iter()
            .map(|(k, v)| format!("{k} {v:.2}"))
            .collect();
        let _ = writeln!(
            out,
            "{:<18} {:<14} {:<38} {:<38} {}",
            r.scenario,
            r.estimator,
            fmt(&r.whole),
            r.outage.as_ref().map_or("-".into(), fmt),
            nis.join(", ")
        );
    }
    out
}
