"""Float32 variants (issue 15) of the 2D head (anchors-2d, targets-2d, assign-2d, loss-2d)
and of the evaluation (decode-detections, kitti-eval), for python/tests/test_float32.py.

Every variant casts the golden inputs, cotangents and parameters to float32 and keeps every
intermediate float32 (asserted). `correct` variants are the independent NumPy code of
python/ run that way (python/head2d_numpy.py for assign-2d and loss-2d), or, where none
existed, written here from the spec page (spec/head2d.md: anchors-2d, targets-2d), not from
the Rust. Each wrong variant is a mistake an implementer could plausibly make.
"""

from __future__ import annotations

import contextlib
import copy

import numpy as np

import head2d_numpy as h2
import kitti_eval_numpy as ke
import test_head2d as th2

F32 = np.float32


def f32(tensors):
    return {k: np.asarray(v, dtype=F32) for k, v in tensors.items()}


def _check32(*arrays):
    for a in arrays:
        assert np.asarray(a).dtype == F32, "the variant must stay float32"


# ---------------------------------------------------------------- anchors-2d (spec/head2d.md)


def anchors_numpy(params, offset=None, map_size=np.ceil):
    """One square anchor per location and level: centre ((j + o) s, (i + o) s), side sigma s,
    maps of ceil(H / s) x ceil(W / s), level-major then row-major."""
    h, w = params["image_size"]
    o = F32(params["center_offset"] if offset is None else offset)
    sigma = F32(params["anchor_scale"])
    boxes, counts = [], []
    for s in params["strides"]:
        ny, nx = int(map_size(h / s)), int(map_size(w / s))
        sf = F32(s)
        cy, cx = np.meshgrid((np.arange(ny, dtype=F32) + o) * sf, (np.arange(nx, dtype=F32) + o) * sf, indexing="ij")
        half = sigma * sf / F32(2)
        b = np.stack([cx - half, cy - half, cx + half, cy + half], axis=-1).reshape(-1, 4)
        _check32(b)
        boxes.append(b)
        counts.append(ny * nx)
    return np.concatenate(boxes, axis=0), np.array(counts, dtype=F32)


def anchors_variant(name):
    def run(fixture):
        results = []
        for group, case in fixture.cases():
            p = group.params
            if name == "other_center_offset":  # the other profile's cell convention
                a, n = anchors_numpy(p, offset=0.5 if p["center_offset"] == 0.0 else 0.0)
            elif name == "floor_map_size":  # floor(H / s): drops the last partial cell
                a, n = anchors_numpy(p, map_size=np.floor)
            else:
                assert name == "correct", name
                a, n = anchors_numpy(p)
            results.append({"id": case.id, "outputs": {"anchors": a, "num_level_anchors": n}, "gradients": {}})
        return results

    return run


# ---------------------------------------------------------------- targets-2d (spec/head2d.md)


def _local_points(box, fr):
    """Camera-frame points (K, 3) of local fractions fr (K, 3) of one LiDAR box."""
    x, y, z, dx, dy, dz, hd = box
    c, s = np.cos(hd), np.sin(hd)
    u, v = fr[:, 0] * dx, fr[:, 1] * dy
    q = np.stack([x + (u * c - v * s), y + (u * s + v * c), z + fr[:, 2] * dz], axis=1)
    return np.stack([-q[:, 1], -q[:, 2], q[:, 0]], axis=1)


