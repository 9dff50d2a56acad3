"""An independent NumPy + Shapely implementation of the KITTI metric (AP R11/R40 for 2D,
BEV and 3D boxes, and AOS), written from spec/evaluation.md and the official protocol
description, not from the Rust code.

It differs from the oracle in structure on purpose: matches are found with `np.argmax`
over candidate masks (first maximum) instead of a sequential scan, 2D overlaps are
broadcast over whole frames, BEV overlaps come from Shapely (GEOS) polygons in the
(x, z) camera plane, and the precision interpolation is `np.maximum.accumulate` on the
reversed curve.

Two ways in:
  * `read_frames(gt_dir, det_dir)` reads KITTI label files (15 fields; detections 16);
  * `frames_from_tensors(gt, det)` reads the tensors of the `kitti-eval` op
    (rows [frame, class code, truncated, occluded, alpha, x1, y1, x2, y2, h, w, l, x, y,
    z, ry] and, for detections, the score).
`evaluate(frames, classes, metrics, sets)` returns the op's outputs as NumPy arrays.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Dict, List, Sequence

import numpy as np
from shapely.geometry import Polygon

# Class codes of the tensor interface (spec/evaluation.md, "Tensors").
CLASS_CODES = ["Car", "Pedestrian", "Cyclist", "Van", "Person_sitting", "DontCare", "Misc"]
NEIGHBOUR = {"car": "van", "pedestrian": "person_sitting", "cyclist": None}
MIN_HEIGHT = (40.0, 25.0, 25.0)
MAX_OCCLUSION = (0, 1, 2)
MAX_TRUNCATION = (0.15, 0.3, 0.5)
MIN_OVERLAP = {  # [bbox, bev, 3d]
    "strict": {"Car": (0.7, 0.7, 0.7), "Pedestrian": (0.5, 0.5, 0.5), "Cyclist": (0.5, 0.5, 0.5)},
    "loose": {"Car": (0.7, 0.5, 0.5), "Pedestrian": (0.5, 0.25, 0.25), "Cyclist": (0.5, 0.25, 0.25)},
}
METRICS = ("bbox", "bev", "3d")
SLOTS = 41

# Roles
COUNTED, IGNORED, OTHER = 0, 1, -1


class Frame:
    """Columns of one frame's objects as arrays."""

    def __init__(self, names: List[str], rows: np.ndarray, scores: np.ndarray | None = None):
        rows = np.asarray(rows, dtype=np.float64).reshape(-1, 14)
        self.names = list(names)
        self.truncated = rows[:, 0]
        self.occluded = rows[:, 1]
        self.alpha = rows[:, 2]
        self.bbox = rows[:, 3:7]
        self.hwl = rows[:, 7:10]
        self.xyz = rows[:, 10:13]
        self.ry = rows[:, 13]
        self.score = np.zeros(len(names)) if scores is None else np.asarray(scores, dtype=np.float64)

    def __len__(self) -> int:
        return len(self.names)


def parse_label_file(path: Path) -> tuple[List[str], np.ndarray, np.ndarray | None]:
    names, rows, scores = [], [], []
    for n, line in enumerate(Path(path).read_text().splitlines(), start=1):
        f = line.split()
        if len(f) not in (15, 16):
            raise ValueError(f"{path}: line {n}: {len(f)} fields")
        names.append(f[0])
        rows.append([float(v) for v in f[1:15]])
        if len(f) == 16:
            scores.append(float(f[15]))
    arr = np.array(rows, dtype=np.float64).reshape(-1, 14)
    return names, arr, (np.array(scores) if scores else None)


def read_frames(gt_dir: Path, det_dir: Path) -> List[tuple[Frame, Frame]]:
    """Frames = the union of the file stems of both directories, sorted; a missing
    detection file means no detections, a missing GT file no ground truth."""
    stems = sorted({p.stem for p in Path(gt_dir).glob("*.txt")} | {p.stem for p in Path(det_dir).glob("*.txt")})
    out = []
    for s in stems:
        g = Path(gt_dir) / f"{s}.txt"
        d = Path(det_dir) / f"{s}.txt"
        gt = Frame(*parse_label_file(g)[:2]) if g.exists() else Frame([], np.zeros((0, 14)))
        if d.exists():
            names, rows, scores = parse_label_file(d)
            det = Frame(names, rows, scores if scores is not None else np.zeros(len(names)))
        else:
            det = Frame([], np.zeros((0, 14)))
        out.append((gt, det))
    return out


def frames_from_tensors(gt: np.ndarray, det: np.ndarray) -> List[tuple[Frame, Frame]]:
    gt = np.asarray(gt, dtype=np.float64).reshape(-1, 16)
    det = np.asarray(det, dtype=np.float64).reshape(-1, 17)
    ids = sorted(set(gt[:, 0].astype(int).tolist()) | set(det[:, 0].astype(int).tolist()))
    out = []
    for f in ids:
        g = gt[gt[:, 0] == f]
        d = det[det[:, 0] == f]
        out.append((
            Frame([CLASS_CODES[int(c)] for c in g[:, 1]], g[:, 2:16]),
            Frame([CLASS_CODES[int(c)] for c in d[:, 1]], d[:, 2:16], d[:, 16]),
        ))
    return out


