//! `ground record`: subscribes to one vehicle or all, records every message to MCAP, detects
//! GPS-outage and link-loss windows, streams to Rerun and prints a live status line.

mod reask;

use crate::viz::{ViewerTarget, Viz, VizError};
use reask::HeldGap;
use shared::foxglove::Source;
use shared::keys::{VehicleKeys, alive_subscription, parse_alive, parse_key, subscription};
use shared::mcap_out::{McapOut, McapOutError};
use shared::messages::{
    AnnotationKind, AnnotationMsg, Decoded, EventKind, EventMsg, RejectedMsg, Severity, Topic,
    base64,
};
use shared::stats::LatencyHistogram;
use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error(transparent)]
    Mcap(#[from] McapOutError),
    #[error(transparent)]
    Viz(#[from] VizError),
    #[error("zenoh: {0}")]
    Zenoh(String),
}

/// What to record.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    pub prefix: String,
    /// `None`: every vehicle.
    pub vehicle: Option<String>,
    pub mcap: PathBuf,
    pub rrd: Option<PathBuf>,
    pub viewer: ViewerTarget,
    /// Print the live status line.
    pub status: bool,
    /// Overwrite an existing file (otherwise refused).
    pub force: bool,
    /// Lines on standard input mark windows: Enter starts one (the text typed is its label),
    /// Enter again ends it (the text is its note).
    pub terminal_marks: bool,
    /// The served web viewer (`--web`) the stream also goes to.
    pub web: Option<std::sync::Arc<crate::web::WebStation>>,
    /// The live Foxglove server (`--foxglove-ws`) every message written is also served on.
    pub foxglove: Option<std::sync::Arc<crate::foxglove_ws::FoxgloveLive>>,
}

/// Per-run tracking: GPS windows, link loss, sequence numbers. A run is one `onboard run` of
/// one vehicle id; the first is recorded under the vehicle id, later ones (a restart, or a
/// second onboard publishing under the same id) as `<vehicle>~2`, `~3`, ….
#[derive(Debug, Default)]
struct Track {
    run_id: u64,
    gps_valid: Option<bool>,
    outage_start_ns: Option<u64>,
    link_lost_at_ns: Option<u64>,
    last_stamp_ns: u64,
    last_seq: HashMap<Topic, u64>,
    /// The stamp of each topic's latest message (where a gap in that topic starts).
    last_topic_stamp: HashMap<Topic, u64>,
    /// The log (receive) time of each topic's latest message (where a gap's refills go).
    last_topic_receive_ns: HashMap<Topic, u64>,
    annotation_seq: u64,
    recorder_seq: u64,
    rejected_seq: u64,
    estimator: Option<String>,
    gps_status: String,
    dropped: u64,
    config_written: bool,
    utc_written: bool,
    /// Its liveliness token is there.
    alive: bool,
    /// The vehicle announced the end of its run: losing its liveliness then is not link loss.
    finished: bool,
    /// Messages that came after a later one of their key (reordered or recovered).
    late: u64,
    /// Recorder wall time the link was lost at: the last message's arrival (a link cut with no
    /// reset is noticed only when zenoh's lease runs out, seconds after the data stopped).
    lost_wall_ns: u64,
    /// Recorder wall time the run's latest message arrived.
    last_receive_unix_ns: u64,
    /// The link is back; messages of the time it was down are being recovered.
    recovering: Option<Recovery>,
    /// (onboard acquisition wall time, stamp) of the run's first and latest state: how fast
    /// its stamps advance against wall time (a replay may run faster than real time).
    first_state: Option<(u64, u64)>,
    latest_state: Option<(u64, u64)>,
    /// The estimator's mode in its latest state.
    mode: Option<shared::messages::Mode>,
    /// Since the last fleet status: states, and the sum and count of their live latencies.
    window_states: u64,
    window_latency_ns: u64,
    window_latency_n: u64,
}

/// A link-loss window whose link is back: the messages stamped within it are counted as they
/// are recovered (zenoh-ext's subscriber queries the publishers' caches), then it is closed.
#[derive(Debug, Clone, Copy)]
struct Recovery {
    start_ns: u64,
    end_ns: u64,
    down_ns: u64,
    back_wall_ns: u64,
    recovered: u64,
    lost: u64,
}

/// A recovering window closes on a live message this long after the link came back, on the
/// recorder's clock and on the run's stamps both: a recorder working through the recovered
/// backlog takes in the first live messages seconds after the link's return, and a
/// liveliness that drops and returns again as the reconnection settles, seen meanwhile,
/// belongs to the same window.
const RECOVERY_SETTLE_NS: u64 = 3_000_000_000;

impl Track {
    /// Stamp nanoseconds per wall nanosecond (1 for a real-time run).
    fn stamp_rate(&self) -> f64 {
        match (self.first_state, self.latest_state) {
            (Some((w0, s0)), Some((w1, s1))) if w1 > w0 + 1_000_000_000 && s1 > s0 => {
                ((s1 - s0) as f64 / (w1 - w0) as f64).clamp(1e-3, 1e6)
            }
            _ => 1.0,
        }
    }
}

/// Counts and figures at the end of a recording.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RecordSummary {
    pub messages: BTreeMap<String, u64>,
    pub annotations: Vec<AnnotationMsg>,
    /// Live delivery: acquisition (onboard wall clock) to receive, of states neither recovered
    /// after a link drop nor acquired before the recorder started.
    pub latency_p50_ms: Option<f64>,
    pub latency_p99_ms: Option<f64>,
    pub sequence_gaps: u64,
    pub onboard_dropped: u64,
    /// Payloads refused (written to the `rejected` channels instead).
    pub rejected: u64,
    /// Messages that came after a later one of their key.
    pub late: u64,
    /// Messages of link-loss windows recovered from the publishers' caches.
    pub recovered: u64,
    /// Samples zenoh-ext reported as missed, less those the recorder then got by asking the
    /// caches again (`refilled`).
    pub unrecovered: u64,
    /// Messages of sequence gaps zenoh-ext's recovery left that the recorder got by asking
    /// the publishers' caches again (zenoh issue #2767; see `record/reask.rs`).
    pub refilled: u64,
    /// Recorded runs per vehicle id (`car1`, `car1~2`, …).
    pub runs: BTreeMap<String, Vec<String>>,
    pub duration_s: f64,
    /// The most samples that waited in the receive queue ([`RECEIVE_QUEUE`]): how far the
    /// recorder fell behind the link.
    pub max_backlog: usize,
}

