//! Fixed-point ground grid: heap points projected into the ground frame, binned on square cells.
//!
//! Heights are signed integer micrometres and every sum is an integer, so the same frames give the same
//! bits on x86-64, aarch64 and Cortex-M. Signed heights matter: clamping noisy ground at zero would add
//! 0.4 sigma per cell over the whole footprint. Points are binned in the ground frame, so each pixel's
//! footprint (which varies with depth and tilt) is accounted for by where it lands, not by one global scale.
//!
//! [`GridPlan::new`] sizes the grid before any work; [`HeapGrid::new`] checks the caller's cell slice;
//! after that [`HeapGrid::accumulate`] and [`HeapGrid::finish`] cannot fail.
#![deny(clippy::arithmetic_side_effects)]

use crate::camera::Intrinsics;
use crate::frame::{Observation, PixelRect};
use crate::ground::{GroundFit, Plane};
use crate::math;

/// How the samples falling in one cell become its height.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Aggregate {
    /// Mean of the samples (unbiased under noise; the default).
    #[default]
    Mean,
    /// Lowest sample.
    Min,
    /// Highest sample.
    Max,
}

/// What a measured object is: material standing above the base plane, or a hole dug or washed out below it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[cfg_attr(feature = "serde", derive(serde::Serialize, serde::Deserialize), serde(rename_all = "lowercase"))]
pub enum ObjectKind {
    /// A heap: volume above the base plane (fill).
    #[default]
    Heap,
    /// A pit: volume below the base plane (cut). Heights are measured downwards, so every step of the
    /// measurement (region, gaps, infill, totals) treats the pit as a heap of depth; see `infill` for
    /// what its unseen floor is filled with.
    Pit,
}

impl core::fmt::Display for ObjectKind {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.pad(self.name())
    }
}

impl ObjectKind {
    /// `heap` or `pit`, for reports.
    pub fn name(self) -> &'static str {
        match self {
            ObjectKind::Heap => "heap",
            ObjectKind::Pit => "pit",
        }
    }

    /// The kind a report names (`heap`, `pit`).
    #[allow(clippy::should_implement_trait)]
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "heap" => Some(ObjectKind::Heap),
            "pit" => Some(ObjectKind::Pit),
            _ => None,
        }
    }
}

/// Grid geometry and heap-region settings.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct GridConfig {
    /// Cell side, metres; `None` derives it from the ground sample distance.
    pub cell_m: Option<f32>,
    /// Derived cell side in ground sample distances (2 puts about four pixels in a cell at nadir).
    pub cells_per_gsd: f32,
    /// Per-cell height rule.
    pub aggregate: Aggregate,
    /// The heap region extends this far beyond its mask into measured ground, metres: a mask that
    /// stops short of the toe loses no volume, and the extra ring adds only zero-mean noise.
    pub toe_margin_m: f32,
    /// The grid extends beyond the heap's measured extent by this fraction of its size on every side
    /// (room for the repose infill of flanks the camera could not see).
    pub margin_fraction: f32,
    /// Scan pixels this fraction of the heap's size beyond the toe ring as well: the ground a base
    /// surface other than the plane is fitted to (see `crate::base`). 0 scans the toe ring only.
    pub ring_scan_fraction: f32,
    /// With a ring scanned, reach this much further, metres: depth noise moves a sample along its ray,
    /// sideways by its depth error times the ray's slope, so a cell near the window's edge keeps the
    /// samples pushed in from inside but loses those that would come from beyond it (the far, low
    /// ones land outside, the near, high ones from outside never enter): its mean sinks, and a base
    /// fitted to such cells sits low under the heap. Several of that spread keeps the ring clear of it.
    pub ring_scan_noise_m: f32,
    /// Refuse plans above this many cells.
    pub max_cells: u32,
    /// Heap or pit.
    pub kind: ObjectKind,
}

impl Default for GridConfig {
    fn default() -> Self {
        Self {
            cell_m: None,
            cells_per_gsd: 3.0,
            aggregate: Aggregate::Mean,
            toe_margin_m: 0.03,
            margin_fraction: 0.1,
            ring_scan_fraction: 0.0,
            ring_scan_noise_m: 0.0,
            max_cells: 16_000_000,
            kind: ObjectKind::Heap,
        }
    }
}

