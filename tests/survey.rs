//! A pile wider than the view, flown in a pattern (`talus synth --preset field-big-pile`: 16 frames
//! from two lines, the telemetry's position drifting): `talus measure` registers the frames into one
//! mosaic and reports one volume, its registration, and any frame that does not align.

use crate::support::{run, tmp};
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The preset, synthesized once for every test here (seed 1).
fn survey() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tmp("survey-big-pile");
        let out = run(&["synth", dir.to_str().unwrap(), "--preset", "field-big-pile", "--seed", "1"]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        dir
    })
}

fn truth_m3(dir: &Path) -> f64 {
    let t: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).unwrap()).unwrap();
    t["heaps"][0]["volume_m3"].as_f64().unwrap()
}

fn measure_json(dir: &Path) -> serde_json::Value {
    let out = run(&["measure", dir.to_str().unwrap(), "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

/// Copies a dataset folder (frames and all) so a test can spoil its copy.
fn copy(from: &Path, name: &str, frames: impl Fn(u32) -> bool) -> PathBuf {
    let to = tmp(name);
    for f in ["camera.json", "truth.json", "telemetry.tlog", "frames.jsonl"] {
        std::fs::copy(from.join(f), to.join(f)).unwrap();
    }
    for e in std::fs::read_dir(from.join("frames")).unwrap() {
        let p = e.unwrap().path();
        let index: u32 = p.file_name().unwrap().to_str().unwrap()[..6].parse().unwrap();
        if frames(index) {
            std::fs::copy(&p, to.join("frames").join(p.file_name().unwrap())).unwrap();
        }
    }
    to
}

/// All sixteen frames registered into one mosaic: one heap within 2 % of the truth and within two
/// sigmas of it, with the registration said; no other object reported. One frame alone (what a hover
/// measures) sees a fraction of the pile.
#[test]
fn a_pile_wider_than_the_view_is_measured_as_one_mosaic() {
    let dir = survey();
    let truth = truth_m3(dir);
    assert!(truth > 200.0, "{truth}");
    let v = measure_json(dir);
    let heaps = v["heaps"].as_array().unwrap();
    assert_eq!(heaps.len(), 1, "one pile, no phantoms: {v}");
    let (vol, sigma) = (heaps[0]["volume_m3"].as_f64().unwrap(), heaps[0]["sigma_m3"].as_f64().unwrap());
    let err = vol / truth - 1.0;
    assert!(err.abs() <= 0.02, "mosaic {vol} m3 vs {truth}: {:+.2} %", 100.0 * err);
    assert!((vol - truth).abs() <= 2.0 * sigma, "truth {truth} outside {vol} +- 2 x {sigma}");
    assert_eq!(heaps[0]["base"]["surface"], "ring", "{}", heaps[0]);
    let m = &v["mosaic"];
    assert_eq!(m["frames_used"], 16, "{m}");
    assert_eq!(m["frames_rejected"].as_array().unwrap().len(), 0, "{m}");
    assert_eq!(m["frames"].as_array().unwrap().len(), 16, "{m}");
    let residual = m["residual_m"].as_f64().unwrap();
    assert!(residual > 0.0 && residual < 0.15, "{m}");
    // The poses were corrected: the telemetry drifted decimetres over the flight.
    assert!(m["max_shift_m"].as_f64().unwrap() > 0.1, "{m}");
    let sig = &m["sigma"][0];
    assert!(sig["registration_m3"].as_f64().unwrap() > 0.0 && sig["base_m3"].as_f64().unwrap() > 0.0, "{m}");
    let table = String::from_utf8(run(&["measure", dir.to_str().unwrap()]).stdout).unwrap();
    assert!(table.contains("mosaic: 16 frames registered, 0 rejected"), "{table}");
    // The picture is of the frame that saw most of the pile; the site log cannot file a mosaic yet
    // and says so (exit 2, one line) rather than place it by one hover's position.
    let png = std::env::temp_dir().join(format!("talus-test-{}-survey.png", std::process::id()));
    assert!(run(&["measure", dir.to_str().unwrap(), "--report", png.to_str().unwrap()]).status.success());
    assert!(std::fs::metadata(&png).unwrap().len() > 10_000);
    let _ = std::fs::remove_file(&png);
    let site = std::env::temp_dir().join(format!("talus-test-{}-survey.site", std::process::id()));
    let out = run(&["measure", dir.to_str().unwrap(), "--site", site.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.trim().lines().count() == 1 && err.contains("cannot file"), "{err}");
    assert!(!site.exists());
    // The first frame alone is one view, not a pattern: measured as a hover, it holds a fraction.
    let one = copy(dir, "survey-one-frame", |i| i == 0);
    let v1 = measure_json(&one);
    assert!(v1.get("mosaic").is_none(), "{v1}");
    let most = v1["heaps"].as_array().unwrap().iter().map(|h| h["volume_m3"].as_f64().unwrap()).fold(0.0, f64::max);
    assert!(most < 0.6 * truth, "one frame alone measured {most} of {truth}");
    let _ = std::fs::remove_dir_all(&one);
}

/// A frame given another frame's capture time (its pose 11 m off, as a wrong stamp or a telemetry
/// glitch would) does not align with the mosaic: it is rejected and named, and the pile is measured
/// from the rest.
#[test]
fn a_frame_placed_wrongly_is_rejected_and_said() {
    let dir = copy(survey(), "survey-bad-pose", |_| true);
    let stamps = std::fs::read_to_string(dir.join("frames.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = stamps.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let mut spoilt = String::new();
    for (i, l) in lines.iter().enumerate() {
        let mut l = l.clone();
        if i == 5 {
            l["captured_us"] = lines[12]["captured_us"].clone();
        }
        spoilt += &(l.to_string() + "\n");
    }
    std::fs::write(dir.join("frames.jsonl"), spoilt).unwrap();
    let v = measure_json(&dir);
    let rejected = v["mosaic"]["frames_rejected"].as_array().unwrap();
    assert_eq!(rejected.len(), 1, "{}", v["mosaic"]);
    assert_eq!(rejected[0]["frame"], 5);
    assert!(rejected[0]["why"].as_str().unwrap().starts_with("does not align"), "{}", rejected[0]);
    assert_eq!(v["mosaic"]["frames_used"], 15);
    let truth = truth_m3(&dir);
    let vol = v["heaps"][0]["volume_m3"].as_f64().unwrap();
    assert!((vol / truth - 1.0).abs() <= 0.02, "{vol} vs {truth}");
    let table = String::from_utf8(run(&["measure", dir.to_str().unwrap()]).stdout).unwrap();
    assert!(table.contains("frame 000005 rejected: does not align"), "{table}");
    let _ = std::fs::remove_dir_all(&dir);
}
