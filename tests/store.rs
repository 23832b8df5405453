//! The shared site store in PostgreSQL against a real server. `TALUS_TEST_POSTGRES` names a database
//! the tests may write (`postgres://talus:talus@127.0.0.1:5432/talus_test`; `.ci/run` starts Debian's
//! postgresql and sets it). Without it these tests say so and pass, except in CI, where they fail.
//! Each test uses a site of its own, so runs never see each other's records.

use crate::site::hover;
use crate::support::{run, tmp};
use std::path::{Path, PathBuf};
use talus_measure::site::identity::Hover;
use talus_measure::site::{self, Record, log};

/// A fresh site in the test database, or `None` (said) where no server is configured.
fn store(name: &str) -> Option<PathBuf> {
    let Some(base) = std::env::var("TALUS_TEST_POSTGRES").ok().filter(|s| !s.is_empty()) else {
        assert!(std::env::var_os("CI").is_none(), "CI must set TALUS_TEST_POSTGRES (see .ci/run)");
        println!("TALUS_TEST_POSTGRES not set: the PostgreSQL store test is skipped");
        return None;
    };
    let stamp = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos();
    let sep = if base.contains('?') { '&' } else { '?' };
    Some(PathBuf::from(format!("{base}{sep}site={name}-{}-{stamp}", std::process::id())))
}

/// The test database's password as `:password@` (what must never be printed), where it has one.
fn secret() -> Option<String> {
    let url = std::env::var("TALUS_TEST_POSTGRES").ok()?;
    let user = url.split_once("://")?.1.split_once('@')?.0;
    user.split_once(':').map(|(_, pw)| format!(":{pw}@"))
}

/// A yard over three flights: registration of a shifted local frame, a grown heap, one hauled away
/// (closed), a new one, a hover that sees only part of the yard, and a pit where a heap stands.
fn yard_hovers() -> Vec<Hover> {
    let site = [([0.0, 0.0], 9.0), ([6.0, 1.0], 4.0), ([2.0, 7.0], 6.0)];
    let big = [[-20.0, -20.0], [20.0, 20.0]];
    let off = [12.5, -4.0];
    let shift = |p: [f64; 2]| [p[0] - off[0], p[1] - off[1]];
    let seen: Vec<([f64; 2], f64)> =
        [(site[0].0, 9.0), (site[1].0, 5.0), ([-5.0, 5.0], 3.0)].iter().map(|&(p, fp)| (shift(p), fp)).collect();
    let view = [shift(big[0]), shift(big[1])];
    let mut pit = hover("b", 3800, &seen[..1], view);
    pit.sightings[0].kind = talus_core::ObjectKind::Pit;
    vec![
        hover("a", 0, &site, big),
        hover("b", 3600, &seen, view),
        hover("b", 3700, &seen[..1], [shift([-3.0, -3.0]), shift([3.0, 3.0])]),
        pit,
        hover("c", 7200, &[([1.0, -1.0], 9.2), ([7.0, 0.0], 5.1)], [[-20.0, -20.0], [20.0, 20.0]]),
    ]
}

