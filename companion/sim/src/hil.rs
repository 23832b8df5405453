//! `talus hil --rig hil/rigs/<name>.toml`: checks a bench rig (a real FC with props off, or the
//! simulated FC on a serial pty) through the same code that flies: the link, the FC's heartbeat and
//! identity, the parameters a companion setup depends on, the message rates we ask for, signing, and
//! a dry run of guidance (setpoints computed, gated and logged; sent only with `--send-setpoints`).
//! Then the SITL scenarios the rig can fly (the rest are skipped, each with its reason in the rig
//! file), with the camera simulated from the FC's own telemetry.

use crate::camera::sitl_camera;
use crate::camera::{PoseSource, SimSource};
use crate::scenario::{self, SCENARIOS};
use anyhow::{Context, Result};
use mavlink::dialects::common::{MavMessage, PARAM_REQUEST_READ_DATA};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};
use talus_data::Micros;
use talus_fly::clock::{Clock, WallClock};
use talus_fly::codec::{Decoder, Encoder, Signing};
use talus_fly::companion::{Companion, Event};
use talus_fly::link::{Link, LinkSpec};
use talus_fly::params::Params;
use talus_fly::run::{self, FlyOptions, Frames, StopAfter};
use talus_fly::runner::Port;
use talus_fly::vehicle::Autopilot;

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
    /// The scenarios this rig may fly (they send real setpoints); none unless listed.
    #[serde(default)]
    fly: Vec<String>,
}

fn default_bench_s() -> f64 {
    8.0
}

/// A checked rig file.
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    pub name: String,
    pub link: LinkSpec,
    pub autopilot: Autopilot,
    pub system_id: Option<u8>,
    pub signing_key: Option<std::path::PathBuf>,
    pub bench_s: f64,
    /// The scenarios the rig may fly (an allow-list; run only with `--fly`).
    pub fly: Vec<String>,
}

impl Rig {
    /// Parses and checks a rig file; `base` resolves a relative key path.
    pub fn parse(text: &str, base: &Path) -> Result<Rig, String> {
        if text.lines().any(|l| l.trim_start().starts_with("[[skip]]")) {
            return Err(
                "skip lists are gone: list the scenarios this rig may fly in fly = [...] (none by default)".into()
            );
        }
        let f: RigFile = toml::from_str(text).map_err(|e| format!("not a rig file: {e}"))?;
        let link = LinkSpec::parse(&f.link)?;
        let autopilot =
            Autopilot::parse(&f.autopilot).ok_or_else(|| format!("autopilot {:?}: ardupilot or px4", f.autopilot))?;
        if !(f.bench_s.is_finite() && (2.0..=600.0).contains(&f.bench_s)) {
            return Err(format!("bench_s = {}: between 2 and 600 seconds", f.bench_s));
        }
        for s in &f.fly {
            if !SCENARIOS.contains(&s.as_str()) {
                return Err(format!("fly: no scenario {s:?} (have {})", SCENARIOS.join(", ")));
            }
        }
        let mut seen = std::collections::BTreeSet::new();
        if let Some(d) = f.fly.iter().find(|s| !seen.insert(s.as_str())) {
            return Err(format!("fly: {d} listed twice"));
        }
        Ok(Rig {
            name: f.name,
            link,
            autopilot,
            system_id: f.system_id,
            signing_key: f.signing_key.map(|k| base.join(k)),
            bench_s: f.bench_s,
            fly: f.fly,
        })
    }

