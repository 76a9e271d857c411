"""Windows of a large raster (``terrashade shade``): plan them within a memory budget, shade each
with its halo in this process or on Dask, and stitch the cores.

The memory model of a shade lives here (:func:`bytes_per_pixel`): the same windows on every
engine, so results do not depend on where they ran.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from terrashade.compute.errors import InvalidParameter
from terrashade.compute.geometry import Grid
from terrashade.compute.horizon.farfield import FarField
from terrashade.compute.pipeline.terrain import TerrainParams
from terrashade.compute.runtime.backend import Backend
from terrashade.compute.shading.lighting import Lighting
from terrashade.compute.shading.shade import Material
from terrashade.service import facts
from terrashade.service.jobs.lighting import read_albedo_window
from terrashade.service.jobs.raster_far import NEAR_HALO_PX, RasterLevels, level_count, window_far
from terrashade.tiles.raster import DemReader
from terrashade.tiles.scene import spheres_local


@dataclass(frozen=True)
class Window:
    """A processing window: core rows/cols written out, and the halo-padded rows/cols read."""

    core: tuple[int, int, int, int]
    padded: tuple[int, int, int, int]


def plan_windows(shape: tuple[int, int], bytes_per_pixel: int, budget: int, halo: int, align: int = 1) -> list[Window]:
    """Cover the raster with square windows whose padded size fits ``budget`` bytes.

    Padded windows start on multiples of ``align`` pixels, so that a height pyramid built on a
    window has the same texels as the whole raster's (multires marching is then seamless).
    """
    rows, cols = shape
    if rows * cols * bytes_per_pixel <= budget:
        return [Window((0, rows, 0, cols), (0, rows, 0, cols))]
    side = int(math.sqrt(budget / bytes_per_pixel)) - 2 * halo - align
    if side < 64:
        raise InvalidParameter(f"the memory budget ({budget / (1 << 20):.1f} MiB, $TERRASHADE_MEMORY_MB) is too small "
                               f"for a window with a halo of {halo} px: raise $TERRASHADE_MEMORY_MB, or use fewer "
                               "<directions>")
    out = []
    for r0 in range(0, rows, side):
        for c0 in range(0, cols, side):
            r1, c1 = min(rows, r0 + side), min(cols, c0 + side)
            pr0 = max(0, (r0 - halo) // align * align)
            pc0 = max(0, (c0 - halo) // align * align)
            out.append(Window((r0, r1, c0, c1), (pr0, min(rows, r1 + halo), pc0, min(cols, c1 + halo))))
    return out


def multires_alignment(radius_px: float) -> int:
    """Pixels per texel of the coarsest pyramid level the march reads, times 4 (tap reach)."""
    from terrashade.compute.horizon.multires import PIXEL_SCHEDULE as sched

    level = float(sched.levels(sched.taus(max(radius_px, 1.0)), 64).max())
    return 1 << (int(math.ceil(level)) + 2)


@dataclass(frozen=True)
class ShadeContext:
    """Everything a window of ``terrashade shade`` needs, picklable for Dask workers."""

    dem: str
    pixel_size: float | None
    band: int
    product: str
    params: TerrainParams
    render: bool
    lighting: Lighting | None
    material: Material | None
    albedo_path: str | None
    scene: np.ndarray | None
    line_spacing: tuple[float, float]
    bands: int
    backend: str | None
    device: str | None
    levels: RasterLevels | None = None
    """Coarser copies of the raster for the windows' far field (exact horizons past their halo)."""
    far_range_px: float = 0.0
    """How far the far field reaches, in pixels of ``spacing_m``."""
    near_px: int = 0
    """The windows' full-resolution halo, where the far field starts (pixels)."""
    spacing_m: float = 0.0
    """The raster's finest spacing (the unit of the far field's distances)."""


_READERS: dict[tuple, Any] = {}


def _reader(ctx: ShadeContext) -> Any:
    """This process's open DEM (opened once per worker)."""
    key = (ctx.dem, ctx.pixel_size, ctx.band)
    if key not in _READERS:
        _READERS[key] = DemReader(ctx.dem, pixel_size=ctx.pixel_size, band=ctx.band)
    return _READERS[key]


