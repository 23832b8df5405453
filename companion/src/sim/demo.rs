//! `talus demo`: a whole survey in one command. The simulated FC and the companion run as two peers
//! over loopback UDP in (scaled) real time, the camera renders from the simulator's true pose, and
//! the per-heap results are set against the exact volumes. QGroundControl on the same machine
//! (listening on UDP 14550) shows the vehicle and the companion's telemetry while it runs.

use super::fc::{Kind, Truth};
use super::scenario::{self, EPOCH_US, sitl_camera};
use super::server::{self, ServerOptions};
use crate::fly::guidance::Report;
use crate::fly::link::LinkSpec;
use crate::fly::params::Params;
use crate::fly::run::{self, Clock, FlyOptions, PoseSource, Source};
use anyhow::{Context, Result};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

pub struct DemoOptions {
    pub kind: Kind,
    pub scenario: String,
    /// Simulated seconds per wall second.
    pub speed: f64,
    pub gcs: Option<SocketAddr>,
    pub record: Option<PathBuf>,
    /// Site log for the reports (`talus history`).
    pub site: Option<PathBuf>,
    pub quiet: bool,
}

/// A heap of the demo: its id, exact volume and the report that matched it (if any).
pub struct DemoRow {
    pub id: u16,
    pub truth_m3: f64,
    pub report: Option<Report>,
}

pub struct DemoResult {
    pub rows: Vec<DemoRow>,
    pub reports: Vec<Report>,
    pub log: Vec<String>,
    pub wall_s: f64,
}

pub fn run(o: DemoOptions) -> Result<DemoResult> {
    let s = scenario::scenario(&o.scenario, o.kind).context("unknown scenario")?;
    let clock = Clock { start: Instant::now(), t0_us: EPOCH_US, speed: o.speed };
    let stop = Arc::new(AtomicBool::new(false));
    let truth = Arc::new(Mutex::new(Truth::default()));
    let (tx, rx) = std::sync::mpsc::channel();
    let mut params = Params::default();
    for (k, v) in &s.params {
        params.set(k, *v).map_err(anyhow::Error::msg)?;
    }
    let so = ServerOptions {
        kind: o.kind,
        companion: crate::fly::link::LinkSpec::UdpIn("127.0.0.1:0".parse()?),
        gcs: o.gcs,
        scene: s.scene.clone(),
        start_ned_m: s.start_ned_m,
        takeoff_alt_m: f64::from(params.get("TAL_HEIGHT_M")) + 0.3,
        wind: s.wind,
        clock,
        stop: stop.clone(),
        truth: truth.clone(),
        bound: Some(tx),
        signing: None,
    };
    let server = std::thread::spawn(move || server::serve(so));
    let addr = rx.recv_timeout(std::time::Duration::from_secs(5)).context("the simulated FC did not start")?;
    let n = s.scene.heaps.len() - s.skip.len();
    let t_wall = Instant::now();
    let flown = run::fly(FlyOptions {
        link: LinkSpec::UdpOut(addr),
        site: o.site.clone(),
        source: Source::Sim {
            scene: Box::new(s.scene.clone()),
            camera: sitl_camera(),
            pose: PoseSource::Shared(truth),
            growth_m3_per_h: s.growth_m3_per_h,
        },
        config_path: None,
        record: o.record.clone(),
        signing: None,
        material: Some("gravel".into()),
        params,
        system_id: 1,
        log_json: false,
        clock,
        duration_s: Some(s.max_time_s),
        stop: stop.clone(),
        quiet: o.quiet,
        // Monitoring reports about once a second: stop after the scenario's monitoring time.
        stop_after_reports: Some(if s.monitor_s > 0.0 { (n + s.monitor_s as usize, 0.5) } else { (n, 2.0) }),
    });
    stop.store(true, Ordering::Relaxed);
    let fc_log = server.join().map_err(|_| anyhow::anyhow!("the simulated FC thread panicked"))??;
    let flown = flown?;
    let mut log = flown.log;
    log.extend(fc_log);
    let rows = s
        .scene
        .heaps
        .iter()
        .map(|h| {
            let ned = super::camera::world_to_ned([h.centre_m[0], h.centre_m[1], 0.0]);
            // The last report (monitoring re-measures; otherwise there is one).
            let report = flown
                .reports
                .iter()
                .rfind(|r| r.ned_m.is_some_and(|p| (p[0] - ned[0]).hypot(p[1] - ned[1]) < 1.5))
                .cloned();
            let truth_m3 = match (&report, h.id == s.scene.heaps[0].id) {
                (Some(r), true) => s.volume_at(r.at_us),
                _ => h.shape.volume_m3(),
            };
            DemoRow { id: h.id, truth_m3, report }
        })
        .collect();
    Ok(DemoResult { rows, reports: flown.reports, log, wall_s: t_wall.elapsed().as_secs_f64() })
}
