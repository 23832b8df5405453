//! One depth frame -> what guidance needs: each heap's centroid on the ground as an offset from the
//! vehicle in the level heading frame (from the camera's own 3-D points, so no GPS and no scale
//! guess), its place in the local frame, whether it lies wholly inside the image, and the camera's
//! height above the ground plane. The instance mask is kept for the measurement.

use super::vehicle::LocalPosition;
use anyhow::Result;
use talus_core::{Intrinsics, StereoNoise};
use talus_data::Micros;
use talus_data::geometry::{cam_to_heading, heading_to_ned};
use talus_measure::pipeline::{self, Depth, FrameRef};
use talus_measure::segment::{self, SegmentConfig};

/// A heap seen in one frame.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SeenHeap {
    /// Its id in this frame's mask.
    pub mask_id: u16,
    /// Vehicle -> heap centroid on the ground, heading frame (forward, right), metres.
    pub offset_m: [f64; 2],
    /// The centroid in local NED (north, east), when the FC's position was known.
    pub ned_m: Option<[f64; 2]>,
    /// Footprint on the ground, m^2 (pixel count times each pixel's ground footprint).
    pub footprint_m2: f64,
    /// No mask pixel within the border margin: the whole heap is in view.
    pub in_view: bool,
    /// Its highest point seen above the ground plane, m.
    pub top_m: f64,
    /// The box of its ground footprint in local NED (south-west and north-east corners), when the
    /// FC's position was known: how far a pile larger than the view reaches, so far.
    pub extent_ned_m: Option<[[f64; 2]; 2]>,
}

/// What one frame says.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Perception {
    pub at: Micros,
    pub heaps: Vec<SeenHeap>,
    /// Camera height above the fitted ground plane, metres.
    pub height_m: Option<f64>,
    /// The highest surface anywhere in the view (heaps, machines, anything ahead or below), metres above
    /// the ground plane: what the hold height must clear.
    pub top_m: Option<f64>,
    /// Distance from the camera down to the surface straight below (the middle of the image), along
    /// the ground's normal, metres: what a downward rangefinder should read.
    pub below_m: Option<f64>,
    /// The 1-sigma of `below_m` (from the spread of the pixels it is the median of), metres.
    pub below_sigma_m: f64,
    /// The view's extent on the ground plane along the heading (forward) and across it (right),
    /// metres: the footprint a coverage pattern spaces its lines and frames by.
    pub view_m: Option<[f64; 2]>,
    /// The box in local NED of the surface standing clearly above the ground plane (half a metre and
    /// three block sigmas), when it reaches the image border: a pile larger than the view goes on
    /// there. Heights, not the segmenter's masks, whose toes bleed into noisy ground at range.
    pub raised_ned_m: Option<[[f64; 2]; 2]>,
    /// What the view shows of the yard, block by block (over a level plane only): each block's foot
    /// in local NED and whether it stands raised with the pile (the raised region's blocks) or is
    /// ground (clearly below the raised threshold). Blocks raised apart from the pile, or between
    /// the two, are not in it. A pattern maps the pile's footprint from these.
    pub footprint: Vec<SurfaceFoot>,
}

/// One block of a view on the ground: where it stands in local NED, and whether it is the pile's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceFoot {
    pub ned_m: [f64; 2],
    pub raised: bool,
}

/// Segmenter thresholds for survey heights (metres of noise per pixel): what the test bed's
/// centimetre settings would call heaps is noise from 6 m up.
pub fn flight_segment_config() -> SegmentConfig {
    SegmentConfig {
        smooth_px: 3,
        min_height_m: 0.10,
        prominence_m: 0.30,
        min_pixels: 150,
        min_peak_m: 0.30,
        dilate_m: 0.12,
        toe_slope: 1.0,
        noise_from_lower_quartile: false,
    }
}

/// Pixels from the border a heap must keep to count as wholly in view.
pub const EDGE_MARGIN_PX: usize = 3;

