//! Weight-free geometric segmenter: heaps are connected regions rising above the fitted ground, pits
//! connected regions sinking below it (the same flood, on negated heights).
//!
//! Heights are smoothed before deciding "heap or ground" (a box filter over valid pixels), so noise is
//! never a heap. Touching heaps are split by flooding from the top: each pixel joins the tallest
//! neighbouring region; where two regions meet, the lower one survives as its own heap only if its peak
//! stands at least `prominence_m` above the saddle (a watershed that ignores noise bumps).

pub mod yard;

use talus_core::ground::{self, FitConfig};
use talus_core::{Intrinsics, Mask, Observation, PixelRect, StereoNoise};

/// Views whose median range is beyond this (a drone over a yard, not the lab's bench) are segmented
/// by the yard segmenter ([`yard`]): piles of cubic metres under decimetres of correlated noise.
pub const YARD_RANGE_M: f32 = 3.0;

/// One frame segmented.
#[derive(Debug, Clone)]
pub struct Segmentation {
    /// Instance ids (0 = ground), numbered by centroid column.
    pub ids: Vec<u16>,
    /// Ids that are objects (a container, a truck: flat tops and walls), not heaps or pits.
    pub objects: Vec<u16>,
    /// The whole-frame ground fit, outside what was found.
    pub ground: ground::GroundFit,
}

/// Segmenter settings.
#[derive(Debug, Clone, Copy)]
pub struct SegmentConfig {
    /// Smoothing box radius, pixels.
    pub smooth_px: u32,
    /// Smoothed height above the ground that makes a pixel part of a heap, metres.
    pub min_height_m: f32,
    /// A heap's peak must stand this far above the saddle to its neighbour to stay separate, metres.
    pub prominence_m: f32,
    /// Smallest heap footprint, pixels.
    pub min_pixels: usize,
    /// Smallest peak height, metres.
    pub min_peak_m: f32,
    /// Grow each heap this far onto the ground, metres: the toe below `min_height_m` then stays out of
    /// the ground fit, and the extra ring only adds zero-mean ground to the integral.
    pub dilate_m: f32,
    /// The survey-height segmenter grows a heap's cells onto the ground by its height threshold over
    /// this (the tangent of the gentlest flank taken to reach the toe): 1 is a 45 degree flank.
    pub toe_slope: f32,
    /// The survey-height segmenter measures its cells' noise from the lower quartile of their
    /// residuals rather than the median: a map that is mostly pile (a survey pattern's) has the
    /// pile's curvature in half its residuals. Not on a hover's frame: a swelling yard's heavier
    /// tails would then read as less noise, and swells as heaps.
    pub noise_from_lower_quartile: bool,
}

impl Default for SegmentConfig {
    fn default() -> Self {
        Self {
            smooth_px: 4,
            min_height_m: 0.012,
            prominence_m: 0.04,
            min_pixels: 400,
            min_peak_m: 0.03,
            dilate_m: 0.025,
            toe_slope: 1.0,
            noise_from_lower_quartile: false,
        }
    }
}

/// Instance mask (0 = ground, 1.. = heaps and pits ordered left to right) for one frame, or `None`
/// when the ground cannot be found.
pub fn segment(obs: &Observation<'_>, noise: &StereoNoise, cfg: &SegmentConfig) -> Option<Vec<u16>> {
    segment_all(obs, noise, cfg).map(|s| s.ids)
}

/// The bench segmenter with `cfg` at any range, also returning the whole-frame ground fit it used (the
/// flight side takes the camera's height above ground from it, with its own thresholds; see
/// `docs/method.md` for why flight has not moved to the yard segmenter yet).
pub fn segment_with_ground(
    obs: &Observation<'_>,
    noise: &StereoNoise,
    cfg: &SegmentConfig,
) -> Option<(Vec<u16>, ground::GroundFit)> {
    bench(obs, noise, cfg, median_depth_m(obs))
}

