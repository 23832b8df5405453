//! Scene presets and writing a synthesized scene as a dataset folder with `truth.json`.

use crate::scene::{CameraSpec, Heap, HoleSpec, Kind, Scene, Shape, StereoSpec, Swell};
use anyhow::{Context, Result};
use serde::Serialize;
use std::path::Path;
use talus_core::Material;
use talus_data::dataset::{self, InputError};

/// A scene plus how to record it.
pub struct Preset {
    pub name: String,
    pub scene: Scene,
    /// Hover frames to write.
    pub frames: u32,
    /// Erode (negative: dilate) each heap's written mask by this many pixels: an imperfect detector.
    pub mask_erode_px: i32,
    /// Frames from a survey pattern instead of a hover: one per shot, each from where the vehicle
    /// was, with the drifting telemetry in `telemetry.tlog` and the capture times in `frames.jsonl`.
    pub survey: Option<crate::survey::Pattern>,
}

/// Names `talus synth --preset` accepts: the lab's, then the yard's (`field-*`).
pub const PRESETS: [&str; 19] = [
    "test-bed-4l",
    "test-bed-5l",
    "test-bed-10l",
    "test-bed-15l",
    "test-bed-20l",
    "test-bed-25l",
    "irregular-masks",
    "holes",
    "tilt-slope",
    "two-heaps",
    "windrow-vga",
    "yard",
    "pits",
    "field-rough-8m",
    "field-three-15m",
    "field-container-12m",
    "field-swell-720p",
    "field-coal-30m",
    "field-big-pile",
];

/// The field presets: yard piles from survey heights, what `cargo xtask accuracy` holds to the field
/// targets (the `field-*` end of [`PRESETS`]).
pub const FIELD_PRESETS: &[&str] = PRESETS.as_slice().split_at(13).1;

/// A ZED 2-class camera over a yard: 12 cm baseline, 84 deg across (f 1060 px at 1080p), 0.1 px of
/// disparity noise correlated over the matcher's 5 px window, looking straight down from `height_m`.
fn field_scene(width: u32, height: u32, height_m: f64, heaps: Vec<Heap>) -> Scene {
    Scene {
        camera: CameraSpec::centred(width, height, 84.3),
        camera_height_m: height_m,
        tilt_x_deg: 0.0,
        tilt_y_deg: 0.0,
        ground_slope: [0.0, 0.0],
        heaps,
        noise: Some(StereoSpec { sigma_disparity_px: 0.1, baseline_m: 0.12 }),
        holes: vec![],
        depth_scale: 1000.0,
        max_range_m: 3.0 * height_m,
        swells: Vec::new(),
        noise_corr_px: 5.0,
    }
}

/// A yard pile: a cone of `m3` at the material's repose, on an irregular footprint, rough.
fn yard_pile(id: u16, centre_m: [f64; 2], m3: f64, material: Material, seed: u64) -> Heap {
    let deg = f64::from(material.repose_deg());
    let t = deg.to_radians().tan();
    let mut rng = crate::scene::Rng::new(seed ^ u64::from(id).wrapping_mul(0x51_7CC1));
    // Radius of the cone of that volume; the footprint a hexagon-ish polygon around it (its volume is
    // whatever the polygon gives: the truth is computed, not assumed).
    let r = (3.0 * m3 / (std::f64::consts::PI * t)).cbrt();
    let vertices_m: Vec<[f64; 2]> = (0..7)
        .map(|k| {
            let a = f64::from(k) / 7.0 * std::f64::consts::TAU + 0.3 * (rng.uniform() - 0.5);
            let rr = r * (1.0 + 0.25 * (rng.uniform() - 0.5));
            [rr * a.cos(), rr * a.sin()]
        })
        .collect();
    let base = Shape::Irregular { vertices_m, repose_deg: deg };
    let shape = Shape::Rough {
        base: Box::new(base),
        amplitude_m: 0.04 * r,
        wavelength_m: 0.6 * r,
        phase: rng.uniform() * std::f64::consts::TAU,
    };
    Heap { id, centre_m, shape, material: material.name().into(), kind: Kind::Heap }
}

/// A 20 ft shipping container (6.06 x 2.44 x 2.59 m), walls rising over 5 cm.
fn container(id: u16, centre_m: [f64; 2]) -> Heap {
    Heap {
        id,
        centre_m,
        shape: Shape::Block { half_x_m: 3.03, half_y_m: 1.22, height_m: 2.59, edge_m: 0.05 },
        material: "container".into(),
        kind: Kind::Object,
    }
}

