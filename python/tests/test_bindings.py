"""The in-process Python module `liga_ref` (pyext/src/lib.rs), used the way a PyTorch or NumPy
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
    from liga_ref import _liga_ref  # noqa: F401  (the package imports without it)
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
    # float16 cannot carry what the oracle judges; complex and bool (for a real tensor)
    # are no numbers it takes. (Integer arrays are exact data: test_integer_* below.)
    with pytest.raises(liga_ref.Error, match="tensor `feat_left` has dtype float16"):
        liga_ref.run("plane-sweep", "paper", dict(x, feat_left=x["feat_left"].astype(np.float16)))
    with pytest.raises(liga_ref.Error, match="tensor `feat_left` has dtype complex128"):
        liga_ref.run("plane-sweep", "paper", dict(x, feat_left=x["feat_left"].astype(np.complex128)))
    with pytest.raises(liga_ref.Error, match="`feat_left` has dtype bool, but `feat_left` is a real tensor"):
        liga_ref.run("plane-sweep", "paper", dict(x, feat_left=x["feat_left"] > 0))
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


# --- issue 21: float32 judging, verify, inputs, integer tensors ---------------------------


def f32_rounded(results):
    """The oracle's results rounded to float32: what a correct float32 port returns (to
    within its own rounding), judged by the float32 models."""
    return {k: (v.astype(np.float32) if v.dtype == np.float64 else v) for k, v in results.items()}


def npz_arrays(path):
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def test_compare_f32_is_the_clis_report(run_liga_ref, tmp_path):
    """`compare(..., precision="f32")` prints, word for word, what `liga-ref compare
    --precision f32` prints on the same inputs and candidate, passing and failing."""
    x = liga_ref.inputs("iou3d-elementwise", "paper", size="toy", seed=4)
    mine = f32_rounded(liga_ref.run("iou3d-elementwise", "paper", x))
    wrong = dict(mine, iou=mine["iou"].copy())
    wrong["iou"][0] += np.float32(1e-3)
    np.savez(tmp_path / "in.npz", **x)
    for name, cand in (("ok", mine), ("wrong", wrong)):
        np.savez(tmp_path / f"{name}.npz", **cand)
        done = run_liga_ref(
            "compare", "iou3d-elementwise", "--profile", "paper", "--inputs", str(tmp_path / "in.npz"),
            "--candidate", str(tmp_path / f"{name}.npz"), "--precision", "f32",
        )
        report = liga_ref.compare("iou3d-elementwise", "paper", x, cand, precision="f32")
        assert report["text"] == done.stdout, name
        assert report["passed"] == (done.returncode == 0) == (name == "ok"), (name, done.stderr)
        assert report["precision"] == "f32" and report["float32"]["model"] == "iou3d_elementwise"
    rows = {t["name"]: t for t in report["tensors"]}
    assert rows["iou"]["failed_elements"] == 1 and rows["iou"]["worst"]["index"] == [0]
    assert rows["iou"]["worst"]["allowed"] < 1e-3


def test_compare_f32_lists_the_exempt_elements():
    """A golden case with float32-unstable elements: the report lists them (the same
    elements as the fixture's f32_unstable) and exempts them, a wrong value there
    included; a wrong value elsewhere fails."""
    op = "iou3d-elementwise"
    case = next(c for c in liga_ref.fixtures(op) if c["f32_unstable"] and c["cotangents"])
    x = {**case["inputs"], **case["cotangents"]}
    mine = f32_rounded(liga_ref.run(op, case["params"], x))
    report = liga_ref.compare(op, case["params"], x, mine, precision="f32")
    assert report["passed"], report["text"]
    listed = {t["name"]: t["exempt_elements"] for t in report["tensors"] if t["exempt"]}
    assert listed == {k: v for k, v in case["f32_unstable"].items() if v}
    assert report["float32"]["exempt"] == sum(len(v) for v in listed.values()) > 0
    name, indices = next(iter(listed.items()))
    moved = dict(mine)
    moved[name] = mine[name].astype(np.float64) + 0.0
    moved[name][tuple(indices[0])] += 10.0
    assert liga_ref.compare(op, case["params"], x, moved, precision="f32")["passed"]
    stable = [i for i in np.ndindex(mine[name].shape) if list(i) not in indices]
    if stable:
        moved[name][stable[0]] += 10.0
        assert not liga_ref.compare(op, case["params"], x, moved, precision="f32")["passed"]


def test_compare_f32_rejects_f64_tolerances_and_unknown_precisions():
    x = toy_plane_sweep_inputs()
    mine = liga_ref.run("plane-sweep", "paper", x)
    with pytest.raises(liga_ref.Error, match="atol/rtol apply to the f64 tolerances only"):
        liga_ref.compare("plane-sweep", "paper", x, mine, atol=1e-3, precision="f32")
    with pytest.raises(liga_ref.Error, match="unknown precision `f16`"):
        liga_ref.compare("plane-sweep", "paper", x, mine, precision="f16")
    # f64 judging still fails a float32 port where f32 judging passes it.
    assert not liga_ref.compare("plane-sweep", "paper", x, f32_rounded(mine))["passed"]
    assert liga_ref.compare("plane-sweep", "paper", x, f32_rounded(mine), precision="f32")["passed"]


def test_fixtures_carry_the_float32_allowances(fixtures_dir):
    suite = {f.op: f for f in load_suite(fixtures_dir)}
    for op in liga_ref.ops():
        cases = liga_ref.fixtures(op)
        file = suite[cases[0]["op"]]
        for c, (_, fc) in zip(cases, file.cases()):
            tol = c["f32_tolerance"]
            assert tol is not None, (op, c["id"])  # every op has a float32 model
            assert sorted(tol) == sorted({**c["outputs"], **c["gradients"]}), (op, c["id"])
            for name, allowed in tol.items():
                expected = {**c["outputs"], **c["gradients"]}[name]
                assert allowed.shape == expected.shape and np.all(allowed > 0), (op, c["id"], name)
            unstable = {k: v for k, v in c["f32_unstable"].items() if v}
            assert unstable == {k: [list(i) for i in v] for k, v in fc.f32_unstable.items() if v}, (op, c["id"])


def test_verify_judges_like_the_cli(run_liga_ref, tmp_path):
    """`verify(op, results, precision=...)` against `liga-ref verify` on the same results
    (written as a candidate file): the same passes, failures and exempt counts."""
    from liga_ref_fixtures import write_candidate

    op = "iou3d-elementwise"
    cases = liga_ref.fixtures(op)
    results = []
    for c in cases:
        got = liga_ref.run(op, c["params"], {**c["inputs"], **c["cotangents"]})
        outs = {k: np.asarray(v, dtype=np.float32).astype(np.float64) for k, v in got.items() if k in c["outputs"]}
        grads = {k: np.asarray(v, dtype=np.float32).astype(np.float64) for k, v in got.items() if k in c["gradients"]}
        results.append({"id": c["id"], "outputs": outs, "gradients": grads})
    results[1]["outputs"]["iou"] = results[1]["outputs"]["iou"] + 1e-3
    del results[2]
    write_candidate(tmp_path, cases[0]["op"], "float32-rounded oracle", results)
    for precision in ("f64", "f32"):
        mine = liga_ref.verify(op, results, precision=precision)
        done = run_liga_ref("verify", "--fixtures", "fixtures", "--candidate", str(tmp_path), "--op", op, "--precision", precision)
        assert not mine["passed"] and done.returncode == 1, done.stderr
        assert f"{mine['passed_cases']} of {mine['cases']} cases passed" in done.stdout
        assert f"{mine['passed_cases']} of {mine['cases']} cases passed" in mine["text"]
        failed = sorted(f["id"] for f in mine["failures"])
        assert failed == sorted(int(line.split()[3]) for line in done.stdout.splitlines() if line.startswith("FAIL")), done.stdout
        assert cases[2]["id"] in failed and cases[1]["id"] in failed
        if precision == "f32":
            assert mine["exempt_elements"] > 0
            assert f"exempt {mine['exempt_elements']} element(s) in {mine['exempt_cases']} case(s)" in done.stdout
    # f32 passes every float32-rounded case except the two broken ones; f64 fails more.
    assert liga_ref.verify(op, results, precision="f32")["passed_cases"] == len(cases) - 2
    assert liga_ref.verify(op, results, precision="f64")["passed_cases"] < len(cases) - 2
    with pytest.raises(liga_ref.Error, match="appears more than once"):
        liga_ref.verify(op, [results[0], results[0]])
    extra = liga_ref.verify(op, results + [{"id": 999, "outputs": {}}])
    assert any(f["id"] == 999 and "not in the fixture file" in f["reasons"][0] for f in extra["failures"])


@pytest.mark.parametrize("seed", [0, 7])
def test_inputs_are_the_clis_bit_for_bit(run_liga_ref, tmp_path, seed):
    """`inputs(op, ...)` and `liga-ref inputs` give the same values, bit for bit, for
    every op at toy size (integer-valued tensors: int64 here, float64 in the file, the
    same numbers), with and without cotangents."""
    for op in liga_ref.ops():
        for cotangents in (True, False):
            path = tmp_path / f"{op}-{seed}-{cotangents}.npz"
            args = ["inputs", op, "--profile", "paper", "--size", "toy", "--seed", str(seed), "--out", str(path)]
            done = run_liga_ref(*(args + ([] if cotangents else ["--no-cotangents"])))
            assert done.returncode == 0, done.stderr
            cli = npz_arrays(path)
            mine = liga_ref.inputs(op, "paper", size="toy", seed=seed, cotangents=cotangents)
            assert sorted(mine) == sorted(cli), op
            kinds = {t["name"]: t["kind"] for t in liga_ref.tensors(op)}
            for name, a in mine.items():
                b = cli[name]
                assert a.shape == b.shape, (op, name)
                if kinds.get(name, "real") == "real":
                    assert a.dtype == np.float64 and np.array_equal(a.view(np.uint64), b.view(np.uint64)), (op, name)
                else:
                    assert a.dtype == np.int64 and np.array_equal(a.astype(np.float64), b), (op, name)


def test_inputs_at_paper_size_and_other_parameters(run_liga_ref, tmp_path):
    p = liga_ref.params("iou3d-elementwise", "upstream")
    path = tmp_path / "p.npz"
    (tmp_path / "p.json").write_text(json.dumps(p))
    done = run_liga_ref("inputs", "iou3d-elementwise", "--params", str(tmp_path / "p.json"), "--size", "paper", "--seed", "5", "--out", str(path))
    assert done.returncode == 0, done.stderr
    cli = npz_arrays(path)
    mine = liga_ref.inputs("iou3d-elementwise", p, size="paper", seed=5)
    assert all(np.array_equal(mine[k].view(np.uint64), cli[k].view(np.uint64)) for k in cli)
    assert not np.array_equal(mine["boxes_a"], liga_ref.inputs("iou3d-elementwise", p, size="paper", seed=6)["boxes_a"])
    with pytest.raises(liga_ref.Error, match="unknown size `huge`"):
        liga_ref.inputs("iou3d-elementwise", size="huge")


def test_tensors_name_the_element_kinds():
    kinds = {t["name"]: t["kind"] for t in liga_ref.tensors("target-assign")}
    assert kinds["gt_classes"] == "integer" and kinds["labels"] == "integer" and kinds["forced"] == "mask"
    assert {t["kind"] for t in liga_ref.tensors("plane-sweep")} == {"real"}


def test_integer_tensors_go_in_as_integers_and_come_out_as_int64():
    """Issue 21: `target-assign` takes `gt_classes` as int64 (as PyTorch holds it) and
    returns `labels`, `gt_index`, `forced` as int64, the same values as with float64
    input."""
    op = "target-assign"
    x = liga_ref.inputs(op, "paper", size="toy", seed=1)
    assert x["gt_classes"].dtype == np.int64
    as_float = {k: v.astype(np.float64) for k, v in x.items()}
    a = liga_ref.run(op, "paper", x)
    b = liga_ref.run(op, "paper", as_float)
    kinds = {t["name"]: t["kind"] for t in liga_ref.tensors(op)}
    for name in a:
        assert np.array_equal(a[name], b[name]), name
        assert a[name].dtype == (np.float64 if kinds[name] == "real" else np.int64), name
    for dtype in (np.int32, np.uint8, np.int16):
        c = liga_ref.run(op, "paper", dict(x, gt_classes=x["gt_classes"].astype(dtype)))
        assert np.array_equal(c["labels"], a["labels"]), dtype
    too_big = x["gt_classes"].copy()
    too_big.flat[-1] = 2**53 + 1
    with pytest.raises(liga_ref.Error, match=r"integer 9007199254740993 at index \[.*\] is beyond ±2\^53"):
        liga_ref.run(op, "paper", dict(x, gt_classes=too_big))
    # A compare takes the candidate's labels as int64 too, and == holds.
    assert liga_ref.compare(op, "paper", x, a)["passed"]


def test_masks_may_be_bool_arrays():
    """A mask input (`fg_mask` of imitation-scale-update) may be a bool array: the same
    results as 0/1 floats."""
    op = "imitation-scale-update"
    names = {t["name"]: t["kind"] for t in liga_ref.tensors(op)}
    assert names["fg_mask"] == "mask"
    x = liga_ref.inputs(op, "paper", size="toy", seed=2)
    as_bool = dict(x, fg_mask=x["fg_mask"] != 0)
    a, b = liga_ref.run(op, "paper", x), liga_ref.run(op, "paper", as_bool)
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert a["updated"].dtype == np.int64 and a["positive_cells"].dtype == np.int64


def test_fixtures_hand_integer_tensors_out_as_int64():
    c = liga_ref.fixtures("target-assign")[0]
    assert c["inputs"]["gt_classes"].dtype == np.int64
    assert c["outputs"]["labels"].dtype == np.int64


def test_the_module_documents_itself():
    import pydoc

    text = pydoc.render_doc(liga_ref, renderer=pydoc.plaintext)
    assert "deterministic float64 reference implementation" in text
    for name in ("ops", "params", "tensors", "run", "compare", "verify", "fixtures", "inputs", "testing"):
        assert name in liga_ref.__all__ and name in liga_ref.__doc__, name
    for f in (liga_ref.ops, liga_ref.params, liga_ref.tensors, liga_ref.run, liga_ref.compare, liga_ref.verify, liga_ref.fixtures, liga_ref.inputs, liga_ref.testing.check, liga_ref.testing.assert_conforms):
        assert f.__doc__ and ">>>" in f.__doc__, f.__name__
    import liga_ref._liga_ref as native
    from pathlib import Path

    stub = Path(liga_ref.__file__).with_name("_liga_ref.pyi").read_text()
    for name in ("ops", "params", "tensors", "run", "compare", "verify", "fixtures", "inputs", "_check"):
        assert hasattr(native, name) and f"def {name}(" in stub, name
    assert Path(liga_ref.__file__).with_name("py.typed").exists()


# ------------------------------------------------- traces, in process (liga_ref.trace)


def _without_timings(value):
    if isinstance(value, dict):
        return {k: _without_timings(v) for k, v in value.items() if k != "run_seconds"}
    if isinstance(value, list):
        return [_without_timings(v) for v in value]
    return value


def test_trace_check_and_extract_in_process_match_the_binary(repo, liga_ref_bin, tmp_path):
    """The compiled module's `trace_check` and `trace_extract` (what `liga_ref.trace.check`
    and `extract` use when the module is installed) give the binary's report and files,
    on the golden toy trace and on a copy with a planted error in `bev/bev`."""
    import subprocess

    from liga_ref import _liga_ref as native
    from liga_ref import trace as tr

    golden = repo / "fixtures" / "trace_toy_train_upstream.npz"
    with np.load(golden) as z:
        members = {k: z[k] for k in z.files}
    members["bev/bev"] = members["bev/bev"] + 1e-3
    planted = tmp_path / "planted.npz"
    np.savez(planted, **members)
    for path, first in [(golden, None), (planted, "bev")]:
        for precision in ["f64", "f32"]:
            report, text = tr.check(path, precision=precision)  # the module
            direct, direct_text = native.trace_check(str(path), precision=precision)
            assert _without_timings(direct) == _without_timings(report) and direct_text.splitlines()[0] == text.splitlines()[0]
            done = subprocess.run(
                [str(liga_ref_bin), "trace", "check", str(path), "--precision", precision, "--json"],
                capture_output=True, text=True,
            )
            assert _without_timings(report) == _without_timings(json.loads(done.stdout)), (path, precision)
            assert report["first_divergent"] == first and tr.first_divergent(report) == first
            assert ("bev" in text) and (first is None or "FAIL" in text)
        in_process = tr.extract(path, "bev")
        by_binary = tr.extract(path, "bev", binary=str(liga_ref_bin))
        assert in_process["op"] == by_binary["op"] == "bev"
        assert in_process["params"] == by_binary["params"]
        assert in_process["missing"] == by_binary["missing"] == []
        for part in ("inputs", "recorded"):
            assert sorted(in_process[part]) == sorted(by_binary[part])
            for k, v in by_binary[part].items():
                np.testing.assert_array_equal(np.asarray(in_process[part][k], dtype=np.float64), v)
        with np.load(path) as z:
            np.testing.assert_array_equal(in_process["recorded"]["bev"], z["bev/bev"])
    with pytest.raises(Exception, match="not a node"):
        tr.extract(golden, "no-such-node")
