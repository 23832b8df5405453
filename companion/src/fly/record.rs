//! `talus fly --record DIR`: a flight as a replayable folder, and the replay.
//!
//! ```text
//! DIR/camera.json            the camera (a dataset: `talus measure DIR` reads it too)
//! DIR/frames/NNNNNN.depth.png  every depth frame the companion used, 16-bit millimetres
//! DIR/frames/NNNNNN.rgb.png    the camera's left image of the same moment
//! DIR/frames.jsonl           one {"index", "t_us", "captured_us"} per line: when each frame was
//!                            handed to the companion, and when it was captured
//! DIR/telemetry.tlog         every MAVLink frame in and out (QGC / MAVProxy tlog layout)
//! DIR/flight.json            settings, parameters at the start, the tick and the start time
//! DIR/reports.json           the heaps reported
//! ```
//!
//! Everything is written as it happens (flushed every tick), so a flight cut short by a crash or a
//! power loss still replays up to its last tick.
//!
//! The companion runs on a fixed tick (inputs that arrived during a tick are handled at its end, then
//! it is polled), so a replay that feeds the recorded inputs at their ticks reproduces every output
//! byte, signatures included (given the key), and every report.

use super::codec::Signing;
use super::companion::{COMPONENT_ID, Companion, CompanionConfig, Event};
use super::guidance::Report;
use super::params::{DEFS, Params};
use crate::dataset::{self, CameraJson, InputError};
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use talus_core::{MeasureConfig, StereoNoise};

/// Depth units per metre in recordings.
pub const DEPTH_SCALE: f64 = 1000.0;

/// Settings a replay needs.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct FlightMeta {
    pub format: u32,
    pub tick_us: u64,
    pub t0_us: u64,
    pub t_end_us: u64,
    pub material: Option<String>,
    pub default_system_id: u8,
    pub signed: bool,
    pub accept_unsigned: bool,
    /// Every parameter at the start, by name.
    pub params: std::collections::BTreeMap<String, f32>,
    pub link: String,
    pub source: String,
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
struct FrameStamp {
    index: u32,
    /// The tick it was handed to the companion, and when it was captured.
    t_us: u64,
    captured_us: u64,
}

/// Depth as a recording stores it (and as the companion must see it, for the replay to match).
pub fn quantize(depth_m: &[f32]) -> Vec<u16> {
    depth_m.iter().map(|&z| (f64::from(z) * DEPTH_SCALE).round().clamp(0.0, 65535.0) as u16).collect()
}

pub fn dequantize(d: &[u16]) -> Vec<f32> {
    d.iter().map(|&v| (f64::from(v) / DEPTH_SCALE) as f32).collect()
}

/// Writes a recording as the flight goes.
pub struct Recorder {
    dir: PathBuf,
    tlog: std::io::BufWriter<std::fs::File>,
    stamps: std::io::BufWriter<std::fs::File>,
    frames: u32,
    reports: Vec<Report>,
    meta: FlightMeta,
    camera: CameraJson,
}

impl Recorder {
    pub fn create(dir: &Path, camera: CameraJson, meta: FlightMeta) -> Result<Self> {
        std::fs::create_dir_all(dir.join("frames")).with_context(|| format!("creating {}", dir.display()))?;
        dataset::write_camera(dir, &camera)?;
        std::fs::write(dir.join("flight.json"), serde_json::to_string_pretty(&meta)? + "\n")?;
        let tlog = std::fs::File::create(dir.join("telemetry.tlog")).context("creating telemetry.tlog")?;
        let stamps = std::fs::File::create(dir.join("frames.jsonl")).context("creating frames.jsonl")?;
        write_reports(&dir.join("reports.json"), &[])?;
        Ok(Self {
            dir: dir.to_path_buf(),
            tlog: std::io::BufWriter::new(tlog),
            stamps: std::io::BufWriter::new(stamps),
            frames: 0,
            reports: Vec::new(),
            meta,
            camera,
        })
    }

    pub fn mavlink(&mut self, t_us: u64, frame: &[u8]) -> Result<()> {
        self.tlog.write_all(&t_us.to_be_bytes())?;
        self.tlog.write_all(frame)?;
        Ok(())
    }

