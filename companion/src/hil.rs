//! `talus hil --rig hil/rigs/<name>.toml`: checks a bench rig (a real FC with props off, or the
//! simulated FC on a serial pty) through the same code that flies: the link, the FC's heartbeat and
//! identity, the parameters a companion setup depends on, the message rates we ask for, signing, and
//! a dry run of guidance (setpoints computed, gated and logged; sent only with `--send-setpoints`).
//! Then the SITL scenarios the rig can fly (the rest are skipped, each with its reason in the rig
//! file), with the camera simulated from the FC's own telemetry.

use crate::fly::codec::{Decoder, Encoder, Signing};
use crate::fly::companion::Event;
use crate::fly::link::{Link, LinkSpec};
use crate::fly::params::Params;
use crate::fly::run::{self, Clock, FlyOptions, PoseSource, Source};
use crate::sim::fc::Kind;
use crate::sim::scenario::{self, SCENARIOS, sitl_camera};
use anyhow::{Context, Result};
use mavlink::dialects::common::{MavMessage, PARAM_REQUEST_READ_DATA};
use serde::Deserialize;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

/// A scenario the rig cannot fly, and why.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Skip {
    pub scenario: String,
    pub reason: String,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
struct RigFile {
    name: String,
    link: String,
    autopilot: String,
    #[serde(default)]
    system_id: Option<u8>,
    #[serde(default)]
    signing_key: Option<String>,
    #[serde(default = "default_bench_s")]
    bench_s: f64,
    #[serde(default)]
    skip: Vec<Skip>,
}

fn default_bench_s() -> f64 {
    8.0
}

/// A checked rig file.
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    pub name: String,
    pub link: LinkSpec,
    pub autopilot: Kind,
    pub system_id: Option<u8>,
    pub signing_key: Option<std::path::PathBuf>,
    pub bench_s: f64,
    pub skip: Vec<Skip>,
}

impl Rig {
    /// Parses and checks a rig file; `base` resolves a relative key path.
    pub fn parse(text: &str, base: &Path) -> Result<Rig, String> {
        let f: RigFile = toml::from_str(text).map_err(|e| format!("not a rig file: {e}"))?;
        let link = LinkSpec::parse(&f.link)?;
        let autopilot =
            Kind::parse(&f.autopilot).ok_or_else(|| format!("autopilot {:?}: ardupilot or px4", f.autopilot))?;
        if !(f.bench_s.is_finite() && (2.0..=600.0).contains(&f.bench_s)) {
            return Err(format!("bench_s = {}: between 2 and 600 seconds", f.bench_s));
        }
        for s in &f.skip {
            if !SCENARIOS.contains(&s.scenario.as_str()) {
                return Err(format!("skip: no scenario {:?} (have {})", s.scenario, SCENARIOS.join(", ")));
            }
            if s.reason.trim().len() < 8 {
                return Err(format!("skip {}: give a reason (a sentence, not {:?})", s.scenario, s.reason));
            }
        }
        let mut seen = std::collections::BTreeSet::new();
        if let Some(d) = f.skip.iter().find(|s| !seen.insert(s.scenario.clone())) {
            return Err(format!("skip: {} listed twice", d.scenario));
        }
        Ok(Rig {
            name: f.name,
            link,
            autopilot,
            system_id: f.system_id,
            signing_key: f.signing_key.map(|k| base.join(k)),
            bench_s: f.bench_s,
            skip: f.skip,
        })
    }

    pub fn load(path: &Path) -> Result<Rig> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        Rig::parse(&text, path.parent().unwrap_or(Path::new(".")))
            .map_err(|e| crate::dataset::InputError(format!("{}: {e}", path.display())).into())
    }
}

/// One bench check.
#[derive(Debug, Clone, PartialEq)]
pub struct Check {
    pub name: String,
    pub ok: bool,
    pub detail: String,
}

fn check(name: &str, ok: bool, detail: impl Into<String>) -> Check {
    Check { name: name.into(), ok, detail: detail.into() }
}

/// An FC parameter the companion setup depends on: name, acceptable value, advice.
type WantedParam = (&'static str, fn(f32) -> bool, &'static str);

fn wanted_params(kind: Kind) -> Vec<WantedParam> {
    match kind {
        Kind::ArduPilot => vec![
            ("GUID_TIMEOUT", |v| v > 0.0 && v <= 3.0, "3 s: velocity commands must expire if we go quiet"),
            ("SERIAL2_PROTOCOL", |v| v == 2.0, "2 (MAVLink 2) on the companion's port"),
        ],
        Kind::Px4 => vec![
            ("COM_OF_LOSS_T", |v| v > 0.0 && v <= 1.0, "1 s: OFFBOARD must fail safe quickly"),
            ("COM_OBL_RC_ACT", |v| v == 5.0 || v == 0.0, "5 (hold) or 0 (position) on offboard loss"),
        ],
    }
}