fn repose_cone(litres: f64, deg: f64) -> Shape {
    let t = deg.to_radians().tan();
    let h = (3.0 * litres * 1e-3 * t * t / std::f64::consts::PI).cbrt();
    Shape::Cone { radius_m: h / t, height_m: h }
}

fn zed_720p_scene(heaps: Vec<Heap>) -> Scene {
    Scene {
        camera: CameraSpec::centred(1280, 720, 85.0),
        camera_height_m: 1.0,
        tilt_x_deg: 0.0,
        tilt_y_deg: 0.0,
        ground_slope: [0.0, 0.0],
        heaps,
        noise: Some(StereoSpec { sigma_disparity_px: 0.2, baseline_m: 0.063 }),
        holes: vec![],
        depth_scale: 1000.0,
        max_range_m: 15.0,
        swells: Vec::new(),
        noise_corr_px: 0.0,
    }
}

fn heap(id: u16, centre_m: [f64; 2], shape: Shape) -> Heap {
    Heap { id, centre_m, shape, material: Material::MasonSand.name().into(), kind: Kind::Heap }
}

/// Builds a preset by name; `seed` varies placement slightly (and the noise, at render time).
pub fn preset(name: &str, seed: u64) -> Result<Preset> {
    let mut rng = crate::scene::Rng::new(seed.wrapping_mul(0x9E37_79B9).wrapping_add(17));
    let mut jitter = |s: f64| (rng.uniform() - 0.5) * 2.0 * s;
    let mason = f64::from(Material::MasonSand.repose_deg());
    let p = |scene, frames, erode| Preset { name: name.to_string(), scene, frames, mask_erode_px: erode, survey: None };
    if let Some(l) =
        name.strip_prefix("test-bed-").and_then(|s| s.strip_suffix('l')).and_then(|s| s.parse::<f64>().ok())
    {
        let s = zed_720p_scene(vec![heap(1, [jitter(0.03), jitter(0.03)], repose_cone(l, mason))]);
        return Ok(p(s, 3, 0));
    }
    Ok(match name {
        "irregular-masks" => {
            let shape = Shape::Irregular {
                vertices_m: vec![[-0.32, -0.18], [0.1, -0.3], [0.34, -0.05], [0.2, 0.27], [-0.12, 0.3], [-0.3, 0.12]],
                repose_deg: mason,
            };
            p(zed_720p_scene(vec![heap(1, [jitter(0.02), jitter(0.02)], shape)]), 3, 3)
        }
        "holes" => {
            let mut s = zed_720p_scene(vec![heap(1, [0.0, 0.0], repose_cone(15.0, mason))]);
            let k = s.camera;
            // Specular patches on the flanks (no depth, mask still set).
            s.holes = vec![
                HoleSpec { u: k.cx + 90.0 + jitter(10.0), v: k.cy - 40.0, radius_px: 22.0 },
                HoleSpec { u: k.cx - 120.0, v: k.cy + 60.0 + jitter(10.0), radius_px: 16.0 },
                HoleSpec { u: k.cx + 20.0, v: k.cy + 150.0, radius_px: 12.0 },
            ];
            p(s, 3, 0)
        }
        "tilt-slope" => {
            let mut s = zed_720p_scene(vec![heap(1, [0.0, 0.0], repose_cone(12.0, mason))]);
            s.tilt_x_deg = 12.0;
            s.tilt_y_deg = -5.0;
            s.ground_slope = [0.06, -0.04];
            let c = s.look_point_m();
            s.heaps[0].centre_m = [c[0] + jitter(0.03), c[1] + jitter(0.03)];
            p(s, 3, 0)
        }
        "two-heaps" => {
            let a = repose_cone(8.0, mason);
            let b = repose_cone(5.0, mason);
            let (ra, rb) = (a.reach_m(), b.reach_m());
            // Toes nearly touching: 1 cm apart.
            let s =
                zed_720p_scene(vec![heap(1, [-rb - 0.005, jitter(0.02)], a), heap(2, [ra + 0.005, jitter(0.02)], b)]);
            p(s, 3, 0)
        }
        "windrow-vga" => {
            let t = mason.to_radians().tan();
            let mut s = zed_720p_scene(vec![heap(
                1,
                [jitter(0.02), jitter(0.02)],
                Shape::Windrow { radius_m: 0.2, height_m: 0.2 * t, length_m: 0.45 },
            )]);
            s.camera = CameraSpec::centred(672, 376, 85.0);
            p(s, 3, 0)
        }
        "yard" => {
            let mut s = zed_720p_scene(vec![Heap {
                id: 1,
                centre_m: [jitter(0.2), jitter(0.2)],
                shape: repose_cone(20_000.0, f64::from(Material::Gravel.repose_deg())),
                material: Material::Gravel.name().into(),
                kind: Kind::Heap,
            }]);
            s.camera_height_m = 8.0;
            s.noise = Some(StereoSpec { sigma_disparity_px: 0.2, baseline_m: 0.12 });
            s.max_range_m = 20.0;
            p(s, 3, 0)
        }
        "pits" => {
            // A dug pit with a flat floor whose middle holds water (no depth there), a cone-shaped
            // washout, and a heap beside them.
            let t = mason.to_radians().tan();
            let floor = Shape::Frustum { radius_m: 0.26, top_radius_m: 0.13, height_m: 0.13 * t * 0.9 };
            let washout = Shape::Cone { radius_m: 0.16, height_m: 0.16 * t * 0.8 };
            let mut pit = heap(1, [-0.42 + jitter(0.02), 0.05 + jitter(0.02)], floor);
            pit.kind = Kind::Pit;
            let mut cone = heap(2, [0.05 + jitter(0.02), -0.2 + jitter(0.02)], washout);
            cone.kind = Kind::Pit;
            let mut s = zed_720p_scene(vec![pit, cone, heap(3, [0.45, 0.12 + jitter(0.02)], repose_cone(8.0, mason))]);
            let k = s.camera;
            // The water: the floor's middle, as the camera sees it (depth 1 m + the pit's depth).
            let [x, y] = s.heaps[0].centre_m;
            let z = s.camera_height_m + 0.13 * t * 0.9;
            s.holes = vec![HoleSpec { u: k.cx + k.fx * x / z, v: k.cy - k.fy * y / z, radius_px: k.fx * 0.08 / z }];
            p(s, 3, 0)
        }
        "field-rough-8m" => {
            // One rough 28 m3 gravel pile from 8 m on a gently sloped yard.
            let mut s = field_scene(
                1920,
                1080,
                8.0,
                vec![yard_pile(1, [jitter(0.3), jitter(0.3)], 28.0, Material::Gravel, seed)],
            );
            s.ground_slope = [0.015, -0.01];
            p(s, 5, 0)
        }
        "field-three-15m" => {
            // Three 20-30 m3 piles from 15 m on a sloped, swelling yard; two of them touching.
            let piles = vec![
                yard_pile(1, [-7.0 + jitter(0.3), 2.5 + jitter(0.3)], 22.0, Material::Gravel, seed),
                yard_pile(2, [-0.6 + jitter(0.2), -1.0], 30.0, Material::CrushedStone, seed),
                yard_pile(3, [4.4 + jitter(0.2), -1.2], 25.0, Material::CrushedStone, seed),
            ];
            let mut s = field_scene(1920, 1080, 15.0, piles);
            s.ground_slope = [0.03, 0.01];
            s.swells = vec![Swell { centre_m: [6.0, 6.0], sigma_m: 7.0, height_m: 0.35 }];
            p(s, 5, 0)
        }
        "field-container-12m" => {
            // A 40 m3 sand pile beside a shipping container, from 12 m.
            let piles = vec![
                yard_pile(1, [-3.5 + jitter(0.3), jitter(0.3)], 40.0, Material::DrySand, seed),
                container(2, [5.0, 1.0 + jitter(0.3)]),
            ];
            let mut s = field_scene(1920, 1080, 12.0, piles);
            s.ground_slope = [-0.01, 0.02];
            p(s, 5, 0)
        }
        "field-swell-720p" => {
            // A 720p camera at 10 m over a yard that swells and dips under two piles.
            let piles = vec![
                yard_pile(1, [-3.0 + jitter(0.3), 1.0], 15.0, Material::Gravel, seed),
                yard_pile(2, [3.2 + jitter(0.3), -0.8], 35.0, Material::DrySand, seed),
            ];
            let mut s = field_scene(1280, 720, 10.0, piles);
            s.swells = vec![
                Swell { centre_m: [-2.0, -4.0], sigma_m: 5.0, height_m: 0.4 },
                Swell { centre_m: [5.0, 4.0], sigma_m: 4.0, height_m: -0.3 },
            ];
            p(s, 5, 0)
        }
        "field-coal-30m" => {
            // A 1500 m3 coal pile from 30 m: sigma_z 0.7 m a pixel.
            let s = field_scene(
                1920,
                1080,
                30.0,
                vec![yard_pile(1, [jitter(1.0), jitter(1.0)], 1500.0, Material::Coal, seed)],
            );
            p(s, 5, 0)
        }
        "field-big-pile" => {
            // A 600 m3 gravel pile about 20 m across, 6 m tall, on a sloped, swelling yard: wider than
            // the 720p camera's view from 14 m, flown in two lines of eight shots (57 % overlap
            // across, 70 % along on the ground) with the reported position drifting 5 cm/sqrt(s).
            let piles = vec![yard_pile(1, [jitter(0.5), jitter(0.5)], 600.0, Material::Gravel, seed)];
            let mut s = field_scene(1280, 720, 14.0, piles);
            s.ground_slope = [0.012, -0.008];
            s.swells = vec![Swell { centre_m: [8.0, -10.0], sigma_m: 6.0, height_m: 0.3 }];
            let survey = crate::survey::Pattern {
                north_m: [-14.0, 14.0],
                east_m: [-5.5, 5.5],
                along_m: 4.0,
                across_m: 11.0,
                height_m: 14.0,
                speed_ms: 2.0,
                pause_s: 1.0,
                drift_m_per_sqrt_s: 0.05,
                drift_z_m_per_sqrt_s: 0.02,
                sway_rad: 1.5f64.to_radians(),
                att_noise_rad: 0.1f64.to_radians(),
            };
            let shots = survey.waypoints().len() as u32;
            Preset { survey: Some(survey), ..p(s, shots, 0) }
        }
        _ => return Err(InputError(format!("unknown preset {name:?}; presets: {}", PRESETS.join(", "))).into()),
    })
}

