"""The one blocker model: spheres and meshes-as-spheres placed by longitude, latitude and height.

One JSON schema for both edges: the HTTP body (``POST/PUT /layers/{layer}/blockers``) and the CLI
scene file (``terrashade shade --blockers scene.json``) are a :class:`BlockerDocument`,
``{"blockers": [...]}``, each blocker

* ``{"kind": "sphere", "id"?, "lon", "lat", "height_m", "radius_m"}`` (``kind`` may be left out), or
* ``{"kind": "mesh", "id"?, "lon", "lat", "height_m", "orientation"?: [w, x, y, z], "scale"?,
  "spheres": [[x, y, z, r], ...]}``: spheres in the mesh's own frame (metres; x east, y north,
  z up at the identity orientation). Scene files may give ``"mesh_file"`` (with
  ``"sphere_count"``, ``"fill"`` and ``"sphere_updates"``) instead of ``spheres``: the file is
  fitted with spheres (:func:`fit_mesh`). Uploads fit mesh bodies instead (:func:`fit_mesh_bytes`).

Coordinates are always WGS 84 degrees and metres above the DEM's datum, on both edges. Validation
is these pydantic models and nothing else (:func:`check`). :func:`flatten` places every sphere on
the ellipsoid (GeographicLib ``Direct`` for the offsets); :mod:`service.jobs.shadows` gives the
ground they can change, so an edit invalidates exactly the tiles under old and new positions.
"""

from __future__ import annotations

import hashlib
import math
import re
import uuid
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    TypeAdapter,
    ValidationError,
    field_validator,
    model_validator,
)

from terrashade.compute.blockers.fit import SphereSet, fit_spheres
from terrashade.compute.errors import Cancelled, InvalidParameter
from terrashade.service import facts
from terrashade.service.jobs.shadows import blocker_footprints
from terrashade.tiles.lru import Lru

ID_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.~-]{0,63}")
"""Blocker ids: 1-64 URL-safe characters (they appear in URL paths)."""
_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False)


class BlockerError(InvalidParameter):
    """An invalid blocker or edit (the message names the field)."""


def _lon(description: str) -> Any:
    return Field(..., ge=facts.LON_RANGE[0], le=facts.LON_RANGE[1], description=description)


def _lat(description: str) -> Any:
    return Field(..., ge=facts.LAT_RANGE[0], le=facts.LAT_RANGE[1], description=description)


def _height(description: str) -> Any:
    return Field(..., ge=facts.HEIGHT_RANGE[0], le=facts.HEIGHT_RANGE[1], description=description)


class _Placed(BaseModel):
    """Where a blocker is: an id, WGS 84 longitude and latitude, height above the DEM's datum."""

    model_config = _STRICT
    id: str | None = Field(None, min_length=1, max_length=64, json_schema_extra={"pattern": f"^{ID_RE.pattern}$"},
                           description="identifier, 1-64 URL-safe characters (made when absent)")
    lon: float = _lon("longitude, degrees")
    lat: float = _lat("latitude, degrees")
    height_m: float = _height("height, metres (DEM datum)")

    @field_validator("id")
    @classmethod
    def _id(cls, v: str | None) -> str | None:
        if v is not None and not ID_RE.fullmatch(v):
            raise ValueError(f"id must be 1-64 letters, digits, '_', '.', '~' or '-' (starting with a letter or "
                             f"digit), got {v!r}")
        return v


class SphereBlocker(_Placed):
    """A sphere blocker."""

    kind: Literal["sphere"] = "sphere"
    radius_m: float = Field(..., ge=facts.MIN_SPHERE_RADIUS_M, le=facts.MAX_SPHERE_RADIUS_M,
                            description="radius, metres")


class SphereUpdate(BaseModel):
    """One sphere of a mesh moved (skinning): its index, a new centre and/or radius in the mesh frame."""

    model_config = _STRICT
    index: int = Field(..., ge=0, lt=facts.SPHERES_PER_MESH)
    centre: list[float] | None = Field(None, min_length=3, max_length=3, description="[x, y, z], metres")
    radius: float | None = Field(None, gt=0, description="metres")


