//! Invariants of the core (STYLE.md), end to end: volume >= 0 on a non-negative surface; a larger mask
//! never gives less volume there; a hole costs little on a pile at repose; the same input gives the same
//! bits. (Infill never lowering a measured cell is checked on the grid itself in talus-core's unit tests.)

use proptest::prelude::*;
use talus_core::selftest::{ConeScene, UNITS_PER_M};
use talus_core::{Cell, DepthFrame, Mask, MeasureConfig, Observation, Repose, measure_heap};

fn scene(radius_m: f32, height_m: f32, hole_px: u32) -> ConeScene {
    ConeScene {
        width: 160,
        height: 120,
        focal_px: 120.0,
        camera_height_m: 1.0,
        radius_m,
        height_m,
        noise_m: 0.0,
        hole_px,
        pit: false,
        base: talus_core::BaseSurface::Plane,
    }
}

fn measure_with(s: &ConeScene, mask_edit: impl Fn(&mut [u8], u32, u32), repose: Repose) -> talus_core::HeapMeasurement {
    let mut depth = vec![0u16; s.pixels()];
    let mut mask = vec![0u8; s.pixels()];
    s.render(&mut depth, &mut mask).unwrap();
    mask_edit(&mut mask, s.width, s.height);
    let obs = Observation::new(
        s.camera().unwrap(),
        DepthFrame::from_u16(s.width, s.height, &depth, UNITS_PER_M).unwrap(),
        Mask::from_u8(s.width, s.height, &mask).unwrap(),
    )
    .unwrap();
    // A fixed cell: the derived one follows the heap's mean depth, which a different mask changes.
    let grid = talus_core::GridConfig { cell_m: Some(0.016), ..Default::default() };
    let kind = if s.pit { talus_core::ObjectKind::Pit } else { talus_core::ObjectKind::Heap };
    let grid = talus_core::GridConfig { kind, ..grid };
    let cfg = MeasureConfig { repose, grid, ..MeasureConfig::default() };
    let mut cells = vec![Cell::default(); 1 << 18];
    measure_heap(&obs, 1, &cfg, &mut cells).unwrap()
}

