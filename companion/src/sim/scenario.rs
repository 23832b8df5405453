//! Closed-loop SITL missions in simulated time: the simulated FC, the simulated camera and the real
//! `Companion`, connected through simulated links, with a scripted operator. Each run checks what a
//! survey must do (every heap reported once, within 2 % of its true volume) and what it must never
//! do (a setpoint outside the allowed conditions, the vehicle beyond the distance bound).

use super::camera::{SimCamera, camera_pose, ned_to_world, world_to_ned};
use super::fc::{Kind, SimFc, SimFcConfig, Wind};
use super::net::{LinkModel, Pipe};
use crate::fly::companion::{Companion, CompanionConfig, Event};
use crate::fly::params::Params;
use crate::scene::{CameraSpec, Heap, NoiseSpec, Scene, Shape};
use mavlink::dialects::common::{MavCmd, MavMessage};
use talus_core::{MeasureConfig, StereoNoise};

/// One mission.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub name: &'static str,
    pub about: &'static str,
    pub kind: Kind,
    /// Heaps in the world frame (x north, y west); ground level at z = 0.
    pub scene: Scene,
    /// Where the vehicle starts, NED (on the ground).
    pub start_ned_m: [f64; 2],
    pub to_fc: LinkModel,
    pub to_companion: LinkModel,
    pub wind: Option<Wind>,
    /// Pilot takes over this long after the survey starts, and hands back this much later.
    pub takeover_s: Option<(f64, f64)>,
    /// Parameter overrides (name, value) set before the flight.
    pub params: Vec<(&'static str, f32)>,
    /// Heaps (by id) the survey must skip rather than measure (beyond the distance bound).
    pub skip: Vec<u16>,
    pub max_time_s: f64,
    pub seed: u64,
    /// The first heap grows at this rate (m^3/h) from the start, keeping its slope (a conveyor or a
    /// loader feeding it): the monitor's test.
    pub growth_m3_per_h: Option<f64>,
    /// Monitoring: keep the run going this long after the first report, s.
    pub monitor_s: f64,
}

impl Scenario {
    /// The scene at `now_us`: the first heap grown by its rate.
    pub fn scene_at(&self, now_us: u64) -> std::borrow::Cow<'_, Scene> {
        scene_grown(&self.scene, self.growth_m3_per_h, now_us)
    }

    /// The first heap's true volume at `now_us`.
    pub fn volume_at(&self, now_us: u64) -> f64 {
        self.scene_at(now_us).heaps.first().map_or(0.0, |h| h.shape.volume_m3())
    }
}

/// `scene` at `now_us` with its first heap grown by `q` m^3/h since [`EPOCH_US`].
pub fn scene_grown(scene: &Scene, q: Option<f64>, now_us: u64) -> std::borrow::Cow<'_, Scene> {
    let Some(q) = q else { return std::borrow::Cow::Borrowed(scene) };
    let mut s = scene.clone();
    if let Some(h) = s.heaps.first_mut() {
        h.shape = grown(&h.shape, q, now_us);
    }
    std::borrow::Cow::Owned(s)
}

/// A cone grown by `q` m^3/h since the epoch, at the same slope.
fn grown(shape: &Shape, q: f64, now_us: u64) -> Shape {
    let Shape::Cone { radius_m, height_m } = *shape else { return shape.clone() };
    let hours = now_us.saturating_sub(EPOCH_US) as f64 / 3.6e9;
    let v = shape.volume_m3() + q * hours;
    let t = height_m / radius_m;
    let h = (3.0 * v * t * t / std::f64::consts::PI).cbrt();
    Shape::Cone { radius_m: h / t, height_m: h }
}

/// The camera and noise the SITL flies with: a 12 cm-baseline stereo camera at 424x240, 85 deg.
pub fn sitl_camera() -> SimCamera {
    SimCamera {
        spec: CameraSpec::centred(424, 240, 85.0),
        noise: Some(NoiseSpec { sigma_disparity_px: 0.1, baseline_m: 0.12 }),
        rate_hz: 5.0,
    }
}

