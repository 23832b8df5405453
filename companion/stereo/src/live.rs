//! The live stereo path through OpenCV: V4L2 or video-file capture of a side-by-side stream, split into
//! eyes, rectification, StereoSGBM with OpenCV's own left-right check, uniqueness and speckle filters,
//! and metric depth `f B / d` in the rectified left camera; also OpenCV's stereo YAML and writing a
//! side-by-side video (what the tests and `talus synth --stereo` record).

use super::SourceSpec;
use super::StereoPair;
use super::calib::{Lens, StereoCalib};
use anyhow::{Context, Result, bail};
use opencv::calib3d::{self, StereoSGBM};
use opencv::core::{
    self as cv, FileNodeTraitConst, FileStorageTraitConst, Mat, MatTraitConst, MatTraitConstManual, Ptr, Rect, Size,
};
use opencv::imgproc;
use opencv::prelude::{StereoMatcherTrait, VideoCaptureTrait, VideoCaptureTraitConst, VideoWriterTrait};
use opencv::videoio::{self, VideoCapture, VideoWriter};
use std::path::Path;
use talus_data::dataset::{CameraJson, Frame, InputError};

/// Nearest range the matcher searches: it sets the disparity range (`f B / MIN_RANGE_M`). Heaps are
/// surveyed from well beyond half a metre, and a wider search costs time per pixel.
pub const MIN_RANGE_M: f64 = 0.5;

/// Matcher settings (OpenCV StereoSGBM; penalties follow OpenCV's guidance of 8 and 32 x block area).
#[derive(Debug, Clone, Copy)]
pub struct SgbmParams {
    pub block_size: i32,
    /// Largest left-right disagreement accepted, pixels (OpenCV's disp12MaxDiff).
    pub lr_max_diff_px: i32,
    /// Best cost must beat the second best by this many percent.
    pub uniqueness_pct: i32,
    /// Connected blobs smaller than this (pixels) ...
    pub speckle_window_px: i32,
    /// ... whose disparity varies by at most this (pixels) are removed as speckles.
    pub speckle_range_px: i32,
    /// OpenCV's 3-way SGBM: a little less accurate than 8 paths, several times faster.
    pub three_way: bool,
    /// Sub-pixel refinement window radius (0 = off; see `refine`).
    pub refine_radius: usize,
    /// Threads for the refinement (OpenCV's own pool is set with `cv::set_num_threads`).
    pub threads: usize,
}

impl Default for SgbmParams {
    fn default() -> Self {
        Self {
            block_size: 5,
            lr_max_diff_px: 1,
            uniqueness_pct: 10,
            speckle_window_px: 100,
            speckle_range_px: 2,
            three_way: true,
            refine_radius: 2,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
        }
    }
}

fn k_mat(l: &Lens) -> Result<Mat> {
    Ok(Mat::from_slice_2d(&[[l.fx, 0.0, l.cx], [0.0, l.fy, l.cy], [0.0, 0.0, 1.0]])?)
}

fn at(m: &Mat, r: i32, c: i32) -> Result<f64> {
    Ok(*m.at_2d::<f64>(r, c)?)
}

/// Rectification maps and the matcher for one calibrated rig.
pub struct StereoDepth {
    width: u32,
    height: u32,
    maps: [Mat; 4],
    sgbm: Ptr<StereoSGBM>,
    min_disparity: i32,
    refine: (usize, usize),
    /// Rectified left camera, pixels: fx, fy, cx, cy.
    pub k_px: [f64; 4],
    pub baseline_m: f64,
    /// Rotation from the physical left camera into the rectified one (`x_rect = R1 x_left`).
    pub rect_rotation: [[f64; 3]; 3],
}

