//! `talus measure`: a dataset folder in, per-heap volumes out (table or JSON), optionally a picture.

use crate::pipeline::{self, Depth, FrameRef};
use crate::segment::SegmentConfig;
use anyhow::Result;
use serde::Serialize;
use talus_core::{GroundSpec, HeapMeasurement, Material, MeasureConfig, Plane, Repose};
use talus_data::dataset::{Dataset, InputError};

/// What the user asked for on the command line.
#[derive(Debug, Clone, Default)]
pub struct Options {
    pub material: Option<String>,
    pub repose_deg: Option<f32>,
    pub camera_height_m: Option<f32>,
    pub grid_mm: Option<f32>,
    pub sigma_disparity_px: Option<f32>,
    pub baseline_m: Option<f32>,
    /// `geometric` (default) or `onnx:<model.onnx>`; dataset masks replace detection.
    pub detector: Option<String>,
    /// Execution provider for ONNX models: cpu, cuda, tensorrt.
    pub provider: Option<String>,
    /// Confidence gate for detections (default: the model sidecar's, else 0.9).
    pub min_score: Option<f32>,
    /// Bulk density for the tonnage, t/m^3 (default: the material's, from the built-in table).
    pub density_t_m3: Option<f32>,
    /// The base surface: `plane`, `ring`, `lowest` (see `talus_core::base`), or (default) `auto`: the
    /// ring at survey height (median depth beyond [`crate::segment::YARD_RANGE_M`]), where yards swell
    /// and slope under piles, the plane at close range.
    pub base: Option<String>,
}

/// `--base` read (`None`: auto).
fn base_of(name: Option<&str>) -> Result<Option<talus_core::BaseSurface>> {
    use talus_core::BaseSurface as B;
    Ok(match name {
        None | Some("auto") => None,
        Some("plane") => Some(B::Plane),
        Some("ring") => Some(B::Ring),
        Some("lowest") => Some(B::Lowest),
        Some("triangulated") => Some(B::Triangulated),
        Some(other) => {
            return Err(InputError(format!(
                "--base: unknown base {other:?}; known: auto, plane, ring, triangulated, lowest"
            ))
            .into());
        }
    })
}

/// A bulk density and its relative 1-sigma.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Density {
    pub t_m3: f64,
    pub rel_sigma: f64,
}

impl Density {
    /// A density the user gave (measured on site: 5 % 1-sigma).
    pub fn given(t_m3: f32) -> Self {
        Density { t_m3: f64::from(t_m3), rel_sigma: 0.05 }
    }

    /// A material's table density (10 %: moisture and grading).
    pub fn of(m: Material) -> Self {
        Density { t_m3: f64::from(m.density_t_m3()), rel_sigma: f64::from(talus_core::material::DENSITY_REL_SIGMA) }
    }

    /// The mass of `volume_m3 +- sigma_m3`, tonnes, with its 1-sigma (volume and density errors
    /// independent).
    pub fn tonnage(&self, volume_m3: f64, sigma_m3: f64) -> Tonnage {
        let mass_t = volume_m3 * self.t_m3;
        let sigma_t = (self.t_m3 * sigma_m3).hypot(volume_m3 * self.t_m3 * self.rel_sigma);
        Tonnage { mass_t, sigma_t }
    }
}

/// A heap's mass and its 1-sigma, tonnes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tonnage {
    pub mass_t: f64,
    pub sigma_t: f64,
}

