//! Dynamic sites: every measurement of a site's heaps and pits in one append-only log, the same object
//! recognised across hovers, flights and days (GPS-free, in the flight controller's local frame), and
//! each object's volume over time with its change rate.
//!
//! - [`log`]: the file (JSON lines, a CRC per record, crash-safe appends).
//! - [`pg`]: the same records in PostgreSQL, shared by many companions (`postgres://...?site=NAME`).
//! - [`identity`]: registers a flight's local frame to the site's and matches sightings to objects.
//! - [`history`]: per-object series, change rates with their uncertainty, significant changes.
//! - [`pictures`]: each survey's report picture, kept with the site.
//! - [`plot`]: volume over time as a PNG.
//! - [`spool`]: hovers a flight could not file yet, kept until the store takes them.
//! - [`export`]: CSV and GeoJSON of every measurement.
//! - [`geo`]: the site frame on the globe (WGS84), where the log has a geographic origin.

pub mod export;
pub mod geo;
pub mod history;
pub mod identity;
pub mod log;
pub mod pg;
pub mod pictures;
pub mod plot;
pub mod spool;

use serde::{Deserialize, Serialize};
use std::path::Path;
use talus_core::ObjectKind;
use talus_data::{Dataset, InputError};

/// Times in the log are UTC microseconds; these read and write them as dates.
pub use talus_data::time::{parse_time_us, utc};

/// One line of the site log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Record {
    /// A hover over the site: where this flight's local frame sits in the site frame, and what the
    /// camera saw (so an object in view but not found can be closed).
    Survey(Survey),
    /// One object measured once.
    Measurement(Measurement),
    /// An object that was in full view and not there: removed, filled in, washed away.
    Closed(Closed),
    /// Where the site frame lies on the globe (a surveyed marker's coordinates), for WGS84 exports.
    /// Flights stay GPS-free: nothing in identity or measurement reads it. The latest one counts.
    Origin(Origin),
}

/// See [`Record::Survey`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Survey {
    /// When, microseconds since the Unix epoch (UTC).
    pub t_us: u64,
    /// The flight (one local frame): a flight controller's flight UUID, or what the user named it.
    pub flight: String,
    /// Where the measurement came from (dataset folder, recording).
    pub source: String,
    /// Site frame = this flight's local NED (north, east) + offset, metres.
    pub offset_m: [f64; 2],
    /// How well the flight's objects matched the site's when the offset was found (0..1; 1 for the
    /// flight that defines the site frame, or a flight already registered).
    pub registration: f64,
    /// The camera's view on the ground, site frame (north, east), metres: a polygon.
    pub view_m: Vec<[f64; 2]>,
}

/// See [`Record::Measurement`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Measurement {
    pub t_us: u64,
    pub flight: String,
    pub source: String,
    /// The object's site id: the same heap or pit keeps it from its first sighting.
    pub id: u32,
    /// `heap` or `pit`.
    pub kind: ObjectKind,
    /// Above the ground for a heap, below it for a pit, m^3, and its 1-sigma.
    pub volume_m3: f64,
    pub sigma_m3: f64,
    pub footprint_m2: f64,
    /// Highest above (pit: deepest below) the ground, m.
    pub max_height_m: f64,
    /// Centroid in the site frame (north, east), metres.
    pub centroid_m: [f64; 2],
    /// The same in this flight's local frame.
    pub local_m: [f64; 2],
    /// How sure the id is, 0..1: for a match, how close in place and size; for a new object, how far
    /// it is from every object already known.
    pub confidence: f64,
    /// First sighting of this object.
    pub new: bool,
    /// The material the measurement named (a detector's label, `--material`), when one was named.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub material: Option<String>,
    /// Mass and its 1-sigma, tonnes, when a density was known (a heap's; a pit has none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mass_t: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mass_sigma_t: Option<f64>,
    /// The footprint's outline in the site frame (north, east), metres: the convex hull of the
    /// object's pixels on its ground, empty in logs written before outlines were kept.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub outline_m: Vec<[f64; 2]>,
}

/// See [`Record::Closed`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Closed {
    pub t_us: u64,
    pub flight: String,
    pub id: u32,
    pub reason: String,
}

