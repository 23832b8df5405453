//! Instance segmentation through ONNX Runtime (`ort`, loaded at run time from `ORT_DYLIB_PATH`).
//!
//! The layout is taken from the sidecar or recognised from the model's inputs and outputs; a model
//! that fits neither is refused with what was found. A requested execution provider that cannot be
//! registered is an error, never a silent fall back to the CPU.

use super::layout::{self, Fit, Tensor};
use super::sidecar::{Layout, Sidecar};
use super::{Detector, Frame, Instance};
use anyhow::{Context, Result, anyhow};
use ort::session::Session;
use ort::value::ValueType;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use talus_data::InputError;

/// Where inference runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Provider {
    Cpu,
    Cuda,
    TensorRt,
}

impl Provider {
    /// Parses `cpu`, `cuda` or `tensorrt`.
    pub fn parse(s: &str) -> Result<Self> {
        match s {
            "cpu" => Ok(Provider::Cpu),
            "cuda" => Ok(Provider::Cuda),
            "tensorrt" => Ok(Provider::TensorRt),
            _ => Err(InputError(format!("--provider: {s:?} is not cpu, cuda or tensorrt")).into()),
        }
    }
}

/// The ONNX Runtime library the process uses: `ORT_DYLIB_PATH`, else the loader's search path.
fn library_path() -> (PathBuf, &'static str) {
    match std::env::var_os("ORT_DYLIB_PATH") {
        Some(p) => (PathBuf::from(p), "ORT_DYLIB_PATH"),
        None => (PathBuf::from("libonnxruntime.so"), "the default library search path (ORT_DYLIB_PATH is not set)"),
    }
}

fn environment() -> Result<&'static ort::environment::Environment> {
    static ENV: OnceLock<std::result::Result<ort::environment::Environment, String>> = OnceLock::new();
    let env = ENV.get_or_init(|| {
        let (path, from) = library_path();
        let how = "install the onnxruntime==1.31.1 wheel from PyPI and set ORT_DYLIB_PATH to the absolute path of its \
                   onnxruntime/capi/libonnxruntime.so.1.31.1";
        let builder = ort::init_from(&path)
            .map_err(|e| format!("ONNX Runtime could not be loaded from {} ({from}): {e}; {how}", path.display()))?;
        builder
            .with_name("talus")
            .build()
            .map_err(|e| format!("ONNX Runtime at {} failed to start: {e}", path.display()))
    });
    env.as_ref().map_err(|e| InputError(e.clone()).into())
}

fn dims(v: &ValueType) -> Option<Vec<i64>> {
    match v {
        ValueType::Tensor { shape, .. } => Some(shape.to_vec()),
        _ => None,
    }
}

fn describe(outlets: &[ort::value::Outlet]) -> String {
    outlets
        .iter()
        .map(|o| format!("{} {:?}", o.name(), dims(o.dtype()).unwrap_or_default()))
        .collect::<Vec<_>>()
        .join(", ")
}

/// An ONNX instance-segmentation model ready to run.
pub struct OnnxDetector {
    session: Session,
    layout: Layout,
    input: String,
    /// Fixed input size [h, w] when the model (or sidecar) has one.
    input_hw: Option<[usize; 2]>,
    outputs: Vec<String>,
    side: Sidecar,
    name: String,
}

impl OnnxDetector {
    /// Loads `model` with its sidecar (`model.json`, optional) on `provider`.
    pub fn load(model: &Path, provider: Provider) -> Result<Self> {
        if !model.is_file() {
            return Err(InputError(format!("{}: model file not found", model.display())).into());
        }
        let side = Sidecar::for_model(model)?;
        let env = environment()?;
        let mut builder = Session::builder(env).map_err(|e| anyhow!("ONNX Runtime session: {e}"))?;
        builder = match provider {
            Provider::Cpu => builder,
            #[cfg(feature = "cuda")]
            Provider::Cuda => builder
                .with_execution_providers([ort::ep::CUDA::default().build().error_on_failure()])
                .map_err(|e| InputError(format!("CUDA execution provider unavailable: {e}")))?,
            #[cfg(feature = "tensorrt")]
            Provider::TensorRt => builder
                .with_execution_providers([ort::ep::TensorRT::default().build().error_on_failure()])
                .map_err(|e| InputError(format!("TensorRT execution provider unavailable: {e}")))?,
            #[allow(unreachable_patterns)]
            p => {
                return Err(InputError(format!(
                    "execution provider {p:?} needs talus built with --features {}",
                    format!("{p:?}").to_lowercase()
                ))
                .into());
            }
        };
        let session = builder
            .with_intra_threads(1)
            .map_err(|e| anyhow!("ONNX Runtime session: {e}"))?
            .commit_from_file(model)
            .map_err(|e| InputError(format!("{}: ONNX Runtime cannot load the model: {e}", model.display())))?;
        let (ins, outs) = (session.inputs(), session.outputs());
        let found = || format!("inputs [{}], outputs [{}]", describe(ins), describe(outs));
        let input_dims = ins.first().and_then(|o| dims(o.dtype())).unwrap_or_default();
        let out_ranks: Vec<usize> = outs.iter().map(|o| dims(o.dtype()).map_or(0, |d| d.len())).collect();
        let recognised = match (ins.len(), input_dims.len(), out_ranks.as_slice()) {
            (1, 3, [2, 1, 1, 4]) => Some(Layout::MaskRcnn),
            (1, 4, [3, 4]) => Some(Layout::YoloSeg),
            _ => None,
        };
        let layout = side.layout.or(recognised).ok_or_else(|| {
            InputError(format!(
                "{}: unexpected model ({}); expected torchvision Mask R-CNN ([3,H,W] -> boxes, labels, scores, masks) or \
                 YOLOv8-seg ([1,3,S,S] -> [1,4+nc+32,A], [1,32,h,w]); name the layout in the sidecar if it is one of them",
                model.display(),
                found()
            ))
        })?;
        if recognised.is_some_and(|r| r != layout) {
            return Err(InputError(format!(
                "{}: the sidecar says {layout:?} but the model has {}",
                model.display(),
                found()
            ))
            .into());
        }
        let fixed = |d: &[i64]| -> Option<[usize; 2]> {
            let (h, w) = (d.get(d.len().wrapping_sub(2))?, d.last()?);
            (*h > 0 && *w > 0).then_some([*h as usize, *w as usize])
        };
        let input_hw = side.input.map(|[h, w]| [h as usize, w as usize]).or_else(|| fixed(&input_dims));
        if layout == Layout::YoloSeg && input_hw.is_none() {
            return Err(InputError(format!(
                "{}: YOLO input size is dynamic; give \"input\": [H, W] in the sidecar",
                model.display()
            ))
            .into());
        }
        let input = ins.first().map(|o| o.name().to_string()).unwrap_or_default();
        let outputs = outs.iter().map(|o| o.name().to_string()).collect();
        let name = format!("onnx:{}", model.display());
        Ok(Self { session, layout, input, input_hw, outputs, side, name })
    }

