//! What we know about the flight controller, each fact with the time it arrived: identity and
//! autopilot kind from its HEARTBEAT, mode and arming, attitude, local position, the downward
//! rangefinder. Also notices reboots (its boot clock going backwards) so rates get requested again.

use super::codec::Frame;
use mavlink::dialects::common::{MavAutopilot, MavMessage, MavModeFlag, MavSensorOrientation, MavType};
use talus_data::Micros;

/// Which autopilot family: it decides the steering mode and the setpoint frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Autopilot {
    ArduPilot,
    Px4,
    Other,
}

impl Autopilot {
    pub fn name(self) -> &'static str {
        match self {
            Autopilot::ArduPilot => "ArduPilot",
            Autopilot::Px4 => "PX4",
            Autopilot::Other => "other autopilot",
        }
    }

    /// The name on command lines and in rig files: `ardupilot`, `px4`.
    pub fn key(self) -> &'static str {
        match self {
            Autopilot::ArduPilot => "ardupilot",
            Autopilot::Px4 => "px4",
            Autopilot::Other => "other",
        }
    }

    /// `ardupilot` or `px4` (the families Talus steers).
    pub fn parse(s: &str) -> Option<Autopilot> {
        match s {
            "ardupilot" => Some(Autopilot::ArduPilot),
            "px4" => Some(Autopilot::Px4),
            _ => None,
        }
    }

    /// The mode in which the FC follows a companion's setpoints: ArduCopter GUIDED, PX4 OFFBOARD.
    pub fn steering_mode(self) -> Option<u32> {
        match self {
            Autopilot::ArduPilot => Some(ARDUPILOT_GUIDED),
            Autopilot::Px4 => Some(PX4_OFFBOARD),
            Autopilot::Other => None,
        }
    }

    /// Whether `custom_mode` is the steering mode (PX4: its main mode, whatever the sub mode).
    pub fn is_steering_mode(self, custom_mode: u32) -> bool {
        match self {
            Autopilot::ArduPilot => custom_mode == ARDUPILOT_GUIDED,
            Autopilot::Px4 => (custom_mode >> 16) & 0xFF == PX4_OFFBOARD >> 16,
            Autopilot::Other => false,
        }
    }

    /// The mode a pilot flies in by hand, holding position: ArduCopter LOITER, PX4 POSCTL.
    pub fn position_hold_mode(self) -> u32 {
        match self {
            Autopilot::Px4 => 3 << 16,
            _ => 5,
        }
    }
}

/// ArduCopter GUIDED.
pub const ARDUPILOT_GUIDED: u32 = 4;
/// PX4 main mode OFFBOARD in custom_mode's third byte.
pub const PX4_OFFBOARD: u32 = 6 << 16;

/// Human name of a mode, for the log and STATUSTEXT.
pub fn mode_name(ap: Autopilot, custom_mode: u32) -> String {
    match ap {
        Autopilot::ArduPilot => match custom_mode {
            0 => "STABILIZE".into(),
            2 => "ALT_HOLD".into(),
            3 => "AUTO".into(),
            4 => "GUIDED".into(),
            5 => "LOITER".into(),
            6 => "RTL".into(),
            9 => "LAND".into(),
            16 => "POSHOLD".into(),
            17 => "BRAKE".into(),
            20 => "GUIDED_NOGPS".into(),
            m => format!("mode {m}"),
        },
        Autopilot::Px4 => {
            let (main, sub) = ((custom_mode >> 16) & 0xFF, custom_mode >> 24);
            match (main, sub) {
                (1, _) => "MANUAL".into(),
                (2, _) => "ALTCTL".into(),
                (3, _) => "POSCTL".into(),
                (4, 2) => "AUTO.TAKEOFF".into(),
                (4, 3) => "AUTO.LOITER".into(),
                (4, 4) => "AUTO.MISSION".into(),
                (4, 5) => "AUTO.RTL".into(),
                (4, 6) => "AUTO.LAND".into(),
                (6, _) => "OFFBOARD".into(),
                (7, _) => "STABILIZED".into(),
                (m, s) => format!("mode {m}.{s}"),
            }
        }
        Autopilot::Other => format!("mode {custom_mode}"),
    }
}

