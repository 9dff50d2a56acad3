"""Float32 variants of the box coder (`box_encode`, `box_decode`, supplementary Eq. S1)
and of Eq. 4's mask, loss and running-scale step (`imitation_mask`, `imitation`,
`imitation_scale_update`), plugged into python/tests/test_float32.py (see its docstring).

Each `correct` variant is written from the op's spec page with NumPy, every intermediate
float32 (the golden inputs and cotangents cast to float32 first): the box coder reuses
the camera-form conversions and `limit_period` of python/head3d_numpy.py in float32, Eq. 4
the vectorised reading of python/imitation_numpy.py in float32. The wrong variants are
mistakes a real implementer could plausibly make.
"""

from __future__ import annotations

import contextlib
import copy
import math

import numpy as np

import head3d_numpy as h3
import imitation_numpy as im
import test_imitation as ti

F32 = np.float32


def f32(tensors):
    return {k: np.asarray(v, dtype=F32) for k, v in tensors.items()}


# ---------------------------------------------------------------- supp. Eq. S1, box coder


def _layout(coder, mistakes):
    """(bev columns, vertical column, (length, width) making d_a) of the coder form."""
    if coder["frame"] == "camera":
        return (0, 2), 1, (4, 3)
    return (0, 1), 2, (3, 4)


def _form(coder, b, mistakes):
    if coder["frame"] != "camera":
        return b.copy()
    c = h3._camera_form(b)
    if "centre_not_bottom" in mistakes:
        c[:, 1] = -b[:, 2]  # camera y of the box centre instead of its bottom
    return c


def _form_transpose(coder, d, mistakes):
    """d(canonical) from d(coder form): the transpose of `_form`."""
    if coder["frame"] != "camera":
        return d
    dxc, dyc, dzc, dw, dl, dh, dth = d.T
    half = F32(0.0) if "centre_not_bottom" in mistakes else F32(0.5)
    return np.stack([dzc, -dxc, -dyc, dl, dw, dh + half * dyc, -dth], axis=1)


def box_encode(coder, boxes, anchors, d_codes, mistakes=()):
    """Codes (N, 7) and d_boxes (N, 7), in float32 (spec/box_coder.md)."""
    bev, vert, diag = _layout(coder, mistakes)
    g_raw, a = _form(coder, boxes, mistakes), _form(coder, anchors, mistakes)
    g = g_raw.copy()
    floor = F32(0.0 if "no_size_floor" in mistakes else coder["size_floor"])
    g[:, 3:6] = np.maximum(g[:, 3:6], floor)
    a[:, 3:6] = np.maximum(a[:, 3:6], floor)
    d_a = np.sqrt(a[:, diag[0]] ** 2 + a[:, diag[1]] ** 2)
    h_a = d_a if "vertical_over_diagonal" in mistakes else a[:, 5]
    t = np.zeros_like(g)
    for k in bev:
        t[:, k] = (g[:, k] - a[:, k]) / d_a
    t[:, vert] = (g[:, vert] - a[:, vert]) / h_a
    t[:, 3:6] = np.log(g[:, 3:6] / a[:, 3:6])
    r = g[:, 6] - a[:, 6]
    wrap = coder["wrap_angle"] and "no_angle_wrap" not in mistakes
    t[:, 6] = h3.limit_period(r, F32(0.5), F32(2 * math.pi)) if wrap else r
    dg = np.zeros_like(g)
    for k in bev:
        dg[:, k] = d_codes[:, k] / d_a
    dg[:, vert] = d_codes[:, vert] / h_a
    passes = g_raw[:, 3:6] >= floor
    dg[:, 3:6] = np.where(passes, d_codes[:, 3:6] / g_raw[:, 3:6], F32(0.0))
    dg[:, 6] = d_codes[:, 6]
    d_boxes = _form_transpose(coder, dg, mistakes)
    assert t.dtype == F32 and d_boxes.dtype == F32, "the variant must stay float32"
    return t, d_boxes


