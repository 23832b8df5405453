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
//! DIR/hovers.jsonl           one line per hover measured: the capture times of the frames it fused
//! DIR/patterns.jsonl         one line per survey pattern flown: its frames (capture time, pose)
//!                            and what became of its mosaic; `talus measure DIR` measures it again
//! ```
//!
//! Everything is written as it happens (flushed every tick), so a flight cut short by a crash or a
//! power loss still replays up to its last tick.
//!
//! The companion runs on a fixed tick (inputs that arrived during a tick are handled at its end, then
//! it is polled), so a replay (`replay`) that feeds the recorded inputs at their ticks reproduces
//! every output byte, signatures included (given the key), and every report.

use crate::companion::COMPONENT_ID;
use crate::guidance::Report;
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use talus_data::Micros;
use talus_data::dataset::{self, CameraJson};
use talus_data::wire::{TlogReader, frame_component};

pub use talus_data::recording::{DEPTH_SCALE, dequantize};

/// Settings a replay needs.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct FlightMeta {
    pub format: u32,
    pub tick_us: u64,
    pub t0_us: Micros,
    pub t_end_us: Micros,
    pub material: Option<String>,
    pub default_system_id: u8,
    pub signed: bool,
    pub accept_unsigned: bool,
    /// Every parameter at the start, by name.
    pub params: std::collections::BTreeMap<String, f32>,
    pub link: String,
    pub source: String,
    /// Signing's memory at the start (a replay starts from it, to sign alike).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub signing_state: Option<crate::codec::SigningState>,
    /// The detector that found the heaps (none: the weight-free segmenter); a replay needs it too.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detector: Option<String>,
}

pub use talus_data::recording::FrameStamp;

/// Depth as a recording stores it (and as the companion must see it, for the replay to match).
pub fn quantize(depth_m: &[f32]) -> Vec<u16> {
    depth_m.iter().map(|&z| (f64::from(z) * DEPTH_SCALE).round().clamp(0.0, 65535.0) as u16).collect()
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
        // A folder recorded into before keeps no hovers or patterns of that flight.
        for name in [talus_data::recording::HOVERS_FILE, talus_data::recording::PATTERNS_FILE] {
            let p = dir.join(name);
            std::fs::write(&p, "").with_context(|| format!("creating {}", p.display()))?;
        }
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

    pub fn mavlink(&mut self, t: Micros, frame: &[u8]) -> Result<()> {
        self.tlog.write_all(&t.0.to_be_bytes())?;
        self.tlog.write_all(frame)?;
        Ok(())
    }

    pub fn frame(&mut self, t: Micros, captured: Micros, depth_mm: &[u16], rgb: Option<&[u8]>) -> Result<()> {
        let index = self.frames;
        let p = self.dir.join(format!("frames/{index:06}.depth.png"));
        dataset::write_gray_png(&p, self.camera.width, self.camera.height, depth_mm, true)?;
        if let Some(rgb) = rgb {
            let p = self.dir.join(format!("frames/{index:06}.rgb.png"));
            dataset::write_rgb_png(&p, self.camera.width, self.camera.height, rgb)?;
        }
        // The stamp goes after the image: a stamp never names a frame that is not on disk.
        writeln!(self.stamps, "{}", serde_json::to_string(&FrameStamp { index, t_us: t, captured_us: captured })?)?;
        self.frames += 1;
        Ok(())
    }

    /// A flown pattern, appended to `patterns.jsonl`.
    pub fn pattern(&mut self, p: &crate::companion::PatternFlown) -> Result<()> {
        self.append_line(talus_data::recording::PATTERNS_FILE, &serde_json::to_string(p)?)
    }

    /// A hover's measurement, appended to `hovers.jsonl`.
    pub fn hover(&mut self, h: &crate::companion::HoverFused) -> Result<()> {
        self.append_line(talus_data::recording::HOVERS_FILE, &serde_json::to_string(h)?)
    }

    fn append_line(&self, name: &str, line: &str) -> Result<()> {
        let path = self.dir.join(name);
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .with_context(|| format!("opening {}", path.display()))?;
        writeln!(f, "{line}")?;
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
    pub fn finish(mut self, t_end: Micros) -> Result<()> {
        self.flush()?;
        self.meta.t_end_us = t_end;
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

/// One frame of a recording's tlog and the tick it was recorded at.
#[derive(Debug, Clone, PartialEq)]
pub struct TlogEntry {
    pub at: Micros,
    pub frame: Vec<u8>,
}

/// Every record of a tlog we wrote: time and frame bytes (up to a torn end).
pub fn read_tlog(bytes: &[u8]) -> Vec<TlogEntry> {
    TlogReader::new(bytes).map(|r| TlogEntry { at: Micros(r.t_us), frame: r.frame.to_vec() }).collect()
}

/// The outbound part of a recorded tlog (what the replay must reproduce).
pub fn recorded_outbound(dir: &Path) -> Result<Vec<u8>> {
    let tlog = std::fs::read(dir.join("telemetry.tlog")).context("telemetry.tlog")?;
    let mut out = Vec::new();
    for e in read_tlog(&tlog) {
        if frame_component(&e.frame) == COMPONENT_ID {
            out.extend_from_slice(&e.at.0.to_be_bytes());
            out.extend_from_slice(&e.frame);
        }
    }
    Ok(out)
}
