//! A whole flight through the [`Runner`]: `talus fly` on a real link in real time, and the same loop
//! for every other run (demo, HIL rig, SITL scenarios in simulated time, replays). The clock paces the
//! ticks; the loop ends on the stop flag, the time limit, a number of reports, or when the port says
//! its side is done. Reports go to the site log when one is given, parameters set from the ground
//! station back into the config file.

use crate::clock::TICK_US;
use crate::codec::{Signing, SigningState};
use crate::companion::{Companion, CompanionConfig, Event};
use crate::guidance::Report;
use crate::params::{DEFS, Params};
use crate::record::{FlightMeta, Recorder};
use crate::runner::{FrameFeed, InlineFeed, Port, Runner, ThreadedFeed};
use crate::vehicle::Vehicle;
use anyhow::Result;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, mpsc};
use talus_core::MeasureConfig;
use talus_data::source::{Clock, DepthSource};
use talus_data::{CameraJson, Micros};
use talus_measure::site::identity::Hover;

/// Where frames come from.
pub enum Frames {
    /// A camera in real time, on its own thread.
    Camera(Box<dyn DepthSource>),
    /// A source captured in step with simulated time.
    InStep(Box<dyn DepthSource>),
    /// Any other feed (a replay's recorded frames), with the camera it shows.
    Feed { feed: Box<dyn FrameFeed>, camera: CameraJson, rate_hz: f64, label: String },
}

pub struct FlyOptions {
    /// What to call the link in the log and the recording.
    pub link_label: String,
    /// Append every report to this site log (`talus history`).
    pub site: Option<PathBuf>,
    /// Where hovers a site store did not take wait (default: [`default_spool`]).
    pub site_spool: Option<PathBuf>,
    pub frames: Frames,
    /// Parameters set from the ground station are saved back here.
    pub config_path: Option<PathBuf>,
    pub record: Option<PathBuf>,
    pub signing: Option<Signing>,
    pub material: Option<String>,
    pub params: Params,
    pub system_id: u8,
    pub log_json: bool,
    pub clock: Arc<dyn Clock>,
    /// Stop after this much time (on the clock).
    pub duration_us: Option<u64>,
    pub stop: Arc<AtomicBool>,
    /// Keep the log off stderr (it is still returned).
    pub quiet: bool,
    /// Stop this long (seconds) after this many reports (demos and tests).
    pub stop_after_reports: Option<StopAfter>,
    /// Bench dry run: setpoints are computed, gated and logged, never sent.
    pub dry_run: bool,
    /// Signing's memory from before (a replay passes the recorded one).
    pub signing_state: Option<SigningState>,
    /// Where signing's memory is kept across restarts: read at the start when `signing_state` is not
    /// given, written every 10 s and at the end.
    pub signing_state_file: Option<PathBuf>,
    /// Heaps from this detector (gated by `TAL_MIN_SCORE`) instead of the weight-free segmenter.
    pub detector: Option<Box<dyn talus_measure::detect::Detector + Send>>,
}

/// Stop once `reports` reports came, `linger_s` seconds after the last of them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StopAfter {
    pub reports: usize,
    pub linger_s: f64,
}

impl FlyOptions {
    /// The options of a flight with defaults for everything but what it flies with.
    pub fn new(link_label: String, frames: Frames, clock: Arc<dyn Clock>) -> Self {
        Self {
            link_label,
            site: None,
            site_spool: None,
            frames,
            config_path: None,
            record: None,
            signing: None,
            material: None,
            params: Params::default(),
            system_id: 1,
            log_json: false,
            clock,
            duration_us: None,
            stop: Arc::new(AtomicBool::new(false)),
            quiet: true,
            stop_after_reports: None,
            dry_run: false,
            signing_state: None,
            signing_state_file: None,
            detector: None,
        }
    }
}

impl FlyOptions {
    /// A real flight (`talus fly`) with checked settings: real time, the settings' link label,
    /// parameters, signing, material, system id, site log and config file.
    pub fn from_settings(s: crate::config::Settings, frames: Frames) -> Self {
        let mut o = FlyOptions::new(s.link.to_string(), frames, Arc::new(crate::clock::WallClock::unix()));
        o.site = s.site;
        o.site_spool = s.site_spool;
        o.config_path = s.config_path;
        o.signing = s.signing;
        o.signing_state_file = s.signing_state_file;
        o.material = s.material;
        o.params = s.params;
        o.system_id = s.system_id;
        o
    }
}

