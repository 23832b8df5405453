//! What a page is made of: a site log as the dashboard names it, and a site as read now. Shared by
//! the dashboard (which reads) and the pages (which draw), so neither depends on the other.

use std::collections::HashSet;
use std::path::PathBuf;
use talus_measure::site::Record;
use talus_measure::site::history::History;

/// One site log the dashboard shows, under a name taken from its file.
#[derive(Debug, Clone)]
pub struct SiteLog {
    /// The name in URLs and titles: the file's stem, made unique.
    pub name: String,
    pub path: PathBuf,
}

/// A site as read now: its records, its history, and which surveys have a report picture.
pub struct SiteNow {
    pub records: Vec<Record>,
    pub history: History,
    /// The picture keys the store holds (see `talus_measure::site::pictures`).
    pub pictures: HashSet<String>,
}
