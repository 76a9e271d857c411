"""The ``ingest``, ``export`` and ``tiles`` commands (:mod:`service.cli.tiles` parses them; this module
is imported only when one runs, with the tile store, the tile jobs and the archives)."""

from __future__ import annotations

import argparse
import hashlib
import logging
import os
import sqlite3
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from terrashade.service import facts
from terrashade.service.cli import options as opt
from terrashade.service.errors import EXIT_OK, BatchError, Interrupted, UsageError
from terrashade.service.jobs import tile_requests, tiles as tilejobs
from terrashade.service.jobs.encoding import packed_layout
from terrashade.service.jobs.lighting import (
    TileLight,
    TilePlace,
    is_raster_path,
    layer_place,
    parse_rgb,
    place_in_raster,
)
from terrashade.service.settings import Settings
from terrashade.tiles import archives, codecs, grid
from terrashade.tiles.errors import BadParameter, DiskFull
from terrashade.tiles.ingest import ingest, open_raster, parse_zooms
from terrashade.tiles.store import TileStore

log = logging.getLogger("terrashade")


def cmd_ingest(args: argparse.Namespace, settings: Settings) -> int:
    """``terrashade ingest``."""
    dem = opt.source_path(args)
    zooms = parse_zooms(args.zooms, 0) if args.zooms else None
    store = TileStore(args.store, create=True)
    t0 = time.perf_counter()
    rep = ingest(dem, store, args.layer, zooms=zooms, tile_size=args.tile_size, encoding=args.encoding, band=args.band)
    w, s, e, n = rep.bounds
    print(f"ingested {dem} into {store.location} layer {rep.layer}: zooms {rep.minzoom}-{rep.maxzoom}, "
          f"{rep.tiles} tiles ({rep.written} written, {rep.unchanged} unchanged), "
          f"bounds {w:.5f},{s:.5f},{e:.5f},{n:.5f} in {time.perf_counter() - t0:.1f} s")
    return EXIT_OK


def _zoom_range(text: str | None, available: list[int]) -> list[int]:
    """The layer's zooms within ``text`` (``8-12``, ``12``), all of them when None."""
    if not available:
        raise BadParameter("the layer holds no tiles")
    if text is None:
        return available
    lo, hi = parse_zooms(text, 0)
    zs = [z for z in available if lo <= z <= hi]
    if not zs:
        raise BadParameter(f"the layer has zooms {min(available)}-{max(available)}, none in {text}")
    return zs


def _within(box: tuple[float, ...], bbox: tuple[float, ...] | None) -> tuple[float, ...]:
    """``box`` (w, s, e, n) clipped to ``bbox`` when given."""
    if bbox is None:
        return box
    return (max(box[0], bbox[0]), max(box[1], bbox[1]), min(box[2], bbox[2]), min(box[3], bbox[3]))


def _data_bounds(store: TileStore, layer: str) -> dict:
    """An archive's ``bounds``: the layer's data (as its TileJSON and ``/layers`` give them; the
    archive adds the tiles' box as ``tile_bounds``)."""
    from terrashade.tiles.extent import layer_extent

    ext = layer_extent(store, layer)
    return {} if ext is None else {"bounds": list(ext.bounds)}


def cmd_export(args: argparse.Namespace, settings: Settings) -> int:
    """``terrashade export``."""
    store = TileStore(args.store, create=False)
    lay = store.layer(args.layer)
    enc = codecs.resolve(args.encoding, args.format)
    tiles_ = store.dem_tiles(args.layer)
    zooms = _zoom_range(args.zooms, sorted({t[0] for t in tiles_}))
    fmt = {"tiff": "tif"}.get(enc.container, enc.container)
    md: dict[str, Any] = {"name": args.layer, "type": "baselayer", "description": f"terrashade DEM layer {args.layer}",
                          "tileSize": lay.tile_size, "encoding": enc.name, **_data_bounds(store, args.layer)}
    if enc.name == "gray16":
        md.update(scale=enc.scale, offset=enc.offset)
    n = 0
    with archives.open_writer(args.output, fmt, md) as out:
        for z, x, y in tiles_:
            if z not in zooms:
                continue
            t = store.get_dem(args.layer, z, x, y)
            assert t is not None
            h = t.heights(lay.tile_size)
            same = enc.name == lay.encoding and codecs.sniff(t.data) == enc.container and \
                (enc.name in ("float32", "exr") or not np.isnan(h).any())
            data = t.data if same else codecs.encode_for_clients(h, enc)  # no data: a flat apron in RGB and gray16
            out.write(z, x, y, data)
            n += 1
    print(f"wrote {args.output} ({n} {enc.name} tiles, zooms {min(zooms)}-{max(zooms)})")
    return EXIT_OK


