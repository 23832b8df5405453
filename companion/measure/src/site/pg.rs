//! The shared site store in PostgreSQL, for a company with several drones and many sites: the same
//! records as the JSONL log, one table for every site, and the same identity logic. Where the log has
//! its CRC'd append, the store has a transaction: reading the site, matching a hover and inserting its
//! records happen under a per-site advisory lock, so two companions filing at once never give one heap
//! two ids. `talus site sync LOG URL` uploads a companion's log idempotently: each record is stored
//! once (a digest of its JSON is unique per site) however often it is synced; a site that already
//! holds another log's records is refused, since two logs' ids and site frames do not merge.
//!
//! Each survey's report picture sits in a second table, `talus_site_pictures`, keyed by the survey.
//!
//! A store is named by a URL, `postgres://user:password@host:port/database?site=NAME` (`site`
//! defaults to `default`); everything but `site` goes to the client as it is.

use super::{Record, identity};
use anyhow::{Context, Result};
use postgres::{Client, NoTls};
use sha2::{Digest, Sha256};
use talus_data::InputError;

const SCHEMA: &str = "CREATE TABLE IF NOT EXISTS talus_site_records (
    site TEXT NOT NULL,
    seq BIGSERIAL NOT NULL,
    digest TEXT NOT NULL,
    t_us BIGINT NOT NULL,
    record_type TEXT NOT NULL,
    record JSONB NOT NULL,
    PRIMARY KEY (site, seq),
    UNIQUE (site, digest)
);
CREATE TABLE IF NOT EXISTS talus_site_pictures (
    site TEXT NOT NULL,
    survey TEXT NOT NULL,
    png BYTEA NOT NULL,
    PRIMARY KEY (site, survey)
)";

/// The advisory lock key the schema is created under ("talus" in ASCII).
const SCHEMA_LOCK: i64 = 0x74_61_6c_75_73;

/// One site in a PostgreSQL store.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PgSite {
    /// The connection URL without the `site` parameter.
    pub url: String,
    pub site: String,
}

/// Whether `s` names a PostgreSQL store rather than a file.
pub fn is_url(s: &str) -> bool {
    s.starts_with("postgres://") || s.starts_with("postgresql://")
}

impl PgSite {
    /// Parses a store URL; `site=` is taken out of the query.
    pub fn parse(s: &str) -> Result<PgSite, InputError> {
        if !is_url(s) {
            return Err(InputError(format!("{s:?} is not a postgres:// URL")));
        }
        let (base, query) = s.split_once('?').unwrap_or((s, ""));
        let mut site = None;
        let mut rest = Vec::new();
        for kv in query.split('&').filter(|kv| !kv.is_empty()) {
            match kv.split_once('=') {
                Some(("site", v)) if !v.is_empty() => site = Some(v.to_string()),
                Some(("site", _)) => return Err(InputError(format!("{}: site= needs a name", redact(s)))),
                _ => rest.push(kv),
            }
        }
        let url = if rest.is_empty() { base.to_string() } else { format!("{base}?{}", rest.join("&")) };
        let _: postgres::Config =
            url.parse().map_err(|e| InputError(format!("{}: not a PostgreSQL URL ({e})", redact(s))))?;
        Ok(PgSite { url, site: site.unwrap_or_else(|| "default".into()) })
    }

    /// The store as people read it, without a password.
    pub fn shown(&self) -> String {
        format!("{} (site {})", redact(&self.url), self.site)
    }

