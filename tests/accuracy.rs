//! Analytic shapes through the renderer and the core: nadir and tilted up to 15 degrees, flat and
//! sloped ground, without and with ZED Mini stereo noise at 1280x720 from about 1 m; the same shapes
//! dug in as pits, held to the same targets.

use talus_core::MeasureConfig;
use talus_measure::pipeline::{self, Depth, FrameRef};
use talus_sim::scene::{CameraSpec, Heap, Kind, Scene, Shape, StereoSpec};

pub fn scene_of(kind: Kind, shape: Shape, tilt_deg: f64, slope: [f64; 2], noise: bool) -> Scene {
    let mut s = Scene {
        camera: CameraSpec::centred(1280, 720, 85.0),
        camera_height_m: 1.0,
        tilt_x_deg: tilt_deg,
        tilt_y_deg: 0.4 * tilt_deg,
        ground_slope: slope,
        heaps: vec![Heap { id: 1, centre_m: [0.02, -0.03], shape, material: "sand".into(), kind }],
        noise: noise.then_some(StereoSpec { sigma_disparity_px: 0.2, baseline_m: 0.063 }),
        holes: vec![],
        depth_scale: 1000.0,
        max_range_m: 15.0,
        swells: Vec::new(),
        noise_corr_px: 0.0,
    };
    let c = s.look_point_m();
    s.heaps[0].centre_m = [c[0] + 0.02, c[1] - 0.03];
    s
}

/// Measures with the noise model the scene was rendered with (none: a noise-free camera).
pub fn measure(s: &Scene, frames: u64) -> talus_core::HeapMeasurement {
    let k = s.camera.intrinsics().unwrap();
    let rendered: Vec<_> = (0..frames).map(|i| s.render(i)).collect();
    let refs: Vec<_> = rendered.iter().map(|f| FrameRef { depth: Depth::F32(&f.depth_m), mask: &f.mask }).collect();
    let mut cfg = MeasureConfig::default();
    cfg.noise.sigma_disparity_px = s.noise.map_or(0.0, |n| n.sigma_disparity_px as f32);
    pipeline::measure_frames(k, &refs, &cfg).unwrap().remove(0)
}

pub fn shapes() -> Vec<(&'static str, Shape)> {
    let t34 = 34f64.to_radians().tan();
    vec![
        ("cone", Shape::Cone { radius_m: 0.33, height_m: 0.33 * t34 }),
        ("frustum", Shape::Frustum { radius_m: 0.33, top_radius_m: 0.1, height_m: 0.23 * t34 }),
        ("cap", Shape::Cap { radius_m: 0.3, height_m: 0.12 }),
        ("paraboloid", Shape::Paraboloid { radius_m: 0.3, height_m: 0.15 }),
        ("windrow", Shape::Windrow { radius_m: 0.2, height_m: 0.2 * t34, length_m: 0.4 }),
        (
            "irregular",
            Shape::Irregular {
                vertices_m: vec![[-0.3, -0.2], [0.25, -0.25], [0.3, 0.1], [0.0, 0.28], [-0.25, 0.15]],
                repose_deg: 34.0,
            },
        ),
    ]
}

fn check(tilt: f64, slope: [f64; 2], noise: bool, frames: u64, limit: f64) {
    check_kind(Kind::Heap, tilt, slope, noise, frames, limit);
}

fn check_kind(kind: Kind, tilt: f64, slope: [f64; 2], noise: bool, frames: u64, limit: f64) {
    let _one = crate::support::exclusive();
    let mut worst = 0.0f64;
    let mut report = String::new();
    for (name, shape) in shapes() {
        let s = scene_of(kind, shape, tilt, slope, noise);
        let truth = s.truth()[0].1;
        let m = measure(&s, frames);
        let want = if kind == Kind::Pit { talus_core::ObjectKind::Pit } else { talus_core::ObjectKind::Heap };
        assert_eq!(m.kind, want, "{name}: measured as a {}", m.kind.name());
        let err = (m.volume_m3 - truth) / truth;
        report += &format!(
            "{name:<11} truth {truth:.6} measured {:.6} error {:+.4} % sigma {:.4} %\n",
            m.volume_m3,
            100.0 * err,
            100.0 * m.sigma_m3 / truth
        );
        worst = worst.max(err.abs());
    }
    println!("{kind:?}: tilt {tilt} slope {slope:?} noise {noise} frames {frames}\n{report}");
    assert!(worst < limit, "worst |error| {:.4} % > {:.2} %\n{report}", 100.0 * worst, 100.0 * limit);
}

#[test]
fn noise_free_nadir_flat_within_0_2_percent() {
    check(0.0, [0.0, 0.0], false, 1, 0.002);
}

#[test]
fn noise_free_tilted_sloped_within_0_2_percent() {
    check(15.0, [0.08, -0.05], false, 1, 0.002);
}

#[test]
fn zed_mini_noise_at_1m_within_0_2_percent() {
    check(0.0, [0.0, 0.0], true, 1, 0.002);
}

/// Single tilted frames scatter by about their reported sigma (0.25 %); a hover fuses frames.
#[test]
fn zed_mini_noise_tilted_sloped_hover_within_0_2_percent() {
    check(10.0, [0.05, 0.03], true, 3, 0.002);
}

#[test]
fn pits_noise_free_nadir_and_tilted_sloped_within_0_2_percent() {
    check_kind(Kind::Pit, 0.0, [0.0, 0.0], false, 1, 0.002);
    check_kind(Kind::Pit, 15.0, [0.08, -0.05], false, 1, 0.002);
}

#[test]
fn pits_zed_mini_noise_at_1m_within_0_2_percent() {
    check_kind(Kind::Pit, 0.0, [0.0, 0.0], true, 1, 0.002);
}

#[test]
fn pits_zed_mini_noise_tilted_sloped_hover_within_0_2_percent() {
    check_kind(Kind::Pit, 10.0, [0.05, 0.03], true, 3, 0.002);
}
