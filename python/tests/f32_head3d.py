"""Float32 variants of the 3D head's training ops and of Eq. 5 (issue 15), plugged into
`test_float32.py` (its docstring: `VARIANTS` and `RUNNERS`).

Every variant runs entirely in float32 (parameters, inputs and every intermediate cast
to `np.float32`). The correct variants are written from the spec pages
(spec/detection_head.md, spec/total_loss.md) or are the independent NumPy code of
python/head3d_numpy.py run in float32; the wrong ones are plausible porting bugs.
"""

from __future__ import annotations

import copy
import math

import numpy as np

F32 = np.float32


def f32(tensors):
    return {k: np.asarray(v, dtype=F32) for k, v in tensors.items()}


# ---------------------------------------------------------------- anchors (supp. Sec. 1)


def anchors_numpy(params, positions=None, swap_axes=False, bottom_is_centre=False):
    """spec/detection_head.md, "Anchors": (n_y, n_x, C, R, 7) in float32."""
    rng = np.asarray(params["range"], dtype=F32)
    n_y, n_x = params["grid"]
    positions = positions or params["positions"]

    def coords(lo, hi, n):
        i = np.arange(n, dtype=F32)
        if positions == "cell_centres":
            return lo + (i + F32(0.5)) * ((hi - lo) / F32(n))
        if n == 1:
            return np.array([lo], dtype=F32)
        return lo + i * ((hi - lo) / F32(n - 1))

    if swap_axes:  # x spread over n_y cells and y over n_x (the grid read as [n_x, n_y])
        xs, ys = coords(rng[0], rng[3], n_y), coords(rng[1], rng[4], n_x)
        xs, ys = np.resize(xs, n_x), np.resize(ys, n_y)
    else:
        xs, ys = coords(rng[0], rng[3], n_x), coords(rng[1], rng[4], n_y)
    classes = params["classes"]
    rots = np.asarray(params["rotations"], dtype=F32)
    out = np.zeros((n_y, n_x, len(classes), len(rots), 7), dtype=F32)
    out[..., 0] = xs[None, :, None, None]
    out[..., 1] = ys[:, None, None, None]
    for c, cls in enumerate(classes):
        size = np.asarray(cls["size"], dtype=F32)
        bottom = F32(cls["bottom_z"])
        out[:, :, c, :, 2] = bottom if bottom_is_centre else bottom + size[2] / F32(2)
        out[:, :, c, :, 3:6] = size
    out[..., 6] = rots[None, None, None, :]
    return out


def anchors_variant(name):
    def run(fixture):
        results = []
        for group, case in fixture.cases():
            p = copy.deepcopy(group.params)
            if name == "other_positions":
                other = {"cell_centres": "corner_aligned", "corner_aligned": "cell_centres"}
                a = anchors_numpy(p, positions=other[p["positions"]])
            elif name == "swapped_grid_axes":
                a = anchors_numpy(p, swap_axes=True)
            elif name == "bottom_as_centre":
                a = anchors_numpy(p, bottom_is_centre=True)
            elif name == "rotation_1_57_vs_half_pi":
                p["rotations"] = [1.57 if r == math.pi / 2 else (math.pi / 2 if r == 1.57 else r) for r in p["rotations"]]
                a = anchors_numpy(p)
            else:
                assert name == "correct", name
                a = anchors_numpy(p)
            assert a.dtype == F32
            results.append({"id": case.id, "outputs": {"anchors": a}, "gradients": {}})
        return results

    return run


# ---------------------------------------------------------------- total-loss (Eq. 5)

TERMS = ["L_depth", "L_cls", "L_reg_l1", "L_reg_iou", "L_dir", "L_im_bev", "L_im_volume", "L_2d_cls", "L_2d_bbox", "L_2d_centerness"]
LOG_KEYS = [
    "loss", "loss_rpn", "rpn_loss", "loss_depth", "loss_depth_0_ce", "rpn_loss_cls", "rpn_loss_loc", "rpn_loss_iou",
    "rpn_loss_dir", "rpn_loss_imitation_spatial_features_2d", "rpn_loss_imitation_volume_features",
    "rpn2d_loss_cls", "rpn2d_loss_bbox", "rpn2d_loss_centerness", "loss_rpn2d",
]


