//! The dashboard as a function from a request line to a reply, so every page is tested without a
//! socket. Each request reads its site log afresh: a log that `talus measure --site` or `talus fly
//! --site` appends to shows the new measurements on the next reload. Read-only: only GET and HEAD.

use crate::page;
use crate::sites::{SiteLog, SiteNow};
use anyhow::Result;
use std::path::PathBuf;
use talus_data::InputError;
use talus_measure::site;
use talus_measure::site::history;

/// Every site the dashboard serves.
#[derive(Debug, Clone)]
pub struct Dashboard {
    pub sites: Vec<SiteLog>,
}

/// An answer: status, content type, body, and a file name where the browser should save it.
#[derive(Debug, Clone)]
pub struct Reply {
    pub status: u16,
    pub content_type: &'static str,
    pub body: Vec<u8>,
    pub download: Option<String>,
}

impl Reply {
    fn ok(content_type: &'static str, body: impl Into<Vec<u8>>) -> Self {
        Reply { status: 200, content_type, body: body.into(), download: None }
    }

    fn html(status: u16, body: String) -> Self {
        Reply { status, content_type: "text/html; charset=utf-8", body: body.into_bytes(), download: None }
    }

    /// A site whose log stopped being readable: 500 with the reason, never an empty site.
    fn unreadable(s: &SiteLog, e: &anyhow::Error) -> Self {
        Reply::html(500, page::message("Site log unreadable", &format!("{}: {e:#}", site::store_shown(&s.path))))
    }

    fn not_found(what: &str) -> Self {
        Reply::html(404, page::message("Not found", &format!("{what} is not on this dashboard.")))
    }
}

