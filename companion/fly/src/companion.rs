//! The companion as one sans-IO object: MAVLink bytes and depth frames in (each with the time it
//! arrived), MAVLink bytes out when polled. Identity and heartbeat, message-rate requests with their
//! ACKs, the parameter and command protocols, perception, guidance, measurement and the telemetry a
//! ground station shows. Real links, the SITL and a replay all drive this same object, so a recorded
//! flight replays to the same bytes.

use super::codec::{self, DecodeStats, Decoder, Encoder, Frame, Signing, SigningState};
use super::guidance::{Guidance, Inputs, Measured, Output, Phase, Report, Setpoint};
use super::params::Params;
use super::perception::{self, Perception};
use super::vehicle::{Autopilot, Vehicle, VehicleEvent};
use mavlink::dialects::common::{
    COMMAND_LONG_DATA, HEARTBEAT_DATA, MavAutopilot, MavCmd, MavFrame, MavMessage, MavModeFlag, MavResult, MavSeverity,
    MavState, MavType, NAMED_VALUE_FLOAT_DATA, PositionTargetTypemask, SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use talus_core::{Intrinsics, MeasureConfig, Repose};
use talus_data::Micros;
use talus_measure::detect::{self, Detector};
use talus_measure::measure::Density;
use talus_measure::mosaic;
use talus_measure::pipeline::{self, Depth, FrameRef};

/// MAV_COMP_ID_ONBOARD_COMPUTER.
pub const COMPONENT_ID: u8 = 191;
/// Velocity + yaw rate (position, acceleration and yaw ignored).
pub const TYPE_MASK_VEL_YAWRATE: u16 = 0x05C7;
/// Messages we need from the FC and the interval we ask for, microseconds.
pub const RATES: [(u32, i32); 3] = [(30, 50_000), (32, 100_000), (132, 100_000)];

/// Fixed settings of one companion.
#[derive(Debug, Clone)]
pub struct CompanionConfig {
    pub camera: Intrinsics,
    pub measure: MeasureConfig,
    /// Material name for reports and the infill (None: angle from the parameter or mimicked).
    pub material: Option<String>,
    /// System id until the FC's heartbeat tells us its own.
    pub default_system_id: u8,
    pub signing: Option<Signing>,
    /// Signing's memory from before a restart (replays are refused).
    pub signing_state: Option<SigningState>,
}

/// One accepted inbound frame as received (kept for a recording).
#[derive(Debug, Clone, PartialEq)]
pub struct Inbound {
    pub at: Micros,
    pub raw: Vec<u8>,
}

/// Something worth logging or asserting on.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    Log(String),
    /// A setpoint went out, with the gate's view at that moment.
    Setpoint {
        at: Micros,
        sp: Setpoint,
        steering_mode: bool,
        armed: bool,
        link_alive: bool,
        enabled: bool,
    },
    Report(Report),
    /// A pattern flown to its end and measured (or refused): a recording keeps which frames it was
    /// made of, so `talus measure` of the recording builds the same mosaic.
    Pattern(PatternFlown),
    /// A hover measured: a recording keeps which frames it fused, so `talus measure` of the
    /// recording fuses the same.
    Hover(HoverFused),
}

pub use talus_data::recording::{HoverFused, PatternFlown, PatternShot};

/// A frame kept for the measurement: its depth and the mask with the target as id 1.
struct Collected {
    captured: Micros,
    depth_m: Vec<f32>,
    mask: Vec<u16>,
}

/// A frame kept for a pattern's mosaic: its depth, and where the vehicle was when it was captured.
struct PatternFrame {
    depth_m: Vec<f32>,
    pose: talus_data::VehiclePose,
    captured: Micros,
}

struct RateRequest {
    msg_id: u32,
    interval_us: i32,
    sent_at: Option<Micros>,
    tries: u32,
}

