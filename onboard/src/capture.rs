//! `onboard capture`: the raw samples of a bench session, to the sensor CSV format or to the
//! imu/gps/event channels of our MCAP, so that `onboard calibrate` runs on real hardware data.
//! The acquisition stage is the one `onboard run` uses (same clocks, same events); nothing is
//! estimated.

use crate::csvio::{CsvColumns, csv_header, write_row};
use crate::source::SourceSpec;
use crate::source::merge::{Acquired, MergeSummary};
use crate::source::{SourceSummary, mono_ns};
use crate::telemetry::{RunError, gps_msg, start_acquisition, unix_ns};
use shared::keys::VehicleKeys;
use shared::mcap_out::{McapOut, McapOutError};
use shared::messages::{ConfigMsg, EventMsg, ImuMsg, Topic};
use shared::time::format_utc;
use shared::{GpsEpoch, stamp_to_s};
use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    #[error("{0} exists; give --force to overwrite it")]
    Exists(String),
    #[error("{0}: the output must end in .csv or .mcap")]
    Format(String),
    #[error("writing {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error(transparent)]
    Mcap(#[from] McapOutError),
    #[error(transparent)]
    Run(#[from] RunError),
}

/// What to capture.
#[derive(Debug, Clone)]
pub struct CaptureOptions {
    pub sources: Vec<SourceSpec>,
    pub out: PathBuf,
    /// Stop after this much sample time, s.
    pub seconds: Option<f64>,
    pub vehicle: String,
    pub force: bool,
}

/// How far a capture is.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct CaptureProgress {
    /// Sample time captured, s.
    pub seconds: f64,
    pub imu_samples: u64,
    pub gps_epochs: u64,
    pub gps_fixes: u64,
    pub events: u64,
    pub imu_rate_hz: Option<f64>,
}

impl CaptureProgress {
    pub fn line(&self) -> String {
        format!(
            "{:.1} s: {} IMU samples{}, {} GPS epochs ({} with a fix), {} events",
            self.seconds,
            self.imu_samples,
            self.imu_rate_hz
                .map(|r| format!(" ({r:.0} Hz)"))
                .unwrap_or_default(),
            self.gps_epochs,
            self.gps_fixes,
            self.events
        )
    }
}

/// The end of a capture.
#[derive(Debug, Clone, serde::Serialize)]
pub struct CaptureSummary {
    pub out: String,
    pub progress: CaptureProgress,
    pub sources: Vec<SourceSummary>,
    pub acquisition: MergeSummary,
}

enum Writer {
    Csv {
        path: String,
        file: std::io::BufWriter<std::fs::File>,
        line: String,
    },
    Mcap {
        out: Box<McapOut>,
        keys: VehicleKeys,
        seqs: BTreeMap<Topic, u64>,
    },
}

impl Writer {
    fn next_seq(seqs: &mut BTreeMap<Topic, u64>, t: Topic) -> u64 {
        let s = seqs.entry(t).or_insert(0);
        *s += 1;
        *s - 1
    }

    fn mcap_put<T: serde::Serialize>(
        out: &mut McapOut,
        keys: &VehicleKeys,
        topic: Topic,
        seq: u64,
        stamp_ns: u64,
        msg: &T,
    ) -> Result<(), McapOutError> {
        let data = serde_json::to_vec(msg).unwrap_or_default();
        out.write(&keys.topic(topic), topic, seq, unix_ns(), stamp_ns, &data)?;
        Ok(())
    }
}

