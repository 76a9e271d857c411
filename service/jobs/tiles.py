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
from compute.geometry import Grid
from compute.lighting import Lighting
from compute.shading import Material
from compute.sun import SunPosition
from compute.terrain import TerrainParams
from service import facts
from service.jobs import code_version
from service.jobs.blocker_sets import scene_spheres
from service.jobs.shadows import relevant_spheres
from tiles import grid, halo
from tiles.store import TileStore, params_hash, result_key, window_box


@dataclass
class TileJob:
    """What to shade: product, terrain parameters, lighting and material (render products), radius."""

    product: str
    params: TerrainParams = field(default_factory=TerrainParams)
    lighting: Lighting | None = None
    material: Material | None = None
    radius_m: float = facts.RADIUS_M
    near_rings: int = 1
    fmt: str | None = None
    exposure: float = 0.0
    describe: dict = field(default_factory=dict)
    """Canonical parameters for the cache key (the caller's request, with defaults filled in)."""

    def __post_init__(self) -> None:
        formats = facts.TILE_FORMATS.get(self.product)
        if formats is None:
            raise InvalidParameter(f"tile product must be one of {', '.join(facts.TILE_PRODUCTS)}, got "
                                   f"{self.product!r}")
        if self.product in facts.TILE_RENDER_PRODUCTS and (self.lighting is None or self.material is None):
            raise InvalidParameter(f"the {self.product} product needs lighting and a material")
        self.fmt = (self.fmt or formats[0]).lower()
        if self.fmt not in formats:
            raise InvalidParameter(f"{self.product} tiles are encoded as {', '.join(formats)}, not {self.fmt}")
        if not (math.isfinite(self.radius_m) and self.radius_m > 0):
            raise InvalidParameter(f"radius must be a positive number of metres, got {self.radius_m}")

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
        return self.product == "transfer" and is_packed(self.product, self.fmt)

    @property
    def sun(self) -> SunPosition | None:
        """The directional sun whose blocker shadows this job shades (a ``SunPosition``), or None."""
        if self.product != "shaded" or self.lighting is None:
            return None
        light = self.lighting.resolved()
        return light.sun if light.directional_sun else None


def is_packed(product: str, fmt: str | None) -> bool:
    """Whether tiles of ``product`` in ``fmt`` are a packed client layout (:mod:`tiles.packed`)."""
    return product in facts.PACKED_PRODUCTS and fmt in facts.PACKED_FORMATS


def packed_layout(product: str, fmt: str | None, size: int, directions: int) -> dict | None:
    """The layout of packed client tiles (what their TileJSON or archive metadata carries), else None."""
    if not is_packed(product, fmt):
        return None
    from tiles import packed

    return packed.layout(product, size, directions)


def default_directions(product: str, sky_directions: int) -> int:
    """Directions of a tile job that names none: horizon tiles' own default (the client's sun test,
    :data:`service.facts.HORIZON_DIRECTIONS`), else the sky's (settings or CLI)."""
    return facts.HORIZON_DIRECTIONS if product == "horizon" else sky_directions


def halo_radius(store: TileStore, layer: str, z: int, y: int, job: TileJob) -> tuple[int, int]:
    """``(tile size, halo pixels)`` of a job on a layer's tile row."""
    size = store.layer(layer).tile_size
    return size, halo.halo_pixels(job.radius_m, z, y, size)


def window(store: TileStore, layer: str, z: int, x: int, y: int, job: TileJob) -> halo.Halo:
    """The assembled halo of a tile for a job."""
    size, r = halo_radius(store, layer, z, y, job)
    return halo.assemble(store.fetcher(layer), z, x, y, size=size, radius_px=r, near_rings=job.near_rings)


def frame_grid(f: grid.TileFrame) -> Grid:
    """The compute grid of a tile frame."""
    return Grid.from_spacing(f.dx, f.dy, origin=f.origin, line_spacing=f.line_spacing)


