//! The link to the flight controller as the companion's [`Port`]. On `udpin` anyone can send to our
//! port; the link locks to the peer whose frames decode (and, with a key, verify) as a flight
//! controller's HEARTBEAT, answers only it and ignores every other sender, so a stray ground station,
//! a scanner or an attacker's packets neither reach the companion nor change whom it answers. A locked
//! FC silent for 3 s may be replaced by one that speaks as an FC (a restarted SITL on a new port).

use crate::codec::{Decoder, Signing};
use crate::companion::{Companion, Event};
use crate::link::{Link, LinkSpec};
use crate::runner::Port;
use mavlink::dialects::common::{MavAutopilot, MavMessage, MavType};
use std::collections::BTreeSet;
use std::net::SocketAddr;
use talus_data::Micros;

/// How long a locked FC may be silent before another may take its place.
const RELOCK_AFTER_US: u64 = 3_000_000;

/// The FC's link, locked to the FC on `udpin`.
pub struct FcLink {
    link: Link,
    signing: Option<Signing>,
    locked: Option<(SocketAddr, Micros)>,
    ignored_senders: BTreeSet<SocketAddr>,
    /// Datagrams dropped because they did not come from the FC.
    pub ignored: u64,
    log: Vec<String>,
}

impl FcLink {
    pub fn new(link: Link, signing: Option<Signing>) -> Self {
        Self { link, signing, locked: None, ignored_senders: BTreeSet::new(), ignored: 0, log: Vec::new() }
    }

    /// The peer the link is locked to.
    pub fn fc(&self) -> Option<SocketAddr> {
        self.locked.map(|l| l.0)
    }

    /// Whether `bytes` hold a flight controller's HEARTBEAT (an autopilot, not a ground station or
    /// another companion) that decodes, and verifies with our key.
    fn speaks_as_fc(&self, bytes: &[u8]) -> bool {
        Decoder::new(self.signing.clone()).push(bytes).iter().any(|f| match &f.msg {
            MavMessage::HEARTBEAT(h) => {
                h.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID
                    && !matches!(h.mavtype, MavType::MAV_TYPE_GCS | MavType::MAV_TYPE_ONBOARD_CONTROLLER)
            }
            _ => false,
        })
    }
}

impl Port for FcLink {
    fn recv(&mut self, now: Micros) -> Vec<u8> {
        let udpin = matches!(self.link.spec, LinkSpec::UdpIn(_));
        let mut out = Vec::new();
        for d in self.link.recv_datagrams() {
            let Some(from) = d.from.filter(|_| udpin) else {
                out.extend_from_slice(&d.bytes);
                continue;
            };
            if self.locked.is_some_and(|(a, _)| a == from) {
                self.locked = Some((from, now));
                out.extend_from_slice(&d.bytes);
                continue;
            }
            let free = self.locked.is_none_or(|(_, t)| now.us_since(t) > RELOCK_AFTER_US);
            if free && self.speaks_as_fc(&d.bytes) {
                self.log.push(format!("link {}: flight controller at {from}", self.link.spec));
                self.link.set_peer(from);
                self.locked = Some((from, now));
                self.ignored_senders.remove(&from);
                out.extend_from_slice(&d.bytes);
            } else {
                self.ignored += 1;
                if self.ignored_senders.insert(from) {
                    self.log.push(format!("link {}: ignoring {from}: not the flight controller", self.link.spec));
                }
            }
        }
        out
    }

    fn send(&mut self, _now: Micros, frame: &[u8]) {
        self.link.send(frame);
    }

    fn take_log(&mut self) -> Vec<String> {
        let mut l = std::mem::take(&mut self.log);
        l.extend(self.link.take_log());
        l
    }

    fn after_tick(&mut self, _now: Micros, _companion: &Companion, _events: &[Event]) {}
}
