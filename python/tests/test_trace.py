"""Issue 22, the proof that a trace localises.

`python/pipeline_numpy.py` computes one whole LIGA-Stereo step (upstream profile, toy
size) with the independent NumPy variants of every op, at f64 and in float32, and records
it with `liga_ref.trace.Recorder`. The clean trace must pass every node; each planted bug
(one per stage, `pipeline_numpy.BUGS`) must make exactly its own node fail, no other
node flagged, so the first divergent node is the planted one. Two judges:

* `liga-ref compare`, node by node (`trace_by_compare.py`): needs only the per-op CLI;
* `liga-ref trace check --json` (when the binary has the `trace` subcommand).

The table "Planted bugs, measured" in spec/trace.md is this measurement;
`LIGA_REF_WRITE_TRACE_TABLE=1 pytest python/tests/test_trace.py -k table` rewrites it
(then review the diff), otherwise the test fails when the table differs.
"""

from __future__ import annotations

import json
import os
import re
import subprocess

import numpy as np
import pytest

import pipeline_numpy as pn
import trace_by_compare as tc

tr = pn.trace_module()
PRECISIONS = ["f64", "f32"]
CASES = [(profile, bug, p) for profile in pn.PROFILES for bug in pn.bugs_of(profile) for p in PRECISIONS]


def expected_node(bug, precision):
    """The node the bug must be localised to (None: float32 cannot see it, see
    pipeline_numpy.FLOAT32_INVISIBLE)."""
    if precision == "f32" and bug in pn.FLOAT32_INVISIBLE:
        return None
    return pn.BUGS[bug][0]


def order_of(profile, bug):
    return pn.order(profile, "inference" if bug in pn.INFERENCE_BUGS else "train")


# ---------------------------------------------------------------- the Recorder (no binary)


def test_recorder_round_trip(tmp_path):
    rec = tr.Recorder(profile="upstream", step="train")
    rec.params("bev", {"profile": "upstream", "vertical_axis": 2, "factor": 4})
    v = np.arange(24, dtype=np.float64).reshape(1, 2, 4, 3, 1)
    rec.record("bev", volume=v, d_bev=[[[[1.0]]]])
    rec.record("imitation-mask:bev", fg_mask=np.array([[True, False]]))
    rec.tensor("anchors-2d", "num_level_anchors", np.array([4, 2], dtype=np.int32))
    rec.tensor("bev", "bev", np.float32(2.5))
    v[0, 0, 0, 0, 0] = -7.0  # a later in-place change of the caller's array does not reach the trace
    path = rec.save(tmp_path / "t.npz")
    header, tensors = tr.load(path)
    assert header == {"format": "liga-ref-trace", "version": 1, "profile": "upstream", "step": "train", "params": {"bev": {"profile": "upstream", "vertical_axis": 2, "factor": 4}}}
    assert sorted(tensors) == ["anchors-2d/num_level_anchors", "bev/bev", "bev/d_bev", "bev/volume", "imitation-mask:bev/fg_mask"]
    assert tensors["bev/volume"][0, 0, 0, 0, 0] == 0.0 and tensors["bev/volume"].dtype == np.float64
    assert tensors["bev/bev"].dtype == np.float32 and tensors["bev/bev"].shape == ()
    assert tensors["anchors-2d/num_level_anchors"].dtype == np.int64
    assert tensors["imitation-mask:bev/fg_mask"].dtype == np.bool_
    with np.load(path) as z:  # the header member as the format says: 1-D uint8 UTF-8 JSON
        raw = z["__trace__"]
        assert raw.dtype == np.uint8 and raw.ndim == 1
        assert json.loads(raw.tobytes().decode("utf-8"))["format"] == "liga-ref-trace"


