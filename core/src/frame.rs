//! Depth frames and instance masks, borrowed from the caller and validated once in their constructors.
//!
//! After [`Observation::new`] succeeds, every pixel index below `width * height` is in range for the
//! depth and the mask alike, so the measuring code reads pixels through these types without failing.

use crate::camera::{Intrinsics, MAX_SIDE_PX};

/// Why a frame, mask or their combination was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum FrameError {
    /// Width or height is zero or above the camera module's limit.
    BadSize,
    /// The buffer length is not `width * height`.
    LengthMismatch {
        /// Pixels the dimensions call for.
        expected: u32,
        /// Elements in the buffer.
        found: u32,
    },
    /// The depth scale (units per metre) is not finite and positive.
    BadDepthScale,
    /// The usable depth range is empty or not finite.
    BadDepthRange,
    /// Depth, mask and intrinsics do not describe the same image size.
    SizeMismatch,
    /// Not one pixel carries a usable depth.
    NoDepth,
}

impl core::fmt::Display for FrameError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            FrameError::BadSize => f.write_str("the frame size is zero or too large"),
            FrameError::LengthMismatch { expected, found } => {
                write!(f, "the frame holds {found} samples where its size calls for {expected}")
            }
            FrameError::BadDepthScale => f.write_str("the depth scale (units per metre) is not a positive number"),
            FrameError::BadDepthRange => f.write_str("the usable depth range is empty"),
            FrameError::SizeMismatch => f.write_str("depth, mask and camera are not the same size"),
            FrameError::NoDepth => f.write_str("no pixel has depth"),
        }
    }
}

impl core::error::Error for FrameError {}

/// Depth samples as the camera delivered them.
#[derive(Debug, Clone, Copy)]
enum DepthData<'a> {
    /// Integers with `units_per_m` units per metre (1000 for millimetres); 0 = no data.
    U16 { data: &'a [u16], m_per_unit: f32 },
    /// Metres; 0, negative and non-finite = no data.
    F32 { data: &'a [f32] },
}

/// A Z-depth image (distance along the optical axis), borrowed.
#[derive(Debug, Clone, Copy)]
pub struct DepthFrame<'a> {
    width: u32,
    height: u32,
    data: DepthData<'a>,
    min_m: f32,
    max_m: f32,
}

fn check_len(width: u32, height: u32, len: usize) -> Result<(), FrameError> {
    if width == 0 || height == 0 || width > MAX_SIDE_PX || height > MAX_SIDE_PX {
        return Err(FrameError::BadSize);
    }
    let expected = width * height; // both <= 2^14: cannot overflow u32
    if len != expected as usize {
        return Err(FrameError::LengthMismatch { expected, found: u32::try_from(len).unwrap_or(u32::MAX) });
    }
    Ok(())
}

/// Depths outside this range are treated as "no data" unless the caller narrows it.
pub const DEFAULT_DEPTH_RANGE_M: (f32, f32) = (0.05, 200.0);

impl<'a> DepthFrame<'a> {
    /// Integer depth with `units_per_m` units per metre (1000 = millimetres), row-major.
    pub fn from_u16(width: u32, height: u32, data: &'a [u16], units_per_m: f32) -> Result<Self, FrameError> {
        check_len(width, height, data.len())?;
        if !units_per_m.is_finite() || !(units_per_m > 0.0) {
            return Err(FrameError::BadDepthScale);
        }
        let (min_m, max_m) = DEFAULT_DEPTH_RANGE_M;
        Ok(Self { width, height, data: DepthData::U16 { data, m_per_unit: 1.0 / units_per_m }, min_m, max_m })
    }

    /// Floating-point depth in metres, row-major.
    pub fn from_f32_m(width: u32, height: u32, data: &'a [f32]) -> Result<Self, FrameError> {
        check_len(width, height, data.len())?;
        let (min_m, max_m) = DEFAULT_DEPTH_RANGE_M;
        Ok(Self { width, height, data: DepthData::F32 { data }, min_m, max_m })
    }

    /// Narrows the usable depth range (a camera's rated range); samples outside count as no data.
    pub fn with_range_m(mut self, min_m: f32, max_m: f32) -> Result<Self, FrameError> {
        if !min_m.is_finite() || !max_m.is_finite() || !(min_m > 0.0) || !(max_m > min_m) {
            return Err(FrameError::BadDepthRange);
        }
        self.min_m = min_m;
        self.max_m = max_m;
        Ok(self)
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }
    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// Depth at row-major index `i` in metres, or `None` for no data (also for an index out of range).
    #[inline]
    pub fn depth_m(&self, i: usize) -> Option<f32> {
        let z = match self.data {
            DepthData::U16 { data, m_per_unit } => {
                let raw = *data.get(i)?;
                if raw == 0 {
                    return None;
                }
                f32::from(raw) * m_per_unit
            }
            DepthData::F32 { data } => *data.get(i)?,
        };
        if z >= self.min_m && z <= self.max_m { Some(z) } else { None }
    }

