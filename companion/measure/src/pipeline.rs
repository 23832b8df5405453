//! Frames in, per-heap measurements out: the one place the app drives talus-core.

use anyhow::{Context, Result, anyhow, bail};
use talus_core::{
    Cell, DepthFrame, HeapGrid, HeapMeasurement, Intrinsics, Mask, MeasureConfig, ObjectKind, Observation, ground,
};

/// Depth samples of one frame as they came from the source.
#[derive(Clone, Copy)]
pub enum Depth<'a> {
    /// Integers with `units_per_m` per metre (16-bit PNG).
    U16 { data: &'a [u16], units_per_m: f32 },
    /// Metres.
    F32(&'a [f32]),
}

/// One frame: depth and instance mask of the same size as the camera.
pub struct FrameRef<'a> {
    pub depth: Depth<'a>,
    pub mask: &'a [u16],
}

/// Validates one frame against the camera.
pub fn observation<'a>(k: Intrinsics, f: &'a FrameRef<'a>) -> Result<Observation<'a>> {
    with_mask(k, f.depth, || Mask::from_u16(k.width(), k.height(), f.mask))
}

/// Validates a frame's depth alone against the camera: an observation whose mask marks nothing (what
/// a detector or a check of the depth reads).
pub fn depth_observation(k: Intrinsics, depth: Depth<'_>) -> Result<Observation<'_>> {
    with_mask(k, depth, || Mask::empty(k.width(), k.height()))
}

/// The depth, then the mask, then the two against the camera: the first problem is the one said.
fn with_mask<'a>(
    k: Intrinsics,
    depth: Depth<'a>,
    mask: impl FnOnce() -> Result<Mask<'a>, talus_core::FrameError>,
) -> Result<Observation<'a>> {
    let (w, h) = (k.width(), k.height());
    let depth = match depth {
        Depth::U16 { data, units_per_m } => DepthFrame::from_u16(w, h, data, units_per_m),
        Depth::F32(d) => DepthFrame::from_f32_m(w, h, d),
    }
    .map_err(|e| anyhow!("depth: {e}"))?;
    let mask = mask().map_err(|e| anyhow!("mask: {e}"))?;
    Observation::new(k, depth, mask).map_err(|e| anyhow!("{e}"))
}

/// Measures every heap (or pit) id of the first frame, fusing all frames (a hover: same scene, new noise).
/// Frames where a heap is missing, or its ground cannot be found, are skipped for that heap.
pub fn measure_frames(k: Intrinsics, frames: &[FrameRef<'_>], cfg: &MeasureConfig) -> Result<Vec<HeapMeasurement>> {
    measure_frames_with_progress(k, frames, cfg, |_| {})
}

/// [`measure_frames`], calling `progress(frames_done)` as frames are validated.
pub fn measure_frames_with_progress(
    k: Intrinsics,
    frames: &[FrameRef<'_>],
    cfg: &MeasureConfig,
    progress: impl FnMut(usize),
) -> Result<Vec<HeapMeasurement>> {
    measure_frames_each(k, frames, |_| *cfg, progress)
}

/// [`measure_frames_with_progress`] with a configuration per heap id (each heap's own material).
pub fn measure_frames_each(
    k: Intrinsics,
    frames: &[FrameRef<'_>],
    cfg_for: impl Fn(u16) -> MeasureConfig,
    mut progress: impl FnMut(usize),
) -> Result<Vec<HeapMeasurement>> {
    if frames.is_empty() {
        bail!("no frames");
    }
    let mut observations = Vec::with_capacity(frames.len());
    for (i, f) in frames.iter().enumerate() {
        observations.push(observation(k, f).with_context(|| format!("frame {i}"))?);
        progress(i + 1);
    }
    let obs0 = observations[0];
    let ids = obs0.mask().ids::<256>();
    let mut out = Vec::new();
    for &id in &ids {
        let cfg = cfg_for(id);
        let m = measure_one(&observations, id, &cfg)?;
        // Any detector's mask may hold a pit: one that integrates clearly below its ground is measured
        // again as a pit, so its unseen floor gets a pit's infill (see talus-core's `infill`).
        let m = if cfg.grid.kind == ObjectKind::Heap && m.volume_m3 < -3.0 * m.sigma_m3 {
            let mut pit = cfg;
            pit.grid.kind = ObjectKind::Pit;
            measure_one(&observations, id, &pit)?
        } else {
            m
        };
        out.push(m);
    }
    if out.is_empty() {
        bail!("no heap in the mask");
    }
    Ok(out)
}

/// One object over every frame that shows it (the first frame plans the grid).
fn measure_one(observations: &[Observation<'_>], id: u16, cfg: &MeasureConfig) -> Result<HeapMeasurement> {
    let obs0 = &observations[0];
    let (g0, plan) = talus_core::measure::plan_heap(obs0, id, cfg).with_context(|| format!("object {id}"))?;
    let mut cells = vec![Cell::default(); plan.cells()];
    let mut grid = HeapGrid::new(plan, &mut cells).with_context(|| format!("object {id}"))?;
    grid.accumulate(obs0, &g0, [0.0, 0.0]);
    for obs in &observations[1..] {
        let Ok(g) = ground::fit_for_heap(obs, id, &cfg.ground, &cfg.noise, &cfg.fit) else { continue };
        grid.accumulate(obs, &g, [0.0, 0.0]);
    }
    Ok(grid.finish(cfg))
}
