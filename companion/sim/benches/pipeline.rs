//! Whole-path benchmark (`cargo xtask bench`): one 1280x720 frame from a dataset folder through PNG
//! decode, geometric segmentation and measurement, split by stage.
use std::time::{Duration, Instant};
use talus_core::MeasureConfig;
use talus_data::dataset::Dataset;
use talus_measure::pipeline::{self, Depth, FrameRef};
use talus_measure::segment::{self, SegmentConfig};
use talus_sim::synth;

fn median(mut v: Vec<Duration>) -> f64 {
    v.sort();
    v[v.len() / 2].as_secs_f64() * 1e3
}

fn main() {
    let dir = std::env::temp_dir().join("talus-bench-pipeline");
    let mut p = synth::preset("test-bed-25l", 1).expect("preset");
    p.frames = 1;
    synth::write(&p, 1, &dir, true).expect("write dataset");
    // Segmentation is part of the path here: drop the synthesized mask.
    let _ = std::fs::remove_file(dir.join("frames/000000.mask.png"));
    let cfg = MeasureConfig::default();
    let (mut t_png, mut t_seg, mut t_meas, mut t_all) = (vec![], vec![], vec![], vec![]);
    let mut volume = 0.0;
    for _ in 0..20 {
        let t0 = Instant::now();
        let ds = Dataset::open(&dir).expect("dataset");
        let t1 = Instant::now();
        let empty = vec![0u16; ds.frames[0].depth.len()];
        let scale = ds.camera.depth_scale as f32;
        let f = FrameRef { depth: Depth::U16 { data: &ds.frames[0].depth, units_per_m: scale }, mask: &empty };
        let obs = pipeline::observation(ds.intrinsics, &f).expect("frame");
        let mask = segment::segment(&obs, &cfg.noise, &SegmentConfig::default()).expect("segments");
        let t2 = Instant::now();
        let f = FrameRef { depth: Depth::U16 { data: &ds.frames[0].depth, units_per_m: scale }, mask: &mask };
        let m = pipeline::measure_frames(ds.intrinsics, &[f], &cfg).expect("measure");
        let t3 = Instant::now();
        volume = m[0].volume_m3;
        t_png.push(t1 - t0);
        t_seg.push(t2 - t1);
        t_meas.push(t3 - t2);
        t_all.push(t3 - t0);
    }
    println!("whole path, one 1280x720 frame from a dataset folder, 20 runs, one core");
    println!("  volume {:.6} m3 (truth {:.6})", volume, p.scene.truth()[0].1);
    println!("  PNG decode + checks  median {:6.2} ms", median(t_png));
    println!("  geometric segmenter  median {:6.2} ms", median(t_seg));
    println!("  measurement (core)   median {:6.2} ms", median(t_meas));
    let all = median(t_all);
    println!(
        "  whole path           median {all:6.2} ms   target <= 30 ms -> {}",
        if all <= 30.0 { "met" } else { "NOT met" }
    );
}
