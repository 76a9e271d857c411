"""Render scenes: the one blocker schema plus animation, materials and a camera path.

A render scene (``terrashade render --scene scene.json``) is a blocker document (WGS 84 degrees and
metres, as :class:`service.jobs.blockers.SceneDocument`) whose blockers may also carry

* ``material``: ``{"albedo": [r, g, b], "specular": [r, g, b], "phong_exponent": a}``;
* ``keyframes``: ``[{"t": s, "lon"?, "lat"?, "height_m"?, "orientation"?, "scale"?, "radius_m"?}]``,
  linear in time (orientations by normalized lerp), a field left out holding its last value;
* ``sphere_keys``: ``[{"t": s, "index": i, "centre"?: [x, y, z], "radius"?: r}]``: the mesh's sphere i
  in its own frame at time t (skinning), linear between keys;

and a mesh blocker may give both a ``mesh_file`` (the triangles drawn) and ``spheres`` (the blockers;
fitted to the file when left out). Blockers without a mesh file are drawn as their spheres. The
document adds a ``camera`` path (``[{"t", "lon", "lat", "height_m", "heading_deg"?, "pitch_deg"?,
"fov_deg"?, "look_at"?: {"lon", "lat", "height_m"}}]``, true-north headings), ``fps`` and
``duration_s``. :mod:`service.jobs.frames` places it over a DEM and renders it.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from terrashade.service import facts

_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False)
RGB = list[float]


class Look(BaseModel):
    """A mesh's material."""

    model_config = _STRICT
    albedo: RGB = Field([0.6, 0.6, 0.6], min_length=3, max_length=3, description="diffuse albedo, 0-1")
    specular: RGB = Field([0.0, 0.0, 0.0], min_length=3, max_length=3, description="Phong colour, 0-1")
    phong_exponent: float = Field(facts.PHONG_EXPONENT, ge=1.0, le=10_000.0)


class Pose(BaseModel):
    """A blocker's pose at time ``t`` (fields left out keep their last value)."""

    model_config = _STRICT
    t: float = Field(..., ge=0.0, le=facts.MAX_RENDER_SECONDS, description="seconds")
    lon: float | None = Field(None, ge=facts.LON_RANGE[0], le=facts.LON_RANGE[1])
    lat: float | None = Field(None, ge=facts.LAT_RANGE[0], le=facts.LAT_RANGE[1])
    height_m: float | None = Field(None, ge=facts.HEIGHT_RANGE[0], le=facts.HEIGHT_RANGE[1])
    orientation: list[float] | None = Field(None, min_length=4, max_length=4)
    scale: float | None = Field(None, ge=1e-3, le=facts.MAX_MESH_SCALE)
    radius_m: float | None = Field(None, ge=facts.MIN_SPHERE_RADIUS_M, le=facts.MAX_SPHERE_RADIUS_M)


class SphereKey(BaseModel):
    """Sphere ``index`` of a mesh, in its own frame, at time ``t``."""

    model_config = _STRICT
    t: float = Field(..., ge=0.0, le=facts.MAX_RENDER_SECONDS)
    index: int = Field(..., ge=0, lt=facts.SPHERES_PER_MESH)
    centre: list[float] | None = Field(None, min_length=3, max_length=3)
    radius: float | None = Field(None, gt=0, le=facts.MAX_SPHERE_RADIUS_M)


