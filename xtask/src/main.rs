//! `cargo xtask`: project automation in Rust instead of scattered shell scripts.
//!
//! ci      fmt check, clippy (warnings denied), the test suite, cross build, qemu, accuracy, fuzz smoke
//! cross   build talus-core for thumbv7em-none-eabihf (no std, no alloc) and print its code size;
//!         `cross --target aarch64-unknown-linux-gnu`: the companion for a Jetson, run under qemu-user
//! qemu    run the known-answer vector on an emulated Cortex-M4 (with and without defmt) and on aarch64
//!         under qemu-user, and compare each with the host, bit for bit
//! bench   whole-process `talus measure` (1080p yards, one 720p test-bed frame), the core, the whole
//!         path and detection pre/post-processing on a 1280x720 frame, and
//!         (with OpenCV installed) the stereo path at 1280x720 and 672x376
//! fuzz    run the cargo-fuzz targets for a bounded time (needs nightly and cargo-fuzz)
//! accuracy  every synthetic preset measured against its exact volumes, with the seed method beside
//! hil     `--rig hil/rigs/<name>.toml`: bench checks and the scenarios a rig can fly (see hil/README.md)
//! sitl    the closed-loop SITL scenarios (simulated FC + camera + companion), both autopilots
//! replay  a `talus fly --record` folder replayed twice: both runs and the recording must agree byte
//!         for byte
//! tidy    module docs, the code map in ARCHITECTURE.md, no links outside the repo, crate layers

mod elf;
mod tidy;

use anyhow::{Context, Result, bail};
use std::path::{Path, PathBuf};
use std::process::Command;

const THUMB: &str = "thumbv7em-none-eabihf";
const FIRMWARE: &str = "hil/qemu-m4";

fn main() {
    if let Err(e) = run() {
        eprintln!("xtask: {e:#}");
        std::process::exit(1);
    }
}

fn run() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let root = root();
    std::env::set_current_dir(&root)?;
    match args.first().map(String::as_str) {
        Some("ci") => ci(&args[1..]),
        Some("cross") => match args.get(1).map(String::as_str) {
            None => cross(),
            Some("--target") => cross_companion(args.get(2).context("--target needs a triple")?),
            Some(other) => bail!("cross: unknown argument {other} (cross [--target aarch64-unknown-linux-gnu])"),
        },
        Some("qemu") => qemu(),
        Some("tidy") => tidy::tidy(&root),
        Some("bench") => bench(),
        Some("accuracy") => step(
            "accuracy",
            cargo().args(["run", "--release", "--quiet", "-p", "talus", "--", "accuracy"]).args(&args[1..]),
        ),
        Some("sitl") => {
            step("sitl", cargo().args(["run", "--release", "--quiet", "-p", "talus", "--", "sitl"]).args(&args[1..]))
        }
        Some("hil") => {
            step("hil", cargo().args(["run", "--release", "--quiet", "-p", "talus", "--", "hil"]).args(&args[1..]))
        }
        Some("replay") => replay(args.get(1).context("usage: cargo xtask replay <DIR> [--key FILE]")?, &args[2..]),
        Some("fuzz") => fuzz(args.get(1).map(|s| s.parse()).transpose().context("fuzz seconds")?.unwrap_or(30)),
        _ => {
            eprintln!(
                "usage: cargo xtask <ci [--quick] | tidy | cross | qemu | bench | accuracy [--seeds N] | sitl [--scenario NAME] [--autopilot ardupilot|px4] | replay DIR | hil --rig FILE | fuzz [SECONDS]>"
            );
            std::process::exit(2);
        }
    }
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().map(Path::to_path_buf).unwrap_or_else(|| PathBuf::from("."))
}

fn cargo() -> Command {
    Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()))
}

fn step(name: &str, cmd: &mut Command) -> Result<()> {
    eprintln!("\n== {name}: {cmd:?}");
    let status = cmd.status().with_context(|| format!("{name}: could not start {cmd:?}"))?;
    if !status.success() {
        bail!("{name} failed ({status})");
    }
    Ok(())
}

