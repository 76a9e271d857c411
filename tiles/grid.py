"""Tile math on the OGC WebMercatorQuad grid (morecantile), with geodesic ground spacing.

Conventions (also in ``compute/README.md``): XYZ addressing ``z/x/y``, x east from −180°, y south
from the top (MBTiles' TMS rows are flipped only inside :mod:`tiles.archives`); tiles are
``size`` × ``size`` pixels with ``size`` 256 or 512; a *global pixel* of zoom z is ``(row, col)``
in the ``2^z·size``-pixel square of the whole level, pixel centres at ``+0.5``.

Ground spacing is measured on the WGS84 ellipsoid with GeographicLib: the east–west spacing of a
row is the geodesic between two adjacent pixel centres of that row, the north–south spacing the
geodesic between the centres of a row and the next. Web Mercator pixels are not square on the
ground (the ratio is ``(1 − e² sin²φ)/(1 − e²)``, up to 0.67 % at the equator) and shrink with
``cos φ`` row by row, so both arrays are per row.

:class:`TileFrame` places a raster of global pixels (a tile, or a tile with a halo) in metres:
the frame of :class:`compute.horizon.sweeps.Grid` (x east = ``(c − (W−1)/2)·dx[r]``, y north = the
row's northing from the centre row, z = height), and the true local east–north–up frame of
the centre on the ellipsoid (through geocentric coordinates, PROJ).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from terrashade.tiles.errors import TileOutOfGrid

TILE_SIZES = (256, 512)
MAX_ZOOM = 24
EARTH_A = 6378137.0
"""Web Mercator sphere radius (WGS84 semi-major axis), metres."""
MAX_LATITUDE = 85.0511287798066
ORIGIN_SHIFT = math.pi * EARTH_A


@lru_cache(maxsize=1)
def tms():  # noqa: ANN201 - morecantile.TileMatrixSet
    """The morecantile ``WebMercatorQuad`` tile matrix set."""
    import morecantile

    return morecantile.tms.get("WebMercatorQuad")


def _int(v: object, name: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int | np.integer):
        raise TileOutOfGrid(f"{name} must be an integer, got {v!r}")
    return int(v)


def check_size(size: object) -> int:
    """The tile size, or :class:`TileOutOfGrid` unless it is 256 or 512."""
    s = _int(size, "tile size")
    if s not in TILE_SIZES:
        raise TileOutOfGrid(f"tile size must be 256 or 512 pixels, got {s}")
    return s


def check_tile(z: object, x: object, y: object) -> tuple[int, int, int]:
    """``(z, x, y)`` as ints, or :class:`TileOutOfGrid` naming the coordinate that is off the grid."""
    z, x, y = _int(z, "z"), _int(x, "x"), _int(y, "y")
    if not 0 <= z <= MAX_ZOOM:
        raise TileOutOfGrid(f"zoom {z} outside 0..{MAX_ZOOM}")
    n = 1 << z
    if not 0 <= x < n:
        raise TileOutOfGrid(f"x {x} outside 0..{n - 1} at zoom {z}")
    if not 0 <= y < n:
        raise TileOutOfGrid(f"y {y} outside 0..{n - 1} at zoom {z}")
    return z, x, y


def bounds(z: int, x: int, y: int) -> tuple[float, float, float, float]:
    """``(west, south, east, north)`` in degrees."""
    import morecantile

    z, x, y = check_tile(z, x, y)
    b = tms().bounds(morecantile.Tile(x, y, z))
    return (b.left, b.bottom, b.right, b.top)


def xy_bounds(z: int, x: int, y: int) -> tuple[float, float, float, float]:
    """``(minx, miny, maxx, maxy)`` in EPSG:3857 metres."""
    import morecantile

    z, x, y = check_tile(z, x, y)
    b = tms().xy_bounds(morecantile.Tile(x, y, z))
    return (b.left, b.bottom, b.right, b.top)


def parent(z: int, x: int, y: int, zoom: int | None = None) -> tuple[int, int, int]:
    """The ancestor at ``zoom`` (default ``z − 1``)."""
    import morecantile

    z, x, y = check_tile(z, x, y)
    zoom = z - 1 if zoom is None else _int(zoom, "zoom")
    if not 0 <= zoom < z:
        raise TileOutOfGrid(f"a parent of a zoom-{z} tile must have a zoom in 0..{z - 1}, got {zoom}")
    t = tms().parent(morecantile.Tile(x, y, z), zoom=zoom)[0]
    return (t.z, t.x, t.y)


def children(z: int, x: int, y: int) -> list[tuple[int, int, int]]:
    """The four children, in morecantile's order (NW, NE, SE, SW)."""
    import morecantile

    z, x, y = check_tile(z, x, y)
    if z >= MAX_ZOOM:
        raise TileOutOfGrid(f"zoom {z} tiles have no children on this grid (max zoom {MAX_ZOOM})")
    return [(t.z, t.x, t.y) for t in tms().children(morecantile.Tile(x, y, z))]


