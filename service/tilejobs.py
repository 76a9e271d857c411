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
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from compute.horizon import Grid
from compute.terrain import TerrainParams
from tiles import grid, halo
from tiles.store import TileStore, params_hash, result_key, window_box

TERRAIN_PRODUCTS = ("svf", "ao", "vis", "logvis")
RENDER_PRODUCTS = ("shaded", "transfer")
PRODUCTS = TERRAIN_PRODUCTS + RENDER_PRODUCTS
TILE_FORMATS = {
    "svf": ("png", "webp", "tif", "npy"), "ao": ("png", "webp", "tif", "npy"),
    "vis": ("exr", "npy", "tif"), "logvis": ("exr", "npy", "tif"),
    "shaded": ("png", "webp", "jpg", "exr", "npy"), "transfer": ("exr", "npy", "tif"),
}
"""Formats each product's tiles can be encoded as (the first is the default)."""
DEFAULT_RADIUS_M = 5_000.0


RESULT_SOURCES = (("compute", ("*.py", "kernels/*", "tables/*")), ("tiles", ("*.py",)),
                  ("service", ("tilejobs.py", "lights.py", "blockerset.py", "app.py", "tilecli.py")))
"""Every file whose change can change a shaded tile: the compute core (Python stages, kernels,
fitted tables), the tile side (halos, frames, codecs, images), the job modules and the edges that
build jobs (parameters, materials, sun places)."""


@lru_cache(maxsize=1)
def code_version() -> str:
    """terrashade's version plus a hash of every source that can change a result
    (:data:`RESULT_SOURCES`): part of every cache key and ETag."""
    import hashlib
    from importlib import metadata
    from pathlib import Path

    try:
        v = metadata.version("terrashade")
    except metadata.PackageNotFoundError:
        v = "dev"
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for pkg, patterns in RESULT_SOURCES:
        files = sorted({p for pat in patterns for p in (root / pkg).glob(pat) if p.is_file()})
        for p in files:
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
    return f"{v}+{h.hexdigest()[:12]}"


@dataclass
class TileJob:
    """What to shade: product, terrain parameters, lighting and material (render products), radius."""

    product: str
    params: TerrainParams = field(default_factory=TerrainParams)
    lighting: object = None
    material: object = None
    radius_m: float = DEFAULT_RADIUS_M
    near_rings: int = 1
    fmt: str | None = None
    exposure: float = 0.0
    describe: dict = field(default_factory=dict)
    """Canonical parameters for the cache key (the caller's request, with defaults filled in)."""

    def __post_init__(self) -> None:
        if self.product not in PRODUCTS:
            raise ValueError(f"tile product must be one of {', '.join(PRODUCTS)}, got {self.product!r}")
        if self.product in RENDER_PRODUCTS and (self.lighting is None or self.material is None):
            raise ValueError(f"the {self.product} product needs lighting and a material")
        self.fmt = (self.fmt or TILE_FORMATS[self.product][0]).lower()
        if self.fmt not in TILE_FORMATS[self.product]:
            raise ValueError(f"{self.product} tiles are encoded as {', '.join(TILE_FORMATS[self.product])}, "
                             f"not {self.fmt}")
        if not (math.isfinite(self.radius_m) and self.radius_m > 0):
            raise ValueError(f"radius must be a positive number of metres, got {self.radius_m}")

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
    def sun(self) -> object:
        """The directional sun whose blocker shadows this job shades (a ``SunPosition``), or None."""
        if self.product != "shaded" or self.lighting is None:
            return None
        light = self.lighting.resolved()  # type: ignore[attr-defined]
        return light.sun if light.directional_sun else None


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


def shade_window(h: halo.Halo, job: TileJob, backend: object, spheres: np.ndarray | None = None) -> np.ndarray:
    """Linear bands of the block inside an assembled window, ``(bands, rows, cols)`` float32;
    ``spheres`` ``[x, y, z, r]`` in the window's frame (:func:`spheres_in_frame`)."""
    g = frame_grid(h.frame)
    if job.product in RENDER_PRODUCTS:
        out = backend.render(h.heights, g, job.product, job.params, job.lighting, job.material,  # type: ignore[attr-defined]
                             spheres)
    else:
        out = backend.terrain(h.heights, g, job.product, job.params, None, spheres)  # type: ignore[attr-defined]
    return np.ascontiguousarray(h.crop(np.asarray(out, dtype=np.float32)))


