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

use crate::perception::{Perception, SeenHeap};
use crate::pile_map::PileMap;
use crate::vehicle::{Autopilot, LocalPosition};
use talus_core::ObjectKind;
use talus_data::Micros;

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
    /// Never closer than this to any surface seen below or ahead, metres.
    pub min_clear_m: f64,
    /// Highest camera height above the ground to climb to, metres.
    pub max_alt_m: f64,
    /// A heap not measured this long after it became the target is given up, seconds.
    pub centre_timeout_s: f64,
    /// Climb to fit a pile in view up to this multiple of the clearance height (the depth noise
    /// grows with the square of the range); a pile that needs more is covered by a pattern.
    pub fit_climb: f64,
    /// A coverage pattern not flown within this long is given up, seconds.
    pub pattern_timeout_s: f64,
    /// Overlap of neighbouring frames in a pattern, along and across its lines.
    pub pattern_overlap: f64,
    /// Piles too large to climb to fit are covered by a pattern (else: climbed over up to
    /// `max_alt_m`, then skipped).
    pub pattern: bool,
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
            min_clear_m: 2.0,
            max_alt_m: 30.0,
            centre_timeout_s: 60.0,
            fit_climb: 2.0,
            pattern_timeout_s: 300.0,
            pattern_overlap: 0.6,
            pattern: false,
        }
    }
}

/// What the companion knows at a tick.
#[derive(Debug, Clone, Copy)]
pub struct Inputs {
    pub now: Micros,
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
    /// The FC flies a multicopter (the only vehicles Talus steers).
    pub copter: bool,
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
    /// The camera's and the rangefinder's distance to the surface below disagree beyond their noise:
    /// one of them is wrong, and the hold height cannot be trusted.
    SensorsDisagree,
    /// The FC flies something other than a multicopter.
    NotACopter,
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
            Block::SensorsDisagree => "camera and rangefinder disagree on the distance below",
            Block::NotACopter => "the vehicle is not a multicopter; Talus steers copters only",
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
    /// Flying a coverage pattern over a pile larger than the view, a frame at each stop.
    Pattern,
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
            Phase::Pattern => "flying a pattern over a pile larger than the view",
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
    #[serde(rename = "at_us")]
    pub at: Micros,
    /// Monitoring: the change rate over the window and its 1-sigma, m^3/h (from the second
    /// measurement of the heap on).
    /// `heap` or `pit`, its footprint (m^2) and highest point above (pit: deepest below) the ground (m).
    #[serde(default)]
    pub kind: ObjectKind,
    #[serde(default)]
    pub footprint_m2: f64,
    #[serde(default)]
    pub max_height_m: f64,
    /// Mass and its 1-sigma, tonnes, when the material (so its density) is known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mass_t: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mass_sigma_t: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rate_m3_per_h: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rate_sigma_m3_per_h: Option<f64>,
}

/// A measurement of the target, as guidance reports it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measured<'a> {
    pub kind: ObjectKind,
    pub volume_m3: f64,
    pub sigma_m3: f64,
    /// The material's name, or empty.
    pub material: &'a str,
    /// The mass, when the density is known (a heap of a known material).
    pub tonnage: Option<talus_measure::measure::Tonnage>,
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
    /// Keep this whole frame, with the pose of its capture, for the pattern's mosaic.
    pub pattern_shot: bool,
}

/// The heap being centred over, measured, or looked for again.
#[derive(Debug, Clone)]
struct Target {
    heap: u32,
    offset_m: [f64; 2],
    ned_m: Option<[f64; 2]>,
    footprint_m2: f64,
    seen: Micros,
    in_view: bool,
    /// Its highest point above the ground, m.
    top_m: f64,
    /// When it became the target (the time bound on centring and measuring).
    since: Micros,
    /// A camera height it needs to be wholly in view (it was not at the height held), m.
    fit_height_m: Option<f64>,
    /// The box of its footprint in local NED, as last seen.
    extent_ned_m: Option<[[f64; 2]; 2]>,
    /// Since when it has been centred on at the height now held, cut by the border (the fit is judged
    /// after a while even if its moving centroid is never caught).
    cut_since: Option<Micros>,
    /// Monitoring: each measurement in the window, and the trend last announced.
    series: Vec<Sample>,
    announced: Option<Trend>,
}

/// One measurement of a monitored heap.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Sample {
    at: Micros,
    volume_m3: f64,
    sigma_m3: f64,
}

/// A trend said on the ground station: its word, the rate and sigma (m^3/h) and when.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Trend {
    word: &'static str,
    rate: f64,
    sigma: f64,
    at: Micros,
}

/// Where the survey is, with what each step needs.
#[derive(Debug, Clone)]
enum State {
    Off,
    Wait,
    /// Flying by local position toward a heap seen earlier, now out of view.
    Transit {
        goal_ned_m: [f64; 2],
        since: Micros,
    },
    Centre {
        target: Target,
    },
    Measure {
        target: Target,
        collected: usize,
    },
    Lost {
        target: Target,
    },
    Pattern {
        target: Target,
        pattern: Pattern,
    },
}

/// How a pattern's stop is being held: the last velocity seen (for the acceleration), and since when
/// the vehicle has been steady, and still, there (None: not now).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Settling {
    last_vel: Option<TimedVelocity>,
    accel_ms2: f64,
    steady_since: Option<Micros>,
    still_since: Option<Micros>,
}

/// A horizontal velocity (north, east; m/s) and when it was seen.
#[derive(Debug, Clone, Copy, PartialEq)]
struct TimedVelocity {
    at: Micros,
    vel_ms: [f64; 2],
}

/// A pattern's shot waits for the vehicle as still as a hover and accelerating less than this, m/s^2
/// (a lean of 3 degrees)...
const PATTERN_MAX_ACCEL_MS2: f64 = 0.5;
/// ...for this long, seconds, before the frame's exposure (longer than the camera's latency and
/// the telemetry's period, so the pose at the exposure is of a vehicle that was not braking)...
const PATTERN_SETTLE_S: f64 = 0.3;
/// ...or merely as still as a hover for this long, seconds (gusts that keep it swaying).
const PATTERN_STILL_WAIT_S: f64 = 3.0;

/// A coverage pattern: lines across the pile's extent so far, a frame at each stop.
#[derive(Debug, Clone)]
struct Pattern {
    /// The box of the pile in local NED, grown as more of it comes into view (its map's box).
    extent_ned_m: [[f64; 2]; 2],
    /// The pile's footprint, cell by cell, as the views saw it: the stops go where it is (boxed:
    /// the other states are a few words).
    map: Box<PileMap>,
    /// The lines follow the heading held when the pattern began, radians.
    yaw_rad: f64,
    /// The view's footprint (forward, right) per metre of camera height.
    view_per_m: [f64; 2],
    /// The camera's height above the yard held over the whole pattern: `TAL_HEIGHT_M` above the
    /// pile's top as seen when the pattern began (a mapping flight's constant height over its highest
    /// point), within `TAL_MAX_ALT`. Held at the clearance height above the yard, the views over
    /// the pile's top would span a few metres and barely overlap, and the mosaic could not be
    /// registered. The clearance to what is seen still raises it.
    alt_m: f64,
    /// The range the grid is laid out for: from that height down to half the pile's top, about
    /// where a cone's flanks hold most of its volume (laid out for the ground, the views over the
    /// pile would barely overlap; for the top, the pattern would take twice as many stops). Fixed:
    /// a grid that moved would never be done.
    grid_height_m: f64,
    /// Where frames were taken, local NED.
    shots_ned_m: Vec<[f64; 2]>,
    /// The stop being flown to; None once the extent is covered.
    next_ned_m: Option<[f64; 2]>,
    /// How long the vehicle has been settling at the stop being flown to.
    settling: Settling,
    since: Micros,
}

impl State {
    fn phase(&self) -> Phase {
        match self {
            State::Off => Phase::Off,
            State::Wait => Phase::Wait,
            State::Transit { .. } => Phase::Transit,
            State::Centre { .. } => Phase::Centre,
            State::Measure { .. } => Phase::Measure,
            State::Lost { .. } => Phase::Lost,
            State::Pattern { .. } => Phase::Pattern,
        }
    }