/// [`segment_with_ground`], also saying which ids are objects: the yard segmenter beyond
/// [`YARD_RANGE_M`], the bench's below.
pub fn segment_all(obs: &Observation<'_>, noise: &StereoNoise, cfg: &SegmentConfig) -> Option<Segmentation> {
    segment_all_at(obs, noise, cfg, median_depth_m(obs))
}

/// [`segment_all`] with the frame's median range already taken (`z_median`: [`median_depth_m`] of
/// `obs`; a caller that needs it too takes it once).
pub fn segment_all_at(
    obs: &Observation<'_>,
    noise: &StereoNoise,
    cfg: &SegmentConfig,
    z_median: Option<f32>,
) -> Option<Segmentation> {
    let full = PixelRect { u0: 0, v0: 0, u1: obs.width(), v1: obs.height() };
    if z_median.is_some_and(|z| z > YARD_RANGE_M) {
        let g = ground::fit_window(obs, full, noise, &FitConfig::default()).ok()?;
        let y = yard::segment(obs, &g, cfg);
        // The ground once more without what was found: the height the flight holds comes from it.
        let ground = if y.ids.iter().any(|&i| i != 0) { ground_outside(obs, &y.ids, noise).unwrap_or(g) } else { g };
        return Some(Segmentation { ids: y.ids, objects: y.objects, ground });
    }
    bench(obs, noise, cfg, z_median).map(|(ids, ground)| Segmentation { ids, objects: Vec::new(), ground })
}

/// The median range of the pixels with depth (a sample of every seventh).
pub fn median_depth_m(obs: &Observation<'_>) -> Option<f32> {
    let n = (obs.width() * obs.height()) as usize;
    let mut depths: Vec<f32> = Vec::with_capacity(n.div_ceil(7));
    depths.extend((0..n).step_by(7).filter_map(|i| obs.depth().depth_m(i)));
    if depths.is_empty() {
        return None;
    }
    let mid = depths.len() / 2;
    Some(*depths.select_nth_unstable_by(mid, f32::total_cmp).1)
}

/// The bench segmenter: centimetre heaps at a metre. `z_median`: [`median_depth_m`] of `obs`.
fn bench(
    obs: &Observation<'_>,
    noise: &StereoNoise,
    cfg: &SegmentConfig,
    z_median: Option<f32>,
) -> Option<(Vec<u16>, ground::GroundFit)> {
    let full = PixelRect { u0: 0, v0: 0, u1: obs.width(), v1: obs.height() };
    let g = ground::fit_window(obs, full, noise, &FitConfig::default()).ok()?;
    let step = label_step(obs);
    let scaled = noise_scaled(cfg, z_median, obs.camera(), noise, step, (cfg.smooth_px as usize).div_ceil(step));
    let first = label(obs, &g, &scaled);
    if first.iter().all(|&l| l == 0) {
        return Some((first, g));
    }
    // The ground once more, without what the first pass found: a large heap's lower flanks pull a
    // whole-frame fit up on its side, and the bare ground beyond then reads as pits.
    let refit = Mask::from_u16(obs.width(), obs.height(), &first)
        .and_then(|m| Observation::new(*obs.camera(), *obs.depth(), m))
        .ok()
        .and_then(|o| ground::fit_window(&o, full, noise, &FitConfig::default()).ok());
    // Only a fit the heaps pulled is replaced: where the two agree to a quarter of the height threshold
    // at every corner of the view, the first stands (and close-range results stay what they were).
    let k = obs.camera();
    let (w, h) = (obs.width() as f32 - 0.5, obs.height() as f32 - 0.5);
    let threshold = scaled.min_height_m / 4.0;
    match refit {
        Some(g2)
            if [(-0.5, -0.5), (w, -0.5), (w, h), (-0.5, h)]
                .iter()
                .any(|&(u, v)| g.plane.intersect(k, u, v).is_some_and(|p| g2.plane.height_m(p).abs() > threshold)) =>
        {
            Some((label(obs, &g2, &scaled), g2))
        }
        _ => Some((first, g)),
    }
}

