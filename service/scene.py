"""Blocker scenes for the command line: spheres as given plus meshes turned into spheres.

Composes :mod:`tiles` (scene files, mesh loading and voxel fill) and :mod:`compute` (the sphere
fit and rigid placement); no web code.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from compute.spherefit import SphereSet, fit_spheres
from tiles.meshes import mesh_interior
from tiles.scene import MeshEntry, load_scene_full

_FITS: dict[tuple[str, float, int, str], SphereSet] = {}


def mesh_sphere_set(entry: MeshEntry) -> SphereSet:
    """The mesh's spheres in its own frame, fitted once per (file, mtime, count, fill) and process."""
    st = entry.path.stat() if entry.path.exists() else None
    key = (str(entry.path.resolve()), st.st_mtime if st else 0.0, entry.spheres, entry.fill)
    if key not in _FITS:
        interior, pitch = mesh_interior(entry.path, entry.fill)
        centres, radii = fit_spheres(interior, entry.spheres, pitch)
        _FITS[key] = SphereSet(centres, radii)
    s = _FITS[key]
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


def scene_spheres(path: Path, dem: Any, allow_external: bool = False) -> np.ndarray:
    """All spheres of a scene as ``(M, 4)`` [row, col, z, r] in the DEM's pixels (z, r in metres).

    Listed spheres come first, in file order, then each mesh's spheres. Mesh files outside the
    scene's folder are refused unless ``allow_external``.
    """
    spheres, meshes = load_scene_full(path, dem, allow_external=allow_external)
    rows = [spheres]
    for m in meshes:
        world = mesh_sphere_set(m).placed((0.0, 0.0, 0.0), m.orientation, m.scale)  # offsets in metres
        row0, col0, z0 = m.position
        r = int(np.clip(round(row0), 0, dem.shape[0] - 1))
        rows.append(np.stack([row0 - world[:, 1] / dem.dy[r], col0 + world[:, 0] / dem.dx[r],
                              z0 + world[:, 2], world[:, 3]], axis=1))
    return np.concatenate(rows, axis=0) if rows else np.zeros((0, 4))