    fn target(&self) -> Option<&Target> {
        match self {
            State::Centre { target }
            | State::Measure { target, .. }
            | State::Lost { target }
            | State::Pattern { target, .. } => Some(target),
            _ => None,
        }
    }

    fn target_mut(&mut self) -> Option<&mut Target> {
        match self {
            State::Centre { target }
            | State::Measure { target, .. }
            | State::Lost { target }
            | State::Pattern { target, .. } => Some(target),
            _ => None,
        }
    }

    /// The target, taken out (the state becomes `Wait`).
    fn take_target(&mut self) -> Option<Target> {
        match std::mem::replace(self, State::Wait) {
            State::Centre { target }
            | State::Measure { target, .. }
            | State::Lost { target }
            | State::Pattern { target, .. } => Some(target),
            other => {
                *self = other;
                None
            }
        }
    }

    /// Back to centring (the hover broke): the frames collected so far are no good.
    fn back_to_centre(&mut self) {
        if let State::Measure { target, .. } = std::mem::replace(self, State::Wait) {
            *self = State::Centre { target };
        }
    }
}

/// A heap seen and not yet measured: where, how big, whether wholly in view when last placed, and
/// the number it keeps from its first sighting to its report.
#[derive(Debug, Clone, Copy, PartialEq)]
struct KnownHeap {
    ned_m: [f64; 2],
    footprint_m2: f64,
    in_view: bool,
    number: u32,
}

/// A heap measured or given up: never picked again.
#[derive(Debug, Clone, PartialEq)]
struct DoneHeap {
    ned_m: [f64; 2],
    footprint_m2: f64,
    /// A pattern's pile: its map's cells, local NED, and their side. A sighting of a pile larger than
    /// the view has its centroid wherever the view cut it, far from the first sighting's, and at its
    /// flank even beyond the toe the map drew (the view's ground fit tilts under a cut pile): a heap
    /// is this pile when its centroid lies on these cells or most of its box does.
    cells_ned_m: Vec<[f64; 2]>,
    cell_m: f64,
}

impl DoneHeap {
    fn covers(&self, n: [f64; 2], footprint_m2: f64, extent_ned_m: Option<[[f64; 2]; 2]>) -> bool {
        if norm(sub(self.ned_m, n)) < match_radius(self.footprint_m2.max(footprint_m2)) {
            return true;
        }
        if self.cells_ned_m.is_empty() {
            return false;
        }
        // Within `reach` of a cell's centre on both axes.
        let on_pile = |q: [f64; 2], reach: f64| {
            self.cells_ned_m.iter().any(|c| (c[0] - q[0]).abs() <= reach && (c[1] - q[1]).abs() <= reach)
        };
        if on_pile(n, self.cell_m) {
            return true;
        }
        // Half the box on the pile's cells grown by a cell and a half: a fragment of its skirt
        // (lower than the map's raised cells, drift since) lies there; a neighbour beside it has
        // at most its near edge there.
        let Some([lo, hi]) = extent_ned_m else { return false };
        const N: u32 = 8;
        let at = |a: f64, b: f64, k: u32| a + (b - a) * (f64::from(k) + 0.5) / f64::from(N);
        let hits = (0..N)
            .flat_map(|i| (0..N).map(move |j| [at(lo[0], hi[0], i), at(lo[1], hi[1], j)]))
            .filter(|q| on_pile(*q, 2.0 * self.cell_m))
            .count();
        2 * hits >= (N * N) as usize
    }
}

/// What the gate last said about why setpoints stopped, and since when.
#[derive(Debug, Clone, Copy, Default)]
struct GateNews {
    last_block: Option<Block>,
    block_since: Option<(Block, Micros)>,
}

/// The survey state machine.
#[derive(Debug, Clone)]
pub struct Guidance {
    pub cfg: GuidanceConfig,
    state: State,
    done: Vec<DoneHeap>,
    known: Vec<KnownHeap>,
    next_heap: u32,
    start_ned: Option<[f64; 2]>,
    /// Latest perception: when, and the camera height it gave.
    seen_at: Option<Micros>,
    height_m: Option<f64>,
    /// Latest perception: the highest surface in view (m above the ground) and the distance straight
    /// down to the surface, with its 1-sigma.
    top_m: Option<f64>,
    below: Option<(f64, f64)>,
    /// We sent a setpoint in the steering mode recently, with the link up (for takeover detection).
    steering: bool,
    link_was_down: bool,
    was_enabled: bool,
    announced_idle: bool,
    news: GateNews,
    announced_measuring: Option<u32>,
    /// The survey stopped while we steered: braking since then.
    brake_since: Option<Micros>,
}

impl Guidance {
    pub fn new(cfg: GuidanceConfig) -> Self {
        Self {
            cfg,
            state: State::Off,
            done: Vec::new(),
            known: Vec::new(),
            next_heap: 1,
            start_ned: None,
            seen_at: None,
            height_m: None,
            top_m: None,
            below: None,
            steering: false,
            link_was_down: false,
            was_enabled: false,
            announced_idle: false,
            news: GateNews::default(),
            announced_measuring: None,
            brake_since: None,
        }
    }

    pub fn phase(&self) -> Phase {
        self.state.phase()
    }

    pub fn frames_collected(&self) -> usize {
        match self.state {
            State::Measure { collected, .. } => collected,
            _ => 0,
        }
    }

    fn perception_fresh(&self, now: Micros) -> bool {
        self.seen_at.is_some_and(|t| now.secs_since(t) <= self.cfg.perception_max_age_s)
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
        if !i.copter {
            return Err(Block::NotACopter);
        }
        if !i.armed {
            return Err(Block::NotArmed);
        }
        if !i.steering_mode {
            return Err(Block::NotSteeringMode);
        }
        if !self.perception_fresh(i.now) {
            return Err(Block::PerceptionStale);
        }
        if i.position.is_none() {
            return Err(Block::NoPosition);
        }
        if self.sensors_disagree(i) {
            return Err(Block::SensorsDisagree);
        }
        Ok(())
    }

    /// The rangefinder and the camera's surface straight below differ by more than their noise, the
    /// geometry of a slope under a spot and a patch (0.5 m) and 5 % of the range allow.
    fn sensors_disagree(&self, i: &Inputs) -> bool {
        let (Some(r), Some((cam, cam_sigma))) = (i.range_height_m, self.below) else { return false };
        let range_sigma = 0.05 + 0.01 * r;
        (r - cam).abs() > 3.0 * cam_sigma.hypot(range_sigma) + 0.5 + 0.05 * r
    }

    /// The gate for a zero-velocity setpoint (a hold, a brake): the FC must be ours to hold: the link
    /// alive, its state confirmed, armed, and in its steering mode, except that PX4 may (must) see
    /// holds before OFFBOARD is entered. A stale camera or a missing position is a reason to hold, not
    /// to go silent: ArduCopter keeps flying the last velocity for GUID_TIMEOUT when nothing comes.
    pub fn permit_hold(&self, i: &Inputs) -> Result<(), Block> {
        if !i.link_alive {
            return Err(Block::LinkDown);
        }
        if !i.state_confirmed {
            return Err(Block::AwaitingHeartbeat);
        }
        if !i.copter {
            return Err(Block::NotACopter);
        }
        if !i.armed {
            return Err(Block::NotArmed);
        }
        if !i.steering_mode && i.autopilot != Some(Autopilot::Px4) {
            return Err(Block::NotSteeringMode);
        }
        Ok(())
    }

    /// A new perception (already converted by `perception::perceive`).
    pub fn on_perception(&mut self, i: &Inputs, p: &Perception) -> Output {
        let mut out = Output::default();
        self.seen_at = Some(p.at);
        self.height_m = p.height_m;
        self.top_m = p.top_m;
        self.below = p.below_m.map(|b| (b, p.below_sigma_m));
        if matches!(self.state, State::Off) {
            return out;
        }
        self.remember(p);
        match self.state {
            State::Wait | State::Transit { .. } => self.look_for_heap(i, p, &mut out),
            State::Centre { .. } | State::Measure { .. } | State::Lost { .. } => self.follow_target(i, p, &mut out),
            State::Pattern { .. } => self.follow_pattern(i, p, &mut out),
            State::Off => {}
        }
        out
    }

