//! MAVLink 1 and 2 (`mavlink:serial:…`, `mavlink:udpin:…`, `mavlink:tcp:…`).
//!
//! The framing is ours (so that discarded bytes and checksum failures are counted, and the
//! receive time of each frame is that of its first byte); the message definitions and payload
//! decoding are the `mavlink` crate's (common dialect).
//!
//! | message | gives |
//! |---|---|
//! | HIGHRES_IMU (105) | gyro rad/s, accel m/s², mag gauss (×100 → µT), `time_usec`; only the fields `fields_updated` marks; `id` = IMU instance |
//! | SCALED_IMU / SCALED_IMU2 / SCALED_IMU3 (26/116/129) | mrad/s, mG, mgauss, `time_boot_ms` (1 ms: smoothed); instances 0/1/2 |
//! | RAW_IMU (27) | as SCALED_IMU in ArduPilot's units (the standard gives raw counts no unit), `time_usec`, `id` |
//! | HIL_GPS (113), GPS_INPUT (232) | position and NED velocity (preferred when sent) |
//! | GPS_RAW_INT (24) | position, ground speed and course; vertical velocity from the altitude rate |
//! | SYSTEM_TIME (2) | UTC of the autopilot's boot clock |
//!
//! The best IMU message seen for the chosen instance is used (HIGHRES_IMU over SCALED_IMU over
//! RAW_IMU), from one system (the first that sends IMU data, or `?sys=`).

use super::device::{FrameBuffer, Protocol, Rx};
use super::gps::{AltitudeRate, ned_from_speed_course};
use super::{GpsReading, ImuReading, Item, SensorTime, SourceCounters};
use mavlink::dialects::common::{
    GPS_INPUT_DATA, GPS_RAW_INT_DATA, HIGHRES_IMU_DATA, HIL_GPS_DATA, MavMessage, RAW_IMU_DATA,
    SCALED_IMU_DATA, SCALED_IMU2_DATA, SCALED_IMU3_DATA, SYSTEM_TIME_DATA,
};
use mavlink::{MavlinkVersion, Message, MessageData};
use shared::messages::{EventKind, GpsReceiverMsg, Severity};
use shared::time::gps_week_ms_to_utc_ns;
use shared::{GpsEpoch, GpsFix};

/// Clocks of a MAVLink stream: the autopilot's boot clock, and UNIX time (a `time_usec` large
/// enough to be one).
pub const CLOCK_BOOT: u8 = 0;
pub const CLOCK_UNIX: u8 = 1;

const STX_V1: u8 = 0xFE;
const STX_V2: u8 = 0xFD;
const G: f64 = 9.80665;
/// A `time_usec` above this is UNIX time (2001-09-09), below it time since boot.
const UNIX_THRESHOLD_US: u64 = 1_000_000_000_000_000;

/// What the parser picks from the stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MavlinkOptions {
    pub imu_id: u8,
    pub system_id: Option<u8>,
    pub imu: bool,
    pub gps: bool,
}

/// IMU message kinds, worst first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum ImuKind {
    Raw,
    Scaled,
    Highres,
}

impl ImuKind {
    fn name(self) -> &'static str {
        match self {
            ImuKind::Raw => "RAW_IMU",
            ImuKind::Scaled => "SCALED_IMU",
            ImuKind::Highres => "HIGHRES_IMU",
        }
    }
}

/// The time field of SCALED_IMU* (ms since boot) and RAW_IMU (µs).
#[derive(Debug, Clone, Copy)]
enum ScaledTime {
    BootMs(u32),
    Usec(u64),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum GpsKind {
    RawInt,
    WithNedVelocity,
}

/// Smooths a clock that ticks in whole milliseconds (SCALED_IMU's `time_boot_ms`) into sample
/// times: a phase-locked sample counter (period and phase follow the ms clock slowly, so the
/// quantisation does not reach the intervals).
#[derive(Debug, Clone, Default)]
struct MsClock {
    last: Option<(f64, f64)>,
    period_ns: Option<f64>,
}

impl MsClock {
    fn time_ns(&mut self, ms: u32) -> i64 {
        let t = ms as f64 * 1e6 + 0.5e6;
        let Some((last, _)) = self.last else {
            self.last = Some((t, t));
            return t as i64;
        };
        let Some(p) = self.period_ns else {
            if t > last {
                self.period_ns = Some(t - last);
            }
            self.last = Some((t, t));
            return t as i64;
        };
        let predicted = last + p;
        let r = t - predicted;
        if r.abs() > 3e6 || r.abs() > 2.0 * p {
            // A gap or a restart: follow the clock.
            self.last = Some((t, t));
            return t as i64;
        }
        let out = predicted + r / 16.0;
        self.period_ns = Some(p + r / 256.0);
        self.last = Some((out, t));
        out as i64
    }

