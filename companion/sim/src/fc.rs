//! A simulated flight controller, sans-IO with time passed in. It speaks MAVLink like ArduPilot Copter
//! (GUIDED: frames LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED; velocity commands expire
//! after GUID_TIMEOUT) or like PX4 (OFFBOARD: LOCAL_NED and BODY_NED only; setpoints must stream before
//! the switch, and their loss for COM_OF_LOSS_T drops to AUTO.LOITER). The vehicle is a multirotor
//! whose velocity follows its command with a time constant under speed and acceleration limits,
//! leans with acceleration, optionally fights wind gusts, and has no GPS: its local position estimate
//! drifts slowly from the truth. It streams what it was asked to with SET_MESSAGE_INTERVAL and answers
//! commands; scripted operator actions (arm, take off, change mode, start the survey) come through
//! methods, and every setpoint it receives is counted against the conditions it arrived in.

use crate::scene::Rng;
use mavlink::dialects::common::*;
use talus_data::geometry::{heading_to_ned, rot_nb};
use talus_fly::codec::{Decoder, Encoder};
use talus_fly::vehicle::{Autopilot, PX4_OFFBOARD};

/// PX4 AUTO.LOITER (its COM_OBL_RC_ACT = hold).
pub const PX4_AUTO_LOITER: u32 = (4 << 16) | (3 << 24);

/// Wind: a steady part and gusts (an Ornstein-Uhlenbeck velocity disturbance), m/s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wind {
    pub mean_ned_ms: [f64; 2],
    pub gust_ms: f64,
}

#[derive(Debug, Clone)]
pub struct SimFcConfig {
    /// The autopilot imitated: PX4, or ArduPilot (anything else is flown as ArduPilot).
    pub kind: Autopilot,
    pub system_id: u8,
    pub guid_timeout_s: f64,
    pub of_loss_s: f64,
    pub tau_s: f64,
    pub max_speed_ms: f64,
    pub max_accel_ms2: f64,
    pub wind: Option<Wind>,
    /// Random-walk rate of the position estimate's error, m per sqrt(s).
    pub drift_m_per_sqrt_s: f64,
    /// Optical flow's error grows with the distance flown: random walk, m per sqrt(m) flown.
    pub drift_per_sqrt_m: f64,
    /// The attitude the FC reports: a constant bias (an imperfect level calibration) and noise, rad.
    pub attitude_bias_rad: [f64; 2],
    pub attitude_noise_rad: f64,
    /// The rangefinder's noise: a constant part and a share of the range (1-sigma).
    pub range_noise_m: f64,
    pub range_noise_rel: f64,
    pub yaw_rad: f64,
    pub seed: u64,
    /// MAVLink 2 signing of everything the FC sends, and required of what it receives.
    pub signing: Option<talus_fly::codec::Signing>,
}

impl SimFcConfig {
    pub fn new(kind: Autopilot) -> Self {
        Self {
            kind,
            system_id: 1,
            guid_timeout_s: 3.0,
            of_loss_s: 1.0,
            // A copter brakes from 1.5 m/s in well under a second (ArduCopter: accel-limited at
            // WPNAV_ACCEL 2.5-3 m/s^2); a first-order 0.3 s response under that limit does the same.
            tau_s: 0.3,
            max_speed_ms: 5.0,
            max_accel_ms2: 3.0,
            wind: None,
            drift_m_per_sqrt_s: 0.01,
            drift_per_sqrt_m: 0.03,
            attitude_bias_rad: [0.3f64.to_radians(), -0.2f64.to_radians()],
            attitude_noise_rad: 0.1f64.to_radians(),
            range_noise_m: 0.02,
            range_noise_rel: 0.01,
            yaw_rad: 0.35,
            seed: 1,
            signing: None,
        }
    }
}

/// The vehicle's true state (NED metres, m/s, radians).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Truth {
    pub pos_ned_m: [f64; 3],
    pub vel_ned_ms: [f64; 3],
    pub attitude_rad: [f64; 3],
}

/// The vehicle's true state over the last second, as the simulator shares it with its camera: a camera
/// exposes at one moment and delivers later, so it renders from the pose of that moment.
#[derive(Debug, Clone, Default)]
pub struct TruthTrack {
    pub latest: Truth,
    history: std::collections::VecDeque<(u64, Truth)>,
}

