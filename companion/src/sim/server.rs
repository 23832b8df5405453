//! The simulated FC as a network peer, in (scaled) real time: the companion's UDP port, a ground
//! station port (QGroundControl listens on UDP 14550) that sees the vehicle and everything the
//! companion sends, and the scripted operator. `talus demo` and `talus sim-fc` run it.

use super::fc::{Kind, SimFc, SimFcConfig, Truth, Wind};
use crate::fly::run::{Clock, TICK_US};
use crate::scene::Scene;
use anyhow::Result;
use mavlink::dialects::common::MavCmd;
use std::net::{SocketAddr, UdpSocket};

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

/// When the scripted operator acts, seconds after start: arm, take off, steering mode, start survey.
/// PX4 needs the companion's setpoints streaming before OFFBOARD, so the survey starts first there.
pub fn operator_times(kind: Kind) -> (f64, f64, f64, f64) {
    match kind {
        Kind::ArduPilot => (0.5, 0.6, 5.5, 6.0),
        Kind::Px4 => (0.5, 0.6, 6.5, 5.5),
    }
}

pub struct ServerOptions {
    pub kind: Kind,
    /// The companion's side: `udpin:` (we answer whoever spoke last) or `serial:` (a UART, or one end
    /// of a pty pair in tests).
    pub companion: crate::fly::link::LinkSpec,
    pub gcs: Option<SocketAddr>,
    pub scene: Scene,
    pub start_ned_m: [f64; 2],
    pub takeoff_alt_m: f64,
    pub wind: Option<Wind>,
    pub clock: Clock,
    pub stop: Arc<AtomicBool>,
    pub truth: Arc<Mutex<Truth>>,
    /// The port actually bound is sent here once listening.
    pub bound: Option<std::sync::mpsc::Sender<SocketAddr>>,
    pub signing: Option<crate::fly::codec::Signing>,
}

/// Runs until `stop`; returns the FC's log.
pub fn serve(o: ServerOptions) -> Result<Vec<String>> {
    let mut link = crate::fly::link::Link::open(o.companion.clone());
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
    let t0 = o.clock.now_us().div_ceil(TICK_US) * TICK_US;
    fc.place(t0, [o.start_ned_m[0], o.start_ned_m[1], 0.0]);
    let (t_arm, t_takeoff, t_mode, t_start) = operator_times(o.kind);
    let at = |s: f64| t0 + (s * 1e6) as u64;
    let mut t = t0;
    let mut buf = [0u8; 2048];
    let mut retry_mode = 0u64;
    while !o.stop.load(Ordering::Relaxed) {
        o.clock.sleep_until(t);
        let mut to_comp: Vec<Vec<u8>> = Vec::new();
        let mut to_gcs: Vec<Vec<u8>> = Vec::new();
        if t == at(t_arm) {
            fc.arm(t);
        }
        if t == at(t_takeoff) {
            fc.take_off(t, o.takeoff_alt_m);
        }
        if t == at(t_mode) {
            fc.set_mode(t, o.kind.steering_mode());
        }
        if t == at(t_start) {
            to_comp.push(fc.gcs_command(t, MavCmd::MAV_CMD_USER_1, 1, 191));
        }
        // A watchful operator restores the steering mode after a failsafe.
        if t > at(t_mode.max(t_start)) + 1_000_000 && !fc.in_steering_mode() && t >= retry_mode {
            retry_mode = t + 2_000_000;
            fc.set_mode(t, o.kind.steering_mode());
        }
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
            *tr = fc.truth;
        }
        t += TICK_US;
    }
    Ok(fc.log)
}
