//! Reviewing a saved recording: `ground info` (what is in it) and `ground view` (the same Rerun
//! entities and layout as live, from the file). Times on the command line are seconds from the
//! recording start or absolute UTC times ([`TimeArg`]).

use crate::viz::{ViewerTarget, Viz, VizError, annotation_kind_name};
use serde::Serialize;
use shared::recording::{Loaded, VehicleData};
use shared::time::{format_utc, parse_utc};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum ReviewError {
    #[error(transparent)]
    Recording(#[from] shared::recording::RecordingError),
    #[error(transparent)]
    Viz(#[from] VizError),
    #[error("{0}")]
    Input(String),
}

/// A time given on the command line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TimeArg {
    /// Seconds from the recording start (the vehicle's first onboard stamp).
    FromStart(f64),
    /// An absolute UTC time, ns since the UNIX epoch (mapped to onboard time through the
    /// receive times).
    Unix(i128),
}

impl std::str::FromStr for TimeArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if let Ok(v) = s.parse::<f64>() {
            return if v.is_finite() && v >= 0.0 {
                Ok(Self::FromStart(v))
            } else {
                Err(format!("{s:?}: seconds must be a finite number ≥ 0"))
            };
        }
        parse_utc(s).map(Self::Unix).ok_or_else(|| {
            format!(
                "{s:?}: expected seconds from the recording start (40.5) or a UTC time \
                 (2026-12-14T18:42:40.5Z)"
            )
        })
    }
}

/// Maps command-line times to onboard stamps for one vehicle.
#[derive(Debug, Clone)]
pub struct TimeBase {
    /// The vehicle's first onboard stamp.
    pub start_ns: u64,
    pub end_ns: u64,
    /// (receive unix ns, onboard stamp ns), sorted by receive time.
    pairs: Vec<(u64, u64)>,
}

impl TimeBase {
    pub fn of(v: &VehicleData) -> Self {
        let (start_ns, end_ns) = v.stamp_range_ns().unwrap_or((0, 0));
        let mut pairs: Vec<(u64, u64)> = v
            .states
            .iter()
            .map(|m| (m.log_time_ns, m.msg.stamp_ns))
            .chain(v.gps.iter().map(|m| (m.log_time_ns, m.msg.stamp_ns)))
            .collect();
        pairs.sort_unstable();
        Self {
            start_ns,
            end_ns,
            pairs,
        }
    }

    /// The onboard stamp of a command-line time.
    pub fn resolve(&self, t: TimeArg) -> Result<u64, String> {
        match t {
            TimeArg::FromStart(s) => Ok(self.start_ns + shared::s_to_stamp(s)),
            TimeArg::Unix(ns) => {
                if self.pairs.is_empty() {
                    return Err("the recording has no receive times to map a UTC time to".into());
                }
                let ns = ns.clamp(0, u64::MAX as i128) as u64;
                let i = self.pairs.partition_point(|p| p.0 <= ns);
                let (log, stamp) = self.pairs[i.saturating_sub(1)];
                let first = self.pairs[0].0;
                let last = self.pairs[self.pairs.len() - 1].0;
                if ns + 1_000_000_000 < first || ns > last + 1_000_000_000 {
                    return Err(format!(
                        "{} is outside the recording ({} – {})",
                        format_utc(ns as i64),
                        format_utc(first as i64),
                        format_utc(last as i64)
                    ));
                }
                Ok((stamp as i128 + ns as i128 - log as i128).max(0) as u64)
            }
        }
    }

    /// The onboard stamps of `--from`/`--to` (open ends: the whole recording).
    pub fn window(&self, from: Option<TimeArg>, to: Option<TimeArg>) -> Result<(u64, u64), String> {
        let from_ns = from.map(|t| self.resolve(t)).transpose()?.unwrap_or(0);
        let to_ns = to.map(|t| self.resolve(t)).transpose()?.unwrap_or(u64::MAX);
        if from_ns > to_ns {
            return Err(format!(
                "--from ({:.3} s) is after --to ({:.3} s)",
                self.rel_s(from_ns),
                self.rel_s(to_ns)
            ));
        }
        Ok((from_ns, to_ns))
    }

    /// Seconds from the recording start.
    pub fn rel_s(&self, stamp_ns: u64) -> f64 {
        (stamp_ns as f64 - self.start_ns as f64) * 1e-9
    }
}

