//! The accuracy harness: synthesized datasets measured against their exact volumes, with the seed
//! paper's method beside (the table of `cargo xtask accuracy`, and `talus demo --test-bed`).

use crate::{seed, synth};
use anyhow::{Context, Result};
use std::io::Write;
use std::path::Path;
use talus_data::Dataset;
use talus_measure::{measure, report};

#[derive(serde::Deserialize)]
struct TruthHeap {
    pub id: u16,
    volume_m3: f64,
    /// `heap`, `pit` or `object`.
    #[serde(default = "heap_kind")]
    kind: String,
}

fn heap_kind() -> String {
    "heap".into()
}
#[derive(serde::Deserialize)]
struct Truth {
    heaps: Vec<TruthHeap>,
}

fn truth(dir: &Path) -> Result<Truth> {
    let p = dir.join("truth.json");
    serde_json::from_str(&std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?)
        .with_context(|| format!("parsing {}", p.display()))
}

/// One heap of a synthesized dataset: exact, measured, 1-sigma and the seed method's volume, m^3.
pub struct Row {
    id: u16,
    pub truth: f64,
    pub measured: f64,
    pub sigma: f64,
    pub seed: f64,
}

/// A synthesized dataset measured against its truth.
pub struct Evaluation {
    pub rows: Vec<Row>,
    pub report: measure::Report,
    pub dataset: Dataset,
    pub mask: Vec<u16>,
    /// Heaps or pits reported that match no true one, and objects reported as heaps.
    pub phantoms: usize,
    /// True objects (containers) not reported as objects.
    pub objects_missed: usize,
}

pub fn evaluate(dir: &Path, opts: &measure::Options, camera_height_m: f64) -> Result<Evaluation> {
    let ds = Dataset::open(dir)?;
    let t = truth(dir)?;
    let (r, _, mask) = measure::measure(&ds, opts, |_, _| {})?;
    let m = ds.camera.intrinsic_matrix;
    // With the renderer's masks, ids are the truth's; a detector numbers its own, so each true heap
    // takes the unclaimed measurement of its kind nearest in volume.
    let by_id = r.segmentation == "mask";
    let mut claimed = vec![false; r.heaps.len()];
    let mut matched = Vec::new();
    for th in t.heaps.iter().filter(|th| th.kind != "object") {
        let i = if by_id {
            r.heaps.iter().position(|h| h.id == th.id)
        } else {
            r.heaps
                .iter()
                .enumerate()
                .filter(|(i, h)| !claimed[*i] && h.kind == th.kind)
                .min_by(|a, b| (a.1.volume_m3 - th.volume_m3).abs().total_cmp(&(b.1.volume_m3 - th.volume_m3).abs()))
                .map(|(i, _)| i)
        };
        if let Some(i) = i {
            claimed[i] = true;
        }
        matched.push((th, i.map(|i| &r.heaps[i])));
    }
    let objects_true = t.heaps.iter().filter(|th| th.kind == "object").count();
    let objects_found = r.heaps.iter().filter(|h| h.kind == "object").count();
    let phantoms = r.heaps.iter().zip(&claimed).filter(|(h, c)| !**c && h.kind != "object").count()
        + objects_found.saturating_sub(objects_true);
    let objects_missed = objects_true.saturating_sub(objects_found);
    let rows = matched
        .into_iter()
        .map(|(th, got)| {
            let seed_id = got.map_or(th.id, |h| h.id);
            Row {
                id: th.id,
                truth: th.volume_m3,
                measured: got.map_or(0.0, |h| h.volume_m3),
                sigma: got.map_or(0.0, |h| h.sigma_m3),
                seed: seed::volume_m3(
                    &ds.frames[0].depth,
                    ds.camera.depth_scale,
                    &mask,
                    seed_id,
                    m[0],
                    m[4],
                    camera_height_m,
                ),
            }
        })
        .collect();
    Ok(Evaluation { rows, report: r, dataset: ds, mask, phantoms, objects_missed })
}

