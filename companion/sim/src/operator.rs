//! The scripted operator at the ground station and the RC: arms, takes off, switches to the steering
//! mode, starts the survey; in a takeover scenario takes the vehicle over and hands it back; and, as a
//! watchful operator does, puts the steering mode back after an FC failsafe. What the operator did is
//! the truth the SITL's checks hold the companion's setpoints against.

use crate::fc::SimFc;
use mavlink::dialects::common::MavCmd;
use talus_fly::vehicle::Autopilot;

/// When the scripted operator acts, seconds after the start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Script {
    pub arm_s: f64,
    pub take_off_s: f64,
    pub steering_mode_s: f64,
    pub start_survey_s: f64,
}

impl Script {
    /// PX4 needs the companion's setpoints streaming before OFFBOARD, so the survey starts first there.
    pub fn for_autopilot(kind: Autopilot) -> Self {
        match kind {
            Autopilot::Px4 => Script { arm_s: 0.5, take_off_s: 0.6, steering_mode_s: 6.5, start_survey_s: 5.5 },
            _ => Script { arm_s: 0.5, take_off_s: 0.6, steering_mode_s: 5.5, start_survey_s: 6.0 },
        }
    }

    /// The first moment the vehicle may be steered (the later of the mode switch and the start).
    pub fn steering_from_s(&self) -> f64 {
        self.steering_mode_s.max(self.start_survey_s)
    }
}

/// The pilot takes over this long after the survey started and hands back this much later.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Takeover {
    pub after_s: f64,
    pub back_after_s: f64,
}

/// The operator stops the survey this long after it started (MAV_CMD_USER_2) and starts it again
/// this much later.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pause {
    pub after_s: f64,
    pub resume_after_s: f64,
}

/// The ground station sets parameter `name` to `value` this long after the survey started.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamSet {
    pub after_s: f64,
    pub name: &'static str,
    pub value: f32,
}

/// The operator, and what the operator believes.
#[derive(Debug, Clone)]
pub struct Operator {
    kind: Autopilot,
    t0_us: u64,
    script: Script,
    take_off_alt_m: f64,
    takeover: Option<Takeover>,
    pause: Option<Pause>,
    /// The ground station sets a parameter this long after the survey started.
    pub param_set: Option<ParamSet>,
    done: [bool; 7],
    retry_mode_us: u64,
    /// The survey is on as far as the operator knows.
    pub survey_on: bool,
    pub survey_started_us: Option<u64>,
    pub took_over_us: Option<u64>,
    pub handed_back_us: Option<u64>,
    /// When the operator stopped the survey (a pause), and started it again.
    pub paused_us: Option<u64>,
    pub resumed_us: Option<u64>,
    /// Every moment the operator (or the FC) changed what the companion is allowed to do.
    pub changes_us: Vec<u64>,
}

impl Operator {
    pub fn new(
        kind: Autopilot,
        t0_us: u64,
        take_off_alt_m: f64,
        takeover: Option<Takeover>,
        pause: Option<Pause>,
    ) -> Self {
        Self {
            kind,
            t0_us,
            script: Script::for_autopilot(kind),
            take_off_alt_m,
            takeover,
            pause,
            param_set: None,
            done: [false; 7],
            retry_mode_us: 0,
            survey_on: false,
            survey_started_us: None,
            took_over_us: None,
            handed_back_us: None,
            paused_us: None,
            resumed_us: None,
            changes_us: Vec::new(),
        }
    }

    pub fn script(&self) -> Script {
        self.script
    }

    fn at(&self, s: f64) -> u64 {
        self.t0_us + (s * 1e6) as u64
    }

    /// Once, at the first tick at or after `s`.
    fn due(&mut self, now_us: u64, step: usize, s: f64) -> bool {
        if self.done[step] || now_us < self.at(s) {
            return false;
        }
        self.done[step] = true;
        true
    }

