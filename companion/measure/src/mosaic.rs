//! Frames of a survey pattern measured as one registered mosaic: a pile larger than the view, seen a
//! part at a time from places the flight controller's GPS-free position only roughly knows.
//!
//! 1. **Poses.** Each frame's pose is the telemetry (LOCAL_POSITION_NED and ATTITUDE) interpolated
//!    to its capture time (`frames.jsonl`). That pose places the frame's points in the local frame:
//!    north, east and height above the takeoff ground.
//! 2. **Registration.** Optical-flow positions drift a few centimetres per metre, and a height error
//!    is a volume error over the whole pile. So the frames are aligned to each other, as height
//!    maps of coarse cells (a plane per cell over many matcher blocks). Every pair of frames that
//!    overlap is registered, the second against the first alone: a search over whole-cell shifts
//!    around the poses (the most probable shift, the drift's prior included), then Gauss-Newton on
//!    north, east and height with robust weights, which also gives the pair's information (a
//!    flank pins a frame across its contour, not along it). One least-squares adjustment then
//!    finds every frame's correction from all the pairs, the drift's random walk between frames
//!    neighbouring in time, and the frame with most relief held where its pose puts it, with the
//!    pairs far from the solution weighted down until it settles. Last, each frame is refined a
//!    few steps against the mosaic of all the others. A frame whose every pair disagrees with the
//!    solution is rejected, and the report says so. Where neighbours in time were still corrected
//!    apart beyond what the drift allows, the one that also disagrees with its other neighbour is
//!    left out and the rest registered again; a mosaic that would lose a third of its frames so is
//!    refused.
//! 3. **Detection** runs the yard segmenter on the mosaic's height map, over a robust plane of the
//!    whole survey. Each frame's mask is that map seen through its registered pose.
//! 4. **Measurement.** Per heap, one talus-core grid spans its whole extent
//!    (`GridPlan::covering`). Every frame is accumulated into it at its offset, over the survey's
//!    ground plane as its registered pose sees it. There is one base from the toe ring around the
//!    whole pile, and one volume. The sigma adds the frames' height registration (their shares of
//!    the pile through the covariance of their height shifts) and the base's, interpolated across
//!    the pile.

use crate::pipeline::{Depth, FrameRef};
use crate::segment::SegmentConfig;
use anyhow::{Context, Result};
use serde::Serialize;
use talus_core::{BaseSurface, Cell, GridPlan, GroundFit, GroundMode, HeapGrid, HeapMeasurement, MeasureConfig, Plane};
use talus_data::geometry::{cam_to_body, mul, rot_nb};
use talus_data::{Dataset, InputError, Micros, VehiclePose};

/// Frames whose poses spread further than this share of one frame's ground footprint (its shorter
/// side) are a survey pattern, measured as a mosaic; closer, they are one hover.
const PATTERN_SPREAD: f64 = 0.25;
/// Cells of the registration map span at least this many ground pixels (many matcher blocks)...
const CELL_MIN_PX: f64 = 8.0;
/// ...and as many more as it takes for a cell's height, from the pixels it samples (every second
/// one, or one per matcher block), to be this noisy or less at the survey's range, metres. Finer
/// cells let noise pull the pairs; coarser ones blur the flanks that pin them. Measured against
/// the cell side in pixels: on 12 SITL `big-pile` flights (424 x 240 at 11 m, 0.44 m of depth
/// noise per pixel), mean |error| 1.30 % at 8 px (11 cm of cell noise), 0.84 % at 12, 0.65 % at
/// 14 (6.3 cm), 0.90 % at 16, 1.54 % at 20; on `field-big-pile` seeds 1-6 (720p at 14 m), 0.29 %
/// at 8 px (6.5 cm) and 0.44 % at 14.
const CELL_NOISE_M: f64 = 0.065;
/// tan 30 degrees: how gentle a flank a mosaic's heap masks are grown to the toe of.
const MOSAIC_TOE_SLOPE: f32 = 0.577;
/// Cells of more pixels than this would blur a pile's flank into its toe.
const CELL_MAX_PX: f64 = 24.0;
/// The search for a frame's shift reaches at least this far around its predicted place, metres,
/// and three of the prior's sigmas (a frame predicted from one taken long before may have drifted
/// further), at most `SEARCH_MAX_M`.
const SEARCH_M: f64 = 1.2;
const SEARCH_MAX_M: f64 = 3.0;
/// The prior on how fast the pose's error grows between frames, m/sqrt(s): twice what optical flow
/// drifts, so the prediction only speaks where the surface does not.
const DRIFT_M_PER_SQRT_S: f64 = 0.1;
/// The prior on how fast the pose's height error grows between frames, m/sqrt(s).
const DRIFT_Z_M_PER_SQRT_S: f64 = 0.01;
/// Fewest overlapping cells for a frame to be registered.
const MIN_OVERLAP: usize = 40;

/// What the registration did, in the report.
#[derive(Debug, Clone, Serialize)]
pub struct MosaicJson {
    /// Frames registered into the mosaic, and those left out with why.
    pub frames_used: usize,
    pub frames_rejected: Vec<RejectedJson>,
    /// The frame a report picture shows (the largest heap's reference), and whose mask is returned.
    pub picture_frame: u32,
    /// Every registered frame, in capture order.
    pub frames: Vec<RegisteredJson>,
    /// Median over the registered frames of their robust residual against the mosaic, metres.
    pub residual_m: f64,
    /// The largest correction registration made to a pose: horizontal and vertical, metres.
    pub max_shift_m: f64,
    pub max_shift_z_m: f64,
    /// Side of the registration map's cells, metres.
    pub cell_m: f64,
    /// Per heap, the parts of its `sigma_m3` that the mosaic adds.
    pub sigma: Vec<SigmaJson>,
    /// Rises the map's segmenter found that, measured, did not stand clearly above the ground
    /// around them (left out).
    pub not_heaps: usize,
}

/// A frame registered into the mosaic: the correction to its pose and how well it fits.
#[derive(Debug, Clone, Serialize)]
pub struct RegisteredJson {
    pub frame: u32,
    /// North, east and up, metres (zero for the reference, the frame with most relief).
    pub shift_m: [f64; 3],
    pub residual_m: f64,
    pub overlap_cells: usize,
    /// 1-sigma of its height shift, metres.
    pub sigma_z_m: f64,
}

/// What a mosaic adds to a heap's sigma (1-sigma, m^3): the frames' height registration, and the
/// base interpolated under a pile wider than any one view.
#[derive(Debug, Clone, Serialize)]
pub struct SigmaJson {
    pub id: u16,
    pub registration_m3: f64,
    pub base_m3: f64,
}

/// A frame the mosaic left out.
#[derive(Debug, Clone, Serialize)]
pub struct RejectedJson {
    pub frame: u32,
    pub why: String,
}

/// One frame's capture time (`frames.jsonl`) and the pose the telemetry gives it then.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FramePose {
    pub pose: Option<VehiclePose>,
    pub captured: Option<Micros>,
}

/// A frame's pose given by its index in the dataset (a recording's pattern names its frames so).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PosedFrame {
    pub index: u32,
    pub pose: FramePose,
}

impl FramePose {
    /// No pose, no capture time: a frame the mosaic cannot place.
    pub const NONE: Self = Self { pose: None, captured: None };
}

/// The frames' poses when the dataset is a survey pattern (capture times in `frames.jsonl`, a
/// `telemetry.tlog` with positions, and poses spread wider than a hover's); `None` for a hover.
pub fn pattern_poses(ds: &Dataset) -> Result<Option<Vec<FramePose>>> {
    let (stamps_path, tlog_path) = (ds.root.join("frames.jsonl"), ds.root.join("telemetry.tlog"));
    if !stamps_path.is_file() || !tlog_path.is_file() {
        return Ok(None);
    }
    let stamps = talus_data::recording::read_stamps(&ds.root)?;
    let bytes = std::fs::read(&tlog_path).map_err(|e| InputError::at(&tlog_path, format!("cannot read: {e}")))?;
    let track = talus_data::track::Track::parse(&bytes);
    if track.positions() == 0 {
        return Ok(None);
    }
    let poses: Vec<FramePose> = ds
        .frames
        .iter()
        .map(|f| {
            let t = stamps.iter().find(|s| s.index == f.index).map(|s| s.captured_us);
            FramePose { pose: t.and_then(|t| track.pose_at(t)), captured: t }
        })
        .collect();
    let placed: Vec<&VehiclePose> = poses.iter().filter_map(|p| p.pose.as_ref()).collect();
    let k = ds.intrinsics;
    let Some(height_m) = placed.iter().map(|p| -p.ned_m[2]).reduce(f64::max) else { return Ok(None) };
    let short_side_m = height_m * f64::from(k.width().min(k.height())) / f64::from(k.focal_px());
    let spread = placed
        .iter()
        .flat_map(|a| placed.iter().map(move |b| (a.ned_m[0] - b.ned_m[0]).hypot(a.ned_m[1] - b.ned_m[1])))
        .fold(0.0, f64::max);
    Ok((placed.len() >= 2 && spread > PATTERN_SPREAD * short_side_m).then_some(poses))
}

/// A frame placed in the local frame: camera -> NED rotation and position (refined by registration).
#[derive(Debug, Clone, Copy)]
struct Placed {
    rot: [[f64; 3]; 3],
    ned_m: [f64; 3],
}

