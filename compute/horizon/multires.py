"""SN08's multi-resolution horizon marches (technique §4.2): along the sweep lines over 1-D pyramids
(``multires_lines_*``, the default march) or per pixel over the 2-D pyramid (``multires_*``, the talk's GPU
setting), each a float64 numpy reference and its float32 kernel in ``kernels/horizon.cl``; the lines and
the result convention are :mod:`compute.horizon.sweeps`' (slopes ``t = tan σ``, ``(D, rows, cols)``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from terrashade.compute.errors import InvalidParameter
from terrashade.compute.geometry import (
    REFRACTION_COEFFICIENT,
    Grid,
    base_spacing,
    check_directions,
    check_height,
    compass_azimuths,
    curvature_inv2r,
    inside_raster,
)
from terrashade.compute.horizon.pyramid import (
    KINDS as PYRAMID_KINDS,
    build_opencl,
    build_reference,
    layout_table,
    n_levels,
    trilinear,
)
from terrashade.compute.horizon.sweeps import (
    Progress,
    gather_lines,
    line_points,
    line_step_m,
    sweep_lines,
    upload_raster,
)
from terrashade.compute.runtime import layouts

if TYPE_CHECKING:
    import pyopencl as cl

    from terrashade.compute.runtime.opencl import CLRuntime

__all__ = [
    "LINE_SCHEDULE",
    "MARCHES",
    "PIXEL_SCHEDULE",
    "MarchSchedule",
    "line_pyramid_reference",
    "multires_lines_opencl_buffer",
    "multires_lines_reference",
    "multires_opencl_buffer",
    "multires_reference",
]


@dataclass(frozen=True)
class MarchSchedule:
    """Sample schedule of technique §4.2: ``τ_k = 2^{k/n}`` texels, read at level ``log₂ τ_k − δ``.

    The defaults (2 per octave, δ = 2, max pyramid) are the study's recommendation and, on the
    real DEMs, the best for the line march (:data:`LINE_SCHEDULE`); the 2-D pixel march is
    unbiased only with δ = 3 (:data:`PIXEL_SCHEDULE`). Measurements in compute/README.md.
    """

    samples_per_octave: int = 2
    level_offset: float = 2.0
    pyramid: str = "max"
    blend_weight: float = 0.5

    def __post_init__(self) -> None:
        if not 1 <= self.samples_per_octave <= 16:
            raise InvalidParameter(f"samples per octave must be in 1..16, got {self.samples_per_octave}")
        if not 0.0 <= self.level_offset <= 8.0:
            raise InvalidParameter(f"level offset must be in [0, 8], got {self.level_offset}")
        if self.pyramid not in PYRAMID_KINDS:
            raise InvalidParameter(f"pyramid kind must be one of max, mean, blend, got {self.pyramid!r}")
        if not 0.0 <= self.blend_weight <= 1.0:
            raise InvalidParameter(f"blend weight must be in [0, 1], got {self.blend_weight}")

    def taus(self, radius_px: float) -> np.ndarray:
        """Sample distances in level-0 texels, 1 .. radius_px."""
        if not radius_px >= 1.0:
            raise InvalidParameter(f"the march radius must cover at least one pixel, got {radius_px:.3g} px")
        k = np.arange(int(math.floor(self.samples_per_octave * math.log2(radius_px) + 1e-9)) + 1)
        return np.exp2(k / self.samples_per_octave)

    def levels(self, taus: np.ndarray, n_levels: int) -> np.ndarray:
        """Fractional pyramid level of each sample."""
        return np.clip(np.log2(taus) - self.level_offset, 0.0, n_levels - 1)


LINE_SCHEDULE = MarchSchedule(2, 2.0, "max")
"""Default for :func:`multires_lines_reference` (sierra 0.29° / +0.08°, bigtujunga 0.42° / −0.01°)."""
PIXEL_SCHEDULE = MarchSchedule(2, 3.0, "max")
"""Default for :func:`multires_reference` (sierra 0.42° / +0.09°, bigtujunga 0.56° / −0.02°)."""
MARCHES = ("lines", "pixels")


def multires_reference(
    height: np.ndarray,
    grid: Grid,
    directions: int = 16,
    *,
    radius_m: float,
    schedule: MarchSchedule | None = None,
    curvature: bool = False,
    refraction: float = REFRACTION_COEFFICIENT,
) -> np.ndarray:
    """SN08 multi-resolution horizon slopes out to ``radius_m``, numpy float64 ``(D, rows, cols)``.

    Each sample k reads the pyramid at distance ``τ_k`` (trilinear between levels, NaN-aware
    bilinear within one); the slope is ``(f_ℓ(x + τ d) − f_0(x) − τ²/(2R)) / τ`` and the horizon
    its maximum over k (negative values kept; 0 when no sample lies inside the raster).
    """
    check_directions(directions)
    sched = schedule or PIXEL_SCHEDULE
    h = check_height(height, grid).astype(np.float64)
    rows, cols = h.shape
    s0 = base_spacing(grid)
    taus = sched.taus(radius_m / s0)
    pyr = build_reference(h, sched.pyramid, sched.blend_weight)
    levs = sched.levels(taus, len(pyr))
    inv2r = curvature_inv2r(curvature, refraction)
    rr, cc = np.meshgrid(np.arange(rows, dtype=np.float64), np.arange(cols, dtype=np.float64), indexing="ij")
    dx_row = grid.dx[:, None]
    dy = abs(grid.mean_dy)
    out = np.empty((directions, rows, cols))
    for j, az in enumerate(compass_azimuths(directions)):
        de, dn = math.sin(az), math.cos(az)
        best = np.full((rows, cols), -np.inf)
        for tau, lev in zip(taus, levs, strict=True):
            dist = tau * s0
            col = cc + de * dist / dx_row
            row = rr - dn * dist / dy
            inside = inside_raster(col, row, (rows, cols))
            val = trilinear(pyr, col, row, float(lev))
            slope = (val - h - dist * dist * inv2r) / dist
            ok = inside & np.isfinite(slope)
            best = np.where(ok, np.maximum(best, slope), best)
        best[np.isinf(best)] = 0.0
        best[~np.isfinite(h)] = np.nan
        out[j] = best
    return out


def multires_opencl_buffer(
    runtime: CLRuntime,
    height: np.ndarray,
    grid: Grid,
    directions: int = 16,
    *,
    radius_m: float,
    schedule: MarchSchedule | None = None,
    curvature: bool = False,
    refraction: float = REFRACTION_COEFFICIENT,
    progress: Progress | None = None,
) -> cl.Buffer:
    """:func:`multires_reference` on the device (``kernels/horizon.cl:horizon_multires``).

    Returns the device buffer of slopes ``(directions, rows, cols)`` float32.
    """
    import pyopencl as cl

    check_directions(directions)
    sched = schedule or PIXEL_SCHEDULE
    h = check_height(height, grid)
    rows, cols = h.shape
    rt = runtime
    ctx, q = rt.context, rt.queue
    mf = cl.mem_flags
    s0 = base_spacing(grid)
    taus = sched.taus(radius_m / s0)
    nl = n_levels(h.shape)
    levs = sched.levels(taus, nl)
    d_h = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=h)
    d_pyr, lay = build_opencl(rt, d_h, h.shape, nl, sched.pyramid, sched.blend_weight)
    samples = layouts.pack(layouts.MARCH_SAMPLE, dist=taus * s0, level=levs)
    bufs = [cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=a) for a in
            (layout_table(lay), samples, grid.dx.astype(np.float32))]
    d_out = cl.Buffer(ctx, mf.READ_WRITE, directions * rows * cols * 4)
    dense = bool(np.all(np.isfinite(h)))
    kern = rt.kernel("horizon", "horizon_multires", {"HAS_NODATA": 0 if dense else 1})
    local = (16, 4) if rt.is_cpu else None  # measured best on PoCL
    gsize = (((cols + 15) // 16) * 16, ((rows + 3) // 4) * 4)
    for j, az in enumerate(compass_azimuths(directions)):
        evt = kern(q, gsize, local, d_pyr, *bufs, d_out, np.int32(j), np.int32(rows), np.int32(cols), np.int32(nl),
                   np.int32(len(taus)), np.float32(math.sin(az)), np.float32(math.cos(az)),
                   np.float32(abs(grid.mean_dy)), np.float32(curvature_inv2r(curvature, refraction)))
        if progress is not None:
            evt.wait()
            progress(1)
    return d_out


def line_pyramid_reference(hl: np.ndarray, levels: int) -> list[np.ndarray]:
    """1-D max pyramids of line profiles ``(n_lines, Lm)``: level ℓ+1 = NaN-aware max of pairs."""
    out = [hl]
    for _ in range(levels - 1):
        a = out[-1]
        n = a.shape[1]
        pad = np.full((a.shape[0], n + n % 2), np.nan)
        pad[:, :n] = a
        with np.errstate(invalid="ignore"):
            pair = np.stack([pad[:, 0::2], pad[:, 1::2]])
            m = np.where(np.isnan(pair[0]), pair[1], np.where(np.isnan(pair[1]), pair[0], np.maximum(pair[0], pair[1])))
        out.append(m)
    return out


def _line_sample(level: np.ndarray, q: np.ndarray) -> np.ndarray:
    """NaN-aware linear sample of 1-D profiles ``level (n_lines, n)`` at texel coordinates ``q``."""
    n = level.shape[1]
    i0 = np.floor(q).astype(np.int64)
    f = q - i0
    rows = np.arange(level.shape[0])[:, None]
    a = np.where((i0 >= 0) & (i0 < n), level[rows, np.clip(i0, 0, n - 1)], np.nan)
    b = np.where((i0 + 1 >= 0) & (i0 + 1 < n), level[rows, np.clip(i0 + 1, 0, n - 1)], np.nan)
    wa = np.where(np.isfinite(a), 1 - f, 0.0)
    wb = np.where(np.isfinite(b), f, 0.0)
    w = wa + wb
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(w > 0, (wa * np.nan_to_num(a) + wb * np.nan_to_num(b)) / w, np.nan)


def multires_lines_reference(
    height: np.ndarray,
    grid: Grid,
    directions: int = 16,
    *,
    radius_m: float,
    schedule: MarchSchedule | None = None,
    curvature: bool = False,
    refraction: float = REFRACTION_COEFFICIENT,
) -> np.ndarray:
    """SN08 multi-resolution marching along the sweep lines of :func:`exact_reference`.

    Each line's profile (the bilinear surface at every major step) gets a 1-D max pyramid;
    every line point samples it ahead at ``τ_k = 2^{k/n}`` steps, level ``log₂ τ − δ``, linear
    within a level and between levels; pixels take the two lines around them, as in the sweep.
    The profile and its pyramid stay in a few kilobytes, so on CPUs the march runs from cache.
    """
    check_directions(directions)
    sched = schedule or LINE_SCHEDULE
    if sched.pyramid != "max":
        raise InvalidParameter("the line march uses 1-D max pyramids; mean and blend are for the pixel march")
    h = check_height(height, grid).astype(np.float64)
    inv2r = curvature_inv2r(curvature, refraction)
    out = np.empty((directions,) + h.shape)
    for k, az in enumerate(compass_azimuths(directions)):
        sl = sweep_lines(float(az), h.shape, grid)
        hl, _ = line_points(h, grid, sl)
        if sl.forward < 0:  # make "ahead" the +j side
            hl = hl[:, ::-1]
        lm = hl.shape[1]
        step = line_step_m(sl, grid)
        taus = sched.taus(max(radius_m / step, 1.0))
        n_lev = max(1, int(math.ceil(math.log2(lm))) + 1)
        levs = sched.levels(taus, n_lev)
        pyr = line_pyramid_reference(hl, n_lev)
        j = np.arange(lm, dtype=np.float64)[None, :]
        best = np.full(hl.shape, -np.inf)
        for tau, lev in zip(taus, levs, strict=True):
            q = j + tau
            inside = q <= lm - 1 + 1e-9
            l0 = int(math.floor(lev))
            f = lev - l0
            l1 = min(l0 + 1, n_lev - 1)
            a = _line_sample(pyr[l0], np.broadcast_to((q + 0.5) / 2**l0 - 0.5, hl.shape))
            val = a
            if f > 0:
                b = _line_sample(pyr[l1], np.broadcast_to((q + 0.5) / 2**l1 - 0.5, hl.shape))
                val = np.where(np.isnan(a), b, np.where(np.isnan(b), a, (1 - f) * a + f * b))
            dist = tau * step
            slope = (val - hl - dist * dist * inv2r) / dist
            best = np.where(inside & np.isfinite(slope), np.maximum(best, slope), best)
        best[np.isinf(best)] = 0.0
        best[~np.isfinite(hl)] = np.nan
        if sl.forward < 0:
            best = best[:, ::-1]
        out[k] = gather_lines(best, sl, h.shape, h)
    return out


def _level_layout_1d(n: int, levels: int) -> list[tuple[int, int]]:
    """(offset, length) of each level of a 1-D pyramid of a profile of length n, packed."""
    out, off = [], 0
    for _ in range(levels):
        out.append((off, n))
        off += n
        n = (n + 1) // 2
    return out


def _line_sample_table(taus: np.ndarray, levs: np.ndarray, step: float, lm: int) -> np.ndarray:
    """The line-march kernel's samples: :data:`compute.runtime.layouts.LINE_SAMPLE` records."""
    lay = np.array(_level_layout_1d(lm, max(1, int(math.ceil(math.log2(lm))) + 1)), dtype=np.int64)
    l0 = np.floor(levs).astype(np.int64)
    l1 = np.minimum(l0 + 1, len(lay) - 1)
    return layouts.pack(layouts.LINE_SAMPLE, tau=taus, dist=taus * step, frac=levs - l0,
                        scale=2.0 ** -l0.astype(np.float64), off0=lay[l0, 0], len0=lay[l0, 1],
                        off1=lay[l1, 0], len1=lay[l1, 1], l0=l0, l1=l1)


