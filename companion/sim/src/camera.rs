//! The simulated depth camera: renders what a nadir stereo camera on the vehicle sees of a scene from
//! a pose (NED position and attitude), with the stereo noise model applied in disparity.

use crate::fc::TruthTrack;
use crate::render::{Pose, per_pixel};
use crate::scene::{CameraSpec, EPOCH_US, Rng, Scene, StereoSpec, scene_grown};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use talus_data::CameraJson;
use talus_data::geometry::{cam_to_body, mul, rot_nb};
use talus_data::source::{CapturedFrame, Clock, DepthSource, FrameRequest, SourceError};
use talus_fly::record::DEPTH_SCALE;

/// A camera model and its noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimCamera {
    pub spec: CameraSpec,
    pub noise: Option<StereoSpec>,
    pub rate_hz: f64,
}

/// NED (north, east, down) -> the scene's world frame (x north, y west, z up).
pub fn ned_to_world(v: [f64; 3]) -> [f64; 3] {
    [v[0], -v[1], -v[2]]
}

/// World -> NED.
pub fn world_to_ned(v: [f64; 3]) -> [f64; 3] {
    [v[0], -v[1], -v[2]]
}

/// The camera pose in the scene for a vehicle at `pos_ned_m` with attitude (roll, pitch, yaw).
pub fn camera_pose(pos_ned_m: [f64; 3], attitude_rad: [f64; 3]) -> Pose {
    let r = rot_nb(attitude_rad[0], attitude_rad[1], attitude_rad[2]);
    // Camera axis i in body axes, then in NED, then in the world.
    let axis = |cam: [f64; 3]| ned_to_world(mul(&r, cam_to_body(cam)));
    Pose {
        rows: [axis([1.0, 0.0, 0.0]), axis([0.0, 1.0, 0.0]), axis([0.0, 0.0, 1.0])],
        centre_m: ned_to_world(pos_ned_m),
    }
}

/// The ground's colour, and that of heaps of no particular colour (a detector must not find heaps
/// by colour alone: most yards are grey on brown).
const SOIL: [f64; 3] = [0.62, 0.55, 0.40];
const GREY: [f64; 3] = [0.72, 0.70, 0.66];

/// A heap's colour by material: iron ore is red (a colour detector's flight, see `tests/data/onnx`),
/// coal black; the rest grey.
fn tint(material: &str) -> [f64; 3] {
    match talus_core::Material::from_name(material) {
        Some(talus_core::Material::IronOre) => [0.95, 0.40, 0.30],
        Some(talus_core::Material::Coal | talus_core::Material::Lignite) => [0.20, 0.20, 0.22],
        _ => GREY,
    }
}

impl SimCamera {
    /// Renders the left image as RGB with depth: heaps in their material's colour, ground in soil
    /// tones, both with the surface texture the stereo renderer uses.
    pub fn render_rgbd(&self, scene: &Scene, pose: &Pose, seed: u64) -> (Vec<f32>, Vec<u8>) {
        let k = self.spec;
        let caster = scene.caster();
        let tints: Vec<(u16, [f64; 3])> = scene.heaps.iter().map(|h| (h.id, tint(&h.material))).collect();
        let px = per_pixel(k.width, k.height, |u, v| {
            let dir = pose.world([(f64::from(u) - k.cx) / k.fx, (f64::from(v) - k.cy) / k.fy, 1.0]);
            let Some((t, id)) = caster.cast(pose.centre_m, dir) else { return (0.0f32, [135u8, 170, 215]) };
            let (x, y) = (pose.centre_m[0] + t * dir[0], pose.centre_m[1] + t * dir[1]);
            let a = crate::render::albedo(x, y, 0.02) / 255.0;
            let tint = match id {
                0 => SOIL,
                _ => tints.iter().find(|t| t.0 == id).map_or(GREY, |t| t.1),
            };
            let rgb = tint.map(|c| (255.0 * c * (0.55 + 0.6 * a)).clamp(0.0, 255.0) as u8);
            (if t > scene.max_range_m { 0.0 } else { self.noisy(t, u, v, seed) }, rgb)
        });
        (px.iter().map(|p| p.0).collect(), px.iter().flat_map(|p| p.1).collect())
    }

    /// The depth a stereo camera reports for true depth `t` at pixel (u, v): noise in disparity.
    fn noisy(&self, t: f64, u: u32, v: u32, seed: u64) -> f32 {
        match self.noise {
            Some(n) => {
                let mut rng = Rng::new(seed ^ (u64::from(v) << 32 | u64::from(u)).wrapping_mul(0x9E37_79B9_7F4A_7C15));
                let fb = self.spec.fx * n.baseline_m;
                let d = fb / t + n.sigma_disparity_px * rng.gauss();
                if d <= 0.0 { 0.0 } else { (fb / d) as f32 }
            }
            None => t as f32,
        }
    }

    /// Renders Z-depth in metres (0 = no return) from `pose`; `seed` picks the noise.
    pub fn render(&self, scene: &Scene, pose: &Pose, seed: u64) -> Vec<f32> {
        let k = self.spec;
        let caster = scene.caster();
        per_pixel(k.width, k.height, |u, v| {
            let dir = pose.world([(f64::from(u) - k.cx) / k.fx, (f64::from(v) - k.cy) / k.fy, 1.0]);
            match caster.cast(pose.centre_m, dir) {
                Some((t, _)) if t <= scene.max_range_m => self.noisy(t, u, v, seed),
                _ => 0.0,
            }
        })
    }
}

