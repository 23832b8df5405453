//! Cells the camera could not see: small sampling gaps, holes in the depth (specular sand, invalid
//! stereo) and flanks hidden behind the heap when the camera is tilted.
//!
//! A pile's slope never exceeds its angle of repose, so below any unseen cell the surface is at least
//! `h(m) - tan(repose) * distance(m)` for every measured cell m: the steepest the material allows. The
//! largest of these lower bounds over all measured cells is what we fill with (exact for a pile at its
//! angle of repose, whose unseen flank runs at that angle from the ridge). It is computed for every cell
//! at once with a two-pass chamfer propagation on a 5x5 neighbourhood, in integers, in O(cells).
//! When the material is unknown, the angle is mimicked from the slopes measured on the heap itself.
//!
//! Pits are measured as heaps of depth (heights negated), so the same bound holds for their walls:
//! a loose wall stands no steeper than repose, so an unseen wall cell is at least as deep as the
//! steepest descent from the measured cells allows. A pit's floor is another matter. Applied blindly,
//! that bound domes an unseen floor patch up from its rim, and an unseen floor is usually standing
//! water (stereo finds no texture on it) or a dug floor, both level. So for pits, [`level_fill`] first
//! fills every *enclosed* unseen patch (its whole rim measured and inside the pit's region) level, at
//! the mid-range of its rim's depths. The repose bound then still applies wherever it is deeper. A patch
//! that reaches the unmeasured outside gets the repose bound only. What a level fill assumes is stated,
//! not hidden: the infilled share and its sigma are reported like a heap's.
#![deny(clippy::arithmetic_side_effects)]

use crate::grid::{Cell, F_FOREIGN, F_GAP, F_HEAP, F_REGION};
use crate::material::Material;
use crate::math;

/// Where the angle of repose comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Repose {
    /// A given angle, degrees.
    Deg(f32),
    /// The material's typical angle.
    Material(Material),
    /// Mimic the angle from the heap's own measured slopes; use `fallback_deg` when too few are measured.
    Mimic {
        /// Angle when the heap shows too little slope to measure, degrees.
        fallback_deg: f32,
    },
}

/// Which angle the infill actually used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum ReposeSource {
    /// Given by the caller.
    Given,
    /// From the material table.
    Material,
    /// Mimicked from measured slopes.
    Mimicked,
    /// Mimicking found too few slopes; the fallback angle was used.
    Fallback,
}

impl ReposeSource {
    /// Short name for reports.
    pub fn name(self) -> &'static str {
        match self {
            ReposeSource::Given => "given",
            ReposeSource::Material => "material",
            ReposeSource::Mimicked => "mimicked",
            ReposeSource::Fallback => "fallback",
        }
    }
}

/// Marks "no value" in the propagation scratch; far enough from i32::MIN that subtracting costs is safe.
pub(crate) const NONE: i32 = i32::MIN / 4;

/// The eight 5x5 chamfer neighbours visited before a cell in raster order, with their length class:
/// 0 = orthogonal (1), 1 = diagonal (sqrt 2), 2 = knight's move (sqrt 5).
const FORWARD: [(i32, i32, usize); 8] =
    [(-1, 0, 0), (-1, -1, 1), (0, -1, 0), (1, -1, 1), (-2, -1, 2), (2, -1, 2), (-1, -2, 2), (1, -2, 2)];

/// Cells `[x0, x1) x [y0, y1)` of a grid `nx` wide.
#[derive(Clone, Copy)]
pub(crate) struct Rect {
    pub x0: u32,
    pub y0: u32,
    pub x1: u32,
    pub y1: u32,
}

