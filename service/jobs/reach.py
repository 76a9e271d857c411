"""How far a tile's horizons look, and the far field that carries them there (no web code here).

A tile's horizons come from two parts (compute/README.md, "The far field"):

* the **near field**: the tile's window at its own zoom, :data:`tiles.halo.NEAR_PX` pixels around
  it (or the whole range when shorter), exact hull sweeps at full resolution;
* the **far field**: each farther annulus from the zoom whose pixels are about 2/NEAR_PX of its
  distance (:func:`tiles.halo.far_plan`), read at that zoom's own resolution and swept with delayed
  insertion (:mod:`compute.horizon.farfield`); the horizons are the maximum of both.

The range defaults to the horizon of a 1° sun over the layer's relief (Earth curvature and refraction
included, :func:`compute.geometry.horizon_reach_m`): 120 km for 3 000 m of relief. Curvature is on
whenever the range passes :data:`service.facts.CURVATURE_FROM_M`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from terrashade.compute.geometry import Grid, horizon_reach_m
from terrashade.compute.horizon.farfield import FarField, FarLevelField
from terrashade.service import facts
from terrashade.tiles import halo
from terrashade.tiles.extent import layer_extent
from terrashade.tiles.grid import TileFrame
from terrashade.tiles.store import TileStore, window_box

if TYPE_CHECKING:
    from terrashade.compute.pipeline.terrain import TerrainParams
    from terrashade.compute.runtime.backend import Backend


@dataclass(frozen=True)
class Reach:
    """A tile's horizon range: the near window's halo and the far field's levels."""

    size: int
    near_px: int
    reach_px: int
    reach_m: float
    levels: tuple[halo.FarLevel, ...]
    curvature: bool

    def box(self, z: int, x: int, y: int) -> tuple[float, float, float, float]:
        """The EPSG:3857 box of everything the tile's horizons read (its inputs' versions): the range and
        the last level's margin of coarse pixels."""
        margin = 4 * self.levels[-1].factor if self.levels else 0
        return window_box(z, x, y, self.size, self.reach_px + margin)

    def near_box(self, z: int, x: int, y: int) -> tuple[float, float, float, float]:
        """The EPSG:3857 box of the near window."""
        return window_box(z, x, y, self.size, self.near_px)

    def work(self, directions: int) -> int:
        """Pixel-directions of a tile's horizons (a request's cost bound): the near window and every
        far level's window."""
        px = (self.size + 2 * self.near_px) ** 2 + sum(lv.frame.rows * lv.frame.cols for lv in self.levels)
        return px * directions

    def params(self, p: TerrainParams) -> TerrainParams:
        """The near field's terrain parameters: curvature on when the range calls for it."""
        return replace(p, curvature=True) if self.curvature and not p.curvature else p

    @property
    def key(self) -> list:
        """What of the reach a cache key must hold."""
        return [self.near_px, self.reach_px, self.curvature, [lv.frame.z for lv in self.levels]]


def default_radius_m(relief_m: float, refraction: float) -> float:
    """The range when a request names none: the horizon of a :data:`facts.REACH_SUN_ELEVATION_DEG` sun
    over ``relief_m``, at most :data:`facts.MAX_REACH_M`."""
    return min(horizon_reach_m(relief_m, facts.REACH_SUN_ELEVATION_DEG, refraction), facts.MAX_REACH_M)


def reach(store: TileStore, layer: str, z: int, x: int, y: int, radius_m: float | None, params: TerrainParams,
          near_px: int = halo.NEAR_PX) -> Reach:
    """The reach of tile z/x/y of a layer for a range (None: :func:`default_radius_m` of the layer)."""
    size = store.layer(layer).tile_size
    ext = layer_extent(store, layer)
    minzoom = z if ext is None else min(ext.minzoom, z)
    s = halo.min_spacing(z, y, size)
    r_m = default_radius_m(ext.relief if ext is not None else 0.0, params.refraction) if radius_m is None \
        else float(radius_m)
    r_px = max(halo.reach_pixels(max(r_m, s), z, y, size), 1)
    if ext is not None and z <= minzoom:  # no coarser zoom: the near field takes the range, to the data's edge
        r0, r1, c0, c1 = ext.pixel_box(z, size, ext.bounds)
        r_px = min(r_px, max(y * size - r0, r1 - (y + 1) * size, x * size - c0, c1 - (x + 1) * size, 0) + 2)
    return plan(z, x, y, size, r_px, params, minzoom=minzoom, near_px=near_px,
                data_box=None if ext is None else (lambda zc: ext.pixel_box(zc, size)))


