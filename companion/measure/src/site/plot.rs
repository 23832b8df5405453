//! Volume over time per object as a PNG: one colour per object, each measurement a dot with its
//! 2-sigma bar, lines between, a cross where an object was closed; axes in hours and litres or m^3.
//! Text uses a built-in 5x7 pixel font, so the plot needs no font files.

use super::history::History;
use anyhow::Result;
use std::path::Path;

const W: usize = 960;
const H: usize = 540;
const LEFT: usize = 90;
const RIGHT: usize = 250;
const TOP: usize = 40;
const BOTTOM: usize = 60;

const PALETTE: [[u8; 3]; 8] = [
    [31, 119, 180],
    [214, 39, 40],
    [44, 160, 44],
    [255, 127, 14],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [23, 190, 207],
];

/// Rows of a 5x7 glyph, top first, bit 4 the leftmost pixel.
fn glyph(c: char) -> [u8; 7] {
    match c {
        '0' => [14, 17, 19, 21, 25, 17, 14],
        '1' => [4, 12, 4, 4, 4, 4, 14],
        '2' => [14, 17, 1, 2, 4, 8, 31],
        '3' => [31, 2, 4, 2, 1, 17, 14],
        '4' => [2, 6, 10, 18, 31, 2, 2],
        '5' => [31, 16, 30, 1, 1, 17, 14],
        '6' => [6, 8, 16, 30, 17, 17, 14],
        '7' => [31, 1, 2, 4, 8, 8, 8],
        '8' => [14, 17, 17, 14, 17, 17, 14],
        '9' => [14, 17, 17, 15, 1, 2, 12],
        '.' => [0, 0, 0, 0, 0, 12, 12],
        '-' => [0, 0, 0, 31, 0, 0, 0],
        '+' => [0, 4, 4, 31, 4, 4, 0],
        ':' => [0, 12, 12, 0, 12, 12, 0],
        '/' => [1, 1, 2, 4, 8, 16, 16],
        '(' => [2, 4, 8, 8, 8, 4, 2],
        ')' => [8, 4, 2, 2, 2, 4, 8],
        '^' => [4, 10, 17, 0, 0, 0, 0],
        'a' => [0, 0, 14, 1, 15, 17, 15],
        'c' => [0, 0, 14, 16, 16, 17, 14],
        'd' => [1, 1, 13, 19, 17, 17, 15],
        'e' => [0, 0, 14, 17, 31, 16, 14],
        'g' => [0, 15, 17, 17, 15, 1, 14],
        'h' => [16, 16, 22, 25, 17, 17, 17],
        'i' => [4, 0, 12, 4, 4, 4, 14],
        'l' => [12, 4, 4, 4, 4, 4, 14],
        'm' => [0, 0, 26, 21, 21, 17, 17],
        'n' => [0, 0, 22, 25, 17, 17, 17],
        'o' => [0, 0, 14, 17, 17, 17, 14],
        'p' => [0, 0, 30, 17, 30, 16, 16],
        'r' => [0, 0, 22, 25, 16, 16, 16],
        's' => [0, 0, 14, 16, 14, 1, 30],
        't' => [8, 8, 28, 8, 8, 9, 6],
        'u' => [0, 0, 17, 17, 17, 19, 13],
        'v' => [0, 0, 17, 17, 17, 10, 4],
        'w' => [0, 0, 17, 17, 21, 21, 10],
        'x' => [0, 0, 17, 10, 4, 10, 17],
        'y' => [0, 0, 17, 17, 15, 1, 14],
        'L' => [16, 16, 16, 16, 16, 16, 31],
        'V' => [17, 17, 17, 17, 17, 10, 4],
        _ => [0; 7],
    }
}

struct Canvas {
    px: Vec<u8>,
}

impl Canvas {
    fn set(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < W && (y as usize) < H {
            let i = 3 * (y as usize * W + x as usize);
            self.px[i..i + 3].copy_from_slice(&c);
        }
    }
    fn line(&mut self, a: (f64, f64), b: (f64, f64), c: [u8; 3]) {
        let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
        for k in 0..=n {
            let t = k as f64 / n as f64;
            self.set((a.0 + t * (b.0 - a.0)).round() as i64, (a.1 + t * (b.1 - a.1)).round() as i64, c);
        }
    }
    fn dot(&mut self, p: (f64, f64), r: i64, c: [u8; 3]) {
        for dy in -r..=r {
            for dx in -r..=r {
                if dx * dx + dy * dy <= r * r {
                    self.set(p.0.round() as i64 + dx, p.1.round() as i64 + dy, c);
                }
            }
        }
    }
    /// Text at 2x scale with its top-left corner at (x, y).
    fn text(&mut self, x: i64, y: i64, s: &str, c: [u8; 3]) {
        for (k, ch) in s.chars().enumerate() {
            let g = glyph(ch);
            for (row, bits) in g.iter().enumerate() {
                for col in 0..5 {
                    if bits >> (4 - col) & 1 != 0 {
                        for (sx, sy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                            self.set(x + 12 * k as i64 + 2 * col + sx, y + 2 * row as i64 + sy, c);
                        }
                    }
                }
            }
        }
    }
}

