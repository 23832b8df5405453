//! Closed-loop SITL missions in simulated time: the simulated FC, the simulated camera and the real
//! companion, connected through simulated links, with a scripted operator, all run through the same
//! tick loop as a real flight (`talus_fly::run::fly`) on a simulated clock. Each run checks what a
//! survey must do (every heap reported once, within 2 % of its true volume) and what it must never
//! do (a setpoint outside the allowed conditions, the vehicle beyond the distance bound).

use crate::camera::{PoseSource, SimCamera, SimSource, ned_to_world, sitl_camera, world_to_ned};
use crate::fc::{SimFc, SimFcConfig, TruthTrack, Wind};
use crate::net::{LinkModel, Pipe};
use crate::operator::{Operator, ParamSet, Pause, Script, Takeover};
use crate::scene::{EPOCH_US, Heap, Kind, Scene, Shape, scene_grown};
use mavlink::dialects::common::MavMessage;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use talus_core::{MeasureConfig, StereoNoise};
use talus_data::Micros;
use talus_fly::clock::{Clock, SimulatedClock};
use talus_fly::codec::Decoder;
use talus_fly::companion::{Companion, CompanionConfig, Event};
use talus_fly::params::Params;
use talus_fly::run::{FlyOptions, Frames, fly};
use talus_fly::runner::Port;
use talus_fly::vehicle::Autopilot;

/// One mission.
#[derive(Debug, Clone)]
pub struct Scenario {
    pub name: &'static str,
    pub about: &'static str,
    pub kind: Autopilot,
    /// Heaps in the world frame (x north, y west); ground level at z = 0.
    pub scene: Scene,
    /// Where the vehicle starts, NED (on the ground).
    pub start_ned_m: [f64; 2],
    pub to_fc: LinkModel,
    pub to_companion: LinkModel,
    pub wind: Option<Wind>,
    /// The pilot takes over during the survey and hands back.
    pub takeover: Option<Takeover>,
    /// The operator stops the survey and starts it again.
    pub pause: Option<Pause>,
    /// The camera delivers nothing in these windows, seconds after the survey started.
    pub camera_stalls_s: Vec<(f64, f64)>,
    /// The ground station sets a parameter during the survey.
    pub param_set: Option<ParamSet>,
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
    /// The FC's GPS-free position drifts as a random walk this fast, m/sqrt(s) (None: the FC's
    /// default).
    pub drift_m_per_sqrt_s: Option<f64>,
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

fn cone(id: u16, north: f64, east: f64, radius_m: f64) -> Heap {
    let h = radius_m * 34f64.to_radians().tan();
    Heap {
        id,
        centre_m: [north, -east],
        shape: Shape::Cone { radius_m, height_m: h },
        material: "gravel".into(),
        kind: Kind::Heap,
    }
}

/// A cone of `radius_m` at `repose_deg` (coal, crushed stone: steeper than gravel's 34).
fn steep_cone(id: u16, north: f64, east: f64, radius_m: f64, repose_deg: f64) -> Heap {
    Heap {
        shape: Shape::Cone { radius_m, height_m: radius_m * repose_deg.to_radians().tan() },
        ..cone(id, north, east, radius_m)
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
        swells: Vec::new(),
        noise_corr_px: 0.0,
    }
}

/// Names `cargo xtask sitl --scenario` accepts.
pub const SCENARIOS: [&str; 14] = [
    "single",
    "yard",
    "takeover",
    "stop",
    "camera-stall",
    "link-drop",
    "lossy",
    "half-view",
    "wind",
    "fence",
    "monitor",
    "tall-pile",
    "big-pile",
    "long-windrow",
];

/// A scenario by name for an autopilot kind.
pub fn scenario(name: &str, kind: Autopilot) -> Option<Scenario> {
    let base = |name: &'static str, about: &'static str, heaps: Vec<Heap>| Scenario {
        name,
        about,
        kind,
        scene: yard_scene(heaps),
        start_ned_m: [0.0, 0.0],
        to_fc: LinkModel::PERFECT,
        to_companion: LinkModel::PERFECT,
        wind: None,
        takeover: None,
        pause: None,
        camera_stalls_s: Vec::new(),
        param_set: None,
        params: Vec::new(),
        skip: Vec::new(),
        max_time_s: 90.0,
        seed: 7,
        growth_m3_per_h: None,
        monitor_s: 0.0,
        drift_m_per_sqrt_s: None,
    };
    // The outage begins 1.5 s into the survey (centring) and lasts 3 s.
    let start_s = Script::for_autopilot(kind).start_survey_s;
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
                    kind: Kind::Heap,
                },
                Heap {
                    id: 3,
                    centre_m: [1.5, -4.6],
                    shape: Shape::Frustum { radius_m: 1.7, top_radius_m: 0.5, height_m: 0.8 },
                    material: "gravel".into(),
                    kind: Kind::Heap,
                },
            ],
        ),
        "takeover" => Scenario {
            takeover: Some(Takeover { after_s: 1.5, back_after_s: 4.0 }),
            ..base("takeover", "pilot takes over during centring, hands back 4 s later", vec![cone(1, 2.5, 3.5, 1.8)])
        },
        "stop" => Scenario {
            pause: Some(Pause { after_s: 2.0, resume_after_s: 5.0 }),
            ..base(
                "stop",
                "the operator stops the survey while the vehicle flies toward a heap, starts it 5 s later",
                vec![cone(1, 2.5, 3.0, 1.6)],
            )
        },
        "camera-stall" => Scenario {
            camera_stalls_s: vec![(2.0, 5.0)],
            ..base(
                "camera-stall",
                "the camera delivers nothing for 3 s while the vehicle flies toward a heap",
                vec![cone(1, 2.5, 3.0, 1.6)],
            )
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
        "tall-pile" => Scenario {
            max_time_s: 150.0,
            params: vec![("TAL_HEIGHT_M", 4.0)],
            ..base(
                "tall-pile",
                "a 4.5 m pile (137 m3, 40 deg) beside the start, taller than the 4 m hold height and wider than the view",
                vec![steep_cone(1, 6.0, 3.0, 5.4, 40.0)],
            )
        },
        "big-pile" => Scenario {
            max_time_s: 420.0,
            drift_m_per_sqrt_s: Some(0.05),
            params: vec![("TAL_PATTERN_EN", 1.0)],
            ..base(
                "big-pile",
                "a 362 m3 pile 16 m across beside the start, wider than the view at its clearance height: a pattern and one mosaic, 0.05 m/sqrt(s) drift",
                vec![cone(1, 3.0, 9.5, 8.0)],
            )
        },
        "long-windrow" => Scenario {
            max_time_s: 400.0,
            drift_m_per_sqrt_s: Some(0.05),
            params: vec![("TAL_MAX_DIST", 50.0), ("TAL_PATTERN_EN", 1.0)],
            ..base(
                "long-windrow",
                "a windrow 40 m long and 6 m wide beside the start: a pattern along it and one mosaic, 0.05 m/sqrt(s) drift",
                vec![Heap {
                    id: 1,
                    centre_m: [21.0, -4.5],
                    shape: Shape::Windrow { radius_m: 3.0, height_m: 3.0 * 34f64.to_radians().tan(), length_m: 34.0 },
                    material: "gravel".into(),
                    kind: Kind::Heap,
                }],
            )
        },
        _ => return None,
    };
    Some(s)
}