/// The companion.
pub struct Companion {
    pub cfg: CompanionConfig,
    pub params: Params,
    pub vehicle: Vehicle,
    pub guidance: Guidance,
    decoder: Decoder,
    encoder: Encoder,
    rate_queue: Vec<RateRequest>,
    last_hb_at: Option<Micros>,
    last_sp_at: Option<Micros>,
    last_frame_at: Option<Micros>,
    perception: Option<Perception>,
    collected: Vec<Collected>,
    pattern: Vec<PatternFrame>,
    events: Vec<Event>,
    text_id: u16,
    start_at: Option<Micros>,
    params_changed: bool,
    sig_seen: (u64, u64),
    sig_logged_at: Option<Micros>,
    /// When set, every accepted inbound frame is kept (time, bytes) for a recording.
    pub keep_inbound: bool,
    /// Bench dry run: setpoints are computed, gated and logged, never sent.
    pub dry_run: bool,
    inbound: Vec<Inbound>,
    warnings: Vec<String>,
    refused_logged_at: Option<Micros>,
    rates_asked_at: Option<Micros>,
    link_up: bool,
    link_was_lost: bool,
    link_back_at: Option<Micros>,
    dry_logged_at: Option<Micros>,
    /// Heaps from a detector's instances (`TAL_MIN_SCORE` gates them) instead of the segmenter.
    detector: Option<Box<dyn Detector + Send>>,
    stale_logged_at: Option<Micros>,
}

impl Companion {
    pub fn new(cfg: CompanionConfig, params: Params) -> Self {
        let signing = cfg.signing.clone();
        Self {
            decoder: Decoder::with_state(signing.clone(), cfg.signing_state.clone().unwrap_or_default()),
            encoder: {
                let mut e = Encoder::new(cfg.default_system_id, COMPONENT_ID, signing);
                e.resume_after(cfg.signing_state.as_ref().map_or(0, |s| s.newest_ts));
                e
            },
            guidance: Guidance::new(params.guidance()),
            cfg,
            params,
            vehicle: Vehicle::default(),
            rate_queue: Vec::new(),
            last_hb_at: None,
            last_sp_at: None,
            last_frame_at: None,
            perception: None,
            collected: Vec::new(),
            pattern: Vec::new(),
            events: Vec::new(),
            text_id: 0,
            start_at: None,
            params_changed: false,
            sig_seen: (0, 0),
            sig_logged_at: None,
            keep_inbound: false,
            dry_run: false,
            inbound: Vec::new(),
            warnings: Vec::new(),
            refused_logged_at: None,
            rates_asked_at: None,
            link_up: false,
            link_was_lost: false,
            link_back_at: None,
            dry_logged_at: None,
            detector: None,
            stale_logged_at: None,
        }
    }

    /// A warning for the ground station (a STATUSTEXT of severity WARNING at the next poll): what went
    /// wrong beside the flight (a full card, a config file that cannot be written) without ending it.
    pub fn warn(&mut self, text: impl Into<String>) {
        self.warnings.push(text.into());
    }

    /// Events since the last call.
    pub fn take_events(&mut self) -> Vec<Event> {
        std::mem::take(&mut self.events)
    }

    /// Inbound frames kept since the last call (see `keep_inbound`).
    pub fn take_inbound(&mut self) -> Vec<Inbound> {
        std::mem::take(&mut self.inbound)
    }

    /// True once after a parameter changed through MAVLink (the runner persists them).
    pub fn take_params_changed(&mut self) -> bool {
        std::mem::take(&mut self.params_changed)
    }

    /// What signing must keep across a restart: the streams' last timestamps and our newest.
    pub fn signing_state(&self) -> SigningState {
        let mut s = self.decoder.signing_state().clone();
        s.newest_ts = s.newest_ts.max(self.encoder.last_ts());
        s
    }

    pub fn decode_stats(&self) -> DecodeStats {
        self.decoder.stats
    }

    fn log(&mut self, now: Micros, s: impl Into<String>) {
        let t = now.secs_since(self.start_at.unwrap_or(now));
        self.events.push(Event::Log(format!("[{t:8.2} s] {}", s.into())));
    }

    fn send(&mut self, now: Micros, msg: &MavMessage, out: &mut Vec<Vec<u8>>) {
        out.push(self.encoder.encode(msg, now.0));
    }

    fn text(&mut self, now: Micros, severity: MavSeverity, s: &str, out: &mut Vec<Vec<u8>>) {
        self.log(now, format!("STATUSTEXT {s}"));
        self.text_id = self.text_id.wrapping_add(1).max(1);
        for m in codec::statustext(severity, s, self.text_id) {
            self.send(now, &m, out);
        }
    }

    fn boot_ms(&self, now: Micros) -> u32 {
        (now.us_since(self.start_at.unwrap_or(now)) / 1000) as u32
    }

