//! `ground`: the ground station.

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use ground::record::{RecordOptions, Recorder, record};
use ground::review::TimeArg;
use ground::viz::{ViewerTarget, viewer_can_spawn};
use onboard::calibration::Calibrator;
use onboard::config::EstimatorConfig;
use onboard::telemetry::{RunOptions, run_onboard};
use shared::net::{ZenohArgs, free_loopback_port};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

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
    Demo(DemoArgs),
    /// Record telemetry to MCAP (and Rerun) until Ctrl-C / SIGTERM.
    Record(RecordArgs),
    /// A zenoh router (to join vehicles and ground stations across networks).
    Router(RouterArgs),
    /// What a recording holds: duration, vehicles, channels, windows, estimator, file state.
    Info(InfoArgs),
    /// Open a recording in Rerun (viewer and/or .rrd) with the live station's layout.
    View(ViewArgs),
    /// List, add, remove or re-derive the annotated windows stored in a recording.
    Annotate(AnnotateArgs),
    /// An HTML report with plots and the paper-style error table (optionally two runs).
    Report(ReportArgs),
    /// Publish a recording back onto zenoh with its original timing.
    Replay(ReplayArgs),
    /// Write a CA, the router's certificate, credentials and the zenoh configurations of a
    /// secured link (router, vehicles, ground, viewer).
    Certs(CertsArgs),
    /// Fill what the link lost in a recording from onboard black box files (`onboard run
    /// --log`): nothing duplicated, the link-loss windows they fill say "backfilled".
    Merge(MergeArgs),
    /// Mark a window in a live run: sent to the running recorder, which writes it into the
    /// recording and shows it in the viewer at once.
    Mark(MarkArgs),
}

#[derive(Debug, Args)]
struct MarkArgs {
    /// The vehicle id.
    #[arg(default_value = "car1")]
    vehicle: String,
    #[arg(long)]
    label: String,
    /// Start: now, seconds from now (-30: half a minute ago), or a UTC time.
    #[arg(long, default_value = "now", allow_hyphen_values = true)]
    from: ground::mark::MarkTime,
    /// End (default: the start).
    #[arg(long, allow_hyphen_values = true)]
    to: Option<ground::mark::MarkTime>,
    #[arg(long, default_value = "")]
    note: String,
    #[command(flatten)]
    zenoh: shared::net::ZenohArgs,
}