/// Where a simulated camera's pose comes from.
#[derive(Clone)]
pub enum PoseSource {
    /// The FC's own telemetry (local position and attitude) with each request, as a separate-process
    /// SITL or a bench rig has it.
    Telemetry,
    /// The simulator's true pose, shared in-process (`talus demo`, the SITL scenarios).
    Shared(Arc<Mutex<TruthTrack>>),
}

/// The simulated camera as a depth source: renders the scene (its first heap grown at a rate, if
/// asked) from the pose of each request.
pub struct SimSource {
    pub scene: Scene,
    pub camera: SimCamera,
    pub pose: PoseSource,
    /// The first heap grows at this rate from the first request on, m^3/h (SITL `monitor`).
    pub growth_m3_per_h: Option<f64>,
    /// Noise stream: each frame's noise is seeded with this and its request time.
    pub seed: u64,
    /// No frames for requests before this time (the climb before a survey only costs time).
    pub from_us: u64,
    /// The camera delivers nothing in these windows (a stalled driver, a USB reset), microseconds.
    pub stalls_us: Vec<(u64, u64)>,
    /// Frames rendered so far.
    pub frames: Arc<AtomicUsize>,
    /// From exposure to delivery, microseconds: each frame's is drawn in this range (a real camera's
    /// USB transfer and stereo matching take 30-80 ms). The frame is stamped with its exposure.
    pub latency_us: (u64, u64),
    /// Share of frames a real camera drops (a USB hiccup, a matcher too slow for the rate).
    pub drop_rate: f64,
    rng: Rng,
    first_us: Option<u64>,
    /// In a stall now (the pilot hears when it starts and ends, as from a real camera).
    stalled: bool,
    news: Vec<String>,
}

impl SimSource {
    pub fn new(scene: Scene, camera: SimCamera, pose: PoseSource) -> Self {
        Self {
            scene,
            camera,
            pose,
            growth_m3_per_h: None,
            seed: 0x5EED,
            from_us: 0,
            stalls_us: Vec::new(),
            frames: Arc::new(AtomicUsize::new(0)),
            latency_us: (0, 0),
            drop_rate: 0.0,
            rng: Rng::new(0xCA_3E8A),
            first_us: None,
            stalled: false,
            news: Vec::new(),
        }
    }
}

impl DepthSource for SimSource {
    fn camera(&self) -> CameraJson {
        self.camera.spec.camera_json(DEPTH_SCALE, self.camera.noise)
    }
    fn rate_hz(&self) -> f64 {
        self.camera.rate_hz
    }
    fn label(&self) -> String {
        "sim".into()
    }
    fn capture(&mut self, req: &FrameRequest, _clock: &dyn Clock) -> Result<Option<CapturedFrame>, SourceError> {
        let first = *self.first_us.get_or_insert(req.at.0);
        let stalled = self.stalls_us.iter().any(|&(a, b)| (a..b).contains(&req.at.0));
        if stalled != self.stalled {
            self.stalled = stalled;
            self.news.push(if stalled { "talus: camera sim lost; reopening" } else { "talus: camera sim back" }.into());
        }
        if req.at.0 < self.from_us || stalled {
            return Ok(None);
        }
        if self.drop_rate > 0.0 && self.rng.uniform() < self.drop_rate {
            return Ok(None);
        }
        let (lo, hi) = self.latency_us;
        let latency = lo + ((hi.saturating_sub(lo)) as f64 * self.rng.uniform()) as u64;
        let exposed = req.at.0.saturating_sub(latency);
        let pose = match &self.pose {
            PoseSource::Shared(t) => t.lock().ok().map(|t| {
                let t = t.at(exposed);
                (t.pos_ned_m, t.attitude_rad)
            }),
            PoseSource::Telemetry => req.pose.map(|p| (p.ned_m, p.attitude_rad)),
        };
        let Some((pos, att)) = pose else { return Ok(None) };
        self.frames.fetch_add(1, Ordering::Relaxed);
        let at_us = EPOCH_US + exposed.saturating_sub(first);
        let scene = scene_grown(&self.scene, self.growth_m3_per_h, at_us);
        let (depth_m, rgb) = self.camera.render_rgbd(&scene, &camera_pose(pos, att), self.seed ^ req.at.0);
        Ok(Some(CapturedFrame { captured: talus_data::Micros(exposed), depth_m, rgb: Some(rgb) }))
    }
    fn take_news(&mut self) -> Vec<String> {
        std::mem::take(&mut self.news)
    }
}

/// The camera and noise the SITL flies with: a 12 cm-baseline stereo camera at 424x240, 85 deg.
pub fn sitl_camera() -> SimCamera {
    SimCamera {
        spec: CameraSpec::centred(424, 240, 85.0),
        noise: Some(StereoSpec { sigma_disparity_px: 0.1, baseline_m: 0.12 }),
        rate_hz: 5.0,
    }
}