    /// Waiting or in transit: a heap in view becomes the target; else fly to one seen earlier.
    fn look_for_heap(&mut self, i: &Inputs, p: &Perception, out: &mut Output) {
        let now = i.now;
        if let Some(t) = self.pick(p) {
            out.texts.push(format!("talus: centring on heap {} ({:.1} m away)", t.heap, norm(t.offset_m)));
            self.state = State::Centre { target: t };
            self.announced_idle = false;
            return;
        }
        if let State::Transit { goal_ned_m: g, since } = self.state {
            let arrived = i.position.is_some_and(|pos| norm(sub(g, ned2(pos.ned_m))) < 1.0);
            if arrived && now.secs_since(since) > self.cfg.lost_giveup_s {
                self.known.retain(|k| norm([k.ned_m[0] - g[0], k.ned_m[1] - g[1]]) > 1.0);
                out.texts.push("talus: no heap where one was seen; dropped it".into());
                self.state = State::Wait;
            }
            return;
        }
        if let Some(goal) = self.nearest_known(i) {
            let d = i.position.map_or(0.0, |pos| norm(sub(goal, ned2(pos.ned_m))));
            out.texts.push(format!("talus: heading to a heap seen earlier ({d:.1} m)"));
            self.state = State::Transit { goal_ned_m: goal, since: now };
        } else if !self.announced_idle && !p.heaps.is_empty() {
            self.announced_idle = true;
            out.texts.push(format!("talus: every heap seen is measured ({}); holding", self.done.len()));
        }
    }

    /// Centring, measuring or lost: follow the target in this frame, or count how long it is unseen.
    fn follow_target(&mut self, i: &Inputs, p: &Perception, out: &mut Output) {
        let Some(seen) = self.state.target().and_then(|t| find_target(t, p)) else {
            self.target_unseen(i.now, out);
            return;
        };
        let Some(t) = self.state.target_mut() else { return };
        t.offset_m = seen.offset_m;
        t.ned_m = seen.ned_m.or(t.ned_m);
        t.footprint_m2 = seen.footprint_m2;
        t.seen = p.at;
        t.in_view = seen.in_view;
        t.top_m = seen.top_m;
        t.extent_ned_m = seen.extent_ned_m.or(t.extent_ned_m);
        let heap = t.heap;
        if matches!(self.state, State::Lost { .. })
            && let Some(target) = self.state.take_target()
        {
            out.texts.push(format!("talus: heap {heap} found again"));
            self.state = State::Centre { target };
        }
        if matches!(self.state, State::Centre { .. }) {
            self.fit_in_view(i, p, out);
            if matches!(self.state, State::Pattern { .. }) {
                return;
            }
        }
        let measuring = matches!(self.state, State::Measure { .. });
        let steady = self.state.target().is_some_and(|t| self.steady(i, t, measuring));
        match (&mut self.state, steady) {
            (State::Centre { .. }, true) => {
                if let State::Centre { target } = std::mem::replace(&mut self.state, State::Wait) {
                    self.state = State::Measure { target, collected: 1 };
                }
                out.collect = Some(seen.mask_id);
                // Once per heap: a hover that breaks and restarts is no news.
                if self.announced_measuring != Some(heap) {
                    self.announced_measuring = Some(heap);
                    out.texts.push(format!("talus: measuring heap {heap} ({} frames)", self.cfg.frames));
                }
            }
            (State::Measure { collected, .. }, true) if *collected < self.cfg.frames => {
                *collected += 1;
                out.collect = Some(seen.mask_id);
            }
            (State::Measure { .. }, false) => {
                self.state.back_to_centre();
                out.discard = true;
            }
            _ => {}
        }
    }

    /// A heap larger than the view: centred over it, at the height asked for, and it still reaches
    /// the image border. Climb by a quarter (at least a metre) and look again, while that stays
    /// within `fit_climb` times the clearance height and `max_alt_m` (the depth noise grows with the
    /// square of the range); beyond, cover it with a pattern at the clearance height.
    fn fit_in_view(&mut self, i: &Inputs, p: &Perception, out: &mut Output) {
        let (Some(h), required) = (self.height_m, self.required_height()) else { return };
        let (tol, max_alt) = (self.cfg.centre_tol_m, self.cfg.max_alt_m);
        let height_tol = self.cfg.height_tol_m;
        // Without patterns every pile is climbed over to fit, up to the height limit.
        let pattern = self.cfg.pattern;
        let climb_limit_m = if pattern { (self.cfg.fit_climb * self.clear_height()).min(max_alt) } else { max_alt };
        let Some(t) = self.state.target_mut() else { return };
        let at_height = (h - required).abs() <= height_tol;
        if t.in_view || !at_height {
            t.cut_since = None;
            return;
        }
        // A heap cut by the border has a centroid that moves as more of it comes into view: after
        // 20 s at height chasing it, it is centred enough to judge the fit.
        let since = *t.cut_since.get_or_insert(i.now);
        if norm(t.offset_m) >= 2.0 * tol && i.now.secs_since(since) < 20.0 {
            return;
        }
        t.cut_since = None;
        // Without patterns the last climb stops at the height limit, and only there is the pile skipped.
        let fit = (h * 1.25).max(h + 1.0);
        let fit = if pattern { fit } else { fit.min(max_alt) };
        if fit <= climb_limit_m + 1e-6 && required < max_alt - 1e-6 {
            if t.fit_height_m.is_none() {
                out.texts.push(format!("talus: heap {} is larger than the view; climbing to fit it", t.heap));
            }
            t.fit_height_m = Some(fit);
            return;
        }
        let heap = t.heap;
        // Where the surface stands clearly raised says where the pile is better than the mask, whose
        // toe bleeds into the noisy ground at range.
        match (p.raised_ned_m.or(t.extent_ned_m), p.view_m, i.position) {
            (Some(extent), Some(view), Some(_)) if h > 0.5 && pattern => {
                let view_per_m = [view[0] / h, view[1] / h];
                let top_m = t.top_m.max(self.top_m.unwrap_or(0.0)).max(0.0);
                let alt_m = (top_m + self.cfg.target_height_m).max(self.clear_height()).min(max_alt);
                let clear = (alt_m - top_m / 2.0).max(self.cfg.min_clear_m);
                // Cells of a tenth of the pile's smaller side, 0.5 to 2 m: a windrow's width is a dozen.
                let side = (extent[1][0] - extent[0][0]).min(extent[1][1] - extent[0][1]);
                let bound = self.start_ned.map(|s| {
                    let r = self.cfg.max_dist_m;
                    [[s[0] - r, s[1] - r], [s[0] + r, s[1] + r]]
                });
                let centre = [(extent[0][0] + extent[1][0]) / 2.0, (extent[0][1] + extent[1][1]) / 2.0];
                let mut map = PileMap::new((side / 10.0).clamp(0.5, 2.0), centre, bound);
                if p.raised_ned_m.is_none() || !map.vote(&p.footprint) {
                    map.assume_box(extent);
                }
                let extent = map.extent_ned_m().unwrap_or(extent);
                let mut pattern = Pattern {
                    extent_ned_m: extent,
                    map: Box::new(map),
                    yaw_rad: i.yaw_rad,
                    view_per_m,
                    alt_m,
                    grid_height_m: clear,
                    shots_ned_m: Vec::new(),
                    next_ned_m: None,
                    settling: Settling::default(),
                    since: i.now,
                };
                let stops = pattern_stops(&pattern, clear, self.cfg.pattern_overlap).len();
                // A stop takes its flight between stops and a few seconds to settle and capture.
                let spacing = view_per_m[0].min(view_per_m[1]) * clear * (1.0 - self.cfg.pattern_overlap);
                let expected_s = stops as f64 * (spacing / self.cfg.max_speed_ms + 4.0);
                if expected_s > self.cfg.pattern_timeout_s {
                    out.texts.push(format!(
                        "talus: heap {heap} needs a pattern of {stops} frames (~{expected_s:.0} s, TAL_PATTERN_S {:.0} s); skipped",
                        self.cfg.pattern_timeout_s
                    ));
                    self.give_up_target();
                    return;
                }
                out.texts.push(format!(
                    "talus: heap {heap} is larger than the view; flying a pattern over it ({stops} frames so far)"
                ));
                pattern.next_ned_m = next_stop(
                    &pattern,
                    i.position.map(|q| ned2(q.ned_m)),
                    self.cfg.pattern_overlap,
                    self.start_ned,
                    self.cfg.max_dist_m,
                );
                if let Some(mut target) = self.state.take_target() {
                    target.fit_height_m = None;
                    self.state = State::Pattern { target, pattern };
                }
            }
            _ if !pattern => {
                out.texts.push(format!(
                    "talus: heap {heap} does not fit in view below {max_alt:.0} m (TAL_MAX_ALT); skipped"
                ));
                self.give_up_target();
            }
            _ => {
                out.texts.push(format!(
                    "talus: heap {heap} does not fit in view below {climb_limit_m:.0} m, and no pattern can be flown without a position; skipped"
                ));
                self.give_up_target();
            }
        }
    }

