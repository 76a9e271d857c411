"""Far-field horizons: the hull sweep over a coarse raster with delayed insertion (numpy and kernel).

SN08's idea, detail near and coarse far, for exact horizons. A receiver's horizon is the maximum
elevation over every distance; split at a distance ``a``, the part beyond it may be read from a
coarser raster (a lower zoom of the tile pyramid) whose pixels are small against ``a``. This module
computes that part on one coarse raster, for the receivers of a ``region`` of it:

* **delayed insertion**: along each sweep line (:func:`compute.horizon.sweeps.sweep_lines`), a point enters
  the upper hull only once the sweep has moved ``a`` metres behind it, so a receiver's hull holds
  exactly the points at least ``a`` ahead. Insertion pops as in the exact sweep (the hull of the
  inserted points); the receiver, not yet a hull point, finds its tangent by binary search on the
  hull (its slopes from the receiver are unimodal), O(log n) per receiver and direction.
* **height transfer**: the coarse receiver stands at the coarse surface's height, the real one
  (a fine pixel) elsewhere. Each line point keeps the horizon's intercept ``u = t + h·w`` and
  ``w = 1/d*`` (d* the distance to the tangent point), so that a receiver of height h' near it has
  ``t ≈ u − h'·w``: the first-order change of the maximum (its derivative in h is −1/d*),
  which is exact while the tangent point does not change.

Earth curvature as in the exact sweep (heights ``h − s²/2R``, slope ``+ s_p/R``). Results are NaN
where no point lies ``a`` ahead inside the raster (nothing to add to the near field's horizon).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from terrashade.compute.errors import InvalidParameter
from terrashade.compute.geometry import REFRACTION_COEFFICIENT, Grid, check_height, curvature_inv2r
from terrashade.compute.horizon.sweeps import SweepLines, hull_insert_due, hull_tangent, line_points, sweep_lines

if TYPE_CHECKING:
    import pyopencl as cl

    from terrashade.compute.runtime.opencl import CLRuntime

Region = tuple[int, int, int, int]
"""``(row0, row1, col0, col1)`` of the receivers in the raster, ends exclusive."""

__all__ = ["FarField", "FarLevelField", "far_lines_reference", "far_opencl", "far_reference", "gather_far", "lift",
           "lift_opencl", "lift_reference", "to_fine"]


def _check(h: np.ndarray, region: Region, min_dist_m: float) -> Region:
    rows, cols = h.shape
    r0, r1, c0, c1 = (int(v) for v in region)
    if not (0 <= r0 < r1 <= rows and 0 <= c0 < c1 <= cols):
        raise InvalidParameter(f"far-field region {region} is not inside the {rows} x {cols} raster")
    if not (math.isfinite(min_dist_m) and min_dist_m > 0):
        raise InvalidParameter(f"the far field's distance must be a positive number of metres, got {min_dist_m}")
    return r0, r1, c0, c1


def far_lines_reference(hl: np.ndarray, s_all: np.ndarray, forward: int, min_dist_m: float,
                        inv2r: float, receivers: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(u, w)`` at every line point ``(n_lines, Lm)``: the hull of the points at least ``min_dist_m``
    ahead, lock step over lines (the kernel runs one work-item per line). NaN: invalid point or
    nothing that far ahead. ``receivers`` ``(j0, j1)``: only major steps j0..j1 are receivers and
    the sweep stops behind them (as the kernel)."""
    n_lines, lm = hl.shape
    j0, j1 = receivers if receivers is not None else (0, lm - 1)
    lines = np.arange(n_lines)
    u = np.full(hl.shape, np.nan)
    w = np.full(hl.shape, np.nan)
    order = np.arange(lm)[::-1] if forward > 0 else np.arange(lm)
    pts_s = np.zeros(hl.shape)  # visited valid points, in visit order
    pts_h = np.zeros(hl.shape)
    nv = np.zeros(n_lines, dtype=np.int64)
    ins = np.zeros(n_lines, dtype=np.int64)  # next visited point to insert
    st_s = np.zeros(hl.shape)
    st_h = np.zeros(hl.shape)
    sp = np.zeros(n_lines, dtype=np.int64)
    for j in order:
        if (j < j0) if forward > 0 else (j > j1):
            break  # behind every receiver
        hp = hl[:, j]
        li = lines[np.isfinite(hp)]
        s = s_all[li, j]
        hh = hp[li] - s * s * inv2r
        if not j0 <= j <= j1:
            pts_s[li, nv[li]] = s
            pts_h[li, nv[li]] = hh
            nv[li] += 1
            continue
        # delayed insertion: every visited point now min_dist ahead enters the hull
        hull_insert_due(st_s, st_h, sp, li, s + min_dist_m, pts_s, pts_h, nv, ins)
        has = sp[li] >= 1
        lq, sq, hq = li[has], s[has], hh[has]
        k = hull_tangent(st_s, st_h, sp, lq, sq, hq)
        d = st_s[lq, k] - sq
        t = (st_h[lq, k] - hq) / d + 2.0 * inv2r * sq
        u[lq, j] = t + hl[lq, j] / d
        w[lq, j] = 1.0 / d
        pts_s[li, nv[li]] = s
        pts_h[li, nv[li]] = hh
        nv[li] += 1
    return u, w


