//! Dynamic sites: a synthetic site that changes over six hours, surveyed by four flights of two hovers
//! each, through `talus measure --site` and `talus history`; the site log's crash safety; identity
//! matching on its own.

use crate::support::{run, tmp};
use talus_measure::site::identity::{self, Hover, Sighting, Site};
use talus_measure::site::{Measurement, Record, Survey, log};

fn ok(out: &std::process::Output) -> String {
    let s = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(out.status.success(), "{s}\n{}", String::from_utf8_lossy(&out.stderr));
    s
}

#[test]
fn a_changing_site_keeps_ids_and_gives_rates_within_5_percent() {
    let _one = crate::support::exclusive();
    let dir = tmp("changing-site");
    let seq = dir.join("seq");
    let site = dir.join("site.jsonl");
    ok(&run(&["synth", "--preset", "changing-site", seq.to_str().unwrap()]));
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(seq.join("sequence.json")).unwrap()).unwrap();
    let hovers = truth["hovers"].as_array().unwrap();
    assert_eq!(hovers.len(), 8);
    for h in hovers {
        ok(&run(&["measure", h[0].as_str().unwrap(), "--site", site.to_str().unwrap(), "--density", "1.6"]));
    }
    let plot = dir.join("history.png");
    let table = ok(&run(&["history", site.to_str().unwrap(), "--plot", plot.to_str().unwrap()]));
    println!("{table}");
    let png = std::fs::read(&plot).unwrap();
    assert!(png.starts_with(b"\x89PNG\r\n\x1a\n") && png.len() > 3_000, "plot: {} bytes", png.len());
    let history: serde_json::Value =
        serde_json::from_str(&ok(&run(&["history", site.to_str().unwrap(), "--json"]))).unwrap();
    let records = log::read(&site).unwrap();
    assert_eq!((records.corrupt, records.torn), (0, false));

    // Which site id each true object got: the first sighting nearest its centre (the first flight's
    // local frame is the site frame, and its origin is the truth's).
    let objects = truth["objects"].as_array().unwrap();
    let first_seen = |id: u32| {
        records.records.iter().find_map(|r| match r {
            Record::Measurement(m) if m.id == id => Some(m.centroid_m),
            _ => None,
        })
    };
    let hist = history["objects"].as_array().unwrap();
    assert_eq!(hist.len(), 4, "{table}");
    let id_of = |name: &str| {
        let o = objects.iter().find(|o| o["name"] == name).unwrap();
        let c = [o["centre_m"][0].as_f64().unwrap(), o["centre_m"][1].as_f64().unwrap()];
        let h = hist
            .iter()
            .min_by(|a, b| {
                let d = |h: &serde_json::Value| {
                    let p = first_seen(h["id"].as_u64().unwrap() as u32).unwrap();
                    (p[0] - c[0]).hypot(p[1] - c[1])
                };
                d(a).total_cmp(&d(b))
            })
            .unwrap();
        let p = first_seen(h["id"].as_u64().unwrap() as u32).unwrap();
        assert!((p[0] - c[0]).hypot(p[1] - c[1]) < 0.05, "{name} first seen at {p:?}, truth {c:?}");
        h.clone()
    };
    let rate_of = |name: &str| objects.iter().find(|o| o["name"] == name).unwrap()["rate_m3_per_h"].as_f64().unwrap();
    for (name, kind, n, status, trend) in [
        ("fed-heap", "heap", 8, "open", "growing"),
        ("widening-pit", "pit", 8, "open", "growing"),
        ("hauled-heap", "heap", 4, "closed", "steady"),
        ("new-heap", "heap", 4, "open", "steady"),
    ] {
        let h = id_of(name);
        assert_eq!(h["kind"], kind, "{name}");
        assert_eq!(h["points"].as_array().unwrap().len(), n, "{name}: one id for every sighting\n{table}");
        assert_eq!(h["status"], status, "{name}\n{table}");
        assert_eq!(h["trend"], trend, "{name}\n{table}");
        let truth_rate = rate_of(name);
        let rate = h["rate_m3_per_h"].as_f64().unwrap();
        let sigma = h["rate_sigma_m3_per_h"].as_f64().unwrap();
        if truth_rate != 0.0 {
            assert!(((rate - truth_rate) / truth_rate).abs() < 0.05, "{name}: rate {rate} vs {truth_rate}\n{table}");
        } else {
            assert!(rate.abs() < 2.0 * sigma + 1e-9, "{name}: rate {rate} +-{sigma} for a steady object");
        }
    }
    // The hauled heap is closed by the first hover that saw its place empty; the new heap opens there.
    let third = hovers[4][1].as_u64().unwrap();
    assert_eq!(id_of("hauled-heap")["closed_us"].as_u64(), Some(third));
    assert_eq!(id_of("new-heap")["points"][0]["t_us"].as_u64(), Some(third));
    // Every volume against the truth at its hover, and each flight registered to the site frame.
    let origins = [[0.0, 0.0], [1.3, -0.7], [-2.1, 0.4], [0.6, 2.2]];
    let mut surveys = 0;
    for r in &records.records {
        match r {
            Record::Survey(s) => {
                let o = origins[surveys / 2];
                assert!((s.offset_m[0] - o[0]).hypot(s.offset_m[1] - o[1]) < 0.03, "{s:?} vs {o:?}");
                surveys += 1;
            }
            Record::Measurement(m) => {
                let hover = hovers.iter().position(|h| h[1].as_u64() == Some(m.t_us)).unwrap();
                let t: serde_json::Value = serde_json::from_str(
                    &std::fs::read_to_string(
                        std::path::Path::new(hovers[hover][0].as_str().unwrap()).join("truth.json"),
                    )
                    .unwrap(),
                )
                .unwrap();
                let want = t["objects"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .filter(|o| o["kind"] == m.kind.name())
                    .map(|o| o["volume_m3"].as_f64().unwrap())
                    .min_by(|a, b| (a - m.volume_m3).abs().total_cmp(&(b - m.volume_m3).abs()))
                    .unwrap();
                assert!(((m.volume_m3 - want) / want).abs() < 0.02, "{m:?}: truth {want}");
                assert!(m.confidence > 0.5, "{m:?}");
            }
            Record::Closed(_) | Record::Origin(_) => {}
        }
    }
    assert_eq!(surveys, 8);
    exports_match_the_log(&site, &records.records);
    the_dashboard_shows_the_site(&site, hist);
}

