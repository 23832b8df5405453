//! Detection through ONNX Runtime with the tiny models of `tests/data/onnx/` (see its README):
//! decoding of both layouts, the confidence gate, labels -> materials, masks pasted at the right place,
//! the measure path end to end, and the errors a user meets. Needs ORT_DYLIB_PATH (set by .ci/run).

use crate::support::{run, tmp, write_scene};
use std::path::{Path, PathBuf};
use talus_data::dataset;
use talus_measure::detect::onnx::{OnnxDetector, Provider};
use talus_sim::scene::Scene;

fn model(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data/onnx").join(name)
}

/// 60 x 40: left third red, middle third green, right third blue.
fn stripes() -> (Vec<u8>, usize, usize) {
    let (w, h) = (60, 40);
    let mut rgb = vec![0u8; w * h * 3];
    for y in 0..h {
        for x in 0..w {
            let c = x / 20;
            rgb[(y * w + x) * 3 + c] = 230;
        }
    }
    (rgb, w, h)
}

fn count(mask: &[u8]) -> usize {
    mask.iter().map(|&m| usize::from(m)).sum()
}

#[test]
fn maskrcnn_layout_decodes_labels_scores_and_masks() {
    let mut d = OnnxDetector::load(&model("maskrcnn.onnx"), Provider::Cpu).unwrap();
    let (rgb, w, h) = stripes();
    let inst = d.run(&rgb, w, h).unwrap();
    assert_eq!(inst.len(), 3);
    assert_eq!((inst[0].label.as_str(), inst[1].label.as_str()), ("sand", "gravel"));
    assert!((inst[0].score - 0.97).abs() < 1e-6 && (inst[2].score - 0.30).abs() < 1e-6);
    // Red instance: exactly the left third.
    assert_eq!(count(&inst[0].mask), 20 * h);
    assert_eq!(inst[0].mask[5 * w + 3], 1);
    assert_eq!(inst[0].mask[5 * w + 30], 0);
    assert_eq!(inst[1].mask[5 * w + 30], 1);
    // The 0.9 gate keeps two; the sidecar maps sand to mason sand.
    let (ids, kept) = talus_measure::detect::to_id_mask(&inst, d.sidecar().score_threshold, w * h);
    assert_eq!(kept.len(), 2);
    assert_eq!((ids[5 * w + 3], ids[5 * w + 30], ids[5 * w + 50]), (1, 2, 0));
    assert_eq!(d.sidecar().material("sand"), Some(talus_core::Material::MasonSand));
}

#[test]
fn maskrcnn_with_no_detections() {
    let mut d = OnnxDetector::load(&model("maskrcnn_empty.onnx"), Provider::Cpu).unwrap();
    let (rgb, w, h) = stripes();
    assert!(d.run(&rgb, w, h).unwrap().is_empty());
}

#[test]
fn yoloseg_layout_letterboxes_filters_and_crops() {
    let mut d = OnnxDetector::load(&model("yoloseg.onnx"), Provider::Cpu).unwrap();
    let (rgb, w, h) = stripes();
    let inst = d.run(&rgb, w, h).unwrap();
    // Anchor 2 (score 0.2) is filtered; the others survive NMS (different classes).
    assert_eq!(inst.len(), 2, "{:?}", inst.iter().map(|i| (&i.label, i.score)).collect::<Vec<_>>());
    assert_eq!(inst[0].label, "sand");
    assert_eq!(inst[1].label, "gravel");
    // Mask 0 follows the red third through a 64x64 letterbox and 16x16 prototypes: about 20 columns.
    let cols: Vec<usize> = (0..w).filter(|&x| inst[0].mask[20 * w + x] == 1).collect();
    assert!(cols.first() == Some(&0) && (17..=23).contains(&cols.len()), "{cols:?}");
    // Mask 1: green, but only inside the right-half box: columns 30..40.
    let cols: Vec<usize> = (0..w).filter(|&x| inst[1].mask[20 * w + x] == 1).collect();
    assert!(cols.iter().all(|&x| (28..=42).contains(&x)) && !cols.is_empty(), "{cols:?}");
}

