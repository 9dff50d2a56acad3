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


# ---------------------------------------------------------------- det-loss (Eq. 5, L_det)

import head3d_numpy as h3  # noqa: E402


def _clip_to_rectangle(points, hx, hy):
    """Sutherland-Hodgman: the convex polygon `points` (float32, in the rectangle's own
    frame) clipped to [-hx, hx] x [-hy, hy]; a crossing gets the clip line's coordinate
    exactly, so edges on the rectangle's boundary are recognised by equality."""
    for axis, bound in ((0, hx), (0, -hx), (1, hy), (1, -hy)):
        inside = (lambda p: p[axis] <= bound) if bound > 0 else (lambda p: p[axis] >= bound)
        out = []
        n = len(points)
        for i in range(n):
            p, q = points[i], points[(i + 1) % n]
            if inside(p):
                out.append(p)
            if inside(p) != inside(q):
                t = (bound - p[axis]) / (q[axis] - p[axis])
                other = 1 - axis
                c = [F32(0), F32(0)]
                c[axis] = bound
                c[other] = p[other] + t * (q[other] - p[other])
                out.append(np.array(c, dtype=F32))
        points = out
        if not points:
            return []
    return points


def iou3d_and_grad32(a, b, union_floor, union_term=True):
    """IoU_3d(a, b) and dIoU/da (7) in float32, written from spec/iou3d.md: b's corners in
    a's frame clipped to a's rectangle; dA/da from the overlap polygon's edges on a's
    boundary (length x normal velocity, the boundary integral of python/head3d_numpy.py)."""
    a, b = np.asarray(a, dtype=F32), np.asarray(b, dtype=F32)
    ca, sa = np.cos(a[6]), np.sin(a[6])
    cb, sb = np.cos(b[6]), np.sin(b[6])
    hx, hy = a[3] / F32(2), a[4] / F32(2)
    corners = []
    for u, v in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
        lu, lv = F32(u) * b[3] / F32(2), F32(v) * b[4] / F32(2)
        wx = (b[0] - a[0]) + (lu * cb - lv * sb)
        wy = (b[1] - a[1]) + (lu * sb + lv * cb)
        corners.append(np.array([wx * ca + wy * sa, -wx * sa + wy * ca], dtype=F32))
    poly = _clip_to_rectangle(corners, hx, hy)
    area = F32(0)
    for i in range(1, len(poly) - 1):
        e1, e2 = poly[i] - poly[0], poly[i + 1] - poly[0]
        area += (e1[0] * e2[1] - e1[1] * e2[0]) / F32(2)
    area = abs(area)
    ta, tb = a[2] + a[5] / F32(2), b[2] + b[5] / F32(2)
    ba, bb = a[2] - a[5] / F32(2), b[2] - b[5] / F32(2)
    h = max(min(ta, tb) - max(ba, bb), F32(0))
    va, vb = a[3] * a[4] * a[5], b[3] * b[4] * b[5]
    i3 = area * h
    union = va + vb - i3
    denom = max(union, F32(union_floor))
    iou = i3 / denom
    grad = np.zeros(7, dtype=F32)
    if area == 0 or h == 0:
        return iou, grad
    d_area = np.zeros(7, dtype=F32)
    for i in range(len(poly)):
        p, q = poly[i], poly[(i + 1) % len(poly)]
        length = np.hypot(q[0] - p[0], q[1] - p[1])
        if length == 0:
            continue
        mu, mv = (p[0] + q[0]) / F32(2), (p[1] + q[1]) / F32(2)
        for axis, bound, normal in ((0, hx, (1, 0)), (0, -hx, (-1, 0)), (1, hy, (0, 1)), (1, -hy, (0, -1))):
            if not (p[axis] == bound and q[axis] == bound):
                continue
            n0, n1 = F32(normal[0]), F32(normal[1])
            # Velocities of the boundary point in a's frame for x, y, dx, dy, heading.
            vel = {0: (ca, -sa), 1: (sa, ca), 3: (mu / a[3], F32(0)), 4: (F32(0), mv / a[4]), 6: (-mv, mu)}
            for k, (w0, w1) in vel.items():
                d_area[k] += length * (w0 * n0 + w1 * n1)
    d_h = np.zeros(7, dtype=F32)
    d_h[2] = F32(ta < tb) - F32(ba > bb)
    d_h[5] = F32(0.5) * F32(ta < tb) + F32(0.5) * F32(ba > bb)
    d_i = d_area * h + area * d_h
    d_va = np.array([0, 0, 0, a[4] * a[5], a[3] * a[5], a[3] * a[4], 0], dtype=F32)
    if union < F32(union_floor):
        return iou, d_i / F32(union_floor)
    if not union_term:  # the wrong variant: the union's dependence on a forgotten
        return iou, d_i / denom
    return iou, (d_i * denom - i3 * (d_va - d_i)) / (denom * denom)


