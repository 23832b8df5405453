//! `telemetry.tlog` beside a dataset: MAVLink records (8-byte big-endian microsecond timestamp, then one
//! raw frame) from which the hover's rangefinder height and attitude are taken, for the declared
//! camera-height fallback when no ground is visible; and where and when the hover was (local position,
//! heading, the log's UTC time, the flight's UUID), which places its heaps in the site's history.

use crate::error::InputError;
use crate::wire::TlogReader;
use anyhow::Result;
use mavlink::dialects::common::{MavMessage, MavSensorOrientation};
use std::path::Path;

/// What the log says about the hover.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Telemetry {
    /// Median downward rangefinder reading, m.
    pub range_m: Option<f32>,
    /// Mean roll and pitch, degrees.
    pub roll_deg: f32,
    pub pitch_deg: f32,
    /// Frames decoded, and frames skipped (unknown message, bad checksum, truncated).
    pub decoded: usize,
    pub skipped: usize,
    /// Median LOCAL_POSITION_NED (north, east, down), m.
    pub position_ned_m: Option<[f32; 3]>,
    /// Mean heading, degrees (circular mean of ATTITUDE yaw).
    pub yaw_deg: Option<f32>,
    /// Timestamp of the first decoded record: UTC microseconds since the Unix epoch (QGroundControl and
    /// MAVProxy write wall-clock time there).
    pub start_us: Option<u64>,
    /// FLIGHT_INFORMATION's flight UUID: one per flight, so one local frame.
    pub flight_uuid: Option<u64>,
}

/// Decodes every record it can; a record that fails is skipped and counted, never fatal.
pub fn parse(bytes: &[u8]) -> Telemetry {
    let mut t = Telemetry::default();
    let (mut ranges, mut roll, mut pitch, mut att_n) = (Vec::new(), 0.0f64, 0.0f64, 0u32);
    let (mut yaw_s, mut yaw_c) = (0.0f64, 0.0f64);
    let mut pos: [Vec<f32>; 3] = Default::default();
    let mut records = TlogReader::new(bytes);
    for rec in records.by_ref() {
        let mut reader = mavlink::MavlinkReader::new(rec.frame);
        match reader.read_any_message::<MavMessage>() {
            Ok((_, msg)) => {
                t.decoded += 1;
                t.start_us.get_or_insert(rec.t_us);
                match msg {
                    MavMessage::DISTANCE_SENSOR(d)
                        if d.orientation == MavSensorOrientation::MAV_SENSOR_ROTATION_PITCH_270
                            && d.current_distance > 0
                            && d.current_distance >= d.min_distance
                            && d.current_distance <= d.max_distance =>
                    {
                        ranges.push(f32::from(d.current_distance) * 0.01);
                    }
                    MavMessage::ATTITUDE(a) => {
                        roll += f64::from(a.roll);
                        pitch += f64::from(a.pitch);
                        yaw_s += f64::from(a.yaw).sin();
                        yaw_c += f64::from(a.yaw).cos();
                        att_n += 1;
                    }
                    MavMessage::LOCAL_POSITION_NED(l) if l.x.is_finite() && l.y.is_finite() && l.z.is_finite() => {
                        pos[0].push(l.x);
                        pos[1].push(l.y);
                        pos[2].push(l.z);
                    }
                    MavMessage::FLIGHT_INFORMATION(f) if f.flight_uuid != 0 => t.flight_uuid = Some(f.flight_uuid),
                    _ => {}
                }
            }
            Err(_) => t.skipped += 1,
        }
    }
    t.skipped += records.skipped;
    if !ranges.is_empty() {
        ranges.sort_by(f32::total_cmp);
        t.range_m = Some(ranges[ranges.len() / 2]);
    }
    if att_n > 0 {
        t.roll_deg = (roll / f64::from(att_n)).to_degrees() as f32;
        t.pitch_deg = (pitch / f64::from(att_n)).to_degrees() as f32;
        t.yaw_deg = Some(yaw_s.atan2(yaw_c).to_degrees() as f32);
    }
    if !pos[0].is_empty() {
        let mut m = [0.0f32; 3];
        for (axis, v) in m.iter_mut().zip(pos.iter_mut()) {
            v.sort_by(f32::total_cmp);
            *axis = v[v.len() / 2];
        }
        t.position_ned_m = Some(m);
    }
    t
}

/// Reads a tlog file.
pub fn read(path: &Path) -> Result<Telemetry> {
    let bytes = std::fs::read(path).map_err(|e| InputError(format!("{}: cannot read: {e}", path.display())))?;
    Ok(parse(&bytes))
}

impl Telemetry {
    /// The level-ground plane this telemetry implies for a camera looking straight down through the
    /// body (image top towards the nose): height = range * cos(roll) * cos(pitch), and the camera's
    /// down direction from the attitude.
    pub fn ground_plane(&self) -> Option<talus_core::Plane> {
        let r = self.range_m?;
        let (roll, pitch) = (f64::from(self.roll_deg).to_radians(), f64::from(self.pitch_deg).to_radians());
        let height = f64::from(r) * roll.cos() * pitch.cos();
        // Gravity in camera axes (x = body right, y = body back, z = body down):
        // (sin roll cos pitch, sin pitch, cos roll cos pitch); our plane takes (tan tilt_y, tan tilt_x, 1).
        let tilt_y = roll.to_degrees();
        let tilt_x = (pitch.tan() / roll.cos()).atan().to_degrees();
        talus_core::Plane::from_camera_height(height as f32, tilt_x as f32, tilt_y as f32)
    }
}

/// Writes records (test and recording helper): each frame with its timestamp.
pub fn encode(records: &[(u64, MavMessage)]) -> Vec<u8> {
    let mut out = Vec::new();
    for (i, (t_us, msg)) in records.iter().enumerate() {
        out.extend(t_us.to_be_bytes());
        let header = mavlink::MavHeader { system_id: 1, component_id: 1, sequence: i as u8 };
        // Writing into a Vec cannot fail.
        let _ = mavlink::write_v2_msg(&mut out, header, msg);
    }
    out
}
