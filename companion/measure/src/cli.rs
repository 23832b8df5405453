//! What `talus measure` and `talus history` do with their results: the table or one JSON object on
//! stdout, the report picture, the site log and its summary, the history table and plot.

use crate::measure::{self, Options};
use crate::{report, site};
use anyhow::Result;
use std::io::Write;
use std::path::{Path, PathBuf};
use talus_data::{Dataset, InputError};

/// Where a measurement goes besides stdout.
#[derive(Debug, Clone, Default)]
pub struct Outputs {
    /// Exactly one JSON object on stdout instead of the table.
    pub json: bool,
    /// The report picture.
    pub picture: Option<PathBuf>,
    /// The site log, and where and when the hover was where the telemetry does not say.
    pub site: Option<(PathBuf, site::PlaceOverrides)>,
}

/// Measures `ds` and writes the result where `outputs` say; `progress(done, total)` as frames go.
pub fn measure(
    ds: &Dataset,
    opts: &Options,
    outputs: &Outputs,
    progress: impl FnMut(usize, usize),
    out: &mut dyn Write,
) -> Result<()> {
    let (cfg, _) = opts.config()?;
    let (r, measured, mask) = measure::measure(ds, opts, progress)?;
    if outputs.json {
        writeln!(out, "{}", serde_json::to_string(&r)?)?;
    } else {
        write!(out, "{}", measure::table(&r))?;
    }
    if let Some((log, place)) = &outputs.site {
        let added = site::file_dataset(log, ds, &measured, &cfg.noise, place.clone())?;
        if !outputs.json {
            write!(out, "{}", site::summary(log, &added))?;
        }
    }
    if let Some(p) = &outputs.picture {
        report::write(p, &ds.intrinsics, &ds.frames[0].depth, ds.camera.depth_scale as f32, &mask, &r)?;
        if !outputs.json {
            writeln!(out, "report: {}", p.display())?;
        }
    }
    Ok(())
}

/// A site's history from its log: the table (or JSON) and, when asked, the plot.
pub fn history(path: &Path, json: bool, plot: Option<&Path>, out: &mut dyn Write) -> Result<()> {
    let c = site::log::read(path)?;
    if c.records.is_empty() && c.corrupt == 0 && !c.torn {
        return Err(InputError(format!("{}: no site log here (or it is empty)", path.display())).into());
    }
    let h = site::history::build(&c.records, c.corrupt, c.torn);
    if json {
        writeln!(out, "{}", serde_json::to_string(&h)?)?;
    } else {
        write!(out, "{}", site::history::table(&path.display().to_string(), &h))?;
    }
    if let Some(p) = plot {
        site::plot::write(p, &h)?;
        if !json {
            writeln!(out, "plot: {}", p.display())?;
        }
    }
    Ok(())
}
