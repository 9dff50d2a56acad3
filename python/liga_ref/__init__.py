"""liga_ref: the deterministic float64 reference implementation ("oracle") of the
LIGA-Stereo equations (Guo, Shi, Wang, Li, "LIGA-Stereo: Learning LiDAR Geometry Aware
Representations for Stereo-based 3D Detector", ICCV 2021), in process from Python.

Every op of the paper (plane sweep, Eq. 2 voxel resampling, the depth loss, rotated IoU,
the heads, the losses, the evaluation) runs forward and, given the cotangents, backward,
exact to float64 rounding and the same bits on every machine; NumPy arrays in and out.
The golden cases, the float32 error models and the judging are the ones of the
`liga-ref` command line, so a check in process and a check through `.npz` files agree.

Functions
---------
ops()                              the op names, in paper order
params(op, profile="paper")        an op's full default parameters (a dict)
tensors(op)                        the tensors an op reads and writes (name, layout,
                                   role, meaning, kind)
run(op, params, tensors, outputs=None)
                                   the oracle's results (outputs; gradients when the
                                   cotangents are given)
compare(op, params, tensors, candidate, precision="f64", ...)
                                   judge a candidate's results against the oracle's
                                   (f64 tolerances, or the float32 error model)
verify(op, results, precision="f64", ...)
                                   judge per-case results against the golden cases,
                                   as `liga-ref verify` judges a candidate file
fixtures(op)                       the golden cases, as dicts of arrays, with their
                                   float32 allowances and exempt elements
inputs(op, params=None, size="toy", seed=0, cotangents=True)
                                   seeded random inputs, bit for bit those of
                                   `liga-ref inputs`
Error                              every error of the oracle (a ValueError)

Arrays in may be float64, float32 (widened exactly), integer (exactly, within
+-2^53) or, for the tensors the table calls masks, bool. Arrays out are float64, and
int64 for integer-valued tensors (class ids, labels, indices, counts, masks).

Submodules
----------
liga_ref.testing                   `check` / `assert_conforms` for pytest: golden and
                                   seeded random cases, float32 judging, shrinking
liga_ref.trace                     `Recorder` (record a whole step as a trace file) and
                                   `check` (`liga-ref trace check`: the first op that
                                   diverges, and where)

Example
-------
>>> import numpy as np, liga_ref
>>> x = {"feat_left": np.zeros((1, 2, 3, 8)), "feat_right": np.zeros((1, 2, 3, 8)),
...      "focal_baseline": np.array([37.5])}
>>> liga_ref.run("plane-sweep", "paper", x)["volume"].shape
(1, 4, 72, 3, 8)
"""

_NATIVE = (
    "Error",
    "__version__",
    "compare",
    "fixtures",
    "inputs",
    "ops",
    "params",
    "run",
    "tensors",
    "verify",
)

try:
    from ._liga_ref import (
        Error,
        __version__,
        compare,
        fixtures,
        inputs,
        ops,
        params,
        run,
        tensors,
        verify,
    )
except ImportError as _e:
    # A source checkout without the compiled module (`pip install .` builds it):
    # `liga_ref.trace` still records traces and checks them through the `liga-ref`
    # binary (binary=... or LIGA_REF_BIN); everything else says what it needs.
    _NATIVE_ERROR = _e
else:
    _NATIVE_ERROR = None
    from . import testing
from . import trace


def __getattr__(name):
    if _NATIVE_ERROR is not None and name in _NATIVE + ("testing",):
        raise ImportError(
            f"liga_ref.{name} needs the compiled module (`pip install .` or `maturin develop` "
            f"from a clone builds it): {_NATIVE_ERROR}"
        )
    raise AttributeError(f"module 'liga_ref' has no attribute {name!r}")


__all__ = list(_NATIVE) + ["testing", "trace"]
