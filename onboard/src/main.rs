//! `onboard`: simulate the paper's experiments, replay CSV recordings through the estimators and
//! score them.

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use onboard::calibration::CalibrationFile;
use onboard::calibration::{Calibration, Calibrator};
use onboard::config::ConfigFile;
use onboard::config::EstimatorConfig;
use onboard::csvio::{Recording, write_csv};
use onboard::eval::{Report, Scorer, format_table};
use onboard::sim::{Scenario, SensorErrors, simulate};
use onboard::source::SourceSpec;
use onboard::{ESTIMATOR_NAMES, EstimatorSetup, build_estimator};
use std::path::PathBuf;
use std::process::ExitCode;

/// Onboard attitude estimator for spinning vehicles (AUKF-RBF and baselines).
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Simulate a scenario into the sensor CSV format.
    Simulate(SimulateArgs),
    /// Run estimators over a CSV file (or `sim:SCENARIO[:SEED]`) and print the error table.
    Eval(EvalArgs),
    /// Compare estimators over many seeds of simulated scenarios (median and worst seed, and each
    /// paired seed by seed with the first).
    Compare(CompareArgs),
    /// Run the estimator live and publish its state over zenoh.
    Run(RunArgs),
    /// Print the default estimator configuration (TOML).
    DefaultConfig,
    /// List the forms of --source.
    Sources,
    /// Estimate a calibration section from raw test data (CSV or mcap:REC), into FILE.toml.
    Calibrate(CalibrateArgs),
    /// Record the raw samples of sources (a bench session) to a sensor CSV or an MCAP file.
    Capture(CaptureArgs),
}

fn parse_source(text: &str) -> Result<SourceSpec, String> {
    onboard::source::spec::parse(text).map_err(|e| e.to_string())
}

/// An input file of eval and calibrate: `sim:`, `csv:`, `mcap:`, or a plain CSV path.
fn input_spec(input: &str, skip_bad_rows: bool) -> Result<SourceSpec> {
    let spec = if ["sim:", "csv:", "mcap:"]
        .iter()
        .any(|p| input.starts_with(p))
    {
        onboard::source::spec::parse(input)?
    } else {
        SourceSpec::Csv {
            path: PathBuf::from(input),
            skip_bad_rows: false,
        }
    };
    Ok(with_skip(spec, skip_bad_rows))
}

/// `--skip-bad-rows` on a CSV source.
fn with_skip(spec: SourceSpec, skip: bool) -> SourceSpec {
    match spec {
        SourceSpec::Csv { path, .. } => SourceSpec::Csv {
            path,
            skip_bad_rows: skip,
        },
        other => other,
    }
}

/// The flag every command that reads CSV files has.
#[derive(Debug, Clone, Copy, Args)]
struct SkipArgs {
    /// CSV: skip rows with bad cells (counted; the first are named) instead of stopping at
    /// the first.
    #[arg(long)]
    skip_bad_rows: bool,
}

#[derive(Debug, Args)]
#[command(after_help = onboard::source::FORMS)]
struct CaptureArgs {
    #[command(flatten)]
    skip: SkipArgs,
    /// A source (repeatable); the forms are listed by `onboard run --help`.
    #[arg(long = "source", required = true, value_parser = parse_source)]
    sources: Vec<SourceSpec>,
    /// Output: `.csv` (the sensor CSV format) or `.mcap` (imu/gps/event channels).
    #[arg(long)]
    out: PathBuf,
    /// Stop after this much sample time (default: until Ctrl-C).
    #[arg(long, value_parser = shared::cli::positive_seconds)]
    seconds: Option<f64>,
    /// Vehicle id of the MCAP channels.
    #[arg(long, default_value = "capture")]
    vehicle: String,
    /// Overwrite an existing output file.
    #[arg(long)]
    force: bool,
    /// Print the capture summary as JSON on stdout at the end.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum CalibrationKind {
    /// Bias, scale factors and misalignment (1)–(2) from turntable data (ref_gyr_* columns).
    Gyro,
    /// Offsets, scale factors and non-orthogonality (3)–(4) from six or more static positions.
    Accel,
    /// Hard and soft iron (6) by an ellipsoid fit over many orientations.
    Mag,
    /// Noise densities and bias drift by Allan variance from a long static recording.
    Allan,
    /// Coupling of the low-dynamic axes on the spin rate (compounded calibration).
    Coupling,
    /// The IMU's delay against a reference attitude (ref_q_* columns): the gyro against the
    /// reference's rate at every lag.
    Delay,
}

