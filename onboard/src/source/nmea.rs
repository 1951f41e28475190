//! NMEA 0183 (`nmea:PATH:BAUD`): GGA (position, altitude, fix quality, satellites) with RMC
//! (status, speed and course, date) and/or VTG (speed and course), talkers GP, GN, GL, GA (and
//! GB/BD). The sentences of one epoch share a UTC time; an epoch is complete with GGA and RMC
//! or VTG. NMEA has no vertical velocity: it comes from the altitude rate (noisy, late by half
//! its 1.2 s window). A fix needs GGA quality 1–5, RMC status A and a mode other than N. The
//! receiver's clock is its UTC time of day (with the RMC date, UTC itself).

use super::device::{FrameBuffer, Protocol, Rx};
use super::gps::{AltitudeRate, ned_from_speed_course};
use super::{GpsReading, Item, SensorTime, SourceCounters};
use shared::messages::GpsReceiverMsg;
use shared::time::days_from_civil;
use shared::{GpsEpoch, GpsFix};

/// Longest sentence accepted (the standard says 82; receivers exceed it).
const MAX_SENTENCE: usize = 160;
const DAY_NS: i64 = 86_400_000_000_000;
const KNOT_M_S: f64 = 1852.0 / 3600.0;

#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Gga {
    lat_deg: Option<f64>,
    lon_deg: Option<f64>,
    /// Height above the ellipsoid (MSL + geoid separation), m.
    alt_m: Option<f64>,
    quality: u8,
    satellites: Option<u32>,
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Motion {
    speed_m_s: Option<f64>,
    course_deg: Option<f64>,
    /// RMC status A (and mode not N); VTG mode not N.
    valid: bool,
}

#[derive(Debug, Clone, Copy, Default)]
struct Pending {
    /// UTC time of day, ns.
    tod_ns: i64,
    rx: Rx,
    gga: Option<Gga>,
    rmc: Option<Motion>,
    vtg: Option<Motion>,
}

/// The NMEA byte parser.
pub struct NmeaParser {
    buf: FrameBuffer,
    pending: Option<Pending>,
    /// Days since 1970 from the last RMC date.
    date_days: Option<i64>,
    /// Midnights crossed since the first epoch (for the clock).
    day_count: i64,
    last_tod_ns: Option<i64>,
    alt_rate: AltitudeRate,
}

impl Default for NmeaParser {
    fn default() -> Self {
        Self::new()
    }
}

fn num(fields: &[&str], i: usize) -> Option<f64> {
    fields
        .get(i)
        .filter(|s| !s.is_empty())
        .and_then(|s| s.parse::<f64>().ok())
        .filter(|v| v.is_finite())
}

/// `ddmm.mmmm` / `dddmm.mmmm` with its hemisphere letter.
fn coordinate(value: &str, hemi: &str, deg_digits: usize) -> Option<f64> {
    if value.len() < deg_digits + 2 || !value.is_char_boundary(deg_digits) {
        return None;
    }
    let deg: f64 = value[..deg_digits].parse().ok()?;
    let min: f64 = value[deg_digits..].parse().ok()?;
    if !(0.0..60.0).contains(&min) {
        return None;
    }
    let v = deg + min / 60.0;
    match hemi {
        "N" | "E" => Some(v),
        "S" | "W" => Some(-v),
        _ => None,
    }
}

/// `hhmmss.sss` as ns of the day.
fn time_of_day(value: &str) -> Option<i64> {
    if value.len() < 6 || !value.is_char_boundary(2) || !value.is_char_boundary(4) {
        return None;
    }
    let h: i64 = value[0..2].parse().ok()?;
    let m: i64 = value[2..4].parse().ok()?;
    let s: f64 = value[4..].parse().ok()?;
    if h > 23 || m > 59 || !(0.0..61.0).contains(&s) {
        return None;
    }
    Some((h * 3600 + m * 60) * 1_000_000_000 + (s * 1e9).round() as i64)
}

/// `ddmmyy` as days since 1970.
fn date(value: &str) -> Option<i64> {
    if value.len() != 6 || !value.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let d: u32 = value[0..2].parse().ok()?;
    let m: u32 = value[2..4].parse().ok()?;
    let y: i64 = value[4..6].parse().ok()?;
    if !(1..=31).contains(&d) || !(1..=12).contains(&m) {
        return None;
    }
    Some(days_from_civil(2000 + y, m as i64, d as i64))
}