    /// Flying a pattern: grow the extent by what this frame shows of the pile; at a stop, steady,
    /// keep the frame and pick the next stop.
    fn follow_pattern(&mut self, i: &Inputs, p: &Perception, out: &mut Output) {
        let max_reach = self.cfg.max_dist_m;
        let start = self.start_ned;
        let height_ok = self.height_error(i).is_some_and(|e| e.abs() < 2.0 * self.cfg.height_tol_m);
        let still = i.position.is_some_and(|q| {
            f64::from(q.vel_ms[0]).hypot(f64::from(q.vel_ms[1])) < self.cfg.still_ms
                && f64::from(q.vel_ms[2]).abs() < self.cfg.still_ms
        });
        // A frame whose ground plane is not the yard under the vehicle (a view filled by the pile's
        // flank, fitted as ground) says nothing about where the pile ends.
        let level_ground = match (p.height_m, i.position) {
            (Some(h), Some(q)) => {
                let alt = -f64::from(q.ned_m[2]);
                (h - alt).abs() < 0.5 + 0.05 * alt
            }
            _ => false,
        };
        let State::Pattern { pattern, target } = &mut self.state else { return };
        let changed = level_ground && pattern.map.vote(&p.footprint);
        if changed && let Some(e) = pattern.map.extent_ned_m() {
            pattern.extent_ned_m = e;
        }
        let here = i.position.map(|q| ned2(q.ned_m));
        let at_stop = match (pattern.next_ned_m, here) {
            (Some(n), Some(h)) => norm(sub(n, h)) < 0.5,
            _ => false,
        };
        // A shot waits until the vehicle has settled at the stop, and takes a frame exposed after
        // that: arriving, it brakes leaning up to 20 degrees while it slows through the hover
        // threshold, and a frame then is placed by a pose interpolated across that swing (at 11 m,
        // a degree is 0.2 m on the ground), which registration can only partly undo (the SITL's
        // `big-pile` took frames leaning 18 degrees so).
        let mut st = pattern.settling;
        if let Some(q) = i.position {
            let vel_ms = [f64::from(q.vel_ms[0]), f64::from(q.vel_ms[1])];
            match st.last_vel {
                Some(l) if i.now.secs_since(l.at) >= 0.05 => {
                    st.accel_ms2 = (vel_ms[0] - l.vel_ms[0]).hypot(vel_ms[1] - l.vel_ms[1]) / i.now.secs_since(l.at);
                    st.last_vel = Some(TimedVelocity { at: i.now, vel_ms });
                }
                Some(_) => {}
                None => st.last_vel = Some(TimedVelocity { at: i.now, vel_ms }),
            }
        }
        let here_ok = at_stop && height_ok && still;
        let since = |ok: bool, t: Option<Micros>| (here_ok && ok).then(|| t.unwrap_or(i.now));
        st.steady_since = since(st.last_vel.is_some() && st.accel_ms2 < PATTERN_MAX_ACCEL_MS2, st.steady_since);
        st.still_since = since(true, st.still_since);
        pattern.settling = st;
        let after = |t: Option<Micros>, s: f64| t.is_some_and(|t| p.at.0 >= t.0 + (s * 1e6) as u64);
        let settled = after(st.steady_since, PATTERN_SETTLE_S) || after(st.still_since, PATTERN_STILL_WAIT_S);
        let shot = settled && p.height_m.is_some();
        if shot {
            if let Some(h) = here {
                pattern.shots_ned_m.push(h);
            }
            out.pattern_shot = true;
        }
        if shot || changed {
            pattern.next_ned_m = next_stop(pattern, here, self.cfg.pattern_overlap, start, max_reach);
        }
        // Done by this shot, or by the map shrinking onto the stops already shot.
        if (shot || changed) && pattern.next_ned_m.is_none() {
            out.texts.push(format!(
                "talus: heap {}: pattern flown, {} frames; measuring the mosaic",
                target.heap,
                pattern.shots_ned_m.len()
            ));
        }
    }

    /// Where the target lies in the local frame, as its measurement placed it (a mosaic's pile).
    pub fn place_target(&mut self, ned_m: [f64; 2]) {
        if let Some(t) = self.state.target_mut() {
            t.ned_m = Some(ned_m);
        }
    }

    /// The pattern is flown: its frames are ready for the mosaic.
    pub fn pattern_complete(&self) -> bool {
        matches!(&self.state, State::Pattern { pattern, .. } if pattern.next_ned_m.is_none() && pattern.shots_ned_m.len() >= 2)
    }

    /// The pattern's pile as far as it was seen: its box in local NED.
    pub fn pattern_extent(&self) -> Option<[[f64; 2]; 2]> {
        match &self.state {
            State::Pattern { pattern, .. } => Some(pattern.extent_ned_m),
            _ => None,
        }
    }

    /// The mosaic of a pattern is refused (too few frames aligned, no pile in it): give the pile up,
    /// saying why.
    pub fn on_pattern_failed(&mut self, why: &str) -> Output {
        let heap = self.state.target().map_or(0, |t| t.heap);
        self.give_up_target();
        Output {
            texts: vec![format!("talus: heap {heap}: mosaic refused ({why}); giving up on it")],
            discard: true,
            ..Output::default()
        }
    }

    /// The target is not in this frame: a hover breaks; unseen for long, hold; longer, give up.
    fn target_unseen(&mut self, now: Micros, out: &mut Output) {
        if matches!(self.state, State::Measure { .. }) {
            self.state.back_to_centre();
            out.discard = true;
        }
        let Some(t) = self.state.target() else { return };
        let unseen_s = now.secs_since(t.seen);
        if unseen_s > self.cfg.lost_giveup_s {
            out.texts.push(format!("talus: heap {} lost for {unseen_s:.0} s; giving up on it", t.heap));
            self.give_up_target();
        } else if unseen_s > self.cfg.lost_hold_s && !matches!(self.state, State::Lost { .. }) {
            out.texts.push(format!("talus: heap {} out of sight; holding", t.heap));
            if let Some(target) = self.state.take_target() {
                self.state = State::Lost { target };
            }
        }
    }

    /// True when the collected frames are enough to measure.
    pub fn ready_to_measure(&self) -> bool {
        matches!(self.state, State::Measure { collected, .. } if collected >= self.cfg.frames)
    }

