//! Each object's volume over time, its change rate with an uncertainty, and the changes that stand out.
//!
//! The rate is the weighted least-squares slope of volume on time (weights 1/sigma^2). Its 1-sigma comes
//! from the fit's covariance, scaled up by the scatter when the points disagree with a straight line more
//! than their sigmas say (reduced chi-square above 1), so an unsteady heap is not given a falsely tight
//! rate. A change between consecutive measurements is flagged when it exceeds 2 sigma of the difference.

use super::{Record, utc};
use serde::Serialize;
use talus_core::ObjectKind;

/// One measurement in a series.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Point {
    pub t_us: u64,
    pub flight: String,
    pub volume_m3: f64,
    pub sigma_m3: f64,
    /// Tonnes and their 1-sigma, where the measurement knew a density.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mass_t: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mass_sigma_t: Option<f64>,
    pub confidence: f64,
    /// Since the previous measurement, m^3, and whether it exceeds 2 sigma.
    pub change_m3: Option<f64>,
    pub significant: bool,
}

/// One object's history.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ObjectHistory {
    pub id: u32,
    pub kind: ObjectKind,
    /// `open`, or `closed` (in view and gone) with when.
    pub status: &'static str,
    pub closed_us: Option<u64>,
    pub points: Vec<Point>,
    /// Weighted least-squares slope, m^3 per hour, and its 1-sigma (None with fewer than two times).
    pub rate_m3_per_h: Option<f64>,
    pub rate_sigma_m3_per_h: Option<f64>,
    /// `growing`, `shrinking` (rate beyond 2 sigma) or `steady`.
    pub trend: &'static str,
    /// The material its latest measurement that named one named.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub material: Option<String>,
}

/// The whole site.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct History {
    pub objects: Vec<ObjectHistory>,
    pub surveys: usize,
    pub flights: usize,
    pub measurements: usize,
    /// Lines the log could not trust (CRC mismatch) and a torn last line, skipped.
    pub corrupt_lines: usize,
    pub torn_tail: bool,
}

