//! The base under a heap: the fitted ground plane, or a surface fitted to the ring of ground around
//! the toe (a yard that swells or dips under a pile), or the lowest point of that ring.
//!
//! The ground plane comes from a window around the heap; on a swelling yard the ground under the pile
//! is not that plane, and every centimetre of difference over the footprint is volume. The ring just
//! outside the toe is measured ground on every side of the pile: a quadratic surface fitted to it
//! (heights over the plane, trimmed of outliers at 3 sigma once) follows a swell or a dip across the
//! footprint, as a triangulated base over the toe does in stockpile tools, and smooths the ring's
//! noise instead of passing it into the volume. Its uncertainty (the fit's residual over the number
//! of ring cells, per parameter) is part of the heap's sigma. All arithmetic is f64 with IEEE-exact
//! operations only: the same bits on every target.

use crate::grid::{Cell, F_FOREIGN, F_HEAP};
use crate::infill::Rect;
use crate::math;

/// Which surface the heap is measured from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum BaseSurface {
    /// The fitted (or given) ground plane.
    #[default]
    Plane,
    /// A quadratic surface over the ring of ground around the toe (falls back to the plane when the
    /// ring is too thin to fit).
    Ring,
    /// Level with the lowest cell of the ring (the conservative choice of some stockpile tools: it
    /// counts the ground's relief as volume).
    Lowest,
}

impl BaseSurface {
    /// The name in reports (`plane`, `ring`, `lowest`).
    pub fn name(self) -> &'static str {
        match self {
            BaseSurface::Plane => "plane",
            BaseSurface::Ring => "ring",
            BaseSurface::Lowest => "lowest",
        }
    }
}

/// The base a heap was measured from and how well the ring fits it.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct BaseFit {
    /// The surface used (a ring fit that could not be made is reported as the plane).
    pub surface: BaseSurface,
    /// RMS of the ring cells' heights about the base, metres.
    pub rms_m: f32,
    /// Ring cells the base was judged on.
    pub ring_cells: u32,
    /// 1-sigma of the base's mean height under the heap, metres.
    pub sigma_mean_m: f64,
}

/// Fewer ring cells than this and no surface is fitted.
const MIN_RING: u32 = 24;

/// Monomials of the quadratic at normalised (x, y).
fn terms(x: f64, y: f64) -> [f64; 6] {
    [1.0, x, y, x * x, x * y, y * y]
}

/// Visits the ring: cells with samples, neither the heap's nor another's, between `inner` and
/// `inner + width` (city-block distance from the heap, left in `aux` by the region growth).
fn ring(cells: &[Cell], nx: u32, area: Rect, inner: i32, width: i32, mut f: impl FnMut(u32, u32, f64)) {
    for (y, rows) in (area.y0..area.y1).zip(area.rows(nx)) {
        let Some(row) = cells.get(rows) else { continue };
        for (x, c) in (area.x0..area.x1).zip(row.iter()) {
            if c.samples() > 0 && !c.has(F_HEAP) && !c.has(F_FOREIGN) && c.aux > inner && c.aux <= inner + width {
                f(x, y, c.acc_um as f64);
            }
        }
    }
}