#[derive(Debug, Args)]
struct CalibrateArgs {
    #[command(flatten)]
    skip: SkipArgs,
    kind: CalibrationKind,
    /// Sensor CSV file (or mcap:REC.mcap[@VEHICLE]).
    input: String,
    /// The calibration file: this kind's section is added or replaced, the others kept.
    #[arg(long)]
    out: PathBuf,
    /// mag: the field magnitude, µT (default: World Magnetic Model at the first GPS fix).
    #[arg(long, value_parser = shared::cli::positive)]
    field_ut: Option<f64>,
    /// mag: the date for the World Magnetic Model (YYYY-MM-DD; default: today).
    #[arg(long)]
    date: Option<String>,
    /// allan, delay: where the plot goes (default: beside --out, `<out>-allan.png`,
    /// `<out>-delay.png`).
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Print the result as one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

#[derive(Debug, Args)]
#[command(after_help = onboard::source::FORMS)]
struct RunArgs {
    #[command(flatten)]
    skip: SkipArgs,
    /// Where samples come from (repeatable): sim:, csv:, mcap:, mavlink:serial|udpin|tcp:,
    /// ubx:, nmea:, iio: — `onboard sources` lists the forms.
    #[arg(long = "source", required = true, value_parser = parse_source)]
    sources: Vec<SourceSpec>,
    /// Vehicle id (one key chunk).
    #[arg(long)]
    vehicle: String,
    #[arg(long, default_value = onboard::DEFAULT_ESTIMATOR, value_parser = clap::builder::PossibleValuesParser::new(ESTIMATOR_NAMES))]
    estimator: String,
    /// Replayed sources: real time × this factor.
    #[arg(long, default_value_t = 1.0, conflicts_with = "as_fast_as_possible", value_parser = shared::cli::positive_factor)]
    speed: f64,
    /// No pacing.
    #[arg(long)]
    as_fast_as_possible: bool,
    /// IMU rate of a simulated source, Hz.
    #[arg(long, value_parser = shared::cli::rate_hz)]
    imu_rate_hz: Option<f64>,
    /// Stop after this much sample time, s.
    #[arg(long, value_parser = shared::cli::positive_seconds)]
    max_seconds: Option<f64>,
    /// Publish every n-th IMU sample.
    #[arg(long, default_value_t = 1, value_parser = shared::cli::count)]
    imu_decimation: u32,
    /// Publish every n-th state.
    #[arg(long, default_value_t = 1, value_parser = shared::cli::count)]
    state_decimation: u32,
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Print the run summary as JSON on stdout at the end.
    #[arg(long)]
    json: bool,
    /// The black box: also write everything published to this MCAP file (the recorder's
    /// channels and schemas, chunks closed every second); refuses an existing file.
    #[arg(long, value_name = "FILE.mcap")]
    log: Option<PathBuf>,
    /// Start a new black box file (FILE.1.mcap, FILE.2.mcap, …) once one reaches this size.
    #[arg(long, requires = "log", value_parser = shared::cli::positive)]
    log_max_mb: Option<f64>,
    /// Seconds of every key kept for the ground to recover after a link drop (zenoh-ext
    /// AdvancedPublisher cache; sized at the IMU rate, 2 kHz when a device does not say).
    #[arg(long, default_value_t = 15.0, value_parser = shared::cli::positive_seconds)]
    link_cache_s: f64,
    /// At the end, wait up to this long for a ground station that is not connected, so that
    /// it can recover the end of the run.
    #[arg(long, default_value_t = 5.0, value_parser = shared::cli::non_negative_seconds)]
    linger_s: f64,
    #[command(flatten)]
    zenoh: shared::net::ZenohArgs,
}

#[derive(Debug, Args)]
struct SimulateArgs {
    /// `high-dynamic`, `low-dynamic`, the calibration experiments `turntable`, `six-position`,
    /// `mag-rotation`, `spin-coupling`, `static` (2 h at rest, for Allan), or a scenario TOML file.
    #[arg(long, default_value = "high-dynamic")]
    scenario: String,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// IMU rate, Hz (10 to 2000).
    #[arg(long, value_parser = shared::cli::rate_hz)]
    imu_rate_hz: Option<f64>,
    /// Apply the raw errors of Table 1 instead of post-calibration residuals.
    #[arg(long, conflicts_with = "ideal")]
    uncalibrated: bool,
    /// A sensor without any error (no noise, bias, scale, misalignment, iron, vibration, GPS
    /// noise or latency): what is left of an estimator's error is its own.
    #[arg(long)]
    ideal: bool,
    /// Output CSV file.
    #[arg(long)]
    out: PathBuf,
    /// Also write the calibration that undoes the simulated errors (TOML).
    #[arg(long)]
    truth_calibration: Option<PathBuf>,
}

#[derive(Debug, Args)]
struct EvalArgs {
    #[command(flatten)]
    skip: SkipArgs,
    /// CSV file, `sim:high-dynamic[:SEED]` / `sim:low-dynamic[:SEED]` to simulate in memory, or
    /// `mcap:REC.mcap[@VEHICLE]` for the raw samples of a recording.
    input: String,
    /// Estimators to run (repeatable): NAME, or NAME:CONFIG.toml for one run with its own
    /// configuration instead of --config's (settings side by side); all of them by default.
    #[arg(long = "estimator", value_parser = onboard::parse_estimator_arg)]
    estimators: Vec<(String, Option<PathBuf>)>,
    /// Estimator configuration (TOML); defaults otherwise.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Calibration file (TOML); identity otherwise.
    #[arg(long)]
    calibration: Option<PathBuf>,
    /// Magnetic declination, °; default: World Magnetic Model at the first GPS fix, else 0.
    #[arg(long, allow_hyphen_values = true, value_parser = shared::cli::degrees)]
    declination_deg: Option<f64>,
    /// Print exactly one JSON object on stdout.
    #[arg(long)]
    json: bool,
    /// Write every estimate of every estimator to this CSV (for plots).
    #[arg(long)]
    trace: Option<PathBuf>,
}

#[derive(Debug, Args)]
struct CompareArgs {
    /// Scenarios (repeatable): high-dynamic, low-dynamic, a model-mismatch one (uncalibrated,
    /// g-sensitive, bias-ramp, vibration-bursts, gps-noise-bursts, mag-disturbance, field-shift,
    /// fast-translation) or a TOML file; default: high-dynamic and every mismatch scenario.
    #[arg(long = "scenario")]
    scenarios: Vec<String>,
    /// Seeds FROM-TO (inclusive). The defaults were tuned on seeds 1–5: report on others.
    #[arg(long, default_value = "6-25", value_parser = parse_seeds)]
    seeds: (u64, u64),
    /// Estimators (repeatable): NAME, or NAME:CONFIG.toml for one run with its own
    /// configuration instead of --config's (settings compared); default: ukf, ukf-rbf, aukf,
    /// aukf-rbf. The first is the baseline the others are paired with, seed by seed.
    #[arg(long = "estimator", value_parser = onboard::parse_estimator_arg)]
    estimators: Vec<(String, Option<PathBuf>)>,
    /// Estimator configuration (TOML); defaults otherwise.
    #[arg(long)]
    config: Option<PathBuf>,
    /// IMU rate of the simulated runs, Hz (default: the scenario's).
    #[arg(long, value_parser = shared::cli::rate_hz)]
    imu_rate_hz: Option<f64>,
    /// Print exactly one JSON array on stdout.
    #[arg(long)]
    json: bool,
}

fn parse_seeds(text: &str) -> Result<(u64, u64), String> {
    let (a, b) = text.split_once('-').unwrap_or((text, text));
    let parse = |t: &str| {
        t.trim()
            .parse::<u64>()
            .map_err(|_| format!("expected FROM-TO seeds (e.g. 6-25), got {text:?}"))
    };
    let (a, b) = (parse(a)?, parse(b)?);
    if a > b {
        return Err(format!("expected FROM ≤ TO, got {text:?}"));
    }
    Ok((a, b))
}

fn compare_cmd(a: &CompareArgs) -> Result<()> {
    let cfg = match &a.config {
        Some(p) => EstimatorConfig::from_file(p)?,
        None => EstimatorConfig::default(),
    };
    let scenarios: Vec<String> = if a.scenarios.is_empty() {
        std::iter::once("high-dynamic".to_string())
            .chain(
                onboard::sim::MISMATCH_SCENARIOS
                    .iter()
                    .map(|(n, _)| n.to_string()),
            )
            .collect()
    } else {
        a.scenarios.clone()
    };
    for s in &scenarios {
        Scenario::by_name(s)?;
    }
    let setups = estimator_setups(
        &a.estimators,
        &["ukf", "ukf-rbf", "aukf", "aukf-rbf"],
        &cfg,
        |_| Ok(()),
    )?;
    let (from, to) = a.seeds;
    let pb = progress((to - from + 1) * scenarios.len() as u64, "simulating");
    let rows =
        onboard::compare::compare(&scenarios, from..=to, a.imu_rate_hz, &setups, &|| pb.inc(1))?;
    pb.finish_and_clear();
    if a.json {
        println!("{}", serde_json::to_string(&rows)?);
    } else {
        print!(
            "{}",
            onboard::compare::format_table(&rows, &format!("{from}–{to}"))
        );
    }
    Ok(())
}

/// The estimators named by `--estimator` (or `defaults`), each with its configuration: its
/// own file's where one is given, else `base`; `adjust` is applied to each (the declination and
/// the calibration's sections, which hold for every estimator of the run).
fn estimator_setups(
    args: &[(String, Option<PathBuf>)],
    defaults: &[&str],
    base: &EstimatorConfig,
    mut adjust: impl FnMut(&mut EstimatorConfig) -> Result<()>,
) -> Result<Vec<EstimatorSetup>> {
    let named: Vec<(String, Option<PathBuf>)> = if args.is_empty() {
        defaults.iter().map(|n| (n.to_string(), None)).collect()
    } else {
        args.to_vec()
    };
    let mut out: Vec<EstimatorSetup> = Vec::new();
    for (name, file) in named {
        let mut cfg = match &file {
            Some(p) => EstimatorConfig::from_file(p)?,
            None => base.clone(),
        };
        adjust(&mut cfg)?;
        let taken: Vec<String> = out.iter().map(|e| e.label.clone()).collect();
        out.push(EstimatorSetup {
            label: onboard::estimator_label(&name, file.as_deref(), &taken),
            name,
            cfg,
        });
    }
    Ok(out)
}

fn progress(len: u64, msg: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template("{msg:>14} [{bar:30}] {percent:>3}% {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pb.set_message(msg.to_string());
    pb
}

fn run_simulation(
    scenario: &str,
    seed: u64,
    imu_rate_hz: Option<f64>,
    // A preset in place of the scenario's sensor (its gyro output kept).
    preset: Option<SensorErrors>,
) -> Result<onboard::sim::SimRun> {
    let mut sc = Scenario::by_name(scenario)?;
    if let Some(rate) = imu_rate_hz {
        sc.imu_rate_hz = rate;
    }
    if let Some(errors) = preset {
        sc.sensor = SensorErrors {
            gyro_output: sc.sensor.gyro_output,
            ..errors
        };
    }
    let pb = progress(1000, "simulating");
    let run = simulate(&sc, seed, |f| pb.set_position((f * 1000.0) as u64))?;
    pb.finish_and_clear();
    Ok(run)
}

fn simulate_cmd(a: &SimulateArgs) -> Result<()> {
    let preset = match (a.uncalibrated, a.ideal) {
        (true, _) => Some(SensorErrors::uncalibrated()),
        (_, true) => Some(SensorErrors::ideal()),
        _ => None,
    };
    let run = run_simulation(&a.scenario, a.seed, a.imu_rate_hz, preset)?;
    let text = write_csv(&run.rows, true);
    std::fs::write(&a.out, text).with_context(|| format!("writing {}", a.out.display()))?;
    if let Some(path) = &a.truth_calibration {
        std::fs::write(path, run.true_calibration.to_toml())
            .with_context(|| format!("writing {}", path.display()))?;
    }
    eprintln!(
        "wrote {} ({} samples, scenario {}, seed {})",
        a.out.display(),
        run.rows.len(),
        a.scenario,
        a.seed
    );
    Ok(())
}

fn load_input(input: &str, skip_bad_rows: bool) -> Result<Recording> {
    let spec = input_spec(input, skip_bad_rows)?;
    let pb = progress(1, "reading");
    let rec = onboard::source::collect_rows(&spec, None)?;
    pb.finish_and_clear();
    if rec.rows.is_empty() {
        anyhow::bail!("{input}: no samples");
    }
    Ok(rec)
}

/// The calibration file's models (identity without one); its `[noise]` and `[timing]`
/// sections, if any, set the filter's process noise and IMU delay in `cfg`.
fn calibrator_for(path: Option<&std::path::Path>, cfg: &mut EstimatorConfig) -> Result<Calibrator> {
    let calibration = load_calibration(path)?;
    apply_calibration(&calibration, cfg, true)?;
    Ok(Calibrator::new(&calibration)?)
}

/// The calibration file (identity without one).
fn load_calibration(path: Option<&std::path::Path>) -> Result<Calibration> {
    Ok(match path {
        Some(p) => Calibration::from_file(p)?,
        None => Calibration::default(),
    })
}

/// Sets `cfg`'s process noise and IMU delay from the calibration's `[noise]` and `[timing]`
/// sections, if any, saying so when `announce`.
fn apply_calibration(
    calibration: &Calibration,
    cfg: &mut EstimatorConfig,
    announce: bool,
) -> Result<()> {
    let applied = calibration
        .apply_to_config(cfg)
        .context("the configuration with the calibration's [noise] and [timing] applied")?;
    if announce && applied.noise {
        let p = &cfg.process;
        eprintln!(
            "note: with the calibration's [noise] section (its figures raise the \
             configuration's, never lower them): gyro noise {:.4} °/s/√Hz, bias Gauss–Markov σ \
             {:.4} °/s and τ {:.0} s, tilt σ {:.2}°",
            p.gyro_noise_density_deg_s_sqrt_hz,
            p.gyro_bias_sigma_deg_s,
            p.gyro_bias_tau_s,
            cfg.low_dynamic.tilt_sigma_deg
        );
    }
    if announce && applied.timing {
        eprintln!(
            "note: IMU delay {:.2} ms from the calibration's [timing] section",
            cfg.process.imu_delay_s * 1e3
        );
    }
    Ok(())
}

/// The rows `eval` keeps for its note on the IMU's delay (a few minutes at 1 kHz).
const DELAY_NOTE_ROWS: usize = 200_000;

/// Says when the IMU of a recording with a reference lags it measurably (from the rows kept
/// of it): the scores then include that lag, which `[timing]` would remove.
fn note_imu_delay(rec: &Recording, input: &str) {
    // A recording that does not turn enough (or has no reference rows) has no delay to say.
    if let Ok(d) = onboard::calibrate::delay(rec, &Calibration::default())
        && d.delay_ms > 0.2 * d.sample_period_ms
        && d.delay_ms > 4.0 * d.standard_error_ms
    {
        eprintln!(
            "note: the IMU lags the reference by {:.2} ± {:.2} ms in {input} ({:.2} samples; \
             `onboard calibrate delay`): the scores include that lag, which a calibration file's \
             [timing] imu_delay_s takes out of the estimate",
            d.delay_ms, d.standard_error_ms, d.delay_samples
        );
    }
}

fn eval_cmd(a: &EvalArgs) -> Result<()> {
    let cfg = match &a.config {
        Some(p) => EstimatorConfig::from_file(p)?,
        None => EstimatorConfig::default(),
    };
    // Every estimator, whether from --config or its own file, gets the declination and the
    // calibration's sections (said once).
    let calibration = load_calibration(a.calibration.as_deref())?;
    let calibrator = Calibrator::new(&calibration)?;
    let mut announce = true;
    let setups = estimator_setups(&a.estimators, &ESTIMATOR_NAMES, &cfg, |c| {
        if let Some(d) = a.declination_deg {
            c.input.declination_deg = Some(d);
        }
        apply_calibration(&calibration, c, std::mem::take(&mut announce))
    })?;
    let mut rows = onboard::source::open_rows(&input_spec(&a.input, a.skip.skip_bad_rows)?, None)?;
    let info = rows.info().clone();
    if info.ref_frame.is_none() {
        eprintln!(
            "note: {} has no reference attitude; no errors can be scored",
            a.input
        );
    }
    // The first rows, for the note on the IMU's delay (only where there is a reference to
    // measure it against and no delay is configured).
    let no_delay = setups.iter().all(|e| e.cfg.process.imu_delay_s == 0.0);
    let mut kept = (info.ref_frame.is_some() && no_delay).then(|| Recording {
        path: info.path.clone(),
        rows: Vec::new(),
        ref_frame: info.ref_frame,
        has_gps_valid: info.has_gps_valid,
        has_movement: info.has_movement,
    });
    // Every estimator steps through the same rows in one pass over the source.
    let mut estimators = Vec::new();
    for e in &setups {
        estimators.push(build_estimator(&e.name, &e.cfg, calibrator)?);
    }
    let mut scorers: Vec<Scorer> = setups.iter().map(|_| Scorer::new(&info)).collect();
    use std::io::Write as _;
    let mut trace = match &a.trace {
        Some(path) => {
            let file = std::fs::File::create(path)
                .with_context(|| format!("creating {}", path.display()))?;
            let mut w = std::io::BufWriter::new(file);
            writeln!(
                w,
                "estimator,t_s,roll_deg,pitch_deg,yaw_deg,mode,mu,nis,measurement,gps,\
                 bias_x_deg_s,bias_y_deg_s,bias_z_deg_s,res_0,res_1,res_2,\
                 roll_sigma_deg,pitch_sigma_deg,yaw_sigma_deg,nis_dof,dof,mag_disturbed,\
                 mag_magnet_removed,mag_offset_removed,mag_delay_ms,roll_err_deg,pitch_err_deg,yaw_err_deg,\
                 heading_err_deg,inclination_err_deg,spin_scale_ppm,\
                 acc_bias_x_m_s2,acc_bias_y_m_s2,acc_bias_z_m_s2"
            )?;
            Some(w)
        }
        None => None,
    };
    let pb = ProgressBar::new_spinner();
    pb.set_style(
        ProgressStyle::with_template("{spinner} {msg} {elapsed}")
            .unwrap_or_else(|_| ProgressStyle::default_spinner()),
    );
    let mut samples = 0usize;
    while let Some(row) = rows.next_row()? {
        samples += 1;
        if let Some(k) = kept.as_mut()
            && k.rows.len() < DELAY_NOTE_ROWS
        {
            k.rows.push(row);
        }
        if samples.is_multiple_of(4096) {
            pb.set_message(format!(
                "{} samples, {:.0} s",
                samples,
                row.sample.imu.stamp_ns as f64 * 1e-9
            ));
            pb.tick();
        }
        for ((est, scorer), setup) in estimators.iter_mut().zip(scorers.iter_mut()).zip(&setups) {
            let t0 = std::time::Instant::now();
            let result = est.step(&row.sample).copied();
            let dt = t0.elapsed().as_nanos();
            scorer.add(&row, result.as_ref().ok(), dt);
            if let (Some(t), Ok(e)) = (trace.as_mut(), &result) {
                let d = e.euler_rad.map(f64::to_degrees);
                let b = e.gyro_bias_rad_s.map(f64::to_degrees);
                let r = e.residual;
                let sg = e.attitude_sigma_rad.map(f64::to_degrees);
                let err = match (row.ref_q_ned_from_body, info.ref_frame) {
                    (Some(q_ref), Some(frame)) => {
                        let x = onboard::eval::attitude_errors(&e.q_ned_from_body, &q_ref, frame);
                        format!(
                            "{:.4},{:.4},{:.4},{:.4},{:.4}",
                            x[0].to_degrees(),
                            x[1].to_degrees(),
                            x[2].to_degrees(),
                            x[4].to_degrees(),
                            x[5].to_degrees()
                        )
                    }
                    _ => ",,,,".to_string(),
                };
                writeln!(
                    t,
                    "{},{:.4},{:.4},{:.4},{:.4},{:?},{:.4},{:.4},{:?},{:?},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.4},{:.4},{:.4},{:.4},{},{},{},{},{:.3},{},{:.1},{:.5},{:.5},{:.5}",
                    setup.label,
                    e.stamp_ns as f64 * 1e-9,
                    d.x,
                    d.y,
                    d.z,
                    e.mode,
                    e.mu,
                    e.nis,
                    e.measurement,
                    e.gps,
                    b.x,
                    b.y,
                    b.z,
                    r[0],
                    r[1],
                    r[2],
                    sg[0],
                    sg[1],
                    sg[2],
                    e.nis_dof,
                    e.dof,
                    u8::from(e.mag_disturbed),
                    u8::from(e.mag_magnet_removed),
                    u8::from(e.mag_offset_removed),
                    e.mag_delay_s * 1e3,
                    err,
                    e.spin_scale * 1e6,
                    e.acc_bias_body_m_s2.x,
                    e.acc_bias_body_m_s2.y,
                    e.acc_bias_body_m_s2.z
                )?;
            }
        }
    }
    pb.finish_and_clear();
    if samples == 0 {
        anyhow::bail!("{}: no samples", a.input);
    }
    if let Some(mut t) = trace {
        t.flush().context("writing the trace")?;
    }
    let results = estimators
        .iter()
        .zip(&scorers)
        .zip(&setups)
        .map(|((e, s), setup)| s.finish(e.as_ref(), &setup.label))
        .collect();
    let report = Report {
        input: a.input.clone(),
        samples,
        estimators: results,
    };
    if a.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print!("{}", format_table(&report));
    }
    if let Some(k) = &kept {
        note_imu_delay(k, &a.input);
    }
    Ok(())
}

fn run_cmd(a: &RunArgs) -> Result<()> {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    if !shared::keys::valid_vehicle_id(&a.vehicle) {
        anyhow::bail!(
            "vehicle id {:?} must be one key chunk (no '/', '*', '$', '?', '#')",
            a.vehicle
        );
    }
    onboard::source::spec::roles(&a.sources).map_err(anyhow::Error::msg)?;
    let mut cfg = match &a.config {
        Some(p) => EstimatorConfig::from_file(p)?,
        None => EstimatorConfig::default(),
    };
    let calibrator = calibrator_for(a.calibration.as_deref(), &mut cfg)?;
    let opts = onboard::telemetry::RunOptions {
        run_id: shared::keys::new_run_id(onboard::telemetry::unix_ns()),
        sources: a
            .sources
            .iter()
            .map(|s| with_skip(s.clone(), a.skip.skip_bad_rows))
            .collect(),
        imu_rate_hz: a.imu_rate_hz,
        max_seconds: a.max_seconds,
        vehicle: a.vehicle.clone(),
        estimator: a.estimator.clone(),
        cfg,
        calibrator,
        speed: if a.as_fast_as_possible {
            None
        } else {
            Some(a.speed)
        },
        imu_decimation: a.imu_decimation,
        state_decimation: a.state_decimation,
        queue: 65_536,
        link: onboard::telemetry::LinkOptions {
            cache_s: a.link_cache_s,
            linger_s: a.linger_s,
            ..Default::default()
        },
        black_box: a
            .log
            .as_ref()
            .map(|path| onboard::telemetry::BlackBoxOptions {
                path: path.clone(),
                max_bytes: a.log_max_mb.map(|mb| (mb * 1e6) as u64),
            }),
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let session = zenoh::open(a.zenoh.to_config()?)
            .await
            .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
        let stop = Arc::new(AtomicBool::new(false));
        let stop_signal = stop.clone();
        tokio::spawn(async move {
            if tokio::signal::ctrl_c().await.is_ok() {
                stop_signal.store(true, Ordering::Relaxed);
            }
        });
        eprintln!(
            "onboard: {} → {}/{}/* (run {:016x})",
            opts.source_text(),
            a.zenoh.prefix,
            a.vehicle,
            opts.run_id
        );
        let summary = onboard::telemetry::run_onboard(&session, &a.zenoh.prefix, opts, stop).await?;
        // Give subscribers a moment to receive the last messages before the session closes.
        tokio::time::sleep(std::time::Duration::from_millis(300)).await;
        let unmatched: u64 = summary.unmatched.values().sum();
        if unmatched > 0 {
            eprintln!(
                "onboard: {unmatched} messages were put while no subscriber matched ({:?}): \
                 a ground station that came back recovered what its cache still held{}",
                summary.unmatched,
                if summary.black_box.is_empty() { "" } else { "; all are in the black box" }
            );
        }
        if !summary.black_box.is_empty() {
            eprintln!("onboard: black box {}", summary.black_box.join(", "));
        }
        session
            .close()
            .await
            .map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
        eprintln!(
            "onboard: {} samples, published {:?}, dropped {}, rejected {}; bytes to published state p50 {:.0} µs, p99 {:.0} µs",
            summary.samples,
            summary.published,
            summary.dropped,
            summary.rejected,
            summary.publish_latency.p50_us,
            summary.publish_latency.p99_us
        );
        for s in &summary.sources {
            if s.bytes > 0 {
                eprintln!(
                    "onboard: {}: {} bytes, {} frames, {} discarded, {} checksum failures, opened {}×, lost {}×",
                    s.source, s.bytes, s.frames, s.bytes_discarded, s.checksum_failures, s.opened, s.closed
                );
            }
        }
        if a.json {
            println!("{}", serde_json::to_string(&summary)?);
        }
        anyhow::Ok(())
    })
}

