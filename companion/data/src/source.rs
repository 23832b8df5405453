//! The depth-source seam: whatever delivers depth frames to the flight side (a stereo camera, the
//! simulator, a recorded dataset) implements [`DepthSource`]; the flight code sees nothing else of it.
//! Time comes from a [`Clock`] the caller owns, so a source stamps its frames on the companion's clock.

use crate::camera::CameraJson;
use crate::dataset::Dataset;
use crate::time::Micros;

/// The caller's clock.
pub trait Clock: Send + Sync {
    /// Now.
    fn now(&self) -> Micros;
    /// Returns once the clock reads `t` (at once for a simulated clock).
    fn sleep_until(&self, t: Micros);
}

/// Where the vehicle is as the flight controller says: local NED position (m) and attitude (roll,
/// pitch, yaw; rad).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VehiclePose {
    pub ned_m: [f64; 3],
    pub attitude_rad: [f64; 3],
}

/// A request for one frame: the tick it is asked at and, when known, the vehicle's pose then (a
/// simulated camera renders from it; a real one ignores it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameRequest {
    pub at: Micros,
    pub pose: Option<VehiclePose>,
}

/// One frame: when it was captured (the caller's clock), depth in metres (0 = no data) and the left
/// image as RGB when the source has one.
#[derive(Debug, Clone, PartialEq)]
pub struct CapturedFrame {
    pub captured: Micros,
    pub depth_m: Vec<f32>,
    pub rgb: Option<Vec<u8>>,
}

/// Why a source delivers no more frames.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SourceError(pub String);

impl std::fmt::Display for SourceError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for SourceError {}

/// A depth camera, real or not.
pub trait DepthSource: Send {
    /// The camera's intrinsics and noise (what a recording's `camera.json` holds).
    fn camera(&self) -> CameraJson;
    /// Frames per second to ask for.
    fn rate_hz(&self) -> f64;
    /// What to call it in logs and recordings.
    fn label(&self) -> String;
    /// One frame for `req`: `Ok(None)` when there is none this time (no pose yet, a dropped frame),
    /// `Err` when the source is gone for good.
    fn capture(&mut self, req: &FrameRequest, clock: &dyn Clock) -> Result<Option<CapturedFrame>, SourceError>;
    /// What the operator should hear since the last call (a camera lost and reopened).
    fn take_news(&mut self) -> Vec<String> {
        Vec::new()
    }
}

/// When to try a lost device again: at once after a loss, then with a back-off that doubles from
/// `min_us` to `max_us`, back to the start once it works.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Reopen {
    min_us: u64,
    max_us: u64,
    wait_us: u64,
    next: Option<Micros>,
}

impl Reopen {
    pub fn new(min_us: u64, max_us: u64) -> Self {
        Self { min_us, max_us, wait_us: min_us, next: None }
    }
    /// The device failed (or a try to open it did) at `now`.
    pub fn failed(&mut self, now: Micros) {
        self.next = Some(now.plus_us(self.wait_us));
        self.wait_us = (self.wait_us * 2).min(self.max_us);
    }
    /// Whether to try to open it at `now` (always while it has not failed).
    pub fn due(&self, now: Micros) -> bool {
        self.next.is_none_or(|t| now >= t)
    }
    /// It works again.
    pub fn worked(&mut self) {
        self.wait_us = self.min_us;
        self.next = None;
    }
}

/// A dataset folder's frames, one per request, in order (then none): a recorded hover as a camera.
pub struct DatasetSource {
    camera: CameraJson,
    label: String,
    frames: std::vec::IntoIter<crate::dataset::Frame>,
    rate_hz: f64,
}

impl DatasetSource {
    pub fn new(ds: Dataset, rate_hz: f64) -> Self {
        Self { camera: ds.camera, label: ds.root.display().to_string(), frames: ds.frames.into_iter(), rate_hz }
    }
}

impl DepthSource for DatasetSource {
    fn camera(&self) -> CameraJson {
        self.camera.clone()
    }
    fn rate_hz(&self) -> f64 {
        self.rate_hz
    }
    fn label(&self) -> String {
        format!("dataset:{}", self.label)
    }
    fn capture(&mut self, _req: &FrameRequest, clock: &dyn Clock) -> Result<Option<CapturedFrame>, SourceError> {
        let scale = self.camera.depth_scale;
        Ok(self.frames.next().map(|f| CapturedFrame {
            captured: clock.now(),
            depth_m: f.depth.iter().map(|&d| (f64::from(d) / scale) as f32).collect(),
            rgb: f.rgb,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reopen_backs_off_and_resets() {
        let mut r = Reopen::new(500_000, 4_000_000);
        assert!(r.due(Micros(0)));
        r.failed(Micros(0));
        assert!(!r.due(Micros(400_000)) && r.due(Micros(500_000)));
        r.failed(Micros(500_000));
        assert!(!r.due(Micros(1_400_000)) && r.due(Micros(1_500_000)));
        for k in 0..5 {
            r.failed(Micros(10_000_000 * (k + 1)));
        }
        assert!(r.due(Micros(50_000_000 + 4_000_000)) && !r.due(Micros(50_000_000 + 3_999_999)), "capped");
        r.worked();
        r.failed(Micros(60_000_000));
        assert!(r.due(Micros(60_500_000)));
    }
}