    pub fn frame(&mut self, t_us: u64, captured_us: u64, depth_mm: &[u16], rgb: Option<&[u8]>) -> Result<()> {
        let index = self.frames;
        let p = self.dir.join(format!("frames/{index:06}.depth.png"));
        dataset::write_gray_png(&p, self.camera.width, self.camera.height, depth_mm, true)?;
        if let Some(rgb) = rgb {
            let p = self.dir.join(format!("frames/{index:06}.rgb.png"));
            dataset::write_rgb_png(&p, self.camera.width, self.camera.height, rgb)?;
        }
        // The stamp goes after the image: a stamp never names a frame that is not on disk.
        writeln!(self.stamps, "{}", serde_json::to_string(&FrameStamp { index, t_us, captured_us })?)?;
        self.frames += 1;
        Ok(())
    }

    pub fn report(&mut self, r: &Report) -> Result<()> {
        self.reports.push(r.clone());
        write_reports(&self.dir.join("reports.json"), &self.reports)
    }

    /// End of a tick: everything so far reaches the disk.
    pub fn flush(&mut self) -> Result<()> {
        self.tlog.flush()?;
        self.stamps.flush()?;
        Ok(())
    }

    /// The last tick processed goes into flight.json.
    pub fn finish(mut self, t_end_us: u64) -> Result<()> {
        self.flush()?;
        self.meta.t_end_us = t_end_us;
        std::fs::write(self.dir.join("flight.json"), serde_json::to_string_pretty(&self.meta)? + "\n")?;
        Ok(())
    }
}

/// The text of `reports.json`.
pub fn reports_json(reports: &[Report]) -> Result<String> {
    Ok(serde_json::to_string_pretty(reports)? + "\n")
}

pub fn write_reports(path: &Path, reports: &[Report]) -> Result<()> {
    std::fs::write(path, reports_json(reports)?).with_context(|| format!("writing {}", path.display()))
}

/// One tlog record: time and frame bytes.
pub fn read_tlog(bytes: &[u8]) -> Vec<(u64, Vec<u8>)> {
    let mut out = Vec::new();
    let mut p = 0usize;
    while p + 8 < bytes.len() {
        let t = u64::from_be_bytes(bytes[p..p + 8].try_into().unwrap_or([0; 8]));
        let f = &bytes[p + 8..];
        let len = match f.first() {
            Some(0xFD) if f.len() >= 3 => 12 + usize::from(f[1]) + if f[2] & 1 != 0 { 13 } else { 0 },
            Some(0xFE) if f.len() >= 2 => 8 + usize::from(f[1]),
            _ => break,
        };
        if f.len() < len {
            break;
        }
        out.push((t, f[..len].to_vec()));
        p += 8 + len;
    }
    out
}

/// The component a frame came from.
pub fn frame_component(f: &[u8]) -> u8 {
    match f.first() {
        Some(0xFD) => f.get(6).copied().unwrap_or(0),
        _ => f.get(4).copied().unwrap_or(0),
    }
}

/// What a replay produced.
#[derive(Debug, Clone, PartialEq)]
pub struct Replayed {
    /// Our frames, with their ticks, as a tlog.
    pub outbound_tlog: Vec<u8>,
    pub reports: Vec<Report>,
    pub log: Vec<String>,
}

/// The companion a recording was made with.
pub fn companion_for(dir: &Path, meta: &FlightMeta, key: Option<[u8; 32]>) -> Result<Companion> {
    let cam_text = std::fs::read_to_string(dir.join("camera.json")).context("camera.json")?;
    let cam: CameraJson = serde_json::from_str(&cam_text).context("camera.json")?;
    let k = cam.intrinsics().map_err(|e| anyhow::anyhow!("camera.json: {e:?}"))?;
    let noise = StereoNoise {
        sigma_disparity_px: cam.sigma_disparity_px.unwrap_or(0.2) as f32,
        baseline_m: cam.stereo_baseline_m.unwrap_or(0.063) as f32,
        correlated_px: 1.0,
    };
    let signing = match (meta.signed, key) {
        (false, _) => None,
        (true, Some(key)) => Some(Signing { key, link_id: 0, accept_unsigned: meta.accept_unsigned }),
        (true, None) => bail!(InputError(format!(
            "{}: the flight was signed; give the key (--key FILE) to replay it",
            dir.display()
        ))),
    };
    let mut params = Params::default();
    for d in DEFS {
        if let Some(v) = meta.params.get(d.name) {
            params.set(d.name, *v).map_err(anyhow::Error::msg)?;
        }
    }
    Ok(Companion::new(
        CompanionConfig {
            camera: k,
            measure: MeasureConfig { noise, ..MeasureConfig::default() },
            material: meta.material.clone(),
            default_system_id: meta.default_system_id,
            signing,
        },
        params,
    ))
}

