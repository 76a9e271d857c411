"""terrashade compute core: height-field horizons and visibility, SH algebra, blockers and shading.

Pure numerics: imports numpy and, lazily, pyopencl; never :mod:`tiles` or :mod:`service`.
Every OpenCL kernel under ``kernels/`` has a float64 numpy reference beside it.
"""

from __future__ import annotations

import importlib
from typing import Any

from terrashade.compute.errors import ComputeError, DeviceUnavailable, InvalidParameter, KernelBuildError

_LAZY = {"Backend": ".runtime.backend", "NumpyBackend": ".runtime.backend", "OpenCLBackend": ".runtime.backend",
         "select": ".runtime.backend"}
"""Names imported on first use, so that ``compute.errors`` or ``compute.geometry`` alone stay light."""


def __getattr__(name: str) -> Any:
    if name not in _LAZY:
        raise AttributeError(f"module 'terrashade.compute' has no attribute {name!r}")
    mod = importlib.import_module(_LAZY[name], __name__)
    return getattr(mod, name)

__all__ = [
    "Backend",
    "ComputeError",
    "DeviceUnavailable",
    "InvalidParameter",
    "KernelBuildError",
    "NumpyBackend",
    "OpenCLBackend",
    "select",
]
