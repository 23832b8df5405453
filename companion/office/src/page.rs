//! The dashboard's HTML: one function a page, everything user-given escaped, the stylesheet embedded.
//! Numbers are written as the site log holds them (volumes in m³, tonnes, 1-sigma), times in UTC.

use crate::sites::{SiteLog, SiteNow};
use anyhow::Result;
use std::fmt::Write as _;
use std::path::Path;
use talus_core::ObjectKind;
use talus_measure::site::history::{History, ObjectHistory};
use talus_measure::site::utc;

/// The stylesheet, served as `/style.css`.
pub const STYLE: &str = include_str!("../assets/style.css");

/// Text made safe inside HTML elements and attribute values.
pub fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            _ => o.push(c),
        }
    }
    o
}

/// A volume in m³ with the digits that matter at its size (a 5000 m³ pile to 0.1 m³, a test-bed heap
/// of a few litres to 0.1 L).
pub fn m3(v: f64) -> String {
    let a = v.abs();
    if a >= 100.0 {
        format!("{v:.1}")
    } else if a >= 1.0 {
        format!("{v:.3}")
    } else {
        format!("{v:.6}")
    }
}

/// Tonnes, or a dash where no density was known.
pub fn tonnes(t: Option<f64>) -> String {
    t.map_or_else(|| "–".to_string(), |t| if t.abs() >= 10.0 { format!("{t:.1}") } else { format!("{t:.4}") })
}

/// What a site holds now: its open heaps' latest volumes and tonnes, and when it was last surveyed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Totals {
    pub open: usize,
    pub heap_m3: f64,
    /// 1-sigma of the sum (independent measurements).
    pub heap_sigma_m3: f64,
    /// The open heaps' tonnes, where every one of them has a density.
    pub heap_t: Option<f64>,
    pub last_us: Option<u64>,
}

impl Totals {
    pub fn of(h: &History) -> Totals {
        let open: Vec<&ObjectHistory> = h.objects.iter().filter(|o| o.status == "open").collect();
        let heaps: Vec<_> =
            open.iter().filter(|o| o.kind == ObjectKind::Heap).filter_map(|o| o.points.last()).collect();
        Totals {
            open: open.len(),
            heap_m3: heaps.iter().map(|p| p.volume_m3).sum(),
            heap_sigma_m3: heaps.iter().map(|p| p.sigma_m3 * p.sigma_m3).sum::<f64>().sqrt(),
            heap_t: if heaps.is_empty() { None } else { heaps.iter().map(|p| p.mass_t).sum() },
            last_us: h.objects.iter().flat_map(|o| o.points.iter().map(|p| p.t_us)).max(),
        }
    }
}

fn frame(title: &str, body: &str) -> String {
    format!(
        "<!doctype html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{t} · Talus</title>\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\
         <link rel=\"stylesheet\" href=\"/style.css\"></head>\n<body>\
         <header><h1><a href=\"/\">Talus</a> · {t}</h1></header>\n<main>{body}</main></body></html>\n",
        t = esc(title)
    )
}

/// A page that only says something (not found, unreadable log).
pub fn message(title: &str, text: &str) -> String {
    frame(title, &format!("<p class=\"error\">{}</p><p><a href=\"/\">All sites</a></p>", esc(text)))
}

/// The list of sites.
pub fn index(sites: &[(SiteLog, Result<SiteNow>)]) -> String {
    let mut b = String::from(
        "<h2>Sites</h2><table id=\"sites\"><tr><th>site</th><th class=\"num\">open objects</th>\
         <th class=\"num\">heaps m³</th><th class=\"num\">±1σ m³</th><th class=\"num\">tonnes</th>\
         <th>last survey (UTC)</th><th class=\"num\">measurements</th></tr>",
    );
    for (s, now) in sites {
        let link = format!("<a href=\"/site/{n}\">{n}</a>", n = esc(&s.name));
        match now {
            Ok(now) => {
                let t = Totals::of(&now.history);
                let _ = write!(
                    b,
                    "<tr data-site=\"{n}\"><td>{link}</td><td class=\"num\">{}</td><td class=\"num\">{}</td>\
                     <td class=\"num\">{}</td><td class=\"num\">{}</td><td>{}</td><td class=\"num\">{}</td></tr>",
                    t.open,
                    m3(t.heap_m3),
                    m3(t.heap_sigma_m3),
                    tonnes(t.heap_t),
                    t.last_us.map(utc).unwrap_or_default(),
                    now.history.measurements,
                    n = esc(&s.name),
                );
            }
            Err(e) => {
                let _ = write!(
                    b,
                    "<tr><td>{link}</td><td colspan=\"6\" class=\"error\">{}</td></tr>",
                    esc(&format!("{e:#}"))
                );
            }
        }
    }
    b += "</table>";
    frame("Sites", &b)
}