/// What a flight produced.
pub struct FlySummary {
    pub reports: Vec<Report>,
    pub log: Vec<String>,
    /// What the companion knew of the FC at the end.
    pub vehicle: Vehicle,
    /// Setpoints the gate let through (sent, or in a dry run only logged).
    pub setpoints: usize,
    /// The last tick processed.
    pub last_tick: Micros,
}

fn emit(json: bool, quiet: bool, line: &str, log: &mut Vec<String>) {
    if !quiet {
        if json {
            eprintln!("{}", serde_json::json!({ "msg": line }));
        } else {
            eprintln!("{line}");
        }
    }
    log.push(line.to_string());
}

/// One in-flight report as a hover to file: this flight's local frame, no view (nothing is closed
/// from the air: the heap in view is the one being measured).
fn report_hover(flight: &str, r: &Report) -> Result<talus_measure::site::identity::Hover> {
    use talus_measure::site::identity::{Details, Sighting};
    let Some(local_m) = r.ned_m else { anyhow::bail!("heap {} has no local position; not filed", r.heap) };
    let hover = Hover {
        t_us: r.at.0,
        flight: flight.to_string(),
        source: "talus fly".into(),
        sightings: vec![Sighting {
            kind: r.kind,
            volume_m3: r.volume_m3,
            sigma_m3: r.sigma_m3,
            footprint_m2: r.footprint_m2,
            max_height_m: r.max_height_m,
            local_m,
            details: Details {
                material: Some(r.material.clone()).filter(|m| !m.is_empty()),
                mass_t: r.mass_t,
                mass_sigma_t: r.mass_sigma_t,
                outline_local_m: Vec::new(),
            },
        }],
        view_local_m: Vec::new(),
    };
    Ok(hover)
}

/// Where in-flight reports are filed. A local log is appended within the tick (one fsync'd write); a
/// PostgreSQL store is written by a thread of its own, so a slow or unreachable database never stalls
/// the tick loop and its setpoints: its failures come back on a later tick. A hover the store does not
/// take is kept on board in a spool (see `talus_measure::site::spool`) and filed, in order, as soon as
/// the store answers again: before the next hover, or by `talus site flush` after the flight.
enum Filer {
    Off,
    Local(PathBuf),
    Remote {
        shown: String,
        spool: PathBuf,
        tx: Option<mpsc::Sender<(u32, Hover)>>,
        failed: mpsc::Receiver<Unfiled>,
        thread: Option<std::thread::JoinHandle<()>>,
    },
}

/// Where a store's unfiled hovers wait by default: the working directory, one spool a store and site
/// (`talus-site-spool-NAME-TAG.jsonl`, TAG a digest of the store's address without its password, so
/// two databases with one site name never share a spool).
pub fn default_spool(site: &Path) -> PathBuf {
    use talus_measure::site::{store_name, store_tag};
    let name = store_name(site).unwrap_or_else(|| "site".into());
    let safe: String =
        name.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '-' }).collect();
    PathBuf::from(format!("talus-site-spool-{safe}-{}.jsonl", store_tag(site)))
}

/// A hover the store did not take: which heap (`None`: the spool itself), what to say, and whether it
/// waits in the spool.
struct Unfiled {
    heap: Option<u32>,
    said: String,
    kept: bool,
}

/// What the flight says of a report the store did not take: the log line, and the ground station's.
struct NotFiled {
    log: String,
    statustext: String,
}

