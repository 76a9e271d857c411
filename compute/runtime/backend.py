"""Backends: the same operations on OpenCL (float32 kernels) or numpy (float64 references).

A backend is the pipeline (:mod:`compute.pipeline.routes`) over one backend's stages (:mod:`compute.runtime.stages`):
:class:`NumpyBackend` over :class:`~compute.runtime.stages.NumpyStages`, :class:`OpenCLBackend` over
:class:`~compute.runtime.stages.OpenCLStages` on one device, one call at a time (a kernel's arguments are
shared state). ``select("auto" | "opencl" | "numpy")`` returns a :class:`Backend`. ``"auto"`` takes OpenCL when
a device exists and falls back to numpy only when fallback is allowed (the default, or the
environment variable ``TERRASHADE_ALLOW_NUMPY_FALLBACK=0`` to forbid it); ``"opencl"`` never
falls back. The environment variable ``TERRASHADE_BACKEND`` gives the default choice.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Generic, Protocol

import numpy as np

from terrashade.compute.errors import DeviceUnavailable, InvalidParameter
from terrashade.compute.geometry import Grid
from terrashade.compute.horizon.farfield import FarField
from terrashade.compute.horizon.sweeps import Block, receiver_block
from terrashade.compute.pipeline import routes as pipeline
from terrashade.compute.pipeline.params import TerrainParams
from terrashade.compute.runtime.layouts import CastOutput
from terrashade.compute.runtime.stages import A, DeviceArray, NumpyStages, OpenCLStages, Stages
from terrashade.compute.shading.lighting import Lighting
from terrashade.compute.shading.shade import Material

if TYPE_CHECKING:
    from terrashade.compute.render.frame import FrameRenderer

BACKEND_ENV = "TERRASHADE_BACKEND"
FALLBACK_ENV = "TERRASHADE_ALLOW_NUMPY_FALLBACK"
CHOICES = ("auto", "opencl", "numpy")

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
        """Batched SH exponentiation (see :func:`compute.sh.exp.sh_exp`)."""
        ...

    def terrain(self, height: np.ndarray, grid: Grid, product: str, params: TerrainParams,
                progress: Callable[[int], None] | None = None, spheres: np.ndarray | None = None, *,
                far: FarField | None = None, receivers: Block | None = None) -> np.ndarray:
        """A terrain product ``(bands, rows, cols)``, optionally with sphere blockers
        (see :mod:`compute.pipeline.terrain`), a far field and a block of receivers
        (:func:`compute.pipeline.routes.terrain_products`)."""
        ...

    def render(self, height: np.ndarray, grid: Grid, product: str, params: TerrainParams, lighting: Lighting,
               material: Material, spheres: np.ndarray | None = None,
               progress: Callable[[int], None] | None = None, **given: Any) -> np.ndarray:
        """Shaded radiance ``(3, rows, cols)`` or diffuse transfer ``(16, rows, cols)``
        (see :mod:`compute.pipeline.radiance`;
        ``given``: ``logvis``, ``sun_slopes``, ``nrm`` computed elsewhere, ``far``, ``sun_far``, ``receivers``)."""
        ...

    def sun_horizon(self, height: np.ndarray, grid: Grid, azimuth_deg: float, curvature: bool = False,
                    refraction: float = 0.13, far: FarField | None = None,
                    receivers: Block | None = None) -> np.ndarray:
        """Exact horizon slopes ``(rows, cols)`` in one compass azimuth (degrees), raised by ``far`` (of the
        ``receivers`` block only when given)."""
        ...

    def far_field(self, height: np.ndarray, grid: Grid, azimuths: np.ndarray, min_dist_m: float,
                  region: tuple[int, int, int, int], curvature: bool = True,
                  refraction: float = 0.13) -> tuple[np.ndarray, np.ndarray]:
        """``(u, w)`` of a region's horizons beyond ``min_dist_m`` (see :mod:`compute.horizon.farfield`)."""
        ...

    def cast(self, height: np.ndarray, grid: Grid, hf_log: np.ndarray, spheres: np.ndarray, output: str = "vis",
             nrm: np.ndarray | None = None) -> np.ndarray:
        """Sphere blockers added to a given terrain log-SH (see :func:`compute.blockers.spheres.cast_reference`)."""
        ...

    def points(self, height: np.ndarray, grid: Grid, points: np.ndarray, normals: np.ndarray,
               spheres: np.ndarray | None = None, **kw: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(vis (N, 16), ao (N,))`` of shading points above a height field (see :mod:`compute.blockers.points`)."""
        ...

    def renderer(self, height: np.ndarray, grid: Grid, lighting: Lighting, material: Material,
                 params: TerrainParams | None = None, **kw: Any) -> FrameRenderer:
        """A frame renderer on this backend's device (its calls serialised with the backend's)."""
        ...


class StagedBackend(Generic[A]):
    """The :class:`Backend` operations as the pipeline over one backend's stages, under a lock."""

    name: str
    device: str

    def __init__(self, stages: Stages[A], lock: contextlib.AbstractContextManager[Any]) -> None:
        self.stages = stages
        self._lock = lock

    def product(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Batched SH product (see :mod:`compute.sh.algebra`)."""
        with self._lock:
            return self.stages.sh_product(a, b)

    def square(self, a: np.ndarray) -> np.ndarray:
        """Batched SH square."""
        with self._lock:
            return self.stages.sh_square(a)

    def sh_exp(self, f: np.ndarray, method: str = "ps2") -> np.ndarray:
        """Batched SH exponentiation (see :func:`compute.sh.exp.sh_exp`)."""
        with self._lock:
            return self.stages.sh_exp(f, method)

    def terrain(self, height: np.ndarray, grid: Grid, product: str, params: TerrainParams,
                progress: Callable[[int], None] | None = None, spheres: np.ndarray | None = None, *,
                far: FarField | None = None, receivers: Block | None = None) -> np.ndarray:
        """See :func:`compute.pipeline.routes.terrain_products`."""
        with self._lock:
            return pipeline.terrain_products(self.stages, height, grid, product, params, progress, spheres, far=far,
                                             receivers=receivers)

    def render(self, height: np.ndarray, grid: Grid, product: str, params: TerrainParams, lighting: Lighting,
               material: Material, spheres: np.ndarray | None = None,
               progress: Callable[[int], None] | None = None, **given: Any) -> np.ndarray:
        """See :func:`compute.pipeline.routes.render` (``given``: ``logvis``, ``sun_slopes``, ``nrm``)."""
        with self._lock:
            return pipeline.render(self.stages, height, grid, product, params, lighting, material, spheres,
                                   progress, **given)

    def sun_horizon(self, height: np.ndarray, grid: Grid, azimuth_deg: float, curvature: bool = False,
                    refraction: float = 0.13, far: FarField | None = None,
                    receivers: Block | None = None) -> np.ndarray:
        """Exact horizon slopes ``(rows, cols)`` in one compass azimuth (degrees), raised by ``far`` (of the
        ``receivers`` block only when given)."""
        with self._lock:
            st = self.stages
            h = st.heights(height, grid)
            t = st.sun_slopes(h, grid, azimuth_deg, curvature, refraction, receivers)
            if far is None:
                return st.to_host(t)
            if receivers is not None:
                r0, nr, c0, nc = receiver_block(receivers, h.shape)
                far, h = far.within(r0, c0), np.ascontiguousarray(h[r0:r0 + nr, c0:c0 + nc])
            return st.to_host(st.lift(t, far, h))

    def far_field(self, height: np.ndarray, grid: Grid, azimuths: np.ndarray, min_dist_m: float,
                  region: tuple[int, int, int, int], curvature: bool = True,
                  refraction: float = 0.13) -> tuple[np.ndarray, np.ndarray]:
        """See :func:`compute.horizon.farfield.far_reference` (``horizon.cl:horizon_far`` on OpenCL)."""
        with self._lock:
            return self.stages.far(height, grid, azimuths, min_dist_m, region, curvature, refraction)

    def cast(self, height: np.ndarray, grid: Grid, hf_log: np.ndarray, spheres: np.ndarray, output: str = "vis",
             nrm: np.ndarray | None = None) -> np.ndarray:
        """See :func:`compute.blockers.spheres.cast_reference` (``kernels/blockers.cl`` on OpenCL)."""
        out = CastOutput.parse(output, "output")
        with self._lock:
            return self.stages.cast(height, grid, hf_log, spheres, out, nrm)

    def points(self, height: np.ndarray, grid: Grid, points: np.ndarray, normals: np.ndarray,
               spheres: np.ndarray | None = None, **kw: Any) -> tuple[np.ndarray, np.ndarray]:
        """See :func:`compute.blockers.points.shade_reference` (``kernels/points.cl`` on OpenCL)."""
        with self._lock:
            return self.stages.points(height, grid, points, normals, spheres, **kw)

    def renderer(self, height: np.ndarray, grid: Grid, lighting: Lighting, material: Material,
                 params: TerrainParams | None = None, **kw: Any) -> FrameRenderer:
        """A :class:`compute.render.frame.FrameRenderer` on this backend's device whose every call holds the
        backend's lock: frames and tiles share one device and one queue, never at once."""
        from terrashade.compute.render.frame import FrameRenderer

        return FrameRenderer(height, grid, lighting, material, params, getattr(self, "runtime", None),
                             lock=self._lock, **kw)


class NumpyBackend(StagedBackend[np.ndarray]):
    """The float64 numpy references; always available (calls run concurrently: no lock)."""

    name = "numpy"
    device = "numpy (float64 reference)"

    def __init__(self) -> None:
        super().__init__(NumpyStages(), contextlib.nullcontext())


class OpenCLBackend(StagedBackend[DeviceArray]):
    """Every stage's float32 kernel (``compute/kernels/*.cl``) on one OpenCL device."""

    name = "opencl"
    stages: OpenCLStages

    def __init__(self, device: str | None = None) -> None:
        from terrashade.compute.runtime.opencl import get_runtime

        self.runtime = get_runtime(device)
        self.device = self.runtime.label
        self.runtime.probe()  # a broken device or compiler fails at selection; programs build on first use
        # reentrant: a renderer's public calls hold it and call one another
        super().__init__(OpenCLStages(self.runtime), threading.RLock())

    @property
    def last_kernel_s(self) -> float:
        """Device time of the last SH-algebra kernel launched, in seconds (profiling events)."""
        return self.stages.last_kernel_s


def flag(text: str) -> bool:
    """A yes/no setting as written: 0, false, no or off are off; any other word is on."""
    return text.strip().lower() not in ("0", "false", "no", "off")


def _env_flag(name: str, default: bool) -> bool:
    v = os.environ.get(name)
    if v is None or v == "":
        return default
    return flag(v)


def select(name: str | None = None, *, device: str | None = None, allow_fallback: bool | None = None) -> Backend:
    """Return a backend by name (``"auto"``, ``"opencl"`` or ``"numpy"``); see the module docstring."""
    choice = (name or os.environ.get(BACKEND_ENV) or "auto").strip().lower()
    if choice not in CHOICES:
        raise InvalidParameter(f"unknown backend {name!r}; expected one of {', '.join(CHOICES)}")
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


def devices() -> list[dict[str, Any]]:
    """The OpenCL devices a backend can run on (``terrashade devices``): per device its ``key`` (for
    ``--device``), ``label``, OpenCL ``version``, compute ``units``, ``memory_mib`` and whether it is the
    ``default``; empty when there is none. The edges ask here rather than the runtime."""
    from terrashade.compute.runtime import opencl as cl_runtime

    found = cl_runtime.list_devices()
    if not found:
        return []
    default = cl_runtime.choose_device()
    return [{"key": key, "label": label, "version": dev.version.split()[1], "units": dev.max_compute_units,
             "memory_mib": dev.global_mem_size >> 20, "default": dev == default} for key, label, dev in found]


DEVICE_ENV = "TERRASHADE_OPENCL_DEVICE"
"""The environment variable naming the default device (:data:`compute.runtime.opencl.DEVICE_ENV`, the same)."""