/// Fits `surface` to the ring around the heap and subtracts it from every measured cell of `area`.
/// Call after the region growth (which leaves each cell's distance from the heap in `aux`).
pub(crate) fn apply(cells: &mut [Cell], nx: u32, area: Rect, inner: i32, surface: BaseSurface) -> BaseFit {
    let width = 3;
    let (cx, cy) = (0.5 * f64::from(area.x0 + area.x1), 0.5 * f64::from(area.y0 + area.y1));
    let half = (0.5 * f64::from(area.x1.saturating_sub(area.x0).max(area.y1.saturating_sub(area.y0)))).max(1.0);
    let norm = |x: u32, y: u32| ((f64::from(x) + 0.5 - cx) / half, (f64::from(y) + 0.5 - cy) / half);
    let (mut n, mut sum_sq, mut lowest) = (0u32, 0.0f64, f64::MAX);
    ring(cells, nx, area, inner, width, |_, _, h| {
        n = n.saturating_add(1);
        sum_sq += h * h;
        lowest = lowest.min(h);
    });
    let plane_rms_um = if n > 0 { math::sqrt_f64(sum_sq / f64::from(n)) } else { 0.0 };
    let plane =
        BaseFit { surface: BaseSurface::Plane, rms_m: (plane_rms_um * 1e-6) as f32, ring_cells: n, sigma_mean_m: 0.0 };
    if n < MIN_RING {
        return plane;
    }
    let coef = match surface {
        BaseSurface::Plane => return plane,
        BaseSurface::Lowest => [lowest, 0.0, 0.0, 0.0, 0.0, 0.0],
        BaseSurface::Ring => {
            let Some(first) = fit(cells, nx, area, inner, width, &norm, None) else { return plane };
            let cut = 3.0 * residual_rms(cells, nx, area, inner, width, &norm, &first).0;
            match fit(cells, nx, area, inner, width, &norm, Some((&first, cut))) {
                Some(c) => c,
                None => first,
            }
        }
    };
    let (rms_um, used) = residual_rms(cells, nx, area, inner, width, &norm, &coef);
    // The mean of a fitted surface carries about (parameters / samples) of one sample's variance; the
    // lowest cell carries all of one cell's.
    let sigma_mean_um = match surface {
        BaseSurface::Lowest => rms_um,
        _ => rms_um * math::sqrt_f64(6.0 / f64::from(used.max(1))),
    };
    for (y, rows) in (area.y0..area.y1).zip(area.rows(nx)) {
        let Some(row) = cells.get_mut(rows) else { continue };
        for (x, c) in (area.x0..area.x1).zip(row.iter_mut()) {
            if c.samples() == 0 {
                continue;
            }
            let (u, v) = norm(x, y);
            let t = terms(u, v);
            let b: f64 = t.iter().zip(coef.iter()).map(|(a, b)| a * b).sum();
            c.acc_um = c.acc_um.saturating_sub(math::round_i64(b));
        }
    }
    BaseFit { surface, rms_m: (rms_um * 1e-6) as f32, ring_cells: used, sigma_mean_m: sigma_mean_um * 1e-6 }
}

/// RMS of the ring about the surface `coef`, micrometres, and the cells counted.
fn residual_rms(
    cells: &[Cell],
    nx: u32,
    area: Rect,
    inner: i32,
    width: i32,
    norm: &impl Fn(u32, u32) -> (f64, f64),
    coef: &[f64; 6],
) -> (f64, u32) {
    let (mut n, mut s) = (0u32, 0.0f64);
    ring(cells, nx, area, inner, width, |x, y, h| {
        let (u, v) = norm(x, y);
        let r = h - terms(u, v).iter().zip(coef.iter()).map(|(a, b)| a * b).sum::<f64>();
        n = n.saturating_add(1);
        s += r * r;
    });
    (if n > 0 { math::sqrt_f64(s / f64::from(n)) } else { 0.0 }, n)
}

/// Least-squares quadratic over the ring (with `trim`, only cells within `cut` of that surface).
fn fit(
    cells: &[Cell],
    nx: u32,
    area: Rect,
    inner: i32,
    width: i32,
    norm: &impl Fn(u32, u32) -> (f64, f64),
    trim: Option<(&[f64; 6], f64)>,
) -> Option<[f64; 6]> {
    let mut a = [[0.0f64; 7]; 6];
    let mut n = 0u32;
    ring(cells, nx, area, inner, width, |x, y, h| {
        let (u, v) = norm(x, y);
        let t = terms(u, v);
        if let Some((c, cut)) = trim {
            let r = h - t.iter().zip(c.iter()).map(|(a, b)| a * b).sum::<f64>();
            if !(r.abs() <= cut) {
                return;
            }
        }
        n = n.saturating_add(1);
        for (row, ti) in a.iter_mut().zip(t.iter()) {
            for (e, tj) in row.iter_mut().zip(t.iter()) {
                *e += ti * tj;
            }
            if let Some(last) = row.last_mut() {
                *last += ti * h;
            }
        }
    });
    if n < MIN_RING {
        return None;
    }
    solve(a)
}

