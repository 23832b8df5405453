//! Ground reference: the base plane each heap stands on, found in the same frame.
//!
//! Why inverse depth: for any plane, 1/z is linear in pixel coordinates (1/z = a u + b v + c), and a
//! stereo camera's noise is constant in 1/z (it is disparity noise). So a least-squares fit of 1/z
//! over ground pixels is the best linear unbiased estimate, needs no iteration, and absorbs camera tilt
//! and a sloped base alike. RANSAC (deterministic seed) first rejects heap toes, people and clutter.
//! When too little ground is visible, a camera height (rangefinder or configured) or a given plane is
//! used instead, and the result says so.

use crate::camera::Intrinsics;
use crate::frame::{Observation, PixelRect};
use crate::math;
use crate::noise::StereoNoise;

/// A plane in the camera frame: points p with `normal . p = distance_m`; `normal` is a unit vector
/// pointing from the camera towards the ground, so a point's height above the plane is
/// `distance_m - normal . p`.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Plane {
    normal: [f32; 3],
    distance_m: f32,
}

impl Plane {
    /// Level ground 1 m straight below the camera.
    pub const NADIR_1M: Plane = Plane { normal: [0.0, 0.0, 1.0], distance_m: 1.0 };

    /// A plane from any non-zero normal pointing away from the camera and the camera's distance to it.
    pub fn new(normal: [f32; 3], distance_m: f32) -> Option<Self> {
        let len = math::sqrt_f32(normal[0] * normal[0] + normal[1] * normal[1] + normal[2] * normal[2]);
        if !(len > 1e-9) || !len.is_finite() || !distance_m.is_finite() || !(distance_m > 0.0) {
            return None;
        }
        Some(Self { normal: [normal[0] / len, normal[1] / len, normal[2] / len], distance_m })
    }

    /// Level ground `height_m` below the camera. The down direction in the camera frame is
    /// `(tan(tilt_y), tan(tilt_x), 1)` normalised: `tilt_x_deg` leans it towards the image bottom (+y),
    /// `tilt_y_deg` towards the image right (+x); both 0 for a camera looking straight down.
    pub fn from_camera_height(height_m: f32, tilt_x_deg: f32, tilt_y_deg: f32) -> Option<Self> {
        let tx = math::tan_deg(f64::from(tilt_x_deg))?;
        let ty = math::tan_deg(f64::from(tilt_y_deg))?;
        Self::new([ty as f32, tx as f32, 1.0], height_m)
    }

    /// Unit normal, camera towards ground.
    pub fn normal(&self) -> [f32; 3] {
        self.normal
    }
    /// Perpendicular distance from the camera to the plane, metres.
    pub fn distance_m(&self) -> f32 {
        self.distance_m
    }
    /// Height of camera-frame point `p` above the plane (negative below), metres.
    #[inline]
    pub fn height_m(&self, p: [f32; 3]) -> f32 {
        self.distance_m - (self.normal[0] * p[0] + self.normal[1] * p[1] + self.normal[2] * p[2])
    }
    /// Tilt of the camera's optical axis from the plane normal, degrees.
    pub fn tilt_deg(&self) -> f32 {
        let c = f64::from(self.normal[2]);
        let s = math::sqrt_f64((1.0 - c * c).max(0.0));
        math::atan_deg(s / c.max(1e-12)) as f32
    }
    /// Two orthonormal in-plane axes: `e1` follows the camera's x axis, `e2 = normal x e1`.
    pub fn axes(&self) -> ([f32; 3], [f32; 3]) {
        let n = self.normal;
        // Camera x projected into the plane; if x is (nearly) the normal, use camera y instead.
        let pick = if n[0].abs() < 0.9 { [1.0, 0.0, 0.0] } else { [0.0, 1.0, 0.0] };
        let d = pick[0] * n[0] + pick[1] * n[1] + pick[2] * n[2];
        let e = [pick[0] - d * n[0], pick[1] - d * n[1], pick[2] - d * n[2]];
        let l = math::sqrt_f32(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]).max(1e-12);
        let e1 = [e[0] / l, e[1] / l, e[2] / l];
        let e2 = [n[1] * e1[2] - n[2] * e1[1], n[2] * e1[0] - n[0] * e1[2], n[0] * e1[1] - n[1] * e1[0]];
        (e1, e2)
    }
    /// Where the ray through pixel (u, v) meets the plane, or `None` if it never does.
    pub fn intersect(&self, camera: &Intrinsics, u: f32, v: f32) -> Option<[f32; 3]> {
        let r = camera.ray(u, v);
        let nr = self.normal[0] * r[0] + self.normal[1] * r[1] + self.normal[2] * r[2];
        if !(nr > 1e-6) {
            return None;
        }
        let z = self.distance_m / nr;
        Some([r[0] * z, r[1] * z, z])
    }
}

