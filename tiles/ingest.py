"""Ingest a georeferenced raster (GeoTIFF, COG, any GDAL raster) into a DEM tile pyramid.

The finest zoom is cut by reprojecting the source onto each WebMercatorQuad tile with rasterio
(:data:`FINE_RESAMPLING`, ``cubic``, where the tile's pixels are at most 1.5 times the source's,
``average`` where they are coarser still, nodata kept as NaN); each coarser zoom averages its four
children (NaN-aware 2 × 2 means), the way overviews are built. Not ``bilinear``: onto a grid
turned against the source's (a UTM or Albers raster) at nearly its resolution, GDAL's bilinear
blurs (it widens its kernel for the turned window) and weighs the source pixels unevenly from one
tile pixel to the next, which shows the source lattice as a diagonal cross-hatch in the slopes of
lit tiles. On the demo DEM's z12 tiles cubic cuts the RMS slope error from 0.65° to 0.14° and the
cross-hatch nine-fold, for 12 % more time (``tests/benchmarks/study_resampling.py``).

Heights are resampled, never encoded RGB. Tiles without any data are skipped; a re-ingest writes
only the tiles whose bytes change, so caches are invalidated only where the DEM did. The whole
ingest is one store transaction: it lands completely or not at all.
"""

from __future__ import annotations

import contextlib
import math
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from terrashade.tiles import grid
from terrashade.tiles.errors import BadParameter, IngestTooLarge, UnreadableDEM, UnsupportedDEM
from terrashade.tiles.store import TileStore

Dataset = Any
"""An open rasterio dataset (``rasterio.io.DatasetReader``; rasterio ships no type information)."""

MAX_INGEST_TILES = 200_000
FINE_RESAMPLING = "cubic"
"""The kernel (a rasterio ``Resampling`` name) of tiles not much coarser than the source."""


@dataclass(frozen=True)
class IngestReport:
    """What an ingest wrote."""

    layer: str
    minzoom: int
    maxzoom: int
    tiles: int
    written: int
    unchanged: int
    bounds: tuple[float, float, float, float]


def open_raster(path: str | Path):  # noqa: ANN202 - rasterio dataset
    """An open georeferenced raster, or :class:`UnreadableDEM` / :class:`UnsupportedDEM`."""
    import rasterio
    from rasterio.errors import RasterioIOError

    p = Path(path)
    if not p.exists():
        raise UnreadableDEM(p, "no such file")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
            ds = rasterio.open(p)
    except (RasterioIOError, rasterio.errors.RasterioError) as exc:
        raise UnreadableDEM(p, str(exc).split("\n")[0]) from exc
    if ds.crs is None or ds.transform.is_identity:
        ds.close()
        raise UnsupportedDEM(f"{p}: has no georeference; tiles need one")
    return ds