fn cone(id: u16, north: f64, east: f64, radius_m: f64) -> Heap {
    let h = radius_m * 34f64.to_radians().tan();
    Heap {
        id,
        centre_m: [north, -east],
        shape: Shape::Cone { radius_m, height_m: h },
        material: "gravel".into(),
        kind: crate::scene::Kind::Heap,
    }
}

fn yard_scene(heaps: Vec<Heap>) -> Scene {
    let cam = sitl_camera();
    Scene {
        camera: cam.spec,
        camera_height_m: 6.0,
        tilt_x_deg: 0.0,
        tilt_y_deg: 0.0,
        ground_slope: [0.0, 0.0],
        heaps,
        noise: cam.noise,
        holes: vec![],
        depth_scale: 1000.0,
        max_range_m: 40.0,
    }
}

/// Names `cargo xtask sitl --scenario` accepts.
pub const SCENARIOS: [&str; 9] =
    ["single", "yard", "takeover", "link-drop", "lossy", "half-view", "wind", "fence", "monitor"];

/// A scenario by name for an autopilot kind.
pub fn scenario(name: &str, kind: Kind) -> Option<Scenario> {
    let base = |name: &'static str, about: &'static str, heaps: Vec<Heap>| Scenario {
        name,
        about,
        kind,
        scene: yard_scene(heaps),
        start_ned_m: [0.0, 0.0],
        to_fc: LinkModel::PERFECT,
        to_companion: LinkModel::PERFECT,
        wind: None,
        takeover_s: None,
        params: Vec::new(),
        skip: Vec::new(),
        max_time_s: 90.0,
        seed: 7,
        growth_m3_per_h: None,
        monitor_s: 0.0,
    };
    // The outage begins 1.5 s into the survey (centring) and lasts 3 s.
    let start_s = super::server::operator_times(kind).3;
    let outage = (EPOCH_US + ((start_s + 1.5) * 1e6) as u64, EPOCH_US + ((start_s + 4.5) * 1e6) as u64);
    let s = match name {
        "single" => base("single", "one heap, 3.6 m from the start", vec![cone(1, 2.0, 3.0, 1.8)]),
        "yard" => base(
            "yard",
            "three heaps in a yard",
            vec![
                cone(1, 1.0, -3.5, 1.6),
                Heap {
                    id: 2,
                    centre_m: [-1.0, -0.8],
                    shape: Shape::Windrow { radius_m: 1.2, height_m: 0.81, length_m: 1.6 },
                    material: "gravel".into(),
                    kind: crate::scene::Kind::Heap,
                },
                Heap {
                    id: 3,
                    centre_m: [1.5, -4.6],
                    shape: Shape::Frustum { radius_m: 1.7, top_radius_m: 0.5, height_m: 0.8 },
                    material: "gravel".into(),
                    kind: crate::scene::Kind::Heap,
                },
            ],
        ),
        "takeover" => Scenario {
            takeover_s: Some((1.5, 4.0)),
            ..base("takeover", "pilot takes over during centring, hands back 4 s later", vec![cone(1, 2.5, 3.5, 1.8)])
        },
        "link-drop" => Scenario {
            to_fc: LinkModel { outages_us: vec![outage], ..LinkModel::PERFECT },
            to_companion: LinkModel { outages_us: vec![outage], ..LinkModel::PERFECT },
            ..base("link-drop", "a 3 s link outage during centring", vec![cone(1, 3.0, 3.5, 1.8)])
        },
        "lossy" => Scenario {
            to_fc: LinkModel { latency_us: 100_000, loss: 0.2, outages_us: vec![] },
            to_companion: LinkModel { latency_us: 100_000, loss: 0.2, outages_us: vec![] },
            ..base(
                "lossy",
                "20 % packet loss and 100 ms latency each way",
                vec![cone(1, 2.0, -3.0, 1.7), cone(2, -1.0, 2.5, 1.5)],
            )
        },
        "half-view" => base("half-view", "a heap half out of view at the start", vec![cone(1, 0.5, 5.4, 1.6)]),
        "wind" => Scenario {
            wind: Some(Wind { mean_ned_ms: [3.0, -2.0], gust_ms: 0.4 }),
            ..base("wind", "3.6 m/s wind with gusts", vec![cone(1, 2.0, 3.0, 1.8)])
        },
        "fence" => Scenario {
            params: vec![("TAL_MAX_DIST", 7.0)],
            skip: vec![2],
            ..base(
                "fence",
                "a second heap beyond the 7 m distance bound",
                vec![cone(1, 0.5, 3.5, 1.5), cone(2, 0.5, 9.5, 1.5)],
            )
        },
        "monitor" => Scenario {
            params: vec![("TAL_MONITOR", 1.0)],
            growth_m3_per_h: Some(20.0),
            monitor_s: 60.0,
            max_time_s: 200.0,
            ..base(
                "monitor",
                "a heap fed at 20 m3/h, held over and re-measured (TAL_MONITOR 1)",
                vec![cone(1, 2.0, 3.0, 1.8)],
            )
        },
        _ => return None,
    };
    Some(s)
}

