//! Textured stereo pairs of a synthetic scene as a side-by-side camera captures them (lens distortion,
//! the right eye's small rotation, sensor noise), and exact depth for any pinhole camera, so the
//! capture -> rectification -> SGBM path can be tested against known truth.
//!
//! The surface carries a band-limited value-noise texture fixed to the ground plane position, so both
//! eyes see the same pattern where they see the same point, as on real sand.

use crate::scene::{Rng, Scene};
use talus_stereo::StereoPair;
use talus_stereo::calib::{Lens, StereoCalib};

/// A camera placed in the world: rows are its axes in world coordinates, `centre_m` its position.
#[derive(Clone, Copy)]
pub struct Pose {
    pub rows: [[f64; 3]; 3],
    pub centre_m: [f64; 3],
}

impl Pose {
    /// World direction of a camera-frame vector.
    pub fn world(&self, v: [f64; 3]) -> [f64; 3] {
        let r = self.rows;
        [
            r[0][0] * v[0] + r[1][0] * v[1] + r[2][0] * v[2],
            r[0][1] * v[0] + r[1][1] * v[1] + r[2][1] * v[2],
            r[0][2] * v[0] + r[1][2] * v[1] + r[2][2] * v[2],
        ]
    }

    /// The pose of a camera whose frame is `rot * x` of this one's and whose centre is at `centre`
    /// in this one's frame.
    pub fn child(&self, rot: [[f64; 3]; 3], centre: [f64; 3]) -> Pose {
        let w = self.world(centre);
        Pose {
            rows: [self.world(rot[0]), self.world(rot[1]), self.world(rot[2])],
            centre_m: [self.centre_m[0] + w[0], self.centre_m[1] + w[1], self.centre_m[2] + w[2]],
        }
    }
}

fn transpose(m: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
    [[m[0][0], m[1][0], m[2][0]], [m[0][1], m[1][1], m[2][1]], [m[0][2], m[1][2], m[2][2]]]
}

