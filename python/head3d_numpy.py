"""The 3D head's target assignment and L_det, written from spec/detection_head.md with
NumPy, SciPy and Shapely (GEOS), independently of the Rust modules in src/head3d/.

* `assign` — target-assign: nearest axis-aligned BEV IoU (upstream) as a broadcast
  (A, G) matrix, or the rotated BEV IoU (paper) from Shapely polygon intersections;
  `np.argmax` gives the first-index argmax the spec requires.
* `det_loss` — det-loss: the focal terms from `scipy.special.expit` / `log_expit`, the
  regression terms, the IoU term with Shapely, the direction term with
  `scipy.special.log_softmax` / `softmax`, and every gradient. The IoU term's gradient is
  the boundary integral of the overlap polygon (Reynolds transport: dA/dθ is the sum over
  the polygon's edges lying on the prediction's boundary of length × normal velocity at
  the edge's midpoint, exact because the velocity is affine along an edge), not a
  translation of the Rust clipping code.

Boxes are [x, y, z, dx, dy, dz, heading] (LiDAR frame, centred). Box codes follow the
coder's frame (spec/box_coder.md): "lidar" [x, y, z, dx, dy, dz, r], "camera"
[x, y, z, w, l, h, θ] of the bottom-centred camera box.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import expit, log_expit, log_softmax, softmax
from shapely.geometry import Polygon

HALF_PI = math.pi / 2


def limit_period(v, offset, period):
    return v - np.floor(v / period + offset) * period


# ---------------------------------------------------------------- box coder (Eq. S1)

def _camera_form(b):
    """(N, 7) canonical -> (N, 7) camera form [x_c, y_c, z_c, w, l, h, θ]."""
    x, y, z, dx, dy, dz, h = b.T
    return np.stack([-y, -(z - dz / 2), x, dy, dx, dz, -h - HALF_PI], axis=1)


def _from_camera_form(c):
    xc, yc, zc, w, l, h, th = c.T
    return np.stack([zc, -xc, -yc + h / 2, l, w, h, -(th + HALF_PI)], axis=1)


def encode(coder, boxes, anchors, dtype=float):
    g, a = np.array(boxes, dtype=dtype), np.array(anchors, dtype=dtype)
    if coder["frame"] == "camera":
        g, a = _camera_form(g), _camera_form(a)
        bev, vert, diag = (0, 2), 1, (4, 3)
    else:
        bev, vert, diag = (0, 1), 2, (3, 4)
    g[:, 3:6] = np.maximum(g[:, 3:6], coder["size_floor"])
    a[:, 3:6] = np.maximum(a[:, 3:6], coder["size_floor"])
    d_a = np.sqrt(a[:, diag[0]] ** 2 + a[:, diag[1]] ** 2)
    t = np.zeros_like(g)
    for k in bev:
        t[:, k] = (g[:, k] - a[:, k]) / d_a
    t[:, vert] = (g[:, vert] - a[:, vert]) / a[:, 5]
    t[:, 3:6] = np.log(g[:, 3:6] / a[:, 3:6])
    r = g[:, 6] - a[:, 6]
    t[:, 6] = limit_period(r, 0.5, 2 * math.pi) if coder["wrap_angle"] else r
    return t


def decode(coder, codes, anchors, dtype=float):
    """Decoded canonical boxes (N, 7) and the Jacobian ∂box/∂code (N, 7, 7), computed in
    `dtype` (float64 by default; python/tests/f32_head3d.py runs it in float32)."""
    t, a = np.asarray(codes, dtype=dtype), np.asarray(anchors, dtype=dtype)
    n = len(t)
    jac = np.zeros((n, 7, 7), dtype=dtype)
    if coder["frame"] == "camera":
        ac = _camera_form(a)
        d_a = np.sqrt(ac[:, 4] ** 2 + ac[:, 3] ** 2)
        c = np.empty_like(t)
        c[:, 0] = t[:, 0] * d_a + ac[:, 0]
        c[:, 1] = t[:, 1] * ac[:, 5] + ac[:, 1]
        c[:, 2] = t[:, 2] * d_a + ac[:, 2]
        c[:, 3:6] = np.exp(t[:, 3:6]) * ac[:, 3:6]
        c[:, 6] = t[:, 6] + ac[:, 6]
        box = _from_camera_form(c)
        # x = z_c, y = −x_c, z = −y_c + h/2, dx = l, dy = w, dz = h, heading = −(θ + π/2)
        jac[:, 0, 2] = d_a
        jac[:, 1, 0] = -d_a
        jac[:, 2, 1] = -ac[:, 5]
        jac[:, 2, 5] = c[:, 5] / 2
        jac[:, 3, 4] = c[:, 4]
        jac[:, 4, 3] = c[:, 3]
        jac[:, 5, 5] = c[:, 5]
        jac[:, 6, 6] = -1.0
        return box, jac
    d_a = np.sqrt(a[:, 3] ** 2 + a[:, 4] ** 2)
    box = np.empty_like(t)
    box[:, 0] = t[:, 0] * d_a + a[:, 0]
    box[:, 1] = t[:, 1] * d_a + a[:, 1]
    box[:, 2] = t[:, 2] * a[:, 5] + a[:, 2]
    box[:, 3:6] = np.exp(t[:, 3:6]) * a[:, 3:6]
    box[:, 6] = t[:, 6] + a[:, 6]
    jac[:, 0, 0] = d_a
    jac[:, 1, 1] = d_a
    jac[:, 2, 2] = a[:, 5]
    for k in range(3, 6):
        jac[:, k, k] = box[:, k]
    jac[:, 6, 6] = 1.0
    return box, jac


# ---------------------------------------------------------------- BEV geometry

def corners(b, origin=(0.0, 0.0)):
    x, y, _, dx, dy, _, h = b
    c, s = math.cos(h), math.sin(h)
    cx, cy = x - origin[0], y - origin[1]
    local = [(-dx / 2, -dy / 2), (dx / 2, -dy / 2), (dx / 2, dy / 2), (-dx / 2, dy / 2)]
    return [(cx + (u * c - v * s), cy + (u * s + v * c)) for u, v in local]


def nearest_rects(boxes, dtype=float):
    """(N, 4) [x1, y1, x2, y2]: dims swapped when |limit_period(h, 0.5, π)| >= π/4."""
    b = np.asarray(boxes, dtype=dtype)
    keep = np.abs(limit_period(b[:, 6], 0.5, math.pi)) < math.pi / 4
    d0 = np.where(keep, b[:, 3], b[:, 4])
    d1 = np.where(keep, b[:, 4], b[:, 3])
    return np.stack([b[:, 0] - d0 / 2, b[:, 1] - d1 / 2, b[:, 0] + d0 / 2, b[:, 1] + d1 / 2], axis=1)


def nearest_bev_iou(anchors, gts, dtype=float):
    ra, rg = nearest_rects(anchors, dtype)[:, None, :], nearest_rects(gts, dtype)[None, :, :]
    xl = np.maximum(np.minimum(ra[..., 2], rg[..., 2]) - np.maximum(ra[..., 0], rg[..., 0]), 0.0)
    yl = np.maximum(np.minimum(ra[..., 3], rg[..., 3]) - np.maximum(ra[..., 1], rg[..., 1]), 0.0)
    inter = xl * yl
    area_a = (ra[..., 2] - ra[..., 0]) * (ra[..., 3] - ra[..., 1])
    area_g = (rg[..., 2] - rg[..., 0]) * (rg[..., 3] - rg[..., 1])
    return inter / np.maximum(area_a + area_g - inter, 1e-6)


def rotated_bev_iou(anchors, gts):
    out = np.zeros((len(anchors), len(gts)))
    for i, a in enumerate(anchors):
        origin = (a[0], a[1])
        pa = Polygon(corners(a, origin))
        for j, g in enumerate(gts):
            area = pa.intersection(Polygon(corners(g, origin))).area
            if area > 0:
                out[i, j] = min(area / (a[3] * a[4] + g[3] * g[4] - area), 1.0)
    return out


# ---------------------------------------------------------------- target-assign

def assign(params, anchors5, gt_boxes, gt_classes, argmax=np.argmax, dtype=float, rotated_iou=None):
    """labels, gt_index, box_targets, max_iou, forced for anchors (n_y, n_x, C, R, 7).

    `argmax` picks the best box per anchor (the spec: the first maximum, `np.argmax`);
    the tests swap it to show that another tie rule is caught. `dtype` and `rotated_iou`
    (a replacement for the Shapely IoU) let python/tests/f32_head3d.py run it in float32.
    """
    rotated_iou = rotated_iou or rotated_bev_iou
    n_y, n_x, n_c, n_r, _ = anchors5.shape
    anchors = anchors5.reshape(-1, 7)
    cls_of = np.broadcast_to(np.arange(n_c)[None, None, :, None], (n_y, n_x, n_c, n_r)).reshape(-1)
    n_b, n_a = gt_boxes.shape[0], len(anchors)
    labels = np.zeros((n_b, n_a), dtype=dtype)
    gt_index = -np.ones((n_b, n_a), dtype=dtype)
    targets = np.zeros((n_b, n_a, 7), dtype=dtype)
    max_iou = np.zeros((n_b, n_a), dtype=dtype)
    forced = np.zeros((n_b, n_a), dtype=dtype)
    for b in range(n_b):
        for c in range(n_c):
            rows = np.flatnonzero(gt_classes[b] == c + 1)
            if len(rows) == 0:
                continue
            sel = np.flatnonzero(cls_of == c)
            if params["matching"] == "nearest_bev":
                iou = nearest_bev_iou(anchors[sel], gt_boxes[b, rows], dtype)
            else:
                iou = rotated_iou(anchors[sel], gt_boxes[b, rows])
            arg = argmax(iou, axis=1)
            best = iou[np.arange(len(sel)), arg]
            g = iou.max(axis=0)
            force = np.any((iou == g[None, :]) & (g[None, :] > 0), axis=1)
            lab = np.where(best >= params["matched"][c], c + 1.0, -1.0)
            lab = np.where(best < params["unmatched"][c], 0.0, lab)
            lab = np.where(force, c + 1.0, lab)
            labels[b, sel] = lab
            max_iou[b, sel] = best
            forced[b, sel] = force
            pos = lab > 0
            gt_index[b, sel[pos]] = rows[arg[pos]]
            if pos.any():
                targets[b, sel[pos]] = encode(params["coder"], gt_boxes[b, rows[arg[pos]]], anchors[sel[pos]], dtype)
    return {"labels": labels, "gt_index": gt_index, "box_targets": targets, "max_iou": max_iou, "forced": forced}


# ---------------------------------------------------------------- IoU_3d with gradient

def _local(b, p):
    c, s = math.cos(b[6]), math.sin(b[6])
    d = (p[0] - b[0], p[1] - b[1])
    return d[0] * c + d[1] * s, -d[0] * s + d[1] * c


def iou3d_and_grad(a, b, union_floor):
    """IoU_3d(a, b) and ∂IoU/∂a (7) for a generic (differentiable) pair."""
    origin = (a[0], a[1])
    ar = np.array(a, dtype=float)
    ar[0] -= origin[0]
    ar[1] -= origin[1]
    pa, pb = Polygon(corners(a, origin)), Polygon(corners(b, origin))
    inter = pa.intersection(pb)
    area = inter.area
    top = min(a[2] + a[5] / 2, b[2] + b[5] / 2)
    bottom = max(a[2] - a[5] / 2, b[2] - b[5] / 2)
    h = max(top - bottom, 0.0)
    va, vb = a[3] * a[4] * a[5], b[3] * b[4] * b[5]
    i3 = area * h
    union = va + vb - i3
    denom = max(union, union_floor)
    iou = i3 / denom
    grad = np.zeros(7)
    if area == 0.0 or h == 0.0:
        return iou, grad
    # dA/dθ_a: edges of the overlap polygon on a's boundary, length × (velocity · outward normal).
    d_area = np.zeros(7)
    c, s = math.cos(a[6]), math.sin(a[6])
    pts = list(inter.exterior.coords)
    for p, q in zip(pts[:-1], pts[1:]):
        m = ((p[0] + q[0]) / 2, (p[1] + q[1]) / 2)
        length = math.hypot(q[0] - p[0], q[1] - p[1])
        if length == 0.0:
            continue
        u, v = _local(ar, m)
        tol = 1e-9 * max(1.0, a[3], a[4])
        for side_u, side_v in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            on = abs(u - side_u * a[3] / 2) < tol if side_u else abs(v - side_v * a[4] / 2) < tol
            if not on:
                continue
            nl = (side_u, side_v)
            n = (nl[0] * c - nl[1] * s, nl[0] * s + nl[1] * c)
            vel = {
                0: (1.0, 0.0),
                1: (0.0, 1.0),
                3: ((u / a[3]) * c, (u / a[3]) * s),
                4: (-(v / a[4]) * s, (v / a[4]) * c),
                6: (-u * s - v * c, u * c - v * s),
            }
            for k, w in vel.items():
                d_area[k] += length * (w[0] * n[0] + w[1] * n[1])
    d_h = np.zeros(7)
    ta, tb, ba, bb = a[2] + a[5] / 2, b[2] + b[5] / 2, a[2] - a[5] / 2, b[2] - b[5] / 2
    d_h[2] = float(ta < tb) - float(ba > bb)
    d_h[5] = 0.5 * float(ta < tb) + 0.5 * float(ba > bb)
    d_i = d_area * h + area * d_h
    d_va = np.array([0, 0, 0, a[4] * a[5], a[3] * a[5], a[3] * a[4], 0])
    if union < union_floor:
        return iou, d_i / union_floor
    return iou, (d_i * denom - i3 * (d_va - d_i)) / denom**2


# ---------------------------------------------------------------- det-loss

def focal(x, z, alpha, gamma):
    """FL(x, z) and ∂FL/∂x with p = expit(x), log p = log_expit(x)."""
    p, q = expit(x), expit(-x)
    lp, lq = log_expit(x), log_expit(-x)
    loss = np.where(z, alpha * q**gamma * -lp, (1 - alpha) * p**gamma * -lq)
    grad = np.where(z, -alpha * q**gamma * (gamma * p * -lp + q), (1 - alpha) * p**gamma * (gamma * q * -lq + p))
    return loss, grad


def det_loss(params, inputs, cot):
    x, codes, dirl = inputs["cls_logits"], inputs["box_codes"], inputs["dir_logits"]
    labels, tgt = inputs["labels"], inputs["box_targets"]
    anchors = inputs["anchors"].reshape(-1, 7)
    n_b, n_a, n_k = x.shape
    z = labels[..., None] == np.arange(1, n_k + 1)[None, None, :]
    cared = (labels >= 0)[..., None]
    fl, dfl = focal(x, z, params["alpha"], params["gamma"])
    pos = labels > 0
    num_pos = pos.sum(axis=1).astype(float)
    norm = params["normaliser"]
    if norm == "positives":
        n_cls = n_reg = max(num_pos.sum(), 1.0)
    else:
        clamp = norm["upstream"]["clamp"]
        p_mean = num_pos.sum() / n_b
        n_cls, n_reg = (p_mean + clamp) * n_b, max(p_mean, clamp) * n_b
    bi, ai = np.nonzero(pos)
    cw = np.array(params["code_weights"])
    d = codes[bi, ai] - tgt[bi, ai]
    d[:, 6] = np.sin(codes[bi, ai, 6] - tgt[bi, ai, 6])
    d = d * cw
    jac6 = np.cos(codes[bi, ai, 6] - tgt[bi, ai, 6])
    reg = params["reg_loss"]
    if reg == "l1":
        rho, drho = np.abs(d), np.sign(d)
    else:
        beta = reg["smooth_l1"]["beta"]
        n = np.abs(d)
        rho = np.where(n < beta, 0.5 * n**2 / beta, n - 0.5 * beta)
        drho = np.where(n < beta, d / beta, np.sign(d))
    coder = params["coder"]
    pred_boxes, pred_jac = decode(coder, codes[bi, ai], anchors[ai])
    tgt_boxes, _ = decode(coder, tgt[bi, ai], anchors[ai])
    floor = params["iou"]["union_floor"]
    ious, d_iou_box = [], []
    for pb, tb in zip(pred_boxes, tgt_boxes):
        v, g = iou3d_and_grad(pb, tb, floor)
        ious.append(v)
        d_iou_box.append(g)
    ious = np.array(ious)
    d_iou_codes = np.einsum("nij,ni->nj", pred_jac, np.array(d_iou_box).reshape(-1, 7))
    vv = limit_period(tgt_boxes[:, 6] - params["dir_offset"], 0.0, 2 * math.pi)
    dbin = np.clip(np.floor(vv / math.pi), 0, 1).astype(int)
    logits = dirl[bi, ai]
    ce = -log_softmax(logits, axis=1)[np.arange(len(bi)), dbin]
    dce = softmax(logits, axis=1)
    dce[np.arange(len(bi)), dbin] -= 1.0
    l_cls = float((fl * cared).sum() / n_cls)
    l_l1 = float(rho.sum() / n_reg)
    l_iou = float((1.0 - ious).sum() / n_reg)
    l_dir = float(ce.sum() / n_reg)
    w = params["weights"]
    l_det = w["cls"] * l_cls + w["reg_l1"] * l_l1 + w["reg_iou"] * l_iou + w["dir"] * l_dir
    dir_targets = -np.ones((n_b, n_a))
    dir_targets[bi, ai] = dbin
    outputs = {
        "l_cls": np.array(l_cls), "l_reg_l1": np.array(l_l1), "l_reg_iou": np.array(l_iou),
        "l_dir": np.array(l_dir), "l_det": np.array(l_det), "num_pos": num_pos, "dir_targets": dir_targets,
    }
    if cot is None:
        return outputs, {}
    c_det = float(cot["d_l_det"])
    g_cls = (float(cot["d_l_cls"]) + w["cls"] * c_det) / n_cls
    g_l1 = (float(cot["d_l_reg_l1"]) + w["reg_l1"] * c_det) / n_reg
    g_iou = (float(cot["d_l_reg_iou"]) + w["reg_iou"] * c_det) / n_reg
    g_dir = (float(cot["d_l_dir"]) + w["dir"] * c_det) / n_reg
    d_cls = g_cls * dfl * cared
    d_box = np.zeros_like(codes)
    dd = drho * cw
    dd[:, 6] *= jac6
    d_box[bi, ai] = g_l1 * dd - g_iou * d_iou_codes
    d_dir = np.zeros_like(dirl)
    d_dir[bi, ai] = g_dir * dce
    return outputs, {"d_cls_logits": d_cls, "d_box_codes": d_box, "d_dir_logits": d_dir}