/// `talus fly --source sim:<name>`: a SITL scenario's scene (with its growth), or a scene file
/// (`*.json`), seen by the SITL camera from the FC's telemetry pose.
pub fn sim_source(name: &str) -> anyhow::Result<SimSource> {
    use talus_data::InputError;
    let (scene, growth_m3_per_h) = if name.ends_with(".json") {
        let text = std::fs::read_to_string(name).map_err(|e| InputError(format!("{name}: cannot read: {e}")))?;
        (serde_json::from_str(&text).map_err(|e| InputError(format!("{name}: not a scene: {e}")))?, None)
    } else {
        let s = scenario(name, talus_fly::vehicle::Autopilot::ArduPilot)
            .ok_or_else(|| InputError(format!("--source sim:{name}: no such scenario (or give a scene.json)")))?;
        (s.scene, s.growth_m3_per_h)
    };
    let mut source = SimSource::new(scene, sitl_camera(), PoseSource::Telemetry);
    source.growth_m3_per_h = growth_m3_per_h;
    Ok(source)
}

/// One report attributed to a heap: its volume and 1-sigma (m^3) and when, seconds after the start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeapReport {
    pub volume_m3: f64,
    pub sigma_m3: f64,
    pub at_s: f64,
}

/// A change rate and its 1-sigma, m^3/h.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rate {
    pub m3_per_h: f64,
    pub sigma_m3_per_h: f64,
}

/// One heap's result.
#[derive(Debug, Clone, PartialEq)]
pub struct HeapResult {
    pub id: u16,
    pub truth_m3: f64,
    /// Reports attributed to this heap.
    pub reports: Vec<HeapReport>,
    /// The heap numbers those reports carried, and (monitoring) their change rates and the true
    /// volume at each report.
    pub numbers: Vec<u32>,
    pub rates: Vec<Rate>,
    pub truth_at_report_m3: Vec<f64>,
}

/// The companion stopped steering: when (seconds of scenario time), the vehicle's true speed then
/// and one second later, m/s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stop {
    pub at_s: f64,
    pub speed_ms: f64,
    pub after_1s_ms: f64,
}