def multires_lines_opencl_buffer(
    runtime: CLRuntime,
    height: np.ndarray,
    grid: Grid,
    directions: int = 16,
    *,
    radius_m: float,
    schedule: MarchSchedule | None = None,
    curvature: bool = False,
    refraction: float = REFRACTION_COEFFICIENT,
    progress: Progress | None = None,
) -> cl.Buffer:
    """:func:`multires_lines_reference` on the device (``horizon_multires_lines`` + ``horizon_gather``).

    Returns the device buffer of slopes ``(directions, rows, cols)`` float32.
    """
    import pyopencl as cl

    check_directions(directions)
    sched = schedule or LINE_SCHEDULE
    if sched.pyramid != "max":
        raise InvalidParameter("the line march uses 1-D max pyramids; mean and blend are for the pixel march")
    h = check_height(height, grid)
    rows, cols = h.shape
    rt = runtime
    ctx, q = rt.context, rt.queue
    mf = cl.mem_flags
    dense = bool(np.all(np.isfinite(h)))
    march = rt.kernel("horizon", "horizon_multires_lines", {"HAS_NODATA": 0 if dense else 1})
    gather = rt.kernel("horizon", "horizon_gather")
    d_h, d_dx, d_ys = upload_raster(ctx, h, grid)
    d_out = cl.Buffer(ctx, mf.READ_WRITE, directions * rows * cols * 4)
    inv2r = np.float32(curvature_inv2r(curvature, refraction))
    lines = [sweep_lines(float(az), (rows, cols), grid) for az in compass_azimuths(directions)]
    max_lm = max(rows, cols)
    n_lev = max(1, int(math.ceil(math.log2(max_lm))) + 1)
    max_lines = max(sl.n_lines for sl in lines)
    d_scratch = cl.Buffer(ctx, mf.READ_WRITE, max_lines * (3 * max_lm + n_lev + 1) * 4)
    d_line_t = cl.Buffer(ctx, mf.READ_WRITE, max_lines * max_lm * 4)
    gsize = (((cols + 7) // 8) * 8, ((rows + 7) // 8) * 8)
    for k, sl in enumerate(lines):
        lm = cols if sl.major_is_col else rows
        levels_k = max(1, int(math.ceil(math.log2(lm))) + 1)
        step = line_step_m(sl, grid)
        taus = sched.taus(max(radius_m / step, 1.0))
        table = _line_sample_table(taus, sched.levels(taus, levels_k), step, lm)
        d_ioff = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=sl.ioff)
        d_frac = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=sl.frac)
        d_tab = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=table)
        march(q, (sl.n_lines,), rt.serial_local_size(), d_h, d_dx, d_ys, d_ioff, d_frac, d_scratch, d_line_t,
              d_tab, np.int32(len(taus)), np.int32(levels_k), np.int32(rows), np.int32(cols),
              np.int32(sl.major_is_col), np.int32(sl.base), np.int32(sl.n_lines), np.int32(sl.forward), inv2r)
        evt = gather(q, gsize, (8, 8), d_h, d_line_t, d_ioff, d_frac, d_out, np.int32(k), np.int32(rows),
                     np.int32(cols), np.int32(sl.major_is_col), np.int32(sl.base))
        if progress is not None:
            evt.wait()
            progress(1)
    return d_out
