//! MAVLink framing, the one parser of frame boundaries: where a v1 or v2 frame starts, how long it is,
//! who sent it; and the tlog layout (each record an 8-byte big-endian microsecond timestamp, then one
//! raw frame) read record by record. The flight codec, the tlog reader and the recorder all split
//! bytes here, so a torn, truncated or garbage log reads the same everywhere and never hangs.

/// MAVLink 1 start byte.
pub const V1_STX: u8 = 0xFE;
/// MAVLink 2 start byte.
pub const V2_STX: u8 = 0xFD;
/// MAVLink 2 incompatibility flag: the frame carries a 13-byte signature.
pub const IFLAG_SIGNED: u8 = 0x01;

/// Length of the frame starting at `b[0]` (v1 or v2, signature included), once its header is in.
pub fn frame_len(b: &[u8]) -> Option<usize> {
    match *b.first()? {
        V2_STX => {
            let len = usize::from(*b.get(1)?);
            let signed = b.get(2)? & IFLAG_SIGNED != 0;
            Some(10 + len + 2 + if signed { 13 } else { 0 })
        }
        V1_STX => Some(6 + usize::from(*b.get(1)?) + 2),
        _ => None,
    }
}

/// The component id of a whole frame.
pub fn frame_component(f: &[u8]) -> u8 {
    match f.first() {
        Some(&V2_STX) => f.get(6).copied().unwrap_or(0),
        _ => f.get(4).copied().unwrap_or(0),
    }
}

/// One tlog record: when it was logged (microseconds; UTC for QGroundControl and MAVProxy logs, our
/// tick clock for recordings) and the frame's bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TlogRecord<'a> {
    pub t_us: u64,
    pub frame: &'a [u8],
}

/// Reads a tlog record by record. A place that holds no whole frame (garbage, a torn record) is
/// skipped to the next start byte and counted; the reader always moves forward, so any input ends.
#[derive(Debug, Clone)]
pub struct TlogReader<'a> {
    bytes: &'a [u8],
    at: usize,
    /// Places skipped because they held no whole frame.
    pub skipped: usize,
}

impl<'a> TlogReader<'a> {
    pub fn new(bytes: &'a [u8]) -> Self {
        Self { bytes, at: 0, skipped: 0 }
    }
}

impl<'a> Iterator for TlogReader<'a> {
    type Item = TlogRecord<'a>;

    fn next(&mut self) -> Option<TlogRecord<'a>> {
        let b = self.bytes;
        while self.at + 8 < b.len() {
            let p = self.at;
            let frame = &b[p + 8..];
            if let Some(n) = frame_len(frame).filter(|&n| n <= frame.len()) {
                self.at = p + 8 + n;
                let mut t = [0u8; 8];
                t.copy_from_slice(&b[p..p + 8]);
                return Some(TlogRecord { t_us: u64::from_be_bytes(t), frame: &frame[..n] });
            }
            // Not at a record: the next record's frame starts at the next start byte after this one.
            self.skipped += 1;
            match b[p + 9..].iter().position(|&c| c == V1_STX || c == V2_STX) {
                Some(k) => self.at = p + 1 + k,
                None => self.at = b.len(),
            }
        }
        None
    }
}
