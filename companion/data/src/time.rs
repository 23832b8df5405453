//! Time as the flight side counts it: [`Micros`], a moment in microseconds on the caller's clock (Unix
//! time for a real flight, the simulated clock in SITL and replays). A newtype, so a moment is never
//! mixed up with a span or a count, and every difference saturates instead of wrapping. Also UTC dates
//! as people read them ([`utc`]) and as they type them ([`parse_time_us`]).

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

/// A UTC time as `YYYY-MM-DD HH:MM:SS` (civil-from-days, proleptic Gregorian).
pub fn utc(t_us: u64) -> String {
    let secs = t_us / 1_000_000;
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}-{m:02}-{d:02} {:02}:{:02}:{:02}", rem / 3600, rem % 3600 / 60, rem % 60)
}

/// Parses a time given on the command line: Unix seconds, or `YYYY-MM-DDTHH:MM:SSZ` (UTC).
pub fn parse_time_us(s: &str) -> Option<u64> {
    if let Ok(v) = s.parse::<f64>() {
        return (v >= 0.0 && v.is_finite()).then_some((v * 1e6) as u64);
    }
    let s = s.trim_end_matches('Z');
    let (date, time) = s.split_once(['T', ' '])?;
    let mut d = date.split('-').map(|x| x.parse::<i64>().ok());
    let (y, m, dd) = (d.next()??, d.next()??, d.next()??);
    let mut t = time.split(':').map(|x| x.parse::<f64>().ok());
    let (hh, mm, ss) = (t.next()??, t.next()??, t.next().flatten().unwrap_or(0.0));
    if !(1..=12).contains(&m) || !(1..=31).contains(&dd) {
        return None;
    }
    // days-from-civil.
    let y2 = if m <= 2 { y - 1 } else { y };
    let era = y2.div_euclid(400);
    let yoe = y2.rem_euclid(400);
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + dd - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146_097 + doe - 719_468;
    let secs = days as f64 * 86_400.0 + hh * 3600.0 + mm * 60.0 + ss;
    (secs >= 0.0).then_some((secs * 1e6) as u64)
}

#[cfg(test)]
mod tests {
    #[test]
    fn times_round_trip() {
        let t = super::parse_time_us("2026-12-15T07:30:05Z").unwrap();
        assert_eq!(super::utc(t), "2026-12-15 07:30:05");
        assert_eq!(super::utc(0), "1970-01-01 00:00:00");
        assert_eq!(super::parse_time_us("951782400"), Some(951_782_400_000_000));
        assert_eq!(super::utc(951_782_400_000_000), "2000-02-29 00:00:00");
    }
}
