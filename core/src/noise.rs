//! Stereo depth noise model: sigma_z = z^2 * sigma_d / (f * B), with f taken from the camera.

/// Parameters of a stereo camera's depth noise.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct StereoNoise {
    /// Disparity noise, pixels (0.1 on good texture to 0.5 on flat sand in low light).
    pub sigma_disparity_px: f32,
    /// Stereo baseline, metres.
    pub baseline_m: f32,
    /// How many neighbouring pixels share one independent noise sample (1 = independent pixels;
    /// block-matching stereo correlates neighbours over its window).
    pub correlated_px: f32,
}

impl StereoNoise {
    /// ZED Mini (63 mm baseline) on sand: 0.2 px disparity noise.
    pub const ZED_MINI: StereoNoise = StereoNoise { sigma_disparity_px: 0.2, baseline_m: 0.063, correlated_px: 1.0 };

    /// Standard deviation of inverse depth (1/m): constant over the image for a stereo camera.
    pub fn sigma_inv_depth(&self, focal_px: f32) -> f32 {
        let fb = focal_px * self.baseline_m;
        if fb > 0.0 { self.sigma_disparity_px / fb } else { 0.0 }
    }

    /// Standard deviation of a depth sample at `z_m`, metres.
    pub fn sigma_z_m(&self, z_m: f32, focal_px: f32) -> f32 {
        z_m * z_m * self.sigma_inv_depth(focal_px)
    }

    /// True when the parameters describe a usable model.
    pub fn is_valid(&self) -> bool {
        self.sigma_disparity_px.is_finite()
            && self.sigma_disparity_px >= 0.0
            && self.baseline_m.is_finite()
            && self.baseline_m > 0.0
            && self.correlated_px.is_finite()
            && self.correlated_px >= 1.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zed_mini_at_one_metre() {
        // VOLUME.md: at 720p sigma_z[mm] ~ 22.7 * sigma_d * z^2.
        let s = StereoNoise::ZED_MINI.sigma_z_m(1.0, 700.0);
        assert!((s * 1000.0 - 22.7 * 0.2).abs() < 0.1, "{s}");
    }
}
