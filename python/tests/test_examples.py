"""python/examples/: float32 ports of Eq. 1 (plane sweep), Eq. 2 (voxel resampling),
Eq. 6 (the depth loss) and the rotated 3D IoU, checked the way a PyTorch user would
check theirs (`liga_ref.testing.check`, precision "f32", golden and random cases), and
a broken twin of each, which the harness must catch and shrink to a small case.

Skipped without the module, like test_bindings.py (CI sets LIGA_REF_REQUIRE_MODULE=1).
"""

import os
import sys
from pathlib import Path

import pytest

try:
    import liga_ref
    from liga_ref.testing import check
except ImportError as e:  # pragma: no cover - depends on the environment
    if os.environ.get("LIGA_REF_REQUIRE_MODULE") == "1":
        raise
    pytest.skip(f"the liga_ref Python module is not installed ({e})", allow_module_level=True)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
import depth_loss_f32  # noqa: E402
import plane_sweep_f32  # noqa: E402
import rotated_iou_f32  # noqa: E402

RANDOM = 50

# op, the port, its broken twin, options, and the largest input (elements over every
# input tensor) the broken twin's failure may shrink to.
EXAMPLES = [
    ("plane-sweep", plane_sweep_f32.plane_sweep, plane_sweep_f32.plane_sweep_broken, {}, 9),
    ("depth-loss", depth_loss_f32.depth_loss, depth_loss_f32.depth_loss_broken, {}, 12),
    ("iou3d-elementwise", rotated_iou_f32.rotated_iou, rotated_iou_f32.rotated_iou_broken, {"forward_only": True}, 14),
]

try:
    import voxel_resample_f32  # noqa: E402

    EXAMPLES.insert(
        1,
        # Each shrinking step runs the NumPy port, the oracle and the float32 model: 300
        # steps keep the CI time small and still shrink far below the first case.
        ("voxel-resample", voxel_resample_f32.voxel_resample, voxel_resample_f32.voxel_resample_broken, voxel_resample_f32.OPTIONS, 400),
    )
except ImportError:  # pragma: no cover
    pass


@pytest.mark.parametrize("op,port,broken,options,max_size", EXAMPLES, ids=[e[0] for e in EXAMPLES])
def test_the_float32_port_conforms(op, port, broken, options, max_size):
    report = check(op, port, precision="f32", random=RANDOM, **options)
    assert report["passed"] and report["failure"] is None
    assert report["golden"]["passed_cases"] == report["golden"]["cases"] > 0
    assert report["random_cases"] == RANDOM


@pytest.mark.parametrize("op,port,broken,options,max_size", EXAMPLES, ids=[e[0] for e in EXAMPLES])
def test_the_broken_twin_is_caught_and_shrunk(op, port, broken, options, max_size):
    shrink = {"max_shrink_steps": 300} if op == "voxel-resample" else {}
    with pytest.raises(AssertionError) as caught:
        check(op, broken, precision="f32", random=RANDOM, **options, **shrink)
    text = str(caught.value)
    assert "conformance: FAIL" in text
    report = caught.value.report
    assert report["text"] == text and not report["passed"]
    # Both halves catch it: golden cases fail, and a random case fails and is shrunk.
    assert report["golden"]["passed_cases"] < report["golden"]["cases"]
    failure = report["failure"]
    assert failure is not None
    assert f"seed {failure['seed']}" in text and "reproduce with random=1" in text
    original = sum(_elements(s) for s in failure["original_shapes"].values())
    assert failure["size"] <= original and failure["size"] <= max_size, failure["shapes"]
    assert failure["shrink_steps"] > 0 and failure["reasons"]
    # The seed reproduces the failure on its own, shrunk to the same case.
    again = liga_ref._liga_ref._check(op, broken, precision="f32", random=1, seed=failure["seed"], golden=False, **options, **shrink)
    assert again["failure"]["shapes"] == failure["shapes"] and again["failure"]["reasons"] == failure["reasons"]


def _elements(shape):
    n = 1
    for s in shape:
        n *= s
    return n