def gather_far(lu: np.ndarray, lw: np.ndarray, sl: SweepLines, shape: tuple[int, int],
               region: Region, line0: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Region pixels' ``(u, w)`` from line points: linear across the two lines around each pixel
    (as :func:`compute.horizon.sweeps.gather_lines`), NaN where neither line has a value. ``lu``, ``lw``
    hold the lines from ``line0`` on (every line the region reads)."""
    r0, r1, c0, c1 = region
    rr, cc = np.arange(r0, r1)[:, None], np.arange(c0, c1)[None, :]
    i, j = (rr, cc) if sl.major_is_col else (cc, rr)
    la = i - sl.base - sl.ioff[j] - line0
    f = sl.frac.astype(np.float64)[j]
    ua, ub, wa, wb = lu[la, j], lu[la - 1, j], lw[la, j], lw[la - 1, j]
    oka, okb = np.isfinite(ua), np.isfinite(ub) & (f > 0)
    ka, kb = np.where(oka, 1.0 - f, 0.0), np.where(okb, f, 0.0)
    k = ka + kb
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where(k > 0, (ka * np.where(oka, ua, 0.0) + kb * np.where(okb, ub, 0.0)) / k, np.nan)
        w = np.where(k > 0, (ka * np.where(oka, wa, 0.0) + kb * np.where(okb, wb, 0.0)) / k, np.nan)
    return np.broadcast_to(u, (r1 - r0, c1 - c0)), np.broadcast_to(w, (r1 - r0, c1 - c0))


def _azimuths(azimuths: np.ndarray) -> np.ndarray:
    a = np.atleast_1d(np.asarray(azimuths, dtype=np.float64))
    if a.ndim != 1 or a.size < 1 or not np.all(np.isfinite(a)):
        raise InvalidParameter("far-field azimuths must be finite compass radians")
    return a


def far_reference(height: np.ndarray, grid: Grid, azimuths: np.ndarray, *, min_dist_m: float, region: Region,
                  curvature: bool = True, refraction: float = REFRACTION_COEFFICIENT) -> tuple[np.ndarray, np.ndarray]:
    """``(u, w)``, each ``(D, region rows, region cols)`` float64, of the horizons beyond ``min_dist_m``
    for the region's receivers, in the compass ``azimuths`` (radians). See the module doc."""
    h = check_height(height, grid).astype(np.float64)
    reg = _check(h, region, min_dist_m)
    inv2r = curvature_inv2r(curvature, refraction)
    azs = _azimuths(azimuths)
    shape = (reg[1] - reg[0], reg[3] - reg[2])
    u_out, w_out = np.empty((len(azs), *shape)), np.empty((len(azs), *shape))
    for k, az in enumerate(azs):
        sl = sweep_lines(float(az), h.shape, grid)
        hl, s_all = line_points(h, grid, sl)
        l0, l1, j0, j1 = _line_span(sl, reg)  # the lines the region reads, receivers on its steps
        lu, lw = np.full(hl.shape, np.nan), np.full(hl.shape, np.nan)
        lu[l0:l1 + 1], lw[l0:l1 + 1] = far_lines_reference(hl[l0:l1 + 1], s_all[l0:l1 + 1], sl.forward, min_dist_m,
                                                           inv2r, (j0, j1))
        u_out[k], w_out[k] = gather_far(lu, lw, sl, h.shape, reg)
    return u_out, w_out


def _line_span(sl: SweepLines, region: Region) -> tuple[int, int, int, int]:
    """``(first line, last line, first major step, last major step)`` the region's pixels read."""
    r0, r1, c0, c1 = region
    i0, i1, j0, j1 = (r0, r1 - 1, c0, c1 - 1) if sl.major_is_col else (c0, c1 - 1, r0, r1 - 1)
    off = sl.ioff[j0:j1 + 1]
    lo = i0 - sl.base - int(off.max()) - 1
    hi = i1 - sl.base - int(off.min())
    return max(lo, 0), min(hi, sl.n_lines - 1), j0, j1


def far_opencl(runtime: CLRuntime, height: np.ndarray, grid: Grid, azimuths: np.ndarray, *, min_dist_m: float,
               region: Region, curvature: bool = True,
               refraction: float = REFRACTION_COEFFICIENT) -> tuple[np.ndarray, np.ndarray]:
    """:func:`far_reference` with the sweep on the device (``kernels/horizon.cl:horizon_far``): only the
    lines that cross the region run, and each stops once behind it; float32 results."""
    import pyopencl as cl

    h = check_height(height, grid)
    reg = _check(h, region, min_dist_m)
    azs = _azimuths(azimuths)
    rows, cols = h.shape
    rt = runtime
    ctx, q = rt.context, rt.queue
    mf = cl.mem_flags
    kern = rt.kernel("horizon", "horizon_far")
    d_h, d_dx, d_ys = (cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a, np.float32))
                       for a in (h, grid.dx, grid.ys))
    inv2r = np.float32(curvature_inv2r(curvature, refraction))
    lines = [sweep_lines(float(az), (rows, cols), grid) for az in azs]
    spans = [_line_span(sl, reg) for sl in lines]
    lms = [cols if sl.major_is_col else rows for sl in lines]
    runs = [(l1 - l0 + 1) * lm for (l0, l1, _, _), lm in zip(spans, lms, strict=True)]
    offsets = np.concatenate([[0], np.cumsum(runs)]).astype(np.int64)
    d_scratch = cl.Buffer(ctx, mf.READ_WRITE, max(runs) * 16)  # one in-order queue: the azimuths share it
    d_uw = cl.Buffer(ctx, mf.READ_WRITE, int(offsets[-1]) * 8)
    keep = []  # the tables' buffers live until the queue has run
    for k, sl in enumerate(lines):  # every azimuth enqueued, one copy at the end
        l0, l1, j0, j1 = spans[k]
        d_ioff = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=sl.ioff)
        d_frac = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=sl.frac)
        keep += [d_ioff, d_frac]
        kern(q, (l1 - l0 + 1,), rt.serial_local_size(), d_h, d_dx, d_ys, d_ioff, d_frac, d_scratch, d_uw,
             np.int32(rows), np.int32(cols), np.int32(sl.major_is_col), np.int32(sl.base), np.int32(l0),
             np.int32(l1 - l0 + 1), np.int32(sl.forward), np.int32(j0), np.int32(j1), np.float32(sl.de),
             np.float32(sl.dn), inv2r, np.float32(min_dist_m), np.int32(offsets[k]))
    uw_all = np.empty((int(offsets[-1]), 2), dtype=np.float32)
    cl.enqueue_copy(q, uw_all, d_uw)
    shape = (reg[1] - reg[0], reg[3] - reg[2])
    u_out = np.empty((len(azs), *shape), dtype=np.float32)
    w_out = np.empty_like(u_out)
    for k, sl in enumerate(lines):
        l0, l1 = spans[k][:2]
        uw = uw_all[offsets[k]:offsets[k + 1]].reshape(l1 - l0 + 1, lms[k], 2)
        u_out[k], w_out[k] = gather_far(uw[..., 0], uw[..., 1], sl, (rows, cols), reg, l0)
    return u_out, w_out


