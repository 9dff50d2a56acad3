#!/usr/bin/env python3
"""Speed beside the framework people compare with: the oracle in process (`liga_ref`,
float64) against the same computation in PyTorch float32 and float64, forward +
backward at the paper's size, on the same CPU, one thread each.

Run by hand (not in CI), after `pip install .` (or `maturin develop --release`) and
with PyTorch installed:

    python benches/compare_torch.py            # every op below, best of --repeat runs
    python benches/compare_torch.py --ops plane-sweep --repeat 1

Without torch it says so and exits 0 (nothing measured). Each op's PyTorch version is
written from its spec page with the framework's own building blocks (`grid_sample`,
`log_softmax`, autograd for the backward); before timing, its float32 results are
judged by `liga_ref.compare(..., precision="f32")` on the same inputs, so the timings
compare computations that agree (a PyTorch version that fails is reported, not timed).

Inputs: `liga_ref.inputs(op, params, size="paper", seed=0)`, the inputs `liga-ref
inputs --size paper` writes; the oracle's time includes handing NumPy arrays over and
back (what a Python user pays), torch's the conversion `torch.from_numpy` costs nothing.
"""

import argparse
import os
import platform
import sys
import time

# One thread everywhere, set before NumPy/torch start their pools.
for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import numpy as np  # noqa: E402

try:
    import torch
except ImportError:
    print("compare_torch: PyTorch is not installed; nothing measured (pip install torch, then run again).")
    sys.exit(0)

import liga_ref  # noqa: E402

torch.set_num_threads(1)
torch.set_num_interop_threads(1)


# --- Eq. 1: plane sweep (paper profile: zeros padding, k = 1) ------------------------------


def torch_plane_sweep(x, p, dtype):
    bins = p["depth_bins"]
    assert p["subsample"] == 1 and p["border"] == "zeros_padding", "written for the paper profile"
    left = torch.from_numpy(x["feat_left"]).to(dtype).requires_grad_(True)
    right = torch.from_numpy(x["feat_right"]).to(dtype).requires_grad_(True)
    fb = torch.from_numpy(x["focal_baseline"]).to(dtype)
    d_volume = torch.from_numpy(x["d_volume"]).to(dtype)
    n, c, h, w = left.shape
    levels = (torch.arange(bins["count"], dtype=dtype) + bins["offset"]) * bins["v_d"] + bins["z_min"]
    disparity = fb[:, None] / (levels[None, :] * p["feature_stride"])  # (N, D)
    cols = torch.arange(w, dtype=dtype)[None, None, :] - disparity[:, :, None]  # (N, D, W)
    gx = cols * (2.0 / (w - 1)) - 1.0
    gy = torch.arange(h, dtype=dtype) * (2.0 / (h - 1)) - 1.0
    d = levels.numel()
    grid = torch.stack(
        [gx[:, :, None, :].expand(n, d, h, w), gy[None, None, :, None].expand(n, d, h, w)], dim=-1
    ).reshape(n, d * h, w, 2)
    sampled = torch.nn.functional.grid_sample(right, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    volume = torch.cat([left[:, :, None].expand(n, c, d, h, w), sampled.reshape(n, c, d, h, w)], dim=1)
    d_left, d_right = torch.autograd.grad(volume, (left, right), d_volume)
    return {"volume": volume.detach(), "d_feat_left": d_left, "d_feat_right": d_right}


# --- Eq. 6: the depth loss, dense (every pixel's log-softmax, as a framework computes it) ----


def torch_depth_loss(x, p, dtype):
    bins = p["depth_bins"]
    assert p["target"]["kind"] == "bilinear", "written for the paper profile's bilinear target"
    cost = torch.from_numpy(x["cost"]).to(dtype).requires_grad_(True)
    gt = torch.from_numpy(x["depth_gt"]).to(dtype)
    levels = (torch.arange(bins["count"], dtype=dtype) + bins["offset"]) * bins["v_d"] + bins["z_min"]
    log_prob = torch.log_softmax(cost, dim=1)  # (N, D, H, W)
    valid = (gt > p["valid_min"]) & (gt < p["valid_max"])  # (N, H, W)
    lp = log_prob.permute(0, 2, 3, 1)[valid]  # (P, D)
    target = torch.clamp(1.0 - (levels[None, :] - gt[valid][:, None]).abs() / bins["v_d"], min=0.0)
    loss = -(target * lp).sum(dim=1).mean()
    (d_cost,) = torch.autograd.grad(loss, (cost,), torch.tensor(float(x["d_loss"]), dtype=dtype))
    return {"loss": loss.detach(), "num_valid": valid.sum().to(dtype), "d_cost": d_cost}


OPS = {
    "plane-sweep": torch_plane_sweep,
    "depth-loss": torch_depth_loss,
}


def best_of(repeat, f):
    times = []
    result = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = f()
        times.append(time.perf_counter() - t0)
    return min(times), result


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ops", nargs="*", default=list(OPS), help="ops to time (default: all of %(default)s)")
    ap.add_argument("--repeat", type=int, default=3, help="runs per measurement; the best is reported")
    ap.add_argument("--profile", default="paper")
    args = ap.parse_args()
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPU(s), "
        f"Python {platform.python_version()}, NumPy {np.__version__}, torch {torch.__version__}, "
        f"liga_ref {liga_ref.__version__}; one thread; {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}"
    )
    print(f"{'op':<16} {'liga_ref f64':>13} {'torch f32':>10} {'torch f64':>10} {'f32/liga':>9} {'f64/liga':>9}  torch f32 judged")
    for op in args.ops:
        p = liga_ref.params(op, args.profile)
        x = liga_ref.inputs(op, p, size="paper", seed=0)
        t_ref, _ = best_of(args.repeat, lambda: liga_ref.run(op, p, x))
        fn = OPS[op]
        t32, r32 = best_of(args.repeat, lambda: fn(x, p, torch.float32))
        t64, _ = best_of(args.repeat, lambda: fn(x, p, torch.float64))
        judged = liga_ref.compare(op, p, x, {k: v.numpy() for k, v in r32.items()}, precision="f32")
        verdict = "pass" if judged["passed"] else "FAIL (" + "; ".join(
            f"{t['name']}: {t['failed_elements']} element(s)" for t in judged["tensors"] if not t["passed"]
        ) + ")"
        print(f"{op:<16} {t_ref:>11.2f} s {t32:>8.2f} s {t64:>8.2f} s {t32 / t_ref:>8.2f}x {t64 / t_ref:>8.2f}x  {verdict}")


if __name__ == "__main__":
    main()