impl StereoDepth {
    pub fn new(c: &StereoCalib, p: SgbmParams) -> Result<Self> {
        c.validate().map_err(|e| InputError(format!("calibration: {e}")))?;
        let size = Size::new(c.width as i32, c.height as i32);
        let (k1, k2) = (k_mat(&c.left)?, k_mat(&c.right)?);
        let (d1, d2) = (Mat::from_slice_2d(&[c.left.dist])?, Mat::from_slice_2d(&[c.right.dist])?);
        let r = Mat::from_slice_2d(&c.rotation)?;
        let t = Mat::from_slice_2d(&[[c.translation_m[0]], [c.translation_m[1]], [c.translation_m[2]]])?;
        let (mut r1, mut r2, mut p1, mut p2, mut q) =
            (Mat::default(), Mat::default(), Mat::default(), Mat::default(), Mat::default());
        // alpha 0: the rectified image holds only valid pixels, so no black border reads as no-data
        // along the frame edge.
        calib3d::stereo_rectify(
            &k1,
            &d1,
            &k2,
            &d2,
            size,
            &r,
            &t,
            &mut r1,
            &mut r2,
            &mut p1,
            &mut p2,
            &mut q,
            calib3d::CALIB_ZERO_DISPARITY,
            0.0,
            size,
            None,
            None,
        )
        .context("stereoRectify")?;
        let mut maps = [Mat::default(), Mat::default(), Mat::default(), Mat::default()];
        let [m0, m1, m2, m3] = &mut maps;
        calib3d::init_undistort_rectify_map(&k1, &d1, &r1, &p1, size, cv::CV_16SC2, m0, m1)?;
        calib3d::init_undistort_rectify_map(&k2, &d2, &r2, &p2, size, cv::CV_16SC2, m2, m3)?;
        let k_px = [at(&p1, 0, 0)?, at(&p1, 1, 1)?, at(&p1, 0, 2)?, at(&p1, 1, 2)?];
        let baseline_m = -at(&p2, 0, 3)? / k_px[0];
        if !(baseline_m.is_finite() && baseline_m > 0.0) {
            bail!("rectification gave baseline {baseline_m} m; check the calibration's R and T");
        }
        let max_d = k_px[0] * baseline_m / MIN_RANGE_M;
        let num_disparities = ((max_d / 16.0).ceil() as i32).clamp(1, 32) * 16;
        let b = p.block_size;
        let sgbm = StereoSGBM::create(
            0,
            num_disparities,
            b,
            8 * b * b,
            32 * b * b,
            p.lr_max_diff_px,
            63,
            p.uniqueness_pct,
            p.speckle_window_px,
            p.speckle_range_px,
            if p.three_way { calib3d::StereoSGBM_MODE_SGBM_3WAY } else { calib3d::StereoSGBM_MODE_SGBM },
        )?;
        let mut rect_rotation = [[0.0; 3]; 3];
        for (i, row) in rect_rotation.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = at(&r1, i as i32, j as i32)?;
            }
        }
        Ok(Self {
            width: c.width,
            height: c.height,
            maps,
            sgbm,
            min_disparity: 0,
            refine: (p.refine_radius, p.threads),
            k_px,
            baseline_m,
            rect_rotation,
        })
    }

    /// The dataset `camera.json` of the rectified left camera (depth in millimetres).
    pub fn camera_json(&self, sigma_disparity_px: f64) -> CameraJson {
        let [fx, fy, cx, cy] = self.k_px;
        CameraJson {
            width: self.width,
            height: self.height,
            intrinsic_matrix: [fx, 0.0, 0.0, 0.0, fy, 0.0, cx, cy, 1.0],
            depth_scale: 1000.0,
            stereo_baseline_m: Some(self.baseline_m),
            sigma_disparity_px: Some(sigma_disparity_px),
        }
    }

    /// [`Self::process`] for a side-by-side BGR frame held in a byte buffer (rows of `2 * width * 3`).
    pub fn process_bytes(&mut self, sbs_bgr: &[u8]) -> Result<(Vec<u16>, Vec<u8>)> {
        let (w, h) = (self.width as i32, self.height as i32);
        if sbs_bgr.len() != (6 * w * h) as usize {
            bail!("side-by-side buffer has {} bytes, expected {}", sbs_bgr.len(), 6 * w * h);
        }
        let m = Mat::new_rows_cols_with_data(h, 6 * w, sbs_bgr)?.reshape(3, h)?.try_clone()?;
        self.process(&m)
    }

    /// Splits a side-by-side BGR frame, rectifies both eyes and matches them. Returns depth in
    /// millimetres (0 = invalid: occluded, ambiguous, speckle or out of range) and the rectified left
    /// image as RGB.
    pub fn process(&mut self, sbs_bgr: &Mat) -> Result<(Vec<u16>, Vec<u8>)> {
        let (w, h) = (self.width as i32, self.height as i32);
        let got = sbs_bgr.size()?;
        if got != Size::new(2 * w, h) || sbs_bgr.typ() != cv::CV_8UC3 {
            bail!(
                "frame is {}x{} (type {}), expected {}x{} BGR: both eyes side by side",
                got.width,
                got.height,
                sbs_bgr.typ(),
                2 * w,
                h
            );
        }
        let left = Mat::roi(sbs_bgr, Rect::new(0, 0, w, h))?;
        let right = Mat::roi(sbs_bgr, Rect::new(w, 0, w, h))?;
        let rect = |src: &Mat, m: usize, gray: bool| -> Result<Mat> {
            let mut out = Mat::default();
            imgproc::remap(
                src,
                &mut out,
                &self.maps[m],
                &self.maps[m + 1],
                imgproc::INTER_LINEAR,
                cv::BORDER_CONSTANT,
                cv::Scalar::default(),
            )?;
            if gray {
                let mut g = Mat::default();
                imgproc::cvt_color(&out, &mut g, imgproc::COLOR_BGR2GRAY, 0)?;
                return Ok(g);
            }
            Ok(out)
        };
        let left_c = rect(&left.try_clone()?, 0, false)?;
        let mut left_g = Mat::default();
        imgproc::cvt_color(&left_c, &mut left_g, imgproc::COLOR_BGR2GRAY, 0)?;
        let right_g = rect(&right.try_clone()?, 2, true)?;
        let mut disp = Mat::default();
        self.sgbm.compute(&left_g, &right_g, &mut disp)?;
        let floor = i16::try_from(self.min_disparity * 16).unwrap_or(0);
        let mut disp_px: Vec<f32> =
            disp.data_typed::<i16>()?.iter().map(|&d| if d <= floor { 0.0 } else { f32::from(d) / 16.0 }).collect();
        if self.refine.0 > 0 {
            super::refine::refine_disparity(
                left_g.data_bytes()?,
                right_g.data_bytes()?,
                self.width as usize,
                &mut disp_px,
                self.refine.0,
                self.refine.1,
            );
        }
        let fb = self.k_px[0] * self.baseline_m;
        let depth_mm = disp_px
            .iter()
            .map(|&d| {
                if d <= 0.0 {
                    return 0;
                }
                let z_mm = 1000.0 * fb / f64::from(d);
                if z_mm >= 65_535.0 { 0 } else { z_mm.round() as u16 }
            })
            .collect();
        let mut rgb = Mat::default();
        imgproc::cvt_color(&left_c, &mut rgb, imgproc::COLOR_BGR2RGB, 0)?;
        Ok((depth_mm, rgb.data_bytes()?.to_vec()))
    }
}

