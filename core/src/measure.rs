//! From an accumulated grid to a heap's volume, footprint, heights, centroid and 1-sigma.
//!
//! [`HeapGrid::finish`] cannot fail; [`measure_heap`] is the one-frame path (ground, plan, grid, finish)
//! and fails only when no ground or no grid can be had, with the reason.

use crate::base::{BaseFit, BaseSurface};
use crate::frame::Observation;
use crate::grid::{
    Aggregate, Cell, F_FILLED, F_GAP, F_HEAP, F_HOLE, F_REGION, GridConfig, GridPlan, HeapGrid, ObjectKind, PlanError,
};
use crate::ground::{self, FitConfig, GroundError, GroundFit, GroundMode, GroundSpec, Plane};
use crate::infill::{self, Repose, ReposeSource};
use crate::math;
use crate::noise::StereoNoise;

/// Everything a measurement needs besides the frames and buffers.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct MeasureConfig {
    /// Grid geometry and heap region.
    pub grid: GridConfig,
    /// Where the base plane comes from.
    pub ground: GroundSpec,
    /// In-frame ground fit tuning.
    pub fit: FitConfig,
    /// Angle of repose for the infill.
    pub repose: Repose,
    /// The depth camera's noise.
    pub noise: StereoNoise,
    /// 1-sigma of the infilled volume as a fraction of it (the unseen surface is a bounded guess).
    pub infill_rel_sigma: f32,
    /// 1-sigma relative scale error of the depth (calibration of focal length and baseline).
    pub scale_rel_sigma: f32,
    /// The surface heights are measured from (see [`crate::base`]).
    pub base: BaseSurface,
}

impl Default for MeasureConfig {
    fn default() -> Self {
        Self {
            grid: GridConfig::default(),
            ground: GroundSpec::Fit,
            fit: FitConfig::default(),
            repose: Repose::Mimic { fallback_deg: 34.0 },
            noise: StereoNoise::ZED_MINI,
            infill_rel_sigma: 0.25,
            scale_rel_sigma: 0.0,
            base: BaseSurface::Plane,
        }
    }
}

/// Why a heap could not be measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum MeasureError {
    /// No base plane.
    Ground(GroundError),
    /// No grid.
    Plan(PlanError),
    /// A configuration value is out of range (noise model, repose angle, sigmas).
    BadConfig,
}

impl core::fmt::Display for MeasureError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            MeasureError::Ground(e) => write!(f, "no ground: {e}"),
            MeasureError::Plan(e) => write!(f, "no grid: {e}"),
            MeasureError::BadConfig => f.write_str("a setting is out of range (noise model, angle of repose, sigmas)"),
        }
    }
}

impl core::error::Error for MeasureError {
    fn source(&self) -> Option<&(dyn core::error::Error + 'static)> {
        match self {
            MeasureError::Ground(e) => Some(e),
            MeasureError::Plan(e) => Some(e),
            MeasureError::BadConfig => None,
        }
    }
}

impl From<GroundError> for MeasureError {
    fn from(e: GroundError) -> Self {
        MeasureError::Ground(e)
    }
}
impl From<PlanError> for MeasureError {
    fn from(e: PlanError) -> Self {
        MeasureError::Plan(e)
    }
}