/// An annotated window, as `info` and `annotate list` show it.
#[derive(Debug, Clone, Serialize)]
pub struct WindowInfo {
    pub id: u64,
    pub kind: String,
    pub label: String,
    pub note: String,
    /// Seconds from the recording start.
    pub start_s: f64,
    pub end_s: f64,
    pub duration_s: f64,
    pub start_stamp_ns: u64,
    pub end_stamp_ns: u64,
}

#[derive(Debug, Clone, Serialize)]
pub struct ChannelInfo {
    pub key: String,
    pub schema: String,
    pub messages: u64,
    pub rate_hz: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct VehicleInfo {
    /// The recorded run name: the vehicle id, `~N` for its N-th run in this file.
    pub id: String,
    /// The vehicle id (`car1` for `car1~2`).
    pub vehicle: String,
    /// The onboard run id (hex), from its configuration or states.
    pub run_id: Option<String>,
    pub estimator: Option<String>,
    pub source: Option<String>,
    pub onboard_software_version: Option<String>,
    pub start_stamp_ns: u64,
    pub end_stamp_ns: u64,
    pub duration_s: f64,
    pub first_receive_utc: Option<String>,
    pub last_receive_utc: Option<String>,
    pub windows: Vec<WindowInfo>,
    pub events: BTreeMap<String, u64>,
    /// The last GPS epoch's fix state and the estimator's last aiding state.
    pub gps_fixes: u64,
    pub gps_no_fix: u64,
    /// UTC at onboard time 0, from the vehicle's GPS time (ISO 8601), when it was known.
    pub utc_at_stamp0: Option<String>,
    pub config_toml: Option<String>,
}

/// One vehicle's runs in a recording.
#[derive(Debug, Clone, Serialize)]
pub struct VehicleRuns {
    pub vehicle: String,
    /// Recorded run names (`car1`, `car1~2`, …), in order.
    pub runs: Vec<String>,
}

/// The vehicle id of a recorded run name (`car1~2` → `car1`).
pub fn vehicle_of_run(run: &str) -> &str {
    match run.rsplit_once('~') {
        Some((v, n)) if !v.is_empty() && n.parse::<u32>().is_ok() => v,
        _ => run,
    }
}

/// Groups run names by vehicle id, each vehicle's runs by their number (`car1` before `car1~2`
/// before `car1~10`).
pub fn runs_per_vehicle<'a>(runs: impl IntoIterator<Item = &'a str>) -> Vec<VehicleRuns> {
    let mut by: BTreeMap<String, Vec<(u32, String)>> = BTreeMap::new();
    for r in runs {
        let n = r
            .rsplit_once('~')
            .and_then(|(_, n)| n.parse::<u32>().ok())
            .unwrap_or(1);
        by.entry(vehicle_of_run(r).to_string())
            .or_default()
            .push((n, r.to_string()));
    }
    by.into_iter()
        .map(|(vehicle, mut rs)| {
            rs.sort();
            VehicleRuns {
                vehicle,
                runs: rs.into_iter().map(|(_, r)| r).collect(),
            }
        })
        .collect()
}

/// What `ground info` prints.
#[derive(Debug, Clone, Serialize)]
pub struct Info {
    pub path: String,
    pub bytes: u64,
    pub closed_cleanly: bool,
    pub damage: Option<String>,
    pub library: String,
    pub recorder_software_version: Option<String>,
    pub messages: u64,
    pub duration_s: f64,
    pub channels: Vec<ChannelInfo>,
    pub vehicles: Vec<VehicleInfo>,
    /// Per vehicle id, its recorded runs in order.
    pub runs: Vec<VehicleRuns>,
    pub foreign_messages: u64,
    pub decode_problems: shared::recording::Problems,
}

/// The windows of a vehicle, sorted by start.
pub fn windows(v: &VehicleData) -> Vec<WindowInfo> {
    let tb = TimeBase::of(v);
    let mut out: Vec<WindowInfo> = v
        .annotations
        .iter()
        .map(|a| {
            let a = &a.msg;
            WindowInfo {
                id: a.id,
                kind: annotation_kind_name(a.kind).into(),
                label: a.label.clone(),
                note: a.note.clone(),
                start_s: tb.rel_s(a.start_ns),
                end_s: tb.rel_s(a.end_ns),
                duration_s: (a.end_ns.saturating_sub(a.start_ns)) as f64 * 1e-9,
                start_stamp_ns: a.start_ns,
                end_stamp_ns: a.end_ns,
            }
        })
        .collect();
    out.sort_by_key(|w| (w.start_stamp_ns, w.id));
    out
}

