"""Render scenes placed over a DEM and rendered frame by frame (:class:`compute.render.frame.FrameRenderer`).

A :class:`Place` is heights in a compute grid plus the map from WGS 84 degrees to its local metres:
a whole DEM raster (:func:`raster_place`, the CLI) or a window of a tile-store layer
(:func:`service.jobs.view_requests`, HTTP). A mesh is placed as one rigid body: its origin by
longitude, latitude and height, its own frame turned by its orientation and by the grid's meridian
convergence, so its triangles and its spheres move together.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from terrashade.compute.blockers.fit import quaternion_matrix
from terrashade.compute.geometry import Grid
from terrashade.compute.render.camera import Camera
from terrashade.compute.render.frame import Frame, FrameRenderer, MeshMaterial, Scene
from terrashade.compute.render.view import Meshes
from terrashade.service import facts
from terrashade.service.jobs.views import CameraKey, RenderBlocker, RenderDocument, camera_at, pose_at, spheres_at
from terrashade.tiles.errors import BadParameter

ICOSPHERE_SUBDIVISIONS = 2
"""Spheres drawn without a mesh file are icospheres of 320 triangles."""


@dataclass(frozen=True)
class Place:
    """Heights ``(rows, cols)`` in a grid, the grid's north (compass bearing of its +y axis, degrees) and
    ``to_local(lon, lat, height) -> (N, 3)`` metres."""

    heights: np.ndarray
    grid: Grid
    north_deg: float
    to_local: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]

    def local(self, lon: float, lat: float, height: float) -> np.ndarray:
        """One point in local metres."""
        return self.to_local(np.array([lon]), np.array([lat]), np.array([height]))[0]

    def turn(self) -> np.ndarray:
        """The rotation from east-north-up to the grid's axes (the meridian convergence)."""
        g = math.radians(self.north_deg)
        c, s = math.cos(g), math.sin(g)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def raster_place(reader: Any) -> Place:
    """A whole georeferenced DEM raster as a place."""
    from terrashade.tiles.errors import UnsupportedDEM
    from terrashade.tiles.scene import UnsupportedScene, spheres_local, to_pixels

    rows, cols = reader.shape
    if rows * cols > facts.MAX_RENDER_DEM_PIXELS:
        raise UnsupportedDEM(f"{reader.path}: {cols} x {rows} pixels; a render reads at most "
                             f"{facts.MAX_RENDER_DEM_PIXELS} (crop it, or serve it as tiles)")
    if reader.crs is None:
        raise UnsupportedScene(f"{reader.path}: a render places its camera and blockers in degrees, which needs a "
                               "georeferenced DEM")
    h = reader.read()
    if not np.isfinite(h).any():
        raise UnsupportedDEM(f"{reader.path}: every pixel is nodata")
    g = Grid.from_spacing(reader.dx, reader.dy)

    def to_local(lon: np.ndarray, lat: np.ndarray, height: np.ndarray) -> np.ndarray:
        xyzr = np.stack([lon, lat, height, np.zeros_like(lon)], axis=1)
        return spheres_local(to_pixels(xyzr, "EPSG:4979", reader, Path(str(reader.path))), g, (0, 0), h.shape)[:, :3]

    return Place(h, g, reader.grid_north_deg(), to_local)


# --- geometry -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Body:
    """A blocker's drawn triangles (None: drawn as its spheres) and spheres in its own frame."""

    blocker: RenderBlocker
    vertices: np.ndarray | None
    faces: np.ndarray | None
    normals: np.ndarray | None
    spheres: np.ndarray


