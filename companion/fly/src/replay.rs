//! `talus replay DIR`: a `talus fly --record` folder flown again through the same runner, in
//! simulated time: the recorded inbound frames and depth frames at their ticks. The replay must
//! reproduce the recorded outbound bytes and reports exactly.

use crate::clock::{Clock, SimulatedClock};
use crate::codec::Signing;
use crate::companion::COMPONENT_ID;
use crate::guidance::Report;
use crate::params::{DEFS, Params};
use crate::record::{
    FlightMeta, FrameStamp, TlogEntry, dequantize, read_tlog, recorded_outbound, reports_json, write_reports,
};
use crate::run::{FlyOptions, Frames, fly};
use crate::runner::{FrameFeed, Port};
use anyhow::{Context, Result, bail};
use std::path::Path;
use std::sync::Arc;
use talus_data::Micros;
use talus_data::dataset::{self, CameraJson, InputError};
use talus_data::source::{CapturedFrame, FrameRequest};
use talus_data::wire::frame_component;
use talus_measure::detect::Detector;

/// What a replay produced.
#[derive(Debug, Clone, PartialEq)]
pub struct Replayed {
    /// Our frames, with their ticks, as a tlog.
    pub outbound_tlog: Vec<u8>,
    pub reports: Vec<Report>,
    pub log: Vec<String>,
}

/// The recorded inbound frames, handed over at the tick they were recorded at; what the companion
/// sends is kept as a tlog.
struct ReplayPort {
    inbound: std::vec::IntoIter<TlogEntry>,
    next: Option<TlogEntry>,
    outbound: Vec<u8>,
}

impl Port for ReplayPort {
    fn recv(&mut self, now: Micros) -> Vec<u8> {
        let mut out = Vec::new();
        while let Some(e) = self.next.take() {
            if e.at > now {
                self.next = Some(e);
                break;
            }
            out.extend_from_slice(&e.frame);
            self.next = self.inbound.next();
        }
        out
    }
    fn send(&mut self, now: Micros, frame: &[u8]) {
        self.outbound.extend_from_slice(&now.0.to_be_bytes());
        self.outbound.extend_from_slice(frame);
    }
}

/// The recorded depth frames, each at the tick it was handed over at.
struct ReplayFrames {
    frames: std::collections::VecDeque<(FrameStamp, Vec<u16>, Option<Vec<u8>>)>,
}

impl FrameFeed for ReplayFrames {
    fn request(&mut self, _req: FrameRequest) {}
    fn ready(&mut self, now: Micros) -> Vec<CapturedFrame> {
        let mut out = Vec::new();
        while self.frames.front().is_some_and(|(s, _, _)| s.t_us <= now) {
            if let Some((s, d, rgb)) = self.frames.pop_front() {
                out.push(CapturedFrame { captured: s.captured_us, depth_m: dequantize(&d), rgb });
            }
        }
        out
    }
}

/// Replays a recording through the same runner that flew it: the recorded inbound frames and depth
/// frames at their ticks, in simulated time. A flight that ran a detector replays with it (`detector`,
/// its images read back too).
pub fn replay(dir: &Path, key: Option<[u8; 32]>, detector: Option<Box<dyn Detector + Send>>) -> Result<Replayed> {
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
        records.last().map_or(meta.t0_us, |r| r.at).max(stamps.last().map_or(Micros(0), |s| s.t_us))
    };
    let mut inbound =
        records.into_iter().filter(|e| frame_component(&e.frame) != COMPONENT_ID).collect::<Vec<_>>().into_iter();
    match (&meta.detector, &detector) {
        (Some(d), None) => bail!(InputError(format!(
            "{}: the flight found its heaps with detector {d}; give it (--detector onnx:<model>) to replay it",
            dir.display()
        ))),
        (None, Some(_)) => bail!(InputError(format!(
            "{}: the flight ran the weight-free segmenter; replay it without --detector",
            dir.display()
        ))),
        _ => {}
    }
    let mut frames = std::collections::VecDeque::with_capacity(stamps.len());
    for s in stamps {
        let (_, _, d) = dataset::read_depth_png(&dir.join(format!("frames/{:06}.depth.png", s.index)))?;
        // The detector saw the image; the segmenter only the depth (and its replays stay quick).
        let rgb = match detector {
            Some(_) => Some(dataset::read_rgb_png(&dir.join(format!("frames/{:06}.rgb.png", s.index)))?.2),
            None => None,
        };
        frames.push_back((s, d, rgb));
    }
    let cam_text = std::fs::read_to_string(dir.join("camera.json")).context("camera.json")?;
    let camera: CameraJson = serde_json::from_str(&cam_text).context("camera.json")?;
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
    let clock: Arc<dyn Clock> = Arc::new(SimulatedClock::starting_at(meta.t0_us));
    let feed =
        Frames::Feed { feed: Box::new(ReplayFrames { frames }), camera, rate_hz: 1.0, label: meta.source.clone() };
    let mut opts = FlyOptions::new(meta.link.clone(), feed, clock);
    opts.signing = signing;
    opts.signing_state = meta.signing_state.clone();
    opts.material = meta.material.clone();
    opts.params = params;
    opts.system_id = meta.default_system_id;
    opts.duration_us = Some(t_end.us_since(meta.t0_us));
    opts.detector = detector;
    let next = inbound.next();
    let mut port = ReplayPort { inbound, next, outbound: Vec::new() };
    let flown = fly(opts, &mut port)?;
    Ok(Replayed { outbound_tlog: port.outbound, reports: flown.reports, log: flown.log })
}

/// A replay held against its recording.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayCheck {
    pub replayed: Replayed,
    /// The outbound bytes and the reports are those recorded, byte for byte.
    pub same_bytes: bool,
    pub same_reports: bool,
}

impl ReplayCheck {
    /// What `talus replay` prints.
    pub fn summary(&self, dir: &Path) -> String {
        let r = &self.replayed;
        let mut s = String::new();
        for rep in &r.reports {
            s += &format!("{}\n", crate::guidance::report_line(rep));
        }
        s += &format!(
            "replayed {}: {} outbound bytes ({}), {} report(s) ({})\n",
            dir.display(),
            r.outbound_tlog.len(),
            if self.same_bytes { "identical to the recording" } else { "DIFFERENT from the recording" },
            r.reports.len(),
            if self.same_reports { "identical" } else { "DIFFERENT" }
        );
        s
    }
}

/// Replays `dir` and compares it with what was recorded; with `out`, writes the replay's outbound
/// tlog and reports there.
pub fn check_replay(
    dir: &Path,
    key: Option<[u8; 32]>,
    detector: Option<Box<dyn Detector + Send>>,
    out: Option<&Path>,
) -> Result<ReplayCheck> {
    let r = replay(dir, key, detector)?;
    if let Some(o) = out {
        std::fs::create_dir_all(o).with_context(|| format!("creating {}", o.display()))?;
        std::fs::write(o.join("outbound.tlog"), &r.outbound_tlog)?;
        write_reports(&o.join("reports.json"), &r.reports)?;
    }
    let rec_out = recorded_outbound(dir)?;
    // Reports compare as the bytes of their JSON file (parsing floats back may move the last bit).
    let rec_reports = std::fs::read_to_string(dir.join("reports.json")).context("reports.json")?;
    let same_bytes = rec_out == r.outbound_tlog;
    let same_reports = rec_reports == reports_json(&r.reports)?;
    Ok(ReplayCheck { replayed: r, same_bytes, same_reports })
}
