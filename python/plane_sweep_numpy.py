"""A vectorised NumPy plane sweep (Eq. 1): the stand-in "optimised variant" that the
Python suite checks with `liga-ref verify`.

Written independently of the Rust code, from spec/plane_sweep.md: whole-array gathers
instead of loops, and np.add.at for the transpose. It computes in the dtype of its
inputs: float64 arrays give the f64 variant, float32 arrays a float32 one (every
intermediate stays float32), which `verify --precision f32` judges.
"""

from __future__ import annotations

from typing import Dict, Tuple

import numpy as np


def _columns(params: Dict, focal_baseline: np.ndarray, width: int) -> np.ndarray:
    """Sample columns x[n, w, u] = k*u - fL[n] / (d(w) * s_F), in fL's dtype."""
    bins = params["depth_bins"]
    k = int(params["subsample"])
    dtype = focal_baseline.dtype
    w = np.arange(bins["count"], dtype=dtype)
    depth = (w + bins["offset"]) * bins["v_d"] + bins["z_min"]
    disparity = focal_baseline[:, None] / (depth[None, :] * params["feature_stride"])
    u = (k * np.arange(width // k)).astype(dtype)
    return u[None, None, :] - disparity[:, :, None]


def _taps(x: np.ndarray, width: int, border: str) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Columns and weights of the two taps; a weight of 0 marks an absent tap."""
    x0 = np.floor(x)
    lam = x - x0
    w0 = 1.0 - lam
    w1 = lam.copy()
    c0 = x0.astype(np.int64)
    c1 = c0 + 1
    if border == "upstream_cuda":
        inside = (x >= 0.0) & (x <= width - 1)
        last = c0 >= width - 1  # only at x == W - 1: one tap, weight 1
        w0 = np.where(last, 1.0, w0)
        w1 = np.where(last, 0.0, w1)
        w0 = np.where(inside, w0, 0.0)
        w1 = np.where(inside, w1, 0.0)
    elif border == "zeros_padding":
        w0 = np.where((c0 >= 0) & (c0 <= width - 1), w0, 0.0)
        w1 = np.where((c1 >= 0) & (c1 <= width - 1), w1, 0.0)
    else:
        raise ValueError(f"unknown border rule {border!r}")
    c0 = np.clip(c0, 0, width - 1)
    c1 = np.clip(c1, 0, width - 1)
    return c0, w0, c1, w1


def forward(params: Dict, feat_left: np.ndarray, feat_right: np.ndarray, focal_baseline: np.ndarray) -> np.ndarray:
    n, c, h, w = feat_left.shape
    k = int(params["subsample"])
    rows = feat_left[:, :, ::k, :][:, :, : h // k, :]
    left = rows[:, :, :, ::k][:, :, :, : w // k]  # (N, C, H/k, W/k)
    x = _columns(params, focal_baseline, w)  # (N, D, W/k)
    c0, w0, c1, w1 = _taps(x, w, params["border"])
    right_rows = feat_right[:, :, ::k, :][:, :, : h // k, :]  # (N, C, H/k, W)
    nn = np.arange(n)[:, None, None]
    # gather: (N, D, W/k) indices into the last axis of (N, C, H/k, W) -> (N, C, D, H/k, W/k)
    g0 = right_rows[nn, :, :, c0]  # (N, D, W/k, C, H/k)
    g1 = right_rows[nn, :, :, c1]
    right = w0[..., None, None] * g0 + w1[..., None, None] * g1
    right = np.where((w0 == 0)[..., None, None], w1[..., None, None] * g1, right)
    right = np.where((w1 == 0)[..., None, None], w0[..., None, None] * g0, right)
    right = np.transpose(right, (0, 3, 1, 4, 2))  # (N, C, D, H/k, W/k)
    d = x.shape[1]
    left = np.broadcast_to(left[:, :, None, :, :], (n, c, d, h // k, w // k))
    return np.concatenate([left, right], axis=1)


def backward(params: Dict, feat_left: np.ndarray, feat_right: np.ndarray, focal_baseline: np.ndarray, d_volume: np.ndarray):
    n, c, h, w = feat_left.shape
    k = int(params["subsample"])
    d_left = np.zeros_like(feat_left)
    d_right = np.zeros_like(feat_right)
    g_left = d_volume[:, :c].sum(axis=2)  # (N, C, H/k, W/k)
    d_left[:, :, ::k, ::k][:, :, : h // k, : w // k] += g_left
    x = _columns(params, focal_baseline, w)
    c0, w0, c1, w1 = _taps(x, w, params["border"])
    g_right = d_volume[:, c:]  # (N, C, D, H/k, W/k)
    for ni in range(n):
        rows = d_right[ni, :, ::k, :][:, : h // k, :]  # view (C, H/k, W)
        for cols, weights in ((c0[ni], w0[ni]), (c1[ni], w1[ni])):
            contrib = g_right[ni] * weights[None, :, None, :]  # (C, D, H/k, W/k)
            # scatter-add over (D, W/k) onto columns; np.add.at handles repeated columns.
            contrib = np.transpose(contrib, (0, 2, 1, 3)).reshape(c, h // k, -1)
            np.add.at(rows, (slice(None), slice(None), cols.reshape(-1)), contrib)
    return d_left, d_right
