//! Which known object a new sighting is, GPS-free.
//!
//! Within a flight the flight controller's local frame is fixed, so a sighting matches the object
//! nearest its centroid (same kind, within a radius set by the object's size). A new flight's local
//! frame starts wherever the flight controller's estimator started, so it is first registered to the
//! site frame: every pairing of a sighting with a known object of the same kind proposes a shift, each
//! shift is scored by how many sightings it lands on objects of their kind and size, and the best is
//! refined on its matches. (Heading comes from the compass and is shared, so a shift is enough.)
//! A known object that lay wholly in the camera's view and matched nothing is closed.

use super::{Closed, Measurement, Record, Survey};
use talus_core::ObjectKind;

/// One object as measured in one hover, in the flight's local frame.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Sighting {
    pub kind: ObjectKind,
    pub volume_m3: f64,
    pub sigma_m3: f64,
    pub footprint_m2: f64,
    pub max_height_m: f64,
    /// Centroid, local NED (north, east), metres.
    pub local_m: [f64; 2],
    /// What the log keeps for reports and exports but identity does not use.
    pub details: Details,
}

/// A sighting's material, tonnage and outline: carried into its record for exports, never matched on.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Details {
    pub material: Option<String>,
    pub mass_t: Option<f64>,
    pub mass_sigma_t: Option<f64>,
    /// The footprint's outline, local NED (north, east), metres: a convex polygon, empty when unknown.
    pub outline_local_m: Vec<[f64; 2]>,
}

/// One hover's results to file.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Hover {
    pub t_us: u64,
    pub flight: String,
    pub source: String,
    pub sightings: Vec<Sighting>,
    /// The camera's view on the ground, local NED, metres.
    pub view_local_m: Vec<[f64; 2]>,
}

/// An object as the log last saw it.
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    pub id: u32,
    pub kind: ObjectKind,
    pub centroid_m: [f64; 2],
    pub footprint_m2: f64,
    pub open: bool,
}

/// The site as its log describes it.
#[derive(Debug, Clone, Default)]
pub struct Site {
    pub objects: Vec<Object>,
    /// Flights registered so far, with their offset.
    pub flights: Vec<(String, [f64; 2])>,
    /// Every survey filed, by flight and time: a hover filed again adds nothing.
    pub surveys: std::collections::HashSet<(String, u64)>,
}

impl Site {
    /// Replays the records in order.
    pub fn from_records(records: &[Record]) -> Self {
        let mut s = Site::default();
        for r in records {
            match r {
                Record::Survey(v) => {
                    s.surveys.insert((v.flight.clone(), v.t_us));
                    if !s.flights.iter().any(|f| f.0 == v.flight) {
                        s.flights.push((v.flight.clone(), v.offset_m));
                    }
                }
                Record::Measurement(m) => match s.objects.iter_mut().find(|o| o.id == m.id) {
                    Some(o) => {
                        o.centroid_m = m.centroid_m;
                        o.footprint_m2 = m.footprint_m2;
                    }
                    None => s.objects.push(Object {
                        id: m.id,
                        kind: m.kind,
                        centroid_m: m.centroid_m,
                        footprint_m2: m.footprint_m2,
                        open: true,
                    }),
                },
                Record::Closed(c) => {
                    if let Some(o) = s.objects.iter_mut().find(|o| o.id == c.id) {
                        o.open = false;
                    }
                }
                // Identity is GPS-free: the frame's place on the globe plays no part.
                Record::Origin(_) => {}
            }
        }
        s
    }

    fn next_id(&self) -> u32 {
        self.objects.iter().map(|o| o.id).max().unwrap_or(0) + 1
    }
}

/// About an object's radius: two sightings closer than this can be the same object.
pub fn match_radius_m(footprint_a_m2: f64, footprint_b_m2: f64) -> f64 {
    0.5 * footprint_a_m2.max(footprint_b_m2).max(1e-6).sqrt()
}

/// How well a sighting at `d` metres from an object fits it, 0..1: place (1 at the centroid, 0 at the
/// match radius) times size (footprint ratio, square-rooted: heaps grow between surveys).
fn fit(s: &Sighting, o: &Object, at: [f64; 2]) -> f64 {
    if s.kind != o.kind {
        return 0.0;
    }
    let r = match_radius_m(s.footprint_m2, o.footprint_m2);
    let d = (at[0] - o.centroid_m[0]).hypot(at[1] - o.centroid_m[1]);
    let place = (1.0 - (d / r).powi(2)).max(0.0);
    let (a, b) = (s.footprint_m2.max(1e-9), o.footprint_m2.max(1e-9));
    place * (a.min(b) / a.max(b)).sqrt()
}

fn shifted(p: [f64; 2], d: [f64; 2]) -> [f64; 2] {
    [p[0] + d[0], p[1] + d[1]]
}