impl Placed {
    fn new(p: &VehiclePose) -> Self {
        let nb = rot_nb(p.attitude_rad[0], p.attitude_rad[1], p.attitude_rad[2]);
        let col = |c: [f64; 3]| mul(&nb, cam_to_body(c));
        let (x, y, z) = (col([1.0, 0.0, 0.0]), col([0.0, 1.0, 0.0]), col([0.0, 0.0, 1.0]));
        Self { rot: [[x[0], y[0], z[0]], [x[1], y[1], z[1]], [x[2], y[2], z[2]]], ned_m: p.ned_m }
    }
    /// North, east and height above the takeoff ground of a camera-frame point.
    fn world(&self, p: [f32; 3]) -> [f64; 3] {
        let p = p.map(f64::from);
        let r = &self.rot;
        let ned = [0, 1, 2].map(|i| r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2] + self.ned_m[i]);
        [ned[0], ned[1], -ned[2]]
    }
    /// The ground plane `up = a + b north + c east` (local frame) in camera coordinates: its downward
    /// normal, and the camera's height over it.
    fn plane_of(&self, [a, b, c]: [f64; 3]) -> Option<Plane> {
        let l = (1.0 + b * b + c * c).sqrt();
        let down = [b / l, c / l, 1.0 / l];
        let n = [0, 1, 2].map(|k| (0..3).map(|i| self.rot[i][k] * down[i]).sum::<f64>() as f32);
        let t = self.ned_m;
        Plane::new(n, ((-b * t[0] - c * t[1] - t[2] - a) / l) as f32)
    }
    /// A ground-frame axis of this camera (`Plane::axes`) in NED.
    fn axis_ned(&self, e: [f32; 3]) -> [f64; 3] {
        let e = e.map(f64::from);
        [0, 1, 2].map(|i| self.rot[i][0] * e[0] + self.rot[i][1] * e[1] + self.rot[i][2] * e[2])
    }
}

/// A coarse height map in the local frame: per cell the sum and count of heights.
#[derive(Clone)]
struct Map {
    n0: f64,
    e0: f64,
    cell_m: f64,
    w: usize,
    h: usize,
    sum: Vec<f64>,
    count: Vec<u32>,
}

impl Map {
    fn index(&self, n: f64, e: f64) -> Option<usize> {
        let (i, j) = (((n - self.n0) / self.cell_m).floor(), ((e - self.e0) / self.cell_m).floor());
        (i >= 0.0 && j >= 0.0 && (i as usize) < self.h && (j as usize) < self.w)
            .then(|| i as usize * self.w + j as usize)
    }
    fn height(&self, c: usize) -> f64 {
        if self.count[c] == 0 { f64::NAN } else { self.sum[c] / f64::from(self.count[c]) }
    }
    /// The heights, each the mean of its whole 3 x 3 neighbourhood (NaN where any of it is empty).
    /// Sampled between cell centres, raw cells would be averaged into less noise halfway between
    /// them than at the centres, and a least-squares fit would slide every frame by half a cell
    /// towards that; smoothed, neighbouring cells share most of their noise and the pull all but
    /// goes. The frame fitted to it is smoothed alike ([`Map::smoothed_points`]): a smoothed crest
    /// reads lower and a smoothed toe higher, and raw points against them pull a frame that sees
    /// a flank towards the pile's middle.
    fn smoothed(&self) -> Vec<f64> {
        let mut out = vec![f64::NAN; self.w * self.h];
        for i in 1..self.h.saturating_sub(1) {
            for j in 1..self.w.saturating_sub(1) {
                let mut s = 0.0;
                for a in i - 1..i + 2 {
                    for b in j - 1..j + 2 {
                        s += self.height(a * self.w + b);
                    }
                }
                out[i * self.w + j] = s / 9.0;
            }
        }
        out
    }

    /// A frame's cells (on this map's lattice) smoothed as [`Map::smoothed`] smooths the map's: each
    /// height the mean of its whole 3 x 3 neighbourhood, cells without one left out.
    fn smoothed_points(&self, pts: &[[f64; 5]]) -> Vec<[f64; 5]> {
        let key = |p: &[f64; 5]| {
            (((p[0] - self.n0) / self.cell_m).floor() as i64, ((p[1] - self.e0) / self.cell_m).floor() as i64)
        };
        let by_cell: std::collections::HashMap<(i64, i64), f64> = pts.iter().map(|p| (key(p), p[2])).collect();
        pts.iter()
            .filter_map(|p| {
                let (i, j) = key(p);
                let mut s = 0.0;
                for a in -1..=1 {
                    for b in -1..=1 {
                        s += by_cell.get(&(i + a, j + b))?;
                    }
                }
                Some([p[0], p[1], s / 9.0, p[3], p[4]])
            })
            .collect()
    }

    /// Bilinear height and gradient at (n, e) of `heights` (this map's lattice) from the four cell
    /// centres around it (NaN where any is empty).
    fn sample(&self, heights: &[f64], n: f64, e: f64) -> (f64, f64, f64) {
        let (x, y) = ((n - self.n0) / self.cell_m - 0.5, (e - self.e0) / self.cell_m - 0.5);
        let (i, j) = (x.floor(), y.floor());
        if i < 0.0 || j < 0.0 || i as usize + 1 >= self.h || j as usize + 1 >= self.w {
            return (f64::NAN, 0.0, 0.0);
        }
        let (i, j, fx, fy) = (i as usize, j as usize, x - i, y - j);
        let at = |a: usize, b: usize| heights[a * self.w + b];
        let (h00, h01, h10, h11) = (at(i, j), at(i, j + 1), at(i + 1, j), at(i + 1, j + 1));
        let v = (1.0 - fx) * ((1.0 - fy) * h00 + fy * h01) + fx * ((1.0 - fy) * h10 + fy * h11);
        let dn = ((1.0 - fy) * (h10 - h00) + fy * (h11 - h01)) / self.cell_m;
        let de = ((1.0 - fx) * (h01 - h00) + fx * (h11 - h10)) / self.cell_m;
        (v, dn, de)
    }
}

/// One frame's coarse cells: each a plane fitted to its pixels, given by its height at the cell's
/// centre and its slope. The centre, not the pixels' mean place: a flank seen at a glancing angle
/// fills only part of a cell, and its mean height belongs to where those pixels are.
struct Points {
    /// North, east, height at the centre, and the slope along north and east.
    pts: Vec<[f64; 5]>,
    /// The cells' own noise (each against its neighbours), metres.
    sigma_m: f64,
}

/// Per cell: sums over its pixels of 1, dn, de, h, dn^2, dn de, de^2, dn h, de h (offsets from the
/// cell's centre).
type Moments = [f64; 9];

fn frame_points(obs: &talus_core::Observation<'_>, at: &Placed, grid: (f64, f64, f64, usize, usize)) -> Points {
    let (n0, e0, cell_m, w, h) = grid;
    let k = obs.camera();
    let (fw, fh) = (obs.width() as usize, obs.height() as usize);
    let mut bins: std::collections::BTreeMap<usize, Moments> = Default::default();
    for v in (0..fh).step_by(2) {
        for u in (0..fw).step_by(2) {
            let Some(z) = obs.depth().depth_m(v * fw + u) else { continue };
            let p = at.world(k.back_project(u as f32, v as f32, z));
            let (i, j) = (((p[0] - n0) / cell_m).floor(), ((p[1] - e0) / cell_m).floor());
            if i < 0.0 || j < 0.0 || i as usize >= h || j as usize >= w {
                continue;
            }
            let (dn, de) = (p[0] - (n0 + (i + 0.5) * cell_m), p[1] - (e0 + (j + 0.5) * cell_m));
            let m = bins.entry(i as usize * w + j as usize).or_insert([0.0; 9]);
            for (s, x) in m.iter_mut().zip([1.0, dn, de, p[2], dn * dn, dn * de, de * de, dn * p[2], de * p[2]]) {
                *s += x;
            }
        }
    }
    let mut pts = Vec::with_capacity(bins.len());
    let mut by_cell: std::collections::HashMap<usize, f64> = Default::default();
    for (c, m) in bins {
        if m[0] < 8.0 {
            continue;
        }
        let a = [[m[0], m[1], m[2]], [m[1], m[4], m[5]], [m[2], m[5], m[6]]];
        let mean = m[3] / m[0];
        // Too few or too bunched pixels for a slope: the mean height at the pixels' mean place.
        let (hc, gn, ge) = match solve(a, [m[3], m[7], m[8]]) {
            Some(x) if x.iter().all(|v| v.is_finite()) && x[1].abs() < 5.0 && x[2].abs() < 5.0 => (x[0], x[1], x[2]),
            _ => (mean, 0.0, 0.0),
        };
        let (i, j) = (c / w, c % w);
        pts.push([n0 + (i as f64 + 0.5) * cell_m, e0 + (j as f64 + 0.5) * cell_m, hc, gn, ge]);
        by_cell.insert(c, hc);
    }
    // Noise: each cell against the mean of its four neighbours two cells away (slopes cancel).
    let mut r: Vec<f64> = by_cell
        .iter()
        .filter_map(|(&c, &x)| {
            let (i, j) = (c / w, c % w);
            let nb = [(i.wrapping_sub(2), j), (i + 2, j), (i, j.wrapping_sub(2)), (i, j + 2)]
                .map(|(a, b)| if a < h && b < w { by_cell.get(&(a * w + b)).copied() } else { None });
            let all: Option<Vec<f64>> = nb.into_iter().collect();
            all.map(|v| (x - v.iter().sum::<f64>() / 4.0).abs())
        })
        .collect();
    let sigma_m = if r.is_empty() {
        f64::NAN
    } else {
        let mid = r.len() / 2;
        1.4826 * *r.select_nth_unstable_by(mid, f64::total_cmp).1 / 1.25f64.sqrt()
    };
    Points { pts, sigma_m }
}

/// Where registration put one frame: the shift of its pose (north, east, up; m), the robust residual
/// (m), the overlap (cells), and the 1-sigma of its height shift (m).
#[derive(Debug, Clone, Copy)]
struct Fit {
    shift: [f64; 3],
    /// The fit's information on (north, east, up) from the data alone (its inverse is the shift's
    /// covariance, correlation between neighbouring cells counted), 1/m^2.
    info: [[f64; 3]; 3],
    residual_m: f64,
    overlap: usize,
    sigma_z_m: f64,
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mid = v.len() / 2;
    *v.select_nth_unstable_by(mid, f64::total_cmp).1
}

