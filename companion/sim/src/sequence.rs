//! `talus synth --preset changing-site`: a site that changes over a day, surveyed by several flights of
//! two hovers each, written as one dataset per hover with the telemetry a flight controller logs
//! (local position, attitude, flight UUID, UTC timestamps) and the truth of every object at that time.
//!
//! The site: a heap fed at a known rate, a pit being dug wider at a known rate, a heap that is hauled
//! away after the second flight, and a new heap dumped before the third. Each flight's local frame
//! starts somewhere else (the estimator's origin is wherever it booted) and flies another heading, so
//! ids must come from registration and matching, not from coordinates.

use crate::camera::{SimCamera, camera_pose};
use crate::scene::{CameraSpec, Heap, Kind, Scene, Shape, StereoSpec};
use anyhow::{Context, Result};
use mavlink::dialects::common::{ATTITUDE_DATA, FLIGHT_INFORMATION_DATA, LOCAL_POSITION_NED_DATA, MavMessage};
use serde::Serialize;
use std::path::{Path, PathBuf};
use talus_data::dataset;

/// 2026-12-14 06:00:00 UTC, the first flight.
pub const START_US: u64 = 1_797_228_000_000_000;
/// Flights: hours after the start, the local frame's origin in the site frame (north, east), heading.
const FLIGHTS: [(f64, [f64; 2], f64); 4] =
    [(0.0, [0.0, 0.0], 0.0), (2.0, [1.3, -0.7], 90.0), (4.0, [-2.1, 0.4], 180.0), (6.0, [0.6, 2.2], 270.0)];
/// Hovers of a flight: site-frame offset of the vehicle from the site's middle, and minutes into it.
const HOVERS: [([f64; 2], f64); 2] = [([0.05, 0.0], 0.0), ([-0.1, 0.12], 3.0)];
const HEIGHT_M: f64 = 1.6;
const REPOSE_DEG: f64 = 34.0;

/// One object of the site, by name.
#[derive(Debug, Clone, Serialize)]
pub struct TruthObject {
    pub name: &'static str,
    pub kind: Kind,
    /// Site frame (north, east), m.
    pub centre_m: [f64; 2],
    /// Volume at the start and its rate, m^3 and m^3/h (while it exists).
    pub volume0_m3: f64,
    pub rate_m3_per_h: f64,
    /// Exists from / until these hours after the start.
    pub from_h: f64,
    pub until_h: f64,
}

const OBJECTS: [TruthObject; 4] = [
    TruthObject {
        name: "fed-heap",
        kind: Kind::Heap,
        centre_m: [0.35, 0.35],
        volume0_m3: 0.008,
        rate_m3_per_h: 0.002,
        from_h: 0.0,
        until_h: FOREVER_H,
    },
    TruthObject {
        name: "widening-pit",
        kind: Kind::Pit,
        centre_m: [-0.3, -0.45],
        volume0_m3: 0.004,
        rate_m3_per_h: 0.001,
        from_h: 0.0,
        until_h: FOREVER_H,
    },
    TruthObject {
        name: "hauled-heap",
        kind: Kind::Heap,
        centre_m: [0.3, -0.5],
        volume0_m3: 0.006,
        rate_m3_per_h: 0.0,
        from_h: 0.0,
        until_h: 3.0,
    },
    TruthObject {
        name: "new-heap",
        kind: Kind::Heap,
        centre_m: [-0.35, 0.4],
        volume0_m3: 0.005,
        rate_m3_per_h: 0.0,
        from_h: 3.0,
        until_h: FOREVER_H,
    },
];

/// Hours that outlast any survey.
const FOREVER_H: f64 = 1.0e6;

/// Pit walls stand at 80 % of the repose slope; its depth stays 6 cm while its floor widens.
const PIT_DEPTH_M: f64 = 0.06;

fn shape(o: &TruthObject, v: f64) -> Shape {
    let t = REPOSE_DEG.to_radians().tan();
    match o.kind {
        Kind::Heap | Kind::Object => {
            let h = (3.0 * v * t * t / std::f64::consts::PI).cbrt();
            Shape::Cone { radius_m: h / t, height_m: h }
        }
        Kind::Pit => {
            // V = pi D (R^2 + R r + r^2) / 3 with R = r + D / slope: solve for the floor radius r.
            let (d, run) = (PIT_DEPTH_M, PIT_DEPTH_M / (0.8 * t));
            let (a, b, c) = (3.0, 3.0 * run, run * run - 3.0 * v / (std::f64::consts::PI * d));
            let r = (-b + (b * b - 4.0 * a * c).sqrt()) / (2.0 * a);
            Shape::Frustum { radius_m: r + run, top_radius_m: r.max(0.0), height_m: d }
        }
    }
}