/// The recorder: everything but the network.
pub struct Recorder {
    prefix: String,
    mcap: McapOut,
    viz: Option<Viz>,
    /// Recorded run name → its tracking.
    tracks: HashMap<String, Track>,
    /// Vehicle id → its runs (run id, recorded name), in order of appearance.
    runs: HashMap<String, Vec<(u64, String)>>,
    latency: LatencyHistogram,
    /// (vehicle, window).
    annotations: Vec<(String, AnnotationMsg)>,
    sequence_gaps: u64,
    rejected: u64,
    recovered: u64,
    /// Shared with the sample-miss listener.
    pub unrecovered: std::sync::Arc<std::sync::atomic::AtomicU64>,
    /// Gaps waiting for their messages from the publishers' caches ([`reask`]).
    held_gaps: Vec<HeldGap>,
    /// Messages of those gaps that came.
    refilled: u64,
    next_annotation_id: u64,
    /// A window opened in the terminal: its label and each live run's onboard time at the start.
    terminal_window: Option<(String, Vec<(String, u64)>)>,
    started: Instant,
    started_unix_ns: u64,
    last_status: Instant,
    status_count: u64,
    status: bool,
    status_every: Duration,
    /// Recording every vehicle: the viewer shows a fleet status panel, rebuilt every
    /// [`FLEET_EVERY`] by [`Recorder::tick`].
    fleet: bool,
    last_fleet: Instant,
}

/// How often the fleet status panel is rebuilt.
const FLEET_EVERY: Duration = Duration::from_secs(1);

fn unix_ns() -> u64 {
    onboard::telemetry::unix_ns()
}

/// A sequence number further ahead than this within one run is not a link loss.
const MAX_SEQ_JUMP: u64 = 1_000_000;
/// A stamp further ahead of the run's last than this is not a time the run could reach.
const MAX_STAMP_JUMP_NS: u64 = 3_600_000_000_000;

impl Recorder {
    pub fn new(opts: &RecordOptions) -> Result<Self, RecordError> {
        let mut mcap = if opts.force {
            McapOut::create(&opts.mcap, crate::WRITER)?
        } else {
            McapOut::create_new(&opts.mcap, crate::WRITER)?
        };
        let mut meta = BTreeMap::new();
        meta.insert("software_version".into(), env!("CARGO_PKG_VERSION").into());
        meta.insert("start_unix_ns".into(), unix_ns().to_string());
        meta.insert("prefix".into(), opts.prefix.clone());
        meta.insert(
            "vehicle".into(),
            opts.vehicle.clone().unwrap_or_else(|| "all".into()),
        );
        mcap.metadata("recording", meta)?;
        mcap.flush()?;
        if let Some(live) = &opts.foxglove {
            mcap.set_tap(live.tap());
        }
        let mut viz = Viz::open(
            "spinatt",
            &opts.viewer,
            opts.rrd.as_deref(),
            opts.web.as_deref(),
        )?;
        let fleet = opts.vehicle.is_none();
        if fleet && let Some(v) = viz.as_mut() {
            v.set_fleet(true);
        }
        Ok(Self {
            prefix: opts.prefix.clone(),
            mcap,
            viz,
            tracks: HashMap::new(),
            runs: HashMap::new(),
            latency: LatencyHistogram::default(),
            annotations: Vec::new(),
            sequence_gaps: 0,
            rejected: 0,
            recovered: 0,
            unrecovered: Default::default(),
            held_gaps: Vec::new(),
            refilled: 0,
            next_annotation_id: 1,
            terminal_window: None,
            started: Instant::now(),
            started_unix_ns: unix_ns(),
            last_status: Instant::now(),
            status_count: 0,
            status: opts.status,
            fleet,
            last_fleet: Instant::now(),
            status_every: {
                use std::io::IsTerminal as _;
                Duration::from_secs(if std::io::stderr().is_terminal() {
                    1
                } else {
                    10
                })
            },
        })
    }

    /// The recorded name of a run already seen.
    fn known_run(&self, vehicle: &str, run_id: u64) -> Option<String> {
        self.runs.get(vehicle).and_then(|runs| {
            runs.iter()
                .find(|(r, _)| *r == run_id)
                .map(|(_, name)| name.clone())
        })
    }

    /// The recorded name of a vehicle's run (a new run gets the next `~N`, and an event says
    /// whether it is a restart or a second publisher).
    fn run_of(&mut self, vehicle: &str, run_id: u64) -> Result<String, RecordError> {
        if let Some(name) = self.known_run(vehicle, run_id) {
            return Ok(name);
        }
        let runs = self.runs.entry(vehicle.to_string()).or_default();
        let n = runs.len() + 1;
        let name = if n == 1 {
            vehicle.to_string()
        } else {
            format!("{vehicle}~{n}")
        };
        let previous = runs.last().cloned();
        runs.push((run_id, name.clone()));
        self.tracks.entry(name.clone()).or_default().run_id = run_id;
        if let Some((prev_run, prev_name)) = previous {
            let live = self
                .tracks
                .get(&prev_name)
                .is_some_and(|t| t.alive && !t.finished);
            let (kind, severity, text) = if live {
                (
                    EventKind::SecondPublisher,
                    Severity::Error,
                    format!(
                        "a second publisher of vehicle id {vehicle:?} (run {run_id:016x}) while run \
                         {prev_run:016x} is live: recorded apart as {name}"
                    ),
                )
            } else {
                (
                    EventKind::NewRun,
                    Severity::Info,
                    format!("{vehicle} started a new run {run_id:016x}: recorded as {name}"),
                )
            };
            self.recorder_event(&name, kind, severity, text.clone())?;
            self.recorder_event(&prev_name, kind, severity, text)?;
        }
        Ok(name)
    }

    /// Writes a message of the recorder's own (`recorder`, `rejected`, `annotation`) to
    /// `<prefix>/<run>/<topic>`, received now.
    fn write_own<T: serde::Serialize>(
        &mut self,
        run: &str,
        topic: Topic,
        seq: u64,
        stamp_ns: u64,
        m: &T,
    ) -> Result<(), RecordError> {
        let key = VehicleKeys::new(&self.prefix, run).topic(topic);
        let data = serde_json::to_vec(m).unwrap_or_default();
        self.mcap
            .write(&key, topic, seq, unix_ns(), stamp_ns, &data)?;
        Ok(())
    }

