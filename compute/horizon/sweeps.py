"""Horizons of a height field for D azimuths: the sweep lines and the exact horizons.

``exact_*``, a float64 numpy reference and its float32 kernels in ``kernels/horizon.cl``: each pixel's own
ray, exact over its first cells, and beyond them sampled where the hull sweep along lines at the azimuth
finds the tangents. SN08's multi-resolution marches, over the same lines or a 2-D pyramid, are
:mod:`compute.horizon.multires`. The raster geometry and the direction convention are
:mod:`compute.geometry`'s.

The result is the horizon slope ``t = tan σ`` per direction and pixel, ``(D, rows, cols)``
float32; σ is the elevation angle of the horizon, negative when the terrain ahead falls away.
Pixels with nothing ahead inside the raster get t = 0 (the world beyond the edge is taken as a
horizontal plane); nodata pixels get NaN and never occlude.

Earth curvature is exact in the hull sweep: sweep the heights ``h − s²/(2R)`` (s along the line)
and add ``s_p/R`` to the slope of p (:func:`compute.geometry.curvature_inv2r`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from terrashade.compute.errors import InvalidParameter
from terrashade.compute.geometry import (
    MAX_DIRECTIONS,
    REFRACTION_COEFFICIENT,
    Grid,
    check_directions,
    check_height,
    compass_azimuths,
    curvature_inv2r,
)
from terrashade.compute.runtime import layouts

if TYPE_CHECKING:
    import pyopencl as cl

    from terrashade.compute.runtime.opencl import CLRuntime

__all__ = [
    "FAR_NEIGHBOURS",
    "NEAR_STEPS",
    "Block",
    "Grid",  # re-exported for code outside compute that still imports it from here
    "LineTangents",
    "SweepLines",
    "check_directions",  # re-exported likewise
    "exact_opencl",
    "exact_opencl_buffer",
    "exact_reference",
    "far_from_tangents",
    "far_reference",
    "gather_lines",
    "hull_insert_due",
    "hull_push",
    "hull_tangent",
    "line_points",
    "line_step_m",
    "near_min_dist",
    "near_reference",
    "near_segments",
    "near_step_m",
    "ray_slope_at",
    "receiver_block",
    "segment_max",
    "sweep_lines",
    "upload_raster",
]

Progress = Callable[[int], None]
"""Called with the number of azimuths finished since the last call."""



@dataclass(frozen=True)
class SweepLines:
    """How one azimuth's lines cover the raster (shared by the numpy reference and the kernel).

    Lines are one pixel apart across the azimuth. Along the major axis (columns if
    ``major_is_col``) each step moves one pixel; at major index j, line ℓ passes the fractional
    minor position ``μ = ℓ + base + ioff[j] + frac[j]``, where the DEM's bilinear surface is the
    linear interpolation of the two pixels at minor indices ``ℓ + base + ioff[j]`` and the next.
    Each pixel lies between two lines and takes their horizons' linear interpolation.
    ``forward`` is +1 when increasing j goes towards the azimuth (the sweep starts at j = Lm − 1).
    """

    major_is_col: bool
    ioff: np.ndarray
    frac: np.ndarray
    base: int
    n_lines: int
    forward: int
    de: float
    dn: float
    slope: float = 0.0
    """Minor steps per major step along the azimuth (|slope| ≤ 1)."""


def sweep_lines(azimuth: float, shape: tuple[int, int], grid: Grid) -> SweepLines:
    """Lines parallel to the compass ``azimuth`` (radians) through a raster of ``shape``."""
    rows, cols = shape
    de, dn = math.sin(azimuth), math.cos(azimuth)
    sx, sy = grid.nominal_spacing
    vc = de / sx  # columns per metre along the ray
    vr = -dn / sy  # rows per metre (rows grow southwards)
    major_is_col = abs(vc) >= abs(vr)
    if major_is_col:
        lm, ln, slope, fwd, j0 = cols, rows, vr / vc, vc, grid.origin[1]
    else:
        lm, ln, slope, fwd, j0 = rows, cols, vc / vr, vr, grid.origin[0]
    pos = (np.arange(lm) + j0) * slope  # the whole raster's lines, seen from this window
    whole = np.floor(pos + 1e-9)
    ioff = (whole - math.floor(j0 * slope + 1e-9)).astype(np.int32)
    frac = np.clip(pos - whole, 0.0, 1.0).astype(np.float32)
    frac[frac < 1e-6] = 0.0
    base = -int(ioff.max()) - 1
    n_lines = ln + int(ioff.max()) + 1 - int(ioff.min())
    return SweepLines(major_is_col, ioff, frac, base, n_lines, 1 if fwd > 0 else -1, de, dn, float(slope))


def line_points(h: np.ndarray, grid: Grid, sl: SweepLines) -> tuple[np.ndarray, np.ndarray]:
    """Heights and along-azimuth positions ``s`` of every line point, ``(n_lines, Lm)`` each, float64.

    NaN height where the point's taps leave the raster or touch nodata.
    """
    rows, cols = h.shape
    lm, ln = (cols, rows) if sl.major_is_col else (rows, cols)
    j = np.arange(lm)
    i0 = np.arange(sl.n_lines)[:, None] + sl.base + sl.ioff[None, :]
    f = np.broadcast_to(sl.frac.astype(np.float64)[None, :], i0.shape)
    i1 = i0 + (f > 0)
    ok = (i0 >= 0) & (i1 <= ln - 1)
    a = np.clip(i0, 0, ln - 1)
    b = np.clip(i1, 0, ln - 1)
    jj = np.broadcast_to(j[None, :], i0.shape)
    cx = 0.5 * (cols - 1)
    if sl.major_is_col:
        ha, hb = h[a, jj], h[b, jj]
        x = (jj - cx) * ((1 - f) * grid.dx[a] + f * grid.dx[b])
        y = (1 - f) * grid.ys[a] + f * grid.ys[b]
    else:
        ha, hb = h[jj, a], h[jj, b]
        x = (a + f - cx) * grid.dx[jj]
        y = grid.ys[jj]
    hl = np.where(ok, (1 - f) * ha + f * hb, np.nan)
    return hl, x * sl.de + y * sl.dn


def line_midpoints(h: np.ndarray, grid: Grid, sl: SweepLines) -> tuple[np.ndarray, np.ndarray]:
    """Heights and positions ``s`` of the points half-way between major steps j and j + 1 of every line,
    ``(n_lines, Lm − 1)`` each, float64: the DEM's bilinear surface there (four taps; NaN where one
    leaves the raster or is nodata). Obstacles only: along a line crossing cells diagonally the
    bilinear surface bulges between the steps (a ridge across the cell), which the steps alone miss."""
    rows, cols = h.shape
    lm, ln = (cols, rows) if sl.major_is_col else (rows, cols)
    if lm < 2:
        return np.zeros((sl.n_lines, 0)), np.zeros((sl.n_lines, 0))
    pos = (sl.ioff + sl.frac.astype(np.float64))
    mu = np.arange(sl.n_lines)[:, None] + sl.base + 0.5 * (pos[:-1] + pos[1:])[None, :]
    i0 = np.floor(mu + 1e-9).astype(np.int64)
    f = np.clip(mu - i0, 0.0, 1.0)
    f[f < 1e-6] = 0.0
    i1 = i0 + (f > 0)
    ok = (i0 >= 0) & (i1 <= ln - 1)
    a = np.clip(i0, 0, ln - 1)
    b = np.clip(i1, 0, ln - 1)
    jj = np.broadcast_to(np.arange(lm - 1)[None, :], i0.shape)
    cx = 0.5 * (cols - 1)
    if sl.major_is_col:
        hm = 0.5 * (((1 - f) * h[a, jj] + f * h[b, jj]) + ((1 - f) * h[a, jj + 1] + f * h[b, jj + 1]))
        x = (jj + 0.5 - cx) * ((1 - f) * grid.dx[a] + f * grid.dx[b])
        y = (1 - f) * grid.ys[a] + f * grid.ys[b]
    else:
        hm = 0.5 * (((1 - f) * h[jj, a] + f * h[jj, b]) + ((1 - f) * h[jj + 1, a] + f * h[jj + 1, b]))
        x = (a + f - cx) * (0.5 * (grid.dx[jj] + grid.dx[jj + 1]))
        y = 0.5 * (grid.ys[jj] + grid.ys[jj + 1])
    return np.where(ok, hm, np.nan), x * sl.de + y * sl.dn


def gather_lines(tl: np.ndarray, sl: SweepLines, shape: tuple[int, int], h: np.ndarray) -> np.ndarray:
    """Pixel horizons from line-point horizons ``tl (n_lines, Lm)``: linear across the two lines."""
    rows, cols = shape
    lm, ln = (cols, rows) if sl.major_is_col else (rows, cols)
    i = np.arange(ln)[:, None]
    j = np.arange(lm)[None, :]
    la = i - sl.base - sl.ioff[None, :]  # line through (or just past) the pixel
    f = sl.frac.astype(np.float64)[None, :]
    ta, tb = tl[la, j], tl[la - 1, j]
    wa = np.where(np.isfinite(ta), 1.0 - f, 0.0)
    wb = np.where(np.isfinite(tb) & (f > 0), f, 0.0)
    w = wa + wb
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(w > 0, (wa * np.nan_to_num(ta) + wb * np.nan_to_num(tb)) / w, 0.0)
    out = out if sl.major_is_col else out.T
    return np.where(np.isfinite(h), out, np.nan)


def line_step_m(sl: SweepLines, grid: Grid) -> float:
    """Metres along the azimuth per major step of a sweep line."""
    sx, sy = grid.nominal_spacing
    return sx / abs(sl.de) if sl.major_is_col else sy / abs(sl.dn)


NEAR_STEPS = 8
"""Major steps of its own ray that each pixel marches itself in the exact mode (the near field, where
sharp edges and the surface's own slope live); beyond them the sweep lines' hulls, queried from the
pixel's own point, say where its own ray is sampled. Against the per-pixel ray oracle
(``tests/truth.py:ray_march_oracle``, 16 directions) on a sierra crop, mean |Δσ| 0.021° (4 steps
0.029°, 2 steps 0.046°; the line-blended sweep before: 0.55°); the near field is vectorised, so 8
steps cost about what 4 do (compute/README.md, "Exact horizons")."""


MAX_NEAR_STEPS_OPENCL = 24
"""The longest near field the far sweep's private ring of visited points allows (``horizon.cl:FAR_FIFO`` = 64
steps: a point that old is due for every later query while the near field is under about half of it,
allowing for windows whose rows are narrower than the lines' nominal spacing)."""


def near_segments(sl: SweepLines, steps: int = NEAR_STEPS) -> np.ndarray:
    """The pieces of a pixel's own ray within ``steps`` major steps, one per cell it crosses:
    :data:`compute.runtime.layouts.NEAR_SEGMENT` records, the same for every pixel of the azimuth (a pixel
    sits on integer indices, so its ray crosses the row and column lines at the same parameters)."""
    m = sl.slope if abs(sl.slope) > 1e-12 else 0.0  # the grid's axes: exactly along a row or column
    fw = sl.forward
    cuts = [float(k) for k in range(steps + 1)]
    if m != 0.0:
        cuts += [n / abs(m) for n in range(1, int(math.floor(steps * abs(m) + 1e-9)) + 1)]
    us = np.unique(np.round(np.array(cuts), 12))
    ua, ub = us[:-1], us[1:]
    um = 0.5 * (ua + ub)
    dj = np.floor(fw * um)  # the cell's lower corner, relative to the pixel, in (major, minor) steps
    di = np.floor(fw * m * um)
    return layouts.pack(layouts.NEAR_SEGMENT, dj=dj, di=di, pa=fw * ua - dj, qa=fw * m * ua - di,
                        pb=fw * ub - dj, qb=fw * m * ub - di, ml2=m * (ub - ua) ** 2, ua=ua, ub=ub)


def segment_max(na: np.ndarray, nb: np.ndarray, da: np.ndarray, db: np.ndarray, c: np.ndarray,
                first: bool) -> np.ndarray:
    """The largest ``n(τ)/d(τ)`` over τ ∈ [0, 1] (open at 0 for the ``first`` piece, where d(0) = 0), for
    ``n = na + (nb − na) τ + c τ(τ − 1)`` and ``d = da + (db − da) τ``: the height rise and the distance
    along one piece of a ray (the surface is a quadratic inside a cell). The ends and the roots of the
    derivative, ``c Δ τ² + 2 c da τ + da (nb − na − c) − Δ na = 0``; the first piece's limit at 0 is
    ``(nb − c)/db``, the surface's own slope at the pixel."""
    with np.errstate(invalid="ignore", divide="ignore"):
        best = nb / db
        if first:
            return np.maximum(best, (nb - c) / db)
        best = np.maximum(best, na / da)
        dd = db - da
        qa, qb, qc = c * dd, 2.0 * c * da, da * (nb - na - c) - dd * na
        disc = qb * qb - 4.0 * qa * qc
        sq = np.sqrt(np.where(disc >= 0, disc, np.nan))
        for root in ((-qb + sq) / (2.0 * qa), (-qb - sq) / (2.0 * qa)):
            v = (na + (nb - na) * root + c * root * (root - 1.0)) / (da + dd * root)
            best = np.where((root > 0) & (root < 1) & np.isfinite(v), np.maximum(best, v), best)
    return best


def near_step_m(grid: Grid, sl: SweepLines, shape: tuple[int, int]) -> np.ndarray:
    """Metres along the azimuth of one major step of each pixel's own ray, ``(rows, cols)``: the
    change of s (``x·de + y·dn``, the sweep's positions) from the pixel to the ray's point one major step
    ahead; the near field takes distances ``u · step`` (within 1e-4 of the positions over its few steps)."""
    rows, cols = shape
    cx = 0.5 * (cols - 1)
    rr, cc = np.meshgrid(np.arange(rows, dtype=np.float64), np.arange(cols, dtype=np.float64), indexing="ij")
    m = sl.slope if abs(sl.slope) > 1e-12 else 0.0
    dr, dc = (sl.forward * m, float(sl.forward)) if sl.major_is_col else (float(sl.forward), sl.forward * m)
    rowidx = np.arange(rows, dtype=np.float64)

    def s(r: np.ndarray, c: np.ndarray) -> np.ndarray:
        rc = np.clip(r, 0, rows - 1)
        return (c - cx) * np.interp(rc, rowidx, grid.dx) * sl.de + np.interp(rc, rowidx, grid.ys) * sl.dn

    if rows == 1 and dr != 0:
        return np.full(shape, line_step_m(sl, grid))
    # one step ahead, or one step behind at the raster's far edge (the same length to round-off)
    back = (rr + dr < -1e-9) | (rr + dr > rows - 1 + 1e-9)
    sgn = np.where(back, -1.0, 1.0)
    return sgn * (s(rr + sgn * dr, cc + sgn * dc) - s(rr, cc))


def near_reference(h: np.ndarray, grid: Grid, sl: SweepLines, inv2r: float, steps: int = NEAR_STEPS) -> np.ndarray:
    """Every pixel's exact horizon slope over the first ``steps`` major steps of its own ray on the
    bilinear surface, ``(rows, cols)`` float64, −inf where the ray meets no valid cell (a cell with a
    nodata corner, or outside the raster, never occludes). Distances along the ray: ``u ·``
    :func:`near_step_m`. A piece's cells sit at one offset from every pixel, so its corners are shifted
    views of the heights padded with NaN."""
    lm, ln = (h.shape[1], h.shape[0]) if sl.major_is_col else h.shape
    hm = np.asarray(h.T if sl.major_is_col else h, dtype=np.float64)  # indexed [major, minor]
    segs = near_segments(sl, steps)
    pad = int(np.abs(np.concatenate([segs["dj"], segs["di"]])).max()) + 2
    padded = np.full((lm + 2 * pad, ln + 2 * pad), np.nan)
    padded[pad:pad + lm, pad:pad + ln] = hm

    def shifted(dj: int, di: int) -> np.ndarray:
        return padded[pad + dj:pad + dj + lm, pad + di:pad + di + ln]

    step = near_step_m(grid, sl, h.shape)
    step = step.T if sl.major_is_col else step
    best = np.full((lm, ln), -np.inf)
    for k, seg in enumerate(segs):
        dj, di = int(seg["dj"]), int(seg["di"])
        on_line = abs(float(seg["qa"])) + abs(float(seg["qb"])) < 1e-9  # a piece on the minor line reads it only
        z00, z10 = shifted(dj, di), shifted(dj + 1, di)  # z[major][minor]
        z01, z11 = (z00, z10) if on_line else (shifted(dj, di + 1), shifted(dj + 1, di + 1))
        a, b, t = z10 - z00, z01 - z00, z00 - z10 - z01 + z11
        pa, qa, pb, qb = (float(seg[f]) for f in ("pa", "qa", "pb", "qb"))
        da, db = float(seg["ua"]) * step, float(seg["ub"]) * step
        na = (z00 + a * pa + b * qa + t * pa * qa) - hm - inv2r * da * da
        nb = (z00 + a * pb + b * qb + t * pb * qb) - hm - inv2r * db * db
        c = t * float(seg["ml2"]) - inv2r * (db - da) ** 2
        v = segment_max(na, nb, da, db, c, k == 0)
        best = np.where(np.isfinite(v), np.maximum(best, v), best)
    return best.T if sl.major_is_col else best


class LineTangents(NamedTuple):
    """What the far sweep finds for each pixel on its two lines, ``(rows, cols)`` each: line ``a`` passes
    through or just past the pixel, line ``b`` just before it (the pixel's ray runs between them)."""

    t_a: np.ndarray
    """Slope from the pixel's own point to line a's tangent vertex (NaN: nodata pixel or none that far)."""
    t_b: np.ndarray
    j_a: np.ndarray
    """Major step of line a's tangent vertex (−1: none)."""
    j_b: np.ndarray


def far_reference(h: np.ndarray, grid: Grid, sl: SweepLines, inv2r: float, min_dist_m: float) -> LineTangents:
    """Each pixel's tangents from its **own point** to the hulls of its two sweep lines' points at least
    ``min_dist_m`` ahead (:class:`LineTangents`, float64 slopes).

    Lock step over lines, as the kernel (one work-item per line): a visited line point enters the hull
    once the sweep is ``min_dist_m`` behind it (delayed insertion, popping as in Timonen's sweep); at
    each major step the line's two pixels, in order of decreasing s, find their tangents on it by binary
    search (the slopes from a viewer behind every hull point are unimodal), O(log n)."""
    rows, cols = h.shape
    hl, s_all = line_points(h, grid, sl)
    n_lines, lm = hl.shape
    ln = rows if sl.major_is_col else cols
    out = {"a": np.full(h.shape, np.nan), "b": np.full(h.shape, np.nan)}
    lines = np.arange(n_lines)
    pts_s, pts_h = np.zeros(hl.shape), np.zeros(hl.shape)
    nv, ins = np.zeros(n_lines, np.int64), np.zeros(n_lines, np.int64)
    st_s, st_h = np.zeros(hl.shape), np.zeros(hl.shape)
    st_j = np.zeros(hl.shape, np.int64)  # each hull vertex's major step
    pts_j = np.zeros(hl.shape, np.int64)
    sp = np.zeros(n_lines, np.int64)
    cx = 0.5 * (cols - 1)
    tj = {"a": np.full(h.shape, -1, np.int64), "b": np.full(h.shape, -1, np.int64)}
    for step in range(lm):
        j = lm - 1 - step if sl.forward > 0 else step
        queries = []
        for which, i in (("a", lines + sl.base + sl.ioff[j]), ("b", lines + sl.base + sl.ioff[j] + 1)):
            ic = np.clip(i, 0, ln - 1)
            if sl.major_is_col:
                hp, x, y = h[ic, j], (j - cx) * grid.dx[ic], grid.ys[ic]
            else:
                hp, x, y = h[j, ic], (ic - cx) * grid.dx[j], grid.ys[j]
            ok = (i >= 0) & (i < ln) & np.isfinite(hp)
            s = x * sl.de + y * sl.dn
            queries.append((which, ic, ok, s, hp - s * s * inv2r))
        a_first = queries[0][3] >= queries[1][3]
        for rank in (0, 1):
            for n, (which, ic, ok, s, hh) in enumerate(queries):
                mine = a_first if (n == 0) == (rank == 0) else ~a_first
                li = lines[ok & mine]
                if len(li) == 0:
                    continue
                sq, hq = s[li], hh[li]
                hull_insert_due(st_s, st_h, sp, li, sq + min_dist_m, pts_s, pts_h, nv, ins, (st_j, pts_j))
                has = sp[li] >= 1
                lq, sq, hq = li[has], sq[has], hq[has]
                k = hull_tangent(st_s, st_h, sp, lq, sq, hq)
                t = (st_h[lq, k] - hq) / (st_s[lq, k] - sq) + 2.0 * inv2r * sq
                if sl.major_is_col:
                    out[which][ic[lq], j] = t
                    tj[which][ic[lq], j] = st_j[lq, k]
                else:
                    out[which][j, ic[lq]] = t
                    tj[which][j, ic[lq]] = st_j[lq, k]
        hp = hl[:, j]  # this step's line points are visited (they enter the hull later)
        li = lines[np.isfinite(hp)]
        s = s_all[li, j]
        pts_s[li, nv[li]] = s
        pts_h[li, nv[li]] = hp[li] - s * s * inv2r
        pts_j[li, nv[li]] = j
        nv[li] += 1
    return LineTangents(out["a"], out["b"], tj["a"], tj["b"])


FAR_NEIGHBOURS = (-1, 1)
"""Major steps beside the nearer line's tangent vertex where the far field also samples the pixel's ray."""


def ray_slope_at(h: np.ndarray, grid: Grid, sl: SweepLines, jc: np.ndarray, inv2r: float) -> np.ndarray:
    """The slope from each pixel to the point of its **own ray** at major step ``jc`` (``(rows, cols)``
    ints; −1 or outside: none), ``(rows, cols)``, −inf where there is none ahead: the DEM's bilinear
    surface there is linear across the minor axis (two taps)."""
    rows, cols = h.shape
    lm, ln = (cols, rows) if sl.major_is_col else (rows, cols)
    rr, cc = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    jp, ip = (cc, rr) if sl.major_is_col else (rr, cc)
    # the ray is the sweep lines' parallel through the pixel: its minor position at jc is the pixel's
    # plus the lines' offset between jp and jc (integer and float32 fraction, as the kernel reads them)
    jq = np.clip(jc, 0, lm - 1)
    fr = sl.frac.astype(np.float64)
    g = fr[jq] - fr[jp]
    i0 = ip + sl.ioff[jq].astype(np.int64) - sl.ioff[jp] + np.where(g < 0, -1, 0)
    f = np.where(g < 0, 1.0 + g, g)
    f = np.where(f < 1e-6, 0.0, f)
    up = f > 1.0 - 1e-6
    i0, f = np.where(up, i0 + 1, i0), np.where(up, 0.0, f)
    i1 = i0 + (f > 0)
    ok = (jc >= 0) & (jc <= lm - 1) & (i0 >= 0) & (i1 <= ln - 1)
    j = np.clip(jc, 0, lm - 1)
    a, b = np.clip(i0, 0, ln - 1), np.clip(i1, 0, ln - 1)
    cx = 0.5 * (cols - 1)
    if sl.major_is_col:
        hv = (1 - f) * h[a, j] + f * h[b, j]
        x, y = (j - cx) * ((1 - f) * grid.dx[a] + f * grid.dx[b]), (1 - f) * grid.ys[a] + f * grid.ys[b]
    else:
        hv = (1 - f) * h[j, a] + f * h[j, b]
        x, y = (a + f - cx) * grid.dx[j], grid.ys[j]
    d = x * sl.de + y * sl.dn - ((cc - cx) * grid.dx[rr] * sl.de + grid.ys[rr] * sl.dn)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (hv - h - inv2r * d * d) / d
    return np.where(ok & (d > 0) & np.isfinite(t), t, -np.inf)


def far_from_tangents(h: np.ndarray, grid: Grid, sl: SweepLines, tg: LineTangents, inv2r: float) -> np.ndarray:
    """The far field of each pixel: its own ray sampled at the major steps of its two lines' tangent
    vertices, and beside the nearer line's (:data:`FAR_NEIGHBOURS`; line a is nearer where the pixel's
    offset f from it is ≤ 1/2); the largest slope, −inf where none. Every sample is a point of the
    pixel's own ray, so the result never exceeds the true horizon: the lines only say where to look.
    Exact on planes (any point of the ray gives the plane's slope)."""
    rows, cols = h.shape
    f = sl.frac.astype(np.float64)
    f = np.broadcast_to(f[None, :] if sl.major_is_col else f[:, None], (rows, cols))
    nearer = np.where(f <= 0.5, tg.j_a, tg.j_b)
    far = np.full(h.shape, -np.inf)
    for jt, steps in ((tg.j_a, (0,)), (tg.j_b, (0,)), (nearer, FAR_NEIGHBOURS)):
        for dj in steps:
            far = np.maximum(far, ray_slope_at(h, grid, sl, np.where(jt >= 0, jt + dj, -1), inv2r))
    return far


def exact_reference(
    height: np.ndarray,
    grid: Grid,
    directions: int = 16,
    *,
    curvature: bool = False,
    refraction: float = REFRACTION_COEFFICIENT,
    azimuths: np.ndarray | None = None,
    near_steps: int = NEAR_STEPS,
    receivers: Block | None = None,
) -> np.ndarray:
    """Exact horizon slopes, each from the pixel's own position and height, numpy float64.

    Two parts, split at ``near_steps`` major steps along the ray (compute/README.md, "Exact horizons"):
    the **near field** is the pixel's own ray over the DEM's bilinear surface, cut at every row and
    column line and maximised in closed form in each cell (:func:`near_reference`); the **far field**
    finds where to look with the hull sweep of Timonen & Westerholm (2010) along lines parallel to the
    azimuth, each line's hull of the points beyond the near field queried from the pixel's own point
    (:func:`far_reference`), and then samples the pixel's own ray there (:func:`far_from_tangents`):
    no height or angle is ever taken from another position. Never above the true horizon; unlimited
    range; O(near_steps + log n) per pixel and direction. ``azimuths`` (compass degrees) replaces the
    ``directions`` equally spaced ones (the sun's). ``receivers`` ``(row0, rows, col0, cols)``: the
    horizons of that block only, ``(D, rows, cols)`` (the rest of the raster is terrain their rays cross:
    a tile inside its halo); the whole raster by default.
    """
    azs = _azimuth_list(directions, azimuths)
    h = check_height(height, grid).astype(np.float64)
    r0, nr, c0, nc = receiver_block(receivers, h.shape)
    inv2r = curvature_inv2r(curvature, refraction)
    out = np.empty((len(azs),) + h.shape)
    for k, az in enumerate(azs):
        sl = sweep_lines(float(az), h.shape, grid)
        near = near_reference(h, grid, sl, inv2r, near_steps)
        tg = far_reference(h, grid, sl, inv2r, near_min_dist(sl, grid, near_steps))
        t = np.maximum(near, far_from_tangents(h, grid, sl, tg, inv2r))
        t[np.isinf(t)] = 0.0
        t[~np.isfinite(h)] = np.nan
        out[k] = t
    return out[:, r0:r0 + nr, c0:c0 + nc]


Block = tuple[int, int, int, int]
"""A block of receivers ``(row0, rows, col0, cols)`` inside a raster (as :attr:`FarField.block`)."""


def receiver_block(receivers: Block | None, shape: tuple[int, int]) -> Block:
    """``receivers`` checked against a raster of ``shape`` (None: the whole raster)."""
    rows, cols = shape
    if receivers is None:
        return 0, rows, 0, cols
    vals = tuple(receivers)
    if len(vals) != 4 or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in vals):
        raise InvalidParameter(f"receivers {vals} are not a block (row0, rows, col0, cols) of integers")
    r0, nr, c0, nc = (int(v) for v in vals)
    if not (0 <= r0 and nr >= 1 and r0 + nr <= rows and 0 <= c0 and nc >= 1 and c0 + nc <= cols):
        raise InvalidParameter(f"receivers {tuple(receivers)} are not a block of a {rows} x {cols} raster")
    return r0, nr, c0, nc


