"""Eq. 6 / S3, Eq. S4 and Table 4 from the outside.

The depth loss is recomputed from the golden inputs with NumPy and
`scipy.special.log_softmax` / `scipy.special.softmax` (code nobody on this team wrote),
written independently of the Rust module from the spec page `spec/depth_loss.md`, and
must match the fixtures to 1e-12 relative. The soft-argmin estimates and the metrics are
recomputed with NumPy (`np.median` for the paper's even-count rule), and
`liga-ref verify` judges the NumPy loss as a candidate.
"""

import numpy as np
import pytest
from scipy.special import log_softmax, softmax

from liga_ref_fixtures import load_suite, write_candidate

LOSS_RTOL = 1e-12


def fixture_of(fixtures_dir, op):
    (fixture,) = [f for f in load_suite(fixtures_dir) if f.op == op]
    return fixture


def levels(bins, dtype=np.float64):
    w = np.arange(bins["count"], dtype=dtype)
    return (w + bins["offset"]) * bins["v_d"] + bins["z_min"]


def target(params, d_star):
    """p* for a 1-D array of ground-truth depths: (P, D), in d_star's dtype."""
    d = levels(params["depth_bins"], d_star.dtype)
    v_d = params["depth_bins"]["v_d"]
    t = np.abs(d[None, :] - d_star[:, None])
    spec = params["target"]
    kind = spec["kind"]
    if kind == "bilinear":
        return np.maximum(1.0 - t / v_d, 0.0)
    if kind == "hard_assigned":
        if spec["rule"] == "threshold":
            return (1.0 - np.minimum(t / v_d, 1.0) >= 0.5).astype(np.float64)
        p = np.zeros_like(t)
        p[np.arange(len(d_star)), np.argmin(t, axis=1)] = 1.0  # first minimum on ties
        return p
    if kind == "gaussian":
        a = -0.5 * t**2 / spec["sigma"] ** 2
    elif kind == "laplacian":
        a = -t / spec["lambda"]
    else:
        raise AssertionError(kind)
    if spec["normalisation"] == "sum":
        return softmax(a, axis=1)
    e = np.exp(a)
    return e / np.maximum(e.sum(axis=1, keepdims=True), 1.0)


def numpy_loss(params, cost, depth_gt, d_loss):
    """(loss, num_valid, target, log_prob, d_cost) with SciPy's log_softmax, in the
    dtype of `cost` (float32 inputs give a float32 variant: test_float32.py)."""
    n, d, h, w = cost.shape
    log_prob = log_softmax(cost, axis=1)
    valid = (depth_gt > params["valid_min"]) & (depth_gt < params["valid_max"])
    logits = np.moveaxis(cost, 1, -1)[valid]  # (P, D), row-major pixel order
    lp = np.moveaxis(log_prob, 1, -1)[valid]
    p = target(params, depth_gt[valid])
    full_target = np.zeros((n, h, w, d), dtype=cost.dtype)
    full_target[valid] = p
    d_cost = np.zeros((n, h, w, d), dtype=cost.dtype)
    if valid.sum() == 0:
        loss = 0.0
    else:
        loss = float(np.mean(-(p * lp).sum(axis=1)))
        c = d_loss / cost.dtype.type(valid.sum())
        d_cost[valid] = c * (p.sum(axis=1, keepdims=True) * softmax(logits, axis=1) - p)
    return (
        loss,
        float(valid.sum()),
        np.moveaxis(full_target, -1, 1),
        log_prob,
        np.moveaxis(d_cost, -1, 1),
    )


def loss_results(fixture):
    results = []
    for group, case in fixture.cases():
        i = case.inputs
        d_loss = float(case.cotangents["d_loss"])
        loss, nv, tgt, lp, d_cost = numpy_loss(group.params, i["cost"], i["depth_gt"], d_loss)
        results.append(
            {
                "id": case.id,
                "outputs": {
                    "loss": np.array(loss),
                    "num_valid": np.array(nv),
                    "target": tgt,
                    "log_prob": lp,
                },
                "gradients": {"d_cost": d_cost},
            }
        )
    return results