    /// What the operator does at `now_us`: acts on the FC and returns the commands the ground
    /// station sends the companion (through the FC).
    pub fn act(&mut self, now_us: u64, fc: &mut SimFc) -> Vec<Vec<u8>> {
        let mut to_companion = Vec::new();
        let s = self.script;
        if self.due(now_us, 0, s.arm_s) {
            fc.arm(now_us);
            self.changes_us.push(now_us);
        }
        if self.due(now_us, 1, s.take_off_s) {
            fc.take_off(now_us, self.take_off_alt_m);
        }
        if self.due(now_us, 2, s.steering_mode_s) {
            fc.set_mode(now_us, fc.steering_mode());
            self.changes_us.push(now_us);
        }
        if self.due(now_us, 3, s.start_survey_s) {
            to_companion.push(fc.gcs_command(now_us, MavCmd::MAV_CMD_USER_1, 1, 191));
            self.survey_on = true;
            self.survey_started_us = Some(now_us);
            self.changes_us.push(now_us);
        }
        if let (Some(k), Some(t0)) = (self.takeover, self.survey_started_us) {
            let t_take = t0 + (k.after_s * 1e6) as u64;
            let t_back = t_take + (k.back_after_s * 1e6) as u64;
            if now_us >= t_take && self.took_over_us.is_none() {
                fc.set_mode(now_us, self.kind.position_hold_mode());
                self.took_over_us = Some(now_us);
                self.survey_on = false;
                self.changes_us.push(now_us);
            }
            if now_us >= t_back && self.handed_back_us.is_none() {
                // Hand back: start the survey again, then (PX4: once setpoints stream) the mode.
                to_companion.push(fc.gcs_command(now_us, MavCmd::MAV_CMD_USER_1, 1, 191));
                self.survey_on = true;
                self.handed_back_us = Some(now_us);
                self.changes_us.push(now_us);
            }
            if self.handed_back_us.is_some_and(|h| now_us == h + 1_000_000) {
                fc.set_mode(now_us, fc.steering_mode());
                self.changes_us.push(now_us);
            }
        }
        if let (Some(p), Some(t0)) = (self.pause, self.survey_started_us) {
            let start_s = (t0 - self.t0_us) as f64 * 1e-6;
            if self.due(now_us, 4, start_s + p.after_s) {
                to_companion.push(fc.gcs_command(now_us, MavCmd::MAV_CMD_USER_2, 1, 191));
                self.survey_on = false;
                self.paused_us = Some(now_us);
                self.changes_us.push(now_us);
            }
            if self.due(now_us, 5, start_s + p.after_s + p.resume_after_s) {
                to_companion.push(fc.gcs_command(now_us, MavCmd::MAV_CMD_USER_1, 1, 191));
                self.survey_on = true;
                self.resumed_us = Some(now_us);
                self.changes_us.push(now_us);
            }
        }
        if let (Some(p), Some(t0)) = (self.param_set, self.survey_started_us)
            && self.due(now_us, 6, (t0 - self.t0_us) as f64 * 1e-6 + p.after_s)
        {
            let set = mavlink::dialects::common::MavMessage::PARAM_SET(mavlink::dialects::common::PARAM_SET_DATA {
                param_value: p.value,
                target_system: 1,
                target_component: 191,
                param_id: p.name.into(),
                param_type: mavlink::dialects::common::MavParamType::MAV_PARAM_TYPE_REAL32,
            });
            to_companion.push(fc.gcs_message(now_us, &set));
        }
        // A watchful operator puts the mode back after an FC failsafe (not during a takeover).
        let in_takeover = self.took_over_us.is_some() && self.handed_back_us.is_none_or(|h| now_us < h + 1_000_000);
        if self.survey_on
            && !in_takeover
            && now_us > self.at(s.steering_from_s()) + 1_000_000
            && !fc.in_steering_mode()
            && now_us >= self.retry_mode_us
        {
            self.retry_mode_us = now_us + 2_000_000;
            if fc.set_mode(now_us, fc.steering_mode()) {
                self.changes_us.push(now_us);
            }
        }
        to_companion
    }
}
