"""Eq. 1 the way a PyTorch port usually writes it, emulated in NumPy: the sample
positions built in pixels, normalised to [-1, 1] for `align_corners=True`, and handed to
a 2D bilinear `grid_sample` with zeros padding, which un-normalises them again.

Written from PyTorch's documented `grid_sample` semantics (bilinear, `padding_mode=
"zeros"`, `align_corners=True`): pixel index `i = ((g + 1) / 2) * (size - 1)`, the four
taps `floor(ix), floor(ix) + 1` times `floor(iy), floor(iy) + 1` with weights
`(ix_se - ix) * (iy_se - iy)` and alike, a tap outside the array contributing nothing,
and the input gradient scattering `g * weight` onto the same taps. Every intermediate
stays in the dtype of the inputs, so float32 inputs give the float32 path, whose only
difference from python/plane_sweep_numpy.py is the position round trip through the
normalised grid, in both columns and rows (spec/plane_sweep.md, "Float32 error model").

Under the `upstream_cuda` border rule a port masks the samples the CUDA kernel drops
(`x < 0` or `x > W - 1`, tested on the un-normalised column).
"""

from __future__ import annotations

from typing import Dict, Tuple

import numpy as np


def _grid(params: Dict, focal_baseline: np.ndarray, height: int, width: int) -> Tuple[np.ndarray, np.ndarray]:
    """Normalised grid (gx (N, D, W/k), gy (H/k,)) in fL's dtype, as a port builds it."""
    bins = params["depth_bins"]
    k = int(params["subsample"])
    dt = focal_baseline.dtype
    w = np.arange(bins["count"], dtype=dt)
    depth = (w + dt.type(bins["offset"])) * dt.type(bins["v_d"]) + dt.type(bins["z_min"])
    disparity = focal_baseline[:, None] / (depth[None, :] * dt.type(params["feature_stride"]))
    cols = (k * np.arange(width // k)).astype(dt)[None, None, :] - disparity[:, :, None]
    rows = (k * np.arange(height // k)).astype(dt)
    one, two = dt.type(1.0), dt.type(2.0)
    gx = cols * (two / dt.type(max(width - 1, 1))) - one
    gy = rows * (two / dt.type(max(height - 1, 1))) - one
    return gx, gy


def _unnormalise(g: np.ndarray, size: int) -> np.ndarray:
    dt = g.dtype
    return ((g + dt.type(1.0)) / dt.type(2.0)) * dt.type(size - 1)


def _taps(ix: np.ndarray, iy: np.ndarray, height: int, width: int):
    """The four taps of each position: (row, col, weight, inside) for nw, ne, sw, se."""
    x0 = np.floor(ix)
    y0 = np.floor(iy)
    x1 = x0 + 1
    y1 = y0 + 1
    taps = []
    for yy, xx, wy, wx in (
        (y0, x0, y1 - iy, x1 - ix),
        (y0, x1, y1 - iy, ix - x0),
        (y1, x0, iy - y0, x1 - ix),
        (y1, x1, iy - y0, ix - x0),
    ):
        inside = (xx >= 0) & (xx <= width - 1) & (yy >= 0) & (yy <= height - 1)
        taps.append((np.clip(yy, 0, height - 1).astype(np.int64), np.clip(xx, 0, width - 1).astype(np.int64), wy * wx, inside))
    return taps


def _positions(params, focal_baseline, height, width):
    gx, gy = _grid(params, focal_baseline, height, width)
    n, d, wk = gx.shape
    hk = gy.shape[0]
    ix = np.broadcast_to(_unnormalise(gx, width)[:, :, None, :], (n, d, hk, wk))
    iy = np.broadcast_to(_unnormalise(gy, height)[None, None, :, None], (n, d, hk, wk))
    if params["border"] == "upstream_cuda":
        keep = (ix >= 0) & (ix <= width - 1)
    elif params["border"] == "zeros_padding":
        keep = np.ones(ix.shape, dtype=bool)
    else:
        raise ValueError(f"unknown border rule {params['border']!r}")
    return ix, iy, keep


def forward(params: Dict, feat_left: np.ndarray, feat_right: np.ndarray, focal_baseline: np.ndarray) -> np.ndarray:
    n, c, h, w = feat_left.shape
    k = int(params["subsample"])
    left = feat_left[:, :, ::k, ::k][:, :, : h // k, : w // k]
    ix, iy, keep = _positions(params, focal_baseline, h, w)  # (N, D, H/k, W/k)
    d = ix.shape[1]
    nn = np.arange(n)[:, None, None, None]
    right = np.zeros((n, d, h // k, w // k, c), dtype=feat_right.dtype)
    right_nhwc = np.transpose(feat_right, (0, 2, 3, 1))  # (N, H, W, C)
    for yy, xx, wt, inside in _taps(ix, iy, h, w):
        wt = np.where(inside & keep, wt, 0)
        right = right + wt[..., None] * right_nhwc[nn, yy, xx]
    right = np.transpose(right, (0, 4, 1, 2, 3))  # (N, C, D, H/k, W/k)
    left = np.broadcast_to(left[:, :, None], (n, c, d, h // k, w // k))
    return np.concatenate([left, right], axis=1)


def backward(params: Dict, feat_left: np.ndarray, feat_right: np.ndarray, focal_baseline: np.ndarray, d_volume: np.ndarray):
    n, c, h, w = feat_left.shape
    k = int(params["subsample"])
    d_left = np.zeros_like(feat_left)
    d_left[:, :, ::k, ::k][:, :, : h // k, : w // k] += d_volume[:, :c].sum(axis=2)
    ix, iy, keep = _positions(params, focal_baseline, h, w)
    g = np.transpose(d_volume[:, c:], (0, 2, 3, 4, 1))  # (N, D, H/k, W/k, C)
    d_right = np.zeros((n, h, w, c), dtype=feat_right.dtype)
    nn = np.broadcast_to(np.arange(n)[:, None, None, None], ix.shape)
    for yy, xx, wt, inside in _taps(ix, iy, h, w):
        m = inside & keep
        np.add.at(d_right, (nn[m], yy[m], xx[m]), g[m] * wt[m][:, None])
    return d_left, np.ascontiguousarray(np.transpose(d_right, (0, 3, 1, 2)))
