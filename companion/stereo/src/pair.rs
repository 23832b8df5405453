//! A stereo pair as a side-by-side camera delivers it, before rectification.

/// Unrectified 8-bit grey images of both eyes.
pub struct StereoPair {
    pub width: u32,
    pub height: u32,
    pub left: Vec<u8>,
    pub right: Vec<u8>,
}

impl StereoPair {
    /// Both eyes side by side as BGR (what a UVC stereo camera delivers after YUYV conversion).
    pub fn side_by_side_bgr(&self) -> Vec<u8> {
        let w = self.width as usize;
        let mut out = Vec::with_capacity(self.left.len() * 6);
        for (l, r) in self.left.chunks_exact(w).zip(self.right.chunks_exact(w)) {
            for &g in l.iter().chain(r) {
                out.extend_from_slice(&[g, g, g]);
            }
        }
        out
    }
}
