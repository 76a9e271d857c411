"""Where blockers can change tiles: the sky reach of spheres and the sun shadows they cast, as
EPSG:3857 boxes and per-tile masks (conservative, so a cached tile never misses a shadow).

Pure geometry over placed spheres ``{lon, lat, height_m, radius_m}``; used by the cache keys of
:mod:`service.jobs.tiles` and by the invalidation of :mod:`service.jobs.blockers`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from terrashade.compute.blockers.spheres import SIN_MIN
from terrashade.compute.shading.sun import SunPosition
from terrashade.tiles import grid
from terrashade.tiles.store import sphere_box


def blocker_reach_m(radius_m: float) -> float:
    """How far from its centre a sphere of ``radius_m`` darkens the sky (``compute.blockers.spheres.SIN_MIN``)."""
    return float(radius_m) / SIN_MIN


def blocker_footprints(spheres: list[dict]) -> list[tuple[float, float, float, float]]:
    """EPSG:3857 boxes of the ground each sphere ``{lon, lat, height_m, radius_m}`` darkens the sky of."""
    return [sphere_box(float(b["lon"]), float(b["lat"]), blocker_reach_m(b["radius_m"])) for b in spheres]


@dataclass(frozen=True)
class SceneSpheres:
    """Every sphere of one version of a scene, placed: ``(N, 4)`` lon, lat, height_m, radius_m and
    the EPSG:3857 centres."""

    version: int
    lonlat: np.ndarray
    mx: np.ndarray
    my: np.ndarray

    @classmethod
    def of(cls, version: int, spheres: list[dict]) -> SceneSpheres:
        """Placed spheres ``{lon, lat, height_m, radius_m}`` with their Mercator centres."""
        a = np.array([[b["lon"], b["lat"], b["height_m"], b["radius_m"]] for b in spheres],
                     dtype=np.float64).reshape(-1, 4)
        my = grid.EARTH_A * np.log(np.tan(0.25 * math.pi + 0.5 * np.radians(np.clip(a[:, 1], -89.9, 89.9))))
        return cls(version, a, grid.EARTH_A * np.radians(a[:, 0]), my)

    def dicts(self, mask: np.ndarray) -> list[dict]:
        """The selected spheres as ``{lon, lat, height_m, radius_m}``."""
        return [{"lon": a, "lat": b, "height_m": c, "radius_m": d} for a, b, c, d in self.lonlat[mask].tolist()]


def _segment_hits_box(x0: np.ndarray, y0: np.ndarray, x1: np.ndarray, y1: np.ndarray,
                      box: tuple[np.ndarray, ...]) -> np.ndarray:
    """Whether each segment (x0, y0)–(x1, y1) meets its box ``(minx, miny, maxx, maxy)`` (Liang–Barsky)."""
    dx, dy = x1 - x0, y1 - y0
    lo, hi = np.zeros_like(x0), np.ones_like(x0)
    ok = np.ones(x0.shape, dtype=bool)
    for p, q in ((-dx, x0 - box[0]), (dx, box[2] - x0), (-dy, y0 - box[1]), (dy, box[3] - y0)):
        par = p == 0
        ok &= ~(par & (q < 0))
        with np.errstate(divide="ignore", invalid="ignore"):
            r = np.where(par, 0.0, q / np.where(par, 1.0, p))
        lo = np.where(~par & (p < 0), np.maximum(lo, r), lo)
        hi = np.where(~par & (p > 0), np.minimum(hi, r), hi)
    return ok & (lo <= hi)


def _shadow_segments(ss: SceneSpheres, tile_lat: float | None, ground: tuple[float, float],
                     sun: SunPosition, mx: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
    """``(x0, y0, x1, y1, pad, casts)``: per sphere, the EPSG:3857 segment its shadow centres sweep
    over ground heights ``ground`` and the sun's disc, the distance around it the shadow can reach,
    and whether it casts onto that ground at all."""
    az = math.radians(sun.azimuth_deg)
    rs = sun.angular_radius_deg
    el_lo = math.radians(max(sun.elevation_deg - rs, 0.01))
    el_hi = math.radians(min(sun.elevation_deg + rs, 89.9))
    gmin, gmax = ground
    h, r = ss.lonlat[:, 2], ss.lonlat[:, 3]
    d0 = np.maximum(h - r - gmax, 0.0) / math.tan(el_hi)
    d1 = np.maximum(h + r - gmin, 0.0) / math.tan(el_lo)
    rho = r / math.sin(el_lo) + d1 * (math.tan(math.radians(1.1 * rs)) + 0.02) + 50.0
    lat = np.abs(ss.lonlat[:, 1])
    far = np.maximum(lat, tile_lat) if tile_lat is not None else lat + np.degrees(d1 / 6.3e6)
    near = np.minimum(lat, tile_lat) if tile_lat is not None else np.maximum(lat - np.degrees(d1 / 6.3e6), 0.0)
    k_far = 1.0 / np.cos(np.radians(np.minimum(far + 1.0, 89.0)))
    k_near = 1.0 / np.cos(np.radians(np.minimum(near, 89.0)))
    ux, uy = -math.sin(az), -math.cos(az)  # away from the sun
    x = ss.mx if mx is None else mx
    # below the horizon a ray can rise from low ground to a sphere under the lowest tile ground
    casts = h + r > gmin if sun.elevation_deg - rs > 0 else np.ones(h.shape, dtype=bool)
    return (x + ux * d0 * k_near, ss.my + uy * d0 * k_near, x + ux * d1 * k_far, ss.my + uy * d1 * k_far,
            rho * k_far, casts)


def sun_shadow_reaches(ss: SceneSpheres, tile: tuple, ground: tuple[float, float], sun: SunPosition) -> np.ndarray:
    """Which spheres can throw a sun shadow onto a tile (EPSG:3857 box) whose heights lie in
    ``ground`` (min, max metres), for a sun (azimuth, elevation, disc radius): conservative, so a
    cached tile never misses a shadow.

    A sphere's shadow on ground of height g is centred ``(h − g) / tan e`` away from it, opposite
    the sun; over the tile's heights and the sun's disc the centres sweep a segment, and the
    shadow lies within ``r / sin e`` (plus the disc's spread and 2 % for the projection) of it.
    Ground metres become Mercator ones by the larger scale of the sphere's and the tile's latitude.
    """
    tile_lat = abs(float(np.degrees(2.0 * np.arctan(np.exp(0.5 * (tile[1] + tile[3]) / grid.EARTH_A)) - 0.5 * math.pi)))
    x0, y0, x1, y1, pad, casts = _shadow_segments(ss, tile_lat, ground, sun, _wrapped_x(ss.mx, tile))
    box = (tile[0] - pad, tile[1] - pad, tile[2] + pad, tile[3] + pad)
    return casts & _segment_hits_box(x0, y0, x1, y1, box)


def shadow_boxes(spheres: list[dict], azimuth_deg: float, elevation_deg: float,
                 ground: tuple[float, float] = (-500.0, 9000.0)) -> list[tuple[float, float, float, float]]:
    """EPSG:3857 boxes where the sun shadows of spheres ``{lon, lat, height_m, radius_m}`` can fall
    on ground of heights ``ground`` (conservative, as :func:`sun_shadow_reaches`)."""
    if not spheres or elevation_deg <= -1.0:
        return []
    sun = SunPosition(azimuth_deg, max(min(elevation_deg, 90.0), -90.0))
    x0, y0, x1, y1, pad, above = _shadow_segments(SceneSpheres.of(0, spheres), None, ground, sun)
    return [(min(p, q) - d, min(u, v) - d, max(p, q) + d, max(u, v) + d)
            for p, u, q, v, d, ok in zip(x0, y0, x1, y1, pad, above, strict=True) if ok]


def relevant_spheres(ss: SceneSpheres, window_box_: tuple, tile: tuple, ground: tuple[float, float],
                     sun: SunPosition | None = None) -> np.ndarray:
    """Which spheres can change a tile: those whose sky reach meets the tile's window, and (with a
    directional sun) those whose sun shadow can fall on the tile."""
    lat = np.radians(ss.lonlat[:, 1])
    pad = ss.lonlat[:, 3] / SIN_MIN / np.maximum(np.cos(lat), 1e-6) * 1.01
    mx = _wrapped_x(ss.mx, tile)
    sky = ((mx - pad < window_box_[2]) & (mx + pad > window_box_[0]) & (ss.my - pad < window_box_[3])
           & (ss.my + pad > window_box_[1]))
    if sun is None:
        return sky
    return sky | sun_shadow_reaches(ss, tile, ground, sun)


def _wrapped_x(mx: np.ndarray, tile: tuple) -> np.ndarray:
    """Mercator x of sphere centres taken across the antimeridian to the tile's side (within half the
    world of the tile's centre), as the tile frames place them."""
    c = 0.5 * (tile[0] + tile[2])
    w = 2.0 * grid.ORIGIN_SHIFT
    return c + np.mod(mx - c + 0.5 * w, w) - 0.5 * w
