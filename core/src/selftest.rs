//! Known-answer test: an analytic cone scene (a heap, or the same cone dug in as a pit with its floor
//! unseen) rendered in integers and measured end to end.
//!
//! The same code runs on the host and on a Cortex-M (`cargo xtask qemu`); equal [`Digest`]s prove the
//! fixed-point path is bit-identical across targets. The benchmark renders a large version of it.

use crate::base::BaseSurface;
use crate::camera::Intrinsics;
use crate::frame::{DepthFrame, FrameError, Mask, Observation};
use crate::grid::Cell;
use crate::infill::Repose;
use crate::math;
use crate::measure::{HeapMeasurement, MeasureConfig, MeasureError, measure_heap};

/// A cone on level ground under a nadir camera, with deterministic pseudo-noise and a hole.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ConeScene {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length, pixels (principal point at the image centre).
    pub focal_px: f32,
    /// Camera height above the ground, m.
    pub camera_height_m: f32,
    /// Cone base radius, m.
    pub radius_m: f32,
    /// Cone height, m.
    pub height_m: f32,
    /// Peak-to-peak uniform depth noise, m.
    pub noise_m: f32,
    /// Radius of a no-depth hole on the cone's flank (pit: at its floor), pixels (0 = none).
    pub hole_px: u32,
    /// The cone is dug into the ground (a pit) instead of standing on it.
    pub pit: bool,
    /// The surface the volume stands on (the ring's and the triangulated base's arithmetic are
    /// compared across targets too).
    pub base: BaseSurface,
}

/// Depth units per metre of the rendered frames (0.1 mm).
pub const UNITS_PER_M: f32 = 10_000.0;

impl ConeScene {
    /// The vector `cargo xtask qemu` runs: 96 x 72 pixels, small enough for a microcontroller's RAM.
    pub const REFERENCE: ConeScene = ConeScene {
        width: 96,
        height: 72,
        focal_px: 70.0,
        camera_height_m: 1.0,
        radius_m: 0.30,
        height_m: 0.20,
        noise_m: 0.003,
        hole_px: 3,
        pit: false,
        base: BaseSurface::Plane,
    };

    /// [`ConeScene::REFERENCE`] dug in: a pit whose floor has no depth (standing water).
    pub const REFERENCE_PIT: ConeScene = ConeScene { pit: true, hole_px: 6, ..ConeScene::REFERENCE };

    /// [`ConeScene::REFERENCE`] measured from the quadratic ring base.
    pub const REFERENCE_RING: ConeScene = ConeScene { base: BaseSurface::Ring, ..ConeScene::REFERENCE };

    /// [`ConeScene::REFERENCE`] measured from the triangulated base.
    pub const REFERENCE_TIN: ConeScene = ConeScene { base: BaseSurface::Triangulated, ..ConeScene::REFERENCE };

    /// Every known-answer vector, in the order their DIGEST lines are printed on every target.
    pub const VECTORS: [ConeScene; 4] =
        [ConeScene::REFERENCE, ConeScene::REFERENCE_PIT, ConeScene::REFERENCE_RING, ConeScene::REFERENCE_TIN];

    /// The benchmark frame: 1280 x 720, ZED Mini focal length, the cone covering about a quarter of it.
    pub const BENCH_720P: ConeScene = ConeScene {
        width: 1280,
        height: 720,
        focal_px: 700.0,
        camera_height_m: 1.0,
        radius_m: 0.385,
        height_m: 0.26,
        noise_m: 0.004,
        hole_px: 12,
        pit: false,
        base: BaseSurface::Plane,
    };

    /// Pixels in one frame.
    pub fn pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Exact volume of the cone, m^3.
    pub fn true_volume_m3(&self) -> f64 {
        let r = f64::from(self.radius_m);
        core::f64::consts::PI * r * r * f64::from(self.height_m) / 3.0
    }

    /// The camera.
    pub fn camera(&self) -> Result<Intrinsics, crate::camera::CameraError> {
        Intrinsics::new(
            self.width,
            self.height,
            self.focal_px,
            self.focal_px,
            0.5 * (self.width as f32 - 1.0),
            0.5 * (self.height as f32 - 1.0),
        )
    }

