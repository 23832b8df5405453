//! `--report out.png`: the first frame as a height colour map (below the ground in purple), heap, pit
//! and object outlines in their own colours, and in DejaVu Sans (through plotters): each object's id
//! and volume (a pit's with a minus: volume below the ground; tonnes where a density is known) placed
//! so no two labels overlap, a colour bar of heights, a scale bar on the ground, the totals and, when
//! the dataset has a tlog, the UTC time of the hover.

use crate::measure::{HeapJson, Report};
use anyhow::{Context, Result};
use plotters::prelude::*;
use std::path::Path;
use talus_core::Intrinsics;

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
    let png = png(k, depth, units_per_m, mask, report)?;
    std::fs::write(path, png).with_context(|| format!("writing {}", path.display()))
}

/// The report picture of the first frame as PNG bytes (for a file, or a site store).
pub fn png(k: &Intrinsics, depth: &[u16], units_per_m: f32, mask: &[u16], report: &Report) -> Result<Vec<u8>> {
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
    // The ground sample distance where the image centre's ray meets the ground: the scale bar's metres.
    let gsd_m = plane.intersect(k, k.cx(), k.cy()).map(|p| k.gsd_m(p[2])).filter(|g| g.is_finite() && *g > 0.0);
    annotate(&mut rgb, (w, h), report, top, gsd_m).context("drawing the report's text")?;
    talus_data::dataset::rgb_png_bytes(w, h, &rgb)
}