def test_the_golden_toy_trace_reads_and_records_back_unchanged(repo, tmp_path):
    """The oracle's own toy trace (`liga-ref trace generate`, fixtures/) read by `load` and
    written again by a Recorder: the same header and the same arrays."""
    header, tensors = tr.load(repo / "fixtures" / "trace_toy_train_upstream.npz")
    assert header["step"] == "train" and header["profile"] == "upstream"
    rec = tr.Recorder(profile=header["profile"], step=header["step"], implementation=header.get("implementation"))
    for node, p in header["params"].items():
        rec.params(node, p)
    for key, a in tensors.items():
        node, name = key.split("/", 1)
        rec.tensor(node, name, a)
    again_header, again = tr.load(rec.save(tmp_path / "again.npz"))
    assert again_header == header
    assert sorted(again) == sorted(tensors) and all(np.array_equal(again[k], tensors[k]) and again[k].dtype == tensors[k].dtype for k in tensors)


def test_recorder_casts_to_the_requested_precision(tmp_path):
    rec = tr.Recorder(dtype="float32")
    rec.record("depth-loss", cost=np.ones((1, 2, 1, 1)), depth_gt=np.ones((1, 1, 1), dtype=np.float32), d_loss=1.0)
    rec.record("assign-2d", labels=np.array([0, 3]))
    _, t = tr.load(rec.save(tmp_path / "t.npz"))
    assert t["depth-loss/cost"].dtype == np.float32 and t["depth-loss/d_loss"].dtype == np.float32
    assert t["assign-2d/labels"].dtype == np.int64


class FakeTorchTensor:
    """What the Recorder sees of a torch tensor: detach(), cpu(), numpy()."""

    def __init__(self, a, fail=False):
        self.a = np.asarray(a)
        self.fail = fail
        self.calls = []

    def detach(self):
        self.calls.append("detach")
        return self

    def cpu(self):
        self.calls.append("cpu")
        return self

    def numpy(self):
        self.calls.append("numpy")
        if self.fail:  # what torch says for a dtype NumPy lacks
            raise TypeError("bfloat16 is not supported by numpy()")
        return self.a


def test_recorder_takes_tensors_with_detach_and_hooks(tmp_path):
    rec = tr.Recorder()
    t = FakeTorchTensor(np.full((2, 3), 0.5, dtype=np.float32))
    rec.record("box-decode", codes=t)
    assert t.calls == ["detach", "cpu", "numpy"]
    hook = rec.hook("box-decode", "d_codes")
    assert hook(FakeTorchTensor(np.ones((2, 3)))) is None  # a tensor hook must not replace the gradient
    assert rec["box-decode/d_codes"].shape == (2, 3)
    assert "box-decode/codes" in rec and rec.nodes() == ["box-decode"]


@pytest.mark.parametrize(
    "action, message",
    [
        (lambda r: r.record("bev", volume=np.array([1.0, np.nan])), "bev/volume: 1 non-finite value(s), the first at index (1,)"),
        (lambda r: r.record("bev", volume=np.array([np.inf])), "bev/volume: 1 non-finite value(s)"),
        (lambda r: r.record("bev", volume=np.ones(2, dtype=np.float16)), "bev/volume: dtype float16 is not float32 or float64"),
        (lambda r: r.record("bev", volume=np.array(["a"])), "bev/volume: dtype <U1 is not a real float, integer or bool type"),
        (lambda r: r.record("bev", volume=np.array([1j])), "bev/volume: dtype complex128 is not a real float"),
        (lambda r: r.record("bev", volume=np.array([2**63], dtype=np.uint64)), "bev/volume: integer values beyond int64"),
        (lambda r: r.record("bev", volume=np.float64("nan")), "bev/volume: 1 non-finite value(s), the first at index ()"),
        (lambda r: r.record("bev", volume=FakeTorchTensor(None, fail=True)), "bev/volume: cannot be read as an array (TypeError: bfloat16"),
        (lambda r: r.record("Bev", volume=1.0), "node 'Bev'"),
        (lambda r: r.record("bev", **{"d-bev": 1.0}), "tensor name 'd-bev' is not an identifier"),
        (lambda r: (r.record("bev", bev=1.0), r.record("bev", bev=2.0)), "bev/bev: recorded twice"),
        (lambda r: r.params("bev", {"factor": float("nan")}), "bev: parameters are not plain JSON"),
        (lambda r: r.params("bev", {"factor": object()}), "bev: parameters are not plain JSON"),
    ],
)
def test_recorder_refuses_bad_input_naming_it(action, message):
    with pytest.raises(tr.TraceError) as e:
        action(tr.Recorder())
    assert message in str(e.value)


