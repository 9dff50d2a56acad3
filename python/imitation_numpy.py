"""An independent, vectorised NumPy reading of Eq. 4 (LiDAR feature imitation).

Written from spec/imitation.md, not from the Rust code: einsum for the 1x1 convolution,
boolean masks, whole-array reductions (so its summation order differs from the oracle's).
Used by python/tests/test_imitation.py as a candidate for `liga-ref verify`.
"""

from __future__ import annotations

from typing import Dict, Optional, Tuple

import numpy as np


def _bcast(v: np.ndarray, ndim: int) -> np.ndarray:
    """(C,) -> (1, C, 1, ..., 1) for an array of rank ndim."""
    return v.reshape((1, -1) + (1,) * (ndim - 2))


def adapter_forward(relu: bool, feature, weight, bias) -> Tuple[np.ndarray, np.ndarray]:
    z = np.einsum("oi,ni...->no...", weight, feature) + _bcast(bias, feature.ndim)
    g = np.where(z > 0, z, 0.0) if relu else z
    return g, z


def adapter_backward(relu: bool, feature, weight, bias, d_out):
    _, z = adapter_forward(relu, feature, weight, bias)
    dz = np.where(z > 0, d_out, 0.0) if relu else d_out
    d_feature = np.einsum("oi,no...->ni...", weight, dz)
    n, o, i = dz.shape[0], dz.shape[1], feature.shape[1]
    d_weight = np.einsum("nos,nis->oi", dz.reshape(n, o, -1), feature.reshape(n, i, -1))
    axes = (0,) + tuple(range(2, dz.ndim))
    d_bias = dz.sum(axis=axes)
    return d_feature, d_weight, d_bias


def paper_scale(lidar: np.ndarray) -> np.ndarray:
    c = lidar.shape[1]
    per_channel = np.moveaxis(lidar, 1, 0).reshape(c, -1)
    nonzero = per_channel != 0
    counts = nonzero.sum(axis=1)
    sums = np.abs(per_channel).sum(axis=1)
    return np.where(counts > 0, sums / np.maximum(counts, 1), 1.0)


def positive_mask(lidar, fg):
    return fg * np.any(lidar != 0, axis=1)


def pair_loss(p: Dict, stereo, weight, bias, lidar, fg, scale: Optional[np.ndarray]):
    """Returns (loss, n_pos, positive mask, sigma, d_stereo, d_weight, d_bias) for d_loss = 1."""
    n, c = lidar.shape[0], lidar.shape[1]
    pos = positive_mask(lidar, fg)
    n_pos = float(pos.sum())
    sigma = paper_scale(lidar) if p["scale"] == "non_zero_mean_abs" else np.asarray(scale)
    g, _ = adapter_forward(p["relu"], stereo, weight, bias)
    r = (g - lidar / _bcast(sigma, lidar.ndim)) * pos[:, None]
    sq = (r * r).sum()
    if p["norm"] == "sum_of_squares":
        cell, a = sq, 2.0
    else:
        cell, a = 0.5 * sq / c, 1.0 / c
    normaliser = p["normaliser"]
    if normaliser == "positive_count":
        q = 0.0 if n_pos == 0 else 1.0 / n_pos
    else:
        q = 1.0 / max(n_pos, normaliser["clamped_count_over_batch"]["min_count"]) / n
    loss = cell * q
    d_g = a * q * r
    d_stereo, d_weight, d_bias = adapter_backward(p["relu"], stereo, weight, bias, d_g)
    return loss, n_pos, pos, sigma, d_stereo, d_weight, d_bias


def loss_op(params: Dict, inputs: Dict[str, np.ndarray], d_loss: float):
    outputs, gradients = {}, {}
    total = 0.0
    for pair in ("bev", "volume"):
        if f"stereo_{pair}" not in inputs:
            continue
        loss, n_pos, pos, sigma, ds, dw, db = pair_loss(
            params[pair],
            inputs[f"stereo_{pair}"],
            inputs[f"weight_{pair}"],
            inputs[f"bias_{pair}"],
            inputs[f"lidar_{pair}"],
            inputs[f"fg_mask_{pair}"],
            inputs.get(f"scale_{pair}"),
        )
        total += loss
        outputs.update({f"loss_{pair}": np.array(loss), f"n_pos_{pair}": np.array(n_pos), f"positive_mask_{pair}": pos, f"scale_used_{pair}": sigma})
        gradients.update({f"d_stereo_{pair}": d_loss * ds, f"d_weight_{pair}": d_loss * dw, f"d_bias_{pair}": d_loss * db})
    outputs["loss"] = np.array(total)
    return outputs, gradients


def cell_coordinates(params: Dict, axis: int, count: int) -> np.ndarray:
    lo, hi = params["range"][axis], params["range"][axis + 3]
    i = np.arange(count, dtype=np.float64)
    if params["positions"] == "voxel_centres":
        return lo + (i + 0.5) * ((hi - lo) / count)
    if count == 1:
        return np.array([lo])
    return lo + i * ((hi - lo) / (count - 1))


def voxel_heights(params: Dict, count: int) -> np.ndarray:
    lo, hi = params["range"][2], params["range"][5]
    return lo + (np.arange(count, dtype=np.float64) + 0.5) * ((hi - lo) / count)


def scale_update(params: Dict, scale, lidar, fg):
    pos = positive_mask(lidar, fg)
    n_pos = int(pos.sum())
    c = lidar.shape[1]
    if n_pos <= params["min_cells"]:
        return {"new_scale": scale.copy(), "batch_scale": np.zeros(c), "positive_cells": np.array(float(n_pos)), "updated": np.array(0.0)}
    batch = (np.abs(lidar) * pos[:, None]).reshape(lidar.shape[0], c, -1).sum(axis=(0, 2)) / n_pos
    m = params["momentum"]
    return {"new_scale": scale * m + batch * (1.0 - m), "batch_scale": batch, "positive_cells": np.array(float(n_pos)), "updated": np.array(1.0)}