/// Why a grid could not be planned or set up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum PlanError {
    /// The mask has no pixel of this heap.
    NoHeapPixels,
    /// The grid would need more cells than allowed (ask for a larger cell).
    TooManyCells {
        /// Cells the plan needs.
        needed: u32,
    },
    /// The caller's cell slice is too short.
    BufferTooSmall {
        /// Cells the plan needs.
        needed: u32,
    },
    /// The configured cell size or margins are not finite and positive.
    BadConfig,
}

impl core::fmt::Display for PlanError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            PlanError::NoHeapPixels => f.write_str("the mask has no pixel of this object"),
            PlanError::TooManyCells { needed } => {
                write!(f, "the grid would need {needed} cells; ask for a larger cell (--grid-mm)")
            }
            PlanError::BufferTooSmall { needed } => {
                write!(f, "the cell buffer is shorter than the {needed} cells needed")
            }
            PlanError::BadConfig => f.write_str("the cell size or margins are not positive numbers"),
        }
    }
}

impl core::error::Error for PlanError {}

pub(crate) const F_HEAP: u8 = 1;
pub(crate) const F_FOREIGN: u8 = 2;
pub(crate) const F_HOLE: u8 = 4;
pub(crate) const F_REGION: u8 = 8;
pub(crate) const F_FILLED: u8 = 16;
pub(crate) const F_GAP: u8 = 32;

const MEAN: u8 = 0;
const MIN: u8 = 1;
const MAX: u8 = 2;

const COUNT_BITS: u32 = 26;
const COUNT_MASK: u32 = (1 << COUNT_BITS) - 1;

/// One grid cell, 16 bytes. Contents are private; `Cell::default()` is empty.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Cell {
    /// Sum (mean mode) or extreme (min / max mode) of heights, micrometres; the cell height after finish.
    pub(crate) acc_um: i64,
    /// Sample count (low 26 bits) and flags (high 6 bits).
    meta: u32,
    /// While accumulating (mean mode): the sum of sample weights. Later: scratch for the distance and
    /// infill passes.
    pub(crate) aux: i32,
}

impl Cell {
    /// Height samples that landed here. A cell stops taking samples at 2^26 - 1 (its mean is then the
    /// mean of those).
    #[inline]
    pub(crate) fn samples(&self) -> u32 {
        self.meta & COUNT_MASK
    }
    #[inline]
    pub(crate) fn has(&self, flag: u8) -> bool {
        (self.meta >> COUNT_BITS) & u32::from(flag) != 0
    }
    #[inline]
    pub(crate) fn set(&mut self, flag: u8) {
        self.meta |= u32::from(flag) << COUNT_BITS;
    }
    /// Forgets the cell's samples (its flags stay): it becomes unseen.
    pub(crate) fn clear_samples(&mut self) {
        self.meta &= !COUNT_MASK;
        self.acc_um = 0;
        self.aux = 0;
    }

    /// Counts `n` more samples; false (and nothing counted) when they do not fit.
    #[inline]
    pub(crate) fn count_samples(&mut self, n: u32) -> bool {
        if n > COUNT_MASK.saturating_sub(self.samples()) {
            return false;
        }
        // samples() + n <= COUNT_MASK, so the sum stays inside the count bits.
        self.meta = self.meta.wrapping_add(n);
        true
    }
}

/// Grid geometry for one heap, computed from its first frame before any buffer is touched.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct GridPlan {
    /// Cells along the ground frame's first axis.
    pub nx: u32,
    /// Cells along the second axis.
    pub ny: u32,
    /// Cell side, micrometres (an integer, so the cell area is exact).
    pub cell_um: u32,
    /// Ground-frame coordinates of the grid's corner, metres.
    pub origin_m: [f32; 2],
    /// Heap id.
    pub id: u16,
    /// Pixels to scan in the first frame (the heap's box grown by the margin).
    pub window: PixelRect,
    /// The heap's own pixels in the first frame.
    pub bbox: PixelRect,
    /// Heap or pit.
    pub kind: ObjectKind,
    margin_px: u32,
    aggregate: Aggregate,
    toe_cells: u32,
    /// sigma(1/z)^2 of the stereo noise model, 1/m^2 (0: no correction).
    inv_depth_var: f32,
    /// Grown by [`GridPlan::covering`]: cells beyond the first frame's view are seen by other frames.
    mosaic: bool,
}

