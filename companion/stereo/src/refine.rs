//! Sub-pixel disparity refinement: a few Gauss-Newton steps of window matching on the rectified
//! images, started from the semi-global matcher's result.
//!
//! Why: SGBM finds sub-pixel disparity by fitting a parabola to three matching costs, and that fit
//! pulls estimates toward whole pixels ("pixel locking"). Level ground sits at one disparity across
//! most of a nadir frame, so the pull is the same everywhere: on rendered pairs the ground read
//! 0.12 px (5 mm at 1 m) too far while heap slopes, which span many disparities, averaged out, and
//! every heap column came out 5 mm too tall (+11 % on a 10 L cone). Minimising the window's grey-level
//! residual over a continuous shift has no preferred sub-pixel position. Residuals are taken about
//! their window mean, so a gain-free brightness offset between the eyes does not bias the step.

/// Refines `disp_px` (left-image disparities, pixels; <= 0 = invalid, left alone) in place, matching a
/// `(2 radius + 1)^2` window of `left` against `right` shifted by the disparity with linear
/// interpolation along the (rectified) row. A pixel whose window leaves the image, whose texture is
/// too flat to solve, or whose best shift lies more than one pixel from the start keeps its value.
/// Rows are split over `threads` (each pixel's result is independent of the split).
///
/// Within one whole-pixel cell the interpolated right image is linear in the fractional shift t, so
/// the residual's variance is a quadratic in t with a closed-form minimum: t* = Cov(L - R, G) /
/// Var(G), G the right image's forward difference. One pass over the window per cell visited (one,
/// sometimes two) finds the exact minimum that Gauss-Newton steps would only approach.
pub fn refine_disparity(left: &[u8], right: &[u8], width: usize, disp_px: &mut [f32], radius: usize, threads: usize) {
    if width < 2 || left.len() != right.len() || left.len() != disp_px.len() || !left.len().is_multiple_of(width) {
        return;
    }
    let height = left.len() / width;
    let lf: Vec<f32> = left.iter().map(|&v| f32::from(v)).collect();
    let rf: Vec<f32> = right.iter().map(|&v| f32::from(v)).collect();
    let gf: Vec<f32> = rf
        .chunks_exact(width)
        .flat_map(|row| row.windows(2).map(|w| w[1] - w[0]).chain(std::iter::once(0.0)))
        .collect();
    let img = &Images { l: &lf, r: &rf, g: &gf, width };
    let threads = threads.clamp(1, 64);
    let rows_per = height.div_ceil(threads).max(1);
    std::thread::scope(|sc| {
        for (chunk, rows) in disp_px.chunks_mut(rows_per * width).enumerate() {
            sc.spawn(move || {
                for (r, row) in rows.chunks_mut(width).enumerate() {
                    let y = chunk * rows_per + r;
                    if y < radius || y + radius >= height {
                        continue;
                    }
                    refine_row(img, y, row, radius);
                }
            });
        }
    });
}

/// Rectified grey images as f32, and the right image's forward difference along rows.
struct Images<'a> {
    l: &'a [f32],
    r: &'a [f32],
    g: &'a [f32],
    width: usize,
}

fn refine_row(img: &Images<'_>, y: usize, row: &mut [f32], radius: usize) {
    let (w, side) = (img.width, 2 * radius + 1);
    let n = (side * side) as f32;
    for (x, d) in row.iter_mut().enumerate() {
        let d0 = *d;
        if d0 <= 0.0 || x < radius || x + radius >= w {
            continue;
        }
        // Right-image cell of the window's first column: position x - radius - d0 = i0 + t.
        let pos0 = x as f32 - d0;
        let mut i0 = pos0.floor() as isize;
        let mut best = None;
        for _ in 0..3 {
            if i0 < radius as isize || i0 as usize + radius + 1 >= w {
                break;
            }
            let c = i0 as usize - radius;
            let (mut sl, mut sr, mut sg, mut slg, mut srg, mut sgg) = (0.0f32, 0.0f32, 0.0f32, 0.0f32, 0.0f32, 0.0f32);
            for yy in y - radius..=y + radius {
                let o = yy * w;
                let l = &img.l[o + x - radius..o + x + radius + 1];
                let r = &img.r[o + c..o + c + side];
                let g = &img.g[o + c..o + c + side];
                for k in 0..side {
                    sl += l[k];
                    sr += r[k];
                    sg += g[k];
                    slg += l[k] * g[k];
                    srg += r[k] * g[k];
                    sgg += g[k] * g[k];
                }
            }
            let var = sgg - sg * sg / n;
            // Under ~1 grey level of slope per pixel the window cannot place a sub-pixel shift.
            if var < n {
                break;
            }
            let t = ((slg - srg) - (sl - sr) * sg / n) / var;
            if t < 0.0 {
                i0 -= 1;
            } else if t > 1.0 {
                i0 += 1;
            } else {
                best = Some(x as f32 - (i0 as f32 + t));
                break;
            }
        }
        if let Some(dv) = best
            && (dv - d0).abs() <= 1.0
        {
            *d = dv;
        }
    }
}