/// Frames dropped after opening a camera.
pub const UVC_WARMUP_FRAMES: usize = 10;

/// A side-by-side source opened for capture.
pub struct Capture {
    cap: VideoCapture,
    label: String,
}

impl Capture {
    /// Opens a V4L2 device at both eyes' size, or a recorded file (whose size must match).
    pub fn open(spec: &SourceSpec, eye: (u32, u32)) -> Result<Self> {
        let label = spec.label();
        let cap = match spec {
            SourceSpec::Uvc(dev) => {
                let mut cap = VideoCapture::from_file(dev.as_os_str(), videoio::CAP_V4L2)
                    .with_context(|| format!("opening {label}"))?;
                if !cap.is_opened()? {
                    return Err(InputError(format!(
                        "{label}: cannot open the camera (is it plugged in, and are you in group video?)"
                    ))
                    .into());
                }
                // ZED cameras stream YUYV; OpenCV converts it to BGR.
                cap.set(videoio::CAP_PROP_FOURCC, f64::from(VideoWriter::fourcc('Y', 'U', 'Y', 'V')?))?;
                cap.set(videoio::CAP_PROP_FRAME_WIDTH, f64::from(2 * eye.0))?;
                cap.set(videoio::CAP_PROP_FRAME_HEIGHT, f64::from(eye.1))?;
                cap
            }
            SourceSpec::Video(file) => {
                // OpenCV's own MJPEG-in-AVI reader first: it decodes the same bytes to the same pixels
                // whatever FFmpeg the machine has (replays stay reproducible); anything else goes
                // through FFmpeg / GStreamer.
                let own = VideoCapture::from_file(file.as_os_str(), videoio::CAP_OPENCV_MJPEG)
                    .ok()
                    .filter(|c| c.is_opened().unwrap_or(false));
                let cap = match own {
                    Some(c) => c,
                    None => VideoCapture::from_file(file.as_os_str(), videoio::CAP_ANY)
                        .with_context(|| format!("opening {label}"))?,
                };
                if !cap.is_opened()? {
                    return Err(InputError(format!("{label}: OpenCV cannot decode this file")).into());
                }
                cap
            }
        };
        let (w, h) = (cap.get(videoio::CAP_PROP_FRAME_WIDTH)? as u32, cap.get(videoio::CAP_PROP_FRAME_HEIGHT)? as u32);
        if (w, h) != (2 * eye.0, eye.1) {
            return Err(InputError(format!(
                "{label}: frames are {w}x{h}, but the calibration is for {}x{} per eye ({}x{} side by side); pick --resolution to match",
                eye.0,
                eye.1,
                2 * eye.0,
                eye.1
            ))
            .into());
        }
        let mut c = Self { cap, label };
        if matches!(spec, SourceSpec::Uvc(_)) {
            // The first frames after opening come while auto-exposure settles: dark or blown out.
            for _ in 0..UVC_WARMUP_FRAMES {
                c.read()?;
            }
        }
        Ok(c)
    }