/// See [`Record::Origin`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Origin {
    /// When it was set, microseconds since the Unix epoch (UTC).
    pub t_us: u64,
    /// A site-frame point's place on the WGS84 ellipsoid, degrees (north and east positive).
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// That point in the site frame (north, east), metres: a marker, the take-off pad.
    pub at_m: [f64; 2],
    /// The site frame's north is the compass's; this is the magnetic declination at the site (from a
    /// chart or a surveyed second marker): the compass's north lies this many degrees east of true
    /// north, so a site bearing B is the true bearing B + declination.
    pub declination_deg: f64,
    /// Where the coordinates came from (a survey, a GNSS receiver on the marker).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub note: String,
}

impl Record {
    pub fn t_us(&self) -> u64 {
        match self {
            Record::Survey(s) => s.t_us,
            Record::Measurement(m) => m.t_us,
            Record::Closed(c) => c.t_us,
            Record::Origin(o) => o.t_us,
        }
    }

    /// The record's type as the log names it.
    pub fn type_name(&self) -> &'static str {
        match self {
            Record::Survey(_) => "survey",
            Record::Measurement(_) => "measurement",
            Record::Closed(_) => "closed",
            Record::Origin(_) => "origin",
        }
    }
}

/// The site's geographic origin: its latest `origin` record, if any.
pub fn origin(records: &[Record]) -> Option<&Origin> {
    records.iter().rev().find_map(|r| match r {
        Record::Origin(o) => Some(o),
        _ => None,
    })
}

/// Where and when a dataset's hover was, for the site log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    pub t_us: u64,
    /// Vehicle local NED position (north, east, down), m.
    pub position_ned_m: [f64; 3],
    /// Roll, pitch, yaw, radians.
    pub attitude_rad: [f64; 3],
}

impl Placement {
    /// A camera-frame point on the ground in local NED (north, east).
    pub fn to_local(&self, cam_m: [f32; 3]) -> [f64; 2] {
        use talus_data::geometry::{cam_to_heading, heading_to_ned};
        let c = cam_m.map(f64::from);
        let hd = cam_to_heading(c, self.attitude_rad[0], self.attitude_rad[1]);
        let d = heading_to_ned([hd[0], hd[1]], self.attitude_rad[2]);
        [self.position_ned_m[0] + d[0], self.position_ned_m[1] + d[1]]
    }
}

/// What the report says of each measured object, beside the core's numbers: its kind as reported
/// (containers are objects, never filed), material, tonnage, and the id mask its outline comes from.
#[derive(Debug, Clone, Copy)]
pub struct Reported<'a> {
    pub heaps: &'a [crate::measure::HeapJson],
    /// The first frame's id mask (the ids of `heaps`).
    pub mask: &'a [u16],
}

/// The hover a measured dataset describes: its heaps and pits placed in the flight's local frame,
/// with their outlines, and the camera's view on the ground (the plane of the first object, else of
/// the whole frame). Objects (containers, vehicles) are not filed: they are not stock.
pub fn hover_from_dataset(
    ds: &Dataset,
    measured: &[talus_core::HeapMeasurement],
    reported: Reported<'_>,
    noise: &talus_core::StereoNoise,
    place: &Placement,
    flight: &str,
) -> anyhow::Result<identity::Hover> {
    use talus_core::{PixelRect, ground};
    let k = ds.intrinsics;
    let plane = match measured.first() {
        Some(m) => m.ground.plane,
        None => {
            let empty = vec![0u16; ds.frames[0].depth.len()];
            let f = crate::pipeline::FrameRef {
                depth: crate::pipeline::Depth::U16 {
                    data: &ds.frames[0].depth,
                    units_per_m: ds.camera.depth_scale as f32,
                },
                mask: &empty,
            };
            let obs = crate::pipeline::observation(k, &f)?;
            let full = PixelRect { u0: 0, v0: 0, u1: k.width(), v1: k.height() };
            ground::fit_window(&obs, full, noise, &ground::FitConfig::default())
                .map_err(|e| talus_data::InputError(format!("{}: {e}; the hover cannot be placed (give --camera-height M, or measure a frame that shows ground)", ds.root.display())))?
                .plane
        }
    };
    let (w, h) = (k.width() as f32 - 0.5, k.height() as f32 - 0.5);
    let view_local_m = [(-0.5, -0.5), (w, -0.5), (w, h), (-0.5, h)]
        .iter()
        .filter_map(|&(u, v)| plane.intersect(&k, u, v))
        .map(|p| place.to_local(p))
        .collect();
    let hulls = hulls_px(reported.mask, k.width() as usize);
    let sightings = measured
        .iter()
        .filter_map(|m| {
            let hj = reported.heaps.iter().find(|h| h.id == m.id);
            if hj.is_some_and(|h| h.kind == "object") {
                return None;
            }
            let outline_local_m = hulls
                .iter()
                .find(|(id, _)| *id == m.id)
                .map(|(_, hull)| {
                    hull.iter()
                        .filter_map(|&[u, v]| m.ground.plane.intersect(&k, u, v))
                        .map(|p| place.to_local(p))
                        .collect()
                })
                .unwrap_or_default();
            Some(identity::Sighting {
                kind: m.kind,
                volume_m3: m.volume_m3,
                sigma_m3: m.sigma_m3,
                footprint_m2: m.footprint_m2,
                max_height_m: f64::from(m.max_height_m),
                local_m: place.to_local(m.centroid_cam_m),
                details: identity::Details {
                    // The label is the material's name, or just the kind where none was named.
                    material: hj.map(|h| h.label.clone()).filter(|l| !["", "heap", "pit"].contains(&l.as_str())),
                    mass_t: hj.and_then(|h| h.mass_t),
                    mass_sigma_t: hj.and_then(|h| h.mass_sigma_t),
                    outline_local_m,
                },
            })
        })
        .collect();
    Ok(identity::Hover {
        t_us: place.t_us,
        flight: flight.to_string(),
        source: ds.root.display().to_string(),
        sightings,
        view_local_m,
    })
}