/// Where a frame's heaps come from.
pub enum Heaps<'a> {
    /// The weight-free segmenter: heaps rising above the fitted ground.
    Segment(&'a SegmentConfig),
    /// A detector's instances as an id mask (0 = ground); the ground is fitted outside them.
    Detected(&'a [u16]),
}

/// Perceives one frame taken at `at` with the vehicle at `attitude` (roll, pitch, yaw) and
/// `position` (if known). Returns the perception and the instance mask (None: no ground in view).
pub fn perceive(
    k: Intrinsics,
    depth_m: &[f32],
    noise: &StereoNoise,
    heaps: Heaps<'_>,
    at: Micros,
    attitude: [f32; 3],
    position: Option<LocalPosition>,
) -> Result<(Perception, Option<Vec<u16>>)> {
    let empty = vec![0u16; depth_m.len()];
    let f = FrameRef { depth: Depth::F32(depth_m), mask: &empty };
    let obs = pipeline::observation(k, &f)?;
    let level_plane = position.and_then(|p| level_ground(attitude, p));
    let found = match heaps {
        Heaps::Segment(seg) => segment::segment_with_ground(&obs, noise, seg).map(|(mask, g)| {
            // Over a pile larger than the view the frame's own plane fit can land on the pile's
            // flank: tilted from the level the attitude gives, and nearer than the ground. Then the
            // level ground at the FC's altitude is the ground (a yard is near level; the local
            // frame's origin is the takeoff ground), and the far-range segmenter finds the heaps
            // over it.
            match level_plane {
                Some(level) if !agrees(&g.plane, &level, attitude) => {
                    let given = talus_core::GroundFit::fixed(level, talus_core::GroundMode::Given, 0.05);
                    (segment::yard::segment(&obs, &given, seg).ids, given)
                }
                _ => (mask, g),
            }
        }),
        Heaps::Detected(ids) if ids.len() == depth_m.len() => {
            segment::ground_outside(&obs, ids, noise).map(|g| (ids.to_vec(), g))
        }
        Heaps::Detected(_) => None,
    };
    let Some((mask, g)) = found else {
        return Ok((
            Perception {
                at,
                heaps: Vec::new(),
                height_m: None,
                top_m: None,
                below_m: None,
                below_sigma_m: 0.0,
                view_m: None,
                raised_ned_m: None,
                footprint: Vec::new(),
            },
            None,
        ));
    };
    let (w, h) = (k.width() as usize, k.height() as usize);
    let n_ids = mask.iter().copied().max().unwrap_or(0) as usize;
    // Per id: sum of 3-D points, count, footprint, touches the border.
    let mut acc = vec![([0.0f64; 3], 0usize, 0.0f64, false); n_ids + 1];
    // Per id: the box of its ground points in the camera's x and y.
    let mut boxes = vec![[f64::MAX, f64::MAX, f64::MIN, f64::MIN]; n_ids + 1];
    let plane = g.plane;
    for v in 0..h {
        for u in 0..w {
            let id = mask[v * w + u] as usize;
            if id == 0 {
                continue;
            }
            let a = &mut acc[id];
            if u < EDGE_MARGIN_PX || v < EDGE_MARGIN_PX || u + EDGE_MARGIN_PX >= w || v + EDGE_MARGIN_PX >= h {
                a.3 = true;
            }
            // The ground point under this pixel's ray: footprint and centroid do not depend on
            // whether the heap surface there had depth.
            if let Some(p) = plane.intersect(&k, u as f32, v as f32) {
                let p = [f64::from(p[0]), f64::from(p[1]), f64::from(p[2])];
                let b = &mut boxes[id];
                *b = [b[0].min(p[0]), b[1].min(p[1]), b[2].max(p[0]), b[3].max(p[1])];
                a.0 = [a.0[0] + p[0], a.0[1] + p[1], a.0[2] + p[2]];
                a.1 += 1;
                // A pixel's area on the plane: solid angle times distance squared over the
                // incidence cosine, which reduces to z^2 / (fx fy (n . r)) for the ray r = (x, y, 1).
                let r = k.ray(u as f32, v as f32);
                let n = plane.normal();
                let rn = f64::from(n[0] * r[0] + n[1] * r[1] + n[2] * r[2]).max(1e-3);
                a.2 += p[2] * p[2] / (f64::from(k.fx()) * f64::from(k.fy()) * rn);
            }
        }
    }
    let surface = surface_view(k, depth_m, &plane, level_plane, &mask, n_ids, noise);
    let level = is_level(&plane, attitude);
    let (roll, pitch, yaw) = (f64::from(attitude[0]), f64::from(attitude[1]), f64::from(attitude[2]));
    // A camera-frame point on the ground, in the level heading frame, then local NED.
    let to_ned = |c: [f64; 3]| {
        position.map(|p| {
            let hd = cam_to_heading(c, roll, pitch);
            let d = heading_to_ned([hd[0], hd[1]], yaw);
            [f64::from(p.ned_m[0]) + d[0], f64::from(p.ned_m[1]) + d[1]]
        })
    };
    // A box of ground points (camera x and y, min then max) in local NED: its corners lie on the
    // plane, z from the plane's depth along their rays.
    let ned_box = |b: [f64; 4]| -> Option<[[f64; 2]; 2]> {
        let n = plane.normal().map(f64::from);
        let ground_at = |x: f64, y: f64| [x, y, (f64::from(plane.distance_m()) - n[0] * x - n[1] * y) / n[2].max(1e-3)];
        let corners = [(b[0], b[1]), (b[2], b[1]), (b[0], b[3]), (b[2], b[3])].map(|(x, y)| to_ned(ground_at(x, y)));
        corners.iter().try_fold([[f64::MAX; 2], [f64::MIN; 2]], |[lo, hi], c| {
            c.map(|c| [[lo[0].min(c[0]), lo[1].min(c[1])], [hi[0].max(c[0]), hi[1].max(c[1])]])
        })
    };
    let footprint: Vec<SurfaceFoot> = {
        let n = plane.normal().map(f64::from);
        let ground_at = |x: f64, y: f64| [x, y, (f64::from(plane.distance_m()) - n[0] * x - n[1] * y) / n[2].max(1e-3)];
        surface
            .feet
            .iter()
            .filter_map(|f| {
                to_ned(ground_at(f.xy_m[0], f.xy_m[1])).map(|ned_m| SurfaceFoot { ned_m, raised: f.raised })
            })
            .collect()
    };
    let heaps = acc
        .iter()
        .enumerate()
        .skip(1)
        .filter(|(_, a)| a.1 > 0)
        // A mask region whose blocks do not rise off the ground is not a heap to fly to: over a
        // pile cut by the view, the ground fit tilts and the segmenter marks bare ground beside the
        // flank, or a sliver of skirt no block of which is the region's. Guidance would centre on it.
        .filter(|(id, _)| surface.heap_top_m.get(*id).is_some_and(|t| *t >= surface.ground_below_m))
        .filter(|(id, _)| surface.heap_above_level.as_ref().is_none_or(|a| a[*id]))
        .map(|(id, a)| {
            let c = [a.0[0] / a.1 as f64, a.0[1] / a.1 as f64, a.0[2] / a.1 as f64];
            let hd = cam_to_heading(c, roll, pitch);
            let ned_m = to_ned(c);
            SeenHeap {
                mask_id: id as u16,
                offset_m: [hd[0], hd[1]],
                ned_m,
                footprint_m2: a.2,
                in_view: !a.3,
                top_m: surface.heap_top_m.get(id).copied().unwrap_or(0.0),
                extent_ned_m: ned_box(boxes[id]),
            }
        })
        .collect();
    // The view's footprint: the image corners on the ground plane, in the heading frame.
    let view_m = {
        let (wf, hf) = (w as f32, h as f32);
        let hd: Vec<[f64; 3]> = [(0.0, 0.0), (wf, 0.0), (0.0, hf), (wf, hf)]
            .iter()
            .filter_map(|&(u, v)| plane.intersect(&k, u, v))
            .map(|p| cam_to_heading([f64::from(p[0]), f64::from(p[1]), f64::from(p[2])], roll, pitch))
            .collect();
        let span = |a: usize| {
            hd.iter().map(|p| p[a]).fold(f64::MIN, f64::max) - hd.iter().map(|p| p[a]).fold(f64::MAX, f64::min)
        };
        (hd.len() == 4).then(|| [span(0), span(1)])
    };
    let p = Perception {
        at,
        heaps,
        height_m: Some(f64::from(plane.distance_m())),
        top_m: surface.top_m,
        below_m: surface.below_m,
        below_sigma_m: surface.below_sigma_m,
        view_m,
        // Only over a level plane: a view filled by a flank fits the flank as its ground.
        raised_ned_m: surface.raised.as_ref().filter(|r| r.at_border && level).and_then(|r| ned_box(r.box_xy_m)),
        footprint: if level { footprint } else { Vec::new() },
    };
    Ok((p, Some(mask)))
}

/// The level plane at the FC's altitude in the camera frame (normal along gravity, from the attitude;
/// distance the height above the local frame's origin), when that height is sensible.
fn level_ground(attitude: [f32; 3], p: LocalPosition) -> Option<talus_core::Plane> {
    let alt = -f64::from(p.ned_m[2]);
    if alt < 1.0 {
        return None;
    }
    let r = talus_data::geometry::rot_nb(f64::from(attitude[0]), f64::from(attitude[1]), 0.0);
    // Down in the camera frame: the transpose of body -> level, applied to (0, 0, 1), into the camera.
    let down_body = [r[2][0], r[2][1], r[2][2]];
    let n = talus_data::geometry::body_to_cam(down_body);
    talus_core::Plane::new([n[0] as f32, n[1] as f32, n[2] as f32], alt as f32)
}

/// The frame's fitted plane can be the yard's: within 10 degrees of level (a yard's slope, and the
/// attitude's error for a frame placed with a late or lost ATTITUDE while the copter tilts to
/// accelerate), or, tilted, still about as far below as the FC's altitude (a level fit seen through a
/// wrong attitude). A flank fitted as ground is both tilted and much nearer than the ground.
fn agrees(fit: &talus_core::Plane, level: &talus_core::Plane, attitude: [f32; 3]) -> bool {
    let (d, l) = (f64::from(fit.distance_m()), f64::from(level.distance_m()));
    is_level(fit, attitude) || (d - l).abs() < 0.5 + 0.05 * l
}

/// The plane lies within `MAX_TILT_DEG` of the level the attitude gives.
fn is_level(plane: &talus_core::Plane, attitude: [f32; 3]) -> bool {
    let n = plane.normal().map(f64::from);
    let down = cam_to_heading(n, f64::from(attitude[0]), f64::from(attitude[1]));
    down[2].abs() > MAX_TILT_DEG.to_radians().cos()
}

/// A fitted ground plane tilted further than this from level is not the yard, degrees.
const MAX_TILT_DEG: f64 = 10.0;

/// A heap to fly to has a block standing this many of its noise sigmas (at the block's own range)
/// above the level ground at the FC's altitude, besides half the raised threshold. Judged only
/// against the frame's fitted plane, the far edges of views over a pile's flank were heaps: the
/// flank tilts the fit 3-12 degrees, and bare ground 15-25 m away rose a metre above it (the SITL's
/// `big-pile`: 113 of 503 sightings off the pile, the one flown to after the mosaic 56 m2, 1 m
/// tall; above the level ground those stood 0.14 m at the median, and the highest, 0.87 m, lay
/// 18.8 m from the pile's centre; the noise model gives a block 0.18 m at 20 m range). The maximum
/// of a frame's thousand-odd blocks of noise alone is about 3.5 sigma.
const LEVEL_SIGMAS: f64 = 5.0;

/// Pixels a side of the blocks whose mean height is the surface's: single pixels are too noisy at
/// survey range (a block of 8x8 cuts white noise eightfold).
const BLOCK_PX: usize = 8;

/// The surface against the ground plane: its highest block anywhere and per heap id, and the distance
/// to the surface straight below.
struct SurfaceView {
    top_m: Option<f64>,
    raised: Option<Raised>,
    /// The raised region's blocks and the ground's, their feet in the camera's x and y.
    feet: Vec<BlockFoot>,
    heap_top_m: Vec<f64>,
    /// Per heap id, when the FC's altitude gives the level ground: whether any of its blocks stands
    /// clearly above that ground (see `LEVEL_SIGMAS`).
    heap_above_level: Option<Vec<bool>>,
    /// Below this a block counts as ground (half the raised threshold): no heap's top is that low.
    ground_below_m: f64,
    below_m: Option<f64>,
    below_sigma_m: f64,
}

/// The blocks standing clearly above the ground plane: the box of their ground points (camera x and y,
/// min then max) and whether any lies at the image border.
#[derive(Debug, Clone)]
struct Raised {
    box_xy_m: [f64; 4],
    at_border: bool,
    /// Its blocks, as indices into the block lattice.
    blocks: Vec<usize>,
}

/// A block's foot on the ground plane (camera x and y) and whether it is the raised region's.
#[derive(Debug, Clone, Copy)]
struct BlockFoot {
    xy_m: [f64; 2],
    raised: bool,
}

fn surface_view(
    k: Intrinsics,
    depth_m: &[f32],
    plane: &talus_core::Plane,
    level: Option<talus_core::Plane>,
    mask: &[u16],
    n_ids: usize,
    noise: &StereoNoise,
) -> SurfaceView {
    let (w, h) = (k.width() as usize, k.height() as usize);
    let n = plane.normal().map(f64::from);
    let d0 = f64::from(plane.distance_m());
    // Along a plane's normal `n`, camera -> point: the pixel's depth below the camera.
    let along = |n: [f64; 3], u: usize, v: usize| -> Option<f64> {
        let z = f64::from(*depth_m.get(v * w + u)?);
        if !(z > 0.0 && z.is_finite()) {
            return None;
        }
        let r = k.ray(u as f32, v as f32).map(f64::from);
        Some(z * (n[0] * r[0] + n[1] * r[1] + n[2] * r[2]))
    };
    let down = |u: usize, v: usize| along(n, u, v);
    let mut top: Option<f64> = None;
    let mut heap_top = vec![0.0f64; n_ids + 1];
    let mut heap_above_level = level.map(|_| vec![false; n_ids + 1]);
    // A block's mean height over its pixels' noise at the range `z_m`: as many independent samples as
    // correlated patches fit in it.
    let patch_px = f64::from(noise.correlated_px.max(1.0)).min(BLOCK_PX as f64);
    let block_sigma_at = |z_m: f64| f64::from(noise.sigma_z_m(z_m as f32, k.focal_px())) * patch_px / BLOCK_PX as f64;
    // A pixel's height above the level ground, from its depth.
    let level_n = level.map(|l| (l.normal().map(f64::from), f64::from(l.distance_m())));
    let above_level = |u: usize, v: usize| -> Option<f64> {
        let (n, d) = level_n?;
        Some(d - along(n, u, v)?)
    };
    let mut ids = vec![0usize; n_ids + 1];
    // Per block (row-major over the block lattice): its ground foot and height, when raised; and
    // the feet of the blocks clearly not raised.
    let (bw, bh) = (w / BLOCK_PX, h / BLOCK_PX);
    let mut raised_blocks: Vec<Option<(f64, f64, f64)>> = vec![None; bw * bh];
    let mut ground_feet: Vec<BlockFoot> = Vec::new();
    // A block's mean height over its pixels' noise at the ground's range.
    let block_sigma_m = f64::from(noise.sigma_z_m(plane.distance_m(), k.focal_px())) / BLOCK_PX as f64;
    let raised_m = (3.0 * block_sigma_m).max(0.5);
    for bv in (0..h.saturating_sub(BLOCK_PX - 1)).step_by(BLOCK_PX) {
        for bu in (0..w.saturating_sub(BLOCK_PX - 1)).step_by(BLOCK_PX) {
            let (mut sum, mut level_sum, mut z_sum, mut count) = (0.0, 0.0, 0.0, 0usize);
            ids.iter_mut().for_each(|c| *c = 0);
            for v in bv..bv + BLOCK_PX {
                for u in bu..bu + BLOCK_PX {
                    if let Some(dn) = down(u, v) {
                        sum += d0 - dn;
                        level_sum += above_level(u, v).unwrap_or(0.0);
                        z_sum += f64::from(depth_m[v * w + u]);
                        count += 1;
                        ids[usize::from(mask[v * w + u]).min(n_ids)] += 1;
                    }
                }
            }
            if count < BLOCK_PX * BLOCK_PX / 4 {
                continue;
            }
            let height = sum / count as f64;
            top = Some(top.map_or(height, |t: f64| t.max(height)));
            let r = k.ray((bu + BLOCK_PX / 2) as f32, (bv + BLOCK_PX / 2) as f32).map(f64::from);
            let nr = n[0] * r[0] + n[1] * r[1] + n[2] * r[2];
            if nr > 1e-3 && (height > raised_m || height < raised_m / 2.0) {
                // The foot of the block's surface point on the plane, not where its ray meets the
                // plane: a high point seen off-nadir has its ray meet the ground far beyond it.
                let t = (d0 - height) / nr;
                let (x, y) = (r[0] * t + n[0] * height, r[1] * t + n[1] * height);
                if height < raised_m / 2.0 {
                    ground_feet.push(BlockFoot { xy_m: [x, y], raised: false });
                } else if let Some(b) = raised_blocks.get_mut((bv / BLOCK_PX) * bw + bu / BLOCK_PX) {
                    *b = Some((x, y, height));
                }
            }
            if let Some((id, _)) =
                ids.iter().enumerate().skip(1).max_by_key(|(_, c)| **c).filter(|(_, c)| **c * 2 >= count)
            {
                heap_top[id] = heap_top[id].max(height);
                if let Some(t) = heap_above_level.as_mut() {
                    let (above_m, n) = (level_sum / count as f64, count as f64);
                    t[id] |= above_m >= raised_m / 2.0 && above_m >= LEVEL_SIGMAS * block_sigma_at(z_sum / n);
                }
            }
        }
    }
    let raised = raised_region(&raised_blocks, bw, bh);
    let mut feet = ground_feet;
    if let Some(r) = &raised {
        feet.extend(
            r.blocks.iter().filter_map(|&i| raised_blocks[i]).map(|(x, y, _)| BlockFoot { xy_m: [x, y], raised: true }),
        );
    }
    // Straight below: the middle tenth of the image, median distance.
    let mut centre: Vec<f64> = (h * 9 / 20..h * 11 / 20)
        .flat_map(|v| (w * 9 / 20..w * 11 / 20).map(move |u| (u, v)))
        .filter_map(|(u, v)| down(u, v))
        .collect();
    centre.sort_by(f64::total_cmp);
    let below_m = (centre.len() >= 4).then(|| centre[centre.len() / 2]);
    // A median's sigma from the spread: 1.48 MAD per sample, over the square root of the count.
    let below_sigma_m = below_m.map_or(0.0, |m| {
        let mut dev: Vec<f64> = centre.iter().map(|d| (d - m).abs()).collect();
        dev.sort_by(f64::total_cmp);
        1.25 * 1.48 * dev[dev.len() / 2] / (centre.len() as f64).sqrt()
    });
    SurfaceView {
        top_m: top.map(|t| t.max(0.0)),
        raised,
        feet,
        heap_top_m: heap_top,
        heap_above_level,
        ground_below_m: raised_m / 2.0,
        below_m,
        below_sigma_m,
    }
}

/// The raised region: the blocks connected (side by side) to the highest raised block, their feet's
/// box and whether any lies at the image border. Only connected: a ground plane fitted a little
/// tilted lifts a wedge of the yard at the far side of the view above the threshold, and a box of
/// every raised block would stretch the pile over it.
fn raised_region(blocks: &[Option<(f64, f64, f64)>], bw: usize, bh: usize) -> Option<Raised> {
    let start = (0..blocks.len()).filter(|&i| blocks[i].is_some()).max_by(|&a, &b| {
        let (ha, hb) = (blocks[a].map_or(0.0, |q| q.2), blocks[b].map_or(0.0, |q| q.2));
        ha.total_cmp(&hb)
    })?;
    let mut seen = vec![false; blocks.len()];
    let mut stack = vec![start];
    seen[start] = true;
    let mut out: Option<Raised> = None;
    while let Some(i) = stack.pop() {
        let Some((x, y, _)) = blocks[i] else { continue };
        let (bv, bu) = (i / bw, i % bw);
        let border = bu == 0 || bv == 0 || bu + 1 >= bw || bv + 1 >= bh;
        let r = out.get_or_insert(Raised { box_xy_m: [x, y, x, y], at_border: false, blocks: Vec::new() });
        let b = &mut r.box_xy_m;
        *b = [b[0].min(x), b[1].min(y), b[2].max(x), b[3].max(y)];
        r.at_border |= border;
        r.blocks.push(i);
        let near = [
            (bv > 0).then(|| i - bw),
            (bv + 1 < bh).then(|| i + bw),
            (bu > 0).then(|| i - 1),
            (bu + 1 < bw).then(|| i + 1),
        ];
        for j in near.into_iter().flatten() {
            if !seen[j] && blocks[j].is_some() {
                seen[j] = true;
                stack.push(j);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two raised patches on a 6 x 4 block lattice: the pile (highest, at the border) and a wedge
    /// of yard lifted by a tilted ground fit, not touching it. Only the pile's blocks make the box.
    #[test]
    fn the_raised_region_is_the_pile_not_every_raised_block() {
        let (bw, bh) = (6, 4);
        let mut blocks = vec![None; bw * bh];
        for (i, j, h) in [(0, 0, 2.0), (0, 1, 3.0), (1, 0, 2.5), (1, 1, 4.0)] {
            blocks[i * bw + j] = Some((j as f64, i as f64, h));
        }
        for (i, j) in [(3, 4), (3, 5), (2, 5)] {
            blocks[i * bw + j] = Some((10.0 + j as f64, 10.0 + i as f64, 0.6));
        }
        let r = raised_region(&blocks, bw, bh).unwrap();
        assert_eq!(r.box_xy_m, [0.0, 0.0, 1.0, 1.0]);
        assert!(r.at_border);
        assert_eq!(r.blocks.len(), 4, "the wedge's blocks are not the pile's");
        assert!(raised_region(&vec![None; bw * bh], bw, bh).is_none());
    }
}
