//! The base under a heap: the fitted ground plane, or a surface fitted to the ring of ground around
//! the toe (a yard that swells or dips under a pile), or the lowest point of that ring.
//!
//! The ground plane comes from a window around the heap; on a swelling yard the ground under the pile
//! is not that plane, and every centimetre of difference over the footprint is volume. The ring just
//! outside the toe is measured ground on every side of the pile: a quadratic surface fitted to it
//! (heights over the plane, trimmed of outliers at 3 sigma once) follows a swell or a dip across the
//! footprint, as a triangulated base over the toe does in stockpile tools, and smooths the ring's
//! noise instead of passing it into the volume. A triangulated base ([`BaseSurface::Triangulated`],
//! module `tin`) passes through the ring's sector means instead, as stockpile tools' TIN does. A ring
//! that lacks ground on one side pins a tilted plane (for auto), not a quadratic. Its uncertainty
//! (the larger of the fit's residual over the ring's cells and its sectors' scatter, per parameter:
//! see `surface_sigma_um`) is part of the heap's sigma. All arithmetic is f64 with IEEE-exact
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
    /// ring is too thin to fit or lacks ground on a side).
    Ring,
    /// Level with the lowest cell of the ring (the conservative choice of some stockpile tools: it
    /// counts the ground's relief as volume).
    Lowest,
    /// A triangulated surface over the toe (WebODM's "triangulate", a TIN over the pile's boundary):
    /// the ring's ground in sectors around the pile, each sector a vertex at its cells' mean place and
    /// height, the polygon of vertices cut into triangles and the base linear on each. It passes
    /// through the toe as measured (no smoothing across the pile), and any plane is reproduced exactly.
    Triangulated,
    /// The ring where it moves the base under the heap by more than two of its sigmas as measured at
    /// the ring (the ground there clearly is not the plane), else the plane with the ring's sigma
    /// under the heap (the larger: see `leverage`); where the ring
    /// lacks ground on one side, a tilted plane fitted to the other three. Reported as the one used.
    Auto,
}

impl BaseSurface {
    /// The name in reports (`plane`, `ring`, `lowest`).
    pub fn name(self) -> &'static str {
        match self {
            BaseSurface::Plane => "plane",
            BaseSurface::Ring => "ring",
            BaseSurface::Lowest => "lowest",
            BaseSurface::Triangulated => "triangulated",
            BaseSurface::Auto => "auto",
        }
    }
}

/// The base a heap was measured from and how well the ring fits it.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct BaseFit {
    /// The surface used (a ring fit that could not be made is reported as the plane).
    pub surface: BaseSurface,
    /// RMS of the ring cells' heights about the base, metres (0 when `ring_cells` is 0).
    pub rms_m: f32,
    /// Ring cells the base was judged on (0: too few were scanned to judge it).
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

/// Where the base is judged: a band around the heap's box, clear of its skirt (a segmenter's mask
/// stops partway up a pile's toe, so cells just outside it still stand on the pile).
#[derive(Clone, Copy)]
struct Ring {
    inner: Rect,
    outer: Rect,
    /// The heap's own box and the band's width, cells: what a whole ring would hold on each side.
    own: Rect,
    width: u32,
}

impl Ring {
    /// The band from `gap` to `gap + width` cells beyond `own`, with `gap` at least `reach` + 1 and
    /// both growing with the heap (4 % and 5 % of its size: inside the grid's 10 % margin).
    fn around(own: Rect, nx: u32, ny: u32, reach: i32) -> Ring {
        let size = own.x1.saturating_sub(own.x0).max(own.y1.saturating_sub(own.y0));
        let gap = u32::try_from(reach.saturating_add(1)).unwrap_or(1).max(size / 25);
        let width = (size / 20).max(3);
        Ring { inner: own.grown(gap, nx, ny), outer: own.grown(gap.saturating_add(width), nx, ny), own, width }
    }

    /// Visits the ring's cells with samples that are neither this heap's nor another's.
    fn visit(&self, cells: &[Cell], nx: u32, mut f: impl FnMut(u32, u32, f64)) {
        let i = self.inner;
        for (y, rows) in (self.outer.y0..self.outer.y1).zip(self.outer.rows(nx)) {
            let Some(row) = cells.get(rows) else { continue };
            for (x, c) in (self.outer.x0..self.outer.x1).zip(row.iter()) {
                let inside = x >= i.x0 && x < i.x1 && y >= i.y0 && y < i.y1;
                if !inside && c.samples() > 0 && !c.has(F_HEAP) && !c.has(F_FOREIGN) {
                    f(x, y, c.acc_um as f64);
                }
            }
        }
    }

    /// How much of the ring holds ground: each side against half of what a whole ring would hold
    /// there. A side may lack it where the image edge or the grid's bound cuts the ring, or where a
    /// touching neighbour covers it.
    fn enclosure(&self, cells: &[Cell], nx: u32) -> Enclosure {
        let i = self.inner;
        let side_of = |x: u32, y: u32| {
            if x < i.x0 {
                0
            } else if x >= i.x1 {
                1
            } else if y < i.y0 {
                2
            } else {
                3
            }
        };
        let mut sides = [0u32; 4];
        self.visit(cells, nx, |x, y, _| {
            if let Some(s) = sides.get_mut(side_of(x, y)) {
                *s = s.saturating_add(1);
            }
        });
        let (w, h) = (self.own.x1.saturating_sub(self.own.x0), self.own.y1.saturating_sub(self.own.y0));
        let half = [h, h, w, w].map(|len| len.saturating_mul(self.width) / 2);
        let held = sides.iter().zip(half).filter(|&(&s, half)| s >= half.max(MIN_RING / 4)).count();
        match held {
            4 => Enclosure::Whole,
            3 => Enclosure::ThreeSides,
            _ => Enclosure::Open,
        }
    }
}