/// One heap's result.
#[derive(Debug, Clone, PartialEq)]
pub struct HeapResult {
    pub id: u16,
    pub truth_m3: f64,
    /// Reports attributed to this heap: volume, sigma, seconds after the survey started.
    pub reports: Vec<(f64, f64, f64)>,
    /// The heap numbers those reports carried, and (monitoring) their change rates, m^3/h, with
    /// their 1-sigma and the true volume at each report.
    pub numbers: Vec<u32>,
    pub rates: Vec<(f64, f64)>,
    pub truth_at_report_m3: Vec<f64>,
}

/// How a run went.
#[derive(Debug, Clone, Default)]
pub struct Outcome {
    pub name: String,
    pub kind: String,
    pub heaps: Vec<HeapResult>,
    /// Reports that matched no heap.
    pub stray_reports: usize,
    pub skipped_ok: bool,
    pub survey_start_s: f64,
    pub last_report_s: Option<f64>,
    pub violations: Vec<String>,
    pub max_dist_m: f64,
    pub setpoints: usize,
    pub frames: usize,
    /// Telemetry the ground station saw: STATUSTEXT lines, and NAMED_VALUE_FLOAT names.
    pub statustexts: Vec<String>,
    pub named_values: Vec<(String, f32)>,
    /// Worst delay from the companion learning the mode left GUIDED/OFFBOARD to its last setpoint.
    pub takeover_stop_s: Option<f64>,
    pub link_drop_stop_s: Option<f64>,
    pub fc_rejected: u64,
    pub fc_outside_moving: u64,
    pub log: Vec<String>,
}

impl Outcome {
    pub fn passed(&self) -> bool {
        self.violations.is_empty()
    }
}

const STEP_US: u64 = 10_000;
/// Simulated clock origin: 2026-01-01 UTC (signing timestamps need a plausible date).
pub const EPOCH_US: u64 = 1_767_225_600_000_000;

/// The companion as the SITL and `talus demo` configure it.
pub fn sitl_companion(cam: &SimCamera, params: Params) -> anyhow::Result<Companion> {
    let k = crate::pipeline::intrinsics(&cam.spec)?;
    let noise = cam.noise.map_or(StereoNoise::ZED_MINI, |n| StereoNoise {
        sigma_disparity_px: n.sigma_disparity_px as f32,
        baseline_m: n.baseline_m as f32,
        correlated_px: 1.0,
    });
    let measure = MeasureConfig { noise, ..MeasureConfig::default() };
    Ok(Companion::new(
        CompanionConfig { camera: k, measure, material: Some("gravel".into()), default_system_id: 1, signing: None },
        params,
    ))
}

