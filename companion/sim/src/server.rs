//! The simulated FC as a network peer, in (scaled) real time: the companion's UDP port, a ground
//! station port (QGroundControl listens on UDP 14550) that sees the vehicle and everything the
//! companion sends, and the scripted operator. `talus demo` and `talus sim-fc` run it.

use crate::fc::{SimFc, SimFcConfig, TruthTrack, Wind};
use crate::operator::Operator;
use crate::scene::Scene;
use anyhow::Result;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use talus_data::Micros;
use talus_fly::clock::{Clock, TICK_US};
use talus_fly::link::{Link, LinkSpec};
use talus_fly::vehicle::Autopilot;

pub struct ServerOptions {
    pub kind: Autopilot,
    /// The companion's side: `udpin:` (we answer whoever spoke last) or `serial:` (a UART, or one end
    /// of a pty pair in tests).
    pub companion: LinkSpec,
    pub gcs: Option<SocketAddr>,
    pub scene: Scene,
    pub start_ned_m: [f64; 2],
    pub takeoff_alt_m: f64,
    pub wind: Option<Wind>,
    pub clock: Arc<dyn Clock>,
    pub stop: Arc<AtomicBool>,
    pub truth: Arc<Mutex<TruthTrack>>,
    /// The port actually bound is sent here once listening.
    pub bound: Option<std::sync::mpsc::Sender<SocketAddr>>,
    pub signing: Option<talus_fly::codec::Signing>,
}

/// Runs until `stop`; returns the FC's log.
pub fn serve(o: ServerOptions) -> Result<Vec<String>> {
    let mut link = Link::open(o.companion.clone());
    if !link.is_open() {
        anyhow::bail!("{}: {}", o.companion, link.take_log().join("; "));
    }
    if let (Some(tx), Some(a)) = (&o.bound, link.local_addr()) {
        let _ = tx.send(a);
    }
    let gcs = match o.gcs {
        Some(_) => {
            let s = UdpSocket::bind("0.0.0.0:0")?;
            s.set_nonblocking(true)?;
            Some(s)
        }
        None => None,
    };
    let scene = o.scene.clone();
    let surface = Box::new(move |n: f64, e: f64| {
        let w = super::camera::ned_to_world([n, e, 0.0]);
        scene.surface_height_m(w[0], w[1])
    });
    let mut cfg = SimFcConfig::new(o.kind);
    cfg.wind = o.wind;
    cfg.signing = o.signing.clone();
    let mut fc = SimFc::new(cfg, surface);
    let t0 = o.clock.now().0.div_ceil(TICK_US) * TICK_US;
    fc.place(t0, [o.start_ned_m[0], o.start_ned_m[1], 0.0]);
    let mut operator = Operator::new(o.kind, t0, o.takeoff_alt_m, None, None);
    let mut t = t0;
    let mut buf = [0u8; 2048];
    while !o.stop.load(Ordering::Relaxed) {
        o.clock.sleep_until(Micros(t));
        let mut to_comp: Vec<Vec<u8>> = operator.act(t, &mut fc);
        let mut to_gcs: Vec<Vec<u8>> = Vec::new();
        let bytes = link.recv();
        if !bytes.is_empty() {
            to_gcs.push(bytes.clone());
            to_comp.extend(fc.on_bytes(t, &bytes));
        }
        if let Some(g) = &gcs {
            while let Ok((n, _)) = g.recv_from(&mut buf) {
                // The ground station talks to both: the FC answers what is its own, the rest goes on.
                to_gcs.extend(fc.on_bytes(t, &buf[..n]));
                to_comp.push(buf[..n].to_vec());
            }
        }
        fc.step(t);
        for p in fc.poll(t) {
            to_gcs.push(p.clone());
            to_comp.push(p);
        }
        for b in &to_comp {
            link.send(b);
        }
        if let (Some(g), Some(addr)) = (&gcs, o.gcs) {
            for b in &to_gcs {
                let _ = g.send_to(b, addr);
            }
        }
        if let Ok(mut tr) = o.truth.lock() {
            tr.record(t, fc.truth);
        }
        t += TICK_US;
    }
    Ok(fc.log)
}

impl ServerOptions {
    /// The simulated FC of a SITL scenario (its scene, start and wind) as a peer on `companion`.
    pub fn for_scenario(
        s: &crate::scenario::Scenario,
        companion: LinkSpec,
        gcs: Option<SocketAddr>,
        clock: Arc<dyn Clock>,
        stop: Arc<AtomicBool>,
        signing: Option<talus_fly::codec::Signing>,
    ) -> Self {
        ServerOptions {
            kind: s.kind,
            companion,
            gcs,
            scene: s.scene.clone(),
            start_ned_m: s.start_ned_m,
            takeoff_alt_m: 6.3,
            wind: s.wind,
            clock,
            stop,
            truth: Arc::new(Mutex::new(TruthTrack::default())),
            bound: None,
            signing,
        }
    }
}
