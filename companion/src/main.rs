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
        /// Append the results to this site log (one file per site; `talus history` reads it): each
        /// heap and pit gets its site id, matched by place and size in the flight controller's local
        /// frame (from the dataset's telemetry.tlog, or --position and --yaw-deg).
        #[arg(long)]
        site: Option<PathBuf>,
        /// The flight this hover belongs to (one local frame); default: the tlog's FLIGHT_INFORMATION
        /// UUID, else the dataset folder (registered to the site on its own).
        #[arg(long, requires = "site")]
        flight: Option<String>,
        /// When the hover was: Unix seconds or YYYY-MM-DDTHH:MM:SSZ; default: the tlog's first timestamp.
        #[arg(long, requires = "site")]
        time: Option<String>,
        /// The vehicle's local position north,east,down in metres; default: the tlog's LOCAL_POSITION_NED.
        #[arg(long, requires = "site", allow_hyphen_values = true, value_delimiter = ',')]
        position: Option<Vec<f64>>,
        /// The vehicle's heading, degrees; default: the tlog's ATTITUDE.
        #[arg(long, requires = "site", allow_hyphen_values = true)]
        yaw_deg: Option<f64>,
    },
    /// A site's history from its log: each heap's and pit's volume over time, change rate (m3/h) with
    /// its 1-sigma, changes beyond 2 sigma flagged, removed objects closed; optionally a PNG plot.
    History {
        /// The site log (`talus measure --site`, `talus fly --site`).
        site: PathBuf,
        /// Print exactly one JSON object on stdout instead of the table.
        #[arg(long)]
        json: bool,
        /// Write volume over time per object as a PNG.
        #[arg(long)]
        plot: Option<PathBuf>,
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
        /// windrow-vga, yard, pits), or `changing-site`: a site that changes over six hours, one
        /// dataset per hover of four flights (for `talus measure --site` and `talus history`).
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
    /// The built-in default: a whole survey. A simulated flight controller and camera and the companion
    /// fly over a yard of heaps through loopback UDP; the flight prints as it goes, then each heap's
    /// measured volume against the truth. (`--test-bed`: the seed paper's test bed instead.)
    Demo {
        /// ardupilot or px4.
        #[arg(long, default_value = "ardupilot")]
        autopilot: String,
        /// SITL scenario to fly (single, yard, takeover, link-drop, lossy, half-view, wind, fence).
        #[arg(long, default_value = "yard")]
        scenario: String,
        /// Simulated seconds per wall-clock second (the camera renders in real time: above 1 it may
        /// fall behind on a small machine, and the survey slows down rather than fails).
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// Where a ground station listens (QGroundControl: 127.0.0.1:14550); "none" to send nothing.
        #[arg(long, default_value = "127.0.0.1:14550")]
        gcs: String,
        /// Record the flight (replay it with `cargo xtask replay DIR`).
        #[arg(long)]
        record: Option<PathBuf>,
        /// Append every report to this site log (`talus history` reads it).
        #[arg(long)]
        site: Option<PathBuf>,
        /// Instead: synthesize the seed paper's test bed (mason sand heaps of 4-25 L under a ZED Mini at
        /// 1 m), measure it, print measured vs truth and write report pictures.
        #[arg(long)]
        test_bed: bool,
        /// Folder for the test bed's datasets and pictures (default: a folder in the temp dir).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Fly surveys: the companion on a MAVLink link to the flight controller.
    Fly(FlyArgs),
    /// Replay a `talus fly --record` folder: the recorded inputs at their ticks, the outputs compared.
    Replay {
        dir: PathBuf,
        /// Write the replay's outbound MAVLink (tlog) and reports here.
        #[arg(long)]
        out: Option<PathBuf>,
        /// The signing key of a signed flight.
        #[arg(long)]
        key: Option<PathBuf>,
    },
    /// Check a bench rig (hil/rigs/<name>.toml): link, heartbeat, FC parameters, message rates,
    /// signing, a guidance dry run, then the SITL scenarios the rig does not skip.
    Hil {
        #[arg(long)]
        rig: PathBuf,
        /// Actually send the dry run's setpoints (props off!).
        #[arg(long)]
        send_setpoints: bool,
        /// Only the bench checks, no scenarios.
        #[arg(long)]
        bench_only: bool,
    },
    /// Run the simulated flight controller as a UDP peer (for `talus fly --link udpout:...` and QGC).
    SimFc {
        #[arg(long, default_value = "ardupilot")]
        autopilot: String,
        /// The scene (a SITL scenario name).
        #[arg(long, default_value = "yard")]
        scenario: String,
        /// Listen here for the companion: ADDR:PORT (UDP) or serial:DEV:BAUD (a UART or pty).
        #[arg(long, default_value = "127.0.0.1:14540")]
        listen: String,
        #[arg(long, default_value = "127.0.0.1:14550")]
        gcs: String,
        #[arg(long, default_value_t = 1.0)]
        speed: f64,
        /// Sign what the FC sends and require signatures on what it receives (the companion's key).
        #[arg(long)]
        signing_key: Option<PathBuf>,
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
            site,
            flight,
            time,
            position,
            yaw_deg,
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
            let (r, measured, mask) = measure::measure(&ds, &opts, progress_bar)?;
            if json {
                println!("{}", serde_json::to_string(&r)?);
            } else {
                print!("{}", measure::table(&r));
            }
            if let Some(log) = site {
                let added = file_in_site(&log, &ds, &measured, &opts, flight, time, position, yaw_deg)?;
                if !json {
                    print!("{}", site_summary(&log, &added));
                }
            }
            if let Some(p) = picture {
                report::write(&p, &ds.intrinsics, &ds.frames[0].depth, ds.camera.depth_scale as f32, &mask, &r)?;
                if !json {
                    println!("report: {}", p.display());
                }
            }
            Ok(())
        }
        Command::History { site, json, plot } => {
            let c = talus_companion::site::log::read(&site)?;
            if c.records.is_empty() && c.corrupt == 0 && !c.torn {
                return Err(InputError(format!("{}: no site log here (or it is empty)", site.display())).into());
            }
            let h = talus_companion::site::history::build(&c.records, c.corrupt, c.torn);
            if json {
                println!("{}", serde_json::to_string(&h)?);
            } else {
                print!("{}", talus_companion::site::history::table(&site.display().to_string(), &h));
            }
            if let Some(p) = plot {
                talus_companion::site::plot::write(&p, &h)?;
                if !json {
                    println!("plot: {}", p.display());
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
            if preset == "changing-site" {
                let dirs = talus_companion::sequence::write(&out, seed, 2)?;
                println!(
                    "wrote {} hovers of a changing site under {} (sequence.json has the truth):",
                    dirs.len(),
                    out.display()
                );
                for d in &dirs {
                    println!("  {}", d.display());
                }
                return Ok(());
            }
            let p = synth::preset(&preset, seed)?;
            synth::write(&p, seed, &out)?;
            println!("wrote {} ({} frames, truth.json)", out.display(), p.frames);
            if let Some(res) = res {
                let (conf, video) = synth::write_stereo(&p, seed, &out, res, p.frames)?;
                println!("stereo: {} and {}", video.display(), conf.display());
            }
            Ok(())
        }
        Command::Demo { autopilot, scenario, speed, gcs, record, site, test_bed, out } => {
            if test_bed {
                return demo(&out.unwrap_or_else(|| std::env::temp_dir().join("talus-demo")));
            }
            mission(&autopilot, &scenario, speed, &gcs, record, site)
        }
        Command::Fly(a) => fly(a),
        Command::Hil { rig, send_setpoints, bench_only } => hil(&rig, send_setpoints, bench_only),
        Command::Replay { dir, out, key } => replay(&dir, out.as_deref(), key.as_deref()),
        Command::SimFc { autopilot, scenario, listen, gcs, speed, signing_key } => {
            sim_fc(&autopilot, &scenario, &listen, &gcs, speed, signing_key.as_deref())
        }
        Command::Sitl { scenario, autopilot, verbose } => sitl(scenario.as_deref(), autopilot.as_deref(), verbose),
        Command::Accuracy { seeds, out } => {
            accuracy(seeds, &out.unwrap_or_else(|| std::env::temp_dir().join("talus-accuracy")))
        }
    }
}

/// Places a measured dataset in its site log (see `talus measure --site`).
#[allow(clippy::too_many_arguments)]
fn file_in_site(
    log: &Path,
    ds: &Dataset,
    measured: &[talus_core::HeapMeasurement],
    opts: &measure::Options,
    flight: Option<String>,
    time: Option<String>,
    position: Option<Vec<f64>>,
    yaw_deg: Option<f64>,
) -> Result<Vec<talus_companion::site::Record>> {
    use talus_companion::site;
    let tel = ds.telemetry.clone().unwrap_or_default();
    let where_ = || format!("{} (--site)", ds.root.display());
    let t_us = match time {
        Some(t) => site::parse_time_us(&t)
            .ok_or_else(|| InputError(format!("--time: {t:?} is not Unix seconds or YYYY-MM-DDTHH:MM:SSZ")))?,
        None => tel.start_us.filter(|&t| t > 0).ok_or_else(|| {
            InputError(format!("{}: no time; give --time (the dataset has no telemetry.tlog timestamps)", where_()))
        })?,
    };
    let position_ned_m = match position.as_deref() {
        Some([n, e, d]) => [*n, *e, *d],
        Some(_) => return Err(InputError("--position: give north,east,down in metres".into()).into()),
        None => tel.position_ned_m.map(|p| p.map(f64::from)).ok_or_else(|| {
            InputError(format!(
                "{}: no local position; give --position N,E,D (the dataset's telemetry.tlog has no LOCAL_POSITION_NED)",
                where_()
            ))
        })?,
    };
    let yaw = match yaw_deg.or(tel.yaw_deg.map(f64::from)) {
        Some(y) if y.is_finite() => y.to_radians(),
        _ => {
            return Err(InputError(format!(
                "{}: no heading; give --yaw-deg (no ATTITUDE in telemetry.tlog)",
                where_()
            ))
            .into());
        }
    };
    let place = site::Placement {
        t_us,
        position_ned_m,
        attitude_rad: [f64::from(tel.roll_deg).to_radians(), f64::from(tel.pitch_deg).to_radians(), yaw],
    };
    let flight = flight
        .or_else(|| tel.flight_uuid.map(|u| format!("uuid-{u:016x}")))
        .unwrap_or_else(|| ds.root.display().to_string());
    let (cfg, _) = opts.config()?;
    let hover = site::hover_from_dataset(ds, measured, &cfg.noise, &place, &flight)?;
    site::file_hover(log, &hover)
}

/// One line per record `talus measure --site` added.
fn site_summary(log: &Path, added: &[talus_companion::site::Record]) -> String {
    use talus_companion::site::Record;
    let mut s = String::new();
    for r in added {
        match r {
            Record::Survey(v) => {
                s += &format!(
                    "site {}: flight {} at offset ({:+.2}, {:+.2}) m, registration {:.2}{}\n",
                    log.display(),
                    v.flight,
                    v.offset_m[0],
                    v.offset_m[1],
                    v.registration,
                    if v.registration < 0.5 {
                        " (weak: few of the site's objects matched this hover's; check the ids below)"
                    } else {
                        ""
                    }
                )
            }
            Record::Measurement(m) => {
                s += &format!(
                    "  {} {} at ({:+.2}, {:+.2}) m: {:.6} m3 ({}, confidence {:.2})\n",
                    m.kind,
                    m.id,
                    m.centroid_m[0],
                    m.centroid_m[1],
                    m.volume_m3,
                    if m.new { "new" } else { "matched" },
                    m.confidence
                )
            }
            Record::Closed(c) => s += &format!("  object {} closed: {}\n", c.id, c.reason),
        }
    }
    s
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
                if s.monitor_s > 0.0 {
                    let worst = h
                        .reports
                        .iter()
                        .zip(&h.truth_at_report_m3)
                        .map(|(r, v)| 100.0 * (r.0 - v) / v)
                        .fold(0.0f64, |a, e| if e.abs() > a.abs() { e } else { a });
                    let (rate, rs) = h.rates.last().copied().unwrap_or((f64::NAN, f64::NAN));
                    let truth = s.growth_m3_per_h.unwrap_or(f64::NAN);
                    println!(
                        "{:<10} {:<9} {:>4} {:>10.3} {:>10.3} {:>+8.2} {:>8.2} {:>9.1} {:>6.1}  monitored: {} measurements, worst {worst:+.2} %, rate {rate:+.2} +-{rs:.2} m3/h (truth {truth:+.2}, {:+.2} %)",
                        o.name,
                        o.kind,
                        h.id,
                        h.truth_at_report_m3.first().copied().unwrap_or(f64::NAN),
                        m,
                        100.0 * (m - h.truth_at_report_m3.first().copied().unwrap_or(f64::NAN)) / h.truth_m3,
                        100.0 * sg / h.truth_m3,
                        t,
                        o.max_dist_m,
                        h.reports.len(),
                        100.0 * (rate - truth) / truth
                    );
                    continue;
                }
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

fn kind_of(s: &str) -> Result<talus_companion::sim::fc::Kind> {
    talus_companion::sim::fc::Kind::parse(s)
        .ok_or_else(|| InputError(format!("--autopilot {s}: expected ardupilot or px4")).into())
}

fn gcs_addr(s: &str) -> Result<Option<std::net::SocketAddr>> {
    if s == "none" {
        return Ok(None);
    }
    s.parse().map(Some).map_err(|_| InputError(format!("--gcs {s}: expected ADDR:PORT or none")).into())
}

fn stop_flag() -> std::sync::Arc<std::sync::atomic::AtomicBool> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let s = stop.clone();
    // Ctrl-C / SIGTERM end the loop cleanly, so a recording is finished.
    let _ = ctrlc::set_handler(move || s.store(true, std::sync::atomic::Ordering::Relaxed));
    stop
}

fn mission(
    autopilot: &str,
    scenario: &str,
    speed: f64,
    gcs: &str,
    record: Option<PathBuf>,
    site: Option<PathBuf>,
) -> Result<()> {
    use talus_companion::sim::demo;
    let kind = kind_of(autopilot)?;
    if !talus_companion::sim::scenario::SCENARIOS.contains(&scenario) {
        return Err(InputError(format!(
            "--scenario {scenario}: expected one of {}",
            talus_companion::sim::scenario::SCENARIOS.join(", ")
        ))
        .into());
    }
    if !(speed.is_finite() && speed > 0.0 && speed <= 20.0) {
        return Err(InputError(format!("--speed {speed}: expected 0 < speed <= 20")).into());
    }
    let gcs = gcs_addr(gcs)?;
    println!(
        "Survey demo: simulated {} flight controller + simulated 424x240 stereo camera + the Talus companion,",
        if kind == talus_companion::sim::fc::Kind::Px4 { "PX4" } else { "ArduPilot" }
    );
    println!("over loopback UDP at {speed}x real time; scenario {scenario}. The flight:");
    let r = demo::run(demo::DemoOptions {
        kind,
        scenario: scenario.into(),
        speed,
        gcs,
        record: record.clone(),
        site: site.clone(),
        quiet: false,
    })?;
    println!("\n{:>6} {:>10} {:>12} {:>9} {:>10}", "heap", "truth m3", "measured m3", "error %", "sigma m3");
    let mut worst = 0.0f64;
    let mut missing = 0;
    for row in &r.rows {
        match &row.report {
            Some(rep) => {
                let e = (rep.volume_m3 - row.truth_m3) / row.truth_m3;
                worst = worst.max(e.abs());
                println!(
                    "{:>6} {:>10.3} {:>12.3} {:>+9.2} {:>10.3}",
                    row.id,
                    row.truth_m3,
                    rep.volume_m3,
                    100.0 * e,
                    rep.sigma_m3
                );
                if let (Some(q), Some(qs)) = (rep.rate_m3_per_h, rep.rate_sigma_m3_per_h) {
                    let n = r.reports.iter().filter(|x| x.heap == rep.heap).count();
                    let truth =
                        talus_companion::sim::scenario::scenario(scenario, kind).and_then(|s| s.growth_m3_per_h);
                    println!(
                        "{:>6} monitored: {n} measurements, change rate {q:+.2} +-{qs:.2} m3/h{}",
                        "",
                        truth.map_or_else(String::new, |t| format!(" (truth {t:+.2}, {:+.2} %)", 100.0 * (q - t) / t))
                    );
                }
            }
            None => {
                missing += 1;
                println!("{:>6} {:>10.3} {:>12} {:>9} {:>10}", row.id, row.truth_m3, "-", "-", "-");
            }
        }
    }
    println!(
        "{} report(s), worst error {:.2} % (seed paper: 4.5 % mean, 9-29 s per estimate); {:.1} s wall",
        r.reports.len(),
        100.0 * worst,
        r.wall_s
    );
    if let Some(d) = record {
        println!("recorded: {} (replay: cargo xtask replay {})", d.display(), d.display());
    }
    if let Some(p) = site {
        println!("site log: {} (talus history {})", p.display(), p.display());
    }
    if missing > 0 {
        anyhow::bail!("{missing} heap(s) not reported");
    }
    Ok(())
}

/// `talus fly` arguments.
#[derive(clap::Args)]
struct FlyArgs {
    /// serial:/dev/ttyTHS1:921600 | udpin:ADDR:PORT | udpout:ADDR:PORT | tcpout:ADDR:PORT.
    #[arg(long)]
    link: Option<String>,
    /// Depth source: sim:<scenario or scene.json> (renders from the FC's telemetry pose),
    /// uvc:/dev/videoN or video:<file> (stereo, needs the opencv feature and --calib).
    #[arg(long)]
    source: Option<String>,
    /// Stereo rig calibration: a ZED SN<serial>.conf or an OpenCV stereo YAML.
    #[arg(long)]
    calib: Option<PathBuf>,
    /// Stereo capture resolution per eye: hd2k, hd1080, hd720 or vga.
    #[arg(long, default_value = "hd720")]
    resolution: String,
    /// Heap detector: geometric (the weight-free segmenter).
    #[arg(long, default_value = "geometric")]
    detector: String,
    /// TOML config: link, source, calib, resolution, material, signing_key, accept_unsigned,
    /// system_id, site, and [params]
    /// (parameters set from the ground station are saved back here).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Record the flight into this folder (MAVLink in and out, depth frames, reports).
    #[arg(long)]
    record: Option<PathBuf>,
    /// MAVLink 2 signing key file (32 bytes, or 64 hex digits): sign outgoing, verify incoming.
    #[arg(long)]
    signing_key: Option<PathBuf>,
    /// With a key: still accept unsigned frames.
    #[arg(long)]
    accept_unsigned: bool,
    /// Material, for the infill's angle of repose and the reports (sand, gravel, ...).
    #[arg(long)]
    material: Option<String>,
    /// System id until the FC's heartbeat gives its own.
    #[arg(long)]
    system_id: Option<u8>,
    /// Log as JSON lines.
    #[arg(long)]
    log_json: bool,
    /// Stop after this many seconds.
    #[arg(long)]
    duration: Option<f64>,
    /// Monitor (TAL_MONITOR 1): stay over the measured heap, keep re-measuring it and report its change
    /// rate (NAMED_VALUE_FLOAT HEAP_RATE and HEAP_RSIG in m3/h, STATUSTEXT when the trend changes).
    #[arg(long)]
    monitor: bool,
    /// Append every report to this site log (one file per site; `talus history` reads it).
    #[arg(long)]
    site: Option<PathBuf>,
}

fn fly(a: FlyArgs) -> Result<()> {
    use talus_companion::fly::{codec::Signing, link::LinkSpec, params::Params, run};
    let (table, mut params) = match &a.config {
        Some(p) => run::load_config(p)?,
        None => (toml::Table::new(), Params::default()),
    };
    let cfg_str = |k: &str| table.get(k).and_then(|v| v.as_str()).map(str::to_string);
    let link = a
        .link
        .or_else(|| cfg_str("link"))
        .ok_or_else(|| InputError("--link is required (or link = ... in --config)".into()))?;
    let link = LinkSpec::parse(&link).map_err(InputError)?;
    if a.monitor {
        params.set("TAL_MONITOR", 1.0).map_err(anyhow::Error::msg)?;
    }
    let source = a
        .source
        .or_else(|| cfg_str("source"))
        .ok_or_else(|| InputError("--source is required (or source = ... in --config)".into()))?;
    if a.detector != "geometric" {
        return Err(InputError(format!(
            "--detector {}: in flight only the geometric segmenter runs so far (ONNX models need RGB frames, which the flight sources do not deliver yet)",
            a.detector
        ))
        .into());
    }
    let material = a.material.or_else(|| cfg_str("material"));
    if let Some(m) = &material
        && talus_core::Material::from_name(m).is_none()
    {
        return Err(InputError(format!("--material {m}: unknown material")).into());
    }
    let key_path = a.signing_key.or_else(|| cfg_str("signing_key").map(PathBuf::from));
    let accept_unsigned = a.accept_unsigned || table.get("accept_unsigned").and_then(|v| v.as_bool()).unwrap_or(false);
    let signing = match key_path {
        Some(p) => {
            let bytes = std::fs::read(&p)
                .map_err(|e| InputError(format!("{}: cannot read the signing key: {e}", p.display())))?;
            let key = Signing::key_from_file_bytes(&bytes).map_err(|e| InputError(format!("{}: {e}", p.display())))?;
            Some(Signing { key, link_id: 0, accept_unsigned })
        }
        None => None,
    };
    let system_id =
        a.system_id.or_else(|| table.get("system_id").and_then(|v| v.as_integer()).map(|v| v as u8)).unwrap_or(1);
    let src = if let Some(name) = source.strip_prefix("sim:") {
        let (scene, growth_m3_per_h) = if name.ends_with(".json") {
            let text = std::fs::read_to_string(name).map_err(|e| InputError(format!("{name}: cannot read: {e}")))?;
            (serde_json::from_str(&text).map_err(|e| InputError(format!("{name}: not a scene: {e}")))?, None)
        } else {
            let s = talus_companion::sim::scenario::scenario(name, talus_companion::sim::fc::Kind::ArduPilot)
                .ok_or_else(|| InputError(format!("--source sim:{name}: no such scenario (or give a scene.json)")))?;
            (s.scene, s.growth_m3_per_h)
        };
        run::Source::Sim {
            scene: Box::new(scene),
            camera: talus_companion::sim::scenario::sitl_camera(),
            pose: run::PoseSource::Telemetry,
            growth_m3_per_h,
        }
    } else {
        let calib = a.calib.or_else(|| cfg_str("calib").map(PathBuf::from));
        let resolution = cfg_str("resolution").filter(|_| a.resolution == "hd720").unwrap_or(a.resolution);
        stereo_source(&source, calib.as_deref(), &resolution)?
    };
    let clock = run::Clock { start: std::time::Instant::now(), t0_us: unix_now_us(), speed: 1.0 };
    let summary = run::fly(run::FlyOptions {
        site: a.site.clone().or_else(|| cfg_str("site").map(PathBuf::from)),
        link,
        source: src,
        config_path: a.config,
        record: a.record,
        signing,
        material,
        params,
        system_id,
        log_json: a.log_json,
        clock,
        duration_s: a.duration,
        stop: stop_flag(),
        quiet: false,
        stop_after_reports: None,
    })?;
    println!("{} heap(s) reported", summary.reports.len());
    for r in &summary.reports {
        println!("heap {}: {:.3} m3 +- {:.3} {}", r.heap, r.volume_m3, r.sigma_m3, r.material);
    }
    Ok(())
}

fn unix_now_us() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_micros() as u64)
}