/// `talus serve` shows the site in a browser: every object's latest volume, the plot and the plan.
fn the_dashboard_shows_the_site(site: &std::path::Path, hist: &[serde_json::Value]) {
    let served = crate::office::Served::start(&[site]);
    let page = crate::office::http(&served.url, "GET", "/site/site").text();
    let Some(dom) = crate::office::browser(&format!("{}site/site", served.url), "dashboard-changing-site") else {
        return;
    };
    for html in [&page, &dom] {
        for o in hist {
            let last = o["points"].as_array().unwrap().last().unwrap()["volume_m3"].as_f64().unwrap();
            let row = format!("data-object=\"{}\"", o["id"]);
            let at = html.find(&row).unwrap_or_else(|| panic!("no row for object {}", o["id"]));
            let tr = &html[at..at + html[at..].find("</tr>").unwrap()];
            let want = format!(">{}<", talus_office::page::m3(last));
            assert!(tr.contains(&want), "object {}: {want} not in its row {tr}", o["id"]);
        }
    }
    // Every survey's report picture was kept by `talus measure --site` and is served; in the browser
    // the plot, the plan and the newest survey's picture have loaded (the rest load as scrolled to).
    let keys: Vec<&str> =
        page.match_indices("<figure data-survey=\"").map(|(i, m)| &page[i + m.len()..i + m.len() + 16]).collect();
    assert_eq!(keys.len(), 8, "one picture a survey");
    for k in &keys {
        let a = crate::office::http(&served.url, "GET", &format!("/site/site/survey/{k}.png"));
        assert_eq!(a.status, 200, "survey {k}");
        assert!(a.head.contains("image/png") && a.body.starts_with(b"\x89PNG"), "survey {k}: {}", a.head);
    }
    assert_eq!(crate::office::http(&served.url, "GET", "/site/site/survey/0123456789abcdef.png").status, 404);
    let loaded = |id: &str| {
        let at = dom.find(id).unwrap_or_else(|| panic!("{id} not in the page"));
        let tag = &dom[dom[..at].rfind('<').unwrap()..at + dom[at..].find('>').unwrap()];
        tag.contains("data-loaded=\"yes\"")
    };
    assert!(loaded("id=\"plot\"") && loaded("id=\"map\""), "the plot and the plan load in the browser");
    assert!(loaded(&format!("src=\"/site/site/survey/{}.png\"", keys[0])), "the newest survey's picture loads");
}

