//! A Linux IIO IMU (`iio:SYSFS_DIR[?dev=PATH]`), whatever its kernel driver (bmi160,
//! st_lsm6dsx, inv_icm42600, inv_mpu6050, adis16475, …): the scan elements are read from sysfs
//! (`scan_elements/*_en|_index|_type`, `*_scale`, `*_offset`, `sampling_frequency`, a
//! `mount_matrix` if there is one), accel + anglvel (+ magn when present) and the
//! `in_timestamp` channel are enabled, the buffer is enabled (and the device's own trigger set
//! when it needs one), and fixed-size scans are read from the character device
//! (`/dev/iio:deviceN`, or `dev=`). Everything changed is put back when the source ends.
//!
//! Scan layout (kernel `Documentation/driver-api/iio/buffers.rst`): elements in `_index`
//! order, each `[be|le]:[s|u]bits/storagebits[Xrepeat][>>shift]`, aligned to its storage size;
//! the scan padded to its largest element. Value = (raw + offset) × scale, in m/s², rad/s and
//! gauss; the timestamp (ns, the `current_timestamp_clock`) is the sample's own time.

use super::device::{Rx, Stream};
use super::{ImuReading, Item, SensorTime, SourceCounters, SourceError};
use shared::messages::{EventKind, Severity};
use std::io::{self, Read};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

/// One scan element's storage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ScanType {
    pub big_endian: bool,
    pub signed: bool,
    pub bits: u32,
    pub storage_bits: u32,
    pub repeat: u32,
    pub shift: u32,
}

impl ScanType {
    /// Parses `le:s16/16>>0`, `be:s32/32>>0`, `le:u12/16>>4`, `le:s16/16X3>>0`.
    pub fn parse(text: &str) -> Option<Self> {
        let text = text.trim();
        let (endian, rest) = text.split_once(':')?;
        let big_endian = match endian {
            "be" => true,
            "le" => false,
            _ => return None,
        };
        let signed = match rest.as_bytes().first()? {
            b's' => true,
            b'u' => false,
            _ => return None,
        };
        let rest = &rest[1..];
        let (bits, rest) = rest.split_once('/')?;
        let (storage, shift) = match rest.split_once(">>") {
            Some((s, sh)) => (s, sh.parse().ok()?),
            None => (rest, 0),
        };
        let (storage, repeat) = match storage.split_once('X') {
            Some((s, r)) => (s, r.parse().ok()?),
            None => (storage, 1),
        };
        let t = Self {
            big_endian,
            signed,
            bits: bits.parse().ok()?,
            storage_bits: storage.parse().ok()?,
            repeat,
            shift,
        };
        let ok = matches!(t.storage_bits, 8 | 16 | 32 | 64)
            && t.bits >= 1
            && t.bits + t.shift <= t.storage_bits
            && (1..=16).contains(&t.repeat);
        ok.then_some(t)
    }

    pub fn bytes(&self) -> usize {
        self.storage_bits as usize / 8
    }

    /// The value of one element stored at the start of `b`.
    pub fn value(&self, b: &[u8]) -> Option<i64> {
        let n = self.bytes();
        let raw = b.get(..n)?;
        let mut v: u64 = 0;
        for i in 0..n {
            let byte = if self.big_endian {
                raw[i]
            } else {
                raw[n - 1 - i]
            };
            v = (v << 8) | byte as u64;
        }
        v >>= self.shift;
        let mask = if self.bits >= 64 {
            u64::MAX
        } else {
            (1u64 << self.bits) - 1
        };
        v &= mask;
        Some(
            if self.signed && self.bits < 64 && v & (1u64 << (self.bits - 1)) != 0 {
                (v | !mask) as i64
            } else {
                v as i64
            },
        )
    }
}

/// One decoded scan, in the chassis axes of the mount matrix.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scan {
    /// The `in_timestamp` channel, ns on the device's timestamp clock.
    pub timestamp_ns: Option<i64>,
    pub acc_m_s2: [f64; 3],
    pub gyr_rad_s: [f64; 3],
    pub mag_ut: Option<[f64; 3]>,
}