def near_min_dist(sl: SweepLines, grid: Grid, steps: int) -> float:
    """Where the far field starts: ``steps`` major steps along the azimuth, metres (a hair less, so that
    the two parts overlap rather than leave a gap)."""
    return steps * line_step_m(sl, grid) * (1.0 - 1e-6)


def hull_push(st_s: np.ndarray, st_h: np.ndarray, sp: np.ndarray, li: np.ndarray, s: np.ndarray,
               hh: np.ndarray) -> None:
    """On lines ``li``: pop the hull vertices the new point (s, hh) hides, then push it."""
    while True:
        cand = sp[li] >= 2
        if not cand.any():
            break
        lc = li[cand]
        top = sp[lc] - 1
        ts, th = st_s[lc, top], st_h[lc, top]
        ss, sh_ = st_s[lc, top - 1], st_h[lc, top - 1]
        pop = (sh_ - hh[cand]) * (ts - s[cand]) >= (th - hh[cand]) * (ss - s[cand])
        if not pop.any():
            break
        sp[lc[pop]] -= 1
    st_s[li, sp[li]] = s
    st_h[li, sp[li]] = hh
    sp[li] += 1


def hull_insert_due(st_s: np.ndarray, st_h: np.ndarray, sp: np.ndarray, li: np.ndarray, s_min: np.ndarray,
                    pts_s: np.ndarray, pts_h: np.ndarray, nv: np.ndarray, ins: np.ndarray,
                    carry: tuple[np.ndarray, np.ndarray] | None = None) -> None:
    """Delayed insertion on lines ``li``: push, in visit order, every visited point (``pts_*[line, :nv]``,
    the next one to insert at ``ins``) whose s is at least ``s_min`` (per line). ``carry`` ``(st_x,
    pts_x)``: a per-point value that follows each point onto the hull."""
    while True:
        due = ins[li] < nv[li]
        due[due] = pts_s[li[due], ins[li[due]]] >= s_min[due]
        if not due.any():
            return
        ld = li[due]
        hull_push(st_s, st_h, sp, ld, pts_s[ld, ins[ld]], pts_h[ld, ins[ld]])
        if carry is not None:
            carry[0][ld, sp[ld] - 1] = carry[1][ld, ins[ld]]
        ins[ld] += 1


