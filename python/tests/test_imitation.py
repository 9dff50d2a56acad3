"""Eq. 4 (LiDAR feature imitation) from the outside.

* Shapely decides point-in-rectangle for every cell of every mask fixture (cells within
  1e-9 m of a box edge, where the answer is decided by rounding, are counted, not
  compared), with the heights rule applied in NumPy.
* An independent vectorised NumPy reading of the loss, the adapter and the running-scale
  step (python/imitation_numpy.py) is judged by `liga-ref verify`, and a perturbed copy
  must be rejected.
* SciPy's finite differences (`scipy.optimize.approx_fprime`) of the NumPy loss agree
  with the fixture gradients for the adapter parameters.
"""

import copy

import numpy as np
import pytest
from scipy.optimize import approx_fprime

import imitation_numpy as im
from liga_ref_fixtures import load_suite, write_candidate

shapely = pytest.importorskip("shapely")
from shapely.geometry import Point, Polygon  # noqa: E402

EDGE_BAND = 1e-9


def fixture(fixtures_dir, op):
    (f,) = [f for f in load_suite(fixtures_dir) if f.op == op]
    return f


def rectangle(b, margin=0.0):
    x, y, _, dx, dy, _, h = b
    hx, hy = dx / 2 + margin, dy / 2 + margin
    c, s = np.cos(h), np.sin(h)
    corners = [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
    return Polygon([(x + u * c - v * s, y + u * s + v * c) for u, v in corners])


def shapely_mask(params, boxes):
    """(mask, ambiguous) from Shapely; ambiguous cells are within EDGE_BAND of an edge."""
    grid = params["grid"]
    (z_count, y_count, x_count) = grid if len(grid) == 3 else (None, *grid)
    xs = im.cell_coordinates(params, 0, x_count)
    ys = im.cell_coordinates(params, 1, y_count)
    layers = z_count or 1
    heights = im.voxel_heights(params, z_count) if (z_count and params["height"] == "inside_3d") else None
    boundary = params["boundary"]
    margin = 0.0 if boundary == "closed" else boundary["strict_with_margin"]["margin"]
    n = boxes.shape[0]
    mask = np.zeros((n, layers, y_count, x_count))
    ambiguous = 0
    for s in range(n):
        for b in boxes[s]:
            if not np.any(b != 0):
                continue  # padding row
            poly = rectangle(b, margin)
            edge = poly.exterior
            for j, py in enumerate(ys):
                for i, px in enumerate(xs):
                    p = Point(px, py)
                    if edge.distance(p) < EDGE_BAND:
                        ambiguous += 1
                        inside_bev = None
                    else:
                        inside_bev = poly.covers(p) if boundary == "closed" else poly.contains(p)
                    for k in range(layers):
                        if heights is not None and not abs(heights[k] - b[2]) <= b[5] / 2:
                            continue
                        if inside_bev is None:
                            mask[s, k, j, i] = np.nan if mask[s, k, j, i] == 0 else mask[s, k, j, i]
                        elif inside_bev:
                            mask[s, k, j, i] = 1.0
    shape = [n] + list(grid)
    return mask.reshape(shape), ambiguous


def test_masks_agree_with_shapely(fixtures_dir):
    f = fixture(fixtures_dir, "imitation_mask")
    total_ambiguous = 0
    for group, case in f.cases():
        got, ambiguous = shapely_mask(group.params, case.inputs["boxes"])
        expected = case.outputs["fg_mask"]
        decided = ~np.isnan(got)
        np.testing.assert_array_equal(got[decided], expected[decided], err_msg=case.name)
        # Cell points on an edge are ambiguous for Shapely only without a margin (the
        # upstream margin moves the decision 1e-5 m away from them).
        boundary = group.params["boundary"]
        no_margin = boundary == "closed" or boundary["strict_with_margin"]["margin"] == 0.0
        edge_case = any(flag in case.flags for flag in ("edge_exact", "rotated_45"))
        assert (ambiguous > 0) == (edge_case and no_margin), (case.name, ambiguous)
        total_ambiguous += ambiguous
    assert total_ambiguous > 0


def mask_numpy(params, boxes):
    """The mask by the spec's local-coordinate rule, vectorised (a verify candidate)."""
    grid = params["grid"]
    (z_count, y_count, x_count) = grid if len(grid) == 3 else (None, *grid)
    xs = im.cell_coordinates(params, 0, x_count)
    ys = im.cell_coordinates(params, 1, y_count)
    px, py = np.meshgrid(xs, ys)
    layers = z_count or 1
    heights = im.voxel_heights(params, z_count) if (z_count and params["height"] == "inside_3d") else None
    out = np.zeros((boxes.shape[0], layers, y_count, x_count))
    for s in range(boxes.shape[0]):
        for b in boxes[s]:
            if not np.any(b != 0):
                continue
            c, sn = np.cos(b[6]), np.sin(b[6])
            ddx, ddy = px - b[0], py - b[1]
            u, v = ddx * c + ddy * sn, -(ddx * sn) + ddy * c
            if params["boundary"] == "closed":
                bev = (np.abs(u) <= b[3] / 2) & (np.abs(v) <= b[4] / 2)
            else:
                m = params["boundary"]["strict_with_margin"]["margin"]
                bev = (np.abs(u) < b[3] / 2 + m) & (np.abs(v) < b[4] / 2 + m)
            for k in range(layers):
                if heights is None or abs(heights[k] - b[2]) <= b[5] / 2:
                    out[s, k] = np.maximum(out[s, k], bev)
    return out.reshape([boxes.shape[0]] + list(grid))


def candidates(fixtures_dir):
    results = {}
    f = fixture(fixtures_dir, "imitation")
    results["imitation"] = [
        dict(zip(("outputs", "gradients"), im.loss_op(g.params, c.inputs, float(c.cotangents["d_loss"]))), id=c.id)
        for g, c in f.cases()
    ]
    f = fixture(fixtures_dir, "imitation_adapter")
    rows = []
    for g, c in f.cases():
        i = c.inputs
        out, _ = im.adapter_forward(g.params["relu"], i["feature"], i["weight"], i["bias"])
        df, dw, db = im.adapter_backward(g.params["relu"], i["feature"], i["weight"], i["bias"], c.cotangents["d_adapted"])
        rows.append({"id": c.id, "outputs": {"adapted": out}, "gradients": {"d_feature": df, "d_weight": dw, "d_bias": db}})
    results["imitation_adapter"] = rows
    f = fixture(fixtures_dir, "imitation_mask")
    results["imitation_mask"] = [
        {"id": c.id, "outputs": {"fg_mask": mask_numpy(g.params, c.inputs["boxes"])}, "gradients": {}} for g, c in f.cases()
    ]
    f = fixture(fixtures_dir, "imitation_scale_update")
    results["imitation_scale_update"] = [
        {"id": c.id, "outputs": im.scale_update(g.params, c.inputs["scale"], c.inputs["lidar"], c.inputs["fg_mask"]), "gradients": {}}
        for g, c in f.cases()
    ]
    return results


OPS = ["imitation", "imitation_adapter", "imitation_mask", "imitation_scale_update"]


def test_verify_accepts_the_numpy_candidates(fixtures_dir, tmp_path, run_liga_ref):
    results = candidates(fixtures_dir)
    for op in OPS:
        write_candidate(tmp_path, op, "numpy vectorised (python/imitation_numpy.py)", results[op])
    args = ["verify", "--candidate", str(tmp_path)]
    for op in OPS:
        args += ["--op", op]
    done = run_liga_ref(*args)
    assert done.returncode == 0, done.stdout + done.stderr
    n = sum(sum(1 for _ in fixture(fixtures_dir, op).cases()) for op in OPS)
    assert f"{n} of {n} cases passed" in done.stdout, done.stdout


def test_verify_rejects_a_perturbed_loss_gradient(fixtures_dir, tmp_path, run_liga_ref):
    results = copy.deepcopy(candidates(fixtures_dir)["imitation"])
    g = results[0]["gradients"]["d_weight_bev"]
    g[0, 0] *= 1 + 1e-7
    write_candidate(tmp_path, "imitation", "perturbed", results)
    done = run_liga_ref("verify", "--candidate", str(tmp_path), "--op", "imitation")
    assert done.returncode == 1, done.stdout + done.stderr


def test_scipy_finite_differences_match_the_fixture_adapter_gradients(fixtures_dir):
    f = fixture(fixtures_dir, "imitation")
    checked = 0
    for group, case in f.cases():
        i = case.inputs
        for pair in ("bev", "volume"):
            if f"stereo_{pair}" not in i:
                continue
            p = group.params[pair]
            w0, b0 = i[f"weight_{pair}"], i[f"bias_{pair}"]
            args = (i[f"stereo_{pair}"], i[f"lidar_{pair}"], i[f"fg_mask_{pair}"], i.get(f"scale_{pair}"))

            def loss(theta):
                w = theta[: w0.size].reshape(w0.shape)
                b = theta[w0.size :]
                return im.pair_loss(p, args[0], w, b, args[1], args[2], args[3])[0]

            theta = np.concatenate([w0.ravel(), b0])
            numeric = approx_fprime(theta, loss, 1e-7)
            expected = np.concatenate([case.gradients[f"d_weight_{pair}"].ravel(), case.gradients[f"d_bias_{pair}"]])
            np.testing.assert_allclose(numeric, expected, atol=1e-5, rtol=1e-4, err_msg=f"{case.name} {pair}")
            checked += 1
    assert checked >= 10
