//! Hovers a flight could not file (the site store unreachable: no network at the yard, the database
//! down), kept on the companion until they can be. A spool is a file of hovers in the site log's
//! framing (a CRC a line, appended whole and fsync'd), so a crash loses none that were acknowledged.
//! Flushing files each hover in order and keeps those that still fail; filing is idempotent (a hover
//! whose flight and time are already a survey of the site adds nothing), so a spool replayed after a
//! crash between filing and rewriting stores each hover once.

use super::identity::Hover;
use super::log;
use anyhow::{Context, Result};
use std::path::Path;

/// Holds the spool's lock (an advisory lock on `SPOOL.lock`, released when dropped or when the process
/// dies): a flight keeping a hover and a `talus site flush` never interleave, so neither loses the
/// other's hovers.
struct Locked(std::fs::File);

impl Locked {
    fn take(path: &Path) -> Result<Locked> {
        let lock = path.with_extension("lock");
        if let Some(dir) = lock.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let f = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&lock)
            .with_context(|| format!("opening {}", lock.display()))?;
        f.lock().with_context(|| format!("locking {}", lock.display()))?;
        Ok(Locked(f))
    }
}

impl Drop for Locked {
    fn drop(&mut self) {
        let _ = self.0.unlock();
    }
}

/// Keeps `hover` in the spool at `path` (created if missing).
pub fn keep(path: &Path, hover: &Hover) -> Result<()> {
    let _lock = Locked::take(path)?;
    log::append_lines(path, &log::line_of(hover)?).with_context(|| format!("keeping a hover in {}", path.display()))
}

/// Every hover the spool holds (a torn or corrupt line is left out, as in a site log).
pub fn read(path: &Path) -> Result<Vec<Hover>> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(e).with_context(|| format!("reading spool {}", path.display())),
    };
    let text = String::from_utf8_lossy(&bytes);
    Ok(text.split_inclusive('\n').filter(|l| l.ends_with('\n')).filter_map(|l| log::decode_of(l.trim_end())).collect())
}

/// What a flush did.
#[derive(Debug, Default)]
pub struct Flushed {
    /// Hovers filed now.
    pub filed: usize,
    /// Hovers still in the spool, and why the first of them failed.
    pub kept: usize,
    pub error: Option<String>,
}

/// Files the spool's hovers into `store` in order; stops at the first that fails (the store is
/// down: the rest would fail too, and order matters to identity) and keeps it and those after it. An
/// emptied spool is removed.
pub fn flush(path: &Path, store: &Path) -> Result<Flushed> {
    let _lock = Locked::take(path)?;
    let hovers = read(path)?;
    let mut out = Flushed::default();
    for (i, h) in hovers.iter().enumerate() {
        if let Err(e) = super::file_hover(store, h) {
            out.kept = hovers.len() - i;
            out.error = Some(format!("{e:#}"));
            break;
        }
        out.filed += 1;
    }
    if out.filed == 0 {
        return Ok(out);
    }
    if out.kept == 0 {
        std::fs::remove_file(path).with_context(|| format!("removing the emptied spool {}", path.display()))?;
        return Ok(out);
    }
    // The rest, through a temporary file: a crash leaves the old spool or the new, never half of one.
    let mut text = String::new();
    for h in &hovers[out.filed..] {
        text += &log::line_of(h)?;
    }
    // Corrupt lines were never hovers (read left them out); the rewrite keeps only whole ones.
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::File::open(&tmp)?.sync_all()?;
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::site::identity::{Details, Sighting};

    fn hover(t_s: u64) -> Hover {
        Hover {
            t_us: t_s * 1_000_000,
            flight: "uuid-7".into(),
            source: "flight".into(),
            sightings: vec![Sighting {
                kind: talus_core::ObjectKind::Heap,
                volume_m3: 12.0 + t_s as f64,
                sigma_m3: 0.2,
                footprint_m2: 9.0,
                max_height_m: 1.5,
                local_m: [1.0, 2.0],
                details: Details::default(),
            }],
            view_local_m: vec![[-10.0, -10.0], [10.0, -10.0], [10.0, 10.0], [-10.0, 10.0]],
        }
    }

    /// Kept hovers read back; a store that cannot be written keeps them all; once it can, they are
    /// filed in order, once, and the spool goes; flushing again files nothing twice.
    #[test]
    fn a_spool_keeps_hovers_until_the_store_takes_them() {
        let dir = std::env::temp_dir().join(format!("talus-spool-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let spool = dir.join("spool.jsonl");
        for t in [10, 20] {
            keep(&spool, &hover(t)).unwrap();
        }
        assert_eq!(read(&spool).unwrap(), vec![hover(10), hover(20)]);
        // A store that cannot be written: a folder where the log file should be.
        let blocked = dir.join("blocked.jsonl");
        std::fs::create_dir_all(&blocked).unwrap();
        let f = flush(&spool, &blocked).unwrap();
        assert_eq!((f.filed, f.kept), (0, 2));
        assert!(f.error.is_some());
        let store = dir.join("site.jsonl");
        // The first hover was filed once already (a crash after filing, before the spool was rewritten).
        crate::site::file_hover(&store, &hover(10)).unwrap();
        let f = flush(&spool, &store).unwrap();
        assert_eq!((f.filed, f.kept), (2, 0));
        assert!(!spool.exists());
        let records = log::read(&store).unwrap().records;
        let surveys = records.iter().filter(|r| matches!(r, crate::site::Record::Survey(_))).count();
        assert_eq!(surveys, 2, "each hover filed once: {records:?}");
        // A flush holding the lock keeps a flight's `keep` waiting, never interleaved.
        keep(&spool, &hover(30)).unwrap();
        let held = Locked::take(&spool).unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        let sp = spool.clone();
        let t = std::thread::spawn(move || {
            keep(&sp, &hover(40)).unwrap();
            tx.send(()).unwrap();
        });
        assert!(rx.recv_timeout(std::time::Duration::from_millis(200)).is_err(), "keep waits for the lock");
        drop(held);
        rx.recv_timeout(std::time::Duration::from_secs(10)).unwrap();
        t.join().unwrap();
        assert_eq!(read(&spool).unwrap(), vec![hover(30), hover(40)]);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