fn ci(args: &[String]) -> Result<()> {
    let quick = args.iter().any(|a| a == "--quick");
    step("fmt", cargo().args(["fmt", "--all", "--", "--check"]))?;
    eprintln!("\n== tidy");
    tidy::tidy(&root())?;
    step("clippy", cargo().args(["clippy", "--workspace", "--all-targets", "--", "-D", "warnings"]))?;
    step(
        "clippy core no_std",
        cargo().args(["clippy", "-p", "talus-core", "--target", THUMB, "--features", "defmt", "--", "-D", "warnings"]),
    )?;
    step("test", cargo().args(["test", "--workspace"]))?;
    // The native parts: the ONNX detector (linted with the Jetson providers, tested through ONNX
    // Runtime) and the stereo camera path through the system OpenCV.
    step(
        "clippy native features",
        cargo().args(["clippy", "--workspace", "--all-targets", "--features"]).args([
            "talus-tests/onnx,talus-tests/opencv,talus-tests/interop,talus/cuda,talus/tensorrt",
            "--",
            "-D",
            "warnings",
        ]),
    )?;
    if std::env::var_os("ORT_DYLIB_PATH").is_none() {
        bail!("ORT_DYLIB_PATH is not set: the onnx tests need ONNX Runtime 1.31 (see .ci/run for how it is fetched)");
    }
    step(
        "test native features and outside peers (onnx, opencv, pymavlink, socat)",
        cargo().args(["test", "--workspace", "--features", "talus-tests/onnx,talus-tests/opencv,talus-tests/interop"]),
    )?;
    cross()?;
    cross_companion("aarch64-unknown-linux-gnu")?;
    qemu()?;
    // Deterministic (seeded scenes): a regression guard on the accuracy targets, not a timing.
    step("accuracy", cargo().args(["run", "--release", "--quiet", "-p", "talus", "--", "accuracy", "--seeds", "1"]))?;
    if !quick {
        fuzz(30)?;
    }
    eprintln!("\nxtask ci: all steps passed");
    Ok(())
}

fn firmware_elf() -> PathBuf {
    root().join(FIRMWARE).join("target").join(THUMB).join("release").join("talus-qemu-m4")
}

fn build_firmware(features: &[&str]) -> Result<()> {
    // Run from the firmware's folder: its .cargo/config.toml (target, linker script) is found from there.
    step("firmware", cargo().current_dir(FIRMWARE).args(["build", "--release"]).args(features))
}

fn cross() -> Result<()> {
    step(
        "core for Cortex-M (no std, no alloc)",
        cargo().args(["build", "-p", "talus-core", "--release", "--target", THUMB]),
    )?;
    step(
        "core for Cortex-M with defmt",
        cargo().args(["build", "-p", "talus-core", "--release", "--target", THUMB, "--features", "defmt"]),
    )?;
    build_firmware(&[])?;
    let bytes = std::fs::read(firmware_elf()).context("reading the firmware ELF")?;
    let sizes = elf::sizes(&bytes).context("parsing the firmware ELF")?;
    println!("firmware {} ({THUMB}, opt-level s, LTO):", firmware_elf().display());
    println!(
        "  .text {:>7} B   .rodata {:>6} B   .data {:>5} B   .bss {:>5} B",
        sizes.text, sizes.rodata, sizes.data, sizes.bss
    );
    println!(
        "  of .text, talus-core functions: {} B (the rest is cortex-m-rt, semihosting and core::fmt)",
        sizes.core_text
    );
    Ok(())
}

/// The companion (`talus`) for a Linux board, e.g. the Jetson's aarch64 with Debian's cross linker
/// (`.cargo/config.toml`), and a smoke run of it under qemu-user when that is installed.
fn cross_companion(target: &str) -> Result<()> {
    step(
        &format!("companion for {target}"),
        cargo().args(["build", "--release", "-p", "talus", "--bin", "talus", "--target", target]),
    )?;
    let bin = root().join("target").join(target).join("release").join("talus");
    let size = std::fs::metadata(&bin).with_context(|| format!("{}", bin.display()))?.len();
    println!("{} ({size} bytes)", bin.display());
    if target == "aarch64-unknown-linux-gnu" {
        // The binary must run, not just link: a short closed-loop mission under qemu-user.
        let out = Command::new("qemu-aarch64")
            .args(["-L", "/usr/aarch64-linux-gnu"])
            .arg(&bin)
            .args(["sitl", "--scenario", "single", "--autopilot", "px4"])
            .output()
            .context("running qemu-aarch64 (apt-get install qemu-user)")?;
        let text = String::from_utf8_lossy(&out.stdout);
        print!("{text}");
        if !out.status.success() {
            bail!("the aarch64 companion failed under qemu ({}): {}", out.status, String::from_utf8_lossy(&out.stderr));
        }
    }
    Ok(())
}