impl Options {
    /// The core configuration, or a clear error for out-of-range values.
    pub fn config(&self) -> Result<(MeasureConfig, String)> {
        let mut cfg = MeasureConfig::default();
        let mut label = "heap".to_string();
        if let Some(name) = &self.material {
            let m = Material::from_name(name).ok_or_else(|| {
                let known: Vec<_> = talus_core::material::ALL.iter().map(|m| m.name()).collect();
                InputError(format!("--material: unknown material {name:?}; known: {}", known.join(", ")))
            })?;
            cfg.repose = Repose::Material(m);
            label = m.name().to_string();
        }
        if let Some(d) = self.repose_deg {
            if !(d > 0.0 && d < 89.0) {
                return Err(InputError(format!("--repose-deg: {d} is not an angle between 0 and 89 degrees")).into());
            }
            cfg.repose = Repose::Deg(d);
        }
        if let Some(h) = self.camera_height_m {
            let plane = Plane::from_camera_height(h, 0.0, 0.0)
                .ok_or_else(|| InputError(format!("--camera-height: {h} m is not a positive height")))?;
            // A hand-measured height is good to about a centimetre: say so in the sigma.
            cfg.ground = GroundSpec::FitElse { plane, sigma_m: 0.01 };
        }
        if let Some(mm) = self.grid_mm {
            if !(0.1..=10_000.0).contains(&mm) {
                return Err(InputError(format!("--grid-mm: {mm} mm is outside 0.1 .. 10000")).into());
            }
            cfg.grid.cell_m = Some(mm * 1e-3);
        }
        if let Some(s) = self.sigma_disparity_px {
            cfg.noise.sigma_disparity_px = s;
        }
        if let Some(b) = self.baseline_m {
            cfg.noise.baseline_m = b;
        }
        if let Some(d) = self.density_t_m3
            && !(d > 0.0 && d < 25.0)
        {
            return Err(InputError(format!("--density: {d} t/m3 is not a bulk density (0 .. 25)")).into());
        }
        if !cfg.noise.is_valid() {
            return Err(InputError("stereo noise: --sigma-disparity must be >= 0 and --baseline-m > 0".into()).into());
        }
        if let Some(b) = base_of(self.base.as_deref())? {
            cfg.base = b;
        }
        Ok((cfg, label))
    }
}

/// The base surface as JSON.
#[derive(Debug, Clone, Serialize)]
pub struct BaseJson {
    /// `plane`, `ring` or `lowest`.
    pub surface: &'static str,
    /// RMS of the band of ground around the pile about the base, metres (none: too little was seen).
    pub rms_m: Option<f32>,
    pub ring_cells: u32,
}

/// The plane as JSON.
#[derive(Debug, Clone, Serialize)]
pub struct GroundJson {
    pub mode: &'static str,
    pub normal: [f32; 3],
    pub distance_m: f32,
    pub tilt_deg: f32,
    pub rms_m: f32,
    pub inliers: u32,
}

impl From<&talus_core::GroundFit> for GroundJson {
    fn from(g: &talus_core::GroundFit) -> Self {
        Self {
            mode: g.mode.name(),
            normal: g.plane.normal(),
            distance_m: g.plane.distance_m(),
            tilt_deg: g.plane.tilt_deg(),
            rms_m: g.rms_m,
            inliers: g.inliers,
        }
    }
}

/// One heap as JSON.
#[derive(Debug, Clone, Serialize)]
pub struct HeapJson {
    pub id: u16,
    /// `heap`, `pit`, or `object` (a container, a truck: measured, never in the totals).
    pub kind: &'static str,
    pub label: String,
    /// The object's volume: above the ground for a heap, below it for a pit.
    pub volume_m3: f64,
    pub volume_l: f64,
    /// Survey split of the integrated cells: above the ground (fill) and below it (cut).
    pub fill_m3: f64,
    pub cut_m3: f64,
    pub sigma_m3: f64,
    pub footprint_m2: f64,
    pub max_height_m: f32,
    pub mean_height_m: f32,
    pub centroid_px: [f32; 2],
    pub centroid_cam_m: [f32; 3],
    pub infilled_fraction: f64,
    pub cells_measured: u32,
    pub cells_infilled: u32,
    pub cell_mm: f32,
    pub repose_deg: f32,
    pub repose_source: &'static str,
    pub frames: u16,
    pub ground: GroundJson,
    /// The base the volume stands on and its fit to the ring of ground around the toe.
    pub base: BaseJson,
    /// The bulk density used for the tonnage (t/m^3), when one is known (`--density`, the material).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub density_t_m3: Option<f64>,
    /// Mass and its 1-sigma (volume and density uncertainty), tonnes.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mass_t: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mass_sigma_t: Option<f64>,
}