    fn reset(&mut self) {
        *self = Self::default();
    }
}

/// The MAVLink byte parser.
pub struct MavlinkParser {
    opts: MavlinkOptions,
    buf: FrameBuffer,
    system: Option<u8>,
    imu_kind: Option<ImuKind>,
    gps_kind: Option<GpsKind>,
    ms_clock: MsClock,
    alt_rate: AltitudeRate,
    /// Other systems heard (each told once).
    others_told: [bool; 256],
}

impl MavlinkParser {
    pub fn new(opts: MavlinkOptions) -> Self {
        Self {
            system: opts.system_id,
            opts,
            buf: FrameBuffer::default(),
            imu_kind: None,
            gps_kind: None,
            ms_clock: MsClock::default(),
            alt_rate: AltitudeRate::default(),
            others_told: [false; 256],
        }
    }

    /// One complete frame with a good checksum.
    #[allow(clippy::too_many_arguments)]
    fn frame(
        &mut self,
        version: MavlinkVersion,
        system: u8,
        msgid: u32,
        payload: &[u8],
        rx: Rx,
        c: &SourceCounters,
        out: &mut Vec<(Rx, Item)>,
    ) {
        let ignored = |c: &SourceCounters| SourceCounters::add(&c.ignored, 1);
        let is_imu = matches!(
            msgid,
            HIGHRES_IMU_DATA::ID
                | SCALED_IMU_DATA::ID
                | SCALED_IMU2_DATA::ID
                | SCALED_IMU3_DATA::ID
                | RAW_IMU_DATA::ID
        );
        match self.system {
            None if (is_imu && self.opts.imu) || (is_gps(msgid) && self.opts.gps) => {
                self.system = Some(system);
                out.push((
                    rx,
                    Item::Event {
                        kind: EventKind::Source,
                        severity: Severity::Info,
                        text: format!("MAVLink: using system {system}"),
                    },
                ));
            }
            Some(s) if s != system => {
                if (is_imu || is_gps(msgid)) && !self.others_told[system as usize] {
                    self.others_told[system as usize] = true;
                    out.push((
                        rx,
                        Item::Event {
                            kind: EventKind::Source,
                            severity: Severity::Warn,
                            text: format!(
                                "MAVLink: system {system} also sends sensor data; ignored (using system {s}; choose with ?sys=)"
                            ),
                        },
                    ));
                }
                return ignored(c);
            }
            _ => {}
        }
        if self.system.is_none() {
            return ignored(c);
        }
        let undecodable = |c: &SourceCounters| SourceCounters::add(&c.undecodable, 1);
        match msgid {
            HIGHRES_IMU_DATA::ID if self.opts.imu => {
                match HIGHRES_IMU_DATA::deser(version, payload) {
                    Ok(m) => self.highres(&m, rx, c, out),
                    Err(_) => undecodable(c),
                }
            }
            SCALED_IMU_DATA::ID | SCALED_IMU2_DATA::ID | SCALED_IMU3_DATA::ID if self.opts.imu => {
                // The three messages have the same fields.
                macro_rules! as_scaled {
                    ($ty:ty) => {
                        <$ty>::deser(version, payload)
                            .ok()
                            .map(|m| SCALED_IMU_DATA {
                                time_boot_ms: m.time_boot_ms,
                                xacc: m.xacc,
                                yacc: m.yacc,
                                zacc: m.zacc,
                                xgyro: m.xgyro,
                                ygyro: m.ygyro,
                                zgyro: m.zgyro,
                                xmag: m.xmag,
                                ymag: m.ymag,
                                zmag: m.zmag,
                                temperature: m.temperature,
                            })
                    };
                }
                let (instance, d) = match msgid {
                    SCALED_IMU_DATA::ID => (0, SCALED_IMU_DATA::deser(version, payload).ok()),
                    SCALED_IMU2_DATA::ID => (1, as_scaled!(SCALED_IMU2_DATA)),
                    _ => (2, as_scaled!(SCALED_IMU3_DATA)),
                };
                match d {
                    None => undecodable(c),
                    Some(_) if instance != self.opts.imu_id => ignored(c),
                    Some(m) => self.imu_scaled(
                        ImuKind::Scaled,
                        ScaledTime::BootMs(m.time_boot_ms),
                        [
                            [m.xgyro, m.ygyro, m.zgyro],
                            [m.xacc, m.yacc, m.zacc],
                            [m.xmag, m.ymag, m.zmag],
                        ],
                        rx,
                        c,
                        out,
                    ),
                }
            }
            RAW_IMU_DATA::ID if self.opts.imu => match RAW_IMU_DATA::deser(version, payload) {
                Err(_) => undecodable(c),
                Ok(m) if m.id != self.opts.imu_id => ignored(c),
                Ok(m) => self.imu_scaled(
                    ImuKind::Raw,
                    ScaledTime::Usec(m.time_usec),
                    [
                        [m.xgyro, m.ygyro, m.zgyro],
                        [m.xacc, m.yacc, m.zacc],
                        [m.xmag, m.ymag, m.zmag],
                    ],
                    rx,
                    c,
                    out,
                ),
            },
            HIL_GPS_DATA::ID if self.opts.gps => match HIL_GPS_DATA::deser(version, payload) {
                Err(_) => undecodable(c),
                Ok(m) if m.id != 0 => ignored(c),
                Ok(m) => {
                    if self.use_gps_kind(GpsKind::WithNedVelocity) {
                        let fix = (m.fix_type >= 3).then(|| GpsFix {
                            lat_deg: m.lat as f64 * 1e-7,
                            lon_deg: m.lon as f64 * 1e-7,
                            alt_m: m.alt as f64 / 1000.0,
                            vel_ned_m_s: [
                                m.vn as f64 / 100.0,
                                m.ve as f64 / 100.0,
                                m.vd as f64 / 100.0,
                            ],
                        });
                        let receiver = GpsReceiverMsg {
                            fix: fix_name(m.fix_type).into(),
                            satellites: (m.satellites_visible != u8::MAX)
                                .then_some(m.satellites_visible as u32),
                            ..Default::default()
                        };
                        self.gps(usec_time(m.time_usec), fix, receiver, rx, c, out);
                    } else {
                        ignored(c);
                    }
                }
            },
            GPS_INPUT_DATA::ID if self.opts.gps => match GPS_INPUT_DATA::deser(version, payload) {
                Err(_) => undecodable(c),
                Ok(m) if m.gps_id != 0 => ignored(c),
                Ok(m) => {
                    if self.use_gps_kind(GpsKind::WithNedVelocity) {
                        self.gps_input(&m, rx, c, out);
                    } else {
                        ignored(c);
                    }
                }
            },
            GPS_RAW_INT_DATA::ID if self.opts.gps => {
                match GPS_RAW_INT_DATA::deser(version, payload) {
                    Err(_) => undecodable(c),
                    Ok(m) => {
                        if self.use_gps_kind(GpsKind::RawInt) {
                            self.gps_raw_int(&m, rx, c, out);
                        } else {
                            ignored(c);
                        }
                    }
                }
            }
            SYSTEM_TIME_DATA::ID => match SYSTEM_TIME_DATA::deser(version, payload) {
                Err(_) => undecodable(c),
                Ok(m) if m.time_unix_usec > UNIX_THRESHOLD_US => out.push((
                    rx,
                    Item::Utc {
                        time: SensorTime {
                            clock: CLOCK_BOOT,
                            t_ns: m.time_boot_ms as i64 * 1_000_000,
                        },
                        utc_unix_ns: (m.time_unix_usec as i64).saturating_mul(1000),
                    },
                )),
                Ok(_) => ignored(c),
            },
            _ => ignored(c),
        }
    }