/// Ground-frame coordinates of a camera-frame point: (along e1, along e2, height), metres.
#[inline]
fn to_ground(plane: &Plane, axes: &([f32; 3], [f32; 3]), p: [f32; 3]) -> (f32, f32, f32) {
    let (e1, e2) = axes;
    (e1[0] * p[0] + e1[1] * p[1] + e1[2] * p[2], e2[0] * p[0] + e2[1] * p[1] + e2[2] * p[2], plane.height_m(p))
}

/// At most `max_cells` cells, and each side below 2^22 cells: the integrator clamps cell indices to
/// 2^22 (exact f32 floors, `math::floor_i32_narrow`), so a clamped index must still lie outside.
fn check_size(nx: u32, ny: u32, max_cells: u32) -> Result<(), PlanError> {
    let needed = u64::from(nx).saturating_mul(u64::from(ny));
    let side_lim = math::NARROW_LIM as u32;
    if needed > u64::from(max_cells) || nx >= side_lim || ny >= side_lim {
        return Err(PlanError::TooManyCells { needed: u32::try_from(needed).unwrap_or(u32::MAX) });
    }
    Ok(())
}

impl GridPlan {
    /// Sizes the grid for heap `id` over `ground` from the heap's pixels in `obs`.
    pub fn new(obs: &Observation<'_>, id: u16, ground: &GroundFit, cfg: &GridConfig) -> Result<Self, PlanError> {
        let bbox = obs.mask().bbox(id).ok_or(PlanError::NoHeapPixels)?;
        Self::for_box(obs, id, bbox, ground, cfg)
    }

    /// [`GridPlan::new`] for a heap whose pixel box (`Mask::bbox`) is already known.
    pub fn for_box(
        obs: &Observation<'_>,
        id: u16,
        bbox: PixelRect,
        ground: &GroundFit,
        cfg: &GridConfig,
    ) -> Result<Self, PlanError> {
        let finite_pos = |x: f32| x.is_finite() && x > 0.0;
        let finite_nonneg = |x: f32| x.is_finite() && x >= 0.0;
        let ok = finite_pos(cfg.cells_per_gsd)
            && finite_nonneg(cfg.toe_margin_m)
            && finite_nonneg(cfg.margin_fraction)
            && finite_nonneg(cfg.ring_scan_fraction)
            && finite_nonneg(cfg.ring_scan_noise_m)
            && cfg.cell_m.is_none_or(finite_pos);
        if !ok {
            return Err(PlanError::BadConfig);
        }
        let k = obs.camera();
        let plane = ground.plane;
        let axes = plane.axes();
        let (mut amin, mut amax, mut bmin, mut bmax) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
        let (mut zsum, mut zn, mut zmin) = (0.0f64, 0u32, f32::MAX);
        // Only the extent and the mean depth are needed here: every fourth row and column is plenty
        // (the margin is many times the three pixels this can miss).
        for v in (bbox.v0..bbox.v1).step_by(4) {
            for u in (bbox.u0..bbox.u1).step_by(4) {
                let i = (v as usize).saturating_mul(obs.width() as usize).saturating_add(u as usize);
                if obs.mask().id(i) != id {
                    continue;
                }
                let p = match obs.depth().depth_m(i) {
                    Some(z) => {
                        zsum += f64::from(z);
                        zn = zn.saturating_add(1);
                        zmin = zmin.min(z);
                        k.back_project(u as f32, v as f32, z)
                    }
                    None => match plane.intersect(k, u as f32, v as f32) {
                        Some(p) => p,
                        None => continue,
                    },
                };
                let (a, b, _) = to_ground(&plane, &axes, p);
                amin = amin.min(a);
                amax = amax.max(a);
                bmin = bmin.min(b);
                bmax = bmax.max(b);
            }
        }
        if !(amax >= amin) || !(bmax >= bmin) {
            return Err(PlanError::NoHeapPixels);
        }
        let z_mean = if zn > 0 { (zsum / f64::from(zn)) as f32 } else { plane.distance_m() };
        if zn == 0 {
            zmin = plane.distance_m();
        }
        let cell_m = match cfg.cell_m {
            Some(c) => c,
            None => cfg.cells_per_gsd * k.gsd_m(z_mean),
        }
        .clamp(1.0e-4, 10.0);
        let cell_um = math::round_i32(cell_m * 1.0e6).max(100) as u32;
        let cell = cell_um as f32 * 1.0e-6;
        let margin = cfg.toe_margin_m + cfg.margin_fraction * (amax - amin).max(bmax - bmin) + 2.0 * cell;
        // The corner sits on the lattice of whole cells from the ground frame's origin, so grids of
        // the same plane share cell boundaries whatever the mask (and fused frames bin alike).
        let ia0 = math::floor_i32((amin - margin) / cell);
        let ib0 = math::floor_i32((bmin - margin) / cell);
        let nx = (math::ceil_i32((amax + margin) / cell).saturating_sub(ia0)).max(1) as u32;
        let ny = (math::ceil_i32((bmax + margin) / cell).saturating_sub(ib0)).max(1) as u32;
        check_size(nx, ny, cfg.max_cells)?;
        // Pixels are scanned out to the toe ring only (the grid's wider margin is room for infill, which
        // grows from the heap's own cells and needs no measured ground there). The ring lies on the
        // ground, so its size in pixels follows the ground's depth, not the peak's.
        let z_ground = plane.distance_m().max(zmin);
        let scan_m = cfg.toe_margin_m
            + 3.0 * cell
            + cfg.ring_scan_fraction * (amax - amin).max(bmax - bmin)
            + if cfg.ring_scan_fraction > 0.0 { cfg.ring_scan_noise_m } else { 0.0 };
        let margin_px = math::ceil_i32(scan_m * k.focal_px() / z_ground.max(1e-3) + 2.0).clamp(0, 1 << 15) as u32;
        let window = bbox.grown(margin_px, margin_px, obs.width(), obs.height());
        let toe_cells = math::ceil_i32(cfg.toe_margin_m / cell).max(0) as u32;
        Ok(Self {
            nx,
            ny,
            cell_um,
            origin_m: [ia0 as f32 * cell, ib0 as f32 * cell],
            id,
            window,
            bbox,
            kind: cfg.kind,
            margin_px,
            aggregate: cfg.aggregate,
            toe_cells,
            inv_depth_var: 0.0,
            mosaic: false,
        })
    }