    /// Writes what the recorder noticed to `<prefix>/<run>/recorder` (and the viewer's log).
    fn recorder_event(
        &mut self,
        run: &str,
        kind: EventKind,
        severity: Severity,
        text: String,
    ) -> Result<(), RecordError> {
        let track = self.tracks.entry(run.to_string()).or_default();
        let m = EventMsg {
            stamp_ns: track.last_stamp_ns,
            seq: track.recorder_seq,
            run_id: track.run_id,
            kind,
            severity,
            text,
        };
        track.recorder_seq += 1;
        self.write_own(run, Topic::Recorder, m.seq, m.stamp_ns, &m)?;
        if let Some(viz) = self.viz.as_mut() {
            viz.event(run, &m, unix_ns())?;
        }
        Ok(())
    }

    /// A payload that cannot be taken: to `<prefix>/<run>/rejected` with the reason; nothing
    /// else (no channel of its type, no window, no sequence tracking).
    fn reject(
        &mut self,
        run: &str,
        key: &str,
        payload: &[u8],
        reason: String,
    ) -> Result<(), RecordError> {
        self.rejected += 1;
        let track = self.tracks.entry(run.to_string()).or_default();
        let m = RejectedMsg {
            stamp_ns: track.last_stamp_ns,
            seq: track.rejected_seq,
            run_id: track.run_id,
            key: key.to_string(),
            reason: reason.clone(),
            payload_base64: base64(payload),
            bytes: payload.len() as u64,
        };
        let first = track.rejected_seq == 0;
        track.rejected_seq += 1;
        self.write_own(run, Topic::Rejected, m.seq, m.stamp_ns, &m)?;
        if first {
            self.recorder_event(
                run,
                EventKind::PayloadRejected,
                Severity::Warn,
                format!(
                    "payload on {key} refused: {reason} (this and later ones: the rejected channel)"
                ),
            )?;
        }
        Ok(())
    }

    fn annotate(
        &mut self,
        vehicle: &str,
        kind: AnnotationKind,
        start_ns: u64,
        end_ns: u64,
        label: String,
    ) -> Result<(), RecordError> {
        self.annotate_with_note(vehicle, kind, start_ns, end_ns, label, String::new())
    }

    /// A window into the recording (its own id and sequence number) and the viewer.
    fn annotate_with_note(
        &mut self,
        vehicle: &str,
        kind: AnnotationKind,
        start_ns: u64,
        end_ns: u64,
        label: String,
        note: String,
    ) -> Result<(), RecordError> {
        let track = self.tracks.entry(vehicle.to_string()).or_default();
        let a = AnnotationMsg {
            stamp_ns: end_ns,
            seq: track.annotation_seq,
            run_id: track.run_id,
            id: self.next_annotation_id,
            start_ns,
            end_ns,
            kind,
            label,
            note,
        };
        track.annotation_seq += 1;
        self.next_annotation_id += 1;
        self.write_own(vehicle, Topic::Annotation, a.seq, a.stamp_ns, &a)?;
        if let Some(viz) = self.viz.as_mut() {
            viz.annotation(vehicle, &a, unix_ns())?;
        }
        self.annotations.push((vehicle.to_string(), a));
        Ok(())
    }

    /// A line typed in the recorder's terminal: opens a window at every live run's latest
    /// onboard time (the text its label), or closes the open one (the text its note, with who
    /// marked it). Returns what to tell the engineer.
    pub fn terminal_mark(&mut self, line: &str) -> Result<String, RecordError> {
        let text = line.trim().to_string();
        let Some((label, starts)) = self.terminal_window.take() else {
            let starts: Vec<(String, u64)> = self
                .tracks
                .iter()
                .filter(|(_, t)| t.latest_state.is_some() && !t.finished)
                .map(|(run, t)| (run.clone(), t.last_stamp_ns))
                .collect();
            if starts.is_empty() {
                return Ok("no live run to mark yet".into());
            }
            let label = if text.is_empty() {
                "marked".into()
            } else {
                text
            };
            let msg = format!(
                "window {label:?} started at {} (Enter ends it; text typed first is its note)",
                starts
                    .iter()
                    .map(|(r, s)| format!("{r} {:.2} s", *s as f64 * 1e-9))
                    .collect::<Vec<_>>()
                    .join(", ")
            );
            self.terminal_window = Some((label, starts));
            return Ok(msg);
        };
        let by = format!(
            "marked in the recorder's terminal by {}",
            crate::mark::who()
        );
        let note = if text.is_empty() {
            by
        } else {
            format!("{text} ({by})")
        };
        let mut done = Vec::new();
        for (run, start_ns) in starts {
            let end_ns = self
                .tracks
                .get(&run)
                .map_or(start_ns, |t| t.last_stamp_ns.max(start_ns));
            self.annotate_with_note(
                &run,
                AnnotationKind::User,
                start_ns,
                end_ns,
                label.clone(),
                note.clone(),
            )?;
            done.push(format!(
                "{run} {:.2}–{:.2} s",
                start_ns as f64 * 1e-9,
                end_ns as f64 * 1e-9
            ));
        }
        Ok(format!("window {label:?} recorded: {}", done.join(", ")))
    }

    /// Liveliness of a vehicle's run changed (a token `<prefix>/<vehicle>/alive/<run>`). A
    /// loss opens a link-loss window; the run's return starts the recovery of what it sent
    /// meanwhile, and the window closes once that has come (see [`Recovery`]). A loss after
    /// the run announced its end is no link loss.
    pub fn liveliness(
        &mut self,
        vehicle: &str,
        run_id: u64,
        alive: bool,
    ) -> Result<(), RecordError> {
        let run = self.run_of(vehicle, run_id)?;
        let now = unix_ns();
        let track = self.tracks.entry(run.clone()).or_default();
        track.alive = alive;
        if !alive {
            if track.link_lost_at_ns.is_none() && !track.finished {
                track.link_lost_at_ns = Some(track.last_stamp_ns);
                // Lost again before the last recovery settled (zenoh's liveliness can also
                // drop and return at once while a reconnection settles): that window goes on,
                // down again from when the link last came back at the earliest.
                let back_wall_ns = track.recovering.map_or(0, |r| r.back_wall_ns);
                track.lost_wall_ns = if track.last_receive_unix_ns > 0 {
                    track.last_receive_unix_ns.max(back_wall_ns).min(now)
                } else {
                    now
                };
            }
        } else if let Some(start) = track.link_lost_at_ns.take() {
            let down_ns = now.saturating_sub(track.lost_wall_ns);
            let span = (down_ns as f64 * track.stamp_rate()) as u64;
            let end_ns = start.saturating_add(span);
            match track.recovering.as_mut() {
                Some(r) => {
                    r.end_ns = r.end_ns.max(end_ns);
                    r.down_ns += down_ns;
                    r.back_wall_ns = now;
                }
                None => {
                    track.recovering = Some(Recovery {
                        start_ns: start,
                        end_ns,
                        down_ns,
                        back_wall_ns: now,
                        recovered: 0,
                        lost: 0,
                    });
                }
            }
        }
        Ok(())
    }