def shade_window(h: halo.Halo, job: TileJob, backend: Backend, spheres: np.ndarray | None = None) -> np.ndarray:
    """Linear bands of the block inside an assembled window, ``(bands, rows, cols)`` float32;
    ``spheres`` ``[x, y, z, r]`` in the window's frame (:func:`spheres_in_frame`)."""
    g = frame_grid(h.frame)
    if job.product == "horizon":  # the client's horizons: exact sweeps, like the sun's
        out = backend.terrain(h.heights, g, "horizon", replace(job.params, horizon="exact"))
    elif job.product in facts.TILE_RENDER_PRODUCTS:
        assert job.lighting is not None and job.material is not None
        out = backend.render(h.heights, g, job.product, job.params, job.lighting, job.material, spheres)
    else:
        out = backend.terrain(h.heights, g, job.product, job.params, None, spheres)
    return np.ascontiguousarray(h.crop(np.asarray(out, dtype=np.float32)))


def encode(bands: np.ndarray, job: TileJob) -> tuple[str, bytes]:
    """``(media type, bytes)`` of a tile's bands in the job's format."""
    fmt = job.fmt
    assert fmt is not None  # (set by TileJob)
    from tiles import images

    if is_packed(job.product, fmt):
        from tiles import packed

        rgb = (packed.pack_transfer(bands[:16], bands[16:19]) if job.product == "transfer"
               else packed.pack_horizon(bands))
        return images.encode_image(rgb, fmt, ["R", "G", "B"])
    if fmt == "npy":
        from tiles.store import array_to_bytes

        return "application/x-npy", array_to_bytes(bands.astype(np.float32))
    if job.product == "shaded" and fmt in ("png", "webp"):
        return images.encode_image(images.to_8bit(bands, job.exposure), fmt, ["R", "G", "B", "A"])
    if job.product == "shaded" and fmt == "jpg":  # lossy, no alpha: no data is black
        return images.encode_image(images.to_8bit(bands, job.exposure)[:3], "jpg", ["R", "G", "B"],
                                   attributes={"Compression": "jpeg:90"})
    if job.product in ("svf", "ao") and fmt in ("png", "webp"):
        ok = np.isfinite(bands[0])
        grey = np.where(ok, np.round(np.clip(np.nan_to_num(bands[0]), 0.0, 1.0) * 255.0), 0).astype(np.uint8)
        return images.encode_image(np.stack([grey, np.where(ok, 255, 0).astype(np.uint8)]), fmt, ["Y", "A"])
    names = (images.transfer_channel_names() if job.product == "transfer" else
             ["R", "G", "B"] if job.product == "shaded" else
             [job.product] if bands.shape[0] == 1 else [f"{job.product}{i:02d}" for i in range(bands.shape[0])])
    return images.encode_image(bands, fmt, names, half=fmt == "exr",
                               attributes={"terrashade:basis": images.SH_BASIS_NOTE} if bands.shape[0] == 16 else None)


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
    size, r = halo_radius(store, layer, z, y, job)
    box = window_box(z, x, y, size, r)
    inputs: dict = {"dem": store.dem_version(layer, box, max_zoom=z), "blockers": 0}
    ss = scene_spheres(store, scene) if job.product != "horizon" else None  # (horizons: the terrain alone)
    spheres: list[dict] = []
    if ss is not None and len(ss.lonlat):
        sun = job.sun
        ground = store.dem_range(layer, z, x, y) if sun is not None else (0.0, 0.0)
        mask = relevant_spheres(ss, box, grid.xy_bounds(z, x, y), ground, sun)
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
    size, r = halo_radius(store, layer, z, y, job)
    version = store.dem_version(layer, window_box(z, x, y, size, r), max_zoom=z)
    got = store.get_hf_logsh(layer, z, x, y, job.terrain_hash, version)
    if got is not None:
        return got
    h = window(store, layer, z, x, y, job)
    lv = np.ascontiguousarray(h.crop(np.asarray(
        backend.terrain(h.heights, frame_grid(h.frame), "logvis", job.params), dtype=np.float32)))
    store.put_hf_logsh(layer, z, x, y, job.terrain_hash, version, lv)
    return lv


