//! Pre- and post-processing per model layout, on plain tensors (no ONNX Runtime needed to test).

use super::Instance;
use super::sidecar::Sidecar;

/// A model output: shape and values (integer outputs converted to f32).
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// How the image sits in the model input: input = image * scale + pad.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fit {
    pub scale: f32,
    pub pad_x: f32,
    pub pad_y: f32,
    pub in_w: usize,
    pub in_h: usize,
}

impl Fit {
    /// Image pixel centre (u, v) in input coordinates.
    fn to_input(self, u: usize, v: usize) -> (f32, f32) {
        ((u as f32 + 0.5) * self.scale + self.pad_x - 0.5, (v as f32 + 0.5) * self.scale + self.pad_y - 0.5)
    }
}

/// CHW float input in 0..1: the image resized to (in_w, in_h) keeping its aspect ratio and padded
/// with grey 114 (YOLO's letterbox) when `letterbox`, else stretched; channels RGB or BGR.
pub fn preprocess(
    rgb: &[u8],
    w: usize,
    h: usize,
    in_w: usize,
    in_h: usize,
    letterbox: bool,
    bgr: bool,
) -> (Vec<f32>, Fit) {
    let fit = if letterbox {
        let scale = (in_w as f32 / w as f32).min(in_h as f32 / h as f32);
        let (nw, nh) = (w as f32 * scale, h as f32 * scale);
        Fit { scale, pad_x: ((in_w as f32 - nw) / 2.0).floor(), pad_y: ((in_h as f32 - nh) / 2.0).floor(), in_w, in_h }
    } else {
        // Stretch: one scale per axis is folded into x; y uses its own below.
        Fit { scale: in_w as f32 / w as f32, pad_x: 0.0, pad_y: 0.0, in_w, in_h }
    };
    let sy = if letterbox { fit.scale } else { in_h as f32 / h as f32 };
    let plane = in_w * in_h;
    let mut out = vec![114.0 / 255.0; 3 * plane];
    for y in 0..in_h {
        // Nearest source row; the inverse of to_input.
        let sv = ((y as f32 + 0.5 - fit.pad_y) / sy - 0.5).round();
        if sv < 0.0 || sv >= h as f32 {
            continue;
        }
        let sv = sv as usize;
        for x in 0..in_w {
            let su = ((x as f32 + 0.5 - fit.pad_x) / fit.scale - 0.5).round();
            if su < 0.0 || su >= w as f32 {
                continue;
            }
            let i = (sv * w + su as usize) * 3;
            for c in 0..3 {
                let src = if bgr { 2 - c } else { c };
                out[c * plane + y * in_w + x] = f32::from(rgb[i + src]) / 255.0;
            }
        }
    }
    (out, Fit { scale: fit.scale, ..fit })
}

/// torchvision Mask R-CNN: boxes [N,4], labels [N], scores [N], masks [N,1,H,W] of probabilities at
/// input size (NMS already done in the graph). Instances come back at image size.
/// The four outputs of a torchvision Mask R-CNN export.
pub struct MaskRcnnOutputs<'a> {
    pub boxes: &'a Tensor,
    pub labels: &'a Tensor,
    pub scores: &'a Tensor,
    pub masks: &'a Tensor,
}

pub fn decode_maskrcnn(out: &MaskRcnnOutputs<'_>, fit: &Fit, side: &Sidecar, w: usize, h: usize) -> Vec<Instance> {
    let MaskRcnnOutputs { boxes, labels, scores, masks } = *out;
    let n = scores.data.len();
    let (mh, mw) = (masks.shape.get(2).copied().unwrap_or(0), masks.shape.get(3).copied().unwrap_or(0));
    let sy = if fit.pad_x == 0.0 && fit.pad_y == 0.0 { mh as f32 / h as f32 } else { fit.scale };
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let plane = &masks.data[(i * mh * mw).min(masks.data.len())..((i + 1) * mh * mw).min(masks.data.len())];
        if plane.len() != mh * mw {
            break;
        }
        let mut mask = vec![0u8; w * h];
        if (mw, mh) == (w, h) && fit.scale == 1.0 && fit.pad_x == 0.0 && fit.pad_y == 0.0 {
            // Masks at image size: threshold in place.
            for (m, &p) in mask.iter_mut().zip(plane) {
                *m = u8::from(p > side.mask_threshold);
            }
        } else {
            paste(&mut mask, plane, fit, sy, side.mask_threshold, (w, h), (mw, mh));
        }
        let b = &boxes.data[(i * 4).min(boxes.data.len())..];
        let bbox = if b.len() >= 4 {
            [
                (b[0] - fit.pad_x) / fit.scale,
                (b[1] - fit.pad_y) / sy,
                (b[2] - fit.pad_x) / fit.scale,
                (b[3] - fit.pad_y) / sy,
            ]
        } else {
            super::bbox(&mask, w)
        };
        let label = side.class_name(labels.data.get(i).copied().unwrap_or(0.0).round().max(0.0) as usize);
        out.push(Instance { mask, bbox, score: scores.data[i], label });
    }
    out
}