/// One site: the plot, the plan, its objects and every measurement of each.
pub fn site(name: &str, log: &Path, now: &SiteNow) -> String {
    let h = &now.history;
    let t = Totals::of(h);
    let n = esc(name);
    let mut b = format!(
        "<p class=\"meta\">Log <code>{}</code> · {} surveys in {} flights · {} measurements · last survey {} UTC{}</p>\
         <p>Heaps now: <strong id=\"total-m3\">{}</strong> m³ ± {} (1σ) · <strong id=\"total-t\">{}</strong> t · \
         Export: <a href=\"/site/{n}/export.csv\">CSV</a> · <a href=\"/site/{n}/export.geojson\">GeoJSON</a> · \
         <a href=\"/api/site/{n}\">JSON</a></p>",
        esc(&talus_measure::site::store_shown(log)),
        h.surveys,
        h.flights,
        h.measurements,
        t.last_us.map(utc).unwrap_or_default(),
        if h.corrupt_lines > 0 || h.torn_tail {
            format!(" · <span class=\"error\">{} corrupt lines skipped</span>", h.corrupt_lines)
        } else {
            String::new()
        },
        m3(t.heap_m3),
        m3(t.heap_sigma_m3),
        tonnes(t.heap_t),
    );
    let _ = write!(
        b,
        "<div class=\"pictures\"><img id=\"plot\" data-check src=\"/site/{n}/plot.png\" width=\"1280\" height=\"720\" \
         alt=\"volume over time\"><img id=\"map\" data-check src=\"/site/{n}/map.png\" width=\"720\" height=\"720\" \
         alt=\"plan of the site\"></div>"
    );
    b += "<h2>Objects</h2><table id=\"objects\"><tr><th>id</th><th>kind</th><th>material</th>\
          <th class=\"num\">volume m³</th><th class=\"num\">±1σ m³</th><th class=\"num\">tonnes</th>\
          <th>last seen (UTC)</th><th>trend</th><th class=\"num\">rate m³/h</th><th>status</th>\
          <th class=\"num\">measurements</th></tr>";
    for o in &h.objects {
        let Some(last) = o.points.last() else { continue };
        let _ = write!(
            b,
            "<tr class=\"{status}\" data-object=\"{id}\"><td><a href=\"/site/{n}/object/{id}\">#{id}</a></td><td>{}</td>\
             <td>{}</td><td class=\"num volume\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td>{}</td>\
             <td><span class=\"badge {trend}\">{trend}</span></td><td class=\"num\">{}</td><td>{status}</td>\
             <td class=\"num\">{}</td></tr>",
            o.kind,
            esc(o.material.as_deref().unwrap_or("–")),
            m3(last.volume_m3),
            m3(last.sigma_m3),
            tonnes(last.mass_t),
            utc(last.t_us),
            o.rate_m3_per_h.map_or_else(|| "–".into(), |r| format!("{r:+.4}")),
            o.points.len(),
            id = o.id,
            status = o.status,
            trend = o.trend,
        );
    }
    b += "</table>";
    b += &surveys(name, now);
    for o in &h.objects {
        b += &measurements(o);
    }
    // Marks whether each picture arrived, for people and for the browser test alike.
    b += "<script>\
          window.addEventListener('load', function () {\
            for (const img of document.querySelectorAll('img[data-check]')) {\
              img.dataset.loaded = (img.complete && img.naturalWidth > 0) ? 'yes' : 'no';\
            }\
          });\
          </script>";
    frame(&format!("Site {name}"), &b)
}

