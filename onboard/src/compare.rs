//! Estimators compared over many seeds of simulated scenarios: the median (and the worst) of
//! each window's roll/pitch/yaw RMS error, with the consistency of each kind of update — the
//! figures to choose an estimator by, on seeds that were not used to tune it — and each
//! estimator paired seed by seed with the first one (the baseline): the median of the per-seed
//! RMS ratio, on how many seeds it is better and worse, and whether that split is more than
//! chance (a sign test). Medians of heavy-tailed per-seed errors taken apart can differ by a
//! fifth where the two estimators are better on as many seeds each.

use crate::EstimatorSetup;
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
    /// Seed by seed against the baseline (absent for the baseline itself).
    pub paired: Option<Paired>,
}

/// A seed counts as better or worse than the baseline's when its RMS differs by more than
/// this share of the baseline's (a hundredth of a degree in a degree); else as a tie.
pub const PAIRED_TIE_SHARE: f64 = 0.01;

/// A split of better and worse seeds whose sign-test p is under this is marked as more than
/// chance.
pub const PAIRED_SIGNIFICANCE: f64 = 0.05;

/// One axis of one window, estimator against baseline over the seeds both have it on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PairedAxis {
    /// The median over seeds of RMS / baseline's RMS (NaN without seeds).
    pub median_ratio: f64,
    /// Seeds on which the RMS is lower than the baseline's by more than `PAIRED_TIE_SHARE`…
    pub better: usize,
    /// …higher by more than that…
    pub worse: usize,
    /// …or within it.
    pub ties: usize,
    /// The two-sided sign test's p of that split (ties left out; 1 when all tie).
    pub sign_test_p: f64,
}

/// Roll/pitch/yaw of the whole run and of the outage, against `baseline`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Paired {
    pub baseline: String,
    pub whole: [PairedAxis; 3],
    pub outage: Option<[PairedAxis; 3]>,
}

/// The exact two-sided sign test: the probability, with better and worse equally likely on
/// each seed, of a split at least as uneven as `better`–`worse`.
pub fn sign_test_p(better: usize, worse: usize) -> f64 {
    let n = better + worse;
    let k = better.min(worse);
    // Σ_{i ≤ k} C(n, i) / 2ⁿ, the terms in logarithms (no underflow for long runs).
    let ln_half_n = n as f64 * 0.5f64.ln();
    let mut ln_c = 0.0;
    let mut tail = 0.0;
    for i in 0..=k {
        if i > 0 {
            ln_c += ((n - i + 1) as f64).ln() - (i as f64).ln();
        }
        tail += (ln_c + ln_half_n).exp();
    }
    (2.0 * tail).min(1.0)
}

/// One axis: `pairs` of (estimator's, baseline's) RMS, one per seed.
fn paired_axis(pairs: &[(f64, f64)]) -> PairedAxis {
    let (mut better, mut worse, mut ties) = (0, 0, 0);
    let mut ratios = Vec::with_capacity(pairs.len());
    for &(est, base) in pairs {
        let margin = PAIRED_TIE_SHARE * base.abs();
        if est < base - margin {
            better += 1;
        } else if est > base + margin {
            worse += 1;
        } else {
            ties += 1;
        }
        if base > 0.0 {
            ratios.push(est / base);
        }
    }
    PairedAxis {
        median_ratio: median(&mut ratios),
        better,
        worse,
        ties,
        sign_test_p: sign_test_p(better, worse),
    }
}

fn pick_axis(a: usize, s: &WindowStats) -> f64 {
    match a {
        0 => s.roll_rms_deg,
        1 => s.pitch_rms_deg,
        _ => s.yaw_rms_deg,
    }
}