/// How far the ring's ground goes round the heap, and so which surface it can pin.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Enclosure {
    /// Every side: a quadratic interpolates across the heap.
    Whole,
    /// One side lacks ground (the image edge, a touching pile): the other three bands still span the
    /// heap's box from end to end, so a tilted plane is pinned at both ends of every line across it,
    /// but a quadratic's curvature would be a guess toward the open side (it bends a swell into a
    /// bowl there).
    ThreeSides,
    /// Two sides or more: any surface is an extrapolation across the heap; the ground plane stays.
    Open,
}

/// The box holding the ring around `own` (see [`apply`]).
pub(crate) fn ring_outer(own: Rect, (nx, ny): (u32, u32), reach: i32) -> Rect {
    Ring::around(own, nx, ny, reach).outer
}

/// Fits `surface` to the ring around the heap's cells `own` (`reach`: the toe region's width) and
/// subtracts it from every measured cell of `area`.
pub(crate) fn apply(
    cells: &mut [Cell],
    (nx, ny): (u32, u32),
    own: Rect,
    area: Rect,
    reach: i32,
    surface: BaseSurface,
) -> BaseFit {
    let ring = Ring::around(own, nx, ny, reach);
    let o = ring.outer;
    let (cx, cy) = (0.5 * (f64::from(o.x0) + f64::from(o.x1)), 0.5 * (f64::from(o.y0) + f64::from(o.y1)));
    let half = (0.5 * f64::from(o.x1.saturating_sub(o.x0).max(o.y1.saturating_sub(o.y0)))).max(1.0);
    let norm = |x: u32, y: u32| ((f64::from(x) + 0.5 - cx) / half, (f64::from(y) + 0.5 - cy) / half);
    let mut lowest = f64::MAX;
    ring.visit(cells, nx, |_, _, h| lowest = lowest.min(h));
    // The ring about the plane itself, trimmed at 3 sigma once like the surface below.
    let flat = Band { coef: [0.0; 6], lo_um: f64::MIN, hi_um: f64::MAX };
    let (all_rms, n) = residual_rms(cells, nx, ring, &norm, &flat);
    let (plane_rms_um, _) =
        residual_rms(cells, nx, ring, &norm, &Band { lo_um: -3.0 * all_rms, hi_um: 3.0 * all_rms, ..flat });
    let plane =
        BaseFit { surface: BaseSurface::Plane, rms_m: (plane_rms_um * 1e-6) as f32, ring_cells: n, sigma_mean_m: 0.0 };
    if n < MIN_RING {
        // Too little ground was scanned to judge the plane by (a base of `plane` scans the toe only).
        return BaseFit { rms_m: 0.0, ring_cells: 0, ..plane };
    }
    // A ring cut on one side pins only a tilted plane, and only auto takes that: a ring asked for by
    // name (a mosaic's, whose frames' image edges cut through it) stays the quadratic all round.
    let enclosure = ring.enclosure(cells, nx);
    let open = match enclosure {
        Enclosure::Whole => false,
        Enclosure::ThreeSides => surface != BaseSurface::Auto,
        Enclosure::Open => true,
    };
    if open {
        return plane;
    }
    let linear = enclosure == Enclosure::ThreeSides;
    let params = if linear { 3.0 } else { 6.0 };
    let coef = match surface {
        BaseSurface::Plane => return plane,
        BaseSurface::Triangulated => {
            // The ring's outliers (a neighbour's toe, a machine) are judged against the trimmed
            // quadratic: a sector of a few cells cannot judge its own. Only a whole ring gets here
            // (one open on a side is open for every base but auto), so it is the quadratic.
            let Some((coef, rms)) = trimmed_fit(cells, nx, ring, &norm, false) else { return plane };
            let band = Band { coef, lo_um: -3.0 * rms, hi_um: 3.0 * rms };
            let ground = |x: u32, y: u32, h: f64| {
                let (u, v) = norm(x, y);
                band.residual(u, v, h).is_some()
            };
            return tin::apply(cells, nx, ring, area, &ground).unwrap_or(plane);
        }
        BaseSurface::Lowest => [lowest, 0.0, 0.0, 0.0, 0.0, 0.0],
        BaseSurface::Ring | BaseSurface::Auto => {
            let Some((coef, rms)) = trimmed_fit(cells, nx, ring, &norm, linear) else { return plane };
            let band = Band { coef, lo_um: -3.0 * rms, hi_um: 3.0 * rms };
            let (rms_um, used) = residual_rms(cells, nx, ring, &norm, &band);
            // The surface's terms averaged over the heap's cells: its mean under the heap is their
            // dot product with the coefficients.
            let (mut mean_terms, mut count) = ([0.0f64; 6], 0u32);
            for (y, rows) in (area.y0..area.y1).zip(area.rows(nx)) {
                let Some(row) = cells.get(rows) else { continue };
                for (x, c) in (area.x0..area.x1).zip(row.iter()) {
                    if c.samples() > 0 {
                        let (u, v) = norm(x, y);
                        for (m, t) in mean_terms.iter_mut().zip(terms(u, v).iter()) {
                            *m += t;
                        }
                        count = count.saturating_add(1);
                    }
                }
            }
            for m in &mut mean_terms {
                *m /= f64::from(count.max(1));
            }
            let at_ring_um = surface_sigma_um(cells, nx, ring, &norm, &band, rms_um, used, params);
            let lev = leverage(cells, nx, ring, &norm, &band, linear, mean_terms, (used, params));
            let sigma_um = at_ring_um * math::sqrt_f64(lev);
            // Auto keeps the plane unless the surface moves the base under the heap by more than
            // two of its sigmas at the ring: on flat ground the two agree within noise, and the
            // plane's error is the smaller there (it has no curvature to get wrong). The test is
            // against the sigma where the ring was measured, not the larger one under the heap: on
            // a swelling yard the plane's error is a bias the ring does not have, and a threshold
            // that grew with the leverage would hand more heaps to that bias (seen on
            // field-three-15m: -0.5 % on the ring, -2.3 % on the plane). The surface's sigma (or
            // what it moved the base by, if more) stays in the plane's: the ring could not tell the
            // plane from the ground under the heap any better than that, so the sigma does not
            // prefer the plane, only the error does.
            if surface == BaseSurface::Auto {
                let shift_um =
                    if count > 0 { mean_terms.iter().zip(coef.iter()).map(|(a, b)| a * b).sum::<f64>() } else { 0.0 };
                if shift_um.abs() < 2.0 * at_ring_um {
                    return BaseFit { sigma_mean_m: shift_um.abs().max(sigma_um) * 1e-6, ..plane };
                }
            }
            return subtract(cells, nx, area, &norm, &coef, BaseSurface::Ring, rms_um, used, sigma_um);
        }
    };
    let (rms_um, used) = residual_rms(cells, nx, ring, &norm, &flat_at(coef));
    // The lowest cell carries all of one cell's variance.
    subtract(cells, nx, area, &norm, &coef, surface, rms_um, used, rms_um)
}

