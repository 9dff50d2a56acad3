"""One LIGA-Stereo step in NumPy, op by op, recorded as a `liga-ref` trace (issue 22).

The step is built from the independent NumPy variants of every op that already live in
python/ (python/*_numpy.py and the float32 variants of python/tests/f32_*.py and
python/tests/test_float32.py, each written from its op's spec page and judged on every
golden case by `liga-ref verify`). It is not a transcription of the Rust: the same code
that the fixtures judge case by case here computes one whole step, every op fed by the
tensors its predecessors produced.

Precision: the float32 variants run as they are (`precision="f32"`: every input, parameter
and intermediate float32). For `precision="f64"` the same source is executed with its
working type `F32` bound to float64, so the float64 step is the same code at the other
precision (`load_variants`).

The network's own layers (feature extractor, cost aggregation, 3D convolution, BEV
backbone, heads: the cut points of spec/trace.md) are toy stand-ins: seeded linear maps
(1x1 convolutions), with their transposes in the backward, so that every cotangent in
the trace is the true gradient of the step's total loss `L` through the toy network.

`train_step(seed, precision, bug, profile)` and `inference_step(...)` return a
`liga_ref.trace.Recorder`; `BUGS` lists the planted bugs (one per stage), each a
plausible porting mistake in one op, which `liga-ref trace check` must name as the first
divergent op with no other op flagged (python/tests/test_trace.py; the measured table is
in spec/trace.md).

Both profiles (`profile="upstream"` or `"paper"`, toy parameters in `PARAMS`). Two bugs
of the issue exist only upstream (the dw/dh clamp of L_2d, the max(N_pos, 10) of Eq. 4):
in the paper profile another bug of the same stage stands in (`BUGS`).
"""

from __future__ import annotations

import copy
import importlib
import importlib.util
import math
import sys
import types
from pathlib import Path
from typing import Any, Dict, Optional, Tuple

import numpy as np

HERE = Path(__file__).resolve().parent
TESTS = HERE / "tests"
# Appended, not prepended (as python/tests/conftest.py does): python/ also holds the source
# of the package `liga_ref`, which must not shadow an installed `liga_ref`.
for _p in (HERE, TESTS):
    if str(_p) not in sys.path:
        sys.path.append(str(_p))

_TRACE_PATH = HERE / "liga_ref" / "trace.py"


def trace_module():
    """`liga_ref.trace` (the installed package's, else python/liga_ref/trace.py by path, so
    the step runs without the native module)."""
    try:
        from liga_ref import trace  # type: ignore

        return trace
    except ImportError:
        pass
    name = "liga_ref_trace_standalone"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, _TRACE_PATH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


# ---------------------------------------------------------------- the variants, at either precision

# op (snake case, as the fixtures) -> the file defining its runner
_VARIANT_FILES = ["test_float32", "f32_stereo_depth", "f32_imitation_boxes", "f32_head2d_eval", "f32_head3d", "f32_iou"]
_CACHE: Dict[str, Dict[str, Any]] = {}


def _module_at(stem: str, precision: str):
    if precision == "f32":
        return importlib.import_module(stem)
    name = f"{stem}__f64"
    if name in sys.modules:
        return sys.modules[name]
    path = TESTS / f"{stem}.py"
    src = path.read_text()
    assert src.count("F32 = np.float32") == 1, f"{path}: expected one `F32 = np.float32` binding"
    src = src.replace("F32 = np.float32", "F32 = np.float64")
    mod = types.ModuleType(name)
    mod.__file__ = str(path)
    sys.modules[name] = mod
    exec(compile(src, str(path), "exec"), mod.__dict__)
    return mod


def load_variants(precision: str) -> Dict[str, Any]:
    """{op: runner factory} of every op's variants at `precision` ("f32" or "f64"), and the
    modules under "_modules"."""
    if precision in _CACHE:
        return _CACHE[precision]
    runners: Dict[str, Any] = {}
    modules = {}
    for stem in _VARIANT_FILES:
        mod = _module_at(stem, precision)
        modules[stem] = mod
        own = getattr(mod, "RUNNERS")
        for op, r in own.items():
            # test_float32's RUNNERS also collects the float32 plugins: keep each op's own file's
            if stem == "test_float32" and op not in ("plane_sweep", "depth_loss", "bev", "imitation_adapter"):
                continue
            runners[op] = r
    runners["_modules"] = modules
    _CACHE[precision] = runners
    return runners


class _Case:
    def __init__(self, inputs, cotangents):
        self.id = "trace"
        self.name = "trace"
        self.inputs = inputs
        self.cotangents = cotangents
        self.flags = []


class _Group:
    def __init__(self, params):
        self.params = params
        self.profile = params.get("profile", "upstream") if isinstance(params, dict) else "upstream"


class _OneCase:
    """A fixture of one case, the shape the variant runners iterate."""

    def __init__(self, params, inputs, cotangents):
        self.group = _Group(params)
        self.case = _Case(inputs, cotangents)

    def cases(self):
        yield self.group, self.case


def run_variant(runners, op: str, variant: str, params, inputs, cotangents=None):
    """(outputs, gradients) of one op's variant on one set of inputs."""
    (result,) = runners[op](variant)(_OneCase(copy.deepcopy(params), dict(inputs), dict(cotangents or {})))
    return result["outputs"], result.get("gradients", {})


# ---------------------------------------------------------------- toy parameters, both profiles

# Image 16 x 32 px; LiDAR x in [2, 6], y in [-2, 2], z in [-1, 1]; 0.5 m BEV cells (dyadic:
# the target-assignment tie below is exact in f64 and in float32). The camera frame is the
# LiDAR frame rotated: camera (x, y, z) = LiDAR (-y, -z, x).
IMAGE = (16, 32)
P2 = np.array([[16.0, 0.0, 16.0, 0.0], [0.0, 16.0, 8.0, 0.0], [0.0, 0.0, 1.0, 0.0]])  # image pixels
K_F = np.array([[4.0, 0.0, 4.0, 0.0], [0.0, 4.0, 2.0, 0.0], [0.0, 0.0, 1.0, 0.0]])  # stride-4 feature pixels (paper's Eq. 2)
FOCAL_BASELINE = {"upstream": 8.0, "paper": 16.0}  # f L in image pixels
FEATURE_SIZE = {"upstream": IMAGE, "paper": (4, 8)}  # upstream: stride 1, volume subsampled by 4; paper: stride 4
BOX_RANGE = [2.0, -2.0, -1.0, 6.0, 2.0, 1.0]
ANCHOR_RANGE_UPSTREAM = [2.25, -1.75, -1.0, 5.75, 1.75, 1.0]  # corner-aligned anchors at the cell centres
CLASSES = [
    {"name": "Car", "size": [1.5, 0.75, 0.5], "bottom_z": -0.5},
    {"name": "Pedestrian", "size": [0.5, 0.375, 0.75], "bottom_z": -0.5},
    {"name": "Cyclist", "size": [1.0, 0.5, 0.75], "bottom_z": -0.5},
]
CODER = {
    "upstream": {"profile": "upstream", "frame": "lidar", "wrap_angle": True, "size_floor": 1e-05},
    "paper": {"profile": "paper", "frame": "camera", "wrap_angle": False, "size_floor": 0.0},
}
_MASK = {
    "upstream": {"profile": "upstream", "range": ANCHOR_RANGE_UPSTREAM, "positions": "anchor_grid", "height": "bev_only", "boundary": {"strict_with_margin": {"margin": 9.999999747378752e-06}}},
    "paper": {"profile": "paper", "range": BOX_RANGE, "positions": "voxel_centres", "height": "inside_3d", "boundary": "closed"},
}
_IMITATION_PAIR = {
    "upstream": {"profile": "upstream", "relu": False, "norm": "half_mean_over_channels", "normaliser": {"clamped_count_over_batch": {"min_count": 10.0}}, "scale": "given"},
    "paper": {"profile": "paper", "relu": False, "norm": "sum_of_squares", "normaliser": "positive_count", "scale": "non_zero_mean_abs"},
}
_ALIGN = lambda hi: {"align_corners": {"lo": 0.0, "hi": hi}}  # noqa: E731
_AFFINE = lambda step: {"affine": {"origin": 0.0, "step": step}}  # noqa: E731