impl Rect {
    /// Grows by `d` cells on every side, clipped to an `nx` x `ny` grid.
    pub fn grown(self, d: u32, nx: u32, ny: u32) -> Rect {
        Rect {
            x0: self.x0.saturating_sub(d),
            y0: self.y0.saturating_sub(d),
            x1: self.x1.saturating_add(d).min(nx),
            y1: self.y1.saturating_add(d).min(ny),
        }
    }
    /// The smallest rectangle holding both (an empty one, x1 == 0, holds nothing).
    pub fn union(self, o: Rect) -> Rect {
        if self.x1 == 0 {
            return o;
        }
        if o.x1 == 0 {
            return self;
        }
        Rect { x0: self.x0.min(o.x0), y0: self.y0.min(o.y0), x1: self.x1.max(o.x1), y1: self.y1.max(o.y1) }
    }
    /// No cell at all.
    pub const EMPTY: Rect = Rect { x0: u32::MAX, y0: u32::MAX, x1: 0, y1: 0 };
    /// Adds cell (x, y).
    pub fn include(self, x: u32, y: u32) -> Rect {
        Rect {
            x0: self.x0.min(x),
            y0: self.y0.min(y),
            x1: self.x1.max(x.saturating_add(1)),
            y1: self.y1.max(y.saturating_add(1)),
        }
    }
    /// Row-major index ranges of the rectangle's rows in a grid `nx` wide.
    pub fn rows(self, nx: u32) -> impl Iterator<Item = core::ops::Range<usize>> {
        let (nx, x0, x1) = (nx as usize, self.x0 as usize, self.x1.max(self.x0) as usize);
        (self.y0..self.y1.max(self.y0)).map(move |y| {
            let start = (y as usize).saturating_mul(nx);
            start.saturating_add(x0)..start.saturating_add(x1)
        })
    }
}

/// aux(c) = max(aux(c), aux(m) - cost(c, m)) over all cells m of `rect`, by a forward and a backward
/// raster pass. `cost` is indexed by the length class above.
pub(crate) fn propagate_max(cells: &mut [Cell], nx: u32, rect: Rect, cost: [i32; 3]) {
    let ny = rect.y1 as i32;
    let (x0, y0, x1) = (rect.x0 as i32, rect.y0 as i32, rect.x1 as i32);
    let nx = nx as i32;
    let at = |x: i32, y: i32| -> Option<usize> {
        if x < x0 || y < y0 || x >= x1 || y >= ny {
            None
        } else {
            Some((y as usize).saturating_mul(nx as usize).saturating_add(x as usize))
        }
    };
    let relax = |cells: &mut [Cell], x: i32, y: i32, sign: i32| {
        let Some(i) = at(x, y) else { return };
        let mut best = cells.get(i).map_or(NONE, |c| c.aux);
        for &(dx, dy, class) in &FORWARD {
            let Some(j) = at(x.saturating_add(sign.saturating_mul(dx)), y.saturating_add(sign.saturating_mul(dy)))
            else {
                continue;
            };
            let nb = cells.get(j).map_or(NONE, |c| c.aux);
            let c = cost.get(class).copied().unwrap_or(i32::MAX / 4);
            if nb > NONE {
                best = best.max(nb.saturating_sub(c));
            }
        }
        if let Some(cell) = cells.get_mut(i) {
            cell.aux = best;
        }
    };
    for y in y0..ny {
        for x in x0..x1 {
            relax(cells, x, y, 1);
        }
    }
    for y in (y0..ny).rev() {
        for x in (x0..x1).rev() {
            relax(cells, x, y, -1);
        }
    }
}

/// Chamfer costs for one cell step at slope `tan`, micrometres of height per step, by length class.
pub(crate) fn slope_costs(tan: f64, cell_um: u32) -> [i32; 3] {
    let step = tan * f64::from(cell_um);
    let c = |len: f64| math::round_i64(step * len).clamp(0, i64::from(i32::MAX / 8)) as i32;
    [c(1.0), c(core::f64::consts::SQRT_2), c(math::sqrt_f64(5.0))]
}