/// `talus demo --test-bed`: the seed paper's test bed synthesized under `dir`, measured, each heap
/// against its exact volume and the seed method; report pictures beside the datasets.
pub fn test_bed(dir: &Path, out: &mut dyn Write) -> Result<()> {
    writeln!(
        out,
        "Test bed: mason sand cones at their 34 deg repose, ZED Mini 1280x720 from 1.0 m, 3 hover frames each"
    )?;
    writeln!(out, "datasets and pictures: {}", dir.display())?;
    writeln!(
        out,
        "{:>8} {:>10} {:>11} {:>9} {:>9} {:>10} {:>9}",
        "heap", "truth L", "measured L", "error %", "sigma L", "seed L", "seed err"
    )?;
    let (mut sum, mut worst, mut inside, mut n) = (0.0, 0.0f64, 0, 0);
    let opts = measure::Options { material: Some("sand".into()), ..Default::default() };
    for litres in [4, 5, 10, 15, 20, 25] {
        let name = format!("test-bed-{litres}l");
        let dir = dir.join(&name);
        let p = synth::preset(&name, 1)?;
        synth::write(&p, 1, &dir, true)?;
        let ev = evaluate(&dir, &opts, p.scene.camera_height_m)?;
        let ds = &ev.dataset;
        report::write(
            &dir.join("report.png"),
            &ds.intrinsics,
            &ds.frames[0].depth,
            ds.camera.depth_scale as f32,
            &ev.mask,
            &ev.report,
        )?;
        for Row { truth: t, measured: v, sigma: s, seed: sv, .. } in ev.rows {
            let e = (v - t) / t;
            writeln!(
                out,
                "{:>6} L {:>10.3} {:>11.3} {:>+9.3} {:>9.3} {:>10.3} {:>+8.2}%",
                litres,
                t * 1e3,
                v * 1e3,
                100.0 * e,
                s * 1e3,
                sv * 1e3,
                100.0 * (sv - t) / t
            )?;
            sum += e.abs();
            worst = worst.max(e.abs());
            inside += usize::from((v - t).abs() <= 2.0 * s);
            n += 1;
        }
    }
    writeln!(
        out,
        "mean |error| {:.3} %, max {:.3} % (seed paper: 4.49 % mean, 9.8 % max); truth within 2 sigma: {inside}/{n}",
        100.0 * sum / n as f64,
        100.0 * worst
    )?;
    writeln!(out, "report picture: {}", dir.join("test-bed-25l").join("report.png").display())?;
    Ok(())
}

/// One preset's line of the summary: mean and worst |relative error|, the seed method's mean, heaps.
struct PresetSummary {
    name: &'static str,
    mean: f64,
    worst: f64,
    seed_mean: f64,
    n: usize,
    /// Field presets: phantoms and containers not reported as objects.
    phantoms: usize,
    objects_missed: usize,
}

/// Field presets whose targets are open work (issue 14: a base under piles on swelling ground, and
/// touching piles at 15 m): their rows are printed and marked `open`, not held.
const FIELD_OPEN: [&str; 2] = ["field-three-15m", "field-swell-720p"];

