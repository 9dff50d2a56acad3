"""`verify --precision f32` (issue 15), measured: float32 versions of the independent
NumPy variants pass every golden case, and deliberately wrong float32 variants each
fail with the case named.

Every variant runs entirely in float32: the golden inputs and cotangents are cast to
float32, every intermediate stays float32, and the results are written to the candidate
file as the float64 values of those float32 numbers. Besides `--precision f32`, each
wrong variant is also judged with a global `--tolerance-scale`, at the smallest power
of ten at which the correct float32 variant of the same op passes; the table of both
verdicts is `spec/fixtures.md`, "Float32: discrimination, measured", and
`test_the_discrimination_table_in_the_spec_is_what_we_measure` keeps it honest.

The variants of the first four ops live in this file; every other op's live in a module
`python/tests/f32_<section>.py` beside it, which defines `VARIANTS` (rows
`(op, variant, description)`, one `correct` per op and at least one wrong variant) and
`RUNNERS` (op -> variant name -> a function from the golden fixture to the candidate's
results, as `liga_ref_fixtures.write_candidate` takes them). Rows are ordered by the
ops' order in `fixtures/MANIFEST.json` (the registry's), then as listed.

`LIGA_REF_WRITE_F32_TABLE=1 pytest python/tests/test_float32.py -k discrimination_table`
rewrites the table in the spec from the measurement instead of comparing (then review
the diff).
"""

from __future__ import annotations

import contextlib
import copy
import importlib
import json
import os
import re
from pathlib import Path

import numpy as np
import pytest

import imitation_numpy as im
import grid_sample_numpy as gs
import plane_sweep_numpy as ps
import test_depth_loss as dl
from liga_ref_fixtures import load_suite, write_candidate

F32 = np.float32
SCALES = [10.0**k for k in range(0, 13)]


def fixture_of(fixtures_dir, op):
    (fixture,) = [f for f in load_suite(fixtures_dir) if f.op == op]
    return fixture


def f32(tensors):
    return {k: np.asarray(v, dtype=F32) for k, v in tensors.items()}


# ---------------------------------------------------------------- Eq. 1, plane sweep


@contextlib.contextmanager
def shifted_columns(shift):
    """Every sample column moved by `shift` px (computed in float32)."""
    original = ps._columns

    def moved(params, focal_baseline, width):
        return original(params, focal_baseline, width) + F32(shift)

    ps._columns = moved
    try:
        yield
    finally:
        ps._columns = original


def other_border(params):
    p = copy.deepcopy(params)
    p["border"] = {"upstream_cuda": "zeros_padding", "zeros_padding": "upstream_cuda"}[p["border"]]
    return p


def plane_sweep_results(fixture, params_of=lambda p: p, impl=ps):
    results = []
    for group, case in fixture.cases():
        i = f32(case.inputs)
        g = f32(case.cotangents)["d_volume"]
        params = params_of(group.params)
        volume = impl.forward(params, i["feat_left"], i["feat_right"], i["focal_baseline"])
        d_left, d_right = impl.backward(params, i["feat_left"], i["feat_right"], i["focal_baseline"], g)
        assert volume.dtype == F32 and d_right.dtype == F32, "the variant must stay float32"
        results.append({"id": case.id, "outputs": {"volume": volume}, "gradients": {"d_feat_left": d_left, "d_feat_right": d_right}})
    return results


def plane_sweep_variant(name):
    def run(fixture):
        if name == "half_pixel_shift":
            with shifted_columns(0.5):
                return plane_sweep_results(fixture)
        if name.startswith("shift_"):
            with shifted_columns(float(name.split("_")[1])):
                return plane_sweep_results(fixture)
        if name == "other_border_rule":
            return plane_sweep_results(fixture, other_border)
        if name == "correct_normalised_grid":
            return plane_sweep_results(fixture, impl=gs)
        assert name == "correct", name
        return plane_sweep_results(fixture)

    return run


