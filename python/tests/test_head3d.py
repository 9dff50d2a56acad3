"""The 3D head's target assignment and L_det from the outside (spec/detection_head.md).

`python/head3d_numpy.py` recomputes every golden case of `target_assign` and `det_loss`
with NumPy, SciPy (`expit`, `log_expit`, `log_softmax`, `softmax`) and Shapely (the
paper profile's rotated BEV IoU and the IoU term's overlap polygons), and
`liga-ref verify` judges it as a candidate. Perturbed variants — each a plausible porting
bug — must fail, naming the cases they break.
"""

import copy

import numpy as np
import pytest

import head3d_numpy as h3
from liga_ref_fixtures import load_suite, write_candidate


def fixture_of(fixtures_dir, op):
    (fixture,) = [f for f in load_suite(fixtures_dir) if f.op == op]
    return fixture


def assign_results(fixture, params_hook=None, argmax=np.argmax):
    results = []
    for group, case in fixture.cases():
        params = group.params if params_hook is None else params_hook(copy.deepcopy(group.params))
        i = case.inputs
        out = h3.assign(params, i["anchors"], i["gt_boxes"], i["gt_classes"], argmax=argmax)
        results.append({"id": case.id, "outputs": out, "gradients": {}})
    return results


def loss_results(fixture, params_hook=None):
    results = []
    for group, case in fixture.cases():
        params = group.params if params_hook is None else params_hook(copy.deepcopy(group.params))
        cot = case.cotangents if case.cotangents else None
        out, grads = h3.det_loss(params, case.inputs, cot)
        results.append({"id": case.id, "outputs": out, "gradients": grads})
    return results


def verify(run_liga_ref, tmp_path, op, results, what):
    write_candidate(tmp_path, op, what, results)
    return run_liga_ref("verify", "--candidate", str(tmp_path), "--op", op)


def failing_cases(stdout, op):
    return {line.split("(")[1].split(")")[0] for line in stdout.splitlines() if line.startswith(f"FAIL {op} case ")}


def test_numpy_assignment_agrees_exactly_on_every_decision(fixtures_dir):
    fixture = fixture_of(fixtures_dir, "target_assign")
    flags = set()
    for (group, case), r in zip(fixture.cases(), assign_results(fixture)):
        flags.update(case.flags)
        for name in ("labels", "gt_index", "forced"):
            np.testing.assert_array_equal(r["outputs"][name], case.outputs[name], err_msg=f"{case.name} {name}")
        np.testing.assert_allclose(r["outputs"]["max_iou"], case.outputs["max_iou"], rtol=1e-12, atol=1e-14, err_msg=case.name)
        np.testing.assert_allclose(r["outputs"]["box_targets"], case.outputs["box_targets"], rtol=1e-12, atol=1e-13, err_msg=case.name)
    for needed in ("empty_gt", "gt_outside_grid", "tie_argmax", "tie_forced", "threshold_equality", "paper_profile", "upstream_profile"):
        assert needed in flags, needed


def test_verify_accepts_the_numpy_assignment(fixtures_dir, tmp_path, run_liga_ref):
    fixture = fixture_of(fixtures_dir, "target_assign")
    done = verify(run_liga_ref, tmp_path, "target_assign", assign_results(fixture), "numpy + shapely (python/head3d_numpy.py)")
    assert done.returncode == 0, done.stdout + done.stderr
    n = sum(1 for _ in fixture.cases())
    assert f"{n} of {n} cases passed" in done.stdout, done.stdout


def test_verify_rejects_ties_broken_by_the_last_box(fixtures_dir, tmp_path, run_liga_ref):
    """argmax taking the last maximum (e.g. torch's unspecified CUDA tie order) must be caught on the tie case."""
    fixture = fixture_of(fixtures_dir, "target_assign")

    def last_argmax(a, axis):
        flipped = np.flip(a, axis=axis)
        return a.shape[axis] - 1 - np.argmax(flipped, axis=axis)

    results = assign_results(fixture, argmax=last_argmax)
    done = verify(run_liga_ref, tmp_path, "target_assign", results, "last-index argmax")
    assert done.returncode == 1, done.stdout + done.stderr
    failed = failing_cases(done.stdout, "target_assign")
    tie_cases = {c.name for _, c in fixture.cases() if "tie_argmax" in c.flags}
    assert tie_cases and tie_cases <= failed, done.stdout