impl Filer {
    fn new(site: Option<&Path>, spool: Option<&Path>) -> Filer {
        use talus_measure::site::{file_hover, spool as sp};
        let Some(p) = site else { return Filer::Off };
        if !p.to_str().is_some_and(talus_measure::site::pg::is_url) {
            return Filer::Local(p.to_path_buf());
        }
        let spool = spool.map_or_else(|| default_spool(p), Path::to_path_buf);
        let (tx, rx) = mpsc::channel::<(u32, Hover)>();
        let (ftx, failed) = mpsc::channel();
        let (path, spool_t) = (p.to_path_buf(), spool.clone());
        let thread = std::thread::spawn(move || {
            // A backlog (this flight's, or one an earlier flight left) goes first: identity wants the
            // hovers in the order they were flown. False while the store still does not take it.
            let backlog_filed = |heap: Option<u32>| -> bool {
                if !spool_t.exists() {
                    return true;
                }
                match sp::flush(&spool_t, &path) {
                    Ok(f) => f.kept == 0,
                    Err(e) => {
                        let said = format!("spool {}: {e:#}", spool_t.display());
                        let _ = ftx.send(Unfiled { heap, said, kept: true });
                        false
                    }
                }
            };
            backlog_filed(None);
            for (heap, h) in rx {
                let error = if backlog_filed(Some(heap)) {
                    match file_hover(&path, &h) {
                        Ok(_) => continue,
                        Err(e) => format!("{e:#}"),
                    }
                } else {
                    "the store has not taken the hovers kept before this one".to_string()
                };
                let (said, kept) = match sp::keep(&spool_t, &h) {
                    Ok(()) => (
                        format!(
                            "{error}; heap {heap} kept on board in {} and filed when the store answers (or: talus site flush {} URL)",
                            spool_t.display(),
                            spool_t.display()
                        ),
                        true,
                    ),
                    Err(k) => (format!("{error}; heap {heap} LOST: not kept on board either: {k:#}"), false),
                };
                let _ = ftx.send(Unfiled { heap: Some(heap), said, kept });
            }
        });
        Filer::Remote { shown: talus_measure::site::store_shown(p), spool, tx: Some(tx), failed, thread: Some(thread) }
    }

    /// Files `r` (or queues it); an error now is a local log's, with what to say.
    fn file(&self, flight: &str, r: &Report) -> Option<(u32, String)> {
        let err = |e: anyhow::Error, shown: &str| Some((r.heap, format!("site log {shown}: {e:#}")));
        match self {
            Filer::Off => None,
            Filer::Local(p) => match report_hover(flight, r).and_then(|h| talus_measure::site::file_hover(p, &h)) {
                Ok(_) => None,
                Err(e) => err(e, &p.display().to_string()),
            },
            Filer::Remote { shown, tx, .. } => match report_hover(flight, r) {
                Ok(h) => tx
                    .as_ref()
                    .and_then(|tx| tx.send((r.heap, h)).err())
                    .and_then(|_| err(anyhow::anyhow!("the filing thread stopped"), shown)),
                Err(e) => err(e, shown),
            },
        }
    }

    /// Failures the filing thread reported since the last call.
    fn failures(&self) -> Vec<NotFiled> {
        match self {
            Filer::Remote { shown, failed, .. } => failed
                .try_iter()
                .map(|u| NotFiled {
                    log: format!("site store {shown}: {}", u.said),
                    statustext: match (u.heap, u.kept) {
                        (None, _) => "talus: site spool unreadable".to_string(),
                        (Some(h), true) => format!("talus: heap {h} kept on board, store away"),
                        (Some(h), false) => format!("talus: heap {h} NOT filed, spool failed"),
                    },
                })
                .collect(),
            _ => Vec::new(),
        }
    }

    /// Waits for what is queued to be filed (after the flight), then says what is still on board.
    /// Bounded: the store's connect, statement and lock timeouts end every filing.
    fn finish(&mut self) -> Vec<String> {
        if let Filer::Remote { tx, thread, .. } = self {
            drop(tx.take());
            if let Some(t) = thread.take() {
                let _ = t.join();
            }
        }
        let mut out: Vec<String> = self.failures().into_iter().map(|f| f.log).collect();
        if let Filer::Remote { shown, spool, .. } = self {
            let kept = talus_measure::site::spool::read(spool).map_or(0, |h| h.len());
            if kept > 0 {
                out.push(format!(
                    "site store {shown}: {kept} hover(s) kept on board in {}; file them with: talus site flush {} URL",
                    spool.display(),
                    spool.display()
                ));
            }
        }
        out
    }
}

impl Drop for Filer {
    /// A flight that ended on an error still files what it queued.
    fn drop(&mut self) {
        let _ = self.finish();
    }
}

/// Reads signing's memory (JSON) from `path`.
pub fn load_signing_state(path: &std::path::Path) -> Result<SigningState> {
    let text = std::fs::read_to_string(path)?;
    Ok(serde_json::from_str(&text)?)
}