def total_loss_numpy(params, t, d_l, swap_l1_dir=False, rpn_without_imitation=False):
    """spec/total_loss.md in float32, summed with np.sum (pairwise) in float32."""
    lam = {k: F32(params[k]) for k in ["lambda_depth", "lambda_cls", "lambda_reg_l1", "lambda_reg_iou", "lambda_dir", "lambda_im", "lambda_2d"]}
    if swap_l1_dir:
        lam["lambda_reg_l1"], lam["lambda_dir"] = lam["lambda_dir"], lam["lambda_reg_l1"]
    weights = [lam["lambda_depth"], lam["lambda_cls"], lam["lambda_reg_l1"], lam["lambda_reg_iou"], lam["lambda_dir"],
               lam["lambda_im"], lam["lambda_im"], lam["lambda_2d"], lam["lambda_2d"], lam["lambda_2d"]]
    v = np.array([t[k] for k in TERMS], dtype=F32)
    w = np.array(weights, dtype=F32) * v
    l_det = np.sum(w[1:5], dtype=F32)
    rpn = np.sum(w[1:5], dtype=F32) if rpn_without_imitation else np.sum(w[1:7], dtype=F32)
    out = {
        "L": np.sum(w, dtype=F32), "L_det": l_det, "L_im": np.sum(w[5:7], dtype=F32), "L_2d": np.sum(w[7:10], dtype=F32),
    }
    for k, name in enumerate(TERMS):
        out[f"weighted_{name}"] = w[k]
    log = [out["L"], rpn, rpn, w[0], v[0], w[1], w[2], v[3], w[4], w[5], w[6], v[7], v[8], v[9], np.sum(v[7:10], dtype=F32)]
    for key, value in zip(LOG_KEYS, log):
        out[f"log_{key}"] = value
    out = {k: np.asarray(x, dtype=F32) for k, x in out.items()}
    grads = {f"d_{name}": np.asarray(F32(weights[k]) * F32(d_l), dtype=F32) for k, name in enumerate(TERMS)}
    return out, grads


def total_loss_variant(name):
    def run(fixture):
        results = []
        for group, case in fixture.cases():
            t = f32(case.inputs)
            d_l = F32(case.cotangents["d_L"])
            out, grads = total_loss_numpy(
                group.params, t, d_l, swap_l1_dir=name == "swapped_l1_dir_weights", rpn_without_imitation=name == "rpn_without_imitation"
            )
            assert all(v.dtype == F32 for v in out.values())
            results.append({"id": case.id, "outputs": out, "gradients": grads})
        return results

    assert name in ("correct", "swapped_l1_dir_weights", "rpn_without_imitation"), name
    return run


# ---------------------------------------------------------------- the rows

VARIANTS = [
    ("anchors", "correct", "the anchor formulas of spec/detection_head.md in NumPy float32 (this file)"),
    ("anchors", "other_positions", "cell centres and corner-aligned positions swapped (the other profile's convention)"),
    ("anchors", "swapped_grid_axes", "grid read as [n_x, n_y]: x spread over n_y cells, y over n_x"),
    ("anchors", "bottom_as_centre", "z = z_bottom (the + dz/2 to the centre left out)"),
    ("anchors", "rotation_1_57_vs_half_pi", "upstream's literal 1.57 where the paper has pi/2, and vice versa"),
    ("total_loss", "correct", "Eq. 5 of spec/total_loss.md in NumPy float32, pairwise np.sum (this file)"),
    ("total_loss", "swapped_l1_dir_weights", "lambda_reg^L1 and lambda_dir swapped (0.2 and 0.5)"),
    ("total_loss", "rpn_without_imitation", "loss_rpn / rpn_loss logged without the imitation pairs"),
]

RUNNERS = {
    "anchors": anchors_variant,
    "total_loss": total_loss_variant,
}