# ---------------------------------------------------------------- Eq. 6, depth loss


@contextlib.contextmanager
def patched(module, name, replacement):
    original = getattr(module, name)
    setattr(module, name, replacement(original))
    try:
        yield
    finally:
        setattr(module, name, original)


def depth_loss_results(fixture, normaliser_all_pixels=False):
    results = []
    for group, case in fixture.cases():
        i = f32(case.inputs)
        d_loss = F32(case.cotangents["d_loss"])
        loss, nv, tgt, lp, d_cost = dl.numpy_loss(group.params, i["cost"], i["depth_gt"], d_loss)
        assert lp.dtype == F32 and d_cost.dtype == F32 and tgt.dtype == F32, "the variant must stay float32"
        if normaliser_all_pixels:
            n, _, h, w = i["cost"].shape
            scale = F32(nv) / F32(n * h * w)
            loss, d_cost = F32(loss) * scale, d_cost * scale
        results.append(
            {
                "id": case.id,
                "outputs": {"loss": np.array(loss, dtype=F32), "num_valid": np.array(nv), "target": tgt, "log_prob": lp},
                "gradients": {"d_cost": d_cost},
            }
        )
    return results


def depth_loss_variant(name):
    def run(fixture):
        if name == "correct":
            return depth_loss_results(fixture)
        if name == "wrong_normaliser":
            return depth_loss_results(fixture, normaliser_all_pixels=True)
        if name == "half_bin_shift":
            # d(w) at the bin centres where the profile says edges, and vice versa.
            shift = lambda orig: lambda bins, dtype=np.float64: orig(bins, dtype) + np.dtype(dtype).type(0.5 * bins["v_d"])  # noqa: E731
            with patched(dl, "levels", shift):
                return depth_loss_results(fixture)
        if name == "level_shift_1e-3":
            shift = lambda orig: lambda bins, dtype=np.float64: orig(bins, dtype) + np.dtype(dtype).type(1e-3 * bins["v_d"])  # noqa: E731
            with patched(dl, "levels", shift):
                return depth_loss_results(fixture)
        if name == "swapped_axis":
            # log-softmax over the image columns W instead of the depth levels D.
            swap = lambda orig: lambda x, axis=None: orig(x, axis=3)  # noqa: E731
            with patched(dl, "log_softmax", swap):
                return depth_loss_results(fixture)
        if name == "missing_clamp":
            # Upstream's max(sum, 1) dropped: divide by the plain sum.
            def no_clamp(orig):
                def np_maximum(a, b, *args, **kwargs):
                    return a if np.isscalar(b) and b == 1.0 else orig(a, b, *args, **kwargs)

                return np_maximum

            original = np.maximum
            np_proxy = type("np_proxy", (), {})()
            for attr in dir(np):
                if not attr.startswith("__"):
                    setattr(np_proxy, attr, getattr(np, attr))
            np_proxy.maximum = no_clamp(original)
            with patched(dl, "np", lambda orig: np_proxy):
                return depth_loss_results(fixture)
        raise AssertionError(name)

    return run


# ---------------------------------------------------------------- BEV (Eq. 2 section)


def bev_numpy(params, volume, d_bev, merge="channel_major"):
    """Written from spec/voxel_resample.md ("BEV"): pool the vertical axis by f (rows
    beyond f * floor(H / f) dropped), merge (channel, pooled height) into channels."""
    axis, f = params["vertical_axis"], params["factor"]
    v = np.moveaxis(volume, axis, 2)
    n, c, h, r1, r2 = v.shape
    hp = h // f
    pooled = v[:, :, : hp * f].reshape(n, c, hp, f, r1, r2).sum(axis=3) / volume.dtype.type(f)
    if merge == "height_major":  # the wrong order: channel h' * C + c
        pooled = np.swapaxes(pooled, 1, 2)
    bev = pooled.reshape(n, c * hp, r1, r2)
    g = d_bev.reshape(n, c, hp, 1, r1, r2) / d_bev.dtype.type(f)
    dv = np.zeros_like(v)
    dv[:, :, : hp * f] = np.broadcast_to(g, (n, c, hp, f, r1, r2)).reshape(n, c, hp * f, r1, r2)
    return bev, np.moveaxis(dv, 2, axis)


