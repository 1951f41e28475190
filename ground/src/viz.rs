//! The Rerun side: entities per vehicle, two timelines (onboard sample time and receive time),
//! a default blueprint.
//!
//! Entities under `/<vehicle>`: `world/body` (a box with axes rotated by `q_ned_from_body`, NED
//! axes), `attitude/{roll,pitch,yaw}/{estimate,reference}`, `error/{roll,pitch,yaw}` with
//! `error/band_95/{roll,pitch,yaw}_{hi,lo}` (±1.96 σ), `filter/{residual_0..2, mu, nis}`,
//! `consistency/{nis_dof, chi2_95_lo, chi2_95_hi}` (the last update of a state; its step's
//! earlier ones under `consistency/earlier/<kind>`), `bias/{x,y,z}` (gyro, °/s),
//! `acc_bias/{x,y,z}` (accelerometer, m/s²), `sigma/{roll,pitch,yaw}`
//! (° ; `sigma/{att_x,att_y,att_z}`, √P in body axes, for recordings without σ),
//! `lanes/{gps,mode,imu,mag,annotations}` (state lanes), `events` (text log).

use shared::foxglove::{Paired, StatePairing};
use shared::messages::{
    AnnotationKind, AnnotationMsg, EventMsg, Mode, ReferenceMsg, Severity, StateMsg,
};
use std::collections::{HashMap, HashSet};
use std::path::Path;

/// How long [`Viz::flush`] waits for the sinks (a viewer that went away must not hold the
/// station for ever).
const FLUSH_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(30);

/// The name of an annotation kind, as on the command line and in the viewer.
pub fn annotation_kind_name(kind: AnnotationKind) -> &'static str {
    match kind {
        AnnotationKind::GpsOutage => "gps-outage",
        AnnotationKind::LinkLoss => "link-loss",
        AnnotationKind::User => "user",
    }
}

#[derive(Debug, thiserror::Error)]
pub enum VizError {
    #[error("rerun: {0}")]
    Rerun(String),
}

fn rr<E: std::fmt::Display>(e: E) -> VizError {
    VizError::Rerun(e.to_string())
}

/// Where the stream goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ViewerTarget {
    None,
    /// Start a local `rerun` viewer.
    Spawn,
    /// A `rerun+http://…/proxy` URL.
    Url(String),
}

impl std::str::FromStr for ViewerTarget {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(Self::None),
            "spawn" => Ok(Self::Spawn),
            u if u.starts_with("rerun+http://")
                || u.starts_with("rerun+https://")
                || u.starts_with("rerun://") =>
            {
                Ok(Self::Url(u.into()))
            }
            other => Err(format!(
                "expected spawn, none or a rerun+http://HOST:PORT/proxy URL, got {other:?}"
            )),
        }
    }
}

/// The executable `name` on PATH, if there is one.
pub fn find_on_path(name: &str) -> Option<std::path::PathBuf> {
    let paths = std::env::var_os("PATH")?;
    std::env::split_paths(&paths)
        .map(|d| d.join(name))
        .find(|p| p.is_file())
}

/// Is a `rerun` executable on PATH?
pub fn rerun_on_path() -> bool {
    find_on_path("rerun").is_some()
}

/// Can a spawned viewer show anything: `rerun` on PATH and, on Linux, a display (without
/// one the viewer exits at once and a stream to it would wait for ever).
pub fn viewer_can_spawn() -> bool {
    let display = !cfg!(target_os = "linux")
        || std::env::var_os("DISPLAY").is_some()
        || std::env::var_os("WAYLAND_DISPLAY").is_some();
    rerun_on_path() && display
}