PARAMS: Dict[str, Dict[str, Dict[str, Any]]] = {
    "upstream": {
        "plane-sweep": {"profile": "upstream", "depth_bins": {"z_min": 2.0, "v_d": 0.8, "count": 6, "offset": 0.5}, "feature_stride": 1.0, "subsample": 4, "border": "upstream_cuda"},
        "prob-volume": {"profile": "upstream", "scale": [4, 4, 4]},
        "depth-loss": {"profile": "upstream", "depth_bins": {"z_min": 2.0, "v_d": 0.2, "count": 24, "offset": 0.5}, "valid_min": 2.0, "valid_max": 6.8, "target": {"kind": "bilinear"}},
        "voxel-resample": {
            "profile": "upstream",
            "grid": {"frame": "lidar", "origin": [2.0, -2.0, -1.0], "voxel_size": [0.5, 0.5, 0.25], "shape": [8, 8, 8]},
            "stereo": {"u": _ALIGN(31.0), "v": _ALIGN(15.0), "depth": {"align_corners": {"lo": 2.0, "hi": 6.8}}},
            "semantic": {"u": _ALIGN(31.0), "v": _ALIGN(15.0)},
            "probability": {"u": _ALIGN(31.0), "v": _ALIGN(15.0), "depth": {"align_corners": {"lo": 2.0, "hi": 6.8}}},
            "validity": {"upstream": {"width": 30.0, "height": 16.0, "z_lo": 2.0, "z_hi": 6.8}},
        },
        "bev": {"profile": "upstream", "vertical_axis": 2, "factor": 4},
        "imitation-mask:bev": dict(_MASK["upstream"], grid=[8, 8]),
        "imitation-mask:volume": dict(_MASK["upstream"], grid=[2, 8, 8]),
        "imitation": {"bev": _IMITATION_PAIR["upstream"], "volume": _IMITATION_PAIR["upstream"]},
        "imitation-scale-update:bev": {"momentum": 0.99, "min_cells": 10},
        "imitation-scale-update:volume": {"momentum": 0.99, "min_cells": 10},
        "anchors": {"profile": "upstream", "range": ANCHOR_RANGE_UPSTREAM, "grid": [8, 8], "positions": "corner_aligned", "classes": CLASSES, "rotations": [0.0, 1.57]},
        "target-assign": {"profile": "upstream", "matched": [0.6, 0.5, 0.5], "unmatched": [0.45, 0.35, 0.35], "matching": "nearest_bev", "coder": CODER["upstream"]},
        "det-loss": {
            "profile": "upstream", "alpha": 0.25, "gamma": 2.0, "reg_loss": {"smooth_l1": {"beta": 1.0 / 9.0}}, "code_weights": [1.0] * 7,
            "dir_offset": 0.78539, "normaliser": {"upstream": {"clamp": 10.0}}, "weights": {"cls": 1.0, "reg_l1": 0.5, "reg_iou": 1.0, "dir": 0.2},
            "coder": CODER["upstream"], "iou": {"profile": "upstream", "union_floor": 1e-06},
        },
        "targets-2d": {"profile": "upstream", "image_size": list(IMAGE), "extent": "grid", "grid_points": 7, "near_plane": 0.01, "division": "rect_depth"},
        "anchors-2d": {"profile": "upstream", "image_size": list(IMAGE), "strides": [4, 8, 16, 32, 64], "anchor_scale": 16.0, "center_offset": 0.0},
        "assign-2d": {"profile": "upstream", "topk": 9, "inside_margin": 0.01, "std_ddof": 1, "union_floor": 1e-06, "num_classes": 3},
        "loss-2d": {
            "profile": "upstream", "num_classes": 3, "alpha": 0.25, "gamma": 2.0, "cls_weight": 1.0, "bbox_weight": 2.0, "centerness_weight": 1.0,
            "target_stds": [0.1, 0.1, 0.2, 0.2], "wh_ratio_clip": 0.016, "giou_eps": 1e-06, "centerness_sum_floor": 1e-12,
        },
        "total-loss": {"profile": "upstream", "assembly": "upstream", "lambda_depth": 1.0, "lambda_cls": 1.0, "lambda_reg_l1": 0.5, "lambda_reg_iou": 1.0, "lambda_dir": 0.2, "lambda_im": 1.0, "lambda_2d": 1.0},
        "depth-estimate": {"profile": "upstream", "depth_bins": {"z_min": 2.0, "v_d": 0.2, "count": 24, "offset": 0.5}, "window": 5, "window_rule": "best_sum"},
        "depth-metrics": {"profile": "upstream", "valid_min": 2.0, "valid_max": 6.8, "median": "lower", "box_min_points": 6},
        "decode-detections": {"profile": "upstream", "coder": CODER["upstream"], "dir_offset": 0.78539, "dir_limit_offset": 0.0, "num_dir_bins": 2, "wrap_heading": False},
        "nms-bev": {"profile": "upstream", "score_thresh": 0.1, "pre_max_size": 4096, "post_max_size": 500, "iou_thresh": 0.25, "union_floor": 1e-08},
        "kitti-eval": {"profile": "upstream", "classes": ["Car", "Pedestrian", "Cyclist"], "metrics": ["bbox", "bev", "3d"], "overlap_sets": ["strict", "loose"]},
    },
    "paper": {
        "plane-sweep": {"profile": "paper", "depth_bins": {"z_min": 2.0, "v_d": 0.8, "count": 6, "offset": 0.0}, "feature_stride": 4.0, "subsample": 1, "border": "zeros_padding"},
        "prob-volume": {"profile": "paper", "scale": [4, 4, 4]},
        "depth-loss": {"profile": "paper", "depth_bins": {"z_min": 2.0, "v_d": 0.2, "count": 24, "offset": 0.0}, "valid_min": 2.0, "valid_max": 6.8, "target": {"kind": "bilinear"}},
        "voxel-resample": {
            "profile": "paper",
            "grid": {"frame": "camera", "origin": [-2.0, -1.0, 2.0], "voxel_size": [0.5, 0.25, 0.5], "shape": [8, 8, 8]},
            "stereo": {"u": _AFFINE(1.0), "v": _AFFINE(1.0), "depth": {"bins": {"levels": {"z_min": 2.0, "v_d": 0.8, "count": 6, "offset": 0.0}}}},
            "semantic": {"u": _AFFINE(1.0), "v": _AFFINE(1.0)},
            "probability": {"u": _AFFINE(0.25), "v": _AFFINE(0.25), "depth": {"bins": {"levels": {"z_min": 2.0, "v_d": 0.2, "count": 24, "offset": 0.0}}}},
            "validity": "all",
        },
        "bev": {"profile": "paper", "vertical_axis": 3, "factor": 4},
        "imitation-mask:bev": dict(_MASK["paper"], grid=[8, 8]),
        "imitation-mask:volume": dict(_MASK["paper"], grid=[2, 8, 8]),
        "imitation": {"bev": _IMITATION_PAIR["paper"], "volume": _IMITATION_PAIR["paper"]},
        "anchors": {"profile": "paper", "range": BOX_RANGE, "grid": [8, 8], "positions": "cell_centres", "classes": CLASSES, "rotations": [0.0, math.pi / 2]},
        "target-assign": {"profile": "paper", "matched": [0.6, 0.5, 0.5], "unmatched": [0.45, 0.35, 0.35], "matching": "rotated_bev", "coder": CODER["paper"]},
        "det-loss": {
            "profile": "paper", "alpha": 0.25, "gamma": 2.0, "reg_loss": "l1", "code_weights": [1.0] * 7, "dir_offset": math.pi / 4,
            "normaliser": "positives", "weights": {"cls": 1.0, "reg_l1": 0.5, "reg_iou": 1.0, "dir": 0.2}, "coder": CODER["paper"],
            "iou": {"profile": "paper", "union_floor": 0.0},
        },
        "targets-2d": {"profile": "paper", "image_size": list(IMAGE), "extent": "corners_near_clip", "grid_points": 7, "near_plane": 0.01, "division": "homogeneous"},
        "anchors-2d": {"profile": "paper", "image_size": list(IMAGE), "strides": [4, 8, 16, 32, 64], "anchor_scale": 8.0, "center_offset": 0.5},
        "assign-2d": {"profile": "paper", "topk": 9, "inside_margin": 0.01, "std_ddof": 1, "union_floor": 1e-06, "num_classes": 3},
        "loss-2d": {
            "profile": "paper", "num_classes": 3, "alpha": 0.25, "gamma": 2.0, "cls_weight": 1.0, "bbox_weight": 2.0, "centerness_weight": 1.0,
            "target_stds": [0.1, 0.1, 0.2, 0.2], "wh_ratio_clip": None, "giou_eps": 1e-06, "centerness_sum_floor": 1e-12,
        },
        "total-loss": {"profile": "paper", "assembly": "paper", "lambda_depth": 1.0, "lambda_cls": 1.0, "lambda_reg_l1": 0.5, "lambda_reg_iou": 1.0, "lambda_dir": 0.2, "lambda_im": 1.0, "lambda_2d": 1.0},
        "depth-estimate": {"profile": "paper", "depth_bins": {"z_min": 2.0, "v_d": 0.2, "count": 24, "offset": 0.0}, "window": 5, "window_rule": "centred_on_argmax"},
        "depth-metrics": {"profile": "paper", "valid_min": 2.0, "valid_max": 6.8, "median": "mean", "box_min_points": 5},
        "decode-detections": {"profile": "paper", "coder": CODER["paper"], "dir_offset": math.pi / 4, "dir_limit_offset": 0.0, "num_dir_bins": 2, "wrap_heading": True},
        "nms-bev": {"profile": "paper", "score_thresh": 0.1, "pre_max_size": 4096, "post_max_size": 500, "iou_thresh": 0.25, "union_floor": 0.0},
        "kitti-eval": {"profile": "paper", "classes": ["Car", "Pedestrian", "Cyclist"], "metrics": ["bbox", "bev", "3d"], "overlap_sets": ["strict", "loose"]},
    },
}
PROFILES = ("upstream", "paper")

