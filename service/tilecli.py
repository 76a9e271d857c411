"""The tile commands of the ``terrashade`` CLI: ``ingest``, ``export`` and ``tiles``.

* ``ingest DEM --store S --layer L [--zooms 8-12]``: cut a georeferenced raster into a DEM tile
  pyramid in the tile store (one transaction; unchanged tiles are not rewritten).
* ``export --store S --layer L -o OUT [--encoding mapbox] [--format webp]``: DEM tiles out to
  PMTiles, MBTiles or a z/x/y tree, in a client encoding (MapLibre ``raster-dem``).
* ``tiles --store S --layer L -o OUT --product shaded ...``: shade every tile of a zoom range
  with its halo and write them out; results are cached in the store.
"""

from __future__ import annotations

import argparse
import logging
import os
import sqlite3
import sys
import time
from pathlib import Path

import numpy as np

log = logging.getLogger("terrashade")


def _bbox(text: str) -> tuple[float, float, float, float]:
    try:
        w, s, e, n = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"bbox must be west,south,east,north in degrees, got {text!r}") from None
    if not (-180 <= w < e <= 180 and -90 <= s < n <= 90):
        raise argparse.ArgumentTypeError(f"bbox must have west < east within ±180 and south < north within ±90, "
                                         f"got {text!r}")
    return (w, s, e, n)


