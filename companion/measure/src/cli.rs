//! What `talus measure` and `talus history` do with their results: the table or one JSON object on
//! stdout, the report picture, the site log and its summary, the history table and plot.

use crate::measure::{self, Options};
use crate::mosaic::{FramePose, PosedFrame};
use crate::{report, site};
use anyhow::Result;
use std::io::Write;
use std::path::{Path, PathBuf};
use talus_data::{Dataset, InputError, Micros, VehiclePose};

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

/// Measures `ds` and writes the result where `outputs` say; `progress(done, total)` as frames go. A
/// flight recording is measured hover by hover (see [`hovers`]).
pub fn measure(
    ds: &Dataset,
    opts: &Options,
    outputs: &Outputs,
    progress: impl FnMut(usize, usize),
    out: &mut dyn Write,
) -> Result<()> {
    if talus_data::recording::is_recording(&ds.root) {
        return measure_recording(ds, opts, outputs, out);
    }
    let ds = &measure::usable_frames(ds)?;
    let (cfg, _) = opts.config()?;
    // A mosaic's piles are placed by its registered frames, not by one hover's position and
    // heading, which is all the site log knows how to file yet: refused rather than filed wrong.
    if outputs.site.is_some() && crate::mosaic::pattern_poses(ds)?.is_some() {
        return Err(talus_data::InputError(format!(
            "{}: a survey pattern (frames.jsonl and a telemetry.tlog that spread the frames) is measured as one mosaic, which --site cannot file yet; measure it without --site",
            ds.root.display()
        ))
        .into());
    }
    let (r, measured, mask) = measure::measure(ds, opts, progress)?;
    if outputs.json {
        writeln!(out, "{}", serde_json::to_string(&r)?)?;
    } else {
        write!(out, "{}", measure::table(&r))?;
    }
    // The picture is drawn once, for the file and for the site (where the office sees it).
    let picture = match (&outputs.picture, &outputs.site) {
        (None, None) => None,
        _ => {
            // A mosaic's picture is the frame its mask belongs to.
            let shown = r.mosaic.as_ref().and_then(|m| ds.frames.iter().find(|f| f.index == m.picture_frame));
            let frame = shown.unwrap_or(&ds.frames[0]);
            Some(report::png(&ds.intrinsics, &frame.depth, ds.camera.depth_scale as f32, &mask, &r)?)
        }
    };
    if let Some((log, place)) = &outputs.site {
        let reported = site::Reported { heaps: &r.heaps, mask: &mask };
        let filed = site::file_dataset(log, ds, &measured, reported, &cfg.noise, place.clone())?;
        // Also where the hover was filed before (a retry after a failed picture): once stored, kept.
        if let Some(png) = &picture {
            site::pictures::put(log, &site::pictures::key_of(&filed.flight, filed.t_us), png)?;
        }
        if !outputs.json {
            write!(out, "{}", site::summary(log, &filed.added))?;
        }
    }
    if let (Some(p), Some(png)) = (&outputs.picture, &picture) {
        std::fs::write(p, png).map_err(|e| anyhow::anyhow!("writing {}: {e}", p.display()))?;
        if !outputs.json {
            writeln!(out, "report: {}", p.display())?;
        }
    }
    Ok(())
}

/// The hovers of a flight recording: for each heap report, the frames the flight fused for it, as a
/// dataset of their own. Frames of a whole flight are not one hover: the vehicle moved between them.
/// Which frames were fused is in `hovers.jsonl`; a recording made before it was kept takes the last
/// `TAL_FRAMES` handed over before the report (the fused ones unless some were dropped or refused).
pub fn hovers(ds: &Dataset) -> Result<Vec<(talus_data::recording::ReportTime, Dataset)>> {
    use talus_data::recording::{frames_per_measurement, read_hovers, read_patterns, read_stamps, report_times};
    let stamps = read_stamps(&ds.root)?;
    let n = frames_per_measurement(&ds.root);
    let fused = read_hovers(&ds.root)?;
    // A pattern's report is its mosaic's (see [`patterns`]), not a hover's.
    let mosaics: Vec<Micros> = read_patterns(&ds.root)?.iter().map(|p| p.at_us).collect();
    let mut out = Vec::new();
    for r in report_times(&ds.root).into_iter().filter(|r| !mosaics.contains(&r.at)) {
        let wanted: Vec<u32> = match fused.iter().find(|h| h.at_us == r.at) {
            Some(h) => stamps.iter().filter(|s| h.captured_us.contains(&s.captured_us)).map(|s| s.index).collect(),
            None => {
                let before: Vec<u32> = stamps.iter().filter(|s| s.t_us <= r.at).map(|s| s.index).collect();
                before[before.len().saturating_sub(n)..].to_vec()
            }
        };
        let mut h = ds.clone();
        h.frames.retain(|f| wanted.contains(&f.index));
        h.skipped.retain(|s| wanted.contains(&s.index));
        if !h.frames.is_empty() {
            out.push((r, h));
        }
    }
    Ok(out)
}