def neighbour(z: int, x: int, y: int, dx: int, dy: int) -> tuple[int, int, int] | None:
    """The tile ``dx`` east and ``dy`` south; x wraps around the antimeridian, None past a pole."""
    z, x, y = check_tile(z, x, y)
    n = 1 << z
    yy = y + int(dy)
    if not 0 <= yy < n:
        return None
    return (z, (x + int(dx)) % n, yy)


def neighbours(z: int, x: int, y: int) -> dict[tuple[int, int], tuple[int, int, int] | None]:
    """The eight neighbours keyed by ``(dx, dy)`` offset (see :func:`neighbour`)."""
    return {(dx, dy): neighbour(z, x, y, dx, dy) for dy in (-1, 0, 1) for dx in (-1, 0, 1) if dx or dy}


def tile_for(lon: float, lat: float, z: int) -> tuple[int, int, int]:
    """The tile holding a point (longitude, latitude in degrees)."""
    if not (math.isfinite(lon) and math.isfinite(lat) and -180.0 <= lon <= 180.0 and abs(lat) <= MAX_LATITUDE):
        raise TileOutOfGrid(f"({lon}, {lat}) is outside the WebMercatorQuad grid (|lat| <= {MAX_LATITUDE:.4f})")
    z = _int(z, "z")
    check_tile(z, 0, 0)
    t = tms().tile(lon, lat, z)
    n = 1 << z
    return (z, min(max(t.x, 0), n - 1), min(max(t.y, 0), n - 1))


def tiles_in_bbox(west: float, south: float, east: float, north: float, zoom: int) -> list[tuple[int, int, int]]:
    """Every zoom-``zoom`` tile that intersects a lon/lat box, in row-major order."""
    check_tile(zoom, 0, 0)
    return sorted(((t.z, t.x, t.y) for t in tms().tiles(west, south, east, north, [zoom])), key=lambda t: (t[2], t[1]))


# --- pixels ------------------------------------------------------------------------------------

def pixel_size_m(z: int, size: int = 256) -> float:
    """Projected (EPSG:3857) pixel size at zoom ``z``: ``2πa / (size·2^z)``."""
    return 2.0 * ORIGIN_SHIFT / (check_size(size) * (1 << z))


def row_latitude(z: int, rows: np.ndarray, size: int = 256) -> np.ndarray:
    """Latitude (degrees) at global fractional row ``rows`` (0 = top edge of the level)."""
    y = ORIGIN_SHIFT - np.asarray(rows, dtype=np.float64) * pixel_size_m(z, size)
    return np.degrees(2.0 * np.arctan(np.exp(y / EARTH_A)) - 0.5 * math.pi)


def col_longitude(z: int, cols: np.ndarray, size: int = 256) -> np.ndarray:
    """Longitude (degrees) at global fractional column ``cols`` (not wrapped)."""
    return np.asarray(cols, dtype=np.float64) * (360.0 / (check_size(size) * (1 << z))) - 180.0


