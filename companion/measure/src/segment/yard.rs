//! The yard segmenter: piles of cubic metres seen from 8-30 m, where a pixel's depth noise is
//! decimetres and correlated over the matcher's block.
//!
//! Decisions are made on a grid of cells (at most 240 across) holding the median height of their pixels
//! over the fitted ground, smoothed at the pile's scale. The noise is measured on that grid (the spread
//! of each cell against its neighbours), never assumed: a camera's noise model is rarely the one its
//! matcher delivers. Every threshold is then a multiple of the measured noise. A candidate rising above
//! the plane is measured again against a base fitted to the ring of ground around it, so a swell of the
//! yard or its slope is never a heap; what remains must stand tall enough for its width (no stockpile
//! is flatter than a few degrees), hold a volume well beyond the noise's, and have a positive one. A
//! region that is mostly flat top (a container, a truck, a shed) is an object, not a heap.

use super::{SegmentConfig, Sense, box_mean, flood};
use talus_core::Observation;
use talus_core::ground::GroundFit;

/// What the yard segmenter found.
#[derive(Debug, Clone, PartialEq)]
pub struct Yard {
    /// Instance ids at full resolution (0 = ground), numbered by centroid column.
    pub ids: Vec<u16>,
    /// The ids that are objects (flat-topped, walled), not heaps or pits.
    pub objects: Vec<u16>,
    /// The measured noise of one smoothed cell height, metres.
    pub sigma_m: f32,
}

/// Cells across the working grid, at most: cells of 6-8 px at 720p-1080p, wider than a matcher's
/// correlated block, so neighbouring cells' noise is nearly independent.
const GRID_CELLS: u32 = 240;
/// Smoothing radius on the grid, cells.
const SMOOTH_CELLS: usize = 2;
/// A ring this many cells wide around a candidate is its base.
const RING_CELLS: usize = 3;
/// No heap is flatter than this: its height over its equivalent radius (about 7 degrees).
const MIN_RISE: f32 = 0.12;
/// A region with this share of its cells within 15 % of its top is a flat-topped object.
const PLATEAU_SHARE: f32 = 0.4;

/// Segments a far view (see the module docs) against the whole-frame fit `g`.
pub fn segment(obs: &Observation<'_>, g: &GroundFit, cfg: &SegmentConfig) -> Yard {
    let k = obs.camera();
    let (fw, fh) = (obs.width() as usize, obs.height() as usize);
    let c = obs.width().div_ceil(GRID_CELLS).max(2) as usize;
    let (w, h) = (fw.div_ceil(c), fh.div_ceil(c));
    // Cell heights: the median of the pixels with depth (a cell with less than a quarter has none).
    let mut cell = vec![f32::NAN; w * h];
    let mut buf = Vec::with_capacity(c * c);
    for gv in 0..h {
        for gu in 0..w {
            buf.clear();
            for v in gv * c..((gv + 1) * c).min(fh) {
                for u in gu * c..((gu + 1) * c).min(fw) {
                    if let Some(z) = obs.depth().depth_m(v * fw + u) {
                        buf.push(g.plane.height_m(k.back_project(u as f32, v as f32, z)));
                    }
                }
            }
            if buf.len() * 4 >= c * c {
                let mid = buf.len() / 2;
                cell[gv * w + gu] = *buf.select_nth_unstable_by(mid, f32::total_cmp).1;
            }
        }
    }
    // A cell's ground footprint at the plane's distance (nadir-ish views; the measurement does the
    // exact geometry).
    let cell_m = c as f32 * g.plane.distance_m() / k.focal_px();
    let found = segment_cells(&Cells { heights: &cell, w, h, cell_m, px_side: c }, cfg);
    let mut ids = vec![0u16; fw * fh];
    for v in 0..fh {
        for u in 0..fw {
            ids[v * fw + u] = found.labels[(v / c) * w + u / c];
        }
    }
    Yard { ids, objects: found.objects, sigma_m: found.sigma_m }
}

/// A grid of cell heights over a ground, metres (NaN: no depth): one frame's, or a mosaic's.
pub struct Cells<'a> {
    pub heights: &'a [f32],
    pub w: usize,
    pub h: usize,
    /// A cell's side on the ground, metres.
    pub cell_m: f32,
    /// Pixels across one cell (the smallest footprint is in pixels).
    pub px_side: usize,
}

/// What [`segment_cells`] found on a grid.
pub struct CellLabels {
    /// Per cell its instance id (0 = ground), grown by the toe, numbered by centroid column.
    pub labels: Vec<u16>,
    /// The ids that are objects, not heaps or pits.
    pub objects: Vec<u16>,
    /// The measured noise of one smoothed cell height, metres.
    pub sigma_m: f32,
}