/// Where the base plane came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum GroundMode {
    /// Fitted to ground pixels in this frame.
    Fitted,
    /// From a camera height (rangefinder or configuration) and attitude: ground was not visible.
    CameraHeight,
    /// Supplied by the caller.
    Given,
}

impl GroundMode {
    /// Short name for reports.
    pub fn name(self) -> &'static str {
        match self {
            GroundMode::Fitted => "fitted",
            GroundMode::CameraHeight => "camera-height",
            GroundMode::Given => "given",
        }
    }
}

/// What the caller asks for.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum GroundSpec {
    /// Fit the ground in the frame; fail when too little is visible.
    Fit,
    /// Fit the ground; when too little is visible use this camera-height plane instead.
    FitElse {
        /// The fallback plane (e.g. [`Plane::from_camera_height`]).
        plane: Plane,
        /// Its 1-sigma height uncertainty, metres.
        sigma_m: f32,
    },
    /// Use this camera-height plane, do not fit.
    CameraHeight {
        /// The plane.
        plane: Plane,
        /// Its 1-sigma height uncertainty, metres.
        sigma_m: f32,
    },
    /// Use this plane, do not fit.
    Given {
        /// The plane.
        plane: Plane,
        /// Its 1-sigma height uncertainty, metres.
        sigma_m: f32,
    },
}

/// Tuning of the in-frame fit.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct FitConfig {
    /// RANSAC hypotheses (32 leave a 1e-8 chance of missing the plane when 3 in 4 pixels are ground).
    pub iterations: u16,
    /// Smallest inlier threshold, metres (ground roughness); the noise model may raise it.
    pub min_inlier_m: f32,
    /// Inliers needed for a fit to count.
    pub min_points: u32,
    /// The search window around a heap grows its bounding box by this fraction on every side.
    pub window_grow: f32,
    /// At most this many pixels enter the least-squares refit (evenly strided).
    pub max_points: u32,
}

impl Default for FitConfig {
    fn default() -> Self {
        Self { iterations: 32, min_inlier_m: 0.006, min_points: 200, window_grow: 0.6, max_points: 12_000 }
    }
}

/// Why no ground could be found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum GroundError {
    /// Fewer ground pixels than [`FitConfig::min_points`] agreed on a plane.
    TooFewGroundPixels {
        /// How many did.
        found: u32,
    },
    /// The ground pixels lie on a line or the plane passes behind the camera.
    Degenerate,
}

impl core::fmt::Display for GroundError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            GroundError::TooFewGroundPixels { found } => {
                write!(f, "too little ground in view to fit a plane ({found} ground pixels agreed)")
            }
            GroundError::Degenerate => f.write_str("the ground pixels do not span a plane in front of the camera"),
        }
    }
}

impl core::error::Error for GroundError {}