def test_recorder_refuses_unknown_profile_step_and_dtype():
    for kw, msg in (({"profile": "kitti"}, "profile 'kitti'"), ({"step": "eval"}, "step 'eval'"), ({"dtype": "float16"}, "dtype 'float16'")):
        with pytest.raises(tr.TraceError, match=re.escape(msg)):
            tr.Recorder(**kw)


def test_allow_nonfinite_records_a_nan_for_the_checker_to_report(tmp_path):
    rec = tr.Recorder(allow_nonfinite=True)
    rec.record("bev", volume=np.array([1.0, np.nan, np.inf]))
    _, t = tr.load(rec.save(tmp_path / "t.npz"))
    assert np.isnan(t["bev/volume"][1]) and np.isinf(t["bev/volume"][2])


def test_overwrite_replaces_a_recorded_tensor():
    rec = tr.Recorder()
    rec.record("bev", bev=1.0)
    rec.record("bev", bev=2.0, overwrite=True)
    assert rec["bev/bev"] == 2.0


def test_load_refuses_foreign_files_and_unknown_versions(tmp_path):
    np.savez(tmp_path / "plain.npz", x=np.ones(1))
    with pytest.raises(tr.TraceError, match="no __trace__ member"):
        tr.load(tmp_path / "plain.npz")
    for header, msg in (({"format": "other", "version": 1}, "format 'other'"), ({"format": "liga-ref-trace", "version": 2}, "trace version 2 is not supported")):
        np.savez(tmp_path / "h.npz", __trace__=np.frombuffer(json.dumps(header).encode(), dtype=np.uint8))
        with pytest.raises(tr.TraceError, match=re.escape(msg)):
            tr.load(tmp_path / "h.npz")
    np.savez(tmp_path / "bad.npz", __trace__=np.frombuffer(b"\xff{", dtype=np.uint8))
    with pytest.raises(tr.TraceError, match="not UTF-8 JSON"):
        tr.load(tmp_path / "bad.npz")


@pytest.mark.parametrize("profile", pn.PROFILES)
def test_the_step_is_reproducible_and_records_every_node(profile):
    a, b = pn.train_step(3, "f64", profile=profile), pn.train_step(3, "f64", profile=profile)
    assert sorted(a.tensors) == sorted(b.tensors)
    assert all(np.array_equal(a.tensors[k], b.tensors[k]) for k in a.tensors)
    assert {k.split("/")[0] for k in a.tensors} == set(pn.TRAIN_ORDER[profile]), "every node of the training graph is recorded"
    assert set(a.header()["params"]) == set(pn.TRAIN_ORDER[profile])
    inf = pn.inference_step(3, "f64", profile=profile)
    assert {k.split("/")[0] for k in inf.tensors} == set(pn.INFERENCE_ORDER[profile])
    assert not any(k.split("/")[1].startswith("d_") for k in inf.tensors), "no gradient in an inference trace"
    f32 = pn.train_step(3, "f32", profile=profile)
    assert all(v.dtype == np.float32 for v in f32.tensors.values()), "the float32 step records float32 tensors"