class RenderBlocker(BaseModel):
    """A blocker of a render scene (see the module docstring)."""

    model_config = _STRICT
    kind: Literal["sphere", "mesh"] = "sphere"
    id: str | None = Field(None, min_length=1, max_length=64)
    lon: float = Field(..., ge=facts.LON_RANGE[0], le=facts.LON_RANGE[1])
    lat: float = Field(..., ge=facts.LAT_RANGE[0], le=facts.LAT_RANGE[1])
    height_m: float = Field(..., ge=facts.HEIGHT_RANGE[0], le=facts.HEIGHT_RANGE[1])
    radius_m: float | None = Field(None, ge=facts.MIN_SPHERE_RADIUS_M, le=facts.MAX_SPHERE_RADIUS_M)
    orientation: list[float] = Field([1.0, 0.0, 0.0, 0.0], min_length=4, max_length=4)
    scale: float = Field(1.0, ge=1e-3, le=facts.MAX_MESH_SCALE)
    spheres: list[list[float]] | None = Field(None, min_length=1, max_length=facts.SPHERES_PER_MESH)
    mesh_file: str | None = None
    sphere_count: int = Field(facts.SPHERE_COUNT, ge=1, le=facts.SPHERES_PER_MESH)
    fill: Literal["solid", "hull"] = "solid"
    material: Look = Field(default_factory=Look)
    keyframes: list[Pose] = Field([], max_length=facts.MAX_KEYFRAMES)
    sphere_keys: list[SphereKey] = Field([], max_length=facts.MAX_KEYFRAMES)

    @model_validator(mode="after")
    def _shape(self) -> RenderBlocker:
        if self.kind == "sphere":
            if self.radius_m is None:
                raise ValueError("a sphere blocker needs radius_m")
            if self.spheres or self.mesh_file or self.sphere_keys:
                raise ValueError("a sphere blocker has a radius_m, not spheres, a mesh_file or sphere_keys")
        elif self.spheres is None and self.mesh_file is None:
            raise ValueError("a mesh blocker needs spheres, a mesh_file or both")
        if self.spheres is not None and any(len(s) != 4 or s[3] <= 0 for s in self.spheres):
            raise ValueError("mesh spheres must be [x, y, z, r] in metres with r > 0")
        if math.sqrt(sum(v * v for v in self.orientation)) < 1e-6:
            raise ValueError("orientation must be a non-zero quaternion [w, x, y, z]")
        return self


class Target(BaseModel):
    """A point looked at."""

    model_config = _STRICT
    lon: float = Field(..., ge=facts.LON_RANGE[0], le=facts.LON_RANGE[1])
    lat: float = Field(..., ge=facts.LAT_RANGE[0], le=facts.LAT_RANGE[1])
    height_m: float = Field(..., ge=facts.HEIGHT_RANGE[0], le=facts.HEIGHT_RANGE[1])


class CameraKey(Target):
    """The camera at time ``t``: where it is, and a heading and pitch or a point it looks at."""

    t: float = Field(0.0, ge=0.0, le=facts.MAX_RENDER_SECONDS)
    heading_deg: float = Field(0.0, ge=-360.0, le=360.0, description="compass, from true north")
    pitch_deg: float = Field(-15.0, ge=-90.0, le=90.0)
    fov_deg: float = Field(facts.RENDER_FOV_DEG, ge=1.0, le=150.0)
    look_at: Target | None = None

    @model_validator(mode="after")
    def _aimed_once(self) -> CameraKey:
        if self.look_at is not None and {"heading_deg", "pitch_deg"} & self.model_fields_set:
            raise ValueError("a camera looks at a point or along heading_deg and pitch_deg, not both")
        return self


class RenderDocument(BaseModel):
    """A render scene file."""

    model_config = ConfigDict(extra="forbid")
    blockers: list[RenderBlocker] = Field([], max_length=facts.MAX_BLOCKERS)
    camera: list[CameraKey] = Field([], max_length=facts.MAX_KEYFRAMES)
    fps: float = Field(facts.RENDER_FPS, gt=0.0, le=240.0)
    duration_s: float | None = Field(None, gt=0.0, le=facts.MAX_RENDER_SECONDS)

    @property
    def length_s(self) -> float:
        """The scene's length: ``duration_s``, else its last keyframe."""
        if self.duration_s is not None:
            return self.duration_s
        ts = [k.t for b in self.blockers for k in b.keyframes] + [k.t for b in self.blockers for k in b.sphere_keys]
        ts += [k.t for k in self.camera]
        return max(ts, default=0.0)

    @property
    def frame_count(self) -> int:
        """Frames at ``fps`` over :attr:`length_s` (at least one)."""
        return max(1, int(math.floor(self.length_s * self.fps + 1e-9)) + 1)


# --- interpolation -------------------------------------------------------------------------------------