/// Whether a vehicle type hovers on rotors.
pub fn is_copter(t: MavType) -> bool {
    matches!(
        t,
        MavType::MAV_TYPE_QUADROTOR
            | MavType::MAV_TYPE_HEXAROTOR
            | MavType::MAV_TYPE_OCTOROTOR
            | MavType::MAV_TYPE_TRICOPTER
            | MavType::MAV_TYPE_COAXIAL
            | MavType::MAV_TYPE_HELICOPTER
            | MavType::MAV_TYPE_DODECAROTOR
            | MavType::MAV_TYPE_DECAROTOR
    )
}

/// A value and when it arrived (our clock, microseconds).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stamped<T> {
    pub value: T,
    pub at: Micros,
}

impl<T> Stamped<T> {
    pub fn fresh(&self, now: Micros, max_age_us: u64) -> bool {
        now.within_us(self.at, max_age_us)
    }
}

/// Local position and velocity, NED metres and m/s.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LocalPosition {
    pub ned_m: [f32; 3],
    pub vel_ms: [f32; 3],
}

/// The attitude (roll, pitch, yaw; rad) at a moment, with the local position known then.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseSample {
    pub at: Micros,
    pub attitude_rad: [f32; 3],
    pub position: Option<LocalPosition>,
}

/// Something about the FC changed.
#[derive(Debug, Clone, PartialEq)]
pub enum VehicleEvent {
    Found { system_id: u8, autopilot: Autopilot },
    ModeChanged { from: u32, to: u32 },
    Armed(bool),
    Rebooted,
}

#[derive(Debug, Clone, Default)]
pub struct Vehicle {
    pub system_id: Option<u8>,
    pub component_id: u8,
    pub autopilot: Option<Autopilot>,
    /// What kind of vehicle the FC flies (from its first HEARTBEAT).
    pub mavtype: Option<MavType>,
    pub custom_mode: u32,
    pub armed: bool,
    pub heartbeat: Option<Stamped<()>>,
    /// Any frame from the FC.
    pub last_rx: Option<Micros>,
    /// Roll, pitch, yaw, radians.
    pub attitude: Option<Stamped<[f32; 3]>>,
    pub position: Option<Stamped<LocalPosition>>,
    /// Downward rangefinder, metres.
    pub range_m: Option<Stamped<f32>>,
    boot_ms: Option<u32>,
    /// Recent attitude (with the position known then): a frame is placed with the pose of its capture.
    history: std::collections::VecDeque<PoseSample>,
}

impl Vehicle {
    /// Takes in one frame from the link; returns what changed.
    pub fn update(&mut self, now: Micros, f: &Frame) -> Vec<VehicleEvent> {
        let mut ev = Vec::new();
        if let MavMessage::HEARTBEAT(hb) = &f.msg
            && self.system_id.is_none()
            && hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID
            && !matches!(hb.mavtype, MavType::MAV_TYPE_GCS | MavType::MAV_TYPE_ONBOARD_CONTROLLER)
        {
            let ap = match hb.autopilot {
                MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => Autopilot::ArduPilot,
                MavAutopilot::MAV_AUTOPILOT_PX4 => Autopilot::Px4,
                _ => Autopilot::Other,
            };
            self.system_id = Some(f.system_id);
            self.component_id = f.component_id;
            self.autopilot = Some(ap);
            self.mavtype = Some(hb.mavtype);
            self.custom_mode = hb.custom_mode;
            self.armed = hb.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
            ev.push(VehicleEvent::Found { system_id: f.system_id, autopilot: ap });
        }
        if Some(f.system_id) != self.system_id || f.component_id != self.component_id {
            return ev;
        }
        self.last_rx = Some(now);
        match &f.msg {
            MavMessage::HEARTBEAT(hb) => {
                self.heartbeat = Some(Stamped { value: (), at: now });
                if hb.custom_mode != self.custom_mode {
                    ev.push(VehicleEvent::ModeChanged { from: self.custom_mode, to: hb.custom_mode });
                    self.custom_mode = hb.custom_mode;
                }
                let armed = hb.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                if armed != self.armed {
                    self.armed = armed;
                    ev.push(VehicleEvent::Armed(armed));
                }
            }
            MavMessage::ATTITUDE(a) => {
                if let Some(b) = self.boot_ms
                    && a.time_boot_ms.saturating_add(1000) < b
                {
                    ev.push(VehicleEvent::Rebooted);
                }
                self.boot_ms = Some(a.time_boot_ms);
                if [a.roll, a.pitch, a.yaw].iter().all(|v| v.is_finite()) {
                    self.attitude = Some(Stamped { value: [a.roll, a.pitch, a.yaw], at: now });
                    let pos = self.position.filter(|p| p.fresh(now, 500_000)).map(|p| p.value);
                    self.history.push_back(PoseSample {
                        at: now,
                        attitude_rad: [a.roll, a.pitch, a.yaw],
                        position: pos,
                    });
                    while self.history.front().is_some_and(|h| now.us_since(h.at) > 2_000_000) {
                        self.history.pop_front();
                    }
                }
            }
            MavMessage::LOCAL_POSITION_NED(p) => {
                let v = [p.x, p.y, p.z, p.vx, p.vy, p.vz];
                if v.iter().all(|x| x.is_finite()) {
                    self.position = Some(Stamped {
                        value: LocalPosition { ned_m: [p.x, p.y, p.z], vel_ms: [p.vx, p.vy, p.vz] },
                        at: now,
                    });
                }
            }
            MavMessage::DISTANCE_SENSOR(d)
                if d.orientation == MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270
                    && d.current_distance >= d.min_distance
                    && d.current_distance <= d.max_distance
                    && d.current_distance > 0 =>
            {
                self.range_m = Some(Stamped { value: f32::from(d.current_distance) * 0.01, at: now });
            }
            _ => {}
        }
        ev
    }