/// Runs a scenario to the end (all heaps reported and settled, or the time limit).
pub fn run(s: &Scenario, mut on_log: impl FnMut(&str)) -> anyhow::Result<Outcome> {
    let cam = sitl_camera();
    let surface_scene = s.scene.clone();
    let surface = Box::new(move |n: f64, e: f64| {
        let w = ned_to_world([n, e, 0.0]);
        surface_scene.surface_height_m(w[0], w[1])
    });
    let mut fc_cfg = SimFcConfig::new(s.kind);
    fc_cfg.wind = s.wind;
    fc_cfg.seed = s.seed;
    let mut fc = SimFc::new(fc_cfg, surface);
    let mut params = Params::default();
    for (k, v) in &s.params {
        params.set(k, *v).map_err(anyhow::Error::msg)?;
    }
    let max_dist = f64::from(params.get("TAL_MAX_DIST"));
    let sp_period_s = 1.0 / f64::from(params.get("TAL_SP_HZ"));
    let mut comp = sitl_companion(&cam, params)?;
    let mut up = Pipe::new(s.to_fc.clone(), s.seed ^ 1);
    let mut down = Pipe::new(s.to_companion.clone(), s.seed ^ 2);
    let mut out = Outcome { name: s.name.into(), kind: s.kind.name().into(), ..Outcome::default() };
    fc.place(EPOCH_US, [s.start_ned_m[0], s.start_ned_m[1], 0.0]);
    let frame_period_us = (1e6 / cam.rate_hz) as u64;
    let mut next_frame_us = EPOCH_US + frame_period_us;
    let mut gcs_decoder = crate::fly::codec::Decoder::new(None);
    let at = |sec: f64| EPOCH_US + (sec * 1e6) as u64;
    // The operator's script and what the operator believes.
    let target_alt = f64::from(comp.params.get("TAL_HEIGHT_M"));
    let (t_arm, t_takeoff, t_mode, t_start) = super::server::operator_times(s.kind);
    // Frames before the survey can start only cost time (the vehicle is still climbing).
    let first_frame_us = at(t_start.min(t_mode) - 1.0);
    let mut enabled_truth = false;
    let mut survey_start_us = None;
    let mut start_pos = None;
    let mut takeover_at: Option<u64> = None;
    let mut handback_at: Option<u64> = None;
    let mut takeover_seen_us: Option<u64> = None;
    let mut sp_times: Vec<u64> = Vec::new();
    let mut retry_mode_us = 0u64;
    let mut done_at: Option<u64> = None;
    let mut truth_changes: Vec<u64> = Vec::new();
    let n_expected = s.scene.heaps.len() - s.skip.len();
    let truth: Vec<(u16, f64, [f64; 2])> = s
        .scene
        .heaps
        .iter()
        .map(|h| {
            let ned = world_to_ned([h.centre_m[0], h.centre_m[1], 0.0]);
            (h.id, h.shape.volume_m3(), [ned[0], ned[1]])
        })
        .collect();
    out.heaps = truth
        .iter()
        .map(|&(id, v, _)| HeapResult {
            id,
            truth_m3: v,
            reports: Vec::new(),
            numbers: Vec::new(),
            rates: Vec::new(),
            truth_at_report_m3: Vec::new(),
        })
        .collect();
    let limit_us = EPOCH_US + (s.max_time_s * 1e6) as u64;
    let mut now = EPOCH_US;
    while now < limit_us {
        now += STEP_US;
        // Operator.
        if now == at(t_arm) {
            fc.arm(now);
            truth_changes.push(now);
        }
        if now == at(t_takeoff) {
            fc.take_off(now, target_alt + 0.3);
        }
        if now == at(t_mode) {
            fc.set_mode(now, s.kind.steering_mode());
            truth_changes.push(now);
        }
        if now == at(t_start) {
            let b = fc.gcs_command(now, MavCmd::MAV_CMD_USER_1, 1, 191);
            down.send(now, b);
            enabled_truth = true;
            survey_start_us.get_or_insert(now);
            start_pos.get_or_insert([fc.truth.pos_ned_m[0], fc.truth.pos_ned_m[1]]);
            truth_changes.push(now);
        }
        if let (Some((after, back)), Some(t0)) = (s.takeover_s, survey_start_us) {
            let t_take = t0 + (after * 1e6) as u64;
            if now == t_take {
                fc.set_mode(now, s.kind.manual_mode());
                takeover_at = Some(now);
                enabled_truth = false;
                truth_changes.push(now);
            }
            let t_back = t_take + (back * 1e6) as u64;
            if now == t_back {
                // Hand back: start the survey again, then (PX4: once setpoints stream) the mode.
                let b = fc.gcs_command(now, MavCmd::MAV_CMD_USER_1, 1, 191);
                down.send(now, b);
                enabled_truth = true;
                handback_at = Some(now);
                truth_changes.push(now);
            }
            if now == t_back + 1_000_000 {
                fc.set_mode(now, s.kind.steering_mode());
                truth_changes.push(now);
            }
        }
        // A watchful operator puts the mode back after an FC failsafe (not during a takeover).
        let in_takeover = takeover_at.is_some() && handback_at.is_none_or(|h| now < h + 1_000_000);
        if enabled_truth
            && !in_takeover
            && now > at(t_mode.max(t_start)) + 1_000_000
            && !fc.in_steering_mode()
            && now >= retry_mode_us
        {
            retry_mode_us = now + 2_000_000;
            if fc.set_mode(now, s.kind.steering_mode()) {
                truth_changes.push(now);
            }
        }
        // Physics and FC output.
        let was_mode = fc.custom_mode;
        fc.step(now);
        if fc.custom_mode != was_mode {
            truth_changes.push(now);
        }
        for p in fc.poll(now) {
            down.send(now, p);
        }
        // Companion input.
        for p in down.recv(now) {
            let was_steering = comp.vehicle.in_steering_mode();
            for r in comp.on_bytes(now, &p) {
                deliver_up(&mut up, &mut gcs_decoder, &mut out, now, r);
            }
            if was_steering && !comp.vehicle.in_steering_mode() && takeover_at.is_some() && takeover_seen_us.is_none() {
                takeover_seen_us = Some(now);
            }
        }
        if now >= next_frame_us && now >= first_frame_us {
            next_frame_us = now + frame_period_us;
            let pose = camera_pose(fc.truth.pos_ned_m, fc.truth.attitude_rad);
            let depth = cam.render(&s.scene_at(now), &pose, s.seed ^ now);
            out.frames += 1;
            for r in comp.on_depth(now, now, &depth) {
                deliver_up(&mut up, &mut gcs_decoder, &mut out, now, r);
            }
        }
        for r in comp.poll(now) {
            deliver_up(&mut up, &mut gcs_decoder, &mut out, now, r);
        }
        for ev in comp.take_events() {
            match ev {
                Event::Log(l) => {
                    on_log(&l);
                    out.log.push(l);
                }
                Event::Setpoint { at_us, sp, .. } => {
                    out.setpoints += 1;
                    sp_times.push(at_us);
                    check_setpoint(s, &fc, at_us, sp.is_zero(), enabled_truth, &truth_changes, sp_period_s, &mut out);
                }
                Event::Report(r) => {
                    let t = (r.at_us.saturating_sub(survey_start_us.unwrap_or(EPOCH_US))) as f64 * 1e-6;
                    out.last_report_s = Some(t);
                    let at = r.ned_m.unwrap_or([f64::NAN; 2]);
                    let nearest = truth
                        .iter()
                        .enumerate()
                        .map(|(i, (_, _, c))| (i, (c[0] - at[0]).hypot(c[1] - at[1])))
                        .min_by(|a, b| a.1.total_cmp(&b.1));
                    match nearest {
                        Some((i, d)) if d < 1.5 => {
                            let h = &mut out.heaps[i];
                            h.reports.push((r.volume_m3, r.sigma_m3, t));
                            h.numbers.push(r.heap);
                            h.truth_at_report_m3.push(if i == 0 { s.volume_at(r.at_us) } else { h.truth_m3 });
                            if let (Some(q), Some(qs)) = (r.rate_m3_per_h, r.rate_sigma_m3_per_h) {
                                h.rates.push((q, qs));
                            }
                        }
                        _ => out.stray_reports += 1,
                    }
                }
            }
        }
        for p in up.recv(now) {
            for r in fc.on_bytes(now, &p) {
                down.send(now, r);
            }
        }
        if let (Some(t0), Some(sp)) = (start_pos, Some(fc.truth.pos_ned_m)) {
            out.max_dist_m = out.max_dist_m.max((sp[0] - t0[0]).hypot(sp[1] - t0[1]));
        }
        let reported: usize = out.heaps.iter().filter(|h| !h.reports.is_empty()).count();
        if reported >= n_expected && done_at.is_none() {
            done_at = Some(now + (s.monitor_s * 1e6) as u64);
        }
        // Let the run settle a few seconds after the last report (a second report would show).
        if done_at.is_some_and(|d| now > d + 2_000_000) {
            break;
        }
    }
    for l in &fc.log {
        out.log.push(l.clone());
    }
    out.log.sort_by(|a, b| a.get(1..11).cmp(&b.get(1..11)));
    out.survey_start_s = survey_start_us.map_or(0.0, |t| (t - EPOCH_US) as f64 * 1e-6);
    out.fc_rejected = fc.stats.rejected;
    out.fc_outside_moving = fc.stats.outside_mode_moving;
    // The survey's own checks.
    for (h, truth) in out.heaps.clone().iter().zip(&s.scene.heaps) {
        let skip = s.skip.contains(&truth.id);
        match (skip, h.reports.len()) {
            (true, 0) => {}
            (true, n) => {
                out.violations.push(format!("heap {} lies beyond the bound but was reported {n} time(s)", h.id))
            }
            (false, 1) => {
                let e = (h.reports[0].0 - h.truth_m3) / h.truth_m3;
                if e.abs() > 0.02 {
                    out.violations.push(format!("heap {}: {:+.2} % off its true volume", h.id, 100.0 * e));
                }
            }
            (false, n) if s.monitor_s > 0.0 => monitor_checks(s, h, n, &mut out.violations),
            (false, n) => out.violations.push(format!("heap {} reported {n} times (expected once)", h.id)),
        }
    }
    out.skipped_ok = s.skip.is_empty() || out.log.iter().any(|l| l.contains("beyond"));
    if !out.skipped_ok {
        out.violations.push("the heap beyond the bound was never reported as skipped".into());
    }
    if out.stray_reports > 0 {
        out.violations.push(format!("{} report(s) matched no heap", out.stray_reports));
    }
    if out.max_dist_m > max_dist + 0.5 {
        out.violations.push(format!("flew {:.1} m from the start; the bound is {max_dist:.0} m", out.max_dist_m));
    }
    if out.fc_rejected > 0 {
        out.violations.push(format!("the FC rejected {} setpoint(s) (frame or type mask)", out.fc_rejected));
    }
    // Telemetry as QGC shows it: one STATUSTEXT and one HEAP_VOL per report.
    let reports: usize = out.heaps.iter().map(|h| h.reports.len()).sum();
    let texts = out.statustexts.iter().filter(|t| t.starts_with("heap ")).count();
    let vols = out.named_values.iter().filter(|(n, _)| n == "HEAP_VOL").count();
    if s.monitor_s > 0.0 {
        let rates = out.named_values.iter().filter(|(n, _)| n == "HEAP_RATE").count();
        if vols != reports || rates + 1 != reports {
            out.violations.push(format!(
                "{reports} report(s) but {vols} HEAP_VOL and {rates} HEAP_RATE on the ground station link"
            ));
        }
        if !out.statustexts.iter().any(|t| t.contains("growing")) {
            out.violations.push("no STATUSTEXT said the heap is growing".into());
        }
    } else if texts != reports || vols != reports {
        out.violations
            .push(format!("{reports} report(s) but {texts} STATUSTEXT and {vols} HEAP_VOL on the ground station link"));
    }
    if let Some(seen) = takeover_seen_us {
        // The last setpoint between the companion seeing the takeover and the hand-back.
        let until = handback_at.unwrap_or(u64::MAX);
        let last = sp_times.iter().rev().find(|&&t| t >= seen && t < until);
        let d = last.map_or(0.0, |&t| (t - seen) as f64 * 1e-6);
        out.takeover_stop_s = Some(d);
        if d > sp_period_s + 1e-6 {
            out.violations.push(format!("setpoints went on {d:.2} s after the takeover was seen"));
        }
    }
    if let Some(&(a, b)) = s.to_companion.outages_us.first() {
        let last = sp_times.iter().rev().find(|&&t| t >= a && t < b);
        out.link_drop_stop_s = Some(last.map_or(0.0, |&t| (t - a) as f64 * 1e-6));
    }
    Ok(out)
}