fn key_of(rig: &Rig) -> Result<Option<Signing>> {
    let Some(p) = &rig.signing_key else { return Ok(None) };
    let bytes = std::fs::read(p).with_context(|| format!("signing key {}", p.display()))?;
    let key = Signing::key_from_file_bytes(&bytes).map_err(anyhow::Error::msg)?;
    Ok(Some(Signing { key, link_id: 0, accept_unsigned: false }))
}

/// The bench checks, in real time over the rig's link.
pub fn bench(rig: &Rig, send_setpoints: bool, mut log: impl FnMut(&str)) -> Result<Vec<Check>> {
    let signing = key_of(rig)?;
    let mut checks = Vec::new();
    let mut link = Link::open(rig.link.clone());
    let t0 = Instant::now();
    while !link.is_open() && t0.elapsed() < Duration::from_secs(3) {
        link.recv();
        std::thread::sleep(Duration::from_millis(50));
    }
    let link_log = link.take_log();
    checks.push(check("link", link.is_open(), format!("{} ({})", rig.link, link_log.join("; "))));
    if !link.is_open() {
        return Ok(checks);
    }
    let cam = sitl_camera();
    let mut comp = scenario::sitl_companion(&cam, Params::default())?;
    comp.cfg.signing = signing.clone();
    let mut comp = crate::fly::companion::Companion::new(comp.cfg.clone(), comp.params.clone());
    comp.dry_run = !send_setpoints;
    // The survey is switched on for the dry run only: guidance then computes what it would send.
    let _ = comp.params.set("TAL_SURVEY_EN", 1.0);
    let mut tap = Decoder::new(signing.clone());
    let mut gcs = Encoder::new(255, 190, signing.clone());
    let scene = scenario::scenario("single", rig.autopilot).context("scenario")?.scene;
    let clock = Clock { start: Instant::now(), t0_us: 0, speed: 1.0 };
    let (mut n_att, mut n_pos, mut n_rng, mut frames_signed, mut frames) = (0u32, 0u32, 0u32, 0u64, 0u64);
    let mut count_from: Option<u64> = None;
    // Rates are counted against the wall clock: under load the tick loop may lag it.
    let mut count_wall: Option<Instant> = None;
    let mut params: std::collections::BTreeMap<String, f32> = Default::default();
    let mut asked_params = false;
    let (mut wanted, mut sent) = (0usize, 0usize);
    let mut t = 0u64;
    let end = (rig.bench_s * 1e6) as u64;
    let mut next_frame = 0u64;
    while t < end {
        t += run::TICK_US;
        clock.sleep_until(t);
        let bytes = link.recv();
        let mut out = Vec::new();
        if !bytes.is_empty() {
            for f in tap.push(&bytes) {
                if Some(f.system_id) != comp.vehicle.system_id {
                    continue;
                }
                frames += 1;
                frames_signed += u64::from(f.signed);
                if count_from.is_some_and(|c| t >= c) {
                    count_wall.get_or_insert_with(Instant::now);
                    match f.msg {
                        MavMessage::ATTITUDE(_) => n_att += 1,
                        MavMessage::LOCAL_POSITION_NED(_) => n_pos += 1,
                        MavMessage::DISTANCE_SENSOR(_) => n_rng += 1,
                        _ => {}
                    }
                }
                if let MavMessage::PARAM_VALUE(p) = &f.msg {
                    let name: String = p.param_id.iter().take_while(|&&b| b != 0).map(|&b| b as char).collect();
                    params.insert(name, p.param_value);
                }
            }
            out.extend(comp.on_bytes(t, &bytes));
        }
        // Start counting rates once the companion's requests had time to be acknowledged.
        if count_from.is_none() && comp.vehicle.system_id.is_some() {
            count_from = Some(t + 2_000_000);
        }
        if !asked_params && let Some(sys) = comp.vehicle.system_id {
            asked_params = true;
            for (name, _, _) in wanted_params(rig.autopilot) {
                let m = MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                    param_index: -1,
                    target_system: sys,
                    target_component: comp.vehicle.component_id,
                    param_id: name.into(),
                });
                link.send(&gcs.encode(&m, t));
            }
        }
        if t >= next_frame {
            next_frame = t + 200_000;
            if let (Some(p), Some(a)) = (comp.vehicle.position, comp.vehicle.attitude) {
                let pos = [f64::from(p.value.ned_m[0]), f64::from(p.value.ned_m[1]), f64::from(p.value.ned_m[2])];
                let att = [f64::from(a.value[0]), f64::from(a.value[1]), f64::from(a.value[2])];
                let depth = cam.render(&scene, &crate::sim::camera::camera_pose(pos, att), t);
                out.extend(comp.on_depth(t, t, &depth));
            }
        }
        out.extend(comp.poll(t));
        for o in &out {
            link.send(o);
        }
        for ev in comp.take_events() {
            match ev {
                Event::Log(l) => log(&l),
                Event::Setpoint { .. } => {
                    wanted += 1;
                    sent += usize::from(send_setpoints);
                }
                Event::Report(_) => {}
            }
        }
    }
    let found = comp.vehicle.system_id.is_some();
    checks.push(check(
        "heartbeat",
        found
            && matches!(
                (comp.vehicle.autopilot, rig.autopilot),
                (Some(crate::fly::vehicle::Autopilot::ArduPilot), Kind::ArduPilot)
                    | (Some(crate::fly::vehicle::Autopilot::Px4), Kind::Px4)
            ),
        match (comp.vehicle.system_id, comp.vehicle.autopilot) {
            (Some(s), Some(a)) => {
                format!("system {s}, {}, mode {}, armed {}", a.name(), comp.vehicle.mode(), comp.vehicle.armed)
            }
            _ => "no autopilot heartbeat".into(),
        },
    ));
    if let (Some(want), Some(got)) = (rig.system_id, comp.vehicle.system_id) {
        checks.push(check("system id", want == got, format!("rig says {want}, FC is {got}")));
    }
    let span_s = count_wall.map_or(0.0, |w| w.elapsed().as_secs_f64()).max(1e-3);
    for (name, n, hz) in
        [("ATTITUDE", n_att, 20.0), ("LOCAL_POSITION_NED", n_pos, 10.0), ("DISTANCE_SENSOR", n_rng, 10.0)]
    {
        let rate = f64::from(n) / span_s;
        checks.push(check(
            &format!("rate {name}"),
            (rate - hz).abs() <= 0.3 * hz,
            format!("{rate:.1} Hz (asked {hz} Hz)"),
        ));
    }
    for (name, ok, advice) in wanted_params(rig.autopilot) {
        let got = params.get(name).copied();
        checks.push(check(
            &format!("param {name}"),
            got.is_some_and(ok),
            got.map_or_else(|| "not answered".to_string(), |v| format!("{v} (want {advice})")),
        ));
    }
    if signing.is_some() {
        let s = tap.stats;
        checks.push(check(
            "signing",
            frames > 0 && frames_signed == frames && s.bad_signature == 0,
            format!("{frames_signed}/{frames} FC frames signed with our key, {} bad signatures", s.bad_signature),
        ));
    }
    checks.push(check(
        "guidance dry run",
        wanted > 0 && (send_setpoints || sent == 0),
        format!(
            "{wanted} setpoints computed, {} sent{}",
            sent,
            if send_setpoints { " (--send-setpoints)" } else { "" }
        ),
    ));
    Ok(checks)
}