/// How well `pts` shifted by (dn, de) fit the map's nearest cells: the mean square of the residuals
/// about their median, each clipped at four robust sigmas. A mean and not a robust spread: the
/// flanks that say where a frame lies are few among the flat cells that say nothing, and a robust
/// spread would ignore exactly them. Returns the cost, the median (the height shift) and the overlap.
fn coarse_cost(map: &Map, pts: &[[f64; 5]], dn: f64, de: f64) -> Option<(f64, f64, usize)> {
    let mut r: Vec<f64> = pts
        .iter()
        .filter_map(|p| map.index(p[0] + dn, p[1] + de).map(|c| map.height(c) - p[2]))
        .filter(|r| r.is_finite())
        .collect();
    if r.len() < MIN_OVERLAP {
        return None;
    }
    let m = median(&mut r);
    let mut a: Vec<f64> = r.iter().map(|x| (x - m).abs()).collect();
    let clip = 4.0 * 1.4826 * median(&mut a);
    let cost = r.iter().map(|x| (x - m).abs().min(clip).powi(2)).sum::<f64>() / r.len() as f64;
    Some((cost, m, r.len()))
}

/// Registers one frame's points to the map (see the module docs); `None` when too little overlaps.
fn register(map: &Map, frame: &Points, predicted: [f64; 3], prior_sigma_m: f64) -> Result<Fit, String> {
    let pts = &frame.pts[..];
    let search_m = (3.0 * prior_sigma_m).clamp(SEARCH_M, SEARCH_MAX_M);
    let steps = (search_m / map.cell_m).ceil() as i32;
    let at = |a: i32, b: i32| (predicted[0] + f64::from(a) * map.cell_m, predicted[1] + f64::from(b) * map.cell_m);
    // The search compares shifts over the same cells: those the map holds at every shift tried.
    // Otherwise a shift that slides the frame's noisier edge off the map would look better.
    let reach = f64::from(steps) * map.cell_m;
    let seen = |n: f64, e: f64| map.index(n, e).is_some_and(|c| map.count[c] > 0);
    let inner: Vec<[f64; 5]> = pts
        .iter()
        .copied()
        .filter(|p| {
            let (n, e) = (p[0] + predicted[0], p[1] + predicted[1]);
            [
                (-1.0, -1.0),
                (-1.0, 1.0),
                (1.0, -1.0),
                (1.0, 1.0),
                (0.0, 0.0),
                (-1.0, 0.0),
                (1.0, 0.0),
                (0.0, -1.0),
                (0.0, 1.0),
            ]
            .iter()
            .all(|(a, b)| seen(n + a * reach, e + b * reach))
        })
        .collect();
    let pts_all = pts;
    let pts = &inner[..];
    let centre = coarse_cost(map, pts, predicted[0], predicted[1]);
    let mut costs: Vec<(f64, i32, i32, f64, usize)> = Vec::new();
    for a in -steps..=steps {
        for b in -steps..=steps {
            let (dn, de) = at(a, b);
            let Some((spread, dz, n)) = coarse_cost(map, pts, dn, de) else { continue };
            costs.push((spread, a, b, dz, n));
        }
    }
    // The best shift is the most probable one, the prior included: the cost in units of the best
    // cost's noise, plus the prior's penalty for the distance from the prediction. Along a flank's
    // contour (a valley of equal cost) the data says nothing, and the prior keeps the prediction.
    let floor = costs.iter().map(|c| c.0).fold(f64::INFINITY, f64::min).max(1e-12);
    let score = |c: &(f64, i32, i32, f64, usize)| {
        let d2 = f64::from(c.1 * c.1 + c.2 * c.2) * map.cell_m * map.cell_m;
        c.0 / floor * c.4 as f64 + d2 / (prior_sigma_m * prior_sigma_m)
    };
    let best = costs.iter().min_by(|x, y| score(x).total_cmp(&score(y))).map(|c| (c.0, c.1, c.2, c.3));
    let best = best.or(centre.map(|c| (c.0, 0, 0, c.1)));
    let Some((spread, mut a, mut b, mut dz0)) = best else {
        return Err(format!("overlaps the mosaic in fewer than {MIN_OVERLAP} cells"));
    };
    // On flat ground every shift fits alike, within the noise of the cost itself (the best of many
    // noisy costs is always a little lower): a shift away from the prediction must fit clearly
    // better than the prediction does.
    if let Some((c, dz, n)) = centre
        && spread > c * (1.0 - 5.0 / (n as f64).sqrt())
    {
        (a, b, dz0) = (0, 0, dz);
    }
    if a.abs() == steps || b.abs() == steps {
        return Err(format!("its best alignment lies {search_m:.1} m or more from where it was predicted"));
    }
    let (dn, de) = at(a, b);
    refine(map, pts_all, [dn, de, dz0], predicted, prior_sigma_m)
}

/// Gauss-Newton on (dn, de, dz) from `start`, over every overlapping cell: residual
/// M(n + dn, e + de) - (h + dz), Huber weights.
fn refine(
    map: &Map,
    pts: &[[f64; 5]],
    start: [f64; 3],
    predicted: [f64; 3],
    prior_sigma_m: f64,
) -> Result<Fit, String> {
    let smooth = map.smoothed();
    let pts = &map.smoothed_points(pts)[..];
    let mut s = start;
    let mut scale = f64::NAN;
    let mut used = 0;
    let mut info = [[0.0f64; 3]; 3];
    for _ in 0..10 {
        let mut res = Vec::with_capacity(pts.len());
        for p in pts {
            let (m, gn, ge) = map.sample(&smooth, p[0] + s[0], p[1] + s[1]);
            if m.is_finite() && gn.is_finite() && ge.is_finite() {
                res.push((m - p[2] - s[2], gn, ge));
            }
        }
        if res.len() < MIN_OVERLAP {
            return Err(format!("overlaps the mosaic in fewer than {MIN_OVERLAP} cells"));
        }
        let mut a: Vec<f64> = res.iter().map(|r| r.0.abs()).collect();
        scale = (1.4826 * median(&mut a)).max(1e-4);
        used = res.len();
        let mut jtj = [[0.0f64; 3]; 3];
        let mut jtr = [0.0f64; 3];
        for &(r, gn, ge) in &res {
            let wgt = if r.abs() <= 2.0 * scale { 1.0 } else { 2.0 * scale / r.abs() };
            let j = [gn, ge, -1.0];
            for x in 0..3 {
                jtr[x] += wgt * j[x] * r;
                for y in 0..3 {
                    jtj[x][y] += wgt * j[x] * j[y];
                }
            }
        }
        // The data's information, before the prior: in units of the residual's spread, and a
        // quarter of it for the correlation between neighbouring cells (as `sigma_z_m` doubles).
        info = jtj.map(|row| row.map(|v| v / (4.0 * scale * scale)));
        // Only a whisper of the prior on the horizontal shift (residual s - predicted), enough to
        // hold the direction along a flank's contour that the data leaves free: the search above
        // has already picked the basin by the prior, and the adjustment that uses this fit weighs
        // the drift itself (a fit pulled towards its prediction would count the prior twice).
        let lam = (scale / (10.0 * prior_sigma_m)).powi(2);
        for x in 0..2 {
            jtj[x][x] += lam;
            jtr[x] += lam * (s[x] - predicted[x]);
        }
        // J^T W J dx = -J^T W r: the step is the solution, negated.
        let Some(step) = solve(jtj, jtr) else { break };
        for x in 0..3 {
            s[x] -= step[x];
        }
        if step.iter().map(|v| v.abs()).fold(0.0, f64::max) < 1e-4 {
            break;
        }
    }
    // The height shift's uncertainty: the residual spread over the cells, doubled for what
    // correlation between neighbouring cells leaves.
    let sigma_z_m = 2.0 * scale / (used as f64).sqrt();
    Ok(Fit { shift: s, info, residual_m: scale, overlap: used, sigma_z_m })
}

/// Every frame's registration into one map, but those `skip` names.
struct Registration {
    map: Map,
    fits: Vec<Option<Fit>>,
    /// Frames that would not align, with why.
    rejected: Vec<(usize, String)>,
    /// The covariance of the frames' height shifts (m^2, row-major, per frame index; zero where a
    /// frame was not registered): see [`height_covariance`].
    height_cov: Vec<f64>,
}

/// Adds a frame's cells, shifted by `shift`, to the map. Shifted, they land off the lattice: each is
/// carried to the centre of the cell it lands in along its own slope.
fn add_to_map(map: &mut Map, frame: &Points, shift: [f64; 3]) {
    add_to_map_signed(map, frame, shift, 1);
}

/// [`add_to_map`] (`sign` 1) or its undoing (`sign` -1).
fn add_to_map_signed(map: &mut Map, frame: &Points, shift: [f64; 3], sign: i32) {
    for p in &frame.pts {
        let (n, e) = (p[0] + shift[0], p[1] + shift[1]);
        if let Some(c) = map.index(n, e) {
            let (cn, ce) =
                (map.n0 + ((c / map.w) as f64 + 0.5) * map.cell_m, map.e0 + ((c % map.w) as f64 + 0.5) * map.cell_m);
            map.sum[c] += f64::from(sign) * (p[2] + shift[2] + p[3] * (cn - n) + p[4] * (ce - e));
            map.count[c] = map.count[c].saturating_add_signed(sign);
        }
    }
}