def det_loss32(params, inputs, cot, normaliser=None, dir_offset=None, focal_alpha=None, union_term=True):
    """L_det of spec/detection_head.md in float32 (every input, parameter and
    intermediate float32); the keyword arguments plant the wrong variants."""
    i = f32(inputs)
    x, codes, dirl, labels, tgt = i["cls_logits"], i["box_codes"], i["dir_logits"], i["labels"], i["box_targets"]
    anchors = i["anchors"].reshape(-1, 7)
    n_b, n_a, n_k = x.shape
    alpha = F32(params["alpha"] if focal_alpha is None else focal_alpha)
    z = labels[..., None] == np.arange(1, n_k + 1)[None, None, :]
    cared = (labels >= 0)[..., None]
    fl, dfl = h3.focal(x, z, alpha, F32(params["gamma"]))
    pos = labels > 0
    num_pos = pos.sum(axis=1).astype(F32)
    norm = params["normaliser"] if normaliser is None else normaliser
    total = F32(num_pos.sum())
    if norm == "positives":
        n_cls = n_reg = max(total, F32(1))
    else:
        clamp = F32(norm["upstream"]["clamp"])
        p_mean = total / F32(n_b)
        n_cls, n_reg = (p_mean + clamp) * F32(n_b), max(p_mean, clamp) * F32(n_b)
    bi, ai = np.nonzero(pos)
    cw = np.asarray(params["code_weights"], dtype=F32)
    d = codes[bi, ai] - tgt[bi, ai]
    d[:, 6] = np.sin(codes[bi, ai, 6] - tgt[bi, ai, 6])
    d = d * cw
    jac6 = np.cos(codes[bi, ai, 6] - tgt[bi, ai, 6])
    reg = params["reg_loss"]
    if reg == "l1":
        rho, drho = np.abs(d), np.sign(d)
    else:
        beta = F32(reg["smooth_l1"]["beta"])
        n = np.abs(d)
        rho = np.where(n < beta, F32(0.5) * n * n / beta, n - F32(0.5) * beta)
        drho = np.where(n < beta, d / beta, np.sign(d))
    coder = params["coder"]
    pred_boxes, pred_jac = h3.decode(coder, codes[bi, ai], anchors[ai], dtype=F32)
    tgt_boxes, _ = h3.decode(coder, tgt[bi, ai], anchors[ai], dtype=F32)
    floor = params["iou"]["union_floor"]
    ious = np.zeros(len(bi), dtype=F32)
    d_iou_box = np.zeros((len(bi), 7), dtype=F32)
    for k, (pb, tb) in enumerate(zip(pred_boxes, tgt_boxes)):
        ious[k], d_iou_box[k] = iou3d_and_grad32(pb, tb, floor, union_term)
    d_iou_codes = np.einsum("nij,ni->nj", pred_jac, d_iou_box).astype(F32)
    off = F32(params["dir_offset"] if dir_offset is None else dir_offset)
    two_pi, pi = F32(2 * math.pi), F32(math.pi)
    vv = h3.limit_period(tgt_boxes[:, 6] - off, F32(0), two_pi)
    dbin = np.clip(np.floor(vv / pi), 0, 1).astype(int)
    logits = dirl[bi, ai]
    from scipy.special import log_softmax, softmax

    ce = -log_softmax(logits, axis=1)[np.arange(len(bi)), dbin]
    dce = softmax(logits, axis=1)
    dce[np.arange(len(bi)), dbin] -= F32(1)
    l_cls = np.sum(fl * cared, dtype=F32) / n_cls
    l_l1 = np.sum(rho, dtype=F32) / n_reg
    l_iou = np.sum(F32(1) - ious, dtype=F32) / n_reg
    l_dir = np.sum(ce, dtype=F32) / n_reg
    w = {k: F32(v) for k, v in params["weights"].items()}
    l_det = w["cls"] * l_cls + w["reg_l1"] * l_l1 + w["reg_iou"] * l_iou + w["dir"] * l_dir
    dir_targets = -np.ones((n_b, n_a), dtype=F32)
    dir_targets[bi, ai] = dbin
    outputs = {
        "l_cls": l_cls, "l_reg_l1": l_l1, "l_reg_iou": l_iou, "l_dir": l_dir, "l_det": l_det,
        "num_pos": num_pos, "dir_targets": dir_targets,
    }
    outputs = {k: np.asarray(v, dtype=F32) for k, v in outputs.items()}
    assert all(v.dtype == F32 for v in outputs.values())
    c = f32(cot)
    c_det = c["d_l_det"]
    g_cls = (c["d_l_cls"] + w["cls"] * c_det) / n_cls
    g_l1 = (c["d_l_reg_l1"] + w["reg_l1"] * c_det) / n_reg
    g_iou = (c["d_l_reg_iou"] + w["reg_iou"] * c_det) / n_reg
    g_dir = (c["d_l_dir"] + w["dir"] * c_det) / n_reg
    d_cls = (g_cls * dfl * cared).astype(F32)
    d_box = np.zeros_like(codes)
    dd = drho * cw
    dd[:, 6] *= jac6
    d_box[bi, ai] = g_l1 * dd - g_iou * d_iou_codes
    d_dir = np.zeros_like(dirl)
    d_dir[bi, ai] = g_dir * dce
    grads = {"d_cls_logits": d_cls, "d_box_codes": d_box, "d_dir_logits": d_dir}
    assert all(v.dtype == F32 for v in grads.values()), {k: v.dtype for k, v in grads.items()}
    return outputs, grads


