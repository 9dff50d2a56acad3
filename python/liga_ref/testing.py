"""liga_ref.testing: check your implementation of a LIGA-Stereo op against the oracle,
from pytest, in process.

`check(op, fn, ...)` runs `fn` on the op's golden cases and on `random` seeded random
cases, judges every result against the oracle (float64 tolerances, or the op's float32
error model with `precision="f32"`), and, when a random case fails, shrinks it to the
smallest failing case it can find (shapes first, then values) and raises
`AssertionError` whose message is that case's report with the seed that reproduces it.
`assert_conforms(...)` is the same call for a one-line test.

The generation, judging and shrinking are the Rust conformance driver's
(`liga_ref::conformance::check`): a Python candidate meets exactly the cases and rules
a Rust candidate meets.

The candidate
-------------
`fn(inputs, params) -> dict` gets

* `inputs`: a dict of NumPy arrays named as in `liga_ref.tensors(op)` (float64;
  integer-valued tensors such as class ids, labels, indices and masks as int64), the
  cotangents `d_<output>` included unless `forward_only=True`;
* `params`: the op's full parameters, a dict (as `liga_ref.params(op, profile)`);

and returns every output and, when the cotangents are given, every gradient
`d_<input>`, by name: NumPy arrays or anything `numpy.asarray` takes (a CPU tensor,
a list). float32 results are accepted (and judged by the float32 model with
`precision="f32"`); integer and bool results are converted exactly; float16, complex
and object arrays are refused. A `fn` that raises, returns something other than a dict,
misses a result, returns an unknown name, a wrong shape, or NaN where a finite value is
expected fails the case it did that on, with a report naming the case and the problem.

Example (pytest)
----------------
>>> import numpy as np
>>> from liga_ref.testing import assert_conforms
>>> def iou_f32(inputs, params):          # a float32 implementation of yours
...     ...
>>> def test_my_rotated_iou():
...     assert_conforms("iou3d-elementwise", iou_f32, precision="f32", random=100)

A CUDA kernel behind a PyTorch function
---------------------------------------
Wrap the kernel so that the harness sees NumPy in and out, and run the backward
through autograd with the oracle's cotangents::

    import torch
    from liga_ref.testing import assert_conforms

    def plane_sweep_cuda(inputs, params):
        dev = torch.device("cuda")
        left = torch.tensor(inputs["feat_left"], dtype=torch.float32, device=dev, requires_grad=True)
        right = torch.tensor(inputs["feat_right"], dtype=torch.float32, device=dev, requires_grad=True)
        fb = torch.tensor(inputs["focal_baseline"], dtype=torch.float32, device=dev)
        volume = my_ext.plane_sweep(left, right, fb, params)       # your kernel
        out = {"volume": volume.detach().cpu().numpy()}
        if "d_volume" in inputs:                                   # backward wanted
            d = torch.tensor(inputs["d_volume"], dtype=torch.float32, device=dev)
            gl, gr = torch.autograd.grad(volume, (left, right), d)
            out["d_feat_left"] = gl.cpu().numpy()
            out["d_feat_right"] = gr.cpu().numpy()
        return out

    def test_plane_sweep_kernel():
        assert_conforms("plane-sweep", plane_sweep_cuda, precision="f32", random=200)

The float32 model allows the error of a float32 evaluation of the op's formula (with
a safety factor); a kernel that uses TF32 or half precision internally is not a float32
implementation and will rightly fail. Set `torch.backends.cuda.matmul.allow_tf32 =
False` and `torch.backends.cudnn.allow_tf32 = False` in such tests.
"""

from typing import Any, Callable, Mapping, Optional, Sequence

from . import _liga_ref

__all__ = ["check", "assert_conforms", "ConformanceReport", "ConformanceError"]

Candidate = Callable[[dict, dict], Mapping[str, Any]]


class ConformanceReport(dict):
    """What `check` found, as a dict: `passed`, `text` (the report), `golden` (the
    golden cases' report: `cases`, `passed_cases`, `failures`, `exempt_elements`, ...),
    `random_cases`, `random_requested`, `random_exempt`, and `failure` (the smallest
    failing random case: `seed`, `profile`, `params`, `inputs`, `shapes`, `size`,
    `reasons`, `original_shapes`, `shrink_steps`; `None` if none failed)."""

    def __str__(self) -> str:  # the report, as the AssertionError carries it
        return self["text"]


class ConformanceError(AssertionError):
    """The `AssertionError` `check` raises: its message is the report's text, and
    `.report` the whole `ConformanceReport` (e.g. `.report["failure"]["seed"]`)."""

    def __init__(self, report: ConformanceReport):
        super().__init__(report["text"])
        self.report = report


def check(
    op: str,
    fn: Candidate,
    params: Optional[Mapping[str, Any]] = None,
    precision: str = "f64",
    golden: bool = True,
    random: int = 200,
    seed: int = 0,
    sizes: int = 1,
    *,
    profile: Optional[str] = None,
    forward_only: bool = False,
    flags: Optional[Sequence[str]] = None,
    max_shrink_steps: int = 2000,
) -> ConformanceReport:
    """Checks `fn(inputs, params) -> dict of arrays` against the oracle of `op`.

    Runs the golden cases (`golden=True`; `flags` selects those carrying one of the
    flags) and `random` seeded random cases (random case `i` is drawn from seed
    `seed + i`; shapes, values and, unless fixed, parameters varied as the Rust
    strategies vary them, border and tie cases included), judged by `precision`:
    `"f64"` (each golden group's tolerance, the op's default on random cases) or
    `"f32"` (the op's float32 error model, elementwise; elements float32 can flip
    exempt and counted).

    `params`: fields to fix (a dict, partial: laid over the defaults of `profile`,
    paper if `None`); random cases then all use exactly these parameters and golden
    cases whose parameters differ in one of them are skipped. `None`: random
    parameters. `profile`: `"paper"` or `"upstream"` only (both if `None`). `sizes`:
    multiplies how large the random shapes get (1: small). `forward_only`: no
    cotangents, no gradients judged.

    Returns the report (a `ConformanceReport`) when every case passed; raises
    `ConformanceError` (an `AssertionError`, the report under `.report`) with the
    report as its message otherwise: the golden table, the
    failing golden cases and, for a random failure, the smallest failing case (its
    seed, parameters, input shapes and values, and what failed). Reproduce a random
    failure with `check(op, fn, random=1, seed=<its seed>, golden=False)` and the same
    `params`, `profile` and `sizes`. Raises `liga_ref.Error` for bad options (unknown
    op, an op without random cases when `random > 0`, bad parameters).

    >>> from liga_ref.testing import check
    >>> def oracle(inputs, params):
    ...     return liga_ref.run("box-encode", params, inputs)
    >>> check("box-encode", oracle, random=20)["passed"]
    True
    """
    report = ConformanceReport(
        _liga_ref._check(
            op,
            fn,
            params=params,
            precision=precision,
            golden=golden,
            random=random,
            seed=seed,
            sizes=sizes,
            profile=profile,
            forward_only=forward_only,
            flags=list(flags) if flags is not None else None,
            max_shrink_steps=max_shrink_steps,
        )
    )
    if not report["passed"]:
        raise ConformanceError(report)
    return report


def assert_conforms(op: str, fn: Candidate, **options: Any) -> None:
    """`check(op, fn, **options)` for a one-line test: raises `AssertionError` with the
    report of the smallest failing case (and its seed) unless every case passes.

    >>> from liga_ref.testing import assert_conforms
    >>> assert_conforms("iou3d-elementwise", my_iou_f32, precision="f32")
    """
    check(op, fn, **options)