/// One heap's result.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub struct HeapMeasurement {
    /// Mask id.
    pub id: u16,
    /// Heap (above the base plane) or pit (below it).
    pub kind: ObjectKind,
    /// The object's volume, m^3: above the base plane for a heap, below it for a pit (signed heights
    /// integrated, infill included; `fill_m3 - cut_m3` for a heap, `cut_m3 - fill_m3` for a pit).
    pub volume_m3: f64,
    /// Of the integrated cells, the volume above the base plane, m^3 (survey "fill").
    pub fill_m3: f64,
    /// Of the integrated cells, the volume below the base plane, m^3 (survey "cut").
    pub cut_m3: f64,
    /// 1-sigma of the volume, m^3.
    pub sigma_m3: f64,
    /// Of the volume, the part that was infilled (unseen cells), m^3.
    pub infilled_m3: f64,
    /// Area of the cells the heap covers (its own cells, holes and infill), m^2.
    pub footprint_m2: f64,
    /// Highest cell above the base (for a pit: deepest below it), m.
    pub max_height_m: f32,
    /// Volume / footprint, m.
    pub mean_height_m: f32,
    /// Volume-weighted centre on the base plane, in the first frame's camera frame, m.
    pub centroid_cam_m: [f32; 3],
    /// The same point in the first frame's pixels.
    pub centroid_px: [f32; 2],
    /// Cells with measured heights in the heap region (toe ring included).
    pub cells_measured: u32,
    /// Cells filled: single-cell gaps plus repose infill.
    pub cells_infilled: u32,
    /// Cell side, m.
    pub cell_m: f32,
    /// Angle of repose the infill used, degrees.
    pub repose_deg: f32,
    /// Where that angle came from.
    pub repose_source: ReposeSource,
    /// The first frame's ground.
    pub ground: GroundFit,
    /// The base heights were measured from, and its fit to the ring of ground around the toe.
    pub base: BaseFit,
    /// Frames fused.
    pub frames: u16,
    /// Heap pixels with depth, over all frames.
    pub heap_pixels: u64,
    /// Heap pixels without depth, over all frames.
    pub hole_pixels: u64,
    /// The exact fixed-point result: sum of cell heights, micrometres (volume = this * cell^2).
    pub height_sum_um: i64,
    /// Cell side, micrometres.
    pub cell_um: u32,
}

impl HeapMeasurement {
    /// Share of the volume that was infilled, 0..1 (0 for an empty heap).
    pub fn infilled_fraction(&self) -> f64 {
        if self.volume_m3 > 0.0 { (self.infilled_m3 / self.volume_m3).clamp(0.0, 1.0) } else { 0.0 }
    }
}

fn repose_deg(repose: &Repose, cells: &[Cell], plan: &GridPlan) -> (f32, ReposeSource) {
    match *repose {
        Repose::Deg(d) => (d, ReposeSource::Given),
        Repose::Material(m) => (m.repose_deg(), ReposeSource::Material),
        Repose::Mimic { fallback_deg } => match infill::mimic_slope_deg(cells, plan.nx, plan.ny, plan.cell_um) {
            Some(d) => (d, ReposeSource::Mimicked),
            None => (fallback_deg, ReposeSource::Fallback),
        },
    }
}

impl MeasureConfig {
    /// True when every number is in range.
    pub fn is_valid(&self) -> bool {
        let angle_ok = |d: f32| d.is_finite() && d > 0.0 && d < 89.0;
        let repose_ok = match self.repose {
            Repose::Deg(d) | Repose::Mimic { fallback_deg: d } => angle_ok(d),
            Repose::Material(_) => true,
        };
        repose_ok
            && self.noise.is_valid()
            && self.infill_rel_sigma.is_finite()
            && self.infill_rel_sigma >= 0.0
            && self.scale_rel_sigma.is_finite()
            && self.scale_rel_sigma >= 0.0
    }
}