/// The whole result.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub dataset: String,
    pub frames_used: usize,
    /// "mask" (the dataset's masks), "geometric" (the segmenter) or "onnx:<model>".
    pub segmentation: String,
    pub ground: Option<GroundJson>,
    /// What `telemetry.tlog` gave, when the dataset has one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub telemetry: Option<TelemetryJson>,
    pub heaps: Vec<HeapJson>,
    /// Frames left out, and why.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub skipped_frames: Vec<SkippedJson>,
    /// A survey pattern's frames registered into one mosaic: how well.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mosaic: Option<crate::mosaic::MosaicJson>,
    /// Pixels per independent sample of the depth noise, as measured on the first frame's ground
    /// (`crate::noise`); left out where the pixels are independent.
    #[serde(skip_serializing_if = "is_one")]
    pub noise_correlated_px: f32,
    /// The stereo noise the depths were debiased and the sigma computed with, and where it came from.
    pub noise: NoiseJson,
}

/// The stereo noise model a measurement used. The depth debias and the sigma both scale with it, so a
/// report says whether it was declared or assumed: an assumed lab camera on a yard camera's depth is
/// percents of volume at 15 m.
#[derive(Debug, Clone, Serialize)]
pub struct NoiseJson {
    pub baseline_m: f32,
    pub sigma_disparity_px: f32,
    pub baseline_from: NoiseSource,
    pub sigma_from: NoiseSource,
}

/// Where one figure of the noise model came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum NoiseSource {
    /// `--baseline-m` / `--sigma-disparity`.
    Options,
    /// The dataset's camera.json, or a video source's calibration and the stereo matcher's figure.
    Camera,
    /// Neither: a ZED Mini's.
    Assumed,
}

impl NoiseSource {
    fn of(given: bool, declared: bool) -> Self {
        match (given, declared) {
            (true, _) => NoiseSource::Options,
            (false, true) => NoiseSource::Camera,
            (false, false) => NoiseSource::Assumed,
        }
    }

    /// The name in reports.
    pub fn name(self) -> &'static str {
        match self {
            NoiseSource::Options => "options",
            NoiseSource::Camera => "camera",
            NoiseSource::Assumed => "assumed",
        }
    }
}

impl NoiseJson {
    /// Either figure assumed rather than declared.
    pub fn assumed(&self) -> bool {
        self.baseline_from == NoiseSource::Assumed || self.sigma_from == NoiseSource::Assumed
    }
}

fn is_one(x: &f32) -> bool {
    *x == 1.0
}

/// A frame left out of the measurement.
#[derive(Debug, Clone, Serialize)]
pub struct SkippedJson {
    pub frame: u32,
    pub why: String,
}

/// The tlog summary in the report.
#[derive(Debug, Clone, Serialize)]
pub struct TelemetryJson {
    pub decoded: usize,
    pub skipped: usize,
    pub range_m: Option<f32>,
    pub roll_deg: f32,
    pub pitch_deg: f32,
    /// The tlog's first record, UTC (`YYYY-MM-DD HH:MM:SS`): when the hover was flown.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub start_utc: Option<String>,
}