    /// Writes a recovering window with what came of it.
    fn close_recovery(&mut self, run: &str) -> Result<(), RecordError> {
        let Some(r) = self.tracks.get_mut(run).and_then(|t| t.recovering.take()) else {
            return Ok(());
        };
        self.recovered += r.recovered;
        let label = format!(
            "link down {:.1} s: {} messages recovered, {} lost",
            r.down_ns as f64 * 1e-9,
            r.recovered,
            r.lost
        );
        self.annotate(run, AnnotationKind::LinkLoss, r.start_ns, r.end_ns, label)
    }

    /// `count` messages of `topic` within `window` (stamps) are lost: counted, annotated, and
    /// added to the run's recovering window.
    fn lost(
        &mut self,
        run: &str,
        topic: Topic,
        count: u64,
        (start_ns, end_ns): (u64, u64),
    ) -> Result<(), RecordError> {
        self.sequence_gaps += count;
        if let Some(r) = self.tracks.get_mut(run).and_then(|t| t.recovering.as_mut()) {
            r.lost += count;
        }
        self.annotate(
            run,
            AnnotationKind::LinkLoss,
            start_ns,
            end_ns,
            format!("{count} {} messages lost", topic.name()),
        )
    }

    /// Ends the held gaps that are filled or past their hold: what is still missing is lost.
    fn settle_gaps(&mut self, now_unix_ns: u64) -> Result<(), RecordError> {
        let (done, held): (Vec<HeldGap>, Vec<HeldGap>) = std::mem::take(&mut self.held_gaps)
            .into_iter()
            .partition(|g| g.remaining == 0 || now_unix_ns >= g.deadline_unix_ns);
        self.held_gaps = held;
        // What a cache no longer held of a run's beginning is not lost: the recorder started
        // later than the run.
        for g in done
            .into_iter()
            .filter(|g| g.remaining > 0 && !g.start_of_run)
        {
            self.lost(&g.run, g.topic, g.remaining, (g.start_ns, g.end_ns))?;
        }
        Ok(())
    }

    /// The key a message of `run` that came on `key` from `vehicle` is recorded under: its
    /// own for the vehicle's first run, `<prefix>/<vehicle>~N/<topic>` for a later one.
    fn recorded_key(&self, key: &str, vehicle: &str, run: &str, topic: Topic) -> String {
        if run == vehicle {
            key.to_string()
        } else {
            VehicleKeys::new(&self.prefix, run).topic(topic)
        }
    }

    /// The caches to ask now for the messages of held gaps (one selector per key).
    pub fn reasks_due(&mut self, now_unix_ns: u64) -> Vec<String> {
        let mut keys: Vec<String> = Vec::new();
        for g in &mut self.held_gaps {
            if g.ask_due(now_unix_ns) && !keys.contains(&g.key) {
                keys.push(g.key.clone());
            }
        }
        keys.iter().map(|k| reask::cache_selector(k)).collect()
    }

    /// A message a cache sent again: recorded if a held gap misses it, otherwise ignored
    /// (the recording has it). It is not checked as a live message is: only what decodes
    /// as a message of a known run, at a missing sequence number, is written.
    pub fn refill(&mut self, key: &str, payload: &[u8]) -> Result<(), RecordError> {
        let Some((vehicle, topic_name)) = parse_key(&self.prefix, key) else {
            return Ok(());
        };
        let Some(topic) = Topic::from_name(topic_name).filter(|t| t.from_network()) else {
            return Ok(());
        };
        let Ok(decoded) = Decoded::from_json(topic, payload) else {
            return Ok(());
        };
        let header = decoded.header();
        let Some(run) = self.known_run(vehicle, header.run_id) else {
            return Ok(());
        };
        let Some(log_time_ns) = self
            .held_gaps
            .iter_mut()
            .find_map(|g| g.take(&run, topic, header.seq))
        else {
            return Ok(());
        };
        let out_key = self.recorded_key(key, vehicle, &run, topic);
        self.mcap.write_decoded(
            &out_key,
            topic,
            header.seq,
            log_time_ns,
            header.stamp_ns,
            payload,
            Source::of(&decoded),
        )?;
        self.refilled += 1;
        match self
            .tracks
            .get_mut(&run)
            .and_then(|t| t.recovering.as_mut())
        {
            Some(r) if header.stamp_ns > r.start_ns && header.stamp_ns <= r.end_ns => {
                r.recovered += 1;
            }
            _ => self.recovered += 1,
        }
        Ok(())
    }