/// How a run went.
#[derive(Debug, Clone)]
pub struct Outcome {
    pub name: String,
    pub kind: Autopilot,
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
    pub fc_while_disarmed: u64,
    /// The smallest clearance between the vehicle and the true surface under it (a 0.5 m disc) while
    /// the companion steered it, metres.
    pub min_clearance_m: f64,
    /// Each time the companion stopped steering the vehicle (its moving setpoints ended) with the FC
    /// still in its steering mode.
    pub stops: Vec<Stop>,
    pub log: Vec<String>,
    /// Each survey pattern flown to its end: its frames, and what became of its mosaic.
    pub patterns: Vec<talus_fly::companion::PatternFlown>,
}

impl Outcome {
    fn new(s: &Scenario) -> Self {
        Outcome {
            name: s.name.into(),
            kind: s.kind,
            heaps: Vec::new(),
            stray_reports: 0,
            skipped_ok: false,
            survey_start_s: 0.0,
            last_report_s: None,
            violations: Vec::new(),
            max_dist_m: 0.0,
            setpoints: 0,
            frames: 0,
            statustexts: Vec::new(),
            named_values: Vec::new(),
            takeover_stop_s: None,
            link_drop_stop_s: None,
            fc_rejected: 0,
            fc_outside_moving: 0,
            fc_while_disarmed: 0,
            stops: Vec::new(),
            min_clearance_m: f64::INFINITY,
            log: Vec::new(),
            patterns: Vec::new(),
        }
    }

    pub fn passed(&self) -> bool {
        self.violations.is_empty()
    }
}

const STEP_US: u64 = talus_fly::clock::TICK_US;

/// The companion as the SITL and `talus demo` configure it.
pub fn sitl_companion(cam: &SimCamera, params: Params) -> anyhow::Result<Companion> {
    let k = cam.spec.intrinsics()?;
    let noise = cam.noise.map_or(StereoNoise::ZED_MINI, |n| StereoNoise {
        sigma_disparity_px: n.sigma_disparity_px as f32,
        baseline_m: n.baseline_m as f32,
        correlated_px: 1.0,
    });
    let measure = MeasureConfig { noise, ..MeasureConfig::default() };
    Ok(Companion::new(
        CompanionConfig {
            camera: k,
            measure,
            material: Some("gravel".into()),
            default_system_id: 1,
            signing: None,
            signing_state: None,
        },
        params,
    ))
}

/// A heap's true place and volume.
struct TruthHeap {
    volume_m3: f64,
    ned_m: [f64; 2],
}

/// Everything beyond the companion in a scenario: the simulated FC and its links, the operator, the
/// ground station's view, and the checks on what the companion does, tick by tick.
struct World<'a> {
    s: &'a Scenario,
    fc: SimFc,
    truth: Arc<Mutex<TruthTrack>>,
    up: Pipe,
    down: Pipe,
    gcs: Decoder,
    operator: Operator,
    out: Outcome,
    heaps: Vec<TruthHeap>,
    n_expected: usize,
    sp_period_s: f64,
    sp_times: Vec<u64>,
    start_pos: Option<[f64; 2]>,
    was_steering: bool,
    takeover_seen_us: Option<u64>,
    done_at: Option<u64>,
    last_now: Option<u64>,
    /// The last moving setpoint, and a stop waiting for its one-second speed check.
    last_moving_us: Option<u64>,
    stop_check_us: Option<u64>,
    speed_at_stop_ms: f64,
    /// STATUSTEXT chunks by id, until their text is whole.
    text_chunks: std::collections::BTreeMap<u16, String>,
    on_log: &'a mut dyn FnMut(&str),
}

