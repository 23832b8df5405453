//! `talus`: the companion-computer command line. Arguments are parsed here; work happens in the library.
//! Exit codes: 0 success, 2 bad input (one line on stderr naming the file and the problem), 1 other failures.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use talus_companion::dataset::{Dataset, InputError};
use talus_companion::{measure, report, seed, synth};

#[derive(Parser)]
#[command(name = "talus", version, about = "Heap volumes from a depth camera, on the fly")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Measure the heaps in an RGB-D dataset folder (camera.json + frames/NNNNNN.depth.png ...).
    Measure {
        /// The dataset folder (or give --source).
        #[arg(required_unless_present = "source", conflicts_with = "source")]
        dataset: Option<PathBuf>,
        #[command(flatten)]
        live: LiveArgs,
        /// Frames to capture from --source and fuse.
        #[arg(long, default_value_t = 5, requires = "source")]
        frames: usize,
        /// Print exactly one JSON object on stdout instead of the table.
        #[arg(long)]
        json: bool,
        /// Material, for its angle of repose (sand, gravel, crushed-stone, iron-ore, ...).
        #[arg(long, conflicts_with = "repose_deg")]
        material: Option<String>,
        /// Angle of repose for the infill, degrees (default: mimicked from the heap's own slopes).
        #[arg(long)]
        repose_deg: Option<f32>,
        /// Camera height above the ground, m: used only when the ground is not visible (and said so).
        #[arg(long)]
        camera_height: Option<f32>,
        /// Grid cell side, mm (default: derived from the ground sample distance).
        #[arg(long)]
        grid_mm: Option<f32>,
        /// Disparity noise of the stereo camera, pixels (default 0.2, or camera.json's).
        #[arg(long)]
        sigma_disparity: Option<f32>,
        /// Stereo baseline, m (default 0.063 (ZED Mini), or camera.json's).
        #[arg(long)]
        baseline_m: Option<f32>,
        /// Write a picture: height colour map, heap outlines, ids and volumes.
        #[arg(long)]
        report: Option<PathBuf>,
        /// Heap detector where the dataset has no masks: `geometric` or `onnx:<model.onnx>` (a sidecar
        /// `<model>.json` gives classes -> materials and thresholds).
        #[arg(long)]
        detector: Option<String>,
        /// ONNX execution provider: cpu, cuda or tensorrt (no silent fallback to the CPU).
        #[arg(long)]
        provider: Option<String>,
        /// Measure only detections at least this confident (default: the sidecar's, else 0.9).
        #[arg(long)]
        min_score: Option<f32>,
    },
    /// Record a live (or recorded side-by-side) stereo source as a dataset folder that `talus measure`
    /// reads: depth from SGBM in the rectified left camera, and its RGB.
    Record {
        /// Output folder.
        out: PathBuf,
        #[command(flatten)]
        live: LiveArgs,
        /// Frames to record (a file source may end sooner).
        #[arg(long, default_value_t = 30)]
        frames: usize,
    },
    /// Write a synthetic dataset with exact volumes (truth.json) from a preset scene.
    Synth {
        /// Output folder.
        out: PathBuf,
        /// Scene preset (test-bed-4l .. test-bed-25l, irregular-masks, holes, tilt-slope, two-heaps,
        /// windrow-vga, yard).
        #[arg(long)]
        preset: String,
        /// Seed for placement and noise.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Also render what a ZED Mini-like side-by-side camera sees at this resolution (hd720, vga ...):
        /// `stereo/sbs.avi` and the rig's `stereo/SN<serial>.conf` (needs the opencv feature).
        #[arg(long)]
        stereo: Option<String>,
    },
    /// The built-in default: synthesize the seed paper's test bed (mason sand heaps of 4-25 L under a
    /// ZED Mini at 1 m), measure it, print measured vs truth, and write a report picture.
    Demo {
        /// Folder for the synthesized datasets and pictures (default: a folder in the temp dir).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Closed-loop SITL missions: simulated FC + camera + the companion, in simulated time.
    Sitl {
        /// One scenario (default: all): single, yard, takeover, link-drop, lossy, half-view, wind, fence.
        #[arg(long)]
        scenario: Option<String>,
        /// ardupilot or px4 (default: both).
        #[arg(long)]
        autopilot: Option<String>,
        /// Print the companion's and the FC's log as it goes.
        #[arg(long, short)]
        verbose: bool,
    },
    /// Accuracy table over every preset, with the seed method as a baseline (`cargo xtask accuracy`).
    Accuracy {
        /// Seeds per preset.
        #[arg(long, default_value_t = 3)]
        seeds: u64,
        /// Folder for the synthesized datasets (default: a folder in the temp dir).
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

/// A side-by-side stereo source (feature `opencv`).
#[derive(clap::Args)]
struct LiveArgs {
    /// Stereo source: `uvc:/dev/videoN` (V4L2 camera streaming both eyes side by side) or
    /// `video:<file>` (a recorded side-by-side video).
    #[arg(long)]
    source: Option<String>,
    /// Rig calibration: a ZED factory file `SN<serial>.conf` or an OpenCV stereo YAML.
    #[arg(long, requires = "source")]
    calib: Option<PathBuf>,
    /// Capture resolution per eye: hd2k, hd1080, hd720 or vga.
    #[arg(long, default_value = "hd720", requires = "source")]
    resolution: String,
}

impl LiveArgs {
    /// Captures `frames` frames into an in-memory dataset.
    fn capture(&self, frames: usize) -> Result<Dataset> {
        let Some(source) = &self.source else { anyhow::bail!(InputError("--source is required".into())) };
        let spec = talus_companion::stereo::SourceSpec::parse(source)?;
        let res = talus_companion::stereo::calib::Resolution::parse(&self.resolution).map_err(InputError)?;
        let Some(calib) = &self.calib else {
            anyhow::bail!(InputError("--source needs --calib <SN*.conf | stereo.yaml>".into()))
        };
        let calib = talus_companion::stereo::load_calib(calib, res)?;
        #[cfg(feature = "opencv")]
        {
            talus_companion::stereo::live::capture_dataset(&spec, &calib, frames)
        }
        #[cfg(not(feature = "opencv"))]
        {
            let _ = (spec, calib, frames);
            Err(InputError("stereo sources need talus built with --features opencv (and libopencv-dev)".into()).into())
        }
    }
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            if let Some(input) = e.downcast_ref::<InputError>() {
                eprintln!("talus: {input}");
                ExitCode::from(2)
            } else {
                eprintln!("talus: {e:#}");
                ExitCode::from(1)
            }
        }
    }
}

