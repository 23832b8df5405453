//! `--report out.png`: the first frame as a height colour map (below the ground in purple), heap, pit
//! and object outlines in their own colours, ids and volumes (a pit's with a minus: volume below the
//! ground) placed so they never overlap, a height scale and the totals.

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
        'a' => [0, 7, 1, 7, 7],
        'b' => [4, 4, 7, 5, 7],
        'e' => [0, 7, 7, 4, 7],
        'h' => [4, 4, 7, 5, 5],
        'i' => [2, 0, 2, 2, 2],
        'j' => [1, 0, 1, 5, 7],
        'l' => [6, 2, 2, 2, 7],
        'o' => [0, 7, 5, 5, 7],
        'p' => [0, 7, 5, 7, 4],
        's' => [0, 7, 6, 3, 7],
        't' => [2, 7, 2, 2, 3],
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
    // Outlines: pixels with a neighbour of another id; heaps white, pits violet, objects orange.
    let outline = |id: u16| match report.heaps.iter().find(|hp| hp.id == id).map(|hp| hp.kind) {
        Some("pit") => [200, 120, 255],
        Some("object") => [255, 150, 30],
        _ => [255, 255, 255],
    };
    for v in 1..h.saturating_sub(1) {
        for u in 1..w.saturating_sub(1) {
            let i = (v * w + u) as usize;
            let m = mask[i];
            if m != 0 && [i - 1, i + 1, i - w as usize, i + w as usize].iter().any(|&j| mask[j] != m) {
                rgb[i * 3..i * 3 + 3].copy_from_slice(&outline(m));
            }
        }
    }
    let scale = (i64::from(w) / 400).max(2);
    let labels: Vec<(String, [f32; 2])> = report.heaps.iter().map(|hp| (label(hp), hp.centroid_px)).collect();
    for (s, x, y) in place(&labels, scale, (i64::from(w), i64::from(h))) {
        text(&mut rgb, w, h, x, y, scale, &s);
    }
    // Height scale along the bottom left, and the totals above it.
    let bar_w = (i64::from(w) / 4).max(40);
    let (bx, by) = (2 * scale, i64::from(h) - 10 * scale);
    for dx in 0..bar_w {
        let c = colour(dx as f32 / bar_w as f32);
        for dy in 0..2 * scale {
            put(&mut rgb, w, h, bx + dx, by + dy, c);
        }
    }
    text(&mut rgb, w, h, bx, by + 3 * scale, scale, "0");
    let top_label = format!("{top:.2}m");
    text(&mut rgb, w, h, bx + bar_w - 4 * scale * top_label.len() as i64, by + 3 * scale, scale, &top_label);
    let heaps: Vec<_> = report.heaps.iter().filter(|hp| hp.kind == "heap").collect();
    let total: f64 = heaps.iter().map(|hp| hp.volume_m3).sum();
    let objects = report.heaps.iter().filter(|hp| hp.kind == "object").count();
    let mut totals = format!("{} heaps {}", heaps.len(), volume(total));
    if objects > 0 {
        totals += &format!(" {objects} obj");
    }
    text(&mut rgb, w, h, bx, by - 8 * scale, scale, &totals);
    talus_data::dataset::write_rgb_png(path, w, h, &rgb)
}

/// A volume as a label: litres below a cubic metre, cubic metres above.
fn volume(m3: f64) -> String {
    if m3.abs() < 1.0 { format!("{:.2}L", m3 * 1e3) } else { format!("{m3:.2}m3") }
}

fn label(hp: &crate::measure::HeapJson) -> String {
    match hp.kind {
        "object" => format!("#{} obj", hp.id),
        "pit" => format!("#{} -{}", hp.id, volume(hp.volume_m3)),
        _ => format!("#{} {}", hp.id, volume(hp.volume_m3)),
    }
}

/// Places each label centred on its point, moved down (then up) past any label already placed so
/// none overlap; returns each label's top-left corner.
fn place(labels: &[(String, [f32; 2])], scale: i64, (w, h): (i64, i64)) -> Vec<(String, i64, i64)> {
    let mut boxes: Vec<[i64; 4]> = Vec::new();
    let mut out = Vec::new();
    for (s, [cx, cy]) in labels {
        let (bw, bh) = (4 * scale * s.chars().count() as i64 + 2 * scale, 7 * scale);
        let x = (*cx as i64 - bw / 2).clamp(0, (w - bw).max(0));
        let y0 = (*cy as i64 - bh / 2).clamp(0, (h - bh).max(0));
        let free = |y: i64| boxes.iter().all(|b| x + bw <= b[0] || b[2] <= x || y + bh <= b[1] || b[3] <= y);
        let y = (0..64)
            .flat_map(|k| [y0 + k * bh, y0 - k * bh])
            .find(|&y| y >= 0 && y + bh <= h.max(bh) && free(y))
            .unwrap_or(y0);
        boxes.push([x, y, x + bw, y + bh]);
        out.push((s.clone(), x + scale, y + scale));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Thirty labels on one spot (a yard photographed from afar): none overlaps another.
    #[test]
    fn labels_never_overlap() {
        let labels: Vec<_> = (0..30).map(|i| (format!("#{i} 12.5m3"), [400.0, 300.0])).collect();
        let placed = place(&labels, 2, (800, 600));
        let rect = |(s, x, y): &(String, i64, i64)| [*x, *y, x + 8 * s.len() as i64, y + 10];
        for (i, a) in placed.iter().enumerate() {
            for b in &placed[i + 1..] {
                let (a, b) = (rect(a), rect(b));
                assert!(a[2] <= b[0] || b[2] <= a[0] || a[3] <= b[1] || b[3] <= a[1], "{a:?} overlaps {b:?}");
            }
        }
    }
}