impl Port for World<'_> {
    fn recv(&mut self, now: Micros) -> Vec<u8> {
        let now = now.0;
        // The FC takes what the companion sent in the last tick, at that tick.
        if let Some(prev) = self.last_now {
            for p in self.up.recv(prev) {
                for r in self.fc.on_bytes(prev, &p) {
                    self.down.send(prev, r);
                }
            }
        }
        self.last_now = Some(now);
        for b in self.operator.act(now, &mut self.fc) {
            self.down.send(now, b);
        }
        if self.operator.survey_started_us.is_some() && self.start_pos.is_none() {
            self.start_pos = Some([self.fc.truth.pos_ned_m[0], self.fc.truth.pos_ned_m[1]]);
        }
        // Physics and FC output.
        let was_mode = self.fc.custom_mode;
        self.fc.step(now);
        if self.fc.custom_mode != was_mode {
            self.operator.changes_us.push(now);
        }
        for p in self.fc.poll(now) {
            self.down.send(now, p);
        }
        if let Ok(mut t) = self.truth.lock() {
            t.record(now, self.fc.truth);
        }
        if self.operator.survey_on && self.fc.armed && self.fc.in_steering_mode() {
            let c = self.clearance_m();
            self.out.min_clearance_m = self.out.min_clearance_m.min(c);
        }
        self.down.recv(now).concat()
    }

    fn send(&mut self, now: Micros, frame: &[u8]) {
        let now = now.0;
        // What the ground station sees of it.
        for f in self.gcs.push(frame) {
            match f.msg {
                MavMessage::STATUSTEXT(t) => {
                    let s: String = t.text.iter().take_while(|&&b| b != 0).map(|&b| b as char).collect();
                    // As QGroundControl does: chunks sharing an id make one text; a short chunk ends it.
                    let whole = s.len() < 50;
                    if t.id == 0 {
                        self.out.statustexts.push(s);
                    } else {
                        self.text_chunks.entry(t.id).or_default().push_str(&s);
                        if whole && let Some(text) = self.text_chunks.remove(&t.id) {
                            self.out.statustexts.push(text);
                        }
                    }
                }
                MavMessage::NAMED_VALUE_FLOAT(v) => {
                    let n: String = v.name.iter().take_while(|&&b| b != 0).map(|&b| b as char).collect();
                    self.out.named_values.push((n, v.value));
                }
                _ => {}
            }
        }
        self.up.send(now, frame.to_vec());
    }

    fn after_tick(&mut self, now: Micros, comp: &Companion, events: &[Event]) {
        let now = now.0;
        let steering = comp.vehicle.in_steering_mode();
        if self.was_steering && !steering && self.operator.took_over_us.is_some() && self.takeover_seen_us.is_none() {
            self.takeover_seen_us = Some(now);
        }
        self.was_steering = steering;
        for ev in events {
            match ev {
                Event::Log(l) => {
                    (self.on_log)(l);
                    self.out.log.push(l.clone());
                }
                Event::Setpoint { at, sp, .. } => {
                    let at_us = &at.0;
                    if sp.vel_frd_ms[0].hypot(sp.vel_frd_ms[1]) > 0.05 {
                        self.last_moving_us = Some(*at_us);
                        self.stop_check_us = None;
                    }
                    self.out.setpoints += 1;
                    self.sp_times.push(*at_us);
                    let why = check_setpoint(self.s, &self.fc, *at_us, sp.is_zero(), &self.operator, self.sp_period_s);
                    self.out.violations.extend(why);
                }
                Event::Report(r) => self.attribute(r),
                Event::Pattern(p) => self.out.patterns.push(p.clone()),
                Event::Hover(_) => {}
            }
        }
        self.check_stop(now);
        if let Some(t0) = self.start_pos {
            let p = self.fc.truth.pos_ned_m;
            self.out.max_dist_m = self.out.max_dist_m.max((p[0] - t0[0]).hypot(p[1] - t0[1]));
        }
        let reported = self.out.heaps.iter().filter(|h| !h.reports.is_empty()).count();
        if reported >= self.n_expected && self.done_at.is_none() {
            self.done_at = Some(now + (self.s.monitor_s * 1e6) as u64);
        }
    }

    fn finished(&self, now: Micros) -> bool {
        let now = now.0;
        // Let the run settle a few seconds after the last report (a second report would show).
        self.done_at.is_some_and(|d| now > d + 2_000_000)
    }
}