/// One scenario flown over the rig's link in real time (the FC end runs it: a simulated FC behind a
/// pty, or a bench FC in PX4's simulation-in-hardware with an operator). Returns (passed, detail).
pub fn fly_scenario(rig: &Rig, name: &str) -> Result<(bool, String)> {
    let s = scenario::scenario(name, rig.autopilot).context("scenario")?;
    let n = s.scene.heaps.len() - s.skip.len();
    // The harness is the operator here: it starts the survey (on a rig the FC end arms, takes off
    // and switches the mode: the simulated FC's script, or the person at the RC).
    let mut params = Params::default();
    params.set("TAL_SURVEY_EN", 1.0).map_err(anyhow::Error::msg)?;
    let summary = run::fly(FlyOptions {
        link: rig.link.clone(),
        site: None,
        source: Source::Sim {
            scene: Box::new(s.scene.clone()),
            camera: sitl_camera(),
            pose: PoseSource::Telemetry,
            growth_m3_per_h: s.growth_m3_per_h,
        },
        config_path: None,
        record: None,
        signing: key_of(rig)?,
        material: Some("gravel".into()),
        params,
        system_id: rig.system_id.unwrap_or(1),
        log_json: false,
        clock: Clock { start: Instant::now(), t0_us: 0, speed: 1.0 },
        duration_s: Some(s.max_time_s),
        stop: Arc::new(AtomicBool::new(false)),
        quiet: true,
        stop_after_reports: Some((n, 1.0)),
    })?;
    let mut ok = summary.reports.len() == n;
    let mut detail = Vec::new();
    for h in &s.scene.heaps {
        if s.skip.contains(&h.id) {
            continue;
        }
        let ned = crate::sim::camera::world_to_ned([h.centre_m[0], h.centre_m[1], 0.0]);
        let truth = h.shape.volume_m3();
        match summary.reports.iter().find(|r| r.ned_m.is_some_and(|p| (p[0] - ned[0]).hypot(p[1] - ned[1]) < 1.5)) {
            Some(r) => {
                let e = (r.volume_m3 - truth) / truth;
                ok &= e.abs() <= 0.02;
                detail.push(format!("heap {}: {:.3} m3 vs {truth:.3} ({:+.2} %)", h.id, r.volume_m3, 100.0 * e));
            }
            None => {
                ok = false;
                detail.push(format!("heap {}: not reported", h.id));
            }
        }
    }
    if !ok {
        // What the companion last said is the quickest way to see why.
        let tail = summary.log.len().saturating_sub(10);
        detail.push(format!("\n      last log lines:\n        {}", summary.log[tail..].join("\n        ")));
    }
    Ok((ok, detail.join(", ")))
}