#[cfg(feature = "opencv")]
fn stereo_source(source: &str, calib: Option<&Path>, resolution: &str) -> Result<talus_companion::fly::run::Source> {
    let spec = talus_companion::stereo::SourceSpec::parse(source)?;
    let res = talus_companion::stereo::calib::Resolution::parse(resolution).map_err(InputError)?;
    let calib = calib.ok_or_else(|| InputError("a stereo --source needs --calib".into()))?;
    let calib = talus_companion::stereo::load_calib(calib, res)?;
    Ok(talus_companion::fly::run::Source::Stereo { spec, calib })
}

#[cfg(not(feature = "opencv"))]
fn stereo_source(source: &str, _calib: Option<&Path>, _resolution: &str) -> Result<talus_companion::fly::run::Source> {
    talus_companion::stereo::SourceSpec::parse(source)?;
    Err(InputError("stereo sources need talus built with --features opencv (and libopencv-dev)".into()).into())
}

fn replay(dir: &Path, out: Option<&Path>, key: Option<&Path>) -> Result<()> {
    use talus_companion::fly::{codec::Signing, record};
    let key = match key {
        Some(p) => {
            let b = std::fs::read(p).map_err(|e| InputError(format!("{}: {e}", p.display())))?;
            Some(Signing::key_from_file_bytes(&b).map_err(|e| InputError(format!("{}: {e}", p.display())))?)
        }
        None => None,
    };
    let r = record::replay(dir, key)?;
    if let Some(o) = out {
        std::fs::create_dir_all(o).with_context(|| format!("creating {}", o.display()))?;
        std::fs::write(o.join("outbound.tlog"), &r.outbound_tlog)?;
        record::write_reports(&o.join("reports.json"), &r.reports)?;
    }
    let rec_out = record::recorded_outbound(dir)?;
    // Reports compare as the bytes of their JSON file (parsing floats back may move the last bit).
    let rec_reports = std::fs::read_to_string(dir.join("reports.json")).context("reports.json")?;
    let same_bytes = rec_out == r.outbound_tlog;
    let same_reports = rec_reports == record::reports_json(&r.reports)?;
    for rep in &r.reports {
        println!("heap {}: {:.3} m3 +- {:.3} {}", rep.heap, rep.volume_m3, rep.sigma_m3, rep.material);
    }
    println!(
        "replayed {}: {} outbound bytes ({}), {} report(s) ({})",
        dir.display(),
        r.outbound_tlog.len(),
        if same_bytes { "identical to the recording" } else { "DIFFERENT from the recording" },
        r.reports.len(),
        if same_reports { "identical" } else { "DIFFERENT" }
    );
    if !(same_bytes && same_reports) {
        anyhow::bail!("the replay does not reproduce the recording");
    }
    Ok(())
}