#[derive(Serialize)]
struct TruthHeap<'a> {
    id: u16,
    kind: crate::scene::Kind,
    volume_m3: f64,
    material: &'a str,
    #[serde(flatten)]
    shape: &'a Shape,
}

#[derive(Serialize)]
struct Truth<'a> {
    preset: &'a str,
    seed: u64,
    heaps: Vec<TruthHeap<'a>>,
    /// A survey's true camera poses, frame by frame (the telemetry drifts away from them).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    shots: Vec<TruthShot>,
}

#[derive(Serialize)]
struct TruthShot {
    frame: u32,
    ned_m: [f64; 3],
    attitude_rad: [f64; 3],
}

fn erode(mask: &[u16], w: usize, h: usize, r: i32) -> Vec<u16> {
    if r == 0 {
        return mask.to_vec();
    }
    let rr = r.unsigned_abs() as i64;
    let mut out = mask.to_vec();
    for v in 0..h as i64 {
        for u in 0..w as i64 {
            let i = (v as usize) * w + u as usize;
            let probe = |f: &mut dyn FnMut(u16)| {
                for dv in -rr..=rr {
                    for du in -rr..=rr {
                        let (x, y) = (u + du, v + dv);
                        if x >= 0 && y >= 0 && x < w as i64 && y < h as i64 {
                            f(mask[(y as usize) * w + x as usize]);
                        }
                    }
                }
            };
            if r > 0 && mask[i] != 0 {
                let mut keep = true;
                probe(&mut |m| keep &= m == mask[i]);
                if !keep {
                    out[i] = 0;
                }
            } else if r < 0 && mask[i] == 0 {
                let mut found = 0;
                probe(&mut |m| {
                    if m != 0 {
                        found = m;
                    }
                });
                out[i] = found;
            }
        }
    }
    out
}