def _taps(q: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear taps ``(i0, i1, f)`` of coordinates q on n texels (clamped at the ends)."""
    i0 = np.clip(np.floor(q).astype(np.int64), 0, n - 1)
    return i0, np.minimum(i0 + 1, n - 1), np.clip(q - i0, 0.0, 1.0)


def to_fine(u: np.ndarray, w: np.ndarray, rows: np.ndarray, cols: np.ndarray,
            heights: np.ndarray) -> np.ndarray:
    """Far-field slopes of fine receivers from a coarse region's ``(u, w)`` ``(D, n, m)``.

    ``rows`` and ``cols`` are the fine pixel centres in the region's coarse pixel coordinates (centre of
    region pixel (0, 0) at 0.0); ``heights`` the fine receivers' ``(len(rows), len(cols))``. Bilinear,
    NaN-aware in u and w (separable: columns, then rows), then ``t = u − h·w``; NaN where no tap has a
    value or h is NaN.
    """
    n, m = u.shape[1:]
    ok = np.isfinite(u) & np.isfinite(w)
    k = ok.astype(np.float64)
    planes = np.stack([k, np.where(ok, u, 0.0), np.where(ok, w, 0.0)])  # (3, D, n, m)
    c0, c1, fc = _taps(np.asarray(cols, np.float64), m)
    a = planes[..., c0] * (1.0 - fc) + planes[..., c1] * fc  # (3, D, n, cols)
    r0, r1, fr = _taps(np.asarray(rows, np.float64), n)
    b = a[:, :, r0, :] * (1.0 - fr)[:, None] + a[:, :, r1, :] * fr[:, None]  # (3, D, rows, cols)
    ksum = b[0]
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (b[1] - np.asarray(heights, np.float64)[None] * b[2]) / ksum
    return np.where(ksum > 1e-9, t, np.nan)


@dataclass(frozen=True)
class FarLevelField:
    """One far level's ``(u, w)`` ``(D, n, m)`` and where the block's receivers sit in it: block row i
    at region coordinate ``row_map[0]·i + row_map[1]`` (centre of region pixel 0 at 0.0), likewise
    columns."""

    u: np.ndarray
    w: np.ndarray
    row_map: tuple[float, float]
    col_map: tuple[float, float]


@dataclass(frozen=True)
class FarField:
    """A raster's far field: levels of :class:`FarLevelField` for the receivers of a block
    ``(row0, rows, col0, cols)`` of it; applied by the stages' ``lift`` (:func:`lift_reference`)."""

    levels: tuple[FarLevelField, ...]
    block: tuple[int, int, int, int]

    @property
    def directions(self) -> int:
        """Directions of the levels' (u, w)."""
        return int(self.levels[0].u.shape[0]) if self.levels else 0

    def select(self, k: slice) -> FarField:
        """The far field of some directions only."""
        return FarField(tuple(FarLevelField(lv.u[k], lv.w[k], lv.row_map, lv.col_map) for lv in self.levels),
                        self.block)

    def within(self, r0: int, c0: int) -> FarField:
        """The same far field over the raster cut at row ``r0`` and column ``c0`` (a block of receivers that
        holds this one's: the horizons of that block alone)."""
        b0, nr, b1, nc = self.block
        if b0 < r0 or b1 < c0:
            raise InvalidParameter(f"the far field's block {self.block} starts before row {r0}, column {c0}")
        return FarField(self.levels, (b0 - r0, nr, b1 - c0, nc))

    def slopes(self, heights: np.ndarray) -> np.ndarray | None:
        """Far-field slopes ``(D, rows, cols)`` of the block's receivers of ``heights`` (the raster's), NaN
        where nothing lies beyond the near field; None without levels."""
        r0, nr, c0, nc = self.block
        h = np.asarray(heights, np.float64)[r0:r0 + nr, c0:c0 + nc]
        best: np.ndarray | None = None
        for lv in self.levels:
            rows = lv.row_map[0] * np.arange(nr) + lv.row_map[1]
            cols = lv.col_map[0] * np.arange(nc) + lv.col_map[1]
            t = to_fine(np.asarray(lv.u, np.float64), np.asarray(lv.w, np.float64), rows, cols, h)
            best = t if best is None else np.fmax(best, t)
        return best