def encode(bands: np.ndarray, job: TileJob) -> tuple[str, bytes]:
    """``(media type, bytes)`` of a tile's bands in the job's format."""
    from tiles import images

    if job.fmt == "npy":
        from tiles.store import array_to_bytes

        return "application/x-npy", array_to_bytes(bands.astype(np.float32))
    if job.product == "shaded" and job.fmt in ("png", "webp"):
        return images.encode_image(images.to_8bit(bands, job.exposure), job.fmt, ["R", "G", "B", "A"])
    if job.product == "shaded" and job.fmt == "jpg":  # lossy, no alpha: no data is black
        return images.encode_image(images.to_8bit(bands, job.exposure)[:3], "jpg", ["R", "G", "B"],
                                   attributes={"Compression": "jpeg:90"})
    if job.product in ("svf", "ao") and job.fmt in ("png", "webp"):
        ok = np.isfinite(bands[0])
        grey = np.where(ok, np.round(np.clip(np.nan_to_num(bands[0]), 0.0, 1.0) * 255.0), 0).astype(np.uint8)
        return images.encode_image(np.stack([grey, np.where(ok, 255, 0).astype(np.uint8)]), job.fmt, ["Y", "A"])
    names = (images.transfer_channel_names() if job.product == "transfer" else
             ["R", "G", "B"] if job.product == "shaded" else
             [job.product] if bands.shape[0] == 1 else [f"{job.product}{i:02d}" for i in range(bands.shape[0])])
    return images.encode_image(bands, job.fmt, names, half=job.fmt == "exr",
                               attributes={"terrashade:basis": images.SH_BASIS_NOTE} if bands.shape[0] == 16 else None)


def blocker_reach_m(radius_m: float) -> float:
    """How far from its centre a sphere of ``radius_m`` darkens the sky (``compute.blockers.SIN_MIN``)."""
    from compute.blockers import SIN_MIN

    return float(radius_m) / SIN_MIN


def blocker_footprints(spheres: list[dict]) -> list[tuple[float, float, float, float]]:
    """EPSG:3857 boxes of the ground each sphere ``{lon, lat, height_m, radius_m}`` darkens the sky of."""
    from tiles.store import sphere_box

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


_SCENES: dict[tuple, SceneSpheres] = {}


def scene_spheres(store: TileStore, scene: str | None) -> SceneSpheres | None:
    """The newest blocker set of a scene, flattened to spheres (memoised per version), or None."""
    if scene is None:
        return None
    v = store.blockers_head(scene)
    if v == 0:
        return None
    k = (store.identity, str(store.path), scene, v)
    hit = _SCENES.get(k)
    if hit is not None:
        return hit
    from service.blockerset import flatten

    v, bl = store.get_blockers(scene)  # the newest set in one read (version v may be pruned by now)
    k = (store.identity, str(store.path), scene, v)
    out = SceneSpheres.of(v, flatten(bl))
    if len(_SCENES) >= 64:
        with contextlib.suppress(StopIteration, KeyError, RuntimeError):  # another thread evicted first
            _SCENES.pop(next(iter(_SCENES)))
    _SCENES[k] = out
    return out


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
                     sun: object, mx: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
    """``(x0, y0, x1, y1, pad, casts)``: per sphere, the EPSG:3857 segment its shadow centres sweep
    over ground heights ``ground`` and the sun's disc, the distance around it the shadow can reach,
    and whether it casts onto that ground at all."""
    az = math.radians(sun.azimuth_deg)  # type: ignore[attr-defined]
    rs = sun.angular_radius_deg  # type: ignore[attr-defined]
    el_lo = math.radians(max(sun.elevation_deg - rs, 0.01))  # type: ignore[attr-defined]
    el_hi = math.radians(min(sun.elevation_deg + rs, 89.9))  # type: ignore[attr-defined]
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
    casts = h + r > gmin if sun.elevation_deg - rs > 0 else np.ones(h.shape, dtype=bool)  # type: ignore[attr-defined]
    return (x + ux * d0 * k_near, ss.my + uy * d0 * k_near, x + ux * d1 * k_far, ss.my + uy * d1 * k_far,
            rho * k_far, casts)


def sun_shadow_reaches(ss: SceneSpheres, tile: tuple, ground: tuple[float, float], sun: object) -> np.ndarray:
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
    from compute.sun import SunPosition

    if not spheres or elevation_deg <= -1.0:
        return []
    sun = SunPosition(azimuth_deg, max(min(elevation_deg, 90.0), -90.0))
    x0, y0, x1, y1, pad, above = _shadow_segments(SceneSpheres.of(0, spheres), None, ground, sun)
    return [(min(p, q) - d, min(u, v) - d, max(p, q) + d, max(u, v) + d)
            for p, u, q, v, d, ok in zip(x0, y0, x1, y1, pad, above, strict=True) if ok]


def relevant_spheres(ss: SceneSpheres, window_box_: tuple, tile: tuple, ground: tuple[float, float],
                     sun: object = None) -> np.ndarray:
    """Which spheres can change a tile: those whose sky reach meets the tile's window, and (with a
    directional sun) those whose sun shadow can fall on the tile."""
    lat = np.radians(ss.lonlat[:, 1])
    pad = ss.lonlat[:, 3] / _sin_min() / np.maximum(np.cos(lat), 1e-6) * 1.01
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


def _sin_min() -> float:
    from compute.blockers import SIN_MIN

    return SIN_MIN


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
    ss = scene_spheres(store, scene)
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