impl HeapGrid<'_> {
    /// Turns the accumulated samples into the heap's measurement (see the module docs of `infill` for
    /// what happens to unseen cells). Consumes the grid: the cells are overwritten.
    pub fn finish(self, cfg: &MeasureConfig) -> HeapMeasurement {
        let plan = self.plan;
        let (nx, ny) = (plan.nx, plan.ny);
        let cells = self.cells;
        // 1. Cell heights, and the box of the heap's own cells: everything below only looks near it.
        let mut own = infill::Rect::EMPTY;
        for (y, row) in (0u32..).zip(cells.chunks_exact_mut(nx.max(1) as usize)) {
            for (x, c) in (0u32..).zip(row.iter_mut()) {
                if c.samples() > 0 && plan.aggregate() == Aggregate::Mean {
                    // Footprint-weighted mean (weights in aux). f64 division is exactly rounded on every
                    // target and far cheaper than i64 division; sums beyond 2^53 take the integer path.
                    let wsum = i64::from(c.aux.max(1));
                    c.acc_um = if c.acc_um.unsigned_abs() < (1u64 << 53) {
                        math::round_i64(c.acc_um as f64 / wsum as f64)
                    } else {
                        infill::div_round(c.acc_um, wsum)
                    };
                }
                if c.has(F_HEAP) {
                    own = own.include(x, y);
                }
            }
        }
        // A pit is measured as a heap of depth: every later step then applies unchanged.
        if plan.kind == ObjectKind::Pit {
            for c in cells.iter_mut().filter(|c| c.samples() > 0) {
                c.acc_um = c.acc_um.saturating_neg();
            }
        }
        let area = if own.x1 == 0 { own } else { own.grown(plan.toe_cells().saturating_mul(5) / 4 + 3, nx, ny) };
        // Cells outside the first frame's view hold only points that noise pushed outward across the
        // image edge, which are the far (low) readings: treat them as unseen, as they are.
        // The same for the ground a base other than the plane is fitted to: a ring reaching past the
        // image edge would pull the base down.
        let scanned = if cfg.base == BaseSurface::Plane || own.x1 == 0 {
            area
        } else {
            let reach = i32::try_from(plan.toe_cells().saturating_mul(5) / 4).unwrap_or(i32::MAX / 4);
            area.union(crate::base::ring_outer(own, (nx, ny), reach))
        };
        // A mosaic's cells beyond the first view are other frames' interiors: nothing to drop.
        if let Some((g, k)) = self.reference.filter(|_| !plan.is_mosaic()) {
            drop_out_of_view(cells, &plan, (scanned, area), &g.plane, &k);
        }
        // 2-3. Region (own cells + toe ring), then single-cell gaps.
        infill::grow_region(cells, nx, area, plan.toe_cells());
        let reach = i32::try_from(plan.toe_cells().saturating_mul(5) / 4).unwrap_or(i32::MAX / 4);
        let base = crate::base::apply(cells, (nx, ny), own, area, reach, cfg.base);
        let gaps = infill::fill_gaps(cells, nx, ny, area);
        // 4. Repose-bounded infill of everything still unseen.
        let (deg, source) = repose_deg(&cfg.repose, cells, &plan);
        let tan = math::tan_deg(f64::from(deg)).unwrap_or(1.0);
        if plan.kind == ObjectKind::Pit {
            infill::level_fill(cells, nx, ny, area);
        }
        let (mut filled, mut fill_rect) =
            infill::repose_fill(cells, nx, ny, area, infill::slope_costs(tan, plan.cell_um));
        if plan.kind == ObjectKind::Pit && area.x1 != 0 {
            let rect = area.grown(1, nx, ny);
            filled = filled.saturating_add(infill::keep_level(cells, nx, rect));
            fill_rect = fill_rect.union(rect);
        }

        // 5. Integer totals.
        let (mut sum, mut infilled_sum, mut above_sum) = (0i64, 0i64, 0i64);
        let integrated = |c: &Cell| c.has(F_REGION) || c.has(F_FILLED);
        // One sample's height noise, micrometres (the noise model over this heap's pixels), times three.
        let one_sample_m = {
            let focal = self.reference.map_or(1.0, |(_, k)| k.focal_px());
            let s = &self.sums;
            let mean_sq = if s.heap_px > 0 { s.noise_moment / s.heap_px as f64 } else { 0.0 };
            f64::from(cfg.noise.sigma_inv_depth(focal)) * math::sqrt_f64(mean_sq)
        };
        let clear_um = math::round_i64(3.0e6 * one_sample_m).clamp(0, i64::from(i32::MAX)) as u64;
        let (mut measured, mut footprint, mut max_um) = (0u32, 0u32, 0i64);
        let (mut inv_samples, mut wx, mut wy, mut wsum, mut area_cells) = (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0u32);
        let span = area.union(fill_rect);
        for (y, rows) in (span.y0..span.y1).zip(span.rows(nx)) {
            let Some(row) = cells.get(rows) else { continue };
            for (x, c) in (span.x0..span.x1).zip(row.iter()) {
                let (cx, cy) = (x, y);
                let in_region = c.has(F_REGION);
                let is_filled = c.has(F_FILLED);
                if !in_region && !is_filled {
                    continue;
                }
                let h = c.acc_um;
                sum = sum.saturating_add(h);
                area_cells = area_cells.saturating_add(1);
                // Fill or cut: a cell clearly off the ground (beyond three samples' noise) by its own
                // sign; one near it by its 3x3 mean, not its own noisy sign (a per-cell split would add
                // noise to both sides of the ledger).
                let above = if h.unsigned_abs() > clear_um {
                    h > 0
                } else {
                    let (x0, x1) = (x.saturating_sub(1) as usize, x.saturating_add(2).min(nx) as usize);
                    let mut local = 0i64;
                    for yy in y.saturating_sub(1)..y.saturating_add(2).min(ny) {
                        let row = (yy as usize).saturating_mul(nx as usize);
                        for nb in cells.get(row.saturating_add(x0)..row.saturating_add(x1)).unwrap_or(&[]) {
                            if integrated(nb) {
                                local = local.saturating_add(nb.acc_um);
                            }
                        }
                    }
                    local >= 0
                };
                if above {
                    above_sum = above_sum.saturating_add(h);
                }
                if is_filled || c.has(F_GAP) {
                    infilled_sum = infilled_sum.saturating_add(h.max(0));
                }
                if c.samples() > 0 {
                    measured = measured.saturating_add(1);
                    inv_samples += 1.0 / f64::from(c.samples());
                }
                if c.has(F_HEAP) || c.has(F_HOLE) || is_filled || (c.has(F_GAP) && h > 0) {
                    footprint = footprint.saturating_add(1);
                }
                max_um = max_um.max(h);
                if h > 0 {
                    let hw = h as f64;
                    wx += hw * f64::from(cx);
                    wy += hw * f64::from(cy);
                    wsum += hw;
                }
            }
        }
        let cell_m = plan.cell_m();
        let area = cell_m * cell_m;
        let volume_m3 = sum as f64 * 1.0e-6 * area;
        // In the object's own sense (depth for a pit) the cells on its side hold `above_sum`.
        let (own_side, other_side) =
            (above_sum as f64 * 1.0e-6 * area, above_sum.saturating_sub(sum) as f64 * 1.0e-6 * area);
        let (fill_m3, cut_m3) =
            if plan.kind == ObjectKind::Pit { (other_side, own_side) } else { (own_side, other_side) };
        let infilled_m3 = infilled_sum as f64 * 1.0e-6 * area;

        // 6. Uncertainty: depth noise (per-cell means), the ground plane under the whole integrated area,
        // the infilled guess and the depth scale, independent, in quadrature.
        let focal = self.reference.map_or(1.0, |(_, k)| k.focal_px());
        let s_inv = f64::from(cfg.noise.sigma_inv_depth(focal));
        let sums = self.sums;
        let mean_sq = if sums.heap_px > 0 { sums.noise_moment / sums.heap_px as f64 } else { 0.0 };
        let var_noise = area * area * s_inv * s_inv * mean_sq * inv_samples * f64::from(cfg.noise.correlated_px);
        let frames = f64::from(sums.frames.max(1));
        let sigma_ground = math::sqrt_f64(sums.ground_var) / frames;
        let v_ground = f64::from(area_cells) * area * sigma_ground;
        let v_infill = infilled_m3 * f64::from(cfg.infill_rel_sigma);
        let v_scale = volume_m3.abs() * 3.0 * f64::from(cfg.scale_rel_sigma);
        // Heap edge: where the toe meets the ground, noisy samples decide which cells hold heap and how
        // the thin ring is sampled; count one sample's height noise per boundary cell, fully correlated
        // (a bias, not averaging out). The boundary is that of a compact footprint of the same area.
        let footprint_area = f64::from(footprint) * area;
        let boundary_cells = 2.0 * math::sqrt_f64(core::f64::consts::PI * footprint_area) / cell_m.max(1e-9);
        let v_edge = boundary_cells * area * s_inv * math::sqrt_f64(mean_sq);
        // The base's own uncertainty: its mean height under everything integrated.
        let v_base = f64::from(area_cells) * area * base.sigma_mean_m;
        let sigma_m3 = math::sqrt_f64(
            var_noise
                + v_ground * v_ground
                + v_infill * v_infill
                + v_scale * v_scale
                + v_edge * v_edge
                + v_base * v_base,
        );

        // 7. Centroid on the base plane, back in the first frame's camera and pixels.
        let (ground, centroid_cam_m, centroid_px) = match self.reference {
            Some((g, k)) if wsum > 0.0 => {
                let c = cell_m as f32;
                let a = plan.origin_m[0] + ((wx / wsum) as f32 + 0.5) * c;
                let b = plan.origin_m[1] + ((wy / wsum) as f32 + 0.5) * c;
                let (e1, e2) = g.plane.axes();
                let n = g.plane.normal();
                let d = g.plane.distance_m();
                let p = [
                    a * e1[0] + b * e2[0] + d * n[0],
                    a * e1[1] + b * e2[1] + d * n[1],
                    a * e1[2] + b * e2[2] + d * n[2],
                ];
                (g, p, k.project(p).unwrap_or([0.0, 0.0]))
            }
            Some((g, _)) => (g, [0.0; 3], [0.0; 2]),
            // No frame was accumulated: an empty result over a placeholder plane.
            None => (GroundFit::fixed(Plane::NADIR_1M, GroundMode::Given, 0.0), [0.0; 3], [0.0; 2]),
        };
        let footprint_m2 = footprint_area;
        HeapMeasurement {
            id: plan.id,
            kind: plan.kind,
            volume_m3,
            fill_m3,
            cut_m3,
            sigma_m3,
            infilled_m3,
            footprint_m2,
            max_height_m: (max_um as f64 * 1.0e-6) as f32,
            mean_height_m: if footprint_m2 > 0.0 { (volume_m3 / footprint_m2) as f32 } else { 0.0 },
            centroid_cam_m,
            centroid_px,
            cells_measured: measured,
            cells_infilled: gaps.saturating_add(filled),
            cell_m: cell_m as f32,
            repose_deg: deg,
            repose_source: source,
            ground,
            base,
            frames: sums.frames,
            heap_pixels: sums.heap_px,
            hole_pixels: sums.hole_px,
            height_sum_um: sum,
            cell_um: plan.cell_um,
        }
    }
}