fn heap_json(m: &HeapMeasurement, label: &str, object: bool, density: Option<Density>) -> HeapJson {
    // A pit's "mass" would be what was dug out; reported for heaps only.
    let density = density.filter(|_| m.kind == talus_core::ObjectKind::Heap && !object);
    let tonnage = density.map(|d| d.tonnage(m.volume_m3, m.sigma_m3));
    HeapJson {
        density_t_m3: density.map(|d| d.t_m3),
        mass_t: tonnage.map(|t| t.mass_t),
        mass_sigma_t: tonnage.map(|t| t.sigma_t),
        id: m.id,
        kind: if object { "object" } else { m.kind.name() },
        label: if m.kind == talus_core::ObjectKind::Pit { "pit".to_string() } else { label.to_string() },
        volume_m3: m.volume_m3,
        volume_l: m.volume_m3 * 1e3,
        fill_m3: m.fill_m3,
        cut_m3: m.cut_m3,
        sigma_m3: m.sigma_m3,
        footprint_m2: m.footprint_m2,
        max_height_m: m.max_height_m,
        mean_height_m: m.mean_height_m,
        centroid_px: m.centroid_px,
        centroid_cam_m: m.centroid_cam_m,
        infilled_fraction: m.infilled_fraction(),
        cells_measured: m.cells_measured,
        cells_infilled: m.cells_infilled,
        cell_mm: m.cell_m * 1e3,
        repose_deg: m.repose_deg,
        repose_source: m.repose_source.name(),
        frames: m.frames,
        ground: GroundJson::from(&m.ground),
        base: BaseJson {
            surface: m.base.surface.name(),
            rms_m: (m.base.ring_cells > 0).then_some(m.base.rms_m),
            ring_cells: m.base.ring_cells,
        },
    }
}

/// The auto base: the ring at survey height (yards swell and slope under piles), the plane at close
/// range (a bench's floor is flat and its frame has little ground beyond the toe to fit).
/// `z_median`: the first frame's median range.
fn auto_base(z_median: Option<f32>) -> talus_core::BaseSurface {
    let far = z_median.is_some_and(|z| z > crate::segment::YARD_RANGE_M);
    if far { talus_core::BaseSurface::Auto } else { talus_core::BaseSurface::Plane }
}

/// Measures a dataset: its masks where it has them, else the geometric segmenter's on the first frame
/// (a hover: the same mask serves every frame). Returns the report, the measurements and the mask used.
pub fn measure(
    ds: &Dataset,
    opts: &Options,
    progress: impl FnMut(usize, usize),
) -> Result<(Report, Vec<HeapMeasurement>, Vec<u16>)> {
    measure_posed(ds, opts, None, progress)
}

