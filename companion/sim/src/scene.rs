//! Synthetic scenes with exact ground truth: heaps of analytic shape on a (possibly sloped) ground,
//! seen by a pinhole depth camera (possibly tilted) with stereo noise and holes.
//!
//! Rendering intersects each pixel's ray with the height field by safe stepping (the step never
//! exceeds the vertical gap divided by the largest slope the ray can meet) and then regula falsi, so
//! depth is exact to micrometres whatever the shape; rays that pass no heap meet a planar ground in
//! closed form.

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// A heap's shape; all lengths in metres. Heights are vertical above the ground under the heap.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "shape", rename_all = "snake_case")]
pub enum Shape {
    /// Circular cone.
    Cone { radius_m: f64, height_m: f64 },
    /// Cone with a flat top.
    Frustum { radius_m: f64, top_radius_m: f64, height_m: f64 },
    /// Spherical cap on a circle of `radius_m`.
    Cap { radius_m: f64, height_m: f64 },
    /// Paraboloid of revolution.
    Paraboloid { radius_m: f64, height_m: f64 },
    /// A ridge of length `length_m` along x with cone halves at its ends.
    Windrow { radius_m: f64, height_m: f64, length_m: f64 },
    /// Any polygon footprint, height = tan(repose) * distance to the boundary.
    Irregular { vertices_m: Vec<[f64; 2]>, repose_deg: f64 },
    /// A box (a shipping container, a truck body, a shed): flat top, walls that rise over `edge_m`
    /// (near vertical: no heap stands that steep).
    Block { half_x_m: f64, half_y_m: f64, height_m: f64, edge_m: f64 },
    /// `base` with a rough surface: bumps of up to `amplitude_m` (three waves, of `wavelength_m` and
    /// 0.46 and 0.21 times it, each its own way), faded out toward the toe so the footprint stays.
    Rough { base: Box<Shape>, amplitude_m: f64, wavelength_m: f64, phase: f64 },
}

/// Relative wavelengths and directions (rad) of a rough surface's three waves.
const ROUGH_WAVES: [(f64, f64); 3] = [(1.0, 0.3), (0.46, 1.4), (0.21, 2.5)];

impl Shape {
    /// Height at offset (dx, dy) from the heap's centre.
    pub fn height(&self, dx: f64, dy: f64) -> f64 {
        let r = (dx * dx + dy * dy).sqrt();
        match *self {
            Shape::Cone { radius_m, height_m } => (height_m * (1.0 - r / radius_m)).max(0.0),
            Shape::Frustum { radius_m, top_radius_m, height_m } => {
                if r <= top_radius_m {
                    height_m
                } else {
                    (height_m * (radius_m - r) / (radius_m - top_radius_m)).max(0.0)
                }
            }
            Shape::Cap { radius_m, height_m } => {
                let rho = (radius_m * radius_m + height_m * height_m) / (2.0 * height_m);
                if r >= radius_m { 0.0 } else { ((rho * rho - r * r).sqrt() - (rho - height_m)).max(0.0) }
            }
            Shape::Paraboloid { radius_m, height_m } => (height_m * (1.0 - r * r / (radius_m * radius_m))).max(0.0),
            Shape::Windrow { radius_m, height_m, length_m } => {
                let ex = (dx.abs() - 0.5 * length_m).max(0.0);
                let d = (ex * ex + dy * dy).sqrt();
                (height_m * (1.0 - d / radius_m)).max(0.0)
            }
            Shape::Irregular { ref vertices_m, repose_deg } => {
                if !inside(vertices_m, dx, dy) {
                    return 0.0;
                }
                repose_deg.to_radians().tan() * boundary_distance(vertices_m, dx, dy)
            }
            Shape::Block { half_x_m, half_y_m, height_m, edge_m } => {
                let d = (dx.abs() - half_x_m).max(dy.abs() - half_y_m);
                if d <= 0.0 { height_m } else { (height_m * (1.0 - d / edge_m)).max(0.0) }
            }
            Shape::Rough { ref base, amplitude_m, wavelength_m, phase } => {
                let h = base.height(dx, dy);
                if h <= 0.0 {
                    return 0.0;
                }
                let n = ROUGH_WAVES
                    .iter()
                    .enumerate()
                    .map(|(i, &(rel, dir))| {
                        let along = dx * dir.cos() + dy * dir.sin();
                        (2.0 * PI * along / (rel * wavelength_m) + phase * (i + 1) as f64).sin()
                    })
                    .sum::<f64>()
                    / 3.0;
                // Never below half the smooth height: the toe and the footprint stay where they were.
                h + amplitude_m * n * (h / (2.0 * amplitude_m)).min(1.0)
            }
        }
    }

