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


# ---------------------------------------------------------------- Eq. 2, voxel resampling


def centres_camera_f32(grid):
    """Voxel centres (n_z, n_y, n_x, 3), camera frame, float32 (spec/voxel_resample.md,
    "The equation": origin + (i + 0.5) * size per axis; LiDAR (x, y, z) -> camera (-y, -z, x))."""
    axes = [F32(grid["origin"][a]) + (np.arange(grid["shape"][a], dtype=F32) + F32(0.5)) * F32(grid["voxel_size"][a]) for a in range(3)]
    z, y, x = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    if grid["frame"] == "camera":
        return np.stack([x, y, z], axis=-1)
    return np.stack([-y, -z, x], axis=-1)


def index_f32(rule, c, size, convention):
    """"Index rules, exactly" in float32; `convention` "pixel_centres" is the wrong
    grid_sample(align_corners=False) reading (and Affine indices half a node lower)."""
    if "affine" in rule:
        r = rule["affine"]
        i = (c - F32(r["origin"])) / F32(r["step"])
        return i - F32(0.5) if convention == "pixel_centres" else i
    if "bins" in rule:
        b = rule["bins"]["levels"]
        return (c - F32(b["z_min"])) / F32(b["v_d"]) - F32(b["offset"])
    r = rule["align_corners"]
    n = ((c - F32(r["lo"])) / (F32(r["hi"]) - F32(r["lo"]))) * F32(2) - F32(1)
    if convention == "pixel_centres":
        return ((n + F32(1)) * F32(size) - F32(1)) / F32(2)
    return ((n + F32(1)) / F32(2)) * F32(size - 1)


def validity_f32(rule, u, v, z):
    if rule == "all":
        return np.ones(u.shape, dtype=bool)
    r = rule["upstream"]
    zn = ((z - F32(r["z_lo"])) / (F32(r["z_hi"]) - F32(r["z_lo"]))) * F32(2) - F32(1)
    return (u >= 0) & (u <= F32(r["width"])) & (v >= 0) & (v <= F32(r["height"])) & (zn >= -1) & (zn <= 1)


def axis_taps_f32(x, size, padding):
    """Per sample: two (node, weight, present) taps, "Sampling rule" (zero padding with
    partial border values); padding "border" clamps the nodes instead (the wrong rule),
    "constant" zeroes every sample outside [0, size - 1] (SciPy's mode='constant')."""
    x0 = np.floor(x)
    taps = []
    for node, w in ((x0, (x0 + F32(1)) - x), (x0 + F32(1), x - x0)):
        present = (node >= 0) & (node <= size - 1)
        if padding == "border":
            present = np.ones_like(present)
        if padding == "constant":
            present = present & (x >= 0) & (x <= size - 1)
        idx = np.clip(node, 0, size - 1).astype(np.int64)
        taps.append((idx, np.where(present, w, F32(0)).astype(F32)))
    return taps


def trilinear_weights(indices, dims, padding):
    """Offsets and weights (w_x * w_y) * w_z of a 3-axis (or (w_x * w_y) of a 2-axis) stencil."""
    per_axis = [axis_taps_f32(x, n, padding) for x, n in zip(indices, dims)]
    combos = [[]]
    for taps in per_axis:
        combos = [c + [t] for c in combos for t in taps]
    out = []
    for combo in combos:
        off = np.zeros(indices[0].shape, dtype=np.int64)
        for (idx, _), n in zip(combo, dims):
            off = off * n + idx
        ws = [w for _, w in combo][::-1]  # innermost (x) first
        w = ws[0]
        for extra in ws[1:]:
            w = w * extra
        out.append((off, w))
    return out


def read(stencil, data):
    acc = np.zeros(stencil[0][0].shape, dtype=F32)
    for off, w in stencil:
        acc = acc + data[off] * w
    return acc


def scatter(stencil, target, g):
    for off, w in stencil:
        np.add.at(target, off, g * w)