impl TruthTrack {
    /// The state at `t_us`.
    pub fn record(&mut self, t_us: u64, truth: Truth) {
        self.latest = truth;
        self.history.push_back((t_us, truth));
        while self.history.front().is_some_and(|h| t_us.saturating_sub(h.0) > 1_000_000) {
            self.history.pop_front();
        }
    }

    /// The last state recorded at or before `t_us` (the oldest kept when `t_us` is older).
    pub fn at(&self, t_us: u64) -> Truth {
        self.history.iter().rev().find(|h| h.0 <= t_us).or(self.history.front()).map_or(self.latest, |h| h.1)
    }
}

/// Setpoints the FC received, by the conditions they met.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SetpointStats {
    pub received: u64,
    /// Frame or type mask this autopilot does not accept.
    pub rejected: u64,
    /// Arrived while not in GUIDED/OFFBOARD, moving / zero velocity.
    pub outside_mode_moving: u64,
    pub outside_mode_zero: u64,
    pub while_disarmed: u64,
    /// Acted on (in the steering mode, armed, accepted).
    pub followed: u64,
}

pub struct SimFc {
    pub cfg: SimFcConfig,
    decoder: Decoder,
    encoder: Encoder,
    gcs: Encoder,
    boot_us: u64,
    last_step_us: u64,
    pub armed: bool,
    pub custom_mode: u32,
    pub truth: Truth,
    drift_m: [f64; 2],
    gust_ms: [f64; 2],
    /// Velocity command (NED) and when it came.
    cmd: Option<([f64; 3], u64)>,
    last_setpoint_us: Option<u64>,
    /// Altitude (m above the home ground) and place to hold outside the steering mode.
    hold_alt_m: f64,
    hold_ned_m: [f64; 2],
    rates: Vec<(u32, u64, u64)>,
    last_hb_us: u64,
    pub stats: SetpointStats,
    pub log: Vec<String>,
    rng: Rng,
    hb_now: bool,
    /// Height of the surface (ground or heap) under a NED position, metres above the home ground.
    surface: Box<dyn Fn(f64, f64) -> f64 + Send>,
    accel_ned: [f64; 2],
}

impl SimFc {
    pub fn new(cfg: SimFcConfig, surface: Box<dyn Fn(f64, f64) -> f64 + Send>) -> Self {
        let (kind, yaw, seed) = (cfg.kind, cfg.yaw_rad, cfg.seed);
        Self {
            decoder: Decoder::new(cfg.signing.clone()),
            encoder: Encoder::new(cfg.system_id, 1, cfg.signing.clone()),
            gcs: Encoder::new(255, 190, cfg.signing.clone()),
            cfg,
            boot_us: 0,
            last_step_us: 0,
            armed: false,
            custom_mode: kind.position_hold_mode(),
            truth: Truth { attitude_rad: [0.0, 0.0, yaw], ..Truth::default() },
            drift_m: [0.0; 2],
            gust_ms: [0.0; 2],
            cmd: None,
            last_setpoint_us: None,
            hold_alt_m: 0.0,
            hold_ned_m: [0.0; 2],
            rates: Vec::new(),
            last_hb_us: 0,
            stats: SetpointStats::default(),
            log: Vec::new(),
            rng: Rng::new(seed ^ 0x5EED_F00D),
            hb_now: false,
            surface,
            accel_ned: [0.0; 2],
        }
    }

    /// Puts the vehicle somewhere (start of a scenario).
    pub fn place(&mut self, now_us: u64, ned_m: [f64; 3]) {
        self.boot_us = now_us;
        self.last_step_us = now_us;
        self.last_hb_us = now_us;
        self.truth.pos_ned_m = ned_m;
        self.hold_alt_m = -ned_m[2];
        self.hold_ned_m = [ned_m[0], ned_m[1]];
    }

    fn note(&mut self, now_us: u64, s: String) {
        let t = now_us.saturating_sub(self.boot_us) as f64 * 1e-6;
        self.log.push(format!("[{t:8.2} s] FC {s}"));
    }

    pub fn in_steering_mode(&self) -> bool {
        self.ap().is_steering_mode(self.custom_mode)
    }

