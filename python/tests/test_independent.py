"""The proof that the golden values of the assignments are promises a correct f64
implementation can meet (issue 20): independent plain-f64 implementations with the
upstream formulas pass every golden case (`liga-ref verify`) and `liga-ref compare` on
paper-size scenes of `liga-ref inputs --size paper` for seeds 1-20 in both profiles, each
profile with its own anchors; deliberately wrong tie rules still fail, naming the case.
The same for imitation-mask on rotated boxes (`mask_plain.foreground_mask`, the authors'
point-in-box test in plain NumPy f64), with an exact rational check of the golden masks.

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
import mask_plain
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


# ---------------------------------------------------------------------------------------
# imitation-mask: the closed point-in-box rule decided exactly (issue 20).



def mask_results(fixture, wrong=None):
    out = []
    for group, case in fixture.cases():
        m = mask_plain.foreground_mask(group.params, case.inputs["boxes"], wrong=wrong)
        out.append({"id": case.id, "outputs": {"fg_mask": m}, "gradients": {}})
    return out


def test_plain_mask_passes_every_golden_case_with_only_flagged_cells_exempt(fixtures_dir, tmp_path, run_liga_ref):
    fixture = fixture_of(fixtures_dir, "imitation_mask")
    write_candidate(tmp_path, "imitation_mask", "plain f64 NumPy (python/mask_plain.py)", mask_results(fixture))
    done = run_liga_ref("verify", "--candidate", str(tmp_path), "--op", "imitation_mask")
    n = sum(1 for _ in fixture.cases())
    assert done.returncode == 0 and f"{n} of {n} cases passed" in done.stdout, done.stdout + done.stderr
    flagged = [c for _, c in fixture.cases() if c.f64_unstable]
    total = sum(len(v) for c in flagged for v in c.f64_unstable.values())
    # The flagged cells are the rotated square's corners and edge points, nothing else.
    assert [c.name for c in flagged] == ["mask_rotated_45_closed_paper"], [c.name for c in flagged]
    assert total == 8, total
    print(f"imitation_mask: {n} golden cases pass, {total} f64_unstable cells exempt")


@pytest.mark.parametrize(
    "wrong, needed",
    [
        ("open", "mask_edges_closed_paper"),  # cell points exactly on axis-aligned edges
        ("swap", "mask_volume_heights_paper"),  # a 2 m x 1 m box at heading 0.3
    ],
)
def test_plain_mask_with_a_wrong_rule_fails_naming_the_case(fixtures_dir, tmp_path, run_liga_ref, wrong, needed):
    fixture = fixture_of(fixtures_dir, "imitation_mask")
    write_candidate(tmp_path, "imitation_mask", f"wrong rule {wrong}", mask_results(fixture, wrong=wrong))
    done = run_liga_ref("verify", "--candidate", str(tmp_path), "--op", "imitation_mask")
    assert done.returncode == 1, done.stdout + done.stderr
    assert needed in failing_cases(done.stdout, "imitation_mask"), done.stdout


def test_exact_rational_mask_reproduces_every_golden_mask_bit_for_bit(fixtures_dir):
    """The golden mask is the mathematical answer for the f64 inputs and f64 cos/sin:
    an exact rational evaluation (fractions.Fraction of every f64, cos/sin from Python's
    math module) decides every cell, flagged or not, as the oracle does."""
    from fractions import Fraction as F
    import math

    fixture = fixture_of(fixtures_dir, "imitation_mask")
    for group, case in fixture.cases():
        p = group.params
        grid = list(p["grid"])
        xs = mask_plain.cell_points(p, 0, grid[-1])
        ys = mask_plain.cell_points(p, 1, grid[-2])
        heights = len(grid) == 3 and p["height"] == "inside_3d"
        zs = mask_plain.cell_points({**p, "positions": "voxel_centres"}, 2, grid[0]) if heights else [None]
        b = p["boundary"]
        margin = F(0) if b == "closed" else F(b["strict_with_margin"]["margin"])
        ok = (lambda d, lim: abs(d) <= lim) if b == "closed" else (lambda d, lim: abs(d) < lim)
        boxes = case.inputs["boxes"]
        want = np.zeros([boxes.shape[0]] + grid)
        for s in range(boxes.shape[0]):
            for row in boxes[s]:
                if not np.any(row != 0.0):
                    continue
                x, y, z, dx, dy, dz, h = (F(float(v)) for v in row)
                c, si = F(math.cos(float(row[6]))), F(math.sin(float(row[6])))
                for k, pz in enumerate(zs):
                    if pz is not None and not abs(F(float(pz)) - z) <= dz / 2:
                        continue
                    for jj, py in enumerate(ys):
                        for i, px in enumerate(xs):
                            sx, sy = F(float(px)) - x, F(float(py)) - y
                            if ok(sx * c + sy * si, dx / 2 + margin) and ok(-sx * si + sy * c, dy / 2 + margin):
                                if len(grid) == 2:
                                    want[s, jj, i] = 1.0
                                elif heights:
                                    want[s, k, jj, i] = 1.0
                                else:
                                    want[s, :, jj, i] = 1.0
        got = case.outputs["fg_mask"]
        assert np.array_equal(got, want), (case.name, np.argwhere(got != want).tolist())


def _mask(params, x):
    return {"fg_mask": mask_plain.foreground_mask(params, x["boxes"])}


def _compare_mask(run_liga_ref, tmp_path, profile, size, seed):
    inputs = tmp_path / f"mask_{profile}_{size}_{seed}.npz"
    made = run_liga_ref("inputs", "imitation-mask", "--profile", profile, "--size", size, "--seed", str(seed), "--out", str(inputs))
    assert made.returncode == 0, made.stderr
    x = dict(np.load(inputs))
    params = json.loads(run_liga_ref("params", "imitation-mask", "--profile", profile).stdout)
    cand = tmp_path / f"mask_{profile}_{size}_{seed}_candidate.npz"
    np.savez(cand, **_mask(params, x))
    done = run_liga_ref("compare", "imitation-mask", "--profile", profile, "--inputs", str(inputs), "--candidate", str(cand))
    last = done.stdout.strip().splitlines()[-1] if done.stdout.strip() else ""
    exempt = int(last.split(";")[-1].split("element")[0]) if "exempt as f64-unstable" in last else -1
    return done, exempt


@pytest.mark.parametrize("profile", ["paper", "upstream"])
def test_plain_mask_compare_passes_on_toy_rotated_scenes_for_seeds_1_to_20(run_liga_ref, tmp_path, profile):
    exempt = []
    for seed in SEEDS:
        done, n = _compare_mask(run_liga_ref, tmp_path, profile, "toy", seed)
        assert done.returncode == 0, (seed, done.stdout + done.stderr)
        exempt.append(n)
    print(f"imitation-mask {profile} toy: seeds 1-20 exempt {exempt}")


@pytest.mark.paper_size
@pytest.mark.parametrize("profile", ["paper", "upstream"])
def test_plain_mask_compare_passes_at_paper_size_for_seeds_1_to_20(run_liga_ref, tmp_path, profile):
    t0 = time.time()
    exempt = []
    for seed in SEEDS:
        done, n = _compare_mask(run_liga_ref, tmp_path, profile, "paper", seed)
        assert done.returncode == 0, (seed, done.stdout + done.stderr)
        exempt.append(n)
    print(f"imitation-mask {profile} paper: seeds 1-20 exempt {exempt} (total {sum(exempt)}), {time.time() - t0:.1f} s")
