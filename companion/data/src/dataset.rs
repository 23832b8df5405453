//! RGB-D dataset folders (docs/dataset.md): Open3D `camera.json`, 16-bit PNG depth frames,
//! optional instance masks and RGB. Reading checks everything a user can get wrong and names the file.

use anyhow::{Context, Result};
use std::fs;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use talus_core::Intrinsics;

pub use crate::camera::CameraJson;
pub use crate::error::InputError;

fn bad(path: &Path, what: impl std::fmt::Display) -> anyhow::Error {
    InputError(format!("{}: {what}", path.display())).into()
}

/// Largest image side we accept from a file (keeps a hostile PNG header from allocating gigabytes).
pub const MAX_SIDE_PX: u32 = 16_384;

/// One frame as read from disk.
#[derive(Debug, Clone)]
pub struct Frame {
    pub index: u32,
    pub depth: Vec<u16>,
    pub mask: Option<Vec<u16>>,
    pub rgb: Option<Vec<u8>>,
}

/// A dataset folder, read and checked.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub root: PathBuf,
    pub camera: CameraJson,
    pub intrinsics: Intrinsics,
    pub frames: Vec<Frame>,
    /// `telemetry.tlog`, when the dataset has one.
    pub telemetry: Option<crate::tlog::Telemetry>,
    /// Frames left out, and why (a recording's frames on the ground or in the climb have no depth).
    pub skipped: Vec<SkippedFrame>,
}

/// A frame that could not be used, and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SkippedFrame {
    pub index: u32,
    pub why: String,
}

/// A decoded PNG: size, bit depth, channels, samples (8-bit widened to u16).
struct Png {
    width: u32,
    height: u32,
    bits: u8,
    channels: usize,
    data: Vec<u16>,
}

/// Width and height from a PNG's IHDR, read before any decoding, so a hostile header is refused with
/// what it claims rather than an allocation failure or a decoder error.
fn claimed_size(path: &Path) -> Result<Option<(u32, u32)>> {
    use std::io::Read;
    let mut head = [0u8; 24];
    let mut f = fs::File::open(path).map_err(|e| bad(path, format!("cannot open: {e}")))?;
    if f.read_exact(&mut head).is_err() || &head[..8] != b"\x89PNG\r\n\x1a\n" || &head[12..16] != b"IHDR" {
        return Ok(None);
    }
    let be = |i: usize| u32::from_be_bytes([head[i], head[i + 1], head[i + 2], head[i + 3]]);
    Ok(Some((be(16), be(20))))
}