/// `talus history --csv` has one row per measurement with the log's numbers (tonnes from the given
/// density for heaps, none for pits); `--geojson` one feature per measurement whose outline is a
/// closed counter-clockwise ring about the footprint's area around its centroid.
fn exports_match_the_log(site: &std::path::Path, records: &[Record]) {
    let measurements: Vec<&Measurement> = records
        .iter()
        .filter_map(|r| match r {
            Record::Measurement(m) => Some(m),
            _ => None,
        })
        .collect();
    let csv = ok(&run(&["history", site.to_str().unwrap(), "--csv"]));
    let rows: Vec<Vec<&str>> = csv.split("\r\n").filter(|l| !l.is_empty()).map(|l| l.split(',').collect()).collect();
    assert_eq!(rows[0], talus_measure::site::export::CSV_COLUMNS);
    assert_eq!(rows.len(), 1 + measurements.len());
    let col = |name: &str| rows[0].iter().position(|c| *c == name).unwrap();
    for (row, m) in rows[1..].iter().zip(&measurements) {
        assert_eq!(row.len(), rows[0].len(), "{row:?}");
        assert_eq!(row[col("id")], m.id.to_string());
        let v: f64 = row[col("volume_m3")].parse().unwrap();
        assert!((v - m.volume_m3).abs() < 1e-6, "{row:?}");
        assert_eq!(row[col("kind")], m.kind.name());
        assert_eq!(row[col("material")], "", "no material was named");
        let mass = row[col("mass_t")];
        if m.kind == talus_core::ObjectKind::Heap {
            let t: f64 = mass.parse().unwrap();
            assert!((t - 1.6 * v).abs() < 1e-5, "tonnes at 1.6 t/m3 for {v} m3: {t}");
        } else {
            assert_eq!(mass, "", "a pit has no tonnage");
        }
    }
    let gj: serde_json::Value =
        serde_json::from_str(&ok(&run(&["history", site.to_str().unwrap(), "--geojson"]))).unwrap();
    assert_eq!(gj["type"], "FeatureCollection");
    let features = gj["features"].as_array().unwrap();
    assert_eq!(features.len(), measurements.len());
    for (f, m) in features.iter().zip(&measurements) {
        assert_eq!(f["geometry"]["type"], "Polygon", "{f}");
        let ring: Vec<[f64; 2]> = serde_json::from_value(f["geometry"]["coordinates"][0].clone()).unwrap();
        assert_eq!(ring.first(), ring.last(), "closed");
        let area2: f64 = ring.windows(2).map(|w| w[0][0] * w[1][1] - w[1][0] * w[0][1]).sum();
        let area = area2 / 2.0;
        assert!(area > 0.0, "counter-clockwise: {ring:?}");
        assert!(
            area > 0.8 * m.footprint_m2 && area < 1.25 * m.footprint_m2,
            "hull {area} m2, footprint {}",
            m.footprint_m2
        );
        let (e, n) = (m.centroid_m[1], m.centroid_m[0]);
        let (lo_e, hi_e) = ring.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p[0]), b.max(p[0])));
        let (lo_n, hi_n) = ring.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p[1]), b.max(p[1])));
        assert!(lo_e < e && e < hi_e && lo_n < n && n < hi_n, "centroid ({e}, {n}) outside {ring:?}");
        assert_eq!(f["properties"]["volume_m3"].as_f64(), Some(m.volume_m3));
    }
    outside_readers_take_the_exports(site, &csv, &gj.to_string(), measurements.len());
    on_the_globe(site, &gj);
}

