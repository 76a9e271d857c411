"""Metric geometry of a height raster, shared by every stage: grid, directions, Earth curvature.

Conventions (``compute/README.md``): heights in metres, row 0 north, column 0 west. Pixel centre
(r, c) sits at east ``x = (c − (W−1)/2)·dx[r]`` and north ``y = ys[r]`` metres, with ``dx`` the
per-row east–west spacing and ``ys`` the per-row northing (relative to the centre row), so
geographic rasters with per-row geodesic spacing are handled exactly. Direction k of D looks
towards compass azimuth ``A_k = 360°·k/D`` clockwise from north, i.e. the unit vector
``(east, north) = (sin A_k, cos A_k)`` and SH azimuth ``φ_k = 90° − A_k``.

Earth curvature: the height of a point at distance d drops by ``d²/(2 R_eff)`` with
``R_eff = R_earth / (1 − k)`` (k the refraction coefficient).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from terrashade.compute.errors import InvalidParameter
from terrashade.compute.runtime.layouts import EDGE_PX

EARTH_RADIUS_M = 6_371_008.8
"""Mean Earth radius (IUGG), metres."""
REFRACTION_COEFFICIENT = 0.13
"""Default atmospheric refraction coefficient k (the geodetic standard for visible light)."""
MAX_DIRECTIONS = 1024

__all__ = [
    "EARTH_RADIUS_M",
    "MAX_DIRECTIONS",
    "REFRACTION_COEFFICIENT",
    "Grid",
    "base_spacing",
    "check_directions",
    "check_height",
    "compass_azimuths",
    "curvature_inv2r",
    "effective_radius",
    "horizon_reach_m",
    "inside_raster",
    "sh_azimuths",
]


def effective_radius(refraction: float = REFRACTION_COEFFICIENT) -> float:
    """``R_earth / (1 − k)``: the radius of the curvature that light rays see."""
    if not 0.0 <= refraction < 1.0:
        raise InvalidParameter(f"refraction coefficient must be in [0, 1), got {refraction}")
    return EARTH_RADIUS_M / (1.0 - refraction)


def curvature_inv2r(curvature: bool, refraction: float = REFRACTION_COEFFICIENT) -> float:
    """``1 / (2 R_eff)``, the drop ``d²/(2 R_eff)`` per squared metre; 0 without curvature."""
    return 0.5 / effective_radius(refraction) if curvature else 0.0


def horizon_reach_m(relief_m: float, elevation_deg: float = 1.0,
                    refraction: float = REFRACTION_COEFFICIENT) -> float:
    """How far terrain ``relief_m`` above a receiver can still rise above ``elevation_deg``, with
    Earth curvature: the positive root of ``d²/(2 R_eff) + d·tan e = relief`` (metres). Beyond it no
    point of the layer occludes a sun that high; 120 km for 3 000 m of relief at 1°."""
    if not (math.isfinite(relief_m) and relief_m >= 0) or not 0.0 < elevation_deg < 90.0:
        raise InvalidParameter(f"relief must be >= 0 m and elevation in (0, 90) degrees, got {relief_m}, "
                               f"{elevation_deg}")
    r = effective_radius(refraction)
    te = math.tan(math.radians(elevation_deg))
    return r * (math.sqrt(te * te + 2.0 * relief_m / r) - te)


def check_directions(directions: int) -> None:
    """Raise :class:`~compute.errors.InvalidParameter` unless 1 <= directions <= MAX_DIRECTIONS."""
    if not isinstance(directions, int | np.integer) or not 1 <= directions <= MAX_DIRECTIONS:
        raise InvalidParameter(f"directions must be an integer in 1..{MAX_DIRECTIONS}, got {directions!r}")


def compass_azimuths(directions: int) -> np.ndarray:
    """Compass azimuths ``2πk/D`` in radians, clockwise from north."""
    check_directions(directions)
    return 2.0 * math.pi * np.arange(directions) / directions


def sh_azimuths(directions: int) -> np.ndarray:
    """SH azimuths φ_k = π/2 − A_k (counter-clockwise from east) of the same directions."""
    return 0.5 * math.pi - compass_azimuths(directions)


@dataclass(frozen=True)
class Grid:
    """Metric geometry of a raster: per-row east–west spacing and northing, metres.

    A window of a larger raster carries its ``origin`` (first row, first column) and the whole
    raster's ``line_spacing`` (mean dx, mean dy): the sweep lines are then the whole raster's
    lines, so windows agree with the whole raster wherever the horizon lies within the halo.
    """

    dx: np.ndarray
    ys: np.ndarray
    origin: tuple[int, int] = (0, 0)
    line_spacing: tuple[float, float] | None = None

    @classmethod
    def regular(cls, rows: int, dx: float, dy: float | None = None) -> Grid:
        """A grid of constant spacing (dy defaults to dx)."""
        dy = dx if dy is None else dy
        return cls(np.full(rows, float(dx)), ((rows - 1) / 2.0 - np.arange(rows)) * float(dy))

    @classmethod
    def from_spacing(cls, dx: np.ndarray, dy: np.ndarray, *, origin: tuple[int, int] = (0, 0),
                     line_spacing: tuple[float, float] | None = None) -> Grid:
        """From per-row ``dx`` and row-to-row ``dy`` (as :class:`tiles.raster.HeightField` holds them)."""
        dx = np.asarray(dx, dtype=np.float64)
        dy = np.asarray(dy, dtype=np.float64)
        y = -np.concatenate([[0.0], np.cumsum(dy[:-1])])
        return cls(dx, y - 0.5 * (y[0] + y[-1]), origin, line_spacing)

    def block(self, r0: int, rows: int, c0: int = 0) -> Grid:
        """The grid of rows ``r0 .. r0 + rows`` (from column ``c0``) of this raster, for the per-pixel stages of a
        block of receivers: their spacing and northing, and this raster's sweep lines."""
        return Grid(self.dx[r0:r0 + rows], self.ys[r0:r0 + rows], (self.origin[0] + r0, self.origin[1] + c0),
                    self.nominal_spacing)

    @property
    def nominal_spacing(self) -> tuple[float, float]:
        """(dx, dy) that define the sweep lines' slope: the whole raster's for a window."""
        return self.line_spacing or (float(np.mean(self.dx)), abs(self.mean_dy))

    def check(self, shape: tuple[int, ...]) -> None:
        """Raise :class:`~compute.errors.InvalidParameter` unless the grid matches ``shape`` and is sane."""
        rows = shape[0]
        if self.dx.shape != (rows,) or self.ys.shape != (rows,):
            raise InvalidParameter(f"grid has {self.dx.shape} spacings for a raster of {rows} rows")
        if not (np.all(np.isfinite(self.dx)) and np.all(self.dx > 0) and np.all(np.isfinite(self.ys))):
            raise InvalidParameter("grid spacing must be finite and positive")

    @property
    def mean_dy(self) -> float:
        """Mean north–south spacing, metres."""
        n = len(self.ys)
        return float((self.ys[0] - self.ys[-1]) / (n - 1)) if n > 1 else float(self.dx[0])

    def positions(self, cols: int) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) of every pixel centre, metres, shape (rows, cols) each."""
        c = np.arange(cols) - (cols - 1) / 2.0
        x = c[None, :] * self.dx[:, None]
        y = np.broadcast_to(self.ys[:, None], (len(self.ys), cols))
        return x, y


def base_spacing(grid: Grid) -> float:
    """The level-0 texel size of the multires marches, metres: the finer of mean dx and dy."""
    return float(min(np.mean(grid.dx), abs(grid.mean_dy)))


def check_height(height: np.ndarray, grid: Grid) -> np.ndarray:
    """Validate a height raster (2-D, real, some finite values) and its grid; returns float32."""
    h = np.asarray(height)
    if h.ndim != 2 or h.shape[0] < 1 or h.shape[1] < 1:
        raise InvalidParameter(f"height must be a non-empty 2-D raster (rows, cols), got shape {h.shape}")
    if not np.issubdtype(h.dtype, np.number) or np.iscomplexobj(h):
        raise InvalidParameter(f"height must hold real numbers, got dtype {h.dtype}")
    grid.check(h.shape)
    h32 = np.ascontiguousarray(h, dtype=np.float32)
    h32[~np.isfinite(h32)] = np.nan
    return h32


def inside_raster(col: np.ndarray, row: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Whether fractional pixel positions lie inside the raster, more than ``EDGE_PX`` pixels within its
    outer edge (as the kernels test it: ``kernels/layouts.h:EDGE_PX``)."""
    rows, cols = shape
    e = EDGE_PX
    return (col > -0.5 + e) & (col < cols - 0.5 - e) & (row > -0.5 + e) & (row < rows - 0.5 - e)
