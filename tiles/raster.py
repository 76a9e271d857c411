"""Georeferenced DEM rasters in and out (rasterio), with metric pixel spacing.

A :class:`HeightField` holds float32 metres with NaN for nodata, row 0 north, and the metric
geometry that the compute core needs: per-row east–west spacing ``dx`` and north–south
spacing ``dy`` in metres. Every georeferenced raster gets the geodesic ground spacing of each
row from GeographicLib on WGS84, projected CRSs too, so that a projection's scale error (Web
Mercator's 1/cos φ) does not distort horizons. Writes go to a temporary file in the target
folder and are renamed into place, so a failed run never leaves a partial output.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from terrashade.tiles.errors import UnreadableDEM, UnsupportedDEM

MAX_PIXELS = 1 << 31
"""Refuse rasters with more pixels than this (2 Gpx): a clear error instead of an allocation failure."""


@dataclass
class HeightField:
    """Heights in metres (float32, NaN = nodata), row 0 north, with metric spacing per row."""

    height: np.ndarray
    dx: np.ndarray
    """East–west pixel spacing per row, metres, shape (rows,)."""
    dy: np.ndarray
    """North–south spacing between row r and r+1, metres, shape (rows,) (last repeats)."""
    crs: Any = None
    transform: Any = None
    profile: dict[str, Any] = field(default_factory=dict)
    geographic: bool = False

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols)."""
        rows, cols = self.height.shape
        return rows, cols

    def row_y(self) -> np.ndarray:
        """Northing of each row centre in metres, relative to row 0 (decreasing southwards)."""
        return -np.concatenate([[0.0], np.cumsum(self.dy[:-1], dtype=np.float64)])


def ground_spacing(crs: Any, transform: Any, rows: int, cols: int) -> tuple[np.ndarray, np.ndarray]:
    """True ground spacing per row, metres, measured at the centre column on the WGS84 ellipsoid.

    Pixel centres ``(c, r)``, ``(c+1, r)`` and ``(c, r+1)`` are taken to longitude/latitude with
    PROJ (through rasterio) and the geodesic distances between them computed with GeographicLib's
    algorithm (vectorized: :func:`tiles.grid.geodesic_distance`).
    This is exact for geographic grids and removes the scale distortion of projections (Web
    Mercator's 1/cos φ, Albers' k): horizons need metres on the ground.
    """
    from rasterio.warp import transform as warp

    from terrashade.tiles.grid import geodesic_distance

    c = cols / 2.0
    r = np.arange(rows, dtype=np.float64) + 0.5
    pts = [(np.full(rows, c), r), (np.full(rows, c + 1.0), r), (np.full(rows, c), r + 1.0)]
    lonlat = []
    for cc, rr in pts:
        x = transform.c + transform.a * cc
        y = transform.f + transform.e * rr
        lon, lat = warp(crs, "EPSG:4326", x.tolist(), y.tolist())
        lonlat.append((np.asarray(lon), np.clip(np.asarray(lat), -90.0, 90.0)))
    if not all(np.all(np.isfinite(a)) for pair in lonlat for a in pair):
        raise UnsupportedDEM("the raster's pixels cannot be located on the Earth (CRS transform failed)")
    (lon0, lat0), (lon1, lat1), (lon2, lat2) = lonlat
    return geodesic_distance(lat0, lon0, lat1, lon1), geodesic_distance(lat0, lon0, lat2, lon2)


