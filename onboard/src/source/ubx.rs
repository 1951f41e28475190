//! u-blox UBX (`ubx:PATH:BAUD[?configure=1]`): NAV-PVT gives position (lat/lon, height above
//! the ellipsoid), NED velocity, fix type and `gnssFixOK`, accuracies, and UTC; its `iTOW` (GPS
//! time of week, ms) is the receiver's clock. NMEA sentences the receiver sends on the same
//! port are skipped as such (not counted as garbage). With `configure=1` the receiver is told,
//! in RAM only (UBX-CFG-VALSET), to send NAV-PVT at 10 Hz on UART1 and USB; its ACK or NAK is
//! reported. Our own parser: framing and NAV-PVT are a page of the interface description.

use super::device::{FrameBuffer, Protocol, Rx};
use super::{GpsReading, Item, SensorTime, SourceCounters};
use shared::messages::{EventKind, GpsReceiverMsg, Severity};
use shared::time::utc_ns;
use shared::{GpsEpoch, GpsFix};

const SYNC: [u8; 2] = [0xB5, 0x62];
const NAV_PVT: (u8, u8) = (0x01, 0x07);
const ACK_ACK: (u8, u8) = (0x05, 0x01);
const ACK_NAK: (u8, u8) = (0x05, 0x00);
const CFG_VALSET: (u8, u8) = (0x06, 0x8A);
/// No UBX message we could meet is longer.
const MAX_PAYLOAD: usize = 4096;
const WEEK_MS: i64 = 604_800_000;

/// The 8-bit Fletcher checksum of UBX over class, id, length and payload.
pub fn checksum(bytes: &[u8]) -> [u8; 2] {
    let (mut a, mut b) = (0u8, 0u8);
    for &x in bytes {
        a = a.wrapping_add(x);
        b = b.wrapping_add(a);
    }
    [a, b]
}

/// A whole UBX frame.
pub fn frame(class: u8, id: u8, payload: &[u8]) -> Vec<u8> {
    let mut f = Vec::with_capacity(payload.len() + 8);
    f.extend_from_slice(&SYNC);
    f.push(class);
    f.push(id);
    f.extend_from_slice(&(payload.len() as u16).to_le_bytes());
    f.extend_from_slice(payload);
    let ck = checksum(&f[2..]);
    f.extend_from_slice(&ck);
    f
}

/// UBX-CFG-VALSET (RAM layer): NAV-PVT on UART1 and USB every navigation epoch, 100 ms
/// measurement period (10 Hz), one measurement per epoch, UBX output on UART1 and USB.
pub fn configure_nav_pvt_10hz() -> Vec<u8> {
    let mut p = vec![0x00, 0x01, 0x00, 0x00]; // version 0, layer RAM, reserved
    let mut item = |key: u32, value: &[u8]| {
        p.extend_from_slice(&key.to_le_bytes());
        p.extend_from_slice(value);
    };
    item(0x2091_0007, &[1]); // CFG-MSGOUT-UBX_NAV_PVT_UART1
    item(0x2091_0009, &[1]); // CFG-MSGOUT-UBX_NAV_PVT_USB
    item(0x3021_0001, &100u16.to_le_bytes()); // CFG-RATE-MEAS, ms
    item(0x3021_0002, &1u16.to_le_bytes()); // CFG-RATE-NAV
    item(0x1074_0001, &[1]); // CFG-UART1OUTPROT-UBX
    item(0x1078_0001, &[1]); // CFG-USBOUTPROT-UBX
    frame(CFG_VALSET.0, CFG_VALSET.1, &p)
}

/// The UBX byte parser.
pub struct UbxParser {
    configure: bool,
    buf: FrameBuffer,
    /// Weeks counted since the first epoch (iTOW wraps weekly).
    week: i64,
    last_itow: Option<i64>,
}

impl UbxParser {
    pub fn new(configure: bool) -> Self {
        Self {
            configure,
            buf: FrameBuffer::default(),
            week: 0,
            last_itow: None,
        }
    }

    /// The receiver's clock: iTOW unwrapped over weeks, ns.
    fn clock_ns(&mut self, itow_ms: u32) -> i64 {
        let itow = itow_ms as i64;
        if let Some(last) = self.last_itow
            && itow < last - WEEK_MS / 2
        {
            self.week += 1;
        }
        self.last_itow = Some(itow);
        (self.week * WEEK_MS + itow) * 1_000_000
    }

