//! The device loop shared by every device source: open the device, read it, hand the readings
//! on; when it fails (unplugged, closed, gone), say so and reopen it every half second until
//! it is back. Protocol parsers never touch the port: they are fed bytes (and so are tested
//! with byte fixtures); the receive time is that of the read in which a frame's first byte
//! arrived.

use super::port::{Port, PortSpec};
use super::spec::{Link, SourceSpec};
use super::{Item, SourceContext, SourceCounters, SourceError, mono_ns};
use shared::messages::{EventKind, Severity};
use std::io;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// When bytes arrived.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Rx {
    /// Host monotonic clock, ns ([`mono_ns`]).
    pub mono_ns: u64,
    /// Wall clock, ns since the UNIX epoch.
    pub unix_ns: u64,
}

impl Rx {
    pub fn now() -> Self {
        Self {
            mono_ns: mono_ns(),
            unix_ns: crate::telemetry::unix_ns(),
        }
    }
}

/// A byte protocol: frames in, readings out.
pub trait Protocol: Send {
    /// Parses `bytes` that arrived at `rx`; readings go to `out` with the arrival time of their
    /// frame's first byte. Counts go to `c`. Never panics, whatever the bytes.
    fn feed(&mut self, bytes: &[u8], rx: Rx, c: &SourceCounters, out: &mut Vec<(Rx, Item)>);
    /// Bytes to write after each (re)open (a receiver's configuration).
    fn greeting(&self) -> Vec<u8> {
        Vec::new()
    }
    /// Forgets a partial frame (the port was closed).
    fn reset(&mut self);
}

/// Something the device loop opens, reads and closes.
pub trait Stream: Send {
    fn describe(&self) -> String;
    /// Opens (or reopens) the device; returns what is worth telling about it.
    fn open(&mut self) -> io::Result<Option<String>>;
    /// Reads once (waiting at most about 100 ms where the device allows it).
    fn read(&mut self, c: &SourceCounters, out: &mut Vec<(Rx, Item)>) -> io::Result<()>;
    fn close(&mut self);
}

/// A port and the protocol spoken on it.
pub struct ByteStream<P> {
    pub port: Port,
    pub protocol: P,
    buf: Vec<u8>,
}

impl<P: Protocol> ByteStream<P> {
    pub fn new(port: Port, protocol: P) -> Self {
        Self {
            port,
            protocol,
            buf: vec![0; 64 * 1024],
        }
    }
}

impl<P: Protocol> Stream for ByteStream<P> {
    fn describe(&self) -> String {
        self.port.spec().to_string()
    }

    fn open(&mut self) -> io::Result<Option<String>> {
        self.port.open()?;
        self.protocol.reset();
        let greeting = self.protocol.greeting();
        if !greeting.is_empty() {
            match self.port.write(&greeting) {
                Ok(()) => {
                    return Ok(Some(format!(
                        "sent {} bytes of configuration",
                        greeting.len()
                    )));
                }
                Err(e) => return Ok(Some(format!("could not send the configuration: {e}"))),
            }
        }
        Ok(None)
    }

    fn read(&mut self, c: &SourceCounters, out: &mut Vec<(Rx, Item)>) -> io::Result<()> {
        let n = self.port.read(&mut self.buf)?;
        if n > 0 {
            let rx = Rx::now();
            SourceCounters::add(&c.bytes, n as u64);
            self.protocol.feed(&self.buf[..n], rx, c, out);
        }
        Ok(())
    }

    fn close(&mut self) {
        self.port.close();
        self.protocol.reset();
    }
}

/// An opened device source: what its thread runs, and what to do when the run ends.
pub struct DeviceSource {
    pub runner: Box<dyn FnOnce(SourceContext) + Send>,
    pub on_end: Option<Box<dyn FnOnce() + Send>>,
}

fn serial(path: &std::path::Path, baud: u32) -> Port {
    Port::new(PortSpec::Serial {
        path: path.to_path_buf(),
        baud,
    })
}

