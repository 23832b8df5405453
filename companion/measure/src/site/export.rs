//! A site's measurements for other tools: CSV for spreadsheets (one row per object per measurement,
//! RFC 4180) and GeoJSON for GIS (one feature per measurement, its outline a polygon). Where the log
//! has a geographic origin (`talus site origin`), places are WGS84 too: GeoJSON coordinates are
//! longitude and latitude as RFC 7946 wants them, and the CSV has `lat_deg` and `lon_deg`. Without one
//! (flights are GPS-free) GeoJSON coordinates are the site frame's metres, x east and y north, and the
//! collection says so in `talus_crs`.

use super::{Measurement, Origin, Record, geo, utc};
use serde_json::{Value, json};

/// The CSV's columns, in order.
pub const CSV_COLUMNS: [&str; 18] = [
    "time_utc",
    "t_us",
    "flight",
    "id",
    "kind",
    "material",
    "volume_m3",
    "sigma_m3",
    "mass_t",
    "mass_sigma_t",
    "footprint_m2",
    "max_height_m",
    "north_m",
    "east_m",
    "lat_deg",
    "lon_deg",
    "confidence",
    "source",
];

/// One field as RFC 4180 writes it: quoted (quotes doubled) when it holds a comma, a quote or a line
/// break.
pub fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) { format!("\"{}\"", s.replace('"', "\"\"")) } else { s.to_string() }
}

fn num(v: f64) -> String {
    format!("{v:.6}")
}

fn opt(v: Option<f64>) -> String {
    v.map_or_else(String::new, num)
}

/// Every measurement in the log as CSV (header first, CRLF line ends as RFC 4180 has them).
pub fn csv(records: &[Record]) -> String {
    let origin = super::origin(records);
    let mut out = CSV_COLUMNS.join(",") + "\r\n";
    for m in measurements(records) {
        let ll = origin.map(|o| geo::to_wgs84(o, m.centroid_m));
        let row = [
            utc(m.t_us),
            m.t_us.to_string(),
            m.flight.clone(),
            m.id.to_string(),
            m.kind.to_string(),
            m.material.clone().unwrap_or_default(),
            num(m.volume_m3),
            num(m.sigma_m3),
            opt(m.mass_t),
            opt(m.mass_sigma_t),
            num(m.footprint_m2),
            num(m.max_height_m),
            num(m.centroid_m[0]),
            num(m.centroid_m[1]),
            // Nine decimals of a degree: 0.1 mm.
            ll.map_or_else(String::new, |p| format!("{:.9}", p.lat_deg)),
            ll.map_or_else(String::new, |p| format!("{:.9}", p.lon_deg)),
            format!("{:.3}", m.confidence),
            m.source.clone(),
        ];
        out += &row.iter().map(|f| csv_field(f)).collect::<Vec<_>>().join(",");
        out += "\r\n";
    }
    out
}

/// Twice the signed area of a ring of (x, y) points: positive when counter-clockwise.
fn signed_area2(ring: &[[f64; 2]]) -> f64 {
    ring.iter().zip(ring.iter().cycle().skip(1)).map(|(a, b)| a[0] * b[1] - b[0] * a[1]).sum()
}

/// A measurement's geometry: its outline as a closed counter-clockwise ring of (east, north) (the
/// right-hand rule of RFC 7946), or its centroid as a point where the log kept no outline; with an
/// origin, (longitude, latitude) in degrees.
pub fn geometry(m: &Measurement, origin: Option<&Origin>) -> Value {
    // (north, east) in the site frame to GeoJSON's (x, y).
    let xy = |p: [f64; 2]| match origin {
        Some(o) => {
            let ll = geo::to_wgs84(o, p);
            [ll.lon_deg, ll.lat_deg]
        }
        None => [p[1], p[0]],
    };
    if m.outline_m.len() < 3 {
        return json!({ "type": "Point", "coordinates": xy(m.centroid_m) });
    }
    // Orientation is decided in metres (degrees of longitude are shorter, but a turn is a turn).
    let mut site: Vec<[f64; 2]> = m.outline_m.clone();
    if signed_area2(&site.iter().map(|p| [p[1], p[0]]).collect::<Vec<_>>()) < 0.0 {
        site.reverse();
    }
    let mut ring: Vec<[f64; 2]> = site.into_iter().map(xy).collect();
    ring.push(ring[0]);
    json!({ "type": "Polygon", "coordinates": [ring] })
}

/// Every measurement in the log as a GeoJSON FeatureCollection.
pub fn geojson(site: &str, records: &[Record]) -> Value {
    let origin = super::origin(records);
    let features: Vec<Value> = measurements(records)
        .map(|m| {
            json!({
                "type": "Feature",
                "id": format!("{}-{}", m.id, m.t_us),
                "geometry": geometry(m, origin),
                "properties": {
                    "id": m.id,
                    "kind": m.kind.to_string(),
                    "time_utc": utc(m.t_us),
                    "t_us": m.t_us,
                    "flight": m.flight,
                    "material": m.material,
                    "volume_m3": m.volume_m3,
                    "sigma_m3": m.sigma_m3,
                    "mass_t": m.mass_t,
                    "mass_sigma_t": m.mass_sigma_t,
                    "footprint_m2": m.footprint_m2,
                    "max_height_m": m.max_height_m,
                    "north_m": m.centroid_m[0],
                    "east_m": m.centroid_m[1],
                    "confidence": m.confidence,
                    "source": m.source,
                }
            })
        })
        .collect();
    match origin {
        // RFC 7946: WGS84 longitude and latitude, no crs member.
        Some(o) => json!({
            "type": "FeatureCollection",
            "name": site,
            "talus_origin": geo::describe(o),
            "features": features,
        }),
        None => json!({
            "type": "FeatureCollection",
            "name": site,
            "talus_crs": "site frame: x east, y north, metres from the site's origin (no geographic origin: GPS-free; set one with talus site origin)",
            "features": features,
        }),
    }
}