    fn message(
        &mut self,
        class: u8,
        id: u8,
        payload: &[u8],
        rx: Rx,
        c: &SourceCounters,
        out: &mut Vec<(Rx, Item)>,
    ) {
        match (class, id) {
            NAV_PVT => match nav_pvt(payload) {
                Some(p) => {
                    let time = SensorTime {
                        clock: 0,
                        t_ns: self.clock_ns(p.itow_ms),
                    };
                    if let Some(utc) = p.utc_unix_ns {
                        out.push((
                            rx,
                            Item::Utc {
                                time,
                                utc_unix_ns: utc,
                            },
                        ));
                    }
                    SourceCounters::add(&c.gps_epochs, 1);
                    out.push((
                        rx,
                        Item::Gps(Box::new(GpsReading {
                            time,
                            epoch: p.epoch,
                            receiver: p.receiver,
                        })),
                    ));
                }
                None => SourceCounters::add(&c.undecodable, 1),
            },
            ACK_ACK | ACK_NAK if payload.len() >= 2 => {
                if (payload[0], payload[1]) == CFG_VALSET && self.configure {
                    let (severity, text) = if (class, id) == ACK_ACK {
                        (
                            Severity::Info,
                            "u-blox: configuration accepted (UBX-ACK-ACK): NAV-PVT at 10 Hz",
                        )
                    } else {
                        (
                            Severity::Warn,
                            "u-blox: configuration refused (UBX-ACK-NAK); a receiver before \
                             generation 9 does not know CFG-VALSET: configure it with u-center",
                        )
                    };
                    out.push((
                        rx,
                        Item::Event {
                            kind: EventKind::Source,
                            severity,
                            text: text.into(),
                        },
                    ));
                } else {
                    SourceCounters::add(&c.ignored, 1);
                }
            }
            _ => SourceCounters::add(&c.ignored, 1),
        }
    }
}

/// A decoded NAV-PVT.
#[derive(Debug, Clone, PartialEq)]
pub struct NavPvt {
    pub itow_ms: u32,
    pub epoch: GpsEpoch,
    pub receiver: GpsReceiverMsg,
    pub utc_unix_ns: Option<i64>,
}

/// NAV-PVT (92 bytes; later protocol versions may append).
pub fn nav_pvt(p: &[u8]) -> Option<NavPvt> {
    if p.len() < 92 {
        return None;
    }
    let u16_at = |i: usize| u16::from_le_bytes([p[i], p[i + 1]]);
    let u32_at = |i: usize| u32::from_le_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]]);
    let i32_at = |i: usize| u32_at(i) as i32;
    let itow_ms = u32_at(0);
    let year = u16_at(4) as i64;
    let (month, day, hour, minute, second) = (p[6], p[7], p[8], p[9], p[10]);
    let valid = p[11];
    let nano = i32_at(16) as i64;
    let fix_type = p[20];
    let flags = p[21];
    let num_sv = p[23];
    let lon = i32_at(24) as f64 * 1e-7;
    let lat = i32_at(28) as f64 * 1e-7;
    let height_m = i32_at(32) as f64 / 1000.0;
    let h_acc = u32_at(40) as f64 / 1000.0;
    let v_acc = u32_at(44) as f64 / 1000.0;
    let vel = [
        i32_at(48) as f64 / 1000.0,
        i32_at(52) as f64 / 1000.0,
        i32_at(56) as f64 / 1000.0,
    ];
    let s_acc = u32_at(68) as f64 / 1000.0;
    let gnss_fix_ok = flags & 0x01 != 0;
    let carr = (flags >> 6) & 0x03;
    // validDate, validTime and fullyResolved.
    let utc = if valid & 0x07 == 0x07 {
        utc_ns(
            year,
            month as u32,
            day as u32,
            hour as u32,
            minute as u32,
            second as u32,
            nano,
        )
    } else {
        None
    };
    let fix_name = match (fix_type, carr) {
        (3 | 4, 1) => "rtk-float",
        (3 | 4, 2) => "rtk-fixed",
        (0, _) => "no-fix",
        (1, _) => "dead-reckoning",
        (2, _) => "2d",
        (3, _) => "3d",
        (4, _) => "gnss+dr",
        (5, _) => "time-only",
        _ => "unknown",
    };
    let usable = gnss_fix_ok && matches!(fix_type, 3 | 4);
    Some(NavPvt {
        itow_ms,
        epoch: if usable {
            GpsEpoch::Fix(GpsFix {
                lat_deg: lat,
                lon_deg: lon,
                alt_m: height_m,
                vel_ned_m_s: vel,
            })
        } else {
            GpsEpoch::NoFix
        },
        receiver: GpsReceiverMsg {
            fix: if gnss_fix_ok || fix_type == 0 {
                fix_name.into()
            } else {
                format!("{fix_name} (not gnssFixOK)")
            },
            satellites: Some(num_sv as u32),
            h_acc_m: Some(h_acc),
            v_acc_m: Some(v_acc),
            s_acc_m_s: Some(s_acc),
            vel_d_from_altitude: false,
            utc_unix_ns: utc.and_then(|u| u64::try_from(u).ok()),
        },
        utc_unix_ns: utc,
    })
}