/// Labels, colour bar, scale bar, totals and time, drawn over the height map.
fn annotate(rgb: &mut [u8], (w, h): (u32, u32), report: &Report, top_m: f32, gsd_m: Option<f32>) -> Result<()> {
    let family = crate::font::family()?;
    let root = BitMapBackend::with_buffer(rgb, (w, h)).into_drawing_area();
    let size = (f64::from(h) / 36.0).clamp(11.0, 40.0);
    let white = TextStyle::from((family, size).into_font()).color(&WHITE);
    let small = TextStyle::from((family, size * 0.8).into_font()).color(&WHITE);
    let backing = RGBAColor(15, 15, 20, 0.75).filled();
    let pad = (size / 4.0).round() as i32;
    let text_size =
        |s: &str, st: &TextStyle| root.estimate_text_size(s, st).map_or((0, 0), |(a, b)| (a as i32, b as i32));

    // Each object's label, centred on it and moved off any label placed before.
    let labels: Vec<(String, [f32; 2], (i32, i32))> = report
        .heaps
        .iter()
        .map(|hp| {
            let s = label(hp);
            let (tw, th) = text_size(&s, &white);
            (s, hp.centroid_px, (tw + 2 * pad, th + 2 * pad))
        })
        .collect();
    for (s, x, y, (bw, bh)) in place(&labels, (w as i32, h as i32)) {
        root.draw(&Rectangle::new([(x, y), (x + bw, y + bh)], backing))?;
        root.draw_text(&s, &white, (x + pad, y + pad))?;
    }

    // The legend, bottom left: totals, time, colour bar, scale bar.
    let heaps: Vec<&HeapJson> = report.heaps.iter().filter(|hp| hp.kind == "heap").collect();
    let pits = report.heaps.iter().filter(|hp| hp.kind == "pit").count();
    let objects = report.heaps.iter().filter(|hp| hp.kind == "object").count();
    let total: f64 = heaps.iter().map(|hp| hp.volume_m3).sum();
    let mut totals = format!("{} heap{} {}", heaps.len(), if heaps.len() == 1 { "" } else { "s" }, volume(total));
    let masses: Option<f64> = heaps.iter().map(|hp| hp.mass_t).sum();
    if let Some(t) = masses.filter(|_| !heaps.is_empty()) {
        totals += &format!(", {}", mass(t));
    }
    if pits > 0 {
        totals += &format!(", {pits} pit{}", if pits == 1 { "" } else { "s" });
    }
    if objects > 0 {
        totals += &format!(", {objects} object{} (not in the total)", if objects == 1 { "" } else { "s" });
    }
    let when = report.telemetry.as_ref().and_then(|t| t.start_utc.as_ref()).map(|t| format!("{t} UTC"));
    let bar_w = (w as i32 / 4).max(60);
    let bar_h = (size * 0.6).round() as i32;
    let line = text_size("0", &small).1.max(1) + pad;
    let lines = 1 + i32::from(when.is_some());
    let scale = gsd_m.map(|g| scale_bar_m(f64::from(g), f64::from(w) / 5.0));
    let box_w =
        text_size(&totals, &white).0.max(bar_w + 4 * pad).max(when.as_ref().map_or(0, |t| text_size(t, &small).0));
    let box_h = lines * (text_size("0", &white).1 + pad) + 2 * (bar_h + line + pad) + 2 * pad;
    let (x0, y0) = (pad, h as i32 - box_h - pad);
    root.draw(&Rectangle::new([(x0, y0), (x0 + box_w + 2 * pad, y0 + box_h)], backing))?;
    let (x, mut y) = (x0 + pad, y0 + pad);
    root.draw_text(&totals, &white, (x, y))?;
    y += text_size("0", &white).1 + pad;
    if let Some(t) = &when {
        root.draw_text(t, &small, (x, y))?;
        y += text_size("0", &white).1 + pad;
    }
    // Colour bar: the ground to the highest top; a pit's depth in purple to the left of zero.
    let below = if pits > 0 { bar_w / 5 } else { 0 };
    for dx in 0..bar_w {
        let t = (dx - below) as f32 / (bar_w - below) as f32;
        let [r, g, b] = colour(if dx < below { -(below - dx) as f32 / below as f32 } else { t });
        root.draw(&Rectangle::new([(x + dx, y), (x + dx + 1, y + bar_h)], RGBColor(r, g, b).filled()))?;
    }
    let zero = "0 m";
    root.draw_text(zero, &small, (x + below - text_size(zero, &small).0 / 2 * i32::from(below > 0), y + bar_h + pad))?;
    let top_label = format!("{top_m:.2} m above the ground");
    root.draw_text(&top_label, &small, (x + bar_w - text_size(&top_label, &small).0, y + bar_h + pad))?;
    y += bar_h + line + pad;
    // Scale bar: alternate black and white quarters of a round length on the ground.
    if let (Some(g), Some(len_m)) = (gsd_m, scale) {
        let len_px = (len_m / f64::from(g)).round() as i32;
        for q in 0..4 {
            let c = if q % 2 == 0 { WHITE } else { RGBColor(40, 40, 40) };
            root.draw(&Rectangle::new([(x + q * len_px / 4, y), (x + (q + 1) * len_px / 4, y + bar_h)], c.filled()))?;
        }
        root.draw(&Rectangle::new([(x, y), (x + len_px, y + bar_h)], WHITE))?;
        let s = format!("{} on the ground", metres(len_m));
        root.draw_text(&s, &small, (x, y + bar_h + pad))?;
    }
    root.present()?;
    Ok(())
}

/// The longest round length (1, 2 or 5 x 10^k m) whose bar fits in `max_px` pixels at `gsd_m` metres
/// a pixel.
pub fn scale_bar_m(gsd_m: f64, max_px: f64) -> f64 {
    let max_m = (gsd_m * max_px).max(1e-9);
    let p = 10f64.powf(max_m.log10().floor());
    [5.0, 2.0, 1.0].iter().map(|m| m * p).find(|&l| l <= max_m).unwrap_or(p)
}

/// A length as people write it: cm below a metre.
fn metres(m: f64) -> String {
    if m < 1.0 { format!("{:.0} cm", m * 100.0) } else { format!("{m:.0} m") }
}

/// A volume as a label: litres below a cubic metre, cubic metres above.
fn volume(m3: f64) -> String {
    if m3.abs() < 1.0 { format!("{:.2} L", m3 * 1e3) } else { format!("{m3:.2} m³") }
}