/// Seed by seed, `est` against `base` (the seeds on which both have the window).
fn paired_window(
    est: &[Option<WindowStats>],
    base: &[Option<WindowStats>],
) -> Option<[PairedAxis; 3]> {
    let both: Vec<(WindowStats, WindowStats)> = est
        .iter()
        .zip(base)
        .filter_map(|(e, b)| Some(((*e)?, (*b)?)))
        .collect();
    if both.is_empty() {
        return None;
    }
    Some(std::array::from_fn(|a| {
        let pairs: Vec<(f64, f64)> = both
            .iter()
            .map(|(e, b)| (pick_axis(a, e), pick_axis(a, b)))
            .collect();
        paired_axis(&pairs)
    }))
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
    let mut out = WindowSummary {
        seeds: stats.len(),
        ..Default::default()
    };
    for a in 0..3 {
        let mut v: Vec<f64> = stats.iter().map(|s| pick_axis(a, s)).collect();
        out.median_rms_deg[a] = median(&mut v);
        out.worst_rms_deg[a] = v.iter().copied().fold(f64::NAN, f64::max);
    }
    out
}

/// Runs every estimator over one seed of a scenario (one pass, in memory); each result is
/// named by its setup's label.
pub fn run_seed(
    scenario: &str,
    seed: u64,
    imu_rate_hz: Option<f64>,
    setups: &[EstimatorSetup],
) -> Result<Vec<EstimatorResult>, CompareError> {
    let mut rows = SimRows::open(scenario, seed, imu_rate_hz)?;
    let info = rows.info().clone();
    let mut estimators = Vec::new();
    for e in setups {
        estimators.push(crate::build_estimator(&e.name, &e.cfg, Default::default())?);
    }
    let mut scorers: Vec<Scorer> = setups.iter().map(|_| Scorer::new(&info)).collect();
    while let Some(row) = rows.next_row()? {
        for (est, scorer) in estimators.iter_mut().zip(scorers.iter_mut()) {
            let result = est.step(&row.sample).copied();
            scorer.add(&row, result.as_ref().ok(), 0);
        }
    }
    Ok(estimators
        .iter()
        .zip(&scorers)
        .zip(setups)
        .map(|((e, s), setup)| s.finish(e.as_ref(), &setup.label))
        .collect())
}

