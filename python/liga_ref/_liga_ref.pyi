"""Type stubs of the native extension `liga_ref._liga_ref` (src/python.rs)."""

from typing import Any, Mapping, Optional, Sequence, Union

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
) -> dict[str, Any]: ...
def fixtures(op: str) -> list[dict[str, Any]]: ...
