//! `ground report`: an HTML report with plots and the error table.

use super::*;
use anyhow::Result;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct Args {
    recording: PathBuf,
    /// Output directory (report.html, report.json, the PNGs).
    #[arg(long)]
    out: PathBuf,
    /// A second recording to put side by side (e.g. the same data with other settings).
    #[arg(long)]
    compare: Option<PathBuf>,
    #[arg(long)]
    vehicle: Option<String>,
    /// The vehicle in the --compare recording.
    #[arg(long)]
    compare_vehicle: Option<String>,
}

pub fn run(a: Args) -> Result<()> {
    let t0 = std::time::Instant::now();
    let main = load(&a.recording)?;
    let other = a.compare.as_deref().map(load).transpose()?;
    let out = ground::report::write_report(
        (&main, a.vehicle.as_deref()),
        other.as_ref().map(|l| (l, a.compare_vehicle.as_deref())),
        &a.out,
    )?;
    print!("{}", ground::report::format_text(&out.runs));
    eprintln!(
        "report {} ({} plots, {}) in {:.2} s",
        out.html.display(),
        out.pngs.len(),
        out.json.display(),
        t0.elapsed().as_secs_f64()
    );
    Ok(())
}