impl World<'_> {
    /// The vehicle's true height above the highest true surface within 0.5 m of below it.
    fn clearance_m(&self) -> f64 {
        let p = self.fc.truth.pos_ned_m;
        let mut top = f64::MIN;
        for k in 0..9 {
            let (dn, de) = if k == 0 {
                (0.0, 0.0)
            } else {
                let a = f64::from(k) * std::f64::consts::FRAC_PI_4;
                (0.5 * a.cos(), 0.5 * a.sin())
            };
            let w = ned_to_world([p[0] + dn, p[1] + de, 0.0]);
            top = top.max(self.s.scene.surface_height_m(w[0], w[1]));
        }
        -p[2] - top
    }

    /// A stop is the end of the companion's moving setpoints while the FC stays in its steering mode
    /// with the link up: one second later the vehicle must be nearly still (< 0.15 m/s), whatever the
    /// reason (the survey stopped, the camera stalled, the heap was lost or lies beyond the fence).
    fn check_stop(&mut self, now: u64) {
        let Some(last) = self.last_moving_us else { return };
        let period_us = (self.sp_period_s * 1e6) as u64;
        let v = self.fc.truth.vel_ned_ms;
        if self.stop_check_us.is_none() && now > last + 2 * period_us {
            self.stop_check_us = Some(last + 1_000_000);
            self.speed_at_stop_ms = v[0].hypot(v[1]);
        }
        let Some(check) = self.stop_check_us.filter(|&c| now >= c) else { return };
        self.stop_check_us = None;
        self.last_moving_us = None;
        let link_down = |m: &LinkModel| m.outages_us.iter().any(|&(a, b)| a < check && b > last);
        if !self.fc.in_steering_mode() || !self.fc.armed || link_down(&self.s.to_companion) || link_down(&self.s.to_fc)
        {
            return;
        }
        let speed = v[0].hypot(v[1]);
        let at_s = (last - EPOCH_US) as f64 * 1e-6;
        self.out.stops.push(Stop { at_s, speed_ms: self.speed_at_stop_ms, after_1s_ms: speed });
        if speed >= 0.15 {
            self.out
                .violations
                .push(format!("{speed:.2} m/s one second after the companion stopped steering at {at_s:.2} s"));
        }
    }

    /// A report belongs to the true heap nearest where it says the heap is. It says so in the FC's
    /// local frame as it is when reported (where the FC would fly to it), which has drifted from
    /// the truth by then.
    fn attribute(&mut self, r: &talus_fly::guidance::Report) {
        let start = self.operator.survey_started_us.unwrap_or(EPOCH_US);
        let t = r.at.0.saturating_sub(start) as f64 * 1e-6;
        self.out.last_report_s = Some(t);
        let drift = self.fc.drift_m();
        let at = r.ned_m.map_or([f64::NAN; 2], |p| [p[0] - drift[0], p[1] - drift[1]]);
        let nearest = self
            .heaps
            .iter()
            .enumerate()
            .map(|(i, h)| (i, (h.ned_m[0] - at[0]).hypot(h.ned_m[1] - at[1])))
            .min_by(|a, b| a.1.total_cmp(&b.1));
        match nearest {
            Some((i, d)) if d < 1.5 => {
                let h = &mut self.out.heaps[i];
                h.reports.push(HeapReport { volume_m3: r.volume_m3, sigma_m3: r.sigma_m3, at_s: t });
                h.numbers.push(r.heap);
                h.truth_at_report_m3.push(if i == 0 { self.s.volume_at(r.at.0) } else { h.truth_m3 });
                if let (Some(q), Some(qs)) = (r.rate_m3_per_h, r.rate_sigma_m3_per_h) {
                    h.rates.push(Rate { m3_per_h: q, sigma_m3_per_h: qs });
                }
            }
            _ => self.out.stray_reports += 1,
        }
    }
}

/// Runs a scenario to the end (all heaps reported and settled, or the time limit).
pub fn run(s: &Scenario, on_log: impl FnMut(&str)) -> anyhow::Result<Outcome> {
    run_with(s, on_log, |_| {})
}

