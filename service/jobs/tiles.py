"""Shading jobs on DEM tiles: store → halo → compute → encoded tile (no web code here).

This is where :mod:`tiles` and :mod:`compute` meet. A job shades one WebMercatorQuad tile from
the DEM layer of a :class:`tiles.store.TileStore`: the halo of the march radius is assembled
(:func:`tiles.halo.assemble`), placed in metres by its :class:`tiles.grid.TileFrame` (geodesic
per-row spacing, sweep lines shared by every tile of the zoom), shaded, cropped to the tile and
encoded. Results are cached in the store under :func:`tiles.store.result_key`, with the window's
effective input versions, so an unchanged neighbourhood is never shaded twice.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from compute.backend import Backend
from compute.errors import InvalidParameter
from compute.farfield import FarField
from compute.geometry import Grid
from compute.lighting import Lighting
from compute.shading import Material
from compute.sun import SunPosition
from compute.terrain import TerrainParams
from service import facts
from service.jobs import code_version
from service.jobs.blocker_sets import scene_spheres
from service.jobs.encoding import encode
from service.jobs.reach import Reach, far_field, reach, reach_note, sky_azimuths
from service.jobs.shadows import relevant_spheres
from tiles import grid, halo
from tiles.store import TileStore, params_hash, result_key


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


def job_reach(store: TileStore, layer: str, z: int, x: int, y: int, job: TileJob) -> Reach:
    """The near window and far field of a job's tile (:func:`service.jobs.reach.reach`)."""
    return reach(store, layer, z, x, y, job.radius_m, job.params)


def window(store: TileStore, layer: str, z: int, x: int, y: int, job: TileJob) -> halo.Halo:
    """The assembled near window of a tile for a job."""
    rch = job_reach(store, layer, z, x, y, job)
    return halo.assemble(store.fetcher(layer), z, x, y, size=rch.size, radius_px=rch.near_px,
                         near_rings=job.near_rings)


@dataclass(frozen=True)
class Window:
    """A tile's near window, its far field for the sky's directions and the sun's, and the terrain
    parameters its reach takes (curvature)."""

    halo: halo.Halo
    far: FarField | None
    sun_far: FarField | None
    params: TerrainParams
    reach: Reach


def window_far(store: TileStore, layer: str, z: int, x: int, y: int, job: TileJob, backend: Backend, *,
               sky: bool = True, sun: bool = True) -> Window:
    """The near window of a tile with the far field of its sky (``sky``) and of the job's sun (``sun``)."""
    rch = job_reach(store, layer, z, x, y, job)
    h = halo.assemble(store.fetcher(layer), z, x, y, size=rch.size, radius_px=rch.near_px,
                      near_rings=job.near_rings)
    p = rch.params(job.params)
    azs = list(sky_azimuths(p.directions)) if sky else []
    sun_pos = job.sun if sun else None
    if sun_pos is not None:
        azs.append(sun_pos.azimuth_deg)
    far = far_field(store, layer, z, x, y, rch, h, backend, np.array(azs), p.refraction) if azs else None
    sky_far = far.select(slice(0, p.directions)) if far is not None and sky else None
    sun_far = far.select(slice(len(azs) - 1, len(azs))) if far is not None and sun_pos is not None else None
    return Window(h, sky_far, sun_far, p, rch)


def frame_grid(f: grid.TileFrame) -> Grid:
    """The compute grid of a tile frame."""
    return Grid.from_spacing(f.dx, f.dy, origin=f.origin, line_spacing=f.line_spacing)


def shade_window(h: halo.Halo, job: TileJob, backend: Backend, spheres: np.ndarray | None = None, *,
                 far: FarField | None = None, sun_far: FarField | None = None,
                 params: TerrainParams | None = None) -> np.ndarray:
    """Linear bands of the block inside an assembled window, ``(bands, rows, cols)`` float32;
    ``spheres`` ``[x, y, z, r]`` in the window's frame (:func:`spheres_in_frame`); ``far`` and
    ``sun_far`` the window's far field (:func:`window_far`), ``params`` the job's by default."""
    g = frame_grid(h.frame)
    p = params or job.params
    if job.spec.lit:
        assert job.lighting is not None and job.material is not None
        out = backend.render(h.heights, g, job.product, p, job.lighting, job.material, spheres, far=far,
                             sun_far=sun_far)
    else:  # (horizon tiles: exact sweeps, like the sun's, whatever params say)
        if job.spec.horizon != "auto":
            p = replace(p, horizon=job.spec.horizon)
        out = backend.terrain(h.heights, g, job.product, p, None, spheres, far=far)
    return np.ascontiguousarray(h.crop(np.asarray(out, dtype=np.float32)))


