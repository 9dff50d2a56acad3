"""Float32 variants of the rotated IoU ops, the IoU loss and the BEV NMS (issue 15), for
`test_float32.py` (which collects `VARIANTS` and `RUNNERS` from this module).

Everything here is written from spec/iou3d.md, spec/box_coder.md and
spec/evaluation.md, not from the Rust: a float32 Sutherland–Hodgman clipper (box a's
rectangle clipped by b's four closed half-planes, corners relative to a's centre,
crossings interpolated from the two side values, every vertex remembering the line its
outgoing edge lies on), the shoelace area, and the gradient of the overlap by the
transport theorem — dA/dθ = Σ over the overlap's edges on a box's boundary of
length × (velocity of that boundary · outward normal) at the edge's midpoint (exact for
the affine velocity fields of a rectangle's parameters) — instead of the oracle's
backward through the crossings. Every scalar is a NumPy float32; results are written as
the float64 values of those float32 numbers.
"""

from __future__ import annotations

import numpy as np

F32 = np.float32
HALF = F32(0.5)
ZERO = F32(0.0)


def f32row(r):
    return [F32(v) for v in np.asarray(r, dtype=F32)]


# ---------------------------------------------------------------- the clipper


def rect(box, origin, clockwise=False, swap=False):
    """Corners (counter-clockwise from local (−dx/2, −dy/2)) relative to `origin`, and
    the box's sin, cos."""
    x, y, _, dx, dy, _, h = box
    if swap:
        dx, dy = dy, dx
    s, c = np.sin(h), np.cos(h)
    if clockwise:
        s = -s
    cx, cy = x - origin[0], y - origin[1]
    hx, hy = dx * HALF, dy * HALF
    local = [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
    return [(cx + (u * c - v * s), cy + (u * s + v * c)) for u, v in local], s, c


def side(q, q2, p):
    """cross(q2 − q, p − q): >= 0 inside the closed half-plane left of q → q2."""
    return (q2[0] - q[0]) * (p[1] - q[1]) - (q2[1] - q[1]) * (p[0] - q[0])


def clip(ca, cb):
    """Overlap polygon of a (corners ca) and b (cb), counter-clockwise: a list of
    (point, line) where `line` is ("a", i) or ("b", j), the boundary line that the edge
    leaving the point lies on."""
    poly = [(ca[k], ("a", k)) for k in range(4)]
    for j in range(4):
        q, q2 = cb[j], cb[(j + 1) % 4]
        if not poly:
            break
        sides = [side(q, q2, p) for p, _ in poly]
        out = []
        n = len(poly)
        for k in range(n):
            (p, line), (pn, _) = poly[k], poly[(k + 1) % n]
            sp, sq = sides[k], sides[(k + 1) % n]
            if sp >= ZERO:
                out.append((p, line if not (sp == ZERO and sq < ZERO) else ("b", j)))
            if (sp > ZERO and sq < ZERO) or (sp < ZERO and sq > ZERO):
                t = sp / (sp - sq)
                x = (p[0] + t * (pn[0] - p[0]), p[1] + t * (pn[1] - p[1]))
                out.append((x, ("b", j) if sp > ZERO else line))
        poly = out
    return poly if len(poly) >= 3 else []


def shoelace(poly):
    n = len(poly)
    twice = ZERO
    for k in range(n):
        (p, _), (q, _) = poly[k], poly[(k + 1) % n]
        twice = twice + (p[0] * q[1] - p[1] * q[0])
    return twice * HALF


def area_gradient(poly, box, origin, which, s, c):
    """∂A/∂box (7, zeros at z and dz) by the transport theorem over the overlap's edges
    on `box`'s boundary (`which` = "a" or "b")."""
    g = [ZERO] * 7
    x, y, _, dx, dy, _, _ = box
    cx, cy = x - origin[0], y - origin[1]
    n = len(poly)
    for k in range(n):
        (p, line), (q, _) = poly[k], poly[(k + 1) % n]
        if line[0] != which:
            continue
        ex, ey = q[0] - p[0], q[1] - p[1]
        length = np.sqrt(ex * ex + ey * ey)
        if length == ZERO:
            continue
        nx, ny = ey / length, -ex / length  # outward for a counter-clockwise polygon
        mx, my = (p[0] + q[0]) * HALF - cx, (p[1] + q[1]) * HALF - cy
        u, v = mx * c + my * s, -mx * s + my * c
        vel = {
            0: (F32(1), ZERO),
            1: (ZERO, F32(1)),
            3: ((u / dx) * c, (u / dx) * s),
            4: (-(v / dy) * s, (v / dy) * c),
            6: (-u * s - v * c, u * c - v * s),
        }
        for m, (wx, wy) in vel.items():
            g[m] = g[m] + length * (wx * nx + wy * ny)
    return g


def iou_and_grad(a, b, floor, want_grad=True, clockwise=False, swap=False, z_bottom=False):
    """IoU_3d(a, b), BEV overlap, height overlap and the gradients (7), (7), float32."""
    a, b = f32row(a), f32row(b)
    floor = F32(floor)
    origin = (a[0], a[1])
    ca, sa, c_a = rect(a, origin, clockwise, swap)
    cb, sb, c_b = rect(b, origin, clockwise, swap)
    poly = clip(ca, cb)
    area = max(shoelace(poly), ZERO) if poly else ZERO
    if z_bottom:
        ta, ba, tb, bb = a[2] + a[5], a[2], b[2] + b[5], b[2]
    else:
        ta, ba, tb, bb = a[2] + a[5] * HALF, a[2] - a[5] * HALF, b[2] + b[5] * HALF, b[2] - b[5] * HALF
    h = max(min(ta, tb) - max(ba, bb), ZERO)
    va, vb = a[3] * a[4] * a[5], b[3] * b[4] * b[5]
    inter = area * h
    union = va + vb - inter
    den = max(union, floor)
    iou = min(inter / den, F32(1))
    if not want_grad:
        return iou, area, h, None, None
    ga, gb = [ZERO] * 7, [ZERO] * 7
    if inter > ZERO:
        da = area_gradient(poly, a, origin, "a", sa, c_a)
        db = area_gradient(poly, b, origin, "b", sb, c_b)
        # Height: ties go to a (a's face bounds the overlap).
        top_a, bot_a = ta <= tb, ba >= bb
        dh_a, dh_b = [ZERO] * 7, [ZERO] * 7
        dh_a[2] = F32(top_a) - F32(bot_a)
        dh_a[5] = HALF * F32(top_a) + HALF * F32(bot_a)
        dh_b[2] = F32(not top_a) - F32(not bot_a)
        dh_b[5] = HALF * F32(not top_a) + HALF * F32(not bot_a)
        for g, d_area, d_h, bx, mine in ((ga, da, dh_a, a, True), (gb, db, dh_b, b, False)):
            d_i = [d_area[m] * h + area * d_h[m] for m in range(7)]
            d_v = [ZERO, ZERO, ZERO, bx[4] * bx[5], bx[3] * bx[5], bx[3] * bx[4], ZERO]
            for m in range(7):
                if union < floor:
                    g[m] = d_i[m] / floor
                else:
                    g[m] = d_i[m] / union + inter * (d_i[m] - d_v[m]) / (union * union)
    return iou, area, h, ga, gb


# ---------------------------------------------------------------- iou3d ops


def kinked(a, b, floor):
    """The spec's kink rule in float32 ("Kinks": one factor touching while the others
    overlap, or tied end points while all overlap, or the union at the floor)."""
    a, b = f32row(a), f32row(b)
    ta, ba, tb, bb = a[2] + a[5] * HALF, a[2] - a[5] * HALF, b[2] + b[5] * HALF, b[2] - b[5] * HALF
    h_arg = min(ta, tb) - max(ba, bb)
    h_tie = ta == tb or ba == bb
    if a[6] == b[6]:
        s, c = np.sin(a[6]), np.cos(a[6])
        ddx, ddy = b[0] - a[0], b[1] - a[1]
        du, dv = ddx * c + ddy * s, -ddx * s + ddy * c
        axes = []
        for d, ea, eb in ((du, a[3] * HALF, b[3] * HALF), (dv, a[4] * HALF, b[4] * HALF)):
            hi_a, lo_a, hi_b, lo_b = ea, -ea, d + eb, d - eb
            axes.append((min(hi_a, hi_b) - max(lo_a, lo_b), hi_a == hi_b or lo_a == lo_b))
        axes.append((h_arg, h_tie))
    else:
        _, area, *_ = iou_and_grad(a, b, floor, want_grad=False)
        axes = [(area if area > ZERO else F32(-1), False), (h_arg, h_tie)]
    if any(arg < ZERO for arg, _ in axes):
        return False
    touching = sum(arg == ZERO for arg, _ in axes)
    if touching == 1:
        return True
    if touching == 0 and any(t for _, t in axes):
        return True
    iou, area, h, *_ = iou_and_grad(a, b, floor, want_grad=False)
    va, vb = a[3] * a[4] * a[5], b[3] * b[4] * b[5]
    return bool(area * h > ZERO and va + vb - area * h == F32(floor))


VARIANT_KW = {
    "correct": {},
    "heading_clockwise": {"clockwise": True},
    "dx_dy_swapped": {"swap": True},
    "z_bottom_centre": {"z_bottom": True},
}


def elementwise_variant(name):
    kw = VARIANT_KW[name]

    def run(fixture):
        results = []
        for group, case in fixture.cases():
            floor = group.params["union_floor"]
            A, B = case.inputs["boxes_a"], case.inputs["boxes_b"]
            n = A.shape[0]
            out = {k: np.zeros(n, dtype=F32) for k in ("iou", "bev_overlap", "height_overlap", "nondifferentiable")}
            da, db = np.zeros((n, 7), dtype=F32), np.zeros((n, 7), dtype=F32)
            d = case.cotangents.get("d_iou")
            for i in range(n):
                iou, area, h, ga, gb = iou_and_grad(A[i], B[i], floor, d is not None, **kw)
                out["iou"][i], out["bev_overlap"][i], out["height_overlap"][i] = iou, area, h
                out["nondifferentiable"][i] = F32(kinked(A[i], B[i], floor))
                if d is not None:
                    w = F32(d[i])
                    da[i] = [w * g for g in ga]
                    db[i] = [w * g for g in gb]
            r = {"id": case.id, "outputs": out}
            if d is not None:
                r["gradients"] = {"d_boxes_a": da, "d_boxes_b": db}
            results.append(r)
        return results

    return run


def pairwise_variant(name):
    kw = VARIANT_KW[name]

    def run(fixture):
        results = []
        for group, case in fixture.cases():
            floor = group.params["union_floor"]
            A, B = case.inputs["boxes_a"], case.inputs["boxes_b"]
            n, m = A.shape[0], B.shape[0]
            iou = np.zeros((n, m), dtype=F32)
            da, db = np.zeros((n, 7), dtype=F32), np.zeros((m, 7), dtype=F32)
            d = case.cotangents.get("d_iou")
            for i in range(n):
                for j in range(m):
                    v, _, _, ga, gb = iou_and_grad(A[i], B[j], floor, d is not None, **kw)
                    iou[i, j] = v
                    if d is not None:
                        w = F32(d[i, j])
                        da[i] += np.array([w * g for g in ga], dtype=F32)
                        db[j] += np.array([w * g for g in gb], dtype=F32)
            r = {"id": case.id, "outputs": {"iou": iou}}
            if d is not None:
                r["gradients"] = {"d_boxes_a": da, "d_boxes_b": db}
            results.append(r)
        return results

    return run


VARIANTS = [
    ("iou3d_pairwise", "correct", "float32 Sutherland-Hodgman clipper + transport-theorem gradient (python/tests/f32_iou.py)"),
    ("iou3d_pairwise", "heading_clockwise", "corners rotated clockwise by the heading"),
    ("iou3d_pairwise", "dx_dy_swapped", "dx taken along the box's y axis, dy along x"),
    ("iou3d_pairwise", "z_bottom_centre", "z read as the bottom face (KITTI camera convention) instead of the centre"),
    ("iou3d_elementwise", "correct", "float32 Sutherland-Hodgman clipper + transport-theorem gradient (python/tests/f32_iou.py)"),
    ("iou3d_elementwise", "heading_clockwise", "corners rotated clockwise by the heading"),
    ("iou3d_elementwise", "dx_dy_swapped", "dx taken along the box's y axis, dy along x"),
    ("iou3d_elementwise", "z_bottom_centre", "z read as the bottom face (KITTI camera convention) instead of the centre"),
]

RUNNERS = {
    "iou3d_pairwise": pairwise_variant,
    "iou3d_elementwise": elementwise_variant,
}


# ---------------------------------------------------------------- the IoU loss (Eq. S2)

HALF_PI = F32(np.pi / 2)


def decode_f32(coder, t, a, linear_sizes=False):
    """spec/box_coder.md's decoder in float32: the decoded canonical box (7) and its
    Jacobian ∂box/∂code (7 × 7)."""
    t, a = f32row(t), f32row(a)
    jac = np.zeros((7, 7), dtype=F32)
    size = (lambda tk, ak: (F32(1) + tk) * ak) if linear_sizes else (lambda tk, ak: np.exp(tk) * ak)
    dsize = (lambda tk, ak: ak) if linear_sizes else (lambda tk, ak: np.exp(tk) * ak)
    if coder["frame"] == "camera":
        x, y, z, dx, dy, dz, h = a
        ac = [-y, -(z - dz * HALF), x, dy, dx, dz, -h - HALF_PI]
        d_a = np.sqrt(ac[4] * ac[4] + ac[3] * ac[3])
        c = [t[0] * d_a + ac[0], t[1] * ac[5] + ac[1], t[2] * d_a + ac[2],
             size(t[3], ac[3]), size(t[4], ac[4]), size(t[5], ac[5]), t[6] + ac[6]]
        box = [c[2], -c[0], -c[1] + c[5] * HALF, c[4], c[3], c[5], -(c[6] + HALF_PI)]
        jac[0, 2] = d_a
        jac[1, 0] = -d_a
        jac[2, 1] = -ac[5]
        jac[2, 5] = dsize(t[5], ac[5]) * HALF
        jac[3, 4] = dsize(t[4], ac[4])
        jac[4, 3] = dsize(t[3], ac[3])
        jac[5, 5] = dsize(t[5], ac[5])
        jac[6, 6] = F32(-1)
        return box, jac
    d_a = np.sqrt(a[3] * a[3] + a[4] * a[4])
    box = [t[0] * d_a + a[0], t[1] * d_a + a[1], t[2] * a[5] + a[2],
           size(t[3], a[3]), size(t[4], a[4]), size(t[5], a[5]), t[6] + a[6]]
    jac[0, 0] = d_a
    jac[1, 1] = d_a
    jac[2, 2] = a[5]
    for k in range(3, 6):
        jac[k, k] = dsize(t[k], a[k])
    jac[6, 6] = F32(1)
    return box, jac


def loss_variant(name):
    def run(fixture):
        results = []
        for group, case in fixture.cases():
            coder, floor = group.params["coder"], group.params["iou"]["union_floor"]
            step = F32(group.params["fd_step"])
            T, A, G = case.inputs["deltas"], case.inputs["anchors"], case.inputs["gt_boxes"]
            W = case.inputs["weights"].astype(F32)
            n = T.shape[0]
            loss, iou = np.zeros(n, dtype=F32), np.zeros(n, dtype=F32)
            pred = np.zeros((n, 7), dtype=F32)
            dd, dfd = np.zeros((n, 7), dtype=F32), np.zeros((n, 7), dtype=F32)
            d = case.cotangents.get("d_loss")
            for i in range(n):
                box, jac = decode_f32(coder, T[i], A[i], linear_sizes=name == "linear_size_decode")
                pred[i] = box
                v, _, _, ga, _ = iou_and_grad(box, G[i], floor, d is not None)
                iou[i] = v
                w = F32(1) if name == "unweighted" else W[i]
                loss[i] = w * (F32(1) - v)
                if d is None:
                    continue
                c = -w * F32(d[i])
                if name == "gradient_sign":
                    c = -c
                d_box = np.array([c * g for g in ga], dtype=F32)
                dd[i] = jac.T @ d_box
                # Upstream: central differences of the IoU in the decoded parameters.
                fd = np.zeros(7, dtype=F32)
                for k in range(7):
                    plus, minus = list(box), list(box)
                    plus[k] = plus[k] + step
                    minus[k] = minus[k] - step
                    up = iou_and_grad(plus, G[i], floor, False)[0]
                    down = iou_and_grad(minus, G[i], floor, False)[0]
                    fd[k] = (up - down) / (F32(2) * step)
                dfd[i] = jac.T @ (c * fd)
            r = {"id": case.id, "outputs": {"loss": loss, "iou": iou, "pred_boxes": pred}}
            if d is not None:
                r["gradients"] = {"d_deltas": dd, "d_deltas_upstream_fd": dfd}
            results.append(r)
        return results

    return run


VARIANTS += [
    ("iou_loss", "correct", "float32 decoder (spec/box_coder.md) + the float32 clipper of the iou3d rows; upstream's float32 central difference, step 1e-3"),
    ("iou_loss", "unweighted", "the anchor weights left out (loss 1 − IoU)"),
    ("iou_loss", "gradient_sign", "the exact gradient of +IoU instead of 1 − IoU (sign flipped)"),
    ("iou_loss", "linear_size_decode", "sizes decoded as (1 + t) a instead of exp(t) a"),
]
RUNNERS["iou_loss"] = loss_variant


# ---------------------------------------------------------------- BEV NMS


def bev_iou_f32(a, b, floor, ignore_heading=False):
    a, b = f32row(a), f32row(b)
    if ignore_heading:
        a[6], b[6] = ZERO, ZERO
    origin = (a[0], a[1])
    ca, _, _ = rect(a, origin)
    cb, _, _ = rect(b, origin)
    poly = clip(ca, cb)
    inter = max(shoelace(poly), ZERO) if poly else ZERO
    union = a[3] * a[4] + b[3] * b[4] - inter
    return inter / max(union, F32(floor))


def nms_variant(name):
    def run(fixture):
        results = []
        for group, case in fixture.cases():
            p = group.params
            boxes, scores = case.inputs["boxes"], case.inputs["scores"].astype(F32)
            thresh, iou_t = F32(p["score_thresh"]), F32(p["iou_thresh"])
            idx, lab, sco = [], [], []
            for k in range(scores.shape[1]):
                s = scores[:, k]
                if name == "score_strict_gt":
                    cand = [i for i in range(len(s)) if s[i] > thresh]
                else:
                    cand = [i for i in range(len(s)) if s[i] >= thresh]
                if name == "ties_by_higher_index":
                    cand.sort(key=lambda i: (-s[i], -i))
                else:
                    cand.sort(key=lambda i: (-s[i], i))
                cand = cand[: p["pre_max_size"]]
                kept = []
                for i in cand:
                    if len(kept) >= p["post_max_size"]:
                        break
                    if not any(bev_iou_f32(boxes[j], boxes[i], p["union_floor"], name == "ignore_heading") > iou_t for j in kept):
                        kept.append(i)
                idx += kept
                lab += [k + 1] * len(kept)
                sco += [s[i] for i in kept]
            outputs = {
                "kept_index": np.array(idx, dtype=F32),
                "kept_label": np.array(lab, dtype=F32),
                "kept_score": np.array(sco, dtype=F32),
            }
            results.append({"id": case.id, "outputs": outputs})
        return results

    return run


VARIANTS += [
    ("nms_bev", "correct", "float32 greedy NMS (spec/evaluation.md) over the float32 clipper of the iou3d rows"),
    ("nms_bev", "score_strict_gt", "candidates need score > score_thresh instead of >="),
    ("nms_bev", "ties_by_higher_index", "equal scores ordered by descending index"),
    ("nms_bev", "ignore_heading", "axis-aligned BEV IoU (headings ignored)"),
]
RUNNERS["nms_bev"] = nms_variant
