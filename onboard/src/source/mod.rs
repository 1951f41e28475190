//! Where samples come from: the simulator and replayed files, and real devices (MAVLink, u-blox
//! UBX, NMEA 0183, Linux IIO). Every source yields its readings one at a time into a bounded
//! channel; nothing holds a whole run in memory. The estimator never sees a source: the
//! acquisition stage ([`merge`]) turns readings into [`SensorSample`](shared::SensorSample)s
//! on one clock.
//!
//! One file per kind ([`sim`], [`csv`], [`mcap`], [`mavlink`], [`ubx`], [`nmea`], [`iio`]), the
//! byte transports of the devices ([`port`]), the clocks ([`clock`]) and `--source` ([`spec`]).

pub mod clock;
pub mod csv;
pub mod device;
pub mod gps;
pub mod iio;
pub mod mavlink;
pub mod mcap;
pub mod merge;
pub mod nmea;
pub mod port;
pub mod sim;
pub mod spec;
pub mod ubx;

pub use spec::{FORMS, SourceSpec, SpecError};

use crate::csvio::{RecordingInfo, Row};
use shared::messages::{EventKind, GpsReceiverMsg, Severity};
use shared::{GpsEpoch, ImuSample};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::SyncSender;
use std::time::Instant;

/// The host's monotonic clock, ns since the first call in this process.
pub fn mono_ns() -> u64 {
    static START: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
    START.get_or_init(Instant::now).elapsed().as_nanos() as u64
}

/// A reading's time on its device's clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SensorTime {
    /// Which of the source's clocks (a protocol may have several: MAVLink boot and UNIX time).
    pub clock: u8,
    /// Time on that clock, ns (any origin; unwrapped where the protocol wraps).
    pub t_ns: i64,
}

/// One IMU reading in body (sensor) axes, SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuReading {
    pub time: SensorTime,
    pub gyr_body_rad_s: [f64; 3],
    pub acc_body_m_s2: [f64; 3],
    pub mag_body_ut: Option<[f64; 3]>,
}

/// One GPS epoch as the receiver reported it.
#[derive(Debug, Clone, PartialEq)]
pub struct GpsReading {
    pub time: SensorTime,
    pub epoch: GpsEpoch,
    pub receiver: GpsReceiverMsg,
}

/// What a source produces.
#[derive(Debug, Clone)]
pub enum Item {
    /// A replayed row: its stamp is final (file or simulator time), GPS already attached.
    Row(Box<Row>),
    Imu(ImuReading),
    Gps(Box<GpsReading>),
    /// Sensor time `time` is UTC `utc_unix_ns` (GPS time, a receiver's UTC, SYSTEM_TIME).
    Utc {
        time: SensorTime,
        utc_unix_ns: i64,
    },
    /// Something to publish as an event.
    Event {
        kind: EventKind,
        severity: Severity,
        text: String,
    },
}

/// An item and when its bytes arrived.
#[derive(Debug, Clone)]
pub struct Delivery {
    /// Index of the source in `--source` order.
    pub source: usize,
    /// Host monotonic time at which the bytes arrived (the first byte of a message), ns.
    pub rx_mono_ns: u64,
    /// Wall clock at the same moment, ns since the UNIX epoch.
    pub rx_unix_ns: u64,
    pub item: Item,
}

/// Counters of one source, shared with the summary (atomics: the source thread writes them).
#[derive(Debug, Default)]
pub struct SourceCounters {
    pub bytes: AtomicU64,
    pub frames: AtomicU64,
    pub bytes_discarded: AtomicU64,
    pub checksum_failures: AtomicU64,
    pub undecodable: AtomicU64,
    pub ignored: AtomicU64,
    pub imu_readings: AtomicU64,
    pub gps_epochs: AtomicU64,
    pub opened: AtomicU64,
    pub closed: AtomicU64,
}

