//! `talus fly`: the companion on a real link in real time. A fixed 10 ms tick: bytes and depth frames
//! that arrived during a tick are handed to the companion at its end, then it is polled; what it sends
//! goes out on the link. The camera runs on its own thread. With `--record` every input and output is
//! written so `talus replay` reproduces the flight byte for byte.

use super::codec::Signing;
use super::companion::{Companion, CompanionConfig, Event};
use super::guidance::Report;
use super::link::{Link, LinkSpec};
use super::params::{DEFS, Params};
use super::record::{self, FlightMeta, Recorder};
use crate::dataset::{CameraJson, InputError};
use crate::scene::Scene;
use crate::sim::camera::{SimCamera, camera_pose};
use crate::sim::fc::Truth;
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use talus_core::{MeasureConfig, StereoNoise};

pub const TICK_US: u64 = 10_000;

/// Where the pose for a simulated camera comes from.
#[derive(Clone)]
pub enum PoseSource {
    /// The FC's own telemetry (local position and attitude), as a separate-process SITL has it.
    Telemetry,
    /// The simulator's true pose, shared in-process (`talus demo`).
    Shared(Arc<Mutex<Truth>>),
}

/// A depth source.
pub enum Source {
    Sim {
        scene: Box<Scene>,
        camera: SimCamera,
        pose: PoseSource,
        /// The first heap grows at this rate from when the camera starts, m^3/h (SITL `monitor`).
        growth_m3_per_h: Option<f64>,
    },
    #[cfg(feature = "opencv")]
    Stereo { spec: crate::stereo::SourceSpec, calib: crate::stereo::calib::StereoCalib },
}

impl Source {
    pub fn label(&self) -> String {
        match self {
            Source::Sim { .. } => "sim".into(),
            #[cfg(feature = "opencv")]
            Source::Stereo { spec, .. } => spec.label(),
        }
    }
}

/// Files one in-flight report in the site log: this flight's local frame, no view (nothing is closed
/// from the air: the heap in view is the one being measured).
fn file_report(path: &std::path::Path, flight: &str, r: &super::guidance::Report) -> Result<()> {
    let Some(local_m) = r.ned_m else { anyhow::bail!("heap {} has no local position; not filed", r.heap) };
    let hover = crate::site::identity::Hover {
        t_us: r.at_us,
        flight: flight.to_string(),
        source: "talus fly".into(),
        sightings: vec![crate::site::identity::Sighting {
            kind: r.kind.clone(),
            volume_m3: r.volume_m3,
            sigma_m3: r.sigma_m3,
            footprint_m2: r.footprint_m2,
            max_height_m: r.max_height_m,
            local_m,
        }],
        view_local_m: Vec::new(),
    };
    crate::site::file_hover(path, &hover).map(|_| ())
}

/// The simulated clock: wall time since `start`, times `speed`, after `t0_us`.
#[derive(Debug, Clone, Copy)]
pub struct Clock {
    pub start: Instant,
    pub t0_us: u64,
    pub speed: f64,
}

impl Clock {
    pub fn now_us(&self) -> u64 {
        self.t0_us + (self.start.elapsed().as_secs_f64() * 1e6 * self.speed) as u64
    }
    /// Sleeps until the clock reads `t_us`.
    pub fn sleep_until(&self, t_us: u64) {
        let now = self.now_us();
        if t_us > now {
            std::thread::sleep(Duration::from_secs_f64((t_us - now) as f64 * 1e-6 / self.speed));
        }
    }
}

pub struct FlyOptions {
    pub link: LinkSpec,
    /// Append every report to this site log (`talus history`).
    pub site: Option<PathBuf>,
    pub source: Source,
    pub config_path: Option<PathBuf>,
    pub record: Option<PathBuf>,
    pub signing: Option<Signing>,
    pub material: Option<String>,
    pub params: Params,
    pub system_id: u8,
    pub log_json: bool,
    pub clock: Clock,
    /// Stop after this much simulated time.
    pub duration_s: Option<f64>,
    pub stop: Arc<AtomicBool>,
    /// Keep the log off stderr (it is still returned).
    pub quiet: bool,
    /// Stop this long (simulated seconds) after this many reports (demos and tests).
    pub stop_after_reports: Option<(usize, f64)>,
}