fn read_png(path: &Path) -> Result<Png> {
    if let Some((w, h)) = claimed_size(path)?
        && (w == 0 || h == 0 || w > MAX_SIDE_PX || h > MAX_SIDE_PX)
    {
        return Err(bad(path, format!("PNG claims {w}x{h} pixels; at most {MAX_SIDE_PX} per side is accepted")));
    }
    let file = fs::File::open(path).map_err(|e| bad(path, format!("cannot open: {e}")))?;
    // 64 KiB reads: the default 8 KiB made a hundred read calls of a 720p depth frame.
    let mut decoder = png::Decoder::new(std::io::BufReader::with_capacity(1 << 16, file));
    // Bounds the decoder's allocation before it reads pixel data.
    decoder.set_limits(png::Limits { bytes: 64 * 1024 * 1024 });
    let mut reader = match decoder.read_info() {
        Ok(r) => r,
        Err(png::DecodingError::LimitsExceeded) => return Err(bad(path, "PNG is larger than 64 MiB decoded")),
        Err(e) => return Err(bad(path, format!("not a readable PNG: {e}"))),
    };
    let info = reader.info();
    let (width, height) = (info.width, info.height);
    if width == 0 || height == 0 || width > MAX_SIDE_PX || height > MAX_SIDE_PX {
        return Err(bad(
            path,
            format!("PNG claims {width}x{height} pixels; at most {MAX_SIDE_PX} per side is accepted"),
        ));
    }
    let bits = match info.bit_depth {
        png::BitDepth::Eight => 8,
        png::BitDepth::Sixteen => 16,
        other => return Err(bad(path, format!("unsupported PNG bit depth {other:?}"))),
    };
    let channels = info.color_type.samples();
    if info.color_type == png::ColorType::Indexed {
        return Err(bad(path, "palette PNGs are not accepted; write grayscale"));
    }
    let corrupt = |e: png::DecodingError| bad(path, format!("corrupt PNG data: {e}"));
    let samples = width as usize * height as usize * channels;
    let widen = |row: &[u8], data: &mut Vec<u16>| {
        if bits == 16 {
            data.extend(row.chunks_exact(2).map(|c| u16::from_be_bytes([c[0], c[1]])));
        } else {
            data.extend(row.iter().map(|&b| u16::from(b)));
        }
    };
    let mut data = Vec::with_capacity(samples);
    if reader.info().interlaced {
        // Adam7 passes arrive out of order: the whole image first, then widened.
        let mut buf = vec![0u8; reader.output_buffer_size().ok_or_else(|| bad(path, "PNG too large"))?];
        let frame = reader.next_frame(&mut buf).map_err(corrupt)?;
        widen(&buf[..frame.buffer_size()], &mut data);
    } else {
        // Row by row into the samples: a whole decoded image beside them was a frame's worth of fresh
        // memory, every page of it faulted in and zeroed by the kernel.
        let mut row = vec![0u8; reader.output_line_size(width).ok_or_else(|| bad(path, "PNG too large"))?];
        while reader.read_row(&mut row).map_err(corrupt)?.is_some() {
            widen(&row, &mut data);
        }
    }
    if data.len() != samples {
        return Err(bad(path, format!("corrupt PNG data: {} samples for {width}x{height}x{channels}", data.len())));
    }
    Ok(Png { width, height, bits, channels, data })
}

fn frame_paths(dir: &Path) -> Result<Vec<(u32, PathBuf)>> {
    let entries = fs::read_dir(dir).map_err(|e| bad(dir, format!("cannot list frames: {e}")))?;
    let mut out = Vec::new();
    for e in entries {
        let e = e.with_context(|| format!("listing {}", dir.display()))?;
        let name = e.file_name().to_string_lossy().into_owned();
        if let Some(stem) = name.strip_suffix(".depth.png")
            && let Ok(n) = stem.parse::<u32>()
        {
            out.push((n, e.path()));
        }
    }
    out.sort();
    Ok(out)
}