def _cached_array(store: TileStore, layer: str, z: int, x: int, y: int, job: TileJob, tag: str,
                  make: Callable[[], np.ndarray]) -> np.ndarray:
    """A per-tile float array cached in the store under ``tag`` per DEM version of the window."""
    size, r = halo_radius(store, layer, z, y, job)
    version = store.dem_version(layer, window_box(z, x, y, size, r), max_zoom=z)
    got = store.get_hf_logsh(layer, z, x, y, tag, version)
    if got is not None:
        return got
    a = np.ascontiguousarray(make(), dtype=np.float32)
    store.put_hf_logsh(layer, z, x, y, tag, version, a)
    return a


def terrain_bands(store: TileStore, layer: str, z: int, x: int, y: int, job: TileJob, backend: Backend) -> np.ndarray:
    """The tile's float bands without blockers (exactly what the tile is without them), cached in
    the store per DEM version of the window."""
    return _cached_array(store, layer, z, x, y, job, "bands:" + job.bands_hash,
                         lambda: shade_window(window(store, layer, z, x, y, job), job, backend))


def blocker_pass(store: TileStore, layer: str, z: int, x: int, y: int, job: TileJob, spheres: list[dict],
                 backend: Backend) -> np.ndarray:
    """A tile with sphere blockers, by the rule every product follows
    (:func:`compute.terrain.compose_blockers`): the tile without blockers (cached) carries the
    blockers' shadow measured on the log route, from the cached HF log-SH with and without the
    spheres (only the blockers, the exponentiation and the shading run when the DEM is unchanged).
    ``vis``/``logvis`` are the log route itself. Normals come from the tile with a one-pixel halo,
    so tile borders match."""
    from compute.terrain import compose_blockers

    hf = hf_logsh(store, layer, z, x, y, job, backend)
    size = store.layer(layer).tile_size
    ring = halo.assemble(store.fetcher(layer), z, x, y, size=size, radius_px=1)
    nrm = _ring_normals(ring)
    f = grid.TileFrame.for_tile(z, x, y, size)
    g = frame_grid(f)
    heights = ring.crop(ring.heights)
    local = spheres_in_frame(f, spheres)
    none = np.zeros((0, 4))
    be = backend

    def cast(sph: np.ndarray, output: str) -> np.ndarray:
        return np.asarray(be.cast(heights, g, hf, sph, output, nrm), dtype=np.float32)

    if job.product in ("vis", "logvis"):
        return cast(local, job.product)
    base = terrain_bands(store, layer, z, x, y, job, backend)
    if job.product in ("ao", "svf"):  # ao: the cosine-weighted SH ao; svf: the visible share of the sky (DC)
        out = "ao" if job.product == "ao" else "vis"
        shaded, clear = cast(local, out)[:1], cast(none, out)[:1]
        return compose_blockers(base, shaded, clear, "ratio")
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
    return compose_blockers(base, shaded, clear, "ratio" if job.product == "shaded" else "difference")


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
    size, r = halo_radius(store, layer, z, y, job)
    version = store.dem_version(layer, window_box(z, x, y, size, r), max_zoom=z)
    p = job.params
    key = (store.identity, layer, z, x, y, version, job.terrain_hash, round(float(azimuth_deg), 6))
    hit = _SUN_CACHE.get(key)
    if hit is not None:
        return hit
    h = window(store, layer, z, x, y, job)
    t = backend.sun_horizon(h.heights, frame_grid(h.frame), azimuth_deg, p.curvature, p.refraction)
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
        h = window(store, layer, z, x, y, job)
        meta.update(h.meta)
        bands = shade_window(h, job, backend)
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