/// With a geographic origin (`talus site origin`) the GeoJSON is WGS84 degrees; PROJ (through GDAL's
/// ogr2ogr) takes them to UTM metres, where every outline has the area it has in the site frame and
/// the objects lie as far apart: the degrees are right, as an independent geodesy library reads them.
fn on_the_globe(site: &std::path::Path, local: &serde_json::Value) {
    let geo = site.with_file_name("site-geo.jsonl");
    std::fs::copy(site, &geo).unwrap();
    let said = ok(&run(&[
        "site",
        "origin",
        geo.to_str().unwrap(),
        "--lat",
        "51.4779",
        "--lon",
        "-0.0015",
        "--at",
        "-3,4",
        "--declination-deg",
        "1.5",
        "--note",
        "marker A",
    ]));
    assert!(said.contains("at 51.4779000, -0.0015000 (WGS84)"), "{said}");
    assert!(ok(&run(&["history", geo.to_str().unwrap()])).contains("origin: site point (-3.00, +4.00) m"));
    let csv = ok(&run(&["history", geo.to_str().unwrap(), "--csv"]));
    for row in csv.split("\r\n").skip(1).filter(|l| !l.is_empty()) {
        let f: Vec<&str> = row.split(',').collect();
        let (lat, lon): (f64, f64) = (f[14].parse().unwrap(), f[15].parse().unwrap());
        assert!((lat - 51.4779).abs() < 0.01 && (lon + 0.0015).abs() < 0.01, "{row}");
    }
    let text = ok(&run(&["history", geo.to_str().unwrap(), "--geojson"]));
    let gj: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert!(gj.get("talus_crs").is_none(), "WGS84 needs no crs member");
    let first: [f64; 2] = serde_json::from_value(gj["features"][0]["geometry"]["coordinates"][0][0].clone()).unwrap();
    assert!((first[0] + 0.0015).abs() < 0.01 && (first[1] - 51.4779).abs() < 0.01, "lon, lat: {first:?}");
    let gj_path = site.with_file_name("site-wgs84.geojson");
    std::fs::write(&gj_path, &text).unwrap();
    let utm = match std::process::Command::new("ogr2ogr")
        .args(["-f", "GeoJSON", "-t_srs", "EPSG:32630", "/vsistdout/"])
        .arg(&gj_path)
        .output()
    {
        Ok(o) => {
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            serde_json::from_slice::<serde_json::Value>(&o.stdout).unwrap()
        }
        Err(e) if std::env::var_os("CI").is_some() => panic!("ogr2ogr (gdal-bin) is needed in CI: {e}"),
        Err(e) => return println!("ogr2ogr not installed ({e}): PROJ's check of the WGS84 export skipped"),
    };
    let ring = |f: &serde_json::Value| -> Vec<[f64; 2]> {
        serde_json::from_value(f["geometry"]["coordinates"][0].clone()).unwrap()
    };
    // About the first vertex: UTM's coordinates are large, and their products would cancel.
    let area = |r: &[[f64; 2]]| {
        let o = r[0];
        r.windows(2).map(|w| (w[0][0] - o[0]) * (w[1][1] - o[1]) - (w[1][0] - o[0]) * (w[0][1] - o[1])).sum::<f64>()
            / 2.0
    };
    let mean = |r: &[[f64; 2]]| {
        let n = (r.len() - 1) as f64;
        r[..r.len() - 1].iter().fold([0.0, 0.0], |a, p| [a[0] + p[0] / n, a[1] + p[1] / n])
    };
    let (lf, uf) = (local["features"].as_array().unwrap(), utm["features"].as_array().unwrap());
    assert_eq!(lf.len(), uf.len());
    for (l, u) in lf.iter().zip(uf) {
        let (a_l, a_u) = (area(&ring(l)), area(&ring(u)));
        // UTM's scale near its zone's edge is 1.0001, its area 1.0003.
        assert!((a_u / a_l - 1.0).abs() < 2e-3, "area {a_l} m2 in the site frame, {a_u} m2 in UTM");
    }
    // Two different objects, so the distance is the yard's.
    let j = lf.iter().position(|f| f["properties"]["id"] != lf[0]["properties"]["id"]).unwrap();
    let (l0, l1, u0, u1) = (mean(&ring(&lf[0])), mean(&ring(&lf[j])), mean(&ring(&uf[0])), mean(&ring(&uf[j])));
    let (d_l, d_u) = ((l1[0] - l0[0]).hypot(l1[1] - l0[1]), (u1[0] - u0[0]).hypot(u1[1] - u0[1]));
    assert!(d_l > 0.3, "two objects {d_l} m apart");
    assert!((d_u - d_l).abs() < 1e-3 * d_l, "objects {d_l} m apart in the site frame, {d_u} m in UTM");
}