class DemReader:
    """An open DEM raster: geometry up front, heights read whole or by window.

    Use as a context manager. Raises :class:`UnreadableDEM` or :class:`UnsupportedDEM` on open.
    ``pixel_size`` (metres) is required for rasters without a georeference and overrides the
    spacing of any raster.
    """

    def __init__(self, path: str | os.PathLike[str], *, pixel_size: float | None = None, band: int = 1) -> None:
        import rasterio
        from rasterio.errors import NotGeoreferencedWarning, RasterioIOError

        p = Path(path)
        self.path = p
        self.band = band
        if not p.exists():
            raise UnreadableDEM(p, "no such file")
        if p.is_dir():
            raise UnreadableDEM(p, "is a directory")
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", NotGeoreferencedWarning)
                self._ds = rasterio.open(p)
        except (RasterioIOError, rasterio.errors.RasterioError) as exc:
            raise UnreadableDEM(p, str(exc).split("\n")[0]) from exc
        try:
            self._setup(pixel_size)
        except BaseException:
            self._ds.close()
            raise

    def _setup(self, pixel_size: float | None) -> None:
        ds, p = self._ds, self.path
        if ds.count < self.band:
            raise UnsupportedDEM(f"{p}: has {ds.count} band(s), band {self.band} requested")
        if ds.width == 0 or ds.height == 0:
            raise UnsupportedDEM(f"{p}: the raster is empty ({ds.width} x {ds.height})")
        if ds.width * ds.height > MAX_PIXELS:
            raise UnsupportedDEM(f"{p}: {ds.width} x {ds.height} pixels exceeds the {MAX_PIXELS} limit")
        dtype = np.dtype(ds.dtypes[self.band - 1])
        if not (np.issubdtype(dtype, np.integer) or np.issubdtype(dtype, np.floating)):
            raise UnsupportedDEM(f"{p}: band {self.band} holds {dtype}, not real numbers")
        self.crs, self.transform, self.profile = ds.crs, ds.transform, dict(ds.profile)
        georef = self.crs is not None and not self.transform.is_identity
        self.geographic = bool(georef and self.crs.is_geographic)
        rows, cols = ds.height, ds.width
        self.shape = (rows, cols)
        if pixel_size is not None:
            if not (math.isfinite(pixel_size) and pixel_size > 0):
                raise UnsupportedDEM(f"pixel size must be a positive number of metres, got {pixel_size}")
            dx = np.full(rows, float(pixel_size))
            dy = np.full(rows, float(pixel_size))
        elif not georef:
            raise UnsupportedDEM(f"{p}: the raster has no georeference; give the pixel size in metres (<pixel_size>)")
        elif self.transform.b != 0 or self.transform.d != 0:
            raise UnsupportedDEM(f"{p}: rotated or sheared geotransforms are not supported")
        else:
            try:
                dx, dy = ground_spacing(self.crs, self.transform, rows, cols)
            except UnsupportedDEM as exc:
                raise UnsupportedDEM(f"{p}: {exc}") from exc
        if not (np.all(dx > 0) and np.all(dy > 0)):
            raise UnsupportedDEM(f"{p}: degenerate pixel spacing (zero-size pixels)")
        self.dx = dx.astype(np.float64)
        self.dy = dy.astype(np.float64)

    @property
    def georeferenced(self) -> bool:
        """Whether the raster has a CRS and a non-identity geotransform."""
        return self.crs is not None and self.transform is not None and not self.transform.is_identity

    def centre_lonlat(self) -> tuple[float, float] | None:
        """WGS84 longitude and latitude of the raster's centre, None without a georeference."""
        pts = self._lonlat([(self.shape[1] / 2.0, self.shape[0] / 2.0)])
        return None if pts is None else pts[0]

    def grid_north_deg(self) -> float:
        """Compass bearing (degrees clockwise from true north) of the grid's up direction at the
        centre: the meridian convergence of projected CRSs, 0 for geographic or ungeoreferenced ones.
        A true azimuth A is the grid azimuth ``A − grid_north_deg()``."""
        c, r = self.shape[1] / 2.0, self.shape[0] / 2.0
        pts = self._lonlat([(c, r), (c, r - 1.0)])
        if pts is None or self.geographic:
            return 0.0
        from geographiclib.geodesic import Geodesic

        (lon0, lat0), (lon1, lat1) = pts
        return float(Geodesic.WGS84.Inverse(lat0, lon0, lat1, lon1)["azi1"])

    def _lonlat(self, colrow: list[tuple[float, float]]) -> list[tuple[float, float]] | None:
        if not self.georeferenced:
            return None
        from rasterio.warp import transform as warp

        t = self.transform
        xs = [t.c + t.a * c + t.b * r for c, r in colrow]
        ys = [t.f + t.d * c + t.e * r for c, r in colrow]
        lon, lat = warp(self.crs, "EPSG:4326", xs, ys)
        if not all(math.isfinite(v) for v in (*lon, *lat)):
            raise UnsupportedDEM(f"{self.path}: the raster's centre cannot be located on the Earth")
        return list(zip((float(v) for v in lon), (float(v) for v in lat), strict=True))

    def read(self, rows: tuple[int, int] | None = None, cols: tuple[int, int] | None = None) -> np.ndarray:
        """Heights of a window (whole raster by default) as float32 metres, NaN for nodata."""
        from rasterio.errors import RasterioError
        from rasterio.windows import Window

        r0, r1 = rows or (0, self.shape[0])
        c0, c1 = cols or (0, self.shape[1])
        try:
            data = self._ds.read(self.band, window=Window(c0, r0, c1 - c0, r1 - r0), masked=True)
        except RasterioError as exc:
            raise UnreadableDEM(self.path, f"cannot decode the pixels ({str(exc).splitlines()[0]})") from exc
        h = np.ma.filled(data.astype(np.float32), np.nan)
        h[~np.isfinite(h)] = np.nan
        return h

    def close(self) -> None:
        """Close the dataset."""
        self._ds.close()

    def __enter__(self) -> DemReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def height_field(self, height: np.ndarray | None = None) -> HeightField:
        """A :class:`HeightField` of the whole raster (reading it unless ``height`` is given)."""
        h = self.read() if height is None else height
        return HeightField(h, self.dx, self.dy, self.crs, self.transform, self.profile, self.geographic)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def read_dem(path: str | os.PathLike[str], *, pixel_size: float | None = None, band: int = 1) -> HeightField:
    """Read a whole raster band as a :class:`HeightField` (see :class:`DemReader`).

    Raises :class:`UnsupportedDEM` when every pixel is nodata.
    """
    with DemReader(path, pixel_size=pixel_size, band=band) as r:
        hf = r.height_field()
    if not np.isfinite(hf.height).any():
        raise UnsupportedDEM(f"{path}: every pixel is nodata")
    return hf