    /// Renders depth (at [`UNITS_PER_M`]) and the heap's mask (id 1) into the caller's buffers.
    pub fn render(&self, depth: &mut [u16], mask: &mut [u8]) -> Result<(), FrameError> {
        let n = self.pixels();
        let (Some(depth), Some(mask)) = (depth.get_mut(..n), mask.get_mut(..n)) else {
            return Err(FrameError::LengthMismatch { expected: n as u32, found: depth.len().min(mask.len()) as u32 });
        };
        let k = self.camera().map_err(|_| FrameError::BadSize)?;
        let (hc, r, h) = (self.camera_height_m, self.radius_m, self.height_m);
        let slope = h / r;
        // The hole sits on the flank, half way out along +x (a pit's: on its floor).
        let hole_u = if self.pit { k.cx() } else { k.cx() + 0.5 * r / hc * self.focal_px };
        let hole_v = k.cy();
        let mut seed = 0x1234_5678u32;
        for v in 0..self.height {
            for u in 0..self.width {
                let i = (v * self.width + u) as usize;
                let ray = k.ray(u as f32, v as f32);
                let rho = math::sqrt_f32(ray[0] * ray[0] + ray[1] * ray[1]);
                let on_cone = rho * hc < r;
                let z = match (on_cone, self.pit) {
                    (false, _) => hc,
                    (true, false) => (hc - h) / (1.0 - slope * rho),
                    (true, true) => (hc + h) / (1.0 + slope * rho),
                };
                seed ^= seed << 13;
                seed ^= seed >> 17;
                seed ^= seed << 5;
                let unit = (seed >> 8) as f32 / (1u32 << 24) as f32 - 0.5;
                let zq = math::round_i32((z + unit * self.noise_m) * UNITS_PER_M).clamp(1, 65_535) as u16;
                let du = u as f32 - hole_u;
                let dv = v as f32 - hole_v;
                let in_hole = self.hole_px > 0 && du * du + dv * dv <= (self.hole_px * self.hole_px) as f32;
                if let (Some(d), Some(m)) = (depth.get_mut(i), mask.get_mut(i)) {
                    *d = if in_hole && on_cone { 0 } else { zq };
                    *m = u8::from(on_cone);
                }
            }
        }
        Ok(())
    }
}

/// Every bit of a measurement that must agree across targets.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Digest {
    /// Fixed-point sum of cell heights, micrometres.
    pub height_sum_um: i64,
    /// Cell side, micrometres.
    pub cell_um: u32,
    /// Measured cells.
    pub cells_measured: u32,
    /// Infilled cells.
    pub cells_infilled: u32,
    /// `volume_m3.to_bits()`.
    pub volume_bits: u64,
    /// `sigma_m3.to_bits()`.
    pub sigma_bits: u64,
    /// The ground plane's normal and distance, `to_bits()`.
    pub plane_bits: [u32; 4],
    /// The base used.
    pub base: BaseSurface,
    /// The base's residual, `to_bits()`.
    pub base_rms_bits: u32,
}

impl From<&HeapMeasurement> for Digest {
    fn from(m: &HeapMeasurement) -> Self {
        let n = m.ground.plane.normal();
        Digest {
            height_sum_um: m.height_sum_um,
            cell_um: m.cell_um,
            cells_measured: m.cells_measured,
            cells_infilled: m.cells_infilled,
            volume_bits: m.volume_m3.to_bits(),
            sigma_bits: m.sigma_m3.to_bits(),
            plane_bits: [n[0].to_bits(), n[1].to_bits(), n[2].to_bits(), m.ground.plane.distance_m().to_bits()],
            base: m.base.surface,
            base_rms_bits: m.base.rms_m.to_bits(),
        }
    }
}

/// One line, identical on every target: what `cargo xtask qemu` compares.
impl core::fmt::Display for Digest {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let p = self.plane_bits;
        write!(
            f,
            "DIGEST sum_um={} cell_um={} measured={} infilled={} volume={:016x} sigma={:016x} plane={:08x},{:08x},{:08x},{:08x} base={}:{:08x}",
            self.height_sum_um,
            self.cell_um,
            self.cells_measured,
            self.cells_infilled,
            self.volume_bits,
            self.sigma_bits,
            p[0],
            p[1],
            p[2],
            p[3],
            self.base.name(),
            self.base_rms_bits
        )
    }
}