/// The yard segmenter's decisions on a grid of cell heights (see the module docs).
pub fn segment_cells(grid: &Cells<'_>, cfg: &SegmentConfig) -> CellLabels {
    let Cells { heights: cell, w, h, cell_m, px_side } = *grid;
    let quartile = cfg.noise_from_lower_quartile;
    let sigma_cell = cell_noise(cell, w, h, 2, quartile);
    let smooth = box_mean(cell, w, h, SMOOTH_CELLS);
    // The smoothed heights' noise, measured on them too (against boxes that do not overlap): cells
    // still correlated after the median keep it above sigma_cell / 5.
    let sigma =
        cell_noise(&smooth, w, h, 2 * SMOOTH_CELLS + 1, quartile).max(sigma_cell / (2 * SMOOTH_CELLS + 1) as f32);
    let scaled = SegmentConfig {
        min_height_m: cfg.min_height_m.max(4.0 * sigma),
        prominence_m: cfg.prominence_m.max(5.0 * sigma),
        min_peak_m: cfg.min_peak_m.max(6.0 * sigma),
        ..*cfg
    };
    let cell_m2 = cell_m * cell_m;
    let (heap_label, heaps) = flood(&smooth, Sense::Heap, w, px_side, &scaled);
    let (pit_label, pits) = flood(&smooth, Sense::Pit, w, px_side, &scaled);
    // Every candidate's cells, so that rings leave the others out.
    let mut taken = vec![false; w * h];
    for (i, t) in taken.iter_mut().enumerate() {
        *t = heaps.iter().any(|r| r.1 == heap_label[i]) || pits.iter().any(|r| r.1 == pit_label[i]);
    }
    struct Found {
        centroid_u: f64,
        cells: Vec<usize>,
        object: bool,
        pit: bool,
    }
    let mut found = Vec::new();
    for (pit, label, list) in [(false, &heap_label, &heaps), (true, &pit_label, &pits)] {
        for &(_, root) in list.iter() {
            let region: Vec<usize> = (0..w * h).filter(|&i| label[i] == root).collect();
            let sign = if pit { -1.0 } else { 1.0 };
            let Some(base) = ring_base(&smooth, w, h, &region, &taken) else { continue };
            // Heights over the local base; the region shrinks to what stands above it.
            let rel = |i: usize| sign * (smooth[i] - base.at(i % w, i / w));
            let cells: Vec<usize> = region.iter().copied().filter(|&i| rel(i) > scaled.min_height_m).collect();
            if cells.is_empty() {
                continue;
            }
            let peak = cells.iter().map(|&i| rel(i)).fold(0.0f32, f32::max);
            let volume: f32 = cells.iter().map(|&i| rel(i)).sum::<f32>() * cell_m2;
            // The cells' own noise and the base's (its mean from the ring, spread over the whole
            // region), doubled for what correlation between cells leaves.
            let n = cells.len() as f32;
            let sigma_volume = 2.0 * sigma_cell * cell_m2 * (n + n * n / base.cells as f32).sqrt();
            let area = cells.len() as f32 * cell_m2;
            let radius = (area / std::f32::consts::PI).sqrt();
            let big = cells.len() * px_side * px_side >= cfg.min_pixels;
            let keep = big && peak >= scaled.min_peak_m && volume > 5.0 * sigma_volume && peak >= MIN_RISE * radius;
            if !keep {
                continue;
            }
            let plateau = cells.iter().filter(|&&i| rel(i) > 0.85 * peak).count() as f32 / cells.len() as f32;
            let centroid_u = cells.iter().map(|&i| (i % w) as f64).sum::<f64>() / cells.len() as f64;
            found.push(Found { centroid_u, cells, object: !pit && plateau >= PLATEAU_SHARE, pit });
        }
    }
    found.sort_by(|a, b| a.centroid_u.total_cmp(&b.centroid_u));
    let mut small = vec![0u16; w * h];
    let mut objects = Vec::new();
    for (n, f) in found.iter().enumerate() {
        let id = (n + 1) as u16;
        for &i in &f.cells {
            small[i] = id;
        }
        if f.object {
            objects.push(id);
        }
    }
    let piles: Vec<bool> = std::iter::once(false).chain(found.iter().map(|f| !f.object && !f.pit)).collect();
    split_mid_saddle(&mut small, &smooth, w, &piles, 2.0 * sigma);
    // Grown onto the ground by the toe below the threshold: as wide as the threshold's height on
    // the flank `toe_slope` says.
    let grow = ((scaled.min_height_m.max(cfg.dilate_m)) / cfg.toe_slope.max(0.1) / cell_m).ceil() as usize;
    CellLabels { labels: super::grow_labels(small, w, h, grow), objects, sigma_m: sigma }
}

