//! Byte transports to the flight controller: a serial port (through `serialport`), UDP listening
//! (`udpin`: answers whoever spoke last, so a restarted peer is followed) or sending (`udpout`), and
//! TCP client (`tcpout`). A transport that fails (a serial device unplugged, a TCP peer gone) is closed
//! and reopened with back-off, forever; the companion above never sees anything but bytes.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs, UdpSocket};
use std::time::{Duration, Instant};

/// What a read error means for the link.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReadError {
    /// Read again (a signal interrupted the call: Ctrl-C at shutdown is not a link failure).
    Retry,
    /// Nothing more to read now (no data yet; a UDP peer that went away makes Linux report
    /// ECONNREFUSED on the next read).
    Nothing,
    /// The transport failed: close it and reopen with back-off.
    Failed,
}

/// Classifies a read error.
pub fn read_error(kind: std::io::ErrorKind) -> ReadError {
    use std::io::ErrorKind as K;
    match kind {
        K::Interrupted => ReadError::Retry,
        K::WouldBlock | K::TimedOut | K::ConnectionRefused => ReadError::Nothing,
        _ => ReadError::Failed,
    }
}

/// Bytes as they arrived: one UDP datagram with its sender, or a stream's bytes (no sender).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Datagram {
    pub from: Option<SocketAddr>,
    pub bytes: Vec<u8>,
}

/// Where the FC is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkSpec {
    Serial { path: String, baud: u32 },
    UdpIn(SocketAddr),
    UdpOut(SocketAddr),
    TcpOut(SocketAddr),
}

fn addr(s: &str) -> Result<SocketAddr, String> {
    s.to_socket_addrs()
        .map_err(|e| format!("{s}: not an address:port ({e})"))?
        .next()
        .ok_or_else(|| format!("{s}: resolves to nothing"))
}

impl LinkSpec {
    /// `serial:/dev/ttyTHS1:921600`, `udpin:0.0.0.0:14540`, `udpout:127.0.0.1:14550`, `tcpout:host:5760`.
    pub fn parse(s: &str) -> Result<Self, String> {
        let (kind, rest) = s.split_once(':').ok_or_else(|| format!("--link {s:?}: expected KIND:..."))?;
        match kind {
            "serial" => {
                let (path, baud) = rest.rsplit_once(':').ok_or("serial link: expected serial:/dev/ttyX:BAUD")?;
                let baud: u32 = baud.parse().map_err(|_| format!("serial link: baud {baud:?} is not a number"))?;
                if path.is_empty() || baud == 0 {
                    return Err("serial link: expected serial:/dev/ttyX:BAUD".into());
                }
                Ok(LinkSpec::Serial { path: path.into(), baud })
            }
            "udpin" => Ok(LinkSpec::UdpIn(addr(rest)?)),
            "udpout" => Ok(LinkSpec::UdpOut(addr(rest)?)),
            "tcpout" => Ok(LinkSpec::TcpOut(addr(rest)?)),
            other => Err(format!("--link kind {other:?}: expected serial, udpin, udpout or tcpout")),
        }
    }
}

impl std::fmt::Display for LinkSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LinkSpec::Serial { path, baud } => write!(f, "serial:{path}:{baud}"),
            LinkSpec::UdpIn(a) => write!(f, "udpin:{a}"),
            LinkSpec::UdpOut(a) => write!(f, "udpout:{a}"),
            LinkSpec::TcpOut(a) => write!(f, "tcpout:{a}"),
        }
    }
}

enum Inner {
    Serial(Box<dyn serialport::SerialPort>),
    Udp(UdpSocket),
    Tcp(TcpStream),
}

/// A transport that reopens itself.
pub struct Link {
    pub spec: LinkSpec,
    inner: Option<Inner>,
    peer: Option<SocketAddr>,
    retry_at: Instant,
    backoff: Duration,
    log: Vec<String>,
    pub reopened: u32,
}

const BACKOFF_MIN: Duration = Duration::from_millis(250);
const BACKOFF_MAX: Duration = Duration::from_secs(5);

impl Link {
    /// Opens now if it can; otherwise keeps trying from `recv`.
    pub fn open(spec: LinkSpec) -> Self {
        let mut l = Self {
            spec,
            inner: None,
            peer: None,
            retry_at: Instant::now(),
            backoff: BACKOFF_MIN,
            log: Vec::new(),
            reopened: 0,
        };
        l.try_open();
        l
    }

    /// Log lines since the last call.
    pub fn take_log(&mut self) -> Vec<String> {
        std::mem::take(&mut self.log)
    }

    pub fn is_open(&self) -> bool {
        self.inner.is_some()
    }

    /// The local address of a UDP or TCP link (tests bind port 0).
    pub fn local_addr(&self) -> Option<SocketAddr> {
        match &self.inner {
            Some(Inner::Udp(s)) => s.local_addr().ok(),
            Some(Inner::Tcp(s)) => s.local_addr().ok(),
            _ => None,
        }
    }

