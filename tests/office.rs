//! The dashboard (`talus serve`) as its users meet it: a real server process on a free loopback port,
//! HTTP answers read off a socket, and the pages in a real headless browser (Chromium from Debian's
//! packages; `.ci/run` installs it), whose screenshots are kept under `target/test-artefacts/`.

use crate::support::{run, talus, tmp};
use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use talus_measure::site::{Closed, Measurement, Record, Survey, log};
use talus_office::page::{m3, tonnes};

/// `talus serve` on a free port, killed when dropped.
pub struct Served {
    child: Child,
    pub url: String,
}

impl Served {
    pub fn start(logs: &[&Path]) -> Served {
        let mut child = talus()
            .arg("serve")
            .args(logs)
            .args(["--bind", "127.0.0.1:0"])
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
        let url = line.split_whitespace().find(|w| w.starts_with("http://")).expect("the address served").to_string();
        Served { child, url }
    }
}

impl Drop for Served {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// One answer read off the socket.
pub struct Answer {
    pub status: u16,
    pub head: String,
    pub body: Vec<u8>,
}

impl Answer {
    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }
}

/// `method path` over a plain TCP connection, HTTP/1.1 with `Connection: close`.
pub fn http(url: &str, method: &str, path: &str) -> Answer {
    let host = url.trim_start_matches("http://").trim_end_matches('/');
    let mut s = std::net::TcpStream::connect(host).unwrap();
    s.set_read_timeout(Some(std::time::Duration::from_secs(20))).unwrap();
    write!(s, "{method} {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n").unwrap();
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).unwrap();
    let split = raw.windows(4).position(|w| w == b"\r\n\r\n").expect("a header");
    let head = String::from_utf8_lossy(&raw[..split]).into_owned();
    let status = head.split_whitespace().nth(1).and_then(|s| s.parse().ok()).unwrap();
    Answer { status, head, body: raw[split + 4..].to_vec() }
}

/// Where the browser's screenshots are kept (under the workspace's target folder).
fn artefacts() -> PathBuf {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../target/test-artefacts");
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The page at `url` after it loaded, as headless Chromium's DOM, and its screenshot at `shot`. `None`
/// (said on stdout) where no Chromium is installed; in CI its absence fails the test.
pub fn browser(url: &str, shot: &str) -> Option<String> {
    let Some(exe) = ["chromium", "chromium-browser"]
        .into_iter()
        .find(|c| std::process::Command::new(c).arg("--version").output().is_ok_and(|o| o.status.success()))
    else {
        assert!(std::env::var_os("CI").is_none(), "CI needs chromium for the browser tests");
        println!("no chromium: the browser half of this test is skipped");
        return None;
    };
    let profile = tmp(&format!("chromium-{shot}"));
    let base = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--hide-scrollbars",
        "--virtual-time-budget=10000",
    ];
    let chrome = |extra: &[&str]| {
        let out = std::process::Command::new(exe)
            .args(base)
            .arg(format!("--user-data-dir={}", profile.display()))
            .args(extra)
            .arg(url)
            .output()
            .unwrap();
        assert!(out.status.success(), "chromium: {}", String::from_utf8_lossy(&out.stderr));
        out
    };
    let dom = String::from_utf8_lossy(&chrome(&["--dump-dom"]).stdout).into_owned();
    let png = artefacts().join(format!("{shot}.png"));
    chrome(&["--window-size=1400,2400", &format!("--screenshot={}", png.display())]);
    let bytes = std::fs::read(&png).unwrap();
    assert!(
        bytes.starts_with(b"\x89PNG") && bytes.len() > 20_000,
        "screenshot {}: {} bytes",
        png.display(),
        bytes.len()
    );
    println!("screenshot: {}", png.display());
    Some(dom)
}

