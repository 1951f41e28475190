//! `--source SPEC`: what the forms are, and parsing them into a [`SourceSpec`] with errors that
//! say what is wrong and list the forms.

use std::net::SocketAddr;
use std::path::PathBuf;

/// Every form `--source` takes, for error messages and `--help`.
pub const FORMS: &str = "  sim:high-dynamic|low-dynamic|SCENARIO.toml[:SEED]   the simulator (paced to real time × --speed)
  csv:FILE                                            replay a sensor CSV file
  mcap:REC.mcap[@VEHICLE]                             replay the raw imu/gps of a recording
  mavlink:serial:PATH:BAUD[?OPTS]                     MAVLink 1/2 from a serial port (a Pixhawk TELEM port)
  mavlink:udpin:HOST:PORT[?OPTS]                      MAVLink arriving on a UDP port (e.g. 0.0.0.0:14550)
  mavlink:tcp:HOST:PORT[?OPTS]                        MAVLink from a TCP server (e.g. SITL 127.0.0.1:5760)
      OPTS: imu=ID (0-based IMU instance, default 0), sys=ID (system id, default: the first seen),
            use=imu|gps|imu+gps (default imu+gps; a ubx:/nmea: receiver takes the GPS role)
  ubx:PATH:BAUD[?configure=1]                         u-blox UBX NAV-PVT (configure=1: set NAV-PVT at 10 Hz)
  nmea:PATH:BAUD                                      NMEA 0183 GGA + RMC (+ VTG)
  iio:SYSFS_DIR[?dev=PATH]                            a Linux IIO IMU (/sys/bus/iio/devices/iio:deviceN)";

/// A MAVLink link.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Link {
    Serial { path: PathBuf, baud: u32 },
    UdpIn { addr: SocketAddr },
    Tcp { addr: SocketAddr },
}

impl std::fmt::Display for Link {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Link::Serial { path, baud } => write!(f, "serial:{}:{baud}", path.display()),
            Link::UdpIn { addr } => write!(f, "udpin:{addr}"),
            Link::Tcp { addr } => write!(f, "tcp:{addr}"),
        }
    }
}

/// What a MAVLink source is used for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MavlinkUse {
    pub imu: bool,
    pub gps: bool,
}

/// One parsed `--source`.
#[derive(Debug, Clone, PartialEq)]
pub enum SourceSpec {
    Sim {
        scenario: String,
        seed: u64,
    },
    Csv {
        path: PathBuf,
        /// Skip rows with bad cells, counted (`--skip-bad-rows`), instead of stopping.
        skip_bad_rows: bool,
    },
    Mcap {
        path: PathBuf,
        vehicle: Option<String>,
    },
    Mavlink {
        link: Link,
        /// IMU instance: HIGHRES_IMU/RAW_IMU `id`, SCALED_IMU (0), SCALED_IMU2 (1), SCALED_IMU3 (2).
        imu_id: u8,
        system_id: Option<u8>,
        use_: MavlinkUse,
    },
    Ubx {
        path: PathBuf,
        baud: u32,
        configure: bool,
    },
    Nmea {
        path: PathBuf,
        baud: u32,
    },
    Iio {
        sysfs_dir: PathBuf,
        dev: Option<PathBuf>,
    },
}

/// A `--source` that could not be parsed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("--source {spec:?}: {problem}\nthe forms are:\n{FORMS}")]
pub struct SpecError {
    pub spec: String,
    pub problem: String,
}

impl SourceSpec {
    /// Replayed data (files, simulator): paced by `--speed`, everything from one source.
    pub fn is_replay(&self) -> bool {
        matches!(
            self,
            SourceSpec::Sim { .. } | SourceSpec::Csv { .. } | SourceSpec::Mcap { .. }
        )
    }

    /// Whether this source can give IMU samples.
    pub fn gives_imu(&self) -> bool {
        match self {
            SourceSpec::Mavlink { use_, .. } => use_.imu,
            SourceSpec::Ubx { .. } | SourceSpec::Nmea { .. } => false,
            _ => true,
        }
    }