/// The base plane with how it was obtained and how well it fits.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub struct GroundFit {
    /// The plane.
    pub plane: Plane,
    /// Where it came from.
    pub mode: GroundMode,
    /// Pixels that agreed with the plane (0 unless fitted).
    pub inliers: u32,
    /// Pixels considered (0 unless fitted).
    pub candidates: u32,
    /// RMS distance of inliers from the plane at the reference depth, metres.
    pub rms_m: f32,
    /// Covariance of the inverse-depth model (a, b, c) in centred pixels: xx, xy, xc, yy, yc, cc.
    cov: [f64; 6],
    /// Centre of the fitted pixels.
    centre_px: [f32; 2],
    /// Fallback and given planes: their stated 1-sigma height uncertainty.
    sigma_fixed_m: f32,
}

impl GroundFit {
    /// A plane supplied from outside with its 1-sigma height uncertainty.
    pub fn fixed(plane: Plane, mode: GroundMode, sigma_m: f32) -> Self {
        let sigma_fixed_m = if sigma_m.is_finite() && sigma_m >= 0.0 { sigma_m } else { 0.0 };
        Self { plane, mode, inliers: 0, candidates: 0, rms_m: 0.0, cov: [0.0; 6], centre_px: [0.0; 2], sigma_fixed_m }
    }

    /// 1-sigma uncertainty of the plane's height under pixel (u, v), metres.
    pub fn sigma_height_at(&self, camera: &Intrinsics, u: f32, v: f32) -> f32 {
        if self.mode != GroundMode::Fitted {
            return self.sigma_fixed_m;
        }
        let x = [f64::from(u - self.centre_px[0]), f64::from(v - self.centre_px[1]), 1.0];
        let c = &self.cov;
        let var = x[0] * x[0] * c[0]
            + 2.0 * x[0] * x[1] * c[1]
            + 2.0 * x[0] * x[2] * c[2]
            + x[1] * x[1] * c[3]
            + 2.0 * x[1] * x[2] * c[4]
            + x[2] * x[2] * c[5];
        let Some(p) = self.plane.intersect(camera, u, v) else { return self.sigma_fixed_m };
        let z = f64::from(p[2]);
        // d(1/z) -> dz = z^2 d(1/z); along the ray a depth error dz moves the height by (D / z) dz.
        let sigma_z = z * z * math::sqrt_f64(var.max(0.0));
        (sigma_z * f64::from(self.plane.distance_m()) / z.max(1e-9)) as f32
    }
}

/// Deterministic xorshift: the same frame always gives the same plane.
struct Rng(u32);
impl Rng {
    fn next(&mut self) -> u32 {
        let mut x = self.0;
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        self.0 = x;
        x
    }
    fn below(&mut self, n: u32) -> u32 {
        if n == 0 { 0 } else { self.next() % n }
    }
}

/// Inverse-depth model 1/z = a (u - u0) + b (v - v0) + c.
#[derive(Clone, Copy)]
struct InvModel {
    a: f64,
    b: f64,
    c: f64,
}
impl InvModel {
    fn predict(&self, du: f64, dv: f64) -> f64 {
        self.a * du + self.b * dv + self.c
    }
}

/// Normal equations of the inverse-depth least squares.
#[derive(Default)]
struct Normal {
    m: [f64; 6],
    r: [f64; 3],
    rr: f64,
    n: u32,
}
impl Normal {
    fn add(&mut self, du: f64, dv: f64, w: f64) {
        self.m[0] += du * du;
        self.m[1] += du * dv;
        self.m[2] += du;
        self.m[3] += dv * dv;
        self.m[4] += dv;
        self.m[5] += 1.0;
        self.r[0] += du * w;
        self.r[1] += dv * w;
        self.r[2] += w;
        self.rr += w * w;
        self.n += 1;
    }
    fn matrix(&self) -> Mat3 {
        let m = &self.m;
        Mat3([[m[0], m[1], m[2]], [m[1], m[3], m[4]], [m[2], m[4], m[5]]])
    }
    /// Solves, returning the model, its parameter covariance and the residual standard deviation.
    fn solve(&self) -> Option<(InvModel, Mat3, f64)> {
        if self.n < 3 {
            return None;
        }
        let inv = self.matrix().inverse()?;
        let x = inv.mul_vec(self.r);
        // Residual sum of squares = w.w - x.(A^T w) for the least-squares solution.
        let rss = (self.rr - (x[0] * self.r[0] + x[1] * self.r[1] + x[2] * self.r[2])).max(0.0);
        let dof = f64::from(self.n.saturating_sub(3).max(1));
        let s2 = rss / dof;
        Some((InvModel { a: x[0], b: x[1], c: x[2] }, inv.scale(s2), math::sqrt_f64(s2)))
    }
}