    /// Numerical volume on a grid of `n` x `n` over the footprint's bounding square.
    fn quadrature_m3(&self, n: usize) -> f64 {
        let r = self.reach_m();
        let step = 2.0 * r / n as f64;
        let mut v = 0.0;
        for j in 0..n {
            let y = -r + (j as f64 + 0.5) * step;
            for i in 0..n {
                v += self.height(-r + (i as f64 + 0.5) * step, y);
            }
        }
        v * step * step
    }

    /// Exact volume (numerical quadrature on a 0.5 mm grid for the irregular footprint).
    pub fn volume_m3(&self) -> f64 {
        match *self {
            Shape::Cone { radius_m: r, height_m: h } => PI * r * r * h / 3.0,
            Shape::Frustum { radius_m: r1, top_radius_m: r2, height_m: h } => {
                PI * h * (r1 * r1 + r1 * r2 + r2 * r2) / 3.0
            }
            Shape::Cap { radius_m: c, height_m: h } => PI * h * (3.0 * c * c + h * h) / 6.0,
            Shape::Paraboloid { radius_m: r, height_m: h } => PI * r * r * h / 2.0,
            Shape::Windrow { radius_m: r, height_m: h, length_m: l } => PI * r * r * h / 3.0 + r * h * l,
            Shape::Block { half_x_m: hx, half_y_m: hy, height_m: h, edge_m: e } => {
                h * (4.0 * hx * hy + 2.0 * e * (hx + hy) + 4.0 / 3.0 * e * e)
            }
            // Fine enough that the bumps' shortest wave has 40 samples: the sum is exact to ~1e-6.
            Shape::Rough { wavelength_m, .. } => {
                let n = ((2.0 * self.reach_m()) / (0.21 * wavelength_m) * 40.0).ceil() as usize;
                self.quadrature_m3(n.clamp(400, 6000))
            }
            Shape::Irregular { ref vertices_m, .. } => {
                let (x0, x1, y0, y1) = bounds(vertices_m);
                let step = 0.0005;
                let mut v = 0.0;
                let mut y = y0 + 0.5 * step;
                while y < y1 {
                    let mut x = x0 + 0.5 * step;
                    while x < x1 {
                        v += self.height(x, y);
                        x += step;
                    }
                    y += step;
                }
                v * step * step
            }
        }
    }

    /// Largest slope (rise over run) anywhere on the shape.
    pub fn max_slope(&self) -> f64 {
        match *self {
            Shape::Cone { radius_m, height_m } | Shape::Windrow { radius_m, height_m, .. } => height_m / radius_m,
            Shape::Frustum { radius_m, top_radius_m, height_m } => height_m / (radius_m - top_radius_m),
            Shape::Cap { radius_m, height_m } => {
                let rho = (radius_m * radius_m + height_m * height_m) / (2.0 * height_m);
                radius_m / (rho - height_m).max(1e-3)
            }
            Shape::Paraboloid { radius_m, height_m } => 2.0 * height_m / radius_m,
            Shape::Irregular { repose_deg, .. } => repose_deg.to_radians().tan(),
            Shape::Block { height_m, edge_m, .. } => height_m / edge_m,
            Shape::Rough { ref base, amplitude_m, wavelength_m, .. } => {
                let waves: f64 = ROUGH_WAVES.iter().map(|&(rel, _)| 2.0 * PI / (rel * wavelength_m)).sum::<f64>() / 3.0;
                1.5 * base.max_slope() + amplitude_m * waves
            }
        }
    }

    /// Radius of a circle around the centre that holds the whole footprint.
    pub fn reach_m(&self) -> f64 {
        match *self {
            Shape::Cone { radius_m, .. }
            | Shape::Frustum { radius_m, .. }
            | Shape::Cap { radius_m, .. }
            | Shape::Paraboloid { radius_m, .. } => radius_m,
            Shape::Windrow { radius_m, length_m, .. } => radius_m + 0.5 * length_m,
            Shape::Irregular { ref vertices_m, .. } => {
                vertices_m.iter().map(|v| (v[0] * v[0] + v[1] * v[1]).sqrt()).fold(0.0, f64::max)
            }
            Shape::Block { half_x_m, half_y_m, edge_m, .. } => (half_x_m + edge_m).hypot(half_y_m + edge_m),
            Shape::Rough { ref base, .. } => base.reach_m(),
        }
    }
}

fn bounds(v: &[[f64; 2]]) -> (f64, f64, f64, f64) {
    v.iter().fold((f64::MAX, f64::MIN, f64::MAX, f64::MIN), |(a, b, c, d), p| {
        (a.min(p[0]), b.max(p[0]), c.min(p[1]), d.max(p[1]))
    })
}