    /// Whether this source can give GPS epochs.
    pub fn gives_gps(&self) -> bool {
        match self {
            SourceSpec::Mavlink { use_, .. } => use_.gps,
            SourceSpec::Iio { .. } => false,
            _ => true,
        }
    }

    /// A dedicated GPS receiver (it takes the GPS role from a MAVLink stream).
    pub fn is_gps_receiver(&self) -> bool {
        matches!(self, SourceSpec::Ubx { .. } | SourceSpec::Nmea { .. })
    }
}

impl std::fmt::Display for SourceSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SourceSpec::Sim { scenario, seed } => write!(f, "sim:{scenario}:{seed}"),
            SourceSpec::Csv { path, .. } => write!(f, "csv:{}", path.display()),
            SourceSpec::Mcap { path, vehicle } => match vehicle {
                Some(v) => write!(f, "mcap:{}@{v}", path.display()),
                None => write!(f, "mcap:{}", path.display()),
            },
            SourceSpec::Mavlink {
                link,
                imu_id,
                system_id,
                use_,
            } => {
                write!(f, "mavlink:{link}?imu={imu_id}")?;
                if let Some(s) = system_id {
                    write!(f, "&sys={s}")?;
                }
                match (use_.imu, use_.gps) {
                    (true, false) => write!(f, "&use=imu"),
                    (false, true) => write!(f, "&use=gps"),
                    _ => Ok(()),
                }
            }
            SourceSpec::Ubx {
                path,
                baud,
                configure,
            } => {
                write!(f, "ubx:{}:{baud}", path.display())?;
                if *configure {
                    write!(f, "?configure=1")?;
                }
                Ok(())
            }
            SourceSpec::Nmea { path, baud } => write!(f, "nmea:{}:{baud}", path.display()),
            SourceSpec::Iio { sysfs_dir, dev } => {
                write!(f, "iio:{}", sysfs_dir.display())?;
                if let Some(d) = dev {
                    write!(f, "?dev={}", d.display())?;
                }
                Ok(())
            }
        }
    }
}

impl std::str::FromStr for SourceSpec {
    type Err = SpecError;
    fn from_str(s: &str) -> Result<Self, SpecError> {
        parse(s)
    }
}

/// Options after `?`: `key=value&key=value`.
struct Options<'a> {
    pairs: Vec<(&'a str, &'a str)>,
}

impl<'a> Options<'a> {
    fn split(text: &'a str) -> Result<(&'a str, Self), String> {
        let (body, query) = match text.split_once('?') {
            Some((b, q)) => (b, q),
            None => (text, ""),
        };
        let mut pairs = Vec::new();
        for part in query.split('&').filter(|p| !p.is_empty()) {
            let Some((k, v)) = part.split_once('=') else {
                return Err(format!("option {part:?} is not KEY=VALUE"));
            };
            pairs.push((k, v));
        }
        Ok((body, Self { pairs }))
    }

    fn take(&mut self, key: &str) -> Option<&'a str> {
        let i = self.pairs.iter().position(|(k, _)| *k == key)?;
        Some(self.pairs.remove(i).1)
    }

    fn finish(self, allowed: &str) -> Result<(), String> {
        match self.pairs.first() {
            None => Ok(()),
            Some((k, _)) => Err(format!("unknown option {k:?} (this form takes {allowed})")),
        }
    }
}

fn baud(text: &str) -> Result<u32, String> {
    match text.parse::<u32>() {
        Ok(b) if (300..=4_000_000).contains(&b) => Ok(b),
        _ => Err(format!(
            "baud rate {text:?} is not a number from 300 to 4000000"
        )),
    }
}

/// `PATH:BAUD`, the path possibly holding `:`.
fn path_baud(text: &str, what: &str) -> Result<(PathBuf, u32), String> {
    let Some((path, b)) = text.rsplit_once(':') else {
        return Err(format!("expected {what}:PATH:BAUD"));
    };
    if path.is_empty() {
        return Err(format!("expected {what}:PATH:BAUD (the path is empty)"));
    }
    Ok((PathBuf::from(path), baud(b)?))
}