def _timeline(base: object, keys: list[tuple[float, object]]) -> list[tuple[float, object]]:
    """Keys with a value, in time order, starting from the base value at t = 0 when no key is there."""
    keys = sorted(((t, v) for t, v in keys if v is not None), key=lambda kv: kv[0])
    if not keys or keys[0][0] > 0.0:
        keys.insert(0, (0.0, base))
    return keys


def _lerp(a: object, b: object, f: float) -> object:
    if isinstance(a, list) and len(a) == 4 and isinstance(b, list):  # a quaternion: the shorter way, renormalized
        qa, qb = np.asarray(a, float), np.asarray(b, float)
        qb = qb if np.dot(qa, qb) >= 0 else -qb
        q = (1 - f) * qa + f * qb
        return (q / np.linalg.norm(q)).tolist()
    if isinstance(a, list):
        return ((1 - f) * np.asarray(a, float) + f * np.asarray(b, float)).tolist()
    return (1 - f) * float(a) + f * float(b)  # type: ignore[arg-type]


def at_time(line: list[tuple[float, object]], t: float) -> object:
    """A timeline's value at ``t`` (held before the first and after the last key)."""
    ts = [k for k, _ in line]
    i = bisect_right(ts, t)
    if i == 0:
        return line[0][1]
    if i == len(line):
        return line[-1][1]
    (t0, a), (t1, b) = line[i - 1], line[i]
    return _lerp(a, b, (t - t0) / (t1 - t0) if t1 > t0 else 1.0)


def pose_at(b: RenderBlocker, t: float) -> dict:
    """The blocker's ``lon, lat, height_m, orientation, scale, radius_m`` at time ``t``."""
    out = {}
    for name in ("lon", "lat", "height_m", "orientation", "scale", "radius_m"):
        base = getattr(b, name)
        out[name] = at_time(_timeline(base, [(k.t, getattr(k, name)) for k in b.keyframes] or [(0.0, base)]), t)
    return out


def spheres_at(b: RenderBlocker, spheres: np.ndarray, t: float) -> np.ndarray:
    """A mesh's spheres ``(S, 4)`` in its own frame at time ``t`` (its sphere keys applied)."""
    s = np.array(spheres, dtype=np.float64, copy=True)
    for i in sorted({k.index for k in b.sphere_keys}):
        if i >= len(s):
            from terrashade.service.jobs.blockers import BlockerError

            raise BlockerError(f"blocker {b.id or ''}: sphere_keys index {i} is past its {len(s)} spheres")
        keys = [k for k in b.sphere_keys if k.index == i]
        c = at_time(_timeline(s[i, :3].tolist(), [(k.t, k.centre) for k in keys]), t)
        r = at_time(_timeline(float(s[i, 3]), [(k.t, k.radius) for k in keys]), t)
        s[i, :3], s[i, 3] = np.asarray(c, dtype=np.float64), float(r)  # type: ignore[arg-type]
    return s


def camera_at(keys: list[CameraKey], t: float) -> CameraKey:
    """The camera path's key at time ``t`` (every field interpolated; headings the shorter way)."""
    if not keys:
        raise ValueError("no camera")
    ks = sorted(keys, key=lambda k: k.t)
    ts = [k.t for k in ks]
    i = bisect_right(ts, t)
    if i == 0 or i == len(ks):
        return ks[0 if i == 0 else -1]
    a, b = ks[i - 1], ks[i]
    f = (t - a.t) / (b.t - a.t) if b.t > a.t else 1.0
    dh = (b.heading_deg - a.heading_deg + 180.0) % 360.0 - 180.0
    look = None
    if a.look_at is not None and b.look_at is not None:
        look = Target(**{n: (1 - f) * getattr(a.look_at, n) + f * getattr(b.look_at, n)
                         for n in ("lon", "lat", "height_m")})
    elif a.look_at is not None or b.look_at is not None:
        look = (a if f < 0.5 else b).look_at
    vals = {n: (1 - f) * getattr(a, n) + f * getattr(b, n) for n in ("lon", "lat", "height_m", "fov_deg")}
    if look is not None:
        return CameraKey(t=t, look_at=look, **vals)
    return CameraKey(t=t, heading_deg=(a.heading_deg + f * dh + 360.0) % 360.0,
                     pitch_deg=(1 - f) * a.pitch_deg + f * b.pitch_deg, **vals)