fn progress_bar(done: usize, total: usize) {
    let mut err = std::io::stderr();
    if total < 2 || !err.is_terminal() {
        return;
    }
    let width = 30;
    let filled = done * width / total.max(1);
    let _ = write!(err, "\r[{}{}] frame {done}/{total}", "=".repeat(filled), " ".repeat(width - filled));
    if done == total {
        let _ = writeln!(err);
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Measure {
            dataset,
            live,
            frames,
            json,
            material,
            repose_deg,
            camera_height,
            grid_mm,
            sigma_disparity,
            baseline_m,
            report: picture,
            detector,
            provider,
            min_score,
        } => {
            let opts = measure::Options {
                material,
                repose_deg,
                camera_height_m: camera_height,
                grid_mm,
                sigma_disparity_px: sigma_disparity,
                baseline_m,
                detector,
                provider,
                min_score,
            };
            opts.config()?;
            let ds = match &dataset {
                Some(d) => Dataset::open(d)?,
                None => live.capture(frames)?,
            };
            let (r, _, mask) = measure::measure(&ds, &opts, progress_bar)?;
            if json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                print!("{}", measure::table(&r));
            }
            if let Some(p) = picture {
                report::write(&p, &ds.intrinsics, &ds.frames[0].depth, ds.camera.depth_scale as f32, &mask, &r)?;
                if !json {
                    println!("report: {}", p.display());
                }
            }
            Ok(())
        }
        Command::Record { out, live, frames } => {
            let ds = live.capture(frames)?;
            ds.write(&out)?;
            println!("wrote {} ({} frames from {})", out.display(), ds.frames.len(), ds.root.display());
            Ok(())
        }
        Command::Synth { out, preset, seed, stereo } => {
            let res = stereo
                .as_deref()
                .map(talus_companion::stereo::calib::Resolution::parse)
                .transpose()
                .map_err(InputError)?;
            let p = synth::preset(&preset, seed)?;
            synth::write(&p, seed, &out)?;
            println!("wrote {} ({} frames, truth.json)", out.display(), p.frames);
            if let Some(res) = res {
                let (conf, video) = synth::write_stereo(&p, seed, &out, res, p.frames)?;
                println!("stereo: {} and {}", video.display(), conf.display());
            }
            Ok(())
        }
        Command::Demo { out } => demo(&out.unwrap_or_else(|| std::env::temp_dir().join("talus-demo"))),
        Command::Sitl { scenario, autopilot, verbose } => sitl(scenario.as_deref(), autopilot.as_deref(), verbose),
        Command::Accuracy { seeds, out } => {
            accuracy(seeds, &out.unwrap_or_else(|| std::env::temp_dir().join("talus-accuracy")))
        }
    }
}

