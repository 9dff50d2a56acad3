"""The KITTI metric from the outside (spec/evaluation.md).

`python/kitti_eval_numpy.py` is an independent NumPy implementation of the matching and
AP accumulation, with Shapely (GEOS) for the rotated BEV overlaps, written from the spec
and the official protocol description. It is judged by `liga-ref verify` on every golden
case of `fixtures/kitti_eval.json` (and must fail on a perturbed copy, naming the case),
checked against the hand-computed worked example, and compared with `liga-ref eval
--json` on the shipped KITTI-format sample `tests/data/kitti_sample/`.
"""

import json

import numpy as np
import pytest

import kitti_eval_numpy as ke
from liga_ref_fixtures import load_suite, write_candidate

METRIC_NAMES = {"bbox": "bbox", "bev": "bev", "3d": "3d"}


def fixture_of(fixtures_dir, op):
    (fixture,) = [f for f in load_suite(fixtures_dir) if f.op == op]
    return fixture


def numpy_results(fixture):
    results = []
    for group, case in fixture.cases():
        p = group.params
        frames = ke.frames_from_tensors(case.inputs["gt"], case.inputs["det"])
        out = ke.evaluate(frames, p["classes"], p["metrics"], p["overlap_sets"])
        results.append({"id": case.id, "outputs": out, "gradients": {}})
    return results


def test_numpy_matches_every_golden_case(fixtures_dir):
    fixture = fixture_of(fixtures_dir, "kitti_eval")
    assert sum(1 for _ in fixture.cases()) >= 10
    for (group, case), r in zip(fixture.cases(), numpy_results(fixture)):
        for name, want in case.outputs.items():
            got = r["outputs"][name]
            assert got.shape == want.shape, (case.name, name)
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12, err_msg=f"{case.name}: {name}")


def test_verify_accepts_the_numpy_metric_as_a_candidate(fixtures_dir, tmp_path, run_liga_ref):
    fixture = fixture_of(fixtures_dir, "kitti_eval")
    write_candidate(tmp_path, "kitti_eval", "numpy + shapely (python/kitti_eval_numpy.py)", numpy_results(fixture))
    done = run_liga_ref("verify", "--candidate", str(tmp_path), "--op", "kitti_eval")
    assert done.returncode == 0, done.stdout + done.stderr
    n = sum(1 for _ in fixture.cases())
    assert f"{n} of {n} cases passed" in done.stdout, done.stdout


def test_verify_rejects_a_metric_that_matches_at_the_minimum(fixtures_dir, tmp_path, run_liga_ref, monkeypatch):
    """An implementation with `overlap >= min_overlap` must fail, on the case built for it."""
    fixture = fixture_of(fixtures_dir, "kitti_eval")
    real_match = ke.match

    def inclusive(gt, det, ov, gt_role, dt_role, dontcare, o, metric, thresh=None, aos=False):
        return real_match(gt, det, ov, gt_role, dt_role, dontcare, np.nextafter(o, -1.0), metric, thresh, aos)

    monkeypatch.setattr(ke, "match", inclusive)
    write_candidate(tmp_path, "kitti_eval", "inclusive minimum overlap", numpy_results(fixture))
    done = run_liga_ref("verify", "--candidate", str(tmp_path), "--op", "kitti_eval")
    assert done.returncode != 0, done.stdout
    assert "overlap_at_minimum" in done.stdout, done.stdout


def test_hand_computed_worked_example(repo):
    """spec/evaluation.md, "Worked example": R11 = 100/11, R40 = (2/3)/40 * 100; AOS R40 = 1.25."""
    hand = repo / "tests" / "data" / "kitti_sample" / "hand"
    frames = ke.read_frames(hand / "label_2", hand / "det")
    out = ke.evaluate(frames, ["Car"], ["bbox", "bev", "3d"], ["strict"])
    assert np.allclose(out["ap_r11"], 100 / 11, rtol=0, atol=1e-12)
    assert np.allclose(out["ap_r40"], (2 / 3) / 40 * 100, rtol=0, atol=1e-12)
    assert np.allclose(out["aos_r11"], 100 / 11, rtol=0, atol=1e-12)
    assert np.allclose(out["aos_r40"], 1.25, rtol=0, atol=1e-12)
    assert (out["num_thresholds"] == 2).all()


@pytest.mark.parametrize("average", ["r40", "r11"])
def test_liga_ref_eval_on_the_shipped_sample_agrees_with_numpy(repo, run_liga_ref, average):
    root = repo / "tests" / "data" / "kitti_sample"
    done = run_liga_ref("eval", "--gt", str(root / "label_2"), "--det", str(root / "det"), "--metric", average, "--json")
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    assert report["schema"] == "liga-ref-eval" and report["frames"] == 4
    frames = ke.read_frames(root / "label_2", root / "det")
    classes = ["Car", "Pedestrian", "Cyclist"]
    sets = ["strict", "loose"]
    out = ke.evaluate(frames, classes, ["bbox", "bev", "3d"], sets)
    key = "ap_r40" if average == "r40" else "ap_r11"
    assert report["aos_computed"] == bool(out["aos_computed"][0])
    nonzero = 0
    for entry in report["results"]:
        c = classes.index(entry["class"])
        k = sets.index(entry["overlap_set"])
        for m, metric in enumerate(["bbox", "bev", "3d"]):
            want = out[key][c, :, m, k]
            np.testing.assert_allclose(entry[metric], want, rtol=1e-12, atol=1e-12, err_msg=f"{entry['class']} {metric} {entry['overlap_set']}")
            nonzero += int((want > 0).sum())
        aos = out["aos_r40" if average == "r40" else "aos_r11"][c, :, k]
        np.testing.assert_allclose(entry["aos"], aos, rtol=1e-12, atol=1e-12)
    assert nonzero >= 10, "the sample should exercise non-trivial APs"


def test_shapely_bev_overlap_of_the_evaluation_frame(repo):
    """The (x, z) footprint convention: a box rotated by ry = pi/2 swaps its extents."""
    a = ke.Frame(["Car"], np.array([[0, 0, 0, 0, 0, 10, 10, 1.5, 2.0, 4.0, 0.0, 1.6, 20.0, 0.0]]))
    b = ke.Frame(["Car"], np.array([[0, 0, 0, 0, 0, 10, 10, 1.5, 2.0, 4.0, 0.0, 1.6, 20.0, np.pi / 2]]), np.array([0.9]))
    # 4 x 2 against 2 x 4 centred on each other: intersection 2 x 2 = 4, union 12.
    assert abs(ke.iou_bev_3d(b, a, False)[0, 0] - 4 / 12) < 1e-12