/// The whole-frame ground fitted outside `mask`'s heaps (a detector's instances): `None` when too
/// little bare ground is left to fit.
pub fn ground_outside(obs: &Observation<'_>, mask: &[u16], noise: &StereoNoise) -> Option<ground::GroundFit> {
    let full = PixelRect { u0: 0, v0: 0, u1: obs.width(), v1: obs.height() };
    let o =
        Mask::from_u16(obs.width(), obs.height(), mask).and_then(|m| Observation::new(*obs.camera(), *obs.depth(), m));
    ground::fit_window(&o.ok()?, full, noise, &FitConfig::default()).ok()
}

/// One pass: heights over the plane of `g`, smoothed, flooded for heaps and pits, each grown onto
/// the ground; the instance mask at full resolution.
/// Frames wider than 640 px are segmented at half resolution: heap outlines need no finer grid (the
/// core measures a toe ring beyond the mask anyway), and every stage gets four times cheaper.
fn label_step(obs: &Observation<'_>) -> usize {
    if obs.width() >= 640 { 2 } else { 1 }
}

/// `cfg`: thresholds already scaled to the frame's noise ([`noise_scaled`]).
fn label(obs: &Observation<'_>, g: &ground::GroundFit, cfg: &SegmentConfig) -> Vec<u16> {
    let (w, h) = (obs.width() as usize, obs.height() as usize);
    let k = obs.camera();
    let step = label_step(obs);
    let (fw, fh) = (w, h);
    let (w, h) = (fw.div_ceil(step), fh.div_ceil(step));
    // Height map, NaN where there is no depth.
    let mut height = vec![f32::NAN; w * h];
    for v in 0..h {
        for u in 0..w {
            let (fu, fv) = (u * step, v * step);
            if let Some(z) = obs.depth().depth_m(fv * fw + fu) {
                height[v * w + u] = g.plane.height_m(k.back_project(fu as f32, fv as f32, z));
            }
        }
    }
    let r = (cfg.smooth_px as usize).div_ceil(step);
    let smooth = box_mean(&height, w, h, r);
    // Heaps, then pits (the same flood on negated heights); ids by centroid column over both.
    let (heap_label, heaps) = flood(&smooth, Sense::Heap, w, step, cfg);
    let (pit_label, pits) = flood(&smooth, Sense::Pit, w, step, cfg);
    let mut keep: Vec<(f64, bool, u32)> =
        heaps.iter().map(|&(c, r)| (c, false, r)).chain(pits.iter().map(|&(c, r)| (c, true, r))).collect();
    keep.sort_by(|a, b| a.0.total_cmp(&b.0));
    // Final id by flood root, one table per flood (a lookup per pixel: a hash map here cost more than
    // the flood itself).
    let table = |pit: bool| {
        let len = keep.iter().filter(|k| k.1 == pit).map(|k| k.2 as usize + 1).max().unwrap_or(0);
        let mut ids = vec![0u16; len];
        for (i, &(_, p, r)) in keep.iter().enumerate() {
            if p == pit {
                ids[r as usize] = (i + 1) as u16;
            }
        }
        ids
    };
    let (heap_ids, pit_ids) = (table(false), table(true));
    let id_of = |ids: &[u16], l: u32| ids.get(l as usize).copied().unwrap_or(0);
    let small: Vec<u16> = heap_label
        .iter()
        .zip(&pit_label)
        .map(|(&hl, &pl)| match id_of(&heap_ids, hl) {
            0 => id_of(&pit_ids, pl),
            id => id,
        })
        .collect();
    let grow_px = (cfg.dilate_m * k.focal_px() / g.plane.distance_m() / step as f32).ceil() as usize;
    let small = grow_labels(small, w, h, grow_px);
    // Back to full resolution: each pixel takes its block's label. A block's first row is widened, the
    // others copy it (a fill call per block of two pixels, on every row, was slow).
    let mut out = vec![0u16; fw * fh];
    for (rows, src) in out.chunks_mut(fw * step).zip(small.chunks_exact(w)) {
        let (first, rest) = rows.split_at_mut(fw);
        for (block, &l) in first.chunks_mut(step).zip(src) {
            block.fill(l);
        }
        for row in rest.chunks_exact_mut(fw) {
            row.copy_from_slice(first);
        }
    }
    out
}