    /// The next side-by-side BGR frame, or None at the end of a file.
    pub fn read(&mut self) -> Result<Option<Mat>> {
        let mut m = Mat::default();
        if !self.cap.read(&mut m).with_context(|| format!("reading {}", self.label))? || m.empty() {
            return Ok(None);
        }
        Ok(Some(m))
    }
}

/// Captures up to `n` frames as dataset frames (rectified left camera, depth in millimetres).
pub fn capture_frames(cap: &mut Capture, depth: &mut StereoDepth, n: usize) -> Result<Vec<Frame>> {
    let mut frames = Vec::new();
    while frames.len() < n {
        let Some(m) = cap.read()? else { break };
        let (d, rgb) = depth.process(&m)?;
        if d.iter().all(|&v| v == 0) {
            bail!(
                "{}: frame {} has no valid disparity (lens covered, no texture, or wrong calibration)",
                cap.label,
                frames.len()
            );
        }
        frames.push(Frame { index: frames.len() as u32, depth: d, mask: None, rgb: Some(rgb) });
    }
    if frames.is_empty() {
        return Err(InputError(format!("{}: no frames", cap.label)).into());
    }
    Ok(frames)
}

/// Writes pairs as a side-by-side MJPG AVI through OpenCV's built-in encoder (no FFmpeg needed).
pub fn write_side_by_side(path: &Path, pairs: &[StereoPair], fps: f64) -> Result<()> {
    let Some(first) = pairs.first() else { bail!("no frames to write") };
    let size = Size::new(2 * first.width as i32, first.height as i32);
    let mut w = VideoWriter::new_with_backend(
        path.as_os_str(),
        videoio::CAP_OPENCV_MJPEG,
        VideoWriter::fourcc('M', 'J', 'P', 'G')?,
        fps,
        size,
        true,
    )
    .with_context(|| format!("creating {}", path.display()))?;
    w.set(videoio::VIDEOWRITER_PROP_QUALITY, 95.0)?;
    for p in pairs {
        let bgr = p.side_by_side_bgr();
        let m = Mat::new_rows_cols_with_data(size.height, size.width * 3, &bgr)?;
        let m = m.reshape(3, size.height)?;
        w.write(&m)?;
    }
    w.release()?;
    Ok(())
}