    fn try_open(&mut self) {
        let r: std::io::Result<Inner> = match &self.spec {
            LinkSpec::Serial { path, baud } => serialport::new(path, *baud)
                .timeout(Duration::from_millis(5))
                .open()
                .map(Inner::Serial)
                .map_err(std::io::Error::other),
            LinkSpec::UdpIn(a) => UdpSocket::bind(a).and_then(|s| s.set_nonblocking(true).map(|_| Inner::Udp(s))),
            LinkSpec::UdpOut(a) => {
                let bind = if a.is_ipv4() { SocketAddr::from(([0u8; 4], 0)) } else { SocketAddr::from(([0u16; 8], 0)) };
                self.peer = Some(*a);
                UdpSocket::bind(bind).and_then(|s| s.set_nonblocking(true).map(|_| Inner::Udp(s)))
            }
            // Blocking with short timeouts rather than non-blocking: a frame is then never half written.
            LinkSpec::TcpOut(a) => TcpStream::connect_timeout(a, Duration::from_millis(500)).and_then(|s| {
                s.set_read_timeout(Some(Duration::from_millis(1)))?;
                s.set_write_timeout(Some(Duration::from_millis(200)))?;
                s.set_nodelay(true)?;
                Ok(Inner::Tcp(s))
            }),
        };
        match r {
            Ok(i) => {
                self.inner = Some(i);
                self.backoff = BACKOFF_MIN;
                self.log.push(format!("link {} open", self.spec));
            }
            Err(e) => {
                self.log.push(format!("link {}: {e}; retrying in {:.1} s", self.spec, self.backoff.as_secs_f64()));
                self.retry_at = Instant::now() + self.backoff;
                self.backoff = (self.backoff * 2).min(BACKOFF_MAX);
            }
        }
    }

    fn fail(&mut self, what: &str, e: std::io::Error) {
        self.log.push(format!("link {}: {what}: {e}; reopening", self.spec));
        self.inner = None;
        self.reopened += 1;
        self.retry_at = Instant::now() + self.backoff;
        self.backoff = (self.backoff * 2).min(BACKOFF_MAX);
    }

    /// Bytes available now (a serial port or TCP waits a few milliseconds at most; UDP never). On
    /// `udpin` the link follows whoever spoke last (a restarted peer on a new port is answered).
    pub fn recv(&mut self) -> Vec<u8> {
        let mut out = Vec::new();
        for d in self.recv_datagrams() {
            if let Some(from) = d.from
                && matches!(self.spec, LinkSpec::UdpIn(_))
                && self.peer != Some(from)
            {
                self.set_peer(from);
            }
            out.extend_from_slice(&d.bytes);
        }
        out
    }

    /// Answers `peer` from now on (`udpin`).
    pub fn set_peer(&mut self, peer: SocketAddr) {
        self.peer = Some(peer);
        self.log.push(format!("link {}: peer {peer}", self.spec));
    }

    /// What arrived, each UDP datagram with its sender (a stream link's bytes come as one piece with
    /// no sender). Unlike [`Link::recv`] this never changes whom `udpin` answers.
    pub fn recv_datagrams(&mut self) -> Vec<Datagram> {
        if self.inner.is_none() {
            if Instant::now() >= self.retry_at {
                self.try_open();
            }
            return Vec::new();
        }
        let mut out = Vec::new();
        let mut stream = Vec::new();
        let mut buf = [0u8; 4096];
        loop {
            let r = match self.inner.as_mut() {
                Some(Inner::Serial(p)) => p.read(&mut buf).map(|n| (n, None)),
                Some(Inner::Udp(s)) => s.recv_from(&mut buf).map(|(n, from)| (n, Some(from))),
                Some(Inner::Tcp(s)) => match s.read(&mut buf) {
                    Ok(0) => Err(std::io::Error::new(std::io::ErrorKind::UnexpectedEof, "peer closed")),
                    r => r.map(|n| (n, None)),
                },
                None => break,
            };
            match r {
                Ok((n, Some(from))) => out.push(Datagram { from: Some(from), bytes: buf[..n].to_vec() }),
                Ok((n, None)) => {
                    stream.extend_from_slice(&buf[..n]);
                    if matches!(self.inner, Some(Inner::Serial(_))) && n < buf.len() {
                        break;
                    }
                }
                Err(e) => match read_error(e.kind()) {
                    ReadError::Retry => {}
                    ReadError::Nothing => break,
                    ReadError::Failed => {
                        self.fail("read", e);
                        break;
                    }
                },
            }
        }
        if !stream.is_empty() {
            out.push(Datagram { from: None, bytes: stream });
        }
        out
    }

    /// Sends one frame (dropped while closed, or on udpin before any peer spoke).
    pub fn send(&mut self, bytes: &[u8]) {
        let r = match self.inner.as_mut() {
            Some(Inner::Serial(p)) => p.write_all(bytes),
            Some(Inner::Udp(s)) => match self.peer {
                Some(to) => s.send_to(bytes, to).map(|_| ()),
                None => Ok(()),
            },
            Some(Inner::Tcp(s)) => s.write_all(bytes),
            None => Ok(()),
        };
        match r {
            Ok(()) => {}
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock
                        | std::io::ErrorKind::ConnectionRefused
                        | std::io::ErrorKind::Interrupted
                ) => {}
            Err(e) => self.fail("write", e),
        }
    }
}
