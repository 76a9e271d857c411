"""The stages of the pipelines, once per backend: one typed interface, two implementations.

:class:`Stages` is everything :mod:`compute.pipeline.routes` asks of a backend. :class:`NumpyStages` runs the
float64 numpy references on host arrays; :class:`OpenCLStages` runs the float32 kernels and keeps
horizons and visibility on the device (:class:`DeviceArray`) between stages. Each method is one row of
the stages table in ``compute/README.md``: the reference and the kernel it calls live in that stage's
module (:mod:`~compute.horizon.sweeps`, :mod:`~compute.horizon.visibility`, :mod:`~compute.blockers.spheres`,
:mod:`~compute.shading.shade`, :mod:`~compute.blockers.points`, :mod:`~compute.sh.algebra`), and the tests compare the
two there. A new product adds a stage pair here and its route in :mod:`compute.pipeline.routes`.

Host arrays in and out are ``(bands, rows, cols)``; what a stage returns as the backend's array ``A``
(an ``np.ndarray`` or a :class:`DeviceArray`) only other stages read, and :meth:`Stages.to_host`
brings it back.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Generic, Protocol, TypeVar

import numpy as np

from terrashade.compute.blockers import points, spheres as blockers
from terrashade.compute.errors import InvalidParameter
from terrashade.compute.geometry import Grid, check_height
from terrashade.compute.horizon import farfield, multires, sweeps as horizon, visibility
from terrashade.compute.pipeline.params import TerrainParams
from terrashade.compute.runtime.layouts import CastOutput, VisDomain
from terrashade.compute.sh import algebra as shalgebra
from terrashade.compute.sh.exp import exp_bands
from terrashade.compute.shading import shade as shading
from terrashade.compute.shading.lighting import Lighting
from terrashade.compute.shading.shade import Material

if TYPE_CHECKING:
    import pyopencl as cl

    from terrashade.compute.runtime.opencl import CLRuntime

A = TypeVar("A")
"""A backend's array: ``np.ndarray`` (numpy) or :class:`DeviceArray` (OpenCL)."""

Progress = Callable[[int], None]


@dataclass(frozen=True)
class DeviceArray:
    """A float32 C-order array in an OpenCL buffer."""

    buffer: cl.Buffer
    shape: tuple[int, ...]


@dataclass(frozen=True)
class FusedLog(Generic[A]):
    """The terrain's log-SH as horizons: the cast stage forms ``log ε Σ_j A_j p(σ_j)`` itself, in the
    same pass as the blockers (``blockers.cl:cast_blockers``), instead of reading it from memory."""

    slopes: A
    eps: float