/// Captures until the sources end, `seconds` of sample time, or `stop`. `on_progress` is
/// called about four times a second, `on_event` with every event's text.
pub fn capture(
    opts: &CaptureOptions,
    stop: &std::sync::Arc<AtomicBool>,
    mut on_progress: impl FnMut(&CaptureProgress),
    mut on_event: impl FnMut(String),
) -> Result<CaptureSummary, CaptureError> {
    let name = opts.out.display().to_string();
    let run_id = shared::keys::new_run_id(unix_ns());
    if opts.out.exists() && !opts.force {
        return Err(CaptureError::Exists(name));
    }
    let io = |source| CaptureError::Io {
        path: name.clone(),
        source,
    };
    let source_text = opts
        .sources
        .iter()
        .map(|s| s.to_string())
        .collect::<Vec<_>>()
        .join(" + ");
    let cols = CsvColumns {
        reference: false,
        ref_gyr: false,
    };
    let mut writer = match opts.out.extension().and_then(|e| e.to_str()) {
        Some("csv") => {
            let mut file = std::io::BufWriter::new(std::fs::File::create(&opts.out).map_err(io)?);
            file.write_all(csv_header(cols).as_bytes()).map_err(io)?;
            Writer::Csv {
                path: name.clone(),
                file,
                line: String::with_capacity(256),
            }
        }
        Some("mcap") => {
            let mut out = McapOut::create(
                &opts.out,
                concat!("spinatt-onboard-capture ", env!("CARGO_PKG_VERSION")),
            )?;
            let keys = VehicleKeys::new(shared::keys::DEFAULT_PREFIX, &opts.vehicle);
            let mut meta = BTreeMap::new();
            meta.insert("software_version".into(), env!("CARGO_PKG_VERSION").into());
            meta.insert("start_unix_ns".into(), unix_ns().to_string());
            meta.insert("prefix".into(), keys.prefix.clone());
            meta.insert("vehicle".into(), opts.vehicle.clone());
            meta.insert("writer".into(), "onboard capture".into());
            out.metadata("recording", meta)?;
            let mut v = BTreeMap::new();
            v.insert("vehicle".into(), opts.vehicle.clone());
            v.insert("source".into(), source_text.clone());
            v.insert("estimator".into(), "none (raw capture)".into());
            v.insert(
                "onboard_software_version".into(),
                env!("CARGO_PKG_VERSION").into(),
            );
            out.metadata(&format!("vehicle/{}", opts.vehicle), v)?;
            let mut seqs = BTreeMap::new();
            let cfg = ConfigMsg {
                stamp_ns: 0,
                seq: Writer::next_seq(&mut seqs, Topic::Config),
                run_id,
                vehicle: opts.vehicle.clone(),
                estimator: "none".into(),
                source: source_text.clone(),
                software_version: env!("CARGO_PKG_VERSION").into(),
                config_toml: String::new(),
                utc_at_stamp0_unix_ns: None,
            };
            Writer::mcap_put(&mut out, &keys, Topic::Config, cfg.seq, 0, &cfg)?;
            Writer::Mcap {
                out: Box::new(out),
                keys,
                seqs,
            }
        }
        _ => return Err(CaptureError::Format(name)),
    };
    let (acquisition, rx) = start_acquisition(&opts.sources, None, None, opts.seconds, stop)?;
    let mut progress = CaptureProgress::default();
    let mut last_progress = 0u64;
    let mut last_flush = mono_ns();
    let mut result: Result<(), CaptureError> = Ok(());
    while let Ok(a) = rx.recv() {
        let step: Result<(), CaptureError> = (|| {
            match a {
                Acquired::Row {
                    row,
                    receiver,
                    rx_unix_ns,
                    ..
                } => {
                    let s = &row.sample;
                    progress.imu_samples += 1;
                    progress.seconds = stamp_to_s(s.imu.stamp_ns);
                    if progress.seconds > 0.0 {
                        progress.imu_rate_hz =
                            Some((progress.imu_samples - 1) as f64 / progress.seconds);
                    }
                    if let Some(e) = &s.gps {
                        progress.gps_epochs += 1;
                        if matches!(e, GpsEpoch::Fix(_)) {
                            progress.gps_fixes += 1;
                        }
                    }
                    match &mut writer {
                        Writer::Csv { file, line, path } => {
                            line.clear();
                            write_row(line, s, None, None, cols);
                            file.write_all(line.as_bytes())
                                .map_err(|source| CaptureError::Io {
                                    path: path.clone(),
                                    source,
                                })?;
                        }
                        Writer::Mcap { out, keys, seqs } => {
                            let m = ImuMsg {
                                stamp_ns: s.imu.stamp_ns,
                                seq: Writer::next_seq(seqs, Topic::Imu),
                                run_id,
                                acquired_unix_ns: rx_unix_ns,
                                gyr_body_rad_s: s.imu.gyr_body_rad_s,
                                acc_body_m_s2: s.imu.acc_body_m_s2,
                                mag_body_ut: s.imu.mag_body_ut,
                                decimation: 1,
                            };
                            Writer::mcap_put(out, keys, Topic::Imu, m.seq, m.stamp_ns, &m)?;
                            if let Some(e) = &s.gps {
                                let g = gps_msg(
                                    s.imu.stamp_ns,
                                    run_id,
                                    Writer::next_seq(seqs, Topic::Gps),
                                    e,
                                    receiver.as_deref(),
                                );
                                Writer::mcap_put(out, keys, Topic::Gps, g.seq, g.stamp_ns, &g)?;
                            }
                        }
                    }
                }
                Acquired::Event {
                    stamp_ns,
                    kind,
                    severity,
                    text,
                } => {
                    progress.events += 1;
                    on_event(format!("{:>9.3} s  {text}", stamp_to_s(stamp_ns)));
                    if let Writer::Mcap { out, keys, seqs } = &mut writer {
                        let m = EventMsg {
                            stamp_ns,
                            seq: Writer::next_seq(seqs, Topic::Event),
                            run_id,
                            kind,
                            severity,
                            text,
                        };
                        Writer::mcap_put(out, keys, Topic::Event, m.seq, stamp_ns, &m)?;
                    }
                }
                Acquired::Utc {
                    utc_at_stamp0_unix_ns,
                    from,
                } => {
                    if let Writer::Mcap { out, .. } = &mut writer {
                        let mut m = BTreeMap::new();
                        m.insert(
                            "utc_at_stamp0_unix_ns".into(),
                            utc_at_stamp0_unix_ns.to_string(),
                        );
                        m.insert("utc_at_stamp0".into(), format_utc(utc_at_stamp0_unix_ns));
                        m.insert("from".into(), from);
                        out.metadata(&format!("vehicle/{}/utc", opts.vehicle), m)?;
                    }
                }
                Acquired::Stale { .. } => {}
            }
            Ok(())
        })();
        if let Err(e) = step {
            result = Err(e);
            break;
        }
        let now = mono_ns();
        if now.saturating_sub(last_progress) >= 250_000_000 {
            last_progress = now;
            on_progress(&progress);
        }
        // A crash loses at most the last second of a CSV (MCAP chunks close every second).
        if now.saturating_sub(last_flush) >= 1_000_000_000 {
            last_flush = now;
            if let Writer::Csv { file, .. } = &mut writer {
                let _ = file.flush();
            }
        }
    }
    let (acq, sources) = acquisition.finish(stop);
    progress.imu_rate_hz = acq.imu_rate_hz.or(progress.imu_rate_hz);
    match writer {
        Writer::Csv { mut file, .. } => file.flush().map_err(io)?,
        Writer::Mcap { out, .. } => {
            out.finish()?;
        }
    }
    result?;
    Ok(CaptureSummary {
        out: name,
        progress,
        sources,
        acquisition: acq,
    })
}
