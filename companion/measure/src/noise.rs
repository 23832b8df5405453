//! The depth noise's correlation, measured on a frame: how many neighbouring pixels share one
//! independent sample of it (`StereoNoise::correlated_px`, which the core's sigma counts).
//!
//! Block-matching stereo (SGBM, a ZED's) correlates neighbouring pixels' errors over its window, so
//! a mean over N pixels averages far fewer than N independent samples, and a sigma that counts N is
//! optimistic. Nothing about the camera says by how much; the frame does. Second differences of
//! inverse depth cancel any plane exactly (inverse depth is linear in the pixel on a plane) and a
//! heap's flank wherever it is locally planar. Taken at two scales, single pixels against the pixels
//! a block away and block means against their neighbouring blocks, they give the same variance per
//! pixel for independent noise; for noise correlated over a patch of c pixels the block means keep c
//! times more. Only ground pixels are used where a mask says which (a rough pile's own relief is not
//! noise), and a ratio within its own scatter of 1 is read as independent pixels.

/// Block side, pixels: well beyond a matcher's window (3-7 px), so pixels a block apart are
/// independent and blocks average many correlated patches.
const BLOCK_PX: usize = 16;
/// Fewer usable blocks than this and nothing is measured (1 is returned).
const MIN_BLOCKS: usize = 64;

/// How many pixels share one independent noise sample in this frame (1 for independent pixels, at
/// most a block's area). `ground_row(v, row)` writes row `v`'s inverse depths, 1/m, into `row`
/// (`width` long): finite and positive, or NaN where a pixel has no depth or is no ground (a heap's,
/// pit's or object's). A caller's loop over its own rows runs without a call or a check per pixel.
pub fn correlated_px(width: usize, height: usize, mut ground_row: impl FnMut(usize, &mut [f64])) -> f32 {
    let b = BLOCK_PX;
    // Each pixel is read once, into a ring of the last 2b + 1 rows (NaN where it has no usable
    // depth or is no ground): the pixel differences reach a block up and down, and a block's sum takes
    // its rows as they come.
    let ring_rows = 2 * b + 1;
    let mut ring = vec![f64::NAN; ring_rows * width];
    let (bw, bh) = (width / b, height / b);
    let mut means = vec![f64::NAN; bw * bh];
    let mut sums = vec![0.0f64; bw];
    // Every third pixel of every third row (below), reserved: grown by doubling it was megabytes.
    let mut px = Vec::with_capacity((width / 3 + 1) * (height / 3 + 1));
    for v in 0..height {
        let start = (v % ring_rows) * width;
        let Some(row) = ring.get_mut(start..start + width) else { break };
        ground_row(v, row);
        // Block means, of whole blocks only (a partial block's mean has another variance): a pixel
        // without depth makes its block's sum NaN.
        if v < bh * b {
            if v % b == 0 {
                sums.fill(0.0);
            }
            for (s, chunk) in sums.iter_mut().zip(row.chunks_exact(b)) {
                for &x in chunk {
                    *s += x;
                }
            }
            if v % b == b - 1
                && let Some(m) = means.get_mut((v / b) * bw..(v / b + 1) * bw)
            {
                for (m, s) in m.iter_mut().zip(&sums) {
                    *m = *s / (b * b) as f64;
                }
            }
        }
        // Pixels (every third on each axis: plenty, and a tenth of the work) against the four a block
        // away, for the pixel row a block above this one.
        if v >= 2 * b && (v - 2 * b).is_multiple_of(3) {
            let at = |r: usize| &ring[(r % ring_rows) * width..][..width];
            let (up, mid, down) = (at(v - 2 * b), at(v - b), at(v));
            for u in (b..width.saturating_sub(b)).step_by(3) {
                let e = mid[u] - (mid[u - b] + mid[u + b] + up[u] + down[u]) / 4.0;
                if !e.is_nan() {
                    px.push(e.abs());
                }
            }
        }
    }
    count_from(px, &means, bw, bh)
}

/// [`correlated_px`] of a frame in metres (`depth_m`, row-major, `width` wide; 0 or non-finite for
/// no depth) with its instance ids (`ids`, 0 = ground): what the flight companion measures its
/// hovers' noise with.
pub fn correlated_px_of_m(width: usize, height: usize, depth_m: &[f32], ids: &[u16]) -> f32 {
    correlated_px(width, height, |v, row| {
        let span = v * width..(v + 1) * width;
        let (Some(depth), Some(ids)) = (depth_m.get(span.clone()), ids.get(span)) else {
            row.fill(f64::NAN);
            return;
        };
        for ((x, &z), &id) in row.iter_mut().zip(depth).zip(ids) {
            let inv = 1.0 / f64::from(z);
            *x = if id == 0 && inv > 0.0 && inv.is_finite() { inv } else { f64::NAN };
        }
    })
}