    /// Corrects each depth for the bias of stereo: depth is f B / d with noise symmetric in the
    /// disparity d, so it reads high by z (sigma_inv z)^2 on average, while the in-frame ground fit (in
    /// inverse depth) is unbiased. Uncorrected, heaps sit that much too low against their ground.
    pub fn with_stereo_debias(mut self, noise: &crate::noise::StereoNoise, focal_px: f32) -> Self {
        let s = noise.sigma_inv_depth(focal_px);
        self.inv_depth_var = if s.is_finite() { s * s } else { 0.0 };
        self
    }

    /// This plan grown to cover the ground-frame rectangle `lo_m`..`hi_m` as well (metres, this plan's
    /// ground axes): a heap larger than its first frame's view, whose other frames are placed by
    /// their offsets (a mosaic). The corner stays on the lattice of whole cells, so the cells already
    /// planned keep their boundaries; at most `max_cells` cells.
    pub fn covering(mut self, lo_m: [f32; 2], hi_m: [f32; 2], max_cells: u32) -> Result<Self, PlanError> {
        let ok = lo_m.iter().chain(hi_m.iter()).all(|x| x.is_finite()) && hi_m[0] >= lo_m[0] && hi_m[1] >= lo_m[1];
        if !ok {
            return Err(PlanError::BadConfig);
        }
        let cell = self.cell_um as f32 * 1.0e-6;
        let (ia0, ib0) = (math::round_i32(self.origin_m[0] / cell), math::round_i32(self.origin_m[1] / cell));
        let (ia1, ib1) = (ia0.saturating_add(self.nx as i32), ib0.saturating_add(self.ny as i32));
        let na0 = ia0.min(math::floor_i32(lo_m[0] / cell));
        let nb0 = ib0.min(math::floor_i32(lo_m[1] / cell));
        let na1 = ia1.max(math::ceil_i32(hi_m[0] / cell));
        let nb1 = ib1.max(math::ceil_i32(hi_m[1] / cell));
        let (nx, ny) = (na1.saturating_sub(na0).max(1) as u32, nb1.saturating_sub(nb0).max(1) as u32);
        check_size(nx, ny, max_cells)?;
        self.nx = nx;
        self.ny = ny;
        self.origin_m = [na0 as f32 * cell, nb0 as f32 * cell];
        self.mosaic = true;
        Ok(self)
    }