def lift(near: np.ndarray, far: np.ndarray | None) -> np.ndarray:
    """Near-field horizons raised by a far field (NaN there: nothing to add); nodata stays NaN."""
    if far is None:
        return near
    if np.shape(far) != np.shape(near):
        raise InvalidParameter(f"the far field must have the horizons' shape {np.shape(near)}, got {np.shape(far)}")
    with np.errstate(invalid="ignore"):
        return np.where(np.isnan(near), near, np.fmax(near, far))


def _check_far(t_shape: tuple[int, ...], far: FarField) -> tuple[int, int, int]:
    d, rows, cols = (1, *t_shape) if len(t_shape) == 2 else t_shape
    r0, nr, c0, nc = far.block
    if far.levels and far.directions != d:
        raise InvalidParameter(f"the far field has {far.directions} directions, the horizons {d}")
    if not (0 <= r0 and r0 + nr <= rows and 0 <= c0 and c0 + nc <= cols):
        raise InvalidParameter(f"the far field's block {far.block} is not inside the {rows} x {cols} raster")
    return d, rows, cols


def lift_reference(near: np.ndarray, far: FarField, heights: np.ndarray) -> np.ndarray:
    """Horizons ``(D, rows, cols)`` or ``(rows, cols)`` raised, on the far field's block, by its slopes
    (:meth:`FarField.slopes`, :func:`lift`); the kernel is ``horizon.cl:horizon_far_lift``."""
    _check_far(np.shape(near), far)
    t = far.slopes(heights)
    if t is None:
        return near
    r0, nr, c0, nc = far.block
    out = np.array(near, dtype=np.float64, copy=True)
    view = out[..., r0:r0 + nr, c0:c0 + nc]
    view[...] = lift(view, t.reshape(view.shape))
    return out