    /// Bytes from the link.
    pub fn on_bytes(&mut self, now: Micros, bytes: &[u8]) -> Vec<Vec<u8>> {
        self.start_at.get_or_insert(now);
        let mut out = Vec::new();
        let frames = self.decoder.push_at(now.0, bytes);
        for f in frames {
            self.on_frame_msg(now, &f, &mut out);
            if self.keep_inbound {
                self.inbound.push(Inbound { at: now, raw: f.raw });
            }
        }
        self.watch_signing(now);
        out
    }

    fn watch_signing(&mut self, now: Micros) {
        if self.cfg.signing.is_none() {
            return;
        }
        let s = self.decoder.stats;
        let (bad, frames) = (s.bad_signature + s.unsigned_dropped, s.frames);
        if bad > self.sig_seen.0 && frames == self.sig_seen.1 {
            let due = self.sig_logged_at.is_none_or(|t| now.us_since(t) > 5_000_000);
            if due {
                self.sig_logged_at = Some(now);
                self.log(
                    now,
                    format!(
                        "signing: {} frame(s) dropped (bad signature {}, unsigned {}) and none accepted since: key mismatch?",
                        bad - self.sig_seen.0,
                        s.bad_signature,
                        s.unsigned_dropped
                    ),
                );
            }
        }
        self.sig_seen = (bad, frames);
    }

    fn on_frame_msg(&mut self, now: Micros, f: &Frame, out: &mut Vec<Vec<u8>>) {
        for ev in self.vehicle.update(now, f) {
            match ev {
                VehicleEvent::Found { system_id, autopilot } => {
                    self.encoder.system_id = system_id;
                    self.log(
                        now,
                        format!("FC found: system {system_id}, {}, mode {}", autopilot.name(), self.vehicle.mode()),
                    );
                    if !self.vehicle.is_copter() {
                        let t = self.vehicle.mavtype.map_or("unknown".into(), |t| format!("{t:?}"));
                        self.log(
                            now,
                            format!("the FC flies a {t}: Talus steers multicopters only and sends it no setpoint"),
                        );
                        self.warn("talus: not a multicopter; no setpoints will be sent");
                    }
                    self.queue_rates();
                }
                VehicleEvent::Rebooted => {
                    self.log(now, "FC rebooted: requesting message rates again");
                    self.queue_rates();
                }
                VehicleEvent::ModeChanged { .. } => {
                    let m = self.vehicle.mode();
                    self.log(now, format!("FC mode {m}"));
                }
                VehicleEvent::Armed(a) => self.log(now, if a { "FC armed" } else { "FC disarmed" }),
            }
        }
        let sys = self.encoder.system_id;
        match &f.msg {
            MavMessage::COMMAND_ACK(a) if Some(f.system_id) == self.vehicle.system_id => {
                if a.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL
                    && let Some(r) = self.rate_queue.first()
                    && r.sent_at.is_some()
                {
                    let id = r.msg_id;
                    if a.result == MavResult::MAV_RESULT_ACCEPTED {
                        self.log(now, format!("FC accepted message {id} at {} Hz", 1e6 / f64::from(r.interval_us)));
                    } else {
                        self.log(now, format!("FC refused message {id} rate: {:?}", a.result));
                    }
                    self.rate_queue.remove(0);
                }
            }
            MavMessage::COMMAND_LONG(c) if c.target_system == sys && c.target_component == COMPONENT_ID => {
                self.on_command(now, f, c, out);
            }
            m => {
                let r = self.params.handle(m, sys, COMPONENT_ID);
                for msg in &r.send {
                    self.send(now, msg, out);
                }
                if let Some(name) = r.changed {
                    self.log(now, format!("parameter {name} = {}", self.params.get(name)));
                    self.guidance.cfg = self.params.guidance();
                    self.params_changed = true;
                }
            }
        }
    }