/// Moves the boundary between touching piles to the middle of the ground they share.
///
/// The flood gives a saddle's cells to whichever pile reaches them first, and where two piles' flanks
/// meet in a broad, nearly level col that is decided by noise and scan order: a boundary a few cells
/// off the col's middle moves a cubic metre from one pile to the other. Here each pile keeps its
/// cells standing more than `band_m` above its highest col (its core), and the cells below that
/// (the col and every skirt) go to the nearest core, growing from all cores at once: a skirt facing
/// no neighbour stays with its pile, the col is cut along its middle (for two flanks of one slope,
/// where their heights are equal), and a sharp valley along its floor. `piles[id]`: the labels that
/// take part (heaps, not objects or pits).
fn split_mid_saddle(labels: &mut [u16], smooth: &[f32], w: usize, piles: &[bool], band_m: f32) {
    let h = labels.len() / w.max(1);
    let takes_part = |l: u16| piles.get(usize::from(l)).copied().unwrap_or(false);
    // Each pile's highest col: the highest cell pair across its boundary with another pile.
    let mut col = vec![f32::NEG_INFINITY; piles.len()];
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            let a = labels[i];
            if !takes_part(a) {
                continue;
            }
            for j in [(u + 1 < w).then(|| i + 1), (v + 1 < h).then(|| i + w)].into_iter().flatten() {
                let b = labels[j];
                if b != a && takes_part(b) {
                    let pass = smooth[i].min(smooth[j]);
                    for l in [a, b] {
                        let c = &mut col[usize::from(l)];
                        *c = c.max(pass);
                    }
                }
            }
        }
    }
    if col.iter().all(|c| !c.is_finite()) {
        return;
    }
    let contested =
        |i: usize| col.get(usize::from(labels[i])).is_some_and(|&c| c.is_finite() && smooth[i] < c + band_m);
    // Breadth-first from the cores over the contested cells (8-connected), all piles at once.
    let mut claim: Vec<u16> = (0..labels.len()).map(|i| if contested(i) { 0 } else { labels[i] }).collect();
    let mut queue: std::collections::VecDeque<usize> =
        (0..labels.len()).filter(|&i| claim[i] != 0 && takes_part(claim[i])).collect();
    while let Some(i) = queue.pop_front() {
        let (u, v) = ((i % w) as i64, (i / w) as i64);
        for dv in -1..=1i64 {
            for du in -1..=1i64 {
                let (x, y) = (u + du, v + dv);
                if (du == 0 && dv == 0) || x < 0 || y < 0 || x >= w as i64 || y >= h as i64 {
                    continue;
                }
                let j = y as usize * w + x as usize;
                if claim[j] == 0 && contested(j) {
                    claim[j] = claim[i];
                    queue.push_back(j);
                }
            }
        }
    }
    for (l, c) in labels.iter_mut().zip(&claim) {
        if *c != 0 {
            *l = *c;
        }
    }
}

/// The noise of one cell's height: each cell against the mean of its eight neighbours `d` cells away
/// (beyond any correlation a matcher leaves between nearby cells; slopes cancel,
/// so heaps and a tilted yard hardly count), robustly (the median absolute residual).
fn cell_noise(cell: &[f32], w: usize, h: usize, d: usize, lower_quartile: bool) -> f32 {
    let mut r = Vec::with_capacity(w * h);
    let di = d as i64;
    for v in d..h.saturating_sub(d) {
        for u in d..w.saturating_sub(d) {
            let x = cell[v * w + u];
            let mut sum = 0.0;
            let mut all = x.is_finite();
            for (du, dv) in [(-1i64, -1i64), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)] {
                let y = cell[((v as i64 + dv * di) as usize) * w + (u as i64 + du * di) as usize];
                all &= y.is_finite();
                sum += y;
            }
            if all {
                r.push((x - sum / 8.0).abs());
            }
        }
    }
    if r.is_empty() {
        return 0.0;
    }
    // The median absolute residual is sigma / 1.4826, the lower quartile sigma / 3.139.
    let (at, scale) = if lower_quartile { (r.len() / 4, 3.139) } else { (r.len() / 2, 1.4826) };
    let q = *r.select_nth_unstable_by(at, f32::total_cmp).1;
    // For independent cells the residual's variance is 9/8 of a cell's.
    scale * q / (9.0f32 / 8.0).sqrt()
}

