//! `ground demo`: the whole live test in one process (simulation, onboard session, recorder).

use super::*;
use anyhow::{Context, Result, bail};
use ground::record::{RecordOptions, Recorder, record};
use ground::viz::{ViewerTarget, viewer_can_spawn};
use onboard::calibration::Calibrator;
use onboard::config::EstimatorConfig;
use onboard::telemetry::{RunOptions, run_onboard};
use shared::net::{ZenohArgs, free_loopback_port};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Real time × speed (1 = 100 s).
    #[arg(long, default_value_t = 1.0, value_parser = shared::cli::positive_factor)]
    speed: f64,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// The onboard source (default: `sim:high-dynamic:SEED`); any `onboard run --source`.
    #[arg(long)]
    source: Option<String>,
    /// Run only the first this-many seconds of the scenario.
    #[arg(long, value_parser = shared::cli::positive_seconds)]
    max_seconds: Option<f64>,
    #[arg(long, default_value = onboard::DEFAULT_ESTIMATOR)]
    estimator: String,
    /// Where the recordings go.
    #[arg(long, default_value = "recordings")]
    out_dir: PathBuf,
    /// `spawn`, `none` or a rerun+http URL; default: spawn when `rerun` is on PATH, there
    /// is a display and no --web.
    #[arg(long)]
    viewer: Option<ViewerTarget>,
    #[command(flatten)]
    web: WebArgs,
    #[command(flatten)]
    foxglove: FoxgloveArgs,
}

pub async fn run(a: Args) -> Result<()> {
    if !(a.speed > 0.0 && a.speed.is_finite()) {
        bail!("--speed must be a positive number");
    }
    let port = free_loopback_port().context("finding a free loopback port")?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let ground_args = ZenohArgs::listening_on(&endpoint);
    let onboard_args = ZenohArgs::connecting_to(&endpoint);
    let ground_session = zenoh::open(ground_args.to_config()?)
        .await
        .map_err(|e| anyhow::anyhow!("zenoh (ground): {e}"))?;
    let onboard_session = zenoh::open(onboard_args.to_config()?)
        .await
        .map_err(|e| anyhow::anyhow!("zenoh (onboard): {e}"))?;
    let tag = time_tag();
    let mcap = a.out_dir.join(format!("demo-{tag}.mcap"));
    let rrd = a.out_dir.join(format!("demo-{tag}.rrd"));
    let web = a.web.start()?;
    let foxglove = a.foxglove.start().await?;
    let viewer = a
        .viewer
        .clone()
        .unwrap_or(if web.is_none() && viewer_can_spawn() {
            ViewerTarget::Spawn
        } else {
            ViewerTarget::None
        });
    let vehicle = "demo".to_string();
    let opts = RecordOptions {
        prefix: ground_args.prefix.clone(),
        vehicle: Some(vehicle.clone()),
        mcap: mcap.clone(),
        rrd: Some(rrd.clone()),
        viewer,
        status: true,
        // A new file name each time (the time tag).
        force: false,
        terminal_marks: false,
        web: web.clone(),
        foxglove: foxglove.clone(),
    };
    let source = a
        .source
        .clone()
        .unwrap_or_else(|| format!("sim:high-dynamic:{}", a.seed));
    let spec = onboard::source::spec::parse(&source)?;
    let recorder = Recorder::new(&opts)?;
    eprintln!(
        "demo: {source} at {}× real time over {endpoint}; recording {}",
        a.speed,
        mcap.display()
    );
    let (done_tx, done_rx) = tokio::sync::oneshot::channel::<()>();
    let rec_opts = opts.clone();
    let recorder_task = tokio::spawn(async move {
        let stop = async move {
            tokio::select! { _ = done_rx => {}, _ = shutdown_signal() => {} }
        };
        record(&ground_session, &rec_opts, recorder, stop).await
    });
    // Let the subscriber declarations reach the onboard session.
    tokio::time::sleep(std::time::Duration::from_millis(500)).await;
    let run = RunOptions {
        run_id: shared::keys::new_run_id(onboard::telemetry::unix_ns()),
        sources: vec![spec],
        imu_rate_hz: None,
        max_seconds: a.max_seconds,
        vehicle,
        estimator: a.estimator.clone(),
        cfg: EstimatorConfig::default(),
        calibrator: Calibrator::default(),
        speed: Some(a.speed),
        imu_decimation: 1,
        state_decimation: 1,
        queue: 65_536,
        link: Default::default(),
        black_box: None,
    };
    let stop = Arc::new(AtomicBool::new(false));
    let summary = run_onboard(&onboard_session, &opts.prefix, run, stop).await?;
    tokio::time::sleep(std::time::Duration::from_millis(500)).await;
    let _ = done_tx.send(());
    let rsummary = recorder_task.await.context("recorder task")??;
    stop_foxglove(foxglove).await;
    onboard_session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    print_summary(&rsummary, &mcap, Some(&rrd));
    eprintln!(
        "published {:?}, dropped onboard {}",
        summary.published, summary.dropped
    );
    // The paper-style table of what the ground station received: the report of the recording.
    let run = ground::report::analyse(&shared::recording::load(&mcap)?, None)?;
    println!("{source} (as recorded by the ground station)");
    print!(
        "{}",
        ground::report::format_text(std::slice::from_ref(&run))
    );
    linger(web).await;
    Ok(())
}