/// A 3x3 matrix, row-major: all the normal equations of a plane need. The inverse is the cofactor
/// formula in the order of operations `nalgebra` used here before (checked bit for bit in the tests),
/// so dropping that dependency moved no result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Mat3(pub(crate) [[f64; 3]; 3]);

impl Mat3 {
    /// The inverse, or `None` for a singular matrix (determinant exactly zero).
    pub(crate) fn inverse(&self) -> Option<Mat3> {
        let [[m11, m12, m13], [m21, m22, m23], [m31, m32, m33]] = self.0;
        let minor_m12_m23 = m22 * m33 - m32 * m23;
        let minor_m11_m23 = m21 * m33 - m31 * m23;
        let minor_m11_m22 = m21 * m32 - m31 * m22;
        let det = m11 * minor_m12_m23 - m12 * minor_m11_m23 + m13 * minor_m11_m22;
        if det == 0.0 {
            return None;
        }
        Some(Mat3([
            [minor_m12_m23 / det, (m13 * m32 - m33 * m12) / det, (m12 * m23 - m22 * m13) / det],
            [-minor_m11_m23 / det, (m11 * m33 - m31 * m13) / det, (m13 * m21 - m23 * m11) / det],
            [minor_m11_m22 / det, (m12 * m31 - m32 * m11) / det, (m11 * m22 - m21 * m12) / det],
        ]))
    }

    /// `self * v`, each row summed left to right.
    pub(crate) fn mul_vec(&self, v: [f64; 3]) -> [f64; 3] {
        let m = &self.0;
        [
            m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
            m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
            m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
        ]
    }

    /// Every element times `k`.
    pub(crate) fn scale(&self, k: f64) -> Mat3 {
        Mat3(self.0.map(|row| row.map(|x| x * k)))
    }
}