/// Heap region: this heap's own cells grown by about `toe_cells` into measured, non-foreign cells.
///
/// The distance is the city-block distance from separable sweeps (four cheap passes instead of a
/// 2-D propagation); allowing 1.25 x `toe_cells` makes the diamond reach at least 0.88 x `toe_cells`
/// along diagonals: the toe ring only has to be "a few centimetres", not exact.
pub(crate) fn grow_region(cells: &mut [Cell], nx: u32, area: Rect, toe_cells: u32) {
    const FAR: i32 = i32::MAX / 4;
    for r in area.rows(nx) {
        let Some(row) = cells.get_mut(r) else { continue };
        for c in row.iter_mut() {
            c.aux = if c.has(F_HEAP) { 0 } else { FAR };
        }
        let mut run = FAR;
        for c in row.iter_mut() {
            run = c.aux.min(run.saturating_add(1));
            c.aux = run;
        }
        run = FAR;
        for c in row.iter_mut().rev() {
            run = c.aux.min(run.saturating_add(1));
            c.aux = run;
        }
    }
    // Column sweeps, a row at a time over row slices (no per-cell indexing).
    let (x0, x1, nxu) = (area.x0 as usize, area.x1 as usize, nx as usize);
    let vertical = |cells: &mut [Cell], y: usize, from: usize| {
        let (lo, hi) = (y.min(from), y.max(from));
        let (head, tail) = cells.split_at_mut(hi.saturating_mul(nxu));
        let (Some(low), Some(high)) = (head.get_mut(lo.saturating_mul(nxu)..), tail.get_mut(..nxu)) else { return };
        let (src, dst) = if from < y { (&*low, high) } else { (&*high, low) };
        for (c, p) in dst.iter_mut().zip(src.iter()).take(x1).skip(x0) {
            c.aux = c.aux.min(p.aux.saturating_add(1));
        }
    };
    for y in area.y0.saturating_add(1)..area.y1 {
        vertical(cells, y as usize, y.saturating_sub(1) as usize);
    }
    for y in (area.y0..area.y1.saturating_sub(1)).rev() {
        vertical(cells, y as usize, y.saturating_add(1) as usize);
    }
    let reach = i32::try_from(toe_cells.saturating_mul(5) / 4).unwrap_or(FAR);
    for r in area.rows(nx) {
        let Some(row) = cells.get_mut(r) else { continue };
        for c in row.iter_mut() {
            if c.samples() > 0 && c.aux <= reach && (c.has(F_HEAP) || !c.has(F_FOREIGN)) {
                c.set(F_REGION);
            }
        }
    }
}

/// Fills single-cell sampling gaps (an empty cell with at least six measured neighbours of eight) with
/// the mean of those neighbours; a gap next to the region joins it. Returns the cells filled.
pub(crate) fn fill_gaps(cells: &mut [Cell], nx: u32, ny: u32, area: Rect) -> u32 {
    let mut filled = 0u32;
    for y in area.y0..area.y1 {
        for x in area.x0..area.x1 {
            let i = (y as usize).saturating_mul(nx as usize).saturating_add(x as usize);
            let Some(c) = cells.get(i) else { continue };
            if c.samples() > 0 || c.has(F_FOREIGN) {
                continue;
            }
            let (mut sum, mut n, mut region) = (0i64, 0i64, false);
            for dy in -1i32..=1 {
                for dx in -1i32..=1 {
                    let (xx, yy) = ((x as i32).saturating_add(dx), (y as i32).saturating_add(dy));
                    if (dx == 0 && dy == 0) || xx < 0 || yy < 0 || xx >= nx as i32 || yy >= ny as i32 {
                        continue;
                    }
                    let j = (yy as usize).saturating_mul(nx as usize).saturating_add(xx as usize);
                    if let Some(nb) = cells.get(j) {
                        // Only originally measured neighbours: a gap never feeds another gap.
                        if nb.samples() > 0 {
                            sum = sum.saturating_add(nb.acc_um);
                            n = n.saturating_add(1);
                            region |= nb.has(F_REGION);
                        }
                    }
                }
            }
            if n >= 6
                && let Some(c) = cells.get_mut(i)
            {
                c.acc_um = div_round(sum, n);
                c.set(F_GAP);
                if region {
                    c.set(F_REGION);
                }
                filled = filled.saturating_add(1);
            }
        }
    }
    filled
}

/// Division rounding half away from zero; `d` > 0.
pub(crate) fn div_round(n: i64, d: i64) -> i64 {
    let half = d.checked_div(2).unwrap_or(0);
    let q = if n >= 0 { n.saturating_add(half).checked_div(d) } else { n.saturating_sub(half).checked_div(d) };
    q.unwrap_or(0)
}

