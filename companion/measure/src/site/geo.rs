//! The site frame on the globe. Talus flies GPS-free, so a site log is in metres from wherever its
//! first flight started; an `origin` record (`talus site origin`) ties one site-frame point to its
//! WGS84 latitude and longitude and gives the magnetic declination (the compass's north against true
//! north). Exports then
//! give degrees (GeoJSON as RFC 7946 wants it).
//!
//! The site frame is taken as the plane tangent to the ellipsoid at the origin (local east-north-up,
//! as geodesy defines it and a flight controller's flat local frame approximates it), and a point's
//! place is exact for that frame: east-north on the plane to Earth-centred coordinates, then back to
//! latitude and longitude along the ellipsoid's normal, with no small-offset approximation.

use super::Origin;

/// WGS84: semi-major axis, m, and flattening.
const A_M: f64 = 6_378_137.0;
const F: f64 = 1.0 / 298.257_223_563;

/// A latitude and longitude, degrees.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LatLon {
    pub lat_deg: f64,
    pub lon_deg: f64,
}

/// Whether an origin's numbers are a place (latitude within the poles, longitude within a turn).
pub fn check(o: &Origin) -> Result<(), String> {
    if !(o.lat_deg.is_finite() && o.lat_deg.abs() < 90.0) {
        return Err(format!("latitude {}: expected -90 < lat < 90 degrees", o.lat_deg));
    }
    if !(o.lon_deg.is_finite() && o.lon_deg.abs() <= 180.0) {
        return Err(format!("longitude {}: expected -180 <= lon <= 180 degrees", o.lon_deg));
    }
    if !(o.declination_deg.is_finite() && o.declination_deg.abs() <= 90.0) {
        return Err(format!("declination {}: expected -90..90 degrees east", o.declination_deg));
    }
    if !o.at_m.iter().all(|v| v.is_finite()) {
        return Err("the origin's site-frame point must be finite metres".into());
    }
    Ok(())
}

/// A site-frame point (north, east, metres) on the globe.
pub fn to_wgs84(o: &Origin, site_m: [f64; 2]) -> LatLon {
    let e2 = F * (2.0 - F);
    // Site frame to true north and east about the origin point: the site's north (the compass's) has
    // the true bearing of the declination, so the frame turns by it clockwise seen from above.
    let (dn, de) = (site_m[0] - o.at_m[0], site_m[1] - o.at_m[1]);
    let (s, c) = o.declination_deg.to_radians().sin_cos();
    let (n, e) = (dn * c - de * s, dn * s + de * c);
    let (phi, lam) = (o.lat_deg.to_radians(), o.lon_deg.to_radians());
    let (sp, cp, sl, cl) = (phi.sin(), phi.cos(), lam.sin(), lam.cos());
    let nu = A_M / (1.0 - e2 * sp * sp).sqrt();
    // The origin and the point in Earth-centred, Earth-fixed coordinates.
    let x = nu * cp * cl - sl * e - sp * cl * n;
    let y = nu * cp * sl + cl * e - sp * sl * n;
    let z = nu * (1.0 - e2) * sp + cp * n;
    // Back to geodetic latitude by fixed-point iteration (converges to below 1e-12 rad in a few steps
    // for points near the surface).
    let p = x.hypot(y);
    let mut lat = z.atan2(p * (1.0 - e2));
    for _ in 0..8 {
        let nu = A_M / (1.0 - e2 * lat.sin().powi(2)).sqrt();
        let h = p / lat.cos() - nu;
        lat = z.atan2(p * (1.0 - e2 * nu / (nu + h)));
    }
    LatLon { lat_deg: lat.to_degrees(), lon_deg: y.atan2(x).to_degrees() }
}

/// One line for people: where the origin is.
pub fn describe(o: &Origin) -> String {
    format!(
        "site point ({:+.2}, {:+.2}) m at {:.7}, {:.7} (WGS84), declination {:+.2} deg{}",
        o.at_m[0],
        o.at_m[1],
        o.lat_deg,
        o.lon_deg,
        o.declination_deg,
        if o.note.is_empty() { String::new() } else { format!(" ({})", o.note) }
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn origin(lat_deg: f64, lon_deg: f64, declination_deg: f64) -> Origin {
        Origin { t_us: 0, lat_deg, lon_deg, at_m: [0.0, 0.0], declination_deg, note: String::new() }
    }

    /// The lengths of a degree that geodesy tables give for WGS84 (e.g. the NGA's): a degree of
    /// latitude is 110 574.3 m at the equator and 111 132.9 m at 45 degrees, a degree of longitude
    /// 78 846.8 m at 45 degrees. 100 m steps land on them to a millimetre.
    #[test]
    fn steps_match_the_published_lengths_of_a_degree() {
        let at = |o: &Origin, p| to_wgs84(o, p);
        let eq = origin(0.0, 0.0, 0.0);
        assert!((at(&eq, [100.0, 0.0]).lat_deg * 110_574.3 - 100.0).abs() < 1e-3);
        let mid = origin(45.0, 10.0, 0.0);
        let north = at(&mid, [100.0, 0.0]);
        assert!(((north.lat_deg - 45.0) * 111_132.9 - 100.0).abs() < 2e-3, "{north:?}");
        assert!((north.lon_deg - 10.0).abs() < 1e-12);
        let east = at(&mid, [0.0, 100.0]);
        assert!(((east.lon_deg - 10.0) * 78_846.8 - 100.0).abs() < 2e-3, "{east:?}");
        // East on the tangent plane drifts a hair south of the parallel (the plane leaves the sphere).
        assert!(east.lat_deg < 45.0 && (45.0 - east.lat_deg) * 111_132.9 < 2e-3, "{east:?}");
    }

    /// The origin point is the given place; a declination of 90 degrees turns the site's north to
    /// true east; the site point named in `at_m` is the one pinned.
    #[test]
    fn the_origin_point_is_pinned_and_declination_turns_the_frame() {
        let mut o = origin(-33.86, 151.21, 90.0);
        let p = to_wgs84(&o, [0.0, 0.0]);
        assert!((p.lat_deg + 33.86).abs() < 1e-12 && (p.lon_deg - 151.21).abs() < 1e-12);
        let q = to_wgs84(&o, [100.0, 0.0]);
        assert!((q.lat_deg + 33.86).abs() * 111_000.0 < 1e-3, "{q:?}");
        assert!(q.lon_deg > 151.21, "{q:?}");
        o.at_m = [50.0, -20.0];
        o.declination_deg = 0.0;
        let r = to_wgs84(&o, [50.0, -20.0]);
        assert!((r.lat_deg + 33.86).abs() < 1e-12 && (r.lon_deg - 151.21).abs() < 1e-12);
        assert!(check(&o).is_ok());
        // A declination of +10 degrees (the compass's north 10 degrees east of true north): a step
        // along the site's north goes 10 degrees east of true north.
        let d = origin(0.0, 0.0, 10.0);
        let p = to_wgs84(&d, [1000.0, 0.0]);
        let (north_m, east_m) = (p.lat_deg * 110_574.3, p.lon_deg * 111_319.5);
        let bearing = east_m.atan2(north_m).to_degrees();
        assert!((bearing - 10.0).abs() < 0.01, "bearing {bearing}");
        assert!(check(&origin(91.0, 0.0, 0.0)).is_err());
        assert!(check(&origin(0.0, 181.0, 0.0)).is_err());
        assert!(check(&origin(0.0, 0.0, f64::NAN)).is_err());
    }
}