/// A round step for about `n` ticks over `span`.
fn tick_step(span: f64, n: f64) -> f64 {
    let raw = (span / n).max(1e-12);
    let p = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 5.0, 10.0].iter().map(|m| m * p).find(|&s| s >= raw).unwrap_or(10.0 * p)
}

fn label(v: f64, step: f64) -> String {
    let decimals = (-step.log10().floor()).max(0.0) as usize;
    format!("{v:.decimals$}")
}

/// Draws the history into a PNG at `path`.
pub fn write(path: &Path, h: &History) -> Result<()> {
    let mut cv = Canvas { px: vec![255u8; W * H * 3] };
    let t0 = h.objects.iter().flat_map(|o| o.points.iter().map(|p| p.t_us)).min().unwrap_or(0);
    let hours = |t: u64| t.saturating_sub(t0) as f64 / 3.6e9;
    let t_end = h
        .objects
        .iter()
        .flat_map(|o| o.points.iter().map(|p| p.t_us).chain(o.closed_us))
        .map(hours)
        .fold(0.0, f64::max)
        .max(1e-3);
    let vmax = h
        .objects
        .iter()
        .flat_map(|o| o.points.iter().map(|p| p.volume_m3 + 2.0 * p.sigma_m3))
        .fold(0.0, f64::max)
        .max(1e-6);
    // Small sites read better in litres.
    let (scale, unit) = if vmax < 1.0 { (1e3, "L") } else { (1.0, "m3") };
    let (x0, x1, y0, y1) = (LEFT as f64, (W - RIGHT) as f64, (H - BOTTOM) as f64, TOP as f64);
    let tstep = tick_step(t_end, 6.0);
    let t_top = (t_end / tstep).ceil() * tstep;
    let vstep = tick_step(vmax * scale, 6.0);
    let v_top = (vmax * scale / vstep).ceil() * vstep;
    let px = |t: f64, v: f64| (x0 + (x1 - x0) * t / t_top, y0 + (y1 - y0) * v * scale / v_top);
    let (grey, black) = ([225, 225, 225], [0, 0, 0]);
    let mut k = 0.0;
    while k <= t_top + 1e-9 {
        let (x, _) = px(k, 0.0);
        cv.line((x, y0), (x, y1), grey);
        let l = label(k, tstep);
        cv.text(x as i64 - 6 * l.len() as i64, y0 as i64 + 8, &l, black);
        k += tstep;
    }
    let mut v = 0.0;
    while v <= v_top + 1e-9 {
        let (_, y) = px(0.0, v / scale);
        cv.line((x0, y), (x1, y), grey);
        let l = label(v, vstep);
        cv.text(x0 as i64 - 8 - 12 * l.len() as i64, y as i64 - 7, &l, black);
        v += vstep;
    }
    cv.line((x0, y0), (x1, y0), black);
    cv.line((x0, y0), (x0, y1), black);
    cv.text((x0 + x1) as i64 / 2 - 60, H as i64 - 28, "time (h)", black);
    cv.text(8, 10, &format!("volume ({unit})"), black);
    for (n, o) in h.objects.iter().enumerate() {
        let c = PALETTE[n % PALETTE.len()];
        let pts: Vec<(f64, f64)> = o.points.iter().map(|p| px(hours(p.t_us), p.volume_m3)).collect();
        for w in pts.windows(2) {
            cv.line(w[0], w[1], c);
        }
        for (p, q) in o.points.iter().zip(&pts) {
            let (_, lo) = px(0.0, (p.volume_m3 - 2.0 * p.sigma_m3).max(0.0));
            let (_, hi) = px(0.0, p.volume_m3 + 2.0 * p.sigma_m3);
            cv.line((q.0, lo), (q.0, hi), c);
            cv.line((q.0 - 3.0, lo), (q.0 + 3.0, lo), c);
            cv.line((q.0 - 3.0, hi), (q.0 + 3.0, hi), c);
            cv.dot(*q, 3, c);
        }
        if let (Some(t), Some(last)) = (o.closed_us, pts.last()) {
            let (x, _) = px(hours(t), 0.0);
            let y = last.1;
            cv.line(*last, (x, y), [160, 160, 160]);
            for d in -6..=6 {
                let d = f64::from(d);
                cv.set((x + d) as i64, (y + d) as i64, c);
                cv.set((x + d) as i64, (y - d) as i64, c);
            }
        }
        let ly = TOP as i64 + 24 * n as i64;
        let lx = (W - RIGHT + 16) as i64;
        cv.line((lx as f64, ly as f64 + 7.0), (lx as f64 + 20.0, ly as f64 + 7.0), c);
        cv.dot((lx as f64 + 10.0, ly as f64 + 7.0), 3, c);
        let state = if o.status == "closed" { " x" } else { "" };
        let rate = o.rate_m3_per_h.map_or_else(String::new, |r| format!(" {:+.2}{unit}/h", r * scale));
        cv.text(lx + 28, ly, &format!("{} {}{rate}{state}", o.id, o.kind), black);
    }
    talus_data::dataset::write_rgb_png(path, W as u32, H as u32, &cv.px)
}
