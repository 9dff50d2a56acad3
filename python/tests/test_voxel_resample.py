"""Eq. 2 and its neighbours from the outside, with code nobody on this team wrote.

* Trilinear / bilinear sampling: SciPy's `ndimage.map_coordinates(order=1,
  mode='grid-constant', cval=0)` (zero padding with partial border values, as
  `grid_sample`) must reproduce `volume_3d` of every golden case to 1e-12 relative.
  The voxel centres, frames, projections and index rules are recomputed here in NumPy
  from the case parameters (and checked against the fixture's `projected`).
* The probability volume: `ndimage.zoom(order=1, grid_mode=False)` (corner-aligned,
  i.e. align_corners=True) and `scipy.special.softmax`.
* The BEV: NumPy reshape + mean.

SciPy has no gradients: the backward is checked in Rust (finite differences, adjoint).
"""

import numpy as np
import pytest
from scipy import ndimage, special

from liga_ref_fixtures import load_suite

RTOL = 1e-12
ATOL = 1e-14


def fixture(fixtures_dir, op):
    (f,) = [f for f in load_suite(fixtures_dir) if f.op == op]
    return f


def centres_camera(grid):
    """Voxel centres (n_z, n_y, n_x, 3) in the camera frame."""
    axes = [grid["origin"][a] + (np.arange(grid["shape"][a]) + 0.5) * grid["voxel_size"][a] for a in range(3)]
    z, y, x = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    if grid["frame"] == "camera":
        return np.stack([x, y, z], axis=-1)
    # pseudo-LiDAR (x fwd, y left, z up) -> camera (x right, y down, z fwd)
    return np.stack([-y, -z, x], axis=-1)


def project(p, pts):
    h = pts @ p[:, :3].T + p[:, 3]
    return h[..., 0] / h[..., 2], h[..., 1] / h[..., 2], pts[..., 2]


def axis_index(rule, c, size):
    if "affine" in rule:
        r = rule["affine"]
        return (c - r["origin"]) / r["step"]
    r = rule["align_corners"]
    n = ((c - r["lo"]) / (r["hi"] - r["lo"])) * 2.0 - 1.0
    return ((n + 1.0) / 2.0) * (size - 1)


def depth_index(rule, z, size):
    if "bins" in rule:
        b = rule["bins"]["levels"]
        return (z - b["z_min"]) / b["v_d"] - b["offset"]
    return axis_index(rule, z, size)


def validity(rule, u, v, z):
    if rule == "all":
        return np.ones_like(u, dtype=bool)
    r = rule["upstream"]
    zn = ((z - r["z_lo"]) / (r["z_hi"] - r["z_lo"])) * 2.0 - 1.0
    return (u >= 0) & (u <= r["width"]) & (v >= 0) & (v <= r["height"]) & (zn >= -1) & (zn <= 1)


def sample(volume, coords):
    """Zero-padded linear interpolation of `volume` at `coords` (one row per axis)."""
    return ndimage.map_coordinates(volume, coords, order=1, mode="grid-constant", cval=0.0, prefilter=False)


def scipy_volume_3d(params, inputs):
    v_st, f_sem, p_st, proj = inputs["stereo_volume"], inputs["semantic_feature"], inputs["depth_probability"], inputs["projection"]
    n, c_st, d_st, h_st, w_st = v_st.shape
    _, c_sem, h_sem, w_sem = f_sem.shape
    _, d_p, h_p, w_p = p_st.shape
    pts = centres_camera(params["grid"])
    cells = pts.shape[:3]
    out = np.zeros((n, c_st + c_sem) + cells)
    projected = np.zeros((n,) + cells + (3,))
    for b in range(n):
        u, v, z = project(proj[b], pts)
        projected[b] = np.stack([u, v, z], axis=-1)
        ok = validity(params["validity"], u, v, z)
        st, sem, pr = params["stereo"], params["semantic"], params["probability"]
        cs = np.stack([depth_index(st["depth"], z, d_st), axis_index(st["v"], v, h_st), axis_index(st["u"], u, w_st)]).reshape(3, -1)
        cf = np.stack([axis_index(sem["v"], v, h_sem), axis_index(sem["u"], u, w_sem)]).reshape(2, -1)
        cp = np.stack([depth_index(pr["depth"], z, d_p), axis_index(pr["v"], v, h_p), axis_index(pr["u"], u, w_p)]).reshape(3, -1)
        p_s = sample(p_st[b], cp).reshape(cells)
        for c in range(c_st):
            out[b, c] = np.where(ok, sample(v_st[b, c], cs).reshape(cells), 0.0)
        for c in range(c_sem):
            out[b, c_st + c] = np.where(ok, sample(f_sem[b, c], cf).reshape(cells) * p_s, 0.0)
    return out, projected


def voxel_cases(fixtures_dir):
    return list(fixture(fixtures_dir, "voxel_resample").cases())


def test_scipy_map_coordinates_reproduces_every_voxel_resample_case(fixtures_dir):
    cases = voxel_cases(fixtures_dir)
    assert len(cases) >= 7
    for group, case in cases:
        got, projected = scipy_volume_3d(group.params, case.inputs)
        np.testing.assert_allclose(projected, case.outputs["projected"], rtol=RTOL, atol=ATOL, err_msg=case.name)
        expected = case.outputs["volume_3d"]
        assert got.shape == expected.shape, case.name
        scale = np.abs(expected).max()
        np.testing.assert_allclose(got, expected, rtol=RTOL, atol=ATOL * max(scale, 1.0), err_msg=case.name)