/// What a channel measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Quantity {
    Accel(usize),
    AnglVel(usize),
    Magn(usize),
    Timestamp,
    Other,
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    quantity: Quantity,
    index: u32,
    ty: ScanType,
    offset_in_scan: usize,
    scale: f64,
    offset: f64,
}

/// The layout of one scan.
#[derive(Debug, Clone)]
pub struct Layout {
    elements: Vec<Element>,
    pub scan_bytes: usize,
    has_magn: bool,
    /// chassis = M · chip, per quantity (accel, anglvel, magn).
    mount: [[[f64; 3]; 3]; 3],
}

fn read_text(path: &Path) -> Option<String> {
    std::fs::read_to_string(path)
        .ok()
        .map(|s| s.trim().to_string())
}

fn read_f64(path: &Path) -> Option<f64> {
    read_text(path).and_then(|s| s.parse().ok())
}

fn quantity(name: &str) -> Quantity {
    let axis = |a: &str| match a {
        "x" => Some(0),
        "y" => Some(1),
        "z" => Some(2),
        _ => None,
    };
    let rest = name.strip_prefix("in_").unwrap_or(name);
    if rest == "timestamp" {
        return Quantity::Timestamp;
    }
    if let Some((q, a)) = rest.rsplit_once('_')
        && let Some(i) = axis(a)
    {
        return match q {
            "accel" => Quantity::Accel(i),
            "anglvel" => Quantity::AnglVel(i),
            "magn" => Quantity::Magn(i),
            _ => Quantity::Other,
        };
    }
    Quantity::Other
}