# The pipeline order of the nodes (spec/trace.md's graph: the rows of `trace check`).
_TRAIN = [
    "plane-sweep", "prob-volume", "depth-loss", "voxel-resample", "bev", "imitation-mask:bev", "imitation-mask:volume", "imitation",
    "imitation-scale-update:bev", "imitation-scale-update:volume", "anchors", "target-assign", "det-loss", "targets-2d", "anchors-2d",
    "assign-2d", "loss-2d", "total-loss",
]
TRAIN_ORDER = {"upstream": _TRAIN, "paper": [n for n in _TRAIN if not n.startswith("imitation-scale-update")]}
_INFERENCE = ["plane-sweep", "prob-volume", "depth-estimate", "depth-metrics", "voxel-resample", "bev", "anchors", "decode-detections", "nms-bev", "kitti-eval"]
INFERENCE_ORDER = {"upstream": _INFERENCE, "paper": _INFERENCE}


def order(profile: str, step: str):
    return (TRAIN_ORDER if step == "train" else INFERENCE_ORDER)[profile]


def node_params(profile: str, step: str) -> Dict[str, Dict[str, Any]]:
    return {n: copy.deepcopy(PARAMS[profile][n]) for n in order(profile, step) if n in PARAMS[profile]}


# ---------------------------------------------------------------- planted bugs

