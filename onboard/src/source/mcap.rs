//! `mcap:REC.mcap[@VEHICLE]`: the raw `imu` and `gps` messages of a recording (with the
//! `reference` when there is one), as the estimator saw them, for re-estimation with other
//! settings. Read as a stream: a first pass checks that the recording can be re-estimated
//! (every sample, no sequence gap) and finds its vehicles; the second joins imu, gps and
//! reference by stamp in a window of a few seconds (messages of one sample travel on
//! different keys and may arrive out of order) and hands the rows on one at a time.

use super::{RowSource, SourceError};
use crate::csvio::{RecordingInfo, RefFrame, Row};
use crate::math::Quat;
use shared::messages::{GpsMsg, ImuMsg, ReferenceMsg, Topic};
use shared::recording::{RawMessage, scan, split_key};
use shared::{GpsEpoch, GpsFix, ImuSample, SensorSample};
use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::sync::mpsc::{Receiver, sync_channel};

/// Rows are emitted once the newest imu stamp is this far past them.
const JOIN_WINDOW_NS: u64 = 3_000_000_000;

/// Sequence numbers seen, without keeping them all: exact within a window of the last 8192.
#[derive(Default)]
struct SeqCount {
    recent: BTreeSet<u64>,
    distinct_before: u64,
    min: Option<u64>,
    max: Option<u64>,
}

impl SeqCount {
    fn add(&mut self, seq: u64) {
        self.min = Some(self.min.map_or(seq, |m| m.min(seq)));
        self.max = Some(self.max.map_or(seq, |m| m.max(seq)));
        self.recent.insert(seq);
        if self.recent.len() > 8192 {
            self.recent.pop_first();
            self.distinct_before += 1;
        }
    }

    /// Sequence numbers missing between the first and the last.
    fn missing(&self) -> u64 {
        match (self.min, self.max) {
            (Some(lo), Some(hi)) => {
                (hi - lo + 1).saturating_sub(self.distinct_before + self.recent.len() as u64)
            }
            _ => 0,
        }
    }
}

#[derive(Default)]
struct VehicleScan {
    imu: u64,
    gps: u64,
    references: u64,
    decimation: Option<u32>,
    seqs: SeqCount,
}

#[derive(Default)]
struct Pending {
    imu: Option<ImuMsg>,
    gps: Option<GpsMsg>,
    reference: Option<[f64; 4]>,
}

pub struct McapRows {
    info: RecordingInfo,
    rx: Receiver<Result<Row, String>>,
    done: bool,
}

fn vehicle_of<'a>(m: &RawMessage<'a>) -> Option<(&'a str, Topic)> {
    let (_, vehicle, topic) = split_key(m.key)?;
    (m.encoding == "json").then_some((vehicle, topic))
}

