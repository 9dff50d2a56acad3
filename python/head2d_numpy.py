"""An independent, vectorised NumPy implementation of `assign-2d` and `loss-2d`.

Written from the spec page spec/head2d.md (not from the Rust code): the ATSS
assignment around the projected 3D centres, and the 2D head's loss (focal,
centerness-weighted GIoU, centerness binary cross-entropy) with its exact gradient.
It uses NumPy's own reductions (`np.mean`, `np.std(ddof=...)`, `np.argsort(kind="stable")`,
`np.argmax`) and SciPy's `expit`; python/tests/test_head2d.py runs it as a candidate
through `liga-ref verify`.
"""

from __future__ import annotations

import warnings
from typing import Any, Dict, Tuple

import numpy as np
from scipy.special import expit


def _centres(boxes: np.ndarray) -> np.ndarray:
    return np.stack([(boxes[:, 0] + boxes[:, 2]) / 2.0, (boxes[:, 1] + boxes[:, 3]) / 2.0], axis=1)


def iou_matrix(a: np.ndarray, g: np.ndarray, union_floor: float) -> np.ndarray:
    """(A, M) IoU with widths x2 - x1 and the union floored."""
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_g = (g[:, 2] - g[:, 0]) * (g[:, 3] - g[:, 1])
    w = np.clip(np.minimum(a[:, None, 2], g[None, :, 2]) - np.maximum(a[:, None, 0], g[None, :, 0]), 0.0, None)
    h = np.clip(np.minimum(a[:, None, 3], g[None, :, 3]) - np.maximum(a[:, None, 1], g[None, :, 1]), 0.0, None)
    overlap = w * h
    union = np.maximum(area_a[:, None] + area_g[None, :] - overlap, union_floor)
    return overlap / union


def assign_2d(params: Dict[str, Any], anchors, num_level, gt_boxes, gt_centers, gt_labels) -> Dict[str, np.ndarray]:
    """labels (A), assigned_gt (A), iou_threshold (M) as spec/head2d.md states them."""
    n_anchors = anchors.shape[0]
    m = gt_boxes.shape[0]
    k_cls = params["num_classes"]
    labels = np.full(n_anchors, float(k_cls))
    assigned = np.full(n_anchors, -1.0)
    if m == 0:
        return {"labels": labels, "assigned_gt": assigned, "iou_threshold": np.zeros(0)}
    centres = _centres(anchors)
    dist = np.sqrt(((centres[:, None, :] - gt_centers[None, :, :]) ** 2).sum(-1))  # (A, M)
    ious = iou_matrix(anchors, gt_boxes, params["union_floor"])
    # Candidates: per level, the k smallest distances; a stable sort keeps the lower
    # anchor index first on equal distances.
    cand = []
    start = 0
    for n in num_level.astype(int):
        k = min(params["topk"], n)
        order = np.argsort(dist[start : start + n], axis=0, kind="stable")[:k]
        cand.append(order + start)
        start += n
    cand = np.concatenate(cand, axis=0)  # (C, M)
    cols = np.arange(m)[None, :]
    cand_iou = ious[cand, cols]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.mean(cand_iou, axis=0)
        std = np.std(cand_iou, axis=0, ddof=params["std_ddof"])
    all_equal = np.all(cand_iou == cand_iou[0:1], axis=0)
    mean = np.where(all_equal, cand_iou[0], mean)
    std = np.where(all_equal & (cand_iou.shape[0] > params["std_ddof"]), 0.0, std)
    thr = mean + std
    c = centres[cand]  # (C, M, 2)
    depth = np.minimum.reduce(
        [
            c[..., 0] - gt_boxes[None, :, 0],
            c[..., 1] - gt_boxes[None, :, 1],
            gt_boxes[None, :, 2] - c[..., 0],
            gt_boxes[None, :, 3] - c[..., 1],
        ]
    )
    with np.errstate(invalid="ignore"):
        is_pos = (cand_iou >= thr[None, :]) & (depth > params["inside_margin"])
    claimed = np.full((n_anchors, m), -np.inf)
    rows, gts = cand[is_pos], np.broadcast_to(cols, cand.shape)[is_pos]
    claimed[rows, gts] = ious[rows, gts]
    best = np.argmax(claimed, axis=1)  # first maximum: the lowest ground-truth index
    has = np.max(claimed, axis=1) > -np.inf
    assigned[has] = best[has]
    labels[has] = gt_labels[best[has]]
    return {"labels": labels, "assigned_gt": assigned, "iou_threshold": thr}


