"""``terrashade ingest``, ``export`` and ``tiles``: DEM tile pyramids in a store, out to archives,
and shaded pyramids (a raster's on Dask, or a store's layer), through :mod:`service.jobs`.

* ``ingest DEM --store S --layer L [--zooms 8-12]``: cut a georeferenced raster into a DEM tile
  pyramid in the tile store (one transaction; unchanged tiles are not rewritten).
* ``export --store S --layer L -o OUT [--encoding mapbox] [--format webp]``: DEM tiles of every
  stored zoom (or ``--zooms``) out to PMTiles, MBTiles or a z/x/y tree, in a client encoding
  (MapLibre ``raster-dem``; no data filled with the nearest valid height, see :mod:`tiles.codecs`).
* ``tiles --store S --layer L -o OUT --product shaded ...``: shade every tile of every stored zoom
  (or ``--zooms``) with its halo and write them out; results are cached in the store.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

from terrashade.service import facts
from terrashade.service.cli import options as opt
from terrashade.service.settings import Settings


def add_parsers(sub: argparse._SubParsersAction, common: argparse.ArgumentParser) -> None:
    """``ingest``, ``export`` and ``tiles``."""
    ig = sub.add_parser("ingest", parents=[common], help="cut a DEM raster into a tile pyramid in a tile store",
                        description="Reproject a georeferenced raster onto WebMercatorQuad tiles for a zoom "
                                    "range (coarser zooms by 2x2 averaging) and store them, versioned.")
    opt.add_source(ig)
    ig.add_argument("--store", type=opt.store_location, required=True, help="tile store (file, made if absent; or URL)")
    ig.add_argument("--layer", required=True, help="layer name")
    ig.add_argument("--zooms", default=None, help="zoom range, e.g. 8-12 (default: native zoom and 4 coarser)")
    ig.add_argument("--tile-size", type=int, choices=facts.TILE_SIZE_CHOICES, default=facts.TILE_SIZE,
                    help=f"tile size (default {facts.TILE_SIZE})")
    ig.add_argument("--encoding", choices=facts.STORE_ENCODINGS, default="float32",
                    help="how the store keeps the tiles (default float32: exact)")
    ig.add_argument("--band", type=opt.positive_int, default=1, help="raster band holding heights (default 1)")

    ex = sub.add_parser("export", parents=[common], help="write a layer's DEM tiles to PMTiles, MBTiles or z/x/y",
                        description="DEM tiles in a client encoding (lossless), for MapLibre raster-dem and others.")
    ex.add_argument("--store", type=opt.store_location, required=True, help="tile store (file or URL)")
    ex.add_argument("--layer", required=True, help="layer name")
    ex.add_argument("-o", "--output", type=Path, required=True,
                    help="output: NAME.pmtiles, NAME.mbtiles, or a folder for a z/x/y tree")
    ex.add_argument("--encoding", choices=facts.EXPORT_ENCODINGS, default="mapbox",
                    help="tile encoding (default mapbox Terrain-RGB)")
    ex.add_argument("--format", choices=("png", "webp"), default=None, help="container of RGB encodings (png)")
    ex.add_argument("--zooms", default=None, help="zoom range (default: all of the layer's)")

    ti = sub.add_parser("tiles", parents=[common], help="shade a tile pyramid into PMTiles, MBTiles or z/x/y",
                        description="Shade the tile pyramid of a georeferenced raster (on Dask: a local cluster "
                                    "by default, or --scheduler tcp://HOST:8786), or the stored tiles of a layer "
                                    "(--store, --layer), with halos so that shadows cross tile borders without "
                                    "seams.")
    opt.add_source(ti, store=True)
    ti.add_argument("--layer", default=None, help="layer name (with --store)")
    ti.add_argument("-o", "--output", type=Path, required=True, help="NAME.pmtiles, NAME.mbtiles or a folder")
    ti.add_argument("--scheduler", default=None,
                    help="raster batches: local (a LocalCluster, the default; or $DASK_SCHEDULER_ADDRESS), "
                         "sync (this process) or tcp://HOST:8786")
    ti.add_argument("--workers", type=opt.positive_int, default=None, help="local cluster workers (default: cores)")
    ti.add_argument("--metatile", type=opt.positive_int, default=facts.METATILE,
                    help=f"tiles per side of a task sharing one halo read (default {facts.METATILE})")
    ti.add_argument("--resume", action="store_true", help="go on from an interrupted run (its journal)")
    ti.add_argument("--overwrite", action="store_true", help="replace an output that terrashade did not write")
    ti.add_argument("--tile-size", type=int, choices=facts.TILE_SIZE_CHOICES, default=facts.TILE_SIZE,
                    help="raster batches: tile size")
    ti.add_argument("--band", type=opt.positive_int, default=1, help="raster band holding heights (default 1)")
    ti.add_argument("--product", choices=facts.TILE_PRODUCTS, default="shaded", help="tile product (default shaded)")
    ti.add_argument("--format", default=None,
                    help="tile format: png/webp (svf, ao, shaded), exr/npy/tif (vis, logvis, transfer; default exr)")
    ti.add_argument("--zooms", "--zoom", default=None,
                    help="zoom range, e.g. 8-13 (default: every zoom the layer stores; a raster's native zoom)")
    ti.add_argument("--bbox", type=opt.bbox, default=None, metavar="W,S,E,N",
                    help="only tiles meeting this box (degrees; write --bbox=-119.3,37.4,... for negative values)")
    ti.add_argument("--radius", type=opt.number, default=None, metavar="M",
                    help="horizon range, metres (default: as far as the terrain's relief rises above a 1 degree "
                         "sun, Earth curvature included; farther annuli are read from coarser zooms)")
    opt.add_directions(ti, per_product=True)
    opt.add_backend(ti)
    _store_tile_options(ti)
    ti.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    opt.add_render_options(ti)


def _lazy(name: str) -> Callable[[argparse.Namespace, Settings], int]:
    """A command run from :mod:`service.cli.tile_commands`, imported when it runs (not by every command)."""

    def run(args: argparse.Namespace, settings: Settings) -> int:
        from terrashade.service.cli import tile_commands

        fn: Callable[[argparse.Namespace, Settings], int] = getattr(tile_commands, name)
        return fn(args, settings)

    run.__name__ = name
    return run


COMMANDS = {"ingest": _lazy("cmd_ingest"), "export": _lazy("cmd_export"), "tiles": _lazy("cmd_tiles")}


def _store_tile_options(ti: argparse.ArgumentParser) -> None:
    """``tiles --store``'s own options."""
    ti.add_argument("--no-cache", action="store_true", help="do not read or write the store's result cache")
    ti.add_argument("--no-blockers", action="store_true", help="with --store: leave the layer's blockers out")