/// Filed hover by hover, the PostgreSQL store gives every record the JSONL log gives: the same ids,
/// matches, registrations and closures; and both read back the same.
#[test]
fn identity_in_postgres_is_the_identity_of_the_log() {
    let Some(pg) = store("identity") else { return };
    let dir = tmp("store-identity");
    let jsonl = dir.join("yard.jsonl");
    for h in yard_hovers() {
        let from_log = site::file_hover(&jsonl, &h).unwrap();
        let from_pg = site::file_hover(&pg, &h).unwrap();
        assert_eq!(from_pg, from_log, "hover at {} s", h.t_us / 1_000_000);
    }
    let (a, b) = (site::read_store(&jsonl).unwrap(), site::read_store(&pg).unwrap());
    assert_eq!(a.records, b.records);
    assert!(a.records.iter().any(|r| matches!(r, Record::Closed(c) if c.id == 3)));
    // The table and the JSON history are the same from either store.
    let history = |p: &Path| run(&["history", p.to_str().unwrap(), "--json"]);
    let (ha, hb) = (history(&jsonl), history(&pg));
    assert!(hb.status.success(), "{}", String::from_utf8_lossy(&hb.stderr));
    assert_eq!(ha.stdout, hb.stdout);
    // An origin is kept alike, and puts both stores' exports on the globe alike.
    let origin = Record::Origin(site::Origin {
        t_us: 9_000_000_000,
        lat_deg: -23.5,
        lon_deg: 133.9,
        at_m: [1.0, 2.0],
        declination_deg: 4.5,
        note: "pad".into(),
    });
    for p in [&jsonl, &pg] {
        site::append_records(p, std::slice::from_ref(&origin)).unwrap();
    }
    assert_eq!(site::read_store(&jsonl).unwrap().records, site::read_store(&pg).unwrap().records);
    let features = |p: &Path| {
        let out = run(&["history", p.to_str().unwrap(), "--geojson"]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert!(v.get("talus_crs").is_none() && v["talus_origin"].as_str().unwrap().contains("(pad)"), "{v}");
        v["features"].clone()
    };
    let fa = features(&jsonl);
    assert_eq!(fa, features(&pg));
    let c: [f64; 2] = serde_json::from_value(fa[0]["geometry"]["coordinates"].clone()).unwrap();
    assert!((c[0] - 133.9).abs() < 1e-3 && (c[1] + 23.5).abs() < 1e-3, "lon, lat {c:?}");
}

/// Four companions file the same new heap at the same moment: one id, one new sighting, three
/// matches (the transaction's lock serialises them as the log's single writer would).
#[test]
fn companions_filing_at_once_never_give_a_heap_two_ids() {
    let Some(pg) = store("concurrent") else { return };
    let barrier = std::sync::Arc::new(std::sync::Barrier::new(4));
    let threads: Vec<_> = (0..4)
        .map(|k| {
            // A second apart: four sightings, not one record sent four times (which is stored once).
            let h = hover("a", k, &[([0.0, 0.0], 9.0)], [[-20.0, -20.0], [20.0, 20.0]]);
            let (pg, b) = (pg.clone(), barrier.clone());
            std::thread::spawn(move || {
                b.wait();
                site::file_hover(&pg, &h).unwrap()
            })
        })
        .collect();
    for t in threads {
        t.join().unwrap();
    }
    let records = site::read_store(&pg).unwrap().records;
    let ms: Vec<(u32, bool)> = records
        .iter()
        .filter_map(|r| match r {
            Record::Measurement(m) => Some((m.id, m.new)),
            _ => None,
        })
        .collect();
    assert_eq!(ms.len(), 4);
    assert!(ms.iter().all(|&(id, _)| id == 1), "{ms:?}");
    assert_eq!(ms.iter().filter(|m| m.1).count(), 1, "{ms:?}");
}

/// `talus site sync` stores a companion's log once however often it runs, reads a torn log to its last
/// whole record, and the store then serves and exports like the log.
#[test]
fn sync_is_idempotent_and_a_torn_log_syncs_to_its_last_record() {
    let Some(pg) = store("sync") else { return };
    let dir = tmp("store-sync");
    let jsonl = dir.join("companion.jsonl");
    for h in yard_hovers() {
        site::file_hover(&jsonl, &h).unwrap();
    }
    let n = log::read(&jsonl).unwrap().records.len();
    // One survey's report picture beside the log: synced with it, served from the store.
    let recs = log::read(&jsonl).unwrap().records;
    let first_survey = recs.iter().find_map(|r| match r {
        Record::Survey(s) => Some(s.clone()),
        _ => None,
    });
    let key = site::pictures::key(first_survey.as_ref().unwrap());
    let png = b"\x89PNG\r\n\x1a\n a picture's bytes, stored as they are".to_vec();
    site::pictures::put(&jsonl, &key, &png).unwrap();
    // The card lost power mid-append: half a line at the end.
    let mut bytes = std::fs::read(&jsonl).unwrap();
    bytes.extend_from_slice(b"{\"record\":{\"type\":\"measurement\",\"t_us\":99");
    std::fs::write(&jsonl, &bytes).unwrap();
    let url = pg.to_str().unwrap();
    let sync = || {
        let out = run(&["site", "sync", jsonl.to_str().unwrap(), url]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let first = sync();
    assert!(first.contains(&format!("{n} new record(s) of {n}")) && first.contains("torn"), "{first}");
    assert!(!secret().is_some_and(|pw| first.contains(&pw)), "no password printed: {first}");
    assert!(first.contains("and 1 picture(s)"), "{first}");
    let again = sync();
    assert!(again.contains(&format!("0 new record(s) of {n}")), "{again}");
    assert_eq!(site::pictures::get(&pg, &key).unwrap().as_deref(), Some(&png[..]), "the picture, stored once");
    assert_eq!(site::pictures::keys(&pg).unwrap().len(), 1);
    assert_eq!(site::read_store(&pg).unwrap().records, log::read(&jsonl).unwrap().records);
    let csv = |p: &str| run(&["history", p, "--csv"]).stdout;
    assert_eq!(csv(url), csv(jsonl.to_str().unwrap()));
    // The dashboard serves the store like the log, under the store's site name.
    let served = crate::office::Served::start(&[pg.as_path()]);
    let api: serde_json::Value =
        serde_json::from_slice(&crate::office::http(&served.url, "GET", "/api/sites").body).unwrap();
    let name = pg.to_str().unwrap().rsplit("site=").next().unwrap().to_string();
    assert_eq!(api[0]["name"], name.as_str());
    let measured = log::read(&jsonl).unwrap().records.iter().filter(|r| matches!(r, Record::Measurement(_))).count();
    assert_eq!(api[0]["measurements"].as_u64(), Some(measured as u64), "{api}");
    assert!(!secret().is_some_and(|pw| api.to_string().contains(&pw)), "no password in the API: {api}");
    let page = crate::office::http(&served.url, "GET", &format!("/site/{name}"));
    assert_eq!(page.status, 200);
    assert!(page.text().contains(&format!("/site/{name}/survey/{key}.png")), "the survey's picture shown");
    let pic = crate::office::http(&served.url, "GET", &format!("/site/{name}/survey/{key}.png"));
    assert_eq!((pic.status, pic.body), (200, png.clone()));
    assert!(!secret().is_some_and(|pw| page.text().contains(&pw)), "no password on the page");

    // An origin set on the store is the site's place, not another log's records: syncs go on.
    let origin = run(&["site", "origin", url, "--lat", "45.5", "--lon", "9.2"]);
    assert!(origin.status.success(), "{}", String::from_utf8_lossy(&origin.stderr));
    let after = sync();
    assert!(after.contains(&format!("0 new record(s) of {n}")), "{after}");

    // Another companion's log does not merge into this site: its ids and site frame are its own.
    let other = dir.join("other.jsonl");
    site::file_hover(&other, &hover("z", 50, &[([3.0, 3.0], 2.0)], [[-9.0, -9.0], [9.0, 9.0]])).unwrap();
    let refused = run(&["site", "sync", other.to_str().unwrap(), url]);
    let err = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(2), "{err}");
    assert!(err.contains("not in this log"), "{err}");
    assert_eq!(site::read_store(&pg).unwrap().records.len(), n + 1, "nothing of the other log stored (the origin is)");

    // A bad URL and an unreachable server are one line each, exit 2 and 1.
    let bad = run(&["site", "sync", jsonl.to_str().unwrap(), "postgres://localhost/db?site="]);
    assert_eq!(bad.status.code(), Some(2), "{}", String::from_utf8_lossy(&bad.stderr));
    let down = run(&["history", "postgres://talus:pw@127.0.0.1:1/none?site=x"]);
    let err = String::from_utf8_lossy(&down.stderr);
    assert_eq!(down.status.code(), Some(1), "{err}");
    assert!(err.contains("connecting to the site store") && !err.contains(":pw@"), "{err}");
}

/// `talus fly --site postgres://...`: a flight files its report in the store (through a thread of its
/// own, so the tick loop never waits on the database) and flies as it would with a local log.
#[test]
fn a_flight_files_its_report_in_the_postgres_store() {
    let Some(pg) = store("flight") else { return };
    let _one = crate::support::exclusive();
    let s = talus_sim::scenario::scenario("single", talus_fly::vehicle::Autopilot::ArduPilot).unwrap();
    let o = talus_sim::scenario::run_with(&s, |_| {}, |opts| opts.site = Some(pg.clone())).unwrap();
    assert!(o.passed(), "{:?}", o.violations);
    let records = site::read_store(&pg).unwrap().records;
    let filed: Vec<f64> = records
        .iter()
        .filter_map(|r| match r {
            Record::Measurement(m) => Some(m.volume_m3),
            _ => None,
        })
        .collect();
    let reported: Vec<f64> = o.heaps.iter().flat_map(|h| h.reports.iter().map(|r| r.volume_m3)).collect();
    assert!(!reported.is_empty());
    assert_eq!(filed.len(), reported.len(), "{records:?}");
    for (f, r) in filed.iter().zip(&reported) {
        assert!((f - r).abs() < 1e-9, "filed {f} m3, reported {r} m3");
    }
    assert!(!o.log.iter().any(|l| l.contains("not filed") || l.contains("kept on board")), "{:?}", o.log);
}

/// The store away for a whole flight (no network at the yard): the vehicle flies and measures as it
/// would, its report is kept on board in the spool (said in the log and to the ground station), and
/// `talus site flush` files it afterwards, once, into a log and, where a server is configured, the
/// store; the emptied spool goes. Needs no server: the store that is away is a closed port.
#[test]
fn a_flight_keeps_its_reports_on_board_while_the_store_is_away() {
    let _one = crate::support::exclusive();
    let dir = tmp("store-away");
    let spool = dir.join("spool.jsonl");
    let away = PathBuf::from("postgres://talus:pw@127.0.0.1:1/none?site=yard");
    let s = talus_sim::scenario::scenario("single", talus_fly::vehicle::Autopilot::ArduPilot).unwrap();
    let o = talus_sim::scenario::run_with(
        &s,
        |_| {},
        |opts| {
            opts.site = Some(away.clone());
            opts.site_spool = Some(spool.clone());
        },
    )
    .unwrap();
    assert!(o.passed(), "{:?}", o.violations);
    let reported: Vec<f64> = o.heaps.iter().flat_map(|h| h.reports.iter().map(|r| r.volume_m3)).collect();
    assert!(!reported.is_empty());
    let kept = site::spool::read(&spool).unwrap();
    assert_eq!(kept.len(), reported.len(), "every report kept on board");
    assert!(o.log.iter().any(|l| l.contains("kept on board") && l.contains("talus site flush")), "{:?}", o.log);
    assert!(o.statustexts.iter().any(|t| t.contains("kept on board")), "{:?}", o.statustexts);
    assert!(!o.log.iter().any(|l| l.contains(":pw@")), "no password in the log: {:?}", o.log);
    let copy = dir.join("spool-copy.jsonl");
    std::fs::copy(&spool, &copy).unwrap();

    let yard = dir.join("yard.jsonl");
    let flush = |sp: &Path, to: &str| run(&["site", "flush", sp.to_str().unwrap(), to]);
    let out = flush(&spool, yard.to_str().unwrap());
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success() && said.contains(&format!("{n} of {n} hover(s) filed", n = reported.len())), "{said}");
    assert!(!spool.exists(), "the emptied spool goes");
    let filed: Vec<f64> = log::read(&yard)
        .unwrap()
        .records
        .iter()
        .filter_map(|r| match r {
            Record::Measurement(m) => Some(m.volume_m3),
            _ => None,
        })
        .collect();
    assert_eq!(filed, reported);
    let again = flush(&spool, yard.to_str().unwrap());
    assert_eq!(again.status.code(), Some(2), "{}", String::from_utf8_lossy(&again.stderr));
    // Still away: the hovers stay, and the command fails (exit 1) saying so.
    let still = flush(&copy, away.to_str().unwrap());
    assert_eq!(still.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&still.stderr).contains("still kept"),
        "{}",
        String::from_utf8_lossy(&still.stderr)
    );
    assert_eq!(site::spool::read(&copy).unwrap(), kept);
    if let Some(pg) = store("away") {
        for _ in 0..2 {
            std::fs::copy(&copy, &spool).unwrap();
            let out = flush(&spool, pg.to_str().unwrap());
            assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        }
        let n = site::read_store(&pg).unwrap().records.iter().filter(|r| matches!(r, Record::Measurement(_))).count();
        assert_eq!(n, reported.len(), "flushed twice, filed once");
    }
}
