//! Time as the flight side counts it: [`Micros`], a moment in microseconds on the caller's clock (Unix
//! time for a real flight, the simulated clock in SITL and replays). A newtype, so a moment is never
//! mixed up with a span or a count, and every difference saturates instead of wrapping.

use serde::{Deserialize, Serialize};

/// A moment, microseconds on the caller's clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Micros(pub u64);

impl Micros {
    /// The moment `s` seconds after this one.
    pub fn plus_s(self, s: f64) -> Micros {
        Micros(self.0.saturating_add((s.max(0.0) * 1e6) as u64))
    }

    /// The moment `us` microseconds after this one.
    pub fn plus_us(self, us: u64) -> Micros {
        Micros(self.0.saturating_add(us))
    }

    /// Microseconds from `earlier` to this moment (0 when `earlier` is later).
    pub fn us_since(self, earlier: Micros) -> u64 {
        self.0.saturating_sub(earlier.0)
    }

    /// Seconds from `earlier` to this moment (0 when `earlier` is later).
    pub fn secs_since(self, earlier: Micros) -> f64 {
        self.us_since(earlier) as f64 * 1e-6
    }

    /// Whether this moment lies at most `max_age_us` after `then`.
    pub fn within_us(self, then: Micros, max_age_us: u64) -> bool {
        self.us_since(then) <= max_age_us
    }
}

impl std::fmt::Display for Micros {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} us", self.0)
    }
}
