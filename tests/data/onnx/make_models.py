"""Builds the tiny ONNX models the tests run through ONNX Runtime (rerun to regenerate).

Each model derives its masks from the image's colour, so the expected instances are known exactly:
  maskrcnn.onnx  torchvision Mask R-CNN layout: image [3,H,W] (dynamic H, W) in 0..1 ->
                 boxes [N,4], labels [N] int64, scores [N], masks [N,1,H,W]
                 instances: red region (label 1, score 0.97), green region (label 2, 0.95),
                 blue region (label 1, 0.30: below the 0.9 gate)
  maskrcnn_empty.onnx  the same layout with no detections (N = 0)
  redness.onnx   Mask R-CNN layout, one instance (label 1, score 0.93) whose mask is where red exceeds
                 green by 0.2: the simulator's iron-ore heaps, never its soil, sky or grey heaps (the
                 flight tests' detector; 0.93 sits between the default TAL_MIN_SCORE 0.9 and 0.95)
  yoloseg.onnx   YOLOv8-seg layout: images [1,3,64,64] -> output0 [1,4+2+32,3], output1 [1,32,16,16]
                 anchor 0: whole-image box, class 0, score 0.96, mask = red region
                 anchor 1: right-half box, class 1, score 0.93, mask = green region within it
                 anchor 2: score 0.2 (filtered)
Usage: python3 make_models.py   (needs: pip install onnx==1.23.2 numpy)
"""
import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper


def const(name, array):
    return helper.make_node("Constant", [], [name], value=numpy_helper.from_array(np.asarray(array), name + "_v"))


def channel_mask(prefix, image, c, axis_unsqueeze, rank4):
    """Cast(image[c] > 0.5) as float, shaped [1,H,W] (rank 3 input) or [1,1,h,w] (rank 4 input)."""
    axis = 1 if rank4 else 0
    nodes = [
        const(prefix + "_s", np.array([c], dtype=np.int64)),
        const(prefix + "_e", np.array([c + 1], dtype=np.int64)),
        const(prefix + "_a", np.array([axis], dtype=np.int64)),
        helper.make_node("Slice", [image, prefix + "_s", prefix + "_e", prefix + "_a"], [prefix + "_ch"]),
        const(prefix + "_half", np.array(0.5, dtype=np.float32)),
        helper.make_node("Greater", [prefix + "_ch", prefix + "_half"], [prefix + "_gt"]),
        helper.make_node("Cast", [prefix + "_gt"], [prefix + "_m"], to=TensorProto.FLOAT),
    ]
    return nodes, prefix + "_m"


def maskrcnn(empty):
    nodes, masks = [], []
    for k, c in enumerate([0, 1, 2]):
        n, m = channel_mask(f"c{k}", "image", c, 0, False)
        nodes += n
        nodes.append(helper.make_node("Unsqueeze", [m, "ax0"], [f"u{k}"]))
        masks.append(f"u{k}")
    nodes.insert(0, const("ax0", np.array([0], dtype=np.int64)))
    nodes.append(helper.make_node("Concat", masks, ["all_masks"], axis=0))
    n = 0 if empty else 3
    nodes += [
        const("m_s", np.array([0], dtype=np.int64)),
        const("m_e", np.array([n], dtype=np.int64)),
        helper.make_node("Slice", ["all_masks", "m_s", "m_e", "ax0"], ["masks"]),
        const("boxes", np.array([[0, 0, 1, 1]] * n, dtype=np.float32).reshape(n, 4)),
        const("labels", np.array([1, 2, 1][:n], dtype=np.int64)),
        const("scores", np.array([0.97, 0.95, 0.30][:n], dtype=np.float32)),
    ]
    graph = helper.make_graph(
        nodes,
        "maskrcnn_colour",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [3, "H", "W"])],
        [
            helper.make_tensor_value_info("boxes", TensorProto.FLOAT, ["N", 4]),
            helper.make_tensor_value_info("labels", TensorProto.INT64, ["N"]),
            helper.make_tensor_value_info("scores", TensorProto.FLOAT, ["N"]),
            helper.make_tensor_value_info("masks", TensorProto.FLOAT, ["N", 1, "H", "W"]),
        ],
    )
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], ir_version=9)


