//! The survey state machine, sans-IO with time passed in: wait -> centre -> measure -> report ->
//! next heap, and the safety gate every setpoint goes through.
//!
//! Safety, in one place (`permit`): a setpoint that moves the vehicle goes out only while the FC is
//! armed, in its steering mode (ArduPilot GUIDED, PX4 OFFBOARD), the operator has the survey enabled,
//! the last perception is fresh, the link is alive and the FC's local position is known; speed is
//! bounded, and so is the distance from where the survey started. A zero-velocity setpoint needs the
//! same except the steering mode, and only on PX4, which must see setpoints streaming before the
//! operator may switch to OFFBOARD. The companion never arms, takes off or changes the mode. When the
//! mode leaves GUIDED/OFFBOARD while we were steering and the link was up, the pilot took over: the
//! survey switches itself off and waits for the operator to start it again. A mode change during a
//! link outage (an FC failsafe) pauses the survey instead.

use super::vehicle::{Autopilot, LocalPosition};

/// Tunables (the MAVLink parameters of `params`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GuidanceConfig {
    /// Camera height above ground to hold, metres.
    pub target_height_m: f64,
    pub max_speed_ms: f64,
    pub max_vz_ms: f64,
    /// Centred when the heap centroid is this close, metres.
    pub centre_tol_m: f64,
    pub height_tol_m: f64,
    /// Frames fused per measurement.
    pub frames: usize,
    /// Largest distance from where the survey started, metres.
    pub max_dist_m: f64,
    /// A heap unseen this long: hold; this long: give up.
    pub lost_hold_s: f64,
    pub lost_giveup_s: f64,
    /// Perception older than this is stale.
    pub perception_max_age_s: f64,
    /// No frame from the FC for this long: the link is down.
    pub link_max_age_s: f64,
    /// Proportional gains, 1/s.
    pub gain_xy: f64,
    pub gain_z: f64,
    /// Slower than this (m/s) counts as hovering for a measurement.
    pub still_ms: f64,
    /// Monitor: after measuring a heap, stay over it, keep measuring and report its change rate.
    pub monitor: bool,
    /// The change rate is fitted over the measurements of the last this many seconds.
    pub monitor_window_s: f64,
}

impl Default for GuidanceConfig {
    fn default() -> Self {
        Self {
            target_height_m: 6.0,
            max_speed_ms: 1.5,
            max_vz_ms: 0.7,
            centre_tol_m: 0.3,
            height_tol_m: 0.4,
            frames: 5,
            max_dist_m: 30.0,
            lost_hold_s: 1.0,
            lost_giveup_s: 5.0,
            perception_max_age_s: 0.5,
            link_max_age_s: 0.5,
            gain_xy: 0.6,
            gain_z: 0.8,
            still_ms: 0.25,
            monitor: false,
            monitor_window_s: 300.0,
        }
    }
}

/// What the companion knows at a tick.
#[derive(Debug, Clone, Copy)]
pub struct Inputs {
    pub now_us: u64,
    pub autopilot: Option<Autopilot>,
    pub armed: bool,
    pub steering_mode: bool,
    pub link_alive: bool,
    pub survey_enabled: bool,
    /// Fresh local position (None when stale or never seen).
    pub position: Option<LocalPosition>,
    /// Yaw, radians (for PX4's local-frame velocities and heap positions).
    pub yaw_rad: f64,
    /// Rangefinder height above ground (tilt-corrected), when fresh.
    pub range_height_m: Option<f64>,
    /// The mode and arming above come from a heartbeat heard since the link last came back.
    pub state_confirmed: bool,
}

/// A velocity setpoint in the heading frame (forward, right, down), m/s; yaw rate always 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setpoint {
    pub vel_frd_ms: [f64; 3],
}

impl Setpoint {
    pub const HOLD: Setpoint = Setpoint { vel_frd_ms: [0.0, 0.0, 0.0] };
    pub fn is_zero(&self) -> bool {
        self.vel_frd_ms.iter().all(|v| *v == 0.0)
    }
}