def targets_numpy(params, boxes, proj, division=None, clip_hi_offset=1):
    division = division or params["division"]
    h_img, w_img = params["image_size"]
    pm, pt = proj[:, :3], proj[:, 3]
    half = F32(0.5)
    out_b, out_c, out_d = [], [], []
    for box in boxes:
        ctr = _local_points(box, np.zeros((1, 3), dtype=F32))
        hc = ctr @ pm.T + pt
        den = hc[:, 2] if division == "homogeneous" else ctr[:, 2]
        out_c.append(hc[0, :2] / den[0])
        if params["extent"] == "grid":
            n = params["grid_points"]
            f = np.linspace(-0.5, 0.5, n).astype(F32)
            fr = np.stack(np.meshgrid(f, f, f, indexing="ij"), axis=-1).reshape(-1, 3)
            p = _local_points(box, fr)
            hom = p @ pm.T + pt
            front = (p @ pm.T)[:, 2] > 0
            den = hom[:, 2] if division == "homogeneous" else p[:, 2]
            uv = hom[front, :2] / den[front, None]
        else:
            bits = np.array([[(m >> k) & 1 for k in range(3)] for m in range(8)], dtype=F32) - half
            p = _local_points(box, bits)
            hom = p @ pm.T + pt
            near = F32(params["near_plane"])
            keep = hom[:, 2] >= near
            pts = [hom[keep, :2] / hom[keep, 2:3]]
            for m in range(8):
                for bit in (1, 2, 4):
                    if m & bit:
                        continue
                    ha, hb = hom[m, 2], hom[m | bit, 2]
                    if (ha < near) != (hb < near):
                        t = (near - ha) / (hb - ha)
                        xq = p[m] + (p[m | bit] - p[m]) * t
                        hx = xq @ pm.T + pt
                        pts.append((hx[:2] / hx[2])[None, :])
            uv = np.concatenate(pts, axis=0)
        lo, hi = uv.min(axis=0), uv.max(axis=0)
        lim = np.array([w_img - clip_hi_offset, h_img - clip_hi_offset], dtype=F32)
        b = np.concatenate([np.clip(lo, F32(0), lim), np.clip(hi, F32(0), lim)])
        _check32(b, uv)
        out_b.append(b)
        out_d.append(F32(0.0) if (b[2] > b[0] and b[3] > b[1]) else F32(1.0))
    return np.array(out_b, dtype=F32).reshape(-1, 4), np.array(out_c, dtype=F32).reshape(-1, 2), np.array(out_d, dtype=F32)


def targets_variant(name):
    def run(fixture):
        results = []
        for group, case in fixture.cases():
            i = f32(case.inputs)
            p = group.params
            kw = {}
            if name == "other_division":  # h0/h2 and h0/p_z swapped
                kw["division"] = {"homogeneous": "rect_depth", "rect_depth": "homogeneous"}[p["division"]]
            elif name == "clip_to_size":  # clipped to [0, W] x [0, H] instead of W - 1, H - 1
                kw["clip_hi_offset"] = 0
            else:
                assert name == "correct", name
            b, c, d = targets_numpy(p, i["gt_boxes"], i["projection"], **kw)
            results.append({"id": case.id, "outputs": {"boxes_2d": b, "centers_2d": c, "degenerate": d}, "gradients": {}})
        return results

    return run


# ---------------------------------------------------------------- assign-2d (python/head2d_numpy.py)


def assign_variant(name):
    def run(fixture):
        results = []
        for group, case in fixture.cases():
            i = f32(case.inputs)
            p = copy.deepcopy(group.params)
            if name == "population_std":  # np.std's default ddof = 0 instead of torch's unbiased std
                p["std_ddof"] = 0
            else:
                assert name in ("correct", "ties_to_higher_index"), name
            if name == "ties_to_higher_index":  # equal distances ranked by the higher anchor index
                out = th2._assign_reversed(p, i)
            else:
                out = h2.assign_2d(p, i["anchors"], i["num_level_anchors"], i["gt_boxes_2d"], i["gt_centers_2d"], i["gt_labels"])
            if out["iou_threshold"].size:
                _check32(out["iou_threshold"])
            results.append({"id": case.id, "outputs": out, "gradients": {}})
        return results

    return run


# ---------------------------------------------------------------- loss-2d (python/head2d_numpy.py)


def loss_variant(name):
    def run(fixture):
        results = []
        for group, case in fixture.cases():
            i, g = f32(case.inputs), f32(case.cotangents)
            p = copy.deepcopy(group.params)
            if name == "bbox_weight_1":  # GIoU loss weight 1 (mmdetection's default) instead of 2
                p["bbox_weight"] = 1.0
            elif name == "no_clamp":  # the dw/dh clamp and the target widening left out
                p["wh_ratio_clip"] = None
            else:
                assert name == "correct", name
            p["target_stds"] = np.asarray(p["target_stds"], dtype=F32)
            if p["wh_ratio_clip"] is not None:
                p["wh_ratio_clip"] = F32(p["wh_ratio_clip"])
            out, grads = h2.loss_2d(p, i, g)
            _check32(out["loss_cls"], out["loss_bbox"], grads["d_cls_logits"])
            out = {k: np.asarray(v, dtype=np.float64) for k, v in out.items()}
            results.append({"id": case.id, "outputs": out, "gradients": grads})
        return results

    return run


# ---------------------------------------------------------------- decode-detections (spec/evaluation.md)

HALF_PI32 = F32(np.pi / 2)


def _limit_period(v, offset, period):
    return v - np.floor(v / period + offset) * period