def voxel_resample_numpy(params, i, g, convention="corners", padding="zeros", shift=0.0, detach_probability=False):
    v_st, f_sem, p_st, proj = i["stereo_volume"], i["semantic_feature"], i["depth_probability"], i["projection"]
    g_vol = g["d_volume_3d"]
    n, c_st, d_st, h_st, w_st = v_st.shape
    _, c_sem, h_sem, w_sem = f_sem.shape
    _, d_p, h_p, w_p = p_st.shape
    pts = centres_camera_f32(params["grid"])
    cells = pts.shape[:3]
    out = np.zeros((n, c_st + c_sem) + cells, dtype=F32)
    projected = np.zeros((n,) + cells + (3,), dtype=F32)
    valid = np.zeros((n,) + cells, dtype=F32)
    d_st = np.zeros_like(v_st)
    d_sem = np.zeros_like(f_sem)
    d_p = np.zeros_like(p_st)
    st, sem, pr = params["stereo"], params["semantic"], params["probability"]
    for b in range(n):
        h = pts @ proj[b][:, :3].T + proj[b][:, 3]
        u, v, z = h[..., 0] / h[..., 2], h[..., 1] / h[..., 2], pts[..., 2]
        projected[b] = np.stack([u, v, z], axis=-1)
        ok = validity_f32(params["validity"], u, v, z)
        valid[b] = ok
        uo, vo, zo = u[ok], v[ok], z[ok]
        s = F32(shift)
        ix = lambda rule, c, size: index_f32(rule, c, size, convention) + s  # noqa: E731
        s_st = trilinear_weights([ix(st["depth"], zo, d_st.shape[2]), ix(st["v"], vo, h_st), ix(st["u"], uo, w_st)], (v_st.shape[2], h_st, w_st), padding)
        s_sem = trilinear_weights([ix(sem["v"], vo, h_sem), ix(sem["u"], uo, w_sem)], (h_sem, w_sem), padding)
        s_p = trilinear_weights([ix(pr["depth"], zo, d_p.shape[1]), ix(pr["v"], vo, h_p), ix(pr["u"], uo, w_p)], (d_p.shape[1], h_p, w_p), padding)
        p_s = read(s_p, p_st[b].ravel())
        d_ps = np.zeros(p_s.shape, dtype=F32)
        for c in range(c_st):
            out[b, c][ok] = read(s_st, v_st[b, c].ravel())
            flat = d_st[b, c].reshape(-1)
            scatter(s_st, flat, g_vol[b, c][ok])
            d_st[b, c] = flat.reshape(d_st[b, c].shape)
        for c in range(c_sem):
            f_s = read(s_sem, f_sem[b, c].ravel())
            out[b, c_st + c][ok] = f_s * p_s
            gc = g_vol[b, c_st + c][ok]
            flat = d_sem[b, c].reshape(-1)
            scatter(s_sem, flat, gc * p_s)
            d_sem[b, c] = flat.reshape(d_sem[b, c].shape)
            d_ps = d_ps + gc * f_s
        if not detach_probability:
            flat = d_p[b].reshape(-1)
            scatter(s_p, flat, d_ps)
            d_p[b] = flat.reshape(d_p[b].shape)
    return {"volume_3d": out, "projected": projected, "valid": valid}, {"d_stereo_volume": d_st, "d_semantic_feature": d_sem, "d_depth_probability": d_p}


def voxel_resample_variant(name):
    options = {
        "correct": {},
        "border_padding": {"padding": "border"},
        "outside_is_zero": {"padding": "constant"},
        "pixel_centres": {"convention": "pixel_centres"},
        "index_shift_1e-3": {"shift": 1e-3},
        "detached_probability": {"detach_probability": True},
    }[name]

    def run(fixture):
        results = []
        for group, case in fixture.cases():
            outputs, gradients = voxel_resample_numpy(group.params, f32(case.inputs), f32(case.cotangents), **options)
            assert all(t.dtype == F32 for t in list(outputs.values()) + list(gradients.values())), "the variant must stay float32"
            results.append({"id": case.id, "outputs": outputs, "gradients": gradients})
        return results

    return run


# ---------------------------------------------------------------- depth estimates (S4)


def depth_levels_f32(bins, offset=None):
    """d(w) = (w + offset) v_d + z_min in float32 (spec/notation.md)."""
    off = bins["offset"] if offset is None else offset
    return (np.arange(bins["count"], dtype=F32) + F32(off)) * F32(bins["v_d"]) + F32(bins["z_min"])


