"""Read liga-ref golden fixtures into NumPy arrays and write candidate directories.

Standard library plus NumPy only. The format is documented in spec/fixtures.md:
fixture files have schema "liga-ref-fixtures" version 2 (version 1, without the float32
fields, is still read), candidate files schema "liga-ref-candidate" version 1, and
MANIFEST.json lists every fixture file with its SHA-256.

Version 2 cases carry the float32 judgement of the op's error model: `case.f32_tolerance`
maps each output and gradient name to an array of per-element allowances (or a float
for the whole tensor), and `case.f32_unstable` maps tensor names to the multi-indices
float32 may flip; `case.f32_tolerance` is None for ops without a model (and in version 1).
`within_f32_tolerance(case, name, got)` applies them the way `verify --precision f32` does.

Typical use::

    from liga_ref_fixtures import load_suite, write_candidate
    for fixture in load_suite("fixtures"):
        results = []
        for group, case in fixture.cases():
            outputs, gradients = my_impl(group.params, case.inputs, case.cotangents)
            results.append({"id": case.id, "outputs": outputs, "gradients": gradients})
        write_candidate("candidate", fixture.op, "my-impl 1.0", results)
    # then: liga-ref verify --candidate candidate
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Iterator, List, Optional, Tuple

import numpy as np

FIXTURE_SCHEMA = "liga-ref-fixtures"
CANDIDATE_SCHEMA = "liga-ref-candidate"
MANIFEST_SCHEMA = "liga-ref-manifest"
SCHEMA_VERSION = 1  # candidates and the manifest
FIXTURE_SCHEMA_VERSIONS = (1, 2)  # fixture files this loader reads

_TAGGED = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}


class FixtureError(ValueError):
    """A fixture or manifest that cannot be read as schema version 1."""


def _reject_constant(name: str) -> float:
    # Python's json accepts the non-standard NaN/Infinity literals; fixtures never
    # contain them (non-finite values are tagged strings), so their presence is an error.
    raise FixtureError(f"non-standard JSON constant {name!r}")


def tensor_from_json(obj: Dict[str, Any], where: str) -> np.ndarray:
    """{"shape": [...], "data": [...]} -> float64 array, row-major."""
    try:
        shape = tuple(int(s) for s in obj["shape"])
        raw = obj["data"]
    except (KeyError, TypeError) as e:
        raise FixtureError(f"{where}: not a tensor object ({e})") from None
    values = []
    for v in raw:
        if isinstance(v, str):
            if v not in _TAGGED:
                raise FixtureError(f"{where}: unknown tagged number {v!r}")
            values.append(_TAGGED[v])
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            values.append(float(v))
        else:
            raise FixtureError(f"{where}: bad data value {v!r}")
    expected = int(np.prod(shape)) if shape else 1
    if len(values) != expected:
        raise FixtureError(f"{where}: {len(values)} values for shape {shape}")
    return np.array(values, dtype=np.float64).reshape(shape)


def tensor_to_json(a: np.ndarray) -> Dict[str, Any]:
    """float64 array -> {"shape": [...], "data": [...]} with tagged non-finite values."""
    a = np.asarray(a, dtype=np.float64)
    # np.ascontiguousarray turns a 0-d array into shape (1,); keep the true shape.
    a = np.ascontiguousarray(a).reshape(a.shape)
    data: List[Any] = []
    for v in a.reshape(-1).tolist():
        if math.isnan(v):
            data.append("NaN")
        elif math.isinf(v):
            data.append("Infinity" if v > 0 else "-Infinity")
        else:
            data.append(v)
    return {"shape": list(a.shape), "data": data}


@dataclass
class Case:
    id: int
    name: str
    comment: str
    flags: List[str]
    seed: int
    inputs: Dict[str, np.ndarray]
    outputs: Dict[str, np.ndarray]
    cotangents: Dict[str, np.ndarray]
    gradients: Dict[str, np.ndarray]
    f32_tolerance: Optional[Dict[str, Any]] = None
    f32_unstable: Dict[str, List[Tuple[int, ...]]] = field(default_factory=dict)
    f64_unstable: Dict[str, List[Tuple[int, ...]]] = field(default_factory=dict)


@dataclass
class Group:
    name: str
    profile: str
    params: Dict[str, Any]
    tolerance: Dict[str, float]
    gradient_tolerance: Dict[str, float]
    cases: List[Case] = field(default_factory=list)


@dataclass
class Fixture:
    path: Path
    op: str
    equation: str
    spec: str
    seed: int
    notes: Dict[str, str]
    groups: List[Group]

    def cases(self) -> Iterator[Tuple[Group, Case]]:
        for g in self.groups:
            for c in g.cases:
                yield g, c


def _load_json(path: Path) -> Dict[str, Any]:
    try:
        with open(path, "r", encoding="utf-8") as f:
            return json.load(f, parse_constant=_reject_constant)
    except json.JSONDecodeError as e:
        raise FixtureError(f"{path}: not valid JSON ({e})") from None


def _check_schema(doc: Dict[str, Any], schema: str, path: Path, versions=(SCHEMA_VERSION,)) -> None:
    if doc.get("schema") != schema or doc.get("schema_version") not in versions:
        raise FixtureError(
            f"{path}: unsupported schema {doc.get('schema')!r} version {doc.get('schema_version')!r}"
            f" (this loader reads {schema!r} version {' or '.join(str(v) for v in versions)})"
        )


def _f32_tolerance(obj: Dict[str, Any], where: str) -> Dict[str, Any]:
    out = {}
    for name, t in obj.items():
        if set(t) == {"atol"}:
            out[name] = float(t["atol"])
        elif set(t) == {"allowed"}:
            out[name] = tensor_from_json(t["allowed"], f"{where} f32_tolerance.{name}")
        else:
            raise FixtureError(f"{where}: f32_tolerance.{name} must hold exactly one of 'atol', 'allowed'")
    return out


def within_f32_tolerance(case: "Case", name: str, got: np.ndarray) -> np.ndarray:
    """Elementwise verdict of `verify --precision f32` for tensor `name` of `case`:
    |got - expected| <= allowed, exempt (True) where float32 may flip a decision."""
    if case.f32_tolerance is None:
        raise FixtureError(f"case {case.id}: the op has no float32 error model (no f32_tolerance)")
    expected = case.outputs[name] if name in case.outputs else case.gradients[name]
    allowed = np.broadcast_to(np.asarray(case.f32_tolerance[name], dtype=np.float64), expected.shape)
    ok = np.abs(np.asarray(got, dtype=np.float64) - expected) <= allowed
    ok |= ~np.isfinite(expected) & ((np.isnan(expected) & np.isnan(got)) | (expected == got))
    for index in case.f32_unstable.get(name, []):
        ok[tuple(index)] = True
    return ok


def load_fixture(path: os.PathLike) -> Fixture:
    path = Path(path)
    doc = _load_json(path)
    _check_schema(doc, FIXTURE_SCHEMA, path, FIXTURE_SCHEMA_VERSIONS)
    groups = []
    for g in doc["test_groups"]:
        cases = []
        for c in g["cases"]:
            where = f"{path} case {c['id']}"
            tensors = {
                part: {k: tensor_from_json(v, f"{where} {part}.{k}") for k, v in c[part].items()}
                for part in ("inputs", "outputs", "cotangents", "gradients")
            }
            f32_tol = c.get("f32_tolerance")
            if doc["schema_version"] < 2 and (f32_tol is not None or "f32_unstable" in c):
                raise FixtureError(f"{where}: float32 fields need schema version 2")
            cases.append(
                Case(
                    c["id"], c["name"], c["comment"], list(c["flags"]), c["seed"], **tensors,
                    f32_tolerance=None if f32_tol is None else _f32_tolerance(f32_tol, where),
                    f32_unstable={k: [tuple(i) for i in v] for k, v in c.get("f32_unstable", {}).items()},
                    f64_unstable={k: [tuple(i) for i in v] for k, v in c.get("f64_unstable", {}).items()},
                )
            )
        groups.append(Group(g["name"], g["profile"], g["params"], g["tolerance"], g["gradient_tolerance"], cases))
    n = sum(len(g.cases) for g in groups)
    if n != doc["number_of_cases"]:
        raise FixtureError(f"{path}: number_of_cases {doc['number_of_cases']} but {n} cases")
    notes = {k: v["description"] for k, v in doc["notes"].items()}
    return Fixture(path, doc["op"], doc["equation"], doc["spec"], doc["seed"], notes, groups)


def load_suite(directory: os.PathLike) -> List[Fixture]:
    """Every fixture listed in MANIFEST.json, after checking its SHA-256."""
    directory = Path(directory)
    manifest_path = directory / "MANIFEST.json"
    manifest = _load_json(manifest_path)
    _check_schema(manifest, MANIFEST_SCHEMA, manifest_path)
    out = []
    for entry in manifest["files"]:
        path = directory / entry["file"]
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        if digest != entry["sha256"]:
            raise FixtureError(f"{path}: SHA-256 {digest} but the manifest lists {entry['sha256']}")
        out.append(load_fixture(path))
    return out


def write_candidate(directory: os.PathLike, op: str, implementation: str, results: List[Dict[str, Any]]) -> Path:
    """Write <directory>/<op>.json in schema liga-ref-candidate version 1.

    `results` is a list of {"id": int, "outputs": {name: array}, "gradients": {name: array}}.
    The file is written to a temporary name and renamed into place when complete.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    doc = {
        "schema": CANDIDATE_SCHEMA,
        "schema_version": SCHEMA_VERSION,
        "op": op,
        "implementation": implementation,
        "results": [
            {
                "id": int(r["id"]),
                "outputs": {k: tensor_to_json(v) for k, v in sorted(r["outputs"].items())},
                "gradients": {k: tensor_to_json(v) for k, v in sorted(r.get("gradients", {}).items())},
            }
            for r in results
        ],
    }
    target = directory / f"{op}.json"
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{op}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(doc, f, allow_nan=False)
        os.replace(tmp, target)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return target
