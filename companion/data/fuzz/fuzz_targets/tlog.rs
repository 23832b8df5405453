//! Arbitrary bytes as a tlog: the reader must end (always moving forward), never panic, account for
//! every byte it passes (records or skipped places), and the telemetry summary must be finite.
#![no_main]

use libfuzzer_sys::fuzz_target;
use talus_data::wire::TlogReader;

fuzz_target!(|data: &[u8]| {
    let mut r = TlogReader::new(data);
    let mut bytes = 0usize;
    for rec in r.by_ref() {
        assert!(!rec.frame.is_empty() && rec.frame.len() <= 280);
        bytes += 8 + rec.frame.len();
    }
    assert!(bytes <= data.len());
    let t = talus_data::tlog::parse(data);
    assert!(t.range_m.is_none_or(f32::is_finite));
    assert!(t.roll_deg.is_finite() && t.pitch_deg.is_finite());
});