def test_the_command_line_writes_a_trace_and_refuses_a_bug_outside_its_profile(tmp_path, capsys):
    out = tmp_path / "step.npz"
    assert pn.main(["--out", str(out), "--bug", "nms_threshold", "--precision", "f32", "--profile", "paper"]) == 0
    header, tensors = tr.load(out)
    assert header["step"] == "inference" and header["profile"] == "paper" and "nms-bev/kept_index" in tensors
    assert tensors["nms-bev/kept_index"].dtype == np.float32
    assert pn.main(["--out", str(out), "--bug", "l2d_missing_clamp", "--profile", "paper"]) == 2
    assert "does not exist in the paper profile" in capsys.readouterr().err


def test_a_bug_outside_its_profile_or_step_is_refused():
    with pytest.raises(KeyError, match="does not exist in the paper profile"):
        pn.step(0, "f64", "l2d_missing_clamp", "paper")
    with pytest.raises(KeyError, match="not in the train step"):
        pn.train_step(0, "f64", "nms_threshold")
    with pytest.raises(KeyError, match="unknown planted bug"):
        pn.step(0, "f64", "no_such_bug")


# ---------------------------------------------------------------- judged node by node with `liga-ref compare`


@pytest.fixture(scope="module")
def measured(liga_ref_bin, tmp_path_factory):
    """{(profile, bug | None | "inference", precision): (recorder, {node: (verdict, compare's output)})}."""
    out = {}
    for profile in pn.PROFILES:
        for precision in PRECISIONS:
            for bug in [None, *pn.bugs_of(profile)]:
                rec = pn.step(0, precision, bug, profile)
                work = tmp_path_factory.mktemp(f"{profile}_{bug}_{precision}")
                out[(profile, bug, precision)] = (rec, tc.check_trace(str(liga_ref_bin), rec.header(), rec.tensors, order_of(profile, bug), precision, work))
            rec = pn.inference_step(0, precision, profile=profile)
            work = tmp_path_factory.mktemp(f"{profile}_inference_{precision}")
            out[(profile, "inference", precision)] = (rec, tc.check_trace(str(liga_ref_bin), rec.header(), rec.tensors, pn.order(profile, "inference"), precision, work))
    return out


@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("step", [None, "inference"])
@pytest.mark.parametrize("profile", pn.PROFILES)
def test_the_clean_numpy_step_passes_every_node(measured, profile, precision, step):
    rec, verdicts = measured[(profile, step, precision)]
    order = pn.order(profile, "inference" if step else "train")
    assert list(verdicts) == order, "every node of the graph recorded and judged"
    bad = {n: text for n, (v, text) in verdicts.items() if v != "pass"}
    assert not bad, "\n".join(f"{n}:\n{t}" for n, t in bad.items())


@pytest.mark.parametrize("profile, bug, precision", CASES)
def test_each_planted_bug_fails_its_own_node_and_no_other(measured, profile, bug, precision):
    rec, verdicts = measured[(profile, bug, precision)]
    assert all(v in ("pass", "fail") for v, _ in verdicts.values()), {n: t for n, (v, t) in verdicts.items() if v not in ("pass", "fail")}
    failing = [n for n, (v, _) in verdicts.items() if v == "fail"]
    want = expected_node(bug, precision)
    assert failing == ([want] if want else []), f"{bug} ({precision}): failing {failing}, expected {want}"
    if want is None:  # invisible in float32: the bug did change the node's results, and they pass through the exemptions
        node = pn.BUGS[bug][0]
        clean, _ = measured[(profile, None, precision)]
        changed = [k for k in rec.tensors if k.startswith(node + "/") and not np.array_equal(rec.tensors[k], clean.tensors[k])]
        assert changed, f"{bug} changed nothing in {node}"
        assert exempt_count(verdicts[node][1]) > 0, verdicts[node][1]


# ---------------------------------------------------------------- where the error sat


def exempt_count(compare_text):
    m = re.search(r"(\d+) element\(s\) exempt as float32-unstable", compare_text)
    return int(m.group(1)) if m else 0


