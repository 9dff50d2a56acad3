"""The in-process Python module `liga_ref` (src/python.rs), used the way a PyTorch or NumPy
developer would: call the oracle on arrays, check another implementation against it.

Skipped (with the reason) when the module is not installed, so the CLI-based suite runs
without it; install it with `pip install .` from the repository root (README, "Python").
CI sets LIGA_REF_REQUIRE_MODULE=1, which turns a missing or broken module into a failure.
"""

import json
import os

import numpy as np
import pytest

try:
    import liga_ref
except ImportError as e:  # pragma: no cover - depends on the environment
    if os.environ.get("LIGA_REF_REQUIRE_MODULE") == "1":
        raise
    pytest.skip(
        f"the liga_ref Python module is not installed ({e}); `pip install .` from the repository root builds it",
        allow_module_level=True,
    )

import plane_sweep_numpy as ps
from liga_ref_fixtures import load_suite
from scipy.special import log_softmax, softmax

RNG = np.random.default_rng(20211011)


def toy_plane_sweep_inputs(rng=RNG):
    return {
        "feat_left": rng.uniform(-1, 1, (1, 2, 3, 8)),
        "feat_right": rng.uniform(-1, 1, (1, 2, 3, 8)),
        "focal_baseline": np.array([37.5]),
    }


# --- the API -------------------------------------------------------------------------


def test_ops_are_the_cli_ops_in_paper_order(run_liga_ref):
    listed = [line.split(" — ")[0] for line in run_liga_ref("list").stdout.splitlines() if " — " in line and not line.startswith(" ")]
    assert liga_ref.ops() == listed
    assert liga_ref.ops()[0] == "plane-sweep"


@pytest.mark.parametrize("profile", ["paper", "upstream"])
def test_params_are_the_cli_params(run_liga_ref, profile):
    for op in liga_ref.ops():
        done = run_liga_ref("params", op, "--profile", profile)
        assert liga_ref.params(op, profile) == json.loads(done.stdout), op


def test_run_returns_float64_arrays_handed_over_without_copy():
    out = liga_ref.run("plane-sweep", "paper", toy_plane_sweep_inputs())
    assert list(out) == ["volume"]  # no cotangent: no gradients
    v = out["volume"]
    assert v.dtype == np.float64 and v.flags.c_contiguous and v.flags.writeable
    # The array does not own its memory: it wraps the oracle's buffer (no copy).
    assert not v.flags.owndata and v.base is not None
    assert v.shape == (1, 4, 72, 3, 8)


def test_float32_inputs_are_widened_exactly():
    x = toy_plane_sweep_inputs()
    x32 = {k: v.astype(np.float32) for k, v in x.items()}
    widened = {k: v.astype(np.float64) for k, v in x32.items()}
    a = liga_ref.run("plane-sweep", "paper", x32)["volume"]
    b = liga_ref.run("plane-sweep", "paper", widened)["volume"]
    assert np.array_equal(a, b)


def test_any_layout_gives_the_same_bits():
    x = toy_plane_sweep_inputs()
    base = liga_ref.run("plane-sweep", "paper", x)["volume"]
    fortran = {k: np.asfortranarray(v) for k, v in x.items()}
    strided = dict(x, feat_left=np.repeat(x["feat_left"], 2, axis=3)[..., ::2])
    for variant in (fortran, strided):
        assert np.array_equal(liga_ref.run("plane-sweep", "paper", variant)["volume"], base)


def test_params_may_be_a_dict_json_text_or_a_profile_name():
    x = toy_plane_sweep_inputs()
    p = liga_ref.params("plane-sweep", "upstream")
    p["subsample"] = 1
    by_dict = liga_ref.run("plane-sweep", p, x)["volume"]
    by_text = liga_ref.run("plane-sweep", json.dumps(p), x)["volume"]
    assert np.array_equal(by_dict, by_text)
    assert not np.array_equal(by_dict, liga_ref.run("plane-sweep", "paper", x)["volume"])