# name -> (the node it is planted in, what is wrong, the profiles it exists in).
# `step(bug=name, profile=...)` plants it. Where the paper profile has nothing to get
# wrong (no clamp in its L_2d, no max(N_pos, 10) in its Eq. 4), another bug of the same
# stage stands in.
BUGS: Dict[str, Tuple[str, str, Tuple[str, ...]]] = {
    "half_pixel_shift": ("plane-sweep", "Eq. 1: sample columns moved by half a pixel (pixel centres instead of corners)", PROFILES),
    "p_st_wrong_axis": ("prob-volume", "P_st: softmax over the image rows instead of the depth levels", PROFILES),
    "depth_all_pixels": ("depth-loss", "L_depth: averaged over every pixel instead of the N_gt valid ones", PROFILES),
    "bev_merge_transposed": ("bev", "F_BEV: pooled heights merged height-major (h' C + c) instead of channel-major", PROFILES),
    "imitation_normaliser": ("imitation", "Eq. 4: normalised by N_pos instead of max(N_pos, 10) per batch", ("upstream",)),
    "imitation_scale_with_zeros": ("imitation", "Eq. 4: the target's scale the mean of abs(F_lidar) over every value, zeros included", ("paper",)),
    "assign_tie_flipped": ("target-assign", "target assignment: an anchor tied between two boxes takes the last instead of the first", PROFILES),
    "assign_no_forced": ("target-assign", "target assignment: the forced matches (each box's best anchors) left out", PROFILES),
    "l2d_missing_clamp": ("loss-2d", "L_2d: no dw/dh clamp (and no target widening) in DeltaXYWH", ("upstream",)),
    "l2d_bbox_weight": ("loss-2d", "L_2d: the GIoU term weighted 1 instead of 2", ("paper",)),
    "wrong_lambda": ("total-loss", "Eq. 5: lambda_reg^L1 and lambda_dir swapped (0.2 and 0.5)", PROFILES),
    "nms_threshold": ("nms-bev", "NMS: IoU threshold 0.5 instead of 0.25", PROFILES),
}
INFERENCE_BUGS = {"nms_threshold"}
# Bugs that float32 cannot see, and why (the float32 model exempts what float32 may decide
# either way). None now: the tie of `assign_tie_flipped` is of dyadic boxes, whose
# intersections and unions are exact in float32 too, so the model judges it strictly.
FLOAT32_INVISIBLE: dict = {}


def _implementation(precision, bug):
    what = f"python/pipeline_numpy.py, NumPy {'float32' if precision == 'f32' else 'f64'}"
    return what + (f", planted bug {bug}" if bug else "")


def _last_argmax(a, axis=None):
    """argmax that breaks ties by the LAST maximum (the planted tie bug)."""
    flipped = np.flip(a, axis=axis)
    return a.shape[axis] - 1 - np.argmax(flipped, axis=axis)


# ---------------------------------------------------------------- the data and the toy network


def _gt_boxes():
    """LiDAR boxes [x, y, z, dx, dy, dz, heading] and classes 1..3. Two cars 0.5 m apart on
    either side of the anchor at (3.25, 0.25): equal IoU with both (an exact tie)."""
    boxes = np.array(
        [
            [3.0, 0.25, -0.25, 1.5, 0.75, 0.5, 0.0],
            [3.5, 0.25, -0.25, 1.5, 0.75, 0.5, 0.0],
            [4.75, -1.25, -0.125, 0.5, 0.375, 0.75, 0.3],
            [5.1, 1.1, -0.125, 1.0, 0.5, 0.75, -0.2],  # best IoU < 0.5 (0.42 nearest-BEV): positive only as a forced match
        ]
    )
    classes = np.array([1.0, 1.0, 2.0, 3.0])
    return boxes, classes


# KITTI label rows for kitti-eval (the conversion is not an op: a cut). The 2D boxes come
# from a KITTI-sized camera (f = 720 px) so that the objects clear the difficulty
# levels' minimum heights (25 / 40 px); the toy image is too small for that.
P_KITTI = np.array([[720.0, 0.0, 600.0, 0.0], [0.0, 720.0, 180.0, 0.0], [0.0, 0.0, 1.0, 0.0]])


def _kitti_rows(boxes, labels, scores=None):
    """(G, 16) or, with scores, (D, 17) rows [frame, class, truncated, occluded, alpha,
    x1, y1, x2, y2, h, w, l, x, y, z, ry (, score)] of LiDAR boxes, frame 0; class codes
    0 Car, 1 Pedestrian, 2 Cyclist (labels 1..3)."""
    rows = []
    for k, b in enumerate(np.asarray(boxes, dtype=np.float64)):
        x, y, z, dx, dy, dz, heading = b
        cx, cy, cz = -y, -(z - dz / 2), x  # camera frame, bottom centre
        ry = -heading - np.pi / 2
        corners = []
        for sx in (-0.5, 0.5):
            for sy in (-0.5, 0.5):
                for sz in (0.0, 1.0):
                    lx, ly = sx * dx, sy * dy
                    px = x + lx * np.cos(heading) - ly * np.sin(heading)
                    py = y + lx * np.sin(heading) + ly * np.cos(heading)
                    pz = z - dz / 2 + sz * dz
                    corners.append([-py, -pz, px])
        c = np.array(corners)
        h = c @ P_KITTI[:, :3].T + P_KITTI[:, 3]
        u, v = h[:, 0] / h[:, 2], h[:, 1] / h[:, 2]
        row = [0.0, float(labels[k]) - 1.0, 0.0, 0.0, ry - np.arctan2(cx, cz), u.min(), v.min(), u.max(), v.max(), dz, dy, dx, cx, cy, cz, ry]
        if scores is not None:
            row.append(float(scores[k]))
        rows.append(row)
    return np.array(rows).reshape(-1, 16 if scores is None else 17)


def _depth_gt(rng, boxes):
    """A sparse LiDAR depth map (1, H, W): random depths in the valid range at ~40 % of
    the pixels (0 elsewhere = no point), ~5 % of those beyond the valid range."""
    h, w = IMAGE
    d = np.zeros((1, h, w))
    take = rng.random((h, w)) < 0.4
    base = rng.uniform(2.1, 6.7, size=(h, w))
    base[rng.random((h, w)) < 0.05] = 7.5  # out of range: not valid
    d[0][take] = base[take]
    return d


class Toy:
    """The seeded stand-ins for the network layers (cut points), all linear."""

    def __init__(self, rng: np.random.Generator):
        c_feat, c_agg, c_sem, c_3d, c7 = 2, 2, 2, 2, 4
        self.c_feat, self.c_agg, self.c_sem, self.c_3d, self.c7 = c_feat, c_agg, c_sem, c_3d, c7
        self.w_agg = rng.normal(size=(c_agg, 2 * c_feat)) * 0.5  # C2: cost aggregation, 1x1x1 conv
        self.w_cost = rng.normal(size=(c_agg,))  # C3: cost head, 1 channel
        self.w_3d = rng.normal(size=(c_3d, c_agg + c_sem)) * 0.5  # C6: 3D conv
        self.w_bev = rng.normal(size=(c7, 2 * c_3d)) * 0.5  # C7: BEV backbone
        n_anchor = 6
        self.w_cls = rng.normal(size=(n_anchor * 3, c7)) * 0.5  # C8 heads, per anchor
        self.b_cls = np.full(n_anchor * 3, -1.0)
        self.w_box = rng.normal(size=(n_anchor * 7, c7)) * 0.1
        self.w_dir = rng.normal(size=(n_anchor * 2, c7)) * 0.5


def _head(w, bias, feat, k):
    """(1, C7, Y, X) -> (1, Y X 6, k): 1x1 conv, anchor-major within a cell."""
    n, c, y, x = feat.shape
    out = np.einsum("oc,ncyx->nyxo", w, feat)
    if bias is not None:
        out = out + bias
    return out.reshape(n, y * x * 6, k)