/// A recording's flown pattern: what became of it in flight, its frames as a dataset of their own,
/// and the poses the flight's mosaic placed them with.
pub struct RecordedPattern {
    pub flown: talus_data::recording::PatternFlown,
    pub frames: Dataset,
    pub poses: Vec<PosedFrame>,
}

/// A recording's flown patterns, their frames matched to the recording's by capture time.
pub fn patterns(ds: &Dataset) -> Result<Vec<RecordedPattern>> {
    use talus_data::recording::{read_patterns, read_stamps};
    let stamps = read_stamps(&ds.root)?;
    let mut out = Vec::new();
    for p in read_patterns(&ds.root)? {
        let mut poses = Vec::new();
        for shot in &p.frames {
            let Some(s) = stamps.iter().find(|s| s.captured_us == shot.captured_us) else { continue };
            let pose = VehiclePose { ned_m: shot.ned_m, attitude_rad: shot.attitude_rad };
            poses.push(PosedFrame {
                index: s.index,
                pose: FramePose { pose: Some(pose), captured: Some(shot.captured_us) },
            });
        }
        let mut h = ds.clone();
        h.frames.retain(|f| poses.iter().any(|q| q.index == f.index));
        h.skipped.retain(|s| poses.iter().any(|q| q.index == s.index));
        if h.frames.len() < p.frames.len() {
            return Err(InputError(format!(
                "{}: a pattern measured at {} us names {} frames, and only {} of them are in the recording",
                ds.root.display(),
                p.at_us.0,
                p.frames.len(),
                h.frames.len()
            ))
            .into());
        }
        out.push(RecordedPattern { flown: p, frames: h, poses });
    }
    Ok(out)
}

/// A recording, measured hover by hover (each with its own detection and table); one JSON object with
/// a `hovers` array under `--json`.
fn measure_recording(ds: &Dataset, opts: &Options, outputs: &Outputs, out: &mut dyn Write) -> Result<()> {
    let hovers = hovers(ds)?;
    let patterns = patterns(ds)?;
    if hovers.is_empty() && patterns.is_empty() {
        return Err(InputError(format!(
            "{}: a flight recording with no heap report: its frames are a flight, not one hover; copy one hover's frames (frames.jsonl gives their times) into a dataset folder and measure that",
            ds.root.display()
        ))
        .into());
    }
    let mut json = Vec::new();
    for (r, h) in &hovers {
        let (report, _, _) = measure::measure(h, opts, |_, _| {})?;
        if outputs.json {
            json.push(serde_json::json!({ "heap": r.heap, "at_us": r.at, "report": report }));
        } else {
            writeln!(out, "hover of heap {} (reported at {} us), frames {}:", r.heap, r.at.0, frame_list(h))?;
            write!(out, "{}", measure::table(&report))?;
        }
    }
    // A pattern is measured with the flight's angle of repose (its material, else its
    // TAL_REPOSE_DEG), unless one is given here: the same mosaic, the same volume.
    let mut flown_opts = opts.clone();
    if opts.material.is_none() && opts.repose_deg.is_none() {
        let (material, repose_deg) = talus_data::recording::flight_repose(&ds.root);
        flown_opts.material = material.clone();
        flown_opts.repose_deg = repose_deg.filter(|_| material.is_none());
    }
    let mut mosaics = Vec::new();
    for RecordedPattern { flown: p, frames: h, poses } in &patterns {
        let head =
            format!("survey pattern measured at {} us ({} in flight), {} frames", p.at_us.0, p.outcome, h.frames.len());
        // A mosaic refused (its registration inconsistent, too few frames placed) is that pattern's
        // answer, as it was in flight; the recording's other hovers and patterns are still measured.
        match measure::measure_posed(h, &flown_opts, Some(poses), |_, _| {}) {
            Ok((report, _, _)) if outputs.json => {
                mosaics.push(serde_json::json!({ "at_us": p.at_us, "in_flight": p.outcome, "report": report }));
            }
            Ok((report, _, _)) => {
                writeln!(out, "{head}:")?;
                write!(out, "{}", measure::table(&report))?;
            }
            Err(e) if e.downcast_ref::<InputError>().is_some() => {
                let why = format!("{e:#}");
                if outputs.json {
                    mosaics.push(serde_json::json!({ "at_us": p.at_us, "in_flight": p.outcome, "refused": why }));
                } else {
                    writeln!(out, "{head}: mosaic refused: {why}")?;
                }
            }
            Err(e) => return Err(e),
        }
    }
    if outputs.json {
        let recording = ds.root.display().to_string();
        writeln!(out, "{}", serde_json::json!({ "recording": recording, "hovers": json, "patterns": mosaics }))?;
    }
    Ok(())
}

