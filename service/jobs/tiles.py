"""Shading jobs on DEM tiles: store → halo → compute → encoded tile (no web code here).

This is where :mod:`tiles` and :mod:`compute` meet. A job shades one WebMercatorQuad tile from
the DEM layer of a :class:`tiles.store.TileStore`: the halo of the march radius is assembled
(:func:`tiles.halo.assemble`), placed in metres by its :class:`tiles.grid.TileFrame` (geodesic
per-row spacing, sweep lines shared by every tile of the zoom), shaded, cropped to the tile and
encoded. Results are cached in the store under :func:`tiles.store.result_key`, with the window's
effective input versions, so an unchanged neighbourhood is never shaded twice.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from terrashade.compute.geometry import Grid
from terrashade.compute.horizon.farfield import FarField
from terrashade.compute.pipeline.terrain import TerrainParams
from terrashade.compute.runtime.backend import Backend
from terrashade.service.jobs import code_version
from terrashade.service.jobs.encoding import encode
from terrashade.service.jobs.reach import Reach, far_field, reach_note, sky_azimuths
from terrashade.service.jobs.tile_task import (
    TileJob,
    TileTask,
    backend_id as backend_id,
    default_directions as default_directions,
    tile_task as tile_task,
)
from terrashade.tiles import grid, halo
from terrashade.tiles.lru import Lru
from terrashade.tiles.store import params_hash


def window(t: TileTask) -> halo.Halo:
    """The assembled near window of a task's tile."""
    return halo.assemble(t.store.fetcher(t.layer), t.z, t.x, t.y, size=t.size, radius_px=t.reach.near_px,
                         near_rings=t.job.near_rings)


@dataclass(frozen=True)
class Window:
    """A tile's near window, its far field for the sky's directions and the sun's, and the terrain
    parameters its reach takes (curvature)."""

    halo: halo.Halo
    far: FarField | None
    sun_far: FarField | None
    params: TerrainParams
    reach: Reach


def window_far(t: TileTask, backend: Backend, *, sky: bool = True, sun: bool = True) -> Window:
    """The near window of a task's tile with the far field of its sky (``sky``) and of the job's sun
    (``sun``)."""
    rch, job = t.reach, t.job
    h = window(t)
    p = rch.params(job.params)
    azs = list(sky_azimuths(p.directions)) if sky else []
    sun_pos = job.sun if sun else None
    if sun_pos is not None:
        azs.append(sun_pos.azimuth_deg)
    far = far_field(t.store, t.layer, t.z, t.x, t.y, rch, h, backend, np.array(azs), p.refraction) if azs else None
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
    rec = h.block if spheres is None else None  # only the block's pixels are shaded; the halo is terrain
    if job.spec.lit:
        assert job.lighting is not None and job.material is not None
        out = backend.render(h.heights, g, job.product, p, job.lighting, job.material, spheres, far=far,
                             sun_far=sun_far, receivers=rec)
    else:  # (horizon tiles: exact sweeps, like the sun's, whatever params say)
        if job.spec.horizon != "auto":
            p = replace(p, horizon=job.spec.horizon)
        out = backend.terrain(h.heights, g, job.product, p, None, spheres, far=far, receivers=rec)
    out = np.asarray(out, dtype=np.float32)
    return np.ascontiguousarray(out if rec is not None else h.crop(out))


def shade_far(w: Window, job: TileJob, backend: Backend) -> np.ndarray:
    """:func:`shade_window` of a :class:`Window` (its far field and parameters)."""
    return shade_window(w.halo, job, backend, far=w.far, sun_far=w.sun_far, params=w.params)


def spheres_in_frame(f: grid.TileFrame, spheres: list[dict]) -> np.ndarray:
    """``(N, 4)`` ``[x, y, z, r]`` of spheres ``{lon, lat, height_m, radius_m}`` in a frame's metres."""
    if not spheres:
        return np.zeros((0, 4))
    a = np.array([[b["lon"], b["lat"], b["height_m"], b["radius_m"]] for b in spheres], dtype=np.float64)
    return np.concatenate([f.to_local(a[:, 0], a[:, 1], a[:, 2]), a[:, 3:4]], axis=1)


