//! The plan of a site as a PNG: every object's latest outline in the site frame (x east, y north, one
//! metre the same length both ways), heaps in ochre, pits in violet, closed objects grey, each
//! labelled with its id and latest volume. Objects filed before outlines were kept are drawn as a
//! circle of their footprint's area at their centroid.

use anyhow::{Context, Result};
use plotters::prelude::*;
use talus_core::ObjectKind;
use talus_measure::site::Record;
use talus_measure::site::history::History;

const SIZE: u32 = 720;

/// Each object's latest outline, (east, north) metres.
fn outlines(records: &[Record], h: &History) -> Vec<(u32, Vec<(f64, f64)>)> {
    h.objects
        .iter()
        .filter_map(|o| {
            let last = records.iter().rev().find_map(|r| match r {
                Record::Measurement(m) if m.id == o.id => Some(m),
                _ => None,
            })?;
            let ring: Vec<(f64, f64)> = if last.outline_m.len() >= 3 {
                last.outline_m.iter().map(|p| (p[1], p[0])).collect()
            } else {
                let r = (last.footprint_m2 / std::f64::consts::PI).sqrt().max(0.05);
                (0..32)
                    .map(|k| {
                        let a = f64::from(k) * std::f64::consts::TAU / 32.0;
                        (last.centroid_m[1] + r * a.cos(), last.centroid_m[0] + r * a.sin())
                    })
                    .collect()
            };
            Some((o.id, ring))
        })
        .collect()
}

/// The plan as PNG bytes.
pub fn png(records: &[Record], h: &History) -> Result<Vec<u8>> {
    let mut px = vec![255u8; (SIZE * SIZE * 3) as usize];
    draw(&mut px, records, h).context("drawing the site plan")?;
    talus_data::dataset::rgb_png_bytes(SIZE, SIZE, &px)
}

fn draw(px: &mut [u8], records: &[Record], h: &History) -> Result<()> {
    let family = talus_measure::font::family()?;
    let font = |size: f64| TextStyle::from((family, size).into_font()).color(&BLACK);
    let root = BitMapBackend::with_buffer(px, (SIZE, SIZE)).into_drawing_area();
    let shapes = outlines(records, h);
    let pts = shapes.iter().flat_map(|(_, r)| r.iter().copied());
    let (mut e0, mut e1, mut n0, mut n1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (e, n) in pts {
        (e0, e1, n0, n1) = (e0.min(e), e1.max(e), n0.min(n), n1.max(n));
    }
    if shapes.is_empty() {
        (e0, e1, n0, n1) = (-1.0, 1.0, -1.0, 1.0);
    }
    // A square window, so a metre east is as long as a metre north.
    let half = ((e1 - e0).max(n1 - n0) * 0.6).max(0.5);
    let (ce, cn) = ((e0 + e1) / 2.0, (n0 + n1) / 2.0);
    let mut chart = ChartBuilder::on(&root)
        .margin(16)
        .caption("Plan: latest outlines (site frame)", font(22.0))
        .x_label_area_size(44)
        .y_label_area_size(60)
        .build_cartesian_2d(ce - half..ce + half, cn - half..cn + half)?;
    chart
        .configure_mesh()
        .x_desc("east (m)")
        .y_desc("north (m)")
        .label_style(font(14.0))
        .axis_desc_style(font(16.0))
        .light_line_style(RGBColor(238, 238, 238))
        .draw()?;
    for (id, ring) in &shapes {
        let Some(o) = h.objects.iter().find(|o| o.id == *id) else { continue };
        let colour = match (o.status, o.kind) {
            ("closed", _) => RGBColor(170, 170, 170),
            (_, ObjectKind::Pit) => RGBColor(148, 103, 189),
            _ => RGBColor(214, 150, 40),
        };
        chart.draw_series([Polygon::new(ring.clone(), colour.mix(0.45).filled())])?;
        let mut closed = ring.clone();
        closed.push(ring[0]);
        chart.draw_series([PathElement::new(closed, colour.stroke_width(2))])?;
        let (se, sn) = ring.iter().fold((0.0, 0.0), |(a, b), p| (a + p.0, b + p.1));
        let c = (se / ring.len() as f64, sn / ring.len() as f64);
        let v = o.points.last().map_or(0.0, |p| p.volume_m3);
        let text = format!("#{id} {}", crate::page::m3(v));
        let (x, y) = chart.backend_coord(&c);
        let style = font(14.0);
        let (tw, _) = root.estimate_text_size(&text, &style)?;
        root.draw_text(&text, &style, (x - tw as i32 / 2, y - 7))?;
    }
    root.present()?;
    Ok(())
}