/// Why the self-test could not run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum SelftestError {
    /// Buffers or scene rejected.
    Frame(FrameError),
    /// Measurement failed.
    Measure(MeasureError),
}

/// The configuration the self-test uses: mimicked repose, and a noise model that describes the scene's
/// noise (uniform, 0.9 mm rms at 1 m, i.e. 0.004 px of disparity here), so the stereo debias matches it.
pub fn config() -> MeasureConfig {
    let mut cfg = MeasureConfig { repose: Repose::Mimic { fallback_deg: 34.0 }, ..MeasureConfig::default() };
    cfg.noise.sigma_disparity_px = 0.004;
    cfg
}

/// Renders `scene` into the buffers and measures it.
pub fn run(
    scene: &ConeScene,
    depth: &mut [u16],
    mask: &mut [u8],
    cells: &mut [Cell],
) -> Result<HeapMeasurement, SelftestError> {
    scene.render(depth, mask).map_err(SelftestError::Frame)?;
    let n = scene.pixels();
    let k = scene.camera().map_err(|_| SelftestError::Frame(FrameError::BadSize))?;
    let d = DepthFrame::from_u16(scene.width, scene.height, depth.get(..n).unwrap_or(&[]), UNITS_PER_M)
        .map_err(SelftestError::Frame)?;
    let m = Mask::from_u8(scene.width, scene.height, mask.get(..n).unwrap_or(&[])).map_err(SelftestError::Frame)?;
    let obs = Observation::new(k, d, m).map_err(SelftestError::Frame)?;
    let mut cfg = config();
    if scene.pit {
        cfg.grid.kind = crate::grid::ObjectKind::Pit;
    }
    cfg.base = scene.base;
    measure_heap(&obs, 1, &cfg, cells).map_err(SelftestError::Measure)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_cone_is_measured_closely() {
        let s = ConeScene::REFERENCE;
        let mut depth = [0u16; 96 * 72];
        let mut mask = [0u8; 96 * 72];
        let mut cells = [Cell::default(); 4096];
        let m = run(&s, &mut depth, &mut mask, &mut cells).unwrap();
        let err = (m.volume_m3 - s.true_volume_m3()) / s.true_volume_m3();
        // 14 mm pixels on a 0.3 m cone: a coarse check; the accuracy tests use real resolutions.
        assert!(err.abs() < 0.03, "error {err}, {m:?}");
        assert!(m.cells_infilled > 0 && m.hole_pixels > 0);
        let again = run(&s, &mut depth, &mut mask, &mut cells).unwrap();
        assert_eq!(Digest::from(&m), Digest::from(&again));
        let pit = run(&ConeScene::REFERENCE_PIT, &mut depth, &mut mask, &mut cells).unwrap();
        let err = (pit.volume_m3 - s.true_volume_m3()) / s.true_volume_m3();
        // The unseen floor is filled level with its rim; the cone's tip below it (2 % of the volume
        // here) is not seen, so a pit with a holed apex reads low by that much on top of the coarse grid.
        assert!(err < 0.0 && err > -0.07 && pit.cells_infilled > 0, "pit error {err}, {pit:?}");
        // The ring and triangulated vectors really stand on their bases (the band around the cone is
        // in view), and measure the cone as closely as the plane.
        for (scene, base) in
            [(ConeScene::REFERENCE_RING, BaseSurface::Ring), (ConeScene::REFERENCE_TIN, BaseSurface::Triangulated)]
        {
            let b = run(&scene, &mut depth, &mut mask, &mut cells).unwrap();
            assert_eq!(b.base.surface, base, "{b:?}");
            let err = (b.volume_m3 - s.true_volume_m3()) / s.true_volume_m3();
            assert!(err.abs() < 0.03 && b.base.ring_cells > 0, "{base:?}: error {err}, {b:?}");
            assert_ne!(b.height_sum_um, m.height_sum_um, "{base:?} is not the plane's arithmetic");
        }
    }
}