    /// The measurement of the collected frames came back: report it and move on (monitoring: stay and
    /// measure again, with the change rate so far).
    pub fn on_measured(&mut self, now: Micros, m: &Measured<'_>) -> (Output, Option<Report>) {
        let Measured { kind, volume_m3, sigma_m3, material, tonnage } = *m;
        let mut out = Output::default();
        let report = |t: &Target, rate: Option<(f64, f64)>| Report {
            heap: t.heap,
            volume_m3,
            sigma_m3,
            material: material.to_string(),
            ned_m: t.ned_m,
            at: now,
            kind,
            footprint_m2: t.footprint_m2,
            max_height_m: 0.0,
            mass_t: tonnage.map(|t| t.mass_t),
            mass_sigma_t: tonnage.map(|t| t.sigma_t),
            rate_m3_per_h: rate.map(|x| x.0),
            rate_sigma_m3_per_h: rate.map(|x| x.1),
        };
        // A pattern's pile is measured once: monitoring holds over a heap the view takes in whole.
        if self.cfg.monitor && !matches!(self.state, State::Pattern { .. }) {
            let window_us = (self.cfg.monitor_window_s * 1e6) as u64;
            let Some(t) = self.state.target_mut() else { return (out, None) };
            t.series.push(Sample { at: now, volume_m3, sigma_m3 });
            t.series.retain(|p| now.within_us(p.at, window_us));
            let t0 = t.series[0].at;
            let pts: Vec<(f64, f64, f64)> =
                t.series.iter().map(|p| (p.at.us_since(t0) as f64 / 3.6e9, p.volume_m3, p.sigma_m3)).collect();
            let rate = talus_measure::site::history::rate(&pts);
            if t.announced.is_none() {
                out.texts.push(format!("{}; monitoring", report_text(m, t.heap)));
                t.announced = Some(Trend { word: "steady", rate: 0.0, sigma: f64::INFINITY, at: now });
            }
            if let (Some(r), Some(last)) = (rate, t.announced)
                && pts.len() >= 3
                && let Some(news) = trend_news(kind, t.heap, r, last, now)
            {
                out.texts.push(news.0);
                t.announced = Some(news.1);
            }
            let r = report(t, rate);
            if let State::Measure { collected, .. } = &mut self.state {
                *collected = 0;
            }
            return (out, Some(r));
        }
        let pile = self.pattern_pile();
        let Some(t) = self.state.take_target() else { return (out, None) };
        let r = report(&t, None);
        out.texts.push(report_text(m, t.heap));
        if let Some(ned) = t.ned_m {
            self.mark_done(DoneHeap { ned_m: ned, footprint_m2: t.footprint_m2, ..pile });
        }
        self.state = State::Wait;
        (out, Some(r))
    }