/// Files one hover in the site store at `path`: a JSONL log (read, match, append), or a
/// `postgres://` URL (the same in one transaction). Returns what it added.
pub fn file_hover(path: &std::path::Path, hover: &identity::Hover) -> anyhow::Result<Vec<Record>> {
    if let Some(url) = path.to_str().filter(|s| pg::is_url(s)) {
        return pg::PgSite::parse(url)?.file_hover(hover);
    }
    let contents = log::read(path)?;
    let site = identity::Site::from_records(&contents.records);
    let added = identity::assign(&site, hover);
    log::append(path, &added)?;
    Ok(added)
}

/// The convex hull of each id's pixels (pixel corners, counter-clockwise in the image), by Andrew's
/// monotone chain over each row's leftmost and rightmost pixel: one pass over the mask.
pub fn hulls_px(mask: &[u16], width: usize) -> Vec<(u16, Vec<[f32; 2]>)> {
    use std::collections::BTreeMap;
    let mut rows: BTreeMap<u16, Vec<[f32; 2]>> = BTreeMap::new();
    for (v, row) in mask.chunks(width.max(1)).enumerate() {
        let mut u = 0;
        while u < row.len() {
            let id = row[u];
            let start = u;
            while u < row.len() && row[u] == id {
                u += 1;
            }
            if id != 0 {
                let pts = rows.entry(id).or_default();
                let (a, b, y) = (start as f32, u as f32, v as f32);
                pts.extend([[a, y], [b, y], [a, y + 1.0], [b, y + 1.0]]);
            }
        }
    }
    rows.into_iter().map(|(id, pts)| (id, convex_hull(pts))).collect()
}