    /// Whether readings of this kind are used (the best kind seen wins).
    fn use_imu_kind(&mut self, kind: ImuKind, rx: Rx, out: &mut Vec<(Rx, Item)>) -> bool {
        match self.imu_kind {
            Some(k) if k > kind => false,
            Some(k) if k == kind => true,
            _ => {
                self.imu_kind = Some(kind);
                out.push((
                    rx,
                    Item::Event {
                        kind: EventKind::Source,
                        severity: Severity::Info,
                        text: format!(
                            "MAVLink: IMU instance {} from {}",
                            self.opts.imu_id,
                            kind.name()
                        ),
                    },
                ));
                true
            }
        }
    }

    fn use_gps_kind(&mut self, kind: GpsKind) -> bool {
        match self.gps_kind {
            Some(k) if k > kind => false,
            _ => {
                self.gps_kind = Some(kind);
                true
            }
        }
    }

    fn highres(
        &mut self,
        m: &HIGHRES_IMU_DATA,
        rx: Rx,
        c: &SourceCounters,
        out: &mut Vec<(Rx, Item)>,
    ) {
        let bits = m.fields_updated.bits();
        // Acceleration and rate must both be new for a sample (the message also carries
        // pressure and temperature updates on their own).
        if m.id != self.opts.imu_id || bits & 0x3F != 0x3F {
            return SourceCounters::add(&c.ignored, 1);
        }
        if !self.use_imu_kind(ImuKind::Highres, rx, out) {
            return SourceCounters::add(&c.ignored, 1);
        }
        let f = |v: f32| v as f64;
        SourceCounters::add(&c.imu_readings, 1);
        out.push((
            rx,
            Item::Imu(ImuReading {
                time: usec_time(m.time_usec),
                gyr_body_rad_s: [f(m.xgyro), f(m.ygyro), f(m.zgyro)],
                acc_body_m_s2: [f(m.xacc), f(m.yacc), f(m.zacc)],
                mag_body_ut: (bits & 0x1C0 == 0x1C0)
                    .then(|| [f(m.xmag) * 100.0, f(m.ymag) * 100.0, f(m.zmag) * 100.0]),
            }),
        ));
    }