def lonlat_to_global_pixel(z: int, lon: np.ndarray, lat: np.ndarray, size: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """Global fractional ``(row, col)`` of points; pixel ``(r, c)`` has its centre at ``(r + 0.5, c + 0.5)``."""
    lat = np.asarray(lat, dtype=np.float64)
    lon = np.asarray(lon, dtype=np.float64)
    if np.any(~np.isfinite(lat)) or np.any(np.abs(lat) > MAX_LATITUDE) or np.any(~np.isfinite(lon)):
        raise TileOutOfGrid(f"latitudes must be finite and within ±{MAX_LATITUDE:.4f}°, longitudes finite")
    res = pixel_size_m(z, size)
    y = EARTH_A * np.log(np.tan(0.25 * math.pi + 0.5 * np.radians(lat)))
    return (ORIGIN_SHIFT - y) / res, (lon + 180.0) * (check_size(size) * (1 << z)) / 360.0


def on_pixels(box: list[float] | tuple[float, ...], z: int, size: int,
              within: list[float] | tuple[float, ...]) -> list[float]:
    """A lon/lat box ``(w, s, e, n)`` grown to whole pixels of zoom ``z``, within ``within``."""
    (r0, r1), (c0, c1) = lonlat_to_global_pixel(z, np.array([box[0], box[2]]), np.array([box[3], box[1]]), size)
    rows = np.array([math.floor(r0 + 1e-3), math.ceil(r1 - 1e-3)], dtype=np.float64)
    cols = np.array([math.floor(c0 + 1e-3), math.ceil(c1 - 1e-3)], dtype=np.float64)
    (w, e), (n, s) = col_longitude(z, cols, size), row_latitude(z, rows, size)
    return [max(float(w), within[0]), max(float(s), within[1]), min(float(e), within[2]), min(float(n), within[3])]


@lru_cache(maxsize=1)
def _geod():  # noqa: ANN202 - pyproj.Geod
    from pyproj import Geod

    return Geod(ellps="WGS84")


_SPACING: dict[tuple[int, int, int], tuple[float, float]] = {}
_SPACING_KEEP = 1 << 16


def geodesic_distance(lat0: np.ndarray, lon0: np.ndarray, lat1: np.ndarray, lon1: np.ndarray) -> np.ndarray:
    """WGS84 geodesic distances, metres, vectorized: Karney's GeographicLib algorithm in C (through
    pyproj's ``Geod``), the same numbers as ``geographiclib``'s ``Inverse`` one call per pair."""
    return np.asarray(_geod().inv(np.asarray(lon0, np.float64), np.asarray(lat0, np.float64),
                                              np.asarray(lon1, np.float64), np.asarray(lat1, np.float64))[2],
                      dtype=np.float64)


def _rows_spacing_of(z: int, size: int, rows: np.ndarray) -> np.ndarray:
    """``(len(rows), 2)`` geodesic (E–W, N–S) spacing of global rows at zoom z (x does not matter on this
    grid), kept per row."""
    n_rows = size << z
    todo = sorted({int(r) for r in rows if (z, size, int(r)) not in _SPACING})
    if todo:
        t = np.array(todo)
        lat = row_latitude(z, t + 0.5, size)
        nxt = np.where(t + 1 < n_rows, t + 1, t - 1)  # the bottom row measures to the row above
        lat2 = row_latitude(z, nxt + 0.5, size)
        zero = np.zeros_like(lat)
        ew = geodesic_distance(lat, zero, lat, zero + 360.0 / n_rows)
        ns = geodesic_distance(lat, zero, lat2, zero)
        if len(_SPACING) + len(todo) > _SPACING_KEEP:
            _SPACING.clear()
        _SPACING.update({(z, size, r): (float(a), float(b)) for r, a, b in zip(todo, ew, ns, strict=True)})
    return np.array([_SPACING[(z, size, int(r))] for r in rows]).reshape(-1, 2)


def rows_spacing(z: int, row0: int, rows: int, size: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """Per-row ``(dx, dy)`` metres of global rows ``row0 … row0 + rows − 1`` (rows past a pole mirror).

    ``dy[r]`` is the distance from row r to row r + 1, as :class:`tiles.raster.HeightField` holds it.
    """
    size = check_size(size)
    n_rows = size << z
    g = np.arange(row0, row0 + rows)
    g = np.where(g < 0, -1 - g, np.where(g >= n_rows, 2 * n_rows - 1 - g, g))  # mirror past the poles
    pairs = _rows_spacing_of(z, size, g)
    return pairs[:, 0].copy(), pairs[:, 1].copy()


def ground_spacing(z: int, x: int, y: int, size: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """Ground pixel spacing of a tile, metres per row: ``(dx, dy)``, arrays of ``size`` each.

    ``dx`` east–west between adjacent pixel centres of each row; ``dy`` north–south from each row's
    centre to the next row's (geodesics on WGS84, GeographicLib).
    """
    z, x, y = check_tile(z, x, y)
    size = check_size(size)
    return rows_spacing(z, y * size, size, size)


# --- frames ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class TileFrame:
    """A raster of zoom-``z`` global pixels ``[row0, row0 + rows) × [col0, col0 + cols)`` in metres.

    ``dx``/``dy`` are per-row ground spacings; ``ys`` the northing of each row relative to the
    centre row, built exactly as :meth:`compute.horizon.sweeps.Grid.from_spacing` builds it, so
    ``Grid.from_spacing(f.dx, f.dy, origin=f.origin, line_spacing=f.line_spacing)`` is this frame.
    """

    z: int
    row0: int
    col0: int
    rows: int
    cols: int
    size: int = 256

    @classmethod
    def for_tile(cls, z: int, x: int, y: int, size: int = 256, halo: int = 0) -> TileFrame:
        """A tile's own frame, grown by ``halo`` pixels on every side."""
        z, x, y = check_tile(z, x, y)
        size = check_size(size)
        return cls(z, y * size - halo, x * size - halo, size + 2 * halo, size + 2 * halo, size)

    @property
    def origin(self) -> tuple[int, int]:
        """Global ``(row, col)`` of the first pixel: the sweep lines' anchor."""
        return (self.row0, self.col0)

    @property
    def line_spacing(self) -> tuple[float, float]:
        """Square nominal spacing for :class:`compute.horizon.sweeps.Grid`: sweep-line directions are then
        Web Mercator pixel-space azimuths (conformal on the sphere; on WGS84 they differ from ground
        azimuths by less than 0.2°), the same lines for every tile of a zoom, so windows of
        neighbouring tiles shade without seams. Distances stay geodesic (``dx``, ``ys``)."""
        s = float(np.mean(self.dx))
        return (s, s)

    @property
    def spacing(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-row ``(dx, dy)`` in metres."""
        return rows_spacing(self.z, self.row0, self.rows, self.size)

    @property
    def dx(self) -> np.ndarray:
        """East–west spacing per row, metres."""
        return self.spacing[0]

    @property
    def dy(self) -> np.ndarray:
        """North–south spacing from each row to the next, metres."""
        return self.spacing[1]

    @property
    def ys(self) -> np.ndarray:
        """Northing of each row centre from the centre row, metres (north positive)."""
        y = -np.concatenate([[0.0], np.cumsum(self.dy[:-1])])
        return y - 0.5 * (y[0] + y[-1])

    @property
    def centre_lonlat(self) -> tuple[float, float]:
        """Longitude and latitude (degrees) of the raster's centre."""
        r = self.row0 + 0.5 * self.rows
        c = self.col0 + 0.5 * self.cols
        return (float(col_longitude(self.z, np.array([c]), self.size)[0]),
                float(row_latitude(self.z, np.array([r]), self.size)[0]))

    # pixels <-> lon/lat
    def pixel(self, lon: np.ndarray, lat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fractional ``(row, col)`` in this raster (pixel centres at integers); longitudes are
        unwrapped to the raster's side of the antimeridian."""
        gr, gc = lonlat_to_global_pixel(self.z, lon, lat, self.size)
        width = self.size << self.z
        mid = self.col0 + 0.5 * self.cols
        gc = gc + width * np.round((mid - gc) / width)
        return gr - 0.5 - self.row0, gc - 0.5 - self.col0

    def lonlat(self, row: np.ndarray, col: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Longitude (wrapped to −180…180) and latitude of fractional pixel positions."""
        lon = col_longitude(self.z, np.asarray(col, dtype=np.float64) + 0.5 + self.col0, self.size)
        lat = row_latitude(self.z, np.asarray(row, dtype=np.float64) + 0.5 + self.row0, self.size)
        return (lon + 180.0) % 360.0 - 180.0, lat

    # pixels <-> grid metres
    def _row_interp(self, row: np.ndarray, arr: np.ndarray) -> np.ndarray:
        idx = np.arange(self.rows, dtype=np.float64)
        out = np.interp(row, idx, arr)
        if self.rows > 1:  # extrapolate linearly past the raster
            lo = arr[0] + (row - 0) * (arr[1] - arr[0])
            hi = arr[-1] + (row - (self.rows - 1)) * (arr[-1] - arr[-2])
            out = np.where(row < 0, lo, np.where(row > self.rows - 1, hi, out))
        return out

    def to_local(self, lon: np.ndarray, lat: np.ndarray, height: np.ndarray) -> np.ndarray:
        """``(N, 3)`` grid-frame metres ``[x east, y north, z = height]`` (see the class doc)."""
        lon, lat, height = (np.atleast_1d(np.asarray(a, dtype=np.float64)) for a in (lon, lat, height))
        row, col = self.pixel(lon, lat)
        x = (col - 0.5 * (self.cols - 1)) * self._row_interp(row, self.dx)
        y = self._row_interp(row, self.ys)
        return np.stack([x, y, np.broadcast_to(height, x.shape)], axis=1)

    def from_local(self, xyz: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`to_local`: ``(N, 3)`` ``[lon, lat, height]``."""
        p = np.atleast_2d(np.asarray(xyz, dtype=np.float64))
        ys = self.ys
        idx = np.arange(self.rows, dtype=np.float64)
        row = np.interp(-p[:, 1], -ys, idx)  # ys decreases with the row
        if self.rows > 1:
            step = (ys[0] - ys[-1]) / (self.rows - 1)
            row = np.where(p[:, 1] > ys[0], (ys[0] - p[:, 1]) / step,
                           np.where(p[:, 1] < ys[-1], self.rows - 1 + (ys[-1] - p[:, 1]) / step, row))
        col = p[:, 0] / self._row_interp(row, self.dx) + 0.5 * (self.cols - 1)
        lon, lat = self.lonlat(row, col)
        return np.stack([lon, lat, p[:, 2]], axis=1)

    # true ENU about the centre
    def to_enu(self, lon: np.ndarray, lat: np.ndarray, height: np.ndarray) -> np.ndarray:
        """``(N, 3)`` east, north, up metres in the tangent frame at the centre (ellipsoidal heights)."""
        lon0, lat0 = self.centre_lonlat
        d = _ecef(lon, lat, height) - _ecef(lon0, lat0, 0.0)
        return d @ _enu_rotation(lon0, lat0).T

    def from_enu(self, enu: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`to_enu`: ``(N, 3)`` ``[lon, lat, height]``."""
        lon0, lat0 = self.centre_lonlat
        e = np.atleast_2d(np.asarray(enu, dtype=np.float64))
        xyz = e @ _enu_rotation(lon0, lat0) + _ecef(lon0, lat0, 0.0)
        return _geodetic(xyz)


def _enu_rotation(lon: float, lat: float) -> np.ndarray:
    lo, la = math.radians(lon), math.radians(lat)
    return np.array([
        [-math.sin(lo), math.cos(lo), 0.0],
        [-math.sin(la) * math.cos(lo), -math.sin(la) * math.sin(lo), math.cos(la)],
        [math.cos(la) * math.cos(lo), math.cos(la) * math.sin(lo), math.sin(la)],
    ])


def _ecef(lon: object, lat: object, height: object) -> np.ndarray:
    """WGS84 geodetic (EPSG:4979) to geocentric (EPSG:4978) metres through PROJ."""
    from rasterio.warp import transform

    lon, lat, h = np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, dtype=np.float64)) for a in (lon, lat, height)))
    x, y, zz = transform("EPSG:4979", "EPSG:4978", lon.tolist(), lat.tolist(), h.tolist())
    return np.stack([x, y, zz], axis=1)


def _geodetic(xyz: np.ndarray) -> np.ndarray:
    from rasterio.warp import transform

    lon, lat, h = transform("EPSG:4978", "EPSG:4979", xyz[:, 0].tolist(), xyz[:, 1].tolist(), xyz[:, 2].tolist())
    return np.stack([lon, lat, h], axis=1)