/// The image's footprint on `plane` as four edge lines in grid-cell coordinates (inside: >= 0), or
/// `None` when a corner ray misses the plane (horizon in view: no bound is applied).
fn view_edges(plan: &GridPlan, plane: &Plane, k: &crate::camera::Intrinsics) -> Option<[[f32; 3]; 4]> {
    let (w, h) = (k.width() as f32 - 0.5, k.height() as f32 - 0.5);
    let (e1, e2) = plane.axes();
    let cell = plan.cell_m() as f32;
    let mut c = [[0.0f32; 2]; 4];
    for (slot, (u, v)) in c.iter_mut().zip([(-0.5, -0.5), (w, -0.5), (w, h), (-0.5, h)]) {
        let p = plane.intersect(k, u, v)?;
        let a = e1[0] * p[0] + e1[1] * p[1] + e1[2] * p[2];
        let b = e2[0] * p[0] + e2[1] * p[1] + e2[2] * p[2];
        *slot = [(a - plan.origin_m[0]) / cell, (b - plan.origin_m[1]) / cell];
    }
    // Orientation from the signed area, so "inside" is >= 0 whatever the winding.
    let mut area2 = 0.0f32;
    for i in 0..4 {
        let (p, q) = (c.get(i).copied().unwrap_or_default(), c.get((i + 1) % 4).copied().unwrap_or_default());
        area2 += p[0] * q[1] - q[0] * p[1];
    }
    let sign = if area2 >= 0.0 { 1.0 } else { -1.0 };
    let mut edges = [[0.0f32; 3]; 4];
    for (i, e) in edges.iter_mut().enumerate() {
        let (p, q) = (c.get(i).copied().unwrap_or_default(), c.get((i + 1) % 4).copied().unwrap_or_default());
        let (nx, ny) = (-(q[1] - p[1]) * sign, (q[0] - p[0]) * sign);
        *e = [nx, ny, -(nx * p[0] + ny * p[1])];
    }
    Some(edges)
}