impl NmeaParser {
    pub fn new() -> Self {
        Self {
            buf: FrameBuffer::default(),
            pending: None,
            date_days: None,
            day_count: 0,
            last_tod_ns: None,
            alt_rate: AltitudeRate::default(),
        }
    }

    /// One sentence with a good checksum (without `$` and `*hh`).
    fn sentence(&mut self, body: &str, rx: Rx, c: &SourceCounters, out: &mut Vec<(Rx, Item)>) {
        let fields: Vec<&str> = body.split(',').collect();
        let head = fields[0];
        if head.len() != 5 || !head.is_ascii() {
            return SourceCounters::add(&c.undecodable, 1);
        }
        let (talker, kind) = head.split_at(2);
        if !matches!(talker, "GP" | "GN" | "GL" | "GA" | "GB" | "BD") {
            return SourceCounters::add(&c.ignored, 1);
        }
        match kind {
            "GGA" => {
                let Some(tod) = fields.get(1).and_then(|t| time_of_day(t)) else {
                    return SourceCounters::add(&c.undecodable, 1);
                };
                let lat = coordinate(
                    fields.get(2).unwrap_or(&""),
                    fields.get(3).unwrap_or(&""),
                    2,
                );
                let lon = coordinate(
                    fields.get(4).unwrap_or(&""),
                    fields.get(5).unwrap_or(&""),
                    3,
                );
                let quality = num(&fields, 6).map_or(0, |q| q as u8);
                let alt = match (num(&fields, 9), num(&fields, 11)) {
                    (Some(msl), Some(sep)) => Some(msl + sep),
                    (Some(msl), None) => Some(msl),
                    _ => None,
                };
                let gga = Gga {
                    lat_deg: lat,
                    lon_deg: lon,
                    alt_m: alt,
                    quality,
                    satellites: num(&fields, 7).map(|n| n as u32),
                };
                self.pending_for(tod, rx, c, out).gga = Some(gga);
            }
            "RMC" => {
                let Some(tod) = fields.get(1).and_then(|t| time_of_day(t)) else {
                    return SourceCounters::add(&c.undecodable, 1);
                };
                if let Some(d) = fields.get(9).and_then(|d| date(d)) {
                    self.date_days = Some(d);
                }
                let status_ok = fields.get(2) == Some(&"A");
                let mode_ok = fields.get(12).is_none_or(|m| !m.starts_with('N'));
                let motion = Motion {
                    speed_m_s: num(&fields, 7).map(|k| k * KNOT_M_S),
                    course_deg: num(&fields, 8),
                    valid: status_ok && mode_ok,
                };
                self.pending_for(tod, rx, c, out).rmc = Some(motion);
            }
            "VTG" => {
                // No time of its own: it belongs to the epoch being assembled.
                let speed = num(&fields, 7)
                    .map(|kmh| kmh / 3.6)
                    .or_else(|| num(&fields, 5).map(|k| k * KNOT_M_S));
                let mode_ok = fields.get(9).is_none_or(|m| !m.starts_with('N'));
                match self.pending.as_mut() {
                    Some(p) => {
                        p.vtg = Some(Motion {
                            speed_m_s: speed,
                            course_deg: num(&fields, 1),
                            valid: mode_ok,
                        })
                    }
                    None => SourceCounters::add(&c.ignored, 1),
                }
            }
            _ => SourceCounters::add(&c.ignored, 1),
        }
        if let Some(p) = &self.pending
            && p.gga.is_some()
            && (p.rmc.is_some() || p.vtg.is_some())
        {
            self.finish(c, out);
        }
    }

    /// The epoch being assembled for time of day `tod` (the previous one ends).
    fn pending_for(
        &mut self,
        tod: i64,
        rx: Rx,
        c: &SourceCounters,
        out: &mut Vec<(Rx, Item)>,
    ) -> &mut Pending {
        if self.pending.as_ref().is_some_and(|p| p.tod_ns != tod) {
            self.finish(c, out);
        }
        self.pending.get_or_insert(Pending {
            tod_ns: tod,
            rx,
            ..Default::default()
        })
    }