/// The accuracy table over every preset (`cargo xtask accuracy`), synthesized under `dir`; fails when
/// a target is missed.
pub fn table(seeds: u64, dir: &Path, out: &mut dyn Write) -> Result<()> {
    writeln!(
        out,
        "{:<19} {:>4} {:>3} {:>13} {:>13} {:>9} {:>9} {:>10}",
        "preset", "seed", "id", "truth m3", "measured m3", "error %", "sigma %", "seed err %"
    )?;
    // Per heap: truth within 2 sigma.
    let mut inside_2sigma: Vec<bool> = Vec::new();
    // The field's: held to the same share, counted apart (its sigma carries the base's).
    let mut field_2sigma: Vec<bool> = Vec::new();
    let mut per_preset: Vec<PresetSummary> = Vec::new();
    for name in synth::PRESETS {
        let (mut sum, mut worst, mut seed_sum, mut n) = (0.0, 0.0f64, 0.0, 0usize);
        let (mut phantoms, mut objects_missed) = (0, 0);
        // Field presets are measured as a user's yard would be: no masks, the detector finds the piles.
        let field = synth::FIELD_PRESETS.contains(&name);
        for s in 1..=seeds {
            let dir = dir.join(format!("{name}-{s}"));
            let p = synth::preset(name, s)?;
            synth::write(&p, s, &dir, !field)?;
            let ev = evaluate(&dir, &measure::Options::default(), p.scene.camera_height_m)?;
            phantoms += ev.phantoms;
            objects_missed += ev.objects_missed;
            for Row { id, truth: t, measured: v, sigma: sg, seed: sv } in ev.rows {
                let e = (v - t) / t;
                writeln!(
                    out,
                    "{name:<19} {s:>4} {id:>3} {t:>13.6} {v:>13.6} {:>+9.3} {:>9.3} {:>+10.2}",
                    100.0 * e,
                    100.0 * sg / t,
                    100.0 * (sv - t) / t
                )?;
                sum += e.abs();
                worst = worst.max(e.abs());
                seed_sum += ((sv - t) / t).abs();
                n += 1;
                if field {
                    field_2sigma.push((v - t).abs() <= 2.0 * sg);
                } else {
                    inside_2sigma.push((v - t).abs() <= 2.0 * sg);
                }
            }
        }
        per_preset.push(PresetSummary {
            name,
            mean: sum / n as f64,
            worst,
            seed_mean: seed_sum / n as f64,
            n,
            phantoms,
            objects_missed,
        });
    }
    writeln!(
        out,
        "\n{:<19} {:>4} {:>12} {:>11} {:>16} {:>8}",
        "preset", "n", "mean |err| %", "max |err| %", "seed mean |err| %", "target"
    )?;
    let mut ok = true;
    for PresetSummary { name, mean, worst, seed_mean, n, phantoms, objects_missed } in &per_preset {
        let field = synth::FIELD_PRESETS.contains(name);
        // Field: every pile found (a missed one is a -100 % row), mean <= 1 %, max <= 2 %, no phantom,
        // every container an object.
        let (target_mean, target_max) = if name.starts_with("test-bed") {
            (0.002, 0.006)
        } else if field {
            (0.01, 0.02)
        } else {
            (0.007, f64::INFINITY)
        };
        let pass = *mean <= target_mean && *worst <= target_max && *phantoms == 0 && *objects_missed == 0;
        let open = !pass && FIELD_OPEN.contains(name);
        ok &= pass || open;
        let extra =
            if field { format!("  phantoms {phantoms}, containers missed {objects_missed}") } else { String::new() };
        writeln!(
            out,
            "{name:<19} {n:>4} {:>12.3} {:>11.3} {:>16.2} {:>8}{extra}",
            100.0 * mean,
            100.0 * worst,
            100.0 * seed_mean,
            if pass {
                "met"
            } else if open {
                "open"
            } else {
                "MISSED"
            }
        )?;
    }
    let bed = || per_preset.iter().filter(|p| p.name.starts_with("test-bed"));
    let bed_sum: f64 = bed().map(|p| p.mean * p.n as f64).sum();
    let bed_n: usize = bed().map(|p| p.n).sum();
    let bed_max = bed().map(|p| p.worst).fold(0.0, f64::max);
    let inside = inside_2sigma.iter().filter(|&&x| x).count();
    let share = inside as f64 / inside_2sigma.len() as f64;
    writeln!(
        out,
        "\ntest bed: mean |error| {:.3} % (target <= 0.1), max {:.3} % (target < 0.6); truth within 2 sigma: {inside}/{} = {:.0} % (target >= 90 %)",
        100.0 * bed_sum / bed_n as f64,
        100.0 * bed_max,
        inside_2sigma.len(),
        100.0 * share
    )?;
    ok &= share >= 0.9 && bed_sum / bed_n as f64 <= 0.001;
    let field_inside = field_2sigma.iter().filter(|&&x| x).count();
    let field_share = field_inside as f64 / field_2sigma.len().max(1) as f64;
    writeln!(
        out,
        "field presets: truth within 2 sigma {field_inside}/{} = {:.0} % (target >= 90 %)",
        field_2sigma.len(),
        100.0 * field_share
    )?;
    ok &= field_share >= 0.9;
    if !ok {
        anyhow::bail!("accuracy targets missed");
    }
    Ok(())
}