def test_scipy_loss_matches_the_fixtures_to_1e_12(fixtures_dir):
    fixture = fixture_of(fixtures_dir, "depth_loss")
    kinds = set()
    for (group, case), r in zip(fixture.cases(), loss_results(fixture)):
        kinds.add((group.profile, group.params["target"]["kind"]))
        expected = float(case.outputs["loss"])
        got = float(r["outputs"]["loss"])
        assert abs(got - expected) <= LOSS_RTOL * abs(expected), (case.name, got, expected)
        if case.outputs["num_valid"] == 0:
            assert np.signbit(expected) == False and expected == 0.0, case.name  # noqa: E712
        assert r["outputs"]["num_valid"] == case.outputs["num_valid"], case.name
        for part, tol in (("outputs", group.tolerance), ("gradients", group.gradient_tolerance)):
            for name, arr in r[part].items():
                ref = getattr(case, part)[name]
                assert arr.shape == ref.shape, (case.name, name)
                np.testing.assert_allclose(arr, ref, rtol=tol["rtol"], atol=tol["atol"], err_msg=f"{case.name} {name}")
    # Every variant is covered under both profiles.
    for profile in ("paper", "upstream"):
        for kind in ("bilinear", "hard_assigned", "gaussian", "laplacian"):
            assert (profile, kind) in kinds


def test_verify_accepts_the_scipy_loss_as_a_candidate(fixtures_dir, tmp_path, run_liga_ref):
    fixture = fixture_of(fixtures_dir, "depth_loss")
    write_candidate(tmp_path, "depth_loss", "numpy + scipy.special.log_softmax (python/tests/test_depth_loss.py)", loss_results(fixture))
    done = run_liga_ref("verify", "--candidate", str(tmp_path), "--op", "depth_loss")
    assert done.returncode == 0, done.stdout + done.stderr
    n = sum(1 for _ in fixture.cases())
    assert f"{n} of {n} cases passed" in done.stdout, done.stdout


def test_verify_rejects_a_loss_averaged_over_all_pixels(fixtures_dir, tmp_path, run_liga_ref):
    """The wrong count (N_gt = every pixel) must be caught."""
    fixture = fixture_of(fixtures_dir, "depth_loss")
    results = loss_results(fixture)
    for (group, case), r in zip(fixture.cases(), results):
        n, _, h, w = case.inputs["cost"].shape
        r["outputs"]["loss"] = r["outputs"]["loss"] * r["outputs"]["num_valid"] / (n * h * w)
    write_candidate(tmp_path, "depth_loss", "wrong normaliser", results)
    done = run_liga_ref("verify", "--candidate", str(tmp_path), "--op", "depth_loss")
    assert done.returncode != 0, done.stdout