/// Fits the ground plane to background pixels (mask id 0) inside `window`.
pub fn fit_window(
    obs: &Observation<'_>,
    window: PixelRect,
    noise: &StereoNoise,
    cfg: &FitConfig,
) -> Result<GroundFit, GroundError> {
    let w = obs.width();
    let win = PixelRect {
        u0: window.u0.min(w),
        v0: window.v0.min(obs.height()),
        u1: window.u1.min(w),
        v1: window.v1.min(obs.height()),
    };
    let (ww, wh) = (win.width(), win.height());
    if ww < 2 || wh < 2 {
        return Err(GroundError::TooFewGroundPixels { found: 0 });
    }
    let u0 = f64::from(win.u0) + 0.5 * f64::from(ww);
    let v0 = f64::from(win.v0) + 0.5 * f64::from(wh);
    let ground_inv = |u: u32, v: u32| -> Option<f64> {
        let i = (v * w + u) as usize;
        if obs.mask().id(i) != 0 {
            return None;
        }
        obs.depth().depth_m(i).map(|z| 1.0 / f64::from(z))
    };
    // Coarse lattice for scoring hypotheses: ~1000 pixels is plenty to rank planes.
    let area = u64::from(ww) * u64::from(wh);
    let coarse = stride_for(area, 1_000);
    let fine = stride_for(area, u64::from(cfg.max_points.max(1)));

    // Reference depth for the threshold: mean over the coarse lattice.
    let (mut zsum, mut zn) = (0.0f64, 0u32);
    lattice(win, coarse, |u, v| {
        if let Some(iz) = ground_inv(u, v) {
            zsum += 1.0 / iz;
            zn += 1;
        }
    });
    if zn < 3 {
        return Err(GroundError::TooFewGroundPixels { found: zn });
    }
    let z_ref = zsum / f64::from(zn);
    let thr_m =
        f64::from(cfg.min_inlier_m).max(3.0 * f64::from(noise.sigma_z_m(z_ref as f32, obs.camera().focal_px())));
    let thr_inv = thr_m / (z_ref * z_ref);

    let mut rng =
        Rng(0x9E37_79B9 ^ win.u0.wrapping_mul(73_856_093) ^ win.v0.wrapping_mul(19_349_663) ^ ww ^ (wh << 16));
    let mut best: Option<(InvModel, u32)> = None;
    for _ in 0..cfg.iterations {
        // Three random ground pixels (a few tries each: the window also holds heap pixels).
        let mut pts = [(0.0f64, 0.0f64, 0.0f64); 3];
        let mut got = 0;
        for _ in 0..64 {
            if got == 3 {
                break;
            }
            let u = win.u0 + rng.below(ww);
            let v = win.v0 + rng.below(wh);
            if let Some(iz) = ground_inv(u, v) {
                if let Some(slot) = pts.get_mut(got) {
                    *slot = (f64::from(u) - u0, f64::from(v) - v0, iz);
                }
                got += 1;
            }
        }
        if got < 3 {
            continue;
        }
        let mut nrm = Normal::default();
        for p in pts {
            nrm.add(p.0, p.1, p.2);
        }
        let Some(inv) = nrm.matrix().inverse() else { continue };
        let x = inv.mul_vec(nrm.r);
        let model = InvModel { a: x[0], b: x[1], c: x[2] };
        let mut score = 0u32;
        lattice(win, coarse, |u, v| {
            if let Some(iz) = ground_inv(u, v)
                && (iz - model.predict(f64::from(u) - u0, f64::from(v) - v0)).abs() < thr_inv
            {
                score += 1;
            }
        });
        if best.is_none_or(|(_, s)| score > s) {
            best = Some((model, score));
        }
    }
    let Some((mut model, _)) = best else { return Err(GroundError::TooFewGroundPixels { found: 0 }) };

    // Least-squares refits on the fine lattice, each on the inliers of the previous model.
    let mut result = None;
    let mut candidates = 0u32;
    for _ in 0..2 {
        let mut nrm = Normal::default();
        candidates = 0;
        lattice(win, fine, |u, v| {
            if let Some(iz) = ground_inv(u, v) {
                candidates += 1;
                let (du, dv) = (f64::from(u) - u0, f64::from(v) - v0);
                if (iz - model.predict(du, dv)).abs() < thr_inv {
                    nrm.add(du, dv, iz);
                }
            }
        });
        if nrm.n < cfg.min_points {
            return Err(GroundError::TooFewGroundPixels { found: nrm.n });
        }
        let Some((m, cov, sd)) = nrm.solve() else { return Err(GroundError::Degenerate) };
        model = m;
        result = Some((m, cov, sd, nrm.n));
    }
    let Some((m, cov, sd, inliers)) = result else { return Err(GroundError::Degenerate) };
    let k = obs.camera();
    let plane = plane_from_model(k, m, u0, v0).ok_or(GroundError::Degenerate)?;
    let rms_m = (sd * z_ref * z_ref) as f32;
    Ok(GroundFit {
        plane,
        mode: GroundMode::Fitted,
        inliers,
        candidates,
        rms_m,
        // The covariance is that of the lattice actually fitted, not of every pixel: honest for correlated noise.
        cov: [cov.0[0][0], cov.0[0][1], cov.0[0][2], cov.0[1][1], cov.0[1][2], cov.0[2][2]],
        centre_px: [u0 as f32, v0 as f32],
        sigma_fixed_m: 0.0,
    })
}

