//! The companion's MAVLink parameters (QGroundControl lists them as the component's own group):
//! definitions with ranges, the parameter protocol (list, read by name or index, set with the value
//! always echoed back), and the `[params]` table of the TOML config file they persist to.

use super::guidance::GuidanceConfig;
use mavlink::dialects::common::{MavMessage, MavParamType, PARAM_VALUE_DATA};

/// One parameter: name (<= 16 chars), default, range, and whether it is saved to the config file.
#[derive(Debug, Clone, Copy)]
pub struct ParamDef {
    pub name: &'static str,
    pub default: f32,
    pub min: f32,
    pub max: f32,
    pub persist: bool,
    pub doc: &'static str,
}

/// Every parameter. `TAL_SURVEY_EN` is never persisted: a reboot must not start a survey.
pub const DEFS: [ParamDef; 18] = [
    ParamDef {
        name: "TAL_SURVEY_EN",
        default: 0.0,
        min: 0.0,
        max: 1.0,
        persist: false,
        doc: "survey enabled (MAV_CMD_USER_1 / USER_2 set it)",
    },
    ParamDef {
        name: "TAL_HEIGHT_M",
        default: 6.0,
        min: 1.0,
        max: 50.0,
        persist: true,
        doc: "camera height above ground to hold, m",
    },
    ParamDef {
        name: "TAL_MAX_SPD",
        default: 1.5,
        min: 0.1,
        max: 5.0,
        persist: true,
        doc: "largest horizontal speed, m/s",
    },
    ParamDef {
        name: "TAL_MAX_VZ",
        default: 0.7,
        min: 0.1,
        max: 3.0,
        persist: true,
        doc: "largest vertical speed, m/s",
    },
    ParamDef {
        name: "TAL_REPOSE_DEG",
        default: 0.0,
        min: 0.0,
        max: 60.0,
        persist: true,
        doc: "angle of repose for the infill, deg (0: mimicked from the heap)",
    },
    ParamDef {
        name: "TAL_MIN_SCORE",
        default: 0.9,
        min: 0.0,
        max: 1.0,
        persist: true,
        doc: "detections below this confidence are not measured",
    },
    ParamDef {
        name: "TAL_FRAMES",
        default: 5.0,
        min: 1.0,
        max: 50.0,
        persist: true,
        doc: "frames fused per measurement",
    },
    ParamDef {
        name: "TAL_MAX_DIST",
        default: 30.0,
        min: 1.0,
        max: 500.0,
        persist: true,
        doc: "largest distance from the survey start, m",
    },
    ParamDef {
        name: "TAL_CENTRE_TOL",
        default: 0.3,
        min: 0.05,
        max: 5.0,
        persist: true,
        doc: "centred when the heap is this close, m",
    },
    ParamDef {
        name: "TAL_LOST_S",
        default: 5.0,
        min: 1.0,
        max: 60.0,
        persist: true,
        doc: "give up on a heap unseen this long, s",
    },
    ParamDef { name: "TAL_SP_HZ", default: 10.0, min: 2.0, max: 50.0, persist: true, doc: "setpoint rate, Hz" },
    ParamDef {
        name: "TAL_MONITOR",
        default: 0.0,
        min: 0.0,
        max: 1.0,
        persist: true,
        doc: "1: stay over the measured heap, re-measure it and report its change rate (HEAP_RATE)",
    },
    ParamDef {
        name: "TAL_MIN_CLEAR",
        default: 2.0,
        min: 0.5,
        max: 20.0,
        persist: true,
        doc: "closest the vehicle comes to any surface seen below or ahead, m",
    },
    ParamDef {
        name: "TAL_MAX_ALT",
        default: 30.0,
        min: 2.0,
        max: 120.0,
        persist: true,
        doc: "highest camera height above the ground Talus climbs to, m",
    },
    ParamDef {
        name: "TAL_CENTRE_S",
        default: 60.0,
        min: 5.0,
        max: 600.0,
        persist: true,
        doc: "give up on a heap not centred and measured within this long, s",
    },
    ParamDef {
        name: "TAL_PATTERN_EN",
        default: 0.0,
        min: 0.0,
        max: 1.0,
        persist: true,
        doc: "1: cover a pile too large to climb to fit with a pattern and a mosaic (experimental)",
    },
    ParamDef {
        name: "TAL_FIT_CLIMB",
        default: 2.0,
        min: 1.0,
        max: 10.0,
        persist: true,
        doc: "climb to fit a pile in view up to this times the clearance height; beyond, fly a pattern",
    },
    ParamDef {
        name: "TAL_PATTERN_S",
        default: 300.0,
        min: 30.0,
        max: 1800.0,
        persist: true,
        doc: "give up on a coverage pattern not flown within this long, s",
    },
];

/// Current values, in `DEFS` order.
#[derive(Debug, Clone, PartialEq)]
pub struct Params {
    values: Vec<f32>,
}

impl Default for Params {
    fn default() -> Self {
        Self { values: DEFS.iter().map(|d| d.default).collect() }
    }
}

/// What a parameter message asks of the companion.
#[derive(Debug, Default)]
pub struct ParamReply {
    pub send: Vec<MavMessage>,
    /// A value changed (persist it and apply it).
    pub changed: Option<&'static str>,
}