#[derive(serde::Deserialize)]
struct TruthHeap {
    id: u16,
    volume_m3: f64,
}
#[derive(serde::Deserialize)]
struct Truth {
    heaps: Vec<TruthHeap>,
}

fn truth(dir: &Path) -> Result<Truth> {
    let p = dir.join("truth.json");
    serde_json::from_str(&std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?)
        .with_context(|| format!("parsing {}", p.display()))
}

/// One heap of a synthesized dataset: exact, measured, 1-sigma and the seed method's volume, m^3.
struct Row {
    id: u16,
    truth: f64,
    measured: f64,
    sigma: f64,
    seed: f64,
}

/// A synthesized dataset measured against its truth.
struct Evaluation {
    rows: Vec<Row>,
    report: measure::Report,
    dataset: Dataset,
    mask: Vec<u16>,
}

fn evaluate(dir: &Path, opts: &measure::Options, camera_height_m: f64) -> Result<Evaluation> {
    let ds = Dataset::open(dir)?;
    let t = truth(dir)?;
    let (r, _, mask) = measure::measure(&ds, opts, |_, _| {})?;
    let m = ds.camera.intrinsic_matrix;
    let rows = t
        .heaps
        .iter()
        .map(|th| {
            let got = r.heaps.iter().find(|h| h.id == th.id);
            Row {
                id: th.id,
                truth: th.volume_m3,
                measured: got.map_or(0.0, |h| h.volume_m3),
                sigma: got.map_or(0.0, |h| h.sigma_m3),
                seed: seed::volume_m3(
                    &ds.frames[0].depth,
                    ds.camera.depth_scale,
                    &mask,
                    th.id,
                    m[0],
                    m[4],
                    camera_height_m,
                ),
            }
        })
        .collect();
    Ok(Evaluation { rows, report: r, dataset: ds, mask })
}