    /// One message from the network. It is decoded and checked before anything else: what
    /// fails goes to the `rejected` channel; the rest is recorded under its run.
    pub fn message(
        &mut self,
        key: &str,
        payload: &[u8],
        receive_unix_ns: u64,
    ) -> Result<(), RecordError> {
        let Some((vehicle, topic_name)) = parse_key(&self.prefix, key) else {
            return Ok(());
        };
        let vehicle = vehicle.to_string();
        let decoded = match Topic::from_name(topic_name) {
            None => Err(format!("no topic {topic_name:?}")),
            Some(t) if !t.from_network() => {
                Err(format!("only the ground station writes {topic_name}"))
            }
            Some(t) => Decoded::from_json(t, payload).map(|d| (t, d)),
        };
        let (topic, decoded) = match decoded {
            Ok(d) => d,
            // Which run it claims is unknown: it goes under the vehicle id it came on.
            Err(reason) => return self.reject(&vehicle.clone(), key, payload, reason),
        };
        let header = decoded.header();
        let run = self.run_of(&vehicle, header.run_id)?;
        let (stamp, seq) = (header.stamp_ns, header.seq);
        // What its schema cannot say: a jump no run makes.
        {
            let track = self.tracks.entry(run.clone()).or_default();
            let implausible = if track.last_stamp_ns > 0
                && stamp > track.last_stamp_ns.saturating_add(MAX_STAMP_JUMP_NS)
            {
                Some(format!(
                    "stamp_ns {stamp} is {:.0} s after the run's last {}",
                    (stamp - track.last_stamp_ns) as f64 * 1e-9,
                    track.last_stamp_ns
                ))
            } else if topic != Topic::Annotation
                && let Some(&last) = track.last_seq.get(&topic)
                && seq > last.saturating_add(MAX_SEQ_JUMP)
            {
                Some(format!("seq jumps from {last} to {seq}"))
            } else {
                None
            };
            if let Some(reason) = implausible {
                return self.reject(&run, key, payload, reason);
            }
        }
        // A window marked during the run (`ground mark`): recorded as the recorder's own, with
        // the next id of this recording, and shown at once.
        if let Decoded::Annotation(a) = decoded {
            self.status_count += 1;
            return self.annotate_with_note(&run, a.kind, a.start_ns, a.end_ns, a.label, a.note);
        }
        let out_key = self.recorded_key(key, &vehicle, &run, topic);
        self.mcap.write_decoded(
            &out_key,
            topic,
            seq,
            receive_unix_ns,
            stamp,
            payload,
            Source::of(&decoded),
        )?;
        self.status_count += 1;
        // Sequence gaps are link loss (never a GPS outage).
        let mut gap = None;
        let mut start_gap = None;
        {
            let track = self.tracks.entry(run.clone()).or_default();
            if let Decoded::Event(m) = &decoded
                && m.kind == EventKind::Finished
            {
                // The end of a run also ends its liveliness: that is no link loss, whichever of
                // the two arrives first.
                track.finished = true;
                track.link_lost_at_ns = None;
            }
            if topic != Topic::Annotation {
                match track.last_seq.get(&topic).copied() {
                    Some(last) if seq <= last => {
                        track.late += 1;
                        // Late, but in a held gap: no longer missing there.
                        for g in &mut self.held_gaps {
                            let _ = g.take(&run, topic, seq);
                        }
                    }
                    last => {
                        if let Some(last) = last
                            && seq > last.saturating_add(1)
                        {
                            let from = track.last_topic_stamp.get(&topic).copied();
                            let logged = track.last_topic_receive_ns.get(&topic).copied();
                            gap = Some((
                                from.unwrap_or(track.last_stamp_ns),
                                stamp,
                                seq - last - 1,
                                logged.unwrap_or(receive_unix_ns.saturating_sub(1)),
                            ));
                        } else if last.is_none() && seq > 0 && seq <= reask::MAX_HELD {
                            // The first seen is not the run's first: its beginning is held.
                            start_gap = Some(seq);
                        }
                        track.last_seq.insert(topic, seq);
                        track.last_topic_stamp.insert(topic, stamp);
                        track.last_topic_receive_ns.insert(topic, receive_unix_ns);
                    }
                }
            }
            track.last_stamp_ns = track.last_stamp_ns.max(stamp);
            track.last_receive_unix_ns = receive_unix_ns;
        }
        // A window whose link is back: count what it recovers; a live message after the
        // recovery settled closes it.
        let mut close = false;
        let mut recovered = false;
        if let Some(track) = self.tracks.get_mut(&run)
            && let settle_stamp_ns = (RECOVERY_SETTLE_NS as f64 * track.stamp_rate()) as u64
            && let Some(r) = track.recovering.as_mut()
        {
            if stamp > r.start_ns && stamp <= r.end_ns {
                r.recovered += 1;
                recovered = true;
            } else if stamp > r.end_ns.saturating_add(settle_stamp_ns)
                && track.link_lost_at_ns.is_none()
                && receive_unix_ns >= r.back_wall_ns.saturating_add(RECOVERY_SETTLE_NS)
                && !self
                    .held_gaps
                    .iter()
                    .any(|g| g.run == run && !g.start_of_run)
            {
                close = true;
            }
        }
        if close {
            self.close_recovery(&run)?;
        }
        if let Some((start, end, lost, logged_ns)) = gap {
            let window = (start, end.max(start));
            if lost <= reask::MAX_HELD {
                // Held: asked for again from the cache before it is called lost.
                self.held_gaps.push(HeldGap::new(
                    &run,
                    topic,
                    key,
                    seq - lost,
                    lost,
                    window,
                    (logged_ns, receive_unix_ns),
                    receive_unix_ns,
                ));
            } else {
                self.lost(&run, topic, lost, window)?;
            }
        }
        if let Some(count) = start_gap {
            // Logged just before the first seen, in sequence.
            let before = receive_unix_ns.saturating_sub(count + 1);
            self.held_gaps.push(
                HeldGap::new(
                    &run,
                    topic,
                    key,
                    0,
                    count,
                    (stamp, stamp),
                    (before, receive_unix_ns),
                    receive_unix_ns,
                )
                .start_of_run(),
            );
        }
        match decoded {
            Decoded::State(m) => {
                // Latency is that of live delivery: not of what was recovered after a link
                // drop, nor of the history of what was acquired before this recorder started.
                let live_latency_ns = (m.acquired_unix_ns > 0
                    && receive_unix_ns >= m.acquired_unix_ns
                    && !recovered
                    && m.acquired_unix_ns >= self.started_unix_ns)
                    .then(|| receive_unix_ns - m.acquired_unix_ns);
                let track = self.tracks.entry(run.clone()).or_default();
                if let Some(l) = live_latency_ns {
                    self.latency.add(l);
                    track.window_latency_ns += l;
                    track.window_latency_n += 1;
                }
                track.window_states += 1;
                track.mode = Some(m.mode);
                if m.acquired_unix_ns > 0 {
                    let at = (m.acquired_unix_ns, m.stamp_ns);
                    track.first_state.get_or_insert(at);
                    track.latest_state = Some(at);
                }
                track.estimator = Some(m.estimator.clone());
                track.dropped = m.dropped;
                track.gps_status = format!("{:?}", m.gps).to_lowercase();
                if let Some(viz) = self.viz.as_mut() {
                    viz.state(&run, &m, receive_unix_ns)?;
                }
            }
            Decoded::Reference(m) => {
                if let Some(viz) = self.viz.as_mut() {
                    viz.reference(&run, &m, receive_unix_ns)?;
                }
            }
            Decoded::Gps(m) => {
                let track = self.tracks.entry(run.clone()).or_default();
                let was = track.gps_valid.replace(m.valid);
                match (was, m.valid) {
                    (Some(true), false) => track.outage_start_ns = Some(m.stamp_ns),
                    (_, true) => {
                        if let Some(start) = track.outage_start_ns.take() {
                            self.annotate(
                                &run,
                                AnnotationKind::GpsOutage,
                                start,
                                m.stamp_ns.max(start),
                                "GPS outage".into(),
                            )?;
                        }
                    }
                    _ => {}
                }
            }
            Decoded::Event(m) => {
                if let Some(viz) = self.viz.as_mut() {
                    viz.event(&run, &m, receive_unix_ns)?;
                }
            }
            Decoded::Config(m) => {
                let track = self.tracks.entry(run.clone()).or_default();
                // UTC of the vehicle's clock, once GPS time gave it.
                if let Some(utc) = m.utc_at_stamp0_unix_ns
                    && !track.utc_written
                {
                    track.utc_written = true;
                    let mut meta = BTreeMap::new();
                    meta.insert("utc_at_stamp0_unix_ns".into(), utc.to_string());
                    meta.insert("utc_at_stamp0".into(), shared::time::format_utc(utc));
                    self.mcap.metadata(&format!("vehicle/{run}/utc"), meta)?;
                }
                let track = self.tracks.entry(run.clone()).or_default();
                if !track.config_written {
                    track.config_written = true;
                    let mut meta = BTreeMap::new();
                    meta.insert("vehicle".into(), m.vehicle.clone());
                    meta.insert("run_id".into(), format!("{:016x}", m.run_id));
                    meta.insert("estimator".into(), m.estimator.clone());
                    meta.insert("source".into(), m.source.clone());
                    meta.insert(
                        "onboard_software_version".into(),
                        m.software_version.clone(),
                    );
                    meta.insert("estimator_config_toml".into(), m.config_toml.clone());
                    self.mcap.metadata(&format!("vehicle/{run}"), meta)?;
                }
            }
            Decoded::Imu(_)
            | Decoded::Annotation(_)
            | Decoded::Rejected(_)
            | Decoded::Recorder(_) => {}
        }
        if self.status && self.last_status.elapsed() >= self.status_every {
            self.print_status();
        }
        Ok(())
    }