/// Readers that are not ours: Python's csv module reads every row with every column, and GDAL (the
/// library under QGIS and ArcGIS's importers; `.ci/run` installs gdal-bin) opens both files with its
/// GeoJSON and CSV drivers and counts every feature.
fn outside_readers_take_the_exports(site: &std::path::Path, csv: &str, geojson: &str, n: usize) {
    let dir = site.parent().unwrap();
    let (csv_path, gj_path) = (dir.join("site.csv"), dir.join("site.geojson"));
    std::fs::write(&csv_path, csv).unwrap();
    std::fs::write(&gj_path, geojson).unwrap();
    let py = std::process::Command::new("python3")
        .args(["-c", "import csv,sys; r=list(csv.DictReader(open(sys.argv[1], newline=''))); assert all(None not in x and len(x)==18 for x in r); print(len(r))"])
        .arg(&csv_path)
        .output()
        .expect("python3");
    assert!(py.status.success(), "{}", String::from_utf8_lossy(&py.stderr));
    assert_eq!(String::from_utf8_lossy(&py.stdout).trim(), n.to_string());
    match std::process::Command::new("ogrinfo").args(["-ro", "-al", "-so"]).arg(&gj_path).output() {
        Ok(o) => {
            let text = String::from_utf8_lossy(&o.stdout);
            assert!(o.status.success() && text.contains("using driver `GeoJSON' successful"), "{text}");
            assert!(text.contains(&format!("Feature Count: {n}")) && text.contains("Geometry: Polygon"), "{text}");
            let o = std::process::Command::new("ogrinfo").args(["-ro", "-al", "-so"]).arg(&csv_path).output().unwrap();
            let text = String::from_utf8_lossy(&o.stdout);
            assert!(
                text.contains("using driver `CSV' successful") && text.contains(&format!("Feature Count: {n}")),
                "{text}"
            );
        }
        Err(e) if std::env::var_os("CI").is_some() => panic!("ogrinfo (gdal-bin) is needed in CI: {e}"),
        Err(e) => println!("ogrinfo not installed ({e}): GDAL's check of the exports skipped"),
    }
}

fn measurement(id: u32, t_us: u64, v: f64) -> Record {
    Record::Measurement(Measurement {
        t_us,
        flight: "f".into(),
        source: "test".into(),
        id,
        kind: talus_core::ObjectKind::Heap,
        volume_m3: v,
        sigma_m3: 0.01,
        footprint_m2: 4.0,
        max_height_m: 1.0,
        centroid_m: [f64::from(id), 0.0],
        local_m: [f64::from(id), 0.0],
        confidence: 1.0,
        new: t_us == 0,
        material: None,
        mass_t: None,
        mass_sigma_t: None,
        outline_m: Vec::new(),
    })
}