/// Andrew's monotone chain: the hull's vertices, counter-clockwise for x right and y up (so
/// clockwise on an image, whose y runs down), no repeated first point.
pub fn convex_hull(mut pts: Vec<[f32; 2]>) -> Vec<[f32; 2]> {
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let cross = |o: [f32; 2], a: [f32; 2], b: [f32; 2]| {
        f64::from(a[0] - o[0]) * f64::from(b[1] - o[1]) - f64::from(a[1] - o[1]) * f64::from(b[0] - o[0])
    };
    let mut hull: Vec<[f32; 2]> = Vec::with_capacity(2 * pts.len());
    for pass in [false, true] {
        let start = hull.len();
        let it: Box<dyn Iterator<Item = &[f32; 2]>> =
            if pass { Box::new(pts.iter().rev()) } else { Box::new(pts.iter()) };
        for &p in it {
            while hull.len() >= start + 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0 {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

/// Appends records to the store at `path` as they are (a JSONL log's fsync'd append, or one
/// transaction in PostgreSQL).
pub fn append_records(path: &Path, records: &[Record]) -> anyhow::Result<()> {
    match path.to_str().filter(|s| pg::is_url(s)) {
        Some(url) => pg::PgSite::parse(url)?.append(records),
        None => log::append(path, records),
    }
}

/// Every record of the site store at `path` (a JSONL log, or a `postgres://` URL, whose records
/// are never torn or corrupt).
pub fn read_store(path: &Path) -> anyhow::Result<log::Contents> {
    match path.to_str().filter(|s| pg::is_url(s)) {
        Some(url) => Ok(log::Contents { records: pg::PgSite::parse(url)?.read()?, corrupt: 0, torn: false }),
        None => log::read(path),
    }
}

/// The PostgreSQL site `path` names, when it is a `postgres://` URL that parses.
fn pg_site(path: &Path) -> Option<pg::PgSite> {
    path.to_str().filter(|s| pg::is_url(s)).and_then(|s| pg::PgSite::parse(s).ok())
}

/// The store at `path` as people read it: the file, or the URL without its password (even where the
/// URL does not parse).
pub fn store_shown(path: &Path) -> String {
    match path.to_str().filter(|s| pg::is_url(s)) {
        Some(url) => pg_site(path).map_or_else(|| pg::redact(url), |p| p.shown()),
        None => path.display().to_string(),
    }
}

/// The site's name: a store's `site=`, or the log file's name without its extension (`None` for a
/// URL that does not parse: its text may hold a password).
pub fn store_name(path: &Path) -> Option<String> {
    if path.to_str().is_some_and(pg::is_url) {
        return pg_site(path).map(|p| p.site);
    }
    path.file_stem().map(|s| s.to_string_lossy().into_owned())
}

/// A short name for the store itself (server, database and site, never the password): the first 8 hex
/// digits of the SHA-256 of [`store_shown`]. Two stores with one site name get two names.
pub fn store_tag(path: &Path) -> String {
    use sha2::{Digest, Sha256};
    Sha256::digest(store_shown(path).as_bytes()).iter().take(4).map(|b| format!("{b:02x}")).collect()
}

/// What the command line says of where and when a hover was (each `None` comes from the dataset's
/// `telemetry.tlog`).
#[derive(Debug, Clone, Default)]
pub struct PlaceOverrides {
    /// The flight (one local frame); default: the tlog's flight UUID, else the dataset folder.
    pub flight: Option<String>,
    /// Unix seconds or `YYYY-MM-DDTHH:MM:SSZ`.
    pub time: Option<String>,
    /// Local position north, east, down, m.
    pub position: Option<Vec<f64>>,
    pub yaw_deg: Option<f64>,
}

/// What filing a measured dataset did: the records added (none where this hover was filed before),
/// and the survey's flight and time (its picture's key, [`pictures::key`]).
#[derive(Debug, Clone)]
pub struct Filed {
    pub added: Vec<Record>,
    pub flight: String,
    pub t_us: u64,
}

/// Places a measured dataset in its site log (`talus measure --site`): where and when from the
/// overrides or the dataset's telemetry, then matched and appended.
pub fn file_dataset(
    log: &Path,
    ds: &Dataset,
    measured: &[talus_core::HeapMeasurement],
    reported: Reported<'_>,
    noise: &talus_core::StereoNoise,
    o: PlaceOverrides,
) -> anyhow::Result<Filed> {
    let PlaceOverrides { flight, time, position, yaw_deg } = o;
    let tel = ds.telemetry.clone().unwrap_or_default();
    let where_ = || format!("{} (--site)", ds.root.display());
    let t_us = match time {
        Some(t) => parse_time_us(&t)
            .ok_or_else(|| InputError(format!("--time: {t:?} is not Unix seconds or YYYY-MM-DDTHH:MM:SSZ")))?,
        None => tel.start_us.filter(|&t| t > 0).ok_or_else(|| {
            InputError(format!("{}: no time; give --time (the dataset has no telemetry.tlog timestamps)", where_()))
        })?,
    };
    let position_ned_m = match position.as_deref() {
        Some([n, e, d]) => [*n, *e, *d],
        Some(_) => return Err(InputError("--position: give north,east,down in metres".into()).into()),
        None => tel.position_ned_m.map(|p| p.map(f64::from)).ok_or_else(|| {
            InputError(format!(
                "{}: no local position; give --position N,E,D (the dataset's telemetry.tlog has no LOCAL_POSITION_NED)",
                where_()
            ))
        })?,
    };
    let yaw = match yaw_deg.or(tel.yaw_deg.map(f64::from)) {
        Some(y) if y.is_finite() => y.to_radians(),
        _ => {
            return Err(InputError(format!(
                "{}: no heading; give --yaw-deg (no ATTITUDE in telemetry.tlog)",
                where_()
            ))
            .into());
        }
    };
    let place = Placement {
        t_us,
        position_ned_m,
        attitude_rad: [f64::from(tel.roll_deg).to_radians(), f64::from(tel.pitch_deg).to_radians(), yaw],
    };
    let flight = flight
        .or_else(|| tel.flight_uuid.map(|u| format!("uuid-{u:016x}")))
        .unwrap_or_else(|| ds.root.display().to_string());
    let hover = hover_from_dataset(ds, measured, reported, noise, &place, &flight)?;
    Ok(Filed { added: file_hover(log, &hover)?, flight: hover.flight, t_us: hover.t_us })
}

/// One line per record `talus measure --site` added.
pub fn summary(log: &Path, added: &[Record]) -> String {
    let mut s = String::new();
    if added.is_empty() {
        return format!("site {}: this hover was filed before; nothing added\n", store_shown(log));
    }
    for r in added {
        match r {
            Record::Survey(v) => {
                s += &format!(
                    "site {}: flight {} at offset ({:+.2}, {:+.2}) m, registration {:.2}{}\n",
                    store_shown(log),
                    v.flight,
                    v.offset_m[0],
                    v.offset_m[1],
                    v.registration,
                    if v.registration < 0.5 {
                        " (weak: few of the site's objects matched this hover's; check the ids below)"
                    } else {
                        ""
                    }
                )
            }
            Record::Measurement(m) => {
                s += &format!(
                    "  {} {} at ({:+.2}, {:+.2}) m: {:.6} m3 ({}, confidence {:.2})\n",
                    m.kind,
                    m.id,
                    m.centroid_m[0],
                    m.centroid_m[1],
                    m.volume_m3,
                    if m.new { "new" } else { "matched" },
                    m.confidence
                )
            }
            Record::Closed(c) => s += &format!("  object {} closed: {}\n", c.id, c.reason),
            Record::Origin(o) => s += &format!("site {}: origin {}\n", store_shown(log), geo::describe(o)),
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A disc of id 2 and a square of id 5: each hull holds every pixel of its id, its area is within
    /// a few percent of the pixels' (a disc's hull is the disc), and its vertices turn one way.
    #[test]
    fn hulls_enclose_each_ids_pixels() {
        let (w, h) = (80usize, 60usize);
        let mut mask = vec![0u16; w * h];
        for v in 0..h {
            for u in 0..w {
                let (du, dv) = (u as f32 + 0.5 - 25.0, v as f32 + 0.5 - 30.0);
                if du * du + dv * dv <= 18.0 * 18.0 {
                    mask[v * w + u] = 2;
                }
                if (55..75).contains(&u) && (10..25).contains(&v) {
                    mask[v * w + u] = 5;
                }
            }
        }
        let hulls = hulls_px(&mask, w);
        assert_eq!(hulls.iter().map(|(id, _)| *id).collect::<Vec<_>>(), [2, 5]);
        for (id, hull) in &hulls {
            let n = mask.iter().filter(|&&m| m == *id).count() as f64;
            let area2: f64 = hull
                .iter()
                .zip(hull.iter().cycle().skip(1))
                .map(|(a, b)| f64::from(a[0]) * f64::from(b[1]) - f64::from(b[0]) * f64::from(a[1]))
                .sum();
            let area = area2.abs() / 2.0;
            assert!(area >= n && area < n * 1.06, "id {id}: hull {area} px^2 for {n} pixels");
            // Every edge turns the same way: convex.
            let k = hull.len();
            let turns: Vec<f64> = (0..k)
                .map(|i| {
                    let (a, b, c) = (hull[i], hull[(i + 1) % k], hull[(i + 2) % k]);
                    f64::from(b[0] - a[0]) * f64::from(c[1] - b[1]) - f64::from(b[1] - a[1]) * f64::from(c[0] - b[0])
                })
                .collect();
            assert!(turns.iter().all(|&t| t > 0.0) || turns.iter().all(|&t| t < 0.0), "id {id}: not convex");
        }
        assert_eq!(hulls[1].1.len(), 4, "a square's hull is its four corners");
    }
}