def hull_tangent(st_s: np.ndarray, st_h: np.ndarray, sp: np.ndarray, lq: np.ndarray, sq: np.ndarray,
                 hq: np.ndarray) -> np.ndarray:
    """Stack index of the tangent vertex of each line ``lq``'s hull (non-empty) from a viewer (sq, hq)
    behind every vertex: the slopes from the viewer are unimodal along the hull, so a binary search
    (``kernels/horizon.cl:hull_tangent``)."""
    lo, hi = np.zeros(len(lq), np.int64), sp[lq] - 1  # lo: i-th vertex from the top
    while True:
        act = lo < hi
        if not act.any():
            return sp[lq] - 1 - lo
        mid = (lo + hi) // 2
        va = sp[lq] - 1 - mid
        vb = np.maximum(va - 1, 0)
        up = (st_h[lq, vb] - hq) * (st_s[lq, va] - sq) > (st_h[lq, va] - hq) * (st_s[lq, vb] - sq)
        lo, hi = np.where(act & up, mid + 1, lo), np.where(act & ~up, mid, hi)


def _azimuth_list(directions: int, azimuths: np.ndarray | None) -> np.ndarray:
    if azimuths is None:
        check_directions(directions)
        return compass_azimuths(directions)
    a = np.atleast_1d(np.asarray(azimuths, dtype=np.float64))
    if a.ndim != 1 or a.size < 1 or a.size > MAX_DIRECTIONS or not np.all(np.isfinite(a)):
        raise InvalidParameter(f"azimuths must be 1 to {MAX_DIRECTIONS} finite compass degrees")
    return np.radians(a % 360.0)


