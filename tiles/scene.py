"""Blocker scene files (JSON): spheres placed in a DEM's coordinate system.

Schema (every key optional)::

    {
      "crs": "EPSG:32611",            # the coordinates' CRS; default: the DEM's; "EPSG:4979" = lon, lat, h
      "spheres": [
        {"center": [x, y, z], "radius": r},   # x, y in the CRS; z and r in metres, z in the DEM's datum
        ...
      ],
      "meshes": [
        {"path": "plane.glb",                 # OBJ, PLY, STL, glTF/GLB; relative to the scene file
         "position": [x, y, z],               # where the mesh's origin goes (CRS, metres)
         "orientation": [w, x, y, z],         # unit quaternion, mesh frame x east, y north, z up; default identity
         "scale": 1.0,                        # uniform; default 1
         "spheres": 32,                       # how many spheres approximate it; default 32
         "fill": "solid",                     # "hull": use the convex hull of a mesh that is not closed
         "updates": [{"sphere": 3, "center": [x, y, z], "radius": r}]}   # skinning: move single spheres
      ]
    }

Spheres come back as rows ``[row, col, z, r]``: fractional pixel coordinates of the centre in
the DEM (pixel centres at integers), height and radius in metres; meshes as :class:`MeshEntry`
records (the service fits and places their spheres). Errors name the entry.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from terrashade.tiles.errors import TileError

MAX_SPHERES = 100_000
MAX_SCENE_BYTES = 64 << 20
KEYS = {"crs", "spheres", "meshes"}
MESH_KEYS = {"path", "position", "orientation", "scale", "spheres", "fill", "updates"}
MAX_MESH_SPHERES = 1024
SPHERE_KEYS = {"center", "radius"}
MAX_POINTS = 10_000_000
POINT_KEYS = {"position", "normal"}


class UnsupportedScene(TileError):
    """A scene file that cannot be read or holds an invalid entry."""


@dataclass(frozen=True)
class MeshEntry:
    """One mesh of a scene: where it goes (DEM pixel coordinates and height) and how."""

    path: Path
    position: tuple[float, float, float]
    """(row, col, z): the mesh origin in fractional DEM pixels, z in metres."""
    orientation: tuple[float, float, float, float]
    scale: float
    spheres: int
    fill: str
    updates: tuple[tuple[int, tuple[float, float, float] | None, float | None], ...]


def read_json(p: Path, what: str, listed: str) -> dict:
    """A JSON object from a file of at most :data:`MAX_SCENE_BYTES` (``what`` names the file in
    errors, ``listed`` the list it should hold)."""
    if not p.is_file():
        raise UnsupportedScene(f"{what} {p}: no such file")
    if p.stat().st_size > MAX_SCENE_BYTES:
        raise UnsupportedScene(f"{what} {p}: larger than {MAX_SCENE_BYTES >> 20} MiB")
    try:
        doc = json.loads(p.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UnsupportedScene(f"{what} {p}: not valid JSON ({exc})") from exc
    if not isinstance(doc, dict):
        raise UnsupportedScene(f"{what} {p}: the top level must be an object with a '{listed}' list")
    return doc


def _read_json(p: Path, what: str, keys: set[str], listed: str) -> dict:
    doc = read_json(p, what, listed)
    extra = set(doc) - keys
    if extra:
        raise UnsupportedScene(f"{what} {p}: unknown key(s) {sorted(extra)}; expected {sorted(keys)}")
    return doc


def _triple(v: object) -> bool:
    return isinstance(v, list) and len(v) == 3 and all(
        isinstance(x, int | float) and not isinstance(x, bool) for x in v)


def load_scene(path: str | os.PathLike[str], dem: Any) -> np.ndarray:
    """Read the spheres of a scene for ``dem`` (a :class:`tiles.raster.DemReader`): ``(M, 4)`` [row, col, z, r].

    Refuses scenes with meshes: :func:`load_scene_full` reads those.
    """
    spheres, meshes = load_scene_full(path, dem)
    if meshes:
        raise UnsupportedScene(f"scene {path}: has meshes; use load_scene_full")
    return spheres


def load_scene_full(path: str | os.PathLike[str], dem: Any, *,
                    allow_external: bool = False) -> tuple[np.ndarray, list[MeshEntry]]:
    """Read a scene for ``dem``: ``(spheres (M, 4) [row, col, z, r], meshes)``. Mesh paths must
    stay inside the scene file's folder unless ``allow_external``."""
    p = Path(path)
    doc = _read_json(p, "scene", KEYS, "spheres")
    spheres = doc.get("spheres", [])
    if not isinstance(spheres, list):
        raise UnsupportedScene(f"scene {p}: 'spheres' must be a list")
    if len(spheres) > MAX_SPHERES:
        raise UnsupportedScene(f"scene {p}: {len(spheres)} spheres exceed the limit of {MAX_SPHERES}")
    rows = []
    for i, s in enumerate(spheres):
        where = f"scene {p}: spheres[{i}]"
        if not isinstance(s, dict) or set(s) != SPHERE_KEYS:
            raise UnsupportedScene(f"{where}: must be an object with exactly {sorted(SPHERE_KEYS)}")
        c, r = s["center"], s["radius"]
        if not _triple(c):
            raise UnsupportedScene(f"{where}: 'center' must be three numbers [x, y, z]")
        if not isinstance(r, int | float) or isinstance(r, bool):
            raise UnsupportedScene(f"{where}: 'radius' must be a number of metres")
        vals = [float(v) for v in c] + [float(r)]
        if not all(math.isfinite(v) for v in vals) or vals[3] <= 0:
            raise UnsupportedScene(f"{where}: centre and radius must be finite and the radius positive, got {s}")
        rows.append(vals)
    arr = np.array(rows, dtype=np.float64).reshape(-1, 4)
    meshes = _meshes(doc.get("meshes", []), doc.get("crs"), dem, p, allow_external)
    return to_pixels(arr, doc.get("crs"), dem, p), meshes