fn capture_cmd(a: &CaptureArgs) -> Result<()> {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    if !shared::keys::valid_vehicle_id(&a.vehicle) {
        anyhow::bail!("vehicle id {:?} must be one key chunk", a.vehicle);
    }
    let stop = Arc::new(AtomicBool::new(false));
    let stop_signal = stop.clone();
    // Only for Ctrl-C.
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    runtime.spawn(async move {
        if tokio::signal::ctrl_c().await.is_ok() {
            stop_signal.store(true, Ordering::Relaxed);
        }
    });
    let opts = onboard::capture::CaptureOptions {
        sources: a
            .sources
            .iter()
            .map(|s| with_skip(s.clone(), a.skip.skip_bad_rows))
            .collect(),
        out: a.out.clone(),
        seconds: a.seconds,
        vehicle: a.vehicle.clone(),
        force: a.force,
    };
    let pb = ProgressBar::new_spinner();
    pb.set_style(
        ProgressStyle::with_template("{spinner} capture {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_spinner()),
    );
    let summary = onboard::capture::capture(
        &opts,
        &stop,
        |p| {
            pb.set_message(p.line());
            pb.tick();
        },
        |event| pb.println(event),
    );
    pb.finish_and_clear();
    drop(runtime);
    let summary = summary?;
    eprintln!("{}", summary.progress.line());
    eprintln!("wrote {}", a.out.display());
    if a.json {
        println!("{}", serde_json::to_string(&summary)?);
    }
    Ok(())
}

fn run() -> Result<()> {
    let cli = Cli::parse();
    match &cli.command {
        Command::Simulate(a) => simulate_cmd(a),
        Command::Eval(a) => eval_cmd(a),
        Command::Compare(a) => compare_cmd(a),
        Command::Calibrate(a) => calibrate_cmd(a),
        Command::Run(a) => run_cmd(a),
        Command::Capture(a) => capture_cmd(a),
        Command::Sources => {
            println!("{}", onboard::source::FORMS);
            Ok(())
        }
        Command::DefaultConfig => {
            print!("{}", EstimatorConfig::default().to_toml());
            Ok(())
        }
    }
}

/// Today (UTC) as (year, day of year).
fn today() -> (i32, u16) {
    let days = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs() / 86_400)
        .unwrap_or(0) as i64;
    let mut y = 1970;
    let mut d = days;
    loop {
        let len = if (y % 4 == 0 && y % 100 != 0) || y % 400 == 0 {
            366
        } else {
            365
        };
        if d < len {
            return (y, d as u16 + 1);
        }
        d -= len;
        y += 1;
    }
}