fn inside(v: &[[f64; 2]], x: f64, y: f64) -> bool {
    let mut c = false;
    let n = v.len();
    for i in 0..n {
        let (a, b) = (v[i], v[(i + 1) % n]);
        if (a[1] > y) != (b[1] > y) && x < (b[0] - a[0]) * (y - a[1]) / (b[1] - a[1]) + a[0] {
            c = !c;
        }
    }
    c
}

fn boundary_distance(v: &[[f64; 2]], x: f64, y: f64) -> f64 {
    let n = v.len();
    (0..n)
        .map(|i| {
            let (a, b) = (v[i], v[(i + 1) % n]);
            let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
            let t = (((x - a[0]) * ex + (y - a[1]) * ey) / (ex * ex + ey * ey)).clamp(0.0, 1.0);
            let (px, py) = (a[0] + t * ex - x, a[1] + t * ey - y);
            (px * px + py * py).sqrt()
        })
        .fold(f64::MAX, f64::min)
}

/// One heap in a scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Heap {
    /// Mask id written for it.
    pub id: u16,
    /// Centre on the ground plane, world metres (x east, y north).
    pub centre_m: [f64; 2],
    /// Its shape.
    #[serde(flatten)]
    pub shape: Shape,
    /// Material name (see talus-core's table).
    pub material: String,
    /// A heap stands on the ground; a pit is the same shape dug into it (its height is the depth).
    #[serde(default, skip_serializing_if = "is_heap")]
    pub kind: Kind,
}

/// Heap, pit, or something else that rises from the ground (a container, a truck: never a heap).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Kind {
    #[default]
    Heap,
    Pit,
    Object,
}

/// A gentle rise of the ground (a dip, with a negative height): a Gaussian bump, as yards swell.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Swell {
    pub centre_m: [f64; 2],
    pub sigma_m: f64,
    pub height_m: f64,
}

impl Swell {
    fn height(&self, x: f64, y: f64) -> f64 {
        let d2 = (x - self.centre_m[0]).powi(2) + (y - self.centre_m[1]).powi(2);
        self.height_m * (-0.5 * d2 / (self.sigma_m * self.sigma_m)).exp()
    }
    /// The steepest a Gaussian gets: h / sigma * e^(-1/2).
    fn max_slope(&self) -> f64 {
        self.height_m.abs() / self.sigma_m * 0.606_6
    }
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

fn is_heap(k: &Kind) -> bool {
    *k == Kind::Heap
}

/// Pinhole camera: size and intrinsics in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraSpec {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl CameraSpec {
    /// Principal point at the centre, square pixels, horizontal field of view `hfov_deg`.
    pub fn centred(width: u32, height: u32, hfov_deg: f64) -> Self {
        let f = 0.5 * f64::from(width) / (0.5 * hfov_deg).to_radians().tan();
        Self { width, height, fx: f, fy: f, cx: 0.5 * (f64::from(width) - 1.0), cy: 0.5 * (f64::from(height) - 1.0) }
    }

    /// The validated talus-core intrinsics.
    pub fn intrinsics(&self) -> anyhow::Result<talus_core::Intrinsics> {
        talus_core::Intrinsics::new(
            self.width,
            self.height,
            self.fx as f32,
            self.fy as f32,
            self.cx as f32,
            self.cy as f32,
        )
        .map_err(|e| anyhow::anyhow!("camera: {e}"))
    }

    /// This camera's `camera.json`, depth in `depth_scale` units per metre, with its stereo noise.
    pub fn camera_json(&self, depth_scale: f64, noise: Option<StereoSpec>) -> talus_data::CameraJson {
        talus_data::CameraJson::pinhole(
            self.width,
            self.height,
            [self.fx, self.fy, self.cx, self.cy],
            depth_scale,
            noise,
        )
    }
}

/// Stereo noise applied in disparity, as a stereo matcher makes it.
pub use talus_data::StereoSpec;

/// A circular hole of missing depth in pixels (specular sand, invalid stereo).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HoleSpec {
    pub u: f64,
    pub v: f64,
    pub radius_px: f64,
}

/// Everything needed to render frames and know the truth.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scene {
    pub camera: CameraSpec,
    /// Camera height above the ground at the origin, metres (camera is above the origin).
    pub camera_height_m: f64,
    /// Camera tilt: the down direction in the camera frame is (tan(tilt_y), tan(tilt_x), 1).
    pub tilt_x_deg: f64,
    pub tilt_y_deg: f64,
    /// Ground slope: z = slope_x * x + slope_y * y.
    pub ground_slope: [f64; 2],
    pub heaps: Vec<Heap>,
    pub noise: Option<StereoSpec>,
    #[serde(default)]
    pub holes: Vec<HoleSpec>,
    /// Depth units per metre written to PNGs.
    pub depth_scale: f64,
    /// Depth beyond this is not reported (the camera's range), metres.
    pub max_range_m: f64,
    /// The ground swells and dips on top of its slope.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub swells: Vec<Swell>,
    /// Stereo noise correlated over blocks of about this many pixels (a matcher's window: 3-7 px),
    /// on top of a white part; 0: white only.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub noise_corr_px: f64,
}