/// Writes signing's memory to `path` (through a temporary file: a crash never leaves half of it).
pub fn save_signing_state(path: &std::path::Path, s: &SigningState) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, serde_json::to_string(s)? + "\n")?;
    std::fs::rename(&tmp, path)?;
    Ok(())
}

/// Flies until stopped (the stop flag, the time limit, enough reports, or the port finished).
pub fn fly(mut opts: FlyOptions, port: &mut dyn Port) -> Result<FlySummary> {
    let clock = opts.clock.clone();
    let (feed, cam_json, rate_hz, label): (Box<dyn FrameFeed>, _, _, _) = match opts.frames {
        Frames::Camera(s) => {
            let (c, r, l) = (s.camera(), s.rate_hz(), s.label());
            (Box::new(ThreadedFeed::start(s, clock.clone())), c, r, l)
        }
        Frames::InStep(s) => {
            let (c, r, l) = (s.camera(), s.rate_hz(), s.label());
            (Box::new(InlineFeed::new(s, clock.clone())), c, r, l)
        }
        Frames::Feed { feed, camera, rate_hz, label } => (feed, camera, rate_hz, label),
    };
    let k = cam_json.intrinsics().map_err(|e| anyhow::anyhow!("camera: {e}"))?;
    let mut warnings = Vec::new();
    // The depth debias and the sigma follow the noise model: never assumed without a word.
    let n = cam_json.noise();
    let missing: Vec<String> = [
        cam_json.stereo_baseline_m.is_none().then(|| format!("stereo_baseline_m (assuming {} m)", n.baseline_m)),
        cam_json
            .sigma_disparity_px
            .is_none()
            .then(|| format!("sigma_disparity_px (assuming {} px)", n.sigma_disparity_px)),
    ]
    .into_iter()
    .flatten()
    .collect();
    if !missing.is_empty() {
        warnings.push(format!("camera: no {} declared", missing.join(" or ")));
    }
    let signing_state = match (&opts.signing_state, &opts.signing_state_file) {
        (Some(s), _) => Some(s.clone()),
        (None, Some(p)) if opts.signing.is_some() && p.exists() => match load_signing_state(p) {
            Ok(s) => Some(s),
            Err(e) => {
                warnings.push(format!("signing state {}: {e:#}; starting from the clock", p.display()));
                None
            }
        },
        _ => None,
    };
    let mut comp = Companion::new(
        CompanionConfig {
            camera: k,
            measure: MeasureConfig { noise: cam_json.noise(), ..MeasureConfig::default() },
            material: opts.material.clone(),
            default_system_id: opts.system_id,
            signing: opts.signing.clone(),
            signing_state: signing_state.clone(),
        },
        opts.params.clone(),
    );
    comp.dry_run = opts.dry_run;
    let detector_name = opts.detector.as_ref().map(|d| d.name().to_string());
    if let Some(d) = opts.detector.take() {
        comp.set_detector(d);
    }
    let t0 = Micros(clock.now().0.div_ceil(TICK_US) * TICK_US);
    let recorder = match &opts.record {
        Some(dir) => {
            let meta = FlightMeta {
                format: 1,
                tick_us: TICK_US,
                t0_us: t0,
                t_end_us: t0,
                material: opts.material.clone(),
                default_system_id: opts.system_id,
                signed: opts.signing.is_some(),
                accept_unsigned: opts.signing.as_ref().is_some_and(|s| s.accept_unsigned),
                params: DEFS.iter().map(|d| (d.name.to_string(), opts.params.get(d.name))).collect(),
                link: opts.link_label.clone(),
                source: label.clone(),
                signing_state: signing_state.clone(),
                detector: detector_name.clone(),
            };
            // No recording is no reason not to fly: say so and go on.
            match Recorder::create(dir, cam_json.clone(), meta) {
                Ok(r) => Some(r),
                Err(e) => {
                    warnings.push(format!("recording {}: {e:#}; flying without", dir.display()));
                    comp.warn("talus: cannot record this flight; flying on");
                    None
                }
            }
        }
        None => None,
    };
    let mut runner = Runner::new(comp, feed, rate_hz, t0, recorder);
    let mut log = Vec::new();
    let (json, quiet) = (opts.log_json, opts.quiet);
    let heaps_by = detector_name.as_deref().map_or(String::new(), |d| format!(", detector {d}"));
    emit(json, quiet, &format!("talus fly: link {}, source {label}{heaps_by}", opts.link_label), &mut log);
    for w in warnings {
        emit(json, quiet, &w, &mut log);
    }
    let mut signing_saved_at = t0;
    let mut signing_save_failed = false;
    // One flight, one local frame: named by when it started, and by this run (a simulated clock starts
    // every run at the same epoch, and two runs are two flights: never the same survey filed twice).
    let run_tag = (crate::clock::unix_now_us() ^ (u64::from(std::process::id()) << 20)) & 0xff_ffff;
    let flight_name =
        format!("fly-{}-{run_tag:06x}", talus_measure::site::utc(t0.0).replace(['-', ':'], "").replace(' ', "-"));
    let mut filer = Filer::new(opts.site.as_deref(), opts.site_spool.as_deref());
    let mut reports = Vec::new();
    let mut setpoints = 0usize;
    let mut t = t0;
    let end = opts.duration_us.map(|d| t0.plus_us(d));
    let mut last_t = t0;
    let mut reports_done_at: Option<Micros> = None;
    loop {
        clock.sleep_until(t);
        if opts.stop.load(Ordering::Relaxed) || end.is_some_and(|e| t > e) || port.finished(t) {
            break;
        }
        let events = runner.tick(t, port)?;
        for l in runner.take_log() {
            emit(json, quiet, &l, &mut log);
        }
        for ev in events {
            match ev {
                Event::Log(l) => emit(json, quiet, &l, &mut log),
                Event::Report(r) => {
                    // A full card or a database away must not end the flight: say so and fly on.
                    if let Some((heap, e)) = filer.file(&flight_name, &r) {
                        emit(json, quiet, &e, &mut log);
                        runner.companion.warn(format!("talus: heap {heap} not filed in the site log"));
                    }
                    reports.push(r);
                }
                Event::Setpoint { .. } => setpoints += 1,
                Event::Pattern(_) | Event::Hover(_) => {}
            }
        }
        for f in filer.failures() {
            emit(json, quiet, &f.log, &mut log);
            runner.companion.warn(f.statustext);
        }
        if runner.companion.take_params_changed()
            && let Some(p) = &opts.config_path
            && let Err(e) = crate::config::save_params(p, &runner.companion.params)
        {
            // The parameter applies all the same; only its persistence failed.
            emit(json, quiet, &format!("parameters not saved: {e:#}"), &mut log);
            runner.companion.warn("talus: parameter set but not saved (config not writable)");
        }
        if let (Some(p), Some(_)) = (&opts.signing_state_file, &opts.signing)
            && t.us_since(signing_saved_at) >= 10_000_000
        {
            signing_saved_at = t;
            if let Err(e) = save_signing_state(p, &runner.companion.signing_state())
                && !std::mem::replace(&mut signing_save_failed, true)
            {
                emit(json, quiet, &format!("signing state {}: {e:#}", p.display()), &mut log);
                runner.companion.warn("talus: signing state not saved; a restart cannot refuse old replays");
            }
        }
        // This tick is complete (its outputs recorded): the replay must run up to it.
        last_t = t;
        if let Some(s) = opts.stop_after_reports
            && reports.len() >= s.reports
        {
            let done_at = *reports_done_at.get_or_insert(t);
            if t > done_at.plus_s(s.linger_s) {
                break;
            }
        }
        t = t.plus_us(TICK_US);
    }
    for e in filer.finish() {
        emit(json, quiet, &e, &mut log);
    }
    let vehicle = runner.companion.vehicle.clone();
    if let (Some(p), Some(_)) = (&opts.signing_state_file, &opts.signing)
        && let Err(e) = save_signing_state(p, &runner.companion.signing_state())
    {
        emit(json, quiet, &format!("signing state {}: {e:#}", p.display()), &mut log);
    }
    if let Err(e) = runner.finish(last_t) {
        emit(json, quiet, &format!("recording not finished: {e:#}"), &mut log);
    }
    Ok(FlySummary { reports, log, vehicle, setpoints, last_tick: last_t })
}