/// [`measure`], with each frame's pose given (by frame index) rather than read from the dataset's
/// telemetry: a flight recording's pattern, measured with the poses its mosaic used in flight.
pub fn measure_posed(
    ds: &Dataset,
    opts: &Options,
    given: Option<&[crate::mosaic::PosedFrame]>,
    mut progress: impl FnMut(usize, usize),
) -> Result<(Report, Vec<HeapMeasurement>, Vec<u16>)> {
    let usable = usable_frames(ds)?;
    let ds = &usable;
    let (mut cfg, label) = opts.config()?;
    let baseline_from = NoiseSource::of(opts.baseline_m.is_some(), ds.camera.stereo_baseline_m.is_some());
    let sigma_from = NoiseSource::of(opts.sigma_disparity_px.is_some(), ds.camera.sigma_disparity_px.is_some());
    if let Some(b) = ds.camera.stereo_baseline_m
        && opts.baseline_m.is_none()
    {
        cfg.noise.baseline_m = b as f32;
    }
    if let Some(s) = ds.camera.sigma_disparity_px
        && opts.sigma_disparity_px.is_none()
    {
        cfg.noise.sigma_disparity_px = s as f32;
    }
    let noise = NoiseJson {
        baseline_m: cfg.noise.baseline_m,
        sigma_disparity_px: cfg.noise.sigma_disparity_px,
        baseline_from,
        sigma_from,
    };
    // A rangefinder in the telemetry is the fallback when no height was given (declared, never silent:
    // the heap's ground mode then reads "camera-height").
    // Not for a flight's pattern: the flight measured its mosaic without it.
    if opts.camera_height_m.is_none()
        && given.is_none()
        && let Some(plane) = ds.telemetry.as_ref().and_then(|t| t.ground_plane())
    {
        cfg.ground = GroundSpec::FitElse { plane, sigma_m: (0.01 * plane.distance_m()).max(0.01) };
    }
    let poses = match given {
        Some(g) => Some(
            ds.frames
                .iter()
                .map(|f| g.iter().find(|p| p.index == f.index).map_or(crate::mosaic::FramePose::NONE, |p| p.pose))
                .collect(),
        ),
        None => crate::mosaic::pattern_poses(ds)?,
    };
    if let Some(poses) = poses {
        if let Some(b) = base_of(opts.base.as_deref())? {
            cfg.base = b;
        }
        let m = crate::mosaic::measure(ds, cfg, opts.base.is_some(), &poses, given.is_some(), progress)?;
        let report = mosaic_report(ds, opts, &m.heaps, m.mosaic, noise);
        return Ok((report, m.heaps.into_iter().map(|h| h.0).collect(), m.mask));
    }
    let k = ds.intrinsics;
    let scale = ds.camera.depth_scale as f32;
    let first = &ds.frames[0];
    // The first frame's median range, taken once (the auto base and the segmenter both go by it) and
    // only where one of them is used.
    let median = std::cell::OnceCell::new();
    let z_median = || {
        *median.get_or_init(|| {
            pipeline::depth_observation(k, Depth::U16 { data: &first.depth, units_per_m: scale })
                .ok()
                .and_then(|o| crate::segment::median_depth_m(&o))
        })
    };
    if base_of(opts.base.as_deref())?.is_none() {
        cfg.base = auto_base(z_median());
    }
    let (mask, segmentation, labels) = match &first.mask {
        Some(m) => (m.clone(), "mask".to_string(), Vec::new()),
        None => detect(ds, opts, &cfg, z_median)?,
    };
    // How correlated the depth noise is, from the first frame's ground: the sigma counts independent
    // samples, not pixels (the detector above keeps its own thresholds).
    // NaN for no depth (raw 0): the table says which pixels have none.
    let inv_depth: Vec<f64> = (0..=u16::MAX)
        .map(|d| 1.0 / f64::from(f32::from(d) / scale))
        .map(|x| if x > 0.0 && x.is_finite() { x } else { f64::NAN })
        .collect();
    let width = k.width() as usize;
    cfg.noise.correlated_px = crate::noise::correlated_px(width, k.height() as usize, |v, row| {
        let span = v * width..(v + 1) * width;
        let (Some(depth), Some(ids)) = (first.depth.get(span.clone()), mask.get(span)) else {
            row.fill(f64::NAN);
            return;
        };
        for ((x, &d), &id) in row.iter_mut().zip(depth).zip(ids) {
            *x = if id == 0 { inv_depth.get(usize::from(d)).copied().unwrap_or(f64::NAN) } else { f64::NAN };
        }
    });
    let masks: Vec<&[u16]> = ds.frames.iter().map(|f| f.mask.as_deref().unwrap_or(&mask)).collect();
    let refs: Vec<FrameRef<'_>> = ds
        .frames
        .iter()
        .zip(&masks)
        .map(|(f, m)| FrameRef { depth: Depth::U16 { data: &f.depth, units_per_m: scale }, mask: m })
        .collect();
    let n = refs.len();
    progress(0, n);
    // A detected class that maps to a material picks that heap's angle of repose.
    let label_of = |id: u16| labels.get(usize::from(id).wrapping_sub(1)).cloned();
    let cfg_for = |id: u16| {
        let mut c = cfg;
        if let Some(Label { material: Some(m), .. }) = label_of(id) {
            c.repose = talus_core::Repose::Material(m);
        }
        c
    };
    let measured = if mask.iter().all(|&m| m == 0) {
        Vec::new()
    } else {
        pipeline::measure_frames_each(k, &refs, cfg_for, |i| progress(i, n)).map_err(|e| {
            let no_ground = matches!(
                e.downcast_ref::<talus_core::MeasureError>(),
                Some(talus_core::MeasureError::Ground(talus_core::GroundError::TooFewGroundPixels { .. }))
            );
            if no_ground {
                InputError(format!(
                    "{}: the ground is not visible around a heap; give --camera-height M or a telemetry.tlog with a downward rangefinder",
                    ds.root.display()
                ))
                .into()
            } else {
                e
            }
        })?
    };
    let heaps: Vec<HeapJson> = measured
        .iter()
        .map(|m| {
            let l = label_of(m.id);
            let material =
                l.as_ref().and_then(|l| l.material).or(opts.material.as_deref().and_then(Material::from_name));
            let density = opts.density_t_m3.map(Density::given).or(material.map(Density::of));
            let object = l.as_ref().is_some_and(|l| l.object);
            heap_json(m, &l.map_or_else(|| label.clone(), |l| l.name), object, density)
        })
        .collect();
    let report = Report {
        dataset: ds.root.display().to_string(),
        frames_used: n,
        segmentation,
        ground: heaps.first().map(|h| h.ground.clone()),
        telemetry: ds.telemetry.as_ref().map(|t| TelemetryJson {
            decoded: t.decoded,
            skipped: t.skipped,
            range_m: t.range_m,
            roll_deg: t.roll_deg,
            pitch_deg: t.pitch_deg,
            start_utc: t.start_us.filter(|&us| us > 0).map(talus_data::time::utc),
        }),
        heaps,
        skipped_frames: ds.skipped.iter().map(|s| SkippedJson { frame: s.index, why: s.why.clone() }).collect(),
        mosaic: None,
        noise_correlated_px: cfg.noise.correlated_px,
        noise,
    };
    Ok((report, measured, mask))
}