/// One rendered frame.
pub struct Frame {
    pub depth_m: Vec<f32>,
    pub mask: Vec<u16>,
}

impl Scene {
    /// The `camera.json` of a dataset rendered from this scene.
    pub fn camera_json(&self) -> talus_data::CameraJson {
        self.camera.camera_json(self.depth_scale, self.noise)
    }

    fn ground(&self, x: f64, y: f64) -> f64 {
        self.ground_slope[0] * x + self.ground_slope[1] * y + self.swells.iter().map(|s| s.height(x, y)).sum::<f64>()
    }

    /// Disparity noise at pixel (u, v) in units of its sigma: white, or (with `noise_corr_px`) a fifth
    /// of the variance white and the rest a field interpolated between nodes `noise_corr_px` apart, as
    /// a block matcher's errors are shared by the pixels of one window.
    fn disparity_noise(&self, u: u32, v: u32, nodes: Option<&NoiseNodes>, rng: &mut Rng) -> f64 {
        let white = rng.gauss();
        let Some(nodes) = nodes else { return white };
        let (gu, gv) = (f64::from(u) / self.noise_corr_px, f64::from(v) / self.noise_corr_px);
        let (i, j) = (gu.floor(), gv.floor());
        let (fu, fv) = (gu - i, gv - j);
        let node = |di: usize, dj: usize| nodes.at(i as usize + di, j as usize + dj);
        let field =
            (1.0 - fv) * ((1.0 - fu) * node(0, 0) + fu * node(1, 0)) + fv * ((1.0 - fu) * node(0, 1) + fu * node(1, 1));
        // Bilinear interpolation keeps 4/9 of the nodes' variance on average: 1.5 restores it.
        0.447 * white + 0.894 * 1.5 * field
    }

    /// The correlated noise field's nodes for one frame (none for white noise).
    fn noise_nodes(&self, seed: u64) -> Option<NoiseNodes> {
        if self.noise_corr_px <= 0.0 || self.noise.is_none() {
            return None;
        }
        let cols = (f64::from(self.camera.width) / self.noise_corr_px).ceil() as usize + 2;
        let rows = (f64::from(self.camera.height) / self.noise_corr_px).ceil() as usize + 2;
        let mut values = Vec::with_capacity(cols * rows);
        for b in 0..rows as u64 {
            for a in 0..cols as u64 {
                let mut rng = Rng::new(
                    seed ^ 0xC0_22E1 ^ a.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ b.wrapping_mul(0xC2B2_AE3D_27D4_EB4F),
                );
                values.push(rng.gauss());
            }
        }
        Some(NoiseNodes { cols, values })
    }

    /// Height of the surface (ground plus heaps) at a world position, metres.
    pub fn surface_height_m(&self, x: f64, y: f64) -> f64 {
        self.surface(x, y).0
    }

    /// Surface height and the id of the heap on top there (0 = ground).
    fn surface(&self, x: f64, y: f64) -> (f64, u16) {
        let mut best = (0.0, 0u16);
        let mut sum = 0.0;
        for h in &self.heaps {
            let s = h.shape.height(x - h.centre_m[0], y - h.centre_m[1]);
            sum += if h.kind == Kind::Pit { -s } else { s };
            if s > best.0 {
                best = (s, h.id);
            }
        }
        (self.ground(x, y) + sum, best.1)
    }

    /// World -> camera rotation (rows are camera axes in world coordinates) and camera centre.
    pub fn pose(&self) -> ([[f64; 3]; 3], [f64; 3]) {
        let d = [self.tilt_y_deg.to_radians().tan(), self.tilt_x_deg.to_radians().tan(), 1.0];
        let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let d = [d[0] / l, d[1] / l, d[2] / l];
        // Columns of M: images of world X, Y, Z in the camera frame. World down (-Z) maps to d.
        let mz = [-d[0], -d[1], -d[2]];
        let dot = d[0];
        let mut mx = [1.0 - dot * d[0], -dot * d[1], -dot * d[2]];
        let lx = (mx[0] * mx[0] + mx[1] * mx[1] + mx[2] * mx[2]).sqrt();
        mx = [mx[0] / lx, mx[1] / lx, mx[2] / lx];
        let my = [mz[1] * mx[2] - mz[2] * mx[1], mz[2] * mx[0] - mz[0] * mx[2], mz[0] * mx[1] - mz[1] * mx[0]];
        // Rows of M^T are the world vectors of camera axes: camera axis i in world = (mx[i], my[i], mz[i]).
        let rows = [[mx[0], my[0], mz[0]], [mx[1], my[1], mz[1]], [mx[2], my[2], mz[2]]];
        (rows, [0.0, 0.0, self.ground(0.0, 0.0) + self.camera_height_m])
    }