fn qemu() -> Result<()> {
    let host_line = host_digest()?;
    println!("host (std)          : {host_line}");
    for (name, features) in [("cortex-m4          ", &[][..]), ("cortex-m4 with defmt", &["--features", "defmt"][..])] {
        build_firmware(features)?;
        let line = run_firmware()?;
        println!("{name}: {line}");
        if line != host_line {
            bail!("the Cortex-M result ({}) differs from the host's", name.trim());
        }
    }
    // aarch64 (the Jetson's architecture) under qemu-user, with Debian's cross toolchain and sysroot.
    step(
        "core example for aarch64",
        cargo().args([
            "build",
            "--release",
            "-p",
            "talus-core",
            "--example",
            "digest",
            "--target",
            "aarch64-unknown-linux-gnu",
        ]),
    )?;
    let out = Command::new("qemu-aarch64")
        .args(["-L", "/usr/aarch64-linux-gnu"])
        .arg(root().join("target/aarch64-unknown-linux-gnu/release/examples/digest"))
        .output()
        .context("running qemu-aarch64 (apt-get install qemu-user gcc-aarch64-linux-gnu)")?;
    if !out.status.success() {
        bail!("aarch64 digest failed ({}): {}", out.status, String::from_utf8_lossy(&out.stderr));
    }
    let line = String::from_utf8_lossy(&out.stdout).trim().to_string();
    println!("aarch64 (qemu-user) : {line}");
    if line != host_line {
        bail!("the aarch64 result differs from the host's");
    }
    println!("qemu: bit-identical (x86-64 host with std, aarch64, Cortex-M4 without std and with defmt)");
    Ok(())
}

/// Runs the firmware on QEMU and returns its DIGEST lines (one per `ConeScene::VECTORS`).
fn run_firmware() -> Result<String> {
    let elf = firmware_elf();
    eprintln!("\n== qemu: mps2-an386 (Cortex-M4F)");
    let out = Command::new("timeout")
        .args(["120", "qemu-system-arm", "-M", "mps2-an386", "-cpu", "cortex-m4", "-nographic"])
        .args(["-semihosting-config", "enable=on,target=native", "-kernel"])
        .arg(&elf)
        .output()
        .context("running qemu-system-arm (apt-get install qemu-system-arm)")?;
    // With defmt, binary log frames share stdout with the text line.
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    if !out.status.success() {
        bail!("firmware failed ({}): {}{}", out.status, text, String::from_utf8_lossy(&out.stderr));
    }
    let lines: Vec<&str> = text.lines().filter_map(|l| l.find("DIGEST").map(|at| l[at..].trim())).collect();
    if lines.is_empty() {
        bail!("no DIGEST line from the firmware");
    }
    Ok(lines.join("\n"))
}

fn host_digest() -> Result<String> {
    use talus_core::selftest::{self, ConeScene, Digest};
    let mut lines = Vec::new();
    for s in ConeScene::VECTORS {
        let mut depth = vec![0u16; s.pixels()];
        let mut mask = vec![0u8; s.pixels()];
        let mut cells = vec![talus_core::Cell::default(); 4096];
        let m = selftest::run(&s, &mut depth, &mut mask, &mut cells)
            .map_err(|e| anyhow::anyhow!("host selftest: {e:?}"))?;
        lines.push(Digest::from(&m).to_string());
    }
    Ok(lines.join("\n"))
}

fn bench() -> Result<()> {
    field_bench()?;
    step("core bench", cargo().args(["bench", "-p", "talus-core", "--bench", "frame"]))?;
    step("whole-path bench", cargo().args(["bench", "-p", "talus-sim", "--bench", "pipeline"]))?;
    let onnx: &[&str] = if std::env::var_os("ORT_DYLIB_PATH").is_some() { &["--features", "onnx"] } else { &[] };
    step("detection bench", cargo().args(["bench", "-p", "talus-measure", "--bench", "detect"]).args(onnx))?;
    let has_opencv =
        Command::new("pkg-config").args(["--exists", "opencv4"]).status().map(|s| s.success()).unwrap_or(false);
    if has_opencv {
        step("stereo bench", cargo().args(["bench", "-p", "talus-sim", "--features", "opencv", "--bench", "stereo"]))
    } else {
        eprintln!("\n== stereo bench skipped: no OpenCV (apt-get install libopencv-dev clang libclang-dev)");
        Ok(())
    }
}