fn sim_fc(autopilot: &str, scenario: &str, listen: &str, gcs: &str, speed: f64, key: Option<&Path>) -> Result<()> {
    let signing = match key {
        Some(p) => {
            let b = std::fs::read(p).map_err(|e| InputError(format!("{}: {e}", p.display())))?;
            let key = talus_companion::fly::codec::Signing::key_from_file_bytes(&b)
                .map_err(|e| InputError(format!("{}: {e}", p.display())))?;
            Some(talus_companion::fly::codec::Signing { key, link_id: 1, accept_unsigned: false })
        }
        None => None,
    };
    use talus_companion::sim::{scenario as sc, server};
    let kind = kind_of(autopilot)?;
    let s = sc::scenario(scenario, kind).ok_or_else(|| InputError(format!("--scenario {scenario}: unknown")))?;
    // ADDR:PORT (UDP), or a serial device / pty: serial:/dev/ttyUSB0:921600.
    let listen = if listen.starts_with("serial:") {
        talus_companion::fly::link::LinkSpec::parse(listen).map_err(InputError)?
    } else {
        talus_companion::fly::link::LinkSpec::UdpIn(
            listen
                .parse()
                .map_err(|_| InputError(format!("--listen {listen}: expected ADDR:PORT or serial:DEV:BAUD")))?,
        )
    };
    let clock = talus_companion::fly::run::Clock { start: std::time::Instant::now(), t0_us: unix_now_us(), speed };
    println!("simulated {} FC on {listen}; ground station {gcs}; Ctrl-C to stop", kind.name());
    let log = server::serve(server::ServerOptions {
        kind,
        companion: listen,
        gcs: gcs_addr(gcs)?,
        scene: s.scene,
        start_ned_m: s.start_ned_m,
        takeoff_alt_m: 6.3,
        wind: s.wind,
        clock,
        stop: stop_flag(),
        truth: std::sync::Arc::new(std::sync::Mutex::new(talus_companion::sim::fc::Truth::default())),
        bound: None,
        signing,
    })?;
    for l in log {
        println!("{l}");
    }
    Ok(())
}

