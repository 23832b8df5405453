//! `--report out.png`: the first frame as a height colour map (below the ground in purple), heap and pit
//! outlines, ids and volumes (a pit's with a minus: volume below the ground).

use crate::measure::Report;
use anyhow::Result;
use std::path::Path;
use talus_core::Intrinsics;

/// 3x5 glyphs, one row per u8 (3 low bits, MSB left), for the characters labels use.
fn glyph(c: char) -> [u8; 5] {
    match c {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 7, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 1, 1],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        '.' => [0, 0, 0, 0, 2],
        '#' => [5, 7, 5, 7, 5],
        'L' => [4, 4, 4, 4, 7],
        'm' => [0, 0, 7, 7, 5],
        '+' => [0, 2, 7, 2, 0],
        '-' => [0, 0, 7, 0, 0],
        ':' => [0, 2, 0, 2, 0],
        _ => [0, 0, 0, 0, 0],
    }
}

fn put(rgb: &mut [u8], w: u32, h: u32, x: i64, y: i64, c: [u8; 3]) {
    if x >= 0 && y >= 0 && x < i64::from(w) && y < i64::from(h) {
        let i = ((y as usize) * w as usize + x as usize) * 3;
        rgb[i..i + 3].copy_from_slice(&c);
    }
}

/// Draws `text` with its top-left at (x, y), `scale` pixels per font pixel, on a dark backing.
pub fn text(rgb: &mut [u8], w: u32, h: u32, x: i64, y: i64, scale: i64, s: &str) {
    let n = s.chars().count() as i64;
    for yy in -scale..6 * scale {
        for xx in -scale..4 * scale * n {
            put(rgb, w, h, x + xx, y + yy, [20, 20, 20]);
        }
    }
    for (k, c) in s.chars().enumerate() {
        for (row, bits) in glyph(c).iter().enumerate() {
            for col in 0..3 {
                if bits & (4 >> col) != 0 {
                    for dy in 0..scale {
                        for dx in 0..scale {
                            put(
                                rgb,
                                w,
                                h,
                                x + (k as i64 * 4 + col) * scale + dx,
                                y + row as i64 * scale + dy,
                                [255, 255, 255],
                            );
                        }
                    }
                }
            }
        }
    }
}

/// Height colour: dark blue (ground) through cyan, yellow to red at the top; below the ground, towards
/// purple at the deepest.
fn colour(t: f32) -> [u8; 3] {
    if t < 0.0 {
        let f = (-t).min(1.0);
        let (a, b) = ([30.0f32, 40.0, 90.0], [170.0f32, 60.0, 190.0]);
        return [0, 1, 2].map(|i| (a[i] + f * (b[i] - a[i])) as u8);
    }
    let stops: [(f32, [f32; 3]); 5] = [
        (0.0, [30.0, 40.0, 90.0]),
        (0.25, [40.0, 150.0, 200.0]),
        (0.5, [80.0, 200.0, 120.0]),
        (0.75, [240.0, 220.0, 60.0]),
        (1.0, [220.0, 50.0, 40.0]),
    ];
    let t = t.clamp(0.0, 1.0);
    for win in stops.windows(2) {
        let ((a, ca), (b, cb)) = (win[0], win[1]);
        if t <= b {
            let f = (t - a) / (b - a);
            return [0, 1, 2].map(|i| (ca[i] + f * (cb[i] - ca[i])) as u8);
        }
    }
    [220, 50, 40]
}

/// Writes the report picture of the first frame.
pub fn write(
    path: &Path,
    k: &Intrinsics,
    depth: &[u16],
    units_per_m: f32,
    mask: &[u16],
    report: &Report,
) -> Result<()> {
    let (w, h) = (k.width(), k.height());
    let plane = report
        .ground
        .as_ref()
        .and_then(|g| talus_core::Plane::new(g.normal, g.distance_m))
        .or_else(|| talus_core::Plane::from_camera_height(1.0, 0.0, 0.0))
        .ok_or_else(|| anyhow::anyhow!("no plane"))?;
    let top = report.heaps.iter().map(|h| h.max_height_m).fold(0.05f32, f32::max);
    let mut rgb = vec![0u8; (w * h * 3) as usize];
    for v in 0..h {
        for u in 0..w {
            let i = (v * w + u) as usize;
            let c = if depth[i] == 0 {
                [0, 0, 0]
            } else {
                let p = k.back_project(u as f32, v as f32, f32::from(depth[i]) / units_per_m);
                colour(plane.height_m(p) / top)
            };
            rgb[i * 3..i * 3 + 3].copy_from_slice(&c);
        }
    }
    // Outlines: heap pixels with a neighbour of another id.
    for v in 1..h.saturating_sub(1) {
        for u in 1..w.saturating_sub(1) {
            let i = (v * w + u) as usize;
            let m = mask[i];
            if m != 0 && [i - 1, i + 1, i - w as usize, i + w as usize].iter().any(|&j| mask[j] != m) {
                rgb[i * 3..i * 3 + 3].copy_from_slice(&[255, 255, 255]);
            }
        }
    }
    let scale = (i64::from(w) / 400).max(2);
    for hp in &report.heaps {
        let sign = if hp.kind == "pit" { "-" } else { "" };
        let label = format!("#{} {sign}{:.2}L", hp.id, hp.volume_l);
        let (x, y) = (hp.centroid_px[0] as i64 - 2 * scale * label.len() as i64, hp.centroid_px[1] as i64 - 3 * scale);
        text(&mut rgb, w, h, x, y, scale, &label);
    }
    talus_data::dataset::write_rgb_png(path, w, h, &rgb)
}
