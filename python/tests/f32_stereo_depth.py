"""Float32 variants of the probability volume, Eq. 2 (voxel resampling), the depth
estimates and the depth metrics, for `test_float32.py` (`VARIANTS`, `RUNNERS`).

Each `correct` variant is written from the op's spec page in NumPy (not translated from
the Rust), with every intermediate float32; each wrong variant changes one thing an
implementer could plausibly get wrong. SciPy's `ndimage.zoom` / `map_coordinates`
(used in f64 by `test_voxel_resample.py`) compute internally in float64 and have no
gradients, so the float32 variants here use explicit interpolation weights instead.
"""

from __future__ import annotations

import numpy as np

F32 = np.float32


def f32(tensors):
    return {k: np.asarray(v, dtype=F32) for k, v in tensors.items()}


# ---------------------------------------------------------------- the probability volume


def interpolation_matrix(n_in, n_out, align_corners=True):
    """(n_out, n_in) float32 weights of 1-D linear upsampling (spec/voxel_resample.md,
    "The probability volume"): align_corners maps output o to x = o (in - 1)/(out - 1);
    the wrong rule (PyTorch's default align_corners=False) maps it to
    x = (o + 0.5) in/out - 0.5, clamped at 0."""
    o = np.arange(n_out, dtype=F32)
    if align_corners:
        scale = F32(n_in - 1) / F32(n_out - 1) if n_out > 1 else F32(0)
        x = scale * o
    else:
        x = np.maximum((o + F32(0.5)) * (F32(n_in) / F32(n_out)) - F32(0.5), F32(0))
    i0 = np.minimum(np.floor(x), F32(n_in - 1)).astype(np.int64)
    i1 = np.minimum(i0 + 1, n_in - 1)
    lam = np.clip(x - i0.astype(F32), F32(0), F32(1))
    a = np.zeros((n_out, n_in), dtype=F32)
    rows = np.arange(n_out)
    np.add.at(a, (rows, i0), F32(1) - lam)
    np.add.at(a, (rows, i1), lam)
    return a


def softmax_f32(x, axis, shift=True):
    m = x.max(axis=axis, keepdims=True) if shift else F32(0)
    e = np.exp(x - m)
    return e / e.sum(axis=axis, keepdims=True)


def prob_volume_numpy(params, cost, g_up, g_p, align_corners=True, shift=True, softmax_axis=1):
    sd, sh, sw = params["scale"]
    n, d, h, w = cost.shape
    ad = interpolation_matrix(d, d * sd, align_corners)
    ah = interpolation_matrix(h, h * sh, align_corners)
    aw = interpolation_matrix(w, w * sw, align_corners)
    up = np.einsum("nabc,zc->nabz", cost, aw)
    up = np.einsum("nabz,yb->nayz", up, ah)
    up = np.einsum("nayz,xa->nxyz", up, ad)
    p = softmax_f32(up, softmax_axis, shift)
    dot = (p * g_p).sum(axis=softmax_axis, keepdims=True)
    g = g_up + p * (g_p - dot)
    g = np.einsum("nxyz,xa->nayz", g, ad)
    g = np.einsum("nayz,yb->nabz", g, ah)
    g = np.einsum("nabz,zc->nabc", g, aw)
    return up, p, g


def prob_volume_variant(name):
    options = {
        "correct": {},
        "align_corners_false": {"align_corners": False},
        "no_max_shift": {"shift": False},
        "softmax_over_height": {"softmax_axis": 2},
    }[name]

    def run(fixture):
        results = []
        for group, case in fixture.cases():
            i, g = f32(case.inputs), f32(case.cotangents)
            with np.errstate(over="ignore", invalid="ignore"):
                up, p, d_cost = prob_volume_numpy(group.params, i["cost"], g["d_upsampled_cost"], g["d_depth_probability"], **options)
            assert up.dtype == F32 and p.dtype == F32 and d_cost.dtype == F32, "the variant must stay float32"
            results.append({"id": case.id, "outputs": {"upsampled_cost": up, "depth_probability": p}, "gradients": {"d_cost": d_cost}})
        return results

    return run


VARIANTS = [
    ("prob_volume", "correct", "separable align_corners=True weights (python/tests/f32_stereo_depth.py) and a max-shifted softmax in float32"),
    ("prob_volume", "align_corners_false", "upsampled with PyTorch's default align_corners=False"),
    ("prob_volume", "no_max_shift", "softmax without subtracting the per-pixel maximum (exp overflows in float32)"),
    ("prob_volume", "softmax_over_height", "softmax over the height axis instead of depth"),
]

RUNNERS = {
    "prob_volume": prob_volume_variant,
}