/// Every survey, newest first: when, which flight, what it measured, and its report picture (what
/// the camera saw, outlines and volumes drawn) where the store keeps one. The newest picture loads
/// with the page, the others as they are scrolled to.
fn surveys(name: &str, now: &SiteNow) -> String {
    use talus_measure::site::{Record, pictures};
    let n = esc(name);
    let mut b = String::from("<h2>Surveys</h2><div class=\"surveys\">");
    let list: Vec<&talus_measure::site::Survey> = now
        .records
        .iter()
        .rev()
        .filter_map(|r| match r {
            Record::Survey(s) => Some(s),
            _ => None,
        })
        .collect();
    for (i, s) in list.iter().enumerate() {
        let objects: Vec<String> = now
            .records
            .iter()
            .filter_map(|r| match r {
                Record::Measurement(m) if m.t_us == s.t_us && m.flight == s.flight => {
                    Some(format!("#{} {} m³", m.id, m3(m.volume_m3)))
                }
                _ => None,
            })
            .collect();
        let key = Some(pictures::key(s)).filter(|k| now.pictures.contains(k));
        let picture = match &key {
            Some(k) => format!(
                "<a href=\"/site/{n}/survey/{k}.png\"><img class=\"survey\" data-check src=\"/site/{n}/survey/{k}.png\"{} \
                 alt=\"report picture of the survey at {} UTC\"></a>",
                if i == 0 { "" } else { " loading=\"lazy\"" },
                utc(s.t_us)
            ),
            None => "<p class=\"meta\">no picture kept (filed in flight, or before pictures were kept)</p>".into(),
        };
        let _ = write!(
            b,
            "<figure data-survey=\"{}\">{picture}<figcaption>{} UTC · flight {} · registration {:.2} · {}</figcaption></figure>",
            key.as_deref().unwrap_or(""),
            utc(s.t_us),
            esc(&s.flight),
            s.registration,
            if objects.is_empty() { "nothing measured".to_string() } else { objects.join(", ") },
        );
    }
    b += "</div>";
    b
}

fn measurements(o: &ObjectHistory) -> String {
    let mut b = format!(
        "<section id=\"object-{id}\"><h3>#{id} {} ({})</h3><table class=\"measurements\"><tr><th>time (UTC)</th>\
         <th class=\"num\">volume m³</th><th class=\"num\">±1σ m³</th><th class=\"num\">tonnes</th>\
         <th class=\"num\">change m³</th><th>flight</th><th class=\"num\">id confidence</th></tr>",
        o.kind,
        o.status,
        id = o.id
    );
    for p in &o.points {
        let change = p.change_m3.map_or_else(String::new, |c| {
            if p.significant { format!("<span class=\"sig\">{} *</span>", m3(c)) } else { m3(c) }
        });
        let _ = write!(
            b,
            "<tr><td>{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td><td class=\"num\">{}</td>\
             <td class=\"num\">{change}</td><td>{}</td><td class=\"num\">{:.2}</td></tr>",
            utc(p.t_us),
            m3(p.volume_m3),
            m3(p.sigma_m3),
            tonnes(p.mass_t),
            esc(&p.flight),
            p.confidence
        );
    }
    if let Some(t) = o.closed_us {
        let _ = write!(
            b,
            "<tr class=\"closed\"><td>{}</td><td colspan=\"6\">closed: in full view and gone</td></tr>",
            utc(t)
        );
    }
    b += "</table><p class=\"meta\">* a change beyond 2σ of the difference</p></section>";
    b
}

/// One object's page: its measurements.
pub fn object(site: &str, o: &ObjectHistory) -> String {
    let back = format!("<p><a href=\"/site/{n}\">Site {n}</a></p>", n = esc(site));
    frame(&format!("Site {site}, object #{}", o.id), &(back + &measurements(o)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn html_is_escaped() {
        assert_eq!(esc("<a href=\"x\">&'"), "&lt;a href=&quot;x&quot;&gt;&amp;&#39;");
    }

    #[test]
    fn volumes_keep_the_digits_that_matter() {
        assert_eq!(m3(1234.56), "1234.6");
        assert_eq!(m3(12.3456), "12.346");
        assert_eq!(m3(0.006009), "0.006009");
        assert_eq!(tonnes(None), "–");
        assert_eq!(tonnes(Some(21.14)), "21.1");
    }
}