/// Each label grown by `grow_px` (city-block) onto the unlabelled pixels around it, the nearest label
/// winning: one forward and one backward pass.
/// The passes run over the labels' box grown by `grow_px` only: every pixel within reach is inside
/// it, and a path that leaves the box to come back is longer than one along its edge, so nothing
/// outside could have given a pixel inside a nearer label (or a tie).
fn grow_labels(mut small: Vec<u16>, w: usize, h: usize, grow_px: usize) -> Vec<u16> {
    // Sixteen bits of distance (half the memory of 32): distances stop at FAR, past any growth (the
    // growth is held below it), and a pixel within the growth takes its label from nearer ones only.
    const FAR: u16 = u16::MAX / 2;
    if w == 0 {
        return small;
    }
    let grow_px = grow_px.min(usize::from(FAR) - 1);
    let (mut u0, mut v0, mut u1, mut v1) = (w, h, 0, 0);
    for (v, row) in small.chunks_exact(w).enumerate() {
        if let (Some(a), Some(b)) = (row.iter().position(|&l| l != 0), row.iter().rposition(|&l| l != 0)) {
            (u0, v0, u1, v1) = (u0.min(a), v0.min(v), u1.max(b + 1), v + 1);
        }
    }
    if u0 >= u1 {
        return small;
    }
    let (u0, v0, u1, v1) =
        (u0.saturating_sub(grow_px), v0.saturating_sub(grow_px), (u1 + grow_px).min(w), (v1 + grow_px).min(h));
    let bw = u1 - u0;
    let mut dist: Vec<u16> = Vec::with_capacity(bw * (v1 - v0));
    for row in small.chunks_exact(w).take(v1).skip(v0) {
        dist.extend(row[u0..u1].iter().map(|&l| if l != 0 { 0 } else { FAR }));
    }
    // `i`: the pixel in the frame, `k`: in the box.
    let at = |u: usize, v: usize| (v * w + u, (v - v0) * bw + (u - u0));
    // Forward: from the left, then from above (in that order: the left wins a tie). A pixel's left
    // neighbour was just settled, so it rides along in registers.
    for v in v0..v1 {
        let (mut left_d, mut left_l) = (FAR, 0u16);
        for u in u0..u1 {
            let (i, k) = at(u, v);
            let (mut d, mut l) = (dist[k], small[i]);
            if u > u0 && left_d + 1 < d {
                (d, l) = (left_d + 1, left_l);
            }
            if v > v0 && dist[k - bw] + 1 < d {
                (d, l) = (dist[k - bw] + 1, small[i - w]);
            }
            (dist[k], small[i]) = (d, l);
            (left_d, left_l) = (d, l);
        }
    }
    // Backward: from the right, then from below.
    for v in (v0..v1).rev() {
        let (mut right_d, mut right_l) = (FAR, 0u16);
        for u in (u0..u1).rev() {
            let (i, k) = at(u, v);
            let (mut d, mut l) = (dist[k], small[i]);
            if u + 1 < u1 && right_d + 1 < d {
                (d, l) = (right_d + 1, right_l);
            }
            if v + 1 < v1 && dist[k + bw] + 1 < d {
                (d, l) = (dist[k + bw] + 1, small[i + w]);
            }
            (dist[k], small[i]) = (d, l);
            (right_d, right_l) = (d, l);
        }
    }
    for v in v0..v1 {
        for u in u0..u1 {
            let (i, k) = at(u, v);
            if usize::from(dist[k]) > grow_px {
                small[i] = 0;
            }
        }
    }
    small
}

