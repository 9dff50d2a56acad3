"""Eq. 1 (the plane-sweep volume) in float32, PyTorch style, and a broken twin.

`plane_sweep` is what a PyTorch user's port looks like: every intermediate float32,
whole-array gathers for the forward and a scatter-add for the backward. It uses the
vectorised NumPy variant written from spec/plane_sweep.md (python/plane_sweep_numpy.py),
which computes in the dtype of its inputs, on float32 copies of the inputs.

`plane_sweep_broken` makes a classic porting mistake: it forgets that the disparity is
in feature pixels and divides by the depth alone (`f·L / d` instead of
`f·L / (d · s_F)`). `liga_ref.testing` catches it and shrinks it to a tiny case.

    python -c "import plane_sweep_f32 as m; m.main()"      # from python/examples
"""

import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
import plane_sweep_numpy  # noqa: E402  (python/plane_sweep_numpy.py)

F32 = np.float32


def plane_sweep(inputs, params):
    left = inputs["feat_left"].astype(F32)
    right = inputs["feat_right"].astype(F32)
    fb = inputs["focal_baseline"].astype(F32)
    out = {"volume": plane_sweep_numpy.forward(params, left, right, fb)}
    if "d_volume" in inputs:
        d_left, d_right = plane_sweep_numpy.backward(params, left, right, fb, inputs["d_volume"].astype(F32))
        out["d_feat_left"], out["d_feat_right"] = d_left, d_right
    return out


def plane_sweep_broken(inputs, params):
    """The disparity not divided by the feature stride."""
    return plane_sweep(inputs, dict(params, feature_stride=1.0))


def main():
    from liga_ref.testing import check

    print(check("plane-sweep", plane_sweep, precision="f32", random=50)["text"])
    try:
        check("plane-sweep", plane_sweep_broken, precision="f32", random=50)
    except AssertionError as e:
        print(e)


if __name__ == "__main__":
    main()
