//! talus-stereo: side-by-side stereo cameras (a ZED Mini without its SDK, or any UVC camera that
//! streams both eyes in one frame): calibration files, the `--source` spec, sub-pixel refinement, and
//! with the `opencv` feature the live path: capture, rectification, StereoSGBM depth and the camera as
//! a `DepthSource`. (Synthetic pairs of a scene are rendered by talus-sim.)
#![allow(missing_docs)]

pub mod calib;
#[cfg(feature = "opencv")]
pub mod live;
pub mod pair;
pub mod refine;

use anyhow::Result;
use calib::{Resolution, StereoCalib};
pub use pair::StereoPair;
use std::path::{Path, PathBuf};
use talus_data::InputError;

/// Where side-by-side frames come from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SourceSpec {
    /// A V4L2 device, e.g. `uvc:/dev/video0`.
    Uvc(PathBuf),
    /// A recorded side-by-side video file, e.g. `video:flight.avi`.
    Video(PathBuf),
}

impl SourceSpec {
    /// Parses `uvc:/dev/videoN` or `video:<file>`.
    pub fn parse(s: &str) -> Result<Self> {
        if let Some(dev) = s.strip_prefix("uvc:") {
            if dev.is_empty() {
                return Err(InputError("--source uvc: needs a device, e.g. uvc:/dev/video0".into()).into());
            }
            return Ok(SourceSpec::Uvc(dev.into()));
        }
        if let Some(file) = s.strip_prefix("video:") {
            if !Path::new(file).is_file() {
                return Err(InputError(format!("{file}: no such video file (--source video:<file>)")).into());
            }
            return Ok(SourceSpec::Video(file.into()));
        }
        Err(InputError(format!("--source {s:?}: expected uvc:/dev/videoN or video:<side-by-side file>")).into())
    }

    pub fn label(&self) -> String {
        match self {
            SourceSpec::Uvc(p) => format!("uvc:{}", p.display()),
            SourceSpec::Video(p) => format!("video:{}", p.display()),
        }
    }
}

/// Reads a rig calibration: a ZED `SN*.conf` for `res`, or (with the `opencv` feature) an OpenCV
/// stereo calibration YAML/XML (M1 D1 M2 D2 R T and the image size).
pub fn load_calib(path: &Path, res: Resolution) -> Result<StereoCalib> {
    let bad = |what: String| anyhow::Error::from(InputError(format!("{}: {what}", path.display())));
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    match ext.as_str() {
        "conf" | "ini" => {
            let text = std::fs::read_to_string(path).map_err(|e| bad(format!("cannot read: {e}")))?;
            calib::parse_zed_conf(&text, res).map_err(bad)
        }
        "yaml" | "yml" | "xml" => {
            #[cfg(feature = "opencv")]
            {
                live::read_opencv_calib(path).map_err(|e| bad(format!("{e:#}")))
            }
            #[cfg(not(feature = "opencv"))]
            {
                Err(bad("OpenCV calibration files need talus built with --features opencv".into()))
            }
        }
        _ => Err(bad("unknown calibration format: expected a ZED SN<serial>.conf or an OpenCV .yaml/.yml/.xml".into())),
    }
}