def cmd_tiles(args: argparse.Namespace, settings: Settings) -> int:
    """``terrashade tiles``: a raster's pyramid on Dask, or a store's layer."""
    if args.store is None:
        return _tiles_of_raster(args, settings)
    if args.layer is None:
        raise UsageError("--store needs --layer")
    return _tiles_of_store(args, settings)


def _render(args: argparse.Namespace) -> bool:
    """Whether the product is lit; a usage error for lighting options on other products."""
    render = facts.tile_product(args.product).lit
    if not render:
        opt.refuse_render_options(args, args.product)
    elif is_raster_path(args.albedo):
        raise UsageError("--albedo rasters are not supported for tiles; give a number or R,G,B")
    return render


def _tile_light(args: argparse.Namespace) -> TileLight | None:
    """The command line's lighting as the HTTP query would say it (then the CLI's job is the server's, to
    the bit), or None when it uses options a tile request cannot give (environment maps, SH light, RGB
    irradiances or albedo, specular, a view, another sun mode or glossy route)."""
    said = opt.render_options(args)
    beyond = ("sun_mode", "envmap", "envmap_scale", "envmap_rotation", "sh_light", "specular", "phong_exponent",
              "glossy", "view")
    if any(said.get(k, False) for k in beyond):
        return None
    sun_e = parse_rgb(args.sun_irradiance, "--sun-irradiance")
    sky_e = parse_rgb(args.sky_irradiance, "--sky-irradiance")
    albedo = parse_rgb(args.albedo if args.albedo is not None else f"{facts.ALBEDO:g}", "--albedo")
    if any(len(set(v.tolist())) != 1 for v in (sun_e, sky_e, albedo)):
        return None
    return TileLight(sun_azimuth=args.sun_azimuth, sun_elevation=args.sun_elevation, datetime=args.datetime,
                     sky=args.sky or facts.SKY, sky_irradiance=float(sky_e[0]), sun_irradiance=float(sun_e[0]),
                     albedo=float(albedo[0]))


def _job(args: argparse.Namespace, place: TilePlace | None, backend_id: str) -> tilejobs.TileJob:
    """The tile job of the command line (:func:`service.jobs.tile_requests.tile_job`, as the server's);
    the render products lit with the sun at ``place``."""
    light = custom = None
    if place is not None:
        light = _tile_light(args)
        if light is None:
            lighting, material, _ = opt.render_setup(args, place)
            said = {k: str(getattr(args, k)) for k in sorted(args.render_defaults)}
            for k in ("envmap", "sh_light"):  # files: their content, not only their name, keys the tiles
                if getattr(args, k) is not None:
                    said[k + "_sha256"] = hashlib.sha256(Path(getattr(args, k)).read_bytes()).hexdigest()
            custom = (lighting, material, said)
        else:
            opt.render_setup(args, place)  # its checks and warnings (a night picture)
    directions = args.directions or tilejobs.default_directions(args.product, facts.DIRECTIONS)
    return tile_requests.tile_job(args.product, args.format, light=light, place=place, backend_id=backend_id,
                                  directions=directions, radius_m=args.radius, exposure=args.exposure, custom=custom)


def _packed_layout(job: tilejobs.TileJob, size: int) -> dict:
    """``{"terrashade": {"layout": ...}}`` for the packed client products (as their TileJSON over
    HTTP), else nothing: an archive's reader finds how to decode its tiles."""
    layout = packed_layout(job.product, job.fmt, size, job.params.directions)
    return {} if layout is None else {"terrashade": {"product": job.product, "format": job.fmt, "layout": layout}}