/// Writes a calibration's plot to `--plot` or beside `--out` (`<out>-<suffix>.png`).
fn write_plot(a: &CalibrateArgs, suffix: &str, what: &str, png: &[u8]) -> Result<()> {
    let plot = a.plot.clone().unwrap_or_else(|| {
        let stem = a.out.with_extension("");
        PathBuf::from(format!("{}-{suffix}.png", stem.display()))
    });
    std::fs::write(&plot, png).with_context(|| format!("writing {}", plot.display()))?;
    eprintln!("{what} plot {}", plot.display());
    Ok(())
}

fn calibrate_cmd(a: &CalibrateArgs) -> Result<()> {
    use onboard::calibrate;
    let rec = load_input(&a.input, a.skip.skip_bad_rows)?;
    let mut cal = Calibration::load_or_default(&a.out)?;
    let (section, quality, json) = match a.kind {
        CalibrationKind::Gyro => {
            let r = calibrate::gyro(&rec)?;
            cal.gyro = r.calibration.clone();
            ("gyro", r.quality.clone(), serde_json::to_value(&r)?)
        }
        CalibrationKind::Accel => {
            let r = calibrate::accel(&rec)?;
            cal.accel = r.calibration.clone();
            ("accel", r.quality.clone(), serde_json::to_value(&r)?)
        }
        CalibrationKind::Mag => {
            let date = match &a.date {
                Some(d) => onboard::config::parse_date(d)?,
                None => today(),
            };
            let r = calibrate::mag(&rec, a.field_ut, date)?;
            cal.mag = r.calibration.clone();
            ("mag", r.quality.clone(), serde_json::to_value(&r)?)
        }
        CalibrationKind::Allan => {
            let pb = progress(1000, "allan");
            let r = calibrate::allan(&rec, |f| pb.set_position((f * 1000.0) as u64))?;
            pb.finish_and_clear();
            cal.noise = Some(r.noise.clone());
            write_plot(a, "allan", "Allan deviation", &calibrate::allan_png(&r)?)?;
            ("noise", r.quality.clone(), serde_json::to_value(&r)?)
        }
        CalibrationKind::Coupling => {
            let r = calibrate::coupling(&rec, &cal)?;
            cal.coupling = r.calibration.clone();
            ("coupling", r.quality.clone(), serde_json::to_value(&r)?)
        }
        CalibrationKind::Delay => {
            let r = calibrate::delay(&rec, &cal)?;
            cal.timing = Some(r.calibration.clone());
            write_plot(
                a,
                "delay",
                "residual against the lag",
                &calibrate::delay_png(&r)?,
            )?;
            ("timing", r.quality.clone(), serde_json::to_value(&r)?)
        }
    };
    // The file must stay usable by the estimator.
    Calibrator::new(&cal)?;
    for l in &quality.lines {
        eprintln!("{l}");
    }
    for w in &quality.warnings {
        eprintln!("warning: {w}");
    }
    std::fs::write(&a.out, cal.to_toml())
        .with_context(|| format!("writing {}", a.out.display()))?;
    eprintln!("[{section}] written to {}", a.out.display());
    if a.json {
        println!("{json}");
    }
    Ok(())
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("Error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