fn mul(m: [[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

/// The pose of each eye: the left is the scene's camera, the right follows from the calibration.
pub fn eye_poses(scene: &Scene, calib: &StereoCalib) -> (Pose, Pose) {
    let (rows, c) = scene.pose();
    let left = Pose { rows, centre_m: c };
    // x_r = R x_l + T: the right centre is -R^T T in the left frame and its axes are R's rows.
    let rt = transpose(calib.rotation);
    let t = mul(rt, calib.translation_m);
    (left, left.child(calib.rotation, [-t[0], -t[1], -t[2]]))
}

/// Undistorted normalised coordinates of a distorted image point (OpenCV's model, fixed-point
/// iteration as in cv::undistortPoints).
fn undistort(l: &Lens, u: f64, v: f64) -> (f64, f64) {
    let (xd, yd) = ((u - l.cx) / l.fx, (v - l.cy) / l.fy);
    let [k1, k2, p1, p2, k3] = l.dist;
    let (mut x, mut y) = (xd, yd);
    for _ in 0..20 {
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
        let dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
        x = (xd - dx) / radial;
        y = (yd - dy) / radial;
    }
    (x, y)
}

fn hash(ix: i64, iy: i64, octave: u64, seed: u64) -> f64 {
    let mut z = (ix as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (iy as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ octave.wrapping_mul(0x1656_67B1_9E37_79F9)
        ^ seed;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

/// Value noise of cell `cell_m` at a world position, smooth (C1) between lattice points.
fn value_noise(x: f64, y: f64, cell_m: f64, octave: u64, seed: u64) -> f64 {
    let (fx, fy) = (x / cell_m, y / cell_m);
    let (ix, iy) = (fx.floor(), fy.floor());
    let (tx, ty) = (fx - ix, fy - iy);
    let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
    let (ix, iy) = (ix as i64, iy as i64);
    let a = hash(ix, iy, octave, seed);
    let b = hash(ix + 1, iy, octave, seed);
    let c = hash(ix, iy + 1, octave, seed);
    let d = hash(ix + 1, iy + 1, octave, seed);
    let top = a + (b - a) * sx;
    let bottom = c + (d - c) * sx;
    top + (bottom - top) * sy
}

/// Surface brightness at a world position (0..255): three octaves, finest `texture_m`.
pub fn albedo(x: f64, y: f64, texture_m: f64) -> f64 {
    let n = 0.5 * value_noise(x, y, texture_m, 0, 7)
        + 0.3 * value_noise(x, y, 2.7 * texture_m, 1, 7)
        + 0.2 * value_noise(x, y, 7.3 * texture_m, 2, 7);
    30.0 + 200.0 * n
}

/// Runs `f(u, v)` for every pixel, rows split over the cores (each row's result is independent of
/// the split, so the image is too).
pub fn per_pixel<T: Copy + Default + Send>(width: u32, height: u32, f: impl Fn(u32, u32) -> T + Sync) -> Vec<T> {
    let w = width as usize;
    let mut out = vec![T::default(); w * height as usize];
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).min(16);
    let rows_per = (height as usize).div_ceil(threads).max(1);
    std::thread::scope(|sc| {
        for (chunk, rows) in out.chunks_mut(rows_per * w).enumerate() {
            let f = &f;
            sc.spawn(move || {
                for (r, row) in rows.chunks_mut(w).enumerate() {
                    let v = (chunk * rows_per + r) as u32;
                    for (u, px) in row.iter_mut().enumerate() {
                        *px = f(u as u32, v);
                    }
                }
            });
        }
    });
    out
}

/// Renders one eye: each pixel's ray through the distorted lens, the texture where it meets the
/// surface, plus Gaussian sensor noise (`noise_grey` levels, own stream per eye and frame).
fn render_eye(
    scene: &Scene,
    pose: &Pose,
    lens: &Lens,
    calib: &StereoCalib,
    texture_m: f64,
    noise: (f64, u64),
) -> Vec<u8> {
    let caster = scene.caster();
    per_pixel(calib.width, calib.height, |u, v| {
        let (x, y) = undistort(lens, f64::from(u), f64::from(v));
        let dir = pose.world([x, y, 1.0]);
        let g = match caster.cast(pose.centre_m, dir) {
            Some((t, _)) if t <= scene.max_range_m => {
                albedo(pose.centre_m[0] + t * dir[0], pose.centre_m[1] + t * dir[1], texture_m)
            }
            _ => 0.0,
        };
        let mut rng = Rng::new(noise.1 ^ (u64::from(v) << 32 | u64::from(u)).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        (g + noise.0 * rng.gauss()).round().clamp(0.0, 255.0) as u8
    })
}

/// Renders both eyes of `calib`'s rig, the left eye at the scene's camera pose. `texture_m` is the
/// finest texture scale on the ground (a few pixels' footprint suits SGBM); `seed` picks the sensor
/// noise, so frames of a hover differ as real ones do.
pub fn render_pair(scene: &Scene, calib: &StereoCalib, texture_m: f64, noise_grey: f64, seed: u64) -> StereoPair {
    let (left_pose, right_pose) = eye_poses(scene, calib);
    let left = render_eye(scene, &left_pose, &calib.left, calib, texture_m, (noise_grey, seed.wrapping_mul(2)));
    let right = render_eye(scene, &right_pose, &calib.right, calib, texture_m, (noise_grey, seed.wrapping_mul(2) | 1));
    StereoPair { width: calib.width, height: calib.height, left, right }
}

/// Exact Z-depth (metres, 0 = nothing within range) seen by an undistorted pinhole camera at `pose`.
pub fn true_depth(scene: &Scene, pose: &Pose, k: [f64; 4], width: u32, height: u32) -> Vec<f32> {
    let [fx, fy, cx, cy] = k;
    let caster = scene.caster();
    per_pixel(width, height, |u, v| {
        let dir = pose.world([(f64::from(u) - cx) / fx, (f64::from(v) - cy) / fy, 1.0]);
        match caster.cast(pose.centre_m, dir) {
            Some((t, _)) if t <= scene.max_range_m => t as f32,
            _ => 0.0,
        }
    })
}

/// A ZED Mini-like rig: 63 mm baseline, lenses with the barrel distortion and principal-point offsets
/// such cameras have, and a right eye turned by a few milliradians. At `hd720` the left lens is
/// fx = 700 px; the ZED file written for it holds every resolution, scaled.
pub struct SyntheticRig {
    pub serial: u32,
    pub hd720_left: Lens,
    pub hd720_right: Lens,
    pub baseline_mm: f64,
    /// Rodrigues vector (RX, CV, RZ) of the right eye, radians.
    pub rx_cv_rz: [f64; 3],
}

impl Default for SyntheticRig {
    fn default() -> Self {
        Self {
            serial: 10_027_281,
            hd720_left: Lens { fx: 700.12, fy: 700.12, cx: 651.37, cy: 356.81, dist: [-0.1741, 0.0272, 0.0, 0.0, 0.0] },
            hd720_right: Lens {
                fx: 699.45,
                fy: 699.45,
                cx: 633.92,
                cy: 364.20,
                dist: [-0.1722, 0.0265, 0.0, 0.0, 0.0],
            },
            baseline_mm: 63.02,
            rx_cv_rz: [0.0021, 0.0047, -0.0009],
        }
    }
}

impl SyntheticRig {
    /// The rig's factory file, `SN<serial>.conf`.
    pub fn conf_text(&self) -> String {
        talus_stereo::calib::zed_conf_text(
            self.serial,
            self.hd720_left,
            self.hd720_right,
            self.baseline_mm,
            self.rx_cv_rz,
        )
    }

    /// The calibration at one resolution, as a reader of `conf_text` gets it.
    pub fn calib(&self, res: talus_stereo::calib::Resolution) -> anyhow::Result<StereoCalib> {
        talus_stereo::calib::parse_zed_conf(&self.conf_text(), res).map_err(anyhow::Error::msg)
    }
}