def _tiles_of_raster(args: argparse.Namespace, settings: Settings) -> int:
    """``terrashade tiles DEM``: the pyramid of a raster, on Dask or in this process."""
    from terrashade.service.jobs import batch  # (Dask: imported for the batch only, not by every command)
    from terrashade.tiles.ingest import lonlat_bounds, native_zoom

    src = opt.source_path(args)
    if args.layer is not None or args.no_cache or args.no_blockers:
        raise UsageError("--layer, --no-cache and --no-blockers apply with --store")
    render = _render(args)
    with open_raster(src) as ds:
        native = native_zoom(ds, args.tile_size)
        place = place_in_raster(ds, args.band) if render else None
        data = _within(lonlat_bounds(ds), args.bbox)  # (the archive's bounds: the raster's, within --bbox)
    zooms = parse_zooms(args.zooms, native) if args.zooms else (native, native)
    if zooms[1] > native + 1:
        print(f"terrashade: warning: zoom {zooms[1]} is finer than the data (its native zoom is {native}): those "
              "tiles interpolate the raster", file=sys.stderr)
    out = args.output
    if out.exists() and not archives.is_ours(out) and not args.overwrite and not args.resume:
        raise UsageError(f"{out} exists and was not written by terrashade; use --overwrite to replace it")
    job = _job(args, place, f"{args.backend or settings.backend}:{args.device or settings.device}")
    tasks = batch.plan(src, zooms, args.tile_size, args.metatile, args.bbox)
    total = sum(len(t.tiles) for t in tasks)
    if not total:
        raise BadParameter("no tiles in the requested zooms and bbox")
    journal = archives.Journal(out, _signature(src, job, zooms, args), resume=args.resume)
    pyramid, bar, t0 = None, None, time.perf_counter()
    try:
        job = _with_range(src, job, args.band)
        pyramid = _far_pyramid(src, out, job, tasks, args)
        bj = batch.BatchJob(str(src.resolve()), job, args.tile_size, args.band, args.device or settings.device,
                            args.backend or settings.backend, pyramid=None if pyramid is None else str(pyramid))
        bar = opt.progress(total, args.quiet, unit="tile", desc="tiles")
        with batch.Engine(args.scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS") or "local", args.workers) as eng:
            where = eng.name
            rep = batch.run(bj, tasks, journal, eng, progress=bar.update if bar is not None else None)
    except KeyboardInterrupt:
        journal.close()
        raise Interrupted(f"interrupted; {journal.path.name} keeps the finished tiles: rerun with --resume") from None
    except DiskFull as exc:
        journal.close()
        raise DiskFull(exc.path, "free space and rerun with --resume") from None
    except BaseException:
        journal.close()
        raise
    finally:
        if bar is not None:
            bar.close()
        _remove_store(out.parent / f".{out.name}.pyramid.sqlite")
    md = {"name": f"{src.stem} {args.product}", "type": "overlay", "tileSize": args.tile_size,
          "description": f"terrashade {args.product} of {src.name}", "product": args.product,
          **_packed_layout(job, args.tile_size), "bounds": list(data)}
    try:
        n = journal.finish(archives.open_writer(out, job.fmt or "", md))
    except (OSError, sqlite3.Error) as exc:
        raise BatchError(f"writing {out} failed ({exc}); the journal is kept: rerun with --resume") from None
    dt = time.perf_counter() - t0
    print(f"wrote {out} ({n} {args.product} tiles, zooms {zooms[0]}-{zooms[1]}, {rep['tiles_skipped']} resumed, "
          f"{rep['tasks']} tasks on {where}, {dt:.1f} s, {rep['tiles_written'] / max(dt, 1e-9):.1f} tiles/s)")
    return EXIT_OK


def _signature(src: Path, job: tilejobs.TileJob, zooms: tuple[int, int], args: argparse.Namespace) -> str:
    """What a batch's journal must match to resume: the source file, the job and the tiling."""
    st = src.stat()
    return hashlib.sha256(repr((str(src.resolve()), st.st_size, st.st_mtime, job.phash, zooms, args.bbox,
                                args.metatile, args.tile_size, args.band)).encode()).hexdigest()


def _remove_store(path: Path) -> None:
    """A scratch SQLite store and its WAL files, gone (none of them may be there)."""
    for p in (path, path.with_name(path.name + "-wal"), path.with_name(path.name + "-shm")):
        p.unlink(missing_ok=True)


def _with_range(src: Path, job: tilejobs.TileJob, band: int) -> tilejobs.TileJob:
    """The job with its range resolved (default: a 1° sun's horizon over the raster's relief)."""
    from terrashade.service.jobs import batch, reach

    if job.radius_m is not None:
        return job
    return replace(job, radius_m=reach.default_radius_m(batch.source_relief(src, band), job.params.refraction))


def _far_pyramid(src: Path, out: Path, job: tilejobs.TileJob, tasks: list, args: argparse.Namespace) -> Path | None:
    """The coarser zooms of the source as a tile store beside the output, built once (None when the
    near field holds the whole range of the job, whose range is resolved)."""
    from terrashade.service.jobs import batch

    assert job.radius_m is not None
    zooms = batch.far_zooms(tasks, args.tile_size, job.radius_m)
    if zooms is None:
        return None
    path = out.parent / f".{out.name}.pyramid.sqlite"
    t0 = time.perf_counter()
    batch.build_pyramid(src, path, zooms, args.tile_size, args.band)
    log.info("far field: zooms %d-%d of the source in %.1f s (range %.0f m)", *zooms, time.perf_counter() - t0,
             job.radius_m)
    return path


def _todo(store: TileStore, args: argparse.Namespace) -> tuple[list[tuple[int, int, int]], list[int]]:
    all_tiles = store.dem_tiles(args.layer)
    zooms = _zoom_range(args.zooms, sorted({t[0] for t in all_tiles}))
    todo = [t for t in all_tiles if t[0] in zooms]
    if args.bbox is not None:
        w, s, e, n = args.bbox
        keep: set = set()
        for z in zooms:
            keep.update(grid.tiles_in_bbox(w, s, e, n, z))
        todo = [t for t in todo if t in keep]
    if not todo:
        raise BadParameter("no stored tiles in the requested zooms and bbox")
    return todo, zooms


STORED_CHUNK = 16
"""Stored tiles per Dask task."""


def _stored(store: TileStore, args: argparse.Namespace, job: tilejobs.TileJob, scene: str | None, backend: Any,
            z: int, x: int, y: int) -> tuple[bytes, bool, bool]:
    """One stored tile in this process: its bytes, whether from the cache, whether its halo was complete."""
    res = tilejobs.render_tile(tilejobs.tile_task(store, args.layer, z, x, y, job, scene), backend,
                               use_cache=not args.no_cache)
    return res.data, res.cached, bool(res.meta.get("complete", True))


def _tiles_of_store(args: argparse.Namespace, settings: Settings) -> int:
    """``terrashade tiles --store S --layer L``."""
    store = TileStore(args.store, create=False)
    lay = store.layer(args.layer)
    render = _render(args)
    todo, zooms = _todo(store, args)
    place = layer_place(store, args.layer) if render else None  # the layer's one sun, as the server's
    backend = opt.backend(args, settings)
    job = _job(args, place, tilejobs.backend_id(backend))
    scene = None if args.no_blockers else args.layer  # the layer's blockers shadow its tiles, as served
    md = {"name": f"{args.layer} {args.product}", "type": "overlay", "tileSize": lay.tile_size,
          "description": f"terrashade {args.product} of layer {args.layer}", "product": args.product,
          **_packed_layout(job, lay.tile_size), **_data_bounds(store, args.layer)}
    t0 = time.perf_counter()
    bar = opt.progress(len(todo), args.quiet, unit="tile", desc="tiles")
    hits = incomplete = 0
    scheduler = args.scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS")
    where = backend.name
    try:
        with archives.open_writer(args.output, job.fmt or "", md) as out:
            if scheduler is None and args.workers is None:  # this process, as before
                results: Any = ((z, x, y, *_stored(store, args, job, scene, backend, z, x, y)) for z, x, y in todo)
                for z, x, y, data, cached, complete in results:
                    hits, incomplete = hits + cached, incomplete + (not complete)
                    out.write(z, x, y, data)
                    if bar is not None:
                        bar.update(1)
            else:  # Dask workers read the store (a database, or a file they share) and cache what they make
                from terrashade.service.jobs import batch

                sb = batch.StoreBatch(str(args.store), args.layer, job, scene, not args.no_cache,
                                      args.backend or settings.backend, args.device or settings.device)
                chunks = [tuple(todo[i:i + STORED_CHUNK]) for i in range(0, len(todo), STORED_CHUNK)]
                with batch.Engine(scheduler or "local", args.workers) as eng:
                    where = eng.name
                    for _, res in eng.map_stored(sb, chunks):
                        for z, x, y, data, cached, complete in res:
                            hits, incomplete = hits + cached, incomplete + (not complete)
                            out.write(z, x, y, data)
                        if bar is not None:
                            bar.update(len(res))
    finally:
        if bar is not None:
            bar.close()
    if incomplete:
        print(f"terrashade: note: {incomplete} tile(s) had missing neighbours (filled from coarser zooms or "
              "treated as no data)", file=sys.stderr)
    print(f"wrote {args.output} ({len(todo)} {args.product} tiles, zooms {min(zooms)}-{max(zooms)}, {hits} from "
          f"the cache, {time.perf_counter() - t0:.1f} s, {where})")
    return EXIT_OK