impl Protocol for UbxParser {
    fn feed(&mut self, bytes: &[u8], rx: Rx, c: &SourceCounters, out: &mut Vec<(Rx, Item)>) {
        self.buf.push(bytes, rx);
        loop {
            let data = self.buf.data();
            if data.is_empty() {
                break;
            }
            if data[0] == b'$' {
                // An NMEA sentence between UBX frames: skip it whole.
                match data.iter().take(128).position(|&b| b == b'\n') {
                    Some(end) => {
                        SourceCounters::add(&c.ignored, 1);
                        self.buf.consume(end + 1);
                        continue;
                    }
                    None if data.len() < 128 => break,
                    None => {
                        SourceCounters::add(&c.bytes_discarded, 1);
                        self.buf.consume(1);
                        continue;
                    }
                }
            }
            if data[0] != SYNC[0] {
                let skip = data
                    .iter()
                    .position(|&b| b == SYNC[0] || b == b'$')
                    .unwrap_or(data.len());
                SourceCounters::add(&c.bytes_discarded, skip as u64);
                self.buf.consume(skip);
                continue;
            }
            if data.len() < 2 {
                break;
            }
            if data[1] != SYNC[1] {
                SourceCounters::add(&c.bytes_discarded, 1);
                self.buf.consume(1);
                continue;
            }
            if data.len() < 6 {
                break;
            }
            let len = u16::from_le_bytes([data[4], data[5]]) as usize;
            if len > MAX_PAYLOAD {
                SourceCounters::add(&c.bytes_discarded, 1);
                self.buf.consume(1);
                continue;
            }
            if data.len() < 8 + len {
                break;
            }
            let ck = checksum(&data[2..6 + len]);
            if ck != [data[6 + len], data[7 + len]] {
                SourceCounters::add(&c.checksum_failures, 1);
                SourceCounters::add(&c.bytes_discarded, 1);
                self.buf.consume(1);
                continue;
            }
            SourceCounters::add(&c.frames, 1);
            let (class, id) = (data[2], data[3]);
            let payload = data[6..6 + len].to_vec();
            let head_rx = self.buf.head_rx();
            self.buf.consume(8 + len);
            self.message(class, id, &payload, head_rx, c, out);
        }
        if self.buf.len() > FrameBuffer::MAX {
            SourceCounters::add(&c.bytes_discarded, self.buf.len() as u64);
            self.buf.clear();
        }
    }

    fn greeting(&self) -> Vec<u8> {
        if self.configure {
            configure_nav_pvt_10hz()
        } else {
            Vec::new()
        }
    }