def decode_numpy(params, codes, anchors, dir_logits, cls_logits, d_boxes, d_scores, offset=None, scores="sigmoid"):
    """Eq. S1 inverted (spec/box_coder.md), the direction fix and sigmoid scores, with the
    backward d_codes = J^T d_boxes, d_cls = d_scores s (1 - s); all float32."""
    t, a = codes, anchors
    one, half = F32(1), F32(0.5)
    if params["coder"]["frame"] == "camera":
        x, y, z, dx, dy, dz, h = a.T
        ac = np.stack([-y, -(z - dz * half), x, dy, dx, dz, -h - HALF_PI32], axis=1)
        d_a = np.sqrt(ac[:, 4] ** 2 + ac[:, 3] ** 2)
        c = np.empty_like(t)
        c[:, 0] = t[:, 0] * d_a + ac[:, 0]
        c[:, 1] = t[:, 1] * ac[:, 5] + ac[:, 1]
        c[:, 2] = t[:, 2] * d_a + ac[:, 2]
        c[:, 3:6] = np.exp(t[:, 3:6]) * ac[:, 3:6]
        c[:, 6] = t[:, 6] + ac[:, 6]
        box = np.stack([c[:, 2], -c[:, 0], -c[:, 1] + c[:, 5] * half, c[:, 4], c[:, 3], c[:, 5], -(c[:, 6] + HALF_PI32)], axis=1)
        g = d_boxes
        d_t = np.stack([-g[:, 1] * d_a, -g[:, 2] * ac[:, 5], g[:, 0] * d_a, g[:, 4] * c[:, 3], g[:, 3] * c[:, 4], (g[:, 5] + g[:, 2] * half) * c[:, 5], -g[:, 6]], axis=1)
    else:
        d_a = np.sqrt(a[:, 3] ** 2 + a[:, 4] ** 2)
        box = np.empty_like(t)
        box[:, 0] = t[:, 0] * d_a + a[:, 0]
        box[:, 1] = t[:, 1] * d_a + a[:, 1]
        box[:, 2] = t[:, 2] * a[:, 5] + a[:, 2]
        box[:, 3:6] = np.exp(t[:, 3:6]) * a[:, 3:6]
        box[:, 6] = t[:, 6] + a[:, 6]
        g = d_boxes
        d_t = np.stack([g[:, 0] * d_a, g[:, 1] * d_a, g[:, 2] * a[:, 5], g[:, 3] * box[:, 3], g[:, 4] * box[:, 4], g[:, 5] * box[:, 5], g[:, 6]], axis=1)
    period = F32(2 * np.pi / params["num_dir_bins"])
    theta0 = F32(params["dir_offset"] if offset is None else offset)
    k = np.argmax(dir_logits, axis=1).astype(F32)  # the first maximum
    r = _limit_period(box[:, 6] - theta0, F32(params["dir_limit_offset"]), period)
    box[:, 6] = r + theta0 + period * k
    if params["wrap_heading"]:
        box[:, 6] = _limit_period(box[:, 6], half, F32(2 * np.pi))
    if scores == "softmax":
        e = np.exp(cls_logits - cls_logits.max(axis=1, keepdims=True))
        s = e / e.sum(axis=1, keepdims=True)
    else:
        s = one / (one + np.exp(-cls_logits))
    d_cls = d_scores * s * (one - s)
    _check32(box, s, d_t, d_cls)
    return {"boxes": box, "dir_bins": k, "scores": s}, {"d_box_codes": d_t, "d_cls_logits": d_cls}


def decode_variant(name):
    def run(fixture):
        results = []
        for group, case in fixture.cases():
            i, g = f32(case.inputs), f32(case.cotangents)
            kw = {}
            if name == "dir_offset_zero":  # theta_0 = 0: bins split at 0 and pi instead of pi/4 + k pi
                kw["offset"] = 0.0
            elif name == "softmax_scores":  # a softmax over the classes instead of per-class sigmoids
                kw["scores"] = "softmax"
            else:
                assert name == "correct", name
            with np.errstate(over="ignore"):
                out, grads = decode_numpy(group.params, i["box_codes"], i["anchors"], i["dir_logits"], i["cls_logits"], g["d_boxes"], g["d_scores"], **kw)
            results.append({"id": case.id, "outputs": out, "gradients": grads})
        return results

    return run


# ---------------------------------------------------------------- kitti-eval (python/kitti_eval_numpy.py)


@contextlib.contextmanager
def _patched(module, **replacements):
    saved = {k: getattr(module, k) for k in replacements}
    for k, v in replacements.items():
        setattr(module, k, v)
    try:
        yield
    finally:
        for k, v in saved.items():
            setattr(module, k, v)


