//! `ground`: the ground station. Live recording and review arrive with the telemetry issues;
//! this binary already reads the CSV format that `onboard` writes.
use anyhow::Result;
use clap::Parser;

/// Ground station for the onboard attitude estimator.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {}

fn main() -> Result<()> {
    let _cli = Cli::parse();
    println!("ground: live telemetry and recording are not built yet; see `onboard --help`");
    Ok(())
}