def failing_tensors(compare_text):
    """[(tensor, worst element)] of the rows `compare` marks NO."""
    rows = []
    for line in compare_text.splitlines():
        m = re.match(r"^(\S+)\s+\[[^\]]*\]\s+\S+\s+\S+\s+NO\s+(?:\d+\s+){0,2}(.*)$", line)
        if not m:
            continue
        rest = m.group(2)
        w = re.match(r"(\[[0-9, ]*\]): expected", rest)
        rows.append((m.group(1), w.group(1) if w else rest.strip()))
    return rows


def _ranges(idx, size):
    if len(idx) == size:
        return "all"
    parts, start = [], None
    for k, i in enumerate(idx):
        if start is None:
            start = i
        if k + 1 == len(idx) or idx[k + 1] != i + 1:
            parts.append(f"{start}" if start == i else f"{start}-{i}")
            start = None
    return ",".join(parts)


def error_profile(binary, node, params, tensors, compare_text, workdir):
    """For each failing tensor: (tensor, elements out of their f64 allowance / size, the
    indices along each axis where the worst |err| / allowed over the other axes exceeds 1),
    from the oracle's own results (`liga-ref run`) and compare's f64 tolerances."""
    op = node.split(":")[0]
    roles = tc.roles(binary)[op]
    tol = re.search(r"outputs atol (\S+) rtol (\S+); gradients atol (\S+) rtol ([^\s;]+)", compare_text)
    assert tol, compare_text
    atol_o, rtol_o, atol_g, rtol_g = (float(x) for x in tol.groups())
    inputs = {k: np.asarray(v, dtype=np.float64) for k, v in tensors.items() if roles[k] in ("input", "cotangent")}
    stem = node.replace(":", "_")
    i_path, p_path, o_path = workdir / f"{stem}.in.npz", workdir / f"{stem}.p.json", workdir / f"{stem}.oracle.npz"
    np.savez(i_path, **inputs)
    p_path.write_text(json.dumps(params))
    done = subprocess.run([binary, "run", op, "--inputs", str(i_path), "--params", str(p_path), "--out", str(o_path), "--all-outputs"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    rows = []
    with np.load(o_path) as oracle:
        for name, where in failing_tensors(compare_text):
            got = np.asarray(tensors[name], dtype=np.float64)
            exp = oracle[name]
            if got.shape != exp.shape:
                rows.append(f"`{name}` {where}")
                continue
            atol, rtol = (atol_g, rtol_g) if roles[name] == "gradient" else (atol_o, rtol_o)
            ratio = np.abs(got - exp) / (atol + rtol * np.abs(exp))
            bad = ratio > 1
            axes = []
            for a in range(ratio.ndim):
                others = tuple(b for b in range(ratio.ndim) if b != a)
                idx = np.flatnonzero(bad.any(axis=others)) if others else np.flatnonzero(bad)
                axes.append(_ranges(list(idx), ratio.shape[a]))
            rows.append(f"`{name}`" if ratio.ndim == 0 else f"`{name}` {int(bad.sum())}/{bad.size} at [{'; '.join(axes)}]")
    return rows


def table_rows(measured, binary, workdir):
    rows = []
    for profile, bug, precision in CASES:
        node, what, _ = pn.BUGS[bug]
        rec, verdicts = measured[(profile, bug, precision)]
        failing = [n for n, (v, _) in verdicts.items() if v == "fail"]
        named = failing[0] if failing else "none"
        if precision == "f64" and failing:
            by_node = {k.split("/", 1)[1]: a for k, a in rec.tensors.items() if k.split("/", 1)[0] == named}
            where = "; ".join(error_profile(binary, named, rec.header()["params"][named], by_node, verdicts[named][1], workdir))
        elif failing:
            text = verdicts[named][1]
            where = "; ".join(f"`{t}`" if w == "[]" else f"`{t}` worst {w}" if w.startswith("[") else f"`{t}` {w}" for t, w in failing_tensors(text))
            if exempt_count(text):
                where += f" ({exempt_count(text)} exempt)"
        else:
            text = verdicts[node][1]
            where = f"not flagged: {exempt_count(text)} element(s) exempt as float32-unstable ({pn.FLOAT32_INVISIBLE.get(bug, '')})"
        rows.append((profile, f"`{bug}`", node, what, precision, f"`{named}`" if failing else "none", str(len(failing)), where))
    return rows


BEGIN, END = "<!-- planted bugs: begin -->", "<!-- planted bugs: end -->"
HEAD = "| profile | planted bug | stage (node) | what is wrong | precision | first divergent node | nodes flagged | where the error sat |\n|---|---|---|---|---|---|---|---|\n"


def spec_rows(repo):
    text = (repo / "spec" / "trace.md").read_text()
    assert BEGIN in text and END in text, "spec/trace.md has no planted-bug table markers"
    block = text.split(BEGIN)[1].split(END)[0]
    return [tuple(c.strip() for c in line.strip()[1:-1].split(" | ")) for line in block.strip().splitlines()[2:]]


def write_spec_rows(repo, rows):
    path = repo / "spec" / "trace.md"
    text = path.read_text()
    before, rest = text.split(BEGIN)
    after = rest.split(END)[1]
    body = "".join("| " + " | ".join(r) + " |\n" for r in rows)
    path.write_text(before + BEGIN + "\n" + HEAD + body + END + after)


def test_the_planted_bug_table_in_the_spec_is_what_we_measure(measured, liga_ref_bin, tmp_path, repo):
    rows = table_rows(measured, str(liga_ref_bin), tmp_path)
    if os.environ.get("LIGA_REF_WRITE_TRACE_TABLE") == "1":
        write_spec_rows(repo, rows)
    assert spec_rows(repo) == rows, "\n".join(" | ".join(r) for r in rows)


# ---------------------------------------------------------------- `liga-ref trace check`


@pytest.fixture(scope="module")
def trace_cli(liga_ref_bin):
    done = subprocess.run([str(liga_ref_bin), "trace", "check", "--help"], capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip("this liga-ref binary has no `trace check` subcommand (issue 22, Rust side)")
    return str(liga_ref_bin)


def trace_check(binary, path, precision):
    done = subprocess.run([binary, "trace", "check", str(path), "--precision", precision, "--json"], capture_output=True, text=True, timeout=600)
    try:
        report = json.loads(done.stdout)
    except json.JSONDecodeError:
        raise AssertionError(f"exit {done.returncode}, not JSON:\n{done.stdout}\n{done.stderr}") from None
    return done.returncode, report


def row_statuses(report):
    """{node: status} of a `trace check --json` report (statuses: pass, fail, missing,
    nothing_recorded, bad_input)."""
    return {r["node"]: r["status"] for r in report["nodes"]}


def edge_notes(report):
    return {r["node"]: [n for n in r.get("notes") or [] if "edge mismatch" in str(n)] for r in report["nodes"] if any("edge mismatch" in str(n) for n in r.get("notes") or [])}


@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("step", [None, "inference"])
@pytest.mark.parametrize("profile", pn.PROFILES)
def test_trace_check_passes_the_clean_numpy_step(trace_cli, measured, tmp_path, profile, precision, step):
    rec, _ = measured[(profile, step, precision)]
    code, report = trace_check(trace_cli, rec.save(tmp_path / "clean.npz"), precision)
    statuses = row_statuses(report)
    recorded = pn.order(profile, "inference" if step else "train")
    assert {n: statuses.get(n) for n in recorded} == {n: "pass" for n in recorded}, statuses
    assert not edge_notes(report), f"the NumPy step wires a tensor the graph does not: {edge_notes(report)}"
    assert code == 0 and report.get("first_divergent") is None, report


@pytest.mark.parametrize("profile, bug, precision", CASES)
def test_trace_check_names_the_planted_bug_first_and_flags_nothing_else(trace_cli, measured, tmp_path, profile, bug, precision):
    rec, _ = measured[(profile, bug, precision)]
    code, report = trace_check(trace_cli, rec.save(tmp_path / f"{bug}.npz"), precision)
    statuses = row_statuses(report)
    want = expected_node(bug, precision)
    failing = [n for n, st in statuses.items() if st in ("fail", "bad_input")]
    assert failing == ([want] if want else []), statuses
    assert all(statuses[n] == "pass" for n in order_of(profile, bug) if n != want), statuses
    assert report.get("first_divergent") == want, report.get("first_divergent")
    assert code == (1 if want else 0)


# ---------------------------------------------------------------- recording from PyTorch (python/examples/)


def test_the_pytorch_hook_example_records_a_trace_that_localises(liga_ref_bin, tmp_path, repo):
    torch = pytest.importorskip("torch", reason="torch is not installed (it is not a dependency; the example needs it)")
    import importlib.util

    spec = importlib.util.spec_from_file_location("trace_torch_hooks", repo / "python" / "examples" / "trace_torch_hooks.py")
    ex = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ex)
    for dtype, precision in ((torch.float64, "f64"), (torch.float32, "f32")):
        for broken, verdict in ((False, "pass"), (True, "fail")):
            rec = ex.record_bev_step(dtype=dtype, broken=broken)
            assert sorted(rec.tensors) == ["bev/bev", "bev/d_bev", "bev/d_volume", "bev/volume"]
            got = tc.check_trace(str(liga_ref_bin), rec.header(), rec.tensors, ["bev"], precision, tmp_path)
            assert got["bev"][0] == verdict, (precision, broken, got["bev"][1])


def test_python_check_names_the_planted_bug_like_the_cli(trace_cli, measured, tmp_path):
    rec, _ = measured[("upstream", "bev_merge_transposed", "f64")]
    report, text = tr.check(rec, precision="f64", binary=trace_cli)
    assert report["first_divergent"] == "bev" and tr.first_divergent(report) == "bev"
    assert "bev" in text
    report, _ = tr.check(rec.save(tmp_path / "t.npz"), precision="f32", binary=trace_cli)
    assert report["first_divergent"] == "bev"


def test_extract_gives_one_node_as_the_check_feeds_it(trace_cli, measured, tmp_path):
    rec, _ = measured[("upstream", "bev_merge_transposed", "f64")]
    path = rec.save(tmp_path / "t.npz")
    got = tr.extract(path, "bev", binary=trace_cli)
    assert (got["node"], got["op"]) == ("bev", "bev")
    assert sorted(got["inputs"]) == ["d_bev", "volume"] and sorted(got["recorded"]) == ["bev", "d_volume"]
    for name, part in [("volume", "inputs"), ("d_bev", "inputs"), ("bev", "recorded"), ("d_volume", "recorded")]:
        np.testing.assert_array_equal(got[part][name], np.asarray(rec.tensors[f"bev/{name}"], dtype=np.float64))
    assert got["missing"] == [] and got["missing_cotangents"] == []
    assert got["params"] == rec.header()["params"].get("bev", got["params"])
    try:
        from liga_ref import _liga_ref  # noqa: F401
    except ImportError:
        _liga_ref = None
    if _liga_ref is not None:  # the compiled module gives the same node
        native = tr.extract(path, "bev")
        assert native["params"] == got["params"]
        for part in ("inputs", "recorded"):
            assert sorted(native[part]) == sorted(got[part])
            for k in got[part]:
                np.testing.assert_array_equal(native[part][k], got[part][k])
    with pytest.raises(tr.TraceError, match="not a node"):
        tr.extract(path, "no-such-node", binary=trace_cli)


def test_the_package_imports_without_the_compiled_module_and_traces_through_the_binary(trace_cli, measured, tmp_path, repo):
    """A clone without the compiled module: `import liga_ref` works, `liga_ref.trace`
    records and checks through the binary, and the in-process functions say what they
    need (run in a fresh interpreter, with only python/ on the path)."""
    import sys

    try:
        from liga_ref import _liga_ref  # noqa: F401
        pytest.skip("the compiled module is installed")
    except ImportError:
        pass
    rec, _ = measured[("upstream", "bev_merge_transposed", "f64")]
    path = rec.save(tmp_path / "t.npz")
    program = f"""
import liga_ref
from liga_ref.trace import check, extract
report, text = check({str(path)!r}, binary={str(trace_cli)!r})
assert report["first_divergent"] == "bev", report["first_divergent"]
assert extract({str(path)!r}, "bev", binary={str(trace_cli)!r})["op"] == "bev"
try:
    liga_ref.run
except ImportError as e:
    assert "needs the compiled module" in str(e), e
else:
    raise AssertionError("liga_ref.run without the module")
print("ok")
"""
    env = dict(os.environ, PYTHONPATH=str(repo / "python"))
    done = subprocess.run([sys.executable, "-c", program], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr


def test_python_check_without_a_judge_says_what_it_needs(monkeypatch, tmp_path):
    try:
        from liga_ref import _liga_ref  # noqa: F401
        pytest.skip("the compiled module is installed: check uses it")
    except ImportError:
        pass
    monkeypatch.delenv("LIGA_REF_BIN", raising=False)
    with pytest.raises(ImportError, match="needs the compiled module"):
        tr.check(tmp_path / "t.npz")
    with pytest.raises(tr.TraceError, match="precision 'f16'"):
        tr.check(tmp_path / "t.npz", precision="f16")


def test_trace_check_chain_carries_a_bug_downstream_along_the_graph_edges_only(trace_cli, measured, tmp_path):
    """`--chain` feeds the oracle's own values forward: the transposed BEV merge, judged
    locally only at `bev`, drifts into the imitation volume pair (whose stereo input is the
    BEV's view in the upstream graph) and the total loss, but not into anything before
    `bev` nor into the BEV pair (its stereo input is the backbone's output, a cut)."""
    rec, _ = measured[("upstream", "bev_merge_transposed", "f64")]
    path = rec.save(tmp_path / "bev.npz")
    done = subprocess.run([trace_cli, "trace", "check", str(path), "--chain", "--json"], capture_output=True, text=True, timeout=600)
    report = json.loads(done.stdout)
    assert report["first_divergent"] == "bev" and done.returncode == 1
    drift = {(n["node"], t["tensor"]): (t.get("drift") or {}).get("out_of_allowance", 0) for n in report["nodes"] for t in n["tensors"]}
    drifted = {k for k, v in drift.items() if v}
    order = pn.order("upstream", "train")
    assert not {k for k in drifted if order.index(k[0]) < order.index("bev")}, drifted
    assert ("bev", "bev") in drifted and ("imitation", "loss_volume") in drifted and ("total-loss", "L") in drifted
    assert ("imitation", "loss_bev") not in drifted
    assert {n["node"]: n["status"] for n in report["nodes"]} == {n: ("fail" if n == "bev" else "pass") for n in order}


def test_a_nan_recorded_into_one_input_is_bad_input_at_that_node_only(trace_cli, tmp_path):
    rec = pn.train_step(0, "f64")
    rec.allow_nonfinite = True
    a = rec["voxel-resample/semantic_feature"].copy()
    a[0, 1, 2, 3] = np.nan
    rec.tensor("voxel-resample", "semantic_feature", a, overwrite=True)
    code, report = trace_check(trace_cli, rec.save(tmp_path / "nan.npz"), "f64")
    bad = {r["node"]: r for r in report["nodes"] if r["status"] != "pass"}
    assert list(bad) == ["voxel-resample"] and bad["voxel-resample"]["status"] == "bad_input", bad
    assert "semantic_feature" in bad["voxel-resample"]["status_text"] and "[0, 1, 2, 3]" in bad["voxel-resample"]["status_text"]
    assert code == 2