/// Renders the preset's frames into `out` as a dataset, with `scene.json` and `truth.json`; with
/// `masks`, each frame's heap masks too (the renderer's truth: without them `talus measure` detects the
/// heaps itself, as it would on a user's data). Objects (containers) are never masked as heaps.
pub fn write(preset: &Preset, seed: u64, out: &Path, masks: bool) -> Result<()> {
    let s = &preset.scene;
    let frames_dir = out.join("frames");
    std::fs::create_dir_all(&frames_dir).with_context(|| format!("creating {}", frames_dir.display()))?;
    let k = s.camera;
    dataset::write_camera(out, &s.camera_json())?;
    let seeds: Vec<u64> = (0..preset.frames).map(|f| seed.wrapping_mul(1000).wrapping_add(u64::from(f))).collect();
    let objects: Vec<u16> = s.heaps.iter().filter(|h| h.kind == Kind::Object).map(|h| h.id).collect();
    let write_frame = |f: usize, frame: crate::scene::Frame| -> Result<()> {
        let depth: Vec<u16> =
            frame.depth_m.iter().map(|&z| (f64::from(z) * s.depth_scale).round().clamp(0.0, 65535.0) as u16).collect();
        dataset::write_gray_png(&frames_dir.join(format!("{f:06}.depth.png")), k.width, k.height, &depth, true)?;
        if masks {
            let heaps_only: Vec<u16> = frame.mask.iter().map(|&m| if objects.contains(&m) { 0 } else { m }).collect();
            let mask = erode(&heaps_only, k.width as usize, k.height as usize, preset.mask_erode_px);
            let wide = mask.iter().any(|&m| m > 255);
            dataset::write_gray_png(&frames_dir.join(format!("{f:06}.mask.png")), k.width, k.height, &mask, wide)?;
        }
        Ok(())
    };
    // PNG compression is most of the time at 1080p: one frame per core.
    let frames = match preset.survey {
        None => s.render_hover(&seeds),
        Some(pattern) => write_flight(out, s, &pattern, seed, &seeds)?,
    };
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut frames: Vec<_> = frames.into_iter().enumerate().collect();
    while !frames.is_empty() {
        let batch: Vec<_> = frames.drain(..cores.min(frames.len())).collect();
        std::thread::scope(|sc| {
            let jobs: Vec<_> = batch.into_iter().map(|(f, frame)| sc.spawn(move || write_frame(f, frame))).collect();
            jobs.into_iter()
                .try_for_each(|j| j.join().unwrap_or_else(|_| Err(anyhow::anyhow!("writing a frame panicked"))))
        })?;
    }
    std::fs::write(out.join("scene.json"), serde_json::to_string_pretty(s)? + "\n")?;
    let shots = preset.survey.map_or_else(Vec::new, |p| {
        (0u32..)
            .zip(p.fly(seed).shots)
            .map(|(frame, s)| TruthShot { frame, ned_m: s.truth.ned_m, attitude_rad: s.truth.attitude_rad })
            .collect()
    });
    let truth = Truth {
        preset: &preset.name,
        seed,
        shots,
        heaps: s
            .heaps
            .iter()
            .map(|h| TruthHeap {
                id: h.id,
                kind: h.kind,
                volume_m3: h.shape.volume_m3(),
                material: &h.material,
                shape: &h.shape,
            })
            .collect(),
    };
    std::fs::write(out.join("truth.json"), serde_json::to_string_pretty(&truth)? + "\n")?;
    Ok(())
}