    /// Where the optical axis meets level ground at the origin's height, world metres: put a heap
    /// here to have it in the middle of a tilted view.
    pub fn look_point_m(&self) -> [f64; 2] {
        let (rows, c) = self.pose();
        let axis = rows[2];
        let t = (c[2] - self.ground(0.0, 0.0)) / -axis[2].min(-1e-9);
        [c[0] + t * axis[0], c[1] + t * axis[1]]
    }

    /// Renders one frame; `seed` picks the noise realisation (frames of a hover differ only in noise).
    pub fn render(&self, seed: u64) -> Frame {
        self.render_hover(&[seed]).remove(0)
    }

    /// Renders a hover, one frame per seed: the rays are cast once (the frames differ only in noise),
    /// each frame exactly what [`Scene::render`] gives for its seed.
    pub fn render_hover(&self, seeds: &[u64]) -> Vec<Frame> {
        let (rows, c) = self.pose();
        self.render_from(rows, c, seeds)
    }

    /// [`Scene::render_hover`] from another pose: `rows` the camera axes in world coordinates, `c` its
    /// centre (a survey pattern's frames, each from where the vehicle was).
    pub fn render_from(&self, rows: [[f64; 3]; 3], c: [f64; 3], seeds: &[u64]) -> Vec<Frame> {
        let k = self.camera;
        let caster = &self.caster();
        let w = k.width as usize;
        let mut hits = vec![Hit { t: f64::NAN, id: 0 }; w * k.height as usize];
        par_rows(&mut hits, w, |v, row| {
            for (u, hit) in row.iter_mut().enumerate() {
                let r = [(u as f64 - k.cx) / k.fx, (f64::from(v) - k.cy) / k.fy, 1.0];
                // World direction for unit Z-depth.
                let dir = [
                    rows[0][0] * r[0] + rows[1][0] * r[1] + rows[2][0] * r[2],
                    rows[0][1] * r[0] + rows[1][1] * r[1] + rows[2][1] * r[2],
                    rows[0][2] * r[0] + rows[1][2] * r[1] + rows[2][2] * r[2],
                ];
                if let Some((t, id)) = caster.cast(c, dir).filter(|(t, _)| *t <= self.max_range_m) {
                    *hit = Hit { t, id };
                }
            }
        });
        seeds
            .iter()
            .map(|&seed| {
                let nodes = self.noise_nodes(seed);
                let mut pixels = vec![(0.0f32, 0u16); hits.len()];
                par_rows(&mut pixels, w, |v, row| {
                    self.noise_row(v, seed, nodes.as_ref(), &hits[v as usize * w..][..w], row)
                });
                Frame { depth_m: pixels.iter().map(|p| p.0).collect(), mask: pixels.iter().map(|p| p.1).collect() }
            })
            .collect()
    }

    /// One row of a frame from its exact hits: disparity noise (each row its own stream, so any split
    /// across threads gives the same frame), holes.
    fn noise_row(&self, v: u32, seed: u64, nodes: Option<&NoiseNodes>, hits: &[Hit], out: &mut [(f32, u16)]) {
        let k = self.camera;
        let mut rng = Rng::new(seed ^ 0x7a15_d00d ^ (u64::from(v) << 32).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        for (u, (hit, px)) in hits.iter().zip(out).enumerate() {
            if hit.t.is_nan() {
                continue;
            }
            let u = u as u32;
            let mut z = hit.t;
            if let Some(nz) = self.noise {
                let fb = k.fx * nz.baseline_m;
                let d = fb / z + nz.sigma_disparity_px * self.disparity_noise(u, v, nodes, &mut rng);
                if d <= 0.0 {
                    continue;
                }
                z = fb / d;
            }
            let in_hole = self
                .holes
                .iter()
                .any(|h| (f64::from(u) - h.u).powi(2) + (f64::from(v) - h.v).powi(2) <= h.radius_px * h.radius_px);
            *px = (if in_hole { 0.0 } else { z as f32 }, hit.id);
        }
    }

    /// The highest any heap reaches and the surface's largest slope (with margin): what safe stepping
    /// along a ray needs.
    fn trace_bounds(&self) -> (f64, f64) {
        let max_h = self.heaps.iter().map(|h| h.shape.height(0.0, 0.0).max(shape_peak(&h.shape))).fold(0.0, f64::max)
            + self.swells.iter().map(|s| s.height_m.abs()).sum::<f64>();
        let slope = self.heaps.iter().map(|h| h.shape.max_slope()).fold(0.0, f64::max) + self.ground_lipschitz();
        (max_h, slope * 1.05 + 1e-6)
    }

    /// The ground's steepest slope: its plane and every swell at their steepest together.
    fn ground_lipschitz(&self) -> f64 {
        self.ground_slope[0].abs() + self.ground_slope[1].abs() + self.swells.iter().map(Swell::max_slope).sum::<f64>()
    }

    /// Where the ray `origin + t * dir` (world metres) first meets the surface: `t`, and the id of the
    /// heap there (0 = ground). For cameras other than the scene's own (a stereo pair's right eye, the
    /// simulated flight camera); for many rays, [`Scene::caster`] does the per-scene work once.
    pub fn cast(&self, origin: [f64; 3], dir: [f64; 3]) -> Option<(f64, u16)> {
        self.caster().cast(origin, dir)
    }

    /// A ray caster for this scene: the bounds of safe stepping computed once, and rays that pass no
    /// heap met by the ground plane in closed form (most of a yard is bare ground).
    pub fn caster(&self) -> Caster<'_> {
        let (max_h, lipschitz) = self.trace_bounds();
        let reach = self.heaps.iter().map(|h| h.shape.reach_m() + 1e-6).collect();
        Caster { scene: self, max_h, lipschitz, reach }
    }