fn node_mat(fs: &cv::FileStorage, names: &[&str]) -> Result<Option<Mat>> {
    for n in names {
        let node = fs.get(n)?;
        if !node.empty()? {
            return Ok(Some(node.mat()?));
        }
    }
    Ok(None)
}

fn need(fs: &cv::FileStorage, names: &[&str], rows: i32, cols: i32) -> Result<Mat> {
    let m = node_mat(fs, names)?.ok_or_else(|| anyhow::anyhow!("missing {}", names.join(" / ")))?;
    let mut d = Mat::default();
    m.convert_to(&mut d, cv::CV_64F, 1.0, 0.0)?;
    if d.rows() * d.cols() != rows * cols {
        bail!("{} is {}x{}, expected {rows}x{cols}", names[0], d.rows(), d.cols());
    }
    Ok(d.reshape(1, rows)?.try_clone()?)
}

fn lens_of(k: &Mat, d: &Mat) -> Result<Lens> {
    let n = d.cols();
    let mut dist = [0.0; 5];
    for (i, v) in dist.iter_mut().enumerate() {
        *v = if (i as i32) < n { at(d, 0, i as i32)? } else { 0.0 };
    }
    Ok(Lens { fx: at(k, 0, 0)?, fy: at(k, 1, 1)?, cx: at(k, 0, 2)?, cy: at(k, 1, 2)?, dist })
}