def _head_backward(w, g, shape, k):
    n, c, y, x = shape
    g = g.reshape(n, y, x, 6 * k)
    return np.einsum("oc,nyxo->ncyx", w, g)


# ---------------------------------------------------------------- the two layouts of the BEV


def _bev_to_lidar(profile, bev):
    """The BEV map in the anchors' layout (Y = LiDAR y, X = LiDAR x). Upstream's BEV is
    laid out so already; the paper's camera-frame BEV is (Z_cam, X_cam): rows forward
    (= LiDAR x), columns right (= -LiDAR y). Part of the toy backbone (a cut)."""
    if profile == "upstream":
        return bev
    return np.flip(np.swapaxes(bev, 2, 3), axis=2)


def _bev_to_lidar_backward(profile, g):
    if profile == "upstream":
        return g
    return np.swapaxes(np.flip(g, axis=2), 2, 3)


def _check_args(profile, step_kind, bug):
    if profile not in PROFILES:
        raise KeyError(f"unknown profile {profile!r} (one of {PROFILES})")
    if bug is None:
        return
    if bug not in BUGS:
        raise KeyError(f"unknown planted bug {bug!r} (BUGS: {sorted(BUGS)})")
    if profile not in BUGS[bug][2]:
        raise KeyError(f"planted bug {bug!r} does not exist in the {profile} profile")
    if (bug in INFERENCE_BUGS) != (step_kind == "inference"):
        raise KeyError(f"planted bug {bug!r} is not in the {step_kind} step")


def bugs_of(profile: str):
    return [b for b, (_, _, profiles) in BUGS.items() if profile in profiles]


# ---------------------------------------------------------------- the training step