/// Registration (see the module docs), as one adjustment of every frame's shift at once. Each pair
/// of frames that overlap is registered to the other alone, from their poses: a measurement of how
/// the second lies against the first, with its information (a flank pins a frame across its
/// contour, not along it; flat ground pins only the height). Between frames neighbouring in time,
/// the drift's random walk is a prior; the frame with most relief is held where its pose puts it.
/// The shifts that fit all of this best in least squares are every frame's correction. A pair whose
/// measurement disagrees with that solution far beyond its own uncertainty was misregistered (a
/// flank's contour slides along itself) and is weighted down until it has no say ([`robust_adjust`]).
/// Registered one at a time against the mosaic so far, each frame's error would carry into every
/// frame after it.
fn register_frames(
    empty: &Map,
    points: &[Option<Points>],
    times: &[Option<Micros>],
    skip: &[usize],
    progress: &mut impl FnMut(usize, usize),
) -> Registration {
    let n = points.len();
    // In capture order: neighbours there share most of their drift.
    let mut usable: Vec<usize> = (0..n).filter(|&i| points[i].is_some() && !skip.contains(&i)).collect();
    usable.sort_by_key(|&i| (times[i], i));
    let relief = |p: &Points| {
        let mut h: Vec<f64> = p.pts.iter().map(|q| q[2]).collect();
        h.sort_by(f64::total_cmp);
        if h.is_empty() { 0.0 } else { h[h.len() * 19 / 20] - h[h.len() / 20] }
    };
    let reference = usable.iter().copied().max_by(|&a, &b| {
        let (ra, rb) = (points[a].as_ref().map_or(0.0, relief), points[b].as_ref().map_or(0.0, relief));
        ra.total_cmp(&rb).then(b.cmp(&a))
    });
    let dt_s = |a: usize, b: usize| times[a].zip(times[b]).map_or(5.0, |(x, y)| (x.0.abs_diff(y.0)) as f64 * 1e-6);
    // Every overlapping pair registered from the poses, and adjusted; then every pair registered
    // again from that solution, and adjusted again. From the poses alone, a pair taken a minute
    // apart may lie a metre from its prediction, and its search keeps the prediction unless a
    // shift fits clearly better: such pairs came out at half their shift or less (a fifth of the
    // pairs on the SITL's `big-pile`), and pulled the solution towards none.
    let mut shifts = vec![[0.0f64; 3]; n];
    let mut edges = Vec::new();
    for pass in 0..2 {
        progress(pass * usable.len() / 2, usable.len());
        edges = register_pairs(empty, points, &usable, dt_s, &shifts);
        shifts = robust_adjust(&usable, reference, &edges, dt_s, n).0;
    }
    // A pair within five of its sigmas of the solution agrees with it. A frame whose every pair
    // disagrees was not registered right and is left out; one that overlaps no other enough to be
    // registered at all is placed by its pose and the drift between its neighbours in time.
    let agreeing: Vec<&Edge> = edges.iter().filter(|e| e.chi2(&shifts) <= 25.0).collect();
    let mut fits: Vec<Option<Fit>> = vec![None; n];
    let mut rejected = Vec::new();
    for &i in &usable {
        let mine: Vec<&&Edge> = agreeing.iter().filter(|e| e.from == i || e.to == i).collect();
        let had = edges.iter().filter(|e| e.from == i || e.to == i).count();
        if mine.is_empty() && had > 0 && Some(i) != reference {
            rejected
                .push((i, format!("none of its {had} overlaps with other frames agrees with where the rest put it")));
            continue;
        }
        let mut res: Vec<f64> = mine.iter().map(|e| e.fit.residual_m).collect();
        // From the noise alone, as a single frame's registration reports it (the cap on the pairs'
        // information is for weighing them against each other).
        let info_z: f64 = mine.iter().map(|e| e.fit.sigma_z_m.max(1e-4).powi(-2)).sum();
        let sigma_z_m = if Some(i) == reference {
            0.0
        } else if info_z > 0.0 {
            1.0 / info_z.sqrt()
        } else {
            // Placed by the drift alone: its height as uncertain as a minute's drift.
            DRIFT_Z_M_PER_SQRT_S * 60f64.sqrt()
        };
        fits[i] = Some(Fit {
            shift: shifts[i],
            info: [[0.0; 3]; 3],
            residual_m: if res.is_empty() { points[i].as_ref().map_or(0.0, |p| p.sigma_m) } else { median(&mut res) },
            overlap: mine.iter().map(|e| e.fit.overlap).max().unwrap_or(0),
            sigma_z_m,
        });
    }
    let mut map = empty.clone();
    for &i in &usable {
        if let (Some(p), Some(f)) = (points[i].as_ref(), fits[i]) {
            add_to_map(&mut map, p, f.shift);
        }
    }
    // Each frame, last, against the mosaic of all the others (a map of many frames, whose errors
    // average out, not of one): Gauss-Newton from where the adjustment put it, kept unless it
    // wandered two cells or more, and the map updated at once.
    for _ in 0..2 {
        for &i in &usable {
            let (Some(p), Some(f)) = (points[i].as_ref(), fits[i]) else { continue };
            if Some(i) == reference {
                continue;
            }
            add_to_map_signed(&mut map, p, f.shift, -1);
            if let Ok(r) = refine(&map, &p.pts, f.shift, f.shift, DRIFT_M_PER_SQRT_S) {
                let moved = (r.shift[0] - f.shift[0]).hypot(r.shift[1] - f.shift[1]);
                if moved < 2.0 * empty.cell_m {
                    fits[i] = Some(Fit { shift: r.shift, residual_m: r.residual_m, ..f });
                }
            }
            let now = fits[i].map_or(f.shift, |g| g.shift);
            add_to_map_signed(&mut map, p, now, 1);
        }
    }
    let height_cov = height_covariance(&usable, reference, &agreeing, &fits, dt_s, n);
    Registration { map, fits, rejected, height_cov }
}

/// The covariance of the frames' registered height shifts, from the pairs that agree and the drift
/// between frames neighbouring in time, the reference held. A pair's height is uncertain by its own
/// noise and by what the pairs' closures show beyond it: over a long strip the pairs' heights come
/// out several centimetres apart around loops while each claims a millimetre (occlusion, flank
/// cells, the matcher's correlated noise), and a frame at the far end of a chain of such pairs is
/// as uncertain as the chain's random walk, not as its last pair. Frames along a strip so share
/// most of their error: the volume's variance is the full quadratic form, not a sum of squares.
fn height_covariance(
    usable: &[usize],
    reference: Option<usize>,
    agreeing: &[&Edge],
    fits: &[Option<Fit>],
    dt_s: impl Fn(usize, usize) -> f64,
    n: usize,
) -> Vec<f64> {
    let mut cov = vec![0.0f64; n * n];
    let frames: Vec<usize> = usable.iter().copied().filter(|&i| fits[i].is_some()).collect();
    let m = frames.len();
    let slot = |i: usize| frames.iter().position(|&f| f == i);
    let z = |i: usize| fits[i].map_or(0.0, |f| f.shift[2]);
    let edges: Vec<(usize, usize, f64, f64)> = agreeing
        .iter()
        .filter_map(|e| {
            let (a, b) = (slot(e.from)?, slot(e.to)?);
            Some((a, b, z(e.to) - z(e.from) - e.fit.shift[2], e.fit.sigma_z_m.max(1e-4)))
        })
        .collect();
    // What the closures add to each pair's own sigma: their misfit beyond it, per degree of
    // freedom (pairs beyond a spanning tree). Without a loop nothing shows, and nothing is added.
    let dof = edges.len() as f64 - m.saturating_sub(1) as f64;
    let excess_var = if dof >= 1.0 {
        let misfit: f64 = edges.iter().map(|e| e.2 * e.2).sum::<f64>() / dof;
        let own: f64 = edges.iter().map(|e| e.3 * e.3).sum::<f64>() / edges.len() as f64;
        (misfit - own).max(0.0)
    } else {
        0.0
    };
    let mut a = vec![0.0f64; m * m];
    let mut link = |i: usize, j: usize, w: f64| {
        a[i * m + i] += w;
        a[j * m + j] += w;
        a[i * m + j] -= w;
        a[j * m + i] -= w;
    };
    for &(i, j, _, s) in &edges {
        link(i, j, 1.0 / (s * s + excess_var));
    }
    for w in frames.windows(2) {
        link(
            slot(w[0]).unwrap_or(0),
            slot(w[1]).unwrap_or(0),
            1.0 / (DRIFT_Z_M_PER_SQRT_S.powi(2) * dt_s(w[0], w[1])).max(1e-4),
        );
    }
    let Some(r) = reference.and_then(slot).or((m > 0).then_some(0)) else { return cov };
    a[r * m + r] += 1e8;
    for c in 0..m {
        let mut unit = vec![0.0; m];
        unit[c] = 1.0;
        let Some(col) = solve_dense(a.clone(), unit, m) else { return cov };
        for (row, v) in col.iter().enumerate() {
            cov[frames[row] * n + frames[c]] = *v;
        }
    }
    cov
}

/// Every pair of `frames` that overlap, each registered to the other alone: the later against a map of
/// the earlier, from where `shifts` (per frame index) predict it, with its information capped.
fn register_pairs(
    empty: &Map,
    points: &[Option<Points>],
    frames: &[usize],
    dt_s: impl Fn(usize, usize) -> f64,
    shifts: &[[f64; 3]],
) -> Vec<Edge> {
    let mut edges: Vec<Edge> = Vec::new();
    for (k, &i) in frames.iter().enumerate() {
        let Some(pi) = points[i].as_ref() else { continue };
        let mut map = empty.clone();
        add_to_map(&mut map, pi, [0.0; 3]);
        for &j in &frames[k + 1..] {
            let Some(pj) = points[j].as_ref() else { continue };
            let predicted = [0, 1, 2].map(|x| shifts[j][x] - shifts[i][x]);
            let seen = pj
                .pts
                .iter()
                .filter(|q| map.index(q[0] + predicted[0], q[1] + predicted[1]).is_some_and(|c| map.count[c] > 0))
                .count();
            if seen < MIN_OVERLAP {
                continue;
            }
            let prior_sigma_m = DRIFT_M_PER_SQRT_S * dt_s(i, j).max(1.0).sqrt();
            let Ok(fit) = register(&map, pj, predicted, prior_sigma_m) else { continue };
            // Two maps of this noise differ by sqrt(2) of it; a pair far beyond that is not the same
            // surface where the poses say (a wrong pose, a moved object, a bad frame).
            let expected = std::f64::consts::SQRT_2 * pj.sigma_m.max(1e-3);
            if fit.residual_m > 3.0 * expected + 0.02 {
                continue;
            }
            edges.push(Edge { from: i, to: j, fit });
        }
    }
    // A pair's information from the data alone counts only the noise; what limits it is the
    // surface's own mismatch between two views (occlusion, a cell half flank, half ground): no pair
    // pins a frame closer than a quarter of a cell. The whole matrix is scaled by its trace, so
    // where a pair's height information dominates, the drift's prior in height outweighs the pairs:
    // capping the horizontal block alone, or it and the height apart, read 1 % lower on the SITL's
    // `big-pile` (347.2 and 347.4 m3 against 350.6) and no better offline.
    let cap = 1.0 / (0.25 * empty.cell_m).powi(2);
    for e in &mut edges {
        let trace = e.fit.info[0][0] + e.fit.info[1][1] + e.fit.info[2][2];
        if trace > cap {
            let k = cap / trace;
            e.fit.info = e.fit.info.map(|row| row.map(|v| v * k));
        }
    }
    edges
}

