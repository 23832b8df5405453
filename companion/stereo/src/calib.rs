//! Stereo calibration: the ZED factory file (`SN<serial>.conf`, INI) parsed here without OpenCV, and
//! writing one for synthetic rigs. OpenCV's stereo YAML is read in `live` (it needs FileStorage).

use anyhow::Result;
use std::fmt::Write as _;

/// Capture resolutions of the ZED family; each eye's size and the suffix its calibration uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Resolution {
    Hd2k,
    Hd1080,
    Hd720,
    Vga,
}

impl Resolution {
    pub const ALL: [Resolution; 4] = [Resolution::Hd2k, Resolution::Hd1080, Resolution::Hd720, Resolution::Vga];

    /// Parses `hd2k`, `hd1080`, `hd720` or `vga` (the ZED SDK's names).
    pub fn parse(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "hd2k" | "2k" => Ok(Resolution::Hd2k),
            "hd1080" | "fhd" => Ok(Resolution::Hd1080),
            "hd720" | "hd" => Ok(Resolution::Hd720),
            "vga" => Ok(Resolution::Vga),
            other => Err(format!("unknown resolution {other:?}; expected hd2k, hd1080, hd720 or vga")),
        }
    }

    /// One eye's width and height, pixels.
    pub fn eye_size(self) -> (u32, u32) {
        match self {
            Resolution::Hd2k => (2208, 1242),
            Resolution::Hd1080 => (1920, 1080),
            Resolution::Hd720 => (1280, 720),
            Resolution::Vga => (672, 376),
        }
    }

    /// Section / key suffix in the ZED file.
    fn zed_suffix(self) -> &'static str {
        match self {
            Resolution::Hd2k => "2K",
            Resolution::Hd1080 => "FHD",
            Resolution::Hd720 => "HD",
            Resolution::Vga => "VGA",
        }
    }
}

/// One lens: pinhole intrinsics and OpenCV distortion (k1, k2, p1, p2, k3), pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lens {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub dist: [f64; 5],
}

/// A calibrated side-by-side rig in OpenCV's convention: a point `x_l` in the left camera is
/// `rotation * x_l + translation_m` in the right camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StereoCalib {
    pub width: u32,
    pub height: u32,
    pub left: Lens,
    pub right: Lens,
    pub rotation: [[f64; 3]; 3],
    pub translation_m: [f64; 3],
}

impl StereoCalib {
    pub fn baseline_m(&self) -> f64 {
        let t = self.translation_m;
        (t[0] * t[0] + t[1] * t[1] + t[2] * t[2]).sqrt()
    }

    /// Checks what rectification would otherwise turn into NaNs or a mirrored image.
    pub fn validate(&self) -> Result<(), String> {
        for (name, l) in [("left", &self.left), ("right", &self.right)] {
            let ok = [l.fx, l.fy, l.cx, l.cy].iter().chain(&l.dist).all(|v| v.is_finite());
            if !ok || l.fx <= 0.0 || l.fy <= 0.0 {
                return Err(format!("{name} lens has impossible intrinsics (fx {} fy {})", l.fx, l.fy));
            }
        }
        let b = self.baseline_m();
        if !(b.is_finite() && b > 1e-3 && b < 10.0) {
            return Err(format!("baseline {b} m is not a stereo rig's (expected 1 mm .. 10 m)"));
        }
        if self.translation_m[0] >= 0.0 {
            return Err(
                "the right camera must sit to the right of the left one (T_x < 0 in OpenCV's convention)".into()
            );
        }
        if self.width == 0 || self.height == 0 {
            return Err("image size is zero".into());
        }
        Ok(())
    }
}

/// Rotation matrix of a Rodrigues vector (axis * angle, radians).
pub fn rodrigues(r: [f64; 3]) -> [[f64; 3]; 3] {
    let th = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
    if th < 1e-12 {
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    }
    let k = [r[0] / th, r[1] / th, r[2] / th];
    let (s, c) = th.sin_cos();
    let v = 1.0 - c;
    [
        [c + k[0] * k[0] * v, k[0] * k[1] * v - k[2] * s, k[0] * k[2] * v + k[1] * s],
        [k[1] * k[0] * v + k[2] * s, c + k[1] * k[1] * v, k[1] * k[2] * v - k[0] * s],
        [k[2] * k[0] * v - k[1] * s, k[2] * k[1] * v + k[0] * s, c + k[2] * k[2] * v],
    ]
}

