//! The vehicle's track in a tlog: every LOCAL_POSITION_NED and ATTITUDE with its record time, and the
//! pose at any moment between them, which is where a frame captured then was seen from (a survey
//! pattern's frames are placed by it before they are registered).

use crate::source::VehiclePose;
use crate::time::Micros;
use crate::wire::TlogReader;
use mavlink::dialects::common::MavMessage;

/// Telemetry further than this from a frame's time (before the first sample, after the last, or
/// across a gap) gives it no pose: a pose is never extrapolated far.
const MAX_GAP_US: u64 = 1_000_000;

/// One sample: when (the tlog record's time, the recorder's clock) and the value.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Sample {
    t_us: u64,
    value: [f64; 3],
}

/// Positions (NED, m) and attitudes (roll, pitch, yaw; rad), each in time order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Track {
    positions: Vec<Sample>,
    attitudes: Vec<Sample>,
}

impl Track {
    /// Decodes what it can of a tlog (records that fail are skipped, as for [`crate::tlog::parse`]).
    pub fn parse(bytes: &[u8]) -> Self {
        let mut t = Track::default();
        for rec in TlogReader::new(bytes) {
            let mut reader = mavlink::MavlinkReader::new(rec.frame);
            match reader.read_any_message::<MavMessage>() {
                Ok((_, MavMessage::LOCAL_POSITION_NED(l))) if [l.x, l.y, l.z].iter().all(|v| v.is_finite()) => {
                    t.positions.push(Sample { t_us: rec.t_us, value: [l.x, l.y, l.z].map(f64::from) });
                }
                Ok((_, MavMessage::ATTITUDE(a))) if [a.roll, a.pitch, a.yaw].iter().all(|v| v.is_finite()) => {
                    t.attitudes.push(Sample { t_us: rec.t_us, value: [a.roll, a.pitch, a.yaw].map(f64::from) });
                }
                _ => {}
            }
        }
        // Stable: equal times keep their order in the log.
        t.positions.sort_by_key(|s| s.t_us);
        t.attitudes.sort_by_key(|s| s.t_us);
        t
    }

    /// Position samples in the log.
    pub fn positions(&self) -> usize {
        self.positions.len()
    }

    /// The pose at `t`, interpolated linearly between the samples around it (yaw the short way round);
    /// `None` when either stream has no sample within a second on each side.
    pub fn pose_at(&self, t: Micros) -> Option<VehiclePose> {
        let ned_m = interpolate(&self.positions, t.0, false)?;
        let attitude_rad = interpolate(&self.attitudes, t.0, true)?;
        Some(VehiclePose { ned_m, attitude_rad })
    }
}

fn interpolate(samples: &[Sample], t_us: u64, wrap_last: bool) -> Option<[f64; 3]> {
    let after = samples.partition_point(|s| s.t_us < t_us);
    let next = samples.get(after);
    let prev = after.checked_sub(1).and_then(|i| samples.get(i));
    match (prev, next) {
        (Some(a), Some(b)) if b.t_us.saturating_sub(a.t_us) <= 2 * MAX_GAP_US => {
            let span = b.t_us.saturating_sub(a.t_us);
            let f = if span == 0 { 0.0 } else { (t_us - a.t_us) as f64 / span as f64 };
            let mut out = [0.0; 3];
            for (i, o) in out.iter_mut().enumerate() {
                let mut d = b.value[i] - a.value[i];
                if wrap_last && i == 2 {
                    d = (d + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
                }
                *o = a.value[i] + f * d;
            }
            Some(out)
        }
        (Some(a), None) if t_us.saturating_sub(a.t_us) <= MAX_GAP_US => Some(a.value),
        (None, Some(b)) if b.t_us.saturating_sub(t_us) <= MAX_GAP_US => Some(b.value),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{ATTITUDE_DATA, LOCAL_POSITION_NED_DATA};

    fn pos(t_us: u64, x: f32) -> (u64, MavMessage) {
        (t_us, MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA { x, y: -x, z: -10.0, ..Default::default() }))
    }
    fn att(t_us: u64, yaw: f32) -> (u64, MavMessage) {
        (t_us, MavMessage::ATTITUDE(ATTITUDE_DATA { roll: 0.01, pitch: -0.02, yaw, ..Default::default() }))
    }

    #[test]
    fn poses_are_interpolated_and_never_extrapolated_far() {
        let bytes = crate::tlog::encode(&[
            pos(1_000_000, 0.0),
            att(1_000_000, 3.1),
            pos(1_200_000, 2.0),
            att(1_200_000, -3.1),
            pos(9_000_000, 5.0),
            att(9_000_000, 0.0),
        ]);
        let t = Track::parse(&bytes);
        assert_eq!(t.positions(), 3);
        let p = t.pose_at(Micros(1_050_000)).unwrap();
        assert!((p.ned_m[0] - 0.5).abs() < 1e-9 && (p.ned_m[1] + 0.5).abs() < 1e-9 && p.ned_m[2] == -10.0, "{p:?}");
        // Yaw from 3.1 to -3.1 crosses pi, not zero.
        let yaw = t.pose_at(Micros(1_100_000)).unwrap().attitude_rad[2];
        assert!((yaw.abs() - std::f64::consts::PI).abs() < 1e-6, "{yaw}");
        // Inside the long gap, and well before or after the track: no pose.
        assert!(t.pose_at(Micros(5_000_000)).is_none());
        assert!(
            t.pose_at(Micros(0)).is_some()
                && Track::parse(&crate::tlog::encode(&[pos(3_000_000, 1.0), att(3_000_000, 0.0)]))
                    .pose_at(Micros(0))
                    .is_none()
        );
        assert!(t.pose_at(Micros(10_500_000)).is_none());
        assert!(t.pose_at(Micros(9_500_000)).is_some());
        assert!(Track::parse(b"not a tlog").pose_at(Micros(0)).is_none());
    }
}