impl Dataset {
    /// Reads and checks a dataset folder.
    pub fn open(root: &Path) -> Result<Self> {
        if !root.is_dir() {
            return Err(bad(root, "not a dataset folder (expected camera.json and frames/)"));
        }
        let cam_path = root.join("camera.json");
        let text = fs::read_to_string(&cam_path).map_err(|_| {
            bad(&cam_path, "missing: a dataset needs camera.json (Open3D intrinsics: width, height, intrinsic_matrix)")
        })?;
        let camera: CameraJson = serde_json::from_str(&text).map_err(|e| bad(&cam_path, format!("invalid: {e}")))?;
        if !(camera.depth_scale.is_finite() && camera.depth_scale > 0.0) {
            return Err(bad(
                &cam_path,
                format!("depth_scale must be a positive number of units per metre, found {}", camera.depth_scale),
            ));
        }
        let intrinsics = camera.intrinsics().map_err(|e| {
            let m = camera.intrinsic_matrix;
            bad(
                &cam_path,
                format!(
                    "impossible intrinsics: {e} ({}x{}, fx {} fy {} cx {} cy {})",
                    camera.width, camera.height, m[0], m[4], m[6], m[7]
                ),
            )
        })?;
        let frames_dir = root.join("frames");
        let paths = frame_paths(&frames_dir)?;
        if paths.is_empty() {
            return Err(bad(&frames_dir, "no frames (expected NNNNNN.depth.png)"));
        }
        let (mut skipped, mut first_empty) = (Vec::new(), None);
        let mut frames = Vec::new();
        // Decoding is most of opening a 1080p hover: the depth PNGs on every core, then in order.
        let decoded = par_map(&paths, |(_, p)| read_png(p));
        for ((index, depth_path), png) in paths.into_iter().zip(decoded) {
            let png = png?;
            if png.bits != 16 || png.channels != 1 {
                return Err(bad(
                    &depth_path,
                    format!(
                        "depth must be a 16-bit single-channel PNG, found {}-bit with {} channel(s)",
                        png.bits, png.channels
                    ),
                ));
            }
            if (png.width, png.height) != (camera.width, camera.height) {
                return Err(bad(
                    &depth_path,
                    format!(
                        "{}x{} pixels but camera.json says {}x{}",
                        png.width, png.height, camera.width, camera.height
                    ),
                ));
            }
            if png.data.iter().all(|&d| d == 0) {
                // Skipped, not fatal: a recording's frames on the ground have none; only a dataset
                // without any frame with depth is refused (below).
                skipped.push(SkippedFrame { index, why: "no pixel has depth (all zero)".into() });
                first_empty.get_or_insert(depth_path.clone());
                continue;
            }
            let stem = format!("{index:06}");
            let mask_path = frames_dir.join(format!("{stem}.mask.png"));
            let mask = if mask_path.exists() {
                let m = read_png(&mask_path)?;
                if m.channels != 1 {
                    return Err(bad(
                        &mask_path,
                        format!("mask must be single-channel (8- or 16-bit ids), found {} channels", m.channels),
                    ));
                }
                if (m.width, m.height) != (camera.width, camera.height) {
                    return Err(bad(
                        &mask_path,
                        format!(
                            "{}x{} pixels but the depth frame is {}x{}",
                            m.width, m.height, camera.width, camera.height
                        ),
                    ));
                }
                Some(m.data)
            } else {
                None
            };
            let rgb_path = frames_dir.join(format!("{stem}.rgb.png"));
            let rgb = if rgb_path.exists() {
                let (w, h, rgb) = read_rgb_png(&rgb_path)?;
                if (w, h) != (camera.width, camera.height) {
                    return Err(bad(&rgb_path, "RGB must be 8-bit RGB of the depth frame's size"));
                }
                Some(rgb)
            } else {
                None
            };
            frames.push(Frame { index, depth: png.data, mask, rgb });
        }
        if frames.is_empty()
            && let Some(p) = first_empty
        {
            return Err(bad(&p, "no pixel has depth (all zero)"));
        }
        let tlog = root.join("telemetry.tlog");
        let telemetry = if tlog.exists() { Some(crate::tlog::read(&tlog)?) } else { None };
        Ok(Self { root: root.to_path_buf(), camera, intrinsics, frames, telemetry, skipped })
    }
}

/// Reads one 16-bit single-channel depth PNG (any content, all-zero included): width, height, samples.
pub fn read_depth_png(path: &Path) -> Result<(u32, u32, Vec<u16>)> {
    let png = read_png(path)?;
    if png.bits != 16 || png.channels != 1 {
        return Err(bad(path, "depth must be a 16-bit single-channel PNG"));
    }
    Ok((png.width, png.height, png.data))
}

/// `f` over `items` on all cores (results in order). The first share runs on the calling thread, so
/// one frame starts no thread at all: a second thread made every later unmapping of the process's
/// memory interrupt the other core to flush its TLB.
fn par_map<T: Sync, R: Send>(items: &[T], f: impl Fn(&T) -> R + Sync) -> Vec<R> {
    if items.len() <= 1 {
        // Nothing to share out (and asking for the core count reads the cgroup's files).
        return items.iter().map(f).collect();
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get()).max(1);
    let per = items.len().div_ceil(cores).max(1);
    let f = &f;
    let mut shares = items.chunks(per);
    let Some(first) = shares.next() else { return Vec::new() };
    std::thread::scope(|s| {
        let jobs: Vec<_> = shares.map(|c| s.spawn(move || c.iter().map(f).collect::<Vec<R>>())).collect();
        let mut out: Vec<R> = first.iter().map(f).collect();
        out.extend(jobs.into_iter().flat_map(|j| j.join().unwrap_or_else(|e| std::panic::resume_unwind(e))));
        out
    })
}