/// The live Rerun stream.
pub struct Viz {
    rec: rerun::RecordingStream,
    blueprint_sent: HashSet<String>,
    /// Vehicles in order of appearance, and whether the layout is the fleet's (tabs, and the
    /// status panel when live).
    vehicles: Vec<String>,
    fleet: Option<FleetLayout>,
    /// Per vehicle, states paired with the reference of their stamp (the error plots).
    pairing: HashMap<String, StatePairing>,
    last_lane: HashMap<(String, &'static str), String>,
    /// Converting a file: time series are gathered into columns and sent in bulk (the same
    /// entities and components as live, ~20× faster than one log call per value).
    batch: Option<Batch>,
    now: (u64, u64),
}

/// The fleet layout's options.
#[derive(Debug, Clone, Copy)]
struct FleetLayout {
    status: bool,
}

/// Columns gathered for `send_columns`: per entity, (onboard ns, receive unix ns) and values.
#[derive(Default)]
struct Batch {
    scalars: HashMap<String, Column<f64>>,
    rotations: HashMap<String, Column<rerun::Quaternion>>,
    rows: usize,
}

/// One entity's gathered rows.
struct Column<T> {
    onboard_ns: Vec<i64>,
    receive_unix_ns: Vec<i64>,
    values: Vec<T>,
}

impl<T> Default for Column<T> {
    fn default() -> Self {
        Self {
            onboard_ns: Vec::new(),
            receive_unix_ns: Vec::new(),
            values: Vec::new(),
        }
    }
}

impl<T> Column<T> {
    fn push(&mut self, (onboard_ns, receive_unix_ns): (u64, u64), value: T) {
        self.onboard_ns.push(onboard_ns as i64);
        self.receive_unix_ns.push(receive_unix_ns as i64);
        self.values.push(value);
    }

    fn indexes(&mut self) -> [rerun::TimeColumn; 2] {
        [
            rerun::TimeColumn::new_duration_nanos(
                "onboard_time",
                std::mem::take(&mut self.onboard_ns),
            ),
            rerun::TimeColumn::new_timestamp_nanos_since_epoch(
                "receive_time",
                std::mem::take(&mut self.receive_unix_ns),
            ),
        ]
    }
}

/// Rows gathered before the batch is sent (bounds the memory of a long conversion).
const BATCH_ROWS: usize = 2_000_000;

/// One vehicle's views: the body in 3D, the state lanes (GPS, mode, annotated windows) and the
/// event log on the left; roll, pitch/yaw, the error against the reference and the filter's
/// health (residuals, μ, NIS / bias / σ) on the right.
fn vehicle_views(vehicle: &str) -> rerun::blueprint::Horizontal {
    use rerun::blueprint::{
        Horizontal, Spatial3DView, StateTimelineView, Tabs, TextLogView, TimeSeriesView, Vertical,
    };
    let v = vehicle;
    Horizontal::new([
        Vertical::new([
            Spatial3DView::new(format!("{v}: body (NED)"))
                .with_origin(format!("/{v}/world"))
                .into(),
            StateTimelineView::new(format!("{v}: GPS, mode, field, windows"))
                .with_origin(format!("/{v}/lanes"))
                .into(),
            TextLogView::new(format!("{v}: events"))
                .with_origin(format!("/{v}/events"))
                .into(),
        ])
        .with_row_shares([2.6, 1.9, 1.4])
        .into(),
        Vertical::new([
            TimeSeriesView::new("roll (°)")
                .with_origin(format!("/{v}/attitude/roll"))
                .into(),
            TimeSeriesView::new("pitch and yaw (°)")
                .with_contents([
                    format!("/{v}/attitude/pitch/**"),
                    format!("/{v}/attitude/yaw/**"),
                ])
                .into(),
            TimeSeriesView::new("error vs reference, with ±1.96 σ (°)")
                .with_origin(format!("/{v}/error"))
                .into(),
            Tabs::new([
                TimeSeriesView::new("residuals, μ, NIS")
                    .with_origin(format!("/{v}/filter"))
                    .into(),
                TimeSeriesView::new("NIS/dof and its χ² 95 % bounds")
                    .with_origin(format!("/{v}/consistency"))
                    .into(),
                TimeSeriesView::new("gyro bias (°/s)")
                    .with_origin(format!("/{v}/bias"))
                    .into(),
                TimeSeriesView::new("accelerometer bias (m/s²)")
                    .with_origin(format!("/{v}/acc_bias"))
                    .into(),
                TimeSeriesView::new("roll/pitch/yaw σ (°)")
                    .with_origin(format!("/{v}/sigma"))
                    .into(),
            ])
            .into(),
        ])
        .into(),
    ])
}

/// The default layout for one vehicle ([`vehicle_views`]); onboard time selected.
pub fn blueprint(vehicle: &str) -> rerun::blueprint::Blueprint {
    use rerun::blueprint::{Blueprint, TimePanel};
    Blueprint::new(vehicle_views(vehicle))
        .with_auto_views(false)
        .with_time_panel(TimePanel::new().with_timeline("onboard_time"))
}

/// The default layout for a fleet: the fleet status panel (`/fleet/status`, when `status`) on
/// top, then one tab per vehicle (in order of appearance, the first shown) with its views.
pub fn fleet_blueprint(vehicles: &[String], status: bool) -> rerun::blueprint::Blueprint {
    use rerun::blueprint::{Blueprint, Tabs, TextDocumentView, TimePanel, Vertical};
    let tabs = Tabs::new(
        vehicles
            .iter()
            .map(|v| vehicle_views(v).with_name(v.clone()).into()),
    )
    .with_name("vehicles");
    let root: rerun::blueprint::ContainerLike = if status {
        Vertical::new([
            TextDocumentView::new("fleet status")
                .with_origin("/fleet/status")
                .into(),
            tabs.into(),
        ])
        .with_row_shares([2.0, 7.0])
        .into()
    } else {
        tabs.into()
    };
    Blueprint::new(root)
        .with_auto_views(false)
        .with_time_panel(TimePanel::new().with_timeline("onboard_time"))
}

impl Viz {
    /// Opens the stream to a viewer, a file, the served web viewer, or several.
    pub fn open(
        application: &'static str,
        viewer: &ViewerTarget,
        rrd: Option<&Path>,
        web: Option<&crate::web::WebStation>,
    ) -> Result<Option<Self>, VizError> {
        let mut sinks: Vec<Box<dyn rerun::sink::LogSink>> = Vec::new();
        if let Some(w) = web {
            sinks.push(w.sink());
        }
        match viewer {
            ViewerTarget::None => {}
            ViewerTarget::Spawn => {
                let opts = rerun::SpawnOptions::default();
                let info = rerun::spawn(&opts).map_err(rr)?;
                let url: rerun::external::re_uri::ProxyUri =
                    format!("rerun+http://127.0.0.1:{}/proxy", info.port)
                        .parse()
                        .map_err(rr)?;
                sinks.push(Box::new(rerun::sink::GrpcSink::new(url)));
            }
            ViewerTarget::Url(u) => {
                let url: rerun::external::re_uri::ProxyUri = u.parse().map_err(rr)?;
                sinks.push(Box::new(rerun::sink::GrpcSink::new(url)));
            }
        }
        if let Some(path) = rrd {
            if let Some(dir) = path.parent()
                && !dir.as_os_str().is_empty()
            {
                std::fs::create_dir_all(dir).map_err(rr)?;
            }
            sinks.push(Box::new(rerun::sink::FileSink::new(path).map_err(rr)?));
        }
        if sinks.is_empty() {
            return Ok(None);
        }
        let rec = rerun::RecordingStreamBuilder::new(application)
            .set_sinks(sinks)
            .map_err(rr)?;
        Ok(Some(Self {
            rec,
            blueprint_sent: HashSet::new(),
            vehicles: Vec::new(),
            fleet: None,
            pairing: HashMap::new(),
            last_lane: HashMap::new(),
            batch: None,
            now: (0, 0),
        }))
    }

