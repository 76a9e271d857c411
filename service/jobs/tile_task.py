"""The tile job and the tile task: what to shade, and one tile of one request resolved once.

A :class:`TileJob` says what to shade (product, terrain parameters, lighting, material, range,
format) and hashes into the cache keys; a :class:`TileTask` is one tile of one request, built once by
:func:`tile_task` from store look-ups only (address, job, reach, input versions, the spheres that can
change it, the key) and passed down to every step of :mod:`service.jobs.tiles`.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field

import numpy as np

from terrashade.compute.errors import InvalidParameter
from terrashade.compute.pipeline.terrain import TerrainParams
from terrashade.compute.runtime.backend import Backend
from terrashade.compute.shading.lighting import Lighting
from terrashade.compute.shading.shade import Material
from terrashade.compute.shading.sun import SunPosition
from terrashade.service import facts
from terrashade.service.jobs import code_version
from terrashade.service.jobs.blocker_sets import scene_spheres
from terrashade.service.jobs.reach import Reach, reach as tile_reach
from terrashade.service.jobs.shadows import relevant_spheres
from terrashade.tiles import grid
from terrashade.tiles.store import TileStore, params_hash, result_key


@dataclass
class TileJob:
    """What to shade: product, terrain parameters, lighting and material (render products), radius."""

    product: str
    params: TerrainParams = field(default_factory=TerrainParams)
    lighting: Lighting | None = None
    material: Material | None = None
    radius_m: float | None = None
    """The horizon range, metres; None: to the horizon of a low sun over the layer (:mod:`service.jobs.reach`)."""
    near_rings: int = 1
    fmt: str | None = None
    exposure: float = 0.0
    describe: dict = field(default_factory=dict)
    """Canonical parameters for the cache key (the caller's request, with defaults filled in)."""

    def __post_init__(self) -> None:
        formats = self.spec.formats
        if self.spec.lit and (self.lighting is None or self.material is None):
            raise InvalidParameter(f"the {self.product} product needs lighting and a material")
        self.fmt = (self.fmt or formats[0]).lower()
        if self.fmt not in formats:
            raise InvalidParameter(f"{self.product} tiles are encoded as {', '.join(formats)}, not {self.fmt}")
        if self.radius_m is not None and not (math.isfinite(self.radius_m) and self.radius_m > 0):
            raise InvalidParameter(f"radius must be a positive number of metres, got {self.radius_m}")

    @property
    def spec(self) -> facts.TileProduct:
        """The product's row of :data:`service.facts.TILES`."""
        return facts.tile_product(self.product)

    @property
    def terrain_hash(self) -> str:
        """Hash of what decides the height-field log-SH of a tile (the HF cache key)."""
        p = self.params
        return params_hash({"radius_m": self.radius_m, "near_rings": self.near_rings, "code": code_version(),
                            "terrain": [p.directions, p.horizon, p.radius_m, p.curvature, p.refraction, p.eps,
                                        p.march], "backend": self.describe.get("backend")})

    @property
    def bands_hash(self) -> str:
        """Hash of what decides the tile's float bands without blockers (before encoding)."""
        return params_hash({"product": self.product, "terrain": self.terrain_hash,
                            "vis_domain": self.params.vis_domain, **self.describe})

    @property
    def phash(self) -> str:
        """Hash of everything but the inputs that decides the result."""
        return params_hash({"product": self.product, "fmt": self.fmt, "exposure": self.exposure,
                            "terrain": self.terrain_hash, "vis_domain": self.params.vis_domain, **self.describe})

    @property
    def carries_normals(self) -> bool:
        """Packed transfer tiles: the client's layout carries the normals after the 16 bands."""
        return self.spec.normals and self.spec.packs(self.fmt)

    @property
    def sun(self) -> SunPosition | None:
        """The directional sun whose blocker shadows this job shades (a ``SunPosition``), or None."""
        if not self.spec.sun_shadow or self.lighting is None:
            return None
        light = self.lighting.resolved()
        return light.sun if light.directional_sun else None


def backend_id(backend: Backend | None) -> str:
    """The backend and device results are computed on (part of every cache key)."""
    return f"{getattr(backend, 'name', None)}:{getattr(backend, 'device', None)}"


def default_directions(product: str, sky_directions: int) -> int:
    """Directions of a tile job that names none: its product's own default (horizon tiles: the client's
    sun test, :data:`service.facts.HORIZON_DIRECTIONS`), else the sky's (settings or CLI)."""
    return facts.tile_product(product).directions or sky_directions


@dataclass(frozen=True)
class TileTask:
    """One tile of one request, resolved once and passed down (rio-tiler's ``Reader.tile`` is the
    model): the address, the job, its reach, the input versions, the spheres that can change the tile
    and the cache key they make. Every step below takes the task; none re-derives the reach or re-reads
    the versions. Built by :func:`tile_task` from store look-ups only, nothing shaded (an HTTP ETag is
    answered from it)."""

    store: TileStore
    layer: str
    z: int
    x: int
    y: int
    job: TileJob
    reach: Reach
    scene: str | None
    key: str
    inputs: dict
    """The input versions in the key: the window's DEM version, the blockers' digest, the reach."""
    box: tuple
    """The EPSG:3857 box of everything the tile's horizons read."""
    spheres: list[dict]
    """The spheres that can change this tile (exactly those the render uses)."""
    scene_version: int

    @property
    def tile(self) -> tuple[int, int, int]:
        """``(z, x, y)``."""
        return self.z, self.x, self.y

    @property
    def dem_version(self) -> int:
        """The DEM version of the window (every per-tile array is cached under it)."""
        return int(self.inputs["dem"])

    @property
    def size(self) -> int:
        """Tile size, pixels."""
        return self.reach.size


def tile_task(store: TileStore, layer: str, z: int, x: int, y: int, job: TileJob,
              scene: str | None = None, *, reach: Reach | None = None) -> TileTask:
    """The task of tile z/x/y of a layer for a job, with the blockers of ``scene`` if given. Blockers
    enter the key by content: a digest of the spheres that can change this tile (sky reach over the
    window, sun shadow for the job's sun), so an edit anywhere else keeps the key, and a tile no sphere
    reaches has the key it has without blockers. ``reach``: the tile's, when the caller has it."""
    z, x, y = grid.check_tile(z, x, y)
    rch = reach or tile_reach(store, layer, z, x, y, job.radius_m, job.params)
    box = rch.box(z, x, y)
    inputs: dict = {"dem": store.dem_version(layer, box, max_zoom=z), "blockers": 0, "reach": rch.key}
    ss = scene_spheres(store, scene) if job.spec.blockers != "none" else None  # (horizons: the terrain alone)
    spheres: list[dict] = []
    if ss is not None and len(ss.lonlat):
        sun = job.sun
        ground = store.dem_range(layer, z, x, y) if sun is not None else (0.0, 0.0)
        mask = relevant_spheres(ss, rch.near_box(z, x, y), grid.xy_bounds(z, x, y), ground, sun)
        if mask.any():
            inputs["blockers"] = hashlib.sha256(np.ascontiguousarray(ss.lonlat[mask]).tobytes()).hexdigest()[:32]
            spheres = ss.dicts(mask)
    key = result_key(layer, z, x, y, job.product, job.phash, {**inputs, "store": store.identity}, code_version())
    return TileTask(store, layer, z, x, y, job, rch, scene, key, inputs, box, spheres,
                    0 if ss is None else ss.version)