/// Clears the samples of cells in `area` whose centre lies outside the view (skipped when the whole
/// area is inside, the usual case).
/// Cells of `rect` outside the view become unseen: those of `area` (the integrated region) when their
/// centre is out, the others (a base's ring) unless they and their neighbours are wholly in view (a
/// cell the image edge cuts holds its low readings only).
fn drop_out_of_view(
    cells: &mut [Cell],
    plan: &GridPlan,
    (rect, area): (infill::Rect, infill::Rect),
    plane: &Plane,
    k: &crate::camera::Intrinsics,
) {
    let Some(edges) = view_edges(plan, plane, k) else { return };
    let inside = |x: f32, y: f32| edges.iter().all(|e| e[0] * x + e[1] * y + e[2] >= 0.0);
    let (x0, y0, x1, y1) = (rect.x0 as f32, rect.y0 as f32, rect.x1 as f32, rect.y1 as f32);
    if rect.x1 == 0 || [(x0, y0), (x1, y0), (x1, y1), (x0, y1)].iter().all(|&(x, y)| inside(x, y)) {
        return;
    }
    for (y, rows) in (rect.y0..rect.y1).zip(rect.rows(plan.nx)) {
        let Some(row) = cells.get_mut(rows) else { continue };
        for (x, c) in (rect.x0..rect.x1).zip(row.iter_mut()) {
            if c.samples() == 0 {
                continue;
            }
            let (fx, fy) = (x as f32, y as f32);
            let seen = if x >= area.x0 && x < area.x1 && y >= area.y0 && y < area.y1 {
                inside(fx + 0.5, fy + 0.5)
            } else {
                [(fx - 1.0, fy - 1.0), (fx + 2.0, fy - 1.0), (fx + 2.0, fy + 2.0), (fx - 1.0, fy + 2.0)]
                    .iter()
                    .all(|&(a, b)| inside(a, b))
            };
            if !seen {
                c.clear_samples();
            }
        }
    }
}

