//! The small file next to a model (`model.onnx` -> `model.json`): class names and their materials,
//! input size, thresholds, layout and channel order.

use anyhow::Result;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::Path;
use talus_data::InputError;

/// Model layouts Talus decodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Layout {
    /// torchvision Mask R-CNN export: [3,H,W] in, boxes/labels/scores/masks out (NMS in the graph).
    MaskRcnn,
    /// YOLOv8 / YOLO11 segmentation: [1,3,S,S] in, [1,4+nc+32,A] and [1,32,h,w] prototypes out.
    YoloSeg,
}

/// Sidecar contents; every field is optional.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sidecar {
    /// Layout; recognised from the model's inputs and outputs when absent.
    pub layout: Option<Layout>,
    /// Class names by class index (torchvision: index 0 is background).
    #[serde(default)]
    pub classes: Vec<String>,
    /// Class name -> material name (talus-core's table), for the angle of repose.
    #[serde(default)]
    pub materials: BTreeMap<String, String>,
    /// Classes that are not heaps (`["container", "truck"]`): reported as objects, never in totals.
    #[serde(default)]
    pub objects: Vec<String>,
    /// Model input size [height, width]; from the model when it is fixed.
    pub input: Option<[u32; 2]>,
    /// Instances below this confidence are not measured (default 0.9, the seed paper's gate).
    #[serde(default = "default_score")]
    pub score_threshold: f32,
    /// Mask probability threshold (default 0.5).
    #[serde(default = "default_mask")]
    pub mask_threshold: f32,
    /// IoU above which YOLO boxes of one class suppress each other (default 0.5).
    #[serde(default = "default_iou")]
    pub nms_iou: f32,
    /// "rgb" (default) or "bgr".
    #[serde(default = "default_order")]
    pub channel_order: String,
}

fn default_score() -> f32 {
    0.9
}
fn default_mask() -> f32 {
    0.5
}
fn default_iou() -> f32 {
    0.5
}
fn default_order() -> String {
    "rgb".into()
}

impl Default for Sidecar {
    fn default() -> Self {
        Sidecar {
            layout: None,
            classes: Vec::new(),
            materials: BTreeMap::new(),
            objects: Vec::new(),
            input: None,
            score_threshold: default_score(),
            mask_threshold: default_mask(),
            nms_iou: default_iou(),
            channel_order: default_order(),
        }
    }
}

impl Sidecar {
    /// Reads `<model>.json` beside the model, or the defaults when there is none.
    pub fn for_model(model: &Path) -> Result<Self> {
        let p = model.with_extension("json");
        if !p.exists() {
            return Ok(Self::default());
        }
        let text = std::fs::read_to_string(&p).map_err(|e| InputError(format!("{}: cannot read: {e}", p.display())))?;
        let s: Sidecar =
            serde_json::from_str(&text).map_err(|e| InputError(format!("{}: invalid sidecar: {e}", p.display())))?;
        if !(0.0..=1.0).contains(&s.score_threshold)
            || !(0.0..=1.0).contains(&s.mask_threshold)
            || !(0.0..=1.0).contains(&s.nms_iou)
        {
            return Err(InputError(format!("{}: thresholds must lie in 0..1", p.display())).into());
        }
        if s.channel_order != "rgb" && s.channel_order != "bgr" {
            return Err(InputError(format!(
                "{}: channel_order must be \"rgb\" or \"bgr\", found {:?}",
                p.display(),
                s.channel_order
            ))
            .into());
        }
        for (class, material) in &s.materials {
            if talus_core::Material::from_name(material).is_none() {
                return Err(InputError(format!(
                    "{}: class {class:?} maps to unknown material {material:?}",
                    p.display()
                ))
                .into());
            }
        }
        Ok(s)
    }

    /// The class name for index `i` (its number when the sidecar names no classes).
    pub fn class_name(&self, i: usize) -> String {
        self.classes.get(i).cloned().unwrap_or_else(|| format!("class{i}"))
    }

    /// The material for a class name, if the sidecar maps it (or the name itself is a material).
    pub fn material(&self, class: &str) -> Option<talus_core::Material> {
        self.materials
            .get(class)
            .and_then(|m| talus_core::Material::from_name(m))
            .or_else(|| talus_core::Material::from_name(class))
    }

    /// Whether instances of `class` are objects (the sidecar's `objects`), not heaps.
    pub fn is_object(&self, class: &str) -> bool {
        self.objects.iter().any(|o| o == class)
    }
}