    /// A SCALED_IMU* or RAW_IMU reading: `[gyro mrad/s, accel mG, field mgauss]`.
    fn imu_scaled(
        &mut self,
        kind: ImuKind,
        time: ScaledTime,
        [gyr_mrad_s, acc_mg, mag_mgauss]: [[i16; 3]; 3],
        rx: Rx,
        c: &SourceCounters,
        out: &mut Vec<(Rx, Item)>,
    ) {
        if !self.use_imu_kind(kind, rx, out) {
            return SourceCounters::add(&c.ignored, 1);
        }
        let time = match time {
            ScaledTime::BootMs(ms) => SensorTime {
                clock: CLOCK_BOOT,
                t_ns: self.ms_clock.time_ns(ms),
            },
            ScaledTime::Usec(us) => usec_time(us),
        };
        SourceCounters::add(&c.imu_readings, 1);
        // A magnetometer that is not there reads exactly 0 on all axes.
        let mag = (mag_mgauss != [0, 0, 0]).then(|| mag_mgauss.map(|v| v as f64 * 0.1));
        out.push((
            rx,
            Item::Imu(ImuReading {
                time,
                gyr_body_rad_s: gyr_mrad_s.map(|v| v as f64 * 1e-3),
                acc_body_m_s2: acc_mg.map(|v| v as f64 * 1e-3 * G),
                mag_body_ut: mag,
            }),
        ));
    }

    fn gps(
        &mut self,
        time: SensorTime,
        fix: Option<GpsFix>,
        receiver: GpsReceiverMsg,
        rx: Rx,
        c: &SourceCounters,
        out: &mut Vec<(Rx, Item)>,
    ) {
        SourceCounters::add(&c.gps_epochs, 1);
        out.push((
            rx,
            Item::Gps(Box::new(GpsReading {
                time,
                epoch: match fix {
                    Some(f) => GpsEpoch::Fix(f),
                    None => GpsEpoch::NoFix,
                },
                receiver,
            })),
        ));
    }

    fn gps_input(
        &mut self,
        m: &GPS_INPUT_DATA,
        rx: Rx,
        c: &SourceCounters,
        out: &mut Vec<(Rx, Item)>,
    ) {
        let ignore = m.ignore_flags.bits();
        let fix_type = m.fix_type as u8;
        let time = usec_time(m.time_usec);
        let alt_m = m.alt as f64;
        if m.time_week > 0 {
            out.push((
                rx,
                Item::Utc {
                    time,
                    utc_unix_ns: gps_week_ms_to_utc_ns(m.time_week as u32, m.time_week_ms),
                },
            ));
        }
        // Without a vertical velocity (ignore flag VEL_VERT) it comes from the altitude rate.
        let vd = if ignore & 16 != 0 {
            self.alt_rate.push(time.t_ns, alt_m)
        } else {
            Some(m.vd as f64)
        };
        let fix = match vd {
            Some(vd) if fix_type >= 3 && ignore & 8 == 0 => Some(GpsFix {
                lat_deg: m.lat as f64 * 1e-7,
                lon_deg: m.lon as f64 * 1e-7,
                alt_m,
                vel_ned_m_s: [m.vn as f64, m.ve as f64, vd],
            }),
            // The first epoch of a fix has no altitude rate yet: it is not an outage either.
            None if fix_type >= 3 => return SourceCounters::add(&c.ignored, 1),
            _ => None,
        };
        let positive = |v: f32, flag: u16| (ignore & flag == 0 && v > 0.0).then_some(v as f64);
        let receiver = GpsReceiverMsg {
            fix: fix_name(fix_type).into(),
            satellites: Some(m.satellites_visible as u32),
            h_acc_m: positive(m.horiz_accuracy, 64),
            v_acc_m: positive(m.vert_accuracy, 128),
            s_acc_m_s: positive(m.speed_accuracy, 32),
            vel_d_from_altitude: ignore & 16 != 0,
            utc_unix_ns: (m.time_week > 0)
                .then(|| gps_week_ms_to_utc_ns(m.time_week as u32, m.time_week_ms) as u64),
        };
        self.gps(time, fix, receiver, rx, c, out);
    }

    fn gps_raw_int(
        &mut self,
        m: &GPS_RAW_INT_DATA,
        rx: Rx,
        c: &SourceCounters,
        out: &mut Vec<(Rx, Item)>,
    ) {
        let fix_type = m.fix_type as u8;
        let time = usec_time(m.time_usec);
        let alt_mm = if m.alt_ellipsoid != 0 {
            m.alt_ellipsoid
        } else {
            m.alt
        };
        let alt_m = alt_mm as f64 / 1000.0;
        let vd = if fix_type >= 3 {
            self.alt_rate.push(time.t_ns, alt_m)
        } else {
            self.alt_rate.clear();
            None
        };
        let fix = match vd {
            Some(vd) if m.vel != u16::MAX && m.cog != u16::MAX => Some(GpsFix {
                lat_deg: m.lat as f64 * 1e-7,
                lon_deg: m.lon as f64 * 1e-7,
                alt_m,
                vel_ned_m_s: ned_from_speed_course(m.vel as f64 / 100.0, m.cog as f64 / 100.0, vd),
            }),
            // The first epoch of a fix has no altitude rate yet: it is not an outage either.
            None if fix_type >= 3 => return SourceCounters::add(&c.ignored, 1),
            _ => None,
        };
        let mm = |v: u32| (v > 0 && v != u32::MAX).then_some(v as f64 / 1000.0);
        let receiver = GpsReceiverMsg {
            fix: fix_name(fix_type).into(),
            satellites: (m.satellites_visible != u8::MAX).then_some(m.satellites_visible as u32),
            h_acc_m: mm(m.h_acc),
            v_acc_m: mm(m.v_acc),
            s_acc_m_s: mm(m.vel_acc),
            vel_d_from_altitude: true,
            utc_unix_ns: None,
        };
        self.gps(time, fix, receiver, rx, c, out);
    }
}

fn is_gps(msgid: u32) -> bool {
    matches!(
        msgid,
        HIL_GPS_DATA::ID | GPS_INPUT_DATA::ID | GPS_RAW_INT_DATA::ID
    )
}

fn usec_time(time_usec: u64) -> SensorTime {
    SensorTime {
        clock: if time_usec > UNIX_THRESHOLD_US {
            CLOCK_UNIX
        } else {
            CLOCK_BOOT
        },
        t_ns: (time_usec.min(i64::MAX as u64 / 1000) as i64) * 1000,
    }
}

/// MAV_GPS_FIX_TYPE in words.
fn fix_name(fix_type: u8) -> &'static str {
    match fix_type {
        0 => "no-gps",
        1 => "no-fix",
        2 => "2d",
        3 => "3d",
        4 => "dgps",
        5 => "rtk-float",
        6 => "rtk-fixed",
        7 => "static",
        8 => "ppp",
        _ => "unknown",
    }
}