fn demo(out: &Path) -> Result<()> {
    println!("Test bed: mason sand cones at their 34 deg repose, ZED Mini 1280x720 from 1.0 m, 3 hover frames each");
    println!("datasets and pictures: {}", out.display());
    println!(
        "{:>8} {:>10} {:>11} {:>9} {:>9} {:>10} {:>9}",
        "heap", "truth L", "measured L", "error %", "sigma L", "seed L", "seed err"
    );
    let (mut sum, mut worst, mut inside, mut n) = (0.0, 0.0f64, 0, 0);
    let opts = measure::Options { material: Some("sand".into()), ..Default::default() };
    for litres in [4, 5, 10, 15, 20, 25] {
        let name = format!("test-bed-{litres}l");
        let dir = out.join(&name);
        let p = synth::preset(&name, 1)?;
        synth::write(&p, 1, &dir)?;
        let ev = evaluate(&dir, &opts, p.scene.camera_height_m)?;
        let ds = &ev.dataset;
        report::write(
            &dir.join("report.png"),
            &ds.intrinsics,
            &ds.frames[0].depth,
            ds.camera.depth_scale as f32,
            &ev.mask,
            &ev.report,
        )?;
        for Row { truth: t, measured: v, sigma: s, seed: sv, .. } in ev.rows {
            let e = (v - t) / t;
            println!(
                "{:>6} L {:>10.3} {:>11.3} {:>+9.3} {:>9.3} {:>10.3} {:>+8.2}%",
                litres,
                t * 1e3,
                v * 1e3,
                100.0 * e,
                s * 1e3,
                sv * 1e3,
                100.0 * (sv - t) / t
            );
            sum += e.abs();
            worst = worst.max(e.abs());
            inside += usize::from((v - t).abs() <= 2.0 * s);
            n += 1;
        }
    }
    println!(
        "mean |error| {:.3} %, max {:.3} % (seed paper: 4.49 % mean, 9.8 % max); truth within 2 sigma: {inside}/{n}",
        100.0 * sum / n as f64,
        100.0 * worst
    );
    println!("report picture: {}", out.join("test-bed-25l").join("report.png").display());
    Ok(())
}

fn accuracy(seeds: u64, out: &Path) -> Result<()> {
    println!(
        "{:<16} {:>4} {:>3} {:>13} {:>13} {:>9} {:>9} {:>10}",
        "preset", "seed", "id", "truth m3", "measured m3", "error %", "sigma %", "seed err %"
    );
    let mut all = Vec::new();
    let mut per_preset: Vec<(String, f64, f64, f64, usize)> = Vec::new();
    for name in synth::PRESETS {
        let (mut sum, mut worst, mut seed_sum, mut n) = (0.0, 0.0f64, 0.0, 0usize);
        for s in 1..=seeds {
            let dir = out.join(format!("{name}-{s}"));
            let p = synth::preset(name, s)?;
            synth::write(&p, s, &dir)?;
            let ev = evaluate(&dir, &measure::Options::default(), p.scene.camera_height_m)?;
            for Row { id, truth: t, measured: v, sigma: sg, seed: sv } in ev.rows {
                let e = (v - t) / t;
                println!(
                    "{name:<16} {s:>4} {id:>3} {t:>13.6} {v:>13.6} {:>+9.3} {:>9.3} {:>+10.2}",
                    100.0 * e,
                    100.0 * sg / t,
                    100.0 * (sv - t) / t
                );
                sum += e.abs();
                worst = worst.max(e.abs());
                seed_sum += ((sv - t) / t).abs();
                n += 1;
                all.push((e, (v - t).abs() <= 2.0 * sg));
            }
        }
        per_preset.push((name.to_string(), sum / n as f64, worst, seed_sum / n as f64, n));
    }
    println!(
        "\n{:<16} {:>4} {:>12} {:>11} {:>16} {:>8}",
        "preset", "n", "mean |err| %", "max |err| %", "seed mean |err| %", "target"
    );
    let mut ok = true;
    for (name, mean, worst, seed_mean, n) in &per_preset {
        let (target_mean, target_max) =
            if name.starts_with("test-bed") { (0.002, 0.006) } else { (0.007, f64::INFINITY) };
        let pass = *mean < target_mean && *worst < target_max;
        ok &= pass;
        println!(
            "{name:<16} {n:>4} {:>12.3} {:>11.3} {:>16.2} {:>8}",
            100.0 * mean,
            100.0 * worst,
            100.0 * seed_mean,
            if pass { "met" } else { "MISSED" }
        );
    }
    let bed: Vec<f64> = per_preset.iter().filter(|p| p.0.starts_with("test-bed")).map(|p| p.1 * p.4 as f64).collect();
    let bed_n: usize = per_preset.iter().filter(|p| p.0.starts_with("test-bed")).map(|p| p.4).sum();
    let bed_max = per_preset.iter().filter(|p| p.0.starts_with("test-bed")).map(|p| p.2).fold(0.0, f64::max);
    let inside = all.iter().filter(|x| x.1).count();
    let share = inside as f64 / all.len() as f64;
    println!(
        "\ntest bed: mean |error| {:.3} % (target < 0.2), max {:.3} % (target < 0.6); truth within 2 sigma: {inside}/{} = {:.0} % (target >= 90 %)",
        100.0 * bed.iter().sum::<f64>() / bed_n as f64,
        100.0 * bed_max,
        all.len(),
        100.0 * share
    );
    ok &= share >= 0.9;
    if !ok {
        anyhow::bail!("accuracy targets missed");
    }
    Ok(())
}

