#!/usr/bin/env python3
"""Exports a torchvision Mask R-CNN with a MobileNetV3-Large FPN backbone to ONNX in the layout Talus
decodes (input `image` [3,H,W] RGB in 0..1; outputs boxes, labels, scores, masks [N,1,H,W]), with its
sidecar JSON beside it.

Written against torch 2.15.0 and torchvision 0.29.2 (PyPI, CPU use), and checked there with random
weights (`--random`) decoding in `talus measure --detector onnx:`. Two things the naive recipe gets
wrong with these versions, both fixed here:

- MaskRCNN's default anchor generator has five feature-map levels; the MobileNet FPN backbone gives
  three ('0', '1', 'pool'), so the RPN fails at the first forward pass. The anchors are given per level,
  as torchvision's own fasterrcnn_mobilenet_v3_large_fpn does.
- torch.onnx.export's default (dynamo) exporter fails on torchvision's NMS; the TorchScript-based one
  (`dynamo=False`) exports it.

Train first (torchvision's references/detection/train.py on a COCO-style heap dataset), then:

    python3 tools/export_maskrcnn.py --weights heaps.pth --classes gravel,sand --out heaps.onnx
    python3 tools/export_maskrcnn.py --random --classes gravel --out /tmp/random.onnx   # layout check
"""

import argparse
import json
import pathlib

import torch
import torchvision
from torchvision.models.detection import MaskRCNN
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.backbone_utils import mobilenet_backbone


def build(num_classes: int, pretrained_backbone: bool) -> MaskRCNN:
    backbone = mobilenet_backbone(
        backbone_name="mobilenet_v3_large",
        fpn=True,
        weights="DEFAULT" if pretrained_backbone else None,
        trainable_layers=3,
    )
    # One tuple of sizes and of ratios per feature map the backbone returns (three for MobileNet FPN).
    levels = 3
    anchors = AnchorGenerator(sizes=((32, 64, 128, 256, 512),) * levels, aspect_ratios=((0.5, 1.0, 2.0),) * levels)
    return MaskRCNN(backbone, num_classes=num_classes, rpn_anchor_generator=anchors)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", help="a state_dict saved after training (torch.save(model.state_dict()))")
    ap.add_argument("--random", action="store_true", help="random weights: checks the layout, detects nothing real")
    ap.add_argument("--classes", required=True, help="comma-separated class names, without background")
    ap.add_argument("--materials", default="", help="class=material pairs, comma-separated (e.g. gravel=gravel)")
    ap.add_argument("--objects", default="", help="classes that are not stockpiles (e.g. container,truck)")
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    if not a.weights and not a.random:
        ap.error("give --weights (a trained model) or --random (a layout check)")
    classes = [c for c in a.classes.split(",") if c]
    torch.manual_seed(0)
    model = build(1 + len(classes), pretrained_backbone=False)
    if a.weights:
        model.load_state_dict(torch.load(a.weights, map_location="cpu"))
    model.eval()
    out = pathlib.Path(a.out)
    torch.onnx.export(
        model,
        ([torch.rand(3, a.height, a.width)],),
        str(out),
        opset_version=17,
        dynamo=False,
        input_names=["image"],
        output_names=["boxes", "labels", "scores", "masks"],
        dynamic_axes={
            "image": {1: "H", 2: "W"},
            "boxes": {0: "N"},
            "labels": {0: "N"},
            "scores": {0: "N"},
            "masks": {0: "N", 2: "H", 3: "W"},
        },
    )
    sidecar = {
        "classes": ["background"] + classes,
        "materials": dict(p.split("=", 1) for p in a.materials.split(",") if "=" in p),
        "objects": [o for o in a.objects.split(",") if o],
        "layout": "mask-rcnn",
        "channel_order": "rgb",
        "input": [a.height, a.width],
    }
    out.with_suffix(".json").write_text(json.dumps(sidecar, indent=2) + "\n")
    print(f"wrote {out} and {out.with_suffix('.json')} (torch {torch.__version__}, torchvision {torchvision.__version__})")


if __name__ == "__main__":
    main()