/// Every estimator on every scenario over `seeds`, two seeds at a time; `progress` sees each
/// finished (scenario, seed). The first setup is the baseline the others are paired with.
pub fn compare(
    scenarios: &[String],
    seeds: std::ops::RangeInclusive<u64>,
    imu_rate_hz: Option<f64>,
    setups: &[EstimatorSetup],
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
                                let r = run_seed(scenario, seed, imu_rate_hz, setups);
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
        // Each estimator's windows, seed by seed (None where a seed has no such window).
        let per_seed = |k: usize| -> [Vec<Option<WindowStats>>; 2] {
            let windows = results.iter().map(|r| &r[k].windows);
            [
                windows.clone().map(|w| w.whole).collect(),
                windows.map(|w| w.gps_outage).collect(),
            ]
        };
        let [base_whole, base_outage] = per_seed(0);
        for (k, setup) in setups.iter().enumerate() {
            let [whole, outage] = per_seed(k);
            let paired = (k > 0).then(|| Paired {
                baseline: setups[0].label.clone(),
                whole: paired_window(&whole, &base_whole).unwrap_or([paired_axis(&[]); 3]),
                outage: paired_window(&outage, &base_outage),
            });
            let whole: Vec<WindowStats> = whole.into_iter().flatten().collect();
            let outage: Vec<WindowStats> = outage.into_iter().flatten().collect();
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
                estimator: setup.label.clone(),
                whole: summarise(&whole),
                outage: (!outage.is_empty()).then(|| summarise(&outage)),
                nis_dof: kinds
                    .into_iter()
                    .map(|(n, sum, c)| (n, sum / c as f64))
                    .collect(),
                paired,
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
    let ew = rows
        .iter()
        .map(|r| r.estimator.chars().count())
        .max()
        .unwrap_or(0)
        .max(14);
    let _ = writeln!(
        out,
        "median over seeds {seeds} of the RMS error, roll/pitch/yaw (°); worst seed in brackets"
    );
    let _ = writeln!(
        out,
        "{}",
        table_line(
            [
                "scenario",
                "estimator",
                "whole run",
                "GPS outage",
                "mean NIS/dof"
            ],
            ew
        )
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
        let outage = r.outage.as_ref().map_or("-".into(), fmt);
        let cells = [
            &r.scenario,
            &r.estimator,
            &fmt(&r.whole),
            &outage,
            &nis.join(", "),
        ];
        let _ = writeln!(out, "{}", table_line(cells.map(String::as_str), ew));
    }
    let paired: Vec<(&Row, &Paired)> = rows
        .iter()
        .filter_map(|r| r.paired.as_ref().map(|p| (r, p)))
        .collect();
    if let Some((_, first)) = paired.first() {
        let _ = writeln!(
            out,
            "\nseed by seed against {}: median of the RMS ratio, roll/pitch/yaw, and the seeds \
             better–worse (by more than {:.0} %); * where the sign test's p < {}",
            first.baseline,
            PAIRED_TIE_SHARE * 100.0,
            PAIRED_SIGNIFICANCE
        );
        let header = ["scenario", "estimator", "whole run", "GPS outage", ""];
        let _ = writeln!(out, "{}", table_line(header, ew));
        for (r, p) in paired {
            let outage = p.outage.as_ref().map_or("-".into(), format_paired);
            let cells = [&r.scenario, &r.estimator, &format_paired(&p.whole), &outage];
            let [a, b, c, d] = cells.map(String::as_str);
            let _ = writeln!(out, "{}", table_line([a, b, c, d, ""], ew));
        }
    }
    out
}

/// One line of the tables: scenario, estimator, whole run, outage and what follows, in
/// columns (the estimator's `estimator_width` wide).
fn table_line(cells: [&str; 5], estimator_width: usize) -> String {
    let [scenario, estimator, whole, outage, rest] = cells;
    let ew = estimator_width;
    format!("{scenario:<18} {estimator:<ew$} {whole:<38} {outage:<38} {rest}")
        .trim_end()
        .to_string()
}

/// "0.98/1.02/1.00 (11–3*, 7–7, 2–1)".
fn format_paired(axes: &[PairedAxis; 3]) -> String {
    let ratios: Vec<String> = axes
        .iter()
        .map(|a| format!("{:.2}", a.median_ratio))
        .collect();
    let splits: Vec<String> = axes
        .iter()
        .map(|a| {
            let mark = if a.sign_test_p < PAIRED_SIGNIFICANCE {
                "*"
            } else {
                ""
            };
            format!("{}–{}{mark}", a.better, a.worse)
        })
        .collect();
    format!("{} ({})", ratios.join("/"), splits.join(", "))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::EstimatorConfig;

    /// Known answers: Σ_{i ≤ k} C(n, i) / 2ⁿ, doubled.
    #[test]
    fn the_sign_test_gives_the_binomial_tail() {
        assert_eq!(sign_test_p(0, 0), 1.0);
        assert_eq!(sign_test_p(10, 10), 1.0);
        assert!((sign_test_p(5, 0) - 2.0 / 32.0).abs() < 1e-15);
        // 2 (1 + 20 + 190 + 1140 + 4845 + 15504) / 2²⁰.
        let p = 2.0 * 21_700.0 / 1_048_576.0;
        assert!((sign_test_p(15, 5) - p).abs() < 1e-12);
        assert_eq!(sign_test_p(3, 12), sign_test_p(12, 3));
        // 2 · 2⁻¹⁰⁰⁰: a long run's tail does not underflow to 0 before the sum.
        assert!((sign_test_p(1000, 0) - 2f64.powi(-999)).abs() < 1e-310);
        assert!(sign_test_p(14, 6) > PAIRED_SIGNIFICANCE);
    }

    /// Within 1 % of the baseline is a tie; the ratio's median is the per-seed one, not the
    /// ratio of the medians.
    #[test]
    fn pairs_split_into_better_worse_and_ties() {
        let pairs = [(0.5, 1.0), (2.0, 1.0), (1.005, 1.0), (0.9, 1.0), (3.0, 2.0)];
        let a = paired_axis(&pairs);
        assert_eq!((a.better, a.worse, a.ties), (2, 2, 1));
        // Ratios 0.5, 2, 1.005, 0.9, 1.5: median 1.005.
        assert!((a.median_ratio - 1.005).abs() < 1e-12);
        assert_eq!(a.sign_test_p, 1.0);
        let none = paired_axis(&[]);
        assert!(none.median_ratio.is_nan());
        assert_eq!((none.better, none.worse, none.ties), (0, 0, 0));
    }

    /// A seed missing a window in either estimator is left out of that window's pairs.
    #[test]
    fn only_seeds_both_have_are_paired() {
        let w = |r: f64| {
            Some(WindowStats {
                roll_rms_deg: r,
                pitch_rms_deg: r,
                yaw_rms_deg: 2.0 * r,
                ..Default::default()
            })
        };
        let est = [w(0.5), None, w(0.5), w(0.5)];
        let base = [w(1.0), w(1.0), None, w(1.0)];
        let p = paired_window(&est, &base).expect("two seeds in common");
        assert!(p.iter().all(|a| (a.better, a.worse, a.ties) == (2, 0, 0)));
        assert!(p.iter().all(|a| (a.median_ratio - 0.5).abs() < 1e-12));
        assert_eq!(paired_window(&[None, w(1.0)], &[w(1.0), None]), None);
    }

    fn setup(label: &str, name: &str, cfg: EstimatorConfig) -> EstimatorSetup {
        EstimatorSetup {
            label: label.into(),
            name: name.into(),
            cfg,
        }
    }

    /// An estimator paired with itself ties on every seed, and the baseline has no pairing.
    #[test]
    fn an_estimator_against_itself_ties_everywhere() {
        let setups = [
            setup("ukf", "ukf", EstimatorConfig::default()),
            setup("ukf#2", "ukf", EstimatorConfig::default()),
        ];
        let rows = compare(&["high-dynamic".to_string()], 1..=2, None, &setups, &|| {})
            .expect("two seeds");
        assert!(rows[0].paired.is_none());
        assert_eq!(rows[1].estimator, "ukf#2");
        let p = rows[1].paired.as_ref().expect("paired with the first");
        assert_eq!(p.baseline, "ukf");
        for axes in [Some(p.whole), p.outage] {
            let axes = axes.expect("the high-dynamic run has an outage");
            for a in axes {
                assert_eq!((a.better, a.worse, a.ties), (0, 0, 2));
                assert_eq!(a.median_ratio, 1.0);
                assert_eq!(a.sign_test_p, 1.0);
            }
        }
        let table = format_table(&rows, "1–2");
        assert!(table.contains("seed by seed against ukf"), "{table}");
        assert!(table.contains("1.00/1.00/1.00 (0–0, 0–0, 0–0)"), "{table}");
    }

    /// Two settings of one estimator: the GPS course off against the default on the spinning
    /// run, whose yaw the course corrects — each setup runs with its own configuration.
    #[test]
    fn settings_of_one_estimator_run_with_their_own_configurations() {
        let mut off = EstimatorConfig::default();
        off.course.enabled = false;
        let setups = [
            setup("ukf", "ukf", EstimatorConfig::default()),
            setup("ukf:no-course", "ukf", off),
        ];
        let rows = compare(&["high-dynamic".to_string()], 1..=2, None, &setups, &|| {})
            .expect("two seeds");
        let p = rows[1].paired.as_ref().expect("paired");
        assert!(p.whole[2].ties < 2, "the course changed no yaw: {p:?}");
        assert_eq!(rows[1].estimator, "ukf:no-course");
    }
}