    fn on_command(&mut self, now: Micros, f: &Frame, c: &COMMAND_LONG_DATA, out: &mut Vec<Vec<u8>>) {
        let result = match c.command {
            MavCmd::MAV_CMD_USER_1 => {
                let _ = self.params.set("TAL_SURVEY_EN", 1.0);
                self.log(now, "command: start survey");
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_USER_2 => {
                let _ = self.params.set("TAL_SURVEY_EN", 0.0);
                self.log(now, "command: stop survey");
                MavResult::MAV_RESULT_ACCEPTED
            }
            other => {
                self.log(now, format!("command {other:?} not supported"));
                MavResult::MAV_RESULT_UNSUPPORTED
            }
        };
        let ack = codec::command_ack(c.command, result, f.system_id, f.component_id);
        self.send(now, &ack, out);
        if result == MavResult::MAV_RESULT_ACCEPTED
            && let Some(m) = self.params.value_of("TAL_SURVEY_EN")
        {
            self.send(now, &m, out);
        }
    }

    fn queue_rates(&mut self) {
        self.rate_queue = RATES
            .iter()
            .map(|&(msg_id, interval_us)| RateRequest { msg_id, interval_us, sent_at: None, tries: 0 })
            .collect();
    }

    fn inputs(&self, now: Micros) -> Inputs {
        let link_us = (self.guidance.cfg.link_max_age_s * 1e6) as u64;
        let att = self.vehicle.attitude.filter(|a| a.fresh(now, 1_000_000));
        let range_height_m = self.vehicle.range_m.filter(|r| r.fresh(now, 500_000)).map(|r| {
            let [roll, pitch, _] = att.map_or([0.0; 3], |a| a.value);
            f64::from(r.value) * f64::from(roll).cos() * f64::from(pitch).cos()
        });
        // After a link outage the mode and arming we last heard may be stale (an FC failsafe during
        // the outage): only a heartbeat from after the link came back counts.
        let confirmed = self.vehicle.heartbeat.is_some_and(|h| self.link_back_at.is_none_or(|b| h.at >= b));
        Inputs {
            now,
            autopilot: self.vehicle.autopilot,
            armed: self.vehicle.armed && confirmed,
            steering_mode: self.vehicle.in_steering_mode() && confirmed,
            link_alive: self.vehicle.alive(now, link_us),
            survey_enabled: self.params.survey_enabled(),
            position: self.vehicle.position.filter(|p| p.fresh(now, 500_000)).map(|p| p.value),
            yaw_rad: att.map_or(0.0, |a| f64::from(a.value[2])),
            range_height_m,
            state_confirmed: confirmed,
            copter: self.vehicle.is_copter(),
        }
    }

    fn apply(&mut self, now: Micros, o: Output, out: &mut Vec<Vec<u8>>) {
        for t in &o.texts {
            self.text(now, MavSeverity::MAV_SEVERITY_INFO, t, out);
        }
        if o.disable_survey {
            let _ = self.params.set("TAL_SURVEY_EN", 0.0);
            if let Some(m) = self.params.value_of("TAL_SURVEY_EN") {
                self.send(now, &m, out);
            }
        }
        if o.discard {
            self.collected.clear();
            self.pattern.clear();
        }
    }

    /// A depth frame (metres, 0 = no data) captured at `now`.
    /// A depth frame captured at `captured`, handed over at `now`: it is placed with the pose
    /// the vehicle had when it was captured, and its age counts toward perception freshness.
    pub fn on_depth(&mut self, now: Micros, captured: Micros, depth_m: &[f32]) -> Vec<Vec<u8>> {
        self.on_frame(now, captured, depth_m, None)
    }

    /// Heaps come from `detector` from now on (frames then need their image).
    pub fn set_detector(&mut self, detector: Box<dyn Detector + Send>) {
        self.detector = Some(detector);
    }

    /// A depth frame (with its left image, when the camera gives one) exposed at `captured`.
    pub fn on_frame(&mut self, now: Micros, captured: Micros, depth_m: &[f32], rgb: Option<&[u8]>) -> Vec<Vec<u8>> {
        self.start_at.get_or_insert(now);
        let mut out = Vec::new();
        let at = captured.min(now);
        // A frame older than guidance trusts would be placed with a pose that is no longer the vehicle's.
        let max_age_us = (self.guidance.cfg.perception_max_age_s * 1e6) as u64;
        if !now.within_us(at, max_age_us) {
            if self.stale_logged_at.is_none_or(|t| now.us_since(t) > 5_000_000) {
                self.stale_logged_at = Some(now);
                self.log(now, format!("frame dropped: exposed {} ms ago", now.us_since(at) / 1000));
            }
            return out;
        }
        // Without attitude a heap cannot be placed relative to the vehicle.
        let Some(pose) = self.vehicle.pose_at(at) else { return out };
        let seg = perception::flight_segment_config();
        let detected = match self.detect(depth_m, rgb) {
            Ok(d) => d,
            Err(e) => {
                if self.refused_logged_at.is_none_or(|t| now.us_since(t) > 5_000_000) {
                    self.refused_logged_at = Some(now);
                    self.log(now, format!("frame refused: {e:#}"));
                }
                return out;
            }
        };
        let heaps = match &detected {
            Some(ids) => perception::Heaps::Detected(ids),
            None => perception::Heaps::Segment(&seg),
        };
        let (p, mask) = match perception::perceive(
            self.cfg.camera,
            depth_m,
            &self.cfg.measure.noise,
            heaps,
            at,
            pose.attitude_rad,
            pose.position,
        ) {
            Ok(x) => x,
            Err(e) => {
                // Once per 5 s: on the ground every frame is too close to have depth.
                if self.refused_logged_at.is_none_or(|t| now.us_since(t) > 5_000_000) {
                    self.refused_logged_at = Some(now);
                    self.log(now, format!("frame refused: {e:#}"));
                }
                return out;
            }
        };
        self.last_frame_at = Some(at);
        let i = self.inputs(now);
        let o = self.guidance.on_perception(&i, &p);
        let collect = o.collect;
        let shot = o.pattern_shot;
        self.apply(now, o, &mut out);
        if self.guidance.phase() != Phase::Pattern {
            self.pattern.clear();
        } else if shot && let Some(q) = pose.position {
            let ned = q.ned_m.map(f64::from);
            self.pattern.push(PatternFrame {
                depth_m: depth_m.to_vec(),
                pose: talus_data::VehiclePose { ned_m: ned, attitude_rad: pose.attitude_rad.map(f64::from) },
                captured: at,
            });
        }
        if let (Some(id), Some(mask)) = (collect, mask) {
            // The target becomes id 1; other heaps keep their own ids (shifted past 1) so their pixels
            // stay out of the target's ground fit.
            let m: Vec<u16> = mask
                .iter()
                .map(|&v| {
                    if v == id {
                        1
                    } else if v == 0 {
                        0
                    } else {
                        v.saturating_add(1)
                    }
                })
                .collect();
            self.collected.push(Collected { captured: at, depth_m: depth_m.to_vec(), mask: m });
        }
        self.perception = Some(p);
        if self.guidance.ready_to_measure() {
            self.measure(now, &mut out);
        }
        if self.guidance.pattern_complete() {
            self.measure_pattern(now, &mut out);
        }
        out
    }

    /// The pattern is flown: its frames as one registered mosaic (talus_measure::mosaic), the pile
    /// nearest the pattern's extent reported, with how well the frames aligned.
    fn measure_pattern(&mut self, now: Micros, out: &mut Vec<Vec<u8>>) {
        let frames = std::mem::take(&mut self.pattern);
        let outcome = self.mosaic_of(now, &frames, out);
        let shots = frames
            .iter()
            .map(|f| PatternShot { captured_us: f.captured, ned_m: f.pose.ned_m, attitude_rad: f.pose.attitude_rad })
            .collect();
        self.events.push(Event::Pattern(PatternFlown { at_us: now, frames: shots, outcome }));
    }

    /// The mosaic of a flown pattern, reported or refused (with the STATUSTEXTs); returns
    /// "reported" or why it was refused.
    fn mosaic_of(&mut self, now: Micros, frames: &[PatternFrame], out: &mut Vec<Vec<u8>>) -> String {
        let cfg = self.measure_config();
        let survey: Vec<mosaic::SurveyFrame<'_>> = frames
            .iter()
            .zip(1u32..)
            .map(|(f, index)| mosaic::SurveyFrame {
                index,
                depth: Depth::F32(&f.depth_m),
                pose: mosaic::FramePose { pose: Some(f.pose), captured: Some(f.captured) },
            })
            .collect();
        let extent = self.guidance.pattern_extent().unwrap_or([[0.0; 2]; 2]);
        let centre = [(extent[0][0] + extent[1][0]) / 2.0, (extent[0][1] + extent[1][1]) / 2.0];
        let result = mosaic::measure_frames("pattern", self.cfg.camera, &survey, cfg, false, |_, _| {});
        let m = match result {
            Ok(m) => m,
            Err(e) => {
                let why = format!("{e:#}");
                let o = self.guidance.on_pattern_failed(&why);
                self.apply(now, o, out);
                return why;
            }
        };
        let reg = &m.mosaic;
        let line = format!(
            "talus: mosaic of {} frames ({} rejected), residual {:.3} m, largest correction {:.2} m",
            reg.frames_used,
            reg.frames_rejected.len(),
            reg.residual_m,
            reg.max_shift_m
        );
        self.log(now, line.clone());
        self.text(now, MavSeverity::MAV_SEVERITY_INFO, &line, out);
        // Registration that left a third of the frames out covers the pile with holes: refused.
        if reg.frames_rejected.len() * 3 > frames.len() {
            let why = format!("{} of {} frames did not align", reg.frames_rejected.len(), frames.len());
            let o = self.guidance.on_pattern_failed(&why);
            self.apply(now, o, out);
            return why;
        }
        let nearest =
            m.heaps.iter().zip(&m.places_ned_m).filter(|((h, object), _)| !*object && h.volume_m3.is_finite()).min_by(
                |a, b| {
                    let d = |p: &[f64; 2]| (p[0] - centre[0]).hypot(p[1] - centre[1]);
                    d(a.1).total_cmp(&d(b.1))
                },
            );
        let Some(((h, _), place)) = nearest else {
            let why = "no pile in the mosaic".to_string();
            let o = self.guidance.on_pattern_failed(&why);
            self.apply(now, o, out);
            return why;
        };
        self.guidance.place_target(*place);
        if self.report_measurement(now, h, frames.len(), out) {
            "reported".into()
        } else {
            "measured, not reported".into()
        }
    }

    /// The detector's id mask for a frame (`None`: no detector, the segmenter finds the heaps).
    fn detect(&mut self, depth_m: &[f32], rgb: Option<&[u8]>) -> anyhow::Result<Option<Vec<u16>>> {
        let Some(d) = self.detector.as_mut() else { return Ok(None) };
        let k = self.cfg.camera;
        let Some(rgb) = rgb else {
            anyhow::bail!("detector {} needs the camera's image, and this frame has none", d.name());
        };
        let empty = vec![0u16; depth_m.len()];
        let f = FrameRef { depth: Depth::F32(depth_m), mask: &empty };
        let obs = pipeline::observation(k, &f)?;
        let frame = detect::Frame { width: k.width(), height: k.height(), rgb: Some(rgb), obs: &obs };
        let instances = d.detect(&frame)?;
        let (ids, _) = detect::to_id_mask(&instances, self.params.get("TAL_MIN_SCORE"), depth_m.len());
        Ok(Some(ids))
    }

    /// The measurement's settings: the material's angle of repose, or the parameter's.
    fn measure_config(&self) -> talus_core::MeasureConfig {
        let mut cfg = self.cfg.measure;
        let repose = self.params.get("TAL_REPOSE_DEG");
        if let Some(m) = self.cfg.material.as_deref().and_then(talus_core::Material::from_name) {
            cfg.repose = Repose::Material(m);
        } else if repose > 0.0 {
            cfg.repose = Repose::Deg(repose);
        }
        cfg
    }

    fn measure(&mut self, now: Micros, out: &mut Vec<Vec<u8>>) {
        let mut cfg = self.measure_config();
        // How correlated the depth noise is, from the first frame's ground, as `talus measure` takes
        // it: the sigma counts independent samples, not pixels (a block matcher shares its errors
        // over its window, and a flight's sigma would otherwise be several times too small).
        if let Some(first) = self.collected.first() {
            let (width, height) = (self.cfg.camera.width() as usize, self.cfg.camera.height() as usize);
            cfg.noise.correlated_px =
                talus_measure::noise::correlated_px_of_m(width, height, &first.depth_m, &first.mask);
        }
        let frames: Vec<FrameRef<'_>> =
            self.collected.iter().map(|c| FrameRef { depth: Depth::F32(&c.depth_m), mask: &c.mask }).collect();
        let n = frames.len();
        let result = pipeline::measure_frames(self.cfg.camera, &frames, &cfg)
            .ok()
            .and_then(|ms| ms.into_iter().find(|m| m.id == 1));
        let captured_us = self.collected.drain(..).map(|c| c.captured).collect();
        self.events.push(Event::Hover(HoverFused { at_us: now, captured_us }));
        match result {
            Some(m) if m.volume_m3.is_finite() => {
                self.report_measurement(now, &m, n, out);
            }
            _ => {
                let o = self.guidance.on_measure_failed("no ground around the heap");
                self.apply(now, o, out);
            }
        }
    }

    /// A measurement of the target, reported: guidance's report, its STATUSTEXT and values.
    /// Returns whether a report went out.
    fn report_measurement(
        &mut self,
        now: Micros,
        m: &talus_core::HeapMeasurement,
        n: usize,
        out: &mut Vec<Vec<u8>>,
    ) -> bool {
        let material = self.cfg.material.clone().unwrap_or_default();
        let density = self.cfg.material.as_deref().and_then(talus_core::Material::from_name).map(Density::of);
        let tonnage =
            density.filter(|_| m.kind == talus_core::ObjectKind::Heap).map(|d| d.tonnage(m.volume_m3, m.sigma_m3));
        let measured =
            Measured { kind: m.kind, volume_m3: m.volume_m3, sigma_m3: m.sigma_m3, material: &material, tonnage };
        let (o, mut report) = self.guidance.on_measured(now, &measured);
        if let Some(r) = report.as_mut() {
            r.footprint_m2 = m.footprint_m2;
            r.max_height_m = f64::from(m.max_height_m);
        }
        self.log(now, format!("measured {n} frames: {:.4} m3 +- {:.4}", m.volume_m3, m.sigma_m3));
        self.apply(now, o, out);
        let sent = report.is_some();
        if let Some(r) = report {
            self.send_report(now, r, out);
        }
        sent
    }

    /// A report's NAMED_VALUE_FLOATs (what QGroundControl's MAVLink Inspector plots), and its event.
    fn send_report(&mut self, now: Micros, r: Report, out: &mut Vec<Vec<u8>>) {
        let t = self.boot_ms(now);
        let mut values =
            vec![("HEAP_ID", r.heap as f32), ("HEAP_VOL", r.volume_m3 as f32), ("HEAP_SIG", r.sigma_m3 as f32)];
        if let (Some(rate), Some(s)) = (r.rate_m3_per_h, r.rate_sigma_m3_per_h) {
            values.extend([("HEAP_RATE", rate as f32), ("HEAP_RSIG", s as f32)]);
        }
        for (name, value) in values {
            let msg =
                MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA { time_boot_ms: t, value, name: name.into() });
            self.send(now, &msg, out);
        }
        self.events.push(Event::Report(r));
    }