def _check_spheres(spheres: list[list[float]], scale: float) -> None:
    arr = np.asarray(spheres, dtype=np.float64) if all(len(v) == 4 for v in spheres) else None
    if arr is None or np.any(arr[:, 3] <= 0) or np.any(np.abs(arr) > 1e5):
        raise ValueError("mesh spheres must be [x, y, z, r] in metres with r > 0")
    world = arr * scale
    if np.any(world[:, 3] > facts.MAX_SPHERE_RADIUS_M):
        raise ValueError(f"mesh spheres may be at most {facts.MAX_SPHERE_RADIUS_M:g} m in radius once scaled, got "
                         f"{float(world[:, 3].max()):.6g} m")
    reach = float(np.max(np.linalg.norm(world[:, :3], axis=1) + world[:, 3]))
    if reach > facts.MAX_MESH_EXTENT_M:
        raise ValueError(f"a mesh may reach at most {facts.MAX_MESH_EXTENT_M:g} m from its origin once scaled, got "
                         f"{reach:.6g} m")


class MeshBlocker(_Placed):
    """A mesh blocker as spheres in its own frame (x east, y north, z up at identity orientation)."""

    kind: Literal["mesh"]
    orientation: list[float] = Field([1.0, 0.0, 0.0, 0.0], min_length=4, max_length=4,
                                     description="rotation quaternion [w, x, y, z] of the mesh frame")
    scale: float = Field(1.0, ge=1e-3, le=facts.MAX_MESH_SCALE, description="uniform scale")
    spheres: list[list[float]] = Field(..., min_length=1, max_length=facts.SPHERES_PER_MESH,
                                       description="spheres [x, y, z, r] in the mesh frame, metres")

    @model_validator(mode="after")
    def _shape(self) -> MeshBlocker:
        n = math.sqrt(sum(v * v for v in self.orientation))
        if n < 1e-6:
            raise ValueError("orientation must be a non-zero quaternion [w, x, y, z]")
        self.orientation = [float(v) / n for v in self.orientation]
        _check_spheres(self.spheres, self.scale)
        return self


class SceneMeshBlocker(_Placed):
    """Scene files only: a mesh blocker whose spheres are fitted to a mesh file (or given)."""

    kind: Literal["mesh"]
    orientation: list[float] = Field([1.0, 0.0, 0.0, 0.0], min_length=4, max_length=4)
    scale: float = Field(1.0, ge=1e-3, le=facts.MAX_MESH_SCALE)
    spheres: list[list[float]] | None = Field(None, min_length=1, max_length=facts.SPHERES_PER_MESH)
    mesh_file: str | None = Field(None, description="a mesh file (OBJ, PLY, STL, glTF/GLB, relative to the scene) "
                                                    "fitted with sphere_count spheres")
    sphere_count: int = Field(facts.SPHERE_COUNT, ge=1, le=facts.SPHERES_PER_MESH, description="spheres to fit")
    fill: Literal["solid", "hull"] = Field("solid", description="solid, or the convex hull of a mesh that is not "
                                                                "closed")
    sphere_updates: list[SphereUpdate] = Field([], max_length=facts.SPHERES_PER_MESH,
                                               description="fitted spheres moved (skinning)")

    @model_validator(mode="after")
    def _one_source(self) -> SceneMeshBlocker:
        if (self.spheres is None) == (self.mesh_file is None):
            raise ValueError("a mesh blocker has either spheres or a mesh_file")
        if self.spheres is not None and self.sphere_updates:
            raise ValueError("sphere_updates apply to fitted mesh_file spheres; edit the spheres instead")
        return self

    def placed(self, spheres: list[list[float]]) -> MeshBlocker:
        """The mesh blocker with its spheres (fitted), validated as over HTTP."""
        d = self.model_dump(include={"id", "lon", "lat", "height_m", "orientation", "scale"})
        return MeshBlocker.model_validate({**d, "kind": "mesh", "spheres": spheres})


def _kind(v: Any) -> str:
    return v.get("kind", "sphere") if isinstance(v, dict) else getattr(v, "kind", "sphere")


Blocker = Annotated[Annotated[SphereBlocker, Tag("sphere")] | Annotated[MeshBlocker, Tag("mesh")],
                    Discriminator(_kind, custom_error_type="kind",
                                  custom_error_message="kind must be 'sphere' or 'mesh'")]
