"""Record one LIGA-Stereo step as a `liga-ref` trace, and check it against the oracle.

A trace is one `.npz` file (spec/trace.md): every tensor a step computed, keyed
`<node>/<tensor>`, where `<node>` is the pipeline node (the op's kebab-case name from
`liga-ref list`, or `<op>:<place>` when one op sits at two places of the graph) and
`<tensor>` is the op's own tensor name (an input, a cotangent, an output or a gradient),
plus a member `__trace__`: the UTF-8 bytes of a JSON header

    {"format": "liga-ref-trace", "version": 1, "profile": "paper" | "upstream",
     "step": "train" | "inference", "params": {"<node>": {...}}}

`Recorder` names tensors as a step computes them: NumPy arrays or anything
`numpy.asarray` takes (a list, a scalar, a PyTorch tensor after `.detach().cpu()`, a
gradient captured by a tensor hook). Nothing here imports torch; `check` calls the
compiled module's `trace_check` (or the `liga-ref` binary): the same judge as
`liga-ref trace check`.

    >>> rec = Recorder(profile="paper", step="train")
    >>> rec.params("bev", {"profile": "paper", "vertical_axis": 3, "factor": 4})
    >>> rec.record("bev", volume=v, d_bev=g)          # inputs and the cotangent
    >>> rec.record("bev", bev=out, d_volume=dv)       # what the step computed
    >>> rec.save("step.npz")
    >>> report, text = check("step.npz", precision="f64")
"""

from __future__ import annotations

import json
import os
import re
import tempfile
from typing import Any, Dict, Iterable, Mapping, Optional, Tuple

import numpy as np

FORMAT = "liga-ref-trace"
VERSION = 1
HEADER = "__trace__"
PROFILES = ("paper", "upstream")
STEPS = ("train", "inference")

_NODE = re.compile(r"^[a-z0-9]+(-[a-z0-9]+)*(:[a-z0-9_]+)?$")
_TENSOR = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class TraceError(ValueError):
    """A tensor or a parameter set that cannot go into a trace (the message names it)."""


def _as_array(value: Any, where: str, allow_nonfinite: bool = False) -> np.ndarray:
    """`value` as a NumPy array of float64 / float32 / int64 / bool, a copy (so a later
    in-place change of the caller's tensor does not reach the trace)."""
    try:
        if hasattr(value, "detach") and callable(value.detach):  # a torch tensor, without importing torch
            value = value.detach()
            if hasattr(value, "cpu"):
                value = value.cpu()
            if hasattr(value, "numpy"):
                value = value.numpy()
        a = np.array(value, copy=True)
    except Exception as e:  # noqa: BLE001 - any conversion failure is bad input
        raise TraceError(f"{where}: cannot be read as an array ({type(e).__name__}: {e})") from None
    if a.dtype == np.bool_ or a.dtype in (np.float64, np.float32):
        pass
    elif np.issubdtype(a.dtype, np.integer):
        if a.size and np.issubdtype(a.dtype, np.unsignedinteger) and int(a.max()) > np.iinfo(np.int64).max:
            raise TraceError(f"{where}: integer values beyond int64")
        a = a.astype(np.int64)
    elif np.issubdtype(a.dtype, np.floating):
        raise TraceError(f"{where}: dtype {a.dtype} is not float32 or float64 (cast it first)")
    else:
        raise TraceError(f"{where}: dtype {a.dtype} is not a real float, integer or bool type")
    if not allow_nonfinite and np.issubdtype(a.dtype, np.floating) and not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))
        first = tuple(int(i) for i in bad[0]) if a.ndim else ()
        raise TraceError(f"{where}: {len(bad) if a.ndim else 1} non-finite value(s), the first at index {first} "
                         "(Recorder(allow_nonfinite=True) records it and lets `trace check` report the node)")
    return a