class Stages(Protocol[A]):
    """The stages of the terrain and render pipelines on one backend."""

    name: str

    def heights(self, height: np.ndarray, grid: Grid) -> np.ndarray:
        """Validated heights in the precision the backend computes in (:func:`compute.geometry.check_height`)."""
        ...

    def slopes(self, h: np.ndarray, grid: Grid, params: TerrainParams, progress: Progress | None,
               receivers: horizon.Block | None = None) -> A:
        """Horizon slopes ``(D, rows, cols)`` by the params' horizon mode and march."""
        ...

    def sun_slopes(self, h: np.ndarray, grid: Grid, azimuth_deg: float, curvature: bool, refraction: float,
                   receivers: horizon.Block | None = None) -> A:
        """The exact horizon slope ``(rows, cols)`` in one compass azimuth (degrees): the sun's."""
        ...

    def lift(self, t: A, far: farfield.FarField, h: np.ndarray) -> A:
        """Horizons raised by a far field over heights ``h`` (:func:`compute.horizon.farfield.lift_reference`)."""
        ...

    def far(self, h: np.ndarray, grid: Grid, azimuths: np.ndarray, min_dist_m: float,
            region: tuple[int, int, int, int], curvature: bool, refraction: float) -> tuple[np.ndarray, np.ndarray]:
        """``(u, w)`` of a region's horizons beyond ``min_dist_m`` (:func:`compute.horizon.farfield.far_reference`)."""
        ...

    def svf(self, t: A) -> np.ndarray:
        """Sky-view factor ``(1, rows, cols)``."""
        ...

    def ao(self, t: A, nrm: np.ndarray) -> np.ndarray:
        """Cosine-weighted visible fraction ``(1, rows, cols)`` about the normals."""
        ...

    def horizon_degrees(self, t: A) -> np.ndarray:
        """Horizon elevations in degrees ``(D, rows, cols)``."""
        ...

    def visibility(self, t: A, domain: VisDomain, eps: float) -> A:
        """SH visibility ``(16, rows, cols)`` in a :class:`~compute.runtime.layouts.VisDomain`."""
        ...

    def terrain_log(self, t: A, eps: float) -> np.ndarray | FusedLog[A]:
        """The terrain's log-SH in the form :meth:`cast` reads best."""
        ...

    def cast(self, height: np.ndarray, grid: Grid, log: np.ndarray | FusedLog[A], spheres: np.ndarray,
             output: CastOutput, nrm: np.ndarray | None) -> np.ndarray:
        """Sphere blockers added to the terrain's log-SH ``log``: ``output`` on the host."""
        ...

    def upload(self, a: np.ndarray) -> A:
        """A host array as the backend's array."""
        ...

    def exp(self, logvis: np.ndarray) -> A:
        """``V = sh_exp(logvis)`` of host log vectors ``(16, rows, cols)``."""
        ...

    def shade(self, vis: A | None, nrm: np.ndarray, light: Lighting, material: Material, *, logvis: A | None,
              sun_slopes: A | None, h: np.ndarray, grid: Grid, spheres: np.ndarray | None) -> np.ndarray:
        """Radiance ``(3, rows, cols)``; ``vis=None`` takes V = sh_exp(logvis) (the log route); the sun's
        visible fraction comes from ``sun_slopes`` and the spheres' ray tests."""
        ...

    def transfer(self, vis: A, nrm: np.ndarray) -> np.ndarray:
        """Diffuse transfer ``(16, rows, cols)``."""
        ...

    def to_host(self, a: A) -> np.ndarray:
        """The backend's array as a host array."""
        ...

    def points(self, height: np.ndarray, grid: Grid, pts: np.ndarray, normals: np.ndarray,
               spheres: np.ndarray | None, **kw: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(vis (N, 16), ao (N,))`` of shading points (:mod:`compute.blockers.points`)."""
        ...

    def sh_product(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Batched SH product (:mod:`compute.sh.algebra`)."""
        ...

    def sh_square(self, a: np.ndarray) -> np.ndarray:
        """Batched SH square."""
        ...

    def sh_exp(self, f: np.ndarray, method: str) -> np.ndarray:
        """Batched SH exponentiation."""
        ...


def _host_log(log: np.ndarray | FusedLog[np.ndarray]) -> np.ndarray:
    if isinstance(log, FusedLog):
        return visibility.sh_visibility_reference(log.slopes, domain="log", eps=log.eps)
    return log


class NumpyStages:
    """The float64 numpy references."""

    name = "numpy"

    def heights(self, height: np.ndarray, grid: Grid) -> np.ndarray:
        """float32-checked heights, widened to float64."""
        return check_height(height, grid).astype(np.float64)

    def slopes(self, h: np.ndarray, grid: Grid, params: TerrainParams, progress: Progress | None,
               receivers: horizon.Block | None = None) -> np.ndarray:
        """:func:`~compute.horizon.sweeps.exact_reference` (of the ``receivers`` block) or a multires reference."""
        if params.mode == "exact":
            t = horizon.exact_reference(h, grid, params.directions, curvature=params.curvature,
                                        refraction=params.refraction, azimuths=params.azimuths_deg,
                                        receivers=receivers)
        else:
            if receivers is not None:  # (routes.py marches over the whole raster and cuts the product)
                raise InvalidParameter("a block of receivers needs exact horizons")
            march = multires.multires_lines_reference if params.march == "lines" else multires.multires_reference
            t = march(h, grid, params.directions, radius_m=params.march_radius(grid), schedule=params.schedule,
                      curvature=params.curvature, refraction=params.refraction)
        if progress is not None:
            progress(params.directions)
        return t

    def sun_slopes(self, h: np.ndarray, grid: Grid, azimuth_deg: float, curvature: bool,
                   refraction: float, receivers: horizon.Block | None = None) -> np.ndarray:
        """:func:`~compute.horizon.sweeps.exact_reference` in one azimuth."""
        return horizon.exact_reference(h, grid, azimuths=np.array([azimuth_deg]), curvature=curvature,
                                       refraction=refraction, receivers=receivers)[0]

    def lift(self, t: np.ndarray, far: farfield.FarField, h: np.ndarray) -> np.ndarray:
        """:func:`~compute.horizon.farfield.lift_reference`."""
        return farfield.lift_reference(t, far, h)

    def far(self, h: np.ndarray, grid: Grid, azimuths: np.ndarray, min_dist_m: float,
            region: tuple[int, int, int, int], curvature: bool, refraction: float) -> tuple[np.ndarray, np.ndarray]:
        """:func:`~compute.horizon.farfield.far_reference`."""
        return farfield.far_reference(h, grid, azimuths, min_dist_m=min_dist_m, region=region, curvature=curvature,
                                      refraction=refraction)

    def svf(self, t: np.ndarray) -> np.ndarray:
        """:func:`~compute.horizon.visibility.svf_reference`."""
        return visibility.svf_reference(t)[None]

    def ao(self, t: np.ndarray, nrm: np.ndarray) -> np.ndarray:
        """:func:`~compute.horizon.visibility.ao_reference`."""
        return visibility.ao_reference(t, nrm)[None]

    def horizon_degrees(self, t: np.ndarray) -> np.ndarray:
        """:func:`~compute.horizon.visibility.horizon_degrees`."""
        return visibility.horizon_degrees(t)

    def visibility(self, t: np.ndarray, domain: VisDomain, eps: float) -> np.ndarray:
        """:func:`~compute.horizon.visibility.sh_visibility_reference` (EXP: its log domain, then :func:`exp_bands`)."""
        if domain == VisDomain.PRIMAL:
            return visibility.sh_visibility_reference(t, domain="primal", eps=eps)
        logvis = visibility.sh_visibility_reference(t, domain="log", eps=eps)
        return exp_bands(logvis) if domain == VisDomain.EXP else logvis

    def terrain_log(self, t: np.ndarray, eps: float) -> np.ndarray:
        """The log-SH as a host array (computed once for every cast that reads it)."""
        return self.visibility(t, VisDomain.LOG, eps)

    def cast(self, height: np.ndarray, grid: Grid, log: np.ndarray | FusedLog[np.ndarray], spheres: np.ndarray,
             output: CastOutput, nrm: np.ndarray | None) -> np.ndarray:
        """:func:`~compute.blockers.spheres.cast_reference`."""
        return blockers.cast_reference(height, grid, _host_log(log), spheres, output.label, nrm)

    def upload(self, a: np.ndarray) -> np.ndarray:
        """The array itself."""
        return np.asarray(a)

    def exp(self, logvis: np.ndarray) -> np.ndarray:
        """:func:`~compute.sh.exp.exp_bands` in float64."""
        return exp_bands(np.asarray(logvis, dtype=np.float64))

    def shade(self, vis: np.ndarray | None, nrm: np.ndarray, light: Lighting, material: Material, *,
              logvis: np.ndarray | None, sun_slopes: np.ndarray | None, h: np.ndarray, grid: Grid,
              spheres: np.ndarray | None) -> np.ndarray:
        """:func:`~compute.shading.shade.shade_reference` with
        :func:`~compute.shading.shade.sun_visibility_reference`."""
        if vis is None:
            if logvis is None:
                raise ValueError("the log route needs the log-visibility")
            vis = self.exp(logvis)
        sun_vis = None
        sun = light.directional
        if sun is not None:
            if sun_slopes is None:
                raise ValueError("a directional sun needs the sun's horizon slopes")
            sun_vis = shading.sun_visibility_reference(np.asarray(sun_slopes, np.float64), sun,
                                                       shading.pixel_positions(h, grid), spheres)
        return shading.shade_reference(vis, nrm, light, material, logvis=logvis, sun_vis=sun_vis)

    def transfer(self, vis: np.ndarray, nrm: np.ndarray) -> np.ndarray:
        """:func:`~compute.shading.shade.transfer_reference`."""
        return shading.transfer_reference(vis, nrm)

    def to_host(self, a: np.ndarray) -> np.ndarray:
        """The array itself."""
        return a

    def points(self, height: np.ndarray, grid: Grid, pts: np.ndarray, normals: np.ndarray,
               spheres: np.ndarray | None, **kw: Any) -> tuple[np.ndarray, np.ndarray]:
        """:func:`~compute.blockers.points.shade_reference`."""
        return points.shade_reference(height, grid, pts, normals, spheres, **kw)

    def sh_product(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """:func:`~compute.sh.algebra.product_reference`."""
        return shalgebra.product_reference(a, b)

    def sh_square(self, a: np.ndarray) -> np.ndarray:
        """:func:`~compute.sh.algebra.square_reference`."""
        return shalgebra.square_reference(a)

    def sh_exp(self, f: np.ndarray, method: str) -> np.ndarray:
        """:func:`~compute.sh.algebra.exp_reference`."""
        return shalgebra.exp_reference(f, method)


class OpenCLStages:
    """The float32 kernels on one device; horizons and visibility stay in device buffers."""

    name = "opencl"

    def __init__(self, runtime: CLRuntime) -> None:
        self.runtime = runtime
        self.last_kernel_s = 0.0
        """Device time of the last SH-algebra kernel launched, in seconds (profiling events)."""

    def heights(self, height: np.ndarray, grid: Grid) -> np.ndarray:
        """float32-checked heights."""
        return check_height(height, grid)

    def slopes(self, h: np.ndarray, grid: Grid, params: TerrainParams, progress: Progress | None,
               receivers: horizon.Block | None = None) -> DeviceArray:
        """:func:`~compute.horizon.sweeps.exact_opencl_buffer` (of the ``receivers`` block) or a multires kernel."""
        d = params.directions
        _, nr, _, nc = horizon.receiver_block(receivers, h.shape)
        if params.mode == "exact":
            buf = horizon.exact_opencl_buffer(self.runtime, h, grid, d, curvature=params.curvature,
                                              refraction=params.refraction, progress=progress,
                                              azimuths=params.azimuths_deg, receivers=receivers)
        else:
            if receivers is not None:
                raise InvalidParameter("a block of receivers needs exact horizons")
            march = (multires.multires_lines_opencl_buffer if params.march == "lines"
                     else multires.multires_opencl_buffer)
            buf = march(self.runtime, h, grid, d, radius_m=params.march_radius(grid), schedule=params.schedule,
                        curvature=params.curvature, refraction=params.refraction, progress=progress)
        return DeviceArray(buf, (d, nr, nc))

    def sun_slopes(self, h: np.ndarray, grid: Grid, azimuth_deg: float, curvature: bool,
                   refraction: float, receivers: horizon.Block | None = None) -> DeviceArray:
        """:func:`~compute.horizon.sweeps.exact_opencl_buffer` in one azimuth."""
        _, nr, _, nc = horizon.receiver_block(receivers, h.shape)
        buf = horizon.exact_opencl_buffer(self.runtime, h, grid, azimuths=np.array([azimuth_deg]),
                                          curvature=curvature, refraction=refraction, receivers=receivers)
        return DeviceArray(buf, (nr, nc))

    def lift(self, t: DeviceArray, far: farfield.FarField, h: np.ndarray) -> DeviceArray:
        """:func:`~compute.horizon.farfield.lift_opencl`: in place on the device (``horizon.cl:horizon_far_lift``)."""
        farfield.lift_opencl(self.runtime, t.buffer, t.shape, far, h)
        return t

    def far(self, h: np.ndarray, grid: Grid, azimuths: np.ndarray, min_dist_m: float,
            region: tuple[int, int, int, int], curvature: bool, refraction: float) -> tuple[np.ndarray, np.ndarray]:
        """:func:`~compute.horizon.farfield.far_opencl`."""
        return farfield.far_opencl(self.runtime, h, grid, azimuths, min_dist_m=min_dist_m, region=region,
                                   curvature=curvature, refraction=refraction)

    @staticmethod
    def _dims(t: DeviceArray) -> tuple[int, int, int]:
        d, rows, cols = t.shape
        return d, rows, cols

    def svf(self, t: DeviceArray) -> np.ndarray:
        """:func:`~compute.horizon.visibility.svf_opencl`."""
        return visibility.svf_opencl(self.runtime, t.buffer, self._dims(t))

    def ao(self, t: DeviceArray, nrm: np.ndarray) -> np.ndarray:
        """:func:`~compute.horizon.visibility.ao_opencl`."""
        return visibility.ao_opencl(self.runtime, t.buffer, self._dims(t), nrm)

    def horizon_degrees(self, t: DeviceArray) -> np.ndarray:
        """The slopes copied to the host, in degrees (float32)."""
        return np.degrees(np.arctan(self.to_host(t)))

    def visibility(self, t: DeviceArray, domain: VisDomain, eps: float) -> DeviceArray:
        """:func:`~compute.horizon.visibility.sh_visibility_opencl_buffer`."""
        d, rows, cols = self._dims(t)
        buf = visibility.sh_visibility_opencl_buffer(self.runtime, t.buffer, (d, rows, cols), domain, eps)
        return DeviceArray(buf, (16, rows, cols))

    def terrain_log(self, t: DeviceArray, eps: float) -> FusedLog[DeviceArray]:
        """The horizons themselves: the cast kernel forms the log-SH in its own pass."""
        return FusedLog(t, eps)

    def cast(self, height: np.ndarray, grid: Grid, log: np.ndarray | FusedLog[DeviceArray], spheres: np.ndarray,
             output: CastOutput, nrm: np.ndarray | None) -> np.ndarray:
        """:func:`~compute.blockers.spheres.cast_opencl`, from a host log-SH or fused with the horizons."""
        if isinstance(log, FusedLog):
            return blockers.cast_opencl(self.runtime, height, grid, None, spheres, output.label,
                                        slopes=log.slopes.buffer, directions=log.slopes.shape[0], eps=log.eps,
                                        nrm=nrm)
        return blockers.cast_opencl(self.runtime, height, grid, log, spheres, output.label, nrm=nrm)

    def upload(self, a: np.ndarray) -> DeviceArray:
        """A float32 device copy."""
        import pyopencl as cl

        a32 = np.ascontiguousarray(a, dtype=np.float32)
        mf = cl.mem_flags
        return DeviceArray(cl.Buffer(self.runtime.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a32), a32.shape)

    def exp(self, logvis: np.ndarray) -> DeviceArray:
        """:func:`~compute.sh.exp.exp_bands` of the float32 log vectors on the host, uploaded (no band-major
        exp kernel: this is the given-log-SH transfer route only)."""
        lv = np.ascontiguousarray(logvis, dtype=np.float32)
        return self.upload(exp_bands(lv.astype(np.float64)).astype(np.float32))

    def shade(self, vis: DeviceArray | None, nrm: np.ndarray, light: Lighting, material: Material, *,
              logvis: DeviceArray | None, sun_slopes: DeviceArray | None, h: np.ndarray, grid: Grid,
              spheres: np.ndarray | None) -> np.ndarray:
        """:func:`~compute.shading.shade.shade_opencl` (the sun's visibility is formed in the kernel)."""
        return shading.shade_opencl(
            self.runtime, None if vis is None else vis.buffer, h.shape, nrm, light, material,
            d_logvis=None if logvis is None else logvis.buffer,
            d_sun_slopes=None if sun_slopes is None else sun_slopes.buffer, height=h, grid=grid, spheres=spheres,
        )

    def transfer(self, vis: DeviceArray, nrm: np.ndarray) -> np.ndarray:
        """:func:`~compute.shading.shade.transfer_opencl`."""
        _, rows, cols = self._dims(vis)
        return shading.transfer_opencl(self.runtime, vis.buffer, (rows, cols), nrm)

    def to_host(self, a: DeviceArray) -> np.ndarray:
        """A float32 host copy."""
        import pyopencl as cl

        out = np.empty(a.shape, np.float32)
        cl.enqueue_copy(self.runtime.queue, out, a.buffer)
        return out

    def points(self, height: np.ndarray, grid: Grid, pts: np.ndarray, normals: np.ndarray,
               spheres: np.ndarray | None, **kw: Any) -> tuple[np.ndarray, np.ndarray]:
        """:func:`~compute.blockers.points.shade_opencl`."""
        return points.shade_opencl(self.runtime, height, grid, pts, normals, spheres, **kw)

    def _timed(self, timings: list[float], out: np.ndarray) -> np.ndarray:
        if timings:
            self.last_kernel_s = timings[-1]
        return out

    def sh_product(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """:func:`~compute.sh.algebra.product_opencl`."""
        t: list[float] = []
        return self._timed(t, shalgebra.product_opencl(self.runtime, a, b, timings=t))

    def sh_square(self, a: np.ndarray) -> np.ndarray:
        """:func:`~compute.sh.algebra.square_opencl`."""
        t: list[float] = []
        return self._timed(t, shalgebra.square_opencl(self.runtime, a, timings=t))

    def sh_exp(self, f: np.ndarray, method: str) -> np.ndarray:
        """:func:`~compute.sh.algebra.exp_opencl`."""
        t: list[float] = []
        return self._timed(t, shalgebra.exp_opencl(self.runtime, f, method, timings=t))