    /// Periodic work at `now`: heartbeat, rate requests, guidance and setpoints.
    pub fn poll(&mut self, now: Micros) -> Vec<Vec<u8>> {
        self.start_at.get_or_insert(now);
        let mut out = Vec::new();
        for w in std::mem::take(&mut self.warnings) {
            self.text(now, MavSeverity::MAV_SEVERITY_WARNING, &w, &mut out);
        }
        if self.last_hb_at.is_none_or(|t| now.us_since(t) >= 1_000_000) {
            self.last_hb_at = Some(now);
            let sees = self.last_frame_at.is_some_and(|t| now.us_since(t) < 2_000_000);
            let status = if !sees {
                MavState::MAV_STATE_CRITICAL
            } else if self.params.survey_enabled() {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            };
            // Never the default heartbeat: its base_mode says ARMED.
            let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: status,
                mavlink_version: 3,
            });
            self.send(now, &hb, &mut out);
        }
        // An FC that rebooted (or dropped our requests) keeps its heartbeat but stops streaming:
        // ask again.
        let streaming = self.vehicle.attitude.is_some_and(|a| a.fresh(now, 2_000_000));
        let hb = self.vehicle.heartbeat.is_some_and(|h| h.fresh(now, 1_500_000));
        if hb
            && !streaming
            && self.rate_queue.is_empty()
            && self.rates_asked_at.is_none_or(|t| now.us_since(t) > 3_000_000)
        {
            self.log(now, "FC is not streaming attitude (rebooted?): requesting message rates again");
            self.queue_rates();
        }
        if !self.rate_queue.is_empty() && self.rate_queue[0].tries == 0 {
            self.rates_asked_at = Some(now);
        }
        self.poll_rates(now, &mut out);
        let alive = self.vehicle.alive(now, (self.guidance.cfg.link_max_age_s * 1e6) as u64);
        if alive && !self.link_up {
            self.link_back_at = self.vehicle.last_rx;
            if self.link_was_lost {
                self.log(now, "link to the FC back: waiting for its heartbeat before steering");
            }
        }
        if !alive && self.link_up {
            self.link_was_lost = true;
            self.log(now, "link to the FC lost: setpoints stopped");
        }
        self.link_up = alive;
        let period_us = (1e6 / f64::from(self.params.get("TAL_SP_HZ"))) as u64;
        if self.last_sp_at.is_none_or(|t| now.us_since(t) >= period_us) {
            self.last_sp_at = Some(now);
            let i = self.inputs(now);
            let o = self.guidance.tick(&i);
            let sp = o.setpoint;
            self.apply(now, o, &mut out);
            if let Some(sp) = sp {
                self.send_setpoint(now, &i, sp, &mut out);
            }
        }
        out
    }

    fn poll_rates(&mut self, now: Micros, out: &mut Vec<Vec<u8>>) {
        let Some(sys) = self.vehicle.system_id else { return };
        let comp = self.vehicle.component_id;
        let Some(r) = self.rate_queue.first_mut() else { return };
        if r.sent_at.is_some_and(|t| now.us_since(t) < 1_000_000) {
            return;
        }
        if r.tries >= 3 {
            let id = r.msg_id;
            self.rate_queue.remove(0);
            self.log(now, format!("FC did not acknowledge the rate of message {id} after 3 tries"));
            return;
        }
        r.tries += 1;
        r.sent_at = Some(now);
        let msg = codec::command_long(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [r.msg_id as f32, r.interval_us as f32],
            sys,
            comp,
            (r.tries - 1) as u8,
        );
        self.send(now, &msg, out);
    }

    fn send_setpoint(&mut self, now: Micros, i: &Inputs, sp: Setpoint, out: &mut Vec<Vec<u8>>) {
        let Some(sys) = self.vehicle.system_id else { return };
        let [f, r, d] = sp.vel_frd_ms;
        // ArduPilot takes heading-frame velocities in BODY_NED (8; the dialect marks it superseded by
        // BODY_FRD, which ArduPilot does not accept here); PX4 gets them in LOCAL_NED (its BODY_NED
        // handling differs between releases), rotated by the current yaw.
        #[allow(deprecated)]
        let (frame, vx, vy) = match i.autopilot {
            Some(Autopilot::Px4) => {
                let n = talus_data::geometry::heading_to_ned([f, r], i.yaw_rad);
                (MavFrame::MAV_FRAME_LOCAL_NED, n[0], n[1])
            }
            _ => (MavFrame::MAV_FRAME_BODY_NED, f, r),
        };
        let msg = MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: self.boot_ms(now),
            x: 0.0,
            y: 0.0,
            z: 0.0,
            vx: vx as f32,
            vy: vy as f32,
            vz: d as f32,
            afx: 0.0,
            afy: 0.0,
            afz: 0.0,
            yaw: 0.0,
            // Yaw rate 0, not ignored: ArduCopter would otherwise turn toward the direction of travel.
            yaw_rate: 0.0,
            type_mask: PositionTargetTypemask::from_bits_truncate(TYPE_MASK_VEL_YAWRATE),
            target_system: sys,
            target_component: self.vehicle.component_id,
            coordinate_frame: frame,
        });
        if self.dry_run {
            if self.dry_logged_at.is_none_or(|t| now.us_since(t) >= 1_000_000) {
                self.dry_logged_at = Some(now);
                self.log(now, format!("dry run: would send {frame:?} v = ({vx:.2}, {vy:.2}, {d:.2}) m/s"));
            }
        } else {
            self.send(now, &msg, out);
        }
        self.events.push(Event::Setpoint {
            at: now,
            sp,
            steering_mode: i.steering_mode,
            armed: i.armed,
            link_alive: i.link_alive,
            enabled: i.survey_enabled,
        });
    }

    /// The latest perception (for the demo's printout).
    pub fn perception(&self) -> Option<&Perception> {
        self.perception.as_ref()
    }
}