    fn reset(&mut self) {
        self.buf.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::Ordering;

    /// A NAV-PVT payload as a receiver sends it.
    pub fn nav_pvt_payload(
        itow_ms: u32,
        fix_type: u8,
        fix_ok: bool,
        vel_mm_s: [i32; 3],
    ) -> Vec<u8> {
        let mut p = vec![0u8; 92];
        p[0..4].copy_from_slice(&itow_ms.to_le_bytes());
        p[4..6].copy_from_slice(&2026u16.to_le_bytes());
        p[6..11].copy_from_slice(&[12, 15, 1, 2, 3]);
        p[11] = 0x07;
        p[16..20].copy_from_slice(&(-250_000i32).to_le_bytes());
        p[20] = fix_type;
        p[21] = fix_ok as u8;
        p[23] = 14;
        p[24..28].copy_from_slice(&1_234_100_000i32.to_le_bytes());
        p[28..32].copy_from_slice(&417_600_000i32.to_le_bytes());
        p[32..36].copy_from_slice(&55_123i32.to_le_bytes());
        p[40..44].copy_from_slice(&1_200u32.to_le_bytes());
        p[44..48].copy_from_slice(&2_500u32.to_le_bytes());
        for i in 0..3 {
            p[48 + 4 * i..52 + 4 * i].copy_from_slice(&vel_mm_s[i].to_le_bytes());
        }
        p[68..72].copy_from_slice(&80u32.to_le_bytes());
        p
    }

    fn parse(bytes: &[u8], chunk: usize) -> (Vec<Item>, SourceCounters) {
        let mut p = UbxParser::new(true);
        let c = SourceCounters::default();
        let mut out = Vec::new();
        for part in bytes.chunks(chunk) {
            p.feed(part, Rx::default(), &c, &mut out);
        }
        (out.into_iter().map(|(_, i)| i).collect(), c)
    }

    #[test]
    fn nav_pvt_between_nmea_and_garbage() {
        let mut bytes = b"\xB5\x00junk$GNGGA,010203.00,,,,,0,00,99.99,,,,,,*79\r\n".to_vec();
        bytes.extend(frame(
            1,
            7,
            &nav_pvt_payload(345_600_100, 3, true, [1000, -200, 30]),
        ));
        let mut bad = frame(1, 7, &nav_pvt_payload(345_600_200, 3, true, [0, 0, 0]));
        bad[20] ^= 1;
        bytes.extend(bad);
        bytes.extend(frame(
            1,
            7,
            &nav_pvt_payload(345_600_300, 2, true, [0, 0, 0]),
        ));
        bytes.extend(frame(5, 1, &[0x06, 0x8A]));
        for chunk in [1, 5, 1000] {
            let (items, c) = parse(&bytes, chunk);
            let gps: Vec<&GpsReading> = items
                .iter()
                .filter_map(|i| match i {
                    Item::Gps(g) => Some(g.as_ref()),
                    _ => None,
                })
                .collect();
            assert_eq!(gps.len(), 2, "chunk {chunk}");
            let GpsEpoch::Fix(f) = gps[0].epoch else {
                panic!("fix expected")
            };
            assert_eq!(f.vel_ned_m_s, [1.0, -0.2, 0.03]);
            assert_eq!(f.lat_deg, 417_600_000f64 * 1e-7);
            assert_eq!(f.alt_m, 55.123);
            assert_eq!(gps[0].time.t_ns, 345_600_100 * 1_000_000);
            assert_eq!(gps[0].receiver.h_acc_m, Some(1.2));
            assert_eq!(gps[0].receiver.s_acc_m_s, Some(0.08));
            assert_eq!(gps[0].receiver.satellites, Some(14));
            // 2D: no fix for the estimator.
            assert_eq!(gps[1].epoch, GpsEpoch::NoFix);
            assert_eq!(gps[1].receiver.fix, "2d");
            let utc = items.iter().find_map(|i| match i {
                Item::Utc { utc_unix_ns, .. } => Some(*utc_unix_ns),
                _ => None,
            });
            assert_eq!(utc, Some(1_797_296_523_000_000_000 - 250_000));
            assert!(
                items
                    .iter()
                    .any(|i| matches!(i, Item::Event { text, .. } if text.contains("ACK-ACK")))
            );
            assert_eq!(c.checksum_failures.load(Ordering::Relaxed), 1);
            assert_eq!(c.ignored.load(Ordering::Relaxed), 1, "the NMEA sentence");
            assert!(c.bytes_discarded.load(Ordering::Relaxed) >= 6);
        }
    }

    #[test]
    fn itow_unwraps_over_the_week() {
        let mut bytes = frame(1, 7, &nav_pvt_payload(604_799_900, 3, true, [0; 3]));
        bytes.extend(frame(1, 7, &nav_pvt_payload(0, 3, true, [0; 3])));
        let (items, _) = parse(&bytes, 1000);
        let t: Vec<i64> = items
            .iter()
            .filter_map(|i| match i {
                Item::Gps(g) => Some(g.time.t_ns),
                _ => None,
            })
            .collect();
        assert_eq!(t[1] - t[0], 100_000_000);
    }

    #[test]
    fn no_byte_sequence_makes_it_panic() {
        let mut rng = crate::sim::Rng::new(3);
        let good: Vec<u8> = (0..20)
            .flat_map(|k| frame(1, 7, &nav_pvt_payload(k * 100, 3, true, [1, 2, 3])))
            .collect();
        for round in 0..300 {
            let mut bytes = good.clone();
            for _ in 0..(round % 30 + 1) {
                let i = (rng.next_u64() as usize) % bytes.len();
                match rng.next_u64() % 4 {
                    0 => bytes[i] ^= 1 << (rng.next_u64() % 8),
                    1 => {
                        bytes.remove(i);
                    }
                    2 => bytes.insert(i, 0xB5),
                    _ => bytes.insert(i, b'$'),
                }
            }
            let _ = parse(&bytes, 1 + round % 64);
        }
        let noise: Vec<u8> = (0..100_000).map(|_| rng.next_u64() as u8).collect();
        let (items, _) = parse(&noise, 4096);
        assert!(items.len() < 3);
    }
}