/// CRC_EXTRA of a message id, `None` when the dialect does not know it.
fn extra_crc(msgid: u32) -> Option<u8> {
    let e = MavMessage::extra_crc(msgid);
    (e != 0 || MavMessage::default_message_from_id(msgid).is_some()).then_some(e)
}

/// Frame length from its first bytes: `Some(len)` once the header is there.
fn frame_len(data: &[u8]) -> Option<usize> {
    match *data.first()? {
        STX_V1 => Some(6 + *data.get(1)? as usize + 2),
        STX_V2 => {
            let len = *data.get(1)? as usize;
            let incompat = *data.get(2)?;
            Some(10 + len + 2 + if incompat & 0x01 != 0 { 13 } else { 0 })
        }
        _ => None,
    }
}

impl Protocol for MavlinkParser {
    fn feed(&mut self, bytes: &[u8], rx: Rx, c: &SourceCounters, out: &mut Vec<(Rx, Item)>) {
        self.buf.push(bytes, rx);
        loop {
            let data = self.buf.data();
            // Skip to a start byte.
            let skip = data
                .iter()
                .position(|&b| b == STX_V1 || b == STX_V2)
                .unwrap_or(data.len());
            if skip > 0 {
                SourceCounters::add(&c.bytes_discarded, skip as u64);
                self.buf.consume(skip);
                continue;
            }
            let data = self.buf.data();
            let Some(len) = frame_len(data) else { break };
            if data.len() < len {
                break;
            }
            let frame = &data[..len];
            let (version, header_len, system, msgid) = if frame[0] == STX_V1 {
                (MavlinkVersion::V1, 6, frame[3], frame[5] as u32)
            } else {
                (
                    MavlinkVersion::V2,
                    10,
                    frame[5],
                    u32::from_le_bytes([frame[7], frame[8], frame[9], 0]),
                )
            };
            let payload_len = frame[1] as usize;
            let crc_at = header_len + payload_len;
            let Some(extra) = extra_crc(msgid) else {
                // A message this dialect does not know: trust its length only if another frame
                // (or the end of the data) follows it; otherwise the start byte was noise.
                let Some(next) = data.get(len).copied() else {
                    break;
                };
                if next == STX_V1 || next == STX_V2 {
                    SourceCounters::add(&c.ignored, 1);
                    self.buf.consume(len);
                } else {
                    SourceCounters::add(&c.bytes_discarded, 1);
                    self.buf.consume(1);
                }
                continue;
            };
            let crc = mavlink::calculate_crc(&frame[1..crc_at], extra);
            let got = u16::from_le_bytes([frame[crc_at], frame[crc_at + 1]]);
            if crc != got {
                SourceCounters::add(&c.checksum_failures, 1);
                SourceCounters::add(&c.bytes_discarded, 1);
                self.buf.consume(1);
                continue;
            }
            SourceCounters::add(&c.frames, 1);
            let payload: Vec<u8> = frame[header_len..crc_at].to_vec();
            let head_rx = self.buf.head_rx();
            self.buf.consume(len);
            self.frame(version, system, msgid, &payload, head_rx, c, out);
        }
        if self.buf.len() > FrameBuffer::MAX {
            SourceCounters::add(&c.bytes_discarded, self.buf.len() as u64);
            self.buf.clear();
        }
    }