fn measurement(id: u32, t_s: u64, v: f64, mass_t: Option<f64>) -> Record {
    Record::Measurement(Measurement {
        t_us: t_s * 1_000_000,
        flight: "uuid-1 <script>alert(1)</script>".into(),
        source: "test <yard>".into(),
        id,
        kind: if id == 2 { talus_core::ObjectKind::Pit } else { talus_core::ObjectKind::Heap },
        volume_m3: v,
        sigma_m3: v * 0.01,
        footprint_m2: v,
        max_height_m: 2.0,
        centroid_m: [f64::from(id) * 10.0, 5.0],
        local_m: [f64::from(id) * 10.0, 5.0],
        confidence: 1.0,
        new: t_s == 1_797_228_000,
        material: mass_t.map(|_| "gravel".to_string()),
        mass_t,
        mass_sigma_t: mass_t.map(|t| t * 0.05),
        outline_m: vec![
            [f64::from(id) * 10.0 - 2.0, 3.0],
            [f64::from(id) * 10.0 + 2.0, 3.0],
            [f64::from(id) * 10.0, 7.0],
        ],
    })
}

/// A yard of two heaps and a pit over two surveys, one heap hauled away: known numbers to find.
fn yard_log(dir: &Path) -> PathBuf {
    let p = dir.join("north-yard.jsonl");
    let survey = |t: u64| {
        Record::Survey(Survey {
            t_us: t * 1_000_000,
            flight: "uuid-1".into(),
            source: "test".into(),
            offset_m: [0.0, 0.0],
            registration: 1.0,
            view_m: vec![[-50.0, -50.0], [50.0, -50.0], [50.0, 50.0], [-50.0, 50.0]],
        })
    };
    let (t0, t1) = (1_797_228_000, 1_797_228_000 + 86_400);
    log::append(
        &p,
        &[
            survey(t0),
            measurement(1, t0, 412.25, Some(659.6)),
            measurement(2, t0, 35.5, None),
            measurement(3, t0, 120.0, Some(192.0)),
            survey(t1),
            measurement(1, t1, 455.75, Some(729.2)),
            measurement(2, t1, 36.25, None),
            Record::Closed(Closed {
                t_us: t1 * 1_000_000,
                flight: "uuid-1".into(),
                id: 3,
                reason: "in full view and not found".into(),
            }),
        ],
    )
    .unwrap();
    p
}