/// The report of a survey pattern's mosaic: its heaps (`objects` flags those that are not stock) and
/// how the registration went.
fn mosaic_report(
    ds: &Dataset,
    opts: &Options,
    measured: &[(HeapMeasurement, bool)],
    mosaic: crate::mosaic::MosaicJson,
    noise: NoiseJson,
) -> Report {
    let material = opts.material.as_deref().and_then(Material::from_name);
    let density = opts.density_t_m3.map(Density::given).or(material.map(Density::of));
    let heaps: Vec<HeapJson> = measured
        .iter()
        .map(|(m, object)| heap_json(m, if *object { crate::detect::OBJECT } else { "heap" }, *object, density))
        .collect();
    Report {
        dataset: ds.root.display().to_string(),
        frames_used: mosaic.frames_used,
        segmentation: "geometric (mosaic)".into(),
        ground: heaps.first().map(|h| h.ground.clone()),
        telemetry: None,
        heaps,
        skipped_frames: ds.skipped.iter().map(|s| SkippedJson { frame: s.index, why: s.why.clone() }).collect(),
        mosaic: Some(mosaic),
        noise_correlated_px: 1.0,
        noise,
    }
}

/// The dataset without the frames that hold no usable depth (a recording's frames on the ground read
/// nothing within the camera's range), each noted in `skipped`; a dataset with none left is refused.
/// Borrowed when every frame is usable (frames are megabytes each: no copy for nothing).
pub fn usable_frames(ds: &Dataset) -> Result<std::borrow::Cow<'_, Dataset>> {
    let k = ds.intrinsics;
    let scale = ds.camera.depth_scale as f32;
    let check = |f: &talus_data::dataset::Frame| {
        pipeline::depth_observation(k, Depth::U16 { data: &f.depth, units_per_m: scale }).map(|_| ())
    };
    let why: Vec<Option<anyhow::Error>> = ds.frames.iter().map(|f| check(f).err()).collect();
    if why.iter().all(Option::is_none) && !ds.frames.is_empty() {
        return Ok(std::borrow::Cow::Borrowed(ds));
    }
    let mut out = Dataset {
        root: ds.root.clone(),
        camera: ds.camera.clone(),
        intrinsics: k,
        frames: Vec::new(),
        telemetry: ds.telemetry.clone(),
        skipped: ds.skipped.clone(),
    };
    for (f, e) in ds.frames.iter().zip(why) {
        match e {
            None => out.frames.push(f.clone()),
            Some(e) => out.skipped.push(talus_data::dataset::SkippedFrame { index: f.index, why: format!("{e:#}") }),
        }
    }
    if out.frames.is_empty() {
        let why = out.skipped.first().map_or("no frames".to_string(), |s| format!("frame {:06}: {}", s.index, s.why));
        return Err(InputError(format!("{}: no frame can be measured ({why})", ds.root.display())).into());
    }
    Ok(std::borrow::Cow::Owned(out))
}

