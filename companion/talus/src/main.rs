//! `talus`: the command line. Arguments are parsed in `args`; here each subcommand becomes calls of
//! the library crates. Exit codes: 0 success, 2 bad input (one line on stderr naming the file and the
//! problem), 1 other failures.

mod args;

use anyhow::Result;
use args::{Cli, Command, FlyArgs, LiveArgs};
use clap::Parser;
use std::io::{IsTerminal, Write};
use std::path::Path;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use talus_data::{Dataset, DepthSource, InputError};
use talus_fly::clock::WallClock;
use talus_fly::codec::Signing;
use talus_fly::config::{Overrides, Settings};
use talus_fly::link::{Link, LinkSpec};
use talus_fly::vehicle::Autopilot;
use talus_sim::{accuracy, demo, hil, scenario, server, synth};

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

fn run(cli: Cli) -> Result<()> {
    let mut stdout = std::io::stdout();
    match cli.command {
        Command::Measure(a) => {
            let opts = a.options();
            opts.config()?;
            let ds = match &a.dataset {
                Some(d) => Dataset::open(d)?,
                None => capture(&a.live, a.frames)?,
            };
            talus_measure::cli::measure(&ds, &opts, &a.outputs(), progress_bar, &mut stdout)
        }
        Command::History { site, json, csv, geojson, plot } => {
            use talus_measure::cli::HistoryFormat;
            let format = match (json, csv, geojson) {
                (true, _, _) => HistoryFormat::Json,
                (_, true, _) => HistoryFormat::Csv,
                (_, _, true) => HistoryFormat::GeoJson,
                _ => HistoryFormat::Table,
            };
            talus_measure::cli::history(&site, format, plot.as_deref(), &mut stdout)
        }
        Command::Site { command: args::SiteCommand::Sync { log, to } } => {
            talus_measure::cli::site_sync(&log, &to, &mut stdout)
        }
        Command::Site { command: args::SiteCommand::Flush { spool, to } } => {
            talus_measure::cli::site_flush(&spool, &to, &mut stdout)
        }
        Command::Site { command: args::SiteCommand::Origin { site, lat, lon, at, declination_deg, note } } => {
            let at_m = match at.as_deref() {
                None => [0.0, 0.0],
                Some([n, e]) => [*n, *e],
                Some(_) => return Err(InputError("--at: give north,east in metres".into()).into()),
            };
            let t_us =
                std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_micros() as u64);
            let o = talus_measure::site::Origin { t_us, lat_deg: lat, lon_deg: lon, at_m, declination_deg, note };
            talus_measure::cli::site_origin(&site, o, &mut stdout)
        }
        Command::Serve { sites, bind } => {
            let dash = talus_office::dashboard::Dashboard::open(&sites)?;
            let stop = stop_flag();
            talus_office::serve::serve(&dash, &bind, &stop, |addr| {
                println!("serving {} site(s) at http://{addr}/ (read-only; Ctrl-C stops)", dash.sites.len());
                let _ = std::io::Write::flush(&mut std::io::stdout());
            })
        }
        Command::Record { out, live, frames } => {
            let ds = capture(&live, frames)?;
            ds.write(&out)?;
            println!("wrote {} ({} frames from {})", out.display(), ds.frames.len(), ds.root.display());
            Ok(())
        }
        Command::Synth { out, preset, seed, stereo, masks } => {
            let res = stereo.as_deref().map(talus_stereo::calib::Resolution::parse).transpose().map_err(InputError)?;
            synth::write_preset(&out, &preset, seed, res, masks, &mut stdout)
        }
        Command::Demo { autopilot, scenario, speed, gcs, record, site, test_bed, out } => {
            if test_bed {
                let dir = out.unwrap_or_else(|| std::env::temp_dir().join("talus-demo"));
                return accuracy::test_bed(&dir, &mut stdout);
            }
            let kind = autopilot_of(&autopilot)?;
            scenario_of(&scenario, kind)?;
            if !(speed.is_finite() && speed > 0.0 && speed <= 20.0) {
                return Err(InputError(format!("--speed {speed}: expected 0 < speed <= 20")).into());
            }
            let o = demo::DemoOptions { kind, scenario, speed, gcs: gcs_addr(&gcs)?, record, site, quiet: false };
            demo::fly_and_print(o, &mut stdout)
        }
        Command::Fly(a) => fly(a),
        Command::Hil { rig, send_setpoints, fly } => {
            hil::run_rig(&hil::Rig::load(&rig)?, send_setpoints, fly, &mut stdout)
        }
        Command::Replay { dir, out, key, detector } => {
            let key = key.map(|p| Signing::load(&p, 0, false)).transpose()?.map(|s| s.key);
            let detector = flight_detector(detector.as_deref().unwrap_or("geometric"), "cpu")?;
            let check = talus_fly::replay::check_replay(&dir, key, detector, out.as_deref())?;
            print!("{}", check.summary(&dir));
            if !(check.same_bytes && check.same_reports) {
                anyhow::bail!("the replay does not reproduce the recording");
            }
            Ok(())
        }
        Command::SimFc { autopilot, scenario, listen, gcs, speed, signing_key } => {
            sim_fc(&autopilot, &scenario, &listen, &gcs, speed, signing_key.as_deref())
        }
        Command::Sitl { scenario: only, autopilot, verbose, record, seed } => {
            let kinds = match autopilot {
                None => vec![Autopilot::ArduPilot, Autopilot::Px4],
                Some(a) => vec![autopilot_of(&a)?],
            };
            let names: Vec<&str> = match only.as_deref() {
                None => scenario::SCENARIOS.to_vec(),
                Some(n) => vec![scenario_of(n, kinds[0])?.name],
            };
            if record.is_some() && (names.len() > 1 || kinds.len() > 1) {
                return Err(InputError("--record: name one --scenario and one --autopilot".into()).into());
            }
            scenario::run_table(
                &names,
                &kinds,
                &scenario::TableOptions { verbose, record: record.as_deref(), seed },
                &mut stdout,
            )?;
            Ok(())
        }
        Command::Accuracy { seeds, out } => {
            let dir = out.unwrap_or_else(|| std::env::temp_dir().join("talus-accuracy"));
            accuracy::table(seeds, &dir, &mut stdout)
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

fn autopilot_of(s: &str) -> Result<Autopilot> {
    Autopilot::parse(s).ok_or_else(|| InputError(format!("--autopilot {s}: expected ardupilot or px4")).into())
}

fn scenario_of(name: &str, kind: Autopilot) -> Result<scenario::Scenario> {
    scenario::scenario(name, kind).ok_or_else(|| {
        InputError(format!("--scenario {name}: expected one of {}", scenario::SCENARIOS.join(", "))).into()
    })
}

fn gcs_addr(s: &str) -> Result<Option<std::net::SocketAddr>> {
    if s == "none" {
        return Ok(None);
    }
    s.parse().map(Some).map_err(|_| InputError(format!("--gcs {s}: expected ADDR:PORT or none")).into())
}

/// Set by Ctrl-C / SIGTERM, so a loop ends cleanly and a recording is finished.
fn stop_flag() -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    let _ = ctrlc::set_handler(move || s.store(true, Ordering::Relaxed));
    stop
}

/// The stereo rig `--source`, `--calib` and `--resolution` name (checked before any camera opens).
fn stereo_rig(
    source: &str,
    calib: Option<&Path>,
    resolution: &str,
) -> Result<(talus_stereo::SourceSpec, talus_stereo::calib::StereoCalib)> {
    let spec = talus_stereo::SourceSpec::parse(source)?;
    let res = talus_stereo::calib::Resolution::parse(resolution).map_err(InputError)?;
    let calib = calib.ok_or_else(|| InputError("a stereo --source needs --calib <SN*.conf | stereo.yaml>".into()))?;
    Ok((spec, talus_stereo::load_calib(calib, res)?))
}

#[cfg_attr(feature = "opencv", allow(dead_code))]
fn without_opencv() -> anyhow::Error {
    InputError("stereo sources need talus built with --features opencv (and libopencv-dev)".into()).into()
}

/// A stereo camera as the flight's depth source (feature `opencv`).
fn stereo_source(source: &str, calib: Option<&Path>, resolution: &str) -> Result<Box<dyn DepthSource>> {
    let (spec, calib) = stereo_rig(source, calib, resolution)?;
    #[cfg(feature = "opencv")]
    {
        Ok(Box::new(talus_stereo::live::StereoSource::open(spec, &calib)?))
    }
    #[cfg(not(feature = "opencv"))]
    {
        let _ = (spec, calib);
        Err(without_opencv())
    }
}

/// `frames` frames of a live stereo source as an in-memory dataset.
fn capture(live: &LiveArgs, frames: usize) -> Result<Dataset> {
    let Some(source) = &live.source else { anyhow::bail!(InputError("--source is required".into())) };
    let (spec, calib) = stereo_rig(source, live.calib.as_deref(), &live.resolution)?;
    #[cfg(feature = "opencv")]
    {
        talus_stereo::live::capture_dataset(&spec, &calib, frames)
    }
    #[cfg(not(feature = "opencv"))]
    {
        let _ = (spec, calib, frames);
        Err(without_opencv())
    }
}

fn fly(a: FlyArgs) -> Result<()> {
    let settings = Settings::resolve(Overrides {
        config: a.config,
        link: a.link,
        source: a.source,
        calib: a.calib,
        resolution: a.resolution,
        material: a.material,
        signing_key: a.signing_key,
        accept_unsigned: a.accept_unsigned,
        system_id: a.system_id,
        site: a.site,
        site_spool: a.site_spool,
        monitor: a.monitor,
    })?;
    let detector = flight_detector(&a.detector, &a.provider)?;
    let camera: Box<dyn DepthSource> = match settings.source.strip_prefix("sim:") {
        Some(name) => Box::new(talus_sim::scenario::sim_source(name)?),
        None => stereo_source(&settings.source, settings.calib.as_deref(), &settings.resolution)?,
    };
    let link = settings.link.clone();
    let mut opts = talus_fly::run::FlyOptions::from_settings(settings, talus_fly::run::Frames::Camera(camera));
    opts.record = a.record;
    opts.detector = detector;
    opts.log_json = a.log_json;
    opts.duration_us = a.duration.map(|d| (d * 1e6) as u64);
    opts.stop = stop_flag();
    opts.quiet = false;
    let mut link = talus_fly::fc_link::FcLink::new(Link::open(link), opts.signing.clone());
    let summary = talus_fly::run::fly(opts, &mut link)?;
    println!("{} heap(s) reported", summary.reports.len());
    for r in &summary.reports {
        println!("{}", talus_fly::guidance::report_line(r));
    }
    Ok(())
}

/// `geometric` (the flight's own segmenter: no detector object) or a model.
fn flight_detector(spec: &str, provider: &str) -> Result<Option<Box<dyn talus_measure::detect::Detector + Send>>> {
    if spec == "geometric" { Ok(None) } else { talus_measure::detect::open_model(spec, provider).map(Some) }
}

fn sim_fc(autopilot: &str, scenario: &str, listen: &str, gcs: &str, speed: f64, key: Option<&Path>) -> Result<()> {
    let signing = key.map(|p| Signing::load(p, 1, false)).transpose()?;
    let kind = autopilot_of(autopilot)?;
    let s = scenario_of(scenario, kind)?;
    // ADDR:PORT (UDP), or a serial device / pty: serial:/dev/ttyUSB0:921600.
    let listen = if listen.starts_with("serial:") {
        LinkSpec::parse(listen).map_err(InputError)?
    } else {
        LinkSpec::UdpIn(
            listen
                .parse()
                .map_err(|_| InputError(format!("--listen {listen}: expected ADDR:PORT or serial:DEV:BAUD")))?,
        )
    };
    println!("simulated {} FC on {listen}; ground station {gcs}; Ctrl-C to stop", kind.key());
    let clock = Arc::new(WallClock::starting_at(talus_fly::clock::unix_now_us(), speed));
    let log =
        server::serve(server::ServerOptions::for_scenario(&s, listen, gcs_addr(gcs)?, clock, stop_flag(), signing))?;
    for l in log {
        println!("{l}");
    }
    Ok(())
}
