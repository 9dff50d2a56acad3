"""Eq. 6 (the depth loss, supp. Eq. S3) in float32, PyTorch style, and a broken twin.

`depth_loss` is a float32 port as it would be written with `torch.log_softmax`:
log-softmax over the depth axis, the target distribution p* of every pixel with valid
LiDAR depth (bilinear, hard-assigned, Gaussian or Laplacian, spec/depth_loss.md), the
loss averaged over the valid pixels, and the analytic backward
`d_cost = d_loss / N_gt · (Σp* · softmax − p*)` at valid pixels.

`depth_loss_broken` averages over every pixel instead of the valid ones (`mean()` over
the whole map, a common slip); it is right only when every pixel has ground truth.
"""

import numpy as np

F32 = np.float32


def _levels(bins):
    w = np.arange(bins["count"], dtype=F32)
    return (w + F32(bins["offset"])) * F32(bins["v_d"]) + F32(bins["z_min"])


def _softmax(a, axis):
    e = np.exp(a - a.max(axis=axis, keepdims=True))
    return e / e.sum(axis=axis, keepdims=True)


def _target(params, d_star):
    """p* for ground-truth depths d_star (P,): (P, D), float32."""
    d = _levels(params["depth_bins"])
    v_d = F32(params["depth_bins"]["v_d"])
    t = np.abs(d[None, :] - d_star[:, None])
    spec = params["target"]
    kind = spec["kind"]
    if kind == "bilinear":
        return np.maximum(F32(1) - t / v_d, F32(0))
    if kind == "hard_assigned":
        if spec["rule"] == "threshold":
            return (F32(1) - np.minimum(t / v_d, F32(1)) >= F32(0.5)).astype(F32)
        p = np.zeros_like(t)
        p[np.arange(len(d_star)), np.argmin(t, axis=1)] = 1
        return p
    if kind == "gaussian":
        a = F32(-0.5) * t * t / F32(spec["sigma"]) ** 2
    elif kind == "laplacian":
        a = -t / F32(spec["lambda"])
    else:
        raise ValueError(f"unknown target kind {kind!r}")
    if spec["normalisation"] == "sum":
        return _softmax(a, axis=1)
    e = np.exp(a)
    return e / np.maximum(e.sum(axis=1, keepdims=True), F32(1))


def _loss(inputs, params, average_over_all_pixels=False):
    cost = inputs["cost"].astype(F32)  # (N, D, H, W)
    gt = inputs["depth_gt"].astype(F32)  # (N, H, W)
    n, d, h, w = cost.shape
    valid = (gt > F32(params["valid_min"])) & (gt < F32(params["valid_max"]))
    logits = np.moveaxis(cost, 1, -1)[valid]  # (P, D)
    shifted = logits - logits.max(axis=1, keepdims=True)
    log_prob = shifted - np.log(np.exp(shifted).sum(axis=1, keepdims=True))
    p = _target(params, gt[valid])
    count = F32(n * h * w) if average_over_all_pixels else F32(valid.sum())
    per_pixel = -(p * log_prob).sum(axis=1)
    loss = per_pixel.sum(dtype=F32) / count if valid.any() else F32(0)
    out = {"loss": np.array(loss, dtype=F32), "num_valid": np.array(valid.sum(), dtype=F32)}
    if "d_loss" in inputs:
        g = np.zeros((n, h, w, d), dtype=F32)
        if valid.any():
            scale = F32(inputs["d_loss"]) / count
            g[valid] = scale * (p.sum(axis=1, keepdims=True) * np.exp(log_prob) - p)
        out["d_cost"] = np.moveaxis(g, -1, 1)
    return out


def depth_loss(inputs, params):
    return _loss(inputs, params)


def depth_loss_broken(inputs, params):
    """Averaged over every pixel, not over the pixels with ground truth."""
    return _loss(inputs, params, average_over_all_pixels=True)