def _softplus(x):
    return np.logaddexp(0.0, x)


def _target_boxes(params, anchors, gt):
    """T_a: the ground truth, with a side outside [r, 1/r] x the anchor side set to the bound."""
    t = gt.copy()
    r = params["wh_ratio_clip"]
    if r is None:
        return t
    bound = abs(np.log(r))
    for lo, hi in ((0, 2), (1, 3)):
        side = gt[:, hi] - gt[:, lo]
        aside = anchors[:, hi] - anchors[:, lo]
        with np.errstate(divide="ignore"):
            lw = np.log(side / aside)
        s = np.where(lw < -bound, aside * np.exp(-bound), np.where(lw > bound, aside * np.exp(bound), side))
        moved = (lw < -bound) | (lw > bound)
        c = (gt[:, lo] + gt[:, hi]) * 0.5
        t[:, lo] = np.where(moved, c - s * 0.5, gt[:, lo])
        t[:, hi] = np.where(moved, c + s * 0.5, gt[:, hi])
    return t


def _giou(b, t, eps):
    """GIoU (P,) and dGIoU/dB (P, 4) with the target-side tie rule."""
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    area_t = (t[:, 2] - t[:, 0]) * (t[:, 3] - t[:, 1])
    lt_b = b[:, :2] > t[:, :2]
    lt = np.where(lt_b, b[:, :2], t[:, :2])
    rb_b = b[:, 2:] < t[:, 2:]
    rb = np.where(rb_b, b[:, 2:], t[:, 2:])
    iwh_raw = rb - lt
    iwh = np.maximum(iwh_raw, 0.0)
    overlap = iwh[:, 0] * iwh[:, 1]
    u_raw = area_b + area_t - overlap
    u_pass = u_raw >= eps
    u = np.where(u_pass, u_raw, eps)
    el_b = b[:, :2] < t[:, :2]
    el = np.where(el_b, b[:, :2], t[:, :2])
    er_b = b[:, 2:] > t[:, 2:]
    er = np.where(er_b, b[:, 2:], t[:, 2:])
    ewh_raw = er - el
    ewh = np.maximum(ewh_raw, 0.0)
    e_raw = ewh[:, 0] * ewh[:, 1]
    e_pass = e_raw >= eps
    e = np.where(e_pass, e_raw, eps)
    g = overlap / u - (e - u) / e
    d = np.zeros_like(b)
    g_e = np.where(e_pass, -u / e**2, 0.0)
    g_u = -overlap / u**2 + 1.0 / e
    g_ewh = g_e[:, None] * ewh[:, ::-1] * (ewh_raw >= 0)
    d[:, 2:] += g_ewh * er_b
    d[:, :2] -= g_ewh * el_b
    g_u = np.where(u_pass, g_u, 0.0)
    wh_b = b[:, 2:] - b[:, :2]
    d[:, 2:] += g_u[:, None] * wh_b[:, ::-1]
    d[:, :2] -= g_u[:, None] * wh_b[:, ::-1]
    g_o = 1.0 / u - g_u
    g_iwh = g_o[:, None] * iwh[:, ::-1] * (iwh_raw >= 0)
    d[:, 2:] += g_iwh * rb_b
    d[:, :2] -= g_iwh * lt_b
    return g, d