fn id_str(id: &mavlink::types::CharArray<16>) -> String {
    id.iter().take_while(|&&b| b != 0).map(|&b| b as char).collect()
}

impl Params {
    fn index(name: &str) -> Option<usize> {
        DEFS.iter().position(|d| d.name == name)
    }

    pub fn get(&self, name: &str) -> f32 {
        Self::index(name).map_or(f32::NAN, |i| self.values[i])
    }

    /// Sets a value inside its range; a value outside it, NaN or an unknown name is refused.
    pub fn set(&mut self, name: &str, v: f32) -> Result<(), String> {
        let i = Self::index(name).ok_or_else(|| format!("unknown parameter {name}"))?;
        let d = &DEFS[i];
        if !(v.is_finite() && v >= d.min && v <= d.max) {
            return Err(format!("{name} = {v} is outside {} .. {}", d.min, d.max));
        }
        self.values[i] = v;
        Ok(())
    }

    pub fn guidance(&self) -> GuidanceConfig {
        GuidanceConfig {
            target_height_m: f64::from(self.get("TAL_HEIGHT_M")),
            max_speed_ms: f64::from(self.get("TAL_MAX_SPD")),
            max_vz_ms: f64::from(self.get("TAL_MAX_VZ")),
            centre_tol_m: f64::from(self.get("TAL_CENTRE_TOL")),
            frames: self.get("TAL_FRAMES").round() as usize,
            max_dist_m: f64::from(self.get("TAL_MAX_DIST")),
            lost_giveup_s: f64::from(self.get("TAL_LOST_S")),
            monitor: self.get("TAL_MONITOR") >= 0.5,
            min_clear_m: f64::from(self.get("TAL_MIN_CLEAR")),
            max_alt_m: f64::from(self.get("TAL_MAX_ALT")),
            centre_timeout_s: f64::from(self.get("TAL_CENTRE_S")),
            fit_climb: f64::from(self.get("TAL_FIT_CLIMB")),
            pattern: self.get("TAL_PATTERN_EN") >= 0.5,
            pattern_timeout_s: f64::from(self.get("TAL_PATTERN_S")),
            ..GuidanceConfig::default()
        }
    }

    pub fn survey_enabled(&self) -> bool {
        self.get("TAL_SURVEY_EN") >= 0.5
    }

    fn value_msg(&self, i: usize) -> MavMessage {
        MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: self.values[i],
            param_count: DEFS.len() as u16,
            param_index: i as u16,
            param_id: DEFS[i].name.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        })
    }

    /// The PARAM_VALUE of one parameter (broadcast after a change from elsewhere).
    pub fn value_of(&self, name: &str) -> Option<MavMessage> {
        Self::index(name).map(|i| self.value_msg(i))
    }

    /// Answers the parameter protocol for messages addressed to us (`sys`, `comp`) or to component 0.
    pub fn handle(&mut self, msg: &MavMessage, sys: u8, comp: u8) -> ParamReply {
        let mut r = ParamReply::default();
        let for_us = |ts: u8, tc: u8| ts == sys && (tc == comp || tc == 0);
        match msg {
            MavMessage::PARAM_REQUEST_LIST(m) if for_us(m.target_system, m.target_component) => {
                r.send = (0..DEFS.len()).map(|i| self.value_msg(i)).collect();
            }
            MavMessage::PARAM_REQUEST_READ(m) if for_us(m.target_system, m.target_component) => {
                let i = if m.param_index >= 0 {
                    Some(m.param_index as usize).filter(|&i| i < DEFS.len())
                } else {
                    Self::index(&id_str(&m.param_id))
                };
                if let Some(i) = i {
                    r.send.push(self.value_msg(i));
                }
            }
            MavMessage::PARAM_SET(m) if for_us(m.target_system, m.target_component) => {
                let name = id_str(&m.param_id);
                if let Some(i) = Self::index(&name) {
                    // Refused or not, the current value goes back so the GCS shows the truth.
                    if self.set(&name, m.param_value).is_ok() {
                        r.changed = Some(DEFS[i].name);
                    }
                    r.send.push(self.value_msg(i));
                }
            }
            _ => {}
        }
        r
    }

    /// The `[params]` table of a config file (unknown names and out-of-range values are errors).
    pub fn from_table(t: &toml::Table) -> Result<Self, String> {
        let mut p = Self::default();
        for (k, v) in t {
            let val = v
                .as_float()
                .or_else(|| v.as_integer().map(|i| i as f64))
                .ok_or_else(|| format!("[params] {k} must be a number"))?;
            if k == "TAL_SURVEY_EN" {
                return Err(
                    "[params] TAL_SURVEY_EN cannot be set in the config file (start a survey from the ground station)"
                        .into(),
                );
            }
            p.set(k, val as f32).map_err(|e| format!("[params] {e}"))?;
        }
        Ok(p)
    }

    /// The persisted parameters as a `[params]` table.
    pub fn to_table(&self) -> toml::Table {
        let mut t = toml::Table::new();
        for (d, v) in DEFS.iter().zip(&self.values) {
            if d.persist {
                t.insert(d.name.to_string(), toml::Value::Float(f64::from(*v)));
            }
        }
        t
    }
}