/// Reads an OpenCV stereo calibration (stereo_calib's M1 D1 M2 D2 R T; also K1/K2 or
/// cameraMatrix1/2 and distCoeffs1/2) with `image_width`/`image_height` or `imageSize`. T is taken in
/// metres unless the file says `T_units: mm`, since OpenCV writes whatever unit the pattern had.
pub fn read_opencv_calib(path: &Path) -> Result<StereoCalib> {
    let fs = cv::FileStorage::new(path.as_os_str(), cv::FileStorage_READ, "")
        .context("not readable by OpenCV FileStorage")?;
    if !fs.is_opened()? {
        bail!("not readable by OpenCV FileStorage");
    }
    let k1 = need(&fs, &["M1", "K1", "cameraMatrix1", "camera_matrix_left"], 3, 3)?;
    let k2 = need(&fs, &["M2", "K2", "cameraMatrix2", "camera_matrix_right"], 3, 3)?;
    let d1 = node_mat(&fs, &["D1", "distCoeffs1", "dist_coeffs_left"])?.ok_or_else(|| anyhow::anyhow!("missing D1"))?;
    let d2 =
        node_mat(&fs, &["D2", "distCoeffs2", "dist_coeffs_right"])?.ok_or_else(|| anyhow::anyhow!("missing D2"))?;
    let flat = |m: &Mat| -> Result<Mat> {
        let mut d = Mat::default();
        m.convert_to(&mut d, cv::CV_64F, 1.0, 0.0)?;
        Ok(d.reshape(1, 1)?.try_clone()?)
    };
    let (d1, d2) = (flat(&d1)?, flat(&d2)?);
    if d1.cols() > 5 && (5..d1.cols()).any(|i| at(&d1, 0, i).is_ok_and(|v| v != 0.0)) {
        bail!("D1 has the rational model (k4..k6); only k1 k2 p1 p2 k3 are supported");
    }
    let r = need(&fs, &["R"], 3, 3)?;
    let r = if r.rows() == 1 || r.cols() == 1 {
        let mut m = Mat::default();
        calib3d::rodrigues(&r, &mut m, &mut cv::no_array())?;
        m
    } else {
        r
    };
    let t = need(&fs, &["T"], 3, 1)?;
    let unit = {
        let n = fs.get("T_units")?;
        if n.empty()? { "m".to_string() } else { n.to_string()? }
    };
    let scale = match unit.as_str() {
        "m" => 1.0,
        "mm" => 1e-3,
        "cm" => 1e-2,
        other => bail!("T_units {other:?}: expected m, cm or mm"),
    };
    let size = {
        let (w, h) = (fs.get("image_width")?, fs.get("image_height")?);
        if !w.empty()? && !h.empty()? {
            (w.to_i32()?, h.to_i32()?)
        } else if let Some(s) = node_mat(&fs, &["imageSize", "image_size"])? {
            let mut d = Mat::default();
            s.convert_to(&mut d, cv::CV_64F, 1.0, 0.0)?;
            let d = d.reshape(1, 1)?.try_clone()?;
            (at(&d, 0, 0)? as i32, at(&d, 0, 1)? as i32)
        } else {
            bail!("missing the image size (image_width and image_height, or imageSize)");
        }
    };
    if size.0 <= 0 || size.1 <= 0 || size.0 > 16_384 || size.1 > 16_384 {
        bail!("image size {}x{} is not a camera's", size.0, size.1);
    }
    let mut rotation = [[0.0; 3]; 3];
    for (i, row) in rotation.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = at(&r, i as i32, j as i32)?;
        }
    }
    let c = StereoCalib {
        width: size.0 as u32,
        height: size.1 as u32,
        left: lens_of(&k1, &d1)?,
        right: lens_of(&k2, &d2)?,
        rotation,
        translation_m: [at(&t, 0, 0)? * scale, at(&t, 1, 0)? * scale, at(&t, 2, 0)? * scale],
    };
    c.validate().map_err(|e| {
        if c.baseline_m() > 10.0 {
            anyhow::anyhow!("{e}: T looks like millimetres; add `T_units: mm`")
        } else {
            anyhow::anyhow!(e)
        }
    })?;
    Ok(c)
}

/// Disparity noise to declare for this matcher, pixels: measured on rendered pairs with 2 grey levels
/// of sensor noise (tests/stereo.rs prints it). Pixel locking makes part of it systematic.
pub const SGBM_SIGMA_DISPARITY_PX: f64 = 0.1;

/// Opens a live or recorded side-by-side source and captures `frames` frames into an in-memory
/// dataset (the rectified left camera), as `talus measure --source` and `talus record` use it.
pub fn capture_dataset(spec: &SourceSpec, calib: &StereoCalib, frames: usize) -> Result<talus_data::Dataset> {
    let mut depth = StereoDepth::new(calib, SgbmParams::default())?;
    let mut cap = Capture::open(spec, (calib.width, calib.height))?;
    let frames = capture_frames(&mut cap, &mut depth, frames)?;
    let camera = depth.camera_json(SGBM_SIGMA_DISPARITY_PX);
    let intrinsics = camera.intrinsics().map_err(|e| anyhow::anyhow!("rectified intrinsics: {e}"))?;
    Ok(talus_data::Dataset {
        root: spec.label().into(),
        camera,
        intrinsics,
        frames,
        telemetry: None,
        skipped: Vec::new(),
    })
}

/// A live or recorded side-by-side camera as the flight side's depth source: each request grabs the
/// next frame, stamped when grabbed (matching and SGBM take tens of milliseconds).
pub struct StereoSource {
    spec: SourceSpec,
    calib: StereoCalib,
    label: String,
    depth: StereoDepth,
    cap: Option<Capture>,
    camera: CameraJson,
    reopen: talus_data::source::Reopen,
    news: Vec<String>,
}