def shade_far(w: Window, job: TileJob, backend: Backend) -> np.ndarray:
    """:func:`shade_window` of a :class:`Window` (its far field and parameters)."""
    return shade_window(w.halo, job, backend, far=w.far, sun_far=w.sun_far, params=w.params)


@dataclass(frozen=True)
class KeyedTile:
    """A tile's cache key and what it was computed from: input versions, window box, the spheres
    that can change it (exactly those the render uses) and the scene version they came from."""

    key: str
    inputs: dict
    box: tuple
    spheres: list[dict]
    scene_version: int


def keyed(store: TileStore, layer: str, z: int, x: int, y: int, job: TileJob,
          scene: str | None = None) -> KeyedTile:
    """The cache key of a tile: store look-ups only, nothing shaded (an HTTP ETag is answered from
    it). Blockers enter by content: a digest of the spheres that can change this tile (sky reach
    over the window, sun shadow for the job's sun), so an edit anywhere else keeps the key, and a
    tile no sphere reaches has the key it has without blockers."""
    rch = job_reach(store, layer, z, x, y, job)
    box = rch.box(z, x, y)
    inputs: dict = {"dem": store.dem_version(layer, box, max_zoom=z), "blockers": 0, "reach": rch.key}
    ss = scene_spheres(store, scene) if job.spec.blockers != "none" else None  # (horizons: the terrain alone)
    spheres: list[dict] = []
    if ss is not None and len(ss.lonlat):
        sun = job.sun
        ground = store.dem_range(layer, z, x, y) if sun is not None else (0.0, 0.0)
        mask = relevant_spheres(ss, rch.near_box(z, x, y), grid.xy_bounds(z, x, y), ground, sun)
        if mask.any():
            import hashlib

            inputs["blockers"] = hashlib.sha256(np.ascontiguousarray(ss.lonlat[mask]).tobytes()).hexdigest()[:32]
            spheres = ss.dicts(mask)
    key = result_key(layer, z, x, y, job.product, job.phash, {**inputs, "store": store.identity}, code_version())
    return KeyedTile(key, inputs, box, spheres, 0 if ss is None else ss.version)


def spheres_in_frame(f: grid.TileFrame, spheres: list[dict]) -> np.ndarray:
    """``(N, 4)`` ``[x, y, z, r]`` of spheres ``{lon, lat, height_m, radius_m}`` in a frame's metres."""
    if not spheres:
        return np.zeros((0, 4))
    a = np.array([[b["lon"], b["lat"], b["height_m"], b["radius_m"]] for b in spheres], dtype=np.float64)
    return np.concatenate([f.to_local(a[:, 0], a[:, 1], a[:, 2]), a[:, 3:4]], axis=1)


def hf_logsh(store: TileStore, layer: str, z: int, x: int, y: int, job: TileJob, backend: Backend) -> np.ndarray:
    """The tile's height-field log-SH ``(16, size, size)``, from the store's cache when its window's
    DEM is unchanged (else shaded over the halo and cached)."""
    def make() -> np.ndarray:
        w = window_far(store, layer, z, x, y, job, backend, sun=False)
        out = backend.terrain(w.halo.heights, frame_grid(w.halo.frame), "logvis", w.params, far=w.far)
        return w.halo.crop(np.asarray(out, dtype=np.float32))

    return _cached_array(store, layer, z, x, y, job, "hf", make)


