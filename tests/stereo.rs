//! Stereo cameras: the ZED calibration file and the `--source` spec everywhere; with feature `opencv`,
//! SGBM depth on rendered textured pairs against exact truth, and a side-by-side video (written with
//! OpenCV's VideoWriter) through `talus measure --source` and `talus record` to a volume.

use crate::support::run;
use talus_stereo::calib::{Resolution, parse_zed_conf};

const SAMPLE_CONF: &str = include_str!("data/stereo/SN10027281.conf");

#[test]
fn zed_conf_sample_parses_at_every_resolution() {
    for res in Resolution::ALL {
        let c = parse_zed_conf(SAMPLE_CONF, res).unwrap();
        assert_eq!((c.width, c.height), res.eye_size());
        assert!((c.baseline_m() - 0.0629547).abs() < 1e-6, "{}", c.baseline_m());
        // T = (-baseline, TY, TZ) in metres; R from the Rodrigues vector (RX, CV, RZ): a rotation.
        assert_eq!(c.translation_m, [-0.0629547, 0.0311244e-3, -0.215846e-3]);
        let r = c.rotation;
        for i in 0..3 {
            for j in 0..3 {
                let dot: f64 = (0..3).map(|k| r[i][k] * r[j][k]).sum();
                assert!((dot - f64::from(u8::from(i == j))).abs() < 1e-12);
            }
        }
        // Small-angle check of the axis order: R[0][2] ~ +CV (about y), R[2][1] ~ +RX (about x).
        assert!((r[0][2] - 0.00468925).abs() < 1e-5 && (r[2][1] - 0.00186146).abs() < 1e-5, "{r:?}");
    }
    let hd = parse_zed_conf(SAMPLE_CONF, Resolution::Hd720).unwrap();
    assert_eq!((hd.left.fx, hd.left.cx, hd.left.dist[0], hd.left.dist[1]), (699.575, 646.125, -0.174318, 0.0271756));
    assert_eq!(hd.right.cy, 355.0825);
    let vga = parse_zed_conf(SAMPLE_CONF, Resolution::Vga).unwrap();
    assert_eq!(vga.left.fx, 349.7875);
}

#[test]
fn zed_conf_errors_name_what_is_missing() {
    let no_vga_right = SAMPLE_CONF.replace("[RIGHT_CAM_VGA]", "[RIGHT_CAM_XX]");
    assert_eq!(parse_zed_conf(&no_vga_right, Resolution::Vga).unwrap_err(), "no [RIGHT_CAM_VGA] section");
    assert!(parse_zed_conf(&no_vga_right, Resolution::Hd720).is_ok());
    let no_cv = SAMPLE_CONF.replace("CV_HD=", "CVX_HD=");
    assert_eq!(parse_zed_conf(&no_cv, Resolution::Hd720).unwrap_err(), "[STEREO] has no CV_HD");
    let bad_fx = SAMPLE_CONF.replacen("fx=699.575", "fx=abc", 1);
    assert_eq!(parse_zed_conf(&bad_fx, Resolution::Hd720).unwrap_err(), "[LEFT_CAM_HD] fx = \"abc\" is not a number");
    let zero_baseline = SAMPLE_CONF.replace("Baseline=62.9547", "Baseline=0");
    assert!(parse_zed_conf(&zero_baseline, Resolution::Hd720).unwrap_err().contains("baseline"));
    assert!(Resolution::parse("4k").unwrap_err().contains("hd720"));
}

#[test]
fn bad_source_specs_exit_2_with_one_line() {
    let conf = concat!(env!("CARGO_MANIFEST_DIR"), "/data/stereo/SN10027281.conf");
    for (args, message) in [
        (vec!["--source", "usb:/dev/video0", "--calib", conf], "expected uvc:/dev/videoN or video:"),
        (vec!["--source", "video:/nonexistent.avi", "--calib", conf], "no such video file"),
        (vec!["--source", "uvc:/dev/video0"], "--source needs --calib"),
        (vec!["--source", "uvc:/dev/video0", "--calib", conf, "--resolution", "4k"], "unknown resolution"),
        (vec!["--source", "uvc:/dev/video0", "--calib", "/nonexistent/cal.txt"], "unknown calibration format"),
    ] {
        let out = run(&[&["measure"][..], &args].concat());
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(message), "{args:?}: expected {message:?} in {err:?}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err:?}");
    }
}