"""A sphere (``kind`` may be left out) or a mesh blocker."""
SceneBlocker = Annotated[Annotated[SphereBlocker, Tag("sphere")] | Annotated[SceneMeshBlocker, Tag("mesh")],
                         Discriminator(_kind, custom_error_type="kind",
                                       custom_error_message="kind must be 'sphere' or 'mesh'")]


class BlockerDocument(BaseModel):
    """Blockers of a layer (the HTTP body; a scene file is the same, see :class:`SceneDocument`)."""

    model_config = ConfigDict(extra="forbid")
    blockers: list[Blocker] = Field(..., max_length=facts.MAX_BLOCKERS)


class SceneDocument(BaseModel):
    """A CLI scene file: a :class:`BlockerDocument` whose meshes may name a ``mesh_file`` to fit."""

    model_config = ConfigDict(extra="forbid")
    blockers: list[SceneBlocker] = Field(..., max_length=facts.MAX_BLOCKERS)


class BlockerEdit(BaseModel):
    """An edit of one blocker: new fields, a translation, or (meshes) per-sphere updates."""

    model_config = _STRICT
    lon: float | None = Field(None, ge=facts.LON_RANGE[0], le=facts.LON_RANGE[1], description="degrees")
    lat: float | None = Field(None, ge=facts.LAT_RANGE[0], le=facts.LAT_RANGE[1], description="degrees")
    height_m: float | None = Field(None, ge=facts.HEIGHT_RANGE[0], le=facts.HEIGHT_RANGE[1], description="metres")
    radius_m: float | None = Field(None, ge=facts.MIN_SPHERE_RADIUS_M, le=facts.MAX_SPHERE_RADIUS_M,
                                   description="metres (spheres)")
    orientation: list[float] | None = Field(None, min_length=4, max_length=4, description="quaternion [w, x, y, z]")
    scale: float | None = Field(None, ge=1e-3, le=facts.MAX_MESH_SCALE, description="uniform scale (meshes)")
    translate_m: list[float] | None = Field(None, min_length=3, max_length=3, description="[east, north, up], metres")
    sphere_updates: list[SphereUpdate] | None = Field(None, max_length=facts.SPHERES_PER_MESH,
                                                      description="meshes: [{index, centre?: [x, y, z], radius?}]")


class BatchOp(BaseModel):
    """One operation of a batch: upsert a blocker, edit one, or delete one."""

    model_config = ConfigDict(extra="forbid")
    op: Literal["upsert", "patch", "delete"]
    id: str | None = Field(None, min_length=1, max_length=64)
    blocker: Blocker | None = None
    edit: BlockerEdit | None = None


class BatchDocument(BaseModel):
    """Many blocker updates in one version (one frame of a simulation)."""

    model_config = ConfigDict(extra="forbid")
    ops: list[BatchOp] = Field(..., min_length=1, max_length=facts.MAX_BLOCKERS)


_ONE: TypeAdapter[SphereBlocker | MeshBlocker] = TypeAdapter(Blocker)
_KEYS = {"sphere": ("id", "kind", "lon", "lat", "height_m", "radius_m"),
         "mesh": ("id", "kind", "lon", "lat", "height_m", "orientation", "scale", "spheres")}


def message(exc: ValidationError) -> str:
    """One line naming each field that failed."""
    parts = []
    for e in exc.errors(include_url=False):
        loc = ".".join(str(p) for p in e["loc"] if p not in ("sphere", "mesh"))
        msg = "unknown field" if e["type"] == "extra_forbidden" else str(e["msg"]).removeprefix("Value error, ")
        parts.append(f"{loc}: {msg}" if loc else msg)
    return "; ".join(parts)


def stored(b: SphereBlocker | MeshBlocker) -> dict:
    """The stored form of a validated blocker (an ``id`` is made when absent)."""
    d = b.model_dump()
    d["id"] = d["id"] or uuid.uuid4().hex[:12]
    return {k: d[k] for k in _KEYS[b.kind]}


def check(b: Any) -> dict:
    """A validated, normalised copy of a blocker (a dict in the stored or the request form)."""
    if not isinstance(b, dict):
        raise BlockerError("a blocker is a JSON object")
    try:
        return stored(_ONE.validate_python(b))
    except ValidationError as exc:
        raise BlockerError(message(exc)) from None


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
    """EPSG:3857 boxes the blockers' spheres can darken the sky of."""
    return blocker_footprints(flatten(blockers))