def _cached_array(store: TileStore, layer: str, z: int, x: int, y: int, job: TileJob, tag: str,
                  make: Callable[[], np.ndarray]) -> np.ndarray:
    """A per-tile float array cached in the store under ``tag`` per DEM version of the window."""
    rch = job_reach(store, layer, z, x, y, job)
    version = store.dem_version(layer, rch.box(z, x, y), max_zoom=z)
    tag = params_hash({"tag": tag, "terrain": job.terrain_hash, "reach": rch.key})
    got = store.get_array(layer, z, x, y, tag, version)
    if got is not None:
        return got
    a = np.ascontiguousarray(make(), dtype=np.float32)
    store.put_array(layer, z, x, y, tag, version, a)
    return a


def terrain_bands(store: TileStore, layer: str, z: int, x: int, y: int, job: TileJob, backend: Backend) -> np.ndarray:
    """The tile's float bands without blockers (exactly what the tile is without them), cached in
    the store per DEM version of the window."""
    return _cached_array(store, layer, z, x, y, job, "bands:" + job.bands_hash,
                         lambda: shade_far(window_far(store, layer, z, x, y, job, backend), job, backend))


def blocker_pass(store: TileStore, layer: str, z: int, x: int, y: int, job: TileJob, spheres: list[dict],
                 backend: Backend) -> np.ndarray:
    """A tile with sphere blockers, by the rule every product follows
    (:func:`compute.terrain.compose_blockers`): the tile without blockers (cached) carries the
    blockers' shadow measured on the log route, from the cached HF log-SH with and without the
    spheres (only the blockers, the exponentiation and the shading run when the DEM is unchanged).
    ``vis``/``logvis`` are the log route itself; ``svf``/``ao`` are the window's terrain pass with the
    spheres in closed form above its horizons (:mod:`compute.skyblock`), as the CLI's. Normals come
    from the tile with a one-pixel halo, so tile borders match."""
    from compute.terrain import compose_blockers

    how = job.spec.blockers
    if how == "sky":  # the spheres' solid angle above the window's own horizons, closed form
        w = window_far(store, layer, z, x, y, job, backend, sun=False)
        return shade_window(w.halo, job, backend, spheres_in_frame(w.halo.frame, spheres), far=w.far,
                            params=w.params)
    hf = hf_logsh(store, layer, z, x, y, job, backend)
    size = store.layer(layer).tile_size
    ring = halo.assemble(store.fetcher(layer), z, x, y, size=size, radius_px=1)
    nrm = _ring_normals(ring)
    f = grid.TileFrame.for_tile(z, x, y, size)
    g = frame_grid(f)
    heights = ring.crop(ring.heights)
    local = spheres_in_frame(f, spheres)
    be = backend

    def cast(sph: np.ndarray, output: str) -> np.ndarray:
        return np.asarray(be.cast(heights, g, hf, sph, output, nrm), dtype=np.float32)

    if how == "log":
        return cast(local, job.product)
    base = terrain_bands(store, layer, z, x, y, job, backend)
    sun = None
    if job.sun is not None:
        sun = sun_slopes(store, layer, z, x, y, job, backend, job.sun.azimuth_deg)

    assert job.lighting is not None and job.material is not None
    lighting, material = job.lighting, job.material

    def render(sph: np.ndarray | None, logvis: np.ndarray) -> np.ndarray:
        return np.asarray(be.render(heights, g, job.product, job.params, lighting, material, sph, logvis=logvis,
                                    sun_slopes=sun, nrm=nrm), dtype=np.float32)

    clear = _cached_array(store, layer, z, x, y, job, "clear:" + job.bands_hash, lambda: render(None, hf))
    shaded = render(local, cast(local, "logvis"))
    return compose_blockers(base, shaded, clear, how)


def window_normals(h: halo.Halo) -> np.ndarray:
    """Unit normals ``(3, rows, cols)`` of the block inside an assembled window, float32."""
    from compute.visibility import normals

    return np.ascontiguousarray(h.crop(np.asarray(normals(h.heights, frame_grid(h.frame)), dtype=np.float32)))


def _ring_normals(ring: halo.Halo) -> np.ndarray:
    """Unit normals ``(3, size, size)`` (east, north, up) of the tile inside a one-pixel halo."""
    from compute.visibility import normals

    return normals(ring.heights, frame_grid(ring.frame))[:, 1:-1, 1:-1]


