"""A vectorised rotated BEV IoU for paper-size scenes: Shapely 2 (GEOS) polygon clipping of
every anchor-box pair whose bounding rectangles overlap, in world coordinates, evaluated
in plain f64 — the straightforward evaluation a new implementation would write. It is
`head3d_numpy.rotated_bev_iou` (one Shapely call per pair) made fast enough for the
518,400 anchors of the paper grid; python/tests/test_independent_paper_size.py judges it
with `liga-ref compare`.
"""

from __future__ import annotations

import numpy as np
import shapely


def bev_corners(boxes: np.ndarray) -> np.ndarray:
    """(N, 4, 2) corners of [x, y, z, dx, dy, dz, heading] boxes, counter-clockwise."""
    b = np.asarray(boxes, dtype=float)
    c, s = np.cos(b[:, 6]), np.sin(b[:, 6])
    hx, hy = b[:, 3] / 2, b[:, 4] / 2
    local = np.array([(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)])
    u = local[None, :, 0] * hx[:, None]
    v = local[None, :, 1] * hy[:, None]
    x = b[:, None, 0] + (u * c[:, None] - v * s[:, None])
    y = b[:, None, 1] + (u * s[:, None] + v * c[:, None])
    return np.stack([x, y], axis=-1)


def rotated_bev_iou(anchors: np.ndarray, gts: np.ndarray) -> np.ndarray:
    """(A, G) rotated BEV IoU A / (dx_a dy_a + dx_g dy_g - A), A the Shapely overlap."""
    out = np.zeros((len(anchors), len(gts)))
    if len(anchors) == 0 or len(gts) == 0:
        return out
    ca, cg = bev_corners(anchors), bev_corners(gts)
    lo_a, hi_a = ca.min(axis=1), ca.max(axis=1)
    lo_g, hi_g = cg.min(axis=1), cg.max(axis=1)
    pg = shapely.polygons(cg)
    hits = []
    for j in range(len(gts)):
        hit = np.flatnonzero(
            (lo_a[:, 0] < hi_g[j, 0]) & (lo_g[j, 0] < hi_a[:, 0]) & (lo_a[:, 1] < hi_g[j, 1]) & (lo_g[j, 1] < hi_a[:, 1])
        )
        hits.append(hit)
    used = np.unique(np.concatenate(hits)) if hits else np.zeros(0, dtype=int)
    pa = np.empty(len(anchors), dtype=object)
    if len(used):
        pa[used] = shapely.polygons(ca[used])
    for j, hit in enumerate(hits):
        if len(hit) == 0:
            continue
        area = shapely.area(shapely.intersection(pa[hit], pg[j]))
        union = anchors[hit, 3] * anchors[hit, 4] + gts[j, 3] * gts[j, 4] - area
        iou = np.where(area > 0, np.minimum(area / np.where(area > 0, union, 1.0), 1.0), 0.0)
        out[hit, j] = iou
    return out