    /// Exact volume of each heap (and pit) by id.
    pub fn truth(&self) -> Vec<(u16, f64)> {
        self.heaps.iter().map(|h| (h.id, h.shape.volume_m3())).collect()
    }
}

/// Rays cast into one scene (see [`Scene::caster`]).
pub struct Caster<'a> {
    scene: &'a Scene,
    max_h: f64,
    lipschitz: f64,
    /// Each heap's footprint radius: beyond it the heap adds nothing.
    reach: Vec<f64>,
}

impl Caster<'_> {
    /// As [`Scene::cast`].
    pub fn cast(&self, c: [f64; 3], dir: [f64; 3]) -> Option<(f64, u16)> {
        let s = self.scene;
        if dir[2] >= 0.0 {
            return None;
        }
        // The ground plane z = sx x + sy y meets the ray at t_g; if the ray's path from where it comes
        // below the highest heap top down to t_g passes no heap's footprint, that is where it lands.
        let [sx, sy] = s.ground_slope;
        let down = dir[2] - sx * dir[0] - sy * dir[1];
        if down < 0.0 {
            let t_g = (sx * c[0] + sy * c[1] - c[2]) / down;
            let ground_hi = s.ground(c[0], c[1]) + self.max_h;
            let t0 = ((c[2] - ground_hi - 1.0) / -dir[2]).max(0.0).min(t_g);
            let (a, b) = ([c[0] + t0 * dir[0], c[1] + t0 * dir[1]], [c[0] + t_g * dir[0], c[1] + t_g * dir[1]]);
            let clear = s.heaps.iter().zip(&self.reach).all(|(h, r)| segment_distance(h.centre_m, a, b) > *r);
            if clear && t_g > 0.0 && s.swells.is_empty() {
                return Some((t_g, 0));
            }
            // Safe steps need the steepest slope this ray can meet: only the heaps it passes count (a
            // container's walls would otherwise slow every ray of the frame to a crawl).
            let t_low = (sx * c[0] + sy * c[1] - self.max_h - 1.0 - c[2]) / down;
            let b = [c[0] + t_low * dir[0], c[1] + t_low * dir[1]];
            let near = s
                .heaps
                .iter()
                .zip(&self.reach)
                .filter(|(h, r)| segment_distance(h.centre_m, a, b) <= **r)
                .map(|(h, _)| h.shape.max_slope())
                .fold(0.0, f64::max);
            return self.march(c, dir, (near + s.ground_lipschitz()) * 1.05 + 1e-6);
        }
        self.march(c, dir, self.lipschitz)
    }

    /// Surface height and the heap on top, looking only at heaps whose footprint holds the point.
    fn surface(&self, x: f64, y: f64) -> (f64, u16) {
        let s = self.scene;
        let mut best = (0.0, 0u16);
        let mut sum = 0.0;
        for (h, r) in s.heaps.iter().zip(&self.reach) {
            let (dx, dy) = (x - h.centre_m[0], y - h.centre_m[1]);
            if dx * dx + dy * dy > r * r {
                continue;
            }
            let z = h.shape.height(dx, dy);
            sum += if h.kind == Kind::Pit { -z } else { z };
            if z > best.0 {
                best = (z, h.id);
            }
        }
        (s.ground(x, y) + sum, best.1)
    }

    /// Safe stepping while far from the surface; close to it, a step three times as long brackets the
    /// crossing and regula falsi (Illinois) closes in, so a ray grazing a slope takes a few evaluations
    /// rather than a slow geometric approach.
    fn march(&self, c: [f64; 3], dir: [f64; 3], lipschitz: f64) -> Option<(f64, u16)> {
        let horiz = dir[0].hypot(dir[1]);
        let rate = -dir[2] + lipschitz * horiz;
        let at = |t: f64| [c[0] + t * dir[0], c[1] + t * dir[1], c[2] + t * dir[2]];
        let gap = |t: f64| {
            let p = at(t);
            p[2] - self.surface(p[0], p[1]).0
        };
        let ground_hi = self.scene.ground(c[0], c[1]) + self.max_h;
        let mut t = ((c[2] - ground_hi - 1.0) / -dir[2]).max(0.0);
        let mut g = gap(t);
        let mut bracket = None;
        for _ in 0..10_000 {
            if g <= 1e-7 {
                break;
            }
            let dt = (g / rate).max(1e-6);
            let reach = if g < 1e-3 { 3.0 * dt } else { dt };
            let g_next = gap(t + reach);
            if g_next <= 0.0 {
                bracket = Some(((t, g), (t + reach, g_next)));
                break;
            }
            t += reach;
            g = g_next;
        }
        if let Some(((mut lo, mut g_lo), (mut hi, mut g_hi))) = bracket {
            let mut side = 0i8;
            t = hi;
            for _ in 0..60 {
                if hi - lo < 1e-9 {
                    break;
                }
                let mid = ((lo * g_hi - hi * g_lo) / (g_hi - g_lo)).clamp(lo, hi);
                let g_mid = gap(mid);
                t = mid;
                if g_mid > 0.0 {
                    (lo, g_lo) = (mid, g_mid);
                    if side == 1 {
                        g_hi *= 0.5;
                    }
                    side = 1;
                } else {
                    (hi, g_hi) = (mid, g_mid);
                    if side == -1 {
                        g_lo *= 0.5;
                    }
                    side = -1;
                }
                if g_mid.abs() <= 1e-7 {
                    break;
                }
            }
        }
        let p = at(t);
        Some((t, self.surface(p[0], p[1]).1))
    }
}