def train_step(seed: int = 0, precision: str = "f64", bug: Optional[str] = None, profile: str = "upstream"):
    """One training step at toy size, every oracle op on the tensors of its predecessors;
    returns the Recorder (inputs, cotangents, outputs and gradients of every node)."""
    _check_args(profile, "train", bug)
    up = profile == "upstream"
    tr = trace_module()
    v = load_variants(precision)
    mods = v["_modules"]
    dt = np.float32 if precision == "f32" else np.float64
    cast = lambda a: np.asarray(a, dtype=dt)  # noqa: E731
    rng = np.random.default_rng(seed)
    toy = Toy(rng)
    params = node_params(profile, "train")
    rec = tr.Recorder(profile=profile, step="train", dtype="float32" if precision == "f32" else "float64", implementation=_implementation(precision, bug))
    for node, p in params.items():
        rec.params(node, p)
    h, w = IMAGE
    fh, fw = FEATURE_SIZE[profile]
    boxes, classes = _gt_boxes()

    # ---- forward
    # C1 (feature extractor, cut): the stereo features
    feat_left = cast(rng.normal(size=(1, toy.c_feat, fh, fw)))
    feat_right = cast(rng.normal(size=(1, toy.c_feat, fh, fw)))
    ps_in = {"feat_left": feat_left, "feat_right": feat_right, "focal_baseline": cast([FOCAL_BASELINE[profile]])}
    ps_variant = "half_pixel_shift" if bug == "half_pixel_shift" else "correct"
    vol_shape = (1, 2 * toy.c_feat, 6, 4, 8)
    # the forward needs no cotangent; the backward is run below once d_volume is known
    out, _ = run_variant(v, "plane_sweep", ps_variant, params["plane-sweep"], ps_in, {"d_volume": cast(np.zeros(vol_shape))})
    volume = cast(out["volume"])
    assert volume.shape == vol_shape, volume.shape
    # C2, C3 (cost aggregation and cost head, cut)
    agg = cast(np.einsum("oc,ncdhw->nodhw", toy.w_agg, volume))
    cost = cast(np.einsum("c,ncdhw->ndhw", toy.w_cost, agg))
    # prob-volume: forward now (its cotangents come back from depth-loss and Eq. 2)
    pv_variant = "softmax_over_height" if bug == "p_st_wrong_axis" else "correct"
    up_shape = (1, 24, h, w)
    out, _ = run_variant(v, "prob_volume", pv_variant, params["prob-volume"], {"cost": cost},
                         {"d_upsampled_cost": cast(np.zeros(up_shape)), "d_depth_probability": cast(np.zeros(up_shape))})
    upsampled, p_st = cast(out["upsampled_cost"]), cast(out["depth_probability"])
    # C4 (semantic feature, cut), stride 4
    sem = cast(rng.normal(size=(1, toy.c_sem, 4, 8)))
    proj = cast((P2 if up else K_F)[None])
    vr_in = {"stereo_volume": agg, "semantic_feature": sem, "depth_probability": p_st, "projection": proj}
    v3_shape = (1, toy.c_agg + toy.c_sem, 8, 8, 8)
    out, _ = run_variant(v, "voxel_resample", "correct", params["voxel-resample"], vr_in, {"d_volume_3d": cast(np.zeros(v3_shape))})
    volume_3d = cast(out["volume_3d"])
    assert volume_3d.shape == v3_shape, volume_3d.shape
    # C6 (3D conv, cut)
    v6 = cast(np.einsum("oc,nczyx->nozyx", toy.w_3d, volume_3d))
    bev_variant = "swapped_axis" if bug == "bev_merge_transposed" else "correct"
    out, _ = run_variant(v, "bev", bev_variant, params["bev"], {"volume": v6}, {"d_bev": cast(np.zeros((1, 2 * toy.c_3d, 8, 8)))})
    bev = cast(out["bev"])
    # C7 (BEV backbone, cut), in the anchors' layout
    c7 = cast(np.einsum("oc,ncyx->noyx", toy.w_bev, _bev_to_lidar(profile, bev)))
    # imitation: masks, (upstream) running scales, loss
    gt3 = cast(boxes[None])
    out, _ = run_variant(v, "imitation_mask", "correct", params["imitation-mask:bev"], {"boxes": gt3})
    fg_bev = cast(out["fg_mask"])
    out, _ = run_variant(v, "imitation_mask", "correct", params["imitation-mask:volume"], {"boxes": gt3})
    fg_vol = cast(out["fg_mask"])
    lidar_bev = cast(rng.normal(size=(1, toy.c7, 8, 8)) * (rng.random((1, 1, 8, 8)) < 0.7))
    lidar_vol = cast(rng.normal(size=(1, toy.c_3d, 2, 8, 8)) * (rng.random((1, 1, 2, 8, 8)) < 0.7))
    weight_bev = cast(rng.normal(size=(toy.c7, toy.c7)) * 0.5)
    bias_bev = cast(rng.normal(size=toy.c7) * 0.1)
    weight_vol = cast(rng.normal(size=(toy.c_3d, toy.c_3d)) * 0.5)
    bias_vol = cast(rng.normal(size=toy.c_3d) * 0.1)
    if up:
        # the volume pair imitates the pooled volume: a view of the BEV, channel c H' + h'
        stereo_vol = bev.reshape(1, toy.c_3d, 2, 8, 8)
    else:
        # the paper profile's pooled volume is camera-frame (Z_cam, X_cam); the pair's
        # LiDAR-layout volume is a cut
        stereo_vol = cast(rng.normal(size=(1, toy.c_3d, 2, 8, 8)))
    im_in = {
        "stereo_bev": c7, "weight_bev": weight_bev, "bias_bev": bias_bev, "lidar_bev": lidar_bev, "fg_mask_bev": fg_bev,
        "stereo_volume": stereo_vol, "weight_volume": weight_vol, "bias_volume": bias_vol, "lidar_volume": lidar_vol, "fg_mask_volume": fg_vol,
    }
    su = {}
    if up:
        im_in["scale_bev"] = cast(rng.uniform(0.5, 1.5, size=toy.c7))  # S1: the running scales before the step
        im_in["scale_volume"] = cast(rng.uniform(0.5, 1.5, size=toy.c_3d))
        for pair in ("bev", "volume"):
            node = f"imitation-scale-update:{pair}"
            inp = {"scale": im_in[f"scale_{pair}"], "lidar": im_in[f"lidar_{pair}"], "fg_mask": im_in[f"fg_mask_{pair}"]}
            out, _ = run_variant(v, "imitation_scale_update", "correct", params[node], inp)
            su[node] = (inp, out)
    # 3D head: anchors, targets, loss
    out, _ = run_variant(v, "anchors", "correct", params["anchors"], {})
    anchors = cast(out["anchors"])
    gt_cls = cast(classes[None])
    ta_in = {"anchors": anchors, "gt_boxes": gt3, "gt_classes": gt_cls}
    if bug == "assign_no_forced":
        ta, _ = run_variant(v, "target_assign", "no_forced_matches", params["target-assign"], ta_in)
    else:
        h3 = importlib.import_module("head3d_numpy")
        argmax = _last_argmax if bug == "assign_tie_flipped" else np.argmax
        ta = h3.assign(params["target-assign"], anchors, gt3, gt_cls, argmax=argmax, dtype=dt, rotated_iou=mods["f32_head3d"].rotated_bev_iou32)
    ta = {k: cast(x) for k, x in ta.items()}
    cls_logits = cast(_head(toy.w_cls, toy.b_cls, c7, 3))
    box_codes = cast(_head(toy.w_box, None, c7, 7))
    dir_logits = cast(_head(toy.w_dir, None, c7, 2))
    dl_in = {"cls_logits": cls_logits, "box_codes": box_codes, "dir_logits": dir_logits, "anchors": anchors, "labels": ta["labels"], "box_targets": ta["box_targets"]}
    # 2D head: targets, anchors, assignment
    out, _ = run_variant(v, "targets_2d", "correct", params["targets-2d"], {"gt_boxes": cast(boxes), "projection": cast(P2)})
    t2d = {k: cast(x) for k, x in out.items()}
    out, _ = run_variant(v, "anchors_2d", "correct", params["anchors-2d"], {})
    anchors_2d, n_level = cast(out["anchors"]), cast(out["num_level_anchors"])
    as_in = {"anchors": anchors_2d, "num_level_anchors": n_level, "gt_boxes_2d": t2d["boxes_2d"], "gt_centers_2d": t2d["centers_2d"], "gt_labels": cast(classes - 1)}
    out, _ = run_variant(v, "assign_2d", "correct", params["assign-2d"], as_in)
    as2 = {k: cast(x) for k, x in out.items()}
    a2 = len(anchors_2d)
    # C9 (2D head, cut); one positive anchor predicts a width beyond upstream's dw clamp
    cls2 = cast(rng.normal(size=(a2, 3)))
    deltas2 = rng.normal(size=(a2, 4, 3)) * 0.5
    pos2 = np.flatnonzero(as2["labels"] < 3)
    if up and len(pos2):
        a0 = pos2[0]
        deltas2[a0, 2, int(as2["labels"][a0])] = 25.0  # dw = 25 x 0.2 = 5 > |ln 0.016|
    deltas2 = cast(deltas2)
    ctr2 = cast(rng.normal(size=a2))
    l2_in = {"cls_logits": cls2, "box_deltas": deltas2, "centerness_logits": ctr2, "anchors": anchors_2d, "gt_boxes_2d": t2d["boxes_2d"], "labels": as2["labels"], "assigned_gt": as2["assigned_gt"]}
    # depth loss on the upsampled cost
    depth_gt = cast(_depth_gt(rng, boxes))
    dp_in = {"cost": upsampled, "depth_gt": depth_gt}

    # ---- the losses, forward and backward: the cotangents of the loss terms come from
    # total-loss, which needs the terms first: run each loss op with unit (or zero)
    # cotangents, total-loss, then again with total-loss's gradients.
    im_variant = {"imitation_normaliser": "missing_clamp", "imitation_scale_with_zeros": "scale_over_all_values"}.get(bug, "correct")
    one = cast(1.0)
    im_out, _ = run_variant(v, "imitation", im_variant, params["imitation"], im_in, {"d_loss": one})
    det_out, _ = run_variant(v, "det_loss", "correct", params["det-loss"], dl_in, {k: cast(0.0) for k in ("d_l_cls", "d_l_reg_l1", "d_l_reg_iou", "d_l_dir", "d_l_det")})
    l2_variant = {"l2d_missing_clamp": "no_clamp", "l2d_bbox_weight": "bbox_weight_1"}.get(bug, "correct")
    l2_out, _ = run_variant(v, "loss_2d", l2_variant, params["loss-2d"], l2_in, {k: cast(0.0) for k in ("d_loss_cls", "d_loss_bbox", "d_loss_centerness", "d_loss_2d")})
    dp_variant = "wrong_normaliser" if bug == "depth_all_pixels" else "correct"
    dp_out, _ = run_variant(v, "depth_loss", dp_variant, params["depth-loss"], dp_in, {"d_loss": one})
    terms = {
        "L_depth": dp_out["loss"], "L_cls": det_out["l_cls"], "L_reg_l1": det_out["l_reg_l1"], "L_reg_iou": det_out["l_reg_iou"], "L_dir": det_out["l_dir"],
        "L_im_bev": im_out["loss_bev"], "L_im_volume": im_out["loss_volume"],
        "L_2d_cls": l2_out["loss_cls"], "L_2d_bbox": l2_out["loss_bbox"], "L_2d_centerness": l2_out["loss_centerness"],
    }
    terms = {k: cast(x) for k, x in terms.items()}
    tl_variant = "swapped_l1_dir_weights" if bug == "wrong_lambda" else "correct"
    tl_out, tl_grad = run_variant(v, "total_loss", tl_variant, params["total-loss"], terms, {"d_L": one})
    g = {k: cast(x) for k, x in tl_grad.items()}
    assert g["d_L_im_bev"] == g["d_L_im_volume"], "one cotangent d_loss for both imitation pairs"

    im_cot = {"d_loss": g["d_L_im_bev"]}
    im_out, im_grad = run_variant(v, "imitation", im_variant, params["imitation"], im_in, im_cot)
    dl_cot = {"d_l_cls": g["d_L_cls"], "d_l_reg_l1": g["d_L_reg_l1"], "d_l_reg_iou": g["d_L_reg_iou"], "d_l_dir": g["d_L_dir"], "d_l_det": cast(0.0)}
    det_out, det_grad = run_variant(v, "det_loss", "correct", params["det-loss"], dl_in, dl_cot)
    l2_cot = {"d_loss_cls": g["d_L_2d_cls"], "d_loss_bbox": g["d_L_2d_bbox"], "d_loss_centerness": g["d_L_2d_centerness"], "d_loss_2d": cast(0.0)}
    l2_out, l2_grad = run_variant(v, "loss_2d", l2_variant, params["loss-2d"], l2_in, l2_cot)
    dp_cot = {"d_loss": g["d_L_depth"]}
    dp_out, dp_grad = run_variant(v, "depth_loss", dp_variant, params["depth-loss"], dp_in, dp_cot)

    # ---- backward through the toy network and the oracle ops
    d_c7 = _head_backward(toy.w_cls, det_grad["d_cls_logits"], c7.shape, 3)
    d_c7 = d_c7 + _head_backward(toy.w_box, det_grad["d_box_codes"], c7.shape, 7)
    d_c7 = d_c7 + _head_backward(toy.w_dir, det_grad["d_dir_logits"], c7.shape, 2)
    d_c7 = d_c7 + im_grad["d_stereo_bev"]
    d_bev = _bev_to_lidar_backward(profile, np.einsum("oc,noyx->ncyx", toy.w_bev, d_c7))
    if up:  # the pooled volume is a view of the BEV: its imitation gradient joins d_bev
        d_bev = d_bev + np.asarray(im_grad["d_stereo_volume"]).reshape(1, 2 * toy.c_3d, 8, 8)
    d_bev = cast(d_bev)
    _, bev_grad = run_variant(v, "bev", bev_variant, params["bev"], {"volume": v6}, {"d_bev": d_bev})
    d_volume_3d = cast(np.einsum("oc,nozyx->nczyx", toy.w_3d, bev_grad["d_volume"]))
    _, vr_grad = run_variant(v, "voxel_resample", "correct", params["voxel-resample"], vr_in, {"d_volume_3d": d_volume_3d})
    # upstream detaches P_st before Eq. 2 (no gradient reaches the softmax); the paper's
    # P_st takes Eq. 2's gradient
    d_p = cast(vr_grad["d_depth_probability"]) if not up else cast(np.zeros(up_shape))
    pv_cot = {"d_upsampled_cost": cast(dp_grad["d_cost"]), "d_depth_probability": d_p}
    pv_out, pv_grad = run_variant(v, "prob_volume", pv_variant, params["prob-volume"], {"cost": cost}, pv_cot)
    d_agg = vr_grad["d_stereo_volume"] + np.einsum("c,ndhw->ncdhw", toy.w_cost, pv_grad["d_cost"])
    d_volume = cast(np.einsum("oc,nodhw->ncdhw", toy.w_agg, d_agg))
    ps_out, ps_grad = run_variant(v, "plane_sweep", ps_variant, params["plane-sweep"], ps_in, {"d_volume": d_volume})

    # ---- the trace, in pipeline order
    rec.record("plane-sweep", **ps_in, d_volume=d_volume, **ps_out, **ps_grad)
    rec.record("prob-volume", cost=cost, **pv_cot, **pv_out, **pv_grad)
    rec.record("depth-loss", **dp_in, **dp_cot, **_pick(dp_out, ("loss", "num_valid", "target", "log_prob")), **dp_grad)
    rec.record("voxel-resample", **vr_in, d_volume_3d=d_volume_3d, volume_3d=volume_3d, **vr_grad)
    rec.record("bev", volume=v6, d_bev=d_bev, bev=bev, **bev_grad)
    rec.record("imitation-mask:bev", boxes=gt3, fg_mask=fg_bev)
    rec.record("imitation-mask:volume", boxes=gt3, fg_mask=fg_vol)
    rec.record("imitation", **im_in, **im_cot, **im_out, **im_grad)
    for node, (inp, out) in su.items():
        rec.record(node, **inp, **out)
    rec.record("anchors", anchors=anchors)
    rec.record("target-assign", **ta_in, **ta)
    rec.record("det-loss", **dl_in, **dl_cot, **_pick(det_out, ("l_cls", "l_reg_l1", "l_reg_iou", "l_dir", "l_det", "num_pos", "dir_targets")), **det_grad)
    rec.record("targets-2d", gt_boxes=cast(boxes), projection=cast(P2), **t2d)
    rec.record("anchors-2d", anchors=anchors_2d, num_level_anchors=n_level)
    rec.record("assign-2d", **as_in, **as2)
    rec.record("loss-2d", **l2_in, **l2_cot, **l2_out, **l2_grad)
    rec.record("total-loss", **terms, d_L=one, **tl_out, **tl_grad)
    return rec


