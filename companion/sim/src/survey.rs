//! A survey pattern flown over a pile too big for one view, as a recording would have it: the shots
//! (where the vehicle truly was when each frame was captured) and the telemetry the flight controller
//! reported meanwhile, whose position drifts as GPS-free optical-flow navigation does and whose
//! attitude is a little off.

use crate::scene::{EPOCH_US, Rng};
use talus_data::VehiclePose;

/// The pattern: boustrophedon lines along north, over a rectangle of the local frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pattern {
    /// Where the lines start and end (north, m) and where they lie (east, m), centre to centre.
    pub north_m: [f64; 2],
    pub east_m: [f64; 2],
    /// Distance between shots along a line, and between lines, m.
    pub along_m: f64,
    pub across_m: f64,
    /// Camera height above the takeoff ground, m.
    pub height_m: f64,
    /// Cruise speed between shots, m/s, and the pause at each shot, s.
    pub speed_ms: f64,
    pub pause_s: f64,
    /// Position drift of the reported position, a random walk: horizontal and vertical, m/sqrt(s).
    pub drift_m_per_sqrt_s: f64,
    pub drift_z_m_per_sqrt_s: f64,
    /// The true attitude wanders this much (1 sigma, rad); the reported one is off by `att_noise_rad`.
    pub sway_rad: f64,
    pub att_noise_rad: f64,
}

/// One frame's capture: when, and the vehicle's true pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shot {
    pub captured_us: u64,
    pub truth: VehiclePose,
}

/// The flight: its shots and the telemetry (time, reported pose) at 10 Hz.
#[derive(Debug, Clone, PartialEq)]
pub struct Flight {
    pub shots: Vec<Shot>,
    pub telemetry: Vec<(u64, VehiclePose)>,
}

const TELEMETRY_DT_S: f64 = 0.1;

impl Pattern {
    /// The shots' true places in flying order: up the first line, down the next.
    pub fn waypoints(&self) -> Vec<[f64; 2]> {
        let count = |span: [f64; 2], step: f64| ((span[1] - span[0]) / step).round().max(0.0) as usize + 1;
        let (n_along, n_lines) = (count(self.north_m, self.along_m), count(self.east_m, self.across_m));
        let mut out = Vec::with_capacity(n_along * n_lines);
        for line in 0..n_lines {
            let e = self.east_m[0] + line as f64 * self.across_m;
            for k in 0..n_along {
                let k = if line % 2 == 0 { k } else { n_along - 1 - k };
                out.push([self.north_m[0] + k as f64 * self.along_m, e]);
            }
        }
        out
    }

    /// Flies the pattern (simulated, in 0.1 s steps): straight legs at the cruise speed, a pause at
    /// each shot with the frame captured in its middle.
    pub fn fly(&self, seed: u64) -> Flight {
        let mut rng = Rng::new(seed ^ 0x050A_7E12);
        let mut att_rng = Rng::new(seed ^ 0xA77_17DE);
        let mut drift = [0.0f64; 3];
        let (sh, sz) =
            (self.drift_m_per_sqrt_s * TELEMETRY_DT_S.sqrt(), self.drift_z_m_per_sqrt_s * TELEMETRY_DT_S.sqrt());
        let mut sway = [0.0f64; 2];
        let mut t_s = 0.0f64;
        let mut flight = Flight { shots: Vec::new(), telemetry: Vec::new() };
        let points = self.waypoints();
        let Some(&first) = points.first() else { return flight };
        let mut at = first;
        let mut step = |at: [f64; 2], t_s: &mut f64, flight: &mut Flight| {
            for (d, s) in drift.iter_mut().zip([sh, sh, sz]) {
                *d += s * rng.gauss();
            }
            // The attitude sways slowly (an AR(1) with a few seconds' memory), as in light wind.
            for a in &mut sway {
                *a = 0.95 * *a + (1.0f64 - 0.95 * 0.95).sqrt() * self.sway_rad * att_rng.gauss();
            }
            let truth = VehiclePose { ned_m: [at[0], at[1], -self.height_m], attitude_rad: [sway[0], sway[1], 0.0] };
            let reported = VehiclePose {
                ned_m: [at[0] + drift[0], at[1] + drift[1], -self.height_m + drift[2]],
                attitude_rad: [
                    sway[0] + self.att_noise_rad * att_rng.gauss(),
                    sway[1] + self.att_noise_rad * att_rng.gauss(),
                    self.att_noise_rad * att_rng.gauss(),
                ],
            };
            flight.telemetry.push((EPOCH_US + (*t_s * 1e6).round() as u64, reported));
            *t_s += TELEMETRY_DT_S;
            truth
        };
        for &p in &points {
            // The leg to the shot.
            let leg = ((p[0] - at[0]).powi(2) + (p[1] - at[1]).powi(2)).sqrt();
            let steps = (leg / (self.speed_ms * TELEMETRY_DT_S)).ceil() as usize;
            for k in 1..=steps {
                let f = k as f64 / steps as f64;
                step([at[0] + f * (p[0] - at[0]), at[1] + f * (p[1] - at[1])], &mut t_s, &mut flight);
            }
            at = p;
            // The pause; the frame is taken halfway through it, from the pose of that moment.
            let pause = (self.pause_s / TELEMETRY_DT_S).round().max(1.0) as usize;
            for k in 0..pause {
                let captured_us = EPOCH_US + (t_s * 1e6).round() as u64;
                let truth = step(at, &mut t_s, &mut flight);
                if k == pause / 2 {
                    flight.shots.push(Shot { captured_us, truth });
                }
            }
        }
        flight
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pattern_flies_every_shot_and_drifts() {
        let p = Pattern {
            north_m: [-8.0, 8.0],
            east_m: [-4.0, 4.0],
            along_m: 4.0,
            across_m: 8.0,
            height_m: 12.0,
            speed_ms: 2.0,
            pause_s: 1.0,
            drift_m_per_sqrt_s: 0.05,
            drift_z_m_per_sqrt_s: 0.02,
            sway_rad: 0.02,
            att_noise_rad: 0.002,
        };
        let w = p.waypoints();
        assert_eq!(w.len(), 10);
        assert_eq!((w[4], w[5], w[9]), ([8.0, -4.0], [8.0, 4.0], [-8.0, 4.0]));
        let f = p.fly(3);
        assert_eq!(f.shots.len(), 10);
        assert!(f.shots.windows(2).all(|s| s[1].captured_us > s[0].captured_us));
        // The reported position has wandered off the truth by the end, but not absurdly.
        let (t_end, last) = *f.telemetry.last().unwrap();
        let secs = (t_end - EPOCH_US) as f64 / 1e6;
        let off = ((last.ned_m[0] + 8.0).powi(2) + (last.ned_m[1] - 4.0).powi(2)).sqrt();
        assert!(off > 0.0 && off < 6.0 * 0.05 * secs.sqrt(), "{off} after {secs} s");
    }
}
