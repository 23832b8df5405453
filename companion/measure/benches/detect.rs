//! Detection benchmark (`cargo xtask bench`): pre- + post-processing of one 1280x720 frame for both
//! model layouts on realistically sized outputs (inference excluded), and, with feature `onnx` and
//! ORT_DYLIB_PATH set, the test models' inference time through ONNX Runtime.
use std::time::{Duration, Instant};
use talus_measure::detect::layout::{self, MaskRcnnOutputs, Tensor};
use talus_measure::detect::sidecar::Sidecar;

fn median(mut v: Vec<Duration>) -> f64 {
    v.sort();
    v[v.len() / 2].as_secs_f64() * 1e3
}

fn main() {
    let (w, h) = (1280usize, 720usize);
    let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i % 251) as u8).collect();
    let side = Sidecar { classes: vec!["sand".into(), "gravel".into()], ..Sidecar::default() };
    let runs = 15;

    // Mask R-CNN: the image at native size, 5 instances with full-size mask probabilities.
    let n = 5;
    let mut masks = vec![0.0f32; n * h * w];
    for (k, plane) in masks.chunks_mut(h * w).enumerate() {
        for y in 100..400 {
            for x in (100 + 200 * k)..(300 + 200 * k) {
                plane[y * w + x] = 0.8;
            }
        }
    }
    let t = |shape: Vec<usize>, data: Vec<f32>| Tensor { shape, data };
    let (boxes, labels, scores) =
        (t(vec![n, 4], vec![0.0; n * 4]), t(vec![n], vec![1.0; n]), t(vec![n], vec![0.95; n]));
    let masks = t(vec![n, 1, h, w], masks);
    let mut times = vec![];
    for _ in 0..runs {
        let t0 = Instant::now();
        let (input, fit) = layout::preprocess(&rgb, w, h, w, h, false, false);
        std::hint::black_box(&input);
        let inst = layout::decode_maskrcnn(
            &MaskRcnnOutputs { boxes: &boxes, labels: &labels, scores: &scores, masks: &masks },
            &fit,
            &side,
            w,
            h,
        );
        std::hint::black_box(inst);
        times.push(t0.elapsed());
    }
    println!("detection pre + post per 1280x720 frame (inference excluded), {runs} runs, one core");
    let mr = median(times);
    println!("  Mask R-CNN  (native 1280x720 input, 5 instances)            median {mr:6.2} ms");

    // YOLOv8-seg: 640x640 letterbox, 8400 anchors, 2 classes, 32 prototypes at 160x160, 5 detections.
    let (nc, np, a) = (2usize, 32usize, 8400usize);
    let rows = 4 + nc + np;
    let mut pred = vec![0.0f32; rows * a];
    for k in 0..5 {
        let cx = 100.0 + 100.0 * k as f32;
        for (r, v) in [(0, cx), (1, 320.0), (2, 80.0), (3, 160.0), (4, 0.95), (4 + nc, 1.0)] {
            pred[r * a + k * 1000] = v;
        }
    }
    let pred = t(vec![1, rows, a], pred);
    let protos = t(vec![1, np, 160, 160], (0..np * 160 * 160).map(|i| ((i % 97) as f32 - 48.0) / 10.0).collect());
    let mut times = vec![];
    for _ in 0..runs {
        let t0 = Instant::now();
        let (input, fit) = layout::preprocess(&rgb, w, h, 640, 640, true, false);
        std::hint::black_box(&input);
        let inst = layout::decode_yolo(&pred, &protos, &fit, &side, 0.25, w, h);
        assert_eq!(inst.len(), 5);
        std::hint::black_box(inst);
        times.push(t0.elapsed());
    }
    let yo = median(times);
    println!("  YOLOv8-seg  (640x640 letterbox, 8400 anchors, 5 instances)  median {yo:6.2} ms");
    println!("  target <= 10 ms -> {}", if mr.max(yo) <= 10.0 { "met" } else { "NOT met" });

    #[cfg(feature = "onnx")]
    inference(&rgb, w, h);
}

#[cfg(feature = "onnx")]
fn inference(rgb: &[u8], w: usize, h: usize) {
    use talus_measure::detect::onnx::{OnnxDetector, Provider};
    if std::env::var_os("ORT_DYLIB_PATH").is_none() {
        println!("  (inference: set ORT_DYLIB_PATH to time the test models)");
        return;
    }
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/data/onnx");
    for name in ["maskrcnn.onnx", "yoloseg.onnx"] {
        let mut d = OnnxDetector::load(&dir.join(name), Provider::Cpu).expect("test model loads");
        let mut times = vec![];
        for _ in 0..10 {
            let t0 = Instant::now();
            std::hint::black_box(d.run(rgb, w, h).expect("runs"));
            times.push(t0.elapsed());
        }
        println!("  {name:<14} whole detect() incl. inference on CPU  median {:6.2} ms", median(times));
    }
}
