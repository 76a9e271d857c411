"""terrashade compute core: height-field horizons and visibility, SH algebra, blockers and shading.

Pure numerics: imports numpy and, lazily, pyopencl; never :mod:`tiles` or :mod:`service`.
Every OpenCL kernel under ``kernels/`` has a float64 numpy reference beside it.
"""

from __future__ import annotations

from . import exp, sh
from .backend import Backend, NumpyBackend, OpenCLBackend, select
from .errors import ComputeError, DeviceUnavailable, InvalidParameter, KernelBuildError

__all__ = [
    "Backend",
    "ComputeError",
    "DeviceUnavailable",
    "InvalidParameter",
    "KernelBuildError",
    "NumpyBackend",
    "OpenCLBackend",
    "exp",
    "select",
    "sh",
]