/// A crash or power loss leaves some prefix of the last write on the card. At every byte where a
/// write can stop, the log reads back every record written before it, none corrupt, and the next
/// append cuts the torn tail off and lands whole.
#[test]
fn the_site_log_survives_a_crash_at_every_byte_of_a_write() {
    let dir = tmp("site-crash");
    let path = dir.join("site.jsonl");
    let records: Vec<Record> =
        (0..6).map(|i| measurement(1 + i % 2, u64::from(i) * 1_000_000, 1.0 + f64::from(i))).collect();
    log::append(&path, &records[..3]).unwrap();
    log::append(&path, &records[3..]).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let ends: Vec<usize> = bytes.iter().enumerate().filter(|(_, b)| **b == b'\n').map(|(i, _)| i + 1).collect();
    assert_eq!(ends.len(), 6);
    let extra = measurement(3, 99_000_000, 42.0);
    for cut in 0..=bytes.len() {
        let whole = ends.iter().filter(|&&e| e <= cut).count();
        let c = log::parse(&bytes[..cut]);
        assert_eq!(c.records, records[..whole], "cut at {cut}");
        assert_eq!(c.corrupt, 0, "cut at {cut}");
        assert_eq!(c.torn, !ends.contains(&cut) && cut > 0, "cut at {cut}");
        // Every 13th cut (and each boundary): the file as the crash left it, then the next append.
        if cut % 13 == 0 || ends.contains(&cut) {
            std::fs::write(&path, &bytes[..cut]).unwrap();
            log::append(&path, std::slice::from_ref(&extra)).unwrap();
            let after = log::read(&path).unwrap();
            let mut want = records[..whole].to_vec();
            want.push(extra.clone());
            assert_eq!((after.records, after.corrupt, after.torn), (want, 0, false), "append after a cut at {cut}");
        }
    }
    // A flipped bit inside one record costs that record only, and is counted.
    let mut bad = bytes.clone();
    let mid = (ends[2] + ends[3]) / 2;
    bad[mid] ^= 0x04;
    let c = log::parse(&bad);
    assert_eq!(c.corrupt, 1);
    assert_eq!(c.records.len(), 5);
    assert!(!c.records.contains(&records[3]));
}

/// A hover of heaps (place, footprint = volume) seen in a rectangular view, local frame.
pub fn hover(flight: &str, t_s: u64, objs: &[([f64; 2], f64)], view: [[f64; 2]; 2]) -> Hover {
    let [a, b] = view;
    Hover {
        t_us: t_s * 1_000_000,
        flight: flight.into(),
        source: "test".into(),
        sightings: objs
            .iter()
            .map(|&(p, fp)| Sighting {
                kind: talus_core::ObjectKind::Heap,
                volume_m3: fp,
                sigma_m3: 0.01,
                footprint_m2: fp,
                max_height_m: 1.0,
                local_m: p,
                details: Default::default(),
            })
            .collect(),
        view_local_m: vec![a, [b[0], a[1]], b, [a[0], b[1]]],
    }
}

fn apply(records: &mut Vec<Record>, h: &Hover) -> Vec<Record> {
    let added = identity::assign(&Site::from_records(records), h);
    records.extend(added.clone());
    added
}

fn ids(added: &[Record]) -> Vec<(u32, bool)> {
    added
        .iter()
        .filter_map(|r| match r {
            Record::Measurement(m) => Some((m.id, m.new)),
            _ => None,
        })
        .collect()
}