def sphere_parts(spheres: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(vertices, faces, normals)`` drawing spheres ``(S, 4)`` in local metres as icospheres."""
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=ICOSPHERE_SUBDIVISIONS)
    uv, uf = np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
    s = np.asarray(spheres, dtype=np.float64)
    return ((s[:, None, :3] + s[:, None, 3:4] * uv[None]).reshape(-1, 3),
            (uf[None] + len(uv) * np.arange(len(s))[:, None, None]).reshape(-1, 3), np.tile(uv, (len(s), 1)))


def bodies(doc: RenderDocument, folder: Path, allow_external: bool = False) -> list[Body]:
    """Every blocker's geometry, mesh files read and fitted once (relative to the scene's folder). A mesh file
    is read from memory as the format its suffix declares, refused if it refers to other files
    (:func:`tiles.meshes.mesh_from_bytes`)."""
    from terrashade.service.jobs.blockers import fit_mesh
    from terrashade.tiles.meshes import FORMATS, mesh_from_bytes
    from terrashade.tiles.scene import UnsupportedScene

    out, meshes = [], {}
    for b in doc.blockers:
        if b.kind == "sphere":
            out.append(Body(b, None, None, None, np.array([[0.0, 0.0, 0.0, float(b.radius_m or 0.0)]])))
            continue
        v = f = n = None
        if b.mesh_file is not None:
            p = Path(b.mesh_file) if Path(b.mesh_file).is_absolute() else folder / b.mesh_file
            if not allow_external and not p.resolve().is_relative_to(folder.resolve()):
                raise UnsupportedScene(f"mesh_file {b.mesh_file!r} leaves the scene's folder; move the mesh beside "
                                       "the scene or pass <allow_external_meshes>")
            if p not in meshes:
                if p.suffix.lower() not in FORMATS:
                    raise UnsupportedScene(f"mesh_file {b.mesh_file!r}: not one of {', '.join(FORMATS)}")
                if not p.is_file():
                    raise UnsupportedScene(f"mesh_file {b.mesh_file!r}: no such file")
                m = mesh_from_bytes(p.read_bytes(), p.suffix)
                meshes[p] = (np.asarray(m.vertices, float), np.asarray(m.faces, np.int64),
                             np.asarray(m.vertex_normals, float))
            v, f, n = meshes[p]
        s = np.asarray(b.spheres if b.spheres is not None else fit_mesh(p, b.sphere_count, b.fill), np.float64)
        out.append(Body(b, v, f, n, s))
    return out


def scene_at(items: list[Body], place: Place, t: float) -> Scene:
    """The compute scene at time ``t``: every body placed, spheres drawn as icospheres."""
    turn = place.turn()
    parts: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    mats, spheres, owner = [], [], []
    for k, body in enumerate(items):
        pose = pose_at(body.blocker, t)
        origin = place.local(pose["lon"], pose["lat"], pose["height_m"])
        rot = turn @ quaternion_matrix(pose["orientation"])
        s = spheres_at(body.blocker, body.spheres, t) if body.blocker.kind == "mesh" else body.spheres.copy()
        if body.blocker.kind == "sphere":
            s[:, 3] = pose["radius_m"]
        scale = float(pose["scale"])
        world_s = np.concatenate([origin + (scale * s[:, :3]) @ rot.T, scale * s[:, 3:4]], axis=1)
        if body.vertices is not None and body.faces is not None and body.normals is not None:
            parts.append((origin + (scale * body.vertices) @ rot.T, body.faces, body.normals @ rot.T))
        else:
            parts.append(sphere_parts(world_s))
        look = body.blocker.material
        mats.append(MeshMaterial(np.asarray(look.albedo), np.asarray(look.specular), look.phong_exponent))
        spheres.append(world_s)
        owner.append(np.full(len(world_s), k))
    if not items:
        return Scene()
    return Scene(Meshes.concat(parts), tuple(mats), np.concatenate(spheres), np.concatenate(owner))


def bilinear_height(heights: np.ndarray, row: float, col: float) -> float:
    """The bilinear height surface at fractional pixel ``(row, col)`` (pixel centres at whole numbers),
    clamped to the grid: what the renderer's terrain is there (NaN over no data)."""
    rows, cols = heights.shape
    r, c = min(max(row, 0.0), rows - 1.0), min(max(col, 0.0), cols - 1.0)
    r0, c0 = int(math.floor(r)), int(math.floor(c))
    r1, c1 = min(r0 + 1, rows - 1), min(c0 + 1, cols - 1)
    fr, fc = r - r0, c - c0
    h = heights
    return float((h[r0, c0] * (1 - fc) + h[r0, c1] * fc) * (1 - fr) + (h[r1, c0] * (1 - fc) + h[r1, c1] * fc) * fr)


def check_above_ground(height_m: float, ground_m: float) -> None:
    """:class:`BadParameter` when a camera at ``height_m`` is not above the terrain's ``ground_m`` (no data:
    no check)."""
    if math.isfinite(ground_m) and height_m <= ground_m:
        raise BadParameter(f"the camera is {ground_m - height_m:.1f} m under the terrain (height_m {height_m:g}; the "
                           f"ground there is at {ground_m:.1f} m): raise height_m")


def ground_under(place: Place, pos: np.ndarray) -> float:
    """The terrain height under a local point (NaN off the place's grid)."""
    ys, (rows, cols) = np.asarray(place.grid.ys, dtype=np.float64), place.heights.shape
    if not (ys[-1] <= pos[1] <= ys[0]):
        return math.nan
    row = float(np.interp(-pos[1], -ys, np.arange(rows)))
    col = pos[0] / float(np.interp(row, np.arange(rows), place.grid.dx)) + 0.5 * (cols - 1)
    return bilinear_height(place.heights, row, col) if 0.0 <= col <= cols - 1 else math.nan


def camera_of(key: CameraKey, place: Place, size: tuple[int, int]) -> Camera:
    """A camera key in the place's frame (true-north heading turned to grid north); refused under the terrain."""
    pos = place.local(key.lon, key.lat, key.height_m)
    check_above_ground(float(pos[2]), ground_under(place, pos))
    if key.look_at is not None:
        target = place.local(key.look_at.lon, key.look_at.lat, key.look_at.height_m)
        return Camera.look_at(pos, target, fov_deg=key.fov_deg, width=size[0], height=size[1])
    return Camera(tuple(pos), (key.heading_deg - place.north_deg) % 360.0, key.pitch_deg, key.fov_deg, *size)


def frame_times(doc: RenderDocument, frames: tuple[int, int] | None) -> list[float]:
    """Times of the frames ``[first, last]`` (inclusive; default all) at the scene's fps."""
    n = doc.frame_count
    a, b = frames if frames is not None else (0, n - 1)
    if not (0 <= a <= b):
        raise BadParameter(f"frames must be FIRST:LAST with 0 <= FIRST <= LAST, got {a}:{b}")
    return [i / doc.fps for i in range(a, b + 1)]


def render_frames(renderer: FrameRenderer, items: list[Body], place: Place, cameras: list[CameraKey],
                  times: list[float], size: tuple[int, int]) -> Iterator[Frame]:
    """Frames at the given times."""
    if not cameras:
        raise BadParameter("no camera: give <camera> (or a look-at) or a camera path in the scene")
    for t in times:
        yield renderer.render(camera_of(camera_at(cameras, t), place, size), scene_at(items, place, t))
