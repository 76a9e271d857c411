"""Backends: the same operations on OpenCL (float32 kernels) or numpy (float64 references).

``select("auto" | "opencl" | "numpy")`` returns a :class:`Backend`. ``"auto"`` takes OpenCL when
a device exists and falls back to numpy only when fallback is allowed (the default, or the
environment variable ``TERRASHADE_ALLOW_NUMPY_FALLBACK=0`` to forbid it); ``"opencl"`` never
falls back. The environment variable ``TERRASHADE_BACKEND`` gives the default choice.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from . import exp as _exp
from . import sh, terrain
from .errors import DeviceUnavailable
from .horizon import Grid
from .lighting import Lighting
from .shading import Material
from .terrain import TerrainParams

BACKEND_ENV = "TERRASHADE_BACKEND"
FALLBACK_ENV = "TERRASHADE_ALLOW_NUMPY_FALLBACK"
CHOICES = ("auto", "opencl", "numpy")
_METHOD_CODES = {"ps2": 0, "ol": 1}
_LOCAL = 256

log = logging.getLogger(__name__)


class Backend(Protocol):
    """Operations every backend offers, with the same signatures and shapes."""

    name: str

    def product(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Batched SH product ``(..., 16) x (..., 16) -> (..., 16)``."""
        ...

    def square(self, a: np.ndarray) -> np.ndarray:
        """Batched SH square."""
        ...

    def sh_exp(self, f: np.ndarray, method: str = "ps2") -> np.ndarray:
        """Batched SH exponentiation (see :func:`compute.exp.sh_exp`)."""
        ...

    def terrain(self, height: np.ndarray, grid: Grid, product: str, params: TerrainParams,
                progress: Callable[[int], None] | None = None, spheres: np.ndarray | None = None) -> np.ndarray:
        """A terrain product ``(bands, rows, cols)``, optionally with sphere blockers (see :mod:`compute.terrain`)."""
        ...

    def render(self, height: np.ndarray, grid: Grid, product: str, params: TerrainParams, lighting: Lighting,
               material: Material, spheres: np.ndarray | None = None,
               progress: Callable[[int], None] | None = None, **given: Any) -> np.ndarray:
        """Shaded radiance ``(3, rows, cols)`` or diffuse transfer ``(16, rows, cols)`` (see :mod:`compute.render`;
        ``given``: ``logvis``, ``sun_slopes``, ``nrm`` computed elsewhere)."""
        ...

    def sun_horizon(self, height: np.ndarray, grid: Grid, azimuth_deg: float, curvature: bool = False,
                    refraction: float = 0.13) -> np.ndarray:
        """Exact horizon slopes ``(rows, cols)`` in one compass azimuth (degrees)."""
        ...

    def cast(self, height: np.ndarray, grid: Grid, hf_log: np.ndarray, spheres: np.ndarray, output: str = "vis",
             nrm: np.ndarray | None = None) -> np.ndarray:
        """Sphere blockers added to a given terrain log-SH (see :func:`compute.blockers.cast_reference`)."""
        ...

    def points(self, height: np.ndarray, grid: Grid, points: np.ndarray, normals: np.ndarray,
               spheres: np.ndarray | None = None, **kw: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(vis (N, 16), ao (N,))`` of shading points above a height field (see :mod:`compute.points`)."""
        ...


class NumpyBackend:
    """The float64 numpy references; always available."""

    name = "numpy"
    device = "numpy (float64 reference)"

    def product(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """See :func:`compute.sh.product`."""
        return sh.product(a, b)

    def square(self, a: np.ndarray) -> np.ndarray:
        """See :func:`compute.sh.square`."""
        return sh.square(a)

    def sh_exp(self, f: np.ndarray, method: str = "ps2") -> np.ndarray:
        """See :func:`compute.exp.sh_exp`."""
        return _exp.sh_exp(f, method)

    def terrain(self, height: np.ndarray, grid: Grid, product: str, params: TerrainParams,
                progress: Callable[[int], None] | None = None, spheres: np.ndarray | None = None) -> np.ndarray:
        """See :func:`compute.terrain.shade_terrain_reference`."""
        return terrain.shade_terrain_reference(height, grid, product, params, progress, spheres)

    def render(self, height: np.ndarray, grid: Grid, product: str, params: TerrainParams, lighting: Lighting,
               material: Material, spheres: np.ndarray | None = None,
               progress: Callable[[int], None] | None = None, **given: Any) -> np.ndarray:
        """See :func:`compute.render.render_reference`."""
        from . import render

        return render.render_reference(height, grid, product, params, lighting, material, spheres, progress, **given)

    def sun_horizon(self, height: np.ndarray, grid: Grid, azimuth_deg: float, curvature: bool = False,
                    refraction: float = 0.13) -> np.ndarray:
        """See :func:`compute.horizon.exact_reference`."""
        from . import horizon as hz

        return hz.exact_reference(height, grid, azimuths=np.array([azimuth_deg]), curvature=curvature,
                                  refraction=refraction)[0]

    def cast(self, height: np.ndarray, grid: Grid, hf_log: np.ndarray, spheres: np.ndarray, output: str = "vis",
             nrm: np.ndarray | None = None) -> np.ndarray:
        """See :func:`compute.blockers.cast_reference`."""
        from . import blockers

        return blockers.cast_reference(height, grid, hf_log, spheres, output, nrm)

    def points(self, height: np.ndarray, grid: Grid, points: np.ndarray, normals: np.ndarray,
               spheres: np.ndarray | None = None, **kw: Any) -> tuple[np.ndarray, np.ndarray]:
        """See :func:`compute.points.shade_reference`."""
        from . import points as pts

        return pts.shade_reference(height, grid, points, normals, spheres, **kw)


def _as_f32_rows(a: object, name: str) -> tuple[np.ndarray, tuple[int, ...]]:
    arr = np.asarray(a)
    if arr.dtype != np.float32:
        arr = sh.as_sh(arr, name)  # validates and widens; narrowed below
    elif arr.ndim < 1 or arr.shape[-1] != sh.N_COEFFS:
        raise ValueError(f"{name} must have shape (..., {sh.N_COEFFS}) (order-{sh.ORDER} SH), got {arr.shape}")
    return np.ascontiguousarray(arr.reshape(-1, sh.N_COEFFS), dtype=np.float32), arr.shape


class OpenCLBackend:
    """Float32 kernels of ``compute/kernels/sh.cl`` on one OpenCL device."""

    name = "opencl"

    def __init__(self, device: str | None = None) -> None:
        from .cl_runtime import get_runtime

        self.runtime = get_runtime(device)
        self.device = self.runtime.label
        self._k_product = self.runtime.kernel("sh", "sh_product_batch")
        self._k_square = self.runtime.kernel("sh", "sh_square_batch")
        self._k_exp = self.runtime.kernel("sh", "sh_exp_batch")
        self._lock = threading.Lock()  # a kernel's arguments are shared state: one launch at a time
        self.last_kernel_s = 0.0
        """Device time of the last kernel launched, in seconds (profiling events)."""

    def _run(self, kernel: Any, inputs: list[np.ndarray], shape: tuple[int, ...], *scalars: Any) -> np.ndarray:
        import pyopencl as cl

        n = inputs[0].shape[0]
        out = np.empty((n, sh.N_COEFFS), dtype=np.float32)
        if n == 0:
            return out.reshape(shape)
        ctx, q = self.runtime.context, self.runtime.queue
        mf = cl.mem_flags
        # On CPU devices the host arrays serve as device memory (no copies); elsewhere copy in.
        host = mf.USE_HOST_PTR if self.runtime.is_cpu else mf.COPY_HOST_PTR
        bufs = [cl.Buffer(ctx, mf.READ_ONLY | host, hostbuf=a) for a in inputs]
        gsize = ((n + _LOCAL - 1) // _LOCAL) * _LOCAL
        with self._lock:
            if self.runtime.is_cpu:
                d_out = cl.Buffer(ctx, mf.WRITE_ONLY | mf.USE_HOST_PTR, hostbuf=out)
                evt = kernel(q, (gsize,), (_LOCAL,), *bufs, d_out, np.uint32(n), *scalars)
                mapped, _ = cl.enqueue_map_buffer(q, d_out, cl.map_flags.READ, 0, out.shape, out.dtype,
                                                  wait_for=[evt])
                del mapped  # mapping synchronises the host copy (a no-op on unified memory)
            else:
                d_out = cl.Buffer(ctx, mf.WRITE_ONLY, out.nbytes)
                evt = kernel(q, (gsize,), (_LOCAL,), *bufs, d_out, np.uint32(n), *scalars)
                cl.enqueue_copy(q, out, d_out)
        evt.wait()
        self.last_kernel_s = (evt.profile.end - evt.profile.start) * 1e-9
        return out.reshape(shape)

    def product(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Batched SH product on the device; float32 result."""
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape:
            try:
                a, b = np.broadcast_arrays(a, b)
            except ValueError as exc:
                raise ValueError(f"a {a.shape} and b {b.shape} do not broadcast") from exc
        fa, shape = _as_f32_rows(a, "a")
        fb, _ = _as_f32_rows(b, "b")
        return self._run(self._k_product, [fa, fb], shape)

    def square(self, a: np.ndarray) -> np.ndarray:
        """Batched SH square on the device; float32 result."""
        fa, shape = _as_f32_rows(a, "a")
        return self._run(self._k_square, [fa], shape)

    def sh_exp(self, f: np.ndarray, method: str = "ps2") -> np.ndarray:
        """Batched ``sh_exp`` on the device (``"exact"`` is a quadrature reference and runs in numpy)."""
        if method == "exact":
            return _exp.sh_exp(f, "exact").astype(np.float32)
        if method not in _METHOD_CODES:
            raise ValueError(f"sh_exp: unknown method {method!r}; expected one of {', '.join(_exp.METHODS)}")
        ff, shape = _as_f32_rows(f, "f")
        if not np.all(np.isfinite(ff)):
            raise ValueError("sh_exp: f holds non-finite values (in float32); log vectors must be finite")
        out = self._run(
            self._k_exp,
            [ff],
            shape,
            np.float32(_exp.THRESHOLDS[method]),
            np.int32(_exp.MAX_SQUARINGS),
            np.int32(_METHOD_CODES[method]),
        )
        if not np.all(np.isfinite(out)):
            raise ValueError("sh_exp: the result overflowed float32; the log vectors are too large")
        return out


    def terrain(self, height: np.ndarray, grid: Grid, product: str, params: TerrainParams,
                progress: Callable[[int], None] | None = None, spheres: np.ndarray | None = None) -> np.ndarray:
        """See :func:`compute.terrain.shade_terrain_opencl`."""
        with self._lock:
            return terrain.shade_terrain_opencl(self.runtime, height, grid, product, params, progress, spheres)

    def render(self, height: np.ndarray, grid: Grid, product: str, params: TerrainParams, lighting: Lighting,
               material: Material, spheres: np.ndarray | None = None,
               progress: Callable[[int], None] | None = None, **given: Any) -> np.ndarray:
        """See :func:`compute.render.render_opencl`."""
        from . import render

        with self._lock:
            return render.render_opencl(self.runtime, height, grid, product, params, lighting, material, spheres,
                                        progress, **given)

    def sun_horizon(self, height: np.ndarray, grid: Grid, azimuth_deg: float, curvature: bool = False,
                    refraction: float = 0.13) -> np.ndarray:
        """See :func:`compute.horizon.exact_opencl` (one azimuth)."""
        from . import horizon as hz

        with self._lock:
            return hz.exact_opencl(self.runtime, height, grid, azimuths=np.array([azimuth_deg]), curvature=curvature,
                                   refraction=refraction)[0]

    def cast(self, height: np.ndarray, grid: Grid, hf_log: np.ndarray, spheres: np.ndarray, output: str = "vis",
             nrm: np.ndarray | None = None) -> np.ndarray:
        """See :func:`compute.blockers.cast_opencl` (``kernels/blockers.cl``)."""
        from . import blockers

        with self._lock:
            return blockers.cast_opencl(self.runtime, height, grid, hf_log, spheres, output, nrm=nrm)

    def points(self, height: np.ndarray, grid: Grid, points: np.ndarray, normals: np.ndarray,
               spheres: np.ndarray | None = None, **kw: Any) -> tuple[np.ndarray, np.ndarray]:
        """See :func:`compute.points.shade_opencl`."""
        from . import points as pts

        with self._lock:
            return pts.shade_opencl(self.runtime, height, grid, points, normals, spheres, **kw)


def _env_flag(name: str, default: bool) -> bool:
    v = os.environ.get(name)
    if v is None or v == "":
        return default
    return v.strip().lower() not in ("0", "false", "no", "off")


def select(name: str | None = None, *, device: str | None = None, allow_fallback: bool | None = None) -> Backend:
    """Return a backend by name (``"auto"``, ``"opencl"`` or ``"numpy"``); see the module docstring."""
    choice = (name or os.environ.get(BACKEND_ENV) or "auto").strip().lower()
    if choice not in CHOICES:
        raise ValueError(f"unknown backend {name!r}; expected one of {', '.join(CHOICES)}")
    if choice == "numpy":
        return NumpyBackend()
    try:
        return OpenCLBackend(device)
    except DeviceUnavailable as exc:
        fallback = _env_flag(FALLBACK_ENV, True) if allow_fallback is None else allow_fallback
        if choice == "opencl" or not fallback:
            raise
        log.warning("OpenCL unavailable (%s); using the numpy backend", exc)
        return NumpyBackend()