    fn connect(&self) -> Result<Client> {
        let mut cfg: postgres::Config = self.url.parse()?;
        // An unreachable store answers in seconds, not at the kernel's TCP timeout of minutes; a
        // statement or a lock that waits behind a stuck companion gives up too, so nothing that files
        // (a flight's filing thread above all) waits for ever.
        if cfg.get_connect_timeout().is_none() {
            cfg.connect_timeout(std::time::Duration::from_secs(5));
        }
        if cfg.get_options().is_none() {
            cfg.options("-c statement_timeout=30000 -c lock_timeout=30000");
        }
        cfg.keepalives(true).keepalives_idle(std::time::Duration::from_secs(30));
        let mut c =
            cfg.connect(NoTls).with_context(|| format!("connecting to the site store {}", redact(&self.url)))?;
        // The table is made once. CREATE TABLE IF NOT EXISTS is not atomic in PostgreSQL, so two
        // companions starting at once take a session lock around it, each statement committed on its
        // own (one batch would be one transaction, releasing the lock before the table commits). A
        // role that may only read finds the table and creates nothing.
        let exists = |c: &mut Client, table: &str| -> Result<bool> {
            Ok(c.query_one("SELECT to_regclass($1) IS NOT NULL", &[&table])?.get(0))
        };
        let records = exists(&mut c, "talus_site_records")?;
        if !records || !exists(&mut c, "talus_site_pictures")? {
            c.execute("SELECT pg_advisory_lock($1)", &[&SCHEMA_LOCK])?;
            let made = c.batch_execute(SCHEMA).context("creating the site store's tables");
            c.execute("SELECT pg_advisory_unlock($1)", &[&SCHEMA_LOCK])?;
            // A store made before pictures were kept, read by a role that may not create: its records
            // read as ever, and it has no pictures (see `picture`).
            if !records {
                made?;
            }
        }
        Ok(c)
    }

    /// Every record of the site, in the order stored.
    pub fn read(&self) -> Result<Vec<Record>> {
        let mut c = self.connect()?;
        read_site(&mut c, &self.site)
    }

    /// Files one hover: read, match and insert in one transaction under the site's lock.
    pub fn file_hover(&self, hover: &identity::Hover) -> Result<Vec<Record>> {
        let mut c = self.connect()?;
        let mut tx = c.transaction()?;
        tx.execute("SELECT pg_advisory_xact_lock(hashtext($1))", &[&self.site])?;
        let records = read_site(&mut tx, &self.site)?;
        let added = identity::assign(&identity::Site::from_records(&records), hover);
        insert(&mut tx, &self.site, &added)?;
        tx.commit().context("committing the hover to the site store")?;
        Ok(added)
    }

    /// Stores a survey's report picture (see [`super::pictures`]); one already stored is kept.
    pub fn put_picture(&self, key: &str, png: &[u8]) -> Result<()> {
        let mut c = self.connect()?;
        c.execute(
            "INSERT INTO talus_site_pictures (site, survey, png) VALUES ($1, $2, $3) ON CONFLICT (site, survey) DO NOTHING",
            &[&self.site, &key, &png],
        )
        .context("storing a report picture")?;
        Ok(())
    }

    /// A survey's report picture, if stored (none in a store made before pictures were kept).
    pub fn picture(&self, key: &str) -> Result<Option<Vec<u8>>> {
        let mut c = self.connect()?;
        let q = "SELECT png FROM talus_site_pictures WHERE site = $1 AND survey = $2";
        match c.query_opt(q, &[&self.site, &key]) {
            Ok(row) => Ok(row.map(|r| r.get(0))),
            Err(e) if no_table(&e) => Ok(None),
            Err(e) => Err(e.into()),
        }
    }

    /// The keys of every picture the site has.
    pub fn picture_keys(&self) -> Result<std::collections::HashSet<String>> {
        let mut c = self.connect()?;
        match c.query("SELECT survey FROM talus_site_pictures WHERE site = $1", &[&self.site]) {
            Ok(rows) => Ok(rows.iter().map(|r| r.get(0)).collect()),
            Err(e) if no_table(&e) => Ok(Default::default()),
            Err(e) => Err(e.into()),
        }
    }

    /// Stores records as they are (an origin), in one transaction under the site's lock.
    pub fn append(&self, records: &[Record]) -> Result<()> {
        let mut c = self.connect()?;
        let mut tx = c.transaction()?;
        tx.execute("SELECT pg_advisory_xact_lock(hashtext($1))", &[&self.site])?;
        insert(&mut tx, &self.site, records)?;
        tx.commit().context("committing to the site store")?;
        Ok(())
    }