#[test]
fn measure_with_an_onnx_detector_end_to_end() {
    let scene: Scene = crate::support::golden_scene("0001_cone_mask");
    for (name, layout) in [("maskrcnn.onnx", "maskrcnn"), ("yoloseg.onnx", "yolo")] {
        let dir = tmp(&format!("onnx-{layout}"));
        write_scene(&dir, &scene, 1, false);
        // RGB: the heap red (the models find red), the ground grey.
        let fr = scene.render(7);
        let rgb: Vec<u8> = fr.mask.iter().flat_map(|&m| if m != 0 { [230, 40, 40] } else { [120, 120, 120] }).collect();
        dataset::write_rgb_png(&dir.join("frames/000000.rgb.png"), scene.camera.width, scene.camera.height, &rgb)
            .unwrap();
        let spec = format!("onnx:{}", model(name).display());
        let out = run(&["measure", dir.to_str().unwrap(), "--json", "--detector", &spec]);
        assert!(out.status.success(), "{layout}: {}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert!(v["segmentation"].as_str().unwrap().starts_with("onnx:"));
        let heaps = v["heaps"].as_array().unwrap();
        assert_eq!(heaps.len(), 1, "{layout}: {v}");
        assert_eq!(heaps[0]["label"], "sand");
        assert_eq!(heaps[0]["repose_source"], "material");
        let err = (heaps[0]["volume_m3"].as_f64().unwrap() - scene.truth()[0].1) / scene.truth()[0].1;
        assert!(err.abs() < 0.01, "{layout}: {:.3} %", 100.0 * err);
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn errors_say_what_to_do() {
    let scene: Scene = crate::support::golden_scene("0001_cone_mask");
    let dir = tmp("onnx-errors");
    write_scene(&dir, &scene, 1, false);
    let spec = format!("onnx:{}", model("maskrcnn.onnx").display());
    // No RGB frames.
    let out = run(&["measure", dir.to_str().unwrap(), "--detector", &spec]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("needs RGB frames"));
    // A model with unexpected outputs: name what was found.
    let bad = tmp("onnx-badmodel").join("bad.onnx");
    std::fs::copy(model("yoloseg.onnx"), &bad).unwrap();
    std::fs::write(bad.with_extension("json"), r#"{"layout": "mask-rcnn"}"#).unwrap();
    let err = match OnnxDetector::load(&bad, Provider::Cpu) {
        Ok(_) => panic!("a YOLO model declared as Mask R-CNN must be refused"),
        Err(e) => e.to_string(),
    };
    assert!(err.contains("output0") && err.contains("output1"), "{err}");
    // ONNX Runtime not where ORT_DYLIB_PATH says: where it looked and how to fix it.
    let out = crate::support::talus()
        .env("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so.1.31.1")
        .args(["measure", dir.to_str().unwrap(), "--detector", &spec])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("/nonexistent/libonnxruntime.so.1.31.1") && stderr.contains("set ORT_DYLIB_PATH"),
        "{stderr}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The `single` SITL scenario with its heap made of iron ore (red in the simulator's images, which
/// `redness.onnx` finds), flown with that model as the flight's detector.
fn ore_flight(min_score: Option<f32>, record: Option<&Path>) -> talus_sim::scenario::Outcome {
    use talus_fly::vehicle::Autopilot;
    let mut s = talus_sim::scenario::scenario("single", Autopilot::ArduPilot).unwrap();
    s.scene.heaps[0].material = "iron-ore".into();
    let spec = format!("onnx:{}", model("redness.onnx").display());
    talus_sim::scenario::run_with(
        &s,
        |_| {},
        |o| {
            o.detector = Some(talus_measure::detect::open_model(&spec, "cpu").unwrap());
            if let Some(v) = min_score {
                o.params.set("TAL_MIN_SCORE", v).unwrap();
            }
            o.record = record.map(Path::to_path_buf);
        },
    )
    .unwrap()
}

#[test]
fn a_flight_finds_its_heap_with_an_onnx_detector_and_replays_with_it() {
    let dir = tmp("onnx-flight");
    let rec = dir.join("flight");
    let o = ore_flight(None, Some(&rec));
    assert!(o.passed(), "{:?}", o.violations);
    assert_eq!(o.heaps[0].reports.len(), 1);
    assert!(
        o.log.iter().any(|l| l.contains("detector onnx:") && l.contains("redness.onnx")),
        "{:?}",
        &o.log[..3.min(o.log.len())]
    );
    // The recording replays through the same detector, byte for byte; without it, one line says why not.
    let spec = format!("onnx:{}", model("redness.onnx").display());
    let out = run(&["replay", rec.to_str().unwrap(), "--detector", &spec]);
    assert!(out.status.success(), "{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("identical to the recording"));
    let out = run(&["replay", rec.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("give it (--detector"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn tal_min_score_gates_the_flights_detections() {
    // The model's 0.93 is under a 0.95 gate: nothing is measured, the survey finds no heap.
    let o = ore_flight(Some(0.95), None);
    assert!(o.heaps[0].reports.is_empty(), "{:?}", o.heaps[0].reports);
}