/// Samples an input-size probability plane back onto the image (nearest), thresholded.
fn paste(
    mask: &mut [u8],
    plane: &[f32],
    fit: &Fit,
    sy: f32,
    threshold: f32,
    (w, h): (usize, usize),
    (mw, mh): (usize, usize),
) {
    for v in 0..h {
        let y = ((v as f32 + 0.5) * sy + fit.pad_y - 0.5).round().clamp(0.0, mh as f32 - 1.0) as usize;
        for u in 0..w {
            let x = ((u as f32 + 0.5) * fit.scale + fit.pad_x - 0.5).round().clamp(0.0, mw as f32 - 1.0) as usize;
            mask[v * w + u] = u8::from(plane[y * mw + x] > threshold);
        }
    }
}

fn iou(a: &[f32; 4], b: &[f32; 4]) -> f32 {
    let ix = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let iy = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = ix * iy;
    let union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

/// YOLOv8/YOLO11-seg: `pred` [1, 4+nc+32, A] (cx, cy, w, h in input pixels, class scores, mask
/// coefficients), `protos` [1, 32, mh, mw]. Keeps anchors scoring >= `min_score`, class-aware NMS,
/// mask = sigmoid(coefficients . prototypes) cropped to the box, back to image size.
pub fn decode_yolo(
    pred: &Tensor,
    protos: &Tensor,
    fit: &Fit,
    side: &Sidecar,
    min_score: f32,
    w: usize,
    h: usize,
) -> Vec<Instance> {
    let (rows, anchors) = (pred.shape.get(1).copied().unwrap_or(0), pred.shape.get(2).copied().unwrap_or(0));
    let (np, mh, mw) = (
        protos.shape.get(1).copied().unwrap_or(0),
        protos.shape.get(2).copied().unwrap_or(0),
        protos.shape.get(3).copied().unwrap_or(0),
    );
    if rows < 4 + np || anchors == 0 || pred.data.len() < rows * anchors || protos.data.len() < np * mh * mw {
        return Vec::new();
    }
    let nc = rows - 4 - np;
    let at = |r: usize, a: usize| pred.data[r * anchors + a];
    // Candidates.
    let mut cand: Vec<(f32, usize, usize, [f32; 4])> = Vec::new();
    for a in 0..anchors {
        let (mut best, mut k) = (f32::MIN, 0);
        for c in 0..nc {
            let s = at(4 + c, a);
            if s > best {
                best = s;
                k = c;
            }
        }
        if best < min_score {
            continue;
        }
        let (cx, cy, bw, bh) = (at(0, a), at(1, a), at(2, a), at(3, a));
        cand.push((best, k, a, [cx - bw / 2.0, cy - bh / 2.0, cx + bw / 2.0, cy + bh / 2.0]));
    }
    cand.sort_by(|x, y| y.0.total_cmp(&x.0).then(x.2.cmp(&y.2)));
    let mut kept: Vec<(f32, usize, usize, [f32; 4])> = Vec::new();
    for c in cand {
        if kept.iter().all(|k| k.1 != c.1 || iou(&k.3, &c.3) <= side.nms_iou) {
            kept.push(c);
        }
    }
    let mut out = Vec::with_capacity(kept.len());
    for (score, class, a, b) in kept {
        // Prototype-resolution mask logits.
        let mut logit = vec![0.0f32; mh * mw];
        for p in 0..np {
            let coef = at(4 + nc + p, a);
            if coef == 0.0 {
                continue;
            }
            let plane = &protos.data[p * mh * mw..(p + 1) * mh * mw];
            for (l, &v) in logit.iter_mut().zip(plane) {
                *l += coef * v;
            }
        }
        let (sx, sy) = (mw as f32 / fit.in_w as f32, mh as f32 / fit.in_h as f32);
        let thr_logit = (side.mask_threshold / (1.0 - side.mask_threshold)).ln();
        let mut mask = vec![0u8; w * h];
        for v in 0..h {
            for u in 0..w {
                let (x, y) = fit.to_input(u, v);
                // Box edges are continuous coordinates; the pixel centre is at index + 0.5.
                if x + 0.5 < b[0] || x + 0.5 >= b[2] || y + 0.5 < b[1] || y + 0.5 >= b[3] {
                    continue;
                }
                // Bilinear in prototype space (pixel centres).
                let (px, py) = ((x + 0.5) * sx - 0.5, (y + 0.5) * sy - 0.5);
                let (x0, y0) = (px.floor().clamp(0.0, mw as f32 - 1.0), py.floor().clamp(0.0, mh as f32 - 1.0));
                let (x1, y1) = ((x0 + 1.0).min(mw as f32 - 1.0), (y0 + 1.0).min(mh as f32 - 1.0));
                let (fx, fy) = ((px - x0).clamp(0.0, 1.0), (py - y0).clamp(0.0, 1.0));
                let g = |xx: f32, yy: f32| logit[yy as usize * mw + xx as usize];
                let l = (1.0 - fy) * ((1.0 - fx) * g(x0, y0) + fx * g(x1, y0))
                    + fy * ((1.0 - fx) * g(x0, y1) + fx * g(x1, y1));
                // sigmoid(l) > t  <=>  l > logit(t).
                mask[v * w + u] = u8::from(l > thr_logit);
            }
        }
        let bbox = [
            (b[0] - fit.pad_x) / fit.scale,
            (b[1] - fit.pad_y) / fit.scale,
            (b[2] - fit.pad_x) / fit.scale,
            (b[3] - fit.pad_y) / fit.scale,
        ];
        out.push(Instance { mask, bbox, score, label: side.class_name(class) });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn letterbox_round_trip() {
        let rgb = vec![200u8; 64 * 32 * 3];
        let (t, fit) = preprocess(&rgb, 64, 32, 32, 32, true, false);
        assert_eq!(t.len(), 3 * 32 * 32);
        assert_eq!((fit.scale, fit.pad_x, fit.pad_y), (0.5, 0.0, 8.0));
        // Padding rows are grey, image rows carry the pixel value.
        assert!((t[0] - 114.0 / 255.0).abs() < 1e-6);
        assert!((t[16 * 32] - 200.0 / 255.0).abs() < 1e-6);
    }

    #[test]
    fn yolo_nms_and_mask_paste() {
        // Two overlapping boxes of class 0 (one suppressed), one of class 1, one below the score.
        let (nc, np, anchors) = (2, 1, 4);
        let rows = 4 + nc + np;
        let mut pred = vec![0.0f32; rows * anchors];
        let mut set = |r: usize, a: usize, v: f32| pred[r * anchors + a] = v;
        for (a, (cx, cy, bw, bh, s0, s1)) in [
            (8.0, 8.0, 8.0, 8.0, 0.95, 0.0),
            (8.5, 8.0, 8.0, 8.0, 0.9, 0.0),
            (24.0, 24.0, 8.0, 8.0, 0.0, 0.93),
            (24.0, 8.0, 4.0, 4.0, 0.1, 0.0),
        ]
        .into_iter()
        .enumerate()
        {
            set(0, a, cx);
            set(1, a, cy);
            set(2, a, bw);
            set(3, a, bh);
            set(4, a, s0);
            set(5, a, s1);
            set(6, a, 1.0);
        }
        // Prototype 8x8 over a 32x32 input: logit +5 everywhere (the box does the cropping).
        let protos = Tensor { shape: vec![1, 1, 8, 8], data: vec![5.0; 64] };
        let pred = Tensor { shape: vec![1, rows, anchors], data: pred };
        let fit = Fit { scale: 1.0, pad_x: 0.0, pad_y: 0.0, in_w: 32, in_h: 32 };
        let side = Sidecar { classes: vec!["sand".into(), "gravel".into()], ..Sidecar::default() };
        let got = decode_yolo(&pred, &protos, &fit, &side, 0.25, 32, 32);
        assert_eq!(got.len(), 2);
        assert_eq!((got[0].label.as_str(), got[1].label.as_str()), ("sand", "gravel"));
        let px = |m: &[u8], x: usize, y: usize| m[y * 32 + x];
        assert_eq!(px(&got[0].mask, 8, 8), 1);
        assert_eq!(px(&got[0].mask, 20, 20), 0);
        assert_eq!(px(&got[1].mask, 24, 24), 1);
        assert_eq!(got[0].mask.iter().map(|&m| m as usize).sum::<usize>(), 64);
    }

    #[test]
    fn maskrcnn_masks_come_back_at_image_size() {
        let (h, w) = (4, 6);
        let mut m = vec![0.0f32; 2 * h * w];
        m[w + 2] = 0.9; // instance 0 at (2, 1)
        m[h * w + 3 * w + 5] = 0.7; // instance 1 at (5, 3)
        let t = |shape: Vec<usize>, data: Vec<f32>| Tensor { shape, data };
        let side = Sidecar { classes: vec!["background".into(), "sand".into()], ..Sidecar::default() };
        let fit = Fit { scale: 1.0, pad_x: 0.0, pad_y: 0.0, in_w: w, in_h: h };
        let (boxes, labels) = (t(vec![2, 4], vec![2.0, 1.0, 3.0, 2.0, 5.0, 3.0, 6.0, 4.0]), t(vec![2], vec![1.0, 1.0]));
        let (scores, masks) = (t(vec![2], vec![0.97, 0.4]), t(vec![2, 1, h, w], m));
        let got = decode_maskrcnn(
            &MaskRcnnOutputs { boxes: &boxes, labels: &labels, scores: &scores, masks: &masks },
            &fit,
            &side,
            w,
            h,
        );
        assert_eq!(got.len(), 2);
        assert_eq!(got[0].label, "sand");
        assert_eq!(got[0].mask[w + 2], 1);
        assert_eq!(got[1].mask[3 * w + 5], 1);
        let (ids, kept) = super::super::to_id_mask(&got, 0.9, w * h);
        assert_eq!(kept.len(), 1, "the 0.4 instance is below the gate");
        assert_eq!(ids[w + 2], 1);
        assert_eq!(ids[3 * w + 5], 0);
    }
}