/// What a flight produced.
pub struct FlySummary {
    pub reports: Vec<Report>,
    pub log: Vec<String>,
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

/// Reads the `[params]` of a config file (defaults where absent).
pub fn load_config(path: &Path) -> Result<(toml::Table, Params)> {
    let bad = |w: String| anyhow::Error::from(InputError(format!("{}: {w}", path.display())));
    let text = std::fs::read_to_string(path).map_err(|e| bad(format!("cannot read: {e}")))?;
    let t: toml::Table = text.parse().map_err(|e| bad(format!("not valid TOML: {e}")))?;
    let params = match t.get("params") {
        Some(toml::Value::Table(p)) => Params::from_table(p).map_err(bad)?,
        Some(_) => return Err(bad("[params] must be a table".into())),
        None => Params::default(),
    };
    Ok((t, params))
}

/// Writes the persisted parameters back into the config file's `[params]` (other keys kept).
pub fn save_params(path: &Path, params: &Params) -> Result<()> {
    let mut t: toml::Table = match std::fs::read_to_string(path) {
        Ok(text) => text.parse().unwrap_or_default(),
        Err(_) => toml::Table::new(),
    };
    t.insert("params".into(), toml::Value::Table(params.to_table()));
    let tmp = path.with_extension("toml.tmp");
    std::fs::write(&tmp, toml::to_string(&t)?).with_context(|| format!("writing {}", tmp.display()))?;
    // Rename: a crash mid-write never leaves half a config.
    std::fs::rename(&tmp, path).with_context(|| format!("replacing {}", path.display()))
}

/// A frame: the time it was captured (our clock), depth in metres, the left image as RGB.
type FrameMsg = (u64, Vec<f32>, Option<Vec<u8>>);

/// Starts the camera thread: each request (a pose, or none) yields one depth frame.
/// A frame request: the tick, and the pose from telemetry (if any).
type FrameReq = (u64, Option<([f64; 3], [f64; 3])>);

fn start_camera(
    source: Source,
    clock: Clock,
) -> Result<(CameraJson, mpsc::Sender<FrameReq>, mpsc::Receiver<FrameMsg>)> {
    let (req_tx, req_rx) = mpsc::channel::<FrameReq>();
    let (tx, rx) = mpsc::channel::<FrameMsg>();
    match source {
        Source::Sim { scene, camera, pose, growth_m3_per_h } => {
            let started_us = clock.now_us();
            let k = camera.spec;
            let cam_json = CameraJson {
                width: k.width,
                height: k.height,
                intrinsic_matrix: [k.fx, 0.0, 0.0, 0.0, k.fy, 0.0, k.cx, k.cy, 1.0],
                depth_scale: record::DEPTH_SCALE,
                stereo_baseline_m: camera.noise.map(|n| n.baseline_m),
                sigma_disparity_px: camera.noise.map(|n| n.sigma_disparity_px),
            };
            std::thread::spawn(move || {
                let mut n = 0u64;
                while let Ok(mut r) = req_rx.recv() {
                    // A camera delivers its latest frame, never a backlog: skip requests we fell behind on.
                    while let Ok(newer) = req_rx.try_recv() {
                        r = newer;
                    }
                    let (tick, req) = r;
                    let p = match &pose {
                        PoseSource::Shared(t) => t.lock().ok().map(|t| (t.pos_ned_m, t.attitude_rad)),
                        PoseSource::Telemetry => req,
                    };
                    let Some((pos, att)) = p else { continue };
                    n += 1;
                    let at_us = crate::sim::scenario::EPOCH_US + clock.now_us().saturating_sub(started_us);
                    let now_scene = crate::sim::scenario::scene_grown(&scene, growth_m3_per_h, at_us);
                    let (depth, rgb) = camera.render_rgbd(&now_scene, &camera_pose(pos, att), 0x5EED ^ n);
                    if tx.send((tick, depth, Some(rgb))).is_err() {
                        break;
                    }
                }
            });
            Ok((cam_json, req_tx, rx))
        }
        #[cfg(feature = "opencv")]
        Source::Stereo { spec, calib } => {
            let mut depth = crate::stereo::live::StereoDepth::new(&calib, crate::stereo::live::SgbmParams::default())?;
            let cam_json = depth.camera_json(crate::stereo::live::SGBM_SIGMA_DISPARITY_PX);
            let mut cap = crate::stereo::live::Capture::open(&spec, (calib.width, calib.height))?;
            std::thread::spawn(move || {
                while req_rx.recv().is_ok() {
                    let Ok(Some(m)) = cap.read() else { break };
                    // Stamped when grabbed: matching and SGBM take tens of milliseconds.
                    let captured = clock.now_us();
                    let Ok((d, rgb)) = depth.process(&m) else { continue };
                    if tx.send((captured, record::dequantize(&d), Some(rgb))).is_err() {
                        break;
                    }
                }
            });
            Ok((cam_json, req_tx, rx))
        }
    }
}

/// Flies until stopped (Ctrl-C, `stop`, or `duration_s`).
pub fn fly(opts: FlyOptions) -> Result<FlySummary> {
    let label = opts.source.label();
    let rate_hz = match &opts.source {
        Source::Sim { camera, .. } => camera.rate_hz,
        #[cfg(feature = "opencv")]
        Source::Stereo { .. } => 10.0,
    };
    let (cam_json, req_tx, frame_rx) = start_camera(opts.source, opts.clock)?;
    let k = cam_json.intrinsics().map_err(|e| anyhow::anyhow!("camera: {e:?}"))?;
    let noise = StereoNoise {
        sigma_disparity_px: cam_json.sigma_disparity_px.unwrap_or(0.2) as f32,
        baseline_m: cam_json.stereo_baseline_m.unwrap_or(0.063) as f32,
        correlated_px: 1.0,
    };
    let mut comp = Companion::new(
        CompanionConfig {
            camera: k,
            measure: MeasureConfig { noise, ..MeasureConfig::default() },
            material: opts.material.clone(),
            default_system_id: opts.system_id,
            signing: opts.signing.clone(),
        },
        opts.params.clone(),
    );
    let mut link = Link::open(opts.link.clone());
    let clock = opts.clock;
    let t0 = clock.now_us().div_ceil(TICK_US) * TICK_US;
    let mut rec = match &opts.record {
        Some(dir) => {
            comp.keep_inbound = true;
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
                link: opts.link.to_string(),
                source: label.clone(),
            };
            Some(Recorder::create(dir, cam_json.clone(), meta)?)
        }
        None => None,
    };
    let mut log = Vec::new();
    let (json, quiet) = (opts.log_json, opts.quiet);
    emit(json, quiet, &format!("talus fly: link {}, source {label}", opts.link), &mut log);
    // One flight, one local frame: named by when it started.
    let flight_name =
        format!("fly-{}", crate::site::utc(opts.clock.now_us()).replace(['-', ':'], "").replace(' ', "-"));
    let mut reports = Vec::new();
    let frame_period_us = (1e6 / rate_hz) as u64;
    let mut next_frame = t0;
    let mut t = t0;
    let end = opts.duration_s.map(|d| t0 + (d * 1e6) as u64);
    let mut last_t = t0;
    let mut reports_done_at: Option<u64> = None;
    loop {
        clock.sleep_until(t);
        if opts.stop.load(Ordering::Relaxed) || end.is_some_and(|e| t > e) {
            break;
        }
        let mut outs = Vec::new();
        let bytes = link.recv();
        if !bytes.is_empty() {
            outs.extend(comp.on_bytes(t, &bytes));
        }
        while let Ok((captured, depth, rgb)) = frame_rx.try_recv() {
            // The companion sees exactly what a recording keeps.
            let q = record::quantize(&depth);
            // A frame without any depth (on the ground, lens covered) tells the companion nothing and
            // changes none of its outputs; leaving it out keeps the recording a readable dataset.
            if q.iter().all(|&v| v == 0) {
                continue;
            }
            if let Some(r) = rec.as_mut() {
                r.frame(t, captured, &q, rgb.as_deref())?;
            }
            outs.extend(comp.on_depth(t, captured, &record::dequantize(&q)));
        }
        if t >= next_frame {
            next_frame += frame_period_us;
            let pose = match (comp.vehicle.position, comp.vehicle.attitude) {
                (Some(p), Some(a)) => Some((
                    [f64::from(p.value.ned_m[0]), f64::from(p.value.ned_m[1]), f64::from(p.value.ned_m[2])],
                    [f64::from(a.value[0]), f64::from(a.value[1]), f64::from(a.value[2])],
                )),
                _ => None,
            };
            let _ = req_tx.send((t, pose));
        }
        outs.extend(comp.poll(t));
        if let Some(r) = rec.as_mut() {
            for (ti, raw) in comp.take_inbound() {
                r.mavlink(ti, &raw)?;
            }
            for o in &outs {
                r.mavlink(t, o)?;
            }
        }
        for o in &outs {
            link.send(o);
        }
        for l in link.take_log() {
            emit(json, quiet, &l, &mut log);
        }
        for ev in comp.take_events() {
            match ev {
                Event::Log(l) => emit(json, quiet, &l, &mut log),
                Event::Report(r) => {
                    if let Some(rc) = rec.as_mut() {
                        rc.report(&r)?;
                    }
                    if let Some(path) = &opts.site {
                        // A full card must not end the flight: say so and fly on.
                        if let Err(e) = file_report(path, &flight_name, &r) {
                            emit(json, quiet, &format!("site log {}: {e:#}", path.display()), &mut log);
                        }
                    }
                    reports.push(r);
                }
                Event::Setpoint { .. } => {}
            }
        }
        if let Some(r) = rec.as_mut() {
            r.flush()?;
        }
        if comp.take_params_changed()
            && let Some(p) = &opts.config_path
        {
            save_params(p, &comp.params)?;
        }
        // This tick is complete (its outputs recorded): the replay must run up to it.
        last_t = t;
        if let Some((n, linger_s)) = opts.stop_after_reports
            && reports.len() >= n
        {
            let done_at = *reports_done_at.get_or_insert(t);
            if t > done_at + (linger_s * 1e6) as u64 {
                break;
            }
        }
        t += TICK_US;
    }
    if let Some(r) = rec {
        r.finish(last_t)?;
    }
    Ok(FlySummary { reports, log })
}