#[derive(Debug, Args)]
struct MergeArgs {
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

#[derive(Debug, Args)]
struct CertsArgs {
    /// The directory to write to.
    #[arg(long)]
    out: PathBuf,
    /// A name or address the router is reached by (repeatable; the first is what clients
    /// connect to).
    #[arg(long = "host", required = true)]
    hosts: Vec<String>,
    /// A vehicle id (repeatable): each gets its own credentials and may publish only under
    /// its own keys.
    #[arg(long = "vehicle", default_value = "car1")]
    vehicles: Vec<String>,
    #[arg(long, default_value = shared::keys::DEFAULT_PREFIX)]
    prefix: String,
    #[arg(long, default_value_t = 7447)]
    port: u16,
    /// Replace files already in --out.
    #[arg(long)]
    force: bool,
}

#[derive(Debug, Args)]
struct InfoArgs {
    recording: PathBuf,
    /// One JSON object on stdout.
    #[arg(long)]
    json: bool,
    /// Also print each vehicle's estimator configuration.
    #[arg(long)]
    config: bool,
}

#[derive(Debug, Args)]
struct ViewArgs {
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
}

#[derive(Debug, Args)]
struct AnnotateArgs {
    recording: PathBuf,
    /// Rewrite a damaged recording (cut off, or with an unreadable chunk) keeping every
    /// readable chunk; the original is kept as FILE.bak and the damage stays in the metadata.
    #[arg(long)]
    repair: bool,
    #[command(subcommand)]
    action: AnnotateAction,
}

#[derive(Debug, Subcommand)]
enum AnnotateAction {
    /// The windows, sorted by start.
    List {
        #[arg(long)]
        json: bool,
    },
    #[command(flatten)]
    Edit(ground::annotate::Edit),
}

#[derive(Debug, Args)]
struct ReportArgs {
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

#[derive(Debug, Args)]
struct ReplayArgs {
    recording: PathBuf,
    /// × real time.
    #[arg(long, default_value_t = 1.0, value_parser = shared::cli::positive_factor)]
    rate: f64,
    /// Start again at the end (until Ctrl-C).
    #[arg(long = "loop")]
    looped: bool,
    /// Stop after this many passes of --loop.
    #[arg(long, value_parser = shared::cli::count)]
    passes: Option<u32>,
    /// Start: seconds from the recording start, or a UTC time.
    #[arg(long)]
    from: Option<TimeArg>,
    /// End: seconds from the recording start, or a UTC time.
    #[arg(long)]
    to: Option<TimeArg>,
    /// Also publish the recorded annotation messages.
    #[arg(long)]
    with_annotations: bool,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

#[derive(Debug, Args)]
struct RouterArgs {
    /// Listen without TLS and authentication on an address other hosts reach (refused
    /// otherwise).
    #[arg(long)]
    insecure: bool,
    /// Listen on --listen (default: tcp/127.0.0.1:7447 without a configuration file), with
    /// --zenoh-config's TLS, credentials and access control.
    #[command(flatten)]
    zenoh: ZenohArgs,
    /// Stop after this many seconds (default: at Ctrl-C / SIGTERM).
    #[arg(long, value_parser = shared::cli::positive_seconds)]
    duration_s: Option<f64>,
}

#[derive(Debug, Args)]
struct DemoArgs {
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
    /// `spawn`, `none` or a rerun+http URL; default: spawn when `rerun` is on PATH and there
    /// is a display.
    #[arg(long)]
    viewer: Option<ViewerTarget>,
}

#[derive(Debug, Args)]
struct RecordArgs {
    /// A vehicle id, or `all`.
    #[arg(long, default_value = "all")]
    vehicle: String,
    #[arg(long)]
    out: Option<PathBuf>,
    #[arg(long)]
    rrd: Option<PathBuf>,
    /// `spawn`, `none` or a rerun+http://HOST:PORT/proxy URL.
    #[arg(long, default_value = "none")]
    viewer: ViewerTarget,
    /// Stop after this many seconds (default: at Ctrl-C / SIGTERM).
    #[arg(long, value_parser = shared::cli::positive_seconds)]
    duration_s: Option<f64>,
    /// Print the summary as JSON on stdout at the end.
    #[arg(long)]
    json: bool,
    /// Overwrite an existing --out file (refused otherwise).
    #[arg(long)]
    force: bool,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

/// `YYYYMMDD-HHMMSS` (UTC) for file names.
fn time_tag() -> String {
    let utc = shared::time::format_utc(onboard::telemetry::unix_ns() as i64);
    // 2026-12-14T18:42:23.123Z → 20261214-184223
    let digits: String = utc.chars().filter(char::is_ascii_digit).collect();
    format!("{}-{}", &digits[..8], &digits[8..14])
}

async fn shutdown_signal() {
    #[cfg(unix)]
    {
        let mut term =
            match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                Ok(t) => t,
                Err(_) => {
                    let _ = tokio::signal::ctrl_c().await;
                    return;
                }
            };
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {}
            _ = term.recv() => {}
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

fn print_summary(
    s: &ground::record::RecordSummary,
    mcap: &std::path::Path,
    rrd: Option<&std::path::Path>,
) {
    eprintln!("recorded {} ({:.1} s)", mcap.display(), s.duration_s);
    if let Some(r) = rrd {
        eprintln!("rerun recording {}", r.display());
    }
    for (k, n) in &s.messages {
        eprintln!("  {k:<32} {n:>8} messages");
    }
    eprintln!(
        "  latency p50 {} ms, p99 {} ms; sequence gaps {}; dropped onboard {}; recovered after link loss {}, unrecoverable {}",
        s.latency_p50_ms.map_or("-".into(), |v| format!("{v:.2}")),
        s.latency_p99_ms.map_or("-".into(), |v| format!("{v:.2}")),
        s.sequence_gaps,
        s.onboard_dropped,
        s.recovered,
        s.unrecovered
    );
    for a in &s.annotations {
        eprintln!(
            "  window {:?} {:.2}–{:.2} s: {}",
            a.kind,
            a.start_ns as f64 * 1e-9,
            a.end_ns as f64 * 1e-9,
            a.label
        );
    }
}

async fn record_cmd(a: RecordArgs) -> Result<()> {
    let vehicle = if a.vehicle == "all" {
        None
    } else {
        Some(a.vehicle.clone())
    };
    if let Some(v) = &vehicle
        && !shared::keys::valid_vehicle_id(v)
    {
        bail!("vehicle id {v:?} must be one key chunk (no '/', '*', '$', '?', '#')");
    }
    let mcap = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("recordings/{}-{}.mcap", a.vehicle, time_tag())));
    let opts = RecordOptions {
        prefix: a.zenoh.prefix.clone(),
        vehicle,
        mcap: mcap.clone(),
        rrd: a.rrd.clone(),
        viewer: a.viewer.clone(),
        status: true,
        force: a.force,
    };
    let session = zenoh::open(a.zenoh.to_config()?)
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let recorder = Recorder::new(&opts)?;
    let duration = a.duration_s;
    let stop = async move {
        match duration {
            Some(d) => {
                tokio::select! { _ = tokio::time::sleep(std::time::Duration::from_secs_f64(d)) => {}, _ = shutdown_signal() => {} }
            }
            None => shutdown_signal().await,
        }
    };
    let summary = record(&session, &opts, recorder, stop).await?;
    print_summary(&summary, &mcap, a.rrd.as_deref());
    if a.json {
        println!("{}", serde_json::to_string(&summary)?);
    }
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    Ok(())
}

async fn mark_cmd(a: MarkArgs) -> Result<()> {
    if !shared::keys::valid_vehicle_id(&a.vehicle) {
        bail!("vehicle id {:?} must be one key chunk", a.vehicle);
    }
    let session = zenoh::open(a.zenoh.to_config()?)
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    let m = ground::mark::mark(
        &session,
        &ground::mark::MarkOptions {
            prefix: a.zenoh.prefix.clone(),
            vehicle: a.vehicle.clone(),
            label: a.label,
            note: a.note,
            from: a.from,
            to: a.to,
            wait: std::time::Duration::from_secs(5),
        },
    )
    .await?;
    // Let the put leave before the session closes.
    tokio::time::sleep(std::time::Duration::from_millis(300)).await;
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    eprintln!(
        "marked {} run {:016x}: {:.2}–{:.2} s onboard time, {:?} ({})",
        a.vehicle,
        m.run_id,
        m.start_ns as f64 * 1e-9,
        m.end_ns as f64 * 1e-9,
        m.label,
        m.note
    );
    Ok(())
}

fn merge_cmd(a: MergeArgs) -> Result<()> {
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

fn certs_cmd(a: CertsArgs) -> Result<()> {
    let w = ground::certs::write(&ground::certs::CertsOptions {
        out: a.out,
        hosts: a.hosts,
        vehicles: a.vehicles,
        prefix: a.prefix,
        port: a.port,
        force: a.force,
    })?;
    for f in &w.files {
        println!("{f}");
    }
    eprintln!(
        "wrote the CA, the router's certificate, {} users and their configurations to {}:\n  \
         ground router --zenoh-config {dir}/router.json5\n  \
         onboard run ... --vehicle ID --zenoh-config {dir}/vehicle-ID.json5\n  \
         ground record ... --zenoh-config {dir}/ground.json5\n  \
         (a viewer: {dir}/viewer.json5). Keep ca-key.pem, router-key.pem, users.txt and the \
         client files private.",
        w.users.len(),
        w.dir,
        dir = w.dir
    );
    Ok(())
}

async fn router_cmd(a: RouterArgs) -> Result<()> {
    let mut args = a.zenoh.clone();
    if args.listen.is_empty() && args.config.is_none() {
        args.listen = vec!["tcp/127.0.0.1:7447".into()];
    }
    let cfg = args.to_config_as(shared::net::ZenohMode::Router)?;
    let exposed = shared::net::exposed_listeners(&cfg);
    if !exposed.is_empty() {
        let list = exposed.join("\n  ");
        if a.insecure {
            eprintln!("warning: --insecure: listening without TLS and authentication on\n  {list}");
        } else {
            bail!(
                "refusing to listen where other hosts reach it without TLS and authentication:\n  {list}\n\
                 Give a configuration with both (`ground certs --out DIR --host NAME` writes one: \
                 `ground router --zenoh-config DIR/router.json5`), listen on loopback only, or \
                 accept the risk with --insecure."
            );
        }
    }
    let listening = cfg.get_json("listen/endpoints").unwrap_or_default();
    let session = zenoh::open(cfg)
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    eprintln!("router listening on {listening}");
    match a.duration_s {
        Some(d) => {
            tokio::select! { _ = tokio::time::sleep(std::time::Duration::from_secs_f64(d)) => {}, _ = shutdown_signal() => {} }
        }
        None => shutdown_signal().await,
    }
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    Ok(())
}

async fn demo_cmd(a: DemoArgs) -> Result<()> {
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
    let viewer = a.viewer.clone().unwrap_or(if viewer_can_spawn() {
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
    Ok(())
}

fn load(path: &std::path::Path) -> Result<shared::recording::Loaded> {
    let l = shared::recording::load(path)?;
    if !l.facts.closed_cleanly || l.facts.repaired.is_some() {
        eprintln!(
            "warning: {}: {}",
            path.display(),
            ground::review::file_state(&l)
        );
    }
    if l.problems.count > 0 {
        eprintln!(
            "warning: {}: {} messages could not be decoded and are skipped; first: {} #{}: {}",
            path.display(),
            l.problems.count,
            l.problems.first[0].key,
            l.problems.first[0].index,
            l.problems.first[0].message
        );
    }
    Ok(l)
}

fn info_cmd(a: InfoArgs) -> Result<()> {
    let l = shared::recording::load(&a.recording)?;
    let info = ground::review::info(&l);
    if a.json {
        println!("{}", serde_json::to_string_pretty(&info)?);
    } else {
        print!("{}", ground::review::format_info(&info, &l, a.config));
    }
    Ok(())
}

fn view_cmd(a: ViewArgs) -> Result<()> {
    let t0 = std::time::Instant::now();
    let l = load(&a.recording)?;
    let viewer = a
        .viewer
        .clone()
        .unwrap_or(if a.rrd.is_none() && viewer_can_spawn() {
            ViewerTarget::Spawn
        } else {
            ViewerTarget::None
        });
    let rrd = match (&a.rrd, &viewer) {
        (Some(p), _) => Some(p.clone()),
        (None, ViewerTarget::None) => Some(ground::review::default_rrd(&a.recording)),
        (None, _) => None,
    };
    let load_s = t0.elapsed().as_secs_f64();
    let opts = ground::review::ViewOptions {
        rrd: rrd.clone(),
        viewer,
        from: a.from,
        to: a.to,
        progress: true,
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
    Ok(())
}

fn annotate_cmd(a: AnnotateArgs) -> Result<()> {
    use ground::annotate::apply;
    let edit = match a.action {
        AnnotateAction::List { json } => {
            let l = load(&a.recording)?;
            let all: std::collections::BTreeMap<String, Vec<ground::review::WindowInfo>> = l
                .vehicles
                .iter()
                .map(|(v, d)| (v.clone(), ground::review::windows(d)))
                .collect();
            if json {
                println!("{}", serde_json::to_string_pretty(&all)?);
            } else {
                for (v, ws) in &all {
                    println!("vehicle {v} (seconds from the recording start):");
                    print!("{}", ground::review::format_windows(ws));
                }
            }
            return Ok(());
        }
        AnnotateAction::Edit(edit) => edit,
    };
    let r = apply(&a.recording, &edit, a.repair)?;
    if let (Some(d), Some(b)) = (&r.repaired, &r.backup) {
        eprintln!("repaired: {d}; the original is kept as {b}");
    }
    for id in &r.removed {
        eprintln!("removed window #{id}");
    }
    for id in &r.added {
        eprintln!("added window #{id}");
    }
    for (v, ws) in &r.windows {
        println!("vehicle {v} (seconds from the recording start):");
        print!("{}", ground::review::format_windows(ws));
    }
    eprintln!(
        "{} rewritten and checked: {} messages",
        a.recording.display(),
        r.messages
    );
    Ok(())
}

fn report_cmd(a: ReportArgs) -> Result<()> {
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

async fn replay_cmd(a: ReplayArgs) -> Result<()> {
    let session = zenoh::open(a.zenoh.to_config()?)
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    // Give subscribers a moment to meet the new session.
    tokio::time::sleep(std::time::Duration::from_millis(500)).await;
    let stop = Arc::new(AtomicBool::new(false));
    let stop_on_signal = stop.clone();
    tokio::spawn(async move {
        shutdown_signal().await;
        stop_on_signal.store(true, std::sync::atomic::Ordering::Relaxed);
    });
    let prefix = (a.zenoh.prefix != shared::keys::DEFAULT_PREFIX).then(|| a.zenoh.prefix.clone());
    let opts = ground::replay::ReplayOptions {
        path: a.recording.clone(),
        rate: a.rate,
        looped: a.looped,
        from: a.from,
        to: a.to,
        prefix,
        with_annotations: a.with_annotations,
        max_passes: a.passes.map(u64::from),
    };
    let s = ground::replay::replay(&session, &opts, stop).await?;
    if let Some(d) = &s.damage {
        eprintln!("note: the recording is truncated ({d}); replayed what precedes the damage");
    }
    let total: u64 = s.published.values().sum();
    eprintln!("replayed {} messages in {} pass(es)", total, s.passes);
    for (k, n) in &s.published {
        eprintln!("  {k:<34} {n:>8}");
    }
    println!("{}", serde_json::to_string(&s)?);
    session
        .close()
        .await
        .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    Ok(())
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
            Command::Demo(a) => demo_cmd(a).await,
            Command::Record(a) => record_cmd(a).await,
            Command::Router(a) => router_cmd(a).await,
            Command::Info(a) => info_cmd(a),
            Command::View(a) => view_cmd(a),
            Command::Annotate(a) => annotate_cmd(a),
            Command::Report(a) => report_cmd(a),
            Command::Replay(a) => replay_cmd(a).await,
            Command::Certs(a) => certs_cmd(a),
            Command::Merge(a) => merge_cmd(a),
            Command::Mark(a) => mark_cmd(a).await,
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
