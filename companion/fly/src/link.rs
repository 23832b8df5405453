//! Byte transports to the flight controller: a serial port (through `serialport`), UDP listening
//! (`udpin`: answers whoever spoke last, so a restarted peer is followed) or sending (`udpout`), and
//! TCP client (`tcpout`). A transport that fails (a serial device unplugged, a TCP peer gone) is closed
//! and reopened with back-off, forever; the companion above never sees anything but bytes.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs, UdpSocket};
use std::time::{Duration, Instant};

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

    /// Bytes available now (a serial port or TCP waits a few milliseconds at most; UDP never).
    pub fn recv(&mut self) -> Vec<u8> {
        if self.inner.is_none() {
            if Instant::now() >= self.retry_at {
                self.try_open();
            }
            return Vec::new();
        }
        let mut out = Vec::new();
        let mut buf = [0u8; 4096];
        loop {
            let r = match self.inner.as_mut() {
                Some(Inner::Serial(p)) => match p.read(&mut buf) {
                    Err(e) if e.kind() == std::io::ErrorKind::TimedOut => return out,
                    r => r,
                },
                Some(Inner::Udp(s)) => match s.recv_from(&mut buf) {
                    Ok((n, from)) => {
                        // udpin follows whoever spoke last: a restarted peer (new port) is answered.
                        if matches!(self.spec, LinkSpec::UdpIn(_)) && self.peer != Some(from) {
                            self.peer = Some(from);
                            self.log.push(format!("link {}: peer {from}", self.spec));
                        }
                        Ok(n)
                    }
                    Err(e) => Err(e),
                },
                Some(Inner::Tcp(s)) => match s.read(&mut buf) {
                    Ok(0) => Err(std::io::Error::new(std::io::ErrorKind::UnexpectedEof, "peer closed")),
                    Err(e) if e.kind() == std::io::ErrorKind::TimedOut => return out,
                    r => r,
                },
                None => return out,
            };
            match r {
                Ok(n) => {
                    out.extend_from_slice(&buf[..n]);
                    if matches!(self.inner, Some(Inner::Serial(_))) && n < buf.len() {
                        return out;
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => return out,
                // A UDP peer that went away makes Linux report ECONNREFUSED on the next read: not fatal.
                Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => return out,
                Err(e) => {
                    self.fail("read", e);
                    return out;
                }
            }
        }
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
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::ConnectionRefused) => {}
            Err(e) => self.fail("write", e),
        }
    }
}
