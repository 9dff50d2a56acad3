"""Plain-f64 assign-2d with the upstream formulas (mmdetection's ATSSAssigner as the
authors configure it), written to prove that the golden values are promises any correct
f64 implementation meets: no shortcut for equal IoUs (the mean is a plain sum / n, the
standard deviation `torch.std`'s unbiased two-pass formula), candidates the `topk`
smallest centre distances per level (a stable sort: the lower anchor index first on equal
distances), positives `IoU >= mean + std` with the anchor centre strictly inside the box
by `inside_margin`, and an anchor claimed by several boxes going to the largest IoU (the
first box on a tie). `tie` and `ge` switch in the wrong rules the tests must catch.
"""

from __future__ import annotations

from typing import Any, Dict

import numpy as np


def iou_matrix(a: np.ndarray, g: np.ndarray, union_floor: float) -> np.ndarray:
    lt = np.maximum(a[:, None, :2], g[None, :, :2])
    rb = np.minimum(a[:, None, 2:], g[None, :, 2:])
    wh = np.clip(rb - lt, 0.0, None)
    inter = wh[..., 0] * wh[..., 1]
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_g = (g[:, 2] - g[:, 0]) * (g[:, 3] - g[:, 1])
    union = np.maximum(area_a[:, None] + area_g[None, :] - inter, union_floor)
    return inter / union


def assign_2d(params: Dict[str, Any], anchors, num_level, gt_boxes, gt_centers, gt_labels, tie="first", ge=True):
    n_a, m = anchors.shape[0], gt_boxes.shape[0]
    k_cls = params["num_classes"]
    labels = np.full(n_a, float(k_cls))
    assigned = np.full(n_a, -1.0)
    if m == 0:
        return {"labels": labels, "assigned_gt": assigned, "iou_threshold": np.zeros(0)}
    cx = (anchors[:, 0] + anchors[:, 2]) / 2
    cy = (anchors[:, 1] + anchors[:, 3]) / 2
    dist = np.sqrt((cx[:, None] - gt_centers[None, :, 0]) ** 2 + (cy[:, None] - gt_centers[None, :, 1]) ** 2)
    ious = iou_matrix(anchors, gt_boxes, params["union_floor"])
    cand, start = [], 0
    for n in num_level.astype(int):
        k = min(params["topk"], n)
        cand.append(np.argsort(dist[start : start + n], axis=0, kind="stable")[:k] + start)
        start += n
    cand = np.concatenate(cand, axis=0)
    cols = np.arange(m)[None, :]
    c_iou = ious[cand, cols]
    n = c_iou.shape[0]
    total = np.zeros(m)
    for r in range(n):  # a plain running sum, row by row
        total = total + c_iou[r]
    mean = total / n
    ss = np.zeros(m)
    for r in range(n):
        d = c_iou[r] - mean
        ss = ss + d * d
    ddof = params["std_ddof"]
    with np.errstate(invalid="ignore", divide="ignore"):
        std = np.sqrt(ss / (n - ddof)) if n > ddof else np.full(m, np.nan)
    thr = mean + std
    ccx, ccy = cx[cand], cy[cand]
    depth = np.minimum.reduce([ccx - gt_boxes[None, :, 0], ccy - gt_boxes[None, :, 1], gt_boxes[None, :, 2] - ccx, gt_boxes[None, :, 3] - ccy])
    with np.errstate(invalid="ignore"):
        passes = (c_iou >= thr[None, :]) if ge else (c_iou > thr[None, :])
        is_pos = passes & (depth > params["inside_margin"])
    claimed = np.full((n_a, m), -np.inf)
    rows, gts = cand[is_pos], np.broadcast_to(cols, cand.shape)[is_pos]
    claimed[rows, gts] = ious[rows, gts]
    if tie == "first":
        best = np.argmax(claimed, axis=1)
    else:  # the last maximum wins
        best = m - 1 - np.argmax(claimed[:, ::-1], axis=1)
    has = np.max(claimed, axis=1) > -np.inf
    assigned[has] = best[has]
    labels[has] = gt_labels[best[has]]
    return {"labels": labels, "assigned_gt": assigned, "iou_threshold": thr}