def box_decode(coder, codes, anchors, d_boxes, mistakes=()):
    """Boxes (N, 7) and d_codes (N, 7), in float32."""
    bev, vert, diag = _layout(coder, mistakes)
    a = _form(coder, anchors, mistakes)
    d_a = np.sqrt(a[:, diag[0]] ** 2 + a[:, diag[1]] ** 2)
    h_a = d_a if "vertical_over_diagonal" in mistakes else a[:, 5]
    g = np.zeros_like(codes)
    for k in bev:
        g[:, k] = codes[:, k] * d_a + a[:, k]
    g[:, vert] = codes[:, vert] * h_a + a[:, vert]
    sizes = np.exp(codes[:, 3:6]) * a[:, 3:6]
    g[:, 3:6] = sizes
    g[:, 6] = codes[:, 6] + a[:, 6]
    if "wrapped_heading" in mistakes:
        g[:, 6] = h3.limit_period(g[:, 6], F32(0.5), F32(2 * math.pi))
    if coder["frame"] == "camera":
        boxes = h3._from_camera_form(g)
        # d(coder form) from d(canonical): x = z_c, y = −x_c, z = −y_c + h/2, dx = l,
        # dy = w, dz = h, heading = −(θ + π/2).
        dx, dy, dz, ddx, ddy, ddz, dh = d_boxes.T
        dg = np.stack([-dy, -dz, dx, ddy, ddx, ddz + F32(0.5) * dz, -dh], axis=1)
    else:
        boxes, dg = g, d_boxes
    dt = np.zeros_like(codes)
    for k in bev:
        dt[:, k] = dg[:, k] * d_a
    dt[:, vert] = dg[:, vert] * h_a
    dt[:, 3:6] = dg[:, 3:6] * sizes
    dt[:, 6] = dg[:, 6]
    assert boxes.dtype == F32 and dt.dtype == F32, "the variant must stay float32"
    return boxes, dt


def _coder_variant(op, name):
    mistakes = () if name == "correct" else (name,)

    def run(fixture):
        results = []
        for group, case in fixture.cases():
            i, g = f32(case.inputs), f32(case.cotangents)
            if op == "box_encode":
                codes, d_boxes = box_encode(group.params, i["boxes"], i["anchors"], g["d_codes"], mistakes)
                results.append({"id": case.id, "outputs": {"codes": codes}, "gradients": {"d_boxes": d_boxes}})
            else:
                boxes, d_codes = box_decode(group.params, i["codes"], i["anchors"], g["d_boxes"], mistakes)
                results.append({"id": case.id, "outputs": {"boxes": boxes}, "gradients": {"d_codes": d_codes}})
        return results

    return run


# ---------------------------------------------------------------- Eq. 4, mask, loss, scale step


@contextlib.contextmanager
def patched(module, **replacements):
    originals = {k: getattr(module, k) for k in replacements}
    for k, v in replacements.items():
        setattr(module, k, v)
    try:
        yield
    finally:
        for k, v in originals.items():
            setattr(module, k, v)


def cell_coordinates32(params, axis, count, corners=False):
    """Cell points in float32 (spec/imitation.md, "Cells")."""
    lo, hi = F32(params["range"][axis]), F32(params["range"][axis + 3])
    i = np.arange(count, dtype=F32)
    if params["positions"] == "voxel_centres":
        return lo + (i if corners else i + F32(0.5)) * ((hi - lo) / F32(count))
    if count == 1:
        return np.array([lo], dtype=F32)
    return lo + i * ((hi - lo) / F32(count - 1))


def voxel_heights32(params, count):
    lo, hi = F32(params["range"][2]), F32(params["range"][5])
    return lo + (np.arange(count, dtype=F32) + F32(0.5)) * ((hi - lo) / F32(count))


def _mask_variant(name):
    def run(fixture):
        corners = name == "cell_corners"
        results = []
        coords = lambda p, a, c: cell_coordinates32(p, a, c, corners)  # noqa: E731
        with patched(im, cell_coordinates=coords, voxel_heights=voxel_heights32):
            for group, case in fixture.cases():
                params = copy.deepcopy(group.params)
                boxes = f32(case.inputs)["boxes"]
                if name == "other_boundary_rule":
                    closed = params["boundary"] == "closed"
                    params["boundary"] = {"strict_with_margin": {"margin": 0.0}} if closed else "closed"
                if name == "heading_sign":
                    boxes = boxes.copy()
                    boxes[..., 6] = -boxes[..., 6]
                mask = ti.mask_numpy(params, boxes).astype(F32)
                results.append({"id": case.id, "outputs": {"fg_mask": mask}, "gradients": {}})
        return results

    return run


def paper_scale32(lidar, include_zeros=False):
    """The paper scale in float32: the mean of the non-zero |T| per channel (1 if none)."""
    c = lidar.shape[1]
    per_channel = np.moveaxis(lidar, 1, 0).reshape(c, -1)
    counts = (per_channel != 0).sum(axis=1).astype(F32)
    if include_zeros:
        counts = np.full(c, per_channel.shape[1], dtype=F32)
    sums = np.abs(per_channel).sum(axis=1)
    return np.where(sums > 0, sums / np.maximum(counts, F32(1)), F32(1))