    /// Every half second: flushes the MCAP and, when recording a fleet, rebuilds the fleet
    /// status panel every [`FLEET_EVERY`] (so a vehicle gone silent shows so).
    pub fn tick(&mut self) -> Result<(), RecordError> {
        self.settle_gaps(unix_ns())?;
        self.mcap.flush()?;
        if self.fleet && self.last_fleet.elapsed() >= FLEET_EVERY {
            self.fleet_status()?;
        }
        Ok(())
    }

    /// The fleet status rows since the last (rates and latencies over that interval).
    fn fleet_rows(&mut self) -> Vec<crate::fleet::FleetRow> {
        use crate::fleet::{FleetRow, Link};
        let dt = self.last_fleet.elapsed().as_secs_f64().max(1e-3);
        self.last_fleet = Instant::now();
        let now = unix_ns();
        self.tracks
            .iter_mut()
            .map(|(run, t)| {
                let silent_s = if t.last_receive_unix_ns > 0 {
                    now.saturating_sub(t.last_receive_unix_ns) as f64 * 1e-9
                } else {
                    0.0
                };
                let row = FleetRow {
                    run: run.clone(),
                    link: Link::of(t.alive, t.finished, t.link_lost_at_ns.is_some(), silent_s),
                    silent_s,
                    gps: t.gps_status.clone(),
                    mode: t.mode.map_or("", |m| m.name()).to_string(),
                    estimator: t.estimator.clone().unwrap_or_default(),
                    state_rate_hz: t.window_states as f64 / dt,
                    latency_ms: (t.window_latency_n > 0)
                        .then(|| t.window_latency_ns as f64 / t.window_latency_n as f64 * 1e-6),
                    dropped: t.dropped,
                };
                t.window_states = 0;
                t.window_latency_ns = 0;
                t.window_latency_n = 0;
                row
            })
            .collect()
    }

    fn fleet_status(&mut self) -> Result<(), RecordError> {
        let rows = self.fleet_rows();
        if let Some(viz) = self.viz.as_mut() {
            let utc = shared::time::format_utc(unix_ns() as i64);
            viz.fleet_status(crate::fleet::markdown(&rows, &utc))?;
        }
        Ok(())
    }

    fn latency_percentiles(&self) -> (Option<f64>, Option<f64>) {
        let ms = |q| self.latency.quantile_ns(q).map(|ns| ns as f64 * 1e-6);
        (ms(0.5), ms(0.99))
    }

    fn print_status(&mut self) {
        let dt = self.last_status.elapsed().as_secs_f64();
        let rate = self.status_count as f64 / dt.max(1e-9);
        let (p50, p99) = self.latency_percentiles();
        let vehicles: Vec<String> = self
            .tracks
            .iter()
            .map(|(v, t)| {
                format!(
                    "{v}: {} gps={} dropped={}",
                    t.estimator.as_deref().unwrap_or("?"),
                    if t.gps_status.is_empty() {
                        "?"
                    } else {
                        &t.gps_status
                    },
                    t.dropped
                )
            })
            .collect();
        let line = format!(
            "{:>7.0} msg/s  latency p50 {:>6.2} ms p99 {:>6.2} ms  gaps {}  {}",
            rate,
            p50.unwrap_or(f64::NAN),
            p99.unwrap_or(f64::NAN),
            self.sequence_gaps,
            vehicles.join("  ")
        );
        use std::io::IsTerminal as _;
        if std::io::stderr().is_terminal() {
            eprint!("\r{line}   ");
        } else {
            eprintln!("{line}");
        }
        self.status_count = 0;
        self.last_status = Instant::now();
    }

