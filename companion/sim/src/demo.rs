//! `talus demo`: a whole survey in one command. The simulated FC and the companion run as two peers
//! over loopback UDP in (scaled) real time, the camera renders from the simulator's true pose, and
//! the per-heap results are set against the exact volumes. QGroundControl on the same machine
//! (listening on UDP 14550) shows the vehicle and the companion's telemetry while it runs.

use crate::camera::sitl_camera;
use crate::camera::{PoseSource, SimSource};
use crate::fc::TruthTrack;
use crate::scenario;
use crate::scene::EPOCH_US;
use crate::server::{self, ServerOptions};
use anyhow::{Context, Result};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;
use talus_fly::clock::{Clock, WallClock};
use talus_fly::guidance::Report;
use talus_fly::link::{Link, LinkSpec};
use talus_fly::params::Params;
use talus_fly::run::{self, FlyOptions, Frames, StopAfter};
use talus_fly::vehicle::Autopilot;

pub struct DemoOptions {
    pub kind: Autopilot,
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
    let clock: Arc<dyn Clock> = Arc::new(WallClock::starting_at(EPOCH_US, o.speed));
    let stop = Arc::new(AtomicBool::new(false));
    let truth = Arc::new(Mutex::new(TruthTrack::default()));
    let (tx, rx) = std::sync::mpsc::channel();
    let mut params = Params::default();
    for (k, v) in &s.params {
        params.set(k, *v).map_err(anyhow::Error::msg)?;
    }
    let so = ServerOptions {
        kind: o.kind,
        companion: LinkSpec::UdpIn("127.0.0.1:0".parse()?),
        gcs: o.gcs,
        scene: s.scene.clone(),
        start_ned_m: s.start_ned_m,
        takeoff_alt_m: f64::from(params.get("TAL_HEIGHT_M")) + 0.3,
        wind: s.wind,
        clock: clock.clone(),
        stop: stop.clone(),
        truth: truth.clone(),
        bound: Some(tx),
        signing: None,
    };
    let server = std::thread::spawn(move || server::serve(so));
    let addr = rx.recv_timeout(std::time::Duration::from_secs(5)).context("the simulated FC did not start")?;
    let n = s.scene.heaps.len() - s.skip.len();
    let t_wall = Instant::now();
    let mut source = SimSource::new(s.scene.clone(), sitl_camera(), PoseSource::Shared(truth));
    source.growth_m3_per_h = s.growth_m3_per_h;
    let mut opts = FlyOptions::new(LinkSpec::UdpOut(addr).to_string(), Frames::Camera(Box::new(source)), clock);
    opts.site = o.site.clone();
    opts.record = o.record.clone();
    opts.material = Some("gravel".into());
    opts.params = params;
    opts.duration_us = Some((s.max_time_s * 1e6) as u64);
    opts.stop = stop.clone();
    opts.quiet = o.quiet;
    // Monitoring reports about once a second: stop after the scenario's monitoring time.
    opts.stop_after_reports = Some(if s.monitor_s > 0.0 {
        StopAfter { reports: n + s.monitor_s as usize, linger_s: 0.5 }
    } else {
        StopAfter { reports: n, linger_s: 2.0 }
    });
    let mut link = talus_fly::fc_link::FcLink::new(Link::open(LinkSpec::UdpOut(addr)), None);
    let flown = run::fly(opts, &mut link);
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
            let ned = crate::camera::world_to_ned([h.centre_m[0], h.centre_m[1], 0.0]);
            // The last report (monitoring re-measures; otherwise there is one).
            let report = flown
                .reports
                .iter()
                .rfind(|r| r.ned_m.is_some_and(|p| (p[0] - ned[0]).hypot(p[1] - ned[1]) < 1.5))
                .cloned();
            let truth_m3 = match (&report, h.id == s.scene.heaps[0].id) {
                (Some(r), true) => s.volume_at(r.at.0),
                _ => h.shape.volume_m3(),
            };
            DemoRow { id: h.id, truth_m3, report }
        })
        .collect();
    Ok(DemoResult { rows, reports: flown.reports, log, wall_s: t_wall.elapsed().as_secs_f64() })
}

impl DemoResult {
    /// The result as `talus demo` prints it: each heap against its truth, the worst error, and how
    /// many heaps went unreported (the caller fails on those).
    pub fn table(&self, growth_m3_per_h: Option<f64>) -> (String, usize) {
        use std::fmt::Write as _;
        let mut s = String::new();
        let _ =
            writeln!(s, "\n{:>6} {:>10} {:>12} {:>9} {:>10}", "heap", "truth m3", "measured m3", "error %", "sigma m3");
        let mut worst = 0.0f64;
        let mut missing = 0;
        for row in &self.rows {
            let Some(rep) = &row.report else {
                missing += 1;
                let _ = writeln!(s, "{:>6} {:>10.3} {:>12} {:>9} {:>10}", row.id, row.truth_m3, "-", "-", "-");
                continue;
            };
            let e = (rep.volume_m3 - row.truth_m3) / row.truth_m3;
            worst = worst.max(e.abs());
            let _ = writeln!(
                s,
                "{:>6} {:>10.3} {:>12.3} {:>+9.2} {:>10.3}",
                row.id,
                row.truth_m3,
                rep.volume_m3,
                100.0 * e,
                rep.sigma_m3
            );
            if let (Some(q), Some(qs)) = (rep.rate_m3_per_h, rep.rate_sigma_m3_per_h) {
                let n = self.reports.iter().filter(|x| x.heap == rep.heap).count();
                let truth = growth_m3_per_h
                    .map_or_else(String::new, |t| format!(" (truth {t:+.2}, {:+.2} %)", 100.0 * (q - t) / t));
                let _ = writeln!(s, "{:>6} monitored: {n} measurements, change rate {q:+.2} +-{qs:.2} m3/h{truth}", "");
            }
        }
        let _ = writeln!(
            s,
            "{} report(s), worst error {:.2} % (seed paper: 4.5 % mean, 9-29 s per estimate); {:.1} s wall",
            self.reports.len(),
            100.0 * worst,
            self.wall_s
        );
        (s, missing)
    }
}

/// `talus demo`: flies the survey, printing the flight as it goes, then the table; fails when a heap
/// went unreported.
pub fn fly_and_print(o: DemoOptions, out: &mut dyn std::io::Write) -> Result<()> {
    let growth = scenario::scenario(&o.scenario, o.kind).and_then(|s| s.growth_m3_per_h);
    writeln!(
        out,
        "Survey demo: simulated {} flight controller + simulated 424x240 stereo camera + the Talus companion,",
        o.kind.name()
    )?;
    writeln!(out, "over loopback UDP at {}x real time; scenario {}. The flight:", o.speed, o.scenario)?;
    let (record, site) = (o.record.clone(), o.site.clone());
    let r = run(o)?;
    let (table, missing) = r.table(growth);
    write!(out, "{table}")?;
    if let Some(d) = record {
        writeln!(out, "recorded: {} (replay: cargo xtask replay {})", d.display(), d.display())?;
    }
    if let Some(p) = site {
        let shown = talus_measure::site::store_shown(&p);
        writeln!(out, "site log: {shown} (talus history {shown})")?;
    }
    if missing > 0 {
        anyhow::bail!("{missing} heap(s) not reported");
    }
    Ok(())
}