    /// Gather time series into columns (for converting a recording); [`Viz::flush`] sends them.
    pub fn batched(mut self) -> Self {
        self.batch = Some(Batch::default());
        self
    }

    fn send_batch(&mut self) -> Result<(), VizError> {
        let Some(batch) = self.batch.as_mut() else {
            return Ok(());
        };
        let taken = std::mem::take(batch);
        for (path, mut c) in taken.scalars {
            let indexes = c.indexes();
            let columns = rerun::Scalars::new(c.values)
                .columns_of_unit_batches()
                .map_err(rr)?;
            self.rec.send_columns(path, indexes, columns).map_err(rr)?;
        }
        for (path, mut c) in taken.rotations {
            let indexes = c.indexes();
            let columns = rerun::Transform3D::update_fields()
                .with_many_quaternion(c.values)
                .columns_of_unit_batches()
                .map_err(rr)?;
            self.rec.send_columns(path, indexes, columns).map_err(rr)?;
        }
        Ok(())
    }

    fn times(&mut self, stamp_ns: u64, receive_unix_ns: u64) {
        self.now = (stamp_ns, receive_unix_ns);
        self.rec
            .set_duration_secs("onboard_time", stamp_ns as f64 * 1e-9);
        self.rec
            .set_timestamp_nanos_since_epoch("receive_time", receive_unix_ns as i64);
    }

