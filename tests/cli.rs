//! The `talus` binary as a user meets it: golden datasets with expected JSON, and every bad input
//! answered with exit code 2 and one line naming the file and the problem.
//!
//! Golden cases live in `tests/data/measure/<case>/`: `scene.json` (rendered to a dataset at test
//! time, deterministically), `args` (extra command-line arguments, optional), `masks` (present: write
//! the scene's masks; absent: the geometric segmenter runs) and `expected.json`. `UPDATE_EXPECT=1`
//! rewrites the expected files.

use crate::support::{golden_scene, run, tmp, write_scene};
use std::path::Path;
use talus_data::dataset::{self, CameraJson};
use talus_sim::scene::Scene;

/// Compares `actual` with the file, or rewrites it under UPDATE_EXPECT=1.
fn check(expected: &Path, actual: &str) {
    if std::env::var_os("UPDATE_EXPECT").is_some() {
        std::fs::write(expected, actual).unwrap();
        return;
    }
    let want = std::fs::read_to_string(expected)
        .unwrap_or_else(|_| panic!("{} missing: run with UPDATE_EXPECT=1", expected.display()));
    assert_eq!(want.trim_end(), actual.trim_end(), "{} differs (UPDATE_EXPECT=1 rewrites it)", expected.display());
}

/// Measures golden case `case` through the binary and holds the JSON against its `expected.json`.
fn golden(case: &str) {
    let dir_case = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/measure").join(case);
    let scene: Scene = golden_scene(case);
    let dir = tmp(case);
    write_scene(&dir, &scene, 2, dir_case.join("masks").exists());
    let extra = std::fs::read_to_string(dir_case.join("args")).unwrap_or_default();
    let mut args = vec!["measure", dir.to_str().unwrap(), "--json"];
    args.extend(extra.split_whitespace());
    let out = run(&args);
    assert!(out.status.success(), "{case}: {}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert_eq!(stdout.lines().count(), 1, "{case}: --json prints exactly one line");
    let mut v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    v["dataset"] = "<dataset>".into();
    check(&dir_case.join("expected.json"), &serde_json::to_string_pretty(&v).unwrap());
    // The exact volumes are known: the golden output must also be right, not just unchanged.
    for (h, truth) in v["heaps"].as_array().unwrap().iter().zip(scene.truth()) {
        let err = (h["volume_m3"].as_f64().unwrap() - truth.1) / truth.1;
        assert!(err.abs() < 0.01, "{case}: heap {} error {:.3} %", truth.0, 100.0 * err);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// One test per golden case, so a failing case names itself.
macro_rules! golden_cases {
    ($($test:ident = $case:literal),* $(,)?) => {
        $(#[test] fn $test() { golden($case); })*
        /// Every case folder has its test above.
        #[test]
        fn every_golden_case_has_a_test() {
            let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/measure");
            let mut on_disk: Vec<String> = std::fs::read_dir(&root)
                .unwrap()
                .map(|e| e.unwrap().path())
                .filter(|p| p.is_dir())
                .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
                .collect();
            on_disk.sort();
            assert_eq!(on_disk, vec![$($case),*], "add the new case to golden_cases!");
        }
    };
}

golden_cases! {
    golden_0001_cone_mask = "0001_cone_mask",
    golden_0002_two_heaps_geometric = "0002_two_heaps_geometric",
    golden_0003_holes_tilt_material = "0003_holes_tilt_material",
    golden_0004_pits_geometric = "0004_pits_geometric",
}

#[test]
fn json_schema() {
    let scene: Scene = golden_scene("0001_cone_mask");
    let dir = tmp("schema");
    write_scene(&dir, &scene, 1, true);
    let out = run(&["measure", dir.to_str().unwrap(), "--json"]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert!(v["frames_used"].as_u64() == Some(1));
    assert!(v["ground"].is_object() && v["ground"]["mode"] == "fitted");
    let h = &v["heaps"][0];
    for key in ["volume_m3", "sigma_m3", "footprint_m2", "max_height_m", "infilled_fraction"] {
        assert!(h[key].is_number(), "{key}");
    }
    assert!(h["id"].as_u64() == Some(1));
    assert!(h["label"].is_string());
    assert_eq!(h["centroid_px"].as_array().map(Vec::len), Some(2));
    let _ = std::fs::remove_dir_all(&dir);
}

/// Runs `measure` on a dataset broken by `breakit`, expecting exit code 2 and `message` on stderr.
fn bad(name: &str, breakit: impl Fn(&Path), message: &str) {
    let scene: Scene = golden_scene("0001_cone_mask");
    let dir = tmp(name);
    write_scene(&dir, &scene, 1, true);
    breakit(&dir);
    let out = run(&["measure", dir.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{name}: {err}");
    assert!(err.contains(message), "{name}: expected {message:?} in {err:?}");
    assert_eq!(err.trim_end().lines().count(), 1, "{name}: one line: {err:?}");
    assert!(!err.contains("panicked"), "{name}: {err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn missing_camera_json() {
    bad("nocam", |d| std::fs::remove_file(d.join("camera.json")).unwrap(), "camera.json: missing");
}

#[test]
fn depth_that_is_not_16_bit() {
    bad(
        "8bit",
        |d| {
            dataset::write_gray_png(&d.join("frames/000000.depth.png"), 640, 360, &vec![100; 640 * 360], false).unwrap()
        },
        "000000.depth.png: depth must be a 16-bit single-channel PNG, found 8-bit",
    );
}

#[test]
fn frame_size_differs_from_intrinsics() {
    bad(
        "framesize",
        |d| dataset::write_gray_png(&d.join("frames/000000.depth.png"), 100, 50, &vec![900; 5000], true).unwrap(),
        "000000.depth.png: 100x50 pixels but camera.json says 640x360",
    );
}

#[test]
fn mask_size_differs_from_frame() {
    bad(
        "masksize",
        |d| dataset::write_gray_png(&d.join("frames/000000.mask.png"), 10, 10, &[1; 100], false).unwrap(),
        "000000.mask.png: 10x10 pixels but the depth frame is 640x360",
    );
}

#[test]
fn all_empty_depth() {
    bad(
        "empty",
        |d| dataset::write_gray_png(&d.join("frames/000000.depth.png"), 640, 360, &vec![0; 640 * 360], true).unwrap(),
        "000000.depth.png: no pixel has depth (all zero)",
    );
}

#[test]
fn impossible_intrinsics() {
    bad(
        "intrinsics",
        |d| {
            let p = d.join("camera.json");
            let mut c: CameraJson = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
            c.intrinsic_matrix[0] = 0.0;
            std::fs::write(&p, serde_json::to_string(&c).unwrap()).unwrap();
        },
        "camera.json: impossible intrinsics: a focal length (fx or fy) is not a positive number of pixels",
    );
}

fn crc32(bytes: &[u8]) -> u32 {
    let mut c = 0xFFFF_FFFFu32;
    for &b in bytes {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
        }
    }
    !c
}

#[test]
fn png_claiming_huge_dimensions() {
    bad(
        "huge",
        |d| {
            // A valid signature and IHDR that claims 100000 x 100000 16-bit pixels, and no data.
            let mut ihdr = b"IHDR".to_vec();
            ihdr.extend(100_000u32.to_be_bytes());
            ihdr.extend(100_000u32.to_be_bytes());
            ihdr.extend([16, 0, 0, 0, 0]);
            let mut png = vec![0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];
            png.extend(13u32.to_be_bytes());
            png.extend(&ihdr);
            png.extend(crc32(&ihdr).to_be_bytes());
            png.extend(0u32.to_be_bytes());
            png.extend(b"IEND");
            png.extend(crc32(b"IEND").to_be_bytes());
            std::fs::write(d.join("frames/000000.depth.png"), png).unwrap();
        },
        "000000.depth.png: PNG claims 100000x100000 pixels; at most 16384 per side is accepted",
    );
}

#[test]
fn unknown_material_and_bad_angle() {
    let out = run(&["measure", "/nonexistent", "--material", "cheese"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--material: unknown material \"cheese\""));
    let out = run(&["measure", "/nonexistent", "--repose-deg", "95"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--repose-deg: 95 is not an angle"));
    let out = run(&["measure", "/nonexistent", "--base", "tin"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--base: unknown base \"tin\"; known: auto"));
    let out = run(&["measure", "/nonexistent"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent: not a dataset folder"));
}

#[test]
fn synth_then_measure_round_trip_and_report() {
    let dir = tmp("synth");
    let out = run(&["synth", dir.to_str().unwrap(), "--preset", "two-heaps", "--seed", "3"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).unwrap()).unwrap();
    // No masks unless asked: the geometric segmenter must find both heaps.
    assert!(!dir.join("frames/000000.mask.png").exists());
    let pic = dir.join("report.png");
    let out = run(&["measure", dir.to_str().unwrap(), "--json", "--report", pic.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["segmentation"], "geometric");
    let heaps = v["heaps"].as_array().unwrap();
    assert_eq!(heaps.len(), 2, "{v}");
    for (h, t) in heaps.iter().zip(truth["heaps"].as_array().unwrap()) {
        let err =
            (h["volume_m3"].as_f64().unwrap() - t["volume_m3"].as_f64().unwrap()) / t["volume_m3"].as_f64().unwrap();
        assert!(err.abs() < 0.01, "heap {}: {:.3} %", h["id"], 100.0 * err);
    }
    let png = std::fs::read(&pic).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let out = run(&["synth", dir.to_str().unwrap(), "--preset", "nope"]);
    assert_eq!(out.status.code(), Some(2));
    let _ = std::fs::remove_dir_all(&dir);
}

/// A yard preset synthesised without masks and measured as a user would: every pile found as one heap
/// within `limit` (relative), every container an object, nothing else reported.
fn field_yard(preset: &str, limit: f64) {
    let dir = tmp(preset);
    let out = run(&["synth", dir.to_str().unwrap(), "--preset", preset]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).unwrap()).unwrap();
    let out = run(&["measure", dir.to_str().unwrap(), "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let found = v["heaps"].as_array().unwrap();
    let of =
        |kind: &str, list: &[serde_json::Value]| list.iter().filter(|h| h["kind"] == kind).cloned().collect::<Vec<_>>();
    let (true_heaps, true_objects) =
        (of("heap", truth["heaps"].as_array().unwrap()), of("object", truth["heaps"].as_array().unwrap()));
    let (heaps, objects) = (of("heap", found), of("object", found));
    assert_eq!(heaps.len(), true_heaps.len(), "{preset}: heaps {v}");
    assert_eq!(objects.len(), true_objects.len(), "{preset}: objects {v}");
    assert_eq!(found.len(), heaps.len() + objects.len(), "{preset}: phantoms {v}");
    // Match each true pile to the measured heap nearest in volume (ids are the segmenter's own).
    for t in &true_heaps {
        let tv = t["volume_m3"].as_f64().unwrap();
        let err = heaps
            .iter()
            .map(|h| (h["volume_m3"].as_f64().unwrap() - tv) / tv)
            .min_by(|a, b| a.abs().total_cmp(&b.abs()))
            .unwrap();
        assert!(err.abs() <= limit, "{preset}: pile {} off by {:.2} %", t["id"], 100.0 * err);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_rough_pile_from_8_m_is_one_heap_within_1_percent() {
    field_yard("field-rough-8m", 0.01);
}

#[test]
fn a_container_beside_a_pile_is_an_object_and_the_pile_within_1_percent() {
    field_yard("field-container-12m", 0.01);
}

/// The plane would read the swell under the piles as pile (+11.7 %): the base comes from the ground
/// around each pile.
#[test]
fn piles_on_a_swelling_yard_within_1_percent() {
    field_yard("field-swell-720p", 0.01);
}

#[test]
fn a_coal_pile_from_30_m_within_1_percent() {
    field_yard("field-coal-30m", 0.01);
}

/// Two of them touching: split along the middle of their col, each measured from the ground on its
/// other three sides.
#[test]
fn three_piles_on_a_sloped_yard_from_15_m_are_all_found_within_1_percent() {
    field_yard("field-three-15m", 0.01);
}

/// No ground in view: the tlog's rangefinder becomes the (declared) ground; without it, a clear error.
#[test]
fn telemetry_rangefinder_is_the_declared_fallback() {
    use mavlink::dialects::common::*;
    let scene: Scene = golden_scene("0001_cone_mask");
    let dir = tmp("tlog");
    write_scene(&dir, &scene, 1, true);
    // Mark every pixel as the heap: no ground pixels are left to fit.
    let k = scene.camera;
    dataset::write_gray_png(
        &dir.join("frames/000000.mask.png"),
        k.width,
        k.height,
        &vec![1; (k.width * k.height) as usize],
        false,
    )
    .unwrap();
    let out = run(&["measure", dir.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("the ground is not visible around a heap; give --camera-height"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let range = DISTANCE_SENSOR_DATA {
        min_distance: 20,
        max_distance: 1200,
        current_distance: 100,
        orientation: MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
        ..Default::default()
    };
    let att = ATTITUDE_DATA::default();
    let mut log = talus_data::tlog::encode(&[
        (1, MavMessage::DISTANCE_SENSOR(range.clone())),
        (2, MavMessage::ATTITUDE(att)),
        (3, MavMessage::DISTANCE_SENSOR(range)),
    ]);
    log.extend([0u8, 1, 2, 3, 0xFD, 9, 9]); // a torn last record: skipped, not fatal
    std::fs::write(dir.join("telemetry.tlog"), log).unwrap();
    let out = run(&["measure", dir.to_str().unwrap(), "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["telemetry"]["decoded"], 3);
    assert_eq!(v["heaps"][0]["ground"]["mode"], "camera-height");
    let err = (v["heaps"][0]["volume_m3"].as_f64().unwrap() - scene.truth()[0].1) / scene.truth()[0].1;
    assert!(err.abs() < 0.01, "{:.3} % {v}", 100.0 * err);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn rgb_size_differs_from_frame() {
    bad(
        "rgbsize",
        |d| dataset::write_rgb_png(&d.join("frames/000000.rgb.png"), 10, 10, &[0; 300]).unwrap(),
        "000000.rgb.png: RGB must be 8-bit RGB of the depth frame's size",
    );
}

/// A frame without depth (on the ground, in the climb) is left out and said so, not a reason to refuse
/// the dataset; a flight recording without a heap report is explained in one line.
#[test]
fn frames_without_depth_are_skipped_and_said() {
    let scene: Scene = golden_scene("0001_cone_mask");
    let dir = tmp("skipframe");
    write_scene(&dir, &scene, 2, true);
    dataset::write_gray_png(&dir.join("frames/000000.depth.png"), 640, 360, &vec![0; 640 * 360], true).unwrap();
    let out = run(&["measure", dir.to_str().unwrap(), "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["frames_used"], 1);
    assert_eq!(v["skipped_frames"][0]["frame"], 0);
    assert!(v["skipped_frames"][0]["why"].as_str().unwrap().contains("no pixel has depth"));
    let text = String::from_utf8_lossy(&run(&["measure", dir.to_str().unwrap()]).stdout).into_owned();
    assert!(text.contains("frame 000000 skipped: no pixel has depth"), "{text}");
    // A recording (flight.json, frames.jsonl) that reported nothing: one line on how to measure it.
    std::fs::write(dir.join("flight.json"), "{}").unwrap();
    std::fs::write(dir.join("frames.jsonl"), "{\"index\":1,\"t_us\":5,\"captured_us\":5}\n").unwrap();
    let out = run(&["measure", dir.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("no heap report") && err.trim_end().lines().count() == 1, "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A tlog torn mid-record, random bytes, or nothing but start bytes: read for whatever whole records
/// it holds, never hung on (the old reader went back and forth on start bytes forever).
#[test]
fn torn_and_garbage_tlogs_never_hang_a_measurement() {
    let _ = run(&["--version"]); // the binary built before anything is timed
    let scene: Scene = golden_scene("0001_cone_mask");
    let dir = tmp("garbage-tlog");
    write_scene(&dir, &scene, 1, true);
    let mut x = 0x2545_F491_4F6C_DD1Du64;
    let random: Vec<u8> = (0..1_000_000)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x as u8
        })
        .collect();
    let mut torn =
        talus_data::tlog::encode(&[(1, mavlink::dialects::common::MavMessage::ATTITUDE(Default::default()))]);
    torn.extend_from_slice(
        &talus_data::tlog::encode(&[(2, mavlink::dialects::common::MavMessage::ATTITUDE(Default::default()))])[..20],
    );
    for (name, bytes, decoded) in
        [("torn", torn, Some(1)), ("random", random, None), ("start bytes", vec![0xFD; 200_000], Some(0))]
    {
        std::fs::write(dir.join("telemetry.tlog"), &bytes).unwrap();
        let t = std::time::Instant::now();
        let out = run(&["measure", dir.to_str().unwrap(), "--json"]);
        let took = t.elapsed();
        assert!(out.status.success(), "{name}: {}", String::from_utf8_lossy(&out.stderr));
        // A hang, not a speed, is what this catches (the whole process takes ~0.2 s here; a loaded CI
        // machine gets slack).
        assert!(took < std::time::Duration::from_secs(3), "{name}: {took:?}");
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        if let Some(n) = decoded {
            assert_eq!(v["telemetry"]["decoded"], n, "{name}: {v}");
        }
        // The reader alone, in-process: well under a second whatever the bytes.
        let t = std::time::Instant::now();
        let _ = talus_data::tlog::parse(&bytes);
        assert!(t.elapsed() < std::time::Duration::from_secs(1), "{name}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The bases a user can pick, on the swelling yard: each says which it was and how far the ground
/// around the piles lies from it. The plane reads the swell as pile; the triangulated base (a TIN over
/// the toe, as other stockpile tools offer) follows it, closer than the plane but not as close as the
/// quadratic ring, which auto picks here.
#[test]
fn bases_on_a_swelling_yard_say_what_they_are() {
    let dir = tmp("bases-swell");
    assert!(run(&["synth", dir.to_str().unwrap(), "--preset", "field-swell-720p"]).status.success());
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).unwrap()).unwrap();
    let truths: Vec<f64> =
        truth["heaps"].as_array().unwrap().iter().map(|h| h["volume_m3"].as_f64().unwrap()).collect();
    let with = |base: &str| {
        let out = run(&["measure", dir.to_str().unwrap(), "--json", "--base", base]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let heaps = v["heaps"].as_array().unwrap().clone();
        assert_eq!(heaps.len(), truths.len(), "{base}: {v}");
        let worst = truths
            .iter()
            .map(|t| heaps.iter().map(|h| ((h["volume_m3"].as_f64().unwrap() - t) / t).abs()).fold(f64::MAX, f64::min))
            .fold(0.0, f64::max);
        let rms = heaps.iter().map(|h| h["base"]["rms_m"].as_f64().unwrap()).fold(0.0, f64::max);
        for h in &heaps {
            assert_eq!(h["base"]["surface"], base, "{h}");
        }
        (worst, rms)
    };
    let (plane, tin, ring) = (with("plane"), with("triangulated"), with("ring"));
    assert!(ring.0 <= 0.01, "ring off by {:.2} %", 100.0 * ring.0);
    assert!(tin.0 < 0.5 * plane.0, "triangulated off by {:.2} %, plane {:.2} %", 100.0 * tin.0, 100.0 * plane.0);
    assert!(
        tin.1 < 0.2 * plane.1,
        "the ground lies {} m from the triangulated base, {} m from the plane",
        tin.1,
        plane.1
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The stereo noise sets the depth debias and the sigma, so a report says which it used and whence;
/// a camera.json that declares none is measured with a ZED Mini's, said in the table, never silently.
#[test]
fn the_report_says_which_stereo_noise_it_used() {
    let dir = tmp("noise-declared");
    write_scene(&dir, &golden_scene("0001_cone_mask"), 2, true);
    let d = dir.to_str().unwrap();
    let json = |extra: &[&str]| {
        let out = run(&[&["measure", d, "--json"], extra].concat());
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()
    };
    let declared = json(&[]);
    assert_eq!(declared["noise"]["baseline_from"], "camera", "{}", declared["noise"]);
    assert_eq!(declared["noise"]["sigma_from"], "camera");
    let table = String::from_utf8(run(&["measure", d]).stdout).unwrap();
    assert!(!table.contains("assumed"), "{table}");

    // The same dataset with the Talus keys taken out of camera.json.
    let path = dir.join("camera.json");
    let mut cam: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let obj = cam.as_object_mut().unwrap();
    assert!(obj.remove("stereo_baseline_m").is_some() && obj.remove("sigma_disparity_px").is_some());
    std::fs::write(&path, serde_json::to_string(&cam).unwrap()).unwrap();
    let assumed = json(&[]);
    assert_eq!(assumed["noise"]["baseline_from"], "assumed");
    assert_eq!(assumed["noise"]["sigma_from"], "assumed");
    let table = String::from_utf8(run(&["measure", d]).stdout).unwrap();
    assert!(table.contains("stereo noise assumed, not declared: baseline 0.063 m"), "{table}");
    // What it says it assumed is what it used: the same figures given on the command line measure
    // the same volume, declared this time.
    let given = json(&["--baseline-m", "0.063", "--sigma-disparity", "0.2"]);
    assert_eq!(given["noise"]["baseline_from"], "options");
    assert_eq!(given["heaps"][0]["volume_m3"], assumed["heaps"][0]["volume_m3"]);
    let _ = std::fs::remove_dir_all(&dir);
}