pub fn info(l: &Loaded) -> Info {
    let vehicles = l
        .vehicles
        .iter()
        .map(|(id, v)| {
            let (start, end) = v.stamp_range_ns().unwrap_or((0, 0));
            let mut events = BTreeMap::new();
            for e in &v.events {
                let name = serde_json::to_value(e.msg.kind)
                    .ok()
                    .and_then(|x| x.as_str().map(str::to_string))
                    .unwrap_or_default();
                *events.entry(name).or_insert(0) += 1;
            }
            let logs = v.states.iter().map(|m| m.log_time_ns);
            let config = v.configs.last().map(|c| &c.msg);
            VehicleInfo {
                id: id.clone(),
                vehicle: vehicle_of_run(id).to_string(),
                run_id: config
                    .map(|c| c.run_id)
                    .or_else(|| v.states.first().map(|m| m.msg.run_id))
                    .filter(|r| *r != 0)
                    .map(|r| format!("{r:016x}")),
                estimator: v.estimator().map(str::to_string),
                source: config.map(|c| c.source.clone()),
                onboard_software_version: config.map(|c| c.software_version.clone()),
                start_stamp_ns: start,
                end_stamp_ns: end,
                duration_s: (end - start) as f64 * 1e-9,
                first_receive_utc: logs.clone().min().map(|t| format_utc(t as i64)),
                last_receive_utc: logs.max().map(|t| format_utc(t as i64)),
                windows: windows(v),
                events,
                gps_fixes: v.gps.iter().filter(|g| g.msg.valid).count() as u64,
                gps_no_fix: v.gps.iter().filter(|g| !g.msg.valid).count() as u64,
                utc_at_stamp0: v
                    .configs
                    .iter()
                    .find_map(|c| c.msg.utc_at_stamp0_unix_ns)
                    .map(format_utc),
                config_toml: config.map(|c| c.config_toml.clone()),
            }
        })
        .collect::<Vec<_>>();
    let duration_s = vehicles
        .iter()
        .map(|v| v.duration_s)
        .fold(0.0_f64, f64::max);
    Info {
        path: l.facts.path.clone(),
        bytes: l.facts.bytes,
        closed_cleanly: l.facts.closed_cleanly,
        damage: l.facts.damage.clone(),
        library: l.facts.library.clone(),
        recorder_software_version: l.recording_meta("software_version").map(str::to_string),
        messages: l.facts.messages,
        duration_s,
        channels: l
            .channels
            .values()
            .map(|c| ChannelInfo {
                key: c.key.clone(),
                schema: c.schema.clone(),
                messages: c.messages,
                rate_hz: c.rate_hz(),
            })
            .collect(),
        runs: runs_per_vehicle(vehicles.iter().map(|v| v.id.as_str())),
        vehicles,
        foreign_messages: l.foreign_messages,
        decode_problems: l.problems.clone(),
    }
}

/// The file's state in one line (shared by info and view).
pub fn file_state(l: &Loaded) -> String {
    if l.facts.closed_cleanly {
        match &l.facts.repaired {
            Some(d) => format!("closed cleanly; REPAIRED from a damaged recording ({d})"),
            None => "closed cleanly".into(),
        }
    } else {
        format!(
            "TRUNCATED — not closed by the recorder (killed or crashed?); {}",
            l.facts.damage.as_deref().unwrap_or("no footer")
        )
    }
}

/// Windows as text lines.
pub fn format_windows(ws: &[WindowInfo]) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    if ws.is_empty() {
        out.push_str("    (no windows)\n");
    }
    for w in ws {
        let _ = write!(
            out,
            "    #{:<3} {:<10} {:>9.3} – {:>9.3} s ({:>7.3} s)  {}",
            w.id, w.kind, w.start_s, w.end_s, w.duration_s, w.label
        );
        if !w.note.is_empty() {
            let _ = write!(out, "  — {}", w.note);
        }
        out.push('\n');
    }
    out
}

