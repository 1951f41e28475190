//! Byte transports of the devices: serial ports (raw 8N1), UDP (we listen), TCP (we connect),
//! and plain files (a FIFO or a character device). Each reads with a short timeout so that the
//! device loop can notice a stop, and reports a vanished device as an error so that it is
//! reopened.

use std::io::{self, Read, Write};
use std::net::{SocketAddr, TcpStream, UdpSocket};
use std::path::PathBuf;
use std::time::Duration;

/// How long a read waits for bytes before returning none.
pub const READ_TIMEOUT: Duration = Duration::from_millis(100);

/// Where the bytes come from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PortSpec {
    /// A serial port, raw 8N1 at `baud`.
    Serial { path: PathBuf, baud: u32 },
    /// A UDP port we listen on (the sender sends to it); we answer to the last sender.
    UdpIn { addr: SocketAddr },
    /// A TCP server we connect to.
    Tcp { addr: SocketAddr },
}

impl std::fmt::Display for PortSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PortSpec::Serial { path, baud } => write!(f, "{} at {baud} baud", path.display()),
            PortSpec::UdpIn { addr } => write!(f, "udp {addr}"),
            PortSpec::Tcp { addr } => write!(f, "tcp {addr}"),
        }
    }
}

enum Conn {
    Serial(Box<dyn serialport::SerialPort>),
    Udp {
        socket: UdpSocket,
        peer: Option<SocketAddr>,
    },
    Tcp(TcpStream),
}

/// An open (or closed, waiting to reopen) port.
pub struct Port {
    spec: PortSpec,
    conn: Option<Conn>,
}

impl Port {
    pub fn new(spec: PortSpec) -> Self {
        Self { spec, conn: None }
    }

    pub fn spec(&self) -> &PortSpec {
        &self.spec
    }

    pub fn is_open(&self) -> bool {
        self.conn.is_some()
    }

    pub fn open(&mut self) -> io::Result<()> {
        self.conn = Some(match &self.spec {
            PortSpec::Serial { path, baud } => {
                let path = path.to_string_lossy().into_owned();
                let port = serialport::new(&path, *baud)
                    .data_bits(serialport::DataBits::Eight)
                    .parity(serialport::Parity::None)
                    .stop_bits(serialport::StopBits::One)
                    .flow_control(serialport::FlowControl::None)
                    .timeout(READ_TIMEOUT)
                    .open()
                    .map_err(|e| io::Error::other(e.to_string()))?;
                Conn::Serial(port)
            }
            PortSpec::UdpIn { addr } => {
                let socket = UdpSocket::bind(addr)?;
                socket.set_read_timeout(Some(READ_TIMEOUT))?;
                Conn::Udp { socket, peer: None }
            }
            PortSpec::Tcp { addr } => {
                let stream = TcpStream::connect_timeout(addr, Duration::from_secs(1))?;
                stream.set_read_timeout(Some(READ_TIMEOUT))?;
                stream.set_nodelay(true)?;
                Conn::Tcp(stream)
            }
        });
        Ok(())
    }

    pub fn close(&mut self) {
        self.conn = None;
    }

    /// Reads what has arrived; `Ok(0)` when nothing came within the timeout. An error means the
    /// device is gone (the caller closes and reopens).
    pub fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let Some(conn) = self.conn.as_mut() else {
            return Err(io::Error::new(io::ErrorKind::NotConnected, "not open"));
        };
        let r = match conn {
            Conn::Serial(p) => p.read(buf),
            Conn::Udp { socket, peer } => socket.recv_from(buf).map(|(n, from)| {
                *peer = Some(from);
                n
            }),
            Conn::Tcp(s) => match s.read(buf) {
                Ok(0) => Err(io::Error::new(
                    io::ErrorKind::UnexpectedEof,
                    "the server closed the connection",
                )),
                other => other,
            },
        };
        match r {
            Ok(n) => Ok(n),
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock
                ) =>
            {
                Ok(0)
            }
            Err(e) if e.kind() == io::ErrorKind::Interrupted => Ok(0),
            Err(e) => Err(e),
        }
    }

    /// Writes bytes to the device (receiver configuration).
    pub fn write(&mut self, bytes: &[u8]) -> io::Result<()> {
        match self.conn.as_mut() {
            None => Err(io::Error::new(io::ErrorKind::NotConnected, "not open")),
            Some(Conn::Serial(p)) => {
                p.write_all(bytes)?;
                p.flush()
            }
            Some(Conn::Udp { socket, peer }) => match peer {
                Some(to) => socket.send_to(bytes, *to).map(|_| ()),
                None => Err(io::Error::new(
                    io::ErrorKind::NotConnected,
                    "no sender heard yet",
                )),
            },
            Some(Conn::Tcp(s)) => s.write_all(bytes),
        }
    }
}