/// Median slope angle of the heap's flanks, degrees, from height differences over about 2 cm
/// (a long enough base that per-cell noise does not dominate); `None` with fewer than 32 flank samples.
pub(crate) fn mimic_slope_deg(cells: &[Cell], nx: u32, ny: u32, cell_um: u32) -> Option<f32> {
    let k = 20_000u32.checked_div(cell_um).unwrap_or(0).clamp(2, 16) as i32;
    let mut hist = [0u32; 90];
    let (nxi, nyi) = (nx as i32, ny as i32);
    let h = |x: i32, y: i32| -> Option<i64> {
        if x < 0 || y < 0 || x >= nxi || y >= nyi {
            return None;
        }
        let c = cells.get((y as usize).saturating_mul(nx as usize).saturating_add(x as usize))?;
        if c.has(F_REGION) { Some(c.acc_um) } else { None }
    };
    let base = 2.0 * f64::from(k) * f64::from(cell_um);
    // Bin edges as squared slopes, so a sample needs no arctangent: bin d holds [d, d+1) degrees.
    let mut edges = [0.0f64; 90];
    for (d, e) in edges.iter_mut().enumerate() {
        let t = math::tan_deg(d as f64).unwrap_or(f64::MAX);
        *e = t * t;
    }
    let min_sq = edges.get(8).copied().unwrap_or(0.0);
    let mut n = 0u32;
    for y in (k..nyi.saturating_sub(k)).step_by(k as usize) {
        for x in (k..nxi.saturating_sub(k)).step_by(k as usize) {
            let (Some(c), Some(xp), Some(xm), Some(yp), Some(ym)) = (
                h(x, y),
                h(x.saturating_add(k), y),
                h(x.saturating_sub(k), y),
                h(x, y.saturating_add(k)),
                h(x, y.saturating_sub(k)),
            ) else {
                continue;
            };
            // Only cells on the heap (above 1 cm), not the flat ground ring.
            if c < 10_000 {
                continue;
            }
            let gx = (xp.saturating_sub(xm)) as f64 / base;
            let gy = (yp.saturating_sub(ym)) as f64 / base;
            let g2 = gx * gx + gy * gy;
            if g2 < min_sq {
                continue;
            }
            let bin = edges.partition_point(|&e| e <= g2).saturating_sub(1).min(89);
            if let Some(b) = hist.get_mut(bin) {
                *b = b.saturating_add(1);
                n = n.saturating_add(1);
            }
        }
    }
    if n < 32 {
        return None;
    }
    let mut seen = 0u32;
    for (deg, &count) in hist.iter().enumerate() {
        seen = seen.saturating_add(count);
        if seen.saturating_mul(2) >= n {
            return Some(deg as f32 + 0.5);
        }
    }
    None
}

fn unseen(c: &Cell) -> bool {
    c.samples() == 0 && !c.has(F_GAP) && !c.has(F_FOREIGN)
}

/// Fills every unseen, non-foreign cell with the repose lower bound where it is above the ground.
/// Sources are the heap's own cells and gaps among them. Returns the cells filled.
///
/// The propagation runs only around the unseen cells that can receive fill: those with a region
/// neighbour more than one slope step above the ground (any other unseen cell's bound is at most zero).
/// Where measured slopes respect the angle, the bound from a far cell is implied by the bound from the
/// hole's rim (the path from the far cell crosses the rim), so the rim's box grown by two cells is enough.
/// Unseen strips beside plain ground (out of view, say) therefore cost nothing.
pub(crate) fn repose_fill(cells: &mut [Cell], nx: u32, ny: u32, area: Rect, costs: [i32; 3]) -> (u32, Rect) {
    // Sources: the heap's own cells and the gaps among them, not the toe ring of plain ground, whose
    // noise would otherwise seep a little volume into every unseen cell beside it.
    if area.x1 == 0 {
        return (0, Rect::EMPTY);
    }
    let source = |c: &Cell| c.has(F_REGION) && (c.has(F_HEAP) || c.has(F_GAP));
    let step = i64::from(costs[0]);
    let (nxi, nyi) = (nx as i32, ny as i32);
    let mut r = Rect::EMPTY;
    let scan = area.grown(1, nx, ny);
    for y in scan.y0 as i32..scan.y1 as i32 {
        for x in scan.x0 as i32..scan.x1 as i32 {
            let i = (y as usize).saturating_mul(nx as usize).saturating_add(x as usize);
            if !cells.get(i).is_some_and(unseen) {
                continue;
            }
            let mut feeds = false;
            for (dx, dy) in [(-1, -1), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)] {
                let (xx, yy) = (x.saturating_add(dx), y.saturating_add(dy));
                if xx < 0 || yy < 0 || xx >= nxi || yy >= nyi {
                    continue;
                }
                let j = (yy as usize).saturating_mul(nx as usize).saturating_add(xx as usize);
                if cells.get(j).is_some_and(|nb| source(nb) && nb.acc_um > step) {
                    feeds = true;
                    break;
                }
            }
            if feeds {
                r = r.include(x as u32, y as u32);
            }
        }
    }
    if r.x1 == 0 {
        return (0, Rect::EMPTY);
    }
    let grown = r.grown(2, nx, ny);
    for rows in grown.rows(nx) {
        let Some(row) = cells.get_mut(rows) else { continue };
        for c in row.iter_mut() {
            c.aux = if source(c) { i32::try_from(c.acc_um).unwrap_or(NONE).max(NONE) } else { NONE };
        }
    }
    propagate_max(cells, nx, grown, costs);
    let mut filled = 0u32;
    for rows in grown.rows(nx) {
        let Some(row) = cells.get_mut(rows) else { continue };
        for c in row.iter_mut() {
            // An unseen cell's own height is zero, or a pit's level fill (kept where it is deeper).
            let v = c.acc_um.max(i64::from(c.aux));
            if unseen(c) && v > 0 {
                c.set(crate::grid::F_FILLED);
                c.acc_um = v;
                filled = filled.saturating_add(1);
            }
        }
    }
    (filled, grown)
}

