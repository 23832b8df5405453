//! Time for the flight side: the companion itself reads no clock (time comes with every input); the
//! runner asks one of these. [`WallClock`] is real time (scaled, for demos that run faster); the
//! [`SimulatedClock`] jumps to whatever time the loop waits for, so SITL scenarios and replays run as
//! fast as the machine allows and give the same bytes every time.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};
use talus_data::Micros;
pub use talus_data::source::Clock;

/// The companion's tick: inputs that arrive during one are handled at its end.
pub const TICK_US: u64 = 10_000;

/// Wall time since `start`, times `speed`, after `t0_us` (Unix microseconds for a real flight).
#[derive(Debug, Clone, Copy)]
pub struct WallClock {
    pub start: Instant,
    pub t0_us: u64,
    pub speed: f64,
}

impl WallClock {
    /// Real time from now on, reading `t0_us` now.
    pub fn starting_at(t0_us: u64, speed: f64) -> Self {
        Self { start: Instant::now(), t0_us, speed }
    }

    /// Real time, reading Unix microseconds (signing timestamps and site logs need the date).
    pub fn unix() -> Self {
        Self::starting_at(unix_now_us(), 1.0)
    }
}

impl Clock for WallClock {
    fn now(&self) -> Micros {
        Micros(self.t0_us + (self.start.elapsed().as_secs_f64() * 1e6 * self.speed) as u64)
    }
    fn sleep_until(&self, t: Micros) {
        let wait_us = t.us_since(self.now());
        if wait_us > 0 {
            std::thread::sleep(Duration::from_secs_f64(wait_us as f64 * 1e-6 / self.speed));
        }
    }
}

/// Simulated time: it reads what the loop last waited for, and waiting takes no time.
#[derive(Debug, Default)]
pub struct SimulatedClock {
    now_us: AtomicU64,
}

impl SimulatedClock {
    pub fn starting_at(t0: Micros) -> Self {
        Self { now_us: AtomicU64::new(t0.0) }
    }
}

impl Clock for SimulatedClock {
    fn now(&self) -> Micros {
        Micros(self.now_us.load(Ordering::Relaxed))
    }
    fn sleep_until(&self, t: Micros) {
        self.now_us.fetch_max(t.0, Ordering::Relaxed);
    }
}

/// Microseconds since the Unix epoch, from the system clock.
pub fn unix_now_us() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_micros() as u64)
}