    /// Scans this many pixels beyond each frame's heap box (at least what the plan chose): a
    /// mosaic's frames each see part of the heap, and the band its base is fitted to lies beyond the
    /// whole heap, not beyond the part the first frame saw.
    pub fn with_scan_margin_px(mut self, px: u32) -> Self {
        self.margin_px = self.margin_px.max(px.min(1 << 15));
        self
    }

    /// Pixels scanned beyond each frame's heap box.
    pub fn scan_margin_px(&self) -> u32 {
        self.margin_px
    }

    /// Cells this plan needs in the caller's buffer.
    pub fn cells(&self) -> usize {
        (self.nx as usize).saturating_mul(self.ny as usize)
    }
    /// Cell side, metres.
    pub fn cell_m(&self) -> f64 {
        f64::from(self.cell_um) * 1.0e-6
    }
}

/// Per-frame bookkeeping the measurement needs besides the cells.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct FrameSums {
    /// Frames accumulated.
    pub frames: u16,
    /// Heap pixels with depth, all frames.
    pub heap_px: u64,
    /// Heap pixels without depth, all frames.
    pub hole_px: u64,
    /// Sum over heap pixels of (z^2 * dh/dz)^2, for the noise model.
    pub noise_moment: f64,
    /// Sum over frames of the ground's height variance under the heap, m^2.
    pub ground_var: f64,
}

/// A heap's grid over a caller-provided slice of cells; accumulates one or more frames.
pub struct HeapGrid<'c> {
    pub(crate) plan: GridPlan,
    pub(crate) cells: &'c mut [Cell],
    pub(crate) sums: FrameSums,
    /// The first frame's ground and camera: the reference for reporting.
    pub(crate) reference: Option<(GroundFit, Intrinsics)>,
}

impl<'c> HeapGrid<'c> {
    /// Takes the first `plan.cells()` cells of `cells` and clears them.
    pub fn new(plan: GridPlan, cells: &'c mut [Cell]) -> Result<Self, PlanError> {
        let n = plan.cells();
        let needed = u32::try_from(n).unwrap_or(u32::MAX);
        let cells = cells.get_mut(..n).ok_or(PlanError::BufferTooSmall { needed })?;
        cells.fill(Cell::default());
        Ok(Self { plan, cells, sums: FrameSums::default(), reference: None })
    }

    /// The plan this grid was built from.
    pub fn plan(&self) -> &GridPlan {
        &self.plan
    }

    /// Adds one frame. Each frame's heights are taken against its own ground, and its points are placed
    /// with its own ground axes shifted by `offset_m` (the camera's drift since the first frame, in the
    /// ground frame, e.g. from the flight controller's local position; zero for a steady hover).
    /// Returns the number of this heap's pixels that landed in the grid.
    pub fn accumulate(&mut self, obs: &Observation<'_>, ground: &GroundFit, offset_m: [f32; 2]) -> u32 {
        // The rule is fixed per grid: choose the loop once, not per pixel.
        match self.plan.aggregate {
            Aggregate::Mean => self.accumulate_as::<MEAN>(obs, ground, offset_m),
            Aggregate::Min => self.accumulate_as::<MIN>(obs, ground, offset_m),
            Aggregate::Max => self.accumulate_as::<MAX>(obs, ground, offset_m),
        }
    }