def hf_logsh(store: TileStore, layer: str, z: int, x: int, y: int, job: TileJob, backend: object) -> np.ndarray:
    """The tile's height-field log-SH ``(16, size, size)``, from the store's cache when its window's
    DEM is unchanged (else shaded over the halo and cached)."""
    size, r = halo_radius(store, layer, z, y, job)
    version = store.dem_version(layer, window_box(z, x, y, size, r), max_zoom=z)
    got = store.get_hf_logsh(layer, z, x, y, job.terrain_hash, version)
    if got is not None:
        return got
    h = window(store, layer, z, x, y, job)
    lv = np.ascontiguousarray(h.crop(np.asarray(
        backend.terrain(h.heights, frame_grid(h.frame), "logvis", job.params), dtype=np.float32)))  # type: ignore[attr-defined]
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


def terrain_bands(store: TileStore, layer: str, z: int, x: int, y: int, job: TileJob, backend: object) -> np.ndarray:
    """The tile's float bands without blockers (exactly what the tile is without them), cached in
    the store per DEM version of the window."""
    return _cached_array(store, layer, z, x, y, job, "bands:" + job.bands_hash,
                         lambda: shade_window(window(store, layer, z, x, y, job), job, backend))


def blocker_pass(store: TileStore, layer: str, z: int, x: int, y: int, job: TileJob, spheres: list[dict],
                 backend: object) -> np.ndarray:
    """A tile with sphere blockers, by the rule every product follows
    (:func:`compute.terrain.compose_blockers`): the tile without blockers (cached) carries the
    blockers' shadow measured on the log route, from the cached HF log-SH with and without the
    spheres (only the blockers, the exponentiation and the shading run when the DEM is unchanged).
    ``vis``/``logvis`` are the log route itself. Normals come from the tile with a one-pixel halo,
    so tile borders match."""
    from compute.terrain import compose_blockers
    from compute.visibility import normals

    if job.product not in BLOCKER_PASS_PRODUCTS:
        raise ValueError(f"the blocker pass makes {', '.join(BLOCKER_PASS_PRODUCTS)}, not {job.product}")
    hf = hf_logsh(store, layer, z, x, y, job, backend)
    size = store.layer(layer).tile_size
    ring = halo.assemble(store.fetcher(layer), z, x, y, size=size, radius_px=1)
    nrm = normals(ring.heights, frame_grid(ring.frame))[:, 1:-1, 1:-1]
    f = grid.TileFrame.for_tile(z, x, y, size)
    g = frame_grid(f)
    heights = ring.crop(ring.heights)
    local = spheres_in_frame(f, spheres)
    none = np.zeros((0, 4))
    be = backend

    def cast(sph: np.ndarray, output: str) -> np.ndarray:
        return np.asarray(be.cast(heights, g, hf, sph, output, nrm), dtype=np.float32)  # type: ignore[attr-defined]

    if job.product in ("vis", "logvis"):
        return cast(local, job.product)
    base = terrain_bands(store, layer, z, x, y, job, backend)
    if job.product in ("ao", "svf"):  # ao: the cosine-weighted SH ao; svf: the visible share of the sky (DC)
        out = "ao" if job.product == "ao" else "vis"
        shaded, clear = cast(local, out)[:1], cast(none, out)[:1]
        return compose_blockers(base, shaded, clear, "ratio")
    sun = None
    if job.sun is not None:
        sun = sun_slopes(store, layer, z, x, y, job, backend, job.sun.azimuth_deg)  # type: ignore[attr-defined]

    def render(sph: np.ndarray | None, logvis: np.ndarray) -> np.ndarray:
        return np.asarray(be.render(heights, g, job.product, job.params, job.lighting,  # type: ignore[attr-defined]
                                    job.material, sph, logvis=logvis, sun_slopes=sun, nrm=nrm), dtype=np.float32)

    clear = _cached_array(store, layer, z, x, y, job, "clear:" + job.bands_hash, lambda: render(None, hf))
    shaded = render(local, cast(local, "logvis"))
    return compose_blockers(base, shaded, clear, "ratio" if job.product == "shaded" else "difference")


BLOCKER_PASS_PRODUCTS = PRODUCTS
_SUN_CACHE: dict[tuple, np.ndarray] = {}
_SUN_CACHE_SIZE = 256


def sun_slopes(store: TileStore, layer: str, z: int, x: int, y: int, job: TileJob, backend: object,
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
    t = backend.sun_horizon(h.heights, frame_grid(h.frame), azimuth_deg, p.curvature, p.refraction)  # type: ignore[attr-defined]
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


def render_tile(store: TileStore, layer: str, z: int, x: int, y: int, job: TileJob, backend: object,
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
    media, data = encode(bands, job)
    if use_cache:
        sun = job.sun
        store.put_result(k.key, layer=layer, z=z, x=x, y=y, product=job.product, phash=job.phash, inputs=k.inputs,
                         code_version=code_version(), media_type=media, data=data, window=k.box, scene=scene,
                         scene_version=k.scene_version,
                         sun=None if sun is None else (sun.azimuth_deg, sun.elevation_deg))  # type: ignore[attr-defined]
    return TileResult(media, data, False, k.key, meta)
