//! What a `talus fly --record` folder holds for readers other than the replay: when each depth frame
//! was handed to the companion (`frames.jsonl`), when each heap was reported (`reports.json`) and how
//! many frames a measurement fused (`flight.json`'s `TAL_FRAMES`), which frames each hover's
//! measurement fused (`hovers.jsonl`) and which frames each survey pattern was made of
//! (`patterns.jsonl`). With these, `talus measure` of a recording measures each
//! hover and each pattern's mosaic the flight measured, not the whole flight as one.

use crate::error::InputError;
use crate::time::Micros;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One line of `frames.jsonl`.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
pub struct FrameStamp {
    pub index: u32,
    /// The tick it was handed to the companion, and when it was captured.
    pub t_us: Micros,
    pub captured_us: Micros,
}

/// A heap report of the flight: which heap, when.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReportTime {
    pub heap: u32,
    pub at: Micros,
}

/// A folder `talus fly --record` wrote.
pub fn is_recording(dir: &Path) -> bool {
    dir.join("flight.json").is_file() && dir.join("frames.jsonl").is_file()
}

/// The frame stamps; a flight cut short may end in half a line: everything before it counts.
pub fn read_stamps(dir: &Path) -> Result<Vec<FrameStamp>, InputError> {
    let p = dir.join("frames.jsonl");
    let text = std::fs::read_to_string(&p).map_err(|e| InputError::at(&p, format!("cannot read: {e}")))?;
    Ok(text.lines().map_while(|l| serde_json::from_str(l).ok()).collect())
}

/// When each heap was reported (`reports.json`; missing or torn: none).
pub fn report_times(dir: &Path) -> Vec<ReportTime> {
    #[derive(Deserialize)]
    struct R {
        heap: u32,
        at_us: Micros,
    }
    std::fs::read_to_string(dir.join("reports.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<Vec<R>>(&t).ok())
        .map_or_else(Vec::new, |v| v.into_iter().map(|r| ReportTime { heap: r.heap, at: r.at_us }).collect())
}

/// Frames one measurement fused in that flight (`TAL_FRAMES` at its start; 5 when not said).
pub fn frames_per_measurement(dir: &Path) -> usize {
    std::fs::read_to_string(dir.join("flight.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v["params"]["TAL_FRAMES"].as_f64())
        .map_or(5, |n| n.round().max(1.0) as usize)
}

/// The material the flight measured with (`flight.json`), and its `TAL_REPOSE_DEG` at the start:
/// what a measurement of its frames needs to take the same angle of repose.
pub fn flight_repose(dir: &Path) -> (Option<String>, Option<f32>) {
    let v = std::fs::read_to_string(dir.join("flight.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
    let material = v.as_ref().and_then(|v| v["material"].as_str()).map(str::to_string).filter(|m| !m.is_empty());
    let repose = v.as_ref().and_then(|v| v["params"]["TAL_REPOSE_DEG"].as_f64()).map(|d| d as f32).filter(|&d| d > 0.0);
    (material, repose)
}

/// The recording's flown patterns, one [`PatternFlown`] per line.
pub const PATTERNS_FILE: &str = "patterns.jsonl";

/// A survey pattern flown to its end: when its mosaic was measured, its frames (their capture times
/// and the poses the mosaic placed them with), and what became of it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PatternFlown {
    pub at_us: Micros,
    pub frames: Vec<PatternShot>,
    /// "reported", or why the mosaic was refused.
    pub outcome: String,
}

/// One frame of a flown pattern: when it was captured and the vehicle's pose interpolated to then.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PatternShot {
    pub captured_us: Micros,
    pub ned_m: [f64; 3],
    pub attitude_rad: [f64; 3],
}

/// The flown patterns (none when the file is missing); a flight cut short may end in half a line.
pub fn read_patterns(dir: &Path) -> Result<Vec<PatternFlown>, InputError> {
    read_lines(dir, PATTERNS_FILE)
}

/// One value per line of `dir/name` (none when the file is missing), up to the first line that does
/// not parse: a flight cut short may end in half a line.
fn read_lines<T: serde::de::DeserializeOwned>(dir: &Path, name: &str) -> Result<Vec<T>, InputError> {
    let p = dir.join(name);
    if !p.is_file() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(&p).map_err(|e| InputError::at(&p, format!("cannot read: {e}")))?;
    Ok(text.lines().map_while(|l| serde_json::from_str(l).ok()).collect())
}

/// The recording's hover measurements, one [`HoverFused`] per line.
pub const HOVERS_FILE: &str = "hovers.jsonl";

/// A hover's measurement: when it was made and the capture times of the frames it fused. Which
/// frames a hover fused is the flight's to say: frames handed over were dropped as stale, refused,
/// or not collected (the vehicle not yet steady), more so on a loaded computer, so the last
/// `TAL_FRAMES` handed over are not always the fused ones.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct HoverFused {
    pub at_us: Micros,
    pub captured_us: Vec<Micros>,
}

/// The hover measurements (none when the file is missing: recordings made before it was kept);
/// a flight cut short may end in half a line.
pub fn read_hovers(dir: &Path) -> Result<Vec<HoverFused>, InputError> {
    read_lines(dir, HOVERS_FILE)
}

/// Depth units per metre in recordings.
pub const DEPTH_SCALE: f64 = 1000.0;

/// A recorded frame's depth as the companion saw it in flight, metres: a replay, and `talus measure`
/// of a recording's pattern, must do the same arithmetic to reach the same numbers.
pub fn dequantize(d: &[u16]) -> Vec<f32> {
    d.iter().map(|&v| (f64::from(v) / DEPTH_SCALE) as f32).collect()
}