/// Where a pixel's ray met the surface (`t` NaN: nowhere within range).
#[derive(Clone, Copy)]
struct Hit {
    t: f64,
    id: u16,
}

/// The correlated noise field's node values, row-major.
struct NoiseNodes {
    cols: usize,
    values: Vec<f64>,
}

impl NoiseNodes {
    fn at(&self, a: usize, b: usize) -> f64 {
        self.values[b * self.cols + a]
    }
}

/// Runs `f(row index, row)` over the rows of `buf` (`width` items each) on all cores.
fn par_rows<T: Send>(buf: &mut [T], width: usize, f: impl Fn(u32, &mut [T]) + Sync) {
    let height = buf.len() / width.max(1);
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).min(16);
    let rows_per = height.div_ceil(threads).max(1);
    let f = &f;
    std::thread::scope(|sc| {
        for (chunk, rows) in buf.chunks_mut(rows_per * width).enumerate() {
            sc.spawn(move || {
                for (r, row) in rows.chunks_mut(width).enumerate() {
                    f((chunk * rows_per + r) as u32, row);
                }
            });
        }
    });
}

/// Distance from `p` to the segment `a`-`b` (2-D).
fn segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
    let len2 = ex * ex + ey * ey;
    let t = if len2 > 0.0 { (((p[0] - a[0]) * ex + (p[1] - a[1]) * ey) / len2).clamp(0.0, 1.0) } else { 0.0 };
    (a[0] + t * ex - p[0]).hypot(a[1] + t * ey - p[1])
}

fn shape_peak(s: &Shape) -> f64 {
    match s {
        Shape::Irregular { vertices_m, repose_deg } => {
            let (x0, x1, y0, y1) = bounds(vertices_m);
            0.5 * (x1 - x0).max(y1 - y0) * repose_deg.to_radians().tan()
        }
        Shape::Rough { base, amplitude_m, .. } => shape_peak(base) + amplitude_m,
        _ => s.height(0.0, 0.0),
    }
}

/// Small deterministic generator (SplitMix64) with Gaussian samples: the same seed, the same frames.
pub struct Rng(u64);
impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in (0, 1).
    pub fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    /// Standard normal (Box-Muller).
    pub fn gauss(&mut self) -> f64 {
        let (a, b) = (self.uniform(), self.uniform());
        (-2.0 * a.ln()).sqrt() * (2.0 * PI * b).cos()
    }
}

/// Simulated clock origin: 2026-01-01 UTC (signing timestamps need a plausible date).
pub const EPOCH_US: u64 = 1_767_225_600_000_000;

