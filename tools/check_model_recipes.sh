#!/usr/bin/env bash
# Runs both model export recipes with random weights and decodes each model in `talus measure
# --detector onnx:` (the layouts Talus reads, end to end through ONNX Runtime). Needs a Python with
# torch 2.15 / torchvision 0.29 / ultralytics 8.4 / onnx (about 6 GB with the CUDA wheels; CPU use is
# fine) and ORT_DYLIB_PATH (see docs/detectors.md). Not part of CI: the wheels are too large for it.
#   PY=/path/to/venv/bin/python3 bash tools/check_model_recipes.sh
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PY:-python3}"
: "${ORT_DYLIB_PATH:?set ORT_DYLIB_PATH to libonnxruntime.so.1.31.1 (docs/detectors.md)}"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
cargo build --release --quiet -p talus --features onnx
talus=target/release/talus

"$PY" tools/export_maskrcnn.py --random --classes gravel --out "$work/maskrcnn.onnx"
(cd "$work" && "$PY" "$OLDPWD/tools/export_yolov8_seg.py" --random --classes gravel,container --objects container --out "$work/yolo.onnx")

# A yard from 12 m with RGB frames (the detectors read the left image).
"$talus" synth "$work/yard" --preset field-container-12m >/dev/null
"$PY" - "$work/yard" <<'PY'
import glob, sys
import numpy as np
from PIL import Image
for p in sorted(glob.glob(sys.argv[1] + "/frames/*.depth.png")):
    d = np.array(Image.open(p)).astype(np.float32)
    g = (255 * (d - d.min()) / max(1.0, d.max() - d.min())).astype(np.uint8)
    Image.fromarray(np.stack([g, (g * 0.8).astype(np.uint8), 255 - g], axis=-1)).save(p.replace(".depth.png", ".rgb.png"))
PY
for m in maskrcnn:--min-score=0 yolo:--camera-height=12; do
  model="${m%%:*}"; flag="${m#*:}"
  "$talus" measure "$work/yard" --detector "onnx:$work/$model.onnx" "${flag%%=*}" "${flag#*=}" --json >"$work/$model.out.json"
  "$PY" - "$work/$model.out.json" "$model" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
n = len(r["heaps"])
assert r["segmentation"].startswith("onnx:") and n > 0, f"{sys.argv[2]}: no instance decoded"
print(f"{sys.argv[2]}: {r['segmentation']} decoded, {n} instances measured")
PY
done