/// Why no (moving) setpoint may go out.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Block {
    SurveyOff,
    LinkDown,
    NotArmed,
    NotSteeringMode,
    PerceptionStale,
    NoPosition,
    /// The link is back but no heartbeat since: mode and arming are unknown.
    AwaitingHeartbeat,
}

impl Block {
    pub fn describe(self) -> &'static str {
        match self {
            Block::SurveyOff => "survey off",
            Block::LinkDown => "link to the FC down",
            Block::NotArmed => "not armed",
            Block::NotSteeringMode => "not in GUIDED/OFFBOARD",
            Block::PerceptionStale => "no fresh camera frame",
            Block::NoPosition => "no local position from the FC",
            Block::AwaitingHeartbeat => "waiting for the FC's heartbeat after the link came back",
        }
    }
}

/// Where the survey is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    Off,
    Wait,
    /// Flying by local position toward a heap seen earlier, now out of view.
    Transit,
    Centre,
    Measure,
    Lost,
}

impl Phase {
    pub fn name(self) -> &'static str {
        match self {
            Phase::Off => "off",
            Phase::Wait => "waiting for a heap",
            Phase::Transit => "heading to a heap seen earlier",
            Phase::Centre => "centring",
            Phase::Measure => "measuring",
            Phase::Lost => "heap lost, holding",
        }
    }
}

/// A measured heap, as the report needs it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Report {
    pub heap: u32,
    pub volume_m3: f64,
    pub sigma_m3: f64,
    pub material: String,
    /// Where the heap is in the local frame (None when the FC gave no position).
    pub ned_m: Option<[f64; 2]>,
    pub at_us: u64,
    /// Monitoring: the change rate over the window and its 1-sigma, m^3/h (from the second
    /// measurement of the heap on).
    /// `heap` or `pit`, its footprint (m^2) and highest point above (pit: deepest below) the ground (m).
    #[serde(default = "heap_kind")]
    pub kind: String,
    #[serde(default)]
    pub footprint_m2: f64,
    #[serde(default)]
    pub max_height_m: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rate_m3_per_h: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rate_sigma_m3_per_h: Option<f64>,
}

fn heap_kind() -> String {
    "heap".into()
}

/// What a step asks of the companion.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Output {
    pub setpoint: Option<Setpoint>,
    /// STATUSTEXT lines (INFO unless they say otherwise).
    pub texts: Vec<String>,
    /// The survey switched itself off (pilot took over): clear the enable parameter.
    pub disable_survey: bool,
    /// Keep this frame's mask id for the measurement (the target, in view and steady).
    pub collect: Option<u16>,
    /// Throw away frames collected so far (the hover broke).
    pub discard: bool,
}