TIFF_MAGIC = (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+")
"""Classic and Big TIFF, either byte order: what a GeoTIFF or COG upload must start with."""
UPLOAD_GDAL_ENV = {"GDAL_DISABLE_READDIR_ON_OPEN": "EMPTY_DIR", "GDAL_PAM_ENABLED": "NO",
                   "CPL_VSIL_CURL_ALLOWED_EXTENSIONS": ".none", "GDAL_HTTP_MAX_RETRY": "0",
                   "GTIFF_IGNORE_READ_ERRORS": "NO"}
"""GDAL settings while an upload is read: no sibling files (world files, .aux.xml, .ovr, .msk),
no network."""
MAX_UPLOAD_PIXELS = 1 << 28
"""Pixels an uploaded raster may declare (its header is read before any pixel)."""


@contextlib.contextmanager
def open_upload(data: bytes) -> Iterator[Dataset]:
    """An uploaded GeoTIFF/COG, read from memory with GDAL's GTiff driver only (no other format,
    no sibling or network file a format could refer to), or :class:`UnsupportedDEM`."""
    import rasterio
    from rasterio.errors import RasterioError
    from rasterio.io import MemoryFile

    if not isinstance(data, bytes | bytearray) or data[:4] not in TIFF_MAGIC:
        raise UnsupportedDEM("the upload is not a GeoTIFF: uploads must be GeoTIFF or COG (a TIFF file, "
                             "starting with II*, MM*, II+ or MM+); other raster formats are refused")
    with rasterio.Env(**UPLOAD_GDAL_ENV), MemoryFile(bytes(data), ext=".tif") as mem:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
                ds = mem.open(driver="GTiff")
        except RasterioError as exc:
            raise UnreadableDEM("the upload", "not a readable GeoTIFF (" + str(exc).split("\n")[0].replace(
                mem.name, "upload") + ")") from None
        with ds:
            if ds.driver != "GTiff":
                raise UnsupportedDEM(f"the upload was read as {ds.driver}, not GeoTIFF")
            if ds.crs is None or ds.transform.is_identity:
                raise UnsupportedDEM("the upload has no georeference; tiles need one")
            if ds.width * ds.height > MAX_UPLOAD_PIXELS:
                raise IngestTooLarge(f"the upload declares {ds.width} x {ds.height} pixels; at most "
                                     f"{MAX_UPLOAD_PIXELS} are read")
            yield ds


def plan_tiles(ds: Dataset, zooms: tuple[int, int]) -> int:
    """How many tiles an ingest of ``zooms`` makes at most (every zoom's cover of the raster's
    bounds), counted before any pixel is read."""
    w, s, e, n = lonlat_bounds(ds)
    total = 0
    for z in range(zooms[0], zooms[1] + 1):
        x0, y0 = grid.tile_for(w, n, z)[1:]
        x1, y1 = grid.tile_for(min(e, 180.0 - 1e-9), s, z)[1:]
        total += (abs(x1 - x0) + 1) * (abs(y1 - y0) + 1)
    return total


def lonlat_bounds(ds: Dataset) -> tuple[float, float, float, float]:
    """The raster's (west, south, east, north), clamped to the Web Mercator latitude limit."""
    from rasterio.warp import transform_bounds

    w, s, e, n = transform_bounds(ds.crs, "EPSG:4326", *ds.bounds, densify_pts=21)
    lim = grid.MAX_LATITUDE - 1e-9
    return (max(w, -180.0), max(s, -lim), min(e, 180.0), min(n, lim))


def native_zoom(ds: Dataset, size: int) -> int:
    """The zoom whose ground pixel size is nearest (in log scale) to the raster's own."""
    from terrashade.tiles.raster import ground_spacing

    dx, dy = ground_spacing(ds.crs, ds.transform, ds.height, ds.width)
    native = float(np.median(np.concatenate([dx, dy])))
    w, s, e, n = lonlat_bounds(ds)
    lat = math.radians(0.5 * (s + n))
    z = math.log2(2.0 * grid.ORIGIN_SHIFT * math.cos(lat) / (size * native))
    return int(min(max(round(z), 0), grid.MAX_ZOOM))


def parse_zooms(text: str | None, default_max: int) -> tuple[int, int]:
    """``"8-12"``, ``"12"`` or None (→ ``default_max − 4 … default_max``) as ``(minzoom, maxzoom)``."""
    if text is None:
        return (max(default_max - 4, 0), default_max)
    try:
        parts = [int(p) for p in str(text).split("-")]
    except ValueError as exc:
        raise BadParameter(f"zooms must look like 12 or 8-12, got {text!r}") from exc
    lo, hi = parts[0], parts[-1]
    if len(parts) > 2 or not 0 <= lo <= hi <= grid.MAX_ZOOM:
        raise BadParameter(f"zooms must look like 12 or 8-12 within 0..{grid.MAX_ZOOM}, got {text!r}")
    return (lo, hi)


def reproject_window(ds: Dataset, frame: grid.TileFrame, band: int = 1, *,
                     resampling: str | None = None) -> np.ndarray:
    """The source reprojected onto a frame of Web Mercator global pixels, float32, NaN where there
    is no data: :data:`FINE_RESAMPLING` where the frame's pixels are at most 1.5 times the source's,
    ``average`` where coarser (``resampling``, a rasterio ``Resampling`` name, overrides the choice)."""
    import rasterio
    from affine import Affine
    from rasterio.warp import Resampling, reproject

    res = grid.pixel_size_m(frame.z, frame.size)
    minx = frame.col0 * res - grid.ORIGIN_SHIFT
    maxy = grid.ORIGIN_SHIFT - frame.row0 * res
    dst = np.full((frame.rows, frame.cols), np.nan, dtype=np.float32)
    src_res = min(abs(ds.transform.a), abs(ds.transform.e))
    if ds.crs.is_projected:
        edges = grid.row_latitude(frame.z, np.array([frame.row0, frame.row0 + frame.rows], dtype=np.float64),
                                  frame.size)
        lat = math.radians(0.5 * float(edges[0] + edges[1]))
        coarser = res * math.cos(lat) > 1.5 * src_res * ds.crs.linear_units_factor[1]
    else:
        coarser = res / 111_320.0 > 1.5 * src_res
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reproject(
            source=rasterio.band(ds, band), destination=dst,
            src_nodata=ds.nodata, dst_nodata=np.nan,
            dst_transform=Affine(res, 0.0, minx, 0.0, -res, maxy), dst_crs="EPSG:3857",
            resampling=Resampling[resampling or ("average" if coarser else FINE_RESAMPLING)],
        )
    return dst


def _downsample(children: dict[tuple[int, int], np.ndarray], size: int) -> np.ndarray:
    """A parent tile from its (up to four) children, each averaged 2 × 2 (NaN-aware)."""
    out = np.full((size, size), np.nan, dtype=np.float32)
    half = size // 2
    for (dx, dy), c in children.items():
        b = c.reshape(half, 2, half, 2)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            m = np.nanmean(b, axis=(1, 3))
        out[dy * half:(dy + 1) * half, dx * half:(dx + 1) * half] = m
    return out


def ingest(path: str | Path | Dataset, store: TileStore, layer: str, *, zooms: tuple[int, int] | None = None,
           tile_size: int = 256, encoding: str = "float32", band: int = 1,
           progress: Callable[[int], None] | None = None, max_tiles: int = MAX_INGEST_TILES,
           name: str | None = None) -> IngestReport:
    """Cut ``path`` (a file, or a dataset already open, e.g. :func:`open_upload`) into tiles of
    ``layer`` for ``zooms`` (default: the raster's native zoom and four coarser ones); one
    transaction. More than ``max_tiles`` tiles (all zooms, counted from the bounds before any
    pixel is read, a 512-px tile counting four) is :class:`IngestTooLarge`."""
    size = grid.check_size(tile_size)
    local = Path(path) if isinstance(path, str | Path) else None
    source: contextlib.AbstractContextManager[Any] = contextlib.nullcontext(path) if local is None \
        else open_raster(local)
    with source as ds:
        label = str(path) if local is not None else (name or "the upload")
        if ds.count < band:
            raise UnsupportedDEM(f"{label}: has {ds.count} band(s), band {band} requested")
        zmin, zmax = zooms if zooms is not None else parse_zooms(None, native_zoom(ds, size))
        for zz in (zmin, zmax):
            grid.check_tile(zz, 0, 0)
        planned = plan_tiles(ds, (zmin, zmax)) * (size // 256) ** 2  # in 256-px tiles
        if planned > max_tiles:
            raise IngestTooLarge(f"{label}: zooms {zmin}-{zmax} would make up to {planned} 256-px tiles, more than the "
                                 f"limit of {max_tiles}; ingest fewer or coarser zooms")
        bounds = lonlat_bounds(ds)
        base = grid.tiles_in_bbox(*bounds, zmax)
        attrs = {"source": local.name if local is not None else label, "crs": str(ds.crs)}
        level: dict[tuple[int, int], np.ndarray] = {}
        for _, x, y in base:
            a = reproject_window(ds, grid.TileFrame.for_tile(zmax, x, y, size), band)
            if np.any(np.isfinite(a)):
                level[(x, y)] = a
            if progress is not None:
                progress(1)
    if not level:
        raise UnsupportedDEM(f"{label}: every pixel is nodata")
    pyramid = {zmax: level}
    for z in range(zmax - 1, zmin - 1, -1):
        parents: dict[tuple[int, int], dict[tuple[int, int], np.ndarray]] = {}
        for (x, y), a in pyramid[z + 1].items():
            parents.setdefault((x >> 1, y >> 1), {})[(x & 1, y & 1)] = a
        pyramid[z] = {k: _downsample(ch, size) for k, ch in parents.items()}
    written = unchanged = total = 0
    with store.bulk() as w:
        w.create_layer(layer, tile_size=size, encoding=encoding, exist_ok=True, attrs=attrs)
        for z in range(zmin, zmax + 1):
            for (x, y), a in sorted(pyramid[z].items(), key=lambda kv: (kv[0][1], kv[0][0])):
                total += 1
                if w.put_dem(layer, z, x, y, a, allow_nodata=True, skip_unchanged=True):
                    written += 1
                else:
                    unchanged += 1
    return IngestReport(layer, zmin, zmax, total, written, unchanged, bounds)