/// A survey preset's frames, each rendered from its shot's true pose, and what the recording beside
/// them says: `telemetry.tlog` (the reported, drifting poses at 10 Hz) and `frames.jsonl` (when each
/// frame was captured).
fn write_flight(
    out: &Path,
    s: &Scene,
    pattern: &crate::survey::Pattern,
    seed: u64,
    seeds: &[u64],
) -> Result<Vec<crate::scene::Frame>> {
    use mavlink::dialects::common::{ATTITUDE_DATA, LOCAL_POSITION_NED_DATA, MavMessage};
    let flight = pattern.fly(seed);
    let mut records = Vec::with_capacity(2 * flight.telemetry.len());
    for &(t_us, pose) in &flight.telemetry {
        let [x, y, z] = pose.ned_m.map(|v| v as f32);
        let [roll, pitch, yaw] = pose.attitude_rad.map(|v| v as f32);
        let boot_ms = (t_us.saturating_sub(crate::scene::EPOCH_US) / 1000) as u32;
        let pos = LOCAL_POSITION_NED_DATA { time_boot_ms: boot_ms, x, y, z, ..Default::default() };
        records.push((t_us, MavMessage::LOCAL_POSITION_NED(pos)));
        let att = ATTITUDE_DATA { time_boot_ms: boot_ms, roll, pitch, yaw, ..Default::default() };
        records.push((t_us, MavMessage::ATTITUDE(att)));
    }
    std::fs::write(out.join("telemetry.tlog"), talus_data::tlog::encode(&records))
        .with_context(|| format!("writing {}", out.join("telemetry.tlog").display()))?;
    let mut stamps = String::new();
    for (i, shot) in flight.shots.iter().enumerate() {
        let t = talus_data::Micros(shot.captured_us);
        let stamp = talus_data::recording::FrameStamp { index: i as u32, t_us: t, captured_us: t };
        stamps += &(serde_json::to_string(&stamp)? + "\n");
    }
    std::fs::write(out.join("frames.jsonl"), stamps)?;
    Ok(flight
        .shots
        .iter()
        .zip(seeds)
        .flat_map(|(shot, &seed)| {
            let pose = crate::camera::camera_pose(shot.truth.ned_m, shot.truth.attitude_rad);
            s.render_from(pose.rows, pose.centre_m, &[seed])
        })
        .collect())
}

