//! The site log: one append-only file of JSON lines per site, each line a record with its own CRC-32,
//! written so that a crash or power loss mid-write loses at most the record being written.
//!
//! ```text
//! {"record":{"type":"measurement",...},"crc32":"1c291ca3"}
//! ```
//!
//! Appends go out as whole lines in one `write` on a file opened for appending, then `fsync`; an append
//! has happened only when that returns. A torn last line (no newline: the write was cut short by a
//! crash or power loss) is therefore a record that was never acknowledged: reading skips it, and the
//! next append cuts it off before writing, so it can never glue onto a good record. A line whose CRC
//! does not match (a bit flipped on the card) is skipped and counted, never half-trusted.

use super::Record;
use anyhow::{Context, Result};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::Path;

const PREFIX: &str = "{\"record\":";
const CRC_KEY: &str = ",\"crc32\":\"";

/// CRC-32 (IEEE 802.3, as zlib and PNG use), bitwise: site logs are small.
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in bytes {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 != 0 { (c >> 1) ^ 0xEDB8_8320 } else { c >> 1 };
        }
    }
    !c
}

/// One record as its log line (newline included).
pub fn line(r: &Record) -> Result<String> {
    line_of(r)
}

/// Anything as a line of the log's framing (the spool's hovers too).
pub fn line_of<T: serde::Serialize>(r: &T) -> Result<String> {
    let body = serde_json::to_string(r)?;
    Ok(format!("{PREFIX}{body}{CRC_KEY}{:08x}\"}}\n", crc32(body.as_bytes())))
}

/// Appends `records` to the log at `path` (created if missing) and makes them durable.
pub fn append(path: &Path, records: &[Record]) -> Result<()> {
    let mut text = String::new();
    for r in records {
        text += &line(r)?;
    }
    append_lines(path, &text)
}

/// Appends whole lines (each ending in a newline) to the file at `path`, created if missing, in one
/// write after cutting off a torn tail, then makes them durable.
pub fn append_lines(path: &Path, text: &str) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .read(true)
        .open(path)
        .with_context(|| format!("opening site log {}", path.display()))?;
    // A torn last line from an earlier crash: cut it off, so this append starts on a line of its own.
    // Only the last byte is read unless the tail is torn (the log is read whole only then).
    let len = f.metadata()?.len();
    let mut last = [b'\n'];
    if len > 0 {
        f.seek(SeekFrom::Start(len - 1))?;
        f.read_exact(&mut last)?;
    }
    if last[0] != b'\n' {
        let bytes = std::fs::read(path).with_context(|| format!("reading site log {}", path.display()))?;
        let keep = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
        f.set_len(keep as u64).with_context(|| format!("cutting the torn tail of {}", path.display()))?;
    }
    f.write_all(text.as_bytes()).with_context(|| format!("writing site log {}", path.display()))?;
    f.sync_data().with_context(|| format!("syncing site log {}", path.display()))?;
    Ok(())
}

/// What reading a log found.
#[derive(Debug, Default)]
pub struct Contents {
    pub records: Vec<Record>,
    /// Lines skipped: checksum mismatch or not a record.
    pub corrupt: usize,
    /// A last line without its newline (a write cut short), skipped.
    pub torn: bool,
}

/// Parses a log's bytes.
pub fn parse(bytes: &[u8]) -> Contents {
    let mut out = Contents::default();
    let text = String::from_utf8_lossy(bytes);
    let mut lines: Vec<&str> = text.split('\n').collect();
    // After the last newline: empty for a clean log, a torn record otherwise.
    if let Some(tail) = lines.pop()
        && !tail.is_empty()
    {
        out.torn = true;
    }
    for l in lines.into_iter().filter(|l| !l.trim().is_empty()) {
        match decode(l) {
            Some(r) => out.records.push(r),
            None => out.corrupt += 1,
        }
    }
    out
}

fn decode(l: &str) -> Option<Record> {
    decode_of(l)
}

/// A line of the log's framing, if whole and its CRC matches.
pub fn decode_of<T: serde::de::DeserializeOwned>(l: &str) -> Option<T> {
    let rest = l.strip_prefix(PREFIX)?;
    let at = rest.rfind(CRC_KEY)?;
    let (body, tail) = rest.split_at(at);
    let hex = tail.strip_prefix(CRC_KEY)?.strip_suffix("\"}")?;
    let want = u32::from_str_radix(hex, 16).ok()?;
    if hex.len() != 8 || crc32(body.as_bytes()) != want {
        return None;
    }
    serde_json::from_str(body).ok()
}

/// Reads the log at `path`; a missing file is an empty site.
pub fn read(path: &Path) -> Result<Contents> {
    // A device or a folder is no log (reading /dev/zero or /dev/full would never end).
    if let Ok(m) = std::fs::metadata(path)
        && !m.is_file()
    {
        return Err(talus_data::InputError(format!("{}: not a site log (not a regular file)", path.display())).into());
    }
    match std::fs::read(path) {
        Ok(b) => Ok(parse(&b)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Contents::default()),
        Err(e) => Err(e).with_context(|| format!("reading site log {}", path.display())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_matches_the_standard_check_value() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    }
}