    pub fn load(path: &Path) -> Result<Rig> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        Rig::parse(&text, path.parent().unwrap_or(Path::new(".")))
            .map_err(|e| talus_data::InputError::at(path, e).into())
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

fn wanted_params(kind: Autopilot) -> Vec<WantedParam> {
    match kind {
        Autopilot::ArduPilot | Autopilot::Other => vec![
            ("GUID_TIMEOUT", |v| v > 0.0 && v <= 3.0, "3 s: velocity commands must expire if we go quiet"),
            ("SERIAL2_PROTOCOL", |v| v == 2.0, "2 (MAVLink 2) on the companion's port"),
            ("EK3_SRC1_VELXY", |v| v == 5.0, "5: optical flow gives the velocity (GPS-free)"),
            ("RNGFND1_ORIENT", |v| v == 25.0, "25: the rangefinder looks down"),
        ],
        Autopilot::Px4 => vec![
            ("COM_OF_LOSS_T", |v| v > 0.0 && v <= 1.0, "1 s: OFFBOARD must fail safe quickly"),
            ("COM_OBL_RC_ACT", |v| v == 5.0 || v == 0.0, "5 (hold) or 0 (position) on offboard loss"),
        ],
    }
}

/// The names ArduPilot gives the companion port's stream rates: `SR2_*` up to 4.6, `MAV3_*` from 4.7
/// (MAV1 is SERIAL0), with the parameter file that loads cleanly on each.
const STREAM_RATE_NAMES: [(&str, &str); 2] = [
    ("SR2_EXTRA1", "hil/params/ardupilot-4.4-4.6-talus.params"),
    ("MAV3_EXTRA1", "hil/params/ardupilot-4.7-talus.params"),
];

fn key_of(rig: &Rig) -> Result<Option<Signing>> {
    let Some(p) = &rig.signing_key else { return Ok(None) };
    Ok(Some(Signing::load(p, 0, false)?))
}

/// The rig's link as the bench sees it: everything passes through to the companion, and the FC's
/// frames are counted (rates, signing, parameter answers) on the way; once the FC is known, the
/// parameters the setup depends on are asked for, as a ground station would.
struct Tap {
    link: Link,
    decoder: Decoder,
    gcs: Encoder,
    wanted: Vec<&'static str>,
    asked: bool,
    count_from_us: Option<u64>,
    count_wall: Option<Instant>,
    counts: BTreeMap<&'static str, u32>,
    params: BTreeMap<String, f32>,
    fc_frames: u64,
    fc_frames_signed: u64,
    system_id: Option<u8>,
    /// What we put on the wire, decoded: the setpoints that actually went out.
    sent_decoder: Decoder,
    setpoints_sent: usize,
}

impl Port for Tap {
    fn recv(&mut self, now: Micros) -> Vec<u8> {
        let now_us = now.0;
        let bytes = self.link.recv();
        for f in self.decoder.push(&bytes) {
            if Some(f.system_id) != self.system_id {
                continue;
            }
            self.fc_frames += 1;
            self.fc_frames_signed += u64::from(f.signed);
            if self.count_from_us.is_some_and(|c| now_us >= c) {
                // Rates are counted against the wall clock: under load the tick loop may lag it.
                self.count_wall.get_or_insert_with(Instant::now);
                let name = match f.msg {
                    MavMessage::ATTITUDE(_) => "ATTITUDE",
                    MavMessage::LOCAL_POSITION_NED(_) => "LOCAL_POSITION_NED",
                    MavMessage::DISTANCE_SENSOR(_) => "DISTANCE_SENSOR",
                    _ => "",
                };
                *self.counts.entry(name).or_default() += 1;
            }
            if let MavMessage::PARAM_VALUE(p) = &f.msg {
                let name: String = p.param_id.iter().take_while(|&&b| b != 0).map(|&b| b as char).collect();
                self.params.insert(name, p.param_value);
            }
        }
        bytes
    }
    fn send(&mut self, _now: Micros, frame: &[u8]) {
        let setpoints = self
            .sent_decoder
            .push(frame)
            .iter()
            .filter(|f| matches!(f.msg, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)))
            .count();
        self.setpoints_sent += setpoints;
        self.link.send(frame);
    }
    fn take_log(&mut self) -> Vec<String> {
        self.link.take_log()
    }
    fn after_tick(&mut self, now: Micros, comp: &Companion, _events: &[Event]) {
        let now_us = now.0;
        self.system_id = comp.vehicle.system_id;
        // Start counting rates once the companion's requests had time to be acknowledged.
        if self.count_from_us.is_none() && comp.vehicle.system_id.is_some() {
            self.count_from_us = Some(now_us + 2_000_000);
        }
        if !self.asked
            && let Some(sys) = comp.vehicle.system_id
        {
            self.asked = true;
            for name in &self.wanted {
                let m = MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                    param_index: -1,
                    target_system: sys,
                    target_component: comp.vehicle.component_id,
                    param_id: (*name).into(),
                });
                self.link.send(&self.gcs.encode(&m, now_us));
            }
        }
    }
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
    let wanted = wanted_params(rig.autopilot);
    let mut tap = Tap {
        link,
        decoder: Decoder::new(signing.clone()),
        gcs: Encoder::new(255, 190, signing.clone()),
        wanted: wanted.iter().map(|w| w.0).chain(STREAM_RATE_NAMES.map(|s| s.0)).collect(),
        asked: false,
        count_from_us: None,
        count_wall: None,
        counts: BTreeMap::new(),
        params: BTreeMap::new(),
        fc_frames: 0,
        fc_frames_signed: 0,
        system_id: None,
        sent_decoder: Decoder::new(None),
        setpoints_sent: 0,
    };
    let scene = scenario::scenario("single", rig.autopilot).context("scenario")?.scene;
    let source = SimSource::new(scene, sitl_camera(), PoseSource::Telemetry);
    let clock: Arc<dyn Clock> = Arc::new(WallClock::starting_at(0, 1.0));
    let mut opts = FlyOptions::new(rig.link.to_string(), Frames::Camera(Box::new(source)), clock);
    // The survey is switched on for the dry run only: guidance then computes what it would send.
    opts.params.set("TAL_SURVEY_EN", 1.0).map_err(anyhow::Error::msg)?;
    opts.signing = signing.clone();
    opts.material = Some("gravel".into());
    opts.dry_run = !send_setpoints;
    opts.duration_us = Some((rig.bench_s * 1e6) as u64);
    let flown = run::fly(opts, &mut tap)?;
    for l in &flown.log {
        log(l);
    }
    let v = &flown.vehicle;
    checks.push(check(
        "heartbeat",
        v.system_id.is_some() && v.autopilot == Some(rig.autopilot),
        match (v.system_id, v.autopilot) {
            (Some(s), Some(a)) => format!("system {s}, {}, mode {}, armed {}", a.name(), v.mode(), v.armed),
            _ => "no autopilot heartbeat".into(),
        },
    ));
    if let (Some(want), Some(got)) = (rig.system_id, v.system_id) {
        checks.push(check("system id", want == got, format!("rig says {want}, FC is {got}")));
    }
    let span_s = tap.count_wall.map_or(0.0, |w| w.elapsed().as_secs_f64()).max(1e-3);
    for (name, hz) in [("ATTITUDE", 20.0), ("LOCAL_POSITION_NED", 10.0), ("DISTANCE_SENSOR", 10.0)] {
        let rate = f64::from(tap.counts.get(name).copied().unwrap_or(0)) / span_s;
        checks.push(check(
            &format!("rate {name}"),
            (rate - hz).abs() <= 0.3 * hz,
            format!("{rate:.1} Hz (asked {hz} Hz)"),
        ));
    }
    for (name, ok, advice) in wanted {
        let got = tap.params.get(name).copied();
        checks.push(check(
            &format!("param {name}"),
            got.is_some_and(ok),
            got.map_or_else(
                || "the FC has no such parameter (another firmware? see hil/README.md)".to_string(),
                |v| format!("{v} (want {advice})"),
            ),
        ));
    }
    if rig.autopilot == Autopilot::ArduPilot {
        // Which naming the firmware uses tells which parameter file loads on it.
        let found: Vec<_> = STREAM_RATE_NAMES.iter().filter(|(n, _)| tap.params.contains_key(*n)).collect();
        checks.push(check(
            "stream-rate names",
            found.len() == 1,
            match found.as_slice() {
                [(n, file)] => format!("{} (load {file})", n.split('_').next().unwrap_or(n)),
                [] => "neither SR2_* nor MAV3_* answered: is SERIAL2 the companion's MAVLink port?".into(),
                _ => "both SR2_* and MAV3_*: an odd firmware".into(),
            },
        ));
    }
    if signing.is_some() {
        let s = tap.decoder.stats;
        let (frames, signed) = (tap.fc_frames, tap.fc_frames_signed);
        checks.push(check(
            "signing",
            frames > 0 && signed == frames && s.bad_signature == 0,
            format!("{signed}/{frames} FC frames signed with our key, {} bad signatures", s.bad_signature),
        ));
    }
    // Counted off the wire, not from a flag: a dry run must put no setpoint on the link.
    let sent = tap.setpoints_sent;
    checks.push(check(
        "guidance dry run",
        flown.setpoints > 0 && (if send_setpoints { sent > 0 } else { sent == 0 }),
        format!(
            "{} setpoints computed, {sent} sent{}",
            flown.setpoints,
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
    let mut source = SimSource::new(s.scene.clone(), sitl_camera(), PoseSource::Telemetry);
    source.growth_m3_per_h = s.growth_m3_per_h;
    let clock: Arc<dyn Clock> = Arc::new(WallClock::starting_at(0, 1.0));
    let mut opts = FlyOptions::new(rig.link.to_string(), Frames::Camera(Box::new(source)), clock);
    opts.signing = key_of(rig)?;
    opts.material = Some("gravel".into());
    opts.params = params;
    opts.system_id = rig.system_id.unwrap_or(1);
    opts.duration_us = Some((s.max_time_s * 1e6) as u64);
    opts.stop_after_reports = Some(StopAfter { reports: n, linger_s: 1.0 });
    let mut link = talus_fly::fc_link::FcLink::new(Link::open(rig.link.clone()), opts.signing.clone());
    let summary = run::fly(opts, &mut link)?;
    let mut ok = summary.reports.len() == n;
    let mut detail = Vec::new();
    for h in &s.scene.heaps {
        if s.skip.contains(&h.id) {
            continue;
        }
        let ned = crate::camera::world_to_ned([h.centre_m[0], h.centre_m[1], 0.0]);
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

/// `talus hil --rig`: the bench checks and the guidance dry run, then, only with `fly` (the command
/// line's `--fly`) and only the scenarios the rig file allows, the scenarios, each line written to
/// `out`; fails naming what failed.
pub fn run_rig(rig: &Rig, send_setpoints: bool, fly: bool, out: &mut dyn std::io::Write) -> Result<()> {
    writeln!(out, "rig {} on {} ({})", rig.name, rig.link, rig.autopilot.key())?;
    let mut lines = Vec::new();
    let checks = bench(rig, send_setpoints, |l| lines.push(format!("    {l}")))?;
    for l in lines {
        writeln!(out, "{l}")?;
    }
    let mut failed = Vec::new();
    for c in &checks {
        writeln!(out, "  {:<24} {:<4} {}", c.name, if c.ok { "ok" } else { "FAIL" }, c.detail)?;
        if !c.ok {
            failed.push(c.name.clone());
        }
    }
    match (fly, rig.fly.is_empty()) {
        (false, false) => writeln!(out, "  scenarios {} send real setpoints: run them with --fly", rig.fly.join(", "))?,
        (true, true) => writeln!(out, "  the rig file allows no scenario (fly = [...]): bench checks only")?,
        _ => {}
    }
    if fly && failed.is_empty() {
        for name in &rig.fly {
            let (ok, detail) = fly_scenario(rig, name)?;
            writeln!(out, "  scenario {name:<12} {:<4} {detail}", if ok { "ok" } else { "FAIL" })?;
            if !ok {
                failed.push(format!("scenario {name}"));
            }
        }
    }
    if !failed.is_empty() {
        anyhow::bail!("rig {}: {} failed", rig.name, failed.join(", "));
    }
    writeln!(out, "rig {}: all checks passed", rig.name)?;
    Ok(())
}
