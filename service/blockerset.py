"""Blocker sets of the HTTP service: spheres and meshes-as-spheres, placed by longitude, latitude
and height, with the edits the REST API offers (no web code here).

A blocker is a JSON object with an ``id`` and either

* ``{"kind": "sphere", "lon", "lat", "height_m", "radius_m"}``, or
* ``{"kind": "mesh", "lon", "lat", "height_m", "orientation": [w, x, y, z], "scale", "spheres":
  [[x, y, z, r], ...]}``: spheres in the mesh's own frame (metres; x east, y north, z up when
  the orientation is the identity), fitted from an uploaded mesh (:func:`fit_mesh`).

:func:`flatten` places every sphere on the ellipsoid (GeographicLib ``Direct`` for the offsets),
:func:`footprints` gives the EPSG:3857 boxes they can shade, so that an edit invalidates exactly
the tiles under the old and the new positions.
"""

from __future__ import annotations

import math
import re
import uuid
from collections.abc import Iterable

import numpy as np

from compute.spherefit import MAX_SPHERES_PER_MESH, SphereSet, fit_spheres
from service.tilejobs import blocker_footprints

MAX_BLOCKERS = 10_000
MAX_RADIUS_M = 5_000.0
MAX_MESH_EXTENT_M = 20_000.0
"""How far a mesh blocker's spheres may reach from its origin, once scaled."""
ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.~-]{0,63}$")
"""Blocker ids: 1-64 URL-safe characters (they appear in URL paths)."""
HEIGHT_RANGE = (-12_000.0, 60_000.0)
"""Sphere centres from the deepest trench to the stratosphere (aircraft), metres."""


class BlockerError(ValueError):
    """An invalid blocker or edit (the message names the field)."""


def _num(b: dict, key: str, lo: float, hi: float) -> float:
    v = b.get(key)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or not lo <= v <= hi:
        raise BlockerError(f"{key} must be a number in {lo:g} … {hi:g}, got {v!r}")
    return float(v)


def check(b: dict) -> dict:
    """A validated, normalised copy of a blocker (an ``id`` is made when absent)."""
    if not isinstance(b, dict):
        raise BlockerError("a blocker is a JSON object")
    kind = b.get("kind", "sphere")
    out: dict = {"id": str(b.get("id") or uuid.uuid4().hex[:12]), "kind": kind}
    if not ID_RE.match(out["id"]):
        raise BlockerError(f"id must be 1-64 letters, digits, '_', '.', '~' or '-' (starting with a letter or "
                           f"digit), got {out['id']!r}")
    out["lon"] = _num(b, "lon", -180.0, 180.0)
    out["lat"] = _num(b, "lat", -85.05, 85.05)
    out["height_m"] = _num(b, "height_m", *HEIGHT_RANGE)
    if kind == "sphere":
        out["radius_m"] = _num(b, "radius_m", 1e-3, MAX_RADIUS_M)
        extra = set(b) - {"id", "kind", "lon", "lat", "height_m", "radius_m"}
    elif kind == "mesh":
        q = b.get("orientation", [1.0, 0.0, 0.0, 0.0])
        if not (isinstance(q, list) and len(q) == 4 and all(isinstance(v, int | float) for v in q)
                and math.isfinite(sum(q)) and sum(v * v for v in q) > 1e-12):
            raise BlockerError("orientation must be a non-zero quaternion [w, x, y, z]")
        n = math.sqrt(sum(v * v for v in q))
        out["orientation"] = [float(v) / n for v in q]
        out["scale"] = _num(b, "scale", 1e-3, 1e3) if "scale" in b else 1.0
        s = b.get("spheres")
        if not isinstance(s, list) or not 1 <= len(s) <= MAX_SPHERES_PER_MESH:
            raise BlockerError(f"a mesh blocker needs 1..{MAX_SPHERES_PER_MESH} spheres [x, y, z, r]")
        arr = np.asarray(s, dtype=np.float64) if all(isinstance(v, list) and len(v) == 4 for v in s) else None
        if arr is None or not np.all(np.isfinite(arr)) or np.any(arr[:, 3] <= 0) or np.any(np.abs(arr) > 1e5):
            raise BlockerError("mesh spheres must be [x, y, z, r] in metres with r > 0")
        world = arr * out["scale"]
        if np.any(world[:, 3] > MAX_RADIUS_M):
            raise BlockerError(f"mesh spheres may be at most {MAX_RADIUS_M:g} m in radius once scaled, got "
                               f"{float(world[:, 3].max()):.6g} m")
        reach = float(np.max(np.linalg.norm(world[:, :3], axis=1) + world[:, 3]))
        if reach > MAX_MESH_EXTENT_M:
            raise BlockerError(f"a mesh may reach at most {MAX_MESH_EXTENT_M:g} m from its origin once scaled, "
                               f"got {reach:.6g} m")
        out["spheres"] = arr.tolist()
        extra = set(b) - {"id", "kind", "lon", "lat", "height_m", "orientation", "scale", "spheres"}
    else:
        raise BlockerError(f"kind must be 'sphere' or 'mesh', got {kind!r}")
    if extra:
        raise BlockerError(f"unknown field(s) {sorted(extra)}")
    return out