    /// Stores each record of a companion's log not stored yet (by digest), in order, in one
    /// transaction; returns how many were new. A site that holds records this log does not is
    /// refused: its ids and site frame are another log's, and merging the two would give two heaps
    /// one id (file hovers with `--site URL` to share a site between companions).
    pub fn sync(&self, records: &[Record]) -> Result<usize> {
        let mut c = self.connect()?;
        let mut tx = c.transaction()?;
        tx.execute("SELECT pg_advisory_xact_lock(hashtext($1))", &[&self.site])?;
        let ours: std::collections::HashSet<String> = records.iter().map(digest).collect::<Result<_>>()?;
        // An origin set on the store (`talus site origin URL`) is the site's place on the globe, not
        // another log's identity: it does not make the site foreign.
        let stored = tx.query(
            "SELECT digest FROM talus_site_records WHERE site = $1 AND record_type <> 'origin'",
            &[&self.site],
        )?;
        let foreign = stored.iter().filter(|r| !ours.contains(&r.get::<_, String>(0))).count();
        if foreign > 0 {
            return Err(InputError(format!(
                "{}: the site holds {foreign} record(s) that are not in this log; sync each companion's log into a site of its own, or file hovers straight into a shared site with --site URL",
                self.shown()
            ))
            .into());
        }
        let n = insert(&mut tx, &self.site, records)?;
        tx.commit().context("committing the sync")?;
        Ok(n)
    }
}

/// The table is not there (SQLSTATE 42P01).
fn no_table(e: &postgres::Error) -> bool {
    e.code() == Some(&postgres::error::SqlState::UNDEFINED_TABLE)
}

fn read_site(c: &mut impl postgres::GenericClient, site: &str) -> Result<Vec<Record>> {
    let rows = c.query("SELECT record FROM talus_site_records WHERE site = $1 ORDER BY seq", &[&site])?;
    rows.iter()
        .map(|r| {
            let v: serde_json::Value = r.get(0);
            serde_json::from_value(v).context("a record in the site store that Talus cannot read")
        })
        .collect()
}

/// The record's digest: SHA-256 of its JSON, hex.
pub fn digest(r: &Record) -> Result<String> {
    let json = serde_json::to_string(r)?;
    Ok(Sha256::digest(json.as_bytes()).iter().map(|b| format!("{b:02x}")).collect())
}

fn insert(c: &mut impl postgres::GenericClient, site: &str, records: &[Record]) -> Result<usize> {
    let mut n = 0;
    for r in records {
        let kind = r.type_name();
        let t_us = i64::try_from(r.t_us()).unwrap_or(i64::MAX);
        n += c.execute(
            "INSERT INTO talus_site_records (site, digest, t_us, record_type, record) VALUES ($1, $2, $3, $4, $5)
             ON CONFLICT (site, digest) DO NOTHING",
            &[&site, &digest(r)?, &t_us, &kind, &serde_json::to_value(r)?],
        )? as usize;
    }
    Ok(n)
}

/// A URL with its password replaced, for messages: in `user:password@` and in a `password=`
/// parameter.
pub fn redact(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else { return url.to_string() };
    let (authority_path, query) = rest.split_once('?').map_or((rest, None), |(a, q)| (a, Some(q)));
    let head = match authority_path.split_once('@') {
        Some((user, host)) if user.contains(':') => {
            format!("{}:***@{host}", user.split(':').next().unwrap_or(""))
        }
        _ => authority_path.to_string(),
    };
    let query = query.map(|q| {
        q.split('&')
            .map(|kv| if kv.starts_with("password=") { "password=***".to_string() } else { kv.to_string() })
            .collect::<Vec<_>>()
            .join("&")
    });
    match query {
        Some(q) => format!("{scheme}://{head}?{q}"),
        None => format!("{scheme}://{head}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn urls_name_a_site_and_hide_the_password() {
        let p = PgSite::parse("postgres://talus:secret@db.local:5433/yards?site=north-yard&sslmode=disable").unwrap();
        assert_eq!(p.site, "north-yard");
        assert_eq!(p.url, "postgres://talus:secret@db.local:5433/yards?sslmode=disable");
        assert_eq!(p.shown(), "postgres://talus:***@db.local:5433/yards?sslmode=disable (site north-yard)");
        assert_eq!(PgSite::parse("postgresql://localhost/yards").unwrap().site, "default");
        assert!(PgSite::parse("postgres://localhost/yards?site=").is_err());
        assert!(!is_url("/var/talus/site.jsonl"));
        assert_eq!(redact("postgres://u@h/db?password=secret&x=1"), "postgres://u@h/db?password=***&x=1");
    }
}