/// The stream of a device `--source`.
pub fn open(spec: &SourceSpec, use_imu: bool, use_gps: bool) -> Result<DeviceSource, SourceError> {
    let name = spec.to_string();
    let boxed = |s: Box<dyn Stream>, on_end: Option<Box<dyn FnOnce() + Send>>| DeviceSource {
        runner: Box::new(move |ctx| run_stream(s, &name, ctx)),
        on_end,
    };
    Ok(match spec {
        SourceSpec::Mavlink {
            link,
            imu_id,
            system_id,
            ..
        } => {
            let port = Port::new(match link {
                Link::Serial { path, baud } => PortSpec::Serial {
                    path: path.clone(),
                    baud: *baud,
                },
                Link::UdpIn { addr } => PortSpec::UdpIn { addr: *addr },
                Link::Tcp { addr } => PortSpec::Tcp { addr: *addr },
            });
            let p = super::mavlink::MavlinkParser::new(super::mavlink::MavlinkOptions {
                imu_id: *imu_id,
                system_id: *system_id,
                imu: use_imu,
                gps: use_gps,
            });
            boxed(Box::new(ByteStream::new(port, p)), None)
        }
        SourceSpec::Ubx {
            path,
            baud,
            configure,
        } => {
            let p = super::ubx::UbxParser::new(*configure);
            boxed(Box::new(ByteStream::new(serial(path, *baud), p)), None)
        }
        SourceSpec::Nmea { path, baud } => {
            let p = super::nmea::NmeaParser::new();
            boxed(Box::new(ByteStream::new(serial(path, *baud), p)), None)
        }
        SourceSpec::Iio { sysfs_dir, dev } => {
            let s = super::iio::IioStream::new(sysfs_dir, dev.as_deref())?;
            let restore = s.restorer();
            boxed(Box::new(s), Some(Box::new(move || restore.restore())))
        }
        other => {
            return Err(SourceError::Device {
                source_name: other.to_string(),
                message: "not a device".into(),
            });
        }
    })
}

/// How often a device that failed is tried again.
const REOPEN_EVERY: Duration = Duration::from_millis(500);
/// How often stream errors are reported (at most).
const ERRORS_EVERY: Duration = Duration::from_secs(1);

fn error_counts(c: &SourceCounters) -> [u64; 3] {
    [
        c.bytes_discarded.load(Ordering::Relaxed),
        c.checksum_failures.load(Ordering::Relaxed),
        c.undecodable.load(Ordering::Relaxed),
    ]
}

/// The device loop (a source thread).
pub fn run_stream(mut stream: Box<dyn Stream>, name: &str, ctx: SourceContext) {
    let mut out: Vec<(Rx, Item)> = Vec::with_capacity(64);
    let mut open = false;
    let mut closed_at: Option<Instant> = None;
    let mut open_failures = 0u64;
    let mut last_report = Instant::now();
    let mut reported = error_counts(&ctx.counters);
    while !ctx.stopped() {
        if !open {
            match stream.open() {
                Ok(note) => {
                    open = true;
                    open_failures = 0;
                    SourceCounters::add(&ctx.counters.opened, 1);
                    let mut text = match closed_at.take() {
                        Some(t) => {
                            format!("{name}: reopened after {:.1} s", t.elapsed().as_secs_f64())
                        }
                        None => format!("{name}: opened {}", stream.describe()),
                    };
                    if let Some(n) = note {
                        text.push_str(&format!(" ({n})"));
                    }
                    eprintln!("onboard: {text}");
                    if !ctx.event(EventKind::DeviceOpened, Severity::Info, text) {
                        break;
                    }
                }
                Err(e) => {
                    if open_failures == 0 {
                        let text = format!(
                            "{name}: cannot open {}: {e}; trying again every {:.1} s",
                            stream.describe(),
                            REOPEN_EVERY.as_secs_f64()
                        );
                        eprintln!("onboard: {text}");
                        if !ctx.event(EventKind::DeviceClosed, Severity::Error, text) {
                            break;
                        }
                        closed_at.get_or_insert_with(Instant::now);
                    }
                    open_failures += 1;
                    std::thread::sleep(REOPEN_EVERY);
                    continue;
                }
            }
        }
        match stream.read(&ctx.counters, &mut out) {
            Ok(()) => {}
            Err(e) => {
                stream.close();
                open = false;
                closed_at = Some(Instant::now());
                SourceCounters::add(&ctx.counters.closed, 1);
                let text = format!("{name}: device lost ({e}); reopening");
                eprintln!("onboard: {text}");
                if !ctx.event(EventKind::DeviceClosed, Severity::Error, text) {
                    break;
                }
                open_failures = 1;
            }
        }
        for (rx, item) in out.drain(..) {
            if !ctx.send(rx.mono_ns, rx.unix_ns, item) {
                stream.close();
                return;
            }
        }
        if last_report.elapsed() >= ERRORS_EVERY {
            let now = error_counts(&ctx.counters);
            if now != reported {
                let d = [
                    now[0] - reported[0],
                    now[1] - reported[1],
                    now[2] - reported[2],
                ];
                let text = format!(
                    "{name}: {} bytes discarded, {} checksum failures, {} undecodable frames in \
                     {:.1} s (totals {}, {}, {})",
                    d[0],
                    d[1],
                    d[2],
                    last_report.elapsed().as_secs_f64(),
                    now[0],
                    now[1],
                    now[2]
                );
                if !ctx.event(EventKind::StreamErrors, Severity::Warn, text) {
                    break;
                }
                reported = now;
            }
            last_report = Instant::now();
        }
    }
    stream.close();
}