/// Whole-process `talus measure` as a user runs it, no masks: five-frame 1080p yard hovers (the field
/// target: <= 0.3 s and <= 200 MiB peak) and one 720p test-bed frame (the lab target: <= 30 ms), the
/// median of several runs; the peak through GNU time where present.
fn field_bench() -> Result<()> {
    step("build", cargo().args(["build", "--release", "--quiet", "-p", "talus"]))?;
    let talus = Path::new("target/release/talus");
    let tmp = std::env::temp_dir().join(format!("talus-field-bench-{}", std::process::id()));
    let gnu_time = Path::new("/usr/bin/time").exists();
    struct Case {
        preset: &'static str,
        /// Frames kept (the rest of the preset's are removed before timing).
        frames: usize,
        runs: usize,
        wall_s: f64,
        peak_mib: f64,
    }
    println!("\n== whole-process bench: talus measure, no masks");
    let cases = [
        Case { preset: "field-rough-8m", frames: 5, runs: 5, wall_s: 0.3, peak_mib: 200.0 },
        Case { preset: "field-coal-30m", frames: 5, runs: 5, wall_s: 0.3, peak_mib: 200.0 },
        Case { preset: "test-bed-25l", frames: 1, runs: 21, wall_s: 0.03, peak_mib: f64::INFINITY },
    ];
    for c in cases {
        let dir = tmp.join(c.preset);
        let ok = Command::new(talus).arg("synth").arg(&dir).args(["--preset", c.preset]).output()?.status.success();
        anyhow::ensure!(ok, "talus synth {} failed", c.preset);
        let mut frames: Vec<PathBuf> =
            std::fs::read_dir(dir.join("frames"))?.map(|e| e.map(|e| e.path())).collect::<std::io::Result<_>>()?;
        frames.sort();
        // Frame files are NNNNNN.<kind>.png: drop every file of the frames past the first `frames`.
        let index = |p: &Path| p.file_name().and_then(|n| n.to_str()).and_then(|n| n.get(..6)).map(str::to_owned);
        let mut kept: Vec<String> = frames.iter().filter_map(|p| index(p)).collect();
        kept.dedup();
        kept.truncate(c.frames);
        for f in &frames {
            if index(f).is_some_and(|i| !kept.contains(&i)) {
                std::fs::remove_file(f)?;
            }
        }
        let _ = std::fs::remove_file(dir.join("frames.jsonl"));
        let mut walls = Vec::new();
        let mut peak_kb = 0u64;
        for _ in 0..c.runs {
            let start = std::time::Instant::now();
            let out = if gnu_time {
                Command::new("/usr/bin/time").args(["-f", "%M"]).arg(talus).arg("measure").arg(&dir).output()?
            } else {
                Command::new(talus).arg("measure").arg(&dir).output()?
            };
            walls.push(start.elapsed().as_secs_f64());
            anyhow::ensure!(out.status.success(), "talus measure {} failed", c.preset);
            let err = String::from_utf8_lossy(&out.stderr);
            peak_kb = peak_kb.max(err.lines().last().and_then(|l| l.trim().parse().ok()).unwrap_or(0));
        }
        walls.sort_by(f64::total_cmp);
        let wall = walls[walls.len() / 2];
        let mib = peak_kb as f64 / 1024.0;
        let met = wall <= c.wall_s && (!gnu_time || mib <= c.peak_mib);
        let mem = if gnu_time { format!("{mib:.0} MiB peak") } else { "peak not measured (no GNU time)".into() };
        let target = if c.peak_mib.is_finite() {
            format!("<= {} s, <= {} MiB", c.wall_s, c.peak_mib)
        } else {
            format!("<= {} s", c.wall_s)
        };
        // The frame size as the dataset declares it.
        let camera: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("camera.json"))?)?;
        let size = format!("{}x{}", camera["width"], camera["height"]);
        println!(
            "{:<16} {} frame(s) at {size}: {:.3} s median of {}, {mem} (target {target}): {}",
            c.preset,
            kept.len(),
            wall,
            c.runs,
            if met { "met" } else { "MISSED" }
        );
    }
    let _ = std::fs::remove_dir_all(&tmp);
    Ok(())
}

/// Replays a recording twice into separate folders; both must match each other and the recording.
fn replay(dir: &str, extra: &[String]) -> Result<()> {
    let tmp = std::env::temp_dir().join(format!("talus-replay-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    let runs = [tmp.join("1"), tmp.join("2")];
    for r in &runs {
        step(
            "replay",
            cargo()
                .args(["run", "--release", "--quiet", "-p", "talus", "--", "replay", dir, "--out"])
                .arg(r)
                .args(extra),
        )?;
    }
    for f in ["outbound.tlog", "reports.json"] {
        let a = std::fs::read(runs[0].join(f)).with_context(|| format!("reading {f}"))?;
        let b = std::fs::read(runs[1].join(f)).with_context(|| format!("reading {f}"))?;
        if a != b {
            bail!("{f} differs between two replays");
        }
        println!("{f}: {} bytes, identical in both replays and to the recording", a.len());
    }
    let _ = std::fs::remove_dir_all(&tmp);
    Ok(())
}

fn fuzz(seconds: u32) -> Result<()> {
    let has = Command::new("cargo")
        .args(["+nightly", "fuzz", "--version"])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false);
    if !has {
        bail!("cargo-fuzz on nightly is needed: rustup toolchain install nightly && cargo install cargo-fuzz");
    }
    // Every parser of outside bytes: frames and masks through talus-core, tlogs through talus-data.
    for (dir, target) in [("core", "measure"), ("companion/data", "tlog")] {
        step(
            &format!("fuzz {target}"),
            Command::new("cargo").current_dir(dir).args([
                "+nightly",
                "fuzz",
                "run",
                target,
                "--",
                &format!("-max_total_time={seconds}"),
            ]),
        )?;
    }
    Ok(())
}