    /// The receiver's clock: time of day unwrapped over midnights.
    fn clock_ns(&mut self, tod: i64) -> i64 {
        if let Some(last) = self.last_tod_ns
            && tod < last - DAY_NS / 2
        {
            self.day_count += 1;
        }
        self.last_tod_ns = Some(tod);
        self.day_count * DAY_NS + tod
    }

    fn finish(&mut self, c: &SourceCounters, out: &mut Vec<(Rx, Item)>) {
        let Some(p) = self.pending.take() else { return };
        let Some(gga) = p.gga else {
            // RMC without GGA: no altitude, nothing to give.
            return SourceCounters::add(&c.ignored, 1);
        };
        let time = SensorTime {
            clock: 0,
            t_ns: self.clock_ns(p.tod_ns),
        };
        if let Some(days) = self.date_days {
            out.push((
                p.rx,
                Item::Utc {
                    time,
                    utc_unix_ns: days * DAY_NS + p.tod_ns,
                },
            ));
        }
        let motion = p.rmc.filter(|m| m.speed_m_s.is_some()).or(p.vtg);
        let quality_ok = (1..=5).contains(&gga.quality);
        let motion_ok = p.rmc.is_none_or(|m| m.valid) && motion.is_some_and(|m| m.valid);
        let position = match (gga.lat_deg, gga.lon_deg, gga.alt_m) {
            (Some(la), Some(lo), Some(al)) if quality_ok && motion_ok => Some((la, lo, al)),
            _ => None,
        };
        let vd = match position {
            Some((_, _, al)) => self.alt_rate.push(time.t_ns, al),
            None => {
                self.alt_rate.clear();
                None
            }
        };
        let fix = match (position, motion, vd) {
            (Some((la, lo, al)), Some(m), Some(vd)) => Some(GpsFix {
                lat_deg: la,
                lon_deg: lo,
                alt_m: al,
                vel_ned_m_s: ned_from_speed_course(
                    m.speed_m_s.unwrap_or(0.0),
                    m.course_deg.unwrap_or(0.0),
                    vd,
                ),
            }),
            // A fix whose altitude rate is not known yet (its first epoch): wait for the next.
            (Some(_), Some(_), None) => return SourceCounters::add(&c.ignored, 1),
            _ => None,
        };
        let fix_name = match gga.quality {
            0 => "no-fix",
            1 => "3d",
            2 => "dgps",
            3 => "pps",
            4 => "rtk-fixed",
            5 => "rtk-float",
            6 => "dead-reckoning",
            _ => "unknown",
        };
        SourceCounters::add(&c.gps_epochs, 1);
        out.push((
            p.rx,
            Item::Gps(Box::new(GpsReading {
                time,
                epoch: match fix {
                    Some(f) => GpsEpoch::Fix(f),
                    None => GpsEpoch::NoFix,
                },
                receiver: GpsReceiverMsg {
                    fix: fix_name.into(),
                    satellites: gga.satellites,
                    vel_d_from_altitude: true,
                    utc_unix_ns: self
                        .date_days
                        .and_then(|d| u64::try_from(d * DAY_NS + p.tod_ns).ok()),
                    ..Default::default()
                },
            })),
        ));
    }
}

fn hex(b: u8) -> Option<u8> {
    match b {
        b'0'..=b'9' => Some(b - b'0'),
        b'A'..=b'F' => Some(b - b'A' + 10),
        b'a'..=b'f' => Some(b - b'a' + 10),
        _ => None,
    }
}

