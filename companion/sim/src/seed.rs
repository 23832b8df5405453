//! The seed paper's method (Volume R-CNN), as a baseline column for the accuracy table: a hand-set
//! camera height H, column height max(0, H - depth) per masked pixel, one global pixel footprint
//! (H / fx) * (H / fy), masked pixels without depth skipped.

/// Seed-method volume of heap `id`, m^3.
pub fn volume_m3(
    depth: &[u16],
    units_per_m: f64,
    mask: &[u16],
    id: u16,
    fx: f64,
    fy: f64,
    camera_height_m: f64,
) -> f64 {
    let footprint = (camera_height_m / fx) * (camera_height_m / fy);
    depth
        .iter()
        .zip(mask)
        .filter(|&(&d, &m)| m == id && d != 0)
        .map(|(&d, _)| (camera_height_m - f64::from(d) / units_per_m).max(0.0) * footprint)
        .sum()
}