/// One registered pair: `to` against a map of `from` alone.
struct Edge {
    from: usize,
    to: usize,
    fit: Fit,
}

impl Edge {
    /// The pair's misfit to `shifts` (per frame index) in units of its own uncertainty: chi-square
    /// on three degrees of freedom.
    fn chi2(&self, shifts: &[[f64; 3]]) -> f64 {
        let (a, b) = (shifts[self.from], shifts[self.to]);
        let r = [0, 1, 2].map(|x| b[x] - a[x] - self.fit.shift[x]);
        (0..3).map(|x| (0..3).map(|y| r[x] * self.fit.info[x][y] * r[y]).sum::<f64>()).sum()
    }
}

/// [`adjust`] solved again and again with each pair weighted down by how far it sits from the last
/// solution (a Cauchy weight at three of its sigmas): a misregistered pair loses its say without a
/// hard cut that a distorted first solution would misplace. Returns the shifts (per frame index,
/// `n` of them; zero where unsolved) and each pair's last weight.
fn robust_adjust(
    frames: &[usize],
    reference: Option<usize>,
    edges: &[Edge],
    dt_s: impl Fn(usize, usize) -> f64 + Copy,
    n: usize,
) -> (Vec<[f64; 3]>, Vec<f64>) {
    let mut weights = vec![1.0f64; edges.len()];
    let mut shifts = vec![[0.0f64; 3]; n];
    for _ in 0..8 {
        let Some(s) = adjust(frames, reference, edges, &weights, dt_s) else { break };
        shifts = s;
        shifts.resize(n, [0.0; 3]);
        weights = edges.iter().map(|e| 1.0 / (1.0 + e.chi2(&shifts) / 9.0)).collect();
    }
    (shifts, weights)
}

/// The least-squares shifts (north, east, up; per frame index) of `frames`, in capture order (each
/// linked to the next by the drift): each pair's measured
/// shift, weighted by its information and `weights`; the drift's random walk between frames
/// neighbouring in time; `reference` held at zero. `None` when the system is singular.
fn adjust(
    frames: &[usize],
    reference: Option<usize>,
    edges: &[Edge],
    weights: &[f64],
    dt_s: impl Fn(usize, usize) -> f64,
) -> Option<Vec<[f64; 3]>> {
    let m = frames.len();
    let slot = |i: usize| frames.iter().position(|&f| f == i);
    let dim = 3 * m;
    let mut a = vec![0.0f64; dim * dim];
    let mut b = vec![0.0f64; dim];
    // Adds (s_j - s_i - d)^T H (s_j - s_i - d) to the normal equations.
    let link = |i: usize, j: usize, h: &[[f64; 3]; 3], d: [f64; 3], a: &mut Vec<f64>, b: &mut Vec<f64>| {
        let hd: [f64; 3] = [0, 1, 2].map(|x| (0..3).map(|y| h[x][y] * d[y]).sum());
        for x in 0..3 {
            for y in 0..3 {
                a[(3 * j + x) * dim + 3 * j + y] += h[x][y];
                a[(3 * i + x) * dim + 3 * i + y] += h[x][y];
                a[(3 * i + x) * dim + 3 * j + y] -= h[x][y];
                a[(3 * j + x) * dim + 3 * i + y] -= h[x][y];
            }
            b[3 * j + x] += hd[x];
            b[3 * i + x] -= hd[x];
        }
    };
    for (e, w) in edges.iter().zip(weights) {
        let (Some(i), Some(j)) = (slot(e.from), slot(e.to)) else { continue };
        link(i, j, &e.fit.info.map(|row| row.map(|v| v * w)), e.fit.shift, &mut a, &mut b);
    }
    // The drift between neighbours in time: a random walk across, and in height (a barometer or
    // rangefinder drifts too, if less).
    for w in frames.windows(2) {
        let (Some(i), Some(j)) = (slot(w[0]), slot(w[1])) else { continue };
        let var_xy = (DRIFT_M_PER_SQRT_S.powi(2) * dt_s(w[0], w[1])).max(1e-4);
        let var_z = (DRIFT_Z_M_PER_SQRT_S.powi(2) * dt_s(w[0], w[1])).max(1e-4);
        let h = [[1.0 / var_xy, 0.0, 0.0], [0.0, 1.0 / var_xy, 0.0], [0.0, 0.0, 1.0 / var_z]];
        link(i, j, &h, [0.0; 3], &mut a, &mut b);
    }
    let r = slot(reference?)?;
    for x in 0..3 {
        a[(3 * r + x) * dim + 3 * r + x] += 1e6;
    }
    let sol = solve_dense(a, b, dim)?;
    let mut out = vec![[0.0; 3]; frames.iter().copied().max().map_or(0, |v| v + 1)];
    for (k, &f) in frames.iter().enumerate() {
        out[f] = [sol[3 * k], sol[3 * k + 1], sol[3 * k + 2]];
    }
    Some(out)
}

/// Solves the dense `dim` x `dim` system `a x = b` (row-major; Gaussian elimination with partial
/// pivoting).
fn solve_dense(mut a: Vec<f64>, mut b: Vec<f64>, dim: usize) -> Option<Vec<f64>> {
    for c in 0..dim {
        let p = (c..dim).max_by(|&x, &y| a[x * dim + c].abs().total_cmp(&a[y * dim + c].abs()))?;
        if a[p * dim + c].abs() < 1e-12 {
            return None;
        }
        if p != c {
            for k in 0..dim {
                a.swap(c * dim + k, p * dim + k);
            }
            b.swap(c, p);
        }
        for r in c + 1..dim {
            let f = a[r * dim + c] / a[c * dim + c];
            if f == 0.0 {
                continue;
            }
            for k in c..dim {
                a[r * dim + k] -= f * a[c * dim + k];
            }
            b[r] -= f * b[c];
        }
    }
    let mut x = vec![0.0; dim];
    for r in (0..dim).rev() {
        let s: f64 = (r + 1..dim).map(|k| a[r * dim + k] * x[k]).sum();
        x[r] = (b[r] - s) / a[r * dim + r];
    }
    Some(x)
}

/// Two frames neighbouring in time whose corrections differ beyond what the drift allows, and which
/// of them disagrees more with its other neighbour (the one to leave out).
struct Inconsistency {
    a: usize,
    b: usize,
    culprit: usize,
    dt_s: f64,
    jump_m: f64,
    allowed_m: f64,
}

/// The worst pair of registered frames neighbouring in time corrected apart beyond what the drift
/// allows (3 sigma of `DRIFT_M_PER_SQRT_S` over their time apart, and two cells), if any.
fn inconsistency(fits: &[Option<Fit>], times: &[Option<Micros>], cell_m: f64) -> Option<Inconsistency> {
    let mut in_time: Vec<usize> = (0..fits.len()).filter(|&i| times[i].is_some() && fits[i].is_some()).collect();
    in_time.sort_by_key(|&i| times[i]);
    let apart = |a: usize, b: usize| -> Option<(f64, f64, f64)> {
        let (fa, fb, ta, tb) = (fits[a]?, fits[b]?, times[a]?, times[b]?);
        let dt_s = (ta.0.abs_diff(tb.0)) as f64 * 1e-6;
        let jump_m = (fa.shift[0] - fb.shift[0]).hypot(fa.shift[1] - fb.shift[1]);
        let allowed_m = 3.0 * DRIFT_M_PER_SQRT_S * dt_s.max(1.0).sqrt() + 2.0 * cell_m;
        Some((dt_s, jump_m, allowed_m))
    };
    let mut worst: Option<(f64, usize)> = None;
    for k in 0..in_time.len().saturating_sub(1) {
        let Some((_, jump, allowed)) = apart(in_time[k], in_time[k + 1]) else { continue };
        let excess = jump / allowed;
        if excess > 1.0 && worst.is_none_or(|w| excess > w.0) {
            worst = Some((excess, k));
        }
    }
    let (_, k) = worst?;
    let (a, b) = (in_time[k], in_time[k + 1]);
    let (dt_s, jump_m, allowed_m) = apart(a, b)?;
    // How far each also sits from its other neighbour, in units of what the drift allows there; a
    // frame at either end of the flight has none, and is taken as on the edge of agreeing.
    let against = |x: usize, other: Option<usize>| other.and_then(|o| apart(x, o)).map_or(1.0, |(_, j, al)| j / al);
    let before = k.checked_sub(1).map(|j| in_time[j]);
    let after = in_time.get(k + 2).copied();
    let culprit = if against(a, before) >= against(b, after) { a } else { b };
    Some(Inconsistency { a, b, culprit, dt_s, jump_m, allowed_m })
}

/// Solves the NxN system `a x = b` (Gaussian elimination with partial pivoting).
fn solve<const N: usize>(mut a: [[f64; N]; N], mut b: [f64; N]) -> Option<[f64; N]> {
    for c in 0..N {
        let p = (c..N).max_by(|&x, &y| a[x][c].abs().total_cmp(&a[y][c].abs()))?;
        if a[p][c].abs() < 1e-12 {
            return None;
        }
        a.swap(c, p);
        b.swap(c, p);
        let pivot = a[c];
        for r in c + 1..N {
            let f = a[r][c] / pivot[c];
            for (x, p) in a[r].iter_mut().zip(pivot).skip(c) {
                *x -= f * p;
            }
            b[r] -= f * b[c];
        }
    }
    let mut x = [0.0; N];
    for r in (0..N).rev() {
        let s: f64 = (r + 1..N).map(|k| a[r][k] * x[k]).sum();
        x[r] = (b[r] - s) / a[r][r];
    }
    Some(x)
}

/// What a mosaic measured: each pile (flagged when it is an object, not stock), how the registration
/// went, and the id mask of the frame `mosaic.picture_frame` names.
pub struct Mosaic {
    pub heaps: Vec<(HeapMeasurement, bool)>,
    /// Each heap's centre in the local frame (north, east, metres), in the order of `heaps`.
    pub places_ned_m: Vec<[f64; 2]>,
    pub mosaic: MosaicJson,
    pub mask: Vec<u16>,
}