def hf_logsh(t: TileTask, backend: Backend) -> np.ndarray:
    """The tile's height-field log-SH ``(16, size, size)``, from the store's cache when its window's
    DEM is unchanged (else shaded over the halo and cached)."""
    def make() -> np.ndarray:
        w = window_far(t, backend, sun=False)
        return np.asarray(backend.terrain(w.halo.heights, frame_grid(w.halo.frame), "logvis", w.params, far=w.far,
                                          receivers=w.halo.block), dtype=np.float32)

    return _cached_array(t, "hf", make)


def _cached_array(t: TileTask, tag: str, make: Callable[[], np.ndarray]) -> np.ndarray:
    """A per-tile float array cached in the store under ``tag`` per DEM version of the window."""
    tag = params_hash({"tag": tag, "terrain": t.job.terrain_hash, "reach": t.reach.key})
    got = t.store.get_array(t.layer, t.z, t.x, t.y, tag, t.dem_version)
    if got is not None:
        return got
    a = np.ascontiguousarray(make(), dtype=np.float32)
    t.store.put_array(t.layer, t.z, t.x, t.y, tag, t.dem_version, a)
    return a


def terrain_bands(t: TileTask, backend: Backend) -> np.ndarray:
    """The tile's float bands without blockers (exactly what the tile is without them), cached in
    the store per DEM version of the window."""
    return _cached_array(t, "bands:" + t.job.bands_hash, lambda: shade_far(window_far(t, backend), t.job, backend))


def blocker_pass(t: TileTask, backend: Backend, spheres: list[dict] | None = None) -> np.ndarray:
    """A tile with sphere blockers (the task's, or ``spheres``), by the rule every product follows
    (:func:`compute.pipeline.terrain.compose_blockers`): the tile without blockers (cached) carries the
    blockers' shadow measured on the log route, from the cached HF log-SH with and without the
    spheres (only the blockers, the exponentiation and the shading run when the DEM is unchanged).
    ``vis``/``logvis`` are the log route itself; ``svf``/``ao`` are the window's terrain pass with the
    spheres in closed form above its horizons (:mod:`compute.blockers.sky`), as the CLI's. Normals come
    from the tile with a one-pixel halo, so tile borders match."""
    from terrashade.compute.pipeline.terrain import compose_blockers

    job = t.job
    spheres = t.spheres if spheres is None else spheres
    how = job.spec.blockers
    if how == "sky":  # the spheres' solid angle above the window's own horizons, closed form
        w = window_far(t, backend, sun=False)
        return shade_window(w.halo, job, backend, spheres_in_frame(w.halo.frame, spheres), far=w.far,
                            params=w.params)
    hf = hf_logsh(t, backend)
    ring = _ring(t)
    nrm = _ring_normals(ring)
    f = grid.TileFrame.for_tile(t.z, t.x, t.y, t.size)
    g = frame_grid(f)
    heights = ring.crop(ring.heights)
    local = spheres_in_frame(f, spheres)
    be = backend

    def cast(sph: np.ndarray, output: str) -> np.ndarray:
        return np.asarray(be.cast(heights, g, hf, sph, output, nrm), dtype=np.float32)

    if how == "log":
        return cast(local, job.product)
    base = terrain_bands(t, backend)
    sun = None if job.sun is None else sun_slopes(t, backend, job.sun.azimuth_deg)

    assert job.lighting is not None and job.material is not None
    lighting, material = job.lighting, job.material

    def render(sph: np.ndarray | None, logvis: np.ndarray) -> np.ndarray:
        return np.asarray(be.render(heights, g, job.product, job.params, lighting, material, sph, logvis=logvis,
                                    sun_slopes=sun, nrm=nrm), dtype=np.float32)

    clear = _cached_array(t, "clear:" + job.bands_hash, lambda: render(None, hf))
    shaded = render(local, cast(local, "logvis"))
    return compose_blockers(base, shaded, clear, how)


