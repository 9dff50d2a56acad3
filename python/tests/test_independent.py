"""The proof that the golden values of the assignments are promises a correct f64
implementation can meet (issue 20): independent plain-f64 implementations with the
upstream formulas pass every golden case (`liga-ref verify`) and `liga-ref compare` on
paper-size scenes of `liga-ref inputs --size paper` for seeds 1-20 in both profiles, each
profile with its own anchors; deliberately wrong tie rules still fail, naming the case.

* target-assign: `head3d_numpy.assign` (the upstream assigner's rules) with the nearest
  axis-aligned BEV IoU (upstream) or the rotated BEV IoU from Shapely polygon clipping in
  world coordinates (`bev_fast.rotated_bev_iou`, paper).
* assign-2d: `assign_plain.assign_2d` (plain sum / n mean, two-pass unbiased std).

Elements a correct f64 implementation can decide the other way are exempt and counted
(`f64_unstable`, spec/fixtures.md "Reproducibility"); the tests print the counts.
"""

import json
import subprocess
import time

import numpy as np
import pytest

import assign_plain
import bev_fast
import head3d_numpy as h3
from liga_ref_fixtures import load_suite, write_candidate

SEEDS = range(1, 21)


def fixture_of(fixtures_dir, op):
    (fixture,) = [f for f in load_suite(fixtures_dir) if f.op == op]
    return fixture


def failing_cases(stdout, op):
    return {line.split("(")[1].split(")")[0] for line in stdout.splitlines() if line.startswith(f"FAIL {op} case ")}


def plain_2d_results(fixture, **rule):
    out = []
    for group, case in fixture.cases():
        i = case.inputs
        r = assign_plain.assign_2d(group.params, i["anchors"], i["num_level_anchors"], i["gt_boxes_2d"], i["gt_centers_2d"], i["gt_labels"], **rule)
        out.append({"id": case.id, "outputs": r, "gradients": {}})
    return out


def ta_results(fixture, argmax=np.argmax):
    out = []
    for group, case in fixture.cases():
        i = case.inputs
        r = h3.assign(group.params, i["anchors"], i["gt_boxes"], i["gt_classes"], argmax=argmax, rotated_iou=bev_fast.rotated_bev_iou)
        out.append({"id": case.id, "outputs": r, "gradients": {}})
    return out


def last_argmax(a, axis):
    return a.shape[axis] - 1 - np.argmax(np.flip(a, axis=axis), axis=axis)


def test_plain_assign_2d_passes_every_golden_case(fixtures_dir, tmp_path, run_liga_ref):
    fixture = fixture_of(fixtures_dir, "assign_2d")
    write_candidate(tmp_path, "assign_2d", "plain f64 (python/assign_plain.py)", plain_2d_results(fixture))
    done = run_liga_ref("verify", "--candidate", str(tmp_path), "--op", "assign_2d")
    n = sum(1 for _ in fixture.cases())
    assert done.returncode == 0 and f"{n} of {n} cases passed" in done.stdout, done.stdout + done.stderr


@pytest.mark.parametrize(
    "rule, needed",
    [
        ({"tie": "last"}, "assign_multi_claim"),  # two identical boxes: the first must win
        ({"ge": False}, "assign_all_ious_equal"),  # nine equal IoUs: IoU = mean + std exactly
    ],
)
def test_plain_assign_2d_with_a_wrong_tie_rule_fails_naming_the_case(fixtures_dir, tmp_path, run_liga_ref, rule, needed):
    fixture = fixture_of(fixtures_dir, "assign_2d")
    write_candidate(tmp_path, "assign_2d", f"wrong rule {rule}", plain_2d_results(fixture, **rule))
    done = run_liga_ref("verify", "--candidate", str(tmp_path), "--op", "assign_2d")
    assert done.returncode == 1, done.stdout + done.stderr
    assert needed in failing_cases(done.stdout, "assign_2d"), done.stdout


def test_shapely_target_assign_passes_every_golden_case(fixtures_dir, tmp_path, run_liga_ref):
    fixture = fixture_of(fixtures_dir, "target_assign")
    write_candidate(tmp_path, "target_assign", "numpy + shapely, world frame (python/bev_fast.py)", ta_results(fixture))
    done = run_liga_ref("verify", "--candidate", str(tmp_path), "--op", "target_assign")
    n = sum(1 for _ in fixture.cases())
    assert done.returncode == 0 and f"{n} of {n} cases passed" in done.stdout, done.stdout + done.stderr


def test_shapely_target_assign_with_the_last_index_winning_fails_naming_the_tie_cases(fixtures_dir, tmp_path, run_liga_ref):
    fixture = fixture_of(fixtures_dir, "target_assign")
    write_candidate(tmp_path, "target_assign", "last-index argmax", ta_results(fixture, argmax=last_argmax))
    done = run_liga_ref("verify", "--candidate", str(tmp_path), "--op", "target_assign")
    assert done.returncode == 1, done.stdout + done.stderr
    assert {"ties_paper", "ties_upstream"} <= failing_cases(done.stdout, "target_assign"), done.stdout


