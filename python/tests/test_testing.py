"""liga_ref.testing: the harness a Python user's pytest calls (the Rust conformance
driver behind it, src/suite/conformance.rs, via pyext/src/lib.rs `_check`).

What it must do with a bad candidate (issue 21, "Bad input"): a `fn` that raises,
returns the wrong names or shapes, NaN, float16 or not a dict gets a report naming the
case and the problem, never an interpreter crash and never a pass.
"""

import os

import numpy as np
import pytest

try:
    import liga_ref
    from liga_ref.testing import assert_conforms, check
except ImportError as e:  # pragma: no cover - depends on the environment
    if os.environ.get("LIGA_REF_REQUIRE_MODULE") == "1":
        raise
    pytest.skip(f"the liga_ref Python module is not installed ({e})", allow_module_level=True)


def oracle(op):
    def fn(inputs, params):
        return liga_ref.run(op, params, inputs)

    return fn


def test_the_oracle_conforms_to_itself_in_both_precisions():
    for precision in ("f64", "f32"):
        report = check("box-encode", oracle("box-encode"), precision=precision, random=30)
        assert report["passed"] and report["random_cases"] == 30
        assert "conformance: PASS" in report["text"] and str(report) == report["text"]
    assert_conforms("plane-sweep", oracle("plane-sweep"), random=10)


def test_the_candidate_gets_integer_tensors_as_int64_and_full_params():
    seen = {}

    def fn(inputs, params):
        seen.setdefault("dtypes", {k: v.dtype for k, v in inputs.items()})
        seen.setdefault("params", params)
        return liga_ref.run("target-assign", params, inputs)

    check("target-assign", fn, random=0)
    assert seen["dtypes"]["gt_classes"] == np.int64
    assert seen["dtypes"]["gt_boxes"] == np.float64
    assert set(seen["params"]) >= set(liga_ref.params("target-assign", "paper"))


def failing(op, fn, **options):
    with pytest.raises(AssertionError) as caught:
        check(op, fn, **options)
    return str(caught.value)


def test_a_fn_that_raises_fails_with_its_message():
    def fn(inputs, params):
        raise RuntimeError("CUDA error: out of memory (simulated)")

    text = failing("iou3d-elementwise", fn, random=3)
    assert "fn raised RuntimeError: CUDA error: out of memory (simulated)" in text
    assert "FAIL iou3d_elementwise case 1 " in text and "random case seed" in text


def test_wrong_names_shapes_nan_float16_and_non_dicts_are_reported():
    op = "iou3d-elementwise"
    good = oracle(op)

    def renamed(inputs, params):
        out = good(inputs, params)
        out["IoU"] = out.pop("iou")
        return out

    text = failing(op, renamed, random=2)
    assert "missing from the candidate's results (the op's output `iou`)" in text
    assert "`iou3d_elementwise` has no result of that name" in text and "IoU" in text

    def reshaped(inputs, params):
        out = good(inputs, params)
        out["iou"] = out["iou"][:, None]
        return out

    assert "shape" in failing(op, reshaped, random=2)

    def nan(inputs, params):
        out = good(inputs, params)
        out["iou"] = np.full_like(out["iou"], np.nan)
        return out

    assert "NaN" in failing(op, nan, random=2)

    def half(inputs, params):
        return {k: v.astype(np.float16) for k, v in good(inputs, params).items()}

    assert "has dtype float16" in failing(op, half, random=2)

    def listed(inputs, params):
        return list(good(inputs, params).values())

    assert "fn returned a list, not a dict of arrays" in failing(op, listed, random=2)

    def strings(inputs, params):
        return dict(good(inputs, params), iou=np.array(["x"] * len(inputs["boxes_a"])))

    assert "dtype <U1" in failing(op, strings, random=2)


def test_a_random_failure_is_shrunk_and_reproduced_by_its_seed():
    """A candidate wrong only on batches of 3 or more pairs: the harness finds it,
    shrinks it to exactly 3 pairs, and the reported seed alone reproduces it."""
    op = "iou3d-elementwise"

    def fn(inputs, params):
        out = oracle(op)(inputs, params)
        if len(inputs["boxes_a"]) >= 3:
            out["height_overlap"] = out["height_overlap"] + 1.0
        return out

    text = failing(op, fn, random=100, golden=False)
    report = liga_ref._liga_ref._check(op, fn, random=100, golden=False)
    f = report["failure"]
    assert f["shapes"]["boxes_a"] == [3, 7] and f["size"] == 3 * 7 * 2 + 3
    assert f"reproduce with random=1, seed={f['seed']}" in text
    again = liga_ref._liga_ref._check(op, fn, random=1, seed=f["seed"], golden=False)
    assert again["failure"]["shapes"] == f["shapes"]


def test_fixed_params_and_profile_and_flags():
    seen = []

    def fn(inputs, params):
        seen.append(params)
        return liga_ref.run("depth-loss", params, inputs)

    check("depth-loss", fn, params={"target": {"kind": "bilinear"}}, profile="upstream", random=5)
    random_params = seen[-5:]
    assert all(p["target"] == {"kind": "bilinear"} and p["profile"] == "upstream" for p in random_params)
    with pytest.raises(liga_ref.Error, match="give a dict"):
        check("depth-loss", fn, params="paper")
    with pytest.raises(liga_ref.Error, match="unknown op"):
        check("depth-lost", fn)
    with pytest.raises(liga_ref.Error, match="must be callable"):
        check("depth-loss", 3)


def test_keyboard_interrupt_stops_the_check():
    calls = []

    def fn(inputs, params):
        calls.append(1)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        check("box-encode", fn, random=50)
    assert len(calls) == 1


def test_every_op_is_judged_in_float32_mode():
    """Issue 21, "for every op": no op is left out of float32 judging, depth-metrics
    (counts, decisions and medians; its float32 model) included. The oracle's results
    rounded to float32 conform in f32 mode for every op."""

    def rounded(op):
        def fn(inputs, params):
            out = liga_ref.run(op, params, inputs)
            return {k: (np.asarray(v, dtype=np.float32) if np.asarray(v).dtype.kind == "f" else v) for k, v in out.items()}

        return fn

    for op in liga_ref.ops():  # the cases of the Rust twin (tests/conformance.rs): seed 1, 40 random
        report = check(op, rounded(op), precision="f32", random=40, seed=1)
        assert report["passed"], report["text"]


def test_depth_metrics_in_float32_mode_catches_the_other_median_rule():
    op = "depth-metrics"

    def f32_eval(inputs, params):
        p = dict(params, valid_min=float(np.float32(params["valid_min"])), valid_max=float(np.float32(params["valid_max"])))
        x = {k: np.asarray(v, dtype=np.float32) for k, v in inputs.items()}
        return liga_ref.run(op, p, x)

    def other_rule(inputs, params):
        p = dict(params, median={"mean": "lower", "lower": "mean"}[params["median"]])
        return liga_ref.run(op, p, inputs)

    report = check(op, f32_eval, precision="f32", random=100, seed=5)
    assert report["passed"] and report["random_cases"] == 100, report["text"]
    text = failing(op, other_rule, precision="f32", random=100, seed=5)
    assert "median" in text