def loss_2d(params: Dict[str, Any], x: Dict[str, np.ndarray], cot: Dict[str, np.ndarray]) -> Tuple[Dict[str, np.ndarray], Dict[str, np.ndarray]]:
    """(outputs, gradients) of loss-2d for one case."""
    k = params["num_classes"]
    alpha, gamma = params["alpha"], params["gamma"]
    logits, deltas, ctr = x["cls_logits"], x["box_deltas"], x["centerness_logits"]
    anchors, gt = x["anchors"], x["gt_boxes_2d"]
    labels = x["labels"].astype(int)
    assigned = x["assigned_gt"].astype(int)
    n = anchors.shape[0]
    pos = np.nonzero(assigned >= 0)[0]
    n_pos = max(len(pos), 1)
    z = labels[:, None] == np.arange(k)[None, :]
    p, q = expit(logits), expit(-logits)
    fl = np.where(z, alpha * q**gamma * _softplus(-logits), (1 - alpha) * p**gamma * _softplus(logits))
    dfl = np.where(
        z,
        -alpha * q**gamma * (gamma * p * _softplus(-logits) + q),
        (1 - alpha) * p**gamma * (gamma * q * _softplus(logits) + p),
    )
    loss_cls = params["cls_weight"] * (fl.sum() / n_pos)
    s = np.array(params["target_stds"])
    pa, cls = anchors[pos], labels[pos]
    t = _target_boxes(params, pa, gt[assigned[pos]])
    ac = _centres(pa)
    l, tp, r, bt = ac[:, 0] - t[:, 0], ac[:, 1] - t[:, 1], t[:, 2] - ac[:, 0], t[:, 3] - ac[:, 1]
    c = np.sqrt((np.minimum(l, r) / np.maximum(l, r)) * (np.minimum(tp, bt) / np.maximum(tp, bt)))
    d = deltas[pos, :, cls] * s[None, :]  # (P, 4)
    pass_wh = np.ones((len(pos), 2), dtype=bool)
    dwh = d[:, 2:]
    if params["wh_ratio_clip"] is not None:
        bound = abs(np.log(params["wh_ratio_clip"]))
        pass_wh = (dwh >= -bound) & (dwh <= bound)
        dwh = np.clip(dwh, -bound, bound)
    pwh = pa[:, 2:] - pa[:, :2]
    pc = (pa[:, :2] + pa[:, 2:]) * 0.5
    gwh = pwh * np.exp(dwh)
    gc = pc + pwh * d[:, :2]
    b = np.concatenate([gc - gwh * 0.5, gc + gwh * 0.5], axis=1)
    g, dg = _giou(b, t, params["giou_eps"])
    c_sum = c.sum()
    s_used = 1.0 if c_sum < params["centerness_sum_floor"] else c_sum
    loss_bbox = (params["bbox_weight"] * (c * (1.0 - g)).sum()) / s_used
    zc = ctr[pos]
    bce = _softplus(zc) - zc * c
    loss_ctr = params["centerness_weight"] * (bce.sum() / n_pos)
    out = {
        "loss_cls": np.array(loss_cls),
        "loss_bbox": np.array(loss_bbox),
        "loss_centerness": np.array(loss_ctr),
        "loss_2d": np.array(loss_cls + loss_bbox + loss_ctr),
        "num_pos": np.array(float(n_pos)),
        "centerness_sum": np.array(s_used),
    }
    full = lambda v, shape: np.zeros(shape)  # noqa: E731
    ct, tb, pb, gi = full(0, n), full(0, (n, 4)), full(0, (n, 4)), full(0, n)
    ct[pos], tb[pos], pb[pos], gi[pos] = c, t, b, g
    out.update({"centerness_targets": ct, "target_boxes": tb, "pred_boxes": pb, "giou": gi})
    g2d = float(cot["d_loss_2d"])
    g_cls = (float(cot["d_loss_cls"]) + g2d) * params["cls_weight"] / n_pos
    g_box = (float(cot["d_loss_bbox"]) + g2d) * params["bbox_weight"] / s_used
    g_ctr = (float(cot["d_loss_centerness"]) + g2d) * params["centerness_weight"] / n_pos
    d_cls = g_cls * dfl
    d_ctr = np.zeros(n)
    d_ctr[pos] = g_ctr * (expit(zc) - c)
    gb = (-g_box * c)[:, None] * dg  # dL/dB (P, 4)
    g_c = gb[:, :2] + gb[:, 2:]
    g_wh = 0.5 * (gb[:, 2:] - gb[:, :2])
    d_del = np.zeros_like(deltas)
    d_del[pos, 0, cls] = g_c[:, 0] * pwh[:, 0] * s[0]
    d_del[pos, 1, cls] = g_c[:, 1] * pwh[:, 1] * s[1]
    d_del[pos, 2, cls] = np.where(pass_wh[:, 0], g_wh[:, 0] * gwh[:, 0] * s[2], 0.0)
    d_del[pos, 3, cls] = np.where(pass_wh[:, 1], g_wh[:, 1] * gwh[:, 1] * s[3], 0.0)
    grads = {"d_cls_logits": d_cls, "d_box_deltas": d_del, "d_centerness_logits": d_ctr}
    return out, grads