#[cfg(not(feature = "opencv"))]
#[test]
fn stereo_source_without_opencv_says_how_to_get_it() {
    let conf = concat!(env!("CARGO_MANIFEST_DIR"), "/data/stereo/SN10027281.conf");
    let out = run(&["measure", "--source", "uvc:/dev/video0", "--calib", conf]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--features opencv"));
}

#[cfg(feature = "opencv")]
mod sgbm {
    use crate::support::{run, tmp};
    use std::path::Path;
    use talus_sim::render::{SyntheticRig, eye_poses, render_pair, true_depth};
    use talus_sim::synth::{STEREO_SENSOR_NOISE_GREY, STEREO_TEXTURE_M};
    use talus_stereo::calib::Resolution;
    use talus_stereo::live::{SGBM_SIGMA_DISPARITY_PX, SgbmParams, StereoDepth};

    /// Disparity error statistics of SGBM (+ refinement) on a rendered test-bed pair, against the
    /// exact depth seen by the rectified left camera: (valid share, median px, robust sigma px, share
    /// off by more than 1 px).
    fn disparity_errors(p: SgbmParams) -> (f64, f64, f64, f64) {
        let scene = talus_sim::synth::preset("test-bed-10l", 1).unwrap().scene;
        let calib = SyntheticRig::default().calib(Resolution::Vga).unwrap();
        let pair = render_pair(&scene, &calib, STEREO_TEXTURE_M, STEREO_SENSOR_NOISE_GREY, 1);
        let mut sd = StereoDepth::new(&calib, p).unwrap();
        let (depth_mm, rgb) = sd.process_bytes(&pair.side_by_side_bgr()).unwrap();
        assert_eq!(rgb.len(), 3 * depth_mm.len());
        let (left, _) = eye_poses(&scene, &calib);
        let truth = true_depth(&scene, &left.child(sd.rect_rotation, [0.0; 3]), sd.k_px, calib.width, calib.height);
        let fb = sd.k_px[0] * sd.baseline_m;
        let mut errs: Vec<f64> = depth_mm
            .iter()
            .zip(&truth)
            .filter(|(d, t)| **d > 0 && **t > 0.0)
            .map(|(d, t)| fb / (f64::from(*d) * 1e-3) - fb / f64::from(*t))
            .collect();
        let valid = errs.len() as f64 / truth.len() as f64;
        errs.sort_by(f64::total_cmp);
        let med = errs[errs.len() / 2];
        let mut dev: Vec<f64> = errs.iter().map(|e| (e - med).abs()).collect();
        dev.sort_by(f64::total_cmp);
        let gross = errs.iter().filter(|e| e.abs() > 1.0).count() as f64 / errs.len() as f64;
        (valid, med, 1.4826 * dev[dev.len() / 2], gross)
    }

    #[test]
    fn sgbm_depth_within_the_noise_model() {
        let _one = crate::support::exclusive();
        let (valid, med, sigma, gross) = disparity_errors(SgbmParams::default());
        eprintln!("refined: valid {valid:.3}, median {med:+.4} px, robust sigma {sigma:.4} px, >1 px {gross:.5}");
        assert!(valid > 0.85, "valid share {valid}");
        assert!(med.abs() < 0.03, "median disparity error {med} px");
        assert!(sigma < SGBM_SIGMA_DISPARITY_PX, "sigma {sigma} px above the declared {SGBM_SIGMA_DISPARITY_PX}");
        assert!(gross < 0.002, "gross errors {gross}");
        // Without the refinement, SGBM's parabola fit locks level ground to whole pixels: the bias the
        // refinement exists for (a test that would pass without it would prove nothing).
        let (_, med_raw, ..) = disparity_errors(SgbmParams { refine_radius: 0, ..SgbmParams::default() });
        eprintln!("SGBM alone: median {med_raw:+.4} px");
        assert!(med_raw.abs() > 3.0 * med.abs().max(0.01), "raw {med_raw} vs refined {med}");
    }

    fn truth_m3(dir: &Path) -> f64 {
        let t: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).unwrap()).unwrap();
        t["heaps"][0]["volume_m3"].as_f64().unwrap()
    }

    fn measure_json(args: &[&str]) -> serde_json::Value {
        let out = run(&[&["measure", "--json"][..], args].concat());
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice(&out.stdout).unwrap()
    }

    #[test]
    fn side_by_side_video_to_volume_through_measure_and_record() {
        let _one = crate::support::exclusive();
        let dir = tmp("stereo-video");
        let d = dir.to_str().unwrap();
        let out = run(&["synth", d, "--preset", "test-bed-10l", "--stereo", "vga"]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let video = format!("video:{d}/stereo/sbs.avi");
        let conf = format!("{d}/stereo/SN10027281.conf");
        let live = ["--source", &video, "--calib", &conf, "--resolution", "vga", "--material", "sand"];
        let r = measure_json(&live);
        assert_eq!(r["frames_used"], 3);
        let heaps = r["heaps"].as_array().unwrap();
        assert_eq!(heaps.len(), 1, "{r}");
        let (v, t) = (heaps[0]["volume_m3"].as_f64().unwrap(), truth_m3(&dir));
        eprintln!("side-by-side video -> {:.4} L, truth {:.4} L ({:+.2} %)", v * 1e3, t * 1e3, 100.0 * (v - t) / t);
        assert!((v - t).abs() < 0.03 * t, "{v} vs {t}");
        // The issue asks for 3 %; this path reaches a fraction of that, and a regression should show.
        assert!((v - t).abs() < 0.01 * t, "{v} vs {t}");

        // A recording is a dataset: measuring it gives the same heap as measuring the source live.
        let rec = dir.join("recorded");
        let out = run(&["record", rec.to_str().unwrap(), "--source", &video, "--calib", &conf, "--resolution", "vga"]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        assert!(rec.join("frames/000002.rgb.png").is_file());
        let cam: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(rec.join("camera.json")).unwrap()).unwrap();
        assert_eq!(cam["width"], 672);
        assert!((cam["stereo_baseline_m"].as_f64().unwrap() - 0.06302).abs() < 1e-6);
        let again = measure_json(&[rec.to_str().unwrap(), "--material", "sand"]);
        assert_eq!(again["heaps"][0]["volume_m3"], heaps[0]["volume_m3"]);
        assert_eq!(again["heaps"][0]["sigma_m3"], heaps[0]["sigma_m3"]);

        // The wrong resolution for the file is refused with what the file holds.
        let out = run(&["measure", "--source", &video, "--calib", &conf, "--resolution", "hd720"]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(err.contains("frames are 1344x376"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// The same rig as an OpenCV stereo YAML (stereo_calib's keys, T in millimetres) measures the same.
    #[test]
    fn opencv_yaml_calibration_matches_the_zed_file() {
        let _one = crate::support::exclusive();
        let dir = tmp("stereo-yaml");
        let d = dir.to_str().unwrap();
        assert!(run(&["synth", d, "--preset", "test-bed-5l", "--stereo", "vga"]).status.success());
        let c = SyntheticRig::default().calib(Resolution::Vga).unwrap();
        let m = |l: &talus_stereo::calib::Lens| {
            format!(
                "!!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ {}, 0., {}, 0., {}, {}, 0., 0., 1. ]\n",
                l.fx, l.cx, l.fy, l.cy
            )
        };
        let dist = |l: &talus_stereo::calib::Lens| {
            format!(
                "!!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ {}, {}, {}, {}, {} ]\n",
                l.dist[0], l.dist[1], l.dist[2], l.dist[3], l.dist[4]
            )
        };
        let r = c.rotation.iter().flatten().map(|v| format!("{v:e}")).collect::<Vec<_>>().join(", ");
        let t = c.translation_m.iter().map(|v| format!("{:e}", v * 1e3)).collect::<Vec<_>>().join(", ");
        let yaml = format!(
            "%YAML:1.0\n---\nimage_width: {}\nimage_height: {}\nM1: {}D1: {}M2: {}D2: {}R: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ {r} ]\nT: !!opencv-matrix\n   rows: 3\n   cols: 1\n   dt: d\n   data: [ {t} ]\nT_units: mm\n",
            c.width,
            c.height,
            m(&c.left),
            dist(&c.left),
            m(&c.right),
            dist(&c.right)
        );
        let yaml_path = dir.join("stereo.yaml");
        std::fs::write(&yaml_path, yaml).unwrap();
        let video = format!("video:{d}/stereo/sbs.avi");
        let conf = format!("{d}/stereo/SN10027281.conf");
        let a = measure_json(&["--source", &video, "--calib", &conf, "--resolution", "vga"]);
        let b = measure_json(&["--source", &video, "--calib", yaml_path.to_str().unwrap()]);
        let (va, vb) = (a["heaps"][0]["volume_m3"].as_f64().unwrap(), b["heaps"][0]["volume_m3"].as_f64().unwrap());
        assert!((va - vb).abs() < 1e-4 * va, "{va} vs {vb}");
        // T in metres by default: the same numbers without T_units read as a 63 m rig, refused.
        let text = std::fs::read_to_string(&yaml_path).unwrap().replace("T_units: mm\n", "");
        std::fs::write(&yaml_path, text).unwrap();
        let out = run(&["measure", "--source", &video, "--calib", yaml_path.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(err.contains("T_units: mm"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