pub fn format_info(i: &Info, l: &Loaded, show_config: bool) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{}  {:.2} MB, {} messages, {:.3} s",
        i.path,
        i.bytes as f64 / 1e6,
        i.messages,
        i.duration_s
    );
    let _ = writeln!(out, "  file: {}", file_state(l));
    let _ = writeln!(
        out,
        "  written by {}{}",
        i.library,
        l.recording_meta("start_unix_ns")
            .and_then(|s| s.parse::<u64>().ok())
            .map_or(String::new(), |t| format!(
                ", recording started {}",
                format_utc(t as i64)
            ))
    );
    let _ = writeln!(out, "  runs per vehicle:");
    for vr in &i.runs {
        let runs: Vec<String> = vr
            .runs
            .iter()
            .filter_map(|r| i.vehicles.iter().find(|v| &v.id == r))
            .map(|v| {
                format!(
                    "{} (run {}, {}, {:.1} s)",
                    v.id,
                    v.run_id.as_deref().unwrap_or("?"),
                    v.estimator.as_deref().unwrap_or("?"),
                    v.duration_s
                )
            })
            .collect();
        let _ = writeln!(
            out,
            "    {}: {} run{} — {}",
            vr.vehicle,
            runs.len(),
            if runs.len() == 1 { "" } else { "s" },
            runs.join(", ")
        );
    }
    let _ = writeln!(out, "  channels:");
    for c in &i.channels {
        let _ = writeln!(
            out,
            "    {:<34} {:<23} {:>9} msgs {:>9.1} Hz",
            c.key, c.schema, c.messages, c.rate_hz
        );
    }
    if i.foreign_messages > 0 {
        let _ = writeln!(
            out,
            "  {} messages on channels that are not ours (not decoded)",
            i.foreign_messages
        );
    }
    if i.decode_problems.count > 0 {
        let _ = writeln!(
            out,
            "  {} messages could not be decoded, first:",
            i.decode_problems.count
        );
        for p in i.decode_problems.first.iter().take(5) {
            let _ = writeln!(out, "    {} message #{}: {}", p.key, p.index, p.message);
        }
    }
    for v in &i.vehicles {
        let _ = writeln!(
            out,
            "  vehicle {}: estimator {}, source {}, onboard {}",
            v.id,
            v.estimator.as_deref().unwrap_or("?"),
            v.source.as_deref().unwrap_or("?"),
            v.onboard_software_version.as_deref().unwrap_or("?")
        );
        let _ = writeln!(
            out,
            "    onboard time {:.3} – {:.3} s ({:.3} s); received {} – {}",
            v.start_stamp_ns as f64 * 1e-9,
            v.end_stamp_ns as f64 * 1e-9,
            v.duration_s,
            v.first_receive_utc.as_deref().unwrap_or("?"),
            v.last_receive_utc.as_deref().unwrap_or("?")
        );
        let _ = writeln!(
            out,
            "    GPS epochs: {} with fix, {} without",
            v.gps_fixes, v.gps_no_fix
        );
        if let Some(u) = &v.utc_at_stamp0 {
            let _ = writeln!(out, "    UTC at onboard time 0: {u} (GPS time)");
        }
        let events: Vec<String> = v.events.iter().map(|(k, n)| format!("{k} {n}")).collect();
        let _ = writeln!(out, "    events: {}", events.join(", "));
        let _ = writeln!(out, "    windows (seconds from the recording start):");
        out.push_str(&format_windows(&v.windows));
        match (&v.config_toml, show_config) {
            (Some(c), true) => {
                let _ = writeln!(out, "    configuration:");
                for line in c.lines() {
                    let _ = writeln!(out, "      {line}");
                }
            }
            (Some(c), false) => {
                let _ = writeln!(
                    out,
                    "    configuration: {} lines of TOML (--config shows it)",
                    c.lines().count()
                );
            }
            (None, _) => {
                let _ = writeln!(out, "    configuration: not recorded");
            }
        }
    }
    out
}

/// What `ground view` does.
#[derive(Debug, Clone)]
pub struct ViewOptions {
    pub rrd: Option<PathBuf>,
    pub viewer: ViewerTarget,
    pub from: Option<TimeArg>,
    pub to: Option<TimeArg>,
    pub progress: bool,
    /// The served web viewer (`--web`) the recording also goes to.
    pub web: Option<std::sync::Arc<crate::web::WebStation>>,
}

/// Counts of a conversion.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ViewSummary {
    pub states: u64,
    pub references: u64,
    pub events: u64,
    pub windows: u64,
}