    /// Attitude and position at `t` (the last attitude sample not after it, at most 200 ms older).
    pub fn pose_at(&self, t: Micros) -> Option<PoseSample> {
        self.history.iter().rev().find(|h| h.at <= t).filter(|h| t.us_since(h.at) <= 200_000).copied()
    }

    /// A multicopter: the only vehicles Talus steers (ArduPilot's custom_mode 4 is GUIDED only on
    /// copters; a plane or a rover would read another mode, and hover is what the survey needs).
    pub fn is_copter(&self) -> bool {
        self.mavtype.is_some_and(is_copter)
    }

    /// The mode in which the FC follows a companion's setpoints (GUIDED / OFFBOARD).
    pub fn in_steering_mode(&self) -> bool {
        self.autopilot.is_some_and(|a| a.is_steering_mode(self.custom_mode))
    }

    pub fn mode(&self) -> String {
        mode_name(self.autopilot.unwrap_or(Autopilot::Other), self.custom_mode)
    }

    /// Heard from the FC within `max_age_us`.
    pub fn alive(&self, now: Micros, max_age_us: u64) -> bool {
        self.last_rx.is_some_and(|t| now.within_us(t, max_age_us))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::MavlinkVersion;
    use mavlink::dialects::common::{ATTITUDE_DATA, HEARTBEAT_DATA, MavState};

    fn frame(msg: MavMessage) -> Frame {
        Frame {
            version: MavlinkVersion::V2,
            system_id: 1,
            component_id: 1,
            sequence: 0,
            signed: false,
            msg,
            raw: Vec::new(),
        }
    }

    fn attitude(time_boot_ms: u32) -> Frame {
        frame(MavMessage::ATTITUDE(ATTITUDE_DATA { time_boot_ms, ..ATTITUDE_DATA::default() }))
    }

    /// The FC's boot clock is its own: one near u32::MAX (49 days up, or a corrupt value) must neither
    /// overflow nor read as a reboot; going back by more than a second does.
    #[test]
    fn boot_times_near_the_end_of_u32_never_overflow() {
        let mut v = Vehicle::default();
        let hb = HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        };
        v.update(Micros(0), &frame(MavMessage::HEARTBEAT(hb)));
        assert!(v.update(Micros(1), &attitude(u32::MAX - 10)).is_empty());
        assert!(v.update(Micros(2), &attitude(u32::MAX)).is_empty());
        assert_eq!(v.update(Micros(3), &attitude(5)), vec![VehicleEvent::Rebooted]);
    }
}
