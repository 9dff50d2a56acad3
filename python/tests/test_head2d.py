"""The 2D head (assign-2d, loss-2d) from the outside.

python/head2d_numpy.py is an independent vectorised implementation written from
spec/head2d.md, using NumPy's reductions (np.std with ddof=1 for the ATSS threshold,
a stable np.argsort for the distance ranking, np.argmax for the resolution) and
scipy.special.expit. It must reproduce every golden case of fixtures/assign_2d.json and
fixtures/loss_2d.json, pass `liga-ref verify`, and perturbed copies (a population std, the
other tie rule, no target widening) must fail, naming the case.
"""

import copy

import numpy as np
import pytest

from head2d_numpy import assign_2d, loss_2d
from liga_ref_fixtures import load_suite, write_candidate


def fixture_of(fixtures_dir, op):
    (fixture,) = [f for f in load_suite(fixtures_dir) if f.op == op]
    return fixture


def assign_results(fixture, params_edit=None, tie_rule="lower"):
    results = []
    for group, case in fixture.cases():
        params = copy.deepcopy(group.params)
        if params_edit:
            params_edit(params)
        i = case.inputs
        anchors = i["anchors"]
        if tie_rule == "higher":
            # Reverse each level's anchor order, rank, and map back: ties go to the higher index.
            out = _assign_reversed(params, i)
        else:
            out = assign_2d(params, anchors, i["num_level_anchors"], i["gt_boxes_2d"], i["gt_centers_2d"], i["gt_labels"])
        results.append({"id": case.id, "outputs": out, "gradients": {}})
    return results


def _assign_reversed(params, i):
    anchors, nl = i["anchors"], i["num_level_anchors"].astype(int)
    perm = np.concatenate([np.arange(s, s + n)[::-1] for s, n in zip(np.cumsum(np.r_[0, nl[:-1]]), nl)])
    out = assign_2d(params, anchors[perm], nl.astype(float), i["gt_boxes_2d"], i["gt_centers_2d"], i["gt_labels"])
    inv = np.empty_like(perm)
    inv[perm] = np.arange(len(perm))
    return {"labels": out["labels"][inv], "assigned_gt": out["assigned_gt"][inv], "iou_threshold": out["iou_threshold"]}


def loss_results(fixture, params_edit=None):
    results = []
    for group, case in fixture.cases():
        params = copy.deepcopy(group.params)
        if params_edit:
            params_edit(params)
        out, grads = loss_2d(params, case.inputs, case.cotangents)
        results.append({"id": case.id, "outputs": out, "gradients": grads})
    return results


def test_numpy_assignment_matches_every_golden_case(fixtures_dir):
    fixture = fixture_of(fixtures_dir, "assign_2d")
    flags = set()
    for (group, case), r in zip(fixture.cases(), assign_results(fixture)):
        flags.update(case.flags)
        np.testing.assert_array_equal(r["outputs"]["labels"], case.outputs["labels"], err_msg=case.name)
        np.testing.assert_array_equal(r["outputs"]["assigned_gt"], case.outputs["assigned_gt"], err_msg=case.name)
        np.testing.assert_allclose(r["outputs"]["iou_threshold"], case.outputs["iou_threshold"], rtol=1e-12, atol=1e-15, err_msg=case.name)
    for f in ("distance_tie_at_k", "all_ious_equal", "multi_claim", "multi_claim_tie", "inside_margin_boundary", "no_positives", "std_undefined", "no_gt"):
        assert f in flags, f


def test_numpy_loss_matches_every_golden_case(fixtures_dir):
    fixture = fixture_of(fixtures_dir, "loss_2d")
    for (group, case), r in zip(fixture.cases(), loss_results(fixture)):
        for part, tol in (("outputs", group.tolerance), ("gradients", group.gradient_tolerance)):
            for name, ref in getattr(case, part).items():
                got = r[part][name]
                assert got.shape == ref.shape, (case.name, name)
                np.testing.assert_allclose(got, ref, rtol=tol["rtol"], atol=tol["atol"], err_msg=f"{case.name} {name}")


@pytest.mark.parametrize("op", ["assign_2d", "loss_2d"])
def test_verify_accepts_the_numpy_variant(fixtures_dir, tmp_path, run_liga_ref, op):
    fixture = fixture_of(fixtures_dir, op)
    results = assign_results(fixture) if op == "assign_2d" else loss_results(fixture)
    write_candidate(tmp_path, op, "numpy + scipy.special.expit (python/head2d_numpy.py)", results)
    done = run_liga_ref("verify", "--candidate", str(tmp_path), "--op", op)
    assert done.returncode == 0, done.stdout + done.stderr
    n = sum(1 for _ in fixture.cases())
    assert f"{n} of {n} cases passed" in done.stdout, done.stdout


def _set(key, value):
    def edit(p):
        p[key] = value

    return edit


@pytest.mark.parametrize(
    "op, make, case_name",
    [
        # The population std lowers every threshold: more positives somewhere.
        ("assign_2d", lambda f: assign_results(f, _set("std_ddof", 0)), "assign_generic_upstream"),
        # Ties to the higher anchor index pick other candidates at the 9th place.
        ("assign_2d", lambda f: assign_results(f, tie_rule="higher"), "assign_distance_tie"),
        # Without upstream's widening of narrow targets the clamp case changes.
        ("loss_2d", lambda f: loss_results(f, lambda p: p.update(wh_ratio_clip=None) if p["profile"] == "upstream" else None), "loss_clamp_and_extremes_upstream"),
        # A box weight of 1 instead of 2.
        ("loss_2d", lambda f: loss_results(f, _set("bbox_weight", 1.0)), "loss_generic_paper"),
    ],
)
def test_verify_rejects_a_perturbed_variant_naming_the_case(fixtures_dir, tmp_path, run_liga_ref, op, make, case_name):
    fixture = fixture_of(fixtures_dir, op)
    write_candidate(tmp_path, op, "perturbed", make(fixture))
    done = run_liga_ref("verify", "--candidate", str(tmp_path), "--op", op)
    assert done.returncode != 0, done.stdout
    assert f"({case_name})" in done.stdout, done.stdout
