//! `talus demo`: the seed paper's test bed, synthesized and measured, against the truth.

use crate::pipeline::{self, Depth, FrameRef};
use crate::scene::{CameraSpec, Heap, NoiseSpec, Scene, Shape};
use anyhow::Result;
use talus_core::{Material, MeasureConfig, Repose};

/// One row of the demo table.
pub struct Row {
    pub litres: f64,
    pub truth_m3: f64,
    pub measured: talus_core::HeapMeasurement,
}

/// A mason-sand cone of `litres` at its angle of repose, under a ZED Mini at 1280x720 from 1 m.
pub fn test_bed_scene(litres: f64) -> Scene {
    let t = f64::from(Material::MasonSand.repose_deg()).to_radians().tan();
    let h = (3.0 * litres * 1e-3 * t * t / std::f64::consts::PI).cbrt();
    Scene {
        camera: CameraSpec::centred(1280, 720, 85.0),
        camera_height_m: 1.0,
        tilt_x_deg: 0.0,
        tilt_y_deg: 0.0,
        ground_slope: [0.0, 0.0],
        heaps: vec![Heap {
            id: 1,
            centre_m: [0.01, -0.02],
            shape: Shape::Cone { radius_m: h / t, height_m: h },
            material: "sand".into(),
        }],
        noise: Some(NoiseSpec { sigma_disparity_px: 0.2, baseline_m: 0.063 }),
        holes: vec![],
        depth_scale: 1000.0,
        max_range_m: 15.0,
    }
}

/// Renders `frames` hover frames of each test-bed heap and measures them.
pub fn run(frames: u64, mut progress: impl FnMut(&Row)) -> Result<Vec<Row>> {
    let mut rows = Vec::new();
    for litres in [4.0, 5.0, 10.0, 15.0, 20.0, 25.0] {
        let s = test_bed_scene(litres);
        let k = pipeline::intrinsics(&s.camera)?;
        let rendered: Vec<_> = (0..frames).map(|i| s.render(1000 + i)).collect();
        // 16-bit millimetre PNG depth, as a recording would hold it.
        let mm: Vec<Vec<u16>> = rendered
            .iter()
            .map(|f| f.depth_m.iter().map(|&z| (f64::from(z) * 1000.0).round().clamp(0.0, 65535.0) as u16).collect())
            .collect();
        let refs: Vec<_> = rendered
            .iter()
            .zip(&mm)
            .map(|(f, d)| FrameRef { depth: Depth::U16 { data: d, units_per_m: 1000.0 }, mask: &f.mask })
            .collect();
        let cfg = MeasureConfig { repose: Repose::Material(Material::MasonSand), ..MeasureConfig::default() };
        let measured = pipeline::measure_frames(k, &refs, &cfg)?.remove(0);
        let row = Row { litres, truth_m3: s.truth()[0].1, measured };
        progress(&row);
        rows.push(row);
    }
    Ok(rows)
}
