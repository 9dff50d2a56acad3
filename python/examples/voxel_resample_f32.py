"""Eq. 2 (stereo space to the 3D volume) in float32, as a PyTorch port computes it with
`grid_sample`, and a broken twin. Paper profile (camera-frame grid, every voxel
counts): check it with `profile="paper"` (OPTIONS below).

`voxel_resample` follows spec/voxel_resample.md: the voxel centres
`origin + (i + 0.5) · size` (x fastest, layout `(n_z, n_y, n_x)`), their projection
`h = P · (x, y, z, 1)`, `u = h0/h2`, `v = h1/h2`, the camera depth `z`, the continuous
indices of each sampled tensor by its rule (`affine`, `bins`, `align_corners`),
zero-padded trilinear (V_st, P_st) and bilinear (F_sem) sampling with partial border
taps (what `grid_sample(..., padding_mode="zeros")` does), the output
`[V_st sample, F_sem sample · P_st sample]`, and the transposed scatter for the
backward (what autograd does for `grid_sample`), every operation in float32.

`voxel_resample_broken` drops the half-voxel offset of the centres
(`origin + i · size`): the whole volume is sampled half a voxel off.
"""

import numpy as np

F32 = np.float32
OPTIONS = {"profile": "paper"}


def _axis_index(rule, c, size):
    if "affine" in rule:
        r = rule["affine"]
        return (c - F32(r["origin"])) / F32(r["step"])
    r = rule["align_corners"]
    n = ((c - F32(r["lo"])) / (F32(r["hi"]) - F32(r["lo"]))) * F32(2) - F32(1)
    return ((n + F32(1)) / F32(2)) * F32(size - 1)


def _depth_index(rule, z, size):
    if "bins" in rule:
        b = rule["bins"]["levels"]
        return (z - F32(b["z_min"])) / F32(b["v_d"]) - F32(b["offset"])
    return _axis_index(rule, z, size)


def _taps(x, size):
    """The two taps of each position: (node, weight) pairs, weight 0 for a tap outside."""
    x0 = np.floor(x)
    out = []
    for node, w in ((x0, (x0 + F32(1)) - x), (x0 + F32(1), x - x0)):
        inside = (node >= 0) & (node <= size - 1)
        out.append((np.clip(node, 0, size - 1).astype(np.int64), np.where(inside, w, F32(0))))
    return out


def _stencil(indices, sizes):
    """Every tap of a separable linear stencil: (tuple of nodes, weight), first axis outermost."""
    stencils = [((), None)]
    for x, size in zip(indices, sizes):
        stencils = [(nodes + (n,), w if acc is None else acc * w) for nodes, acc in stencils for n, w in _taps(x, size)]
    return stencils


def _centres(grid, half=True):
    """Voxel centres in the camera frame, (M, 3), layout order (x fastest)."""
    nx, ny, nz = grid["shape"]
    off = F32(0.5) if half else F32(0)
    axes = [F32(grid["origin"][a]) + (np.arange(n, dtype=F32) + off) * F32(grid["voxel_size"][a]) for a, n in enumerate((nx, ny, nz))]
    z, y, x = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    pts = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=-1)
    if grid["frame"] == "camera":
        return pts
    return np.stack([-pts[:, 1], -pts[:, 2], pts[:, 0]], axis=-1)  # pseudo-LiDAR -> camera


def _resample(inputs, params, half=True):
    if params["validity"] != "all":
        raise NotImplementedError("this port follows the paper profile (validity 'all')")
    st = inputs["stereo_volume"].astype(F32)  # (N, C_st, D, H, W)
    sem = inputs["semantic_feature"].astype(F32)  # (N, C_sem, H, W)
    prob = inputs["depth_probability"].astype(F32)  # (N, D_p, H_p, W_p)
    proj = inputs["projection"].astype(F32)  # (N, 3, 4)
    grads = "d_volume_3d" in inputs
    g = inputs["d_volume_3d"].astype(F32) if grads else None
    n_batch, c_st = st.shape[:2]
    c_sem = sem.shape[1]
    nx, ny, nz = params["grid"]["shape"]
    pts = _centres(params["grid"], half)
    out = np.zeros((n_batch, c_st + c_sem, nz * ny * nx), dtype=F32)
    d_st, d_sem, d_prob = np.zeros_like(st), np.zeros_like(sem), np.zeros_like(prob)
    rs, rsem, rp = params["stereo"], params["semantic"], params["probability"]
    for n in range(n_batch):
        h = pts @ proj[n, :, :3].T + proj[n, :, 3]
        u, v, z = h[:, 0] / h[:, 2], h[:, 1] / h[:, 2], pts[:, 2]
        _, _, d_s, h_s, w_s = st.shape
        st_taps = _stencil(
            (_depth_index(rs["depth"], z, d_s), _axis_index(rs["v"], v, h_s), _axis_index(rs["u"], u, w_s)), (d_s, h_s, w_s)
        )
        sem_taps = _stencil((_axis_index(rsem["v"], v, sem.shape[2]), _axis_index(rsem["u"], u, sem.shape[3])), sem.shape[2:])
        _, d_p, h_p, w_p = prob.shape
        p_taps = _stencil(
            (_depth_index(rp["depth"], z, d_p), _axis_index(rp["v"], v, h_p), _axis_index(rp["u"], u, w_p)), (d_p, h_p, w_p)
        )
        s_st = sum(st[n][(slice(None),) + nodes] * w for nodes, w in st_taps)  # (C_st, M)
        f_s = sum(sem[n][(slice(None),) + nodes] * w for nodes, w in sem_taps)  # (C_sem, M)
        p_s = sum(prob[n][nodes] * w for nodes, w in p_taps)  # (M,)
        out[n, :c_st] = s_st
        out[n, c_st:] = f_s * p_s
        if grads:
            g_n = g[n].reshape(c_st + c_sem, -1)
            g_st, g_sem = g_n[:c_st], g_n[c_st:]
            for nodes, w in st_taps:
                np.add.at(d_st[n], (slice(None),) + nodes, g_st * w)
            for nodes, w in sem_taps:
                np.add.at(d_sem[n], (slice(None),) + nodes, (g_sem * p_s) * w)
            q = (g_sem * f_s).sum(axis=0)
            for nodes, w in p_taps:
                np.add.at(d_prob[n], nodes, q * w)
    result = {"volume_3d": out.reshape(n_batch, c_st + c_sem, nz, ny, nx)}
    if grads:
        result.update(d_stereo_volume=d_st, d_semantic_feature=d_sem, d_depth_probability=d_prob)
    return result


def voxel_resample(inputs, params):
    return _resample(inputs, params)


def voxel_resample_broken(inputs, params):
    """Voxel centres without the half-voxel offset."""
    return _resample(inputs, params, half=False)