/// Pits only, before [`repose_fill`]: writes into each unseen cell of an enclosed patch the mid-range
/// of the patch's rim heights (an unbiased level under symmetric noise); 0 into every other unseen cell.
/// A patch is enclosed when none of its cells touches the edge of the area or a cell outside the region.
/// Labels spread by repeated raster passes (one or two suffice for compact patches), capped.
pub(crate) fn level_fill(cells: &mut [Cell], nx: u32, ny: u32, area: Rect) {
    if area.x1 == 0 {
        return;
    }
    const OPEN: i32 = i32::MAX / 2;
    const NO_HI: i32 = i32::MIN / 2;
    const NO_LO: i32 = i32::MAX / 4;
    let rect = area.grown(1, nx, ny);
    let (nxi, nyi) = (nx as i32, ny as i32);
    let index = |x: i32, y: i32| -> Option<usize> {
        if x < 0 || y < 0 || x >= nxi || y >= nyi {
            None
        } else {
            Some((y as usize).saturating_mul(nx as usize).saturating_add(x as usize))
        }
    };
    const RING: [(i32, i32); 8] = [(-1, -1), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)];
    // Seeds: each unseen cell's highest and lowest measured region neighbour (acc_um and aux as scratch),
    // or OPEN when it touches the outside.
    for y in rect.y0 as i32..rect.y1 as i32 {
        for x in rect.x0 as i32..rect.x1 as i32 {
            let Some(i) = index(x, y) else { continue };
            if !cells.get(i).is_some_and(unseen) {
                continue;
            }
            let edge = x == rect.x0 as i32
                || y == rect.y0 as i32
                || x.saturating_add(1) >= rect.x1 as i32
                || y.saturating_add(1) >= rect.y1 as i32;
            let (mut hi, mut lo, mut open) = (NO_HI, NO_LO, edge);
            for (dx, dy) in RING {
                let Some(nb) = index(x.saturating_add(dx), y.saturating_add(dy)).and_then(|j| cells.get(j)) else {
                    open = true;
                    continue;
                };
                if unseen(nb) {
                    continue;
                }
                if nb.has(F_FOREIGN) || !nb.has(F_REGION) {
                    open = true;
                } else {
                    let h = i32::try_from(nb.acc_um.clamp(-(1 << 30), 1 << 30)).unwrap_or(0);
                    hi = hi.max(h);
                    lo = lo.min(h);
                }
            }
            if let Some(c) = cells.get_mut(i) {
                c.acc_um = i64::from(if open { OPEN } else { hi });
                c.aux = lo;
            }
        }
    }
    // Spread the patch's extremes (OPEN dominates the maximum) until nothing changes.
    for _ in 0..64 {
        let mut changed = false;
        for forward in [true, false] {
            let ys = rect.y0 as i32..rect.y1 as i32;
            let rows: &mut dyn Iterator<Item = i32> = if forward { &mut ys.clone() } else { &mut ys.clone().rev() };
            for y in rows {
                let xs = rect.x0 as i32..rect.x1 as i32;
                let cols: &mut dyn Iterator<Item = i32> = if forward { &mut xs.clone() } else { &mut xs.clone().rev() };
                for x in cols {
                    let Some(i) = index(x, y) else { continue };
                    let Some(&c) = cells.get(i) else { continue };
                    if !unseen(&c) {
                        continue;
                    }
                    let (mut hi, mut lo) = (c.acc_um, c.aux);
                    for (dx, dy) in RING {
                        if let Some(nb) = index(x.saturating_add(dx), y.saturating_add(dy)).and_then(|j| cells.get(j))
                            && unseen(nb)
                        {
                            hi = hi.max(nb.acc_um);
                            lo = lo.min(nb.aux);
                        }
                    }
                    if (hi, lo) != (c.acc_um, c.aux) {
                        changed = true;
                        if let Some(c) = cells.get_mut(i) {
                            c.acc_um = hi;
                            c.aux = lo;
                        }
                    }
                }
            }
        }
        if !changed {
            break;
        }
    }
    for rows in rect.rows(nx) {
        let Some(row) = cells.get_mut(rows) else { continue };
        for c in row.iter_mut().filter(|c| unseen(c)) {
            let (hi, lo) = (c.acc_um, i64::from(c.aux));
            c.acc_um = if hi >= i64::from(OPEN) || hi <= i64::from(NO_HI) || lo >= i64::from(NO_LO) {
                0
            } else {
                div_round(hi.saturating_add(lo), 2).max(0)
            };
            c.aux = 0;
        }
    }
}

