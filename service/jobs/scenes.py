"""Blocker scene files of the command line, read into spheres in a DEM's pixels.

A scene file is a :class:`service.jobs.blockers.BlockerDocument` (``{"blockers": [...]}``, WGS 84
degrees and metres, the HTTP body's schema); mesh blockers may name a ``mesh_file`` to fit. The
first form (``{"crs", "spheres": [{"center", "radius"}], "meshes": [...]}``, parsed by
:mod:`tiles.scene`) is still read, with a deprecation note.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from terrashade.compute.blockers.fit import SphereSet
from terrashade.service import facts
from terrashade.service.jobs.blockers import (
    BlockerError,
    SceneDocument,
    SceneMeshBlocker,
    fit_mesh,
    flatten,
    message,
    updated_spheres,
)
from terrashade.tiles.scene import MeshEntry, UnsupportedScene, load_scene_full, read_json, to_pixels

log = logging.getLogger("terrashade")
def mesh_sphere_set(entry: MeshEntry) -> SphereSet:
    """The spheres of a first-form scene's mesh, fitted once, with its updates applied."""
    f = np.asarray(fit_mesh(entry.path, entry.spheres, entry.fill), dtype=np.float64)
    s = SphereSet(f[:, :3], f[:, 3])
    for index, centre, radius in entry.updates:
        s = s.updated(index, centre, radius)
    return s


def below_terrain(spheres: np.ndarray, height: np.ndarray) -> list[int]:
    """Indices of spheres whose top lies below the terrain under their centre (they cast nothing)."""
    out = []
    rows, cols = height.shape
    for i, (r, c, z, rad) in enumerate(spheres):
        ri, ci = int(round(r)), int(round(c))
        if 0 <= ri < rows and 0 <= ci < cols and np.isfinite(height[ri, ci]) and z + rad < height[ri, ci]:
            out.append(i)
    return out


def _mesh_file(path: Path, m: SceneMeshBlocker, allow_external: bool) -> list[list[float]]:
    assert m.mesh_file is not None
    mp = Path(m.mesh_file)
    mp = mp if mp.is_absolute() else path.parent / mp
    if not allow_external and not mp.resolve().is_relative_to(path.parent.resolve()):
        raise UnsupportedScene(f"scene {path}: mesh_file {m.mesh_file!r} leaves the scene's folder; move the mesh "
                               "beside the scene or pass <allow_external_meshes>")
    return updated_spheres(fit_mesh(mp, m.sphere_count, m.fill), m.sphere_updates)


def _document(path: Path, doc: dict, dem: Any, allow_external: bool) -> np.ndarray:
    try:
        d = SceneDocument.model_validate(doc)
        if d.blockers and dem.crs is None:
            raise UnsupportedScene(f"scene {path}: blockers are placed in degrees, which needs a georeferenced DEM")
        placed = [(b.placed(_mesh_file(path, b, allow_external) if b.mesh_file else b.spheres or [])
                   if isinstance(b, SceneMeshBlocker) else b).model_dump() for b in d.blockers]
    except ValidationError as exc:
        raise BlockerError(f"scene {path}: {message(exc)}") from None
    spheres = flatten(placed)
    if len(spheres) > facts.MAX_SCENE_SPHERES:
        raise UnsupportedScene(f"scene {path}: {len(spheres)} spheres exceed the limit of {facts.MAX_SCENE_SPHERES}")
    if not spheres:
        return np.zeros((0, 4))
    lonlat = np.array([[s["lon"], s["lat"], s["height_m"], s["radius_m"]] for s in spheres], dtype=np.float64)
    return to_pixels(lonlat, "EPSG:4979", dem, path)


def scene_spheres(path: Path, dem: Any, allow_external: bool = False) -> np.ndarray:
    """All spheres of a scene as ``(M, 4)`` [row, col, z, r] in the DEM's pixels (z, r in metres),
    in file order (first-form scenes: listed spheres, then each mesh's). Mesh files outside the
    scene's folder are refused unless ``allow_external``."""
    p = Path(path)
    doc = read_json(p, "scene", "blockers")
    if "blockers" in doc:
        return _document(p, doc, dem, allow_external)
    log.warning("scene %s: the 'spheres'/'meshes'/'crs' form is deprecated; write {\"blockers\": [...]} with lon, "
                "lat and height_m as over HTTP (see README)", p)
    spheres, meshes = load_scene_full(p, dem, allow_external=allow_external)
    rows = [spheres]
    for m in meshes:
        world = mesh_sphere_set(m).placed((0.0, 0.0, 0.0), m.orientation, m.scale)  # offsets in metres
        row0, col0, z0 = m.position
        r = int(np.clip(round(row0), 0, dem.shape[0] - 1))
        rows.append(np.stack([row0 - world[:, 1] / dem.dy[r], col0 + world[:, 0] / dem.dx[r],
                              z0 + world[:, 2], world[:, 3]], axis=1))
    return np.concatenate(rows, axis=0)
