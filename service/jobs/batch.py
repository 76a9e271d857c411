"""Batch shading of a raster's tile pyramid on Dask distributed (or in this process).

A job is a list of **metatiles** (``m`` × ``m`` tiles of one zoom sharing one halo read): each task
reprojects the source raster onto the metatile's window (the block plus the halo of the march
radius, at the zoom's full resolution, NaN outside the data), shades it, crops and encodes each
tile. Tasks are pure functions of the source path, the metatile and the job, so a cluster gives
byte-identical tiles to a single process and a lost worker's task simply runs again (``retries``).

Results stream to one writer through a **journal** (:class:`tiles.archives.Journal`, SQLite beside
the output): a tile is journalled once, ``--resume`` skips what the journal holds, and the
PMTiles/MBTiles/z-x-y output is built from the journal at the end, atomically. A full disk stops
the run cleanly with the journal intact.

Engines: ``sync`` (this process), ``local`` (a ``LocalCluster``, one single-threaded worker
process per core, one OpenCL context per worker held by :class:`OpenCLPlugin`), or the address of
an existing scheduler (``tcp://host:8786``; ``DASK_SCHEDULER_ADDRESS`` works too).
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from distributed import WorkerPlugin

from terrashade.compute.runtime.backend import Backend
from terrashade.service import facts
from terrashade.service.errors import BatchError
from terrashade.service.jobs import reach, tiles as tilejobs
from terrashade.tiles import grid, halo
from terrashade.tiles.archives import Journal
from terrashade.tiles.errors import BadParameter
from terrashade.tiles.store import TileStore

log = logging.getLogger("terrashade")

DEFAULT_METATILE = facts.METATILE
CONNECT_TIMEOUT_S = 5.0


@dataclass(frozen=True)
class Metatile:
    """``nx`` × ``ny`` tiles of zoom ``z`` from ``(x0, y0)``; ``tiles`` are the ones to write."""

    z: int
    x0: int
    y0: int
    nx: int
    ny: int
    tiles: tuple[tuple[int, int, int], ...]

    @property
    def key(self) -> str:
        """A stable task key."""
        return f"metatile-{self.z}-{self.x0}-{self.y0}-{self.nx}x{self.ny}"


@dataclass(frozen=True)
class BatchJob:
    """What every task needs: the source raster, the tile job, the tile size, the band."""

    source: str
    job: tilejobs.TileJob
    tile_size: int = 256
    band: int = 1
    device: str | None = None
    backend: str | None = None
    meta: dict = field(default_factory=dict)
    pyramid: str | None = None
    """A tile store of the source's coarser zooms (:func:`build_pyramid`, layer ``pyramid``): the far
    field's heights; None: the whole range at full resolution from the source."""


@dataclass(frozen=True)
class StoreBatch:
    """What every worker needs to shade a layer's stored tiles: the store (a ``postgresql://`` URL, or a file
    every worker opens), layer, job, blockers' scene, whether results are cached there, and the backend."""

    store: str
    layer: str
    job: tilejobs.TileJob
    scene: str | None
    use_cache: bool = True
    backend: str | None = None
    device: str | None = None


_STORES: dict[str, TileStore] = {}
_STORES_LOCK = threading.Lock()


def store_here(location: str) -> TileStore:
    """This process's handle on a store (one per process: a SQLite connection per thread, or a pool)."""
    with _STORES_LOCK:
        if location not in _STORES:
            _STORES[location] = TileStore(location, create=False)
        return _STORES[location]


def shade_stored(b: StoreBatch, tiles: tuple[tuple[int, int, int], ...]
                 ) -> list[tuple[int, int, int, bytes, bool, bool]]:
    """Stored tiles of a layer, as the tile server makes them: ``[(z, x, y, bytes, cached, halo complete)]``,
    keyed with this worker's own backend (a result cached by any worker says where it was computed)."""
    st, be = store_here(b.store), backend_here(b)
    job = replace(b.job, describe={**b.job.describe, "backend": tilejobs.backend_id(be)})
    out = []
    for z, x, y in tiles:
        r = tilejobs.render_tile(tilejobs.tile_task(st, b.layer, z, x, y, job, b.scene), be, use_cache=b.use_cache)
        out.append((z, x, y, r.data, r.cached, bool(r.meta.get("complete", True))))
    return out