    /// The measurement failed (no ground, too few frames): drop the frames and try again.
    pub fn on_measure_failed(&mut self, why: &str) -> Output {
        self.state.back_to_centre();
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
            self.brake_since = None;
            self.state = State::Wait;
            self.start_ned = i.position.map(|p| ned2(p.ned_m));
            self.announced_idle = false;
            out.texts.push("talus: survey started".into());
        } else if !i.survey_enabled && self.was_enabled {
            if !matches!(self.state, State::Off) {
                out.texts.push("talus: survey stopped".into());
            }
            self.state = State::Off;
            out.discard = true;
            self.start_ned = None;
            // We may have been moving the vehicle: hold it until it is still.
            if self.steering {
                self.brake_since = Some(i.now);
            }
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
                self.state = State::Off;
                out.discard = true;
                self.was_enabled = false;
                return out;
            }
        }
        if self.start_ned.is_none() && i.survey_enabled {
            self.start_ned = i.position.map(|p| ned2(p.ned_m));
        }
        let wanted = self.command(i, &mut out);
        let (setpoint, blocked) = match wanted {
            Some(s) if !s.is_zero() => match self.permit(i) {
                Ok(()) => (Some(s), None),
                // The move is not allowed (a stale camera, no position) but holding is: brake.
                Err(b) => (self.permit_hold(i).ok().map(|()| Setpoint::HOLD), Some(b)),
            },
            Some(s) => match self.permit_hold(i) {
                Ok(()) => (Some(s), None),
                Err(b) => (None, Some(b)),
            },
            None if self.braking(i) => (Some(Setpoint::HOLD), None),
            None => (None, None),
        };
        // Say why setpoints stopped or only hold, so a quiet vehicle is explained.
        self.explain_gate(i.now, blocked, &mut out);
        if let Some(s) = setpoint {
            out.setpoint = Some(s);
            if i.steering_mode {
                self.steering = true;
                self.link_was_down = false;
            }
        }
        if !i.steering_mode && i.link_alive && i.state_confirmed {
            self.steering = false;
        }
        out
    }

    /// After the survey stopped while we steered: hold until the vehicle is still (and at least a
    /// second), as long as the FC is ours to hold; a pilot who takes over or disarms ends it at once.
    fn braking(&mut self, i: &Inputs) -> bool {
        let Some(since) = self.brake_since else { return false };
        let still = i.position.is_some_and(|p| f64::from(p.vel_ms[0]).hypot(f64::from(p.vel_ms[1])) < 0.1);
        let done = (still && i.now.secs_since(since) >= 1.0) || i.now.secs_since(since) > 10.0;
        if done || self.permit_hold(i).is_err() || !i.steering_mode {
            self.brake_since = None;
            return false;
        }
        true
    }

    /// A reason for holding is said once it has lasted a second (a frame that comes late now and then
    /// is not worth a message on the ground station), and the resumption once.
    fn explain_gate(&mut self, now: Micros, blocked: Option<Block>, out: &mut Output) {
        let n = &mut self.news;
        match blocked {
            Some(b) => {
                let since = match n.block_since {
                    Some((prev, t)) if prev == b => t,
                    _ => now,
                };
                n.block_since = Some((b, since));
                if now.us_since(since) >= 1_000_000 && n.last_block != Some(b) {
                    out.texts.push(format!("talus: setpoints held: {}", b.describe()));
                    n.last_block = Some(b);
                }
            }
            None => {
                n.block_since = None;
                if n.last_block.take().is_some() {
                    out.texts.push("talus: setpoints resumed".into());
                }
            }
        }
    }

    /// The setpoint guidance wants now (before the gate).
    fn command(&mut self, i: &Inputs, out: &mut Output) -> Option<Setpoint> {
        if matches!(self.state, State::Off) || !i.survey_enabled {
            return None;
        }
        if let Some(why) = self.target_overdue(i.now) {
            out.texts.push(why);
            self.give_up_target();
        }
        let height_error = self.height_error(i);
        let vz = self.vertical(height_error);
        let hold = Setpoint { vel_frd_ms: [0.0, 0.0, vz] };
        let t = match &self.state {
            State::Transit { goal_ned_m, .. } => {
                let Some(p) = i.position else { return Some(hold) };
                let off = talus_data::geometry::ned_to_heading(sub(*goal_ned_m, ned2(p.ned_m)), i.yaw_rad);
                let v = climb_first(self.bounded(i, self.approach(off)), height_error);
                return Some(Setpoint { vel_frd_ms: [v[0], v[1], vz] });
            }
            State::Pattern { pattern, .. } => {
                let (Some(p), Some(next)) = (i.position, pattern.next_ned_m) else { return Some(hold) };
                let off = talus_data::geometry::ned_to_heading(sub(next, ned2(p.ned_m)), i.yaw_rad);
                let v = climb_first(self.bounded(i, self.approach(off)), height_error);
                return Some(Setpoint { vel_frd_ms: [v[0], v[1], vz] });
            }
            State::Centre { target } | State::Measure { target, .. } => target,
            State::Off | State::Wait | State::Lost { .. } => return Some(hold),
        };
        if t.top_m + self.cfg.min_clear_m > self.cfg.max_alt_m {
            out.texts.push(format!(
                "talus: heap {} needs {:.0} m of height to keep {:.0} m clear of its top (TAL_MAX_ALT {:.0} m); skipped",
                t.heap,
                t.top_m + self.cfg.min_clear_m,
                self.cfg.min_clear_m,
                self.cfg.max_alt_m
            ));
            self.give_up_target();
            return Some(hold);
        }
        // Heading-frame offset, advanced by how far we moved since the frame.
        let mut off = t.offset_m;
        if let Some(p) = i.position {
            let dt = i.now.secs_since(t.seen);
            let v = talus_data::geometry::ned_to_heading([f64::from(p.vel_ms[0]), f64::from(p.vel_ms[1])], i.yaw_rad);
            off = [off[0] - v[0] * dt, off[1] - v[1] * dt];
        }
        let mut v = self.approach(off);
        if let (Some(_), Some(start)) = (i.position, self.start_ned) {
            if let Some(tn) = t.ned_m.filter(|tn| norm(sub(*tn, start)) > self.cfg.max_dist_m) {
                out.texts.push(format!(
                    "talus: heap {} lies beyond {:.0} m from the start; skipped",
                    t.heap, self.cfg.max_dist_m
                ));
                let fp = t.footprint_m2;
                self.mark_done(DoneHeap { ned_m: tn, footprint_m2: fp, cells_ned_m: Vec::new(), cell_m: 0.0 });
                self.state = State::Wait;
                return Some(hold);
            }
            v = self.bounded(i, v);
        }
        let v = climb_first(v, height_error);
        Some(Setpoint { vel_frd_ms: [v[0], v[1], vz] })
    }

    /// The target, if it has been the target longer than the time bound (and is not being monitored
    /// after its first measurement): the STATUSTEXT saying so.
    fn target_overdue(&self, now: Micros) -> Option<String> {
        let t = self.state.target()?;
        if let State::Pattern { pattern, .. } = &self.state {
            let bound = self.cfg.pattern_timeout_s;
            return (now.secs_since(pattern.since) > bound).then(|| {
                format!(
                    "talus: heap {}: pattern not flown within {bound:.0} s ({} frames); giving up on it",
                    t.heap,
                    pattern.shots_ned_m.len()
                )
            });
        }
        let monitoring = self.cfg.monitor && !t.series.is_empty();
        let late = now.secs_since(t.since) > self.cfg.centre_timeout_s;
        (late && !monitoring).then(|| {
            format!("talus: heap {} not measured within {:.0} s; giving up on it", t.heap, self.cfg.centre_timeout_s)
        })
    }

    /// The target is given up: it is never picked again.
    fn give_up_target(&mut self) {
        let pile = self.pattern_pile();
        if let Some(t) = self.state.take_target()
            && let Some(ned) = t.ned_m
        {
            self.mark_done(DoneHeap { ned_m: ned, footprint_m2: t.footprint_m2, ..pile });
        }
        self.state = State::Wait;
    }

    /// The pile a pattern mapped (no cells outside a pattern).
    fn pattern_pile(&self) -> DoneHeap {
        let (cells_ned_m, cell_m) = match &self.state {
            State::Pattern { pattern, .. } => (pattern.map.pile_ned_m(), pattern.map.cell_m()),
            _ => (Vec::new(), 0.0),
        };
        DoneHeap { ned_m: [0.0; 2], footprint_m2: 0.0, cells_ned_m, cell_m }
    }

    /// The camera height to hold above the ground: the target height, raised to clear the highest
    /// surface in view by `min_clear_m` and to fit the target in view (flying a pattern: its
    /// height over the pile's top), at most `max_alt_m`.
    fn required_height(&self) -> f64 {
        let h = self.clear_height();
        if let State::Pattern { pattern, .. } = &self.state {
            return h.max(pattern.alt_m).min(self.cfg.max_alt_m);
        }
        self.state.target().and_then(|t| t.fit_height_m).map_or(h, |f| h.max(f)).min(self.cfg.max_alt_m)
    }

    /// The target height, raised to clear the highest surface in view (not counting a climb to fit).
    fn clear_height(&self) -> f64 {
        let h = self.cfg.target_height_m;
        self.top_m.map_or(h, |top| h.max(top + self.cfg.min_clear_m)).min(self.cfg.max_alt_m)
    }

    /// How far above (positive) or below (negative) the height to hold the vehicle is, metres: the
    /// camera's ground plane against the required height, and, straight below, the rangefinder
    /// against the clearance (which can only ask to climb: it sees heap tops as well as the ground).
    /// Without a fresh frame only the rangefinder speaks.
    fn height_error(&self, i: &Inputs) -> Option<f64> {
        let camera = self.height_m.filter(|_| self.perception_fresh(i.now)).map(|h| h - self.required_height());
        match (camera, i.range_height_m) {
            (Some(c), Some(r)) => Some(c.min(r - self.cfg.min_clear_m)),
            (Some(c), None) => Some(c),
            // No ground from the camera: the target height above whatever is below.
            (None, Some(r)) => Some(r - self.cfg.target_height_m.max(self.cfg.min_clear_m)),
            (None, None) => None,
        }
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
    fn vertical(&self, error_m: Option<f64>) -> f64 {
        let Some(e) = error_m else { return 0.0 };
        if e.abs() < 0.05 {
            return 0.0;
        }
        (self.cfg.gain_z * e).clamp(-self.cfg.max_vz_ms, self.cfg.max_vz_ms)
    }

    fn steady(&self, i: &Inputs, t: &Target, already: bool) -> bool {
        let tol = if already { 1.5 * self.cfg.centre_tol_m } else { self.cfg.centre_tol_m };
        let centred = norm(t.offset_m) < tol;
        // At the height asked for; or, wholly in view already, anywhere between the clearance height
        // and a climb to fit that is no longer needed.
        let tol_h = self.cfg.height_tol_m;
        let height_ok = self.height_m.is_some_and(|h| {
            (h - self.required_height()).abs() < tol_h
                || (t.in_view && h > self.clear_height() - tol_h && h < self.required_height() + tol_h)
        });
        // As for centring, a hover already under way may wobble a little more before it is broken:
        // a gust should not throw away the frames collected.
        let still_ms = if already { 1.5 * self.cfg.still_ms } else { self.cfg.still_ms };
        let still = i.position.is_some_and(|p| f64::from(p.vel_ms[0]).hypot(f64::from(p.vel_ms[1])) < still_ms);
        centred && height_ok && still && t.in_view
    }

    /// Adds this frame's heaps to the map of heaps seen; a sighting wholly in view replaces one that
    /// was not (a half-seen heap's centroid sits off its centre).
    fn remember(&mut self, p: &Perception) {
        for h in &p.heaps {
            let Some(n) = h.ned_m else { continue };
            if self.is_done(Some(n), h.footprint_m2, h.extent_ned_m) {
                continue;
            }
            let r = match_radius(h.footprint_m2);
            // A half-seen heap's centroid can sit far off: match generously while either sighting was
            // partial.
            let partial = |k: &KnownHeap| if h.in_view && k.in_view { 1.0 } else { 2.0 };
            let sighting = KnownHeap { ned_m: n, footprint_m2: h.footprint_m2, in_view: h.in_view, number: 0 };
            match self
                .known
                .iter_mut()
                .find(|k| norm(sub(k.ned_m, n)) < partial(k) * r.max(match_radius(k.footprint_m2)))
            {
                Some(k) if h.in_view || !k.in_view => *k = KnownHeap { number: k.number, ..sighting },
                Some(_) => {}
                None => {
                    self.known.push(KnownHeap { number: self.next_heap, ..sighting });
                    self.next_heap += 1;
                }
            }
        }
    }

    /// The nearest heap seen earlier and not yet done, within the distance bound.
    fn nearest_known(&self, i: &Inputs) -> Option<[f64; 2]> {
        let here = ned2(i.position?.ned_m);
        self.known
            .iter()
            .filter(|k| !self.is_done(Some(k.ned_m), k.footprint_m2, None))
            .filter(|k| self.start_ned.is_none_or(|s| norm(sub(k.ned_m, s)) <= self.cfg.max_dist_m))
            .map(|k| k.ned_m)
            .min_by(|a, b| norm(sub(*a, here)).total_cmp(&norm(sub(*b, here))))
    }

    /// A heap measured (or given up): never picked again, and the map forgets it.
    fn mark_done(&mut self, d: DoneHeap) {
        let r = 1.5 * match_radius(d.footprint_m2);
        self.known.retain(|k| {
            norm(sub(k.ned_m, d.ned_m)) > r.max(match_radius(k.footprint_m2))
                && !d.covers(k.ned_m, k.footprint_m2, None)
        });
        self.done.push(d);
    }

    fn is_done(&self, ned: Option<[f64; 2]>, footprint_m2: f64, extent_ned_m: Option<[[f64; 2]; 2]>) -> bool {
        let Some(n) = ned else { return false };
        self.done.iter().any(|d| d.covers(n, footprint_m2, extent_ned_m))
    }

    /// The nearest heap in view not yet measured.
    fn pick(&mut self, p: &Perception) -> Option<Target> {
        let best = p
            .heaps
            .iter()
            .filter(|h| !self.is_done(h.ned_m, h.footprint_m2, h.extent_ned_m))
            // Unplaced (no local position, e.g. just after a link outage), a heap cannot be told apart
            // from one already measured: once any is done, wait for the position.
            .filter(|h| h.ned_m.is_some() || self.done.is_empty())
            .min_by(|a, b| norm(a.offset_m).total_cmp(&norm(b.offset_m)))?;
        let known = best.ned_m.and_then(|n| {
            self.known
                .iter()
                .filter(|k| norm(sub(k.ned_m, n)) < 2.0 * match_radius(k.footprint_m2.max(best.footprint_m2)))
                .min_by(|a, b| norm(sub(a.ned_m, n)).total_cmp(&norm(sub(b.ned_m, n))))
                .map(|k| k.number)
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
            seen: p.at,
            in_view: best.in_view,
            top_m: best.top_m,
            since: p.at,
            fit_height_m: None,
            extent_ned_m: best.extent_ned_m,
            cut_since: None,
            series: Vec::new(),
            announced: None,
        })
    }
}

