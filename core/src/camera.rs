//! Pinhole camera intrinsics: validated once, then back-projection and projection cannot fail.

/// Largest image side accepted, so pixel counts and indices fit comfortably in `u32`/`usize` everywhere.
pub const MAX_SIDE_PX: u32 = 16_384;

/// Why a set of intrinsics was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum CameraError {
    /// Width or height is zero or above [`MAX_SIDE_PX`].
    BadSize,
    /// A focal length is not finite, not positive, or absurdly large.
    BadFocal,
    /// The principal point is not finite or lies far outside the image.
    BadPrincipalPoint,
}

impl core::fmt::Display for CameraError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            CameraError::BadSize => "the image size is zero or above 16384 pixels a side",
            CameraError::BadFocal => "a focal length (fx or fy) is not a positive number of pixels",
            CameraError::BadPrincipalPoint => "the principal point (cx, cy) lies far outside the image",
        })
    }
}

impl core::error::Error for CameraError {}

/// Pinhole intrinsics in pixels. Camera frame: x right, y down, z along the optical axis.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Intrinsics {
    width: u32,
    height: u32,
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
}

impl Intrinsics {
    /// Checks sizes, focal lengths (0 < f < 1e6 px) and that the principal point is within one image
    /// size of the image.
    pub fn new(width: u32, height: u32, fx: f32, fy: f32, cx: f32, cy: f32) -> Result<Self, CameraError> {
        if width == 0 || height == 0 || width > MAX_SIDE_PX || height > MAX_SIDE_PX {
            return Err(CameraError::BadSize);
        }
        let focal_ok = |f: f32| f.is_finite() && f > 0.5 && f < 1.0e6;
        if !focal_ok(fx) || !focal_ok(fy) {
            return Err(CameraError::BadFocal);
        }
        let (w, h) = (width as f32, height as f32);
        if !cx.is_finite() || !cy.is_finite() || cx < -w || cx > 2.0 * w || cy < -h || cy > 2.0 * h {
            return Err(CameraError::BadPrincipalPoint);
        }
        Ok(Self { width, height, fx, fy, cx, cy })
    }

    /// Image width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }
    /// Image height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }
    /// Focal length along x, pixels.
    pub fn fx(&self) -> f32 {
        self.fx
    }
    /// Focal length along y, pixels.
    pub fn fy(&self) -> f32 {
        self.fy
    }
    /// Principal point x, pixels.
    pub fn cx(&self) -> f32 {
        self.cx
    }
    /// Principal point y, pixels.
    pub fn cy(&self) -> f32 {
        self.cy
    }
    /// Mean focal length, the `f` of the stereo noise model.
    pub fn focal_px(&self) -> f32 {
        0.5 * (self.fx + self.fy)
    }

    /// Direction of the ray through pixel centre (u, v), scaled so its z component is 1:
    /// a point at Z-depth `z` is `z * ray(u, v)`.
    pub fn ray(&self, u: f32, v: f32) -> [f32; 3] {
        [(u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0]
    }

    /// Back-projects pixel (u, v) at Z-depth `z_m` into the camera frame.
    pub fn back_project(&self, u: f32, v: f32, z_m: f32) -> [f32; 3] {
        let r = self.ray(u, v);
        [r[0] * z_m, r[1] * z_m, z_m]
    }

    /// Projects a camera-frame point to pixel coordinates; `None` behind the camera.
    pub fn project(&self, p: [f32; 3]) -> Option<[f32; 2]> {
        if !(p[2] > 1e-6) {
            return None;
        }
        Some([self.fx * p[0] / p[2] + self.cx, self.fy * p[1] / p[2] + self.cy])
    }

    /// Ground sample distance at Z-depth `z_m`: the side of one pixel's footprint, metres.
    pub fn gsd_m(&self, z_m: f32) -> f32 {
        z_m / self.focal_px()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_bad_intrinsics() {
        assert_eq!(Intrinsics::new(0, 10, 1.0, 1.0, 0.0, 0.0), Err(CameraError::BadSize));
        assert_eq!(Intrinsics::new(10, 10, 0.0, 1.0, 5.0, 5.0), Err(CameraError::BadFocal));
        assert_eq!(Intrinsics::new(10, 10, f32::NAN, 1.0, 5.0, 5.0), Err(CameraError::BadFocal));
        assert_eq!(Intrinsics::new(10, 10, 5.0, 5.0, 500.0, 5.0), Err(CameraError::BadPrincipalPoint));
    }

    #[test]
    fn projection_round_trips() {
        let k = Intrinsics::new(640, 480, 500.0, 510.0, 320.0, 240.0).unwrap();
        let p = k.back_project(100.0, 50.0, 2.0);
        let q = k.project(p).unwrap();
        assert!((q[0] - 100.0).abs() < 1e-3 && (q[1] - 50.0).abs() < 1e-3);
        assert!(k.project([0.0, 0.0, -1.0]).is_none());
    }
}
