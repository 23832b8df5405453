//! MAVLink framing without I/O: bytes in, checked frames out (v1 and v2, garbage skipped, unknown
//! messages and enum values counted and dropped), and frames out with our sequence numbers and, with a
//! key, MAVLink 2 signatures whose timestamps come from the caller's clock (so a replay signs alike).

use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message};
use sha2::{Digest, Sha256};
use talus_data::wire::{IFLAG_SIGNED, V1_STX, V2_STX, frame_len};

/// A checked, decoded frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub version: MavlinkVersion,
    pub system_id: u8,
    pub component_id: u8,
    pub sequence: u8,
    pub signed: bool,
    pub msg: MavMessage,
    /// The frame's bytes as received (recordings keep them).
    pub raw: Vec<u8>,
}

/// What the decoder saw besides good frames.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecodeStats {
    pub frames: u64,
    /// Bytes skipped while looking for a frame start.
    pub garbage_bytes: u64,
    pub bad_crc: u64,
    /// A message id this dialect lacks, or a payload with an enum value it lacks.
    pub undecodable: u64,
    /// Signed frames whose signature did not match our key (or replayed timestamps).
    pub bad_signature: u64,
    /// Unsigned (or MAVLink 1) frames dropped because the link requires signatures.
    pub unsigned_dropped: u64,
}

/// MAVLink 2 signing: a 32-byte key, our link id, and whether unsigned frames are accepted.
#[derive(Clone)]
pub struct Signing {
    pub key: [u8; 32],
    pub link_id: u8,
    pub accept_unsigned: bool,
}

impl std::fmt::Debug for Signing {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Never print the key.
        write!(f, "Signing {{ link_id: {}, accept_unsigned: {} }}", self.link_id, self.accept_unsigned)
    }
}

impl Signing {
    /// Loads a key file (see [`Signing::key_from_file_bytes`]) for our `link_id`.
    pub fn load(path: &std::path::Path, link_id: u8, accept_unsigned: bool) -> Result<Signing, talus_data::InputError> {
        let bytes = std::fs::read(path)
            .map_err(|e| talus_data::InputError::at(path, format!("cannot read the signing key: {e}")))?;
        let key = Signing::key_from_file_bytes(&bytes).map_err(|e| talus_data::InputError::at(path, e))?;
        Ok(Signing { key, link_id, accept_unsigned })
    }

    /// Reads a key file: 32 raw bytes, or 64 hex digits (whitespace ignored).
    pub fn key_from_file_bytes(bytes: &[u8]) -> Result<[u8; 32], String> {
        if bytes.len() == 32 {
            let mut k = [0u8; 32];
            k.copy_from_slice(bytes);
            return Ok(k);
        }
        let text: String = String::from_utf8_lossy(bytes).chars().filter(|c| !c.is_whitespace()).collect();
        if text.len() != 64 || !text.chars().all(|c| c.is_ascii_hexdigit()) {
            return Err(format!("a signing key is 32 raw bytes or 64 hex digits; this file has {} bytes", bytes.len()));
        }
        let mut k = [0u8; 32];
        for (i, b) in k.iter_mut().enumerate() {
            *b = u8::from_str_radix(&text[2 * i..2 * i + 2], 16).map_err(|e| e.to_string())?;
        }
        Ok(k)
    }
}

/// MAVLink's signing clock: 10 us units since 2015-01-01 00:00 UTC.
pub fn signing_timestamp(unix_us: u64) -> u64 {
    const EPOCH_2015_US: u64 = 1_420_070_400_000_000;
    unix_us.saturating_sub(EPOCH_2015_US) / 10
}

fn signature(key: &[u8; 32], frame_without_sig_value: &[u8]) -> [u8; 6] {
    let mut h = Sha256::new();
    h.update(key);
    h.update(frame_without_sig_value);
    let d = h.finalize();
    let mut out = [0u8; 6];
    out.copy_from_slice(&d[..6]);
    out
}

/// A new signed stream may start at most this far behind our timestamp: one minute, in 10 us units.
pub const SIGNING_WINDOW_TS: u64 = 6_000_000;

/// What MAVLink 2 signing must remember across a restart so that a recorded frame cannot be replayed:
/// the last accepted timestamp of every stream (`link/system/component`) and the newest timestamp
/// seen or sent (our own timestamp never goes back below it).
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SigningState {
    pub newest_ts: u64,
    pub streams: std::collections::BTreeMap<String, u64>,
}

/// Splits a byte stream into checked frames. Keeps partial frames between calls.
#[derive(Default)]
pub struct Decoder {
    buf: Vec<u8>,
    pub stats: DecodeStats,
    signing: Option<Signing>,
    /// Last accepted signature timestamp per (link id, system, component), and our own timestamp:
    /// replays are refused (see [`SigningState`]).
    state: SigningState,
    /// Our clock, as a signing timestamp (10 us since 2015), when the caller gave it.
    now_ts: u64,
}

impl Decoder {
    pub fn new(signing: Option<Signing>) -> Self {
        Self { signing, ..Self::default() }
    }