def _offset(lon: float, lat: float, east: np.ndarray, north: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from geographiclib.geodesic import Geodesic

    g = Geodesic.WGS84
    lons, lats = [], []
    for e, n in zip(east, north, strict=True):
        d = math.hypot(e, n)
        if d < 1e-9:
            lons.append(lon)
            lats.append(lat)
            continue
        r = g.Direct(lat, lon, math.degrees(math.atan2(e, n)), d)
        lons.append(r["lon2"])
        lats.append(r["lat2"])
    return np.array(lons), np.array(lats)


def flatten(blockers: Iterable[dict]) -> list[dict]:
    """Every sphere ``{lon, lat, height_m, radius_m}`` of the blockers, placed in the world."""
    out: list[dict] = []
    for b in blockers:
        if b.get("kind", "sphere") == "sphere":
            out.append({k: b[k] for k in ("lon", "lat", "height_m", "radius_m")})
            continue
        s = np.asarray(b["spheres"], dtype=np.float64)
        placed = SphereSet(s[:, :3], s[:, 3]).placed((0.0, 0.0, 0.0), b["orientation"], b["scale"])
        lon, lat = _offset(b["lon"], b["lat"], placed[:, 0], placed[:, 1])
        out.extend({"lon": float(a), "lat": float(c), "height_m": float(b["height_m"] + u), "radius_m": float(r)}
                   for a, c, u, r in zip(lon, lat, placed[:, 2], placed[:, 3], strict=True))
    return out


def footprints(blockers: Iterable[dict]) -> list[tuple[float, float, float, float]]:
    """EPSG:3857 boxes the blockers' spheres can shade."""
    return blocker_footprints(flatten(blockers))


def patch(b: dict, edit: dict) -> dict:
    """A blocker with an edit applied: new fields (``lon``, ``lat``, ``height_m``, ``radius_m``,
    ``orientation``, ``scale``), ``translate_m: [east, north, up]``, and for meshes
    ``sphere_updates: [{index, centre?, radius?}]`` (skinning)."""
    if not isinstance(edit, dict):
        raise BlockerError("an edit is a JSON object")
    new = dict(b)
    allowed = {"lon", "lat", "height_m", "radius_m", "orientation", "scale", "translate_m", "sphere_updates"}
    extra = set(edit) - allowed
    if extra:
        raise BlockerError(f"unknown field(s) {sorted(extra)} in the edit")
    for k in ("lon", "lat", "height_m", "radius_m", "orientation", "scale"):
        if k in edit:
            new[k] = edit[k]
    t = edit.get("translate_m")
    if t is not None:
        if not (isinstance(t, list) and len(t) == 3 and all(isinstance(v, int | float) and math.isfinite(v)
                                                              for v in t)):
            raise BlockerError("translate_m must be [east, north, up] in metres")
        lon, lat = _offset(float(new["lon"]), float(new["lat"]), np.array([t[0]]), np.array([t[1]]))
        new["lon"], new["lat"] = float(lon[0]), float(lat[0])
        new["height_m"] = float(new["height_m"]) + float(t[2])
    ups = edit.get("sphere_updates")
    if ups is not None:
        if b["kind"] != "mesh":
            raise BlockerError("sphere_updates apply to mesh blockers")
        s = np.asarray(b["spheres"], dtype=np.float64)
        ss = SphereSet(s[:, :3], s[:, 3])
        if not isinstance(ups, list):
            raise BlockerError("sphere_updates must be a list")
        for u in ups:
            if not isinstance(u, dict) or not isinstance(u.get("index"), int):
                raise BlockerError("each sphere update needs an integer index")
            try:
                ss = ss.updated(u["index"], u.get("centre"), u.get("radius"))
            except (ValueError, TypeError) as exc:
                raise BlockerError(str(exc)) from exc
        new["spheres"] = np.hstack([ss.centres, ss.radii[:, None]]).tolist()
    return check(new)


def fit_mesh_bytes(data: bytes, fmt: str, spheres: int, max_faces: int | None = None) -> list[list[float]]:
    """Spheres ``[x, y, z, r]`` fitted to an uploaded closed mesh of a declared format, read from
    memory only (:func:`tiles.meshes.mesh_from_bytes`), within the fill budget."""
    from tiles.meshes import MAX_FACES, interior_of, mesh_from_bytes

    if not 1 <= spheres <= MAX_SPHERES_PER_MESH:
        raise BlockerError(f"sphere_count must be in 1..{MAX_SPHERES_PER_MESH}")
    mesh = mesh_from_bytes(data, fmt, max_faces or MAX_FACES)
    interior, pitch = interior_of(mesh, "solid", f"the {fmt} upload")
    c, r = fit_spheres(interior, spheres, pitch)
    return np.hstack([c, r[:, None]]).tolist()


def fit_mesh(path: str, spheres: int) -> list[list[float]]:
    """Spheres ``[x, y, z, r]`` fitted to a closed mesh file (OBJ, PLY, STL, glTF/GLB)."""
    from tiles.meshes import mesh_interior

    if not 1 <= spheres <= MAX_SPHERES_PER_MESH:
        raise BlockerError(f"sphere_count must be in 1..{MAX_SPHERES_PER_MESH}")
    interior, pitch = mesh_interior(path, "solid")
    c, r = fit_spheres(interior, spheres, pitch)
    return np.hstack([c, r[:, None]]).tolist()