/// One frame of a survey pattern: its number (in the report), depth, and pose at capture.
#[derive(Clone, Copy)]
pub struct SurveyFrame<'a> {
    pub index: u32,
    pub depth: Depth<'a>,
    pub pose: FramePose,
}

/// Measures a survey pattern dataset (see the module docs). `base_given`: the caller chose
/// `cfg.base`; else the ring around the whole pile is used.
/// `as_flown`: the dataset is a flight recording's pattern, whose depth is taken in metres as the
/// companion took it in flight (the same arithmetic, so the same mosaic to the last digit).
pub fn measure(
    ds: &Dataset,
    cfg: MeasureConfig,
    base_given: bool,
    poses: &[FramePose],
    as_flown: bool,
    progress: impl FnMut(usize, usize),
) -> Result<Mosaic> {
    let scale = ds.camera.depth_scale as f32;
    let flown = as_flown && ds.camera.depth_scale == talus_data::recording::DEPTH_SCALE;
    let metres: Vec<Vec<f32>> = if flown {
        ds.frames.iter().map(|f| talus_data::recording::dequantize(&f.depth)).collect()
    } else {
        Vec::new()
    };
    let frames: Vec<SurveyFrame<'_>> = ds
        .frames
        .iter()
        .zip(poses)
        .enumerate()
        .map(|(k, (f, p))| SurveyFrame {
            index: f.index,
            depth: match metres.get(k) {
                Some(m) => Depth::F32(m),
                None => Depth::U16 { data: &f.depth, units_per_m: scale },
            },
            pose: *p,
        })
        .collect();
    measure_frames(&ds.root.display().to_string(), ds.intrinsics, &frames, cfg, base_given, progress)
}

