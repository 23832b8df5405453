//! The camera file of a dataset: Open3D's `PinholeCameraIntrinsic` JSON, with Talus's stereo-noise
//! extension, and the noise model it implies.

use serde::{Deserialize, Serialize};
use talus_core::{Intrinsics, StereoNoise};

/// Open3D `PinholeCameraIntrinsic` JSON.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CameraJson {
    pub width: u32,
    pub height: u32,
    /// Column-major 3x3: [fx, 0, 0, 0, fy, 0, cx, cy, 1].
    pub intrinsic_matrix: [f64; 9],
    /// Depth units per metre (1000 = millimetres).
    #[serde(default = "default_scale")]
    pub depth_scale: f64,
    /// Talus extension: the stereo baseline, metres (sets the noise model's B).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stereo_baseline_m: Option<f64>,
    /// Talus extension: the disparity noise, pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sigma_disparity_px: Option<f64>,
}
fn default_scale() -> f64 {
    1000.0
}

impl CameraJson {
    /// A pinhole camera of `width` x `height` pixels (focal lengths and principal point in pixels),
    /// with depth in `depth_scale` units per metre and, for a stereo camera, its noise.
    #[allow(clippy::too_many_arguments)]
    pub fn pinhole(
        width: u32,
        height: u32,
        [fx, fy, cx, cy]: [f64; 4],
        depth_scale: f64,
        stereo: Option<StereoSpec>,
    ) -> Self {
        CameraJson {
            width,
            height,
            intrinsic_matrix: [fx, 0.0, 0.0, 0.0, fy, 0.0, cx, cy, 1.0],
            depth_scale,
            stereo_baseline_m: stereo.map(|n| n.baseline_m),
            sigma_disparity_px: stereo.map(|n| n.sigma_disparity_px),
        }
    }

    /// The stereo noise model this camera declares; where it declares none, a ZED Mini's baseline
    /// (0.063 m) and 0.2 px of disparity noise.
    pub fn noise(&self) -> StereoNoise {
        StereoNoise {
            sigma_disparity_px: self.sigma_disparity_px.unwrap_or(0.2) as f32,
            baseline_m: self.stereo_baseline_m.unwrap_or(0.063) as f32,
            correlated_px: 1.0,
        }
    }

    /// The validated pinhole intrinsics.
    pub fn intrinsics(&self) -> std::result::Result<Intrinsics, talus_core::CameraError> {
        let m = self.intrinsic_matrix;
        Intrinsics::new(self.width, self.height, m[0] as f32, m[4] as f32, m[6] as f32, m[7] as f32)
    }
}

/// What a stereo camera's depth noise depends on: its baseline and its disparity noise.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StereoSpec {
    pub sigma_disparity_px: f64,
    pub baseline_m: f64,
}
