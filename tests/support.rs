//! Helpers the integration tests share: the `talus` binary, one heavy test at a time, scratch
//! folders, golden scenes written as datasets.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use talus_data::dataset;
use talus_sim::scene::Scene;

/// The `talus` binary, brought up to date once per test run: `cargo test -p talus-tests` alone does not
/// rebuild other packages' binaries, and a stale one would test old code.
pub fn talus() -> Command {
    static BIN: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    let bin = BIN.get_or_init(|| {
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        // The test profile: the libraries are already built that way for the tests, so only the binary's
        // own crate compiles (a dev-profile build would compile the whole workspace a second time).
        let mut args =
            vec!["build", "--quiet", "--profile", "test", "-p", "talus", "--bin", "talus", "--message-format", "json"];
        if cfg!(feature = "onnx") {
            args.extend(["--features", "talus/onnx"]);
        }
        if cfg!(feature = "opencv") {
            args.extend(["--features", "talus/opencv"]);
        }
        let out = Command::new(cargo).args(&args).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .filter_map(|v| v["executable"].as_str().map(PathBuf::from))
            .next_back()
            .expect("cargo reports the talus executable")
    });
    Command::new(bin)
}

/// One CPU-heavy or real-time test at a time. The real-time ones (a simulated FC and the companion
/// on wall-clock ticks) starve when the in-process SITL renders on every core beside them, and a
/// starved companion rightly stops its setpoints: the test would then measure the machine.
pub fn exclusive() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|p| p.into_inner())
}

pub fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("talus-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(d.join("frames")).unwrap();
    d
}

/// The scene of golden case `case` (tests/data/measure/<case>/scene.json).
pub fn golden_scene(case: &str) -> Scene {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/measure").join(case).join("scene.json");
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

/// Writes a scene as a dataset (1 frame unless `frames`), with or without masks.
pub fn write_scene(dir: &Path, scene: &Scene, frames: u32, masks: bool) {
    std::fs::create_dir_all(dir.join("frames")).unwrap();
    let k = scene.camera;
    dataset::write_camera(dir, &scene.camera_json()).unwrap();
    for f in 0..frames {
        let fr = scene.render(u64::from(f) + 7);
        let d: Vec<u16> = fr.depth_m.iter().map(|&z| (f64::from(z) * scene.depth_scale).round() as u16).collect();
        dataset::write_gray_png(&dir.join(format!("frames/{f:06}.depth.png")), k.width, k.height, &d, true).unwrap();
        if masks {
            dataset::write_gray_png(&dir.join(format!("frames/{f:06}.mask.png")), k.width, k.height, &fr.mask, false)
                .unwrap();
        }
    }
}

pub fn run(args: &[&str]) -> Output {
    talus().args(args).output().unwrap()
}