class RasterWriter:
    """Write float32 bands window by window on a DEM's grid; the file appears only on success.

    Use as a context manager: the data goes to a temporary file beside the target, renamed
    into place when the block exits cleanly and deleted when it raises.
    """

    def __init__(self, path: str | os.PathLike[str], like: DemReader | HeightField, count: int,
                 descriptions: list[str] | None = None, *, rgb: bool = False,
                 band_tags: list[dict[str, str]] | None = None) -> None:
        self.path = Path(path)
        self.band_tags = band_tags or []
        """GDAL metadata items per band (e.g. a horizon band's azimuth and north)."""
        self.rgb = rgb
        """8-bit RGB(A) (sRGB, alpha 0 on nodata) instead of float32 bands."""
        if self.path.is_dir():
            raise UnsupportedDEM(f"output {self.path} is a directory")
        self.like = like
        self.count = count
        self.descriptions = descriptions or []
        self._tmp: str | None = None
        self._ds: Any = None

    def __enter__(self) -> RasterWriter:
        import rasterio

        rows, cols = self.like.shape
        profile: dict[str, Any] = {
            "driver": "GTiff", "width": cols, "height": rows, "count": self.count, "dtype": "float32",
            "nodata": float("nan"), "compress": "deflate", "predictor": 3, "BIGTIFF": "IF_SAFER",
        }
        if self.rgb:
            if self.count not in (3, 4):
                raise ValueError(f"an RGB GeoTIFF has 3 or 4 bands, got {self.count}")
            profile.update(dtype="uint8", photometric="RGB", predictor=2)
            profile.pop("nodata")
            if self.count == 4:
                profile["alpha"] = "YES"
        if rows >= 256 and cols >= 256:
            profile.update(tiled=True, blockxsize=256, blockysize=256)
        if self.like.crs is not None:
            profile["crs"] = self.like.crs
        if self.like.transform is not None and not self.like.transform.is_identity:
            profile["transform"] = self.like.transform
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, self._tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".part", dir=self.path.parent)
        os.close(fd)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", rasterio.errors.NotGeoreferencedWarning)
            self._ds = rasterio.open(self._tmp, "w", **profile)
        for i, d in enumerate(self.descriptions, start=1):
            self._ds.set_band_description(i, d)
        for i, tags in enumerate(self.band_tags, start=1):
            self._ds.update_tags(i, **tags)
        return self

    def write(self, bands: np.ndarray, row0: int = 0, col0: int = 0) -> None:
        """Write ``bands (count, rows, cols)`` with its top-left pixel at (row0, col0)."""
        from rasterio.windows import Window

        arr = np.asarray(bands, dtype=np.uint8 if self.rgb else np.float32)
        if arr.ndim == 2:
            arr = arr[None]
        if arr.shape[0] != self.count:
            raise ValueError(f"expected {self.count} bands, got {arr.shape[0]}")
        self._ds.write(arr, window=Window(col0, row0, arr.shape[2], arr.shape[1]))

    def __exit__(self, exc_type: object, *rest: object) -> None:
        assert self._tmp is not None
        try:
            self._ds.close()
        finally:
            if exc_type is None:
                os.chmod(self._tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the usual mode
                os.replace(self._tmp, self.path)
            else:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(self._tmp)


def write_raster(
    path: str | os.PathLike[str],
    bands: np.ndarray,
    like: HeightField,
    *,
    descriptions: list[str] | None = None,
) -> None:
    """Write ``bands (count, rows, cols)`` float32 on ``like``'s grid and georeference, atomically."""
    arr = np.asarray(bands, dtype=np.float32)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.shape[1:] != like.shape:
        raise ValueError(f"bands {arr.shape[1:]} do not match the DEM grid {like.shape}")
    with RasterWriter(path, like, arr.shape[0], descriptions) as w:
        w.write(arr)