    /// Closes open windows, writes the summary and indexes, flushes the Rerun stream.
    pub fn finish(mut self) -> Result<RecordSummary, RecordError> {
        self.settle_gaps(u64::MAX)?;
        let open: Vec<(String, Option<u64>, Option<u64>, u64)> = self
            .tracks
            .iter()
            .map(|(v, t)| {
                (
                    v.clone(),
                    t.outage_start_ns,
                    t.link_lost_at_ns,
                    t.last_stamp_ns,
                )
            })
            .collect();
        let recovering: Vec<String> = self
            .tracks
            .iter()
            .filter(|(_, t)| t.recovering.is_some())
            .map(|(v, _)| v.clone())
            .collect();
        for v in recovering {
            self.close_recovery(&v)?;
        }
        for (v, outage, link, last) in open {
            if let Some(start) = outage {
                self.annotate(
                    &v,
                    AnnotationKind::GpsOutage,
                    start,
                    last.max(start),
                    "GPS outage (open at end of recording)".into(),
                )?;
            }
            if let Some(start) = link {
                self.annotate(
                    &v,
                    AnnotationKind::LinkLoss,
                    start,
                    last.max(start),
                    "liveliness lost (open at end of recording)".into(),
                )?;
            }
        }
        if self.status && {
            use std::io::IsTerminal as _;
            std::io::stderr().is_terminal()
        } {
            eprintln!();
        }
        let (p50, p99) = self.latency_percentiles();
        let onboard_dropped = self.tracks.values().map(|t| t.dropped).sum();
        let late = self.tracks.values().map(|t| t.late).sum();
        if let Some(viz) = self.viz.as_mut() {
            viz.flush()?;
        }
        let messages = self.mcap.finish()?;
        Ok(RecordSummary {
            messages,
            annotations: self.annotations.into_iter().map(|(_, a)| a).collect(),
            latency_p50_ms: p50,
            latency_p99_ms: p99,
            sequence_gaps: self.sequence_gaps,
            onboard_dropped,
            rejected: self.rejected,
            late,
            recovered: self.recovered,
            unrecovered: self
                .unrecovered
                .load(std::sync::atomic::Ordering::Relaxed)
                .saturating_sub(self.refilled),
            refilled: self.refilled,
            runs: self
                .runs
                .into_iter()
                .map(|(v, r)| (v, r.into_iter().map(|(_, n)| n).collect()))
                .collect(),
            duration_s: self.started.elapsed().as_secs_f64(),
            // The network side's figure, set by [`record`].
            max_backlog: 0,
        })
    }
}

/// Messages sent again by the caches and not yet recorded.
const REFILL_QUEUE: usize = 4096;

/// How long one ask of a cache waits for its replies.
const REASK_TIMEOUT: Duration = Duration::from_secs(10);

/// Asks the publishers' caches under `selector` for everything they hold; the replies go to
/// `tx` (the recorder keeps what a held gap misses).
fn ask_cache(
    session: &zenoh::Session,
    selector: String,
    tx: tokio::sync::mpsc::Sender<(String, Vec<u8>)>,
) {
    let session = session.clone();
    tokio::spawn(async move {
        let replies = session
            .get(&selector)
            .accept_replies(zenoh::query::ReplyKeyExpr::Any)
            .consolidation(zenoh::query::ConsolidationMode::None)
            .target(zenoh::query::QueryTarget::All)
            .timeout(REASK_TIMEOUT)
            .await;
        let Ok(replies) = replies else { return };
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                let item = (
                    sample.key_expr().as_str().to_string(),
                    sample.payload().to_bytes().into_owned(),
                );
                if tx.send(item).await.is_err() {
                    break;
                }
            }
        }
    });
}

/// Samples received and not yet recorded (about 40 s of one 1 kHz vehicle). A vehicle's mix
/// averages ~550 B of JSON a sample (a state 1.1 kB, an IMU sample 270 B, in the demo's
/// recording), so a full queue holds ~75 MB of payloads plus zenoh's per-sample overhead (an
/// estimate from those sizes, not a measurement). zenoh's default of 256 is a tenth of a second: a recorder busy for longer (a
/// loaded machine, a replay at many times real time) stops reading the link, the vehicle's
/// blocking publishers wait, and after 5 s zenoh closes the link — a link loss that was none.
pub const RECEIVE_QUEUE: usize = 1 << 17;

