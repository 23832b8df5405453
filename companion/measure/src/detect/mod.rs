//! Heap detection: the `Detector` seam (image + depth in, instances out) and its implementations:
//! the weight-free geometric segmenter and, with feature `onnx`, instance-segmentation models
//! through ONNX Runtime (torchvision Mask R-CNN and YOLOv8/YOLO11-seg layouts).

pub mod layout;
#[cfg(feature = "onnx")]
pub mod onnx;
pub mod sidecar;

use crate::segment::{self, SegmentConfig};
use anyhow::Result;
use talus_core::{Observation, StereoNoise};

/// One detected heap.
#[derive(Debug, Clone, PartialEq)]
pub struct Instance {
    /// Full-image mask, one byte per pixel (1 = heap).
    pub mask: Vec<u8>,
    /// Box in image pixels: x1, y1, x2, y2.
    pub bbox: [f32; 4],
    /// Confidence 0..1.
    pub score: f32,
    /// Class name (the sidecar maps it to a material).
    pub label: String,
}

/// What a detector sees of one frame.
pub struct Frame<'a> {
    pub width: u32,
    pub height: u32,
    /// 8-bit RGB, row-major, when the source has it.
    pub rgb: Option<&'a [u8]>,
    /// The validated depth frame (and an empty mask).
    pub obs: &'a Observation<'a>,
}

/// Anything that turns a frame into heap instances.
pub trait Detector {
    /// Instances found in the frame, most confident first.
    fn detect(&mut self, frame: &Frame<'_>) -> Result<Vec<Instance>>;
    /// A short name for reports.
    fn name(&self) -> &str;
}

/// The label of an instance that is not a heap (a container, a truck), from the segmenter.
pub const OBJECT: &str = "object";

/// The label the segmenter's id `id` carries: [`OBJECT`] for a flat top, else a heap.
pub fn segment_label(s: &segment::Segmentation, id: u16) -> &'static str {
    if s.objects.contains(&id) { OBJECT } else { "heap" }
}

/// The weight-free segmenter as a detector: heaps rising above the fitted ground, score 1; flat-topped
/// objects labelled [`OBJECT`].
pub struct Geometric {
    pub noise: StereoNoise,
    pub config: SegmentConfig,
}

impl Detector for Geometric {
    fn detect(&mut self, frame: &Frame<'_>) -> Result<Vec<Instance>> {
        let Some(s) = segment::segment_all(frame.obs, &self.noise, &self.config) else {
            return Err(talus_data::InputError("no ground plane found to segment heaps against".into()).into());
        };
        let n = s.ids.iter().copied().max().unwrap_or(0);
        let w = frame.width as usize;
        Ok((1..=n)
            .map(|id| {
                let mask: Vec<u8> = s.ids.iter().map(|&m| u8::from(m == id)).collect();
                let label = segment_label(&s, id);
                Instance { bbox: bbox(&mask, w), mask, score: 1.0, label: label.into() }
            })
            .collect())
    }
    fn name(&self) -> &str {
        "geometric"
    }
}

/// Bounding box of a 0/1 mask, image pixels (x2, y2 exclusive).
pub fn bbox(mask: &[u8], width: usize) -> [f32; 4] {
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
    // Row by row, each row's first and last set pixel only (no division per pixel).
    for (y, row) in mask.chunks(width.max(1)).enumerate() {
        let (Some(first), Some(last)) = (row.iter().position(|&m| m != 0), row.iter().rposition(|&m| m != 0)) else {
            continue;
        };
        x0 = x0.min(first);
        y0 = y0.min(y);
        x1 = x1.max(last + 1);
        y1 = y1.max(y + 1);
    }
    if x1 == 0 { [0.0; 4] } else { [x0 as f32, y0 as f32, x1 as f32, y1 as f32] }
}

/// Keeps instances scoring at least `min_score` and paints them into one id mask (1 = most
/// confident); where masks overlap, the more confident instance keeps the pixel.
pub fn to_id_mask(instances: &[Instance], min_score: f32, pixels: usize) -> (Vec<u16>, Vec<&Instance>) {
    let mut kept: Vec<&Instance> =
        instances.iter().filter(|i| i.score >= min_score && i.mask.len() == pixels).collect();
    kept.sort_by(|a, b| b.score.total_cmp(&a.score));
    let mut ids = vec![0u16; pixels];
    for (k, inst) in kept.iter().enumerate().rev() {
        for (o, &m) in ids.iter_mut().zip(&inst.mask) {
            if m != 0 {
                *o = (k + 1) as u16;
            }
        }
    }
    (ids, kept)
}

/// An instance-segmentation model (`onnx:<model.onnx>`, its sidecar beside it) on `provider`
/// (`cpu`, `cuda`, `tensorrt`) as a detector, for a flight or a replay.
#[cfg(feature = "onnx")]
pub fn open_model(spec: &str, provider: &str) -> Result<Box<dyn Detector + Send>> {
    let model = model_path(spec)?;
    let d = onnx::OnnxDetector::load(model, onnx::Provider::parse(provider)?)?;
    Ok(Box::new(d))
}

/// Without ONNX Runtime built in, a model cannot run: says how to build one that can.
#[cfg(not(feature = "onnx"))]
pub fn open_model(spec: &str, _provider: &str) -> Result<Box<dyn Detector + Send>> {
    let model = model_path(spec)?;
    Err(talus_data::InputError(format!(
        "--detector onnx:{}: this talus was built without ONNX support; build with `cargo build --release -p talus --features onnx`",
        model.display()
    ))
    .into())
}

fn model_path(spec: &str) -> Result<&std::path::Path> {
    spec.strip_prefix("onnx:").map(std::path::Path::new).ok_or_else(|| {
        talus_data::InputError(format!("--detector: {spec:?} is not geometric or onnx:<model.onnx>")).into()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bbox_spans_the_set_pixels() {
        let (w, h) = (7, 5);
        let mut m = vec![0u8; w * h];
        assert_eq!(bbox(&m, w), [0.0; 4]);
        m[w + 4] = 1;
        m[3 * w + 2] = 1;
        m[3 * w + 5] = 1;
        assert_eq!(bbox(&m, w), [2.0, 1.0, 6.0, 4.0]);
        m[w * h - 1] = 1;
        assert_eq!(bbox(&m, w), [2.0, 1.0, 7.0, 5.0]);
    }
}