def _pick(d, names):
    return {k: d[k] for k in names if k in d}


# ---------------------------------------------------------------- the inference step


def inference_step(seed: int = 0, precision: str = "f64", bug: Optional[str] = None, profile: str = "upstream"):
    """The inference step at toy size, forward only: the stereo ops, the depth estimate
    and its metrics, Eq. 2 and the BEV, decoding and NMS of the toy heads' outputs, and
    the KITTI evaluation of the kept boxes (one frame)."""
    _check_args(profile, "inference", bug)
    up = profile == "upstream"
    tr = trace_module()
    v = load_variants(precision)
    dt = np.float32 if precision == "f32" else np.float64
    cast = lambda a: np.asarray(a, dtype=dt)  # noqa: E731
    rng = np.random.default_rng(1000 + seed)
    toy = Toy(rng)
    params = node_params(profile, "inference")
    rec = tr.Recorder(profile=profile, step="inference", dtype="float32" if precision == "f32" else "float64", implementation=_implementation(precision, bug))
    h, w = IMAGE
    fh, fw = FEATURE_SIZE[profile]
    boxes, classes = _gt_boxes()
    zeros = lambda shape: cast(np.zeros(shape))  # noqa: E731  (the runners read a cotangent; none is recorded)
    ps_in = {"feat_left": cast(rng.normal(size=(1, toy.c_feat, fh, fw))), "feat_right": cast(rng.normal(size=(1, toy.c_feat, fh, fw))), "focal_baseline": cast([FOCAL_BASELINE[profile]])}
    ps_out, _ = run_variant(v, "plane_sweep", "correct", params["plane-sweep"], ps_in, {"d_volume": zeros((1, 2 * toy.c_feat, 6, 4, 8))})
    agg = cast(np.einsum("oc,ncdhw->nodhw", toy.w_agg, ps_out["volume"]))
    cost = cast(np.einsum("c,ncdhw->ndhw", toy.w_cost, agg))
    up_shape = (1, 24, h, w)
    pv_out, _ = run_variant(v, "prob_volume", "correct", params["prob-volume"], {"cost": cost}, {"d_upsampled_cost": zeros(up_shape), "d_depth_probability": zeros(up_shape)})
    pv_out = {k: cast(x) for k, x in pv_out.items()}
    de_out, _ = run_variant(v, "depth_estimate", "correct", params["depth-estimate"], {"cost": pv_out["upsampled_cost"]}, {"d_depth_global": zeros((1, h, w))})
    de_out = {k: cast(x) for k, x in de_out.items()}
    depth_gt = cast(_depth_gt(rng, boxes))
    box_id = np.zeros((1, h, w))
    box_id[0, 4:10, 6:14] = 1.0  # two boxes' pixels (the second one partly hidden by the first)
    box_id[0, 6:12, 12:22] = 2.0
    box_id = cast(box_id)
    dm_in = {"depth_pred": de_out["depth_local"], "depth_gt": depth_gt, "box_id": box_id}
    dm_out, _ = run_variant(v, "depth_metrics", "correct", params["depth-metrics"], dm_in)
    sem = cast(rng.normal(size=(1, toy.c_sem, 4, 8)))
    vr_in = {"stereo_volume": agg, "semantic_feature": sem, "depth_probability": pv_out["depth_probability"], "projection": cast((P2 if up else K_F)[None])}
    vr_out, _ = run_variant(v, "voxel_resample", "correct", params["voxel-resample"], vr_in, {"d_volume_3d": zeros((1, toy.c_agg + toy.c_sem, 8, 8, 8))})
    v6 = cast(np.einsum("oc,nczyx->nozyx", toy.w_3d, vr_out["volume_3d"]))
    bev_out, _ = run_variant(v, "bev", "correct", params["bev"], {"volume": v6}, {"d_bev": zeros((1, 2 * toy.c_3d, 8, 8))})
    c7 = cast(np.einsum("oc,ncyx->noyx", toy.w_bev, _bev_to_lidar(profile, bev_out["bev"])))
    out, _ = run_variant(v, "anchors", "correct", params["anchors"], {})
    anchors5 = cast(out["anchors"])
    anchors = anchors5.reshape(-1, 7)
    n = len(anchors)
    # C8 of the one sample: the box and direction heads on C7; class logits drawn with a
    # bias that leaves ~16 % of the scores (~60 per class) above the 0.1 threshold
    dc_in = {
        "anchors": anchors,
        "box_codes": cast(_head(toy.w_box, None, c7, 7)[0]),
        "dir_logits": cast(_head(toy.w_dir, None, c7, 2)[0]),
        "cls_logits": cast(rng.normal(size=(n, 3)) - 3.2),
    }
    out, _ = run_variant(v, "decode_detections", "correct", params["decode-detections"], dc_in, {"d_boxes": zeros((n, 7)), "d_scores": zeros((n, 3))})
    dc_out = {k: cast(x) for k, x in out.items()}
    nms_params = copy.deepcopy(params["nms-bev"])
    if bug == "nms_threshold":
        nms_params["iou_thresh"] = 0.5
    nms_out, _ = run_variant(v, "nms_bev", "correct", nms_params, {"boxes": dc_out["boxes"], "scores": dc_out["scores"]})
    # kitti-eval of the one frame: the kept boxes converted to KITTI rows (a cut). The toy
    # heads are random, so three jittered copies of ground-truth boxes join them as
    # confident detections, and the one-frame AP is not trivially 0.
    kept = np.asarray(nms_out["kept_index"]).astype(int)
    jitter = boxes[:3] + rng.normal(size=(3, 7)) * np.array([0.1, 0.1, 0.05, 0.05, 0.05, 0.05, 0.05])
    det_boxes = np.concatenate([np.asarray(dc_out["boxes"], dtype=np.float64)[kept], jitter])
    det_labels = np.concatenate([np.asarray(nms_out["kept_label"], dtype=np.float64), classes[:3]])
    det_scores = np.concatenate([np.asarray(nms_out["kept_score"], dtype=np.float64), [0.9, 0.8, 0.7]])
    ke_in = {"gt": cast(_kitti_rows(boxes, classes)), "det": cast(_kitti_rows(det_boxes, det_labels, det_scores))}
    ke_out, _ = run_variant(v, "kitti_eval", "correct", params["kitti-eval"], ke_in)
    for node, p in params.items():
        rec.params(node, p)
    rec.record("plane-sweep", **ps_in, volume=ps_out["volume"])
    rec.record("prob-volume", cost=cost, **pv_out)
    rec.record("depth-estimate", cost=pv_out["upsampled_cost"], **de_out)
    rec.record("depth-metrics", **dm_in, **dm_out)
    rec.record("voxel-resample", **vr_in, volume_3d=vr_out["volume_3d"])
    rec.record("bev", volume=v6, bev=bev_out["bev"])
    rec.record("anchors", anchors=anchors5)
    rec.record("decode-detections", **dc_in, **dc_out)
    rec.record("nms-bev", boxes=dc_out["boxes"], scores=dc_out["scores"], **nms_out)
    rec.record("kitti-eval", **ke_in, **ke_out)
    return rec