    /// A decoder that goes on from a stored [`SigningState`] (after a restart).
    pub fn with_state(signing: Option<Signing>, state: SigningState) -> Self {
        Self { signing, state, ..Self::default() }
    }

    /// What a restart must keep to refuse replays.
    pub fn signing_state(&self) -> &SigningState {
        &self.state
    }

    /// Feeds bytes that arrived at `unix_us` (our clock) and returns the frames they complete. A
    /// signed frame of a stream not seen before must be at most a minute behind our timestamp.
    pub fn push_at(&mut self, unix_us: u64, bytes: &[u8]) -> Vec<Frame> {
        self.now_ts = signing_timestamp(unix_us);
        self.push(bytes)
    }

    /// Feeds bytes and returns the frames they complete.
    pub fn push(&mut self, bytes: &[u8]) -> Vec<Frame> {
        self.buf.extend_from_slice(bytes);
        let mut out = Vec::new();
        let mut p = 0usize;
        loop {
            let Some(start) = self.buf[p..].iter().position(|&b| b == V1_STX || b == V2_STX) else {
                self.stats.garbage_bytes += (self.buf.len() - p) as u64;
                p = self.buf.len();
                break;
            };
            self.stats.garbage_bytes += start as u64;
            p += start;
            let rest = &self.buf[p..];
            // MAVLink 2 defines one incompatibility flag (signed); anything else is not a frame start,
            // and waiting for the length it claims would stall the stream.
            if rest[0] == V2_STX && rest.len() >= 3 && rest[2] & !IFLAG_SIGNED != 0 {
                p += 1;
                self.stats.garbage_bytes += 1;
                continue;
            }
            let Some(len) = frame_len(rest) else { break };
            if rest.len() < len {
                break;
            }
            let frame = rest[..len].to_vec();
            match self.check(&frame) {
                Ok(Some(f)) => {
                    self.stats.frames += 1;
                    out.push(f);
                    p += len;
                }
                Ok(None) => p += len,
                // Not a frame after all: the start byte was payload; resynchronise one byte later.
                Err(()) => p += 1,
            }
        }
        self.buf.drain(..p);
        // A burst of garbage must not grow the buffer without bound.
        if self.buf.len() > 4096 {
            let drop = self.buf.len() - 280;
            self.stats.garbage_bytes += drop as u64;
            self.buf.drain(..drop);
        }
        out
    }

    /// Ok(Some) a good frame, Ok(None) a well-formed frame we drop (counted), Err a false start.
    fn check(&mut self, f: &[u8]) -> Result<Option<Frame>, ()> {
        let (version, payload_at, plen, msgid, sys, comp, seq) = if f[0] == V2_STX {
            (
                MavlinkVersion::V2,
                10usize,
                usize::from(f[1]),
                u32::from_le_bytes([f[7], f[8], f[9], 0]),
                f[5],
                f[6],
                f[4],
            )
        } else {
            (MavlinkVersion::V1, 6, usize::from(f[1]), u32::from(f[5]), f[3], f[4], f[2])
        };
        let crc_at = payload_at + plen;
        let crc = u16::from_le_bytes([f[crc_at], f[crc_at + 1]]);
        if MavMessage::default_message_from_id(msgid).is_none() {
            // An id outside the dialect has no CRC extra to check: skip the frame as framed.
            self.stats.undecodable += 1;
            return Ok(None);
        }
        if mavlink::calculate_crc(&f[1..crc_at], MavMessage::extra_crc(msgid)) != crc {
            self.stats.bad_crc += 1;
            return Err(());
        }
        let signed = version == MavlinkVersion::V2 && f[2] & IFLAG_SIGNED != 0;
        if let Some(s) = &self.signing {
            if signed {
                let sig_at = crc_at + 2;
                let link = f[sig_at];
                let mut ts_bytes = [0u8; 8];
                ts_bytes[..6].copy_from_slice(&f[sig_at + 1..sig_at + 7]);
                let ts = u64::from_le_bytes(ts_bytes);
                let ok = signature(&s.key, &f[..sig_at + 7]) == f[sig_at + 7..sig_at + 13];
                let key = format!("{link}/{sys}/{comp}");
                // Our timestamp: the larger of our clock and the newest we ever accepted or stored.
                let ours = self.now_ts.max(self.state.newest_ts);
                let fresh = match self.state.streams.get(&key) {
                    Some(&last) => ts > last,
                    None => ts + SIGNING_WINDOW_TS >= ours,
                };
                if !(ok && fresh) {
                    self.stats.bad_signature += 1;
                    return Ok(None);
                }
                self.state.streams.insert(key, ts);
                self.state.newest_ts = self.state.newest_ts.max(ts);
            } else if !s.accept_unsigned {
                self.stats.unsigned_dropped += 1;
                return Ok(None);
            }
        }
        match MavMessage::parse(version, msgid, &f[payload_at..crc_at]) {
            Ok(msg) => Ok(Some(Frame {
                version,
                system_id: sys,
                component_id: comp,
                sequence: seq,
                signed,
                msg,
                raw: f.to_vec(),
            })),
            Err(_) => {
                self.stats.undecodable += 1;
                Ok(None)
            }
        }
    }
}