/// Pits only, after [`repose_fill`]: marks the level-filled cells it did not reach. Returns how many.
pub(crate) fn keep_level(cells: &mut [Cell], nx: u32, rect: Rect) -> u32 {
    let mut filled = 0u32;
    for rows in rect.rows(nx) {
        let Some(row) = cells.get_mut(rows) else { continue };
        for c in row.iter_mut() {
            if unseen(c) && !c.has(crate::grid::F_FILLED) && c.acc_um > 0 {
                c.set(crate::grid::F_FILLED);
                filled = filled.saturating_add(1);
            }
        }
    }
    filled
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn propagation_builds_a_cone_from_its_peak() {
        let (nx, ny) = (21u32, 21u32);
        let mut cells = [Cell::default(); 441];
        let peak = 10 * 21 + 10;
        cells[peak].aux = 10_000;
        for (i, c) in cells.iter_mut().enumerate() {
            if i != peak {
                c.aux = NONE;
            }
        }
        propagate_max(&mut cells, nx, Rect { x0: 0, y0: 0, x1: nx, y1: ny }, [1000, 1414, 2236]);
        assert_eq!(cells[peak].aux, 10_000);
        assert_eq!(cells[peak + 3].aux, 7_000);
        assert_eq!(cells[peak + 2 * 21 + 1].aux, 10_000 - 2236);
        // Never raises a cell above what the slope allows from the peak (costs are rounded to integers:
        // at most half a micrometre per step), and stays within 3 % of the Euclidean cone.
        for (i, c) in cells.iter().enumerate() {
            let (x, y) = ((i % 21) as f64 - 10.0, (i / 21) as f64 - 10.0);
            let r = (x * x + y * y).sqrt();
            let exact = 10_000.0 - 1000.0 * r;
            assert!(f64::from(c.aux) <= exact + 0.5 * (x.abs() + y.abs()), "{i}");
            assert!(f64::from(c.aux) >= exact - 0.03 * 1000.0 * r, "{i}");
        }
    }

    proptest::proptest! {
        #[test]
        fn infill_never_lowers_a_measured_cell(heights in proptest::collection::vec(-2_000i64..300_000, 400), holes in proptest::collection::vec(0usize..400, 0..120)) {
            let (nx, ny) = (20u32, 20u32);
            let mut cells = [Cell::default(); 400];
            for (c, &h) in cells.iter_mut().zip(&heights) {
                c.count_samples(1);
                c.acc_um = h;
                c.set(F_HEAP);
            }
            for &i in &holes {
                cells[i] = Cell::default();
            }
            let all = Rect { x0: 0, y0: 0, x1: nx, y1: ny };
            grow_region(&mut cells, nx, all, 2);
            fill_gaps(&mut cells, nx, ny, all);
            let before = cells;
            let top = heights.iter().copied().max().unwrap_or(0);
            repose_fill(&mut cells, nx, ny, all, slope_costs(0.7, 2_000));
            for (b, a) in before.iter().zip(cells.iter()) {
                if b.samples() > 0 || b.has(F_GAP) {
                    proptest::prop_assert_eq!(b.acc_um, a.acc_um);
                } else if a.has(crate::grid::F_FILLED) {
                    proptest::prop_assert!(a.acc_um > 0 && a.acc_um <= top);
                }
            }
        }
    }

    #[test]
    fn gap_takes_the_mean_of_its_neighbours() {
        let mut cells = [Cell::default(); 9];
        for (i, c) in cells.iter_mut().enumerate() {
            if i != 4 {
                c.count_samples(1);
                c.acc_um = 100 * i as i64;
            }
        }
        assert_eq!(fill_gaps(&mut cells, 3, 3, Rect { x0: 0, y0: 0, x1: 3, y1: 3 }), 1);
        assert_eq!(cells[4].acc_um, 400);
        assert_eq!(div_round(-7, 2), -4);
    }
}