    /// Lay the vehicles out as a fleet: a tab each, and with `status` the fleet status panel
    /// ([`Viz::fleet_status`]) above them.
    pub fn set_fleet(&mut self, status: bool) {
        self.fleet = Some(FleetLayout { status });
    }

    /// The fleet status panel's text (Markdown), replacing the last: static, so it shows
    /// whatever time is selected (it is the station's view now, not of one vehicle's time).
    pub fn fleet_status(&mut self, markdown: String) -> Result<(), VizError> {
        self.rec
            .log_static(
                "fleet/status",
                &rerun::TextDocument::from_markdown(markdown),
            )
            .map_err(rr)
    }

    fn ensure_vehicle(&mut self, v: &str) -> Result<(), VizError> {
        if self.blueprint_sent.insert(v.to_string()) {
            self.vehicles.push(v.to_string());
            match self.fleet {
                Some(f) => fleet_blueprint(&self.vehicles, f.status),
                None => blueprint(v),
            }
            .send(
                &self.rec,
                rerun::blueprint::BlueprintActivation {
                    make_active: true,
                    make_default: true,
                },
            )
            .map_err(rr)?;
            self.rec
                .log_static(format!("{v}/world"), &rerun::ViewCoordinates::FRD())
                .map_err(rr)?;
            let axes =
                rerun::Arrows3D::from_vectors([[0.8, 0.0, 0.0], [0.0, 0.4, 0.0], [0.0, 0.0, 0.4]])
                    .with_colors([
                        rerun::Color::from_rgb(230, 60, 60),
                        rerun::Color::from_rgb(60, 200, 60),
                        rerun::Color::from_rgb(60, 100, 230),
                    ]);
            self.rec
                .log_static(format!("{v}/world/body/axes"), &axes)
                .map_err(rr)?;
            self.rec
                .log_static(
                    format!("{v}/world/body/box"),
                    &rerun::Boxes3D::from_half_sizes([(0.5, 0.12, 0.12)])
                        .with_colors([rerun::Color::from_rgb(180, 180, 190)]),
                )
                .map_err(rr)?;
            for (path, name) in [
                ("attitude/roll/estimate", "roll"),
                ("attitude/pitch/estimate", "pitch"),
                ("attitude/yaw/estimate", "yaw"),
            ] {
                self.rec
                    .log_static(
                        format!("{v}/{path}"),
                        &rerun::SeriesLines::new().with_names([format!("{name} estimate")]),
                    )
                    .map_err(rr)?;
            }
        }
        Ok(())
    }

    fn scalar(&mut self, path: String, value: f64) -> Result<(), VizError> {
        if !value.is_finite() {
            return Ok(());
        }
        if let Some(b) = self.batch.as_mut() {
            b.scalars.entry(path).or_default().push(self.now, value);
            b.rows += 1;
            if b.rows >= BATCH_ROWS {
                self.send_batch()?;
            }
        } else {
            self.rec
                .log(path, &rerun::Scalars::single(value))
                .map_err(rr)?;
        }
        Ok(())
    }

    fn lane(&mut self, v: &str, lane: &'static str, value: &str) -> Result<(), VizError> {
        let key = (v.to_string(), lane);
        if self.last_lane.get(&key).map(String::as_str) != Some(value) {
            self.rec
                .log(
                    format!("{v}/lanes/{lane}"),
                    &rerun::StateChange::single(value),
                )
                .map_err(rr)?;
            self.last_lane.insert(key, value.to_string());
        }
        Ok(())
    }

