//! `ground annotate`: windows (GPS outage, link loss, user) stored in the recording itself, as
//! annotation messages on each vehicle's `annotation` channel.
//!
//! An edit rewrites the file: every message is copied to a temporary file beside the original,
//! with the new set of annotations in place of the old; the temporary file is read back and
//! checked (closed cleanly, every message there, the intended windows and nothing else), synced
//! to disk, and only then renamed over the original. An interrupted edit (Ctrl-C, `kill -9`, a
//! full disk) leaves the original untouched.
//!
//! A file being recorded (its writer holds its lock) is refused. A damaged file (cut off by a
//! killed recorder, or with an unreadable chunk) is refused unless `--repair`: then every
//! readable chunk is kept (those after a damaged one too), the damage is written into the new
//! file's metadata (`repair`) so that every tool goes on reporting it, and the original is kept
//! beside it as `FILE.bak`.

use crate::review::{TimeArg, TimeBase, WindowInfo, windows};
use shared::mcap_out::{McapOut, McapOutError};
use shared::messages::{AnnotationKind, AnnotationMsg, Topic};
use shared::recording::{
    Loaded, RecordingError, gps_outage_windows, load, load_bytes, read_file, scan_bytes, split_key,
};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
pub enum AnnotateError {
    #[error(transparent)]
    Recording(#[from] RecordingError),
    #[error(transparent)]
    Write(#[from] McapOutError),
    #[error("{0}")]
    Input(String),
    #[error("{path}: {message}")]
    Io { path: String, message: String },
    #[error(
        "{path} is being recorded (its writer holds the file's lock): annotate it once the \
         recording has ended, or mark windows live with the recorder"
    )]
    Locked { path: String },
    #[error(
        "{path} is damaged ({damage}); annotate would rewrite it: give --repair to rewrite it \
         keeping every readable chunk (the original is kept as {path}.bak)"
    )]
    Damaged { path: String, damage: String },
    #[error(
        "checking the rewritten file {tmp} failed ({message}); the original {path} is unchanged"
    )]
    Verify {
        path: String,
        tmp: String,
        message: String,
    },
}

/// One edit (also the `ground annotate` subcommands that change the file).
#[derive(Debug, Clone, clap::Subcommand)]
pub enum Edit {
    /// Add a window.
    Add {
        /// The vehicle (needed when the recording holds several).
        #[arg(long)]
        vehicle: Option<String>,
        /// Start: seconds from the recording start, or a UTC time (2026-12-14T18:42:40Z).
        #[arg(long)]
        from: TimeArg,
        /// End: seconds from the recording start, or a UTC time.
        #[arg(long)]
        to: TimeArg,
        /// gps-outage, link-loss or user.
        #[arg(long, default_value = "user", value_parser = parse_kind)]
        kind: AnnotationKind,
        #[arg(long)]
        label: String,
        #[arg(long, default_value = "")]
        note: String,
    },
    /// Remove windows by id (as `list` shows them).
    Remove {
        #[arg(required = true)]
        ids: Vec<u64>,
    },
    /// Replace the GPS-outage windows by those the GPS messages define.
    Auto {
        #[arg(long)]
        vehicle: Option<String>,
    },
}

/// After an edit: the windows of every vehicle.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EditResult {
    pub added: Vec<u64>,
    pub removed: Vec<u64>,
    /// The damage of a repaired file (kept in the new file's `repair` metadata).
    pub repaired: Option<String>,
    /// Where the damaged original went (`FILE.bak`).
    pub backup: Option<String>,
    pub windows: BTreeMap<String, Vec<WindowInfo>>,
    pub messages: u64,
}

/// A window on its way into the file, with the receive time it is written at.
#[derive(Debug, Clone)]
struct Pending {
    vehicle: String,
    log_time_ns: u64,
    msg: AnnotationMsg,
}

/// Parses `--kind`.
pub fn parse_kind(s: &str) -> Result<AnnotationKind, String> {
    match s {
        "gps-outage" => Ok(AnnotationKind::GpsOutage),
        "link-loss" => Ok(AnnotationKind::LinkLoss),
        "user" => Ok(AnnotationKind::User),
        other => Err(format!("{other:?}: expected gps-outage, link-loss or user")),
    }
}

/// The receive time of the last state at or before `stamp_ns` (where the live recorder would
/// have written a window closing then).
fn log_time_at(l: &Loaded, vehicle: &str, stamp_ns: u64) -> u64 {
    let Some(v) = l.vehicles.get(vehicle) else {
        return 0;
    };
    v.states
        .iter()
        .filter(|m| m.msg.stamp_ns <= stamp_ns)
        .map(|m| m.log_time_ns)
        .max()
        .or_else(|| v.states.first().map(|m| m.log_time_ns))
        .or_else(|| l.channels.values().map(|c| c.first_log_time_ns).min())
        .unwrap_or(0)
}