fn parse_mount(text: &str) -> Option<[[f64; 3]; 3]> {
    let rows: Vec<&str> = text.split(';').collect();
    if rows.len() != 3 {
        return None;
    }
    let mut m = [[0.0; 3]; 3];
    for (r, row) in rows.iter().enumerate() {
        let v: Vec<f64> = row
            .split(',')
            .map(|x| x.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .ok()?;
        if v.len() != 3 {
            return None;
        }
        m[r] = [v[0], v[1], v[2]];
    }
    Some(m)
}

const IDENTITY: [[f64; 3]; 3] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

impl Layout {
    /// Reads the scan elements that are (or will be) enabled: `enabled(name)` says which.
    fn read(dir: &Path, enabled: impl Fn(&str, bool) -> bool) -> Result<Self, String> {
        let scan = dir.join("scan_elements");
        let entries = std::fs::read_dir(&scan)
            .map_err(|e| format!("{}: {e} (no buffer support?)", scan.display()))?;
        let mut elements = Vec::new();
        for entry in entries.flatten() {
            let file = entry.file_name().to_string_lossy().into_owned();
            let Some(name) = file.strip_suffix("_en") else {
                continue;
            };
            let on = read_text(&entry.path()).as_deref() == Some("1");
            if !enabled(name, on) {
                continue;
            }
            let index = read_text(&scan.join(format!("{name}_index")))
                .and_then(|s| s.parse::<u32>().ok())
                .ok_or_else(|| format!("{}: no readable {name}_index", scan.display()))?;
            let ty_text = read_text(&scan.join(format!("{name}_type")))
                .ok_or_else(|| format!("{}: no readable {name}_type", scan.display()))?;
            let ty = ScanType::parse(&ty_text).ok_or_else(|| {
                format!("{name}_type {ty_text:?} is not [be|le]:[s|u]B/S[Xr][>>s]")
            })?;
            let quantity = quantity(name);
            // `in_accel_x` → per-channel `in_accel_x_scale`, else shared `in_accel_scale`.
            let shared_prefix = name.rsplit_once('_').map_or(name, |(p, _)| p);
            let attr = |what: &str| {
                read_f64(&dir.join(format!("{name}_{what}")))
                    .or_else(|| read_f64(&dir.join(format!("{shared_prefix}_{what}"))))
            };
            let scale = match quantity {
                Quantity::Timestamp | Quantity::Other => attr("scale").unwrap_or(1.0),
                _ => attr("scale").ok_or_else(|| {
                    format!(
                        "{}: no {name}_scale or {shared_prefix}_scale",
                        dir.display()
                    )
                })?,
            };
            elements.push(Element {
                name: name.to_string(),
                quantity,
                index,
                ty,
                offset_in_scan: 0,
                scale,
                offset: attr("offset").unwrap_or(0.0),
            });
        }
        elements.sort_by_key(|e| e.index);
        let mut at = 0usize;
        let mut align = 1usize;
        for e in &mut elements {
            let size = e.ty.bytes();
            at = at.div_ceil(size) * size;
            e.offset_in_scan = at;
            at += size * e.ty.repeat as usize;
            align = align.max(size);
        }
        let scan_bytes = at.div_ceil(align) * align;
        let count = |f: fn(&Quantity) -> bool| elements.iter().filter(|e| f(&e.quantity)).count();
        if count(|q| matches!(q, Quantity::Accel(_))) != 3
            || count(|q| matches!(q, Quantity::AnglVel(_))) != 3
        {
            return Err(format!(
                "{}: needs in_accel_x/y/z and in_anglvel_x/y/z scan elements (found {})",
                dir.display(),
                elements
                    .iter()
                    .map(|e| e.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ));
        }
        let mount_of = |q: &str| {
            read_text(&dir.join(format!("in_{q}_mount_matrix")))
                .or_else(|| read_text(&dir.join("mount_matrix")))
                .or_else(|| read_text(&dir.join("in_mount_matrix")))
                .and_then(|t| parse_mount(&t))
                .unwrap_or(IDENTITY)
        };
        Ok(Self {
            has_magn: count(|q| matches!(q, Quantity::Magn(_))) == 3,
            mount: [mount_of("accel"), mount_of("anglvel"), mount_of("magn")],
            elements,
            scan_bytes,
        })
    }

    /// One scan.
    pub fn decode(&self, scan: &[u8]) -> Option<Scan> {
        if scan.len() < self.scan_bytes {
            return None;
        }
        let (mut acc, mut gyr, mut mag) = ([0.0; 3], [0.0; 3], [0.0; 3]);
        let mut ts = None;
        for e in &self.elements {
            let raw = e.ty.value(&scan[e.offset_in_scan..])?;
            let v = (raw as f64 + e.offset) * e.scale;
            match e.quantity {
                Quantity::Accel(i) => acc[i] = v,
                Quantity::AnglVel(i) => gyr[i] = v,
                Quantity::Magn(i) => mag[i] = v * 100.0,
                Quantity::Timestamp => ts = Some(raw),
                Quantity::Other => {}
            }
        }
        let rot = |m: &[[f64; 3]; 3], v: [f64; 3]| {
            std::array::from_fn(|r| m[r][0] * v[0] + m[r][1] * v[1] + m[r][2] * v[2])
        };
        let finite = |v: &[f64; 3]| v.iter().all(|x| x.is_finite());
        let (acc, gyr) = (rot(&self.mount[0], acc), rot(&self.mount[1], gyr));
        if !finite(&acc) || !finite(&gyr) {
            return None;
        }
        Some(Scan {
            timestamp_ns: ts,
            acc_m_s2: acc,
            gyr_rad_s: gyr,
            mag_ut: self
                .has_magn
                .then(|| rot(&self.mount[2], mag))
                .filter(finite),
        })
    }
}

/// What was changed in sysfs, to be put back.
#[derive(Debug, Default)]
struct Changes {
    /// (file, value before), in the order they were changed.
    writes: Vec<(PathBuf, String)>,
}

/// Puts the device back as it was (once; the source and the end of the run may both ask).
#[derive(Debug, Clone, Default)]
pub struct Restorer(Arc<Mutex<Option<Changes>>>);

impl Restorer {
    pub fn restore(&self) {
        let changes = match self.0.lock() {
            Ok(mut g) => g.take(),
            Err(p) => p.into_inner().take(),
        };
        let Some(c) = changes else { return };
        // Disable the buffer first (scan elements cannot change while it runs), then undo in
        // reverse order.
        for (path, before) in c.writes.iter().rev() {
            let _ = std::fs::write(path, before);
        }
    }

    fn record(&self, changes: Changes) {
        if let Ok(mut g) = self.0.lock() {
            *g = Some(changes);
        }
    }
}

/// The IIO device as a stream of scans.
pub struct IioStream {
    dir: PathBuf,
    dev: PathBuf,
    layout: Option<Layout>,
    file: Option<std::fs::File>,
    buf: Vec<u8>,
    have: usize,
    restorer: Restorer,
    warned_no_timestamp: bool,
}

/// `iio:deviceN` → `/dev/iio:deviceN`.
fn default_dev(dir: &Path) -> Option<PathBuf> {
    let name = std::fs::canonicalize(dir)
        .ok()
        .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
        .or_else(|| dir.file_name().map(|n| n.to_string_lossy().into_owned()))?;
    name.starts_with("iio:device")
        .then(|| PathBuf::from("/dev").join(name))
}

impl IioStream {
    pub fn new(dir: &Path, dev: Option<&Path>) -> Result<Self, SourceError> {
        let dev = match dev {
            Some(d) => d.to_path_buf(),
            None => default_dev(dir).ok_or_else(|| SourceError::Device {
                source_name: format!("iio:{}", dir.display()),
                message:
                    "the directory is not an iio:deviceN; give the character device with ?dev=PATH"
                        .into(),
            })?,
        };
        Ok(Self {
            dir: dir.to_path_buf(),
            dev,
            layout: None,
            file: None,
            buf: vec![0; 64 * 1024],
            have: 0,
            restorer: Restorer::default(),
            warned_no_timestamp: false,
        })
    }

    pub fn restorer(&self) -> Restorer {
        self.restorer.clone()
    }

    fn buffer_dir(&self) -> PathBuf {
        let b0 = self.dir.join("buffer0");
        if b0.join("enable").exists() && !self.dir.join("buffer").join("enable").exists() {
            b0
        } else {
            self.dir.join("buffer")
        }
    }

    /// Enables our channels and the buffer; returns what was changed.
    fn setup(&self) -> Result<(Changes, String), String> {
        let mut changes = Changes::default();
        let write = |path: PathBuf, value: &str, changes: &mut Changes| -> Result<(), String> {
            let before = read_text(&path).unwrap_or_default();
            if before == value {
                return Ok(());
            }
            std::fs::write(&path, value).map_err(|e| format!("writing {}: {e}", path.display()))?;
            changes.writes.push((path, before));
            Ok(())
        };
        let enable = self.buffer_dir().join("enable");
        write(enable.clone(), "0", &mut changes)?;
        let scan = self.dir.join("scan_elements");
        let wanted = |name: &str| !matches!(quantity(name), Quantity::Other);
        let entries = std::fs::read_dir(&scan).map_err(|e| format!("{}: {e}", scan.display()))?;
        for entry in entries.flatten() {
            let file = entry.file_name().to_string_lossy().into_owned();
            if let Some(name) = file.strip_suffix("_en")
                && wanted(name)
            {
                write(entry.path(), "1", &mut changes)?;
            }
        }
        // A driver that needs a trigger gets its own (`<name>-dev<N>`), when it has one.
        let trigger = self.dir.join("trigger").join("current_trigger");
        if trigger.exists() && read_text(&trigger).unwrap_or_default().is_empty() {
            let name = read_text(&self.dir.join("name")).unwrap_or_default();
            if let Some(parent) = self.dir.parent()
                && let Ok(entries) = std::fs::read_dir(parent)
            {
                let own = entries.flatten().find_map(|e| {
                    let n = read_text(&e.path().join("name"))?;
                    (e.file_name().to_string_lossy().starts_with("trigger")
                        && !name.is_empty()
                        && n.starts_with(&name))
                    .then_some(n)
                });
                if let Some(t) = own {
                    write(trigger, &t, &mut changes)?;
                }
            }
        }
        let rate = read_text(&self.dir.join("sampling_frequency"))
            .or_else(|| read_text(&self.dir.join("in_anglvel_sampling_frequency")))
            .or_else(|| read_text(&self.dir.join("in_accel_sampling_frequency")));
        write(enable, "1", &mut changes)?;
        let name = read_text(&self.dir.join("name")).unwrap_or_else(|| "iio".into());
        Ok((
            changes,
            format!(
                "{name}{}",
                rate.map(|r| format!(", {r} Hz")).unwrap_or_default()
            ),
        ))
    }
}

impl Stream for IioStream {
    fn describe(&self) -> String {
        format!("{} ({})", self.dir.display(), self.dev.display())
    }

    fn open(&mut self) -> io::Result<Option<String>> {
        self.restorer.restore();
        let (changes, what) = self.setup().map_err(io::Error::other)?;
        self.restorer.record(changes);
        let layout = Layout::read(&self.dir, |_, on| on).map_err(|e| {
            self.restorer.restore();
            io::Error::other(e)
        })?;
        let file = match std::fs::File::open(&self.dev) {
            Ok(f) => f,
            Err(e) => {
                self.restorer.restore();
                return Err(io::Error::new(
                    e.kind(),
                    format!("{}: {e}", self.dev.display()),
                ));
            }
        };
        let note = format!(
            "{what}; scan of {} bytes: {}",
            layout.scan_bytes,
            layout
                .elements
                .iter()
                .map(|e| e.name.trim_start_matches("in_"))
                .collect::<Vec<_>>()
                .join(" ")
        );
        self.layout = Some(layout);
        self.file = Some(file);
        self.have = 0;
        Ok(Some(note))
    }

    fn read(&mut self, c: &SourceCounters, out: &mut Vec<(Rx, Item)>) -> io::Result<()> {
        let (Some(file), Some(layout)) = (self.file.as_mut(), self.layout.as_ref()) else {
            return Err(io::Error::new(io::ErrorKind::NotConnected, "not open"));
        };
        let n = file.read(&mut self.buf[self.have..])?;
        if n == 0 {
            // A FIFO whose writer went away (a real device never ends): wait a little.
            std::thread::sleep(std::time::Duration::from_millis(20));
            return Ok(());
        }
        let rx = Rx::now();
        SourceCounters::add(&c.bytes, n as u64);
        self.have += n;
        let size = layout.scan_bytes.max(1);
        let whole = self.have / size * size;
        for scan in self.buf[..whole].chunks_exact(size) {
            match layout.decode(scan) {
                Some(Scan {
                    timestamp_ns: ts,
                    acc_m_s2: acc,
                    gyr_rad_s: gyr,
                    mag_ut: mag,
                }) => {
                    SourceCounters::add(&c.frames, 1);
                    SourceCounters::add(&c.imu_readings, 1);
                    let t_ns = match ts {
                        Some(t) => t,
                        None => {
                            if !self.warned_no_timestamp {
                                self.warned_no_timestamp = true;
                                out.push((
                                    rx,
                                    Item::Event {
                                        kind: EventKind::Source,
                                        severity: Severity::Warn,
                                        text: "IIO device has no in_timestamp channel: samples are stamped at arrival (host jitter reaches them)".into(),
                                    },
                                ));
                            }
                            rx.mono_ns as i64
                        }
                    };
                    out.push((
                        rx,
                        Item::Imu(ImuReading {
                            time: SensorTime { clock: 0, t_ns },
                            gyr_body_rad_s: gyr,
                            acc_body_m_s2: acc,
                            mag_body_ut: mag,
                        }),
                    ));
                }
                None => SourceCounters::add(&c.undecodable, 1),
            }
        }
        self.buf.copy_within(whole..self.have, 0);
        self.have -= whole;
        Ok(())
    }

    fn close(&mut self) {
        self.file = None;
        self.layout = None;
        self.have = 0;
        self.restorer.restore();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scan_types_of_the_common_drivers() {
        let t = ScanType::parse("le:s16/16>>0").unwrap();
        assert_eq!(t.value(&(-1234i16).to_le_bytes()), Some(-1234));
        let t = ScanType::parse("be:s32/32>>0").unwrap();
        assert_eq!(t.value(&(-70_000i32).to_be_bytes()), Some(-70_000));
        // 12 bits in the top of 16, shifted by 4 (adxl-style).
        let t = ScanType::parse("le:s12/16>>4").unwrap();
        let raw = ((-100i16) << 4) | 0x000F;
        assert_eq!(t.value(&raw.to_le_bytes()), Some(-100));
        let t = ScanType::parse("le:u12/16>>4").unwrap();
        assert_eq!(t.value(&(0xFFF0u16).to_le_bytes()), Some(4095));
        let t = ScanType::parse("le:s64/64>>0").unwrap();
        assert_eq!(t.value(&i64::MIN.to_le_bytes()), Some(i64::MIN));
        let t = ScanType::parse("le:s16/16X3>>0").unwrap();
        assert_eq!(t.repeat, 3);
        for bad in [
            "",
            "xx:s16/16",
            "le:q16/16",
            "le:s16/12",
            "le:s20/16>>0",
            "le:s16/16>>1x",
        ] {
            assert_eq!(ScanType::parse(bad), None, "{bad}");
        }
    }

    fn fake_device(dir: &Path, with_magn: bool) {
        let scan = dir.join("scan_elements");
        std::fs::create_dir_all(&scan).unwrap();
        std::fs::create_dir_all(dir.join("buffer")).unwrap();
        std::fs::write(dir.join("buffer/enable"), "0\n").unwrap();
        std::fs::write(dir.join("name"), "bmi160\n").unwrap();
        std::fs::write(dir.join("sampling_frequency"), "1600\n").unwrap();
        let mut ch = vec![
            ("in_accel_x", 0, "le:s16/16>>0"),
            ("in_accel_y", 1, "le:s16/16>>0"),
            ("in_accel_z", 2, "le:s16/16>>0"),
            ("in_anglvel_x", 3, "be:s32/32>>0"),
            ("in_anglvel_y", 4, "be:s32/32>>0"),
            ("in_anglvel_z", 5, "be:s32/32>>0"),
            ("in_temp", 6, "le:s16/16>>0"),
            ("in_timestamp", 10, "le:s64/64>>0"),
        ];
        if with_magn {
            ch.push(("in_magn_x", 7, "le:s16/16>>0"));
            ch.push(("in_magn_y", 8, "le:s16/16>>0"));
            ch.push(("in_magn_z", 9, "le:s16/16>>0"));
            std::fs::write(dir.join("in_magn_x_scale"), "0.0015\n").unwrap();
            std::fs::write(dir.join("in_magn_y_scale"), "0.0015\n").unwrap();
            std::fs::write(dir.join("in_magn_z_scale"), "0.0015\n").unwrap();
        }
        for (n, i, t) in ch {
            std::fs::write(scan.join(format!("{n}_en")), "0\n").unwrap();
            std::fs::write(scan.join(format!("{n}_index")), format!("{i}\n")).unwrap();
            std::fs::write(scan.join(format!("{n}_type")), format!("{t}\n")).unwrap();
        }
        std::fs::write(dir.join("in_accel_scale"), "0.000598\n").unwrap();
        std::fs::write(dir.join("in_anglvel_scale"), "0.000001\n").unwrap();
        std::fs::write(dir.join("in_accel_z_offset"), "-2\n").unwrap();
    }

    #[test]
    fn layout_aligns_elements_and_setup_is_undone() {
        let dir = std::env::temp_dir().join(format!("spinatt-iio-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        fake_device(&dir, true);
        std::fs::write(dir.join("scan_elements/in_temp_en"), "1\n").unwrap();
        let s = IioStream::new(&dir, Some(&dir.join("nothing"))).unwrap();
        let (changes, what) = s.setup().unwrap();
        assert!(what.contains("bmi160, 1600 Hz"), "{what}");
        let layout = Layout::read(&dir, |_, on| on).unwrap();
        // accel 3×2 = 6, anglvel aligned to 8: 8..20, temp 20..22, magn 22..28, timestamp
        // aligned to 32: 32..40.
        let at: Vec<(String, usize)> = layout
            .elements
            .iter()
            .map(|e| (e.name.clone(), e.offset_in_scan))
            .collect();
        assert_eq!(at[3], ("in_anglvel_x".into(), 8));
        assert_eq!(at[6], ("in_temp".into(), 20));
        assert_eq!(at[7], ("in_magn_x".into(), 22));
        assert_eq!(at[10], ("in_timestamp".into(), 32));
        assert_eq!(layout.scan_bytes, 40);
        let mut scan = vec![0u8; 40];
        scan[0..2].copy_from_slice(&100i16.to_le_bytes());
        scan[4..6].copy_from_slice(&(-16_400i16).to_le_bytes());
        scan[8..12].copy_from_slice(&18_849_556i32.to_be_bytes());
        scan[22..24].copy_from_slice(&200i16.to_le_bytes());
        scan[32..40].copy_from_slice(&1_234_567_890_123i64.to_le_bytes());
        let Scan {
            timestamp_ns: ts,
            acc_m_s2: acc,
            gyr_rad_s: gyr,
            mag_ut: mag,
        } = layout.decode(&scan).unwrap();
        assert_eq!(ts, Some(1_234_567_890_123));
        assert!((acc[0] - 0.0598).abs() < 1e-12);
        assert!((acc[2] - (-16_402.0 * 0.000598)).abs() < 1e-9);
        assert!((gyr[0] - 18.849_556).abs() < 1e-9);
        assert!((mag.unwrap()[0] - 30.0).abs() < 1e-9, "{mag:?}");
        assert_eq!(read_text(&dir.join("buffer/enable")).as_deref(), Some("1"));
        let r = Restorer::default();
        r.record(changes);
        r.restore();
        assert_eq!(read_text(&dir.join("buffer/enable")).as_deref(), Some("0"));
        assert_eq!(
            read_text(&dir.join("scan_elements/in_accel_x_en")).as_deref(),
            Some("0")
        );
        assert_eq!(
            read_text(&dir.join("scan_elements/in_temp_en")).as_deref(),
            Some("1"),
            "a channel we did not touch"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_device_without_rate_channels_is_a_clear_error() {
        let dir = std::env::temp_dir().join(format!("spinatt-iio-acc-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        fake_device(&dir, false);
        for a in ["x", "y", "z"] {
            std::fs::remove_file(dir.join(format!("scan_elements/in_anglvel_{a}_en"))).unwrap();
        }
        let e = Layout::read(&dir, |_, _| true).unwrap_err();
        assert!(
            e.contains("needs in_accel_x/y/z and in_anglvel_x/y/z"),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn no_scan_bytes_make_it_panic() {
        let dir = std::env::temp_dir().join(format!("spinatt-iio-fz-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        fake_device(&dir, true);
        let layout = Layout::read(&dir, |_, _| true).unwrap();
        let mut rng = crate::sim::Rng::new(4);
        for len in 0..200 {
            let b: Vec<u8> = (0..len).map(|_| rng.next_u64() as u8).collect();
            let _ = layout.decode(&b);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
