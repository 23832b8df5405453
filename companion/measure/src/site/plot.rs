//! Volume over time per object as a PNG, drawn with plotters in the embedded DejaVu Sans: a UTC date
//! and time axis with round ticks, each measurement a dot with its 2-sigma bar, lines between, changes
//! beyond 2 sigma ringed, a cross where an object was closed, and a legend beside the chart with each
//! object's kind, trend and rate.

use super::history::History;
use super::utc;
use anyhow::{Context, Result};
use plotters::prelude::*;
use std::path::Path;

const W: u32 = 1280;
const H: u32 = 720;
/// The legend's column, right of the chart.
const LEGEND_W: u32 = 330;

const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

/// Round steps of a time axis, seconds: minutes, hours, days, a week.
const STEPS_S: [u64; 14] =
    [60, 300, 600, 900, 1800, 3600, 7200, 10_800, 21_600, 43_200, 86_400, 172_800, 604_800, 2_592_000];

/// The ticks of a time axis over `[t0_s, t1_s]` (UTC seconds): the smallest round step that gives at
/// most `max` ticks, each tick a multiple of it (so whole hours, and days at UTC midnight). Returns
/// the ticks and the step.
pub fn time_ticks(t0_s: u64, t1_s: u64, max: usize) -> (Vec<u64>, u64) {
    let span = t1_s.saturating_sub(t0_s).max(1);
    let max = max.max(2) as u64;
    let step = STEPS_S.iter().copied().find(|s| span / s < max).unwrap_or_else(|| {
        let month = STEPS_S[STEPS_S.len() - 1];
        month * span.div_ceil(month * (max - 1))
    });
    let first = t0_s.div_ceil(step) * step;
    ((first..=t1_s).step_by(step as usize).collect(), step)
}

/// A tick's label: `MM-DD HH:MM` while the step is under a day, the date `YYYY-MM-DD` from a day up.
pub fn tick_label(t_s: u64, step_s: u64) -> String {
    let s = utc(t_s.saturating_mul(1_000_000));
    if step_s >= 86_400 { s[..10].to_string() } else { s[5..16].to_string() }
}

/// Draws the history into a PNG at `path`.
pub fn write(path: &Path, h: &History) -> Result<()> {
    talus_data::dataset::write_rgb_png(path, W, H, &pixels(h)?)
}

/// The history plot as PNG bytes (the dashboard serves it).
pub fn png(h: &History) -> Result<Vec<u8>> {
    talus_data::dataset::rgb_png_bytes(W, H, &pixels(h)?)
}

fn pixels(h: &History) -> Result<Vec<u8>> {
    let mut px = vec![255u8; (W * H * 3) as usize];
    draw(&mut px, h).context("drawing the history plot")?;
    Ok(px)
}