def upload_raster(ctx: cl.Context, h: np.ndarray, grid: Grid) -> tuple[cl.Buffer, cl.Buffer, cl.Buffer]:
    """Device copies of the heights and the grid's per-row dx and northing (float32)."""
    import pyopencl as cl

    mf = cl.mem_flags

    def up(a: np.ndarray) -> cl.Buffer:
        return cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a, dtype=np.float32))

    return up(h), up(grid.dx), up(grid.ys)


def exact_opencl_buffer(
    runtime: CLRuntime,
    height: np.ndarray,
    grid: Grid,
    directions: int = 16,
    *,
    curvature: bool = False,
    refraction: float = REFRACTION_COEFFICIENT,
    progress: Progress | None = None,
    azimuths: np.ndarray | None = None,
    near_steps: int = NEAR_STEPS,
    receivers: Block | None = None,
) -> cl.Buffer:
    """Run ``kernels/horizon.cl:horizon_exact`` (the far field's tangent steps, one work-item per line: the
    hull sweep, :func:`far_reference`) and ``horizon_near`` (one work-item per row, vectorised over its
    columns: each pixel's own ray over its near field, and sampled at its tangent steps,
    :func:`far_from_tangents`) for every azimuth; returns the device buffer of slopes, ``(directions, rows,
    cols)`` float32 (``receivers``: of that block only, as in :func:`exact_reference`; the sweeps still
    cross the whole raster, the queries and the near field are the block's), left on the device for the
    products.

    ``progress``, if given, is called with 1 after each azimuth is enqueued and finished;
    ``azimuths`` as in :func:`exact_reference`.
    """
    import pyopencl as cl

    azs = _azimuth_list(directions, azimuths)
    directions = len(azs)
    if not 1 <= near_steps <= MAX_NEAR_STEPS_OPENCL:
        raise InvalidParameter(f"near_steps must be 1 to {MAX_NEAR_STEPS_OPENCL} on OpenCL, got {near_steps}")
    h = check_height(height, grid)
    rows, cols = h.shape
    blk = receiver_block(receivers, h.shape)
    nrec = blk[1] * blk[3]
    ctx = runtime.context
    mf = cl.mem_flags
    raster = upload_raster(ctx, h, grid)
    d_out = cl.Buffer(ctx, mf.READ_WRITE, directions * nrec * 4)
    # per receiver: the far field's tangent steps on its two lines (int32), the near field's running denominator
    rec = tuple(cl.Buffer(ctx, mf.READ_WRITE, nrec * 4) for _ in range(3))
    inv2r = np.float32(curvature_inv2r(curvature, refraction))
    lines = [sweep_lines(float(az), (rows, cols), grid) for az in azs]
    scratch = max(sl.n_lines * (cols if sl.major_is_col else rows) for sl in lines)
    hulls = (cl.Buffer(ctx, mf.READ_WRITE, scratch * 8),  # each line's hull, float2 a vertex
             cl.Buffer(ctx, mf.READ_WRITE, scratch * 4))  # its vertices' major steps, int32
    for k, sl in enumerate(lines):
        evt = _exact_azimuth(runtime, raster, (rows, cols), grid, sl, near_steps, inv2r, blk, hulls, rec, d_out, k)
        if progress is not None:
            evt.wait()
            progress(1)
    return d_out