/// The thresholds at this frame's range: a smoothed height must stand 4 sigma of the smoothed noise
/// above the ground to be a heap, a peak 6 sigma, a saddle 5 sigma below its peak to split two heaps;
/// the given thresholds are the floor (at close range the noise is far below them). Stereo noise grows
/// with range squared and is correlated over the matcher's block, so the smoothed noise is the
/// per-pixel noise at the frame's median range over the square root of the independent samples in
/// the box, not of its pixel count.
fn noise_scaled(
    cfg: &SegmentConfig,
    z_median: Option<f32>,
    k: &Intrinsics,
    noise: &StereoNoise,
    step: usize,
    r: usize,
) -> SegmentConfig {
    let Some(z) = z_median else { return *cfg };
    let sigma_px = noise.sigma_z_m(z, k.focal_px());
    let side = (2 * r + 1) as f32 * step as f32;
    let independent = (side / noise.correlated_px.max(step as f32)).powi(2).max(1.0);
    let sigma = sigma_px / independent.sqrt();
    let min_height_m = cfg.min_height_m.max(4.0 * sigma);
    SegmentConfig {
        min_height_m,
        prominence_m: cfg.prominence_m.max(5.0 * sigma),
        min_peak_m: cfg.min_peak_m.max(6.0 * sigma),
        // The toe below the threshold is as wide as the threshold is high on a 45 degree flank.
        dilate_m: cfg.dilate_m.max(min_height_m),
        ..*cfg
    }
}

/// Which way a [`flood`] runs: heaps rise out of the ground, pits sink into it (the same flood on the
/// negated heights).
#[derive(Clone, Copy)]
enum Sense {
    Heap,
    Pit,
}

/// Watershed from the top of `smooth` (heights over the ground, NaN where unknown; negated for
/// [`Sense::Pit`]): per pixel the root label of its region (0 = none), and the regions kept (big and
/// tall enough) with their centroid column.
fn flood(smooth: &[f32], sense: Sense, w: usize, step: usize, cfg: &SegmentConfig) -> (Vec<u32>, Vec<(f64, u32)>) {
    let h = smooth.len() / w.max(1);
    // Times -1 is the negation exactly: a negated copy of the heights was a frame of fresh memory.
    let sign = match sense {
        Sense::Heap => 1.0f32,
        Sense::Pit => -1.0,
    };
    let at = |i: usize| sign * smooth[i];
    // Flood from the top: pixels in decreasing height, by a counting sort on 0.1 mm steps (ties in
    // index order, so the result is deterministic).
    const Q: f32 = 1.0e4;
    let key = |x: f32| (x * Q) as usize;
    // Reserved for every pixel: only the pages written are ever touched, and growing by doubling
    // copied it a dozen times.
    let mut above: Vec<u32> = Vec::with_capacity(w * h);
    above.extend((0..w * h).filter(|&i| at(i) > cfg.min_height_m).map(|i| i as u32));
    let top = above.iter().map(|&i| key(at(i as usize))).max().unwrap_or(0);
    let mut bucket = vec![0u32; top + 2];
    for &i in &above {
        bucket[top - key(at(i as usize))] += 1;
    }
    let mut start = 0u32;
    for b in bucket.iter_mut() {
        let c = *b;
        *b = start;
        start += c;
    }
    let mut order = vec![0u32; above.len()];
    for &i in &above {
        let b = &mut bucket[top - key(at(i as usize))];
        order[*b as usize] = i;
        *b += 1;
    }
    let mut label = vec![0u32; w * h];
    let mut parent: Vec<u32> = vec![0];
    let mut peak: Vec<f32> = vec![0.0];
    fn find(parent: &mut [u32], mut x: u32) -> u32 {
        while parent[x as usize] != x {
            parent[x as usize] = parent[parent[x as usize] as usize];
            x = parent[x as usize];
        }
        x
    }
    for &p in &order {
        let p = p as usize;
        let (pu, pv) = (p % w, p / w);
        let hp = at(p);
        let mut roots: [u32; 8] = [0; 8];
        let mut n = 0;
        // The neighbours' regions. Only roots decide (which region wins, which merge), so a label
        // seen just before needs no second find.
        let mut last = 0u32;
        let mut visit = |l: u32, parent: &mut [u32]| {
            if l != 0 && l != last {
                last = l;
                let r = find(parent, l);
                if !roots[..n].contains(&r) {
                    roots[n] = r;
                    n += 1;
                }
            }
        };
        if pu >= 1 && pv >= 1 && pu + 1 < w && pv + 1 < h {
            // Inside the frame: the eight by fixed offsets, no bounds to test.
            for q in [p - w - 1, p - w, p - w + 1, p - 1, p + 1, p + w - 1, p + w, p + w + 1] {
                visit(label.get(q).copied().unwrap_or(0), &mut parent);
            }
        } else {
            for v in pv.saturating_sub(1)..(pv + 2).min(h) {
                for u in pu.saturating_sub(1)..(pu + 2).min(w) {
                    if (u, v) != (pu, pv) {
                        visit(label.get(v * w + u).copied().unwrap_or(0), &mut parent);
                    }
                }
            }
        }
        if n == 0 {
            parent.push(parent.len() as u32);
            peak.push(hp);
            label[p] = (parent.len() - 1) as u32;
            continue;
        }
        let winner = *roots[..n]
            .iter()
            .max_by(|&&a, &&b| peak[a as usize].total_cmp(&peak[b as usize]).then(b.cmp(&a)))
            .unwrap_or(&roots[0]);
        for &r in &roots[..n] {
            if r != winner && peak[r as usize] - hp < cfg.prominence_m {
                parent[r as usize] = winner;
            }
        }
        label[p] = winner;
    }
    // Final ids: roots with enough pixels and a tall enough peak, numbered by centroid column.
    // Pixel count and column sum per root, indexed by root (in root order, as the ids are numbered).
    let mut stats: Vec<(usize, f64)> = vec![(0, 0.0); parent.len()];
    for (i, l) in label.iter_mut().enumerate() {
        if *l != 0 {
            let r = find(&mut parent, *l);
            *l = r;
            let e = &mut stats[r as usize];
            e.0 += 1;
            e.1 += (i % w) as f64;
        }
    }
    let keep: Vec<(f64, u32)> = (0u32..)
        .zip(&stats)
        .filter(|&(r, &(count, _))| {
            count > 0 && count * step * step >= cfg.min_pixels && peak[r as usize] >= cfg.min_peak_m
        })
        .map(|(r, &(count, su))| (su / count as f64, r))
        .collect();
    (label, keep)
}