/// A snapshot of [`SourceCounters`].
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct SourceSummary {
    pub source: String,
    pub bytes: u64,
    /// Frames with a good checksum.
    pub frames: u64,
    pub bytes_discarded: u64,
    pub checksum_failures: u64,
    /// Frames with a good checksum whose content made no sense.
    pub undecodable: u64,
    /// Good frames of messages this source does not use.
    pub ignored: u64,
    pub imu_readings: u64,
    pub gps_epochs: u64,
    /// Times the device was opened, and closed by an error (unplugged, EOF).
    pub opened: u64,
    pub closed: u64,
}

impl SourceCounters {
    pub fn add(counter: &AtomicU64, n: u64) {
        counter.fetch_add(n, Ordering::Relaxed);
    }

    pub fn summary(&self, source: &str) -> SourceSummary {
        let g = |c: &AtomicU64| c.load(Ordering::Relaxed);
        SourceSummary {
            source: source.to_string(),
            bytes: g(&self.bytes),
            frames: g(&self.frames),
            bytes_discarded: g(&self.bytes_discarded),
            checksum_failures: g(&self.checksum_failures),
            undecodable: g(&self.undecodable),
            ignored: g(&self.ignored),
            imu_readings: g(&self.imu_readings),
            gps_epochs: g(&self.gps_epochs),
            opened: g(&self.opened),
            closed: g(&self.closed),
        }
    }
}

