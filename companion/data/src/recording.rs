//! What a `talus fly --record` folder holds for readers other than the replay: when each depth frame
//! was handed to the companion (`frames.jsonl`), when each heap was reported (`reports.json`) and how
//! many frames a measurement fused (`flight.json`'s `TAL_FRAMES`). With these, `talus measure` of a
//! recording measures each hover the flight measured, not the whole flight as one.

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