def test_run_returns_gradients_with_the_cotangents_and_intermediates_on_request():
    cost = RNG.uniform(-4, 4, (1, 6, 2, 3))
    gt = np.array([[[2.3, 0.0, 2.9], [3.0, 2.5, 0.0]]])
    p = liga_ref.params("depth-loss", "paper")
    p["depth_bins"]["count"] = 6
    x = {"cost": cost, "depth_gt": gt, "d_loss": 1.0}
    assert sorted(liga_ref.run("depth-loss", p, x)) == ["d_cost", "loss", "num_valid"]
    asked = liga_ref.run("depth-loss", p, x, outputs=["target", "loss"])
    assert sorted(asked) == ["loss", "target"]
    assert asked["loss"].shape == () and asked["target"].shape == (1, 6, 2, 3)
    with pytest.raises(liga_ref.Error, match="not a result"):
        liga_ref.run("depth-loss", p, x, outputs=["nonsense"])


# --- errors ----------------------------------------------------------------------------


def test_errors_are_liga_ref_errors_with_the_oracles_message():
    assert issubclass(liga_ref.Error, ValueError)
    x = toy_plane_sweep_inputs()
    with pytest.raises(liga_ref.Error, match="missing tensor `feat_right`"):
        liga_ref.run("plane-sweep", "paper", {"feat_left": x["feat_left"], "focal_baseline": x["focal_baseline"]})
    bad = dict(x, feat_left=x["feat_left"].copy())
    bad["feat_left"][0, 1, 2, 5] = np.nan
    with pytest.raises(liga_ref.Error, match=r"non-finite value NaN in `feat_left` at index \[0, 1, 2, 5\]"):
        liga_ref.run("plane-sweep", "paper", bad)
    with pytest.raises(liga_ref.Error, match="shape error in `feat_right`"):
        liga_ref.run("plane-sweep", "paper", dict(x, feat_right=x["feat_right"][..., :4]))
    with pytest.raises(liga_ref.Error, match="unknown op `plane-swept`"):
        liga_ref.run("plane-swept", "paper", x)
    with pytest.raises(liga_ref.Error, match="unknown profile"):
        liga_ref.params("plane-sweep", "kitti")
    with pytest.raises(liga_ref.Error, match="dtype int64"):
        liga_ref.run("plane-sweep", "paper", dict(x, feat_left=x["feat_left"].astype(np.int64)))
    with pytest.raises(liga_ref.Error, match="missing field `border`"):
        p = liga_ref.params("plane-sweep", "paper")
        del p["border"]
        liga_ref.run("plane-sweep", p, x)


# --- golden cases and compare ------------------------------------------------------------


def test_fixtures_are_the_golden_files(fixtures_dir):
    suite = {f.op: f for f in load_suite(fixtures_dir)}
    for op in liga_ref.ops():
        cases = liga_ref.fixtures(op)
        file = suite[cases[0]["op"]]
        pairs = list(file.cases())
        assert len(cases) == len(pairs) > 0, op
        for c, (group, fc) in zip(cases, pairs):
            assert (c["id"], c["name"], c["flags"], c["params"]) == (fc.id, fc.name, fc.flags, group.params)
            for part in ("inputs", "cotangents", "outputs", "gradients"):
                mine, theirs = c[part], getattr(fc, part)
                assert sorted(mine) == sorted(theirs), (op, c["id"], part)
                for name in mine:
                    assert np.array_equal(mine[name], theirs[name], equal_nan=True), (op, c["id"], name)


def test_run_reproduces_every_golden_case_bit_for_bit():
    for op in liga_ref.ops():
        for c in liga_ref.fixtures(op):
            expected = {**c["outputs"], **c["gradients"]}
            got = liga_ref.run(op, c["params"], {**c["inputs"], **c["cotangents"]}, outputs=sorted(expected))
            for name, e in expected.items():
                assert np.array_equal(got[name], e, equal_nan=True), (op, c["id"], name)


def test_compare_reports_per_tensor_and_names_the_worst_element():
    x = dict(toy_plane_sweep_inputs(), d_volume=RNG.uniform(-1, 1, (1, 4, 72, 3, 8)))
    mine = liga_ref.run("plane-sweep", "paper", x)
    ok = liga_ref.compare("plane-sweep", "paper", x, mine)
    assert ok["passed"] and [t["name"] for t in ok["tensors"]] == ["d_feat_left", "d_feat_right", "volume"]
    assert "tensor" in ok["text"] and "tolerance: outputs atol 1e-12" in ok["text"]
    wrong = {k: v.copy() for k, v in mine.items()}
    wrong["volume"][0, 3, 10, 1, 2] += 1e-9
    del wrong["d_feat_left"]
    report = liga_ref.compare("plane-sweep", "paper", x, wrong)
    assert not report["passed"]
    rows = {t["name"]: t for t in report["tensors"]}
    assert rows["volume"]["worst"]["index"] == [0, 3, 10, 1, 2] and rows["volume"]["failed_elements"] == 1
    assert rows["d_feat_left"]["problem"] == "missing from the candidate"
    assert rows["d_feat_right"]["passed"]
    loose = liga_ref.compare("plane-sweep", "paper", x, wrong, atol=1e-8, forward_only=True)
    assert loose["passed"] and [t["name"] for t in loose["tensors"]] == ["volume"]