/// The count from the two scales' differences: `px`, pixels against their neighbours a block away;
/// `means`, the `bw` x `bh` block means (NaN for a block with a pixel missing).
fn count_from(mut px: Vec<f64>, means: &[f64], bw: usize, bh: usize) -> f32 {
    let mut blocks = Vec::new();
    for j in 1..bh.saturating_sub(1) {
        for i in 1..bw.saturating_sub(1) {
            let m = |i: usize, j: usize| means[j * bw + i];
            let d = m(i, j) - (m(i - 1, j) + m(i + 1, j) + m(i, j - 1) + m(i, j + 1)) / 4.0;
            if d.is_finite() {
                blocks.push(d.abs());
            }
        }
    }
    if blocks.len() < MIN_BLOCKS || px.len() < 4 * MIN_BLOCKS {
        return 1.0;
    }
    let median = |v: &mut Vec<f64>| {
        let k = v.len() / 2;
        *v.select_nth_unstable_by(k, f64::total_cmp).1
    };
    let (mp, mb) = (median(&mut px), median(&mut blocks));
    // No pixel noise at all (a rendered, noise-free frame): nothing shared either.
    if mp.is_nan() || mp <= 0.0 {
        return 1.0;
    }
    let area = (BLOCK_PX * BLOCK_PX) as f64;
    let c = area * (mb / mp).powi(2);
    // A squared median of N Gaussian samples scatters by about 2.3 / sqrt(N) of itself: within three
    // of that of 1, the pixels are as good as independent (and the lab's white noise keeps its sigma).
    let scatter = 2.3 / (blocks.len() as f64).sqrt();
    if c <= 1.0 + 3.0 * scatter { 1.0 } else { c.min(area) as f32 }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rows for [`correlated_px`] from a pixel's inverse depth and whether it is ground.
    fn rows(
        width: usize,
        inv_depth: impl Fn(usize) -> Option<f64>,
        ground: impl Fn(usize) -> bool,
    ) -> impl FnMut(usize, &mut [f64]) {
        move |v, row| {
            for (u, x) in row.iter_mut().enumerate() {
                let i = v * width + u;
                *x = inv_depth(i).filter(|x| ground(i) && *x > 0.0 && x.is_finite()).unwrap_or(f64::NAN);
            }
        }
    }

    /// The pixel-by-pixel reading this module had before its ring of rows: the same differences.
    fn reference(
        width: usize,
        height: usize,
        inv_depth: impl Fn(usize) -> Option<f64>,
        ground: impl Fn(usize) -> bool,
    ) -> f32 {
        let b = BLOCK_PX;
        let inv = |u: usize, v: usize| {
            let i = v * width + u;
            if !ground(i) {
                return None;
            }
            inv_depth(i).filter(|x| *x > 0.0 && x.is_finite())
        };
        // Pixels (every third on each axis: plenty, and a tenth of the work) against the four a block away.
        let mut px = Vec::new();
        for v in (b..height.saturating_sub(b)).step_by(3) {
            for u in (b..width.saturating_sub(b)).step_by(3) {
                let (Some(c), Some(l), Some(r), Some(t), Some(d)) =
                    (inv(u, v), inv(u - b, v), inv(u + b, v), inv(u, v - b), inv(u, v + b))
                else {
                    continue;
                };
                px.push((c - (l + r + t + d) / 4.0).abs());
            }
        }
        // Block means, of whole blocks only (a partial block's mean has another variance).
        let (bw, bh) = (width / b, height / b);
        let mut means = vec![f64::NAN; bw * bh];
        for j in 0..bh {
            for i in 0..bw {
                let mut sum = 0.0;
                let mut whole = true;
                'block: for v in j * b..(j + 1) * b {
                    for u in i * b..(i + 1) * b {
                        match inv(u, v) {
                            Some(x) => sum += x,
                            None => {
                                whole = false;
                                break 'block;
                            }
                        }
                    }
                }
                if whole {
                    means[j * bw + i] = sum / (b * b) as f64;
                }
            }
        }
        count_from(px, &means, bw, bh)
    }

    /// A small deterministic generator (xorshift), Gaussian by the sum of twelve uniforms.
    struct Rng(u64);
    impl Rng {
        fn gauss(&mut self) -> f64 {
            let mut s = 0.0;
            for _ in 0..12 {
                self.0 ^= self.0 << 13;
                self.0 ^= self.0 >> 7;
                self.0 ^= self.0 << 17;
                s += (self.0 >> 11) as f64 / (1u64 << 53) as f64;
            }
            s - 6.0
        }
    }

    /// Depth of a tilted plane at 10 m with inverse-depth noise: white, or shared by square patches
    /// of `patch` pixels a side (their area is the number of pixels per independent sample).
    fn frame(w: usize, h: usize, patch: usize, seed: u64) -> Vec<f32> {
        let mut rng = Rng(seed);
        let (pw, ph) = (w.div_ceil(patch), h.div_ceil(patch));
        let shared: Vec<f64> = (0..pw * ph).map(|_| rng.gauss()).collect();
        (0..w * h)
            .map(|i| {
                let (u, v) = (i % w, i / w);
                let plane = 0.1 + 2e-5 * u as f64 - 1e-5 * v as f64;
                let e = if patch <= 1 { rng.gauss() } else { shared[(v / patch) * pw + u / patch] };
                (1.0 / (plane + 2e-4 * e)) as f32
            })
            .collect()
    }

    /// The ring of rows gives the reference's number bit for bit: white and patchy noise, holes and
    /// heaps scattered over the frame, sizes that are not whole blocks, frames too small to measure.
    #[test]
    fn the_ring_of_rows_matches_the_reference() {
        let mut rng = Rng(99);
        for &(w, h, patch) in &[(640, 360, 1), (640, 360, 4), (333, 257, 3), (100, 700, 5), (47, 33, 1), (16, 16, 1)] {
            let d = frame(w, h, patch, w as u64 * 31 + h as u64);
            // No holes, about 1 pixel in 10 000 (a block in 40), about 1 in 700 (a block in 3).
            for holes in [f64::INFINITY, 3.7, 3.0] {
                let hole: Vec<bool> = (0..w * h).map(|_| rng.gauss() > holes).collect();
                let heap = |i: usize| {
                    let (u, v) = ((i % w) as f64 - 0.3 * w as f64, (i / w) as f64 - 0.6 * h as f64);
                    u * u + v * v < 0.04 * (w * w) as f64
                };
                let inv = |i: usize| (!hole[i]).then(|| 1.0 / f64::from(d[i]));
                let new = correlated_px(w, h, rows(w, inv, |i| !heap(i)));
                let old = reference(w, h, inv, |i| !heap(i));
                assert_eq!(new.to_bits(), old.to_bits(), "{w}x{h} patch {patch} holes {holes}: {new} vs {old}");
            }
        }
    }

    #[test]
    fn white_noise_is_independent_pixels() {
        let (w, h) = (640, 360);
        let d = frame(w, h, 1, 7);
        assert_eq!(correlated_px(w, h, rows(w, |i| Some(1.0 / f64::from(d[i])), |_| true)), 1.0);
    }

    /// Noise shared by 4 x 4 patches: 16 pixels per independent sample, measured within 25 %.
    #[test]
    fn patches_of_shared_noise_are_counted() {
        let (w, h) = (640, 360);
        let d = frame(w, h, 4, 11);
        let c = correlated_px(w, h, rows(w, |i| Some(1.0 / f64::from(d[i])), |_| true));
        assert!((12.0..=20.0).contains(&c), "{c}");
    }

    /// A heap's pixels (here: a steep bump the mask marks) do not count: only the ground's.
    #[test]
    fn only_the_ground_is_measured() {
        let (w, h) = (640, 360);
        let mut d = frame(w, h, 1, 5);
        let inside = |i: usize| {
            let (u, v) = ((i % w) as f64 - 320.0, (i / w) as f64 - 180.0);
            u * u + v * v < 120.0 * 120.0
        };
        for (i, z) in d.iter_mut().enumerate() {
            if inside(i) {
                let (u, v) = ((i % w) as f64 - 320.0, (i / w) as f64 - 180.0);
                *z -= (2.0 * (1.0 - (u * u + v * v).sqrt() / 120.0)) as f32 * (1.0 + (u * 0.3).sin() as f32);
            }
        }
        assert_eq!(correlated_px(w, h, rows(w, |i| Some(1.0 / f64::from(d[i])), |i| !inside(i))), 1.0);
    }

    #[test]
    fn too_little_to_measure_is_independent() {
        assert_eq!(correlated_px(40, 30, rows(40, |_| Some(1.0), |_| true)), 1.0);
        assert_eq!(correlated_px(640, 360, rows(640, |_| None, |_| true)), 1.0);
    }
}