fn socket(text: &str) -> Result<SocketAddr, String> {
    use std::net::ToSocketAddrs as _;
    let Some((host, port)) = text.rsplit_once(':') else {
        return Err(format!("expected HOST:PORT, got {text:?}"));
    };
    let port: u16 = port
        .parse()
        .map_err(|_| format!("port {port:?} is not a number from 0 to 65535"))?;
    let host = host.trim_start_matches('[').trim_end_matches(']');
    (host, port)
        .to_socket_addrs()
        .map_err(|e| format!("host {host:?}: {e}"))?
        .next()
        .ok_or_else(|| format!("host {host:?} has no address"))
}

fn flag(value: &str, key: &str) -> Result<bool, String> {
    match value {
        "1" | "true" | "yes" => Ok(true),
        "0" | "false" | "no" => Ok(false),
        _ => Err(format!("{key}={value:?}: expected 1 or 0")),
    }
}

/// Parses one `--source` text.
pub fn parse(spec: &str) -> Result<SourceSpec, SpecError> {
    parse_inner(spec).map_err(|problem| SpecError {
        spec: spec.to_string(),
        problem,
    })
}

fn parse_inner(spec: &str) -> Result<SourceSpec, String> {
    let Some((kind, rest)) = spec.split_once(':') else {
        return Err("expected KIND:… (no ':')".into());
    };
    match kind {
        "sim" => {
            let (scenario, seed) = match rest.rsplit_once(':') {
                Some((n, s)) if s.chars().all(|c| c.is_ascii_digit()) && !s.is_empty() => (
                    n,
                    s.parse::<u64>()
                        .map_err(|_| format!("seed {s:?} is too large"))?,
                ),
                Some((_, s)) if !rest.ends_with(".toml") => {
                    return Err(format!("seed {s:?} is not a number"));
                }
                _ => (rest, 1),
            };
            if scenario.is_empty() {
                return Err("expected sim:SCENARIO[:SEED]".into());
            }
            Ok(SourceSpec::Sim {
                scenario: scenario.into(),
                seed,
            })
        }
        "csv" => {
            if rest.is_empty() {
                return Err("expected csv:FILE".into());
            }
            Ok(SourceSpec::Csv {
                path: PathBuf::from(rest),
                skip_bad_rows: false,
            })
        }
        "mcap" => {
            let (path, vehicle) = match rest.rsplit_once('@') {
                Some((p, v)) if !v.contains('/') && !v.is_empty() => (p, Some(v.to_string())),
                _ => (rest, None),
            };
            if path.is_empty() {
                return Err("expected mcap:REC.mcap[@VEHICLE]".into());
            }
            Ok(SourceSpec::Mcap {
                path: PathBuf::from(path),
                vehicle,
            })
        }
        "mavlink" => {
            let (body, mut opts) = Options::split(rest)?;
            let Some((transport, target)) = body.split_once(':') else {
                return Err("expected mavlink:serial:PATH:BAUD, mavlink:udpin:HOST:PORT or mavlink:tcp:HOST:PORT".into());
            };
            let link = match transport {
                "serial" => {
                    let (path, baud) = path_baud(target, "mavlink:serial")?;
                    Link::Serial { path, baud }
                }
                "udpin" => Link::UdpIn {
                    addr: socket(target)?,
                },
                "tcp" => Link::Tcp {
                    addr: socket(target)?,
                },
                other => {
                    return Err(format!(
                        "unknown MAVLink transport {other:?} (expected serial, udpin or tcp)"
                    ));
                }
            };
            let imu_id = match opts.take("imu") {
                None => 0,
                Some(v) => v
                    .parse::<u8>()
                    .map_err(|_| format!("imu={v:?}: expected an IMU instance 0 to 255"))?,
            };
            let system_id = match opts.take("sys") {
                None => None,
                Some(v) => Some(
                    v.parse::<u8>()
                        .map_err(|_| format!("sys={v:?}: expected a system id 1 to 255"))?,
                ),
            };
            let use_ = match opts.take("use") {
                None | Some("imu+gps") | Some("gps+imu") => MavlinkUse {
                    imu: true,
                    gps: true,
                },
                Some("imu") => MavlinkUse {
                    imu: true,
                    gps: false,
                },
                Some("gps") => MavlinkUse {
                    imu: false,
                    gps: true,
                },
                Some(v) => return Err(format!("use={v:?}: expected imu, gps or imu+gps")),
            };
            opts.finish("imu=ID, sys=ID, use=imu|gps|imu+gps")?;
            Ok(SourceSpec::Mavlink {
                link,
                imu_id,
                system_id,
                use_,
            })
        }
        "ubx" => {
            let (body, mut opts) = Options::split(rest)?;
            let (path, baud) = path_baud(body, "ubx")?;
            let configure = match opts.take("configure") {
                None => false,
                Some(v) => flag(v, "configure")?,
            };
            opts.finish("configure=1")?;
            Ok(SourceSpec::Ubx {
                path,
                baud,
                configure,
            })
        }
        "nmea" => {
            let (body, opts) = Options::split(rest)?;
            let (path, baud) = path_baud(body, "nmea")?;
            opts.finish("no options")?;
            Ok(SourceSpec::Nmea { path, baud })
        }
        "iio" => {
            let (body, mut opts) = Options::split(rest)?;
            if body.is_empty() {
                return Err("expected iio:SYSFS_DIR".into());
            }
            let dev = opts.take("dev").map(PathBuf::from);
            opts.finish("dev=PATH")?;
            Ok(SourceSpec::Iio {
                sysfs_dir: PathBuf::from(body),
                dev,
            })
        }
        other => Err(format!(
            "unknown source kind {other:?} (expected sim, csv, mcap, mavlink, ubx, nmea or iio)"
        )),
    }
}