/// The windows after an edit, and the ids it added and removed.
struct Plan {
    pending: Vec<Pending>,
    added: Vec<u64>,
    removed: Vec<u64>,
}

/// The new set of windows after `edit`.
fn plan(l: &Loaded, edit: &Edit) -> Result<Plan, String> {
    let mut current: Vec<Pending> = l
        .vehicles
        .iter()
        .flat_map(|(vid, v)| {
            v.annotations.iter().map(move |a| Pending {
                vehicle: vid.clone(),
                log_time_ns: a.log_time_ns,
                msg: a.msg.clone(),
            })
        })
        .collect();
    let mut next_id = current.iter().map(|p| p.msg.id).max().unwrap_or(0) + 1;
    let (mut added, mut removed) = (Vec::new(), Vec::new());
    match edit {
        Edit::Add {
            vehicle,
            from,
            to,
            kind,
            label,
            note,
        } => {
            let (vid, v) = l.vehicle(vehicle.as_deref())?;
            let tb = TimeBase::of(v);
            let start_ns = tb.resolve(*from)?;
            let end_ns = tb.resolve(*to)?;
            if end_ns <= start_ns {
                return Err(format!(
                    "--to ({:.3} s) must be after --from ({:.3} s)",
                    tb.rel_s(end_ns),
                    tb.rel_s(start_ns)
                ));
            }
            if start_ns > tb.end_ns || end_ns < tb.start_ns {
                return Err(format!(
                    "the window {:.3} – {:.3} s lies outside the recording (0 – {:.3} s)",
                    tb.rel_s(start_ns),
                    tb.rel_s(end_ns),
                    tb.rel_s(tb.end_ns)
                ));
            }
            if label.trim().is_empty() {
                return Err("--label must not be empty".into());
            }
            current.push(Pending {
                vehicle: vid.to_string(),
                log_time_ns: log_time_at(l, vid, end_ns),
                msg: AnnotationMsg {
                    stamp_ns: end_ns,
                    seq: 0,
                    run_id: l.vehicles.get(vid).map_or(0, |v| v.run_id()),
                    id: next_id,
                    start_ns,
                    end_ns,
                    kind: *kind,
                    label: label.clone(),
                    note: note.clone(),
                },
            });
            added.push(next_id);
        }
        Edit::Remove { ids } => {
            if ids.is_empty() {
                return Err("name the windows to remove: remove ID [ID ...]".into());
            }
            for id in ids {
                let Some(i) = current.iter().position(|p| p.msg.id == *id) else {
                    let known: Vec<String> =
                        current.iter().map(|p| format!("#{}", p.msg.id)).collect();
                    return Err(format!(
                        "no window #{id} (the recording has {})",
                        if known.is_empty() {
                            "none".into()
                        } else {
                            known.join(", ")
                        }
                    ));
                };
                current.remove(i);
                removed.push(*id);
            }
        }
        Edit::Auto { vehicle } => {
            let targets: Vec<String> = match vehicle {
                Some(v) => vec![l.vehicle(Some(v))?.0.to_string()],
                None => l.vehicles.keys().cloned().collect(),
            };
            for vid in targets {
                let Some(v) = l.vehicles.get(&vid) else {
                    continue;
                };
                current.retain(|p| {
                    let drop = p.vehicle == vid && p.msg.kind == AnnotationKind::GpsOutage;
                    if drop {
                        removed.push(p.msg.id);
                    }
                    !drop
                });
                let last = v.stamp_range_ns().map_or(0, |r| r.1);
                let derived =
                    gps_outage_windows(v.gps.iter().map(|g| (g.msg.stamp_ns, g.msg.valid)), last);
                for w in derived {
                    current.push(Pending {
                        vehicle: vid.clone(),
                        log_time_ns: log_time_at(l, &vid, w.end_ns),
                        msg: AnnotationMsg {
                            stamp_ns: w.end_ns,
                            seq: 0,
                            run_id: v.run_id(),
                            id: next_id,
                            start_ns: w.start_ns,
                            end_ns: w.end_ns,
                            kind: AnnotationKind::GpsOutage,
                            label: if w.open {
                                "GPS outage (open at end of recording)".into()
                            } else {
                                "GPS outage".into()
                            },
                            note: "derived from the GPS messages".into(),
                        },
                    });
                    added.push(next_id);
                    next_id += 1;
                }
            }
        }
    }
    // Sequence numbers count from 0 per vehicle in file order.
    current.sort_by_key(|p| (p.log_time_ns, p.msg.id));
    let mut seqs: BTreeMap<String, u64> = BTreeMap::new();
    for p in &mut current {
        let s = seqs.entry(p.vehicle.clone()).or_insert(0);
        p.msg.seq = *s;
        *s += 1;
    }
    Ok(Plan {
        pending: current,
        added,
        removed,
    })
}