def _compare(run_liga_ref, tmp_path, op, profile, seed, candidate):
    inputs = tmp_path / f"{op}_{profile}_{seed}.npz"
    made = run_liga_ref("inputs", op, "--profile", profile, "--size", "paper", "--seed", str(seed), "--no-cotangents", "--out", str(inputs))
    assert made.returncode == 0, made.stderr
    x = dict(np.load(inputs))
    params = json.loads(run_liga_ref("params", op, "--profile", profile).stdout)
    cand = tmp_path / f"{op}_{profile}_{seed}_candidate.npz"
    np.savez(cand, **candidate(params, x))
    done = run_liga_ref("compare", op, "--profile", profile, "--inputs", str(inputs), "--candidate", str(cand))
    last = done.stdout.strip().splitlines()[-1] if done.stdout.strip() else ""
    exempt = int(last.split(";")[-1].split("element")[0]) if "exempt as f64-unstable" in last else -1
    return done, exempt


def _ta(params, x):
    return h3.assign(params, x["anchors"], x["gt_boxes"], x["gt_classes"], rotated_iou=bev_fast.rotated_bev_iou)


def _a2d(params, x):
    return assign_plain.assign_2d(params, x["anchors"], x["num_level_anchors"], x["gt_boxes_2d"], x["gt_centers_2d"], x["gt_labels"])


@pytest.mark.paper_size
@pytest.mark.parametrize("profile", ["paper", "upstream"])
@pytest.mark.parametrize("op, candidate", [("target-assign", _ta)])
def test_compare_passes_at_paper_size_for_seeds_1_to_20(run_liga_ref, tmp_path, op, candidate, profile):
    t0 = time.time()
    failed, exempt = [], []
    for seed in SEEDS:
        done, n = _compare(run_liga_ref, tmp_path, op, profile, seed, candidate)
        exempt.append(n)
        if done.returncode != 0:
            failed.append((seed, done.stdout + done.stderr))
    print(f"{op} {profile}: seeds 1-20 exempt {exempt} (total {sum(exempt)}), {time.time() - t0:.1f} s")
    assert not failed, failed[0]


@pytest.mark.parametrize("profile", ["paper", "upstream"])
def test_compare_passes_at_paper_size_on_the_seed_17_reproducer(run_liga_ref, tmp_path, profile):
    """Issue 20's reproducer (paper profile, seed 17: an exact strip tie of two forced
    anchors) in CI; seeds 1-20 of target-assign run with LIGA_REF_PAPER_SIZE=1 (minutes)."""
    done, exempt = _compare(run_liga_ref, tmp_path, "target-assign", profile, 17, _ta)
    assert done.returncode == 0, done.stdout + done.stderr
    assert exempt >= (1 if profile == "paper" else 0), done.stdout


@pytest.mark.parametrize("profile", ["paper", "upstream"])
def test_assign_2d_compare_passes_at_paper_size_for_seeds_1_to_20(run_liga_ref, tmp_path, profile):
    for seed in SEEDS:
        done, exempt = _compare(run_liga_ref, tmp_path, "assign-2d", profile, seed, _a2d)
        assert done.returncode == 0, (seed, done.stdout + done.stderr)
        assert exempt == 0, (seed, done.stdout)


def test_verify_exempts_and_counts_f64_unstable_elements_only(fixtures_dir, tmp_path, run_liga_ref):
    """A candidate that decides a flagged element the other way passes (and the report
    counts the exemptions); the same change on an element not flagged fails."""
    fixture = fixture_of(fixtures_dir, "target_assign")
    flagged = [(g, c) for g, c in fixture.cases() if c.f64_unstable]
    assert flagged, "some golden case carries f64_unstable"
    total = sum(len(v) for _, c in flagged for v in c.f64_unstable.values())

    def results(flip_flagged):
        out = []
        for group, case in fixture.cases():
            o = {k: v.copy() for k, v in case.outputs.items()}
            if case.f64_unstable:
                if flip_flagged:
                    for index in case.f64_unstable["forced"]:
                        o["forced"][index] = 1.0 - o["forced"][index]
                else:
                    flagged_set = set(case.f64_unstable["forced"])
                    index = next(i for i in np.ndindex(o["forced"].shape) if i not in flagged_set)
                    o["forced"][index] = 1.0 - o["forced"][index]
            out.append({"id": case.id, "outputs": o, "gradients": {}})
        return out

    write_candidate(tmp_path, "target_assign", "flagged elements flipped", results(True))
    done = run_liga_ref("verify", "--candidate", str(tmp_path), "--op", "target_assign")
    assert done.returncode == 0, done.stdout + done.stderr
    assert f"f64: target_assign exempt {total} element(s) in {len(flagged)} case(s)" in done.stdout, done.stdout
    write_candidate(tmp_path, "target_assign", "an element not flagged flipped", results(False))
    done = run_liga_ref("verify", "--candidate", str(tmp_path), "--op", "target_assign")
    assert done.returncode == 1, done.stdout + done.stderr
    assert {c.name for _, c in flagged} <= failing_cases(done.stdout, "target_assign"), done.stdout