/// Subscribes and records until `stop` resolves (Ctrl-C, SIGTERM, or the caller's condition).
pub async fn record(
    session: &zenoh::Session,
    opts: &RecordOptions,
    recorder: Recorder,
    stop: impl std::future::Future<Output = ()>,
) -> Result<RecordSummary, RecordError> {
    let zerr = |e: zenoh::Error| RecordError::Zenoh(e.to_string());
    let mut recorder = recorder;
    // zenoh-ext's subscriber: the history of publishers it finds (a late start still gets
    // the last seconds), recovery of what a link drop lost from the publishers' caches
    // (sequence gaps and heartbeats), and its own liveliness for the publishers to see.
    let data = {
        use zenoh_ext::AdvancedSubscriberBuilderExt as _;
        session
            .declare_subscriber(subscription(&opts.prefix, opts.vehicle.as_deref()))
            .with(zenoh::handlers::FifoChannel::new(RECEIVE_QUEUE))
            .history(zenoh_ext::HistoryConfig::default().detect_late_publishers())
            .recovery(zenoh_ext::RecoveryConfig::default().heartbeat())
            .query_timeout(Duration::from_secs(20))
            .subscriber_detection()
            .await
            .map_err(zerr)?
    };
    let unrecovered = recorder.unrecovered.clone();
    data.sample_miss_listener()
        .callback(move |m| {
            unrecovered.fetch_add(u64::from(m.nb()), std::sync::atomic::Ordering::Relaxed);
        })
        .background()
        .await
        .map_err(zerr)?;
    let alive = session
        .liveliness()
        .declare_subscriber(alive_subscription(&opts.prefix, opts.vehicle.as_deref()))
        .history(true)
        .await
        .map_err(zerr)?;
    // What the caches send again for held gaps (record/reask.rs).
    let (refill_tx, mut refill_rx) = tokio::sync::mpsc::channel::<(String, Vec<u8>)>(REFILL_QUEUE);
    tokio::pin!(stop);
    let mut max_backlog = 0;
    let mut flush = tokio::time::interval(Duration::from_millis(500));
    let mut lines = opts.terminal_marks.then(|| {
        let (tx, rx) = tokio::sync::mpsc::channel::<String>(16);
        std::thread::spawn(move || {
            use std::io::BufRead as _;
            for line in std::io::stdin().lock().lines() {
                let Ok(line) = line else { break };
                if tx.blocking_send(line).is_err() {
                    break;
                }
            }
        });
        rx
    });
    loop {
        let next_line = async {
            match lines.as_mut() {
                Some(rx) => rx.recv().await,
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            _ = &mut stop => break,
            line = next_line => match line {
                Some(l) => eprintln!("{}", recorder.terminal_mark(&l)?),
                // Standard input closed: no more marks.
                None => lines = None,
            },
            s = data.recv_async() => {
                let Ok(sample) = s else { break };
                max_backlog = max_backlog.max(data.len() + 1);
                let payload = sample.payload().to_bytes();
                recorder.message(sample.key_expr().as_str(), &payload, unix_ns())?;
            }
            Some((key, payload)) = refill_rx.recv() => recorder.refill(&key, &payload)?,
            s = alive.recv_async() => {
                let Ok(sample) = s else { break };
                if let Some((vehicle, run)) = parse_alive(&opts.prefix, sample.key_expr().as_str()) {
                    let is_alive = sample.kind() == zenoh::sample::SampleKind::Put;
                    recorder.liveliness(vehicle, run, is_alive)?;
                }
            }
            _ = flush.tick() => recorder.tick()?,
        }
        for selector in recorder.reasks_due(unix_ns()) {
            ask_cache(session, selector, refill_tx.clone());
        }
    }
    // Drain what already arrived.
    while let Ok(Some(sample)) = data.try_recv() {
        let payload = sample.payload().to_bytes();
        recorder.message(sample.key_expr().as_str(), &payload, unix_ns())?;
    }
    while let Ok((key, payload)) = refill_rx.try_recv() {
        recorder.refill(&key, &payload)?;
    }
    let mut summary = recorder.finish()?;
    summary.max_backlog = max_backlog;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the failure
    use super::*;

    fn event(seq: u64, stamp_ns: u64) -> Vec<u8> {
        format!(
            r#"{{"stamp_ns":{stamp_ns},"seq":{seq},"run_id":7,"kind":"source","severity":"info","text":"e{seq}"}}"#
        )
        .into_bytes()
    }

    /// A recorder of car1's run 7 into `dir/NAME.mcap` that has taken in five events (stamped
    /// 0–400 ms) and seen the link lost for 0.3 s and back, and a sender of the run's next
    /// events (stamp in ms, receive time in ns), numbered on.
    fn flap_recorder(
        dir: &std::path::Path,
        name: &str,
    ) -> (Recorder, impl FnMut(&mut Recorder, u64, u64) + use<>) {
        std::fs::create_dir_all(dir).unwrap();
        let opts = RecordOptions {
            prefix: "spinatt".into(),
            vehicle: Some("car1".into()),
            mcap: dir.join(format!("{name}.mcap")),
            rrd: None,
            viewer: ViewerTarget::None,
            status: false,
            force: true,
            terminal_marks: false,
            web: None,
            foxglove: None,
        };
        let mut r = Recorder::new(&opts).unwrap();
        let mut seq = 0;
        let mut send = move |r: &mut Recorder, stamp_ms: u64, receive_ns: u64| {
            r.message(
                "spinatt/car1/event",
                &event(seq, stamp_ms * 1_000_000),
                receive_ns,
            )
            .unwrap();
            seq += 1;
        };
        for k in 0..5 {
            send(&mut r, 100 * k, unix_ns());
        }
        r.liveliness("car1", 7, false).unwrap();
        std::thread::sleep(Duration::from_millis(300));
        r.liveliness("car1", 7, true).unwrap();
        (r, send)
    }

    fn link_loss_labels(summary: &RecordSummary) -> Vec<String> {
        summary
            .annotations
            .iter()
            .filter(|a| a.kind == AnnotationKind::LinkLoss)
            .map(|a| a.label.clone())
            .collect()
    }

    /// The recovered backlog delays the first live messages on the recorder's clock (they are
    /// taken in seconds after the link's return): the window stays open until the run's own
    /// stamps are past the settle time too, so that a liveliness dropping and returning
    /// again meanwhile is the same window (a test over loopback saw "link down 0.0 s: 2
    /// messages recovered" as a second one).
    #[test]
    fn a_flap_behind_the_recovered_backlog_continues_its_window() {
        let dir = std::env::temp_dir().join(format!("spinatt-backlog-unit-{}", std::process::id()));
        let (mut r, mut send) = flap_recorder(&dir, "backlog");
        // The first live message after the window, taken in behind the backlog.
        send(&mut r, 800, unix_ns() + RECOVERY_SETTLE_NS + 1);
        // The liveliness drops and returns as the reconnection settles.
        r.liveliness("car1", 7, false).unwrap();
        r.liveliness("car1", 7, true).unwrap();
        send(&mut r, 900, unix_ns() + RECOVERY_SETTLE_NS + 2);
        // Settled on both clocks: closed.
        send(&mut r, 5_000, unix_ns() + 2 * RECOVERY_SETTLE_NS);
        let windows = link_loss_labels(&r.finish().unwrap());
        assert_eq!(windows.len(), 1, "{windows:?}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A liveliness that drops and returns at once while the last recovery is still open (as
    /// zenoh's can while a reconnection settles) is the same link-loss window, its down time
    /// added: one window, not a second "link down 0.0 s" one. A loss after it settled is a
    /// window of its own.
    #[test]
    fn a_loss_before_the_recovery_settled_continues_its_window() {
        let dir = std::env::temp_dir().join(format!("spinatt-record-unit-{}", std::process::id()));
        let (mut r, mut send) = flap_recorder(&dir, "flap");
        // The flap.
        r.liveliness("car1", 7, false).unwrap();
        r.liveliness("car1", 7, true).unwrap();
        // Live again, past the settle time: the window closes.
        send(&mut r, 5_000, unix_ns() + RECOVERY_SETTLE_NS + 1);
        // A real loss later: its own window.
        r.liveliness("car1", 7, false).unwrap();
        r.liveliness("car1", 7, true).unwrap();
        send(&mut r, 9_000, unix_ns() + 2 * RECOVERY_SETTLE_NS + 1);
        let windows = link_loss_labels(&r.finish().unwrap());
        assert_eq!(windows.len(), 2, "{windows:?}");
        // "link down D s: …": the 0.3 s outage (more if the sleep overran), then the later
        // instant one.
        let down_s = |label: &str| -> f64 {
            let rest = label.strip_prefix("link down ").expect(label);
            rest.split(' ')
                .next()
                .and_then(|d| d.parse().ok())
                .expect(label)
        };
        assert!((0.3..1.0).contains(&down_s(&windows[0])), "{windows:?}");
        assert!(down_s(&windows[1]) < 0.3, "{windows:?}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