def redness():
    nodes = [
        const("ax0", np.array([0], dtype=np.int64)),
        const("r_s", np.array([0], dtype=np.int64)),
        const("r_e", np.array([1], dtype=np.int64)),
        const("g_e", np.array([2], dtype=np.int64)),
        helper.make_node("Slice", ["image", "r_s", "r_e", "ax0"], ["red"]),
        helper.make_node("Slice", ["image", "r_e", "g_e", "ax0"], ["green"]),
        helper.make_node("Sub", ["red", "green"], ["excess"]),
        const("gate", np.array(0.2, dtype=np.float32)),
        helper.make_node("Greater", ["excess", "gate"], ["ore"]),
        helper.make_node("Cast", ["ore"], ["ore_f"], to=TensorProto.FLOAT),
        helper.make_node("Unsqueeze", ["ore_f", "ax0"], ["masks"]),
        const("boxes", np.array([[0, 0, 1, 1]], dtype=np.float32)),
        const("labels", np.array([1], dtype=np.int64)),
        const("scores", np.array([0.93], dtype=np.float32)),
    ]
    graph = helper.make_graph(
        nodes,
        "maskrcnn_redness",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [3, "H", "W"])],
        [
            helper.make_tensor_value_info("boxes", TensorProto.FLOAT, [1, 4]),
            helper.make_tensor_value_info("labels", TensorProto.INT64, [1]),
            helper.make_tensor_value_info("scores", TensorProto.FLOAT, [1]),
            helper.make_tensor_value_info("masks", TensorProto.FLOAT, [1, 1, "H", "W"]),
        ],
    )
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], ir_version=9)


def yoloseg():
    nc, npr, a, s, ps = 2, 32, 3, 64, 16
    pred = np.zeros((1, 4 + nc + npr, a), dtype=np.float32)
    # anchor 0: whole image, class 0; anchor 1: right half, class 1; anchor 2: weak.
    for k, (cx, cy, w, h, c, sc) in enumerate([(32, 32, 64, 64, 0, 0.96), (48, 32, 32, 64, 1, 0.93), (16, 16, 8, 8, 0, 0.2)]):
        pred[0, 0:4, k] = [cx, cy, w, h]
        pred[0, 4 + c, k] = sc
        pred[0, 4 + nc + (0 if c == 0 else 1), k] = 1.0
    nodes = [const("output0", pred)]
    protos = []
    for k, c in enumerate([0, 1]):
        n, m = channel_mask(f"p{k}", "images", c, 1, True)
        nodes += n
        nodes += [
            helper.make_node("AveragePool", [m], [f"pool{k}"], kernel_shape=[4, 4], strides=[4, 4]),
            const(f"k20_{k}", np.array(20.0, dtype=np.float32)),
            const(f"k10_{k}", np.array(10.0, dtype=np.float32)),
            helper.make_node("Mul", [f"pool{k}", f"k20_{k}"], [f"mul{k}"]),
            helper.make_node("Sub", [f"mul{k}", f"k10_{k}"], [f"proto{k}"]),
        ]
        protos.append(f"proto{k}")
    nodes.append(const("zeros", np.zeros((1, npr - 2, ps, ps), dtype=np.float32)))
    nodes.append(helper.make_node("Concat", protos + ["zeros"], ["output1"], axis=1))
    graph = helper.make_graph(
        nodes,
        "yoloseg_colour",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, s, s])],
        [
            helper.make_tensor_value_info("output0", TensorProto.FLOAT, [1, 4 + nc + npr, a]),
            helper.make_tensor_value_info("output1", TensorProto.FLOAT, [1, npr, ps, ps]),
        ],
    )
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], ir_version=9)


for name, model in [("maskrcnn", maskrcnn(False)), ("maskrcnn_empty", maskrcnn(True)), ("yoloseg", yoloseg()), ("redness", redness())]:
    onnx.checker.check_model(model)
    onnx.save(model, f"{name}.onnx")
    print("wrote", name + ".onnx")
