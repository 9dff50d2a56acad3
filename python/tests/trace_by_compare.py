"""A second judge of a trace, node by node with `liga-ref compare` (one process per node):
the trace's tensors of each node split into the op's inputs and cotangents (one .npz)
and its outputs and gradients (the candidate .npz), judged exactly as `compare` judges.

It needs nothing but the per-op CLI, so the NumPy step and its planted bugs are checked
against the oracle even without `liga-ref trace check`, and the two judges must agree
(python/tests/test_trace.py)."""

from __future__ import annotations

import json
import re
import subprocess
from functools import lru_cache
from pathlib import Path
from typing import Dict, Mapping, Tuple

import numpy as np

ROLE = re.compile(r"\s(input \(no gradient\)|input|cotangent \(optional\)|output \(on request\)|output|gradient)\s{2,}")


@lru_cache(maxsize=None)
def roles(binary: str) -> Dict[str, Dict[str, str]]:
    """{op: {tensor: "input" | "cotangent" | "output" | "gradient"}} from `liga-ref list`."""
    text = subprocess.run([binary, "list"], capture_output=True, text=True, check=True).stdout
    out: Dict[str, Dict[str, str]] = {}
    op = None
    in_tensors = False
    for line in text.splitlines():
        m = re.match(r"^([a-z0-9-]+) — ", line)
        if m:
            op, in_tensors = m.group(1), False
            out[op] = {}
            continue
        if line.strip() == "tensors:":
            in_tensors = True
            continue
        if line.startswith("  parameters"):
            in_tensors = False
            continue
        if in_tensors and line.startswith("    ") and not line.startswith("     "):
            name = line.split()[0]
            r = ROLE.search(line + "  ")
            assert r, f"no role in `liga-ref list` line: {line!r}"
            out[op][name] = r.group(1).split()[0]
    return out


def check_node(binary: str, node: str, params, tensors: Mapping[str, np.ndarray], precision: str, workdir: Path) -> Tuple[str, str]:
    """("pass" | "fail" | "error", the CLI's output) for one node."""
    op = node.split(":")[0]
    r = roles(binary)[op]
    unknown = sorted(set(tensors) - set(r))
    if unknown:
        return "error", f"{node}: tensors that belong to no role of {op}: {unknown}"
    inputs = {k: np.asarray(v, dtype=np.float64) for k, v in tensors.items() if r[k] in ("input", "cotangent")}
    cand = {k: np.asarray(v, dtype=np.float64) for k, v in tensors.items() if r[k] in ("output", "gradient")}
    stem = node.replace(":", "_")
    i_path, c_path, p_path = workdir / f"{stem}.in.npz", workdir / f"{stem}.cand.npz", workdir / f"{stem}.params.json"
    np.savez(i_path, **inputs)
    np.savez(c_path, **cand)
    p_path.write_text(json.dumps(params))
    args = [binary, "compare", op, "--inputs", str(i_path), "--params", str(p_path), "--candidate", str(c_path), "--precision", precision]
    if not any(r[k] == "cotangent" for k in tensors):
        args.append("--forward-only")
    done = subprocess.run(args, capture_output=True, text=True, timeout=600)
    text = done.stdout + done.stderr
    if done.returncode == 0:
        return "pass", text
    if done.returncode == 1:
        return "fail", text
    return "error", text


def check_trace(binary: str, header, tensors: Mapping[str, np.ndarray], order, precision: str, workdir: Path) -> Dict[str, Tuple[str, str]]:
    """{node: (verdict, output)} in `order` for every node with tensors in the trace."""
    by_node: Dict[str, Dict[str, np.ndarray]] = {}
    for key, a in tensors.items():
        node, name = key.split("/", 1)
        by_node.setdefault(node, {})[name] = a
    assert set(by_node) <= set(order), f"nodes outside the order: {sorted(set(by_node) - set(order))}"
    return {node: check_node(binary, node, header["params"][node], by_node[node], precision, workdir) for node in order if node in by_node}