impl Protocol for NmeaParser {
    fn feed(&mut self, bytes: &[u8], rx: Rx, c: &SourceCounters, out: &mut Vec<(Rx, Item)>) {
        self.buf.push(bytes, rx);
        loop {
            let data = self.buf.data();
            let skip = data.iter().position(|&b| b == b'$').unwrap_or(data.len());
            if skip > 0 {
                // Line ends between sentences are not garbage.
                let garbage = data[..skip]
                    .iter()
                    .filter(|&&b| b != b'\r' && b != b'\n')
                    .count();
                SourceCounters::add(&c.bytes_discarded, garbage as u64);
                self.buf.consume(skip);
                continue;
            }
            let data = self.buf.data();
            if data.is_empty() {
                break;
            }
            let Some(end) = data
                .iter()
                .take(MAX_SENTENCE)
                .position(|&b| b == b'\n' || b == b'\r')
            else {
                if data.len() >= MAX_SENTENCE {
                    SourceCounters::add(&c.bytes_discarded, 1);
                    self.buf.consume(1);
                    continue;
                }
                break;
            };
            // Another `$` before the line end: the first sentence was cut off.
            if let Some(next) = data[1..end].iter().position(|&b| b == b'$') {
                SourceCounters::add(&c.bytes_discarded, next as u64 + 1);
                self.buf.consume(next + 1);
                continue;
            }
            let line = &data[1..end];
            let head_rx = self.buf.head_rx();
            let parsed = match line.iter().rposition(|&b| b == b'*') {
                Some(star) if star + 3 == line.len() => {
                    let want = hex(line[star + 1])
                        .zip(hex(line[star + 2]))
                        .map(|(h, l)| h << 4 | l);
                    let got = line[..star].iter().fold(0u8, |a, &b| a ^ b);
                    match (want, std::str::from_utf8(&line[..star])) {
                        (Some(w), Ok(body)) if w == got => Ok(body.to_string()),
                        (Some(_), _) => Err(true),
                        (None, _) => Err(false),
                    }
                }
                _ => Err(false),
            };
            self.buf.consume(end + 1);
            match parsed {
                Ok(body) => {
                    SourceCounters::add(&c.frames, 1);
                    self.sentence(&body, head_rx, c, out);
                }
                Err(true) => SourceCounters::add(&c.checksum_failures, 1),
                Err(false) => SourceCounters::add(&c.undecodable, 1),
            }
        }
        if self.buf.len() > FrameBuffer::MAX {
            SourceCounters::add(&c.bytes_discarded, self.buf.len() as u64);
            self.buf.clear();
        }
    }

