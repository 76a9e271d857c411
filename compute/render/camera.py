"""Cameras of the frame renderer (:mod:`compute.render.view`): primary rays in a DEM's local metres.

A camera stands at ``position`` (x east, y north, z up: the grid frame of :class:`compute.geometry.Grid`,
z the height in the DEM's datum) and looks along ``heading_deg`` (compass azimuth clockwise from grid
north, the convention of the sun and the view) and ``pitch_deg`` (elevation of the view axis: negative
looks down, −90 straight down). Screen x runs right, screen y up; image row 0 is the top:

* forward f = (sin H cos P, cos H cos P, sin P), right r = (cos H, −sin H, 0), up u = r × f;
* ``perspective``: ``fov_deg`` is the vertical field of view; pixel (i, j) looks along
  f + x·tan(fov/2)·(W/H)·r + y·tan(fov/2)·u with x = 2(j + ½)/W − 1, y = 1 − 2(i + ½)/H;
* ``orthographic``: every ray looks along f, from position + x·(width_m/2)·r + y·(width_m·H/W/2)·u.

A top-down orthographic camera whose pixels are the DEM's pixels (:func:`Camera.over_grid`) puts
every ray on a pixel centre: the renderer's check against the ``shaded`` product.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from terrashade.compute.errors import InvalidParameter

PROJECTIONS = ("perspective", "orthographic")
MAX_PIXELS = 4096 * 4096
"""The largest frame (pixels) a camera may ask for."""


@dataclass(frozen=True)
class Camera:
    """A pinhole or orthographic camera (see the module docstring)."""

    position: tuple[float, float, float]
    heading_deg: float = 0.0
    pitch_deg: float = 0.0
    fov_deg: float = 60.0
    width: int = 960
    height: int = 540
    projection: str = "perspective"
    width_m: float = 0.0
    """Orthographic only: the frame's width on the ground, metres."""

    def __post_init__(self) -> None:
        p = tuple(float(v) for v in self.position)
        if len(p) != 3 or not all(math.isfinite(v) for v in p):
            raise InvalidParameter(f"camera position must be three finite numbers, got {self.position!r}")
        object.__setattr__(self, "position", p)
        if self.projection not in PROJECTIONS:
            raise InvalidParameter(f"projection must be one of {', '.join(PROJECTIONS)}, got {self.projection!r}")
        for name in ("heading_deg", "pitch_deg", "fov_deg", "width_m"):
            if not math.isfinite(getattr(self, name)):
                raise InvalidParameter(f"camera {name} must be finite")
        if not -90.0 <= self.pitch_deg <= 90.0:
            raise InvalidParameter(f"pitch must be within [-90, 90] degrees, got {self.pitch_deg}")
        if self.projection == "perspective" and not 1.0 <= self.fov_deg <= 150.0:
            raise InvalidParameter(f"field of view must be within [1, 150] degrees, got {self.fov_deg}")
        if self.projection == "orthographic" and not self.width_m > 0:
            raise InvalidParameter("an orthographic camera needs width_m > 0")
        if not (1 <= self.width and 1 <= self.height and self.width * self.height <= MAX_PIXELS):
            raise InvalidParameter(f"frame size must be at least 1 x 1 and at most {MAX_PIXELS} pixels, got "
                                   f"{self.width} x {self.height}")

    @classmethod
    def look_at(cls, position: object, target: object, **kw: object) -> Camera:
        """A camera at ``position`` looking at ``target`` (both local metres)."""
        p = np.asarray(position, dtype=np.float64)
        d = np.asarray(target, dtype=np.float64) - p
        n = float(np.linalg.norm(d))
        if not n > 0:
            raise InvalidParameter("look-at target must differ from the camera position")
        heading = math.degrees(math.atan2(d[0], d[1])) % 360.0
        pitch = math.degrees(math.asin(max(-1.0, min(1.0, d[2] / n))))
        return cls(tuple(p), heading, pitch, **kw)  # type: ignore[arg-type]

    @classmethod
    def over_grid(cls, xs: np.ndarray, ys: np.ndarray, height_m: float) -> Camera:
        """A top-down orthographic camera whose pixel (i, j) looks at grid pixel centre (ys[i], xs[j]) of a
        regular grid (``xs`` west to east, ``ys`` north to south)."""
        w, h = len(xs), len(ys)
        dx = (xs[-1] - xs[0]) / (w - 1)
        centre = (0.5 * (xs[0] + xs[-1]), 0.5 * (ys[0] + ys[-1]), height_m)
        return cls(centre, 0.0, -90.0, width=w, height=h, projection="orthographic", width_m=float(dx * w))

    def with_size(self, width: int, height: int) -> Camera:
        """The same camera with another frame size."""
        return replace(self, width=int(width), height=int(height))

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(forward, right, up) unit vectors."""
        hd, pt = math.radians(self.heading_deg), math.radians(self.pitch_deg)
        f = np.array([math.sin(hd) * math.cos(pt), math.cos(hd) * math.cos(pt), math.sin(pt)])
        r = np.array([math.cos(hd), -math.sin(hd), 0.0])
        u = np.cross(r, f)
        clean = [np.where(np.abs(v) < 1e-12, 0.0, v) for v in (f, r, u)]  # cos(90°) is 6e-17, not 0
        return clean[0], clean[1], clean[2]

    def screen(self) -> tuple[np.ndarray, np.ndarray]:
        """Screen coordinates (x, y) in [−1, 1] of every pixel centre, shape (height, width) each."""
        x = 2.0 * (np.arange(self.width) + 0.5) / self.width - 1.0
        y = 1.0 - 2.0 * (np.arange(self.height) + 0.5) / self.height
        return np.broadcast_to(x[None, :], (self.height, self.width)), np.broadcast_to(y[:, None],
                                                                                       (self.height, self.width))

    def half_extents(self) -> tuple[float, float]:
        """Screen x and y scale: tan of the half angles (perspective) or half the frame in metres."""
        aspect = self.width / self.height
        if self.projection == "orthographic":
            return 0.5 * self.width_m, 0.5 * self.width_m / aspect
        ty = math.tan(math.radians(0.5 * self.fov_deg))
        return ty * aspect, ty

    def rays(self, pixels: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Origins and unit directions ``(height·width, 3)`` each, row-major from the top-left pixel (or of
        the flat pixel indices ``pixels`` only)."""
        f, r, u = self.basis()
        sx, sy = self.half_extents()
        if pixels is None:
            x, y = self.screen()
            x, y = x.reshape(-1, 1), y.reshape(-1, 1)
        else:
            i, j = np.divmod(np.asarray(pixels, dtype=np.int64), self.width)
            x = (2.0 * (j + 0.5) / self.width - 1.0).reshape(-1, 1)
            y = (1.0 - 2.0 * (i + 0.5) / self.height).reshape(-1, 1)
        p = np.asarray(self.position)
        if self.projection == "orthographic":
            org = p + x * sx * r + y * sy * u
            return org, np.broadcast_to(f, org.shape).copy()
        d = f + x * sx * r + y * sy * u
        return np.broadcast_to(p, d.shape).copy(), d / np.linalg.norm(d, axis=1, keepdims=True)

    def project(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixel coordinates (col, row; pixel centres at +½) and view depth of world points ``(N, 3)``."""
        f, r, u = self.basis()
        v = np.asarray(pts, dtype=np.float64) - np.asarray(self.position)
        z = v @ f
        sx, sy = self.half_extents()
        if self.projection == "orthographic":
            x, y = (v @ r) / sx, (v @ u) / sy
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                x, y = (v @ r) / (z * sx), (v @ u) / (z * sy)
        return 0.5 * (x + 1.0) * self.width, 0.5 * (1.0 - y) * self.height, z