def plan(z: int, x: int, y: int, size: int, reach_px: int, params: TerrainParams, *, minzoom: int, nx: int = 1,
         ny: int = 1, near_px: int = halo.NEAR_PX,
         data_box: Callable[[int], tuple[int, int, int, int] | None] | None = None) -> Reach:
    """The reach of a block of ``nx`` × ``ny`` tiles from x, y out to ``reach_px`` zoom-z pixels, its far
    field read from the zooms down to ``minzoom`` (``z``: none, the near window takes the range): the one
    planner of tiles (:func:`reach`) and batch metatiles (:mod:`service.jobs.batch`)."""
    s = halo.min_spacing(z, y, size, ny)
    r_px = reach_px
    near = halo.near_pixels(r_px, near_px) if z > minzoom else min(r_px, halo.MAX_HALO_PX)
    levels = halo.far_plan(z, x, y, size, near_px=near, reach_px=r_px, nx=nx, ny=ny, minzoom=minzoom,
                           data_box=data_box)
    if levels:
        last = levels[-1]
        outer = max(last.region[0], last.frame.rows - last.region[1], last.region[2], last.frame.cols - last.region[3])
        r_px = min(r_px, (outer - 2) * last.factor) if outer > 2 else r_px
    else:
        r_px = near
    return Reach(size, near, r_px, r_px * s, tuple(levels), r_px * s > facts.CURVATURE_FROM_M or params.curvature)


def far_slopes(levels: tuple[halo.FarLevel, ...] | list[halo.FarLevel], heights_of: Callable[[TileFrame], np.ndarray],
               block: tuple[int, int, int, int], at: tuple[int, int], backend: Backend, azimuths_deg: np.ndarray,
               refraction: float) -> FarField | None:
    """The far field of a block of zoom-z pixels (``block``: global first row, rows, first column,
    columns; ``at``: where the block's first pixel sits in the raster it lifts), from each level's
    heights (``heights_of(frame)``); None without data."""
    g_row0, rows, g_col0, cols = block
    azr = np.radians(np.asarray(azimuths_deg, dtype=np.float64))
    out = []
    for lev in levels:
        hc = heights_of(lev.frame)
        if not np.isfinite(hc).any():
            continue
        f = lev.frame
        g = Grid.from_spacing(f.dx, f.dy, origin=f.origin, line_spacing=f.line_spacing)
        u, w = backend.far_field(hc, g, azr, lev.min_dist_m, lev.region, True, refraction)
        row_map, col_map = lev.maps(g_row0, g_col0)
        out.append(FarLevelField(np.asarray(u, np.float32), np.asarray(w, np.float32), row_map, col_map))
    return FarField(tuple(out), (at[0], rows, at[1], cols)) if out else None


def far_field(store: TileStore, layer: str, z: int, x: int, y: int, rch: Reach, h: halo.Halo, backend: Backend,
              azimuths_deg: np.ndarray, refraction: float) -> FarField | None:
    """The far field of a tile's window ``h`` from the layer's coarser zooms, or None without far levels."""
    if not rch.levels:
        return None
    fetch = store.fetcher(layer)
    size = rch.size
    return far_slopes(rch.levels, lambda f: halo.assemble_frame(fetch, f), (y * size, size, x * size, size),
                      (h.inner[0].start or 0, h.inner[1].start or 0), backend, azimuths_deg, refraction)


def sky_azimuths(directions: int) -> np.ndarray:
    """Compass degrees of the sky's directions (as the sweeps take them)."""
    return 360.0 * np.arange(directions) / directions


def reach_note(rch: Reach) -> dict:
    """What a tile's meta says of its reach."""
    return {"near_px": rch.near_px, "reach_m": round(rch.reach_m, 1),
            "far_zooms": [lv.frame.z for lv in rch.levels], "curvature": rch.curvature}