class Recorder:
    """Collects the tensors of one step under `<node>/<tensor>` and writes the trace.

    `dtype`: None keeps each array's own dtype (float64, float32, int64, bool); "float32"
    or "float64" casts every floating array on the way in (integers and masks stay).
    Recording a name twice is an error unless `overwrite=True` (a step that computes a
    tensor twice is usually a bug in the recording). `implementation` (free text) names
    what was recorded in the report. A NaN or infinity is refused, naming
    the tensor and the index, unless `allow_nonfinite=True` (then `trace check` reports
    the node that reads it as bad input)."""

    def __init__(self, profile: str = "paper", step: str = "train", dtype: Optional[str] = None, allow_nonfinite: bool = False,
                 implementation: Optional[str] = None):
        if profile not in PROFILES:
            raise TraceError(f"profile {profile!r}: expected one of {PROFILES}")
        if step not in STEPS:
            raise TraceError(f"step {step!r}: expected one of {STEPS}")
        if dtype not in (None, "float32", "float64"):
            raise TraceError(f"dtype {dtype!r}: expected None, 'float32' or 'float64'")
        self.profile = profile
        self.step = step
        self.dtype = dtype
        self.allow_nonfinite = allow_nonfinite
        self.implementation = implementation
        self.tensors: Dict[str, np.ndarray] = {}
        self.node_params: Dict[str, Dict[str, Any]] = {}

    # ---------------------------------------------------------------- recording

    def record(self, node: str, overwrite: bool = False, **tensors: Any) -> None:
        """Record tensors of `node` by their op tensor names: `record("bev", bev=x)`."""
        if not _NODE.match(node):
            raise TraceError(f"node {node!r}: expected an op's kebab-case name, optionally ':place'")
        for name, value in tensors.items():
            self.tensor(node, name, value, overwrite=overwrite)

    def tensor(self, node: str, name: str, value: Any, overwrite: bool = False) -> np.ndarray:
        """Record one tensor; returns the stored copy."""
        if not _NODE.match(node):
            raise TraceError(f"node {node!r}: expected an op's kebab-case name, optionally ':place'")
        if not _TENSOR.match(name):
            raise TraceError(f"{node}: tensor name {name!r} is not an identifier")
        key = f"{node}/{name}"
        if key in self.tensors and not overwrite:
            raise TraceError(f"{key}: recorded twice (pass overwrite=True to replace it)")
        a = _as_array(value, key, self.allow_nonfinite)
        if self.dtype is not None and np.issubdtype(a.dtype, np.floating):
            a = a.astype(self.dtype)
        self.tensors[key] = a
        return a

    def hook(self, node: str, name: str):
        """A function that records its argument as `<node>/<name>` and returns None: pass
        it to `torch.Tensor.register_hook` to capture a gradient (the hook sees the sum of
        the gradients of every consumer of that tensor, see spec/trace.md)."""

        def capture(value):
            self.tensor(node, name, value)
            return None

        return capture

    def params(self, node: str, params: Mapping[str, Any]) -> None:
        """The node's full parameters (as `liga-ref params OP` prints them)."""
        if not _NODE.match(node):
            raise TraceError(f"node {node!r}: expected an op's kebab-case name, optionally ':place'")
        try:
            text = json.dumps(params, allow_nan=False)
        except (TypeError, ValueError) as e:
            raise TraceError(f"{node}: parameters are not plain JSON ({e})") from None
        self.node_params[node] = json.loads(text)

    def nodes(self) -> Iterable[str]:
        seen = {}
        for key in self.tensors:
            seen.setdefault(key.split("/", 1)[0], None)
        for node in self.node_params:
            seen.setdefault(node, None)
        return list(seen)

    def __getitem__(self, key: str) -> np.ndarray:
        return self.tensors[key]

    def __contains__(self, key: str) -> bool:
        return key in self.tensors

    # ---------------------------------------------------------------- the file

    def header(self) -> Dict[str, Any]:
        h = {"format": FORMAT, "version": VERSION, "profile": self.profile, "step": self.step, "params": self.node_params}
        if self.implementation is not None:
            h["implementation"] = str(self.implementation)  # free text, shown in the report
        return h

    def save(self, path: "os.PathLike[str] | str") -> str:
        """Write the trace (uncompressed `.npz`, atomically: a temporary file renamed)."""
        path = os.fspath(path)
        header = np.frombuffer(json.dumps(self.header(), sort_keys=True).encode("utf-8"), dtype=np.uint8)
        members = dict(self.tensors)
        members[HEADER] = header
        directory = os.path.dirname(os.path.abspath(path))
        fd, tmp = tempfile.mkstemp(prefix=".trace-", suffix=".npz", dir=directory)
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **members)
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 is not what a saved file should have
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
        return path