def shade_window_task(ctx: ShadeContext, w: Window, reader: Any = None, backend: Backend | None = None,
                      progress: Callable[[int], Any] | None = None) -> np.ndarray | None:
    """The core of one window (``None`` when its padded window holds no data)."""
    reader = reader or _reader(ctx)
    if backend is None:
        from terrashade.service.jobs.batch import backend_here  # (Dask only when a window runs on it)

        backend = backend_here(ctx)
    pr0, pr1, pc0, pc1 = w.padded
    h = reader.read((pr0, pr1), (pc0, pc1))
    r0, r1, c0, c1 = w.core
    if not np.isfinite(h).any():
        if progress is not None:
            progress(ctx.params.directions)
        return None
    grid = Grid.from_spacing(reader.dx[pr0:pr1], reader.dy[pr0:pr1], origin=(pr0, pc0),
                             line_spacing=ctx.line_spacing)
    spheres = None if ctx.scene is None else spheres_local(ctx.scene, grid, (pr0, pc0), h.shape)
    far = _far(ctx, w, backend, ctx.params.azimuths_deg)
    core = (r0 - pr0, r1 - r0, c0 - pc0, c1 - c0)
    rec = core if spheres is None else None  # only the core is shaded; the padding is terrain its rays cross
    if ctx.render:
        assert ctx.lighting is not None and ctx.material is not None
        mat = ctx.material
        if ctx.albedo_path is not None:
            mat = mat.with_albedo(read_albedo_window(Path(ctx.albedo_path), reader.shape, (pr0, pr1), (pc0, pc1)))
        sun = ctx.lighting.resolved().directional
        sun_far = None if sun is None else _far(ctx, w, backend, np.array([sun.azimuth_deg]))
        res = backend.render(h, grid, ctx.product, ctx.params, ctx.lighting, mat, spheres, progress, far=far,
                             sun_far=sun_far, receivers=rec)
    else:
        res = backend.terrain(h, grid, ctx.product, ctx.params, progress, spheres, far=far, receivers=rec)
    if rec is None:
        res = res[:, r0 - pr0 : r1 - pr0, c0 - pc0 : c1 - pc0]
    return np.ascontiguousarray(res, dtype=np.float32)


def _far(ctx: ShadeContext, w: Window, backend: Backend, azimuths_deg: np.ndarray | None) -> FarField | None:
    """The window's far field from the raster's coarser levels (None: the window holds the whole range)."""
    if ctx.levels is None:
        return None
    from terrashade.compute.geometry import compass_azimuths

    az = compass_azimuths(ctx.params.directions) if azimuths_deg is None else np.radians(np.asarray(azimuths_deg))
    return window_far(ctx.levels, backend, w.core, w.padded, ctx.spacing_m, ctx.far_range_px, az,
                      ctx.params.curvature, ctx.params.refraction, ctx.near_px)


class ShadeEngine:
    """Windows of ``terrashade shade`` on Dask (:meth:`service.batch.Engine.stream`)."""

    def __init__(self, scheduler: str, workers: int | None) -> None:
        from terrashade.service.jobs.batch import Engine  # (Dask is imported only for a shade on it)

        self._engine = Engine(scheduler, workers).__enter__()

    def map_windows(self, ctx: ShadeContext, windows: list[Window],
                    bar: Any) -> Iterator[tuple[Window, np.ndarray | None]]:
        """``(window, core)`` as they complete, one worker's worth in flight."""
        from terrashade.service.jobs.batch import OpenCLPlugin

        for w, res in self._engine.stream(shade_window_task, ctx, windows, lambda w: f"window-{w.core[0]}-{w.core[2]}",
                                          OpenCLPlugin(ctx.backend, ctx.device), self._engine.n_workers()):
            if bar is not None:
                bar.update(ctx.params.directions)
            yield w, res

    def close(self) -> None:
        """Stop the local cluster (if ours)."""
        self._engine.__exit__(None, None, None)


def gdal_cache_mb() -> float:
    """GDAL's block cache in MiB as ``$GDAL_CACHEMAX`` sets it (MB below 100 000, else bytes; a share of RAM
    as ``N%``), :data:`facts.GDAL_CACHE_MB` unset or unreadable."""
    v = os.environ.get("GDAL_CACHEMAX", "").strip()
    try:
        if v.endswith("%"):
            return float(v[:-1]) / 100.0 * os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / (1 << 20)
        n = float(v)
        return n if n < 100_000 else n / (1 << 20)
    except (ValueError, OSError):
        return float(facts.GDAL_CACHE_MB)


def bytes_per_pixel(directions: int, bands: int, render: bool) -> int:
    """Peak bytes per pixel of one window: horizon slopes per direction, output bands, heights,
    normals, the exact sweep's scratch (its lines hold up to two points per pixel, 24 bytes each:
    the visited points and the hull, with their steps) and its two far-field slopes, plus the shading
    buffers of the render products."""
    return 4 * (directions + bands + 6) + 2 * 24 + 8 + (4 * 40 if render else 0)


@dataclass(frozen=True)
class WindowPlan:
    """Windows of a raster and the halo they carry; ``far_levels`` coarser copies of the raster give the
    exact horizons' range past the halo, to ``far_range_px`` pixels."""

    windows: list[Window]
    radius_m: float
    halo_px: int
    far_levels: int = 0
    far_range_px: float = 0.0