    fn accumulate_as<const AGG: u8>(&mut self, obs: &Observation<'_>, ground: &GroundFit, offset_m: [f32; 2]) -> u32 {
        let id = self.plan.id;
        let (bbox, window) = if self.reference.is_none() {
            (self.plan.bbox, self.plan.window)
        } else {
            match obs.mask().bbox(id) {
                Some(b) => (b, b.grown(self.plan.margin_px, self.plan.margin_px, obs.width(), obs.height())),
                None => return 0,
            }
        };
        let k = *obs.camera();
        let plane = ground.plane;
        let (e1, e2) = plane.axes();
        let n = plane.normal();
        let d = plane.distance_m();
        // Ground-frame coordinates are computed directly in cells: scale the axes once, not per pixel.
        let inv_cell = 1.0e6 / self.plan.cell_um as f32;
        let ox = (self.plan.origin_m[0] - offset_m[0]) * inv_cell;
        let oy = (self.plan.origin_m[1] - offset_m[1]) * inv_cell;
        let (e1, e2) = (e1.map(|x| x * inv_cell), e2.map(|x| x * inv_cell));
        let (nx, ny) = (self.plan.nx as i32, self.plan.ny as i32);
        let (ifx, ify) = (1.0 / k.fx(), 1.0 / k.fy());
        let footprint_scale = 1024.0 / (d * d).max(1e-6);
        let var_inv = self.plan.inv_depth_var;
        let mut landed = 0u32;
        let mut sums = self.sums;
        // Dot products with the ray are affine in u along a row: x_n = (u - cx) / fx.
        let dot_row = |e: [f32; 3], yn: f32| (e[0] * ifx, e[1] * yn + e[2] - e[0] * k.cx() * ifx);
        let cells = &mut *self.cells;
        // Per row, 64-pixel chunks in two phases: first the arithmetic for every pixel, straight-line
        // and branch-free so the compiler vectorises it (the same IEEE operations per element, so the
        // same bits as scalar code); then the branchy part, cell updates, one pixel at a time.
        const CHUNK: usize = 64;
        const LIM: f32 = 1.0e9;
        // Cell indices clamp to 2^22 (the plan keeps both sides below it: a clamped index is still
        // outside the grid), heights to 1e9 um.
        const CELL_LIM: f32 = math::NARROW_LIM;
        let mut depth = [0.0f32; CHUNK];
        let mut ids = [0u16; CHUNK];
        let (mut ia, mut ib, mut hq, mut wq) = ([0i32; CHUNK], [0i32; CHUNK], [0i32; CHUNK], [0i32; CHUNK]);
        let mut moment = [0.0f32; CHUNK];
        for v in window.v0..window.v1 {
            let yn = (v as f32 - k.cy()) * ify;
            let (n_s, n_c) = dot_row(n, yn);
            let (a_s, a_c) = dot_row(e1, yn);
            let (b_s, b_c) = dot_row(e2, yn);
            // Summed per row in f32 (deterministic order), then into the f64 total.
            let mut row_moment = 0.0f32;
            let mut u0 = window.u0;
            while u0 < window.u1 {
                let want = (window.u1.saturating_sub(u0) as usize).min(CHUNK);
                let got = obs.row_chunk(v, u0, depth.get_mut(..want).unwrap_or(&mut []), &mut ids);
                if got == 0 {
                    break;
                }
                // Visible to the compiler: every index below is < CHUNK, so no bounds checks remain.
                let got = got.min(CHUNK);
                let lanes = depth
                    .iter()
                    .zip(ia.iter_mut().zip(ib.iter_mut()))
                    .zip(hq.iter_mut().zip(wq.iter_mut()))
                    .zip(moment.iter_mut());
                for (j, (((&z0, (ia, ib)), (hq, wq)), mo)) in lanes.enumerate().take(got) {
                    let uf = (u0 as usize).wrapping_add(j) as f32;
                    let nr = n_s * uf + n_c;
                    // z / (1 + s^2 z^2) to first order; the rest is ~ (s z)^4, below 1e-8 here.
                    let z = z0 * (1.0 - var_inv * z0 * z0);
                    *ia = math::floor_i32_narrow((z * (a_s * uf + a_c) - ox).clamp(-CELL_LIM, CELL_LIM));
                    *ib = math::floor_i32_narrow((z * (b_s * uf + b_c) - oy).clamp(-CELL_LIM, CELL_LIM));
                    *hq = math::floor_i32_small(((d - z * nr) * 1.0e6).clamp(-LIM, LIM) + 0.5);
                    // The mean is weighted by the pixel's horizontal footprint, z^2 / (n . r): a noisy
                    // depth slides its point along the ray, and high readings bunch up while low ones
                    // spread out, so an unweighted mean would read 2 sigma_z^2 / z too high in every
                    // cell. The weight undoes that density change. Within one cell n . r is constant to
                    // first order and cancels from the weighted mean, so z^2 alone is used, quantised to
                    // 1/1024 of its value at the plane's distance, and summed in `aux` until finish.
                    *wq = math::floor_i32_narrow((z * z * footprint_scale).clamp(1.0, 1.0e6));
                    let m = z * z * nr;
                    *mo = m * m;
                }
                for j in 0..got {
                    let (Some(&z0), Some(&pid)) = (depth.get(j), ids.get(j)) else { break };
                    let (mut cx, mut cy) = (ia.get(j).copied().unwrap_or(-1), ib.get(j).copied().unwrap_or(-1));
                    let hole = !(z0 > 0.0);
                    if hole {
                        // A heap pixel without depth: where its ray meets the ground marks a hole.
                        if pid != id {
                            continue;
                        }
                        let uf = (u0 as usize).wrapping_add(j) as f32;
                        let nr = n_s * uf + n_c;
                        if !(nr > 1e-6) {
                            continue;
                        }
                        let z = d / nr;
                        cx = math::floor_i32_narrow((z * (a_s * uf + a_c) - ox).clamp(-CELL_LIM, CELL_LIM));
                        cy = math::floor_i32_narrow((z * (b_s * uf + b_c) - oy).clamp(-CELL_LIM, CELL_LIM));
                    }
                    // Negative indices become huge as u32: one compare per axis.
                    if cx as u32 >= nx as u32 || cy as u32 >= ny as u32 {
                        continue;
                    }
                    // cx < nx, cy < ny and nx * ny fits the slice: the product cannot overflow.
                    let ci = (cy as usize).wrapping_mul(nx as usize).wrapping_add(cx as usize);
                    let Some(cell) = cells.get_mut(ci) else { continue };
                    if hole || (pid != 0 && pid != id) {
                        cell.set(if hole { F_HOLE } else { F_FOREIGN });
                        sums.hole_px = sums.hole_px.saturating_add(u64::from(hole));
                        continue;
                    }
                    let h_um = i64::from(hq.get(j).copied().unwrap_or(0));
                    let w = wq.get(j).copied().unwrap_or(1);
                    let first = cell.samples() == 0;
                    // A cell that cannot take another sample (its count or, in mean mode, its i32 weight
                    // sum is full) keeps the mean of the samples it has. With the weight sum bounded by
                    // 2^31 and |h| <= 2^30, the i64 height sum cannot overflow: a plain add is exact.
                    let aux = if AGG == MEAN { cell.aux.checked_add(w) } else { Some(cell.aux) };
                    let Some(aux) = aux else { continue };
                    if !cell.count_samples(1) {
                        continue;
                    }
                    if pid == id {
                        cell.set(F_HEAP);
                        landed = landed.saturating_add(1);
                        row_moment += moment.get(j).copied().unwrap_or(0.0);
                    }
                    cell.aux = aux;
                    cell.acc_um = match AGG {
                        MEAN => cell.acc_um.wrapping_add(h_um.wrapping_mul(i64::from(w))),
                        MIN if !first => cell.acc_um.min(h_um),
                        MAX if !first => cell.acc_um.max(h_um),
                        _ => h_um,
                    };
                }
                u0 = u0.saturating_add(got as u32);
            }
            sums.noise_moment += f64::from(row_moment);
        }
        sums.heap_px = sums.heap_px.saturating_add(u64::from(landed));
        sums.frames = sums.frames.saturating_add(1);
        let b = bbox;
        let (uc, vc) = (0.5 * (b.u0 as f32 + b.u1 as f32), 0.5 * (b.v0 as f32 + b.v1 as f32));
        let sg = f64::from(ground.sigma_height_at(&k, uc, vc));
        sums.ground_var += sg * sg;
        self.sums = sums;
        if self.reference.is_none() {
            self.reference = Some((*ground, k));
        }
        landed
    }
}

impl GridPlan {
    /// The per-cell height rule.
    pub fn aggregate(&self) -> Aggregate {
        self.aggregate
    }
    /// Toe ring width, cells.
    pub fn toe_cells(&self) -> u32 {
        self.toe_cells
    }
    /// Grown to cover frames beyond the first one's view ([`GridPlan::covering`]).
    pub fn is_mosaic(&self) -> bool {
        self.mosaic
    }
}
