//! The footprint of a pile larger than the view, mapped cell by cell in local NED from what a
//! pattern's views show of it, so the pattern's stops go where the pile is.
//!
//! A box would do for a round pile seen square on. It does not for a windrow lying across the
//! heading: the box of a view's raised region, turned into local NED and boxed again, is twice as
//! wide as the windrow, and a grid over that box (and over the box's box in the heading frame) had
//! the SITL's `long-windrow` fly 80 to 100 stops, most of them over bare yard, and give up at its
//! time bound. Cells keep the pile's own shape, and later, nearer views outvote earlier ones.

use crate::perception::SurfaceFoot;
use std::collections::BTreeMap;

/// Votes a cell can hold either way: a few nearer views overturn what a far one said.
const MAX_VOTES: i8 = 3;

/// The pile's cells as the views voted them: raised (the pile's) or ground.
#[derive(Debug, Clone)]
pub struct PileMap {
    cell_m: f64,
    /// Per cell (north, east index): the views that saw it raised minus those that saw it ground,
    /// within +-`MAX_VOTES`. A `BTreeMap`: the same votes give the same stops on every run.
    votes: BTreeMap<(i32, i32), i8>,
    /// Where the pile was when the pattern began: its cells are those connected to the raised cell
    /// nearest to here (a neighbouring heap that the views also see is not the pile).
    seed_ned_m: [f64; 2],
    /// Feet outside this box (local NED, min then max) are not mapped: beyond the distance bound.
    bound_ned_m: Option<[[f64; 2]; 2]>,
    /// The pile's cells, as of the last vote.
    pile: Vec<(i32, i32)>,
}

impl PileMap {
    pub fn new(cell_m: f64, seed_ned_m: [f64; 2], bound_ned_m: Option<[[f64; 2]; 2]>) -> Self {
        Self { cell_m: cell_m.max(0.1), votes: BTreeMap::new(), seed_ned_m, bound_ned_m, pile: Vec::new() }
    }

    pub fn cell_m(&self) -> f64 {
        self.cell_m
    }

    fn cell_of(&self, ned_m: [f64; 2]) -> (i32, i32) {
        ((ned_m[0] / self.cell_m).floor() as i32, (ned_m[1] / self.cell_m).floor() as i32)
    }

    fn centre_of(&self, c: (i32, i32)) -> [f64; 2] {
        [(f64::from(c.0) + 0.5) * self.cell_m, (f64::from(c.1) + 0.5) * self.cell_m]
    }

    fn inside_bound(&self, ned_m: [f64; 2]) -> bool {
        self.bound_ned_m.is_none_or(|[lo, hi]| (0..2).all(|k| ned_m[k] >= lo[k] && ned_m[k] <= hi[k]))
    }

    /// A box taken as the pile's (what was known of it before any footprint): one vote per cell.
    pub fn assume_box(&mut self, b: [[f64; 2]; 2]) {
        let (lo, hi) = (self.cell_of(b[0]), self.cell_of(b[1]));
        for i in lo.0..=hi.0 {
            for j in lo.1..=hi.1 {
                if self.inside_bound(self.centre_of((i, j))) {
                    let v = self.votes.entry((i, j)).or_insert(0);
                    *v = (*v + 1).min(MAX_VOTES);
                }
            }
        }
        self.update_pile();
    }

    /// One view's footprint: each cell it shows gets one vote, raised or ground by the majority of
    /// its blocks there. Returns whether the pile's cells changed.
    pub fn vote(&mut self, feet: &[SurfaceFoot]) -> bool {
        let mut tally: BTreeMap<(i32, i32), (u32, u32)> = BTreeMap::new();
        for f in feet.iter().filter(|f| self.inside_bound(f.ned_m)) {
            let t = tally.entry(self.cell_of(f.ned_m)).or_insert((0, 0));
            if f.raised {
                t.0 += 1;
            } else {
                t.1 += 1;
            }
        }
        if tally.is_empty() {
            return false;
        }
        for (c, (raised, ground)) in tally {
            let v = self.votes.entry(c).or_insert(0);
            *v = if raised > ground { (*v + 1).min(MAX_VOTES) } else { (*v - 1).max(-MAX_VOTES) };
        }
        let before = std::mem::take(&mut self.pile);
        self.update_pile();
        before != self.pile
    }