    pub fn state(&mut self, v: &str, m: &StateMsg, receive_unix_ns: u64) -> Result<(), VizError> {
        self.ensure_vehicle(v)?;
        self.times(m.stamp_ns, receive_unix_ns);
        // The IMU went silent: the attitude is not being updated; say so, plot nothing new.
        self.lane(v, "imu", if m.stale { "IMU stale" } else { "IMU live" })?;
        if m.stale {
            return Ok(());
        }
        let [w, x, y, z] = m.q_ned_from_body;
        let q = rerun::Quaternion::from_xyzw([x as f32, y as f32, z as f32, w as f32]);
        if let Some(b) = self.batch.as_mut() {
            b.rotations
                .entry(format!("{v}/world/body"))
                .or_default()
                .push(self.now, q);
            b.rows += 1;
        } else {
            self.rec
                .log(
                    format!("{v}/world/body"),
                    &rerun::Transform3D::from_rotation(q),
                )
                .map_err(rr)?;
        }
        self.scalar(format!("{v}/attitude/roll/estimate"), m.roll_deg)?;
        self.scalar(format!("{v}/attitude/pitch/estimate"), m.pitch_deg)?;
        self.scalar(format!("{v}/attitude/yaw/estimate"), m.yaw_deg)?;
        // The error against the reference of the same stamp, whichever of the two came first
        // (two topics: no order between them on the network).
        let pairs = self.pairing.entry(v.to_string()).or_default().state(m);
        self.errors(v, pairs)?;
        self.times(m.stamp_ns, receive_unix_ns);
        if m.measurement != "none" {
            for i in 0..3 {
                self.scalar(format!("{v}/filter/residual_{i}"), m.residual[i])?;
            }
            self.scalar(format!("{v}/filter/mu"), m.mu)?;
            self.scalar(format!("{v}/filter/nis"), m.nis)?;
            // NIS per degree of freedom (unadapted) and the 95 % interval of χ²(dof)/dof.
            if let Some((lo, hi)) = shared::stats::chi2_95(m.dof) {
                let dof = f64::from(m.dof);
                self.scalar(format!("{v}/consistency/nis_dof"), m.nis_dof)?;
                self.scalar(format!("{v}/consistency/chi2_95_lo"), lo / dof)?;
                self.scalar(format!("{v}/consistency/chi2_95_hi"), hi / dof)?;
            }
        }
        // The step's earlier updates (a tilt before a heading, a specific force before a
        // course), each kind its own series.
        for u in &m.earlier_updates {
            if u.dof > 0 && u.nis_dof.is_finite() {
                let kind = u.measurement.replace('-', "_");
                self.scalar(format!("{v}/consistency/earlier/{kind}"), u.nis_dof)?;
            }
        }
        for (i, axis) in ["x", "y", "z"].iter().enumerate() {
            self.scalar(format!("{v}/bias/{axis}"), m.gyro_bias_deg_s[i])?;
            self.scalar(format!("{v}/acc_bias/{axis}"), m.acc_bias_body_m_s2[i])?;
        }
        if m.attitude_sigma_deg.iter().any(|s| *s > 0.0) {
            for (i, axis) in ["roll", "pitch", "yaw"].iter().enumerate() {
                self.scalar(format!("{v}/sigma/{axis}"), m.attitude_sigma_deg[i])?;
            }
        } else {
            for (i, axis) in ["x", "y", "z"].iter().enumerate() {
                self.scalar(
                    format!("{v}/sigma/att_{axis}"),
                    m.p_diag[i].max(0.0).sqrt().to_degrees(),
                )?;
            }
        }
        let gps = match m.gps {
            shared::messages::GpsAiding::None => "no GPS",
            shared::messages::GpsAiding::Normal => "GPS normal",
            shared::messages::GpsAiding::Outage => "GPS outage",
        };
        self.lane(v, "gps", gps)?;
        self.lane(
            v,
            "mode",
            if m.mode == Mode::High {
                "high-dynamic"
            } else {
                "low-dynamic"
            },
        )?;
        // The magnetometer's lane appears with its first disturbance (a vehicle without one,
        // or with a clean field all along, has nothing to show there).
        let mag = if m.mag_magnet_removed {
            "magnet on the body taken out"
        } else if m.mag_disturbed {
            "field disturbed: heading held"
        } else if m.mag_offset_removed {
            "field clean, offset taken out"
        } else {
            "field clean"
        };
        if mag != "field clean" || self.last_lane.contains_key(&(v.to_string(), "mag")) {
            self.lane(v, "mag", mag)?;
        }
        Ok(())
    }

    pub fn reference(
        &mut self,
        v: &str,
        m: &ReferenceMsg,
        receive_unix_ns: u64,
    ) -> Result<(), VizError> {
        self.ensure_vehicle(v)?;
        self.times(m.stamp_ns, receive_unix_ns);
        self.scalar(format!("{v}/attitude/roll/reference"), m.roll_deg)?;
        self.scalar(format!("{v}/attitude/pitch/reference"), m.pitch_deg)?;
        self.scalar(format!("{v}/attitude/yaw/reference"), m.yaw_deg)?;
        let pairs = self.pairing.entry(v.to_string()).or_default().reference(m);
        self.errors(v, pairs)
    }