def det_loss_variant(name):
    def run(fixture):
        results = []
        for group, case in fixture.cases():
            p = group.params
            kw = {}
            if name == "cls_normaliser_without_clamp":
                # upstream's (P + 10) B read as max(P, 1) B: the paper's average over positives
                kw["normaliser"] = "positives" if p["normaliser"] != "positives" else {"upstream": {"clamp": 10.0}}
            elif name == "dir_offset_zero":
                kw["dir_offset"] = 0.0
            elif name == "iou_gradient_without_union":
                kw["union_term"] = False
            elif name == "alpha_swapped":
                kw["focal_alpha"] = 1.0 - p["alpha"]
            else:
                assert name == "correct", name
            out, grads = det_loss32(p, case.inputs, case.cotangents, **kw)
            results.append({"id": case.id, "outputs": out, "gradients": grads})
        return results

    return run


# ---------------------------------------------------------------- target-assign


def rotated_bev_iou32(anchors, gts):
    """The rotated BEV IoU (spec/detection_head.md) in float32: each box's corners in the
    anchor's frame clipped to the anchor's rectangle (the clipping of det-loss above)."""
    out = np.zeros((len(anchors), len(gts)), dtype=F32)
    for i, a in enumerate(np.asarray(anchors, dtype=F32)):
        ca, sa = np.cos(a[6]), np.sin(a[6])
        for j, g in enumerate(np.asarray(gts, dtype=F32)):
            cg, sg = np.cos(g[6]), np.sin(g[6])
            corners = []
            for u, v in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                lu, lv = F32(u) * g[3] / F32(2), F32(v) * g[4] / F32(2)
                wx = (g[0] - a[0]) + (lu * cg - lv * sg)
                wy = (g[1] - a[1]) + (lu * sg + lv * cg)
                corners.append(np.array([wx * ca + wy * sa, -wx * sa + wy * ca], dtype=F32))
            poly = _clip_to_rectangle(corners, a[3] / F32(2), a[4] / F32(2))
            area = F32(0)
            for k in range(1, len(poly) - 1):
                e1, e2 = poly[k] - poly[0], poly[k + 1] - poly[0]
                area += (e1[0] * e2[1] - e1[1] * e2[0]) / F32(2)
            area = abs(area)
            if area > 0:
                out[i, j] = min(area / (a[3] * a[4] + g[3] * g[4] - area), F32(1))
    return out


