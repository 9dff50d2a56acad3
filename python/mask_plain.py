"""Plain-f64 imitation-mask (Eq. 4's M_fg) with the point-in-box test as the authors'
code evaluates it (`check_pt_in_box3d` of roiaware_pool3d: shift the point by the box
centre, rotate by the heading, compare the local coordinates with half the sizes), written
to prove that the golden masks are promises any correct f64 implementation meets. Every
quantity is rounded the straightforward NumPy way: `np.cos`/`np.sin` (not the oracle's
libm), `local_x = dx*c + dy*s`, `local_y = -dx*s + dy*c`, whole-array broadcasting; the
oracle decides the same rule exactly, and the cells whose margin is below the error of
such an evaluation are its `f64_unstable`.

Cell points (`spec/imitation.md`): voxel centres `lo + (i + 0.5) * ((hi - lo) / n)`, or the
anchor grid `lo + i * ((hi - lo) / (n - 1))`. Rules: closed `|u| <= dx/2` (paper), strict
`|u| < dx/2 + margin` (upstream); heights `|z_k - z| <= dz/2` at voxel centres on 3D grids
under `inside_3d`, else the BEV mask repeated along Z. All-zero box rows are padding.

`wrong` switches in the wrong rules the tests must catch: "open" (`<` for the closed
rule's `<=`) and "swap" (dx and dy swapped).
"""

from __future__ import annotations

from typing import Any, Dict, Optional

import numpy as np


def cell_points(params: Dict[str, Any], axis: int, count: int) -> np.ndarray:
    lo, hi = params["range"][axis], params["range"][axis + 3]
    i = np.arange(count, dtype=np.float64)
    if params["positions"] == "voxel_centres":
        return lo + (i + 0.5) * ((hi - lo) / count)
    if count == 1:
        return np.array([lo])
    return lo + i * ((hi - lo) / (count - 1))


def _inside(local: np.ndarray, size: float, boundary, wrong: Optional[str]) -> np.ndarray:
    if boundary == "closed":
        if wrong == "open":
            return np.abs(local) < size / 2.0
        return np.abs(local) <= size / 2.0
    margin = boundary["strict_with_margin"]["margin"]
    return np.abs(local) < size / 2.0 + margin


def foreground_mask(params: Dict[str, Any], boxes: np.ndarray, wrong: Optional[str] = None) -> np.ndarray:
    grid = list(params["grid"])
    n = boxes.shape[0]
    ys = cell_points(params, 1, grid[-2])
    xs = cell_points(params, 0, grid[-1])
    py, px = np.meshgrid(ys, xs, indexing="ij")
    heights = len(grid) == 3 and params["height"] == "inside_3d"
    if heights:
        zs = cell_points({**params, "positions": "voxel_centres"}, 2, grid[0])
    mask = np.zeros([n] + grid)
    for s in range(n):
        for row in boxes[s]:
            if not np.any(row != 0.0):
                continue
            x, y, z, dx, dy, dz, h = (float(v) for v in row)
            if wrong == "swap":
                dx, dy = dy, dx
            c, si = np.cos(h), np.sin(h)
            sx, sy = px - x, py - y
            u = sx * c + sy * si
            v = -sx * si + sy * c
            bev = _inside(u, dx, params["boundary"], wrong) & _inside(v, dy, params["boundary"], wrong)
            if len(grid) == 2:
                mask[s][bev] = 1.0
            elif heights:
                for k, pz in enumerate(zs):
                    if abs(pz - z) <= dz / 2.0:
                        mask[s, k][bev] = 1.0
            else:
                mask[s][:, bev] = 1.0
    return mask