def add_parsers(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    """Add ``ingest``, ``export`` and ``tiles`` to the CLI."""
    from service.cli import _float, _positive_int, add_render_options

    ig = sub.add_parser("ingest", parents=[common], help="cut a DEM raster into a tile pyramid in a tile store",
                        description="Reproject a georeferenced raster onto WebMercatorQuad tiles for a zoom "
                                    "range (coarser zooms by 2x2 averaging) and store them, versioned.")
    src = ig.add_mutually_exclusive_group(required=True)
    src.add_argument("dem", nargs="?", type=Path, help="input DEM raster (GeoTIFF, COG, any GDAL raster)")
    src.add_argument("--demo", action="store_true", help="use the bundled demo DEM (Sierra Nevada, 30 m)")
    ig.add_argument("--store", type=Path, required=True, help="tile store (SQLite file; created if absent)")
    ig.add_argument("--layer", required=True, help="layer name")
    ig.add_argument("--zooms", default=None, help="zoom range, e.g. 8-12 (default: native zoom and 4 coarser)")
    ig.add_argument("--tile-size", type=int, choices=(256, 512), default=256, help="tile size (default 256)")
    ig.add_argument("--encoding", choices=("float32", "exr", "mapbox", "terrarium"), default="float32",
                    help="how the store keeps the tiles (default float32: exact)")
    ig.add_argument("--band", type=_positive_int, default=1, help="raster band holding heights (default 1)")

    ex = sub.add_parser("export", parents=[common], help="write a layer's DEM tiles to PMTiles, MBTiles or z/x/y",
                        description="DEM tiles in a client encoding (lossless), for MapLibre raster-dem and others.")
    ex.add_argument("--store", type=Path, required=True, help="tile store")
    ex.add_argument("--layer", required=True, help="layer name")
    ex.add_argument("-o", "--output", type=Path, required=True,
                    help="output: NAME.pmtiles, NAME.mbtiles, or a folder for a z/x/y tree")
    ex.add_argument("--encoding", choices=("mapbox", "terrarium", "gray16", "float32", "exr"), default="mapbox",
                    help="tile encoding (default mapbox Terrain-RGB)")
    ex.add_argument("--format", choices=("png", "webp"), default=None, help="container of RGB encodings (png)")
    ex.add_argument("--zooms", default=None, help="zoom range (default: all of the layer's)")

    ti = sub.add_parser("tiles", parents=[common], help="shade a tile pyramid into PMTiles, MBTiles or z/x/y",
                        description="Shade the tile pyramid of a georeferenced raster (on Dask: a local cluster "
                                    "by default, or --scheduler tcp://HOST:8786), or the stored tiles of a layer "
                                    "(--store, --layer), with halos so that shadows cross tile borders without "
                                    "seams.")
    tsrc = ti.add_mutually_exclusive_group(required=True)
    tsrc.add_argument("dem", nargs="?", type=Path, help="input DEM raster (GeoTIFF, COG, any GDAL raster)")
    tsrc.add_argument("--demo", action="store_true", help="the bundled demo DEM")
    tsrc.add_argument("--store", type=Path, help="shade a tile store's layer instead of a raster")
    ti.add_argument("--layer", default=None, help="layer name (with --store)")
    ti.add_argument("-o", "--output", type=Path, required=True, help="NAME.pmtiles, NAME.mbtiles or a folder")
    ti.add_argument("--scheduler", default=None,
                    help="raster batches: local (a LocalCluster, the default; or $DASK_SCHEDULER_ADDRESS), "
                         "sync (this process) or tcp://HOST:8786")
    ti.add_argument("--workers", type=_positive_int, default=None, help="local cluster workers (default: cores)")
    ti.add_argument("--metatile", type=_positive_int, default=4,
                    help="tiles per side of a task sharing one halo read (default 4)")
    ti.add_argument("--resume", action="store_true", help="go on from an interrupted run (its journal)")
    ti.add_argument("--overwrite", action="store_true", help="replace an output that terrashade did not write")
    ti.add_argument("--tile-size", type=int, choices=(256, 512), default=256, help="raster batches: tile size")
    ti.add_argument("--band", type=_positive_int, default=1, help="raster band holding heights (default 1)")
    ti.add_argument("--product", choices=("svf", "ao", "vis", "logvis", "shaded", "transfer"), default="shaded",
                    help="tile product (default shaded)")
    ti.add_argument("--format", default=None,
                    help="tile format: png/webp (svf, ao, shaded), exr/npy/tif (vis, logvis, transfer; default exr)")
    ti.add_argument("--zooms", "--zoom", default=None,
                    help="zoom range, e.g. 8-13 (default: the layer's finest zoom; a raster's native zoom)")
    ti.add_argument("--bbox", type=_bbox, default=None, metavar="W,S,E,N",
                    help="only tiles meeting this box (degrees; write --bbox=-119.3,37.4,... for negative values)")
    ti.add_argument("--radius", type=_float, default=5000.0, metavar="M",
                    help="halo: the horizon range carried across tile borders, metres (default 5000)")
    ti.add_argument("--directions", type=_positive_int, default=16, help="number of azimuths (default 16)")
    ti.add_argument("--backend", choices=("auto", "opencl", "numpy"), default=None, help="compute backend")
    ti.add_argument("--device", default=None, help="OpenCL device, 'P:D' or a name substring")
    ti.add_argument("--no-cache", action="store_true", help="do not read or write the store's result cache")
    ti.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    add_render_options(ti)

    sv = sub.add_parser("serve", parents=[common], help="run the HTTP tile service (FastAPI on uvicorn)",
                        description="Serve shaded and SH transfer tiles, DEM tiles and the blockers REST API; "
                                    "settings come from TERRASHADE_* environment variables (see README).")
    sv.add_argument("--host", default=None, help="address to listen on (default 127.0.0.1)")
    sv.add_argument("--port", type=int, default=None, help="port (default 8000)")
    sv.add_argument("--store", type=Path, default=None, help="tile store (default terrashade.sqlite)")
    sv.add_argument("--no-demo", action="store_true", help="do not ingest the demo DEM into an empty store")
    sv.add_argument("--workers", type=_positive_int, default=int(os.environ.get("WEB_CONCURRENCY", "1")),
                    help="worker processes, each with its own OpenCL context and hot-tile cache, sharing the "
                         "store (default $WEB_CONCURRENCY or 1)")


def _store(path: Path, create: bool):  # noqa: ANN202 - TileStore
    from tiles.store import TileStore

    return TileStore(path, create=create)


def cmd_ingest(args: argparse.Namespace) -> int:
    """``terrashade ingest``."""
    from tiles import demo_dem
    from tiles.ingest import ingest, parse_zooms

    dem = demo_dem() if args.demo else args.dem
    zooms = parse_zooms(args.zooms, 0) if args.zooms else None
    store = _store(args.store, True)
    t0 = time.perf_counter()
    rep = ingest(dem, store, args.layer, zooms=zooms, tile_size=args.tile_size, encoding=args.encoding, band=args.band)
    w, s, e, n = rep.bounds
    print(f"ingested {dem} into {args.store} layer {rep.layer}: zooms {rep.minzoom}-{rep.maxzoom}, {rep.tiles} tiles "
          f"({rep.written} written, {rep.unchanged} unchanged), bounds {w:.5f},{s:.5f},{e:.5f},{n:.5f} "
          f"in {time.perf_counter() - t0:.1f} s")
    return 0


def _zoom_range(text: str | None, available: list[int], default: str) -> list[int]:
    from tiles.ingest import parse_zooms

    if not available:
        raise ValueError("the layer holds no tiles")
    if text is None:
        return available if default == "all" else [max(available)]
    lo, hi = parse_zooms(text, 0)
    zs = [z for z in available if lo <= z <= hi]
    if not zs:
        raise ValueError(f"the layer has zooms {min(available)}-{max(available)}, none in {text}")
    return zs


def cmd_export(args: argparse.Namespace) -> int:
    """``terrashade export``."""
    from tiles import archives, codecs

    store = _store(args.store, False)
    lay = store.layer(args.layer)
    enc = codecs.resolve(args.encoding, args.format)
    tiles_ = store.dem_tiles(args.layer)
    zooms = _zoom_range(args.zooms, sorted({t[0] for t in tiles_}), "all")
    fmt = {"tiff": "tif"}.get(enc.container, enc.container)
    md = {"name": args.layer, "type": "baselayer", "description": f"terrashade DEM layer {args.layer}",
          "tileSize": lay.tile_size, "encoding": enc.name}
    if enc.name == "gray16":
        md.update(scale=enc.scale, offset=enc.offset)
    n = 0
    with archives.open_writer(args.output, fmt, md) as out:
        for z, x, y in tiles_:
            if z not in zooms:
                continue
            t = store.get_dem(args.layer, z, x, y)
            h = t.heights(lay.tile_size)
            nodata = bool(np.isnan(h).any())
            if nodata and enc.name == "gray16":
                raise ValueError(f"tile {z}/{x}/{y} has no-data pixels, which gray16 cannot hold; use another encoding")
            data = t.data if enc.name == lay.encoding and (enc.name not in ("mapbox", "terrarium") or fmt == "png") \
                else codecs.encode(h, enc, allow_nodata=nodata)
            out.write(z, x, y, data)
            n += 1
    print(f"wrote {args.output} ({n} {enc.name} tiles, zooms {min(zooms)}-{max(zooms)})")
    return 0


class TilePlace:
    """The place a tile job's sun is computed for: the centre of the job's area (one sun for every
    tile, so a batch has no lighting seams), on a north-up grid."""

    def __init__(self, lon: float, lat: float, heights: np.ndarray) -> None:
        self._lonlat = (lon, lat)
        self._h = heights
        self.shape = heights.shape

    def grid_north_deg(self) -> float:
        """Web Mercator grids are north-up: no meridian convergence."""
        return 0.0

    def centre_lonlat(self) -> tuple[float, float]:
        """Longitude and latitude of the area's centre."""
        return self._lonlat

    def read(self, rows: tuple[int, int], cols: tuple[int, int]) -> np.ndarray:
        """Heights around the centre (for the sun's altitude)."""
        return self._h[rows[0]:rows[1], cols[0]:cols[1]]


def cmd_tiles(args: argparse.Namespace) -> int:
    """``terrashade tiles``: a raster's pyramid on Dask, or a store's layer."""
    if args.store is None:
        return cmd_tiles_raster(args)
    if args.layer is None:
        from service.cli import EXIT_USAGE, CLIError

        raise CLIError("--store needs --layer", EXIT_USAGE)
    return cmd_tiles_store(args)


def _check_render_args(args: argparse.Namespace) -> bool:
    """Whether the product is rendered; a usage error for lighting options on other products."""
    from service import lights, tilejobs
    from service.cli import EXIT_USAGE, CLIError, _render_options

    render = args.product in tilejobs.RENDER_PRODUCTS
    if not render:
        given = [f"--{k.replace('_', '-')}" for k, v in _render_options(args).items() if v]
        if given:
            raise CLIError(f"{', '.join(given)} apply to the shaded and transfer products only", EXIT_USAGE)
    elif lights.is_raster_path(args.albedo):
        raise CLIError("--albedo rasters are not supported for tiles; give a number or R,G,B", EXIT_USAGE)
    return render


def _job_from_args(args: argparse.Namespace, lon: float, lat: float, heights: np.ndarray,
                   render: bool) -> object:
    """The tile job of the command line; the sun (render products) placed at ``lon, lat``."""
    from compute.terrain import TerrainParams
    from service import tilejobs
    from service.cli import _render_setup

    lighting = material = None
    describe: dict = {}
    if render:
        lighting, material, _ = _render_setup(args, TilePlace(lon, lat, heights))
        describe = {k: str(getattr(args, k)) for k in sorted(args.render_defaults)}
        describe["sun_place"] = [round(lon, 6), round(lat, 6)]
    return tilejobs.TileJob(args.product, TerrainParams(directions=args.directions), lighting, material,
                            radius_m=args.radius, fmt=args.format, exposure=args.exposure, describe=describe)


def cmd_tiles_raster(args: argparse.Namespace) -> int:
    """``terrashade tiles DEM``: the pyramid of a raster, on Dask or in this process."""
    import hashlib
    import os

    from service import batch
    from service.cli import EXIT_FAILURE, EXIT_USAGE, CLIError, _progress
    from tiles import archives, demo_dem
    from tiles.ingest import lonlat_bounds, native_zoom, open_raster, parse_zooms

    src = Path(demo_dem() if args.demo else args.dem)
    if args.layer is not None or args.no_cache:
        raise CLIError("--layer and --no-cache apply with --store", EXIT_USAGE)
    with open_raster(src) as ds:
        native = native_zoom(ds, args.tile_size)
        w, s, e, n = lonlat_bounds(ds)
        lon, lat = (w + e) / 2, (s + n) / 2
        r, c = ds.index(*_to_crs(ds, lon, lat))
        win = ((max(r - 2, 0), max(r - 2, 0) + 5), (max(c - 2, 0), max(c - 2, 0) + 5))
        patch = ds.read(args.band, window=win, masked=True).astype(np.float32).filled(np.nan)
    zooms = parse_zooms(args.zooms, native) if args.zooms else (native, native)
    if zooms[1] > native + 1:
        print(f"terrashade: warning: zoom {zooms[1]} is finer than the data (its native zoom is {native}): those "
              "tiles interpolate the raster", file=sys.stderr)
    out = args.output
    if out.exists() and not archives.is_ours(out) and not args.overwrite and not args.resume:
        raise CLIError(f"{out} exists and was not written by terrashade; use --overwrite to replace it", EXIT_USAGE)
    job = _job_from_args(args, lon, lat, patch if np.isfinite(patch).any() else np.zeros((4, 4), np.float32),
                         _check_render_args(args))
    tasks = batch.plan(src, zooms, args.tile_size, args.metatile, args.bbox)
    total = sum(len(t.tiles) for t in tasks)
    if not total:
        raise ValueError("no tiles in the requested zooms and bbox")
    st = src.stat()
    signature = hashlib.sha256(repr((str(src.resolve()), st.st_size, st.st_mtime, job.phash, zooms, args.bbox,
                                     args.metatile, args.tile_size, args.band)).encode()).hexdigest()
    bj = batch.BatchJob(str(src.resolve()), job, args.tile_size, args.band, args.device, args.backend)
    scheduler = args.scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS") or "local"
    journal = archives.Journal(out, signature, resume=args.resume)
    md = {"name": f"{src.stem} {args.product}", "type": "overlay", "tileSize": args.tile_size,
          "description": f"terrashade {args.product} of {src.name}", "product": args.product}
    bar = _progress(total, args.quiet)
    if bar is not None:
        bar.unit = "tile"
        bar.set_description("tiles")
    t0 = time.perf_counter()
    try:
        with batch.Engine(scheduler, args.workers) as eng:
            where = eng.name
            rep = batch.run(bj, tasks, journal, eng, progress=bar.update if bar is not None else None)
    except batch.BatchError as exc:
        journal.close()
        raise CLIError(str(exc), EXIT_FAILURE) from None
    except KeyboardInterrupt:
        journal.close()
        raise CLIError(f"interrupted; {journal.path.name} keeps the finished tiles: rerun with --resume", 130) from None
    except (OSError, sqlite3.OperationalError) as exc:
        journal.close()
        if "full" in str(exc) or getattr(exc, "errno", None) == 28:
            raise CLIError(f"the disk is full ({exc}); free space and rerun with --resume", EXIT_FAILURE) from None
        raise
    finally:
        if bar is not None:
            bar.close()
    try:
        n = journal.finish(archives.open_writer(out, job.fmt, md))  # type: ignore[arg-type]
    except (OSError, sqlite3.OperationalError) as exc:
        raise CLIError(f"writing {out} failed ({exc}); the journal is kept: rerun with --resume", EXIT_FAILURE) \
            from None
    dt = time.perf_counter() - t0
    print(f"wrote {out} ({n} {args.product} tiles, zooms {zooms[0]}-{zooms[1]}, {rep['tiles_skipped']} resumed, "
          f"{rep['tasks']} tasks on {where}, {dt:.1f} s, {rep['tiles_written'] / max(dt, 1e-9):.1f} tiles/s)")
    return 0


def _to_crs(ds: object, lon: float, lat: float) -> tuple[float, float]:
    from rasterio.warp import transform

    xs, ys = transform("EPSG:4326", ds.crs, [lon], [lat])  # type: ignore[attr-defined]
    return xs[0], ys[0]


def cmd_tiles_store(args: argparse.Namespace) -> int:
    """``terrashade tiles --store S --layer L``."""
    from compute import backend as backend_mod
    from service import tilejobs
    from service.cli import _progress
    from tiles import archives, grid

    store = _store(args.store, False)
    lay = store.layer(args.layer)
    render = _check_render_args(args)
    all_tiles = store.dem_tiles(args.layer)
    zooms = _zoom_range(args.zooms, sorted({t[0] for t in all_tiles}), "max")
    todo = [t for t in all_tiles if t[0] in zooms]
    if args.bbox is not None:
        w, s, e, n = args.bbox
        keep = set()
        for z in zooms:
            keep.update(grid.tiles_in_bbox(w, s, e, n, z))
        todo = [t for t in todo if t in keep]
    if not todo:
        raise ValueError("no stored tiles in the requested zooms and bbox")
    lon = lat = 0.0
    h = np.zeros((4, 4), np.float32)
    if render:  # one sun at the centre of the area
        boxes = np.array([grid.bounds(*t) for t in todo])
        lon = float((boxes[:, 0].min() + boxes[:, 2].max()) / 2)
        lat = float((boxes[:, 1].min() + boxes[:, 3].max()) / 2)
        h = store.dem_heights(args.layer, *grid.tile_for(lon, lat, max(zooms)))
        if h is None:
            h = store.dem_heights(args.layer, *todo[len(todo) // 2])
    job = _job_from_args(args, lon, lat, h, render)
    backend = backend_mod.select(args.backend, device=args.device)
    md = {"name": f"{args.layer} {args.product}", "type": "overlay", "tileSize": lay.tile_size,
          "description": f"terrashade {args.product} of layer {args.layer}", "product": args.product}
    t0 = time.perf_counter()
    bar = _progress(len(todo), args.quiet)
    hits = 0
    incomplete = 0
    try:
        with archives.open_writer(args.output, job.fmt, md) as out:  # type: ignore[arg-type]
            for z, x, y in todo:
                res = tilejobs.render_tile(store, args.layer, z, x, y, job, backend, use_cache=not args.no_cache)
                hits += res.cached
                incomplete += not res.meta.get("complete", True)
                out.write(z, x, y, res.data)
                if bar is not None:
                    bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    if incomplete:
        print(f"terrashade: note: {incomplete} tile(s) had missing neighbours (filled from coarser zooms or "
              "treated as no data)", file=sys.stderr)
    print(f"wrote {args.output} ({len(todo)} {args.product} tiles, zooms {min(zooms)}-{max(zooms)}, {hits} from "
          f"the cache, {time.perf_counter() - t0:.1f} s, {backend.name})")
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    """``terrashade serve``."""
    import secrets

    import uvicorn
    from pydantic import ValidationError

    from service.settings import Settings

    over = {k: v for k, v in (("host", args.host), ("port", args.port), ("store", args.store)) if v is not None}
    if args.no_demo:
        over["demo"] = False
    try:
        settings = Settings(**over)
    except ValidationError as exc:
        raise ValueError(f"settings: {exc.errors()[0]['loc'][0]}: {exc.errors()[0]['msg']}") from None
    token, generated, token_file = settings.write_token, False, None
    if token is None:
        token_file = Path(f"{settings.store}.token")
        token, generated = _write_token(token_file, secrets.token_urlsafe(24))
    # every worker process builds its app from the environment: pass the command line and the token on
    os.environ.update({"TERRASHADE_HOST": settings.host, "TERRASHADE_PORT": str(settings.port),
                       "TERRASHADE_STORE": str(settings.store), "TERRASHADE_DEMO": str(settings.demo).lower(),
                       "TERRASHADE_WRITE_TOKEN": token})
    if settings.demo and args.workers > 1:
        _prepare_demo(settings)  # once, before the workers race for it
    host = settings.host if ":" not in settings.host else f"[{settings.host}]"
    print(f"terrashade: viewer at http://{host}:{settings.port}/ (API docs at /docs); store {settings.store}; "
          f"{args.workers} worker process{'es' if args.workers > 1 else ''}", flush=True)
    if generated:  # shown once, when made; never logged
        print(f"terrashade: write token (made now, kept in {token_file}, set TERRASHADE_WRITE_TOKEN to choose one): "
              f"{token}", flush=True)
    elif token_file is not None:
        print(f"terrashade: write token in {token_file}", flush=True)
    uvicorn.run("service.app:app_from_env", factory=True, host=settings.host, port=settings.port,
                workers=args.workers, log_level="warning" if not args.verbose else "info")
    return 0


def _write_token(path: Path, fresh: str) -> tuple[str, bool]:
    """The write token kept in ``path`` (owner-only), made from ``fresh`` when absent; and whether it was made."""
    try:
        return path.read_text().strip(), False
    except FileNotFoundError:
        pass
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(fresh + "\n")
    return fresh, True


def _prepare_demo(settings: object) -> None:
    from tiles import demo_dem
    from tiles.ingest import ingest
    from tiles.store import TileStore

    st = TileStore(settings.store)  # type: ignore[attr-defined]
    if not st.layers():
        ingest(demo_dem(), st, "sierra", zooms=(10, 12))
    st.close()


COMMANDS = {"ingest": cmd_ingest, "export": cmd_export, "tiles": cmd_tiles, "serve": cmd_serve}