def _number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(float(v))


def _meshes(entries: object, crs: str | None, dem: Any, p: Path, allow_external: bool = False) -> list[MeshEntry]:
    if not isinstance(entries, list):
        raise UnsupportedScene(f"scene {p}: 'meshes' must be a list")
    out = []
    for i, m in enumerate(entries):
        where = f"scene {p}: meshes[{i}]"
        if not isinstance(m, dict) or "path" not in m or "position" not in m:
            raise UnsupportedScene(f"{where}: must be an object with at least 'path' and 'position'")
        extra = set(m) - MESH_KEYS
        if extra:
            raise UnsupportedScene(f"{where}: unknown key(s) {sorted(extra)}; expected {sorted(MESH_KEYS)}")
        if not isinstance(m["path"], str):
            raise UnsupportedScene(f"{where}: 'path' must be a string")
        if not _triple(m["position"]) or not all(_number(v) for v in m["position"]):
            raise UnsupportedScene(f"{where}: 'position' must be three finite numbers")
        q = m.get("orientation", [1.0, 0.0, 0.0, 0.0])
        if not (isinstance(q, list) and len(q) == 4 and all(_number(v) for v in q) and any(q)):
            raise UnsupportedScene(f"{where}: 'orientation' must be a non-zero quaternion [w, x, y, z]")
        scale = m.get("scale", 1.0)
        if not _number(scale) or scale <= 0:
            raise UnsupportedScene(f"{where}: 'scale' must be a positive number")
        n = m.get("spheres", 32)
        if not isinstance(n, int) or isinstance(n, bool) or not 1 <= n <= MAX_MESH_SPHERES:
            raise UnsupportedScene(f"{where}: 'spheres' must be an integer in 1..{MAX_MESH_SPHERES}")
        fill = m.get("fill", "solid")
        if fill not in ("solid", "hull"):
            raise UnsupportedScene(f"{where}: 'fill' must be 'solid' or 'hull'")
        ups: list[tuple[int, tuple[float, float, float] | None, float | None]] = []
        for k, u in enumerate(m.get("updates", [])):
            uw = f"{where}.updates[{k}]"
            if not isinstance(u, dict) or "sphere" not in u or not set(u) <= {"sphere", "center", "radius"}:
                raise UnsupportedScene(f"{uw}: must be an object with 'sphere' and 'center' and/or 'radius'")
            if not isinstance(u["sphere"], int) or not 0 <= u["sphere"] < n:
                raise UnsupportedScene(f"{uw}: 'sphere' must be an index in 0..{n - 1}")
            c = u.get("center")
            if c is not None and (not _triple(c) or not all(_number(v) for v in c)):
                raise UnsupportedScene(f"{uw}: 'center' must be three finite numbers")
            r = u.get("radius")
            if r is not None and (not _number(r) or r <= 0):
                raise UnsupportedScene(f"{uw}: 'radius' must be a positive number")
            centre = None if c is None else (float(c[0]), float(c[1]), float(c[2]))
            ups.append((u["sphere"], centre, None if r is None else float(r)))
        mp = Path(m["path"])
        mp = mp if mp.is_absolute() else p.parent / mp
        if not allow_external and not mp.resolve().is_relative_to(p.parent.resolve()):
            raise UnsupportedScene(f"{where}: path {m['path']!r} leaves the scene's folder; move the mesh beside "
                                   "the scene or pass <allow_external_meshes>")
        pos = to_pixels(np.array([[*map(float, m["position"]), 1.0]]), crs, dem, p)[0]
        out.append(MeshEntry(mp, (float(pos[0]), float(pos[1]), float(pos[2])),
                             (float(q[0]), float(q[1]), float(q[2]), float(q[3])),
                             float(scale), n, fill, tuple(ups)))
    return out