    fn reset(&mut self) {
        self.buf.clear();
        self.pending = None;
        self.alt_rate.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::Ordering;

    fn sentence(body: &str) -> String {
        let ck = body.bytes().fold(0u8, |a, b| a ^ b);
        format!("${body}*{ck:02X}\r\n")
    }

    fn parse(text: &[u8], chunk: usize) -> (Vec<Item>, SourceCounters) {
        let mut p = NmeaParser::new();
        let c = SourceCounters::default();
        let mut out = Vec::new();
        for part in text.chunks(chunk) {
            p.feed(part, Rx::default(), &c, &mut out);
        }
        (out.into_iter().map(|(_, i)| i).collect(), c)
    }

    fn epochs(items: &[Item]) -> Vec<&GpsReading> {
        items
            .iter()
            .filter_map(|i| match i {
                Item::Gps(g) => Some(g.as_ref()),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn gga_rmc_epochs_with_velocity_from_speed_course_and_altitude_rate() {
        let mut text = String::from("noise\r\n");
        for k in 0..6 {
            let s = 3.0 + k as f64 * 0.1;
            // Climbing 0.5 m/s: 5 cm per 0.1 s.
            let alt = 50.0 + 0.05 * k as f64;
            text += &sentence(&format!(
                "GNGGA,0102{s:05.2},4145.6000,N,12324.6000,E,1,12,0.8,{alt:.2},M,10.0,M,,"
            ));
            text += &sentence(&format!(
                "GNRMC,0102{s:05.2},A,4145.6000,N,12324.6000,E,19.438,90.0,151226,,,A"
            ));
        }
        text += "$GPGGA,bad*00\r\n";
        text += &sentence("GPGSV,3,1,11,01,02,03,04");
        for chunk in [1, 9, 10_000] {
            let (items, c) = parse(text.as_bytes(), chunk);
            let e = epochs(&items);
            assert_eq!(
                e.len(),
                5,
                "chunk {chunk}: the first epoch waits for a climb rate"
            );
            let GpsEpoch::Fix(f) = e[4].epoch else {
                panic!("fix expected")
            };
            assert!((f.lat_deg - (41.0 + 45.6 / 60.0)).abs() < 1e-12);
            assert!((f.lon_deg - (123.0 + 24.6 / 60.0)).abs() < 1e-12);
            assert!((f.alt_m - 60.25).abs() < 1e-9, "{}", f.alt_m);
            // 19.438 kn east = 10.0 m/s.
            assert!((f.vel_ned_m_s[1] - 10.0).abs() < 1e-3 && f.vel_ned_m_s[0].abs() < 1e-9);
            assert!((f.vel_ned_m_s[2] + 0.5).abs() < 1e-6, "{:?}", f.vel_ned_m_s);
            assert_eq!(e[4].receiver.satellites, Some(12));
            assert!(e[4].receiver.vel_d_from_altitude);
            assert_eq!(e[1].time.t_ns - e[0].time.t_ns, 100_000_000);
            let utc = items.iter().rev().find_map(|i| match i {
                Item::Utc { utc_unix_ns, .. } => Some(*utc_unix_ns),
                _ => None,
            });
            assert_eq!(utc, Some(1_797_296_523_500_000_000));
            assert_eq!(c.checksum_failures.load(Ordering::Relaxed), 1);
            assert_eq!(c.bytes_discarded.load(Ordering::Relaxed), 5);
        }
    }

    #[test]
    fn status_and_quality_are_respected_and_vtg_gives_speed() {
        let mut text = String::new();
        for k in 0..4 {
            let s = 3.0 + k as f64;
            text += &sentence(&format!(
                "GPGGA,0102{s:05.2},4145.6000,S,12324.6000,W,2,08,1.0,50.0,M,0.0,M,,"
            ));
            text += &sentence("GPVTG,180.0,T,,M,0.0,N,36.0,K,D");
        }
        // Void RMC: no fix.
        text += &sentence("GPGGA,010209.00,4145.6000,N,12324.6000,E,1,08,1.0,50.0,M,0.0,M,,");
        text += &sentence("GPRMC,010209.00,V,,,,,,,151226,,,N");
        // Quality 0: no fix.
        text += &sentence("GPGGA,010210.00,,,,,0,00,99.9,,M,,M,,");
        text += &sentence("GPRMC,010210.00,V,,,,,,,151226,,,N");
        let (items, _) = parse(text.as_bytes(), 17);
        let e = epochs(&items);
        assert_eq!(e.len(), 5);
        let GpsEpoch::Fix(f) = e[2].epoch else {
            panic!("fix expected")
        };
        assert!(f.lat_deg < 0.0 && f.lon_deg < 0.0);
        // 36 km/h south.
        assert!(
            (f.vel_ned_m_s[0] + 10.0).abs() < 1e-9,
            "{:?}",
            f.vel_ned_m_s
        );
        assert_eq!(e[2].receiver.fix, "dgps");
        assert_eq!(e[3].epoch, GpsEpoch::NoFix);
        assert_eq!(e[4].epoch, GpsEpoch::NoFix);
        assert_eq!(e[4].receiver.fix, "no-fix");
    }

    #[test]
    fn no_byte_sequence_makes_it_panic() {
        let mut rng = crate::sim::Rng::new(21);
        let mut good = String::new();
        for k in 0..30 {
            let s = k as f64 * 0.1;
            good += &sentence(&format!(
                "GNGGA,0000{s:05.2},4145.6000,N,12324.6000,E,1,12,0.8,50.0,M,10.0,M,,"
            ));
            good += &sentence(&format!(
                "GNRMC,0000{s:05.2},A,4145.6000,N,12324.6000,E,1.0,90.0,151226,,,A"
            ));
        }
        for round in 0..300 {
            let mut bytes = good.clone().into_bytes();
            for _ in 0..(round % 30 + 1) {
                let i = (rng.next_u64() as usize) % bytes.len();
                match rng.next_u64() % 4 {
                    0 => bytes[i] = rng.next_u64() as u8,
                    1 => {
                        bytes.remove(i);
                    }
                    2 => bytes.insert(i, b'$'),
                    _ => bytes.insert(i, b','),
                }
            }
            let _ = parse(&bytes, 1 + round % 40);
        }
        let noise: Vec<u8> = (0..100_000).map(|_| rng.next_u64() as u8).collect();
        let _ = parse(&noise, 4096);
    }
}