#[derive(Debug, Clone)]
struct Target {
    heap: u32,
    offset_m: [f64; 2],
    ned_m: Option<[f64; 2]>,
    footprint_m2: f64,
    seen_us: u64,
    in_view: bool,
    /// Monitoring: (time, volume, sigma) of each measurement, and the trend last announced with its
    /// rate, sigma and time.
    series: Vec<(u64, f64, f64)>,
    announced: Option<(&'static str, f64, f64, u64)>,
}

/// The survey state machine.
#[derive(Debug, Clone)]
pub struct Guidance {
    pub cfg: GuidanceConfig,
    phase: Phase,
    target: Option<Target>,
    /// Heaps measured or given up: local position and footprint.
    done: Vec<([f64; 2], f64)>,
    /// Heaps seen (local position, footprint, wholly in view when last placed, heap number), not yet
    /// done. A heap keeps its number from its first sighting to its report.
    known: Vec<([f64; 2], f64, bool, u32)>,
    /// Transit goal and when the transit began.
    transit: Option<([f64; 2], u64)>,
    next_heap: u32,
    collected: usize,
    start_ned: Option<[f64; 2]>,
    /// Latest perception: time, camera height.
    seen_at_us: Option<u64>,
    height_m: Option<f64>,
    /// We sent a setpoint in the steering mode recently, with the link up (for takeover detection).
    steering: bool,
    link_was_down: bool,
    was_enabled: bool,
    announced_idle: bool,
    last_block: Option<Block>,
    block_since: Option<(Block, u64)>,
    announced_measuring: Option<u32>,
}

impl Guidance {
    pub fn new(cfg: GuidanceConfig) -> Self {
        Self {
            cfg,
            phase: Phase::Off,
            target: None,
            done: Vec::new(),
            known: Vec::new(),
            transit: None,
            next_heap: 1,
            collected: 0,
            start_ned: None,
            seen_at_us: None,
            height_m: None,
            steering: false,
            link_was_down: false,
            was_enabled: false,
            announced_idle: false,
            last_block: None,
            block_since: None,
            announced_measuring: None,
        }
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    pub fn frames_collected(&self) -> usize {
        self.collected
    }

    fn perception_fresh(&self, now_us: u64) -> bool {
        self.seen_at_us.is_some_and(|t| (now_us.saturating_sub(t) as f64) * 1e-6 <= self.cfg.perception_max_age_s)
    }

    /// The safety gate for a setpoint that moves the vehicle.
    pub fn permit(&self, i: &Inputs) -> Result<(), Block> {
        if !i.survey_enabled {
            return Err(Block::SurveyOff);
        }
        if !i.link_alive {
            return Err(Block::LinkDown);
        }
        if !i.state_confirmed {
            return Err(Block::AwaitingHeartbeat);
        }
        if !i.armed {
            return Err(Block::NotArmed);
        }
        if !i.steering_mode {
            return Err(Block::NotSteeringMode);
        }
        if !self.perception_fresh(i.now_us) {
            return Err(Block::PerceptionStale);
        }
        if i.position.is_none() {
            return Err(Block::NoPosition);
        }
        Ok(())
    }

    /// The gate for a zero-velocity setpoint: as `permit`, except that PX4 may (must) see them before
    /// OFFBOARD is entered.
    pub fn permit_hold(&self, i: &Inputs) -> Result<(), Block> {
        match self.permit(i) {
            Err(Block::NotSteeringMode) if i.autopilot == Some(Autopilot::Px4) => Ok(()),
            Err(Block::NoPosition) => Ok(()),
            other => other,
        }
    }

    /// A new perception (already converted by `perception::perceive`).
    pub fn on_perception(&mut self, i: &Inputs, p: &super::perception::Perception) -> Output {
        let mut out = Output::default();
        self.seen_at_us = Some(p.at_us);
        self.height_m = p.height_m;
        if self.phase == Phase::Off {
            return out;
        }
        let now = i.now_us;
        self.remember(p);
        match self.phase {
            Phase::Wait | Phase::Transit => {
                if let Some(t) = self.pick(i, p) {
                    out.texts.push(format!("talus: centring on heap {} ({:.1} m away)", t.heap, norm(t.offset_m)));
                    self.target = Some(t);
                    self.phase = Phase::Centre;
                    self.transit = None;
                    self.announced_idle = false;
                } else if self.phase == Phase::Transit {
                    let arrived = self.transit.zip(i.position).is_some_and(|((g, _), pos)| {
                        norm([g[0] - f64::from(pos.ned_m[0]), g[1] - f64::from(pos.ned_m[1])]) < 1.0
                    });
                    let since = self.transit.map_or(now, |t| t.1);
                    if arrived && now.saturating_sub(since) as f64 * 1e-6 > self.cfg.lost_giveup_s {
                        if let Some((g, _)) = self.transit.take() {
                            self.known.retain(|k| norm([k.0[0] - g[0], k.0[1] - g[1]]) > 1.0);
                        }
                        out.texts.push("talus: no heap where one was seen; dropped it".into());
                        self.phase = Phase::Wait;
                    }
                } else if let Some(goal) = self.nearest_known(i) {
                    let d = i.position.map_or(0.0, |pos| {
                        norm([goal[0] - f64::from(pos.ned_m[0]), goal[1] - f64::from(pos.ned_m[1])])
                    });
                    out.texts.push(format!("talus: heading to a heap seen earlier ({d:.1} m)"));
                    self.transit = Some((goal, now));
                    self.phase = Phase::Transit;
                } else if !self.announced_idle && !p.heaps.is_empty() {
                    self.announced_idle = true;
                    out.texts.push(format!("talus: every heap seen is measured ({}); holding", self.done.len()));
                }
            }
            Phase::Centre | Phase::Measure | Phase::Lost => {
                let found = self.find_target(p);
                if let (Some(seen), Some(t)) = (found, self.target.as_mut()) {
                    t.offset_m = seen.offset_m;
                    t.ned_m = seen.ned_m.or(t.ned_m);
                    t.footprint_m2 = seen.footprint_m2;
                    t.seen_us = p.at_us;
                    t.in_view = seen.in_view;
                    if self.phase == Phase::Lost {
                        out.texts.push(format!("talus: heap {} found again", t.heap));
                        self.phase = Phase::Centre;
                    }
                    let steady = self.steady(i, self.phase == Phase::Measure);
                    match (self.phase, steady) {
                        (Phase::Centre, true) => {
                            self.phase = Phase::Measure;
                            self.collected = 1;
                            out.collect = Some(seen.mask_id);
                            let heap = self.target.as_ref().map_or(0, |t| t.heap);
                            // Once per heap: a hover that breaks and restarts is no news.
                            if self.announced_measuring != Some(heap) {
                                self.announced_measuring = Some(heap);
                                out.texts.push(format!("talus: measuring heap {heap} ({} frames)", self.cfg.frames));
                            }
                        }
                        (Phase::Measure, true) if self.collected < self.cfg.frames => {
                            self.collected += 1;
                            out.collect = Some(seen.mask_id);
                        }
                        (Phase::Measure, false) => {
                            self.phase = Phase::Centre;
                            self.collected = 0;
                            out.discard = true;
                        }
                        _ => {}
                    }
                } else if let Some(t) = &self.target {
                    let unseen_s = now.saturating_sub(t.seen_us) as f64 * 1e-6;
                    if self.phase == Phase::Measure {
                        self.collected = 0;
                        out.discard = true;
                        self.phase = Phase::Centre;
                    }
                    if unseen_s > self.cfg.lost_giveup_s {
                        out.texts.push(format!("talus: heap {} lost for {unseen_s:.0} s; giving up on it", t.heap));
                        if let Some(ned) = t.ned_m {
                            let fp = t.footprint_m2;
                            self.mark_done(ned, fp);
                        }
                        self.target = None;
                        self.phase = Phase::Wait;
                    } else if unseen_s > self.cfg.lost_hold_s && self.phase != Phase::Lost {
                        out.texts.push(format!("talus: heap {} out of sight; holding", t.heap));
                        self.phase = Phase::Lost;
                    }
                }
            }
            Phase::Off => {}
        }
        out
    }

    /// True when the collected frames are enough to measure.
    pub fn ready_to_measure(&self) -> bool {
        self.phase == Phase::Measure && self.collected >= self.cfg.frames
    }

    /// The measurement of the collected frames came back: report it and move on (monitoring: stay and
    /// measure again, with the change rate so far).
    pub fn on_measured(
        &mut self,
        now_us: u64,
        kind: &str,
        volume_m3: f64,
        sigma_m3: f64,
        material: &str,
    ) -> (Output, Option<Report>) {
        let mut out = Output::default();
        let report = |t: &Target, rate: Option<(f64, f64)>| Report {
            heap: t.heap,
            volume_m3,
            sigma_m3,
            material: material.to_string(),
            ned_m: t.ned_m,
            at_us: now_us,
            kind: kind.to_string(),
            footprint_m2: t.footprint_m2,
            max_height_m: 0.0,
            rate_m3_per_h: rate.map(|x| x.0),
            rate_sigma_m3_per_h: rate.map(|x| x.1),
        };
        if self.cfg.monitor {
            let window_us = (self.cfg.monitor_window_s * 1e6) as u64;
            let Some(t) = self.target.as_mut() else { return (out, None) };
            t.series.push((now_us, volume_m3, sigma_m3));
            t.series.retain(|p| now_us.saturating_sub(p.0) <= window_us);
            let pts: Vec<(f64, f64, f64)> =
                t.series.iter().map(|&(at, v, s)| (at.saturating_sub(t.series[0].0) as f64 / 3.6e9, v, s)).collect();
            let rate = talus_measure::site::history::rate(&pts);
            if t.announced.is_none() {
                out.texts
                    .push(format!("heap {}: {:.2} m3 +-{:.2} {}; monitoring", t.heap, volume_m3, sigma_m3, material));
                t.announced = Some(("steady", 0.0, f64::INFINITY, now_us));
            }
            if let (Some((r, rs)), Some((trend0, r0, rs0, at0))) = (rate, t.announced)
                && pts.len() >= 3
            {
                let trend = if r.abs() <= 2.0 * rs {
                    "steady"
                } else if r > 0.0 {
                    "growing"
                } else {
                    "shrinking"
                };
                // News: the trend turned, or the rate moved beyond 2 sigma and 20 % (at most every 10 s).
                let moved = (r - r0).abs() > 2.0 * rs.hypot(rs0.min(1e12)) && (r - r0).abs() > 0.2 * r0.abs();
                if trend != trend0 || (moved && trend != "steady" && now_us.saturating_sub(at0) >= 10_000_000) {
                    out.texts.push(format!("{kind} {}: {trend} {r:+.2} m3/h +-{rs:.2}", t.heap));
                    t.announced = Some((trend, r, rs, now_us));
                }
            }
            let r = report(t, rate);
            self.collected = 0;
            return (out, Some(r));
        }
        let Some(t) = self.target.take() else { return (out, None) };
        let r = report(&t, None);
        out.texts.push(format!("{kind} {}: {:.2} m3 +-{:.2} {}", t.heap, volume_m3, sigma_m3, material));
        if let Some(ned) = t.ned_m {
            self.mark_done(ned, t.footprint_m2);
        }
        self.collected = 0;
        self.phase = Phase::Wait;
        (out, Some(r))
    }

    /// The measurement failed (no ground, too few frames): drop the frames and try again.
    pub fn on_measure_failed(&mut self, why: &str) -> Output {
        self.collected = 0;
        if self.phase == Phase::Measure {
            self.phase = Phase::Centre;
        }
        Output {
            texts: vec![format!("talus: measurement failed ({why}); retrying")],
            discard: true,
            ..Output::default()
        }
    }

    /// The periodic step (the setpoint rate): the setpoint to send, if any, and state texts.
    pub fn tick(&mut self, i: &Inputs) -> Output {
        let mut out = Output::default();
        // Survey switched on or off by the operator.
        if i.survey_enabled && !self.was_enabled {
            self.phase = Phase::Wait;
            self.target = None;
            self.transit = None;
            self.collected = 0;
            self.start_ned = i.position.map(|p| [f64::from(p.ned_m[0]), f64::from(p.ned_m[1])]);
            self.announced_idle = false;
            out.texts.push("talus: survey started".into());
        } else if !i.survey_enabled && self.was_enabled {
            if self.phase != Phase::Off {
                out.texts.push("talus: survey stopped".into());
            }
            self.phase = Phase::Off;
            self.target = None;
            self.collected = 0;
            out.discard = true;
            self.start_ned = None;
        }
        self.was_enabled = i.survey_enabled;
        if !i.link_alive {
            self.link_was_down = true;
        }
        // Takeover: the mode left GUIDED/OFFBOARD under us while the link was up.
        if self.steering && i.link_alive && i.state_confirmed && !i.steering_mode && i.survey_enabled {
            self.steering = false;
            if self.link_was_down {
                out.texts.push("talus: mode changed during link loss; survey paused".into());
            } else {
                out.texts.push("talus: pilot took over; survey stopped (start it again to resume)".into());
                out.disable_survey = true;
                self.phase = Phase::Off;
                self.target = None;
                self.collected = 0;
                out.discard = true;
                self.was_enabled = false;
                return out;
            }
        }
        if self.start_ned.is_none() && i.survey_enabled {
            self.start_ned = i.position.map(|p| [f64::from(p.ned_m[0]), f64::from(p.ned_m[1])]);
        }
        let sp = self.command(i, &mut out);
        let moving = sp.is_some_and(|s| !s.is_zero());
        let gate = if moving { self.permit(i) } else { self.permit_hold(i) };
        let allowed = gate.is_ok();
        // Say why setpoints stopped, so a quiet vehicle is explained: once a reason has lasted a
        // second (a frame that comes late now and then is not worth a message on the ground station).
        let blocked = if sp.is_some() { gate.err() } else { None };
        match blocked {
            Some(b) => {
                let since = match self.block_since {
                    Some((prev, t)) if prev == b => t,
                    _ => i.now_us,
                };
                self.block_since = Some((b, since));
                if i.now_us.saturating_sub(since) >= 1_000_000 && self.last_block != Some(b) {
                    out.texts.push(format!("talus: setpoints held: {}", b.describe()));
                    self.last_block = Some(b);
                }
            }
            None => {
                self.block_since = None;
                if self.last_block.take().is_some() {
                    out.texts.push("talus: setpoints resumed".into());
                }
            }
        }
        if let Some(s) = sp
            && allowed
        {
            out.setpoint = Some(s);
            if i.steering_mode {
                self.steering = true;
                self.link_was_down = false;
            }
        } else if sp.is_some() && !allowed && self.permit_hold(i).is_ok() {
            // The move is not allowed (no position, say) but holding is.
            out.setpoint = Some(Setpoint::HOLD);
        }
        if !i.steering_mode && i.link_alive && i.state_confirmed {
            self.steering = false;
        }
        out
    }

    /// The setpoint guidance wants now (before the gate).
    fn command(&mut self, i: &Inputs, out: &mut Output) -> Option<Setpoint> {
        if self.phase == Phase::Off || !i.survey_enabled {
            return None;
        }
        let vz = self.vertical(i);
        let hold = Setpoint { vel_frd_ms: [0.0, 0.0, vz] };
        if self.phase == Phase::Transit {
            let (Some((goal, _)), Some(p)) = (self.transit, i.position) else { return Some(hold) };
            let d_ned = [goal[0] - f64::from(p.ned_m[0]), goal[1] - f64::from(p.ned_m[1])];
            let off = talus_data::geometry::ned_to_heading(d_ned, i.yaw_rad);
            let v = self.bounded(i, self.approach(off));
            return Some(Setpoint { vel_frd_ms: [v[0], v[1], vz] });
        }
        let Some(t) = &self.target else { return Some(hold) };
        if matches!(self.phase, Phase::Lost | Phase::Wait) {
            return Some(hold);
        }
        // Heading-frame offset, advanced by how far we moved since the frame.
        let mut off = t.offset_m;
        if let Some(p) = i.position {
            let dt = i.now_us.saturating_sub(t.seen_us) as f64 * 1e-6;
            let v = talus_data::geometry::ned_to_heading([f64::from(p.vel_ms[0]), f64::from(p.vel_ms[1])], i.yaw_rad);
            off = [off[0] - v[0] * dt, off[1] - v[1] * dt];
        }
        let mut v = self.approach(off);
        if let (Some(_), Some(start)) = (i.position, self.start_ned) {
            let target_ned = t.ned_m;
            if target_ned.is_some_and(|tn| norm([tn[0] - start[0], tn[1] - start[1]]) > self.cfg.max_dist_m) {
                let heap = t.heap;
                out.texts.push(format!(
                    "talus: heap {heap} lies beyond {:.0} m from the start; skipped",
                    self.cfg.max_dist_m
                ));
                if let Some(tn) = target_ned {
                    let fp = t.footprint_m2;
                    self.mark_done(tn, fp);
                }
                self.target = None;
                self.phase = Phase::Wait;
                return Some(hold);
            }
            v = self.bounded(i, v);
        }
        Some(Setpoint { vel_frd_ms: [v[0], v[1], vz] })
    }

    /// Proportional approach to a heading-frame offset, speed-limited, with a deadband.
    fn approach(&self, off: [f64; 2]) -> [f64; 2] {
        let d = norm(off);
        if d < 0.3 * self.cfg.centre_tol_m {
            return [0.0, 0.0];
        }
        let s = (self.cfg.gain_xy * d).min(self.cfg.max_speed_ms) / d;
        [off[0] * s, off[1] * s]
    }

    /// The distance bound from where the survey started: no outward motion within 1 m of it.
    fn bounded(&self, i: &Inputs, v: [f64; 2]) -> [f64; 2] {
        let (Some(p), Some(start)) = (i.position, self.start_ned) else { return v };
        let r = [f64::from(p.ned_m[0]) - start[0], f64::from(p.ned_m[1]) - start[1]];
        let dist = norm(r);
        if dist <= self.cfg.max_dist_m - 1.0 {
            return v;
        }
        let u = talus_data::geometry::ned_to_heading([r[0] / dist, r[1] / dist], i.yaw_rad);
        let outward = v[0] * u[0] + v[1] * u[1];
        if outward > 0.0 { [v[0] - outward * u[0], v[1] - outward * u[1]] } else { v }
    }

    /// Climb or descend toward the target height above ground (camera ground plane first, rangefinder
    /// second); 0 when neither is known.
    fn vertical(&self, i: &Inputs) -> f64 {
        let h = if self.perception_fresh(i.now_us) { self.height_m.or(i.range_height_m) } else { i.range_height_m };
        let Some(h) = h else { return 0.0 };
        let e = h - self.cfg.target_height_m;
        if e.abs() < 0.05 {
            return 0.0;
        }
        (self.cfg.gain_z * e).clamp(-self.cfg.max_vz_ms, self.cfg.max_vz_ms)
    }

    fn steady(&self, i: &Inputs, already: bool) -> bool {
        let Some(t) = &self.target else { return false };
        let tol = if already { 1.5 * self.cfg.centre_tol_m } else { self.cfg.centre_tol_m };
        let centred = norm(t.offset_m) < tol;
        let height_ok = self.height_m.is_some_and(|h| (h - self.cfg.target_height_m).abs() < self.cfg.height_tol_m);
        let still =
            i.position.is_some_and(|p| f64::from(p.vel_ms[0]).hypot(f64::from(p.vel_ms[1])) < self.cfg.still_ms);
        centred && height_ok && still && t.in_view
    }

    /// Adds this frame's heaps to the map of heaps seen; a sighting wholly in view replaces one that
    /// was not (a half-seen heap's centroid sits off its centre).
    fn remember(&mut self, p: &super::perception::Perception) {
        for h in &p.heaps {
            let Some(n) = h.ned_m else { continue };
            if self.is_done(Some(n), h.footprint_m2) {
                continue;
            }
            let r = match_radius(h.footprint_m2);
            // A half-seen heap's centroid can sit far off: match generously while either sighting was
            // partial.
            let partial = |k: &([f64; 2], f64, bool, u32)| if h.in_view && k.2 { 1.0 } else { 2.0 };
            match self
                .known
                .iter_mut()
                .find(|k| norm([k.0[0] - n[0], k.0[1] - n[1]]) < partial(k) * r.max(match_radius(k.1)))
            {
                Some(k) => {
                    if h.in_view || !k.2 {
                        *k = (n, h.footprint_m2, h.in_view, k.3);
                    }
                }
                None => {
                    self.known.push((n, h.footprint_m2, h.in_view, self.next_heap));
                    self.next_heap += 1;
                }
            }
        }
    }

    /// The nearest heap seen earlier and not yet done, within the distance bound.
    fn nearest_known(&self, i: &Inputs) -> Option<[f64; 2]> {
        let pos = i.position?;
        let here = [f64::from(pos.ned_m[0]), f64::from(pos.ned_m[1])];
        self.known
            .iter()
            .filter(|k| !self.is_done(Some(k.0), k.1))
            .filter(|k| self.start_ned.is_none_or(|s| norm([k.0[0] - s[0], k.0[1] - s[1]]) <= self.cfg.max_dist_m))
            .map(|k| k.0)
            .min_by(|a, b| norm([a[0] - here[0], a[1] - here[1]]).total_cmp(&norm([b[0] - here[0], b[1] - here[1]])))
    }

    /// A heap measured (or given up): never picked again, and the map forgets it.
    fn mark_done(&mut self, ned: [f64; 2], footprint_m2: f64) {
        self.done.push((ned, footprint_m2));
        let r = 1.5 * match_radius(footprint_m2);
        self.known.retain(|k| norm([k.0[0] - ned[0], k.0[1] - ned[1]]) > r.max(match_radius(k.1)));
    }

    fn is_done(&self, ned: Option<[f64; 2]>, footprint_m2: f64) -> bool {
        let Some(n) = ned else { return false };
        self.done.iter().any(|(d, fp)| norm([d[0] - n[0], d[1] - n[1]]) < match_radius(fp.max(footprint_m2)))
    }

    /// The nearest heap in view not yet measured.
    fn pick(&mut self, i: &Inputs, p: &super::perception::Perception) -> Option<Target> {
        let best = p
            .heaps
            .iter()
            .filter(|h| !self.is_done(h.ned_m, h.footprint_m2))
            // Unplaced (no local position, e.g. just after a link outage), a heap cannot be told apart
            // from one already measured: once any is done, wait for the position.
            .filter(|h| h.ned_m.is_some() || self.done.is_empty())
            .min_by(|a, b| norm(a.offset_m).total_cmp(&norm(b.offset_m)))?;
        let _ = i;
        let known = best.ned_m.and_then(|n| {
            self.known
                .iter()
                .filter(|k| norm([k.0[0] - n[0], k.0[1] - n[1]]) < 2.0 * match_radius(k.1.max(best.footprint_m2)))
                .min_by(|a, b| norm([a.0[0] - n[0], a.0[1] - n[1]]).total_cmp(&norm([b.0[0] - n[0], b.0[1] - n[1]])))
                .map(|k| k.3)
        });
        let heap = known.unwrap_or_else(|| {
            self.next_heap += 1;
            self.next_heap - 1
        });
        Some(Target {
            heap,
            offset_m: best.offset_m,
            ned_m: best.ned_m,
            footprint_m2: best.footprint_m2,
            seen_us: p.at_us,
            in_view: best.in_view,
            series: Vec::new(),
            announced: None,
        })
    }

    /// The target among this frame's heaps: nearest to where it was (local frame when known, else the
    /// heading-frame offset), within a radius that grows with its size.
    fn find_target<'a>(&self, p: &'a super::perception::Perception) -> Option<&'a super::perception::SeenHeap> {
        let t = self.target.as_ref()?;
        p.heaps
            .iter()
            .map(|h| {
                let d = match (t.ned_m, h.ned_m) {
                    (Some(a), Some(b)) => norm([a[0] - b[0], a[1] - b[1]]),
                    _ => norm([t.offset_m[0] - h.offset_m[0], t.offset_m[1] - h.offset_m[1]]),
                };
                // The centroid of a heap cut by the image border moves as more of it comes into view.
                let partial = if t.in_view && h.in_view { 1.0 } else { 2.0 };
                (d, h, partial * match_radius(t.footprint_m2.max(h.footprint_m2)))
            })
            .filter(|(d, _, r)| d < r)
            .map(|(d, h, _)| (d, h))
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .map(|(_, h)| h)
    }
}

fn norm(v: [f64; 2]) -> f64 {
    v[0].hypot(v[1])
}

/// Two sightings within this distance are the same heap: a third of its diameter, at least 1 m.
pub fn match_radius(footprint_m2: f64) -> f64 {
    (0.6 * footprint_m2.max(0.0).sqrt()).max(1.0)
}

/// A report as one line of a summary: `heap 1: 4.128 m3 +- 0.097 gravel`.
pub fn report_line(r: &Report) -> String {
    format!("heap {}: {:.3} m3 +- {:.3} {}", r.heap, r.volume_m3, r.sigma_m3, r.material)
}