/// Serialises our frames: one sequence counter per link, MAVLink 2, signed with a key.
pub struct Encoder {
    pub system_id: u8,
    pub component_id: u8,
    seq: u8,
    signing: Option<Signing>,
    last_ts: u64,
}

impl Encoder {
    pub fn new(system_id: u8, component_id: u8, signing: Option<Signing>) -> Self {
        Self { system_id, component_id, seq: 0, signing, last_ts: 0 }
    }

    /// Our timestamps go on above `ts` (the newest of a stored [`SigningState`]).
    pub fn resume_after(&mut self, ts: u64) {
        self.last_ts = self.last_ts.max(ts);
    }

    /// The last signature timestamp we sent.
    pub fn last_ts(&self) -> u64 {
        self.last_ts
    }

    /// One frame; `unix_us` is the caller's clock (used only for signature timestamps).
    pub fn encode(&mut self, msg: &MavMessage, unix_us: u64) -> Vec<u8> {
        let header =
            MavHeader { system_id: u32::from(self.system_id), component_id: self.component_id, sequence: self.seq };
        self.seq = self.seq.wrapping_add(1);
        let mut raw = MAVLinkV2MessageRaw::new();
        match &self.signing {
            None => {
                raw.serialize_message(header, msg);
                raw.raw_bytes().to_vec()
            }
            Some(s) => {
                raw.serialize_message_for_signing(header, msg);
                // Timestamps must rise strictly per stream, even within one 10 us tick.
                let ts = signing_timestamp(unix_us).max(self.last_ts + 1);
                self.last_ts = ts;
                let mut bytes = raw.raw_bytes().to_vec();
                let sig_at = bytes.len() - 13;
                bytes[sig_at] = s.link_id;
                bytes[sig_at + 1..sig_at + 7].copy_from_slice(&ts.to_le_bytes()[..6]);
                let sig = signature(&s.key, &bytes[..sig_at + 7]);
                bytes[sig_at + 7..].copy_from_slice(&sig);
                bytes
            }
        }
    }
}

/// A STATUSTEXT split into <= 50-character chunks sharing `id` (MAVLink 2 extension fields); a text
/// that fits is one message with id 0, as QGroundControl expects.
pub fn statustext(severity: mavlink::dialects::common::MavSeverity, text: &str, id: u16) -> Vec<MavMessage> {
    use mavlink::dialects::common::STATUSTEXT_DATA;
    let bytes = text.as_bytes();
    if bytes.len() <= 50 {
        return vec![MavMessage::STATUSTEXT(STATUSTEXT_DATA { severity, text: text.into(), id: 0, chunk_seq: 0 })];
    }
    // Split on character boundaries so no chunk carries half a UTF-8 sequence.
    let mut chunks = Vec::new();
    let mut cur = String::new();
    for ch in text.chars() {
        if cur.len() + ch.len_utf8() > 50 {
            chunks.push(std::mem::take(&mut cur));
        }
        cur.push(ch);
    }
    chunks.push(cur);
    let n = chunks.len();
    let last_full = chunks.last().is_some_and(|c| c.len() == 50);
    let mut out: Vec<MavMessage> = chunks
        .into_iter()
        .enumerate()
        .map(|(i, c)| {
            MavMessage::STATUSTEXT(STATUSTEXT_DATA { severity, text: c.as_str().into(), id, chunk_seq: i as u8 })
        })
        .collect();
    // A last chunk of exactly 50 bytes has no terminator: an empty chunk ends the text.
    if last_full {
        out.push(MavMessage::STATUSTEXT(STATUSTEXT_DATA { severity, text: "".into(), id, chunk_seq: n as u8 }));
    }
    out
}

/// COMMAND_ACK for `command`, addressed back to its sender.
pub fn command_ack(
    command: mavlink::dialects::common::MavCmd,
    result: mavlink::dialects::common::MavResult,
    to_system: u8,
    to_component: u8,
) -> MavMessage {
    MavMessage::COMMAND_ACK(mavlink::dialects::common::COMMAND_ACK_DATA {
        command,
        result,
        progress: 0,
        result_param2: 0,
        target_system: to_system,
        target_component: to_component,
    })
}

/// COMMAND_LONG with the first two parameters (the rest 0), as every command here needs at most two.
pub fn command_long(
    command: mavlink::dialects::common::MavCmd,
    params: [f32; 2],
    target_system: u8,
    target_component: u8,
    confirmation: u8,
) -> MavMessage {
    MavMessage::COMMAND_LONG(mavlink::dialects::common::COMMAND_LONG_DATA {
        param1: params[0],
        param2: params[1],
        param3: 0.0,
        param4: 0.0,
        param5: 0.0,
        param6: 0.0,
        param7: 0.0,
        command,
        target_system,
        target_component,
        confirmation,
    })
}