/// Writes a grayscale PNG of `bits` 8 or 16.
pub fn write_gray_png(path: &Path, width: u32, height: u32, data: &[u16], bits16: bool) -> Result<()> {
    let f = fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut enc = png::Encoder::new(BufWriter::new(f), width, height);
    enc.set_color(png::ColorType::Grayscale);
    enc.set_depth(if bits16 { png::BitDepth::Sixteen } else { png::BitDepth::Eight });
    // Depth frames are written at capture rate on the companion (and by the thousand in synth): fast
    // deflate takes a fraction of the default's time for slightly larger files.
    enc.set_compression(png::Compression::Fast);
    let mut w = enc.write_header()?;
    let bytes: Vec<u8> = if bits16 {
        data.iter().flat_map(|v| v.to_be_bytes()).collect()
    } else {
        data.iter().map(|&v| v.min(255) as u8).collect()
    };
    w.write_image_data(&bytes)?;
    Ok(())
}

/// Writes an 8-bit RGB PNG.
/// An 8-bit RGB (or RGBA) PNG as width, height and RGB bytes.
pub fn read_rgb_png(path: &Path) -> Result<(u32, u32, Vec<u8>)> {
    let c = read_png(path)?;
    if c.channels < 3 || c.bits != 8 {
        return Err(bad(path, "RGB must be 8-bit RGB"));
    }
    Ok((
        c.width,
        c.height,
        c.data.chunks_exact(c.channels).flat_map(|p| [p[0] as u8, p[1] as u8, p[2] as u8]).collect(),
    ))
}

pub fn write_rgb_png(path: &Path, width: u32, height: u32, rgb: &[u8]) -> Result<()> {
    let f = fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    encode_rgb(BufWriter::new(f), width, height, rgb)
}

/// An 8-bit RGB PNG in memory (a picture served over HTTP).
pub fn rgb_png_bytes(width: u32, height: u32, rgb: &[u8]) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    encode_rgb(&mut out, width, height, rgb)?;
    Ok(out)
}

fn encode_rgb(out: impl std::io::Write, width: u32, height: u32, rgb: &[u8]) -> Result<()> {
    let mut enc = png::Encoder::new(out, width, height);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header()?;
    w.write_image_data(rgb)?;
    w.finish()?;
    Ok(())
}

/// Writes camera.json.
pub fn write_camera(root: &Path, c: &CameraJson) -> Result<()> {
    fs::write(root.join("camera.json"), serde_json::to_string_pretty(c)? + "\n")
        .with_context(|| format!("writing {}/camera.json", root.display()))
}

