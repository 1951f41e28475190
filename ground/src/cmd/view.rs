//! `ground view`: a recording in Rerun with the live layout.

use super::*;
use anyhow::Result;
use ground::review::TimeArg;
use ground::viz::{ViewerTarget, viewer_can_spawn};
use std::path::PathBuf;

#[derive(Debug, clap::Args)]
pub struct Args {
    recording: PathBuf,
    /// Write the Rerun recording here (default: beside the MCAP when no viewer is given).
    #[arg(long)]
    rrd: Option<PathBuf>,
    /// `spawn`, `none` or a rerun+http://HOST:PORT/proxy URL (default: spawn when `rerun` is on
    /// PATH and no --rrd is given).
    #[arg(long)]
    viewer: Option<ViewerTarget>,
    /// Start: seconds from the recording start, or a UTC time (2026-12-14T18:42:40Z).
    #[arg(long)]
    from: Option<TimeArg>,
    /// End: seconds from the recording start, or a UTC time.
    #[arg(long)]
    to: Option<TimeArg>,
    #[command(flatten)]
    web: WebArgs,
}

pub async fn run(a: Args) -> Result<()> {
    let t0 = std::time::Instant::now();
    let l = load(&a.recording)?;
    let web = a.web.start()?;
    let viewer =
        a.viewer
            .clone()
            .unwrap_or(if a.rrd.is_none() && web.is_none() && viewer_can_spawn() {
                ViewerTarget::Spawn
            } else {
                ViewerTarget::None
            });
    let rrd = match (&a.rrd, &viewer) {
        (Some(p), _) => Some(p.clone()),
        (None, ViewerTarget::None) if web.is_none() => {
            Some(ground::review::default_rrd(&a.recording))
        }
        (None, _) => None,
    };
    let load_s = t0.elapsed().as_secs_f64();
    let opts = ground::review::ViewOptions {
        rrd: rrd.clone(),
        viewer,
        from: a.from,
        to: a.to,
        progress: true,
        web: web.clone(),
    };
    let s = ground::review::view(&l, &opts)?;
    eprintln!(
        "{}: {} states, {} references, {} events, {} windows ({}) in {:.2} s (reading {:.2} s)",
        a.recording.display(),
        s.states,
        s.references,
        s.events,
        s.windows,
        ground::review::file_state(&l),
        t0.elapsed().as_secs_f64(),
        load_s
    );
    if let Some(r) = rrd {
        eprintln!("rerun recording {}", r.display());
    }
    linger(web).await;
    Ok(())
}