fn sitl(only: Option<&str>, autopilot: Option<&str>, verbose: bool) -> Result<()> {
    use talus_companion::sim::{fc::Kind, scenario};
    let kinds = match autopilot {
        None => vec![Kind::ArduPilot, Kind::Px4],
        Some(a) => {
            vec![Kind::parse(a).ok_or_else(|| InputError(format!("--autopilot {a}: expected ardupilot or px4")))?]
        }
    };
    let names: Vec<&str> = match only {
        None => scenario::SCENARIOS.to_vec(),
        Some(n) if scenario::SCENARIOS.contains(&n) => vec![n],
        Some(n) => {
            return Err(
                InputError(format!("--scenario {n}: expected one of {}", scenario::SCENARIOS.join(", "))).into()
            );
        }
    };
    println!(
        "{:<10} {:<9} {:>4} {:>10} {:>10} {:>8} {:>8} {:>9} {:>6}  result",
        "scenario", "autopilot", "heap", "truth m3", "measured", "error %", "sigma %", "report s", "max m"
    );
    let mut failed = Vec::new();
    for name in names {
        for &kind in &kinds {
            let s = scenario::scenario(name, kind).context("scenario")?;
            let t0 = std::time::Instant::now();
            let o = scenario::run(&s, |l| {
                if verbose {
                    println!("    {l}");
                }
            })?;
            let wall = t0.elapsed().as_secs_f64();
            for h in &o.heaps {
                let (m, sg, t) = h.reports.first().map_or((f64::NAN, f64::NAN, f64::NAN), |r| *r);
                println!(
                    "{:<10} {:<9} {:>4} {:>10.3} {:>10.3} {:>+8.2} {:>8.2} {:>9.1} {:>6.1}  {}",
                    o.name,
                    o.kind,
                    h.id,
                    h.truth_m3,
                    m,
                    100.0 * (m - h.truth_m3) / h.truth_m3,
                    100.0 * sg / h.truth_m3,
                    t,
                    o.max_dist_m,
                    if h.reports.len() == 1 {
                        "reported once"
                    } else if h.reports.is_empty() {
                        "not reported"
                    } else {
                        "REPORTED TWICE"
                    }
                );
            }
            let extra = [
                o.takeover_stop_s.map(|d| format!("setpoints stopped {:.2} s after the takeover was seen", d)),
                o.link_drop_stop_s.map(|d| format!("setpoints stopped {:.2} s into the outage", d)),
            ];
            for e in extra.iter().flatten() {
                println!("{:<20} {e}", "");
            }
            println!(
                "{:<20} {} setpoints, {} frames, {:.1} s simulated after the start in {wall:.1} s wall: {}",
                "",
                o.setpoints,
                o.frames,
                o.last_report_s.unwrap_or(f64::NAN),
                if o.passed() { "PASS".to_string() } else { format!("FAIL: {}", o.violations.join("; ")) }
            );
            if !o.passed() {
                failed.push(format!("{name}/{}", kind.name()));
            }
        }
    }
    if !failed.is_empty() {
        anyhow::bail!("SITL scenarios failed: {}", failed.join(", "));
    }
    println!("all scenarios passed");
    Ok(())
}
