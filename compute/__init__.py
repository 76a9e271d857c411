"""terrashade compute core: SH algebra, exponentiation and (later) height-field visibility.

Pure numerics: imports numpy and, lazily, pyopencl; never :mod:`tiles` or :mod:`service`.
Every OpenCL kernel under ``kernels/`` has a float64 numpy reference beside it.
"""

from __future__ import annotations

from . import exp, sh
from .backend import Backend, NumpyBackend, OpenCLBackend, select
from .errors import ComputeError, DeviceUnavailable, KernelBuildError

__all__ = [
    "Backend",
    "ComputeError",
    "DeviceUnavailable",
    "KernelBuildError",
    "NumpyBackend",
    "OpenCLBackend",
    "exp",
    "select",
    "sh",
]