#[test]
fn a_new_flight_is_registered_by_its_objects_and_a_gone_object_closed() {
    let mut log = Vec::new();
    // Yard heaps of a few m^2 (match radius about a metre), unevenly spaced.
    let site = [([0.0, 0.0], 9.0), ([6.0, 1.0], 4.0), ([2.0, 7.0], 6.0)];
    let big = [[-20.0, -20.0], [20.0, 20.0]];
    assert_eq!(ids(&apply(&mut log, &hover("a", 0, &site, big))), vec![(1, true), (2, true), (3, true)]);
    // Flight b's local frame sits 12.5 m north, 4 m west of flight a's; heap 2 grew, heap 3 is gone and
    // a new heap stands where nothing was.
    let off = [12.5, -4.0];
    let seen: Vec<([f64; 2], f64)> = [(site[0].0, 9.0), (site[1].0, 5.0), ([-5.0, 5.0], 3.0)]
        .iter()
        .map(|&(p, fp)| ([p[0] - off[0], p[1] - off[1]], fp))
        .collect();
    let view = [[big[0][0] - off[0], big[0][1] - off[1]], [big[1][0] - off[0], big[1][1] - off[1]]];
    let added = apply(&mut log, &hover("b", 3600, &seen, view));
    assert_eq!(ids(&added), vec![(1, false), (2, false), (4, true)]);
    let Record::Survey(Survey { offset_m, registration, .. }) = &added[0] else { panic!("{added:?}") };
    assert!((offset_m[0] - off[0]).hypot(offset_m[1] - off[1]) < 1e-9 && *registration > 0.5, "{added:?}");
    assert!(added.iter().any(|r| matches!(r, Record::Closed(c) if c.id == 3)), "{added:?}");
    // Flight b again, looking only at heap 1: heap 2 and 4 are out of view, so stay open.
    let added =
        apply(&mut log, &hover("b", 3700, &seen[..1], [[-3.0 - off[0], -3.0 - off[1]], [3.0 - off[0], 3.0 - off[1]]]));
    assert_eq!(ids(&added), vec![(1, false)]);
    assert!(!added.iter().any(|r| matches!(r, Record::Closed(_))), "{added:?}");
    // A pit where heap 1 stands is not heap 1.
    let mut pit = hover("b", 3800, &seen[..1], view);
    pit.sightings[0].kind = talus_core::ObjectKind::Pit;
    let added = apply(&mut log, &pit);
    assert_eq!(ids(&added), vec![(5, true)]);
}

#[test]
fn site_inputs_that_cannot_be_placed_are_refused_clearly() {
    // Renders and measures a 720p dataset: CPU-heavy, so not beside the real-time tests.
    let _one = crate::support::exclusive();
    let dir = tmp("site-cli");
    let ds = dir.join("ds");
    ok(&run(&["synth", "--preset", "test-bed-4l", ds.to_str().unwrap()]));
    let site = dir.join("s.jsonl");
    let out = run(&["measure", ds.to_str().unwrap(), "--site", site.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("--time"), "{err}");
    let out =
        run(&["measure", ds.to_str().unwrap(), "--site", site.to_str().unwrap(), "--time", "2026-12-15T08:00:00Z"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("--position"), "{err}");
    let out = run(&[
        "measure",
        ds.to_str().unwrap(),
        "--site",
        site.to_str().unwrap(),
        "--time",
        "2026-12-15T08:00:00Z",
        "--position",
        "1.5,-2,-1",
        "--yaw-deg",
        "0",
    ]);
    let text = ok(&out);
    assert!(text.contains("heap 1 at (+1.5"), "{text}");
    let out = run(&["history", dir.join("nothing.jsonl").to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no site log"));
    // An origin needs a site and a place on the globe; nothing is appended otherwise.
    let before = std::fs::read(&site).unwrap();
    for (args, says) in [
        (
            vec!["site", "origin", dir.join("nothing.jsonl").to_str().unwrap(), "--lat", "1", "--lon", "2"],
            "no site log",
        ),
        (vec!["site", "origin", site.to_str().unwrap(), "--lat", "95", "--lon", "2"], "latitude 95"),
        (vec!["site", "origin", site.to_str().unwrap(), "--lat", "1", "--lon", "-200"], "longitude -200"),
        (vec!["site", "origin", site.to_str().unwrap(), "--lat", "1", "--lon", "2", "--at", "1"], "--at"),
    ] {
        let out = run(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(says) && err.lines().count() == 1, "{args:?}: {err}");
    }
    assert_eq!(std::fs::read(&site).unwrap(), before);
}