impl Dataset {
    /// Writes the dataset in the folder layout `open` reads (camera.json, depth, RGB and masks).
    pub fn write(&self, root: &Path) -> Result<()> {
        let frames_dir = root.join("frames");
        fs::create_dir_all(&frames_dir).with_context(|| format!("creating {}", frames_dir.display()))?;
        write_camera(root, &self.camera)?;
        let (w, h) = (self.camera.width, self.camera.height);
        for f in &self.frames {
            let stem = format!("{:06}", f.index);
            write_gray_png(&frames_dir.join(format!("{stem}.depth.png")), w, h, &f.depth, true)?;
            if let Some(rgb) = &f.rgb {
                write_rgb_png(&frames_dir.join(format!("{stem}.rgb.png")), w, h, rgb)?;
            }
            if let Some(m) = &f.mask {
                write_gray_png(&frames_dir.join(format!("{stem}.mask.png")), w, h, m, m.iter().any(|&v| v > 255))?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 16-bit grayscale PNG, Adam7-interlaced or not, written by hand (stored deflate blocks): the
    /// png crate's encoder writes no interlaced images.
    fn png_bytes(width: u32, height: u32, samples: &[u16], interlaced: bool) -> Vec<u8> {
        fn crc32(bytes: &[u8]) -> u32 {
            let mut c = !0u32;
            for &b in bytes {
                c ^= u32::from(b);
                for _ in 0..8 {
                    c = if c & 1 != 0 { 0xEDB8_8320 ^ (c >> 1) } else { c >> 1 };
                }
            }
            !c
        }
        fn chunk(out: &mut Vec<u8>, kind: &[u8; 4], data: &[u8]) {
            out.extend((data.len() as u32).to_be_bytes());
            let start = out.len();
            out.extend(kind);
            out.extend(data);
            let crc = crc32(&out[start..]);
            out.extend(crc.to_be_bytes());
        }
        // Rows with filter byte 0: one pass of the whole image, or Adam7's seven (start, step) grids.
        let passes: &[(u32, u32, u32, u32)] = if interlaced {
            &[(0, 0, 8, 8), (4, 0, 8, 8), (0, 4, 4, 8), (2, 0, 4, 4), (0, 2, 2, 4), (1, 0, 2, 2), (0, 1, 1, 2)]
        } else {
            &[(0, 0, 1, 1)]
        };
        let mut raw = Vec::new();
        for &(u0, v0, du, dv) in passes {
            if u0 >= width || v0 >= height {
                continue;
            }
            for v in (v0..height).step_by(dv as usize) {
                raw.push(0);
                for u in (u0..width).step_by(du as usize) {
                    raw.extend(samples[(v * width + u) as usize].to_be_bytes());
                }
            }
        }
        // zlib: header, stored blocks of at most 65535 bytes, Adler-32.
        let mut z = vec![0x78, 0x01];
        let blocks: Vec<&[u8]> = raw.chunks(65535).collect();
        for (i, b) in blocks.iter().enumerate() {
            z.push(u8::from(i + 1 == blocks.len()));
            z.extend((b.len() as u16).to_le_bytes());
            z.extend((!(b.len() as u16)).to_le_bytes());
            z.extend(*b);
        }
        let (mut a, mut s) = (1u32, 0u32);
        for &x in &raw {
            a = (a + u32::from(x)) % 65521;
            s = (s + a) % 65521;
        }
        z.extend(((s << 16) | a).to_be_bytes());
        let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
        let mut ihdr = Vec::new();
        ihdr.extend(width.to_be_bytes());
        ihdr.extend(height.to_be_bytes());
        ihdr.extend([16, 0, 0, 0, u8::from(interlaced)]);
        chunk(&mut out, b"IHDR", &ihdr);
        chunk(&mut out, b"IDAT", &z);
        chunk(&mut out, b"IEND", &[]);
        out
    }

    #[test]
    fn interlaced_and_plain_pngs_read_the_same_samples() {
        let (w, h) = (13u32, 11u32);
        let samples: Vec<u16> = (0..w * h).map(|i| (i.wrapping_mul(2_654_435_761) >> 16) as u16).collect();
        let dir = std::env::temp_dir().join(format!("talus-png-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        for interlaced in [false, true] {
            let path = dir.join(format!("{interlaced}.png"));
            fs::write(&path, png_bytes(w, h, &samples, interlaced)).unwrap();
            let png = read_png(&path).unwrap();
            assert_eq!((png.width, png.height, png.bits, png.channels), (w, h, 16, 1));
            assert_eq!(png.data, samples, "interlaced: {interlaced}");
        }
        // Cut short: an error that says so, not a frame of zeros.
        let mut cut = png_bytes(w, h, &samples, false);
        cut.truncate(cut.len() - 60);
        let path = dir.join("cut.png");
        fs::write(&path, cut).unwrap();
        let err = read_png(&path).map(|_| ()).unwrap_err();
        assert!(format!("{err:#}").contains("corrupt PNG data"), "{err:#}");
        fs::remove_dir_all(&dir).unwrap();
    }
}