/// The site at `hours` after the start: the scene (world x north, y west) and each object's volume.
pub fn site_at(hours: f64) -> (Scene, Vec<(&'static str, Kind, f64)>) {
    let mut heaps = Vec::new();
    let mut truth = Vec::new();
    for (i, o) in OBJECTS.iter().enumerate() {
        if hours < o.from_h || hours >= o.until_h {
            continue;
        }
        let v = o.volume0_m3 + o.rate_m3_per_h * (hours - o.from_h);
        heaps.push(Heap {
            id: i as u16 + 1,
            centre_m: [o.centre_m[0], -o.centre_m[1]],
            shape: shape(o, v),
            material: "sand".into(),
            kind: o.kind,
        });
        truth.push((o.name, o.kind, v));
    }
    let scene = Scene {
        camera: camera().spec,
        camera_height_m: HEIGHT_M,
        tilt_x_deg: 0.0,
        tilt_y_deg: 0.0,
        ground_slope: [0.0, 0.0],
        heaps,
        noise: camera().noise,
        holes: vec![],
        depth_scale: 1000.0,
        max_range_m: 15.0,
        swells: Vec::new(),
        noise_corr_px: 0.0,
    };
    (scene, truth)
}

/// A ZED Mini at 1280x720.
fn camera() -> SimCamera {
    SimCamera {
        spec: CameraSpec::centred(1280, 720, 85.0),
        noise: Some(StereoSpec { sigma_disparity_px: 0.2, baseline_m: 0.063 }),
        rate_hz: 15.0,
    }
}

#[derive(Serialize)]
struct HoverTruth<'a> {
    flight: String,
    t_us: u64,
    hours: f64,
    objects: Vec<TruthVolume<'a>>,
}

#[derive(Serialize)]
struct TruthVolume<'a> {
    name: &'a str,
    kind: Kind,
    volume_m3: f64,
}

#[derive(Serialize)]
struct SequenceTruth<'a> {
    preset: &'a str,
    objects: &'a [TruthObject],
    hovers: Vec<(String, u64)>,
}

/// Writes every hover of the sequence under `out` (in survey order) and `out/sequence.json`; returns
/// the dataset folders in order.
pub fn write(out: &Path, seed: u64, frames: u32) -> Result<Vec<PathBuf>> {
    let cam = camera();
    let mut dirs = Vec::new();
    let mut hovers = Vec::new();
    for (f, &(hours0, origin, yaw_deg)) in FLIGHTS.iter().enumerate() {
        let uuid = (0x7a1u64 << 48) | ((seed & 0xffff) << 32) | (f as u64 + 1);
        for (h, &(at, minutes)) in HOVERS.iter().enumerate() {
            let hours = hours0 + minutes / 60.0;
            let t_us = START_US + (hours0 * 3600.0) as u64 * 1_000_000 + (minutes * 60.0) as u64 * 1_000_000;
            let (scene, truth) = site_at(hours);
            let dir = out.join(format!("flight-{}-hover-{}", f + 1, h + 1));
            let frames_dir = dir.join("frames");
            std::fs::create_dir_all(&frames_dir).with_context(|| format!("creating {}", frames_dir.display()))?;
            dataset::write_camera(&dir, &scene.camera_json())?;
            // The vehicle in the site frame, then in this flight's local frame.
            let site_pos = [at[0], at[1]];
            let local = [site_pos[0] - origin[0], site_pos[1] - origin[1], -HEIGHT_M];
            let yaw = yaw_deg.to_radians();
            // The camera renders in the site's world frame.
            let pose = camera_pose([site_pos[0], site_pos[1], -HEIGHT_M], [0.0, 0.0, yaw]);
            for i in 0..frames {
                let depth = cam.render(&scene, &pose, seed.wrapping_mul(7919) ^ (t_us + u64::from(i)));
                let d: Vec<u16> = depth
                    .iter()
                    .map(|&z| (f64::from(z) * scene.depth_scale).round().clamp(0.0, 65535.0) as u16)
                    .collect();
                dataset::write_gray_png(
                    &frames_dir.join(format!("{i:06}.depth.png")),
                    cam.spec.width,
                    cam.spec.height,
                    &d,
                    true,
                )?;
            }
            let mut records = Vec::new();
            for k in 0..10u64 {
                let t = t_us + k * 100_000;
                let boot = (minutes * 60_000.0) as u32 + 600_000 + k as u32 * 100;
                records.push((
                    t,
                    MavMessage::FLIGHT_INFORMATION(FLIGHT_INFORMATION_DATA {
                        time_boot_ms: boot,
                        arming_time_utc: START_US + (hours0 * 3.6e9) as u64,
                        takeoff_time_utc: START_US + (hours0 * 3.6e9) as u64 + 5_000_000,
                        flight_uuid: uuid,
                        ..Default::default()
                    }),
                ));
                records.push((
                    t,
                    MavMessage::ATTITUDE(ATTITUDE_DATA { time_boot_ms: boot, yaw: yaw as f32, ..Default::default() }),
                ));
                records.push((
                    t,
                    MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                        time_boot_ms: boot,
                        x: local[0] as f32,
                        y: local[1] as f32,
                        z: local[2] as f32,
                        ..Default::default()
                    }),
                ));
            }
            std::fs::write(dir.join("telemetry.tlog"), talus_data::tlog::encode(&records))?;
            let flight = format!("uuid-{uuid:016x}");
            let t = HoverTruth {
                flight: flight.clone(),
                t_us,
                hours,
                objects: truth.iter().map(|&(name, kind, volume_m3)| TruthVolume { name, kind, volume_m3 }).collect(),
            };
            std::fs::write(dir.join("truth.json"), serde_json::to_string_pretty(&t)? + "\n")?;
            hovers.push((dir.display().to_string(), t_us));
            dirs.push(dir);
        }
    }
    let truth = SequenceTruth { preset: "changing-site", objects: &OBJECTS, hovers };
    std::fs::write(out.join("sequence.json"), serde_json::to_string_pretty(&truth)? + "\n")?;
    Ok(dirs)
}