/// Errors of opening a source (a device that fails later is reopened, not an error).
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    #[error(transparent)]
    Spec(#[from] SpecError),
    #[error(transparent)]
    Csv(#[from] crate::csvio::CsvError),
    #[error(transparent)]
    Sim(#[from] crate::sim::SimError),
    #[error(transparent)]
    Recording(#[from] shared::recording::RecordingError),
    #[error("{0}")]
    Mcap(String),
    #[error("{source_name}: {message}")]
    Device {
        source_name: String,
        message: String,
    },
    #[error("a source thread failed: {0}")]
    Thread(String),
}

/// What every source thread gets.
#[derive(Clone)]
pub struct SourceContext {
    pub index: usize,
    pub tx: SyncSender<Delivery>,
    pub stop: Arc<AtomicBool>,
    pub counters: Arc<SourceCounters>,
    /// Real time × speed for replayed sources; `None`: as fast as the consumer takes them.
    pub speed: Option<f64>,
}

impl SourceContext {
    pub fn stopped(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// Sends one item stamped now; false when the consumer is gone.
    pub fn send(&self, rx_mono_ns: u64, rx_unix_ns: u64, item: Item) -> bool {
        self.tx
            .send(Delivery {
                source: self.index,
                rx_mono_ns,
                rx_unix_ns,
                item,
            })
            .is_ok()
    }

    pub fn event(&self, kind: EventKind, severity: Severity, text: String) -> bool {
        self.send(
            mono_ns(),
            crate::telemetry::unix_ns(),
            Item::Event {
                kind,
                severity,
                text,
            },
        )
    }
}

/// Rows of a replayed source, one at a time.
pub trait RowSource: Send {
    fn info(&self) -> &RecordingInfo;
    /// The next row, `None` at the end.
    fn next_row(&mut self) -> Result<Option<Row>, SourceError>;
}

/// Opens a replayed source (`sim:`, `csv:`, `mcap:`) for row-by-row reading; `imu_rate_hz`
/// overrides a simulated scenario's rate.
pub fn open_rows(
    spec: &SourceSpec,
    imu_rate_hz: Option<f64>,
) -> Result<Box<dyn RowSource>, SourceError> {
    Ok(match spec {
        SourceSpec::Sim { scenario, seed } => {
            Box::new(sim::SimRows::open(scenario, *seed, imu_rate_hz)?)
        }
        SourceSpec::Csv {
            path,
            skip_bad_rows,
        } => Box::new(csv::CsvRows::open(path, *skip_bad_rows)?),
        SourceSpec::Mcap { path, vehicle } => {
            Box::new(mcap::McapRows::open(path, vehicle.as_deref())?)
        }
        other => {
            return Err(SourceError::Spec(SpecError {
                spec: other.to_string(),
                problem: "a device is not a file: it cannot be replayed here (use `onboard run` \
                          or `onboard capture`)"
                    .into(),
            }));
        }
    })
}

/// Reads a replayed source whole (for batch work: calibration fits).
pub fn collect_rows(
    spec: &SourceSpec,
    imu_rate_hz: Option<f64>,
) -> Result<crate::csvio::Recording, SourceError> {
    let mut src = open_rows(spec, imu_rate_hz)?;
    let mut rows = Vec::new();
    while let Some(r) = src.next_row()? {
        rows.push(r);
    }
    let info = src.info().clone();
    Ok(crate::csvio::Recording {
        path: info.path,
        rows,
        ref_frame: info.ref_frame,
        has_gps_valid: info.has_gps_valid,
        has_movement: info.has_movement,
    })
}

/// A running source: its thread and counters.
pub struct Running {
    pub name: String,
    pub counters: Arc<SourceCounters>,
    pub thread: Option<std::thread::JoinHandle<()>>,
    /// Called when the run ends (restores device state the source changed, e.g. IIO buffers).
    pub on_end: Option<Box<dyn FnOnce() + Send>>,
}

/// Starts one source's thread. Replayed sources pace rows to real time × `speed`; devices run
/// until `stop`, reopening themselves when they fail.
pub fn start(
    spec: &SourceSpec,
    ctx: SourceContext,
    imu_rate_hz: Option<f64>,
    use_imu: bool,
    use_gps: bool,
) -> Result<Running, SourceError> {
    let name = spec.to_string();
    let counters = ctx.counters.clone();
    let thread_name = format!("source-{}", ctx.index);
    let spawn = |f: Box<dyn FnOnce() + Send>| {
        std::thread::Builder::new()
            .name(thread_name.clone())
            .spawn(f)
            .map_err(|e| SourceError::Thread(e.to_string()))
    };
    let mut on_end: Option<Box<dyn FnOnce() + Send>> = None;
    let thread = if spec.is_replay() {
        let rows = open_rows(spec, imu_rate_hz)?;
        spawn(Box::new(move || replay(rows, ctx)))?
    } else {
        let dev = device::open(spec, use_imu, use_gps)?;
        on_end = dev.on_end;
        let runner = dev.runner;
        spawn(Box::new(move || runner(ctx)))?
    };
    Ok(Running {
        name,
        counters,
        thread: Some(thread),
        on_end,
    })
}

/// The replay loop: rows paced to their stamps ÷ speed.
fn replay(mut rows: Box<dyn RowSource>, ctx: SourceContext) {
    let start = Instant::now();
    let mut first_stamp: Option<u64> = None;
    loop {
        if ctx.stopped() {
            return;
        }
        let row = match rows.next_row() {
            Ok(Some(r)) => r,
            Ok(None) => return,
            Err(e) => {
                ctx.event(
                    EventKind::Source,
                    Severity::Error,
                    format!("replay stopped: {e}"),
                );
                return;
            }
        };
        if let Some(speed) = ctx.speed {
            let s0 = *first_stamp.get_or_insert(row.sample.imu.stamp_ns);
            let due = std::time::Duration::from_secs_f64(
                (row.sample.imu.stamp_ns - s0) as f64 * 1e-9 / speed,
            );
            let now = start.elapsed();
            if due > now {
                std::thread::sleep(due - now);
            }
        }
        SourceCounters::add(&ctx.counters.imu_readings, 1);
        if row.sample.gps.is_some() {
            SourceCounters::add(&ctx.counters.gps_epochs, 1);
        }
        if !ctx.send(
            mono_ns(),
            crate::telemetry::unix_ns(),
            Item::Row(Box::new(row)),
        ) {
            return;
        }
    }
}

/// An IMU sample from a reading and its stamp.
pub fn imu_sample(r: &ImuReading, stamp_ns: u64) -> ImuSample {
    ImuSample {
        stamp_ns,
        gyr_body_rad_s: r.gyr_body_rad_s,
        acc_body_m_s2: r.acc_body_m_s2,
        mag_body_ut: r.mag_body_ut,
    }
}