fn temp_name(path: &Path, pid: u32) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "recording.mcap".into());
    path.with_file_name(format!(".{name}.annotate-{pid}.tmp"))
}

/// Removes temporary files that an interrupted annotate of this recording left behind (their
/// process is gone; where processes cannot be checked, nothing is removed).
fn remove_stale_temps(path: &Path) {
    let Some(name) = path.file_name().map(|n| n.to_string_lossy().into_owned()) else {
        return;
    };
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let head = format!(".{name}.annotate-");
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return;
    };
    for e in entries.flatten() {
        let f = e.file_name().to_string_lossy().into_owned();
        let Some(pid) = f
            .strip_prefix(&head)
            .and_then(|r| r.strip_suffix(".tmp"))
            .and_then(|p| p.parse::<u32>().ok())
        else {
            continue;
        };
        let alive = Path::new("/proc").join(pid.to_string()).exists();
        if cfg!(target_os = "linux") && !alive && pid != std::process::id() {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

/// `FILE.bak` (or `FILE.bak.2`, … when that exists).
fn backup_name(path: &Path) -> PathBuf {
    let base = format!("{}.bak", path.display());
    let mut p = PathBuf::from(&base);
    let mut n = 2;
    while p.exists() {
        p = PathBuf::from(format!("{base}.{n}"));
        n += 1;
    }
    p
}

/// Applies `edit` to the recording at `path` (see the module docs for the safety rules);
/// `repair` allows rewriting a damaged file.
pub fn apply(path: &Path, edit: &Edit, repair: bool) -> Result<EditResult, AnnotateError> {
    let io_at = |p: &Path| {
        let p = p.display().to_string();
        move |e: std::io::Error| AnnotateError::Io {
            path: p.clone(),
            message: e.to_string(),
        }
    };
    // Held until the new file has replaced this one: a recorder holding it means the file is
    // still being written.
    let lock = std::fs::File::open(path).map_err(io_at(path))?;
    if lock.try_lock().is_err() {
        return Err(AnnotateError::Locked {
            path: path.display().to_string(),
        });
    }
    let bytes = read_file(path)?;
    let l = load_bytes(&path.display().to_string(), &bytes)?;
    if let Some(damage) = &l.facts.damage
        && !repair
    {
        return Err(AnnotateError::Damaged {
            path: path.display().to_string(),
            damage: damage.clone(),
        });
    }
    if l.foreign_messages > 0 {
        return Err(AnnotateError::Input(format!(
            "{}: {} messages are on channels this tool does not know; annotate would not copy \
             them, so it leaves the file alone",
            path.display(),
            l.foreign_messages
        )));
    }
    let Plan {
        pending,
        added,
        removed,
    } = plan(&l, edit).map_err(AnnotateError::Input)?;
    remove_stale_temps(path);
    let tmp = temp_name(path, std::process::id());
    let expected_messages = match rewrite(&bytes, &tmp, &l, &pending) {
        Ok(n) => n,
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            return Err(e);
        }
    };
    // Read the new file back before it replaces anything.
    let verify = |message: String| AnnotateError::Verify {
        path: path.display().to_string(),
        tmp: tmp.display().to_string(),
        message,
    };
    let back = load(&tmp).map_err(|e| verify(e.to_string()))?;
    let check = (|| {
        if !back.facts.closed_cleanly {
            return Err(format!(
                "not closed cleanly: {}",
                back.facts.damage.clone().unwrap_or_default()
            ));
        }
        if back.facts.messages != expected_messages {
            return Err(format!(
                "{} messages instead of {expected_messages}",
                back.facts.messages
            ));
        }
        let mut want: Vec<(String, AnnotationMsg)> = pending
            .iter()
            .map(|p| (p.vehicle.clone(), p.msg.clone()))
            .collect();
        let mut got: Vec<(String, AnnotationMsg)> = back
            .vehicles
            .iter()
            .flat_map(|(v, d)| d.annotations.iter().map(|a| (v.clone(), a.msg.clone())))
            .collect();
        want.sort_by_key(|(v, a)| (v.clone(), a.id));
        got.sort_by_key(|(v, a)| (v.clone(), a.id));
        if want != got {
            return Err("the windows read back differ from those written".into());
        }
        Ok(())
    })();
    if let Err(m) = check {
        let _ = std::fs::remove_file(&tmp);
        return Err(verify(m));
    }
    std::fs::File::open(&tmp)
        .and_then(|f| f.sync_all())
        .map_err(io_at(&tmp))?;
    let kept = if l.facts.damage.is_some() {
        // A repair: the damaged original stays beside the new file.
        let bak = backup_name(path);
        std::fs::rename(path, &bak).map_err(|e| AnnotateError::Io {
            path: path.display().to_string(),
            message: format!("keeping it as {}: {e}", bak.display()),
        })?;
        Some(bak)
    } else {
        None
    };
    std::fs::rename(&tmp, path).map_err(|e| AnnotateError::Io {
        path: path.display().to_string(),
        message: format!("renaming {} over it: {e}", tmp.display()),
    })?;
    drop(lock);
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        // Make the rename itself durable (best effort: not every platform can open a dir).
        if let Ok(d) = std::fs::File::open(dir) {
            let _ = d.sync_all();
        }
    }
    Ok(EditResult {
        added,
        removed,
        repaired: l.facts.damage.clone(),
        backup: kept.map(|b| b.display().to_string()),
        windows: back
            .vehicles
            .iter()
            .map(|(v, d)| (v.clone(), windows(d)))
            .collect(),
        messages: back.facts.messages,
    })
}

