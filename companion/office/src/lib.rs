//! talus-office: the office side of Talus, for the people who buy the survey and never open a ground
//! station. `talus serve` shows one or more site logs in a browser: the sites, each site's heaps and
//! pits with volume, tonnes, sigma and when they were last seen, the history plot, a plan of the
//! yard, every measurement of an object, and the CSV and GeoJSON exports.
//!
//! - [`dashboard`]: requests to replies, no sockets: every page, picture, export and JSON answer.
//! - [`page`]: the HTML, escaped, with the stylesheet embedded (no external CDN, works offline).
//! - [`map`]: the plan of a site: each object's latest outline in the site frame.
//! - [`sites`]: a site log as named, and a site as read now (what the pages draw).
//! - [`serve`]: the HTTP loop (tiny_http) around a [`dashboard::Dashboard`], read-only.
#![allow(missing_docs)]

pub mod dashboard;
pub mod map;
pub mod page;
pub mod serve;
pub mod sites;