def lift_opencl(runtime: CLRuntime, d_slopes: cl.Buffer, shape: tuple[int, ...], far: FarField,
                heights: np.ndarray) -> None:
    """:func:`lift_reference` in place on a device buffer of horizons of ``shape``."""
    import pyopencl as cl

    d, rows, cols = _check_far(shape, far)
    if not far.levels:
        return
    ctx, q = runtime.context, runtime.queue
    mf = cl.mem_flags
    parts, table, off = [], [], 0
    for lv in far.levels:
        n, m = lv.u.shape[1:]
        parts += [np.ascontiguousarray(lv.u, np.float32).ravel(), np.ascontiguousarray(lv.w, np.float32).ravel()]
        table.append([off, n, m, lv.row_map[0], lv.row_map[1], lv.col_map[0], lv.col_map[1], 0.0])
        off += 2 * d * n * m
    d_uw = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.concatenate(parts))
    d_tab = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.asarray(table, np.float32))
    d_h = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(heights, np.float32))
    r0, nr, c0, nc = far.block
    gsize = (((nc + 15) // 16) * 16, ((nr + 3) // 4) * 4, d)
    runtime.kernel("horizon", "horizon_far_lift")(
        q, gsize, (16, 4, 1), d_slopes, d_h, d_uw, d_tab, np.int32(len(far.levels)), np.int32(rows), np.int32(cols),
        np.int32(r0), np.int32(c0), np.int32(nr), np.int32(nc))