/// Copies every message but the old annotations into `tmp`, the new ones at their receive
/// times; returns the number of messages written.
fn rewrite(
    original: &[u8],
    tmp: &Path,
    l: &Loaded,
    pending: &[Pending],
) -> Result<u64, AnnotateError> {
    let mut out = McapOut::create(tmp, crate::WRITER)?;
    for (name, entries) in &l.facts.metadata {
        out.metadata(name, entries.clone())?;
    }
    if let Some(d) = &l.facts.damage {
        let mut m = BTreeMap::new();
        m.insert("damage".to_string(), d.clone());
        m.insert("messages_read".to_string(), l.facts.messages.to_string());
        let lost: u64 = l.facts.damages.iter().filter_map(|d| d.messages_lost).sum();
        m.insert("messages_lost_known".to_string(), lost.to_string());
        m.insert(
            "repaired_at".to_string(),
            shared::time::format_utc(onboard::telemetry::unix_ns() as i64),
        );
        m.insert("repaired_by".to_string(), crate::WRITER.to_string());
        out.metadata("repair", m)?;
    }
    let prefixes: BTreeMap<&str, &str> = l
        .vehicles
        .iter()
        .map(|(v, d)| (v.as_str(), d.prefix.as_str()))
        .collect();
    let mut queue = pending.iter().peekable();
    let mut written = 0u64;
    let mut failure: Option<McapOutError> = None;
    let write_annotation = |out: &mut McapOut, p: &Pending| -> Result<bool, McapOutError> {
        let prefix = prefixes
            .get(p.vehicle.as_str())
            .copied()
            .unwrap_or(shared::keys::DEFAULT_PREFIX);
        let key = shared::keys::VehicleKeys::new(prefix, &p.vehicle).topic(Topic::Annotation);
        let data = serde_json::to_vec(&p.msg).unwrap_or_default();
        out.write(
            &key,
            Topic::Annotation,
            p.msg.seq,
            p.log_time_ns,
            p.msg.stamp_ns,
            &data,
        )
    };
    let pb = crate::progress_bar(l.facts.messages, "rewriting");
    scan_bytes(&l.facts.path, original, &mut |m| {
        pb.inc(1);
        let Some((_, _, topic)) = split_key(m.key) else {
            return true;
        };
        if topic == Topic::Annotation {
            return true;
        }
        while let Some(p) = queue.next_if(|p| p.log_time_ns <= m.log_time_ns) {
            if let Err(e) = write_annotation(&mut out, p) {
                failure = Some(e);
                return false;
            }
            written += 1;
        }
        match out.write(
            m.key,
            topic,
            m.sequence as u64,
            m.log_time_ns,
            m.publish_time_ns,
            m.data,
        ) {
            Ok(_) => {
                written += 1;
                true
            }
            Err(e) => {
                failure = Some(e);
                false
            }
        }
    })?;
    pb.finish_and_clear();
    if let Some(e) = failure {
        return Err(e.into());
    }
    for p in queue {
        write_annotation(&mut out, p)?;
        written += 1;
    }
    // The Foxglove messages are derived again from what was written (the new windows too).
    let derived: u64 = out.foxglove_counts().values().sum();
    out.finish()?;
    Ok(written + derived)
}