def plan_shade(shape: tuple[int, int], spacing_m: float, params: TerrainParams, backend_name: str, bands: int,
               render: bool, memory_mb: float = facts.MEMORY_MB) -> WindowPlan:
    """The windows of a shade within ``memory_mb`` (per process or worker: its whole peak, so what the
    process holds before its first window and GDAL's block cache come off first). Exact horizons: the whole
    raster when it fits, else windows with a :data:`~service.jobs.raster_far.NEAR_HALO_PX` halo and the
    rest of the range (unlimited, or ``params.radius_m``) from the raster's coarser levels, whose memory
    counts against the budget. Multires: the halo of the march's radius (:data:`facts.WINDOW_RADIUS_M`
    when none is given)."""
    own = facts.RENDER_BASELINE_MB if render else facts.PROCESS_BASELINE_MB
    budget = int((memory_mb - own - gdal_cache_mb()) * (1 << 20))
    if budget <= 0:
        raise InvalidParameter(f"the memory budget ({memory_mb:g} MiB, $TERRASHADE_MEMORY_MB) leaves nothing for "
                               f"windows once a shading process's own {own:g} MiB and GDAL's "
                               f"block cache ({gdal_cache_mb():g} MiB, $GDAL_CACHEMAX) are counted: raise "
                               "$TERRASHADE_MEMORY_MB")
    bpp = bytes_per_pixel(params.directions, bands, render)
    if params.mode == "exact":
        range_px = math.inf if params.radius_m is None else params.radius_m / spacing_m
        whole = plan_windows(shape, bpp, budget, 0)
        if len(whole) == 1:
            return WindowPlan(whole, math.inf if params.radius_m is None else params.radius_m, 0)
        if range_px <= NEAR_HALO_PX:  # the whole range in the halo: no coarser levels
            halo = int(math.ceil(range_px))
            return WindowPlan(plan_windows(shape, bpp, budget, halo), range_px * spacing_m, halo)
        levels_bytes = int(shape[0] * shape[1] * 4 * 0.34)  # the levels: 1/4 + 1/16 + ... of the heights
        if budget - levels_bytes < 256 * 256 * bpp:  # refused before any read, with the options that act
            raise InvalidParameter(
                f"the memory budget ({budget / (1 << 20):.1f} MiB, $TERRASHADE_MEMORY_MB) cannot hold the far "
                f"field's coarser copies of a {shape[1]} x {shape[0]} raster ({levels_bytes / (1 << 20):.0f} MiB) "
                f"and a window: raise $TERRASHADE_MEMORY_MB, or limit the range with <radius_m>")
        bpp += 8 * params.directions  # the core's far field from the levels: (u, w) per direction
        side = math.sqrt((budget - levels_bytes) / bpp)
        # the near halo: NEAR_HALO_PX, less where the budget leaves small windows (a core of at least a
        # third of the window); a far pixel spans at most 2/halo of its distance
        halo = int(math.ceil(min(NEAR_HALO_PX, range_px, max(16, (side - 64) // 3))))
        n_lev = level_count(shape, range_px, halo)
        wins = plan_windows(shape, bpp, budget - levels_bytes, halo)
        return WindowPlan(wins, min(range_px, math.hypot(*shape)) * spacing_m, halo, n_lev,
                          min(range_px, math.hypot(*shape)))
    radius = params.radius_m if params.radius_m is not None else facts.WINDOW_RADIUS_M
    halo, align = int(math.ceil(radius / spacing_m)), 1
    if params.mode == "multires" and params.march == "pixels":
        align = multires_alignment(radius / spacing_m)  # texels of the 2-D pyramid match the whole raster's
        halo += align  # bilinear taps of the coarsest texel reach past the sample
    windows = plan_windows(shape, bpp, budget, halo, align)
    return WindowPlan(windows, radius, halo)


def shade_engine(scheduler: str | None, workers: int | None) -> ShadeEngine | None:
    """The Dask engine of a shade (None: this process): ``--scheduler``, ``--workers`` (implies
    local) or ``$DASK_SCHEDULER_ADDRESS``."""
    sched = scheduler or ("local" if workers else None) or os.environ.get("DASK_SCHEDULER_ADDRESS")
    if sched in (None, "sync"):
        return None
    return ShadeEngine(sched, workers)


def write_all(results: Iterator[tuple[Window, np.ndarray | None]], writer: Any, bands: int) -> bool:
    """Write each window's core as it comes (no-data windows as NaN): whether any held data."""
    seen = False
    for w, res in results:
        r0, r1, c0, c1 = w.core
        if res is None:
            res = np.full((bands, r1 - r0, c1 - c0), np.nan, np.float32)
        else:
            seen = True
        writer.write(res, r0, c0)
    return seen