fn hil(path: &Path, send_setpoints: bool, bench_only: bool) -> Result<()> {
    use talus_companion::hil::{self, Rig};
    let rig = Rig::load(path)?;
    println!("rig {} on {} ({})", rig.name, rig.link, rig.autopilot.name());
    let checks = hil::bench(&rig, send_setpoints, |l| println!("    {l}"))?;
    let mut failed = Vec::new();
    for c in &checks {
        println!("  {:<24} {:<4} {}", c.name, if c.ok { "ok" } else { "FAIL" }, c.detail);
        if !c.ok {
            failed.push(c.name.clone());
        }
    }
    if !bench_only && failed.is_empty() {
        for name in talus_companion::sim::scenario::SCENARIOS {
            if let Some(s) = rig.skip.iter().find(|s| s.scenario == name) {
                println!("  scenario {name:<12} skip {}", s.reason);
                continue;
            }
            let (ok, detail) = hil::fly_scenario(&rig, name)?;
            println!("  scenario {name:<12} {:<4} {detail}", if ok { "ok" } else { "FAIL" });
            if !ok {
                failed.push(format!("scenario {name}"));
            }
        }
    }
    if !failed.is_empty() {
        anyhow::bail!("rig {}: {} failed", rig.name, failed.join(", "));
    }
    println!("rig {}: all checks passed", rig.name);
    Ok(())
}