def tile_normals(store: TileStore, layer: str, z: int, x: int, y: int) -> np.ndarray:
    """Unit normals ``(3, size, size)`` (east, north, up) of a tile, from the tile with a one-pixel
    halo (so tile borders match), float32."""
    ring = halo.assemble(store.fetcher(layer), z, x, y, size=store.layer(layer).tile_size, radius_px=1)
    return np.asarray(_ring_normals(ring), dtype=np.float32)


_SUN_CACHE: dict[tuple, np.ndarray] = {}
_SUN_CACHE_SIZE = 256


def sun_slopes(store: TileStore, layer: str, z: int, x: int, y: int, job: TileJob, backend: Backend,
               azimuth_deg: float) -> np.ndarray:
    """The tile's exact horizon slopes in the sun's azimuth over its halo, ``(size, size)``; kept in
    memory per DEM version of the window, so a moving blocker does not re-sweep the terrain."""
    rch = job_reach(store, layer, z, x, y, job)
    version = store.dem_version(layer, rch.box(z, x, y), max_zoom=z)
    key = (store.identity, layer, z, x, y, version, job.terrain_hash, repr(rch.key), round(float(azimuth_deg), 6))
    hit = _SUN_CACHE.get(key)
    if hit is not None:
        return hit
    w = window_far(store, layer, z, x, y, job, backend, sky=False)
    h, p = w.halo, w.params
    t = backend.sun_horizon(h.heights, frame_grid(h.frame), azimuth_deg, p.curvature, p.refraction, far=w.sun_far)
    out = np.ascontiguousarray(h.crop(np.asarray(t, dtype=np.float32)))
    if len(_SUN_CACHE) >= _SUN_CACHE_SIZE:
        with contextlib.suppress(StopIteration, KeyError, RuntimeError):  # another thread evicted first
            _SUN_CACHE.pop(next(iter(_SUN_CACHE)))
    _SUN_CACHE[key] = out
    return out


@dataclass(frozen=True)
class TileResult:
    """An encoded tile and how it came to be."""

    media_type: str
    data: bytes
    cached: bool
    key: str
    meta: dict


def render_tile(store: TileStore, layer: str, z: int, x: int, y: int, job: TileJob, backend: Backend,
                *, scene: str | None = None, use_cache: bool = True, key: KeyedTile | None = None) -> TileResult:
    """Shade (or fetch from the cache) one tile of a layer, with the blockers of ``scene`` if given
    (``key``: the :func:`keyed` tile already looked up, rendered exactly as keyed).

    With blockers that reach the tile, every product reuses the tile's cached HF log-SH and its
    bands without blockers (:func:`blocker_pass`): only the blockers, the exponentiation and the
    shading run again when they move. A tile no blocker reaches is the tile without blockers.
    """
    z, x, y = grid.check_tile(z, x, y)
    k = key or keyed(store, layer, z, x, y, job, scene)
    if use_cache:
        hit = store.get_result(k.key)
        if hit is not None:
            return TileResult(hit[0], hit[1], True, k.key, {"inputs": k.inputs})
    meta: dict = {"inputs": k.inputs, "blockers": len(k.spheres)}
    if k.spheres:
        bands = blocker_pass(store, layer, z, x, y, job, k.spheres, backend)
    else:
        w = window_far(store, layer, z, x, y, job, backend)
        meta.update(w.halo.meta)
        meta["reach"] = reach_note(w.reach)
        bands = shade_far(w, job, backend)
    if job.carries_normals:
        bands = np.concatenate([bands, tile_normals(store, layer, z, x, y)])
    media, data = encode(bands, job)
    if use_cache:
        sun = job.sun
        store.put_result(k.key, layer=layer, z=z, x=x, y=y, product=job.product, phash=job.phash, inputs=k.inputs,
                         code_version=code_version(), media_type=media, data=data, window=k.box, scene=scene,
                         scene_version=k.scene_version,
                         sun=None if sun is None else (sun.azimuth_deg, sun.elevation_deg))
    return TileResult(media, data, False, k.key, meta)