/// Key = value pairs of one INI section, keys as written.
fn section<'a>(text: &'a str, name: &str) -> Option<Vec<(&'a str, &'a str)>> {
    let mut inside = false;
    let mut found = false;
    let mut out = Vec::new();
    for line in text.lines() {
        let line = line.trim();
        if line.starts_with('[') && line.ends_with(']') {
            inside = line[1..line.len() - 1].trim().eq_ignore_ascii_case(name);
            found |= inside;
            continue;
        }
        if inside && let Some((k, v)) = line.split_once('=') {
            out.push((k.trim(), v.trim()));
        }
    }
    found.then_some(out)
}

fn number(entries: &[(&str, &str)], section: &str, key: &str) -> Result<f64, String> {
    let raw = entries
        .iter()
        .find(|(k, _)| k.eq_ignore_ascii_case(key))
        .map(|(_, v)| *v)
        .ok_or_else(|| format!("[{section}] has no {key}"))?;
    raw.parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or_else(|| format!("[{section}] {key} = {raw:?} is not a number"))
}

fn lens(text: &str, name: &str) -> Result<Lens, String> {
    let e = section(text, name).ok_or_else(|| format!("no [{name}] section"))?;
    let g = |k: &str| number(&e, name, k);
    Ok(Lens {
        fx: g("fx")?,
        fy: g("fy")?,
        cx: g("cx")?,
        cy: g("cy")?,
        dist: [g("k1")?, g("k2")?, g("p1")?, g("p2")?, g("k3")?],
    })
}

/// Parses a ZED factory calibration (`SN<serial>.conf`) for one capture resolution. Baseline and
/// translations are millimetres there; the rotation is the Rodrigues vector (RX, CV, RZ).
pub fn parse_zed_conf(text: &str, res: Resolution) -> Result<StereoCalib, String> {
    let suffix = res.zed_suffix();
    let left = lens(text, &format!("LEFT_CAM_{suffix}"))?;
    let right = lens(text, &format!("RIGHT_CAM_{suffix}"))?;
    let st = section(text, "STEREO").ok_or("no [STEREO] section")?;
    let g = |k: &str| number(&st, "STEREO", k);
    let baseline_mm = g("Baseline")?;
    let ty_mm = g(&format!("TY_{suffix}"))?;
    let tz_mm = g(&format!("TZ_{suffix}"))?;
    let rot = rodrigues([g(&format!("RX_{suffix}"))?, g(&format!("CV_{suffix}"))?, g(&format!("RZ_{suffix}"))?]);
    let (width, height) = res.eye_size();
    let c = StereoCalib {
        width,
        height,
        left,
        right,
        rotation: rot,
        translation_m: [-baseline_mm * 1e-3, ty_mm * 1e-3, tz_mm * 1e-3],
    };
    c.validate()?;
    Ok(c)
}

/// A ZED-style file for a synthetic rig: one serial, per-resolution lenses scaled from `hd720`, the
/// same extrinsics at every resolution. `rx_cv_rz` is the right camera's Rodrigues vector.
pub fn zed_conf_text(serial: u32, hd720_left: Lens, hd720_right: Lens, baseline_mm: f64, rx_cv_rz: [f64; 3]) -> String {
    let mut s = format!("# ZED calibration of the synthetic rig SN{serial} (written by talus synth)\n");
    let side = |out: &mut String, tag: &str, res: Resolution, l: &Lens| {
        let (w, _) = res.eye_size();
        let k = f64::from(w) / 1280.0;
        // Pixel centres scale about -0.5 so a principal point stays on the same ray.
        let c = |v: f64| (v + 0.5) * k - 0.5;
        let _ = writeln!(
            out,
            "[{tag}_CAM_{}]\nfx={:.6}\nfy={:.6}\ncx={:.6}\ncy={:.6}\nk1={}\nk2={}\np1={}\np2={}\nk3={}\n",
            res.zed_suffix(),
            l.fx * k,
            l.fy * k,
            c(l.cx),
            c(l.cy),
            l.dist[0],
            l.dist[1],
            l.dist[2],
            l.dist[3],
            l.dist[4]
        );
    };
    for res in Resolution::ALL {
        side(&mut s, "LEFT", res, &hd720_left);
        side(&mut s, "RIGHT", res, &hd720_right);
    }
    let _ = writeln!(s, "[STEREO]\nBaseline={baseline_mm}");
    for res in Resolution::ALL {
        let x = res.zed_suffix();
        let _ =
            writeln!(s, "TY_{x}=0\nTZ_{x}=0\nCV_{x}={}\nRX_{x}={}\nRZ_{x}={}", rx_cv_rz[1], rx_cv_rz[0], rx_cv_rz[2]);
    }
    let _ = writeln!(s, "\n[MISC]\nSensor_ID=1");
    s
}