    /// Number of pixels with usable depth.
    pub fn valid_count(&self) -> u32 {
        let n = self.width as usize * self.height as usize;
        (0..n).filter(|&i| self.depth_m(i).is_some()).count() as u32
    }
}

#[derive(Debug, Clone, Copy)]
enum MaskData<'a> {
    U8(&'a [u8]),
    U16(&'a [u16]),
    /// No instance mask: every pixel is background (heaps come from elsewhere, or none).
    Empty,
}

/// Instance mask: 0 = background (ground), k = heap k. Borrowed.
#[derive(Debug, Clone, Copy)]
pub struct Mask<'a> {
    width: u32,
    height: u32,
    data: MaskData<'a>,
}

impl<'a> Mask<'a> {
    /// 8-bit instance ids, row-major.
    pub fn from_u8(width: u32, height: u32, data: &'a [u8]) -> Result<Self, FrameError> {
        check_len(width, height, data.len())?;
        Ok(Self { width, height, data: MaskData::U8(data) })
    }
    /// 16-bit instance ids, row-major.
    pub fn from_u16(width: u32, height: u32, data: &'a [u16]) -> Result<Self, FrameError> {
        check_len(width, height, data.len())?;
        Ok(Self { width, height, data: MaskData::U16(data) })
    }
    /// All background.
    pub fn empty(width: u32, height: u32) -> Result<Self, FrameError> {
        check_len(width, height, width as usize * height as usize)?;
        Ok(Self { width, height, data: MaskData::Empty })
    }

    /// Instance id at row-major index `i` (0 outside the image).
    #[inline]
    pub fn id(&self, i: usize) -> u16 {
        match self.data {
            MaskData::U8(d) => d.get(i).map_or(0, |&x| u16::from(x)),
            MaskData::U16(d) => d.get(i).copied().unwrap_or(0),
            MaskData::Empty => 0,
        }
    }

    /// The pixel rectangle holding every pixel of instance `id`, or `None` if it has none.
    pub fn bbox(&self, id: u16) -> Option<PixelRect> {
        fn scan<T: Copy + PartialEq>(rows: core::slice::ChunksExact<'_, T>, id: T) -> Option<PixelRect> {
            let mut r: Option<PixelRect> = None;
            for (v, row) in (0u32..).zip(rows) {
                // Most rows hold no pixel of the heap: `contains` skips them at memchr speed for u8.
                if !row.contains(&id) {
                    continue;
                }
                let (Some(first), Some(last)) = (row.iter().position(|&x| x == id), row.iter().rposition(|&x| x == id))
                else {
                    continue;
                };
                let (first, last) = (first as u32, last as u32 + 1);
                r = Some(match r {
                    None => PixelRect { u0: first, v0: v, u1: last, v1: v + 1 },
                    Some(b) => PixelRect { u0: b.u0.min(first), v0: b.v0, u1: b.u1.max(last), v1: v + 1 },
                });
            }
            r
        }
        let w = self.width as usize;
        match self.data {
            MaskData::U8(d) => u8::try_from(id).ok().and_then(|id| scan(d.chunks_exact(w), id)),
            MaskData::U16(d) => scan(d.chunks_exact(w), id),
            MaskData::Empty => (id == 0).then_some(PixelRect { u0: 0, v0: 0, u1: self.width, v1: self.height }),
        }
    }

    /// Distinct non-zero ids in increasing order, as many as fit in `N`.
    pub fn ids<const N: usize>(&self) -> heapless::Vec<u16, N> {
        let mut seen: heapless::Vec<u16, N> = heapless::Vec::new();
        let mut last = 0u16;
        let n = self.width as usize * self.height as usize;
        for i in 0..n {
            let id = self.id(i);
            if id == 0 || id == last {
                continue;
            }
            last = id;
            if !seen.contains(&id) {
                // A full list keeps the ids it has; callers size N for the heaps they can measure.
                let _ = seen.push(id);
            }
        }
        seen.sort_unstable();
        seen
    }
}

/// A half-open pixel rectangle `[u0, u1) x [v0, v1)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct PixelRect {
    /// First column.
    pub u0: u32,
    /// First row.
    pub v0: u32,
    /// One past the last column.
    pub u1: u32,
    /// One past the last row.
    pub v1: u32,
}

impl PixelRect {
    /// Grows the rectangle by `du`, `dv` pixels on each side, clipped to a `width` x `height` image.
    pub fn grown(self, du: u32, dv: u32, width: u32, height: u32) -> Self {
        Self {
            u0: self.u0.saturating_sub(du),
            v0: self.v0.saturating_sub(dv),
            u1: self.u1.saturating_add(du).min(width),
            v1: self.v1.saturating_add(dv).min(height),
        }
    }
    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.u1.saturating_sub(self.u0)
    }
    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.v1.saturating_sub(self.v0)
    }
}

