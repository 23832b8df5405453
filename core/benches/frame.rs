//! Core benchmark (`cargo xtask bench`): one 1280x720 frame with one heap covering about a quarter of
//! it, through ground fit + grid integration + infill + uncertainty, against a plain sum over the same
//! frame as the memory-bound reference.
use std::hint::black_box;
use std::time::{Duration, Instant};
use talus_core::selftest::{self, ConeScene, UNITS_PER_M};
use talus_core::{Cell, DepthFrame, GridPlan, HeapGrid, Mask, Observation, ground};

fn stats(mut v: Vec<Duration>) -> (Duration, Duration, Duration) {
    v.sort();
    (v[0], v[v.len() / 2], v[v.len() - 1])
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

fn main() {
    let s = ConeScene::BENCH_720P;
    let mut depth = vec![0u16; s.pixels()];
    let mut mask = vec![0u8; s.pixels()];
    s.render(&mut depth, &mut mask).expect("scene renders");
    let heap_px = mask.iter().filter(|&&m| m == 1).count();
    let k = s.camera().expect("valid camera");
    let cfg = selftest::config();
    let mut cells = vec![Cell::default(); 1 << 20];
    let runs = 60;
    let (mut total, mut t_ground, mut t_plan, mut t_accum, mut t_finish, mut plain) =
        (vec![], vec![], vec![], vec![], vec![], vec![]);
    let mut volume = 0.0;
    for _ in 0..runs {
        let t0 = Instant::now();
        let d = DepthFrame::from_u16(s.width, s.height, &depth, UNITS_PER_M).expect("frame");
        let m = Mask::from_u8(s.width, s.height, &mask).expect("mask");
        let obs = Observation::new(k, d, m).expect("observation");
        let bbox = obs.mask().bbox(1).expect("heap pixels");
        let g = ground::fit_for_box(&obs, Some(bbox), &cfg.ground, &cfg.noise, &cfg.fit).expect("ground");
        let t1 = Instant::now();
        let plan = GridPlan::for_box(&obs, 1, bbox, &g, &cfg.grid).expect("plan");
        let t2 = Instant::now();
        let mut grid = HeapGrid::new(plan, &mut cells).expect("cells");
        grid.accumulate(&obs, &g, [0.0, 0.0]);
        let t3 = Instant::now();
        let r = grid.finish(&cfg);
        let t4 = Instant::now();
        volume = black_box(r.volume_m3);
        total.push(t4 - t0);
        t_ground.push(t1 - t0);
        t_plan.push(t2 - t1);
        t_accum.push(t3 - t2);
        t_finish.push(t4 - t3);

        let t = Instant::now();
        let sum: u64 = black_box(&depth).iter().map(|&x| u64::from(x)).sum();
        black_box(sum);
        plain.push(t.elapsed());
    }
    let mpx = s.pixels() as f64 / 1e6;
    let (tmin, tmed, tmax) = stats(total);
    let (_, pmed, _) = stats(plain);
    println!(
        "talus-core, one 1280x720 frame, heap {:.1} % of the frame, {runs} runs, one core",
        100.0 * heap_px as f64 / s.pixels() as f64
    );
    println!(
        "  volume {:.6} m3 (truth {:.6}, error {:+.4} %)",
        volume,
        s.true_volume_m3(),
        100.0 * (volume - s.true_volume_m3()) / s.true_volume_m3()
    );
    println!(
        "  whole core path   min {:6.2} ms  median {:6.2} ms  max {:6.2} ms   {:7.1} Mpx/s",
        ms(tmin),
        ms(tmed),
        ms(tmax),
        mpx / tmed.as_secs_f64()
    );
    for (name, v) in
        [("ground fit", t_ground), ("grid plan", t_plan), ("accumulate", t_accum), ("infill+finish", t_finish)]
    {
        let (_, med, _) = stats(v);
        println!("    {name:<14} median {:6.2} ms", ms(med));
    }
    println!(
        "  plain u16 sum     median {:6.3} ms   {:7.1} Mpx/s (memory-bound reference)",
        ms(pmed),
        mpx / pmed.as_secs_f64()
    );
    println!("  ratio core / plain sum: {:.1}x", tmed.as_secs_f64() / pmed.as_secs_f64());
    println!("  target: median <= 4 ms -> {}", if ms(tmed) <= 4.0 { "met" } else { "NOT met" });
}