/// Checks a set of sources: exactly one gives the IMU; at most one gives GPS (a dedicated
/// receiver takes the role from a MAVLink stream); replayed data stands alone. Returns the
/// index of the IMU source and of the GPS source.
pub fn roles(specs: &[SourceSpec]) -> Result<(usize, Option<usize>), String> {
    if specs.is_empty() {
        return Err(format!("no --source given; the forms are:\n{FORMS}"));
    }
    if specs.len() > 1 && specs.iter().any(SourceSpec::is_replay) {
        return Err(
            "a replayed source (sim:, csv:, mcap:) gives every sample itself; it cannot be \
             combined with other sources"
                .into(),
        );
    }
    let imu: Vec<usize> = (0..specs.len()).filter(|&i| specs[i].gives_imu()).collect();
    let imu = match imu.as_slice() {
        [i] => *i,
        [] => {
            return Err(
                "no source gives IMU samples (ubx: and nmea: are GPS receivers; add mavlink: or iio:)"
                    .into(),
            );
        }
        _ => {
            return Err(format!(
                "{} sources give IMU samples ({}); keep one, or restrict a MAVLink source with ?use=gps",
                imu.len(),
                imu.iter()
                    .map(|&i| specs[i].to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ));
        }
    };
    let receivers: Vec<usize> = (0..specs.len())
        .filter(|&i| specs[i].is_gps_receiver())
        .collect();
    let gps = match receivers.as_slice() {
        [] => (0..specs.len()).find(|&i| specs[i].gives_gps()),
        [g] => Some(*g),
        _ => {
            return Err(format!("{} GPS receivers given; keep one", receivers.len()));
        }
    };
    let mavlink_gps = (0..specs.len())
        .filter(|&i| matches!(specs[i], SourceSpec::Mavlink { .. }) && specs[i].gives_gps())
        .count();
    if receivers.is_empty() && mavlink_gps > 1 {
        return Err(
            "several MAVLink sources would give GPS; restrict all but one with ?use=imu".into(),
        );
    }
    Ok((imu, gps))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_form_parses_and_prints_back() {
        for text in [
            "sim:high-dynamic:3",
            "csv:data/run 1.csv",
            "mcap:rec.mcap@car1",
            "mavlink:serial:/dev/ttyACM0:921600?imu=0",
            "mavlink:udpin:0.0.0.0:14550?imu=1&sys=2&use=imu",
            "mavlink:tcp:127.0.0.1:5760?imu=0&use=gps",
            "ubx:/dev/ttyUSB0:115200?configure=1",
            "nmea:/dev/ttyUSB1:9600",
            "iio:/sys/bus/iio/devices/iio:device0?dev=/tmp/fifo",
        ] {
            let spec = parse(text).unwrap_or_else(|e| panic!("{text}: {e}"));
            assert_eq!(spec.to_string(), text, "{spec:?}");
        }
        assert_eq!(
            parse("sim:low-dynamic").unwrap(),
            SourceSpec::Sim {
                scenario: "low-dynamic".into(),
                seed: 1
            }
        );
        assert_eq!(
            parse("sim:my.toml").unwrap(),
            SourceSpec::Sim {
                scenario: "my.toml".into(),
                seed: 1
            }
        );
    }

    #[test]
    fn a_bad_spec_says_what_is_wrong_and_lists_the_forms() {
        for (text, says) in [
            ("serial:/dev/ttyS0", "unknown source kind \"serial\""),
            (
                "mavlink:udp:0.0.0.0:14550",
                "unknown MAVLink transport \"udp\"",
            ),
            ("mavlink:serial:/dev/ttyS0:fast", "baud rate \"fast\""),
            ("mavlink:udpin:0.0.0.0:99999", "port \"99999\""),
            ("mavlink:tcp:127.0.0.1:5760?imu=x", "imu=\"x\""),
            (
                "mavlink:tcp:127.0.0.1:5760?rate=5",
                "unknown option \"rate\"",
            ),
            ("ubx:/dev/ttyUSB0", "expected ubx:PATH:BAUD"),
            ("ubx:/dev/ttyUSB0:9600?configure=maybe", "expected 1 or 0"),
            ("sim:high-dynamic:x", "seed \"x\""),
            ("nothing", "no ':'"),
        ] {
            let e = parse(text).expect_err(text).to_string();
            assert!(e.contains(says), "{text}: {e}");
            assert!(e.contains("mavlink:udpin:HOST:PORT"), "{text}: {e}");
        }
    }

    #[test]
    fn roles_pick_one_imu_and_a_dedicated_receiver_over_mavlink_gps() {
        let p = |s: &str| parse(s).unwrap();
        let mav = p("mavlink:udpin:0.0.0.0:14550");
        let ubx = p("ubx:/dev/ttyUSB0:115200");
        let iio = p("iio:/sys/bus/iio/devices/iio:device0");
        assert_eq!(roles(std::slice::from_ref(&mav)), Ok((0, Some(0))));
        assert_eq!(roles(&[mav.clone(), ubx.clone()]), Ok((0, Some(1))));
        assert_eq!(roles(&[ubx.clone(), iio.clone()]), Ok((1, Some(0))));
        assert_eq!(roles(std::slice::from_ref(&iio)), Ok((0, None)));
        assert!(
            roles(&[mav.clone(), iio.clone()])
                .unwrap_err()
                .contains("2 sources give IMU")
        );
        assert!(
            roles(std::slice::from_ref(&ubx))
                .unwrap_err()
                .contains("no source gives IMU")
        );
        assert!(
            roles(&[p("sim:high-dynamic"), ubx])
                .unwrap_err()
                .contains("cannot be combined")
        );
        let gps_only = p("mavlink:udpin:0.0.0.0:14551?use=gps");
        assert_eq!(roles(&[iio, gps_only]), Ok((0, Some(1))));
    }
}