def _exact_azimuth(runtime: CLRuntime, raster: tuple[cl.Buffer, cl.Buffer, cl.Buffer], shape: tuple[int, int],
                   grid: Grid, sl: SweepLines, near_steps: int, inv2r: np.float32, blk: Block,
                   hulls: tuple[cl.Buffer, cl.Buffer], rec: tuple[cl.Buffer, ...], d_out: cl.Buffer,
                   k: int) -> cl.Event:
    """Enqueue one azimuth's ``horizon_exact`` and ``horizon_near`` (:func:`exact_opencl_buffer`)."""
    import pyopencl as cl

    rt, (rows, cols) = runtime, shape
    ctx, q = rt.context, rt.queue
    mf = cl.mem_flags
    d_ioff = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=sl.ioff)
    d_frac = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=sl.frac)
    segs = near_segments(sl, near_steps)
    d_segs = cl.Buffer(ctx, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=segs)
    m = sl.slope if abs(sl.slope) > 1e-12 else 0.0
    b_args = [np.int32(v) for v in blk]
    d_h, d_dx, d_ys = raster
    d_ta, d_tb, d_den = rec
    rt.kernel("horizon", "horizon_exact")(
        q, (sl.n_lines,), rt.serial_local_size(), d_h, d_dx, d_ys, d_ioff, d_frac, *hulls, d_ta, d_tb,
        np.int32(rows), np.int32(cols), np.int32(sl.major_is_col), np.int32(sl.base), np.int32(sl.n_lines),
        np.int32(sl.forward), np.float32(sl.de), np.float32(sl.dn), inv2r,
        np.float32(near_min_dist(sl, grid, near_steps)), *b_args)
    dr, dc = (sl.forward * m, sl.forward) if sl.major_is_col else (sl.forward, sl.forward * m)
    return rt.kernel("horizon", "horizon_near")(
        q, (blk[1],), rt.serial_local_size(), d_h, d_dx, d_ys, d_frac, d_ioff, d_segs, np.int32(len(segs)),
        d_ta, d_tb, d_out, d_den, np.int32(k), np.int32(rows), np.int32(cols), np.int32(sl.major_is_col),
        np.float32(sl.de), np.float32(sl.dn), np.float32(dr), np.float32(dc), inv2r, *b_args)


def exact_opencl(
    runtime: CLRuntime,
    height: np.ndarray,
    grid: Grid,
    directions: int = 16,
    *,
    curvature: bool = False,
    refraction: float = REFRACTION_COEFFICIENT,
    progress: Progress | None = None,
    azimuths: np.ndarray | None = None,
    near_steps: int = NEAR_STEPS,
    receivers: Block | None = None,
) -> np.ndarray:
    """:func:`exact_reference` on an OpenCL device, float32 ``(directions, rows, cols)`` (of ``receivers``)."""
    import pyopencl as cl

    _, rows, _, cols = receiver_block(receivers, np.shape(height))
    d_out = exact_opencl_buffer(runtime, height, grid, directions, curvature=curvature, refraction=refraction,
                                progress=progress, azimuths=azimuths, near_steps=near_steps, receivers=receivers)
    n = len(_azimuth_list(directions, azimuths))
    out = np.empty((n, rows, cols), dtype=np.float32)
    cl.enqueue_copy(runtime.queue, out, d_out)
    return out
