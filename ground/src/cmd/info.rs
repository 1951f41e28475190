//! `ground info`: what a recording holds.

use anyhow::Result;
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct Args {
    recording: PathBuf,
    /// One JSON object on stdout.
    #[arg(long)]
    json: bool,
    /// Also print each vehicle's estimator configuration.
    #[arg(long)]
    config: bool,
}

pub fn run(a: Args) -> Result<()> {
    let l = shared::recording::load(&a.recording)?;
    let info = ground::review::info(&l);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&info)?);
    } else {
        print!("{}", ground::review::format_info(&info, &l, a.config));
    }
    Ok(())
}