def test_verify_rejects_a_positive_threshold_applied_strictly(fixtures_dir, tmp_path, run_liga_ref):
    """`m > matched` instead of `m >= matched`: nudging the thresholds up by one ulp flips the equality case."""
    fixture = fixture_of(fixtures_dir, "target_assign")

    def strict(p):
        p["matched"] = [float(np.nextafter(t, 2.0)) for t in p["matched"]]
        return p

    done = verify(run_liga_ref, tmp_path, "target_assign", assign_results(fixture, strict), "strict threshold")
    assert done.returncode == 1, done.stdout + done.stderr
    eq = {c.name for _, c in fixture.cases() if "threshold_equality" in c.flags}
    assert eq and eq & failing_cases(done.stdout, "target_assign"), done.stdout


def test_verify_accepts_the_numpy_det_loss(fixtures_dir, tmp_path, run_liga_ref):
    fixture = fixture_of(fixtures_dir, "det_loss")
    done = verify(run_liga_ref, tmp_path, "det_loss", loss_results(fixture), "numpy + scipy + shapely (python/head3d_numpy.py)")
    assert done.returncode == 0, done.stdout + done.stderr
    n = sum(1 for _ in fixture.cases())
    assert f"{n} of {n} cases passed" in done.stdout, done.stdout


def test_verify_rejects_the_cls_normaliser_without_the_plus_ten(fixtures_dir, tmp_path, run_liga_ref):
    """Upstream's cls weights are 1/(P + 10); a clamp max(P, 10) instead is a classic port bug."""
    fixture = fixture_of(fixtures_dir, "det_loss")
    results = loss_results(fixture)
    for (group, case), r in zip(fixture.cases(), results):
        if group.profile != "upstream":
            continue
        n_b = case.inputs["labels"].shape[0]
        p = float((case.inputs["labels"] > 0).sum()) / n_b
        r["outputs"]["l_cls"] = r["outputs"]["l_cls"] * (p + 10.0) / max(p, 10.0)
    done = verify(run_liga_ref, tmp_path, "det_loss", results, "max(P, 10) for cls")
    assert done.returncode == 1, done.stdout + done.stderr
    upstream = {c.name for g, c in fixture.cases() if g.profile == "upstream"}
    assert failing_cases(done.stdout, "det_loss") <= upstream
    assert len(failing_cases(done.stdout, "det_loss")) >= 2, done.stdout


def test_verify_rejects_a_direction_offset_of_zero(fixtures_dir, tmp_path, run_liga_ref):
    """SECOND's sign-of-heading bins (offset 0) instead of the π/4 offset."""
    fixture = fixture_of(fixtures_dir, "det_loss")

    def no_offset(p):
        p["dir_offset"] = 0.0
        return p

    done = verify(run_liga_ref, tmp_path, "det_loss", loss_results(fixture, no_offset), "dir offset 0")
    assert done.returncode == 1, done.stdout + done.stderr
    assert "dir_boundary_headings_upstream" in failing_cases(done.stdout, "det_loss"), done.stdout


def test_numpy_gradients_match_to_1e_9(fixtures_dir):
    """The boundary-integral IoU gradient and the closed forms agree with the oracle's exact backward."""
    fixture = fixture_of(fixtures_dir, "det_loss")
    for (group, case), r in zip(fixture.cases(), loss_results(fixture)):
        for name, ref in case.gradients.items():
            np.testing.assert_allclose(r["gradients"][name], ref, rtol=1e-9, atol=1e-12, err_msg=f"{case.name} {name}")