fn draw(px: &mut [u8], h: &History) -> Result<()> {
    let family = crate::font::family()?;
    let font = |size: f64| TextStyle::from((family, size).into_font()).color(&BLACK);
    let root = BitMapBackend::with_buffer(px, (W, H)).into_drawing_area();
    let (plot, legend) = root.split_horizontally(W - LEGEND_W);

    let secs = |t_us: u64| t_us as f64 * 1e-6;
    let times: Vec<f64> =
        h.objects.iter().flat_map(|o| o.points.iter().map(|p| p.t_us).chain(o.closed_us)).map(secs).collect();
    let (mut t0, mut t1) = times.iter().fold((f64::MAX, f64::MIN), |(a, b), &t| (a.min(t), b.max(t)));
    if times.is_empty() {
        (t0, t1) = (0.0, 3600.0);
    }
    let pad = ((t1 - t0) * 0.04).max(900.0);
    let (t0, t1) = (t0 - pad, t1 + pad);
    let vmax = h
        .objects
        .iter()
        .flat_map(|o| o.points.iter().map(|p| p.volume_m3 + 2.0 * p.sigma_m3))
        .fold(0.0, f64::max)
        .max(1e-6);
    // Small sites read better in litres.
    let (scale, unit) = if vmax < 1.0 { (1e3, "L") } else { (1.0, "m³") };
    let (ticks, step) = time_ticks(t0.max(0.0) as u64, t1.max(0.0) as u64, 8);
    let mut chart = ChartBuilder::on(&plot)
        .margin(24)
        .caption(format!("Volume over time: {} objects, {} surveys", h.objects.len(), h.surveys), font(26.0))
        .x_label_area_size(56)
        .y_label_area_size(84)
        .build_cartesian_2d(t0..t1, 0.0..vmax * scale * 1.08)?;
    // plotters' own x ticks are round seconds, not round times: the mesh draws none, the UTC ticks
    // below are drawn by hand at their places.
    chart
        .configure_mesh()
        .x_labels(0)
        .disable_x_mesh()
        .y_label_formatter(&|v| format!("{v}"))
        .x_desc("time (UTC)")
        .y_desc(format!("volume ({unit}), bars 2σ"))
        .label_style(font(16.0))
        .axis_desc_style(font(18.0))
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(215, 215, 215))
        .draw()?;
    let vtop = vmax * scale * 1.08;
    for &t in &ticks {
        let t = t as f64;
        chart.draw_series(LineSeries::new([(t, 0.0), (t, vtop)], RGBColor(220, 220, 220)))?;
    }
    let tick_font = font(16.0).pos(plotters::style::text_anchor::Pos::new(
        plotters::style::text_anchor::HPos::Center,
        plotters::style::text_anchor::VPos::Top,
    ));
    for &t in &ticks {
        let (x, y) = chart.backend_coord(&(t as f64, 0.0));
        root.draw(&PathElement::new(vec![(x, y), (x, y + 6)], BLACK))?;
        root.draw_text(&tick_label(t, step), &tick_font, (x, y + 10))?;
    }
    for (n, o) in h.objects.iter().enumerate() {
        let c = PALETTE[n % PALETTE.len()];
        let pts: Vec<(f64, f64)> = o.points.iter().map(|p| (secs(p.t_us), p.volume_m3 * scale)).collect();
        chart.draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(2)))?;
        chart.draw_series(o.points.iter().map(|p| {
            let (t, v, s) = (secs(p.t_us), p.volume_m3 * scale, 2.0 * p.sigma_m3 * scale);
            ErrorBar::new_vertical(t, (v - s).max(0.0), v, v + s, c.stroke_width(2), 10)
        }))?;
        chart.draw_series(pts.iter().map(|&q| Circle::new(q, 4, c.filled())))?;
        chart.draw_series(
            o.points
                .iter()
                .zip(&pts)
                .filter(|(p, _)| p.significant)
                .map(|(_, &q)| Circle::new(q, 10, c.stroke_width(2))),
        )?;
        if let (Some(t), Some(&last)) = (o.closed_us, pts.last()) {
            let end = (secs(t), last.1);
            chart.draw_series(LineSeries::new([last, end], RGBColor(160, 160, 160).stroke_width(1)))?;
            chart.draw_series([Cross::new(end, 8, c.stroke_width(3))])?;
        }
    }

    // The legend: one row per object, then the key to the marks.
    let row = 26;
    let mut y = 40;
    legend.draw_text("Objects", &font(20.0), (10, y))?;
    y += row + 6;
    for (n, o) in h.objects.iter().enumerate().take(16) {
        let c = PALETTE[n % PALETTE.len()];
        legend.draw(&PathElement::new(vec![(10, y + 9), (36, y + 9)], c.stroke_width(2)))?;
        legend.draw(&Circle::new((23, y + 9), 4, c.filled()))?;
        let rate = o.rate_m3_per_h.map_or_else(String::new, |r| format!(", {:+.2} {unit}/h", r * scale));
        let state = if o.status == "closed" { ", closed" } else { "" };
        legend.draw_text(&format!("#{} {} {}{rate}{state}", o.id, o.kind, o.trend), &font(15.0), (44, y))?;
        y += row;
    }
    if h.objects.len() > 16 {
        legend.draw_text(&format!("and {} more", h.objects.len() - 16), &font(15.0), (44, y))?;
        y += row;
    }
    y += row;
    let grey = RGBColor(90, 90, 90);
    legend.draw(&Circle::new((23, y + 9), 10, grey.stroke_width(2)))?;
    legend.draw_text("change beyond 2σ", &font(15.0), (44, y))?;
    y += row + 4;
    legend.draw(&Cross::new((23, y + 9), 8, grey.stroke_width(3)))?;
    legend.draw_text("closed: in view and gone", &font(15.0), (44, y))?;
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::site::parse_time_us;

    /// Six hours of surveys get whole-hour ticks labelled with the date and the time; ten days get
    /// ticks at UTC midnight labelled with the date alone; a year still gets at most eight ticks.
    #[test]
    fn ticks_are_utc_dates_and_times() {
        let s = |t: &str| parse_time_us(t).unwrap() / 1_000_000;
        let (ticks, step) = time_ticks(s("2026-12-15T07:30:05Z"), s("2026-12-15T13:40:00Z"), 8);
        assert_eq!(step, 3600);
        let labels: Vec<_> = ticks.iter().map(|&t| tick_label(t, step)).collect();
        assert_eq!(labels, ["12-15 08:00", "12-15 09:00", "12-15 10:00", "12-15 11:00", "12-15 12:00", "12-15 13:00"]);

        let (ticks, step) = time_ticks(s("2026-12-10T18:00:00Z"), s("2026-12-20T06:00:00Z"), 8);
        assert_eq!(step, 2 * 86_400);
        assert!(ticks.iter().all(|t| t % 86_400 == 0), "{ticks:?}");
        assert_eq!(tick_label(ticks[0], step), "2026-12-11");
        assert!(ticks.len() <= 8 && ticks.len() >= 4, "{ticks:?}");

        let (ticks, step) = time_ticks(s("2026-01-01T00:00:00Z"), s("2026-12-31T00:00:00Z"), 8);
        assert!(ticks.len() <= 8 && ticks.len() >= 3, "{} ticks of {step} s", ticks.len());
        assert_eq!(tick_label(ticks[0], step).len(), 10);

        // Minutes apart: minute ticks.
        let (_, step) = time_ticks(s("2026-12-15T07:30:00Z"), s("2026-12-15T07:34:00Z"), 8);
        assert_eq!(step, 60);
    }
}
