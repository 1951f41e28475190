//! `ground merge`: fill what the link lost from onboard black boxes.

use anyhow::Result;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The ground recording.
    recording: PathBuf,
    /// The onboard's black box files of the same runs (any order; rotated parts too).
    #[arg(required = true)]
    black_boxes: Vec<PathBuf>,
    #[arg(long)]
    out: PathBuf,
    /// Replace --out if it exists.
    #[arg(long)]
    force: bool,
    /// One JSON object on stdout.
    #[arg(long)]
    json: bool,
}

pub fn run(a: Args) -> Result<()> {
    let s = ground::merge::merge(&a.recording, &a.black_boxes, &a.out, a.force)?;
    for d in &s.damages {
        eprintln!("damaged input (its intact chunks were read): {d}");
    }
    let filled: u64 = s.backfilled.values().flat_map(|t| t.values()).sum();
    eprintln!(
        "merged {}: {} recorded + {} backfilled ({} already recorded); {} link-loss windows backfilled",
        s.out, s.recorded, filled, s.duplicates, s.windows_backfilled
    );
    for (run, topics) in &s.backfilled {
        eprintln!("  {run}: {topics:?}");
    }
    if a.json {
        println!("{}", serde_json::to_string(&s)?);
    }
    Ok(())
}
