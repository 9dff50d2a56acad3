"""The rotated 3D IoU (supp. Eq. S2) in float32, as a CUDA/PyTorch port computes it,
and a broken twin.

`rotated_iou` follows the float32 computation spec/iou3d.md models: box b's BEV
rectangle, in coordinates relative to box a's centre, clipped by box a's four edges
(Sutherland-Hodgman), the shoelace area, the height overlap, and
`I / max(U, union_floor)`, every operation in float32. Forward only (the IoU loss's
gradient would come from autograd): check it with `forward_only=True`.

`nondifferentiable` (1 where the IoU has a kink) is reported as 0: a float32
implementation cannot decide the exact ties a kink needs, and float32 mode exempts
every pair within float32's error of one (spec/iou3d.md, "Decisions").

`rotated_iou_broken` forgets to subtract the intersection from the union
(`U = V_a + V_b`), so every overlapping pair comes out too small.
"""

import numpy as np

F32 = np.float32


def _corners(cx, cy, dx, dy, heading):
    c, s = np.cos(heading), np.sin(heading)
    hx, hy = dx / F32(2), dy / F32(2)
    local = ((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy))  # counter-clockwise
    return [(cx + u * c - v * s, cy + u * s + v * c) for u, v in local]


def _clip(poly, a, b):
    """The part of the polygon on the left of the directed line a -> b."""
    out = []
    ex, ey = b[0] - a[0], b[1] - a[1]
    for i, p in enumerate(poly):
        q = poly[(i + 1) % len(poly)]
        sp = ex * (p[1] - a[1]) - ey * (p[0] - a[0])
        sq = ex * (q[1] - a[1]) - ey * (q[0] - a[0])
        if sp >= 0:
            out.append(p)
        if (sp >= 0) != (sq >= 0):
            t = sp / (sp - sq)
            out.append((p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])))
    return out


def _area(poly):
    s = F32(0)
    for i, p in enumerate(poly):
        q = poly[(i + 1) % len(poly)]
        s += p[0] * q[1] - p[1] * q[0]
    return abs(s) / F32(2)


def _iou(inputs, params, subtract_intersection=True):
    a_all = inputs["boxes_a"].astype(F32)
    b_all = inputs["boxes_b"].astype(F32)
    floor = F32(params["union_floor"])
    n = a_all.shape[0]
    iou, bev, height = (np.zeros(n, dtype=F32) for _ in range(3))
    for i in range(n):
        a, b = a_all[i], b_all[i]
        ca = _corners(F32(0), F32(0), a[3], a[4], a[6])
        poly = _corners(b[0] - a[0], b[1] - a[1], b[3], b[4], b[6])
        for k in range(4):
            if not poly:
                break
            poly = _clip(poly, ca[k], ca[(k + 1) % 4])
        area = _area(poly) if len(poly) >= 3 else F32(0)
        top = min(a[2] + a[5] / F32(2), b[2] + b[5] / F32(2))
        bottom = max(a[2] - a[5] / F32(2), b[2] - b[5] / F32(2))
        h = max(top - bottom, F32(0))
        inter = area * h
        union = a[3] * a[4] * a[5] + b[3] * b[4] * b[5]
        if subtract_intersection:
            union = union - inter
        iou[i] = inter / max(union, floor)
        bev[i], height[i] = area, h
    return {"iou": iou, "bev_overlap": bev, "height_overlap": height, "nondifferentiable": np.zeros(n, dtype=np.int64)}


def rotated_iou(inputs, params):
    return _iou(inputs, params)


def rotated_iou_broken(inputs, params):
    """The union without the intersection subtracted."""
    return _iou(inputs, params, subtract_intersection=False)