def test_validity_masks_match(fixtures_dir):
    for group, case in voxel_cases(fixtures_dir):
        u, v, z = np.moveaxis(case.outputs["projected"], -1, 0)
        ok = validity(group.params["validity"], u, v, z)
        np.testing.assert_array_equal(ok.astype(float), case.outputs["valid"], err_msg=case.name)
    flagged = [c for _, c in voxel_cases(fixtures_dir) if "validity_limit" in c.flags]
    assert flagged and all(c.outputs["valid"].any() and not c.outputs["valid"].all() for c in flagged)


def test_mode_constant_would_not_do(fixtures_dir):
    """The partial border values matter: SciPy's 'constant' mode drops them and must
    disagree on a case flagged border_partial (so the check above can fail)."""
    group, case = next((g, c) for g, c in voxel_cases(fixtures_dir) if c.name == "paper_feature_intrinsics_stride4")
    v_st = case.inputs["stereo_volume"][0, 0]
    pts = centres_camera(group.params["grid"])
    u, v, z = project(case.inputs["projection"][0], pts)
    st = group.params["stereo"]
    cs = np.stack([depth_index(st["depth"], z, v_st.shape[0]), axis_index(st["v"], v, v_st.shape[1]), axis_index(st["u"], u, v_st.shape[2])]).reshape(3, -1)
    constant = ndimage.map_coordinates(v_st, cs, order=1, mode="constant", cval=0.0).reshape(pts.shape[:3])
    assert not np.allclose(constant, case.outputs["volume_3d"][0, 0], rtol=RTOL, atol=1e-9)


def test_scipy_zoom_and_softmax_reproduce_the_probability_volume(fixtures_dir):
    for group, case in fixture(fixtures_dir, "prob_volume").cases():
        cost = case.inputs["cost"]
        sd, sh, sw = group.params["scale"]
        up = np.stack([ndimage.zoom(c, (sd, sh, sw), order=1, mode="nearest", grid_mode=False, prefilter=False) for c in cost])
        np.testing.assert_allclose(up, case.outputs["upsampled_cost"], rtol=RTOL, atol=ATOL, err_msg=case.name)
        prob = special.softmax(up, axis=1)
        np.testing.assert_allclose(prob, case.outputs["depth_probability"], rtol=1e-12, atol=1e-15, err_msg=case.name)


def test_numpy_reshape_reproduces_the_bev(fixtures_dir):
    for group, case in fixture(fixtures_dir, "bev").cases():
        vol = case.inputs["volume"]
        axis, f = group.params["vertical_axis"], group.params["factor"]
        v = np.moveaxis(vol, axis, 2)
        n, c, h = v.shape[:3]
        hp = h // f
        pooled = v[:, :, : hp * f].reshape(n, c, hp, f, *v.shape[3:]).mean(axis=3)
        bev = pooled.reshape(n, c * hp, *v.shape[3:])
        np.testing.assert_allclose(bev, case.outputs["bev"], rtol=1e-15, atol=1e-15, err_msg=case.name)
        # The transpose: each pooled cell's gradient spread evenly, dropped rows zero.
        g = case.cotangents["d_bev"].reshape(n, c, hp, *v.shape[3:]) / f
        d = np.zeros_like(v)
        d[:, :, : hp * f] = np.repeat(g, f, axis=2)
        np.testing.assert_allclose(np.moveaxis(d, 2, axis), case.gradients["d_volume"], rtol=1e-15, atol=1e-15, err_msg=case.name)


def sample_indices(params, inputs, b):
    """Per sampled tensor: (indices (axes, n_z, n_y, n_x), extents) of sample b, valid voxels only."""
    v_st, f_sem, p_st = inputs["stereo_volume"], inputs["semantic_feature"], inputs["depth_probability"]
    u, v, z = project(inputs["projection"][b], centres_camera(params["grid"]))
    ok = validity(params["validity"], u, v, z)
    st, sem, pr = params["stereo"], params["semantic"], params["probability"]
    d_st, h_st, w_st = v_st.shape[2:]
    h_sem, w_sem = f_sem.shape[2:]
    d_p, h_p, w_p = p_st.shape[1:]
    return [
        (np.stack([depth_index(st["depth"], z, d_st), axis_index(st["v"], v, h_st), axis_index(st["u"], u, w_st)])[:, ok], (d_st, h_st, w_st)),
        (np.stack([axis_index(sem["v"], v, h_sem), axis_index(sem["u"], u, w_sem)])[:, ok], (h_sem, w_sem)),
        (np.stack([depth_index(pr["depth"], z, d_p), axis_index(pr["v"], v, h_p), axis_index(pr["u"], u, w_p)])[:, ok], (d_p, h_p, w_p)),
    ]


def test_voxel_case_flags_hold(fixtures_dir):
    """Each geometric flag a case carries is true of its sample positions."""
    for group, case in voxel_cases(fixtures_dir):
        found = set()
        for b in range(case.inputs["projection"].shape[0]):
            for idx, extents in sample_indices(group.params, case.inputs, b):
                for axis, size in enumerate(extents):
                    x = idx[axis]
                    if np.any(((x > -1) & (x < 0)) | ((x > size - 1) & (x < size))):
                        found.add("border_partial")
                    if np.any((x <= -1) | (x >= size)):
                        found.add("outside")
                    if np.any(x == np.round(x)):
                        found.add("integer_position")
                inside = np.all([(idx[a] >= 0) & (idx[a] <= s - 1) for a, s in enumerate(extents)], axis=0)
                if np.any(np.all(idx == np.round(idx), axis=0) & inside):
                    found.add("node_exact")
                if len(extents) == 3:
                    found.update({"first_depth_bin"} if np.any(idx[0] == 0) else set())
                    found.update({"last_depth_bin"} if np.any(idx[0] == extents[0] - 1) else set())
        for flag in ("border_partial", "outside", "integer_position", "node_exact", "first_depth_bin", "last_depth_bin"):
            if flag in case.flags:
                assert flag in found, (case.name, flag)