def updated_spheres(spheres: list[list[float]], updates: Iterable[SphereUpdate]) -> list[list[float]]:
    """Mesh spheres with per-sphere updates applied (skinning)."""
    s = np.asarray(spheres, dtype=np.float64)
    ss = SphereSet(s[:, :3], s[:, 3])
    for u in updates:
        try:
            ss = ss.updated(u.index, u.centre, u.radius)
        except ValueError as exc:
            raise BlockerError(str(exc)) from None
    return np.hstack([ss.centres, ss.radii[:, None]]).tolist()


def patch(b: dict, edit: dict | BlockerEdit) -> dict:
    """A blocker with an edit applied: new fields (``lon``, ``lat``, ``height_m``, ``radius_m``,
    ``orientation``, ``scale``), ``translate_m: [east, north, up]``, and for meshes
    ``sphere_updates: [{index, centre?, radius?}]`` (skinning)."""
    try:
        e = edit if isinstance(edit, BlockerEdit) else BlockerEdit.model_validate(edit)
    except ValidationError as exc:
        raise BlockerError(f"edit: {message(exc)}") from None
    new = dict(b)
    for k in ("lon", "lat", "height_m", "radius_m", "orientation", "scale"):
        v = getattr(e, k)
        if v is not None:
            new[k] = v
    if e.translate_m is not None:
        t = e.translate_m
        lon, lat = _offset(float(new["lon"]), float(new["lat"]), np.array([t[0]]), np.array([t[1]]))
        new["lon"], new["lat"] = float(lon[0]), float(lat[0])
        new["height_m"] = float(new["height_m"]) + float(t[2])
    if e.sphere_updates is not None:
        if b["kind"] != "mesh":
            raise BlockerError("sphere_updates apply to mesh blockers")
        new["spheres"] = updated_spheres(b["spheres"], e.sphere_updates)
    return check(new)


def _fit(interior: np.ndarray, pitch: float, spheres: int, stop: Callable[[], bool] | None = None) -> list[list[float]]:
    if not 1 <= spheres <= facts.SPHERES_PER_MESH:
        raise BlockerError(f"sphere_count must be in 1..{facts.SPHERES_PER_MESH}")
    c, r = fit_spheres(interior, spheres, pitch, stop=stop)
    return np.hstack([c, r[:, None]]).tolist()


def fit_mesh_bytes(data: bytes, fmt: str, spheres: int, max_faces: int | None = None,
                   stop: Callable[[], bool] | None = None) -> list[list[float]]:
    """Spheres ``[x, y, z, r]`` fitted to an uploaded closed mesh of a declared format, read from
    memory only (:func:`tiles.meshes.mesh_from_bytes`), within the fill budget. ``stop`` is asked
    between the stages and at each k-means iteration: True raises :class:`compute.errors.Cancelled`."""
    from terrashade.tiles.meshes import MAX_FACES, interior_of, mesh_from_bytes

    if not 1 <= spheres <= facts.SPHERES_PER_MESH:
        raise BlockerError(f"sphere_count must be in 1..{facts.SPHERES_PER_MESH}")

    def checkpoint() -> None:
        if stop is not None and stop():
            raise Cancelled("the sphere fit was stopped")

    mesh = mesh_from_bytes(data, fmt, max_faces or MAX_FACES)
    checkpoint()
    interior, pitch = interior_of(mesh, "solid", f"the {fmt} upload")
    checkpoint()
    return _fit(interior, pitch, spheres, stop)


_FITS: Lru[tuple[str, int, str], list[list[float]]] = Lru(64)
"""Sphere fits of mesh files, by the file's content digest, count and fill."""


def fit_mesh(path: str | Path, spheres: int, fill: str = "solid") -> list[list[float]]:
    """Spheres ``[x, y, z, r]`` fitted to a closed mesh file (OBJ, PLY, STL, glTF/GLB), once per
    file content, count and fill in this process."""
    from terrashade.tiles.meshes import mesh_interior

    if not 1 <= spheres <= facts.SPHERES_PER_MESH:
        raise BlockerError(f"sphere_count must be in 1..{facts.SPHERES_PER_MESH}")
    p = Path(path)
    digest = hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else str(p)
    fits = _FITS.get_or_make((digest, spheres, fill), lambda: _fit(*mesh_interior(p, fill), spheres))
    return [list(s) for s in fits]