def load(path: "os.PathLike[str] | str") -> Tuple[Dict[str, Any], Dict[str, np.ndarray]]:
    """(header, tensors) of a trace file; a missing or unknown header is an error."""
    with np.load(os.fspath(path), allow_pickle=False) as z:
        if HEADER not in z.files:
            raise TraceError(f"{path}: no {HEADER} member (not a liga-ref trace)")
        raw = z[HEADER]
        if raw.dtype != np.uint8 or raw.ndim != 1:
            raise TraceError(f"{path}: {HEADER} must be a 1-D uint8 array of UTF-8 JSON")
        try:
            header = json.loads(raw.tobytes().decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise TraceError(f"{path}: {HEADER} is not UTF-8 JSON ({e})") from None
        if header.get("format") != FORMAT:
            raise TraceError(f"{path}: format {header.get('format')!r}, expected {FORMAT!r}")
        if header.get("version") != VERSION:
            raise TraceError(f"{path}: trace version {header.get('version')!r} is not supported (this reader: {VERSION})")
        tensors = {k: z[k] for k in z.files if k != HEADER}
    return header, tensors


def check(trace: Any, precision: str = "f64", chain: bool = False, binary: Optional[str] = None) -> Tuple[Dict[str, Any], str]:
    """Judge a trace with the oracle: `(report, text)`, the report as a dict (the JSON of
    `liga-ref trace check --json`: `report["nodes"]`, one row per node with its
    `status`, and `report["first_divergent"]`) and its text (what the CLI prints).

    `trace` is a path or a `Recorder` (saved to a temporary file first). The judge is the
    compiled module's `trace_check` (`liga_ref._liga_ref`); without it, the `liga-ref`
    binary named by `binary` or by the environment variable LIGA_REF_BIN. Both are the
    same Rust code."""
    if precision not in ("f64", "f32"):
        raise TraceError(f"precision {precision!r}: expected 'f64' or 'f32'")
    if isinstance(trace, Recorder):
        with tempfile.TemporaryDirectory() as d:
            return check(trace.save(os.path.join(d, "trace.npz")), precision=precision, chain=chain, binary=binary)
    path = os.fspath(trace)
    native = None
    if binary is None:
        try:
            from liga_ref import _liga_ref as native  # the compiled module
        except ImportError:
            native = None
        if native is not None and not hasattr(native, "trace_check"):
            native = None
    if native is not None:
        return _unpack(native.trace_check(path, precision=precision, chain=chain))
    binary = binary or os.environ.get("LIGA_REF_BIN")
    if not binary:
        raise ImportError("liga_ref.trace.check needs the compiled module (`pip install .` from a clone) or a liga-ref binary (binary=... or LIGA_REF_BIN)")
    return _check_with_cli(binary, path, precision, chain)


def extract(trace: Any, node: str, binary: Optional[str] = None) -> Dict[str, Any]:
    """One node of a trace as `liga-ref trace extract` writes it: a dict with `node`,
    `op`, `params`, `inputs` (the inputs `check` feeds the op), `recorded` (the node's
    recorded results), `missing` and `missing_cotangents`. Feed `inputs` and `params` to
    `liga_ref.run` (or `liga_ref.testing`) to take one failing op apart. `trace` is a
    path or a `Recorder`; the compiled module is used when present, else the binary."""
    if isinstance(trace, Recorder):
        with tempfile.TemporaryDirectory() as d:
            return extract(trace.save(os.path.join(d, "trace.npz")), node, binary=binary)
    path = os.fspath(trace)
    if binary is None:
        try:
            from liga_ref import _liga_ref as native  # the compiled module
        except ImportError:
            native = None
        if native is not None and hasattr(native, "trace_extract"):
            return native.trace_extract(path, node)
    binary = binary or os.environ.get("LIGA_REF_BIN")
    if not binary:
        raise ImportError("liga_ref.trace.extract needs the compiled module or a liga-ref binary (binary=... or LIGA_REF_BIN)")
    import subprocess

    with tempfile.TemporaryDirectory() as d:
        done = subprocess.run([binary, "trace", "extract", path, "--node", node, "--out", d], capture_output=True, text=True)
        if done.returncode != 0:
            raise TraceError(f"liga-ref trace extract (exit {done.returncode}): {done.stderr.strip()}")
        line = done.stdout.strip().splitlines()[-1]
        words = line.split()
        where = os.path.join(d, node.replace(":", "_"))
        with open(os.path.join(where, "params.json")) as f:
            params = json.load(f)
        with np.load(os.path.join(where, "inputs.npz")) as z:
            inputs = {k: z[k] for k in z.files}
        with np.load(os.path.join(where, "recorded.npz")) as z:
            recorded = {k: z[k] for k in z.files}
    missing = re.findall(r"cannot run: missing (.*)\)$", line)
    forward = re.findall(r"forward only: missing (.*)\)$", line)
    return {
        "node": node,
        "op": words[3],
        "params": params,
        "inputs": inputs,
        "recorded": recorded,
        "missing": missing[0].split(", ") if missing else [],
        "missing_cotangents": forward[0].split(", ") if forward else [],
    }


def _check_with_cli(binary: str, path: str, precision: str, chain: bool) -> Tuple[Dict[str, Any], str]:
    import subprocess

    args = [binary, "trace", "check", path, "--precision", precision] + (["--chain"] if chain else [])
    done = subprocess.run(args + ["--json"], capture_output=True, text=True)
    try:
        report = json.loads(done.stdout)
    except json.JSONDecodeError:
        raise TraceError(f"liga-ref trace check (exit {done.returncode}): {done.stderr.strip() or done.stdout.strip()}") from None
    text = subprocess.run(args, capture_output=True, text=True).stdout
    return report, text


def _unpack(result: Any) -> Tuple[Dict[str, Any], str]:
    if isinstance(result, tuple) and len(result) == 2:
        report, text = result
    else:
        report, text = result, None
    if isinstance(report, str):
        report = json.loads(report)
    if text is None:
        text = report.get("text", "") if isinstance(report, dict) else ""
    return report, text


def first_divergent(report: Mapping[str, Any]) -> Optional[str]:
    """The node a `check` report names as the first divergent one (None if every checked
    node passed)."""
    return report.get("first_divergent")
