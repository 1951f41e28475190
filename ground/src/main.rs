//! `ground`: the ground station — a dispatch to `cmd/*`.

mod cmd;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

/// Ground station for the onboard attitude estimator.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The whole live test in one process: the high-dynamic simulation published by an onboard
    /// session, recorded by a ground session over loopback TCP, to MCAP and .rrd.
    Demo(cmd::demo::Args),
    /// Record telemetry to MCAP (and Rerun) until Ctrl-C / SIGTERM.
    Record(cmd::record::Args),
    /// A zenoh router (to join vehicles and ground stations across networks).
    Router(cmd::router::Args),
    /// What a recording holds: duration, vehicles, channels, windows, estimator, file state.
    Info(cmd::info::Args),
    /// Open a recording in Rerun (viewer and/or .rrd) with the live station's layout.
    View(cmd::view::Args),
    /// List, add, remove or re-derive the annotated windows stored in a recording.
    Annotate(cmd::annotate::Args),
    /// An HTML report with plots and the paper-style error table (optionally two runs).
    Report(cmd::report::Args),
    /// Publish a recording back onto zenoh with its original timing.
    Replay(cmd::replay::Args),
    /// Write a CA, the router's certificate, credentials and the zenoh configurations of a
    /// secured link (router, vehicles, ground, viewer).
    Certs(cmd::certs::Args),
    /// Fill what the link lost in a recording from onboard black box files (`onboard run
    /// --log`): nothing duplicated, the link-loss windows they fill say "backfilled".
    Merge(cmd::merge::Args),
    /// Mark a window in a live run: sent to the running recorder, which writes it into the
    /// recording and shows it in the viewer at once.
    Mark(cmd::mark::Args),
    /// Read or change a running vehicle's estimator parameters (list, get KEY, set KEY VALUE):
    /// applied between two steps, answered with the value in force, recorded with who set it.
    Param(cmd::param::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let runtime = match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
    {
        Ok(r) => r,
        Err(e) => {
            eprintln!("Error: cannot start the async runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    let result = runtime.block_on(async {
        match cli.command {
            Command::Demo(a) => cmd::demo::run(a).await,
            Command::Record(a) => cmd::record::run(a).await,
            Command::Router(a) => cmd::router::run(a).await,
            Command::Info(a) => cmd::info::run(a),
            Command::View(a) => cmd::view::run(a).await,
            Command::Annotate(a) => cmd::annotate::run(a),
            Command::Report(a) => cmd::report::run(a),
            Command::Replay(a) => cmd::replay::run(a).await,
            Command::Certs(a) => cmd::certs::run(a),
            Command::Merge(a) => cmd::merge::run(a),
            Command::Mark(a) => cmd::mark::run(a).await,
            Command::Param(a) => cmd::param::run(a).await,
        }
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("Error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