/// Least squares over the ring, then again twice without what lies beyond 3 sigma of that (a
/// neighbour's toe reaching into the ring, a machine, a ditch): the quadratic (the tilted plane when
/// `linear`) and the RMS of all the ring's residuals about it.
fn trimmed_fit(
    cells: &[Cell],
    nx: u32,
    ring: Ring,
    norm: &impl Fn(u32, u32) -> (f64, f64),
    linear: bool,
) -> Option<([f64; 6], f64)> {
    let mut coef = normal_equations(cells, nx, ring, norm, None, linear).and_then(solve)?;
    for _ in 0..2 {
        let rms = residual_rms(cells, nx, ring, norm, &flat_at(coef)).0;
        match normal_equations(cells, nx, ring, norm, Some(&Band { coef, lo_um: -3.0 * rms, hi_um: 3.0 * rms }), linear)
            .and_then(solve)
        {
            Some(c) => coef = c,
            None => break,
        }
    }
    Some((coef, residual_rms(cells, nx, ring, norm, &flat_at(coef)).0))
}

/// All residuals about `coef`.
fn flat_at(coef: [f64; 6]) -> Band {
    Band { coef, lo_um: f64::MIN, hi_um: f64::MAX }
}

/// A fitted surface and the band of residuals (micrometres) that count as ground.
struct Band {
    coef: [f64; 6],
    lo_um: f64,
    hi_um: f64,
}

impl Band {
    /// The residual of height `h` at normalised (u, v), when inside the band.
    fn residual(&self, u: f64, v: f64, h: f64) -> Option<f64> {
        let r = h - terms(u, v).iter().zip(self.coef.iter()).map(|(a, b)| a * b).sum::<f64>();
        (r >= self.lo_um && r <= self.hi_um).then_some(r)
    }
}

/// The 1-sigma of a fitted surface's mean under the heap, micrometres.
///
/// With independent cells that is one cell's residual over the samples per parameter. A ring's
/// cells are not independent: stereo noise is shared over the matcher's block, a neighbour's skirt
/// or a swell the surface cannot follow lifts a whole stretch of the ring, and the surface's
/// constant and curvature follow such stretches into the middle. So the ring is also cut into the
/// triangulated base's sectors, and the scatter of their mean residuals about the surface (over
/// the sectors left after the parameters) taken as the variance of one sector's mean: the sigma is
/// the larger of the two readings.
#[allow(clippy::too_many_arguments)]
fn surface_sigma_um(
    cells: &[Cell],
    nx: u32,
    ring: Ring,
    norm: &impl Fn(u32, u32) -> (f64, f64),
    band: &Band,
    rms_um: f64,
    used: u32,
    params: f64,
) -> f64 {
    let white = rms_um * math::sqrt_f64(params / f64::from(used.max(1)));
    let mut sum = [0.0f64; tin::K];
    let mut n = [0u32; tin::K];
    ring.visit(cells, nx, |x, y, h| {
        let (u, v) = norm(x, y);
        if let Some(r) = band.residual(u, v, h) {
            let k = tin::sector(&ring, x, y);
            if let (Some(s), Some(c)) = (sum.get_mut(k), n.get_mut(k)) {
                *s += r;
                *c = c.saturating_add(1);
            }
        }
    });
    let (mut ss, mut sectors) = (0.0f64, 0u32);
    for (s, &c) in sum.iter().zip(n.iter()) {
        if c >= tin::MIN_CELLS {
            let m = s / f64::from(c);
            ss += m * m;
            sectors = sectors.saturating_add(1);
        }
    }
    let free = f64::from(sectors) - params;
    if free < 1.0 {
        return white;
    }
    let shared = math::sqrt_f64(ss / free * params / f64::from(sectors));
    white.max(shared)
}

