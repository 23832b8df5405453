//! The command line: every subcommand and flag in one place (clap derive); `main` turns them into
//! calls of the library crates.

use clap::{Parser, Subcommand};
use std::path::PathBuf;

#[derive(Parser)]
#[command(name = "talus", version, about = "Heap volumes from a depth camera, on the fly")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Measure the heaps in an RGB-D dataset folder (camera.json + frames/NNNNNN.depth.png ...).
    Measure(MeasureArgs),
    /// A site's history from its log: each heap's and pit's volume over time, change rate (m3/h) with
    /// its 1-sigma, changes beyond 2 sigma flagged, removed objects closed; optionally a PNG plot.
    History {
        /// The site log (`talus measure --site`, `talus fly --site`).
        site: PathBuf,
        /// Print exactly one JSON object on stdout instead of the table.
        #[arg(long, conflicts_with_all = ["csv", "geojson"])]
        json: bool,
        /// Print every measurement as CSV (one row per object per measurement: time, id, kind,
        /// material, volume, sigma, tonnes, footprint, place) for a spreadsheet.
        #[arg(long, conflicts_with = "geojson")]
        csv: bool,
        /// Print every measurement as GeoJSON for GIS: outline polygons in WGS84 where the site has an
        /// origin (`talus site origin`), else in the site frame (metres, x east, y north).
        #[arg(long)]
        geojson: bool,
        /// Write volume over time per object as a PNG.
        #[arg(long)]
        plot: Option<PathBuf>,
    },
    /// The site store: `talus site sync LOG postgres://...?site=NAME` uploads a companion's log,
    /// `talus site origin SITE --lat --lon` ties the site frame to the globe.
    Site {
        #[command(subcommand)]
        command: SiteCommand,
    },
    /// The site dashboard in a browser: each site's heaps and pits with volume, tonnes, sigma and last
    /// seen, the history plot, a plan of the yard, every measurement, CSV and GeoJSON exports.
    /// Read-only; bound to 127.0.0.1 unless --bind says otherwise.
    Serve {
        /// The site logs to show (`talus measure --site`, `talus fly --site`).
        #[arg(required = true)]
        sites: Vec<PathBuf>,
        /// Address and port to listen on (0.0.0.0:8080 lets other machines in; port 0 picks a free one).
        #[arg(long, default_value = "127.0.0.1:8080")]
        bind: String,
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
        /// Scene preset: the lab's (test-bed-4l .. test-bed-25l, irregular-masks, holes, tilt-slope,
        /// two-heaps, windrow-vga, yard, pits), the yard's (field-rough-8m, field-three-15m,
        /// field-container-12m, field-swell-720p, field-coal-30m: 1080p/720p from 8-30 m, rough piles,
        /// sloped and swelling ground, a container, correlated stereo noise), or `changing-site`: a site
        /// that changes over six hours, one dataset per hover of four flights (for `talus measure
        /// --site` and `talus history`).
        #[arg(long)]
        preset: String,
        /// Seed for placement and noise.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Also render what a ZED Mini-like side-by-side camera sees at this resolution (hd720, vga ...):
        /// `stereo/sbs.avi` and the rig's `stereo/SN<serial>.conf` (needs the opencv feature).
        #[arg(long)]
        stereo: Option<String>,
        /// Also write the renderer's heap masks (the truth; without them `measure` detects the heaps
        /// as it would on your data).
        #[arg(long)]
        masks: bool,
    },
    /// The built-in default: a whole survey. A simulated flight controller and camera and the companion
    /// fly over a yard of heaps through loopback UDP; the flight prints as it goes, then each heap's
    /// measured volume against the truth. (`--test-bed`: the seed paper's test bed instead.)
    Demo {
        /// ardupilot or px4.
        #[arg(long, default_value = "ardupilot")]
        autopilot: String,
        /// SITL scenario to fly (single, yard, takeover, link-drop, lossy, half-view, wind, fence, monitor,
        /// tall-pile; big-pile and long-windrow: a pattern over a pile larger than the view).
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
        /// The detector of a flight that ran one (onnx:<model.onnx>).
        #[arg(long)]
        detector: Option<String>,
    },
    /// Check a bench rig (hil/rigs/<name>.toml): link, heartbeat, FC parameters, message rates,
    /// signing, a guidance dry run, then the SITL scenarios the rig does not skip.
    Hil {
        #[arg(long)]
        rig: PathBuf,
        /// Actually send the dry run's setpoints (props off!).
        #[arg(long)]
        send_setpoints: bool,
        /// Also fly the scenarios the rig file allows (`fly = [...]`): they send real setpoints.
        #[arg(long)]
        fly: bool,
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
        /// One scenario (default: all): single, yard, takeover, stop, camera-stall, link-drop, lossy, half-view,
        /// wind, fence, monitor, tall-pile, big-pile, long-windrow.
        #[arg(long)]
        scenario: Option<String>,
        /// ardupilot or px4 (default: both).
        #[arg(long)]
        autopilot: Option<String>,
        /// Print the companion's and the FC's log as it goes.
        #[arg(long, short)]
        verbose: bool,
        /// Record the flight into this folder, as `talus fly --record` does (one scenario and one
        /// autopilot only): `talus measure` and `talus replay` read it.
        #[arg(long)]
        record: Option<PathBuf>,
        /// Fly with this seed for every random thing (camera noise, drift, gusts, the links) instead
        /// of the scenario's own: another flight of the same mission.
        #[arg(long)]
        seed: Option<u64>,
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
pub struct LiveArgs {
    /// Stereo source: `uvc:/dev/videoN` (V4L2 camera streaming both eyes side by side) or
    /// `video:<file>` (a recorded side-by-side video).
    #[arg(long)]
    pub source: Option<String>,
    /// Rig calibration: a ZED factory file `SN<serial>.conf` or an OpenCV stereo YAML.
    #[arg(long, requires = "source")]
    pub calib: Option<PathBuf>,
    /// Capture resolution per eye: hd2k, hd1080, hd720 or vga.
    #[arg(long, default_value = "hd720", requires = "source")]
    pub resolution: String,
}

/// `talus fly` arguments.
#[derive(clap::Args)]
pub struct FlyArgs {
    /// serial:/dev/ttyTHS1:921600 | udpin:ADDR:PORT | udpout:ADDR:PORT | tcpout:ADDR:PORT.
    #[arg(long)]
    pub link: Option<String>,
    /// Depth source: sim:<scenario or scene.json> (renders from the FC's telemetry pose),
    /// uvc:/dev/videoN or video:<file> (stereo, needs the opencv feature and --calib).
    #[arg(long)]
    pub source: Option<String>,
    /// Stereo rig calibration: a ZED SN<serial>.conf or an OpenCV stereo YAML.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Stereo capture resolution per eye: hd2k, hd1080, hd720 or vga (default hd720, or the config's).
    #[arg(long)]
    pub resolution: Option<String>,
    /// Heap detector: geometric (the weight-free segmenter) or onnx:<model.onnx> (a sidecar
    /// <model>.json beside it; needs the onnx feature and the left image, so a stereo or sim source).
    /// TAL_MIN_SCORE gates its detections.
    #[arg(long, default_value = "geometric")]
    pub detector: String,
    /// ONNX Runtime execution provider for --detector onnx: cpu, cuda or tensorrt.
    #[arg(long, default_value = "cpu")]
    pub provider: String,
    /// TOML config: link, source, calib, resolution, material, signing_key, accept_unsigned,
    /// system_id, site, and [params]
    /// (parameters set from the ground station are saved back here).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Record the flight into this folder (MAVLink in and out, depth frames, reports).
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// MAVLink 2 signing key file (32 bytes, or 64 hex digits): sign outgoing, verify incoming.
    #[arg(long)]
    pub signing_key: Option<PathBuf>,
    /// With a key: still accept unsigned frames.
    #[arg(long)]
    pub accept_unsigned: bool,
    /// Material, for the infill's angle of repose and the reports (sand, gravel, ...).
    #[arg(long)]
    pub material: Option<String>,
    /// System id until the FC's heartbeat gives its own.
    #[arg(long)]
    pub system_id: Option<u8>,
    /// Log as JSON lines.
    #[arg(long)]
    pub log_json: bool,
    /// Stop after this many seconds.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Monitor (TAL_MONITOR 1): stay over the measured heap, keep re-measuring it and report its change
    /// rate (NAMED_VALUE_FLOAT HEAP_RATE and HEAP_RSIG in m3/h, STATUSTEXT when the trend changes).
    #[arg(long)]
    pub monitor: bool,
    /// Append every report to this site log (one file per site; `talus history` reads it).
    #[arg(long)]
    pub site: Option<PathBuf>,
    /// Where hovers wait on board when the site store (postgres://...) does not answer; filed in
    /// order once it does (default: talus-site-spool-SITE.jsonl in the working directory).
    #[arg(long)]
    pub site_spool: Option<PathBuf>,
}

/// `talus measure` arguments.
#[derive(clap::Args)]
pub struct MeasureArgs {
    /// The dataset folder (or give --source).
    #[arg(required_unless_present = "source", conflicts_with = "source")]
    pub dataset: Option<PathBuf>,
    #[command(flatten)]
    pub live: LiveArgs,
    /// Frames to capture from --source and fuse.
    #[arg(long, default_value_t = 5, requires = "source")]
    pub frames: usize,
    /// Print exactly one JSON object on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Material, for its angle of repose (sand, gravel, crushed-stone, iron-ore, ...).
    #[arg(long, conflicts_with = "repose_deg")]
    pub material: Option<String>,
    /// Angle of repose for the infill, degrees (default: mimicked from the heap's own slopes).
    #[arg(long)]
    pub repose_deg: Option<f32>,
    /// Bulk density for the tonnage, t/m3 (default: the material's typical loose density).
    #[arg(long)]
    pub density: Option<f32>,
    /// Camera height above the ground, m: used only when the ground is not visible (and said so).
    #[arg(long)]
    pub camera_height: Option<f32>,
    /// Grid cell side, mm (default: derived from the ground sample distance).
    #[arg(long)]
    pub grid_mm: Option<f32>,
    /// Disparity noise of the stereo camera, pixels (default 0.2, or camera.json's).
    #[arg(long)]
    pub sigma_disparity: Option<f32>,
    /// Stereo baseline, m (default 0.063 (ZED Mini), or camera.json's).
    #[arg(long)]
    pub baseline_m: Option<f32>,
    /// Write a picture: height colour map, heap outlines, ids and volumes.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Heap detector where the dataset has no masks: `geometric` or `onnx:<model.onnx>` (a sidecar
    /// `<model>.json` gives classes -> materials and thresholds).
    #[arg(long)]
    pub detector: Option<String>,
    /// ONNX execution provider: cpu, cuda or tensorrt (no silent fallback to the CPU).
    #[arg(long)]
    pub provider: Option<String>,
    /// Measure only detections at least this confident (default: the sidecar's, else 0.9).
    #[arg(long)]
    pub min_score: Option<f32>,
    /// The surface volumes stand on: auto (default: ring at survey height where it moves the base
    /// beyond its sigma, a tilted plane over three sides where one is cut; plane at close range),
    /// plane (the fitted ground), ring (a quadratic fitted to the ground around each pile, clear of
    /// its skirt), triangulated (a TIN over that ring's sectors, as other stockpile tools offer) or
    /// lowest (level with that ring's lowest cell).
    #[arg(long)]
    pub base: Option<String>,
    /// Append the results to this site log (one file per site; `talus history` reads it): each
    /// heap and pit gets its site id, matched by place and size in the flight controller's local
    /// frame (from the dataset's telemetry.tlog, or --position and --yaw-deg).
    #[arg(long)]
    pub site: Option<PathBuf>,
    /// The flight this hover belongs to (one local frame); default: the tlog's FLIGHT_INFORMATION
    /// UUID, else the dataset folder (registered to the site on its own).
    #[arg(long, requires = "site")]
    pub flight: Option<String>,
    /// When the hover was: Unix seconds or YYYY-MM-DDTHH:MM:SSZ; default: the tlog's first timestamp.
    #[arg(long, requires = "site")]
    pub time: Option<String>,
    /// The vehicle's local position north,east,down in metres; default: the tlog's LOCAL_POSITION_NED.
    #[arg(long, requires = "site", allow_hyphen_values = true, value_delimiter = ',')]
    pub position: Option<Vec<f64>>,
    /// The vehicle's heading, degrees; default: the tlog's ATTITUDE.
    #[arg(long, requires = "site", allow_hyphen_values = true)]
    pub yaw_deg: Option<f64>,
}

impl MeasureArgs {
    /// What the measurement is asked for.
    pub fn options(&self) -> talus_measure::measure::Options {
        talus_measure::measure::Options {
            material: self.material.clone(),
            repose_deg: self.repose_deg,
            camera_height_m: self.camera_height,
            grid_mm: self.grid_mm,
            sigma_disparity_px: self.sigma_disparity,
            baseline_m: self.baseline_m,
            detector: self.detector.clone(),
            provider: self.provider.clone(),
            min_score: self.min_score,
            density_t_m3: self.density,
            base: self.base.clone(),
        }
    }

    /// What to do with the result.
    pub fn outputs(&self) -> talus_measure::cli::Outputs {
        talus_measure::cli::Outputs {
            json: self.json,
            picture: self.report.clone(),
            site: self.site.clone().map(|log| {
                let place = talus_measure::site::PlaceOverrides {
                    flight: self.flight.clone(),
                    time: self.time.clone(),
                    position: self.position.clone(),
                    yaw_deg: self.yaw_deg,
                };
                (log, place)
            }),
        }
    }
}

/// `talus site ...`.
#[derive(Debug, Subcommand)]
pub enum SiteCommand {
    /// Upload a JSONL site log to a PostgreSQL store, idempotently: each record is stored once however
    /// often it is synced; a torn last line is left out.
    Sync {
        /// The companion's site log (`talus fly --site`, `talus measure --site`).
        log: PathBuf,
        /// The store: postgres://user:password@host/database?site=NAME.
        to: String,
    },
    /// File the hovers a flight kept on board (the store did not answer in flight), in order, each
    /// once; what still fails stays in the spool.
    Flush {
        /// The spool (`talus fly` says where it kept them).
        spool: PathBuf,
        /// The store: postgres://user:password@host/database?site=NAME.
        to: PathBuf,
    },
    /// Tie the site frame to the globe: the WGS84 latitude and longitude of one site-frame point (a
    /// surveyed marker, the take-off pad), so exports give degrees. Flights stay GPS-free.
    Origin {
        /// The site log or store (postgres://...?site=NAME).
        site: PathBuf,
        /// Latitude of the point, degrees north (WGS84).
        #[arg(long, allow_hyphen_values = true)]
        lat: f64,
        /// Longitude of the point, degrees east (WGS84).
        #[arg(long, allow_hyphen_values = true)]
        lon: f64,
        /// The point in the site frame, north,east metres (default 0,0: where the first flight
        /// started).
        #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
        at: Option<Vec<f64>>,
        /// The magnetic declination at the site, degrees east: the compass's north lies this many
        /// degrees east of true north (as charts give it; west is negative).
        #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
        declination_deg: f64,
        /// Where the coordinates came from.
        #[arg(long, default_value = "")]
        note: String,
    },
}