fn measurements(records: &[Record]) -> impl Iterator<Item = &Measurement> {
    records.iter().filter_map(|r| match r {
        Record::Measurement(m) => Some(m),
        _ => None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use talus_core::ObjectKind;

    fn m(outline_m: Vec<[f64; 2]>, source: &str) -> Measurement {
        Measurement {
            t_us: 1_765_699_200_000_000,
            flight: "uuid-1".into(),
            source: source.into(),
            id: 3,
            kind: ObjectKind::Heap,
            volume_m3: 12.5,
            sigma_m3: 0.2,
            footprint_m2: 4.0,
            max_height_m: 1.5,
            centroid_m: [10.0, 20.0],
            local_m: [10.0, 20.0],
            confidence: 0.9,
            new: true,
            material: Some("gravel".into()),
            mass_t: Some(20.0),
            mass_sigma_t: None,
            outline_m,
        }
    }

    /// Fields with commas, quotes and line breaks are quoted, quotes doubled; every row has every column.
    #[test]
    fn csv_quotes_what_needs_quoting() {
        assert_eq!(csv_field("plain"), "plain");
        assert_eq!(csv_field("a,b"), "\"a,b\"");
        assert_eq!(csv_field("say \"hi\""), "\"say \"\"hi\"\"\"");
        assert_eq!(csv_field("two\nlines"), "\"two\nlines\"");
        let text = csv(&[Record::Measurement(m(Vec::new(), "/data/yard, north \"A\""))]);
        let lines: Vec<&str> = text.split("\r\n").filter(|l| !l.is_empty()).collect();
        assert_eq!(lines.len(), 2);
        assert!(
            lines[1].starts_with("2025-12-14 08:00:00,1765699200000000,uuid-1,3,heap,gravel,12.500000,"),
            "{}",
            lines[1]
        );
        assert!(lines[1].ends_with(",\"/data/yard, north \"\"A\"\"\""), "{}", lines[1]);
        // Empty mass sigma stays an empty field.
        assert!(lines[1].contains(",20.000000,,4.000000,"), "{}", lines[1]);
    }

    /// An outline given clockwise in (east, north) comes out counter-clockwise and closed; without an
    /// outline, the centroid is a point (east, north).
    #[test]
    fn geojson_rings_are_closed_and_counter_clockwise() {
        // (north, east): a square walked clockwise when drawn east right, north up.
        let cw = vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        let g = geometry(&m(cw.clone(), "x"), None);
        let ring: Vec<[f64; 2]> = serde_json::from_value(g["coordinates"][0].clone()).unwrap();
        assert_eq!(ring.first(), ring.last());
        assert!(signed_area2(&ring[..ring.len() - 1]) > 0.0, "{ring:?}");
        let p = geometry(&m(Vec::new(), "x"), None);
        assert_eq!(p["type"], "Point");
        assert_eq!(p["coordinates"], json!([20.0, 10.0]));
        // In degrees the ring still turns counter-clockwise, and the point sits north-east of the
        // origin.
        let o = Origin {
            t_us: 0,
            lat_deg: 52.0,
            lon_deg: 4.0,
            at_m: [0.0, 0.0],
            declination_deg: 2.0,
            note: String::new(),
        };
        let g = geometry(&m(cw, "x"), Some(&o));
        let ring: Vec<[f64; 2]> = serde_json::from_value(g["coordinates"][0].clone()).unwrap();
        assert_eq!(ring.first(), ring.last());
        assert!(signed_area2(&ring[..ring.len() - 1]) > 0.0, "{ring:?}");
        let p = geometry(&m(Vec::new(), "x"), Some(&o));
        let c: [f64; 2] = serde_json::from_value(p["coordinates"].clone()).unwrap();
        assert!(c[0] > 4.0 && c[1] > 52.0, "{c:?}");
    }

    /// With an origin the CSV's latitude and longitude are filled, the GeoJSON drops its local-frame
    /// note and says where the origin is.
    #[test]
    fn an_origin_puts_exports_on_the_globe() {
        let o = Record::Origin(Origin {
            t_us: 1,
            lat_deg: 52.0,
            lon_deg: 4.0,
            at_m: [10.0, 20.0],
            declination_deg: 0.0,
            note: "marker A".into(),
        });
        let recs = [o, Record::Measurement(m(Vec::new(), "x"))];
        let text = csv(&recs);
        assert!(text.lines().nth(1).unwrap().contains(",52.000000000,4.000000000,"), "{text}");
        let g = geojson("yard", &recs);
        assert!(g.get("talus_crs").is_none());
        assert!(g["talus_origin"].as_str().unwrap().contains("marker A"));
        assert_eq!(g["features"][0]["geometry"]["coordinates"], json!([4.0, 52.0]));
    }
}