/// Every page, picture, export and error answer over HTTP; a measurement appended while serving shows
/// on the next request.
#[test]
fn the_dashboard_answers_every_page_over_http() {
    let dir = tmp("office-http");
    let log_path = yard_log(&dir);
    let s = Served::start(&[&log_path]);
    assert!(s.url.starts_with("http://127.0.0.1:"), "bound to loopback by default: {}", s.url);

    let index = http(&s.url, "GET", "/");
    assert_eq!(index.status, 200);
    assert!(index.head.contains("text/html"));
    let html = index.text();
    // Open heaps now: heap 1's latest only (heap 3 was hauled); the pit is not stock.
    assert!(html.contains("href=\"/site/north-yard\""), "{html}");
    assert!(html.contains(&format!(">{}<", m3(455.75))), "{html}");
    assert!(html.contains(&format!(">{}<", tonnes(Some(729.2)))), "{html}");

    let site = http(&s.url, "GET", "/site/north-yard").text();
    for needle in [m3(455.75), m3(36.25), m3(120.0), m3(412.25), tonnes(Some(659.6))] {
        assert!(site.contains(&format!(">{needle}<")), "{needle} missing from the site page");
    }
    assert!(site.contains("gravel") && site.contains("closed") && site.contains("growing"), "{site}");
    // The flight name is shown in every measurement row: escaped, never markup.
    assert!(site.contains("uuid-1 &lt;script&gt;alert(1)&lt;/script&gt;"), "user text is escaped");
    assert!(!site.contains("<script>alert"));

    for pic in ["plot.png", "map.png"] {
        let a = http(&s.url, "GET", &format!("/site/north-yard/{pic}"));
        assert_eq!(a.status, 200, "{pic}");
        assert!(
            a.head.contains("image/png") && a.body.starts_with(b"\x89PNG") && a.body.len() > 5_000,
            "{pic}: {} bytes\n{}",
            a.body.len(),
            a.head
        );
    }
    let csv = http(&s.url, "GET", "/site/north-yard/export.csv");
    assert!(
        csv.head.contains("text/csv") && csv.head.contains("attachment; filename=\"north-yard.csv\""),
        "{}",
        csv.head
    );
    assert_eq!(csv.text().split("\r\n").filter(|l| !l.is_empty()).count(), 1 + 5);
    let gj: serde_json::Value =
        serde_json::from_slice(&http(&s.url, "GET", "/site/north-yard/export.geojson").body).unwrap();
    assert_eq!(gj["features"].as_array().unwrap().len(), 5);
    let api: serde_json::Value = serde_json::from_slice(&http(&s.url, "GET", "/api/sites").body).unwrap();
    assert_eq!(api[0]["heap_volume_m3"].as_f64(), Some(455.75));
    assert_eq!(api[0]["open_objects"].as_u64(), Some(2));
    let obj = http(&s.url, "GET", "/site/north-yard/object/1");
    assert_eq!(obj.status, 200);
    assert!(obj.text().contains(&m3(412.25)) && obj.text().contains(&m3(455.75)));
    let head = http(&s.url, "HEAD", "/site/north-yard");
    assert_eq!((head.status, head.body.len()), (200, 0));

    assert_eq!(http(&s.url, "GET", "/site/south-yard").status, 404);
    assert_eq!(http(&s.url, "GET", "/site/north-yard/object/99").status, 404);
    assert_eq!(http(&s.url, "GET", "/nothing/here").status, 404);
    assert_eq!(http(&s.url, "POST", "/").status, 405, "read-only");
    assert_eq!(http(&s.url, "DELETE", "/site/north-yard").status, 405, "read-only");

    // Live: what is appended now is on the next page.
    log::append(&log_path, &[measurement(1, 1_797_228_000 + 2 * 86_400, 470.5, Some(752.8))]).unwrap();
    assert!(http(&s.url, "GET", "/site/north-yard").text().contains(&format!(">{}<", m3(470.5))));

    // A log that stops being readable says so, never an empty site.
    std::fs::remove_file(&log_path).unwrap();
    std::fs::create_dir(&log_path).unwrap();
    let gone = http(&s.url, "GET", "/site/north-yard");
    assert_eq!(gone.status, 500);
    assert!(gone.text().contains("north-yard.jsonl"));
}

/// The site page in Chromium: the numbers are there and both pictures loaded.
#[test]
fn the_dashboard_renders_in_a_browser() {
    let dir = tmp("office-browser");
    let log_path = yard_log(&dir);
    let s = Served::start(&[&log_path]);
    let Some(dom) = browser(&format!("{}site/north-yard", s.url), "dashboard-yard") else { return };
    assert!(dom.contains("id=\"plot\"") && dom.contains("data-loaded=\"yes\""), "{dom}");
    assert!(!dom.contains("data-loaded=\"no\""), "a picture did not load: {dom}");
    assert!(dom.contains(&m3(455.75)) && dom.contains(&m3(36.25)));
}

/// Bad input: a missing log and a bad address each exit 2 with one line, before anything is served.
#[test]
fn serve_refuses_bad_input_in_one_line() {
    let dir = tmp("office-bad");
    for (args, says) in [
        (vec!["serve", dir.join("none.jsonl").to_str().unwrap()], "no site log here"),
        (vec!["serve", yard_log(&dir).to_str().unwrap(), "--bind", "localhost-ish"], "--bind"),
    ] {
        let out = run(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(says) && err.trim().lines().count() == 1, "{args:?}: {err}");
    }
}