def kitti_variant(name):
    """python/kitti_eval_numpy.py on float32-rounded inputs, with its 2D overlaps computed
    in float32 and its Shapely BEV/3D overlaps (float64 only) and every output rounded to
    float32."""
    iou_2d, coverage_2d, iou_bev_3d, match = ke.iou_2d, ke.coverage_2d, ke.iou_bev_3d, ke.match

    def iou_2d_32(det, gt):
        out = iou_2d(np.asarray(det, dtype=F32), np.asarray(gt, dtype=F32))
        _check32(out)
        return out.astype(np.float64)

    def coverage_2d_32(det, regions):
        out = coverage_2d(np.asarray(det, dtype=F32), np.asarray(regions, dtype=F32))
        _check32(out)
        return out.astype(np.float64)

    def iou_bev_3d_32(det, gt, three_d):
        return iou_bev_3d(det, gt, three_d).astype(F32).astype(np.float64)

    def inclusive(gt, det, ov, gt_role, dt_role, dontcare, o, metric, thresh=None, aos=False):
        return match(gt, det, ov, gt_role, dt_role, dontcare, np.nextafter(o, -1.0), metric, thresh, aos)

    def r40_from_slot_0(p):
        return float(np.sum(np.asarray(p)[:40])) / 40 * 100

    def run(fixture):
        extra = {}
        if name == "inclusive_minimum":  # overlap >= minimum instead of >
            extra["match"] = inclusive
        elif name == "r40_from_slot_0":  # R40 over recall 0, 1/40, ..., 39/40 instead of 1/40 ... 1
            extra["r40"] = r40_from_slot_0
        else:
            assert name == "correct", name
        results = []
        with _patched(ke, iou_2d=iou_2d_32, coverage_2d=coverage_2d_32, iou_bev_3d=iou_bev_3d_32, **extra):
            for group, case in fixture.cases():
                p = group.params
                i = f32(case.inputs)
                frames = ke.frames_from_tensors(i["gt"], i["det"])
                out = ke.evaluate(frames, p["classes"], p["metrics"], p["overlap_sets"])
                out = {k: np.asarray(v, dtype=F32) for k, v in out.items()}
                results.append({"id": case.id, "outputs": out, "gradients": {}})
        return results

    return run


# ---------------------------------------------------------------- the rows

VARIANTS = [
    ("anchors_2d", "correct", "a NumPy meshgrid of anchors written from spec/head2d.md, in float32"),
    ("anchors_2d", "other_center_offset", "the other profile's centre offset (0 and 1/2 swapped)"),
    ("anchors_2d", "floor_map_size", "maps of floor(H / s) x floor(W / s) instead of the ceiling"),
    ("targets_2d", "correct", "a NumPy projection written from spec/head2d.md, in float32"),
    ("targets_2d", "other_division", "u = h0 / h2 and u = h0 / p_z swapped (the other profile's division)"),
    ("targets_2d", "clip_to_size", "boxes clipped to [0, W] x [0, H] instead of [0, W - 1] x [0, H - 1]"),
    ("assign_2d", "correct", "python/head2d_numpy.py assignment in float32"),
    ("assign_2d", "population_std", "threshold with the population std (ddof 0) instead of the unbiased one"),
    ("assign_2d", "ties_to_higher_index", "equal distances at the k-th place go to the higher anchor index"),
    ("loss_2d", "correct", "python/head2d_numpy.py loss in float32"),
    ("loss_2d", "bbox_weight_1", "GIoU term weighted 1 instead of 2"),
    ("loss_2d", "no_clamp", "no dw/dh clamp and no target widening (wh_ratio_clip None)"),
    ("decode_detections", "correct", "Eq. S1 decode, direction fix and sigmoid written from spec/evaluation.md, in float32"),
    ("decode_detections", "dir_offset_zero", "direction offset 0 instead of the profile's (pi/4 or 0.78539)"),
    ("decode_detections", "softmax_scores", "softmax over the classes instead of a sigmoid per class"),
    ("kitti_eval", "correct", "python/kitti_eval_numpy.py on float32 inputs, 2D overlaps in float32, Shapely BEV/3D overlaps and outputs rounded to float32"),
    ("kitti_eval", "inclusive_minimum", "a match needs overlap >= the minimum instead of >"),
    ("kitti_eval", "r40_from_slot_0", "R40 averages recall slots 0 ... 39 instead of 1 ... 40"),
]

RUNNERS = {
    "anchors_2d": anchors_variant,
    "targets_2d": targets_variant,
    "assign_2d": assign_variant,
    "loss_2d": loss_variant,
    "decode_detections": decode_variant,
    "kitti_eval": kitti_variant,
}
