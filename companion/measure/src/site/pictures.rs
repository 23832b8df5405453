//! Each survey's report picture, kept with its site so the office sees what the camera saw: beside a
//! JSONL log in a folder of its own (`site.jsonl` keeps `site.pictures/KEY.png`), in a PostgreSQL
//! store in a table beside the records. A picture is named by a digest of its survey's flight and
//! time, so it is found from the record, never from a file name a person chose, and syncing it twice
//! stores it once.
//! The log stays the record of truth: a picture is written after its survey is filed, and a missing
//! picture is a survey shown without one.

use super::{Survey, pg};

use anyhow::{Context, Result};
use std::collections::HashSet;
use std::path::{Path, PathBuf};

/// A survey's picture key: the first 16 hex digits of the SHA-256 of its flight and time (a survey's
/// identity: one hover a flight at a time). Not of the whole record, whose decimals need not read back
/// bit for bit.
pub fn key(s: &Survey) -> String {
    key_of(&s.flight, s.t_us)
}

/// The key of the survey of `flight` at `t_us`.
pub fn key_of(flight: &str, t_us: u64) -> String {
    use sha2::{Digest, Sha256};
    let d = Sha256::digest(format!("{flight}\n{t_us}").as_bytes());
    d.iter().take(8).map(|b| format!("{b:02x}")).collect()
}

/// The folder a JSONL log keeps its pictures in.
pub fn folder(log: &Path) -> PathBuf {
    log.with_extension("pictures")
}

fn valid(key: &str) -> bool {
    key.len() == 16 && key.bytes().all(|b| b.is_ascii_hexdigit())
}

/// Stores `png` as the picture of the survey `key` in the store at `store`.
pub fn put(store: &Path, key: &str, png: &[u8]) -> Result<()> {
    anyhow::ensure!(valid(key), "{key:?} is not a survey's picture key");
    if let Some(url) = store.to_str().filter(|s| pg::is_url(s)) {
        return pg::PgSite::parse(url)?.put_picture(key, png);
    }
    let dir = folder(store);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    // Through a temporary file: a crash never leaves half a picture under a survey's name.
    let (tmp, path) = (dir.join(format!(".{key}.tmp")), dir.join(format!("{key}.png")));
    let mut f = std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    std::io::Write::write_all(&mut f, png).with_context(|| format!("writing {}", tmp.display()))?;
    f.sync_all().with_context(|| format!("syncing {}", tmp.display()))?;
    std::fs::rename(&tmp, &path).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// The picture of survey `key`, if the store has one.
pub fn get(store: &Path, key: &str) -> Result<Option<Vec<u8>>> {
    if !valid(key) {
        return Ok(None);
    }
    if let Some(url) = store.to_str().filter(|s| pg::is_url(s)) {
        return pg::PgSite::parse(url)?.picture(key);
    }
    match std::fs::read(folder(store).join(format!("{key}.png"))) {
        Ok(b) => Ok(Some(b)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(e).with_context(|| format!("reading a picture of {}", store.display())),
    }
}

/// The keys of every picture the store has.
pub fn keys(store: &Path) -> Result<HashSet<String>> {
    if let Some(url) = store.to_str().filter(|s| pg::is_url(s)) {
        return pg::PgSite::parse(url)?.picture_keys();
    }
    let dir = folder(store);
    let entries = match std::fs::read_dir(&dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(HashSet::new()),
        Err(e) => return Err(e).with_context(|| format!("reading {}", dir.display())),
    };
    Ok(entries
        .filter_map(|e| e.ok())
        .filter_map(|e| e.file_name().to_str().and_then(|n| n.strip_suffix(".png")).map(str::to_string))
        .filter(|k| valid(k))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A picture put under a survey's key reads back; an unknown or malformed key has none; keys lists
    /// what was put.
    #[test]
    fn pictures_are_kept_beside_a_log_under_their_surveys_key() {
        let dir = std::env::temp_dir().join(format!("talus-pictures-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let log = dir.join("yard.jsonl");
        let s = Survey {
            t_us: 1,
            flight: "f".into(),
            source: "d".into(),
            offset_m: [0.0, 0.0],
            registration: 1.0,
            view_m: vec![],
        };
        let k = key(&s);
        assert_eq!(k.len(), 16);
        assert_eq!(get(&log, &k).unwrap(), None);
        assert_eq!(key_of(&s.flight, s.t_us), k);
        put(&log, &k, b"\x89PNG fake").unwrap();
        assert_eq!(get(&log, &k).unwrap().as_deref(), Some(&b"\x89PNG fake"[..]));
        assert!(folder(&log).join(format!("{k}.png")).is_file());
        assert_eq!(keys(&log).unwrap(), HashSet::from([k]));
        assert_eq!(get(&log, "../../etc/passwd").unwrap(), None);
        assert!(put(&log, "nope", b"x").is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