    /// The errors of states against their references, each at its state's onboard time.
    fn errors(&mut self, v: &str, pairs: Vec<Paired>) -> Result<(), VizError> {
        for (s, r) in pairs {
            if let Some(r) = r {
                self.times(s.stamp_ns, self.now.1);
                self.error(v, &s, &r)?;
            }
        }
        Ok(())
    }

    /// The error of a state against its reference, with the estimator's 95 % band.
    fn error(&mut self, v: &str, m: &StateMsg, r: &ReferenceMsg) -> Result<(), VizError> {
        let [roll, pitch, yaw] = m.error_deg(r);
        self.scalar(format!("{v}/error/roll"), roll)?;
        self.scalar(format!("{v}/error/pitch"), pitch)?;
        self.scalar(format!("{v}/error/yaw"), yaw)?;
        // The estimator's own 95 % band around zero: the error should stay inside. Left
        // out while wider than `shared::messages::MAX_BAND_DEG` (the first seconds, from the initial
        // 30° of yaw σ), which would set the view's scale.
        for (b, axis) in m.band_95_deg().into_iter().zip(["roll", "pitch", "yaw"]) {
            if let Some(b) = b {
                self.scalar(format!("{v}/error/band_95/{axis}_hi"), b)?;
                self.scalar(format!("{v}/error/band_95/{axis}_lo"), -b)?;
            }
        }
        Ok(())
    }

    pub fn event(&mut self, v: &str, m: &EventMsg, receive_unix_ns: u64) -> Result<(), VizError> {
        self.ensure_vehicle(v)?;
        self.times(m.stamp_ns, receive_unix_ns);
        let level = match m.severity {
            Severity::Info => rerun::TextLogLevel::INFO,
            Severity::Warn => rerun::TextLogLevel::WARN,
            Severity::Error => rerun::TextLogLevel::ERROR,
        };
        self.rec
            .log(
                format!("{v}/events"),
                &rerun::TextLog::new(m.text.clone()).with_level(level),
            )
            .map_err(rr)?;
        Ok(())
    }

    /// A closed window: a lane from start to end (one lane per kind, so that a user window
    /// over a GPS outage shows both), and a log line.
    pub fn annotation(
        &mut self,
        v: &str,
        a: &AnnotationMsg,
        receive_unix_ns: u64,
    ) -> Result<(), VizError> {
        self.ensure_vehicle(v)?;
        self.rec
            .set_timestamp_nanos_since_epoch("receive_time", receive_unix_ns as i64);
        let name = annotation_kind_name(a.kind);
        let lane = format!("{v}/lanes/windows/{name}");
        self.rec
            .set_duration_secs("onboard_time", a.start_ns as f64 * 1e-9);
        self.rec
            .log(
                lane.as_str(),
                &rerun::StateChange::single(format!("{name}: {}", a.label)),
            )
            .map_err(rr)?;
        self.rec
            .set_duration_secs("onboard_time", a.end_ns as f64 * 1e-9);
        // (A null state would end the lane, but `rerun rrd verify` 0.36 rejects it.)
        self.rec
            .log(lane.as_str(), &rerun::StateChange::single(""))
            .map_err(rr)?;
        let note = if a.note.is_empty() {
            String::new()
        } else {
            format!(" ({})", a.note)
        };
        let text = format!(
            "{name} window #{} {:.2} s – {:.2} s: {}{note}",
            a.id,
            a.start_ns as f64 * 1e-9,
            a.end_ns as f64 * 1e-9,
            a.label
        );
        self.rec
            .log(
                format!("{v}/events"),
                &rerun::TextLog::new(text).with_level(rerun::TextLogLevel::WARN),
            )
            .map_err(rr)?;
        Ok(())
    }

    /// Sends gathered columns and waits until the sinks have everything — at most
    /// `FLUSH_TIMEOUT` (a viewer that went away must not hold the station).
    pub fn flush(&mut self) -> Result<(), VizError> {
        self.send_batch()?;
        self.rec.flush_with_timeout(FLUSH_TIMEOUT).map_err(rr)
    }
}