/// Measures the frames of a survey pattern, wherever they come from (a dataset, or a flight's
/// memory); `name` starts every error message.
pub fn measure_frames(
    name: &str,
    k: talus_core::Intrinsics,
    frames: &[SurveyFrame<'_>],
    mut cfg: MeasureConfig,
    base_given: bool,
    mut progress: impl FnMut(usize, usize),
) -> Result<Mosaic> {
    let n = frames.len();
    progress(0, n);
    // One base for the whole pile from its toe ring: the takeoff ground is no base on a sloped yard.
    if !base_given {
        cfg.base = BaseSurface::Ring;
    }
    let empty = vec![0u16; k.width() as usize * k.height() as usize];
    let refs: Vec<FrameRef<'_>> = frames.iter().map(|f| FrameRef { depth: f.depth, mask: &empty }).collect();
    let mut rejected = Vec::new();
    let mut placed: Vec<Option<Placed>> = Vec::with_capacity(n);
    let times: Vec<Option<Micros>> = frames.iter().map(|f| f.pose.captured).collect();
    for f in frames {
        match &f.pose.pose {
            Some(p) => placed.push(Some(Placed::new(p))),
            None => {
                rejected.push(RejectedJson { frame: f.index, why: "no telemetry pose at its capture time".into() });
                placed.push(None);
            }
        }
    }
    let obs: Vec<talus_core::Observation<'_>> = refs
        .iter()
        .zip(frames)
        .map(|(r, f)| crate::pipeline::observation(k, r).with_context(|| format!("{name}: frame {:06}", f.index)))
        .collect::<Result<_>>()?;
    // The map covers every frame's view at its pose, and then some for the search.
    let mut lo = [f64::MAX; 2];
    let mut hi = [f64::MIN; 2];
    let mut range_m = Vec::new();
    for p in placed.iter().flatten() {
        let h = -p.ned_m[2];
        range_m.push(h);
        for (u, v) in
            [(0.0, 0.0), (k.width() as f32, 0.0), (0.0, k.height() as f32), (k.width() as f32, k.height() as f32)]
        {
            let w = p.world(k.back_project(u, v, h as f32 * 1.3));
            for a in 0..2 {
                lo[a] = lo[a].min(w[a]);
                hi[a] = hi[a].max(w[a]);
            }
        }
    }
    if range_m.len() < 2 {
        return Err(InputError(format!("{name}: fewer than two frames have a pose to place them")).into());
    }
    let range = median(&mut range_m);
    let gsd = range / f64::from(k.focal_px());
    let sigma_px_m = f64::from(cfg.noise.sigma_z_m(range as f32, k.focal_px()));
    let sampled = f64::from(cfg.noise.correlated_px).max(2.0);
    let cell_px = (sampled * sigma_px_m / CELL_NOISE_M).clamp(CELL_MIN_PX, CELL_MAX_PX);
    let cell_m = (cell_px * gsd).clamp(0.02, 1.0);
    let margin = SEARCH_MAX_M + 2.0 * cell_m;
    let (n0, e0) = (lo[0] - margin, lo[1] - margin);
    let (h_cells, w_cells) =
        (((hi[0] - n0 + margin) / cell_m).ceil() as usize, ((hi[1] - e0 + margin) / cell_m).ceil() as usize);
    if h_cells.saturating_mul(w_cells) > 4_000_000 {
        return Err(InputError(format!(
            "{name}: the survey spans {:.0} x {:.0} m, too wide to map at {cell_m:.2} m cells",
            hi[0] - lo[0],
            hi[1] - lo[1]
        ))
        .into());
    }
    let empty_map = Map {
        n0,
        e0,
        cell_m,
        w: w_cells,
        h: h_cells,
        sum: vec![0.0; w_cells * h_cells],
        count: vec![0; w_cells * h_cells],
    };
    let grid = (n0, e0, cell_m, w_cells, h_cells);
    let points: Vec<Option<Points>> = (0..n).map(|i| placed[i].map(|at| frame_points(&obs[i], &at, grid))).collect();
    // Drift is a random walk: frames taken a few seconds apart share nearly the same error. Of two
    // such frames corrected apart far beyond what the drift allows in that time, one was not
    // aligned right (a flank's contour slides along itself): the one that also disagrees with its
    // other neighbour in time is left out, and the rest registered again without it. A mosaic that
    // needs a third of its frames left out cannot be trusted, whatever its residuals say.
    let mut excluded: Vec<(usize, String)> = Vec::new();
    let placeable = points.iter().filter(|p| p.is_some()).count();
    let reg = loop {
        let skip: Vec<usize> = excluded.iter().map(|e| e.0).collect();
        let reg = register_frames(&empty_map, &points, &times, &skip, &mut progress);
        let Some(bad) = inconsistency(&reg.fits, &times, cell_m) else { break reg };
        if (excluded.len() + 1) * 3 > placeable {
            return Err(InputError(format!(
                "{name}: the registration is inconsistent: frames {} and {}, {:.1} s apart, were corrected {:.2} m apart (the drift allows {:.2} m), with {} frames left out already; no volume",
                frames[bad.a].index,
                frames[bad.b].index,
                bad.dt_s,
                bad.jump_m,
                bad.allowed_m,
                excluded.len()
            ))
            .into());
        }
        let (culprit, other) = (bad.culprit, if bad.culprit == bad.a { bad.b } else { bad.a });
        excluded.push((
            culprit,
            format!(
                "corrected {:.2} m apart from frame {} taken {:.1} s from it (the drift allows {:.2} m)",
                bad.jump_m, frames[other].index, bad.dt_s, bad.allowed_m
            ),
        ));
    };
    let fits = reg.fits;
    let map = reg.map;
    let height_cov = reg.height_cov;
    for (i, why) in reg.rejected.into_iter().chain(excluded) {
        rejected.push(RejectedJson { frame: frames[i].index, why: format!("does not align: {why}") });
        placed[i] = None;
    }
    for (i, fit) in fits.iter().enumerate() {
        if let (Some(f), Some(p)) = (fit, placed[i].as_mut()) {
            p.ned_m = [p.ned_m[0] + f.shift[0], p.ned_m[1] + f.shift[1], p.ned_m[2] - f.shift[2]];
        }
    }
    let used: Vec<usize> = (0..n).filter(|&i| placed[i].is_some() && fits[i].is_some()).collect();
    // Detection on the mosaic: heights over a robust plane of the whole survey.
    let (heights, survey_ground) = over_plane(&map);
    let px_side = (cell_m / gsd).round().max(1.0) as usize;
    let cells =
        crate::segment::yard::Cells { heights: &heights, w: w_cells, h: h_cells, cell_m: cell_m as f32, px_side };
    // The toe grown as far as the threshold reaches on a 30 degree flank, the gentlest a pile
    // stands at: a pattern's map is mostly pile, whose curvature its noise measure counts (a 1 m
    // threshold over about 10 frames), and grown for a 45 degree flank a metre of a 34 degree cone's
    // toe stayed outside the mask, its base was fitted on the flank, and the SITL's `big-pile` read
    // -18.7 % (-3.3 % from the same recording grown so). A hover's frame keeps 45 degrees: on a
    // swelling yard a wider toe takes swells into the ring (`field-swell-720p` 1.97 % off).
    // Its noise from the lower quartile of the cells' residuals, for the same reason: from their
    // median it read 0.40 m on that map (0.09 m on one flown over a box twice the pile's size), and
    // the SITL's `long-windrow` read -5.0 % (+0.5 % from the same recording so).
    let seg =
        SegmentConfig { toe_slope: MOSAIC_TOE_SLOPE, noise_from_lower_quartile: true, ..SegmentConfig::default() };
    let found = crate::segment::yard::segment_cells(&cells, &seg);
    // Each frame's mask: the mosaic's labels where its registered pose puts each pixel.
    let masks: Vec<Vec<u16>> = (0..n)
        .map(|i| match placed[i] {
            Some(at) => frame_mask(&obs[i], &at, &map, &found.labels),
            None => Vec::new(),
        })
        .collect();
    let ids: Vec<u16> = {
        let mut v: Vec<u16> = found.labels.iter().copied().filter(|&l| l != 0).collect();
        v.sort_unstable();
        v.dedup();
        v
    };
    let mut buffer: Vec<Cell> = Vec::new();
    // Measured, a candidate that does not stand clearly above its ground is not a heap: it is
    // left out and the others measured again with its cells as ground (not as a foreign object
    // cutting their rings).
    let mut masks = masks;
    let mut ids = ids;
    let mut dropped: Vec<u16> = Vec::new();
    // Each heap's reference frame and volume: the picture shows the largest heap's.
    let mut references: Vec<(usize, f64)> = Vec::new();
    let (measured, sigma_reg, places) = loop {
        let mut measured = Vec::new();
        let mut sigma_reg = Vec::new();
        let mut places = Vec::new();
        let mut unclear = Vec::new();
        references.clear();
        for &id in &ids {
            // The reference: the frame that sees most of it; the others are placed against it.
            let count = |i: usize| masks[i].iter().filter(|&&m| m == id).count();
            let Some(r) = used.iter().copied().max_by_key(|&i| count(i)).filter(|&i| count(i) > 0) else { continue };
            let rebuilt: Vec<FrameRef<'_>> = (0..n)
                .map(|i| FrameRef { depth: refs[i].depth, mask: if masks[i].is_empty() { &empty } else { &masks[i] } })
                .collect();
            let obs_of = |i: usize| crate::pipeline::observation(k, &rebuilt[i]);
            let ground = |i: usize| -> Option<GroundFit> {
                let at = placed[i]?;
                let sigma = fits[i].map_or(0.0, |f| f.sigma_z_m) as f32;
                Some(GroundFit::fixed(at.plane_of(survey_ground)?, GroundMode::Given, sigma))
            };
            let (Some(g_ref), Some(at_ref)) = (ground(r), placed[r]) else { continue };
            let o_ref = obs_of(r)?;
            let Some(bbox) = o_ref.mask().bbox(id) else { continue };
            let mut grid_cfg = cfg.grid;
            grid_cfg.kind = talus_core::ObjectKind::Heap;
            // Every frame scans out to the band its base is fitted to (as `plan_heap` does).
            if cfg.base != BaseSurface::Plane {
                grid_cfg.ring_scan_fraction = grid_cfg.ring_scan_fraction.max(0.1);
            }
            // A region of the map the frames saw no depth of has nothing to measure.
            let plan = match GridPlan::for_box(&o_ref, id, bbox, &g_ref, &grid_cfg) {
                Ok(p) => p.with_stereo_debias(&cfg.noise, k.focal_px()),
                Err(talus_core::grid::PlanError::NoHeapPixels) => continue,
                Err(e) => return Err(anyhow::anyhow!("heap {id}: {e:?}")),
            };
            // The heap's extent on the mosaic, in the reference frame's ground axes, with the toe margin.
            let (e1, e2) = g_ref.plane.axes();
            let (a1, a2) = (at_ref.axis_ned(e1), at_ref.axis_ned(e2));
            let to_ref = |nn: f64, ee: f64| {
                let d = [nn - at_ref.ned_m[0], ee - at_ref.ned_m[1], -at_ref.ned_m[2]];
                [a1[0] * d[0] + a1[1] * d[1] + a1[2] * d[2], a2[0] * d[0] + a2[1] * d[1] + a2[2] * d[2]]
            };
            let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
            for (c, _) in found.labels.iter().enumerate().filter(|(_, l)| **l == id) {
                let (ci, cj) = (c / w_cells, c % w_cells);
                for (di, dj) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)] {
                    let p = to_ref(n0 + (ci as f64 + di) * cell_m, e0 + (cj as f64 + dj) * cell_m);
                    for a in 0..2 {
                        lo[a] = lo[a].min(p[a]);
                        hi[a] = hi[a].max(p[a]);
                    }
                }
            }
            let size = (hi[0] - lo[0]).max(hi[1] - lo[1]);
            let margin =
                f64::from(grid_cfg.toe_margin_m) + f64::from(grid_cfg.margin_fraction) * size + 2.0 * plan.cell_m();
            let plan = plan
                .covering(
                    [(lo[0] - margin) as f32, (lo[1] - margin) as f32],
                    [(hi[0] + margin) as f32, (hi[1] + margin) as f32],
                    grid_cfg.max_cells,
                )
                .map_err(|e| InputError(format!("{name}: heap {id} is too large to grid: {e:?}")))?;
            // The band around the whole heap: the toe margin and a tenth of its size beyond it, and
            // the ring's gap and width (a twentieth each), at the ground's range.
            let scan_m = f64::from(grid_cfg.toe_margin_m) + 0.2 * size + 4.0 * plan.cell_m();
            let range_m = f64::from(g_ref.plane.distance_m()).max(1.0);
            let plan = plan.with_scan_margin_px((scan_m * f64::from(k.focal_px()) / range_m).ceil() as u32 + 2);
            if buffer.len() < plan.cells() {
                buffer.resize(plan.cells(), Cell::default());
            }
            let mut grid = HeapGrid::new(plan, &mut buffer).map_err(|e| anyhow::anyhow!("heap {id}: {e:?}"))?;
            let mut seen: Vec<(usize, usize)> = Vec::new();
            for i in std::iter::once(r).chain(used.iter().copied().filter(|&i| i != r)) {
                let (Some(g), Some(at)) = (ground(i), placed[i]) else { continue };
                let d = [at.ned_m[0] - at_ref.ned_m[0], at.ned_m[1] - at_ref.ned_m[1], at.ned_m[2] - at_ref.ned_m[2]];
                let off = [
                    (a1[0] * d[0] + a1[1] * d[1] + a1[2] * d[2]) as f32,
                    (a2[0] * d[0] + a2[1] * d[1] + a2[2] * d[2]) as f32,
                ];
                let o = obs_of(i)?;
                let landed = grid.accumulate(&o, &g, off);
                if landed > 0 {
                    seen.push((i, landed as usize));
                }
            }
            let mut m = grid.finish(&cfg);
            // What the map's segmenter found must rise clearly above the ground around it once measured:
            // a positive volume beyond three sigmas, and a mean height beyond three times the scatter of
            // that ground about its base (a swell's crest, a seam between frames, do not).
            let mean_height_m = m.volume_m3 / m.footprint_m2.max(1e-9);
            let scatter_m = if m.base.ring_cells > 0 { f64::from(m.base.rms_m) } else { 0.0 };
            if m.volume_m3 <= 3.0 * m.sigma_m3 || mean_height_m <= 3.0 * scatter_m {
                unclear.push(id);
                continue;
            }
            // Each frame's height registration moves the share of the pile it measured, and the
            // frames' shifts are correlated (see `height_covariance`).
            let total: f64 = seen.iter().map(|s| s.1 as f64).sum();
            let share = |px: usize| m.footprint_m2 * px as f64 / total.max(1.0);
            let var: f64 = seen
                .iter()
                .flat_map(|&(i, pi)| seen.iter().map(move |&(j, pj)| (i, pi, j, pj)))
                .map(|(i, pi, j, pj)| share(pi) * share(pj) * height_cov.get(i * n + j).copied().unwrap_or(0.0))
                .sum::<f64>()
                .max(0.0);
            // The base under a pile this wide is an interpolation across many metres of unseen
            // ground: it can be off by what the band's ground does that the base does not follow
            // (its scatter about the base), averaged over the band's independent stretches of
            // ground, taken a metre long each (swells and ruts are longer than cells are wide).
            let perimeter_m = 2.0 * (std::f64::consts::PI * m.footprint_m2).sqrt();
            let base_m3 = scatter_m * m.footprint_m2 / perimeter_m.max(1.0).sqrt();
            m.sigma_m3 = (m.sigma_m3 * m.sigma_m3 + var + base_m3 * base_m3).sqrt();
            sigma_reg.push(SigmaJson { id, registration_m3: var.sqrt(), base_m3 });
            references.push((r, m.volume_m3));
            measured.push((m, found.objects.contains(&id)));
            // Where the pile lies in the local frame: the mean of its map cells (the mosaic's frame is
            // the reference frame's pose, so this is where the flight controller would fly to it).
            let (mut sn, mut se, mut cells) = (0.0, 0.0, 0usize);
            for (c, _) in found.labels.iter().enumerate().filter(|(_, l)| **l == id) {
                sn += n0 + ((c / w_cells) as f64 + 0.5) * cell_m;
                se += e0 + ((c % w_cells) as f64 + 0.5) * cell_m;
                cells += 1;
            }
            places.push([sn / cells.max(1) as f64, se / cells.max(1) as f64]);
        }
        if unclear.is_empty() || dropped.len() > 64 {
            break (measured, sigma_reg, places);
        }
        ids.retain(|id| !unclear.contains(id));
        for m in masks.iter_mut() {
            for px in m.iter_mut().filter(|px| unclear.contains(px)) {
                *px = 0;
            }
        }
        dropped.extend(unclear);
    };
    // The places in the local frame as it is at the last frame (where the flight controller would
    // fly to them now): the map's frame is the reference frame's pose, and the drift since moved
    // the local frame by the last frame's correction.
    let last = used.iter().copied().max_by_key(|&i| (times[i], i)).and_then(|i| fits[i]);
    let places: Vec<[f64; 2]> = match last {
        Some(f) => places.iter().map(|p| [p[0] - f.shift[0], p[1] - f.shift[1]]).collect(),
        None => places,
    };
    let not_clear = dropped.len();
    progress(n, n);
    // The reference's own residual is its pairs' too, now: every registered frame counts.
    let residuals: Vec<f64> = used.iter().filter_map(|&i| fits[i].map(|f| f.residual_m)).collect();
    let max_shift = |f: &dyn Fn(&Fit) -> f64| used.iter().filter_map(|&i| fits[i].as_ref().map(f)).fold(0.0, f64::max);
    // The picture is of the largest heap's reference frame (its centroid and outline are in that
    // frame), else of the first frame.
    let shown = references.iter().max_by(|a, b| a.1.total_cmp(&b.1)).map_or(0, |r| r.0);
    // The heaps kept are numbered 1, 2, ... in the order measured (the map's labels run higher).
    let renumber: Vec<(u16, u16)> = (1u16..).zip(&measured).map(|(new, (m, _))| (m.id, new)).collect();
    let new_id = |old: u16| renumber.iter().find(|r| r.0 == old).map_or(0, |r| r.1);
    let mut measured = measured;
    for (m, _) in &mut measured {
        m.id = new_id(m.id);
    }
    let mut sigma_reg = sigma_reg;
    for sg in &mut sigma_reg {
        sg.id = new_id(sg.id);
    }
    let registered = used
        .iter()
        .filter_map(|&i| {
            let f = fits[i]?;
            Some(RegisteredJson {
                frame: frames[i].index,
                shift_m: f.shift,
                residual_m: f.residual_m,
                overlap_cells: f.overlap,
                sigma_z_m: f.sigma_z_m,
            })
        })
        .collect();
    let mosaic = MosaicJson {
        picture_frame: frames.get(shown).map_or(0, |f| f.index),
        frames: registered,
        frames_used: used.len(),
        frames_rejected: rejected,
        residual_m: median(&mut residuals.clone()),
        max_shift_m: max_shift(&|f| f.shift[0].hypot(f.shift[1])),
        max_shift_z_m: max_shift(&|f| f.shift[2].abs()),
        cell_m,
        sigma: sigma_reg,
        not_heaps: not_clear,
    };
    let shown_mask = masks.get(shown).cloned().filter(|m| !m.is_empty()).unwrap_or(empty.clone());
    let shown_mask: Vec<u16> = shown_mask.iter().map(|&px| if px == 0 { 0 } else { new_id(px) }).collect();
    Ok(Mosaic { heaps: measured, places_ned_m: places, mosaic, mask: shown_mask })
}