/// Runs the requested detector on the first frame: the id mask, the detector's name, and per id
/// (1-based) its class name and material.
type Labels = Vec<Label>;

/// What the detector said an instance is.
#[derive(Debug, Clone)]
struct Label {
    name: String,
    material: Option<Material>,
    /// Not a heap: a container, a truck (the segmenter's flat tops, a model's object classes).
    object: bool,
}
/// `z_median`: the first frame's median range ([`crate::segment::median_depth_m`]).
fn detect(
    ds: &Dataset,
    opts: &Options,
    cfg: &MeasureConfig,
    z_median: impl FnOnce() -> Option<f32>,
) -> Result<(Vec<u16>, String, Labels)> {
    let k = ds.intrinsics;
    let first = &ds.frames[0];
    let obs =
        pipeline::depth_observation(k, Depth::U16 { data: &first.depth, units_per_m: ds.camera.depth_scale as f32 })
            .map_err(|e| InputError(format!("{}: frame {:06}: {e:#}", ds.root.display(), first.index)))?;
    let frame = crate::detect::Frame { width: k.width(), height: k.height(), rgb: first.rgb.as_deref(), obs: &obs };
    let spec = opts.detector.as_deref().unwrap_or("geometric");
    let pixels = first.depth.len();
    if spec == "geometric" {
        // The segmenter's ids as they are: through the `Detector` seam each instance became a whole
        // frame of mask bytes, painted back into these same ids (every instance scores 1).
        let Some(s) = crate::segment::segment_all_at(&obs, &cfg.noise, &SegmentConfig::default(), z_median()) else {
            return Err(InputError(format!(
                "{}: frame {:06}: no ground plane found to segment heaps against",
                ds.root.display(),
                first.index
            ))
            .into());
        };
        if opts.min_score.is_some_and(|m| m.is_nan() || m > 1.0) {
            return Ok((vec![0; pixels], "geometric".into(), Vec::new()));
        }
        let n = s.ids.iter().copied().max().unwrap_or(0);
        let labels = (1..=n)
            .map(|id| {
                let name = crate::detect::segment_label(&s, id);
                Label { name: name.into(), material: None, object: name == crate::detect::OBJECT }
            })
            .collect();
        return Ok((s.ids, "geometric".into(), labels));
    }
    let Some(model) = spec.strip_prefix("onnx:") else {
        return Err(InputError(format!("--detector: {spec:?} is not geometric or onnx:<model.onnx>")).into());
    };
    onnx_detect(std::path::Path::new(model), &frame, opts, pixels)
}