fn frame_list(h: &Dataset) -> String {
    h.frames.iter().map(|f| format!("{:06}", f.index)).collect::<Vec<_>>().join(", ")
}

/// What `talus history` prints on stdout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum HistoryFormat {
    /// The table for people.
    #[default]
    Table,
    /// One JSON object: the history.
    Json,
    /// Every measurement as CSV, for a spreadsheet.
    Csv,
    /// Every measurement as a GeoJSON FeatureCollection, for GIS.
    GeoJson,
}

/// A site's history from its log: the table (JSON, CSV or GeoJSON) and, when asked, the plot.
pub fn history(path: &Path, format: HistoryFormat, plot: Option<&Path>, out: &mut dyn Write) -> Result<()> {
    let c = site::read_store(path)?;
    if c.records.is_empty() && c.corrupt == 0 && !c.torn {
        return Err(InputError(format!("{}: no site log here (or it is empty)", site::store_shown(path))).into());
    }
    let h = site::history::build(&c.records, c.corrupt, c.torn);
    match format {
        HistoryFormat::Table => {
            write!(out, "{}", site::history::table(&site::store_shown(path), &h))?;
            if let Some(o) = site::origin(&c.records) {
                writeln!(out, "origin: {}", site::geo::describe(o))?;
            }
        }
        HistoryFormat::Json => writeln!(out, "{}", serde_json::to_string(&h)?)?,
        HistoryFormat::Csv => write!(out, "{}", site::export::csv(&c.records))?,
        HistoryFormat::GeoJson => {
            let name = site::store_name(path).unwrap_or_default();
            writeln!(out, "{}", serde_json::to_string(&site::export::geojson(&name, &c.records))?)?;
        }
    }
    if let Some(p) = plot {
        site::plot::write(p, &h)?;
        if format == HistoryFormat::Table {
            writeln!(out, "plot: {}", p.display())?;
        }
    }
    Ok(())
}

/// `talus site origin`: checks the origin and appends it to the site log or store.
pub fn site_origin(site_path: &Path, o: site::Origin, out: &mut dyn Write) -> Result<()> {
    site::geo::check(&o).map_err(|e| InputError(format!("talus site origin: {e}")))?;
    let c = site::read_store(site_path)?;
    if c.records.is_empty() {
        return Err(InputError(format!("{}: no site log here (or it is empty)", site::store_shown(site_path))).into());
    }
    let said = format!("site {}: origin {}", site::store_shown(site_path), site::geo::describe(&o));
    site::append_records(site_path, &[site::Record::Origin(o)])?;
    writeln!(out, "{said}")?;
    Ok(())
}

/// `talus site flush SPOOL STORE`: files the hovers a flight kept on board; what fails stays.
pub fn site_flush(spool: &Path, store: &Path, out: &mut dyn Write) -> Result<()> {
    let n = site::spool::read(spool)?.len();
    if n == 0 {
        return Err(InputError(format!("{}: no spooled hovers here", spool.display())).into());
    }
    let f = site::spool::flush(spool, store)?;
    writeln!(out, "flushed {}: {} of {n} hover(s) filed in {}", spool.display(), f.filed, site::store_shown(store))?;
    match f.error {
        Some(e) => Err(anyhow::anyhow!("{} hover(s) still kept in {}: {e}", f.kept, spool.display())),
        None => Ok(()),
    }
}

/// `talus site sync LOG URL`: uploads a companion's JSONL log to the PostgreSQL store. Idempotent: a
/// record already stored is not stored again; a torn last line is left out (it was never written
/// whole) and corrupt lines are skipped, both said.
pub fn site_sync(log: &Path, to: &str, out: &mut dyn Write) -> Result<()> {
    let store = site::pg::PgSite::parse(to)?;
    let c = site::log::read(log)?;
    if c.records.is_empty() {
        return Err(InputError(format!("{}: no site log here (or it is empty)", log.display())).into());
    }
    let new = store.sync(&c.records)?;
    // Then the surveys' pictures beside the log (each stored once, like the records).
    let keys = site::pictures::keys(log)?;
    for k in &keys {
        if let Some(png) = site::pictures::get(log, k)? {
            store.put_picture(k, &png)?;
        }
    }
    writeln!(
        out,
        "synced {}: {new} new record(s) of {} and {} picture(s) into {}{}{}",
        log.display(),
        c.records.len(),
        keys.len(),
        store.shown(),
        if c.corrupt > 0 { format!("; {} corrupt line(s) skipped", c.corrupt) } else { String::new() },
        if c.torn { "; a torn last line left out" } else { "" },
    )?;
    Ok(())
}