impl StereoSource {
    pub fn open(spec: SourceSpec, calib: &StereoCalib) -> Result<Self> {
        let depth = StereoDepth::new(calib, SgbmParams::default())?;
        let camera = depth.camera_json(SGBM_SIGMA_DISPARITY_PX);
        let cap = Capture::open(&spec, (calib.width, calib.height))?;
        Ok(Self {
            label: spec.label(),
            spec,
            calib: *calib,
            depth,
            cap: Some(cap),
            camera,
            reopen: talus_data::source::Reopen::new(500_000, 5_000_000),
            news: Vec::new(),
        })
    }

    /// When the frame just grabbed was exposed, on our clock: the V4L2 buffer's timestamp (the kernel's
    /// monotonic clock, which `/proc/uptime` also counts on a board that does not suspend), else now.
    fn exposure(&mut self, clock: &dyn talus_data::Clock) -> talus_data::Micros {
        let now = clock.now();
        let Some(cap) = self.cap.as_ref().filter(|_| matches!(self.spec, SourceSpec::Uvc(_))) else { return now };
        let stamp_ms = cap.cap.get(videoio::CAP_PROP_POS_MSEC).unwrap_or(0.0);
        let uptime_us = std::fs::read_to_string("/proc/uptime")
            .ok()
            .and_then(|t| t.split_whitespace().next().and_then(|s| s.parse::<f64>().ok()))
            .map(|s| (s * 1e6) as i64);
        match uptime_us {
            Some(up) if stamp_ms > 0.0 => {
                let age_us = up - (stamp_ms * 1e3) as i64;
                // A stamp from another clock (some drivers): trust only a plausible age.
                if (0..2_000_000).contains(&age_us) {
                    talus_data::Micros(now.0.saturating_sub(age_us as u64))
                } else {
                    now
                }
            }
            _ => now,
        }
    }
}

impl talus_data::DepthSource for StereoSource {
    fn camera(&self) -> CameraJson {
        self.camera.clone()
    }
    fn rate_hz(&self) -> f64 {
        10.0
    }
    fn label(&self) -> String {
        self.label.clone()
    }
    fn capture(
        &mut self,
        _req: &talus_data::FrameRequest,
        clock: &dyn talus_data::Clock,
    ) -> std::result::Result<Option<talus_data::CapturedFrame>, talus_data::SourceError> {
        let now = clock.now();
        if self.cap.is_none() {
            // Lost: try again with back-off (an unplugged and replugged camera, a USB reset).
            if !self.reopen.due(now) {
                return Ok(None);
            }
            match Capture::open(&self.spec, (self.calib.width, self.calib.height)) {
                Ok(c) => {
                    self.cap = Some(c);
                    self.reopen.worked();
                    self.news.push(format!("talus: camera {} back", self.label));
                }
                Err(_) => {
                    self.reopen.failed(now);
                    return Ok(None);
                }
            }
        }
        let read = self.cap.as_mut().map(Capture::read);
        let m = match read {
            Some(Ok(Some(m))) => m,
            Some(Ok(None)) if matches!(self.spec, SourceSpec::Video(_)) => {
                return Err(talus_data::SourceError("the video ended".into()));
            }
            Some(Ok(None)) | Some(Err(_)) | None => {
                self.cap = None;
                self.reopen.failed(now);
                self.news.push(format!("talus: camera {} lost; reopening", self.label));
                return Ok(None);
            }
        };
        let captured = self.exposure(clock);
        let Ok((d, rgb)) = self.depth.process(&m) else { return Ok(None) };
        let depth_m = d.iter().map(|&v| (f64::from(v) / 1000.0) as f32).collect();
        Ok(Some(talus_data::CapturedFrame { captured, depth_m, rgb: Some(rgb) }))
    }
    fn take_news(&mut self) -> Vec<String> {
        std::mem::take(&mut self.news)
    }
}

/// OpenCV's worker threads (0: one core, for benchmarks that compare single-core timings).
pub fn set_opencv_threads(n: i32) -> Result<()> {
    opencv::core::set_num_threads(n)?;
    Ok(())
}