/// `scene` at `now_us` with its first heap grown by `q` m^3/h since [`EPOCH_US`].
pub fn scene_grown(scene: &Scene, q: Option<f64>, now_us: u64) -> std::borrow::Cow<'_, Scene> {
    let Some(q) = q else { return std::borrow::Cow::Borrowed(scene) };
    let mut s = scene.clone();
    if let Some(h) = s.heaps.first_mut() {
        h.shape = grown(&h.shape, q, now_us);
    }
    std::borrow::Cow::Owned(s)
}

/// A cone grown by `q` m^3/h since the epoch, at the same slope.
fn grown(shape: &Shape, q: f64, now_us: u64) -> Shape {
    let Shape::Cone { radius_m, height_m } = *shape else { return shape.clone() };
    let hours = now_us.saturating_sub(EPOCH_US) as f64 / 3.6e9;
    let v = shape.volume_m3() + q * hours;
    let t = height_m / radius_m;
    let h = (3.0 * v * t * t / std::f64::consts::PI).cbrt();
    Shape::Cone { radius_m: h / t, height_m: h }
}

#[cfg(test)]
mod caster_tests {
    use super::*;

    /// The reference the caster must match: 1 mm steps along the ray on the plain height field (no
    /// bounds, no footprints, no closed form), then bisection. Slow but independent of the caster.
    fn reference(scene: &Scene, c: [f64; 3], d: [f64; 3]) -> Option<f64> {
        let gap = |t: f64| c[2] + t * d[2] - scene.surface_height_m(c[0] + t * d[0], c[1] + t * d[1]);
        let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let step = 1e-3 / norm;
        let mut t = 0.0;
        while t < 200.0 / norm {
            if gap(t + step) <= 0.0 {
                let (mut lo, mut hi) = (t, t + step);
                for _ in 0..60 {
                    let mid = 0.5 * (lo + hi);
                    if gap(mid) > 0.0 { lo = mid } else { hi = mid }
                }
                return Some(hi);
            }
            t += step;
        }
        None
    }

    fn agree(scene: &Scene, centre: [f64; 3], spread: f64, rays: usize) {
        let caster = scene.caster();
        let mut rng = Rng::new(3);
        for _ in 0..rays {
            let c = [centre[0] + (rng.uniform() - 0.5) * spread, centre[1] + (rng.uniform() - 0.5) * spread, centre[2]];
            let d = [rng.uniform() - 0.5, rng.uniform() - 0.5, -1.0];
            let a = reference(scene, c, d);
            let b = caster.cast(c, d).map(|(t, _)| t);
            match (a, b) {
                // A 1 mm step can only miss a crossing thinner than a millimetre: none in these scenes.
                (Some(ta), Some(tb)) => assert!((ta - tb).abs() < 1e-5, "{c:?} {d:?}: {ta} vs {tb}"),
                _ => assert_eq!(a.is_some(), b.is_some(), "{c:?} {d:?}"),
            }
        }
    }

    /// The fast caster lands where plain fine stepping does, on heaps, pits and bare ground.
    #[test]
    fn caster_agrees_with_fine_stepping_on_a_site() {
        let (scene, _) = crate::sequence::site_at(3.0);
        agree(&scene, [0.0, 0.0, 1.6], 2.0, 300);
    }

    /// ... and on a yard: rough piles, a container's steep walls, swelling and sloped ground.
    #[test]
    fn caster_agrees_with_fine_stepping_on_field_yards() {
        for name in ["field-container-12m", "field-swell-720p"] {
            let p = crate::synth::preset(name, 1).unwrap();
            let mut scene = p.scene.clone();
            scene.ground_slope = [0.03, -0.02];
            agree(&scene, [0.0, 0.0, scene.camera_height_m], 8.0, 60);
        }
    }

    /// A container's closed-form volume is its quadrature; a rough pile's quadrature has converged.
    #[test]
    fn block_and_rough_volumes_are_exact() {
        let block = Shape::Block { half_x_m: 3.0, half_y_m: 1.2, height_m: 2.6, edge_m: 0.05 };
        let q = block.quadrature_m3(2000);
        assert!((block.volume_m3() - q).abs() / q < 1e-4, "{} vs {q}", block.volume_m3());
        let rough = Shape::Rough {
            base: Box::new(Shape::Cone { radius_m: 4.0, height_m: 2.0 }),
            amplitude_m: 0.25,
            wavelength_m: 2.0,
            phase: 0.7,
        };
        let (v, fine) = (rough.volume_m3(), rough.quadrature_m3(1600));
        assert!((v - fine).abs() / fine < 1e-5, "{v} vs {fine}");
        // The bumps change the volume, but never more than their amplitude over the footprint.
        let smooth = Shape::Cone { radius_m: 4.0, height_m: 2.0 }.volume_m3();
        assert!((v - smooth).abs() < 0.25 * PI * 16.0 && v != smooth);
    }
}