    /// The raised cells connected (side or corner) to the one nearest the seed.
    fn update_pile(&mut self) {
        let raised = |c: &(i32, i32)| self.votes.get(c).is_some_and(|&v| v > 0);
        let d2 = |c: (i32, i32)| {
            let p = self.centre_of(c);
            (p[0] - self.seed_ned_m[0]).powi(2) + (p[1] - self.seed_ned_m[1]).powi(2)
        };
        let Some(start) =
            self.votes.iter().filter(|(_, v)| **v > 0).map(|(c, _)| *c).min_by(|a, b| d2(*a).total_cmp(&d2(*b)))
        else {
            self.pile.clear();
            return;
        };
        let mut seen = std::collections::BTreeSet::from([start]);
        let mut stack = vec![start];
        while let Some((i, j)) = stack.pop() {
            for di in -1..=1 {
                for dj in -1..=1 {
                    let n = (i + di, j + dj);
                    if raised(&n) && seen.insert(n) {
                        stack.push(n);
                    }
                }
            }
        }
        self.pile = seen.into_iter().collect();
    }

    /// The centres of the pile's cells, local NED.
    pub fn pile_ned_m(&self) -> Vec<[f64; 2]> {
        self.pile.iter().map(|&c| self.centre_of(c)).collect()
    }

    /// The box of the pile's cells (their edges), local NED; None before anything was raised.
    pub fn extent_ned_m(&self) -> Option<[[f64; 2]; 2]> {
        let h = self.cell_m / 2.0;
        self.pile_ned_m().into_iter().fold(None, |b, p| {
            let [lo, hi] = b.unwrap_or([[f64::MAX; 2], [f64::MIN; 2]]);
            Some([[lo[0].min(p[0] - h), lo[1].min(p[1] - h)], [hi[0].max(p[0] + h), hi[1].max(p[1] + h)]])
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Feet on a 0.25 m lattice over `[lo, hi]`, raised where `pile` says.
    fn view(lo: [f64; 2], hi: [f64; 2], pile: impl Fn([f64; 2]) -> bool) -> Vec<SurfaceFoot> {
        let mut out = Vec::new();
        let mut x = lo[0];
        while x <= hi[0] {
            let mut y = lo[1];
            while y <= hi[1] {
                out.push(SurfaceFoot { ned_m: [x, y], raised: pile([x, y]) });
                y += 0.25;
            }
            x += 0.25;
        }
        out
    }

    /// A diagonal band mapped as a band, not as its box; a neighbour apart from it left out; a
    /// wrong first view (too wide) outvoted by nearer ones; nothing past the bound.
    #[test]
    fn the_map_keeps_the_pile_own_shape() {
        // A band 4 m wide along the diagonal north-east, and a heap 6 m off it to the south-east.
        let band = |p: [f64; 2]| (p[0] - p[1]).abs() < 2.0 * 2f64.sqrt() && p[0] + p[1] < 40.0;
        let neighbour = |p: [f64; 2]| (p[0] - 14.0).hypot(p[1] - 2.0) < 1.5;
        let mut m = PileMap::new(0.5, [5.0, 5.0], Some([[-30.0, -30.0], [30.0, 18.0]]));
        assert!(m.vote(&view([-2.0, -2.0], [22.0, 22.0], |p| band(p) || neighbour(p))));
        let cells = m.pile_ned_m();
        let area = cells.len() as f64 * 0.25;
        // The band within the view's 24 m square: about 4 * 24 * sqrt 2 m^2 - its corners, far from
        // its box's 576.
        assert!(area > 100.0 && area < 150.0, "{area} m^2");
        assert!(cells.iter().all(|p| band(*p)), "only the band's cells, not the neighbour's");
        assert!(cells.iter().all(|p| p[1] <= 18.0 + 0.5), "none past the bound");
        // A first view that called a 2 m strip beside the band raised is outvoted by two more.
        let mut m = PileMap::new(0.5, [5.0, 5.0], None);
        let wide = |p: [f64; 2]| (p[0] - p[1]).abs() < 4.0 * 2f64.sqrt() && p[0] + p[1] < 40.0;
        m.vote(&view([-2.0, -2.0], [22.0, 22.0], wide));
        let first = m.pile_ned_m().len();
        m.vote(&view([-2.0, -2.0], [22.0, 22.0], band));
        m.vote(&view([-2.0, -2.0], [22.0, 22.0], band));
        assert!(m.pile_ned_m().len() * 3 < first * 2, "{} of {first} cells left", m.pile_ned_m().len());
        // Within a cell of the band: an edge cell is the majority of its feet.
        assert!(m.pile_ned_m().iter().all(|p| (p[0] - p[1]).abs() < 2.5 * 2f64.sqrt()));
        let e = m.extent_ned_m().unwrap();
        assert!(e[0][0] >= -2.5 && e[1][0] <= 22.5, "{e:?}");
    }
}
