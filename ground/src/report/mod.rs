//! `ground report`: a self-contained HTML report (PNG plots embedded, also written beside it)
//! and `report.json`, from one recording or two side by side.
//!
//! The table has the shape of the paper's Tables 2 and 3: roll/pitch/yaw RMS and max error
//! against the reference over the whole run, while GPS was normal, during GPS outages, and for
//! each annotated GPS-outage window. "GPS normal/outage" follow the last GPS epoch at or before
//! each state (the rule of `onboard eval`, so the figures agree with it); each outage window is
//! `[start, end)` of its annotation.

mod analysis;
mod html;
mod plots;

pub use analysis::*;
use html::html;
use plots::plots;

use crate::plot::PlotError;
use serde::Serialize;
use shared::recording::Loaded;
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