    /// The sidecar (class names, materials, thresholds).
    pub fn sidecar(&self) -> &Sidecar {
        &self.side
    }

    /// Runs the model on an RGB image; instances at image size, most confident first.
    pub fn run(&mut self, rgb: &[u8], w: usize, h: usize) -> Result<Vec<Instance>> {
        if rgb.len() != w * h * 3 {
            return Err(
                InputError(format!("image is {} bytes, expected {w}x{h} RGB ({})", rgb.len(), w * h * 3)).into()
            );
        }
        let bgr = self.side.channel_order == "bgr";
        let (data, fit, shape): (Vec<f32>, Fit, Vec<i64>) = match (self.layout, self.input_hw) {
            (Layout::MaskRcnn, None) => {
                let (d, f) = layout::preprocess(rgb, w, h, w, h, false, bgr);
                (d, f, vec![3, h as i64, w as i64])
            }
            (Layout::MaskRcnn, Some([ih, iw])) => {
                let (d, f) = layout::preprocess(rgb, w, h, iw, ih, false, bgr);
                (d, f, vec![3, ih as i64, iw as i64])
            }
            (Layout::YoloSeg, hw) => {
                let [ih, iw] = hw.unwrap_or([640, 640]);
                let (d, f) = layout::preprocess(rgb, w, h, iw, ih, true, bgr);
                (d, f, vec![1, 3, ih as i64, iw as i64])
            }
        };
        let tensor = ort::value::Tensor::from_array((shape, data)).context("input tensor")?;
        let outputs =
            self.session.run(ort::inputs![self.input.as_str() => tensor]).context("ONNX Runtime inference")?;
        let take = |i: usize| -> Result<Tensor> {
            let name = self.outputs.get(i).context("missing output")?;
            let v = &outputs[name.as_str()];
            if let Ok((s, d)) = v.try_extract_tensor::<f32>() {
                return Ok(Tensor { shape: s.iter().map(|&x| x.max(0) as usize).collect(), data: d.to_vec() });
            }
            let (s, d) =
                v.try_extract_tensor::<i64>().with_context(|| format!("output {name} is neither f32 nor i64"))?;
            Ok(Tensor {
                shape: s.iter().map(|&x| x.max(0) as usize).collect(),
                data: d.iter().map(|&x| x as f32).collect(),
            })
        };
        Ok(match self.layout {
            Layout::MaskRcnn => {
                let (boxes, labels, scores, masks) = (take(0)?, take(1)?, take(2)?, take(3)?);
                let out = layout::MaskRcnnOutputs { boxes: &boxes, labels: &labels, scores: &scores, masks: &masks };
                layout::decode_maskrcnn(&out, &fit, &self.side, w, h)
            }
            Layout::YoloSeg => layout::decode_yolo(
                &take(0)?,
                &take(1)?,
                &fit,
                &self.side,
                0.25f32.min(self.side.score_threshold),
                w,
                h,
            ),
        })
    }
}

impl Detector for OnnxDetector {
    fn detect(&mut self, frame: &Frame<'_>) -> Result<Vec<Instance>> {
        let rgb =
            frame.rgb.ok_or_else(|| InputError("the onnx detector needs RGB frames (frames/NNNNNN.rgb.png)".into()))?;
        self.run(rgb, frame.width as usize, frame.height as usize)
    }
    fn name(&self) -> &str {
        &self.name
    }
}