    // ----- the scripted operator -----

    pub fn arm(&mut self, now_us: u64) {
        self.armed = true;
        self.hb_now = true;
        self.note(now_us, "armed".into());
    }

    /// Climbs to `alt_m` above the home ground in the manual mode (the operator's take-off).
    pub fn take_off(&mut self, now_us: u64, alt_m: f64) {
        self.hold_alt_m = alt_m;
        self.note(now_us, format!("taking off to {alt_m:.1} m"));
    }

    /// The operator's mode switch. PX4 refuses OFFBOARD unless setpoints are streaming.
    pub fn set_mode(&mut self, now_us: u64, mode: u32) -> bool {
        if self.cfg.kind == Autopilot::Px4
            && mode == PX4_OFFBOARD
            && self.last_setpoint_us.is_none_or(|t| now_us.saturating_sub(t) > 500_000)
        {
            self.note(now_us, "OFFBOARD refused: no setpoints streaming".into());
            return false;
        }
        self.enter_mode(now_us, mode);
        true
    }

    fn enter_mode(&mut self, now_us: u64, mode: u32) {
        if mode != self.custom_mode {
            self.custom_mode = mode;
            self.hold_ned_m = [self.truth.pos_ned_m[0], self.truth.pos_ned_m[1]];
            self.hold_alt_m = -self.truth.pos_ned_m[2];
            self.cmd = None;
            // Modelled: the FC sends a heartbeat at once when its mode changes.
            self.hb_now = true;
            let name = talus_fly::vehicle::mode_name(self.ap(), mode);
            self.note(now_us, format!("mode {name}"));
        }
    }

    /// The mode this FC follows a companion in (GUIDED, OFFBOARD).
    pub fn steering_mode(&self) -> u32 {
        self.ap().steering_mode().unwrap_or(talus_fly::vehicle::ARDUPILOT_GUIDED)
    }

    /// The autopilot whose semantics this FC has.
    fn ap(&self) -> Autopilot {
        match self.cfg.kind {
            Autopilot::Px4 => Autopilot::Px4,
            _ => Autopilot::ArduPilot,
        }
    }

    /// A ground station's COMMAND_LONG to the companion, routed through this FC (as a real FC forwards
    /// between its links): the bytes to deliver to the companion.
    pub fn gcs_command(&mut self, now_us: u64, command: MavCmd, target_system: u8, target_component: u8) -> Vec<u8> {
        let msg = talus_fly::codec::command_long(command, [0.0; 2], target_system, target_component, 0);
        self.gcs.encode(&msg, now_us)
    }

    /// Any message from the ground station (QGC's parameter editor, say), as bytes for the companion.
    pub fn gcs_message(&mut self, now_us: u64, msg: &MavMessage) -> Vec<u8> {
        self.gcs.encode(msg, now_us)
    }

    // ----- MAVLink -----