/// Measures heap `id` in one frame: ground as `cfg.ground` asks, a grid in `cells`, repose infill.
/// `cells` must hold at least [`GridPlan::cells`] cells of the plan this frame gives (see
/// [`plan_heap`] to size it first).
pub fn measure_heap(
    obs: &Observation<'_>,
    id: u16,
    cfg: &MeasureConfig,
    cells: &mut [Cell],
) -> Result<HeapMeasurement, MeasureError> {
    let (ground, plan) = plan_heap(obs, id, cfg)?;
    let mut grid = HeapGrid::new(plan, cells)?;
    grid.accumulate(obs, &ground, [0.0, 0.0]);
    Ok(grid.finish(cfg))
}

/// The ground and the grid plan for heap `id`: how many cells [`measure_heap`] will need.
pub fn plan_heap(obs: &Observation<'_>, id: u16, cfg: &MeasureConfig) -> Result<(GroundFit, GridPlan), MeasureError> {
    if !cfg.is_valid() {
        return Err(MeasureError::BadConfig);
    }
    let bbox = obs.mask().bbox(id).ok_or(MeasureError::Plan(PlanError::NoHeapPixels))?;
    let ground = ground::fit_for_box(obs, Some(bbox), &cfg.ground, &cfg.noise, &cfg.fit)?;
    // A base other than the plane is fitted to ground beyond the skirt: scan out to it (the ring
    // lies 4-9 % of the heap's size beyond its box, inside the grid's margin).
    let mut grid = cfg.grid;
    if cfg.base != BaseSurface::Plane {
        grid.ring_scan_fraction = grid.ring_scan_fraction.max(0.1);
        // Four of the sideways spread depth noise gives a ground sample at the box's farthest corner
        // from the principal point (see `GridConfig::ring_scan_noise_m`).
        let k = obs.camera();
        let slope = |u: u32, v: u32| {
            let (a, b) = ((u as f32 - k.cx()) / k.fx(), (v as f32 - k.cy()) / k.fy());
            math::sqrt_f32(a * a + b * b)
        };
        let tan = [(bbox.u0, bbox.v0), (bbox.u1, bbox.v0), (bbox.u0, bbox.v1), (bbox.u1, bbox.v1)]
            .iter()
            .map(|&(u, v)| slope(u, v))
            .fold(0.0f32, f32::max);
        let spread_m = 4.0 * cfg.noise.sigma_z_m(ground.plane.distance_m(), k.focal_px()) * tan;
        grid.ring_scan_noise_m = grid.ring_scan_noise_m.max(if spread_m.is_finite() { spread_m } else { 0.0 });
    }
    let plan =
        GridPlan::for_box(obs, id, bbox, &ground, &grid)?.with_stereo_debias(&cfg.noise, obs.camera().focal_px());
    Ok((ground, plan))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Intrinsics;
    use crate::frame::{DepthFrame, Mask};

    /// Found by the fuzzer: a heap whose pixels all lack depth has no cell of its own; finishing
    /// must give an empty, finite result (this panicked on an overflowing range).
    #[test]
    fn a_heap_of_holes_only_measures_empty() {
        let (w, h) = (32u32, 24u32);
        let k = Intrinsics::new(w, h, 30.0, 30.0, 16.0, 12.0).unwrap();
        let mut z = vec![1.0f32; (w * h) as usize];
        let mut m = vec![0u8; (w * h) as usize];
        for v in 8..16 {
            for u in 10..20 {
                z[(v * w + u) as usize] = 0.0;
                m[(v * w + u) as usize] = 1;
            }
        }
        let obs =
            Observation::new(k, DepthFrame::from_f32_m(w, h, &z).unwrap(), Mask::from_u8(w, h, &m).unwrap()).unwrap();
        let cfg =
            MeasureConfig { fit: FitConfig { min_points: 20, ..FitConfig::default() }, ..MeasureConfig::default() };
        let mut cells = vec![Cell::default(); 1 << 16];
        let r = measure_heap(&obs, 1, &cfg, &mut cells).unwrap();
        assert!(r.volume_m3.is_finite() && r.volume_m3 >= 0.0 && r.sigma_m3.is_finite(), "{r:?}");
        assert_eq!(r.hole_pixels, 80);
    }

    /// A cone wider than the view, seen in four frames from cameras shifted by known offsets: the
    /// first frame's plan grown to cover them all, each frame placed by its offset, measures the
    /// cone as one; any one frame alone sees a fraction of it.
    #[test]
    fn a_mosaic_of_four_views_measures_the_whole_cone() {
        let (w, h, f) = (200u32, 200u32, 400.0f32);
        let k = Intrinsics::new(w, h, f, f, 99.5, 99.5).unwrap();
        let (r1, peak) = (0.3f64, 0.2f64);
        let surface = |x: f64, y: f64| (peak * (1.0 - (x * x + y * y).sqrt() / r1)).max(0.0);
        let shifts = [[-0.17f64, -0.17f64], [0.17, -0.17], [-0.17, 0.17], [0.17, 0.17]];
        let frames: Vec<(Vec<f32>, Vec<u8>)> = shifts
            .iter()
            .map(|s| {
                let (mut z, mut m) = (vec![0.0f32; (w * h) as usize], vec![0u8; (w * h) as usize]);
                for v in 0..h {
                    for u in 0..w {
                        let (a, b) = ((f64::from(u) - 99.5) / f64::from(f), (f64::from(v) - 99.5) / f64::from(f));
                        let mut zz = 1.0f64;
                        for _ in 0..40 {
                            zz = 1.0 - surface(s[0] + a * zz, s[1] + b * zz);
                        }
                        let (x, y) = (s[0] + a * zz, s[1] + b * zz);
                        let i = (v * w + u) as usize;
                        m[i] = u8::from((x * x + y * y).sqrt() < r1 + 0.01);
                        z[i] = zz as f32;
                    }
                }
                (z, m)
            })
            .collect();
        let obs: Vec<Observation<'_>> = frames
            .iter()
            .map(|(z, m)| {
                Observation::new(k, DepthFrame::from_f32_m(w, h, z).unwrap(), Mask::from_u8(w, h, m).unwrap()).unwrap()
            })
            .collect();
        let cfg = MeasureConfig {
            noise: StereoNoise { sigma_disparity_px: 0.0, ..StereoNoise::ZED_MINI },
            ground: GroundSpec::Given { plane: Plane::from_camera_height(1.0, 0.0, 0.0).unwrap(), sigma_m: 0.0 },
            ..MeasureConfig::default()
        };
        let truth = core::f64::consts::PI * r1 * r1 * peak / 3.0;
        let mut cells = vec![Cell::default(); 1 << 20];
        let (g, plan) = plan_heap(&obs[0], 1, &cfg).unwrap();
        let one = measure_heap(&obs[0], 1, &cfg, &mut cells).unwrap();
        assert!(one.volume_m3 < 0.75 * truth, "one view alone: {one:?}");
        // The other cameras sit at their shift from the first, in the ground axes (camera x, y here).
        let offset = |s: [f64; 2]| [(s[0] - shifts[0][0]) as f32, (s[1] - shifts[0][1]) as f32];
        let plan = plan.covering([-0.3, -0.3], [0.75, 0.75], cfg.grid.max_cells).unwrap().with_scan_margin_px(120);
        assert_eq!(plan.scan_margin_px(), 120);
        assert!(plan.covering([0.0, 0.0], [f32::NAN, 1.0], cfg.grid.max_cells).is_err());
        let mut grid = HeapGrid::new(plan, &mut cells).unwrap();
        for (o, s) in obs.iter().zip(shifts) {
            let landed = grid.accumulate(o, &g, offset(s));
            assert!(landed > 0, "{landed}");
        }
        let all = grid.finish(&MeasureConfig { base: BaseSurface::Ring, ..cfg });
        let err = all.volume_m3 / truth - 1.0;
        // The band around the toe is seen by all four frames, none alone.
        assert!(all.base.ring_cells > 100, "{:?}", all.base);
        assert!(err.abs() < 0.01, "mosaic {} vs {truth}: {err:+.4} ({all:?})", all.volume_m3);
        assert_eq!(all.frames, 4);
    }

    /// A flat-floored pit (inverted frustum) seen from 1 m, exact depths, the middle of its floor
    /// without depth (standing water): filled level, it measures within 0.5 %; the heap's repose dome
    /// alone would leave out most of the flooded part.
    #[test]
    fn a_flooded_pit_floor_is_filled_level() {
        let (w, h, f) = (240u32, 240u32, 220.0f32);
        let k = Intrinsics::new(w, h, f, f, 119.5, 119.5).unwrap();
        let (r1, r2, depth) = (0.30f64, 0.18f64, 0.08f64);
        let surface = |x: f64, y: f64| {
            let r = (x * x + y * y).sqrt();
            if r < r2 {
                depth
            } else if r < r1 {
                depth * (r1 - r) / (r1 - r2)
            } else {
                0.0
            }
        };
        let (mut z, mut m) = (vec![0.0f32; (w * h) as usize], vec![0u8; (w * h) as usize]);
        for v in 0..h {
            for u in 0..w {
                let (a, b) = ((f64::from(u) - 119.5) / f64::from(f), (f64::from(v) - 119.5) / f64::from(f));
                let mut zz = 1.0f64;
                for _ in 0..30 {
                    zz = 1.0 + surface(a * zz, b * zz);
                }
                let i = (v * w + u) as usize;
                let r = ((a * zz).powi(2) + (b * zz).powi(2)).sqrt();
                m[i] = u8::from(r < r1 + 0.01);
                z[i] = if r < 0.12 { 0.0 } else { zz as f32 };
            }
        }
        let obs =
            Observation::new(k, DepthFrame::from_f32_m(w, h, &z).unwrap(), Mask::from_u8(w, h, &m).unwrap()).unwrap();
        let truth = core::f64::consts::PI * depth * (r1 * r1 + r1 * r2 + r2 * r2) / 3.0;
        let mut cells = vec![Cell::default(); 1 << 20];
        let mut cfg = MeasureConfig {
            noise: StereoNoise { sigma_disparity_px: 0.0, ..StereoNoise::ZED_MINI },
            ..MeasureConfig::default()
        };
        cfg.grid.kind = ObjectKind::Pit;
        let pit = measure_heap(&obs, 1, &cfg, &mut cells).unwrap();
        let err = pit.volume_m3 / truth - 1.0;
        assert!(err.abs() < 0.005, "pit {} vs {truth}: {err:+.4}", pit.volume_m3);
        assert_eq!(pit.kind, ObjectKind::Pit);
        assert!(pit.infilled_fraction() > 0.2, "{pit:?}");
        assert!((pit.cut_m3 - pit.fill_m3 - pit.volume_m3).abs() < 1e-12 && pit.fill_m3 < 0.002 * truth, "{pit:?}");
        assert!((pit.max_height_m - depth as f32).abs() < 0.002, "{pit:?}");
        // Measured as a heap, the same frame is a negative volume (below the base).
        cfg.grid.kind = ObjectKind::Heap;
        let heap = measure_heap(&obs, 1, &cfg, &mut cells).unwrap();
        assert!(heap.volume_m3 < -0.5 * truth, "{heap:?}");
    }
}