def _loss_variant(name):
    def run(fixture):
        replacements = {"paper_scale": lambda t: paper_scale32(t, name == "scale_over_all_values")}
        if name == "no_sparse_mask":
            replacements["positive_mask"] = lambda lidar, fg: fg
        results = []
        with patched(im, **replacements):
            for group, case in fixture.cases():
                params = copy.deepcopy(group.params)
                if name == "missing_clamp":
                    for pair in ("bev", "volume"):
                        norm = params.get(pair, {}).get("normaliser")
                        if isinstance(norm, dict):
                            norm["clamped_count_over_batch"]["min_count"] = 1e-30
                i = f32(case.inputs)
                outputs, gradients = im.loss_op(params, i, F32(case.cotangents["d_loss"]))
                for k, v in gradients.items():
                    assert np.asarray(v).dtype == F32, f"{k} must stay float32"
                assert outputs["loss"].dtype == F32
                results.append({"id": case.id, "outputs": outputs, "gradients": gradients})
        return results

    return run


def _scale_update_variant(name):
    def run(fixture):
        results = []
        for group, case in fixture.cases():
            params = dict(group.params)
            i = f32(case.inputs)
            scale, lidar, fg = i["scale"], i["lidar"], i["fg_mask"]
            if name == "update_at_min_cells":
                params["min_cells"] = params["min_cells"] - 1  # P >= 10 instead of P > 10
            out = im.scale_update(params, scale, lidar, fg)
            if name == "momentum_swapped" and out["updated"] == 1.0:
                m = F32(params["momentum"])
                out["new_scale"] = scale * (F32(1) - m) + out["batch_scale"] * m
            if name == "mean_over_nonzero" and out["updated"] == 1.0:
                pos = im.positive_mask(lidar, fg)[:, None]
                vals = np.abs(lidar) * pos
                c = lidar.shape[1]
                per = np.moveaxis(vals, 1, 0).reshape(c, -1)
                batch = per.sum(axis=1) / np.maximum((per != 0).sum(axis=1), 1).astype(F32)
                m = F32(params["momentum"])
                out["batch_scale"] = batch
                out["new_scale"] = scale * m + batch * (F32(1) - m)
            assert out["new_scale"].dtype == F32
            results.append({"id": case.id, "outputs": out, "gradients": {}})
        return results

    return run


# ---------------------------------------------------------------- the table rows

VARIANTS = [
    ("imitation_mask", "correct", "mask_numpy of python/tests/test_imitation.py with float32 cell points (spec/imitation.md)"),
    ("imitation_mask", "cell_corners", "paper voxel cells represented by their corners x_min + i v instead of their centres"),
    ("imitation_mask", "other_boundary_rule", "closed boxes and the strict margin rule swapped"),
    ("imitation_mask", "heading_sign", "local coordinates rotated by +heading instead of -heading"),
    ("imitation", "correct", "python/imitation_numpy.py loss and gradients in float32"),
    ("imitation", "missing_clamp", "upstream normaliser 1/N_pos instead of 1/max(N_pos, 10)"),
    ("imitation", "scale_over_all_values", "paper scale: the mean of abs(F_lidar) over every value, zeros included"),
    ("imitation", "no_sparse_mask", "M_sp left out: every foreground cell counts, empty LiDAR cells too"),
    ("imitation_scale_update", "correct", "python/imitation_numpy.py scale step in float32"),
    ("imitation_scale_update", "update_at_min_cells", "updates with P >= 10 positive cells instead of P > 10"),
    ("imitation_scale_update", "momentum_swapped", "sigma (1 - m) + sigma_batch m instead of sigma m + sigma_batch (1 - m)"),
    ("imitation_scale_update", "mean_over_nonzero", "batch scale averaged over the non-zero values instead of over the positive cells"),
    ("box_encode", "correct", "python/head3d_numpy.py frame conversions and limit_period, the coder from spec/box_coder.md, in float32"),
    ("box_encode", "vertical_over_diagonal", "vertical offset divided by the anchor diagonal d_a instead of its height"),
    ("box_encode", "centre_not_bottom", "paper profile: camera y of the box centres instead of the bottoms"),
    ("box_encode", "no_size_floor", "upstream sizes not clamped to >= 1e-5 before the log"),
    ("box_encode", "no_angle_wrap", "upstream angle residual not wrapped by limit_period"),
    ("box_decode", "correct", "the decoder of spec/box_coder.md with python/head3d_numpy.py frame conversions, in float32"),
    ("box_decode", "vertical_over_diagonal", "vertical code multiplied by the anchor diagonal d_a instead of its height"),
    ("box_decode", "centre_not_bottom", "paper profile: anchors' camera y taken at their centres instead of bottoms"),
    ("box_decode", "wrapped_heading", "decoded heading wrapped into [-pi, pi) (upstream decoding never wraps)"),
]

RUNNERS = {
    "imitation_mask": _mask_variant,
    "imitation": _loss_variant,
    "imitation_scale_update": _scale_update_variant,
    "box_encode": lambda name: _coder_variant("box_encode", name),
    "box_decode": lambda name: _coder_variant("box_decode", name),
}