#[cfg(feature = "onnx")]
fn onnx_detect(
    model: &std::path::Path,
    frame: &crate::detect::Frame<'_>,
    opts: &Options,
    pixels: usize,
) -> Result<(Vec<u16>, String, Labels)> {
    use crate::detect::Detector;
    use crate::detect::onnx::{OnnxDetector, Provider};
    let provider = Provider::parse(opts.provider.as_deref().unwrap_or("cpu"))?;
    let mut d = OnnxDetector::load(model, provider)?;
    let inst = d.detect(frame)?;
    let gate = opts.min_score.unwrap_or(d.sidecar().score_threshold);
    let (ids, kept) = crate::detect::to_id_mask(&inst, gate, pixels);
    let labels = kept
        .iter()
        .map(|i| Label {
            name: i.label.clone(),
            material: d.sidecar().material(&i.label),
            object: d.sidecar().is_object(&i.label),
        })
        .collect();
    Ok((ids, d.name().to_string(), labels))
}

#[cfg(not(feature = "onnx"))]
fn onnx_detect(
    model: &std::path::Path,
    _: &crate::detect::Frame<'_>,
    _: &Options,
    _: usize,
) -> Result<(Vec<u16>, String, Labels)> {
    Err(InputError(format!(
        "--detector onnx:{}: this talus was built without ONNX support; build with `cargo build --release -p talus --features onnx`",
        model.display()
    ))
    .into())
}

/// The human-readable table.
pub fn table(r: &Report) -> String {
    let mut s = format!("{}: {} frame(s), heaps from {}\n", r.dataset, r.frames_used, r.segmentation);
    s += &format!(
        "{:>4} {:>5} {:>12} {:>10} {:>10} {:>12} {:>10} {:>9} {:>14}\n",
        "id", "kind", "volume m3", "volume L", "+-sigma L", "footprint m2", "max h m", "infill %", "ground"
    );
    for h in &r.heaps {
        let tonnes = match (h.mass_t, h.mass_sigma_t) {
            (Some(m), Some(sg)) => format!("  {m:.2} t +- {sg:.2} ({:.2} t/m3)", h.density_t_m3.unwrap_or(0.0)),
            _ => String::new(),
        };
        s += &format!(
            "{:>4} {:>5} {:>12.6} {:>10.3} {:>10.3} {:>12.4} {:>10.3} {:>9.2} {:>14}{tonnes}\n",
            h.id,
            h.kind,
            h.volume_m3,
            h.volume_l,
            h.sigma_m3 * 1e3,
            h.footprint_m2,
            h.max_height_m,
            100.0 * h.infilled_fraction,
            h.ground.mode
        );
    }
    for k in &r.skipped_frames {
        s += &format!("frame {:06} skipped: {}\n", k.frame, k.why);
    }
    if r.noise.assumed() {
        s += &format!(
            "stereo noise assumed, not declared: baseline {} m ({}), disparity noise {} px ({}); the depths are debiased and the sigma computed with it: give --baseline-m and --sigma-disparity, or stereo_baseline_m and sigma_disparity_px in camera.json\n",
            r.noise.baseline_m,
            r.noise.baseline_from.name(),
            r.noise.sigma_disparity_px,
            r.noise.sigma_from.name()
        );
    }
    if let Some(m) = &r.mosaic {
        s += &format!(
            "mosaic: {} frames registered, {} rejected; residual {:.3} m; largest pose correction {:.2} m across, {:.2} m in height\n",
            m.frames_used,
            m.frames_rejected.len(),
            m.residual_m,
            m.max_shift_m,
            m.max_shift_z_m
        );
        for k in &m.frames_rejected {
            s += &format!("frame {:06} rejected: {}\n", k.frame, k.why);
        }
    }
    if r.heaps.is_empty() {
        s += "no heaps found\n";
    } else {
        // Objects are not stock: out of the totals.
        let (fill, cut) =
            r.heaps.iter().filter(|h| h.kind != "object").fold((0.0, 0.0), |(f, c), h| (f + h.fill_m3, c + h.cut_m3));
        s += &format!(
            "fill {fill:.6} m3, cut {cut:.6} m3, net {:+.6} m3 (above the ground minus below it)\n",
            fill - cut
        );
    }
    s
}