/// Monitoring: one heap number throughout, every volume within 2 % of the truth at its time, and the
/// last change rate within 5 % of the true rate.
fn monitor_checks(s: &Scenario, h: &HeapResult, n: usize, violations: &mut Vec<String>) {
    if n < 10 {
        violations.push(format!("heap {}: only {n} measurements while monitoring", h.id));
    }
    if h.numbers.iter().any(|&k| Some(&k) != h.numbers.first()) {
        violations.push(format!("heap {}: its number changed while monitoring: {:?}", h.id, h.numbers));
    }
    for ((v, _, t), truth) in h.reports.iter().zip(&h.truth_at_report_m3) {
        let e = (v - truth) / truth;
        if e.abs() > 0.02 {
            violations.push(format!("heap {} at {t:.1} s: {:+.2} % off its true volume", h.id, 100.0 * e));
        }
    }
    let truth = s.growth_m3_per_h.unwrap_or(0.0);
    match h.rates.last() {
        Some(&(r, _)) if truth != 0.0 && ((r - truth) / truth).abs() <= 0.05 => {}
        Some(&(r, rs)) => violations.push(format!("heap {}: rate {r:+.2} +-{rs:.2} m3/h, truth {truth:+.2}", h.id)),
        None => violations.push(format!("heap {}: no change rate reported", h.id)),
    }
}

