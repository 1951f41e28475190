//! `ground merge REC.mcap ONBOARD.mcap… --out FILE.mcap`: fills what the link lost in a ground
//! recording from the onboard black box files of the same runs. A message is identified by its
//! run, topic and sequence number (from its payload): one already in the recording is never
//! copied again, whatever the files overlap; the link-loss windows it fills say "backfilled".

use shared::mcap_out::{McapOut, McapOutError};
use shared::messages::{AnnotationKind, AnnotationMsg, Header, Topic};
use shared::recording::{FileFacts, RecordingError, scan, split_key};
use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum MergeError {
    #[error(transparent)]
    Recording(#[from] RecordingError),
    #[error(transparent)]
    Mcap(#[from] McapOutError),
    #[error("{path} is the ground recording or one of the black box files: give another --out")]
    OutIsInput { path: String },
}

/// What a merge did.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct MergeSummary {
    pub out: String,
    /// Messages of the ground recording, copied.
    pub recorded: u64,
    /// Per recorded run and topic: messages taken from the black box.
    pub backfilled: BTreeMap<String, BTreeMap<String, u64>>,
    /// Black box messages the recording already had.
    pub duplicates: u64,
    /// Link-loss windows that now say what was backfilled into them.
    pub windows_backfilled: u64,
    /// Damage found in an input (the merge reads what is intact and says so).
    pub damages: Vec<String>,
    pub messages: u64,
}

/// A message to add: where it goes and what it is.
struct Fill {
    key: String,
    topic: Topic,
    run: String,
    seq: u64,
    log_time_ns: u64,
    publish_time_ns: u64,
    data: Vec<u8>,
}

/// The identity of a message within the runs: (run id, topic, seq).
type Id = (u64, Topic, u64);

fn header(data: &[u8]) -> Option<Header> {
    serde_json::from_slice::<Header>(data).ok()
}

fn damage(f: &FileFacts) -> Option<String> {
    f.damage.as_ref().map(|d| format!("{}: {d}", f.path))
}

/// The log time a black box message `seq` gets in the merged file: its own (the onboard
/// clock, when the black box wrote it), but after the recorded message before it and no later
/// than the recorded one after it (the ground clock, when it arrived), so that each channel
/// stays in sequence order in log time however late the black box wrote or the link carried.
fn between_recorded(
    recorded_at: &HashMap<(u64, Topic), Vec<(u64, u64)>>,
    channel: (u64, Topic),
    seq: u64,
    log_time_ns: u64,
) -> u64 {
    let Some(v) = recorded_at.get(&channel) else {
        return log_time_ns;
    };
    let i = v.partition_point(|&(s, _)| s < seq);
    let after_prev = i.checked_sub(1).map(|j| v[j].1.saturating_add(1));
    let next = v.get(i).map(|&(_, t)| t);
    let t = after_prev.map_or(log_time_ns, |lo| log_time_ns.max(lo));
    next.map_or(t, |hi| t.min(hi))
}

/// Merges `black_boxes` into `recording`, writing `out` (refused if it exists, unless `force`).
pub fn merge(
    recording: &Path,
    black_boxes: &[PathBuf],
    out: &Path,
    force: bool,
) -> Result<MergeSummary, MergeError> {
    let same = |a: &Path| {
        a == out || matches!((a.canonicalize(), out.canonicalize()), (Ok(x), Ok(y)) if x == y)
    };
    if same(recording) || black_boxes.iter().any(|b| same(b)) {
        return Err(MergeError::OutIsInput {
            path: out.display().to_string(),
        });
    }
    let mut summary = MergeSummary {
        out: out.display().to_string(),
        ..Default::default()
    };
    // 1. What the recording has (with the time it was recorded at), and which recorded name
    //    each run has.
    let mut have: HashSet<Id> = HashSet::new();
    let mut recorded_at: HashMap<(u64, Topic), Vec<(u64, u64)>> = HashMap::new();
    let mut run_names: HashMap<u64, String> = HashMap::new();
    let mut names: HashSet<String> = HashSet::new();
    let mut prefix_of_run: HashMap<String, String> = HashMap::new();
    let facts = scan(recording, |m| {
        if let Some((prefix, name, topic)) = split_key(m.key) {
            names.insert(name.to_string());
            if topic.from_onboard()
                && let Some(h) = header(m.data)
            {
                have.insert((h.run_id, topic, h.seq));
                recorded_at
                    .entry((h.run_id, topic))
                    .or_default()
                    .push((h.seq, m.log_time_ns));
                run_names
                    .entry(h.run_id)
                    .or_insert_with(|| name.to_string());
                prefix_of_run
                    .entry(name.to_string())
                    .or_insert_with(|| prefix.to_string());
            }
        }
        true
    })?;
    summary.damages.extend(damage(&facts));
    for v in recorded_at.values_mut() {
        v.sort_unstable();
    }
    // 2. What the black boxes have that it lacks.
    let mut fills: Vec<Fill> = Vec::new();
    for bb in black_boxes {
        let f = scan(bb, |m| {
            let Some((prefix, vehicle, topic)) = split_key(m.key) else {
                return true;
            };
            let Some(h) = header(m.data) else { return true };
            if !topic.from_onboard() || !have.insert((h.run_id, topic, h.seq)) {
                summary.duplicates += 1;
                return true;
            }
            // A run the recording never saw gets the next free name of its vehicle.
            let run = run_names
                .entry(h.run_id)
                .or_insert_with(|| {
                    let mut n = 1;
                    let mut name = vehicle.to_string();
                    while names.contains(&name) {
                        n += 1;
                        name = format!("{vehicle}~{n}");
                    }
                    names.insert(name.clone());
                    name
                })
                .clone();
            let prefix = prefix_of_run
                .entry(run.clone())
                .or_insert_with(|| prefix.to_string())
                .clone();
            fills.push(Fill {
                key: shared::keys::VehicleKeys::new(&prefix, &run).topic(topic),
                topic,
                run,
                seq: h.seq,
                log_time_ns: between_recorded(
                    &recorded_at,
                    (h.run_id, topic),
                    h.seq,
                    m.log_time_ns,
                ),
                publish_time_ns: m.publish_time_ns,
                data: m.data.to_vec(),
            });
            true
        })?;
        summary.damages.extend(damage(&f));
    }
    fills.sort_by_key(|f| (f.log_time_ns, f.topic.name(), f.seq));
    for f in &fills {
        *summary
            .backfilled
            .entry(f.run.clone())
            .or_default()
            .entry(f.topic.name().to_string())
            .or_insert(0) += 1;
    }
    // Stamps backfilled per run, sorted: how many fall within each window.
    let mut stamps: HashMap<&str, Vec<u64>> = HashMap::new();
    for f in &fills {
        stamps
            .entry(f.run.as_str())
            .or_default()
            .push(f.publish_time_ns);
    }
    for v in stamps.values_mut() {
        v.sort_unstable();
    }
    let within = |run: &str, a: &AnnotationMsg| -> u64 {
        stamps.get(run).map_or(0, |v| {
            let lo = v.partition_point(|s| *s < a.start_ns);
            let hi = v.partition_point(|s| *s <= a.end_ns);
            (hi - lo) as u64
        })
    };
    // 3. The recording again, in its order, with the fills at their times and the windows
    //    they fill amended.
    let mut out_file = if force {
        McapOut::create(out, crate::WRITER)?
    } else {
        McapOut::create_new(out, crate::WRITER)?
    };
    for (name, entries) in &facts.metadata {
        out_file.metadata(name, entries.clone())?;
    }
    let mut meta = BTreeMap::new();
    meta.insert("recording".to_string(), recording.display().to_string());
    meta.insert(
        "black_boxes".to_string(),
        black_boxes
            .iter()
            .map(|b| b.display().to_string())
            .collect::<Vec<_>>()
            .join(", "),
    );
    meta.insert("backfilled".to_string(), fills.len().to_string());
    meta.insert("merged_by".to_string(), crate::WRITER.to_string());
    out_file.metadata("merge", meta)?;
    let mut queue = fills.iter().peekable();
    let mut failure: Option<McapOutError> = None;
    let mut recorded = 0u64;
    let mut windows = 0u64;
    let put = |out: &mut McapOut, f: &Fill| {
        out.write(
            &f.key,
            f.topic,
            f.seq,
            f.log_time_ns,
            f.publish_time_ns,
            &f.data,
        )
    };
    scan(recording, |m| {
        let Some((_, name, topic)) = split_key(m.key) else {
            return true;
        };
        while let Some(f) = queue.next_if(|f| f.log_time_ns <= m.log_time_ns) {
            if let Err(e) = put(&mut out_file, f) {
                failure = Some(e);
                return false;
            }
        }
        let mut data = std::borrow::Cow::Borrowed(m.data);
        if topic == Topic::Annotation
            && let Ok(mut a) = serde_json::from_slice::<AnnotationMsg>(m.data)
            && a.kind == AnnotationKind::LinkLoss
        {
            let n = within(name, &a);
            if n > 0 {
                a.label = format!("{}; {n} messages backfilled from the black box", a.label);
                a.note = if a.note.is_empty() {
                    "backfilled".to_string()
                } else {
                    format!("{}; backfilled", a.note)
                };
                windows += 1;
                data = std::borrow::Cow::Owned(serde_json::to_vec(&a).unwrap_or_default());
            }
        }
        let seq = header(m.data).map_or(u64::from(m.sequence), |h| h.seq);
        match out_file.write(m.key, topic, seq, m.log_time_ns, m.publish_time_ns, &data) {
            Ok(_) => {
                recorded += 1;
                true
            }
            Err(e) => {
                failure = Some(e);
                false
            }
        }
    })?;
    if let Some(e) = failure {
        return Err(e.into());
    }
    for f in queue {
        put(&mut out_file, f)?;
    }
    let counts = out_file.finish()?;
    summary.recorded = recorded;
    summary.windows_backfilled = windows;
    summary.messages = counts.values().sum();
    Ok(summary)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)] // tests: a failed expectation is the failure
    use super::*;

    const RUN: u64 = 7;

    fn event(seq: u64) -> Vec<u8> {
        format!(r#"{{"stamp_ns":{seq},"seq":{seq},"run_id":{RUN},"kind":"info","text":"e{seq}"}}"#)
            .into_bytes()
    }

    fn write(path: &Path, msgs: &[(u64, u64)]) {
        let key = shared::keys::VehicleKeys::new("spinatt", "car1").topic(Topic::Event);
        let mut out = McapOut::create(path, "test").unwrap();
        for &(seq, t) in msgs {
            out.write(&key, Topic::Event, seq, t, t, &event(seq))
                .unwrap();
        }
        out.finish().unwrap();
    }

    /// Known answer: the black box wrote message 2 after the ground had received 3 (its writer
    /// lagging, as under load), and message 6 before the ground received 5 (the link slow
    /// then). Each goes between its recorded neighbours, so the channel reads in sequence
    /// order in log time, as a reader that sorts by log time sees it.
    #[test]
    fn backfilled_messages_go_between_their_recorded_neighbours() {
        let dir = std::env::temp_dir().join(format!("spinatt-merge-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (rec, bb, out) = (
            dir.join("rec.mcap"),
            dir.join("bb.mcap"),
            dir.join("out.mcap"),
        );
        // Recorded (ground clock): 0, 1, 3, 5, 7.
        write(
            &rec,
            &[(0, 1_000), (1, 2_000), (3, 3_000), (5, 9_000), (7, 9_500)],
        );
        // Black box (onboard clock): all of them.
        write(
            &bb,
            &[
                (0, 900),
                (1, 1_900),
                (2, 3_500),
                (3, 3_600),
                (4, 3_700),
                (5, 4_000),
                (6, 8_000),
                (7, 8_100),
            ],
        );
        let s = merge(&rec, &[bb], &out, true).unwrap();
        assert_eq!(s.backfilled["car1"]["event"], 3, "{s:?}");
        let mut got: Vec<(u64, u64)> = Vec::new();
        scan(&out, |m| {
            if let Some(h) = header(m.data) {
                got.push((m.log_time_ns, h.seq));
            }
            true
        })
        .unwrap();
        got.sort_by_key(|&(t, _)| t); // a stable sort: ties stay in file order
        let seqs: Vec<u64> = got.iter().map(|&(_, s)| s).collect();
        assert_eq!(seqs, (0..8).collect::<Vec<_>>(), "{got:?}");
        // 2 no later than 3's arrival; 4 at its own time, between 3 and 5; 6 just after 5's.
        assert_eq!(got[2], (3_000, 2));
        assert_eq!(got[4], (3_700, 4));
        assert_eq!(got[6], (9_001, 6));
        std::fs::remove_dir_all(&dir).ok();
    }
}