/// Gaussian elimination with partial pivoting on the augmented 6 x 7 system; `None` when singular.
fn solve(mut a: [[f64; 7]; 6]) -> Option<[f64; 6]> {
    let diag = |a: &[[f64; 7]; 6], i: usize| a.get(i).and_then(|r| r.get(i)).map_or(0.0, |v| v.abs());
    let scale = (0..6).map(|i| diag(&a, i)).fold(0.0f64, f64::max).max(1e-300);
    for col in 0..6 {
        let (pivot, _) = a
            .iter()
            .enumerate()
            .skip(col)
            .map(|(i, r)| (i, r.get(col).map_or(0.0, |v| v.abs())))
            .max_by(|p, q| p.1.total_cmp(&q.1))?;
        a.swap(col, pivot);
        let (head, tail) = a.split_at_mut(col + 1);
        let prow = head.last()?;
        let p = *prow.get(col)?;
        if !(p.abs() > 1e-12 * scale) {
            return None;
        }
        for row in tail.iter_mut() {
            let f = *row.get(col)? / p;
            for (e, pe) in row.iter_mut().zip(prow.iter()).skip(col) {
                *e -= f * pe;
            }
        }
    }
    let mut x = [0.0f64; 6];
    for r in (0..6).rev() {
        let row = a.get(r)?;
        let mut s = *row.get(6)?;
        for (k, xk) in x.iter().enumerate().skip(r + 1) {
            s -= *row.get(k)? * xk;
        }
        *x.get_mut(r)? = s / *row.get(r)?;
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 40 x 40 grid: a heap of 10 x 10 cells in the middle (1 m tall) on ground that swells by
    /// `ground(x, y)` micrometres; `aux` the city-block distance from the heap, as the region growth
    /// leaves it.
    fn yard(ground: impl Fn(f64, f64) -> f64) -> (Vec<Cell>, Rect) {
        let mut cells = vec![Cell::default(); 1600];
        for y in 0..40u32 {
            for x in 0..40u32 {
                let c = &mut cells[(y * 40 + x) as usize];
                let _ = c.count_samples(1);
                let (dx, dy) =
                    ((15i32 - x as i32).max(x as i32 - 24).max(0), (15i32 - y as i32).max(y as i32 - 24).max(0));
                c.aux = dx + dy;
                let g = ground(f64::from(x), f64::from(y));
                c.acc_um = (g + if c.aux == 0 { 1.0e6 } else { 0.0 }) as i64;
                if c.aux == 0 {
                    c.set(F_HEAP);
                }
            }
        }
        (cells, Rect { x0: 0, y0: 0, x1: 40, y1: 40 })
    }

    #[test]
    fn the_ring_base_follows_a_swell_under_the_heap() {
        let swell = |x: f64, y: f64| 3.0e5 - 400.0 * ((x - 20.0).powi(2) + (y - 18.0).powi(2));
        let (mut cells, area) = yard(swell);
        let fit = apply(&mut cells, 40, area, 4, BaseSurface::Ring);
        assert_eq!(fit.surface, BaseSurface::Ring);
        assert!(fit.rms_m < 1e-5, "{fit:?}");
        // Every heap cell stands its metre above the swell, not above the plane.
        for c in cells.iter().filter(|c| c.has(F_HEAP)) {
            assert!((c.acc_um - 1_000_000).abs() <= 2, "{}", c.acc_um);
        }
        // The plane keeps the swell in the heap and says how far the ring is from flat.
        let (mut cells, area) = yard(swell);
        let fit = apply(&mut cells, 40, area, 4, BaseSurface::Plane);
        assert_eq!(fit.surface, BaseSurface::Plane);
        assert!(fit.rms_m > 0.05 && cells.iter().filter(|c| c.has(F_HEAP)).all(|c| c.acc_um > 1_100_000));
    }

    #[test]
    fn a_thin_ring_falls_back_to_the_plane() {
        let (mut cells, area) = yard(|_, _| 0.0);
        let fit = apply(&mut cells, 40, area, 100, BaseSurface::Ring);
        assert_eq!((fit.surface, fit.ring_cells), (BaseSurface::Plane, 0));
    }

    #[test]
    fn the_lowest_base_is_level_with_the_lowest_ring_cell() {
        let (mut cells, area) = yard(|x, _| 1000.0 * x);
        let fit = apply(&mut cells, 40, area, 4, BaseSurface::Lowest);
        assert_eq!(fit.surface, BaseSurface::Lowest);
        // The ring reaches 4 + 3 cells out: its lowest cell is at x = 15 - 7.
        let heap_first = cells[(20 * 40 + 15) as usize].acc_um;
        assert_eq!(heap_first, 1_000_000 + 15_000 - 8_000);
    }
}