/// Weighted straight-line fit of `(hours, value, sigma)`: slope and its 1-sigma.
pub fn rate(points: &[(f64, f64, f64)]) -> Option<(f64, f64)> {
    let (mut s, mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for &(x, y, sig) in points {
        let w = 1.0 / sig.max(1e-12).powi(2);
        s += w;
        sx += w * x;
        sy += w * y;
        sxx += w * x * x;
        sxy += w * x * y;
    }
    let det = s * sxx - sx * sx;
    if points.len() < 2 || det <= 1e-12 * s * s {
        return None;
    }
    let b = (s * sxy - sx * sy) / det;
    let a = (sy - b * sx) / s;
    let mut var_b = s / det;
    if points.len() > 2 {
        let chi2: f64 = points.iter().map(|&(x, y, sig)| ((y - a - b * x) / sig.max(1e-12)).powi(2)).sum();
        let red = chi2 / (points.len() - 2) as f64;
        if red > 1.0 {
            var_b *= red;
        }
    }
    Some((b, var_b.sqrt()))
}

/// Builds the history from the log's records.
pub fn build(records: &[Record], corrupt_lines: usize, torn_tail: bool) -> History {
    let mut objects: Vec<ObjectHistory> = Vec::new();
    let (mut surveys, mut measurements) = (0, 0);
    let mut flights: Vec<&str> = Vec::new();
    for r in records {
        match r {
            Record::Survey(s) => {
                surveys += 1;
                if !flights.contains(&s.flight.as_str()) {
                    flights.push(&s.flight);
                }
            }
            Record::Measurement(m) => {
                measurements += 1;
                let o = match objects.iter_mut().position(|o| o.id == m.id) {
                    Some(i) => &mut objects[i],
                    None => {
                        objects.push(ObjectHistory {
                            id: m.id,
                            kind: m.kind,
                            status: "open",
                            closed_us: None,
                            points: Vec::new(),
                            rate_m3_per_h: None,
                            rate_sigma_m3_per_h: None,
                            trend: "steady",
                            material: None,
                        });
                        objects.last_mut().expect("just pushed")
                    }
                };
                if m.material.is_some() {
                    o.material.clone_from(&m.material);
                }
                o.points.push(Point {
                    t_us: m.t_us,
                    flight: m.flight.clone(),
                    volume_m3: m.volume_m3,
                    sigma_m3: m.sigma_m3,
                    mass_t: m.mass_t,
                    mass_sigma_t: m.mass_sigma_t,
                    confidence: m.confidence,
                    change_m3: None,
                    significant: false,
                });
            }
            Record::Closed(c) => {
                if let Some(o) = objects.iter_mut().find(|o| o.id == c.id) {
                    o.status = "closed";
                    o.closed_us = Some(c.t_us);
                }
            }
            Record::Origin(_) => {}
        }
    }
    for o in &mut objects {
        o.points.sort_by_key(|p| p.t_us);
        for i in 1..o.points.len() {
            let (a, b) = (&o.points[i - 1], &o.points[i]);
            let d = b.volume_m3 - a.volume_m3;
            let s = a.sigma_m3.hypot(b.sigma_m3);
            o.points[i].change_m3 = Some(d);
            o.points[i].significant = d.abs() > 2.0 * s;
        }
        let t0 = o.points.first().map_or(0, |p| p.t_us);
        let pts: Vec<(f64, f64, f64)> =
            o.points.iter().map(|p| (p.t_us.saturating_sub(t0) as f64 / 3.6e9, p.volume_m3, p.sigma_m3)).collect();
        if let Some((r, s)) = rate(&pts) {
            o.rate_m3_per_h = Some(r);
            o.rate_sigma_m3_per_h = Some(s);
            o.trend = if r.abs() <= 2.0 * s {
                "steady"
            } else if r > 0.0 {
                "growing"
            } else {
                "shrinking"
            };
        }
    }
    objects.sort_by_key(|o| o.id);
    History { objects, surveys, flights: flights.len(), measurements, corrupt_lines, torn_tail }
}

fn opt(v: Option<f64>, prec: usize) -> String {
    v.map_or_else(|| "-".into(), |x| format!("{x:+.prec$}"))
}

/// The human-readable history: a summary line per object, then each object's measurements.
pub fn table(name: &str, h: &History) -> String {
    let mut s = format!(
        "{name}: {} object(s), {} measurement(s), {} survey(s) over {} flight(s)\n",
        h.objects.len(),
        h.measurements,
        h.surveys,
        h.flights
    );
    if h.corrupt_lines > 0 || h.torn_tail {
        s += &format!(
            "warning: skipped {} corrupt line(s){}\n",
            h.corrupt_lines,
            if h.torn_tail { " and a torn last line (a write cut short)" } else { "" }
        );
    }
    s += &format!(
        "{:>4} {:>5} {:>7} {:>4} {:>19} {:>19} {:>11} {:>10} {:>11} {:>10}  {}\n",
        "id", "kind", "status", "n", "first", "last", "volume m3", "+-sigma", "rate m3/h", "+-sigma", "trend"
    );
    for o in &h.objects {
        let (first, last) = (o.points.first(), o.points.last());
        s += &format!(
            "{:>4} {:>5} {:>7} {:>4} {:>19} {:>19} {:>11.6} {:>10.6} {:>11} {:>10}  {}\n",
            o.id,
            o.kind,
            o.status,
            o.points.len(),
            first.map_or_else(String::new, |p| utc(p.t_us)),
            last.map_or_else(String::new, |p| utc(p.t_us)),
            last.map_or(0.0, |p| p.volume_m3),
            last.map_or(0.0, |p| p.sigma_m3),
            opt(o.rate_m3_per_h, 6),
            o.rate_sigma_m3_per_h.map_or_else(|| "-".into(), |x| format!("{x:.6}")),
            o.trend
        );
    }
    for o in &h.objects {
        s += &format!("\nobject {} ({}, {})\n", o.id, o.kind, o.status);
        s += &format!(
            "  {:>19} {:>24} {:>11} {:>10} {:>11} {:>5}\n",
            "time (UTC)", "flight", "volume m3", "+-sigma", "change m3", "conf"
        );
        for p in &o.points {
            s += &format!(
                "  {:>19} {:>24} {:>11.6} {:>10.6} {:>11}{} {:>5.2}\n",
                utc(p.t_us),
                p.flight.chars().rev().take(24).collect::<Vec<_>>().into_iter().rev().collect::<String>(),
                p.volume_m3,
                p.sigma_m3,
                opt(p.change_m3, 6),
                if p.significant { "*" } else { " " },
                p.confidence
            );
        }
        if let Some(t) = o.closed_us {
            s += &format!("  {:>19} closed: in full view and not found\n", utc(t));
        }
    }
    s += "\n* change beyond 2 sigma of the difference\n";
    s
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_straight_line_gives_its_slope() {
        let pts: Vec<(f64, f64, f64)> = (0..5).map(|i| (f64::from(i), 2.0 + 0.5 * f64::from(i), 0.1)).collect();
        let (b, s) = super::rate(&pts).unwrap();
        assert!((b - 0.5).abs() < 1e-12 && (s - 0.1 / 10f64.sqrt()).abs() < 1e-9, "{b} {s}");
        assert!(super::rate(&pts[..1]).is_none());
    }
}