def local_estimate(params, p):
    """Local soft-argmin for probabilities p (P, D)."""
    d = levels(params["depth_bins"])
    k = params["window"]
    out = np.empty(len(p))
    start = np.empty(len(p))
    for i, row in enumerate(p):
        if params["window_rule"] == "best_sum":
            sums = np.array([row[s : s + k].sum() for s in range(len(row) - k + 1)])
            lo = int(np.argmax(sums))  # first maximum
            hi = lo + k - 1
        else:
            c = int(np.argmax(row))
            lo, hi = max(c - k // 2, 0), min(c + k // 2, len(row) - 1)
        out[i] = (d[lo : hi + 1] * row[lo : hi + 1]).sum() / row[lo : hi + 1].sum()
        start[i] = lo
    return out, start


def test_numpy_soft_argmin_matches_the_fixtures(fixtures_dir):
    fixture = fixture_of(fixtures_dir, "depth_estimate")
    for group, case in fixture.cases():
        cost = case.inputs["cost"]
        n, d, h, w = cost.shape
        p = softmax(cost, axis=1)
        depths = levels(group.params["depth_bins"])
        glob = np.einsum("ndhw,d->nhw", p, depths)
        pix = np.moveaxis(p, 1, -1).reshape(-1, d)
        loc, start = local_estimate(group.params, pix)
        tol = group.tolerance
        np.testing.assert_allclose(glob, case.outputs["depth_global"], rtol=tol["rtol"], atol=tol["atol"], err_msg=case.name)
        np.testing.assert_allclose(loc.reshape(n, h, w), case.outputs["depth_local"], rtol=tol["rtol"], atol=tol["atol"], err_msg=case.name)
        np.testing.assert_array_equal(start.reshape(n, h, w), case.outputs["window_start"], err_msg=case.name)
        g = case.cotangents["d_depth_global"]
        d_cost = p * (g[:, None] * depths[None, :, None, None] - (g * glob)[:, None])
        gt = group.gradient_tolerance
        np.testing.assert_allclose(d_cost, case.gradients["d_cost"], rtol=gt["rtol"], atol=1e-12, err_msg=case.name)


def stats(errors, rule):
    if len(errors) == 0:
        return [0.0] * 6
    med = float(np.median(errors)) if rule == "mean" else float(np.sort(errors)[(len(errors) - 1) // 2])
    return [float(len(errors)), med] + [float(np.mean(errors > t)) for t in (0.2, 0.4, 0.8, 1.6)]


def test_numpy_metrics_match_the_fixtures(fixtures_dir):
    fixture = fixture_of(fixtures_dir, "depth_metrics")
    for group, case in fixture.cases():
        prm = group.params
        pred, gt, ids = case.inputs["depth_pred"], case.inputs["depth_gt"], case.inputs["box_id"]
        rule = prm["median"]
        counted = []
        for s in range(gt.shape[0]):
            valid = (gt[s] > prm["valid_min"]) & (gt[s] < prm["valid_max"])
            err = np.abs(pred[s] - gt[s])
            np.testing.assert_array_equal(stats(err[valid], rule), case.outputs["all_stats"][s], err_msg=case.name)
            fg = valid & (ids[s] > 0)
            np.testing.assert_allclose(stats(err[fg], rule), case.outputs["fg_stats"][s], rtol=1e-15, atol=0, err_msg=case.name)
            for b in range(case.outputs["box_stats"].shape[1]):
                m = fg & (ids[s] == b + 1)
                row = case.outputs["box_stats"][s, b]
                assert row[0] == m.sum()
                if m.sum() < prm["box_min_points"]:
                    assert list(row[1:]) == [0.0] * 7
                    continue
                st = stats(err[m], rule)
                dist = stats(gt[s][m], rule)[1]
                np.testing.assert_allclose(row, [m.sum(), 1.0, dist] + st[1:], rtol=1e-15, atol=0, err_msg=case.name)
                counted.append(st[1:])
        mean = [float(len(counted))] + (list(np.mean(counted, axis=0)) if counted else [0.0] * 5)
        np.testing.assert_allclose(mean, case.outputs["box_mean"], rtol=1e-14, atol=0, err_msg=case.name)


@pytest.mark.parametrize("profile", ["paper", "upstream"])
def test_box_count_rule_differs_between_profiles(fixtures_dir, profile):
    fixture = fixture_of(fixtures_dir, "depth_metrics")
    (case,) = [c for g, c in fixture.cases() if c.name == f"three_boxes_{profile}"]
    # Box 2 has exactly 5 valid pixels: counted by the paper ("less than 5 ignored"),
    # skipped upstream ("<= 5").
    assert case.outputs["box_stats"][0, 1, 0] == 5
    assert case.outputs["box_stats"][0, 1, 1] == (1.0 if profile == "paper" else 0.0)