def to_pixels(xyzr: np.ndarray, crs: str | None, dem: Any, path: Path) -> np.ndarray:
    """Rows ``[x, y, z, r]`` in ``crs`` (default: the DEM's; ``EPSG:4979``: lon, lat, h) as DEM pixels
    ``[row, col, z, r]`` (fractional, pixel centres at integers)."""
    if len(xyzr) == 0:
        return np.zeros((0, 4))
    x, y = xyzr[:, 0], xyzr[:, 1]
    if crs is not None:
        if dem.crs is None:
            raise UnsupportedScene(f"scene {path}: has a 'crs' but the DEM has no georeference")
        from rasterio.crs import CRS
        from rasterio.errors import CRSError
        from rasterio.warp import transform

        try:
            src = CRS.from_user_input("EPSG:4326" if str(crs).upper() == "EPSG:4979" else crs)
        except CRSError as exc:
            raise UnsupportedScene(f"scene {path}: unknown crs {crs!r} ({exc})") from exc
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            xs, ys = transform(src, dem.crs, x.tolist(), y.tolist())
        x, y = np.asarray(xs), np.asarray(ys)
    t = dem.transform
    if dem.crs is None or t is None or t.is_identity:  # plain pixel grid: x, y are metres from the top-left corner
        col = x / dem.dx.mean() - 0.5
        row = -y / dem.dy.mean() - 0.5
    else:
        col = (x - t.c) / t.a - 0.5
        row = (y - t.f) / t.e - 0.5
    return np.stack([row, col, xyzr[:, 2], xyzr[:, 3]], axis=1)


def load_points(path: str | os.PathLike[str], dem: Any) -> tuple[np.ndarray, np.ndarray, list]:
    """Read a points file: ``{"crs"?, "points": [{"position": [x, y, z], "normal": [nx, ny, nz]}]}``.

    Returns ``(pixels (N, 4) [row, col, z, 0], normals (N, 3), positions as given)``; normals are
    in the local east, north, up frame.
    """
    p = Path(path)
    doc = _read_json(p, "points", {"crs", "points"}, "points")
    pts = doc.get("points")
    if not isinstance(pts, list):
        raise UnsupportedScene(f"points {p}: 'points' must be a list")
    if len(pts) > MAX_POINTS:
        raise UnsupportedScene(f"points {p}: {len(pts)} points exceed the limit of {MAX_POINTS}")
    xyz, nrm = [], []
    for i, q in enumerate(pts):
        where = f"points {p}: points[{i}]"
        if not isinstance(q, dict) or set(q) != POINT_KEYS:
            raise UnsupportedScene(f"{where}: must be an object with exactly {sorted(POINT_KEYS)}")
        if not _triple(q["position"]) or not _triple(q["normal"]):
            raise UnsupportedScene(f"{where}: 'position' and 'normal' must be three numbers each")
        a, n = [float(v) for v in q["position"]], [float(v) for v in q["normal"]]
        if not all(math.isfinite(v) for v in a + n) or not any(n):
            raise UnsupportedScene(f"{where}: position and normal must be finite, the normal non-zero")
        xyz.append(a + [1.0])
        nrm.append(n)
    arr = np.array(xyz, dtype=np.float64).reshape(-1, 4)
    pix = to_pixels(arr, doc.get("crs"), dem, p)
    pix[:, 3] = 0.0
    return pix, np.array(nrm, dtype=np.float64).reshape(-1, 3), [q["position"] for q in pts]


def spheres_local(pix: np.ndarray, grid: Any, origin: tuple[int, int], shape: tuple[int, int]) -> np.ndarray:
    """Spheres ``[row, col, z, r]`` (whole-DEM pixels) in a window's local metres ``[x, y, z, r]``."""
    if len(pix) == 0:
        return np.zeros((0, 4))
    rows, cols = shape
    r = pix[:, 0] - origin[0]
    c = pix[:, 1] - origin[1]
    idx = np.arange(rows, dtype=np.float64)
    dx = np.interp(r, idx, grid.dx)
    step = (grid.ys[0] - grid.ys[-1]) / (rows - 1) if rows > 1 else float(grid.dx[0])
    y = np.interp(r, idx, grid.ys)  # inside the window; outside, extrapolate the row spacing
    y = np.where(r < 0, grid.ys[0] - r * step, np.where(r > rows - 1, grid.ys[-1] - (r - (rows - 1)) * step, y))
    x = (c - 0.5 * (cols - 1)) * dx
    return np.stack([x, y, pix[:, 2], pix[:, 3]], axis=1)
