"""Shading jobs on DEM tiles: store → halo → compute → encoded tile (no web code here).

This is where :mod:`tiles` and :mod:`compute` meet. A job shades one WebMercatorQuad tile from
the DEM layer of a :class:`tiles.store.TileStore`: the halo of the march radius is assembled
(:func:`tiles.halo.assemble`), placed in metres by its :class:`tiles.grid.TileFrame` (geodesic
per-row spacing, sweep lines shared by every tile of the zoom), shaded, cropped to the tile and
encoded. Results are cached in the store under :func:`tiles.store.result_key`, with the window's
effective input versions, so an unchanged neighbourhood is never shaded twice.
"""

from __future__ import annotations

import math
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


@lru_cache(maxsize=1)
def code_version() -> str:
    """terrashade's version plus a hash of the kernel sources: part of every cache key."""
    import hashlib
    from importlib import metadata
    from pathlib import Path

    try:
        v = metadata.version("terrashade")
    except metadata.PackageNotFoundError:
        v = "dev"
    kdir = Path(__file__).resolve().parent.parent / "compute" / "kernels"
    h = hashlib.sha256()
    for p in sorted(kdir.glob("*")):
        h.update(p.name.encode())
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
        return params_hash({"radius_m": self.radius_m, "near_rings": self.near_rings,
                            "terrain": [p.directions, p.horizon, p.radius_m, p.curvature, p.refraction, p.eps,
                                        p.march]})

    @property
    def phash(self) -> str:
        """Hash of everything but the inputs that decides the result."""
        return params_hash({"product": self.product, "fmt": self.fmt, "exposure": self.exposure,
                            "terrain": self.terrain_hash, "vis_domain": self.params.vis_domain, **self.describe})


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


def inputs_of(store: TileStore, layer: str, z: int, x: int, y: int, job: TileJob,
              scene: str | None = None) -> tuple[dict, tuple]:
    """The effective input versions of a tile's window and the window's EPSG:3857 box."""
    size, r = halo_radius(store, layer, z, y, job)
    box = window_box(z, x, y, size, r)
    return ({"dem": store.dem_version(layer, box, max_zoom=z), "blockers": store.blockers_version(scene, box)}, box)


def blocker_reach_m(radius_m: float) -> float:
    """How far from its centre a sphere of ``radius_m`` can shade (``compute.blockers.SIN_MIN``)."""
    from compute.blockers import SIN_MIN

    return float(radius_m) / SIN_MIN


def blocker_footprints(spheres: list[dict]) -> list[tuple[float, float, float, float]]:
    """EPSG:3857 boxes of the ground each sphere ``{lon, lat, height_m, radius_m}`` can shade."""
    from tiles.store import sphere_box

    return [sphere_box(float(b["lon"]), float(b["lat"]), blocker_reach_m(b["radius_m"])) for b in spheres]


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


def blocker_pass(store: TileStore, layer: str, z: int, x: int, y: int, job: TileJob, spheres: list[dict],
                 backend: object) -> np.ndarray:
    """``vis``, ``logvis`` or ``ao`` of a tile with sphere blockers: the cached HF log-SH plus the
    spheres' log-SH, exponentiated; only the blockers and the exponentiation run when the DEM is
    unchanged. Normals come from the tile with a one-pixel halo, so tile borders match."""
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
    if job.product not in RENDER_PRODUCTS:
        return np.asarray(backend.cast(heights, g, hf, local, job.product, nrm), dtype=np.float32)  # type: ignore[attr-defined]
    logvis = np.asarray(backend.cast(heights, g, hf, local, "logvis", nrm), dtype=np.float32)  # type: ignore[attr-defined]
    light = job.lighting.resolved()  # type: ignore[attr-defined]
    sun = None
    if job.product == "shaded" and light.directional_sun:
        sun = sun_slopes(store, layer, z, x, y, job, backend, light.sun.azimuth_deg)
    out = backend.render(heights, g, job.product, job.params, job.lighting, job.material, local,  # type: ignore[attr-defined]
                         logvis=logvis, sun_slopes=sun, nrm=nrm)
    return np.asarray(out, dtype=np.float32)


BLOCKER_PASS_PRODUCTS = ("vis", "logvis", "ao", "shaded", "transfer")
_SUN_CACHE: dict[tuple, np.ndarray] = {}
_SUN_CACHE_SIZE = 256


def sun_slopes(store: TileStore, layer: str, z: int, x: int, y: int, job: TileJob, backend: object,
               azimuth_deg: float) -> np.ndarray:
    """The tile's exact horizon slopes in the sun's azimuth over its halo, ``(size, size)``; kept in
    memory per DEM version of the window, so a moving blocker does not re-sweep the terrain."""
    size, r = halo_radius(store, layer, z, y, job)
    version = store.dem_version(layer, window_box(z, x, y, size, r), max_zoom=z)
    p = job.params
    key = (str(store.path), layer, z, x, y, version, job.terrain_hash, round(float(azimuth_deg), 6))
    hit = _SUN_CACHE.get(key)
    if hit is not None:
        return hit
    h = window(store, layer, z, x, y, job)
    t = backend.sun_horizon(h.heights, frame_grid(h.frame), azimuth_deg, p.curvature, p.refraction)  # type: ignore[attr-defined]
    out = np.ascontiguousarray(h.crop(np.asarray(t, dtype=np.float32)))
    if len(_SUN_CACHE) >= _SUN_CACHE_SIZE:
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


def tile_key(store: TileStore, layer: str, z: int, x: int, y: int, job: TileJob,
             scene: str | None = None) -> tuple[str, dict, tuple]:
    """``(cache key, input versions, window box)`` of a tile: store look-ups only, nothing shaded
    (an HTTP ETag can be answered from it)."""
    inputs, box = inputs_of(store, layer, z, x, y, job, scene)
    return result_key(layer, z, x, y, job.product, job.phash, inputs, code_version()), inputs, box


def render_tile(store: TileStore, layer: str, z: int, x: int, y: int, job: TileJob, backend: object,
                *, scene: str | None = None, use_cache: bool = True) -> TileResult:
    """Shade (or fetch from the cache) one tile of a layer, with the blockers of ``scene`` if given.

    With blockers, every product reuses the tile's cached HF log-SH (:func:`blocker_pass`): only
    the blockers, the exponentiation and the shading run again when they move.
    """
    z, x, y = grid.check_tile(z, x, y)
    key, inputs, box = tile_key(store, layer, z, x, y, job, scene)
    if use_cache:
        hit = store.get_result(key)
        if hit is not None:
            return TileResult(hit[0], hit[1], True, key, {"inputs": inputs})
    spheres: list[dict] = []
    if scene is not None:
        from service.blockerset import flatten

        spheres = flatten(store.get_blockers(scene)[1])
    meta: dict = {"inputs": inputs, "blockers": len(spheres)}
    if spheres and job.product in BLOCKER_PASS_PRODUCTS:
        bands = blocker_pass(store, layer, z, x, y, job, spheres, backend)
    else:
        h = window(store, layer, z, x, y, job)
        meta.update(h.meta)
        bands = shade_window(h, job, backend, spheres_in_frame(h.frame, spheres) if spheres else None)
    media, data = encode(bands, job)
    if use_cache:
        store.put_result(key, layer=layer, z=z, x=x, y=y, product=job.product, phash=job.phash, inputs=inputs,
                         code_version=code_version(), media_type=media, data=data, window=box, scene=scene)
    return TileResult(media, data, False, key, meta)