impl Dashboard {
    /// The dashboard over these logs; a log that cannot be read, or is empty, is refused in one line
    /// (bad input: exit 2), so a mistyped path is said at start and never shows as an empty site.
    pub fn open(paths: &[PathBuf]) -> Result<Self> {
        if paths.is_empty() {
            return Err(InputError("talus serve: give at least one site log (talus measure --site LOG)".into()).into());
        }
        let mut sites: Vec<SiteLog> = Vec::new();
        for p in paths {
            let shown = site::store_shown(p);
            let c = site::read_store(p).map_err(|e| InputError(format!("{shown}: cannot read the site log: {e:#}")))?;
            if c.records.is_empty() {
                return Err(InputError(format!("{shown}: no site log here (or it is empty)")).into());
            }
            let stem = site::store_name(p).unwrap_or_else(|| "site".to_string());
            let base: String =
                stem.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '-' }).collect();
            let mut name = base.clone();
            let mut k = 2;
            while sites.iter().any(|s| s.name == name) {
                name = format!("{base}-{k}");
                k += 1;
            }
            sites.push(SiteLog { name, path: p.clone() });
        }
        Ok(Dashboard { sites })
    }

    /// Reads one site's log now.
    pub fn read(&self, site: &SiteLog) -> Result<SiteNow> {
        let c = site::read_store(&site.path)?;
        let history = history::build(&c.records, c.corrupt, c.torn);
        // Pictures that cannot be listed are surveys shown without them, never a site unreadable.
        let pictures = site::pictures::keys(&site.path).unwrap_or_default();
        Ok(SiteNow { records: c.records, history, pictures })
    }

    /// The reply to `method url` (the query string is ignored).
    pub fn respond(&self, method: &str, url: &str) -> Reply {
        if method != "GET" && method != "HEAD" {
            return Reply {
                status: 405,
                content_type: "text/plain; charset=utf-8",
                body: b"read-only: GET and HEAD only\n".to_vec(),
                download: None,
            };
        }
        let path = url.split(['?', '#']).next().unwrap_or("/");
        let parts: Vec<&str> = path.split('/').filter(|p| !p.is_empty()).collect();
        match parts.as_slice() {
            [] => self.index(),
            ["style.css"] => Reply::ok("text/css; charset=utf-8", page::STYLE),
            ["api", "sites"] => self.api_sites(),
            ["api", "site", name] => {
                self.with_site(name, |_, now| Ok(Reply::ok("application/json", serde_json::to_vec(&now.history)?)))
            }
            ["site", name] => self.with_site(name, |s, now| Ok(Reply::html(200, page::site(&s.name, &s.path, now)))),
            ["site", name, "plot.png"] => {
                self.with_site(name, |_, now| Ok(Reply::ok("image/png", site::plot::png(&now.history)?)))
            }
            ["site", name, "map.png"] => {
                self.with_site(name, |_, now| Ok(Reply::ok("image/png", crate::map::png(&now.records, &now.history)?)))
            }
            ["site", name, "export.csv"] => self.with_site(name, |s, now| {
                let mut r = Reply::ok("text/csv; charset=utf-8", site::export::csv(&now.records));
                r.download = Some(format!("{}.csv", s.name));
                Ok(r)
            }),
            ["site", name, "export.geojson"] => self.with_site(name, |s, now| {
                let mut r = Reply::ok(
                    "application/geo+json",
                    serde_json::to_vec(&site::export::geojson(&s.name, &now.records))?,
                );
                r.download = Some(format!("{}.geojson", s.name));
                Ok(r)
            }),
            ["site", name, "survey", file] => {
                // Only the picture is read: not the site's records, history and picture list.
                let Some(s) = self.find(name) else { return Reply::not_found(&format!("site {name:?}")) };
                match site::pictures::get(&s.path, file.strip_suffix(".png").unwrap_or("")) {
                    Ok(Some(png)) => Reply::ok("image/png", png),
                    Ok(None) => Reply::not_found(&format!("a picture {file:?} of site {}", s.name)),
                    Err(e) => Reply::unreadable(s, &e),
                }
            }
            ["site", name, "object", id] => {
                let Ok(id) = id.parse::<u32>() else { return Reply::not_found(&format!("object {id:?}")) };
                self.with_site(name, |s, now| match now.history.objects.iter().find(|o| o.id == id) {
                    Some(o) => Ok(Reply::html(200, page::object(&s.name, o))),
                    None => Ok(Reply::not_found(&format!("object {id} of site {}", s.name))),
                })
            }
            _ => Reply::not_found(&format!("{path:?}")),
        }
    }

    fn find(&self, name: &str) -> Option<&SiteLog> {
        self.sites.iter().find(|s| s.name == name)
    }

    /// Runs `f` on a site read now; an unknown site is 404, a log that stopped being readable 500
    /// with the reason (never an empty page that looks like a site without stock).
    fn with_site(&self, name: &str, f: impl FnOnce(&SiteLog, &SiteNow) -> Result<Reply>) -> Reply {
        let Some(s) = self.find(name) else { return Reply::not_found(&format!("site {name:?}")) };
        match self.read(s).and_then(|now| f(s, &now)) {
            Ok(r) => r,
            Err(e) => Reply::unreadable(s, &e),
        }
    }

    fn index(&self) -> Reply {
        let rows: Vec<(SiteLog, Result<SiteNow>)> = self.sites.iter().map(|s| (s.clone(), self.read(s))).collect();
        Reply::html(200, page::index(&rows))
    }

    fn api_sites(&self) -> Reply {
        let list: Vec<serde_json::Value> = self
            .sites
            .iter()
            .map(|s| match self.read(s) {
                Ok(now) => {
                    let t = page::Totals::of(&now.history);
                    serde_json::json!({
                        "name": s.name,
                        "log": site::store_shown(&s.path),
                        "open_objects": t.open,
                        "heap_volume_m3": t.heap_m3,
                        "heap_sigma_m3": t.heap_sigma_m3,
                        "heap_mass_t": t.heap_t,
                        "last_survey_utc": t.last_us.map(site::utc),
                        "measurements": now.history.measurements,
                    })
                }
                Err(e) => {
                    serde_json::json!({ "name": s.name, "log": site::store_shown(&s.path), "error": format!("{e:#}") })
                }
            })
            .collect();
        Reply::ok("application/json", serde_json::to_vec(&list).unwrap_or_default())
    }
}