def step(seed: int = 0, precision: str = "f64", bug: Optional[str] = None, profile: str = "upstream"):
    """The step a bug lives in: training, or inference for the NMS bug."""
    if bug in INFERENCE_BUGS:
        return inference_step(seed, precision, bug, profile)
    return train_step(seed, precision, bug, profile)


def main(argv=None) -> int:
    """`python3 python/pipeline_numpy.py --out step.npz [--profile P] [--precision f64|f32]
    [--step train|inference] [--bug NAME] [--seed N]`: write the NumPy step's trace (with a
    planted bug, to see what `liga-ref trace check` says about it)."""
    import argparse

    ap = argparse.ArgumentParser(description="Write the trace of the NumPy LIGA-Stereo step (toy size).")
    ap.add_argument("--out", required=True)
    ap.add_argument("--profile", choices=PROFILES, default="upstream")
    ap.add_argument("--precision", choices=("f64", "f32"), default="f64")
    ap.add_argument("--step", choices=("train", "inference"), default=None, help="default: train, or inference for the NMS bug")
    ap.add_argument("--bug", choices=sorted(BUGS), default=None)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    kind = a.step or ("inference" if a.bug in INFERENCE_BUGS else "train")
    try:
        fn = inference_step if kind == "inference" else train_step
        rec = fn(a.seed, a.precision, a.bug, a.profile)
    except KeyError as e:
        print(f"pipeline_numpy: {e.args[0]}", file=sys.stderr)
        return 2
    print(rec.save(a.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