def local_window_f32(params, row, rule, ties="first", shift_inside=False):
    """[lo, hi] of spec/depth_loss.md, "Depth estimates": best_sum takes the first start
    maximising the 5-sum (summed in order), centred_on_argmax the first argmax and a window
    truncated at the ends. Wrong options: the last maximum on ties; a centred window
    shifted inside instead of truncated."""
    k, d = params["window"], len(row)
    if rule == "best_sum":
        sums = np.zeros(d - k + 1, dtype=F32)
        for o in range(k):
            sums = sums + row[o : o + d - k + 1]
        lo = int(np.argmax(sums)) if ties == "first" else int(len(sums) - 1 - np.argmax(sums[::-1]))
        return lo, lo + k - 1
    c = int(np.argmax(row)) if ties == "first" else int(d - 1 - np.argmax(row[::-1]))
    lo, hi = max(c - k // 2, 0), min(c + k // 2, d - 1)
    if shift_inside:
        lo = min(max(c - k // 2, 0), d - k)
        hi = lo + k - 1
    return lo, hi


def depth_estimate_numpy(params, cost, g, rule=None, ties="first", shift_inside=False, offset=None):
    n, d, h, w = cost.shape
    rule = rule or params["window_rule"]
    depths = depth_levels_f32(params["depth_bins"], offset)
    p = softmax_f32(cost, axis=1)
    glob = np.einsum("ndhw,d->nhw", p, depths)
    pix = np.moveaxis(p, 1, -1).reshape(-1, d)
    loc = np.zeros(len(pix), dtype=F32)
    start = np.zeros(len(pix), dtype=F32)
    for i, row in enumerate(pix):
        lo, hi = local_window_f32(params, row, rule, ties, shift_inside)
        loc[i] = (depths[lo : hi + 1] * row[lo : hi + 1]).sum() / row[lo : hi + 1].sum()
        start[i] = lo
    a = g[:, None] * depths[None, :, None, None]
    d_cost = p * (a - (p * a).sum(axis=1, keepdims=True))
    outputs = {"depth_global": glob, "depth_local": loc.reshape(n, h, w), "window_start": start.reshape(n, h, w)}
    return outputs, {"d_cost": d_cost}


def depth_estimate_variant(name):
    def run(fixture):
        results = []
        for group, case in fixture.cases():
            prm = group.params
            opts = {
                "correct": {},
                "other_window_rule": {"rule": {"best_sum": "centred_on_argmax", "centred_on_argmax": "best_sum"}[prm["window_rule"]]},
                "last_maximum_on_ties": {"ties": "last"},
                "centred_window_shifted_inside": {"shift_inside": prm["window_rule"] == "centred_on_argmax"},
                "other_level_offset": {"offset": 0.5 - prm["depth_bins"]["offset"]},
            }[name]
            i, g = f32(case.inputs), f32(case.cotangents)
            outputs, gradients = depth_estimate_numpy(prm, i["cost"], g["d_depth_global"], **opts)
            assert all(t.dtype == F32 for t in list(outputs.values()) + list(gradients.values())), "the variant must stay float32"
            results.append({"id": case.id, "outputs": outputs, "gradients": gradients})
        return results

    return run


# ---------------------------------------------------------------- depth metrics (Table 4)

THRESHOLDS = (0.2, 0.4, 0.8, 1.6)


def stats_f32(errors, rule, below=False):
    """[count, median, frac > tau...] in float32 (after python/tests/test_depth_loss.py,
    `stats`); the wrong `below` counts e < tau (Table 4's header read literally)."""
    if len(errors) == 0:
        return np.zeros(6, dtype=F32)
    srt = np.sort(errors)
    med = np.median(errors) if rule == "mean" else srt[(len(errors) - 1) // 2]
    n = F32(len(errors))
    fr = [F32(np.count_nonzero(errors < F32(t) if below else errors > F32(t))) / n for t in THRESHOLDS]
    return np.array([n, med] + fr, dtype=F32)


def depth_metrics_numpy(prm, pred, gt, ids, rule=None, min_points=None, below=False, closed=False):
    rule = rule or prm["median"]
    min_points = min_points or prm["box_min_points"]
    n = gt.shape[0]
    num_boxes = int(ids.max())
    all_stats = np.zeros((n, 6), dtype=F32)
    fg_stats = np.zeros((n, 6), dtype=F32)
    box_stats = np.zeros((n, num_boxes, 8), dtype=F32)
    counted = []
    lo, hi = F32(prm["valid_min"]), F32(prm["valid_max"])
    for s in range(n):
        valid = ((gt[s] >= lo) & (gt[s] <= hi)) if closed else ((gt[s] > lo) & (gt[s] < hi))
        err = np.abs(pred[s] - gt[s])
        all_stats[s] = stats_f32(err[valid], rule, below)
        fg = valid & (ids[s] > 0)
        fg_stats[s] = stats_f32(err[fg], rule, below)
        for b in range(num_boxes):
            m = fg & (ids[s] == b + 1)
            box_stats[s, b, 0] = m.sum()
            if m.sum() < min_points:
                continue
            st = stats_f32(err[m], rule, below)
            dist = stats_f32(gt[s][m], rule)[1]
            box_stats[s, b, 1:] = np.concatenate([[F32(1), dist], st[1:]])
            counted.append(st[1:])
    mean = np.zeros(6, dtype=F32)
    mean[0] = len(counted)
    if counted:
        mean[1:] = np.mean(np.array(counted, dtype=F32), axis=0, dtype=F32)
    return {"all_stats": all_stats, "fg_stats": fg_stats, "box_stats": box_stats, "box_mean": mean}


def depth_metrics_variant(name):
    def run(fixture):
        results = []
        for group, case in fixture.cases():
            prm = group.params
            opts = {
                "correct": {},
                "other_median_rule": {"rule": {"mean": "lower", "lower": "mean"}[prm["median"]]},
                "other_box_rule": {"min_points": 11 - prm["box_min_points"]},
                "fraction_below_threshold": {"below": True},
                "closed_validity": {"closed": True},
            }[name]
            i = f32(case.inputs)
            outputs = depth_metrics_numpy(prm, i["depth_pred"], i["depth_gt"], i["box_id"], **opts)
            assert all(t.dtype == F32 for t in outputs.values()), "the variant must stay float32"
            results.append({"id": case.id, "outputs": outputs, "gradients": {}})
        return results

    return run


VARIANTS = [
    ("prob_volume", "correct", "separable align_corners=True weights (python/tests/f32_stereo_depth.py) and a max-shifted softmax in float32"),
    ("prob_volume", "align_corners_false", "upsampled with PyTorch's default align_corners=False"),
    ("prob_volume", "no_max_shift", "softmax without subtracting the per-pixel maximum (exp overflows in float32)"),
    ("prob_volume", "softmax_over_height", "softmax over the height axis instead of depth"),
    ("voxel_resample", "correct", "centres, projection, index rules and zero-padded stencils in NumPy float32 (python/tests/f32_stereo_depth.py)"),
    ("voxel_resample", "border_padding", "grid_sample padding_mode='border' (edge nodes repeated) instead of zeros"),
    ("voxel_resample", "outside_is_zero", "samples outside [0, size - 1] read 0 (SciPy mode='constant': no partial border values)"),
    ("voxel_resample", "pixel_centres", "align_corners=False indexing (Affine indices half a node lower)"),
    ("voxel_resample", "index_shift_1e-3", "every sample index + 1e-3 node"),
    ("voxel_resample", "detached_probability", "no gradient to P_st (upstream's detach) where the oracle gives the true one"),
    ("depth_estimate", "correct", "softmax, soft-argmins and window rules in NumPy float32 (after python/tests/test_depth_loss.py)"),
    ("depth_estimate", "other_window_rule", "best_sum and centred_on_argmax swapped (the other profile's window)"),
    ("depth_estimate", "last_maximum_on_ties", "the last maximal level or window start on exact ties instead of the first"),
    ("depth_estimate", "centred_window_shifted_inside", "the centred window shifted inside at the first and last levels instead of truncated"),
    ("depth_estimate", "other_level_offset", "levels d(w) with the other profile's offset (0 and 0.5 swapped: half an interval)"),
    ("depth_metrics", "correct", "the NumPy statistics of python/tests/test_depth_loss.py in float32"),
    ("depth_metrics", "other_median_rule", "median of an even count: lower and mean swapped (the other profile's rule)"),
    ("depth_metrics", "other_box_rule", "boxes counted from 6 valid pixels instead of 5, and vice versa"),
    ("depth_metrics", "fraction_below_threshold", "fractions of e < tau (Table 4's header read literally) instead of e > tau"),
    ("depth_metrics", "closed_validity", "valid_min <= d* <= valid_max instead of the open interval"),
]

RUNNERS = {
    "prob_volume": prob_volume_variant,
    "voxel_resample": voxel_resample_variant,
    "depth_estimate": depth_estimate_variant,
    "depth_metrics": depth_metrics_variant,
}