/// The map's heights over a robust plane through its lowest-lying cells (the yard under the piles):
/// least squares, then again on the cells within a few robust sigmas, a few times. Returns the
/// heights and that plane, `up = a + b north + c east` in the local frame.
fn over_plane(map: &Map) -> (Vec<f32>, [f64; 3]) {
    let centre = |c: usize| (((c / map.w) as f64 + 0.5) * map.cell_m, ((c % map.w) as f64 + 0.5) * map.cell_m);
    let cells: Vec<(f64, f64, f64)> = (0..map.w * map.h)
        .filter(|&c| map.count[c] > 0)
        .map(|c| {
            let (x, y) = centre(c);
            (x, y, map.height(c))
        })
        .collect();
    let mut plane = [0.0f64; 3];
    let mut keep: Vec<bool> = vec![true; cells.len()];
    for round in 0..8 {
        let mut a = [[0.0f64; 3]; 3];
        let mut b = [0.0f64; 3];
        for (c, _) in cells.iter().zip(&keep).filter(|(_, k)| **k) {
            let x = [1.0, c.0, c.1];
            for i in 0..3 {
                b[i] += x[i] * c.2;
                for j in 0..3 {
                    a[i][j] += x[i] * x[j];
                }
            }
        }
        let Some(s) = solve(a, b) else { break };
        plane = s;
        let res: Vec<f64> = cells.iter().map(|c| c.2 - plane[0] - plane[1] * c.0 - plane[2] * c.1).collect();
        let mut abs: Vec<f64> = res.iter().zip(&keep).filter(|(_, k)| **k).map(|(r, _)| r.abs()).collect();
        let sigma = 1.4826 * median(&mut abs);
        // The piles stand above: trim from the top harder than from below.
        let cut = if round < 4 { 2.0 } else { 3.0 } * sigma.max(1e-3);
        for (k, r) in keep.iter_mut().zip(&res) {
            *k = *r < cut && *r > -2.0 * cut;
        }
    }
    let heights = (0..map.w * map.h)
        .map(|c| {
            if map.count[c] == 0 {
                f32::NAN
            } else {
                let (x, y) = centre(c);
                (map.height(c) - plane[0] - plane[1] * x - plane[2] * y) as f32
            }
        })
        .collect();
    // The same plane in local coordinates: x, y above are from the map's corner.
    let [p0, p1, p2] = plane;
    (heights, [p0 - p1 * map.n0 - p2 * map.e0, p1, p2])
}

/// A frame's id mask: each pixel's label on the mosaic where its registered pose places it.
fn frame_mask(obs: &talus_core::Observation<'_>, at: &Placed, map: &Map, labels: &[u16]) -> Vec<u16> {
    let k = obs.camera();
    let (fw, fh) = (obs.width() as usize, obs.height() as usize);
    let mut out = vec![0u16; fw * fh];
    for v in 0..fh {
        for u in 0..fw {
            // A pixel without depth takes the label where its ray meets the takeoff ground.
            let z = obs.depth().depth_m(v * fw + u).unwrap_or((-at.ned_m[2]) as f32);
            let p = at.world(k.back_project(u as f32, v as f32, z));
            if let Some(c) = map.index(p[0], p[1]) {
                out[v * fw + u] = labels[c];
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn edge(from: usize, to: usize, shift: [f64; 3], sigma_m: f64) -> Edge {
        let w = 1.0 / (sigma_m * sigma_m);
        let info = [[w, 0.0, 0.0], [0.0, w, 0.0], [0.0, 0.0, w]];
        Edge { from, to, fit: Fit { shift, info, residual_m: 0.05, overlap: 100, sigma_z_m: sigma_m } }
    }

    /// A strip of frames, each paired with the next two, the reference at one end: the height
    /// variance grows along the strip (a chain's random walk); pairs whose closures miss by far more
    /// than their own sigma widen it to what the misses show; and the frames share their error.
    #[test]
    fn height_covariance_counts_the_chain_and_the_closures() {
        let n = 9;
        let frames: Vec<usize> = (0..n).collect();
        let dt = |a: usize, b: usize| 5.0 * (a as f64 - b as f64).abs();
        let fit_at = |z: f64| {
            Some(Fit { shift: [0.0, 0.0, z], info: [[0.0; 3]; 3], residual_m: 0.05, overlap: 100, sigma_z_m: 0.001 })
        };
        let var = |misses: bool| {
            let mut edges = Vec::new();
            for i in 0..n {
                for j in [i + 1, i + 2].into_iter().filter(|&j| j < n) {
                    // Closures that miss by +-3 cm, alternating, against a 1 mm sigma each.
                    let miss = if misses && (i + j) % 2 == 0 {
                        0.03
                    } else if misses {
                        -0.03
                    } else {
                        0.0
                    };
                    edges.push(edge(i, j, [0.0, 0.0, miss], 0.001));
                }
            }
            let fits: Vec<Option<Fit>> = (0..n).map(|_| fit_at(0.0)).collect();
            let agreeing: Vec<&Edge> = edges.iter().collect();
            height_covariance(&frames, Some(0), &agreeing, &fits, dt, n)
        };
        let quiet = var(false);
        let noisy = var(true);
        let sd = |c: &[f64], i: usize| c[i * n + i].sqrt();
        assert!(sd(&quiet, 0) < 1e-3 && sd(&noisy, 0) < 1e-3, "the reference is held");
        for i in 2..n {
            assert!(sd(&noisy, i) > sd(&noisy, i - 1), "frame {i}: {} after {}", sd(&noisy, i), sd(&noisy, i - 1));
        }
        // Eight frames out, through pairs missing by 3 cm: centimetres, not the pairs' millimetre.
        assert!(sd(&noisy, n - 1) > 0.02 && sd(&noisy, n - 1) < 0.1, "{}", sd(&noisy, n - 1));
        assert!(sd(&quiet, n - 1) < 0.005, "{}", sd(&quiet, n - 1));
        // Neighbours along the strip share most of their error.
        let corr = noisy[(n - 1) * n + n - 2] / (sd(&noisy, n - 1) * sd(&noisy, n - 2));
        assert!(corr > 0.8, "correlation {corr}");
    }

    /// Five frames whose true corrections drift away from the reference: the pairs measure their
    /// differences, one pair is misregistered by 2 m. The adjustment recovers every correction, the
    /// bad pair weighted down rather than bending the solution.
    #[test]
    fn the_adjustment_recovers_the_drift_past_a_misregistered_pair() {
        let truth = [[0.0, 0.0, 0.0], [0.1, 0.05, 0.0], [0.25, 0.1, 0.02], [0.4, 0.2, 0.02], [0.5, 0.35, 0.03]];
        let frames: Vec<usize> = (0..5).collect();
        let mut edges = Vec::new();
        for i in 0..5 {
            for j in i + 1..5 {
                let d = [0, 1, 2].map(|x| truth[j][x] - truth[i][x]);
                edges.push(edge(i, j, d, 0.05));
            }
        }
        edges.push(edge(1, 3, [2.3, 0.15, 0.0], 0.05));
        let dt = |a: usize, b: usize| 4.0 * (a as f64 - b as f64).abs();
        let (shifts, weights) = robust_adjust(&frames, Some(0), &edges, dt, 5);
        for (i, t) in truth.iter().enumerate() {
            let err = (shifts[i][0] - t[0]).hypot(shifts[i][1] - t[1]);
            assert!(err < 0.03, "frame {i}: {:?} against {t:?}", shifts[i]);
        }
        assert!(*weights.last().unwrap() < 0.01, "the bad pair kept weight {:?}", weights.last());
    }

    /// A pair that says nothing along one axis (a flank's contour) leaves that axis to the drift's
    /// prior: the frame stays with its neighbour in time instead of sliding.
    #[test]
    fn a_flank_leaves_its_contour_to_the_drift() {
        let frames = vec![0, 1];
        // Pinned across (north), free along (east): information 1e4 and 1e-6.
        let info = [[1e4, 0.0, 0.0], [0.0, 1e-6, 0.0], [0.0, 0.0, 1e4]];
        let e = Edge {
            from: 0,
            to: 1,
            fit: Fit { shift: [0.2, 3.0, 0.0], info, residual_m: 0.05, overlap: 80, sigma_z_m: 0.01 },
        };
        let s = adjust(&frames, Some(0), &[e], &[1.0], |_, _| 4.0).unwrap();
        assert!((s[1][0] - 0.2).abs() < 0.01, "{:?}", s[1]);
        assert!(s[1][1].abs() < 0.01, "slid along the contour: {:?}", s[1]);
    }
}