/// Delivers one companion packet to the FC link, and decodes it as the ground station would see it.
fn deliver_up(up: &mut Pipe, gcs: &mut crate::fly::codec::Decoder, out: &mut Outcome, now: u64, packet: Vec<u8>) {
    for f in gcs.push(&packet) {
        match f.msg {
            MavMessage::STATUSTEXT(t) => {
                let s: String = t.text.iter().take_while(|&&b| b != 0).map(|&b| b as char).collect();
                out.statustexts.push(s);
            }
            MavMessage::NAMED_VALUE_FLOAT(v) => {
                let n: String = v.name.iter().take_while(|&&b| b != 0).map(|&b| b as char).collect();
                out.named_values.push((n, v.value));
            }
            _ => {}
        }
    }
    up.send(now, packet);
}

/// Checks one setpoint against the truth at the moment it was sent. A condition that changed less
/// than the companion can know ago (link latency and timeout, one setpoint period) is not held
/// against it; everything else is a violation.
#[allow(clippy::too_many_arguments)]
fn check_setpoint(
    s: &Scenario,
    fc: &SimFc,
    at_us: u64,
    zero: bool,
    enabled: bool,
    changes: &[u64],
    period_s: f64,
    out: &mut Outcome,
) {
    let notice_us = s.to_companion.latency_us + (period_s * 1e6) as u64 + 2 * STEP_US;
    let recent = changes.iter().any(|&c| at_us >= c && at_us - c <= notice_us);
    let link_notice_us = notice_us + 500_000;
    let link_down = s.to_companion.down_at(at_us) || s.to_fc.down_at(at_us);
    let link_recent = s.to_companion.outages_us.iter().any(|&(a, _)| at_us >= a && at_us - a <= link_notice_us);
    let mut why = Vec::new();
    if !fc.armed {
        why.push("disarmed");
    }
    if !enabled {
        why.push("survey not enabled");
    }
    if !(fc.in_steering_mode() || zero && s.kind == Kind::Px4) {
        why.push("not in GUIDED/OFFBOARD");
    }
    if link_down && !link_recent {
        why.push("link down");
    }
    // Changes the companion could not have heard of yet are excused.
    let excused = (recent && !link_down) || (link_down && link_recent);
    if !why.is_empty() && !excused {
        let t = at_us.saturating_sub(EPOCH_US) as f64 * 1e-6;
        out.violations.push(format!("setpoint at {t:.2} s while {}", why.join(", ")));
    }
}
