"""Recording a PyTorch step as a `liga-ref` trace with tensor hooks (issue 22).

The pattern, shown on the BEV op (height pooling + channel merge, spec/voxel_resample.md,
"BEV"), upstream layout (N, C, Z, Y, X), vertical axis 2, factor 4:

* record each op input when the forward computes it: `rec.record(node, name=tensor)`
  (the Recorder copies `tensor.detach().cpu().numpy()`, so a later in-place change, e.g.
  an `inplace=True` ReLU, does not reach the trace);
* register `rec.hook(node, "d_<name>")` on every tensor whose gradient the oracle judges
  or consumes: on the op's output (its cotangent, `d_bev`: the sum over all consumers of
  that tensor) and on its input (the gradient the op sends back, `d_volume`);
* `loss.backward()`, then `rec.save(path)` and `liga-ref trace check path` (or
  `liga_ref.trace.check(path)` with the compiled module).

Run it: `python3 python/examples/trace_torch_hooks.py OUT.npz [float32|float64]`, then
`liga-ref trace check OUT.npz --precision f32|f64`. Needs torch (not a dependency of
liga_ref; python/tests/test_trace.py skips this example when torch is missing).
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import torch

try:
    from liga_ref.trace import Recorder
except ImportError:  # a clone without the compiled module: the pure-Python file itself
    _path = Path(__file__).resolve().parents[1] / "liga_ref" / "trace.py"
    _spec = importlib.util.spec_from_file_location("liga_ref_trace_standalone", _path)
    _mod = importlib.util.module_from_spec(_spec)
    sys.modules[_spec.name] = _mod
    _spec.loader.exec_module(_mod)
    Recorder = _mod.Recorder

BEV_PARAMS = {"profile": "upstream", "vertical_axis": 2, "factor": 4}


def bev_torch(volume: torch.Tensor, factor: int = 4) -> torch.Tensor:
    """(N, C, Z, Y, X) -> (N, C * Z', Y, X): mean over `factor` heights, channel c Z' + z'."""
    n, c, z, y, x = volume.shape
    zp = z // factor
    pooled = volume[:, :, : zp * factor].reshape(n, c, zp, factor, y, x).mean(dim=3)
    return pooled.reshape(n, c * zp, y, x)


def record_bev_step(seed: int = 0, dtype: torch.dtype = torch.float64, broken: bool = False) -> Recorder:
    """One toy step through `bev_torch` with a toy backbone and loss around it, recorded.
    `broken=True` merges the channels height-major (z' C + c): the bug the trace must name."""
    rec = Recorder(profile="upstream", step="train")
    rec.params("bev", BEV_PARAMS)
    g = torch.Generator().manual_seed(seed)
    # the 3D convolution's output (a cut point: the network's tensor that the op consumes)
    v6 = torch.randn(1, 2, 8, 4, 4, generator=g, dtype=dtype).requires_grad_(True)
    rec.record("bev", volume=v6)
    v6.register_hook(rec.hook("bev", "d_volume"))
    bev = bev_torch(v6)
    if broken:
        bev = bev.reshape(1, 2, 2, 4, 4).transpose(1, 2).reshape(1, 4, 4, 4)
    rec.record("bev", bev=bev)
    bev.register_hook(rec.hook("bev", "d_bev"))
    w = torch.randn(3, 4, generator=g, dtype=dtype)  # a toy BEV backbone and loss
    loss = torch.einsum("oc,ncyx->noyx", w, bev).square().sum()
    loss.backward()
    return rec


if __name__ == "__main__":
    out = sys.argv[1] if len(sys.argv) > 1 else "bev_trace.npz"
    dtype = {"float32": torch.float32, "float64": torch.float64}[sys.argv[2] if len(sys.argv) > 2 else "float64"]
    print(record_bev_step(dtype=dtype).save(out))