/// The target among a frame's heaps: nearest to where it was (local frame when known, else the
/// heading-frame offset), within a radius that grows with its size.
fn find_target<'a>(t: &Target, p: &'a Perception) -> Option<&'a SeenHeap> {
    p.heaps
        .iter()
        .map(|h| {
            let d = match (t.ned_m, h.ned_m) {
                (Some(a), Some(b)) => norm(sub(a, b)),
                _ => norm(sub(t.offset_m, h.offset_m)),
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

/// The pattern's next stop: of those its extent needs and no frame has covered yet, within the
/// distance bound from `start`, the nearest to the vehicle at `here` (the stops along a line lie
/// closer than the lines, so this flies the lines back and forth).
fn next_stop(
    pattern: &Pattern,
    here: Option<[f64; 2]>,
    overlap: f64,
    start: Option<[f64; 2]>,
    max_dist_m: f64,
) -> Option<[f64; 2]> {
    let here = here?;
    let h = pattern.grid_height_m;
    let step = pattern.view_per_m[0].min(pattern.view_per_m[1]) * h * (1.0 - overlap);
    pattern_stops(pattern, h, overlap)
        .into_iter()
        .filter(|s| pattern.shots_ned_m.iter().all(|t| norm(sub(*s, *t)) > 0.4 * step))
        .filter(|s| start.is_none_or(|st| norm(sub(*s, st)) <= max_dist_m - 1.0))
        .min_by(|a, b| norm(sub(*a, here)).total_cmp(&norm(sub(*b, here))))
}

/// A pattern's stops at camera height `height_m`: a grid in the pattern's heading frame over its
/// pile's cells and a margin for the toe ring around them (a tenth of the pile's width and 1.5 m),
/// neighbouring views overlapping by `overlap`, centred on the pile. Only the stops whose own share
/// of the grid (a step square about them) comes within the margin of a pile cell: the views over a
/// windrow lying across the heading follow the windrow, not the box around it.
fn pattern_stops(p: &Pattern, height_m: f64, overlap: f64) -> Vec<[f64; 2]> {
    let mut cells = p.map.pile_ned_m();
    let cell_m = p.map.cell_m();
    if cells.is_empty() {
        // Nothing mapped yet: the extent's box, filled.
        let [lo, hi] = p.extent_ned_m;
        let n = |a: usize| ((hi[a] - lo[a]) / cell_m).ceil().max(1.0) as usize;
        for i in 0..n(0) {
            for j in 0..n(1) {
                cells.push([lo[0] + (i as f64 + 0.5) * cell_m, lo[1] + (j as f64 + 0.5) * cell_m]);
            }
        }
    }
    let [lo, hi] = p.extent_ned_m;
    let c = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
    let hd: Vec<[f64; 2]> = cells.iter().map(|k| talus_data::geometry::ned_to_heading(sub(*k, c), p.yaw_rad)).collect();
    let lo_hd = |a: usize| hd.iter().map(|q| q[a]).fold(f64::MAX, f64::min) - cell_m / 2.0;
    let hi_hd = |a: usize| hd.iter().map(|q| q[a]).fold(f64::MIN, f64::max) + cell_m / 2.0;
    let size = [hi_hd(0) - lo_hd(0), hi_hd(1) - lo_hd(1)];
    let mid = [(lo_hd(0) + hi_hd(0)) / 2.0, (lo_hd(1) + hi_hd(1)) / 2.0];
    // The pile's width: its area over its length (a windrow's, not its box's across the heading).
    let width = (cells.len() as f64 * cell_m * cell_m / size[0].max(size[1]).max(cell_m)).min(size[0].min(size[1]));
    let margin = 0.1 * width + 1.5;
    let view = |a: usize| (p.view_per_m[a] * height_m).max(0.5);
    let step = |a: usize| view(a) * (1.0 - overlap);
    let centres = |a: usize| -> Vec<f64> {
        let need = size[a] + 2.0 * margin;
        let n = if need <= view(a) { 1 } else { ((need - view(a)) / step(a)).ceil() as usize + 1 };
        (0..n.min(64)).map(|k| mid[a] + (k as f64 - (n - 1) as f64 / 2.0) * step(a)).collect()
    };
    let (fwd, right) = (centres(0), centres(1));
    let reach = [step(0) / 2.0 + margin, step(1) / 2.0 + margin];
    right
        .iter()
        .flat_map(|&r| fwd.iter().map(move |&f| [f, r]))
        .filter(|s| hd.iter().any(|q| (q[0] - s[0]).abs() <= reach[0] && (q[1] - s[1]).abs() <= reach[1]))
        .map(|q| {
            let d = talus_data::geometry::heading_to_ned(q, p.yaw_rad);
            [c[0] + d[0], c[1] + d[1]]
        })
        .collect()
}

/// The monitor's news, if any: the trend turned, or the rate moved beyond 2 sigma and 20 % (at most
/// every 10 s). Returns the STATUSTEXT and the trend it announces.
fn trend_news(kind: ObjectKind, heap: u32, (r, rs): (f64, f64), last: Trend, now: Micros) -> Option<(String, Trend)> {
    let word = if r.abs() <= 2.0 * rs {
        "steady"
    } else if r > 0.0 {
        "growing"
    } else {
        "shrinking"
    };
    let moved =
        (r - last.rate).abs() > 2.0 * rs.hypot(last.sigma.min(1e12)) && (r - last.rate).abs() > 0.2 * last.rate.abs();
    let due = now.us_since(last.at) >= 10_000_000;
    (word != last.word || (moved && word != "steady" && due)).then(|| {
        (format!("{} {heap}: {word} {r:+.2} m3/h +-{rs:.2}", kind.name()), Trend { word, rate: r, sigma: rs, at: now })
    })
}

/// Climb before moving over what is too high: no horizontal motion while more than 0.5 m too low,
/// full speed from 0.2 m on.
fn climb_first(v: [f64; 2], height_error_m: Option<f64>) -> [f64; 2] {
    let deficit = -height_error_m.unwrap_or(0.0);
    let k = (1.0 - (deficit - 0.2) / 0.3).clamp(0.0, 1.0);
    [v[0] * k, v[1] * k]
}

/// `a - b`, horizontal (north, east or forward, right).
fn sub(a: [f64; 2], b: [f64; 2]) -> [f64; 2] {
    [a[0] - b[0], a[1] - b[1]]
}

/// North and east of a local NED position.
fn ned2(p: [f32; 3]) -> [f64; 2] {
    [f64::from(p[0]), f64::from(p[1])]
}

fn norm(v: [f64; 2]) -> f64 {
    v[0].hypot(v[1])
}

/// Two sightings within this distance are the same heap: a third of its diameter, at least 1 m.
pub fn match_radius(footprint_m2: f64) -> f64 {
    (0.6 * footprint_m2.max(0.0).sqrt()).max(1.0)
}

/// A report as one line of a summary: `heap 1: 4.128 m3 +- 0.097 gravel 6.6 t`.
pub fn report_line(r: &Report) -> String {
    let mut s = format!("{} {}: {:.3} m3 +- {:.3}", r.kind.name(), r.heap, r.volume_m3, r.sigma_m3);
    if !r.material.is_empty() {
        s += &format!(" {}", r.material);
    }
    if let (Some(m), Some(sg)) = (r.mass_t, r.mass_sigma_t) {
        s += &format!(" {m:.1} t +- {sg:.1}");
    }
    s
}

/// The STATUSTEXT of a measurement: `heap 2: 12.41 m3 +-0.22 gravel` (a material only when known; the
/// tonnage is added by the companion, which knows the density).
fn report_text(m: &Measured<'_>, heap: u32) -> String {
    let mut s = format!("{} {heap}: {:.2} m3 +-{:.2}", m.kind.name(), m.volume_m3, m.sigma_m3);
    if !m.material.is_empty() {
        s += &format!(" {}", m.material);
    }
    if let Some(t) = m.tonnage {
        s += &format!(" {:.1} t", t.mass_t);
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pattern(extent: [[f64; 2]; 2], yaw_rad: f64) -> Pattern {
        Pattern {
            extent_ned_m: extent,
            map: Box::new(PileMap::new(0.5, [0.0, 0.0], None)),
            yaw_rad,
            view_per_m: [1.037, 1.833],
            alt_m: 7.4,
            grid_height_m: 7.4,
            shots_ned_m: Vec::new(),
            next_ned_m: None,
            settling: Settling::default(),
            since: Micros(0),
        }
    }

    /// A windrow 6 m wide and 40 m long lying 20 degrees off the heading: the stops follow it. Every
    /// point of it and of a 1.5 m toe ring lies in some view, with half the stops a grid over its box
    /// (turned into the heading frame) would take.
    #[test]
    fn pattern_stops_follow_a_windrow_across_the_heading() {
        let yaw = 20f64.to_radians();
        let on = |q: [f64; 2], grow: f64| q[0] >= -20.0 - grow && q[0] <= 20.0 + grow && q[1].abs() <= 3.0 + grow;
        let mut p = pattern([[-20.0, -3.0], [20.0, 3.0]], yaw);
        let mut feet = Vec::new();
        for i in -100..=100 {
            for j in -40..=40 {
                let q = [f64::from(i) * 0.25, f64::from(j) * 0.25];
                feet.push(crate::perception::SurfaceFoot { ned_m: q, raised: on(q, 0.0) });
            }
        }
        assert!(p.map.vote(&feet));
        p.extent_ned_m = p.map.extent_ned_m().unwrap();
        let h = 7.0;
        let stops = pattern_stops(&p, h, 0.6);
        let view = [p.view_per_m[0] * h, p.view_per_m[1] * h];
        let inside = |q: [f64; 2]| {
            stops.iter().any(|s| {
                let d = talus_data::geometry::ned_to_heading(sub(q, *s), yaw);
                d[0].abs() <= view[0] / 2.0 + 1e-9 && d[1].abs() <= view[1] / 2.0 + 1e-9
            })
        };
        for f in feet.iter().filter(|f| on(f.ned_m, 1.5)) {
            assert!(inside(f.ned_m), "{:?} is in no view", f.ned_m);
        }
        // The same windrow's box in the heading frame, mapped whole: every stop of its grid.
        let mut boxed = pattern(p.extent_ned_m, yaw);
        let hd: Vec<[f64; 2]> =
            feet.iter().filter(|f| f.raised).map(|f| talus_data::geometry::ned_to_heading(f.ned_m, yaw)).collect();
        let span = |a: usize| {
            (hd.iter().map(|q| q[a]).fold(f64::MAX, f64::min), hd.iter().map(|q| q[a]).fold(f64::MIN, f64::max))
        };
        let (f, r) = (span(0), span(1));
        let mut box_feet = Vec::new();
        let (mut x, mut y);
        x = f.0;
        while x <= f.1 {
            y = r.0;
            while y <= r.1 {
                let ned_m = talus_data::geometry::heading_to_ned([x, y], yaw);
                box_feet.push(crate::perception::SurfaceFoot { ned_m, raised: true });
                y += 0.25;
            }
            x += 0.25;
        }
        assert!(boxed.map.vote(&box_feet));
        boxed.extent_ned_m = boxed.map.extent_ned_m().unwrap();
        let all = pattern_stops(&boxed, h, 0.6).len();
        assert!(stops.len() * 4 <= all * 3, "{} stops against {all} over the box", stops.len());
    }

    /// A pattern's pile, once measured, is that pile wherever a later view's centroid falls on it
    /// (after a mosaic report the vehicle sees the pile cut by the view again, its centroid metres
    /// from the first sighting's); a heap beside it is not.
    #[test]
    fn a_mapped_pile_is_done_wherever_it_is_seen_again() {
        let mut g = Guidance::new(GuidanceConfig::default());
        let cells: Vec<[f64; 2]> =
            (0..40).flat_map(|i| (0..6).map(move |j| [f64::from(i) - 20.0, f64::from(j) - 3.0])).collect();
        g.mark_done(DoneHeap { ned_m: [-18.0, 0.0], footprint_m2: 20.0, cells_ned_m: cells, cell_m: 1.0 });
        assert!(g.is_done(Some([-18.5, 0.5]), 20.0, None), "the first sighting");
        assert!(g.is_done(Some([12.0, -1.0]), 30.0, None), "the far end, seen after the report");
        // A flank cut by the view: its centroid beyond the toe, its box mostly on the windrow.
        assert!(g.is_done(Some([5.0, 4.5]), 12.0, Some([[2.0, 0.0], [8.0, 5.0]])), "a flank");
        assert!(!g.is_done(Some([12.0, 9.0]), 10.0, Some([[10.0, 5.5], [14.0, 12.5]])), "a heap beside it");
        assert!(!g.is_done(None, 10.0, None), "unplaced");
    }

    /// The stops' views cover the extent and its margin, and neighbours overlap by at least 30 %,
    /// at any heading.
    #[test]
    fn pattern_stops_cover_the_extent_with_overlap() {
        for yaw_deg in [0.0f64, 30.0, 90.0] {
            let p = pattern([[-5.0, 1.5], [11.0, 17.5]], yaw_deg.to_radians());
            let h = 7.4;
            let stops = pattern_stops(&p, h, 0.35);
            assert!(stops.len() >= 4 && stops.len() <= 30, "{yaw_deg}: {} stops", stops.len());
            let view = [p.view_per_m[0] * h, p.view_per_m[1] * h];
            // Every point of the extent lies in some stop's view (checked on a 0.5 m lattice).
            let inside = |q: [f64; 2]| {
                stops.iter().any(|s| {
                    let d = talus_data::geometry::ned_to_heading(sub(q, *s), p.yaw_rad);
                    d[0].abs() <= view[0] / 2.0 + 1e-9 && d[1].abs() <= view[1] / 2.0 + 1e-9
                })
            };
            for i in 0..=32 {
                for j in 0..=32 {
                    let q = [-5.0 + 16.0 * f64::from(i) / 32.0, 1.5 + 16.0 * f64::from(j) / 32.0];
                    assert!(inside(q), "{yaw_deg}: {q:?} is in no view");
                }
            }
            // The nearest neighbour along each axis overlaps by 35 % of the view.
            let s0 = stops[0];
            for (axis, other) in [(0usize, 1usize), (1, 0)] {
                let nearest = stops
                    .iter()
                    .map(|s| talus_data::geometry::ned_to_heading(sub(*s, s0), p.yaw_rad))
                    .filter(|d| d[axis].abs() > 1e-6 && d[other].abs() < 1e-6)
                    .map(|d| d[axis].abs())
                    .fold(f64::INFINITY, f64::min);
                if nearest.is_finite() {
                    let overlap = 1.0 - nearest / view[axis];
                    assert!(overlap >= 0.30 - 1e-9, "{yaw_deg}: axis {axis} overlap {overlap:.2}");
                }
            }
        }
    }
}