/// Grows the heap's mask by `r` pixels (a square), onto ground only.
fn dilate(mask: &mut [u8], w: u32, h: u32, r: i32) {
    let src = mask.to_vec();
    for v in 0..h as i32 {
        for u in 0..w as i32 {
            let near = (-r..=r).any(|dv| {
                (-r..=r).any(|du| {
                    let (x, y) = (u + du, v + dv);
                    x >= 0 && y >= 0 && x < w as i32 && y < h as i32 && src[(y as u32 * w + x as u32) as usize] == 1
                })
            });
            if near {
                mask[(v as u32 * w + u as u32) as usize] = 1;
            }
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    #[test]
    fn volume_is_never_negative(r in 0.12f32..0.3, slope in 0.2f32..0.9, hole in 0u32..6) {
        let m = measure_with(&scene(r, r * slope, hole), |_, _, _| {}, Repose::Mimic { fallback_deg: 34.0 });
        prop_assert!(m.volume_m3 >= 0.0, "{m:?}");
        prop_assert!(m.sigma_m3 >= 0.0 && m.sigma_m3.is_finite());
    }

    #[test]
    fn a_larger_mask_never_gives_less_volume(r in 0.12f32..0.3, slope in 0.2f32..0.9, grow in 1i32..6) {
        let s = scene(r, r * slope, 0);
        let base = measure_with(&s, |_, _, _| {}, Repose::Deg(34.0));
        let big = measure_with(&s, |m, w, h| dilate(m, w, h, grow), Repose::Deg(34.0));
        // Noise-free ground is exactly zero height, so extra ground cells add exactly nothing.
        prop_assert!(big.volume_m3 >= base.volume_m3 - 1e-12, "{} < {}", big.volume_m3, base.volume_m3);
    }

    #[test]
    fn a_hole_in_a_cone_at_repose_costs_under_one_percent(r in 0.15f32..0.3, hole in 2u32..8) {
        // A cone at exactly its repose angle with a hole punched in its flank: the repose fill rebuilds
        // the flank, so the volume stays within discretisation error (16 mm cells here) of the full cone.
        let s = scene(r, r * 34f32.to_radians().tan(), 0);
        let full = measure_with(&s, |_, _, _| {}, Repose::Deg(34.0));
        let holed = measure_with(&scene(r, r * 34f32.to_radians().tan(), hole), |_, _, _| {}, Repose::Deg(34.0));
        prop_assert!(holed.hole_pixels > 0 && holed.infilled_m3 >= 0.0);
        prop_assert!((holed.volume_m3 / full.volume_m3 - 1.0).abs() < 0.01, "{} vs {}", holed.volume_m3, full.volume_m3);
    }

    #[test]
    fn a_pit_measures_like_the_heap_it_mirrors(r in 0.12f32..0.3, slope in 0.3f32..0.67, hole in 0u32..8) {
        // The same cone standing up and dug in: the same volume within the grid's discretisation, all
        // of it cut, none of it fill. Fine pixels (3 mm at 1 m, about 30 per 16 mm cell): at the coarse
        // scenes' 8 mm, where a cell holds two samples, where a sample falls in its cell biases a heap up
        // and a pit down by 5-13 %; here the same effect is under 1 % each way on the shallowest cone.
        let fine = ConeScene { width: 480, height: 360, focal_px: 360.0, ..scene(r, r * slope, 0) };
        let heap = measure_with(&fine, |_, _, _| {}, Repose::Deg(34.0));
        let pit = measure_with(&ConeScene { pit: true, ..fine }, |_, _, _| {}, Repose::Deg(34.0));
        prop_assert_eq!(pit.kind, talus_core::ObjectKind::Pit);
        let truth = fine.true_volume_m3();
        prop_assert!((heap.volume_m3 / truth - 1.0).abs() < 0.02, "heap {} vs {truth}", heap.volume_m3);
        prop_assert!((pit.volume_m3 / truth - 1.0).abs() < 0.02, "pit {} vs {truth}", pit.volume_m3);
        prop_assert!(pit.fill_m3 < 0.01 * pit.volume_m3 && (pit.cut_m3 - pit.fill_m3 - pit.volume_m3).abs() < 1e-12);
        // With its floor unseen (water at the bottom) the pit is filled level with the water's edge: it
        // loses at most the cone's tip below that level (the edge as the grid sees it: up to one 16 mm
        // cell wider than the hole), never gains.
        let flooded = measure_with(&ConeScene { pit: true, hole_px: 3 * hole, ..fine }, |_, _, _| {}, Repose::Deg(34.0));
        let reach = 3.0 * hole as f32 * fine.camera_height_m / fine.focal_px * (1.0 + r * slope) + 0.016;
        let tip = std::f64::consts::PI * f64::from(reach).powi(3) * f64::from(slope) / 3.0;
        prop_assert!(flooded.volume_m3 <= pit.volume_m3 + 0.002 * truth, "{} > {}", flooded.volume_m3, pit.volume_m3);
        prop_assert!(flooded.volume_m3 >= pit.volume_m3 - tip - 0.005 * truth, "{} < {} - tip {tip}", flooded.volume_m3, pit.volume_m3);
    }

    #[test]
    fn the_same_input_gives_the_same_bits(r in 0.12f32..0.3, hole in 0u32..6) {
        let s = ConeScene { noise_m: 0.004, ..scene(r, r * 0.6, hole) };
        let a = measure_with(&s, |_, _, _| {}, Repose::Mimic { fallback_deg: 34.0 });
        let b = measure_with(&s, |_, _, _| {}, Repose::Mimic { fallback_deg: 34.0 });
        prop_assert_eq!(a, b);
    }
}