/// Streams the recording into Rerun: the entities and blueprint of the live station (with
/// several vehicles, a tab each).
pub fn view(l: &Loaded, opts: &ViewOptions) -> Result<ViewSummary, ReviewError> {
    let Some(mut viz) = Viz::open(
        "spinatt",
        &opts.viewer,
        opts.rrd.as_deref(),
        opts.web.as_deref(),
    )?
    else {
        return Err(ReviewError::Input(
            "nothing to send to: give --rrd FILE, --viewer spawn|URL or --web".into(),
        ));
    };
    viz = viz.batched();
    if l.vehicles.len() > 1 {
        // A tab per vehicle (no status panel: that is the live station's view now).
        viz.set_fleet(false);
    }
    let total: u64 = l
        .vehicles
        .values()
        .map(|v| (v.states.len() + v.references.len() + v.events.len()) as u64)
        .sum();
    let pb = if opts.progress {
        crate::progress_bar(total, "converting")
    } else {
        indicatif::ProgressBar::hidden()
    };
    let mut summary = ViewSummary::default();
    for (vid, v) in &l.vehicles {
        let (from, to) = TimeBase::of(v)
            .window(opts.from, opts.to)
            .map_err(ReviewError::Input)?;
        let inside = |s: u64| s >= from && s <= to;
        // Per stamp: references before states (the error needs the reference), events last.
        let mut order: Vec<(u64, u8, usize)> =
            Vec::with_capacity(v.states.len() + v.references.len() + v.events.len());
        order.extend(
            v.references
                .iter()
                .enumerate()
                .map(|(i, m)| (m.msg.stamp_ns, 0, i)),
        );
        order.extend(
            v.states
                .iter()
                .enumerate()
                .map(|(i, m)| (m.msg.stamp_ns, 1, i)),
        );
        order.extend(
            v.events
                .iter()
                .enumerate()
                .map(|(i, m)| (m.msg.stamp_ns, 2, i)),
        );
        order.sort_unstable();
        for (stamp, kind, i) in order {
            pb.inc(1);
            if !inside(stamp) {
                continue;
            }
            match kind {
                0 => {
                    let m = &v.references[i];
                    viz.reference(vid, &m.msg, m.log_time_ns)?;
                    summary.references += 1;
                }
                1 => {
                    let m = &v.states[i];
                    viz.state(vid, &m.msg, m.log_time_ns)?;
                    summary.states += 1;
                }
                _ => {
                    let m = &v.events[i];
                    viz.event(vid, &m.msg, m.log_time_ns)?;
                    summary.events += 1;
                }
            }
        }
        for a in &v.annotations {
            if a.msg.end_ns >= from && a.msg.start_ns <= to {
                viz.annotation(vid, &a.msg, a.log_time_ns)?;
                summary.windows += 1;
            }
        }
    }
    pb.set_message("writing");
    viz.flush()?;
    pb.finish_and_clear();
    Ok(summary)
}

/// The default `.rrd` beside a recording.
pub fn default_rrd(mcap: &Path) -> PathBuf {
    mcap.with_extension("rrd")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_group_by_vehicle_in_run_order() {
        let g = runs_per_vehicle(["car2", "car1~10", "car1", "car1~2", "odd~x"]);
        let got: Vec<(String, Vec<String>)> = g.into_iter().map(|v| (v.vehicle, v.runs)).collect();
        let want = [
            ("car1", vec!["car1", "car1~2", "car1~10"]),
            ("car2", vec!["car2"]),
            ("odd~x", vec!["odd~x"]),
        ];
        assert_eq!(got.len(), want.len());
        for ((v, rs), (wv, wrs)) in got.iter().zip(want) {
            assert_eq!(v, wv);
            assert_eq!(rs, &wrs);
        }
    }

    #[test]
    fn utc_round_trips() {
        assert!("40.5".parse::<TimeArg>() == Ok(TimeArg::FromStart(40.5)));
        assert!("-1".parse::<TimeArg>().is_err());
        assert!("yesterday".parse::<TimeArg>().is_err());
    }

    #[test]
    fn utc_times_map_through_receive_times() {
        let tb = TimeBase {
            start_ns: 5_000_000_000,
            end_ns: 15_000_000_000,
            pairs: vec![
                (1_000_000_000_000, 5_000_000_000),
                (1_010_000_000_000, 15_000_000_000),
            ],
        };
        assert_eq!(tb.resolve(TimeArg::FromStart(2.0)), Ok(7_000_000_000));
        assert_eq!(
            tb.resolve(TimeArg::Unix(1_003_000_000_000)),
            Ok(8_000_000_000)
        );
        assert!(tb.resolve(TimeArg::Unix(2_000_000_000_000)).is_err());
    }
}