/// Bytes waiting to become frames, with the arrival time of each byte (per read).
#[derive(Debug, Default)]
pub struct FrameBuffer {
    buf: Vec<u8>,
    /// Bytes consumed from the front of `buf`.
    start: usize,
    /// Stream offset of `buf[0]`.
    base: u64,
    /// (stream offset of a read's first byte, when it arrived), oldest first.
    reads: std::collections::VecDeque<(u64, Rx)>,
}

impl FrameBuffer {
    /// Largest amount of unparsed bytes kept (a parser that never finds a frame drops the rest).
    pub const MAX: usize = 1 << 16;

    pub fn push(&mut self, bytes: &[u8], rx: Rx) {
        if self.start > 0 && (self.start >= 4096 || self.start * 2 >= self.buf.len()) {
            self.buf.drain(..self.start);
            self.base += self.start as u64;
            self.start = 0;
        }
        let offset = self.base + self.buf.len() as u64;
        self.reads.push_back((offset, rx));
        self.buf.extend_from_slice(bytes);
        // Forget reads whose bytes are all consumed (keep the one holding the head).
        let head = self.base + self.start as u64;
        while self.reads.len() > 1 && self.reads[1].0 <= head {
            self.reads.pop_front();
        }
    }

    /// The unconsumed bytes.
    pub fn data(&self) -> &[u8] {
        &self.buf[self.start..]
    }

    pub fn len(&self) -> usize {
        self.buf.len() - self.start
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Drops `n` bytes from the front.
    pub fn consume(&mut self, n: usize) {
        self.start = (self.start + n).min(self.buf.len());
        let head = self.base + self.start as u64;
        while self.reads.len() > 1 && self.reads[1].0 <= head {
            self.reads.pop_front();
        }
    }

    /// When the byte at `data()[0]` arrived.
    pub fn head_rx(&self) -> Rx {
        self.reads.front().map(|r| r.1).unwrap_or_default()
    }

    pub fn clear(&mut self) {
        self.base += self.buf.len() as u64;
        self.buf.clear();
        self.start = 0;
        self.reads.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_buffer_knows_when_each_byte_arrived() {
        let rx = |n| Rx {
            mono_ns: n,
            unix_ns: n,
        };
        let mut b = FrameBuffer::default();
        b.push(b"abc", rx(1));
        b.push(b"def", rx(2));
        assert_eq!(b.data(), b"abcdef");
        assert_eq!(b.head_rx(), rx(1));
        b.consume(2);
        assert_eq!(b.head_rx(), rx(1));
        b.consume(1);
        assert_eq!(b.head_rx(), rx(2));
        b.push(b"gh", rx(3));
        b.consume(3);
        assert_eq!(b.data(), b"gh");
        assert_eq!(b.head_rx(), rx(3));
        b.consume(2);
        for i in 0..10_000u64 {
            b.push(b"xy", rx(10 + i));
            assert_eq!(b.head_rx(), rx(10 + i));
            b.consume(2);
        }
        b.push(b"z", rx(99));
        assert_eq!(b.head_rx(), rx(99));
        assert!(b.buf.len() < 8192, "{}", b.buf.len());
    }
}