    fn reset(&mut self) {
        self.buf.clear();
        self.ms_clock.reset();
        self.alt_rate.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::HighresImuUpdatedFlags;

    fn frame_v2(msg: &MavMessage, seq: u8) -> Vec<u8> {
        let mut payload = [0u8; 255];
        let n = msg.ser(MavlinkVersion::V2, &mut payload);
        let id = msg.message_id();
        let mut f = vec![STX_V2, n as u8, 0, 0, seq, 1, 1];
        f.extend_from_slice(&id.to_le_bytes()[..3]);
        f.extend_from_slice(&payload[..n]);
        let crc = mavlink::calculate_crc(&f[1..], MavMessage::extra_crc(id));
        f.extend_from_slice(&crc.to_le_bytes());
        f
    }

    fn frame_v1(msg: &MavMessage, seq: u8) -> Vec<u8> {
        let mut payload = [0u8; 255];
        let n = msg.ser(MavlinkVersion::V1, &mut payload);
        let id = msg.message_id();
        let mut f = vec![STX_V1, n as u8, seq, 1, 1, id as u8];
        f.extend_from_slice(&payload[..n]);
        let crc = mavlink::calculate_crc(&f[1..], MavMessage::extra_crc(id));
        f.extend_from_slice(&crc.to_le_bytes());
        f
    }

    fn highres(t_us: u64, gz: f32, id: u8) -> MavMessage {
        MavMessage::HIGHRES_IMU(HIGHRES_IMU_DATA {
            time_usec: t_us,
            xacc: 0.5,
            yacc: -0.25,
            zacc: -9.75,
            xgyro: 18.75,
            ygyro: 0.125,
            zgyro: gz,
            xmag: 0.25,
            ymag: 0.0,
            zmag: 0.5,
            fields_updated: HighresImuUpdatedFlags::from_bits_retain(0x1FF),
            id,
            ..Default::default()
        })
    }

    fn parse(bytes: &[u8], chunk: usize) -> (Vec<Item>, SourceCounters) {
        let mut p = MavlinkParser::new(MavlinkOptions {
            imu_id: 0,
            system_id: None,
            imu: true,
            gps: true,
        });
        let c = SourceCounters::default();
        let mut out = Vec::new();
        for (i, part) in bytes.chunks(chunk.max(1)).enumerate() {
            p.feed(
                part,
                Rx {
                    mono_ns: i as u64,
                    unix_ns: 0,
                },
                &c,
                &mut out,
            );
        }
        (out.into_iter().map(|(_, i)| i).collect(), c)
    }

    fn imus(items: &[Item]) -> Vec<ImuReading> {
        items
            .iter()
            .filter_map(|i| match i {
                Item::Imu(r) => Some(*r),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn highres_imu_in_v1_and_v2_with_garbage_between_frames() {
        let mut bytes = Vec::new();
        bytes.extend_from_slice(b"\x00\xFDgarbage\xFE\x03");
        bytes.extend(frame_v2(&highres(1_000, 0.5, 0), 0));
        bytes.extend(frame_v1(&highres(2_000, 0.5, 0), 1));
        let mut bad = frame_v2(&highres(3_000, 0.5, 0), 2);
        let last = bad.len() - 1;
        bad[last] ^= 0x55; // a bad checksum
        let tail: Vec<u8> = [
            frame_v2(&highres(4_000, -1.5, 1), 3), // another IMU instance
            frame_v2(&highres(5_000, 2.0, 0), 4),
        ]
        .concat();
        let without_bad = [bytes.clone(), tail.clone()].concat();
        bytes.extend(bad);
        bytes.extend(tail);
        let failures = |c: &SourceCounters| {
            c.checksum_failures
                .load(std::sync::atomic::Ordering::Relaxed)
        };
        for chunk in [1, 7, 4096] {
            let (items, c) = parse(&bytes, chunk);
            let r = imus(&items);
            assert_eq!(
                r.iter().map(|r| r.time.t_ns).collect::<Vec<_>>(),
                vec![1_000_000, 2_000_000, 5_000_000],
                "chunk {chunk}"
            );
            assert_eq!(r[0].gyr_body_rad_s, [18.75, 0.125, 0.5]);
            assert_eq!(r[0].acc_body_m_s2, [0.5, -0.25, -9.75]);
            assert_eq!(r[0].mag_body_ut, Some([25.0, 0.0, 50.0]));
            assert_eq!(r[0].time.clock, CLOCK_BOOT);
            let (_, c0) = parse(&without_bad, chunk);
            assert_eq!(
                failures(&c),
                failures(&c0) + 1,
                "the corrupted frame is one failure"
            );
            assert!(c.bytes_discarded.load(std::sync::atomic::Ordering::Relaxed) >= 11);
            assert_eq!(c.frames.load(std::sync::atomic::Ordering::Relaxed), 4);
        }
    }

    #[test]
    fn fields_updated_is_honoured() {
        let mut m = highres(1_000, 0.0, 0);
        if let MavMessage::HIGHRES_IMU(d) = &mut m {
            d.fields_updated = HighresImuUpdatedFlags::from_bits_retain(0x3F); // no magnetometer
        }
        let mut only_baro = highres(2_000, 0.0, 0);
        if let MavMessage::HIGHRES_IMU(d) = &mut only_baro {
            d.fields_updated = HighresImuUpdatedFlags::from_bits_retain(0x200);
        }
        let mut bytes = frame_v2(&m, 0);
        bytes.extend(frame_v2(&only_baro, 1));
        let (items, _) = parse(&bytes, 64);
        let r = imus(&items);
        assert_eq!(r.len(), 1);
        assert_eq!(r[0].mag_body_ut, None);
    }

    #[test]
    fn gps_raw_int_gives_velocity_from_speed_course_and_altitude_rate() {
        let gps = |k: u64| {
            MavMessage::GPS_RAW_INT(GPS_RAW_INT_DATA {
                time_usec: 1_000_000 + k * 100_000,
                lat: 417_600_000,
                lon: 1_234_100_000,
                alt: 50_000 + 100 * k as i32, // climbing 1 m/s
                vel: 1_000,                   // 10 m/s
                cog: 9_000,                   // east
                fix_type: mavlink::dialects::common::GpsFixType::GPS_FIX_TYPE_3D_FIX,
                satellites_visible: 11,
                h_acc: 1_500,
                ..Default::default()
            })
        };
        let mut bytes = Vec::new();
        for k in 0..5 {
            bytes.extend(frame_v2(&gps(k), k as u8));
        }
        let (items, _) = parse(&bytes, 33);
        let fixes: Vec<&GpsReading> = items
            .iter()
            .filter_map(|i| match i {
                Item::Gps(g) => Some(g.as_ref()),
                _ => None,
            })
            .collect();
        // The first epoch has no altitude rate yet.
        assert_eq!(fixes.len(), 4);
        let GpsEpoch::Fix(f) = fixes[3].epoch else {
            panic!("no fix")
        };
        assert!((f.vel_ned_m_s[1] - 10.0).abs() < 1e-9 && f.vel_ned_m_s[0].abs() < 1e-9);
        assert!((f.vel_ned_m_s[2] + 1.0).abs() < 1e-9, "{:?}", f.vel_ned_m_s);
        assert!((f.lat_deg - 41.76).abs() < 1e-9);
        assert_eq!(fixes[3].receiver.h_acc_m, Some(1.5));
        assert_eq!(fixes[3].receiver.fix, "3d");
        assert!(fixes[3].receiver.vel_d_from_altitude);
    }

    fn parse_with(opts: MavlinkOptions, bytes: &[u8]) -> Vec<Item> {
        let mut p = MavlinkParser::new(opts);
        let c = SourceCounters::default();
        let mut out = Vec::new();
        p.feed(bytes, Rx::default(), &c, &mut out);
        out.into_iter().map(|(_, i)| i).collect()
    }

    #[test]
    fn scaled_imu_instances_units_and_a_smoothed_millisecond_clock() {
        use mavlink::dialects::common::SCALED_IMU2_DATA;
        // 250 Hz on a clock that ticks in whole milliseconds: 4 ms periods read as 4 ms.
        let mut bytes = Vec::new();
        for k in 0..400u32 {
            let m = MavMessage::SCALED_IMU2(SCALED_IMU2_DATA {
                time_boot_ms: 1000 + k * 4,
                xacc: 1000, // 1 g
                ygyro: -250,
                zmag: 450,
                ..Default::default()
            });
            bytes.extend(frame_v2(&m, k as u8));
            // Instance 0 in SCALED_IMU is another IMU: ignored with ?imu=1.
            bytes.extend(frame_v2(
                &MavMessage::SCALED_IMU(SCALED_IMU_DATA {
                    time_boot_ms: 1000 + k * 4,
                    xacc: 7,
                    ..Default::default()
                }),
                0,
            ));
        }
        let opts = MavlinkOptions {
            imu_id: 1,
            system_id: None,
            imu: true,
            gps: true,
        };
        let r = imus(&parse_with(opts, &bytes));
        assert_eq!(r.len(), 400);
        assert!((r[0].acc_body_m_s2[0] - G).abs() < 1e-12);
        assert!((r[0].gyr_body_rad_s[1] + 0.25).abs() < 1e-12);
        assert_eq!(r[0].mag_body_ut, Some([0.0, 0.0, 45.0]));
        let worst = r
            .windows(2)
            .skip(100)
            .map(|w| ((w[1].time.t_ns - w[0].time.t_ns) - 4_000_000).abs())
            .max()
            .unwrap();
        assert!(
            worst < 100_000,
            "intervals within 0.1 ms of 4 ms: {worst} ns"
        );
    }

    #[test]
    fn the_best_imu_message_wins_and_raw_imu_reads_in_ardupilot_units() {
        let raw = |t: u64| {
            MavMessage::RAW_IMU(RAW_IMU_DATA {
                time_usec: t,
                zacc: -1000,
                xgyro: 500,
                ..Default::default()
            })
        };
        let mut bytes = frame_v2(&raw(1_000), 0);
        bytes.extend(frame_v2(&highres(2_000, 0.0, 0), 1));
        bytes.extend(frame_v2(&raw(3_000), 2)); // ignored now that HIGHRES_IMU came
        bytes.extend(frame_v2(&highres(4_000, 0.0, 0), 3));
        let items = parse_with(
            MavlinkOptions {
                imu_id: 0,
                system_id: None,
                imu: true,
                gps: true,
            },
            &bytes,
        );
        let r = imus(&items);
        assert_eq!(
            r.iter().map(|r| r.time.t_ns).collect::<Vec<_>>(),
            vec![1_000_000, 2_000_000, 4_000_000]
        );
        assert!(
            (r[0].acc_body_m_s2[2] + G).abs() < 1e-12
                && (r[0].gyr_body_rad_s[0] - 0.5).abs() < 1e-12
        );
        assert_eq!(r[0].mag_body_ut, None, "all-zero field: no magnetometer");
        let said: Vec<&str> = items
            .iter()
            .filter_map(|i| match i {
                Item::Event { text, .. } => Some(text.as_str()),
                _ => None,
            })
            .collect();
        assert!(said.iter().any(|t| t.contains("from RAW_IMU")), "{said:?}");
        assert!(
            said.iter().any(|t| t.contains("from HIGHRES_IMU")),
            "{said:?}"
        );
    }

    #[test]
    fn gps_input_without_vertical_velocity_and_system_time_give_utc() {
        use mavlink::dialects::common::{GpsFixType, GpsInputIgnoreFlags};
        let mut bytes = Vec::new();
        for k in 0..4u64 {
            bytes.extend(frame_v2(
                &MavMessage::GPS_INPUT(GPS_INPUT_DATA {
                    time_usec: 5_000_000 + k * 200_000,
                    time_week: 2396,
                    time_week_ms: 172_923_000 + k as u32 * 200,
                    fix_type: GpsFixType::GPS_FIX_TYPE_3D_FIX,
                    lat: 417_600_000,
                    lon: 1_234_100_000,
                    alt: 100.0 - 0.4 * k as f32, // descending 2 m/s
                    vn: 3.0,
                    ve: 4.0,
                    vd: 99.0, // ignored
                    ignore_flags: GpsInputIgnoreFlags::from_bits_retain(16),
                    horiz_accuracy: 0.8,
                    satellites_visible: 9,
                    ..Default::default()
                }),
                k as u8,
            ));
        }
        bytes.extend(frame_v2(
            &MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA {
                time_unix_usec: 1_797_296_523_000_000,
                time_boot_ms: 6_000,
            }),
            9,
        ));
        let items = parse_with(
            MavlinkOptions {
                imu_id: 0,
                system_id: None,
                imu: true,
                gps: true,
            },
            &bytes,
        );
        let fixes: Vec<&GpsReading> = items
            .iter()
            .filter_map(|i| match i {
                Item::Gps(g) => Some(g.as_ref()),
                _ => None,
            })
            .collect();
        // The first epoch waits for a climb rate (it is no outage either).
        assert_eq!(fixes.len(), 3);
        let GpsEpoch::Fix(f) = fixes[2].epoch else {
            panic!("fix expected")
        };
        assert_eq!(&f.vel_ned_m_s[..2], &[3.0, 4.0]);
        assert!((f.vel_ned_m_s[2] - 2.0).abs() < 1e-4, "{:?}", f.vel_ned_m_s);
        assert_eq!(fixes[2].receiver.h_acc_m, Some(0.800000011920929));
        let utc: Vec<(SensorTime, i64)> = items
            .iter()
            .filter_map(|i| match i {
                Item::Utc { time, utc_unix_ns } => Some((*time, *utc_unix_ns)),
                _ => None,
            })
            .collect();
        // GPS week time (2025-12-09T00:01:45Z) and SYSTEM_TIME on the boot clock.
        assert_eq!(
            utc[0].1,
            shared::time::gps_week_ms_to_utc_ns(2396, 172_923_000)
        );
        let st = utc.last().unwrap();
        assert_eq!(
            (st.0.clock, st.0.t_ns, st.1),
            (CLOCK_BOOT, 6_000_000_000, 1_797_296_523_000_000_000)
        );
    }

    #[test]
    fn no_byte_sequence_makes_it_panic() {
        let mut rng = crate::sim::Rng::new(11);
        let good: Vec<u8> = (0..50)
            .flat_map(|k| frame_v2(&highres(k * 1000, 0.1, 0), k as u8))
            .collect();
        for round in 0..200 {
            let mut bytes = good.clone();
            // Flip, drop and insert bytes; sprinkle start bytes.
            for _ in 0..(round % 40 + 1) {
                let i = (rng.next_u64() as usize) % bytes.len();
                match rng.next_u64() % 4 {
                    0 => bytes[i] ^= 1 << (rng.next_u64() % 8),
                    1 => {
                        bytes.remove(i);
                    }
                    2 => bytes.insert(i, STX_V2),
                    _ => bytes.insert(i, rng.next_u64() as u8),
                }
            }
            let (items, c) = parse(&bytes, 1 + round % 50);
            let n = imus(&items).len();
            assert!(n <= 50 + 10, "{n}");
            let _ = c;
        }
        let noise: Vec<u8> = (0..100_000).map(|_| rng.next_u64() as u8).collect();
        let (items, c) = parse(&noise, 997);
        assert!(imus(&items).len() < 3);
        assert!(c.bytes_discarded.load(std::sync::atomic::Ordering::Relaxed) > 90_000);
    }
}