/// Writes what a side-by-side stereo camera would have recorded over the preset's hover into
/// `out/stereo/`: the rig's ZED factory file `SN<serial>.conf` and `sbs.avi` (both eyes side by side,
/// MJPG, `frames` frames at `res`). Needs the `opencv` feature. Returns the two paths.
pub fn write_stereo(
    preset: &Preset,
    seed: u64,
    out: &Path,
    res: talus_stereo::calib::Resolution,
    frames: u32,
) -> Result<(std::path::PathBuf, std::path::PathBuf)> {
    #[cfg(feature = "opencv")]
    {
        let rig = crate::render::SyntheticRig::default();
        let dir = out.join("stereo");
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        let conf = dir.join(format!("SN{}.conf", rig.serial));
        std::fs::write(&conf, rig.conf_text()).with_context(|| format!("writing {}", conf.display()))?;
        let video = dir.join("sbs.avi");
        let calib = rig.calib(res)?;
        let pairs: Vec<_> = (0..frames)
            .map(|f| {
                crate::render::render_pair(
                    &preset.scene,
                    &calib,
                    STEREO_TEXTURE_M,
                    STEREO_SENSOR_NOISE_GREY,
                    seed.wrapping_mul(1000).wrapping_add(u64::from(f)),
                )
            })
            .collect();
        talus_stereo::live::write_side_by_side(&video, &pairs, 15.0)?;
        Ok((conf, video))
    }
    #[cfg(not(feature = "opencv"))]
    {
        let _ = (preset, seed, out, res, frames);
        Err(InputError("--stereo writes its video through OpenCV: build talus with --features opencv".into()).into())
    }
}

/// Finest texture on synthetic stereo scenes: a few pixels' footprint at survey heights, like sand.
pub const STEREO_TEXTURE_M: f64 = 0.006;
/// Sensor noise of synthetic stereo images, grey levels (1 sigma).
pub const STEREO_SENSOR_NOISE_GREY: f64 = 2.0;

/// `talus synth OUT --preset NAME`: writes the preset (or the changing site's hovers) under `out`, with
/// the stereo camera's video and calibration at `stereo` resolution when asked; says what it wrote.
pub fn write_preset(
    out: &Path,
    preset: &str,
    seed: u64,
    stereo: Option<talus_stereo::calib::Resolution>,
    masks: bool,
    say: &mut dyn std::io::Write,
) -> Result<()> {
    if preset == "changing-site" {
        let dirs = crate::sequence::write(out, seed, 2)?;
        writeln!(
            say,
            "wrote {} hovers of a changing site under {} (sequence.json has the truth):",
            dirs.len(),
            out.display()
        )?;
        for d in &dirs {
            writeln!(say, "  {}", d.display())?;
        }
        return Ok(());
    }
    let p = self::preset(preset, seed)?;
    write(&p, seed, out, masks)?;
    let with = if masks { ", the renderer's masks" } else { "" };
    writeln!(say, "wrote {} ({} frames{with}, truth.json)", out.display(), p.frames)?;
    if let Some(res) = stereo {
        let (conf, video) = write_stereo(&p, seed, out, res, p.frames)?;
        writeln!(say, "stereo: {} and {}", video.display(), conf.display())?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_field_presets_are_the_field_names() {
        let named: Vec<&str> = PRESETS.iter().copied().filter(|p| p.starts_with("field-")).collect();
        assert_eq!(named, FIELD_PRESETS);
    }
}