/// A mass as a label: kilograms below a tonne, tonnes above.
fn mass(t: f64) -> String {
    if t.abs() < 1.0 { format!("{:.1} kg", t * 1e3) } else { format!("{t:.1} t") }
}

fn label(hp: &HeapJson) -> String {
    match hp.kind {
        "object" => format!("#{} object", hp.id),
        "pit" => format!("#{} pit -{}", hp.id, volume(hp.volume_m3)),
        _ => match hp.mass_t {
            Some(t) => format!("#{} {} {}", hp.id, volume(hp.volume_m3), mass(t)),
            None => format!("#{} {}", hp.id, volume(hp.volume_m3)),
        },
    }
}

/// Places each label's box (its size in pixels given) centred on its point, moved down (then up) past
/// any box already placed so none overlap; returns each box's top-left corner and size.
fn place(labels: &[(String, [f32; 2], (i32, i32))], (w, h): (i32, i32)) -> Vec<(String, i32, i32, (i32, i32))> {
    let mut boxes: Vec<[i32; 4]> = Vec::new();
    let mut out = Vec::new();
    for (s, [cx, cy], (bw, bh)) in labels {
        let (bw, bh) = (*bw, (*bh).max(1));
        let x = (*cx as i32 - bw / 2).clamp(0, (w - bw).max(0));
        let y0 = (*cy as i32 - bh / 2).clamp(0, (h - bh).max(0));
        let free = |y: i32| boxes.iter().all(|b| x + bw <= b[0] || b[2] <= x || y + bh <= b[1] || b[3] <= y);
        let y = (0..64)
            .flat_map(|k| [y0 + k * bh, y0 - k * bh])
            .find(|&y| y >= 0 && y + bh <= h.max(bh) && free(y))
            .unwrap_or(y0);
        boxes.push([x, y, x + bw, y + bh]);
        out.push((s.clone(), x, y, (bw, bh)));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Thirty labels on one spot (a yard photographed from afar): none overlaps another.
    #[test]
    fn labels_never_overlap() {
        let labels: Vec<_> = (0..30).map(|i| (format!("#{i} 12.5 m³"), [400.0, 300.0], (90, 18))).collect();
        let placed = place(&labels, (800, 600));
        let rect = |(_, x, y, (bw, bh)): &(String, i32, i32, (i32, i32))| [*x, *y, x + bw, y + bh];
        for (i, a) in placed.iter().enumerate() {
            for b in &placed[i + 1..] {
                let (a, b) = (rect(a), rect(b));
                assert!(a[2] <= b[0] || b[2] <= a[0] || a[3] <= b[1] || b[3] <= a[1], "{a:?} overlaps {b:?}");
            }
        }
    }

    /// The scale bar is the longest 1/2/5 x 10^k m within a fifth of the picture's width.
    #[test]
    fn the_scale_bar_is_a_round_length_within_a_fifth_of_the_width() {
        for (gsd, w) in [(0.0075, 1920.0), (0.0142, 1280.0), (0.0014, 1280.0), (0.028, 1920.0), (0.1, 640.0)] {
            let max_px = w / 5.0;
            let l = scale_bar_m(gsd, max_px);
            assert!(l / gsd <= max_px + 1e-9, "{l} m is {} px, over {max_px}", l / gsd);
            let p = 10f64.powf(l.log10().floor());
            let m = l / p;
            assert!([1.0, 2.0, 5.0].iter().any(|r| (m - r).abs() < 1e-9), "{l} m is not round");
            let next = [2.0, 5.0, 10.0][[1.0, 2.0, 5.0].iter().position(|r| (m - r).abs() < 1e-9).unwrap()] * p;
            assert!(next / gsd > max_px, "{next} m would fit too: {l} m is not the longest");
        }
        assert_eq!(scale_bar_m(0.0075, 384.0), 2.0);
    }
}