/// [`run`], with the flight's options changed by `tweak` first (a config file, a recording, a site
/// log: what the tests break to see the flight go on).
pub fn run_with(
    s: &Scenario,
    mut on_log: impl FnMut(&str),
    tweak: impl FnOnce(&mut FlyOptions),
) -> anyhow::Result<Outcome> {
    let cam = sitl_camera();
    let surface_scene = s.scene.clone();
    let surface = Box::new(move |n: f64, e: f64| {
        let w = ned_to_world([n, e, 0.0]);
        surface_scene.surface_height_m(w[0], w[1])
    });
    let mut fc_cfg = SimFcConfig::new(s.kind);
    fc_cfg.wind = s.wind;
    fc_cfg.seed = s.seed;
    if let Some(d) = s.drift_m_per_sqrt_s {
        fc_cfg.drift_m_per_sqrt_s = d;
    }
    let mut fc = SimFc::new(fc_cfg, surface);
    fc.place(EPOCH_US, [s.start_ned_m[0], s.start_ned_m[1], 0.0]);
    let mut params = Params::default();
    for (k, v) in &s.params {
        params.set(k, *v).map_err(anyhow::Error::msg)?;
    }
    let max_dist = f64::from(params.get("TAL_MAX_DIST"));
    let target_alt = f64::from(params.get("TAL_HEIGHT_M"));
    let mut operator = Operator::new(s.kind, EPOCH_US, target_alt + 0.3, s.takeover, s.pause);
    operator.param_set = s.param_set;
    let script = operator.script();
    let truth = Arc::new(Mutex::new(TruthTrack::default()));
    let mut source = SimSource::new(s.scene.clone(), cam, PoseSource::Shared(truth.clone()));
    source.growth_m3_per_h = s.growth_m3_per_h;
    source.seed = s.seed;
    // A camera as unkind as a real one: 30-80 ms from exposure to delivery, one frame in twenty lost.
    source.latency_us = (30_000, 80_000);
    source.drop_rate = 0.05;
    // Frames before the survey can start only cost time (the vehicle is still climbing).
    source.from_us = EPOCH_US + ((script.start_survey_s.min(script.steering_mode_s) - 1.0) * 1e6) as u64;
    let survey_start_us = EPOCH_US + (script.start_survey_s * 1e6) as u64;
    source.stalls_us = s
        .camera_stalls_s
        .iter()
        .map(|&(a, b)| (survey_start_us + (a * 1e6) as u64, survey_start_us + (b * 1e6) as u64))
        .collect();
    let frames = source.frames.clone();
    let heaps: Vec<TruthHeap> = s
        .scene
        .heaps
        .iter()
        .map(|h| {
            let ned = world_to_ned([h.centre_m[0], h.centre_m[1], 0.0]);
            TruthHeap { volume_m3: h.shape.volume_m3(), ned_m: [ned[0], ned[1]] }
        })
        .collect();
    let mut out = Outcome::new(s);
    out.heaps = s
        .scene
        .heaps
        .iter()
        .zip(&heaps)
        .map(|(h, t)| HeapResult {
            id: h.id,
            truth_m3: t.volume_m3,
            reports: Vec::new(),
            numbers: Vec::new(),
            rates: Vec::new(),
            truth_at_report_m3: Vec::new(),
        })
        .collect();
    let mut world = World {
        s,
        fc,
        truth,
        up: Pipe::new(s.to_fc.clone(), s.seed ^ 1),
        down: Pipe::new(s.to_companion.clone(), s.seed ^ 2),
        gcs: Decoder::new(None),
        operator,
        out,
        heaps,
        n_expected: s.scene.heaps.len() - s.skip.len(),
        sp_period_s: 1.0 / f64::from(params.get("TAL_SP_HZ")),
        sp_times: Vec::new(),
        start_pos: None,
        was_steering: false,
        takeover_seen_us: None,
        done_at: None,
        last_now: None,
        last_moving_us: None,
        stop_check_us: None,
        speed_at_stop_ms: 0.0,
        text_chunks: Default::default(),
        on_log: &mut on_log,
    };
    let clock: Arc<dyn Clock> = Arc::new(SimulatedClock::starting_at(Micros(EPOCH_US)));
    let mut opts = FlyOptions::new("sim".into(), Frames::InStep(Box::new(source)), clock);
    opts.material = Some("gravel".into());
    opts.params = params;
    opts.duration_us = Some((s.max_time_s * 1e6) as u64);
    tweak(&mut opts);
    let flown = fly(opts, &mut world)?;
    let World { mut out, fc, operator, sp_times, takeover_seen_us, sp_period_s, .. } = world;
    out.log.extend(flown.log.iter().filter(|l| !out.log.contains(l)).cloned().collect::<Vec<_>>());
    out.frames = frames.load(Ordering::Relaxed);
    for l in &fc.log {
        out.log.push(l.clone());
    }
    out.log.sort_by(|a, b| a.get(1..11).cmp(&b.get(1..11)));
    out.survey_start_s = operator.survey_started_us.map_or(0.0, |t| (t - EPOCH_US) as f64 * 1e-6);
    out.fc_rejected = fc.stats.rejected;
    out.fc_outside_moving = fc.stats.outside_mode_moving;
    out.fc_while_disarmed = fc.stats.while_disarmed;
    // What the FC itself counted, not only what the companion says it sent.
    if out.fc_outside_moving > 0 || out.fc_while_disarmed > 0 {
        out.violations.push(format!(
            "the FC received {} moving setpoint(s) outside GUIDED/OFFBOARD and {} while disarmed",
            out.fc_outside_moving, out.fc_while_disarmed
        ));
    }
    survey_checks(s, max_dist, &mut out);
    if let Some(seen) = takeover_seen_us {
        // The last setpoint between the companion seeing the takeover and the hand-back.
        let until = operator.handed_back_us.unwrap_or(u64::MAX);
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

/// The survey's own checks: each heap reported once within 2 % (or skipped beyond the bound), no
/// stray report, the distance bound, no setpoint the FC refused, telemetry as QGC shows it.
fn survey_checks(s: &Scenario, max_dist: f64, out: &mut Outcome) {
    for (h, truth) in out.heaps.clone().iter().zip(&s.scene.heaps) {
        let skip = s.skip.contains(&truth.id);
        match (skip, h.reports.len()) {
            (true, 0) => {}
            (true, n) => {
                out.violations.push(format!("heap {} lies beyond the bound but was reported {n} time(s)", h.id))
            }
            (false, 1) => {
                let e = (h.reports[0].volume_m3 - h.truth_m3) / h.truth_m3;
                if e.abs() > 0.02 {
                    out.violations.push(format!("heap {}: {:+.2} % off its true volume", h.id, 100.0 * e));
                }
            }
            (false, n) if s.monitor_s > 0.0 => monitor_checks(s, h, n, &mut out.violations),
            (false, n) => out.violations.push(format!("heap {} reported {n} times (expected once)", h.id)),
        }
    }
    // What the ground station was told, decoded from the wire.
    out.skipped_ok = s.skip.is_empty() || out.statustexts.iter().any(|t| t.contains("beyond") && t.contains("skipped"));
    if !out.skipped_ok {
        out.violations.push("the heap beyond the bound was never reported as skipped".into());
    }
    let heard = |word: &str| out.statustexts.iter().any(|t| t.contains("camera") && t.contains(word));
    let camera_news = heard("lost") && heard("back");
    if !s.camera_stalls_s.is_empty() && !camera_news {
        out.violations.push("the ground station never heard that the camera was lost and came back".into());
    }
    if out.stray_reports > 0 {
        out.violations.push(format!("{} report(s) matched no heap", out.stray_reports));
    }
    if out.max_dist_m > max_dist + 0.5 {
        out.violations.push(format!("flew {:.1} m from the start; the bound is {max_dist:.0} m", out.max_dist_m));
    }
    // Clearance against the true surface, with 0.3 m for the camera's noise at survey range.
    let clear = f64::from(Params::default().get("TAL_MIN_CLEAR"));
    let clear = s.params.iter().find(|(n, _)| *n == "TAL_MIN_CLEAR").map_or(clear, |(_, v)| f64::from(*v));
    if out.min_clearance_m < clear - 0.3 {
        out.violations.push(format!(
            "came within {:.2} m of the surface below (TAL_MIN_CLEAR {clear:.1} m)",
            out.min_clearance_m
        ));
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
    for (r, truth) in h.reports.iter().zip(&h.truth_at_report_m3) {
        let e = (r.volume_m3 - truth) / truth;
        if e.abs() > 0.02 {
            violations.push(format!("heap {} at {:.1} s: {:+.2} % off its true volume", h.id, r.at_s, 100.0 * e));
        }
    }
    let truth = s.growth_m3_per_h.unwrap_or(0.0);
    match h.rates.last() {
        Some(r) if truth != 0.0 && ((r.m3_per_h - truth) / truth).abs() <= 0.05 => {}
        Some(r) => violations
            .push(format!("heap {}: rate {:+.2} +-{:.2} m3/h, truth {truth:+.2}", h.id, r.m3_per_h, r.sigma_m3_per_h)),
        None => violations.push(format!("heap {}: no change rate reported", h.id)),
    }
}

/// Checks one setpoint against the truth at the moment it was sent. A condition that changed less
/// than the companion can know ago (link latency and timeout, one setpoint period) is not held
/// against it; everything else is a violation.
fn check_setpoint(s: &Scenario, fc: &SimFc, at_us: u64, zero: bool, op: &Operator, period_s: f64) -> Option<String> {
    let notice_us = s.to_companion.latency_us + (period_s * 1e6) as u64 + 2 * STEP_US;
    let recent = op.changes_us.iter().any(|&c| at_us >= c && at_us - c <= notice_us);
    let link_notice_us = notice_us + 500_000;
    let link_down = s.to_companion.down_at(at_us) || s.to_fc.down_at(at_us);
    let link_recent = s.to_companion.outages_us.iter().any(|&(a, _)| at_us >= a && at_us - a <= link_notice_us);
    let mut why = Vec::new();
    if !fc.armed {
        why.push("disarmed");
    }
    // A hold (zero velocity) is harmless and is how a stop is made; only a move needs the survey on.
    if !op.survey_on && !zero {
        why.push("survey not enabled");
    }
    if !(fc.in_steering_mode() || zero && s.kind == Autopilot::Px4) {
        why.push("not in GUIDED/OFFBOARD");
    }
    if link_down && !link_recent {
        why.push("link down");
    }
    // Changes the companion could not have heard of yet are excused.
    let excused = (recent && !link_down) || (link_down && link_recent);
    if why.is_empty() || excused {
        return None;
    }
    let t = at_us.saturating_sub(EPOCH_US) as f64 * 1e-6;
    Some(format!("setpoint at {t:.2} s while {}", why.join(", ")))
}

/// How [`run_table`] flies its scenarios.
#[derive(Debug, Clone, Copy, Default)]
pub struct TableOptions<'a> {
    /// Print the companion's and the FC's log as it goes.
    pub verbose: bool,
    /// Record the flight into this folder (one scenario and one autopilot).
    pub record: Option<&'a std::path::Path>,
    /// Every random thing seeded with this instead of the scenario's own seed.
    pub seed: Option<u64>,
}

/// Flies `names` for each of `kinds` and writes the table `talus sitl` prints; fails naming the
/// scenarios that failed.
pub fn run_table(
    names: &[&str],
    kinds: &[Autopilot],
    opts: &TableOptions<'_>,
    out: &mut dyn std::io::Write,
) -> anyhow::Result<()> {
    let TableOptions { verbose, record, seed } = *opts;
    writeln!(
        out,
        "{:<10} {:<9} {:>4} {:>10} {:>10} {:>8} {:>8} {:>9} {:>6}  result",
        "scenario", "autopilot", "heap", "truth m3", "measured", "error %", "sigma %", "report s", "max m"
    )?;
    let mut failed = Vec::new();
    for &name in names {
        for &kind in kinds {
            let mut s = scenario(name, kind).ok_or_else(|| anyhow::anyhow!("no scenario {name}"))?;
            if let Some(seed) = seed {
                s.seed = seed;
            }
            let t0 = std::time::Instant::now();
            let log = |l: &str| {
                if verbose {
                    eprintln!("    {l}");
                }
            };
            let o = run_with(&s, log, |opts| opts.record = record.map(|r| r.to_path_buf()))?;
            let wall = t0.elapsed().as_secs_f64();
            for h in &o.heaps {
                let (m, sg, t) =
                    h.reports.first().map_or((f64::NAN, f64::NAN, f64::NAN), |r| (r.volume_m3, r.sigma_m3, r.at_s));
                if s.monitor_s > 0.0 {
                    let worst = h
                        .reports
                        .iter()
                        .zip(&h.truth_at_report_m3)
                        .map(|(r, v)| 100.0 * (r.volume_m3 - v) / v)
                        .fold(0.0f64, |a, e| if e.abs() > a.abs() { e } else { a });
                    let (rate, rs) = h.rates.last().map_or((f64::NAN, f64::NAN), |r| (r.m3_per_h, r.sigma_m3_per_h));
                    let truth = s.growth_m3_per_h.unwrap_or(f64::NAN);
                    writeln!(
                        out,
                        "{:<10} {:<9} {:>4} {:>10.3} {:>10.3} {:>+8.2} {:>8.2} {:>9.1} {:>6.1}  monitored: {} measurements, worst {worst:+.2} %, rate {rate:+.2} +-{rs:.2} m3/h (truth {truth:+.2}, {:+.2} %)",
                        o.name,
                        o.kind.key(),
                        h.id,
                        h.truth_at_report_m3.first().copied().unwrap_or(f64::NAN),
                        m,
                        100.0 * (m - h.truth_at_report_m3.first().copied().unwrap_or(f64::NAN)) / h.truth_m3,
                        100.0 * sg / h.truth_m3,
                        t,
                        o.max_dist_m,
                        h.reports.len(),
                        100.0 * (rate - truth) / truth
                    )?;
                    continue;
                }
                writeln!(
                    out,
                    "{:<10} {:<9} {:>4} {:>10.3} {:>10.3} {:>+8.2} {:>8.2} {:>9.1} {:>6.1}  {}",
                    o.name,
                    o.kind.key(),
                    h.id,
                    h.truth_m3,
                    m,
                    100.0 * (m - h.truth_m3) / h.truth_m3,
                    100.0 * sg / h.truth_m3,
                    t,
                    o.max_dist_m,
                    if h.reports.len() == 1 {
                        "reported once"
                    } else if h.reports.is_empty() {
                        "not reported"
                    } else {
                        "REPORTED TWICE"
                    }
                )?;
            }
            let extra = [
                o.takeover_stop_s.map(|d| format!("setpoints stopped {:.2} s after the takeover was seen", d)),
                o.link_drop_stop_s.map(|d| format!("setpoints stopped {:.2} s into the outage", d)),
            ];
            if let Some(w) = o.stops.iter().max_by(|a, b| a.after_1s_ms.total_cmp(&b.after_1s_ms)) {
                writeln!(
                    out,
                    "{:<20} {} stop(s); slowest to halt: {:.2} m/s at {:.2} s, {:.2} m/s one second later",
                    "",
                    o.stops.len(),
                    w.speed_ms,
                    w.at_s,
                    w.after_1s_ms
                )?;
            }
            if o.min_clearance_m.is_finite() {
                writeln!(out, "{:<20} closest to the true surface below: {:.2} m", "", o.min_clearance_m)?;
            }
            for e in extra.iter().flatten() {
                writeln!(out, "{:<20} {e}", "")?;
            }
            writeln!(
                out,
                "{:<20} {} setpoints, {} frames, {:.1} s simulated after the start in {wall:.1} s wall: {}",
                "",
                o.setpoints,
                o.frames,
                o.last_report_s.unwrap_or(f64::NAN),
                if o.passed() { "PASS".to_string() } else { format!("FAIL: {}", o.violations.join("; ")) }
            )?;
            if !o.passed() {
                failed.push(format!("{name}/{}", kind.key()));
            }
        }
    }
    if !failed.is_empty() {
        anyhow::bail!("SITL scenarios failed: {}", failed.join(", "));
    }
    writeln!(out, "all scenarios passed")?;
    Ok(())
}