/// 1/z = a (u - u0) + b (v - v0) + c  <=>  w . p = 1 with w = (a fx, b fy, a (cx - u0) + b (cy - v0) + c).
fn plane_from_model(k: &Intrinsics, m: InvModel, u0: f64, v0: f64) -> Option<Plane> {
    let w = [
        m.a * f64::from(k.fx()),
        m.b * f64::from(k.fy()),
        m.a * (f64::from(k.cx()) - u0) + m.b * (f64::from(k.cy()) - v0) + m.c,
    ];
    let len = math::sqrt_f64(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
    if !(len > 1e-12) || !(w[2] > 0.0) {
        return None;
    }
    Plane::new([(w[0] / len) as f32, (w[1] / len) as f32, (w[2] / len) as f32], (1.0 / len) as f32)
}

fn stride_for(area: u64, target: u64) -> u32 {
    let mut s = 1u32;
    while area / (u64::from(s) * u64::from(s)) > target && s < 1024 {
        s += 1;
    }
    s
}

fn lattice(win: PixelRect, stride: u32, mut f: impl FnMut(u32, u32)) {
    let s = stride.max(1) as usize;
    for v in (win.v0..win.v1).step_by(s) {
        for u in (win.u0..win.u1).step_by(s) {
            f(u, v);
        }
    }
}

/// The ground under heap `id` as `spec` asks: a fit in a window around the heap (the whole frame when
/// the window holds too little ground), else the fallback plane.
pub fn fit_for_heap(
    obs: &Observation<'_>,
    id: u16,
    spec: &GroundSpec,
    noise: &StereoNoise,
    cfg: &FitConfig,
) -> Result<GroundFit, GroundError> {
    fit_for_box(obs, obs.mask().bbox(id), spec, noise, cfg)
}

/// [`fit_for_heap`] for a heap whose pixel box is already known (`None`: no pixels, fit the frame).
pub fn fit_for_box(
    obs: &Observation<'_>,
    bbox: Option<PixelRect>,
    spec: &GroundSpec,
    noise: &StereoNoise,
    cfg: &FitConfig,
) -> Result<GroundFit, GroundError> {
    let fit = || -> Result<GroundFit, GroundError> {
        let full = PixelRect { u0: 0, v0: 0, u1: obs.width(), v1: obs.height() };
        let Some(b) = bbox else { return fit_window(obs, full, noise, cfg) };
        let grow = |x: u32| (x as f32 * cfg.window_grow) as u32 + 8;
        let win = b.grown(grow(b.width().max(b.height())), grow(b.width().max(b.height())), obs.width(), obs.height());
        match fit_window(obs, win, noise, cfg) {
            Ok(g) => Ok(g),
            Err(_) if win != full => fit_window(obs, full, noise, cfg),
            Err(e) => Err(e),
        }
    };
    match *spec {
        GroundSpec::Fit => fit(),
        GroundSpec::FitElse { plane, sigma_m } => match fit() {
            Ok(g) => Ok(g),
            Err(e) => {
                warn!("ground not visible ({:?}); using camera height", e);
                Ok(GroundFit::fixed(plane, GroundMode::CameraHeight, sigma_m))
            }
        },
        GroundSpec::CameraHeight { plane, sigma_m } => Ok(GroundFit::fixed(plane, GroundMode::CameraHeight, sigma_m)),
        GroundSpec::Given { plane, sigma_m } => Ok(GroundFit::fixed(plane, GroundMode::Given, sigma_m)),
    }
}

#[cfg(test)]
mod tests {
    /// The hand-written 3x3 inverse and product give nalgebra's bits (its `try_inverse` and
    /// matrix-vector product, which this crate used before), over many random normal matrices.
    #[test]
    fn mat3_matches_nalgebra_bit_for_bit() {
        let mut rng = Rng(7);
        for _ in 0..200_000 {
            let mut n = Normal::default();
            let pts = 3 + rng.below(40);
            for _ in 0..pts {
                let f = |r: &mut Rng| (f64::from(r.below(2_000_001)) - 1e6) * 1e-3;
                let (du, dv, w) = (f(&mut rng), f(&mut rng), f(&mut rng) * 1e-3);
                n.add(du, dv, w);
            }
            let m = n.matrix();
            let na = nalgebra::Matrix3::new(
                m.0[0][0], m.0[0][1], m.0[0][2], m.0[1][0], m.0[1][1], m.0[1][2], m.0[2][0], m.0[2][1], m.0[2][2],
            );
            let (ours, theirs) = (m.inverse(), na.try_inverse());
            assert_eq!(ours.is_some(), theirs.is_some());
            let (Some(a), Some(b)) = (ours, theirs) else { continue };
            for r in 0..3 {
                for c in 0..3 {
                    assert_eq!(a.0[r][c].to_bits(), b[(r, c)].to_bits());
                }
            }
            let x = a.mul_vec(n.r);
            let y = b * nalgebra::Vector3::new(n.r[0], n.r[1], n.r[2]);
            assert_eq!([x[0].to_bits(), x[1].to_bits(), x[2].to_bits()], [y.x.to_bits(), y.y.to_bits(), y.z.to_bits()]);
            let k = 0.37;
            let (sa, sb) = (a.scale(k), b * k);
            assert_eq!(sa.0[1][2].to_bits(), sb[(1, 2)].to_bits());
        }
    }

    use super::*;
    use crate::frame::{DepthFrame, Mask};

    #[test]
    fn fits_a_tilted_plane_exactly() {
        let k = Intrinsics::new(64, 48, 50.0, 50.0, 32.0, 24.0).unwrap();
        let truth = Plane::from_camera_height(1.5, 10.0, -5.0).unwrap();
        let mut z = [0f32; 64 * 48];
        for v in 0..48 {
            for u in 0..64 {
                z[v * 64 + u] = truth.intersect(&k, u as f32, v as f32).unwrap()[2];
            }
        }
        let d = DepthFrame::from_f32_m(64, 48, &z).unwrap();
        let obs = Observation::new(k, d, Mask::empty(64, 48).unwrap()).unwrap();
        let cfg = FitConfig { min_points: 50, ..FitConfig::default() };
        let g = fit_window(&obs, PixelRect { u0: 0, v0: 0, u1: 64, v1: 48 }, &StereoNoise::ZED_MINI, &cfg).unwrap();
        assert_eq!(g.mode, GroundMode::Fitted);
        assert!((g.plane.distance_m() - 1.5).abs() < 1e-4, "{:?}", g.plane);
        let (n, t) = (g.plane.normal(), truth.normal());
        assert!((n[0] - t[0]).abs() + (n[1] - t[1]).abs() + (n[2] - t[2]).abs() < 1e-4);
        assert!(g.sigma_height_at(&k, 32.0, 24.0) < 1e-5);
    }

    #[test]
    fn no_ground_is_an_error_or_the_fallback() {
        let k = Intrinsics::new(8, 8, 10.0, 10.0, 4.0, 4.0).unwrap();
        let z = [1.0f32; 64];
        let m = [1u8; 64];
        let obs =
            Observation::new(k, DepthFrame::from_f32_m(8, 8, &z).unwrap(), Mask::from_u8(8, 8, &m).unwrap()).unwrap();
        let cfg = FitConfig::default();
        assert!(fit_for_heap(&obs, 1, &GroundSpec::Fit, &StereoNoise::ZED_MINI, &cfg).is_err());
        let plane = Plane::from_camera_height(1.2, 0.0, 0.0).unwrap();
        let g =
            fit_for_heap(&obs, 1, &GroundSpec::FitElse { plane, sigma_m: 0.01 }, &StereoNoise::ZED_MINI, &cfg).unwrap();
        assert_eq!(g.mode, GroundMode::CameraHeight);
        assert_eq!(g.sigma_height_at(&k, 1.0, 1.0), 0.01);
    }
}