/// Mean of the finite values in a (2r+1)^2 box around each pixel (NaN where none), by summed-area tables.
/// Only the table's rows a box spans are kept (a ring of 2r + 2 rows, filled as the output rows go
/// down): a whole-frame table was megabytes of fresh memory per frame, and the sums are the same.
fn box_mean(x: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let (ring, stride) = (2 * r + 2, w + 1);
    let mut sum = vec![0f64; ring * stride];
    let mut cnt = vec![0u32; ring * stride];
    // Table rows 0..=done are computed (row 0, all zeros, is slot 0 as allocated).
    let mut done = 0usize;
    let mut out = vec![f32::NAN; w * h];
    if w == 0 {
        return out;
    }
    // Two distinct rows of a ring as (read, write): the loops below run over slices, not indices,
    // so no bounds check is left in them (with indices, how the compiler treated this function
    // changed with unrelated code beside it: one such change doubled its instruction count).
    fn rows<T>(table: &mut [T], stride: usize, read: usize, write: usize) -> (&[T], &mut [T]) {
        if read < write {
            let (a, b) = table.split_at_mut(write * stride);
            (&a[read * stride..][..stride], &mut b[..stride])
        } else {
            let (a, b) = table.split_at_mut(read * stride);
            (&b[..stride], &mut a[write * stride..][..stride])
        }
    }
    for v in 0..h {
        let (v0, v1) = (v.saturating_sub(r), (v + r + 1).min(h));
        // Row t of the table from image row t - 1; it overwrites row t - ring, above every box left.
        while done < v1 {
            let t = done + 1;
            let (prev, cur) = ((t - 1) % ring, t % ring);
            let (up_s, row_s) = rows(&mut sum, stride, prev, cur);
            let (up_c, row_c) = rows(&mut cnt, stride, prev, cur);
            let src = &x[(t - 1) * w..][..w];
            row_s[0] = 0.0;
            row_c[0] = 0;
            let (mut left_s, mut left_c) = (0.0f64, 0u32);
            let lanes =
                src.iter().zip(up_s.windows(2).zip(up_c.windows(2))).zip(row_s[1..].iter_mut().zip(&mut row_c[1..]));
            for ((&val, (us, uc)), (os, oc)) in lanes {
                let (s, c) = if val.is_finite() { (f64::from(val), 1) } else { (0.0, 0) };
                // The same sums in the same order as the whole-frame table: bit for bit its values.
                left_s = s + left_s + us[1] - us[0];
                left_c = c + left_c + uc[1] - uc[0];
                (*os, *oc) = (left_s, left_c);
            }
            done = t;
        }
        let (r0, r1) = (v0 % ring * stride, v1 % ring * stride);
        let (s0, s1) = (&sum[r0..][..stride], &sum[r1..][..stride]);
        let (c0, c1) = (&cnt[r0..][..stride], &cnt[r1..][..stride]);
        let row = &mut out[v * w..][..w];
        let mean = |o: &mut f32, c: u32, s: f64| {
            if c > 0 {
                *o = (s / f64::from(c)) as f32;
            }
        };
        // Where the box lies wholly inside the row (u0 = u - r, u1 = u0 + 2r + 1), its four corners
        // walk along the table rows together; the edges clip it.
        let span = 2 * r + 1;
        let inner = if w >= span { r..w - r } else { 0..0 };
        for (u, o) in row.iter_mut().enumerate() {
            if inner.contains(&u) {
                continue;
            }
            let (u0, u1) = (u.saturating_sub(r), (u + r + 1).min(w));
            mean(o, c1[u1] + c0[u0] - c0[u1] - c1[u0], s1[u1] + s0[u0] - s0[u1] - s1[u0]);
        }
        let n = inner.len();
        // A box wider than the row has no inner part (and no corners a span apart).
        fn ahead<T>(t: &[T], by: usize) -> &[T] {
            t.get(by..).unwrap_or(&[])
        }
        let corners = (c0.iter().zip(ahead(c0, span)).zip(c1.iter().zip(ahead(c1, span))))
            .zip(s0.iter().zip(ahead(s0, span)).zip(s1.iter().zip(ahead(s1, span))))
            .take(n);
        for (o, (((&c00, &c01), (&c10, &c11)), ((&s00, &s01), (&s10, &s11)))) in row[inner].iter_mut().zip(corners) {
            // The same sums in the same order as at the edges.
            mean(o, c11 + c00 - c01 - c10, s11 + s00 - s01 - s10);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The summed-area table over the whole frame, as `box_mean` computed it before keeping only a
    /// ring of rows: the reference the ring must match bit for bit.
    fn box_mean_whole_table(x: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
        let mut sum = vec![0f64; (w + 1) * (h + 1)];
        let mut cnt = vec![0u32; (w + 1) * (h + 1)];
        for v in 0..h {
            for u in 0..w {
                let val = x[v * w + u];
                let (s, c) = if val.is_finite() { (f64::from(val), 1) } else { (0.0, 0) };
                let i = (v + 1) * (w + 1) + u + 1;
                sum[i] = s + sum[i - 1] + sum[i - (w + 1)] - sum[i - (w + 1) - 1];
                cnt[i] = c + cnt[i - 1] + cnt[i - (w + 1)] - cnt[i - (w + 1) - 1];
            }
        }
        let mut out = vec![f32::NAN; w * h];
        let at = |vv: usize, uu: usize| vv * (w + 1) + uu;
        for v in 0..h {
            let (v0, v1) = (v.saturating_sub(r), (v + r + 1).min(h));
            for u in 0..w {
                let (u0, u1) = (u.saturating_sub(r), (u + r + 1).min(w));
                let c = cnt[at(v1, u1)] + cnt[at(v0, u0)] - cnt[at(v0, u1)] - cnt[at(v1, u0)];
                if c > 0 {
                    let s = sum[at(v1, u1)] + sum[at(v0, u0)] - sum[at(v0, u1)] - sum[at(v1, u0)];
                    out[v * w + u] = (s / f64::from(c)) as f32;
                }
            }
        }
        out
    }

    /// `grow_labels` as it was written first (neighbours through an iterator): the reference.
    fn grow_labels_reference(mut small: Vec<u16>, w: usize, h: usize, grow_px: usize) -> Vec<u16> {
        let mut dist: Vec<u32> = small.iter().map(|&l| if l != 0 { 0 } else { u32::MAX / 2 }).collect();
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                for j in [(u > 0).then(|| i - 1), (v > 0).then(|| i - w)].into_iter().flatten() {
                    if dist[j] + 1 < dist[i] {
                        dist[i] = dist[j] + 1;
                        small[i] = small[j];
                    }
                }
            }
        }
        for v in (0..h).rev() {
            for u in (0..w).rev() {
                let i = v * w + u;
                for j in [(u + 1 < w).then(|| i + 1), (v + 1 < h).then(|| i + w)].into_iter().flatten() {
                    if dist[j] + 1 < dist[i] {
                        dist[i] = dist[j] + 1;
                        small[i] = small[j];
                    }
                }
            }
        }
        for (l, d) in small.iter_mut().zip(&dist) {
            if *d as usize > grow_px {
                *l = 0;
            }
        }
        small
    }

    #[test]
    fn grown_labels_match_the_reference() {
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        // Labels over the whole frame, then in clusters (the passes run over the clusters' box only):
        // in the middle, against each edge, in a corner.
        let clusters: [Option<[usize; 4]>; 6] = [
            None,
            Some([20, 15, 32, 24]),
            Some([0, 10, 6, 30]),
            Some([40, 0, 50, 5]),
            Some([44, 33, 50, 40]),
            Some([0, 0, 3, 3]),
        ];
        for (w, h, grow) in [(50, 40, 3), (1, 9, 2), (9, 1, 2), (120, 80, 12), (31, 17, 0), (50, 40, 7)] {
            for cluster in clusters {
                let small: Vec<u16> = (0..w * h)
                    .map(|i| {
                        state ^= state << 13;
                        state ^= state >> 7;
                        state ^= state << 17;
                        let (u, v) = (i % w, i / w);
                        let inside = cluster.is_none_or(|[u0, v0, u1, v1]| u >= u0 && u < u1 && v >= v0 && v < v1);
                        let every = if cluster.is_some() { 7 } else { 61 };
                        if inside && state.is_multiple_of(every) { (state % 5) as u16 + 1 } else { 0 }
                    })
                    .collect();
                let ours = grow_labels(small.clone(), w, h, grow);
                assert_eq!(
                    ours,
                    grow_labels_reference(small, w, h, grow),
                    "{w}x{h} grown {grow}, labels in {cluster:?}"
                );
            }
        }
    }

    #[test]
    fn box_mean_over_a_ring_of_rows_matches_the_whole_table() {
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for (w, h, r) in [(97, 61, 2), (64, 5, 3), (33, 40, 0), (200, 120, 9), (7, 3, 6)] {
            // Heights of a few metres with noise, and holes (NaN) in runs.
            let x: Vec<f32> = (0..w * h)
                .map(|_| {
                    let n = next();
                    if n.is_multiple_of(17) { f32::NAN } else { (n >> 11) as f32 / (1u64 << 53) as f32 * 3.0 - 0.5 }
                })
                .collect();
            let (a, b) = (box_mean(&x, w, h, r), box_mean_whole_table(&x, w, h, r));
            assert!(a.iter().zip(&b).all(|(p, q)| p.to_bits() == q.to_bits()), "{w}x{h} r {r}");
        }
    }
}