/// Replays a recording: the recorded inbound frames and depth frames at their ticks, a poll every tick.
pub fn replay(dir: &Path, key: Option<[u8; 32]>) -> Result<Replayed> {
    let bad = |what: &str| anyhow::Error::from(InputError(format!("{}: {what}", dir.display())));
    let meta: FlightMeta = serde_json::from_str(
        &std::fs::read_to_string(dir.join("flight.json"))
            .map_err(|_| bad("no flight.json: not a talus fly --record folder"))?,
    )
    .map_err(|e| bad(&format!("flight.json: {e}")))?;
    let stamps_text = std::fs::read_to_string(dir.join("frames.jsonl")).map_err(|_| bad("no frames.jsonl"))?;
    // A flight cut short may end in half a line: everything before it is good.
    let stamps: Vec<FrameStamp> = stamps_text.lines().map_while(|l| serde_json::from_str(l).ok()).collect();
    let tlog = std::fs::read(dir.join("telemetry.tlog")).map_err(|_| bad("no telemetry.tlog"))?;
    let records = read_tlog(&tlog);
    // Not finished (a crash): replay up to the last thing recorded.
    let t_end = if meta.t_end_us > meta.t0_us {
        meta.t_end_us
    } else {
        records.last().map_or(meta.t0_us, |r| r.0).max(stamps.last().map_or(0, |s| s.t_us))
    };
    let inbound: Vec<(u64, Vec<u8>)> =
        records.into_iter().filter(|(_, f)| frame_component(f) != COMPONENT_ID).collect();
    let mut depths = Vec::with_capacity(stamps.len());
    for s in &stamps {
        let (_, _, d) = dataset::read_depth_png(&dir.join(format!("frames/{:06}.depth.png", s.index)))?;
        depths.push(d);
    }
    let mut comp = companion_for(dir, &meta, key)?;
    let mut out = Vec::new();
    let mut reports = Vec::new();
    let mut log = Vec::new();
    let (mut ii, mut fi) = (0usize, 0usize);
    let mut t = meta.t0_us;
    while t <= t_end {
        let mut outs = Vec::new();
        while ii < inbound.len() && inbound[ii].0 <= t {
            outs.extend(comp.on_bytes(t, &inbound[ii].1));
            ii += 1;
        }
        while fi < stamps.len() && stamps[fi].t_us <= t {
            outs.extend(comp.on_depth(t, stamps[fi].captured_us, &dequantize(&depths[fi])));
            fi += 1;
        }
        outs.extend(comp.poll(t));
        for f in outs {
            out.extend_from_slice(&t.to_be_bytes());
            out.extend_from_slice(&f);
        }
        for ev in comp.take_events() {
            match ev {
                Event::Report(r) => reports.push(r),
                Event::Log(l) => log.push(l),
                Event::Setpoint { .. } => {}
            }
        }
        t += meta.tick_us;
    }
    Ok(Replayed { outbound_tlog: out, reports, log })
}

/// The outbound part of a recorded tlog (what the replay must reproduce).
pub fn recorded_outbound(dir: &Path) -> Result<Vec<u8>> {
    let tlog = std::fs::read(dir.join("telemetry.tlog")).context("telemetry.tlog")?;
    let mut out = Vec::new();
    for (t, f) in read_tlog(&tlog) {
        if frame_component(&f) == COMPONENT_ID {
            out.extend_from_slice(&t.to_be_bytes());
            out.extend_from_slice(&f);
        }
    }
    Ok(out)
}
