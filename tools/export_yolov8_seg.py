#!/usr/bin/env python3
"""Exports a YOLOv8 segmentation model to ONNX in the layout Talus decodes (input [1,3,640,640];
outputs [1,4+nc+32,8400] and [1,32,160,160]), with its sidecar JSON beside it.

Written against ultralytics 8.4.190 with torch 2.15.0 (PyPI, CPU use), and checked there with random
weights built offline from the model yaml (`--random`), decoding in `talus measure --detector onnx:`.
No weights are downloaded: a trained model is your own `best.pt`.

    yolo segment train data=heaps.yaml model=yolov8n-seg.yaml imgsz=640    # your labelled heaps
    python3 tools/export_yolov8_seg.py --weights runs/segment/train/weights/best.pt --out heaps.onnx
    python3 tools/export_yolov8_seg.py --random --classes gravel,container --objects container --out /tmp/y.onnx
"""

import argparse
import json
import pathlib
import shutil


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--weights", help="a trained best.pt")
    ap.add_argument("--random", action="store_true", help="random weights from yolov8n-seg.yaml (a layout check)")
    ap.add_argument("--classes", default="", help="class names for --random, comma-separated (a trained model has its own)")
    ap.add_argument("--materials", default="", help="class=material pairs, comma-separated")
    ap.add_argument("--objects", default="", help="classes that are not stockpiles (e.g. container,truck)")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    if not a.weights and not a.random:
        ap.error("give --weights (a trained model) or --random (a layout check)")
    import torch
    from ultralytics import YOLO
    import ultralytics

    torch.manual_seed(0)
    if a.random:
        classes = [c for c in a.classes.split(",") if c] or ["heap"]
        # yolov8n-seg's architecture with our number of classes, built from the packaged yaml (the
        # file keeps its name: ultralytics reads the scale, n, from it). No download.
        import tempfile

        import yaml
        from ultralytics.nn.tasks import yaml_model_load

        cfg = yaml_model_load("yolov8n-seg.yaml")
        cfg["nc"] = len(classes)
        tmp = pathlib.Path(tempfile.mkdtemp()) / "yolov8n-seg.yaml"
        tmp.write_text(yaml.safe_dump({k: v for k, v in cfg.items() if k not in ("yaml_file", "scale")}))
        model = YOLO(str(tmp))
        model.model.names = {i: c for i, c in enumerate(classes)}
        # Random weights score every anchor near ultralytics' prior (about 0.01) and their masks are
        # random: raise the class and mask-coefficient biases so a layout check sees detections with
        # pixels through Talus's score gate. Nothing here is a trained detector.
        from ultralytics.nn.modules.head import Segment

        for m in model.model.modules():
            if isinstance(m, Segment):
                for seq in m.cv3:
                    seq[-1].bias.data.fill_(4.0)
                for seq in m.cv4:
                    seq[-1].bias.data.fill_(1.0)
    else:
        model = YOLO(a.weights)
        classes = [model.model.names[i] for i in sorted(model.model.names)]
    exported = pathlib.Path(model.export(format="onnx", imgsz=640, opset=17, dynamic=False, simplify=False))
    out = pathlib.Path(a.out)
    if exported.resolve() != out.resolve():
        shutil.move(str(exported), out)
    sidecar = {
        "classes": classes,
        "materials": dict(p.split("=", 1) for p in a.materials.split(",") if "=" in p),
        "objects": [o for o in a.objects.split(",") if o],
        "layout": "yolo-seg",
        "channel_order": "rgb",
        "input": [640, 640],
    }
    out.with_suffix(".json").write_text(json.dumps(sidecar, indent=2) + "\n")
    print(f"wrote {out} and {out.with_suffix('.json')} (ultralytics {ultralytics.__version__}, torch {torch.__version__})")


if __name__ == "__main__":
    main()
