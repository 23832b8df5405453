//! Arbitrary bytes become camera, depth (u16 or f32) and mask; whatever validation accepts must measure
//! without panicking, and every volume must be finite.
#![no_main]

use libfuzzer_sys::fuzz_target;
use talus_core::grid::GridConfig;
use talus_core::{Cell, DepthFrame, Intrinsics, Mask, MeasureConfig, ObjectKind, Observation, Repose, measure::plan_heap, measure_heap};

fn f32_at(b: &[u8], i: usize) -> f32 {
    b.get(i..i + 4).map_or(0.0, |s| f32::from_le_bytes([s[0], s[1], s[2], s[3]]))
}

fuzz_target!(|data: &[u8]| {
    if data.len() < 24 {
        return;
    }
    let w = u32::from(data[0] % 48) + 1;
    let h = u32::from(data[1] % 48) + 1;
    let mode = data[2];
    let k = match Intrinsics::new(w, h, f32_at(data, 4), f32_at(data, 8), f32_at(data, 12), f32_at(data, 16)) {
        Ok(k) => k,
        Err(_) => Intrinsics::new(w, h, 40.0, 40.0, w as f32 / 2.0, h as f32 / 2.0).expect("valid fallback"),
    };
    let body = &data[20..];
    let n = (w * h) as usize;
    let depth_u16: Vec<u16> = (0..n).map(|i| body.get(i * 2..i * 2 + 2).map_or(0, |s| u16::from_le_bytes([s[0], s[1]]))).collect();
    let depth_f32: Vec<f32> = (0..n).map(|i| f32_at(body, i * 4)).collect();
    let mask: Vec<u8> = (0..n).map(|i| body.get(n * 2 + i).map_or(0, |&m| m % 4)).collect();
    let scale = if mode & 1 == 0 { 1000.0 } else { f32_at(data, 20).abs() + 1e-3 };
    let frame = if mode & 2 == 0 {
        DepthFrame::from_u16(w, h, &depth_u16, scale)
    } else {
        DepthFrame::from_f32_m(w, h, &depth_f32)
    };
    let Ok(frame) = frame else { return };
    let Ok(m) = Mask::from_u8(w, h, &mask) else { return };
    let Ok(obs) = Observation::new(k, frame, m) else { return };
    let repose = match mode >> 4 {
        0 => Repose::Deg(f32_at(data, 20)),
        1 => Repose::Deg(34.0),
        _ => Repose::Mimic { fallback_deg: 30.0 },
    };
    let cfg = MeasureConfig {
        repose,
        grid: GridConfig {
            cell_m: if mode & 4 != 0 { Some(f32_at(data, 16).abs()) } else { None },
            max_cells: 1 << 18,
            kind: if mode & 8 != 0 { ObjectKind::Pit } else { ObjectKind::Heap },
            ..GridConfig::default()
        },
        ..MeasureConfig::default()
    };
    for id in obs.mask().ids::<4>() {
        let Ok((_, plan)) = plan_heap(&obs, id, &cfg) else { continue };
        let mut cells = vec![Cell::default(); plan.cells()];
        if let Ok(r) = measure_heap(&obs, id, &cfg, &mut cells) {
            assert!(r.volume_m3.is_finite() && r.sigma_m3.is_finite() && r.sigma_m3 >= 0.0, "{r:?}");
            assert!(r.fill_m3.is_finite() && r.cut_m3.is_finite(), "{r:?}");
        }
    }
});
