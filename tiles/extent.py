"""Where a layer's data really is: the lon/lat box of its valid (non-NaN) heights at its finest zoom.

A layer's tile cover (:meth:`tiles.store.TileStore.layer_summary`) is the union of whole tile boxes,
which the coarsest zoom dominates: a raster ingested at zooms 10-12 covers 2 × 2 tiles at z10, so
its cover spans 8 × 8 tiles at z12 where only the tiles the data touches exist. Clients that read a
TileJSON's ``bounds`` ask for every tile inside; :func:`layer_extent` gives them the data's own box.

Cheap: of the finest zoom's tiles only those that can move an edge are decoded (tiles sorted by
their outer edge on each side, stopping at the first that cannot beat the edge found so far: about
one ring of tiles), and the result is kept per layer version (any DEM write or delete of the layer
takes a new version, so a kept extent is never stale).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from terrashade.tiles import grid
from terrashade.tiles.lru import Lru
from terrashade.tiles.store import TileStore

PixelBox = tuple[int, int, int, int]
"""``(col0, row0, col1, row1)``: global pixels of one zoom, ends exclusive."""


@dataclass(frozen=True)
class LayerExtent:
    """What a layer covers: its live tiles' zooms and count, the tile cover and the data's box."""

    tiles: int
    minzoom: int
    maxzoom: int
    bounds: tuple[float, float, float, float]
    """``(west, south, east, north)`` of the valid heights at ``maxzoom`` (degrees, rounded outwards
    to 1e-6°); the tile cover when no tile there holds a valid height."""
    cover: tuple[float, float, float, float]
    """The union of the live tiles' boxes, every zoom."""
    version: int
    """The layer's DEM version (its newest write, deletes included) the extent was computed at."""
    heights: tuple[float, float] | None = None
    """``(lowest, highest)`` height of the live tiles, metres (None: no data)."""

    @property
    def relief(self) -> float:
        """Highest minus lowest height of the layer, metres (0 without data)."""
        return 0.0 if self.heights is None else max(self.heights[1] - self.heights[0], 0.0)

    def pixel_box(self, z: int, size: int, box: tuple[float, float, float, float] | None = None
                  ) -> tuple[int, int, int, int]:
        """A lon/lat box (default the tile cover, every zoom's: no zoom holds data outside it) as global
        pixels of zoom z, ``(row0, row1, col0, col1)`` inclusive."""
        w, s, e, n = self.cover if box is None else box
        (r0, r1), (c0, c1) = grid.lonlat_to_global_pixel(z, np.array([w, e]), np.array([n, s]), size)
        return (math.floor(r0), math.ceil(r1) - 1, math.floor(c0), math.ceil(c1) - 1)


def valid_pixel_box(heights: np.ndarray | None) -> PixelBox | None:
    """The box of a tile's finite heights in its own pixels (None when it has none)."""
    if heights is None:
        return None
    ok = np.isfinite(heights)
    rows, cols = np.flatnonzero(ok.any(axis=1)), np.flatnonzero(ok.any(axis=0))
    if not rows.size:
        return None
    return (int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1)


def data_pixel_box(tiles: list[tuple[int, int]], size: int,
                   box_of: Callable[[int, int], PixelBox | None]) -> PixelBox | None:
    """The global pixel box of the valid heights of tiles ``(x, y)`` of one zoom; ``box_of(x, y)``
    (a tile's own :func:`valid_pixel_box`) is called only for tiles that can move an edge, once each."""
    memo: dict[tuple[int, int], PixelBox | None] = {}

    def global_box(t: tuple[int, int]) -> PixelBox | None:
        if t not in memo:
            b = box_of(*t)
            memo[t] = None if b is None else (t[0] * size + b[0], t[1] * size + b[1], t[0] * size + b[2],
                                              t[1] * size + b[3])
        return memo[t]

    out: list[int] = []
    for i, axis, far in ((0, 0, 0), (1, 1, 0), (2, 0, 1), (3, 1, 1)):  # west, north, east, south
        sign = -1 if far else 1  # every side as a minimum: the east and south edges negated

        def edge(t: tuple[int, int], axis: int = axis, far: int = far, sign: int = sign) -> int:
            return sign * (t[axis] + far) * size  # the best this tile could give on this side

        best: int | None = None
        for t in sorted(tiles, key=edge):
            if best is not None and edge(t) >= best:
                break
            b = global_box(t)
            if b is not None and (best is None or sign * b[i] < best):
                best = sign * b[i]
        if best is None:
            return None  # no valid height anywhere
        out.append(sign * best)
    return (out[0], out[1], out[2], out[3])


def _lonlat_box(z: int, size: int, box: PixelBox) -> tuple[float, float, float, float]:
    c0, r0, c1, r1 = box
    w, e = (float(v) for v in grid.col_longitude(z, np.array([c0, c1]), size))
    n, s = (float(v) for v in grid.row_latitude(z, np.array([r0, r1]), size))
    return (math.floor(w * 1e6) / 1e6, math.floor(s * 1e6) / 1e6, math.ceil(e * 1e6) / 1e6, math.ceil(n * 1e6) / 1e6)


def _computed(store: TileStore, layer: str, version: int) -> LayerExtent | None:
    s = store.layer_summary(layer)
    if not s["tiles"]:
        return None
    z, size = int(s["maxzoom"]), store.layer(layer).tile_size
    tiles = [(x, y) for _, x, y in store.dem_tiles(layer, z)]
    box = data_pixel_box(tiles, size, lambda x, y: valid_pixel_box(store.dem_heights(layer, z, x, y)))
    w, so, e, n = (float(v) for v in s["bounds"])
    bounds = _lonlat_box(z, size, box) if box is not None else (w, so, e, n)
    hs = s.get("heights")
    return LayerExtent(int(s["tiles"]), int(s["minzoom"]), z, bounds, (w, so, e, n), version,
                       None if hs is None else (float(hs[0]), float(hs[1])))


_KEPT: Lru[tuple[str, str, str, int], LayerExtent] = Lru(256)
"""Layer extents, by store and layer version."""


def layer_extent(store: TileStore, layer: str) -> LayerExtent | None:
    """A layer's extent (None when it has no live tile), computed once per layer version."""
    store.layer(layer)  # TileNotFound for no layer
    version = store.layer_version(layer)
    key = (store.identity, store.location, layer, version)
    kept = _KEPT.get(key)
    if kept is not None:
        return kept
    got = _computed(store, layer, version)  # (two threads may both compute it once)
    if got is not None:
        _KEPT.put(key, got)
    return got