# --- paper size, as a PyTorch user would check a port --------------------------------------


def test_paper_size_plane_sweep_matches_the_numpy_variant():
    """Eq. 1 at the paper's size (32 channels, 80 x 312 features, 72 levels), forward and
    backward, against python/plane_sweep_numpy.py (written from the spec). The oracle
    runs on all 32 channels; the (slow) NumPy variant on the first 4, which is enough
    because each channel pair (c, C + c) depends on channel c alone, and the oracle's
    results for those channels are checked to be the same bits either way."""
    rng = np.random.default_rng(1)
    p = liga_ref.params("plane-sweep", "paper")
    x = {
        "feat_left": rng.uniform(-1, 1, (1, 32, 80, 312)),
        "feat_right": rng.uniform(-1, 1, (1, 32, 80, 312)),
        "focal_baseline": np.array([384.38]),
        "d_volume": rng.uniform(-1, 1, (1, 64, 72, 80, 312)),
    }
    full = liga_ref.run("plane-sweep", p, x)
    assert full["volume"].shape == (1, 64, 72, 80, 312)
    c = 4
    channels = np.r_[0:c, 32 : 32 + c]
    sub = {
        "feat_left": np.ascontiguousarray(x["feat_left"][:, :c]),
        "feat_right": np.ascontiguousarray(x["feat_right"][:, :c]),
        "focal_baseline": x["focal_baseline"],
        "d_volume": np.ascontiguousarray(x["d_volume"][:, channels]),
    }
    part = liga_ref.run("plane-sweep", p, sub)
    assert np.array_equal(part["volume"], full["volume"][:, channels])
    assert np.array_equal(part["d_feat_left"], full["d_feat_left"][:, :c])
    assert np.array_equal(part["d_feat_right"], full["d_feat_right"][:, :c])
    volume = ps.forward(p, sub["feat_left"], sub["feat_right"], sub["focal_baseline"])
    d_left, d_right = ps.backward(p, sub["feat_left"], sub["feat_right"], sub["focal_baseline"], sub["d_volume"])
    report = liga_ref.compare("plane-sweep", p, sub, {"volume": volume, "d_feat_left": d_left, "d_feat_right": d_right})
    assert report["passed"], report["text"]


def test_paper_size_depth_loss_matches_scipy():
    """Eq. 6 at the paper's size (288 levels over 320 x 1248 pixels, ~20 000 with LiDAR
    depth), loss and gradient, against SciPy's (log_)softmax and the spec's target
    (python/tests/test_depth_loss.py's `target`)."""
    from test_depth_loss import target

    rng = np.random.default_rng(2)
    p = liga_ref.params("depth-loss", "paper")
    d, h, w = p["depth_bins"]["count"], 320, 1248
    cost = rng.uniform(-4, 4, (1, d, h, w))
    gt = np.where(rng.uniform(size=(1, h, w)) < 20000 / (h * w), rng.uniform(2.0, 59.6, (1, h, w)), 0.0)
    valid = (gt > p["valid_min"]) & (gt < p["valid_max"])
    logits = cost[0][:, valid[0]].T  # (P, D), row-major pixel order
    t = target(p, gt[valid])
    loss = np.mean(-(t * log_softmax(logits, axis=1)).sum(axis=1))
    d_cost = np.zeros((1, d, h, w))
    d_cost[0][:, valid[0]] = ((t.sum(axis=1, keepdims=True) * softmax(logits, axis=1) - t) / valid.sum()).T
    candidate = {"loss": np.array(loss), "num_valid": np.array(float(valid.sum())), "d_cost": d_cost}
    report = liga_ref.compare("depth-loss", p, {"cost": cost, "depth_gt": gt, "d_loss": 1.0}, candidate)
    assert report["passed"], report["text"]
    assert sorted(r["name"] for r in report["tensors"]) == ["d_cost", "loss", "num_valid"]
    assert valid.sum() > 15000