def bev_variant(name):
    def run(fixture):
        results = []
        for group, case in fixture.cases():
            i, g = f32(case.inputs), f32(case.cotangents)
            params = copy.deepcopy(group.params)
            merge = "height_major" if name == "swapped_axis" else "channel_major"
            if name == "mean_over_all_rows":  # wrong normaliser: divide by H / H' instead of f
                h = i["volume"].shape[params["vertical_axis"]]
                bev, dv = bev_numpy(params, i["volume"], g["d_bev"])
                k = F32(params["factor"]) / F32(h / (h // params["factor"]))
                bev, dv = bev * k, dv * k
            else:
                bev, dv = bev_numpy(params, i["volume"], g["d_bev"], merge)
            assert bev.dtype == F32 and dv.dtype == F32
            results.append({"id": case.id, "outputs": {"bev": bev}, "gradients": {"d_volume": dv}})
        return results

    return run


# ---------------------------------------------------------------- Eq. 4, the adapter


def adapter_variant(name):
    def run(fixture):
        results = []
        for group, case in fixture.cases():
            i, g = f32(case.inputs), f32(case.cotangents)
            relu = group.params["relu"] and name != "missing_relu"
            square = i["weight"].shape[0] == i["weight"].shape[1]
            swap = name == "swapped_axis" and square  # (a non-square W.T fails on shape)
            w = i["weight"].T.copy() if swap else i["weight"]
            out, _ = im.adapter_forward(relu, i["feature"], w, i["bias"])
            d_f, d_w, d_b = im.adapter_backward(relu, i["feature"], w, i["bias"], g["d_adapted"])
            if swap:
                d_w = d_w.T
            assert out.dtype == F32 and d_f.dtype == F32 and d_w.dtype == F32
            results.append({"id": case.id, "outputs": {"adapted": out}, "gradients": {"d_feature": d_f, "d_weight": d_w, "d_bias": d_b}})
        return results

    return run


# ---------------------------------------------------------------- the table

# (op, variant, description); "correct" and every "correct_<how>" (another correct way to
# write the op in float32) must pass, every other must fail.
VARIANTS = [
    ("plane_sweep", "correct", "python/plane_sweep_numpy.py in float32"),
    ("plane_sweep", "correct_normalised_grid", "python/grid_sample_numpy.py in float32: positions normalised for align_corners=True and un-normalised by a 2D bilinear grid_sample (columns and rows)"),
    ("plane_sweep", "half_pixel_shift", "sample columns + 0.5 px (pixel centres instead of corners)"),
    ("plane_sweep", "other_border_rule", "upstream_cuda and zeros_padding swapped"),
    ("plane_sweep", "shift_1e-3_px", "sample columns + 1e-3 px"),
    ("plane_sweep", "shift_1e-4_px", "sample columns + 1e-4 px"),
    ("depth_loss", "correct", "the NumPy/SciPy loss of python/tests/test_depth_loss.py in float32"),
    ("depth_loss", "wrong_normaliser", "loss and gradient averaged over every pixel, not the N_gt valid ones"),
    ("depth_loss", "missing_clamp", "Gaussian/Laplacian target divided by its sum instead of max(sum, 1)"),
    ("depth_loss", "swapped_axis", "log-softmax over W instead of D"),
    ("depth_loss", "half_bin_shift", "levels d(w) moved by half an interval"),
    ("depth_loss", "level_shift_1e-3", "levels d(w) moved by 1e-3 of an interval"),
    ("imitation_adapter", "correct", "python/imitation_numpy.py adapter in float32"),
    ("imitation_adapter", "swapped_axis", "1x1 convolution with W transposed (C_in and C_out swapped; square W only)"),
    ("imitation_adapter", "missing_relu", "the ReLU left out where the parameters ask for it"),
    ("bev", "correct", "a NumPy reshape-and-mean BEV (this file) in float32"),
    ("bev", "swapped_axis", "channels merged height-major (h' * C + c) instead of channel-major"),
    ("bev", "mean_over_all_rows", "divided by H / H' instead of f (differs where rows are dropped)"),
]

RUNNERS = {
    "plane_sweep": plane_sweep_variant,
    "depth_loss": depth_loss_variant,
    "bev": bev_variant,
    "imitation_adapter": adapter_variant,
}


def _collect_plugins():
    """VARIANTS and RUNNERS of every `f32_*.py` beside this file, merged in, and all rows
    ordered by the registry's op order (fixtures/MANIFEST.json)."""
    here = Path(__file__).resolve().parent
    for path in sorted(here.glob("f32_*.py")):
        module = importlib.import_module(path.stem)
        for op, runner in module.RUNNERS.items():
            assert op not in RUNNERS, f"{path.name}: op {op} already has float32 variants"
            RUNNERS[op] = runner
        VARIANTS.extend(module.VARIANTS)
    manifest = json.loads((here.parents[1] / "fixtures" / "MANIFEST.json").read_text())
    order = {f["op"]: k for k, f in enumerate(manifest["files"])}
    missing = sorted({op for op, _, _ in VARIANTS} - order.keys())
    assert not missing, f"float32 variants for ops not in the manifest: {missing}"
    VARIANTS.sort(key=lambda row: order[row[0]])  # stable: the listed order within an op
    for op in {op for op, _, _ in VARIANTS}:
        assert (op, "correct") in {(o, v) for o, v, _ in VARIANTS}, f"op {op} has no correct float32 variant"
        assert op in RUNNERS, f"op {op} has variants but no runner"


_collect_plugins()


def is_correct(variant):
    return variant == "correct" or variant.startswith("correct_")


def results_of(fixtures_dir, op, variant):
    fixture = fixture_of(fixtures_dir, op)
    return fixture, RUNNERS[op](variant)(fixture)


def verify(run_liga_ref, directory, op, *extra):
    return run_liga_ref("verify", "--candidate", str(directory), "--op", op, *extra)


def failing_cases(stdout, op):
    return sorted({int(m) for m in re.findall(rf"^FAIL {op} case (\d+) ", stdout, flags=re.M)})


class Judged:
    """One float32 variant, computed once and judged by `verify --precision f32`; the
    per-variant tests and the discrimination table below read the same judgement
    (each variant used to be computed and judged twice)."""

    def __init__(self, fixtures_dir, directory, run_liga_ref, op, variant):
        self.fixture, results = results_of(fixtures_dir, op, variant)
        self.directory = directory
        write_candidate(directory, op, f"{op} numpy float32, {variant}", results)
        self.n = sum(1 for _ in self.fixture.cases())
        self.f32 = verify(run_liga_ref, directory, op, "--precision", "f32")


@pytest.fixture(scope="module")
def judged(fixtures_dir, tmp_path_factory, run_liga_ref):
    cache = {}

    def get(op, variant):
        if (op, variant) not in cache:
            directory = tmp_path_factory.mktemp(f"{op}-{variant}")
            cache[(op, variant)] = Judged(fixtures_dir, directory, run_liga_ref, op, variant)
        return cache[(op, variant)]

    return get


def smallest_passing_scale(run_liga_ref, directory, op):
    """The smallest of SCALES at which `verify --tolerance-scale` passes, by bisection:
    a larger scale widens every allowance, so passing is monotone in the scale."""
    passes = lambda s: verify(run_liga_ref, directory, op, "--tolerance-scale", repr(s)).returncode == 0
    lo, hi = 0, len(SCALES) - 1
    if not passes(SCALES[hi]):
        return None
    while lo < hi:
        mid = (lo + hi) // 2
        if passes(SCALES[mid]):
            hi = mid
        else:
            lo = mid + 1
    return SCALES[lo]


@pytest.mark.parametrize("op, variant", [(op, v) for op, v, _ in VARIANTS if is_correct(v)])
def test_the_float32_numpy_variant_passes_every_case(judged, op, variant):
    j = judged(op, variant)
    done = j.f32
    assert done.returncode == 0, done.stdout + done.stderr
    assert f"{j.n} of {j.n} cases passed" in done.stdout, done.stdout


@pytest.mark.parametrize("op, variant", [(op, v) for op, v, _ in VARIANTS if not is_correct(v)])
def test_a_wrong_float32_variant_fails_naming_the_case(judged, op, variant):
    j = judged(op, variant)
    done = j.f32
    assert done.returncode == 1, done.stdout + done.stderr
    failed = failing_cases(done.stdout, op)
    assert failed, done.stdout
    names = {c.id: c.name for _, c in j.fixture.cases()}
    for case_id in failed:
        assert f"FAIL {op} case {case_id} ({names[case_id]})" in done.stdout, done.stdout


def measure(judged, run_liga_ref):
    """Rows (op, variant, cases failed with --precision f32, smallest passing global
    scale of the correct variant, cases failed at that scale), one per VARIANTS entry."""
    rows = []
    scale = {}
    for op, variant, _ in VARIANTS:
        j = judged(op, variant)
        n = j.n
        f32_failed = len(failing_cases(j.f32.stdout, op))
        if variant == "correct":
            scale[op] = smallest_passing_scale(run_liga_ref, j.directory, op)
        s = scale[op]
        scaled_failed = len(failing_cases(verify(run_liga_ref, j.directory, op, "--tolerance-scale", repr(s)).stdout, op)) if s else n
        rows.append((op, variant, f"{f32_failed}/{n}", f"1e{int(round(np.log10(s)))}" if s else "none", f"{scaled_failed}/{n}"))
    return rows


def spec_table(repo):
    text = (repo / "spec" / "fixtures.md").read_text()
    block = text.split("<!-- discrimination table: begin -->")[1].split("<!-- discrimination table: end -->")[0]
    rows = []
    for line in block.strip().splitlines()[2:]:
        cells = [c.strip().strip("`") for c in line.strip().strip("|").split("|")]
        rows.append((cells[0], cells[1], cells[3], cells[4], cells[5]))
    return rows


def write_spec_table(repo, measured):
    """Rewrites the table between the markers in spec/fixtures.md from `measured`."""
    descriptions = {(op, v): d for op, v, d in VARIANTS}
    head = (
        "| op | variant (float32) | what is wrong | failing cases, `--precision f32` "
        "| smallest global `--tolerance-scale` passing the correct variant | failing cases at that scale |\n"
        "|---|---|---|---|---|---|\n"
    )
    body = "".join(f"| `{op}` | `{v}` | {descriptions[(op, v)]} | {a} | {s} | {b} |\n" for op, v, a, s, b in measured)
    path = repo / "spec" / "fixtures.md"
    text = path.read_text()
    begin, end = "<!-- discrimination table: begin -->", "<!-- discrimination table: end -->"
    before, rest = text.split(begin)
    after = rest.split(end)[1]
    path.write_text(before + begin + "\n" + head + body + end + after)


def test_the_discrimination_table_in_the_spec_is_what_we_measure(judged, run_liga_ref, repo):
    measured = measure(judged, run_liga_ref)
    if os.environ.get("LIGA_REF_WRITE_F32_TABLE") == "1":
        write_spec_table(repo, measured)
    assert spec_table(repo) == measured, "\n".join(" | ".join(r) for r in measured)
