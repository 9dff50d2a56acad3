"""Type stubs of the native extension `liga_ref._liga_ref` (pyext/src/lib.rs)."""

from typing import Any, Callable, Iterable, Mapping, Optional, Sequence, Union

import numpy as np
import numpy.typing as npt

ArrayLike = npt.ArrayLike
Params = Union[Mapping[str, Any], str]

__version__: str

class Error(ValueError): ...

def ops() -> list[str]: ...
def params(op: str, profile: str = "paper") -> dict[str, Any]: ...
def tensors(op: str) -> list[dict[str, str]]: ...
def run(
    op: str,
    params: Params,
    tensors: Mapping[str, ArrayLike],
    outputs: Optional[Sequence[str]] = None,
) -> dict[str, np.ndarray]: ...
def compare(
    op: str,
    params: Params,
    tensors: Mapping[str, ArrayLike],
    candidate: Mapping[str, ArrayLike],
    atol: Optional[float] = None,
    rtol: Optional[float] = None,
    forward_only: bool = False,
    precision: str = "f64",
) -> dict[str, Any]: ...
def verify(
    op: str,
    results: Iterable[Mapping[str, Any]],
    precision: str = "f64",
    forward_only: bool = False,
    tolerance_scale: float = 1.0,
) -> dict[str, Any]: ...
def fixtures(op: str) -> list[dict[str, Any]]: ...
def inputs(
    op: str,
    params: Optional[Params] = None,
    size: str = "toy",
    seed: int = 0,
    cotangents: bool = True,
) -> dict[str, np.ndarray]: ...
def _check(
    op: str,
    fn_: Callable[[dict[str, np.ndarray], dict[str, Any]], Mapping[str, ArrayLike]],
    params: Optional[Mapping[str, Any]] = None,
    precision: str = "f64",
    golden: bool = True,
    random: int = 200,
    seed: int = 0,
    sizes: int = 1,
    profile: Optional[str] = None,
    forward_only: bool = False,
    flags: Optional[Sequence[str]] = None,
    max_shrink_steps: int = 2000,
) -> dict[str, Any]: ...