/// One validated view: depth, mask and camera of the same size.
#[derive(Debug, Clone, Copy)]
pub struct Observation<'a> {
    camera: Intrinsics,
    depth: DepthFrame<'a>,
    mask: Mask<'a>,
}

impl<'a> Observation<'a> {
    /// Checks that all three describe the same image and that some depth is usable.
    pub fn new(camera: Intrinsics, depth: DepthFrame<'a>, mask: Mask<'a>) -> Result<Self, FrameError> {
        if depth.width != camera.width()
            || depth.height != camera.height()
            || mask.width != camera.width()
            || mask.height != camera.height()
        {
            return Err(FrameError::SizeMismatch);
        }
        let n = depth.width as usize * depth.height as usize;
        if !(0..n).any(|i| depth.depth_m(i).is_some()) {
            return Err(FrameError::NoDepth);
        }
        Ok(Self { camera, depth, mask })
    }
    /// The camera.
    pub fn camera(&self) -> &Intrinsics {
        &self.camera
    }
    /// The depth image.
    pub fn depth(&self) -> &DepthFrame<'a> {
        &self.depth
    }
    /// The instance mask.
    pub fn mask(&self) -> &Mask<'a> {
        &self.mask
    }
    /// Image width.
    pub fn width(&self) -> u32 {
        self.camera.width()
    }
    /// Image height.
    pub fn height(&self) -> u32 {
        self.camera.height()
    }

    /// Copies columns `u0..u0 + depth.len()` of row `v` into `depth` (metres; 0 = no data) and `ids`
    /// (clipped to the image; returns how many were filled). A plain copy loop the compiler vectorises.
    #[inline]
    pub(crate) fn row_chunk(&self, v: u32, u0: u32, depth: &mut [f32], ids: &mut [u16]) -> usize {
        let w = self.width();
        if v >= self.height() || u0 >= w {
            return 0;
        }
        let n = depth.len().min(ids.len()).min((w - u0) as usize);
        let a = v as usize * w as usize + u0 as usize;
        let (lo, hi) = (self.depth.min_m, self.depth.max_m);
        let keep = |z: f32| if z >= lo && z <= hi { z } else { 0.0 };
        match self.depth.data {
            DepthData::U16 { data, m_per_unit } => {
                for (o, &raw) in depth.iter_mut().zip(data.get(a..a + n).unwrap_or(&[])) {
                    // raw 0 maps to 0.0, which `keep` rejects (lo > 0).
                    *o = keep(f32::from(raw) * m_per_unit);
                }
            }
            DepthData::F32 { data } => {
                for (o, &z) in depth.iter_mut().zip(data.get(a..a + n).unwrap_or(&[])) {
                    *o = keep(z);
                }
            }
        }
        match self.mask.data {
            MaskData::U8(m) => ids.iter_mut().zip(m.get(a..a + n).unwrap_or(&[])).for_each(|(o, &x)| *o = u16::from(x)),
            MaskData::U16(m) => ids.iter_mut().zip(m.get(a..a + n).unwrap_or(&[])).for_each(|(o, &x)| *o = x),
            MaskData::Empty => ids.iter_mut().take(n).for_each(|o| *o = 0),
        }
        n
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validates_sizes_and_data() {
        let d = [0u16; 6];
        assert_eq!(
            DepthFrame::from_u16(2, 2, &d, 1000.0).unwrap_err(),
            FrameError::LengthMismatch { expected: 4, found: 6 }
        );
        assert_eq!(DepthFrame::from_u16(3, 2, &d, 0.0).unwrap_err(), FrameError::BadDepthScale);
        let f = DepthFrame::from_u16(3, 2, &d, 1000.0).unwrap();
        let m = Mask::empty(3, 2).unwrap();
        let k = Intrinsics::new(3, 2, 2.0, 2.0, 1.5, 1.0).unwrap();
        assert_eq!(Observation::new(k, f, m).unwrap_err(), FrameError::NoDepth);
        let k2 = Intrinsics::new(4, 2, 2.0, 2.0, 1.5, 1.0).unwrap();
        assert_eq!(Observation::new(k2, f, m).unwrap_err(), FrameError::SizeMismatch);
        let z = [f32::NAN, -1.0, f32::INFINITY, 1.0, 0.0, 3.0];
        let f = DepthFrame::from_f32_m(3, 2, &z).unwrap();
        assert_eq!(f.valid_count(), 2);
        assert!(Observation::new(k, f, m).is_ok());
    }

    #[test]
    fn mask_ids_and_bbox() {
        let m = [0u8, 2, 2, 0, 1, 0];
        let mask = Mask::from_u8(3, 2, &m).unwrap();
        assert_eq!(mask.ids::<4>().as_slice(), &[1, 2]);
        assert_eq!(mask.bbox(2), Some(PixelRect { u0: 1, v0: 0, u1: 3, v1: 1 }));
        assert_eq!(mask.bbox(9), None);
    }
}