/// A plane over the grid (height = a + b u + c v), fitted to the ring of free cells around a region.
struct Base {
    a: f32,
    b: f32,
    c: f32,
    /// Ring cells it was fitted to.
    cells: usize,
}

impl Base {
    fn at(&self, u: usize, v: usize) -> f32 {
        self.a + self.b * u as f32 + self.c * v as f32
    }
}

/// Least squares over the ring (cells within `RING_CELLS` of the region, in no candidate), once more
/// without the residuals beyond three times their median: `None` with too few ring cells to fit.
fn ring_base(smooth: &[f32], w: usize, h: usize, region: &[usize], taken: &[bool]) -> Option<Base> {
    let mut near = vec![false; w * h];
    for &i in region {
        let (u, v) = ((i % w) as i64, (i / w) as i64);
        let r = RING_CELLS as i64;
        for dv in -r..=r {
            for du in -r..=r {
                let (x, y) = (u + du, v + dv);
                if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
                    near[y as usize * w + x as usize] = true;
                }
            }
        }
    }
    let ring: Vec<usize> = (0..w * h).filter(|&i| near[i] && !taken[i] && smooth[i].is_finite()).collect();
    let fit = |cells: &[usize]| -> Option<Base> {
        if cells.len() < 12 {
            return None;
        }
        // Normal equations in centred coordinates.
        let n = cells.len() as f64;
        let (mu, mv) = cells.iter().fold((0.0, 0.0), |(a, b), &i| (a + (i % w) as f64, b + (i / w) as f64));
        let (mu, mv) = (mu / n, mv / n);
        let (mut suu, mut suv, mut svv, mut sz, mut suz, mut svz) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        for &i in cells {
            let (u, v, z) = ((i % w) as f64 - mu, (i / w) as f64 - mv, f64::from(smooth[i]));
            suu += u * u;
            suv += u * v;
            svv += v * v;
            sz += z;
            suz += u * z;
            svz += v * z;
        }
        let det = suu * svv - suv * suv;
        let (b, c) =
            if det.abs() > 1e-9 { ((suz * svv - svz * suv) / det, (svz * suu - suz * suv) / det) } else { (0.0, 0.0) };
        let a = sz / n - b * mu - c * mv;
        Some(Base { a: a as f32, b: b as f32, c: c as f32, cells: cells.len() })
    };
    let first = fit(&ring)?;
    let mut res: Vec<f32> = ring.iter().map(|&i| (smooth[i] - first.at(i % w, i / w)).abs()).collect();
    let mid = res.len() / 2;
    let cut = 3.0 * *res.select_nth_unstable_by(mid, f32::total_cmp).1;
    let kept: Vec<usize> =
        ring.iter().copied().filter(|&i| (smooth[i] - first.at(i % w, i / w)).abs() <= cut.max(1e-6)).collect();
    fit(&kept).or(Some(first))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two cones of one slope whose skirts overlap (their heights add): the col between them is
    /// level, and wherever the flood put the boundary, it ends at the col's middle (where the two
    /// flanks are equally high); the skirts facing away stay with their piles.
    #[test]
    fn touching_piles_split_at_the_middle_of_their_col() {
        let (w, h) = (60usize, 40usize);
        let cone = |u: usize, v: usize, cu: f32| {
            (14.0 - ((u as f32 - cu).powi(2) + (v as f32 - 20.0).powi(2)).sqrt()).max(0.0)
        };
        let smooth: Vec<f32> =
            (0..w * h).map(|i| 0.1 * (cone(i % w, i / w, 20.0) + cone(i % w, i / w, 40.0))).collect();
        // The flood's boundary three cells off the middle (x = 30).
        let flooded: Vec<u16> = (0..w * h)
            .map(|i| {
                if smooth[i] <= 0.0 {
                    0
                } else if i % w < 33 {
                    1
                } else {
                    2
                }
            })
            .collect();
        let mut labels = flooded.clone();
        split_mid_saddle(&mut labels, &smooth, w, &[false, true, true], 0.05);
        let row = |u: usize| labels[20 * w + u];
        // From the outer toes (x = 7, 53) to the col's middle.
        assert!((7..30).all(|u| row(u) == 1) && (31..54).all(|u| row(u) == 2), "{:?}", &labels[20 * w..21 * w]);
        // A pile beside an object (not taking part) keeps its cells.
        let mut labels = flooded.clone();
        split_mid_saddle(&mut labels, &smooth, w, &[false, true, false], 0.05);
        assert_eq!(labels, flooded);
    }
}