/// Subtracts the surface `coef` from every measured cell of `area`; the fit's report.
#[allow(clippy::too_many_arguments)]
fn subtract(
    cells: &mut [Cell],
    nx: u32,
    area: Rect,
    norm: &impl Fn(u32, u32) -> (f64, f64),
    coef: &[f64; 6],
    surface: BaseSurface,
    rms_um: f64,
    used: u32,
    sigma_mean_um: f64,
) -> BaseFit {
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

/// RMS of the ring's cells inside `band` about its surface, micrometres, and the cells counted.
fn residual_rms(
    cells: &[Cell],
    nx: u32,
    ring: Ring,
    norm: &impl Fn(u32, u32) -> (f64, f64),
    band: &Band,
) -> (f64, u32) {
    let (mut n, mut s) = (0u32, 0.0f64);
    ring.visit(cells, nx, |x, y, h| {
        let (u, v) = norm(x, y);
        if let Some(r) = band.residual(u, v, h) {
            n = n.saturating_add(1);
            s += r * r;
        }
    });
    (if n > 0 { math::sqrt_f64(s / f64::from(n)) } else { 0.0 }, n)
}

/// The normal equations of the least-squares quadratic over the ring (with `trim`, only its cells
/// inside that band; with `linear`, a tilted plane: the quadratic terms held at zero), the ring's
/// heights in the last column; `None` with too few cells. [`solve`] gives the surface.
fn normal_equations(
    cells: &[Cell],
    nx: u32,
    ring: Ring,
    norm: &impl Fn(u32, u32) -> (f64, f64),
    trim: Option<&Band>,
    linear: bool,
) -> Option<[[f64; 7]; 6]> {
    let mut a = [[0.0f64; 7]; 6];
    let mut n = 0u32;
    ring.visit(cells, nx, |x, y, h| {
        let (u, v) = norm(x, y);
        let t = terms(u, v);
        if trim.is_some_and(|b| b.residual(u, v, h).is_none()) {
            return;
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
    if linear {
        // Rows 3-5 become x_k = 0: with those coefficients zero, rows 0-2 are the plane's own normal
        // equations.
        for (k, row) in a.iter_mut().enumerate().skip(3) {
            *row = [0.0; 7];
            if let Some(e) = row.get_mut(k) {
                *e = 1.0;
            }
        }
    }
    Some(a)
}

/// How much more a fitted surface's error weighs under the heap than on the ring it was fitted to:
/// `g' (X'X)^-1 g` for `g` the mean of the surface's terms over the heap's cells, against `p / n`,
/// its mean over the ring's own `n` cells (always exactly that). The heap lies inside its ring, where
/// a quadratic's constant and curvature are pinned only by the ring's width: on a thin ring they
/// trade against each other, and the surface's error in the middle exceeds what it is on the ring
/// (by a third on a heap of 10 cells with its ring 5-8 cells out; more on thinner rings). Never below
/// 1: the sector reading's scatter is taken as it is. 1 where it cannot be computed.
#[allow(clippy::too_many_arguments)]
fn leverage(
    cells: &[Cell],
    nx: u32,
    ring: Ring,
    norm: &impl Fn(u32, u32) -> (f64, f64),
    band: &Band,
    linear: bool,
    mean_terms: [f64; 6],
    (used, params): (u32, f64),
) -> f64 {
    let Some(mut a) = normal_equations(cells, nx, ring, norm, Some(band), linear) else { return 1.0 };
    for (k, (row, g)) in a.iter_mut().zip(mean_terms.iter()).enumerate() {
        if let Some(last) = row.last_mut() {
            // The plane's held terms stay zero (their rows say x_k = 0).
            *last = if linear && k >= 3 { 0.0 } else { *g };
        }
    }
    let Some(x) = solve(a) else { return 1.0 };
    let quad: f64 = x.iter().zip(mean_terms.iter()).map(|(a, b)| a * b).sum();
    let ratio = quad * f64::from(used) / params;
    if ratio.is_finite() && ratio > 1.0 { ratio } else { 1.0 }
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

/// The triangulated base: sectors of the ring as the vertices of a polygon around the pile, cut into
/// triangles by ear clipping (the best-shaped ear first, as a Delaunay triangulation would favour),
/// the base linear on each triangle. Fixed-size arrays: no allocation.
mod tin {
    use super::{BaseFit, BaseSurface, Cell, Rect, Ring};
    use crate::math;

    /// Sectors along the ring (eight a side of its box).
    pub(super) const K: usize = 32;
    /// A sector with fewer cells than this is no vertex; fewer vertices than `MIN_V` and there is no
    /// surface.
    pub(super) const MIN_CELLS: u32 = 3;
    const MIN_V: usize = 6;

    #[derive(Clone, Copy, Default)]
    struct Sector {
        n: u32,
        x: f64,
        y: f64,
        h: f64,
        hh: f64,
    }

    /// Where along the ring's box a cell lies, 0..K: the box scaled to a square, the cell's
    /// direction from the centre met with the square's edge, the perimeter split evenly. Divisions
    /// and comparisons only (no trigonometry): the same sector on every target.
    pub(super) fn sector(ring: &Ring, x: u32, y: u32) -> usize {
        let o = ring.own;
        let (cx, cy) = (0.5 * (f64::from(o.x0) + f64::from(o.x1)), 0.5 * (f64::from(o.y0) + f64::from(o.y1)));
        let (hw, hh) = (
            (0.5 * f64::from(o.x1.saturating_sub(o.x0))).max(0.5),
            (0.5 * f64::from(o.y1.saturating_sub(o.y0))).max(0.5),
        );
        let (dx, dy) = ((f64::from(x) + 0.5 - cx) / hw, (f64::from(y) + 0.5 - cy) / hh);
        let m = dx.abs().max(dy.abs()).max(1e-12);
        let (sx, sy) = (dx / m, dy / m);
        // Perimeter parameter t in [0, 8): bottom edge (y = -1) left to right, right edge upward, top
        // edge right to left, left edge downward.
        let t = if sy <= -1.0 && sx < 1.0 {
            sx + 1.0
        } else if sx >= 1.0 && sy < 1.0 {
            3.0 + sy
        } else if sy >= 1.0 && sx > -1.0 {
            5.0 - sx
        } else {
            7.0 - sy
        };
        let k = (t * (K as f64 / 8.0)) as usize;
        k.min(K - 1)
    }

    fn gather(cells: &[Cell], nx: u32, ring: &Ring, ground: &dyn Fn(u32, u32, f64) -> bool) -> [Sector; K] {
        let mut s = [Sector::default(); K];
        ring.visit(cells, nx, |x, y, h| {
            if !ground(x, y, h) {
                return;
            }
            let k = sector(ring, x, y);
            if let Some(e) = s.get_mut(k) {
                e.n = e.n.saturating_add(1);
                e.x += f64::from(x) + 0.5;
                e.y += f64::from(y) + 0.5;
                e.h += h;
                e.hh += h * h;
            }
        });
        s
    }

    fn cross(o: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    }

    /// Barycentric coordinates of `p` in triangle (a, b, c).
    fn bary(p: [f64; 2], a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> [f64; 3] {
        let d = cross(a, b, c);
        if d == 0.0 {
            return [-1.0; 3];
        }
        [cross(p, b, c) / d, cross(a, p, c) / d, cross(a, b, p) / d]
    }

    /// The triangles (vertex indices) of the polygon `v` (counter-clockwise), by ear clipping; the
    /// number made. 0 when the polygon has no ear (degenerate).
    fn triangulate(v: &[[f64; 2]], out: &mut [[usize; 3]; K]) -> usize {
        let mut idx = [0usize; K];
        let mut m = v.len().min(K);
        for (i, e) in idx.iter_mut().enumerate().take(m) {
            *e = i;
        }
        let at = |i: usize| v.get(i).copied().unwrap_or([0.0, 0.0]);
        let ix = |idx: &[usize; K], j: usize| idx.get(j).copied().unwrap_or(0);
        let mut made = 0;
        while m > 3 {
            // The best-shaped ear: area over the sum of squared sides (equilateral is best).
            let mut best: Option<(usize, f64)> = None;
            for j in 0..m {
                let (ia, ib, ic) = (ix(&idx, (j + m - 1) % m), ix(&idx, j), ix(&idx, (j + 1) % m));
                let (a, b, c) = (at(ia), at(ib), at(ic));
                let area2 = cross(a, b, c);
                if area2 <= 0.0 {
                    continue;
                }
                let inside = (0..m).map(|q| ix(&idx, q)).filter(|&q| q != ia && q != ib && q != ic).any(|q| {
                    let l = bary(at(q), a, b, c);
                    l.iter().all(|&x| x >= 0.0)
                });
                if inside {
                    continue;
                }
                let sq = |p: [f64; 2], q: [f64; 2]| (p[0] - q[0]) * (p[0] - q[0]) + (p[1] - q[1]) * (p[1] - q[1]);
                let quality = area2 / (sq(a, b) + sq(b, c) + sq(c, a));
                if best.is_none_or(|(_, q)| quality > q) {
                    best = Some((j, quality));
                }
            }
            let Some((j, _)) = best else { return 0 };
            if let Some(t) = out.get_mut(made) {
                *t = [ix(&idx, (j + m - 1) % m), ix(&idx, j), ix(&idx, (j + 1) % m)];
            }
            made += 1;
            // Drop the ear's tip.
            if let Some(tail) = idx.get_mut(j..m) {
                tail.rotate_left(1);
            }
            m -= 1;
        }
        if let Some(t) = out.get_mut(made) {
            *t = [ix(&idx, 0), ix(&idx, 1), ix(&idx, 2)];
        }
        made + 1
    }

    /// Fits the triangulated base to the ring and subtracts it from every measured cell of `area`;
    /// `None` (the caller keeps the plane) where too few sectors hold ground to make a polygon.
    /// `ground`: whether a ring cell is ground (not an outlier) by the caller's judgement.
    pub(super) fn apply(
        cells: &mut [Cell],
        nx: u32,
        ring: Ring,
        area: Rect,
        ground: &dyn Fn(u32, u32, f64) -> bool,
    ) -> Option<BaseFit> {
        let sec = gather(cells, nx, &ring, ground);
        let mut place = [[0.0f64; 2]; K];
        let mut height = [0.0f64; K];
        let mut of_sector = [0usize; K];
        let mut nv = 0usize;
        for (k, s) in sec.iter().enumerate().filter(|(_, s)| s.n >= MIN_CELLS) {
            let n = f64::from(s.n);
            if let (Some(p), Some(h), Some(o)) = (place.get_mut(nv), height.get_mut(nv), of_sector.get_mut(k)) {
                *p = [s.x / n, s.y / n];
                *h = s.h / n;
                *o = nv;
            }
            nv += 1;
        }
        if nv < MIN_V {
            return None;
        }
        // Sectors run along the box's perimeter one way round; make the polygon counter-clockwise.
        let poly = place.get(..nv)?;
        let pt = |i: usize| poly.get(i % nv).copied().unwrap_or([0.0, 0.0]);
        let area2: f64 = (0..nv).map(|i| cross([0.0, 0.0], pt(i), pt(i + 1))).sum();
        let mut order = [0usize; K];
        for (i, o) in order.iter_mut().enumerate().take(nv) {
            *o = if area2 >= 0.0 { i } else { nv - 1 - i };
        }
        let mut v = [[0.0f64; 2]; K];
        for (e, &o) in v.iter_mut().zip(order.iter()).take(nv) {
            *e = pt(o);
        }
        let vx = |i: usize| v.get(i).copied().unwrap_or([0.0, 0.0]);
        let mut tris = [[0usize; 3]; K];
        let nt = triangulate(v.get(..nv)?, &mut tris);
        if nt == 0 {
            return None;
        }
        // The base at a place: linear on the triangle holding it (or, outside the polygon, on the one
        // it is least outside of), with the weight each vertex (by its sector's index) carries.
        let base = |p: [f64; 2]| {
            let mut best = (f64::MIN, [0usize; 3], [0.0f64; 3]);
            for t in tris.iter().take(nt) {
                let l = bary(p, vx(t[0]), vx(t[1]), vx(t[2]));
                let worst = l[0].min(l[1]).min(l[2]);
                if worst > best.0 {
                    best = (worst, *t, l);
                }
            }
            let (_, t, l) = best;
            let mut b = 0.0f64;
            let mut w = [(0usize, 0.0f64); 3];
            for ((&vi, &li), wi) in t.iter().zip(l.iter()).zip(w.iter_mut()) {
                let i = order.get(vi).copied().unwrap_or(0);
                b += li * height.get(i).copied().unwrap_or(0.0);
                *wi = (i, li);
            }
            (b, w)
        };
        // The ring's residuals about the base, per vertex (the sector's cells inside its 3 sigma):
        // the reported fit and each vertex's uncertainty.
        let mut res = [(0u32, 0.0f64); K];
        ring.visit(cells, nx, |x, y, h| {
            let k = sector(&ring, x, y);
            if !ground(x, y, h) || sec.get(k).is_none_or(|s| s.n < MIN_CELLS) {
                return;
            }
            let r = h - base([f64::from(x) + 0.5, f64::from(y) + 0.5]).0;
            if let Some(e) = of_sector.get(k).and_then(|&i| res.get_mut(i)) {
                e.0 = e.0.saturating_add(1);
                e.1 += r * r;
            }
        });
        let mut weight = [0.0f64; K];
        let mut count = 0u32;
        for (y, rows) in (area.y0..area.y1).zip(area.rows(nx)) {
            let Some(row) = cells.get_mut(rows) else { continue };
            for (x, c) in (area.x0..area.x1).zip(row.iter_mut()) {
                if c.samples() == 0 {
                    continue;
                }
                let (b, w) = base([f64::from(x) + 0.5, f64::from(y) + 0.5]);
                for (i, li) in w {
                    if let Some(e) = weight.get_mut(i) {
                        *e += li;
                    }
                }
                c.acc_um = c.acc_um.saturating_sub(math::round_i64(b));
                count = count.saturating_add(1);
            }
        }
        let n = f64::from(count.max(1));
        // Each vertex is its sector's mean: its variance is the sector's residual variance over its
        // cells; the base's mean under the pile weighs them by the share each carries.
        let var_mean: f64 = weight
            .iter()
            .zip(res.iter())
            .take(nv)
            .map(|(w, &(k, ss))| {
                let k = f64::from(k.max(1));
                (w / n) * (w / n) * (ss / k) / k
            })
            .sum();
        let (used, ss) = res.iter().take(nv).fold((0u32, 0.0f64), |(a, b), &(k, s)| (a.saturating_add(k), b + s));
        let rms_um = math::sqrt_f64(ss / f64::from(used.max(1)));
        Some(BaseFit {
            surface: BaseSurface::Triangulated,
            rms_m: (rms_um * 1e-6) as f32,
            ring_cells: used,
            sigma_mean_m: math::sqrt_f64(var_mean) * 1e-6,
        })
    }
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

    const OWN: Rect = Rect { x0: 15, y0: 15, x1: 25, y1: 25 };

    #[test]
    fn the_ring_base_follows_a_swell_under_the_heap() {
        let swell = |x: f64, y: f64| 3.0e5 - 400.0 * ((x - 20.0).powi(2) + (y - 18.0).powi(2));
        let (mut cells, area) = yard(swell);
        let fit = apply(&mut cells, (40, 40), OWN, area, 4, BaseSurface::Ring);
        assert_eq!(fit.surface, BaseSurface::Ring);
        assert!(fit.rms_m < 1e-5, "{fit:?}");
        // Every heap cell stands its metre above the swell, not above the plane.
        for c in cells.iter().filter(|c| c.has(F_HEAP)) {
            assert!((c.acc_um - 1_000_000).abs() <= 2, "{}", c.acc_um);
        }
        // The plane keeps the swell in the heap and says how far the ring is from flat.
        let (mut cells, area) = yard(swell);
        let fit = apply(&mut cells, (40, 40), OWN, area, 4, BaseSurface::Plane);
        assert_eq!(fit.surface, BaseSurface::Plane);
        assert!(fit.rms_m > 0.05 && cells.iter().filter(|c| c.has(F_HEAP)).all(|c| c.acc_um > 1_100_000));
    }

    /// The ring's sigma is the scatter its quadratic really has under the heap: white noise of a
    /// centimetre per cell, 400 draws, the base's mean over the heap's region against the sigma each
    /// draw reported. The quadratic's error in the middle is larger than on the ring it was fitted
    /// to (here by a third), so a sigma taken as if it were the ring's own undercounts it.
    #[test]
    fn the_ring_sigma_is_the_scatter_under_the_heap() {
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut gauss = move || {
            // Sum of 12 uniforms less 6: unit variance, close enough to normal for a scatter.
            let mut s = -6.0;
            for _ in 0..12 {
                state = state.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
                s += (state >> 11) as f64 / (1u64 << 53) as f64;
            }
            s
        };
        let region = Rect { x0: 13, y0: 13, x1: 27, y1: 27 };
        let (mut sum, mut sum2, mut sigma, draws) = (0.0f64, 0.0f64, 0.0f64, 400);
        for _ in 0..draws {
            let noise: Vec<f64> = (0..1600).map(|_| 1.0e4 * gauss()).collect();
            let (mut cells, _) = yard(|x, y| noise[(y as usize) * 40 + x as usize]);
            let truth: Vec<i64> = cells.iter().map(|c| c.acc_um).collect();
            let fit = apply(&mut cells, (40, 40), OWN, region, 4, BaseSurface::Ring);
            assert_eq!(fit.surface, BaseSurface::Ring);
            // What the base took off, averaged over the region's cells: the base's mean there.
            let (mut b, mut n) = (0.0f64, 0.0f64);
            for y in region.y0..region.y1 {
                for x in region.x0..region.x1 {
                    let i = (y * 40 + x) as usize;
                    b += (truth[i] - cells[i].acc_um) as f64;
                    n += 1.0;
                }
            }
            let m = b / n;
            sum += m;
            sum2 += m * m;
            sigma += fit.sigma_mean_m * 1e6;
        }
        let d = f64::from(draws);
        let scatter = (sum2 / d - (sum / d).powi(2)).sqrt();
        let said = sigma / d;
        assert!(
            said > 0.85 * scatter && said < 1.3 * scatter,
            "the base under the heap scatters by {scatter:.0} um; its sigma says {said:.0} um"
        );
    }

    /// Auto takes the ring only where it moves the base beyond its own noise.
    #[test]
    fn auto_takes_the_ring_on_a_swell_and_the_plane_on_flat_ground() {
        let swell = |x: f64, y: f64| 3.0e5 - 400.0 * ((x - 20.0).powi(2) + (y - 18.0).powi(2));
        let (mut cells, area) = yard(swell);
        assert_eq!(apply(&mut cells, (40, 40), OWN, area, 4, BaseSurface::Auto).surface, BaseSurface::Ring);
        // Flat ground with a centimetre of noise that no surface explains.
        let noise = |x: f64, y: f64| 1.0e4 * ((x * 12.9898 + y * 78.233).sin() * 43_758.545).fract();
        let (mut cells, area) = yard(noise);
        let before: Vec<i64> = cells.iter().map(|c| c.acc_um).collect();
        assert_eq!(apply(&mut cells, (40, 40), OWN, area, 4, BaseSurface::Auto).surface, BaseSurface::Plane);
        assert!(cells.iter().zip(&before).all(|(c, b)| c.acc_um == *b), "the plane leaves the cells as they were");
    }

    /// The triangulated base reproduces a tilted plane exactly, follows a swell, and trims a
    /// neighbour's toe out of a sector.
    #[test]
    fn the_triangulated_base_passes_through_the_toe() {
        let tilt = |x: f64, y: f64| 2.0e4 * x - 1.5e4 * y + 3.0e5;
        let (mut cells, area) = yard(tilt);
        let fit = apply(&mut cells, (40, 40), OWN, area, 4, BaseSurface::Triangulated);
        assert_eq!(fit.surface, BaseSurface::Triangulated);
        assert!(fit.rms_m < 1e-6 && fit.ring_cells > 100, "{fit:?}");
        for c in cells.iter().filter(|c| c.has(F_HEAP)) {
            assert!((c.acc_um - 1_000_000).abs() <= 2, "a plane is reproduced: {}", c.acc_um);
        }
        // A swell under the heap: the triangulated base, linear between the toe's sectors, follows
        // most of it (the plane none); over a smooth dome the quadratic ring does better still, since
        // a surface linear between the toe's points cuts under the dome's crown.
        let swell = |x: f64, y: f64| 3.0e5 - 400.0 * ((x - 20.0).powi(2) + (y - 18.0).powi(2));
        let err = |surface| {
            let (mut cells, area) = yard(swell);
            let _ = apply(&mut cells, (40, 40), OWN, area, 4, surface);
            let heap: Vec<i64> = cells.iter().filter(|c| c.has(F_HEAP)).map(|c| c.acc_um - 1_000_000).collect();
            (heap.iter().sum::<i64>() as f64 / heap.len() as f64).abs()
        };
        let (tin, plane) = (err(BaseSurface::Triangulated), err(BaseSurface::Plane));
        assert!(tin < 0.5 * plane, "triangulated {tin} um, plane {plane} um off under the heap");
        // A sector's outlier (a neighbour's toe in the ring) is trimmed.
        let (mut cells, area) = yard(|_, _| 0.0);
        for x in 8..12u32 {
            cells[(20 * 40 + x) as usize].acc_um = 5.0e5 as i64;
        }
        let fit = apply(&mut cells, (40, 40), OWN, area, 4, BaseSurface::Triangulated);
        assert!(cells.iter().filter(|c| c.has(F_HEAP)).all(|c| (c.acc_um - 1_000_000).abs() <= 2), "{fit:?}");
        assert!(fit.rms_m < 1e-6, "the outliers are not ground: {fit:?}");
    }

    /// A ring cut on one side (the image edge, a touching pile) pins a tilted plane for auto,
    /// reproduced exactly, and no curvature; cut on two, the ground plane stays.
    #[test]
    fn a_ring_open_on_one_side_fits_a_tilted_plane() {
        let tilt = |x: f64, y: f64| 2.0e4 * x - 1.5e4 * y + 3.0e5;
        let (mut cells, area) = yard(tilt);
        for y in 0..40usize {
            for c in cells[y * 40..y * 40 + 10].iter_mut() {
                c.clear_samples();
            }
        }
        let ring = Ring::around(OWN, 40, 40, 4);
        assert!(ring.enclosure(&cells, 40) == Enclosure::ThreeSides);
        let cut = cells.clone();
        let fit = apply(&mut cells, (40, 40), OWN, area, 4, BaseSurface::Auto);
        assert_eq!(fit.surface, BaseSurface::Ring);
        assert!(fit.rms_m < 1e-6, "{fit:?}");
        for c in cells.iter().filter(|c| c.has(F_HEAP)) {
            assert!((c.acc_um - 1_000_000).abs() <= 2, "a tilted plane is reproduced: {}", c.acc_um);
        }
        // The ring asked for by name is the quadratic all round, or the plane.
        let mut cells = cut;
        assert_eq!(apply(&mut cells, (40, 40), OWN, area, 4, BaseSurface::Ring).surface, BaseSurface::Plane);
        let (mut cells, area) = yard(tilt);
        for (i, c) in cells.iter_mut().enumerate() {
            if i % 40 < 10 || i / 40 < 10 {
                c.clear_samples();
            }
        }
        assert_eq!(apply(&mut cells, (40, 40), OWN, area, 4, BaseSurface::Auto).surface, BaseSurface::Plane);
    }

    /// A stretch of the ring lifted together (shared stereo noise, a neighbour's skirt) moves the
    /// surface under the heap far more than its cells' scatter says: the sigma counts the sectors.
    #[test]
    fn a_lifted_stretch_of_the_ring_widens_the_base_sigma() {
        let noise = |x: f64, y: f64| 2.0e3 * ((x * 12.9898 + y * 78.233).sin() * 43_758.545).fract();
        let lifted = |x: f64, y: f64| noise(x, y) + if y < 10.0 && x < 20.0 { 2.0e4 } else { 0.0 };
        let (mut cells, area) = yard(lifted);
        let fit = apply(&mut cells, (40, 40), OWN, area, 4, BaseSurface::Ring);
        assert_eq!(fit.surface, BaseSurface::Ring);
        let white = f64::from(fit.rms_m) * (6.0 / f64::from(fit.ring_cells)).sqrt();
        assert!(
            fit.sigma_mean_m > 2.0 * white,
            "sigma {} m against {} m for independent cells",
            fit.sigma_mean_m,
            white
        );
        // Auto keeps the plane on flat noise, but not with a zero sigma: the ring's stays in it.
        let (mut cells, area) = yard(noise);
        let fit = apply(&mut cells, (40, 40), OWN, area, 4, BaseSurface::Auto);
        assert_eq!(fit.surface, BaseSurface::Plane);
        assert!(fit.sigma_mean_m > 0.0, "{fit:?}");
    }

    #[test]
    fn a_thin_ring_falls_back_to_the_plane() {
        let (mut cells, area) = yard(|_, _| 0.0);
        let fit = apply(&mut cells, (40, 40), OWN, area, 100, BaseSurface::Ring);
        assert_eq!((fit.surface, fit.ring_cells), (BaseSurface::Plane, 0));
    }

    #[test]
    fn the_lowest_base_is_level_with_the_lowest_ring_cell() {
        let (mut cells, area) = yard(|x, _| 1000.0 * x);
        let fit = apply(&mut cells, (40, 40), OWN, area, 4, BaseSurface::Lowest);
        assert_eq!(fit.surface, BaseSurface::Lowest);
        // The ring is 5 to 8 cells beyond the heap's box: its lowest cell is at x = 15 - 8.
        let heap_first = cells[(20 * 40 + 15) as usize].acc_um;
        assert_eq!(heap_first, 1_000_000 + 15_000 - 7_000);
    }
}
