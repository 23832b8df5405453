//! Stereo benchmark (`cargo xtask bench`, feature `opencv`): rendered side-by-side ZED Mini-like frames
//! at 1280x720 and 672x376 through split + rectification, StereoSGBM, sub-pixel refinement, and on to
//! a volume (geometric segmenter + measurement), on one core.
use std::time::{Duration, Instant};
use talus_core::MeasureConfig;
use talus_measure::pipeline::{self, Depth, FrameRef};
use talus_measure::segment::{self, SegmentConfig};
use talus_sim::render::{SyntheticRig, render_pair};
use talus_sim::synth::{self, STEREO_SENSOR_NOISE_GREY, STEREO_TEXTURE_M};
use talus_stereo::calib::Resolution;
use talus_stereo::live::{SgbmParams, StereoDepth};

fn median(mut v: Vec<Duration>) -> f64 {
    v.sort();
    v[v.len() / 2].as_secs_f64() * 1e3
}

fn main() {
    // One core: OpenCV's pool off, the refinement on one thread.
    talus_stereo::live::set_opencv_threads(0).expect("opencv threads");
    let p = synth::preset("test-bed-10l", 1).expect("preset");
    let rig = SyntheticRig::default();
    println!("stereo path on one core, median of 15 runs (test-bed-10l, ZED Mini-like rig at 1 m)");
    for (res, target_fps) in [(Resolution::Hd720, None), (Resolution::Vga, Some(10.0))] {
        let calib = rig.calib(res).expect("calib");
        let pair = render_pair(&p.scene, &calib, STEREO_TEXTURE_M, STEREO_SENSOR_NOISE_GREY, 1);
        let sbs = pair.side_by_side_bgr();
        let one = SgbmParams { threads: 1, ..SgbmParams::default() };
        let mut raw = StereoDepth::new(&calib, SgbmParams { refine_radius: 0, ..one }).expect("rig");
        let mut full = StereoDepth::new(&calib, one).expect("rig");
        let k = full.camera_json(0.1).intrinsics().expect("intrinsics");
        let cfg = MeasureConfig::default();
        let (mut t_sgbm, mut t_depth, mut t_all) = (vec![], vec![], vec![]);
        let mut volume = 0.0;
        for _ in 0..15 {
            let t0 = Instant::now();
            let _ = raw.process_bytes(&sbs).expect("sgbm");
            let t1 = Instant::now();
            let (depth, _) = full.process_bytes(&sbs).expect("sgbm");
            let t2 = Instant::now();
            let empty = vec![0u16; depth.len()];
            let f = FrameRef { depth: Depth::U16 { data: &depth, units_per_m: 1000.0 }, mask: &empty };
            let obs = pipeline::observation(k, &f).expect("frame");
            let mask = segment::segment(&obs, &cfg.noise, &SegmentConfig::default()).expect("segments");
            let f = FrameRef { depth: Depth::U16 { data: &depth, units_per_m: 1000.0 }, mask: &mask };
            let m = pipeline::measure_frames(k, &[f], &cfg).expect("measure");
            let t3 = Instant::now();
            volume = m.first().map_or(0.0, |h| h.volume_m3);
            t_sgbm.push(t1 - t0);
            t_depth.push(t2 - t1);
            t_all.push(t3 - t1);
        }
        let (sgbm, depth, all) = (median(t_sgbm), median(t_depth), median(t_all));
        println!(
            "  {}x{} per eye  (volume {:.4} L, truth {:.4} L)",
            calib.width,
            calib.height,
            volume * 1e3,
            p.scene.truth()[0].1 * 1e3
        );
        println!("    split + rectify + SGBM (3-way)   median {sgbm:7.2} ms");
        println!("    ... + sub-pixel refinement       median {depth:7.2} ms (refinement {:.2} ms)", depth - sgbm);
        print!("    frame -> volume (+ segment, measure) median {all:7.2} ms = {:.1} fps", 1e3 / all);
        match target_fps {
            Some(t) => println!("   target >= {t} fps -> {}", if 1e3 / all >= t { "met" } else { "NOT met" }),
            None => println!(),
        }
    }
}