def target_assign_variant(name):
    def run(fixture):
        results = []
        for group, case in fixture.cases():
            p = copy.deepcopy(group.params)
            if name == "no_forced_matches":
                # The forced rule dropped (a box whose best IoU is below the threshold gets
                # no anchor): head3d_numpy's `np.any(..., axis=1)` of the forced set seen
                # through a proxy of NumPy that answers "none".
                proxy = type("np_proxy", (), {})()
                for attr in dir(np):
                    if not attr.startswith("__"):
                        setattr(proxy, attr, getattr(np, attr))
                proxy.any = lambda a, axis=None: np.zeros(a.shape[0], dtype=bool) if axis == 1 else np.any(a, axis=axis)
                h3.np = proxy
            elif name == "other_matching":
                p["matching"] = {"nearest_bev": "rotated_bev", "rotated_bev": "nearest_bev"}[p["matching"]]
            elif name == "targets_other_frame":
                p["coder"]["frame"] = {"camera": "lidar", "lidar": "camera"}[p["coder"]["frame"]]
            else:
                assert name == "correct", name
            i = f32(case.inputs)
            try:
                out = h3.assign(p, i["anchors"], i["gt_boxes"], i["gt_classes"], dtype=F32, rotated_iou=rotated_bev_iou32)
            finally:
                h3.np = np
            assert all(v.dtype == F32 for v in out.values()), {k: v.dtype for k, v in out.items()}
            results.append({"id": case.id, "outputs": out, "gradients": {}})
        return results

    return run


# ---------------------------------------------------------------- the rows

VARIANTS = [
    ("anchors", "correct", "the anchor formulas of spec/detection_head.md in NumPy float32 (this file)"),
    ("anchors", "other_positions", "cell centres and corner-aligned positions swapped (the other profile's convention)"),
    ("anchors", "swapped_grid_axes", "grid read as [n_x, n_y]: x spread over n_y cells, y over n_x"),
    ("anchors", "bottom_as_centre", "z = z_bottom (the + dz/2 to the centre left out)"),
    ("anchors", "rotation_1_57_vs_half_pi", "upstream's literal 1.57 where the paper has pi/2, and vice versa"),
    ("target_assign", "correct", "python/head3d_numpy.py assign in float32, a float32 clipping for the rotated BEV IoU (this file)"),
    ("target_assign", "no_forced_matches", "the forced matches (each box's best anchors) left out"),
    ("target_assign", "other_matching", "the other profile's BEV IoU (rotated vs nearest axis-aligned)"),
    ("target_assign", "targets_other_frame", "targets encoded in the other coder frame (camera vs LiDAR residuals)"),
    ("det_loss", "correct", "python/head3d_numpy.py focal and decoder in float32, a float32 clipping IoU and its boundary-integral gradient (this file)"),
    ("det_loss", "cls_normaliser_without_clamp", "the other profile's normalisers (average over positives vs upstream's (P + 10) B, max(P, 10) B)"),
    ("det_loss", "dir_offset_zero", "direction bins split at 0 instead of the offset"),
    ("det_loss", "alpha_swapped", "focal alpha on the negatives and 1 - alpha on the positives"),
    ("det_loss", "iou_gradient_without_union", "IoU gradient dI/U, the union's dependence on the prediction left out"),
    ("total_loss", "correct", "Eq. 5 of spec/total_loss.md in NumPy float32, pairwise np.sum (this file)"),
    ("total_loss", "swapped_l1_dir_weights", "lambda_reg^L1 and lambda_dir swapped (0.2 and 0.5)"),
    ("total_loss", "rpn_without_imitation", "loss_rpn / rpn_loss logged without the imitation pairs"),
]

RUNNERS = {
    "anchors": anchors_variant,
    "total_loss": total_loss_variant,
    "det_loss": det_loss_variant,
    "target_assign": target_assign_variant,
}
