"""The far field of a large raster's windows: coarser copies of the raster for farther terrain.

A window of ``terrashade shade`` holds its core and a full-resolution halo of :data:`NEAR_HALO_PX`
pixels, where the exact horizons run; beyond it the horizons come from coarser copies of the whole
raster, as a tile's come from coarser zooms (:func:`tiles.halo.far_plan`, ``compute/README.md``, "The
far field"): level ℓ is the 2^ℓ × 2^ℓ block mean of the raster and serves the distances from
``a_ℓ = NEAR_HALO_PX · 2^(ℓ−1)`` to ``2 a_ℓ`` pixels (the last level the rest of the range), so a far
pixel spans at most 2/NEAR_HALO_PX of its distance. Each level's window is swept with delayed
insertion (:mod:`compute.horizon.farfield`) and raises the near horizons by the maximum
(:func:`compute.horizon.farfield.lift`). Memory: the levels together hold a third of the raster's float32
heights; a window's far field is its directions × its core at each level's resolution.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from terrashade.compute.geometry import Grid
from terrashade.compute.horizon.farfield import FarField, FarLevelField
from terrashade.compute.runtime.backend import Backend

NEAR_HALO_PX = 256
"""Full-resolution halo of a window whose range reaches past it (the exact near field's window)."""
STRIP_ROWS = 512
"""Rows of the raster read at a time while building the first level (even)."""


@dataclass(frozen=True)
class RasterLevels:
    """Coarser copies of a raster: level ℓ (index ℓ − 1) its 2^ℓ block means (NaN-aware), with the
    ground spacing of its rows (``dx`` per row, ``dy`` to the next row) and its sweep lines' spacing."""

    heights: tuple[np.ndarray, ...]
    dx: tuple[np.ndarray, ...]
    dy: tuple[np.ndarray, ...]

    @property
    def nbytes(self) -> int:
        """Memory the levels hold."""
        return sum(h.nbytes + dx.nbytes + dy.nbytes for h, dx, dy in zip(self.heights, self.dx, self.dy, strict=True))


def level_count(shape: tuple[int, int], range_px: float, near_px: int = NEAR_HALO_PX) -> int:
    """Levels needed so that the last one's annulus starts within ``range_px`` (0: none)."""
    reach = min(float(range_px), math.hypot(*shape))
    n = 0
    while near_px * (1 << n) < reach:
        n += 1
    return n


def halve(h: np.ndarray, dx: np.ndarray, dy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The 2 × 2 block mean of a raster (NaN-aware: the mean of the valid pixels, NaN where none) and the
    spacing of its rows (an odd last row or column is a block of its own)."""
    rows, cols = h.shape
    r2, c2 = (rows + 1) // 2, (cols + 1) // 2
    pad = np.full((2 * r2, 2 * c2), np.nan, np.float32)
    pad[:rows, :cols] = h
    blocks = pad.reshape(r2, 2, c2, 2)
    ok = np.isfinite(blocks)
    cnt = ok.sum(axis=(1, 3))
    total = np.where(ok, blocks, 0.0).sum(axis=(1, 3), dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(cnt > 0, total / np.maximum(cnt, 1), np.nan).astype(np.float32)
    dxp = np.concatenate([dx, dx[-1:]])[: 2 * r2] if rows % 2 else dx
    dyp = np.concatenate([dy, dy[-1:]])[: 2 * r2] if rows % 2 else dy
    return out, 2.0 * dxp.reshape(r2, 2).mean(axis=1), dyp.reshape(r2, 2).sum(axis=1)


def build_levels(reader: Any, n_levels: int) -> RasterLevels:
    """The first ``n_levels`` coarser copies of the raster of a :class:`tiles.raster.DemReader`; the
    first is built from strips of :data:`STRIP_ROWS` rows, so the raster is never read whole."""
    if n_levels <= 0:
        return RasterLevels((), (), ())
    rows, cols = reader.shape
    dx, dy = np.asarray(reader.dx, np.float64), np.asarray(reader.dy, np.float64)

    def strips(read: Callable[[int, int], np.ndarray], n: int, m: int) -> np.ndarray:
        """The halved raster of ``n × m`` pixels, written strip by strip into its place (no list of
        parts, no whole-raster temporaries)."""
        out = np.empty(((n + 1) // 2, (m + 1) // 2), np.float32)
        for r0 in range(0, n, STRIP_ROWS):
            r1 = min(n, r0 + STRIP_ROWS)
            out[r0 // 2 : (r1 + 1) // 2] = halve(read(r0, r1), dx[:1].repeat(r1 - r0), dy[:1].repeat(r1 - r0))[0]
        return out

    def source(a: int, b: int) -> np.ndarray:
        return reader.read((a, b))

    hs = [strips(source, rows, cols)]
    _, dx1, dy1 = halve(np.zeros((rows, 1), np.float32), dx, dy)
    dxs, dys = [dx1], [dy1]
    for _ in range(n_levels - 1):  # each from strips of the last
        prev = hs[-1]
        def rows_of(a: int, b: int, p: np.ndarray = prev) -> np.ndarray:
            return p[a:b]

        hs.append(strips(rows_of, *prev.shape))
        _, d_x, d_y = halve(np.zeros((prev.shape[0], 1), np.float32), dxs[-1], dys[-1])
        dxs.append(d_x)
        dys.append(d_y)
    return RasterLevels(tuple(hs), tuple(dxs), tuple(dys))


def window_far(levels: RasterLevels, backend: Backend, core: tuple[int, int, int, int],
               padded: tuple[int, int, int, int], spacing_m: float, range_px: float, azimuths_rad: np.ndarray,
               curvature: bool, refraction: float, near_px: int = NEAR_HALO_PX) -> FarField | None:
    """The far field of a window's core (block of its padded window) from the levels: level ℓ's
    horizons of the core's receivers beyond ``near_px · 2^(ℓ−1)`` pixels (``spacing_m`` each: the
    raster's finest), out to ``range_px``; None without levels."""
    r0, r1, c0, c1 = core
    pr0, _, pc0, _ = padded
    out = []
    for lev, (h, dx, dy) in enumerate(zip(levels.heights, levels.dx, levels.dy, strict=True), start=1):
        f = 1 << lev
        a_px = near_px * (1 << (lev - 1))
        if a_px >= range_px:
            break
        last = lev == len(levels.heights) or 2 * a_px >= range_px
        n, m = h.shape
        halo_c = math.ceil((range_px if last else 2 * a_px) / f) + 2
        br0, br1, bc0, bc1 = r0 // f, (r1 - 1) // f, c0 // f, (c1 - 1) // f
        R0, R1 = max(br0 - halo_c, 0), min(br1 + halo_c, n - 1)
        C0, C1 = max(bc0 - halo_c, 0), min(bc1 + halo_c, m - 1)
        grid = Grid.from_spacing(dx[R0:R1 + 1], dy[R0:R1 + 1], origin=(R0, C0),
                                 line_spacing=(float(np.mean(dx)), float(np.mean(dy))))
        region = (br0 - R0, br1 - R0 + 1, bc0 - C0, bc1 - C0 + 1)
        u, w = backend.far_field(h[R0:R1 + 1, C0:C1 + 1], grid, azimuths_rad, a_px * spacing_m, region, curvature,
                                 refraction)
        # a fine pixel r sits at coarse coordinate (r + 0.5)/f − 0.5; region row 0 is coarse row br0
        out.append(FarLevelField(np.asarray(u), np.asarray(w), (1.0 / f, (r0 + 0.5) / f - 0.5 - br0),
                                 (1.0 / f, (c0 + 0.5) / f - 0.5 - bc0)))
        if last:
            break
    if not out:
        return None
    return FarField(tuple(out), (r0 - pr0, r1 - r0, c0 - pc0, c1 - c0))