    /// Bytes from the companion; returns replies.
    pub fn on_bytes(&mut self, now_us: u64, bytes: &[u8]) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        for f in self.decoder.push(bytes) {
            match f.msg {
                MavMessage::COMMAND_LONG(c) if c.target_system == self.cfg.system_id => {
                    let result = if c.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL {
                        let id = c.param1 as u32;
                        self.rates.retain(|r| r.0 != id);
                        if c.param2 > 0.0 {
                            self.rates.push((id, c.param2 as u64, now_us));
                        }
                        MavResult::MAV_RESULT_ACCEPTED
                    } else {
                        MavResult::MAV_RESULT_UNSUPPORTED
                    };
                    let ack = talus_fly::codec::command_ack(c.command, result, f.system_id, f.component_id);
                    out.push(self.encoder.encode(&ack, now_us));
                }
                MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp) if sp.target_system == self.cfg.system_id => {
                    self.on_setpoint(now_us, &sp);
                }
                MavMessage::PARAM_REQUEST_READ(r) if r.target_system == self.cfg.system_id => {
                    let name: String = r.param_id.iter().take_while(|&&b| b != 0).map(|&b| b as char).collect();
                    let table = self.params();
                    if let Some(i) = table.iter().position(|(n, _)| *n == name) {
                        let msg = MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
                            param_value: table[i].1,
                            param_count: table.len() as u16,
                            param_index: i as u16,
                            param_id: name.as_str().into(),
                            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
                        });
                        out.push(self.encoder.encode(&msg, now_us));
                    }
                }
                _ => {}
            }
        }
        out
    }

    /// The FC parameters a companion setup depends on, as this simulation sets them.
    pub fn params(&self) -> Vec<(&'static str, f32)> {
        match self.cfg.kind {
            Autopilot::ArduPilot | Autopilot::Other => vec![
                ("GUID_TIMEOUT", self.cfg.guid_timeout_s as f32),
                ("SERIAL2_PROTOCOL", 2.0),
                ("SERIAL2_BAUD", 921.0),
                ("EK3_SRC1_VELXY", 5.0),
                ("RNGFND1_ORIENT", 25.0),
                // As ArduCopter 4.7 names the stream rates of its third MAVLink port (SERIAL2).
                ("MAV3_EXTRA1", 0.0),
            ],
            Autopilot::Px4 => {
                vec![("COM_OF_LOSS_T", self.cfg.of_loss_s as f32), ("COM_OBL_RC_ACT", 5.0), ("MAV_1_MODE", 2.0)]
            }
        }
    }

    #[allow(deprecated)]
    fn on_setpoint(&mut self, now_us: u64, sp: &SET_POSITION_TARGET_LOCAL_NED_DATA) {
        self.stats.received += 1;
        let mask = sp.type_mask.bits();
        let frame_ok = match self.cfg.kind {
            Autopilot::ArduPilot | Autopilot::Other => matches!(
                sp.coordinate_frame,
                MavFrame::MAV_FRAME_LOCAL_NED
                    | MavFrame::MAV_FRAME_LOCAL_OFFSET_NED
                    | MavFrame::MAV_FRAME_BODY_NED
                    | MavFrame::MAV_FRAME_BODY_OFFSET_NED
            ),
            Autopilot::Px4 => {
                matches!(sp.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED | MavFrame::MAV_FRAME_BODY_NED)
            }
        };
        // Velocity only (position and acceleration ignored), velocity bits all used.
        let vel_only = mask & 0x7 == 0x7 && mask & 0x38 == 0 && mask & 0x1C0 == 0x1C0;
        if !frame_ok || !vel_only {
            self.stats.rejected += 1;
            return;
        }
        let v = [f64::from(sp.vx), f64::from(sp.vy), f64::from(sp.vz)];
        let moving = v.iter().any(|x| *x != 0.0);
        if !self.armed {
            self.stats.while_disarmed += 1;
        }
        if !self.in_steering_mode() {
            if moving {
                self.stats.outside_mode_moving += 1;
            } else {
                self.stats.outside_mode_zero += 1;
            }
            // PX4 still registers the stream (the OFFBOARD precondition).
            self.last_setpoint_us = Some(now_us);
            return;
        }
        let ned = match sp.coordinate_frame {
            MavFrame::MAV_FRAME_BODY_NED | MavFrame::MAV_FRAME_BODY_OFFSET_NED => {
                let h = heading_to_ned([v[0], v[1]], self.truth.attitude_rad[2]);
                [h[0], h[1], v[2]]
            }
            _ => v,
        };
        if self.armed {
            self.stats.followed += 1;
            self.cmd = Some((ned, now_us));
        }
        self.last_setpoint_us = Some(now_us);
    }

    /// Advances the physics to `now_us`.
    pub fn step(&mut self, now_us: u64) {
        let dt = now_us.saturating_sub(self.last_step_us) as f64 * 1e-6;
        self.last_step_us = now_us;
        if dt <= 0.0 {
            return;
        }
        // PX4's offboard-loss failsafe.
        if self.cfg.kind == Autopilot::Px4
            && self.in_steering_mode()
            && self.last_setpoint_us.is_none_or(|t| now_us.saturating_sub(t) as f64 * 1e-6 > self.cfg.of_loss_s)
        {
            self.note(now_us, "offboard setpoints lost: failsafe AUTO.LOITER".into());
            self.enter_mode(now_us, PX4_AUTO_LOITER);
        }
        let t = self.truth;
        let est = [t.pos_ned_m[0] + self.drift_m[0], t.pos_ned_m[1] + self.drift_m[1]];
        let mut want = [0.0f64; 3];
        let steering = self.in_steering_mode() && self.armed;
        let fresh_cmd = self.cmd.filter(|(_, at)| {
            let age = now_us.saturating_sub(*at) as f64 * 1e-6;
            match self.cfg.kind {
                Autopilot::ArduPilot | Autopilot::Other => age <= self.cfg.guid_timeout_s,
                Autopilot::Px4 => age <= self.cfg.of_loss_s,
            }
        });
        if steering {
            match fresh_cmd {
                Some((v, _)) => want = v,
                None => {
                    // No command (or it expired): hold where the estimate says we are.
                    self.hold_ned_m = est;
                    self.hold_alt_m = -t.pos_ned_m[2];
                }
            }
            if fresh_cmd.is_some() {
                self.hold_ned_m = est;
                self.hold_alt_m = -t.pos_ned_m[2];
            }
        } else if self.armed {
            // Position hold on the estimate (which is where the drift shows), and the operator's altitude.
            want[0] = (0.8 * (self.hold_ned_m[0] - est[0])).clamp(-2.0, 2.0);
            want[1] = (0.8 * (self.hold_ned_m[1] - est[1])).clamp(-2.0, 2.0);
            want[2] = (-(self.hold_alt_m + t.pos_ned_m[2])).clamp(-1.5, 1.5);
        }
        if !self.armed {
            want = [0.0; 3];
        }
        let s = (want[0].hypot(want[1])).max(1e-9);
        if s > self.cfg.max_speed_ms {
            want[0] *= self.cfg.max_speed_ms / s;
            want[1] *= self.cfg.max_speed_ms / s;
        }
        let mut acc = [0.0f64; 3];
        for (k, a) in acc.iter_mut().enumerate() {
            *a = ((want[k] - self.truth.vel_ned_ms[k]) / self.cfg.tau_s)
                .clamp(-self.cfg.max_accel_ms2, self.cfg.max_accel_ms2);
        }
        // Gusts push the airframe; the controller feeds back on ground velocity, so they show as a
        // decaying velocity error.
        if let Some(w) = self.cfg.wind {
            let k = (dt / 2.0).min(1.0);
            for g in &mut self.gust_ms {
                *g += -k * *g + w.gust_ms * (2.0 * k).sqrt() * self.rng.gauss();
            }
        }
        let gust = self.gust_ms;
        let tr = &mut self.truth;
        for (v, a) in tr.vel_ned_ms.iter_mut().zip(acc) {
            *v += a * dt;
        }
        tr.pos_ned_m[0] += (tr.vel_ned_ms[0] + gust[0]) * dt;
        tr.pos_ned_m[1] += (tr.vel_ned_ms[1] + gust[1]) * dt;
        tr.pos_ned_m[2] += tr.vel_ned_ms[2] * dt;
        self.accel_ned = [acc[0], acc[1]];
        // Lean: toward the acceleration, plus into the steady wind.
        let lean = self.cfg.wind.map_or([0.0; 2], |w| [0.03 * w.mean_ned_ms[0], 0.03 * w.mean_ned_ms[1]]);
        let (sy, cy) = tr.attitude_rad[2].sin_cos();
        let a_f = cy * acc[0] + sy * acc[1] + 9.81 * (cy * lean[0] + sy * lean[1]);
        let a_r = -sy * acc[0] + cy * acc[1] + 9.81 * (-sy * lean[0] + cy * lean[1]);
        tr.attitude_rad[1] = -(a_f / 9.81).atan();
        tr.attitude_rad[0] = (a_r / 9.81).atan();
        let flown_m = tr.vel_ned_ms[0].hypot(tr.vel_ned_ms[1]) * dt;
        let ds = (self.cfg.drift_m_per_sqrt_s.powi(2) * dt + self.cfg.drift_per_sqrt_m.powi(2) * flown_m).sqrt();
        self.drift_m[0] += ds * self.rng.gauss();
        self.drift_m[1] += ds * self.rng.gauss();
    }

    /// How far the position it reports lies from the truth now (north, east; metres): where a
    /// place in its local frame is in truth.
    pub fn drift_m(&self) -> [f64; 2] {
        self.drift_m
    }

    /// Range along the body's down axis to the surface below, metres.
    pub fn range_m(&self) -> f64 {
        let t = &self.truth;
        let h = -t.pos_ned_m[2] - (self.surface)(t.pos_ned_m[0], t.pos_ned_m[1]);
        h / (t.attitude_rad[0].cos() * t.attitude_rad[1].cos()).max(0.2)
    }

    /// Streams due at `now_us` (heartbeat, and what was requested).
    pub fn poll(&mut self, now_us: u64) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        if self.hb_now || now_us.saturating_sub(self.last_hb_us) >= 1_000_000 {
            self.hb_now = false;
            self.last_hb_us = now_us;
            let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
            if self.armed {
                base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
            }
            let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: self.custom_mode,
                mavtype: MavType::MAV_TYPE_QUADROTOR,
                autopilot: match self.cfg.kind {
                    Autopilot::ArduPilot | Autopilot::Other => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                    Autopilot::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
                },
                base_mode: base,
                system_status: if self.armed { MavState::MAV_STATE_ACTIVE } else { MavState::MAV_STATE_STANDBY },
                mavlink_version: 3,
            });
            out.push(self.encoder.encode(&hb, now_us));
        }
        let boot_ms = (now_us.saturating_sub(self.boot_us) / 1000) as u32;
        let mut due = Vec::new();
        for r in &mut self.rates {
            if now_us >= r.2 {
                r.2 = now_us + r.1;
                due.push(r.0);
            }
        }
        for id in due {
            let t = self.truth;
            let msg = match id {
                30 => MavMessage::ATTITUDE(ATTITUDE_DATA {
                    time_boot_ms: boot_ms,
                    roll: (t.attitude_rad[0]
                        + self.cfg.attitude_bias_rad[0]
                        + self.cfg.attitude_noise_rad * self.rng.gauss()) as f32,
                    pitch: (t.attitude_rad[1]
                        + self.cfg.attitude_bias_rad[1]
                        + self.cfg.attitude_noise_rad * self.rng.gauss()) as f32,
                    yaw: (t.attitude_rad[2] + self.cfg.attitude_noise_rad * self.rng.gauss()) as f32,
                    rollspeed: 0.0,
                    pitchspeed: 0.0,
                    yawspeed: 0.0,
                }),
                32 => MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                    time_boot_ms: boot_ms,
                    x: (t.pos_ned_m[0] + self.drift_m[0]) as f32,
                    y: (t.pos_ned_m[1] + self.drift_m[1]) as f32,
                    z: t.pos_ned_m[2] as f32,
                    vx: (t.vel_ned_ms[0] + self.gust_ms[0]) as f32,
                    vy: (t.vel_ned_ms[1] + self.gust_ms[1]) as f32,
                    vz: t.vel_ned_ms[2] as f32,
                }),
                132 => {
                    let r = self.range_m();
                    let noisy = r + (self.cfg.range_noise_m + self.cfg.range_noise_rel * r) * self.rng.gauss();
                    let r_cm = (noisy * 100.0).round().clamp(0.0, 65535.0) as u16;
                    MavMessage::DISTANCE_SENSOR(DISTANCE_SENSOR_DATA {
                        time_boot_ms: boot_ms,
                        min_distance: 20,
                        max_distance: 4000,
                        current_distance: r_cm,
                        mavtype: MavDistanceSensor::MAV_DISTANCE_SENSOR_LASER,
                        id: 0,
                        orientation: MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270,
                        covariance: 0,
                        horizontal_fov: 0.0,
                        vertical_fov: 0.0,
                        quaternion: [0.0; 4],
                        signal_quality: 100,
                    })
                }
                _ => continue,
            };
            out.push(self.encoder.encode(&msg, now_us));
        }
        out
    }

    /// Body -> NED rotation of the true attitude.
    pub fn rotation(&self) -> [[f64; 3]; 3] {
        let a = self.truth.attitude_rad;
        rot_nb(a[0], a[1], a[2])
    }

    /// A reboot: streams stop until requested again, the boot clock restarts.
    pub fn reboot(&mut self, now_us: u64) {
        self.rates.clear();
        self.boot_us = now_us;
        self.note(now_us, "rebooted".into());
    }
}