impl McapRows {
    pub fn open(path: &Path, vehicle: Option<&str>) -> Result<Self, SourceError> {
        let name = path.display().to_string();
        // Pass 1: which vehicles, and can this one be re-estimated?
        let mut vehicles: BTreeMap<String, VehicleScan> = BTreeMap::new();
        let mut bad_imu: Option<String> = None;
        let facts = scan(path, |m| {
            let Some((v, topic)) = vehicle_of(m) else {
                return true;
            };
            let entry = vehicles.entry(v.to_string()).or_default();
            match topic {
                Topic::Imu => match serde_json::from_slice::<ImuMsg>(m.data) {
                    Ok(msg) => {
                        entry.imu += 1;
                        entry.seqs.add(msg.seq);
                        if msg.decimation != 1 {
                            entry.decimation = Some(msg.decimation);
                        }
                    }
                    Err(e) => {
                        bad_imu
                            .get_or_insert_with(|| format!("an imu message does not decode: {e}"));
                    }
                },
                Topic::Gps => entry.gps += 1,
                Topic::Reference => entry.references += 1,
                _ => {}
            }
            true
        })?;
        if let Some(d) = &facts.damage {
            eprintln!("warning: {name} is damaged: {d}; re-estimating what could be read");
        }
        if let Some(d) = &facts.repaired {
            eprintln!("warning: {name} was repaired from a damaged recording: {d}");
        }
        let list = || vehicles.keys().cloned().collect::<Vec<_>>().join(", ");
        let vid = match vehicle {
            Some(v) => {
                if !vehicles.contains_key(v) {
                    return Err(SourceError::Mcap(format!(
                        "{name}: no vehicle {v:?} (it holds {})",
                        list()
                    )));
                }
                v.to_string()
            }
            None => match vehicles.len() {
                1 => vehicles.keys().next().cloned().unwrap_or_default(),
                0 => {
                    return Err(SourceError::Mcap(format!(
                        "{name}: holds no vehicle's messages"
                    )));
                }
                _ => {
                    return Err(SourceError::Mcap(format!(
                        "{name}: holds several vehicles ({}); choose one with mcap:{name}@VEHICLE",
                        list()
                    )));
                }
            },
        };
        let bad = |m: String| SourceError::Mcap(format!("{name}: vehicle {vid}: {m}"));
        let v = &vehicles[&vid];
        if let Some(e) = bad_imu {
            return Err(bad(e));
        }
        if v.imu == 0 {
            return Err(bad("no imu messages: nothing to re-estimate from".into()));
        }
        if let Some(d) = v.decimation {
            return Err(bad(format!(
                "the imu channel holds every {d}-th sample (published with --imu-decimation {d}); \
                 re-estimation needs every sample"
            )));
        }
        let missing = v.seqs.missing();
        if missing > 0 {
            return Err(bad(format!(
                "{missing} imu sequence numbers missing (samples lost on the link); \
                 re-estimation needs every sample"
            )));
        }
        let info = RecordingInfo {
            path: name.clone(),
            ref_frame: (v.references > 0).then_some(RefFrame::Ned),
            has_gps_valid: v.gps > 0,
            has_movement: false,
        };
        // Pass 2, in a thread: join by stamp, hand rows on.
        let (tx, rx) = sync_channel::<Result<Row, String>>(1024);
        let path = path.to_path_buf();
        std::thread::Builder::new()
            .name("mcap-source".into())
            .spawn(move || {
                let mut pending: BTreeMap<u64, Pending> = BTreeMap::new();
                let mut newest_imu = 0u64;
                let mut gps_state: Option<bool> = None;
                let mut failed = false;
                let emit = |p: Pending, stamp: u64, gps_state: &mut Option<bool>| -> bool {
                    let Some(imu) = p.imu else { return true };
                    let row = row(stamp, imu, p.gps, p.reference, gps_state);
                    tx.send(row).is_ok()
                };
                let result = scan(&path, |m| {
                    let Some((v, topic)) = vehicle_of(m) else {
                        return true;
                    };
                    if v != vid {
                        return true;
                    }
                    match topic {
                        Topic::Imu => {
                            if let Ok(msg) = serde_json::from_slice::<ImuMsg>(m.data) {
                                newest_imu = newest_imu.max(msg.stamp_ns);
                                let slot = pending.entry(msg.stamp_ns).or_default();
                                if slot.imu.is_none() {
                                    slot.imu = Some(msg);
                                }
                            }
                        }
                        Topic::Gps => {
                            if let Ok(msg) = serde_json::from_slice::<GpsMsg>(m.data) {
                                let stamp = msg.stamp_ns;
                                pending.entry(stamp).or_default().gps = Some(msg);
                            }
                        }
                        Topic::Reference => {
                            if let Ok(msg) = serde_json::from_slice::<ReferenceMsg>(m.data) {
                                pending.entry(msg.stamp_ns).or_default().reference =
                                    Some(msg.q_ned_from_body);
                            }
                        }
                        _ => return true,
                    }
                    while let Some(entry) = pending.first_entry() {
                        if *entry.key() + JOIN_WINDOW_NS > newest_imu {
                            break;
                        }
                        let (stamp, p) = entry.remove_entry();
                        if !emit(p, stamp, &mut gps_state) {
                            failed = true;
                            return false;
                        }
                    }
                    true
                });
                if failed {
                    return;
                }
                if let Err(e) = result {
                    let _ = tx.send(Err(e.to_string()));
                    return;
                }
                while let Some((stamp, p)) = pending.pop_first() {
                    if !emit(p, stamp, &mut gps_state) {
                        return;
                    }
                }
            })
            .map_err(|e| SourceError::Thread(e.to_string()))?;
        Ok(Self {
            info,
            rx,
            done: false,
        })
    }
}

fn row(
    stamp: u64,
    m: ImuMsg,
    gps: Option<GpsMsg>,
    reference: Option<[f64; 4]>,
    gps_state: &mut Option<bool>,
) -> Result<Row, String> {
    let epoch = match gps {
        None => None,
        Some(g) if g.valid => match (g.lat_deg, g.lon_deg, g.alt_m, g.vel_ned_m_s) {
            (Some(lat_deg), Some(lon_deg), Some(alt_m), Some(vel_ned_m_s)) => {
                Some(GpsEpoch::Fix(GpsFix {
                    lat_deg,
                    lon_deg,
                    alt_m,
                    vel_ned_m_s,
                }))
            }
            _ => {
                return Err(format!(
                    "gps message #{} claims a fix but lacks a position or velocity",
                    g.seq
                ));
            }
        },
        Some(_) => Some(GpsEpoch::NoFix),
    };
    if let Some(e) = &epoch {
        *gps_state = Some(matches!(e, GpsEpoch::Fix(_)));
    }
    Ok(Row {
        sample: SensorSample {
            imu: ImuSample {
                stamp_ns: stamp,
                gyr_body_rad_s: m.gyr_body_rad_s,
                acc_body_m_s2: m.acc_body_m_s2,
                mag_body_ut: m.mag_body_ut,
            },
            gps: epoch,
        },
        ref_q_ned_from_body: reference
            .map(|a| Quat::from_quaternion(nalgebra::Quaternion::new(a[0], a[1], a[2], a[3]))),
        movement: None,
        gps_valid_state: *gps_state,
        ref_gyr_body_rad_s: None,
    })
}

impl RowSource for McapRows {
    fn info(&self) -> &RecordingInfo {
        &self.info
    }

    fn next_row(&mut self) -> Result<Option<Row>, SourceError> {
        if self.done {
            return Ok(None);
        }
        match self.rx.recv() {
            Ok(Ok(r)) => Ok(Some(r)),
            Ok(Err(e)) => {
                self.done = true;
                Err(SourceError::Mcap(format!("{}: {e}", self.info.path)))
            }
            Err(_) => {
                self.done = true;
                Ok(None)
            }
        }
    }
}