def plan(source: str | Path, zooms: tuple[int, int], tile_size: int = 256, metatile: int = DEFAULT_METATILE,
         bbox: tuple[float, float, float, float] | None = None) -> list[Metatile]:
    """Metatiles covering every tile of the zooms that meets the raster (and ``bbox``)."""
    from terrashade.tiles.ingest import lonlat_bounds, open_raster

    if not 1 <= metatile <= 16:
        raise BadParameter(f"metatile must be 1..16 tiles, got {metatile}")
    with open_raster(source) as ds:
        w, s, e, n = lonlat_bounds(ds)
    if bbox is not None:
        w, s, e, n = max(w, bbox[0]), max(s, bbox[1]), min(e, bbox[2]), min(n, bbox[3])
        if not (w < e and s < n):
            raise BadParameter("the bbox does not meet the raster")
    out: list[Metatile] = []
    for z in range(zooms[0], zooms[1] + 1):
        groups: dict[tuple[int, int], list[tuple[int, int, int]]] = {}
        for t in grid.tiles_in_bbox(w, s, e, n, z):
            groups.setdefault((t[1] // metatile, t[2] // metatile), []).append(t)
        nmax = 1 << z
        for (gx, gy), ts in sorted(groups.items(), key=lambda kv: (kv[0][1], kv[0][0])):
            x0, y0 = gx * metatile, gy * metatile
            out.append(Metatile(z, x0, y0, min(metatile, nmax - x0), min(metatile, nmax - y0), tuple(sorted(ts))))
    return out


_BACKENDS: dict[tuple, Backend] = {}


def process_backend(name: str | None, device: str | None) -> Backend:
    """This process's backend (one OpenCL context per process)."""
    key = (name, device)
    if key not in _BACKENDS:
        from terrashade.compute.runtime import backend as backend_mod

        _BACKENDS[key] = backend_mod.select(name, device=device)
    return _BACKENDS[key]


class OpenCLPlugin(WorkerPlugin):
    """A Dask worker plugin that builds the worker's OpenCL context once, at worker start."""

    name = "terrashade-opencl"

    def __init__(self, backend: str | None = None, device: str | None = None) -> None:
        self.backend, self.device = backend, device

    def setup(self, worker: Any) -> None:
        """Build the context (and its programs on first use) on this worker."""
        worker.terrashade_backend = process_backend(self.backend, self.device)

    def teardown(self, worker: Any) -> None:
        """Nothing to free explicitly: the context goes with the process."""


def backend_here(b: BatchJob | Any) -> Backend:
    """The backend of this Dask worker (built by :class:`OpenCLPlugin`), else of this process."""
    try:
        from distributed import get_worker

        w = get_worker()
        be = getattr(w, "terrashade_backend", None)
        if be is not None:
            return be
    except (ImportError, ValueError):
        pass
    return process_backend(b.backend, b.device)


def shade_metatile(b: BatchJob, mt: Metatile) -> list[tuple[int, int, int, bytes]]:
    """Shade one metatile: ``[(z, x, y, encoded tile)]`` of its tiles that hold data. The near field is
    the source reprojected around the metatile, the far field the pyramid's coarser zooms (as the
    tile server's, :mod:`service.jobs.reach`)."""
    from terrashade.tiles.ingest import open_raster, reproject_window

    size = b.tile_size
    radius = b.job.radius_m or facts.RADIUS_M
    if b.pyramid is None:  # the whole range at full resolution: refused past the halo limit
        halo.halo_pixels(radius, mt.z, mt.y0, size)
    rch = reach.plan(mt.z, mt.x0, mt.y0, size, halo.reach_pixels(radius, mt.z, mt.y0, size, mt.ny), b.job.params,
                     minzoom=0 if b.pyramid is not None else mt.z, nx=mt.nx, ny=mt.ny)  # (the tiles' planner)
    near, levels = rch.near_px, rch.levels
    frame = grid.TileFrame(mt.z, mt.y0 * size - near, mt.x0 * size - near, mt.ny * size + 2 * near,
                           mt.nx * size + 2 * near, size)
    with open_raster(b.source) as ds:
        heights = reproject_window(ds, frame, b.band)
    heights[~np.isfinite(heights)] = np.nan
    inner = heights[near:near + mt.ny * size, near:near + mt.nx * size]
    if not np.isfinite(inner).any():
        return []
    h = halo.Halo(heights, frame, (slice(near, near + mt.ny * size), slice(near, near + mt.nx * size)), {})
    be = backend_here(b)
    far = sun_far = None
    params = rch.params(b.job.params)
    if levels and b.pyramid is not None:
        sun = b.job.sun
        azs = [*reach.sky_azimuths(params.directions), *([] if sun is None else [sun.azimuth_deg])]
        with TileStore(b.pyramid, create=False) as st:
            fetch = st.fetcher("pyramid")
            got = reach.far_slopes(levels, lambda f: halo.assemble_frame(fetch, f),
                                   (mt.y0 * size, mt.ny * size, mt.x0 * size, mt.nx * size), (near, near), be,
                                   np.array(azs), params.refraction)
        if got is not None:
            far = got.select(slice(0, params.directions))
            sun_far = got.select(slice(len(azs) - 1, len(azs))) if sun is not None else None
    bands = tilejobs.shade_window(h, b.job, be, far=far, sun_far=sun_far, params=params)
    if b.job.carries_normals:
        bands = np.concatenate([bands, tilejobs.window_normals(h)])
    out = []
    for z, x, y in mt.tiles:
        j, i = y - mt.y0, x - mt.x0
        tile = bands[:, j * size:(j + 1) * size, i * size:(i + 1) * size]
        if not np.isfinite(tile).any():
            continue
        out.append((z, x, y, tilejobs.encode(np.ascontiguousarray(tile), b.job)[1]))
    return out


def source_relief(source: str | Path, band: int = 1) -> float:
    """Highest minus lowest height of a raster, metres, from a decimated read (at most 1024 px a side;
    overviews when it has them)."""
    from terrashade.tiles.ingest import open_raster

    with open_raster(source) as ds:
        rows, cols = ds.height, ds.width
        k = max(1, math.ceil(max(rows, cols) / 1024))
        a = ds.read(band, out_shape=(max(1, rows // k), max(1, cols // k)), masked=True).astype(np.float64)
    ok = a.compressed() if np.ma.isMaskedArray(a) else np.asarray(a).ravel()
    ok = ok[np.isfinite(ok)]
    return float(ok.max() - ok.min()) if ok.size else 0.0


def far_zooms(tasks: list[Metatile], tile_size: int, radius_m: float) -> tuple[int, int] | None:
    """The zooms a batch's far field reads (coarsest, finest), or None when the near field holds the
    whole range."""
    lo, hi = None, None
    seen: set[tuple[int, int, int]] = set()
    for mt in tasks:  # every zoom and tile row (the levels depend on the row's spacing)
        if (mt.z, mt.y0, mt.ny) in seen:
            continue
        seen.add((mt.z, mt.y0, mt.ny))
        r_px = halo.reach_pixels(radius_m, mt.z, mt.y0, tile_size, mt.ny)
        for lv in halo.far_plan(mt.z, mt.x0, mt.y0, tile_size, near_px=halo.near_pixels(r_px), reach_px=r_px,
                                nx=mt.nx, ny=mt.ny):
            lo = lv.frame.z if lo is None else min(lo, lv.frame.z)
            hi = lv.frame.z if hi is None else max(hi, lv.frame.z)
    return None if lo is None or hi is None else (lo, hi)


def build_pyramid(source: str | Path, path: Path, zooms: tuple[int, int], tile_size: int, band: int) -> str:
    """The source's zooms ``zooms`` as a tile store at ``path`` (built once per batch: the finest by
    reprojection, each coarser one by 2 x 2 averaging), for the far field of every metatile."""
    from terrashade.tiles.ingest import ingest

    path.unlink(missing_ok=True)
    with TileStore(path) as st:
        ingest(source, st, "pyramid", zooms=zooms, tile_size=tile_size, band=band, max_tiles=1 << 40)
    return str(path)


@dataclass
class Engine:
    """Where tasks run: ``sync``, ``local`` (LocalCluster) or a scheduler address."""

    scheduler: str = "local"
    workers: int | None = None
    client: Any = None  # distributed.Client
    _cluster: Any = None

    def __enter__(self) -> Engine:
        if self.client is not None or self.scheduler == "sync":
            return self
        from distributed import Client, LocalCluster

        for name in ("distributed", "tornado", "bokeh"):
            logging.getLogger(name).setLevel(logging.ERROR)
        try:
            if self.scheduler == "local":
                n = self.workers or os.cpu_count() or 1
                self._cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                             dashboard_address=":0", host="127.0.0.1", silence_logs=logging.ERROR)
                self.client = Client(self._cluster)
            else:
                self.client = Client(self.scheduler, timeout=f"{CONNECT_TIMEOUT_S}s")
        except (OSError, TimeoutError) as exc:
            raise BatchError(f"cannot reach the Dask scheduler at {self.scheduler} within {CONNECT_TIMEOUT_S:.0f} s "
                             f"({type(exc).__name__}); start one (`dask scheduler`) or use <scheduler> local") from None
        return self

    def __exit__(self, *exc: object) -> None:
        if self._cluster is not None:
            self.client.close()
            self._cluster.close()
        elif self.client is not None and self.scheduler not in ("sync", "local"):
            self.client.close()

    @property
    def name(self) -> str:
        """For the report."""
        if self.client is None:
            return "this process"
        n = self.n_workers()
        return f"Dask, {n} worker{'s' if n != 1 else ''}"

    def map(self, b: BatchJob, tasks: list[Metatile], in_flight: int | None = None
            ) -> Iterator[tuple[Metatile, list[tuple[int, int, int, bytes]]]]:
        """Metatile results as they complete, at most ``in_flight`` tasks submitted at once."""
        if self.client is None:
            for mt in tasks:
                yield mt, shade_metatile(b, mt)
            return
        yield from self.stream(shade_metatile, b, tasks, lambda mt: mt.key, OpenCLPlugin(b.backend, b.device),
                               in_flight)

    def map_stored(self, b: StoreBatch, chunks: list[tuple[tuple[int, int, int], ...]], in_flight: int | None = None
                   ) -> Iterator[tuple[tuple, list[tuple[int, int, int, bytes, bool, bool]]]]:
        """Stored-tile results (:func:`shade_stored`) of each chunk as they complete."""
        if self.client is None:
            for ch in chunks:
                yield ch, shade_stored(b, ch)
            return
        yield from self.stream(shade_stored, b, chunks, lambda ch: "stored-{}-{}-{}-{}".format(len(ch), *ch[0]),
                               OpenCLPlugin(b.backend, b.device), in_flight)

    def n_workers(self) -> int:
        """Workers of the cluster (1 in this process)."""
        if self.client is None:
            return 1
        return max(1, len(self.client.scheduler_info().get("workers", {})))

    def stream(self, fn: Callable, shared: Any, items: list, key: Callable[[Any], str],
               plugin: OpenCLPlugin, in_flight: int | None = None) -> Iterator[tuple[Any, Any]]:
        """``(item, fn(shared, item))`` as they complete on the cluster: ``shared`` is sent to every
        worker once, at most ``in_flight`` (default two per worker) tasks are out, each retried when
        its worker is lost."""
        from distributed import as_completed

        c = self.client
        c.register_plugin(plugin, name=OpenCLPlugin.name)
        limit = in_flight or 2 * self.n_workers()
        it = iter(items)
        remote = c.scatter(shared, broadcast=True)
        by_key: dict[str, object] = {}

        def submit(item: object) -> object:
            k = key(item)
            by_key[k] = item
            return c.submit(fn, remote, item, key=k, retries=3, pure=False)

        ac = as_completed([submit(item) for _, item in zip(range(limit), it, strict=False)])
        for fut in ac:
            item = by_key.pop(fut.key)
            res = fut.result()
            fut.release()
            nxt = next(it, None)
            if nxt is not None:
                ac.add(submit(nxt))
            yield item, res


def run(b: BatchJob, tasks: list[Metatile], journal: Journal, engine: Engine, *,
        progress: Callable[[int], None] | None = None,
        on_result: Callable[[int], None] | None = None) -> dict:
    """Run the tasks not yet journalled; each result goes to the journal as it arrives."""
    done = journal.done()
    todo = [mt for mt in tasks if not all((t in done) or (t in journal.empty) for t in mt.tiles)]
    skipped = sum(len(mt.tiles) for mt in tasks) - sum(len(mt.tiles) for mt in todo)
    if progress is not None and skipped:
        progress(skipped)
    written = 0
    t0 = time.perf_counter()
    for k, (mt, res) in enumerate(engine.map(b, todo)):
        got = {(z, x, y) for z, x, y, _ in res}
        journal.record([r for r in res if r[:3] not in done], [t for t in mt.tiles if t not in got])
        written += sum(1 for r in res if r[:3] not in done)
        if progress is not None:
            progress(len(mt.tiles))
        if on_result is not None:
            on_result(k)
    return {"tasks": len(todo), "tiles_written": written, "tiles_skipped": skipped,
            "seconds": time.perf_counter() - t0}