# ---------------------------------------------------------------- overlaps

def iou_2d(det: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(D, G) image IoU, no +1; 0 unless the intersection is positive in both axes."""
    iw = np.minimum(det[:, None, 2], gt[None, :, 2]) - np.maximum(det[:, None, 0], gt[None, :, 0])
    ih = np.minimum(det[:, None, 3], gt[None, :, 3]) - np.maximum(det[:, None, 1], gt[None, :, 1])
    inter = iw * ih
    a_d = (det[:, 2] - det[:, 0]) * (det[:, 3] - det[:, 1])
    a_g = (gt[:, 2] - gt[:, 0]) * (gt[:, 3] - gt[:, 1])
    union = a_d[:, None] + a_g[None, :] - inter
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where((iw > 0) & (ih > 0), inter / union, 0.0)
    return out


def coverage_2d(det: np.ndarray, regions: np.ndarray) -> np.ndarray:
    """(D, R) fraction of each detection box inside each DontCare region."""
    iw = np.minimum(det[:, None, 2], regions[None, :, 2]) - np.maximum(det[:, None, 0], regions[None, :, 0])
    ih = np.minimum(det[:, None, 3], regions[None, :, 3]) - np.maximum(det[:, None, 1], regions[None, :, 1])
    a_d = (det[:, 2] - det[:, 0]) * (det[:, 3] - det[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where((iw > 0) & (ih > 0), iw * ih / a_d[:, None], 0.0)


def footprint(xyz, hwl, ry, origin) -> Polygon:
    """The box's rectangle in the (x, z) camera plane, translated by -origin."""
    _, w, l = hwl
    c, s = math.cos(ry), math.sin(ry)
    along = np.array([c, -s])  # length axis in (x, z)
    across = np.array([s, c])  # width axis
    centre = np.array([xyz[0] - origin[0], xyz[2] - origin[1]])
    pts = [centre + a * l / 2 * along + b * w / 2 * across for a, b in ((1, 1), (1, -1), (-1, -1), (-1, 1))]
    return Polygon([tuple(p) for p in pts])


def iou_bev_3d(det: Frame, gt: Frame, three_d: bool) -> np.ndarray:
    out = np.zeros((len(det), len(gt)))
    for i in range(len(gt)):
        if gt.names[i] == "DontCare":
            continue
        origin = (gt.xyz[i, 0], gt.xyz[i, 2])
        pg = footprint(gt.xyz[i], gt.hwl[i], gt.ry[i], origin)
        for j in range(len(det)):
            pd = footprint(det.xyz[j], det.hwl[j], det.ry[j], origin)
            inter = pd.intersection(pg).area
            if inter <= 0:
                continue
            if not three_d:
                out[j, i] = inter / (pd.area + pg.area - inter)
                continue
            # camera y points down; y is the bottom face, y - h the top
            h = min(det.xyz[j, 1], gt.xyz[i, 1]) - max(det.xyz[j, 1] - det.hwl[j, 0], gt.xyz[i, 1] - gt.hwl[i, 0])
            if h <= 0:
                continue
            vd = np.prod(det.hwl[j])
            vg = np.prod(gt.hwl[i])
            out[j, i] = inter * h / (vd + vg - inter * h)
    return out


# ---------------------------------------------------------------- protocol

def roles(gt: Frame, det: Frame, cls: str, level: int):
    c = cls.lower()
    names = [n.lower() for n in gt.names]
    height = gt.bbox[:, 3] - gt.bbox[:, 1]
    outside = (gt.occluded > MAX_OCCLUSION[level]) | (gt.truncated > MAX_TRUNCATION[level]) | (height <= MIN_HEIGHT[level])
    same = np.array([n == c for n in names], dtype=bool)
    neigh = np.array([n == NEIGHBOUR[c] for n in names], dtype=bool)
    gt_role = np.full(len(gt), OTHER)
    gt_role[same | neigh] = IGNORED
    gt_role[same & ~outside] = COUNTED
    dt_same = np.array([n.lower() == c for n in det.names], dtype=bool)
    dt_height = np.abs(det.bbox[:, 3] - det.bbox[:, 1])
    dt_role = np.where(dt_height < MIN_HEIGHT[level], IGNORED, np.where(dt_same, COUNTED, OTHER))
    dontcare = gt.bbox[[n == "DontCare" for n in gt.names]].reshape(-1, 4)
    return gt_role, dt_role, dontcare


def match(gt: Frame, det: Frame, ov, gt_role, dt_role, dontcare, o, metric, thresh=None, aos=False):
    """(tp, fp, fn, similarity or None, tp_scores) of one frame."""
    taken = np.zeros(len(det), dtype=bool)
    live = dt_role != OTHER
    if thresh is not None:
        live &= det.score >= thresh
    tp = fn = 0
    sim = 0.0
    scores = []
    for i in np.flatnonzero(gt_role != OTHER):
        cand = live & ~taken & (ov[:, i] > o)
        if thresh is None:
            cand &= det.score > -1e7
            if not cand.any():
                j = None
            else:
                j = int(np.argmax(np.where(cand, det.score, -np.inf)))
        else:
            counted = cand & (dt_role == COUNTED)
            small = cand & (dt_role == IGNORED)
            if counted.any():
                j = int(np.argmax(np.where(counted, ov[:, i], -np.inf)))
            elif small.any():
                j = int(np.argmax(small))
            else:
                j = None
        if j is None:
            fn += int(gt_role[i] == COUNTED)
            continue
        taken[j] = True
        if gt_role[i] == IGNORED or dt_role[j] == IGNORED:
            continue
        tp += 1
        scores.append(det.score[j])
        if aos:
            sim += (1.0 + math.cos(gt.alpha[i] - det.alpha[j])) / 2.0
    if thresh is None:
        return tp, 0, fn, None, scores
    free = (dt_role == COUNTED) & ~taken & (det.score >= thresh)
    fp = int(free.sum())
    if metric == "bbox" and len(dontcare):
        cov = coverage_2d(det.bbox, dontcare)
        for r in range(len(dontcare)):
            hit = free & ~taken & (cov[:, r] > o)
            taken |= hit
            fp -= int(hit.sum())
    return tp, fp, fn, (sim if (tp > 0 or fp > 0) else None), scores


def thresholds(scores: Sequence[float], n_gt: int) -> List[float]:
    s = sorted(scores, reverse=True)
    out, target = [], 0.0
    for i, v in enumerate(s):
        last = i == len(s) - 1
        lo = (i + 1) / n_gt
        hi = lo if last else (i + 2) / n_gt
        if not last and (hi - target) < (target - lo):
            continue
        out.append(v)
        target += 1 / 40.0
    return out


def r11(p):
    total = 0.0
    for i in range(0, SLOTS, 4):
        total += p[i]
    return total / 11 * 100


def r40(p):
    total = 0.0
    for i in range(1, SLOTS):
        total += p[i]
    return total / 40 * 100


def evaluate(frames, classes=("Car", "Pedestrian", "Cyclist"), metrics=METRICS, sets=("strict", "loose")) -> Dict[str, np.ndarray]:
    first = next((d for _, d in frames if len(d)), None)
    aos_on = first is not None and first.alpha[0] != -10
    ovs = {m: [iou_2d(d.bbox, g.bbox) if m == "bbox" else iou_bev_3d(d, g, m == "3d") for g, d in frames] for m in metrics}
    C, M, K = len(classes), len(metrics), len(sets)
    res = {
        "ap_r11": np.zeros((C, 3, M, K)), "ap_r40": np.zeros((C, 3, M, K)),
        "num_thresholds": np.zeros((C, 3, M, K)), "precision": np.zeros((C, 3, M, K, SLOTS)),
        "aos_r11": np.zeros((C, 3, K)), "aos_r40": np.zeros((C, 3, K)), "aos": np.zeros((C, 3, K, SLOTS)),
        "aos_computed": np.array([1.0 if (aos_on and "bbox" in metrics) else 0.0]),
    }
    for ci, cls in enumerate(classes):
        for lv in range(3):
            rl = [roles(g, d, cls, lv) for g, d in frames]
            n_gt = sum(int((r[0] == COUNTED).sum()) for r in rl)
            for mi, m in enumerate(metrics):
                for ki, st in enumerate(sets):
                    o = MIN_OVERLAP[st][cls][METRICS.index(m)]
                    tp_scores = []
                    for (g, d), ov, r in zip(frames, ovs[m], rl):
                        tp_scores += match(g, d, ov, *r, o, m)[4]
                    tau = thresholds(tp_scores, n_gt) if n_gt else []
                    with_aos = aos_on and m == "bbox"
                    tot = np.zeros((len(tau), 4))
                    for (g, d), ov, r in zip(frames, ovs[m], rl):
                        for t, thr in enumerate(tau):
                            tp, fp, fn, sim, _ = match(g, d, ov, *r, o, m, thr, with_aos)
                            tot[t, :3] += (tp, fp, fn)
                            if sim is not None:
                                tot[t, 3] += sim
                    prec = np.zeros(SLOTS)
                    aosp = np.zeros(SLOTS)
                    denom = tot[:, 0] + tot[:, 1]
                    ok = denom > 0
                    prec[: len(tau)][ok] = tot[ok, 0] / denom[ok]
                    aosp[: len(tau)][ok] = tot[ok, 3] / denom[ok]
                    prec = np.maximum.accumulate(prec[::-1])[::-1]
                    aosp = np.maximum.accumulate(aosp[::-1])[::-1]
                    res["precision"][ci, lv, mi, ki] = prec
                    res["ap_r11"][ci, lv, mi, ki] = r11(prec)
                    res["ap_r40"][ci, lv, mi, ki] = r40(prec)
                    res["num_thresholds"][ci, lv, mi, ki] = len(tau)
                    if with_aos:
                        res["aos"][ci, lv, ki] = aosp
                        res["aos_r11"][ci, lv, ki] = r11(aosp)
                        res["aos_r40"][ci, lv, ki] = r40(aosp)
    return res