/// The shift from this flight's local frame to the site frame, and how well it fits (0..1).
fn register(site: &Site, hover: &Hover) -> ([f64; 2], f64) {
    if let Some((_, off)) = site.flights.iter().find(|f| f.0 == hover.flight) {
        return (*off, 1.0);
    }
    let open: Vec<&Object> = site.objects.iter().filter(|o| o.open).collect();
    if open.is_empty() || hover.sightings.is_empty() {
        return ([0.0, 0.0], 1.0);
    }
    let score = |d: [f64; 2]| -> f64 {
        hover.sightings.iter().map(|s| open.iter().map(|o| fit(s, o, shifted(s.local_m, d))).fold(0.0, f64::max)).sum()
    };
    let mut best: ([f64; 2], f64) = ([0.0, 0.0], score([0.0, 0.0]));
    for s in &hover.sightings {
        for o in open.iter().filter(|o| o.kind == s.kind) {
            let d = [o.centroid_m[0] - s.local_m[0], o.centroid_m[1] - s.local_m[1]];
            let v = score(d);
            // Ties go to the smaller shift (a flight from the same take-off spot).
            if v > best.1 + 1e-9 || ((v - best.1).abs() <= 1e-9 && d[0].hypot(d[1]) < best.0[0].hypot(best.0[1])) {
                best = (d, v);
            }
        }
    }
    // Refine: the mean residual over the sightings that land on an object.
    let (mut sum, mut n) = ([0.0, 0.0], 0.0);
    for s in &hover.sightings {
        let p = shifted(s.local_m, best.0);
        if let Some(o) = open.iter().filter(|o| fit(s, o, p) > 0.0).max_by(|a, b| fit(s, a, p).total_cmp(&fit(s, b, p)))
        {
            sum = [sum[0] + o.centroid_m[0] - p[0], sum[1] + o.centroid_m[1] - p[1]];
            n += 1.0;
        }
    }
    if n > 0.0 {
        best.0 = [best.0[0] + sum[0] / n, best.0[1] + sum[1] / n];
    }
    let quality = score(best.0) / hover.sightings.len() as f64;
    (best.0, quality)
}

/// Point in polygon, and its distance to the polygon's edges.
fn inside_by(poly: &[[f64; 2]], p: [f64; 2]) -> Option<f64> {
    let n = poly.len();
    if n < 3 {
        return None;
    }
    let mut inside = false;
    let mut dmin = f64::MAX;
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + 1) % n]);
        if (a[1] > p[1]) != (b[1] > p[1]) && p[0] < (b[0] - a[0]) * (p[1] - a[1]) / (b[1] - a[1]) + a[0] {
            inside = !inside;
        }
        let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
        let t = (((p[0] - a[0]) * ex + (p[1] - a[1]) * ey) / (ex * ex + ey * ey).max(1e-12)).clamp(0.0, 1.0);
        dmin = dmin.min((a[0] + t * ex - p[0]).hypot(a[1] + t * ey - p[1]));
    }
    inside.then_some(dmin)
}

/// The records one hover adds to the site: its survey, a measurement per sighting (matched or new),
/// and a closing for every open object it should have seen and did not.
pub fn assign(site: &Site, hover: &Hover) -> Vec<Record> {
    // Filed already (a spool replayed after a crash, a retry whose first try did commit): once only.
    if site.surveys.contains(&(hover.flight.clone(), hover.t_us)) {
        return Vec::new();
    }
    let (offset, registration) = register(site, hover);
    let view_m: Vec<[f64; 2]> = hover.view_local_m.iter().map(|&p| shifted(p, offset)).collect();
    let mut out = vec![Record::Survey(Survey {
        t_us: hover.t_us,
        flight: hover.flight.clone(),
        source: hover.source.clone(),
        offset_m: offset,
        registration,
        view_m: view_m.clone(),
    })];
    // Greedy one-to-one matching, best fit first.
    let open: Vec<&Object> = site.objects.iter().filter(|o| o.open).collect();
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (si, s) in hover.sightings.iter().enumerate() {
        for (oi, o) in open.iter().enumerate() {
            let q = fit(s, o, shifted(s.local_m, offset));
            if q > 0.0 {
                pairs.push((q, si, oi));
            }
        }
    }
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let (mut s_taken, mut o_taken) = (vec![None; hover.sightings.len()], vec![false; open.len()]);
    for (q, si, oi) in pairs {
        if s_taken[si].is_none() && !o_taken[oi] {
            s_taken[si] = Some((oi, q));
            o_taken[oi] = true;
        }
    }
    let mut next = site.next_id();
    for (si, s) in hover.sightings.iter().enumerate() {
        let centroid_m = shifted(s.local_m, offset);
        let (id, confidence, new) = match s_taken[si] {
            Some((oi, q)) => (open[oi].id, q, false),
            None => {
                // How clearly new: no known object of its kind anywhere near.
                let near = open.iter().map(|o| fit(s, o, centroid_m)).fold(0.0, f64::max);
                next += 1;
                (next - 1, 1.0 - near, true)
            }
        };
        out.push(Record::Measurement(Measurement {
            t_us: hover.t_us,
            flight: hover.flight.clone(),
            source: hover.source.clone(),
            id,
            kind: s.kind,
            volume_m3: s.volume_m3,
            sigma_m3: s.sigma_m3,
            footprint_m2: s.footprint_m2,
            max_height_m: s.max_height_m,
            centroid_m,
            local_m: s.local_m,
            confidence,
            new,
            material: s.details.material.clone(),
            mass_t: s.details.mass_t,
            mass_sigma_t: s.details.mass_sigma_t,
            outline_m: s.details.outline_local_m.iter().map(|&p| shifted(p, offset)).collect(),
        }));
    }
    for (oi, o) in open.iter().enumerate() {
        let r = 1.2 * match_radius_m(o.footprint_m2, 0.0);
        if !o_taken[oi] && inside_by(&view_m, o.centroid_m).is_some_and(|d| d > r) {
            out.push(Record::Closed(Closed {
                t_us: hover.t_us,
                flight: hover.flight.clone(),
                id: o.id,
                reason: "in full view and not found".into(),
            }));
        }
    }
    out
}
