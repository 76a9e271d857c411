"""Shading points on meshes above a DEM: SH visibility and ao from the terrain (offset marching)
and sphere blockers, always through :meth:`compute.runtime.backend.Backend.points`.

Two sources, one route: a layer of a tile store (HTTP, points in lon/lat/height,
:func:`shade_in_store`) and a DEM raster (CLI, a points file in the raster's CRS,
:func:`shade_in_raster`). Both report buried points the same way.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, Field

from terrashade.compute.blockers.points import below_terrain as _below
from terrashade.compute.geometry import Grid
from terrashade.compute.runtime.backend import Backend
from terrashade.service import facts
from terrashade.service.jobs.blockers import flatten
from terrashade.service.jobs.tiles import frame_grid, spheres_in_frame
from terrashade.tiles import grid, halo
from terrashade.tiles.errors import BadParameter, TileNotFound
from terrashade.tiles.store import TileStore

CONVENTIONS = ("vis: order-4 real SH (16, index l(l+1)+m, no Condon-Shortley phase, x east, y north, z up); "
               "ao: cosine-weighted visible fraction about the normal")


class PointIn(BaseModel):
    """A shading point on a mesh."""

    lon: float = Field(..., ge=facts.LON_RANGE[0], le=facts.LON_RANGE[1], description="degrees")
    lat: float = Field(..., ge=facts.LAT_RANGE[0], le=facts.LAT_RANGE[1], description="degrees")
    height_m: float = Field(..., ge=facts.HEIGHT_RANGE[0], le=facts.HEIGHT_RANGE[1], description="metres (DEM datum)")
    normal: list[float] = Field([0.0, 0.0, 1.0], min_length=3, max_length=3, description="[east, north, up]")


class PointsIn(BaseModel):
    """Shading points and options."""

    points: list[PointIn] = Field(..., min_length=1, max_length=facts.MAX_POINTS)
    blockers: bool = Field(True, description="include the layer's blockers")
    radius_m: float = Field(facts.RADIUS_M, gt=0, le=facts.MAX_POINTS_RADIUS_M,
                            description="terrain search radius, metres")
    directions: int = Field(facts.DIRECTIONS, ge=facts.DIRECTIONS_RANGE[0], le=facts.DIRECTIONS_RANGE[1],
                            description="horizon directions")


@dataclass(frozen=True)
class Shaded:
    """Points shaded: SH visibility ``(N, 16)``, ao ``(N,)`` and depth under the terrain ``(N,)``
    (metres, ≤ 0 above or off the raster)."""

    vis: np.ndarray
    ao: np.ndarray
    below: np.ndarray

    def warning(self, first: bool = False) -> str | None:
        """A note on the points buried deeper than :data:`facts.BELOW_TERRAIN_M`, or None."""
        deep = self.below > facts.BELOW_TERRAIN_M
        if not deep.any():
            return None
        where = f", first: point {int(np.argmax(deep))}" if first else ""
        return (f"{int(deep.sum())} point(s) lie more than {facts.BELOW_TERRAIN_M:g} m under the terrain (up to "
                f"{float(self.below.max()):.1f} m{where}): their vis and ao are those of a buried point")

    def rows(self) -> list[dict]:
        """One JSON object per point."""
        return [{"vis": [round(float(v), 7) for v in a], "ao": round(float(b), 7),
                 **({"below_terrain_m": round(float(d), 2)} if d > facts.BELOW_TERRAIN_M else {})}
                for a, b, d in zip(self.vis, self.ao, self.below, strict=True)]


def shade(backend: Backend, heights: np.ndarray, g: Grid, local: np.ndarray, normals: np.ndarray,
          spheres: np.ndarray | None, **kw: Any) -> Shaded:
    """Points ``(N, 3)`` in a window's local metres shaded over its heights."""
    vis, ao = backend.points(heights, g, local, normals, spheres, **kw)
    below = np.nan_to_num(_below(heights, g, local), nan=0.0)
    return Shaded(np.asarray(vis), np.asarray(ao), below)


@dataclass(frozen=True)
class RasterPoints:
    """Points of a points file shaded over a DEM raster: as given, and the spheres of the scene in
    the raster's pixels (for the warnings)."""

    given: list
    shaded: Shaded
    spheres: np.ndarray
    heights: np.ndarray


def shade_in_raster(backend: Backend, reader: Any, points_path: Path, scene_path: Path | None,
                    allow_external: bool = False, **kw: Any) -> RasterPoints:
    """The points of a points file (its CRS, default the raster's) over a whole DEM raster, with
    the blockers of a scene file (the CLI's ``terrashade points``)."""
    from terrashade.service.jobs.scenes import scene_spheres
    from terrashade.tiles.errors import UnsupportedDEM
    from terrashade.tiles.scene import load_points, spheres_local

    h = reader.read()
    if not np.isfinite(h).any():
        raise UnsupportedDEM(f"{reader.path}: every pixel is nodata")
    g = Grid.from_spacing(reader.dx, reader.dy)
    pix, normals, given = load_points(points_path, reader)
    pix_s = scene_spheres(scene_path, reader, allow_external) if scene_path is not None else np.zeros((0, 4))
    spheres = spheres_local(pix_s, g, (0, 0), h.shape) if scene_path is not None else None
    local = spheres_local(pix, g, (0, 0), h.shape)[:, :3]
    return RasterPoints(given, shade(backend, h, g, local, normals, spheres, **kw), pix_s, h)


def shade_in_store(store: TileStore, layer: str, doc: PointsIn, backend: Backend) -> dict:
    """The points of a request on a layer's finest zoom, with its blockers (the HTTP answer)."""
    lay = store.layer(layer)
    s = store.layer_summary(layer)
    if not s["tiles"]:
        raise TileNotFound(f"layer {layer!r} has no tiles")
    z = s["maxzoom"]
    lon = np.array([p.lon for p in doc.points])
    lat = np.array([p.lat for p in doc.points])
    ts = [grid.tile_for(a, b, z) for a, b in zip(lon, lat, strict=True)]
    xs, ys = [t[1] for t in ts], [t[2] for t in ts]
    nx, ny = max(xs) - min(xs) + 1, max(ys) - min(ys) + 1
    if nx * ny > facts.MAX_POINT_TILES:
        raise BadParameter(f"points: they spread over {nx} x {ny} zoom-{z} tiles; at most {facts.MAX_POINT_TILES} "
                           "per request")
    r = halo.halo_pixels(doc.radius_m, z, min(ys), lay.tile_size)
    w = halo.assemble(store.fetcher(layer), z, min(xs), min(ys), size=lay.tile_size, radius_px=r, nx=nx, ny=ny)
    pts = w.frame.to_local(lon, lat, np.array([p.height_m for p in doc.points]))
    nrm = np.array([p.normal for p in doc.points], dtype=np.float64)
    version = 0
    spheres = None
    if doc.blockers:
        version, bl = store.get_blockers(layer)
        flat = flatten(bl)
        spheres = spheres_in_frame(w.frame, flat) if flat else None
    res = shade(backend, w.heights, frame_grid(w.frame), pts, nrm, spheres, directions=doc.directions,
                radius_m=doc.radius_m)
    warning = res.warning()
    return {"layer": layer, "zoom": z, "blockers_version": version, "warnings": [warning] if warning else [],
            "conventions": CONVENTIONS, "points": res.rows(),
            "halo": {"complete": w.meta["complete"], "missing": w.meta["missing"]}}