def window_normals(h: halo.Halo) -> np.ndarray:
    """Unit normals ``(3, rows, cols)`` of the block inside an assembled window, float32."""
    from terrashade.compute.horizon.visibility import normals

    return np.ascontiguousarray(h.crop(np.asarray(normals(h.heights, frame_grid(h.frame)), dtype=np.float32)))


def _ring_normals(ring: halo.Halo) -> np.ndarray:
    """Unit normals ``(3, size, size)`` (east, north, up) of the tile inside a one-pixel halo."""
    from terrashade.compute.horizon.visibility import normals

    return normals(ring.heights, frame_grid(ring.frame))[:, 1:-1, 1:-1]


def _ring(t: TileTask) -> halo.Halo:
    """The task's tile with a one-pixel halo."""
    return halo.assemble(t.store.fetcher(t.layer), t.z, t.x, t.y, size=t.size, radius_px=1)


def tile_normals(t: TileTask) -> np.ndarray:
    """Unit normals ``(3, size, size)`` (east, north, up) of a task's tile, from the tile with a
    one-pixel halo (so tile borders match), float32."""
    return np.asarray(_ring_normals(_ring(t)), dtype=np.float32)


_SUN_SLOPES: Lru[tuple, np.ndarray] = Lru(256)
"""Sun-azimuth horizon slopes of tiles, by store, tile, window DEM version, terrain and reach."""


def sun_slopes(t: TileTask, backend: Backend, azimuth_deg: float) -> np.ndarray:
    """The tile's exact horizon slopes in the sun's azimuth over its halo, ``(size, size)``; kept in
    memory per DEM version of the window, so a moving blocker does not re-sweep the terrain."""
    key = (t.store.identity, t.store.location, t.layer, *t.tile, t.dem_version, t.job.terrain_hash, repr(t.reach.key),
           round(float(azimuth_deg), 6))

    def make() -> np.ndarray:
        w = window_far(t, backend, sky=False)
        h, p = w.halo, w.params
        s = backend.sun_horizon(h.heights, frame_grid(h.frame), azimuth_deg, p.curvature, p.refraction,
                                far=w.sun_far, receivers=h.block)
        return np.ascontiguousarray(s, dtype=np.float32)

    return _SUN_SLOPES.get_or_make(key, make)


@dataclass(frozen=True)
class TileResult:
    """An encoded tile and how it came to be."""

    media_type: str
    data: bytes
    cached: bool
    key: str
    meta: dict


def render_tile(t: TileTask, backend: Backend, *, use_cache: bool = True) -> TileResult:
    """One tile of a task: the cached result (``use_cache``), else shaded, encoded and cached.

    With blockers that reach the tile, every product reuses the tile's cached HF log-SH and its
    bands without blockers (:func:`blocker_pass`): only the blockers, the exponentiation and the
    shading run again when they move. A tile no blocker reaches is the tile without blockers.
    """
    if use_cache:
        hit = t.store.get_result(t.key)
        if hit is not None:
            return TileResult(hit[0], hit[1], True, t.key, {"inputs": t.inputs})
    return shade_tile(t, backend, cache=use_cache)


def shade_tile(t: TileTask, backend: Backend, *, cache: bool = True) -> TileResult:
    """Shade and encode a task's tile, and keep it in the store's cache (``cache``); no look-up (the
    request that holds the task has looked already)."""
    job = t.job
    meta: dict = {"inputs": t.inputs, "blockers": len(t.spheres)}
    if t.spheres:
        bands = blocker_pass(t, backend)
    else:
        w = window_far(t, backend)
        meta.update(w.halo.meta)
        meta["reach"] = reach_note(w.reach)
        bands = shade_far(w, job, backend)
    if job.carries_normals:
        bands = np.concatenate([bands, tile_normals(t)])
    media, data = encode(bands, job)
    if cache:
        sun = job.sun
        t.store.put_result(t.key, layer=t.layer, z=t.z, x=t.x, y=t.y, product=job.product, phash=job.phash,
                           inputs=t.inputs, code_version=code_version(), media_type=media, data=data, window=t.box,
                           scene=t.scene, scene_version=t.scene_version,
                           sun=None if sun is None else (sun.azimuth_deg, sun.elevation_deg))
    return TileResult(media, data, False, t.key, meta)
